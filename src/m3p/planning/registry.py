"""The planners by name: M3P and the baselines, all built on one PlanningContext."""

from __future__ import annotations

from ..errors import ConfigError
from .base import PlanningContext

PLANNERS = ("m3p", "random", "spin", "greedy", "entropy")
AMCL = "amcl"  # the AMCL baseline: a localizer of its own with its recovery motions (m3p.amcl_agent)
AGENTS = PLANNERS + (AMCL,)  # what `m3p run --planner` and `m3p bench --planners` take


def make_planner(name: str, ctx: PlanningContext, path_planner: str = "grid"):
    """A planner following the :class:`~m3p.planning.base.Planner` protocol. ``path_planner``
    ('grid' or 'rrtstar') is M3P's candidate path search; the baselines use the grid."""
    if name == "m3p":
        from .m3p import M3PPlanner

        return M3PPlanner(ctx, path_planner=path_planner)
    from . import baselines as bl

    classes = {"random": bl.RandomWaypointPlanner, "spin": bl.SpinBackupPlanner, "greedy": bl.GreedyUniquePlanner,
               "entropy": bl.EntropyPlanner}
    if name in classes:
        return classes[name](ctx)
    raise ConfigError(f"planner must be one of {', '.join(PLANNERS)}, got {name!r}")
