"""The field camera's pixels: sensor, demosaic, white balance and response, ISP, as a UVC webcam makes them.

Signal chain per frame (why each step is there):
1. sensor (`sensor_raw`): each photosite of the RGGB mosaic sees its channel's mix of the scene's RGB (colour
   crosstalk, the camera's 3×3 `mixing`), scaled by vignetting and pixel gain non-uniformity (PRNU), by the
   rows' flicker (the fixtures' share of the light × the mains ripple over that row's exposure window); then
   saturation at the full well, dark signal (offset non-uniformity DSNU and hot pixels, whose dark current
   grows with exposure), per-frame row offsets (horizontal banding), shot and read noise, column offsets
   (vertical banding) and the ADC. The noise is read from a fixed bank of normal draws at two random offsets
   per frame (their sum scaled back to σ 1): a fresh 1280×720 draw costs more than everything else here;
2. demosaic (OpenCV), then one lookup per channel from ADC code to the 8-bit output: black level, the white
   balance gains of this frame, sRGB encoding and the camera's response;
3. ISP: chroma smoothed and luma smeared more as gain rises (denoise), then an unsharp mask (sharpening);
4. JPEG at the quality the camera's rate control chose (`uvc.py`).
`sensor_raw` is a numba kernel (`isp_kernels.py`); `sensor_raw_numpy` is its reference, same bytes.
Images are BGR uint8, as JPEGs decode.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calib.camera import srgb_encode

from .rig import CameraTruth

NOISE_BANK_SHAPE = (1031, 1543)  # larger than the image both ways (primes, so offsets never line up)
_F32 = np.float32


@dataclass
class SensorMaps:
    """A camera's fixed per-pixel maps (seeded): gain (vignetting × PRNU), dark offsets, hot pixels."""

    gain: np.ndarray  # (H, W) float32
    dsnu_e: np.ndarray  # (H, W) float32 electrons
    column_dn: np.ndarray  # (W,) float32 ADC codes
    hot_index: np.ndarray  # (K,) flat pixel indices
    hot_e_per_s: np.ndarray  # (K,) float32 dark current

    def dark_e(self, exposure_s: float) -> np.ndarray:
        """Dark signal (H, W) electrons for one exposure."""
        d = self.dsnu_e.copy()
        d.reshape(-1)[self.hot_index] += self.hot_e_per_s * _F32(exposure_s)
        return d


def vignetting_map(width: int, height: int, k: np.ndarray, corner: float) -> np.ndarray:
    """Relative illumination (H, W) of every pixel (`vignetting_at`)."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    return vignetting_at(x, y, width, height, k, corner).astype(np.float32)


def vignetting_at(x: np.ndarray, y: np.ndarray, width: int, height: int, k: np.ndarray, corner: float) -> np.ndarray:
    """Relative illumination at pixels (x, y): 1 + (corner - 1) r², r = distance from the principal point
    over its distance to the farthest image corner."""
    cx, cy = float(k[0, 2]), float(k[1, 2])
    r_max = max(np.hypot(cx - a, cy - b) for a in (0, width - 1) for b in (0, height - 1))
    r2 = ((x - cx) ** 2 + (y - cy) ** 2) / r_max ** 2
    return 1 + (corner - 1) * r2


def sensor_maps(truth: CameraTruth, seed: int, index: int) -> SensorMaps:
    f = truth.field
    assert f is not None
    c = truth.camera
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xF9A, index]))
    h, w = c.height, c.width
    gain = vignetting_map(w, h, c.K, f.vignetting) * (1 + rng.normal(0, f.prnu, (h, w))).astype(np.float32)
    dsnu = np.abs(rng.normal(0, f.dsnu_e, (h, w))).astype(np.float32)
    column = rng.normal(0, f.column_dn, w).astype(np.float32)
    hot = rng.choice(h * w, f.hot_pixels, replace=False) if f.hot_pixels else np.zeros(0, np.int64)
    rate = np.exp(rng.uniform(*np.log(f.hot_e_per_s), len(hot))).astype(np.float32)
    return SensorMaps(gain.astype(np.float32), dsnu, column, np.sort(hot), rate)


def noise_bank(seed: int, index: int) -> np.ndarray:
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xBA4C, index]))
    return rng.standard_normal(NOISE_BANK_SHAPE, dtype=np.float32)


@dataclass(frozen=True)
class SensorFrame:
    """What one frame's exposure sets: electrons per unit linear signal, codes per electron, rows' flicker,
    row offsets and the noise bank's two offsets."""

    e_per_linear: float
    codes_per_e: float
    black: float
    full_well: float
    read_e: float
    full_code: int
    rows: np.ndarray  # (H,) float32 fixtures' mean output over each row's exposure
    row_e: np.ndarray  # (H,) float32 row offsets (electrons)
    offsets: tuple[int, int, int, int]  # noise bank (row, column) offsets, twice


