"""Saying "I cannot tell" when that is the truth, and never settling on a look-alike that the
scans have not told apart (m3p.agent's hypotheses and its phase "ambiguous")."""

import numpy as np
import pytest

from m3p.agent import LocalizationAgent
from m3p.belief import GaussianMixtureBelief
from m3p.belief.lookalikes import LookAlikes
from m3p.config import Config
from m3p.sim import EpisodeOptions, run_episode
from m3p.world import world_from_dict

P0 = np.diag([0.02 ** 2, 0.02 ** 2, 0.03 ** 2])


def _room(dx):
    """One 3.5 x 3 m room's markers, none of them symmetric within the room."""
    return [{"id": 1, "x": dx + 0.8, "y": 0.005}, {"id": 2, "x": dx + 3.495, "y": 1.0},
            {"id": 3, "x": dx + 1.5, "y": 2.995}, {"id": 4, "x": dx + 0.005, "y": 2.2}]


@pytest.fixture(scope="module")
def twin_rooms():
    """Two identical closed rooms side by side: no view tells them apart."""
    return world_from_dict({"name": "twin-rooms", "bounds": [0, 0, 7, 3], "walls": [[3.5, 0, 3.5, 3]],
                            "landmarks": _room(0.0) + _room(3.5)})


@pytest.mark.parametrize("pose", [(1.5, 1.4, 0.5), (5.2, 1.6, 2.5), (2.4, 0.9, -2.0), (4.4, 2.0, -0.8)])
def test_two_identical_closed_rooms_are_ambiguous_and_never_localized(twin_rooms, pose):
    e = run_episode(twin_rooms, Config(max_time=60.0), seed=0, options=EpisodeOptions(true_pose=pose))
    s = e.summary
    assert not s["localized"] and s["ambiguous"] and s["sim_time_s"] <= 60.0
    places, truth = np.array(s["ambiguous_places"]), e.log.true_pose[-1]
    assert (places[:, 0] < 3.5).any() and (places[:, 0] > 3.5).any()  # one place in each room
    twin = truth + [3.5 if truth[0] < 3.5 else -3.5, 0.0, 0.0]
    for p in (truth, twin):  # the truth's place and its twin are both held
        assert (np.hypot(places[:, 0] - p[0], places[:, 1] - p[1]) < 0.2).any()


def test_the_map_says_which_hypotheses_no_view_can_tell_apart(twin_rooms):
    from m3p.planning.targets import views_tell_apart
    from m3p.agent import make_context

    ctx = make_context(twin_rooms, Config(), use_cache=False)
    twins = GaussianMixtureBelief.uniform(np.array([[1.5, 1.4, 0.5], [5.0, 1.4, 0.5]]), P0)
    one_room = GaussianMixtureBelief.uniform(np.array([[1.5, 1.4, 0.5], [2.0, 1.4, -2.0]]), P0)
    args = (ctx.graph, twin_rooms, ctx.sensor, ctx.cfg.neighbourhood_radius, ctx.grid)
    assert not views_tell_apart(twins, *args)
    assert views_tell_apart(one_room, *args)


def _open_twins():
    """Two identical rooms with an opening, and marker 40 that only the left room has."""
    from test_lookalikes import _twins

    return _twins(unique=True)


def _agent_holding(world, held):
    """An agent whose look-alikes are the truth's place and its twin 5 m on, and whose belief
    holds ``held`` only (the other pruned on residuals)."""
    a = LocalizationAgent(world, "m3p", seed=0, use_cache=False)
    truth = np.array([1.2, 1.2, 0.0])
    a.lookalikes = LookAlikes(GaussianMixtureBelief.uniform(np.array([truth, truth + [5.0, 0, 0]]), P0))
    a.belief, a.phase = GaussianMixtureBelief.uniform(np.array([held]), P0), "localizing"
    return a, truth


