"""Run a scene: build it, step it to the end, write outputs and summary.json.

Output folder layout (``--out DIR``, default ``runs/<scene>``)::

    summary.json          the run's interface (README, "Outputs")
    scene.toml            the scene the run was started or continued with (its tables)
    snapshots/snap_NNNNN.h5   particle snapshots (t = 0 and every ``output.every`` s, and the end)
    particles_water.pvd + vtk/   VTK series for ParaView (``output.vtk = true``)
    gauges.csv            gauge time series (eta, h, velocity)
    profile.png / map.png (+ map_soil.png)   plots of the final state
    failure.h5            diagnostic snapshot when a run fails
    checkpoints/ckpt_NNNNNNNN.h5  restart files (``parsph restart``, ``--resume``)

A folder holds one run: :func:`previous_run` tells what an earlier run left there,
:func:`run_outputs` lists what it wrote, :func:`clear_run` removes that
(``parsph run --overwrite``).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from parsph import __version__
from parsph.io.summary import _atomic_write_text, atomic_path
from parsph.parallel import Seam, SerialSeam
from parsph.progress import Progress
from parsph.scene import Scene, SceneError
from parsph.scenes import BuiltinScene, mass_rel_change, registry
from parsph.simulation import Simulation, SimulationError
from parsph.stopping import StopRequest, WallClock
from parsph.terrain import TerrainError

if TYPE_CHECKING:
    from parsph.io.checkpoint import Checkpoint


@dataclass
class Resolved:
    """A scene ready to run, with its built-in scene object (or a generic one)."""

    scene: Scene
    builtin: BuiltinScene
    base_dir: Path | None = None
    overrides: dict = field(default_factory=dict)


@dataclass
class CheckpointPolicy:
    """When a run writes checkpoints (``parsph run/restart --checkpoint-*``).

    Attributes
    ----------
    every_steps : int
        After every N steps (0: off).
    every_time : float
        Every T seconds of simulated time (0: off); at the end of the first step
        reaching it, steps are never shortened for a checkpoint.
    every_wall : float
        Every T seconds of wall time (0: off).
    keep : int
        Checkpoints kept in ``<out>/checkpoints`` (0: all).
    writer : str
        ``auto``, ``mpio`` or ``root`` (see :mod:`parsph.io.checkpoint`).
    """

    every_steps: int = 0
    every_time: float = 0.0
    every_wall: float = 0.0
    keep: int = 3
    writer: str = "auto"


def check_runtime(scene: Scene) -> None:
    """Fail before anything is written if the scene asks for a missing optional package."""
    if scene.output.vtk:
        try:
            import pyvista  # noqa: F401
        except ImportError as err:
            raise SceneError(
                "output.vtk",
                "VTK output needs pyvista: pip install 'parsph[vtk]' (or set output.vtk = false)",
            ) from err


def resolve(ref: str, overrides: dict[str, str] | None = None) -> Resolved:
    """A built-in scene name or a TOML file, with ``--set`` overrides applied."""
    from parsph.scene_io import load_scene, parse_overrides, scene_from_dict, scene_to_toml

    overrides = dict(overrides or {})
    scenes = registry()
    if ref in scenes:
        b = scenes[ref]
        pset = {k[len("params.") :]: v for k, v in overrides.items() if k.startswith("params.")}
        rest = {k: v for k, v in overrides.items() if not k.startswith("params.")}
        p = b.params(parse_overrides(pset))
        _check_companion_overrides(ref, b, p, rest)
        try:
            d = b.scene_dict(p)
            scene = scene_from_dict(d, overrides=rest)
        except SceneError as err:
            raise _from_params(ref, err, pset, rest) from err
        _check_companion_end(ref, b, p, scene.t_end, d["scene"]["t_end"])
        import dataclasses

        scene = dataclasses.replace(scene, source=scene_to_toml(scene))
        check_runtime(scene)
        return Resolved(scene, b, None, overrides)
    path = Path(ref)
    if path.suffix != ".toml" and not path.exists():
        import difflib

        close = difflib.get_close_matches(ref, list(scenes), n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise SceneError(
            "SCENE",
            f"'{ref}' is neither a built-in scene nor a TOML file{hint} (see 'parsph list')",
        )
    if not path.exists():
        raise SceneError("SCENE", f"scene file '{ref}' does not exist")
    scene = load_scene(path, overrides=overrides, base_dir=path.parent)
    check_runtime(scene)
    return Resolved(scene, BuiltinScene(), path.parent, overrides)


def _from_params(ref: str, err: SceneError, pset: dict, rest: dict) -> SceneError:
    """``err`` raised on a field that built-in ``ref`` fills in from its params: the
    user set params, not that field, so the message says which params they set."""
    field = err.field
    mine = any(field == k or field.startswith(k + ".") or field.startswith(k + "[") for k in rest)
    if not pset or mine or field.startswith(("params.", "--")) or "." not in field:
        return err
    given = ", ".join(f"params.{k}={v}" for k, v in pset.items())
    return SceneError(
        field, f"{err.problem} ('{ref}' builds this field from its params; you set {given})"
    )


_COMPANIONS = ("companion", "second_companion")  # a built-in's comparison runs


def _compared(b: BuiltinScene, p: dict) -> bool:
    """Whether built-in ``b`` with params ``p`` is measured against a comparison run
    (the reflection scenes; a built-in without the methods has none)."""
    return any(getattr(b, k, lambda p: None)(p) is not None for k in _COMPANIONS)


def _check_companion_overrides(ref: str, b: BuiltinScene, p: dict, rest: dict) -> None:
    """A scene measured against a companion run (the reflection scenes) builds that run
    from its parameters alone: a ``--set`` on another scene field would change the
    run but not what it is compared with, so it is refused (output fields and the end
    time aside)."""
    if not _compared(b, p):
        return
    for key in rest:
        if not (key.startswith("output.") or key == "scene.t_end"):
            alone = "params.compare=false" if "compare" in p else "params.end=reference"
            raise SceneError(
                key,
                f"'{ref}' is compared with a run built from its params alone, which would "
                f"not see this setting; use its params (e.g. params.spacing), or run it "
                f"without the comparison ({alone})",
            )


def _check_companion_end(
    ref: str, b: BuiltinScene, p: dict, t_end: float, own: float, what: str = "scene.t_end"
) -> None:
    """A scene compared with a companion run measures before anything from the
    companion's own ends (its walls, the reference square of ``reflection-2d``), or
    from its far end, can reach the gauge: its end time ``own`` is chosen for it.  A
    later ``scene.t_end`` would compare an echo, silently: refused (an earlier one is
    a shortened run, its metrics NaN where they need more time)."""
    if t_end > own * (1.0 + 1e-12) and _compared(b, p):
        raise SceneError(
            what,
            f"'{ref}' with these params measures its gauge up to t = {own:.6g} s, before an "
            f"echo of its comparison run's ends can reach it; {t_end:g} s is later",
        )


def input_files(scene: Scene, base_dir: Path | str | None = None) -> dict[str, Path]:
    """The files a scene reads, by the field that names them: the DEM and the depth
    rasters (as the terrain and the seeding open them, relative to ``base_dir``)."""
    files = {}
    if scene.terrain.dem:
        files["terrain.dem"] = scene.terrain.dem
    for name in ("water", "soil"):
        layer = getattr(scene, name)
        for i, region in enumerate(layer.regions if layer is not None else ()):
            if region.raster:
                files[f"{name}.regions[{i}].raster"] = region.raster
    return {k: Path(base_dir or ".") / v for k, v in files.items()}


def _file_sha256(path: Path) -> str:
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


#: What a run writes into its folder (the module docstring's layout), as glob patterns:
#: what :func:`previous_run` looks for and :func:`clear_run` removes.
RUN_OUTPUTS = (
    "summary.json",
    "scene.toml",
    "snapshots",
    "checkpoints",
    "vtk",
    "particles_*.pvd",
    "gauges.csv",
    "maxima",
    "failure.h5",
    "profile*.png",  # the plots last (previous_run leaves them out): the scenes' names
    "map*.png",
    "reflection.png",
)


def previous_run(out_dir: Path | str) -> list[str]:
    """The outputs of an earlier run that ``out_dir`` holds (names, sorted), empty if
    none: any of :data:`RUN_OUTPUTS` but the plots, and empty folders aside."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        return []
    found = []
    for pattern in RUN_OUTPUTS[:-3]:
        for path in out_dir.glob(pattern):
            if not path.is_dir() or _holds_run_files(path):
                found.append(path.name)
    return sorted(found)


