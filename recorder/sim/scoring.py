"""Scoring fused colours against the simulator's truth.

A camera records `response(srgb(albedo × signal))`, where `signal` = illuminance × sensitivity × exposure
time × gain (the linear signal an albedo of 1 gives). To score where a colour came from (the right pixel,
the right camera, not an occluder) rather than how well the camera's colour was corrected, the camera's
true response and the frame's exposure are undone first; then the colour is compared with
`Scene.true_colour` (the albedo as an ideal camera sees it) by CIEDE2000.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from calib.camera import srgb_decode, srgb_encode
from calib.types import Scan

from .rig import CameraTruth


def undo_response(rgb: np.ndarray, truth: CameraTruth, exposure_s: float, gain: float, lux: float) -> np.ndarray:
    """sRGB 0..1 of the albedo behind recorded colours (N, 3) uint8 RGB of one camera's frame."""
    r = truth.response
    out = np.asarray(rgb, np.float64) / 255.0
    g, o, y = (np.asarray(a, np.float64) for a in (r.gain, r.offset, r.gamma))
    encoded = np.clip((out - o) / g, 0.0, 1.0) ** (1.0 / y)
    signal = lux * truth.sensor.sensitivity * exposure_s * gain
    return srgb_encode(srgb_decode(encoded) / signal)


def ciede2000(srgb_a: np.ndarray, srgb_b: np.ndarray) -> np.ndarray:
    """CIEDE2000 between sRGB colours (…, 3) in 0..1."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import colour

        lab_a = colour.XYZ_to_Lab(colour.sRGB_to_XYZ(np.clip(srgb_a, 0, 1)))
        lab_b = colour.XYZ_to_Lab(colour.sRGB_to_XYZ(np.clip(srgb_b, 0, 1)))
        return np.asarray(colour.delta_E(lab_a, lab_b, method="CIE 2000"))


class ColourScorer:
    """Scores coloured scans of a simulated recording against its truth (see the module docstring)."""

    def __init__(self, recording: str | Path) -> None:
        from .profile import profile_of
        from .record import load_truth
        from .rig import default_rig
        from .scene import build_scene
        from .trajectory import make_trajectory

        self.doc, self.arrays = load_truth(recording)
        profile = profile_of(self.doc)
        self.scene = build_scene(self.doc["scene"]["seed"], profile)
        self.trajectory = make_trajectory(self.doc["scenario"], self.doc["duration_s"])
        self.epoch_s = self.doc["epoch_ns"] * 1e-9
        self.lux = float(self.doc["lux"])
        rig = default_rig(self.doc["seed"], profile=profile)  # the truth is the seed's rig
        self.cameras = {c["name"]: rig.camera(c["name"]) for c in self.doc["cameras"]}

    def world(self, scan: Scan) -> np.ndarray:
        """The scan's points in the world frame, each placed with the rig's pose at its own time."""
        t = np.clip(scan.time - self.epoch_s, 0.0, self.trajectory.duration)
        poses = self.trajectory.poses(t) if not self.trajectory.is_static(float(t.min()), float(t.max())) \
            else np.broadcast_to(self.trajectory.poses(float(t.min())), (len(t), 4, 4))
        p = scan.xyz.astype(np.float64)
        return np.einsum("nij,nj->ni", poses[:, :3, :3], p) + poses[:, :3, 3]

    def truth(self, scan: Scan) -> np.ndarray:
        """The true surface colour (sRGB 0..1) at every point of the scan."""
        return self.scene.true_colour(self.world(scan))

    def frame(self, camera: str, stamp: float) -> tuple[float, float]:
        """(exposure s, gain) of the camera's frame stamped `stamp` (host s)."""
        k = int(np.argmin(np.abs(self.arrays[f"{camera}/stamp_t"] - (stamp - self.epoch_s))))
        return float(self.arrays[f"{camera}/exposure_s"][k]), float(self.arrays[f"{camera}/gain"][k])

    def albedo_colour(self, rgb: np.ndarray, camera_of: np.ndarray, cameras: tuple[str, ...],
                      stamps: dict[str, float]) -> np.ndarray:
        """Recorded colours (N, 3) uint8 with each camera's true response and its frame's exposure undone
        (sRGB 0..1; NaN where `camera_of` is −1)."""
        out = np.full((len(rgb), 3), np.nan)
        for i, name in enumerate(cameras):
            sel = camera_of == i
            if sel.any():
                exposure, gain = self.frame(name, stamps[name])
                out[sel] = undo_response(rgb[sel], self.cameras[name], exposure, gain, self.lux)
        return out


def map_colour_error(recording: str | Path, xyz: np.ndarray, rgb: np.ndarray, first_t: float) -> np.ndarray:
    """CIEDE2000 of every coloured voxel of a replayed map (map frame = the LiDAR's at host time `first_t`,
    the trajectory's first pose) against the true colour where it lies; the map's colour is scored as
    it is, so colour correction and enhancement are part of the error (unlike `ColourScorer`)."""
    from .profile import profile_of
    from .record import load_truth, trajectory_of
    from .scene import build_scene

    doc, arrays = load_truth(recording)
    truth_t, poses = trajectory_of(doc, arrays)
    start = poses[int(np.clip(np.searchsorted(truth_t, first_t), 0, len(truth_t) - 1))]
    world = np.asarray(xyz, np.float64) @ start[:3, :3].T + start[:3, 3]
    coloured = np.asarray(rgb).any(1)
    truth = build_scene(doc["scene"]["seed"], profile_of(doc)).true_colour(world[coloured])
    return ciede2000(np.asarray(rgb)[coloured] / 255.0, truth)
