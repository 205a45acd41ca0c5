"""An agent that runs for days: a bounded history with a sink for all of it, nothing of one agent
written into the context agents share, operators' messages through logging, and the soak
benchmark's driver."""

import dataclasses
import logging

import numpy as np
import pytest

from m3p.agent import LocalizationAgent, make_context
from m3p.config import Config
from m3p.sim import SimEnv
from m3p.world import load_world


def _drive(agent, env, cycles, cmd=None):
    """Step agent and env together for ``cycles``; the commands issued."""
    cmd = agent.step(env.reset()) if cmd is None else cmd
    out = [tuple(cmd)]
    for _ in range(cycles):
        det, odom, bumped = env.step(cmd)
        cmd = agent.step(det, odom, bumped)
        out.append(tuple(cmd))
    return out, cmd


def test_an_agent_keeps_a_bounded_history_and_hands_all_of_it_to_its_sink():
    world = load_world("four-rooms")
    env = SimEnv(world, 3)
    agent = LocalizationAgent(world, "m3p", 3, history=4)
    seen, plans = [], []
    agent.subscribe(on_event=seen.append, on_decision=plans.append)
    _drive(agent, env, 400)
    assert len(seen) > 8 and len(plans) >= 2  # more than the history holds
    assert list(agent.events) == seen[-4:]
    assert list(agent.decisions) == plans[-4:] and agent.replans == len(plans)


def test_agents_sharing_a_context_step_as_each_would_alone():
    # the calibrated temper is each agent's own: two agents of one context, stepped in turn,
    # issue the commands each issues alone
    world = load_world("four-rooms")
    cfg = dataclasses.replace(Config(), tracker=Config().tracker.with_(temper_model="calibrated"))
    alone = []
    for seed in (1, 2):
        agent = LocalizationAgent(world, "m3p", seed, cfg, context=make_context(world, cfg))
        alone.append(_drive(agent, SimEnv(world, seed), 300)[0])
    ctx = make_context(world, cfg)
    agents = [LocalizationAgent(world, "m3p", s, cfg, context=ctx) for s in (1, 2)]
    envs = [SimEnv(world, s) for s in (1, 2)]
    cmds = [a.step(e.reset()) for a, e in zip(agents, envs)]
    together = [[tuple(c)] for c in cmds]
    for _ in range(300):
        for k in (0, 1):
            det, odom, bumped = envs[k].step(cmds[k])
            cmds[k] = agents[k].step(det, odom, bumped)
            together[k].append(tuple(cmds[k]))
    assert together == alone
    assert any(c != (0.0, 0.0) for c in alone[0][50:])  # they did drive


def test_a_planner_error_is_logged_with_its_traceback_and_the_robot_turns_in_place(caplog, monkeypatch):
    from m3p.planning.m3p import M3PPlanner

    def broken(self, belief, rng, temper):
        raise RuntimeError("a bug in the planner")

    monkeypatch.setattr(M3PPlanner, "_plan", broken)
    world = load_world("four-rooms")
    agent = LocalizationAgent(world, "m3p", 0)
    with caplog.at_level(logging.WARNING, logger="m3p"):
        _drive(agent, SimEnv(world, 0), 200)
    errors = [r for r in caplog.records if r.exc_info and "planner error" in r.getMessage()]
    assert errors and "a bug in the planner" in caplog.text
    assert any(e["type"] == "fallback" for e in agent.events)
    assert not agent.localized or len(agent.belief) == 1


def test_the_soak_run_reports_each_kidnapping_and_its_memory():
    from m3p.soak import soak

    r = soak(load_world("four-rooms"), hours=0.05, kidnap_every_s=60.0, seed=2)
    assert r["exception"] is None, r["exception"]
    assert r["sim_time_s"] == pytest.approx(180.0, abs=0.2)
    assert r["kidnappings"] == len(r["per_kidnapping"]) >= 2
    assert r["noticed"] <= r["kidnappings"] and r["recovered"] + r["wrong"] <= r["noticed"]
    assert r["certified"] <= r["recovered"] + r["wrong"] and r["certified_wrong"] <= r["certified"]
    assert r["events_kept"] <= 1000 and r["replans"] >= r["decisions_kept"]
    again = soak(load_world("four-rooms"), hours=0.05, kidnap_every_s=60.0, seed=2)
    assert again["per_kidnapping"] == r["per_kidnapping"]  # one seed, the same run


def test_the_simulator_can_kidnap_the_robot_at_any_time():
    world = load_world("four-rooms")
    env = SimEnv(world, 0)
    env.reset()
    env.step((0.0, 0.0))
    to = np.array(world.start_pose, dtype=float)
    env.kidnap(to)
    assert np.allclose(env.pose, to) and env.kidnapped_at == pytest.approx(env.t)