def _scans(agent, truth, steps, turn):
    rng = np.random.default_rng(1)
    x = truth.copy()
    for _ in range(steps):
        u = np.array([0.0, turn])
        x = agent.motion.f(x, u)
        agent.observe(agent.sensor.sample(x, rng=rng), odometry=(0.0, turn, agent.motion.dt), commanded=u)
    return x


def test_a_look_alike_the_scans_have_not_told_apart_stays_a_hypothesis():
    world = _open_twins()
    agent, truth = _agent_holding(world, held=np.array([1.2, 1.2, 0.0]))
    _scans(agent, truth, 200, 0.0)  # 200 scans of the shared markers only
    assert len(agent.belief) == 1 and not agent.localized
    assert len(agent.modes) == 2  # the twin is still planned on
    assert {round(e.x) for e in agent.modes} == {1, 6}


def test_a_belief_that_holds_only_the_wrong_twin_is_never_certified():
    world = _open_twins()
    agent, truth = _agent_holding(world, held=np.array([6.2, 1.2, 0.0]))  # the belief holds the wrong twin
    rng, x, localized = np.random.default_rng(1), truth.copy(), []
    for k in range(200):  # a half turn brings marker 40, which only the true room has, into view
        u = np.array([0.0, 0.3 if k < 110 else 0.0])
        x = agent.motion.f(x, u)
        agent.observe(agent.sensor.sample(x, rng=rng), odometry=(0.0, u[1], agent.motion.dt), commanded=u)
        localized.append(agent.localized)
        if agent.phase == "initializing":
            break  # the kidnap detector found the belief explains the scans no more
    assert not any(localized)
    assert agent.phase == "initializing" or any(abs(e.x - x[0]) < 0.3 for e in agent.modes)


def test_maze_kidnappings_end_correct_or_not_localized_never_wrong(tmp_path):
    # 30 consecutive seeds (none chosen): the certificate holds the answer back until the
    # telling evidence is in, so no episode ends localized in the wrong place; 2 of 30 may fail
    # otherwise (a contact, or not localized within the time limit)
    from m3p.bench import run_bench

    recs = run_bench(["maze"], ["m3p"], list(range(300, 330)), tmp_path, workers=2, progress=False)
    wrong = [r["seed"] for r in recs if r["localized"] and not r["correct"]]
    ok = [r for r in recs if r["correct"] and r["collisions"] == 0]
    assert wrong == [], f"localized wrongly: seeds {wrong}; replay: m3p run maze --seed N"
    assert len(ok) >= 28 and all(r["certified"] for r in recs if r["localized"])


def test_a_belief_that_collapses_to_one_mode_before_its_look_alikes_are_taken_starts_again():
    from m3p.geometry import pose_residual
    from m3p.sim import SimEnv
    from m3p.world import load_world

    w = load_world("maze")
    env = SimEnv(w, seed=3, true_pose=(0.38, 3.1, 1.57))
    agent = LocalizationAgent(w, "m3p", seed=3)
    cmd = agent.step(env.reset())
    # 100 modes, one at the truth: the next scan leaves that one alone, and no look-alike was recorded
    far = w.sample_free(400, rng=np.random.default_rng(0))
    far = far[np.hypot(far[:, 0] - 0.38, far[:, 1] - 3.1) > 1.0][:99]
    agent.belief = GaussianMixtureBelief.uniform(np.vstack([env.pose, far]), np.diag([0.01, 0.01, 0.01]) ** 2)
    while not agent.localized and env.t < 120:
        det, odom, bumped = env.step(cmd)
        cmd = agent.step(det, odom, bumped)
    kinds = [e["type"] for e in agent.events]
    assert kinds.count("init_restart") == 1 and kinds.count("init_start") == 2  # once, then a new prior
    e = agent.estimate
    err = pose_residual(np.array([e.x, e.y, e.theta]), env.pose)
    assert agent.localized and e.certified and np.hypot(err[0], err[1]) < 0.2 and len(agent.lookalikes) >= 2
