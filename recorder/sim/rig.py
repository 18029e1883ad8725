"""The simulated rig: a Puck Hi-Res with four outward cameras, as true values and as a nominal rig file.

The *true* rig is what the simulator renders with: each camera's exact intrinsics (OpenCV pinhole with
k1, k2, p1, p2, k3), its exact mounting (`T_cam_lidar` maps LiDAR-frame points into the OpenCV camera frame:
x right, y down, z forward), its colour response and sensor. The *nominal* rig is what a user would have
before calibrating: the design drawing's mounting (round numbers; the truth deviates from it by a few mm
and a fraction of a degree, seeded, as mechanical tolerance does), factory intrinsics a little off, and
identity colour correction. The rig frame is the LiDAR frame.

The field profile adds what a webcam on a trolley does (`FieldCamera`: UVC exposure and frame-rate control,
rolling shutter, colour crosstalk, ISP, fixed-pattern noise, stamp latency and drops) and what the LiDAR
does (`FieldLidar`: weak returns drop out, per-laser range offsets and intensity gains, mixed pixels, dust),
each drawn from the profile's spreads by the seed; and its nominal rig is hand-measured (several degrees and
centimetres off the truth) instead of a design drawing.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import yaml

from calib.camera import field_of_view_deg, rotation, transform_error
from calib.rig import SIM_SCHEME, CameraConfig, LidarConfig, Rig

from .profile import IDEAL, CameraSpec, LidarSpec, Profile, RigSpec, get_profile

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
class FieldCamera:
    """A UVC webcam's behaviour on top of its sensor (field profile), as realised for one camera.

    Exposure lengthens to the fastest frame interval, gain rises to `gain_knee`, then exposure lengthens up
    to `max_exposure_s` and gain to `max_gain`; the frame rate is the highest of `frame_rates` whose interval
    holds the exposure. Rows are read out over `readout_s` (rolling shutter).
    The sensor's colour crosstalk `mixing` (3×3, rows sum to 1) is left uncorrected by the ISP, which white
    balances (grey world, settling over `awb_tau_s`, wandering by `awb_drift`), denoises (more at high gain)
    and sharpens. Stamps are capture (mid-exposure, middle row) + `latency_s` + N(0, `jitter_s`); a frame is
    dropped with probability `drop_rate` or delivered as a copy of the previous one with `dup_rate`. JPEG
    quality follows a rate controller aiming at `bitrate_bps`."""

    max_exposure_s: float
    frame_rates: tuple[float, ...]
    max_gain: float
    vignetting: float  # corner / centre brightness (a radial falloff 1 + (v - 1) r², r = 1 at the corners)
    latency_s: float
    jitter_s: float
    drop_rate: float
    dup_rate: float
    readout_s: float
    mixing: tuple[tuple[float, float, float], ...]
    awb_tau_s: float
    awb_drift: float
    denoise: float
    sharpen: float
    prnu: float
    dsnu_e: float
    column_dn: float
    row_noise_e: float
    hot_pixels: int
    hot_e_per_s: tuple[float, float]  # dark current of the hot pixels, electrons per second (range)
    bitrate_bps: float
    ae_speed: float = 0.5  # share of the brightness error the auto-exposure corrects per frame (log scale)
    gain_knee: float = 4.0  # gain reached at the fastest frame rate before exposures lengthen and it drops
    awb_drift_tau_s: float = 8.0
    jpeg_quality_range: tuple[int, int] = (40, 92)

    def summary(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["mixing"] = [list(r) for r in self.mixing]
        d["frame_rates"] = list(self.frame_rates)
        d["hot_e_per_s"] = list(self.hot_e_per_s)
        d["jpeg_quality_range"] = list(self.jpeg_quality_range)
        return d


@dataclass(frozen=True, eq=False)
class CameraTruth:
    """What only the simulator knows of one rig camera: its colour response, sensor and frame phase, and
    (field profile) its webcam behaviour.

    `camera` is the true rig's camera itself (exact intrinsics and mounting), not a copy of its fields."""

    camera: CameraConfig
    response: ColourResponse = field(default_factory=ColourResponse)
    sensor: SensorSpec = field(default_factory=SensorSpec)
    phase_s: float = 0.0  # first frame time after the recording start (free-running cameras)
    field: FieldCamera | None = None  # None: the ideal camera (fixed 30 fps, global shutter, no ISP)

    @property
    def name(self) -> str:
        return self.camera.name

    def fov_deg(self) -> tuple[float, float]:
        c = self.camera
        return field_of_view_deg(c.K, c.D, c.width, c.height, c.model)


