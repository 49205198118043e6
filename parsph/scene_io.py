"""Read, validate and write scene files (TOML).

A scene file describes one run.  Every table and key is checked; any
problem raises :class:`parsph.scene.SceneError` naming the dotted field
path (e.g. ``water.regions[1].depth``) and, for unknown keys, the closest
known key.

File layout
-----------
::

    [scene]
    name = "my-lake"        # required; the default output folder runs/<name>: no
                            #   path separator, not "." or ".."
    dim = 1                 # required, 1 or 2
    t_end = 20.0            # required, > 0, at most 1e12 steps of numerics.dt_max

    [terrain]               # required
    extent = [[0.0, 25.0]]  # 1D; 2D: [[x0, x1], [y0, y1]] (optional with a DEM:
                            # defaults to the DEM's cell-centre extent)
    expr = "max(0, 0.2 - 0.05*(x-10)**2)"   # or: dem = "valley.asc" (2D only)

    [water]                 # optional (no water layer when absent)
    spacing = 0.05          # required, > 0, at most the extent's shortest side, and
                            #   at most seeding.MAX_LATTICE_POINTS (1e8) lattice points
    manning = 0.0           # optional, 0 to 1 (s/m^(1/3))
    density = 1000.0        # optional, >= 100 (kg/m^3)

    [[water.regions]]       # at least one
    kind = "all"            # box | polygon | circle | all | raster
    level = 0.5             # exactly one of: level = <number>,
                            #   depth = <number >= 0 or expression>, raster = "h0.asc"
    velocity = [0.0]        # optional, one number or expression per dimension
                            # depth and velocity finite at every lattice point the region
                            #   seeds, and not so large that the CFL step alone needs
                            #   > 1e12 steps to t_end (scene_io.MAX_STEPS)

    # kind-specific keys:
    #   box:     lo = [...], hi = [...]          (dim numbers each, lo < hi)
    #   circle:  center = [...], radius = r      (an interval center +- r in 1D)
    #   polygon: vertices = [[x, y], ...]        (2D, >= 3 vertices)
    #   raster:  raster = "depth.asc"            (2D, depth per cell, ESRI ASCII;
    #            checked as the DEM: >= 2 x 2 cells, no NODATA/NaN cell, covering
    #            the terrain extent)
    # Regions must lie inside the terrain extent.  A point of the layer's lattice
    # belongs to the first region containing it (a later region does not override an
    # earlier one: a region whose wet points all lie in earlier regions is refused);
    # the regions must give the layer at least one particle (depth > 0 there; a level
    # over the terrain) unless an [[inflow]] feeds it.

    [soil]                  # optional (no soil layer when absent); at least one
    spacing = 0.01          #   of [water] and [soil] is required
    density = 2000.0        # optional, >= 100 (kg/m^3)
    drag = 0.0              # optional interfacial drag coefficient m_f, >= 0
    curvature = false       # optional: the bed's curvature pushes on the soil
    follow_bed = false      # optional: turn the soil onto the bed where its slope changes
    [soil.rheology]         # optional, default Coulomb with delta = 30 deg
    law = "coulomb"         # coulomb | quadratic | voellmy | newtonian | bingham
    delta = 20.0            # coulomb, quadratic: basal friction angle (deg)
    pore_pressure = 0.0     # coulomb, quadratic, voellmy: optional pore-pressure
                            #   ratio lambda in [0, 1)
    # quadratic: mu_cf (Pa s^2); voellmy: mu (-), xi (m/s^2);
    # newtonian: mu (Pa s); bingham: tau_y (Pa), mu (Pa s),
    #   bingham = "exact" | "chebyshev"
    [[soil.regions]]        # as water.regions
    kind = "box"
    lo = [1.5]
    hi = [2.5]
    depth = "(0.7 - (1 - x/5)) / 0.9615"

    [[walls]]               # optional, repeated
    points = [[0.0]]        # 1D: one point; 2D: polyline [[x, y], ...], >= 2 points,
                            #   no point repeating the previous one; a wall must
                            #   touch or cross the terrain extent.  1D: the fluid is
                            #   on the side of the extent's middle; 2D: on the left
                            #   of the wall's direction (counter-clockwise around the
                            #   fluid); a wall with particles within a kernel
                            #   support on its right and none on its left is
                            #   refused when a run starts (reversed)

    [[open]]                # optional, repeated: open (absorbing) boundary lines
    points = [[40.0]]       # 1D: one point; 2D: polyline, >= 2 points; fluid side as walls;
                            #   convex: corners turn left (to the fluid) by <= 90 deg, no
                            #   turn back or crossing; lines meet only end to start
    level = 1.0             # still-water free-surface elevation outside (m), or a
                            #   time series [[t0, level0], [t1, level1], ...]
    treatment = "absorbing" # optional: "absorbing" (Riemann invariants) or "outflow"

    [[inflow]]              # optional, repeated: prescribed inflow on a line
    points = [[0.0]]        # as for open lines (the fluid side is the inflow side)
    discharge = 0.1         # per unit width, m^2/s, and/or depth = <m>: at least one;
                            #   each a number >= 0 or a series [[t, value], ...]
    # An open or inflow point (1D) or segment (2D) may not lie on a wall, an open line or
    # an inflow: closer than half the finest layer spacing (scene_io.ON_LINE) they coincide.

    [[gauges]]              # optional, repeated
    name = "G1"             # optional, default "G<n>"; unique
    position = [12.0]       # dim numbers, inside the extent

    [numerics]              # optional: cfl (0 < cfl <= 1), l_factor (1-3), alpha, beta,
    cfl = 0.25              #   depth_floor, dt_max, bulk, bulk_depth, soil_relax,
                            #   water_relax, water_relax_width (> 0), stretch_cap (0, >= 1),
                            #   edge_noise, sparse_fill, water_fill_holes,
                            #   water_relax_inside (booleans)
                            #   (parsph.scene.Numerics)

    [output]                # optional: every (>= 0 simulated seconds, at most
                            #   1e5 snapshots to t_end), hdf5,
    every = 1.0             #   vtk, plots, gauges (booleans),
    vtk = true              #   maxima (boolean, default false: running maxima on a
                            #   grid, parsph.io.maxima), maxima_cell (>= 0 m; 0: the
                            #   coarsest layer spacing)

    [params]                # optional free-form parameters: numbers, strings,
    emerged = false         #   booleans or flat arrays of them; centre_line (2D:
                            #   the polyline the MPI strips follow, a flat array
                            #   x0, y0, x1, y1, ... of >= 2 points) is checked,
                            #   and a near miss of it (center_line, ...) refused

Numbers: integers are accepted where floats are expected, booleans are not.
Expressions are strings in the safe language of :mod:`parsph.expr`, in ``x``
(1D) or ``x, y`` (2D).  Relative file paths (DEM, depth rasters) are relative
to the scene file's directory; when a base directory is known they are
stored joined to it as absolute paths (resolved once, whatever the working
directory; a later ``base_dir`` given to the terrain or the seeding leaves them
unchanged).

Command-line overrides (``--set KEY=VALUE``) use dotted keys, e.g.
``scene.t_end=5``, ``water.spacing=0.02``, ``params.emerged=true`` or
``water.regions[0].level=0.3``.  Values are parsed as TOML values; a bare word
that is not valid TOML is taken as a string.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import itertools
import json
import math
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .expr import ExprError, compile_expr
from .particles import lattice_cells
from .scene import (
    PORE_LAWS,
    RHEOLOGIES,
    RHEOLOGY_PARAMS,
    Gauge,
    Inflow,
    Numerics,
    OpenLine,
    Output,
    Region,
    Rheology,
    Scene,
    SceneError,
    SoilLayer,
    Terrain,
    Wall,
    WaterLayer,
)
from .seeding import MAX_LATTICE_POINTS, check_region, first_non_finite, lattice_size
from .terrain import RasterTerrain, TerrainError, make_terrain

__all__ = [
    "apply_overrides",
    "load_scene",
    "parse_overrides",
    "parse_set_args",
    "scene_from_dict",
    "scene_to_toml",
]

_TOP_KEYS = ("scene", "terrain", "water", "soil", "walls", "open", "inflow", "gauges",
             "numerics", "output", "params")  # fmt: skip
_OPEN_KEYS = ("points", "level", "treatment")
_INFLOW_KEYS = ("points", "discharge", "depth")
_TREATMENTS = ("absorbing", "outflow")
_SCENE_KEYS = ("name", "dim", "t_end")
_TERRAIN_KEYS = ("extent", "expr", "dem")
_WATER_KEYS = ("spacing", "manning", "density", "regions")
_SOIL_KEYS = ("spacing", "density", "drag", "curvature", "follow_bed", "rheology", "regions")
_REGION_KINDS = ("box", "polygon", "circle", "all", "raster")
_KIND_KEYS = {
    "box": ("lo", "hi"),
    "circle": ("center", "radius"),
    "polygon": ("vertices",),
    "all": (),
    "raster": ("raster",),
}
_REGION_KEYS = ("kind", "lo", "hi", "vertices", "center", "radius", "raster", "depth", "level",
                "velocity")  # fmt: skip


# ---------------------------------------------------------------------------
# Small typed readers
# ---------------------------------------------------------------------------


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _table(value: Any, path: str) -> dict:
    if not isinstance(value, Mapping):
        raise SceneError(path, f"expected a table, got {_tname(value)}")
    return dict(value)


def _tname(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, (list, tuple)):
        return "an array"
    if isinstance(value, Mapping):
        return "a table"
    return type(value).__name__


def _check_keys(table: Mapping, known: tuple[str, ...], path: str) -> None:
    """Raise on the first key of ``table`` not in ``known``, suggesting the closest."""
    for key in table:
        if key not in known:
            close = difflib.get_close_matches(str(key), known, n=1, cutoff=0.5)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise SceneError(
                _join(path, str(key)),
                f"unknown key '{key}'{hint} (known keys: {', '.join(known)})",
            )


def _required(table: Mapping, key: str, path: str) -> Any:
    if key not in table:
        raise SceneError(_join(path, key), "required key is missing")
    return table[key]


def _float(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SceneError(path, f"expected a number, got {_tname(value)}")
    v = float(value)
    if not math.isfinite(v):
        raise SceneError(path, f"expected a finite number, got {v}")
    return v


def _positive(value: Any, path: str) -> float:
    v = _float(value, path)
    if v <= 0:
        raise SceneError(path, f"must be > 0, got {v:g}")
    return v


#: the lightest density a layer can have, kg/m^3 (SI throughout: below it a density was
#: given in g/cm^3 or t/m^3, and the soil's stresses acted a thousand times stronger)
DENSITY_MIN = 100.0


def _density(value: Any, path: str) -> float:
    v = _positive(value, path)
    if v < DENSITY_MIN:
        raise SceneError(
            path,
            f"is in kg/m^3 and must be at least {DENSITY_MIN:g}, got {v:g} (a density in "
            f"g/cm^3 or t/m^3? {v:g} of those is {1000 * v:g} kg/m^3)",
        )
    return v


def _nonneg(value: Any, path: str) -> float:
    v = _float(value, path)
    if v < 0:
        raise SceneError(path, f"must be >= 0, got {v:g}")
    return v


def _int(value: Any, path: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise SceneError(path, f"expected an integer, got {_tname(value)}")
    return value


def _bool(value: Any, path: str) -> bool:
    if not isinstance(value, bool):
        raise SceneError(path, f"expected true or false, got {_tname(value)}")
    return value


def _str(value: Any, path: str) -> str:
    if not isinstance(value, str):
        raise SceneError(path, f"expected a string, got {_tname(value)}")
    if not value.strip():
        raise SceneError(path, "must not be empty")
    return value


def _array(value: Any, path: str) -> list:
    if not isinstance(value, (list, tuple)):
        raise SceneError(path, f"expected an array, got {_tname(value)}")
    return list(value)


def _vector(value: Any, n: int, path: str) -> tuple[float, ...]:
    items = _array(value, path)
    if len(items) != n:
        raise SceneError(path, f"expected {n} number(s) (one per dimension), got {len(items)}")
    return tuple(_float(v, f"{path}[{k}]") for k, v in enumerate(items))


def _variables(dim: int) -> tuple[str, ...]:
    return ("x",) if dim == 1 else ("x", "y")


def _expr(value: str, dim: int, path: str) -> str:
    try:
        compile_expr(value, _variables(dim))
    except ExprError as exc:
        raise SceneError(path, f"invalid expression: {exc}") from None
    return value


def _number_or_expr(value: Any, dim: int, path: str) -> float | str:
    if isinstance(value, str):
        return _expr(value, dim, path)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SceneError(path, f"expected a number or an expression string, got {_tname(value)}")
    return _float(value, path)


def _resolve(path: str, base_dir: Path | None) -> str:
    """``path`` joined to ``base_dir`` once, as an absolute path.

    Absolute paths, and any path when no base directory is known, are kept as
    given.  The result is absolute so that a later join to a base directory
    (:func:`parsph.terrain.make_terrain`, :func:`parsph.seeding.region_depth`)
    leaves it unchanged and it does not depend on the working directory.
    """
    if base_dir is None or Path(path).is_absolute():
        return path
    return str(Path(base_dir).absolute() / path)


# ---------------------------------------------------------------------------
# Sections
# ---------------------------------------------------------------------------


def _fmt_extent(extent: tuple[tuple[float, float], ...]) -> str:
    return " x ".join(f"[{a:.10g}, {b:.10g}]" for a, b in extent)


def _parse_header(d: Mapping) -> tuple[str, int, float]:
    sc = _table(_required(d, "scene", ""), "scene")
    _check_keys(sc, _SCENE_KEYS, "scene")
    name = _scene_name(_required(sc, "name", "scene"))
    dim = _int(_required(sc, "dim", "scene"), "scene.dim")
    if dim not in (1, 2):
        raise SceneError("scene.dim", f"must be 1 or 2, got {dim}")
    t_end = _positive(_required(sc, "t_end", "scene"), "scene.t_end")
    return name, dim, t_end


def _scene_name(value: Any) -> str:
    """Validate ``scene.name``, a plain folder name.

    The name is the default output folder ``runs/<name>``: a path separator,
    ``.``, ``..`` or a control character would write elsewhere (or fail).
    """
    path = "scene.name"
    name = _str(value, path)
    if "/" in name or "\\" in name:
        raise SceneError(path, f"must not contain a path separator, got {name!r}")
    if name.strip() in (".", ".."):
        raise SceneError(path, f"must not be '.' or '..', got {name!r}")
    if any(ord(c) < 32 or ord(c) == 127 for c in name):
        raise SceneError(path, f"must not contain control characters, got {name!r}")
    if len(name.encode("utf-8")) > MAX_NAME_BYTES:
        # a folder name longer than the file system takes was reported as '--out'
        raise SceneError(
            path,
            f"is {len(name.encode('utf-8'))} bytes long; a folder name takes at most "
            f"{MAX_NAME_BYTES} (UTF-8)",
        )
    return name


MAX_MANNING = 1.0  # s/m^(1/3): beyond any bed's roughness
MAX_NAME_BYTES = 200  # below the 255 bytes of a file name on common file systems


def _parse_extent(value: Any, dim: int) -> tuple[tuple[float, float], ...]:
    path = "terrain.extent"
    rows = _array(value, path)
    if len(rows) != dim:
        raise SceneError(path, f"expected {dim} [lo, hi] pair(s) for dim = {dim}, got {len(rows)}")
    out = []
    for k, row in enumerate(rows):
        lo, hi = _vector(row, 2, f"{path}[{k}]")
        if hi <= lo:
            raise SceneError(f"{path}[{k}]", f"upper bound {hi:g} must be > lower bound {lo:g}")
        out.append((lo, hi))
    return tuple(out)


def _parse_terrain(
    d: Mapping, dim: int, base_dir: Path | None, check_files: bool
) -> tuple[Terrain, Any]:
    """The ``[terrain]`` table, and its terrain object (None for an unchecked DEM)."""
    tt = _table(_required(d, "terrain", ""), "terrain")
    _check_keys(tt, _TERRAIN_KEYS, "terrain")
    has_expr, has_dem = "expr" in tt, "dem" in tt
    if has_expr == has_dem:
        what = "both" if has_expr else "neither"
        raise SceneError("terrain", f"exactly one of 'expr' and 'dem' is required, got {what}")
    if has_expr:
        expr = _expr(_str(tt["expr"], "terrain.expr"), dim, "terrain.expr")
        extent = _parse_extent(_required(tt, "extent", "terrain"), dim)
        terrain = Terrain(extent=extent, expr=expr)
        _check_expr_finite(terrain, dim)
        return terrain, make_terrain(terrain, dim)
    if dim != 2:
        raise SceneError("terrain.dem", "a DEM terrain needs scene.dim = 2")
    dem = _resolve(_str(tt["dem"], "terrain.dem"), base_dir)
    extent = _parse_extent(tt["extent"], dim) if "extent" in tt else None
    if not check_files:
        if extent is None:
            raise SceneError("terrain.extent", "required when DEM files are not checked")
        return Terrain(extent=extent, dem=dem), None
    try:
        bed = make_terrain(Terrain(extent=((0, 1), (0, 1)), dem=dem), dim)
    except TerrainError as exc:
        raise SceneError("terrain.dem", str(exc)) from None
    dem_extent = bed.extent
    if extent is None:
        extent = dem_extent
    elif not _inside(extent, dem_extent):
        raise SceneError(
            "terrain.extent",
            f"{_fmt_extent(extent)} extends beyond the DEM extent {_fmt_extent(dem_extent)}",
        )
    return Terrain(extent=tuple(extent), dem=dem), bed


def _check_expr_finite(terrain: Terrain, dim: int) -> None:
    """Sample the terrain expression over the extent; it must be finite."""
    axes = [np.linspace(a, b, 101 if dim == 1 else 41) for a, b in terrain.extent]
    grids = np.meshgrid(*axes, indexing="ij")
    pos = np.stack([g.ravel() for g in grids], axis=1)
    z = make_terrain(terrain, dim).elevation(pos)
    bad = ~np.isfinite(z)
    if bad.any():
        p = ", ".join(f"{v:.10g}" for v in pos[np.argmax(bad)])
        raise SceneError("terrain.expr", f"expression is not finite at ({p})")


def _inside(inner, outer, tol: float = 1e-9) -> bool:
    return all(
        a >= c - tol * max(1.0, abs(c)) and b <= d + tol * max(1.0, abs(d))
        for (a, b), (c, d) in zip(inner, outer, strict=True)
    )


def _check_bbox(lo, hi, extent, path: str) -> None:
    """Raise if the box [lo, hi] is not entirely inside ``extent``."""
    overlap = all(a < d and b > c for a, b, (c, d) in zip(lo, hi, extent, strict=True))
    box = _fmt_extent(tuple(zip(lo, hi, strict=True)))
    if not overlap:
        raise SceneError(
            path, f"region {box} lies outside the terrain extent {_fmt_extent(extent)}"
        )
    if not _inside(tuple(zip(lo, hi, strict=True)), extent):
        raise SceneError(
            path, f"region {box} extends outside the terrain extent {_fmt_extent(extent)}"
        )


def _parse_region(
    r: Any,
    k: int,
    dim: int,
    extent,
    base_dir: Path | None,
    check_files: bool,
    layer: str = "water",
) -> Region:
    path = f"{layer}.regions[{k}]"
    rt = _table(r, path)
    _check_keys(rt, _REGION_KEYS, path)
    kind = _str(_required(rt, "kind", path), f"{path}.kind")
    if kind not in _REGION_KINDS:
        close = difflib.get_close_matches(kind, _REGION_KINDS, n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise SceneError(
            f"{path}.kind", f"unknown kind '{kind}'{hint} ({', '.join(_REGION_KINDS)})"
        )
    fields: dict[str, Any] = {"kind": kind}
    fields.update(_parse_depth_source(rt, kind, dim, path))
    for key in _REGION_KEYS:
        if key not in ("kind", "depth", "level", "velocity", *_KIND_KEYS[kind]) and key in rt:
            raise SceneError(f"{path}.{key}", f"not used by a region of kind '{kind}'")
    fields.update(_parse_shape(rt, kind, dim, extent, path, base_dir, check_files))
    if "velocity" in rt:
        items = _array(rt["velocity"], f"{path}.velocity")
        if len(items) != dim:
            raise SceneError(
                f"{path}.velocity",
                f"expected {dim} component(s) (one per dimension), got {len(items)}",
            )
        fields["velocity"] = tuple(
            _number_or_expr(v, dim, f"{path}.velocity[{i}]") for i, v in enumerate(items)
        )
    return Region(**fields)


def _parse_depth_source(rt: Mapping, kind: str, dim: int, path: str) -> dict[str, Any]:
    given = [key for key in ("depth", "level", "raster") if key in rt]
    if len(given) != 1:
        what = " and ".join(given) if given else "none"
        raise SceneError(path, f"exactly one of depth, level, raster is required, got {what}")
    if kind == "raster" and given[0] != "raster":
        raise SceneError(f"{path}.raster", "a region of kind 'raster' needs raster = <file>")
    if "depth" in rt:
        depth = _number_or_expr(rt["depth"], dim, f"{path}.depth")
        if isinstance(depth, float) and depth < 0:
            raise SceneError(f"{path}.depth", f"must be >= 0, got {depth:g}")
        return {"depth": depth}
    if "level" in rt:
        return {"level": _float(rt["level"], f"{path}.level")}
    return {}


def _parse_shape(
    rt: Mapping, kind: str, dim: int, extent, path: str, base_dir: Path | None, check_files: bool
) -> dict[str, Any]:
    if kind == "all":
        return {}
    if kind == "box":
        lo = _vector(_required(rt, "lo", path), dim, f"{path}.lo")
        hi = _vector(_required(rt, "hi", path), dim, f"{path}.hi")
        for k, (a, b) in enumerate(zip(lo, hi, strict=True)):
            if b <= a:
                raise SceneError(f"{path}.hi", f"hi[{k}] = {b:g} must be > lo[{k}] = {a:g}")
        _check_bbox(lo, hi, extent, path)
        return {"lo": lo, "hi": hi}
    if kind == "circle":
        center = _vector(_required(rt, "center", path), dim, f"{path}.center")
        radius = _positive(_required(rt, "radius", path), f"{path}.radius")
        _check_bbox([c - radius for c in center], [c + radius for c in center], extent, path)
        return {"center": center, "radius": radius}
    if dim != 2:
        raise SceneError(f"{path}.kind", f"a region of kind '{kind}' needs scene.dim = 2")
    if kind == "polygon":
        return {"vertices": _parse_polygon(rt, extent, path)}
    return {"raster": _parse_raster(rt, path, extent, base_dir, check_files)}


def _parse_polygon(rt: Mapping, extent, path: str) -> tuple[tuple[float, float], ...]:
    vpath = f"{path}.vertices"
    items = _array(_required(rt, "vertices", path), vpath)
    if len(items) < 3:
        raise SceneError(vpath, f"a polygon needs at least 3 vertices, got {len(items)}")
    verts = tuple(_vector(v, 2, f"{vpath}[{i}]") for i, v in enumerate(items))
    arr = np.array(verts)
    # shoelace area: vertices on one line enclose nothing (one such seeded 2 particles,
    # those exactly on its line)
    x, y = arr[:, 0], arr[:, 1]
    area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    size = float(np.ptp(arr, axis=0).max())
    if not area > 1e-12 * size * size:
        raise SceneError(
            vpath,
            "the polygon encloses no area (its vertices on one line, or a figure eight "
            "whose halves cancel)",
        )
    _check_bbox(arr.min(axis=0), arr.max(axis=0), extent, path)
    return verts  # type: ignore[return-value]


def _parse_raster(rt: Mapping, path: str, extent, base_dir: Path | None, check_files: bool) -> str:
    """The depth raster's path; with ``check_files``, the raster is loaded and checked.

    It is checked as the DEM is: at least 2 x 2 cells, no NODATA or NaN cell
    (a dry cell is a depth of 0), and its cell-centre extent must cover the
    terrain extent (the depth is interpolated at every lattice point).
    """
    field = f"{path}.raster"
    raster = _resolve(_str(rt["raster"], field), base_dir)
    if not check_files:
        return raster
    try:
        grid = RasterTerrain.from_esri_ascii(raster)
    except TerrainError as exc:
        raise SceneError(field, str(exc)) from None
    if not _inside(extent, grid.extent):
        raise SceneError(
            field,
            f"{raster}: the raster's extent {_fmt_extent(grid.extent)} does not cover the "
            f"terrain extent {_fmt_extent(extent)}",
        )
    return raster


def _parse_water(
    d: Mapping, dim: int, extent, base_dir: Path | None, check_files: bool
) -> WaterLayer | None:
    if "water" not in d:
        return None
    wt = _table(d["water"], "water")
    _check_keys(wt, _WATER_KEYS, "water")
    spacing = _spacing(_required(wt, "spacing", "water"), extent, "water.spacing")
    kw: dict[str, float] = {}
    if "manning" in wt:
        kw["manning"] = _nonneg(wt["manning"], "water.manning")
        if kw["manning"] > MAX_MANNING:  # 1e308 failed at step 0, not naming the key
            raise SceneError(
                "water.manning",
                f"must be at most {MAX_MANNING:g} s/m^(1/3) (rivers and floodplains take "
                f"0.01-0.2), got {kw['manning']:g}",
            )
    if "density" in wt:
        kw["density"] = _density(wt["density"], "water.density")
    parsed = _parse_regions(wt, "water", dim, extent, base_dir, check_files)
    return WaterLayer(spacing=spacing, regions=parsed, **kw)


def _spacing(value: Any, extent, path: str) -> float:
    """A layer's particle spacing: > 0, at most the extent's shortest side (one lattice
    cell fits), and at most ``seeding.MAX_LATTICE_POINTS`` lattice points."""
    spacing = _positive(value, path)
    for k, (lo, hi) in enumerate(extent):
        if lattice_cells(lo, hi, spacing) < 1:
            raise SceneError(
                path,
                f"{spacing:g} m is larger than the terrain extent's side {k} ({hi - lo:g} m): "
                "no lattice cell fits, the layer would have no particle",
            )
    n = lattice_size(extent, spacing)
    if n > MAX_LATTICE_POINTS:
        raise SceneError(
            path,
            f"{spacing:g} m gives {n:.3g} lattice points over the terrain extent "
            f"{_fmt_extent(extent)}; at most {MAX_LATTICE_POINTS:.0e} per layer are allowed "
            "(every rank seeds the whole lattice, some 100 bytes a point)",
        )
    return spacing


def _parse_regions(
    t: Mapping, layer: str, dim: int, extent, base_dir: Path | None, check_files: bool
) -> tuple[Region, ...]:
    regions = _array(_required(t, "regions", layer), f"{layer}.regions")
    if not regions:
        raise SceneError(f"{layer}.regions", "at least one region is required")
    return tuple(
        _parse_region(r, k, dim, extent, base_dir, check_files, layer)
        for k, r in enumerate(regions)
    )


def _check_layer_seeds(layer, name: str, bed, extent, fed: bool, check_files: bool) -> None:
    """Raise when ``layer``'s regions give it no particle at all and no inflow feeds it,
    or when a region is wet only where earlier regions seed.

    As the seeding does, a lattice point belongs to the first region containing
    it and gets a particle where that region's depth there is > 0 (a level above
    the terrain; a depth expression or raster > 0, not NaN).  A layer with no
    particle is an error unless an ``[[inflow]]`` fills it (an empty channel,
    e.g. the built-in ``inflow-channel``); a region that gives none in a layer
    that has particles from others is accepted where it is dry (a level at or
    below the terrain, a depth <= 0), but refused where earlier regions hold all
    its wet points: a later region does not override an earlier one, and such a
    region was silently ignored.  A level is measured over the
    terrain (not over a soil layer below) and walls are not considered.
    Unchecked raster files (``check_files = False``) leave the layer unchecked.
    """
    if layer is None:
        return
    if not check_files and any(r.raster is not None for r in layer.regions):
        return
    found = []
    seeds = False
    for k, region in enumerate(layer.regions):
        res = check_region(region, bed, extent, layer.spacing, layer.regions[:k])
        seeds = seeds or res.seeds
        if res.inside and res.wet and not res.seeds:
            # a later region does not override an earlier one: first match wins
            raise SceneError(
                f"{name}.regions[{k}]",
                "its wet lattice points all belong to earlier regions (a point belongs "
                "to the first region containing it), so it would seed no particle: "
                "list it before the regions that contain it, or remove it",
            )
        found.append(_no_seed_reason(region, res, layer.spacing))
    if seeds or fed:
        return
    field = f"{name}.regions[0]" if len(found) == 1 else f"{name}.regions"
    why = found[0] if len(found) == 1 else "; ".join(f"[{k}] {w}" for k, w in enumerate(found))
    raise SceneError(
        field,
        f"the {name} layer would have no particle: {why} (a layer needs at least one "
        "lattice point with depth > 0 in its first region containing it, unless an "
        "[[inflow]] feeds it)",
    )


MAX_STEPS = 1e12  # an initial state needing more CFL steps than this to reach t_end is refused
_G = 9.81  # as parsph.physics.water.G, for the wave speed of an initial depth


def _step_limits(num: Numerics, spacing: float, t_end: float) -> tuple[float, float, str]:
    """The largest speed and depth (wave speed sqrt(g h)) whose CFL step alone,
    cfl l_factor spacing / speed, still reaches ``t_end`` within ``MAX_STEPS``, and
    those words for a message."""
    v_max = MAX_STEPS * num.cfl * num.l_factor * spacing / t_end
    words = (
        f"the CFL step alone, numerics.cfl ({num.cfl:g}) x l_factor ({num.l_factor:g}) x "
        f"spacing ({spacing:g} m) / speed, would need more than {MAX_STEPS:.0e} steps to "
        "reach t_end"
    )
    return v_max, v_max * v_max / _G, words


def _check_layer_values(
    layer, name: str, bed, extent, check_files: bool, t_end: float, num: Numerics
) -> None:
    """Raise when a region's initial depth or velocity expression is not finite (NaN,
    +-inf) at a lattice point the seeding gives it (:func:`parsph.seeding.first_non_finite`),
    or so large that it is infinite for the run.

    "So large": a particle with that speed :math:`|u|`, or that wave speed
    :math:`\\sqrt{g h}`, on its own makes the CFL step
    :math:`cfl\\,l_{factor}\\,\\Delta x / speed` so short that the run needs more than
    ``MAX_STEPS`` (1e12) steps to reach ``t_end`` (e.g. ``1/(x - 5.05)`` at the lattice
    point 5.050000000000001: 1.1e15 m/s, a step of 1e-17 s).  The field is the region's
    ``depth`` or ``velocity[d]``; the message gives the lattice point and the value.  A
    NaN fails the run at its first step, a huge value creeps at a step of ~1e-16 s.
    Unchecked raster files (``check_files = False``) leave their regions unchecked.
    """
    if layer is None:
        return
    v_max, h_max, cfl_step = _step_limits(num, layer.spacing, t_end)
    for k, region in enumerate(layer.regions):
        if region.raster is not None and not check_files:
            continue
        bad = first_non_finite(
            region, bed, extent, layer.spacing, layer.regions[:k], max_depth=h_max, max_speed=v_max
        )
        if bad is None:
            continue
        at = ", ".join(f"{c:.10g}" for c in bad.point)
        if bad.key == "terrain":
            raise SceneError(
                "terrain.expr",
                f"the terrain is {bad.value:.6g} at the lattice point ({at}) that "
                f"{name}.regions[{k}] fills to its level: it must be finite wherever a "
                "region seeds (the terrain check samples fewer points)",
            )
        if bad.key == "depth":
            key = "level" if region.level is not None else "depth"
            key = "raster" if region.raster is not None else key
            field, what, limit = f"{name}.regions[{k}].{key}", "initial depth", f"{h_max:.3g} m"
        else:
            field = f"{name}.regions[{k}].velocity[{bad.component}]"
            what, limit = "initial velocity", f"{v_max:.3g} m/s"
        why = (
            "not finite" if not math.isfinite(bad.value) else f"above {limit}, at which {cfl_step}"
        )
        raise SceneError(
            field,
            f"the {what} is {bad.value:.6g} at the lattice point ({at}) of this region, "
            f"{why}: it must be finite at every lattice point the region seeds (the "
            "velocity where the depth is > 0)",
        )


def _series_points(spec) -> list[tuple[float, float]]:
    """A hydrograph's (t, value) knots; a constant as one knot at t = 0."""
    return [(0.0, float(spec))] if np.isscalar(spec) else [(float(t), v) for t, v in spec]


