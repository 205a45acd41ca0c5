"""Plain numpy references of m3p's compiled kernels: the independent checks of the tests.

Each function computes what one compiled kernel of ``src/m3p`` computes, written the obvious way
with numpy and scipy (batched arrays, scipy's normal tails and optimal assignment, LAPACK's
solves), and the tests compare the two to a stated tolerance. Nothing in ``src`` imports this.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from scipy.special import log_ndtr, ndtr

from m3p import libm
from m3p.belief import tracker as tracker_mod
from m3p.belief.close_pairs import _close, _scaled
from m3p.belief.misses import MissLedger
from m3p.belief.visibility import MIN_PD, NO_EDGE
from m3p.geometry import angle_diff, pose_residual, rays_cross, wrap_angle
from m3p.models.sensor import innovation

LOG_2PI = math.log(2.0 * math.pi)
LOG_SQRT_2PI = 0.5 * LOG_2PI
PAIR_CHUNK = 250_000  # candidate pairs tested at a time
SLAB_POINTS = 200_000  # modes per slab of the KD-tree search (slabs are at least a box wide)


# ---------------------------------------------------------------- the motion model
def predict(motion, x, P, u, dt=None):
    """EKF prediction: f(x, u) and F P F^T + G Q G^T by matrix products."""
    F, G, Q = motion.df_dx(x, u, dt), motion.df_dw(x, u, dt), motion.Q(u)
    return motion.f(x, u, dt=dt), F @ P @ np.swapaxes(F, -1, -2) + G @ Q @ np.swapaxes(G, -1, -2)


# ---------------------------------------------------------------- the tracker's scan step
def scan_step(tr, means, covs, log_w, beta, alive, u, det_ids, det_z, temper=None, dt=None, misses=None,
              finish=True):
    """MultiHypothesisTracker.step_batch: the same (means, covs, log_w, beta, alive, aux)."""
    cfg, sensor = tr.cfg, tr.sensor
    B, M = log_w.shape
    dt = tr.motion.dt if dt is None else dt
    temper = tr.cfg.likelihood_temper if temper is None else temper
    uu = np.broadcast_to(np.asarray(u, dtype=float)[:, None, :], (B, M, 2))
    means, covs = predict(tr.motion, means, covs, uu, dt)
    flat = np.flatnonzero(alive.ravel())
    fm, fP = means.reshape(B * M, 3).copy(), covs.reshape(B * M, 3, 3).copy()
    bmargin = cfg.edge_bearing + np.minimum(3.0 * np.sqrt(fP[flat, 2, 2]), tracker_mod.HEADING_MARGIN_CAP)
    shift = np.clip(2.0 * np.sqrt(np.maximum(fP[flat, 0, 0], fP[flat, 1, 1])), cfg.edge_occlusion,
                    tracker_mod.SHIFT_CAP)
    pi, pl, zhat, clear = sensor.visible_soft(fm[flat], cfg.edge_range + tracker_mod.POSE_RANGE_REACH, bmargin,
                                              shift)
    pf = flat[pi]
    pb = pf // M
    sc = sensor.cfg
    hard = (zhat[:, 0] <= sc.max_range) & (np.abs(zhat[:, 1]) <= sc.half_fov) & (clear >= 0.5)
    n_det = (det_ids >= 0).sum(axis=1)

    H = sensor.dh_dx(fm[pf], sensor.lm_xy[pl])
    Rm = sensor.R(zhat[:, 0])
    Sx = H @ fP[pf] @ np.swapaxes(H, 1, 2)
    S = Sx + Rm
    mg = pose_margins(sensor, fm, fP, pf, pl, zhat, H, Sx, clear, shift[pi], cfg.p_detect, cfg.edge_range,
                      cfg.edge_bearing)
    pd = mg.pd
    same = det_ids[pb] == sensor.lm_ids[pl][:, None]
    nu = innovation(det_z[pb], zhat[:, None, :])
    Sinv = np.linalg.inv(S)
    d2 = np.einsum("pda,pab,pdb->pd", nu, Sinv, nu)
    logdetS = np.log(np.linalg.det(S))
    pdc = np.minimum(pd, 1 - 1e-12)[:, None]
    lN_all = -0.5 * d2 - LOG_2PI - 0.5 * logdetS[:, None]
    gated = same & (np.log(np.maximum(pdc, 1e-300)) + lN_all >= np.log1p(-pdc) + tr.log_clutter)
    k_idx, d_idx = assign(pf, gated, d2)

    n_pred = np.bincount(pf[hard], minlength=B * M).reshape(B, M)
    n_match = np.bincount(pf[k_idx], minlength=B * M).reshape(B, M)
    n_det_m = np.broadcast_to(n_det[:, None], (B, M))
    aux_misses = None
    if cfg.weight_model == "detection":
        matched = np.zeros(len(pf), dtype=bool)
        matched[k_idx] = True
        log_miss = np.log1p(-np.minimum(pd, 1 - 1e-12))
        fm, fP, log_miss = condition_on_misses(fm, fP, pf, ~matched, mg, log_miss)
        ll_pair = np.where(matched, 0.0, log_miss)
        log_hit, aux_misses = charge_sightings(tr, misses, pf[k_idx], pl[k_idx], pd[k_idx])
        ll_pair[k_idx] = np.maximum(log_hit + lN_all[k_idx, d_idx], np.log1p(-pd[k_idx]) + tr.log_clutter)
        ll = np.bincount(pf, weights=ll_pair, minlength=B * M).reshape(B, M)
        ll = ll + (n_det_m - n_match) * tr.log_clutter
    else:  # Eq. 4-5 on matched pairs, the distance under R
        nuk = innovation(det_z[pb[k_idx], d_idx], zhat[k_idx])
        d2R = np.einsum("pa,pab,pb->p", nuk, np.linalg.inv(Rm[k_idx]), nuk)
        ll = -0.5 * np.bincount(pf[k_idx], weights=d2R, minlength=B * M).reshape(B, M)

    unmatched_pd = np.where(pd >= cfg.sure_miss_pd, pd, 0.0)
    unmatched_pd[k_idx] = 0.0
    n_in_map = ((det_ids >= 0) & np.isin(det_ids, tr.map_ids)).sum(axis=1)
    unexplained = (np.bincount(pf, weights=unmatched_pd, minlength=B * M).reshape(B, M)
                   + np.maximum(n_in_map[:, None] - n_match, 0))
    diverged = (n_pred != n_det_m) | (n_pred != n_match)
    alpha = np.maximum(1 + n_det_m - n_match, 1 + n_pred - n_match)
    beta = np.where(diverged, beta + dt, 0.0)
    if cfg.weight_model == "paper":
        ll = ll - np.where(diverged, alpha * beta * cfg.kappa, 0.0)
    ll = np.where(alive, temper * ll, -np.inf)
    inconsistent = (n_det >= 2) & (np.where(alive, n_match, 0).max(axis=1) == 0)
    if len(k_idx):
        fm, fP = ekf_update(sensor, fm, fP, pf[k_idx], pl[k_idx], Rm[k_idx], det_z[pb[k_idx], d_idx],
                            cfg.iekf_iterations)
    log_w = np.where(alive, log_w + ll, -np.inf)
    if finish:
        log_w, alive = normalise_and_prune(log_w, alive, cfg.delta_w)
    aux = {"n_pred": n_pred, "n_match": n_match, "inconsistent": inconsistent, "max_loglik": ll.max(axis=1),
           "unexplained": unexplained, "misses": aux_misses}
    return fm.reshape(B, M, 3), fP.reshape(B, M, 3, 3), log_w, beta, alive, aux


def assign(pf, gated, d2):
    """Per mode, the optimal one-to-one (pair, detection) assignment among the gated candidates
    (scipy's linear_sum_assignment: the most matches, then the least summed d2)."""
    ks, ds = [], []
    for f in np.unique(pf):
        rows = np.flatnonzero((pf == f) & gated.any(axis=1))
        if len(rows) == 0:
            continue
        cols = np.flatnonzero(gated[rows].any(axis=0))
        cost = np.where(gated[np.ix_(rows, cols)], d2[np.ix_(rows, cols)], 1e9)
        r, c = linear_sum_assignment(cost)
        good = cost[r, c] < 1e9
        ks.append(rows[r[good]])
        ds.append(cols[c[good]])
    if not ks:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return np.concatenate(ks), np.concatenate(ds)


def charge_sightings(tr, accounts, pf, pl, pd):
    """Per detected pair: log p_detect plus what its visibility v = pd / p_detect adds to the
    smallest already charged for that (mode, landmark); the accounts after the scan."""
    p_det = tr.cfg.p_detect
    keys = pf.astype(np.int64) * tr.n_landmarks + pl
    found, charged, _ = (accounts or MissLedger.empty()).lookup(keys)
    v = np.clip(pd / p_det, 1e-300, 1.0)
    v_min = np.where(found, np.minimum(v, charged), v)
    log_new = np.log(v_min) - np.where(found, np.log(np.maximum(charged, 1e-300)), 0.0)
    return np.log(p_det) + log_new, MissLedger.of_pairs(keys, v_min, np.zeros((len(keys), 0)))


def normalise_and_prune(log_w, alive, delta_w):
    def normalised(lw):
        m = lw.max(axis=1, keepdims=True)
        m = np.where(np.isfinite(m), m, 0.0)
        with np.errstate(divide="ignore"):
            return lw - (m + np.log(np.exp(lw - m).sum(axis=1, keepdims=True)))
    lw = normalised(log_w)
    alive = alive & (lw > np.log(delta_w) + lw.max(axis=1, keepdims=True))
    return normalised(np.where(alive, lw, -np.inf)), alive


def ekf_update(sensor, fm, fP, f_of_pair, l_of_pair, R, z, iterations):
    """Each mode's matched pairs stacked into one measurement, padded to the largest count,
    and the iterated EKF with the Joseph form, solved by LAPACK."""
    fm, fP = fm.copy(), fP.copy()
    order = np.argsort(f_of_pair, kind="stable")
    f_sorted = f_of_pair[order]
    modes, start, counts = np.unique(f_sorted, return_index=True, return_counts=True)
    kmax = int(counts.max())
    slot = np.arange(len(order)) - np.repeat(start, counts)
    row = np.searchsorted(modes, f_sorted)
    n = len(modes)
    used = np.zeros((n, kmax), dtype=bool)
    used[row, slot] = True
    lxy = np.zeros((n, kmax, 2))
    lxy[row, slot] = sensor.lm_xy[l_of_pair[order]]
    zs = np.zeros((n, kmax, 2))
    zs[row, slot] = z[order]
    Rs = np.zeros((n, kmax, kmax, 2, 2))
    Rs[:, np.arange(kmax), np.arange(kmax)] = np.eye(2)  # unused slots: unit noise, zero H
    Rs[row, slot, slot] = R[order]
    Rs = Rs.transpose(0, 1, 3, 2, 4).reshape(n, 2 * kmax, 2 * kmax)
    x0, P = fm[modes], fP[modes]
    x = x0.copy()
    for _ in range(max(1, iterations)):
        Hs = sensor.dh_dx(x[:, None, :], lxy) * used[..., None, None]
        nus = innovation(zs, sensor.h(x[:, None, :], lxy)) * used[..., None]
        Hs = Hs.reshape(n, 2 * kmax, 3)
        dx = x0 - x
        dx[:, 2] = wrap_angle(dx[:, 2])
        r = nus.reshape(n, 2 * kmax) - np.einsum("nab,nb->na", Hs, dx)
        S = Hs @ P @ np.swapaxes(Hs, 1, 2) + Rs
        K = np.swapaxes(np.linalg.solve(S, Hs @ P), 1, 2)
        x = x0 + np.einsum("nab,nb->na", K, r)
        x[:, 2] = wrap_angle(x[:, 2])
    IKH = np.eye(3)[None] - K @ Hs
    P = IKH @ P @ np.swapaxes(IKH, 1, 2) + K @ Rs @ np.swapaxes(K, 1, 2)
    fm[modes] = x
    fP[modes] = 0.5 * (P + np.swapaxes(P, 1, 2))
    return fm, fP


# ---------------------------------------------------------------- visibility in the pose
class Margins:
    """Per pair and edge (range, field of view, occlusion): kappa, the margin m, the softness
    e2, ``other`` (p_detect times a non-linear occlusion factor), pd, and what the margins'
    gradients are built from (H, the field of view's side, the occlusion edge's normal)."""

    def __init__(self, kappa, m, e2, other, pd, H, side, occ_normal):
        self.kappa, self.m, self.e2, self.other, self.pd = kappa, m, e2, other, pd
        self.H, self.side, self.occ_normal = H, side, occ_normal

    def gradient(self, idx, edge):
        J = np.zeros((len(idx), 3))
        r, b, o = edge == 0, edge == 1, edge == 2
        J[r] = -self.H[idx[r], 0]
        J[b] = -self.side[idx[b], None] * self.H[idx[b], 1]
        J[o, :2] = self.occ_normal[idx[o]]
        return J


def pose_margins(sensor, fm, fP, pf, lm_idx, zhat, H, Sx, clear, shift_pair, p_detect, edge_range, edge_bearing):
    """m3p.belief.visibility's margins of every predicted pair, and its detection probability."""
    sc = sensor.cfg
    e2 = np.array([edge_range ** 2, edge_bearing ** 2, 0.0])
    side = np.where(zhat[:, 1] >= 0.0, 1.0, -1.0)
    fm_pair, fP_pair = fm[pf], fP[pf]
    n = len(zhat)
    m = np.full((n, 3), NO_EDGE)
    var = np.ones((n, 3))
    m[:, 0] = sc.max_range - zhat[:, 0]
    m[:, 1] = sc.half_fov - np.abs(zhat[:, 1])
    var[:, 0] = Sx[:, 0, 0]
    var[:, 1] = Sx[:, 1, 1]
    occ_normal = np.zeros((n, 2))
    linear = (clear == 0.25) | (clear == 0.75)  # seen from one side point only: an edge between
    edge = np.flatnonzero(linear)
    if len(edge):
        q, dist = shadow_edge(sensor, fm_pair[edge], lm_idx[edge], shift_pair[edge])
        d = sensor.lm_xy[lm_idx[edge]] - fm_pair[edge, :2]
        r = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
        g = np.stack([-d[:, 1], d[:, 0]], axis=-1) * (q / r)[:, None]
        occ_normal[edge] = g
        m[edge, 2] = np.where(q == 0, NO_EDGE, np.where(clear[edge] > 0.5, dist, -dist))
        var[edge, 2] = np.einsum("na,nab,nb->n", g, fP_pair[edge, :2, :2], g)
    other = float(p_detect) * np.where(linear, 1.0, clear)
    kappa = m / np.sqrt(np.maximum(var + e2, 1e-24))
    return Margins(kappa, m, e2, other, other * ndtr(kappa).prod(axis=1), H, side, occ_normal)


def condition_on_misses(fm, fP, pf, missed, mg, log_miss):
    """Every mode conditioned on the landmarks it predicted and missed, at each miss's limiting
    edge, one miss after another in pair order; each conditioned miss's log normaliser."""
    sel = np.flatnonzero(missed & (mg.pd > MIN_PD))
    if len(sel) == 0:
        return fm, fP, log_miss
    sel = sel[np.argsort(pf[sel], kind="stable")]
    lm = np.argmin(mg.kappa[sel], axis=1)
    J, m0, e2 = mg.gradient(sel, lm), mg.m[sel, lm], mg.e2[lm]
    k_all = mg.kappa[sel]
    log_c = (np.log(np.maximum(mg.other[sel], 1e-300)) + log_ndtr(k_all).sum(axis=1)
             - log_ndtr(k_all[np.arange(len(sel)), lm]))
    f = pf[sel]
    _, start, counts = np.unique(f, return_index=True, return_counts=True)
    rank = np.arange(len(f)) - np.repeat(start, counts)
    fm0 = fm
    fm, fP, log_miss = fm.copy(), fP.copy(), log_miss.copy()
    for r in range(int(rank.max()) + 1):
        k = np.flatnonzero(rank == r)  # one miss per mode this round
        g = f[k]
        fm[g], fP[g], log_miss[sel[k]] = _condition(fm[g], fP[g], fm0[g], J[k], m0[k], e2[k], log_c[k])
    return fm, fP, log_miss


def _condition(mu, P, mu0, J, m0, e2, log_c):
    """The moment-matched Gaussian of (1 - c) N(mu, P) + c Phi(-kappa) N_out and log(1 - c Phi(kappa))."""
    d = mu - mu0
    d[:, 2] = wrap_angle(d[:, 2])
    m = m0 + np.einsum("na,na->n", J, d)
    PJ = np.einsum("nab,nb->na", P, J)
    s = np.sqrt(np.maximum(np.einsum("na,na->n", J, PJ) + e2, 1e-24))
    kappa = m / s
    log_out = log_ndtr(-kappa)
    lam = np.exp(-0.5 * kappa * kappa - LOG_SQRT_2PI - log_out)
    log_z = np.log1p(-np.minimum(np.exp(log_c) * ndtr(kappa), 1 - 1e-12))
    w1 = np.exp(log_c + log_out - log_z)
    delta = -PJ * (lam / s)[:, None]
    shrink = (w1 * lam * (lam - kappa) / (s * s))[:, None, None]
    mu_new = mu + w1[:, None] * delta
    mu_new[:, 2] = wrap_angle(mu_new[:, 2])
    P_new = (P - shrink * PJ[:, :, None] * PJ[:, None, :]
             + (w1 * (1.0 - w1))[:, None, None] * delta[:, :, None] * delta[:, None, :])
    return mu_new, 0.5 * (P_new + np.swapaxes(P_new, 1, 2)), log_z


def shadow_edge(sensor, poses, lm_idx, shift, iterations=5):
    """(side, dist) of each pair's occluder shadow edge (m3p.belief.margins_kernel._shadow_edge), by
    bisection with the sensor's occlusion test."""
    d = sensor.lm_xy[lm_idx] - poses[:, :2]
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=-1) / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]

    def seen(offset):
        return ~sensor.occluded(poses[:, :2] + nrm * offset[:, None], lm_idx)

    here = seen(np.zeros(len(lm_idx)))
    side = seen(shift).astype(np.int64) - seen(-shift).astype(np.int64)
    toward = np.where(here, -side, side)
    lo, hi = np.zeros(len(lm_idx)), shift.copy()
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        same = seen(toward * mid) == here
        lo, hi = np.where(same, mid, lo), np.where(same, hi, mid)
    return side, 0.5 * (lo + hi)


