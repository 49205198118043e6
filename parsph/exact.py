"""Exact solutions used by the validation scenes (all vectorised, SI units).

* Ritter (1892): dam break on a dry, flat, frictionless bed.
* Stoker (1957): dam break on a wet bed (rarefaction, plateau, bore).
* Thacker (1981): planar free surface oscillating in a paraboloid basin, in
  the form of SWASHES (Delestre et al. 2013, section 4.2.2).
* Mangeney et al. (2000): granular dam break on an incline under Coulomb
  friction (``granular-dam-break``).
"""

from __future__ import annotations

import numpy as np

G = 9.81


def ritter(
    x: np.ndarray, t: float, h0: float, x0: float = 0.0, g: float = G
) -> tuple[np.ndarray, np.ndarray]:
    """Depth and velocity of Ritter's dam break (reservoir of depth ``h0`` left of ``x0``).

    .. math::

        h = \\frac{(2 c_0 - \\xi)^2}{9 g}, \\quad u = \\frac23 (c_0 + \\xi),
        \\qquad -c_0 \\le \\xi = (x - x_0)/t \\le 2 c_0 .
    """
    c0 = np.sqrt(g * h0)
    xi = (np.asarray(x, float) - x0) / t
    fan = (xi >= -c0) & (xi <= 2 * c0)
    h = np.where(xi < -c0, h0, np.where(fan, (2 * c0 - xi) ** 2 / (9 * g), 0.0))
    u = np.where(fan, 2.0 / 3.0 * (c0 + xi), 0.0)
    return h, u


def stoker_state(h_l: float, h_r: float, g: float = G) -> tuple[float, float, float]:
    """Plateau depth h_m, velocity u_m and bore speed S of Stoker's wet dam break.

    Solves :math:`u_m = 2(c_l - \\sqrt{g h_m})` (rarefaction) together with the
    Rankine-Hugoniot relations of the bore,
    :math:`h_m = \\tfrac{h_r}{2}(\\sqrt{1 + 8 S^2/(g h_r)} - 1)`,
    :math:`u_m = S (1 - h_r/h_m)`, by bisection on S to round-off.
    """
    c_l, c_r = np.sqrt(g * h_l), np.sqrt(g * h_r)

    def residual(s):
        h_m = 0.5 * h_r * (np.sqrt(1.0 + 8.0 * s * s / (c_r * c_r)) - 1.0)
        return s * (1.0 - h_r / h_m) - 2.0 * (c_l - np.sqrt(g * h_m))

    lo, hi = c_r * (1 + 1e-12), 2.0 * c_l + c_r
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if residual(mid) > 0.0:
            hi = mid
        else:
            lo = mid
    s = 0.5 * (lo + hi)
    h_m = 0.5 * h_r * (np.sqrt(1.0 + 8.0 * s * s / (c_r * c_r)) - 1.0)
    return float(h_m), float(s * (1.0 - h_r / h_m)), float(s)


def stoker(
    x: np.ndarray, t: float, h_l: float, h_r: float, x0: float = 0.0, g: float = G
) -> tuple[np.ndarray, np.ndarray]:
    """Depth and velocity of Stoker's dam break at time ``t``."""
    h_m, u_m, s = stoker_state(h_l, h_r, g)
    c_l, c_m = np.sqrt(g * h_l), np.sqrt(g * h_m)
    xi = (np.asarray(x, float) - x0) / t
    h = np.full_like(xi, h_r)
    u = np.zeros_like(xi)
    left = xi < -c_l
    fan = (xi >= -c_l) & (xi < u_m - c_m)
    plateau = (xi >= u_m - c_m) & (xi < s)
    h[left] = h_l
    h[fan] = (2 * c_l - xi[fan]) ** 2 / (9 * g)
    u[fan] = 2.0 / 3.0 * (c_l + xi[fan])
    h[plateau] = h_m
    u[plateau] = u_m
    return h, u


def thacker_planar(
    x: np.ndarray,
    y: np.ndarray,
    t: float,
    a: float = 1.0,
    h0: float = 0.1,
    eta: float = 0.5,
    center: tuple[float, float] = (2.0, 2.0),
    g: float = G,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Thacker's planar oscillation in the paraboloid :math:`z = -h_0 (1 - r^2/a^2)`.

    .. math::

        \\eta_s = \\frac{\\eta h_0}{a^2}\\big(2 X \\cos\\omega t + 2 Y \\sin\\omega t - \\eta\\big),
        \\quad h = \\max(0, \\eta_s - z), \\quad
        u = -\\eta\\omega\\sin\\omega t, \\; v = \\eta\\omega\\cos\\omega t,

    with :math:`X = x - x_c`, :math:`Y = y - y_c`, :math:`\\omega = \\sqrt{2 g h_0}/a`.
    Returns (surface, depth, u, v).
    """
    om = np.sqrt(2 * g * h0) / a
    X = np.asarray(x, float) - center[0]
    Y = np.asarray(y, float) - center[1]
    z = -h0 * (1.0 - (X * X + Y * Y) / (a * a))
    surf = eta * h0 / (a * a) * (2 * X * np.cos(om * t) + 2 * Y * np.sin(om * t) - eta)
    h = np.maximum(surf - z, 0.0)
    u = np.full_like(X, -eta * om * np.sin(om * t))
    v = np.full_like(X, eta * om * np.cos(om * t))
    return surf, h, u, v


def thacker_period(a: float = 1.0, h0: float = 0.1, g: float = G) -> float:
    """Period :math:`2\\pi a / \\sqrt{2 g h_0}` of Thacker's planar oscillation."""
    return float(2 * np.pi * a / np.sqrt(2 * g * h0))


def mangeney(
    s: np.ndarray, t: float, h0: float, theta_deg: float, delta_deg: float, g: float = 9.81
) -> tuple[np.ndarray, np.ndarray]:
    """Granular dam break on an incline (Mangeney et al. 2000), slope-aligned.

    Normal thickness and along-slope speed at abscissa ``s`` and time ``t`` > 0
    for a reservoir of thickness ``h0`` on s < 0 released at t = 0, with
    :math:`c_0 = \\sqrt{g h_0 \\cos\\theta}` and
    :math:`m = g\\sin\\theta - g\\cos\\theta\\tan\\delta`:

    * :math:`h = h_0,\\ u = m t` for :math:`s < s_A = -c_0 t + m t^2/2`;
    * :math:`h = (2 c_0 - s/t + m t/2)^2 / (9 g\\cos\\theta)`,
      :math:`u = \\tfrac23 (c_0 + s/t + m t)` for :math:`s_A < s < s_B = 2 c_0 t + m t^2/2`;
    * :math:`h = 0` beyond.
    """
    s = np.asarray(s, float)
    th = np.radians(theta_deg)
    c0 = np.sqrt(g * h0 * np.cos(th))
    m = g * np.sin(th) - g * np.cos(th) * np.tan(np.radians(delta_deg))
    sa = -c0 * t + 0.5 * m * t * t
    sb = 2.0 * c0 * t + 0.5 * m * t * t
    fan = (s > sa) & (s < sb)
    h = np.where(s <= sa, h0, 0.0)
    u = np.where(s <= sa, m * t, 0.0)
    h = np.where(fan, (2.0 * c0 - s / t + 0.5 * m * t) ** 2 / (9.0 * g * np.cos(th)), h)
    u = np.where(fan, (2.0 / 3.0) * (c0 + s / t + m * t), u)
    return h, u
