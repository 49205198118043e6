"""Reflective walls by mirror ghosts.

A wall is a point in 1D or a polyline in 2D.  Particles within one kernel
support of a wall get a mirror image on the other side carrying the same
depth, volume, smoothing length and free-surface elevation, with the normal
velocity reversed.  The free-surface gradient across the wall is then zero
(the reflective condition :math:`\\partial\\eta/\\partial n = 0`) and the
artificial viscosity between a particle and its own image stops it.  A
particle that still crosses a wall during a step is reflected specularly.

Side convention: in 1D the fluid is on the side of the wall where the middle
of the terrain extent lies; in 2D the fluid is on the left of each segment's
direction (a counter-clockwise polygon holds the fluid inside).
At a corner, images of images across the other wall fill the diagonal region.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GHOST_STRIDE = np.int64(1) << np.int64(36)  # ghost gid = gid + code(walls) * stride


@dataclass
class Segment:
    """A straight wall piece: start point, unit tangent, inward unit normal, length."""

    p0: np.ndarray
    t: np.ndarray
    n: np.ndarray
    length: float


class Walls:
    """All reflective walls of a scene."""

    def __init__(self, walls, dim: int, extent):
        self.dim = dim
        self.segments: list[Segment] = []
        for wall in walls:
            pts = np.asarray(wall.points, float)
            if dim == 1:
                mid = 0.5 * (extent[0][0] + extent[0][1])
                side = 1.0 if mid > pts[0, 0] else -1.0
                self.segments.append(Segment(pts[0], np.zeros(1), np.array([side]), 0.0))
            else:
                for a, b in zip(pts[:-1], pts[1:]):
                    d = b - a
                    length = float(np.hypot(*d))
                    t = d / length
                    self.segments.append(Segment(a, t, np.array([-t[1], t[0]]), length))

    def __len__(self) -> int:
        return len(self.segments)

    def _near(self, seg: Segment, x: np.ndarray, reach: float):
        dist = (x - seg.p0) @ seg.n
        mask = (dist >= 0.0) & (dist < reach)
        if self.dim == 2:
            s = (x - seg.p0) @ seg.t
            mask &= (s > -reach) & (s < seg.length + reach)
        return mask, dist

    def _mirror(self, w: int, g: dict[str, np.ndarray], dist: np.ndarray) -> dict:
        seg = self.segments[w]
        g["x"] = g["x"] - 2.0 * dist[:, None] * seg.n
        g["v"] = g["v"] - 2.0 * (g["v"] @ seg.n)[:, None] * seg.n
        return g

    def ghosts(self, fields: dict[str, np.ndarray], reach: float) -> dict[str, np.ndarray]:
        """Mirror images of particles within ``reach`` of a wall.

        ``fields`` holds at least gid, x and v; all other fields are copied.
        Images of images across a second wall fill the corners (in 2D).
        Ghost ids encode (source gid, walls): unique and the same on every rank.
        """
        nseg = len(self.segments)
        parts = []
        for a, seg in enumerate(self.segments):
            mask, dist = self._near(seg, fields["x"], reach)
            if not mask.any():
                continue
            g = self._mirror(a, {k: v[mask].copy() for k, v in fields.items()}, dist[mask])
            g["gid"] = g["gid"] + (a + 1) * GHOST_STRIDE
            parts.append(g)
            if self.dim == 1:
                continue
            for b, other in enumerate(self.segments):
                if b <= a:  # each corner image once: across the lower-numbered wall first
                    continue
                m2, d2 = self._near(other, g["x"], reach)
                if not m2.any():
                    continue
                g2 = self._mirror(b, {k: v[m2].copy() for k, v in g.items()}, d2[m2])
                g2["gid"] = g2["gid"] + (b + 1) * (nseg + 1) * GHOST_STRIDE
                parts.append(g2)
        if not parts:
            return {k: a[:0] for k, a in fields.items()}
        return {k: np.concatenate([p[k] for p in parts]) for k in fields}

    def reflect(self, x_old: np.ndarray, x: np.ndarray, v: np.ndarray) -> None:
        """Reflect, in place, particles that crossed a wall between ``x_old`` and ``x``."""
        for seg in self.segments:
            d_old = (x_old - seg.p0) @ seg.n
            d_new = (x - seg.p0) @ seg.n
            crossed = (d_old >= 0.0) & (d_new < 0.0)
            if self.dim == 2 and crossed.any():
                frac = d_old / np.where(crossed, d_old - d_new, 1.0)
                hit = x_old + frac[:, None] * (x - x_old)
                s = (hit - seg.p0) @ seg.t
                crossed &= (s >= 0.0) & (s <= seg.length)
            if crossed.any():
                x[crossed] -= 2.0 * d_new[crossed, None] * seg.n
                vn = v[crossed] @ seg.n
                v[crossed] -= 2.0 * vn[:, None] * seg.n
