"""VTK point-cloud time series (``.vtp`` files plus ParaView ``.pvd`` collections).

Layout::

    out_dir/{basename}_{layer}.pvd                 collection, one per layer
    out_dir/vtk/{basename}_{layer}_{index:05d}.vtp one PolyData point cloud per frame

``file=`` entries in the ``.pvd`` are relative to ``out_dir``. pyvista is imported lazily.
"""

from __future__ import annotations

import errno
import os
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

from parsph.io.checkpoint import disk_short
from parsph.io.summary import _atomic_write_text, atomic_path


def _pyvista():
    """Import pyvista with off-screen rendering enabled."""
    os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
    import pyvista as pv

    return pv


def frame_bytes(cloud: Any) -> int:
    """Room a frame of ``cloud`` (a pyvista PolyData) may take on disk: its points and
    point arrays base64-encoded, 4/3 of their bytes (VTK's XML binary format), as if
    uncompressed."""
    data = cloud.points.nbytes
    data += sum(np.asarray(cloud.point_data[k]).nbytes for k in cloud.point_data.keys())
    return (4 * data) // 3


def points_3d(x: np.ndarray, eta: np.ndarray | None = None) -> np.ndarray:
    """Pad positions to 3D points.

    Parameters
    ----------
    x : numpy.ndarray
        Positions, shape (N,), (N, 1) or (N, 2).
    eta : numpy.ndarray, optional
        Free-surface elevation (N,), used as the z coordinate (0 if absent).

    Returns
    -------
    numpy.ndarray
        Array of shape (N, 3), float64. 1D: (x, 0, z); 2D: (x, y, z).
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    n, dim = x.shape
    if dim not in (1, 2):
        raise ValueError(f"positions must have 1 or 2 components, got {dim}")
    pts = np.zeros((n, 3))
    pts[:, :dim] = x
    if eta is not None:
        pts[:, 2] = np.asarray(eta, dtype=np.float64).reshape(n)
    return pts


def pad_field(values: np.ndarray) -> np.ndarray:
    """Pad vector fields (N, k<3) to 3 components; scalars are returned as (N,).

    Parameters
    ----------
    values : numpy.ndarray
        Field of shape (N,) or (N, k).

    Returns
    -------
    numpy.ndarray
        (N,) scalar or (N, 3) vector array (booleans converted to uint8).
    """
    arr = np.asarray(values)
    if arr.dtype == bool:
        arr = arr.astype(np.uint8)
    if arr.ndim == 1 or arr.shape[1] >= 3:
        return np.ascontiguousarray(arr)
    out = np.zeros((arr.shape[0], 3), dtype=arr.dtype)
    out[:, : arr.shape[1]] = arr
    return out


def _set_point_data(cloud, name: str, values: np.ndarray) -> None:
    """Set a point-data array; on a cloud of no points (a layer that is empty, such as
    a channel before its inflow arrives) through VTK itself, since pyvista refuses
    empty arrays: the frame is written, with the layer's fields, and ParaView reads it."""
    if len(values):
        cloud.point_data[name] = values
        return
    from vtkmodules.util.numpy_support import numpy_to_vtk

    arr = numpy_to_vtk(values if values.ndim == 2 else values.reshape(0), deep=True)
    arr.SetName(name)
    cloud.GetPointData().AddArray(arr)


class VtkSeries:
    """Writer for per-layer VTK point-cloud time series.

    Parameters
    ----------
    out_dir : Path
        Output directory; frames go to ``out_dir/vtk``, collections to ``out_dir``.
    basename : str, optional
        File name prefix (default ``"particles"``).
    """

    def __init__(self, out_dir: Path, basename: str = "particles") -> None:
        self.out_dir = Path(out_dir)
        self.basename = basename
        self.vtk_dir = self.out_dir / "vtk"
        self._entries: dict[str, list[tuple[float, str]]] = {}

    def frame_path(self, layer: str, index: int) -> Path:
        """Return the ``.vtp`` path of frame ``index`` of ``layer``."""
        return self.vtk_dir / f"{self.basename}_{layer}_{index:05d}.vtp"

    def pvd_path(self, layer: str) -> Path:
        """Return the ``.pvd`` collection path of ``layer``."""
        return self.out_dir / f"{self.basename}_{layer}.pvd"

    def add(self, t: float, layer: str, x: np.ndarray, fields: dict[str, np.ndarray]) -> Path:
        """Write one frame of ``layer`` and update its ``.pvd`` collection.

        Parameters
        ----------
        t : float
            Simulated time [s].
        layer : str
            Layer name.
        x : numpy.ndarray
            Positions (N, dim). The z coordinate is ``fields["eta"]`` if present, else 0.
        fields : dict[str, numpy.ndarray]
            Point data, (N,) scalars or (N, k) vectors (padded to 3 components).

        Returns
        -------
        Path
            The written ``.vtp`` file.
        """
        pv = _pyvista()
        entries = self._entries.setdefault(layer, [])
        path = self.frame_path(layer, len(entries))
        path.parent.mkdir(parents=True, exist_ok=True)
        cloud = pv.PolyData(points_3d(x, fields.get("eta")))
        for name, values in fields.items():
            _set_point_data(cloud, name, pad_field(values))
        # VTK's writer meeting a full disk crashed the process (a segmentation fault,
        # no summary): the room is asked for first, as for an HDF5 file
        why = disk_short(path.parent, frame_bytes(cloud), len(fields) + 1)
        if why is not None:
            raise OSError(errno.ENOSPC, f"frame {path.name} not written: {why}")
        with atomic_path(path) as tmp:
            cloud.save(tmp, binary=True)
        entries.append((float(t), path.relative_to(self.out_dir).as_posix()))
        self.close()
        return path

    def entries(self) -> dict[str, list[tuple[float, str]]]:
        """The frames written so far, by layer: ``(t, relative path)`` (for checkpoints)."""
        return {layer: list(e) for layer, e in self._entries.items()}

    def restore(self, entries: dict, source: Path | None = None) -> list[str]:
        """Continue a series after a restart from :meth:`entries` output.

        ``source``: the folder of the run that wrote those frames, when the restarted
        run writes into another one; the frames are copied from it, so that this
        folder's ``.pvd`` collections are whole.  Returns the frames (relative paths)
        that are in neither folder.
        """
        import shutil

        self._entries = {
            str(layer): [(float(t), str(rel)) for t, rel in e] for layer, e in entries.items()
        }
        missing = []
        for rel in (rel for e in self._entries.values() for _, rel in e):
            here = self.out_dir / rel
            there = Path(source) / rel if source is not None else here
            if not here.exists() and there.exists():
                here.parent.mkdir(parents=True, exist_ok=True)
                try:
                    with atomic_path(here) as tmp:
                        shutil.copy2(there, tmp)
                except OSError:  # a full disk: listed as missing, none cut off
                    pass
            if not here.exists():
                missing.append(rel)
        return missing

    def close(self) -> None:
        """(Re)write the ``.pvd`` collection of every layer (safe to call repeatedly)."""
        for layer in self._entries:
            self._write_pvd(layer)

    def _write_pvd(self, layer: str) -> None:
        """Write the ParaView collection file of one layer atomically."""
        root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
        coll = ET.SubElement(root, "Collection")
        for t, rel in self._entries[layer]:
            ET.SubElement(coll, "DataSet", timestep=repr(t), group="", part="0", file=rel)
        ET.indent(root)
        text = '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
        self.out_dir.mkdir(parents=True, exist_ok=True)
        _atomic_write_text(self.pvd_path(layer), text)