def _holds_run_files(folder: Path) -> bool:
    """Whether ``folder`` (one of a run's folders) holds a file a run writes there."""
    patterns = RUN_FOLDER_FILES.get(folder.name, ("*",))
    return any(f.is_file() for p in patterns for f in folder.glob(p))


def run_outputs(out_dir: Path | str) -> list[Path]:
    """The files and folders of :data:`RUN_OUTPUTS` in ``out_dir``."""
    return [path for pattern in RUN_OUTPUTS for path in sorted(Path(out_dir).glob(pattern))]


#: What a run writes inside the folders of :data:`RUN_OUTPUTS` (glob patterns): all
#: that :func:`clear_run` removes from them.
RUN_FOLDER_FILES = {
    "snapshots": ("snap_*.h5", "snap_*.h5.tmp"),
    "checkpoints": ("ckpt_*.h5", ".ckpt_*.tmp-*"),
    "vtk": ("particles_*.vtp", ".particles_*.tmp.vtp"),
    "maxima": ("*.asc", "maxima.csv"),
}


def clear_run(paths: list[Path]) -> None:
    """Remove ``paths``, an earlier run's outputs (:func:`run_outputs`, ``parsph run
    --overwrite``): files, and from folders the files a run writes there
    (:data:`RUN_FOLDER_FILES`), the folder itself only if that empties it, so that
    a user's own files in them stay."""
    for path in paths:
        if not path.is_dir():
            path.unlink(missing_ok=True)
            continue
        for pattern in RUN_FOLDER_FILES.get(path.name, ()):
            for f in path.glob(pattern):
                if f.is_file():
                    f.unlink(missing_ok=True)
        if not any(path.iterdir()):
            path.rmdir()


