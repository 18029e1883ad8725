"""Putting the SfM reconstruction into the LiDAR's world: hand–eye calibration, then registration.

SfM knows the camera motion up to scale, the LiDAR knows the rig motion in metres (`lidar_motion`). Between
the first hold and hold k the rig moved by D_k in the LiDAR world and by D'_k in the SfM world, with
D_k = G D'_k G⁻¹ for the similarity G (scale s, rotation R, translation t) taking SfM coordinates into the
LiDAR world: R maps D'_k's rotation axes and translations onto D_k's, s is the ratio of the translations,
and t follows from t_k = (I − R_k) t + s R t'_k (AX = XB, solved for all holds at once by least squares).
With the small turns of a calibration capture t is weak (a 10° turn turns 1 cm of odometry error into 6 cm),
so t is taken from the starting rig's camera positions when given. The SfM points are then registered to
the first hold's LiDAR surfaces (robust point-to-plane with scale), which fixes what the motion could not.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from scipy.optimize import least_squares

from .camera import rotation
from .sfm import SfmModel
from .surfaces import SurfaceMap, align_point_to_plane


def rotvec(r: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.asarray(r, np.float64))[0].ravel()


def kabsch(a: np.ndarray, b: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Rotation R minimising Σ w |b − R a|² over vectors (N, 3)."""
    w = np.ones(len(a)) if w is None else w
    h = (a * w[:, None]).T @ b
    u, _s, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ np.diag([1, 1, d]) @ u.T


def average_rotation(rs: list[np.ndarray]) -> np.ndarray:
    """The rotation nearest the mean of rotations (chordal L2)."""
    u, _s, vt = np.linalg.svd(np.sum(rs, axis=0))
    r = u @ vt
    return r if np.linalg.det(r) > 0 else u @ np.diag([1, 1, -1]) @ vt


def mean_transform(transforms: list[np.ndarray]) -> np.ndarray:
    """The mean of 4×4 rigid transforms: their rotations averaged (`average_rotation`), translations meaned."""
    m = np.eye(4)
    m[:3, :3] = average_rotation([x[:3, :3] for x in transforms])
    m[:3, 3] = np.mean([x[:3, 3] for x in transforms], axis=0)
    return m


def sfm_rig_motions(model: SfmModel, holds: list[int]) -> dict[int, np.ndarray]:
    """D'_k (SfM world) for every hold k seen with the first hold by the same camera: sfm_from_cam(k) ·
    cam_from_sfm(first), averaged over cameras (the rig is rigid, so all cameras moved alike)."""
    first = holds[0]
    out = {}
    for k in holds[1:]:
        moves = []
        for cam in model.cameras:
            a, b = model.image(cam, first), model.image(cam, k)
            if a is None or b is None:
                continue
            moves.append(np.linalg.inv(model.cam_from_world[b]) @ model.cam_from_world[a])
        if moves:
            out[k] = mean_transform(moves)
    return out


