"""The simulation: a scene assembled into layers, boundaries and a step driver.

One time step (explicit midpoint rule, second order), read top to bottom in
:meth:`Simulation.step`:

1. ``dt`` = CFL limit, one global value through the seam.
2. Rates at the start state: :meth:`Simulation.rates` (ghosts, neighbours,
   gradient correction, water rates).
3. Half step; walls reflect particles that crossed them.
4. Rates at the half state.
5. Full step from the start state with the half-state rates; walls reflect.
6. Semi-implicit bed friction (Manning), if the scene has it.
7. Checks: finite values, positive depths, no step collapse.

Only the operators a scene needs are assembled; :attr:`Simulation.operators`
lists them in the order a step runs them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from parsph.boundaries import Walls
from parsph.kernels import SUPPORT, w_array
from parsph.neighbours import NeighbourSearch, build_cells, neighbour_list
from parsph.open_boundaries import OpenBoundaries
from parsph.parallel import Seam, SerialSeam
from parsph.physics import water
from parsph.scene import Scene
from parsph.seeding import seed_layer
from parsph.terrain import make_terrain


class SimulationError(RuntimeError):
    """A run became invalid (NaN, negative depth, step collapse)."""

    def __init__(self, message: str, diagnostics: dict | None = None):
        super().__init__(message)
        self.diagnostics = diagnostics or {}


@dataclass
class Work:
    """Owned particles and their ghosts, concatenated, for one evaluation."""

    gid: np.ndarray
    x: np.ndarray
    v: np.ndarray
    h: np.ndarray
    V: np.ndarray
    l: np.ndarray
    eta: np.ndarray
    n_owned: int
    start: np.ndarray
    nbr: np.ndarray
    cells: object


class Simulation:
    """A scene made runnable.  ``seam`` is the parallel seam (serial by default)."""

    def __init__(self, scene: Scene, seam: Seam | None = None, base_dir=None):
        self.scene = scene
        self.seam = seam or SerialSeam()
        self.dim = scene.dim
        self.num = scene.numerics
        self.g = water.G
        self.terrain = make_terrain(scene.terrain, scene.dim, base_dir)
        self.extent = scene.terrain.extent
        self.origin = np.array([lo for lo, _ in self.extent], float)
        if scene.water is None:
            raise ValueError("this release simulates scenes with a water layer only")
        self.water = seed_layer(
            "water", scene.water, self.terrain, self.extent, self.dim, base_dir=base_dir
        )
        self.walls = Walls(scene.walls, self.dim, self.extent)
        # open boundaries (issue 4): absorbing/outflow lines and inflows of the water layer
        self.open = OpenBoundaries(
            scene.open, scene.inflow, self.dim, self.extent, self.elevation_clamped, self.g,
            scene.water.spacing, self.num.l_factor, self.num.depth_floor,
        )  # fmt: skip
        self.manning = scene.water.manning
        self.t = 0.0
        self.steps = 0
        self.dt = 0.0
        self.dt_min = math.inf
        self.dt_cfl_first = None
        self.volume0 = self.seam.sum(float(self.water.V.sum()))
        self.search = NeighbourSearch(16 if self.dim == 1 else 48)
        self.operators = self._assemble()

    # ------------------------------------------------------------------ assembly
    def _assemble(self) -> list[str]:
        ops = []
        if self.open:
            ops.append("open.ghosts")
        if len(self.walls):
            ops.append("walls.ghosts")
        ops += ["neighbours", "water.rates", "water.edge_drop"]
        if len(self.walls):
            ops.append("walls.reflect")
        if self.open:
            ops.append("open.remove_create")
        if self.manning > 0.0:
            ops.append("water.manning")
        return ops

    # ------------------------------------------------------------------ helpers
    def smoothing_length(self, V, h) -> np.ndarray:
        return water.smoothing_length(V, h, self.num.l_factor, self.dim, self.num.depth_floor)

    def elevation(self, x: np.ndarray) -> np.ndarray:
        return self.terrain.elevation(x)

    def elevation_clamped(self, x: np.ndarray) -> np.ndarray:
        """Terrain elevation at ``x`` moved into the terrain extent (for look-ups past an edge)."""
        lo = np.array([a for a, _ in self.extent])
        hi = np.array([b for _, b in self.extent])
        return self.terrain.elevation(np.clip(x, lo, hi))

    def gather_sources(self, x, v, h) -> tuple[dict[str, np.ndarray], float]:
        """Owned particles followed by their ghosts, and the pair reach."""
        lay = self.water
        l = self.smoothing_length(lay.V, h)
        eta = h + self.elevation(x)
        own = {"gid": lay.gid, "x": x, "v": v, "h": h, "V": lay.V, "l": l, "eta": eta}
        l_max = self.seam.max(float(l.max()) if len(l) else 0.0)
        reach = SUPPORT * l_max
        if self.open:  # open boundaries (issue 4): ghosts beyond open lines, inflow buffers
            own, reach = self.open.with_ghosts(own, reach, self.t)
        if not len(self.walls):
            return own, reach
        ghosts = self.walls.ghosts(own, reach)
        return {k: np.concatenate([own[k], ghosts[k]]) for k in own}, reach

    def work(self, x, v, h) -> Work:
        """Owned particles plus ghosts, binned, with canonical neighbour lists."""
        allf, reach = self.gather_sources(x, v, h)
        cells = build_cells(allf["x"], allf["gid"], self.origin, max(reach, 1e-300))
        n = self.water.n
        start, nbr = self.search(x, allf["l"][:n], allf["x"], allf["l"], cells)
        return Work(n_owned=n, start=start, nbr=nbr, cells=cells, **allf)

    def rates(self, x, v, h):
        """Accelerations and d(ln h)/dt of the water particles at state (x, v, h)."""
        wk = self.work(x, v, h)
        n = wk.n_owned
        accel, dlnh, deficit, grad_eta = water.water_rates(
            wk.x,
            wk.v,
            wk.h,
            wk.V,
            wk.l,
            wk.eta,
            wk.start,
            wk.nbr,
            n,
            self.num.alpha,
            self.g,
            self.num.depth_floor,
        )
        self._check_term(x, accel, "water momentum (surface gradient, viscosity)")
        self._check_term(x, dlnh, "water continuity (d ln h/dt)")
        drop = water.edge_drop(
            x, wk.l[:n], wk.eta[:n], h, deficit, grad_eta, self.elevation_clamped
        )
        if self.open:  # open boundaries (issue 4): ghosts complete the kernel, no free edge
            drop[self.open.active] = 0.0
        accel -= self.g * drop[:, None] * deficit
        self._check_term(x, accel, "water edge term (free-surface drop at a front)")
        return accel, dlnh

    def _check_term(self, x, values, term: str) -> None:
        ok = np.isfinite(values)
        if ok.ndim > 1:
            ok = ok.all(axis=1)
        if not ok.all():
            i = int(np.argmin(ok))
            gid = int(self.water.gid[i])
            raise SimulationError(
                f"non-finite {term} at t={self.t:.6g} s for water particle gid={gid} "
                f"at x={np.asarray(x[i]).tolist()}",
                {"gid": gid, "term": term},
            )

    def cfl_dt(self) -> float:
        """:math:`\\Delta t = C \\min_i l_i / (c_i + |v_i|)`, global over ranks."""
        lay = self.water
        if lay.n == 0:
            local = math.inf
        else:
            l = self.smoothing_length(lay.V, lay.h)
            c = water.wave_speed(lay.h, self.g)
            speed = np.sqrt(np.sum(lay.v**2, axis=1))
            local = float(np.min(l / (c + speed + 1e-300)))
        local = min(local, self.open.time_scale())  # open boundaries (issue 4): inflow buffers
        return self.num.cfl * self.seam.min(local)

    # ------------------------------------------------------------------ step
    def step(self, t_stop: float | None = None) -> float:
        """Advance one step (not past ``t_stop``); returns the step size."""
        lay = self.water
        dt_cfl = self.cfl_dt()
        if self.dt_cfl_first is None:
            self.dt_cfl_first = dt_cfl
        dt = min(dt_cfl, self.num.dt_max)
        if t_stop is not None and self.t + dt > t_stop:
            dt = t_stop - self.t
        x0, v0, h0 = lay.x, lay.v, lay.h

        a, dlnh = self.rates(x0, v0, h0)
        xh = x0 + 0.5 * dt * v0
        vh = v0 + 0.5 * dt * a
        hh = h0 * np.exp(0.5 * dt * dlnh)
        self.walls.reflect(x0, xh, vh)

        a, dlnh = self.rates(xh, vh, hh)
        x1 = x0 + dt * vh
        v1 = v0 + dt * a
        h1 = h0 * np.exp(dt * dlnh)
        self.walls.reflect(x0, x1, v1)

        if self.manning > 0.0:
            water.manning_implicit(v1, h1, self.manning, dt, self.g, self.num.depth_floor)

        self._check(x1, v1, h1, dt_cfl)
        lay.x, lay.v, lay.h = x1, v1, h1
        if self.open:  # open boundaries (issue 4): remove outflow, create inflow, budget
            self.open.after_step(lay, self.t, dt)
        self.t += dt
        self.steps += 1
        self.dt = dt
        if t_stop is None or self.t < t_stop:
            self.dt_min = min(self.dt_min, dt)
        return dt

    def _check(self, x, v, h, dt_cfl) -> None:
        """Stop at once on a non-finite state, a non-positive depth or a step collapse."""
        self._check_term(x, x, "position update")
        self._check_term(x, v, "velocity update")
        self._check_term(x, h, "depth update")
        if np.any(h <= 0.0):
            i = int(np.argmax(h <= 0.0))
            raise SimulationError(
                f"non-positive depth at t={self.t:.6g} s for water particle gid="
                f"{int(self.water.gid[i])}",
                {"gid": int(self.water.gid[i]), "term": "depth"},
            )
        if self.dt_cfl_first and dt_cfl < 1e-6 * self.dt_cfl_first:
            raise SimulationError(
                f"time step collapsed to {dt_cfl:.3g} s (started at {self.dt_cfl_first:.3g} s)"
                f" at t={self.t:.6g} s",
                {"term": "dt"},
            )

    # ------------------------------------------------------------------ diagnostics
    def volume(self) -> float:
        """Total water volume, global."""
        return self.seam.sum(float(self.water.V.sum()))

    def sample(self, points: np.ndarray) -> np.ndarray:
        """Shepard interpolation of (eta, h, v...) at ``points`` (n, dim); NaN where dry.

        .. math::  f(x) = \\sum_j A_j f_j W(x - x_j, l_j) / \\sum_j A_j W(x - x_j, l_j)
        """
        lay = self.water
        pts = np.asarray(points, float).reshape(-1, self.dim)
        nq = 2 + self.dim
        out = np.full((len(pts), nq), np.nan)
        if lay.n == 0 or len(pts) == 0:
            return out
        src, reach = self.gather_sources(lay.x, lay.v, lay.h)
        cells = build_cells(src["x"], src["gid"], self.origin, max(reach, 1e-300))
        lt = np.full(len(pts), float(src["l"].max()))
        start, nbr = neighbour_list(pts, lt, src["x"], src["l"], cells, exclude_self=False)
        wk = Work(n_owned=lay.n, start=start, nbr=nbr, cells=cells, **src)
        vals = np.column_stack([wk.eta, wk.h, wk.v])
        area = wk.V / wk.h
        for g in range(len(pts)):
            js = nbr[start[g] : start[g + 1]]
            if len(js) == 0:
                continue
            r = np.sqrt(np.sum((wk.x[js] - pts[g]) ** 2, axis=1))
            wts = w_array(r, wk.l[js], self.dim) * area[js]
            if wts.sum() > 0:
                out[g] = wts @ vals[js] / wts.sum()
        return out
