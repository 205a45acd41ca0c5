"""The oracle bound of the benchmark (issue 3): not a planner, a yardstick.

Knowing the true pose, the shortest collision-free travel time from it to the nearest pose whose
observation separates the true hypothesis from every other one, all hypotheses moved by the
same relative motion. Candidate poses are the uniqueness graph's nodes; a node n separates
mode j when the set of ids seen at n differs from the set mode j would see after the same
relative motion (mu_j (+) (mu_t (-) n)), or when that moved pose is in collision. Travel time
is the longer of the grid path length over the maximum speed and the heading change over the
maximum turn rate (a lower bound for a unicycle).
"""

from __future__ import annotations

import numpy as np

from ..geometry import angle_diff, se2_between, se2_compose
from ..planning.graph import id_incidence


def oracle_travel_time(ctx, belief, truth) -> float | None:
    """Seconds, or None if no node separates every hypothesis (or none is reachable), or where
    the robot has a lidar (views told apart by ids bound a marker robot, not a laser's).
    ``ctx``: the agent's PlanningContext (its graph and grid paths)."""
    if ctx.lidar is not None:
        return None
    world, sensor, motion_cfg, graph, gridplanner = ctx.world, ctx.sensor, ctx.world.motion, ctx.graph, ctx.paths
    truth = np.asarray(truth, dtype=float)
    e = np.hypot(*(belief.means[:, :2] - truth[:2]).T) + 0.3 * np.abs(angle_diff(belief.means[:, 2], truth[2]))
    t = int(np.argmin(e))
    true_mode = belief.means[t] if e[t] < 0.3 else truth
    others = np.delete(belief.means, t, axis=0) if e[t] < 0.3 else belief.means
    nodes = graph.nodes
    rel = se2_between(true_mode[None], nodes)  # (N, 3) the motion from the true mode to each node
    if len(others):
        moved = se2_compose(others[:, None, :], rel[None, :, :]).reshape(-1, 3)  # (J * N, 3)
        A_moved = id_incidence(sensor, moved, graph.id_values)
        A_rep = graph.A[np.tile(np.arange(len(nodes)), len(others))]
        differs = np.diff((A_rep != A_moved).tocsr().indptr) > 0
        blocked = world.in_collision(moved)
        sep = (differs | blocked).reshape(len(others), len(nodes)).all(axis=0)
    else:
        sep = np.ones(len(nodes), dtype=bool)
    if not sep.any():
        return None
    dist = gridplanner.from_start(truth)[0]
    d = dist[gridplanner.cells(nodes[sep])]
    turn = np.abs(angle_diff(nodes[sep, 2], truth[2]))
    # a unicycle needs at least the longer of the drive and the turn
    tt = np.maximum(d / motion_cfg.max_speed, turn / motion_cfg.max_turn_rate)
    tt = tt[np.isfinite(tt)]
    return float(tt.min()) if len(tt) else None
