"""Numba kernel of `calib.camera.undistort` for whole images (the simulator casts a ray through every pixel of
every camera); `calib.camera.undistort(..., backend="numpy")` is its reference, which tests compare.

A loop is the natural form: each point converges on its own, most in a few iterations, the corners of a wide
lens in more, where the vectorised reference runs every point for the worst one's count.
"""

from __future__ import annotations

import math

from numba import njit

FIXED_POINT_STEPS = 50
FIXED_POINT_TOL = 1e-9  # then Newton: quadratic from there


@njit(cache=True, nogil=True, error_model="numpy")
def undistort_pinhole(target, c, newton_steps, out):
    """Normalised distorted (N, 2) → undistorted (N, 2) for OpenCV's pinhole model, `c` = (k1, k2, p1, p2, k3,
    k4, k5, k6): OpenCV's fixed-point iteration until it stops moving, then Newton steps on the forward model
    with its exact Jacobian."""
    k1, k2, p1, p2, k3, k4, k5, k6 = c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]
    for i in range(target.shape[0]):
        xd, yd = target[i, 0], target[i, 1]
        x, y = xd, yd
        for _ in range(FIXED_POINT_STEPS):
            r2 = x * x + y * y
            icdist = (1.0 + ((k6 * r2 + k5) * r2 + k4) * r2) / (1.0 + ((k3 * r2 + k2) * r2 + k1) * r2)
            if icdist < 0.0:
                x, y = xd, yd
                break
            dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
            nx = (xd - dx) * icdist
            ny = (yd - dy) * icdist
            step = abs(nx - x) + abs(ny - y)
            x, y = nx, ny
            if step < FIXED_POINT_TOL:
                break
        for _ in range(newton_steps):
            r2 = x * x + y * y
            num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
            radial = num / den
            slope = ((k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)) * den - num * (k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2))) / (
                den * den)  # d radial / d r²
            fx = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
            fy = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
            a = radial + 2.0 * x * x * slope + 2.0 * p1 * y + 6.0 * p2 * x  # ∂x_d/∂x
            b = 2.0 * x * y * slope + 2.0 * p1 * x + 2.0 * p2 * y  # ∂x_d/∂y
            cc = 2.0 * x * y * slope + 2.0 * p1 * x + 2.0 * p2 * y  # ∂y_d/∂x
            d = radial + 2.0 * y * y * slope + 6.0 * p1 * y + 2.0 * p2 * x  # ∂y_d/∂y
            det = a * d - b * cc
            if det == 0.0 or not math.isfinite(det):
                break
            x -= (fx * d - fy * b) / det
            y -= (a * fy - cc * fx) / det
        out[i, 0] = x
        out[i, 1] = y