# ---------------------------------------------------------------- the occupancy map
def signed_distance(grid, points):
    """OccupancyGrid.signed_distance by brute force: the distance to every occupied cell (a
    square; the ring of cells round the map counts as occupied), -half a cell inside one or
    outside the map."""
    cr = grid.to_cells(points)
    H, W = grid.shape
    col, row = np.floor(cr[:, 0]).astype(np.int64), np.floor(cr[:, 1]).astype(np.int64)
    inside = (col >= 0) & (col < W) & (row >= 0) & (row < H)
    out = np.full(len(cr), -0.5 * grid.resolution)
    orow, ocol = np.nonzero(np.pad(grid.occupied, 1, constant_values=True))
    orow, ocol = orow - 1, ocol - 1
    for k in np.flatnonzero(inside):
        if grid.occupied[row[k], col[k]]:
            continue
        gx = np.maximum(np.maximum(ocol - cr[k, 0], 0.0), cr[k, 0] - (ocol + 1))
        gy = np.maximum(np.maximum(orow - cr[k, 1], 0.0), cr[k, 1] - (orow + 1))
        out[k] = np.hypot(gx, gy).min() * grid.resolution
    return out


# ---------------------------------------------------------------- the landmark sensor
def visible(sensor, poses, range_margin, bearing_margin, shift=None, chunk=512):
    """LandmarkSensor's (pose_idx, lm_idx, z, clear) by brute force: every pose against every
    landmark, occlusion by the exact segment test against every occluder of the world."""
    c = sensor.cfg
    rmax = c.max_range + range_margin
    fov = c.half_fov + np.broadcast_to(np.asarray(bearing_margin, dtype=float), (len(poses),))
    dx = sensor.lm_xy[None, :, 0] - poses[:, None, 0]
    dy = sensor.lm_xy[None, :, 1] - poses[:, None, 1]
    r2 = dx * dx + dy * dy
    n, l = np.nonzero(r2 <= rmax * rmax)
    dx, dy, r2 = dx[n, l], dy[n, l], r2[n, l]
    b = wrap_angle(np.arctan2(dy, dx) - poses[n, 2])
    keep = np.abs(b) <= fov[n]
    cos_in = -(dx * sensor._normal[l, 0] + dy * sensor._normal[l, 1]) / np.sqrt(np.maximum(r2, 1e-18))
    keep &= ~sensor._facing[l] | (cos_in >= sensor._cos_incidence)
    n, l, b, dx, dy = n[keep], l[keep], b[keep], dx[keep], dy[keep]
    r = np.sqrt(r2[keep])
    occ = sensor.world.occluders[None]

    def seen(pts):
        return np.concatenate([~rays_cross(pts[s:s + chunk], sensor.lm_xy[l[s:s + chunk]], occ, end_tol=sensor._tol)
                               for s in range(0, len(pts), chunk)] or [np.zeros(0, dtype=bool)])

    clear = 0.5 * seen(poses[n, :2])
    if shift is not None:
        off = np.stack([-dy, dx], axis=-1) / np.maximum(r, 1e-9)[:, None] * shift[n, None]
        clear = clear + 0.25 * seen(poses[n, :2] + off) + 0.25 * seen(poses[n, :2] - off)
    ok = clear > 0
    return n[ok], l[ok], np.stack([r[ok], b[ok]], axis=-1), clear[ok]


