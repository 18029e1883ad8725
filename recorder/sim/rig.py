"""The simulated rig: a Puck Hi-Res with four outward cameras, as true values and as a nominal rig file.

The *true* rig is what the simulator renders with: each camera's exact intrinsics (OpenCV pinhole with
k1, k2, p1, p2, k3), its exact mounting (`T_cam_lidar` maps LiDAR-frame points into the OpenCV camera frame:
x right, y down, z forward), its colour response and sensor. The *nominal* rig is what a user would have
before calibrating: the design drawing's mounting (round numbers; the truth deviates from it by a few mm
and a fraction of a degree, seeded, as mechanical tolerance does), factory intrinsics a little off, and
identity colour correction. The rig frame is the LiDAR frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from calib.rig import FUSION_DEFAULTS, CameraConfig, LidarConfig, load_rig, save_rig
from calib.rig import Rig as RigConfig
from calib.rig import rig_to_dict as config_to_dict

CAMERA_NAMES = ("cam_front", "cam_left", "cam_back", "cam_right")


@dataclass(frozen=True)
class ColourResponse:
    """A camera's colour response on top of the ideal sRGB-encoded signal e (0..1), per channel R, G, B:
    out = gain * e ** gamma + offset. Different per camera, so colour correction has work to do."""

    gain: tuple[float, float, float] = (1.0, 1.0, 1.0)
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gamma: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def apply(self, encoded: np.ndarray) -> np.ndarray:
        e = np.clip(encoded, 0.0, 1.0)
        g, o, y = (np.asarray(a, np.float64) for a in (self.gain, self.offset, self.gamma))
        return np.clip(g * np.power(e, y) + o, 0.0, 1.0)

    def correction(self) -> tuple[list[float], list[float]]:
        """The linear correction (reference = gain * measured + offset, per channel) that best undoes this
        response over mid-tones: what colour calibration should find on a chart."""
        e = np.linspace(0.05, 0.95, 91)[:, None].repeat(3, 1)
        out = self.apply(e)
        gains, offsets = [], []
        for c in range(3):
            a = np.stack([out[:, c], np.ones(len(e))], 1)
            (g, o), *_ = np.linalg.lstsq(a, e[:, c], rcond=None)
            gains.append(float(g))
            offsets.append(float(o))
        return gains, offsets


@dataclass(frozen=True)
class SensorSpec:
    """Image sensor and auto-exposure. Linear signal (fraction of full well, before gain) per pixel is
    albedo * lux * exposure_s * sensitivity; auto-exposure lengthens exposure up to max_exposure_s, then
    raises analogue gain up to max_gain, aiming the mean sRGB output at ae_target."""

    full_well_e: float = 8000.0
    read_noise_e: float = 2.5
    sensitivity: float = 0.119  # fraction of full well per (lx * s) for albedo 1
    min_exposure_s: float = 20e-6
    max_exposure_s: float = 0.030
    max_gain: float = 8.0
    ae_target: float = 0.45
    black_level_dn: int = 64
    adc_bits: int = 12
    jpeg_quality: int = 85


@dataclass(frozen=True)
class CameraSpec:
    """One camera: rig-file fields plus the simulator's response, sensor and frame phase."""

    name: str
    width: int
    height: int
    fps: float
    K: np.ndarray  # (3, 3)
    D: np.ndarray  # (5,) k1, k2, p1, p2, k3
    T_cam_lidar: np.ndarray  # (4, 4)
    colour_gains: tuple[float, float, float] = (1.0, 1.0, 1.0)
    colour_offsets: tuple[float, float, float] = (0.0, 0.0, 0.0)
    response: ColourResponse = field(default_factory=ColourResponse)
    sensor: SensorSpec = field(default_factory=SensorSpec)
    phase_s: float = 0.0  # first frame time after the recording start (free-running cameras)
    model: str = "pinhole"

    @property
    def topic(self) -> str:
        return f"/{self.name}/image_raw/compressed"

    @property
    def T_lidar_cam(self) -> np.ndarray:
        return np.linalg.inv(self.T_cam_lidar)

    def fov_deg(self) -> tuple[float, float]:
        """Horizontal and vertical field of view through the distortion, edge to edge at the centre lines."""
        from .lens import undistort

        k = self.K
        pts = np.array([[-0.5, k[1, 2]], [self.width - 0.5, k[1, 2]], [k[0, 2], -0.5], [k[0, 2], self.height - 0.5]])
        und = undistort(pts, k, self.D)
        h = np.degrees(np.arctan(-und[0, 0]) + np.arctan(und[1, 0]))
        v = np.degrees(np.arctan(-und[2, 1]) + np.arctan(und[3, 1]))
        return float(h), float(v)


