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

import math
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from parsph.expr import compile_expr
from parsph.particles import Layer, lattice, lattice_cells, points_in_polygon
from parsph.scene import Region
from parsph.terrain import RasterTerrain

if TYPE_CHECKING:
    from typing import Protocol

    from parsph.boundaries import Walls
    from parsph.scene import SoilLayer, WaterLayer

    class Bed(Protocol):
        """What the seeding reads of a terrain (or of the soil's top): its elevation."""

        def elevation(self, p: np.ndarray, /) -> np.ndarray: ...


# Most lattice points a layer may have.  Every rank seeds the whole lattice before
# keeping its share, at about 100 bytes a point in 2D (positions, elevations, depths,
# velocities, masks): 1e8 points need some 10 GB per rank for the seeding alone.
MAX_LATTICE_POINTS = 10**8
CHUNK = 1 << 18  # lattice points per chunk when a region is checked (check_region)

DepthFunction = Callable[[np.ndarray, np.ndarray], np.ndarray]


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


def region_depth(
    region: Region, p: np.ndarray, z: np.ndarray, base_dir: Path | str | None = None
) -> np.ndarray:
    """Initial depth of ``region`` at points ``p`` over terrain elevations ``z``.

    A relative raster path is joined to ``base_dir``; an absolute one (as
    :mod:`parsph.scene_io` stores them) is used as it is.
    """
    return depth_function(region, base_dir)(p, z)


def depth_function(region: Region, base_dir: Path | str | None = None) -> DepthFunction:
    """``f(p, z)``: the initial depth of ``region`` at points ``p`` over elevations ``z``
    (a depth raster is read once, here)."""
    if region.level is not None:
        level = region.level
        return lambda p, z: np.maximum(level - z, 0.0)
    if region.raster is not None:
        path = Path(region.raster)
        if base_dir is not None and not path.is_absolute():
            path = Path(base_dir) / path
        raster = RasterTerrain.from_esri_ascii(path)
        return lambda p, z: np.maximum(raster.elevation(p), 0.0)
    depth = region.depth
    return lambda p, z: np.maximum(_value(depth, p), 0.0)


def lattice_size(extent: Sequence[tuple[float, float]], spacing: float) -> float:
    """Number of points of the seeding lattice (:func:`parsph.particles.lattice`) of
    ``spacing`` over ``extent``, computed without building it (a float: may be huge)."""
    return math.prod(max(lattice_cells(lo, hi, spacing), 1.0) for lo, hi in extent)


class RegionCheck(NamedTuple):
    """What :func:`check_region` found for a region."""

    inside: bool  # some lattice point lies in the region
    wet: bool  # some has a depth > 0 (the region on its own)
    seeds: bool  # some wet one is not taken by an earlier region: it gets a particle


def check_region(
    region: Region,
    terrain: Bed,
    extent: Sequence[tuple[float, float]],
    spacing: float,
    earlier: Sequence[Region] = (),
    base_dir: Path | str | None = None,
    chunk: int = CHUNK,
) -> RegionCheck:
    """Whether ``region`` seeds a particle after the regions ``earlier`` took theirs.

    The lattice points in the region's bounding box are visited in chunks of
    ``chunk``; the visit stops at the first point that seeds.  As in
    :func:`seed_layer`, a point belongs to the first region containing it and
    gets a particle where that region's depth is > 0; walls, and a soil layer
    under the water (a level is measured over ``terrain``), are not considered.
    """
    depth = depth_function(region, base_dir)
    inside = wet = False
    for p, free in _region_points(region, extent, spacing, earlier, chunk):
        inside = inside or len(p) > 0
        wet_here = depth(p, terrain.elevation(p)) > 0.0 if len(p) else np.zeros(0, bool)
        wet = wet or bool(wet_here.any())
        if (wet_here & free).any():
            return RegionCheck(True, True, True)
    return RegionCheck(inside, wet, False)


def _region_points(region: Region, extent, spacing: float, earlier, chunk: int):
    """The lattice points in ``region``, ``chunk`` points of its bounding box at a time,
    each chunk with the mask of the points no region in ``earlier`` took (the first
    region containing a point gets it, as in :func:`seed_layer`)."""
    for p in _lattice_chunks(extent, spacing, _bounding_box(region, extent), chunk):
        p = p[region_mask(region, p)]
        free = np.ones(len(p), bool)
        for other in earlier:
            free &= ~region_mask(other, p) if len(p) else free
        yield p, free


class NonFinite(NamedTuple):
    """A non-finite initial value found by :func:`first_non_finite`."""

    key: str  # "depth" or "velocity"
    component: int  # the velocity component (0 for the depth)
    point: tuple[float, ...]  # the lattice point
    value: float


