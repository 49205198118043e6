"""Strong scaling of the strip decomposition and of Numba threads on one machine.

What it measures
----------------
The 2D dam break of ``benchmarks/throughput.py`` (a 6 m x 4 m column of 1 m
deep water at the left end of a closed 16 m x 4 m flat channel) at particle
spacing ``--dx`` (default 0.0109 m: 2.0e5 particles), stepped in three
configurations, each in fresh processes:

* ``1x1``: one rank, one Numba thread (the reference);
* ``1x2``: one rank, two Numba threads (``NUMBA_NUM_THREADS=2``);
* ``2x1``: two MPI ranks, one thread each (``mpiexec -n 2``, strips along x,
  cut through the water column at the particle median, re-cut when the
  imbalance exceeds 10 %).

After ``WARMUP_STEPS`` steps (Numba cache load, buffer growth) all ranks meet
at a barrier and ``--steps`` steps are timed (the slowest rank's wall time).
Reported per configuration: time per step, speed-up and parallel efficiency
against ``1x1`` (efficiency = speed-up / cores used), the halo size (remote
ghosts received per rates evaluation, summed over ranks, both sides of the
cut) and the communication time per step (time inside the strip seam's halo,
migration and re-cut calls, slowest rank; waiting for a slower rank counts as
communication).

The machine is shared, so the wall-clock efficiency depends on the other
load; the CPU time per step (summed over ranks and threads, ``process_time``)
and the *CPU efficiency* (CPU time of ``1x1`` / CPU time of the
configuration) show the work the decomposition adds whatever the load (MPI
waits spin, so waiting counts as CPU time too).

Outputs (in ``--out``, default ``benchmarks/results``): a table on stdout and
``scaling.csv``.  The numbers depend on what else runs on the machine: the
table prints the load average before and after.

How to run
----------
From the repository root, on a quiet machine::

    python benchmarks/scaling.py                    # 2.0e5 particles, 10 steps
    python benchmarks/scaling.py --dx 0.04 --steps 3   # smoke test, about 20 s

Launch lines for the two ways of using two cores (any scene)::

    NUMBA_NUM_THREADS=2 parsph run SCENE --threads 2     # 1 rank x 2 threads
    mpiexec -n 2 parsph run SCENE                       # 2 ranks x 1 thread

Expected run time: about 2 minutes on a quiet 2-core laptop (seeding 2e5
particles per process, 3 + 10 steps per configuration).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from bench_args import positive_float, positive_int

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

WARMUP_STEPS = 3
COLUMNS = [
    "config",
    "ranks",
    "threads",
    "particles",
    "steps",
    "s_per_step",
    "speedup",
    "efficiency",
    "cpu_s_per_step",
    "cpu_efficiency",
    "halo_ghosts_per_eval",
    "comm_s_per_step",
    "recuts",
    "load_before",
    "load_after",
    "machine",
]


def child(dx: float, steps: int) -> dict | None:
    """Time ``steps`` steps on this process's ranks (threads from the environment)."""
    import numba
    from throughput import dam_break_2d

    from parsph.parallel import make_seam
    from parsph.simulation import Simulation

    seam = make_seam()
    comm = getattr(seam, "comm", None)
    sc = dam_break_2d(dx)
    sim = Simulation(sc, seam=seam)
    for _ in range(WARMUP_STEPS):
        sim.step(sc.t_end)
    stats = getattr(seam, "stats", None)
    s0 = dict(stats) if stats else {}
    if comm is not None:
        comm.Barrier()
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        sim.step(sc.t_end)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    s1 = dict(stats) if stats else {}
    comm_s = s1.get("comm_s", 0.0) - s0.get("comm_s", 0.0)
    calls = s1.get("halo_calls", 0) - s0.get("halo_calls", 0)
    ghosts = (s1.get("halo_recv", 0) - s0.get("halo_recv", 0)) / calls if calls else 0.0
    recuts = s1.get("recuts", 0) - s0.get("recuts", 0)
    particles = seam.sum(float(sim.water.n))
    wall, comm_s, cpu = seam.max(wall), seam.max(comm_s), seam.sum(cpu)
    ghosts, recuts = seam.sum(ghosts), seam.max(float(recuts))
    if not seam.is_root:
        return None
    return {
        "ranks": seam.size,
        "threads": numba.get_num_threads(),
        "particles": int(particles),
        "steps": steps,
        "s_per_step": wall / steps,
        "cpu_s_per_step": cpu / steps,
        "halo_ghosts_per_eval": ghosts,
        "comm_s_per_step": comm_s / steps,
        "recuts": int(recuts),
        "t": sim.t,
    }


