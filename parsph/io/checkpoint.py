"""HDF5 checkpoints: everything a run needs to continue bit for bit (README, "Checkpoints").

One file per checkpoint, ``<run>/checkpoints/ckpt_<step>.h5``::

    /                      attrs: format, format_version, code_version, created,
                           writer ("root" or "mpio"), ranks, t, step, complete
    /particles/<layer>/    one dataset per particle array (gid, x, v, h, V, ...),
                           rows of all ranks in rank order; attrs: count,
                           block_rows (rows written by each rank), and per
                           dataset: units, description, block_sha256
    /simulation/           Simulation.checkpoint_state(): t, steps, dt, dt_min,
                           dt_cfl_first, volume0, ... (a tree, see below)
    /run/                  the run loop: next output time, snapshot index,
                           checkpoint schedule, wall time so far, gauge
                           histories, the built-in scene's monitoring state
    /scene/                the resolved scene as TOML text (re-read on restart),
                           the original source text, the built-in scene's name,
                           the ``--set`` overrides, the base folder, the
                           SHA-256 of each input file (DEM, depth rasters)

A tree (``/simulation``, ``/run``, ``/scene``) is stored generically: a dict is
a group (its key order in attr ``keys``), a list or tuple a group of members
``0, 1, ...``, and each leaf (numpy array or scalar, float, int, bool, str,
None) a dataset with attrs ``kind`` and ``sha256`` (of its bytes; strings are
fixed-length HDF5 strings, so ``h5dump`` shows the scene text).  A list or
tuple of Python floats, or of equal-length tuples of Python floats (a
monitoring time series), is one float64 dataset of kind ``list:float``,
``list:tuple:float`` (``tuple:...`` for a tuple): element by element, the
5 500 samples of ``lituya``'s gauge series at double resolution after 10 s
took 10.7 s to write (format version 2; version 1 files, which stored such
series element by element, still load).  Anything else is
refused with :class:`CheckpointError` naming the path.

Writers: with h5py built against MPI (``h5py.get_config().mpi``) and more than
one rank, every rank opens the file with ``driver="mpio"`` and writes the
particles it owns, collectively, at its offset from an exclusive scan of the
owned counts; otherwise rank 0 gathers the particles through the seam and
writes the same layout.  Both write to a temporary name in the same folder,
flush, fsync and :func:`os.replace` to the final name, then prune to the last
``keep`` checkpoints up to the new one.  A file killed mid-write stays a dot-prefixed temporary
that readers ignore.

:func:`read_checkpoint` verifies the format and version, the counts and every
checksum; :func:`find_good_checkpoint` walks from the newest checkpoint back to
the first one that verifies, saying on stderr why it skipped each damaged one.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

if TYPE_CHECKING:
    from parsph.parallel import Seam

FORMAT = "parsph-checkpoint"
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)  # version 2 packs float series (version 1 files still load)
FOLDER = "checkpoints"
_NAME = re.compile(r"^ckpt_(\d{8,})\.h5$")

#: Units and meanings of the particle arrays (written as dataset attributes).
PARTICLE_INFO: dict[str, tuple[str, str]] = {
    "gid": ("1", "global particle id, unique over all ranks"),
    "x": ("m", "horizontal position (n, dim)"),
    "v": ("m/s", "depth-averaged velocity (n, dim)"),
    "h": ("m", "vertical layer depth at the particle"),
    "V": ("m^(dim+1)", "constant particle volume (m^2 per unit width in 1D, m^3 in 2D)"),
}

#: Units and meanings of the simulation state (written as dataset attributes).
STATE_INFO: dict[str, tuple[str, str]] = {
    "t": ("s", "simulated time"),
    "steps": ("1", "time steps taken"),
    "dt": ("s", "last step size"),
    "dt_min": ("s", "smallest step not clipped at an output time"),
    "dt_cfl_first": ("s", "CFL step of the first step (reference of the collapse check)"),
    "volume0": ("m^(dim+1)", "volume of each layer at t = 0"),
    "soil_h_max": ("m", "deepest soil particle so far (the squeezed-soil warning)"),
    "energy_watch": ("J", "a closed scene's energy: start, lowest, largest kinetic, largest rise"),
    "next_out": ("s", "next snapshot time (steps are clipped to it)"),
    "snap_index": ("1", "index of the next snapshot file"),
    "wall_s": ("s", "wall time of all run segments before this checkpoint"),
}


class CheckpointError(RuntimeError):
    """A checkpoint cannot be written or is not a valid, complete checkpoint."""


@dataclass
class Checkpoint:
    """A verified checkpoint, read back.

    Attributes
    ----------
    path : Path
        The file.
    layers : dict
        Layer name -> {array name -> array}, rows in file order (rank order).
    simulation : dict
        :meth:`parsph.simulation.Simulation.checkpoint_state` at the checkpoint.
    run : dict
        Run-loop state (see :mod:`parsph.run`).
    scene : dict
        ``text``, ``source``, ``builtin``, ``overrides``, ``base_dir``, ``inputs`` (the
        SHA-256 of each file the scene reads, by the field naming it).
    attrs : dict
        The file's root attributes.
    """

    path: Path
    layers: dict[str, dict[str, np.ndarray]]
    simulation: dict[str, Any]
    run: dict[str, Any]
    scene: dict[str, Any]
    attrs: dict[str, Any] = field(default_factory=dict)

    @property
    def step(self) -> int:
        return int(self.attrs["step"])

    @property
    def t(self) -> float:
        return float(self.attrs["t"])


@dataclass
class WriteInfo:
    """What one checkpoint write did: file, writer, bytes and seconds (rank 0's view)."""

    path: Path
    writer: str
    nbytes: int
    seconds: float

    @property
    def mb_per_s(self) -> float:
        return self.nbytes / 1e6 / self.seconds if self.seconds > 0 else float("inf")


# ---------------------------------------------------------------------------
# names and folders
# ---------------------------------------------------------------------------


def checkpoint_name(step: int) -> str:
    """File name of the checkpoint after ``step`` steps."""
    return f"ckpt_{int(step):08d}.h5"


def checkpoint_step(path: Path) -> int:
    """The step in a checkpoint's file name (``ckpt_NNNNNNNN.h5``)."""
    m = _NAME.match(Path(path).name)
    if m is None:
        raise ValueError(f"{path} is not named as a checkpoint (ckpt_<step>.h5)")
    return int(m.group(1))


def list_checkpoints(folder: Path) -> list[Path]:
    """Checkpoint files in ``folder`` (or ``folder/checkpoints``), oldest first.

    Only finished files (``ckpt_<step>.h5``) count; temporaries of an
    interrupted write (dot-prefixed) are ignored.
    """
    folder = Path(folder)
    if (folder / FOLDER).is_dir():
        folder = folder / FOLDER
    if not folder.is_dir():
        return []
    found = []
    for p in folder.iterdir():
        m = _NAME.match(p.name)
        if m and p.is_file():
            found.append((int(m.group(1)), p))
    return [p for _, p in sorted(found)]


def mpio_available() -> bool:
    """True when h5py is built with MPI (the ``mpio`` driver)."""
    import h5py

    return bool(h5py.get_config().mpi)


def choose_writer(seam: Seam, writer: str = "auto") -> str:
    """``"mpio"`` or ``"root"`` for ``writer`` in ``auto | mpio | root`` on ``seam``."""
    if writer not in ("auto", "mpio", "root"):
        raise ValueError(f"checkpoint writer must be auto, mpio or root, not {writer!r}")
    can = seam.comm is not None and seam.size > 1 and mpio_available()
    if writer == "mpio" and not can:
        why = "h5py has no MPI support" if not mpio_available() else "the run has one rank"
        raise CheckpointError(f"checkpoint writer 'mpio' is not available: {why}")
    if writer == "auto":
        return "mpio" if can else "root"
    return writer


# ---------------------------------------------------------------------------
# generic trees
# ---------------------------------------------------------------------------


def synthetic_layers(n: int, rank: int = 0, size: int = 1) -> dict:
    """This rank's share of ``n`` synthetic 2D particles (80 % water, the rest soil)
    with random states, for the write-speed benchmark and tests (not a physical state)."""
    rng = np.random.default_rng(rank)
    out = {}
    nw = 4 * n // 5  # the soil takes the rest: n // 5 lost particles when 5 did not divide n
    for name, total, first in (("water", nw, 0), ("soil", n - nw, nw)):
        lo, hi = total * rank // size, total * (rank + 1) // size
        k = hi - lo
        out[name] = {
            "gid": np.arange(first + lo, first + hi, dtype=np.int64),
            "x": rng.uniform(0.0, 100.0, (k, 2)),
            "v": rng.normal(0.0, 1.0, (k, 2)),
            "h": rng.uniform(0.1, 1.0, k),
            "V": np.full(k, 0.01),
        }
    return out


def _sha(data: bytes | memoryview) -> str:
    return hashlib.sha256(data).hexdigest()


def _array_bytes(a: np.ndarray) -> memoryview:
    a = np.ascontiguousarray(a)
    return memoryview(a).cast("B") if a.size else memoryview(b"")


def _leaf(obj: Any, path: str) -> tuple[str, Any]:
    """(kind, value to store) of a leaf, or raise for what a checkpoint cannot hold."""
    if obj is None:
        return "none", np.zeros(0, np.uint8)
    if isinstance(obj, (bool, np.bool_)):
        return "bool", np.uint8(bool(obj))
    if isinstance(obj, (int, np.integer)) and not isinstance(obj, bool):
        if not -(2**63) <= int(obj) < 2**63:
            raise CheckpointError(f"checkpoint: integer at {path} does not fit in 64 bits")
        return ("npint" if isinstance(obj, np.integer) else "int"), np.int64(obj)
    if isinstance(obj, (float, np.floating)):
        return ("npfloat" if isinstance(obj, np.floating) else "float"), np.float64(obj)
    if isinstance(obj, str):
        if "\x00" in obj:
            raise CheckpointError(f"checkpoint: the string at {path} holds a NUL character")
        return "str", np.bytes_(obj.encode("utf-8"))  # a fixed-length HDF5 string
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in "biuf":
            raise CheckpointError(
                f"checkpoint: array at {path} has dtype {obj.dtype}; only bool, integer "
                "and float arrays can be stored"
            )
        return "ndarray", np.ascontiguousarray(obj)
    raise CheckpointError(
        f"checkpoint: cannot store {type(obj).__name__} at {path} (a checkpoint holds "
        "dicts with str keys, lists, tuples, numpy arrays, floats, ints, bools, str and None)"
    )


def _leaf_bytes(kind: str, arr: np.ndarray) -> bytes | memoryview:
    """The bytes a leaf's checksum covers: the UTF-8 text of a string, else the array's."""
    return bytes(arr[()]) if kind == "str" else _array_bytes(arr)


def _check_key(key: Any, path: str) -> str:
    if not isinstance(key, str) or not key or "/" in key or key in (".", ".."):
        raise CheckpointError(f"checkpoint: key {key!r} under {path} is not a valid name")
    return key


def _pack_floats(obj: list | tuple) -> tuple[str, np.ndarray] | None:
    """``(kind, float64 array)`` of a non-empty list/tuple of Python floats or of
    equal-length tuples of Python floats; ``None`` for anything else."""
    outer = type(obj).__name__
    if not obj or type(obj) not in (list, tuple):
        return None
    if all(type(v) is float for v in obj):
        return f"{outer}:float", np.array(obj, dtype=np.float64)
    k = len(obj[0]) if type(obj[0]) is tuple else 0
    if k and all(
        type(v) is tuple and len(v) == k and all(type(e) is float for e in v) for v in obj
    ):
        return f"{outer}:tuple:float", np.array(obj, dtype=np.float64)
    return None


def _unpack_floats(kind: str, arr: np.ndarray) -> list | tuple:
    items = arr.tolist()  # Python floats, bit for bit
    if kind.endswith(":tuple:float"):
        items = [tuple(row) for row in items]
    return items if kind.startswith("list:") else tuple(items)


def flatten_tree(obj: Any, path: str = "") -> list[tuple[str, str, Any, str]]:
    """Validate a tree and list its nodes as ``(path, kind, value, sha256)``.

    Groups (dict, list, tuple) have value ``None`` (dict: the key list) and no checksum.
    """
    out: list[tuple[str, str, Any, str]] = []
    if isinstance(obj, dict):
        keys = [_check_key(k, path or "/") for k in obj]
        out.append((path, "dict", keys, ""))
        for k in keys:
            out += flatten_tree(obj[k], f"{path}/{k}")
    elif isinstance(obj, (list, tuple)) and (packed := _pack_floats(obj)) is not None:
        kind, arr = packed
        out.append((path, kind, arr, _sha(_array_bytes(arr))))
    elif isinstance(obj, (list, tuple)):
        out.append((path, type(obj).__name__, len(obj), ""))
        for i, v in enumerate(obj):
            out += flatten_tree(v, f"{path}/{i}")
    else:
        kind, value = _leaf(obj, path)
        arr = np.asarray(value)
        out.append((path, kind, arr, _sha(_leaf_bytes(kind, arr))))
    return out


def _write_tree(group, nodes: list[tuple[str, str, Any, str]], write_data: bool = True) -> None:
    """Create the nodes under ``group``; leaf data written only where ``write_data``."""
    for path, kind, value, sha in nodes:
        name = path.lstrip("/")
        if kind in ("dict", "list", "tuple"):
            g = group.require_group(name) if name else group
            g.attrs["kind"] = kind
            if kind == "dict":
                g.attrs["keys"] = json.dumps(value)
            else:
                g.attrs["length"] = int(value)
            continue
        ds = group.create_dataset(name, shape=value.shape, dtype=value.dtype)
        if write_data and value.size:
            ds[...] = value
        ds.attrs["kind"] = kind
        ds.attrs["sha256"] = sha
        key = name.rsplit("/", 1)[-1]
        if key in STATE_INFO:
            ds.attrs["units"], ds.attrs["description"] = STATE_INFO[key]


def _read_tree(node, path: str) -> Any:
    import h5py

    kind = _attr_str(node.attrs.get("kind", ""))
    if isinstance(node, h5py.Group):
        if kind == "dict":
            keys = json.loads(_attr_str(node.attrs["keys"]))
            return {k: _read_tree(node[k], f"{path}/{k}") for k in keys}
        if kind in ("list", "tuple"):
            n = int(node.attrs["length"])
            items = [_read_tree(node[str(i)], f"{path}/{i}") for i in range(n)]
            return items if kind == "list" else tuple(items)
        raise CheckpointError(f"group {path} has no known kind ({kind!r})")
    arr = node[()] if node.shape == () else node[...]
    arr = np.asarray(arr)
    if _sha(_leaf_bytes(kind, arr)) != _attr_str(node.attrs.get("sha256", "")):
        raise CheckpointError(f"checksum mismatch in {path}")
    if kind == "none":
        return None
    if kind == "bool":
        return bool(arr)
    if kind == "int":
        return int(arr)
    if kind == "npint":
        return np.int64(arr)
    if kind == "float":
        return float(arr)
    if kind == "npfloat":
        return np.float64(arr)
    if kind == "str":
        return bytes(arr[()]).decode("utf-8")
    if kind == "ndarray":
        return arr
    if kind in ("list:float", "tuple:float", "list:tuple:float", "tuple:tuple:float"):
        return _unpack_floats(kind, arr)
    raise CheckpointError(f"dataset {path} has no known kind ({kind!r})")


def _attr_str(v: Any) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


# ---------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------


def write_checkpoint(
    folder: Path,
    *,
    seam: Seam,
    layers: dict[str, dict[str, np.ndarray]],
    simulation: dict[str, Any],
    run: dict[str, Any],
    scene: dict[str, Any],
    keep: int = 3,
    writer: str = "auto",
) -> WriteInfo:
    """Write one checkpoint into ``folder``, atomically; collective over ``seam``.

    Parameters
    ----------
    folder : Path
        The checkpoint folder (created by rank 0 if missing).
    seam : Seam
        The parallel seam; every rank calls this function.
    layers : dict
        Layer name -> {array name -> owned rows of this rank}; the first
        ``seam.output_count(n)`` rows of each rank are written, in rank order.
    simulation, run, scene : dict
        Trees (see the module docstring); taken from rank 0.
    keep : int
        Checkpoints to keep in ``folder``: the newest ``keep`` up to this one (older
        ones are deleted; later ones, of a future the run has left, are not touched);
        0 keeps all.
    writer : str
        ``auto`` (mpio when available on several ranks), ``mpio`` or ``root``.

    Returns
    -------
    WriteInfo
        Path, writer used, bytes of particle and state data, seconds.

    Raises
    ------
    CheckpointError
        If a tree holds something a checkpoint cannot store, or the writer is unavailable.
    """
    t0 = time.perf_counter()
    folder = Path(folder)
    kind = choose_writer(seam, writer)
    step = int(simulation["steps"])
    final = folder / checkpoint_name(step)
    # validate and checksum the trees on rank 0; with mpio every rank gets the same nodes
    # and header (collective metadata must be identical on all ranks)
    trees, tmp, problem = None, None, None
    created = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    if seam.is_root:
        try:
            trees = {
                "simulation": flatten_tree(simulation),
                "run": flatten_tree(run),
                "scene": flatten_tree(scene),
            }
            folder.mkdir(parents=True, exist_ok=True)
            tmp = folder / f".{final.name}.tmp-{os.getpid()}"
            for stale in folder.glob(".ckpt_*.tmp-*"):
                stale.unlink(missing_ok=True)  # left by a writer that was killed
        except (CheckpointError, OSError) as err:
            problem = str(err)
    if seam.size > 1:
        problem, tmp, created, shared = seam.bcast(
            (problem, tmp, created, trees if kind == "mpio" else None)
        )
        trees = shared if kind == "mpio" else trees
    if problem is not None:
        raise CheckpointError(problem)
    plan = _particle_plan(seam, layers)
    if seam.is_root:
        problem = _short_of_space(folder, final, plan, trees)
    if seam.size > 1:
        problem = seam.bcast(problem)
    if problem is not None:
        raise CheckpointError(problem)
    attrs = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "code_version": _code_version(),
        "created": created,
        "writer": kind,
        "ranks": int(seam.size),
        "t": float(simulation["t"]),
        "step": step,
        "layers": json.dumps(sorted(layers)),  # read_checkpoint: none has gone missing
    }
    nbytes = 0
    try:
        if kind == "mpio":
            _write_mpio(tmp, seam, plan, trees, attrs)
        else:
            _write_root(tmp, seam, plan, trees, attrs)
        if seam.is_root:
            _fsync_path(tmp)
            os.replace(tmp, final)
            _fsync_path(folder)
            nbytes = final.stat().st_size
            if keep > 0:  # the newest ``keep`` up to this one: a later file (of a
                # future this run left, damaged) neither counts nor pushes this one out
                upto = [p for p in list_checkpoints(folder) if checkpoint_step(p) <= step]
                for old in upto[:-keep]:
                    old.unlink(missing_ok=True)
    # a full disk: every rank hears of it, none hangs (h5py raises RuntimeError when
    # the disk fills as it flushes; only a failure to create the file is an OSError)
    except (OSError, RuntimeError) as err:
        problem = f"checkpoint {final} not written: {err}"
        if seam.is_root and tmp is not None:
            Path(tmp).unlink(missing_ok=True)
    if seam.size > 1:  # nobody goes on before the file is in place
        problems = [p for p in seam.allgather(problem) if p is not None]
        problem = problems[0] if problems else None
    if problem is not None:
        raise CheckpointError(problem)
    return WriteInfo(final, kind, nbytes, time.perf_counter() - t0)


