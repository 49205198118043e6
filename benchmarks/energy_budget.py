"""Energy budget of a run at its checkpoints: which terms of the rates put energy in.

The energy is the one the Lituya scenes report (``parsph.scenes.particle_energies``),

.. math::

    E = \\sum \\rho V \\left(\\tfrac12 |w|^2 + g z_c\\right),

w the along-bed speed (the soil's :math:`|v|/\\cos\\theta`), :math:`z_c` the
particle's column centre (its surface minus h/2).  For each checkpoint this
script prints

* the measured :math:`dE/dt`, the energy change over the next ``--steps`` steps
  over their time, and
* the power of each optional term of the rates: the free-edge term (the surface
  drop at a front, ``water.edge_drop``), the artificial viscosity
  (``numerics.alpha``, ``beta``), the depth relaxations (``soil_relax``,
  ``water_relax``) and the conservative bulk (``numerics.bulk``, against the
  corrected form it replaces).  The power of term T is the rates with it minus
  the rates without it (the same state, that term switched off in
  ``numerics``), weighed by each particle's velocity and depth,

  .. math::

      P_T = \\sum_i \\rho_i V_i \\left(\\frac{v_i\\cdot\\Delta a_i}{\\cos^2\\theta_i}
            + \\frac g2 h_i\\,\\Delta\\frac{d\\ln h_i}{dt}\\right),

  with the particles where it puts in the most.

Every value is per second, in units of the energy released so far (E(0) - E_min
of the run, as ``energy_growth_rel``) when the checkpoint holds it, else in W.
What the terms do not cover (the surface and bed gradients, basal friction,
walls) is the measured rate minus their sum.  One rank; rows are appended to
``benchmarks/results/energy_budget.csv``.

    parsph run lituya --set params.soil_spacing=1 --set params.water_spacing=2 \\
        --checkpoint-every-time 10 --out runs/lituya-double
    python benchmarks/energy_budget.py runs/lituya-double/checkpoints/ckpt_*.h5
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import sys
from pathlib import Path

import numpy as np
from bench_args import RESULTS, add_threads, positive_int, set_threads

from parsph.io.checkpoint import CheckpointError, read_checkpoint
from parsph.run import resolve_checkpoint
from parsph.scenes import particle_energies
from parsph.simulation import Simulation

TERMS = {  # term -> numerics with it switched off
    "edge": {"edge_noise": 1e300},  # clip((|D| l - e0)/e0, 0, 1) = 0
    "viscosity": {"alpha": 0.0, "beta": 0.0},
    "relaxations": {"soil_relax": 0.0, "water_relax": 0.0},
    "bulk": {"bulk": False},
}
OUT = RESULTS / "energy_budget.csv"


def load(path: Path) -> tuple:
    """The checkpoint and a one-rank simulation restored from it."""
    ck = read_checkpoint(path)
    res = resolve_checkpoint(ck)
    sim = Simulation(res.scene, base_dir=res.base_dir)
    sim.restore_state(ck.simulation, ck.layers)
    return ck, sim


def rates_without(sim: Simulation, off: dict) -> dict:
    """The rates of the current state with ``off`` replacing fields of ``numerics``."""
    keep = sim.num
    sim.num = dataclasses.replace(keep, **off)
    try:
        state = {name: (lay.x, lay.v, lay.h) for name, lay in sim.layers.items()}
        return sim.rates(state)
    finally:
        sim.num = keep


def powers(sim: Simulation, full: dict, less: dict) -> dict:
    """Per-particle power of the difference between two sets of rates, per layer."""
    out = {}
    for name, lay in sim.layers.items():
        if not lay.n:
            continue
        da = full[name][0] - less[name][0]
        dl = full[name][1] - less[name][1]
        c2 = sim.cos2(lay.x) if name == "soil" else 1.0
        rho = getattr(sim.scene, name).density
        out[name] = rho * lay.V * (np.sum(lay.v * da, axis=1) / c2 + 0.5 * sim.g * lay.h * dl)
    return out


def budget(path: Path, steps: int, top: int) -> dict:
    ck, sim = load(path)
    st = ck.run.get("scene_state") or {}
    released = st["e0"] - st["e_min"] if "e0" in st else 0.0
    unit = released if released > 0 else 1.0
    state = {name: (lay.x, lay.v, lay.h) for name, lay in sim.layers.items()}
    full = sim.rates(state)
    sets = " ".join(f"{k}={v}" for k, v in sorted(ck.scene["overrides"].items()))
    # the scene's name (a built-in's, or the one a scene file gives): its source is
    # the file's whole text, which filled the column
    run = f"{ck.scene['builtin'] or ck.scene['name']} {sets}".strip()
    row = {"run": run, "checkpoint": path.name, "t": ck.t, "released_J": released}
    per = "in units of the energy released, per s" if released > 0 else "W"
    print(f"{run}, {path.name}: t = {ck.t:.2f} s  ({per})")
    for term, off in TERMS.items():
        if term == "bulk" and not sim.bulk:
            continue
        p = powers(sim, full, rates_without(sim, off))
        total = sum(float(v.sum()) for v in p.values())
        row[f"P_{term}"] = total / unit
        gain = sum(float(v[v > 0].sum()) for v in p.values())
        print(f"  {term:12s} {total / unit:+.3e}   (positive part {gain / unit:+.3e})")
        flat = [(float(v[i]), name, i) for name, v in p.items() for i in np.argsort(v)[-top:]]
        for pi, name, i in sorted(flat, reverse=True)[:top]:
            if pi <= 0.0:
                break
            lay = sim.layers[name]
            li = float(sim.smoothing_length(lay.V[i : i + 1], lay.h[i : i + 1])[0])
            print(
                f"      {name} x = {np.round(lay.x[i], 2)}  h = {lay.h[i]:.3g}  l = {li:.3g}"
                f"  |v| = {np.linalg.norm(lay.v[i]):.3g}  P = {pi / unit:+.2e}"
            )
    names = [n for n, lay in sim.layers.items() if lay.n]

    def layer_energy(n: str) -> float:
        return float(particle_energies(sim, n)[0].sum())

    e0, t0 = {n: layer_energy(n) for n in names}, sim.t
    for _ in range(steps):
        sim.step()
    layer_rate = {n: (layer_energy(n) - e0[n]) / (sim.t - t0) for n in names}
    rate = sum(layer_rate.values())
    row["dEdt_measured"] = rate / unit
    for n in ("water", "soil"):
        row[f"dEdt_{n}"] = layer_rate[n] / unit if n in layer_rate else ""
    rest = rate - sum(row.get(f"P_{k}", 0.0) * unit for k in TERMS)
    row["rest"] = rest / unit
    each = ", ".join(f"{n} {r / unit:+.3e}" for n, r in layer_rate.items())
    print(f"  measured dE/dt over {steps} steps {rate / unit:+.3e} ({each})")
    print(f"  not in the terms {rest / unit:+.3e}")
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+", type=Path)
    ap.add_argument("--steps", type=positive_int, default=20, help="steps for the measured dE/dt")
    ap.add_argument("--top", type=positive_int, default=3, help="particles shown per term")
    ap.add_argument("--csv", type=Path, default=OUT)
    add_threads(ap)
    args = ap.parse_args(argv)
    set_threads(args.threads)
    rows, failed = [], False
    for path in args.checkpoints:
        try:
            rows.append(budget(path, args.steps, args.top))
        except (CheckpointError, OSError) as e:  # a missing or damaged checkpoint
            print(f"energy_budget: {e}", file=sys.stderr)
            failed = True  # the other checkpoints' rows are still written
            continue
    keys = ["run", "checkpoint", "t", "released_J", "dEdt_measured", "dEdt_water", "dEdt_soil"]
    keys += [*[f"P_{k}" for k in TERMS], "rest"]
    args.csv.parent.mkdir(parents=True, exist_ok=True)
    new = not args.csv.exists()
    with args.csv.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        if new:
            w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in keys})
    print(f"appended {len(rows)} rows to {args.csv}")
    return 2 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
