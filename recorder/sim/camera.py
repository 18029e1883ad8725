"""Simulated camera: per-pixel ray casting through the lens, exposure, Bayer sensor noise, response, JPEG.

Signal chain (why each step is there):
1. render: one ray per pixel centre through the exact OpenCV lens model (rays cached per camera), the hit
   surface's albedo (lighting is uniform, so albedo × illuminance is the irradiance); a 0.4 px Gaussian
   stands for the lens PSF and anti-aliases the textures. A still rig is rendered exactly, once per pose; a
   moving rig goes through the warping renderer (`warp.py`: exact samples on a key canvas, reused while
   the camera moves, so a frame costs a fraction of a full render);
2. motion blur when the rig moves during the exposure: the image is integrated along each pixel's own image
   motion, computed from the poses at the start and end of the exposure and the rendered geometry (so near
   surfaces and the sides of a forward-moving camera blur more, and blur grows with speed and exposure
   time, which is long in the dark); the integral is 2^k evenly spaced shifted copies of the one render
   (at most 1.5 px apart, each read bilinearly, under the 0.4 px PSF), built in k rounds of cv2.remap, each
   doubling the copies;
3. auto-exposure: exposure time up to the sensor's maximum, then analogue gain up to its maximum, aiming
   the mean output at the sensor's target; in the dark both saturate and the image stays dark;
4. sensor: RGGB mosaic, shot noise with Poisson variance plus Gaussian read noise (one normal draw per
   photosite: a Gaussian approximation of Poisson that keeps a 25 s recording within minutes), 12-bit ADC
   with black level, then OpenCV demosaicing, so noise is spatially correlated across colours as on a
   real camera;
5. response: sRGB encoding and the camera's own per-channel gain/gamma/offset, as one lookup table;
6. JPEG via cv2.imencode.
Images are BGR uint8 (OpenCV order), as the JPEGs decode.

Under the field profile's lamps (`scene.lighting`) step 1 renders albedo × irradiance instead: the fixtures'
light baked into the mesh plus the headlamp with its shadows (exactly per pixel for an exact render; for a
warped one at the coarse grid, interpolated inside planar cells, exactly at every other pixel), a walking
person is drawn in where nearer than the scene, and step 2 adds the rolling shutter (each row sampled at its
own time). Steps 3-6 are then the webcam's (`uvc.py`, `isp.py`) instead of these.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calib.camera import pixel_rays, project, srgb_encode
from calib.rig import CameraConfig

from .isp import lookup
from .person import PERSON_ID, Person
from .rig import CameraTruth
from .scene import Scene
from .trajectory import Trajectory
from .warp import WarpRenderer

PSF_SIGMA_PX = 0.4
BLUR_SAMPLE_SPACING_PX = 1.5  # motion-blur copies at most this far apart (each read bilinearly, then the PSF)
# A field camera (a webcam, whose frames the ISP smooths and sharpens anyway) takes cheaper choices: canvas
# samples read bilinearly, motion-blur copies up to 2.5 px apart with the lens blur applied after them (so it
# also smooths the copies' comb), and a wider lens blur
FIELD_PSF_SIGMA_PX = 0.55
FIELD_BLUR_SPACING_PX = 2.5
MAX_BLUR_ROUNDS = 7  # 128 copies: blur up to 190 px keeps that spacing
PERSON_CELL_PX = 8  # the walking person is looked for on this coarse grid first
_RAY_CACHE: dict[tuple, np.ndarray] = {}


def camera_rays(camera: CameraConfig) -> np.ndarray:
    """(H, W, 3) float32 unit rays in the camera frame, computed once per distinct lens."""
    key = (camera.width, camera.height, camera.model, camera.K.tobytes(), np.asarray(camera.D, np.float64).tobytes())
    rays = _RAY_CACHE.get(key)
    if rays is None:
        rays = pixel_rays(camera.width, camera.height, camera.K, np.asarray(camera.D, np.float64),
                               model=camera.model)
        _RAY_CACHE[key] = rays
    return rays


@dataclass
class Render:
    linear: np.ndarray  # (H, W, 3) float32 RGB albedo seen through the lens (irradiance per lux)
    depth: np.ndarray  # (H, W) float32 distance along each pixel's ray (inf = nothing)
    object_id: np.ndarray  # (H, W) int16: 0 structure, k scene object k, -1 nothing
    subframes: int = 1  # image copies integrated over the exposure (1 = no motion blur)
    blur_px: float = 0.0  # longest image motion during the exposure (99.5th percentile over the image)
    grid_points: np.ndarray | None = None  # (gh, gw, 3) world points of the warping renderer's coarse rays
    share: np.ndarray | None = None  # (H, W) float32 share of the light that flickers (lit scenes only)
    unfocused: np.ndarray | None = None  # field cameras: `linear` before the lens blur (`move_exposure` uses it)


@dataclass(frozen=True)
class Exposure:
    exposure_s: float
    gain: float
    signal_per_albedo: float  # linear signal (fraction of full scale) produced by albedo 1


class CameraSim:
    """Renders and exposes one camera of the rig in a scene."""

    def __init__(self, truth: CameraTruth, scene: Scene, person: Person | None = None) -> None:
        self.truth = truth
        self.person = person
        self.camera = truth.camera
        self.scene = scene
        self.rays = camera_rays(truth.camera)
        self.T_lidar_cam = np.linalg.inv(truth.camera.T_cam_lidar)
        self._lut = self._response_lut()
        self._warp: WarpRenderer | None = None
        self.fast = truth.field is not None
        self.psf_sigma = FIELD_PSF_SIGMA_PX if self.fast else PSF_SIGMA_PX
        self.blur_spacing = FIELD_BLUR_SPACING_PX if self.fast else BLUR_SAMPLE_SPACING_PX

    @property
    def warp(self) -> WarpRenderer:
        if self._warp is None:
            c = self.camera
            self._warp = WarpRenderer(c.width, c.height, c.K, np.asarray(c.D, np.float64), self.rays, self.scene,
                                      cv2.INTER_LINEAR if self.fast else cv2.INTER_CUBIC, kernels=self.fast)
        return self._warp

    @property
    def lit(self) -> bool:
        return self.scene.lighting is not None

    def shade(self, points: np.ndarray, prim: np.ndarray, bary: np.ndarray, world_T_lidar: np.ndarray,
              visibility: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Irradiance (N, 3), its flickering share (N,) and the headlamp's visibility (N,) at surface hits:
        baked fixtures + the headlamp, shadowed by shadow rays or by the `visibility` given."""
        light = self.scene.lighting
        assert light is not None
        hit = np.flatnonzero(prim >= 0)
        e = np.zeros((len(prim), 3), np.float32)
        share = np.ones(len(prim), np.float32)
        vis = np.zeros(len(prim), np.float32)
        if len(hit):
            es = light.static(self.scene, prim[hit], bary[hit])
            p, n = points[hit], self.scene.smooth_normals(prim[hit], bary[hit])
            g = light.headlamp_unshadowed(p, n, world_T_lidar)
            v = light.headlamp_visibility(self.scene, p, n, world_T_lidar, g > 1e-7) if visibility is None \
                else visibility[hit].astype(np.float32)
            lamp = light.headlamp
            eh = (g * v)[:, None] * lamp.rgb[None] if lamp is not None else 0.0
            e[hit] = es + eh
            share[hit] = light.fixture_share(es, e[hit])
            vis[hit] = v
        return e, share, vis

    def _person(self, linear: np.ndarray, depth: np.ndarray, obj: np.ndarray | None, share: np.ndarray | None,
                world_T_lidar: np.ndarray, t: float | None) -> None:
        """Draw the walking person (at time t) into a render where it is nearer than the scene: rays of the
        pixels whose 8-px cell, or a neighbour, sees the person's bounding capsule, intersected exactly."""
        if self.person is None or t is None:
            return
        w = self.world_T_cam(world_T_lidar)
        h, wd = self.camera.height, self.camera.width
        coarse = self.rays[::PERSON_CELL_PX, ::PERSON_CELL_PX]
        gh, gw = coarse.shape[:2]
        near = self.person.bounds_hit(w[:3, 3], coarse.reshape(-1, 3) @ w[:3, :3].T, t).reshape(gh, gw)
        if not near.any():
            return
        near = cv2.dilate(near.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        mask = np.repeat(np.repeat(near, PERSON_CELL_PX, 0), PERSON_CELL_PX, 1)[:h, :wd]
        idx = np.flatnonzero(mask)
        rays = self.rays.reshape(-1, 3)[idx] @ w[:3, :3].T
        tp, normal, part = self.person.intersect(w[:3, 3], rays, t)
        front = np.flatnonzero(tp < depth.reshape(-1)[idx])
        if len(front) == 0:
            return
        p = w[:3, 3] + tp[front, None] * rays[front]
        albedo, _ = self.person.appearance(p, part[front])
        n = normal[front]
        yy, xx = np.divmod(idx[front], wd)
        if self.lit:
            light = self.scene.lighting
            es = (light.fixture_irradiance(None, p, n) + light.ambient_rgb()).astype(np.float32)
            e = es + light.headlamp_irradiance(None, p, n, world_T_lidar)
            albedo = albedo * e
            if share is not None:
                share[yy, xx] = light.fixture_share(es, e)
        linear[yy, xx] = albedo
        depth[yy, xx] = tp[front]
        if obj is not None:
            obj[yy, xx] = PERSON_ID

    # ------------------------------------------------------------------ geometry
    def world_T_cam(self, world_T_lidar: np.ndarray) -> np.ndarray:
        return world_T_lidar @ self.T_lidar_cam

    def render(self, world_T_lidar: np.ndarray, ids: bool = True, t: float | None = None) -> Render:
        """A sharp render at one rig pose (and time `t`, where a person walks)."""
        w = self.world_T_cam(world_T_lidar)
        d = self.rays.reshape(-1, 3) @ w[:3, :3].T.astype(np.float32)
        hits = self.scene.cast(w[:3, 3].astype(np.float32), d, bary=self.lit)
        t_hit = np.where(hits.hit, hits.t, 0.0)
        points = w[:3, 3] + t_hit[:, None] * d
        albedo = self.scene.albedo(points, hits.prim)
        h, wd = self.camera.height, self.camera.width
        share = None
        if self.lit:
            e, share, _ = self.shade(points, hits.prim, hits.bary, world_T_lidar)
            albedo *= e
            share = share.reshape(h, wd)
        obj = self.scene.object_id(hits.prim).astype(np.int16).reshape(h, wd) if ids else np.zeros((h, wd), np.int16)
        depth = hits.t.reshape(h, wd)
        albedo = albedo.reshape(h, wd, 3)
        self._person(albedo, depth, obj if ids else None, share, world_T_lidar, t)
        linear = cv2.GaussianBlur(albedo, (0, 0), self.psf_sigma)
        return Render(linear, depth, obj, share=share)

    def render_moving(self, world_T_lidar: np.ndarray, t: float | None = None) -> Render:
        """A sharp render at one pose of a moving rig, through the warping renderer (ids are not kept)."""
        shade = (lambda p, prim, bary, vis=None: self.shade(p, prim, bary, world_T_lidar, vis)) if self.lit else None
        r = self.warp.render(self.world_T_cam(world_T_lidar), shade)
        linear = r.linear
        if self.lit:
            linear = linear * r.irradiance
        self._person(linear, r.depth, None, r.share, world_T_lidar, t)
        if not self.fast:  # a field camera's lens blur comes after the motion blur
            linear = cv2.GaussianBlur(linear, (0, 0), PSF_SIGMA_PX)
        return Render(linear, r.depth, np.zeros(r.depth.shape, np.int16), grid_points=r.grid_points, share=r.share)

    def image_motion(self, points_world: np.ndarray, pose_a: np.ndarray, pose_b: np.ndarray) -> np.ndarray:
        """Image displacement (..., 2) px of world points between rig poses a and b (0 where not in front)."""
        return self.image_motions(points_world, [(pose_a, pose_b)])[0]

    def image_motions(self, points_world: np.ndarray, pairs: list[tuple[np.ndarray, np.ndarray]]
                      ) -> list[np.ndarray]:
        """`image_motion` (float32) for several pairs of rig poses at once: one projection of every pose."""
        p = points_world.reshape(-1, 3)
        ok = np.isfinite(p).all(1)
        p = np.where(ok[:, None], p, 0)
        poses = [pose for pair in pairs for pose in pair]
        pcs = []
        for pose in poses:
            inv = np.linalg.inv(self.world_T_cam(pose))
            pcs.append(p @ inv[:3, :3].T + inv[:3, 3])
        pc = np.stack(pcs)  # (poses, N, 3)
        front = pc[..., 2] > 1e-2
        pc[..., 2] = np.where(front, pc[..., 2], 1.0)
        uv = project(pc.reshape(-1, 3), self.camera.K, np.asarray(self.camera.D, np.float64),
                     self.camera.model).reshape(len(poses), -1, 2)
        out = []
        for k in range(len(pairs)):
            both = ok & front[2 * k] & front[2 * k + 1]
            flow = np.where(both[:, None], uv[2 * k + 1] - uv[2 * k], 0.0).astype(np.float32)
            out.append(flow.reshape(points_world.shape[:-1] + (2,)))
        return out

    def _image_motions_up(self, grid_points: np.ndarray, pairs: list[tuple[np.ndarray, np.ndarray]]
                          ) -> tuple[list[np.ndarray], np.ndarray]:
        """`image_motions` on the warping renderer's coarse grid, and all of them upsampled to every pixel in
        one warp_kernels pass: (2·pairs, H, W) float32, x then y of each pair."""
        from .warp_kernels import grid_bilinear

        flows = self.image_motions(grid_points, pairs)
        up = grid_bilinear(np.ascontiguousarray(np.concatenate([f.transpose(2, 0, 1) for f in flows], 0)),
                           self.warp.grid_cell, self.camera.height, self.camera.width)
        return flows, up

    def motion_blur(self, mid: Render, pose_start: np.ndarray, pose_end: np.ndarray,
                    rolling: tuple[np.ndarray, np.ndarray] | None = None,
                    moved: tuple[np.ndarray, np.ndarray] | None = None) -> Render:
        """`mid` (rendered at the exposure's middle) integrated over the image motion from start to end;
        `rolling` (the poses when the top and the bottom row are exposed) adds the rolling shutter: each row
        is first moved by the image motion between the middle row's time and its own; `moved` (field
        cameras: the pose `mid` was rendered at and this frame's) first moves the whole image on."""
        if mid.grid_points is None:
            raise ValueError("motion blur needs a render from render_moving (its coarse geometry)")
        if self.fast:
            return self._motion_blur_kernels(mid, pose_start, pose_end, rolling, moved)
        flow = self.image_motion(mid.grid_points, pose_start, pose_end).astype(np.float32)
        w = self.warp
        fx = cv2.remap(np.ascontiguousarray(flow[..., 0]), *w.grid_maps, cv2.INTER_LINEAR)
        fy = cv2.remap(np.ascontiguousarray(flow[..., 1]), *w.grid_maps, cv2.INTER_LINEAR)
        length = float(np.percentile(np.hypot(flow[..., 0], flow[..., 1]), 99.5))
        base_x, base_y = w.pixel_x, w.pixel_y
        if rolling is not None:
            rs = self.image_motion(mid.grid_points, *rolling).astype(np.float32)
            h = self.camera.height
            row = (np.arange(h, dtype=np.float32) / np.float32(h - 1) - np.float32(0.5))[:, None]
            base_x = w.pixel_x - cv2.remap(np.ascontiguousarray(rs[..., 0]), *w.grid_maps, cv2.INTER_LINEAR) * row
            base_y = w.pixel_y - cv2.remap(np.ascontiguousarray(rs[..., 1]), *w.grid_maps, cv2.INTER_LINEAR) * row
        if length < self.blur_spacing:
            if rolling is None:
                return Render(mid.linear, mid.depth, mid.object_id, 1, length, mid.grid_points, mid.share)
            img = cv2.remap(mid.linear, base_x, base_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            return Render(img, mid.depth, mid.object_id, 1, length, mid.grid_points, mid.share)
        rounds = int(np.clip(np.ceil(np.log2(length / self.blur_spacing)), 1, MAX_BLUR_ROUNDS))
        # Round 1 averages copies at ±F/4 (F: a pixel's motion over the exposure); round k > 1 averages the
        # result with itself moved on by F/2^k, which doubles the copies and moves their centre by F/2^(k+1).
        # Round 1 is placed early by the sum of those moves, so the 2^rounds copies, F/2^rounds apart, end up
        # centred on the mid-exposure image: a box blur along the motion, one remap per round after the first.
        img = mid.linear
        lead = sum(0.5 ** (k + 1) for k in range(2, rounds + 1))
        copies = []
        for a in (-0.25 - lead, 0.25 - lead):
            copies.append(cv2.remap(img, cv2.scaleAdd(fx, a, base_x), cv2.scaleAdd(fy, a, base_y),
                                    cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE))
        img = cv2.addWeighted(copies[0], 0.5, copies[1], 0.5, 0.0)
        for k in range(2, rounds + 1):
            a = 0.5 ** k
            moved = cv2.remap(img, cv2.scaleAdd(fx, a, w.pixel_x), cv2.scaleAdd(fy, a, w.pixel_y),
                              cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            img = cv2.addWeighted(img, 0.5, moved, 0.5, 0.0)
        return Render(img, mid.depth, mid.object_id, 2 ** rounds, length, mid.grid_points, mid.share)

    def _motion_blur_kernels(self, mid: Render, pose_start: np.ndarray, pose_end: np.ndarray,
                             rolling: tuple[np.ndarray, np.ndarray] | None,
                             moved: tuple[np.ndarray, np.ndarray] | None = None) -> Render:
        """`motion_blur` for field cameras: the image motion upsampled by a warp_kernels pass instead of
        remaps, copies 2.5 px apart, the rolling shutter and the move since the render folded into the first
        round, each round one kernel pass (`warp_kernels.motion_copies`, `motion_round`)."""
        from .warp_kernels import motion_copies, motion_round

        pairs = [(pose_start, pose_end)] + [p for p in (rolling, moved) if p is not None]
        flows, up = self._image_motions_up(mid.grid_points, pairs)
        flow = flows[0]
        length = float(np.percentile(np.hypot(flow[..., 0], flow[..., 1]), 99.5))
        roll_at = 2 if rolling is not None else -1
        moved_at = 2 * len(pairs) - 2 if moved is not None else -1
        img = mid.linear
        if length < self.blur_spacing:
            if rolling is not None or moved is not None:
                img = motion_copies(img, up, roll_at, moved_at, np.zeros(1, np.float32), np.empty_like(img))
            return Render(img, mid.depth, mid.object_id, 1, length, mid.grid_points, mid.share)
        rounds = int(np.clip(np.ceil(np.log2(length / self.blur_spacing)), 1, MAX_BLUR_ROUNDS))
        lead = sum(0.5 ** (k + 1) for k in range(2, rounds + 1))
        img = motion_copies(img, up, roll_at, moved_at, np.array([-0.25 - lead, 0.25 - lead], np.float32),
                            np.empty_like(img))
        spare = np.empty_like(img)
        for k in range(2, rounds + 1):
            img, spare = motion_round(img, up, np.float32(0.5 ** k), spare), img
        return Render(img, mid.depth, mid.object_id, 2 ** rounds, length, mid.grid_points, mid.share)

    def render_exposure(self, traj: Trajectory, t_mid: float, exposure_s: float, mid: Render | None = None,
                        readout_s: float = 0.0, mid_t: float | None = None) -> Render:
        """The image integrated over [t_mid - exposure/2, t_mid + exposure/2]: exact and sharp when the rig is
        still, otherwise the warping renderer's image at t_mid blurred along the motion (and, with a
        `readout_s`, each row exposed that much later than the one above it in all, a rolling shutter; with a
        `mid_t`, `mid` was rendered then and is moved on to t_mid first)."""
        t0, t1 = t_mid - exposure_s / 2, t_mid + exposure_s / 2
        r0, r1 = t_mid - readout_s / 2, t_mid + readout_s / 2
        if traj.is_static(min(t0, r0), max(t1, r1)):
            if mid is not None and mid.grid_points is None:
                return mid
            return self.render(traj.poses(t_mid), ids=False, t=t_mid)
        mid = mid if mid is not None and mid.grid_points is not None else self.render_moving(traj.poses(t_mid), t_mid)
        if exposure_s <= 0 and readout_s <= 0:
            if self.fast:
                return Render(cv2.GaussianBlur(mid.linear, (0, 0), self.psf_sigma), mid.depth, mid.object_id,
                              grid_points=mid.grid_points, share=mid.share)
            return mid
        rolling = (traj.poses(r0), traj.poses(r1)) if readout_s > 0 else None
        moved = (traj.poses(mid_t), traj.poses(t_mid)) if mid_t is not None and mid_t != t_mid else None
        out = self.motion_blur(mid, traj.poses(t0), traj.poses(t1), rolling, moved)
        if self.fast:
            out.unfocused = out.linear
            out.linear = cv2.GaussianBlur(out.linear, (0, 0), self.psf_sigma)
        return out

    def move_exposure(self, frame: Render, pose_from: np.ndarray, pose_to: np.ndarray) -> Render:
        """A field camera's frame exposed like `frame` (rig pose `pose_from` at its middle) a moment later, at
        `pose_to`: `frame`'s image before the lens blur moved on by the image motion between the poses (one
        bicubic pass), then the lens blur. Its motion blur, rolling shutter and light are `frame`'s: right for
        the next frames of a steady move (`reuse.same_motion`), at a third of the cost of blurring the render
        again. The move's interpolation softens along the move, which is along the motion blur."""
        if frame.unfocused is None or frame.grid_points is None:
            raise ValueError("move_exposure needs a field camera's moving frame from render_exposure")
        _flows, up = self._image_motions_up(frame.grid_points, [(pose_from, pose_to)])
        img = cv2.remap(frame.unfocused, self.warp.pixel_x - up[0], self.warp.pixel_y - up[1], cv2.INTER_CUBIC,
                        borderMode=cv2.BORDER_REPLICATE)
        np.maximum(img, 0.0, out=img)  # the bicubic kernel's lobes can undershoot a black edge
        return Render(cv2.GaussianBlur(img, (0, 0), self.psf_sigma), frame.depth, frame.object_id, frame.subframes,
                      frame.blur_px, frame.grid_points, frame.share, img)

    # ------------------------------------------------------------------ exposure and sensor
    def auto_exposure(self, linear: np.ndarray, lux: float) -> Exposure:
        """Exposure time, then gain, so the mean output reaches the target (or both at their maximum)."""
        s = self.truth.sensor
        sample = linear[::8, ::8].reshape(-1, 3)
        lo, hi = -12.0, 6.0
        for _ in range(30):  # bisection on log signal scale for the mean sRGB output
            mid = (lo + hi) / 2
            if float(np.mean(srgb_encode(sample * np.exp(mid)))) < s.ae_target:
                lo = mid
            else:
                hi = mid
        wanted = float(np.exp((lo + hi) / 2))
        per_lux_s = max(lux, 1e-9) * s.sensitivity
        t = float(np.clip(wanted / per_lux_s, s.min_exposure_s, s.max_exposure_s))
        g = float(np.clip(wanted / (per_lux_s * t), 1.0, s.max_gain))
        return Exposure(t, g, per_lux_s * t * g)

    def _response_lut(self) -> np.ndarray:
        """(3, 4096) uint8 tables from raw ADC codes to the output, in B, G, R order."""
        s = self.truth.sensor
        full = (1 << s.adc_bits) - 1
        code = np.arange(full + 1, dtype=np.float64)
        v = np.clip((code - s.black_level_dn) / (full - s.black_level_dn), 0, 1)
        enc = srgb_encode(v)
        rgb = self.truth.response.apply(np.repeat(enc[:, None], 3, 1))
        return np.rint(rgb[:, ::-1].T * 255).astype(np.uint8)

    def sensor_model(self, linear: np.ndarray, exposure: Exposure) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation (ADC codes) per photosite of the RGGB mosaic."""
        s = self.truth.sensor
        mosaic = np.empty(linear.shape[:2], np.float32)
        mosaic[0::2, 0::2] = linear[0::2, 0::2, 0]
        mosaic[0::2, 1::2] = linear[0::2, 1::2, 1]
        mosaic[1::2, 0::2] = linear[1::2, 0::2, 1]
        mosaic[1::2, 1::2] = linear[1::2, 1::2, 2]
        electrons = mosaic * np.float32(exposure.signal_per_albedo / exposure.gain * s.full_well_e)
        electrons = np.minimum(electrons, np.float32(s.full_well_e))
        codes_per_e = np.float32(exposure.gain / s.full_well_e * ((1 << s.adc_bits) - 1 - s.black_level_dn))
        mean = electrons * codes_per_e + np.float32(s.black_level_dn)
        std = np.sqrt(electrons + np.float32(s.read_noise_e ** 2)) * codes_per_e
        return mean, std

    def expose(self, mean: np.ndarray, std: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One noisy frame (H, W, 3) BGR uint8 from the sensor model."""
        full = (1 << self.truth.sensor.adc_bits) - 1
        noise = rng.standard_normal(mean.shape, dtype=np.float32)
        noise *= std
        noise += mean
        raw = np.clip(np.rint(noise), 0, full).astype(np.uint16)
        return lookup(cv2.cvtColor(raw, cv2.COLOR_BayerRGGB2BGR), self._lut)

    def encode(self, bgr: np.ndarray) -> bytes:
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, self.truth.sensor.jpeg_quality])
        if not ok:
            raise RuntimeError(f"{self.camera.name}: JPEG encoding failed")
        return buf.tobytes()