@dataclass(frozen=True)
class FieldLidar:
    """The LiDAR's own weaknesses (field profile), as realised for one sensor.

    A return is detected with probability sigmoid(ln(P / P0) / `detect_sigma`), P = reflectivity/100 ·
    cos(incidence) / range², P0 = 1 / `white_range_m`² (so a white target facing the sensor is seen to
    `white_range_m`, a 10 % one to a third of that, less at grazing angles). Each laser adds its
    `range_offset_m` to every range and multiplies its intensity by `intensity_gain` (a calibration table's
    entries). A firing whose beam straddles a depth step of more than `mixed_edge_m` returns, with
    probability `mixed_prob`, a range in between (mixed pixel); `dust_rate` of firings are answered by
    dust within 3 m."""

    range_offset_m: tuple[float, ...]  # per laser (index = laser id, 0 = lowest beam for the Puck / VLP-16)
    intensity_gain: tuple[float, ...]
    white_range_m: float
    detect_sigma: float
    mixed_prob: float
    mixed_edge_m: float
    dust_rate: float

    def detect_probability(self, reflectivity: np.ndarray, cos_incidence: np.ndarray, range_m: np.ndarray
                           ) -> np.ndarray:
        p = np.maximum(reflectivity, 1e-3) / 100.0 * np.maximum(cos_incidence, 1e-4) / np.maximum(range_m, 0.1) ** 2
        x = np.log(p * self.white_range_m ** 2) / self.detect_sigma
        return 1.0 / (1.0 + np.exp(-np.clip(x, -50, 50)))

    def summary(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["range_offset_m"] = list(self.range_offset_m)
        d["intensity_gain"] = list(self.intensity_gain)
        d["detection"] = ("p = 1 / (1 + exp(-ln(P * white_range_m^2) / detect_sigma)), "
                          "P = reflectivity/100 * cos(incidence) / range^2")
        return d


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
    field: FieldLidar | None = None  # None: every firing that hits something returns, exactly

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
    profile: Profile = IDEAL

    def camera(self, name: str) -> CameraTruth:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"no camera {name!r} in the rig; cameras: {', '.join(c.name for c in self.cameras)}")

    def with_cameras(self, names: tuple[str, ...] | list[str]) -> SimRig:
        """The same rig with only the named cameras, in that order."""
        return SimRig(self.rig.with_cameras(names), tuple(self.camera(n) for n in names), self.lidar, self.profile)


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
# The field profile's webcams: longest exposure, frame rates offered, largest gain, corner/centre brightness.
_FIELD_CAMERAS = {
    "cam_front": (1 / 7.5, (30.0, 15.0, 7.5), 8.0, 0.62),
    "cam_left": (1 / 10, (30.0, 20.0, 15.0, 10.0), 10.0, 0.50),
    "cam_back": (1 / 15, (30.0, 15.0), 8.0, 0.56),
    "cam_right": (1 / 10, (30.0, 15.0, 10.0), 12.0, 0.70),
}
MOUNT_RADIUS_M = 0.065
MOUNT_HEIGHT_M = 0.095
WIDTH, HEIGHT, FPS = 1280, 720, 30.0


def design_mounts() -> dict[str, np.ndarray]:
    """The design drawing: cameras exactly 90° apart, 65 mm out, 95 mm above the LiDAR centre."""
    return {name: mount(yaw, MOUNT_RADIUS_M, MOUNT_HEIGHT_M) for name, yaw, *_ in _CAMERAS}


def field_camera(name: str, spec: CameraSpec, rng: np.random.Generator) -> FieldCamera:
    """One camera's webcam behaviour drawn from the profile's spreads."""
    max_exp, rates, max_gain, vignetting = _FIELD_CAMERAS[name]
    c = rng.uniform(*spec.mixing)
    m = np.eye(3) * (1 - c) + (1 - np.eye(3)) * c / 2 * rng.uniform(0.6, 1.4, (3, 3))
    m /= m.sum(1, keepdims=True)
    return FieldCamera(
        max_exposure_s=max_exp, frame_rates=rates, max_gain=max_gain, vignetting=vignetting,
        latency_s=float(rng.uniform(*spec.latency_s)), jitter_s=float(rng.uniform(*spec.jitter_s)),
        drop_rate=spec.drop_rate, dup_rate=spec.dup_rate, readout_s=float(rng.uniform(*spec.readout_s)),
        mixing=tuple(tuple(float(v) for v in row) for row in m), awb_tau_s=spec.awb_tau_s,
        awb_drift=spec.awb_drift, denoise=spec.denoise, sharpen=spec.sharpen, prnu=spec.prnu, dsnu_e=spec.dsnu_e,
        column_dn=spec.column_dn, row_noise_e=spec.row_noise_e, hot_pixels=spec.hot_pixels,
        hot_e_per_s=(300.0, 3000.0), bitrate_bps=float(rng.uniform(*spec.bitrate_mbps) * 1e6))


