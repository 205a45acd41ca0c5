"""The pose margins of the tracker's predicted pairs and the conditioning on misses, compiled.

:func:`m3p.belief.visibility.pose_margins` and :func:`~m3p.belief.visibility.condition_on_misses`
run some sixty numpy calls per tracker step (the occlusion edge's bisection alone calls the
occlusion test seven times, and the misses are conditioned in rounds, one miss per mode a
round); on the planner's rollouts, a few thousand pairs a step, their per-call overhead is the
cost, and on a dense belief their temporaries. These kernels do the same arithmetic pair by pair:
the same margins, the same bisection of the shadow's edge, the same sequential conditioning
(a mode's misses one after another, in pair order). The normal distribution's tails come from
``math.erfc`` here and from scipy's ``ndtr``/``log_ndtr`` there, so the two paths are equal to
round-off, not bit for bit (``tests/test_kernels.py``).
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry import wrap_scalar
from ..jit import blocks_in_threads, njit
from ..models.visibility_kernel import _occluded

SQRT1_2 = 1.0 / math.sqrt(2.0)
LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


@njit
def _ndtr(x):
    if x > 8.3:  # 1 - Phi(x) < 2^-53: 1 to the last bit (erfc costs some 30 ns)
        return 1.0
    return 0.5 * math.erfc(-x * SQRT1_2)


@njit
def _log_ndtr(x):
    """log Phi(x): from erfc down to x = -20, below it the asymptotic series of the Mills
    ratio to four terms (the next, 945 / x^10, under 1e-10 there, on a log below -200)."""
    if x > 38.5:  # erfc underflows
        return 0.0
    if x > 0.0:  # log(1 - Phi(-x)): Phi(-x) is accurate where log(Phi(x)) would round it away
        return math.log1p(-0.5 * math.erfc(x * SQRT1_2))
    if x > -20.0:
        return math.log(0.5 * math.erfc(-x * SQRT1_2))
    u = 1.0 / (x * x)
    series = 1.0 - u * (1.0 - 3.0 * u * (1.0 - 5.0 * u * (1.0 - 7.0 * u)))
    return -0.5 * x * x - math.log(-x) - LOG_SQRT_2PI + math.log(series)


@njit
def _seen(px, py, nx, ny, offset, l, occ):
    lm_xy, tmin, tmax, n_bins, segs, occ_idx, end_eps, tol = occ
    return not _occluded(px + nx * offset, py + ny * offset, l, lm_xy, tmin, tmax, n_bins, segs, occ_idx,
                         end_eps, tol)


@njit
def _shadow_edge(px, py, l, shift, occ, iterations):
    """LandmarkSensor.shadow_edge for one pair: (side, dist)."""
    lm_xy = occ[0]
    dx, dy = lm_xy[l, 0] - px, lm_xy[l, 1] - py
    rr = max(math.hypot(dx, dy), 1e-9)
    nx, ny = -dy / rr, dx / rr
    here = _seen(px, py, nx, ny, 0.0, l, occ)
    side = int(_seen(px, py, nx, ny, shift, l, occ)) - int(_seen(px, py, nx, ny, -shift, l, occ))
    toward = -side if here else side
    lo, hi = 0.0, shift
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if _seen(px, py, nx, ny, toward * mid, l, occ) == here:
            lo = mid
        else:
            hi = mid
    return side, 0.5 * (lo + hi)


@njit(nogil=True)
def _margins(fm, fP, pf, pl, zhat, Sx, clear, shift, max_range, half_fov, e2, p_detect, no_edge, occ,
             m, kappa, other, pd, occ_normal):
    lm_xy = occ[0]
    for k in range(pf.shape[0]):
        f, l = pf[k], pl[k]
        m[k, 0] = max_range - zhat[k, 0]
        m[k, 1] = half_fov - abs(zhat[k, 1])
        m[k, 2] = no_edge
        v0, v1, v2 = Sx[k, 0, 0], Sx[k, 1, 1], 1.0
        occ_normal[k, 0] = 0.0
        occ_normal[k, 1] = 0.0
        linear = clear[k] == 0.25 or clear[k] == 0.75  # seen from one side point only
        if linear:
            q, dist = _shadow_edge(fm[f, 0], fm[f, 1], l, shift[k], occ, 5)
            dx, dy = lm_xy[l, 0] - fm[f, 0], lm_xy[l, 1] - fm[f, 1]
            r = max(math.hypot(dx, dy), 1e-9)
            gx, gy = -dy * (q / r), dx * (q / r)
            occ_normal[k, 0], occ_normal[k, 1] = gx, gy
            if q != 0:
                m[k, 2] = dist if clear[k] > 0.5 else -dist
            v2 = gx * (fP[f, 0, 0] * gx + fP[f, 0, 1] * gy) + gy * (fP[f, 1, 0] * gx + fP[f, 1, 1] * gy)
        kappa[k, 0] = m[k, 0] / math.sqrt(max(v0 + e2[0], 1e-24))
        kappa[k, 1] = m[k, 1] / math.sqrt(max(v1 + e2[1], 1e-24))
        kappa[k, 2] = m[k, 2] / math.sqrt(max(v2 + e2[2], 1e-24))
        other[k] = p_detect * (1.0 if linear else clear[k])
        pd[k] = other[k] * _ndtr(kappa[k, 0]) * _ndtr(kappa[k, 1]) * _ndtr(kappa[k, 2])


def margins(fm, fP, pf, pl, zhat, Sx, clear, shift, max_range: float, half_fov: float, e2, p_detect: float,
            no_edge: float, occ):
    """Per pair k (mode pf[k] of fm (N, 3) / fP (N, 3, 3), landmark pl[k]): the margins m (P, 3),
    kappa (P, 3), ``other`` (P,), pd (P,) and the occlusion edge's normal (P, 2) of
    :func:`m3p.belief.visibility.pose_margins`. ``occ``: the sensor's occlusion arrays
    (:meth:`m3p.models.sensor.LandmarkSensor.occlusion_arrays`)."""
    n = len(pf)
    m, kappa, occ_normal = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 2))
    other, pd = np.empty(n), np.empty(n)
    fm, fP = np.ascontiguousarray(fm), np.ascontiguousarray(fP)
    pf, pl = np.ascontiguousarray(pf, dtype=np.int64), np.ascontiguousarray(pl, dtype=np.int64)
    zhat, Sx = np.ascontiguousarray(zhat), np.ascontiguousarray(Sx)
    clear, shift = np.ascontiguousarray(clear, dtype=float), np.ascontiguousarray(shift, dtype=float)
    e2 = np.asarray(e2, dtype=float)

    def block(a, b):  # each pair's outputs its own rows: blocks write disjoint slices
        _margins(fm, fP, pf[a:b], pl[a:b], zhat[a:b], Sx[a:b], clear[a:b], shift[a:b], float(max_range),
                 float(half_fov), e2, float(p_detect), float(no_edge), occ, m[a:b], kappa[a:b], other[a:b],
                 pd[a:b], occ_normal[a:b])

    blocks_in_threads(block, n)
    return m, kappa, other, pd, occ_normal


@njit(nogil=True)
def _condition_all(fm, fP, fm0, pf, missed, pd, min_pd, kappa, m0, e2, other, H, side, occ_normal, log_miss):
    J, PJ, d = np.empty(3), np.empty(3), np.empty(3)
    for k in range(pf.shape[0]):
        if not (missed[k] and pd[k] > min_pd):
            continue
        f = pf[k]
        lim = 0  # the limiting edge: the smallest kappa (the first of equals, as argmin)
        for e in range(1, 3):
            if kappa[k, e] < kappa[k, lim]:
                lim = e
        if lim == 0:
            J[0], J[1], J[2] = -H[k, 0, 0], -H[k, 0, 1], -H[k, 0, 2]
        elif lim == 1:
            J[0], J[1], J[2] = -side[k] * H[k, 1, 0], -side[k] * H[k, 1, 1], -side[k] * H[k, 1, 2]
        else:
            J[0], J[1], J[2] = occ_normal[k, 0], occ_normal[k, 1], 0.0
        # c: every factor of pd but the limiting edge's; each is over pd > min_pd, no underflow
        c = max(other[k], 1e-300)
        for e in range(3):
            if e != lim:
                c *= _ndtr(kappa[k, e])
        log_c = math.log(c)
        log_miss[k] = _condition_one(fm, fP, fm0, f, J, m0[k, lim], e2[lim], log_c, PJ, d)


@njit
def _condition_one(fm, fP, fm0, f, J, m0, e2, log_c, PJ, d):
    """visibility._condition for mode f, in place; returns the miss's log normaliser."""
    d[0], d[1], d[2] = fm[f, 0] - fm0[f, 0], fm[f, 1] - fm0[f, 1], wrap_scalar(fm[f, 2] - fm0[f, 2])
    m = m0 + J[0] * d[0] + J[1] * d[1] + J[2] * d[2]
    for a in range(3):
        PJ[a] = fP[f, a, 0] * J[0] + fP[f, a, 1] * J[1] + fP[f, a, 2] * J[2]
    s = math.sqrt(max(J[0] * PJ[0] + J[1] * PJ[1] + J[2] * PJ[2] + e2, 1e-24))
    kappa = m / s
    log_out = _log_ndtr(-kappa)
    lam = math.exp(-0.5 * kappa * kappa - LOG_SQRT_2PI - log_out)
    log_z = math.log1p(-min(math.exp(log_c) * _ndtr(kappa), 1 - 1e-12))
    w1 = math.exp(log_c + log_out - log_z)
    shrink = w1 * lam * (lam - kappa) / (s * s)
    spread = w1 * (1.0 - w1) * (lam / s) * (lam / s)  # delta = -PJ lam / s
    for a in range(3):
        fm[f, a] += w1 * (-PJ[a] * (lam / s))
    fm[f, 2] = wrap_scalar(fm[f, 2])
    for a in range(3):
        for b in range(a, 3):
            v = fP[f, a, b] - shrink * PJ[a] * PJ[b] + spread * PJ[a] * PJ[b]
            fP[f, a, b] = v
            fP[f, b, a] = v
    return log_z


