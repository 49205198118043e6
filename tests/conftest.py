"""Shared test helpers: run a built-in scene in-process at a chosen resolution."""

from __future__ import annotations

import os

import numba
import numpy as np
import pytest

from parsph.run import resolve
from parsph.simulation import Simulation


def pytest_addoption(parser):
    parser.addoption(
        "--run-studies",
        action="store_true",
        help="also run the resolution studies of known gaps (marker 'study'; minutes each)",
    )


def pytest_collection_modifyitems(config, items):
    if config.getoption("--run-studies") or os.environ.get("PARSPH_RUN_STUDIES") == "1":
        return
    skip = pytest.mark.skip(reason="a resolution study of a known gap: --run-studies runs it")
    for item in items:
        if "study" in item.keywords:
            item.add_marker(skip)


def pytest_configure(config):
    # under pytest-xdist each worker process takes a core: one Numba thread each, so
    # that two workers on two cores do not run four threads (tests that compare
    # thread counts set their own)
    if os.environ.get("PYTEST_XDIST_WORKER"):
        numba.set_num_threads(1)


def simulate(name: str, **sets):
    """Run built-in scene ``name`` with ``--set`` style overrides; returns (sim, metrics)."""
    r = resolve(
        name, {k: str(v).lower() if isinstance(v, bool) else str(v) for k, v in sets.items()}
    )
    sim = Simulation(r.scene)
    state = r.builtin.start(sim)
    while sim.t < r.scene.t_end:
        sim.step(r.scene.t_end)
        r.builtin.on_step(sim, state)
    metrics, refs = r.builtin.metrics(sim, state)
    return sim, metrics, refs


def off_dem_scene(folder):
    """A 2D scene on a 3 m x 3 m DEM with no walls: the water spreads past the grid's
    edge within a few steps.  Writes ``flat.asc`` and ``off.toml`` into ``folder``."""
    (folder / "flat.asc").write_text(
        "ncols 3\nnrows 3\nxllcorner 0\nyllcorner 0\ncellsize 1\n" + "0 0 0\n" * 3
    )
    scene = folder / "off.toml"
    scene.write_text(
        '[scene]\nname = "off"\ndim = 2\nt_end = 0.3\n[terrain]\ndem = "flat.asc"\n'
        '[water]\nspacing = 0.1\n[[water.regions]]\nkind = "all"\nlevel = 0.3\n'
    )
    return scene


def still_beach(**numerics) -> Simulation:
    """Still water (level 0) on a 1:10 beach, 1D, spacing 0.1 m on [-3, 0] m, with
    ``numerics`` overrides; its shoreline particle is the last in x."""
    from parsph.scene_io import scene_from_dict

    return Simulation(
        scene_from_dict(
            {
                "scene": {"name": "beach", "dim": 1, "t_end": 1.0},
                "terrain": {"extent": [[-3.0, 3.0]], "expr": "0.1*x"},
                "water": {
                    "spacing": 0.1,
                    "regions": [{"kind": "box", "lo": [-3.0], "hi": [0.0], "level": 0.0}],
                },
                "numerics": numerics,
            }
        )
    )


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
