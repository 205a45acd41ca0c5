"""The one home of angle math and planar geometry. Batch-first numpy arrays, SI units."""

from __future__ import annotations

import math

import numpy as np

from .jit import njit

TWO_PI = 2.0 * np.pi


def wrap_angle(a):
    """Wrap angles (any shape) to [-pi, pi)."""
    a = np.asarray(a)
    return a - TWO_PI * np.floor((a + np.pi) / TWO_PI)  # floor, not %: 3x faster


@njit(inline="always")
def wrap_scalar(a):
    """:func:`wrap_angle` of one float, for compiled kernels (the same operations)."""
    return a - TWO_PI * math.floor((a + math.pi) / TWO_PI)


def angle_diff(a, b):
    """a - b wrapped to [-pi, pi): the only way m3p subtracts angles."""
    return wrap_angle(np.asarray(a) - np.asarray(b))


def pose_residual(a, b):
    """a - b for poses (..., 3) with the heading wrapped."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    d = a - b
    d[..., 2] = angle_diff(a[..., 2], b[..., 2])
    return d


def se2_compose(a, b):
    """a (+) b: pose b expressed in the frame of pose a. Shapes broadcast over (..., 3)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    th = wrap_angle(a[..., 2] + b[..., 2])
    return np.stack(np.broadcast_arrays(x, y, th), axis=-1)


def se2_inverse(a):
    """(-) a: the inverse pose, so that a (+) ((-) a) = identity."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -c * a[..., 0] - s * a[..., 1]
    y = s * a[..., 0] - c * a[..., 1]
    return np.stack([x, y, wrap_angle(-a[..., 2])], axis=-1)


def se2_between(a, b):
    """(-) a (+) b: the pose of b relative to a (the paper's mu_i (-) v)."""
    return se2_compose(se2_inverse(a), b)


def point_segment_distance(points, segments):
    """Distances (N, K) from points (N, 2) to segments (K, 4) [x1, y1, x2, y2]."""
    p = np.asarray(points, dtype=float)[:, None, :]
    s = np.asarray(segments, dtype=float)
    a = s[None, :, 0:2]
    d = s[None, :, 2:4] - a
    dd = np.einsum("nkd,nkd->nk", d, d)
    t = np.einsum("nkd,nkd->nk", p - a, d) / np.where(dd > 0, dd, 1.0)
    t = np.clip(t, 0.0, 1.0)
    proj = a + t[..., None] * d
    return np.linalg.norm(p - proj, axis=-1)


def nearest_segment_distance(points, segments):
    """(N,) distance from each point (N, 2) to the nearest of segments (K, 4): the row minimum
    of :func:`point_segment_distance`, compiled without its (N, K) temporaries."""
    p = np.ascontiguousarray(np.asarray(points, dtype=float)[:, :2])
    s = np.ascontiguousarray(segments, dtype=float)
    if len(s) == 0:
        return np.full(len(p), np.inf)
    return _nearest_segment_distance(p, s)


@njit
def _nearest_segment_distance(p, segs):
    out = np.empty(p.shape[0])
    for n in range(p.shape[0]):
        best = np.inf
        for k in range(segs.shape[0]):
            ax, ay = segs[k, 0], segs[k, 1]
            dx, dy = segs[k, 2] - ax, segs[k, 3] - ay
            dd = dx * dx + dy * dy
            t = ((p[n, 0] - ax) * dx + (p[n, 1] - ay) * dy) / (dd if dd > 0 else 1.0)
            t = min(max(t, 0.0), 1.0)
            ex, ey = p[n, 0] - (ax + t * dx), p[n, 1] - (ay + t * dy)
            best = min(best, math.sqrt(ex * ex + ey * ey))
        out[n] = best
    return out


def rays_cross(p0, p1, segs, end_eps=1e-9, end_tol: float = 0.0):
    """Whether each ray segment p0[n] -> p1[n] crosses any of its own segments segs[n].

    p0, p1: (N, 2); segs (N, K, 4) [x1, y1, x2, y2] (or broadcastable, e.g. (1, K, 4)).
    Returns (N,) bool. Touching the far end p1 (within ``end_eps`` of the ray's length, or
    within ``end_tol`` metres) does not count, so a landmark mounted on a wall face is not
    hidden by that very wall.
    """
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    segs = np.asarray(segs, dtype=float)
    if p0.shape[0] == 0 or segs.shape[-2] == 0:
        return np.zeros(p0.shape[0], dtype=bool)
    r = (p1 - p0)[:, None, :]
    q = segs[..., 0:2]
    sv = segs[..., 2:4] - q
    qp = q - p0[:, None, :]
    denom = r[..., 0] * sv[..., 1] - r[..., 1] * sv[..., 0]
    parallel = np.abs(denom) < 1e-14
    denom = np.where(parallel, 1.0, denom)
    t = (qp[..., 0] * sv[..., 1] - qp[..., 1] * sv[..., 0]) / denom
    u = (qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]) / denom
    eps = end_eps if end_tol <= 0 else np.maximum(end_eps, end_tol / np.maximum(np.hypot(r[..., 0], r[..., 1]), 1e-12))
    hit = (~parallel) & (t >= 0.0) & (t < 1.0 - eps) & (u >= 0.0) & (u <= 1.0)
    return hit.any(axis=1)


def polygon_edges(polygon):
    """Closed polygon (P, 2) -> its edges (P, 4)."""
    p = np.asarray(polygon, dtype=float)
    return np.concatenate([p, np.roll(p, -1, axis=0)], axis=1)


def points_in_polygons(points, edges, starts):
    """(N,) bool: whether each point (N, 2) lies inside any of the polygons whose edges (E, 4)
    are ``edges[starts[k]:starts[k + 1]]`` (the even-odd rule), compiled."""
    p = np.ascontiguousarray(np.asarray(points, dtype=float)[:, :2])
    return _points_in_polygons(p, np.ascontiguousarray(edges, dtype=float), np.asarray(starts, dtype=np.int64))


@njit
def _points_in_polygons(p, e, starts):
    out = np.zeros(p.shape[0], dtype=np.bool_)
    for n in range(p.shape[0]):
        x, y = p[n, 0], p[n, 1]
        for k in range(starts.shape[0] - 1):
            odd = False
            for j in range(starts[k], starts[k + 1]):
                x1, y1, x2, y2 = e[j, 0], e[j, 1], e[j, 2], e[j, 3]
                if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
                    odd = not odd
            if odd:
                out[n] = True
                break
    return out


def segments_intersect_proper(segments):
    """For a polygon's edges (P, 4): True if any two non-adjacent edges intersect."""
    e = np.asarray(segments, dtype=float)
    n = len(e)
    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue
            if _seg_seg(e[i], e[j]):
                return True
    return False


def _seg_seg(a, b):
    def orient(p, q, r):
        return np.sign((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))

    p1, p2, p3, p4 = a[:2], a[2:], b[:2], b[2:]
    d1, d2 = orient(p3, p4, p1), orient(p3, p4, p2)
    d3, d4 = orient(p1, p2, p3), orient(p1, p2, p4)
    return d1 * d2 < 0 and d3 * d4 < 0