def _check_open_levels(lines, layer, bed, t_end: float, num: Numerics) -> None:
    """Raise when an open line's level stands so far above the terrain along it that
    the depth it imposes makes the CFL step too short for the run, as for an initial
    depth (:func:`_check_layer_values`): a level of 1e10 m over a flat bed crashed in
    the rates (a division by zero inside Numba), no summary written."""
    v_max, h_max, cfl_step = _step_limits(num, layer.spacing, t_end)
    for k, line in enumerate(lines):
        pts = np.asarray(line.points, float)
        if len(pts) > 1:  # the line's points and 16 more along each segment
            f = np.linspace(0.0, 1.0, 18)[:, None, None]
            pts = (pts[:-1] + f * (pts[1:] - pts[:-1])).reshape(-1, pts.shape[1])
        levels = [v for _, v in _series_points(line.level)]
        depth = max(levels) - float(np.min(bed.elevation(pts)))
        if depth > h_max:
            raise SceneError(
                f"open[{k}].level",
                f"{max(levels):.6g} stands {depth:.3g} m above the terrain's lowest point "
                f"on the line, above {h_max:.3g} m, at which {cfl_step}",
            )


def _check_inflow_values(inflows, water, t_end: float, num: Numerics) -> None:
    """Raise when an inflow's hydrograph brings water so deep or so fast that the CFL
    step alone could not reach the run's end, as for an initial depth or speed
    (:func:`_check_layer_values`): a discharge of 1e308 m^2/s failed the run at its
    first step without naming the inflow.

    Checked at the hydrographs' knots: the depth against the depth limit; a discharge
    q, whatever the depth the run gives it, against the speed limit through
    (g q)^(1/3), the least that the larger of the speed q/h and the wave speed
    sqrt(g h) can be; a discharge given with a depth, through q/h where that depth
    lets water in (above ``numerics.depth_floor``).  Between knots both hydrographs
    are linear, so where the depth stays above the floor q/h is monotone and its
    largest value is at a knot; a depth ramping up from the floor under a discharge
    is not bounded by this check (q/h there grows as the depth falls to the floor).
    """
    from .open_boundaries import series_value  # the run's own interpolation

    v_max, h_max, cfl_step = _step_limits(num, water.spacing, t_end)
    for k, inf in enumerate(inflows):
        path = f"inflow[{k}]"
        depth = _series_points(inf.depth) if inf.depth is not None else []
        discharge = _series_points(inf.discharge) if inf.discharge is not None else []
        for i, (_, h) in enumerate(depth):
            if h > h_max:
                at = f"{path}.depth" + (f"[{i}][1]" if not np.isscalar(inf.depth) else "")
                raise SceneError(at, f"{h:.6g} m is above {h_max:.3g} m, at which {cfl_step}")
        for i, (_, q) in enumerate(discharge):
            speed = _G ** (1.0 / 3.0) * q ** (1.0 / 3.0)  # no overflow at 1e308
            if speed > v_max:
                at = f"{path}.discharge" + (f"[{i}][1]" if not np.isscalar(inf.discharge) else "")
                raise SceneError(
                    at,
                    f"{q:.6g} m^2/s brings water at {speed:.3g} m/s or more (the larger of "
                    f"q/h and sqrt(g h) is at least (g q)^(1/3), whatever the depth), above "
                    f"{v_max:.3g} m/s, at which {cfl_step}",
                )
        if not (depth and discharge):
            continue
        for t in sorted({t for t, _ in depth} | {t for t, _ in discharge}):
            h, q = series_value(inf.depth, t), series_value(inf.discharge, t)
            if h > num.depth_floor and q / h > v_max:
                raise SceneError(
                    f"{path}.discharge",
                    f"{q:.6g} m^2/s over the depth {h:.6g} m at t = {t:g} s is "
                    f"{q / h:.3g} m/s, above {v_max:.3g} m/s, at which {cfl_step}",
                )


