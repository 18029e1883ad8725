"""Structure from motion over the calibration frames of every camera, with pycolmap.

One pycolmap `Camera` per physical camera (its model and the rig's intrinsics: FULL_OPENCV for pinhole, the
five OpenCV coefficients and k4..k6 = 0; OPENCV_FISHEYE for fisheye), one image per camera and hold (the
hold's frames averaged, which takes the sensor noise down by √n). Matching is not exhaustive: every pair of
the same camera (the holds are a few centimetres and degrees apart), and pairs of different cameras only
where the predicted views overlap (from the LiDAR's hold poses and the starting rig, with a wide margin).
SIFT starts at the native resolution (`first_octave = 0`: COLMAP's default doubles the image first, four
times the work for features finer than these frames hold). The mapper keeps the intrinsics fixed: they are
refined later against the LiDAR (`lidar_ba`), where the principal point is observable.

Pixel conventions differ: COLMAP puts the centre of the top-left pixel at (0.5, 0.5), OpenCV at (0, 0);
everything leaving this module is in OpenCV's.
"""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .camera import field_of_view_deg
from .rig import CameraConfig

MAX_FEATURES = 4096
OVERLAP_MARGIN_DEG = 10.0  # pairs of different cameras are matched when their views may overlap by this much


@dataclass
class SfmModel:
    """One reconstruction: registered images, their poses (SfM units), points and observations."""

    keys: list[tuple[str, int]]  # (camera, hold) of each registered image
    cam_from_world: np.ndarray  # (I, 4, 4)
    points: np.ndarray  # (P, 3)
    obs_point: np.ndarray  # (O,) index into points
    obs_image: np.ndarray  # (O,) index into keys
    obs_uv: np.ndarray  # (O, 2) pixels, OpenCV convention
    reprojection_px: float

    @property
    def cameras(self) -> list[str]:
        return sorted({c for c, _ in self.keys})

    def image(self, camera: str, hold: int) -> int | None:
        try:
            return self.keys.index((camera, hold))
        except ValueError:
            return None


@dataclass
class SfmResult:
    models: list[SfmModel]
    images: int  # images given
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def best(self) -> SfmModel | None:
        return max(self.models, key=lambda m: (len(m.keys), len(m.points)), default=None)


def _colmap_camera(cam: CameraConfig) -> tuple[str, str]:
    k, d = cam.K, np.asarray(cam.D if cam.D is not None else np.zeros(5), np.float64)
    head = [k[0, 0], k[1, 1], k[0, 2] + 0.5, k[1, 2] + 0.5]
    if cam.model == "fisheye":
        return "OPENCV_FISHEYE", ",".join(f"{v:.10g}" for v in head + list(d[:4]))
    c = np.zeros(8)
    c[:len(d)] = d[:8]
    k1, k2, p1, p2, k3, k4, k5, k6 = c
    return "FULL_OPENCV", ",".join(f"{v:.10g}" for v in head + [k1, k2, p1, p2, k3, k4, k5, k6])


def image_name(camera: str, hold: int) -> str:
    return f"{camera}/hold_{hold:03d}.png"


def choose_pairs(keys: list[tuple[str, int]], cameras: Mapping[str, CameraConfig],
                 predicted: Mapping[tuple[str, int], np.ndarray] | None) -> list[tuple[str, str]]:
    """Image pairs worth matching: same camera always; different cameras when their predicted optical axes
    are closer than the mean horizontal FOV plus a margin (all such pairs when nothing is predicted)."""
    hfov = {n: field_of_view_deg(c.K, c.D, c.width, c.height, c.model)[0] for n, c in cameras.items()}
    pairs = []
    for a, b in itertools.combinations(keys, 2):
        if a[0] != b[0] and predicted is not None and a in predicted and b in predicted:
            za, zb = predicted[a][2, :3], predicted[b][2, :3]  # optical axes in the world (rows of R)
            angle = np.degrees(np.arccos(np.clip(float(za @ zb), -1.0, 1.0)))
            if angle > 0.5 * (hfov[a[0]] + hfov[b[0]]) + OVERLAP_MARGIN_DEG:
                continue
        pairs.append((image_name(*a), image_name(*b)))
    return pairs


