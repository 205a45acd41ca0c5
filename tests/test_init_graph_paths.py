import dataclasses

import numpy as np
import pytest

from m3p.config import GraphConfig
from m3p.geometry import angle_diff
from m3p.models import LandmarkSensor, UnicycleModel
from m3p.planning.graph import build_graph
from m3p.planning.paths import FreeGrid, GridPlanner, rrt_star
from m3p.planning.targets import select_targets
from m3p.belief import GaussianMixtureBelief
from m3p.agent import LocalizationAgent
from m3p.sim import SimEnv
from m3p.world import world_from_dict


def _settle(world, cfg, truth, seed=0):
    """The agent's initialization phase on a simulated robot at ``truth``: (belief, true pose)."""
    env = SimEnv(world, seed, true_pose=truth)
    agent = LocalizationAgent(world, "spin", seed, cfg)
    cmd = agent.step(env.reset())
    while agent.phase == "initializing":
        det, odom, bumped = env.step(cmd)
        cmd = agent.step(det, odom, bumped)
    return agent.belief, env.pose


def _nearest(b, truth):
    k = np.argmin(np.hypot(*(b.means[:, :2] - truth[:2]).T))
    return np.hypot(*(b.means[k, :2] - truth[:2])), abs(angle_diff(b.means[k, 2], truth[2]))


def _rooms(b, link=0.35):
    """Number of places the modes occupy (modes closer than ``link`` are one place)."""
    from scipy.cluster.hierarchy import fcluster, linkage
    if len(b) == 1:
        return 1
    return len(set(fcluster(linkage(b.means[:, :2], "single"), link, "distance")))


def test_paper_initialization_mostly_gives_one_mode_per_room_from_the_authors_start(maze, cfg):
    # the paper's initialization (the still robot's scans at full strength), over seeds 0-9:
    # one place per room nearly always, but it can lose the truth (seed 2 keeps 5 rooms)
    paper = dataclasses.replace(cfg, init=dataclasses.replace(cfg.init, likelihood_temper=1.0))
    rooms, held = 0, 0
    for seed in range(10):
        b, truth = _settle(maze, paper, np.array([0.38, 3.1, 1.57]), seed)
        b.check_invariants()
        rooms += _rooms(b) == 8
        e, h = _nearest(b, truth)
        held += bool(e < 0.1 and h < 0.1)
    assert rooms >= 8 and held >= 6, (rooms, held)


def test_default_initialization_keeps_every_room_and_the_truth(maze, cfg):
    # the default (tempered) initialization may keep two modes in a room; over seeds 0-11 it
    # never loses a room or the truth
    for seed in range(12):
        b, truth = _settle(maze, cfg, np.array([0.38, 3.1, 1.57]), seed)
        assert 8 <= len(b) <= cfg.init.max_modes_to_plan, seed
        assert _rooms(b) == 8, f"replay: _settle(maze, cfg, [0.38, 3.1, 1.57], seed={seed})"
        e, h = _nearest(b, truth)
        assert e < 0.1 and h < 0.1, f"seed {seed}: nearest mode {e:.3f} m, {h:.3f} rad off"


@pytest.mark.parametrize("heading", [1.3, 1.8])
def test_initialization_off_the_heading_grid(maze, cfg, heading):
    b, truth = _settle(maze, cfg, np.array([0.38, 3.1, heading]))
    e, h = _nearest(b, truth)
    assert e < 0.1 and h < 0.1, (e, h)


def _toy():
    # three poses' worth of landmarks: ids 1,2,3 near the left, 1,2,4 near the right
    return world_from_dict({"bounds": [0, 0, 6, 2], "landmarks": [
        {"id": 1, "x": 1.5, "y": 0.9}, {"id": 2, "x": 1.5, "y": 1.0}, {"id": 3, "x": 1.5, "y": 1.1},
        {"id": 1, "x": 5.5, "y": 0.9}, {"id": 2, "x": 5.5, "y": 1.0}, {"id": 4, "x": 5.5, "y": 1.1}]})


def test_uniqueness_graph_weights_are_hand_counted_intersections():
    w = _toy()
    s = LandmarkSensor(w)
    g = build_graph(w, s, GraphConfig(n_nodes=300, seed=4), use_cache=False)
    seen = [set(s.observe(n).ids.tolist()) for n in g.nodes]
    rng = np.random.default_rng(0)
    for a, b in rng.integers(0, len(g.nodes), size=(400, 2)):
        expect = 0 if a == b else len(seen[a] & seen[b])
        assert g.W[a, b] == expect
    assert g.W.diagonal().sum() == 0


def test_target_selection_picks_the_node_that_sees_the_unique_landmark():
    w = _toy()
    s = LandmarkSensor(w)
    g = build_graph(w, s, GraphConfig(n_nodes=2000, seed=1), use_cache=False)
    b = GaussianMixtureBelief.uniform(np.array([[0.6, 1.0, 0.0], [4.6, 1.0, 0.0]]), np.diag([1e-4, 1e-4, 1e-4]))
    t = select_targets(b, g, w, s, radius=1.0)
    for i, unique in ((0, 3), (1, 4)):
        assert unique in s.observe(t[i][0].pose).ids
        assert t[i][0].confusion == 0.0


