"""What every planner shares: the problem they solve, the protocol they follow, what they return.

- :class:`PlanningContext`, the problem (as OMPL's SpaceInformation): the world, the models, the
  tracker the rollouts run, the parameters, and the static products built from them once (the
  free grid and its path search, the feedback controller, the uniqueness graph on first use).
- :class:`Planner`, the protocol: ``plan(belief, rng=) -> Decision`` and ``needs_replan``.
- :class:`Decision` and :class:`Candidate`, what a replan returns and logs.
- :func:`replan_reason`, Alg. 1's break conditions, the same for every planner.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ..config import Config
from .graph import build_graph
from .paths import FreeGrid, GridPlanner, path_length
from .policy import BumpRecovery, Controller, PathPolicy


class PlanningContext:
    """World, models, tracker and parameters of the planners, with the static products built
    once: ``grid`` (FreeGrid), ``paths`` (GridPlanner), ``controller``, ``horizon_steps`` and
    ``graph`` (the uniqueness graph, built or read from the cache on first use)."""

    def __init__(self, world, sensor, motion, tracker, config: Config, use_cache: bool = True):
        self.world, self.sensor, self.motion, self.tracker = world, sensor, motion, tracker
        self.config = config
        self.cfg = config.planner
        self.use_cache = use_cache
        self.grid = FreeGrid(world, self.cfg.grid_resolution, self.cfg.clearance_margin)
        self.paths = GridPlanner(self.grid)
        self.controller = Controller(world.motion, self.cfg.lookahead, self.cfg.heading_gain)
        self.horizon_steps = int(round(self.cfg.horizon / motion.dt))
        self._graph = None
        self._berths = {}
        # the lidar's noise-free ranges (targets' confusion, rollouts), at the beams a scan is weighed by
        self.lidar = tracker.scan_model.sensor if tracker.scan_model is not None else None

    def paths_with_berth(self, berth: float) -> GridPlanner:
        """Grid paths that keep ``berth`` m more than the clearance margin from every wall
        (:mod:`m3p.planning.berth`), one planner per berth, built on first use."""
        key = round(float(berth), 6)
        if key not in self._berths:
            berth = FreeGrid(self.world, self.cfg.grid_resolution, self.cfg.clearance_margin + key)
            self._berths[key] = GridPlanner(self.grid, berth=berth, zone_cost=self.cfg.berth_cost)
        return self._berths[key]

    @property
    def graph(self):
        """The uniqueness graph of the world, built (or loaded from the cache) on first use."""
        if self._graph is None:
            self._graph = build_graph(self.world, self.sensor, self.config.graph, margin=self.cfg.clearance_margin,
                                      use_cache=self.use_cache)
        return self._graph

    def path_policy(self, mode_id: int, path, heading: float) -> PathPolicy:
        """Follow ``path`` to the final ``heading`` with the estimate of mode ``mode_id``."""
        return PathPolicy(int(mode_id), np.asarray(path), float(heading), self.controller, self.horizon_steps)


@dataclass
class Candidate:
    """One candidate policy of a replan: drive mode ``mode`` (index; ``mode_id`` its id) along
    ``path`` (P, 2) to ``target`` (x, y, theta). Scores are filled by the evaluation; ``extra``
    holds what one planner adds (Alg. 2's weight, the relative motion, ...)."""

    mode: int
    mode_id: int
    target: np.ndarray
    path: np.ndarray
    score: float = 0.0
    gain: float | None = None
    collision_prob: float | None = None
    expected_time: float | None = None
    extra: dict = field(default_factory=dict)

    @property
    def path_length(self) -> float:
        """The length of the candidate's path, m."""
        return path_length(self.path)

    def to_dict(self) -> dict:
        """JSON-able, as events.jsonl holds it."""
        d = {"mode": int(self.mode), "mode_id": int(self.mode_id), "target": [float(v) for v in self.target],
             "path": np.asarray(self.path, dtype=float).tolist(), "path_length": self.path_length,
             "score": float(self.score)}
        for k in ("gain", "collision_prob", "expected_time"):
            if getattr(self, k) is not None:
                d[k] = float(getattr(self, k))
        d.update(self.extra)
        return d


@dataclass
class Decision:
    policy: object
    candidates: list = field(default_factory=list)  # Candidate, one per evaluated policy
    chosen: int = -1
    fallback: str = ""  # why the safe action was taken, if it was
    wall_s: float = 0.0
    n_modes: int = 0
    truncated: int = 0  # rollout step at which the wall-clock safety cap stopped them (0 = never)
    estimated: bool = False  # the gains were estimated by counting hypotheses, not exact rollouts
    planned_ids: np.ndarray | None = None  # the modes planned on, when only the heaviest were

    @property
    def best(self) -> Candidate | None:
        """The chosen candidate, or None (a fallback)."""
        return self.candidates[self.chosen] if 0 <= self.chosen < len(self.candidates) else None


class Planner(Protocol):
    """What the agent drives: a name, a plan for a belief, and when to plan again."""

    name: str

    def plan(self, belief, *, rng: np.random.Generator, temper: float | None = None) -> Decision:
        """The Decision for ``belief`` (``temper``: the exponent on the rollouts' scans)."""

    def needs_replan(self, policy, belief, ids_at_plan, check_collision: bool = True, planned_ids=None,
                     keys=None) -> str:
        """The reason to plan again (Alg. 1's break conditions), or '' (``keys``: the labels the
        modes are compared by, their ids by default)."""


def replan_reason(ctx: PlanningContext, policy, belief, ids_at_plan, on_mode_change: bool = True,
                  check_collision: bool = True, planned_ids=None, keys=None) -> str:
    """Alg. 1's break conditions, shared by every planner: no policy yet, the policy finished (a
    bump recovery always runs to its end first), the modes changed, the horizon passed, or (with
    ``check_collision``: not again for a plan made because of one) a live mode is expected to hit
    an obstacle within ``collision_check_steps``. The modes are compared by ``keys`` ((M,) labels,
    their ids by default). Returns the reason, or '' to keep going."""
    if policy is None:
        return "start"
    if isinstance(policy, BumpRecovery):  # runs to its end, then the planner starts afresh
        return policy.finished_reason if policy.finished else ""
    if policy.finished:
        return policy.finished_reason
    if on_mode_change and _modes_changed(belief.ids if keys is None else keys, ids_at_plan, planned_ids):
        return "modes changed"
    if policy.expired:
        return "horizon"
    if not check_collision:
        return ""  # replanned for this once already: the new plan priced collisions in
    us = policy.preview(belief, ctx.motion, ctx.cfg.collision_check_steps)
    if len(us):
        world, motion = ctx.world, ctx.motion
        watch = (belief.weights > ctx.tracker.cfg.delta_w) & ~world.in_collision(belief.means)
        x, states = belief.means[watch], []
        for u in us:
            x = motion.f(x, np.broadcast_to(u, (len(x), 2)))
            states.append(x)
        if states and world.in_collision(np.concatenate(states)).any():  # one exact test of every step's poses
            return "expected collision"
    return ""


def _modes_changed(ids, at_plan, planned_ids=None) -> bool:
    """Whether the modes differ from those at the plan. A plan made on the heaviest modes only
    (``planned_ids``) is redone when one of those is gone."""
    if planned_ids is not None:
        return not np.isin(planned_ids, ids).all()
    return not np.array_equal(np.unique(ids), np.unique(at_plan))
