"""Strip decomposition: cuts, and bitwise-identical results on any number of ranks.

Run the MPI tests with ``mpiexec -n 2 python -m pytest --with-mpi -m mpi``;
the 3- and 4-rank runs (``slow``) launch ``mpiexec`` themselves.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import pytest
from strip_cases import CASES, differences, final_state

from parsph.parallel.strips import balanced_cuts, centre_line_abscissa, gap, owner

HERE = Path(__file__).parent


# ------------------------------------------------------------------ serial units
def test_balanced_cuts_split_counts_evenly_and_cover_the_line():
    s = np.arange(10.0)
    cuts = balanced_cuts(s, 4)
    assert cuts[0] == -math.inf and cuts[-1] == math.inf
    assert cuts[1:-1].tolist() == [1.5, 4.5, 6.5]
    assert np.bincount(owner(s, cuts), minlength=4).tolist() == [2, 3, 2, 3]


def test_cuts_with_fewer_particles_than_strips_leave_strips_empty():
    cuts = balanced_cuts(np.array([1.0, 2.0]), 4)
    counts = np.bincount(owner(np.array([1.0, 2.0]), cuts), minlength=4)
    assert counts.sum() == 2 and (counts == 0).sum() == 2
    assert np.all(np.diff(cuts) >= 0)
    assert balanced_cuts(np.empty(0), 3)[1:-1].tolist() == [0.0, 0.0]


def test_gap_is_the_distance_to_an_interval():
    assert gap(1.0, 2.0, np.array([0.0, 1.5, 3.5])).tolist() == [1.0, 0.0, 1.5]


def test_centre_line_abscissa_is_the_arc_length_of_the_nearest_point():
    t = np.linspace(0.0, np.pi / 2, 7)
    line = np.column_stack([2.0 * np.cos(t), 2.0 * np.sin(t)])
    seg = np.hypot(*(line[1] - line[0]))
    # on the line and off it on the outer bank, the vertices' abscissae
    for r in (2.0, 2.5):
        s = centre_line_abscissa(np.column_stack([r * np.cos(t), r * np.sin(t)]), line)
        np.testing.assert_allclose(s, seg * np.arange(7), rtol=0, atol=1e-12)
    # on the inner bank, the nearest point lies on a segment: s grows along the bend
    tt = np.linspace(0.0, np.pi / 2, 50)
    s = centre_line_abscissa(np.column_stack([1.5 * np.cos(tt), 1.5 * np.sin(tt)]), line)
    assert np.all(np.diff(s) > 0) and 0.0 <= s[0] < seg and 5 * seg < s[-1] <= 6 * seg
    # beyond the ends: clamped to the end points
    s = centre_line_abscissa(np.array([[2.0, -1.0], [-1.0, 2.0]]), line)
    np.testing.assert_allclose(s, [0.0, 6 * seg], atol=1e-12)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 Numba threads")
@pytest.mark.parametrize("name", ["bouchut-lake", "thacker", "river-bend"])
def test_independent_of_thread_count(name):
    """The second level of parallelism: 1 and 2 Numba threads, bitwise (1D two layers,
    2D water, 2D two layers)."""
    a = final_state(name, CASES[name], threads=1)
    b = final_state(name, CASES[name], threads=2)
    assert differences(a, b) == []


# ------------------------------------------------------------------ 2 ranks, in process
def _strip_seam(**kw):
    from mpi4py import MPI

    from parsph.parallel.strips import StripSeam

    return StripSeam(MPI.COMM_WORLD, **kw)


def _serial_on_root(name, sets, comm):
    return final_state(name, sets, threads=1) if comm.rank == 0 else None


def _check_bitwise(name, sets, **seam_kw):
    # one Numba thread per rank: spinning thread pools on an oversubscribed machine crawl
    seam = _strip_seam(**seam_kw)
    got = final_state(name, sets, seam=seam, threads=1)
    ref = _serial_on_root(name, sets, seam.comm)
    if seam.rank == 0:
        assert differences(ref, got) == [], name
    return got


@pytest.mark.mpi(min_size=2)
def test_bouchut_lake_bitwise_with_particles_crossing_cuts():
    """Both layers, cuts inside the sliding soil: particles migrate, results stay bitwise."""
    from mpi4py import MPI

    n = MPI.COMM_WORLD.size
    cuts = np.linspace(2.2, 3.0, n + 1)[1:] if n > 1 else []
    got = _check_bitwise("bouchut-lake", CASES["bouchut-lake"], cuts=cuts[: n - 1], imbalance=9e9)
    assert got["migrated"] > 0 and got["recuts"] == 0


@pytest.mark.mpi(min_size=2)
def test_bouchut_lake_bitwise_through_recuts():
    """Unbalanced first cuts are re-cut (logged) at the first step: still bitwise."""
    from mpi4py import MPI

    n = MPI.COMM_WORLD.size
    cuts = [2.6 + 0.1 * k for k in range(n - 1)]
    got = _check_bitwise("bouchut-lake", CASES["bouchut-lake"], cuts=cuts, imbalance=0.1)
    assert got["recuts"] > 0 and got["migrated"] > 0


@pytest.mark.mpi(min_size=2)
def test_bouchut_lake_bitwise_with_an_empty_rank():
    """All particles on rank 0 and gauges there: the other ranks own nothing, nothing breaks."""
    from mpi4py import MPI

    n = MPI.COMM_WORLD.size
    got = _check_bitwise(
        "bouchut-lake", CASES["bouchut-lake"], cuts=[50.0 + k for k in range(n - 1)], imbalance=9e9
    )
    assert got["migrated"] == 0


@pytest.mark.mpi(min_size=2)
def test_soil_flowing_out_across_an_open_line_bitwise(tmp_path):
    """A soil layer leaving through an open line on the last rank (its outflow buffers
    and removal there), particles crossing the cuts: bitwise those of one rank."""
    from mpi4py import MPI
    from test_open_boundaries import _sliding_layer_cut_by_an_open_line

    from parsph.scene_io import scene_to_toml

    n = MPI.COMM_WORLD.size
    scene_file = tmp_path / "cut_layer.toml"  # each rank its own copy, the same text
    scene_file.write_text(scene_to_toml(_sliding_layer_cut_by_an_open_line().scene))
    cuts = np.linspace(6.0, 12.0, n + 1)[1:-1] if n > 2 else [10.0]
    got = _check_bitwise(str(scene_file), {"scene.t_end": "1.0"}, cuts=cuts, imbalance=9e9)
    assert got["migrated"] > 0


@pytest.mark.mpi(min_size=2)
def test_open_lines_crossing_a_cut_bitwise():
    """2D, a hump spreading to open lines on all four sides of a square; the cut at
    x = 8 m crosses the lines y = 0 and y = 16 m, so buffers and star-state fits near
    the cut are evaluated on both ranks (before the layer's halo was widened for its
    open lines, 5e-8 m apart in the depths after 2 s)."""
    from mpi4py import MPI

    n = MPI.COMM_WORLD.size
    cuts = np.linspace(6.0, 10.0, n + 1)[1:-1] if n > 2 else [8.0]
    sets = {
        "params.case": "line45",
        "params.spacing": "0.2",
        "params.wall_case": "false",
        "scene.t_end": "2.0",
    }
    _check_bitwise("reflection-2d", sets, cuts=cuts, imbalance=9e9)


FILL_2D = """[scene]
name = "fill"
dim = 2
t_end = 2.0
[terrain]
extent = [[0.0, 4.0], [0.0, 2.0]]
expr = "0"
[water]
spacing = 0.2
[[water.regions]]
kind = "all"
level = 1.0
[[walls]]
points = [[0.0, 0.0], [4.0, 0.0]]
[[walls]]
points = [[4.0, 2.0], [0.0, 2.0]]
[[open]]
points = [[0.0, 2.0], [0.0, 0.0]]
level = 1.1
[[open]]
points = [[4.0, 0.0], [4.0, 2.0]]
level = 1.1
"""


@pytest.mark.mpi(min_size=2)
def test_inflow_through_open_lines_bitwise(tmp_path):
    """2D, still water 1 m deep between two open lines whose level is 1.1 m: water comes
    in through both.  The first cut lies 0.3 m from the left line, so that line's fits
    see particles of two ranks and its new particles land on the rank that owns them;
    every rank advances every line point's column alike."""
    from mpi4py import MPI

    n = MPI.COMM_WORLD.size
    scene_file = tmp_path / "fill.toml"  # each rank its own copy, the same text
    scene_file.write_text(FILL_2D)
    cuts = [0.3] + list(np.linspace(1.0, 3.0, n - 1)[1:]) if n > 2 else [0.3]
    got = _check_bitwise(str(scene_file), {}, cuts=cuts, imbalance=9e9)
    gid = got["water.gid"]
    from parsph.open_boundaries import ABSORB_GID_BASE

    assert (gid >= ABSORB_GID_BASE).sum() >= 20  # made at the lines (a row of ten at each)


