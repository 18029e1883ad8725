"""Scoring fused colours against the simulator's truth.

A camera records `response(srgb(albedo × signal))`, where `signal` = illuminance × sensitivity × exposure
time × gain (the linear signal an albedo of 1 gives). To score where a colour came from (the right pixel,
the right camera, not an occluder) rather than how well the camera's colour was corrected, the camera's
true response and the frame's exposure are undone first; then the colour is compared with
`Scene.true_colour` (the albedo as an ideal camera sees it) by CIEDE2000.

Under the field profile a webcam records `response(srgb(awb × mixing(albedo × E) × flicker × vignetting ×
signal))`, E the lamps' light at the surface (`lighting`): the scorer undoes each of those as the truth
file has them for the frame (white balance, flicker, the sensor's channel mixing) and where the point
lies (the light at the surface nearest it, with its shadows and the headlamp at the rig's pose; the
vignetting at its true pixel). What stays is the sensor's pixel-to-pixel response and noise, the ISP's
denoising and sharpening, and JPEG: the same for every method scored on the same points.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from calib.camera import project, srgb_decode, srgb_encode
from calib.types import Scan

from .isp import vignetting_at
from .rig import CameraTruth


def _undo_tone(rgb: np.ndarray, truth: CameraTruth) -> np.ndarray:
    """Linear light (before the response and the sRGB curve) of a camera's colours (N, 3) uint8 RGB."""
    r = truth.response
    g, o, y = (np.asarray(a, np.float64) for a in (r.gain, r.offset, r.gamma))
    return srgb_decode(np.clip((np.asarray(rgb, np.float64) / 255.0 - o) / g, 0.0, 1.0) ** (1.0 / y))


def undo_response(rgb: np.ndarray, truth: CameraTruth, exposure_s: float, gain: float, lux: float) -> np.ndarray:
    """sRGB 0..1 of the albedo behind recorded colours (N, 3) uint8 RGB of one camera's frame."""
    return srgb_encode(_undo_tone(rgb, truth) / (lux * truth.sensor.sensitivity * exposure_s * gain))


def undo_field_camera(rgb: np.ndarray, truth: CameraTruth, exposure_s: float, gain: float, lux: float,
                      awb: np.ndarray, flicker: float, vignetting: np.ndarray, light: np.ndarray) -> np.ndarray:
    """sRGB 0..1 of the albedo behind a field webcam's colours (N, 3) uint8 RGB: `undo_response`, then the
    frame's white balance `awb` (R, G, B) and mean `flicker`, the `vignetting` (N,) at each point's pixel,
    the sensor's channel mixing and the `light` (N, 3) at each point."""
    signal = lux * truth.sensor.sensitivity * exposure_s * gain * flicker
    mixed = _undo_tone(rgb, truth) / np.asarray(awb, np.float64)[None] / (signal * vignetting[:, None])
    linear = mixed @ np.linalg.inv(np.asarray(truth.field.mixing, np.float64)).T
    return srgb_encode(np.clip(linear / np.maximum(light, 1e-6), 0.0, 1.0))