# ------------------------------------------------------------------ model past this machine
MODEL = {
    "L": 20e3,  # channel length, m
    "B": 500.0,  # channel width, m
    "dx": 1.0,  # particle spacing, m (N = L B / dx^2 = 1e7 water particles)
    "rate": 2.5e5,  # particle-steps/s per core (measured here, one thread, 2D)
    "ghost_cost": 0.15,  # a ghost's work (binning, wall images, copies) / an owned particle's
    "alpha": 2e-6,  # point-to-point and per-stage collective latency, s (InfiniBand)
    "beta": 10e9,  # bandwidth, bytes/s
    "bytes": 208,  # per ghost per step: 2 evaluations x (8 fields + 4 moments + 1 depth) x 8 B
    "msgs": 16,  # messages per neighbour and step (counts, 6 fields, 1 derived, x 2)
    "colls": 14,  # collectives per step (reach, regions, errors, dt, migration)
}


def model_rows(ranks=(16, 64, 256, 1024), p: dict = MODEL) -> list[dict]:
    """Halo volume and step time of strips (and of 2D blocks) for ``ranks`` ranks.

    Halo width w = 1.01 x sum of the layers' reaches (reach = 2 l = 2.6 dx); a
    strip of length L/P gets 2 w B / dx^2 ghosts per evaluation whatever P (the
    cut is as wide as the channel), a block (px x py, the best power-of-2 py)
    gets 2 w (B/py + L/px) / dx^2.  Step time = (owned + ghost_cost x ghosts) / rate
    + 2 x msgs x alpha + bytes x ghosts / beta + colls x alpha x log2 P.
    """
    rows = []
    n_tot = p["L"] * p["B"] / p["dx"] ** 2
    for layers in (1, 2):
        w = 1.01 * layers * 2.6 * p["dx"]
        for P in ranks:
            own = n_tot / P
            strip_g = 2 * w * p["B"] / p["dx"] ** 2

            def block(py, P=P, w=w):  # cross-channel cuts B/py long, along-channel L/px
                px = P // py
                return 2 * w * (p["B"] / py + (p["L"] / px if py > 1 else 0.0)) / p["dx"] ** 2

            py = min((2**k for k in range(int(np.log2(P)) + 1)), key=block)
            px, block_g = P // py, block(py)
            for kind, g, peers in (("strips", strip_g, 2), ("blocks", block_g, 8 if py > 1 else 2)):
                t_comp = (own + p["ghost_cost"] * g) / p["rate"]
                t_comm = (
                    peers * p["msgs"] * p["alpha"]
                    + p["bytes"] * g / p["beta"]
                    + p["colls"] * p["alpha"] * np.log2(P)
                )
                rows.append(
                    {
                        "layers": layers,
                        "ranks": P,
                        "kind": kind if kind == "strips" else f"blocks {px}x{py}",
                        "owned": own,
                        "ghosts": g,
                        "halo_ratio": g / own,
                        "comm_s": t_comm,
                        "step_s": t_comp + t_comm,
                        "efficiency": n_tot / p["rate"] / (P * (t_comp + t_comm)),
                    }
                )
    return rows


