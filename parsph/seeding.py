"""Initial particles of a layer from the scene's regions.

Particles sit on a cell-centred lattice of the layer's spacing over the
terrain extent.  A lattice point belongs to the first region that contains it
("first match wins"); its depth comes from that region (a constant, an
expression in x and y, "fill to level L" as max(L - Z, 0), or a depth raster)
and points with zero depth get no particle: dry ground has no particles.
Each particle's volume is its depth times the lattice cell area, so the
initial volume is the midpoint-rule integral of the depth.
"""

from __future__ import annotations

import numpy as np

from parsph.expr import compile_expr
from parsph.particles import Layer, lattice, points_in_polygon
from parsph.scene import Region


def region_mask(region: Region, p: np.ndarray) -> np.ndarray:
    """Which points ``p`` (n, dim) lie in ``region``."""
    if region.kind in ("all", "raster"):
        return np.ones(len(p), bool)
    if region.kind == "box":
        lo, hi = np.asarray(region.lo), np.asarray(region.hi)
        return np.all((p >= lo) & (p <= hi), axis=1)
    if region.kind == "circle":
        c = np.asarray(region.center)
        return np.sum((p - c) ** 2, axis=1) <= region.radius**2
    if region.kind == "polygon":
        return points_in_polygon(p, np.asarray(region.vertices, float))
    raise ValueError(f"unknown region kind {region.kind!r}")


def _value(spec, p: np.ndarray) -> np.ndarray:
    if isinstance(spec, str):
        y = p[:, 1] if p.shape[1] > 1 else None
        return np.broadcast_to(compile_expr(spec)(p[:, 0], y), (len(p),)).astype(float)
    return np.full(len(p), float(spec))


def region_depth(region: Region, p: np.ndarray, z: np.ndarray, base_dir=None) -> np.ndarray:
    """Initial depth of ``region`` at points ``p`` over terrain elevations ``z``."""
    if region.level is not None:
        return np.maximum(region.level - z, 0.0)
    if region.raster is not None:
        from pathlib import Path

        from parsph.terrain import RasterTerrain

        path = Path(region.raster)
        if base_dir is not None and not path.is_absolute():
            path = Path(base_dir) / path
        return np.maximum(RasterTerrain.from_esri_ascii(path).elevation(p), 0.0)
    return np.maximum(_value(region.depth, p), 0.0)


WALL_GAP = 0.25  # no particle closer to a wall than this many spacings


def seed_layer(
    name: str, spec, terrain, extent, dim: int, gid0: int = 0, base_dir=None, walls=None
) -> Layer:
    """Particles of one layer from its scene spec (spacing, regions).

    With ``walls`` (:class:`parsph.boundaries.Walls`), lattice points closer than
    ``WALL_GAP`` spacings to a wall get no particle: a particle's mirror image
    would sit closer to it than half a spacing (on top of it for a point on the
    wall), and the pair is squeezed.  A wall along a lattice line leaves its
    nearest points half a spacing away, so only walls oblique to the lattice
    (a 45 deg wall through lattice points, a curved wall) lose points.
    """
    p = lattice(extent, spec.spacing)
    z = terrain.elevation(p)
    depth = np.zeros(len(p))
    vel = np.zeros((len(p), dim))
    free = np.ones(len(p), bool)
    for region in spec.regions:
        m = free & region_mask(region, p)
        free &= ~m
        depth[m] = region_depth(region, p[m], z[m], base_dir)
        if region.velocity is not None:
            for d, comp in enumerate(region.velocity):
                vel[m, d] = _value(comp, p[m])
    wet = depth > 0.0
    if walls is not None and len(walls):
        wet &= walls.distance(p) >= WALL_GAP * spec.spacing
    n = int(wet.sum())
    return Layer(
        name=name,
        gid=np.arange(gid0, gid0 + n, dtype=np.int64),
        x=np.ascontiguousarray(p[wet]),
        v=np.ascontiguousarray(vel[wet]),
        h=depth[wet].copy(),
        V=depth[wet] * spec.spacing**dim,
    )
