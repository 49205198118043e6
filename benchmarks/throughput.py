"""Stepping throughput of a large 2D dam break, and Numba start-up time.

What it measures
----------------
*Throughput.*  A 2D dam break (a 6 m x 4 m column of 1 m deep water at the left
end of a closed 16 m x 4 m flat channel) is built directly from the scene
dataclasses, with particle spacing ``--dx`` (default 0.0154 m, about 1.0e5
particles).  After 3 warm-up steps (Numba compilation or cache load, neighbour
buffer growth), the wall time of ``--steps`` steps (default 20) is measured and
reported as

* particle-steps/s = particles x steps / wall time,
* particle-steps/s per core = the above / threads,
* neighbour interactions/s = 2 x (neighbour-pair entries of one evaluation) x
  steps / wall time; one step evaluates the rates twice (midpoint rule), and
  the pair count is ``len(sim.work(x, v, h).nbr)`` at the end of the timed steps.

Each thread count (``--threads``, default ``1,2``) runs in a fresh subprocess
with ``NUMBA_NUM_THREADS=k`` (Numba's thread pool is fixed per process); the
subprocess is this script with the hidden option ``--child``, which prints one
JSON line.

*Start-up.*  ``parsph run dam-break-dry --quiet --set scene.t_end=0.01 --out TMP``
is timed as a subprocess twice with ``NUMBA_CACHE_DIR`` set to the same fresh,
empty folder: "cold" (nothing cached, every kernel is compiled) and "cached"
(the kernels are loaded from that cache).  ``--skip-startup`` leaves this out.

Targets: >= 3e5 particle-steps/s on one core; cached start-up <= 5 s.

Outputs (in ``--out``, default ``benchmarks/results``): a table on stdout,
``throughput.csv`` (one row per configuration, with a header row; start-up rows
fill only ``wall_s``) and ``throughput.png`` (bar plots with the targets).

How to run
----------
From the repository root, on a quiet machine::

    python benchmarks/throughput.py                        # 1e5 particles, 20 steps
    python benchmarks/throughput.py --steps 50 --threads 1,2,4
    python benchmarks/throughput.py --dx 0.04 --steps 3    # smoke test

Expected run time
-----------------
About a minute: per thread count, seeding and 3 + 20 steps of 1e5 particles
(about 6-10 s at the target rate, plus Numba compilation if the package's cache
is cold), then the cold start-up run (about 8 s of Numba compilation on a 2-core
laptop) and the cached one (about 1.5 s).  The smoke test (``--dx 0.04 --steps 3``,
1.5e4 particles) takes about 12 s, mostly the cold start-up.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_args import add_out, positive_float, positive_int, positive_ints

from parsph.io.tables import machine_info, write_rows_csv

TARGET_PER_CORE = 3e5  # particle-steps/s on one core
TARGET_CACHED_S = 5.0  # cached start-up, s
WARMUP_STEPS = 3

COLUMNS = [
    "config",
    "threads",
    "particles",
    "steps",
    "wall_s",
    "particle_steps_per_s",
    "particle_steps_per_s_per_core",
    "nbr_pairs_per_eval",
    "interactions_per_s",
    "machine",
]


def dam_break_2d(dx: float):
    """The 2D dam-break scene at particle spacing ``dx``."""
    from parsph.scene import Region, Scene, Terrain, Wall, WaterLayer

    return Scene(
        name="dam-break-2d",
        dim=2,
        t_end=10.0,
        terrain=Terrain(extent=((0.0, 16.0), (0.0, 4.0)), expr="0"),
        water=WaterLayer(
            spacing=dx,
            regions=(Region(kind="box", lo=(0.0, 0.0), hi=(6.0, 4.0), depth=1.0),),
        ),
        walls=(Wall(points=((0.0, 0.0), (16.0, 0.0), (16.0, 4.0), (0.0, 4.0), (0.0, 0.0))),),
    )


def child(dx: float, steps: int) -> dict:
    """Time ``steps`` steps after the warm-up, in this process (threads from the environment)."""
    import numba

    from parsph.simulation import Simulation

    t0 = time.perf_counter()
    sc = dam_break_2d(dx)
    sim = Simulation(sc)
    setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(WARMUP_STEPS):
        sim.step(sc.t_end)
    warm = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.step(sc.t_end)
    wall = time.perf_counter() - t0
    lay = sim.water
    wk = sim.work(lay.x, lay.v, lay.h)
    n, k, pairs = int(lay.n), numba.get_num_threads(), len(wk.nbr)
    return {
        "threads": k,
        "particles": n,
        "steps": steps,
        "wall_s": wall,
        "setup_s": setup,
        "warmup_s": warm,
        "particle_steps_per_s": n * steps / wall,
        "particle_steps_per_s_per_core": n * steps / wall / k,
        "nbr_pairs_per_eval": pairs,
        "interactions_per_s": 2 * pairs * steps / wall,
        "t": sim.t,
    }


def run_child(dx: float, steps: int, threads: int) -> dict:
    """Run :func:`child` in a fresh interpreter with ``NUMBA_NUM_THREADS=threads``."""
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads))
    cmd = [sys.executable, __file__, "--child", "--dx", repr(dx), "--steps", str(steps)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"child with {threads} thread(s) failed:\n{proc.stderr}")
    line = [s for s in proc.stdout.splitlines() if s.startswith("{")][-1]
    return json.loads(line)


def parsph_command() -> list[str]:
    """The ``parsph`` console script of this interpreter (or ``python -m parsph.cli``)."""
    exe = Path(sys.executable).parent / "parsph"
    if exe.exists():
        return [str(exe)]
    found = shutil.which("parsph")
    return [found] if found else [sys.executable, "-m", "parsph.cli"]


def startup_times() -> tuple[float, float]:
    """Wall time of a tiny ``parsph run``: cold (empty Numba cache), then cached."""
    times = []
    with tempfile.TemporaryDirectory(prefix="parsph-bench-") as tmp:
        cache = Path(tmp) / "numba-cache"
        cache.mkdir()
        env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
        for label in ("cold", "cached"):
            cmd = parsph_command() + [
                "run",
                "dam-break-dry",
                "--quiet",
                "--set",
                "scene.t_end=0.01",
                "--out",
                str(Path(tmp) / f"run-{label}"),
            ]
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
            times.append(time.perf_counter() - t0)
            if proc.returncode != 0:
                raise RuntimeError(f"{label} start-up run failed:\n{proc.stderr}")
    return times[0], times[1]


def plot(path: Path, rows: list[dict]) -> Path:
    """Bar plots: particle-steps/s per core by thread count, and start-up wall times."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    step_rows = [r for r in rows if r["config"].startswith("threads")]
    start_rows = [r for r in rows if r["config"].startswith("startup")]
    ncols = 1 + bool(start_rows)
    fig, axes = plt.subplots(1, ncols, figsize=(4.5 * ncols, 4), squeeze=False)
    ax = axes[0, 0]
    labels = [str(r["threads"]) for r in step_rows]
    ax.bar(labels, [r["particle_steps_per_s"] for r in step_rows], label="total", color="C0")
    ax.bar(
        labels,
        [r["particle_steps_per_s_per_core"] for r in step_rows],
        width=0.4,
        label="per core",
        color="C1",
    )
    ax.axhline(TARGET_PER_CORE, color="k", ls="--", lw=1, label="target, one core")
    n = step_rows[0]["particles"] if step_rows else 0
    ax.set_xlabel("Numba threads")
    ax.set_ylabel("particle-steps / s")
    ax.set_title(f"2D dam break, {n} particles", fontsize="medium")
    ax.legend(loc="best", fontsize="small")
    if start_rows:
        ax = axes[0, 1]
        ax.bar(
            [r["config"].removeprefix("startup-") for r in start_rows],
            [r["wall_s"] for r in start_rows],
            color=["C3", "C2"][: len(start_rows)],
        )
        ax.axhline(TARGET_CACHED_S, color="k", ls="--", lw=1, label="target, cached")
        ax.set_ylabel("wall time [s]")
        ax.set_title("start-up: parsph run, t_end = 0.01 s", fontsize="medium")
        ax.legend(loc="best", fontsize="small")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _num(v, fmt: str) -> str:
    return format(v, fmt) if v != "" else "-"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=positive_int, default=20, help="timed steps (default 20)")
    p.add_argument(
        "--dx", type=positive_float, default=0.0154, help="particle spacing, m (default 0.0154)"
    )
    p.add_argument(
        "--threads",
        type=positive_ints,
        default=[1, 2],
        help="comma-separated thread counts (default 1,2)",
    )
    p.add_argument("--skip-startup", action="store_true", help="do not time the start-up")
    add_out(p)
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)

    if args.child:
        print(json.dumps(child(args.dx, args.steps)), flush=True)
        return 0

    machine = machine_info()
    threads = args.threads
    print(f"machine: {machine}", flush=True)
    print(f"2D dam break, dx = {args.dx:g} m, {WARMUP_STEPS} warm-up + {args.steps} timed steps")

    rows: list[dict] = []
    for k in threads:
        res = run_child(args.dx, args.steps, k)
        if not rows:
            print(f"particles n = {res['particles']}\n", flush=True)
        if res["threads"] != k:
            print(f"note: asked for {k} threads, Numba used {res['threads']}")
        rows.append({"config": f"threads={res['threads']}", "machine": machine, **res})
        print(
            f"  threads={res['threads']}: {res['wall_s']:.3f} s "
            f"(setup {res['setup_s']:.2f} s, warm-up {res['warmup_s']:.2f} s)",
            flush=True,
        )
    if not args.skip_startup:
        cold, cached = startup_times()
        for label, wall in (("cold", cold), ("cached", cached)):
            rows.append({"config": f"startup-{label}", "wall_s": wall, "machine": machine})
            print(f"  start-up {label}: {wall:.2f} s", flush=True)

    print()
    head = (
        f"{'config':<16s} {'threads':>7s} {'particles':>9s} {'steps':>5s} {'wall_s':>8s} "
        f"{'p-steps/s':>10s} {'per core':>10s} {'pairs/eval':>10s} {'inter/s':>10s}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        r = {c: r.get(c, "") for c in COLUMNS}
        print(
            f"{r['config']:<16s} {_num(r['threads'], '>7d'):>7s} "
            f"{_num(r['particles'], '>9d'):>9s} {_num(r['steps'], '>5d'):>5s} "
            f"{r['wall_s']:>8.3f} {_num(r['particle_steps_per_s'], '>10.3e'):>10s} "
            f"{_num(r['particle_steps_per_s_per_core'], '>10.3e'):>10s} "
            f"{_num(r['nbr_pairs_per_eval'], '>10d'):>10s} "
            f"{_num(r['interactions_per_s'], '>10.3e'):>10s}"
        )

    print()
    one = [r for r in rows if r.get("threads") == 1]
    if one:
        rate = one[0]["particle_steps_per_s"]
        ok = "met" if rate >= TARGET_PER_CORE else "NOT met"
        print(f"target >= {TARGET_PER_CORE:.0e} particle-steps/s on one core: {rate:.3e} ({ok})")
    cached_rows = [r for r in rows if r["config"] == "startup-cached"]
    if cached_rows:
        wall = cached_rows[0]["wall_s"]
        ok = "met" if wall <= TARGET_CACHED_S else "NOT met"
        print(f"target cached start-up <= {TARGET_CACHED_S:g} s: {wall:.2f} s ({ok})")

    args.out.mkdir(parents=True, exist_ok=True)
    csv_path = write_rows_csv(args.out / "throughput.csv", rows, COLUMNS)
    png = plot(args.out / "throughput.png", rows)
    print(f"\nwrote {csv_path}\nwrote {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
