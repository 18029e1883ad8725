"""Colour-correction calibration (DESIGN.md §2): a 24-patch chart seen by a camera, fitted to its reference.

The chart is found with OpenCV's Macbeth-chart detector (`cv2.mcc`), which also gives the patch order;
for hard cases (glare, a chart at the image border, an unusual card) four points can be given instead: the
centres of the corner patches dark skin, bluish green, black and white, in that order. Each patch is
sampled over its central half (away from the edges, where blur and the detector's few pixels of error mix
neighbours) with a trimmed mean, and patches with clipped pixels are left out of the fit.

The paper's correction is per channel, `reference = gain × measured + offset`, in encoded 0..1 values
(what `fusion.colour.FrameColour` applies); a 3×3 matrix plus offset can be fitted as well, for cameras
whose channels cross-talk. R² per channel and CIEDE2000 per patch, before and after, say how good it is.
The orientation is checked: if the patches fit far better read the other way round (a chart upside down,
detected in reverse order), that order is used.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from .chart import CHART_COLS, CHART_ROWS, chart_patches, ciede2000, reference_srgb
from .rig import CameraConfig

CLIP_HIGH, CLIP_LOW = 254, 1  # 8-bit levels taken as clipped
CLIPPED_SHARE = 0.02  # a patch with more clipped pixels than this is not fitted
TRIM = 0.1  # share trimmed from each end of a patch's pixel values
SAMPLE_SHARE = 0.5  # side of the sampled square, as a share of the patch side
MIN_PATCHES = 12  # fewer usable patches cannot tell a gain from an offset reliably
MIN_R2 = 0.5  # below this in any channel the patches sampled are not a chart (a field webcam's darkest fits with 0.89)


class ColourError(ValueError):
    """Colour calibration cannot be done with these images; the message says why."""


@dataclass
class ChartView:
    """The 24 patches found in one image: their centres and sampled colours."""

    name: str
    quads: np.ndarray  # (24, 4, 2) patch corners in pixels (from the detector, or a square around each centre)
    rgb: np.ndarray  # (24, 3) sampled sRGB 0..1 (R, G, B)
    spread: np.ndarray  # (24, 3) standard deviation of the sampled pixels
    clipped: np.ndarray  # (24,) bool
    exposure: float | None = None  # exposure time × gain of the frame, when known


def _mcc_quads(image: np.ndarray) -> np.ndarray | None:
    detector = cv2.mcc.CCheckerDetector_create()
    if not detector.process(image, 1):
        return None
    quads = np.asarray(detector.getBestColorChecker().getColorCharts(), np.float64).reshape(-1, 4, 2)
    return quads if quads.shape == (24, 4, 2) else None


def quads_from_corners(corners: np.ndarray) -> np.ndarray:
    """Patch squares from the centres of the four corner patches (dark skin, bluish green, black, white):
    a homography from the 6×4 grid, each patch 0.8 of the pitch wide."""
    corners = np.asarray(corners, np.float64).reshape(4, 2)
    grid = np.array([[0, 0], [CHART_COLS - 1, 0], [CHART_COLS - 1, CHART_ROWS - 1], [0, CHART_ROWS - 1]], np.float64)
    h = cv2.getPerspectiveTransform(grid.astype(np.float32), corners.astype(np.float32))
    half = 0.4
    offsets = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    cells = np.array([[c, r] for r in range(CHART_ROWS) for c in range(CHART_COLS)], np.float64)
    pts = (cells[:, None, :] + offsets[None]).reshape(-1, 1, 2)
    return cv2.perspectiveTransform(pts, h).reshape(24, 4, 2)


def parse_corners(text: str) -> np.ndarray:
    """`x1,y1,x2,y2,x3,y3,x4,y4` (pixels) into a (4, 2) array."""
    try:
        values = [float(v) for v in text.replace(";", ",").split(",")]
    except ValueError:
        values = []
    if len(values) != 8 or not np.all(np.isfinite(values)):
        raise ColourError(f"--corners: expected 8 numbers x1,y1,…,x4,y4 (centres of the dark-skin, bluish-green, "
                          f"black and white patches), got {text!r}")
    return np.array(values).reshape(4, 2)


def sample_patches(image: np.ndarray, quads: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb, spread, clipped) of each patch: the trimmed mean of the pixels inside the central
    SAMPLE_SHARE of its quad, sRGB 0..1."""
    rgb = np.zeros((len(quads), 3))
    spread = np.zeros((len(quads), 3))
    clipped = np.zeros(len(quads), bool)
    h, w = image.shape[:2]
    for i, quad in enumerate(quads):
        centre = quad.mean(0)
        inner = centre + SAMPLE_SHARE * (quad - centre)
        x0, y0 = np.clip(np.floor(inner.min(0)).astype(int), 0, [w - 1, h - 1])
        x1, y1 = np.clip(np.ceil(inner.max(0)).astype(int) + 1, 1, [w, h])
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.fillConvexPoly(mask, np.round((inner - [x0, y0]) * 16).astype(np.int32), 1, cv2.LINE_8, 4)
        pix = image[y0:y1, x0:x1][mask.astype(bool)]
        if pix.ndim == 1:
            pix = pix[:, None].repeat(3, 1)
        pix = pix[:, ::-1] if pix.shape[1] == 3 else pix  # BGR → RGB
        if len(pix) < 9:
            clipped[i] = True
            continue
        clipped[i] = ((pix >= CLIP_HIGH) | (pix <= CLIP_LOW)).any(1).mean() > CLIPPED_SHARE
        srt = np.sort(pix.astype(np.float64), 0)
        k = int(TRIM * len(srt))
        core = srt[k:len(srt) - k] if len(srt) - 2 * k >= 3 else srt
        rgb[i] = core.mean(0) / 255.0
        spread[i] = core.std(0) / 255.0
    return rgb, spread, clipped


