"""Tests for analytic and raster terrain."""

import numpy as np
import pytest

from parsph.expr import ExprError
from parsph.scene import Terrain
from parsph.terrain import (
    AnalyticTerrain,
    RasterTerrain,
    TerrainError,
    make_terrain,
    read_esri_ascii,
    write_esri_ascii,
)


def _plane_grid(nx=6, ny=4, x0=1.0, y0=2.0, cs=0.5):
    xs = x0 + cs * np.arange(nx)
    ys = y0 + cs * np.arange(ny)
    X, Y = np.meshgrid(xs, ys)  # Z[j, i] at (xs[i], ys[j])
    return x0, y0, cs, 2 * X - 3 * Y + 1


def _write(tmp_path, text, name="g.asc"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_analytic_1d():
    t = AnalyticTerrain("max(0, 0.2 - 0.05*(x-10)**2)", 1, ((0.0, 25.0),))
    pos = np.array([[9.0], [10.0], [30.0]])
    np.testing.assert_allclose(t.elevation(pos), [0.15, 0.2, 0.0])
    np.testing.assert_allclose(t.gradient(pos), [[0.1], [0.0], [0.0]])
    assert t.gradient(pos).shape == (3, 1)
    np.testing.assert_array_equal(t.contains(pos), [True, True, False])
    assert t.extent == ((0.0, 25.0),)


def test_analytic_2d_gradient():
    t = AnalyticTerrain("0.1*x**2 - sin(y)", 2)
    pos = np.array([[1.0, 0.5], [-2.0, 3.0]])
    np.testing.assert_allclose(t.elevation(pos), 0.1 * pos[:, 0] ** 2 - np.sin(pos[:, 1]))
    g = t.gradient(pos)
    np.testing.assert_allclose(g, np.stack([0.2 * pos[:, 0], -np.cos(pos[:, 1])], axis=1))
    assert t.contains(pos).all()


def test_analytic_bad_expression():
    with pytest.raises(ExprError, match="'y'"):
        AnalyticTerrain("x + y", 1)
    with pytest.raises(TerrainError, match="shape"):
        AnalyticTerrain("x", 2).elevation(np.zeros((3, 3)))


def test_bilinear_exact_on_plane(tmp_path):
    x0, y0, cs, Z = _plane_grid()
    path = tmp_path / "plane.asc"
    write_esri_ascii(path, x0, y0, cs, Z)
    t = RasterTerrain.from_esri_ascii(path)
    assert t.extent == ((1.0, 3.5), (2.0, 3.5))
    rng = np.random.default_rng(1)
    pos = np.column_stack([rng.uniform(1.0, 3.5, 200), rng.uniform(2.0, 3.5, 200)])
    pos = np.vstack([pos, [[1.0, 2.0], [3.5, 3.5], [1.5, 2.5]]])  # corners and a node
    np.testing.assert_allclose(t.elevation(pos), 2 * pos[:, 0] - 3 * pos[:, 1] + 1, atol=1e-12)
    np.testing.assert_allclose(t.gradient(pos), np.tile([2.0, -3.0], (len(pos), 1)), atol=1e-12)


def test_bilinear_gradient_matches_fd():
    Z = np.array([[0.0, 1.0, 4.0], [2.0, 0.5, 3.0], [1.0, 1.0, 0.0]])
    t = RasterTerrain(0.0, 0.0, 1.0, Z)
    pos = np.array([[0.3, 0.6], [1.7, 0.2], [1.2, 1.9]])
    h = 1e-6
    g = t.gradient(pos)
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        fd = (t.elevation(pos + e) - t.elevation(pos - e)) / (2 * h)
        np.testing.assert_allclose(g[:, k], fd, atol=1e-6)
    # value at a cell centre (node) and bilinear mean in a cell centre
    np.testing.assert_allclose(t.elevation(np.array([[1.0, 1.0], [0.5, 0.5]])), [0.5, 0.875])


def test_esri_corner_header_and_orientation(tmp_path):
    text = "ncols 2\nnrows 3\nxllcorner 0\nyllcorner 10\ncellsize 2\n1 2\n3 4\n5 6\n"
    p = _write(tmp_path, text)
    g = read_esri_ascii(p)
    assert (g.x0, g.y0, g.cellsize) == (1.0, 11.0, 2.0)
    np.testing.assert_array_equal(g.values, [[5, 6], [3, 4], [1, 2]])  # row 0 south
    t = RasterTerrain.from_esri_ascii(p)
    assert t.extent == ((1.0, 3.0), (11.0, 15.0))
    np.testing.assert_allclose(t.elevation(np.array([[1.0, 15.0], [3.0, 11.0]])), [1.0, 6.0])
    assert t.contains(np.array([[2.0, 12.0], [0.5, 12.0]])).tolist() == [True, False]


def test_write_read_roundtrip(tmp_path):
    Z = np.array([[1.25, np.nan], [3.0, -4.5]])
    p = tmp_path / "max.asc"
    write_esri_ascii(p, 0.5, -1.0, 0.25, Z, nodata=-9999)
    assert "NODATA_value -9999" in p.read_text()
    g = read_esri_ascii(p)
    assert (g.x0, g.y0, g.cellsize, g.nodata) == (0.5, -1.0, 0.25, -9999)
    np.testing.assert_array_equal(g.values, Z)


def test_missing_file(tmp_path):
    with pytest.raises(TerrainError, match="nope.asc: file not found"):
        RasterTerrain.from_esri_ascii(tmp_path / "nope.asc")


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("ncols 2\nnrows 2\nxllcorner 0\ncellsize 1\n1 2\n3 4\n", "yllcorner"),
        ("ncols 2\nnrows 2\nxllcorner 0\nxllcenter 0\nyllcorner 0\ncellsize 1\n1 2 3 4", "exactly"),
        ("ncols two\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2\n3 4\n", "ncols"),
        ("ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize -1\n1 2\n3 4\n", "cellsize"),
        ("ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\nfoo 1\n1 2\n3 4\n", "foo"),
        ("ncols 2\nnrows 2\nxllcorner 0 1\nyllcorner 0\ncellsize 1\n1 2\n3 4\n", "header line"),
        ("nrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2\n3 4\n", "ncols"),
    ],
)
def test_malformed_header(tmp_path, text, match):
    p = _write(tmp_path, text, "bad.asc")
    with pytest.raises(TerrainError, match=match) as info:
        RasterTerrain.from_esri_ascii(p)
    assert "bad.asc" in str(info.value)
    assert "malformed header" in str(info.value)


