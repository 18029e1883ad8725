"""DARK/LIGHT training pairs for the low-light model: the same camera, scene and pose at 0.5 lx and 480 lx.

Each pair is one sharp render of the scene (a pose taken along a scenario's trajectory), exposed twice
through the camera's whole chain at the two light levels, so the only difference is the light. On the
field profile (the default) that chain is the webcam's: settled auto-exposure and gain, shot, read, dark and
fixed-pattern noise on the Bayer mosaic, grey-world white balance, the ISP's denoising and sharpening, JPEG;
the scene is lit by the tunnel's
lamps with their shadows and falloff. A `PairSpec` names the seeds (scenes and rigs), poses
and cameras; `TRAINING` and `HELD_OUT` never share a seed, so the held-out figures are measured on scenes
and rigs the model never saw. Made pairs are cached (`LITMAP_CACHE`, default ~/.cache/litmap).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .camera import CameraSim
from .profile import get_profile
from .rig import default_rig
from .scene import build_scene
from .trajectory import make_trajectory
from .uvc import UvcCamera

DARK_LUX = 0.5
LIGHT_LUX = 480.0
CACHE_VERSION = 2


@dataclass(frozen=True)
class PairSpec:
    seeds: tuple[int, ...]
    scenarios: tuple[str, ...] = ("walk", "calib", "eval")
    poses: int = 3  # per seed and scenario, spread along its trajectory
    cameras: tuple[str, ...] = ("cam_front", "cam_left", "cam_back", "cam_right")
    dark_lux: float = DARK_LUX
    light_lux: float = LIGHT_LUX
    profile: str = "field"

    def describe(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    def key(self) -> str:
        return hashlib.sha1(f"{CACHE_VERSION}:{self.describe()}".encode()).hexdigest()[:12]


TRAINING = PairSpec(seeds=tuple(range(10, 18)), poses=2)
HELD_OUT = PairSpec(seeds=(100, 101), scenarios=("walk", "eval"), poses=1)  # 16 pairs: quick enough for a test


@dataclass
class PairSet:
    dark: list[np.ndarray] = field(default_factory=list)  # BGR uint8 frames as recorded (JPEG decoded)
    light: list[np.ndarray] = field(default_factory=list)
    labels: list[str] = field(default_factory=list)  # "seed/scenario/pose/camera"

    def __len__(self) -> int:
        return len(self.dark)


def _jpeg(sim: CameraSim, bgr: np.ndarray) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(sim.encode(bgr), np.uint8), cv2.IMREAD_COLOR)


def _exposed(sim: CameraSim, linear: np.ndarray, lux: float, rng: np.random.Generator) -> np.ndarray:
    exposure = sim.auto_exposure(linear, lux)
    mean, std = sim.sensor_model(linear, exposure)
    return _jpeg(sim, sim.expose(mean, std, rng))


def make_pairs(spec: PairSpec) -> PairSet:
    out = PairSet()
    profile = get_profile(spec.profile)
    for seed in spec.seeds:
        rig = default_rig(seed, profile=profile)
        scene = build_scene(seed, profile)
        rng = np.random.default_rng(seed)
        sims = {name: CameraSim(rig.camera(name), scene) for name in spec.cameras}
        webcams = {} if profile.ideal else {  # built once: each draws its fixed-pattern maps and noise bank
            (name, lux): UvcCamera(sims[name], index, seed, lux, 0)
            for index, name in enumerate(spec.cameras) for lux in (spec.dark_lux, spec.light_lux)}
        for scenario in spec.scenarios:
            traj = make_trajectory(scenario)
            times = np.linspace(0.1, traj.duration - 0.1, spec.poses + 2)[1:-1]
            for k, t in enumerate(times):
                pose = traj.poses(float(t))
                for name in spec.cameras:
                    sim = sims[name]
                    r = sim.render(pose, ids=False, t=float(t))
                    for lux, frames in ((spec.dark_lux, out.dark), (spec.light_lux, out.light)):
                        if profile.ideal:
                            frames.append(_exposed(sim, r.linear, lux, rng))
                        else:
                            frames.append(webcams[name, lux].still_frame(r.linear, r.share, float(t), rng))
                    out.labels.append(f"{seed}/{scenario}/{k}/{name}")
    return out


def cache_dir() -> Path:
    return Path(os.environ.get("LITMAP_CACHE", Path.home() / ".cache" / "litmap"))


def load_pairs(spec: PairSpec) -> PairSet:
    """The pairs of `spec`, made once and cached as PNG-free raw arrays (npz)."""
    path = cache_dir() / "pairs" / f"{spec.key()}.npz"
    if path.exists():
        with np.load(path) as data:
            return PairSet(list(data["dark"]), list(data["light"]), [str(s) for s in data["labels"]])
    pairs = make_pairs(spec)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".partial.npz")
    np.savez(tmp, dark=np.stack(pairs.dark), light=np.stack(pairs.light), labels=np.array(pairs.labels))
    tmp.replace(path)
    return pairs
