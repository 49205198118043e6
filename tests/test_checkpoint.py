"""Checkpoints and restart: bitwise restart equivalence, verification, faults, signals.

Restart equivalence is bitwise: every array of the final snapshot (all
particle fields, sorted by global id), the metrics, the step count, the
smallest step and the gauge histories of a restarted run equal those of the
uninterrupted run exactly (``np.array_equal``, ``==``).  The MPI cases
(2 -> 2, 2 -> 1, 1 -> 2 ranks, through the rank-0 writer and, where h5py has
MPI, the mpio writer) run under ``mpiexec -n 2 python -m pytest --with-mpi -m mpi``.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numba
import numpy as np
import pytest

from parsph.io.checkpoint import (
    CheckpointError,
    find_good_checkpoint,
    flatten_tree,
    list_checkpoints,
    mpio_available,
    read_checkpoint,
    synthetic_layers,
    write_checkpoint,
)
from parsph.neighbours import build_cells, neighbour_list
from parsph.parallel import SerialSeam
from parsph.run import CheckpointPolicy, resolve, resolve_checkpoint, run
from parsph.scene_io import scene_to_toml
from parsph.stopping import StopRequest, WallClock, parse_walltime

REPO = Path(__file__).resolve().parents[1]

# a coarse two-layer landslide into a lake (gauges at x = 6 and 8) and a dam break
LAKE = (
    "bouchut-lake",
    {
        "params.soil_spacing": "0.05",
        "params.water_spacing": "0.1",
        "params.length": "12",
        "params.t_end": "0.5",
        "output.maxima": "true",
    },
)
# a 5 % pulse leaving through an open end (particles removed, volume budget counted)
PULSE = ("reflection-1d", {"params.spacing": "0.1", "params.compare": "false"})
DAM = (
    "dam-break-dry",
    {"water.spacing": "0.04", "scene.t_end": "0.4", "output.every": "0.1", "output.maxima": "true"},
)


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """One Numba thread (results do not depend on it, tests/test_determinism.py): on a
    busy two-core machine, two-thread parallel regions of these tiny scenes stall."""
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(before)


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(REPO), NUMBA_NUM_THREADS="1")


def _run(case, out, seam=None, **kw) -> dict:
    name, sets = case
    return run(resolve(name, sets), out, seam=seam, progress=False, **kw)


def _restart(path, out, seam=None, until=None, **kw) -> dict:
    ck = read_checkpoint(path)
    return run(resolve_checkpoint(ck, until), out, seam=seam, progress=False, restart=ck, **kw)


def _final_snapshot(out: Path) -> dict[str, np.ndarray]:
    """Every dataset of the last snapshot (particles sorted by gid), by path."""
    path = sorted((Path(out) / "snapshots").glob("snap_*.h5"))[-1]
    arrays = {"name": path.name}
    with h5py.File(path) as h5:
        h5.visititems(
            lambda k, d: arrays.__setitem__(k, d[()]) if isinstance(d, h5py.Dataset) else None
        )
        arrays["t"] = h5.attrs["t"]
    return arrays


def assert_same_run(a: Path, b: Path, sa: dict, sb: dict) -> None:
    """Bitwise equality of two runs' final states, metrics, steps and gauge records."""
    fa, fb = _final_snapshot(a), _final_snapshot(b)
    assert set(fa) == set(fb)
    assert any(k.endswith("/x") for k in fa)
    for k in fa:
        assert np.array_equal(fa[k], fb[k]), k
    assert sa["metrics"] == sb["metrics"]
    assert sa["steps"] == sb["steps"] and sa["t_end"] == sb["t_end"]
    assert sa["dt_min"] == sb["dt_min"]
    if (Path(a) / "gauges.csv").exists():
        assert (Path(a) / "gauges.csv").read_bytes() == (Path(b) / "gauges.csv").read_bytes()
    plots = [sorted(p.name for p in Path(d).glob("*.png")) for d in (a, b)]
    assert plots[0] == plots[1]  # the scene's plots come from its restored state too
    maxima = [sorted((Path(d) / "maxima").glob("*")) for d in (a, b)]
    assert [p.name for p in maxima[0]] == [p.name for p in maxima[1]]
    for pa, pb in zip(*maxima):  # running maxima: restored, and the same on any ranks
        assert pa.read_bytes() == pb.read_bytes(), pa.name


class StopAfter(StopRequest):
    """A stop request that fires after ``n`` checks (one check per step): an interruption."""

    def __init__(self, n: int):
        super().__init__()
        self.n = n

    @property
    def requested(self) -> bool:
        self.n -= 1
        return self.n <= 0 or self.signal is not None


# --------------------------------------------------------------------- trees


def test_tree_round_trip_keeps_types(tmp_path):
    seam = SerialSeam()
    tree = {
        "steps": 3,
        "t": 0.1 + 0.2,
        "flag": True,
        "none": None,
        "name": "lac d'été",
        "empty": "",
        "inf": float("inf"),
        "nested": {"a": [1, 2.5, (3, None)], "empty": {}, "arr": np.arange(6.0).reshape(2, 3)},
        "np": np.float64(1.0 / 3.0),
        "ints": np.array([1, -2], np.int32),
        "mask": np.array([True, False]),
    }
    info = write_checkpoint(
        tmp_path,
        seam=seam,
        layers={"water": {"gid": np.arange(3), "h": np.ones(3)}},
        simulation={"t": 0.5, "steps": 3, "extra": tree},
        run={"x": []},
        scene={"text": "[scene]\nname = 'x'\n"},
    )
    ck = read_checkpoint(info.path)
    back = ck.simulation["extra"]
    assert back.keys() == tree.keys()
    assert back["nested"]["a"] == [1, 2.5, (3, None)]
    assert isinstance(back["nested"]["a"][2], tuple) and back["nested"]["empty"] == {}
    for k in ("steps", "t", "flag", "none", "name", "empty", "inf"):
        assert back[k] == tree[k] and type(back[k]) is type(tree[k])
    assert type(back["np"]) is np.float64 and back["np"] == tree["np"]
    for k in ("ints", "mask"):
        assert back[k].dtype == tree[k].dtype and np.array_equal(back[k], tree[k])
    assert np.array_equal(back["nested"]["arr"], tree["nested"]["arr"])
    assert ck.run == {"x": []}
    with h5py.File(info.path) as h5:
        assert h5.attrs["format"] == "parsph-checkpoint" and h5.attrs["format_version"] == 2
        assert h5["particles/water/h"].attrs["units"] == "m"
        assert h5["simulation/t"].attrs["units"] == "s"
        assert h5["scene/text"][()] == b"[scene]\nname = 'x'\n"  # readable with h5dump


def _series_checkpoint(folder, series):
    return write_checkpoint(
        folder,
        seam=SerialSeam(),
        layers={"water": {"gid": np.arange(3), "h": np.ones(3)}},
        simulation={"t": 0.5, "steps": 3},
        run=series,
        scene={"text": "[scene]\nname = 'x'\n"},
    )


def test_a_float_series_is_one_dataset_and_comes_back_bit_for_bit(tmp_path, monkeypatch):
    """A monitoring series (lists of (t, value) tuples, appended every step) is one
    dataset: element by element, lituya's 5 500 samples at double resolution
    after 10 s took 10.7 s to write.  Version 1 files, which stored it element by
    element, still load."""
    import parsph.io.checkpoint as ck_mod

    t = np.cumsum(np.full(10_000, 0.1 + 0.2)).tolist()
    series = {
        "pairs": [(a, math.sin(a) * 1e-300) for a in t],
        "floats": tuple(t + [-0.0, float("nan"), float("inf")]),
        "mixed": [(1.0, 2.0), (3.0,)],  # ragged: stays a group
        "np": [np.float64(1.5), 2.5],  # not all Python floats: stays a group
    }
    info = _series_checkpoint(tmp_path / "v2", series)
    with h5py.File(info.path) as h5:
        assert h5["run/pairs"].attrs["kind"] == "list:tuple:float"
        assert h5["run/pairs"].shape == (10_000, 2)
        assert h5["run/floats"].attrs["kind"] == "tuple:float"
        assert isinstance(h5["run/mixed"], h5py.Group) and isinstance(h5["run/np"], h5py.Group)
    for folder in ("v2", "v1"):
        if folder == "v1":  # the layout of format version 1 (short: it is slow to write)
            series = {k: v[:50] for k, v in series.items()}
            series["floats"] += (-0.0, float("nan"))
            monkeypatch.setattr(ck_mod, "_pack_floats", lambda obj: None)
            monkeypatch.setattr(ck_mod, "FORMAT_VERSION", 1)
            info = _series_checkpoint(tmp_path / folder, series)
        back = read_checkpoint(info.path).run
        assert type(back["pairs"]) is list and all(type(p) is tuple for p in back["pairs"])
        assert back["pairs"] == series["pairs"]
        assert type(back["floats"]) is tuple
        got = np.array(back["floats"])
        assert np.array_equal(got.view(np.int64), np.array(series["floats"]).view(np.int64))
        assert back["mixed"] == series["mixed"] and type(back["np"][0]) is np.float64


