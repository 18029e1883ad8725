"""Numba kernels of the colouring stage; each has a numpy reference in `colourise.py` that tests compare.

A loop is the natural form here: a depth buffer is a scatter-min, a 3×3 mean at scattered pixels is a
small gather per point, and doing projection, culling and range in one pass over the points avoids a
dozen temporary arrays per camera (the target is four cameras and 30,000 points in 5 ms on one core).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_KERNEL = dict(cache=True, nogil=True, error_model="numpy")
# the arithmetic kernels may contract and reorder float operations, with NaN and infinity kept as IEEE has
# them: 5-7 % faster on a rotation, the same colours bit for bit on `litmap bench fusion`'s inputs
FAST_FLAGS = {"contract", "reassoc", "nsz", "arcp", "afn"}
_ARITHMETIC = dict(_KERNEL, fastmath=FAST_FLAGS)
Z_MIN = 0.05  # m: nearer than this in front of a camera is not projected
# Array indices computed inside a loop are made unsigned (np.uintp) before use: numba checks every signed
# index for wraparound (a negative one counts from the end), a compare and a select per access that also
# keeps LLVM from folding the accesses together; an unsigned index it takes as it is (a NaN point never
# gets this far: `project` keeps only points it can place inside the image). Measured on a
# rotation: the depth-buffer splat 0.63 → 0.41 ms, the sampling 1.8 → 1.5 ms, the ring pass (`surface.py`)
# 0.90 → 0.61 ms. Every such index is clamped into the array first (or is in range by construction): a
# negative one would now read outside the array.


@njit(**_ARITHMETIC)
def project(xyz, seg, transforms, intr, dist, fisheye, r_max, width, height, wedges, idx_out, u_out, v_out,
            range_out, scale_out):
    """LiDAR points → pixel (u, v) and range from the camera, for points in front, inside the lens's valid
    radius and inside the image, written compactly: entry j is point `idx_out[j]`, and the count is
    returned (a camera sees a third of a scan; the passes after this one walk only what it sees).
    `transforms[seg[i]]` (3×4) maps point i into the camera frame. `scale_out` is the lens's radial
    magnification there (d r_distorted / d r): a barrel lens packs the beams closer towards the image
    corners, and a point's footprint in the depth buffer must shrink with them. `wedges`
    (`colourise.camera_wedges`, per segment; empty: none) lets a point outside the camera's horizontal
    wedge be rejected before it is projected."""
    fx, skew, cx, fy, cy = intr[0], intr[1], intr[2], intr[3], intr[4]
    k1, k2, p1, p2, k3, k4, k5, k6 = dist[0], dist[1], dist[2], dist[3], dist[4], dist[5], dist[6], dist[7]
    rational = k4 != 0.0 or k5 != 0.0 or k6 != 0.0
    r_max2 = r_max * r_max
    culled = wedges.shape[0] > 0
    m = 0
    for i in range(xyz.shape[0]):
        px, py, pz = np.float64(xyz[i, 0]), np.float64(xyz[i, 1]), np.float64(xyz[i, 2])
        k = np.uintp(seg[i])
        if culled:
            qx = px - wedges[k, 0]
            qy = py - wedges[k, 1]
            if wedges[k, 2] * qy - wedges[k, 3] * qx < 0.0 or qx * wedges[k, 5] - qy * wedges[k, 4] < 0.0:
                continue
        t = transforms[k]
        x = t[0, 0] * px + t[0, 1] * py + t[0, 2] * pz + t[0, 3]
        y = t[1, 0] * px + t[1, 1] * py + t[1, 2] * pz + t[1, 3]
        z = t[2, 0] * px + t[2, 1] * py + t[2, 2] * pz + t[2, 3]
        if z <= Z_MIN:
            continue
        a = x / z
        b = y / z
        r2 = a * a + b * b
        if r2 > r_max2:
            continue
        if fisheye:
            r = math.sqrt(r2)
            th = math.atan(r)
            t2 = th * th
            if r > 1e-12:
                s = th * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) / r
            else:
                s = 1.0
            # d θ_d / d r = d θ_d / d θ · d θ / d r
            mag = (1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))) / (1.0 + r2)
            xd = a * s
            yd = b * s
        else:
            radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
            mag = 1.0 + 3.0 * k1 * r2 + 5.0 * k2 * r2 * r2 + 7.0 * k3 * r2 * r2 * r2
            if rational:
                den = 1.0 + k4 * r2 + k5 * r2 * r2 + k6 * r2 * r2 * r2
                radial = radial / den
                mag = mag / den  # the denominator's own slope is left out: it only ever softens the lens
            xd = a * radial + 2.0 * p1 * a * b + p2 * (r2 + 2.0 * a * a)
            yd = b * radial + p1 * (r2 + 2.0 * b * b) + 2.0 * p2 * a * b
        u = fx * xd + skew * yd + cx
        v = fy * yd + cy
        if not (u >= -0.5 and v >= -0.5 and u < width - 0.5 and v < height - 0.5):  # (NaN too)
            continue
        idx_out[m] = i
        u_out[m] = u
        v_out[m] = v
        range_out[m] = math.sqrt(x * x + y * y + z * z)
        scale_out[m] = min(max(mag, 0.05), 1.0)
        m += 1
    return m


@njit(**_ARITHMETIC)
def splat_min_range(idx, u, v, rng, scale, widen, cell, half_w, half_h, buf):
    """Scatter-min of each projected point's range (`project`'s compact entries; `widen` per point) over
    the depth-buffer cells its footprint covers: the point stands for the surface around it, half a beam
    spacing each way (times the lens's magnification there), and `widen` times that along its ring (wider
    at an object's silhouette, whose true edge lies up to a step beyond the last return on it). `buf` is
    (columns, rows): a footprint is a few cells wide and many tall (the rings are far apart), so its cells
    lie along the contiguous axis."""
    gw, gh = buf.shape
    for j in range(idx.shape[0]):
        hw = half_w * scale[j] * widen[idx[j]]
        hh = half_h * scale[j]
        x0 = max(int(math.floor((u[j] - hw) / cell)), 0)
        x1 = min(int(math.floor((u[j] + hw) / cell)), gw - 1)
        y0 = max(int(math.floor((v[j] - hh) / cell)), 0)
        y1 = min(int(math.floor((v[j] + hh) / cell)), gh - 1)
        if x1 < x0 or y1 < y0:  # (a footprint wholly outside the buffer: nothing to write)
            continue
        r = rng[j]
        for gx in range(np.uintp(x0), np.uintp(x1 + 1)):
            column = buf[gx]
            for gy in range(np.uintp(y0), np.uintp(y1 + 1)):
                column[gy] = min(column[gy], r)


@njit(**_ARITHMETIC)
def visible(idx, u, v, rng, slack, cell, buf, abs_tol, rel_tol, vis_out, in_view, any_visible):
    """Of the projected points, those not behind a nearer surface: range within a tolerance of the nearest
    range in the point's own depth-buffer cell (`buf` as `splat_min_range` fills it; empty: no occlusion
    test, all visible); the tolerance grows with range and with `slack` (per point), how much the
    surface's own depth changes across a footprint there (a wall seen edge-on must not hide itself).
    Marks every projected point in view and the visible ones in `any_visible` (per point)."""
    test = buf.shape[0] > 0
    gw, gh = buf.shape
    for j in range(idx.shape[0]):
        i = np.uintp(idx[j])
        ok = True
        if test:  # a point up to half a pixel left of or above the image is in its first cell
            gx = np.uintp(min(max(int(math.floor(u[j] / cell)), 0), gw - 1))
            gy = np.uintp(min(max(int(math.floor(v[j] / cell)), 0), gh - 1))
            near = buf[gx, gy]
            ok = rng[j] <= near + abs_tol + rel_tol * rng[j] + slack[i]
        vis_out[j] = ok
        in_view[i] = True
        if ok:
            any_visible[i] = True


@njit(**_ARITHMETIC)
def compete(idx, u, v, vis, cx, cy, half_w, half_h, weight, camera, best_score, best_camera, best_u, best_v):
    """Keep, per point, the camera with the best view so far and where the point lies in its image: 1 at
    the principal point falling towards the image corners (never below 0.01), times the frame's weight;
    cameras without a frame (weight < 0) never win."""
    if weight < 0:
        return
    for j in range(idx.shape[0]):
        if vis[j]:
            du = (u[j] - cx) / half_w
            dv = (v[j] - cy) / half_h
            score = max(1.0 - 0.5 * (du * du + dv * dv), 0.01) * weight
            i = np.uintp(idx[j])
            if score > best_score[i]:
                best_score[i] = score
                best_camera[i] = camera
                best_u[i] = u[j]
                best_v[i] = v[j]


@njit(**_KERNEL)
def depth_slack(p, edge, along, across, edge_footprint, widen_range2, slack_out, widen_out):
    """`colourise.depth_slack_numpy` in one pass: the slack max(2 × along, across) and the footprint
    widening `edge_footprint` at depth edges nearer than √widen_range2, else 1."""
    for i in range(p.shape[0]):
        r2 = p[i, 0] * p[i, 0] + p[i, 1] * p[i, 1] + p[i, 2] * p[i, 2]
        widen_out[i] = edge_footprint if edge[i] and r2 < widen_range2 else 1.0
        a = 2.0 * along[i]
        slack_out[i] = a if a > across[i] else across[i]


@njit(**_KERNEL)
def to_ring_order(order, xyz, azimuth, time, ring, xyz_out, azimuth_out, time_out, ring_out):
    """Rows `order` of the scan's arrays, in that order (the scan's xyz may be stored by columns: one pass
    reads either layout, where NumPy's `take` into an `out` array buffers and runs 5× slower)."""
    for j in range(order.shape[0]):
        i = np.uintp(order[j])
        xyz_out[j, 0] = xyz[i, 0]
        xyz_out[j, 1] = xyz[i, 1]
        xyz_out[j, 2] = xyz[i, 2]
        azimuth_out[j] = azimuth[i]
        time_out[j] = time[i]
        ring_out[j] = ring[i]


