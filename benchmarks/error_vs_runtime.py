"""Error against run time for the validation scenes, at several resolutions.

What it measures
----------------
For each validation scene and at least four particle spacings, the scene is run
in-process (serial, one MPI rank) to its end time and the script records the
scene, spacing, particle count, ranks (1), Numba threads, number of steps, the
wall time of the stepping loop and the scene's error metric:

=================  ==========================  ================================
scene              metric                      spacings (m)
=================  ==========================  ================================
``dam-break-dry``  ``l1_depth_error_rel``      0.08, 0.04, 0.02, 0.01
``dam-break-wet``  ``l1_depth_error_rel``      0.08, 0.04, 0.02, 0.01
``thacker``        ``l1_surface_error_rel``    0.16, 0.08, 0.05, 0.04
``lake-at-rest``   ``max_speed`` (1D)          0.2, 0.1, 0.05, 0.025
``granular-dam-``  ``l1_depth_error_rel``      0.08, 0.04, 0.02, 0.01
``break``          (soil layer, Mangeney)
``bouchut-lake``   ``runout_rel_error``        soil 0.0132, 0.0066, 0.0033,
                   (against seed Table 1,      0.00165 (water 0.02)
                   4.18 m; not an exact
                   solution: it need not
                   converge to 0)
``bouchut-lake-   ``wave_rel_error`` (the     water 0.02, 0.01, 0.005, 0.0025
wave``             same scene, against         (soil 0.0033)
                   Table 1's 0.439 m)
=================  ==========================  ================================

A study's name is its scene's unless it says otherwise (``bouchut-lake-wave``
runs ``bouchut-lake`` and refines the water instead of the soil).

The wall time covers only the stepping loop (``sim.step`` and the scene's
per-step monitoring); scene set-up, particle seeding and the final metrics are
excluded.  Numba compilation is excluded too: each scene is first run once, whole,
at its coarsest spacing (warm-up, untimed) before anything is timed.  A warm-up
of a few steps is not enough: some kernels first run later in a run (a soil
front reaching the water, a film forming), and one of them compiled 5.8 s into
the timed loop of ``bouchut-lake-wave`` at 0.02 m (30.5 s timed from a cold
cache against 11.1 s warm).

Per scene, the observed order of convergence is the least-squares slope of
log(error) against log(spacing) (NaN when fewer than two positive errors).
For ``lake-at-rest`` the "error" is the largest spurious speed, which should be
at round-off level, so its slope is not a convergence order in the usual sense.

Outputs (in ``--out``, default ``benchmarks/results``):

* a fixed-width table on stdout, then the observed orders;
* ``error_vs_runtime.csv``: one row per run, with a header row (the scenes run
  replace their rows; the rows of scenes not run this time stay); columns
  ``scene, spacing, particles, ranks, threads, steps, wall_s, error, metric,
  observed_order, machine`` (``observed_order`` repeats on each row of a scene;
  ``machine`` is the processor name, or the machine type, and the CPU count);
* ``error_vs_runtime.png``: log-log plot of error against wall time, one line
  per scene (:func:`parsph.io.plot_error_vs_runtime`).

How to run
----------
From the repository root, on a quiet machine::

    python benchmarks/error_vs_runtime.py                    # all six scenes
    python benchmarks/error_vs_runtime.py --scenes thacker,dam-break-dry
    python benchmarks/error_vs_runtime.py --quick            # smoke test
    python benchmarks/error_vs_runtime.py --threads 2 --out /tmp/evr

``--quick`` runs only the two coarsest spacings of each scene.  ``--threads``
sets the Numba threads (default 1, like ``parsph run``; at most
``NUMBA_NUM_THREADS``).

Expected run time
-----------------
``--quick``: about 1.5 minutes with the Numba cache warm (the sum of the full
run's rows it runs; its warm-up runs each scene whole at its coarsest
spacing; add about 10 s of Numba compilation when the cache is cold).  Full
benchmark: 5.5 to 7 minutes on one core of the 2-core CI machine with nothing
else running (2026-12-24), 2 to 2.5 of them for
``bouchut-lake-wave`` at 0.0025 m; the finest spacing of each scene dominates
(``dam-break-wet`` at 0.01 m and ``bouchut-lake`` at 0.00165 m most), as the
cost grows like spacing^-2 in 1D and spacing^-3 in 2D.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path

import numpy as np
from bench_args import add_out, add_threads, set_threads

from parsph.io.tables import machine_info, write_rows_csv
from parsph.run import resolve
from parsph.simulation import Simulation

#: study -> (metric key, override key for the spacing, spacings coarse to fine)
SCENES: dict[str, tuple[str, str, tuple[float, ...]]] = {
    "dam-break-dry": ("l1_depth_error_rel", "water.spacing", (0.08, 0.04, 0.02, 0.01)),
    "dam-break-wet": ("l1_depth_error_rel", "water.spacing", (0.08, 0.04, 0.02, 0.01)),
    # spacings that divide the 4 m basin, so that every lattice is centred on it (at
    # 0.06 m it sat 6e-6 m off centre, and its error was twice the coarser 0.08 m's)
    "thacker": ("l1_surface_error_rel", "water.spacing", (0.16, 0.08, 0.05, 0.04)),
    "lake-at-rest": ("max_speed", "params.spacing", (0.2, 0.1, 0.05, 0.025)),
    "granular-dam-break": ("l1_depth_error_rel", "soil.spacing", (0.08, 0.04, 0.02, 0.01)),
    "bouchut-lake": (
        "runout_rel_error",
        "params.soil_spacing",
        (0.0132, 0.0066, 0.0033, 0.00165),
    ),
    "bouchut-lake-wave": (
        "wave_rel_error",
        "params.water_spacing",
        (0.02, 0.01, 0.005, 0.0025),
    ),
}

#: study -> the scene it runs, where the two names differ
SCENE_OF: dict[str, str] = {"bouchut-lake-wave": "bouchut-lake"}

COLUMNS = [
    "scene",
    "spacing",
    "particles",
    "ranks",
    "threads",
    "steps",
    "wall_s",
    "error",
    "metric",
    "observed_order",
    "machine",
]


def run_scene(name: str, overrides: dict[str, str]) -> tuple[Simulation, dict, float]:
    """Run one scene to its end; returns the simulation, its metrics and the loop wall time."""
    r = resolve(name, overrides)
    sim = Simulation(r.scene)
    state = r.builtin.start(sim)
    t_end = r.scene.t_end
    t0 = time.perf_counter()
    while sim.t < t_end:
        sim.step(t_end)
        r.builtin.on_step(sim, state)
    wall = time.perf_counter() - t0
    metrics, _ = r.builtin.metrics(sim, state)
    return sim, metrics, wall


def observed_order(spacings, errors) -> float:
    """Least-squares slope of log(error) against log(spacing) over the positive errors."""
    pts = [(s, e) for s, e in zip(spacings, errors) if math.isfinite(e) and e > 0 and s > 0]
    if len(pts) < 2 or len({s for s, _ in pts}) < 2:
        return math.nan
    s, e = np.log(np.array(pts, float)).T
    return float(np.polyfit(s, e, 1)[0])


def fmt_row(row: dict) -> str:
    return (
        f"{row['scene']:<18s} {row['spacing']:>8.4g} {row['particles']:>9d} {row['steps']:>7d} "
        f"{row['wall_s']:>9.3f} {row['error']:>11.4e}  {row['metric']}"
    )


HEADER = (
    f"{'scene':<18s} {'spacing':>8s} {'particles':>9s} {'steps':>7s} "
    f"{'wall_s':>9s} {'error':>11s}  metric"
)


def read_rows(path: Path) -> list[dict]:
    """The rows of an earlier table at ``path`` (none if there is none)."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--scenes",
        default=",".join(SCENES),
        help=f"comma-separated scenes (default: {','.join(SCENES)})",
    )
    p.add_argument("--quick", action="store_true", help="only the two coarsest spacings")
    add_out(p)
    add_threads(p)
    args = p.parse_args(argv)

    names = [s.strip() for s in args.scenes.split(",") if s.strip()]
    unknown = [s for s in names if s not in SCENES]
    if unknown:
        p.error(f"unknown scene(s) {', '.join(unknown)}; known: {', '.join(SCENES)}")
    if not names:
        p.error(f"argument --scenes: no scene named; known: {', '.join(SCENES)}")

    threads = set_threads(args.threads)
    machine = machine_info()
    print(f"machine: {machine}; ranks 1, threads {threads}", flush=True)

    # Warm-up: compile every Numba kernel each scene uses before timing anything, by
    # running it whole at its coarsest spacing (some kernels first run late in a run)
    t0 = time.perf_counter()
    for name in names:
        _, key, spacings = SCENES[name]
        run_scene(SCENE_OF.get(name, name), {key: str(spacings[0])})
    print(f"warm-up (Numba compile or cache load): {time.perf_counter() - t0:.1f} s\n", flush=True)

    print(HEADER)
    print("-" * len(HEADER), flush=True)
    rows: list[dict] = []
    for name in names:
        metric, key, spacings = SCENES[name]
        if args.quick:
            spacings = spacings[:2]
        for dx in spacings:
            sim, metrics, wall = run_scene(SCENE_OF.get(name, name), {key: str(dx)})
            row = {
                "scene": name,
                "spacing": dx,
                "particles": sim.particle_count(),
                "ranks": 1,
                "threads": threads,
                "steps": int(sim.steps),
                "wall_s": wall,
                "error": float(metrics[metric]),
                "metric": metric,
                "machine": machine,
            }
            rows.append(row)
            print(fmt_row(row), flush=True)

    print("\nobserved order of convergence (slope of log error vs log spacing):")
    for name in names:
        sub = [r for r in rows if r["scene"] == name]
        order = observed_order([r["spacing"] for r in sub], [r["error"] for r in sub])
        for r in sub:
            r["observed_order"] = order
        print(f"  {name:<18s} {order:7.3f}  ({SCENES[name][0]}, {len(sub)} spacings)")

    args.out.mkdir(parents=True, exist_ok=True)
    csv_file = args.out / "error_vs_runtime.csv"
    # the scenes run replace their rows; the other scenes' rows already there stay
    # (a run of one scene, or --quick, had replaced the whole table and its plot)
    kept = [r for r in read_rows(csv_file) if r["scene"] not in names]
    every = kept + rows
    csv_path = write_rows_csv(csv_file, every, COLUMNS)
    from parsph.io import plot_error_vs_runtime

    png = plot_error_vs_runtime(args.out / "error_vs_runtime.png", every)
    if kept:
        print(f"\nkept the rows of {', '.join(dict.fromkeys(r['scene'] for r in kept))}")
    print(f"\nwrote {csv_path}\nwrote {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
