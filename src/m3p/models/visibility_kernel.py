"""The sensor's visibility test, compiled: one loop over (pose, landmark) pairs.

One pose at a time: range (within the pose's potentially visible set), field of view, facing,
then occlusion through the polar map with the exact segment test near wall ends, from the pose
and, for the soft edge, from the pose moved sideways. The kernel releases the GIL, so a large
batch is split into contiguous blocks of poses run on the machine's cores
(:func:`m3p.jit.blocks_in_threads`) and joined in order. Its independent check is the brute
force of ``tests/reference.py`` (every landmark, every occluder).
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry import TWO_PI, wrap_angle, wrap_scalar
from .. import libm
from ..jit import blocks_in_threads, njit

UNSURE = np.float32(1e-6)  # the polar map's band (its distances are float32)


@njit
def _ray_hits(p0x, p0y, lx, ly, segs, idx_row, end_eps, tol):
    """geometry.rays_cross for one ray pose -> landmark against the landmark's own edges."""
    rx, ry = lx - p0x, ly - p0y
    eps = end_eps
    if tol > 0.0:
        eps = max(end_eps, tol / max(math.hypot(rx, ry), 1e-12))
    for j in range(idx_row.shape[0]):
        s = segs[idx_row[j]]
        svx, svy = s[2] - s[0], s[3] - s[1]
        qpx, qpy = s[0] - p0x, s[1] - p0y
        denom = rx * svy - ry * svx
        if abs(denom) < 1e-14:
            continue
        t = (qpx * svy - qpy * svx) / denom
        u = (qpx * ry - qpy * rx) / denom
        if t >= 0.0 and t < 1.0 - eps and u >= 0.0 and u <= 1.0:
            return True
    return False


@njit(inline="always")  # three calls per visible pair: inlined, 1,600 maze poses take 5.6 ms instead of 8.3
def _occluded(px, py, l, lm_xy, tmin, tmax, n_bins, segs, occ_idx, end_eps, tol):
    """LandmarkSensor.occluded for one ray: the polar map decides, except in its band."""
    lx, ly = lm_xy[l, 0], lm_xy[l, 1]
    if tmin.shape[0] == 0:
        return _ray_hits(px, py, lx, ly, segs, occ_idx[l], end_eps, tol)
    dx, dy = px - lx, py - ly
    dist = math.hypot(dx, dy)
    k = int((math.atan2(dy, dx) + math.pi) * (n_bins / TWO_PI))
    k = min(max(k, 0), n_bins - 1)
    lo, hi = tmin[l, k], tmax[l, k]
    if dist >= lo - UNSURE and dist <= hi + UNSURE:
        return _ray_hits(px, py, lx, ly, segs, occ_idx[l], end_eps, tol)
    return dist > hi


@njit
def _pose_pairs(i, p, rmax2, fov, shift, soft, lm_row, lm_xy, facing, normal, cos_inc, tmin, tmax, n_bins,
                segs, occ_idx, end_eps, tol, out_l, out_r, out_dx, out_dy, out_c, start):
    """The visible pairs of pose i (landmarks lm_row, in order), written from ``start``;
    returns their count."""
    px, py, pth = p[i, 0], p[i, 1], p[i, 2]
    # a cheap, conservative field-of-view test first (no arctan2 for the many landmarks well
    # outside a narrow field of view): |across| > tan(fov) along, with a 1e-9 rad margin
    narrow = fov[i] < 1.5
    c, s, tan_f = math.cos(pth), math.sin(pth), math.tan(min(fov[i], 1.5))
    n_out = 0
    for j in range(lm_row.shape[0]):
        l = lm_row[j]
        dx, dy = lm_xy[l, 0] - px, lm_xy[l, 1] - py
        r2 = dx * dx + dy * dy
        if not r2 <= rmax2:
            continue
        if narrow and abs(dy * c - dx * s) > tan_f * (dx * c + dy * s) + 1e-9 * math.sqrt(r2):
            continue
        b = wrap_scalar(math.atan2(dy, dx) - pth)
        if not abs(b) <= fov[i]:
            continue
        if facing[l]:
            cos_in = -(dx * normal[l, 0] + dy * normal[l, 1]) / math.sqrt(max(r2, 1e-18))
            if not cos_in >= cos_inc:
                continue
        r = math.sqrt(r2)
        clear = 0.0 if _occluded(px, py, l, lm_xy, tmin, tmax, n_bins, segs, occ_idx, end_eps, tol) else 0.5
        if soft:
            rr = max(r, 1e-9)
            ox, oy = (-dy / rr) * shift[i], (dx / rr) * shift[i]
            if not _occluded(px + ox, py + oy, l, lm_xy, tmin, tmax, n_bins, segs, occ_idx, end_eps, tol):
                clear += 0.25
            if not _occluded(px - ox, py - oy, l, lm_xy, tmin, tmax, n_bins, segs, occ_idx, end_eps, tol):
                clear += 0.25
        if clear > 0.0:
            k = start + n_out
            out_l[k], out_r[k], out_dx[k], out_dy[k], out_c[k] = l, r, dx, dy, clear
            n_out += 1
    return n_out