def run_folder(checkpoint: Path | str) -> Path:
    """The run folder of a checkpoint file or folder (the parent of ``checkpoints/``)."""
    from parsph.io.checkpoint import FOLDER

    p = Path(checkpoint)
    if p.is_file():
        p = p.parent
    return p.parent if p.name == FOLDER else p


def scene_record(resolved: Resolved) -> dict:
    """What a checkpoint stores to rebuild ``resolved`` (see :func:`resolve_checkpoint`),
    with the SHA-256 of each file the scene reads (a restart refuses a changed one)."""
    from parsph.scene_io import scene_to_toml

    inputs = input_files(resolved.scene, resolved.base_dir)
    return {
        "inputs": {k: _file_sha256(path) for k, path in inputs.items()},
        "name": resolved.scene.name,
        "text": scene_to_toml(resolved.scene),
        "source": resolved.scene.source,
        "builtin": resolved.builtin.name,
        "overrides": {str(k): str(v) for k, v in resolved.overrides.items()},
        "base_dir": str(Path(resolved.base_dir).resolve()) if resolved.base_dir else "",
    }


def resolve_checkpoint(
    ck: Checkpoint, until: float | None = None, what: str = "--until"
) -> Resolved:
    """The scene a checkpoint was written for, rebuilt from its stored TOML text, with
    its built-in scene object (for the metrics); ``until`` replaces ``t_end`` (``what``:
    where the user gave it, for the error message)."""
    from parsph.scene_io import load_scene

    rec = ck.scene
    base_dir = Path(rec["base_dir"]) if rec["base_dir"] else None
    scene = load_scene(rec["text"], base_dir=base_dir)
    scene = dataclasses.replace(scene, source=rec["source"])
    stored = rec.get("inputs", {})  # checkpoints before 0.1.0's input checksums have none
    for key, path in input_files(scene, base_dir).items():
        if key in stored and _file_sha256(path) != stored[key]:
            raise SceneError(
                key,
                f"{path} has changed since the checkpoint was written (its SHA-256 "
                "differs): the run cannot continue on other input; restore the file or "
                "start the run again",
            )
    if until is not None:
        if not math.isfinite(until):
            raise SceneError(what, f"must be a finite time in s, got {until}")
        if until < ck.t:
            raise SceneError(
                what, f"{until} s is before the time of the newest checkpoint, {ck.t} s"
            )
        # parsed again with the new end time: what depends on it is checked as for
        # --set scene.t_end (the number of snapshot times, output.every)
        from parsph.scene_io import scene_to_toml

        scene = load_scene(
            scene_to_toml(dataclasses.replace(scene, t_end=float(until))), base_dir=base_dir
        )
        scene = dataclasses.replace(scene, source=rec["source"])
    check_runtime(scene)
    scenes = registry()
    if rec["builtin"] and rec["builtin"] not in scenes:
        raise SceneError("checkpoint", f"built-in scene '{rec['builtin']}' is not in this parsph")
    b = scenes[rec["builtin"]] if rec["builtin"] else BuiltinScene()
    if until is not None and any(hasattr(b, k) for k in _COMPANIONS):
        # (only these: other built-ins store derived entries in their params, such as
        # river-bend's centre line, that their parameters do not take back)
        p = b.params(dict(scene.params))
        own = b.scene_dict(p)["scene"]["t_end"]
        _check_companion_end(rec["builtin"], b, p, scene.t_end, own, what)
    return Resolved(scene, b, base_dir, dict(rec["overrides"]))