# ---------------------------------------------------------------- merging
def tree_search(means, covs, threshold):
    """close_pairs by scipy's KD-tree: every pair (i < j) with d^2 < threshold."""
    pts, th_box, periodic = _scaled(means, covs, threshold)
    return _tree_search(pts, th_box, periodic, means, covs, threshold)


def _tree_search(pts, th_box, periodic, means, covs, threshold):
    """The numpy search: a KD-tree box query, in slabs of x at least one box wide (each slab
    with the next), so that a dense prior's 10^7 candidate pairs never exist at once."""
    M = len(means)
    width = max(1.0, float(pts[:, 0].max()) * SLAB_POINTS / M)
    slab = np.floor(pts[:, 0] / width).astype(np.int64)
    order = np.argsort(slab, kind="stable")
    bounds = np.searchsorted(slab[order], np.arange(slab.max() + 3))
    out_i, out_j = [], []
    for s in range(int(slab.max()) + 1):
        mine = order[bounds[s]:bounds[s + 1]]
        if len(mine) == 0:
            continue
        sub = order[bounds[s]:bounds[s + 2]]  # this slab and the next
        tree = cKDTree(pts[sub], boxsize=[np.inf, np.inf, th_box]) if periodic else cKDTree(pts[sub, :2])
        pairs = tree.query_pairs(1.0, p=np.inf, output_type="ndarray")
        del tree
        pairs = pairs[pairs.min(axis=1) < len(mine)]  # one end in this slab (the rest: the next slab's)
        a, b = sub[pairs[:, 0]], sub[pairs[:, 1]]
        i, j = np.minimum(a, b), np.maximum(a, b)
        for k in range(0, len(i), PAIR_CHUNK):
            c = slice(k, k + PAIR_CHUNK)
            close = _close(means, covs, i[c], j[c], threshold)
            out_i.append(i[c][close])
            out_j.append(j[c][close])
    if not out_i:
        e = np.zeros(0, dtype=np.int64)
        return e, e.copy()
    return np.concatenate(out_i), np.concatenate(out_j)


