"""Numba kernels of the packet decoder and the scan cutter: one pass over packets, blocks and channels.

Each kernel is the loop form of a numpy reference (`decode._decode_numpy`, `ScanCutter.push`) and must
give the same bytes. So every float32 operation is written in the reference's order and precision (no
fastmath: LLVM then neither reorders nor fuses a multiply and an add), and the same branches decide
the rounding (a rotational correction of 0 is skipped, not applied, because applying it can flip the
sign of a zero). This module imports numba; decode.py and scans.py import it only when the numba
backend is first used, so the recorder never pays for numba.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .decode import LAST as _LAST
from .decode import SECOND_STRONGEST as _SECOND
from .decode import STRONGEST as _STRONGEST
from .packet import AZIMUTH_UNITS as _UNITS
from .packet import BLOCK_FLAG as _FLAG
from .packet import RETURN_DUAL as _DUAL
from .packet import RETURN_LAST as _LAST_MODE
from .packet import VALID_PRODUCT_IDS as _PRODUCTS
from .packet import VALID_RETURN_MODES as _MODES

# numpy's semantics for float errors (x / 0 is inf, not ZeroDivisionError), and the GIL released so
# that other threads (capture, the replay stages) run while a scan decodes
_KERNEL = dict(cache=True, nogil=True, error_model="numpy")

# packet layout (packet.PACKET_DTYPE): 12 blocks of 100 bytes: flag, azimuth, 32 × (distance u16,
# reflectivity u8); then the timestamp and the return mode
_BLOCK = 100
_SLOT = 3
_TIMESTAMP = 1200
_RETURN_MODE = 1204
_PRODUCT = 1205
# 256-entry tables of the header bytes `packet.check_packets` accepts (frozen into the compiled code)
_MODE_OK = np.isin(np.arange(256), np.array(_MODES)).astype(np.uint8)
_PRODUCT_OK = np.isin(np.arange(256), np.array(_PRODUCTS)).astype(np.uint8)

# rows of the per-slot float32 table (decode._kernel_tables)
ROW_SINGLE_DELAY, ROW_PAIR_DELAY, ROW_COS_OMEGA, ROW_SIN_OMEGA, ROW_VERT, ROW_COS_RC, ROW_SIN_RC, ROW_HORIZ = range(8)

# packet status
OK, BAD_FLAG, BAD_AZIMUTH, BAD_HEADER = 0, 1, 2, 3

# time modes: host stamp, sensor clock placed in the host's hour, sensor clock alone (no host stamps)
TIME_HOST, TIME_SENSOR, TIME_SENSOR_ONLY = 0, 1, 2


@njit(cache=True, inline="always")
def _u16(raw, p, offset):
    """Little-endian 16-bit word at a byte offset (channel slots are not 2-byte aligned)."""
    return np.int64(raw[p, offset]) | (np.int64(raw[p, offset + 1]) << 8)


@njit(cache=True)
def _status(raw, p):
    """The validity rule of `check_packets`: a bad flag first, else an azimuth above 360°, else a
    return-mode or product byte no supported sensor sends."""
    for b in range(12):
        if _u16(raw, p, b * _BLOCK) != _FLAG:
            return BAD_FLAG
    for b in range(12):
        if _u16(raw, p, b * _BLOCK + 2) > _UNITS:
            return BAD_AZIMUTH
    if not _MODE_OK[raw[p, _RETURN_MODE]] or not _PRODUCT_OK[raw[p, _PRODUCT]]:
        return BAD_HEADER
    return OK


@njit(cache=True)
def _packet_time(raw, stamps, p, time_mode):
    """`sensor_time_s` or the host stamp for one packet, in the reference's float64 operation order."""
    if time_mode == TIME_HOST:
        return stamps[p]
    us = (np.int64(raw[p, _TIMESTAMP]) | (np.int64(raw[p, _TIMESTAMP + 1]) << 8)
          | (np.int64(raw[p, _TIMESTAMP + 2]) << 16) | (np.int64(raw[p, _TIMESTAMP + 3]) << 24))
    past_hour = np.float64(us) * 1e-6
    if time_mode == TIME_SENSOR_ONLY:
        return past_hour
    hour = np.floor((stamps[p] - past_hour + 1800.0) / 3600.0) * 3600.0
    return hour + past_hour


