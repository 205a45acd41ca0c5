"""Speed benchmarks behind `m3p perf [--json]`: medians over repeats on this machine.

Targets (the scale issue's, stricter than the first ones in brackets): replan_maze_8_modes_s
<= 0.2 (2.0), belief_step_10000_modes_s <= 0.02 (0.05), agent_step_track_s <= 0.01,
replan_rooms64_s and replan_144_modes_s <= 2, init_rooms64_s <= 10, init_maze_s <= 5,
graph_build_10000_s <= 3, episode_maze_wall_over_sim <= 1.0; the lidar's (271 beams):
lidar_step_16_modes_s <= 0.01, lidar_replan_16_modes_s <= 1.0, lidar_init_office_s <= 5. The agent's cycle on a
robot: agent_step_track_s (tracking 8 modes, no replan) and agent_step_replan_s (a cycle that
replans; agent_step_replan_max_s the worst seen), from the paper's 8-mode belief in the maze.
Building scale: init_rooms64_s once, replan_rooms64_s (rooms 8 x 8) and replan_144_modes_s
(rooms 12 x 12, a mode in every room) the median over repeats of a fresh planner's first
replan. Static precomputations (the visibility map, the graph) are cached on disk; the graph
benchmark builds without the cache.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np


def _median_time(fn, repeats):
    ts = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out


def _initialized(world, cfg, pose, seed=0, context=None):
    """(agent, env) right after the agent's initialization at ``pose``."""
    from .agent import LocalizationAgent
    from .sim import SimEnv

    env = SimEnv(world, seed, true_pose=pose)
    agent = LocalizationAgent(world, "m3p", seed, cfg, context=context)
    cmd = agent.observe(env.reset())
    while agent.phase == "initializing":
        det, odom, bumped = env.step(cmd)
        cmd = agent.observe(det, odom, bumped)
    return agent, env


def _agent_cycles(agent, env, steps: int):
    """Wall time of each agent.step of ``steps`` cycles, split into cycles with and without a replan."""
    t0 = time.perf_counter()
    cmd = agent.decide()  # the first replan, on the whole initial belief
    replan, track = [time.perf_counter() - t0], []
    for _ in range(steps):
        if agent.localized:
            break
        det, odom, bumped = env.step(cmd)
        n = agent.replans
        t0 = time.perf_counter()
        cmd = agent.step(det, odom, bumped)
        (replan if agent.replans > n else track).append(time.perf_counter() - t0)
    return replan, track