@dataclass(frozen=True)
class LidarSpec:
    model: str = "Puck Hi-Res"
    rpm: float = 600.0
    return_mode: str = "strongest"
    data_port: int = 2368
    position_port: int = 8308
    range_noise_m: float = 0.02
    max_range_m: float = 100.0


@dataclass(frozen=True)
class Rig:
    lidar: LidarSpec
    cameras: tuple[CameraSpec, ...]
    fusion: dict[str, float] = field(default_factory=lambda: dict(FUSION_DEFAULTS))

    def camera(self, name: str) -> CameraSpec:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"no camera {name!r} in the rig; cameras: {', '.join(c.name for c in self.cameras)}")


def rotation(axis_angle: np.ndarray) -> np.ndarray:
    """Rodrigues: axis * angle (rad) → 3×3 rotation."""
    import cv2

    return cv2.Rodrigues(np.asarray(axis_angle, np.float64).reshape(3, 1))[0]


def mount(yaw_deg: float, radius_m: float, height_m: float, pitch_deg: float = 0.0) -> np.ndarray:
    """T_cam_lidar of a camera looking out along `yaw_deg` (LiDAR frame, CCW from x), `radius_m` out from
    the LiDAR axis and `height_m` above its centre, pitched down by `pitch_deg`."""
    y, p = np.deg2rad(yaw_deg), np.deg2rad(pitch_deg)
    fwd = np.array([np.cos(y) * np.cos(p), np.sin(y) * np.cos(p), -np.sin(p)])
    right = np.array([np.sin(y), -np.cos(y), 0.0])
    down = np.cross(fwd, right)
    t_lidar_cam = np.eye(4)
    t_lidar_cam[:3, :3] = np.stack([right, down, fwd], 1)
    t_lidar_cam[:3, 3] = [radius_m * np.cos(y), radius_m * np.sin(y), height_m]
    return np.linalg.inv(t_lidar_cam)


def _radial(r: np.ndarray, d: np.ndarray) -> np.ndarray:
    r2 = r * r
    return r * (1 + d[0] * r2 + d[1] * r2 * r2 + d[4] * r2 ** 3)


def _intrinsics(width: int, height: int, hfov_deg: float, d: np.ndarray, dc: tuple[float, float],
                aspect: float) -> np.ndarray:
    """K whose image edge is at hfov/2 through the lens distortion; checks the distortion stays monotonic."""
    x_edge = _radial(np.tan(np.deg2rad(hfov_deg) / 2), d)
    f = (width / 2) / x_edge
    r = np.linspace(0, 1.6 * np.hypot(width, height) / 2 / f, 400)
    if np.any(np.diff(_radial(r, d)) <= 0):
        raise ValueError("lens distortion folds over inside the image")
    return np.array([[f, 0, width / 2 + dc[0]], [0, f * aspect, height / 2 + dc[1]], [0, 0, 1]])