def scene_differences(a: Scene, b: Scene) -> list[str]:
    """The dotted keys of the scene tables in which ``a`` and ``b`` differ, ``t_end``
    and ``source`` aside (what resuming a run may change; a built-in's ``params.t_end``
    sets only the end time)."""
    import tomllib

    from parsph.scene_io import scene_to_toml

    def tables(s: Scene) -> dict:
        out = tomllib.loads(scene_to_toml(dataclasses.replace(s, t_end=0.0)))
        out.get("params", {}).pop("t_end", None)  # a built-in's: it sets only the end time
        return out

    def diff(x, y, path: str) -> list[str]:
        if isinstance(x, dict) and isinstance(y, dict):
            return [
                d for k in sorted(set(x) | set(y)) for d in diff(x.get(k), y.get(k), f"{path}.{k}")
            ]
        return [] if x == y else [path.lstrip(".")]

    return diff(tables(a), tables(b), "")


def load_checkpoint(target: Path, seam: Seam) -> Checkpoint | None:
    """The newest good checkpoint at ``target`` (a file, or a run or checkpoint folder),
    chosen by rank 0 (its warnings on stderr) and read by every rank; None if there is
    none.  Raises :class:`~parsph.io.checkpoint.CheckpointError` if none verifies."""
    from parsph.io.checkpoint import CheckpointError, find_good_checkpoint, read_checkpoint

    chosen = None
    if seam.is_root:
        try:
            ck = find_good_checkpoint(target)
            chosen = ("ok", str(ck.path) if ck else None)
        except CheckpointError as err:
            chosen = ("error", str(err))
    if seam.size > 1:
        chosen = seam.bcast(chosen)
    kind, value = chosen
    if kind == "error":
        raise CheckpointError(value)
    if value is None:
        return None
    if seam.is_root and seam.size > 1:
        seam.any(False)  # the other ranks' reads (below)
    if seam.is_root:
        return ck
    try:
        ck, err = read_checkpoint(Path(value)), None
    except CheckpointError as e:
        ck, err = None, e
    if seam.any(err is not None):  # every rank must have it, or none goes on
        raise err or CheckpointError(f"{value}: another rank could not read it")
    return ck


def _layers_out(sim: Simulation) -> dict | None:
    """Every layer of all ranks, sorted by gid, with Z and eta, on rank 0 (collective)."""
    out = {}
    for name in sim.layers:
        lay = sim.gathered(name)
        if lay is None:
            continue
        lay["Z"] = sim.elevation(lay["x"])
        out[name] = lay
    return out if sim.seam.is_root else None


def _gauge_record(rec) -> dict | None:
    if rec is None:
        return None
    st = rec.state()
    return {
        "names": [str(n) for n in st["names"]],
        "quantities": [str(q) for q in st["quantities"]],
        "t": st["t"],
        "values": st["values"],
    }


def _next_multiple(t: float, every: float) -> float:
    """The first multiple k * every after ``t`` (or, for an ``every`` below the rounding
    of t, the next float): adding ``every`` until past t never ended then
    (``--checkpoint-every-time 1e-20``).  t = fl(k every) can give fl(t / every) just
    below k, so k is checked, not trusted (a second checkpoint a step later)."""
    k = math.floor(t / every) + 1
    if k * every <= t:
        k += 1
    return max(k * every, math.nextafter(t, math.inf))


def on_root(seam: Seam, action: Callable[[], None], doing: str) -> None:
    """Run ``action`` (file work) on rank 0; an OSError there is every rank's
    :class:`~parsph.scene.SceneError` on ``--out``, "``doing``: the reason"
    (collective: one broadcast)."""
    problem = None
    if seam.is_root:
        try:
            action()
        except OSError as err:
            problem = f"{doing}: {err.strerror or err}"
    if seam.size > 1:
        problem = seam.bcast(problem)
    if problem is not None:
        raise SceneError("--out", problem)


