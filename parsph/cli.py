"""Command line: ``parsph list``, ``parsph run [SCENE] [--out DIR] [--set KEY=VALUE ...]``
and ``parsph restart CHECKPOINT [--until T]``."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

DEFAULT_SCENE = "dam-break-dry"
_STARTED = time.monotonic()  # the wall-time limit counts from here (process start)


def _add_run_control(r: argparse.ArgumentParser) -> None:
    """Options shared by ``run`` and ``restart``: threads, checkpoints, wall time."""
    r.add_argument(
        "--threads",
        type=int,
        default=None,
        help="Numba threads per rank (default: NUMBA_NUM_THREADS or 1)",
    )
    r.add_argument("--quiet", action="store_true", help="no progress output")
    c = r.add_argument_group("checkpoints (written to OUT/checkpoints)")
    c.add_argument(
        "--checkpoint-every-steps", type=int, default=0, metavar="N", help="after every N steps"
    )
    c.add_argument(
        "--checkpoint-every-time",
        type=float,
        default=0.0,
        metavar="T",
        help="every T s of simulated time",
    )
    c.add_argument(
        "--checkpoint-every-wall",
        type=float,
        default=0.0,
        metavar="T",
        help="every T s of wall time",
    )
    c.add_argument(
        "--checkpoint-keep", type=int, default=3, metavar="K", help="keep the last K (0: all)"
    )
    c.add_argument(
        "--checkpoint-writer",
        choices=("auto", "mpio", "root"),
        default="auto",
        help="parallel HDF5 (mpio) when h5py has MPI, else through rank 0 (default auto)",
    )
    c.add_argument(
        "--walltime",
        default=None,
        metavar="HH:MM:SS",
        help="checkpoint and stop (status checkpointed) before this wall time is used up",
    )
    c.add_argument(
        "--walltime-margin",
        type=float,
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
    rs.add_argument("--until", type=float, default=None, metavar="T", help="new end time (s)")
    rs.add_argument(
        "--out", type=Path, default=None, help="output folder (default: the checkpoint's run)"
    )
    _add_run_control(rs)
    return p


def main(argv: list[str] | None = None) -> int:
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
    from parsph.io.checkpoint import CheckpointError
    from parsph.parallel import make_seam
    from parsph.scene import SceneError
    from parsph.scene_io import parse_set_args
    from parsph.stopping import StopRequest, WallClock, parse_walltime

    stop = StopRequest().install()  # before the slow imports: a signal is never lost
    seam = make_seam()
    threads = args.threads or int(os.environ.get("NUMBA_NUM_THREADS", "1"))
    try:
        import numba

        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    except (ImportError, ValueError):
        pass
    from parsph.run import (
        CheckpointPolicy,
        load_checkpoint,
        resolve,
        resolve_checkpoint,
        run,
        same_scene,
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
        limit = parse_walltime(args.walltime) if args.walltime else None
        clock = WallClock(limit, args.walltime_margin, start=_STARTED)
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
                    if not same_scene(stored, resolved.scene):
                        raise CheckpointError(
                            f"{restart.path} was written for a different scene than "
                            f"'{args.scene}' with these --set values; use 'parsph restart' "
                            "or another --out"
                        )
                    resolved = resolve_checkpoint(restart, resolved.scene.t_end)
                elif seam.is_root:
                    print(f"parsph: no checkpoint in {out}, starting at t = 0", file=sys.stderr)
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


def _run_folder(checkpoint: Path) -> Path:
    """The run folder of a checkpoint file or folder (the parent of ``checkpoints/``)."""
    from parsph.io.checkpoint import FOLDER

    p = Path(checkpoint)
    if p.is_file():
        p = p.parent
    return p.parent if p.name == FOLDER else p


if __name__ == "__main__":
    sys.exit(main())