def run_perf(repeats: int = 3, log=lambda s: None, config=None) -> dict:
    """The figures, with ``config`` (a :class:`m3p.config.Config`; default the defaults): the
    cost of a setting (``m3p perf --config FILE``) on the same beliefs as the defaults'."""
    from .agent import make_context
    from .belief import GaussianMixtureBelief
    from .config import Config, GraphConfig
    from .planning.graph import build_graph
    from .planning.m3p import M3PPlanner
    from .sim import EpisodeOptions, run_episode
    from .world import load_world

    cfg = config or Config()
    world = load_world("maze")
    res = {"repeats": repeats}
    truth = np.array([0.38, 3.1, 1.57])

    # the agent's whole initialization (dense prior, still scans, turning in place)
    ctx = make_context(world, cfg)
    ctx.graph  # (static: read from the cache, not part of the initialization)
    res["init_maze_s"], (agent0, _) = _median_time(lambda: _initialized(world, cfg, truth, context=ctx), repeats)
    log(f"init_maze_s {res['init_maze_s']:.3f} ({len(agent0.belief)} modes)")
    # the replan benchmark needs the 8-mode belief: the paper's (untempered) initialization
    # gives it from this pose; the default tempered one may keep a room's twin
    paper = dataclasses.replace(cfg, init=dataclasses.replace(cfg.init, likelihood_temper=1.0))
    agent8, env8 = _initialized(world, paper, truth)
    belief8 = agent8.belief
    sensor, tracker = ctx.sensor, ctx.tracker
    res["graph_build_10000_s"], _ = _median_time(
        lambda: build_graph(world, sensor, GraphConfig(n_nodes=10000), use_cache=False), repeats)
    log(f"graph_build_10000_s {res['graph_build_10000_s']:.3f}")

    rng = np.random.default_rng(1)
    big = GaussianMixtureBelief.uniform(world.sample_free(10000, rng=rng), np.diag([0.01, 0.01, 0.01]))
    det = sensor.sample(truth, rng=rng)
    res["belief_step_10000_modes_s"], _ = _median_time(lambda: tracker.step(big, np.array([0.2, 0.1]), det), repeats)
    log(f"belief_step_10000_modes_s {res['belief_step_10000_modes_s']:.4f}")

    planner = M3PPlanner(ctx)
    res["replan_maze_8_modes_s"], d = _median_time(lambda: planner.plan(belief8, rng=np.random.default_rng(2)), repeats)
    res["replan_maze_8_modes_candidates"] = len(d.candidates)
    log(f"replan_maze_8_modes_s {res['replan_maze_8_modes_s']:.3f} ({len(belief8)} modes, {len(d.candidates)} candidates)")
    planner_rrt = M3PPlanner(ctx, path_planner="rrtstar")
    res["replan_maze_8_modes_rrtstar_s"], _ = _median_time(
        lambda: planner_rrt.plan(belief8, rng=np.random.default_rng(2)), repeats)
    log(f"replan_maze_8_modes_rrtstar_s {res['replan_maze_8_modes_rrtstar_s']:.3f}")

    # one agent cycle on a robot: tracking only, and with a replan (the worst case)
    replan, track = _agent_cycles(agent8, env8, 300)
    res["agent_step_replan_s"] = float(np.median(replan)) if replan else None
    res["agent_step_replan_max_s"] = float(np.max(replan)) if replan else None
    res["agent_step_track_s"] = float(np.median(track)) if track else None
    log(f"agent_step_track_s {res['agent_step_track_s']:.4f}, agent_step_replan_s {res['agent_step_replan_s']:.3f} "
        f"(max {res['agent_step_replan_max_s']:.3f}; {len(track)} tracking and {len(replan)} replanning cycles)")

    ratios = []
    for s in range(repeats):
        ep = run_episode(world, cfg, seed=s, options=EpisodeOptions(true_pose=(3.4, 0.6, -1.57)))
        ratios.append(ep.summary["wall_s"] / max(ep.summary["sim_time_s"], 1e-9))
    res["episode_maze_wall_over_sim"] = float(np.median(ratios))
    log(f"episode_maze_wall_over_sim {res['episode_maze_wall_over_sim']:.3f}")
    res.update(_building_scale(log, repeats, cfg))
    res.update(_lidar(log, repeats, cfg))
    return res


def _first_replans(ctx, belief, repeats):
    """The median planning time of ``repeats`` fresh planners' first replan at ``belief`` (one
    replan, about a second at building scale, varies by a half between runs), and the last
    decision."""
    from .planning.m3p import M3PPlanner

    ds = [M3PPlanner(ctx).plan(belief, rng=np.random.default_rng(2)) for _ in range(repeats)]
    return float(np.median([d.wall_s for d in ds])), ds[-1]