def _restart_checkpoint_time(t: float, stored: float, every: float) -> float:
    """The next checkpoint time of a run restarted at ``t`` with the interval ``every``.

    The run's own stored next time when it is the next multiple of ``every`` (the same
    interval: the same checkpoints as the run without the restart, to the bit, where
    recomputing it may round to the multiple after); else the interval given now, from
    ``t`` (a new one waited for the old interval's next time: 0.5 s, then 0.1 s gave
    checkpoints at 1.0, 1.1, ... and none at 0.6-0.9)."""
    if t < stored < math.inf:
        k = round(stored / every)
        if abs(k * every - stored) <= 1e-9 * every and stored - t <= every * (1 + 1e-9):
            return stored
    return _next_multiple(t, every)


def _copy_snapshots(source: Path, out_dir: Path, count: int) -> None:
    """Into a restart's own ``out_dir``, the snapshots ``0 .. count-1`` written before
    the checkpoint, from the folder of the run that wrote them, so that the folder
    holds the whole run (as the gauges, the maxima and the VTK series do); a warning
    names those found in neither."""
    import shutil

    if source.resolve() == out_dir.resolve():
        return
    missing = []
    for i in range(count):
        name = f"snapshots/snap_{i:05d}.h5"
        if not (out_dir / name).exists() and (source / name).exists():
            try:  # a full disk: counted below, and no snapshot cut off under its name
                with atomic_path(out_dir / name) as tmp:
                    shutil.copy2(source / name, tmp)
            except OSError:
                pass
        if not (out_dir / name).exists():
            missing.append(name)
    if missing:
        print(
            f"parsph: warning: {len(missing)} snapshot(s) of the run before the restart "
            f"are not in {out_dir} (not in {source}, or no room to copy them; first: "
            f"{missing[0]})",
            file=sys.stderr,
        )


