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

from ..config import TrackerConfig
from .. import libm
from ..models.sensor import Detections
from .contact import condition_on_contact
from . import step_kernel
from .misses import MissLedger, id_to_position_map
from .mixture import GaussianMixtureBelief, merge_modes

LOG_2PI = math.log(2.0 * math.pi)
# landmarks up to this far beyond the range limit are predicted (their range margin's std is
# the mode's position std, a few cm at most once it has seen anything)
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
    """EKF multi-hypothesis tracking of a Gaussian mixture with the motion model ``motion``, the
    landmark sensor ``sensor`` and the parameters ``cfg`` (TrackerConfig); ``scan_model`` (a
    :class:`m3p.belief.scan_update.ScanModel`) where the robot has a lidar. Stateless between
    calls, so agents of one world may share it."""
    def __init__(self, motion, sensor, cfg: TrackerConfig, scan_model=None):
        self.motion = motion
        self.sensor = sensor
        self.cfg = cfg
        self.scan_model = scan_model
        sc = sensor.cfg
        self.log_clutter = libm.log(cfg.clutter_rate / (sc.max_range * 2.0 * sc.half_fov))
        self.map_ids = np.unique(sensor.lm_ids)
        self.n_landmarks = max(1, len(sensor.lm_ids))
        # per (mode, landmark) accounts of the detections' visibility already charged (m3p.belief.misses)
        self.keeps_accounts = cfg.weight_model == "detection"
        libm.load()  # built before any step needs them
        self._consts = None  # the compiled step's constants (m3p.belief.step_kernel), gathered at its first use

    # --------------------------------------------------------------- single belief
    def step(self, belief: GaussianMixtureBelief, u, det: Detections, merge: bool = True,
             temper: float | None = None, dt: float | None = None, scan=None):
        """Predict with control u (2,) held for ``dt`` s (default: the motion model's dt),
        update with one scan (``det``, and the laser's ``scan`` (ranges (K,), angles (K,)), from
        :meth:`ScanModel.beams`, where there is one); prune and merge. ``temper``: the exponent
        on the scan's likelihood (default ``cfg.likelihood_temper``; an agent passes its own,
        m3p.belief.calibration).
        Returns (new belief, StepInfo)."""
        M = len(belief)
        misses = None
        if self.keeps_accounts:  # accounts by mode id -> by position
            misses = (belief.misses or MissLedger.empty()).remap(id_to_position_map(belief.ids), self.n_landmarks)
        if M > STEP_CHUNK and scan is None:  # (a laser's prior is its matches, never a dense grid)
            means, covs, lw, beta, alive, aux = self._step_chunked(belief, u, det, temper, dt, misses)
        else:
            means, covs, lw, beta, alive, aux = self.step_batch(
                belief.means[None], belief.covs[None], belief.log_weights[None], belief.beta[None],
                np.ones((1, M), dtype=bool), np.asarray(u, dtype=float)[None], det.ids[None, :], det.z[None],
                temper=temper, dt=dt, misses=misses,
                scans=None if scan is None else (np.asarray(scan[0])[None], scan[1]))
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
        (flat modes b * M + m, as the planner's rollouts hold them); None for the paper's
        weight model, which keeps none."""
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
        m, P = self.motion.predict(means.reshape(-1, 3), covs.reshape(-1, 3, 3), u.reshape(-1, 2), dt)
        return m.reshape(means.shape), P.reshape(covs.shape)

    def step_batch(self, means, covs, log_w, beta, alive, u, det_ids, det_z, temper: float | None = None,
                   dt: float | None = None, misses: MissLedger | None = None, finish: bool = True, scans=None,
                   scan_repeat: int = 1):
        """One predict + update + prune over B independent mixtures (:mod:`m3p.belief.step_kernel`).

        means (B, M, 3), covs (B, M, 3, 3), log_w (B, M), beta (B, M), alive (B, M) bool; u
        (B, 2); det_ids (B, D) with -1 padding; det_z (B, D, 2). Returns (means, covs, log_w,
        beta, alive, aux): aux holds per-mode counts (B, M) ("n_pred", "n_match",
        "unexplained"), per mixture "inconsistent" and "max_loglik", and "misses", the
        detections' accounts after this scan (keys over the flat modes b * M + m, as
        ``misses`` gives them before it: :mod:`m3p.belief.misses`). ``finish=False`` returns
        the updated log-weights unnormalised and unpruned (the caller finishes over a larger
        belief). ``scans``: each mixture's laser scan, (ranges (B, K), angles (K,)), after the
        detections (:meth:`m3p.belief.scan_update.ScanModel.update`: its items count as
        "unexplained"), counted as ``scan_repeat`` identical scans (the planner's rollouts, which
        scan every few steps)."""
        dt = self.motion.dt if dt is None else dt
        temper = self.cfg.likelihood_temper if temper is None else temper
        if self._consts is None:
            self._consts = step_kernel.constants(self, POSE_RANGE_REACH, HEADING_MARGIN_CAP, SHIFT_CAP, LOG_2PI)
        out = step_kernel.step(self._consts, means, covs, log_w, beta, alive, u, det_ids, det_z, temper, dt,
                               misses, finish and scans is None)
        if scans is None:
            return out
        return self._scan_update(*out, scans, temper, finish, scan_repeat)

    def _scan_update(self, means, covs, log_w, beta, alive, aux, scans, temper, finish, repeat=1):
        """step_batch's laser update of the live modes, after the detections' (same returns)."""
        B, M = log_w.shape
        live = np.flatnonzero(alive.reshape(-1))
        m, P, gain, _, items, explained = self.scan_model.update(means.reshape(-1, 3)[live], covs.reshape(-1, 3, 3)[live],
                                                      live // M, scans[0], scans[1], temper * repeat)
        means, covs, log_w = means.copy(), covs.copy(), log_w.copy()
        means.reshape(-1, 3)[live], covs.reshape(-1, 3, 3)[live] = m, P
        log_w.reshape(-1)[live] += gain
        aux["unexplained"] = aux["unexplained"].copy()
        aux["unexplained"].reshape(-1)[live] += items * repeat
        aux["scan_items"] = np.zeros((B, M))  # the laser's share of them, of one scan
        aux["scan_items"].reshape(-1)[live] = items
        aux["n_match"] = aux["n_match"].copy()  # the returns a mode explains are its matches (the kidnap detector's)
        aux["n_match"].reshape(-1)[live] += (explained * repeat).astype(aux["n_match"].dtype)
        if finish:
            log_w, alive = self._normalise_and_prune(log_w, alive)
        return means, covs, log_w, beta, alive, aux

    def _normalise_and_prune(self, log_w, alive):
        log_w = _log_normalised(log_w)
        alive = alive & self._survivors(log_w, alive)
        return _log_normalised(np.where(alive, log_w, -np.inf)), alive

    def _survivors(self, log_w, alive):
        """Prune w <= delta_w times the heaviest mode's weight. Where one mode holds nearly all
        the weight this is the paper's w <= delta_w; the paper's absolute rule would prune at
        once every mode a little under the mean of a wide belief (docs/design.md, *Pruning*)."""
        return log_w > libm.log(self.cfg.delta_w) + log_w.max(axis=1, keepdims=True)


def _log_normalised(log_w):
    """Rows (B, M) of log-weights minus each row's log-sum-exp (scipy's logsumexp, for the
    planner's thousands of small batches, costs several times the arithmetic)."""
    m = log_w.max(axis=1, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        return log_w - (m + libm.log(libm.exp(log_w - m).sum(axis=1, keepdims=True)))
