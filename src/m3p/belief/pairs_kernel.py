"""The tracker's per-pair Gaussians and gate, compiled.

For every predicted (mode, landmark) pair the tracker needs the observation Jacobian H, the
noise R at the predicted range, the pose share H P H^T of the innovation covariance S and, for
each detection of the same id, the Mahalanobis distance and whether it passes the gate. In
numpy those are some forty calls over (pairs, detections) arrays; here they are one loop over
the pairs, with the same arithmetic in the same order (the bearing's wrap, S's closed-form
determinant), so that the two paths are equal to round-off (``tests/test_kernels.py``).
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry import wrap_scalar
from ..jit import blocks_in_threads, njit

LOG_2PI = math.log(2.0 * math.pi)


@njit(nogil=True)
def _gaussians(fm, fP, pf, pl, zhat, lm_xy, noise, H, Rm, Sx):
    g_r, s_r, g_b, s_b = noise[0], noise[1], noise[2], noise[3]
    for k in range(pf.shape[0]):
        f, l = pf[k], pl[k]
        dx, dy = lm_xy[l, 0] - fm[f, 0], lm_xy[l, 1] - fm[f, 1]
        r2 = max(dx * dx + dy * dy, 1e-12)
        r = math.sqrt(r2)
        H[k, 0, 0], H[k, 0, 1], H[k, 0, 2] = -dx / r, -dy / r, 0.0
        H[k, 1, 0], H[k, 1, 1], H[k, 1, 2] = dy / r2, -dx / r2, -1.0
        sr, sb = g_r * zhat[k, 0] + s_r, g_b * zhat[k, 0] + s_b
        Rm[k, 0, 0], Rm[k, 0, 1], Rm[k, 1, 0], Rm[k, 1, 1] = sr * sr, 0.0, 0.0, sb * sb
        for a in range(2):
            for b in range(a, 2):
                s = 0.0
                for i in range(3):
                    t = fP[f, i, 0] * H[k, b, 0] + fP[f, i, 1] * H[k, b, 1] + fP[f, i, 2] * H[k, b, 2]
                    s += H[k, a, i] * t
                Sx[k, a, b] = s
        Sx[k, 1, 0] = Sx[k, 0, 1]


def gaussians(fm, fP, pf, pl, zhat, lm_xy, noise):
    """Per pair k (mode pf[k] of fm (N, 3) / fP (N, 3, 3), landmark pl[k] at lm_xy, predicted
    observation zhat[k]): H (P, 2, 3), R (P, 2, 2) and H P H^T (P, 2, 2). ``noise``: the
    sensor's (range growth, range std, bearing growth, bearing std)."""
    n = len(pf)
    H, Rm, Sx = np.empty((n, 2, 3)), np.empty((n, 2, 2)), np.empty((n, 2, 2))
    fm, fP = np.ascontiguousarray(fm), np.ascontiguousarray(fP)
    pf, pl = np.ascontiguousarray(pf, dtype=np.int64), np.ascontiguousarray(pl, dtype=np.int64)
    zhat, noise = np.ascontiguousarray(zhat), np.asarray(noise, dtype=float)

    def block(a, b):
        _gaussians(fm, fP, pf[a:b], pl[a:b], zhat[a:b], lm_xy, noise, H[a:b], Rm[a:b], Sx[a:b])

    blocks_in_threads(block, n)
    return H, Rm, Sx


@njit(nogil=True)
def _gate(pb, lm_ids, zhat, S, pd, det_ids, det_z, log_clutter, chi2_gate, d2, logdetS, gated):
    for k in range(pb.shape[0]):
        b = pb[k]
        sa, sb, sc = S[k, 0, 0], S[k, 0, 1], S[k, 1, 1]
        det = sa * sc - sb * sb
        logdetS[k] = math.log(det)
        pdc = min(pd[k], 1 - 1e-12)
        hit = math.log(max(pdc, 1e-300))
        miss = math.log1p(-pdc) + log_clutter
        for d in range(det_ids.shape[1]):
            gated[k, d] = False
            d2[k, d] = np.inf
            if det_ids[b, d] != lm_ids[k] or det_ids[b, d] < 0:
                continue
            n0 = det_z[b, d, 0] - zhat[k, 0]
            n1 = wrap_scalar(det_z[b, d, 1] - zhat[k, 1])
            q = (sc * n0 * n0 - 2.0 * sb * n0 * n1 + sa * n1 * n1) / det
            d2[k, d] = q
            if chi2_gate > 0.0:
                gated[k, d] = q <= chi2_gate
            else:
                gated[k, d] = hit + (-0.5 * q - LOG_2PI - 0.5 * logdetS[k]) >= miss


def gate(pb, lm_ids, zhat, S, pd, det_ids, det_z, log_clutter: float, chi2_gate: float = 0.0):
    """Per pair k of mixture pb[k] and each of that mixture's detections d (det_ids (B, D), -1
    padding; det_z (B, D, 2)): d2 (P, D), the Mahalanobis distance under S (inf where the ids
    differ), log det S (P,), and gated (P, D): the same id and, with ``chi2_gate`` 0, the
    landmark explains the detection better than a miss plus clutter do; else d2 within it."""
    n, D = len(pb), det_ids.shape[1]
    d2, logdetS, gated = np.empty((n, D)), np.empty(n), np.empty((n, D), dtype=np.bool_)
    pb, lm_ids = np.ascontiguousarray(pb, dtype=np.int64), np.ascontiguousarray(lm_ids, dtype=np.int64)
    zhat, S, pd = np.ascontiguousarray(zhat), np.ascontiguousarray(S), np.ascontiguousarray(pd)
    det_ids, det_z = np.ascontiguousarray(det_ids, dtype=np.int64), np.ascontiguousarray(det_z, dtype=float)

    def block(a, b):
        _gate(pb[a:b], lm_ids[a:b], zhat[a:b], S[a:b], pd[a:b], det_ids, det_z, float(log_clutter),
              float(chi2_gate), d2[a:b], logdetS[a:b], gated[a:b])

    blocks_in_threads(block, n)
    return d2, logdetS, gated