def sensor_raw_numpy(linear: np.ndarray, share: np.ndarray, mixing: np.ndarray, maps: SensorMaps,
                     dark_e: np.ndarray, bank: np.ndarray, fr: SensorFrame) -> np.ndarray:
    """The reference sensor (see the module docstring): (H, W, 3) linear RGB → (H, W) uint16 RGGB mosaic."""
    h, w = linear.shape[:2]
    m = mixing.astype(_F32)
    chan = np.empty((h, w), np.int64)
    chan[0::2, 0::2], chan[0::2, 1::2], chan[1::2, 0::2], chan[1::2, 1::2] = 0, 1, 1, 2
    mc = m[chan]  # (H, W, 3) the mix each photosite sees
    s = mc[..., 0] * linear[..., 0] + mc[..., 1] * linear[..., 1] + mc[..., 2] * linear[..., 2]
    flick = _F32(1.0) + share * (fr.rows[:, None] - _F32(1.0))
    e = s * flick * maps.gain * _F32(fr.e_per_linear)
    e = np.minimum(e, _F32(fr.full_well))
    e = e + dark_e + fr.row_e[:, None]
    cpe = _F32(fr.codes_per_e)
    mean = e * cpe + _F32(fr.black) + maps.column_dn[None, :]
    std = np.sqrt(np.maximum(e, _F32(0.0)) + _F32(fr.read_e * fr.read_e)) * cpe
    hb, wb = bank.shape
    oy1, ox1, oy2, ox2 = fr.offsets
    yy, xx = np.arange(h)[:, None], np.arange(w)[None, :]
    n = (bank[(yy + oy1) % hb, (xx + ox1) % wb] + bank[(yy + oy2) % hb, (xx + ox2) % wb]) * _F32(0.70710678)
    v = np.rint(mean + std * n)
    return np.clip(v, 0, fr.full_code).astype(np.uint16)


def sensor_raw(linear: np.ndarray, share: np.ndarray, mixing: np.ndarray, maps: SensorMaps, dark_e: np.ndarray,
               bank: np.ndarray, fr: SensorFrame, backend: str = "numba") -> np.ndarray:
    """`sensor_raw_numpy` through the numba kernel (the default) or the reference."""
    if backend == "numpy":
        return sensor_raw_numpy(linear, share, mixing, maps, dark_e, bank, fr)
    from .isp_kernels import sensor_kernel

    return sensor_kernel(np.ascontiguousarray(linear, _F32), np.ascontiguousarray(share, _F32),
                         mixing.astype(_F32), maps.gain, dark_e, fr.row_e, maps.column_dn, bank,
                         *fr.offsets, _F32(fr.e_per_linear), _F32(fr.full_well), _F32(fr.read_e * fr.read_e),
                         _F32(fr.codes_per_e), _F32(fr.black), fr.rows, fr.full_code)


def output_lut(truth: CameraTruth, awb: np.ndarray) -> np.ndarray:
    """(3, 4096) uint8 tables from ADC codes to the output, in B, G, R order, with white balance gains
    `awb` (R, G, B) applied to the linear signal."""
    s = truth.sensor
    full = (1 << s.adc_bits) - 1
    code = np.arange(full + 1, dtype=np.float64)
    v = np.clip((code - s.black_level_dn) / (full - s.black_level_dn), 0, None)
    enc = srgb_encode(np.clip(v[:, None] * np.asarray(awb, np.float64)[None, :], 0, 1))
    rgb = truth.response.apply(enc)
    return np.rint(rgb[:, ::-1].T * 255).astype(np.uint8)


def apply_lut(bgr16: np.ndarray, lut: np.ndarray) -> np.ndarray:
    """(H, W, 3) codes through (3, N) per-channel tables: the reference of `isp_kernels.lut_kernel`."""
    out = np.empty(bgr16.shape, np.uint8)
    for c in range(3):
        out[..., c] = lut[c][bgr16[..., c]]
    return out


def lookup(bgr16: np.ndarray, lut: np.ndarray) -> np.ndarray:
    """`apply_lut` by its kernel (one pass, ~8× faster), or the reference where numba is missing."""
    try:
        from .isp_kernels import lut_kernel
    except ImportError:
        return apply_lut(bgr16, lut)
    return lut_kernel(bgr16, lut)


def isp(bgr: np.ndarray, gain: float, denoise: float, sharpen: float) -> np.ndarray:
    """Denoise (chroma box blur, luma smear, both growing with gain) and unsharp-mask sharpening."""
    ycc = cv2.cvtColor(bgr, cv2.COLOR_BGR2YCrCb)
    y, cr, cb = cv2.split(ycc)
    k = 3 if gain < 2 else 5 if gain < 6 else 7
    if denoise > 0:
        cr, cb = cv2.blur(cr, (k, k)), cv2.blur(cb, (k, k))
        smear = float(np.clip(denoise * 0.06 * gain, 0.0, 0.8))
        if smear > 0.01:
            y = cv2.addWeighted(y, 1 - smear, cv2.GaussianBlur(y, (0, 0), 1.1), smear, 0.0)
    if sharpen > 0:
        y = cv2.addWeighted(y, 1 + sharpen, cv2.GaussianBlur(y, (0, 0), 1.4), -sharpen, 0.0)
    return cv2.cvtColor(cv2.merge([y, cr, cb]), cv2.COLOR_YCrCb2BGR)


def raw_channel_means(raw: np.ndarray, black: float, full_code: int) -> np.ndarray:
    """Mean linear signal (R, G, B) above black of a mosaic, unsaturated photosites only (white balance
    statistics, on a subsample)."""
    out = np.zeros(3)
    for c, sites in enumerate(((raw[0::4, 0::4],), (raw[0::4, 1::4], raw[1::4, 0::4]), (raw[1::4, 1::4],))):
        v = np.concatenate([s.ravel() for s in sites]).astype(np.float64)
        v = v[v < 0.97 * full_code] - black
        out[c] = max(float(v.mean()) if len(v) else 0.0, 0.1)
    return out