def _building_scale(log, repeats: int = 1, cfg=None) -> dict:
    """Building scale: rooms --rows 8 --cols 8 (64 identical rooms, 10 x 15 m): the
    initialization from its start pose (once) and the first replan at the belief it leaves;
    and a replan at 144 live modes (rooms 12 x 12, one mode per room at the same place in
    it); each replan the median of ``repeats`` fresh planners."""
    from .agent import make_context
    from .belief import GaussianMixtureBelief
    from .config import Config
    from .world.generate import rooms_world
    from .world.loader import world_from_dict

    cfg, res = cfg or Config(), {}
    w64 = world_from_dict(rooms_world(8, 8, seed=0), source="rooms-8x8")
    ctx = make_context(w64, cfg)
    ctx.graph
    t0 = time.perf_counter()
    agent, _ = _initialized(w64, cfg, w64.start_pose, context=ctx)
    res["init_rooms64_s"] = time.perf_counter() - t0
    res["init_rooms64_modes"] = len(agent.belief)
    res["replan_rooms64_s"], d = _first_replans(ctx, agent.belief, repeats)
    res["replan_rooms64_candidates"] = len(d.candidates)
    log(f"init_rooms64_s {res['init_rooms64_s']:.2f} ({len(agent.belief)} modes), replan_rooms64_s "
        f"{res['replan_rooms64_s']:.2f} ({len(d.candidates)} candidates{', estimated' if d.estimated else ''})")
    d12 = rooms_world(12, 12, seed=0)
    w144 = world_from_dict(d12, source="rooms-12x12")
    ctx = make_context(w144, cfg)
    ctx.graph
    w, h, c = 1.2, 1.2, 0.7  # the generator's room layout, scale 1
    p = np.array(d12["start_pose"], dtype=float)
    means = np.array([[p[0] + k * w, p[1] + r * (h + c), p[2]] for r in range(12) for k in range(12)])
    b = GaussianMixtureBelief.uniform(means, np.diag([0.02 ** 2, 0.02 ** 2, 0.03 ** 2]))
    res["replan_144_modes_s"], d = _first_replans(ctx, b, repeats)
    res["replan_144_modes_candidates"] = len(d.candidates)
    log(f"replan_144_modes_s {res['replan_144_modes_s']:.2f} ({len(b)} modes, {len(d.candidates)} candidates)")
    import resource

    res["perf_peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return res


def _lidar(log, repeats: int = 1, cfg=None) -> dict:
    """The lidar (271 beams): a tracker step and a fresh planner's first replan at 16 modes (one
    in each room of rooms 4 x 4 --lidar, at the same place in it), and the initialization's
    global match of one scan in the office's walls (7.2 x 3.6 m)."""
    from .agent import make_context
    from .belief import GaussianMixtureBelief
    from .belief.scan_init import scan_prior
    from .config import Config
    from .models import Detections
    from .models.lidar import LidarSensor
    from .world.generate import LIDAR, office_world, rooms_world, with_lidar
    from .world.loader import world_from_dict

    cfg, res = cfg or Config(), {}
    d = with_lidar(rooms_world(4, 4, seed=0))
    w16 = world_from_dict(d, source="rooms-4x4-lidar")
    ctx = make_context(w16, cfg)
    w, h, c = 1.2, 1.2, 0.7  # the generator's room layout, scale 1
    p = np.array(d["start_pose"], dtype=float)
    means = np.array([[p[0] + k * w, p[1] + r * (h + c), p[2]] for r in range(4) for k in range(4)])
    b = GaussianMixtureBelief.uniform(means, np.diag([0.02 ** 2, 0.02 ** 2, 0.03 ** 2]))
    scan = ctx.tracker.scan_model.beams(LidarSensor(w16).sample(p, rng=np.random.default_rng(0)))
    u = np.array([0.2, 0.1])
    res["lidar_step_16_modes_s"], _ = _median_time(lambda: ctx.tracker.step(b, u, Detections.empty(), scan=scan),
                                                   max(repeats, 5))
    res["lidar_replan_16_modes_s"], dec = _first_replans(ctx, b, repeats)
    log(f"lidar_step_16_modes_s {res['lidar_step_16_modes_s']:.4f}, lidar_replan_16_modes_s "
        f"{res['lidar_replan_16_modes_s']:.2f} ({len(dec.candidates)} candidates)")
    office = world_from_dict({**office_world(), "landmarks": [], "lidar": dict(LIDAR)}, source="office-lidar")
    octx = make_context(office, cfg)
    pose = office.sample_free(1, rng=np.random.default_rng(3))[0]
    beams = octx.tracker.scan_model.beams(LidarSensor(office).sample(pose, rng=np.random.default_rng(4)))
    res["lidar_init_office_s"], prior = _median_time(
        lambda: scan_prior(octx.tracker.scan_model, office, *beams, cfg.init.likelihood_temper, cfg.tracker.delta_w),
        repeats)
    log(f"lidar_init_office_s {res['lidar_init_office_s']:.2f} ({len(prior)} modes)")
    return res
