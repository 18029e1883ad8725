"""Bundle adjustment in the LiDAR's frame: every camera's mounting and intrinsics, against the LiDAR's surfaces.

The unknowns are each camera's `T_cam_lidar` and intrinsics, the rig's pose at every hold but the first
(the first hold's LiDAR frame is the world), and the SfM points; the measurements are every feature's
pixel (σ = 0.5 px) and, for points the LiDAR saw, their distance to the LiDAR surface (σ = 1 cm). The rig
is rigid — all cameras share each hold's pose — and the LiDAR surfaces fix what images alone leave free
(scale, and where the whole rig of cameras sits against the LiDAR). With a 96° lens, a camera rotation
moves points at the edge of the image twice as far as in the centre while a principal-point shift moves
all of them alike, so the principal point is refined here together with the rotation it trades against.

Points are associated with the surfaces again between rounds (nearest LiDAR point within a gap, inside the
LiDAR's vertical field of view), so wrong associations made from the starting guess do not stay. Solved by
Levenberg–Marquardt on the reduced camera system (the points eliminated by their 3×3 blocks, as bundle
adjusters do), with Huber weights; scipy's generic sparse solver needed minutes and still had not converged.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .camera import project
from .rig import CameraConfig
from .surfaces import SurfaceMap, anchor, small_transform

PIXEL_SIGMA = 0.5
SURFACE_SIGMA_M = 0.01
ROBUST_SCALE = 2.5  # residuals (in sigmas) beyond which the Huber loss grows linearly
# intrinsics refined: fx, fy, cx, cy, k1, k2 (pinhole) or fx, fy, cx, cy, k1, k2 (fisheye k1, k2)
N_INTRINSICS = 6
INTRINSIC_PRIOR = (0.01, 0.01, 15.0, 15.0, 0.05, 0.05)  # σ: fx, fy as a share; cx, cy px; k1, k2


@dataclass
class BAProblem:
    """What the adjustment works on. Images are (camera, hold); `hold_of_world` is the hold whose LiDAR
    frame is the world."""

    cameras: dict[str, CameraConfig]  # starting intrinsics
    keys: list[tuple[str, int]]
    obs_point: np.ndarray
    obs_image: np.ndarray
    obs_uv: np.ndarray
    points: np.ndarray  # (P, 3) world (metres)
    cam_from_lidar: dict[str, np.ndarray]  # starting mountings
    lidar_from_world: dict[int, np.ndarray]  # starting hold poses (the world hold: identity, fixed)
    world_hold: int
    fov_deg: tuple[float, float] = (-10.5, 10.5)  # the LiDAR's vertical field of view (+ margin)
    planes: list = field(default_factory=list)  # calib.surfaces.Plane: floor and ceiling, extended


@dataclass
class BAResult:
    cam_from_lidar: dict[str, np.ndarray]
    intrinsics: dict[str, tuple[np.ndarray, np.ndarray]]  # K, D
    lidar_from_world: dict[int, np.ndarray]
    points: np.ndarray
    reprojection_px: dict[str, float]  # RMS per camera
    anchored: int  # points tied to a LiDAR surface in the last round
    surface_rms_m: float
    rounds: list[dict] = field(default_factory=list)


def _intrinsic_vector(cam: CameraConfig) -> np.ndarray:
    k, d = cam.K, np.asarray(cam.D, np.float64)
    return np.array([k[0, 0], k[1, 1], k[0, 2], k[1, 2], d[0], d[1]])


def _apply_intrinsics(cam: CameraConfig, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k = cam.K.copy()
    k[0, 0], k[1, 1], k[0, 2], k[1, 2] = v[:4]
    d = np.asarray(cam.D, np.float64).copy()
    d[0], d[1] = v[4], v[5]
    return k, d


class _Layout:
    """Where each unknown sits in the parameter vector."""

    def __init__(self, p: BAProblem, refine_intrinsics: bool) -> None:
        self.cams = sorted(p.cameras)
        self.holds = sorted(h for h in p.lidar_from_world if h != p.world_hold)
        self.refine_intrinsics = refine_intrinsics
        n_i = N_INTRINSICS if refine_intrinsics else 0
        self.cam0 = 0
        self.intr0 = 6 * len(self.cams)
        self.hold0 = self.intr0 + n_i * len(self.cams)
        self.point0 = self.hold0 + 6 * len(self.holds)
        self.n_i = n_i
        self.size = self.point0 + 3 * len(p.points)
        self.cam_index = {c: i for i, c in enumerate(self.cams)}
        self.hold_index = {h: i for i, h in enumerate(self.holds)}


class _State:
    """The global unknowns (cameras, intrinsics, holds) as a vector, and the residuals they give."""

    def __init__(self, p: BAProblem, lay: _Layout) -> None:
        self.p, self.lay = p, lay
        self.base_cam = {c: p.cam_from_lidar[c].copy() for c in lay.cams}
        self.base_hold = {h: p.lidar_from_world[h].copy() for h in lay.holds}
        self.base_intr = {c: _intrinsic_vector(p.cameras[c]) for c in lay.cams}
        img_cam = np.array([lay.cam_index[c] for c, _ in p.keys])
        img_hold = np.array([lay.hold_index.get(h, -1) for _, h in p.keys])
        self.o_cam, self.o_hold = img_cam[p.obs_image], img_hold[p.obs_image]
        self.groups = [(ci, hi, np.flatnonzero((self.o_cam == ci) & (self.o_hold == hi)))
                       for ci in range(len(lay.cams)) for hi in range(-1, len(lay.holds))]
        self.groups = [g for g in self.groups if len(g[2])]
        self.n_global = lay.point0

    def initial(self) -> np.ndarray:
        g = np.zeros(self.n_global)
        for c in self.lay.cams:
            if self.lay.n_i:
                i = self.lay.intr0 + self.lay.n_i * self.lay.cam_index[c]
                g[i:i + self.lay.n_i] = self.base_intr[c]
        return g

    def unpack(self, g: np.ndarray):
        lay = self.lay
        cams = [small_transform(g[6 * i:6 * i + 6]) @ self.base_cam[c] for i, c in enumerate(lay.cams)]
        holds = [small_transform(g[lay.hold0 + 6 * i:lay.hold0 + 6 * i + 6]) @ self.base_hold[h]
                 for i, h in enumerate(lay.holds)]
        intr = [g[lay.intr0 + lay.n_i * i: lay.intr0 + lay.n_i * (i + 1)] if lay.n_i else self.base_intr[c]
                for i, c in enumerate(lay.cams)]
        return cams, holds, intr

    def reprojection(self, g: np.ndarray, pts: np.ndarray, only: set[int] | None = None,
                     out: np.ndarray | None = None) -> np.ndarray:
        """(O, 2) residuals in sigmas; with `only`, just the observation groups listed (others left as in out)."""
        cams, holds, intr = self.unpack(g)
        out = np.zeros((len(self.o_cam), 2)) if out is None else out.copy()
        for gi, (ci, hi, sel) in enumerate(self.groups):
            if only is not None and gi not in only:
                continue
            c = self.lay.cams[ci]
            k, d = _apply_intrinsics(self.p.cameras[c], intr[ci])
            t = cams[ci] if hi < 0 else cams[ci] @ holds[hi]
            xc = pts[self.p.obs_point[sel]] @ t[:3, :3].T + t[:3, 3]
            xc[:, 2] = np.maximum(xc[:, 2], 1e-3)
            out[sel] = (project(xc, k, d, self.p.cameras[c].model) - self.p.obs_uv[sel]) / PIXEL_SIGMA
        return out

    def prior(self, g: np.ndarray) -> np.ndarray:
        if not self.lay.n_i:
            return np.zeros(0)
        _cams, _holds, intr = self.unpack(g)
        out = []
        for ci, c in enumerate(self.lay.cams):
            b = self.base_intr[c]
            out.append((intr[ci] - b) / (np.array(INTRINSIC_PRIOR) * [b[0], b[1], 1, 1, 1, 1]))
        return np.concatenate(out)

    def groups_of_param(self, j: int) -> set[int]:
        lay = self.lay
        if j < lay.intr0:
            ci, hi = j // 6, None
        elif j < lay.hold0:
            ci, hi = (j - lay.intr0) // max(lay.n_i, 1), None
        else:
            ci, hi = None, (j - lay.hold0) // 6
        return {gi for gi, (c, h, _s) in enumerate(self.groups) if (ci is None or c == ci) and (hi is None or h == hi)}


def _huber_weights(norm: np.ndarray, c: float) -> np.ndarray:
    return np.where(norm <= c, 1.0, c / np.maximum(norm, 1e-12))


def _step_sizes(lay: _Layout) -> np.ndarray:
    h = np.full(lay.point0, 1e-6)
    for i in range(len(lay.cams)):
        if lay.n_i:
            h[lay.intr0 + lay.n_i * i: lay.intr0 + lay.n_i * i + 4] = 1e-4  # px
    return h


def _solve_round(state: _State, g: np.ndarray, pts: np.ndarray, anchor_idx: np.ndarray, anchor_p: np.ndarray,
                 anchor_n: np.ndarray, iterations: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Levenberg–Marquardt with the points eliminated (Schur complement): the reduced system has only the
    cameras', intrinsics' and holds' unknowns, so each step costs a small dense solve."""
    obs_pt = state.p.obs_point
    n_pts, n_g = len(pts), state.n_global
    steps = _step_sizes(state.lay)
    lam = 1e-3

    def cost_of(gv, pv):
        r = state.reprojection(gv, pv)
        nr = np.linalg.norm(r, axis=1)
        rho = np.where(nr <= ROBUST_SCALE, 0.5 * nr ** 2, ROBUST_SCALE * nr - 0.5 * ROBUST_SCALE ** 2)
        a = np.einsum("ij,ij->i", pv[anchor_idx] - anchor_p, anchor_n) / SURFACE_SIGMA_M
        ra = np.abs(a)
        rho_a = np.where(ra <= ROBUST_SCALE, 0.5 * a ** 2, ROBUST_SCALE * ra - 0.5 * ROBUST_SCALE ** 2)
        return float(rho.sum() + rho_a.sum() + 0.5 * np.sum(state.prior(gv) ** 2)), r, a

    cost, r, a = cost_of(g, pts)
    for _ in range(iterations):
        w = _huber_weights(np.linalg.norm(r, axis=1), ROBUST_SCALE)
        wa = _huber_weights(np.abs(a), ROBUST_SCALE)
        # Jacobian of the reprojection residuals with respect to the global unknowns (forward differences)
        jg = np.zeros((len(r), 2, n_g))
        for j in range(n_g):
            only = state.groups_of_param(j)
            if not only:
                continue
            gp = g.copy()
            gp[j] += steps[j]
            rp = state.reprojection(gp, pts, only, r)
            jg[:, :, j] = (rp - r) / steps[j]
        jx = np.zeros((len(r), 2, 3))
        for k in range(3):
            pp = pts.copy()
            pp[:, k] += 1e-6
            jx[:, :, k] = (state.reprojection(g, pp) - r) / 1e-6
        prior = state.prior(g)
        jprior = np.zeros((len(prior), n_g))
        for j in range(n_g):
            gp = g.copy()
            gp[j] += steps[j]
            jprior[:, j] = (state.prior(gp) - prior) / steps[j]
        wj = jg * w[:, None, None]
        # the contractions as matrix products (BLAS): the same sums, 5–10× faster than einsum's loops
        h_gg = wj.reshape(-1, n_g).T @ jg.reshape(-1, n_g) + jprior.T @ jprior
        b_g = np.einsum("okj,ok->j", wj, r) + jprior.T @ prior
        h_gx_obs = np.matmul(wj.transpose(0, 2, 1), jx)
        h_gx = np.zeros((n_pts, n_g, 3))
        np.add.at(h_gx, obs_pt, h_gx_obs)
        h_xx = np.zeros((n_pts, 3, 3))
        np.add.at(h_xx, obs_pt, np.einsum("okj,okl->ojl", jx * w[:, None, None], jx))
        b_x = np.zeros((n_pts, 3))
        np.add.at(b_x, obs_pt, np.einsum("okj,ok->oj", jx * w[:, None, None], r))
        na = anchor_n / SURFACE_SIGMA_M
        np.add.at(h_xx, anchor_idx, wa[:, None, None] * np.einsum("oi,oj->oij", na, na))
        np.add.at(b_x, anchor_idx, (wa * a)[:, None] * na)
        h_gx_rows = h_gx.transpose(1, 0, 2).reshape(n_g, -1)  # (global, point × axis)
        improved = False
        for _try in range(8):
            dg_h = h_gg + lam * np.diag(np.diag(h_gg) + 1e-9)
            dx_h = h_xx + lam * (np.einsum("ijj->ij", h_xx)[:, :, None] * np.eye(3) + 1e-9 * np.eye(3))
            inv_x = np.linalg.inv(dx_h)
            tmp = np.matmul(h_gx, inv_x).transpose(1, 0, 2).reshape(n_g, -1)  # H_gx H_xx⁻¹, as h_gx_rows
            s = dg_h - tmp @ h_gx_rows.T
            rhs = b_g - tmp @ b_x.reshape(-1)
            try:
                dg = -np.linalg.solve(s, rhs)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            dx = -np.einsum("pij,pj->pi", inv_x, b_x + np.matmul(dg, h_gx))
            new_cost, new_r, new_a = cost_of(g + dg, pts + dx)
            if new_cost < cost:
                g, pts, r, a = g + dg, pts + dx, new_r, new_a
                done = (cost - new_cost) < 1e-6 * cost
                cost = new_cost
                lam = max(lam / 3, 1e-7)
                improved = True
                break
            lam *= 10
        if not improved or done:
            break
    return g, pts, cost