@njit(cache=True)
def _count(raw, lo, hi, status):
    """Fill `status` per packet; return (points kept, corrupt packets): the first pass, for exact sizes."""
    total = 0
    bad = 0
    for p in range(raw.shape[0]):
        s = _status(raw, p)
        status[p] = s
        if s != OK:
            bad += 1
            continue
        dual = raw[p, _RETURN_MODE] == _DUAL
        for b in range(12):
            base = b * _BLOCK + 4
            for c in range(32):
                off = base + c * _SLOT
                d = _u16(raw, p, off)
                if d < lo or d > hi:
                    continue
                # the odd block of a dual pair that repeats the even one is the same return
                if dual and (b & 1) and d == _u16(raw, p, off - _BLOCK) and raw[p, off + 2] == raw[p, off + 2 - _BLOCK]:
                    continue
                total += 1
    return total, bad


@njit(**_KERNEL)
def _fill(raw, stamps, time_mode, status, lo, hi, slot32, slot64, ring, laser, cos_table, nsin_table,
          scalars, has_rc, has_ho, full, xyz, intensity, ring_out, laser_out, azimuth_out, time_out,
          rtype_out, distance_out, packet_out, channel_out):
    """Every kept slot's point, in packet, block, channel order; fills `status`, returns the point count.
    The outputs must hold every point (384 per packet always do)."""
    resolution, duration_single, duration_pair = scalars[0], scalars[1], scalars[2]
    turn = np.float32(_UNITS)
    half = np.float32(0.5)
    i = 0
    for p in range(raw.shape[0]):
        status[p] = _status(raw, p)
        if status[p] != OK:
            continue
        mode = raw[p, _RETURN_MODE]
        dual = mode == _DUAL
        single_type = _LAST if mode == _LAST_MODE else _STRONGEST
        diff = _u16(raw, p, 11 * _BLOCK + 2) - _u16(raw, p, 2)
        if diff < 0:
            diff += _UNITS
        rate = np.float32(diff) / (duration_pair if dual else duration_single)  # float32, as the driver
        row = ROW_PAIR_DELAY if dual else ROW_SINGLE_DELAY
        firing = 1 if dual else 0
        t = _packet_time(raw, stamps, p, time_mode)
        for b in range(12):
            block_azimuth = np.float32(_u16(raw, p, b * _BLOCK + 2))
            base = b * _BLOCK + 4
            for c in range(32):
                off = base + c * _SLOT
                d = _u16(raw, p, off)
                if d < lo or d > hi:
                    continue
                r = raw[p, off + 2]
                rtype = single_type
                if dual:
                    if b & 1:
                        d_even, r_even = _u16(raw, p, off - _BLOCK), raw[p, off + 2 - _BLOCK]
                        if d == d_even and r == r_even:
                            continue
                        rtype = _SECOND if r_even >= r else _STRONGEST
                    else:
                        d_odd, r_odd = _u16(raw, p, off + _BLOCK), raw[p, off + 2 + _BLOCK]
                        rtype = (_LAST | _STRONGEST) if (d == d_odd and r == r_odd) or r >= r_odd else _LAST
                k = b * 32 + c
                az = block_azimuth + rate * slot32[row, k]
                az += turn  # added after the delay term, then the half, as the reference rounds
                az += half
                index_az = np.int32(az) - _UNITS
                if index_az >= _UNITS:
                    index_az -= _UNITS
                dist = np.float32(d) * resolution
                xy = dist * slot32[ROW_COS_OMEGA, k]
                z = dist * slot32[ROW_SIN_OMEGA, k]
                z += slot32[ROW_VERT, k]
                cos_t = cos_table[index_az]
                nsin_t = nsin_table[index_az]
                if has_rc:
                    cos_rc, sin_rc = slot32[ROW_COS_RC, k], slot32[ROW_SIN_RC, k]
                    cos_t, nsin_t = cos_t * cos_rc - nsin_t * sin_rc, nsin_t * cos_rc + cos_t * sin_rc
                x = xy * cos_t
                y = xy * nsin_t
                if has_ho:
                    ho = slot32[ROW_HORIZ, k]
                    x -= ho * nsin_t
                    y += ho * cos_t
                xyz[0, i] = x
                xyz[1, i] = y
                xyz[2, i] = z
                intensity[i] = r
                ring_out[i] = ring[k]
                laser_out[i] = laser[k]
                azimuth_out[i] = index_az
                time_out[i] = t + slot64[firing, k]
                rtype_out[i] = rtype
                if full:
                    distance_out[i] = dist
                    packet_out[i] = p
                    channel_out[i] = k
                i += 1
    return i


