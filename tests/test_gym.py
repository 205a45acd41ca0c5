"""The Gymnasium environment: the checker, determinism, bounded steps, vector envs and wrappers,
M3P played through it by the expert and from the observation alone."""

import warnings

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

import m3p.envs  # noqa: E402,F401  (registers m3p/ActiveLocalization-v0)
from m3p.config import Config  # noqa: E402
from m3p.envs import M3PExpert, M3PObservationPolicy  # noqa: E402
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


def test_the_m3p_expert_plays_the_same_episodes_as_run_episode(maze):
    env = gymnasium.make("m3p/ActiveLocalization-v0", world=maze, max_time=120)
    policy = M3PExpert(env)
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


def _play(env, policy, seed, max_steps=2000):
    obs, info = env.reset(seed=seed)
    policy.reset()
    for _ in range(max_steps):
        obs, r, term, trunc, info = env.step(policy(obs))
        if term or trunc:
            return term, info
    return False, info


def test_m3p_from_the_observation_alone_localizes_four_rooms():
    # measured: seeds 0:6 all correct, none over 41 s; the margin allows one miss
    env = gymnasium.make("m3p/ActiveLocalization-v0", world="four-rooms", max_time=120)
    policy = M3PObservationPolicy("four-rooms")
    results = [_play(env, policy, seed) for seed in range(6)]
    correct = [term and info["correct"] for term, info in results]
    assert sum(correct) >= 5, results
    assert all(info["collisions"] == 0 for _, info in results)


def test_a_step_is_a_bounded_amount_of_simulated_time_even_while_reinitializing():
    env = gymnasium.make("m3p/ActiveLocalization-v0", world="four-rooms", max_time=300, init_cycles_per_step=20)
    obs, info = env.reset(seed=5)
    assert obs["initializing"][0] == 0
    inner = env.unwrapped
    inner.agent.reset()  # as the kidnap detector does: global localization again
    dt, ts, flags = inner.world.motion.dt, [info["t"]], []
    for _ in range(60):
        obs, r, term, trunc, info = env.step(np.array([0.3, 0.0]))  # ignored while initializing
        ts.append(info["t"])
        flags.append(int(obs["initializing"][0]))
        if term or trunc:
            break
    steps = np.diff(ts)
    assert steps.max() <= 20 * dt + 1e-9 and flags[0] == 1 and 0 in flags  # bounded, and it ended


def test_the_env_works_in_a_sync_vector_env_with_autoreset():
    make = [lambda: gymnasium.make("m3p/ActiveLocalization-v0", world="four-rooms", max_time=15) for _ in range(2)]
    envs = gymnasium.vector.SyncVectorEnv(make)
    policies = [M3PObservationPolicy("four-rooms", seed=s) for s in range(2)]
    obs, info = envs.reset(seed=[1, 2])
    single = envs.single_observation_space
    ended = np.zeros(2, dtype=bool)
    for _ in range(400):
        parts = [{k: v[i] for k, v in obs.items()} for i in range(2)]
        for i, p in enumerate(parts):
            assert single.contains(p)
        obs, r, term, trunc, info = envs.step(np.stack([pol(p) for pol, p in zip(policies, parts)]))
        assert r.shape == (2,) and np.all(np.isfinite(r))
        for i in np.flatnonzero(term | trunc):
            policies[i].reset()
        ended |= term | trunc
        if ended.all():
            break
    assert ended.all()  # each sub-env finished an episode (and was reset by the vector env)
    envs.close()


def test_the_usual_wrappers_apply():
    from gymnasium.wrappers import FlattenObservation, RecordEpisodeStatistics, TimeLimit

    env = RecordEpisodeStatistics(TimeLimit(FlattenObservation(
        gymnasium.make("m3p/ActiveLocalization-v0", world="four-rooms", max_time=60)), max_episode_steps=30))
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs) and obs.ndim == 1
    rng = np.random.default_rng(0)
    for _ in range(30):
        obs, r, term, trunc, info = env.step(rng.uniform(-0.2, 0.2, 2))
        assert env.observation_space.contains(obs)
        if term or trunc:
            break
    assert term or trunc
    assert "episode" in info and info["episode"]["l"] >= 1
