"""Running the committed enhancement model with onnxruntime (no PyTorch at run time).

The ONNX graph takes whole frames as the camera gives them, (N, H, W, 3) uint8 BGR (conversion to float
and channel order for the convolutions are inside the graph), and returns the network's maps at 1/8 and
1/4 of the frame; `compose` makes the enhanced uint8 frame of them at full resolution. H and W must be
multiples of the network's `block` (its metadata); other sizes are padded by reflection here and cropped
back, never resized.

The one step outside the graph is the exposure, as a camera's auto-exposure would set it: the frames the
model learnt from were all exposed by the webcams' auto-exposure to about the same mean level, which the
network sees too little of the frame to know (its view is local). The model's metadata carries that level
(`output_level`, the training targets' mean brightness); each enhanced frame is scaled towards it by one
lookup table, by at most ±25 % (`LEVEL_RANGE`), so a saturated or a black frame stays what it is.

The replay gives it frames decoded at half their size (`litmap replay --resolution`): the network's work
falls with the pixels, and its answer is as smooth as a half-size frame (the fine branch's detail 8 px of
the camera across, not 4), which a LiDAR point's colour barely notices: the Puck samples every 0.2° along a
ring and every 1.33° between rings, 2 and 14 px of the rig's 1280 px webcams. `litmap enhance` and the
quality figures run it on frames as recorded.

A frame can be enhanced in a band of its rows only (`rows`): the replay's fusion samples a frame only where
the LiDAR's points land, a band across the middle of each camera's view. The exposure step then needs the
whole frame's level, which the band does not have: it is given the band's share of the whole frame's
brightness (`share`, learnt by the caller from a frame of that camera enhanced whole), and the rows outside
the band are brightened by one plain gain (the band's own, input to output), enough for a look at the
frame's brightness but not for sampling.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from calib.camera import brightness
from fusion.parallel import available_cores

from .compose import compose

MODEL_PATH = Path(__file__).with_name("litnet.onnx")
LEVEL_RANGE = (0.8, 1.25)  # the exposure step's smallest and largest gain
THREAD_PREFIX = "enhance"  # the names of the threads that run the frames of a batch
GRAPH_VERSION = "2"  # the graph returns the maps (`compose`); version 1 returned the frame


class EnhancerError(RuntimeError):
    """The model file is missing or is not a litmap enhancement model; the message names the file."""


class Enhancer:
    """The model in an onnxruntime session set for this machine: full graph optimisation, one thread per
    run and no spinning, with the frames of a batch run side by side on all cores (a frame's small
    convolutions split badly over threads: two threads on one frame took 1.8× the CPU of one)."""

    def __init__(self, path: str | Path = MODEL_PATH, threads: int | None = None) -> None:
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise EnhancerError(f"{self.path}: no enhancement model here (run `make train-enhancer`)")
        self.threads = threads or available_cores()
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        try:
            self.session = ort.InferenceSession(str(self.path), options, providers=["CPUExecutionProvider"])
        except Exception as err:  # onnxruntime raises its own Fail/InvalidGraph types
            raise EnhancerError(f"{self.path}: not a loadable ONNX model ({str(err).splitlines()[0]})") from None
        self.metadata = dict(self.session.get_modelmeta().custom_metadata_map)
        if self.metadata.get("litmap_model") != "litnet":
            raise EnhancerError(f"{self.path}: not a litmap enhancement model (no litmap_model=litnet metadata)")
        if self.metadata.get("version") != GRAPH_VERSION:
            raise EnhancerError(f"{self.path}: a version {self.metadata.get('version')} model; this litmap runs "
                                f"version {GRAPH_VERSION} (python -m tools.enhancer.train --reexport {self.path})")
        self.block = int(self.metadata.get("block", "16"))
        self.level = float(self.metadata.get("output_level", "0"))  # 0: no exposure step
        self.input = self.session.get_inputs()[0].name
        self._pool = None

    def __call__(self, frames: np.ndarray | list[np.ndarray], rows: list[tuple[int, int] | None] | None = None,
                 shares: list[float] | None = None) -> np.ndarray | list[np.ndarray]:
        """Enhance one BGR uint8 frame (H, W, 3), or a list of frames (of any sizes: each runs on its own, the
        frames of a list side by side on all cores). `rows`: per frame of a list, the rows (start, stop) to
        enhance, None for all of them; `shares`: per frame given rows, their share of the whole frame's
        brightness after enhancement (module docstring)."""
        single = isinstance(frames, np.ndarray)
        batch = [frames] if single else list(frames)
        if not batch:
            return []
        if any(f.dtype != np.uint8 or f.ndim != 3 for f in batch):
            raise ValueError("frames must be uint8 BGR images (H, W, 3)")
        jobs = list(zip(batch, rows or [None] * len(batch), shares or [1.0] * len(batch), strict=True))
        if len(batch) > 1 and self.threads > 1:
            if self._pool is None:
                from concurrent.futures import ThreadPoolExecutor

                self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix=THREAD_PREFIX)
            return list(self._pool.map(lambda job: self._one(*job), jobs))  # onnxruntime lets go of the GIL
        y = [self._one(*job) for job in jobs]
        return y[0] if single else y

    def _one(self, frame: np.ndarray, rows: tuple[int, int] | None = None, share: float = 1.0) -> np.ndarray:
        h = frame.shape[0]
        r0, r1 = (max(0, rows[0]), min(h, rows[1])) if rows else (0, h)
        y = self._network(frame[r0:r1])
        if self.level:
            y = _lut(y, self._exposure_gain(frame_level(y) / max(share, 1e-3)))
        if (r0, r1) == (0, h):
            return y
        out = np.empty_like(frame)
        out[r0:r1] = y
        plain = frame_level(y) / max(frame_level(frame[r0:r1]), 1.0)
        for rest in (slice(0, r0), slice(r1, h)):
            if rest.stop > rest.start:
                out[rest] = _lut(frame[rest], plain)
        return out

    def _network(self, frame: np.ndarray) -> np.ndarray:
        """The model's frame, before the exposure step."""
        h, w = frame.shape[:2]
        ph, pw = -h % self.block, -w % self.block
        x = frame[None]
        if ph or pw:
            x = np.pad(x, ((0, 0), (0, ph), (0, pw), (0, 0)), mode="reflect")
        frame_gain, quarter, eighth, residual = (m[0] for m in self.session.run(None, {self.input: x}))
        y = np.empty_like(x[0])
        compose(x[0], frame_gain, quarter, eighth, residual, y)
        return y[:h, :w]

    def _exposure_gain(self, mean: float) -> float:
        """The exposure step's gain for an enhanced frame whose mean level (0..255) is `mean`."""
        return float(np.clip(self.level * 255.0 / max(mean, 1e-3), *LEVEL_RANGE))


def frame_level(image: np.ndarray) -> float:
    """The mean level (0..255) the exposure step judges a frame by: every 4th pixel of every 4th row."""
    return float(image[::4, ::4].mean())


def _lut(frame: np.ndarray, gain: float) -> np.ndarray:
    import cv2

    return cv2.LUT(frame, np.clip(np.arange(256) * gain + 0.5, 0, 255).astype(np.uint8))


def wants_enhancing(image: np.ndarray, mode: str, threshold: float, level: float | None = None) -> bool:
    """Whether a frame goes through the model: a colour frame (the model is for colour cameras), always with
    `mode` "on", with "auto" when dark enough (its mean brightness `level`, 0..1, `calib.camera.brightness`,
    found here when not given, below the rig's `dark_threshold`)."""
    if image.ndim != 3:
        return False
    return mode == "on" or (mode == "auto" and (brightness(image) if level is None else level) < threshold)
