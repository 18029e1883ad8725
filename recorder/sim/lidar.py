"""Simulated Velodyne: ray-cast firings → byte-exact data packets with host receive stamps.

Timing follows the sensor: packets every 12 blocks × 2 sequences × 55.296 µs (strongest/last) or half that
per packet in dual mode; each block's azimuth is the spin's azimuth at that block's first firing; each
channel's azimuth is what the decoder will compute from the block azimuths (packet-mean rotation rate ×
firing delay, float32, rounded to 0.01°), so decoded points land on the surfaces the rays hit. Every firing
is cast from the rig pose at its own time, so scans are skewed when the rig moves.

Field profile (`LidarTruth.field`): weak returns drop out (reflectivity, incidence, range against the
sensor's threshold), each laser adds its range offset and scales its intensity, beams straddling a depth
step return mixed ranges, a little dust answers near the sensor, and a walking person is in the way; these
draws come from their own random stream, so the ideal profile's bytes never change.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib.rig import LidarConfig
from recorder.velodyne import (
    RETURN_DUAL,
    RETURN_STRONGEST,
    SensorModel,
    beam_geometry,
    encode_ranges,
    get_model,
    pack_dual_returns,
)

from .person import Person
from .rig import FieldLidar, LidarTruth
from .scene import MATERIALS, WET_REFLECTIVITY, Scene
from .trajectory import Trajectory

MIN_RANGE_M = 0.1
RECEIVE_LATENCY_S = 60e-6
BEAM_HALF_DIVERGENCE_CDEG = 9.0  # the Puck's ~3 mrad beam: edge firings see two surfaces (dual return)
DUST_RANGE_M = (0.3, 3.0)
DUST_REFLECTIVITY = (1, 6)


@dataclass
class LidarPackets:
    packets: np.ndarray  # (N, 1206) uint8
    stamps_ns: np.ndarray  # (N,) int64 host receive time, ns since the epoch
    time_s: np.ndarray  # (N,) float64 packet (first firing) time, s since the recording start
    rotation: np.ndarray  # (N,) int64 rotation each packet belongs to (by its last block's azimuth)
    returns: np.ndarray  # (N,) int32 returns written per packet (distinct points the decoder should give)


def packet_period_s(model: SensorModel, dual: bool) -> float:
    blocks = 6 if dual else 12
    return blocks * model.sequences_per_block * model.firing_cycle_us * 1e-6


def channel_azimuths(model: SensorModel, block_az: np.ndarray, dual: bool) -> np.ndarray:
    """(N, 12, 32) channel azimuths in 0.01° exactly as the decoder derives them from (N, 12) block azimuths."""
    off = model.firing_offsets_s(dual).astype(np.float32)
    diff = (block_az[:, -1].astype(np.int32) - block_az[:, 0].astype(np.int32) + 36000) % 36000
    rate = diff.astype(np.float32) / np.float32(off[11, 0] - off[0, 0])
    dt = off - off[:, :1]
    az = block_az.astype(np.float32)[:, :, None] + rate[:, None, None] * dt[None] + np.float32(36000)
    return np.floor(az + np.float32(0.5)).astype(np.int64) % 36000


class LidarSim:
    """Ray-casting Velodyne of `config.model` spinning at `config.rpm` in `scene`."""

    def __init__(self, scene: Scene, config: LidarConfig, truth: LidarTruth, seed: int, epoch_us: int,
                 person: Person | None = None) -> None:
        self.scene = scene
        self.person = person
        self.config = config
        self.truth = truth
        self.model = get_model(config.model)
        self.dual = config.return_mode == "dual"
        self.seed = seed
        self.epoch_us = int(epoch_us)
        self.period_s = packet_period_s(self.model, self.dual)
        self.offsets = self.model.firing_offsets_s(self.dual)
        self._refl = np.array([m.reflectivity for m in MATERIALS], np.float32)
        self._base_luma = np.array([np.dot(m.albedo, (0.3, 0.59, 0.11)) for m in MATERIALS], np.float32)

    def phase_cdeg(self, t: np.ndarray) -> np.ndarray:
        """Unwrapped spin azimuth (0.01°) at time t; 0 at the recording start, increasing (clockwise)."""
        return 36000.0 * self.config.rpm / 60.0 * np.asarray(t, np.float64)

    def packet_times(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """Indices and start times (s, on the sensor's µs clock) of the packets starting in [t0, t1)."""
        k = np.arange(int(np.ceil(t0 / self.period_s - 1e-9)), int(np.ceil(t1 / self.period_s - 1e-9)))
        us = np.rint(k * self.period_s * 1e6).astype(np.int64)
        return k, us * 1e-6

    def _shade(self, hits_t, prim, normal, dirs, points, physical: bool = False):
        """Calibrated reflectivity byte: material × incidence × local albedo, a little range loss (and, when
        `physical`, also the surface's own reflectivity and the incidence cosine, for detection)."""
        mat = self.scene.tri_material[np.maximum(prim, 0)]
        cos = np.abs(np.einsum("...k,...k->...", normal, dirs))
        albedo = self.scene.albedo(points.reshape(-1, 3), prim.reshape(-1)).reshape(points.shape)
        luma = albedo @ np.array([0.3, 0.59, 0.11], np.float32)
        tex = np.clip(0.5 + 0.5 * luma / self._base_luma[mat], 0.3, 1.6)
        surface = self._refl[mat] * tex
        if physical and self.scene.spec.wet_floor > 0:
            wet = self.scene.wetness(points.reshape(-1, 3), prim.reshape(-1)).reshape(prim.shape)
            surface = surface * (1 - (1 - np.float32(WET_REFLECTIVITY)) * wet)
        r = surface * (0.4 + 0.6 * cos) * (1 - 0.15 * np.minimum(hits_t / 50, 1))
        return (r, surface, cos) if physical else r

    def _cast(self, poses: np.ndarray, origin_l: np.ndarray, dir_l: np.ndarray):
        rot = poses[..., :3, :3]
        o = np.einsum("...ij,...j->...i", rot, origin_l) + poses[..., :3, 3]
        d = np.einsum("...ij,...j->...i", rot, dir_l)
        hits = self.scene.cast(o, d)
        return hits, o, d

    def simulate(self, traj: Trajectory, t0: float, t1: float, chunk: int) -> LidarPackets:
        """Packets starting in [t0, t1); `chunk` seeds the range noise, so equal inputs give equal bytes."""
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x11DA2, chunk]))
        m = self.model
        k, t_pkt = self.packet_times(t0, t1)
        n = len(k)
        if n == 0:
            e = np.zeros(0, np.int64)
            return LidarPackets(np.zeros((0, 1206), np.uint8), e, np.zeros(0), e, e.astype(np.int32))
        block_t = t_pkt[:, None] + self.offsets[None, :, 0]
        block_az = np.rint(self.phase_cdeg(block_t)).astype(np.int64) % 36000
        az = channel_azimuths(m, block_az, self.dual)
        laser = np.broadcast_to(m.laser_of_channel[None, None, :], az.shape)
        fire_t = t_pkt[:, None, None] + self.offsets[None]
        if traj.is_static(float(fire_t.min()), float(fire_t.max())):
            poses = traj.poses(float(fire_t.min()))
        else:
            poses = traj.poses(fire_t)
        origin_l, dir_l = beam_geometry(m, az, laser)
        hits, o, d = self._cast(poses, origin_l, dir_l)
        if self.truth.field is not None:
            return self._simulate_field(hits, o, d, poses, m, k, t_pkt, block_t, block_az, az, laser, fire_t,
                                        origin_l, rng, chunk)
        ok = np.isfinite(hits.t) & (hits.t <= self.truth.max_range_m)
        dist = np.where(ok, hits.t + rng.normal(0.0, self.truth.range_noise_m, hits.t.shape), np.nan)
        ok &= dist > MIN_RANGE_M
        dist[~ok] = np.nan
        t_safe = np.where(np.isfinite(hits.t), hits.t, 0.0)
        points = o + t_safe[..., None] * d
        refl = self._shade(t_safe, hits.prim, hits.normal, d, points)
        refl = np.clip(np.rint(refl + rng.normal(0, 1.0, refl.shape)), 0, 255).astype(np.uint8)
        refl[~ok] = 0
        ts_us = (self.epoch_us + np.rint(self.truth.sensor_time(t_pkt) * 1e6).astype(np.int64))
        if self.dual:
            distance, reflectivity, count = self._dual(poses, m, az, laser, dist, refl, ok, rng)
            packets = encode_ranges(m, block_az, distance, reflectivity, ts_us, return_mode=RETURN_DUAL)
        else:
            count = ok.reshape(n, -1).sum(1).astype(np.int32)
            packets = encode_ranges(m, block_az, dist, refl, ts_us, return_mode=RETURN_STRONGEST)
        recv = t_pkt + self.offsets[-1, -1] + RECEIVE_LATENCY_S + rng.exponential(self.truth.receive_jitter_s, n)
        stamps_ns = self.epoch_us * 1000 + np.rint(recv * 1e9).astype(np.int64)
        stamps_ns = np.maximum.accumulate(stamps_ns)
        rotation = np.floor(self.phase_cdeg(block_t[:, -1]) / 36000.0).astype(np.int64)
        return LidarPackets(packets, stamps_ns, t_pkt, rotation, count)

    def _stamps(self, t_pkt: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Sensor µs stamps and host receive stamps (ns) of packets starting at t_pkt."""
        ts_us = self.epoch_us + np.rint(self.truth.sensor_time(t_pkt) * 1e6).astype(np.int64)
        recv = t_pkt + self.offsets[-1, -1] + RECEIVE_LATENCY_S + rng.exponential(self.truth.receive_jitter_s,
                                                                                   len(t_pkt))
        stamps_ns = np.maximum.accumulate(self.epoch_us * 1000 + np.rint(recv * 1e9).astype(np.int64))
        return ts_us, stamps_ns

    def _simulate_field(self, hits, o, d, poses, m, k, t_pkt, block_t, block_az, az, laser, fire_t, origin_l,
                        rng, chunk):
        """The field profile's packets: a walking person, mixed pixels, dropouts, dust, per-laser biases."""
        f: FieldLidar = self.truth.field  # type: ignore[assignment]
        frng = np.random.default_rng(np.random.SeedSequence([self.seed, 0xF1E1D, chunk]))
        n = len(k)
        t = hits.t.astype(np.float64)
        normal = hits.normal.astype(np.float64)
        prim = hits.prim
        shape = t.shape
        dd = np.broadcast_to(d, shape + (3,))
        oo = np.broadcast_to(o, shape + (3,))
        t_safe = np.where(np.isfinite(t), t, 0.0)
        refl, surface, cos = self._shade(t_safe, prim, normal, dd, oo + t_safe[..., None] * dd, physical=True)
        if self.person is not None:
            tp, n_p, part = self.person.intersect(oo.reshape(-1, 3), dd.reshape(-1, 3), fire_t.reshape(-1))
            tp, part = tp.reshape(shape), part.reshape(shape)
            front = tp < t
            if front.any():
                pts = (oo + np.where(front, tp, 0.0)[..., None] * dd)[front]
                _, p_refl = self.person.appearance(pts, part[front])
                c = np.abs(np.einsum("ij,ij->i", n_p.reshape(shape + (3,))[front], dd[front]))
                t = np.where(front, tp, t)
                refl[front] = p_refl * (0.4 + 0.6 * c)
                surface[front], cos[front] = p_refl, c
        ok = np.isfinite(t) & (t <= self.truth.max_range_m)
        # mixed pixels: the beam's edge sees another surface
        dist = t.copy()
        if f.mixed_prob > 0:
            o2, d2 = beam_geometry(m, az + BEAM_HALF_DIVERGENCE_CDEG, laser)
            h2, _, _ = self._cast(poses, o2, d2)
            t2 = h2.t.astype(np.float64)
            edge = ok & np.isfinite(t2) & (np.abs(t2 - t) > f.mixed_edge_m)
            mixed = edge & (frng.random(shape) < f.mixed_prob)
            w = frng.uniform(0.15, 0.85, shape)
            near = np.where(mixed, t, 0.0)
            dist = np.where(mixed, near + w * (np.where(mixed, t2, 0.0) - near), dist)
        dist = dist + rng.normal(0.0, self.truth.range_noise_m, shape)
        # weak returns drop out
        detect = frng.random(shape) < f.detect_probability(surface, cos, np.where(ok, t, 1.0))
        ok &= detect
        # dust near the sensor answers a few firings
        dust = frng.random(shape) < f.dust_rate
        dist = np.where(dust, frng.uniform(*DUST_RANGE_M, shape), dist)
        refl = np.where(dust, frng.integers(DUST_REFLECTIVITY[0], DUST_REFLECTIVITY[1] + 1, shape), refl)
        ok |= dust
        # the sensor's per-laser calibration errors
        dist = dist + np.asarray(f.range_offset_m)[laser]
        refl = refl * np.asarray(f.intensity_gain)[laser]
        ok &= dist > MIN_RANGE_M
        dist = np.where(ok, dist, np.nan)
        refl = np.clip(np.rint(refl + rng.normal(0, 1.0, shape)), 0, 255).astype(np.uint8)
        refl[~ok] = 0
        ts_us, stamps_ns = self._stamps(t_pkt, rng)
        if self.dual:
            pair_d, pair_r = dist[:, 0::2], refl[:, 0::2]
            distance, reflectivity = pack_dual_returns((pair_d, pair_r), (pair_d, pair_r),
                                                       (np.full(pair_d.shape, np.nan), np.zeros(pair_d.shape,
                                                                                               np.uint8)))
            count = ok[:, 0::2].reshape(n, -1).sum(1).astype(np.int32)  # one return: both blocks hold it
            packets = encode_ranges(m, block_az, distance, reflectivity, ts_us, return_mode=RETURN_DUAL)
        else:
            count = ok.reshape(n, -1).sum(1).astype(np.int32)
            packets = encode_ranges(m, block_az, dist, refl, ts_us, return_mode=RETURN_STRONGEST)
        rotation = np.floor(self.phase_cdeg(block_t[:, -1]) / 36000.0).astype(np.int64)
        return LidarPackets(packets, stamps_ns, t_pkt, rotation, count)

    def _dual(self, poses, m, az, laser, dist, refl, ok, rng):
        """Second surface seen by the beam's edge: a companion ray half a divergence further round."""
        # blocks 2k and 2k+1 are the same firing: use the even blocks' rays
        pose_even = poses if poses.ndim == 2 else poses[:, 0::2]
        o2, d2 = beam_geometry(m, az[:, 0::2] + BEAM_HALF_DIVERGENCE_CDEG, laser[:, 0::2])
        h2, o2w, d2w = self._cast(pose_even, o2, d2)
        main_d, main_r, main_ok = dist[:, 0::2], refl[:, 0::2], ok[:, 0::2]
        ok2 = np.isfinite(h2.t) & (h2.t <= self.truth.max_range_m) & main_ok
        d_other = np.where(ok2, h2.t + rng.normal(0.0, self.truth.range_noise_m, h2.t.shape), np.nan)
        distinct = ok2 & (np.abs(d_other - main_d) > 0.5)
        t2 = np.where(np.isfinite(h2.t), h2.t, 0.0)
        r_other = np.zeros(h2.t.shape, np.float32)  # only distinct second surfaces are written: shade just those
        if distinct.any():
            o_s, d_s = np.broadcast_to(o2w, d2w.shape)[distinct], d2w[distinct]
            r_other[distinct] = self._shade(t2[distinct], h2.prim[distinct], h2.normal[distinct], d_s,
                                            o_s + t2[distinct][:, None] * d_s) * 0.45
        r_other = np.clip(np.rint(r_other), 1, 255).astype(np.uint8)
        # the edge return is the weaker one, so the decoder labels the main return strongest
        r_other = np.where(r_other >= main_r, np.maximum(main_r.astype(np.int64) - 1, 0), r_other).astype(np.uint8)
        far_is_other = distinct & (d_other > main_d)
        last_d = np.where(far_is_other, d_other, main_d)
        last_r = np.where(far_is_other, r_other, main_r)
        second_d = np.where(distinct, d_other, np.nan)
        second_r = np.where(distinct, r_other, 0).astype(np.uint8)
        distance, reflectivity = pack_dual_returns((last_d, last_r), (main_d, main_r), (second_d, second_r))
        count = (main_ok.reshape(len(az), -1).sum(1) + distinct.reshape(len(az), -1).sum(1)).astype(np.int32)
        return distance, reflectivity, count