@pytest.mark.mpi(min_size=2)
def test_thacker_2d_bitwise_with_particles_crossing_the_cut():
    """2D water over a paraboloid, walls all round, strips along x cut through the basin."""
    from mpi4py import MPI

    n = MPI.COMM_WORLD.size
    cuts = np.linspace(1.0, 3.0, n + 1)[1:-1] if n > 2 else [2.0]
    got = _check_bitwise("thacker", CASES["thacker"], cuts=cuts[: n - 1], imbalance=9e9)
    assert got["migrated"] > 0


@pytest.mark.mpi(min_size=2)
def test_river_bend_curved_strips_bitwise_with_migration_and_a_recut():
    """2D, both layers, strips along the centre line of a bend; the first cut sits at the
    soil's lower end, the sliding soil crosses it and the imbalance triggers a re-cut."""
    from mpi4py import MPI

    n = MPI.COMM_WORLD.size
    cuts = np.linspace(1.43, 3.5, n)[: n - 1]
    got = _check_bitwise("river-bend", CASES["river-bend"], cuts=cuts, imbalance=0.1)
    assert got["migrated"] > 0 and got["recuts"] > 0


@pytest.mark.mpi(min_size=2)
def test_river_bend_bitwise_where_the_soil_meets_the_water():
    """The whole default run, balanced cuts: from 0.66 s the soil runs under the water.
    A rank's curved-strip halo covered the cells of its own particles of the same
    layer only, so a rank with water but no soil near the soil's front got no soil
    ghosts there: its water saw no soil under it (0 against 3.7e-6 m) and the run
    differed from the serial one (water velocity by 9e-4 m/s at 1 s)."""
    got = _check_bitwise("river-bend", {})
    assert got["migrated"] > 0


