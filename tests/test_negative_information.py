"""Negative information counted once: a miss conditions the mode (m3p.belief.visibility), a
detection's visibility is charged once while it stays in view (m3p.belief.misses)."""

import numpy as np
import pytest
from scipy.special import ndtr

from m3p.belief import GaussianMixtureBelief, MultiHypothesisTracker
from m3p.belief.margins_kernel import _shadow_edge
from m3p.belief.misses import MissLedger
from m3p.config import TrackerConfig
from m3p.models import LandmarkSensor, UnicycleModel
from m3p.world import world_from_dict

P0 = np.diag([0.02 ** 2, 0.02 ** 2, 0.03 ** 2])


def _world():
    return world_from_dict({"bounds": [0, 0, 10, 4], "landmarks": [
        {"id": 1, "x": 2.0, "y": 1.0}, {"id": 1, "x": 7.0, "y": 1.0}, {"id": 40, "x": 2.0, "y": 1.3}]})


def _tracker(w, temper=1.0, **kw):
    return MultiHypothesisTracker(UnicycleModel(w.motion), LandmarkSensor(w),
                                  TrackerConfig(likelihood_temper=temper, **kw))


@pytest.mark.parametrize("heading_error", [0.03, 0.05, 0.08])
def test_a_still_robot_keeps_its_true_mode_through_50_empty_scans(heading_error):
    # the robot faces just past a landmark and sees nothing; its true mode, a few degrees
    # off, expects the landmark on its view's edge at every scan
    w = _world()
    s = LandmarkSensor(w)
    truth = np.array([1.0, 1.0, -(s.cfg.half_fov + 0.03)])
    assert len(s.observe(truth)) == 0
    true_mode = truth + [0.01, 0.01, heading_error]
    other = np.array([5.0, 3.0, np.pi / 2])  # a look-alike place that expects nothing
    tr = _tracker(w)
    b = GaussianMixtureBelief.uniform(np.array([true_mode, other]), P0)
    _, info = tr.update_only(b, s.observe(truth), merge=False)
    assert info.n_predicted[0] + (info.unexplained[0] > 0) >= 1  # it does expect the landmark
    for _ in range(50):
        b, _ = tr.update_only(b, s.observe(truth), merge=False)
    assert 0 in b.ids


def test_without_a_temper_a_wrong_mode_still_falls_to_the_unique_landmark():
    w = _world()
    s = LandmarkSensor(w)
    A, B = np.array([1.0, 1.15, 0.0]), np.array([6.0, 1.15, 0.0])  # B sees id 1 but no id 40
    tr = _tracker(w, temper=1.0)
    b = GaussianMixtureBelief.uniform(np.array([A, B]), P0)
    for _ in range(5):
        b, _ = tr.update_only(b, s.observe(A), merge=False)
    assert b.ids.tolist() == [0]
    # the other way round: the robot is at B, where mode A expects the unique landmark and
    # misses it; moving along (new views) the misses are new evidence and A is pruned too
    b = GaussianMixtureBelief.uniform(np.array([A, B]), P0)
    truth = B.copy()
    for _ in range(12):
        truth = tr.motion.f(truth, np.array([0.2, 0.0]))
        b, _ = tr.step(b, np.array([0.2, 0.0]), s.observe(truth), merge=False)
    assert b.ids.tolist() == [1]


