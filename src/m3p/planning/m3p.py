"""The M3P planner (paper Alg. 1): targets -> candidate policies -> pick by expected gain.

``M3PPlanner.plan(belief, rng=...)`` returns a Decision: the policy to execute and every
candidate with its score (for the log). ``needs_replan`` holds Alg. 1's break conditions.
Anything that fails (no target, no path, no candidate) falls back to turning in place, which is
safe for every hypothesis, and is reported in the decision; the planner never raises.
"""

from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np

from ..errors import ConfigError, PlanningError
from ..geometry import angle_diff
from ..jit import map_in_threads
from .base import Candidate, Decision, PlanningContext, replan_reason
from .berth import berth_planner, grid_paths
from .counting import estimate_candidates
from .infogain import evaluate_candidates
from .motions import local_motions
from .paths import path_length, rrt_star
from .policy import PathSet, SpinPolicy
from .safety import unplanned_collisions
from .targets import select_targets

log = logging.getLogger(__name__)

PATH_PLANNERS = ("grid", "rrtstar")


class SafePlanner:
    """A planner that never raises: a PlanningError or any bug becomes the safe action
    (turning in place, safe for every hypothesis of a disc robot), reported in the Decision.
    Subclasses write ``_plan(belief, rng) -> Decision``."""

    name = "planner"
    replan_on_mode_change = True
    fallback_seconds = 1.0

    def __init__(self, ctx: PlanningContext):
        self.ctx = ctx

    def plan(self, belief, *, rng: np.random.Generator, temper: float | None = None) -> Decision:
        """The Decision for ``belief``; ``temper``: the exponent on the rollouts' scans (the
        agent's, m3p.belief.calibration; default the configuration's)."""
        t0 = time.perf_counter()
        try:
            d = self._plan(belief, rng, temper)
        except PlanningError as e:  # never exit: the safe action, reported
            d = Decision(policy=self._spin(rng, self.fallback_seconds), fallback=str(e))
        except Exception as e:  # a planner bug must not stop the robot either: safe action, logged
            log.exception("%s planner error: turning in place", self.name)
            d = Decision(policy=self._spin(rng, self.fallback_seconds), fallback=f"planner error: {type(e).__name__}: {e}")
        d.wall_s = time.perf_counter() - t0
        d.n_modes = len(belief)
        return d

    def needs_replan(self, policy, belief, ids_at_plan, check_collision: bool = True, planned_ids=None,
                     keys=None) -> str:
        """Alg. 1's break conditions (:func:`m3p.planning.base.replan_reason`): the reason to plan again, or ''."""
        return replan_reason(self.ctx, policy, belief, ids_at_plan, self.replan_on_mode_change, check_collision,
                             planned_ids, keys)

    def _spin(self, rng, seconds, rate=None):
        rate = 0.5 * self.ctx.motion.cfg.max_turn_rate if rate is None else rate
        sign = 1.0 if rng.random() < 0.5 else -1.0
        return SpinPolicy(sign * rate, int(round(seconds / self.ctx.motion.dt)))

    def _plan(self, belief, rng, temper) -> Decision:
        raise NotImplementedError