def _no_seed_reason(region: Region, res, spacing: float) -> str:
    if not res.inside:
        return f"the region holds no lattice point (spacing {spacing:g} m)"
    if res.wet:
        return "its wet lattice points all belong to earlier regions"
    level = " (the level is at or below the terrain)" if region.level is not None else ""
    return f"the depth is <= 0 (or NaN) at every lattice point of the region{level}"


def _parse_rheology(st: Mapping) -> Rheology:
    if "rheology" not in st:
        return Rheology()
    rt = _table(st["rheology"], "soil.rheology")
    known = tuple(f.name for f in dataclasses.fields(Rheology))
    _check_keys(rt, known, "soil.rheology")
    law = _str(rt.get("law", "coulomb"), "soil.rheology.law")
    if law not in RHEOLOGIES:
        close = difflib.get_close_matches(law, RHEOLOGIES, n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise SceneError(
            "soil.rheology.law", f"unknown law '{law}'{hint} ({', '.join(RHEOLOGIES)})"
        )
    kw: dict[str, Any] = {"law": law}
    for key in rt:
        if key in ("law", "bingham"):
            continue
        path = f"soil.rheology.{key}"
        if key == "pore_pressure" and law not in PORE_LAWS:
            # newtonian and bingham do not depend on the normal stress that the pore
            # pressure reduces: a ratio set for them did nothing.  0, the default, is
            # what scene.toml files written before 2026-12-24 hold for them
            if _float(rt[key], path) != 0.0:
                raise SceneError(path, f"not used by the '{law}' rheology")
            continue
        if key not in RHEOLOGY_PARAMS[law] + ("pore_pressure",):
            raise SceneError(path, f"not used by the '{law}' rheology")
        kw[key] = _float(rt[key], path)
    for key in RHEOLOGY_PARAMS[law]:
        if key not in rt and not (law in ("coulomb", "quadratic") and key == "delta"):
            raise SceneError(f"soil.rheology.{key}", f"required by the '{law}' rheology")
    if "bingham" in rt:
        if law != "bingham":
            raise SceneError("soil.rheology.bingham", f"not used by the '{law}' rheology")
        kw["bingham"] = _str(rt["bingham"], "soil.rheology.bingham")
        if kw["bingham"] not in ("exact", "chebyshev"):
            raise SceneError("soil.rheology.bingham", "must be 'exact' or 'chebyshev'")
    rh = Rheology(**kw)
    if not 0.0 <= rh.delta < 90.0:
        raise SceneError("soil.rheology.delta", f"must be in [0, 90) degrees, got {rh.delta:g}")
    if not 0.0 <= rh.pore_pressure < 1.0:
        raise SceneError(
            "soil.rheology.pore_pressure", f"must be in [0, 1), got {rh.pore_pressure:g}"
        )
    for key in ("mu_cf", "mu", "tau_y"):
        if getattr(rh, key) < 0:
            raise SceneError(f"soil.rheology.{key}", f"must be >= 0, got {getattr(rh, key):g}")
    if rh.xi <= 0:
        raise SceneError("soil.rheology.xi", f"must be > 0, got {rh.xi:g}")
    if law == "bingham" and rh.mu <= 0:
        raise SceneError("soil.rheology.mu", "a Bingham viscosity must be > 0")
    return rh


def _parse_soil(
    d: Mapping, dim: int, extent, base_dir: Path | None, check_files: bool
) -> SoilLayer | None:
    if "soil" not in d:
        return None
    st = _table(d["soil"], "soil")
    _check_keys(st, _SOIL_KEYS, "soil")
    kw: dict[str, Any] = {
        "spacing": _spacing(_required(st, "spacing", "soil"), extent, "soil.spacing"),
        "rheology": _parse_rheology(st),
        "regions": _parse_regions(st, "soil", dim, extent, base_dir, check_files),
    }
    if "density" in st:
        kw["density"] = _density(st["density"], "soil.density")
    if "drag" in st:
        kw["drag"] = _nonneg(st["drag"], "soil.drag")
    if "curvature" in st:
        kw["curvature"] = _bool(st["curvature"], "soil.curvature")
    if "follow_bed" in st:
        kw["follow_bed"] = _bool(st["follow_bed"], "soil.follow_bed")
    return SoilLayer(**kw)


def _parse_walls(d: Mapping, dim: int, extent) -> tuple[Wall, ...]:
    walls = []
    for k, w in enumerate(_array(d.get("walls", []), "walls")):
        path = f"walls[{k}]"
        wt = _table(w, path)
        _check_keys(wt, ("points",), path)
        items = _array(_required(wt, "points", path), f"{path}.points")
        if dim == 1 and len(items) != 1:
            raise SceneError(f"{path}.points", f"a 1D wall is one point [[x]], got {len(items)}")
        if dim == 2 and len(items) < 2:
            raise SceneError(
                f"{path}.points", f"a 2D wall needs at least 2 points, got {len(items)}"
            )
        pts = tuple(_vector(p, dim, f"{path}.points[{i}]") for i, p in enumerate(items))
        _check_wall(pts, dim, extent, path)
        walls.append(Wall(points=pts))
    return tuple(walls)


def _check_wall(pts: tuple, dim: int, extent, path: str) -> None:
    """Raise on a 2D wall with a zero-length segment, or a wall that lies entirely
    outside the terrain extent (one touching or crossing it is kept)."""
    if dim == 2:
        for i in range(len(pts) - 1):
            if pts[i] == pts[i + 1]:
                raise SceneError(f"{path}.points[{i + 1}]", "repeats the previous point")
    segments = list(zip(pts[:-1], pts[1:])) if dim == 2 else [(pts[0], pts[0])]
    if not any(_segment_meets_box(a, b, extent) for a, b in segments):
        where = f"at ({pts[0][0]:.10g}) is" if dim == 1 else "lies entirely"
        raise SceneError(
            f"{path}.points", f"the wall {where} outside the terrain extent {_fmt_extent(extent)}"
        )


def _segment_meets_box(a, b, extent, tol: float = 1e-9) -> bool:
    """Whether the segment from ``a`` to ``b`` (a point if equal) meets the box
    ``extent`` (Liang-Barsky clipping; the box widened by ``tol`` relative)."""
    t0, t1 = 0.0, 1.0
    for k, (lo, hi) in enumerate(extent):
        pad = tol * max(1.0, abs(lo), abs(hi))
        lo, hi, d = lo - pad, hi + pad, b[k] - a[k]
        if d == 0.0:
            if not lo <= a[k] <= hi:
                return False
            continue
        ta, tb = (lo - a[k]) / d, (hi - a[k]) / d
        t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
        if t0 > t1:
            return False
    return True


def _parse_line_points(table: Mapping, dim: int, extent, path: str) -> tuple:
    items = _array(_required(table, "points", path), f"{path}.points")
    if dim == 1 and len(items) != 1:
        raise SceneError(f"{path}.points", f"a 1D line is one point [[x]], got {len(items)}")
    if dim == 2 and len(items) < 2:
        raise SceneError(f"{path}.points", f"a 2D line needs at least 2 points, got {len(items)}")
    pts = tuple(_vector(p, dim, f"{path}.points[{i}]") for i, p in enumerate(items))
    for i, p in enumerate(pts):
        if not _inside(tuple((c, c) for c in p), extent):
            raise SceneError(
                f"{path}.points[{i}]",
                f"point ({', '.join(f'{c:.10g}' for c in p)}) is outside the terrain extent "
                f"{_fmt_extent(extent)}",
            )
    if dim == 2:
        for i in range(len(pts) - 1):
            if pts[i] == pts[i + 1]:
                raise SceneError(f"{path}.points[{i + 1}]", "repeats the previous point")
    return pts


def _series(value: Any, path: str, nonneg: bool) -> float | tuple[tuple[float, float], ...]:
    """A number, or a time series [[t0, v0], [t1, v1], ...] with increasing times."""
    check = _nonneg if nonneg else _float
    if not isinstance(value, (list, tuple)):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SceneError(path, f"expected a number or a series [[t, value], ...], got "
                                   f"{_tname(value)}")  # fmt: skip
        return check(value, path)
    rows = _array(value, path)
    if not rows:
        raise SceneError(path, "a time series needs at least one [t, value] pair")
    out = []
    for i, row in enumerate(rows):
        t, v = _vector(row, 2, f"{path}[{i}]")
        check(v, f"{path}[{i}][1]")
        if out and t <= out[-1][0]:
            raise SceneError(f"{path}[{i}][0]", f"times must increase, got {t:g} after "
                                                f"{out[-1][0]:g}")  # fmt: skip
        out.append((t, v))
    return tuple(out)


def _parse_open(d: Mapping, dim: int, extent) -> tuple[OpenLine, ...]:
    lines = []
    for k, item in enumerate(_array(d.get("open", []), "open")):
        path = f"open[{k}]"
        ot = _table(item, path)
        _check_keys(ot, _OPEN_KEYS, path)
        pts = _parse_line_points(ot, dim, extent, path)
        level = _series(_required(ot, "level", path), f"{path}.level", nonneg=False)
        treatment = _str(ot.get("treatment", "absorbing"), f"{path}.treatment")
        if treatment not in _TREATMENTS:
            raise SceneError(
                f"{path}.treatment", f"unknown treatment '{treatment}' ({', '.join(_TREATMENTS)})"
            )
        lines.append(OpenLine(points=pts, level=level, treatment=treatment))
    return tuple(lines)


# ---------------------------------------------------------------------------
# Boundaries together: walls, open lines, inflows
# ---------------------------------------------------------------------------

ON_LINE = 0.5  # two boundary points or lines closer than this many (finest) spacings coincide
TURN_TOL = 1e-9  # sine / cosine tolerance of the corner rules (round-off of unit tangents)


def _segments(pts) -> list[tuple[np.ndarray, np.ndarray]]:
    a = np.asarray(pts, float)
    return [(a[i], a[i + 1]) for i in range(len(a) - 1)]


def _cross(u, v) -> float:
    return float(u[0] * v[1] - u[1] * v[0])


def _lies_along(a0, a1, b0, b1, tol: float) -> bool:
    """Whether segment b runs along segment a over more than ``tol``: the part of b whose
    projection falls on a is longer than ``tol`` and both its ends are within ``tol`` of
    a's line.  Segments meeting end to end, or crossing, do not."""
    la = float(np.hypot(*(a1 - a0)))
    lb = float(np.hypot(*(b1 - b0)))
    t = (a1 - a0) / la
    g0, g1 = float((b0 - a0) @ t), float((b1 - a0) @ t)
    f0, f1 = _cross(t, b0 - a0), _cross(t, b1 - a0)
    if abs(g1 - g0) <= 1e-15 * max(1.0, la):
        lo, hi = (0.0, 1.0) if -tol <= g0 <= la + tol else (1.0, 0.0)
    else:
        u0, u1 = sorted(((0.0 - g0) / (g1 - g0), (la - g0) / (g1 - g0)))
        lo, hi = max(u0, 0.0), min(u1, 1.0)
    if (hi - lo) * lb <= tol:
        return False
    return abs(f0 + lo * (f1 - f0)) <= tol and abs(f0 + hi * (f1 - f0)) <= tol


def _seg_distance(a0, a1, b0, b1) -> float:
    """Distance between two 2D segments (0 where they cross)."""
    da, db = a1 - a0, b1 - b0
    den = _cross(da, db)
    if den != 0.0:
        s = _cross(b0 - a0, db) / den
        u = _cross(b0 - a0, da) / den
        if 0.0 <= s <= 1.0 and 0.0 <= u <= 1.0:
            return 0.0

    def point_seg(p, q0, q1):
        d = q1 - q0
        s = min(max(float((p - q0) @ d) / float(d @ d), 0.0), 1.0)
        return float(np.hypot(*(p - q0 - s * d)))

    return min(point_seg(a0, b0, b1), point_seg(a1, b0, b1), point_seg(b0, a0, a1),
               point_seg(b1, a0, a1))  # fmt: skip


def _near_pairs(a: list, b: list, pad: float):
    """Index pairs (i, j) of segments a[i] = (p0, p1), b[j] whose bounding boxes, widened
    by ``pad``, overlap (the only ones that can touch or run along each other)."""
    if not a or not b:
        return []
    pa = np.array([[np.minimum(p, q), np.maximum(p, q)] for p, q in a])  # (n, 2, 2)
    pb = np.array([[np.minimum(p, q), np.maximum(p, q)] for p, q in b])
    ok = np.all(
        (pa[:, None, 0] <= pb[None, :, 1] + pad) & (pb[None, :, 0] <= pa[:, None, 1] + pad),
        axis=2,
    )
    return list(zip(*(ix.tolist() for ix in np.nonzero(ok)), strict=True))


def _swept_pairs(a: list, b: list, pad: float) -> list[tuple[int, int]]:
    """:func:`_near_pairs`, the same pairs in the same order, by a sweep along the axis
    the boxes spread over most: each box of ``a`` against the boxes of ``b`` whose low
    end lies within its reach there (boxes far longer than most, checked against all).
    Linear in the segments of a long wall where the n x m boxes were quadratic (a
    5000-point wall: 6 s and 200 MB)."""
    if len(a) * len(b) <= 4096:
        return _near_pairs(a, b, pad)
    pa = np.array([[np.minimum(p, q), np.maximum(p, q)] for p, q in a])  # (n, 2, 2)
    pb = np.array([[np.minimum(p, q), np.maximum(p, q)] for p, q in b])
    axis = int(np.argmax(np.ptp(np.concatenate([pa[:, 0], pb[:, 0]]), axis=0)))
    length = pb[:, 1, axis] - pb[:, 0, axis]
    long_ = length > 8.0 * float(np.median(length)) + pad
    reach = float(length[~long_].max(initial=0.0))
    order = np.flatnonzero(~long_)[np.argsort(pb[~long_, 0, axis], kind="stable")]
    lows = pb[order, 0, axis]
    pairs = []
    for i in range(len(pa)):
        lo, hi = pa[i, 0, axis] - pad, pa[i, 1, axis] + pad
        cand = order[np.searchsorted(lows, lo - reach) : np.searchsorted(lows, hi, "right")]
        cand = np.concatenate([cand, np.flatnonzero(long_)])
        ok = np.all((pa[i, 0] <= pb[cand, 1] + pad) & (pb[cand, 0] <= pa[i, 1] + pad), axis=1)
        pairs += [(i, int(j)) for j in np.sort(cand[ok])]
    return pairs


def _fmt_pt(p) -> str:
    return "(" + ", ".join(f"{c:.10g}" for c in p) + ")"


def _check_coincident(items: list[tuple[str, str, tuple]], dim: int, tol: float) -> None:
    """Raise when a boundary item (an open line or an inflow) lies on an earlier one
    (a wall, an open line, an inflow): the same point in 1D, a segment running along
    another's over more than ``tol`` in 2D.  ``items``: (kind, path, points), walls first;
    walls are not compared with each other."""
    for j, (kind_j, path_j, pts_j) in enumerate(items):
        if kind_j == "wall":
            continue
        for kind_i, path_i, pts_i in items[:j]:
            what = {"wall": "a wall", "open": "an open line", "inflow": "an inflow line"}[kind_i]
            if dim == 1:
                if abs(pts_j[0][0] - pts_i[0][0]) < tol:
                    raise SceneError(
                        f"{path_j}.points[0]",
                        f"the point x = {pts_j[0][0]:.10g} lies on {what} ({path_i} at x = "
                        f"{pts_i[0][0]:.10g}; points closer than {ON_LINE:g} spacing = {tol:g} m "
                        "coincide): a boundary point is one of a wall, an open line or an inflow",
                    )
                continue
            sj, si = _segments(pts_j), _segments(pts_i)
            for k, i in _swept_pairs(sj, si, tol):
                (b0, b1), (a0, a1) = sj[k], si[i]
                if _lies_along(a0, a1, b0, b1, tol) or _lies_along(b0, b1, a0, a1, tol):
                    raise SceneError(
                        f"{path_j}.points",
                        f"its segment {k} ({_fmt_pt(b0)} to {_fmt_pt(b1)}) lies on {what} "
                        f"({path_i}, segment {_fmt_pt(a0)} to {_fmt_pt(a1)}; lines closer "
                        f"than {ON_LINE:g} spacing = {tol:g} m coincide): a boundary line is "
                        "one of a wall, an open line or an inflow",
                    )


def _check_walls_coincident(walls, dim: int, tol: float) -> None:
    """Raise when a wall lies on another wall, or on itself, facing the same way: the
    same point in 1D; in 2D a segment running along another in the same direction
    over more than ``tol``.  Each copy added its own images, as a second wall: a lake
    at rest moved at 0.05 m/s beside a wall listed twice, in 1D and 2D.  A wall drawn
    both ways (a thin wall between two basins) faces both ways and is kept."""
    pts = [np.asarray(w.points, float) for w in walls]
    for j in range(len(pts)):
        for i in range(j + 1):
            if dim == 1:
                if i < j and abs(pts[j][0][0] - pts[i][0][0]) < tol:
                    raise SceneError(
                        f"walls[{j}].points[0]",
                        f"the point x = {pts[j][0][0]:.10g} is walls[{i}]'s (x = "
                        f"{pts[i][0][0]:.10g}; points closer than {ON_LINE:g} spacing = "
                        f"{tol:g} m coincide): a wall listed twice acts twice",
                    )
                continue
            sj, si = _segments(pts[j]), _segments(pts[i])
            for k, m in _swept_pairs(sj, si, tol):
                if i == j and m >= k:  # each pair of a wall's own segments once
                    continue
                (b0, b1), (a0, a1) = sj[k], si[m]
                if float((b1 - b0) @ (a1 - a0)) <= 0.0:  # facing the other way
                    continue
                if _lies_along(a0, a1, b0, b1, tol) or _lies_along(b0, b1, a0, a1, tol):
                    where = "its own" if i == j else f"walls[{i}]'s"
                    raise SceneError(
                        f"walls[{j}].points",
                        f"its segment {k} ({_fmt_pt(b0)} to {_fmt_pt(b1)}) runs along "
                        f"{where} segment {m} ({_fmt_pt(a0)} to {_fmt_pt(a1)}) the same way "
                        f"(lines closer than {ON_LINE:g} spacing = {tol:g} m coincide): a "
                        "wall listed twice acts twice; a thin wall is drawn both ways",
                    )


def _check_open_shapes(lines: tuple[OpenLine, ...], tol: float) -> None:
    """Raise on open polylines the open-boundary code does not handle (2D).

    :class:`parsph.open_boundaries.OpenNetwork` treats all open lines as one set of
    segments: a point is outside when it is on the outer side of its nearest segment,
    the exterior wedge of a corner counted where two segments share an end.  This is
    right only for *convex* corners turning by at most 90 deg: beyond 90 deg part of
    the exterior wedge lies on the fluid side of the segment that wins the nearest-point
    tie and is taken as fluid, and at a reflex corner (a right turn) the fluid particles
    nearest the corner get an outward normal.  So, with the OpenNetwork's own joint
    tolerance (1e-9 of the largest coordinate) and ``TURN_TOL`` for the angles:

    * a segment may not run back along another one (lines closer than ``tol``, as
      :func:`_check_coincident`): a turn back, or a repeated line;
    * two segments meet only at a joint, the end of one and the start of the next (of
      the same line, or of another line starting where this one ends; the last point
      of a line on its first makes a closed loop, as the reflection-2d ``curved`` rim):
      no crossing or touching, no two lines starting (or ending) at the same point;
    * every joint turns left (towards the fluid) by at most 90 deg, or goes straight on;
    * each chain of joined lines is convex: every point of it lies on the fluid side of
      (or on) each of its segments' lines; a left-turning line that winds round past
      itself (a spiral) or crosses itself fails this.
    """
    pts = [np.asarray(ln.points, float) for ln in lines]
    scale = 1e-9 * max(1.0, max(float(np.abs(p).max()) for p in pts))
    segs = []  # (line, index in line, a0, a1)
    for k, p in enumerate(pts):
        segs += [(k, i, p[i], p[i + 1]) for i in range(len(p) - 1)]

    def joined(u, v) -> bool:  # u's end is v's start
        return bool(np.abs(u[3] - v[2]).max() <= scale) and (
            u[0] != v[0] or v[1] == u[1] + 1 or (v[1] == 0 and u[1] == len(pts[u[0]]) - 2)
        )

    def name(sg) -> str:
        return f"open[{sg[0]}] segment {sg[1]} ({_fmt_pt(sg[2])} to {_fmt_pt(sg[3])})"

    boxes = [(sg[2], sg[3]) for sg in segs]
    pairs = [(i, j) for j, i in _swept_pairs(boxes, boxes, max(tol, scale)) if i < j]
    # 1. running along each other
    for i, j in pairs:
        a, b = segs[i], segs[j]
        if _lies_along(a[2], a[3], b[2], b[3], tol) or _lies_along(b[2], b[3], a[2], a[3], tol):
            why = "the line turns back on itself" if a[0] == b[0] else "the two lines coincide"
            raise SceneError(
                f"open[{b[0]}].points",
                f"{name(b)} runs along {name(a)} (closer than {ON_LINE:g} spacing = "
                f"{tol:g} m): {why}, with the fluid side of one on the outer side of the "
                "other",
            )
    # 2. contacts other than joints
    for i, j in pairs:
        a, b = segs[i], segs[j]
        if joined(a, b) or joined(b, a):
            continue
        if _seg_distance(a[2], a[3], b[2], b[3]) > scale:
            continue
        starts = np.abs(a[2] - b[2]).max() <= scale
        ends = np.abs(a[3] - b[3]).max() <= scale
        if (starts and a[1] == 0 and b[1] == 0) or (
            ends and a[1] == len(pts[a[0]]) - 2 and b[1] == len(pts[b[0]]) - 2
        ):
            which = "start" if starts else "end"
            raise SceneError(
                f"open[{b[0]}].points",
                f"open[{a[0]}] and open[{b[0]}] both {which} at "
                f"{_fmt_pt(b[2] if starts else b[3])}: where open lines meet, one must "
                "start where the other ends (the fluid is on the left of each; reversed, "
                "their fluid sides disagree)",
            )
        same = " (the line crosses itself)" if a[0] == b[0] else ""
        raise SceneError(
            f"open[{b[0]}].points",
            f"{name(b)} crosses or touches {name(a)}{same} away from a joint: open lines "
            "meet only end to "
            "start (parsph.open_boundaries.OpenNetwork takes the outside of a point from "
            "its nearest segment, which is ambiguous where segments cross)",
        )
    links = [(segs[i], segs[j]) for i, j in pairs if joined(segs[i], segs[j])]
    links += [(segs[j], segs[i]) for i, j in pairs if joined(segs[j], segs[i])]
    # 3. corners
    for a, b in links:
        ta = (a[3] - a[2]) / np.hypot(*(a[3] - a[2]))
        tb = (b[3] - b[2]) / np.hypot(*(b[3] - b[2]))
        cr, dt = _cross(ta, tb), float(ta @ tb)
        deg = math.degrees(math.atan2(cr, dt))
        field = f"open[{a[0]}].points[{a[1] + 1}]" if a[0] == b[0] else f"open[{b[0]}].points[0]"
        if cr < -TURN_TOL:
            p = pts[a[0]]
            closed = len(p) > 2 and bool(np.abs(p[-1] - p[0]).max() <= scale)
            loop = " (a closed loop run clockwise, the fluid outside it)" if closed else ""
            raise SceneError(
                field,
                f"the open boundary turns right by {-deg:.4g} deg at {_fmt_pt(a[3])}, a "
                f"reflex corner{loop}: the open-boundary code handles convex corners "
                "only (at a reflex corner the fluid particles nearest the corner get an "
                "outward normal, parsph.open_boundaries.OpenNetwork); use a wall there "
                "or open lines that do not meet",
            )
        if dt < -TURN_TOL:
            raise SceneError(
                field,
                f"the open boundary turns left by {deg:.4g} deg at {_fmt_pt(a[3])}: the "
                "open-boundary code handles corners turning by at most 90 deg (beyond, "
                "part of the corner's exterior wedge is taken as fluid, "
                "parsph.open_boundaries.OpenNetwork)",
            )
    # 4. convex chains: every point on the fluid side of every segment of its chain
    chain = list(range(len(pts)))  # union of lines joined end to start

    def root(k):
        while chain[k] != k:
            k = chain[k]
        return k

    for a, b in links:
        if a[0] != b[0]:
            chain[root(a[0])] = root(b[0])
    for a in segs:
        t = (a[3] - a[2]) / np.hypot(*(a[3] - a[2]))
        for k, p in enumerate(pts):
            if root(k) != root(a[0]):
                continue
            d = (p[:, 1] - a[2][1]) * t[0] - (p[:, 0] - a[2][0]) * t[1]
            if (d < -scale).any():
                i = int(np.argmin(d))
                raise SceneError(
                    f"open[{k}].points[{i}]",
                    f"the point {_fmt_pt(p[i])} lies {-d[i]:.4g} m beyond the line of {name(a)}, "
                    "on its outer side: the open boundary winds round past itself; a chain of "
                    "open lines must be convex, every point on the fluid side of each of its "
                    "segments",
                )


def _check_inflow_shapes(inflow: tuple[Inflow, ...], tol: float) -> None:
    """Raise on a 2D inflow line that turns back along itself or crosses (or touches)
    itself away from the joint of two consecutive segments (a closed line's last point
    on its first is a joint): each segment lets its rows in along its own normal, so
    where the line crosses itself two segments' rows are made on top of each other."""
    for k, inf in enumerate(inflow):
        p = np.asarray(inf.points, float)
        if len(p) < 3:
            continue
        scale = 1e-9 * max(1.0, float(np.abs(p).max()))
        segs = [(p[i], p[i + 1]) for i in range(len(p) - 1)]
        closed = bool(np.abs(p[-1] - p[0]).max() <= scale)
        for i, j in _swept_pairs(segs, segs, max(tol, scale)):
            if i >= j:
                continue
            (a0, a1), (b0, b1) = segs[i], segs[j]
            joint = j == i + 1 or (closed and i == 0 and j == len(segs) - 1)
            along = _lies_along(a0, a1, b0, b1, tol) or _lies_along(b0, b1, a0, a1, tol)
            if joint and not along:
                continue
            if not along and _seg_distance(a0, a1, b0, b1) > scale:
                continue
            how = "runs back along" if along else "crosses or touches"
            raise SceneError(
                f"inflow[{k}].points",
                f"segment {j} ({_fmt_pt(b0)} to {_fmt_pt(b1)}) {how} segment {i} "
                f"({_fmt_pt(a0)} to {_fmt_pt(a1)}) of the same line: each segment lets "
                "its water in along its own normal, so the two would make particles on "
                "top of each other",
            )


def _check_boundaries(walls, open_lines, inflow, dim: int, spacing: float) -> None:
    """Raise when boundary items contradict each other (see :func:`_check_coincident`
    and :func:`_check_open_shapes`); ``spacing`` is the finest layer spacing."""
    tol = ON_LINE * spacing
    items = [("wall", f"walls[{k}]", w.points) for k, w in enumerate(walls)]
    items += [("open", f"open[{k}]", ln.points) for k, ln in enumerate(open_lines)]
    items += [("inflow", f"inflow[{k}]", f.points) for k, f in enumerate(inflow)]
    _check_walls_coincident(walls, dim, tol)
    _check_coincident(items, dim, tol)
    if dim == 2 and open_lines:
        _check_open_shapes(open_lines, tol)
    if dim == 2 and inflow:
        _check_inflow_shapes(inflow, tol)


def _parse_inflow(d: Mapping, dim: int, extent, has_water: bool) -> tuple[Inflow, ...]:
    flows = []
    for k, item in enumerate(_array(d.get("inflow", []), "inflow")):
        path = f"inflow[{k}]"
        it = _table(item, path)
        _check_keys(it, _INFLOW_KEYS, path)
        if not has_water:
            raise SceneError(path, "an inflow needs a [water] layer (its particle spacing)")
        pts = _parse_line_points(it, dim, extent, path)
        if "discharge" not in it and "depth" not in it:
            raise SceneError(path, "at least one of 'discharge' and 'depth' is required")
        kw = {
            key: _series(it[key], f"{path}.{key}", nonneg=True)
            for key in ("discharge", "depth")
            if key in it
        }
        flows.append(Inflow(points=pts, **kw))
    return tuple(flows)


def _parse_gauges(d: Mapping, dim: int, extent) -> tuple[Gauge, ...]:
    gauges: list[Gauge] = []
    for k, g in enumerate(_array(d.get("gauges", []), "gauges")):
        path = f"gauges[{k}]"
        gt = _table(g, path)
        _check_keys(gt, ("name", "position"), path)
        name = _gauge_name(gt["name"], f"{path}.name") if "name" in gt else f"G{k + 1}"
        if any(other.name == name for other in gauges):
            raise SceneError(f"{path}.name", f"duplicate gauge name '{name}'")
        pos = _vector(_required(gt, "position", path), dim, f"{path}.position")
        if not _inside(tuple((p, p) for p in pos), extent):
            raise SceneError(
                f"{path}.position",
                f"gauge at ({', '.join(f'{p:.10g}' for p in pos)}) is outside the terrain extent "
                f"{_fmt_extent(extent)}",
            )
        gauges.append(Gauge(name=name, position=pos))
    return tuple(gauges)


def _gauge_name(value: Any, path: str) -> str:
    """A gauge name: it heads columns of ``gauges.csv`` (``<name>_eta``, ...), so a
    comma, a double quote or a control character (a newline) would corrupt the header."""
    name = _str(value, path)
    bad = sorted({c for c in name if c in ',"' or not c.isprintable()})
    if bad:
        shown = " ".join(repr(c) for c in bad)
        raise SceneError(
            path,
            f"gauge name {name!r} contains {shown}: names head the columns of gauges.csv "
            "and must not contain commas, double quotes or control characters (newlines)",
        )
    return name


def _parse_dataclass(d: Mapping, key: str, cls: type) -> Any:
    if key not in d:
        return cls()
    table = _table(d[key], key)
    known = tuple(f.name for f in dataclasses.fields(cls))
    _check_keys(table, known, key)
    defaults = cls()
    kw = {}
    for name, value in table.items():
        default = getattr(defaults, name)
        path = f"{key}.{name}"
        if isinstance(default, bool):
            kw[name] = _bool(value, path)
        elif isinstance(default, int):
            kw[name] = _int(value, path)
        else:
            kw[name] = _float(value, path)
    return cls(**kw)


_NUMERICS_RULES = {
    # a kernel support of 2 to 6 seeding spacings: below, lattice neighbours did not
    # see each other (0.3: every particle of a lake slid down its bed, no warning);
    # far above, a kernel spans the scene (1000: one step for the whole run)
    "l_factor": ("in [1, 3]", lambda v: 1.0 <= v <= 3.0),
    "alpha": (">= 0", lambda v: v >= 0),
    "beta": (">= 0", lambda v: v >= 0),
    "soil_relax": (">= 0", lambda v: v >= 0),
    "water_relax": (">= 0", lambda v: v >= 0),
    "water_relax_width": ("> 0", lambda v: v > 0),
    # a cap below one seeding smoothing length stopped every depth from ever falling
    # (dam-break-dry: L1 0.064 against 0.0022)
    "stretch_cap": ("0 (off) or >= 1", lambda v: v == 0 or v >= 1),
    "edge_noise": (">= 0", lambda v: v >= 0),
    "depth_floor": ("> 0", lambda v: v > 0),
    "dt_max": ("> 0", lambda v: v > 0),
}


def _parse_numerics(d: Mapping) -> Numerics:
    num = _parse_dataclass(d, "numerics", Numerics)
    if not 0 < num.cfl <= 1:
        raise SceneError("numerics.cfl", f"must be in (0, 1], got {num.cfl:g}")
    for name, (text, ok) in _NUMERICS_RULES.items():
        if getattr(num, name, None) is not None and not ok(getattr(num, name)):
            raise SceneError(f"numerics.{name}", f"must be {text}, got {getattr(num, name):g}")
    for name in ("soil_relax", "water_relax"):
        # a depth relaxes to its summation depth within a local CFL time / relax, and a
        # step is cfl of that time: relax > 1 / cfl overshoots it within one step (1000
        # made a 0.1 m layer's depth non-positive in its first step)
        if getattr(num, name) * num.cfl > 1.0:
            raise SceneError(
                f"numerics.{name}",
                f"must be <= 1 / numerics.cfl = {1.0 / num.cfl:g} (it relaxes a depth "
                f"within a local CFL time / {name}, and a step is cfl of that time), got "
                f"{getattr(num, name):g}",
            )
    return num


MAX_SNAPSHOTS = 1e5  # more snapshot times than this to t_end is refused (output.every)


def _parse_output(d: Mapping, t_end: float, extent, coarsest: float) -> Output:
    """The ``[output]`` table; ``every`` must be >= 0 and give at most ``MAX_SNAPSHOTS``
    (1e5) snapshot times up to ``t_end``; ``maxima_cell`` >= 0 (0: ``coarsest``, the
    coarsest layer spacing), at most ``MAX_LATTICE_POINTS`` cells over ``extent``.

    Each snapshot time also ends a step there, so ``every = 1e-9`` made a run creep at
    1e-9 s a step and write a file at each (1500 files in 20 s for 1.5e-6 s of a
    0.2 s run).
    """
    out = _parse_dataclass(d, "output", Output)
    if out.every < 0:
        raise SceneError("output.every", f"must be >= 0, got {out.every:g}")
    if out.maxima_cell < 0:
        raise SceneError("output.maxima_cell", f"must be >= 0, got {out.maxima_cell:g}")
    if out.every > 0 and t_end / out.every > MAX_SNAPSHOTS:
        raise SceneError(
            "output.every",
            f"{out.every:g} s gives {t_end / out.every:.3g} snapshots to t_end = {t_end:g} s, "
            f"more than {MAX_SNAPSHOTS:.0e} (each one a file, and a step ends at each); "
            f"use at least {t_end / MAX_SNAPSHOTS:.3g} s, or 0 for the end only",
        )
    if out.maxima:
        cell = out.maxima_cell or coarsest
        cells = math.prod(max(1, math.ceil((b - a) / cell)) for a, b in extent)
        if cells > MAX_LATTICE_POINTS:
            raise SceneError(
                "output.maxima_cell",
                f"cells of {cell:g} m give {cells:.3g} cells over the extent, more than "
                f"{MAX_LATTICE_POINTS:.0e}",
            )
    return out


def _param_value(value: Any, path: str) -> Any:
    if isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, float)):
        return value if isinstance(value, int) else _float(value, path)
    if isinstance(value, (list, tuple)):
        return tuple(_param_scalar(v, f"{path}[{i}]") for i, v in enumerate(value))
    raise SceneError(
        path, f"parameters must be numbers, strings, booleans or arrays, got {_tname(value)}"
    )