def print_model() -> None:
    print(
        f"model: L = {MODEL['L']:.0f} m, B = {MODEL['B']:.0f} m, dx = {MODEL['dx']} m, "
        f"{MODEL['L'] * MODEL['B'] / MODEL['dx'] ** 2:.2g} particles per layer"
    )
    print(
        f"{'layers':>6} {'ranks':>5} {'partition':>15} {'owned':>8} {'ghosts':>7} "
        f"{'ghost/own':>9} {'comm ms':>8} {'step ms':>8} {'effic.':>7}"
    )
    for r in model_rows():
        print(
            f"{r['layers']:>6} {r['ranks']:>5} {r['kind']:>15} {r['owned']:>8.0f} "
            f"{r['ghosts']:>7.0f} {100 * r['halo_ratio']:>8.1f}% {1e3 * r['comm_s']:>8.3f} "
            f"{1e3 * r['step_s']:>8.1f} {100 * r['efficiency']:>6.1f}%"
        )


def run_config(dx: float, steps: int, ranks: int, threads: int) -> dict:
    """Run :func:`child` in fresh processes: ``ranks`` MPI ranks x ``threads`` threads."""
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads))
    cmd = [sys.executable, __file__, "--child", "--dx", repr(dx), "--steps", str(steps)]
    if ranks > 1:
        cmd = [str(Path(sys.executable).parent / "mpiexec"), "-n", str(ranks)] + cmd
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{ranks} x {threads} failed:\n{proc.stderr}")
    line = [s for s in proc.stdout.splitlines() if s.startswith("{")][-1]
    return json.loads(line)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument(
        "--dx", type=positive_float, default=0.0109, help="particle spacing, m (default 0.0109)"
    )
    p.add_argument("--steps", type=positive_int, default=10, help="steps timed (default 10)")
    p.add_argument("--out", type=Path, default=HERE / "results")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--model", action="store_true", help="print the 16-1024 rank model only")
    args = p.parse_args(argv)
    if args.model:
        print_model()
        return 0
    if args.child:
        row = child(args.dx, args.steps)
        if row is not None:
            print(json.dumps(row))
        return 0
    from parsph.io.tables import machine_info, write_rows_csv

    rows = []
    for name, ranks, threads in (("1x1", 1, 1), ("1x2", 1, 2), ("2x1", 2, 1)):
        load0 = os.getloadavg()[0]
        r = run_config(args.dx, args.steps, ranks, threads)
        r.update(config=name, load_before=load0, load_after=os.getloadavg()[0])
        rows.append(r)
    ref = rows[0]["s_per_step"]
    for r in rows:
        r["speedup"] = ref / r["s_per_step"]
        r["efficiency"] = r["speedup"] / (r["ranks"] * r["threads"])
        r["cpu_efficiency"] = rows[0]["cpu_s_per_step"] / r["cpu_s_per_step"]
        r["machine"] = machine_info()
    hdr = (
        f"{'config':>6} {'particles':>9} {'s/step':>8} {'speed-up':>8} {'effic.':>7} "
        f"{'cpu s/step':>10} {'cpu eff.':>8} {'halo/eval':>9} {'comm s/step':>11} "
        f"{'recuts':>6} {'load':>9}"
    )
    print(hdr)
    for r in rows:
        print(
            f"{r['config']:>6} {r['particles']:>9d} {r['s_per_step']:>8.3f} "
            f"{r['speedup']:>8.2f} {100 * r['efficiency']:>6.1f}% "
            f"{r['cpu_s_per_step']:>10.3f} {100 * r['cpu_efficiency']:>7.1f}% "
            f"{r['halo_ghosts_per_eval']:>9.0f} {r['comm_s_per_step']:>11.4f} "
            f"{r['recuts']:>6d} {r['load_before']:>4.1f}-{r['load_after']:<4.1f}"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "scaling.csv"
    write_rows_csv(path, rows, COLUMNS)
    print(f"written {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
