"""Speed benchmarks behind `m3p perf [--json]`: medians over repeats on this machine.

Targets (issue 2): replan_maze_8_modes_s <= 2.0, init_maze_s <= 5, graph_build_10000_s <= 3,
belief_step_10000_modes_s <= 0.05, episode_maze_wall_over_sim <= 1.0. Static precomputations
(the visibility map, the graph) are cached on disk; the graph benchmark builds without the cache.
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


def run_perf(repeats: int = 3, log=lambda s: None) -> dict:
    from .belief import GaussianMixtureBelief, MultiHypothesisTracker
    from .belief.initial import dense_prior, stationary_settle
    from .config import Config, GraphConfig
    from .models import LandmarkSensor, UnicycleModel
    from .planning.graph import build_graph
    from .planning.m3p import M3PPlanner
    from .sim import EpisodeOptions, run_episode
    from .world import load_world

    cfg = Config()
    world = load_world("maze")
    sensor = LandmarkSensor(world)
    motion = UnicycleModel(world.motion)
    tracker = MultiHypothesisTracker(motion, sensor, cfg.tracker)
    res = {"repeats": repeats}
    truth = np.array([0.38, 3.1, 1.57])

    def init():
        rng = np.random.default_rng(0)
        b = dense_prior(world, cfg.init)

        def scans():
            while True:
                yield sensor.sample(truth, rng=rng)

        return stationary_settle(b, tracker, scans(), init_cfg)[0]

    init_cfg = cfg.init
    res["init_maze_s"], b0 = _median_time(init, repeats)
    log(f"init_maze_s {res['init_maze_s']:.3f} ({len(b0)} modes)")
    # the replan benchmark needs the 8-mode belief: the paper's (untempered) initialization
    # gives it from this pose; the default tempered one may keep a room's twin
    init_cfg = dataclasses.replace(cfg.init, likelihood_temper=1.0)
    belief8 = init()
    res["graph_build_10000_s"], _ = _median_time(
        lambda: build_graph(world, sensor, GraphConfig(n_nodes=10000), use_cache=False), repeats)
    log(f"graph_build_10000_s {res['graph_build_10000_s']:.3f}")

    rng = np.random.default_rng(1)
    big = GaussianMixtureBelief.uniform(world.sample_free(10000, rng=rng), np.diag([0.01, 0.01, 0.01]))
    det = sensor.sample(truth, rng=rng)
    res["belief_step_10000_modes_s"], _ = _median_time(lambda: tracker.step(big, np.array([0.2, 0.1]), det), repeats)
    log(f"belief_step_10000_modes_s {res['belief_step_10000_modes_s']:.4f}")

    planner = M3PPlanner(world, sensor, motion, tracker, cfg.planner, cfg.graph)
    res["replan_maze_8_modes_s"], d = _median_time(lambda: planner.plan(belief8, rng=np.random.default_rng(2)), repeats)
    res["replan_maze_8_modes_candidates"] = len(d.candidates)
    log(f"replan_maze_8_modes_s {res['replan_maze_8_modes_s']:.3f} ({len(belief8)} modes, {len(d.candidates)} candidates)")
    planner_rrt = M3PPlanner(world, sensor, motion, tracker, cfg.planner, cfg.graph, path_planner="rrtstar")
    res["replan_maze_8_modes_rrtstar_s"], _ = _median_time(
        lambda: planner_rrt.plan(belief8, rng=np.random.default_rng(2)), repeats)
    log(f"replan_maze_8_modes_rrtstar_s {res['replan_maze_8_modes_rrtstar_s']:.3f}")

    ratios = []
    for s in range(repeats):
        ep = run_episode(world, cfg, seed=s, options=EpisodeOptions(true_pose=(3.4, 0.6, -1.57)))
        ratios.append(ep.summary["wall_s"] / max(ep.summary["sim_time_s"], 1e-9))
    res["episode_maze_wall_over_sim"] = float(np.median(ratios))
    log(f"episode_maze_wall_over_sim {res['episode_maze_wall_over_sim']:.3f}")
    return res
