"""The rig file (`rig.yaml`): the LiDAR, every camera and the fusion settings that everything reads.

Loading validates every field and names the bad one (`rig.yaml: cameras[1].K: …`), so a wrong rig file
fails in one clear line before a recording starts, not an hour into a replay.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

FUSION_DEFAULTS: dict[str, float] = {"sync_window_s": 0.016, "blur_threshold": 150.0, "dark_threshold": 0.12}
CAMERA_MODELS = ("pinhole", "fisheye")
RETURN_MODES = ("strongest", "last", "dual")


class RigError(ValueError):
    """A rig file that cannot be used; the message names the file and the field."""


@dataclass
class LidarConfig:
    model: str = "Puck Hi-Res"
    rpm: float = 600.0
    return_mode: str = "strongest"
    data_port: int = 2368
    position_port: int = 8308
    bind_address: str = "0.0.0.0"
    sensor_ip: str | None = None  # packets from other addresses are counted and ignored
    topic: str = "/velodyne_packets"
    frame_id: str = "velodyne"


@dataclass
class CameraConfig:
    name: str
    source: str  # V4L2 path or index, file, URL, or sim:<name>
    width: int
    height: int
    fps: float
    topic: str = ""
    model: str = "pinhole"
    K: np.ndarray | None = None  # (3, 3)
    D: np.ndarray | None = None  # (k,) OpenCV order
    T_cam_lidar: np.ndarray | None = None  # (4, 4) LiDAR-frame points → camera frame (x right, y down, z fwd)
    colour_gains: np.ndarray = field(default_factory=lambda: np.ones(3))
    colour_offsets: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        if not self.topic:
            self.topic = f"/{self.name}/image_raw/compressed"


@dataclass
class Rig:
    lidar: LidarConfig
    cameras: list[CameraConfig]
    fusion: dict[str, float] = field(default_factory=lambda: dict(FUSION_DEFAULTS))

    def camera(self, name: str) -> CameraConfig:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"rig has no camera {name!r}; it has {', '.join(c.name for c in self.cameras)}")


class _Checker:
    """Reads typed fields out of the YAML mapping, raising RigError with the field's path."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, where: str, what: str) -> RigError:
        return RigError(f"{self.source}: {where}: {what}")

    def mapping(self, value: Any, where: str) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.fail(where, f"expected a mapping, got {type(value).__name__}")
        return value

    def number(self, d: dict, key: str, where: str, default: Any = None, positive: bool = False) -> float:
        value = d.get(key, default)
        if value is None:
            raise self.fail(f"{where}.{key}", "missing")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(f"{where}.{key}", f"expected a number, got {value!r}")
        if positive and value <= 0:
            raise self.fail(f"{where}.{key}", f"must be positive, got {value!r}")
        return value

    def integer(self, d: dict, key: str, where: str, default: Any = None, lo: int = 1, hi: int = 65535) -> int:
        value = self.number(d, key, where, default)
        if int(value) != value or not lo <= value <= hi:
            raise self.fail(f"{where}.{key}", f"expected an integer in {lo}..{hi}, got {value!r}")
        return int(value)

    def text(self, d: dict, key: str, where: str, default: Any = None, choices: tuple[str, ...] = ()) -> str:
        value = d.get(key, default)
        if value is None:
            raise self.fail(f"{where}.{key}", "missing")
        value = str(value)
        if choices and value not in choices:
            raise self.fail(f"{where}.{key}", f"expected one of {', '.join(choices)}, got {value!r}")
        return value

    def matrix(self, d: dict, key: str, where: str, shape: tuple[int, ...] | None, optional: bool = True):
        value = d.get(key)
        if value is None:
            if optional:
                return None
            raise self.fail(f"{where}.{key}", "missing")
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise self.fail(f"{where}.{key}", f"expected numbers, got {value!r}") from None
        if shape is not None and arr.shape != shape:
            raise self.fail(f"{where}.{key}", f"expected shape {shape}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise self.fail(f"{where}.{key}", "holds NaN or infinite values")
        return arr


def rig_from_dict(data: Any, source: str = "rig") -> Rig:
    """Validate a parsed rig mapping."""
    from recorder.velodyne import get_model  # light: the codec has no heavy imports

    check = _Checker(source)
    data = check.mapping(data, "top level")
    lid = check.mapping(data.get("lidar", {}), "lidar")
    model = check.text(lid, "model", "lidar", "Puck Hi-Res")
    try:
        model = get_model(model).name
    except ValueError as err:
        raise check.fail("lidar.model", str(err)) from None
    lidar = LidarConfig(
        model=model,
        rpm=check.number(lid, "rpm", "lidar", 600.0, positive=True),
        return_mode=check.text(lid, "return_mode", "lidar", "strongest", RETURN_MODES),
        data_port=check.integer(lid, "data_port", "lidar", 2368),
        position_port=check.integer(lid, "position_port", "lidar", 8308),
        bind_address=check.text(lid, "bind_address", "lidar", "0.0.0.0"),
        sensor_ip=str(lid["sensor_ip"]) if lid.get("sensor_ip") else None,
        topic=check.text(lid, "topic", "lidar", "/velodyne_packets"),
        frame_id=check.text(lid, "frame_id", "lidar", "velodyne"),
    )
    cams_raw = data.get("cameras", [])
    if not isinstance(cams_raw, list):
        raise check.fail("cameras", "expected a list")
    cameras, names = [], set()
    for i, raw in enumerate(cams_raw):
        where = f"cameras[{i}]"
        c = check.mapping(raw, where)
        name = check.text(c, "name", where)
        if name in names:
            raise check.fail(f"{where}.name", f"camera name {name!r} used twice")
        names.add(name)
        colour = check.mapping(c.get("colour", {}), f"{where}.colour")
        T = check.matrix(c, "T_cam_lidar", where, (4, 4))
        if T is not None and (np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9 or
                              np.abs(T[:3, :3] @ T[:3, :3].T - np.eye(3)).max() > 1e-6):
            raise check.fail(f"{where}.T_cam_lidar", "not a rigid transform (rotation not orthonormal)")
        D = check.matrix(c, "D", where, None)
        if D is not None and D.ndim != 1:
            raise check.fail(f"{where}.D", f"expected a list of coefficients, got shape {D.shape}")
        cameras.append(CameraConfig(
            name=name,
            source=str(c.get("source", f"sim:{name}")),
            width=check.integer(c, "width", where, lo=1, hi=16384),
            height=check.integer(c, "height", where, lo=1, hi=16384),
            fps=check.number(c, "fps", where, positive=True),
            topic=check.text(c, "topic", where, f"/{name}/image_raw/compressed"),
            model=check.text(c, "model", where, "pinhole", CAMERA_MODELS),
            K=check.matrix(c, "K", where, (3, 3)),
            D=D,
            T_cam_lidar=T,
            colour_gains=check.matrix({"gains": colour.get("gains", [1, 1, 1])}, "gains", f"{where}.colour", (3,)),
            colour_offsets=check.matrix({"offsets": colour.get("offsets", [0, 0, 0])}, "offsets",
                                        f"{where}.colour", (3,)),
        ))
    fusion = dict(FUSION_DEFAULTS)
    for key, value in check.mapping(data.get("fusion", {}), "fusion").items():
        fusion[key] = check.number({key: value}, key, "fusion")
    return Rig(lidar, cameras, fusion)


def load_rig(path: str | Path) -> Rig:
    """Read and validate `rig.yaml`."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as err:
        raise RigError(f"{path}: cannot read rig file: {err.strerror}") from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark else ""
        raise RigError(f"{path}: not valid YAML{where}") from None
    return rig_from_dict(data, str(path))


def _plain(a: Any) -> Any:
    return None if a is None else np.asarray(a, np.float64).round(12).tolist()


def rig_to_dict(rig: Rig) -> dict[str, Any]:
    lid = rig.lidar
    return {
        "version": 1,
        "lidar": {k: v for k, v in lid.__dict__.items() if v is not None},
        "cameras": [
            {k: v for k, v in {
                "name": c.name, "topic": c.topic, "source": c.source, "width": c.width, "height": c.height,
                "fps": float(c.fps), "model": c.model, "K": _plain(c.K), "D": _plain(c.D),
                "T_cam_lidar": _plain(c.T_cam_lidar),
                "colour": {"gains": _plain(c.colour_gains), "offsets": _plain(c.colour_offsets)},
            }.items() if v is not None}
            for c in rig.cameras
        ],
        "fusion": {k: float(v) for k, v in rig.fusion.items()},
    }


def save_rig(rig: Rig, path: str | Path) -> Path:
    path = Path(path)
    path.write_text(yaml.safe_dump(rig_to_dict(rig), sort_keys=False, default_flow_style=None, width=140))
    return path
