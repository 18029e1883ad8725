"""The rig file (`rig.yaml`): the LiDAR, every camera and the fusion settings that everything reads.

Loading is strict and names the bad field in one line (`rig.yaml: cameras[1].K: …`): an unknown key (with
the closest valid name), a value that cannot be right (NaN, a focal length ≤ 0, a principal point outside
the image, a non-rotation in `T_cam_lidar`, a camera name that cannot be a topic), so a wrong rig file
fails before a recording starts, not an hour into a replay.
"""

from __future__ import annotations

import difflib
import ipaddress
import math
import re
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .camera import FISHEYE_D_LENGTH, LENS_MODELS, PINHOLE_D_LENGTHS, is_rotation
from .lidar_models import UnknownModelError, get_model

RETURN_MODES = ("strongest", "last", "dual")
RIG_FILE_VERSION = 1
CAMERA_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")  # a ROS name: the camera's topics are built from it
TEST_PATTERN_SCHEME = "testpattern:"  # the recorder's own moving test pattern
SIM_SCHEME = "sim:"  # a camera of the simulated rig (only `litmap sim` renders it)


class RigError(ValueError):
    """A rig file that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class FusionSettings:
    """Settings of the per-frame stages (DESIGN.md §5 and §7)."""

    sync_window_s: float = 0.016  # a camera frame further than this from the rotation's time is not used
    blur_threshold: float = 150.0  # variance of the Laplacian below this means blurred
    dark_threshold: float = 0.12  # mean brightness (0..1) below this means the frame is enhanced


@dataclass(frozen=True)
class LidarConfig:
    model: str = "Puck Hi-Res"
    rpm: float = 600.0
    return_mode: str = "strongest"
    data_port: int = 2368
    position_port: int = 8308
    bind_address: str = "0.0.0.0"
    sensor_ip: str | None = None  # packets from other addresses are counted and ignored
    frame_id: str = "velodyne"


@dataclass(frozen=True, eq=False)
class CameraConfig:
    """One camera of the rig. Intrinsics and mounting are None until known (a recorder needs neither)."""

    name: str
    source: str | None  # V4L2 path or index, video file, URL, testpattern:NAME, sim:NAME (the simulator's)
    width: int
    height: int
    fps: float
    model: str = "pinhole"  # or fisheye
    K: np.ndarray | None = None  # (3, 3)
    D: np.ndarray | None = None  # OpenCV order: pinhole (k1, k2, p1, p2[, k3[, k4, k5, k6]]), fisheye (k1..k4)
    T_cam_lidar: np.ndarray | None = None  # (4, 4) LiDAR-frame points → camera frame (x right, y down, z fwd)
    colour_gains: np.ndarray = field(default_factory=lambda: np.ones(3))  # reference = gain × measured + offset
    colour_offsets: np.ndarray = field(default_factory=lambda: np.zeros(3))
    colour_matrix: np.ndarray | None = None  # optional 3×3 applied before the offsets (replaces the gains)
    colour_exposure_s: float | None = None  # exposure time × gain of the frames the correction was fitted on
    # the device's gain control value that means 1× (V4L2 leaves gain's units to the device): the recorder
    # stores a frame's gain as a multiple of it, and no gain without it
    gain_unity: float | None = None
    # how long after its capture (mid-exposure) the camera's frames are stamped (USB transfer, the driver,
    # the recorder's wake-up): subtracted from every frame's stamp where the replay reads them
    latency_s: float = 0.0

    @property
    def T_lidar_cam(self) -> np.ndarray:
        """Camera-frame points → LiDAR frame (the camera's pose on the rig)."""
        if self.T_cam_lidar is None:
            raise ValueError(f"camera {self.name} has no T_cam_lidar in the rig file")
        return np.linalg.inv(self.T_cam_lidar)

    @property
    def calibrated(self) -> bool:
        """True when the camera can be projected into: intrinsics and mounting both known."""
        return self.K is not None and self.D is not None and self.T_cam_lidar is not None


@dataclass(frozen=True)
class Rig:
    lidar: LidarConfig
    cameras: tuple[CameraConfig, ...]
    fusion: FusionSettings = field(default_factory=FusionSettings)

    def camera(self, name: str) -> CameraConfig:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        have = ", ".join(c.name for c in self.cameras) or "none"
        raise KeyError(f"rig has no camera {name!r}; it has {have}")

    @property
    def latencies(self) -> dict[str, float]:
        """Per camera, seconds its frames' stamps lag their capture (`CameraConfig.latency_s`)."""
        return {c.name: c.latency_s for c in self.cameras}

    def with_cameras(self, names: tuple[str, ...] | list[str]) -> Rig:
        """The same rig with only the named cameras, in that order."""
        return replace(self, cameras=tuple(self.camera(n) for n in names))


# ------------------------------------------------------------------------------------------- loading


class _Fields:
    """Reads the typed fields of one YAML mapping; every problem names the file and the field's path."""

    def __init__(self, source: str, where: str, value: Any, allowed: tuple[str, ...]) -> None:
        self.source, self.where = source, where
        if not isinstance(value, dict):
            raise self.fail("", f"expected a mapping, got {_kind(value)}")
        for key in value:
            if key == "topic":
                raise self.fail(key, "recordings use fixed topic names, built from the camera name; remove "
                                     "this field")
            if not isinstance(key, str) or key not in allowed:
                close = difflib.get_close_matches(str(key), allowed, n=1, cutoff=0.6)
                hint = f"; did you mean {close[0]!r}?" if close else f"; valid fields: {', '.join(allowed)}"
                raise self.fail(str(key), f"unknown field{hint}")
        self.d = value

    def path(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where and key else (self.where or key or "top level")

    def fail(self, key: str, what: str) -> RigError:
        return RigError(f"{self.source}: {self.path(key)}: {what}")

    def has(self, key: str) -> bool:
        return self.d.get(key) is not None

    def number(self, key: str, default: float | None = None, lo: float = -math.inf, hi: float = math.inf,
               lo_open: bool = False) -> float:
        value = self.d.get(key, default)
        if value is None:
            raise self.fail(key, "missing")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise self.fail(key, f"expected a finite number, got {value!r}")
        if value < lo or value > hi or (lo_open and value == lo):
            span = f"{'above' if lo_open else 'at least'} {lo:g}" if hi == math.inf else \
                f"in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
            raise self.fail(key, f"must be {span}, got {value!r}")
        return float(value)

    def integer(self, key: str, default: int | None = None, lo: int = 1, hi: int = 65535) -> int:
        value = self.d.get(key, default)
        if value is None:
            raise self.fail(key, "missing")
        if isinstance(value, bool) or not isinstance(value, int) and not (isinstance(value, float)
                                                                          and value.is_integer()):
            raise self.fail(key, f"expected an integer in {lo}..{hi}, got {value!r}")
        if not lo <= value <= hi:
            raise self.fail(key, f"expected an integer in {lo}..{hi}, got {value!r}")
        return int(value)

    def text(self, key: str, default: str | None = None, choices: tuple[str, ...] = ()) -> str:
        value = self.d.get(key, default)
        if value is None:
            raise self.fail(key, "missing")
        if not isinstance(value, (str, int)) or isinstance(value, bool):
            raise self.fail(key, f"expected text, got {_kind(value)}")
        value = str(value)
        if not value.strip():
            raise self.fail(key, "must not be empty")
        if choices and value not in choices:
            raise self.fail(key, f"expected one of {', '.join(choices)}, got {value!r}")
        return value

    def array(self, key: str, shape: tuple[int, ...] | None = None, default: Any = None) -> np.ndarray | None:
        value = self.d.get(key, default)
        if value is None:
            return None
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise self.fail(key, f"expected numbers, got {value!r}") from None
        if shape is not None and arr.shape != shape:
            raise self.fail(key, f"expected shape {shape}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise self.fail(key, "holds NaN or infinite values")
        return arr

    def address(self, key: str, default: str | None = None) -> str | None:
        value = self.d.get(key, default)
        if value is None:
            return None
        text = self.text(key, default)
        if text != "localhost":
            try:
                ipaddress.ip_address(text)
            except ValueError:
                raise self.fail(key, f"expected an IP address such as 192.168.1.201, got {text!r}") from None
        return text


def _kind(value: Any) -> str:
    return "nothing" if value is None else type(value).__name__


def _lidar(source: str, value: Any) -> LidarConfig:
    f = _Fields(source, "lidar", value, ("model", "rpm", "return_mode", "data_port", "position_port",
                                         "bind_address", "sensor_ip", "frame_id"))
    try:
        model = get_model(f.text("model", "Puck Hi-Res")).name
    except UnknownModelError as err:
        raise f.fail("model", str(err)) from None
    lidar = LidarConfig(
        model=model,
        rpm=f.number("rpm", 600.0, 300.0, 1200.0),  # what the sensors' web interface accepts
        return_mode=f.text("return_mode", "strongest", RETURN_MODES),
        data_port=f.integer("data_port", 2368),
        position_port=f.integer("position_port", 8308),
        bind_address=f.address("bind_address", "0.0.0.0") or "0.0.0.0",
        sensor_ip=f.address("sensor_ip"),
        frame_id=f.text("frame_id", "velodyne"),
    )
    if lidar.position_port == lidar.data_port:
        raise f.fail("position_port", f"same as data_port ({lidar.data_port})")
    return lidar


def camera_name_problem(name: str) -> str | None:
    """Why `name` cannot name a rig camera, or None when it can."""
    if CAMERA_NAME.match(name):
        return None
    return f"camera names become topics (/{name}/…): use letters, digits and _, starting with a letter"


def _camera(source: str, where: str, value: Any) -> CameraConfig:
    f = _Fields(source, where, value, ("name", "source", "width", "height", "fps", "model", "K", "D",
                                       "T_cam_lidar", "colour", "gain_unity", "latency_s"))
    name = f.text("name")
    bad = camera_name_problem(name)
    if bad:
        raise f.fail("name", f"{bad}; got {name!r}")
    width, height = f.integer("width", lo=1, hi=16384), f.integer("height", lo=1, hi=16384)
    model = f.text("model", "pinhole", LENS_MODELS)
    K = f.array("K", (3, 3))
    if K is not None:
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise f.fail("K", f"focal lengths must be positive, got fx={K[0, 0]:g}, fy={K[1, 1]:g}")
        if not (0 <= K[0, 2] <= width and 0 <= K[1, 2] <= height):
            raise f.fail("K", f"principal point ({K[0, 2]:g}, {K[1, 2]:g}) lies outside the "
                              f"{width}×{height} image")
        if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
            raise f.fail("K", "expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    D = f.array("D")
    if D is not None:
        lengths = (FISHEYE_D_LENGTH,) if model == "fisheye" else PINHOLE_D_LENGTHS
        if D.ndim != 1 or len(D) not in lengths:
            raise f.fail("D", f"a {model} lens takes {' or '.join(map(str, lengths))} coefficients, "
                              f"got shape {D.shape}")
    T = f.array("T_cam_lidar", (4, 4))
    if T is not None:
        if np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9 or not is_rotation(T[:3, :3]):
            raise f.fail("T_cam_lidar", "not a rigid transform (rotation not orthonormal with determinant 1, "
                                        "or last row not 0 0 0 1)")
        if np.linalg.norm(T[:3, 3]) > 100:
            raise f.fail("T_cam_lidar", f"camera {np.linalg.norm(T[:3, 3]):.0f} m from the LiDAR: not a rig")
    c = _Fields(source, f"{where}.colour", f.d.get("colour", {}) or {}, ("gains", "offsets", "matrix", "exposure_s"))
    gains = c.array("gains", (3,), [1, 1, 1])
    if gains is not None and np.any(gains <= 0):
        raise c.fail("gains", f"must be positive, got {gains.tolist()}")
    return CameraConfig(
        name=name, source=f.text("source") if f.has("source") else None, width=width, height=height,
        fps=f.number("fps", lo=0.1, hi=1000.0), model=model, K=K, D=D, T_cam_lidar=T,
        colour_gains=gains, colour_offsets=c.array("offsets", (3,), [0, 0, 0]),
        colour_matrix=c.array("matrix", (3, 3)),
        colour_exposure_s=c.number("exposure_s", lo=0.0, hi=100.0, lo_open=True) if c.has("exposure_s") else None,
        gain_unity=f.number("gain_unity", lo=0.0, hi=1e6, lo_open=True) if f.has("gain_unity") else None,
        latency_s=f.number("latency_s", lo=0.0, hi=1.0) if f.has("latency_s") else 0.0)


def _fusion(source: str, value: Any) -> FusionSettings:
    f = _Fields(source, "fusion", value, tuple(x.name for x in fields(FusionSettings)))
    default = FusionSettings()
    return FusionSettings(
        sync_window_s=f.number("sync_window_s", default.sync_window_s, 0.0, 1.0, lo_open=True),
        blur_threshold=f.number("blur_threshold", default.blur_threshold, 0.0),
        dark_threshold=f.number("dark_threshold", default.dark_threshold, 0.0, 1.0),
    )


def rig_from_dict(data: Any, source: str = "rig") -> Rig:
    """Validate a parsed rig mapping; `source` names it in messages."""
    top = _Fields(source, "", data, ("version", "lidar", "cameras", "fusion"))
    if top.has("version"):
        top.integer("version", lo=RIG_FILE_VERSION, hi=RIG_FILE_VERSION)
    cams = data.get("cameras") or []
    if not isinstance(cams, list):
        raise top.fail("cameras", f"expected a list, got {_kind(cams)}")
    cameras: list[CameraConfig] = []
    for i, raw in enumerate(cams):
        cam = _camera(source, f"cameras[{i}]", raw)
        if any(c.name == cam.name for c in cameras):
            raise RigError(f"{source}: cameras[{i}].name: camera name {cam.name!r} used twice")
        cameras.append(cam)
    lidar = data.get("lidar")
    fusion = data.get("fusion")
    return Rig(_lidar(source, {} if lidar is None else lidar), tuple(cameras),
               _fusion(source, {} if fusion is None else fusion))


def parse_rig(text: str, source: str = "rig") -> Rig:
    """Validate a rig file's text (e.g. the copy a recording carries in its metadata)."""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark else ""
        raise RigError(f"{source}: not valid YAML{where}") from None
    return rig_from_dict(data, source)


def load_rig(path: str | Path) -> Rig:
    """Read and validate `rig.yaml`."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise RigError(f"{path}: cannot read rig file: {err.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise RigError(f"{path}: not a text rig file (binary data at byte {err.start})") from None
    if "\x00" in text:
        raise RigError(f"{path}: not a text rig file (binary data at byte {text.index(chr(0))})")
    return parse_rig(text, str(path))


# ------------------------------------------------------------------------------------------- writing


def _plain(a: Any) -> Any:
    return None if a is None else np.asarray(a, np.float64).round(12).tolist()


def rig_to_dict(rig: Rig) -> dict[str, Any]:
    """The rig as the plain mapping `rig.yaml` holds (what `rig_from_dict` reads back)."""
    lid = rig.lidar
    return {
        "version": RIG_FILE_VERSION,
        "lidar": {k.name: getattr(lid, k.name) for k in fields(lid) if getattr(lid, k.name) is not None},
        "cameras": [
            {k: v for k, v in {
                "name": c.name, "source": c.source, "width": c.width, "height": c.height,
                "fps": float(c.fps), "model": c.model, "K": _plain(c.K), "D": _plain(c.D),
                "T_cam_lidar": _plain(c.T_cam_lidar),
                "colour": {k2: v2 for k2, v2 in {"gains": _plain(c.colour_gains), "offsets": _plain(c.colour_offsets),
                                                 "matrix": _plain(c.colour_matrix),
                                                 "exposure_s": c.colour_exposure_s}.items() if v2 is not None},
                "gain_unity": c.gain_unity, "latency_s": float(c.latency_s) if c.latency_s else None,
            }.items() if v is not None}
            for c in rig.cameras
        ],
        "fusion": {k.name: float(getattr(rig.fusion, k.name)) for k in fields(rig.fusion)},
    }


def dump_rig(rig: Rig) -> str:
    """The text of `rig.yaml` for this rig."""
    return yaml.safe_dump(rig_to_dict(rig), sort_keys=False, default_flow_style=None, width=140)


def save_rig(rig: Rig, path: str | Path) -> Path:
    path = Path(path)
    path.write_text(dump_rig(rig))
    return path
