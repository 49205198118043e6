"""Progress reporting on rank 0: a one-line bar on a terminal, log lines in batch logs."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Shows simulated time, dt, particles and ETA.

    On a terminal the line is redrawn at most 5 times a second; otherwise a
    log line is printed every ``log_every`` wall seconds (batch logs).
    """

    def __init__(
        self,
        t_end: float,
        enabled: bool = True,
        stream: TextIO | None = None,
        log_every: float = 30.0,
    ) -> None:
        self.t_end = t_end
        self.stream = stream or sys.stdout
        self.enabled = enabled and self.stream is not None  # None: stdout closed (>&-)
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.log_every = log_every
        self.start = time.perf_counter()
        self.last = -1e9
        #: (simulated, wall) time of the first update: the ETA is the pace since then,
        #: so neither the first step's Numba compilation nor a restart's start time
        #: (simulated time already done) enters it
        self.first: tuple[float, float] | None = None

    def update(self, t: float, dt: float, particles: int, steps: int, force: bool = False) -> None:
        """Show the state after a step (at most every 0.2 s on a terminal, else every
        ``log_every`` s; ``force``: now).  The ETA is the remaining simulated time at
        the pace since the first update, unknown (``?``) until that has advanced."""
        if not self.enabled:
            return
        now = time.perf_counter()
        if self.first is None:
            self.first = (t, now)
        if not force and now - self.last < (0.2 if self.tty else self.log_every):
            return
        self.last = now
        frac = min(t / self.t_end, 1.0) if self.t_end > 0 else 1.0
        wall = now - self.start
        eta = self.eta(t, now)
        if self.tty:
            bar = "#" * int(30 * frac)
            self._write(
                f"\r[{bar:<30}] t={t:9.4g}/{self.t_end:.4g} s  dt={dt:.3g} s  "
                f"n={particles}  step {steps}  ETA {eta:>6s} s "
            )
        else:
            self._write(
                f"parsph: t={t:.6g}/{self.t_end:.6g} s ({100 * frac:5.1f} %) dt={dt:.4g} s "
                f"particles={particles} steps={steps} wall={wall:.1f} s eta={eta} s\n"
            )

    def _write(self, text: str) -> None:
        """Write and flush ``text``; a stream that cannot take it (a closed pipe, as
        ``parsph run | head``, or a full log disk) ends the reporting, not the run:
        the error had ended the run with no summary, gauges or snapshot."""
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):  # ValueError: a closed file
            self.enabled = False
            self.tty = False

    def eta(self, t: float, now: float) -> str:
        """Remaining wall time (s, formatted) at the pace since the first update."""
        t0, w0 = self.first if self.first is not None else (t, now)
        if t >= self.t_end:
            return "0.0"
        if not t > t0 or not now > w0:
            return "?"
        left = (now - w0) * (self.t_end - t) / (t - t0)
        return f"{left:.1f}" if left < 1e7 else f"{left:.3g}"  # not 30 digits: 1.42e+32

    def note(self, text: str) -> None:
        """A line of its own (e.g. a checkpoint written), between progress updates."""
        if not self.enabled:
            return
        self._write(("\n" if self.tty else "") + f"parsph: {text}\n")

    def close(self) -> None:
        """End the terminal line."""
        if self.tty:
            self._write("\n")