def run_sfm(images: Mapping[tuple[str, int], np.ndarray], cameras: Mapping[str, CameraConfig], workdir: str | Path,
            predicted: Mapping[tuple[str, int], np.ndarray] | None = None, threads: int | None = None,
            max_features: int = MAX_FEATURES, log=None) -> SfmResult:
    """Features, matching and incremental mapping of `images` ((camera, hold) → BGR image)."""
    import pycolmap

    if not os.environ.get("LITMAP_DEBUG"):
        pycolmap.logging.minloglevel = 3  # COLMAP's own log is not for users: litmap says what failed
    threads = threads or os.cpu_count() or 1
    work = Path(workdir)
    image_dir = work / "images"
    db_path = work / "database.db"
    keys = sorted(images)
    for cam, hold in keys:
        path = image_dir / image_name(cam, hold)
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), images[(cam, hold)], [cv2.IMWRITE_PNG_COMPRESSION, 1])
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = threads
    extraction.sift.max_num_features = max_features
    extraction.sift.first_octave = 0
    for name in sorted({c for c, _ in keys}):
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model, reader.camera_params = _colmap_camera(cameras[name])
        pycolmap.extract_features(db_path, image_dir, image_names=[image_name(*k) for k in keys if k[0] == name],
                                  camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                                  extraction_options=extraction)
    seconds["features"] = time.perf_counter() - t0
    pairs = choose_pairs(keys, cameras, predicted)
    (work / "pairs.txt").write_text("".join(f"{a} {b}\n" for a, b in pairs))
    t0 = time.perf_counter()
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = threads
    pairing = pycolmap.ImportedPairingOptions()
    pairing.match_list_path = str(work / "pairs.txt")
    pycolmap.match_image_pairs(db_path, matching_options=matching, pairing_options=pairing)
    seconds["matching"] = time.perf_counter() - t0
    seconds["pairs"] = float(len(pairs))
    t0 = time.perf_counter()
    options = pycolmap.IncrementalPipelineOptions()
    options.ba_refine_focal_length = False
    options.ba_refine_principal_point = False
    options.ba_refine_extra_params = False
    options.num_threads = threads
    options.min_model_size = 3
    options.random_seed = 0
    out = work / "sparse"
    out.mkdir(exist_ok=True)
    recs = pycolmap.incremental_mapping(db_path, image_dir, out, options=options)
    seconds["mapping"] = time.perf_counter() - t0
    models = [_model(rec) for rec in recs.values()]
    return SfmResult([m for m in models if m.keys], len(keys), seconds)


def _key_of(name: str) -> tuple[str, int]:
    cam, file = name.split("/")
    return cam, int(file.split("_")[1].split(".")[0])


def _model(rec) -> SfmModel:
    ids = sorted(rec.reg_image_ids())
    index = {iid: k for k, iid in enumerate(ids)}
    keys = [_key_of(rec.images[i].name) for i in ids]
    poses = np.zeros((len(ids), 4, 4))
    for k, iid in enumerate(ids):
        poses[k, :3] = rec.images[iid].cam_from_world().matrix()
        poses[k, 3, 3] = 1.0
    pids = sorted(rec.points3D)
    pts = np.array([rec.points3D[p].xyz for p in pids]).reshape(-1, 3)
    op, oi, uv = [], [], []
    for k, p in enumerate(pids):
        for el in rec.points3D[p].track.elements:
            if el.image_id not in index:
                continue
            op.append(k)
            oi.append(index[el.image_id])
            uv.append(rec.images[el.image_id].points2D[el.point2D_idx].xy)
    uv_arr = np.array(uv, np.float64).reshape(-1, 2) - 0.5
    err = float(rec.compute_mean_reprojection_error()) if len(pids) else float("nan")
    return SfmModel(keys, poses, pts, np.array(op, np.int64), np.array(oi, np.int64), uv_arr, err)