@njit(nogil=True)
def _visible_pairs(p, rmax, fov, shift, soft, use_pvs, cell, pvs, n_lm, lm_xy, facing, normal, cos_inc,
                   tmin, tmax, n_bins, segs, occ_idx, end_eps, tol):
    """Every visible (pose, landmark) pair, ordered by pose then landmark: (n, l, r, dx, dy,
    clear), dx and dy the landmark's offset from the pose.
    Poses with ``use_pvs`` test their cell's potentially visible set (row ``cell[i]`` of
    ``pvs``, padded with n_lm), the others every landmark. One pass into buffers that double
    when a pose could overflow them."""
    N = p.shape[0]
    rmax2 = rmax * rmax
    every = np.arange(n_lm).astype(pvs.dtype)
    cap = max(16, 4 * N)
    out_n = np.empty(cap, dtype=np.int64)
    out_l = np.empty(cap, dtype=np.int64)
    out_r = np.empty(cap)
    out_dx = np.empty(cap)
    out_dy = np.empty(cap)
    out_c = np.empty(cap)
    total = 0
    for i in range(N):
        row = _row(i, use_pvs, cell, pvs, n_lm, every)
        if total + row.shape[0] > cap:
            cap = 2 * (total + row.shape[0])
            out_n, out_l = _grow(out_n, cap), _grow(out_l, cap)
            out_r, out_dx, out_dy, out_c = _grow(out_r, cap), _grow(out_dx, cap), _grow(out_dy, cap), _grow(out_c, cap)
        k = _pose_pairs(i, p, rmax2, fov, shift, soft, row, lm_xy, facing, normal, cos_inc, tmin, tmax, n_bins,
                        segs, occ_idx, end_eps, tol, out_l, out_r, out_dx, out_dy, out_c, total)
        out_n[total:total + k] = i
        total += k
    return out_n[:total], out_l[:total], out_r[:total], out_dx[:total], out_dy[:total], out_c[:total]


@njit
def _grow(a, cap):
    b = np.empty(cap, dtype=a.dtype)
    b[:a.shape[0]] = a
    return b


@njit
def _row(i, use_pvs, cell, pvs, n_lm, every):
    if not use_pvs[i]:
        return every
    row = pvs[cell[i]]
    k = 0
    while k < row.shape[0] and row[k] < n_lm:  # ascending, padded with n_lm at the end
        k += 1
    return row[:k]


def visible_pairs(poses, rmax: float, fov, shift, use_pvs, cell, pvs, lm_xy, facing, normal, cos_inc: float,
                  tmin, tmax, n_bins: int, segs, occ_idx, tol: float, end_eps: float = 1e-9, bearings: bool = True):
    """The compiled visibility of :class:`~m3p.models.sensor.LandmarkSensor` (see its
    ``_visible``): poses (N, 3), fov (N,), shift (N,) or None (hard edge). Returns
    (pose_idx, lm_idx, z (P, 2), clear (P,)); z is None without ``bearings``."""
    soft = shift is not None
    shift = np.zeros(len(poses)) if shift is None else np.ascontiguousarray(shift, dtype=float)
    f32 = np.zeros((0, 1), dtype=np.float32)
    poses = np.ascontiguousarray(poses, dtype=float)
    fov = np.ascontiguousarray(fov, dtype=float)
    tmin, tmax = (f32 if tmin is None else tmin), (f32 if tmax is None else tmax)

    def block(a, b):
        out = _visible_pairs(poses[a:b], float(rmax), fov[a:b], shift[a:b], soft, use_pvs[a:b], cell[a:b], pvs,
                             len(lm_xy), lm_xy, facing, normal, float(cos_inc), tmin, tmax, int(n_bins), segs,
                             occ_idx, float(end_eps), float(tol))
        return (out[0] + a,) + out[1:] if a else out  # pose indices of the whole batch

    parts = blocks_in_threads(block, len(poses))
    n, l, r, dx, dy, c = (np.concatenate([q[k] for q in parts]) for k in range(6)) if len(parts) > 1 else parts[0]
    if not bearings:
        return n, l, None, c
    # the bearings from the kept pairs' offsets (m3p.libm's arctan2: the C library's)
    b = wrap_angle(libm.arctan2(dy, dx) - poses[n, 2])
    return n, l, np.stack([r, b], axis=-1), c


@njit
def _occluded_each(points, lm_idx, lm_xy, tmin, tmax, n_bins, segs, occ_idx, end_eps, tol):
    out = np.empty(len(lm_idx), dtype=np.bool_)
    for k in range(len(lm_idx)):
        out[k] = _occluded(points[k, 0], points[k, 1], lm_idx[k], lm_xy, tmin, tmax, n_bins, segs, occ_idx,
                           end_eps, tol)
    return out


def occluded(points, lm_idx, lm_xy, tmin, tmax, n_bins: int, segs, occ_idx, tol: float, end_eps: float = 1e-9):
    """(K,) whether the ray points[k] -> landmark lm_idx[k] is blocked
    (:meth:`~m3p.models.sensor.LandmarkSensor.occluded`)."""
    f32 = np.zeros((0, 1), dtype=np.float32)
    return _occluded_each(np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(lm_idx, dtype=np.int64),
                          lm_xy, f32 if tmin is None else tmin, f32 if tmax is None else tmax, int(n_bins), segs,
                          occ_idx, float(end_eps), float(tol))
