"""Expected information gain of candidate policies (paper IV-B.3).

For every candidate pi_c and every mode j taken as the truth, simulate the most likely belief
trajectory (noise-free motion and observations) with the tracker's own step function: the
truth starts at mu_j, the controller drives with the estimate of the candidate's own mode, and
every step the whole mixture is predicted and updated with the truth's noise-free scan. Count
the modes removed; subtract c_fail / T if the truth would collide at step T; weight by w_j.
All C x M rollouts advance together as one batch of B = C * M mixtures of M modes: the
O(M^3 L) cost of the paper runs as array operations, one Python iteration per time step.
Rollouts with the same truth and the same controls so far share one mixture (the belief is a
function of the start and the controls when everything is noise-free).

A rollout ends when its policy is done, when the candidate's own mode is removed (the executor
would replan there), when one mode is left, at a collision, or at the horizon.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..config import OBJECTIVES

SCAN_INTERVAL = 0.3  # s between a laser rollout's scans, each counted for the steps it stands for:
# noise-free scans a few centimetres apart are nearly the same, and a scan's match is most of a rollout's cost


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
                        wall_cap: float | None = None, share: bool = True, temper: float | None = None) -> Evaluation:
    """cand_modes (C,) mode index of each candidate; paths a PathSet with C rows. The rollouts
    stop at ``horizon_steps`` (so runs repeat); ``wall_cap`` (s) is a safety cap only: past it
    the rollouts end where they are and are scored as they stand (reported in ``truncated``).
    ``temper``: the exponent on the rollouts' scans, the agent's (default the tracker's configuration).
    Where the tracker has a laser's scan model, each truth's noise-free scan at its beams updates
    the mixtures too.

    ``objective`` "gain" is the paper's: expected modes removed minus c_fail / T, minus
    ``time_weight`` per expected second; "entropy_rate" (:func:`objective_score`) the expected
    decrease of the weights' entropy per second.

    Rollouts that have had the same truth and the same controls so far have the same belief
    (it starts from one belief and everything after is noise-free): they share one mixture,
    which is stepped once, until their controls differ. Candidates that all turn in place
    first share their first seconds (on the maze's 8-mode benchmark belief, 16 candidates
    share their first 2.5 s). ``share=False``: every rollout steps its own mixture (the
    reference the tests hold the shared rollouts to, bit for bit)."""
    t_start = time.perf_counter()
    truncated = 0
    M = len(belief)
    C = len(cand_modes)
    B = C * M
    cand_of = np.repeat(np.arange(C), M)  # rollout b = (candidate c, truth j)
    own = np.asarray(cand_modes)[cand_of]
    lidar = tracker.scan_model.sensor if tracker.scan_model is not None else None
    st = _Shared(belief, tracker, world, M, share, temper, lidar)
    slot = np.tile(np.arange(M), C)  # the shared mixture each rollout is in: one per truth at first
    alive = np.ones((B, M), dtype=bool)
    log_w = np.broadcast_to(belief.log_weights, (B, M)).copy()
    progress = np.zeros(B)
    active = np.ones(B, dtype=bool)
    collided_at = np.zeros(B)  # step of collision, 0 = none
    steps_used = np.zeros(B)
    rp = paths.take(cand_of)
    # a laser's rollout stands at its target for the scans its telling items need, as the
    # executor does before its certificate (m3p.agent: it holds still once settled)
    dwell = np.full(B, tracker.scan_model.tell_units) if lidar is not None else None
    arrived = np.zeros(B, dtype=bool)
    t = 0
    for t in range(1, horizon_steps + 1):
        a = np.flatnonzero(active)
        if len(a) == 0:
            break
        u, progress[a], done = controller.control(st.means[slot[a], own[a]], rp, progress[a], rows=a)
        if dwell is not None:
            arrived[a] |= done
            u[arrived[a]] = 0.0
            dwell[a[arrived[a]]] -= 1
            done = arrived[a] & (dwell[a] < 0)
        slot[a], hit, al = st.step(slot[a], u, tracker, sensor, world, t)
        collided_at[a[hit]] = t
        alive[a], log_w[a] = al, st.log_w[slot[a]]
        steps_used[a] = t
        finished = done | hit | ~al[np.arange(len(a)), own[a]] | (al.sum(axis=1) <= 1)
        active[a[finished]] = False
        if wall_cap is not None and active.any() and time.perf_counter() - t_start > wall_cap:
            truncated = t
            break
    return _evaluation(belief, alive, log_w, collided_at, steps_used * tracker.motion.dt, C, t, truncated,
                       c_fail=c_fail, time_weight=time_weight, objective=objective, rate_offset=rate_offset)


class _Shared:
    """The rollouts' mixtures, each shared by the rollouts with its truth and control history
    so far: means (S, M, 3), covs, log_w, beta, alive, the truth's pose (S, 3) and the accounts
    of negative information (over flat modes s * M + m)."""

    def __init__(self, belief, tracker, world, M, share=True, temper=None, lidar=None):
        self.M, self.share, self.temper, self.lidar = M, share, temper, lidar
        # a laser's rollouts remove a mode on the items that tell it apart (as the certificate
        # does, m3p.belief.lookalikes), not on the residuals of its match
        self.told = np.zeros((M, M)) if lidar is not None else None
        self.means, self.covs = belief.means[None].repeat(M, 0), belief.covs[None].repeat(M, 0)
        self.log_w = np.broadcast_to(belief.log_weights, (M, M)).copy()
        self.beta = np.broadcast_to(belief.beta, (M, M)).copy()
        self.alive = np.ones((M, M), dtype=bool)
        self.truth = belief.means.copy()  # mixture j's truth is mode j
        self.misses = tracker.batch_misses(belief, M)
        self.L = tracker.n_landmarks
        # mixture j's truth collides where it comes nearer a wall than the robot's radius and two
        # standard deviations of mode j's position (the pose it stands for is that uncertain);
        # starting nearer, than the radius; starting in contact, than it started (it moves clear
        # or further in)
        self.root = np.arange(M)
        sd = np.sqrt(np.linalg.eigvalsh(belief.covs[:, :2, :2])[:, -1])
        wide, start = world.robot_radius + 2.0 * sd, world.clearance(self.truth)
        self.need = np.where(start >= wide, wide, np.minimum(world.robot_radius, start)) - 1e-9

    def step(self, slots, u, tracker, sensor, world, t=1):
        """Step ``t`` (1, 2, ...) of the rollouts in mixtures ``slots`` (A,) with controls u (A, 2):
        the rollouts with the same mixture and the same controls get one new mixture. Returns
        (their new mixtures (A,), the truth collided (A,), alive (A, M))."""
        if self.share:
            rep, inv = same_history(slots, u)
        else:
            rep = inv = np.arange(len(slots))
        src, ug = slots[rep], u[rep]
        truth = tracker.motion.f(self.truth[src], ug)
        root = self.root[src]
        hit = world.clearance(truth) < self.need[root]
        ids, z = sensor.observe_batch(truth)
        sub = None if self.misses is None else self.misses.take(src, self.M, self.L)
        stride = max(1, round(SCAN_INTERVAL / tracker.motion.dt))
        scanning = self.lidar is not None and (t - 1) % stride == 0
        scans = (self.lidar.ranges(truth), self.lidar.angles) if scanning else None
        m, P, lw, bt, al, aux = tracker.step_batch(self.means[src], self.covs[src], self.log_w[src], self.beta[src],
                                                   self.alive[src], ug, ids, z, misses=sub, temper=self.temper,
                                                   scans=scans, finish=self.lidar is None, scan_repeat=stride)
        if self.lidar is not None:
            items = aux["scan_items"] if scanning else np.zeros(lw.shape)
            lw, al = self._tell(tracker, src, root, lw, al, items, len(self.lidar.angles), stride)
        self.means, self.covs, self.log_w, self.beta, self.alive, self.truth = m, P, lw, bt, al, truth
        self.root = root
        if self.misses is not None:
            self.misses = aux["misses"]
        return inv, hit[inv], al[inv]

    def _tell(self, tracker, src, root, lw, al, items, beams, repeat=1):
        """The laser's rollouts: each mixture's telling items of a scan (counted ``repeat``
        times) added up, a mode removed once they reach the scan model's ``tell_units``; the
        weights normalised over the rest."""
        items = np.where(al, items, np.inf)
        self.told = self.told[src] + np.where(al, tracker.scan_model.telling(items, beams) * repeat, 0.0)
        al = al & (self.told < tracker.scan_model.tell_units)
        al[np.arange(len(src)), root] = True  # (the truth's own mode explains its noise-free scan)
        lw = np.where(al, lw, -np.inf)
        top = lw.max(axis=1, keepdims=True)
        return lw - (top + np.log(np.exp(lw - top).sum(axis=1, keepdims=True))), al


def same_history(groups, u):
    """Rollouts in ``groups`` (A,) (each a history: the same start and the same controls so
    far) given controls u (A, 2): (rep (G,), inv (A,)), the new histories' first rollouts and
    each rollout's new history 0..G-1. The same history and bitwise the same controls: the
    same history, as everything after one start is noise-free."""
    bits = np.ascontiguousarray(u, dtype=float).view(np.int64)
    order = np.lexsort((bits[:, 1], bits[:, 0], groups))  # stable: a history's first rollout first
    g, b0, b1 = groups[order], bits[order, 0], bits[order, 1]
    new = np.ones(len(order), dtype=bool)
    new[1:] = (g[1:] != g[:-1]) | (b0[1:] != b0[:-1]) | (b1[1:] != b1[:-1])
    inv = np.empty(len(order), dtype=np.int64)
    inv[order] = np.cumsum(new) - 1
    return order[new], inv


def _evaluation(belief, alive, log_w, collided_at, duration, C, steps, truncated, *, c_fail, time_weight,
                objective, rate_offset) -> Evaluation:
    """The Evaluation of rollouts b = (candidate c, truth j), each ended with ``alive`` and
    ``log_w`` (B, M), a collision at step ``collided_at`` (B,) (0: none), after ``duration`` s."""
    M = len(belief)
    removed = (M - alive.sum(axis=1)).reshape(C, M).astype(float)
    w = belief.weights
    penalty = np.where(collided_at > 0, c_fail / np.maximum(collided_at, 1), 0.0).reshape(C, M)
    gain = removed @ w
    exp_time = duration.reshape(C, M) @ w
    ent = weight_entropy(np.where(alive, np.exp(log_w), 0.0)).reshape(C, M)
    score = objective_score(objective, w, removed, penalty, ent, exp_time, rate_offset) - time_weight * exp_time
    coll = (collided_at.reshape(C, M) > 0) @ w
    return Evaluation(score=score, gain=gain, collision_prob=coll, expected_time=exp_time,
                      removed=removed, steps=steps, final_entropy=ent, truncated=truncated)


def objective_score(objective: str, w, removed, penalty, final_entropy, expected_time, rate_offset: float):
    """(C,) the candidates' scores before the time tie-break, from rollouts under each truth j
    of weight w (M,): modes ``removed`` (C, M), the collision ``penalty`` c_fail / T (C, M),
    the weights' ``final_entropy`` (C, M) and the ``expected_time`` (C,).

    "gain" (the paper's): expected modes removed minus the expected penalty. "entropy_rate": the expected decrease of
    the weights' entropy (nats: what a scan tells, even where no mode is removed yet) per
    second of expected duration plus ``rate_offset``, minus the expected penalty."""
    if objective == "gain":
        return (removed - penalty) @ w
    if objective == "entropy_rate":
        info = weight_entropy(w) - final_entropy @ w
        return info / (expected_time + rate_offset) - penalty @ w
    raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
