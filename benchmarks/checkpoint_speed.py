"""Checkpoint write (and verified read) speed for a large two-layer particle set.

What it measures
----------------
A checkpoint of ``--particles`` particles (default 1e6: 8e5 water and 2e5
soil, 2D: gid, x, v, h, V = 56 bytes a particle, plus a small run state) is
written with :func:`parsph.io.checkpoint.write_checkpoint` into a fresh folder,
``--repeat`` times (default 3; the best and the median are reported), and then
read back with :func:`~parsph.io.checkpoint.read_checkpoint`, which verifies
every checksum.  A write includes creating the temporary file, the data,
flush, fsync of the file, the rename and fsync of the folder.  MB/s counts the
file's bytes.

Writers: ``root`` (rank 0 gathers and writes) always; ``mpio`` (each rank
writes its own rows collectively, h5py's ``driver="mpio"``) when h5py has MPI
and the script runs on several ranks.  Under ``mpiexec -n N`` the particles are
split evenly over the ranks (the ``MpiSeam``, no replication).

Target: a 1e6-particle checkpoint written in <= 5 s on this machine.

Outputs (``--out``, default ``benchmarks/results``): a table on stdout and
``checkpoint_speed.csv`` (rows are appended per configuration: ranks, writer).

How to run
----------
From the repository root::

    python benchmarks/checkpoint_speed.py                      # 1e6 particles, root writer
    mpiexec -n 2 python benchmarks/checkpoint_speed.py         # root writer on 2 ranks
    # the mpio writer: the parallel-HDF5 venv of .ci/build_phdf5.sh and Debian's mpiexec
    PYTHONPATH=$PWD /usr/bin/mpiexec.mpich -n 2 \\
        ~/.cache/parsph/phdf5-venv/bin/python benchmarks/checkpoint_speed.py
"""

from __future__ import annotations

import argparse
import csv
import platform
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_args import add_out, positive_float, positive_int

from parsph.io.checkpoint import (
    mpio_available,
    read_checkpoint,
    synthetic_layers,
    write_checkpoint,
)
from parsph.parallel import make_seam

COLUMNS = [
    "particles",
    "ranks",
    "writer",
    "file_mb",
    "write_best_s",
    "write_median_s",
    "write_mb_per_s",
    "read_verify_s",
    "h5py_mpi",
    "machine",
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--particles", type=positive_float, default=1e6)
    ap.add_argument("--repeat", type=positive_int, default=3)
    ap.add_argument("--dir", type=Path, default=None, help="where to write (default: a tmp dir)")
    add_out(ap)
    args = ap.parse_args(argv)
    seam = make_seam()
    n = int(args.particles)
    if n < 1:
        ap.error(f"argument --particles: {args.particles:g} makes no particle")
    if args.dir is not None and not args.dir.is_dir():
        ap.error(f"argument --dir: {args.dir} is not a directory")
    layers = synthetic_layers(n, seam.rank, seam.size)
    writers = ["root"] + (["mpio"] if seam.size > 1 and mpio_available() else [])
    base = None
    if seam.is_root:
        base = Path(tempfile.mkdtemp(prefix="ckpt-bench-", dir=args.dir))
    base = Path(seam.bcast(str(base)) if seam.size > 1 else base)
    state = {"t": 1.0, "steps": 100, "dt": 1e-3, "volume0": {"water": 1.0, "soil": 1.0}}
    run = {"next_out": 2.0, "gauges": {"t": np.zeros(1000), "values": np.zeros((1000, 4, 4))}}
    rows = []
    for writer in writers:
        times, info = [], None
        for i in range(args.repeat):
            folder = base / f"{writer}-{i}"
            info = write_checkpoint(
                folder,
                seam=seam,
                layers=layers,
                simulation=state,
                run=run,
                scene={"text": "[scene]\n"},
                writer=writer,
            )
            times.append(seam.max(info.seconds))
        read_s = 0.0
        if seam.is_root:
            t0 = time.perf_counter()
            ck = read_checkpoint(info.path)
            read_s = time.perf_counter() - t0
            assert sum(len(lay["gid"]) for lay in ck.layers.values()) == n
            mb = info.nbytes / 1e6
            rows.append(
                {
                    "particles": n,
                    "ranks": seam.size,
                    "writer": writer,
                    "file_mb": round(mb, 2),
                    "write_best_s": round(min(times), 4),
                    "write_median_s": round(statistics.median(times), 4),
                    "write_mb_per_s": round(mb / statistics.median(times), 1),
                    "read_verify_s": round(read_s, 4),
                    "h5py_mpi": mpio_available(),
                    "machine": f"{platform.node()} ({platform.machine()})",
                }
            )
        if seam.size > 1:
            seam.bcast(None)
    if seam.is_root:
        shutil.rmtree(base, ignore_errors=True)
        print(
            f"{'particles':>10} {'ranks':>5} {'writer':>6} {'MB':>7} {'best s':>7} "
            f"{'median s':>8} {'MB/s':>7} {'read+verify s':>13}"
        )
        for r in rows:
            print(
                f"{r['particles']:>10} {r['ranks']:>5} {r['writer']:>6} {r['file_mb']:>7} "
                f"{r['write_best_s']:>7} {r['write_median_s']:>8} {r['write_mb_per_s']:>7} "
                f"{r['read_verify_s']:>13}"
            )
        args.out.mkdir(parents=True, exist_ok=True)
        path = args.out / "checkpoint_speed.csv"
        new = not path.exists()
        with open(path, "a", newline="") as fh:
            w = csv.DictWriter(fh, COLUMNS)
            if new:
                w.writeheader()
            w.writerows(rows)
        print(f"results appended to {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
