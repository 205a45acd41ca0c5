"""Each mode's update by a laser scan, compiled: one call per block of modes.

Mode f (of mixture ``mix[f]``, whose scan is ``ranges[mix[f]]``) is matched to its scan from its
mean by Gauss-Newton on the likelihood field (each return's distance to the nearest wall, read
from m3p.models.distance_field, its residual; the mode's prior its own Gaussian), the posterior
covariance the inverse of the final Hessian. Its weight gains the Laplace approximation of the
scan's evidence: the tempered log-likelihood at the match, less the prior's Mahalanobis term, plus
half the log ratio of the covariances' determinants. The log-likelihood of a return is AMCL's
likelihood field (a Gaussian of its distance to the nearest wall, mixed with a uniform share
z_rand), except where the beam reaches beyond the wall the matched pose expects (ray cast at the
match): it has seen through that wall, and is only a random return; a beam that returns nothing
where the pose expects a wall within range is a dropout. Those two, a return ``through`` short
of the range the pose expects and one farther than ``outlier`` from every wall (a wall where the
pose expects free space, or an unmapped thing, which every mode's items then hold alike) are the
scan's items against the mode: what tells two look-alike poses apart, not how well either fits;
the other returns are the ones it explains.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..geometry import wrap_scalar
from ..jit import njit
from ..models.distance_field import read_one
from ..models.raycast_kernel import _cast_one


class ScanConstants(NamedTuple):
    """The scalars the kernel reads (a namedtuple: numba reads its fields by name)."""

    hit_var: float  # m^2
    log_hit_norm: float  # log((1 - z_rand) / (sqrt(2 pi) hit_std))
    log_rand: float  # log(z_rand / range_max)
    log_drop: float  # log(p_dropout)
    outlier: float  # m
    through: float  # m
    turn: float  # rad: a short return must be short of the pose turned this much either way
    range_min: float
    range_max: float
    iterations: int


def match_block(a, b, means, covs, mix, ranges, angles, c, temper, field, edges, out_m, out_P, out_dlw, out_ll,
                out_items, out_explained):
    """Modes a..b-1 of the batch into the outputs (see the module's docstring)."""
    fd, fx0, fy0, fres, fcap = field
    ex0, ey0, ecell, enx, eny, estart, eidx, esegs = edges
    _match(a, b, means, covs, mix, ranges, angles, c, temper, fd, fx0, fy0, fres, fcap, ex0, ey0, ecell, enx, eny,
           estart, eidx, esegs, out_m, out_P, out_dlw, out_ll, out_items, out_explained)


@njit(nogil=True)
def _match(a, b, means, covs, mix, ranges, angles, c, temper, fd, fx0, fy0, fres, fcap, ex0, ey0, ecell, enx, eny,
           estart, eidx, esegs, out_m, out_P, out_dlw, out_ll, out_items, out_explained):
    H, g, x, Pinv, P, dx = np.empty((3, 3)), np.empty(3), np.empty(3), np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    ca, sa = np.cos(angles), np.sin(angles)  # each beam's direction in the robot's frame
    for f in range(a, b):
        s = mix[f]
        det_prior = _inverse3(covs[f], Pinv)
        x[:] = means[f]
        for _ in range(c.iterations):
            _normal_equations(x, means[f], Pinv, ranges[s], ca, sa, c, temper, fd, fx0, fy0, fres, fcap, H, g)
            _inverse3(H, P)
            for i in range(3):
                dx[i] = P[i, 0] * g[0] + P[i, 1] * g[1] + P[i, 2] * g[2]
            x[0] -= dx[0]
            x[1] -= dx[1]
            x[2] = wrap_scalar(x[2] - dx[2])
            if abs(dx[0]) + abs(dx[1]) < 1e-6 and abs(dx[2]) < 1e-6:
                break
        ll, items, explained = _final_pass(x, Pinv, ranges[s], angles, ca, sa, c, temper, fd, fx0, fy0, fres, fcap,
                                           ex0, ey0, ecell, enx, eny, estart, eidx, esegs, H)
        det_h = _inverse3(H, P)
        for i in range(3):
            for j in range(3):
                out_P[f, i, j] = 0.5 * (P[i, j] + P[j, i])
        out_m[f] = x
        d0, d1, d2 = x[0] - means[f, 0], x[1] - means[f, 1], wrap_scalar(x[2] - means[f, 2])
        maha = 0.0
        for i in range(3):
            di = d0 if i == 0 else (d1 if i == 1 else d2)
            for j in range(3):
                dj = d0 if j == 0 else (d1 if j == 1 else d2)
                maha += di * Pinv[i, j] * dj
        logdet = -math.log(max(det_h, 1e-300)) - math.log(max(det_prior, 1e-300))  # log |P_post| - log |P|
        out_dlw[f] = temper * ll - 0.5 * maha + 0.5 * logdet
        out_ll[f] = ll
        out_items[f] = items
        out_explained[f] = explained


@njit(nogil=True)
def _inverse3(A, out):
    """The inverse of the 3 x 3 matrix A into ``out`` (the adjugate over the determinant); returns
    the determinant of A."""
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c01 = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
    c02 = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
    det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
    inv = 1.0 / det
    out[0, 0], out[1, 0], out[2, 0] = c00 * inv, c01 * inv, c02 * inv
    out[0, 1] = (A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]) * inv
    out[1, 1] = (A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]) * inv
    out[2, 1] = (A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]) * inv
    out[0, 2] = (A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]) * inv
    out[1, 2] = (A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]) * inv
    out[2, 2] = (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]) * inv
    return det