def test_maze_targets_for_two_symmetric_modes_tell_them_apart(maze, cfg):
    s = LandmarkSensor(maze)
    g = build_graph(maze, s, cfg.graph, margin=cfg.planner.clearance_margin)
    # the two modes the paper ends with: symmetric rooms, only ids 37-40 tell them apart
    b = GaussianMixtureBelief.uniform(np.array([[1.12, 3.08, -1.78], [3.44, 0.73, 1.36]]), np.diag([1e-4] * 3))
    t = select_targets(b, g, maze, s, radius=cfg.planner.neighbourhood_radius)
    for i, tl in enumerate(t):  # each target is expected to tell the two modes apart
        assert tl[0].confusion == 0.0
        # check it directly: the same relative motion from the other mode sees other ids
        from m3p.geometry import se2_between, se2_compose
        j = 1 - i
        vj = se2_compose(b.means[j], se2_between(b.means[i], tl[0].pose))
        assert set(s.observe(tl[0].pose).ids.tolist()) != set(s.observe(vj).ids.tolist())


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_rrt_star_paths_are_collision_free_with_clearance(maze, seed):
    grid = FreeGrid(maze, 0.02, 0.015)
    path = rrt_star(grid, maze.bounds, [0.3, 1.9], [4.3, 1.9], seed=seed, iterations=3000, wall_cap=30.0, extend=0.3)
    pts = np.concatenate([np.linspace(a, b, 100) for a, b in zip(path[:-1], path[1:])])
    assert maze.clearance(pts).min() >= maze.robot_radius
    np.testing.assert_allclose(path[0], [0.3, 1.9])
    np.testing.assert_allclose(path[-1], [4.3, 1.9])
    # the same seed gives the same path
    again = rrt_star(grid, maze.bounds, [0.3, 1.9], [4.3, 1.9], seed=seed, iterations=3000, wall_cap=30.0, extend=0.3)
    np.testing.assert_array_equal(path, again)


def test_grid_paths_are_collision_free_with_clearance(maze):
    gp = GridPlanner(FreeGrid(maze, 0.02, 0.015))
    search = gp.from_start([3.4, 0.6])
    for goal in ([1.15, 3.0], [2.28, 2.2], [0.4, 0.4]):
        path = gp.path(search, goal)
        pts = np.concatenate([np.linspace(a, b, 100) for a, b in zip(path[:-1], path[1:])])
        assert maze.clearance(pts).min() >= maze.robot_radius


def test_the_controller_follows_grid_paths_through_doors_without_touching_a_wall(maze, cfg):
    # noise-free unicycle under the feedback controller, between random free poses of the maze
    # (through its 0.255 m doors): the turn-rate limit must not make it cut a corner
    from m3p.planning.policy import Controller, PathSet

    pc = cfg.planner
    gp = GridPlanner(FreeGrid(maze, pc.grid_resolution, pc.clearance_margin))
    ctl = Controller(maze.motion, pc.lookahead, pc.heading_gain)
    motion = UnicycleModel(maze.motion)
    rng = np.random.default_rng(7)
    starts = maze.sample_free(12, rng=rng, margin=pc.clearance_margin + 0.02)
    goals = maze.sample_free(12, rng=rng, margin=pc.clearance_margin + 0.02)
    paths = [gp.path(gp.from_start(s), g) for s, g in zip(starts, goals)]
    ps = PathSet.from_paths(paths, goals[:, 2])
    x, prog = starts.copy(), np.zeros(len(starts))
    done = np.zeros(len(starts), dtype=bool)
    worst = np.inf
    for _ in range(3000):
        u, prog, d = ctl.control(x, ps, prog)
        u[done] = 0.0
        x = motion.f(x, u)
        worst = min(worst, float((maze.clearance(x) - maze.robot_radius).min()))
        done |= d
        if done.all():
            break
    assert done.all(), f"{(~done).sum()} paths not finished"
    assert worst > 0.0, f"touched a wall (clearance {worst:.4f} m)"


def test_office_mirror_modes_get_a_target_that_tells_them_apart(cfg):
    # the office's last two modes after a half turn about the corridor's centre (seed 3): only
    # the end walls' markers tell them apart, far outside R; nodes that see nothing (Alg. 2
    # weight 0 by vacuity) must not crowd the telling ones out of the shortlist
    from m3p.world import load_world

    office = load_world("office")
    s = LandmarkSensor(office)
    g = build_graph(office, s, cfg.graph, margin=cfg.planner.clearance_margin)
    b = GaussianMixtureBelief.uniform(np.array([[3.34, 1.59, 2.44], [3.86, 2.01, -0.70]]), np.diag([1e-4] * 3))
    t = select_targets(b, g, office, s, radius=cfg.planner.neighbourhood_radius)
    for tl in t:
        assert tl and tl[0].confusion == 0.0, [x.confusion for x in tl]
        assert len(s.observe(tl[0].pose)) > 0


def test_a_prior_over_its_budget_is_sampled_coarser_and_still_finds_every_room(maze, cfg):
    """Memory bound of a large floor (``init.max_prior_modes``), tried on the maze with a budget
    of a fifth of its prior (step 0.05 -> 0.11 m)."""
    from m3p.belief.initial import dense_prior

    full = dense_prior(maze, cfg.init)
    small_cfg = dataclasses.replace(cfg, init=dataclasses.replace(cfg.init, max_prior_modes=len(full) // 5))
    small = dense_prior(maze, small_cfg.init)
    assert 0.8 * len(full) // 5 <= len(small) <= len(full) // 5
    grow = np.sqrt(small.covs[0, 0, 0] / full.covs[0, 0, 0])
    assert 2.0 < grow < 2.6 and np.isclose(small.covs[0, 2, 2], full.covs[0, 2, 2])
    for seed in range(4):
        b, truth = _settle(maze, small_cfg, np.array([0.38, 3.1, 1.57]), seed)
        assert _rooms(b) == 8, f"replay: seed {seed} with init.max_prior_modes={len(full) // 5}"
        e, h = _nearest(b, truth)
        assert e < 0.1 and h < 0.1, f"seed {seed}: nearest mode {e:.3f} m, {h:.3f} rad off"
