"""A run that goes wrong stops at once, says what happened and keeps a diagnostic snapshot."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from parsph import simulation
from parsph.cli import main

from conftest import off_dem_scene


def test_nan_is_detected_and_reported(tmp_path, monkeypatch):
    real = simulation.water.water_rates
    calls = {"n": 0}

    def poisoned(*args):
        out = real(*args)  # accel first
        calls["n"] += 1
        if calls["n"] == 7:
            out[0][3, 0] = np.nan
        return out

    monkeypatch.setattr(simulation.water, "water_rates", poisoned)
    out = tmp_path / "run"
    code = main(
        ["run", "dam-break-dry", "--out", str(out), "--quiet", "--set", "water.spacing=0.1"]
    )
    assert code == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed"
    assert "non-finite" in s["message"] and "gid=" in s["message"]
    assert "water momentum" in s["message"]
    assert (out / "failure.h5").exists()
    # the message's t is the rejected state's; it names the one failure.h5 holds
    import h5py

    with h5py.File(out / "failure.h5") as h5:
        t, step = float(h5.attrs["t"]), int(h5.attrs["step"])
    assert f"failure.h5 holds the particles at t={t:.6g} s, step {step})" in s["message"]


def test_an_overflowing_speed_fails_instead_of_stalling(tmp_path, monkeypatch):
    """A speed of 1e200 m/s overflows the CFL limit to a zero step: the run fails at
    once (before, the collapse check, relative to the first step, never fired and the
    run stepped by 0 s forever).  Validation refuses such an initial speed
    (scene_io.MAX_STEPS); lifted here to reach the run's own guard."""
    monkeypatch.setattr("parsph.scene_io.MAX_STEPS", math.inf)
    out = tmp_path / "run"
    sets = ["water.spacing=0.1", "water.regions[0].velocity=[1e200]", "scene.t_end=0.1"]
    code = main(
        ["run", "dam-break-dry", "--out", str(out), "--quiet"]
        + [a for s in sets for a in ("--set", s)]
    )
    assert code == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and s["steps"] == 0
    assert "time step is 0 s" in s["message"]
    assert (out / "failure.h5").exists()


def _snapshot(path):
    import h5py

    with h5py.File(path, "r") as f:
        return {f"{n}/{k}": f[n][k][()] for n in f for k in f[n]}, dict(f.attrs)


@pytest.mark.mpi(min_size=2)
def test_mpi_water_off_a_dem_fails_on_every_rank_as_serially(tmp_path):
    """``mpiexec -n 2`` on a DEM the water runs off: every rank ends the run ``failed``
    at the same step (the end-of-step position check is collective; inside the step the
    grid is looked up at its nearest point), and failure.h5 holds the serial run's state
    bit for bit.  Before, the one rank holding the particle raised inside a collective
    and the job aborted."""
    from mpi4py import MPI

    from parsph.parallel import SerialSeam
    from parsph.run import resolve, run

    comm = MPI.COMM_WORLD
    root = Path(comm.bcast(str(tmp_path) if comm.rank == 0 else None))
    if comm.rank == 0:
        off_dem_scene(root)
    comm.Barrier()
    assert main(["run", str(root / "off.toml"), "--out", str(root / "mpi"), "--quiet"]) == 1
    comm.Barrier()
    got = ref = None
    if comm.rank == 0:
        ref = run(resolve(str(root / "off.toml")), root / "one", seam=SerialSeam(), progress=False)
        ref = json.loads(json.dumps(ref))
        got = json.loads((root / "mpi" / "summary.json").read_text())
        a, b = _snapshot(root / "mpi" / "failure.h5"), _snapshot(root / "one" / "failure.h5")
        same = sorted(a[0]) == sorted(b[0]) and all(np.array_equal(a[0][k], b[0][k]) for k in b[0])
        got["same_snapshot"] = same and a[1]["step"] == b[1]["step"] and a[1]["t"] == b[1]["t"]
    got, ref = comm.bcast((got, ref))  # every rank asserts: no rank left waiting
    assert got["ranks"] == comm.size and got["status"] == ref["status"] == "failed"
    assert "a particle left the terrain" in got["message"]
    assert "outside the grid extent" in got["message"]
    assert got["steps"] == ref["steps"] > 0 and got["t_end"] == ref["t_end"]
    assert got["same_snapshot"]


@pytest.mark.mpi(min_size=2)
def test_mpi_a_nan_on_one_rank_fails_every_rank_with_a_snapshot(tmp_path, monkeypatch):
    """A NaN in one rank's water momentum: every rank ends ``failed`` with its message and
    rank 0 writes failure.h5 of all ranks' particles (the gather is collective; before,
    rank 0 gathered alone, the other rank entered another collective and the job
    aborted: "array is too big")."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    real = simulation.water.water_rates
    calls = {"n": 0}

    def poisoned(*args):
        out = real(*args)
        calls["n"] += 1
        if comm.rank == comm.size - 1 and calls["n"] == 7 and len(out[0]):
            out[0][0, 0] = np.nan
        return out

    monkeypatch.setattr(simulation.water, "water_rates", poisoned)
    out = Path(comm.bcast(str(tmp_path) if comm.rank == 0 else None)) / "run"
    code = main(
        ["run", "dam-break-dry", "--out", str(out), "--quiet", "--set", "water.spacing=0.1"]
    )
    comm.Barrier()
    s = json.loads((out / "summary.json").read_text()) if comm.rank == 0 else None
    s = comm.bcast(s)
    assert code == 1 and s["status"] == "failed" and s["ranks"] == comm.size
    assert "non-finite" in s["message"] and "water momentum" in s["message"]
    assert comm.bcast((out / "failure.h5").exists() if comm.rank == 0 else None)
