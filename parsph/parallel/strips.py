"""Domain decomposition into strips along the channel (README, "Parallel runs").

Rank k owns the particles (of every layer) whose abscissa ``s`` lies in its
strip ``cuts[k] <= s < cuts[k + 1]`` (``cuts[0] = -inf``, ``cuts[P] = +inf``).
For a straight channel ``s`` is one coordinate (the longest side of the
terrain extent); a strip is then a slab of the plane and the distance of a
point to a strip is a true distance in the plane.  For a river, ``s`` is the
arc length of the nearest point of the scene's centre line (a polyline,
``scene.params["centre_line"]``); strips are then curved.

* **Halo.**  Straight strips: a rank's *region* is its strip widened to
  every particle it owns at the time (particles drift out of the strip
  during a step until they migrate).  Every owned particle within ``width``
  of another rank's region is sent to it as a ghost, both layers, with
  buffer-based non-blocking calls (``Isend``/``Irecv`` on NumPy arrays) to
  the ranks whose regions lie within ``width`` of ours: the neighbouring
  strips, and more only if strips are narrower than the halo.  Curved
  strips: distances along ``s`` overstate true distances on the inner bank
  of a bend, so the test is made in the plane: each rank publishes the cells
  (side ``width``, on a grid anchored at the terrain's corner) that hold its
  particles and gauges, and a particle goes to every rank with an occupied
  cell next to (or at) its own cell, which includes every rank that has a
  particle closer than ``width``.  Quantities an owner computes
  for its particles (moments, cross-layer depths) reach the ghosts through
  :meth:`parsph.parallel.seam.Halo.extend` over the same lists.
* **Migration.**  After a step, particles whose ``s`` left the strip move to
  the neighbouring rank in that direction, hop by hop until every particle
  sits on its owner (one hop unless a strip is narrower than a step).
* **Load balance.**  Cuts are placed at quantiles of ``s`` over the particles
  of all layers; when the largest rank holds more than ``1 + imbalance``
  times the mean count, the cuts are recomputed (logged on rank 0) and the
  particles migrate.
* Empty strips and ranks without particles take part in every exchange with
  empty buffers.

Nothing in the physics depends on where the cuts are: every particle sees the
same neighbours in the same canonical order on any number of ranks, so the
results are bitwise those of one rank.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, TypeVar

import numpy as np

from parsph.parallel.seam import NO_HALO, Halo, MpiSeam, ReplicatedSeam, Seam

if TYPE_CHECKING:
    from mpi4py import MPI

log = logging.getLogger("parsph.parallel")

TAG_HALO = 11
TAG_MIGRATE = 12
SKIN = 1.01  # halo widened by 1 %: distances that round to the width still get their ghosts

_T = TypeVar("_T")


def balanced_cuts(s: np.ndarray, parts: int) -> np.ndarray:
    """Cuts ``(parts + 1,)`` that split the abscissae ``s`` into ``parts`` equal counts.

    Inner cuts sit half-way between the two particles on either side of each
    quantile; the outer cuts are infinite, so every point has an owner.
    """
    s = np.sort(np.asarray(s, float))
    n = len(s)
    cuts = np.empty(parts + 1)
    cuts[0], cuts[parts] = -math.inf, math.inf
    for k in range(1, parts):
        i = (k * n) // parts
        if n == 0:
            cuts[k] = 0.0
        elif i <= 0:
            cuts[k] = s[0]
        elif i >= n:
            cuts[k] = math.nextafter(s[-1], math.inf)
        else:
            cuts[k] = 0.5 * (s[i - 1] + s[i]) if s[i] > s[i - 1] else s[i]
    return np.maximum.accumulate(cuts)


def owner(s: np.ndarray, cuts: np.ndarray) -> np.ndarray:
    """Rank owning each abscissa ``s``: the k with ``cuts[k] <= s < cuts[k + 1]``."""
    return np.searchsorted(cuts[1:-1], s, side="right").astype(np.int64)


def centre_line_abscissa(x: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Arc length along the polyline ``line`` (m, 2) of the nearest point to each of ``x``.

    Ties between segments go to the first, so the abscissa is the same on every rank.
    """
    a, b = line[:-1], line[1:]
    d = b - a
    seg = np.sqrt(np.sum(d**2, axis=1))
    s0 = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    rel = x[:, None, :] - a[None, :, :]
    t = np.clip(np.sum(rel * d[None], axis=2) / (seg**2)[None], 0.0, 1.0)
    foot = rel - t[:, :, None] * d[None]
    j = np.argmin(np.sum(foot**2, axis=2), axis=1)
    rows = np.arange(len(x))
    return s0[j] + t[rows, j] * seg[j]


