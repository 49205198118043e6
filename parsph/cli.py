"""Command line: ``parsph list``, ``parsph run [SCENE] [--out DIR] [--set KEY=VALUE ...]``
and ``parsph restart CHECKPOINT [--until T]``."""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

DEFAULT_SCENE = "dam-break-dry"
_STARTED = time.monotonic()  # the wall-time limit counts from here (process start)


def _count(lowest: int):
    """argparse type: an integer >= ``lowest``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < lowest:
            raise argparse.ArgumentTypeError(f"must be an integer >= {lowest}, got {text!r}")
        return value

    return parse


def _folder(text: str) -> Path:
    """argparse type: an output folder; an empty value (an unset ``$OUT`` in a job
    script) is refused rather than taken as the working directory."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must name a folder, got an empty value")
    return Path(text)


def _seconds(positive: bool):
    """argparse type: a finite time in s, > 0 (``positive``) or >= 0."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and (value > 0.0 if positive else value >= 0.0)):
            bound = "> 0" if positive else ">= 0"
            raise argparse.ArgumentTypeError(f"must be a finite time {bound} in s, got {text!r}")
        return value

    return parse


def _walltime(text: str) -> float:
    """argparse type: ``--walltime`` in seconds (:func:`parsph.stopping.parse_walltime`)."""
    from parsph.stopping import parse_walltime

    try:
        seconds = parse_walltime(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    if seconds <= 0.0:
        raise argparse.ArgumentTypeError(f"must be a wall time > 0, got {text!r}")
    return seconds


def _add_run_control(r: argparse.ArgumentParser) -> None:
    """Options shared by ``run`` and ``restart``: threads, checkpoints, wall time."""
    r.add_argument(
        "--threads",
        type=_count(1),
        default=None,
        help="Numba threads per rank (default: NUMBA_NUM_THREADS or 1)",
    )
    r.add_argument("--quiet", action="store_true", help="no progress output")
    r.add_argument(
        "--overwrite",
        action="store_true",
        help="replace what an earlier run left in the output folder (without it, a run "
        "refuses a folder that holds another run)",
    )
    c = r.add_argument_group("checkpoints (written to OUT/checkpoints)")
    c.add_argument(
        "--checkpoint-every-steps",
        type=_count(0),
        default=0,
        metavar="N",
        help="after every N steps",
    )
    c.add_argument(
        "--checkpoint-every-time",
        type=_seconds(False),
        default=0.0,
        metavar="T",
        help="every T s of simulated time",
    )
    c.add_argument(
        "--checkpoint-every-wall",
        type=_seconds(False),
        default=0.0,
        metavar="T",
        help="every T s of wall time",
    )
    c.add_argument(
        "--checkpoint-keep",
        type=_count(0),
        default=3,
        metavar="K",
        help="keep the last K (0: all)",
    )
    c.add_argument(
        "--checkpoint-writer",
        choices=("auto", "mpio", "root"),
        default="auto",
        help="parallel HDF5 (mpio) when h5py has MPI, else through rank 0 (default auto)",
    )
    c.add_argument(
        "--walltime",
        type=_walltime,
        default=None,
        metavar="HH:MM:SS",
        help="checkpoint and stop (status checkpointed) before this wall time is used up "
        "(HH:MM:SS, MM:SS, seconds, or SLURM's D-HH[:MM[:SS]])",
    )
    c.add_argument(
        "--walltime-margin",
        type=_seconds(False),
        default=60.0,
        metavar="S",
        help="safety margin in s before the --walltime limit, on top of twice the slowest "
        "step and checkpoint write (default 60)",
    )


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="parsph", description="Two-layer SPH for landslide waves.")
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="list the built-in scenes")
    r = sub.add_parser("run", help="run a built-in scene or a TOML scene file")
    r.add_argument(
        "scene",
        nargs="?",
        default=DEFAULT_SCENE,
        help=f"built-in scene name or TOML file (default: {DEFAULT_SCENE})",
    )
    r.add_argument("--out", type=_folder, default=None, help="output folder (default runs/SCENE)")
    r.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scene field, e.g. water.spacing=0.01 or params.emerged=true",
    )
    r.add_argument(
        "--resume",
        action="store_true",
        help="continue from the newest good checkpoint in the output folder, if any",
    )
    _add_run_control(r)
    rs = sub.add_parser(
        "restart",
        help="continue a run from a checkpoint (a file, or a run or checkpoints folder)",
    )
    rs.add_argument("checkpoint", type=Path, help="checkpoint file or folder")
    rs.add_argument(
        "--until", type=_seconds(True), default=None, metavar="T", help="new end time (s)"
    )
    rs.add_argument(
        "--out", type=_folder, default=None, help="output folder (default: the checkpoint's run)"
    )
    _add_run_control(rs)
    return p


def main(argv: list[str] | None = None) -> int:
    """The ``parsph`` command line on ``argv`` (default: ``sys.argv[1:]``); the exit status."""
    args = _parser().parse_args(argv)
    if args.command == "list":
        from parsph.scenes import registry

        for name, s in registry().items():
            print(f"{name:20s} {s.summary}")
        return 0
    return _run(args)


def _error(seam, err) -> int:
    if seam.is_root:
        print(f"parsph: error: {err}", file=sys.stderr)
    return 2


def _run(args) -> int:
    from parsph.io.checkpoint import CheckpointError, choose_writer
    from parsph.parallel import make_seam
    from parsph.scene import SceneError
    from parsph.scene_io import parse_set_args
    from parsph.stopping import StopRequest, WallClock

    stop = StopRequest().install()  # before the slow imports: a signal is never lost
    seam = make_seam()
    stop.say = seam.is_root
    import numba

    most = numba.config.NUMBA_NUM_THREADS  # Numba's pool (NUMBA_NUM_THREADS, or the cores)
    wanted = args.threads or (most if "NUMBA_NUM_THREADS" in os.environ else 1)
    threads = min(wanted, most)
    if wanted > most and seam.is_root:
        print(
            f"parsph: note: --threads {wanted} is more than Numba's pool of {most} "
            f"threads (NUMBA_NUM_THREADS); running {threads}",
            file=sys.stderr,
        )
    numba.set_num_threads(threads)  # the summary reports the number that runs
    from parsph.run import (
        CheckpointPolicy,
        load_checkpoint,
        resolve,
        resolve_checkpoint,
        run,
        run_folder,
        scene_differences,
    )

    restart = None
    try:
        policy = CheckpointPolicy(
            every_steps=args.checkpoint_every_steps,
            every_time=args.checkpoint_every_time,
            every_wall=args.checkpoint_every_wall,
            keep=args.checkpoint_keep,
            writer=args.checkpoint_writer,
        )
        choose_writer(seam, policy.writer)  # an unavailable writer is an error now, not later
        if args.walltime is not None and args.walltime <= args.walltime_margin:
            raise SceneError(
                "--walltime",
                f"{args.walltime:g} s leaves no time to run: the run stops "
                f"--walltime-margin = {args.walltime_margin:g} s before it",
            )
        clock = WallClock(args.walltime, args.walltime_margin, start=_STARTED)
        if args.command == "restart":
            restart = load_checkpoint(args.checkpoint, seam)
            if restart is None:
                if not Path(args.checkpoint).exists():
                    raise CheckpointError(f"{args.checkpoint} does not exist")
                raise CheckpointError(f"no checkpoint in {args.checkpoint}")
            resolved = resolve_checkpoint(restart, args.until)
            out = args.out or run_folder(restart.path)
            remove = _check_restart_folder(
                out, restart, args.overwrite, resolved.scene.t_end, seam.is_root
            )
        else:
            resolved = resolve(args.scene, parse_set_args(args.sets))
            out = args.out or Path("runs") / resolved.scene.name
            remove = []
            if not args.resume:
                remove = _check_fresh_folder(out, args.overwrite)
            else:
                try:
                    restart = load_checkpoint(out, seam)
                except CheckpointError:  # a completed run needs none (a resubmitted job)
                    if _completed_to(out, resolved.scene, resolved.base_dir) is None:
                        raise
                    restart = None
                if restart is not None:
                    stored = resolve_checkpoint(restart).scene
                    differ = scene_differences(stored, resolved.scene)
                    if differ:
                        raise CheckpointError(
                            f"{restart.path} was written for a different scene than "
                            f"'{args.scene}' with these --set values (they differ in "
                            f"{', '.join(differ)}; only the end time may change, and a "
                            "built-in scene's through --set scene.t_end=T); use 'parsph "
                            "restart' or another --out"
                        )
                done = _completed_to(out, resolved.scene, resolved.base_dir)
                if done is not None:
                    if seam.is_root:
                        print(
                            f"parsph: {out} holds a completed run of {resolved.scene.name} to "
                            f"t = {done:g} s (summary.json); nothing to do "
                            "(a later scene.t_end continues it, another --out runs it again)",
                            file=sys.stderr,
                        )
                    return 0
                if restart is not None:
                    resolved = resolve_checkpoint(restart, resolved.scene.t_end, "scene.t_end")
                    remove = _check_restart_folder(
                        out, restart, args.overwrite, resolved.scene.t_end, seam.is_root
                    )
                else:
                    # the folder's scene.toml read once: the same scene (an attempt at
                    # this run) starts again, another one is named
                    differ = _recorded_differences(out, resolved.scene, resolved.base_dir)
                    again = args.overwrite or differ == []
                    why = "and no checkpoint to resume"
                    if differ and not args.overwrite:
                        why = f"of a different scene (they differ in {', '.join(differ)}) {why}"
                    remove = _check_fresh_folder(out, again, why, resume_hint=False)
                    if seam.is_root:
                        print(f"parsph: no checkpoint in {out}, starting at t = 0", file=sys.stderr)
        for folder in (out, *out.parents):  # the first that exists must be a folder
            if folder.exists():
                if not folder.is_dir():
                    raise SceneError("--out", f"{folder} exists and is not a folder")
                break
        made = [f for f in (out, *out.parents) if not f.exists()]  # deepest first
        _prepare_folder(seam, out, [])  # what --overwrite replaces goes once seeded
    except (SceneError, ValueError, CheckpointError) as err:
        return _error(seam, err)
    if restart is not None and seam.is_root:
        from parsph import __version__

        print(
            f"parsph: restarting from {restart.path} (t = {restart.t:.6g} s, step "
            f"{restart.step}, written on {restart.attrs['ranks']} rank(s))",
            file=sys.stderr,
        )
        if restart.attrs.get("code_version") != __version__:
            print(
                f"parsph: warning: the checkpoint was written by parsph "
                f"{restart.attrs.get('code_version')}, this is {__version__}: the run "
                "continues, but not necessarily bit for bit",
                file=sys.stderr,
            )
    try:
        summary = run(
            resolved,
            out,
            seam=seam,
            progress=not args.quiet,
            threads=threads,
            checkpoints=policy,
            restart=restart,
            stop=stop,
            clock=clock,
            before_writing=lambda: _prepare_folder(seam, out, remove),
        )
    except (CheckpointError, SceneError) as err:  # SceneError: what only the seeding shows
        if isinstance(err, SceneError) and seam.is_root:  # the scene never started:
            for folder in made:  # the folders this run made, if still empty
                if folder.is_dir() and not any(folder.iterdir()):
                    folder.rmdir()
        return _error(seam, err)
    except Exception as err:  # noqa: BLE001 -- one rank's error must end every rank
        if seam.size == 1:
            raise
        import traceback

        seam.abort(f"{type(err).__name__}: {err}\n{traceback.format_exc()}")
        raise
    finally:
        stop.uninstall()
    if seam.is_root:
        where = (
            f"summary in {out / 'summary.json'}"
            if "summary_lost" not in summary
            else f"summary.json not written: {summary['summary_lost']}"
        )
        lines = [
            f"parsph: {summary['status']}: {resolved.scene.name}, {summary['steps']} steps, "
            f"{summary['wall_s']:.1f} s wall; {where}",
            *(f"  {k} = {v}" for k, v in summary["metrics"].items()),
        ]
        if summary.get("message"):
            lines.append(f"  {summary['message']}")
        _report(lines)
    return 0 if summary["status"] in ("completed", "checkpointed") else 1


def _report(lines: list[str]) -> None:
    """Print the run's last lines; a stdout that cannot take them (``parsph run | head``)
    changes nothing: the summary is written, and the exit code is the run's."""
    try:
        print("\n".join(lines), flush=True)
    except OSError:
        # a closed pipe: Python's flush at exit would raise again (exit code 120)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