def greedy_owner_rounds(M, heavy, light, order, rank):
    """The greedy merge's owner of every mode (itself for a leader), computed in rounds of array
    operations: a mode is a leader when no heavier neighbour is undecided or a leader; the same
    result as the sequential greedy (:func:`_greedy_owner`)."""
    UNDECIDED, LEADER, ABSORBED = 0, 1, 2
    state = np.zeros(M, dtype=np.int8)
    eh, el = heavy, light
    while True:
        und = state == UNDECIDED
        if not und.any():
            break
        live = und[el]  # an edge whose lighter end is decided can change nothing any more
        eh, el = eh[live], el[live]
        blocked = np.zeros(M, dtype=bool)
        blocked[el[und[eh]]] = True
        new = und & ~blocked
        state[new] = LEADER
        hit = new[eh] & (state[el] == UNDECIDED)
        state[el[hit]] = ABSORBED
    owner = np.arange(M)
    e = (state[heavy] == LEADER) & (state[light] == ABSORBED)
    h, l = heavy[e], light[e]
    first = np.lexsort((rank[h], l))
    h, l = h[first], l[first]
    keep = np.r_[True, l[1:] != l[:-1]]
    owner[l[keep]] = h[keep]
    return owner


def group_moments(means, covs, beta, groups, inv, wn):
    """Moment matching of each group (mode m in group inv[m], weight wn[m] within it, led by
    mode groups[g]): (means (G, 3), covs (G, 3, 3), beta (G,))."""
    ref = means[groups[inv]]
    d = pose_residual(means, ref)
    mean_d = np.zeros((len(groups), 3))
    np.add.at(mean_d, inv, wn[:, None] * d)
    out_mu = means[groups] + mean_d
    out_mu[:, 2] = wrap_angle(out_mu[:, 2])
    dd = pose_residual(means, out_mu[inv])
    spread = covs + dd[:, :, None] * dd[:, None, :]
    out_P = np.zeros((len(groups), 3, 3))
    np.add.at(out_P, inv, wn[:, None, None] * spread)
    out_P = 0.5 * (out_P + np.swapaxes(out_P, 1, 2))
    out_beta = np.zeros(len(groups))
    np.add.at(out_beta, inv, wn * beta)
    return out_mu, out_P, out_beta