def _barycentric(vertices: np.ndarray, triangles: np.ndarray, points: np.ndarray, prim: np.ndarray) -> np.ndarray:
    """(N, 2) weights (u, v) of vertices 1 and 2 of each point's triangle (as `Scene.smooth_normals` takes)."""
    tri = vertices[triangles[prim]].astype(np.float64)
    e1, e2, d = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], points - tri[:, 0]
    d11, d12, d22 = (np.einsum("ij,ij->i", a, b) for a, b in ((e1, e1), (e1, e2), (e2, e2)))
    p1, p2 = np.einsum("ij,ij->i", d, e1), np.einsum("ij,ij->i", d, e2)
    den = np.maximum(d11 * d22 - d12 * d12, 1e-18)
    return np.stack([(d22 * p1 - d12 * p2) / den, (d11 * p2 - d12 * p1) / den], 1)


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

    def _frame_index(self, camera: str, stamp: float) -> int:
        """The truth row of the capture the camera's frame stamped `stamp` (as recorded: a rig's `latency_s`
        not taken off) shows; a repeated frame shows an earlier capture, its exposure, white balance and
        time."""
        stamps = self.arrays[f"{camera}/stamp_t"]
        k = int(np.nanargmin(np.abs(stamps - (stamp - self.epoch_s))))
        content = self.arrays.get(f"{camera}/content_of")
        return int(content[k]) if content is not None else k

    def _pose(self, t: float) -> np.ndarray:
        """world_T_lidar at truth time t (s since the recording's start), clamped to the trajectory."""
        return self.trajectory.poses(float(np.clip(t, 0.0, self.trajectory.duration)))

    def frame(self, camera: str, stamp: float) -> tuple[float, float]:
        """(exposure s, gain) of the camera's frame stamped `stamp` (host s)."""
        k = self._frame_index(camera, stamp)
        return float(self.arrays[f"{camera}/exposure_s"][k]), float(self.arrays[f"{camera}/gain"][k])

    def light(self, scan: Scan, world: np.ndarray | None = None) -> np.ndarray | None:
        """(N, 3) the lamps' light (relative irradiance) at the surface nearest each point, shadows and the
        headlamp at the rig's pose at the scan's stamp included; None under uniform light (ideal profile).
        `world`: the scan's points in the world (`world(scan)`), when already found."""
        lighting = self.scene.lighting
        if lighting is None:
            return None
        surface, prim = self.scene.closest(self.world(scan) if world is None else world)
        bary = _barycentric(self.scene.vertices, self.scene.triangles, surface, prim)
        normals = self.scene.smooth_normals(prim, bary)
        pose = self._pose(scan.stamp - self.epoch_s)
        return (lighting.static(self.scene, prim, bary)
                + lighting.headlamp_irradiance(self.scene, surface, normals, pose)).astype(np.float64)

    def _vignetting(self, camera: str, world: np.ndarray, k: int) -> np.ndarray:
        """The lens's relative illumination at the true pixel of points `world` (in the world) in the camera's
        capture `k` (the rig posed at its capture time, not its stamp, which runs the camera's latency late)."""
        truth = self.cameras[camera]
        cam = truth.camera
        t = cam.T_cam_lidar @ np.linalg.inv(self._pose(float(self.arrays[f"{camera}/capture_t"][k])))
        pc = world @ t[:3, :3].T + t[:3, 3]
        uv = project(np.where(pc[:, 2:3] > 1e-6, pc, 1e-6), cam.K, np.asarray(cam.D, np.float64), cam.model)
        u = np.clip(uv[:, 0], 0, cam.width - 1)
        v = np.clip(uv[:, 1], 0, cam.height - 1)
        return vignetting_at(u, v, cam.width, cam.height, cam.K, truth.field.vignetting)

    def albedo_colour(self, rgb: np.ndarray, camera_of: np.ndarray, cameras: tuple[str, ...],
                      stamps: dict[str, float], scan: Scan | None = None, light: np.ndarray | None = None
                      ) -> np.ndarray:
        """Recorded colours (N, 3) uint8 with each camera's true response and its frame's exposure undone
        (sRGB 0..1; NaN where `camera_of` is −1). Field webcams need the `scan` the colours belong to (for
        the light at each point, `light(scan)` unless given, and each point's pixel)."""
        out = np.full((len(rgb), 3), np.nan)
        world = None  # the scan's points in the world, found once for the light and every camera's lens
        for i, name in enumerate(cameras):
            sel = camera_of == i
            if not sel.any():
                continue
            k = self._frame_index(name, stamps[name])
            exposure, gain = float(self.arrays[f"{name}/exposure_s"][k]), float(self.arrays[f"{name}/gain"][k])
            truth = self.cameras[name]
            if truth.field is None or self.scene.lighting is None:
                out[sel] = undo_response(rgb[sel], truth, exposure, gain, self.lux)
                continue
            if scan is None:
                raise ValueError("a field recording's colours are scored with their scan (the light at each point)")
            world = self.world(scan) if world is None else world
            light = self.light(scan, world) if light is None else light
            awb = [float(self.arrays[f"{name}/awb_{c}"][k]) for c in "rgb"]
            out[sel] = undo_field_camera(rgb[sel], truth, exposure, gain, self.lux, np.asarray(awb),
                                         float(self.arrays[f"{name}/flicker"][k]),
                                         self._vignetting(name, world[sel], k), light[sel])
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