def _dilate(cells: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """Linear cell ids ``cells`` and all their neighbours (3^d block), unique."""
    if len(shape) == 1:
        c = (cells[:, None] + np.arange(-1, 2)[None]).ravel()
        return np.unique(c[(c >= 0) & (c < shape[0])])
    cx, cy = np.divmod(cells, shape[1])
    out = []
    for ox in (-1, 0, 1):
        for oy in (-1, 0, 1):
            gx, gy = cx + ox, cy + oy
            ok = (gx >= 0) & (gx < shape[0]) & (gy >= 0) & (gy < shape[1])
            out.append(gx[ok] * shape[1] + gy[ok])
    return np.unique(np.concatenate(out))


def gap(lo: np.ndarray, hi: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Distance from abscissae ``s`` to the interval ``[lo, hi]`` (0 inside)."""
    return np.maximum(np.maximum(lo - s, s - hi), 0.0)


class StripSeam(MpiSeam):
    """The MPI seam with the strip decomposition behind it.

    ``imbalance``: re-cut when the largest particle count exceeds the mean by
    this fraction.  ``cuts``: the first inner cuts (``size - 1`` abscissae,
    ascending) instead of balanced ones, for tests.  ``stats`` accumulates
    communication time (s), halo ghosts received, particles sent away by
    migration and re-cuts, for benchmarks.
    """

    decomposed = True

    def __init__(
        self,
        comm: MPI.Comm | None = None,
        imbalance: float = 0.10,
        cuts: Sequence[float] | None = None,
    ) -> None:
        super().__init__(comm)
        self.imbalance = imbalance
        self.line: np.ndarray | None = None  # centre line (m, 2), or None: straight axis
        self.anchors = np.empty((0, 1))  # points this rank must see around (its gauges)
        self.lo = None  # lower corner of the terrain extent (cell grid origin)
        self._first_cuts = None if cuts is None else [float(c) for c in cuts]
        if self._first_cuts is not None and len(self._first_cuts) != self.size - 1:
            raise ValueError(f"{self.size} strips need {self.size - 1} cuts")
        self.axis = 0
        self.cuts: np.ndarray | None = None
        self._region = None  # (P, 2) regions of the current evaluation
        self.stats = {"comm_s": 0.0, "halo_recv": 0, "halo_calls": 0, "migrated": 0, "recuts": 0}

    # ------------------------------------------------------------ geometry
    def abscissa(self, x: np.ndarray) -> np.ndarray:
        """Abscissa along the channel of positions ``x`` (n, dim)."""
        x = np.asarray(x, float)
        if self.line is None:
            return x[:, self.axis]
        return centre_line_abscissa(x, self.line)

    def owns(self, points: np.ndarray) -> np.ndarray:
        if self.cuts is None:
            return np.ones(len(points), bool)
        return owner(self.abscissa(np.asarray(points, float)), self.cuts) == self.rank

    # ------------------------------------------------------------ distribution
    def distribute(
        self,
        layers: dict,
        extent: Sequence[tuple[float, float]],
        anchors: np.ndarray | None = None,
        centre_line: Sequence[float] | np.ndarray | None = None,
    ) -> None:
        """Cut the channel (every rank holds every particle) and keep this rank's share.

        ``anchors``: points (the gauges) whose owner must see the particles around
        them; ``centre_line``: polyline of a curved channel (else a straight axis).
        """
        sides = [hi - lo for lo, hi in extent]
        self.axis = int(np.argmax(sides))
        self.lo = np.array([lo for lo, _ in extent], float)
        self.hi = np.array([hi for _, hi in extent], float)
        if centre_line is not None:
            self.line = np.asarray(centre_line, float).reshape(-1, 2)  # flat x0, y0, x1, ...
        s = np.concatenate([self.abscissa(lay.x) for lay in layers.values()])
        if self._first_cuts is None:
            self.cuts = balanced_cuts(s, self.size)
        else:
            self.cuts = np.array([-math.inf] + sorted(self._first_cuts) + [math.inf])
        for lay in layers.values():
            lay.take(np.flatnonzero(owner(self.abscissa(lay.x), self.cuts) == self.rank))
        if anchors is not None and len(anchors):
            self.anchors = np.asarray(anchors, float).reshape(len(anchors), -1)
        if self.is_root:
            along = "the centre line" if self.line is not None else f"axis {self.axis}"
            log.info("strips along %s, cuts %s", along, self.cuts[1:-1].tolist())

    def _regions(self, x: np.ndarray) -> np.ndarray:
        """Every rank's region ``(P, 2)``: its strip widened to the particles it holds."""
        s = self.abscissa(x)
        lo = min(self.cuts[self.rank], float(s.min(initial=math.inf)))
        hi = max(self.cuts[self.rank + 1], float(s.max(initial=-math.inf)))
        out = np.empty((self.size, 2))
        self.comm.Allgather(np.array([lo, hi]), out)
        return out

    # ------------------------------------------------------------ halo
    def halo(self, x: np.ndarray, width: float, near: Sequence[np.ndarray] = ()) -> Halo:
        """Send lists for the owned positions ``x``: every particle within ``width`` of a
        peer's region goes to that peer (collective).  A region covers the peer's
        positions ``near`` too (its other layers': a layer's ghosts serve the other
        layer's particles, the soil under the water's; on curved strips a rank with
        water but no soil near the soil's front got none of another rank's soil there,
        and its water saw no soil under it, river-bend from 0.66 s)."""
        if self.cuts is None:
            return NO_HALO
        t0 = time.perf_counter()
        width = SKIN * width
        every = np.concatenate([x, *near]) if len(near) else x
        if self.line is not None:
            peers, send = self._near_cells(x, every, width)
            return self._halo(peers, send, t0)
        reg = self._regions(every)
        me = reg[self.rank]
        s = self.abscissa(x)
        peers, send = [], []
        for k in range(self.size):
            if k == self.rank:
                continue
            # symmetric test on both sides: the regions lie within the width of each other
            if max(reg[k, 0] - me[1], me[0] - reg[k, 1], 0.0) < width:
                peers.append(k)
                send.append(np.flatnonzero(gap(reg[k, 0], reg[k, 1], s) < width))
        return self._halo(peers, send, t0)

    def _halo(self, peers, send, t0) -> Halo:
        counts = self._swap_counts(peers, [len(i) for i in send], TAG_HALO)
        halo = Halo(self, peers, send, counts)
        self.stats["halo_recv"] += halo.n_remote
        self.stats["halo_calls"] += 1
        self.stats["comm_s"] += time.perf_counter() - t0
        return halo

    def _cell_ids(self, x: np.ndarray, width: float):
        """Cells (side ``width``) of positions ``x``: linear ids, 2D indices, grid shape."""
        shape = np.floor((self.hi - self.lo) / width).astype(np.int64) + 1
        c = np.floor((np.clip(x, self.lo, self.hi) - self.lo) / width).astype(np.int64)
        c = np.minimum(c, shape - 1)
        lin = c[:, 0] * shape[1] + c[:, 1] if x.shape[1] == 2 else c[:, 0]
        return lin, c, shape

    def _near_cells(self, x: np.ndarray, every: np.ndarray, width: float):
        """Peers and send lists of the owned positions ``x`` by the cells occupied by
        ``every`` (``x`` and the rank's other positions) and the gauges: true distances
        in the plane.

        Positions are clipped into the extent first (clipping never lengthens a
        distance), so two points closer than ``width`` sit in the same or in
        adjacent cells.  The relation is symmetric, so both sides agree on peers.
        """
        pts = np.concatenate([every, self.anchors]) if len(self.anchors) else every  # x first
        lin, _, shape = self._cell_ids(pts, width)
        mine = np.unique(lin)
        counts = np.empty(self.size, np.int64)
        self.comm.Allgather(np.array([len(mine)], np.int64), counts)
        everyone = np.empty(int(counts.sum()), np.int64)
        self.comm.Allgatherv(mine, (everyone, counts.tolist()))
        bounds = np.concatenate([[0], np.cumsum(counts)])
        own_lin = lin[: len(x)]
        peers, send = [], []
        for k in range(self.size):
            if k == self.rank:
                continue
            near = _dilate(everyone[bounds[k] : bounds[k + 1]], shape)
            if np.isin(mine, near).any():
                peers.append(k)
                send.append(np.flatnonzero(np.isin(own_lin, near)))
        return peers, send

    def _swap_counts(self, peers, counts, tag) -> list[int]:
        out = [np.zeros(1, np.int64) for _ in peers]
        reqs = [self.comm.Irecv(b, source=p, tag=tag) for b, p in zip(out, peers)]
        sent = [np.array([c], np.int64) for c in counts]
        reqs += [self.comm.Isend(b, dest=p, tag=tag) for b, p in zip(sent, peers)]
        self.MPI.Request.Waitall(reqs)
        return [int(b[0]) for b in out]

    def exchange(self, halo: Halo, owned: np.ndarray) -> np.ndarray:
        """The remote ghosts' values of a per-particle array (owned rows sent to peers)."""
        t0 = time.perf_counter()
        owned = np.asarray(owned)
        tail = owned.shape[1:]
        bufs = [np.empty((c,) + tail, owned.dtype) for c in halo.recv]
        reqs = [
            self.comm.Irecv(b, source=p, tag=TAG_HALO) for b, p in zip(bufs, halo.peers) if len(b)
        ]
        outs = [np.ascontiguousarray(owned[i]) for i in halo.send]
        reqs += [
            self.comm.Isend(b, dest=p, tag=TAG_HALO) for b, p in zip(outs, halo.peers) if len(b)
        ]
        self.MPI.Request.Waitall(reqs)
        self.stats["comm_s"] += time.perf_counter() - t0
        if not bufs:
            return owned[:0]
        return np.concatenate(bufs)

    # ------------------------------------------------------------ migration
    def migrate(self, layers: dict) -> None:
        """Move particles that left the strip to their owners, then re-cut if unbalanced."""
        if self.cuts is None:
            return
        self._migrate(layers)
        counts = np.empty(self.size, np.int64)
        mine = sum(lay.n for lay in layers.values())
        self.comm.Allgather(np.array([mine], np.int64), counts)
        mean = counts.sum() / self.size
        if mean > 0 and counts.max() > (1.0 + self.imbalance) * mean:
            self.recut(layers, counts)

    def recut(self, layers: dict, counts: np.ndarray | None = None) -> None:
        """Balance the cuts on the abscissae of all particles of all layers, then migrate."""
        t0 = time.perf_counter()
        s = np.concatenate([self.abscissa(lay.x) for lay in layers.values()])
        s_all = self._allgatherv(s)
        old = self.cuts
        self.cuts = balanced_cuts(s_all, self.size)
        self.stats["recuts"] += 1
        self.stats["comm_s"] += time.perf_counter() - t0
        if self.is_root:
            log.info(
                "re-cut: counts %s (imbalance %.1f %%), cuts %s -> %s",
                None if counts is None else counts.tolist(),
                0.0 if counts is None else 100.0 * (counts.max() / counts.mean() - 1.0),
                old[1:-1].tolist(),
                self.cuts[1:-1].tolist(),
            )
        self._migrate(layers)

    def _migrate(self, layers: dict) -> None:
        t0 = time.perf_counter()
        while True:
            dest = {k: owner(self.abscissa(lay.x), self.cuts) for k, lay in layers.items()}
            away = sum(int(np.count_nonzero(d != self.rank)) for d in dest.values())
            if self.max(float(away)) == 0.0:
                break
            for name, lay in layers.items():
                self._hop(lay, dest[name])
        self.stats["comm_s"] += time.perf_counter() - t0

    def _hop(self, lay, dest: np.ndarray) -> None:
        """One hop: particles bound for lower ranks go to rank - 1, higher to rank + 1."""
        peers, idx = [], []
        if self.rank > 0:
            peers.append(self.rank - 1)
            idx.append(np.flatnonzero(dest < self.rank))
        if self.rank < self.size - 1:
            peers.append(self.rank + 1)
            idx.append(np.flatnonzero(dest > self.rank))
        counts = self._swap_counts(peers, [len(i) for i in idx], TAG_MIGRATE)
        arrays = lay.arrays()
        got = {k: [] for k in arrays}
        for key, a in arrays.items():
            bufs = [np.empty((c,) + a.shape[1:], a.dtype) for c in counts]
            reqs = [
                self.comm.Irecv(b, source=p, tag=TAG_MIGRATE) for b, p in zip(bufs, peers) if len(b)
            ]
            outs = [np.ascontiguousarray(a[i]) for i in idx]
            reqs += [
                self.comm.Isend(b, dest=p, tag=TAG_MIGRATE) for b, p in zip(outs, peers) if len(b)
            ]
            self.MPI.Request.Waitall(reqs)
            got[key] = bufs
        stay = np.ones(lay.n, bool)
        for i in idx:
            stay[i] = False
        keep = np.flatnonzero(stay)
        for key, a in arrays.items():
            setattr(lay, key, np.ascontiguousarray(np.concatenate([a[keep]] + got[key])))
        self.stats["migrated"] += int(sum(len(i) for i in idx))  # sent

    # ------------------------------------------------------------ gathers
    def _allgatherv(self, a: np.ndarray) -> np.ndarray:
        a = np.ascontiguousarray(a)
        counts = np.empty(self.size, np.int64)
        self.comm.Allgather(np.array([a.shape[0]], np.int64), counts)
        per = int(np.prod(a.shape[1:])) if a.ndim > 1 else 1
        out = np.empty((int(counts.sum()),) + a.shape[1:], a.dtype)
        self.comm.Allgatherv(a, (out, (counts * per).tolist()))
        return out

    def pick(self, values: np.ndarray, mine: np.ndarray) -> np.ndarray:
        values = np.ascontiguousarray(values, dtype=np.float64)
        allv = np.empty((self.size,) + values.shape)
        self.comm.Allgather(values, allv)
        allm = np.empty((self.size, len(mine)), np.bool_)
        self.comm.Allgather(np.ascontiguousarray(mine, np.bool_), allm)
        out = np.full(values.shape, np.nan)
        for g in range(len(mine)):
            ranks = np.flatnonzero(allm[:, g])
            if len(ranks):
                out[g] = allv[ranks[0], g]
        return out

    def ordered_total(self, gid: np.ndarray, values: np.ndarray) -> float:
        g = self.gather(np.asarray(gid, np.int64))
        v = self.gather(np.asarray(values, np.float64))
        total = float(v[np.argsort(g, kind="stable")].sum()) if self.is_root else None
        return float(self.comm.bcast(total, root=0))

    def gather_sorted(self, gid: np.ndarray, arrays: dict) -> dict | None:
        g = self.gather(np.asarray(gid, np.int64))
        got = {k: self.gather(np.asarray(a)) for k, a in arrays.items()}
        if not self.is_root:
            return None
        order = np.argsort(g, kind="stable")
        return {k: a[order] for k, a in got.items()}

    def allgather_sorted(self, gid: np.ndarray, array: np.ndarray) -> np.ndarray:
        g = self._allgatherv(np.asarray(gid, np.int64))
        return self._allgatherv(np.asarray(array))[np.argsort(g, kind="stable")]

    def first_error(self, error: _T | None) -> _T | None:
        flags = np.empty(self.size, np.int64)
        self.comm.Allgather(np.array([0 if error is None else 1], np.int64), flags)
        if not flags.any():
            return None
        first = int(np.argmax(flags))
        return self.comm.bcast(error if self.rank == first else None, root=first)

    def globalise(self, layers: dict) -> Seam:
        """All particles on every rank, sorted by gid; the replicated seam from then on."""
        for lay in layers.values():
            arrays = {k: self._allgatherv(a) for k, a in lay.arrays().items()}
            order = np.argsort(arrays["gid"], kind="stable")
            for k, a in arrays.items():
                setattr(lay, k, np.ascontiguousarray(a[order]))
        self.cuts = None
        return ReplicatedSeam(self)
