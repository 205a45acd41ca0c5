"""Expected information gain of candidate policies (paper IV-B.3).

For every candidate pi_c and every mode j taken as the truth, simulate the most likely belief
trajectory (noise-free motion and observations) with the tracker's own step function: the
truth starts at mu_j, the controller drives with the estimate of the candidate's own mode, and
every step the whole mixture is predicted and updated with the truth's noise-free scan. Count
the modes removed; subtract c_fail / T if the truth would collide at step T; weight by w_j.
All C x M rollouts advance together as one batch of B = C * M mixtures of M modes: the
O(M^3 L) cost of the paper runs as array operations, one Python iteration per time step.

A rollout ends when its policy is done, when the candidate's own mode is removed (the executor
would replan there), when one mode is left, at a collision, or at the horizon.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np


@dataclass
class Evaluation:
    score: np.ndarray  # (C,) expected gain (minus collision penalty and time tie-break)
    gain: np.ndarray  # (C,) expected number of modes removed
    collision_prob: np.ndarray  # (C,) weight of hypotheses under which the robot collides
    expected_time: np.ndarray  # (C,) s, expected rollout duration
    removed: np.ndarray  # (C, M) modes removed with truth j
    steps: int  # time steps simulated
    final_entropy: np.ndarray  # (C, M) entropy (nats) of the mode weights at the rollout's end
    truncated: int = 0  # the step at which the wall-clock safety cap stopped the rollouts, 0 = never


def weight_entropy(w):
    """Entropy (nats) of mode weights along the last axis; zero weights contribute nothing."""
    w = np.asarray(w, dtype=float)
    return -(w * np.log(np.where(w > 0, w, 1.0))).sum(axis=-1)


def evaluate_candidates(belief, cand_modes, paths, controller, tracker, sensor, world, *,
                        horizon_steps: int, c_fail: float, time_weight: float,
                        objective: str = "gain", rate_offset: float = 1.0,
                        wall_cap: float | None = None) -> Evaluation:
    """cand_modes (C,) mode index of each candidate; paths a PathSet with C rows. The rollouts
    stop at ``horizon_steps`` (so runs repeat); ``wall_cap`` (s) is a safety cap only: past it
    the rollouts end where they are and are scored as they stand (reported in ``truncated``).

    ``objective`` "gain" is the paper's: expected modes removed minus c_fail / T, minus
    ``time_weight`` per expected second. "rate" divides the same expected gain by the expected
    duration plus ``rate_offset`` s (modes removed per second), then subtracts the time term."""
    t_start = time.perf_counter()
    truncated = 0
    M = len(belief)
    C = len(cand_modes)
    B = C * M
    dt = tracker.motion.dt
    cand_of = np.repeat(np.arange(C), M)  # rollout b = (candidate c, truth j)
    truth_of = np.tile(np.arange(M), C)
    own = np.asarray(cand_modes)[cand_of]
    means = np.broadcast_to(belief.means, (B, M, 3)).copy()
    covs = np.broadcast_to(belief.covs, (B, M, 3, 3)).copy()
    log_w = np.broadcast_to(belief.log_weights, (B, M)).copy()
    beta = np.broadcast_to(belief.beta, (B, M)).copy()
    alive = np.ones((B, M), dtype=bool)
    truth = belief.means[truth_of].copy()
    progress = np.zeros(B)
    active = np.ones(B, dtype=bool)
    collided_at = np.zeros(B)  # step of collision, 0 = none
    steps_used = np.zeros(B)
    rp = paths.take(cand_of)
    L = tracker.n_landmarks
    misses = tracker.batch_misses(belief, B)  # negative information charged, over flat modes b * M + m
    t = 0
    for t in range(1, horizon_steps + 1):
        a = np.flatnonzero(active)
        if len(a) == 0:
            break
        est = means[a, own[a]]
        u, progress[a], done = controller.control(est, rp, progress[a], rows=a)
        truth[a] = tracker.motion.f(truth[a], u)
        hit = world.in_collision(truth[a])
        collided_at[a[hit]] = t
        ids, z = sensor.observe_batch(truth[a])
        flat_a = (a[:, None] * M + np.arange(M)).ravel()  # the active mixtures' flat modes
        sub = None
        if misses is not None:
            to_sub = np.full(B * M, -1, dtype=np.int64)
            to_sub[flat_a] = np.arange(len(flat_a))
            sub = misses.remap(to_sub, L)
        m, P, lw, bt, al, aux = tracker.step_batch(means[a], covs[a], log_w[a], beta[a], alive[a], u, ids, z,
                                                   misses=sub)
        if misses is not None:
            misses = aux["misses"].remap(flat_a, L)
        means[a], covs[a], log_w[a], beta[a], alive[a] = m, P, lw, bt, al
        steps_used[a] = t
        finished = done | hit | ~al[np.arange(len(a)), own[a]] | (al.sum(axis=1) <= 1)
        active[a[finished]] = False
        if wall_cap is not None and active.any() and time.perf_counter() - t_start > wall_cap:
            truncated = t
            break
    removed = (M - alive.sum(axis=1)).reshape(C, M).astype(float)
    w = belief.weights
    penalty = np.where(collided_at > 0, c_fail / np.maximum(collided_at, 1), 0.0).reshape(C, M)
    gain = removed @ w
    exp_time = (steps_used.reshape(C, M) * dt) @ w
    score = _score((removed - penalty) @ w, exp_time, objective, rate_offset) - time_weight * exp_time
    coll = (collided_at.reshape(C, M) > 0) @ w
    ent = weight_entropy(np.where(alive, np.exp(log_w), 0.0)).reshape(C, M)
    return Evaluation(score=score, gain=gain, collision_prob=coll, expected_time=exp_time,
                      removed=removed, steps=t, final_entropy=ent, truncated=truncated)


def _score(expected_gain, expected_time, objective: str, rate_offset: float):
    if objective == "gain":
        return expected_gain
    if objective == "rate":
        return expected_gain / (expected_time + rate_offset)
    raise ValueError(f"objective must be 'gain' or 'rate', got {objective!r}")