def test_accounts_follow_mode_ids_through_pruning_and_into_the_rollouts():
    w = _world()
    s = LandmarkSensor(w)
    tr = _tracker(w)
    truth = np.array([1.5, 1.0, 0.0])  # landmarks 1 and 40 in view
    b = GaussianMixtureBelief.uniform(np.array([truth + [0.01, 0.01, 0.05], [5.0, 3.0, 1.57], [1.5, 3.5, 0.0],
                                                truth + [0.0, -0.01, -0.02]]), P0)
    b, _ = tr.update_only(b, s.observe(truth), merge=False)
    assert isinstance(b.misses, MissLedger) and len(b.misses) >= 1
    L = tr.n_landmarks
    assert set((b.misses.keys // L).tolist()) <= set(b.ids.tolist())
    tiled = tr.batch_misses(b, 3)
    assert len(tiled) == 3 * len(b.misses)
    M = len(b)
    assert set((tiled.keys // L // M).tolist()) == {0, 1, 2}
    assert _tracker(w, weight_model="paper").batch_misses(b, 3) is None  # the paper's model keeps none


def test_taking_mixtures_copies_their_accounts_renumbered():
    """MissLedger.take (the rollouts' shared mixtures splitting): mixture idx[t]'s accounts
    become mixture t's, a mixture taken twice is copied, the keys stay sorted."""
    rng = np.random.default_rng(3)
    M, L, B = 4, 7, 5
    keys = np.unique(rng.integers(0, B * M * L, 60))
    led = MissLedger.of_pairs(keys, rng.random(len(keys)), rng.random((len(keys), 2)))
    idx = np.array([3, 0, 3, 4, 1])
    out = led.take(idx, M, L)
    assert np.all(np.diff(out.keys) > 0)
    for t, b in enumerate(idx):
        src = (led.keys // (M * L)) == b
        dst = (out.keys // (M * L)) == t
        np.testing.assert_array_equal(out.keys[dst] - t * M * L, led.keys[src] - b * M * L)
        np.testing.assert_array_equal(out.pd[dst], led.pd[src])
        np.testing.assert_array_equal(out.z[dst], led.z[src])
    assert len(MissLedger.empty().take(idx, M, L)) == 0 and len(led.take(np.zeros(0, int), M, L)) == 0


@pytest.mark.parametrize("kappa0, c", [(0.4, 0.95), (-1.0, 0.9), (2.5, 0.6), (0.0, 1.0)])
def test_conditioning_on_a_miss_matches_the_exact_moments(kappa0, c):
    # the miss's mixture (1 - c) N + c Phi(-g / e) N, moment-matched in closed form, against
    # importance-weighted samples of the Gaussian
    from m3p.belief.margins_kernel import _condition_one
    rng = np.random.default_rng(1)
    A = rng.normal(size=(3, 3))
    P = A @ A.T * 1e-3
    mu = np.array([0.3, -0.2, 0.1])
    J = np.array([0.8, -0.5, 0.3])
    e2 = 0.01 ** 2
    m0 = kappa0 * np.sqrt(J @ P @ J + e2)
    mu_n, P_n = mu[None].copy(), P[None].copy()
    log_z = [_condition_one(mu_n, P_n, mu[None].copy(), 0, J, m0, e2, np.log(c), np.empty(3), np.empty(3))]
    x = rng.multivariate_normal(mu, P, size=400_000)
    lik = (1 - c) + c * ndtr(-(m0 + (x - mu) @ J) / np.sqrt(e2))
    assert np.exp(log_z[0]) == pytest.approx(lik.mean(), rel=0.01)
    mean = (lik[:, None] * x).sum(0) / lik.sum()
    d = x - mean
    cov = np.einsum("n,na,nb->ab", lik, d, d) / lik.sum()
    assert np.allclose(mu_n[0], mean, atol=3e-3 * np.sqrt(P.diagonal()).max())
    assert np.allclose(P_n[0], cov, atol=0.02 * P.diagonal().max())


def test_a_miss_moves_the_mode_out_of_view_and_a_repeat_costs_little():
    w = _world()
    s = LandmarkSensor(w)
    truth = np.array([1.0, 1.0, -(s.cfg.half_fov + 0.03)])  # facing just past landmark 1
    tr = _tracker(w)
    b = GaussianMixtureBelief.uniform(np.array([truth + [0.0, 0.0, 0.04]]), P0)  # expects it on its edge
    lls = []
    for _ in range(4):
        b2, info = tr.update_only(b, s.observe(truth), merge=False)
        lls.append(info.max_loglik)
        assert b2.means[0, 2] < b.means[0, 2]  # turned away from the landmark it did not see
        b = b2
    assert lls[0] < -0.1 and all(abs(x) < 0.25 * abs(lls[0]) for x in lls[1:]), lls


def test_a_landmark_sure_in_view_is_charged_at_every_miss():
    # a mode sure to see a landmark (well inside range and view) that is not seen is charged
    # nearly log(1 - p_detect) at every scan: independent evidence, and it cannot move
    w = _world()
    tr = _tracker(w)
    mode = np.array([6.0, 1.0, 0.0])  # landmark 1 at (7, 1) dead ahead at 1 m, nothing else in view
    b = GaussianMixtureBelief.uniform(np.array([mode]), P0)
    from m3p.models.sensor import Detections
    for _ in range(3):
        b2, info = tr.update_only(b, Detections.empty(), merge=False)
        assert info.max_loglik < 0.9 * np.log1p(-tr.cfg.p_detect)
        assert np.allclose(b2.means, b.means, atol=1e-3)
        b = b2


def test_the_shadow_edge_of_a_wall_end_is_found_by_bisection():
    # a wall from (2, 0) to (2, 1) hides landmark 1 at (3, 0.5) from poses left of it; the
    # shadow's edge, for a pose on y = 1.2, is the line from the landmark through (2, 1)
    w = world_from_dict({"bounds": [0, 0, 4, 2], "walls": [[2.0, 0.0, 2.0, 1.0]],
                         "landmarks": [{"id": 1, "x": 3.0, "y": 0.5}]})
    s = LandmarkSensor(w)
    x0 = 3.0 - (1.2 - 0.5) / (1.0 - 0.5) * (3.0 - 2.0)  # where that line crosses y = 1.2 (x = 1.6)
    for dx in (0.01, -0.012):  # in sight (right of the edge) and hidden (left of it)
        pose = np.array([[x0 + dx, 1.2, 0.0]])
        side, dist = _shadow_edge(pose[0, 0], pose[0, 1], 0, 0.03, s.occlusion_arrays(), 8)
        d = np.array([3.0, 0.5]) - pose[0, :2]
        nrm = np.array([-d[1], d[0]]) / np.hypot(*d)
        true_dist = abs(dx) * abs(nrm[0])  # the pose's distance to the edge line, sideways
        assert side != 0 and dist == pytest.approx(true_dist, abs=0.03 / 2 ** 8 + 1e-4)