# ---------------------------------------------------------------- the counting estimate
def _needed(a, open_, removed_at):
    """(A, M) the views a step needs: an open truth's, or a mode that some open truth keeps."""
    kept = (open_[:, :, None] & (removed_at[a] == 0)).any(axis=1)
    return open_ | kept


def _tally(a, sig, open_, hit, done, own, K, t, mismatch, removed_at, ended_at):
    """One step's bookkeeping, in place: under each open truth j, count the scans on which mode
    k's view differed from j's, remove k at the K-th, and end j's rollout where the truth
    collided, the candidate's own mode is gone, one mode is left or the policy is done."""
    M = sig.shape[1]
    differs = (sig[:, :, None] != sig[:, None, :]) & open_[:, :, None]
    mm = mismatch[a] + differs
    mismatch[a] = mm
    newly = (mm >= K) & (removed_at[a] == 0)
    removed_at[a] = np.where(newly, t, removed_at[a])
    left = M - (removed_at[a] > 0).sum(axis=2)  # (A, M) modes left under each truth
    own_gone = removed_at[a][np.arange(len(a)), :, own[a]] > 0  # (A, M)
    end = open_ & (hit | own_gone | (left <= 1) | done[:, None])
    ended_at[a] = np.where(end, t, ended_at[a])


