"""The Gymnasium environment: the checker, determinism, and M3P played through it."""

import warnings

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

import m3p.envs  # noqa: E402,F401  (registers m3p/ActiveLocalization-v0)
from m3p.config import Config  # noqa: E402
from m3p.envs import M3PPolicy  # noqa: E402
from m3p.sim import run_episode  # noqa: E402


def test_check_env_passes():
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("m3p/ActiveLocalization-v0", world="four-rooms", max_time=20)
    with warnings.catch_warnings():
        # the one recommendation it makes: actions in physical units (m/s, rad/s), not [-1, 1]
        warnings.filterwarnings("ignore", message=".*symmetric and normalized.*")
        check_env(env.unwrapped, skip_render_check=True)


def test_reset_with_a_seed_determines_the_episode():
    env = gymnasium.make("m3p/ActiveLocalization-v0", world="four-rooms", max_time=20)
    runs = []
    for _ in range(2):
        obs, info = env.reset(seed=3)
        trace = [obs["means"].copy()]
        for a in ([0.2, 0.0], [0.0, 0.4], [0.3, -0.2]):
            obs, r, term, trunc, info = env.step(np.array(a))
            trace.append(obs["means"].copy())
        runs.append((np.array(trace), info["true_pose"]))
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])
    obs, _ = env.reset(seed=4)
    assert env.observation_space.contains(obs)
    assert int(obs["mode_mask"].sum()) == min(16, int(obs["n_modes"][0]))


def test_m3p_policy_plays_the_same_episodes_as_run_episode(maze):
    env = gymnasium.make("m3p/ActiveLocalization-v0", world=maze, max_time=120)
    policy = M3PPolicy(env)
    for seed in (1, 2, 3):
        obs, info = env.reset(seed=seed)
        t_first, ret = info["t"], 0.0
        while True:
            obs, r, term, trunc, info = env.step(policy(obs))
            ret += r
            if term or trunc:
                break
        s = run_episode(maze, Config(max_time=120), seed=seed).summary
        assert term == s["localized"] and info.get("correct", False) == s["correct"], seed
        assert info["t"] == pytest.approx(s["sim_time_s"]) and info["collisions"] == s["collisions"], seed
        # the documented reward: time after the first observation, bumps, the end's bonus or penalty
        end = (100 if s["correct"] else -100) if s["localized"] else 0
        assert ret == pytest.approx(-(s["sim_time_s"] - t_first) - 10 * s["collisions"] + end)
