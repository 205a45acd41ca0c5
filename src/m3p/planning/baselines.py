"""What robots do today when they are lost, behind the same interface as M3P (issue 3).

Every planner has ``plan(belief, rng=) -> Decision`` and ``needs_replan(policy, belief,
ids_at_plan) -> reason``, and sees only the belief; the runner, tracker and initialization are
shared, so only the choice of motion differs. Each is built on a PlanningContext.

- ``random``: a Nav2 AMCL user after re-spreading particles: drive the most likely estimate to a
  random collision-free waypoint, turn in place there, repeat.
- ``spin``: Nav2's old auto-localization: spin in place, back up, repeat.
- ``greedy``: after Jensfelt and Kristensen (2001): follow the most likely mode to the nearest
  uniqueness-graph node whose observation is unique in the map, with no evaluation across modes.
- ``entropy``: Active Markov Localization (Fox, Burgard and Thrun, 1998): a fixed set of relative
  motions in the robot frame, each scored by the expected decrease of the entropy of the mode
  weights (the same batched rollouts as M3P) minus a travel cost; the best is executed, one at a
  time.
"""

from __future__ import annotations

import numpy as np

from ..errors import PlanningError
from .base import Candidate, Decision
from .infogain import evaluate_candidates, weight_entropy
from .m3p import SafePlanner
from .motions import DISTANCES, N_DIRECTIONS, local_motions
from .paths import path_length
from .policy import ConstantPolicy, PathSet, SequencePolicy


class _Baseline(SafePlanner):
    """The shared parts: the most likely mode's path policies and a full turn in place."""

    name = "baseline"

    def _full_turn(self, rng):
        rate = 0.5 * self.ctx.motion.cfg.max_turn_rate
        return self._spin(rng, 2.0 * np.pi / rate, rate)

    def _path_policy(self, belief, i, path, heading):
        return self.ctx.path_policy(int(belief.ids[i]), path, heading)

    @staticmethod
    def _candidate(belief, i, target, path, score=0.0, **extra):
        return Candidate(int(i), int(belief.ids[i]), np.asarray(target, dtype=float), np.asarray(path),
                         score=float(score), extra=extra)


class RandomWaypointPlanner(_Baseline):
    """What a Nav2 AMCL user does after re-spreading particles: drive the most likely estimate to a
    random collision-free waypoint, turn in place there, repeat."""
    name = "random"
    replan_on_mode_change = False  # an AMCL user does not look at the hypotheses

    def _plan(self, belief, rng, temper):
        i = belief.best()
        search = self.ctx.paths.from_start(belief.means[i])
        dist = search[0]
        for _ in range(50):
            wp = self.ctx.world.sample_free(1, rng=rng, margin=self.ctx.cfg.clearance_margin)[0]
            if not np.isfinite(dist[self.ctx.paths.cell(wp)]):
                continue
            try:
                path = self.ctx.paths.path(search, wp)
            except PlanningError:
                continue
            if path_length(path) < 0.3:
                continue
            policy = SequencePolicy([self._path_policy(belief, i, path, wp[2]), self._full_turn(rng)])
            return Decision(policy=policy, candidates=[self._candidate(belief, i, wp, path, score=0.0)], chosen=0)
        raise PlanningError("no reachable random waypoint")


class SpinBackupPlanner(_Baseline):
    """Nav2's old auto-localization: spin in place, back up 0.15 m where the most likely estimate
    has room behind it, repeat."""
    name = "spin"
    replan_on_mode_change = False
    backup_distance = 0.15  # m
    backup_speed = 0.1  # m/s

    def _plan(self, belief, rng, temper):
        parts = [self._full_turn(rng)]
        # back up if the most likely estimate has room behind it (as Nav2 checks its costmap)
        i = belief.best()
        n = int(round(self.backup_distance / self.backup_speed / self.ctx.motion.dt))
        x = belief.means[i][None].copy()
        u = np.array([-self.backup_speed, 0.0])
        clear = True
        for _ in range(n):
            x = self.ctx.motion.f(x, u[None])
            clear &= bool(self.ctx.world.clearance(x)[0] >= self.ctx.world.robot_radius + self.ctx.cfg.clearance_margin)
        if clear:
            parts.append(ConstantPolicy(u, n))
        return Decision(policy=SequencePolicy(parts), candidates=[], chosen=-1)


