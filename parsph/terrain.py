"""Terrain elevation Z(x) and its gradient, vectorised over particles.

Two kinds of terrain are provided:

* :class:`AnalyticTerrain` -- a safe expression (see :mod:`parsph.expr`);
* :class:`RasterTerrain` -- an ESRI ASCII grid, bilinearly interpolated
  between cell centres, with the exact gradient of the interpolant.

Both expose ``extent``, ``contains(pos)``, ``elevation(pos)`` and
``gradient(pos)`` with ``pos`` an ``(N, dim)`` float array.
:func:`make_terrain` builds one from a :class:`parsph.scene.Terrain`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .expr import compile_expr
from .scene import Terrain

__all__ = [
    "AnalyticTerrain",
    "EsriGrid",
    "RasterTerrain",
    "TerrainError",
    "make_terrain",
    "read_esri_ascii",
    "write_esri_ascii",
]

Extent = tuple[tuple[float, float], ...]


class TerrainError(ValueError):
    """Invalid terrain input (file, values or query positions)."""


def _as_positions(pos, dim: int) -> np.ndarray:
    """Return ``pos`` as an ``(N, dim)`` float64 array."""
    p = np.asarray(pos, dtype=np.float64)
    if p.ndim == 1 and dim == 1:
        p = p[:, None]
    if p.ndim != 2 or p.shape[1] != dim:
        raise TerrainError(f"positions must have shape (N, {dim}), got {p.shape}")
    return p


def _contains(extent: Extent, p: np.ndarray, tol: float = 0.0) -> np.ndarray:
    inside = np.ones(p.shape[0], dtype=bool)
    for k, (lo, hi) in enumerate(extent):
        inside &= (p[:, k] >= lo - tol) & (p[:, k] <= hi + tol)
    return inside


# ---------------------------------------------------------------------------
# Analytic terrain
# ---------------------------------------------------------------------------


class AnalyticTerrain:
    """Terrain given by an expression in x (1D) or x, y (2D).

    Parameters
    ----------
    expr_text : str
        Expression, e.g. ``"max(0, 0.2 - 0.05*(x-10)**2)"``.
    dim : int
        1 or 2.
    extent : sequence of (lo, hi), optional
        Domain; unbounded when omitted.
    """

    #: The expression is defined everywhere: look-ups past ``extent`` are allowed.
    bounded = False

    def __init__(self, expr_text: str, dim: int, extent: Extent | None = None):
        if dim not in (1, 2):
            raise TerrainError(f"dim must be 1 or 2, got {dim}")
        self.dim = dim
        self.expr = compile_expr(expr_text, ("x",) if dim == 1 else ("x", "y"))
        if extent is None:
            extent = ((-np.inf, np.inf),) * dim
        self.extent: Extent = tuple((float(a), float(b)) for a, b in extent)

    def contains(self, pos: np.ndarray) -> np.ndarray:
        """Boolean array: which positions lie inside ``extent``."""
        return _contains(self.extent, _as_positions(pos, self.dim))

    def _xy(self, pos):
        p = _as_positions(pos, self.dim)
        return p[:, 0], (p[:, 1] if self.dim == 2 else None)

    def elevation(self, pos: np.ndarray) -> np.ndarray:
        """Elevation Z at ``(N, dim)`` positions, shape ``(N,)``."""
        x, y = self._xy(pos)
        return self.expr(x, y)

    def gradient(self, pos: np.ndarray) -> np.ndarray:
        """Gradient of Z at ``(N, dim)`` positions, shape ``(N, dim)``."""
        x, y = self._xy(pos)
        dx, dy = self.expr.gradient(x, y)
        return np.stack([dx, dy][: self.dim], axis=1)


# ---------------------------------------------------------------------------
# ESRI ASCII grids
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class EsriGrid:
    """An ESRI ASCII grid.

    ``values[j, i]`` is the value at cell centre ``(x0 + i*cellsize,
    y0 + j*cellsize)``: row 0 is the *southern* row.  NODATA cells are NaN.
    """

    x0: float
    y0: float
    cellsize: float
    values: np.ndarray
    nodata: float | None = None

    @property
    def extent(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """Extent spanned by the cell centres."""
        ny, nx = self.values.shape
        return (
            (self.x0, self.x0 + (nx - 1) * self.cellsize),
            (self.y0, self.y0 + (ny - 1) * self.cellsize),
        )


_HEADER_KEYS = ("ncols", "nrows", "xllcorner", "xllcenter", "yllcorner", "yllcenter", "cellsize")


def _parse_header(lines: list[str], name: str) -> tuple[dict[str, float], int]:
    """Parse header lines; return the header and the number of header lines."""
    header: dict[str, float] = {}
    n = 0
    for line in lines:
        parts = line.split()
        if not parts:
            n += 1
            continue
        key = parts[0].lower()
        if not key[0].isalpha() or key in ("nan", "inf", "-nan"):
            break
        if key not in _HEADER_KEYS and key != "nodata_value":
            raise TerrainError(f"{name}: malformed header: unknown key '{parts[0]}'")
        if len(parts) != 2:
            raise TerrainError(f"{name}: malformed header line {n + 1}: {line.strip()!r}")
        if key in header:
            raise TerrainError(
                f"{name}: malformed header: duplicate key '{parts[0]}' (line {n + 1})"
            )
        try:
            header[key] = float(parts[1])
        except ValueError:
            raise TerrainError(
                f"{name}: malformed header value for {parts[0]}: {parts[1]!r}"
            ) from None
        n += 1
    return header, n


def _check_header(h: dict[str, float], name: str) -> tuple[int, int, float, float, float]:
    for key in ("ncols", "nrows", "cellsize"):
        if key not in h:
            raise TerrainError(f"{name}: malformed header: missing '{key}'")
    ncols, nrows, cs = h["ncols"], h["nrows"], h["cellsize"]
    if ncols != int(ncols) or nrows != int(nrows) or ncols < 1 or nrows < 1:
        raise TerrainError(f"{name}: malformed header: ncols/nrows must be positive integers")
    if not 0 < cs < math.inf:
        raise TerrainError(f"{name}: malformed header: cellsize must be finite and > 0, got {cs}")
    origin = []
    for axis in ("x", "y"):
        corner, centre = h.get(f"{axis}llcorner"), h.get(f"{axis}llcenter")
        if (corner is None) == (centre is None):
            raise TerrainError(
                f"{name}: malformed header: need exactly one of {axis}llcorner, {axis}llcenter"
            )
        origin.append(centre if centre is not None else corner + 0.5 * cs)
        if not math.isfinite(origin[-1]):
            key = f"{axis}llcenter" if centre is not None else f"{axis}llcorner"
            raise TerrainError(f"{name}: malformed header: {key} must be finite, got {origin[-1]}")
    return int(ncols), int(nrows), cs, origin[0], origin[1]


def read_esri_ascii(path: str | Path, *, allow_nodata: bool = True) -> EsriGrid:
    """Read an ESRI ASCII grid.

    The header gives each key once; the data are ``nrows`` rows of ``ncols``
    values, north row first, each row starting on a new line (a row may wrap over
    several lines; blank lines are skipped).  Anything else raises
    :class:`TerrainError`.

    Parameters
    ----------
    path : str or Path
        File name.
    allow_nodata : bool, optional
        When False, NODATA or NaN cells raise :class:`TerrainError`.

    Returns
    -------
    EsriGrid
        Grid with row 0 the southern row; NODATA cells are NaN.
    """
    path = Path(path)
    name = str(path)
    if path.is_dir():
        raise TerrainError(f"{name}: is a folder, not an ESRI ASCII grid file")
    if path.exists() and not path.is_file():
        raise TerrainError(f"{name}: not a regular file (an ESRI ASCII grid file is needed)")
    if not path.exists():
        raise TerrainError(f"{name}: file not found")
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise TerrainError(f"{name}: cannot read: {exc}") from None
    header, nhead = _parse_header(lines, name)
    ncols, nrows, cs, x0, y0 = _check_header(header, name)
    tokens = " ".join(lines[nhead:]).split()
    if len(tokens) != ncols * nrows:
        raise TerrainError(
            f"{name}: wrong number of values: expected {nrows} x {ncols} = {ncols * nrows}, "
            f"found {len(tokens)}"
        )
    _check_rows(lines, nhead, ncols, nrows, name)
    try:
        values = np.array(tokens, dtype=np.float64).reshape(nrows, ncols)[::-1].copy()
    except ValueError as exc:
        raise TerrainError(f"{name}: non-numeric value: {exc}") from None
    nodata = header.get("nodata_value")
    grid = EsriGrid(x0, y0, cs, values, nodata)
    bad = ~np.isfinite(values)
    if nodata is not None:
        bad |= values == nodata
    if bad.any() and not allow_nodata:
        _raise_bad_cells(grid, bad, name)
    values[bad] = np.nan
    return grid


def _check_rows(lines: list[str], nhead: int, ncols: int, nrows: int, name: str) -> None:
    """Raise unless every data row starts on a new line: a row may be wrapped over
    several lines (as some writers do), but a line holding the end of one row and
    the start of the next means the rows are ragged, and such a grid is misread
    even when the total count fits.  Blank lines are skipped."""
    done = 0  # values before this line
    for k, line in enumerate(lines[nhead:], nhead + 1):
        count = len(line.split())
        inside = (done // ncols + 1) * ncols  # the first row end after ``done``
        if done + count > inside:
            raise TerrainError(
                f"{name}: ragged rows: line {k} holds values {done + 1}-{done + count}, "
                f"across the end of data row {inside // ncols} (ncols = {ncols}; a row "
                "may wrap over lines, but each must start on a new line)"
            )
        done += count
    if done != ncols * nrows:  # pragma: no cover -- the caller counted the values
        raise TerrainError(f"{name}: expected {ncols * nrows} values, found {done}")


def _raise_bad_cells(grid: EsriGrid, bad: np.ndarray, name: str) -> None:
    file_row, i = (int(v) for v in np.argwhere(bad[::-1])[0])  # first in file order
    j = grid.values.shape[0] - 1 - file_row
    x, y = grid.x0 + i * grid.cellsize, grid.y0 + j * grid.cellsize
    raise TerrainError(
        f"{name}: {int(bad.sum())} NODATA/NaN cell(s); the first is at file row {file_row + 1}, "
        f"column {i + 1} (x={x:.10g}, y={y:.10g})"
    )


def write_esri_ascii(
    path: str | Path,
    x0: float,
    y0: float,
    cellsize: float,
    Z2d: np.ndarray,
    nodata: float = -9999,
    fmt: str = "%.17g",
) -> None:
    """Write an ESRI ASCII grid.

    Parameters
    ----------
    path : str or Path
        Output file.
    x0, y0 : float
        Centre of the south-west cell (written as ``xllcenter``/``yllcenter``).
    cellsize : float
        Cell size.
    Z2d : (nrows, ncols) array
        ``Z2d[j, i]`` at ``(x0 + i*cellsize, y0 + j*cellsize)`` (row 0 south);
        NaN is written as ``nodata``.
    nodata : float, optional
        NODATA value.
    fmt : str, optional
        printf-style number format.
    """
    z = np.asarray(Z2d, dtype=np.float64)
    if z.ndim != 2:
        raise TerrainError(f"Z2d must be 2-D, got shape {z.shape}")
    z = np.where(np.isfinite(z), z, nodata)[::-1]
    nrows, ncols = z.shape
    header = (
        f"ncols {ncols}\nnrows {nrows}\nxllcenter {x0!r}\nyllcenter {y0!r}\n"
        f"cellsize {cellsize!r}\nNODATA_value {nodata!r}\n"
    )
    from parsph.io.summary import atomic_path  # (parsph.io imports the terrain's users)

    with atomic_path(Path(path)) as tmp, open(tmp, "w") as fh:  # never a grid cut off
        fh.write(header)
        np.savetxt(fh, z, fmt=fmt)


# ---------------------------------------------------------------------------
# Raster terrain
# ---------------------------------------------------------------------------


class RasterTerrain:
    """Bilinear terrain on a regular grid of cell centres (2D only).

    Parameters
    ----------
    x0, y0 : float
        Centre of the south-west cell.
    cellsize : float
        Grid spacing.
    Z : (ny, nx) array
        Elevations, ``Z[j, i]`` at ``(x0 + i*cellsize, y0 + j*cellsize)``.
    name : str, optional
        Used in error messages (the file name).
    """

    dim = 2
    #: No data past the grid: a look-up outside ``extent`` raises :class:`TerrainError`.
    bounded = True

    def __init__(self, x0: float, y0: float, cellsize: float, Z: np.ndarray, name: str = "raster"):
        Z = np.asarray(Z, dtype=np.float64)
        if Z.ndim != 2 or Z.shape[0] < 2 or Z.shape[1] < 2:
            raise TerrainError(f"{name}: raster needs at least 2 x 2 cells, got shape {Z.shape}")
        if not np.isfinite(Z).all():
            raise TerrainError(f"{name}: {int((~np.isfinite(Z)).sum())} non-finite cell(s)")
        self.x0, self.y0, self.cellsize = float(x0), float(y0), float(cellsize)
        self.Z = Z
        self.name = name
        ny, nx = Z.shape
        self.extent: Extent = (
            (self.x0, self.x0 + (nx - 1) * self.cellsize),
            (self.y0, self.y0 + (ny - 1) * self.cellsize),
        )

    @classmethod
    def from_esri_ascii(cls, path: str | Path) -> RasterTerrain:
        """Load an ESRI ASCII grid; NODATA/NaN cells are an error."""
        g = read_esri_ascii(path, allow_nodata=False)
        return cls(g.x0, g.y0, g.cellsize, g.values, name=str(path))

    def contains(self, pos: np.ndarray) -> np.ndarray:
        """Boolean array: which positions lie inside the grid extent."""
        return _contains(self.extent, _as_positions(pos, 2), self._tol)

    @property
    def _tol(self) -> float:
        return 1e-9 * self.cellsize

    def _cells(self, pos):
        """Cell indices and local coordinates in [0, 1] for each position."""
        p = _as_positions(pos, 2)
        inside = _contains(self.extent, p, self._tol)
        if not inside.all():
            k = int(np.argmin(inside))
            (ax, bx), (ay, by) = self.extent
            raise TerrainError(
                f"{self.name}: point {k} at ({p[k, 0]:.10g}, {p[k, 1]:.10g}) is outside the grid "
                f"extent [{ax:.10g}, {bx:.10g}] x [{ay:.10g}, {by:.10g}] "
                f"({int((~inside).sum())} point(s) outside)"
            )
        ny, nx = self.Z.shape
        u = (p[:, 0] - self.x0) / self.cellsize
        v = (p[:, 1] - self.y0) / self.cellsize
        i = np.clip(np.floor(u).astype(np.intp), 0, nx - 2)
        j = np.clip(np.floor(v).astype(np.intp), 0, ny - 2)
        fx = np.clip(u - i, 0.0, 1.0)
        fy = np.clip(v - j, 0.0, 1.0)
        Z = self.Z
        return Z[j, i], Z[j, i + 1], Z[j + 1, i], Z[j + 1, i + 1], fx, fy

    def elevation(self, pos: np.ndarray) -> np.ndarray:
        """Bilinear elevation at ``(N, 2)`` positions, shape ``(N,)``."""
        z00, z10, z01, z11, fx, fy = self._cells(pos)
        return (z00 * (1 - fx) + z10 * fx) * (1 - fy) + (z01 * (1 - fx) + z11 * fx) * fy

    def gradient(self, pos: np.ndarray) -> np.ndarray:
        """Exact gradient of the bilinear interpolant, shape ``(N, 2)``."""
        z00, z10, z01, z11, fx, fy = self._cells(pos)
        dzdx = ((z10 - z00) * (1 - fy) + (z11 - z01) * fy) / self.cellsize
        dzdy = ((z01 - z00) * (1 - fx) + (z11 - z10) * fx) / self.cellsize
        return np.stack([dzdx, dzdy], axis=1)


def make_terrain(
    terrain: Terrain, dim: int, base_dir: Path | str | None = None
) -> AnalyticTerrain | RasterTerrain:
    """Build the terrain object described by a scene's ``[terrain]``.

    Parameters
    ----------
    terrain : parsph.scene.Terrain
        Terrain description (exactly one of ``expr`` and ``dem``).
    dim : int
        Scene dimension.
    base_dir : Path, optional
        Directory a relative DEM path is relative to (the scene file's).  Scenes
        loaded by :mod:`parsph.scene_io` from a file hold absolute paths already,
        which this leaves unchanged.

    Returns
    -------
    AnalyticTerrain or RasterTerrain
    """
    if (terrain.expr is None) == (terrain.dem is None):
        raise TerrainError("terrain needs exactly one of expr and dem")
    if terrain.expr is not None:
        return AnalyticTerrain(terrain.expr, dim, terrain.extent)
    if dim != 2:
        raise TerrainError("a DEM terrain needs dim = 2")
    path = Path(terrain.dem)
    if base_dir is not None and not path.is_absolute():
        path = Path(base_dir) / path
    return RasterTerrain.from_esri_ascii(path)
