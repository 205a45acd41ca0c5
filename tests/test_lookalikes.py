"""The certificate of a localization against the map's look-alikes (m3p.belief.lookalikes)."""

import math

import numpy as np

from m3p.belief import GaussianMixtureBelief, MultiHypothesisTracker
from m3p.belief.lookalikes import CERTIFIED_NATS, LookAlikes
from m3p.config import TrackerConfig
from m3p.models import LandmarkSensor, UnicycleModel
from m3p.world import world_from_dict

P0 = np.diag([0.02 ** 2, 0.02 ** 2, 0.03 ** 2])


def _twins(unique: bool):
    """Two identical rooms side by side (markers 1 and 2 in each), and with ``unique`` a marker
    40 that only the left room has, on its far wall."""
    lms = [{"id": 1, "x": 2.0, "y": 1.0}, {"id": 2, "x": 2.0, "y": 1.4},
           {"id": 1, "x": 7.0, "y": 1.0}, {"id": 2, "x": 7.0, "y": 1.4}]
    if unique:
        lms.append({"id": 40, "x": 0.3, "y": 1.2})
    return world_from_dict({"bounds": [0, 0, 10, 3], "landmarks": lms})


def _run(world, truth, turn_steps):
    """Look-alikes at the truth and its twin 5 m on, tracked through a still robot's scans, then
    ``turn_steps`` steps of turning in place; the truth's certificate."""
    sensor, motion = LandmarkSensor(world), UnicycleModel(world.motion)
    tr = MultiHypothesisTracker(motion, sensor, TrackerConfig())
    twin = truth + np.array([5.0, 0.0, 0.0])
    la = LookAlikes(GaussianMixtureBelief.uniform(np.array([truth, twin]), P0))
    rng = np.random.default_rng(0)
    x, u = truth.copy(), np.zeros(2)
    for k in range(20 + turn_steps):
        u = np.array([0.0, 0.0 if k < 20 else 0.3])
        x = motion.f(x, u)
        la.step(tr, u, motion.dt, 1, sensor.sample(x, rng=rng))
    return la.margin(x, P0), la.margin(x + np.array([5.0, 0.0, 0.0]), P0), len(la.elsewhere(x, P0))


def test_two_rooms_the_scans_cannot_tell_apart_give_no_certificate():
    truth = np.array([2.8, 1.2, 0.0])  # facing markers 1 and 2 at 0.8 m
    m_true, m_twin, tested = _run(_twins(unique=False), truth, turn_steps=120)
    assert tested == 1
    assert abs(m_true) < CERTIFIED_NATS and abs(m_twin) < CERTIFIED_NATS  # neither is decisively better


def test_a_unique_marker_in_view_certifies_the_truth_and_not_its_twin():
    truth = np.array([1.2, 1.2, 0.0])
    world = _twins(unique=True)
    before, _, _ = _run(world, truth, turn_steps=0)  # facing the shared markers only
    assert before < CERTIFIED_NATS
    m_true, m_twin, _ = _run(world, truth, turn_steps=110)  # a half turn: marker 40 comes into view
    assert m_true >= CERTIFIED_NATS and m_twin < 0.0


def test_a_pose_with_no_look_alike_at_it_is_not_certified_and_one_place_is_alone():
    la = LookAlikes(GaussianMixtureBelief.uniform(np.array([[2.8, 1.2, 0.0], [7.8, 1.2, 0.0]]), P0))
    assert la.margin(np.array([5.0, 2.5, 1.0]), P0) == -math.inf
    alone = LookAlikes(GaussianMixtureBelief.uniform(np.array([[2.8, 1.2, 0.0]]), P0))
    assert alone.margin(np.array([2.8, 1.2, 0.0]), P0) == math.inf
    assert len(alone) == 1 and len(la) == 2


def test_the_agent_reports_a_certificate_in_its_estimate_and_the_summary(maze):
    from m3p.config import Config
    from m3p.sim import run_episode

    s = run_episode(maze, Config(max_time=60.0), seed=2).summary
    assert s["localized"] and s["correct"]
    assert s["certified"] and s["margin"] >= CERTIFIED_NATS and s["lookalikes_tested"] >= 1


