"""EKF multi-hypothesis tracking with negative information (paper V-B.4, Alg. 3).

One step function, :meth:`MultiHypothesisTracker.step_batch`, serves both the executor (B = 1
belief, the noisy true sensor's scans) and the planner's rollouts (B = candidates x hypothesised
truths, noise-free scans): what is evaluated is what is executed. Arrays are batch-first:
means (B, M, 3), covs (B, M, 3, 3), log_w (B, M) (-inf for a dead slot), beta (B, M).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.special import ndtr
from scipy.stats import chi2

from ..config import TrackerConfig
from ..geometry import wrap_angle
from .. import libm
from ..jit import available as jit_available
from ..models.sensor import Detections, innovation
from .contact import condition_on_contact
from . import pairs_kernel, step_kernel
from .ekf_kernel import iekf_update
from .misses import MissLedger, id_to_position_map
from .visibility import condition_on_misses, pose_margins
from .mixture import GaussianMixtureBelief, merge_modes

LOG_2PI = math.log(2.0 * math.pi)  # the C library's log, as m3p.libm's
# visibility_model "pose": landmarks up to this far beyond the range limit are predicted (their
# range margin's std is the mode's position std, a few cm at most once it has seen anything)
POSE_RANGE_REACH = 0.1  # m
HEADING_MARGIN_CAP = np.radians(15.0)  # rad: a mode's field of view widens by 3 heading sigma, at most this
SHIFT_CAP = 0.1  # m: the soft occlusion edge's sideways test points, at most this far off the pose
STEP_CHUNK = 65_536  # modes per step_batch call when one belief is larger (a dense prior)


@dataclass
class StepInfo:
    """What one tracker step did (for the episode log)."""

    pruned: list = field(default_factory=list)  # ids of pruned modes
    merged: int = 0
    n_matched: np.ndarray | None = None  # (M,) matched pairs per mode (before pruning)
    n_predicted: np.ndarray | None = None
    inconsistent: bool = False  # no mode explained what the robot saw
    max_loglik: float = 0.0
    unexplained: np.ndarray | None = None  # (M,) evidence each mode could not explain (before pruning)


class MultiHypothesisTracker:
    def __init__(self, motion, sensor, cfg: TrackerConfig):
        self.motion = motion
        self.sensor = sensor
        self.cfg = cfg
        self.gate = float(chi2.ppf(cfg.gate_prob, df=2))
        sc = sensor.cfg
        self.log_clutter = libm.log(cfg.clutter_rate / (sc.max_range * 2.0 * sc.half_fov))
        self.map_ids = np.unique(sensor.lm_ids)
        self.n_landmarks = max(1, len(sensor.lm_ids))
        # per (mode, landmark) accounts of evidence already charged (m3p.belief.misses): of
        # misses ("new_information"), or of detections' visibility ("conditioned" misses)
        self.keeps_accounts = (cfg.weight_model == "detection"
                               and "new_information" in (cfg.miss_charge, cfg.hit_charge))
        self.use_kernel = jit_available()  # the compiled measurement update (m3p.belief.ekf_kernel)
        libm.load()  # the numpy paths' C library functions, built before any step needs them
        self._fused = None  # the fused step's constants (m3p.belief.step_kernel), gathered at its first use
        # the exponent of a step given none, where it is not cfg.likelihood_temper: set by the agent
        # that owns this tracker from its calibration (m3p.belief.calibration), read by the rollouts too
        self.temper: float | None = None

    @property
    def current_temper(self) -> float:
        """The exponent on a scan's likelihood of a step given none."""
        return self.cfg.likelihood_temper if self.temper is None else self.temper

    # --------------------------------------------------------------- single belief
    def step(self, belief: GaussianMixtureBelief, u, det: Detections, merge: bool = True,
             temper: float | None = None, dt: float | None = None):
        """Predict with control u (2,) held for ``dt`` s (default: the motion model's dt),
        update with one scan; prune and merge. ``temper`` overrides :attr:`current_temper`.
        Returns (new belief, StepInfo)."""
        M = len(belief)
        misses = None
        if self.keeps_accounts:  # accounts by mode id -> by position
            misses = (belief.misses or MissLedger.empty()).remap(id_to_position_map(belief.ids), self.n_landmarks)
        if M > STEP_CHUNK:
            means, covs, lw, beta, alive, aux = self._step_chunked(belief, u, det, temper, dt, misses)
        else:
            means, covs, lw, beta, alive, aux = self.step_batch(
                belief.means[None], belief.covs[None], belief.log_weights[None], belief.beta[None],
                np.ones((1, M), dtype=bool), np.asarray(u, dtype=float)[None], det.ids[None, :], det.z[None],
                temper=temper, dt=dt, misses=misses)
        keep = alive[0]
        info = StepInfo(pruned=belief.ids[~keep].tolist(), n_matched=aux["n_match"][0],
                        n_predicted=aux["n_pred"][0], inconsistent=bool(aux["inconsistent"][0]),
                        max_loglik=float(aux["max_loglik"][0]), unexplained=aux["unexplained"][0])
        if keep.all():  # (a dense prior's first scans: no copies of millions of modes)
            mu, P, l, bt, mid = means[0], covs[0], lw[0], beta[0], belief.ids
        else:
            mu, P, l, bt, mid = means[0, keep], covs[0, keep], lw[0, keep], beta[0, keep], belief.ids[keep]
        if merge:
            mu, P, l, bt, mid, info.merged = merge_modes(mu, P, l, bt, self.cfg.merge_mahalanobis, mid)
        if misses is not None:  # back to mode ids, the accounts of pruned and merged-away modes closed
            survivor = np.where(np.isin(belief.ids, mid), belief.ids, -1)  # by position: its id, or closed
            misses = aux["misses"].remap(survivor, self.n_landmarks)
        return GaussianMixtureBelief(mu, P, l, bt, mid, misses), info

    def _step_chunked(self, belief, u, det, temper, dt, misses=None):
        """step_batch over a very large belief (a dense prior) in chunks of STEP_CHUNK modes,
        written into arrays of the whole belief, so that memory stays bounded; the weights are
        normalised and pruned over the whole belief afterwards, exactly as one batch would.
        ``misses`` (accounts over mode positions) are split and joined by chunk."""
        M = len(belief)
        L = self.n_landmarks
        accounts = []
        means, covs = np.empty((1, M, 3)), np.empty((1, M, 3, 3))
        log_w, beta = np.empty((1, M)), np.empty((1, M))
        aux = {"n_pred": np.empty((1, M), dtype=np.int64), "n_match": np.empty((1, M), dtype=np.int64),
               "unexplained": np.empty((1, M))}
        max_ll = []
        for s in range(0, M, STEP_CHUNK):
            k = slice(s, min(M, s + STEP_CHUNK))
            part = self.step_batch(
                belief.means[None, k], belief.covs[None, k], belief.log_weights[None, k], belief.beta[None, k],
                np.ones((1, k.stop - k.start), dtype=bool), np.asarray(u, dtype=float)[None], det.ids[None, :],
                det.z[None], temper=temper, dt=dt, finish=False,
                misses=None if misses is None else misses.slice_modes(k.start, k.stop, L))
            if misses is not None:
                accounts.append(part[5]["misses"].shift_modes(k.start, L))
            means[:, k], covs[:, k], log_w[:, k], beta[:, k] = part[:4]
            for key in ("n_pred", "n_match", "unexplained"):
                aux[key][:, k] = part[5][key]
            max_ll.append(part[5]["max_loglik"])
            del part
        log_w, alive = self._normalise_and_prune(log_w, np.ones((1, M), dtype=bool))
        aux["max_loglik"] = np.max(max_ll, axis=0)
        n_det = (det.ids >= 0).sum()
        aux["inconsistent"] = np.array([n_det >= 2 and aux["n_match"].max(initial=0) == 0])
        aux["misses"] = MissLedger.concatenate(accounts) if misses is not None else None
        return means, covs, log_w, beta, alive, aux

    def batch_misses(self, belief: GaussianMixtureBelief, copies: int) -> MissLedger | None:
        """The belief's negative-information accounts for ``copies`` copies of it in a batch
        (flat modes b * M + m, as the planner's rollouts hold them); None when every scan's
        miss is charged in full (``miss_charge == "every_scan"``)."""
        if not self.keeps_accounts:
            return None
        own = (belief.misses or MissLedger.empty()).remap(id_to_position_map(belief.ids), self.n_landmarks)
        return own.tile(copies, len(belief), self.n_landmarks)

    def update_only(self, belief: GaussianMixtureBelief, det: Detections, merge: bool = True,
                    temper: float | None = None):
        """Measurement update without motion (u = 0 gives f = identity, Q = the model's noise at
        rest; used by the stationary initialization)."""
        return self.step(belief, np.zeros(2), det, merge=merge, temper=temper)

    def bump(self, belief: GaussianMixtureBelief, u, world, dt: float | None = None,
             foreseen: np.ndarray | None = None) -> GaussianMixtureBelief:
        """Weight update for a bumper contact: the robot tried control u and was stopped (it did
        not move, so the caller then steps the tracker with zero controls). A mode that
        predicts the contact (its mean moved by u comes within the robot radius plus a margin
        of a wall; the step lasts ``dt``, default the model's) keeps its weight and is conditioned
        on the contact (:mod:`m3p.belief.contact`: the truth is as near the wall as the contact
        says); one whose step would have been clear gets ``bump_free_likelihood``. Weights stay
        normalised; no mode is removed here.
        ``foreseen``: :meth:`bump_foreseen` of the same arguments, where the caller has it."""
        if len(belief) == 0:
            return belief
        predicts = self.bump_foreseen(belief, u, world, dt) if foreseen is None else foreseen
        lw = belief.log_weights + np.where(predicts, 0.0, libm.log(self.cfg.bump_free_likelihood))
        means, covs = belief.means, belief.covs
        k = np.flatnonzero(predicts)
        if len(k):  # the modes that foresaw it learn where the wall is (m3p.belief.contact)
            moved = self.motion.f(means[k], np.broadcast_to(np.asarray(u, dtype=float), (len(k), 2)), dt=dt)
            means, covs = means.copy(), covs.copy()
            means[k], covs[k] = condition_on_contact(means[k], covs[k], moved, world)
        return GaussianMixtureBelief(means, covs, lw, belief.beta, belief.ids, belief.misses)

    def bump_foreseen(self, belief: GaussianMixtureBelief, u, world, dt: float | None = None) -> np.ndarray:
        """(M,) whether each mode predicts a bumper contact under control u (see :meth:`bump`)."""
        cfg = self.cfg
        moved = self.motion.f(belief.means, np.broadcast_to(np.asarray(u, dtype=float), (len(belief), 2)), dt=dt)
        pos_std = np.sqrt(np.maximum(belief.covs[:, 0, 0], belief.covs[:, 1, 1]))
        margin = np.maximum(cfg.bump_margin, 2.0 * pos_std)
        return world.clearance(moved) < world.robot_radius + margin

    # --------------------------------------------------------------- batched core
    def predict_belief(self, belief: GaussianMixtureBelief, u, dt: float | None = None) -> GaussianMixtureBelief:
        """EKF predict of every mode with control u (2,) held for ``dt`` s; no update."""
        means, covs = self.predict(belief.means, belief.covs, np.asarray(u, dtype=float), dt=dt)
        return GaussianMixtureBelief(means, covs, belief.log_weights, belief.beta, belief.ids, belief.misses)

    def predict(self, means, covs, u, dt: float | None = None):
        """EKF predict. u broadcasts against means[..., :2]; dt defaults to the model's."""
        u = np.broadcast_to(np.asarray(u, dtype=float)[..., None, :] if np.ndim(u) == means.ndim - 1 else u,
                            means.shape[:-1] + (2,))
        if not self.use_kernel:
            covs = self.motion.covariance_step(means, covs, u, dt)  # F P F^T + G Q G^T
            return self.motion.f(means, u, dt=dt), covs
        m, P = self.motion.predict(means.reshape(-1, 3), covs.reshape(-1, 3, 3), u.reshape(-1, 2), dt, compiled=True)
        return m.reshape(means.shape), P.reshape(covs.shape)

    def step_batch(self, means, covs, log_w, beta, alive, u, det_ids, det_z, temper: float | None = None,
                   dt: float | None = None, misses: MissLedger | None = None, finish: bool = True):
        """One predict + update + prune over B independent mixtures.

        u (B, 2); det_ids (B, D) with -1 padding; det_z (B, D, 2). Returns
        (means, covs, log_w, beta, alive, aux) with aux per-mode counts (B, M). With
        ``cfg.miss_charge == "new_information"``, ``misses`` holds the accounts of negative
        information already charged (keys over the flat modes b * M + m) and aux["misses"]
        the updated ones (:mod:`m3p.belief.misses`). ``finish=False`` returns the updated
        log-weights unnormalised and unpruned (the caller finishes over a larger belief)."""
        cfg = self.cfg
        B, M = log_w.shape
        dt = self.motion.dt if dt is None else dt
        temper = self.current_temper if temper is None else temper
        if self._fuses():
            out = step_kernel.step(self._fused, means, covs, log_w, beta, alive, u, det_ids, det_z, temper, dt,
                                   misses, finish)
            if out is not None:
                return out
        means, covs = self.predict(means, covs, u, dt)
        beta = beta.copy()
        log_w = log_w.copy()

        # ---- predicted visible landmarks of every live mode (soft edge: widened region)
        aux_misses = None
        flat = np.flatnonzero(alive.ravel())
        fm = means.reshape(B * M, 3)
        fP = covs.reshape(B * M, 3, 3)
        # widen each mode's predicted region by 3 sigma of its heading (capped): a landmark just
        # outside a mode's field of view may well be inside the robot's
        th_std = np.sqrt(fP[flat, 2, 2])
        bmargin = cfg.edge_bearing + np.minimum(3.0 * th_std, HEADING_MARGIN_CAP)
        pos_std = np.sqrt(np.maximum(fP[flat, 0, 0], fP[flat, 1, 1]))
        shift = np.clip(2.0 * pos_std, cfg.edge_occlusion, SHIFT_CAP)
        reach = cfg.edge_range + (POSE_RANGE_REACH if cfg.visibility_model == "pose" else 0.0)
        pi, pl, zhat, clear = self.sensor.visible_soft(fm[flat], reach, bmargin, shift)
        pf = flat[pi]  # flat mode index of each predicted pair
        pb = pf // M
        sc = self.sensor.cfg
        hard = (zhat[:, 0] <= sc.max_range) & (np.abs(zhat[:, 1]) <= sc.half_fov) & (clear >= 0.5)
        lm_ids = self.sensor.lm_ids[pl]
        D = det_ids.shape[1]
        n_det = (det_ids >= 0).sum(axis=1)  # (B,)

        # ---- candidate pairs: same id only; Mahalanobis with S = H P H^T + R; chi-square gate
        H, Rm, Sx = self._pair_gaussians(fm, fP, pf, pl, zhat)
        S = Sx + Rm
        mg = None
        if cfg.visibility_model == "pose":  # m3p.belief.visibility: margins in the pose
            mg = pose_margins(self.sensor, fm, fP, pf, pl, zhat, H, Sx, clear, shift[pi], cfg.p_detect,
                              cfg.edge_range, cfg.edge_bearing, kernel=self.use_kernel)
            pd = mg.pd
        else:
            # probability of detection: p_detect times the probability, under the mode's predicted
            # observation N(zhat, S), that the landmark is inside range and field of view
            sr = np.hypot(np.sqrt(S[:, 0, 0]), cfg.edge_range)
            sb = np.hypot(np.sqrt(S[:, 1, 1]), cfg.edge_bearing)
            pd = (cfg.p_detect * clear * ndtr((sc.max_range - zhat[:, 0]) / sr)
                  * ndtr((sc.half_fov - np.abs(zhat[:, 1])) / sb))
        d2, logdetS, gated = self._pair_gate(pb, lm_ids, zhat, S, pd, det_ids, det_z)
        k_idx, d_idx = self._assign(pf, gated, d2, D)

        # ---- per-mode counts
        n_pred = np.bincount(pf[hard], minlength=B * M).reshape(B, M)
        n_match = np.bincount(pf[k_idx], minlength=B * M).reshape(B, M)
        n_det_m = np.broadcast_to(n_det[:, None], (B, M))

        # ---- log-likelihood of the scan for every mode
        if cfg.weight_model == "detection":
            matched = np.zeros(len(pf), dtype=bool)
            matched[k_idx] = True
            log_miss = libm.log1p(-np.minimum(pd, 1 - 1e-12))
            if cfg.miss_charge == "conditioned":  # the modes conditioned on what they missed
                fm, fP, log_miss = condition_on_misses(fm, fP, pf, ~matched, mg, log_miss, kernel=self.use_kernel)
                means, covs = fm.reshape(B, M, 3), fP.reshape(B, M, 3, 3)
            elif cfg.miss_charge == "new_information":
                log_miss, aux_misses = self._charge_new_information(misses, pf, pl, pd, zhat, S, matched, log_miss)
            ll_pair = np.where(matched, 0.0, log_miss)
            lN = -0.5 * d2[k_idx, d_idx] - LOG_2PI - 0.5 * logdetS[k_idx]
            # a matched detection is explained by the landmark or, if likelier, by clutter
            log_hit = libm.log(np.maximum(pd[k_idx], 1e-300))
            if cfg.hit_charge == "new_information":
                log_hit, aux_misses = self._charge_sightings(misses, pf[k_idx], pl[k_idx], pd[k_idx])
            ll_pair[k_idx] = np.maximum(log_hit + lN,
                                        libm.log1p(-pd[k_idx]) + self.log_clutter)
            ll = np.bincount(pf, weights=ll_pair, minlength=B * M).reshape(B, M).astype(float)
            ll += (n_det_m - n_match) * self.log_clutter
        else:  # the paper's Eq. 4-5 on matched pairs (distance with R, as Eq. 5 writes it)
            Rinv = np.linalg.inv(Rm[k_idx])
            nuk = innovation(det_z[pb[k_idx], d_idx], zhat[k_idx])
            d2R = np.einsum("pa,pab,pb->p", nuk, Rinv, nuk)
            ll = -0.5 * np.bincount(pf[k_idx], weights=d2R, minlength=B * M).reshape(B, M).astype(float)

        # ---- consistency counts for the kidnap detector (untempered, model-independent):
        # evidence a mode explains (matched pairs) and evidence it does not (expected detections
        # it missed, weighted by their probability of detection, and detections of map ids it
        # cannot match; an id absent from the map is clutter for every mode, so it is left out)
        # a miss counts only where the mode was sure to see the landmark: a mode 3 degrees off
        # keeps predicting one on its field of view's edge, scan after scan (measured: the
        # repeated edge misses of a correct mode fired the detector in ordinary runs)
        unmatched_pd = np.where(pd >= cfg.sure_miss_pd, pd, 0.0)
        unmatched_pd[k_idx] = 0.0
        n_det_in_map = ((det_ids >= 0) & np.isin(det_ids, self.map_ids)).sum(axis=1)  # (B,)
        unexplained = (np.bincount(pf, weights=unmatched_pd, minlength=B * M).reshape(B, M).astype(float)
                       + np.maximum(n_det_in_map[:, None] - n_match, 0))

        # ---- Alg. 3: divergence time beta and the negative-information factor gamma
        diverged = (n_pred != n_det_m) | (n_pred != n_match)
        alpha = np.maximum(1 + n_det_m - n_match, 1 + n_pred - n_match)
        beta = np.where(diverged, beta + dt, 0.0)
        if cfg.weight_model == "paper":
            ll = ll - np.where(diverged, alpha * beta * cfg.kappa, 0.0)

        ll = np.where(alive, temper * ll, -np.inf)
        max_ll = ll.max(axis=1)
        best_matches = np.where(alive, n_match, 0).max(axis=1)
        inconsistent = (n_det >= 2) & (best_matches == 0)

        # ---- EKF update of every mode with its matched pairs (stacked, Joseph form)
        if len(k_idx):
            means_f, covs_f = self._ekf_update(fm.copy(), fP.copy(), pf[k_idx], pl[k_idx], Rm[k_idx],
                                               det_z[pb[k_idx], d_idx])
            means = means_f.reshape(B, M, 3)
            covs = covs_f.reshape(B, M, 3, 3)

        # ---- weights in log space, normalised per mixture; prune
        log_w = np.where(alive, log_w + ll, -np.inf)
        if finish:
            log_w, alive = self._normalise_and_prune(log_w, alive)
        aux = {"n_pred": n_pred, "n_match": n_match, "inconsistent": inconsistent, "max_loglik": max_ll,
               "unexplained": unexplained, "misses": aux_misses}
        return means, covs, log_w, beta, alive, aux

    def _fuses(self) -> bool:
        """Whether the step takes the fused kernels (:mod:`m3p.belief.step_kernel`): compiled and
        the default evidence model (the same numbers as the path below, without its per-call
        overhead)."""
        if not (self.use_kernel and step_kernel.ENABLED and step_kernel.supports(self.cfg)):
            return False
        if self._fused is None:
            self._fused = step_kernel.constants(self, POSE_RANGE_REACH, HEADING_MARGIN_CAP, SHIFT_CAP, LOG_2PI)
        return True

    def _pair_gaussians(self, fm, fP, pf, pl, zhat):
        """Per predicted pair: H (P, 2, 3), R (P, 2, 2) and H P H^T (P, 2, 2), compiled
        where numba is (:mod:`m3p.belief.pairs_kernel`)."""
        sensor = self.sensor
        if self.use_kernel:
            c = sensor.cfg
            noise = (c.range_std_growth, c.range_std, c.bearing_std_growth, c.bearing_std)
            return pairs_kernel.gaussians(fm, fP, pf, pl, zhat, sensor.lm_xy, noise)
        H = sensor.dh_dx(fm[pf], sensor.lm_xy[pl])
        return H, sensor.R(zhat[:, 0]), _sandwich_2x3(H, fP[pf])

    def _pair_gate(self, pb, lm_ids, zhat, S, pd, det_ids, det_z):
        """Per predicted pair (of mixture pb) and detection of its mixture: d2 (P, D), the
        Mahalanobis distance under S, log det S (P,) and the gate (:meth:`_gated`)."""
        chi2_gate = self.gate if self.cfg.gate != "likelihood" else 0.0
        if self.use_kernel:
            return pairs_kernel.gate(pb, lm_ids, zhat, S, pd, det_ids, det_z, self.log_clutter, chi2_gate)
        # S is 2x2 symmetric: determinant and quadratic form in closed form (batched
        # np.linalg on 10^5 tiny matrices costs more than the arithmetic)
        sa, sb, sc = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
        detS = sa * sc - sb * sb
        same = det_ids[pb] == lm_ids[:, None]  # (P, D)
        nu = innovation(det_z[pb], zhat[:, None, :])  # (P, D, 2)
        n0, n1 = nu[..., 0], nu[..., 1]
        d2 = (sc[:, None] * n0 * n0 - 2.0 * sb[:, None] * n0 * n1 + sa[:, None] * n1 * n1) / detS[:, None]
        logdetS = libm.log(detS)
        return d2, logdetS, self._gated(same, d2, logdetS, pd)

    def _gated(self, same, d2, logdetS, pd):
        """(P, D) the (pair, detection) candidates for matching: the same id and, with
        ``cfg.gate == "likelihood"``, where the landmark explains the detection better than a
        miss plus clutter do; with "chi2", within the chi-square gate."""
        if self.cfg.gate != "likelihood":
            return same & (d2 <= self.gate)
        lN = -0.5 * d2 - LOG_2PI - 0.5 * logdetS[:, None]
        pdc = np.minimum(pd, 1 - 1e-12)[:, None]
        return same & (libm.log(np.maximum(pdc, 1e-300)) + lN >= libm.log1p(-pdc) + self.log_clutter)

    def _charge_new_information(self, misses, pf, pl, pd, zhat, S, matched, log_miss):
        """Per predicted pair: what its miss adds to the mode's account for that landmark
        (:mod:`m3p.belief.misses`), and the accounts after this scan. Returns (log-likelihood
        of a miss (P,), MissLedger)."""
        keys = pf.astype(np.int64) * self.n_landmarks + pl
        found, charged, z_at = (misses or MissLedger.empty()).lookup(keys)
        d = innovation(zhat, z_at)
        sa, sb, sc = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
        d2 = (sc * d[:, 0] ** 2 - 2 * sb * d[:, 0] * d[:, 1] + sa * d[:, 1] ** 2) / (sa * sc - sb * sb)
        same_view = found & (d2 <= self.cfg.miss_new_view)
        charged = np.where(same_view, charged, 0.0)  # a new view: its miss is new evidence
        log_new = np.minimum(0.0, log_miss - libm.log1p(-np.minimum(charged, 1 - 1e-12)))
        stay = ~matched  # a detection closes the account; so does leaving the view (no pair)
        z_keep = np.where(same_view[:, None], z_at, zhat)
        return log_new, MissLedger.of_pairs(keys[stay], np.maximum(charged, pd)[stay], z_keep[stay])

    def _charge_sightings(self, accounts, pf, pl, pd):
        """Per detected pair: log p_detect plus what its visibility factor v = pd / p_detect
        adds to the smallest already charged for that (mode, landmark) while it was detected at
        every scan (``TrackerConfig.hit_charge``). Returns (log-probability of the detection
        (K,), the accounts after this scan: the detected pairs', with their smallest v)."""
        p_det = self.cfg.p_detect
        keys = pf.astype(np.int64) * self.n_landmarks + pl
        found, charged, _ = (accounts or MissLedger.empty()).lookup(keys)
        v = np.clip(pd / p_det, 1e-300, 1.0)
        v_min = np.where(found, np.minimum(v, charged), v)
        log_new = libm.log(v_min) - np.where(found, libm.log(np.maximum(charged, 1e-300)), 0.0)
        # no observation is kept (z of width 0): a dense prior's first scans open millions
        return libm.log(p_det) + log_new, MissLedger.of_pairs(keys, v_min, np.zeros((len(keys), 0)))

    def _normalise_and_prune(self, log_w, alive):
        log_w = _log_normalised(log_w)
        alive = alive & self._survivors(log_w, alive)
        return _log_normalised(np.where(alive, log_w, -np.inf)), alive

    def _survivors(self, log_w, alive):
        """Prune w <= delta_w times the heaviest mode's weight. Where one mode holds nearly all
        the weight this is the paper's w <= delta_w; the paper's absolute rule, taken as soon
        as fewer than 1 / delta_w modes were left, pruned at once every mode a little under
        the mean of a wide belief (rooms 8 x 8 seed 6: 90 modes to 56 on one empty scan, the
        truth's among them, at 0.34 of the heaviest)."""
        return log_w > libm.log(self.cfg.delta_w) + log_w.max(axis=1, keepdims=True)

    def _assign(self, pf, gated, d2, D):
        """Optimal one-to-one association per mode. Costs are block-diagonal by id, so where
        every gated detection has one candidate and every prediction one gated detection the
        gated pairs are the optimum; only modes with competing same-id pairs go to
        linear_sum_assignment. Returns matched (pair index, detection index) arrays."""
        k, d = np.nonzero(gated)
        if len(k) == 0:
            return k, d
        per_k = np.bincount(k, minlength=gated.shape[0])
        per_fd = np.bincount(pf[k] * D + d)
        conflict = (per_k[k] > 1) | (per_fd[pf[k] * D + d] > 1)
        if not conflict.any():
            return k, d
        bad_modes = np.unique(pf[k[conflict]])
        ok = ~np.isin(pf[k], bad_modes)
        ks, ds = [k[ok]], [d[ok]]
        for f in bad_modes:  # rare: two same-id landmarks or detections in one view
            rows = np.flatnonzero((pf == f) & gated.any(axis=1))
            cols = np.flatnonzero(gated[rows].any(axis=0))
            cost = np.where(gated[np.ix_(rows, cols)], d2[np.ix_(rows, cols)], 1e9)
            r, c = linear_sum_assignment(cost)
            good = cost[r, c] < 1e9
            ks.append(rows[r[good]])
            ds.append(cols[c[good]])
        return np.concatenate(ks), np.concatenate(ds)

    def _ekf_update(self, fm, fP, f_of_pair, l_of_pair, R, z):
        """Stack each mode's matched pairs into one measurement and apply the iterated EKF
        update (``iekf_iterations`` relinearisations of h about the new estimate: the first
        scans after initialization can be 10 degrees off, where one linearisation is
        overconfident), with the Joseph form P = (I - K H) P (I - K H)^T + K R K^T, which keeps
        P symmetric PD where the short form loses it to round-off. R (pairs, 2, 2) is diagonal.
        Compiled, mode by mode, where numba is installed (:mod:`m3p.belief.ekf_kernel`)."""
        if self.use_kernel:
            order = np.argsort(f_of_pair, kind="stable")
            modes, start = np.unique(f_of_pair[order], return_index=True)
            iekf_update(fm, fP, modes, np.append(start, len(order)), self.sensor.lm_xy[l_of_pair[order]], z[order],
                        R[order][:, [0, 1], [0, 1]], self.cfg.iekf_iterations)
            return fm, fP
        return self._ekf_update_numpy(fm, fP, f_of_pair, l_of_pair, R, z)

    def _ekf_update_numpy(self, fm, fP, f_of_pair, l_of_pair, R, z):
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
        lxy[row, slot] = self.sensor.lm_xy[l_of_pair[order]]
        zs = np.zeros((n, kmax, 2))
        zs[row, slot] = z[order]
        Rs = np.zeros((n, kmax, kmax, 2, 2))
        Rs[:, np.arange(kmax), np.arange(kmax)] = np.eye(2)  # unused slots: unit noise, zero H
        Rs[row, slot, slot] = R[order]
        Rs = Rs.transpose(0, 1, 3, 2, 4).reshape(n, 2 * kmax, 2 * kmax)
        x0 = fm[modes]
        P = fP[modes]
        x = x0.copy()
        for _ in range(max(1, self.cfg.iekf_iterations)):
            Hs = self.sensor.dh_dx(x[:, None, :], lxy) * used[..., None, None]  # (n, kmax, 2, 3)
            zh = self.sensor.h(x[:, None, :], lxy)
            nus = innovation(zs, zh) * used[..., None]
            Hs = Hs.reshape(n, 2 * kmax, 3)
            dx = x0 - x
            dx[:, 2] = wrap_angle(dx[:, 2])
            r = nus.reshape(n, 2 * kmax) - np.einsum("nab,nb->na", Hs, dx)
            S = Hs @ P @ np.swapaxes(Hs, 1, 2) + Rs
            K = np.swapaxes(np.linalg.solve(S, Hs @ P), 1, 2)  # P H^T S^-1 (S, P symmetric)
            x = x0 + np.einsum("nab,nb->na", K, r)
            x[:, 2] = wrap_angle(x[:, 2])
        IKH = np.eye(3)[None] - K @ Hs
        P = IKH @ P @ np.swapaxes(IKH, 1, 2) + K @ Rs @ np.swapaxes(K, 1, 2)
        fm[modes] = x
        fP[modes] = 0.5 * (P + np.swapaxes(P, 1, 2))
        return fm, fP


def _log_normalised(log_w):
    """Rows (B, M) of log-weights minus each row's log-sum-exp (scipy's logsumexp, for the
    planner's thousands of small batches, costs several times the arithmetic)."""
    m = log_w.max(axis=1, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        return log_w - (m + libm.log(libm.exp(log_w - m).sum(axis=1, keepdims=True)))


def _sandwich_2x3(H, P):
    """H P H^T for stacks of (2, 3) H and symmetric (3, 3) P, written out: batched matmul on
    10^5 tiny matrices is several times slower than the 27 multiply-adds."""
    T = [[P[:, i, 0] * H[:, b, 0] + P[:, i, 1] * H[:, b, 1] + P[:, i, 2] * H[:, b, 2] for b in range(2)]
         for i in range(3)]  # T[i][b] = (P H^T)_{ib}
    S = np.empty((len(H), 2, 2))
    for a in range(2):
        for b in range(a, 2):
            S[:, a, b] = H[:, a, 0] * T[0][b] + H[:, a, 1] * T[1][b] + H[:, a, 2] * T[2][b]
    S[:, 1, 0] = S[:, 0, 1]
    return S