def first_non_finite(
    region: Region,
    terrain: Bed,
    extent: Sequence[tuple[float, float]],
    spacing: float,
    earlier: Sequence[Region] = (),
    base_dir: Path | str | None = None,
    chunk: int = CHUNK,
    max_depth: float = math.inf,
    max_speed: float = math.inf,
) -> NonFinite | None:
    """The first lattice point where ``region``'s initial depth or velocity expression is
    not finite (NaN or +-inf), or above ``max_depth`` / ``max_speed`` in magnitude, or None.

    The points visited are those :func:`seed_layer` gives this region: the lattice
    points it contains that no region in ``earlier`` took (first match wins).  The
    depth expression is checked at each of them, as the seeding evaluates it (before
    the clip at 0: a NaN or -inf is not a dry point but an error), a velocity
    expression where the depth is > 0 (where a particle is seeded; the depth over
    ``terrain``, walls and a soil layer under the water not considered, so possibly a
    few more points than the seeding keeps).  A level fills the region to depths
    ``level - Z`` and a raster gives its own: both are evaluated against
    ``max_depth`` where it is finite (a level of 1e200 m hung a run, a raster cell of
    1e200 m completed one with particles at 1e99 m), and a level where the terrain
    is not finite (key ``terrain``: between the terrain check's samples a NaN band
    left a hole in the lake, dry).  Constants within the bounds are not evaluated; a
    region with nothing to evaluate is not visited at all (a depth raster is read,
    relative to ``base_dir``, for a velocity expression or a finite ``max_depth``).
    """
    filled = region.level is not None or region.raster is not None
    if not (
        _needs_look(region.depth, max_depth)
        or _velocity_look(region, max_speed)
        or region.level is not None
        or (region.raster is not None and math.isfinite(max_depth))
    ):
        return None
    depth = depth_function(region, base_dir)
    with np.errstate(all="ignore"):  # a non-finite value is what is looked for here
        return _first_non_finite(
            region, terrain, extent, spacing, earlier, chunk, depth, max_depth, max_speed,
            filled,
        )  # fmt: skip


def _needs_look(spec, limit: float) -> bool:
    """An expression, or a constant above ``limit`` in magnitude."""
    return isinstance(spec, str) or (spec is not None and not abs(spec) <= limit)


def _velocity_look(region: Region, limit: float) -> bool:
    return any(_needs_look(c, limit) for c in (region.velocity or ()))


def _first_non_finite(
    region, terrain, extent, spacing, earlier, chunk, depth, h_max, v_max, filled=False
):
    for p, free in _region_points(region, extent, spacing, earlier, chunk):
        p = p[free]
        if len(p) == 0:
            continue
        if _needs_look(region.depth, h_max):
            raw = _value(region.depth, p)
            bad = ~np.isfinite(raw) | (raw > h_max)
            if bad.any():
                i = int(np.argmax(bad))
                return NonFinite("depth", 0, tuple(float(c) for c in p[i]), float(raw[i]))
        z = terrain.elevation(p)
        h = depth(p, z)
        if filled:
            if region.level is not None and not np.isfinite(z).all():
                i = int(np.argmax(~np.isfinite(z)))
                return NonFinite("terrain", 0, tuple(float(c) for c in p[i]), float(z[i]))
            bad = ~np.isfinite(h) | (h > h_max)
            if bad.any():
                i = int(np.argmax(bad))
                return NonFinite("depth", 0, tuple(float(c) for c in p[i]), float(h[i]))
        wet = p[h > 0.0]
        for d, comp in enumerate(region.velocity or ()):
            if not _needs_look(comp, v_max) or len(wet) == 0:
                continue
            v = _value(comp, wet)
            bad = ~np.isfinite(v) | (np.abs(v) > v_max)
            if bad.any():
                i = int(np.argmax(bad))
                return NonFinite("velocity", d, tuple(float(c) for c in wet[i]), float(v[i]))
    return None


def _bounding_box(region: Region, extent) -> list[tuple[float, float]]:
    if region.kind == "box":
        return list(zip(region.lo, region.hi, strict=True))
    if region.kind == "circle":
        return [(c - region.radius, c + region.radius) for c in region.center]
    if region.kind == "polygon":
        v = np.asarray(region.vertices, float)
        return list(zip(v.min(axis=0), v.max(axis=0), strict=True))
    return [tuple(e) for e in extent]


def _lattice_chunks(extent, spacing: float, box, chunk: int) -> Iterator[np.ndarray]:
    """The points of :func:`parsph.particles.lattice` (the same values) whose indices
    fall in ``box`` (one index of slack each side), ``chunk`` points at a time."""
    first, shape = [], []
    for (lo, hi), (a, b) in zip(extent, box, strict=True):
        n = int(max(lattice_cells(lo, hi, spacing), 1.0))
        i0 = min(max(math.floor((a - lo) / spacing - 0.5) - 1, 0), n)
        i1 = max(min(math.ceil((b - lo) / spacing - 0.5) + 2, n), i0)
        first.append(i0)
        shape.append(i1 - i0)
    total = math.prod(shape)
    for start in range(0, total, chunk):
        idx = np.unravel_index(np.arange(start, min(start + chunk, total)), shape)
        yield np.stack(
            [lo + ((i + i0) + 0.5) * spacing for (lo, _), i, i0 in zip(extent, idx, first)],
            axis=1,
        )


WALL_GAP = 0.25  # no particle closer to a wall than this many spacings


def seed_layer(
    name: str,
    spec: WaterLayer | SoilLayer,
    terrain: Bed,
    extent: Sequence[tuple[float, float]],
    dim: int,
    gid0: int = 0,
    base_dir: Path | str | None = None,
    walls: Walls | None = None,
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
        depth[m] = depth_function(region, base_dir)(p[m], z[m])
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
