"""Whether a mode sees a landmark: edge margins in its pose, and conditioning on what it saw.

A landmark is in view when three margins are positive: ``rmax - r`` (range), ``half_fov -
|bearing|`` (field of view) and, near an occluding wall end, the sideways distance from the
edge of the wall's shadow. Visibility is decided by the true geometry, not by the noisy
measurement, so what is uncertain about a margin is the mode's pose: linearised about the
predicted mean, margin ``g ~ N(m, J P J^T)``, and each edge may be soft by its own ``e``
(in view with probability ``Phi(g / e)``). Then P(in view of that edge) = ``Phi(kappa)``,
``kappa = m / sqrt(J P J^T + e^2)``, and the detection probability is ``pd = p_detect x the
product over edges``. The occlusion edge is located by the sensor's sideways test (the pose
and two points ``shift`` to either side) and located between them by bisection.

**Negative information as a state update** (``TrackerConfig.miss_charge = "conditioned"``).
A mode that predicts a landmark near an edge and does not see it has learnt something about
its pose: it is probably on the side of the edge from which the landmark is out of view.
Charging ``log(1 - pd)`` and leaving the mode where it was, the next scan from the same view
charges the same miss again: twenty still scans of an empty wall prune a mode 2 cm from the
truth (maze seed 22). A miss has likelihood ``1 - pd``, a mixture of "in view but not
detected" (weight ``1 - c``, the mode unchanged) and "out of view" (weight
``c Phi(-kappa)``: the mode's Gaussian times the probit ``Phi(-g / e)``, whose moments are
closed-form), ``c`` the product of every factor but the limiting edge's. The mode becomes
that mixture's moment-matched Gaussian and is charged its normaliser. So the first miss moves
the mode away from the edge and narrows it across the edge; a repeated miss from the same
view finds a smaller ``pd`` and costs almost nothing; a landmark the mode is sure to see
(``kappa`` large) cannot move it, and each miss of it is charged nearly in full: independent
evidence, scan after scan. A detection does not condition the mode (its own measurement
update moves the mode to the observation; conditioning it again on "in view" at every scan of
a static view double-counts the constraint and drifts the mode inwards: on maze seed 0 with the random
planner the true mode's mean NEES rose from 3.3 to 4.5, against 3 for a consistent filter).

Of the edges the one that limits visibility most (the smallest ``kappa``) is conditioned on.
Several pairs of one mode in one scan are applied one after another, each linearised at the
mode's updated mean.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import log_ndtr, ndtr

from .. import libm
from ..geometry import wrap_angle
from . import margins_kernel

# a miss less likely than this to have been a detection does not move the mode (it costs under
# 0.02 nats and would move it by a small part of its std)
MIN_PD = 0.02
LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)  # the C library's log, as m3p.libm's
NO_EDGE = 1e6  # the margin of an edge that cannot limit a pair (no linear occlusion edge)


@dataclass
class Margins:
    """Per predicted pair and edge (range, field of view, occlusion): kappa (P, 3) and the
    margin m (P, 3) at the predicted mean; each edge's softness e2 (3,); ``other`` (P,):
    p_detect times any occlusion factor that is not a linear edge; pd (P,), the detection
    probability. The margins' gradients in the pose are built on demand (:meth:`gradient`)
    from the observation Jacobian H (P, 2, 3), the side of the field of view and the occlusion
    edge's normal (P, 2), zero where there is none."""

    kappa: np.ndarray
    m: np.ndarray
    e2: np.ndarray
    other: np.ndarray
    pd: np.ndarray
    H: np.ndarray
    side: np.ndarray
    occ_normal: np.ndarray

    def gradient(self, idx, edge):
        """(n, 3) gradient of edge ``edge[k]``'s margin for pair ``idx[k]``."""
        J = np.zeros((len(idx), 3))
        r, b, o = edge == 0, edge == 1, edge == 2
        J[r] = -self.H[idx[r], 0]
        J[b] = -self.side[idx[b], None] * self.H[idx[b], 1]
        J[o, :2] = self.occ_normal[idx[o]]
        return J


