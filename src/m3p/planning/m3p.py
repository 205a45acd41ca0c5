"""The M3P planner (paper Alg. 1): targets -> candidate policies -> pick by expected gain.

``M3PPlanner.plan(belief, rng=...)`` returns a Decision: the policy to execute and every
candidate with its score (for the log). ``needs_replan`` holds Alg. 1's break conditions.
Anything that fails (no target, no path, no candidate) falls back to turning in place, which is
safe for every hypothesis, and is reported in the decision; the planner never raises.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..config import PlannerConfig
from ..errors import PlanningError
from ..geometry import angle_diff
from .graph import build_graph
from .infogain import evaluate_candidates
from .paths import FreeGrid, GridPlanner, path_length, rrt_star
from .policy import Controller, PathPolicy, PathSet, SpinPolicy
from .targets import select_targets


@dataclass
class Decision:
    policy: object
    candidates: list = field(default_factory=list)  # dicts, one per candidate
    chosen: int = -1
    fallback: str = ""  # why the safe action was taken, if it was
    wall_s: float = 0.0
    n_modes: int = 0
    truncated: int = 0  # rollout step at which the wall-clock safety cap stopped them (0 = never)


class M3PPlanner:
    name = "m3p"

    def __init__(self, world, sensor, motion, tracker, cfg: PlannerConfig, graph_cfg, path_planner: str = "grid",
                 use_cache: bool = True):
        if path_planner not in ("grid", "rrtstar"):
            raise ValueError(f"path_planner must be 'grid' or 'rrtstar', got {path_planner!r}")
        self.world, self.sensor, self.motion, self.tracker, self.cfg = world, sensor, motion, tracker, cfg
        self.path_planner = path_planner
        margin = cfg.clearance_margin
        self.graph = build_graph(world, sensor, graph_cfg, margin=margin, use_cache=use_cache)
        self.grid = FreeGrid(world, cfg.grid_resolution, margin)
        self.gridplanner = GridPlanner(self.grid) if path_planner == "grid" else None
        self.controller = Controller(world.motion, cfg.lookahead, cfg.heading_gain)
        self.horizon_steps = int(round(cfg.horizon / motion.dt))

    # ------------------------------------------------------------------ Alg. 1
    def plan(self, belief, *, rng: np.random.Generator) -> Decision:
        t0 = time.perf_counter()
        try:
            d = self._plan(belief, rng)
        except PlanningError as e:  # never exit: fall back to the safe action
            d = Decision(policy=self._spin(rng), fallback=str(e))
        except Exception as e:  # a planner bug must not stop the robot either: safe action, logged
            d = Decision(policy=self._spin(rng), fallback=f"planner error: {type(e).__name__}: {e}")
        d.wall_s = time.perf_counter() - t0
        d.n_modes = len(belief)
        return d

    def _spin(self, rng):
        sign = 1.0 if rng.random() < 0.5 else -1.0
        return SpinPolicy(sign * 0.5 * self.motion.cfg.max_turn_rate, int(round(1.0 / self.motion.dt)))

    def _plan(self, belief, rng):
        if len(belief) < 2:
            raise PlanningError("one mode: nothing to disambiguate")
        targets = select_targets(belief, self.graph, self.world, self.sensor, self.cfg.neighbourhood_radius,
                                 per_mode=self.cfg.max_targets_per_mode)
        cands = []
        for i, tl in enumerate(targets):
            search = None
            for tg in tl:
                try:
                    if self.path_planner == "grid":
                        search = search or self.gridplanner.from_start(belief.means[i])
                        path = self.gridplanner.path(search, tg.pose)
                    else:
                        seed = int(rng.integers(1, 2**31 - 1))
                        path = rrt_star(self.grid, self.world.bounds, belief.means[i], tg.pose, seed=seed,
                                        iterations=self.cfg.rrt_iterations, wall_cap=self.cfg.rrt_wall_cap,
                                        extend=self.cfg.rrt_range)
                except PlanningError:
                    continue
                if path_length(path) < 0.1 and abs(angle_diff(tg.pose[2], belief.means[i, 2])) < 0.3:
                    continue  # already there: choosing it again would replan forever on the spot
                cands.append({"mode": i, "mode_id": int(belief.ids[i]), "target": tg.pose.tolist(),
                              "target_node": tg.node, "alg2_weight": tg.alg2_weight,
                              "confusion": tg.confusion, "radius": tg.radius, "path": path})
        if not cands:
            raise PlanningError("no candidate: no target reachable")
        paths = PathSet.from_paths([c["path"] for c in cands], [c["target"][2] for c in cands])
        ev = evaluate_candidates(belief, np.array([c["mode"] for c in cands]), paths, self.controller,
                                 self.tracker, self.sensor, self.world, horizon_steps=self.horizon_steps,
                                 c_fail=self.cfg.c_fail, time_weight=self.cfg.time_weight,
                                 wall_cap=self.cfg.rollout_wall_cap)
        best = int(np.argmax(ev.score))  # every candidate is evaluated at every replan
        for k, c in enumerate(cands):
            c.update(score=float(ev.score[k]), gain=float(ev.gain[k]), collision_prob=float(ev.collision_prob[k]),
                     expected_time=float(ev.expected_time[k]), path_length=path_length(c["path"]))
            c["path"] = np.asarray(c["path"]).tolist()
        c = cands[best]
        policy = PathPolicy(c["mode_id"], np.array(c["path"]), c["target"][2], self.controller, self.horizon_steps)
        return Decision(policy=policy, candidates=cands, chosen=best, truncated=ev.truncated)

    def needs_replan(self, policy, belief, ids_at_plan) -> str:
        """Alg. 1's break conditions; returns the reason, or '' to keep going."""
        return replan_reason(policy, belief, ids_at_plan, self.motion, self.world, self.tracker.cfg.delta_w,
                             self.cfg.collision_check_steps)


def replan_reason(policy, belief, ids_at_plan, motion, world, delta_w, check_steps, on_mode_change=True) -> str:
    """Alg. 1's break conditions, shared by every planner: no policy yet, the policy finished (a
    bump recovery always runs to its end first), the modes changed, the horizon passed, or a live mode is expected to hit an obstacle within
    ``check_steps`` steps. Returns the reason, or '' to keep going."""
    if policy is None:
        return "start"
    if policy.kind == "backup":  # bump recovery runs to its end, then the planner starts afresh
        return "backed off" if policy.finished else ""
    if policy.finished:
        return "policy finished" if policy.kind == "path" else "fallback done" if policy.kind == "spin" else "done"
    if on_mode_change and (len(belief) != len(ids_at_plan) or not np.array_equal(np.sort(belief.ids),
                                                                                  np.sort(ids_at_plan))):
        return "modes changed"
    if policy.kind == "path" and policy.steps >= policy.horizon_steps:
        return "horizon"
    if getattr(policy, "after_collision_replan", False):
        return ""  # replanned for this once already: the new plan priced collisions in
    us = policy.preview(belief, motion, check_steps)
    if len(us):
        watch = (belief.weights > delta_w) & ~world.in_collision(belief.means)
        x = belief.means[watch]
        for u in us:
            x = motion.f(x, np.broadcast_to(u, (len(x), 2)))
            if world.in_collision(x).any():
                return "expected collision"
    return ""
