"""Rotations and rigid motions as vectors: the exponential and logarithm maps of SO(3) and SE(3).

A twist is (v, ω): the body-frame velocity and angular rate of a motion over unit time, so that a motion
at steady velocity for `dt` is `se3_exp(dt * twist)`; the odometry adds camera and LiDAR motions in it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


def log_rotation(r: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) → axis × angle (..., 3)."""
    cos = np.clip((np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    w = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1)
    sin = np.sin(angle)
    scale = np.where(sin > 1e-9, angle / (2.0 * np.where(sin > 1e-9, sin, 1.0)), 0.5)
    return w * scale[..., None]


def skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) → the cross-product matrices (..., 3, 3)."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = np.zeros_like(x)
    return np.stack([np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], -2)


def exp_rotation(v: np.ndarray) -> np.ndarray:
    """Axis × angle (..., 3) → rotation matrices (..., 3, 3) (Rodrigues)."""
    angle = np.linalg.norm(v, axis=-1)
    safe = np.where(angle > 1e-12, angle, 1.0)
    cross = skew(v / safe[..., None])
    s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    eye = np.broadcast_to(np.eye(3), cross.shape)
    out = eye + s * cross + (1 - c) * (cross @ cross)
    return np.where((angle > 1e-12)[..., None, None], out, eye)


def _exp_and_jacobian(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """exp(φ) and SO(3)'s left Jacobian V(φ) (the translation of se3_exp((ρ, φ)) is V ρ) of one rotation
    vector, without the batch machinery (`se3_exp` and `se3_log` take one at a time)."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    theta2 = x * x + y * y + z * z
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    kk = k @ k
    if theta2 < 1e-12:
        return np.eye(3) + k + 0.5 * kk, np.eye(3) + 0.5 * k + kk / 6.0
    theta = np.sqrt(theta2)
    s, c = np.sin(theta), np.cos(theta)
    a, b = (1 - c) / theta2, (theta - s) / (theta2 * theta)
    return np.eye(3) + (s / theta) * k + a * kk, np.eye(3) + a * k + b * kk


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """A twist (v, ω) (6,) → the 4×4 motion."""
    xi = np.asarray(xi, np.float64)
    out = np.eye(4)
    out[:3, :3], v = _exp_and_jacobian(xi[3:])
    out[:3, 3] = v @ xi[:3]
    return out


def se3_exp_many(xi: np.ndarray) -> np.ndarray:
    """Twists (K, 6) → their motions (K, 4, 4), `se3_exp` of each at once (the numpy reference of the
    odometry solver's residuals takes seven at a time)."""
    xi = np.asarray(xi, np.float64).reshape(-1, 6)
    k = skew(xi[:, 3:])
    kk = k @ k
    theta2 = np.einsum("ki,ki->k", xi[:, 3:], xi[:, 3:])
    small = theta2 < 1e-12
    t2 = np.where(small, 1.0, theta2)
    theta = np.sqrt(t2)
    s, c = np.sin(theta), np.cos(theta)
    a = np.where(small, 0.5, (1 - c) / t2)[:, None, None]
    rot = np.where(small, 1.0, s / theta)[:, None, None]
    b = ((theta - s) / (t2 * theta))[:, None, None]
    v = np.eye(3) + a * k + np.where(small[:, None, None], kk / 6.0, b * kk)  # as `se3_exp` sums it
    out = np.broadcast_to(np.eye(4), (len(xi), 4, 4)).copy()
    out[:, :3, :3] = np.eye(3) + rot * k + a * kk
    out[:, :3, 3] = (v @ xi[:, :3, None])[..., 0]
    return out


@njit(cache=True, nogil=True)
def se3_exp_into(xi, out):
    """`se3_exp` of one twist (6,) into `out` (4, 4), for numba kernels: summed as `se3_exp_many` (its numpy
    reference) sums it."""
    x, y, z = xi[3], xi[4], xi[5]
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    kk = k @ k
    theta2 = x * x + y * y + z * z
    if theta2 < 1e-12:
        a, rot = 0.5, 1.0
        v = np.eye(3) + a * k + kk / 6.0
    else:
        theta = math.sqrt(theta2)
        s, c = math.sin(theta), math.cos(theta)
        a, rot = (1 - c) / theta2, s / theta
        v = np.eye(3) + a * k + ((theta - s) / (theta2 * theta)) * kk
    r = np.eye(3) + rot * k + a * kk
    for i in range(3):
        for j in range(3):
            out[i, j] = r[i, j]
        out[i, 3] = v[i, 0] * xi[0] + v[i, 1] * xi[1] + v[i, 2] * xi[2]
        out[3, i] = 0.0
    out[3, 3] = 1.0


def se3_log(m: np.ndarray) -> np.ndarray:
    """A 4×4 motion → its twist (v, ω) (6,), the inverse of `se3_exp`."""
    m = np.asarray(m, np.float64)
    phi = log_rotation(m[:3, :3])
    return np.concatenate([np.linalg.solve(_exp_and_jacobian(phi)[1], m[:3, 3]), phi])