#: bytes an HDF5 file takes beyond its data: per file, per dataset (headers, attributes)
FILE_OVERHEAD, DATASET_OVERHEAD = 1 << 16, 1 << 11


def disk_short(folder: Path, data: int, datasets: int = 0) -> str | None:
    """Why a file of ``data`` bytes in ``datasets`` datasets cannot be written into
    ``folder`` (with 10 % and :data:`FILE_OVERHEAD`, :data:`DATASET_OVERHEAD` each to
    spare), or None if its disk has the room.

    Asked before an HDF5 file is opened: HDF5 meeting a full disk as it flushes
    leaves its objects unable to close, and h5py then crashed the process (a
    segmentation fault after pages of tracebacks, no summary written)."""
    import shutil

    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        return None  # the write itself will say what is wrong
    need = int(1.1 * data) + FILE_OVERHEAD + DATASET_OVERHEAD * int(datasets)
    if free >= need:
        return None
    return f"{need / 1e6:.3g} MB needed, {free / 1e6:.3g} MB free on the disk of {folder}"


def _short_of_space(folder: Path, final: Path, plan: list[_Field], trees) -> str | None:
    """:func:`disk_short` of a checkpoint: its particle arrays and its trees."""
    data = sum(f.total * np.dtype(f.dtype).itemsize * int(np.prod(f.tail)) for f in plan)
    nodes = [node for tree in (trees or {}).values() for node in tree]
    data += sum(v.nbytes for _, _, v, _ in nodes if isinstance(v, np.ndarray))
    why = disk_short(folder, data, len(plan) + len(nodes))
    return None if why is None else f"checkpoint {final} not written: {why}"


