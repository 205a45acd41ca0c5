"""M3P's grid paths keep a berth from the walls wherever they can (m3p.planning.berth)."""

import numpy as np
import pytest

from m3p.config import Config
from m3p.planning.berth import MAX_BERTH, berth_for
from m3p.planning.paths import FreeGrid, GridPlanner, path_length
from m3p.world import load_world
from m3p.world.generate import rooms_world, write_map_world

BERTH = 0.04


@pytest.fixture(scope="module")
def worlds(tmp_path_factory):
    d = tmp_path_factory.mktemp("building")
    write_map_world(rooms_world(2, 3, seed=0, wall=0.1), d / "b.yaml", resolution=0.05, thickness=0.1)
    return [load_world("maze"), load_world("office"), load_world(d / "b.yaml")]


def _dense(path, step=0.005):
    return np.concatenate([np.linspace(a, b, max(2, int(np.hypot(*(b - a)) / step) + 1))
                           for a, b in zip(path[:-1], path[1:])])


def test_the_berth_follows_the_modes_std_rounded_up():
    cov = np.diag([0.01 ** 2, 0.004 ** 2, 0.1])
    assert berth_for(cov, 0.03, 2.0) == pytest.approx(0.05)  # 0.03 + 2 x 0.01
    assert berth_for(np.diag([0.0101 ** 2, 0.0, 0.0]), 0.03, 2.0) == pytest.approx(0.06)  # rounded up
    assert berth_for(np.diag([1.0, 1.0, 0.0]), 0.03, 2.0) == MAX_BERTH
    assert berth_for(cov, 0.0, 0.0) == 0.0
    assert berth_for(np.zeros((3, 3)), 0.03, 0.0) == pytest.approx(0.03)


def test_paths_with_a_berth_keep_it_where_they_can_and_reach_what_the_margin_reaches(worlds):
    cfg = Config().planner
    zone_len = {"margin": 0.0, "berth": 0.0}
    length = {"margin": 0.0, "berth": 0.0}
    n = 0
    for world in worlds:
        base = FreeGrid(world, cfg.grid_resolution, cfg.clearance_margin)
        planners = {"margin": GridPlanner(base),
                    "berth": GridPlanner(base, berth=FreeGrid(world, cfg.grid_resolution, cfg.clearance_margin + BERTH),
                                         zone_cost=cfg.berth_cost)}
        rng = np.random.default_rng(5)
        starts = world.sample_free(10, rng=rng, margin=cfg.clearance_margin + 0.01)
        for s in starts:
            goals = s[None, :] + np.column_stack([rng.uniform(-1.2, 1.2, (6, 2)), np.zeros(6)])
            goals = goals[base.free_many(goals)]
            searches = {k: p.from_start(s, goals) for k, p in planners.items()}
            for g in goals:
                reached = {k: np.isfinite(searches[k][0][p.cell(g)]) for k, p in planners.items()}
                assert reached["margin"] == reached["berth"]  # the zone costs more; it is not a wall
                if not reached["margin"]:
                    continue
                n += 1
                for k, p in planners.items():
                    path = p.path(searches[k], g)
                    np.testing.assert_allclose(path[-1], g[:2])
                    pts = _dense(path)
                    clear = world.clearance(pts) - world.robot_radius
                    assert clear.min() >= 0.0  # collision free
                    seg = np.hypot(*np.diff(pts, axis=0).T)
                    zone_len[k] += float(seg[clear[1:] < cfg.clearance_margin + BERTH].sum())
                    length[k] += path_length(path)
    assert n >= 60
    # the berth's paths spend far less of their length within it, for a little more length
    assert zone_len["berth"] < 0.5 * zone_len["margin"], zone_len
    assert length["berth"] < 1.1 * length["margin"], length


def test_an_empty_zone_gives_the_search_without_one_to_the_bit():
    from m3p.planning.grid_search import goal_search
    from m3p.planning.paths import NO_ZONE

    world = load_world("maze")
    g = FreeGrid(world, 0.02, 0.015)
    gp = GridPlanner(g)
    src = gp.cell([0.4, 0.4])
    goals = gp.cells(world.sample_free(8, rng=np.random.default_rng(0), margin=0.05))
    a = goal_search(g.mask, 0.02, src, goals, NO_ZONE, 4.0)
    b = goal_search(g.mask, 0.02, src, goals, np.zeros_like(g.mask), 4.0)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_m3ps_candidates_keep_their_modes_berth(maze):
    import copy

    from m3p.agent import make_context
    from m3p.belief import GaussianMixtureBelief
    from m3p.planning.m3p import M3PPlanner

    ctx = make_context(maze, Config())
    margin_only = copy.copy(ctx)
    margin_only.cfg = ctx.cfg.with_(berth_sigmas=0.0)
    rng = np.random.default_rng(3)
    means = maze.sample_free(8, rng=rng, margin=0.02)
    P = np.diag([0.006 ** 2, 0.006 ** 2, 0.02 ** 2])  # 2 std: a berth of 2 cm
    b = GaussianMixtureBelief(means, np.stack([P] * 8), np.full(8, -np.log(8)), np.zeros(8))
    zone = {}
    for name, c in (("berth", ctx), ("margin", margin_only)):
        d = M3PPlanner(c).plan(b, rng=np.random.default_rng(0))
        assert d.candidates and not d.fallback
        pts = np.concatenate([_dense(cd.path) for cd in d.candidates])
        clear = maze.clearance(pts) - maze.robot_radius
        assert clear.min() >= 0.0
        zone[name] = float((clear < ctx.cfg.clearance_margin + 0.02).mean())
    assert zone["berth"] < 0.6 * zone["margin"], zone