def test_wrong_number_of_values(tmp_path):
    p = _write(tmp_path, "ncols 3\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2 3\n4 5\n")
    with pytest.raises(
        TerrainError, match=r"g.asc: wrong number of values: expected .* 6, found 5"
    ):
        RasterTerrain.from_esri_ascii(p)


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ("1 2 3\n4 5 6 7 8 9 10\n" + "0 0 0 0 0\n" * 2, r"line 7 holds values 4-10, .* row 1 "),
        ("1 2 3 4 5 6 7 8 9 10\n11 12 13 14 15 16 17 18 19 20\n", r"line 6 holds values 1-10"),
        ("1 2 3 4 5\n\n6 7 8 9 10\n11 12 13 14 15 16 17 18 19 20\n", r"line 9 holds .* row 3 "),
    ],
)
def test_ragged_rows_are_rejected_even_when_the_count_fits(tmp_path, data, match):
    p = _write(tmp_path, "ncols 5\nnrows 4\nxllcorner 0\nyllcorner 0\ncellsize 1\n" + data)
    with pytest.raises(TerrainError, match=match) as e:
        read_esri_ascii(p)
    assert "g.asc: ragged rows" in str(e.value) and "ncols = 5" in str(e.value)


def test_a_row_may_wrap_over_lines(tmp_path):
    """Some writers wrap long rows: each row starts on a new line, read in order."""
    p = _write(tmp_path, "ncols 3\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2\n3\n4\n5 6\n")
    assert read_esri_ascii(p).values.tolist() == [[4.0, 5.0, 6.0], [1.0, 2.0, 3.0]]


