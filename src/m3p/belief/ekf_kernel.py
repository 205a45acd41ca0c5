"""The tracker's measurement update, compiled (a building block of :mod:`m3p.belief.step_kernel`):
each mode's iterated EKF over its matched pairs stacked into one measurement, relinearised
``iekf_iterations`` times about the new estimate, with the Joseph form P = (I - K H) P (I -
K H)^T + K R K^T (it keeps P symmetric PD where the short form loses it to round-off) and its
systems solved by Cholesky (S = H P H^T + R is positive definite).
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry import wrap_scalar
from ..jit import njit


@njit
def _iekf(fm, fP, modes, start, lxy, z, r_var, iterations):
    kmax = 0
    for g in range(modes.shape[0]):
        kmax = max(kmax, start[g + 1] - start[g])
    n2 = 2 * kmax
    H = np.zeros((n2, 3))
    r = np.zeros(n2)
    S = np.zeros((n2, n2))
    HP = np.zeros((n2, 3))
    K = np.zeros((3, n2))
    x0, x, dx = np.empty(3), np.empty(3), np.empty(3)
    P, A, AP, out = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    for g in range(modes.shape[0]):
        m, a0 = modes[g], start[g]
        k2 = 2 * (start[g + 1] - a0)
        for c in range(3):
            x0[c] = fm[m, c]
            x[c] = fm[m, c]
            for d in range(3):
                P[c, d] = fP[m, c, d]
        for _ in range(iterations):
            dx[0], dx[1], dx[2] = x0[0] - x[0], x0[1] - x[1], wrap_scalar(x0[2] - x[2])
            _linearise(x, dx, lxy, z, a0, k2, H, r)
            _gain(P, H, r_var, a0, k2, HP, S, K)
            for c in range(3):
                s = 0.0
                for q in range(k2):
                    s += K[c, q] * r[q]
                x[c] = x0[c] + s
            x[2] = wrap_scalar(x[2])
        _joseph(P, H, K, r_var, a0, k2, A, AP, out)
        for c in range(3):
            for d in range(3):
                fP[m, c, d] = 0.5 * (out[c, d] + out[d, c])
        for c in range(3):
            fm[m, c] = x[c]


@njit(inline="always")
def _linearise(x, dx, lxy, z, a0, k2, H, r):
    """H (k2, 3) of h at x, and r = z - h(x) - H (x0 - x) (bearings wrapped)."""
    for q in range(k2 // 2):
        ex, ey = lxy[a0 + q, 0] - x[0], lxy[a0 + q, 1] - x[1]
        r2 = max(ex * ex + ey * ey, 1e-12)
        rr = math.sqrt(r2)
        i, j = 2 * q, 2 * q + 1
        H[i, 0], H[i, 1], H[i, 2] = -ex / rr, -ey / rr, 0.0
        H[j, 0], H[j, 1], H[j, 2] = ey / r2, -ex / r2, -1.0
        nu_r = z[a0 + q, 0] - math.hypot(ex, ey)
        nu_b = wrap_scalar(z[a0 + q, 1] - wrap_scalar(math.atan2(ey, ex) - x[2]))
        r[i] = nu_r - (H[i, 0] * dx[0] + H[i, 1] * dx[1] + H[i, 2] * dx[2])
        r[j] = nu_b - (H[j, 0] * dx[0] + H[j, 1] * dx[1] + H[j, 2] * dx[2])


@njit(inline="always")
def _gain(P, H, r_var, a0, k2, HP, S, K):
    """K = P H^T S^-1 with S = H P H^T + R, by Cholesky: S = L L^T, then K^T = S^-1 (H P)."""
    for q in range(k2):
        for c in range(3):
            HP[q, c] = H[q, 0] * P[0, c] + H[q, 1] * P[1, c] + H[q, 2] * P[2, c]
    for q in range(k2):
        for s in range(q + 1):
            S[q, s] = HP[q, 0] * H[s, 0] + HP[q, 1] * H[s, 1] + HP[q, 2] * H[s, 2]
        S[q, q] += r_var[a0 + q // 2, q % 2]
    for q in range(k2):  # L in the lower triangle of S
        for s in range(q + 1):
            v = S[q, s]
            for t in range(s):
                v -= S[q, t] * S[s, t]
            S[q, s] = math.sqrt(v) if q == s else v / S[s, s]
    for c in range(3):  # solve L L^T k = (H P)[:, c]
        for q in range(k2):
            v = HP[q, c]
            for t in range(q):
                v -= S[q, t] * K[c, t]
            K[c, q] = v / S[q, q]
        for q in range(k2 - 1, -1, -1):
            v = K[c, q]
            for t in range(q + 1, k2):
                v -= S[t, q] * K[c, t]
            K[c, q] = v / S[q, q]


@njit(inline="always")
def _joseph(P, H, K, r_var, a0, k2, A, AP, out):
    """out = (I - K H) P (I - K H)^T + K R K^T (A and AP: scratch)."""
    for c in range(3):
        for d in range(3):
            s = 0.0
            for q in range(k2):
                s += K[c, q] * H[q, d]
            A[c, d] = (1.0 if c == d else 0.0) - s
    for c in range(3):
        for d in range(3):
            AP[c, d] = A[c, 0] * P[0, d] + A[c, 1] * P[1, d] + A[c, 2] * P[2, d]
    for c in range(3):
        for d in range(3):
            s = AP[c, 0] * A[d, 0] + AP[c, 1] * A[d, 1] + AP[c, 2] * A[d, 2]
            for q in range(k2):
                s += K[c, q] * r_var[a0 + q // 2, q % 2] * K[d, q]
            out[c, d] = s
