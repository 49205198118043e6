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
        help="checkpoint and stop (status checkpointed) before this wall time is used up",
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
    r.add_argument("--out", type=Path, default=None, help="output folder (default runs/SCENE)")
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
        "--out", type=Path, default=None, help="output folder (default: the checkpoint's run)"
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
        clock = WallClock(args.walltime, args.walltime_margin, start=_STARTED)
        if args.command == "restart":
            restart = load_checkpoint(args.checkpoint, seam)
            if restart is None:
                raise CheckpointError(f"no checkpoint in {args.checkpoint}")
            resolved = resolve_checkpoint(restart, args.until)
            out = args.out or _run_folder(restart.path)
        else:
            resolved = resolve(args.scene, parse_set_args(args.sets))
            out = args.out or Path("runs") / resolved.scene.name
            if args.resume:
                restart = load_checkpoint(out, seam)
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
                done = _completed_to(out, resolved.scene)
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
                elif seam.is_root:
                    print(f"parsph: no checkpoint in {out}, starting at t = 0", file=sys.stderr)
        for folder in (out, *out.parents):  # the first that exists must be a folder
            if folder.exists():
                if not folder.is_dir():
                    raise SceneError("--out", f"{folder} exists and is not a folder")
                break
        from parsph.simulation import check_ranks

        check_ranks(resolved.scene, seam.size)  # every rank decides alike: no abort needed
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
        )
    except CheckpointError as err:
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
        print(
            f"parsph: {summary['status']}: {resolved.scene.name}, {summary['steps']} steps, "
            f"{summary['wall_s']:.1f} s wall; summary in {out / 'summary.json'}"
        )
        for k, v in summary["metrics"].items():
            print(f"  {k} = {v}")
        if summary.get("message"):
            print(f"  {summary['message']}")
    return 0 if summary["status"] in ("completed", "checkpointed") else 1


def _completed_to(out: Path, scene) -> float | None:
    """The time to which ``out/summary.json`` says a run of ``scene`` (by name)
    completed, if that is its end time or later; else None."""
    import json

    try:
        summary = json.loads((Path(out) / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(summary, dict) or summary.get("status") != "completed":
        return None
    t = summary.get("t_end")
    ok = summary.get("scene") == scene.name and isinstance(t, (int, float)) and t >= scene.t_end
    return float(t) if ok else None


def _run_folder(checkpoint: Path) -> Path:
    """The run folder of a checkpoint file or folder (the parent of ``checkpoints/``)."""
    from parsph.io.checkpoint import FOLDER

    p = Path(checkpoint)
    if p.is_file():
        p = p.parent
    return p.parent if p.name == FOLDER else p


if __name__ == "__main__":
    sys.exit(main())
