"""Result tables of benchmarks and studies: CSV rows and the machine they ran on."""

from __future__ import annotations

import csv
import os
import platform
from pathlib import Path

from parsph.io.summary import atomic_path


def machine_info() -> str:
    """A short description of this machine: processor and number of CPUs."""
    proc = platform.processor() or platform.machine() or "unknown"
    return f"{proc} ({os.cpu_count()} cpus)"


def write_rows_csv(path: Path, rows: list[dict], columns: list[str]) -> Path:
    """Write ``rows`` (dicts) as CSV with a header of ``columns``; floats as ``repr``.

    Keys not in ``columns`` are ignored; missing ones are left empty.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(float(v)) if isinstance(v, float) else v) for k, v in r.items()})
    return path
