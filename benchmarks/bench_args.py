"""Command-line pieces the benchmark scripts share: checked numbers, threads, outputs.

Each script runs as ``python benchmarks/NAME.py`` (so this folder is on ``sys.path``)
and takes what it needs from here, so that a bad value is an argparse message (the
option's name and what it must be), not a traceback, every script that runs parsph
in-process runs one Numba thread unless told otherwise (as ``parsph run``), and
results go where ``--out`` says (default: ``benchmarks/results``, wherever the
script is run from).
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def positive_int(text: str) -> int:
    """An integer >= 1 (argparse ``type``)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be at least 1")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0 (argparse ``type``)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number above 0")
    return value


def positive_floats(text: str) -> list[float]:
    """A comma-separated list of finite numbers > 0 (argparse ``type``)."""
    return [positive_float(s.strip()) for s in text.split(",")]


def positive_ints(text: str) -> list[int]:
    """A comma-separated list of integers >= 1 (argparse ``type``)."""
    return [positive_int(s.strip()) for s in text.split(",")]


def key_value(text: str) -> tuple[str, str]:
    """A ``KEY=VALUE`` pair (argparse ``type``), as ``parsph run --set``."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is not KEY=VALUE")
    return key.strip(), value


def add_threads(ap: argparse.ArgumentParser) -> None:
    """``--threads N``: Numba threads, default 1 (as ``parsph run``)."""
    ap.add_argument(
        "--threads",
        type=positive_int,
        default=1,
        help="Numba threads (default 1, as parsph run: on a busy machine a second "
        "thread that spins while it waits made a run five times slower)",
    )


def add_out(ap: argparse.ArgumentParser) -> None:
    """``--out DIR``: the output folder, default ``benchmarks/results``."""
    ap.add_argument(
        "--out",
        type=Path,
        default=RESULTS,
        help="output folder (default: benchmarks/results)",
    )


def set_threads(n: int) -> int:
    """Set the Numba threads (capped at the pool size); returns the number in use."""
    import numba

    numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))
    return numba.get_num_threads()


def merge_csv(
    path: Path, rows: list[dict], key: tuple[str, ...], old_defaults: dict | None = None
) -> Path:
    """Write ``rows`` into the CSV at ``path``, keeping the rows already there whose
    ``key`` columns no new row has: a run of some cases replaces those cases only
    (a run without ``--fine`` keeps the fine grids' rows), and a case run again
    replaces its row instead of adding a second one.  Key values are compared as
    numbers where they are numbers ('4', '4.0' and 4 are one grid).  ``old_defaults``:
    the value of a key column that rows written before it existed lack.  The columns
    are the new rows' then any others the old rows have; floats as ``repr``, None as
    an empty field, as :func:`parsph.io.tables.write_rows_csv`."""

    def text(v) -> str:
        return "" if v is None else repr(float(v)) if isinstance(v, float) else str(v)

    def same(v):
        try:
            return float(v)
        except (TypeError, ValueError):
            return str(v)

    new = [{k: text(v) for k, v in r.items()} for r in rows]
    old = []
    if path.exists():
        with path.open(newline="") as f:
            old = [
                {k: text(v) for k, v in (old_defaults or {}).items()} | r for r in csv.DictReader(f)
            ]
    columns = list(dict.fromkeys(k for r in new + old for k in r))
    fresh = {tuple(same(r.get(k, "")) for k in key) for r in new}
    kept = [r for r in old if tuple(same(r.get(k, "")) for k in key) not in fresh]
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, restval="")
        w.writeheader()
        w.writerows(new + kept)
    return path
