"""Water layer: depth-integrated shallow-water operators.

Equations along particle paths (DESIGN.md section 1, single layer):

.. math::

    \\frac{d h}{d t} = -h \\, \\nabla\\cdot v, \\qquad
    \\frac{d v}{d t} = -g \\nabla \\eta - \\frac{\\tau_w}{\\rho_w h},
    \\qquad \\eta = Z + h .

Discretisation choices (justified in the README, "Numerical method"):

* Depth by the continuity equation (seed eq. 19, Pastor et al. 2009),
  integrated as :math:`\\ln h` so that a depth can never become negative.
  Particle volumes :math:`V_i` are constant, so the volume of each layer is
  conserved exactly.
* Gradients in difference form with a first-order kernel-gradient correction
  (Bonet & Lok 1999; Randles & Libersky 1996):

  .. math::

      \\nabla f_i = C_i \\sum_j A_j (f_j - f_i) \\nabla_i W_{ij}, \\qquad
      C_i = \\Big(\\sum_j A_j (x_j - x_i) \\otimes \\nabla_i W_{ij}\\Big)^{-T},

  with particle areas :math:`A_j = V_j / h_j`.  Applied to the free surface
  :math:`\\eta` this is exactly zero for still water over any terrain and any
  particle arrangement (the lake-at-rest property), and exact for a planar
  surface even at a shoreline where the kernel is truncated.
* Monaghan artificial viscosity, active only for approaching pairs:

  .. math::

      \\Big(\\frac{dv_i}{dt}\\Big)_{AV} = -\\sum_j V_j \\Pi_{ij} \\nabla_i \\bar W_{ij},
      \\quad \\Pi_{ij} = -\\frac{\\alpha \\bar c_{ij} \\mu_{ij}}{\\bar h_{ij}},
      \\quad \\mu_{ij} = \\frac{\\bar l_{ij}\\, v_{ij}\\cdot x_{ij}}{r_{ij}^2 + 0.01 \\bar l_{ij}^2}
      \\; (v_{ij}\\cdot x_{ij} < 0).

* Manning bed friction, applied semi-implicitly after the explicit update
  (:func:`manning_implicit`).

The symmetric smoothing length :math:`\\bar l_{ij} = (l_i + l_j)/2` is used in
every pair, with :math:`l_i = k\\,(V_i / h_i)^{1/d}`.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from parsph.kernels import dwdr

G = 9.81


@nb.njit(cache=True)
def _grad_w(xi, xj, li, lj, dim, out):
    """Kernel gradient :math:`\\nabla_i W(x_i - x_j, \\bar l_{ij})` into ``out``; returns r."""
    r2 = 0.0
    for d in range(dim):
        out[d] = xi[d] - xj[d]
        r2 += out[d] * out[d]
    r = math.sqrt(r2)
    if r == 0.0:
        for d in range(dim):
            out[d] = 0.0
        return 0.0
    f = dwdr(r, 0.5 * (li + lj), dim) / r
    for d in range(dim):
        out[d] *= f
    return r


@nb.njit(cache=True, parallel=True)
def gradient_correction(x, V, h, l, start, nbr, n_target):
    """Correction tensors and kernel deficits of the targets.

    .. math::

        C_i = M_i^{-T}, \\quad M_i = \\sum_j A_j (x_j - x_i)\\otimes\\nabla_i W_{ij},
        \\qquad D_i = \\sum_j A_j \\nabla_i W_{ij}.

    :math:`D_i` vanishes inside a regular particle distribution and points
    inwards at a free edge, where it equals :math:`-\\int_{dry} \\nabla W`.
    Falls back to a scalar normalisation where :math:`M_i` is ill-conditioned
    (an isolated particle or a line of neighbours at a 2D front).
    """
    dim = x.shape[1]
    corr = np.zeros((n_target, dim, dim))
    deficit = np.zeros((n_target, dim))
    for i in nb.prange(n_target):
        gw = np.empty(dim)
        m = np.zeros((dim, dim))
        for k in range(start[i], start[i + 1]):
            j = nbr[k]
            _grad_w(x[i], x[j], l[i], l[j], dim, gw)
            aj = V[j] / h[j]
            for a in range(dim):
                deficit[i, a] += aj * gw[a]
                for b in range(dim):
                    m[a, b] += aj * (x[j, a] - x[i, a]) * gw[b]
        if dim == 1:
            corr[i, 0, 0] = 1.0 / m[0, 0] if m[0, 0] > 0.05 else 1.0
        else:
            det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
            tr = 0.5 * (m[0, 0] + m[1, 1])
            if tr > 0.05 and det > 0.1 * tr * tr:
                # C = (M^T)^{-1}
                corr[i, 0, 0] = m[1, 1] / det
                corr[i, 1, 1] = m[0, 0] / det
                corr[i, 0, 1] = -m[0, 1] / det
                corr[i, 1, 0] = -m[1, 0] / det
            else:
                s = 1.0 / tr if tr > 0.05 else 1.0
                corr[i, 0, 0] = s
                corr[i, 1, 1] = s
    return corr, deficit


@nb.njit(cache=True, parallel=True)
def water_rates(x, v, h, V, l, eta, start, nbr, corr, deficit, edge_drop, n_target, alpha, g,
                depth_floor):
    """Accelerations and :math:`d\\ln h/dt` of the water particles ``0..n_target-1``.

    Returns ``(accel (n, dim), dlnh (n,))`` with accel :math:`= -g\\nabla\\eta + a_{AV}`
    and :math:`d\\ln h/dt = -\\nabla\\cdot v`, both with the corrected gradient.

    At a free edge the part of the kernel that lies on dry ground adds
    :math:`(\\eta_i - \\eta^*_i) D_i` to :math:`\\nabla\\eta_i`, with ``edge_drop``
    :math:`= \\eta_i - \\eta^*_i \\ge 0` the drop of the free surface across the
    edge (see :func:`edge_drop`).  It is zero at a shoreline at rest.
    """
    dim = x.shape[1]
    accel = np.zeros((n_target, dim))
    dlnh = np.zeros(n_target)
    for i in nb.prange(n_target):
        gw = np.empty(dim)
        geta = np.zeros(dim)
        av = np.zeros(dim)
        gv = np.zeros((dim, dim))
        ci = math.sqrt(g * max(h[i], depth_floor))
        for k in range(start[i], start[i + 1]):
            j = nbr[k]
            r = _grad_w(x[i], x[j], l[i], l[j], dim, gw)
            aj = V[j] / h[j]
            deta = eta[j] - eta[i]
            vx = 0.0
            for a in range(dim):
                geta[a] += aj * deta * gw[a]
                for b in range(dim):
                    gv[a, b] += aj * (v[j, a] - v[i, a]) * gw[b]
                vx += (v[i, a] - v[j, a]) * (x[i, a] - x[j, a])
            if vx < 0.0:
                lb = 0.5 * (l[i] + l[j])
                mu = lb * vx / (r * r + 0.01 * lb * lb)
                cb = 0.5 * (ci + math.sqrt(g * max(h[j], depth_floor)))
                hb = 0.5 * (h[i] + h[j])
                pi = -alpha * cb * mu / hb
                for a in range(dim):
                    av[a] -= V[j] * pi * gw[a]
        div = 0.0
        for a in range(dim):
            s = 0.0
            for b in range(dim):
                s += corr[i, a, b] * geta[b]
                div += gv[a, b] * corr[i, a, b]
            accel[i, a] = -g * (s + edge_drop[i] * deficit[i, a]) + av[a]
        dlnh[i] = -div
    return accel, dlnh


@nb.njit(cache=True)
def manning_implicit(v, h, n_manning, dt, g, depth_floor):
    """Semi-implicit Manning friction, in place.

    .. math::

        v^{n+1} = \\frac{v^*}{1 + \\Delta t\\, g n^2 |v^*| / h^{4/3}}

    The factor is in (0, 1], so friction never reverses a velocity.
    """
    for i in range(v.shape[0]):
        speed = 0.0
        for a in range(v.shape[1]):
            speed += v[i, a] * v[i, a]
        speed = math.sqrt(speed)
        hh = max(h[i], depth_floor)
        f = 1.0 / (1.0 + dt * g * n_manning * n_manning * speed / hh ** (4.0 / 3.0))
        for a in range(v.shape[1]):
            v[i, a] *= f


def smoothing_length(V: np.ndarray, h: np.ndarray, factor: float, dim: int,
                     depth_floor: float) -> np.ndarray:
    """Smoothing length :math:`l_i = k (V_i / h_i)^{1/d}` (Rodriguez-Paz & Bonet 2005)."""
    return factor * (V / np.maximum(h, depth_floor)) ** (1.0 / dim)


def wave_speed(h: np.ndarray, g: float = G) -> np.ndarray:
    """Shallow-water wave speed :math:`c = \\sqrt{g h}`."""
    return np.sqrt(g * np.maximum(h, 0.0))


def edge_drop(x: np.ndarray, l: np.ndarray, eta: np.ndarray, h: np.ndarray,
              deficit: np.ndarray, elevation, reach: float = 2.0) -> np.ndarray:
    """Drop of the free surface across a free edge, :math:`\\eta_i - \\eta^*_i \\ge 0`.

    The dry side of particle i is taken at one kernel support outwards,
    :math:`x_o = x_i - 2 l_i D_i / |D_i|`, where the terrain is :math:`Z_o`.
    Water there would stand at :math:`\\eta^* = \\min(Z_o, \\eta_i)`
    (hydrostatic reconstruction, Audusse et al. 2004): a dam-break front on a
    dry bed sees its full depth, a shoreline at rest (bank above the water)
    sees none, so still water stays exactly still.
    """
    norm = np.sqrt(np.sum(deficit**2, axis=1))
    safe = np.where(norm > 0.0, norm, 1.0)
    x_out = x - (reach * l / safe)[:, None] * deficit
    z_out = elevation(x_out)
    drop = np.where(norm > 0.0, np.maximum(eta - z_out, 0.0), 0.0)
    return np.minimum(drop, h)
