"""The calibrated temper (TrackerConfig.temper_model = "calibrated", m3p.belief.calibration):
full strength while the scans surprise the model no more than it expects, the floor when the
robot misses and invents detections the model does not hold."""

import dataclasses

import numpy as np
import pytest

from m3p.agent import LocalizationAgent, make_context
from m3p.belief.calibration import TemperCalibration
from m3p.belief.tracker import StepInfo
from m3p.config import Config, TrackerConfig
from m3p.sim import SimEnv

CALIBRATED = TrackerConfig(temper_model="calibrated")
FAULTS = dict(p_miss=0.2, false_positive_rate=0.1, noise_scale=1.5)


def _scan(matched, unexplained, best=0):
    m, u = np.zeros(3), np.full(3, 9.0)  # the other modes explain nothing
    m[best], u[best] = matched, unexplained
    return StepInfo(n_matched=m, unexplained=u)


def test_the_temper_rises_to_full_strength_on_scans_as_the_model_expects_and_stays_low_on_faulty_ones():
    cal = TemperCalibration(CALIBRATED)
    assert cal.temper == CALIBRATED.likelihood_temper  # a new belief starts at the floor
    ts = [cal.update(_scan(19, 1, best=k % 3)) for k in range(300)]  # 1 in 20: the model's 1 - p_detect
    assert ts[29] > 0.9 and ts[-1] == pytest.approx(1.0, rel=1e-3)  # within 3 s at 10 Hz, then all of it
    assert all(b >= a for a, b in zip(ts, ts[1:]))
    faulty = TemperCalibration(CALIBRATED)
    for _ in range(200):  # 1 in 4 unexplained: five times what the model expects
        t = faulty.update(_scan(15, 5))
    assert t == CALIBRATED.likelihood_temper
    # in between, the ratio of the expected share to the seen one
    mid = TemperCalibration(CALIBRATED)
    for _ in range(400):
        t = mid.update(_scan(18, 2))
    assert t == pytest.approx(0.05 / 0.1, rel=1e-3)


def _run(world, seed, faults, steps=120, tracker=CALIBRATED, context=None, planner="spin"):
    cfg = dataclasses.replace(Config(), tracker=tracker)
    env = SimEnv(world, seed, **(FAULTS if faults else {}))
    agent = LocalizationAgent(world, planner, seed, cfg, context=context)
    cmd = agent.step(env.reset())
    for _ in range(steps):
        det, odom, bumped = env.step(cmd)
        cmd = agent.step(det, odom, bumped)
    return agent


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_an_agent_calibrates_its_temper_from_its_scans(maze, seed):
    # spinning in place for 12 s: the scans of a sound robot bear the model out, those of a
    # faulty one (a fifth of the landmarks missed, a false detection a second) do not
    assert _run(maze, seed, faults=False).temper > 0.9
    assert _run(maze, seed, faults=True).temper < 0.45


def test_rollouts_use_the_agents_temper_and_agents_sharing_a_context_keep_their_own(maze, monkeypatch):
    import m3p.planning.counting as counting
    from m3p.belief.tracker import MultiHypothesisTracker

    cfg = dataclasses.replace(Config(), tracker=CALIBRATED)
    ctx = make_context(maze, cfg)
    seen = []
    real_step, real_scans = MultiHypothesisTracker.step_batch, counting.scans_to_prune

    def step(self, *args, temper=None, **kw):
        seen.append(temper)
        return real_step(self, *args, temper=temper, **kw)

    def scans(tracker_cfg, temper=None):
        seen.append(temper)
        return real_scans(tracker_cfg, temper)

    monkeypatch.setattr(MultiHypothesisTracker, "step_batch", step)
    monkeypatch.setattr(counting, "scans_to_prune", scans)  # the rollouts, exact or counted
    calibrated = _run(maze, 0, faults=False, context=ctx)
    assert calibrated.temper > 0.9
    asked = []
    real_plan = calibrated.planner.plan
    calibrated.planner.plan = lambda b, *, rng, temper=None: asked.append(temper) or real_plan(b, rng=rng, temper=temper)
    calibrated.policy = None  # a replan now
    calibrated.decide()
    assert asked == [calibrated.temper]  # the agent plans with its own temper
    from m3p.belief import GaussianMixtureBelief
    from m3p.planning.m3p import M3PPlanner

    two = GaussianMixtureBelief.uniform(maze.sample_free(2, rng=np.random.default_rng(1), margin=0.1),
                                        np.diag([0.02 ** 2, 0.02 ** 2, 0.03 ** 2]))
    seen.clear()
    M3PPlanner(ctx).plan(two, rng=np.random.default_rng(0), temper=0.77)
    assert seen and set(seen) == {0.77}  # and the rollouts run at it
    other = LocalizationAgent(maze, "spin", 1, cfg, context=ctx)  # a new agent on the same context
    seen.clear()
    other.observe([])
    assert set(seen) == {0.3} == {other.temper}
    seen.clear()
    calibrated.observe([])
    assert seen[0] == calibrated.temper > 0.9  # its scan (then its look-alikes', at full strength)
    assert not hasattr(ctx.tracker, "temper")  # nothing of an agent's is kept in what they share
