"""The tracker's scan step, compiled: one call per block of modes.

Prediction, the soft visibility of every (mode, landmark) pair, the pairs' Gaussians, the pose
margins, the gate, the association (the optimal assignment where one id is in view twice), the
conditioning on misses, the charges of the detections and the iterated EKF, for every mode of
B independent mixtures; a large batch's modes in contiguous blocks on the cores (each mode's
step is its own), then the weights normalised over whole mixtures. The executor (B = 1) and
the planner's rollouts call it alike. Its independent check is the plain numpy reference in
``tests/reference.py`` (``tests/test_kernels.py``, to round-off).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .. import libm
from ..jit import blocks_in_threads, njit
from ..models.motion import _predict_kernel
from ..models.visibility_kernel import _visible_pairs
from ..geometry import wrap_scalar
from .ekf_kernel import _iekf
from .margins_kernel import _condition_all, _margins
from .misses import MissLedger
from .pairs_kernel import _gate, _gaussians
from .visibility import MIN_PD, NO_EDGE

BIG_COST = 1e9  # the assignment's cost of a pair outside the gate (never kept)


class Constants(NamedTuple):
    """The scalars the fused step reads (a namedtuple: numba reads its fields by name)."""

    v_std: float  # the motion model's noise (UnicycleModel.predict's arguments)
    v_growth: float
    w_std: float
    w_growth: float
    edge_bearing: float  # TrackerConfig's soft edges
    heading_cap: float  # rad: the widened field of view's cap
    edge_occlusion: float
    shift_cap: float  # m: the soft occlusion edge's cap
    rmax: float  # the predicted view's range: max_range plus the margins
    half_fov: float
    max_range: float
    p_detect: float
    no_edge: float
    log_clutter: float
    min_pd: float
    sure_miss_pd: float
    log_p_detect: float
    log_delta_w: float
    log_2pi: float
    cos_incidence: float  # the sensor's facing test, occlusion tolerance and PVS grid
    tol: float
    x0: float
    y0: float
    pvs_cell: float
    pvs_shift: float
    use_pvs: int
    nx: int
    ny: int
    n_bins: int
    n_lm: int
    L: int  # landmarks of the accounts' keys (mode * L + landmark)
    iterations: int
    paper: int  # TrackerConfig.weight_model "paper": Eq. 4-5 and Alg. 3's gamma
    kappa: float


def constants(tracker, range_reach: float, heading_cap: float, shift_cap: float, log_2pi: float) -> tuple:
    """What the fused step reads of a tracker, its models and its world, gathered once:
    (Constants, e2, noise, landmark ids, the map's ids, the geometry, the occlusion arrays).
    The scalars after ``tracker`` are the tracker module's (it imports this one)."""
    cfg, s, m = tracker.cfg, tracker.sensor, tracker.motion
    sc, mc = s.cfg, m.cfg
    rmax = sc.max_range + (cfg.edge_range + range_reach)  # as the sensor adds its margin
    pvs = s._pvs is not None
    nx, ny = s._pvs_shape if pvs else (0, 0)
    b = s.world.bounds
    f = [mc.speed_std, mc.speed_std_growth, mc.turn_rate_std, mc.turn_rate_std_growth, cfg.edge_bearing,
         heading_cap, cfg.edge_occlusion, shift_cap, rmax, sc.half_fov, sc.max_range, cfg.p_detect, NO_EDGE,
         tracker.log_clutter, MIN_PD, cfg.sure_miss_pd, libm.log(cfg.p_detect), libm.log(cfg.delta_w), log_2pi,
         s._cos_incidence, s._tol, b[0], b[1], s.PVS_CELL, s.PVS_SHIFT]
    i = [pvs and not rmax > s._reach, nx, ny, s.N_BINS, len(s.lm_xy), tracker.n_landmarks,
         max(1, cfg.iekf_iterations), cfg.weight_model == "paper"]
    c = Constants(*(float(v) for v in f), *(int(v) for v in i), float(cfg.kappa))
    e2 = np.array([cfg.edge_range ** 2, cfg.edge_bearing ** 2, 0.0])
    noise = np.array([sc.range_std_growth, sc.range_std, sc.bearing_std_growth, sc.bearing_std], dtype=float)
    occ = s.occlusion_arrays()
    geo = (s.lm_xy, s._facing, s._normal, s._pvs_or_empty, occ[1], occ[2], s._segs, s._occ_idx)
    return c, e2, noise, np.ascontiguousarray(s.lm_ids, dtype=np.int64), tracker.map_ids.astype(np.int64), geo, occ


def step(consts, means, covs, log_w, beta, alive, u, det_ids, det_z, temper: float, dt: float, misses,
         finish: bool):
    """:meth:`MultiHypothesisTracker.step_batch`: (means, covs, log_w, beta, alive, aux). A
    large batch's modes are split into contiguous blocks run on the cores (each mode's step is
    its own; the weights are normalised over whole mixtures after), the same numbers."""
    c, e2, noise, lm_ids, map_ids, geo, occ = consts
    led = misses or MissLedger.empty()
    B, M = log_w.shape
    F = B * M
    fm0 = np.ascontiguousarray(means, dtype=float).reshape(F, 3)
    fP0 = np.ascontiguousarray(covs, dtype=float).reshape(F, 3, 3)
    alive = np.ascontiguousarray(alive, dtype=np.bool_)
    u, det_ids = np.ascontiguousarray(u, dtype=float), np.ascontiguousarray(det_ids, dtype=np.int64)
    det_z = np.ascontiguousarray(det_z, dtype=float)
    cm, cP, ll, unexplained = np.empty((F, 3)), np.empty((F, 3, 3)), np.empty(F), np.empty(F)
    n_pred, n_match = np.empty(F, dtype=np.int64), np.empty(F, dtype=np.int64)

    def block(a, b):
        return _block(a, b, M, fm0, fP0, alive.reshape(F), u, det_ids, det_z, float(dt), c, e2, noise, lm_ids,
                      map_ids, geo, occ, led.keys, led.pd, cm, cP, ll, n_pred, n_match, unexplained)

    parts = blocks_in_threads(block, F)
    keys, v = (np.concatenate([p[k] for p in parts]) for k in (0, 1)) if len(parts) > 1 else parts[0]
    lw, bt, al, max_ll, inconsistent, keys, v = _finish(
        np.ascontiguousarray(log_w, dtype=float), np.ascontiguousarray(beta, dtype=float), alive, ll, n_pred,
        n_match, det_ids, map_ids, float(temper), float(dt), bool(finish), c, keys, v)
    aux = {"n_pred": n_pred.reshape(B, M), "n_match": n_match.reshape(B, M), "inconsistent": inconsistent,
           "max_loglik": max_ll, "unexplained": unexplained.reshape(B, M),
           "misses": MissLedger(keys, v, np.zeros((len(keys), 0)))}
    return cm.reshape(B, M, 3), cP.reshape(B, M, 3, 3), lw, bt, al, aux


@njit(nogil=True)
def _block(a, b, M, fm0, fP0, alive, u, det_ids, det_z, dt, c, e2, noise, lm_ids, map_ids, geo, occ, led_keys,
           led_pd, cm, cP, ll, n_pred, n_match, unexplained):
    """The flat modes a:b (of mixtures of M): their step written into rows a:b of cm, cP, ll,
    n_pred, n_match and unexplained. Returns (the accounts' keys, their v), the keys in pair
    order."""
    fm, fP, pf, pl, zhat, clear, H, Rm, mg, d2, logdetS, gated = _pairs(fm0[a:b], fP0[a:b], alive[a:b], u, det_ids,
                                                                        det_z, dt, a, M, c, e2, noise, lm_ids, geo,
                                                                        occ)
    k_idx, d_idx = _assign(pf, gated, d2)
    n = b - a
    bm, bP, b_ll, b_un = fm.copy(), fP.copy(), np.empty(n), np.empty(n)
    b_pred, b_match = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    keys, v_min = _evidence(a, M, bm, bP, fm, fP, pf, pl, zhat, clear, H, Rm, mg, d2, logdetS, k_idx, d_idx, det_ids,
                            det_z, map_ids, c, e2, geo, led_keys, led_pd, b_ll, b_pred, b_match, b_un)
    cm[a:b] = bm
    cP[a:b] = bP
    ll[a:b] = b_ll
    n_pred[a:b] = b_pred
    n_match[a:b] = b_match
    unexplained[a:b] = b_un
    return keys, v_min


@njit
def _finish(log_w, beta, alive, ll, n_pred, n_match, det_ids, map_ids, temper, dt, finish, c, keys, v_min):
    """Alg. 3's divergence times, the weights (normalised and pruned with ``finish``) and the
    accounts sorted by key."""
    B, M = log_w.shape
    n_det = _detections(det_ids, map_ids)[0]
    beta_o, lw, max_ll, inconsistent = _weights(log_w, beta, alive, ll.reshape(B, M), n_pred.reshape(B, M),
                                                n_match.reshape(B, M), n_det, temper, dt, c.paper, c.kappa)
    alive_o = alive.copy()
    if finish:
        lw, alive_o = _normalise_and_prune(lw, alive, c.log_delta_w)
    order = np.argsort(keys, kind="mergesort")
    return lw, beta_o, alive_o, max_ll, inconsistent, keys[order], v_min[order]


@njit
def _pairs(means, covs, alive, u, det_ids, det_z, dt, a, M, c, e2, noise, lm_ids, geo, occ):
    """The predicted modes (flat modes a, a + 1, ... of mixtures of M) and their (mode,
    landmark) pairs in view, by the block's mode index: the Gaussians, the pose margins and
    the gate against the scan's detections."""
    fm, fP = _predict(means, covs, u, dt, a, M, c)
    flat = np.flatnonzero(alive)
    fov, shift = _soft_edges(fP, flat, c)
    pi, pl, zhat, clear = _visible(fm[flat], fov, shift, c, geo)
    pf = flat[pi]
    n = pf.shape[0]
    H, Rm, Sx = np.empty((n, 2, 3)), np.empty((n, 2, 2)), np.empty((n, 2, 2))
    _gaussians(fm, fP, pf, pl, zhat, geo[0], noise, H, Rm, Sx)
    mg = _pose_margins(fm, fP, pf, pl, zhat, Sx, clear, shift[pi], c, e2, occ)
    D = det_ids.shape[1]
    d2, logdetS, gated = np.empty((n, D)), np.empty(n), np.empty((n, D), dtype=np.bool_)
    _gate((pf + a) // M, lm_ids[pl], zhat, Sx + Rm, mg[3], det_ids, det_z, c.log_clutter, d2, logdetS, gated)
    return fm, fP, pf, pl, zhat, clear, H, Rm, mg, d2, logdetS, gated


@njit
def _evidence(a, M, cm, cP, fm, fP, pf, pl, zhat, clear, H, Rm, mg, d2, logdetS, k_idx, d_idx, det_ids, det_z,
              map_ids, c, e2, geo, led_keys, led_pd, ll, n_pred, n_match, unexplained):
    """The modes cm, cP (the predicted fm, fP) conditioned on what they missed and updated by
    what they matched; each mode's log-likelihood of the scan, its counts (into ll, n_pred,
    n_match, unexplained) and the accounts of its sightings."""
    n = pf.shape[0]
    pd = mg[3]
    matched = np.zeros(n, dtype=np.bool_)
    matched[k_idx] = True
    if c.paper:
        keys, v_min = np.zeros(0, dtype=np.int64), np.zeros(0)
        ll_pair = _paper_pairs(pf + a, zhat, Rm, det_z, k_idx, d_idx, M)
    else:
        log_miss = np.empty(n)
        for k in range(n):
            log_miss[k] = math.log1p(-min(pd[k], 1 - 1e-12))
        _condition_all(cm, cP, fm, pf, ~matched, pd, c.min_pd, mg[1], mg[0], e2, mg[2], H, mg[5], mg[4], log_miss)
        keys, v_min, ll_pair = _charge(pf + a, pl, pd, d2, logdetS, k_idx, d_idx, matched, log_miss, c, led_keys,
                                       led_pd)
    _per_mode(pf, zhat, clear, pd, ll_pair, k_idx, matched, c, ll, n_pred, n_match, unexplained)
    n_det, n_in_map = _detections(det_ids, map_ids)
    for f in range(ll.shape[0]):
        if not c.paper:  # the detections no landmark explains are clutter
            ll[f] += float(n_det[(f + a) // M] - n_match[f]) * c.log_clutter
        unexplained[f] += float(max(n_in_map[(f + a) // M] - n_match[f], 0))
    if k_idx.shape[0]:
        _update(cm, cP, pf, pl, (pf + a) // M, Rm, det_z, k_idx, d_idx, geo[0], c.iterations)
    return keys, v_min


@njit
def _paper_pairs(pf, zhat, Rm, det_z, k_idx, d_idx, M):
    """The paper's Eq. 5 per pair: -0.5 nu^T R^-1 nu for a matched pair (R diagonal), 0 otherwise."""
    ll_pair = np.zeros(pf.shape[0])
    for j in range(k_idx.shape[0]):
        k = k_idx[j]
        z = det_z[pf[k] // M, d_idx[j]]
        nr, nb = z[0] - zhat[k, 0], wrap_scalar(z[1] - zhat[k, 1])
        ll_pair[k] = -0.5 * (nr * nr / Rm[k, 0, 0] + nb * nb / Rm[k, 1, 1])
    return ll_pair


@njit
def _predict(means, covs, u, dt, a, M, c):
    """The EKF prediction of every mode (live or not) of the block, each with its mixture's control."""
    F = means.shape[0]
    uf = np.empty((F, 2))
    for f in range(F):
        uf[f, 0], uf[f, 1] = u[(f + a) // M, 0], u[(f + a) // M, 1]
    return _predict_kernel(means, covs, uf, dt, c.v_std, c.v_growth, c.w_std, c.w_growth)


@njit
def _soft_edges(fP, flat, c):
    """Per live mode: the widened field of view (3 sigma of its heading, capped) and the
    sideways shift of the soft occlusion edge (2 sigma of its position, clipped)."""
    n = flat.shape[0]
    fov, shift = np.empty(n), np.empty(n)
    for i in range(n):
        f = flat[i]
        bm = c.edge_bearing + min(3.0 * math.sqrt(fP[f, 2, 2]), c.heading_cap)
        fov[i] = c.half_fov + bm
        pos_std = math.sqrt(max(fP[f, 0, 0], fP[f, 1, 1]))
        shift[i] = min(max(2.0 * pos_std, c.edge_occlusion), c.shift_cap)
    return fov, shift


@njit
def _visible(poses, fov, shift, c, geo):
    """The sensor's soft visibility (LandmarkSensor.visible_soft): (pose, landmark, zhat, clear)."""
    lm_xy, facing, normal, pvs, tmin, tmax, segs, occ_idx = geo
    N = poses.shape[0]
    use_pvs, cell = np.zeros(N, dtype=np.bool_), np.zeros(N, dtype=np.int64)
    if c.use_pvs:
        nx, ny = c.nx, c.ny
        for i in range(N):
            ix = np.floor((poses[i, 0] - c.x0) / c.pvs_cell)
            iy = np.floor((poses[i, 1] - c.y0) / c.pvs_cell)
            if ix >= 0 and ix < nx and iy >= 0 and iy < ny and shift[i] <= c.pvs_shift:
                use_pvs[i] = True
                cell[i] = np.int64(ix * ny + iy)
    pi, pl, r, dx, dy, clear = _visible_pairs(poses, c.rmax, fov, shift, True, use_pvs, cell, pvs, c.n_lm, lm_xy,
                                              facing, normal, c.cos_incidence, tmin, tmax, c.n_bins, segs, occ_idx,
                                              1e-9, c.tol)
    zhat = np.empty((pi.shape[0], 2))
    for k in range(pi.shape[0]):
        zhat[k, 0] = r[k]
        zhat[k, 1] = wrap_scalar(math.atan2(dy[k], dx[k]) - poses[pi[k], 2])
    return pi, pl, zhat, clear


@njit
def _pose_margins(fm, fP, pf, pl, zhat, Sx, clear, shift_pair, c, e2, occ):
    """m3p.belief.visibility.pose_margins: (m, kappa, other, pd, occ_normal, side)."""
    n = pf.shape[0]
    m, kappa, occ_normal = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 2))
    other, pd, side = np.empty(n), np.empty(n), np.empty(n)
    _margins(fm, fP, pf, pl, zhat, Sx, clear, shift_pair, c.max_range, c.half_fov, e2, c.p_detect, c.no_edge, occ,
             m, kappa, other, pd, occ_normal)
    for k in range(n):
        side[k] = 1.0 if zhat[k, 1] >= 0.0 else -1.0
    return m, kappa, other, pd, occ_normal, side


@njit
def _assign(pf, gated, d2):
    """The matched (pair, detection) indices, mode by mode in pair order: a mode's gated
    candidates where each pair and each detection has at most one, else its optimal one-to-one
    assignment (the most matches, then the least summed d2)."""
    n, D = gated.shape
    cnt = 0  # the matches are at most the gated candidates (a dense prior's n * D is tens of MB)
    for k in range(n):
        for d in range(D):
            cnt += gated[k, d]
    k_idx, d_idx = np.empty(cnt, dtype=np.int64), np.empty(cnt, dtype=np.int64)
    j, s = 0, 0
    while s < n:
        e = s + 1
        while e < n and pf[e] == pf[s]:  # pairs come mode by mode
            e += 1
        if _competing(gated, s, e):
            j = _optimal(gated, d2, s, e, k_idx, d_idx, j)
        else:
            for k in range(s, e):
                for d in range(D):
                    if gated[k, d]:
                        k_idx[j], d_idx[j] = k, d
                        j += 1
        s = e
    return k_idx[:j], d_idx[:j]


@njit
def _competing(gated, s, e):
    """Whether a pair of s:e has two gated detections or a detection two gated pairs."""
    D = gated.shape[1]
    per_d = np.zeros(D, dtype=np.int64)
    for k in range(s, e):
        row = 0
        for d in range(D):
            if gated[k, d]:
                row += 1
                per_d[d] += 1
                if row > 1 or per_d[d] > 1:
                    return True
    return False


@njit
def _optimal(gated, d2, s, e, k_idx, d_idx, j):
    """The optimal assignment of pairs s:e to detections (written from k_idx[j]); returns the new j."""
    D = gated.shape[1]
    in_row, in_col = np.zeros(e - s, dtype=np.bool_), np.zeros(D, dtype=np.bool_)
    for k in range(s, e):
        for d in range(D):
            if gated[k, d]:
                in_row[k - s], in_col[d] = True, True
    rows, cols = np.flatnonzero(in_row) + s, np.flatnonzero(in_col)
    nr, nc = rows.shape[0], cols.shape[0]
    cost = np.empty((nr, nc))
    for r in range(nr):
        for q in range(nc):
            cost[r, q] = d2[rows[r], cols[q]] if gated[rows[r], cols[q]] else BIG_COST
    col_of = np.full(nr, -1, dtype=np.int64)
    if nr <= nc:
        col_of = _hungarian(cost)
    else:
        row_of = _hungarian(cost.T.copy())
        for q in range(nc):
            if row_of[q] >= 0:
                col_of[row_of[q]] = q
    for r in range(nr):
        q = col_of[r]
        if q >= 0 and gated[rows[r], cols[q]]:
            k_idx[j], d_idx[j] = rows[r], cols[q]
            j += 1
    return j


@njit
def _hungarian(cost):
    """The minimum-cost assignment of every row of cost (n, m), n <= m, to a distinct column
    (shortest augmenting paths with potentials, O(n^2 m)): the column of each row."""
    n, m = cost.shape
    u, v = np.zeros(n + 1), np.zeros(m + 1)
    p, way = np.zeros(m + 1, dtype=np.int64), np.zeros(m + 1, dtype=np.int64)  # p[j]: row of column j, 1-based
    for i in range(1, n + 1):
        p[0], j0 = i, 0
        minv, used = np.full(m + 1, np.inf), np.zeros(m + 1, dtype=np.bool_)
        while True:
            used[j0] = True
            i0, delta, j1 = p[j0], np.inf, 0
            for jj in range(1, m + 1):
                if not used[jj]:
                    cur = cost[i0 - 1, jj - 1] - u[i0] - v[jj]
                    if cur < minv[jj]:
                        minv[jj], way[jj] = cur, j0
                    if minv[jj] < delta:
                        delta, j1 = minv[jj], jj
            for jj in range(m + 1):
                if used[jj]:
                    u[p[jj]] += delta
                    v[jj] -= delta
                else:
                    minv[jj] -= delta
            j0 = j1
            if p[j0] == 0:
                break
        while j0:
            j1 = way[j0]
            p[j0] = p[j1]
            j0 = j1
    col = np.full(n, -1, dtype=np.int64)
    for jj in range(1, m + 1):
        if p[jj]:
            col[p[jj] - 1] = jj - 1
    return col


@njit
def _charge(pf, pl, pd, d2, logdetS, k_idx, d_idx, matched, log_miss, c, led_keys, led_pd):
    """Each pair's log-likelihood: its miss's, or (detected) the better of the landmark's
    Gaussian times what its visibility adds to the account (tracker._charge_sightings) and
    clutter. Returns the new accounts' (keys, v) with the pairs' log-likelihoods."""
    n, K, L = pf.shape[0], k_idx.shape[0], c.L
    ll_pair = np.empty(n)
    for k in range(n):
        ll_pair[k] = 0.0 if matched[k] else log_miss[k]
    keys, v_min = np.empty(K, dtype=np.int64), np.empty(K)
    nl = led_keys.shape[0]
    for j in range(K):
        k = k_idx[j]
        key = np.int64(pf[k]) * L + pl[k]
        found, charged = False, 0.0
        if nl:
            i = min(np.searchsorted(led_keys, key), nl - 1)
            found = led_keys[i] == key
            charged = led_pd[i] if found else 0.0
        v = min(max(pd[k] / c.p_detect, 1e-300), 1.0)
        v_min[j] = min(v, charged) if found else v
        log_new = math.log(v_min[j]) - (math.log(max(charged, 1e-300)) if found else 0.0)
        log_hit = c.log_p_detect + log_new
        lN = -0.5 * d2[k, d_idx[j]] - c.log_2pi - 0.5 * logdetS[k]
        ll_pair[k] = max(log_hit + lN, math.log1p(-pd[k]) + c.log_clutter)
        keys[j] = key
    return keys, v_min, ll_pair


@njit
def _per_mode(pf, zhat, clear, pd, ll_pair, k_idx, matched, c, ll, n_pred, n_match, unexplained):
    """Per mode of the block, summed in pair order (numpy's bincount), into the zeroed
    outputs: predicted-visible landmarks, matches, the scan's log-likelihood and the expected
    detections it surely missed."""
    n_pred[:], n_match[:], ll[:], unexplained[:] = 0, 0, 0.0, 0.0
    for k in range(pf.shape[0]):
        f = pf[k]
        if zhat[k, 0] <= c.max_range and abs(zhat[k, 1]) <= c.half_fov and clear[k] >= 0.5:
            n_pred[f] += 1
        ll[f] += ll_pair[k]
        unexplained[f] += 0.0 if (matched[k] or not pd[k] >= c.sure_miss_pd) else pd[k]
    for j in range(k_idx.shape[0]):
        n_match[pf[k_idx[j]]] += 1


@njit
def _detections(det_ids, map_ids):
    """Per mixture: its detections, and those of an id the map holds."""
    B, D = det_ids.shape
    n_det, n_in_map = np.zeros(B, dtype=np.int64), np.zeros(B, dtype=np.int64)
    for b in range(B):
        for d in range(D):
            i = det_ids[b, d]
            if i >= 0:
                n_det[b] += 1
                j = np.searchsorted(map_ids, i)
                if j < map_ids.shape[0] and map_ids[j] == i:
                    n_in_map[b] += 1
    return n_det, n_in_map


@njit
def _update(cm, cP, pf, pl, pb, Rm, det_z, k_idx, d_idx, lm_xy, iterations):
    """The iterated EKF of every mode with its matched pairs (in pair order, modes ascending)."""
    K = k_idx.shape[0]
    lxy, z, r_var = np.empty((K, 2)), np.empty((K, 2)), np.empty((K, 2))
    modes, start = np.empty(K, dtype=np.int64), np.empty(K + 1, dtype=np.int64)
    g = 0
    for j in range(K):
        k = k_idx[j]
        if j == 0 or pf[k] != modes[g - 1]:
            modes[g], start[g] = pf[k], j
            g += 1
        lxy[j, 0], lxy[j, 1] = lm_xy[pl[k], 0], lm_xy[pl[k], 1]
        z[j, 0], z[j, 1] = det_z[pb[k], d_idx[j], 0], det_z[pb[k], d_idx[j], 1]
        r_var[j, 0], r_var[j, 1] = Rm[k, 0, 0], Rm[k, 1, 1]
    start[g] = K
    _iekf(cm, cP, modes[:g], start[:g + 1], lxy, z, r_var, iterations)


@njit
def _weights(log_w, beta, alive, ll, n_pred, n_match, n_det, temper, dt, paper, kappa):
    """Alg. 3's divergence time (with ``paper``, its factor gamma on the likelihood), the
    tempered log-likelihood added to the weights (dead modes -inf), the best mode's
    log-likelihood and whether no mode matched a scan of two or more."""
    B, M = log_w.shape
    beta_o, lw = np.empty((B, M)), np.empty((B, M))
    max_ll, inconsistent = np.empty(B), np.empty(B, dtype=np.bool_)
    for b in range(B):
        best, top = -np.inf, 0
        for m in range(M):
            diverged = n_pred[b, m] != n_det[b] or n_pred[b, m] != n_match[b, m]
            beta_o[b, m] = beta[b, m] + dt if diverged else 0.0
            lm = ll[b, m]
            if paper and diverged:
                alpha = max(1 + n_det[b] - n_match[b, m], 1 + n_pred[b, m] - n_match[b, m])
                lm -= alpha * beta_o[b, m] * kappa
            x = temper * lm if alive[b, m] else -np.inf
            best = _nanmax(best, x) if m else x
            top = max(top, n_match[b, m] if alive[b, m] else 0)
            lw[b, m] = log_w[b, m] + x if alive[b, m] else -np.inf
        max_ll[b] = best
        inconsistent[b] = n_det[b] >= 2 and top == 0
    return beta_o, lw, max_ll, inconsistent


@njit
def _normalise_and_prune(lw, alive, log_delta_w):
    """tracker._normalise_and_prune: normalise, prune below delta_w of the heaviest, normalise."""
    out = _log_normalised(lw)
    alive_o = alive.copy()
    B, M = lw.shape
    for b in range(B):
        top = _row_max(out[b])
        for m in range(M):
            alive_o[b, m] = alive[b, m] and out[b, m] > log_delta_w + top
            if not alive_o[b, m]:
                out[b, m] = -np.inf
    return _log_normalised(out), alive_o


@njit
def _log_normalised(lw):
    """tracker._log_normalised row by row: minus the row's log-sum-exp, numpy's pairwise sum."""
    B, M = lw.shape
    out, e = np.empty((B, M)), np.empty(M)
    for b in range(B):
        top = _row_max(lw[b])
        top = top if math.isfinite(top) else 0.0
        for m in range(M):
            e[m] = math.exp(lw[b, m] - top)
        s = 0.0 + _pairwise_sum(e, 0, M)
        lse = top + (math.log(s) if s > 0.0 else (-np.inf if s == 0.0 else np.nan))
        for m in range(M):
            out[b, m] = lw[b, m] - lse
    return out


@njit
def _row_max(x):
    best = x[0]
    for m in range(1, x.shape[0]):
        best = _nanmax(best, x[m])
    return best


@njit(inline="always")
def _nanmax(a, b):
    """np.maximum of two c: a NaN wins."""
    if a != a or b != b:
        return np.nan
    return a if a >= b else b


@njit
def _pairwise_sum(a, lo, n):
    """numpy's pairwise summation of a[lo:lo + n] (its add.reduce on a contiguous row): blocks
    of at most 128 summed by eight accumulators, halves (a multiple of 8 first) added. Its
    recursion unrolled onto a stack (numba's cache cannot reload a recursive function)."""
    if n <= 128:
        return _block_sum(a, lo, n)
    s_lo, s_n, s_phase = np.empty(64, dtype=np.int64), np.empty(64, dtype=np.int64), np.zeros(64, dtype=np.int64)
    vals = np.empty(64)
    top, nv = 0, 0
    s_lo[0], s_n[0] = lo, n
    while top >= 0:
        m = s_n[top]
        half = m // 2 - (m // 2) % 8
        if m <= 128:
            vals[nv] = _block_sum(a, s_lo[top], m)
            nv += 1
            top -= 1
        elif s_phase[top] < 2:  # the first half, then the second
            first = s_phase[top] == 0
            s_phase[top] += 1
            s_lo[top + 1], s_n[top + 1], s_phase[top + 1] = s_lo[top] + (0 if first else half), \
                half if first else m - half, 0
            top += 1
        else:
            nv -= 1
            vals[nv - 1] = vals[nv - 1] + vals[nv]
            top -= 1
    return vals[0]


@njit
def _block_sum(a, lo, n):
    if n < 8:
        res = -0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r = a[lo:lo + 8].copy()
    i = 8
    while i < n - (n % 8):
        for j in range(8):
            r[j] += a[lo + i + j]
        i += 8
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while i < n:
        res += a[lo + i]
        i += 1
    return res