def condition_all(fm, fP, pf, missed, mg, log_miss, min_pd: float):
    """The compiled :func:`m3p.belief.visibility.condition_on_misses` (same arguments and
    results): each mode's misses conditioned one after another, in pair order."""
    fm0 = np.ascontiguousarray(fm)
    fm, fP, log_miss = fm0.copy(), np.ascontiguousarray(fP).copy(), np.array(log_miss, dtype=float)
    pf, missed = np.ascontiguousarray(pf, dtype=np.int64), np.ascontiguousarray(missed)
    pd, kappa, m0, other = (np.ascontiguousarray(a) for a in (mg.pd, mg.kappa, mg.m, mg.other))
    H, side, occ_normal = (np.ascontiguousarray(a) for a in (mg.H, mg.side, mg.occ_normal))
    e2 = np.asarray(mg.e2, dtype=float)

    def block(a, b):  # blocks of whole modes: a mode's misses stay in order, in one thread
        _condition_all(fm, fP, fm0, pf[a:b], missed[a:b], pd[a:b], float(min_pd), kappa[a:b], m0[a:b], e2,
                       other[a:b], H[a:b], side[a:b], occ_normal[a:b], log_miss[a:b])

    sorted_modes = len(pf) < 2 or bool(np.all(pf[1:] >= pf[:-1]))
    blocks_in_threads(block, len(pf), cut=lambda i: int(np.searchsorted(pf, pf[i]))) if sorted_modes else block(0, len(pf))
    return fm, fP, log_miss