def _recorded_differences(out: Path, scene, base_dir: Path | None = None) -> list[str] | None:
    """How the scene in ``out/scene.toml`` differs from ``scene`` (dotted keys, its end
    time aside; one entry naming the problem if the file does not read as a scene);
    None without the file (runs before 0.1.0's scene.toml)."""
    from parsph.run import scene_differences
    from parsph.scene import SceneError
    from parsph.scene_io import load_scene

    try:
        text = (Path(out) / "scene.toml").read_text()
    except OSError:
        return None
    try:
        return scene_differences(load_scene(text, base_dir=base_dir), scene)
    except SceneError as err:
        return [f"(its scene.toml: {err})"]


def _completed_to(out: Path, scene, base_dir: Path | None = None) -> float | None:
    """The time to which ``out/summary.json`` says a run of ``scene`` completed, if
    that is its end time or later; else None.  The run's ``scene.toml`` must give the
    same scene, its end time aside (raises :class:`CheckpointError` if not)."""
    import json

    from parsph.io.checkpoint import CheckpointError

    try:
        summary = json.loads((Path(out) / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(summary, dict) or summary.get("status") != "completed":
        return None
    t = summary.get("t_end")
    ok = summary.get("scene") == scene.name and isinstance(t, (int, float)) and t >= scene.t_end
    if not ok:
        return None
    differ = _recorded_differences(out, scene, base_dir)
    if differ:
        raise CheckpointError(
            f"{out} holds a completed run of a different scene than this one with "
            f"these --set values (they differ in {', '.join(differ)}); use another "
            "--out, or --overwrite without --resume to run it again there"
        )
    return float(t)


def _check_fresh_folder(
    out: Path, overwrite: bool, why: str = "", resume_hint: bool = True
) -> list[Path]:
    """A run starting at t = 0 in ``out``: refuse a folder that holds an earlier run
    (:func:`parsph.run.previous_run`) unless ``overwrite``; what to remove first
    (nothing where no earlier run is found: ``--overwrite`` never touches a folder
    of other files)."""
    from parsph.run import previous_run, run_outputs
    from parsph.scene import SceneError

    found = previous_run(out)
    if found and not overwrite:
        hint = "--resume continues it from its newest checkpoint, " if resume_hint else ""
        raise SceneError(
            "--out",
            f"{out} holds an earlier run ({', '.join(found)}) {why}".rstrip()
            + f"; {hint}--overwrite replaces it, or choose another --out",
        )
    return run_outputs(out) if overwrite and found else []


def _check_restart_folder(
    out: Path, ck, overwrite: bool, t_end: float, warn: bool = True
) -> list[Path]:
    """``parsph restart`` (or ``run --resume``) into ``out``, to ``t_end``; what to
    remove first.  Into the checkpoint's own run folder no good checkpoint of a later
    step may be there (the run would go on beside another future of itself), nor an
    output written after the checkpoint at a time past ``t_end`` (a snapshot, a VTK
    frame, ``failure.h5``: the restart would not write it again, and the folder would
    hold two runs); ``overwrite`` removes them, and every snapshot and VTK frame written
    after the checkpoint.  Those at ``t_end`` or before are left: the restart writes
    them again, bit for bit.  A later checkpoint that does not verify is skipped (the
    restart goes on from the newest good one and leaves it be; ``warn``: say so).  Into
    another folder, that must not hold an earlier run; ``overwrite`` removes it."""
    from parsph.io.checkpoint import (
        CheckpointError,
        checkpoint_step,
        list_checkpoints,
        read_checkpoint,
    )
    from parsph.run import run_folder
    from parsph.scene import SceneError

    if Path(out).resolve() != run_folder(ck.path).resolve():
        return _check_fresh_folder(out, overwrite, resume_hint=False)  # restart: no --resume
    later = []
    for p in list_checkpoints(Path(out) / "checkpoints"):
        if checkpoint_step(p) > ck.step:
            try:
                read_checkpoint(p)
            except CheckpointError as err:
                if warn:
                    print(
                        f"parsph: warning: {p.name}, later than {ck.path.name}, does not "
                        f"verify: left in place, not counted ({err})",
                        file=sys.stderr,
                    )
                continue
            later.append(p)
    after = _outputs_after(Path(out), int(ck.run["snap_index"]), ck.t)
    # past the end by more than rounding (a snapshot at 3 x 0.1 s is at 0.30000000000000004
    # s); an output of unknown time (NaN) is not: the restart writes its index again
    past = [(p, t) for p, t in after if t - t_end > 1e-9 * max(abs(t_end), 1e-300)]
    if later and not overwrite:
        raise SceneError(
            "--out",
            f"{out} holds checkpoints written after {ck.path.name} ({later[0].name} "
            f"to {later[-1].name}): restart into another --out, or --overwrite to "
            "delete them",
        )
    if past and not overwrite:
        names = ", ".join(p.relative_to(out).as_posix() for p, _ in past[:3])
        more = f" and {len(past) - 3} more" if len(past) > 3 else ""
        raise SceneError(
            "--out",
            f"{out} holds output written after {ck.path.name} up to t = "
            f"{max(t for _, t in past):.6g} s, past this run's end, {t_end:.6g} s "
            f"({names}{more}): restart into another --out, or --overwrite to delete it",
        )
    return later + [p for p, _ in after] if (later or past) else []


def _outputs_after(out: Path, first: int, t0: float) -> list[tuple[Path, float]]:
    """The outputs in run folder ``out`` written after a checkpoint at ``t0`` whose
    next snapshot index was ``first``, each with its simulated time: the snapshots and
    VTK frames of index ``first`` or later, and ``failure.h5`` if later than ``t0``.  A
    frame's time is its snapshot's, else its ``.pvd`` entry's, else unknown (NaN)."""
    import xml.etree.ElementTree as ET

    import h5py

    def time_of(path: Path) -> float:
        try:
            with h5py.File(path, "r") as f:
                return float(f.attrs["t"])
        except (OSError, KeyError, ValueError):
            return math.nan

    listed = {}
    for pvd in out.glob("particles_*.pvd"):
        try:
            for ds in ET.parse(pvd).iter("DataSet"):
                listed[ds.get("file")] = float(ds.get("timestep"))
        except (OSError, ET.ParseError, TypeError, ValueError):
            continue
    found = []
    snaps = {}
    for p in sorted(out.glob("snapshots/snap_*.h5")):
        index = p.stem.rsplit("_", 1)[-1]
        if index.isdigit() and int(index) >= first:
            snaps[int(index)] = time_of(p)
            found.append((p, snaps[int(index)]))
    for p in sorted(out.glob("vtk/particles_*.vtp")):
        index = p.stem.rsplit("_", 1)[-1]
        if index.isdigit() and int(index) >= first:
            t = snaps.get(int(index), listed.get(p.relative_to(out).as_posix(), math.nan))
            found.append((p, t))
    failure = out / "failure.h5"
    if failure.exists() and time_of(failure) > t0:
        found.append((failure, time_of(failure)))
    return found


def _prepare_folder(seam, out: Path, remove: list[Path]) -> None:
    """Rank 0 removes ``remove`` (what ``--overwrite`` replaces) and creates ``out``;
    an error is every rank's."""
    from parsph.run import clear_run, on_root

    def prepare() -> None:
        clear_run(remove)
        Path(out).mkdir(parents=True, exist_ok=True)

    on_root(seam, prepare, f"cannot prepare {out}")


if __name__ == "__main__":
    sys.exit(main())
