"""The field profile's webcam: a UVC camera's control loop around its sensor and ISP (`isp.py`).

Per frame, in the camera's own time:
- auto exposure: the exposure × gain product follows the brightness of the frames before (a damped step in
  log scale, starting settled); exposure lengthens first, up to the fastest frame interval, then gain rises
  to its knee, then exposure lengthens up to the camera's limit and the frame rate is the highest it offers
  whose interval holds that exposure (so it drops in the dark: 30 → 15 → 7.5 fps), then gain rises to its
  maximum;
- the frame is the scene integrated over that exposure, row by row (rolling shutter: `readout_s` from the
  top row to the bottom one), under the fixtures' flicker; a moving camera renders its scene afresh once
  the rig has moved 3.5 cm or turned 0.6° since the last render, and moves that render on by the image
  motion for the frames between (at walking speed every other frame);
- auto white balance: grey-world gains from the raw frame, settling with `awb_tau_s`, plus a slow random
  drift; the gains each frame used are in the truth;
- JPEG quality: a rate controller steering the frames towards the camera's bitrate budget;
- delivery: the stamp is the capture time (the middle row's mid-exposure) plus the camera's latency bias
  and jitter; a few frames are dropped, a few delivered twice (the previous frame again, with this one's
  stamp).
Frames are produced for a time window at a time, in order, so a camera's state carries over between
windows and the bytes do not depend on how windows are split among worker processes.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calib.camera import brightness, srgb_decode, srgb_encode

from .camera import CameraSim, Render
from .isp import SensorFrame, isp, lookup, noise_bank, output_lut, raw_channel_means, sensor_maps, sensor_raw
from .reuse import render_serves, same_motion
from .trajectory import Trajectory

DELIVERED, DROPPED, DUPLICATE = 1, 0, 2
RECEIVE_S = (0.001, 0.003)  # host receive after the stamp (log time)


@dataclass
class FieldFrame:
    """One frame as the camera produced it: its JPEG (None when dropped), stamps and truth row."""

    index: int
    capture_t: float
    jpeg: bytes | None
    stamp_ns: int
    log_ns: int
    exposure_s: float  # of the delivered content (a duplicate carries the frame before's)
    gain: float
    row: tuple  # see FIELD_COLUMNS


FIELD_COLUMNS = ("capture_t", "stamp_t", "exposure_s", "gain", "subframes", "blur_px", "brightness", "fps",
                 "jpeg_quality", "awb_r", "awb_g", "awb_b", "flicker", "delivered", "content_of")


class UvcCamera:
    """One field camera's state over a recording (see the module docstring)."""

    def __init__(self, sim: CameraSim, index: int, seed: int, lux: float, epoch_ns: int) -> None:
        f = sim.truth.field
        if f is None:
            raise ValueError(f"{sim.truth.name} has no field behaviour (ideal profile)")
        self.sim, self.f, self.index, self.seed, self.lux, self.epoch_ns = sim, f, index, seed, lux, epoch_ns
        self.maps = sensor_maps(sim.truth, seed, index)
        self.bank = noise_bank(seed, index)
        self.next_t = sim.truth.phase_s
        self.k = 0
        self.product: float | None = None
        self.fps = max(f.frame_rates)
        self.awb: np.ndarray | None = None
        self.drift = np.zeros(3)
        self.quality = 80
        self.last: FieldFrame | None = None
        self._pose_key: bytes | None = None
        self._render: Render | None = None
        self._mid: Render | None = None
        self._mid_t = 0.0
        self._exposed: Render | None = None  # the last frame blurred afresh, and its time and exposure
        self._exposed_t = self._exposed_s = 0.0
        self.frames_moved_on = 0  # frames made by moving an earlier frame on (`CameraSim.move_exposure`)

    # ------------------------------------------------------------------ control
    def _settled_product(self, linear: np.ndarray) -> float:
        """Exposure × gain (s) that puts the mean output at the target: the loop's starting point."""
        s = self.sim.truth.sensor
        sample = linear[::8, ::8].reshape(-1, 3)
        lo, hi = -14.0, 8.0
        for _ in range(30):
            mid = (lo + hi) / 2
            if float(np.mean(srgb_encode(sample * np.exp(mid)))) < s.ae_target:
                lo = mid
            else:
                hi = mid
        return float(np.exp((lo + hi) / 2)) / (max(self.lux, 1e-9) * s.sensitivity)

    def _controls(self) -> tuple[float, float, float]:
        """(exposure s, gain, fps) for the next frame from the exposure product: exposure up to the fastest
        frame interval, then gain up to the knee, then longer exposures at lower frame rates (the highest
        rate offered whose interval holds the exposure), then gain up to its maximum."""
        s, f = self.sim.truth.sensor, self.f
        assert self.product is not None
        p = self.product
        rates = sorted(f.frame_rates, reverse=True)
        fastest = 1.0 / rates[0]
        if p <= fastest * f.gain_knee:
            e = float(np.clip(p, s.min_exposure_s, fastest))
        else:
            e = float(np.clip(p / f.gain_knee, fastest, f.max_exposure_s))
        fits = [r for r in rates if 1.0 / r >= e * (1 - 1e-9)]
        fps = fits[0] if fits else rates[-1]
        if fps > self.fps and e > 0.8 / fps:  # go up a rate only with a margin, so it does not flap
            fps = self.fps
        e = min(e, 1.0 / fps)
        self.fps = fps
        gain = float(np.clip(p / e, 1.0, f.max_gain))
        return e, gain, fps

    # ------------------------------------------------------------------ frames
    def _scene(self, traj: Trajectory, t: float, exposure_s: float) -> Render:
        """The scene integrated over this frame's exposure and readout (reused while the rig is still)."""
        sim, f = self.sim, self.f
        span = max(exposure_s, f.readout_s) / 2 + 0.02
        static = traj.is_static(t - span, t + span)
        key = traj.poses(t).tobytes() if static else None
        if static and key == self._pose_key and self._render is not None:
            return self._render
        if static and sim._warp is None:  # the first still pose: rendered exactly, once
            r = sim.render(traj.poses(t), ids=False, t=t)
            self._mid = None
        elif static:  # a hold after a move: the warping renderer's keys have most of it already
            mid = sim.render_moving(traj.poses(t), t)
            r = Render(cv2.GaussianBlur(mid.linear, (0, 0), sim.psf_sigma), mid.depth, mid.object_id,
                       grid_points=mid.grid_points, share=mid.share)
            self._mid = None
        elif self._mid is not None and render_serves(traj, self._mid_t, t):
            # the render of a frame before, moved on by the image motion since (exact on surfaces, a few
            # pixels off at depth steps, inside the motion blur): the last frame itself while the motion blur
            # stays the same, else the render blurred afresh
            if self._exposed is not None and same_motion(traj, self._exposed_t, self._exposed_s, t, exposure_s,
                                                             f.readout_s):
                r = sim.move_exposure(self._exposed, traj.poses(self._exposed_t), traj.poses(t))
                self.frames_moved_on += 1
                self._pose_key, self._render = key, r
                return r
            r = sim.render_exposure(traj, t, exposure_s, self._mid, readout_s=f.readout_s, mid_t=self._mid_t)
        else:
            mid = sim.render_moving(traj.poses(t), t)
            r = sim.render_exposure(traj, t, exposure_s, mid, readout_s=f.readout_s)
            self._mid, self._mid_t = mid, t
        self._pose_key, self._render = key, r
        ok = self._mid is not None and r.unfocused is not None
        self._exposed, self._exposed_t, self._exposed_s = (r, t, exposure_s) if ok else (None, 0.0, 0.0)
        return r

    def frames_until(self, traj: Trajectory, t_end: float) -> list[FieldFrame]:
        """Every frame whose capture time falls before `t_end` (and the recording's end)."""
        out = []
        while self.next_t < min(t_end, traj.duration):
            out.append(self._frame(traj))
        return out

    def expose(self, linear: np.ndarray, share: np.ndarray | None, t: float, exposure_s: float, gain: float,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """The sensor's raw RGGB mosaic (H, W) uint16 of the linear image captured at t, and the rows' flicker."""
        s, f = self.sim.truth.sensor, self.f
        h, w = linear.shape[:2]
        full = (1 << s.adc_bits) - 1
        row_t = t + (np.arange(h) / (h - 1) - 0.5) * f.readout_s
        light = self.sim.scene.lighting
        rows = light.flicker(row_t, exposure_s) if light is not None else np.ones(h, np.float32)
        hb, wb = self.bank.shape
        fr = SensorFrame(
            e_per_linear=self.lux * s.sensitivity * exposure_s * s.full_well_e,
            codes_per_e=gain / s.full_well_e * (full - s.black_level_dn), black=float(s.black_level_dn),
            full_well=s.full_well_e, read_e=s.read_noise_e, full_code=full, rows=rows.astype(np.float32),
            row_e=(rng.standard_normal(h) * f.row_noise_e).astype(np.float32),
            offsets=(int(rng.integers(hb)), int(rng.integers(wb)), int(rng.integers(hb)), int(rng.integers(wb))))
        share = share if share is not None else np.zeros((h, w), np.float32)
        raw = sensor_raw(linear, share, np.asarray(f.mixing), self.maps, self.maps.dark_e(exposure_s), self.bank, fr)
        return raw, rows

    def develop(self, raw: np.ndarray, awb: np.ndarray, gain: float) -> np.ndarray:
        """The ISP's 8-bit BGR image of a raw mosaic: demosaic, white balance and response, denoise, sharpen."""
        bgr16 = cv2.cvtColor(raw, cv2.COLOR_BayerRGGB2BGR)
        img = lookup(bgr16, output_lut(self.sim.truth, awb))
        return isp(img, gain, self.f.denoise, self.f.sharpen)

    def grey_world(self, raw: np.ndarray) -> np.ndarray:
        """White balance gains (R, G, B) that make this raw frame's mean grey."""
        s = self.sim.truth.sensor
        means = raw_channel_means(raw, s.black_level_dn, (1 << s.adc_bits) - 1)
        return np.array([means[1] / means[0], 1.0, means[1] / means[2]])

    def controls(self) -> tuple[float, float]:
        """(exposure s, gain) the exposure loop holds now (after `still_frame`: the settled ones)."""
        exposure, gain, _ = self._controls()
        return exposure, gain

    def still_frame(self, linear: np.ndarray, share: np.ndarray | None, t: float, rng: np.random.Generator,
                    quality: int = 80) -> np.ndarray:
        """The decoded JPEG this camera gives of a still scene once its exposure and white balance loops have
        settled: the training pairs' frames (no motion, no drop, the same chain as a recording's frames)."""
        self.product = self._settled_product(linear)
        exposure, gain = self.controls()
        raw, _ = self.expose(linear, share, t, exposure, gain, rng)
        img = self.develop(raw, self.grey_world(raw), gain)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if not ok:
            raise RuntimeError(f"{self.sim.truth.name}: JPEG encoding failed")
        return cv2.imdecode(buf, cv2.IMREAD_COLOR)

    def _frame(self, traj: Trajectory) -> FieldFrame:
        f, s = self.f, self.sim.truth.sensor
        t, k = self.next_t, self.k
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0xF1CA, self.index, k]))
        if self.product is None:
            first = self._scene(traj, t, f.max_exposure_s)
            self.product = self._settled_product(first.linear)
        exposure, gain, fps = self._controls()
        r = self._scene(traj, t, exposure)
        raw, rows = self.expose(r.linear, r.share, t, exposure, gain, rng)
        target = self.grey_world(raw)
        dt = 1.0 / fps
        if self.awb is None:
            self.awb = target
        awb = np.clip(self.awb * np.exp(self.drift), 0.25, 4.0)
        img = self.develop(raw, awb, gain)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        if not ok:
            raise RuntimeError(f"{self.sim.truth.name}: JPEG encoding failed")
        jpeg, quality = buf.tobytes(), self.quality
        bright = brightness(img)
        # the loops, for the next frame
        self.product = float(np.clip(
            self.product * (srgb_decode(s.ae_target) / max(float(srgb_decode(bright)), 1e-5)) ** f.ae_speed,
            s.min_exposure_s, f.max_exposure_s * f.max_gain))
        self.awb = self.awb + (target - self.awb) * (1 - np.exp(-dt / f.awb_tau_s))
        rho = np.exp(-dt / f.awb_drift_tau_s)
        self.drift = self.drift * rho + f.awb_drift * np.sqrt(1 - rho * rho) * rng.standard_normal(3) * [1, 0, 1]
        budget = f.bitrate_bps / 8 / fps
        step = int(np.clip(np.rint(10 * np.log(budget / len(jpeg))), -5, 5))
        self.quality = int(np.clip(self.quality + step, *f.jpeg_quality_range))
        # delivery
        stamp_t = t + f.latency_s + rng.normal(0, f.jitter_s)
        ready = t + exposure / 2 + f.readout_s / 2
        log_t = max(stamp_t, ready) + rng.uniform(*RECEIVE_S)
        u = rng.random()
        state, content, exp_out, gain_out = DELIVERED, k, exposure, gain
        if u < f.drop_rate:
            state, jpeg = DROPPED, None
        elif u < f.drop_rate + f.dup_rate and self.last is not None:
            state, content = DUPLICATE, self.last.row[-1]
            jpeg, exp_out, gain_out = self.last.jpeg, self.last.exposure_s, self.last.gain
        stamp_ns = self.epoch_ns + int(round(stamp_t * 1e9))
        log_ns = self.epoch_ns + int(round(log_t * 1e9))
        share_mean = float(np.mean(r.share)) if r.share is not None else 0.0
        flick = float(np.mean(1 + share_mean * (rows - 1)))
        row = (t, stamp_t if state != DROPPED else np.nan, exposure, gain, r.subframes, r.blur_px, bright, fps,
               quality, *awb, flick, state, content)
        frame = FieldFrame(k, t, jpeg, stamp_ns, log_ns, exp_out, gain_out, row)
        if state == DELIVERED:
            self.last = frame
        self.next_t = t + dt
        self.k += 1
        return frame
