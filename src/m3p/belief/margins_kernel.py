"""The pose margins of the tracker's predicted pairs and the conditioning on misses, compiled
(the building blocks of :mod:`m3p.belief.step_kernel`; the model is :mod:`m3p.belief.visibility`'s).

Per pair: the range, field-of-view and occlusion margins at the predicted mean, their std in
the pose, the detection probability, the bisection of the occluder's shadow edge; per mode, its
misses conditioned one after another, in pair order. The normal distribution's tails come from
``math.erfc``.
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry import wrap_scalar
from ..jit import njit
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
    """Where the edge of an occluder's shadow lies for a pair seen from the pose and one point
    shifted sideways by ``shift``, or from one shifted point only: (side, dist), the landmark
    in sight from the pose moved by ``d`` along the left normal of the line of sight where
    ``side * d`` exceeds ``-dist`` if it is in sight from the pose itself, or ``dist`` if not;
    ``dist`` in (0, shift) by bisection. side 0: no such edge."""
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