# ---------------------------------------------------------------- the path-following controller
def control(ctl, est, paths, progress, rows=None):
    """Controller.control in numpy: pure pursuit, turn in place, final alignment."""
    paths = paths if rows is None else paths.take(rows)
    B = len(est)
    a = paths.pts[:, :-1]
    d = paths.pts[:, 1:] - a
    dd = np.maximum((d * d).sum(-1), 1e-12)
    t = np.clip(((est[:, None, :2] - a) * d).sum(-1) / dd, 0.0, 1.0)
    proj = a + t[..., None] * d
    dist = np.hypot(*(est[:, None, :2] - proj).transpose(2, 0, 1))
    s_proj = paths.s[:, :-1] + t * np.sqrt(dd)
    window = (s_proj >= progress[:, None] - 0.2) & (paths.s[:, :-1] <= progress[:, None] + 0.5)
    dist = np.where(window, dist, np.inf)
    k = np.argmin(dist, axis=1)
    s_new = s_proj[np.arange(B), k]
    s_new = np.where(np.isfinite(dist[np.arange(B), k]), s_new, progress)
    progress = np.maximum(progress, s_new)
    e, d_la = _aim(est, paths, progress, ctl.lookahead)
    end = paths.pts[:, -1]
    to_end = np.hypot(end[:, 0] - est[:, 0], end[:, 1] - est[:, 1])
    arrived = (progress >= paths.total - 0.05) & (to_end < ctl.goal_tol)
    remaining = np.maximum(paths.total - progress, to_end)
    v = ctl.vmax * np.clip(np.cos(e), 0.0, 1.0) * np.clip(remaining / 0.25 + 0.2, 0.0, 1.0)
    # pure pursuit: the arc through the look-ahead point has curvature 2 sin(e) / d; drive
    # no faster than the turn-rate limit allows on it, and on the arc to a point three
    # look-aheads on, so corners are slowed for before they are reached (at full speed the
    # unicycle turns on a 0.83 m radius and cut the maze's door corners: seed 11 collided)
    kappa = 2.0 * np.sin(e) / d_la
    e_far, d_far = _aim(est, paths, progress, 3.0 * ctl.lookahead)
    kappa_far = 2.0 * np.sin(e_far) / d_far
    v = np.minimum(v, ctl.wmax / np.maximum(np.maximum(np.abs(kappa), np.abs(kappa_far)), 1e-9))
    v = np.where(np.abs(e) > ctl.turn_in_place, 0.0, v)
    # turn at the arc's rate, or by the heading gain where that is more (slow at a path's end)
    w = np.clip(np.sign(e) * np.maximum(np.abs(v * kappa), ctl.k * np.abs(e)), -ctl.wmax, ctl.wmax)
    # final alignment to the target's heading
    eh = angle_diff(paths.final_heading, est[:, 2])
    v = np.where(arrived, 0.0, v)
    w = np.where(arrived, np.clip(ctl.k * eh, -ctl.wmax, ctl.wmax), w)
    done = arrived & (np.abs(eh) < ctl.heading_tol)
    w = np.where(done, 0.0, w)
    return np.column_stack([v, w]), progress, done

