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
from typing import Any

import numpy as np
import yaml

from calib.camera import field_of_view_deg, rotation
from calib.rig import SIM_SCHEME, CameraConfig, LidarConfig, Rig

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


@dataclass(frozen=True, eq=False)
class CameraTruth:
    """What only the simulator knows of one rig camera: its colour response, sensor and frame phase.

    `camera` is the true rig's camera itself (exact intrinsics and mounting), not a copy of its fields."""

    camera: CameraConfig
    response: ColourResponse = field(default_factory=ColourResponse)
    sensor: SensorSpec = field(default_factory=SensorSpec)
    phase_s: float = 0.0  # first frame time after the recording start (free-running cameras)

    @property
    def name(self) -> str:
        return self.camera.name

    def fov_deg(self) -> tuple[float, float]:
        c = self.camera
        return field_of_view_deg(c.K, c.D, c.width, c.height, c.model)


@dataclass(frozen=True)
class LidarTruth:
    """What only the simulator knows of the LiDAR, its clock included.

    The sensor's own clock (the µs stamp in every packet) reads `clock_offset_s` ahead of the host's at the
    recording start and runs `clock_drift_ppm` fast; host receive stamps lag the packet by the network and
    a queueing delay (exponential, mean `receive_jitter_s`). Cameras are stamped on the host clock."""

    range_noise_m: float = 0.02
    max_range_m: float = 100.0
    clock_offset_s: float = 0.0
    clock_drift_ppm: float = 0.0
    receive_jitter_s: float = 25e-6

    def sensor_time(self, t: np.ndarray) -> np.ndarray:
        """The sensor clock's reading (s since the epoch's start) at true time t."""
        if not self.clock_offset_s and not self.clock_drift_ppm:
            return t
        return t * (1.0 + self.clock_drift_ppm * 1e-6) + self.clock_offset_s


@dataclass(frozen=True)
class SimRig:
    """The true rig (`calib.rig.Rig`, what every stage reads) and the simulator's own truth about it."""

    rig: Rig
    cameras: tuple[CameraTruth, ...]  # one per rig camera, in the rig's order
    lidar: LidarTruth = field(default_factory=LidarTruth)

    def camera(self, name: str) -> CameraTruth:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"no camera {name!r} in the rig; cameras: {', '.join(c.name for c in self.cameras)}")

    def with_cameras(self, names: tuple[str, ...] | list[str]) -> SimRig:
        """The same rig with only the named cameras, in that order."""
        return SimRig(self.rig.with_cameras(names), tuple(self.camera(n) for n in names), self.lidar)


REFERENCE_LUX = 480.0


def reference_exposure(sensor: SensorSpec) -> float:
    """The exposure × gain at which the true colour correction gives the albedo itself: where albedo 1 fills
    the sensor at the LIGHT level. Normalising a frame to it makes colours the albedo × lux / 480."""
    return 1.0 / (REFERENCE_LUX * sensor.sensitivity)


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


def default_rig(seed: int = 0, lidar: str = "Puck Hi-Res", dual: bool = False) -> SimRig:
    """The true rig for `seed`: mounts deviate from the drawing by ~0.25° and ~2.5 mm (seeded)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x816]))
    truths = []
    designs = design_mounts()
    for name, _yaw, hfov, d, dc, aspect, response, sensor in _CAMERAS:
        dist = np.asarray(d, np.float64)
        k = _intrinsics(WIDTH, HEIGHT, hfov, dist, dc, aspect)
        wobble = np.eye(4)
        wobble[:3, :3] = rotation(np.clip(rng.normal(0, np.deg2rad(0.25), 3), -0.01, 0.01))
        wobble[:3, 3] = np.clip(rng.normal(0, 0.0025, 3), -0.006, 0.006)
        t_cam_lidar = wobble @ designs[name]
        gains, offsets = response.correction()
        camera = CameraConfig(name=name, source=f"{SIM_SCHEME}{name}", width=WIDTH, height=HEIGHT, fps=FPS, K=k,
                              D=dist, T_cam_lidar=t_cam_lidar, colour_gains=np.asarray(gains),
                              colour_offsets=np.asarray(offsets),
                              colour_exposure_s=reference_exposure(sensor))
        truths.append(CameraTruth(camera, response, sensor, phase_s=float(rng.uniform(0, 1 / FPS))))
    rig = Rig(LidarConfig(model=lidar, return_mode="dual" if dual else "strongest"),
              tuple(t.camera for t in truths))
    return SimRig(rig, tuple(truths))


def nominal_rig(truth: SimRig, seed: int = 0) -> Rig:
    """What the user has before calibration: drawing mounts, factory intrinsics (f ±0.4 %, principal point
    ±4 px, distortion ±5 %) and identity colour correction."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x90A]))
    designs = design_mounts()
    cams = []
    for cam in truth.rig.cameras:
        k = cam.K.copy()
        k[0, 0] *= 1 + rng.uniform(-0.004, 0.004)
        k[1, 1] = k[0, 0]
        k[:2, 2] += rng.uniform(-4, 4, 2)
        d = cam.D * (1 + rng.uniform(-0.05, 0.05, 5))
        cams.append(replace(cam, K=k, D=d, T_cam_lidar=designs.get(cam.name, cam.T_cam_lidar),
                            colour_gains=np.ones(3), colour_offsets=np.zeros(3), colour_exposure_s=None))
    return replace(truth.rig, cameras=tuple(cams))


def sim_camera_dict(cam: CameraTruth) -> dict[str, Any]:
    """The simulator-only truth of a camera: response, sensor and frame phase."""
    s = cam.sensor
    return {"name": cam.name, "phase_s": cam.phase_s, "fov_deg": list(cam.fov_deg()),
            "response": {"gain": list(cam.response.gain), "offset": list(cam.response.offset),
                         "gamma": list(cam.response.gamma),
                         "formula": "out = gain * srgb(albedo * exposure) ** gamma + offset"},
            "sensor": {k: getattr(s, k) for k in s.__dataclass_fields__}}


def dump_yaml(data: Any) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=140)