@njit(**_KERNEL)
def decode(raw, stamps, time_mode, lo, hi, slot32, slot64, ring, laser, cos_table, nsin_table, scalars,
           has_rc, has_ho):
    """(N, 1206) packets → the point arrays of `DecodedPoints` (xyz as (3, M)), status per packet, the
    number of corrupt packets and the time of the last packet (a scan's stamp).
    """
    n = raw.shape[0]
    status = np.empty(n, np.int8)
    m, bad = _count(raw, lo, hi, status)  # exact sizes first: a trimmed larger array would pin its memory
    xyz = np.empty((3, m), np.float32)
    intensity = np.empty(m, np.uint8)
    ring_out = np.empty(m, np.uint16)
    laser_out = np.empty(m, np.uint8)
    azimuth_out = np.empty(m, np.uint16)
    time_out = np.empty(m, np.float64)
    rtype_out = np.empty(m, np.uint8)
    distance_out = np.empty(m, np.float32)
    packet_out = np.empty(m, np.int64)
    channel_out = np.empty(m, np.int16)
    _fill(raw, stamps, time_mode, status, lo, hi, slot32, slot64, ring, laser, cos_table, nsin_table,
          scalars, has_rc, has_ho, True, xyz, intensity, ring_out, laser_out, azimuth_out, time_out,
          rtype_out, distance_out, packet_out, channel_out)
    last_time = _packet_time(raw, stamps, n - 1, time_mode) if n else 0.0
    return (xyz, intensity, ring_out, laser_out, azimuth_out, time_out, rtype_out, distance_out, packet_out,
            channel_out, status, bad, last_time)


@njit(**_KERNEL)
def decode_into(raw, stamps, time_mode, lo, hi, slot32, slot64, ring, laser, cos_table, nsin_table, scalars,
                has_rc, has_ho, xyz, intensity, ring_out, laser_out, azimuth_out, time_out, rtype_out):
    """One pass into caller-owned arrays of 384 × N points (a scan's recycled buffer): the scan fields
    of `decode`. Returns (points written, status per packet, corrupt packets, time of the last packet)."""
    n = raw.shape[0]
    status = np.empty(n, np.int8)
    none32 = np.empty(0, np.float32)
    m = _fill(raw, stamps, time_mode, status, lo, hi, slot32, slot64, ring, laser, cos_table, nsin_table,
              scalars, has_rc, has_ho, False, xyz, intensity, ring_out, laser_out, azimuth_out, time_out,
              rtype_out, none32, np.empty(0, np.int64), np.empty(0, np.int16))
    bad = 0
    for p in range(n):
        if status[p] != OK:
            bad += 1
    last_time = _packet_time(raw, stamps, n - 1, time_mode) if n else 0.0
    return m, status, bad, last_time


# ScanCutter state, in an int64 array: the reference's attributes
CUT_INITIAL, CUT_COVERAGE, CUT_LAST_AZIMUTH, CUT_PENDING, CUT_HAS_FIRST = range(5)


@njit(cache=True)
def _cut_reset(cut, state):
    state[CUT_INITIAL] = state[CUT_LAST_AZIMUTH] if cut < 0 else cut
    if state[CUT_PENDING] == 0 and cut < 0:
        state[CUT_INITIAL] = -1
    state[CUT_COVERAGE] = 0
    state[CUT_HAS_FIRST] = 0
    state[CUT_PENDING] = 0


@njit(cache=True)
def _cut_push(azimuth, stamp, cut, max_duration, state, first_stamp):
    """`ScanCutter.push`: 0 joins the scan, 1 joins and ends it, 2 the scan ended before it."""
    decision = 0
    if state[CUT_HAS_FIRST] and stamp - first_stamp[0] > max_duration:
        _cut_reset(cut, state)
        decision = 2  # the packet then starts the next scan, which it cannot also end
    if state[CUT_INITIAL] < 0:
        state[CUT_INITIAL] = azimuth
    if not state[CUT_HAS_FIRST]:
        first_stamp[0] = stamp
        state[CUT_HAS_FIRST] = 1
    state[CUT_PENDING] += 1
    state[CUT_LAST_AZIMUTH] = azimuth
    coverage = (azimuth - state[CUT_INITIAL] + _UNITS) % _UNITS
    complete = state[CUT_COVERAGE] > _UNITS // 2 and state[CUT_COVERAGE] > coverage
    state[CUT_COVERAGE] = coverage
    if complete:
        _cut_reset(cut, state)
        return 1
    return decision


@njit(**_KERNEL)
def cut_packets(raw, stamps, cut, max_duration, state, first_stamp):
    """Indices where a new scan starts in a batch of raw packets (`ScanCutter.cuts` on their last-block
    azimuths; an invalid packet (`_status`) is skipped). State carries over between batches."""
    out = np.empty(raw.shape[0], np.int64)
    n = 0
    for i in range(raw.shape[0]):
        if _status(raw, i) != OK:
            continue
        decision = _cut_push(_u16(raw, i, 11 * _BLOCK + 2), stamps[i], cut, max_duration, state, first_stamp)
        if decision:
            out[n] = i + 1 if decision == 1 else i
            n += 1
    return out[:n]