def adjust(p: BAProblem, surfaces: SurfaceMap | None, refine_intrinsics: bool = True, rounds: int = 3,
           gaps: tuple[float, ...] = (0.06, 0.03, 0.02), iterations: int = 15, log=None) -> BAResult:
    """Solve the adjustment (see the module docstring) in `rounds` rounds of association and solve."""
    lay = _Layout(p, refine_intrinsics)
    state = _State(p, lay)
    g = state.initial()
    pts = p.points.astype(np.float64).copy()
    anchor_idx = np.zeros(0, np.int64)
    anchor_p = anchor_n = np.zeros((0, 3))
    history = []
    for rnd in range(rounds):
        gap = gaps[min(rnd, len(gaps) - 1)]
        anchor_idx, anchor_p, anchor_n = anchor(pts, surfaces, p.planes, gap, p.fov_deg)
        g, pts, cost = _solve_round(state, g, pts, anchor_idx, anchor_p, anchor_n, iterations)
        r = state.reprojection(g, pts) * PIXEL_SIGMA
        surf = np.einsum("ij,ij->i", pts[anchor_idx] - anchor_p, anchor_n)
        history.append({"round": rnd, "gap_m": gap, "anchored": int(len(anchor_idx)), "cost": cost,
                        "reprojection_px": float(np.sqrt(np.mean(np.sum(r ** 2, 1)))),
                        "surface_rms_m": float(np.sqrt(np.mean(surf ** 2))) if len(surf) else float("nan")})
        if log is not None:
            log(history[-1])
    cams, holds, intr = state.unpack(g)
    err = np.linalg.norm(state.reprojection(g, pts) * PIXEL_SIGMA, axis=1)
    per_cam = {c: float(np.sqrt(np.mean(err[state.o_cam == i] ** 2))) for i, c in enumerate(lay.cams)}
    lfw = {p.world_hold: np.eye(4), **{h: holds[i] for i, h in enumerate(lay.holds)}}
    return BAResult({c: cams[i] for i, c in enumerate(lay.cams)},
                    {c: _apply_intrinsics(p.cameras[c], intr[i]) for i, c in enumerate(lay.cams)}, lfw, pts,
                    per_cam, int(len(anchor_idx)), history[-1]["surface_rms_m"] if history else float("nan"),
                    history)