def _aim(est, paths, progress, ahead):
    """The heading error (B,) to the path point ``ahead`` metres of arc past ``progress``,
    and its distance (B,)."""
    B = len(est)
    r = np.arange(B)
    s_la = np.minimum(progress + ahead, paths.total)
    j = np.clip((paths.s <= s_la[:, None]).sum(axis=1) - 1, 0, paths.pts.shape[1] - 2)
    seg = np.maximum(paths.s[r, j + 1] - paths.s[r, j], 1e-12)
    f = np.clip((s_la - paths.s[r, j]) / seg, 0.0, 1.0)
    la = paths.pts[r, j] + f[:, None] * (paths.pts[r, j + 1] - paths.pts[r, j])
    to_la = la - est[:, :2]
    d = np.hypot(to_la[:, 0], to_la[:, 1])
    e = angle_diff(libm.arctan2(to_la[:, 1], to_la[:, 0]), est[:, 2])  # the C library's, as the kernel's
    e = np.where(d < 1e-6, 0.0, e)
    return e, np.maximum(d, 1e-6)


# ---------------------------------------------------------------- paths
def _shortcut_numpy(grid, pts):
    """paths._shortcut with every later vertex tested in one batch of sample points."""
    out = [pts[0]]
    i = 0
    while i < len(pts) - 1:
        j = i + 1
        if len(pts) - 1 > i + 1:
            far = np.arange(i + 2, len(pts))
            free = _segments_free(grid, pts[i], pts[far])
            if free.any():
                j = int(far[np.flatnonzero(free)[-1]])
        out.append(pts[j])
        i = j
    return np.array(out)


def _segments_free(grid, a, bs) -> np.ndarray:
    """(K,) FreeGrid.segment_free(a, bs[k]) for every k, from one lookup of all their samples."""
    n = np.maximum(2, np.ceil(np.hypot(bs[:, 0] - a[0], bs[:, 1] - a[1]) / (0.5 * grid.res)).astype(np.int64) + 1)
    seg = np.repeat(np.arange(len(bs)), n)
    start = np.repeat(np.cumsum(n) - n, n)
    k = np.arange(len(seg)) - start
    t = k * (1.0 / (n[seg] - 1))  # as np.linspace(0, 1, n) computes them, its end exactly 1
    t = np.where(k == n[seg] - 1, 1.0, t)[:, None]
    ok = grid.free_many(a[None, :2] * (1 - t) + bs[seg, :2] * t)
    return np.bincount(seg, weights=~ok, minlength=len(bs)) == 0


