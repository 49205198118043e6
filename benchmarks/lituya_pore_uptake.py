"""Lituya Bay: an experiment outside the model, a dry slide that fills its pores from the basin.

The experiment's slide is a dry granulate (bulk 1610 kg/m^3, porosity 39 %,
DESIGN.md section 9); under water its pores fill.  parsph's soil layer has one
density and exchanges no mass with the water, so this script adds the exchange
between steps, from outside the solver, to measure what it would do to the five
numbers before anyone builds it into the model (CHANGELOG "Known gaps"):

* every soil particle starts with its pore volume phi V_s (m^2 per metre of width)
  empty; while water lies above it (the water's depth interpolated at it,
  :meth:`parsph.simulation.Simulation.sample`, above 1 mm) it fills at the rate
  dP/dt = -P / tau (``--tau``: the rate no source gives; 0 fills as fast as the
  water allows), taking the water from the water particles within their kernel
  reach, in proportion to V_w W, from particles at least 1 m deep, at most 10 % of
  a particle's volume per step (scaled down where several soil particles ask);
* the water taken keeps its velocity: each soil particle's momentum (its true
  mass 1610 V_s plus the water it holds) gains what the water loses, so momentum
  is conserved between the layers; a water particle that gives keeps its area
  (V and h scaled together) at that moment, but the depth relaxations then shrink
  it in place (README "Lituya Bay": to 0.4 % of its volume, the step 17 times
  shorter at tau = 2 s), a crude stand-in for water flowing into the pores;
* the solver runs the whole soil layer at the saturated density
  1610 + 0.39 x 1000 = 2000 kg/m^3 (r = 0.5): in air the soil's equations do not
  depend on its density, under water its pores are full (or filling).

Modes (``--modes``): ``dry`` (the scene's defaults), ``saturated`` (2000 kg/m^3,
no exchange: row ``saturated`` of ``lituya_sensitivity.py``), ``uptake`` (both
the momentum and the water's volume exchanged), ``momentum`` (the momentum only,
the water's volume left), ``drain`` (the water's volume only).  Prints a table
and writes ``lituya_pore_uptake.csv`` in ``--out`` (default ``benchmarks/results``).

    python benchmarks/lituya_pore_uptake.py --modes uptake momentum drain --tau 2
"""

from __future__ import annotations

import argparse
import csv
import math
import time

import numpy as np
from bench_args import add_out, add_threads, key_value, positive_float, set_threads

RHO_W, RHO_DRY, POROSITY = 1000.0, 1610.0, 0.39
KEYS = ("impact_velocity_mps", "max_wave_height_m", "t_max_wave_s", "wave_height_885m_m",
        "runup_m")  # fmt: skip
MODES = ("dry", "saturated", "uptake", "momentum", "drain")
GIVE_DEPTH = 1.0  # m: no water is taken from thinner water (films, shorelines)
GIVE_SHARE = 0.1  # at most this share of a water particle's volume per step
WET = 1e-3  # m of water above a soil particle for its pores to fill


