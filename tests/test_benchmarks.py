"""The benchmark scripts' shared pieces: checked options and results that merge.

The scripts themselves are measured by hand (README "Benchmarks"); what is tested
here is what decides whether their tables can be trusted: a re-run case replaces
its row, cases not re-run keep theirs, and a metric a run could not measure is
NaN, not a crash that loses the rows already run.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))

from bench_args import key_value, merge_csv, positive_float, positive_floats, positive_int


def _read(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_a_case_run_again_replaces_its_row_and_the_others_stay(tmp_path):
    path = tmp_path / "t.csv"
    key = ("variant", "dx_m")
    merge_csv(
        path,
        [{"variant": "a", "dx_m": 0.02, "x": 1.0}, {"variant": "a", "dx_m": 0.01, "x": 2.0}],
        key,
    )
    merge_csv(
        path,
        [{"variant": "a", "dx_m": 0.02, "x": 3.0}, {"variant": "b", "dx_m": 0.02, "x": 4.0}],
        key,
    )
    rows = _read(path)
    got = {(r["variant"], r["dx_m"]): r["x"] for r in rows}
    assert got == {("a", "0.02"): "3.0", ("b", "0.02"): "4.0", ("a", "0.01"): "2.0"}
    assert len(rows) == 3
    # keys compare as numbers (a default of ints against the CSV's '4.0'); a column
    # the new rows lack stays in the old ones; None is an empty field; a key column
    # that older rows lack takes their documented default
    path.write_text("dx_m,order,extra\n4.0,2,kept\n2.0,2,kept\n")
    merge_csv(
        path, [{"dx_m": 4, "order": 2.0, "t": 40.0, "y": None}], ("dx_m", "order", "t"), {"t": 40.0}
    )
    rows = _read(path)
    assert [(r["dx_m"], r["extra"], r["y"]) for r in rows] == [("4", "", ""), ("2.0", "kept", "")]


def test_option_types_refuse_what_a_script_cannot_run():
    assert positive_int("3") == 3
    assert positive_float("0.5") == 0.5
    assert positive_floats("4,2,0.5") == [4.0, 2.0, 0.5]
    assert key_value("params.delta=20") == ("params.delta", "20")
    for f, text in (
        (positive_int, "0"),
        (positive_int, "a"),
        (positive_float, "0"),
        (positive_float, "nan"),
        (positive_float, "-5"),
        (positive_floats, "4,,2"),
        (positive_floats, "abc"),
        (key_value, "foo"),
        (key_value, "=1"),
    ):
        with pytest.raises(argparse.ArgumentTypeError):
            f(text)


def test_the_sensitivity_table_keeps_rows_of_other_end_times_and_reads_null_as_nan(tmp_path):
    from lituya_sensitivity import _number, merge_rows, write_csv

    assert math.isnan(_number(None))
    assert _number(3) == 3.0
    path = tmp_path / "s.csv"
    old = {"row": "base", "settings": "defaults", "runup_m": "411.7"}  # before t_end_s
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(old))
        w.writeheader()
        w.writerow(old)
    short = {"row": "base", "settings": "defaults", "t_end_s": 1.0, "runup_m": math.nan}
    write_csv(path, [short])
    rows = _read(path)
    assert [(r["row"], float(r["t_end_s"])) for r in rows] == [("base", 1.0), ("base", 40.0)]
    assert rows[1]["runup_m"] == "411.7"
    again = dict(short, runup_m=2.0)
    assert [r["runup_m"] for r in merge_rows(path, [again])] == [2.0, "411.7"]


def test_error_vs_runtime_replaces_the_rows_of_the_scenes_it_runs_only(tmp_path, monkeypatch):
    """A run of some scenes (or ``--quick``) replaced the whole table and its plot,
    the committed four-spacing one included; now the other scenes' rows stay."""
    import error_vs_runtime as evr

    class Ran:
        steps = 3

        def particle_count(self) -> int:
            return 10

    def fake(name, overrides):
        (dx,) = overrides.values()
        return Ran(), {"l1_depth_error_rel": float(dx), "max_speed": 1e-15}, 0.5

    monkeypatch.setattr(evr, "run_scene", fake)
    assert evr.main(["--scenes", "dam-break-dry,lake-at-rest", "--out", str(tmp_path)]) == 0
    assert evr.main(["--scenes", "dam-break-dry", "--quick", "--out", str(tmp_path)]) == 0
    rows = _read(tmp_path / "error_vs_runtime.csv")
    by = {}
    for r in rows:
        by.setdefault(r["scene"], []).append(float(r["spacing"]))
    assert by["dam-break-dry"] == [0.08, 0.04]  # replaced by the quick run's two
    assert len(by["lake-at-rest"]) == len(evr.SCENES["lake-at-rest"][2])  # kept
    with pytest.raises(SystemExit):
        evr.main(["--scenes", ",", "--out", str(tmp_path)])


