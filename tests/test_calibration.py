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


def _run(world, seed, faults, steps=120, tracker=CALIBRATED, context=None):
    cfg = dataclasses.replace(Config(), tracker=tracker)
    env = SimEnv(world, seed, **(FAULTS if faults else {}))
    agent = LocalizationAgent(world, "spin", seed, cfg, context=context)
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


def test_rollouts_use_the_agents_temper_and_agents_sharing_a_context_keep_their_own(maze):
    cfg = dataclasses.replace(Config(), tracker=CALIBRATED)
    ctx = make_context(maze, cfg)
    calibrated = _run(maze, 0, faults=False, context=ctx)
    assert calibrated.temper > 0.9
    calibrated.decide()  # the shared tracker takes the deciding agent's temper, rollouts included
    assert ctx.tracker.current_temper == calibrated.temper
    other = LocalizationAgent(maze, "spin", 1, cfg, context=ctx)  # a new agent on the same context
    other.observe([])
    assert ctx.tracker.current_temper == 0.3 == other.temper
    calibrated.observe([])
    assert ctx.tracker.current_temper == calibrated.temper > 0.9