def cast_rays(segs, poses, angles, range_max):
    """(N, K) distance from each pose along each beam to the nearest of every edge (no grid), inf
    beyond range_max: m3p.models.raycast_kernel's reference."""
    segs = np.asarray(segs, dtype=float).reshape(-1, 4)
    th = poses[:, 2, None] + np.asarray(angles)[None, :]  # (N, K)
    d = np.stack([np.cos(th), np.sin(th)], axis=-1)[:, :, None, :]  # (N, K, 1, 2)
    p = poses[:, None, None, :2]
    a, sv = segs[None, None, :, :2], segs[None, None, :, 2:] - segs[None, None, :, :2]
    q = a - p
    den = d[..., 0] * sv[..., 1] - d[..., 1] * sv[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (q[..., 0] * sv[..., 1] - q[..., 1] * sv[..., 0]) / den
        u = (q[..., 0] * d[..., 1] - q[..., 1] * d[..., 0]) / den
    hit = (np.abs(den) >= 1e-14) & (t >= 0) & (u >= 0) & (u <= 1)
    r = np.where(hit, t, np.inf).min(axis=2) if len(segs) else np.full(th.shape, np.inf)
    return np.where(r <= range_max, r, np.inf)


def field_read(field, points):
    """Bilinear distance and gradient from a DistanceField's grid: m3p.models.distance_field's reference."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    u = (p[:, 0] - field.x0) / field.resolution - 0.5
    v = (p[:, 1] - field.y0) / field.resolution - 0.5
    i, j = np.floor(u).astype(int), np.floor(v).astype(int)
    ny, nx = field.d.shape
    off = (i < 0) | (j < 0) | (i + 1 >= nx) | (j + 1 >= ny)
    i, j = np.clip(i, 0, nx - 2), np.clip(j, 0, ny - 2)
    fx, fy = u - i, v - j
    a, b, c, e = field.d[j, i], field.d[j, i + 1], field.d[j + 1, i], field.d[j + 1, i + 1]
    d = (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + e * fx) * fy
    gx = ((b - a) * (1 - fy) + (e - c) * fy) / field.resolution
    gy = ((c - a) * (1 - fx) + (e - b) * fx) / field.resolution
    return np.where(off, field.cap, d), np.column_stack([np.where(off, 0.0, gx), np.where(off, 0.0, gy)])


def scan_match(model, mean, cov, ranges, angles, temper):
    """One mode's update by one scan (m3p.belief.scan_kernel's reference): (mean, cov, log-weight
    gain, log-likelihood, items, returns explained)."""
    c = model.consts
    Pinv = np.linalg.inv(cov)
    ok = (ranges >= c.range_min) & (ranges <= c.range_max)

    def normal_equations(x):
        th = x[2] + angles[ok]
        r = ranges[ok]
        d, g = field_read(model.field, np.column_stack([x[0] + r * np.cos(th), x[1] + r * np.sin(th)]))
        use = d <= c.outlier
        J = np.column_stack([g[:, 0], g[:, 1], r * (g[:, 1] * np.cos(th) - g[:, 0] * np.sin(th))])[use]
        dx = pose_residual(x, mean)
        w = temper / c.hit_var
        return Pinv + w * J.T @ J, Pinv @ dx + w * J.T @ d[use]

    x = np.array(mean, dtype=float)
    for _ in range(c.iterations):
        H, g = normal_equations(x)
        step = np.linalg.solve(H, g)
        x = x - step
        x[2] = wrap_angle(x[2])
        if abs(step[0]) + abs(step[1]) < 1e-6 and abs(step[2]) < 1e-6:
            break
    H, _ = normal_equations(x)
    P = np.linalg.inv(H)
    P = 0.5 * (P + P.T)
    expect = cast_rays(model.edges.segs, x[None], angles, c.range_max)[0]
    th = x[2] + angles
    d, _ = field_read(model.field, np.column_stack([x[0] + ranges * np.cos(th), x[1] + ranges * np.sin(th)]))
    hit = c.log_hit_norm - 0.5 * d ** 2 / c.hit_var
    ret = np.logaddexp(hit, c.log_rand)
    through = ok & (ranges > expect + c.through)
    drop = ~ok & (expect < c.range_max - c.through)
    ll_k = np.where(ok, np.where(through, c.log_rand, ret), np.where(drop, c.log_drop, 0.0))
    turned = np.stack([expect] + [cast_rays(model.edges.segs, (x + [0, 0, s])[None], angles, c.range_max)[0]
                                  for s in (-c.turn, c.turn)])  # a short return is short of the pose turned either way
    lo = turned.min(axis=0)
    dx = pose_residual(x, mean)
    gain = temper * ll_k.sum() - 0.5 * dx @ Pinv @ dx + 0.5 * (np.log(np.linalg.det(P)) - np.log(np.linalg.det(cov)))
    far = ok & ~through & ((d > c.outlier) | (ranges < lo - c.through))
    explained = ok & ~through & ~far
    return x, P, gain, ll_k.sum(), float(through.sum() + drop.sum() + far.sum()), float(explained.sum())


def points_in_polygon(points, polygon):
    """m3p.geometry.points_in_polygons for one polygon: (N,) whether each point lies inside the
    polygon (P, 2), the even-odd rule over every edge at once."""
    pts = np.asarray(points, dtype=float)
    poly = np.asarray(polygon, dtype=float)
    x, y = pts[:, 0:1], pts[:, 1:2]
    x1, y1 = poly[:, 0][None, :], poly[:, 1][None, :]
    x2, y2 = np.roll(poly[:, 0], -1)[None, :], np.roll(poly[:, 1], -1)[None, :]
    cond = (y1 > y) != (y2 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
    inside = cond & (x < xint)
    return (inside.sum(axis=1) % 2) == 1
