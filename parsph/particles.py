"""Particles: one structure of arrays per layer, with global ids.

Each particle carries a constant volume ``V`` (m^2 per unit width in 1D, m^3
in 2D): the seed's fictitious mass (its eq. 18).  The arrays of a layer hold
the particles this rank owns; ghosts (wall images, and later other ranks'
particles) are assembled for each evaluation and never stored in the layer.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np


@dataclass
class Layer:
    """Owned particles of one layer (structure of arrays)."""

    name: str
    gid: np.ndarray  # (n,) int64 global ids, unique over all ranks
    x: np.ndarray  # (n, dim) positions, m
    v: np.ndarray  # (n, dim) depth-averaged velocities, m/s
    h: np.ndarray  # (n,) depth, m
    V: np.ndarray  # (n,) constant volume, m^(dim+1)

    @property
    def n(self) -> int:
        return len(self.gid)

    @property
    def dim(self) -> int:
        return self.x.shape[1]

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-particle arrays by name."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "name"}

    def take(self, index: np.ndarray) -> None:
        """Keep (and reorder to) the particles ``index``, in place."""
        for key, a in self.arrays().items():
            setattr(self, key, np.ascontiguousarray(a[index]))

    def sort_by_gid(self) -> dict[str, np.ndarray]:
        """The arrays sorted by global id (for comparisons and output)."""
        order = np.argsort(self.gid, kind="stable")
        return {k: a[order] for k, a in self.arrays().items()}


def lattice_cells(lo: float, hi: float, spacing: float) -> float:
    """Cells of ``spacing`` that fit in [lo, hi], as a float (``inf`` when it overflows).

    :func:`lattice` places ``max(lattice_cells(...), 1)`` points along the axis.
    """
    with np.errstate(over="ignore"):
        return float(np.floor((hi - lo) / spacing + 1e-9))


def lattice(extent: Sequence[tuple[float, float]], spacing: float) -> np.ndarray:
    """Cell-centred lattice points of ``spacing`` covering ``extent``: (n, dim)."""
    axes = []
    for lo, hi in extent:
        n = max(int(lattice_cells(lo, hi, spacing)), 1)
        axes.append(lo + (np.arange(n) + 0.5) * spacing)
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)


def points_in_polygon(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule point-in-polygon test, vectorised over points ``p`` (n, 2)."""
    inside = np.zeros(len(p), bool)
    x, y = p[:, 0], p[:, 1]
    for (x0, y0), (x1, y1) in zip(poly, np.roll(poly, -1, axis=0)):
        crosses = (y0 > y) != (y1 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
        inside ^= crosses & (x < xc)
    return inside
