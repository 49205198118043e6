"""Run a scene to its end under a given seam and return its final state, sorted by gid.

Used by the decomposition tests (tests/test_strips.py): in-process under
``mpiexec -n 2 pytest``, and as a script for 3 and 4 ranks::

    mpiexec -n 3 python tests/strip_cases.py SCENE OUT.npz KEY=VALUE ...
"""

from __future__ import annotations

import sys

import numpy as np

from parsph.parallel import SerialSeam
from parsph.run import resolve
from parsph.simulation import Simulation

CASES = {
    # 1D, both layers: the soil slides into the lake, particles of both layers cross cuts
    "bouchut-lake": {
        "params.soil_spacing": "0.02",
        "params.water_spacing": "0.05",
        "params.length": "10",
        "scene.t_end": "0.5",
    },
    # 2D water, moving shoreline, walls all round
    "thacker": {"water.spacing": "0.1", "params.periods": "0.15"},
    # 2D, both layers, curved strips along the centre line of a 90 degree bend
    "river-bend": {"scene.t_end": "0.3"},
}


def final_state(name: str, sets: dict, seam=None, threads: int | None = None) -> dict:
    """Every field of every layer (sorted by gid), t, steps and the metrics, on every rank."""
    import numba

    seam = seam or SerialSeam()
    r = resolve(name, sets)
    old = numba.get_num_threads()
    if threads:
        numba.set_num_threads(threads)
    try:
        sim = Simulation(r.scene, seam=seam)
        state = r.builtin.start(sim)
        gauges = np.asarray([g.position for g in r.scene.gauges]).reshape(-1, sim.dim)
        samples = [sim.sample(gauges)] if len(gauges) else []
        while sim.t < r.scene.t_end:
            sim.step(r.scene.t_end)
            r.builtin.on_step(sim, state)
            if len(gauges):
                samples.append(sim.sample(gauges))
        stats = {k: sim.seam.sum(float(v)) for k, v in getattr(sim.seam, "stats", {}).items()}
        sim.globalise()
        metrics, _ = r.builtin.metrics(sim, state)
    finally:
        numba.set_num_threads(old)
    out = {"t": np.array(sim.t), "steps": np.array(sim.steps)}
    for lname, lay in sim.layers.items():
        for k, a in lay.sort_by_gid().items():
            out[f"{lname}.{k}"] = a
    if samples:
        out["gauges"] = np.array(samples)
    out["metrics"] = np.array(repr(metrics))
    out["recuts"] = np.array(stats.get("recuts", 0))
    out["migrated"] = np.array(stats.get("migrated", 0))
    return out


def differences(a: dict, b: dict) -> list[str]:
    """Keys whose arrays are not bitwise equal (NaN equal to NaN in the same place)."""
    bad = []
    for k in sorted(set(a) | set(b)):
        if k in ("recuts", "migrated"):
            continue
        if k not in a or k not in b:
            bad.append(k)
        elif not np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"):
            bad.append(k)
    return bad


if __name__ == "__main__":
    from parsph.parallel import make_seam

    scene, path = sys.argv[1], sys.argv[2]
    from parsph.parallel.strips import StripSeam

    threads, opts = None, {}
    sets = dict(CASES.get(scene, {}))
    for arg in sys.argv[3:]:
        k, v = arg.split("=", 1)
        if k == "threads":
            threads = int(v)
        elif k == "cuts":
            opts["cuts"] = [float(c) for c in v.split(",")]
        elif k == "imbalance":
            opts["imbalance"] = float(v)
        else:
            sets[k] = v
    seam = make_seam()
    if isinstance(seam, StripSeam) and opts:
        seam = StripSeam(seam.comm, **opts)
    res = final_state(scene, sets, seam=seam, threads=threads)
    if seam.is_root:
        np.savez(path, **res)