@pytest.mark.parametrize(
    "bad, where",
    [
        ({"s": {1, 2}}, "set at /s"),
        ({"o": object()}, "object at /o"),
        ({1: 2.0}, "key 1"),
        ({"a": "x\x00y"}, "NUL"),
        ({"a": np.array(["u"])}, "dtype <U1"),
    ],
)
def test_tree_refuses_what_it_cannot_store(bad, where):
    with pytest.raises(CheckpointError, match=where):
        flatten_tree(bad)


def test_walltime_parsing_and_clock():
    assert parse_walltime("01:02:03") == 3723
    assert parse_walltime("2-00:00:10") == 2 * 86400 + 10
    assert parse_walltime("90") == 90
    # with days, SLURM's forms: D-HH, D-HH:MM (1-12 was a day and 12 seconds)
    assert parse_walltime("1-12") == 86400 + 12 * 3600
    assert parse_walltime("1-12:30") == 86400 + 12 * 3600 + 30 * 60
    assert parse_walltime("05:30") == 330
    for bad in ("1:2:3:4", "abc", "-00:01:00", "nan", "1:inf", "1-"):
        with pytest.raises(ValueError, match="wall time must be"):
            parse_walltime(bad)
    clock = WallClock(10.0, margin_s=2.0, start=time.monotonic() - 7.0)
    assert not clock.near_limit()
    clock.step_s = 0.6  # 7 + 2 + 1.2 > 10: the next step and a write might not fit
    assert clock.near_limit()
    assert not WallClock(None).near_limit()


def test_wall_clock_leaves_out_steps_in_which_numba_compiled():
    """A kernel first met mid-run compiles once; its step must not become the slowest
    step, which would stop the run that much too early.  An ordinary slow step counts."""
    clock = WallClock(100.0)
    clock.step_done()  # the first step: not counted
    time.sleep(0.2)
    clock.step_done()
    assert clock.step_s >= 0.2  # a slow step without compiling counts

    clock = WallClock(100.0)
    clock.step_done()
    clock.step_done()

    @numba.njit  # new to this process: compiles now
    def fresh(a):
        return a * 2.0 + 1.0

    fresh(1.0)
    time.sleep(0.2)  # a slow step, and it compiled: not counted
    clock.step_done()
    assert clock.step_s < 0.05
    time.sleep(0.1)
    fresh(2.0)  # compiled: an ordinary step again
    clock.step_done()
    assert clock.step_s >= 0.1


# --------------------------------------------------------------------- restart equivalence