def _param_scalar(value: Any, path: str) -> Any:
    if isinstance(value, (list, tuple, Mapping)):
        raise SceneError(path, "parameter arrays must hold numbers, strings or booleans")
    return _param_value(value, path)


def _parse_params(d: Mapping, dim: int) -> dict[str, Any]:
    """The ``[params]`` table: free-form (numbers, strings, booleans or flat arrays of
    them), but ``centre_line``, which the MPI strips read, is checked here, before a
    run: a bad one failed only under ``mpiexec``."""
    table = _table(d.get("params", {}), "params")
    params = {str(k): _param_value(v, f"params.{k}") for k, v in table.items()}
    if "centre_line" in params:
        _check_centre_line(params["centre_line"], dim)
    for key in params:
        # a misspelt centre line would be kept as a free-form note, and the strips
        # would silently run straight
        if key != "centre_line" and (
            key.lower().replace("-", "_")
            in ("centre_line", "center_line", "centreline", "centerline")
            or difflib.get_close_matches(key, ["centre_line"], n=1, cutoff=0.8)
        ):
            raise SceneError(
                f"params.{key}",
                "not a parameter parsph reads; did you mean 'centre_line' (the polyline "
                "the MPI strips follow)?",
            )
    return params


def _check_centre_line(value: Any, dim: int) -> None:
    """``params.centre_line``: a flat x0, y0, x1, y1, ... of at least two points, no two
    consecutive ones equal (a segment of zero length has no direction), in 2D only."""
    path = "params.centre_line"
    if dim != 2:
        raise SceneError(path, "a centre line (x, y points) is for 2D scenes only")
    if not isinstance(value, tuple):
        raise SceneError(
            path, f"expected a flat array x0, y0, x1, y1, ... of numbers, got {_tname(value)}"
        )
    xs = [_float(v, f"{path}[{i}]") for i, v in enumerate(value)]
    if len(xs) < 4 or len(xs) % 2:
        raise SceneError(
            path,
            f"expected an even number (>= 4) of numbers, x0, y0, x1, y1, ... (at least two "
            f"points), got {len(xs)}",
        )
    for i in range(2, len(xs), 2):
        if xs[i - 2 : i] == xs[i : i + 2]:
            raise SceneError(
                path,
                f"points {i // 2 - 1} and {i // 2} coincide at ({xs[i]:.10g}, {xs[i + 1]:.10g})",
            )


