"""Matplotlib figures (Agg backend, imported lazily)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from parsph.io.summary import atomic_path

LAYER_COLORS = {"water": "tab:blue", "soil": "saddlebrown"}


def _pyplot() -> Any:
    """Import ``matplotlib.pyplot`` with the Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    """Save ``fig`` to ``path`` (creating the parent dir) and close it."""
    plt = _pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=120, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path


def _title(title: str, t: float | None) -> str:
    """Combine a title with an optional time stamp."""
    if t is None:
        return title
    stamp = f"t = {t:.4g} s"
    return f"{title} ({stamp})" if title else stamp


def plot_profile_1d(
    path: Path,
    *,
    x_terrain: np.ndarray,
    z_terrain: np.ndarray,
    layers: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
    exact: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
    title: str = "",
    t: float | None = None,
) -> Path:
    """Plot a 1D vertical profile: terrain, layer bands and exact solutions.

    Parameters
    ----------
    path : Path
        Output image file.
    x_terrain, z_terrain : numpy.ndarray
        Terrain profile (filled grey below).
    layers : dict[str, tuple]
        Layer name -> ``(x, bottom, top)``; each drawn as a filled band (water blue,
        soil brown). Points are sorted by x.
    exact : dict[str, tuple], optional
        Label -> ``(x, y)`` reference curves, drawn as dashed black lines.
    title : str, optional
        Figure title.
    t : float, optional
        Time appended to the title.

    Returns
    -------
    Path
        The written path.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4))
    xt = np.asarray(x_terrain, dtype=float)
    zt = np.asarray(z_terrain, dtype=float)
    tops = [np.asarray(top, dtype=float) for _, _, top in layers.values()]
    # a layer that has left the scene (all its water through an open end) has no top
    highest = [np.nanmax(a) for a in tops if a.size]
    zmin, zmax = float(np.min(zt)), float(np.max([zt.max(), *highest]))
    base = zmin - 0.05 * max(zmax - zmin, 1e-12)
    ax.fill_between(xt, base, zt, color="0.7", label="terrain", zorder=1)
    ax.plot(xt, zt, color="0.3", lw=0.8, zorder=2)
    for i, (name, (x, bottom, top)) in enumerate(layers.items()):
        order = np.argsort(np.asarray(x))
        color = LAYER_COLORS.get(name, f"C{i + 2}")
        ax.fill_between(
            np.asarray(x)[order],
            np.asarray(bottom)[order],
            np.asarray(top)[order],
            color=color,
            alpha=0.6,
            label=name,
            zorder=3,
        )
    for label, (x, y) in (exact or {}).items():
        ax.plot(x, y, "k--", lw=1.2, label=label, zorder=4)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("elevation z [m]")
    ax.set_title(_title(title, t))
    ax.legend(loc="best", fontsize="small")
    return _save(fig, path)


def plot_map_2d(
    path: Path,
    *,
    x: np.ndarray,
    y: np.ndarray,
    values: np.ndarray,
    label: str,
    title: str = "",
    terrain: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    tripcolor: bool = False,
) -> Path:
    """Plot a 2D map of particle values.

    Parameters
    ----------
    path : Path
        Output image file.
    x, y : numpy.ndarray
        Particle coordinates [m].
    values : numpy.ndarray
        Values used for the colour.
    label : str
        Colorbar label (include units).
    title : str, optional
        Figure title.
    terrain : tuple, optional
        ``(xt, yt, zt)`` terrain points drawn as grey contour lines.
    tripcolor : bool, optional
        Use a Delaunay ``tripcolor`` instead of a scatter plot (needs >= 3 points).

    Returns
    -------
    Path
        The written path.
    """
    plt = _pyplot()
    x, y, values = (np.asarray(a, dtype=float) for a in (x, y, values))
    xt = yt = zt = None
    if terrain is not None:
        xt, yt, zt = (np.ravel(np.asarray(a, dtype=float)) for a in terrain)
    # the figure follows the plotted region's shape (a long river reach is wide and low)
    xs = np.concatenate([x, xt]) if xt is not None else x
    ys = np.concatenate([y, yt]) if yt is not None else y
    aspect = 1.0
    if xs.size and np.ptp(xs) > 0:
        aspect = float(np.clip(np.ptp(ys) / np.ptp(xs), 0.2, 2.0))
    fig, ax = plt.subplots(figsize=(8.0, max(3.0, 6.5 * aspect + 1.0)))
    if xt is not None and xt.size >= 3:
        ax.tricontour(xt, yt, zt, levels=10, colors="0.5", linewidths=0.6)
    if tripcolor and x.size >= 3:
        art = ax.tripcolor(x, y, values, shading="gouraud", cmap="viridis")
    else:
        art = ax.scatter(x, y, c=values, s=4, cmap="viridis")
    fig.colorbar(art, ax=ax, label=label, shrink=min(1.0, 0.5 + aspect / 2))
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    return _save(fig, path)


def plot_gauges(path: Path, t: np.ndarray, series: dict[str, np.ndarray], ylabel: str) -> Path:
    """Plot gauge time series.

    Parameters
    ----------
    path : Path
        Output image file.
    t : numpy.ndarray
        Times [s].
    series : dict[str, numpy.ndarray]
        Label -> values (same length as ``t``; NaN gaps allowed).
    ylabel : str
        y-axis label (include units).

    Returns
    -------
    Path
        The written path.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4))
    for label, values in series.items():
        ax.plot(t, values, label=label)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    if series:
        ax.legend(loc="best", fontsize="small")
    ax.grid(True, alpha=0.3)
    return _save(fig, path)


def plot_error_vs_runtime(path: Path, rows: list[dict]) -> Path:
    """Log-log plot of error against wall time, one line per scene.

    Parameters
    ----------
    path : Path
        Output image file.
    rows : list[dict]
        Each with keys ``scene``, ``wall_s`` and ``error``, and optionally ``metric``
        (named in the legend: the errors of different scenes are different
        quantities, relative errors beside a speed in m/s). Rows with non-positive or
        non-finite values are skipped.

    Returns
    -------
    Path
        The written path.
    """
    plt = _pyplot()
    groups: dict[str, list[tuple[float, float]]] = {}
    metric: dict[str, str] = {}
    for row in rows:
        w, e = float(row["wall_s"]), float(row["error"])
        if np.isfinite(w) and np.isfinite(e) and w > 0 and e > 0:
            groups.setdefault(str(row["scene"]), []).append((w, e))
            if row.get("metric"):
                metric[str(row["scene"])] = str(row["metric"])
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for scene, pts in groups.items():
        w, e = np.array(sorted(pts)).T
        label = f"{scene}: {metric[scene]}" if scene in metric else scene
        unit = " [m/s]" if metric.get(scene) == "max_speed" else ""
        ax.loglog(w, e, "o-", label=label + unit)
    ax.set_xlabel("wall time [s]")
    ax.set_ylabel("error (the legend's metric; relative unless a unit is given)")
    if groups:
        ax.legend(loc="best", fontsize="small")
    ax.grid(True, which="both", alpha=0.3)
    return _save(fig, path)
