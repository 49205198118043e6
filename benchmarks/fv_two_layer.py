"""A second-order finite-volume solver of parsph's 1D two-layer equations.

Written apart from parsph, so that a scene solved by both shares nothing but
the equations (``fv_bouchut.py``, ``fv_lituya.py``).  Horizontal x, vertical
depths, bed Z(x), kappa = cos^2(theta) = 1 / (1 + Z_x^2) of the local bed,
r = rho_w / rho_s (README "Slopes"):

.. math::

    h_{w,t} + (h_w u_w)_x = 0, \\qquad
    (h_w u_w)_t + (h_w u_w^2 + g h_w^2 / 2)_x = -g h_w (Z + h_s)_x + S

    h_{s,t} + (h_s u_s)_x = 0, \\qquad
    (h_s u_s)_t + (h_s u_s^2 + g K_p h_s^2 / 2)_x
        = -g K_d h_s Z_x - r g K_l h_s h_{w,x} - h_s a_f \\,\\mathrm{sgn}(u_s) - r S

with the Coulomb deceleration a_f = g K_f (1 - r [h_w > 0]) tan(delta), applied
semi-implicitly (|u| -> max(|u| - dt a_f, 0): it stops a cell, never reverses
it), and the optional interfacial drag S (:func:`drag`).  parsph's slope
factors (``Simulation._layer_rates``, ``soil.basal_update``) are
K_d = K_l = K_f = kappa and K_p = kappa^2 where the soil is dry; where it is
submerged (h_w > 0 in the cell) its pore water presses with the water's factor,
K_p = (1 - r) kappa^2 + r K_l (README "Slopes", since 2026-12-22), so that a
submerged layer in still water is the dry one under (1 - r) g (``pore=False``:
the equations as they were before, K_p = kappa^2 everywhere).

Numerics: each layer is a shallow-water system over the other as part of its
bed (the water over Z + h_s, the soil over Z + r (K_l/K_d) h_w), both advanced
from the same state in each stage; fluxes by HLL (Harten, Lax & van Leer 1983,
Einfeldt speeds) on the hydrostatic reconstruction of Audusse et al. (2004,
SIAM J. Sci. Comput. 25:2050), which keeps a lake at rest over a soil layer at
rest exactly and the depths non-negative; MUSCL (minmod) on depth, velocity and
surface potential with Heun's method (second order) or forward Euler (first
order); CFL 0.4 on the fastest of u + sqrt(g (h_w + h_s)).  A wall at the left
end, a wall or zero-gradient outflow at the right.  HLL's numerical mass
diffusion between two soil cells that friction holds at rest is switched off
(a creep of the deposit).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

G = 9.81
DRY = 1e-6  # m: a cell shallower than this is dry


@njit(cache=True)
def _minmod(a, b):
    if a * b <= 0.0:
        return 0.0
    return a if abs(a) < abs(b) else b


@njit(cache=True)
def _hll(hl, ul, hr, ur, g):
    """HLL flux (mass, momentum) of the shallow-water system with gravity g."""
    if hl <= 0.0 and hr <= 0.0:
        return 0.0, 0.0
    cl = math.sqrt(g * hl)
    cr = math.sqrt(g * hr)
    sl = min(ul - cl, ur - cr)
    sr = max(ul + cl, ur + cr)
    fhl, fhr = hl * ul, hr * ur
    fql = hl * ul * ul + 0.5 * g * hl * hl
    fqr = hr * ur * ur + 0.5 * g * hr * hr
    if sl >= 0.0:
        return fhl, fql
    if sr <= 0.0:
        return fhr, fqr
    inv = 1.0 / (sr - sl)
    return (
        (sr * fhl - sl * fhr + sl * sr * (hr - hl)) * inv,
        (sr * fql - sl * fqr + sl * sr * (hr * ur - hl * ul)) * inv,
    )


@njit(cache=True)
def layer_rates(h, q, pb, kd, kp, kdf, kpf, g, dx, order, restfix, right_wall, dh, dq):
    """Rates (dh, dq) of one layer, friction excluded.

    Momentum :math:`(h u^2 + g k_p h^2/2)_x = -g k_d h\\, pb_x`, with ``pb`` the
    bed potential; per-cell factors ``kd``, ``kp``, per-face ``kdf``, ``kpf``.  At
    rest the potential (k_p/k_d) h + pb is uniform, and the hydrostatic
    reconstruction (Audusse et al. 2004) of that potential at each face keeps
    it so.  Two ghost cells each side: a mirror wall at the left end, at the
    right end a mirror wall (``right_wall``) or zero gradient (outflow).
    """
    n = h.shape[0]
    ng = n + 4
    he = np.empty(ng)
    ue = np.empty(ng)
    pbe = np.empty(ng)
    ae = np.empty(ng)  # k_p / k_d
    for i in range(n):
        he[i + 2] = h[i]
        ue[i + 2] = q[i] / h[i] if h[i] > DRY else 0.0
        pbe[i + 2] = pb[i]
        ae[i + 2] = kp[i] / kd[i]
    for k in range(2):
        he[1 - k], ue[1 - k] = he[2 + k], -ue[2 + k]
        pbe[1 - k], ae[1 - k] = pbe[2 + k], ae[2 + k]
        j = n + 1 - k if right_wall else n + 1
        he[n + 2 + k], ue[n + 2 + k] = he[j], -ue[j] if right_wall else ue[j]
        pbe[n + 2 + k], ae[n + 2 + k] = pbe[j], ae[j]
    # each cell's values at its left (m) and right (p) faces
    hm = he.copy()
    hp = he.copy()
    um = ue.copy()
    up = ue.copy()
    pbm = pbe.copy()
    pbp = pbe.copy()
    if order == 2:
        for c in range(1, ng - 1):
            sh = _minmod(he[c] - he[c - 1], he[c + 1] - he[c])
            su = _minmod(ue[c] - ue[c - 1], ue[c + 1] - ue[c])
            pc = ae[c] * he[c] + pbe[c]
            sp = _minmod(pc - ae[c] * he[c - 1] - pbe[c - 1], ae[c] * he[c + 1] + pbe[c + 1] - pc)
            hm[c], hp[c] = he[c] - 0.5 * sh, he[c] + 0.5 * sh
            um[c], up[c] = ue[c] - 0.5 * su, ue[c] + 0.5 * su
            pbm[c] = pc - 0.5 * sp - ae[c] * hm[c]
            pbp[c] = pc + 0.5 * sp - ae[c] * hp[c]
    fh = np.empty(n + 1)
    fql = np.empty(n + 1)  # momentum flux as the cell left of the face sees it
    fqr = np.empty(n + 1)  # ... and the cell right of it
    for f in range(n + 1):
        cl, cr = f + 1, f + 2
        hl, hr = hp[cl], hm[cr]
        a = kpf[f] / kdf[f]
        top = max(pbp[cl], pbm[cr])
        hls = max(0.0, hl - (top - pbp[cl]) / a)
        hrs = max(0.0, hr - (top - pbm[cr]) / a)
        gf = g * kpf[f]
        fm, fq = _hll(hls, up[cl], hrs, um[cr], gf)
        if restfix and ue[cl] == 0.0 and ue[cr] == 0.0:
            fm = 0.0  # both cells held at rest: no numerical creep
        fh[f] = fm
        gl = g * kp[min(max(cl - 2, 0), n - 1)]
        gr = g * kp[min(max(cr - 2, 0), n - 1)]
        fql[f] = fq - 0.5 * gf * hls * hls + 0.5 * gl * hl * hl
        fqr[f] = fq - 0.5 * gf * hrs * hrs + 0.5 * gr * hr * hr
    for i in range(n):
        c = i + 2
        source = -g * kd[i] * 0.5 * (hm[c] + hp[c]) * (pbp[c] - pbm[c])  # 0 at first order
        dh[i] = -(fh[i + 1] - fh[i]) / dx
        dq[i] = (-(fql[i + 1] - fqr[i]) + source) / dx


@njit(cache=True)
def coulomb(hs, qs, hw, a_dry, a_wet, dt):
    """Semi-implicit Coulomb friction on the soil: |u| -> max(|u| - dt a_f, 0)."""
    for i in range(hs.shape[0]):
        if hs[i] <= DRY:
            qs[i] = 0.0
            continue
        u = qs[i] / hs[i]
        a = a_wet[i] if hw[i] > DRY else a_dry[i]
        qs[i] = math.copysign(max(abs(u) - dt * a, 0.0), u) * hs[i]


@njit(cache=True)
def drag(hw, qw, hs, qs, m_f, r, dt):
    """The interfacial drag over ``dt``, exactly and conserving momentum.

    parsph's drag (``coupling.drag_rates``; Landslide-HySEA's form) adds
    :math:`S = m_f h_w h_s / (h_s + r h_w) |u_s - u_w| (u_s - u_w)` to the water's
    momentum and :math:`-r S` to the soil's, so r h_w u_w + h_s u_s is kept and
    d(u_s - u_w)/dt = -m_f |du| du, whose exact solution over dt is
    du / (1 + m_f |du| dt).
    """
    if m_f <= 0.0:
        return
    for i in range(hw.shape[0]):
        if hw[i] <= DRY or hs[i] <= DRY:
            continue
        uw = qw[i] / hw[i]
        us = qs[i] / hs[i]
        m = r * hw[i] + hs[i]
        mean = (r * hw[i] * uw + hs[i] * us) / m
        du = us - uw
        du = du / (1.0 + m_f * abs(du) * dt)
        qs[i] = hs[i] * (mean + du * r * hw[i] / m)
        qw[i] = hw[i] * (mean - du * hs[i] / m)


@njit(cache=True)
def clean(h, q):
    """Negative round-off depths to zero, dry cells at rest."""
    for i in range(h.shape[0]):
        if h[i] < 0.0:
            h[i] = 0.0
        if h[i] <= DRY:
            q[i] = 0.0


@njit(cache=True)
def max_speed(hw, qw, hs, qs, g):
    s = 1e-12
    for i in range(hw.shape[0]):
        uw = abs(qw[i] / hw[i]) if hw[i] > DRY else 0.0
        us = abs(qs[i] / hs[i]) if hs[i] > DRY else 0.0
        s = max(s, max(uw, us) + math.sqrt(g * (hw[i] + hs[i])))
    return s


class TwoLayerGrid:
    """Both layers on ``n`` cells of width ``dx`` from ``x0``; set ``hs, hw, qs, qw``.

    ``bed(x)`` is Z and ``slope(x)`` its exact gradient (the slope factors at the
    cells; at the faces they come from differences of the cell-centre bed);
    ``factors`` are the powers of kappa in (K_d, K_p, K_l, K_f); ``buoyancy``
    reduces the friction of submerged soil by (1 - r), ``pore`` gives its
    pressure the pore water's share r with the factor K_l (module docstring).
    """

    def __init__(
        self,
        x0: float,
        n: int,
        dx: float,
        bed,
        slope,
        r: float,
        delta: float,
        factors: tuple[int, int, int, int] = (1, 2, 1, 1),
        buoyancy: bool = True,
        pore: bool = True,
        drag: float = 0.0,
        right_wall: bool = False,
        order: int = 2,
        cfl: float = 0.4,
    ) -> None:
        pd, pp, pl, pf = factors
        self.dx, self.n, self.order, self.cfl, self.r = dx, n, order, cfl, r
        self.m_f, self.right_wall, self.pore = drag, right_wall, pore
        self.x = x0 + (np.arange(n) + 0.5) * dx
        self.Z = bed(self.x)
        self.kappa = kappa = 1.0 / (1.0 + slope(self.x) ** 2)
        slope_f = np.empty(n + 1)
        slope_f[1:-1] = np.diff(self.Z) / dx
        slope_f[0], slope_f[-1] = slope(np.array([x0]))[0], slope(np.array([x0 + n * dx]))[0]
        kappa_f = 1.0 / (1.0 + slope_f**2)
        self.kd, self.kp, self.kl = kappa**pd, kappa**pp, kappa**pl
        self.kdf, self.kpf, self.klf = kappa_f**pd, kappa_f**pp, kappa_f**pl
        tan_d = math.tan(math.radians(delta))
        self.a_dry = G * kappa**pf * tan_d
        self.a_wet = self.a_dry * ((1.0 - r) if buoyancy else 1.0)
        self.ones, self.ones_f = np.ones(n), np.ones(n + 1)
        self.hs, self.hw, self.qs, self.qw = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
        self.t = 0.0
        self.steps = 0

    def cell_average(self, f, m: int = 16) -> np.ndarray:
        """Cell averages of ``f(x)`` (``m`` sub-points per cell)."""
        x0 = self.x[0] - 0.5 * self.dx
        xs = x0 + (np.arange(self.n)[:, None] + (np.arange(m)[None, :] + 0.5) / m) * self.dx
        return f(xs).mean(axis=1)

    def stage(self, hw, qw, hs, qs, dt):
        n, dx, o, rw = self.n, self.dx, self.order, self.right_wall
        dhw, dqw, dhs, dqs = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        one, one_f = self.ones, self.ones_f
        layer_rates(hw, qw, self.Z + hs, one, one, one_f, one_f, G, dx, o, False, rw, dhw, dqw)
        pb = self.Z + self.r * (self.kl / self.kd) * hw
        kd, kp, kdf, kpf = self.kd, self.kp, self.kdf, self.kpf
        if self.pore:
            kp, kpf = self.pressure_factors(hw)
        layer_rates(hs, qs, pb, kd, kp, kdf, kpf, G, dx, o, True, rw, dhs, dqs)
        hw1, qw1, hs1, qs1 = hw + dt * dhw, qw + dt * dqw, hs + dt * dhs, qs + dt * dqs
        clean(hw1, qw1)
        clean(hs1, qs1)
        drag(hw1, qw1, hs1, qs1, self.m_f, self.r, dt)
        coulomb(hs1, qs1, hw1, self.a_dry, self.a_wet, dt)
        return hw1, qw1, hs1, qs1

    def pressure_factors(self, hw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The soil's K_p at the cells and faces under the water depths ``hw``.

        :math:`K_p = (1 - s) K_p^{dry} + s K_l` (``K_p^{dry}`` = kappa^2 with parsph's
        factors) with s = r in a submerged cell (h_w > DRY), 0 in a dry one; a
        face takes the mean s of its two cells.
        """
        s = np.where(hw > DRY, self.r, 0.0)
        sf = np.empty(self.n + 1)
        sf[1:-1] = 0.5 * (s[:-1] + s[1:])
        sf[0], sf[-1] = s[0], s[-1]
        return (1.0 - s) * self.kp + s * self.kl, (1.0 - sf) * self.kpf + sf * self.klf

    def step(self, t_stop: float) -> None:
        """One step (Heun at second order), not beyond ``t_stop``."""
        speed = max_speed(self.hw, self.qw, self.hs, self.qs, G)
        dt = min(self.cfl * self.dx / speed, t_stop - self.t)
        u0 = (self.hw, self.qw, self.hs, self.qs)
        u1 = self.stage(*u0, dt)
        if self.order == 2:
            u2 = self.stage(*u1, dt)
            u1 = tuple(0.5 * (a + b) for a, b in zip(u0, u2, strict=True))
            clean(u1[0], u1[1])
            clean(u1[2], u1[3])
        self.hw, self.qw, self.hs, self.qs = u1
        self.t = t_stop if t_stop - (self.t + dt) < 1e-12 else self.t + dt
        self.steps += 1
        if not (np.isfinite(self.hw).all() and np.isfinite(self.hs).all()):
            raise FloatingPointError(f"non-finite depth at t = {self.t}")

    def speeds(self) -> tuple[np.ndarray, np.ndarray]:
        """(u_w, u_s), zero in dry cells."""
        uw = np.where(self.hw > DRY, self.qw / np.maximum(self.hw, DRY), 0.0)
        us = np.where(self.hs > DRY, self.qs / np.maximum(self.hs, DRY), 0.0)
        return uw, us
