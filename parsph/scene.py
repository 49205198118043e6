"""Scene description: what a run needs and nothing more.

A scene is a validated, immutable description of one simulation: terrain,
layers with their initial regions, walls, gauges, end time, numerics and
outputs.  It is built either from a TOML file (:func:`load_scene`) or by a
built-in scene's :meth:`~parsph.scenes.BuiltinScene.scene_dict` (see
:mod:`parsph.scenes`), which goes through the same validation.

The solver assembles only what the scene names: a water-only scene has no
soil layer, a closed basin has no open boundary.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any


class SceneError(ValueError):
    """Invalid scene input.  ``field`` names the offending key (dotted path), or a
    command-line option (``--out``), or the scene file itself (``SCENE``, ``<file>``,
    ``<toml>``: the message then names it)."""

    def __init__(self, field: str, problem: str):
        self.field = field
        self.problem = problem
        if field.startswith("--"):
            where = f"option '{field}': "
        elif field in ("SCENE", "<file>", "<toml>"):
            where = ""
        elif field == "checkpoint":
            where = "checkpoint: "
        else:
            where = f"scene field '{field}': "
        super().__init__(where + problem)


@dataclass(frozen=True)
class Terrain:
    """Terrain elevation Z(x).

    Exactly one of ``expr`` (a safe expression in x, y) and ``dem`` (path to
    an ESRI ASCII grid) is given.  ``extent`` is ((x0, x1),) in 1D or
    ((x0, x1), (y0, y1)) in 2D: the computational domain.
    """

    extent: tuple[tuple[float, float], ...]
    expr: str | None = None
    dem: str | None = None


@dataclass(frozen=True)
class Region:
    """An initial region of a layer.

    kind: "box" (lo, hi), "polygon" (vertices), "circle" (center, radius),
    "all" (the whole extent), "raster" (depth raster file, ESRI ASCII).
    The depth inside is given by exactly one of ``depth`` (constant or an
    expression in x, y), ``level`` (fill to a free-surface level over the
    terrain: depth = max(level - Z, 0)) or the raster.
    ``velocity`` holds one constant or expression per dimension.
    """

    kind: str
    lo: tuple[float, ...] | None = None
    hi: tuple[float, ...] | None = None
    vertices: tuple[tuple[float, float], ...] | None = None
    center: tuple[float, ...] | None = None
    radius: float | None = None
    raster: str | None = None
    depth: float | str | None = None
    level: float | None = None
    velocity: tuple[float | str, ...] | None = None


@dataclass(frozen=True)
class WaterLayer:
    """The water layer: particle spacing, initial regions, bed friction."""

    spacing: float
    regions: tuple[Region, ...]
    density: float = 1000.0
    manning: float = 0.0


RHEOLOGIES = ("coulomb", "quadratic", "voellmy", "newtonian", "bingham")
RHEOLOGY_PARAMS = {
    "coulomb": ("delta",),
    "quadratic": ("delta", "mu_cf"),
    "voellmy": ("mu", "xi"),
    "newtonian": ("mu",),
    "bingham": ("tau_y", "mu"),
}
#: The laws whose stress is frictional (proportional to the effective normal stress),
#: which ``pore_pressure`` reduces; newtonian and bingham do not use it.
PORE_LAWS = ("coulomb", "quadratic", "voellmy")


@dataclass(frozen=True)
class Rheology:
    """Basal rheology of the soil layer (README, "Rheologies").

    ``law`` is one of :data:`RHEOLOGIES`; the parameters it uses are listed in
    :data:`RHEOLOGY_PARAMS` (angles in degrees, stresses in Pa, viscosities in
    Pa s, ``mu_cf`` in Pa s^2, ``xi`` in m/s^2).  ``mu`` is the Voellmy
    friction coefficient for ``voellmy`` and the dynamic viscosity for
    ``newtonian`` and ``bingham``.  ``pore_pressure`` is the ratio lambda that
    reduces the effective normal stress by (1 - lambda).  ``bingham`` selects
    the exact cubic root ("exact") or Pastor's Chebyshev quadratic ("chebyshev").
    """

    law: str = "coulomb"
    delta: float = 30.0
    pore_pressure: float = 0.0
    mu_cf: float = 0.0
    mu: float = 0.0
    xi: float = 500.0
    tau_y: float = 0.0
    bingham: str = "exact"


@dataclass(frozen=True)
class SoilLayer:
    """The fluidised-soil layer: spacing, initial regions, density, rheology.

    ``drag`` is the interfacial drag coefficient m_f (1/m) between
    soil and water; 0 (the default, as in the seed) switches it off.
    ``curvature`` (default off) lets the bed's curvature push on the soil: the
    bed carries gravity :math:`g + v^T H v` in the momentum and the basal
    friction (:func:`parsph.physics.soil.effective_gravity`) on a bed averaged
    over one smoothing length.  ``follow_bed`` (default off; ignored with
    ``curvature``) turns a particle's velocity onto the bed where the slope
    under it changes (:func:`parsph.physics.soil.follow_bed`); with neither, a
    particle keeps its horizontal velocity, which gains energy where the bed
    steepens (README, "Curved beds").
    """

    spacing: float
    regions: tuple[Region, ...]
    density: float = 2000.0
    rheology: Rheology = field(default_factory=Rheology)
    drag: float = 0.0
    curvature: bool = False
    follow_bed: bool = False


@dataclass(frozen=True)
class Wall:
    """A reflective wall: a polyline in 2D, a point (x,) in 1D."""

    points: tuple[tuple[float, ...], ...]


@dataclass(frozen=True)
class OpenLine:
    """An open (absorbing) boundary: a point (x,) in 1D or a polyline in 2D.

    The fluid side is as for walls (1D: towards the middle of the extent; 2D:
    left of each segment's direction).  ``level`` is the still-water
    free-surface elevation outside (h_inf = level - Z on the line): a number
    or a time series ((t0, level0), (t1, level1), ...), linear in between.
    ``treatment``: "absorbing" (Riemann invariants) or "outflow" (star state kept).
    """

    points: tuple[tuple[float, ...], ...]
    level: float | tuple[tuple[float, float], ...]
    treatment: str = "absorbing"


@dataclass(frozen=True)
class Inflow:
    """A prescribed inflow on a line (point in 1D, polyline in 2D, fluid side as for walls).

    ``discharge`` per unit width (m^2/s) and/or ``depth`` (m): each a number or
    a time series ((t0, v0), (t1, v1), ...); at least one is given.
    """

    points: tuple[tuple[float, ...], ...]
    discharge: float | tuple[tuple[float, float], ...] | None = None
    depth: float | tuple[tuple[float, float], ...] | None = None


@dataclass(frozen=True)
class Gauge:
    """A point where the free surface and velocity are recorded over time."""

    name: str
    position: tuple[float, ...]


@dataclass(frozen=True)
class Numerics:
    """Numerical parameters (defaults documented in the README)."""

    cfl: float = 0.25
    l_factor: float = 1.3
    alpha: float = 1.0
    beta: float = 0.0
    bulk: bool = True
    bulk_depth: bool = True  # without the bulk, its depth relaxation still acts (flat beds)
    soil_relax: float = 0.0
    water_relax: float = 0.0
    water_relax_width: float = 0.25  # water_relax acts where V/h < this many seeding spacings
    water_fill_holes: bool = False  # water_relax also raises depths inside a full kernel
    water_relax_inside: bool = False  # water_relax also lowers depths inside a full kernel
    stretch_cap: float = 0.0  # > 0: a depth stops falling at l = this many seeding l (0: off)
    sparse_fill: bool = True  # a sparse kernel takes its base's slope exactly (water.sparse_fill)
    edge_noise: float | None = None  # None: EDGE_NOISE[dim] (see for_dim)
    depth_floor: float = 1e-6
    dt_max: float = 1.0

    def for_dim(self, dim: int) -> Numerics:
        """These numerics with the defaults that depend on the dimension filled in.

        ``edge_noise`` (:func:`parsph.physics.water.edge_drop`) defaults to
        ``EDGE_NOISE[dim]``: on in 2D, where particles leave the seeding lattice
        and the free-edge force on their disorder grows a mode of a lake at rest;
        off in 1D, where particles keep their order and a disturbed lake at rest
        comes back to rest without it.
        """
        if self.edge_noise is not None:
            return self
        return dataclasses.replace(self, edge_noise=EDGE_NOISE[dim])


EDGE_NOISE = {1: 0.0, 2: 0.001}


@dataclass(frozen=True)
class Output:
    """What a run writes besides summary.json; ``every`` in simulated seconds."""

    every: float = 0.0
    hdf5: bool = True
    vtk: bool = False
    plots: bool = True
    gauges: bool = True
    #: running maxima of each layer on a grid, written to ``maxima/`` (parsph.io.maxima)
    maxima: bool = False
    #: their cell size (m); 0: the coarsest layer spacing
    maxima_cell: float = 0.0


@dataclass(frozen=True)
class Scene:
    """A complete scene, validated when :func:`parsph.scene_io.load_scene` or
    :func:`parsph.scene_io.scene_from_dict` built it.  ``dataclasses.replace`` makes a
    scene that is not checked again (a cfl of 1.5 ran, and its checkpoints then
    failed to restart): change the dictionary, or pass the replaced scene through
    ``load_scene(scene_to_toml(scene))``."""

    name: str
    dim: int
    t_end: float
    terrain: Terrain
    water: WaterLayer | None = None
    soil: SoilLayer | None = None
    walls: tuple[Wall, ...] = ()
    open: tuple[OpenLine, ...] = ()
    inflow: tuple[Inflow, ...] = ()
    gauges: tuple[Gauge, ...] = ()
    numerics: Numerics = field(default_factory=Numerics)
    output: Output = field(default_factory=Output)
    params: dict[str, Any] = field(default_factory=dict)
    source: str = ""