def test_blank_lines_between_rows_are_skipped(tmp_path):
    p = _write(tmp_path, "ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n\n1 2\n\n3 4\n\n")
    assert read_esri_ascii(p).values.tolist() == [[3.0, 4.0], [1.0, 2.0]]


@pytest.mark.parametrize("dup", ["cellsize 2", "CELLSIZE 1", "ncols 2", "NODATA_value -1"])
def test_duplicate_header_keys_are_rejected(tmp_path, dup):
    head = "ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\nNODATA_value -9999\n"
    p = _write(tmp_path, head + dup + "\n1 2\n3 4\n")
    with pytest.raises(TerrainError, match="malformed header: duplicate key") as e:
        read_esri_ascii(p)
    assert f"'{dup.split()[0]}' (line 7)" in str(e.value)


def test_non_numeric_value(tmp_path):
    p = _write(tmp_path, "ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2\n3 x\n")
    with pytest.raises(TerrainError, match="non-numeric"):
        RasterTerrain.from_esri_ascii(p)


def test_nodata_cells(tmp_path):
    text = (
        "ncols 3\nnrows 3\nxllcenter 0\nyllcenter 0\ncellsize 1\nNODATA_value -9999\n"
        "1 2 3\n4 -9999 6\n7 8 -9999\n"
    )
    p = _write(tmp_path, text)
    with pytest.raises(
        TerrainError, match=r"2 NODATA/NaN cell\(s\); the first is at file row 2"
    ) as e:
        RasterTerrain.from_esri_ascii(p)
    assert "column 2 (x=1, y=1)" in str(e.value) and "g.asc" in str(e.value)
    g = read_esri_ascii(p)  # allowed when reading data rasters
    assert np.isnan(g.values).sum() == 2


def test_nan_cells(tmp_path):
    p = _write(tmp_path, "ncols 2\nnrows 2\nxllcenter 0\nyllcenter 0\ncellsize 1\nnan 2\n3 4\n")
    with pytest.raises(TerrainError, match=r"1 NODATA/NaN cell\(s\).*row 1, column 1"):
        RasterTerrain.from_esri_ascii(p)


def test_query_outside_extent():
    _, _, _, Z = _plane_grid()
    t = RasterTerrain(1.0, 2.0, 0.5, Z, name="dem.asc")
    pos = np.array([[1.5, 2.5], [0.9, 2.5], [5.0, 5.0]])
    with pytest.raises(TerrainError, match=r"dem.asc: point 1 at \(0.9, 2.5\) is outside") as e:
        t.elevation(pos)
    assert "2 point(s) outside" in str(e.value)
    with pytest.raises(TerrainError, match="outside"):
        t.gradient(pos)


def test_raster_too_small():
    with pytest.raises(TerrainError, match="2 x 2"):
        RasterTerrain(0, 0, 1, np.ones((1, 5)))


def test_make_terrain(tmp_path):
    t = make_terrain(Terrain(extent=((0.0, 1.0),), expr="2*x"), 1)
    assert isinstance(t, AnalyticTerrain)
    np.testing.assert_allclose(t.elevation(np.array([[0.25]])), [0.5])
    x0, y0, cs, Z = _plane_grid()
    write_esri_ascii(tmp_path / "dem.asc", x0, y0, cs, Z)
    r = make_terrain(Terrain(extent=((1.0, 3.0), (2.0, 3.0)), dem="dem.asc"), 2, tmp_path)
    assert isinstance(r, RasterTerrain)
    np.testing.assert_allclose(r.elevation(np.array([[2.0, 3.0]])), [2 * 2 - 3 * 3 + 1])
    with pytest.raises(TerrainError, match="dim = 2"):
        make_terrain(Terrain(extent=((0.0, 1.0),), dem="dem.asc"), 1, tmp_path)
