"""Numba kernel of the walking person's ray intersection (field profile's walk): every capsule of the body
for each ray in one pass; `person._capsule`, the numpy reference, is what the tests compare it with."""

from __future__ import annotations

import numpy as np
from numba import njit

_KERNEL = dict(cache=True, nogil=True, error_model="numpy")


@njit(**_KERNEL)
def capsules_hit(o, d, a, b, r):
    """Nearest hit (t, inf = none; part index; unit normal) of rays o[i] + t d[i] with capsules a[i, k]-b[i, k]
    of radius r[k] (the walking person's body, posed at each ray's time): `person._capsule`'s loop form."""
    n, parts = d.shape[0], r.shape[0]
    best = np.full(n, np.inf)
    part = np.full(n, -1, np.int64)
    normal = np.zeros((n, 3))
    for i in range(n):
        for k in range(parts):
            bax, bay, baz = b[i, k, 0] - a[i, k, 0], b[i, k, 1] - a[i, k, 1], b[i, k, 2] - a[i, k, 2]
            oax, oay, oaz = o[i, 0] - a[i, k, 0], o[i, 1] - a[i, k, 1], o[i, 2] - a[i, k, 2]
            dx, dy, dz = d[i, 0], d[i, 1], d[i, 2]
            baba = bax * bax + bay * bay + baz * baz
            bard = bax * dx + bay * dy + baz * dz
            baoa = bax * oax + bay * oay + baz * oaz
            rdoa = dx * oax + dy * oay + dz * oaz
            oaoa = oax * oax + oay * oay + oaz * oaz
            qa = baba - bard * bard
            qb = baba * rdoa - baoa * bard
            qc = baba * oaoa - baoa * baoa - r[k] * r[k] * baba
            h = qb * qb - qa * qc
            if h < 0:
                continue
            t = np.inf
            yb = 0.0
            if qa > 1e-12:
                t_body = (-qb - np.sqrt(h)) / qa
                yb = baoa + t_body * bard
                if 0 < yb < baba and t_body > 0:
                    t = t_body
            if not np.isfinite(t):  # an end cap
                if yb <= 0 or qa <= 1e-12:
                    cx, cy, cz = oax, oay, oaz
                else:
                    cx, cy, cz = o[i, 0] - b[i, k, 0], o[i, 1] - b[i, k, 1], o[i, 2] - b[i, k, 2]
                cb = dx * cx + dy * cy + dz * cz
                hc = cb * cb - (cx * cx + cy * cy + cz * cz - r[k] * r[k])
                if hc > 0:
                    tc = -cb - np.sqrt(hc)
                    if tc > 0:
                        t = tc
            if t < best[i]:
                best[i] = t
                part[i] = k
                px, py, pz = o[i, 0] + t * dx, o[i, 1] + t * dy, o[i, 2] + t * dz
                s = ((px - a[i, k, 0]) * bax + (py - a[i, k, 1]) * bay + (pz - a[i, k, 2]) * baz) / max(baba, 1e-12)
                s = min(max(s, 0.0), 1.0)
                nx, ny, nz = px - a[i, k, 0] - s * bax, py - a[i, k, 1] - s * bay, pz - a[i, k, 2] - s * baz
                norm = max(np.sqrt(nx * nx + ny * ny + nz * nz), 1e-12)
                normal[i, 0], normal[i, 1], normal[i, 2] = nx / norm, ny / norm, nz / norm
    return best, part, normal
