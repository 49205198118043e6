"""Stopping a run cleanly: signals (SIGTERM, SIGUSR1, SIGINT) and a wall-time limit.

A signal only sets a flag; the run loop looks at it at the end of every step,
and all ranks agree on it through the seam (:meth:`Seam.any`), so they write
the same checkpoint and stop after the same step.  A batch system's warning
signal (SLURM ``--signal=USR1@300``, or the SIGTERM at the time limit) thus
ends the run with a checkpoint and status "checkpointed".  So does Ctrl-C
(SIGINT) at a terminal; a second Ctrl-C interrupts at once (KeyboardInterrupt).
"""

from __future__ import annotations

import math
import signal
import time

from numba.core import event

STOP_SIGNALS = ("SIGTERM", "SIGUSR1", "SIGINT")


class _Compiles(event.Listener):
    """Counts Numba compilations (the ``numba:compile`` event; loads from the cache
    are not compilations)."""

    def __init__(self) -> None:
        self.count = 0

    def on_start(self, ev: event.Event) -> None:
        self.count += 1

    def on_end(self, ev: event.Event) -> None:
        pass


_COMPILES: _Compiles | None = None


def compile_count() -> int:
    """How many times Numba has compiled a function in this process since the first
    call (the counter is installed then)."""
    global _COMPILES
    if _COMPILES is None:
        _COMPILES = _Compiles()
        event.register("numba:compile", _COMPILES)
    return _COMPILES.count


def parse_walltime(text: str) -> float:
    """Seconds of a wall time: ``HH:MM:SS``, ``MM:SS``, plain seconds, or with days
    SLURM's ``D-HH``, ``D-HH:MM``, ``D-HH:MM:SS``.

    With a day count the fields are read as SLURM's ``--time`` reads them (``1-12``
    is a day and 12 hours; it was read as a day and 12 seconds).  Without one a plain
    number is seconds, not SLURM's minutes, as ``--walltime-margin``'s."""
    given = text = str(text).strip()
    bad = ValueError(
        f"wall time must be HH:MM:SS, MM:SS, seconds, D-HH, D-HH:MM or D-HH:MM:SS, got {given!r}"
    )
    days = None
    try:
        if "-" in text:
            d, text = text.split("-", 1)
            days = int(d)
        parts = [float(p) for p in text.split(":")]
    except ValueError:
        raise bad from None
    if (days is not None and days < 0) or not 1 <= len(parts) <= 3:
        raise bad
    if not all(0 <= p < math.inf for p in parts):
        raise bad
    if days is not None:  # D-HH[:MM[:SS]]: the first field is hours
        parts = parts + [0.0] * (3 - len(parts))
    seconds = 0.0
    for p in parts:
        seconds = seconds * 60 + p
    return (days or 0) * 86400 + seconds


def _launcher_rank() -> int:
    """This process's MPI rank as the launcher tells it (MPICH/Hydra, Open MPI, SLURM),
    0 if none does."""
    import os

    for key in ("PMI_RANK", "OMPI_COMM_WORLD_RANK", "PMIX_RANK", "SLURM_PROCID"):
        value = os.environ.get(key, "")
        if value.isdigit():
            return int(value)
    return 0


class StopRequest:
    """A flag set by SIGTERM, SIGUSR1 or SIGINT (while :meth:`install` ed), or by hand.

    Use as a context manager: the previous handlers come back on exit.
    """

    def __init__(self) -> None:
        self.signal: str | None = None
        self._old: dict = {}
        #: whether the Ctrl-C notice is printed here: on rank 0 only (every rank of an
        #: ``mpiexec`` job gets the SIGINT, and each printed it); the launcher's rank
        #: variable until the caller knows the seam
        self.say = _launcher_rank() == 0

    @property
    def requested(self) -> bool:
        return self.signal is not None

    def request(self, why: str = "request") -> None:
        self.signal = self.signal or why

    def _handler(self, signum, frame) -> None:
        name = signal.Signals(signum).name
        if name == "SIGINT":
            if self.signal == "SIGINT":  # the second Ctrl-C: do not wait for the step
                raise KeyboardInterrupt
            import sys

            if self.say:
                print(
                    "parsph: Ctrl-C: stopping after this step with a checkpoint "
                    "(Ctrl-C again to interrupt at once)",
                    file=sys.stderr,
                    flush=True,
                )
        self.request(name)

    def install(self) -> StopRequest:
        for name in STOP_SIGNALS:
            sig = getattr(signal, name, None)
            if sig is not None:
                try:
                    self._old[sig] = signal.signal(sig, self._handler)
                except ValueError:  # not the main thread: signals stay as they were
                    pass
        return self

    def uninstall(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old = {}

    def __enter__(self) -> StopRequest:
        return self.install()

    def __exit__(self, *exc) -> None:
        self.uninstall()


class WallClock:
    """Whether the next step and a checkpoint still fit before a wall-time limit.

    Parameters
    ----------
    limit_s : float or None
        Wall-time limit in seconds, counted from ``start`` (None: no limit).
    margin_s : float
        Fixed safety margin in seconds, on top of the estimate.
    start : float, optional
        ``time.monotonic()`` at the job's start (default: now).

    The run stops when ``elapsed + margin_s + 2 * slowest step + 2 * slowest
    checkpoint write`` reaches the limit.  The first step and every step in
    which Numba compiled (a kernel first met mid-run, such as the neighbour
    search's giant split) are left out of the slowest step: compiling happens
    once, and would make the run stop that much too early.
    """

    def __init__(self, limit_s: float | None, margin_s: float = 0.0, start: float | None = None):
        self.limit_s = limit_s
        self.margin_s = float(margin_s)
        self.start = time.monotonic() if start is None else start
        self.step_s = 0.0
        self.write_s = 0.0
        self._steps = 0
        self._last = time.monotonic()
        self._compiles = compile_count()

    def elapsed(self) -> float:
        return time.monotonic() - self.start

    def step_done(self) -> None:
        """Note the end of a step (the first one, and any in which Numba compiled, are
        not counted)."""
        now = time.monotonic()
        compiles = compile_count()
        if self._steps > 0 and compiles == self._compiles:
            self.step_s = max(self.step_s, now - self._last)
        self._steps += 1
        self._last = now
        self._compiles = compiles

    def wrote(self, seconds: float) -> None:
        self.write_s = max(self.write_s, seconds)
        self._last = time.monotonic()

    def near_limit(self) -> bool:
        if self.limit_s is None:
            return False
        need = self.margin_s + 2.0 * self.step_s + 2.0 * self.write_s
        return self.elapsed() + need >= self.limit_s
