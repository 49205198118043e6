"""Seam implementations: serial, and MPI through mpi4py (imported lazily)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import TYPE_CHECKING, TypeVar

import numpy as np

if TYPE_CHECKING:
    from mpi4py import MPI

    from parsph.parallel.strips import StripSeam

_T = TypeVar("_T")


class Seam:
    """Interface the solver uses for everything that crosses ranks."""

    rank: int = 0
    size: int = 1
    #: True when ranks own disjoint shares of the particles (the strips)
    decomposed: bool = False

    def min(self, value: float) -> float:
        """Global minimum of a scalar."""
        raise NotImplementedError

    def max(self, value: float) -> float:
        """Global maximum of a scalar."""
        raise NotImplementedError

    def sum(self, value: float) -> float:
        """Global sum of a scalar, in rank order (deterministic)."""
        raise NotImplementedError

    def max_array(self, array: np.ndarray) -> np.ndarray:
        """Elementwise global maximum of a float array of the same shape on every rank,
        on every rank (exact: a maximum does not depend on the order of its terms)."""
        raise NotImplementedError

    def gather(self, array: np.ndarray) -> np.ndarray | None:
        """Concatenate ``array`` from all ranks on rank 0 (rank order); None elsewhere."""
        raise NotImplementedError

    def bcast(self, obj: _T) -> _T:
        """Broadcast a small Python object from rank 0."""
        raise NotImplementedError

    def abort(self, message: str, code: int = 1) -> None:
        """End the whole job from any rank with ``message``."""
        raise SystemExit(f"parsph: {message}")

    def allgather(self, obj: _T) -> list[_T]:
        """A small Python object from every rank, as a list in rank order, on every rank."""
        raise NotImplementedError

    def any(self, flag: bool) -> bool:
        """True on every rank when ``flag`` is true on any rank (a real cross-rank
        reduction even where the other reductions are local, e.g. stop requests)."""
        raise NotImplementedError

    def output_count(self, n: int) -> int:
        """How many of this rank's ``n`` owned particles it writes to shared files
        (checkpoints): all of them, except under replication where rank 0 writes all."""
        return int(n)

    @property
    def comm(self) -> MPI.Comm | None:
        """The mpi4py communicator of the ranks (for parallel HDF5), or None when serial."""
        return None

    @property
    def is_root(self) -> bool:
        return self.rank == 0

    # -------------------------------------------------------- decomposition hooks
    # One process (and the replicated fallback) owns every particle: these
    # defaults are the serial behaviour.  parsph.parallel.strips overrides them.
    def distribute(
        self,
        layers: dict,
        extent: Sequence[tuple[float, float]],
        anchors: np.ndarray | None = None,
        centre_line: Sequence[float] | np.ndarray | None = None,
    ) -> None:
        """Keep only this rank's particles of ``layers`` (every rank holds all of them).

        ``anchors``: points (gauges) whose owner must see the particles around
        them; ``centre_line``: the channel's centre line (a polyline) for curved
        strips, or None for strips along the extent's longest side.
        """

    def halo(self, x: np.ndarray, width: float, near: Sequence[np.ndarray] = ()) -> Halo:
        """Which owned particles (positions ``x``) other ranks need as ghosts within
        ``width`` of their own; ``near``: this rank's other positions (the other layers')
        whose neighbourhoods these ghosts serve too."""
        return NO_HALO

    def migrate(self, layers: dict) -> None:
        """Hand particles that left this rank's region to their new owners (after a step)."""

    def owns(self, points: np.ndarray) -> np.ndarray:
        """Which ``points`` (n, dim) lie in this rank's region (one rank owns each point)."""
        return np.ones(len(points), bool)

    def pick(self, values: np.ndarray, mine: np.ndarray) -> np.ndarray:
        """Rows of ``values`` from the rank that owns each row (``mine``), on every rank."""
        return np.asarray(values)

    def ordered_total(self, gid: np.ndarray, values: np.ndarray) -> float:
        """Sum of ``values`` over all ranks in global-id order: independent of the rank count."""
        return float(np.asarray(values)[np.argsort(gid, kind="stable")].sum())

    def gather_sorted(self, gid: np.ndarray, arrays: dict) -> dict | None:
        """``arrays`` (with ``gid``) from every rank on rank 0, sorted by gid; None elsewhere."""
        order = np.argsort(gid, kind="stable")
        return {k: np.asarray(a)[order] for k, a in arrays.items()}

    def allgather_sorted(self, gid: np.ndarray, array: np.ndarray) -> np.ndarray:
        """``array`` of all ranks' particles in gid order, on every rank (collective)."""
        return np.asarray(array)[np.argsort(gid, kind="stable")]

    def first_error(self, error: _T | None) -> _T | None:
        """The first (lowest-rank) non-None ``error`` of all ranks, on every rank.

        Collective: every rank calls it at the same point, so an error found on
        one rank stops all of them together instead of leaving the others waiting.
        """
        return error

    def globalise(self, layers: dict) -> Seam:
        """Give every rank all particles (sorted by gid); returns the seam to use from then on."""
        return self


class Halo:
    """Remote ghosts of one evaluation: owned indices sent to each peer, counts received.

    :meth:`extend` returns per-particle values of the owned particles followed by
    those of the remote ghosts (peers in rank order, each in its send order).
    The serial halo has no peers and :meth:`extend` returns its argument.
    """

    def __init__(
        self,
        seam: StripSeam | None = None,
        peers: Sequence[int] = (),
        send: Sequence[np.ndarray] = (),
        recv: Sequence[int] = (),
    ) -> None:
        self.seam = seam
        self.peers = list(peers)
        self.send = list(send)
        self.recv = [int(c) for c in recv]
        self.n_remote = int(sum(self.recv))

    def extend(self, owned: np.ndarray) -> np.ndarray:
        """``owned`` values followed by the remote ghosts' values."""
        owned = np.asarray(owned)
        if not self.peers:
            return owned
        return np.concatenate([owned, self.seam.exchange(self, owned)])