@njit(**_KERNEL)
def to_scan_order(order, rgb_r, best_camera, best_score, in_view, any_visible, rgb, camera_of, coloured,
                  occluded, score):
    """The per-point results from ring order back to the scan's (`order[j]` is point j's scan index), and
    the counts `ColourStats` holds: (coloured, blind, occluded, no frame)."""
    n_coloured = n_blind = n_occluded = n_no_frame = 0
    for j in range(order.shape[0]):
        i = np.uintp(order[j])
        c = best_camera[j]
        rgb[i, 0] = rgb_r[j, 0]
        rgb[i, 1] = rgb_r[j, 1]
        rgb[i, 2] = rgb_r[j, 2]
        camera_of[i] = c
        s = best_score[j]
        score[i] = s if s > 0.0 else 0.0
        coloured[i] = c >= 0
        hidden = in_view[j] and not any_visible[j]
        occluded[i] = hidden
        n_coloured += c >= 0
        n_blind += not in_view[j]
        n_occluded += hidden
        n_no_frame += any_visible[j] and c < 0
    return n_coloured, n_blind, n_occluded, n_no_frame


SAMPLE_PLAIN, SAMPLE_TABLES, SAMPLE_AFFINE = 0, 1, 2  # how `sample` turns a pixel mean into a colour