def _code_version() -> str:
    from parsph import __version__

    return __version__


@dataclass
class _Field:
    layer: str
    name: str
    local: np.ndarray  # this rank's output rows
    rows: list[int]  # rows of every rank
    dtype: str
    tail: tuple[int, ...]
    block_sha: list[str]

    @property
    def total(self) -> int:
        return sum(self.rows)

    @property
    def offset_of(self) -> list[int]:
        return [int(o) for o in np.concatenate([[0], np.cumsum(self.rows)[:-1]])]


def _particle_plan(seam, layers: dict[str, dict[str, np.ndarray]]) -> list[_Field]:
    """Per array: this rank's output rows, all ranks' counts and block checksums."""
    local = []
    meta = []
    for name in layers:
        arrays = layers[name]
        n = len(next(iter(arrays.values()))) if arrays else 0
        n_out = seam.output_count(n)
        for key, a in arrays.items():
            part = np.ascontiguousarray(a[:n_out])
            local.append((name, key, part))
            meta.append((n_out, part.dtype.str, part.shape[1:], _sha(_array_bytes(part))))
    everyone = seam.allgather(meta)
    plan = []
    for i, (name, key, part) in enumerate(local):
        rows = [int(m[i][0]) for m in everyone]
        dtypes = {m[i][1] for m in everyone}
        tails = {tuple(m[i][2]) for m in everyone}
        if len(dtypes) != 1 or len(tails) != 1:
            raise CheckpointError(f"checkpoint: {name}/{key} differs in dtype or shape by rank")
        plan.append(
            _Field(name, key, part, rows, dtypes.pop(), tails.pop(), [m[i][3] for m in everyone])
        )
    return plan


