"""The LocalizationAgent on its own: driven by a minimal simulator written here (not SimEnv),
with a cycle time that varies as a real robot's does, and its argument checks."""

import math

import numpy as np
import pytest

from m3p import Command, Detection, Estimate, LocalizationAgent
from m3p.geometry import angle_diff, wrap_angle
from m3p.models import LandmarkSensor


class _Robot:
    """A unicycle that integrates each command over the cycle's dt with velocity noise, stops at
    walls (and says so), and reports its scans as Detection objects."""

    def __init__(self, world, pose, rng):
        self.world, self.pose, self.rng = world, np.array(pose, dtype=float), rng
        self.sensor = LandmarkSensor(world)

    def drive(self, cmd, dt):
        v = cmd.v + self.rng.normal(0.0, 0.005 + 0.05 * abs(cmd.v))
        w = cmd.omega + self.rng.normal(0.0, 0.015 + 0.05 * abs(cmd.omega))
        if cmd.v == 0.0 and cmd.omega == 0.0:
            v = w = 0.0
        x, y, th = self.pose
        nxt = np.array([x + v * dt * math.cos(th), y + v * dt * math.sin(th), wrap_angle(th + w * dt)])
        if self.world.in_collision(nxt[None])[0]:
            return (0.0, 0.0, dt), True
        self.pose = nxt
        return (cmd.v, cmd.omega, dt), False

    def scan(self):
        d = self.sensor.sample(self.pose, rng=self.rng)
        return [Detection(int(i), float(z[0]), float(z[1])) for i, z in zip(d.ids, d.z)]


def _localize(world, seed, max_time=200.0):
    rng = np.random.default_rng(seed)
    robot = _Robot(world, world.sample_free(1, rng=rng, margin=0.05)[0], rng)
    agent = LocalizationAgent(world, planner="m3p", seed=seed)
    cmd = agent.step(robot.scan())
    t, dts = 0.0, []
    while not agent.localized and t < max_time:
        dt = float(rng.uniform(0.05, 0.2))
        odom, bumped = robot.drive(cmd, dt)
        t += dt
        dts.append(dt)
        cmd = agent.step(robot.scan(), odometry=odom, bumped=bumped)
    return agent, robot, cmd, dts


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_agent_localizes_in_the_maze_with_a_varying_cycle_time(maze, seed):
    agent, robot, cmd, dts = _localize(maze, seed)
    replay = f"tests/test_agent.py::_localize(maze, {seed})"
    assert min(dts) < 0.07 and max(dts) > 0.18  # the cycle really varied
    assert agent.localized, replay
    best = agent.estimate
    assert isinstance(best, Estimate) and best.cov.shape == (3, 3) and best.weight >= 0.99
    err = math.hypot(best.x - robot.pose[0], best.y - robot.pose[1])
    assert err <= 0.2 and abs(angle_diff(best.theta, robot.pose[2])) <= 0.3, f"{replay}: error {err:.3f} m"
    assert cmd == Command(0.0, 0.0)  # a localized agent stops
    assert agent.t == pytest.approx(sum(dts) + agent.motion.dt)  # its clock: the dts it was given
    kinds = {e["type"] for e in agent.events}
    assert {"init", "replan", "localized"} <= kinds


def test_initialization_asks_for_still_scans_then_turning_in_place(maze):
    agent = LocalizationAgent(maze, planner="spin", seed=0)
    assert agent.phase == "initializing" and agent.estimate is None and agent.modes == []
    cmds = [agent.step([])]
    while agent.phase == "initializing" and len(cmds) < 400:
        cmds.append(agent.step([], odometry=(cmds[-1].v, cmds[-1].omega, 0.1)))
    assert cmds[0] == Command(0.0, 0.0)  # the first scans: stand still
    assert any(c.v == 0.0 and c.omega > 0.0 for c in cmds)  # seeing nothing: turn in place
    assert all(c.v == 0.0 for c in cmds[:-1])
    assert [e["type"] for e in list(agent.events)[:2]] == ["init_start", "init"]
    modes = agent.modes
    assert len(modes) > 1 and modes[0].weight >= modes[-1].weight  # heaviest first
    agent.reset()
    assert agent.phase == "initializing" and agent.belief is None


def test_bad_arguments_raise_value_errors_naming_them_and_change_nothing(maze):
    agent = LocalizationAgent(maze, planner="spin", seed=0)
    agent.step([(12, 0.8, 0.1)])
    before = (agent.t, len(agent.belief), len(agent.events), agent.phase)
    bad = [
        (dict(detections=[(12, -0.1, 0.0)]), "range"),
        (dict(detections=[(12, float("nan"), 0.0)]), "finite"),
        (dict(detections=[("x", 0.5, 0.0)]), "id"),
        (dict(detections=[(12, 0.5)]), "detections"),
        (dict(detections=5), "detections"),
        (dict(detections=[], odometry=(0.1, 0.0, -0.1)), "dt"),
        (dict(detections=[], odometry=(0.1, 0.0, 0.0)), "dt"),
        (dict(detections=[], odometry=(0.1, 0.0, 1.5)), "dt"),
        (dict(detections=[], odometry=(0.1, float("inf"), 0.1)), "odometry"),
        (dict(detections=[], odometry=(0.1, 0.0)), "odometry"),
        (dict(detections=[], bumped="yes"), "bumped"),
    ]
    for kw, word in bad:
        with pytest.raises(ValueError, match=word):
            agent.step(**kw)
        assert (agent.t, len(agent.belief), len(agent.events), agent.phase) == before, kw


def test_ids_the_map_does_not_hold_are_ignored(maze):
    a = LocalizationAgent(maze, planner="spin", seed=0)
    b = LocalizationAgent(maze, planner="spin", seed=0)
    a.step([Detection(12, 0.8, 0.1)])
    b.step([Detection(12, 0.8, 0.1), Detection(99999, 0.5, 0.0)])
    assert np.array_equal(a.belief.means, b.belief.means) and np.allclose(a.belief.log_weights, b.belief.log_weights)


def test_a_long_cycle_is_integrated_in_sub_steps_like_short_cycles(maze):
    # one 0.3 s cycle predicts as three 0.1 s cycles at the same velocity
    from m3p.belief import GaussianMixtureBelief

    rng = np.random.default_rng(0)
    pose = next(p for p in maze.sample_free(200, rng=rng, margin=0.1) if len(LandmarkSensor(maze).observe(p)) == 0)
    P = np.diag([0.02 ** 2, 0.02 ** 2, 0.05 ** 2])
    agents = []
    for cycles in ([0.3], [0.1, 0.1, 0.1]):
        a = LocalizationAgent(maze, planner="spin", seed=0)
        a.belief, a.phase = GaussianMixtureBelief.uniform(pose[None], P), "localized"
        for dt in cycles:
            a.observe([], odometry=(0.2, 0.3, dt))
        agents.append(a)
    one, three = agents
    assert one.t == pytest.approx(three.t)
    assert np.allclose(one.belief.means, three.belief.means, atol=1e-12)
    assert np.allclose(one.belief.covs, three.belief.covs, rtol=1e-9, atol=1e-15)
    assert not np.allclose(one.belief.means, pose)  # it did move