@njit(**_KERNEL)
def _lerp(table, x):
    """`table` at x ≥ 0, linearly interpolated."""
    i = int(x)
    k = np.uintp(i)
    return table[k] + (x - i) * (table[k + np.uintp(1)] - table[k])


@njit(**_ARITHMETIC)
def sample(image, u, v, idx, taps, chroma_limit, mode, tables, steps, affine, exposure, decode_lut, encode_lut,
           rgb_out):
    """Colour of points `idx`: the mean of the 3×3 pixel box centred on the exact (sub-pixel) projection, so
    a 4×4 neighbourhood with weights (1 − f, 1, 1, f) per axis (edges clamped), BGR → RGB: per row
    p0 + p1 + p2 + f·(p3 − p0), and the same over the rows. With `taps` (pixel offsets, e.g. −5, 0, 5), the
    chroma comes from the mean over that wider grid and only the luma (BT.601) from the box (a tuple, so that the
    loops over it compile to a fixed count; None: the box alone). The mean then
    becomes a colour by `mode`: SAMPLE_PLAIN rounds it; SAMPLE_TABLES interpolates it in one table
    per channel (`tables`, entries every 1/`steps` of a level: the whole correction of a per-channel
    calibration baked in); SAMPLE_AFFINE corrects it in sRGB-encoded space by `affine` (3×4: matrix | offset, 0..1
    units), turns it to linear light, scales it by `exposure`, and encodes it again (`encode_lut` is indexed
    by √linear). Colour of point idx[j] goes to rgb_out[idx[j]]."""
    h, w = image.shape[0], image.shape[1]
    n_lut = decode_lut.shape[0] - 1
    n_taps = 0
    tap_lo = 0
    tap_hi = 0
    if taps is not None:
        n_taps = len(taps)
        tap_lo = tap_hi = taps[0]
        for t in taps:
            tap_lo = min(tap_lo, t)
            tap_hi = max(tap_hi, t)
    blue, green, red = np.uintp(0), np.uintp(1), np.uintp(2)
    for j in range(idx.shape[0]):
        i = np.uintp(idx[j])
        fu = math.floor(u[i])
        fv = math.floor(v[i])
        ax = u[i] - fu
        ay = v[i] - fv
        iu = int(fu)
        iv = int(fv)
        interior = iu >= 1 and iv >= 1 and iu + 2 < w and iv + 2 < h
        x0 = np.uintp(iu - 1 if interior else min(max(iu - 1, 0), w - 1))
        x1 = np.uintp(iu if interior else min(max(iu, 0), w - 1))
        x2 = np.uintp(iu + 1 if interior else min(max(iu + 1, 0), w - 1))
        x3 = np.uintp(iu + 2 if interior else min(max(iu + 2, 0), w - 1))
        t0 = 0.0
        t1 = 0.0
        t2 = 0.0
        f0 = 0.0
        f1 = 0.0
        f2 = 0.0
        l0 = 0.0
        l1 = 0.0
        l2 = 0.0
        for dy in range(4):
            y = np.uintp(iv - 1 + dy if interior else min(max(iv - 1 + dy, 0), h - 1))
            row = image[y]
            # BGR in the image; R, G, B out
            a0 = np.int32(row[x0, red])
            a1 = np.int32(row[x0, green])
            a2 = np.int32(row[x0, blue])
            r0 = a0 + np.int32(row[x1, red]) + np.int32(row[x2, red]) + ax * (np.int32(row[x3, red]) - a0)
            r1 = a1 + np.int32(row[x1, green]) + np.int32(row[x2, green]) + ax * (np.int32(row[x3, green]) - a1)
            r2 = a2 + np.int32(row[x1, blue]) + np.int32(row[x2, blue]) + ax * (np.int32(row[x3, blue]) - a2)
            if dy == 0:
                f0, f1, f2 = r0, r1, r2
            elif dy == 3:
                l0, l1, l2 = r0, r1, r2
            if dy < 3:
                t0 += r0
                t1 += r1
                t2 += r2
        m0 = (t0 + ay * (l0 - f0)) / 9.0
        m1 = (t1 + ay * (l1 - f1)) / 9.0
        m2 = (t2 + ay * (l2 - f2)) / 9.0
        if taps is not None:
            ru = int(math.floor(u[i] + 0.5))
            rv = int(math.floor(v[i] + 0.5))
            inside = ru + tap_lo >= 0 and rv + tap_lo >= 0 and ru + tap_hi < w and rv + tap_hi < h
            s0 = np.int32(0)  # integer sums: exact, and no conversion per pixel
            s1 = np.int32(0)
            s2 = np.int32(0)
            for ty in range(n_taps):
                y = np.uintp(rv + taps[ty] if inside else min(max(rv + taps[ty], 0), h - 1))
                row = image[y]
                for tx in range(n_taps):
                    x = np.uintp(ru + taps[tx] if inside else min(max(ru + taps[tx], 0), w - 1))
                    s0 += np.int32(row[x, red])
                    s1 += np.int32(row[x, green])
                    s2 += np.int32(row[x, blue])
            nt = n_taps * n_taps
            w0 = s0 / nt
            w1 = s1 / nt
            w2 = s2 / nt
            dl = (0.299 * m0 + 0.587 * m1 + 0.114 * m2) - (0.299 * w0 + 0.587 * w1 + 0.114 * w2)
            m0 = min(max(m0 + min(max(w0 + dl - m0, -chroma_limit), chroma_limit), 0.0), 255.0)
            m1 = min(max(m1 + min(max(w1 + dl - m1, -chroma_limit), chroma_limit), 0.0), 255.0)
            m2 = min(max(m2 + min(max(w2 + dl - m2, -chroma_limit), chroma_limit), 0.0), 255.0)
        if mode == SAMPLE_PLAIN:
            rgb_out[i, 0] = np.uint8(math.floor(m0 + 0.5))
            rgb_out[i, 1] = np.uint8(math.floor(m1 + 0.5))
            rgb_out[i, 2] = np.uint8(math.floor(m2 + 0.5))
        elif mode == SAMPLE_TABLES:
            rgb_out[i, 0] = np.uint8(math.floor(_lerp(tables[0], m0 * steps) + 0.5))
            rgb_out[i, 1] = np.uint8(math.floor(_lerp(tables[1], m1 * steps) + 0.5))
            rgb_out[i, 2] = np.uint8(math.floor(_lerp(tables[2], m2 * steps) + 0.5))
        else:
            c0, c1, c2 = m0 / 255.0, m1 / 255.0, m2 / 255.0
            for ch in range(3):
                e = affine[ch, 0] * c0 + affine[ch, 1] * c1 + affine[ch, 2] * c2 + affine[ch, 3]
                e = min(max(e, 0.0), 1.0)
                lin = decode_lut[np.uintp(int(e * n_lut + 0.5))] * exposure
                lin = min(max(lin, 0.0), 1.0) if lin >= 0.0 else 0.0  # (NaN: numba's max keeps it)
                rgb_out[i, ch] = np.uint8(encode_lut[np.uintp(int(math.sqrt(lin) * n_lut + 0.5))])
