"""Simulated camera: per-pixel ray casting through the lens, exposure, Bayer sensor noise, response, JPEG.

Signal chain (why each step is there):
1. render: one ray per pixel centre through the exact OpenCV lens model (rays cached per camera), the hit
   surface's albedo (lighting is uniform, so albedo × illuminance is the irradiance); a 0.4 px Gaussian
   stands for the lens PSF and anti-aliases the textures; several sub-frame renders are averaged when the
   rig moves during the exposure (motion blur), never when it is still;
2. auto-exposure: exposure time up to the sensor's maximum, then analogue gain up to its maximum, aiming
   the mean output at the sensor's target; in the dark both saturate and the image stays dark;
3. sensor: RGGB mosaic, shot noise with Poisson variance plus Gaussian read noise (one normal draw per
   photosite: a Gaussian approximation of Poisson that keeps a 25 s recording within minutes), 12-bit ADC
   with black level, then OpenCV demosaicing, so noise is spatially correlated across colours as on a
   real camera;
4. response: sRGB encoding and the camera's own per-channel gain/gamma/offset, as one lookup table;
5. JPEG via cv2.imencode.
Images are BGR uint8 (OpenCV order), as the JPEGs decode.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from . import lens, textures
from .rig import CameraSpec
from .scene import Scene
from .trajectory import Trajectory

PSF_SIGMA_PX = 0.4
MAX_SUBFRAMES = 6
_RAY_CACHE: dict[tuple, np.ndarray] = {}


def camera_rays(spec: CameraSpec) -> np.ndarray:
    """(H, W, 3) float32 unit rays in the camera frame, computed once per distinct lens."""
    key = (spec.width, spec.height, spec.K.tobytes(), np.asarray(spec.D, np.float64).tobytes())
    rays = _RAY_CACHE.get(key)
    if rays is None:
        rays = lens.pixel_rays(spec.width, spec.height, spec.K, np.asarray(spec.D, np.float64))
        _RAY_CACHE[key] = rays
    return rays


@dataclass
class Render:
    linear: np.ndarray  # (H, W, 3) float32 RGB albedo seen through the lens (irradiance per lux)
    depth: np.ndarray  # (H, W) float32 distance along each pixel's ray (inf = nothing)
    object_id: np.ndarray  # (H, W) int16: 0 structure, k scene object k, -1 nothing
    subframes: int = 1


@dataclass(frozen=True)
class Exposure:
    exposure_s: float
    gain: float
    signal_per_albedo: float  # linear signal (fraction of full scale) produced by albedo 1


class CameraSim:
    """Renders and exposes one camera of the rig in a scene."""

    def __init__(self, spec: CameraSpec, scene: Scene) -> None:
        self.spec = spec
        self.scene = scene
        self.rays = camera_rays(spec)
        self.T_lidar_cam = np.linalg.inv(spec.T_cam_lidar)
        self._lut = self._response_lut()

    # ------------------------------------------------------------------ geometry
    def world_T_cam(self, world_T_lidar: np.ndarray) -> np.ndarray:
        return world_T_lidar @ self.T_lidar_cam

    def render(self, world_T_lidar: np.ndarray, ids: bool = True) -> Render:
        """A sharp render at one rig pose."""
        w = self.world_T_cam(world_T_lidar)
        d = self.rays.reshape(-1, 3) @ w[:3, :3].T.astype(np.float32)
        hits = self.scene.cast(w[:3, 3].astype(np.float32), d)
        t = np.where(hits.hit, hits.t, 0.0)
        points = w[:3, 3] + t[:, None] * d
        albedo = self.scene.albedo(points, hits.prim)
        h, wd = self.spec.height, self.spec.width
        linear = cv2.GaussianBlur(albedo.reshape(h, wd, 3), (0, 0), PSF_SIGMA_PX)
        obj = self.scene.object_id(hits.prim).astype(np.int16).reshape(h, wd) if ids else np.zeros((h, wd), np.int16)
        return Render(linear, hits.t.reshape(h, wd), obj)

    def motion_pixels(self, render: Render, pose_a: np.ndarray, pose_b: np.ndarray) -> float:
        """Largest image motion (px) of the rendered surface points between two rig poses."""
        step = 16
        rays = self.rays[::step, ::step].reshape(-1, 3)
        depth = render.depth[::step, ::step].reshape(-1)
        ok = np.isfinite(depth)
        if not ok.any():
            return 0.0
        pc = rays[ok] * depth[ok, None]
        wa = self.world_T_cam(pose_a)
        pw = pc @ wa[:3, :3].T + wa[:3, 3]
        wb = np.linalg.inv(self.world_T_cam(pose_b))
        pb = pw @ wb[:3, :3].T + wb[:3, 3]
        front = (pc[:, 2] > 1e-3) & (pb[:, 2] > 1e-3)
        k = self.spec.K
        ua = pc[front, :2] / pc[front, 2:3] * k[0, 0]
        ub = pb[front, :2] / pb[front, 2:3] * k[0, 0]
        return float(np.max(np.hypot(*(ua - ub).T))) if front.any() else 0.0

    def render_exposure(self, traj: Trajectory, t_mid: float, exposure_s: float, sharp: Render | None = None
                        ) -> Render:
        """The image integrated over [t_mid - exposure/2, t_mid + exposure/2]: motion blur if the rig moves."""
        pose_mid = traj.poses(t_mid)
        sharp = sharp if sharp is not None else self.render(pose_mid)
        t0, t1 = t_mid - exposure_s / 2, t_mid + exposure_s / 2
        if exposure_s <= 0 or traj.is_static(t0, t1):
            return sharp
        motion = self.motion_pixels(sharp, traj.poses(t0), traj.poses(t1))
        n = int(np.clip(np.ceil(motion / 0.75), 1, MAX_SUBFRAMES))
        if n == 1:
            return sharp
        times = t0 + (np.arange(n) + 0.5) / n * exposure_s
        acc = np.zeros_like(sharp.linear)
        for t in times:
            acc += self.render(traj.poses(float(t)), ids=False).linear
        return Render(acc / np.float32(n), sharp.depth, sharp.object_id, n)

    # ------------------------------------------------------------------ exposure and sensor
    def auto_exposure(self, linear: np.ndarray, lux: float) -> Exposure:
        """Exposure time, then gain, so the mean output reaches the target (or both at their maximum)."""
        s = self.spec.sensor
        sample = linear[::8, ::8].reshape(-1, 3)
        lo, hi = -12.0, 6.0
        for _ in range(30):  # bisection on log signal scale for the mean sRGB output
            mid = (lo + hi) / 2
            if float(np.mean(textures.srgb_encode(sample * np.exp(mid)))) < s.ae_target:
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
        s = self.spec.sensor
        full = (1 << s.adc_bits) - 1
        code = np.arange(full + 1, dtype=np.float64)
        v = np.clip((code - s.black_level_dn) / (full - s.black_level_dn), 0, 1)
        enc = textures.srgb_encode(v)
        rgb = self.spec.response.apply(np.repeat(enc[:, None], 3, 1))
        return np.rint(rgb[:, ::-1].T * 255).astype(np.uint8)

    def sensor_model(self, linear: np.ndarray, exposure: Exposure) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation (ADC codes) per photosite of the RGGB mosaic."""
        s = self.spec.sensor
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
        full = (1 << self.spec.sensor.adc_bits) - 1
        noise = rng.standard_normal(mean.shape, dtype=np.float32)
        noise *= std
        noise += mean
        raw = np.clip(np.rint(noise), 0, full).astype(np.uint16)
        bgr = cv2.cvtColor(raw, cv2.COLOR_BayerRGGB2BGR)
        out = np.empty(bgr.shape, np.uint8)
        for c in range(3):
            out[..., c] = self._lut[c][bgr[..., c]]
        return out

    def encode(self, bgr: np.ndarray) -> bytes:
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, self.spec.sensor.jpeg_quality])
        if not ok:
            raise RuntimeError(f"{self.spec.name}: JPEG encoding failed")
        return buf.tobytes()


def brightness(bgr: np.ndarray) -> float:
    """Mean brightness on a 0..1 scale (all channels), the figure the dark threshold is compared with."""
    return float(np.mean(bgr)) / 255.0