def run(
    resolved: Resolved,
    out_dir: Path,
    *,
    seam: Seam | None = None,
    progress: bool = True,
    threads: int = 1,
    checkpoints: CheckpointPolicy | None = None,
    restart: Checkpoint | None = None,
    stop: StopRequest | None = None,
    clock: WallClock | None = None,
    before_writing: Callable[[], None] | None = None,
) -> dict:
    """Run ``resolved`` to its end time; returns the summary (also written to disk).

    Parameters
    ----------
    resolved : Resolved
        The scene (from :func:`resolve`, or :func:`resolve_checkpoint` on restart).
    out_dir : Path
        Output folder.  Not checked: files of an earlier run there (snapshots of
        other indices, checkpoints) stay beside this run's.  ``parsph run`` refuses
        such a folder unless told ``--resume`` or ``--overwrite``
        (:func:`previous_run` lists what it finds); from Python, give a new folder.
    seam : Seam, optional
        Parallel seam (serial by default).
    progress : bool
        Progress bar on rank 0.
    threads : int
        Numba threads per rank, as reported in the summary: the caller sets them
        (``numba.set_num_threads``, as ``parsph run --threads`` does); this does not.
    checkpoints : CheckpointPolicy, optional
        When to write checkpoints into ``out_dir/checkpoints`` (default: only on a stop).
    restart : Checkpoint, optional
        Continue from this checkpoint (read by :func:`load_checkpoint`) instead of t = 0.
    stop : StopRequest, optional
        A stop flag (set by SIGTERM/SIGUSR1 when installed): at the end of the step
        where any rank has it set, the run writes a checkpoint and ends with status
        "checkpointed".
    clock : WallClock, optional
        A wall-time limit: the run stops the same way before it is reached.
    before_writing : callable, optional
        Called (on every rank) once the scene is seeded and its checks passed, before
        anything is written: the CLI removes there what ``--overwrite`` replaces, so
        that a scene refused at seeding leaves the earlier run as it was.
    """
    from parsph.io import GaugeRecorder, VtkSeries, make_summary
    from parsph.io.checkpoint import FOLDER, CheckpointError, disk_short, write_checkpoint
    from parsph.io.maxima import Maxima
    from parsph.io.snapshots import write_snapshot_h5

    seam = seam or SerialSeam()
    policy = checkpoints or CheckpointPolicy()
    scene, b = resolved.scene, resolved.builtin
    out_dir = Path(out_dir)
    wall0 = time.perf_counter()
    sim = Simulation(scene, seam=seam, base_dir=resolved.base_dir, check_walls=restart is None)
    if restart is not None:
        # every rank holds every particle (replicated seam); a domain decomposition
        # keeps its own share here
        sim.restore_state(restart.simulation, restart.layers)
    if before_writing is not None:
        before_writing()
    ck_record = scene_record(resolved)
    root = seam.is_root

    def first_writes() -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        if scene.output.hdf5:
            (out_dir / "snapshots").mkdir(exist_ok=True)
        _atomic_write_text(out_dir / "scene.toml", ck_record["text"])

    # a folder that cannot be written, a full disk: the run's error, not a traceback
    on_root(seam, first_writes, f"cannot write into {out_dir}")
    out = scene.output
    gauges = [g.position for g in scene.gauges]
    rec = (
        GaugeRecorder([g.name for g in scene.gauges], ["eta", "h"] + ["u", "v"][: scene.dim])
        if gauges and out.gauges
        else None
    )
    vtk = VtkSeries(out_dir) if (out.vtk and root) else None
    maxima = None
    if out.maxima:
        coarsest = max(lay.spacing for lay in (scene.water, scene.soil) if lay is not None)
        maxima = Maxima(sim.extent, out.maxima_cell or coarsest, list(sim.layers))
    snap_index = 0
    wall_before, segments = 0.0, 1
    next_ck_time = policy.every_time if policy.every_time > 0 else np.inf
    wall_last_ck = time.perf_counter()
    last_ck = None

    # output times end steps only for a writer: with hdf5 and vtk off, output.every
    # shortened steps (dam-break-dry at 0.01 s: 1001 steps, not 967) and gathered the
    # layers for nothing
    writes = out.hdf5 or out.vtk
    every = out.every if writes else 0.0

    def write_output():
        nonlocal snap_index
        layers = _layers_out(sim)
        if root and out.hdf5:
            path = out_dir / "snapshots" / f"snap_{snap_index:05d}.h5"
            arrays = [a for lay in layers.values() for a in lay.values()]
            why = disk_short(out_dir, sum(a.nbytes for a in arrays), len(arrays))
            try:  # a full disk costs this snapshot, not the run (as a checkpoint)
                if why is None:
                    write_snapshot_h5(path, t=sim.t, step=sim.steps, dim=sim.dim, layers=layers)
            except (OSError, RuntimeError) as err:  # its .tmp is removed
                why = str(err)
            if why is not None:
                print(f"parsph: warning: snapshot {path} not written: {why}", file=sys.stderr)
        if vtk is not None:
            for name, lay in layers.items():
                try:
                    vtk.add(sim.t, name, lay["x"], {k: lay[k] for k in ("v", "h", "eta", "gid")})
                except OSError as err:  # not in the .pvd: the next frame takes its index
                    print(
                        f"parsph: warning: VTK frame of {name} not written: {err}", file=sys.stderr
                    )
        snap_index += 1

    def sample():
        if rec is not None:
            rec.record(sim.t, sim.sample(np.asarray(gauges)))
        if maxima is not None:
            maxima.update(sim)

    def run_record() -> dict:
        return {
            "next_out": float(next_out),
            "snap_index": int(snap_index),
            "next_checkpoint_time": float(next_ck_time),
            "wall_s": wall_before + time.perf_counter() - wall0,
            "segments": segments,
            "gauges": _gauge_record(rec),
            "vtk": vtk.entries() if vtk is not None else None,
            "maxima": maxima.state(seam) if maxima is not None else None,
            "scene_state": b.checkpoint_state(state),
        }

    def checkpoint() -> None:
        nonlocal last_ck, wall_last_ck
        info = write_checkpoint(
            out_dir / FOLDER,
            seam=seam,
            layers={name: lay.arrays() for name, lay in sim.layers.items()},
            simulation=sim.checkpoint_state(),
            run=run_record(),
            scene=ck_record,
            keep=policy.keep,
            writer=policy.writer,
        )
        last_ck = info
        wall_last_ck = time.perf_counter()
        if clock is not None:
            clock.wrote(info.seconds)
        if root and progress:
            bar.note(
                f"checkpoint {info.path.name} at t={sim.t:.6g} s ({info.writer} writer, "
                f"{info.nbytes / 1e6:.1f} MB, {info.seconds:.2f} s)"
            )

    if restart is not None:
        rr = restart.run
        state = b.restore_state(sim, rr["scene_state"])
        next_out, snap_index = rr["next_out"], rr["snap_index"]
        next_out = next_out if writes else np.inf
        if policy.every_time > 0:
            next_ck_time = _restart_checkpoint_time(
                sim.t, rr["next_checkpoint_time"], policy.every_time
            )
        wall_before, segments = rr["wall_s"], rr["segments"] + 1
        if rec is not None and rr["gauges"] is not None:
            rec = GaugeRecorder.from_state(rr["gauges"])
        if root and out.hdf5:
            _copy_snapshots(run_folder(restart.path), out_dir, snap_index)
        if vtk is not None and rr["vtk"] is not None:
            source = run_folder(restart.path)
            missing = vtk.restore(rr["vtk"], source=source)
            if missing:
                print(
                    f"parsph: warning: {len(missing)} VTK frame(s) of the run before the "
                    f"restart are in neither {source} nor {out_dir} (first: {missing[0]}); "
                    "the .pvd collections list them all the same",
                    file=sys.stderr,
                )
        if maxima is not None and rr.get("maxima") is not None:
            maxima.restore(rr["maxima"])
    else:
        state = b.start(sim)
    bar = Progress(scene.t_end, enabled=progress and root)
    status, message = "completed", None
    if restart is None:
        next_out = every if every > 0 else np.inf
        write_output() if every > 0 else None
        sample()
    watch = stop is not None or (clock is not None and clock.limit_s is not None)
    try:
        while sim.t < scene.t_end:
            # an output time within rounding of the end is the end: no extra snapshot
            # and no step of 1e-16 s between the two
            near_end = scene.t_end - next_out <= 1e-9 * every
            sim.step(scene.t_end if near_end else min(next_out, scene.t_end))
            b.on_step(sim, state)
            sample()
            if sim.t >= next_out and sim.t < scene.t_end:
                write_output()
                next_out = snap_index * every  # k * every, not a sum of roundings
            if progress:  # a collective count: only for a bar that shows it
                bar.update(sim.t, sim.dt, sim.particle_count(), sim.steps)
            if clock is not None:
                clock.step_done()
            asked = stop is not None and stop.requested
            late = clock is not None and clock.near_limit()
            halt = watch and seam.any(asked or late)
            due = policy.every_steps > 0 and sim.steps % policy.every_steps == 0
            if policy.every_time > 0 and sim.t >= next_ck_time:
                due = True
                next_ck_time = _next_multiple(sim.t, policy.every_time)
            if policy.every_wall > 0:
                due = seam.any(time.perf_counter() - wall_last_ck >= policy.every_wall) or due
            if sim.t < scene.t_end and (due or halt):
                try:
                    checkpoint()
                except CheckpointError as err:  # e.g. a full disk
                    if root:
                        print(f"parsph: warning: {err}", file=sys.stderr)
                    if halt:
                        status, message = "failed", f"stop requested, but {err}"
                        break
            if halt and sim.t < scene.t_end:
                status = "checkpointed"
                # the ranks agreed to stop; the reason is any rank's (collective)
                heard = seam.allgather(((stop.signal or "a stop request") if asked else None, late))
                signals = [a for a, _ in heard if a is not None]
                why = signals[0] if signals else "wall time"  # halt: someone asked or is late
                message = f"stopped by {why} at t={sim.t:.6g} s; resume from {last_ck.path}"
                break
        if progress:
            bar.update(sim.t, sim.dt, sim.particle_count(), sim.steps, force=True)
        if status == "completed" and writes:
            write_output()
    except (SimulationError, TerrainError) as err:
        # A SimulationError is raised on every rank together (Simulation._raise_pending),
        # so the gather below is collective.  A TerrainError is a grid look-up off the
        # DEM that the step's own check did not foresee: one rank's, serial only.
        off_dem = isinstance(err, TerrainError)
        if off_dem and seam.size > 1:  # the job ends through MPI_Abort
            raise
        status, message = "failed", str(err)
        if off_dem:
            message = f"a particle left the terrain ({err}); walls or open lines keep it in"
        # a check's time and position are those of the state it rejected; the particles
        # kept are the last ones accepted (a time the message did not give)
        message += f" (failure.h5 holds the particles at t={sim.t:.6g} s, step {sim.steps})"
        # off the DEM there is no Z or surface: the particles' own fields
        layers = (
            {n: lay.sort_by_gid() for n, lay in sim.layers.items()} if off_dem else _layers_out(sim)
        )
        if root:
            arrays = [a for lay in layers.values() for a in lay.values()]
            why = disk_short(out_dir, sum(a.nbytes for a in arrays), len(arrays))
            try:  # on a full disk the summary still says what failed
                if why is None:
                    write_snapshot_h5(
                        out_dir / "failure.h5",
                        t=sim.t,
                        step=sim.steps,
                        dim=sim.dim,
                        layers=layers,
                        attrs={"message": message},
                    )
            except (OSError, RuntimeError) as e:
                why = str(e)
            if why is not None:
                message += f"; failure.h5 not written: {why}"
    finally:
        bar.close()
    wall = wall_before + time.perf_counter() - wall0
    # collective, on the run's own seam (the grids of every rank), before globalise
    max_grids = maxima.combined(seam) if maxima is not None else None
    warnings = [w for w in (sim.soil_piled(), sim.energy_rose()) if w is not None]
    sim.globalise()  # all particles on every rank: metrics and plots as in a serial run
    seam = sim.seam
    if status == "completed":
        metrics, refs = b.metrics(sim, state)
    else:
        metrics = {"mass_rel_change": {k: mass_rel_change(sim, state, k) for k in sim.layers}}
        refs = {}
    summary = make_summary(
        scene=scene.name,
        version=__version__,
        ranks=seam.size,
        threads=threads,
        particles={k: int(seam.sum(lay.n)) for k, lay in sim.layers.items()},
        steps=sim.steps,
        t_end=sim.t,
        wall_s=wall,
        status=status,
        metrics=metrics,
        references=refs,
        message=message,
    )
    if warnings:
        summary["warnings"] = warnings
        if root:
            for w in warnings:
                print(f"parsph: warning: {w}", file=sys.stderr)
    summary["dt_min"] = sim.dt_min if np.isfinite(sim.dt_min) else sim.dt
    summary["operators"] = list(sim.operators) + b.monitor_operators(state)
    summary["segments"] = segments
    if restart is not None:
        summary["restarted_from"] = str(restart.path)
    if last_ck is not None:
        summary["checkpoint"] = str(last_ck.path)
    if root:
        plots = b if out.plots and status == "completed" else None
        jobs = _final_outputs(rec, vtk, maxima, max_grids, plots, sim, state)
        _write_final(out_dir, summary, message, jobs)
    return summary