def hand_eye(lidar: Mapping[int, np.ndarray], sfm: Mapping[int, np.ndarray], t_guess: np.ndarray | None = None,
             t_sigma: float = 0.05) -> tuple[np.ndarray, float, dict]:
    """G (4×4 similarity, s·R | t) with D_k = G D'_k G⁻¹ for the holds both know; `t_guess` (the translation
    expected from the starting rig) stands in for t where the turns cannot fix it."""
    ks = sorted(set(lidar) & set(sfm))
    if len(ks) < 2:
        from .extrinsics import ExtrinsicError

        raise ExtrinsicError(f"hand–eye calibration needs the rig at 3 or more distinct poses; the LiDAR and SfM "
                         f"share {len(ks) + 1}")
    rl = np.array([rotvec(lidar[k][:3, :3]) for k in ks])
    rs = np.array([rotvec(sfm[k][:3, :3]) for k in ks])
    tl = np.array([lidar[k][:3, 3] for k in ks])
    ts = np.array([sfm[k][:3, 3] for k in ks])
    s0 = float(np.linalg.norm(tl, axis=1).sum() / max(np.linalg.norm(ts, axis=1).sum(), 1e-12))
    # rotation axes and translation directions, both mapped by R (translations scaled to radians' weight)
    scale_t = np.linalg.norm(rl, axis=1).mean() / max(np.linalg.norm(tl, axis=1).mean(), 1e-9)
    r0 = kabsch(np.vstack([rs, ts * s0 * scale_t]), np.vstack([rl, tl * scale_t]))
    t0 = np.zeros(3) if t_guess is None else np.asarray(t_guess, np.float64)
    prior = 0.0 if t_guess is None else 1.0 / t_sigma  # a prior on t when the starting rig gives one

    def resid(x: np.ndarray) -> np.ndarray:
        r, s, t = rotation(x[:3]) @ r0, np.exp(x[3]), x[4:7]
        out = []
        for k in range(len(ks)):
            rk = lidar[ks[k]][:3, :3]
            out.append((tl[k] - (np.eye(3) - rk) @ t - s * r @ ts[k]) / 0.01)  # 1 cm of odometry
            out.append((rl[k] - r @ rs[k]) / np.radians(0.3))  # 0.3° of odometry
        out.append((t - t0) * prior)
        return np.concatenate(out)

    sol = least_squares(resid, np.concatenate([np.zeros(3), [np.log(s0)], t0]), loss="soft_l1", f_scale=3.0)
    g = np.eye(4)
    g[:3, :3] = np.exp(sol.x[3]) * rotation(sol.x[:3]) @ r0
    g[:3, 3] = sol.x[4:7]
    r_res = np.degrees(np.linalg.norm((rl - (g[:3, :3] / np.exp(sol.x[3]) @ rs.T).T), axis=1))
    return g, float(np.exp(sol.x[3])), {"holds": len(ks) + 1, "rotation_residual_deg": float(np.median(r_res))}


def camera_centres(model: SfmModel, hold: int) -> dict[str, np.ndarray]:
    """SfM-frame centres of the cameras' images at one hold."""
    out = {}
    for cam in model.cameras:
        i = model.image(cam, hold)
        if i is not None:
            t = model.cam_from_world[i]
            out[cam] = -t[:3, :3].T @ t[:3, 3]
    return out


def register_to_lidar(points: np.ndarray, surfaces: SurfaceMap, g: np.ndarray,
                      gaps: tuple[float, ...] = (0.8, 0.4, 0.2, 0.1, 0.05)) -> tuple[np.ndarray, float]:
    """G refined by robust point-to-plane registration (with scale) of SfM points to the LiDAR surfaces;
    returns (G, share of points within the last gap)."""
    g2, _scale, share = align_point_to_plane(points, surfaces, g, gaps=gaps, iterations=30, with_scale=True)
    return g2, share


def extrinsics_from_model(model: SfmModel, g: np.ndarray, hold: int) -> dict[str, np.ndarray]:
    """T_cam_lidar of every camera seen at `hold` (the world is the LiDAR at that hold): cam_from_sfm ·
    G⁻¹, with the SfM scale taken out so translations are metric."""
    s = float(np.cbrt(np.linalg.det(g[:3, :3])))
    g_inv = np.linalg.inv(g)
    out = {}
    for cam in model.cameras:
        i = model.image(cam, hold)
        if i is None:
            continue
        m = model.cam_from_world[i] @ g_inv  # cam (SfM units) from LiDAR world (metres), rotation scaled 1/s
        t = np.eye(4)
        t[:3, :3] = m[:3, :3] * s
        t[:3, 3] = m[:3, 3] * s
        out[cam] = t
    return out


def metric_poses(model: SfmModel, g: np.ndarray) -> np.ndarray:
    """(I, 4, 4) cam_from_world of every registered image in metres, the world being G's (the LiDAR's)."""
    s = float(np.cbrt(np.linalg.det(g[:3, :3])))
    out = model.cam_from_world @ np.linalg.inv(g)
    out[:, :3, :] *= s
    return out


def rig_poses(poses: np.ndarray, keys: list[tuple[str, int]], cam_from_lidar: Mapping[str, np.ndarray]
              ) -> dict[int, np.ndarray]:
    """lidar_from_world of each hold, averaged over the cameras that saw it: cam_from_lidar⁻¹ · cam_from_world."""
    by_hold: dict[int, list[np.ndarray]] = {}
    for (cam, hold), pose in zip(keys, poses):
        if cam in cam_from_lidar:
            by_hold.setdefault(hold, []).append(np.linalg.inv(cam_from_lidar[cam]) @ pose)
    return {hold: mean_transform(ms) for hold, ms in by_hold.items()}