# ---------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------


def scene_from_dict(
    d: Mapping[str, Any],
    *,
    overrides: Mapping[str, str] | None = None,
    base_dir: str | Path | None = None,
    source: str = "",
    check_files: bool = True,
) -> Scene:
    """Validate a parsed scene table and build a :class:`Scene`.

    Parameters
    ----------
    d : mapping
        The scene as parsed from TOML (see the module docstring for the layout).
    overrides : mapping of str to str, optional
        ``--set`` pairs, applied before validation (see :func:`parse_overrides`).
    base_dir : str or Path, optional
        Directory relative file paths are relative to; they are stored joined
        to it, as absolute paths.  Default: kept as given (relative to the
        working directory).
    source : str, optional
        Original TOML text, stored in ``Scene.source``.
    check_files : bool, optional
        Load the DEM and depth rasters to check them (default True).

    Returns
    -------
    Scene

    Raises
    ------
    SceneError
        On the first invalid field.
    """
    d = _table(d, "<scene>")
    if overrides:
        d = apply_overrides(d, overrides)
    base = Path(base_dir) if base_dir is not None else None
    _check_keys(d, _TOP_KEYS, "")
    name, dim, t_end = _parse_header(d)
    terrain, bed = _parse_terrain(d, dim, base, check_files)
    water = _parse_water(d, dim, terrain.extent, base, check_files)
    soil = _parse_soil(d, dim, terrain.extent, base, check_files)
    if water is None and soil is None:
        raise SceneError("water", "a scene needs a [water] or a [soil] layer (or both)")
    if water is not None and soil is not None and soil.density <= water.density:
        raise SceneError(
            "soil.density",
            f"must exceed water.density = {water.density:g} kg/m^3, got {soil.density:g}",
        )
    walls = _parse_walls(d, dim, terrain.extent)
    open_lines = _parse_open(d, dim, terrain.extent)
    inflow = _parse_inflow(d, dim, terrain.extent, "water" in d)
    finest = min(layer.spacing for layer in (water, soil) if layer is not None)
    _check_boundaries(walls, open_lines, inflow, dim, finest)
    numerics = _parse_numerics(d).for_dim(dim)
    if t_end / numerics.dt_max > MAX_STEPS:
        # no step is longer than dt_max: a run this long could never end
        raise SceneError(
            "scene.t_end",
            f"{t_end:g} s needs at least t_end / numerics.dt_max = "
            f"{t_end / numerics.dt_max:.3g} steps (dt_max = {numerics.dt_max:g} s), more "
            f"than {MAX_STEPS:.0e}",
        )
    if inflow:
        _check_inflow_values(inflow, water, t_end, numerics)
    if bed is not None:
        for layer, lname in ((water, "water"), (soil, "soil")):
            _check_layer_values(layer, lname, bed, terrain.extent, check_files, t_end, numerics)
        _check_open_levels(open_lines, water or soil, bed, t_end, numerics)
        _check_layer_seeds(water, "water", bed, terrain.extent, bool(inflow), check_files)
        _check_layer_seeds(soil, "soil", bed, terrain.extent, False, check_files)
    return Scene(
        name=name,
        dim=dim,
        t_end=t_end,
        terrain=terrain,
        water=water,
        soil=soil,
        walls=walls,
        open=open_lines,
        inflow=inflow,
        gauges=_parse_gauges(d, dim, terrain.extent),
        numerics=numerics,
        output=_parse_output(
            d, t_end, terrain.extent, max(lay.spacing for lay in (water, soil) if lay is not None)
        ),
        params=_parse_params(d, dim),
        source=source,
    )