def field_lidar(spec: LidarSpec, lasers: int, rng: np.random.Generator) -> FieldLidar:
    """The LiDAR's weaknesses drawn from the profile's spreads (one range offset and gain per laser)."""
    offsets = np.clip(rng.normal(0, spec.range_offset_m, lasers), -2.5 * spec.range_offset_m,
                      2.5 * spec.range_offset_m)
    gains = np.clip(rng.normal(1, spec.intensity_gain, lasers), 0.6, 1.5)
    return FieldLidar(tuple(float(v) for v in offsets), tuple(float(v) for v in gains), spec.white_range_m,
                      spec.detect_sigma, spec.mixed_prob, spec.mixed_edge_m, spec.dust_rate)


def default_rig(seed: int = 0, lidar: str = "Puck Hi-Res", dual: bool = False, profile: str | Profile = IDEAL
                ) -> SimRig:
    """The true rig for `seed`: mounts deviate from the drawing by ~0.25° and ~2.5 mm (seeded). The profile
    adds its camera and LiDAR behaviour (drawn from its own streams, so the rig itself is the same)."""
    prof = get_profile(profile)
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
    lidar_truth = LidarTruth()
    if prof.camera.uvc:
        frng = np.random.default_rng(np.random.SeedSequence([seed, 0xCA3F1E]))
        truths = [replace(t, field=field_camera(t.name, prof.camera, frng)) for t in truths]
    if prof.lidar.field:
        from calib.lidar_models import get_model

        lrng = np.random.default_rng(np.random.SeedSequence([seed, 0x11DF1E]))
        ls = prof.lidar
        lidar_truth = LidarTruth(clock_offset_s=ls.clock_offset_s, clock_drift_ppm=ls.clock_drift_ppm,
                                 receive_jitter_s=ls.receive_jitter_s,
                                 field=field_lidar(ls, get_model(lidar).num_lasers, lrng))
    return SimRig(rig, tuple(truths), lidar_truth, prof)


def hand_measured(t_cam_lidar: np.ndarray, spec: RigSpec, rng: np.random.Generator) -> np.ndarray:
    """A mounting as measured by hand: the truth turned by `spec.rotation_deg` (about a random axis) and
    moved by `spec.translation_m` (in a random direction)."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    move = rng.normal(size=3)
    move /= np.linalg.norm(move)
    err = np.eye(4)
    err[:3, :3] = rotation(axis * np.deg2rad(rng.uniform(*spec.rotation_deg)))
    err[:3, 3] = move * rng.uniform(*spec.translation_m)
    return err @ t_cam_lidar


def nominal_rig(truth: SimRig, seed: int = 0) -> Rig:
    """What the user has before calibration: drawing mounts (or, field profile, hand-measured ones), factory
    intrinsics (f ±0.4 %, principal point ±4 px, distortion ±5 %) and identity colour correction."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x90A]))
    hand = np.random.default_rng(np.random.SeedSequence([seed, 0x4A2D]))
    designs = design_mounts()
    cams = []
    for cam in truth.rig.cameras:
        k = cam.K.copy()
        k[0, 0] *= 1 + rng.uniform(-0.004, 0.004)
        k[1, 1] = k[0, 0]
        k[:2, 2] += rng.uniform(-4, 4, 2)
        d = cam.D * (1 + rng.uniform(-0.05, 0.05, 5))
        mount_ = designs.get(cam.name, cam.T_cam_lidar)
        if truth.profile.rig.hand_measured:
            mount_ = hand_measured(cam.T_cam_lidar, truth.profile.rig, hand)
        cams.append(replace(cam, K=k, D=d, T_cam_lidar=mount_, colour_gains=np.ones(3), colour_offsets=np.zeros(3),
                            colour_exposure_s=None))
    return replace(truth.rig, cameras=tuple(cams))


def nominal_error(truth: Rig, nominal: Rig) -> dict[str, dict[str, float]]:
    """Per camera, how far the nominal mounting is from the truth (mm, degrees)."""
    out = {}
    for t in truth.cameras:
        n = nominal.camera(t.name)
        mm, deg = transform_error(n.T_cam_lidar, t.T_cam_lidar)
        out[t.name] = {"translation_mm": round(mm * 1000, 3), "rotation_deg": round(deg, 4)}
    return out


def sim_camera_dict(cam: CameraTruth) -> dict[str, Any]:
    """The simulator-only truth of a camera: response, sensor and frame phase (and its webcam behaviour)."""
    s = cam.sensor
    d = {"name": cam.name, "phase_s": cam.phase_s, "fov_deg": list(cam.fov_deg()),
         "response": {"gain": list(cam.response.gain), "offset": list(cam.response.offset),
                      "gamma": list(cam.response.gamma),
                      "formula": "out = gain * srgb(albedo * exposure) ** gamma + offset"},
         "sensor": {k: getattr(s, k) for k in s.__dataclass_fields__}}
    if cam.field is not None:
        d["field"] = cam.field.summary()
    return d


def dump_yaml(data: Any) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=140)