def _layer_attrs(group, fields_: list[_Field], layer: str) -> None:
    mine = [f for f in fields_ if f.layer == layer]
    rows = mine[0].rows if mine else []
    group.attrs["count"] = int(sum(rows))
    group.attrs["block_rows"] = np.asarray(rows, np.int64)


def _dataset_attrs(ds, f: _Field) -> None:
    units, desc = PARTICLE_INFO.get(f.name, ("", ""))
    ds.attrs["units"] = units
    ds.attrs["description"] = desc
    ds.attrs["block_sha256"] = json.dumps(f.block_sha)


def _create(h5, plan: list[_Field], trees: dict, attrs: dict, write_tree_data: bool):
    for k, v in attrs.items():
        h5.attrs[k] = v
    h5.attrs["complete"] = False
    parts = h5.create_group("particles")
    datasets = []
    for layer in dict.fromkeys(f.layer for f in plan):
        g = parts.create_group(layer)
        _layer_attrs(g, plan, layer)
    for f in plan:
        ds = parts[f.layer].create_dataset(
            f.name, shape=(f.total, *f.tail), dtype=np.dtype(f.dtype)
        )
        _dataset_attrs(ds, f)
        datasets.append(ds)
    for name, nodes in trees.items():
        _write_tree(h5.create_group(name), nodes, write_data=write_tree_data)
    return datasets