def test_the_verdict_line_says_whether_the_answer_is_certified():
    from m3p.cli import verdict

    s = {"localized": True, "correct": False, "time_to_localize_s": 4.3, "final_error_m": 3.85, "replans": 5,
         "collisions": 0, "certified": False, "margin": 2.4, "lookalikes_tested": 7, "sim_time_s": 4.3}
    assert verdict(s).endswith("not certified against 7 look-alikes (margin 2.4 nats)")
    assert "WRONGLY" in verdict(s)
    s.update(correct=True, certified=True, margin="inf", lookalikes_tested=0)
    assert verdict(s).endswith(", certified against 0 look-alikes (margin inf nats)")


def test_a_place_is_keyed_by_the_lowest_place_at_its_pose_and_a_belief_mode_by_its_own_id():
    here, twin = np.array([2.8, 1.2, 0.0]), np.array([7.8, 1.2, 0.0])
    la = LookAlikes(GaussianMixtureBelief.uniform(np.array([here, here + [0.01, 0, 0], twin]), P0))
    b = la.id_base
    means = np.array([here + [0.01, 0, 0], twin, here, here + [0.0, 0.3, 0.0]])
    keys = la.place_keys(means, np.repeat(P0[None], 4, axis=0), np.array([b + 1, b + 2, 1, b]))
    # places 0 and 1 stand at one pose: both are place 0; a mode of the belief keeps its own id,
    # and so does a place where no other is
    assert keys.tolist() == [b, b + 2, 1, b]


def test_place_keys_match_the_exact_distance_to_every_member():
    from m3p.belief.lookalikes import SAME_PLACE_D2
    from m3p.geometry import pose_residual

    rng = np.random.default_rng(3)
    places = np.column_stack([rng.uniform(0, 3, 40), rng.uniform(0, 3, 40), rng.uniform(-3, 3, 40)])
    la = LookAlikes(GaussianMixtureBelief.uniform(places, P0))
    own = rng.integers(0, 40, 100)  # each hypothesis a place, somewhere near its own pose or farther
    means = places[own] + rng.normal(0, 0.06, (100, 3)) * rng.choice([1.0, 5.0], (100, 1))
    a = rng.normal(0, 0.04, (100, 3, 3))
    covs = np.einsum("mab,mcb->mac", a, a) + P0  # wide and narrow, correlated
    d = pose_residual(la.means[None], means[:, None])
    d2 = np.einsum("mna,mnab,mnb->mn", d, np.linalg.inv(la.covs[None] + covs[:, None]), d)
    lowest = np.where(d2 < SAME_PLACE_D2, la.place[None], len(la)).min(axis=1)
    exact = la.id_base + np.minimum(lowest, own)
    keys = la.place_keys(means, covs, la.id_base + own)
    at_some = (d2 < SAME_PLACE_D2).any(axis=1)
    assert (keys == exact).all() and 20 < at_some.sum() < 80 and (lowest < own).any()  # near, far, and traded


def test_the_planner_compares_open_places_by_their_pose_and_belief_modes_by_their_ids():
    from m3p import LocalizationAgent

    world = _twins(unique=False)
    here, twin = np.array([2.8, 1.2, 0.0]), np.array([7.8, 1.2, 0.0])
    agent = LocalizationAgent(world, planner="m3p", seed=0)
    agent.lookalikes = la = LookAlikes(GaussianMixtureBelief.uniform(np.array([here, here + [0.01, 0, 0], twin]), P0))
    b = la.id_base
    hyp = GaussianMixtureBelief(np.array([here, here + [0.01, 0, 0], twin]), np.repeat(P0[None], 3, axis=0),
                                np.zeros(3), np.zeros(3), np.array([1, b + 1, b + 2]), None)
    # place 1 stands at place 0's pose: one hypothesis; the belief's mode there keeps its own id
    assert agent._keys(hyp).tolist() == [1, b, b + 2]
