"""The parallel seam: serial implementation, and MPI reductions under mpiexec -n 2."""

from pathlib import Path

import numpy as np
import pytest

from parsph.parallel import SerialSeam, make_seam


def test_serial_seam_without_mpi():
    s = SerialSeam()
    assert (s.rank, s.size, s.is_root) == (0, 1, True)
    assert s.min(3.0) == 3.0 and s.sum(2.5) == 2.5
    assert np.array_equal(s.gather(np.arange(3)), np.arange(3))


def test_make_seam_is_serial_outside_a_launcher(monkeypatch):
    from parsph.parallel.seam import MPI_LAUNCHER_ENV

    for k in MPI_LAUNCHER_ENV:
        monkeypatch.delenv(k, raising=False)
    assert isinstance(make_seam(), SerialSeam)


@pytest.mark.mpi(min_size=2)
def test_mpi_reductions_and_global_dt():
    from parsph.parallel.seam import MpiSeam

    seam = MpiSeam()
    r, n = seam.rank, seam.size
    # one global dt: the minimum over all ranks
    assert seam.min(0.1 + r) == 0.1
    assert seam.max(float(r)) == n - 1
    assert seam.sum(float(r + 1)) == n * (n + 1) / 2
    g = seam.gather(np.full((r + 1, 2), r, dtype=np.float64))
    if r == 0:
        expect = np.concatenate([np.full((k + 1, 2), k, float) for k in range(n)])
        assert np.array_equal(g, expect)
    else:
        assert g is None
    assert seam.bcast({"t": 1.5} if r == 0 else None) == {"t": 1.5}


@pytest.mark.mpi(min_size=2)
def test_cli_under_mpi_gives_the_serial_result_once(tmp_path, capsys):
    """``mpiexec -n 2 parsph run`` (strip decomposition): one summary.json, written by
    rank 0, with the serial run's numbers bit for bit."""
    import json

    from mpi4py import MPI

    from parsph.cli import main
    from parsph.parallel import SerialSeam
    from parsph.run import resolve, run

    comm = MPI.COMM_WORLD
    out = comm.bcast(str(tmp_path) if comm.rank == 0 else None)
    args = ["run", "dam-break-dry", "--quiet", "--set", "water.spacing=0.05"]
    assert main(args + ["--out", out + "/mpi"]) == 0
    comm.Barrier()
    if comm.rank == 0:
        s = json.loads((Path(out) / "mpi" / "summary.json").read_text())
        assert s["ranks"] == comm.size and s["status"] == "completed"
        ref = run(
            resolve("dam-break-dry", {"water.spacing": "0.05"}),
            Path(out) / "serial",
            seam=SerialSeam(),
            progress=False,
        )
        assert s["metrics"] == json.loads(json.dumps(ref["metrics"]))
        assert s["steps"] == ref["steps"]


@pytest.mark.mpi(min_size=2)
def test_cli_inflow_under_mpi_is_a_clean_error(tmp_path, capsys):
    """Inflow lines run on one rank only: ``mpiexec -n 2 parsph run inflow-channel`` ends
    with the reason on stderr and exit code 2 on every rank, no traceback, no output."""
    from mpi4py import MPI

    from parsph.cli import main

    out = MPI.COMM_WORLD.bcast(str(tmp_path / "inflow") if MPI.COMM_WORLD.rank == 0 else None)
    assert main(["run", "inflow-channel", "--quiet", "--out", out]) == 2
    err = capsys.readouterr().err
    if MPI.COMM_WORLD.rank == 0:
        assert "inflow lines run on one MPI rank only" in err and "Traceback" not in err
    assert not Path(out).exists()


def test_runs_with_no_mpi_library(monkeypatch, tmp_path):
    """The package imports and runs serially when mpi4py cannot be imported at all."""
    import sys

    monkeypatch.setitem(sys.modules, "mpi4py", None)
    monkeypatch.setenv("PMI_RANK", "0")  # even as if launched by mpiexec
    from parsph.cli import main

    out = tmp_path / "run"
    assert (
        main(
            [
                "run",
                "dam-break-dry",
                "--quiet",
                "--out",
                str(out),
                "--set",
                "water.spacing=0.2",
                "--set",
                "scene.t_end=0.2",
            ]
        )
        == 0
    )
    assert (out / "summary.json").exists()