class GreedyUniquePlanner(_Baseline):
    """After Jensfelt and Kristensen (2001): follow the most likely mode to the nearest graph node
    that sees an id no other landmark carries; no evaluation across modes."""
    name = "greedy"

    def __init__(self, ctx):
        super().__init__(ctx)
        self.graph = ctx.graph
        self.unique_nodes = unique_observation_nodes(self.graph, ctx.world.unique_ids)
        self.visited = set()

    def _plan(self, belief, rng, temper):
        if len(self.unique_nodes) == 0:
            raise PlanningError("the map has no node with a unique observation")
        i = belief.best()
        search = self.ctx.paths.from_start(belief.means[i])
        poses = self.graph.nodes[self.unique_nodes]
        d = search[0][self.ctx.paths.cells(poses)]
        near = np.hypot(*(poses[:, :2] - belief.means[i, :2]).T) < 0.1
        d = np.where(near | np.isin(self.unique_nodes, list(self.visited)), np.inf, d)
        for k in np.argsort(d, kind="stable")[:20]:
            if not np.isfinite(d[k]):
                break
            try:
                path = self.ctx.paths.path(search, poses[k])
            except PlanningError:
                continue
            node = int(self.unique_nodes[k])
            self.visited.add(node)
            policy = self._path_policy(belief, i, path, poses[k, 2])
            return Decision(policy=policy, candidates=[self._candidate(belief, i, poses[k], path, target_node=node,
                                                                       score=-float(d[k]))], chosen=0)
        raise PlanningError("no reachable unique node")


class EntropyPlanner(_Baseline):
    """Active Markov Localization's greedy step over a fixed motion set."""

    name = "entropy"
    distances = DISTANCES  # m
    n_directions = N_DIRECTIONS
    travel_cost = 0.05  # nats per second of expected travel

    def _plan(self, belief, rng, temper):
        if len(belief) < 2:
            raise PlanningError("one mode: nothing to disambiguate")
        i = belief.best()
        cands, paths, heads = [], [], []
        for rel, goal, path in local_motions(self.ctx, belief.means[i], self.distances, self.n_directions):
            cands.append(self._candidate(belief, i, goal, path, relative_motion=rel.tolist()))
            paths.append(path)
            heads.append(goal[2])
        if not cands:
            raise PlanningError("no relative motion is free")
        ps = PathSet.from_paths(paths, heads)
        ctx = self.ctx
        ev = evaluate_candidates(belief, np.full(len(cands), i), ps, ctx.controller, ctx.tracker, ctx.sensor,
                                 ctx.world, horizon_steps=ctx.horizon_steps, c_fail=ctx.cfg.c_fail,
                                 time_weight=0.0, wall_cap=ctx.cfg.rollout_wall_cap, temper=temper)
        gain = weight_entropy(belief.weights) - ev.final_entropy @ belief.weights
        score = gain - self.travel_cost * ev.expected_time - self.ctx.cfg.c_fail * ev.collision_prob
        best = int(np.argmax(score))
        for k, c in enumerate(cands):
            c.score, c.gain = float(score[k]), float(gain[k])
            c.collision_prob, c.expected_time = float(ev.collision_prob[k]), float(ev.expected_time[k])
        return Decision(policy=self._path_policy(belief, i, paths[best], heads[best]), candidates=cands, chosen=best,
                        truncated=ev.truncated)


def unique_observation_nodes(graph, unique_ids) -> np.ndarray:
    """Nodes whose observation is unique in the map: they see an id that no other landmark
    carries (the identical sets of a symmetric map need not all be sampled, so comparing the
    nodes' sets with each other would call mirror images unique)."""
    cols = np.flatnonzero(np.isin(graph.id_values, unique_ids))
    if len(cols) == 0:
        return np.zeros(0, dtype=np.int64)
    sees = np.asarray(graph.A[:, cols].sum(axis=1)).ravel() > 0
    return np.flatnonzero(sees)
