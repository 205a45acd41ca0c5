"""Estimated information gain for beliefs too large for exact rollouts: counting the
hypotheses a candidate leaves (in the spirit of Corominas Murtra et al. 2008).

The exact objective (:mod:`m3p.planning.infogain`) runs the tracker on C x M mixtures of M
modes each step. Here, per candidate, the controller drives the candidate's own mode once,
noise-free; every mode then makes the same motion (the same controls, from its own pose), and
each step every mode's view is reduced to the multiset of ids it sees (a 64-bit hash). With
mode j as the truth, mode k is removed after ``scans_to_prune`` scans on which its view
differs from j's: that many scans of a landmark missed at ``p_detect`` bring a mode below
``delta_w`` under the tempered update. The rollout under truth j ends as the exact one does:
the policy is done, the candidate's own mode is removed, one mode is left, the truth
collides, or the horizon. Cost per step: C x M poses' visibility and C x M x M comparisons of
integers, instead of C x M x M tracker mode-updates; candidates whose controls have been the
same so far (all that turn in place the same way at first) have their modes at the same
poses, which are moved and looked at once.

It is a conservative estimate (views that differ only in range or bearing count as the same),
checked against the exact objective on small beliefs in the tests.
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import njit
from .infogain import Evaluation, objective_score, same_history, weight_entropy


def scans_to_prune(tracker_cfg, temper: float | None = None) -> int:
    """Scans of a missed landmark that take a mode of equal weight below delta_w (under
    ``temper``, default the configuration's)."""
    temper = tracker_cfg.likelihood_temper if temper is None else temper
    per_scan = -temper * math.log1p(-tracker_cfg.p_detect)
    return max(1, math.ceil(-math.log(tracker_cfg.delta_w) / per_scan))


def estimate_candidates(belief, cand_modes, paths, controller, tracker, sensor, world, *, horizon_steps: int,
                        c_fail: float, time_weight: float, objective: str = "gain",
                        rate_offset: float = 1.0, share: bool = True, temper: float | None = None) -> Evaluation:
    """The Evaluation of :func:`m3p.planning.infogain.evaluate_candidates`, estimated by counting,
    each step's bookkeeping compiled. Candidates whose controls have been the same so far have
    every mode at the same pose: their views are computed once (``share=False``: for each
    candidate, the reference the tests hold this to)."""
    needed, tally = _needed_kernel, _tally_kernel
    M, C = len(belief), len(cand_modes)
    motion, dt = tracker.motion, tracker.motion.dt
    K = scans_to_prune(tracker.cfg, temper)
    own = np.asarray(cand_modes)
    keys = _id_keys(sensor)
    x_own = belief.means[own].copy()
    poses = belief.means[None].copy()  # (H, M, 3) every mode's pose, per history of controls
    history = np.zeros(C, dtype=np.int64)  # each candidate's history: one for all at first
    progress = np.zeros(C)
    driving = np.ones(C, dtype=bool)
    mismatch = np.zeros((C, M, M), dtype=np.int16)  # [c, j (truth), k]: scans k's view differed
    removed_at = np.zeros((C, M, M), dtype=np.int32)  # step k was removed under truth j, 0 = not
    ended_at = np.zeros((C, M), dtype=np.int32)  # step the rollout under truth j ended
    collided_at = np.zeros((C, M), dtype=np.int32)
    t = 0
    for t in range(1, horizon_steps + 1):
        a = np.flatnonzero(driving)
        if len(a) == 0:
            break
        # the candidate's own mode follows its path; every mode makes the same motion
        u, progress[a], done = controller.control(x_own[a], paths, progress[a], rows=a)
        x_own[a] = motion.f(x_own[a], u)
        rep, inv = same_history(history[a], u) if share else (np.arange(len(a)),) * 2
        poses = motion.f(poses[history[a][rep]], u[rep][:, None, :])
        history[a] = inv
        open_ = ended_at[a] == 0  # (A, M) truths still rolling
        hit = world.in_collision(poses.reshape(-1, 3)).reshape(len(rep), M)[inv] & open_
        collided_at[a] = np.where(hit, t, collided_at[a])
        need = needed(a, open_, removed_at)
        sig = _shared_signatures(sensor, poses, need, inv, keys)
        tally(a, sig, open_, hit, done, own, K, t, mismatch, removed_at, ended_at)
        driving[a[(ended_at[a] > 0).all(axis=1)]] = False
    ended_at = np.where(ended_at == 0, t, ended_at)
    removed = ((removed_at > 0) & (removed_at <= ended_at[:, :, None])).sum(axis=2).astype(float)
    w = belief.weights
    penalty = np.where(collided_at > 0, c_fail / np.maximum(collided_at, 1), 0.0)
    gain = removed @ w
    exp_time = (ended_at * dt) @ w
    left_w = np.where((removed_at > 0) & (removed_at <= ended_at[:, :, None]), 0.0, w[None, None, :])
    ent = weight_entropy(left_w / left_w.sum(axis=2, keepdims=True))
    score = objective_score(objective, w, removed, penalty, ent, exp_time, rate_offset) - time_weight * exp_time
    return Evaluation(score=score, gain=gain, collision_prob=(collided_at > 0) @ w, expected_time=exp_time,
                      removed=removed, steps=t, final_entropy=ent)


def _id_keys(sensor):
    """A random 64-bit key per landmark id (fixed seed: the hash, not a draw of the episode)."""
    ids = sensor.lm_ids
    uniq, inv = np.unique(ids, return_inverse=True)
    k = np.random.default_rng(0x5EED).integers(1, 2**63 - 1, len(uniq), dtype=np.int64).astype(np.uint64)
    return k[inv]


def _signatures(sensor, poses, keys):
    """(N,) a hash of the multiset of ids each pose sees (0 for none)."""
    n, l = sensor.visible_pairs(poses)
    out = np.zeros(len(poses), dtype=np.uint64)
    if len(n):  # the pairs come ordered by pose: one wrapping uint64 sum per run (a multiset hash)
        start = np.flatnonzero(np.concatenate([[True], n[1:] != n[:-1]]))
        out[n[start]] = np.add.reduceat(keys[l], start)
    return out


def _shared_signatures(sensor, poses, need, inv, keys):
    """(A, M) the signatures of the views ``need`` (A, M) asks for (0 elsewhere), computed once
    for the candidates that share poses: candidate i's modes stand at ``poses[inv[i]]``."""
    G, M = poses.shape[:2]
    want = np.zeros((G, M), dtype=bool)
    i, k = np.nonzero(need)
    want[inv[i], k] = True
    want = want.ravel()
    sig = np.zeros(G * M, dtype=np.uint64)
    sig[want] = _signatures(sensor, poses.reshape(-1, 3)[want], keys)
    return np.where(need, sig.reshape(G, M)[inv], np.uint64(0))


@njit
def _needed_kernel(a, open_, removed_at):
    A, M = open_.shape
    need = np.empty((A, M), dtype=np.bool_)
    for i in range(A):
        c = a[i]
        for k in range(M):
            need[i, k] = open_[i, k]
            j = 0
            while not need[i, k] and j < M:
                need[i, k] = open_[i, j] and removed_at[c, j, k] == 0
                j += 1
    return need


@njit
def _tally_kernel(a, sig, open_, hit, done, own, K, t, mismatch, removed_at, ended_at):
    A, M = sig.shape
    for i in range(A):
        c = a[i]
        for j in range(M):
            if not open_[i, j]:
                continue
            left = 0
            for k in range(M):
                if sig[i, j] != sig[i, k]:
                    mismatch[c, j, k] += 1
                    if mismatch[c, j, k] >= K and removed_at[c, j, k] == 0:
                        removed_at[c, j, k] = t
                if removed_at[c, j, k] == 0:
                    left += 1
            if hit[i, j] or removed_at[c, j, own[c]] > 0 or left <= 1 or done[i]:
                ended_at[c, j] = t