def pose_margins(sensor, fm, fP, pf, lm_idx, zhat, H, Sx, clear, shift_pair, p_detect, edge_range,
                 edge_bearing, kernel: bool = False):
    """The margins of every predicted pair: its mode pf (P,) of fm (N, 3) / fP (N, 3, 3), the
    pose share of its predicted observation's covariance Sx = H P H^T, and the sensor's
    ``clear`` and sideways ``shift``. ``kernel``: compiled (:mod:`m3p.belief.margins_kernel`)."""
    sc = sensor.cfg
    e2 = np.array([edge_range ** 2, edge_bearing ** 2, 0.0])
    side = np.where(zhat[:, 1] >= 0.0, 1.0, -1.0)
    if kernel:
        m, kappa, other, pd, occ_normal = margins_kernel.margins(
            fm, fP, pf, lm_idx, zhat, Sx, clear, shift_pair, sc.max_range, sc.half_fov, e2, p_detect, NO_EDGE,
            sensor.occlusion_arrays())
        return Margins(kappa, m, e2, other, pd, H, side, occ_normal)
    fm_pair, fP_pair = fm[pf], fP[pf]
    n = len(zhat)
    m = np.full((n, 3), NO_EDGE)
    var = np.ones((n, 3))
    m[:, 0] = sc.max_range - zhat[:, 0]
    m[:, 1] = sc.half_fov - np.abs(zhat[:, 1])
    var[:, 0] = Sx[:, 0, 0]  # the range margin's gradient is -H_r, the bearing's -+H_b
    var[:, 1] = Sx[:, 1, 1]
    occ_normal = np.zeros((n, 2))
    linear = (clear == 0.25) | (clear == 0.75)  # seen from one side point only: an edge between
    edge = np.flatnonzero(linear)
    if len(edge):
        q, dist = sensor.shadow_edge(fm_pair[edge], lm_idx[edge], shift_pair[edge])
        d = sensor.lm_xy[lm_idx[edge]] - fm_pair[edge, :2]
        r = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
        g = np.stack([-d[:, 1], d[:, 0]], axis=-1) * (q / r)[:, None]  # side times the unit normal
        occ_normal[edge] = g
        m[edge, 2] = np.where(q == 0, NO_EDGE, np.where(clear[edge] > 0.5, dist, -dist))
        var[edge, 2] = np.einsum("na,nab,nb->n", g, fP_pair[edge, :2, :2], g)
    other = float(p_detect) * np.where(linear, 1.0, clear)
    kappa = m / np.sqrt(np.maximum(var + e2, 1e-24))
    return Margins(kappa, m, e2, other, other * ndtr(kappa).prod(axis=1), H, side, occ_normal)


def condition_on_misses(fm, fP, pf, missed, mg: Margins, log_miss, kernel: bool = False):
    """Condition every mode on the landmarks it predicted and did not see, at each miss's
    limiting edge. fm (N, 3), fP (N, 3, 3): flat predicted modes; pf (P,) the flat mode of each
    predicted pair, ``missed`` (P,) bool. Returns new (fm, fP) and ``log_miss`` (P,), the
    pairs' log(1 - pd), with each conditioned miss's replaced by its sequential normaliser.
    ``kernel``: compiled (:mod:`m3p.belief.margins_kernel`), the same to round-off."""
    if kernel:
        return margins_kernel.condition_all(fm, fP, pf, missed, mg, log_miss, MIN_PD)
    sel = np.flatnonzero(missed & (mg.pd > MIN_PD))
    if len(sel) == 0:
        return fm, fP, log_miss
    sel = sel[np.argsort(pf[sel], kind="stable")]
    lm = np.argmin(mg.kappa[sel], axis=1)
    J, m0, e2 = mg.gradient(sel, lm), mg.m[sel, lm], mg.e2[lm]
    k_all = mg.kappa[sel]  # c: every factor of pd but the limiting edge's
    log_c = (libm.log(np.maximum(mg.other[sel], 1e-300)) + log_ndtr(k_all).sum(axis=1)
             - log_ndtr(k_all[np.arange(len(sel)), lm]))
    f = pf[sel]
    _, start, counts = np.unique(f, return_index=True, return_counts=True)
    rank = np.arange(len(f)) - np.repeat(start, counts)
    by_rank = np.argsort(rank, kind="stable")
    bounds = np.searchsorted(rank[by_rank], np.arange(int(rank.max()) + 2))
    fm0 = fm
    fm, fP, log_miss = fm.copy(), fP.copy(), log_miss.copy()
    for r in range(len(bounds) - 1):
        k = by_rank[bounds[r]:bounds[r + 1]]  # one miss per mode this round
        g = f[k]
        fm[g], fP[g], log_miss[sel[k]] = _condition(fm[g], fP[g], fm0[g], J[k], m0[k], e2[k], log_c[k])
    return fm, fP, log_miss


def _condition(mu, P, mu0, J, m0, e2, log_c):
    """One miss per mode: the moment-matched Gaussian of (1 - c) N(mu, P) + c Phi(-kappa) N_out,
    N_out the Gaussian times Phi(-g / e), and the log normaliser log(1 - c Phi(kappa))."""
    d = mu - mu0
    d[:, 2] = wrap_angle(d[:, 2])
    m = m0 + np.einsum("na,na->n", J, d)  # the margin at the updated mean (g is linearised)
    PJ = np.einsum("nab,nb->na", P, J)
    s = np.sqrt(np.maximum(np.einsum("na,na->n", J, PJ) + e2, 1e-24))
    kappa = m / s
    log_out = log_ndtr(-kappa)  # log P(out of view)
    lam = libm.exp(-0.5 * kappa * kappa - LOG_SQRT_2PI - log_out)  # phi(kappa) / Phi(-kappa)
    log_z = libm.log1p(-np.minimum(libm.exp(log_c) * ndtr(kappa), 1 - 1e-12))
    w1 = libm.exp(log_c + log_out - log_z)  # the "out of view" share of the mixture
    delta = -PJ * (lam / s)[:, None]  # the mean of N_out minus mu
    shrink = (w1 * lam * (lam - kappa) / (s * s))[:, None, None]
    mu_new = mu + w1[:, None] * delta
    mu_new[:, 2] = wrap_angle(mu_new[:, 2])
    P_new = (P - shrink * PJ[:, :, None] * PJ[:, None, :]
             + (w1 * (1.0 - w1))[:, None, None] * delta[:, :, None] * delta[:, None, :])
    return mu_new, 0.5 * (P_new + np.swapaxes(P_new, 1, 2)), log_z