def _write_root(tmp, seam, plan: list[_Field], trees, attrs) -> None:
    """Rank 0 gathers every array and writes the file alone."""
    import h5py

    gathered = [seam.gather(f.local) for f in plan]
    if not seam.is_root:
        return
    with h5py.File(tmp, "w") as h5:
        datasets = _create(h5, plan, trees, attrs, write_tree_data=True)
        for ds, a in zip(datasets, gathered, strict=True):
            if a.size:
                ds[...] = a
        h5.attrs["complete"] = True
        h5.flush()


def _write_mpio(tmp, seam, plan: list[_Field], trees, attrs) -> None:
    """Every rank writes its own rows collectively at its exclusive-scan offset."""
    import h5py
    from h5py import h5fd, h5p, h5s

    with h5py.File(tmp, "w", driver="mpio", comm=seam.comm) as h5:
        datasets = _create(h5, plan, trees, attrs, write_tree_data=False)
        dxpl = h5p.create(h5p.DATASET_XFER)
        dxpl.set_dxpl_mpio(h5fd.MPIO_COLLECTIVE)
        for ds, f in zip(datasets, plan, strict=True):
            if f.total == 0:
                continue
            n = f.rows[seam.rank]
            off = f.offset_of[seam.rank]
            fspace = ds.id.get_space()
            if n:
                fspace.select_hyperslab((off,) + (0,) * len(f.tail), (n, *f.tail))
                buf = f.local
            else:
                fspace.select_none()
                buf = np.zeros((1, *f.tail), f.local.dtype)
            mspace = h5s.create_simple(buf.shape)
            if not n:
                mspace.select_none()
            ds.id.write(mspace, fspace, buf, dxpl=dxpl)
        # small state leaves: identical on every rank, written by rank 0 alone
        if seam.is_root:
            for name, nodes in trees.items():
                for path, kind, value, _ in nodes:
                    if kind not in ("dict", "list", "tuple") and value.size:
                        h5[name + path][...] = value
        h5.attrs["complete"] = True
        h5.flush()


