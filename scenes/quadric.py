"""Exact ray intersection with the analytic shapes of a `Scene`: spheres and closed cylinders.

Object frame (a shape's `pose` maps it to the world; affine, so a scaled pose works too):
- sphere: |q| = r, r = size[0];
- cylinder: side x^2 + y^2 = r^2 for |z| <= h / 2, plus the caps z = +-h / 2 with x^2 + y^2 <= r^2
  (r = size[0], h = size[2]): a closed solid, as `scenes.mesh` tessellates it.

The world ray p(t) = o + t d maps to q(t) = A o + b + t A d with (A, b) the world-to-object map, so
the same t solves the object-space problem (no renormalisation). The first root t > `T_MIN` is the
hit; the normal is the object-space gradient taken back to the world with A^T (the inverse
transpose of the pose), unit length, pointing out of the solid. Double precision throughout.

Used by the renderer's ray queries (`datagen.mitsuba.merged`), where a tessellated proxy that
encloses the shape finds the candidate and this function gives the exact hit.
"""

from __future__ import annotations

import numpy as np

SPHERE, CYLINDER = 1, 2  # kind codes (0: not a quadric)
T_MIN = 1e-9  # metres: roots closer than this to the origin are the surface the ray starts on


def _first_root(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both roots of a t^2 + b t + c = 0 (nan where none), ordered, computed stably."""
    disc = b * b - 4.0 * a * c
    ok = (disc >= 0.0) & (a > 1e-300)
    sq = np.sqrt(np.where(ok, disc, 0.0))
    qq = -0.5 * (b + np.copysign(sq, b))
    a_safe = np.where(ok, a, 1.0)
    q_safe = np.where(qq != 0.0, qq, 1e-300)
    r0, r1 = qq / a_safe, c / q_safe
    lo, hi = np.minimum(r0, r1), np.maximum(r0, r1)
    return np.where(ok, lo, np.nan), np.where(ok, hi, np.nan)


def intersect(kind: np.ndarray, A: np.ndarray, b: np.ndarray, radius: np.ndarray, half_height: np.ndarray,
              o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First hit of N rays with N analytic shapes (one shape per ray).

    kind (N,) SPHERE / CYLINDER; A (N, 3, 3), b (N, 3): world-to-object maps; radius, half_height (N,)
    metres; o, d (N, 3) world rays (d need not be unit: t is in units of |d|).
    Returns t (N,) float64 (inf where the ray misses) and the outward unit normal (N, 3), world."""
    kind = np.asarray(kind)
    q0 = np.einsum("nij,nj->ni", A, o) + b
    dq = np.einsum("nij,nj->ni", A, d)
    cyl = kind == CYLINDER
    r2 = radius * radius
    # the curved surface: sphere |q|^2 = r^2, cylinder side q_x^2 + q_y^2 = r^2
    w = np.where(cyl[:, None], np.array([1.0, 1.0, 0.0]), 1.0)
    qa = np.einsum("ni,ni->n", dq * w, dq)
    qb = 2.0 * np.einsum("ni,ni->n", q0 * w, dq)
    qc = np.einsum("ni,ni->n", q0 * w, q0) - r2
    t_lo, t_hi = _first_root(qa, qb, qc)
    t_side = np.full(len(kind), np.inf)
    for t_root in (t_hi, t_lo):  # the smaller valid root wins (written last)
        z = q0[:, 2] + t_root * dq[:, 2]
        valid = (t_root > T_MIN) & (~cyl | (np.abs(z) <= half_height))
        t_side = np.where(valid, t_root, t_side)
    t = t_side
    n_obj = q0 + np.where(np.isfinite(t), t, 0.0)[:, None] * dq
    n_obj = n_obj * w
    # cylinder caps: z = +-h/2 inside the rim
    if cyl.any():
        for sign in (-1.0, 1.0):
            with np.errstate(divide="ignore", invalid="ignore"):
                tc = (sign * half_height - q0[:, 2]) / dq[:, 2]
            pc = q0 + np.where(np.isfinite(tc), tc, 0.0)[:, None] * dq
            valid = cyl & np.isfinite(tc) & (tc > T_MIN) & (pc[:, 0] ** 2 + pc[:, 1] ** 2 <= r2) & (tc < t)
            t = np.where(valid, tc, t)
            n_obj = np.where(valid[:, None], np.array([0.0, 0.0, sign]), n_obj)
    nw = np.einsum("nji,nj->ni", A, n_obj)  # A^T n
    nw /= np.maximum(np.linalg.norm(nw, axis=1, keepdims=True), 1e-300)
    return t, nw
