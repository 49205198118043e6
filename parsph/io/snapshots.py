"""HDF5 particle snapshots.

File layout::

    /                 attrs: t, step, dim, format="parsph-snapshot", format_version=1, (+ extra)
    /<layer>/<field>  one contiguous, uncompressed dataset per field,
                      attrs: units, description

``h5py`` is imported lazily.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

FORMAT_NAME = "parsph-snapshot"
FORMAT_VERSION = 1

#: Known fields: name -> (units, description). ``{dim}``-dependent units are resolved
#: by :func:`field_info`. In 1D the particle "volume" is an area per unit width (m^2).
FIELD_INFO: dict[str, tuple[str, str]] = {
    "gid": ("", "global particle id"),
    "x": ("m", "position"),
    "v": ("m/s", "depth-averaged velocity"),
    "h": ("m", "flow depth"),
    "V": ("m^(dim+1)", "volume per particle (1D: area per unit width)"),
    "eta": ("m", "free-surface elevation"),
    "Z": ("m", "terrain elevation"),
    "l": ("m", "smoothing length"),
}

_RESERVED_ATTRS = ("t", "step", "dim", "format", "format_version")


def field_info(name: str, dim: int) -> tuple[str, str]:
    """Return ``(units, description)`` for a field.

    Parameters
    ----------
    name : str
        Field name.
    dim : int
        Spatial dimension (1 or 2), used to resolve volume units.

    Returns
    -------
    tuple[str, str]
        Units (``""`` for unknown fields) and description.
    """
    units, desc = FIELD_INFO.get(name, ("", ""))
    if units == "m^(dim+1)":
        units = f"m^{dim + 1}"
    return units, desc


def _attr_value(value: Any) -> Any:
    """Make an attribute value acceptable to h5py."""
    if isinstance(value, (dict, list, tuple)) and not isinstance(value, np.ndarray):
        import json

        from parsph.io.summary import to_jsonable

        return json.dumps(to_jsonable(value), sort_keys=True)
    if value is None:
        return "null"
    return value


def write_snapshot_h5(
    path: Path,
    *,
    t: float,
    step: int,
    dim: int,
    layers: dict[str, dict[str, np.ndarray]],
    attrs: dict | None = None,
) -> Path:
    """Write one snapshot file (atomically via ``<path>.tmp`` and rename).

    Parameters
    ----------
    path : Path
        Output file path (parent directory is created).
    t : float
        Simulated time [s].
    step : int
        Step index.
    dim : int
        Spatial dimension (1 or 2).
    layers : dict[str, dict[str, numpy.ndarray]]
        Layer name -> field name -> array of shape (N,) or (N, dim).
    attrs : dict, optional
        Extra root attributes. Dicts/lists are stored as JSON strings.

    Returns
    -------
    Path
        The written path.
    """
    import h5py

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with h5py.File(tmp, "w") as f:
            for key, value in (attrs or {}).items():
                if key in _RESERVED_ATTRS:
                    raise ValueError(f"attribute {key!r} is reserved")
                f.attrs[key] = _attr_value(value)
            f.attrs["t"] = float(t)
            f.attrs["step"] = int(step)
            f.attrs["dim"] = int(dim)
            f.attrs["format"] = FORMAT_NAME
            f.attrs["format_version"] = FORMAT_VERSION
            for lname, fields in layers.items():
                _write_layer(f.create_group(lname), fields, dim)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def _write_layer(group: Any, fields: dict[str, np.ndarray], dim: int) -> None:
    """Write the field datasets of one layer into an h5py group."""
    for name, arr in fields.items():
        ds = group.create_dataset(name, data=np.ascontiguousarray(arr))
        units, desc = field_info(name, dim)
        ds.attrs["units"] = units
        ds.attrs["description"] = desc


def read_snapshot_h5(path: Path) -> tuple[float, int, int, dict[str, dict[str, np.ndarray]]]:
    """Read a snapshot written by :func:`write_snapshot_h5`.

    Parameters
    ----------
    path : Path
        Snapshot file.

    Returns
    -------
    t : float
        Simulated time.
    step : int
        Step index.
    dim : int
        Spatial dimension.
    layers : dict[str, dict[str, numpy.ndarray]]
        Layer name -> field name -> array.

    Raises
    ------
    ValueError
        If the file is not a parsph snapshot.
    """
    import h5py

    with h5py.File(path, "r") as f:
        fmt = f.attrs.get("format")
        if isinstance(fmt, bytes):
            fmt = fmt.decode()
        if fmt != FORMAT_NAME:
            raise ValueError(f"{path} is not a {FORMAT_NAME} file (format={fmt!r})")
        t = float(f.attrs["t"])
        step = int(f.attrs["step"])
        dim = int(f.attrs["dim"])
        layers = {
            lname: {name: ds[()] for name, ds in group.items()}
            for lname, group in f.items()
            if isinstance(group, h5py.Group)
        }
    return t, step, dim, layers