@njit(nogil=True)
def _normal_equations(x, mu, Pinv, r, ca, sa, c, temper, fd, fx0, fy0, fres, fcap, H, g):
    """H = P^-1 + temper J^T J / hit_var and g = P^-1 (x - mu) + temper J^T d / hit_var at x,
    over the returns within ``outlier`` of a wall."""
    d0, d1, d2 = x[0] - mu[0], x[1] - mu[1], wrap_scalar(x[2] - mu[2])
    for i in range(3):
        g[i] = Pinv[i, 0] * d0 + Pinv[i, 1] * d1 + Pinv[i, 2] * d2
        for j in range(3):
            H[i, j] = Pinv[i, j]
    w = temper / c.hit_var
    ct, st = math.cos(x[2]), math.sin(x[2])
    for k in range(ca.shape[0]):
        rk = r[k]
        if not (rk >= c.range_min and rk <= c.range_max):
            continue
        cs, sn = ct * ca[k] - st * sa[k], st * ca[k] + ct * sa[k]  # the beam's direction in the map
        d, gx, gy = read_one(x[0] + rk * cs, x[1] + rk * sn, fd, fx0, fy0, fres, fcap)
        if d > c.outlier:
            continue
        J0, J1, J2 = gx, gy, rk * (gy * cs - gx * sn)
        g[0] += w * J0 * d
        g[1] += w * J1 * d
        g[2] += w * J2 * d
        _add_jtj(H, w, J0, J1, J2)
    H[1, 0], H[2, 0], H[2, 1] = H[0, 1], H[0, 2], H[1, 2]


@njit(nogil=True, inline="always")
def _add_jtj(H, w, J0, J1, J2):
    """H's upper triangle += w J^T J for one return's Jacobian (J0, J1, J2)."""
    H[0, 0] += w * J0 * J0
    H[0, 1] += w * J0 * J1
    H[0, 2] += w * J0 * J2
    H[1, 1] += w * J1 * J1
    H[1, 2] += w * J1 * J2
    H[2, 2] += w * J2 * J2


@njit(nogil=True)
def _final_pass(x, Pinv, r, angles, ca, sa, c, temper, fd, fx0, fy0, fres, fcap, ex0, ey0, ecell, enx, eny, estart,
                eidx, esegs, H):
    """At the match x, in one pass over the beams (each return's field read once): the Hessian
    H (as :func:`_normal_equations`) and the scan's log-likelihood, its items against the pose
    (a beam that sees through a wall the pose expects, returns nothing where it expects one,
    returns short of it or from farther than ``outlier`` from every wall) and the returns the
    pose explains."""
    for i in range(3):
        for j in range(3):
            H[i, j] = Pinv[i, j]
    w = temper / c.hit_var
    ct, st = math.cos(x[2]), math.sin(x[2])
    ll, items, explained = 0.0, 0.0, 0.0
    for k in range(angles.shape[0]):
        rk = r[k]
        expect = _cast_one(x[0], x[1], x[2] + angles[k], c.range_max, ex0, ey0, ecell, enx, eny, estart, eidx, esegs)
        if not (rk >= c.range_min and rk <= c.range_max):
            if expect < c.range_max - c.through:
                ll += c.log_drop
                items += 1.0
            continue
        cs, sn = ct * ca[k] - st * sa[k], st * ca[k] + ct * sa[k]
        d, gx, gy = read_one(x[0] + rk * cs, x[1] + rk * sn, fd, fx0, fy0, fres, fcap)
        if d <= c.outlier:
            _add_jtj(H, w, gx, gy, rk * (gy * cs - gx * sn))
        if rk > expect + c.through:
            ll += c.log_rand
            items += 1.0
            continue
        hit = c.log_hit_norm - 0.5 * d * d / c.hit_var
        m = max(hit, c.log_rand)
        ll += m + math.log(math.exp(hit - m) + math.exp(c.log_rand - m))
        short = False
        if rk < expect - c.through:
            short = rk < _turned(x, angles[k], expect, c, ex0, ey0, ecell, enx, eny, estart, eidx, esegs) - c.through
        if d > c.outlier or short:
            items += 1.0
        else:
            explained += 1.0
    H[1, 0], H[2, 0], H[2, 1] = H[0, 1], H[0, 2], H[1, 2]
    return ll, items, explained


@njit(nogil=True)
def _turned(x, angle, expect, c, ex0, ey0, ecell, enx, eny, estart, eidx, esegs):
    """The least range the beam at ``angle`` expects (``expect`` from the pose ``x``) from ``x``
    turned by -turn, 0 and +turn: a short return is an item only short of all three (a beam
    along a wall or past a corner's edge shortens by metres with a heading's error)."""
    a = _cast_one(x[0], x[1], x[2] + angle - c.turn, c.range_max, ex0, ey0, ecell, enx, eny, estart, eidx, esegs)
    b = _cast_one(x[0], x[1], x[2] + angle + c.turn, c.range_max, ex0, ey0, ecell, enx, eny, estart, eidx, esegs)
    return min(a, b, expect)


def constants(cfg, lidar) -> ScanConstants:
    """The kernel's scalars from a ScanConfig and the world's LidarConfig."""
    return ScanConstants(
        hit_var=cfg.hit_std ** 2,
        log_hit_norm=math.log((1.0 - cfg.z_rand) / (math.sqrt(2.0 * math.pi) * cfg.hit_std)),
        log_rand=math.log(cfg.z_rand / lidar.range_max), log_drop=math.log(cfg.p_dropout),
        outlier=float(cfg.outlier_dist), through=float(cfg.through_margin), turn=float(cfg.item_turn),
        range_min=float(lidar.range_min),
        range_max=float(lidar.range_max), iterations=int(cfg.iterations))