def load_scene(
    path_or_text: str | Path,
    *,
    overrides: Mapping[str, str] | None = None,
    base_dir: str | Path | None = None,
) -> Scene:
    """Load and validate a scene from a TOML file or TOML text.

    Parameters
    ----------
    path_or_text : str or Path
        A path (a ``Path``, or a one-line string naming an existing file or
        ending in ``.toml``) or the TOML text itself.
    overrides : mapping of str to str, optional
        ``--set KEY=VALUE`` pairs, e.g. ``{"scene.t_end": "5"}``.
    base_dir : str or Path, optional
        Directory for relative file paths; default the scene file's directory
        (or the working directory for text).

    Returns
    -------
    Scene
        With ``source`` holding the original TOML text (without overrides).

    Raises
    ------
    SceneError
        For unreadable files, TOML syntax errors and invalid fields.
    """
    text, file_dir = _read_source(path_or_text)
    text = text.removeprefix("\ufeff")  # a byte-order mark (Windows editors): not TOML
    if base_dir is None:
        base_dir = file_dir
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError("<toml>", f"invalid TOML: {exc}") from None
    return scene_from_dict(d, overrides=overrides, base_dir=base_dir, source=text)


def _read_source(path_or_text: str | Path) -> tuple[str, Path | None]:
    is_path = isinstance(path_or_text, Path) or (
        "\n" not in path_or_text
        and (path_or_text.endswith(".toml") or Path(path_or_text).is_file())
    )
    if not is_path:
        return str(path_or_text), None
    path = Path(path_or_text)
    try:
        return path.read_text(), path.parent
    except FileNotFoundError:
        raise SceneError("<file>", f"scene file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError("<file>", f"cannot read scene file {path}: {exc}") from None


# ---------------------------------------------------------------------------
# Overrides
# ---------------------------------------------------------------------------

_KEY_PART = re.compile(r"^([A-Za-z0-9_-]+)((?:\[\d+\])*)$")


def parse_set_args(items: list[str]) -> dict[str, str]:
    """Turn ``["KEY=VALUE", ...]`` (from ``--set``) into a dict."""
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise SceneError(item, "expected KEY=VALUE, e.g. scene.t_end=5")
        out[key.strip()] = value.strip()
    return out


def parse_overrides(overrides: Mapping[str, str]) -> dict[str, Any]:
    """Parse override values as TOML values (bare words become strings)."""
    return {key: _parse_value(value) for key, value in overrides.items()}


def _parse_value(text: str) -> Any:
    if not isinstance(text, str):
        return text
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _split_key(key: str) -> list[str | int]:
    steps: list[str | int] = []
    for part in key.split("."):
        m = _KEY_PART.match(part.strip())
        if not m:
            raise SceneError(key, f"malformed override key (part {part!r})")
        steps.append(m.group(1))
        steps.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return steps


def apply_overrides(d: Mapping[str, Any], overrides: Mapping[str, str]) -> dict[str, Any]:
    """Return a deep copy of ``d`` with the ``--set`` overrides applied."""
    out = copy.deepcopy(dict(d))
    for key, value in parse_overrides(overrides).items():
        steps = _split_key(key)
        node: Any = out
        for step, nxt in itertools.pairwise(steps):
            node = _descend(node, step, nxt, key)
        _assign(node, steps[-1], value, key)
    return out


def _descend(node: Any, step: str | int, nxt: str | int, key: str) -> Any:
    if isinstance(step, int):
        if not isinstance(node, list) or step >= len(node):
            raise SceneError(key, f"no array element [{step}] to override")
        return node[step]
    if not isinstance(node, dict):
        raise SceneError(key, f"cannot set '{step}': parent is not a table")
    if step not in node:
        node[step] = {} if isinstance(nxt, str) else []
    return node[step]


def _assign(node: Any, step: str | int, value: Any, key: str) -> None:
    if isinstance(step, int):
        if not isinstance(node, list) or step >= len(node):
            raise SceneError(key, f"no array element [{step}] to override")
        node[step] = value
    elif isinstance(node, dict):
        node[step] = value
    else:
        raise SceneError(key, f"cannot set '{step}': parent is not a table")


# ---------------------------------------------------------------------------
# Writer
# ---------------------------------------------------------------------------


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k, ensure_ascii=False)