def test_checkpoint_speed_writes_as_many_particles_as_asked():
    """``--particles 12346`` wrote 12345 (80 % water and 20 % soil, each rounded down)
    and the benchmark stopped on its own check; under MPI the other rank hung."""
    from parsph.io.checkpoint import synthetic_layers

    for n in (1, 3, 12346):
        total = sum(len(lay["gid"]) for r in range(3) for lay in synthetic_layers(n, r, 3).values())
        assert total == n
        gids = np.concatenate([lay["gid"] for lay in synthetic_layers(n).values()])
        assert np.array_equal(np.sort(gids), np.arange(n))


def test_energy_budget_names_a_scene_file_run_and_keeps_rows_done(tmp_path):
    """The ``run`` column held a scene file's whole text, and a bad checkpoint after a
    good one lost the good one's row."""
    from energy_budget import main as budget_main

    from parsph.cli import main

    scene = tmp_path / "pond.toml"
    scene.write_text(
        '[scene]\nname = "pond"\ndim = 1\nt_end = 0.2\n'
        '[terrain]\nextent = [[0.0, 2.0]]\nexpr = "0.0"\n'
        '[water]\nspacing = 0.05\n[[water.regions]]\nkind = "box"\nlo = [0.0]\nhi = [1.0]\n'
        'depth = "0.2"\n'
        "[[walls]]\npoints = [[0.0]]\n[[walls]]\npoints = [[2.0]]\n"
    )
    out = tmp_path / "run"
    assert (
        main(["run", str(scene), "--out", str(out), "--quiet", "--checkpoint-every-steps", "5"])
        == 0
    )
    ck = sorted((out / "checkpoints").glob("ckpt_*.h5"))[0]
    table = tmp_path / "eb.csv"
    assert (
        budget_main([str(ck), str(tmp_path / "none.h5"), "--csv", str(table), "--steps", "2"]) == 2
    )
    rows = _read(table)
    assert [r["run"] for r in rows] == ["pond"]


def test_pore_uptake_moves_volume_and_momentum_between_the_layers_exactly():
    """``benchmarks/lituya_pore_uptake.py`` (an experiment outside the model): the water
    a filling slide takes leaves the water layer and its momentum goes to the soil, to
    round-off, each step; the pores fill only under water, and never beyond full."""
    from lituya_pore_uptake import POROSITY, RHO_W, PoreUptake

    from parsph.run import resolve
    from parsph.simulation import Simulation

    sets = {"params.t_end": "3", "params.soil_spacing": "8", "params.water_spacing": "16",
            "params.density": "2000"}  # fmt: skip
    sim = Simulation(resolve("lituya", sets).scene)
    hook = PoreUptake(sim, 0.5, True, True)
    soil, water = sim.soil, sim.water
    v0 = float(water.V.sum())
    while sim.t < 1.5:
        sim.step(3.0)
        k = hook._mine(soil)
        before = np.sum(RHO_W * water.V * water.v[:, 0]) + np.sum(hook.mass[k] * soil.v[:, 0])
        scale = np.sum(RHO_W * water.V * np.abs(water.v[:, 0]))
        hook()
        after = np.sum(RHO_W * water.V * water.v[:, 0]) + np.sum(hook.mass[k] * soil.v[:, 0])
        assert abs(after - before) <= 1e-12 * scale
        assert (hook.empty >= -1e-9 * POROSITY * soil.V.max()).all()
        assert float(water.V.sum()) + hook.taken == pytest.approx(v0, rel=1e-13)
    assert hook.taken > 0.0  # the slide entered and filled
    dry = sim.sample(soil.x, "water")[:, 1]
    untouched = np.isnan(dry) & (soil.x[:, 0] < -50.0)  # still in the air, up the slope
    k = hook._mine(soil)
    assert untouched.any() and (hook.empty[k][untouched] == POROSITY * soil.V[untouched]).all()
