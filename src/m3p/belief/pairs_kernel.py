"""The tracker's per-pair Gaussians and gate, compiled (building blocks of :mod:`m3p.belief.step_kernel`).

For every predicted (mode, landmark) pair: the observation Jacobian H, the noise R at the
predicted range, the pose share H P H^T of the innovation covariance S and, for each detection
of the same id, the Mahalanobis distance under S and whether the landmark explains it better
than a miss plus clutter do (the gate).
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry import wrap_scalar
from ..jit import njit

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


@njit(nogil=True)
def _gate(pb, lm_ids, zhat, S, pd, det_ids, det_z, log_clutter, d2, logdetS, gated):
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
            gated[k, d] = hit + (-0.5 * q - LOG_2PI - 0.5 * logdetS[k]) >= miss
