"""Run summary (``summary.json``) writing and reading.

The summary is plain JSON with sorted keys and an indent of 2. Numpy scalars and arrays
are converted to Python numbers and lists. Non-finite floats (NaN, +inf, -inf) are not
valid JSON and are written as ``null``; they read back as ``None``.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

SUMMARY_NAME = "summary.json"
VALID_STATUS = ("completed", "checkpointed", "failed")


def to_jsonable(obj: Any) -> Any:
    """Convert an object tree to plain JSON-serialisable Python objects.

    Parameters
    ----------
    obj : Any
        Nested dicts, lists, tuples, numpy scalars/arrays, paths, strings and numbers.

    Returns
    -------
    Any
        Equivalent tree of ``dict``/``list``/``str``/``int``/``float``/``bool``/``None``.
        Non-finite floats become ``None`` (written as JSON ``null``).
    """
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"cannot convert {type(obj).__name__} to JSON")


def _atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (temp file in same dir, fsync, replace),
    readable as any file the user makes (mode 0666 less the umask: ``mkstemp``'s own
    0600 left ``summary.json`` and the ``.pvd`` unreadable to a cluster group)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary name beside ``path`` (with its suffix) to write the file to: renamed
    to ``path`` when the block completes, removed when it raises.

    A file a full disk cuts off is then never left under its own name, nor put in
    place of an earlier whole one (a restart into its run's folder rewrote
    ``gauges.csv`` cut off mid-number over the complete one of the run before)."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_summary(out_dir: Path, summary: dict) -> Path:
    """Write ``out_dir/summary.json`` atomically.

    Parameters
    ----------
    out_dir : Path
        Output directory (created if missing).
    summary : dict
        Summary dictionary, e.g. from :func:`make_summary`. Numpy values are converted;
        NaN and infinities are written as ``null``.

    Returns
    -------
    Path
        Path of the written file.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / SUMMARY_NAME
    text = json.dumps(to_jsonable(summary), sort_keys=True, indent=2, allow_nan=False)
    _atomic_write_text(path, text + "\n")
    return path


def read_summary(out_dir: Path) -> dict:
    """Read ``out_dir/summary.json``.

    Parameters
    ----------
    out_dir : Path
        Directory containing ``summary.json`` (or the path of the file itself).

    Returns
    -------
    dict
        Parsed summary; values written as ``null`` are ``None``.
    """
    path = Path(out_dir)
    if path.is_dir():
        path = path / SUMMARY_NAME
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def _metric_value(value: Any) -> float | dict[str, float] | None:
    """Normalise a metric: a float or a dict of floats (per layer); None (written
    ``null``, as a non-finite value) for what a run did not measure (the time of a
    run-up that has not happened yet)."""
    if value is None:
        return None
    if isinstance(value, Mapping):
        return {str(k): float(v) for k, v in value.items()}
    return float(value)


def make_summary(
    *,
    scene: str,
    version: str,
    ranks: int,
    threads: int,
    particles: dict[str, int],
    steps: int,
    t_end: float,
    wall_s: float,
    status: str,
    metrics: dict,
    references: dict,
    message: str | None = None,
) -> dict:
    """Build a run summary dictionary.

    Parameters
    ----------
    scene : str
        Scene name.
    version : str
        parsph version string.
    ranks, threads : int
        Number of MPI ranks and threads per rank.
    particles : dict[str, int]
        Particle count per layer.
    steps : int
        Number of time steps taken.
    t_end : float
        Final simulated time [s].
    wall_s : float
        Wall-clock time [s].
    status : str
        One of ``"completed"``, ``"checkpointed"``, ``"failed"``.
    metrics : dict
        Metric name -> float, or -> dict layer -> float (e.g. ``mass_rel_change``).
    references : dict
        Metric name -> reference value / threshold dict.
    message : str, optional
        Free-text message (e.g. failure reason); included under ``"message"`` if given.

    Returns
    -------
    dict
        Summary with keys scene, version, ranks, threads, particles, steps, t_end, wall_s,
        particle_steps_per_s, status, metrics, references (and optionally message).

    Raises
    ------
    ValueError
        If ``status`` is not valid.
    """
    if status not in VALID_STATUS:
        raise ValueError(f"status must be one of {VALID_STATUS}, got {status!r}")
    counts = {str(k): int(v) for k, v in particles.items()}
    wall = float(wall_s)
    pps = sum(counts.values()) * int(steps) / wall if wall > 0 else 0.0
    summary = {
        "scene": str(scene),
        "version": str(version),
        "ranks": int(ranks),
        "threads": int(threads),
        "particles": counts,
        "steps": int(steps),
        "t_end": float(t_end),
        "wall_s": wall,
        "particle_steps_per_s": float(pps),
        "status": status,
        "metrics": {str(k): _metric_value(v) for k, v in metrics.items()},
        "references": to_jsonable(references),
    }
    if message is not None:
        summary["message"] = str(message)
    return summary