def test_restart_equivalence_two_layers(tmp_path):
    """1 -> 1 ranks, both layers with gauges: full run vs restart from its middle checkpoint,
    and vs a run without checkpoints (writing them does not change the physics)."""
    plain = _run(LAKE, tmp_path / "plain")
    full = _run(LAKE, tmp_path / "full", checkpoints=CheckpointPolicy(every_steps=8, keep=0))
    cks = list_checkpoints(tmp_path / "full")
    assert len(cks) >= 3
    assert_same_run(tmp_path / "plain", tmp_path / "full", plain, full)
    mid = cks[len(cks) // 2]
    again = _restart(mid, tmp_path / "again")
    assert again["restarted_from"] == str(mid) and again["segments"] == 2
    assert (tmp_path / "again" / "maxima" / "maxima.csv").exists()
    assert_same_run(tmp_path / "full", tmp_path / "again", full, again)
    with h5py.File(mid) as h5:
        assert set(h5["particles"]) == {"water", "soil"}
        assert h5.attrs["writer"] == "root"


def test_restart_inside_the_lake_wave_window(tmp_path):
    """``bouchut-lake``'s interpolated surface is sampled over the last steps before
    3 s and interpolated to 3 s at the step that crosses it: stopped one step before
    that, the restarted run gives the same metrics, so the sample before 3 s was
    checkpointed."""
    case = (LAKE[0], {**LAKE[1], "params.t_end": "3.0", "output.maxima": "false"})
    full = _run(case, tmp_path / "full")
    wave = full["metrics"]["max_wave_height_3s_smooth_m"]
    assert math.isfinite(wave) and 0.4 < wave < 0.5
    stopped = _run(case, tmp_path / "cut", stop=StopAfter(full["steps"] - 1))
    assert stopped["status"] == "checkpointed"
    ck = find_good_checkpoint(tmp_path / "cut")
    assert ck.run["scene_state"]["prev_smooth"] is not None  # inside the window
    again = _restart(ck.path, tmp_path / "again")
    assert again["metrics"] == full["metrics"] and again["steps"] == full["steps"]


def test_interrupted_run_restarts_bitwise(tmp_path):
    """A water scene with snapshots: stopped after 37 steps (status checkpointed, outputs
    clipped at output times) then restarted to the end equals the run to the end."""
    full = _run(DAM, tmp_path / "full")
    stopped = _run(DAM, tmp_path / "cut", stop=StopAfter(37))
    assert stopped["status"] == "checkpointed" and stopped["steps"] == 37
    summary = json.loads((tmp_path / "cut" / "summary.json").read_text())
    assert summary["status"] == "checkpointed" and summary["checkpoint"].endswith(
        "ckpt_00000037.h5"
    )
    ck = find_good_checkpoint(tmp_path / "cut")
    assert ck.step == 37 and ck.t < 0.4
    resumed = _restart(ck.path, tmp_path / "resumed")
    assert (tmp_path / "resumed" / "maxima" / "maxima.csv").exists()
    assert_same_run(tmp_path / "full", tmp_path / "resumed", full, resumed)
    # the snapshot series continues where it stopped: same files, same contents
    names = sorted(p.name for p in (tmp_path / "full" / "snapshots").glob("*.h5"))
    later = sorted(p.name for p in (tmp_path / "resumed" / "snapshots").glob("*.h5"))
    assert later == [n for n in names if n >= later[0]] and len(later) >= 2
    for n in later:
        with h5py.File(tmp_path / "full" / "snapshots" / n) as a:
            with h5py.File(tmp_path / "resumed" / "snapshots" / n) as b:
                assert a.attrs["t"] == b.attrs["t"]
                for lay in a:
                    for k in a[lay]:
                        assert np.array_equal(a[lay][k][()], b[lay][k][()]), (n, lay, k)


def _after_outflow(folder: Path) -> Path:
    """The first checkpoint written after particles left through the open end."""
    for path in list_checkpoints(folder):
        if len(read_checkpoint(path).simulation["open_water"]["removed"]):
            return path
    raise AssertionError("no particle left before the last checkpoint")


def test_restart_equivalence_open_boundary(tmp_path):
    """1 -> 1 rank through an open end: restarted after particles left, the run and its
    volume budget continue bitwise."""
    full = _run(PULSE, tmp_path / "full", checkpoints=CheckpointPolicy(every_steps=150, keep=0))
    assert full["metrics"]["volume_out"] > 0.2  # the pulse's excess volume has left
    again = _restart(_after_outflow(tmp_path / "full"), tmp_path / "again")
    assert_same_run(tmp_path / "full", tmp_path / "again", full, again)


def test_restart_equivalence_inflow_through_an_open_line(tmp_path):
    """1 -> 1 rank, the pulse's trough leaving: water comes in through the line.
    Restarted between two of the particles made there, the run (its ids, the columns'
    advances) and its volume budget continue bitwise."""
    trough = (PULSE[0], dict(PULSE[1], **{"params.amplitude": "-0.05"}))
    full = _run(trough, tmp_path / "full", checkpoints=CheckpointPolicy(every_steps=100, keep=0))
    assert full["metrics"]["volume_in"] > 0.2  # the trough's deficit came in
    middle = [
        p
        for p in list_checkpoints(tmp_path / "full")
        if 0 < read_checkpoint(p).simulation["open_water"]["emit"]["count"].sum() < 3
    ]
    assert middle, "no checkpoint between the first particles made at the line"
    again = _restart(middle[0], tmp_path / "again")
    assert_same_run(tmp_path / "full", tmp_path / "again", full, again)


def test_restart_equivalence_soil_leaving_an_open_line(tmp_path):
    """1 -> 1 rank, a soil layer flowing out across an open line (its outflow buffers
    are rebuilt from the state): restarted after soil particles left, the run and the
    soil's volume budget continue bitwise."""
    from test_open_boundaries import _sliding_layer_cut_by_an_open_line

    scene_file = tmp_path / "cut_layer.toml"
    scene_file.write_text(scene_to_toml(_sliding_layer_cut_by_an_open_line().scene))
    case = (str(scene_file), {"scene.t_end": "1.5"})
    full = _run(case, tmp_path / "full", checkpoints=CheckpointPolicy(every_steps=40, keep=0))
    assert abs(full["metrics"]["mass_rel_change"]["soil"]) <= 1e-12
    ck = next(
        p
        for p in list_checkpoints(tmp_path / "full")
        if len(read_checkpoint(p).simulation["open_soil"]["removed"])
    )
    again = _restart(ck, tmp_path / "again")
    assert_same_run(tmp_path / "full", tmp_path / "again", full, again)


# the pulse beside its companion run (the same pulse against a wall, stepped alongside)
PULSE_COMPARED = ("reflection-1d", {"params.spacing": "0.2"})
# the Lituya slide into the open-ended bay, coarse, to 3 s (its profile plots come
# from the monitoring state)
LITUYA_OPEN = (
    "lituya-open",
    {"params.soil_spacing": "4", "params.water_spacing": "8", "params.t_end": "3"},
)


def test_a_companion_run_is_checkpointed_and_restarts_bitwise(tmp_path):
    """reflection-1d measures its open end against a companion simulation: the
    checkpoint stores the companion's particles and integrator state, a stop ends
    ``checkpointed`` with a summary, and the restart continues both bit for bit."""
    full = _run(PULSE_COMPARED, tmp_path / "full")
    assert full["metrics"]["wall_reflection_coefficient"] > 0.5  # the companion's wall
    stopped = _run(PULSE_COMPARED, tmp_path / "cut", stop=StopAfter(300))
    summary = json.loads((tmp_path / "cut" / "summary.json").read_text())
    assert stopped["status"] == summary["status"] == "checkpointed"
    ck = find_good_checkpoint(tmp_path / "cut")
    assert ck.step == 300
    assert set(ck.run["scene_state"]["comp"]) == {"layers", "simulation"}
    again = _restart(ck.path, tmp_path / "again")
    assert_same_run(tmp_path / "full", tmp_path / "again", full, again)


def test_restarted_lituya_run_draws_its_profiles(tmp_path):
    """The Lituya scenes draw their profiles after impact from the monitoring state;
    a restarted run draws the same plots as the uninterrupted one."""
    full = _run(LITUYA_OPEN, tmp_path / "full")
    assert any(p.name.startswith("profile_t") for p in (tmp_path / "full").glob("*.png"))
    _run(LITUYA_OPEN, tmp_path / "cut", stop=StopAfter(20))
    again = _restart(find_good_checkpoint(tmp_path / "cut").path, tmp_path / "again")
    assert_same_run(tmp_path / "full", tmp_path / "again", full, again)


def test_restart_until_extends_the_run(tmp_path):
    """--until past the original end: continuing a 0.2 s run to 0.4 s equals a 0.4 s run
    when the 0.2 s end was not a clipped step (an output time of both runs)."""
    name, sets = DAM
    full = _run(DAM, tmp_path / "full")
    short = dict(sets, **{"scene.t_end": "0.2"})
    _run((name, short), tmp_path / "short", checkpoints=CheckpointPolicy(every_time=0.1))
    ck = list_checkpoints(tmp_path / "short")[-1]
    assert read_checkpoint(ck).t >= 0.1
    longer = _restart(ck, tmp_path / "longer", until=0.4)
    assert_same_run(tmp_path / "full", tmp_path / "longer", full, longer)


def test_resume_from_cli_and_scene_mismatch(tmp_path, capsys):
    from parsph.cli import main

    out = str(tmp_path / "r")
    base = ["run", "dam-break-dry", "--out", out, "--quiet"]
    sets = sum((["--set", f"{k}={v}"] for k, v in DAM[1].items()), [])
    assert main(base + sets + ["--checkpoint-every-steps", "40"]) == 0
    summary = tmp_path / "r" / "summary.json"
    done = summary.read_bytes()
    first = json.loads(done)
    # a completed run is not run again (a resubmitted job that had finished)
    assert main(base + sets + ["--resume"]) == 0
    assert "completed run of dam-break-dry" in capsys.readouterr().err
    assert summary.read_bytes() == done
    summary.unlink()  # as if the job had been killed after its last checkpoint
    assert main(base + sets + ["--resume"]) == 0  # resumes from the last checkpoint
    second = json.loads(summary.read_text())
    assert second["restarted_from"].endswith(f"ckpt_{first['steps'] // 40 * 40:08d}.h5")
    assert second["metrics"] == first["metrics"] and second["steps"] == first["steps"]
    bad = base + sets + ["--set", "water.spacing=0.05", "--resume"]
    assert main(bad) == 2
    err = capsys.readouterr().err
    assert "different scene" in err and "differ in water.spacing;" in err
    early = base + sets + ["--set", "scene.t_end=0.1", "--resume"]
    summary.unlink()
    assert main(early) == 2  # before the newest checkpoint, named as the user gave it
    assert "scene field 'scene.t_end'" in capsys.readouterr().err


def test_every_builtin_scene_is_rebuilt_from_its_checkpoint_record():
    """The stored TOML text, built-in name and overrides give back the same scene."""
    import dataclasses

    from parsph.io.checkpoint import Checkpoint
    from parsph.run import scene_record
    from parsph.scenes import registry

    for name in registry():
        r = resolve(name, {"scene.t_end": "0.5"})
        ck = Checkpoint(Path("x"), {}, {}, {}, scene_record(r), {"t": 0.0, "step": 0})
        back = resolve_checkpoint(ck)
        assert back.builtin.name == name and back.overrides == r.overrides
        assert dataclasses.replace(back.scene, source="") == dataclasses.replace(
            r.scene, source=""
        ), name


def test_scene_file_restart(tmp_path):
    """A TOML scene file (drivers/small_lake.toml: a gauge, snapshots every 1 s)."""
    case = (str(REPO / "drivers" / "small_lake.toml"), {"scene.t_end": "1.5"})
    full = _run(case, tmp_path / "full", checkpoints=CheckpointPolicy(every_steps=25, keep=0))
    mid = list_checkpoints(tmp_path / "full")[0]
    assert read_checkpoint(mid).scene["builtin"] == ""
    again = _restart(mid, tmp_path / "again")
    assert_same_run(tmp_path / "full", tmp_path / "again", full, again)


def test_restart_refuses_a_changed_input_file(tmp_path):
    """The checkpoint holds the SHA-256 of the DEM the run read: a restart on the same
    file continues bit for bit, one on an edited file is refused, naming the field."""
    from parsph.scene import SceneError
    from parsph.terrain import write_esri_ascii

    x = np.arange(8) * 1.0
    Z = np.tile(0.05 * x, (6, 1))
    write_esri_ascii(tmp_path / "bed.asc", 0.0, 0.0, 1.0, Z)
    (tmp_path / "basin.toml").write_text(
        '[scene]\nname = "basin"\ndim = 2\nt_end = 0.3\n[terrain]\ndem = "bed.asc"\n'
        '[water]\nspacing = 0.25\n[[water.regions]]\nkind = "box"\nlo = [1.0, 1.0]\n'
        "hi = [3.0, 4.0]\ndepth = 0.2\n"
    )
    case = (str(tmp_path / "basin.toml"), {})
    full = _run(case, tmp_path / "full", checkpoints=CheckpointPolicy(every_steps=4, keep=0))
    assert full["steps"] > 4
    mid = list_checkpoints(tmp_path / "full")[0]
    assert set(read_checkpoint(mid).scene["inputs"]) == {"terrain.dem"}
    again = _restart(mid, tmp_path / "again")
    assert_same_run(tmp_path / "full", tmp_path / "again", full, again)
    write_esri_ascii(tmp_path / "bed.asc", 0.0, 0.0, 1.0, Z + 0.01)
    with pytest.raises(SceneError, match="terrain.dem.*has changed since the checkpoint"):
        resolve_checkpoint(read_checkpoint(mid))


def _odd_scene():
    """DAM whose monitoring state holds something a checkpoint cannot store."""
    r = resolve(*DAM)
    base = type(r.builtin)

    class Odd(base):
        def start(self, sim):
            state = super().start(sim)
            state["handle"] = object()
            return state

    r.builtin = Odd()
    return r


def test_unstorable_state_warns_and_a_stop_then_fails(tmp_path, capsys):
    """A scene state a checkpoint cannot hold: periodic checkpoints are skipped with a
    warning naming the entry (the run goes on); a stop that cannot checkpoint fails."""
    r = _odd_scene()
    s = run(r, tmp_path / "a", progress=False, checkpoints=CheckpointPolicy(every_steps=30))
    assert s["status"] == "completed" and not list_checkpoints(tmp_path / "a")
    assert "cannot store object at /scene_state/handle" in capsys.readouterr().err
    s = run(r, tmp_path / "b", progress=False, stop=StopAfter(5))
    assert s["status"] == "failed" and "cannot store object" in s["message"]


# --------------------------------------------------------------------- verification and faults


@pytest.fixture(scope="module")
def lake_checkpoints(tmp_path_factory):
    """A two-layer run with three checkpoints kept (of five written) and its summary."""
    out = tmp_path_factory.mktemp("lake")
    summary = _run(LAKE, out / "run", checkpoints=CheckpointPolicy(every_steps=6, keep=3))
    return out / "run", summary


def test_keep_last_k(lake_checkpoints):
    out, summary = lake_checkpoints
    cks = list_checkpoints(out)
    last = summary["steps"] // 6 * 6
    if last == summary["steps"]:
        last -= 6  # no checkpoint at the end of a completed run
    assert [p.name for p in cks] == [f"ckpt_{s:08d}.h5" for s in (last - 12, last - 6, last)]


def _copy_run(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_truncated_newest_falls_back_to_previous(lake_checkpoints, tmp_path, capsys):
    out, summary = lake_checkpoints
    run_dir = _copy_run(out, tmp_path / "run")
    cks = list_checkpoints(run_dir)
    with open(cks[-1], "r+b") as fh:
        fh.truncate(cks[-1].stat().st_size // 2)
    with pytest.raises(CheckpointError, match="cannot be opened as HDF5"):
        read_checkpoint(cks[-1])
    ck = find_good_checkpoint(run_dir)
    err = capsys.readouterr().err
    assert ck.path == cks[-2]
    assert "skipping damaged checkpoint" in err and cks[-1].name in err
    assert "using the previous good checkpoint" in err
    again = _restart(ck.path, tmp_path / "again")
    assert_same_run(out, tmp_path / "again", summary, again)


def _write_plain(folder: Path, step: int, keep: int) -> None:
    from parsph.io.checkpoint import write_checkpoint

    write_checkpoint(
        folder, seam=SerialSeam(), keep=keep,
        layers={"water": {"gid": np.arange(3), "x": np.zeros((3, 1)), "h": np.ones(3)}},
        simulation={"t": float(step), "steps": step}, run={}, scene={"text": ""},
    )  # fmt: skip


def test_keeping_the_last_k_never_deletes_the_new_checkpoint(tmp_path):
    """A damaged checkpoint of a later step (the future a resumed run left) neither
    counts among the ``keep`` nor pushes the new one out: with keep = 1, resuming at
    step 2 beside a damaged step 9 deleted the checkpoint it had just written (and the
    good one before it), leaving only the damaged file."""
    folder = tmp_path / "checkpoints"
    for step in (1, 2):
        _write_plain(folder, step, keep=0)
    (folder / "ckpt_00000009.h5").write_bytes(b"damaged")
    _write_plain(folder, 3, keep=1)
    assert [p.name for p in list_checkpoints(folder)] == ["ckpt_00000003.h5", "ckpt_00000009.h5"]
    assert read_checkpoint(folder / "ckpt_00000003.h5").step == 3
    assert find_good_checkpoint(folder).step == 3


def test_restart_of_a_folder_whose_newest_checkpoint_is_damaged(lake_checkpoints, tmp_path, capsys):
    """``parsph restart RUN`` goes on from the newest good checkpoint when the newest
    one is damaged (it refused: "holds checkpoints written after" the good one, the
    damaged one), into the run's own folder, and ends as the uninterrupted run."""
    from parsph.cli import main

    out, summary = lake_checkpoints
    run_dir = _copy_run(out, tmp_path / "run")
    newest = list_checkpoints(run_dir)[-1]
    with open(newest, "r+b") as fh:
        fh.truncate(newest.stat().st_size // 2)
    assert main(["restart", str(run_dir), "--quiet"]) == 0, capsys.readouterr().err
    err = capsys.readouterr().err
    assert f"{newest.name}, later than" in err and "left in place" in err
    again = json.loads((run_dir / "summary.json").read_text())
    assert again["restarted_from"].endswith(list_checkpoints(out)[-2].name)
    assert_same_run(out, run_dir, summary, again)


def test_restart_over_a_later_future_removes_its_snapshots(tmp_path):
    """``parsph restart CKPT --until T --overwrite`` into the run's own folder removes
    the later checkpoints and the snapshots and VTK frames written after CKPT (they
    stayed: a 0.2 s run's folder held the 0.4 s snapshot of the run it cut short)."""
    from parsph.cli import main

    name, sets = DAM
    out = tmp_path / "r"
    args = ["run", name, "--out", str(out), "--quiet", "--checkpoint-every-time", "0.1"]
    args += sum((["--set", f"{k}={v}"] for k, v in sets.items()), [])
    assert main(args) == 0
    snaps = sorted(p.name for p in (out / "snapshots").glob("snap_*.h5"))
    assert len(snaps) == 5  # t = 0, 0.1, ..., 0.4
    ck = next(p for p in list_checkpoints(out) if 0.1 <= read_checkpoint(p).t < 0.2)
    assert main(["restart", str(ck), "--until", "0.2", "--quiet"]) == 2  # later ones there
    assert main(["restart", str(ck), "--until", "0.2", "--quiet", "--overwrite"]) == 0
    assert sorted(p.name for p in (out / "snapshots").glob("snap_*.h5")) == snaps[:3]
    assert all(read_checkpoint(p).t <= 0.2 for p in list_checkpoints(out))
    assert json.loads((out / "summary.json").read_text())["t_end"] == 0.2


def test_restart_to_an_earlier_end_than_the_folder_holds_is_refused(tmp_path, capsys):
    """``parsph restart NEWEST --until T`` into the run's own folder, whose run went on
    past T after NEWEST: refused, naming that output; ``--overwrite`` removes it, the
    VTK frames too.  (It ran: the 0.25 s run's folder kept the 0.3 and 0.4 s snapshots
    of the 0.4 s run, its last snapshot written over the 0.3 s one's index, and frames
    the ``.pvd`` no longer listed.)  A restart that ends later writes them again."""
    pytest.importorskip("pyvista")  # not in the parallel-HDF5 lane's venv
    from parsph.cli import main

    name, sets = DAM
    out = tmp_path / "r"
    args = ["run", name, "--out", str(out), "--quiet", "--checkpoint-every-time", "0.2"]
    args += sum((["--set", f"{k}={v}"] for k, v in sets.items()), ["--set", "output.vtk=true"])
    assert main(args) == 0
    ck = list_checkpoints(out)[-1]
    assert 0.2 <= read_checkpoint(ck).t < 0.25  # the newest: no later checkpoint
    capsys.readouterr()
    assert main(["restart", str(ck), "--until", "0.25", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "holds output written after" in err and "snapshots/snap_00003.h5" in err
    assert len(list((out / "snapshots").glob("snap_*.h5"))) == 5  # nothing removed
    assert main(["restart", str(ck), "--until", "0.25", "--quiet", "--overwrite"]) == 0
    times = [float(h5py.File(p, "r").attrs["t"]) for p in sorted(out.glob("snapshots/*.h5"))]
    assert times == [0.0, 0.1, 0.2, 0.25]
    frames = sorted(p.name for p in (out / "vtk").glob("*.vtp"))
    assert frames == [f"particles_water_{i:05d}.vtp" for i in range(4)]
    assert main(["restart", str(ck), "--quiet"]) == 0  # to 0.4: written again
    times = [float(h5py.File(p, "r").attrs["t"]) for p in sorted(out.glob("snapshots/*.h5"))]
    assert times == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4], abs=1e-12)
    assert times[3] > 0.3  # 3 x 0.1
    for p in (out / "snapshots" / "snap_00004.h5", out / "vtk" / "particles_water_00004.vtp"):
        p.unlink()  # as if killed just after the 0.3 s output
    assert main(["restart", str(ck), "--until", "0.3", "--quiet"]) == 0  # rounding is not past


@pytest.mark.parametrize(
    "scene, sets",
    [
        ("lake-at-rest", {"params.spacing": "0.2", "scene.t_end": "0.2"}),
        ("river-bend", {"params.spacing": "0.1", "scene.t_end": "0.1"}),
    ],
)
def test_restart_until_of_a_scene_with_derived_params(tmp_path, scene, sets):
    """``restart --until`` of built-ins whose stored params hold derived entries (the
    lake's level, the bend's centre line), which their parameters do not take back:
    the reflection scenes' end-time check read them as parameters and refused."""
    from parsph.cli import main

    out = tmp_path / "r"
    args = ["run", scene, "--out", str(out), "--quiet", "--checkpoint-every-steps", "2"]
    assert main(args + sum((["--set", f"{k}={v}"] for k, v in sets.items()), [])) == 0
    until = str(2 * float(sets["scene.t_end"]))
    assert main(["restart", str(out), "--until", until, "--quiet"]) == 0
    assert json.loads((out / "summary.json").read_text())["t_end"] == float(until)


def test_resume_with_a_later_params_t_end_continues(tmp_path):
    """A built-in's ``params.t_end`` sets only its end time: ``--resume`` with a later
    one continues the run (it was refused as another scene for ``inflow-channel``, whose
    metrics used it), as ``--set scene.t_end`` does."""
    from parsph.cli import main

    out = tmp_path / "r"
    base = ["run", "inflow-channel", "--out", str(out), "--quiet"]
    base += ["--set", "params.spacing=0.1", "--checkpoint-every-time", "0.5"]
    assert main([*base, "--set", "params.t_end=1"]) == 0
    assert main([*base, "--set", "params.t_end=1.5", "--resume"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["t_end"] == 1.5 and summary["segments"] == 2


def test_resume_of_a_completed_run_whose_checkpoints_are_damaged_does_nothing(tmp_path, capsys):
    """A resubmitted job of a completed run has nothing to do, even if no checkpoint of
    it verifies (it failed: "no valid checkpoint", exit 2)."""
    from parsph.cli import main

    name, sets = DAM
    out = tmp_path / "r"
    args = ["run", name, "--out", str(out), "--quiet", "--checkpoint-every-steps", "40"]
    args += sum((["--set", f"{k}={v}"] for k, v in sets.items()), [])
    assert main(args) == 0
    for p in list_checkpoints(out):
        p.write_bytes(b"damaged")
    capsys.readouterr()
    assert main(args + ["--resume"]) == 0
    assert "holds a completed run" in capsys.readouterr().err
    assert main(args + ["--resume", "--set", "scene.t_end=0.6"]) == 2  # to go on, it needs one
    assert "no valid checkpoint" in capsys.readouterr().err


def test_a_checkpoint_missing_a_layer_is_refused(lake_checkpoints, tmp_path, capsys):
    """A layer's group removed: refused as damaged (the header lists the layers), so
    the previous checkpoint is used (a restart failed on it with a ValueError)."""
    out, _ = lake_checkpoints
    run_dir = _copy_run(out, tmp_path / "run")
    newest = list_checkpoints(run_dir)[-1]
    with h5py.File(newest, "r+") as h5:
        del h5["particles/soil"]
    with pytest.raises(CheckpointError, match=r"layers \['water'\], the header lists"):
        read_checkpoint(newest)
    assert find_good_checkpoint(run_dir).path == list_checkpoints(run_dir)[-2]


def test_altered_bytes_are_refused(lake_checkpoints, tmp_path, capsys):
    """One flipped bit in the raw data of a particle array: the checksum catches it."""
    out, _ = lake_checkpoints
    run_dir = _copy_run(out, tmp_path / "run")
    newest = list_checkpoints(run_dir)[-1]
    with h5py.File(newest) as h5:
        offset = h5["particles/soil/h"].id.get_offset() + 8 * 3
    with open(newest, "r+b") as fh:
        fh.seek(offset)
        byte = fh.read(1)
        fh.seek(offset)
        fh.write(bytes([byte[0] ^ 0x01]))
    with pytest.raises(CheckpointError, match=r"checksum mismatch in particles/soil/h"):
        read_checkpoint(newest)
    # an explicit file: refused, and the previous one in its folder is used
    ck = find_good_checkpoint(newest)
    assert ck.path == list_checkpoints(run_dir)[-2]
    assert "checksum mismatch" in capsys.readouterr().err


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda h5: h5.attrs.__setitem__("format_version", 99), "format version 99"),
        (lambda h5: h5.attrs.__setitem__("complete", False), "incomplete"),
        (lambda h5: h5["particles/water"].attrs.__setitem__("count", 5), "do not add up"),
        (lambda h5: h5["run/next_out"].__setitem__((), 7.0), "checksum mismatch in run/next_out"),
    ],
)
def test_inconsistent_files_are_refused(lake_checkpoints, tmp_path, edit, message):
    out, _ = lake_checkpoints
    path = tmp_path / "ckpt_00000006.h5"
    shutil.copy(list_checkpoints(out)[-1], path)
    with h5py.File(path, "r+") as h5:
        edit(h5)
    with pytest.raises(CheckpointError, match=message):
        read_checkpoint(path)


def test_no_valid_checkpoint_is_an_error(tmp_path, capsys):
    from parsph.cli import main

    d = tmp_path / "run" / "checkpoints"
    d.mkdir(parents=True)
    (d / "ckpt_00000001.h5").write_bytes(b"not hdf5")
    assert find_good_checkpoint(tmp_path / "empty") is None
    with pytest.raises(CheckpointError, match="no valid checkpoint"):
        find_good_checkpoint(tmp_path / "run")
    assert main(["restart", str(tmp_path / "run"), "--quiet"]) == 2
    assert "no valid checkpoint" in capsys.readouterr().err


KILL_WRITER = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    import parsph.io.checkpoint as c
    from parsph.parallel import SerialSeam

    def write(step, n):
        c.write_checkpoint(
            sys.argv[1], seam=SerialSeam(), keep=3,
            layers={"water": {"gid": np.arange(n), "x": np.zeros((n, 2)), "h": np.ones(n)}},
            simulation={"t": float(step), "steps": step}, run={}, scene={"text": ""},
        )

    write(1, 1000)
    real = c._dataset_attrs
    def slow(ds, f):  # hold the writer inside the large write until it is killed
        real(ds, f)
        if f.name == "x":
            print("writing", flush=True)
            time.sleep(60)
    c._dataset_attrs = slow
    write(2, 2_000_000)
    """
)


def test_sigkill_during_write_keeps_previous_checkpoint(tmp_path):
    folder = tmp_path / "checkpoints"
    env = _env()
    p = subprocess.Popen(
        [sys.executable, "-c", KILL_WRITER, str(folder)], stdout=subprocess.PIPE, env=env
    )
    try:
        assert p.stdout.readline().strip() == b"writing"
        temps = list(folder.glob(".ckpt_00000002.h5.tmp-*"))
        assert len(temps) == 1 and temps[0].stat().st_size > 0
    finally:
        p.kill()
        p.wait(30)
    assert p.returncode == -signal.SIGKILL
    assert [c.name for c in list_checkpoints(tmp_path)] == ["ckpt_00000001.h5"]
    ck = find_good_checkpoint(tmp_path)
    assert ck.step == 1 and np.array_equal(ck.layers["water"]["gid"], np.arange(1000))
    # the next write removes the dead writer's temporary
    write_checkpoint(
        folder,
        seam=SerialSeam(),
        layers={"water": {"gid": np.arange(2)}},
        simulation={"t": 2.0, "steps": 2},
        run={},
        scene={},
    )
    assert not list(folder.glob(".ckpt_*")) and len(list_checkpoints(folder)) == 2


def test_sigkill_mid_write_then_restart(tmp_path):
    """The same with a real run: a killed checkpoint write of a running scene leaves the
    previous checkpoint, which restarts to the uninterrupted result."""
    script = textwrap.dedent(
        """
        import sys, time
        import parsph.io.checkpoint as c
        from parsph.run import CheckpointPolicy, resolve, run
        calls = []
        real = c._dataset_attrs
        def slow(ds, f):
            real(ds, f)
            if f.name == "h":
                calls.append(1)
                if len(calls) == 3:  # inside the third checkpoint write
                    print("writing", flush=True)
                    time.sleep(60)
        c._dataset_attrs = slow
        name, sets = sys.argv[2], dict(a.split("=", 1) for a in sys.argv[3:])
        run(resolve(name, sets), sys.argv[1], progress=False,
            checkpoints=CheckpointPolicy(every_steps=10))
        """
    )
    name, sets = DAM
    env = _env()
    args = [sys.executable, "-c", script, str(tmp_path / "cut"), name]
    p = subprocess.Popen(
        args + [f"{k}={v}" for k, v in sets.items()], stdout=subprocess.PIPE, env=env
    )
    try:
        assert p.stdout.readline().strip() == b"writing"
    finally:
        p.kill()
        p.wait(30)
    assert [c.name for c in list_checkpoints(tmp_path / "cut")] == [
        "ckpt_00000010.h5",
        "ckpt_00000020.h5",
    ]
    assert list((tmp_path / "cut" / "checkpoints").glob(".ckpt_00000030.h5.tmp-*"))
    full = _run(DAM, tmp_path / "full")
    ck = find_good_checkpoint(tmp_path / "cut")
    assert ck.step == 20
    again = _restart(ck.path, tmp_path / "again")
    assert_same_run(tmp_path / "full", tmp_path / "again", full, again)


def _parsph(*args: str) -> list[str]:
    return [sys.executable, "-m", "parsph.cli", *args]


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_a_stop_signal_mid_run_checkpoints_and_exits_zero(tmp_path, sig):
    """A running ``parsph run`` gets SIGTERM (a batch system) or SIGINT (Ctrl-C): it ends
    after the current step with a valid checkpoint, exit code 0 and status
    checkpointed; the restart completes the run."""
    out = tmp_path / "run"
    cmd = _parsph(
        "run", "dam-break-dry", "--out", str(out), "--set", "water.spacing=0.04",
        "--set", "scene.t_end=1000", "--checkpoint-every-steps", "50",
    )  # fmt: skip
    env = _env()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    try:
        deadline = time.monotonic() + 120
        while not list_checkpoints(out) and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.05)
        assert list_checkpoints(out), "the run wrote no periodic checkpoint"
        sent = time.monotonic()
        p.send_signal(getattr(signal, sig))
        stdout, stderr = p.communicate(timeout=60)
        took = time.monotonic() - sent
    finally:
        p.kill()
    assert p.returncode == 0, stderr.decode()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "checkpointed" and sig in summary["message"]
    ck = read_checkpoint(summary["checkpoint"])
    assert ck.step == summary["steps"] and ck.t == summary["t_end"] < 1000
    assert took < 30
    # restart it to a near end time: completes
    r = subprocess.run(
        _parsph("restart", str(out), "--until", str(ck.t + 0.05), "--quiet"),
        capture_output=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr.decode()
    assert json.loads((out / "summary.json").read_text())["status"] == "completed"


def test_a_second_ctrl_c_interrupts_at_once():
    """The first SIGINT only asks for a stop after the step; the second raises."""
    with StopRequest() as stop:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.01)
        assert stop.signal == "SIGINT"
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.1)


def test_walltime_stops_with_a_checkpoint(tmp_path):
    name, sets = DAM
    case = (name, dict(sets, **{"scene.t_end": "1000"}))
    # compile first: the bound is on stopping, not on Numba.  From a cold cache the
    # first step took 22 s here, and a step mid-run 17 s more, where the neighbour
    # search first met a giant source and compiled its split kernels
    _run(DAM, tmp_path / "warm")
    x = np.linspace(0.0, 1.0, 20)[:, None]
    l = np.full(20, 0.05)
    l[-1] = 5.0  # a giant: l > GIANT * median(l)
    neighbour_list(x, l, x, l, build_cells(x, np.arange(20), np.zeros(1), 2.0 * l.max()))
    clock = WallClock(3.0, margin_s=0.0, start=time.monotonic())
    s = _run(case, tmp_path / "w", clock=clock)
    assert s["status"] == "checkpointed" and "wall time" in s["message"]
    assert read_checkpoint(s["checkpoint"]).step == s["steps"]
    assert clock.elapsed() < 3.0 + 5.0


# --------------------------------------------------------------------- write speed


def _million(rank: int = 0, size: int = 1, n: int = 1_000_000) -> dict:
    """This rank's share of 1e6 2D particles (8e5 water, 2e5 soil), as the benchmark."""
    return synthetic_layers(n, rank, size)


def _write_million(folder, seam, layers, writer="auto"):
    return write_checkpoint(
        folder,
        seam=seam,
        layers=layers,
        simulation={"t": 1.0, "steps": 1},
        run={},
        scene={"text": ""},
        writer=writer,
    )


def test_million_particle_checkpoint_within_5_s(tmp_path):
    layers = _million()
    info = _write_million(tmp_path, SerialSeam(), layers)
    assert info.writer == "root" and info.nbytes > 56e6
    assert info.seconds <= 5.0, f"{info.seconds:.2f} s ({info.mb_per_s:.0f} MB/s)"
    ck = read_checkpoint(info.path)
    for name in layers:
        for k in layers[name]:
            assert np.array_equal(ck.layers[name][k], layers[name][k])


# --------------------------------------------------------------------- MPI


def _mpi_seam():
    from parsph.parallel.strips import StripSeam

    return StripSeam()


WRITERS = ["root", pytest.param("mpio", marks=pytest.mark.skipif(
    not mpio_available(), reason="h5py without MPI (the mpio lane runs it)"))]  # fmt: skip


@pytest.mark.mpi(min_size=2)
@pytest.mark.parametrize("writer", WRITERS)
def test_mpi_restart_equivalence_open_boundary(tmp_path_factory, writer):
    """2 -> 2 and 2 -> 1 ranks on strips through an open end, restarted after particles
    left: bitwise equal to the 2-rank run."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    seam = _mpi_seam()
    base = Path(comm.bcast(str(tmp_path_factory.mktemp("mpi")) if comm.rank == 0 else None))
    policy = CheckpointPolicy(every_steps=150, keep=0, writer=writer)
    full = _run(PULSE, base / "full", seam=seam, checkpoints=policy)
    late = comm.bcast(str(_after_outflow(base / "full")) if comm.rank == 0 else None)
    two = _restart(Path(late), base / "two", seam=seam, checkpoints=policy)
    comm.Barrier()
    if comm.rank == 0:
        assert full["metrics"]["volume_out"] > 0.2
        serial = _run(PULSE, base / "serial")  # the strips give the serial run's bits
        assert_same_run(base / "full", base / "serial", full, serial)
        assert_same_run(base / "full", base / "two", full, two)
        one = _restart(Path(late), base / "one")  # 2 -> 1
        assert_same_run(base / "full", base / "one", full, one)
    comm.Barrier()


# a channel filling from an inflow (1D; its open end is reached after 3 s)
INFLOW = (
    "inflow-channel",
    {"params.spacing": "0.05", "params.length": "10", "params.gauge": "4", "scene.t_end": "3"},
)


@pytest.mark.mpi(min_size=2)
def test_mpi_restart_equivalence_inflow(tmp_path_factory):
    """2 -> 2 and 2 -> 1 ranks through an inflow (its rows made and its state shared
    between the strips), restarted while the channel fills: bitwise equal to the
    2-rank run, which is the serial run."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    seam = _mpi_seam()
    base = Path(comm.bcast(str(tmp_path_factory.mktemp("mpi")) if comm.rank == 0 else None))
    policy = CheckpointPolicy(every_steps=120, keep=0)
    full = _run(INFLOW, base / "full", seam=seam, checkpoints=policy)
    mid = comm.bcast(str(list_checkpoints(base / "full")[1]) if comm.rank == 0 else None)
    two = _restart(Path(mid), base / "two", seam=seam, checkpoints=policy)
    comm.Barrier()
    if comm.rank == 0:
        assert read_checkpoint(mid).simulation["open_water"]["inflows"][0]["rows_made"] > 0
        serial = _run(INFLOW, base / "serial")
        assert_same_run(base / "full", base / "serial", full, serial)
        assert_same_run(base / "full", base / "two", full, two)
        one = _restart(Path(mid), base / "one")  # 2 -> 1
        assert_same_run(base / "full", base / "one", full, one)
    comm.Barrier()


@pytest.mark.mpi(min_size=2)
@pytest.mark.parametrize("writer", WRITERS)
def test_mpi_restart_equivalence(tmp_path_factory, writer):
    """2 -> 2 and 2 -> 1 ranks (and 1 -> 2) on strips, two layers: bitwise equal to the
    2-rank run."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    seam = _mpi_seam()
    base = Path(comm.bcast(str(tmp_path_factory.mktemp("mpi")) if comm.rank == 0 else None))
    policy = CheckpointPolicy(every_steps=8, keep=0, writer=writer)
    full = _run(LAKE, base / "full", seam=seam, checkpoints=policy)
    cks = list_checkpoints(base / "full")
    mid = cks[len(cks) // 2]
    with h5py.File(mid) as h5:
        assert h5.attrs["writer"] == writer and h5.attrs["ranks"] == comm.size
    two = _restart(mid, base / "two", seam=seam, checkpoints=policy)
    comm.Barrier()
    if comm.rank == 0:
        assert_same_run(base / "full", base / "two", full, two)
        one = _restart(mid, base / "one")  # 2 -> 1
        assert_same_run(base / "full", base / "one", full, one)
        _run(LAKE, base / "serial", checkpoints=CheckpointPolicy(every_steps=8, keep=0))
    comm.Barrier()
    serial_mid = list_checkpoints(base / "serial")[len(cks) // 2]
    back = _restart(serial_mid, base / "up", seam=seam)  # 1 -> 2
    comm.Barrier()
    if comm.rank == 0:
        assert_same_run(base / "full", base / "up", full, back)


@pytest.mark.mpi(min_size=2)
def test_mpi_stop_is_agreed_by_all_ranks(tmp_path_factory):
    """Only rank 1 is asked to stop: both ranks stop after the same step, none hangs,
    and both give its reason (rank 0 said "a stop request on another rank", and so did
    a 2-rank run stopped by its wall time when rank 0 was not the one late)."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    seam = _mpi_seam()
    base = Path(comm.bcast(str(tmp_path_factory.mktemp("stop")) if comm.rank == 0 else None))
    stop = StopAfter(25) if comm.rank == 1 else StopRequest()
    s = _run(DAM, base / "cut", seam=seam, stop=stop)
    steps = comm.allgather(s["steps"])
    assert steps == [25] * comm.size and s["status"] == "checkpointed"
    assert s["message"].startswith("stopped by a stop request at")
    assert len(set(comm.allgather(s["message"]))) == 1
    comm.Barrier()
    assert read_checkpoint(s["checkpoint"]).step == 25


@pytest.mark.mpi(min_size=2)
@pytest.mark.parametrize("writer", WRITERS)
def test_mpi_million_particle_checkpoint(tmp_path_factory, writer):
    """Each rank owns half of 1e6 particles (a real split, no replication): the file holds
    rank 0's rows then rank 1's, every block verifies, and the write takes <= 5 s."""
    from mpi4py import MPI

    from parsph.parallel.seam import MpiSeam

    comm = MPI.COMM_WORLD
    seam = MpiSeam()
    base = Path(comm.bcast(str(tmp_path_factory.mktemp("big")) if comm.rank == 0 else None))
    layers = _million(comm.rank, comm.size)
    info = _write_million(base, seam, layers, writer)
    assert info.writer == writer
    if comm.rank == 0:
        assert info.seconds <= 5.0, f"{info.seconds:.2f} s ({info.mb_per_s:.0f} MB/s)"
    parts = comm.gather(layers, root=0)
    if comm.rank == 0:
        ck = read_checkpoint(info.path)
        assert ck.attrs["writer"] == writer and ck.attrs["ranks"] == comm.size
        for name in layers:
            for k in layers[name]:
                whole = np.concatenate([p[name][k] for p in parts])
                assert np.array_equal(ck.layers[name][k], whole), (name, k)
    comm.Barrier()


@pytest.mark.mpi(min_size=2)
@pytest.mark.parametrize("writer", WRITERS)
def test_mpi_failed_checkpoint_does_not_hang(tmp_path_factory, writer):
    """A checkpoint that cannot be written fails on every rank alike: no rank hangs."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    base = Path(comm.bcast(str(tmp_path_factory.mktemp("odd")) if comm.rank == 0 else None))
    policy = CheckpointPolicy(every_steps=30, writer=writer)
    s = run(_odd_scene(), base / "a", seam=_mpi_seam(), progress=False, checkpoints=policy)
    assert s["status"] == "completed" and not list_checkpoints(base / "a")
    s = run(_odd_scene(), base / "b", seam=_mpi_seam(), progress=False, stop=StopAfter(5))
    assert comm.allgather(s["status"]) == ["failed"] * comm.size


def test_a_checkpoint_time_below_the_rounding_of_t_does_not_hang(tmp_path):
    """``--checkpoint-every-time 1e-20``: the next checkpoint time was found by adding
    the interval until past t, which never ended once it was below t's rounding (the
    run hung at 100 % CPU, deaf to SIGTERM).  Each step now writes one.  Run in a
    process of its own, so that the old code fails on the timeout, not hangs."""
    import subprocess
    import sys

    out = tmp_path / "tiny"
    sets = ["--set", "water.spacing=0.1", "--set", "scene.t_end=0.05"]
    cmd = [sys.executable, "-m", "parsph", "run", "dam-break-dry", "--out", str(out), "--quiet"]
    cmd += [*sets, "--checkpoint-every-time", "1e-20"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    assert len(list_checkpoints(out / "checkpoints")) == 3  # keep 3


def test_the_next_checkpoint_time_is_the_next_multiple_however_t_rounds():
    """A step ending on t = fl(k e) (an output time with output.every = e) can give
    fl(t / e) just below k: the next time came out at t itself, and a second
    checkpoint was written a step later (47 instead of 42 to 30 s at e = 0.7)."""
    from parsph.run import _next_multiple

    for e in (0.1, 0.7, 0.3):
        for k in range(1, 500):
            t = k * e
            assert t < _next_multiple(t, e) == pytest.approx((k + 1) * e, rel=1e-12)
    assert _next_multiple(1.0, 1e-20) == math.nextafter(1.0, 2.0)


def test_a_disk_without_room_costs_the_checkpoints_and_snapshots_not_the_run(
    tmp_path, monkeypatch, capsys
):
    """A full disk met by HDF5 as it flushed crashed the process (tracebacks, then a
    segmentation fault, no summary).  The room is now asked before a file is opened:
    the checkpoint or snapshot is not written, with a warning, and the run goes on."""
    import shutil

    real = shutil.disk_usage

    def nearly_full(path):
        return real(path)._replace(free=50_000)

    monkeypatch.setattr(shutil, "disk_usage", nearly_full)
    s = _run(DAM, tmp_path / "full", checkpoints=CheckpointPolicy(every_steps=5))
    assert s["status"] == "completed"
    assert not list_checkpoints(tmp_path / "full" / "checkpoints")
    assert not list((tmp_path / "full" / "snapshots").glob("*.h5"))
    err = capsys.readouterr().err
    assert "not written" in err and "MB free on the disk" in err
    assert err.count("warning: snapshot") == 5  # t = 0, 0.1, 0.2, 0.3 and the end


def test_a_vtk_frame_without_room_is_skipped_not_a_crash(tmp_path, monkeypatch, capsys):
    """VTK's writer meeting a full disk crashed the process (a segmentation fault, no
    summary, a frame's temporary left).  The room is asked first, as for HDF5: a frame
    that does not fit is not written, with a warning, and the run goes on."""
    pytest.importorskip("pyvista")
    import parsph.io.vtk as vtk_mod

    monkeypatch.setattr(vtk_mod, "disk_short", lambda *a: "0.1 MB needed, 0 MB free")
    name, sets = DAM
    s = _run((name, sets | {"output.vtk": "true"}), tmp_path / "v")
    assert s["status"] == "completed"
    assert "VTK frame of water not written" in capsys.readouterr().err
    assert not list((tmp_path / "v").rglob("*.vtp")) and not list((tmp_path / "v").rglob(".*"))
    assert json.loads((tmp_path / "v" / "summary.json").read_text())["status"] == "completed"


def test_atomic_path_never_leaves_a_file_cut_off():
    """A write that fails leaves the earlier whole file (or none), and no temporary."""
    import tempfile

    from parsph.io.summary import atomic_path

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "gauges.csv"
        path.write_text("whole\n")
        with pytest.raises(OSError), atomic_path(path) as tmp:
            tmp.write_text("cut of")
            raise OSError(28, "No space left on device")
        assert path.read_text() == "whole\n" and os.listdir(d) == ["gauges.csv"]
        with atomic_path(path) as tmp:
            assert tmp.suffix == ".csv" and tmp.parent == path.parent
            tmp.write_text("new\n")
        assert path.read_text() == "new\n" and os.listdir(d) == ["gauges.csv"]


def test_outputs_a_full_disk_refuses_at_the_end_leave_a_summary_that_says_so(
    tmp_path, monkeypatch, capsys
):
    """The run's last outputs (gauges, maxima, plots) took the last room and
    summary.json was lost while stdout named it, or a restart's outputs cut off the
    earlier whole ones.  Now each goes through a temporary name, the summary says
    which did not land, and a summary that cannot be written is said to be lost."""
    from parsph.cli import main
    from parsph.io import maxima as maxima_mod
    from parsph.io import summary as summary_mod

    def full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(maxima_mod.Maxima, "write", full)
    out = tmp_path / "m"
    args = ["run", DAM[0], "--out", str(out), "--quiet"]
    args += sum((["--set", f"{k}={v}"] for k, v in DAM[1].items()), [])
    assert main(args) == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and "maxima grids not written" in s["message"]
    assert s["metrics"]["l1_depth_error_rel"] > 0  # the run's numbers are kept
    assert "summary in" in capsys.readouterr().out
    # the summary too: the one on disk says the outputs did not all land
    writes = []
    real = summary_mod.write_summary

    def first_only(folder, summary):
        writes.append(summary["status"])
        if len(writes) > 1:
            full()
        return real(folder, summary)

    monkeypatch.setattr(summary_mod, "write_summary", first_only)
    monkeypatch.setattr("parsph.io.write_summary", first_only)
    assert main(args + ["--overwrite"]) == 1
    captured = capsys.readouterr()
    assert "summary.json not written: [Errno 28]" in captured.out
    assert "summary.json not written (the one there says" in captured.err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and "not all landed" in s["message"]


def test_a_restart_without_room_for_the_earlier_snapshots_warns_and_runs(
    tmp_path, monkeypatch, capsys
):
    """A restart into another folder copies the earlier snapshots; a full disk crashed
    it (a traceback, no summary, a snapshot cut off under its name).  Now the ones not
    copied are named in a warning and the run goes on."""
    out = tmp_path / "a"
    _run(DAM, out, checkpoints=CheckpointPolicy(every_time=0.2))
    ck = next(p for p in list_checkpoints(out) if 0.2 <= read_checkpoint(p).t < 0.3)
    real = shutil.copy2

    def cut_off(src, dst, *a, **k):
        if str(src).endswith(".h5") and "snap_00001" in str(src):
            Path(dst).write_bytes(Path(src).read_bytes()[:100])
            raise OSError(28, "No space left on device")
        return real(src, dst, *a, **k)

    monkeypatch.setattr(shutil, "copy2", cut_off)
    s = _restart(ck, tmp_path / "b")
    assert s["status"] == "completed"
    assert "1 snapshot(s) of the run before the restart are not in" in capsys.readouterr().err
    names = sorted(p.name for p in (tmp_path / "b" / "snapshots").iterdir())
    assert names == ["snap_00000.h5", "snap_00002.h5", "snap_00003.h5", "snap_00004.h5"]


def test_an_output_folder_that_cannot_be_written_is_the_runs_error(tmp_path, monkeypatch, capsys):
    """An existing ``--out`` that cannot be written (read-only), or a disk full from the
    start, gave a traceback (and an empty scene.toml); now exit 2, naming it."""
    from parsph import run as run_mod
    from parsph.cli import main

    def read_only(path, text):
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(run_mod, "_atomic_write_text", read_only)
    out = tmp_path / "ro"
    out.mkdir()
    assert main(["run", DAM[0], "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "cannot write into" in err and "Read-only file system" in err
    assert not (out / "scene.toml").exists()


def test_a_restart_takes_the_checkpoint_interval_it_is_given_at_once(tmp_path):
    """A restart with another ``--checkpoint-every-time`` kept the next time of the
    earlier interval: from a checkpoint at 0.2 s of a 0.2 s interval, given 0.05 s,
    the first came at 0.4 s, none in between."""
    out = tmp_path / "a"
    _run(DAM, out, checkpoints=CheckpointPolicy(every_time=0.2, keep=0))
    ck = next(p for p in list_checkpoints(out) if 0.2 <= read_checkpoint(p).t < 0.25)
    _restart(ck, tmp_path / "b", checkpoints=CheckpointPolicy(every_time=0.05, keep=0))
    times = sorted(read_checkpoint(p).t for p in list_checkpoints(tmp_path / "b"))
    assert times[:3] == pytest.approx([0.25, 0.3, 0.35], abs=0.01)


def test_a_restart_keeps_its_own_next_checkpoint_time_for_the_same_interval():
    """With the interval unchanged the stored next time is kept, to the bit: recomputed
    from t = 1.7 it rounded to 1.8 where the run without the restart checkpointed at
    fl(17 x 0.1) = 1.7000000000000002.  A new interval applies from the restart's time."""
    from parsph.run import _next_multiple, _restart_checkpoint_time

    assert _next_multiple(1.7, 0.1) == pytest.approx(1.8)
    assert _restart_checkpoint_time(1.7, 17 * 0.1, 0.1) == 17 * 0.1
    assert _restart_checkpoint_time(0.5, 1.0, 0.1) == pytest.approx(0.6)
    assert _restart_checkpoint_time(0.3, 0.4, 0.5) == 0.5
    assert _restart_checkpoint_time(0.3, math.inf, 0.5) == 0.5