def _section(header: str, items: dict[str, Any]) -> list[str]:
    lines = [header]
    lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in items.items() if v is not None]
    return lines + [""]


def scene_to_toml(scene: Scene) -> str:
    """Write a scene as TOML text that :func:`scene_from_dict` reads back equal.

    ``Scene.source`` is not written.
    """
    t = scene.terrain
    parts = _section("[scene]", {"name": scene.name, "dim": scene.dim, "t_end": scene.t_end})
    parts += _section("[terrain]", {"extent": t.extent, "expr": t.expr, "dem": t.dem})
    if scene.water is not None:
        w = scene.water
        parts += _section(
            "[water]", {"spacing": w.spacing, "manning": w.manning, "density": w.density}
        )
        for r in w.regions:
            parts += _section("[[water.regions]]", dataclasses.asdict(r))
    if scene.soil is not None:
        so, rh = scene.soil, scene.soil.rheology
        parts += _section(
            "[soil]",
            {
                "spacing": so.spacing, "density": so.density, "drag": so.drag,
                "curvature": so.curvature,
                "follow_bed": so.follow_bed,
            },
        )  # fmt: skip
        used = ("law", *(("pore_pressure",) if rh.law in PORE_LAWS else ()))
        used += RHEOLOGY_PARAMS[rh.law]
        used += ("bingham",) if rh.law == "bingham" else ()
        parts += _section("[soil.rheology]", {k: getattr(rh, k) for k in used})
        for r in so.regions:
            parts += _section("[[soil.regions]]", dataclasses.asdict(r))
    for wall in scene.walls:
        parts += _section("[[walls]]", {"points": wall.points})
    for line in scene.open:
        parts += _section("[[open]]", dataclasses.asdict(line))
    for flow in scene.inflow:
        parts += _section("[[inflow]]", dataclasses.asdict(flow))
    for g in scene.gauges:
        parts += _section("[[gauges]]", {"name": g.name, "position": g.position})
    parts += _section("[numerics]", dataclasses.asdict(scene.numerics.for_dim(scene.dim)))
    parts += _section("[output]", dataclasses.asdict(scene.output))
    if scene.params:
        parts += _section("[params]", dict(scene.params))
    return "\n".join(parts)
