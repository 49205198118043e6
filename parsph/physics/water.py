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
M_MIN = 0.5  # smallest kernel moment corrected for: at most a twofold gradient amplification


@nb.njit(cache=True)
def correction_tensor(m00, m01, m10, m11, dim):
    """:math:`C = M^{-T}`, or a scalar normalisation where M is ill-conditioned.

    M is ill-conditioned for an isolated particle or a line of neighbours at a
    2D front; then :math:`C = I / \\max(\\mathrm{tr} M / d, 1/2)`: a sparse
    neighbourhood is never amplified more than twofold, which keeps isolated
    particles at a thin edge from being compressed by noise.
    """
    if dim == 1:
        return 1.0 / max(m00, M_MIN), 0.0, 0.0, 0.0
    det = m00 * m11 - m01 * m10
    tr = 0.5 * (m00 + m11)
    if tr > M_MIN and det > 0.25 * tr * tr:
        return m11 / det, -m01 / det, -m10 / det, m00 / det
    c = 1.0 / max(tr, M_MIN)
    return c, 0.0, 0.0, c


@nb.njit(cache=True, parallel=True)
def water_rates(x, v, h, V, l, eta, start, nbr, n_target, alpha, g, depth_floor):
    """Rates of the water particles ``0..n_target-1`` (one gather loop over neighbours).

    Accumulates, over the neighbours j of i in canonical order, with
    :math:`A_j = V_j/h_j` and :math:`\\nabla_i W_{ij}` at :math:`\\bar l_{ij}`:

    .. math::

        M_i = \\sum_j A_j (x_j - x_i) \\otimes \\nabla_i W_{ij}, \\quad
        D_i = \\sum_j A_j \\nabla_i W_{ij}, \\quad
        E_i = \\sum_j A_j (\\eta_j - \\eta_i) \\nabla_i W_{ij}, \\quad
        G_i = \\sum_j A_j (v_j - v_i) \\otimes \\nabla_i W_{ij},

    and returns, with :math:`C_i = M_i^{-T}` (:func:`correction_tensor`),

    * ``accel`` :math:`= -g\\, C_i E_i + a^{AV}_i` (the edge term is added by
      the caller, see :func:`edge_drop`),
    * ``dlnh`` :math:`= -\\nabla\\cdot v_i = -\\sum_{ab} G_{i,ab} C_{i,ab}`,
    * ``deficit`` :math:`D_i`: zero inside a regular distribution, pointing
      inwards at a free edge, where it equals :math:`-\\int_{dry}\\nabla W`,
    * ``grad_eta`` :math:`C_i E_i`, the corrected free-surface gradient.
    """
    dim = x.shape[1]
    accel = np.zeros((n_target, dim))
    dlnh = np.zeros(n_target)
    deficit = np.zeros((n_target, dim))
    grad_eta = np.zeros((n_target, dim))
    for i in nb.prange(n_target):
        m00 = m01 = m10 = m11 = 0.0
        d0 = d1 = e0 = e1 = 0.0
        g00 = g01 = g10 = g11 = 0.0
        av0 = av1 = 0.0
        ci = math.sqrt(g * max(h[i], depth_floor))
        xi0 = x[i, 0]
        xi1 = x[i, 1] if dim == 2 else 0.0
        vi0 = v[i, 0]
        vi1 = v[i, 1] if dim == 2 else 0.0
        for k in range(start[i], start[i + 1]):
            j = nbr[k]
            r0 = xi0 - x[j, 0]
            r1 = xi1 - x[j, 1] if dim == 2 else 0.0
            r = math.sqrt(r0 * r0 + r1 * r1)
            if r == 0.0:
                continue
            lb = 0.5 * (l[i] + l[j])
            f = dwdr(r, lb, dim) / r
            gw0 = f * r0
            gw1 = f * r1
            aj = V[j] / h[j]
            # moments of the kernel gradient (x_j - x_i = -r)
            m00 -= aj * r0 * gw0
            m01 -= aj * r0 * gw1
            m10 -= aj * r1 * gw0
            m11 -= aj * r1 * gw1
            d0 += aj * gw0
            d1 += aj * gw1
            # free-surface and velocity differences
            de = aj * (eta[j] - eta[i])
            e0 += de * gw0
            e1 += de * gw1
            dv0 = v[j, 0] - vi0
            dv1 = v[j, 1] - vi1 if dim == 2 else 0.0
            g00 += aj * dv0 * gw0
            g01 += aj * dv0 * gw1
            g10 += aj * dv1 * gw0
            g11 += aj * dv1 * gw1
            # artificial viscosity, approaching pairs only: v_ij . x_ij = -dv . r
            vx = -(dv0 * r0 + dv1 * r1)
            if vx < 0.0:
                mu = lb * vx / (r * r + 0.01 * lb * lb)
                cb = 0.5 * (ci + math.sqrt(g * max(h[j], depth_floor)))
                pi = -alpha * cb * mu / (0.5 * (h[i] + h[j]))
                av0 -= V[j] * pi * gw0
                av1 -= V[j] * pi * gw1
        c00, c01, c10, c11 = correction_tensor(m00, m01, m10, m11, dim)
        grad_eta[i, 0] = c00 * e0 + c01 * e1
        accel[i, 0] = -g * grad_eta[i, 0] + av0
        deficit[i, 0] = d0
        if dim == 2:
            grad_eta[i, 1] = c10 * e0 + c11 * e1
            accel[i, 1] = -g * grad_eta[i, 1] + av1
            deficit[i, 1] = d1
        dlnh[i] = -(g00 * c00 + g01 * c01 + g10 * c10 + g11 * c11)
    return accel, dlnh, deficit, grad_eta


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