@pytest.mark.mpi(min_size=2)
def test_river_bend_bitwise_with_the_soil_following_the_bed():
    """``soil.follow_bed`` on the bend's helical bed, which turns the sliding soil at
    every step: bitwise the serial run, and not the run without it."""
    from mpi4py import MPI

    n = MPI.COMM_WORLD.size
    cuts = np.linspace(1.43, 3.5, n)[: n - 1]
    sets = CASES["river-bend"] | {"soil.follow_bed": "true"}
    got = _check_bitwise("river-bend", sets, cuts=cuts, imbalance=9e9)
    off = _serial_on_root("river-bend", CASES["river-bend"], MPI.COMM_WORLD)
    if MPI.COMM_WORLD.rank == 0:
        assert "soil.v" in differences(off, got)


@pytest.mark.parametrize("name", ["thacker", "river-bend", "bouchut-lake"])
@pytest.mark.mpi(min_size=2)
def test_halo_holds_every_particle_within_the_width_in_the_plane(name):
    """Against brute force over all pairs: a particle closer than the halo width (true
    distance) to any particle of another rank is sent to that rank (straight and curved
    in 2D, and 1D with two layers).  The bitwise comparisons with the serial run do not
    see a halo too narrow by 4 times in 1D: the width a step asks for is the largest
    reach of any particle, wider than most pairs need."""
    from mpi4py import MPI

    from parsph.run import resolve
    from parsph.simulation import Simulation

    comm = MPI.COMM_WORLD
    sim = Simulation(resolve(name, CASES[name]).scene, seam=_strip_seam())
    missing, found = [], 0  # asserted after the collective calls: a failure must not hang
    for lay in sim.layers.values():
        for width in (0.15, 0.4):
            halo = sim.seam.halo(lay.x, width)
            everyone = comm.allgather(lay.x)
            for k, xk in enumerate(everyone):
                if k == comm.rank or len(xk) == 0 or lay.n == 0:
                    continue
                d = np.sqrt(((lay.x[:, None, :] - xk[None, :, :]) ** 2).sum(axis=2)).min(axis=1)
                need = set(np.flatnonzero(d < width).tolist())
                sent = set(halo.send[halo.peers.index(k)].tolist()) if k in halo.peers else set()
                missing += [(lay.name, k, width)] if not need <= sent else []
                found += len(need)
    assert missing == []
    assert found > 0  # the cut runs through the particles: there is a halo