# Four cameras of different makes: lens, distortion, principal-point offset, colour response, sensor.
_CAMERAS = (
    ("cam_front", 0.0, 96.0, [-0.06, 0.012, 0.0006, -0.0004, -0.002], (6.5, -4.0), 1.0008,
     ColourResponse((1.00, 0.94, 1.08), (0.02, 0.00, -0.01), (1.00, 0.96, 1.05)), SensorSpec()),
    ("cam_left", 90.0, 94.0, [-0.035, 0.004, -0.0003, 0.0005, 0.0], (-9.0, 5.5), 0.9995,
     ColourResponse((1.12, 1.00, 0.85), (-0.01, 0.02, 0.03), (0.95, 1.00, 1.02)),
     SensorSpec(full_well_e=9500.0, read_noise_e=3.0, sensitivity=0.105)),
    ("cam_back", 180.0, 100.0, [-0.10, 0.02, 0.0004, 0.0002, -0.001], (3.0, 8.0), 1.0,
     ColourResponse((0.88, 1.05, 1.10), (0.03, -0.02, 0.00), (1.06, 1.00, 0.94)),
     SensorSpec(full_well_e=7000.0, read_noise_e=2.2, sensitivity=0.128, max_gain=7.0)),
    ("cam_right", 270.0, 98.0, [-0.07, -0.006, -0.0005, -0.0003, 0.001], (-4.5, -7.0), 1.0012,
     ColourResponse((1.05, 0.90, 0.95), (0.00, 0.03, 0.02), (1.00, 1.04, 0.97)),
     SensorSpec(full_well_e=8500.0, read_noise_e=2.8, sensitivity=0.112, max_exposure_s=0.028)),
)
MOUNT_RADIUS_M = 0.065
MOUNT_HEIGHT_M = 0.095
WIDTH, HEIGHT, FPS = 1280, 720, 30.0


def design_mounts() -> dict[str, np.ndarray]:
    """The design drawing: cameras exactly 90° apart, 65 mm out, 95 mm above the LiDAR centre."""
    return {name: mount(yaw, MOUNT_RADIUS_M, MOUNT_HEIGHT_M) for name, yaw, *_ in _CAMERAS}


def default_rig(seed: int = 0, lidar: str = "Puck Hi-Res", dual: bool = False) -> Rig:
    """The true rig for `seed`: mounts deviate from the drawing by ~0.25° and ~2.5 mm (seeded)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x816]))
    cams = []
    designs = design_mounts()
    for name, _yaw, hfov, d, dc, aspect, response, sensor in _CAMERAS:
        dist = np.asarray(d, np.float64)
        k = _intrinsics(WIDTH, HEIGHT, hfov, dist, dc, aspect)
        wobble = np.eye(4)
        wobble[:3, :3] = rotation(np.clip(rng.normal(0, np.deg2rad(0.25), 3), -0.01, 0.01))
        wobble[:3, 3] = np.clip(rng.normal(0, 0.0025, 3), -0.006, 0.006)
        t_cam_lidar = wobble @ designs[name]
        gains, offsets = response.correction()
        cams.append(CameraSpec(name=name, width=WIDTH, height=HEIGHT, fps=FPS, K=k, D=dist,
                               T_cam_lidar=t_cam_lidar, colour_gains=tuple(gains), colour_offsets=tuple(offsets),
                               response=response, sensor=sensor, phase_s=float(rng.uniform(0, 1 / FPS))))
    return Rig(LidarSpec(model=lidar, return_mode="dual" if dual else "strongest"), tuple(cams))


def nominal_rig(truth: Rig, seed: int = 0) -> Rig:
    """What the user has before calibration: drawing mounts, factory intrinsics (f ±0.4 %, principal point
    ±4 px, distortion ±5 %) and identity colour correction."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x90A]))
    designs = design_mounts()
    cams = []
    for cam in truth.cameras:
        k = cam.K.copy()
        k[0, 0] *= 1 + rng.uniform(-0.004, 0.004)
        k[1, 1] = k[0, 0]
        k[:2, 2] += rng.uniform(-4, 4, 2)
        d = cam.D * (1 + rng.uniform(-0.05, 0.05, 5))
        cams.append(replace(cam, K=k, D=d, T_cam_lidar=designs.get(cam.name, cam.T_cam_lidar),
                            colour_gains=(1.0, 1.0, 1.0), colour_offsets=(0.0, 0.0, 0.0)))
    return replace(truth, cameras=tuple(cams))