def find_chart(image: np.ndarray, name: str = "", corners: np.ndarray | None = None,
               exposure: float | None = None) -> ChartView | None:
    """The chart in `image` (BGR), by the detector or from the four given corner-patch centres."""
    quads = quads_from_corners(corners) if corners is not None else _mcc_quads(image)
    if quads is None:
        return None
    rgb, spread, clipped = sample_patches(image, quads)
    return ChartView(name, quads, rgb, spread, clipped, exposure)


# ---------------------------------------------------------------------------------------------- fitting


@dataclass
class ColourFit:
    """A camera's correction and how well it fits."""

    camera: str
    reference: str
    gains: np.ndarray  # (3,) reference = gain × measured + offset, per R, G, B
    offsets: np.ndarray
    r2: np.ndarray  # (3,) of the per-channel fit
    matrix: np.ndarray | None  # (3, 3) with matrix_offsets, when asked for
    matrix_offsets: np.ndarray | None
    r2_matrix: np.ndarray | None
    measured: np.ndarray  # (24, 3) mean over views
    reference_rgb: np.ndarray  # (24, 3)
    used: np.ndarray  # (24,) bool: fitted (not clipped in any view)
    delta_e_before: np.ndarray  # (24,) CIEDE2000 measured vs reference
    delta_e_after: np.ndarray  # (24,) corrected (the model written to the rig) vs reference
    exposure: float | None  # median exposure × gain of the views
    views: list[str] = field(default_factory=list)
    reversed_order: bool = False

    def corrected(self, rgb: np.ndarray) -> np.ndarray:
        """Apply the correction the rig will hold (the matrix when fitted, else the gains)."""
        if self.matrix is not None:
            return np.clip(rgb @ self.matrix.T + self.matrix_offsets, 0.0, 1.0)
        return np.clip(rgb * self.gains + self.offsets, 0.0, 1.0)

    def apply(self, camera: CameraConfig) -> CameraConfig:
        from dataclasses import replace

        return replace(camera, colour_gains=self.gains.copy(), colour_offsets=(
            self.matrix_offsets if self.matrix is not None else self.offsets).copy(),
            colour_matrix=None if self.matrix is None else self.matrix.copy(), colour_exposure_s=self.exposure)

    def summary(self) -> dict:
        names = [p.name for p in chart_patches(self.reference)]
        out = {"camera": self.camera, "reference": self.reference, "views": self.views,
               "gains": self.gains.round(6).tolist(), "offsets": self.offsets.round(6).tolist(),
               "r2": self.r2.round(5).tolist(), "patches_used": int(self.used.sum()),
               "exposure_s": self.exposure, "delta_e_before_median": float(np.median(self.delta_e_before)),
               "delta_e_after_median": float(np.median(self.delta_e_after)),
               "patches": [{"name": n, "measured": m.round(4).tolist(), "reference": r.round(4).tolist(),
                            "delta_e_before": round(float(b), 3), "delta_e_after": round(float(a), 3),
                            "used": bool(u)}
                           for n, m, r, b, a, u in zip(names, self.measured, self.reference_rgb,
                                                       self.delta_e_before, self.delta_e_after, self.used)]}
        if self.matrix is not None:
            out["matrix"] = self.matrix.round(6).tolist()
            out["matrix_offsets"] = self.matrix_offsets.round(6).tolist()
            out["r2_matrix"] = self.r2_matrix.round(5).tolist()
        if self.reversed_order:
            out["note"] = "the chart was read in reverse patch order (upside down)"
        return out