@pytest.mark.mpi(min_size=2)
def test_an_error_on_one_rank_stops_every_rank_with_its_message():
    from mpi4py import MPI

    from parsph.run import resolve
    from parsph.simulation import Simulation, SimulationError

    comm = MPI.COMM_WORLD
    sim = Simulation(resolve("bouchut-lake", CASES["bouchut-lake"]).scene, seam=_strip_seam())
    if comm.rank == comm.size - 1 and sim.water.n:
        sim.water.v[0, 0] = np.nan  # only the last rank goes bad
    with pytest.raises(SimulationError) as err:
        sim.step()
    messages = comm.allgather(str(err.value))
    assert len(set(messages)) == 1 and "non-finite" in messages[0]


@pytest.mark.mpi(min_size=2)
def test_cli_under_mpi_gives_the_serial_answer_to_the_bit(tmp_path):
    """``mpiexec -n N parsph run bouchut-lake``: one summary.json (rank 0) and a final
    snapshot equal, field by field, to the serial run's."""
    import json

    import h5py
    from mpi4py import MPI

    from parsph.cli import main

    comm = MPI.COMM_WORLD
    out = Path(comm.bcast(str(tmp_path) if comm.rank == 0 else None))
    sets = [a for k, v in CASES["bouchut-lake"].items() for a in ("--set", f"{k}={v}")]
    args = ["run", "bouchut-lake", "--quiet"] + sets
    assert main(args + ["--out", str(out / "mpi")]) == 0
    comm.Barrier()
    if comm.rank != 0:
        return
    serial = subprocess.run(
        [sys.executable, "-m", "parsph.cli"] + args + ["--out", str(out / "serial")],
        env={k: v for k, v in os.environ.items() if not k.startswith(("PMI", "HYDI", "MPI"))},
        capture_output=True,
        text=True,
    )
    assert serial.returncode == 0, serial.stderr
    s = json.loads((out / "mpi" / "summary.json").read_text())
    ref = json.loads((out / "serial" / "summary.json").read_text())
    assert s["ranks"] == comm.size and ref["ranks"] == 1
    for key in ("metrics", "steps", "t_end", "particles", "dt_min"):
        assert s[key] == ref[key], key
    (snap,) = sorted((out / "mpi" / "snapshots").glob("*.h5"))[-1:]
    with h5py.File(snap) as a, h5py.File(out / "serial" / "snapshots" / snap.name) as b:
        keys = []
        a.visit(lambda k: keys.append(k) if isinstance(a[k], h5py.Dataset) else None)
        assert keys
        for k in keys:
            assert np.array_equal(a[k][()], b[k][()]), k


# ------------------------------------------------------------------ 3 and 4 ranks
def _mpiexec():
    exe = Path(sys.executable).parent / "mpiexec"
    return str(exe) if exe.exists() else shutil.which("mpiexec")


@pytest.mark.slow
@pytest.mark.parametrize("ranks", [3, 4])
@pytest.mark.parametrize(
    "name, opts",
    [
        ("bouchut-lake", {3: ["cuts=2.3,2.8"], 4: ["cuts=2.6,2.61,2.62"]}),  # narrow strips
        ("thacker", {3: ["cuts=1.5,2.5"], 4: ["imbalance=0.01"]}),  # re-cuts
        # curved strips, re-cuts; a shorter run (the cell halo is the costliest)
        ("river-bend", {k: ["imbalance=0.01", "scene.t_end=0.15"] for k in (3, 4)}),
    ],
)
def test_bitwise_on_3_and_4_ranks(tmp_path, name, opts, ranks):
    """Oversubscribed runs (this machine has 2 cores) against the serial run, bit for bit."""
    pytest.importorskip("mpi4py")
    mpiexec = _mpiexec()
    if mpiexec is None:
        pytest.skip("no mpiexec")
    path = tmp_path / f"{name}_{ranks}.npz"
    extra = opts[ranks] + (["imbalance=9e9"] if opts[ranks][0].startswith("cuts") else [])
    env = dict(os.environ, PYTHONPATH=str(HERE.parent), NUMBA_NUM_THREADS="1")
    cmd = [mpiexec, "-n", str(ranks), sys.executable, str(HERE / "strip_cases.py"), name]
    proc = subprocess.run(
        cmd + [str(path)] + extra, env=env, capture_output=True, text=True, timeout=900
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = dict(np.load(path))
    sets = dict(CASES[name]) | dict(o.split("=", 1) for o in extra if o.startswith("scene."))
    ref = final_state(name, sets)
    assert differences(ref, got) == []
    assert got["migrated"] > 0
    if "imbalance=0.01" in extra:
        assert got["recuts"] > 0