def _fsync_path(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# ---------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------


def read_checkpoint(path: Path) -> Checkpoint:
    """Read and verify one checkpoint.

    Raises
    ------
    CheckpointError
        With the reason: not an HDF5 file or truncated, not a parsph checkpoint,
        an unknown format version, an incomplete write, counts that do not add
        up, or a checksum that does not match.
    """
    import h5py

    path = Path(path)
    try:
        h5 = h5py.File(path, "r")
    except (OSError, ValueError) as err:
        raise CheckpointError(f"{path}: cannot be opened as HDF5 (truncated?): {err}") from None
    try:
        with h5:
            return _read_open(h5, path)
    except CheckpointError as err:
        raise CheckpointError(f"{path}: {err}") from None
    except (OSError, KeyError, ValueError, TypeError) as err:
        raise CheckpointError(f"{path}: damaged ({type(err).__name__}: {err})") from None


def _read_open(h5, path: Path) -> Checkpoint:
    attrs = {k: (_attr_str(v) if isinstance(v, bytes) else v) for k, v in h5.attrs.items()}
    if attrs.get("format") != FORMAT:
        raise CheckpointError(f"not a parsph checkpoint (format {attrs.get('format')!r})")
    version = int(attrs.get("format_version", -1))
    if version not in READABLE_VERSIONS:
        raise CheckpointError(
            f"format version {version}, this parsph reads versions "
            f"{', '.join(map(str, READABLE_VERSIONS))}"
        )
    if not bool(attrs.get("complete", False)):
        raise CheckpointError("incomplete (the write did not finish)")
    layers: dict[str, dict[str, np.ndarray]] = {}
    for lname, g in h5["particles"].items():
        count = int(g.attrs["count"])
        rows = np.asarray(g.attrs["block_rows"], np.int64)
        if int(rows.sum()) != count:
            raise CheckpointError(f"particles/{lname}: block rows do not add up to {count}")
        bounds = np.concatenate([[0], np.cumsum(rows)])
        layers[lname] = {}
        for key, ds in g.items():
            a = ds[...]
            if len(a) != count:
                raise CheckpointError(
                    f"particles/{lname}/{key}: {len(a)} rows, the layer has {count}"
                )
            shas = json.loads(_attr_str(ds.attrs["block_sha256"]))
            if len(shas) != len(rows):
                raise CheckpointError(f"particles/{lname}/{key}: wrong number of checksums")
            for b, sha in enumerate(shas):
                if _sha(_array_bytes(a[bounds[b] : bounds[b + 1]])) != sha:
                    raise CheckpointError(
                        f"checksum mismatch in particles/{lname}/{key} (rows {bounds[b]}"
                        f"..{bounds[b + 1]})"
                    )
            layers[lname][key] = a
    if "layers" in attrs and sorted(layers) != json.loads(attrs["layers"]):
        raise CheckpointError(
            f"particles: layers {sorted(layers)}, the header lists {json.loads(attrs['layers'])}"
        )
    trees = {name: _read_tree(h5[name], name) for name in ("simulation", "run", "scene")}
    sim = trees["simulation"]
    if int(sim["steps"]) != int(attrs["step"]) or float(sim["t"]) != float(attrs["t"]):
        raise CheckpointError("step or time in the header differ from the state")
    return Checkpoint(path, layers, sim, trees["run"], trees["scene"], attrs)


def find_good_checkpoint(target: Path, *, stream: TextIO | None = None) -> Checkpoint | None:
    """The newest checkpoint that verifies, at or before ``target``.

    Parameters
    ----------
    target : Path
        A checkpoint file (it and older ones in its folder are tried), a
        checkpoint folder, or a run folder holding ``checkpoints/``.
    stream : file, optional
        Where to say why a damaged checkpoint was skipped (default stderr).

    Returns
    -------
    Checkpoint or None
        None when there is no checkpoint at all.

    Raises
    ------
    CheckpointError
        When checkpoints exist but none of them verifies.
    """
    stream = stream or sys.stderr
    target = Path(target)
    if target.is_file() or _NAME.match(target.name):
        if not target.exists():
            raise CheckpointError(f"checkpoint {target} does not exist")
        m = _NAME.match(target.name)
        step = int(m.group(1)) if m else None
        candidates = [
            p
            for p in list_checkpoints(target.parent)
            if step is not None and int(_NAME.match(p.name).group(1)) < step
        ]
        candidates.append(target)
    else:
        candidates = list_checkpoints(target)
    if not candidates:
        return None
    errors = []
    for p in reversed(candidates):
        try:
            ck = read_checkpoint(p)
        except CheckpointError as err:
            errors.append(str(err))
            stream.write(f"parsph: warning: skipping damaged checkpoint: {err}\n")
            stream.flush()
            continue
        if errors:
            stream.write(f"parsph: warning: using the previous good checkpoint {p}\n")
            stream.flush()
        return ck
    raise CheckpointError("no valid checkpoint: " + "; ".join(errors))