def _r2(y: np.ndarray, pred: np.ndarray) -> float:
    ss_tot = float(((y - y.mean()) ** 2).sum())
    return 1.0 - float(((y - pred) ** 2).sum()) / max(ss_tot, 1e-12)


def fit_channels(measured: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per channel least squares `reference = gain × measured + offset` over samples (M, 3)."""
    gains, offsets, r2 = np.zeros(3), np.zeros(3), np.zeros(3)
    for c in range(3):
        a = np.stack([measured[:, c], np.ones(len(measured))], 1)
        (g, o), *_ = np.linalg.lstsq(a, reference[:, c], rcond=None)
        gains[c], offsets[c] = g, o
        r2[c] = _r2(reference[:, c], a @ [g, o])
    return gains, offsets, r2


def fit_matrix(measured: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`reference = M × measured + offset` (3×3 plus 3) by least squares; R² per channel."""
    a = np.hstack([measured, np.ones((len(measured), 1))])
    coef, *_ = np.linalg.lstsq(a, reference, rcond=None)
    pred = a @ coef
    return coef[:3].T, coef[3], np.array([_r2(reference[:, c], pred[:, c]) for c in range(3)])


def fit_colour(views: Sequence[ChartView], camera: str = "", reference: str = "xrite2014",
               matrix: bool = False) -> ColourFit:
    """Fit the camera's correction to the chart views (every view's patches are samples of the regression)."""
    if not views:
        raise ColourError("no 24-patch chart found in any image: the whole chart must be in view, lit evenly "
                          "and not too small (patches ≥ 20 px); or give --corners")
    ref = reference_srgb(reference)
    used = ~np.any([v.clipped for v in views], axis=0)
    if used.sum() < MIN_PATCHES:
        raise ColourError(f"only {int(used.sum())} of 24 patches are unclipped in every view; lower the exposure "
                          f"or light the chart evenly (need at least {MIN_PATCHES})")
    stacked = np.concatenate([v.rgb[used] for v in views])
    target = np.tile(ref[used], (len(views), 1))
    gains, offsets, r2 = fit_channels(stacked, target)
    reversed_order = False
    flip = np.concatenate([v.rgb[::-1][used] for v in views])  # the same chart read the other way round
    g2, o2, r2_flip = fit_channels(flip, target)
    if r2_flip.mean() > r2.mean() + 0.05 and np.all(g2 > 0):
        views = [ChartView(v.name, v.quads[::-1], v.rgb[::-1], v.spread[::-1], v.clipped[::-1], v.exposure)
                 for v in views]
        gains, offsets, r2, reversed_order = g2, o2, r2_flip, True
    if np.ptp(stacked, axis=1).max() < 1.5 / 255:  # every patch as grey as the next: R = G = B
        raise ColourError(f"no 24-patch chart found: every patch sampled in {views[0].name} is grey (R = G = B): "
                          "a greyscale camera (a colour correction needs a colour one) or no colour chart; give "
                          "--corners if a chart is in view")
    m = mo = r2m = None
    if matrix:
        m, mo, r2m = fit_matrix(np.concatenate([v.rgb[used] for v in views]), target)
    fits = max(r2.min(), r2m.min() if r2m is not None else -np.inf)  # a 3×3 fit may explain a camera's crosstalk
    if np.any(gains <= 0) or fits < MIN_R2:
        raise ColourError(f"no 24-patch chart found: what the detector took for one ({views[0].name}) does not fit "
                          f"the chart's colours (gains {np.round(gains, 3).tolist()}, R² "
                          f"{np.round(r2 if r2m is None else r2m, 3).tolist()}; a chart fits with all gains positive "
                          f"and R² ≥ {MIN_R2:g}); give --corners if a chart is in view, or check them")
    measured = np.mean([v.rgb for v in views], axis=0)
    exposures = [v.exposure for v in views if v.exposure is not None]
    fit = ColourFit(camera, reference, gains, offsets, r2, m, mo, r2m, measured, ref, used,
                    ciede2000(measured, ref), np.zeros(24), float(np.median(exposures)) if exposures else None,
                    [v.name for v in views], reversed_order)
    fit.delta_e_after = ciede2000(fit.corrected(measured), ref)
    return fit