class PoreUptake:
    """The exchange between steps (module docstring); ``exchange_momentum`` and
    ``exchange_volume`` switch its two halves."""

    def __init__(self, sim, tau: float, exchange_momentum: bool, exchange_volume: bool):
        self.sim, self.tau = sim, tau
        self.momentum, self.volume = exchange_momentum, exchange_volume
        soil = sim.soil
        self.empty = POROSITY * soil.V.copy()  # pore volume still empty, by gid below
        self.mass = RHO_DRY * soil.V.copy()  # the true mass
        self.gid = soil.gid.copy()
        self.taken = 0.0

    def _mine(self, soil):
        """Indices of this state's soil particles in the arrays kept at the start."""
        order = np.argsort(self.gid)
        return order[np.searchsorted(self.gid[order], soil.gid)]

    def __call__(self) -> None:
        sim, soil, water = self.sim, self.sim.soil, self.sim.water
        k = self._mine(soil)
        h_above = sim.sample(soil.x, "water")[:, 1]
        fill = np.flatnonzero((self.empty[k] > 0.0) & (np.nan_to_num(h_above) > WET))
        if len(fill) == 0:
            return
        rate = 1.0 if self.tau == 0.0 else -math.expm1(-sim.dt / self.tau)
        want = rate * self.empty[k[fill]]
        lw = sim.smoothing_length(water.V, water.h)
        d = np.abs(soil.x[fill, :1] - water.x[None, :, 0])  # (fill, water)
        w = water.V * np.maximum(1.0 - d / (2.0 * lw), 0.0) * (water.h >= GIVE_DEPTH)
        total = w.sum(axis=1)
        ok = total > 0.0
        ask = np.zeros_like(w)
        ask[ok] = want[ok, None] * w[ok] / total[ok, None]
        asked = ask.sum(axis=0)
        scale = np.minimum(1.0, GIVE_SHARE * water.V / np.where(asked > 0.0, asked, 1.0))
        give = ask * scale[None, :]  # (fill, water) m^2
        got = give.sum(axis=1)
        if self.momentum:
            p = self.mass[k[fill]] * soil.v[fill, 0] + RHO_W * (give @ water.v[:, 0])
            self.mass[k[fill]] += RHO_W * got
            soil.v[fill, 0] = p / self.mass[k[fill]]
        if self.volume:
            lost = give.sum(axis=0)
            keep = (water.V - lost) / water.V
            water.V[:] = water.V - lost
            water.h[:] = water.h * keep
        self.empty[k[fill]] -= got
        self.taken += float(got.sum())


def run_mode(mode: str, tau: float, sets: dict) -> dict:
    from parsph.run import resolve
    from parsph.simulation import Simulation

    sets = dict(sets)
    if mode != "dry":
        sets["params.density"] = str(RHO_DRY + POROSITY * RHO_W)
    r = resolve("lituya", sets)
    sim = Simulation(r.scene)
    state = r.builtin.start(sim)
    hook = None
    if mode in ("uptake", "momentum", "drain"):
        hook = PoreUptake(sim, tau, mode != "drain", mode != "momentum")
    v0 = float(sim.water.V.sum())
    t0 = time.perf_counter()
    while sim.t < r.scene.t_end:
        sim.step(r.scene.t_end)
        if hook is not None:
            hook()
        r.builtin.on_step(sim, state)
    m, _ = r.builtin.metrics(sim, state)
    row = {"mode": mode, "tau_s": tau if hook else math.nan}
    row |= {k: float(m[k]) for k in KEYS}
    row["pore_filled_rel"] = hook.taken / float(POROSITY * sim.soil.V.sum()) if hook else 0.0
    row["water_volume_change_m2"] = float(sim.water.V.sum()) - v0
    row["settings"] = " ".join(f"{k}={v}" for k, v in sets.items())
    row["wall_s"] = time.perf_counter() - t0
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    ap.add_argument(
        "--tau", type=float, nargs="+", default=[2.0],
        help="pore-filling time constants, s (0: as fast as the water allows)",
    )  # fmt: skip
    ap.add_argument("--t-end", type=positive_float, default=40.0)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", type=key_value)
    add_out(ap)
    add_threads(ap)
    a = ap.parse_args(argv)
    if any(t < 0 or not math.isfinite(t) for t in a.tau):
        ap.error("--tau: time constants must be finite and >= 0")
    set_threads(a.threads)
    sets = {"params.t_end": str(a.t_end)} | dict(a.set)
    out = a.out / "lituya_pore_uptake.csv"
    rows = []
    for mode in a.modes:
        for tau in a.tau if mode in ("uptake", "momentum", "drain") else [math.nan]:
            rows.append(run_mode(mode, tau, sets))
            r = rows[-1]
            cols = " ".join(f"{r[k]:8.1f}" for k in KEYS)
            tail = f"filled {r['pore_filled_rel']:.3f}  {r['wall_s']:6.1f} s"
            print(f"{mode:>10} tau {tau:4.1f} s {cols}  {tail}", flush=True)
            out.parent.mkdir(parents=True, exist_ok=True)
            with out.open("w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(rows[0]))
                w.writeheader()
                w.writerows(rows)
    print("experiment (Fritz 2001): impact 110, max wave > 200, t 11, 885 m 152, run-up 524")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
