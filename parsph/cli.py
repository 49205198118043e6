"""Command line: ``parsph list`` and ``parsph run [SCENE] [--out DIR] [--set KEY=VALUE ...]``."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

DEFAULT_SCENE = "dam-break-dry"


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
        "--threads",
        type=int,
        default=None,
        help="Numba threads per rank (default: NUMBA_NUM_THREADS or 1)",
    )
    r.add_argument("--quiet", action="store_true", help="no progress output")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "list":
        from parsph.scenes import registry

        for name, s in registry().items():
            print(f"{name:20s} {s.summary}")
        return 0
    return _run(args)


def _run(args) -> int:
    from parsph.parallel import make_seam
    from parsph.scene import SceneError
    from parsph.scene_io import parse_set_args

    seam = make_seam()
    threads = args.threads or int(os.environ.get("NUMBA_NUM_THREADS", "1"))
    try:
        import numba

        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    except (ImportError, ValueError):
        pass
    from parsph.run import resolve, run

    try:
        resolved = resolve(args.scene, parse_set_args(args.sets))
    except (SceneError, ValueError) as err:
        if seam.is_root:
            print(f"parsph: error: {err}", file=sys.stderr)
        return 2
    out = args.out or Path("runs") / resolved.scene.name
    try:
        summary = run(resolved, out, seam=seam, progress=not args.quiet, threads=threads)
    except Exception as err:  # noqa: BLE001 -- one rank's error must end every rank
        if seam.size == 1:
            raise
        import traceback

        seam.abort(f"{type(err).__name__}: {err}\n{traceback.format_exc()}")
        raise
    if seam.is_root:
        print(
            f"parsph: {summary['status']}: {resolved.scene.name}, {summary['steps']} steps, "
            f"{summary['wall_s']:.1f} s wall; summary in {out / 'summary.json'}"
        )
        for k, v in summary["metrics"].items():
            print(f"  {k} = {v}")
        if summary.get("message"):
            print(f"  {summary['message']}")
    return 0 if summary["status"] == "completed" else 1


if __name__ == "__main__":
    sys.exit(main())