NO_HALO = Halo()


class SerialSeam(Seam):
    """One process: reductions are identities, there are no remote ghosts."""

    def min(self, value: float) -> float:
        return float(value)

    def max(self, value: float) -> float:
        return float(value)

    def sum(self, value: float) -> float:
        return float(value)

    def max_array(self, array: np.ndarray) -> np.ndarray:
        return np.array(array, dtype=np.float64)

    def gather(self, array: np.ndarray) -> np.ndarray:
        return np.asarray(array)

    def bcast(self, obj: _T) -> _T:
        return obj

    def allgather(self, obj: _T) -> list[_T]:
        return [obj]

    def any(self, flag: bool) -> bool:
        return bool(flag)


class MpiSeam(Seam):
    """MPI implementation (mpi4py).  Reductions are done in rank order on rank 0
    and broadcast, so sums do not depend on the MPI library's reduction tree."""

    def __init__(self, comm: MPI.Comm | None = None) -> None:
        from mpi4py import MPI

        self.MPI = MPI
        self._comm = comm if comm is not None else MPI.COMM_WORLD
        self.rank = self.comm.Get_rank()
        self.size = self.comm.Get_size()

    @property
    def comm(self) -> MPI.Comm:
        return self._comm

    def _ordered(self, value: float, op) -> float:
        values = np.empty(self.size)
        self.comm.Allgather(np.array([float(value)]), values)
        return float(op(values))

    def min(self, value: float) -> float:
        return self._ordered(value, np.min)

    def max(self, value: float) -> float:
        return self._ordered(value, np.max)

    def sum(self, value: float) -> float:
        # left-to-right sum in rank order: the same on every rank, every run
        def ordered_sum(vals):
            s = 0.0
            for x in vals:
                s += x
            return s

        return self._ordered(value, ordered_sum)

    def max_array(self, array: np.ndarray) -> np.ndarray:
        a = np.ascontiguousarray(array, dtype=np.float64)
        out = np.empty_like(a)
        self.comm.Allreduce(a, out, op=self.MPI.MAX)
        return out

    def gather(self, array: np.ndarray) -> np.ndarray | None:
        array = np.ascontiguousarray(array)
        counts = self.comm.gather(array.shape[0], root=0)
        if self.rank == 0:
            tail = array.shape[1:]
            out = np.empty((sum(counts),) + tail, array.dtype)
            per = int(np.prod(tail)) if tail else 1
            self.comm.Gatherv(array, (out, [c * per for c in counts]), root=0)
            return out
        self.comm.Gatherv(array, None, root=0)
        return None

    def bcast(self, obj: _T) -> _T:
        return self.comm.bcast(obj, root=0)

    def allgather(self, obj: _T) -> list[_T]:
        return self.comm.allgather(obj)

    def any(self, flag: bool) -> bool:
        return self.max(1.0 if flag else 0.0) > 0.0

    def abort(self, message: str, code: int = 1) -> None:
        import sys

        sys.stderr.write(f"parsph (rank {self.rank}): {message}\n")
        sys.stderr.flush()
        self.comm.Abort(code)


class ReplicatedSeam(SerialSeam):
    """Several ranks, no domain decomposition yet: every rank runs the whole scene.

    Each rank holds all particles and computes the same numbers (the solver is
    deterministic), so reductions are local; only rank 0 writes.  A strip run
    switches to it at its end (:meth:`Seam.globalise`), so that metrics and plots
    see exactly the serial arrays.
    """

    def __init__(self, inner: MpiSeam):
        self.inner = inner
        self.rank = inner.rank
        self.size = inner.size

    def gather(self, array: np.ndarray) -> np.ndarray | None:
        return np.asarray(array) if self.rank == 0 else None

    def bcast(self, obj: _T) -> _T:
        return self.inner.bcast(obj)

    def allgather(self, obj: _T) -> list[_T]:
        return self.inner.allgather(obj)

    def any(self, flag: bool) -> bool:
        return self.inner.any(flag)

    def output_count(self, n: int) -> int:
        return int(n) if self.rank == 0 else 0

    @property
    def comm(self) -> MPI.Comm:
        return self.inner.comm

    def abort(self, message: str, code: int = 1) -> None:
        self.inner.abort(message, code)


MPI_LAUNCHER_ENV = (
    "PMI_RANK",
    "PMI_SIZE",
    "OMPI_COMM_WORLD_SIZE",
    "PMIX_RANK",
    "SLURM_PROCID",
    "MPI_LOCALNRANKS",
    "HYDI_CONTROL_FD",
)


def launched_by_mpi() -> bool:
    """True when an MPI launcher started this process (no MPI import needed)."""
    return any(k in os.environ for k in MPI_LAUNCHER_ENV)


def make_seam(force_serial: bool = False) -> Seam:
    """The strip decomposition when started by an MPI launcher with more than one rank
    and mpi4py available, else serial."""
    if force_serial or not launched_by_mpi():
        return SerialSeam()
    try:
        seam = MpiSeam()
    except ImportError:
        return SerialSeam()
    if seam.size == 1:
        return SerialSeam()
    from parsph.parallel.strips import StripSeam

    return StripSeam(seam.comm)