# ------------------------------------------------------------------------------------------- rig file
# The rig file is calib.rig's (one format, one loader and writer for everything that reads rig.yaml); the
# simulator converts its rig to and from calib.rig.Rig and keeps only its own truth (colour response, sensor,
# frame phase, LiDAR noise) to itself.


def to_config(rig: Rig) -> RigConfig:
    """The rig-file view of a simulated rig (cameras read as `sim:<name>` sources)."""
    lid = rig.lidar
    cameras = [CameraConfig(name=c.name, source=f"sim:{c.name}", width=c.width, height=c.height, fps=float(c.fps),
                            topic=c.topic, model=c.model, K=np.asarray(c.K, np.float64),
                            D=np.asarray(c.D, np.float64), T_cam_lidar=np.asarray(c.T_cam_lidar, np.float64),
                            colour_gains=np.asarray(c.colour_gains, np.float64),
                            colour_offsets=np.asarray(c.colour_offsets, np.float64))
               for c in rig.cameras]
    return RigConfig(LidarConfig(model=lid.model, rpm=float(lid.rpm), return_mode=lid.return_mode,
                                 data_port=lid.data_port, position_port=lid.position_port),
                     cameras, {k: float(v) for k, v in rig.fusion.items()})


def from_config(config: RigConfig, truth: Rig | None = None) -> Rig:
    """A simulated rig from a rig file's contents. Each camera's simulator-only truth (response, sensor,
    phase) comes from the camera of the same name in `truth` when given, else takes its defaults."""
    known = {c.name: c for c in truth.cameras} if truth is not None else {}
    cams = []
    for c in config.cameras:
        if c.K is None or c.D is None or c.T_cam_lidar is None:
            raise ValueError(f"camera {c.name}: the simulator needs K, D and T_cam_lidar in the rig file")
        base = known.get(c.name)
        extras = {"response": base.response, "sensor": base.sensor, "phase_s": base.phase_s} if base else {}
        cams.append(CameraSpec(name=c.name, width=c.width, height=c.height, fps=float(c.fps), K=c.K.copy(),
                               D=c.D.copy(), T_cam_lidar=c.T_cam_lidar.copy(),
                               colour_gains=tuple(float(v) for v in c.colour_gains),
                               colour_offsets=tuple(float(v) for v in c.colour_offsets), model=c.model, **extras))
    lid = config.lidar
    noise = {"range_noise_m": truth.lidar.range_noise_m, "max_range_m": truth.lidar.max_range_m} if truth else {}
    return Rig(LidarSpec(model=lid.model, rpm=float(lid.rpm), return_mode=lid.return_mode, data_port=lid.data_port,
                         position_port=lid.position_port, **noise), tuple(cams), dict(config.fusion))


def rig_dict(rig: Rig) -> dict[str, Any]:
    """The rig-file mapping of a simulated rig (calib.rig's format)."""
    return config_to_dict(to_config(rig))


def write_rig(rig: Rig, path: str | Path) -> Path:
    """Write a simulated rig as rig.yaml, through calib.rig."""
    return save_rig(to_config(rig), path)


def read_rig(path: str | Path, truth: Rig | None = None) -> Rig:
    """Read and validate rig.yaml through calib.rig, as a simulated rig (see `from_config`)."""
    return from_config(load_rig(path), truth)


def sim_camera_dict(cam: CameraSpec) -> dict[str, Any]:
    """The simulator-only truth of a camera: response, sensor and frame phase."""
    s = cam.sensor
    return {"name": cam.name, "phase_s": cam.phase_s, "fov_deg": list(cam.fov_deg()),
            "response": {"gain": list(cam.response.gain), "offset": list(cam.response.offset),
                         "gamma": list(cam.response.gamma),
                         "formula": "out = gain * srgb(albedo * exposure) ** gamma + offset"},
            "sensor": {k: getattr(s, k) for k in s.__dataclass_fields__}}


def dump_yaml(data: Any) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=140)