def smoothing_length(
    V: np.ndarray, h: np.ndarray, factor: float, dim: int, depth_floor: float
) -> np.ndarray:
    """Smoothing length :math:`l_i = k (V_i / h_i)^{1/d}` (Rodriguez-Paz & Bonet 2005)."""
    return factor * (V / np.maximum(h, depth_floor)) ** (1.0 / dim)


def wave_speed(h: np.ndarray, g: float = G) -> np.ndarray:
    """Shallow-water wave speed :math:`c = \\sqrt{g h}`."""
    return np.sqrt(g * np.maximum(h, 0.0))


def edge_drop(
    x: np.ndarray,
    l: np.ndarray,
    eta: np.ndarray,
    h: np.ndarray,
    deficit: np.ndarray,
    grad_eta: np.ndarray,
    elevation,
    reach: float = 2.0,
) -> np.ndarray:
    """Drop of the free surface across a free edge, :math:`0 \\le \\eta_i - \\eta^*_i \\le h_i`.

    The dry side of particle i is taken at one kernel support outwards,
    :math:`x_o = x_i - 2 l_i D_i / |D_i|`, where the terrain is :math:`Z_o`.
    Water there would stand :math:`\\max(\\eta_o - Z_o, 0)` deep (hydrostatic
    reconstruction, Audusse et al. 2004), and the drop is that depth, at most
    :math:`h_i`.  On flat or falling ground (:math:`Z_o \\le Z_i`: a dam-break
    face, a front running downhill) :math:`\\eta_o = \\eta_i`, so the edge feels
    its full depth.  On a rising bank (:math:`Z_o > Z_i`: a shoreline) the
    surface is extended with its own gradient,
    :math:`\\eta_o = \\eta_i + \\nabla\\eta_i\\cdot(x_o - x_i)`, so a shoreline whose
    bank rises above the (possibly tilted) surface feels no edge force: still
    water stays still and Thacker's planar surface slides without its thin
    edge being squeezed.
    """
    norm = np.sqrt(np.sum(deficit**2, axis=1))
    safe = np.where(norm > 0.0, norm, 1.0)
    step = -(reach * l / safe)[:, None] * deficit
    z_out = elevation(x + step)
    bank = z_out > eta - h
    eta_out = eta + np.where(bank, np.sum(grad_eta * step, axis=1), 0.0)
    drop = np.where(norm > 0.0, np.maximum(eta_out - z_out, 0.0), 0.0)
    return np.minimum(drop, h)
