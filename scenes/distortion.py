"""Lens model: full pinhole K plus Brown-Conrady distortion, as OpenCV defines it (docs/tof.md, "Lens").

Normalised (unit-z) camera coordinates (x, y) = (X/Z, Y/Z) are distorted by

    r2 = x^2 + y^2
    radial = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)
    x_d = x radial + 2 p1 x y + p2 (r2 + 2 x^2)
    y_d = y radial + p1 (r2 + 2 y^2) + 2 p2 x y

and mapped to pixels by K: u = fx x_d + s y_d + cx, v = fy y_d + cy. The coefficient vector is
OpenCV's order (k1, k2, p1, p2[, k3[, k4, k5, k6]]): 0, 4, 5 or 8 entries; () means no distortion.

Pixel convention (this project, scenes/frame.py): the ray through pixel (c, r)'s centre lands at
continuous coordinates (c + 0.5, r + 0.5). OpenCV puts pixel centres at integers, so a K from
`cv2.calibrateCamera` becomes this project's K by adding 0.5 to cx and cy (`k_from_opencv`).

Undistortion inverts the map numerically (Newton on the 2x2 system, started from the distorted
point), so project -> undistort returns the original rays to ~1e-12 wherever the distortion is
invertible; a point where it does not converge (a coefficient set that folds the image over
within the field of view) raises ValueError naming the coefficients.
"""

from __future__ import annotations

import math

import numpy as np

VALID_LENGTHS = (0, 4, 5, 8)


def check_distortion(coeffs, where: str = "distortion") -> tuple[float, ...]:
    """Validated coefficient tuple (k1, k2, p1, p2[, k3[, k4, k5, k6]]), padded to 8 entries, or ()
    for none. Raises ValueError naming `where` for a wrong length or a non-finite value."""
    c = tuple(float(v) for v in (coeffs or ()))
    if len(c) not in VALID_LENGTHS:
        raise ValueError(f"{where}: Brown-Conrady coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]]) must have "
                         f"0, 4, 5 or 8 entries, got {len(c)}")
    if not all(math.isfinite(v) for v in c):
        raise ValueError(f"{where}: coefficients must be finite, got {c}")
    if not any(c):
        return ()
    return c + (0.0,) * (8 - len(c))


def k_from_opencv(K_cv: np.ndarray) -> np.ndarray:
    """An OpenCV K (pixel centres at integers) as this project's K (pixel centres at +0.5)."""
    K = np.array(K_cv, np.float64, copy=True)
    K[0, 2] += 0.5
    K[1, 2] += 0.5
    return K


def distort(x: np.ndarray, y: np.ndarray, coeffs) -> tuple[np.ndarray, np.ndarray]:
    """Distorted normalised coordinates (x_d, y_d) of undistorted (x, y) (any broadcastable shapes)."""
    c = check_distortion(coeffs)
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    if not c:
        return x, y
    k1, k2, p1, p2, k3, k4, k5, k6 = c
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xy = x * y
    return (x * radial + 2 * p1 * xy + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * xy)


def _jacobian(x, y, c):
    """d(x_d, y_d)/d(x, y) of `distort`, analytic (c: 8 padded coefficients)."""
    k1, k2, p1, p2, k3, k4, k5, k6 = c
    r2 = x * x + y * y
    num = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
    dnum = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d num / d r2
    dden = k4 + r2 * (2 * k5 + 3 * k6 * r2)
    radial = num / den
    drad = (dnum * den - num * dden) / (den * den)  # d radial / d r2
    # d r2/dx = 2x, d r2/dy = 2y
    jxx = radial + x * drad * 2 * x + 2 * p1 * y + p2 * 6 * x
    jxy = x * drad * 2 * y + 2 * p1 * x + p2 * 2 * y
    jyx = y * drad * 2 * x + p1 * 2 * x + 2 * p2 * y
    jyy = radial + y * drad * 2 * y + p1 * 6 * y + 2 * p2 * x
    return jxx, jxy, jyx, jyy