class M3PPlanner(SafePlanner):
    """The paper's Multi-Modal Motion Planner: targets from the uniqueness graph for each mode,
    candidate paths to them (and the local motions where enabled), every candidate scored by
    rollouts of the belief under each hypothesised truth; the best is executed until Alg. 1's
    break conditions."""
    name = "m3p"

    def __init__(self, ctx: PlanningContext, path_planner: str = "grid"):
        if path_planner not in PATH_PLANNERS:
            raise ValueError(f"path_planner must be 'grid' or 'rrtstar', got {path_planner!r}")
        if path_planner == "rrtstar":
            try:
                import ompl  # noqa: F401  (OMPL is an extra: fail now, not at the first replan)
            except ImportError:
                raise ConfigError("path_planner 'rrtstar' needs OMPL: pip install 'm3p[rrtstar]'") from None
        super().__init__(ctx)
        self.path_planner = path_planner
        ctx.graph  # built (or read from the cache) now, not at the first replan

    # ------------------------------------------------------------------ Alg. 1
    def _plan(self, belief, rng, temper):
        ctx, cfg = self.ctx, self.ctx.cfg
        if len(belief) < 2:
            raise PlanningError("one mode: nothing to disambiguate")
        wide = len(belief) > cfg.max_planning_modes
        full, belief = belief, _heaviest(belief, cfg.max_planning_modes)
        targets = select_targets(belief, ctx.graph, ctx.world, ctx.sensor, cfg.neighbourhood_radius,
                                 per_mode=cfg.max_targets_per_mode, lidar=ctx.lidar)
        cands = []
        for i, (tl, mode_paths) in enumerate(zip(targets, self._paths(belief, targets, rng))):
            for tg, path in zip(tl, mode_paths):
                if path is None:
                    continue
                if path_length(path) < 0.1 and abs(angle_diff(tg.pose[2], belief.means[i, 2])) < 0.3:
                    continue  # already there: choosing it again would replan forever on the spot
                cands.append(Candidate(i, int(belief.ids[i]), np.asarray(tg.pose, dtype=float), np.asarray(path),
                                       extra={"target_node": tg.node, "alg2_weight": tg.alg2_weight,
                                              "confusion": tg.confusion, "radius": tg.radius}))
        if cfg.local_motions:
            cands += self._local(belief)
        if not cands:
            raise PlanningError("no candidate: no target reachable")
        paths = PathSet.from_paths([c.path for c in cands], [c.target[2] for c in cands])
        kw = dict(horizon_steps=ctx.horizon_steps, c_fail=cfg.c_fail, time_weight=cfg.time_weight,
                  objective=cfg.objective, rate_offset=cfg.rate_offset, temper=temper)
        modes = np.array([c.mode for c in cands])
        args = (belief, modes, paths, ctx.controller, ctx.tracker, ctx.sensor, ctx.world)
        # (the counting estimate compares the ids in view: a laser's scans need the rollouts)
        estimated = len(cands) * len(belief) ** 2 > cfg.exact_rollout_limit and ctx.lidar is None
        if estimated:
            ev = estimate_candidates(*args, **kw)
        else:
            ev = evaluate_candidates(*args, wall_cap=cfg.rollout_wall_cap, **kw)
        score, coll = ev.score, ev.collision_prob
        if wide:
            score, coll = self._with_unplanned(full, belief, modes, paths, score, coll)
        best = int(np.argmax(score))  # every candidate is evaluated at every replan
        for k, c in enumerate(cands):
            c.score, c.gain = float(score[k]), float(ev.gain[k])
            c.collision_prob, c.expected_time = float(coll[k]), float(ev.expected_time[k])
        c = cands[best]
        return Decision(policy=ctx.path_policy(c.mode_id, c.path, c.target[2]), candidates=cands, chosen=best,
                        truncated=ev.truncated, estimated=estimated, planned_ids=belief.ids.copy() if wide else None)

    def _local(self, belief):
        """The local motion set (:mod:`m3p.planning.motions`) from the heaviest mode, as
        candidates of that mode."""
        i = belief.best()
        return [Candidate(i, int(belief.ids[i]), goal, np.asarray(path), extra={"relative_motion": rel.tolist()})
                for rel, goal, path in local_motions(self.ctx, belief.means[i])]

    def _paths(self, belief, targets, rng):
        """Each mode's path to each of its targets (None where none is found): grid paths
        with a berth (:mod:`m3p.planning.berth`), the modes' searches on the machine's cores,
        or RRT* on the clearance-margin grid, one after another (their seeds in order)."""
        ctx, cfg = self.ctx, self.ctx.cfg
        poses = [[t.pose for t in tl] for tl in targets]
        if self.path_planner == "grid":
            planners = [berth_planner(ctx, belief.covs[i]) for i in range(len(targets))]  # built here, once
            return map_in_threads(lambda i: grid_paths(planners[i], belief.means[i], poses[i]), range(len(targets)))
        out = []
        for i, mode_poses in enumerate(poses):
            out.append([])
            for pose in mode_poses:
                seed = int(rng.integers(1, 2**31 - 1))
                try:
                    out[-1].append(rrt_star(ctx.grid, ctx.world.bounds, belief.means[i], pose, seed=seed,
                                            iterations=cfg.rrt_iterations, wall_cap=cfg.rrt_wall_cap,
                                            extend=cfg.rrt_range))
                except PlanningError:
                    out[-1].append(None)
        return out

    def _with_unplanned(self, full, planned, modes, paths, score, coll):
        """Scores and collision probabilities with the modes the plan was not made on priced
        in (:mod:`m3p.planning.safety`), over ``collision_check_steps``: the planned belief's
        scores less their collisions' penalty, in the planned belief's weights (the full
        weights over the planned mass), and the collision probability over the whole belief."""
        ctx, cfg = self.ctx, self.ctx.cfg
        on_plan = np.isin(full.ids, planned.ids)
        rest = ~on_plan & ~ctx.world.in_collision(full.means)
        mass = float(np.exp(np.logaddexp.reduce(full.log_weights[on_plan])))
        pen, hit = unplanned_collisions(planned.means[modes], full.means[rest], full.weights[rest], paths, ctx.controller,
                                        ctx.motion, ctx.world, steps=cfg.collision_check_steps, c_fail=cfg.c_fail)
        return score - pen / mass, mass * coll + hit


def _heaviest(belief, k: int):
    """The belief planned on: its ``k`` heaviest modes, renormalised (ties: the lower index).
    The tracker keeps every mode; a belief this wide is replanned on as modes fall away."""
    if len(belief) <= k:
        return belief
    sub = belief.subset(np.sort(np.argsort(-belief.log_weights, kind="stable")[:k]))
    return dataclasses.replace(sub, log_weights=sub.log_weights - np.logaddexp.reduce(sub.log_weights))
