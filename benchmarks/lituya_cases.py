"""Lituya cases A and B (seed Figs. 9 and 11): absorbing boundary against a long flat floor.

Runs ``lituya-open`` (case A) and ``lituya-flat`` (case B) in-process, compares the
free surface at the gauge (x = 885 m) up to the end of the run, checks that no
wave reflected at case B's far wall can be back before then, prints the RMS
difference relative to the peak (issue 5: <= 5 %) and writes
``benchmarks/results/lituya_cases.png`` (Fig. 11) and ``lituya_cases.csv``.

    python benchmarks/lituya_cases.py [--set params.soil_spacing=4 ...]
"""

from __future__ import annotations

import argparse
import csv
import sys
import time

import numpy as np
from bench_args import add_out, add_threads, key_value, set_threads

from parsph.io.plots import plot_gauges
from parsph.run import resolve
from parsph.scenes.lituya import gauge_difference, return_time
from parsph.simulation import Simulation


def run_case(name: str, sets: dict) -> tuple[np.ndarray, dict, dict, float]:
    r = resolve(name, sets)
    sim = Simulation(r.scene)
    state = r.builtin.start(sim)
    t0 = time.perf_counter()
    speed = 0.0
    while sim.t < r.scene.t_end:
        sim.step(r.scene.t_end)
        r.builtin.on_step(sim, state)
        speed = max(speed, float(np.abs(sim.water.v).max(initial=0.0)))
    m, _ = r.builtin.metrics(sim, state)
    m["water_speed_max"] = speed
    return np.array(state["gauge_x_series"]), m, r.scene.params, time.perf_counter() - t0


def compare(sets: dict) -> dict:
    a, ma, pa, wa = run_case("lituya-open", sets)
    b, mb, pb, wb = run_case("lituya-flat", sets)
    t_ret = return_time(pb, mb["max_wave_height_m"], mb["water_speed_max"])
    t_stop = min(a[-1, 0], b[-1, 0], t_ret)
    return {"a": a, "b": b, "t_stop": t_stop, "t_return": t_ret,
            "rms_rel": gauge_difference(a, b, t_stop), "wall_a": wa, "wall_b": wb}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", type=key_value)
    add_out(ap)
    add_threads(ap)
    a = ap.parse_args(argv)
    set_threads(a.threads)
    sets = dict(a.set)
    c = compare(sets)
    print(f"case A {c['wall_a']:.1f} s, case B {c['wall_b']:.1f} s (wall)")
    print(f"compared up to t = {c['t_stop']:.1f} s after impact "
          f"(a reflection from case B's wall could be back at {c['t_return']:.0f} s)")  # fmt: skip
    print(f"RMS(A - B) / peak(B) = {c['rms_rel']:.4f}  (issue 5: <= 0.05)")
    out = a.out
    out.mkdir(parents=True, exist_ok=True)
    plot_gauges(out / "lituya_cases.png", c["b"][:, 0],
                {"case B (flat floor)": c["b"][:, 1],
                 "case A (absorbing)": np.interp(c["b"][:, 0], c["a"][:, 0], c["a"][:, 1])},
                "free surface at x = 885 m (m)")  # fmt: skip
    with (out / "lituya_cases.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["case", "t_s", "eta_m"])
        for label, s in (("A", c["a"]), ("B", c["b"])):
            w.writerows([label, f"{t:.4f}", f"{e:.4f}"] for t, e in s)
    return 0 if c["rms_rel"] <= 0.05 else 1


if __name__ == "__main__":
    sys.exit(main())