def _final_outputs(rec, vtk, maxima, max_grids, plots, sim, state) -> list:
    """The files a run writes at its end, as (what, how) pairs."""
    jobs = []
    if rec is not None:
        jobs.append(("gauges.csv", lambda out: rec.to_csv(out / "gauges.csv")))
    if vtk is not None:
        jobs.append(("the VTK collections", lambda out: vtk.close()))
    if maxima is not None:
        jobs.append(("the maxima grids", lambda out: maxima.write(out, max_grids)))
    if plots is not None:
        jobs.append(("the plots", lambda out: plots.plot(sim, state, out)))
    return jobs


def _write_final(out_dir: Path, summary: dict, message: str | None, jobs: list) -> None:
    """Write the run's last outputs and its summary (rank 0), whatever the disk holds.

    The summary goes first, saying the outputs are being written (a failed run until
    they are), then each output through a temporary name, then the summary again as
    the run ended: a full disk costs the outputs that did not fit, never a file cut
    off under its name, and the summary on disk never says more than what landed
    (before, gauges and maxima took the last room and ``summary.json`` was lost, or a
    restart's kept the earlier segment's).  ``summary["status"]`` ends "failed" when
    an output or the summary could not be written, and ``summary["summary_lost"]``
    (not in any file) then says why the summary is not there."""
    from parsph.io import write_summary

    first = None
    if jobs:
        pending = "the run's last outputs were being written, and not all landed"
        try:
            said = f"{message}; {pending}" if message else pending
            write_summary(out_dir, summary | {"status": "failed", "message": said})
            first = pending
        except OSError:
            pass  # said below, if the last write fails too
    lost = []
    for what, job in jobs:
        try:
            job(out_dir)
        except OSError as err:  # a full disk: the summary says so, not a traceback
            lost.append(f"{what} not written: {err}")
    if lost:
        summary["status"] = "failed"
        text = "; ".join(lost)
        summary["message"] = f"{message}; {text}" if message else text
    try:
        write_summary(out_dir, summary)
    except OSError as err:
        summary["status"] = "failed"
        summary["summary_lost"] = str(err)
        there = f" (the one there says: {first})" if first else ""
        if not first and (out_dir / "summary.json").exists():
            there = " (the one there is from before this run)"
        where = out_dir / "summary.json"
        print(f"parsph: error: {where} not written{there}: {err}", file=sys.stderr)