def undistort(xd: np.ndarray, yd: np.ndarray, coeffs, iterations: int = 20,
              tol: float = 1e-13, start: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalised (x, y) whose `distort` is (xd, yd): Newton iterations from (xd, yd), or
    from `start` (a close guess, e.g. interpolated from a grid: then one or two iterations suffice).
    Raises ValueError where it fails to converge (the distortion folds over there)."""
    c = check_distortion(coeffs)
    xd = np.asarray(xd, np.float64)
    yd = np.asarray(yd, np.float64)
    if not c:
        return xd, yd
    if start is None:
        x, y = xd.copy(), yd.copy()
    else:
        x, y = (np.array(a, np.float64) for a in np.broadcast_arrays(*start))
    for _ in range(iterations):
        fx, fy = distort(x, y, c)
        ex, ey = fx - xd, fy - yd
        if float(np.max(np.abs(ex), initial=0)) < tol and float(np.max(np.abs(ey), initial=0)) < tol:
            break
        jxx, jxy, jyx, jyy = _jacobian(x, y, c)
        det = jxx * jyy - jxy * jyx
        with np.errstate(divide="ignore", invalid="ignore"):
            dx = (jyy * ex - jxy * ey) / det
            dy = (jxx * ey - jyx * ex) / det
        x = x - dx
        y = y - dy
    fx, fy = distort(x, y, c)
    err = np.hypot(fx - xd, fy - yd)
    if not np.all(np.isfinite(err)) or float(np.max(err, initial=0)) > 1e-9:
        bad = int(np.count_nonzero(~(err <= 1e-9)))
        raise ValueError(f"distortion {c}: undistortion does not converge for {bad} point(s); the coefficients fold "
                         f"the image over (not invertible) in that region")
    return x, y


def project(points_cam: np.ndarray, K: np.ndarray, coeffs=()) -> tuple[np.ndarray, np.ndarray]:
    """Project camera-frame points (N, 3) to continuous pixel coordinates (N, 2) through K and the
    distortion (pixel-centre convention above); returns (uv, z). Points with z <= 0 give inf/nan."""
    p = np.asarray(points_cam, np.float64)
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = p[:, 0] / z, p[:, 1] / z
    xd, yd = distort(x, y, coeffs)
    K = np.asarray(K, np.float64)
    uv = np.stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]], axis=1)
    return uv, z


def unproject(uv: np.ndarray, K: np.ndarray, coeffs=()) -> np.ndarray:
    """Unit-z rays (N, 3) (x, y, 1) through continuous pixel coordinates `uv` (N, 2)."""
    uv = np.asarray(uv, np.float64)
    K = np.asarray(K, np.float64)
    yd = (uv[:, 1] - K[1, 2]) / K[1, 1]
    xd = (uv[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    x, y = undistort(xd, yd, coeffs)
    return np.stack([x, y, np.ones_like(x)], axis=1)


def image_border(width: int, height: int) -> np.ndarray:
    """Continuous coordinates (N, 2) along the outer edge of the image, [0, W] x [0, H], every half
    pixel and at the corners, plus its centre: where a lens's fold-over shows first (distortion grows
    with the radius), and as far out as any sample of a pixel (c + xi, r + xi, xi in [0, 1)) can lie."""
    u = np.linspace(0.0, float(width), 2 * int(width) + 1)
    v = np.linspace(0.0, float(height), 2 * int(height) + 1)
    ring = [np.stack([u, np.zeros_like(u)], 1), np.stack([u, np.full_like(u, float(height))], 1),
            np.stack([np.zeros_like(v), v], 1), np.stack([np.full_like(v, float(width)), v], 1)]
    return np.concatenate(ring + [np.array([[width / 2.0, height / 2.0]])])


def pixel_ray_grid(K: np.ndarray, width: int, height: int, coeffs=()) -> tuple[np.ndarray, np.ndarray]:
    """Unit-z ray components (x, y), each (H, W) float64, through every pixel centre of a distorted
    camera (the undistorted direction the pixel looks along)."""
    u = np.arange(width, dtype=np.float64) + 0.5
    v = np.arange(height, dtype=np.float64) + 0.5
    uu, vv = np.meshgrid(u, v)
    r = unproject(np.stack([uu.ravel(), vv.ravel()], axis=1), K, coeffs)
    return r[:, 0].reshape(height, width), r[:, 1].reshape(height, width)


def distorted_points(points_cam: np.ndarray, coeffs) -> np.ndarray:
    """Points (N, 3) moved along their image plane so that a *pinhole* projection with the same K
    lands where the distorted camera images them: (x_d z, y_d z, z). Lets a pinhole z-buffer
    (sensors.geometry.zbuffer_splat) serve a distorted camera unchanged."""
    p = np.asarray(points_cam, np.float64)
    if not check_distortion(coeffs):
        return p
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xd, yd = distort(p[:, 0] / z, p[:, 1] / z, coeffs)
    return np.stack([xd * z, yd * z, z], axis=1)
