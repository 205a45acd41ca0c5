import numpy as np
import pytest

from m3p.belief import GaussianMixtureBelief, MultiHypothesisTracker, merge_modes
from m3p.config import TrackerConfig
from m3p.models import LandmarkSensor, UnicycleModel
from m3p.models.sensor import Detections
from m3p.world import world_from_dict

P0 = np.diag([0.02 ** 2, 0.02 ** 2, 0.03 ** 2])


def _setup(landmarks, model="detection"):
    w = world_from_dict({"bounds": [0, 0, 10, 4], "landmarks": [{"id": i, "x": x, "y": y} for i, x, y in landmarks]})
    s = LandmarkSensor(w)
    return w, s, MultiHypothesisTracker(UnicycleModel(w.motion), s, TrackerConfig(weight_model=model, likelihood_temper=1.0))


def _belief(means):
    return GaussianMixtureBelief.uniform(np.array(means, dtype=float), P0)


def test_association_with_repeated_ids_matches_the_right_copy():
    # two landmarks share id 7; each mode must match the detection to the copy it predicts
    w, s, tr = _setup([(7, 2.0, 1.0), (7, 7.0, 1.0), (8, 2.0, 1.2)])
    truth = np.array([1.0, 1.1, 0.0])
    det = s.observe(truth)
    b = _belief([truth, [6.0, 1.1, 0.0]])
    nb, info = tr.update_only(b, det, merge=False)
    # mode 0 explains both detections; mode 1 predicts only one id-7 landmark and no id 8
    assert info.n_matched.tolist() == [2, 1]
    assert nb.weights[0] > 0.99


def test_two_same_id_landmarks_in_one_view_use_optimal_assignment():
    w, s, tr = _setup([(7, 2.0, 0.9), (7, 2.0, 1.3)])
    truth = np.array([1.0, 1.1, 0.0])
    det = s.observe(truth)
    assert len(det) == 2
    nb, info = tr.update_only(_belief([truth]), Detections(det.ids[::-1], det.z[::-1]), merge=False)
    assert info.n_matched.tolist() == [2]
    np.testing.assert_allclose(nb.means[0], truth, atol=1e-3)


@pytest.mark.parametrize("model", ["detection", "paper"])
def test_weight_update_cases(model):
    # landmarks 1,2 in front of mode A; mode B (elsewhere) predicts only 1; mode C predicts 3
    w, s, tr = _setup([(1, 2.0, 1.0), (2, 2.0, 1.3), (1, 7.0, 1.0), (3, 7.0, 3.0), (3, 4.0, 3.0)], model)
    A = [1.0, 1.15, 0.0]
    B = [6.0, 1.15, 0.0]
    C = [3.0, 3.0, 0.0]
    det_all = s.observe(np.array(A))  # the robot is at A: sees 1 and 2
    nb, info = tr.update_only(_belief([A, B, C]), det_all, merge=False)
    assert info.n_predicted.tolist() == [2, 1, 1]
    assert info.n_matched.tolist() == [2, 1, 0]
    lw = dict(zip(nb.ids.tolist(), nb.log_weights.tolist()))
    assert lw[0] == max(lw.values())  # as many landmarks as predicted wins
    # fewer observed than predicted: A sees nothing although it expects 2
    nb2, _ = tr.update_only(_belief([A, C]), Detections.empty(), merge=False)
    if model == "detection":
        assert nb2.weights[0] < nb2.weights[1]  # negative information counts against A
    else:
        assert nb2.weights[0] <= nb2.weights[1] + 1e-12
    # mismatched: an id the map does not have
    nb3, info3 = tr.update_only(_belief([A]), Detections(np.array([99]), np.array([[1.0, 0.0]])), merge=False)
    assert info3.n_matched.tolist() == [0]
    nb3.check_invariants()


def test_unique_landmark_decides_between_symmetric_modes():
    # the detection model removes the mode that fails to see a distinctive landmark in a few steps;
    # the paper's gamma factor (kappa 1e-4) barely moves it: the reason detection is the default
    lms = [(1, 2.0, 1.0), (1, 7.0, 1.0), (40, 2.0, 1.3)]
    A, B = [1.0, 1.15, 0.0], [6.0, 1.15, 0.0]
    for model, expect_pruned in (("detection", True), ("paper", False)):
        w, s, tr = _setup(lms, model)
        b = _belief([A, B])
        det = s.observe(np.array(A))
        for _ in range(5):
            b, _ = tr.update_only(b, det, merge=False)
        assert (len(b) == 1) == expect_pruned, model


def test_weights_never_reset_when_nothing_explains_the_scan():
    w, s, tr = _setup([(1, 2.0, 1.0)])
    b = _belief([[1.0, 1.0, 0.0], [5.0, 2.0, 1.0]])
    det = Detections(np.array([50, 51]), np.array([[1.0, 0.1], [1.2, -0.1]]))
    nb, info = tr.update_only(b, det, merge=False)
    assert info.inconsistent
    assert not np.allclose(nb.weights, 0.5)  # Bayes, not a silent reset to uniform
    nb.check_invariants()


def test_prune_and_merge_across_the_pi_seam():
    means = np.array([[1.0, 1.0, np.pi - 0.005], [1.001, 1.0, -np.pi + 0.005], [3.0, 3.0, 0.0]])
    covs = np.broadcast_to(np.diag([0.01, 0.01, 0.01]), (3, 3, 3)).copy()
    lw = np.log([0.5, 0.3, 0.2])
    mu, P, l, bt, ids, n = merge_modes(means, covs, lw, np.zeros(3), threshold=1.0)
    assert n == 1 and len(mu) == 2
    k = int(np.argmax(np.exp(l)))
    assert abs(abs(mu[k, 2]) - np.pi) < 0.01  # the heading stays at the seam, not at 0
    np.testing.assert_allclose(np.exp(l).sum(), 1.0)
    # pruning: a mode below delta_w is removed
    w, s, tr = _setup([(1, 2.0, 1.0)])
    b = GaussianMixtureBelief(np.array([[1, 1, np.pi], [5, 3, 0]], float), np.stack([P0, P0]),
                              np.log([0.995, 0.005]), np.zeros(2))
    nb, info = tr.update_only(b, Detections.empty(), merge=False)
    assert len(nb) == 1 and info.pruned == [1]


def test_localized_criterion():
    b = GaussianMixtureBelief(np.zeros((2, 3)), np.stack([P0, P0]), np.log([0.991, 0.009]), np.zeros(2))
    assert b.is_localized(0.99)
    b2 = GaussianMixtureBelief(np.zeros((2, 3)), np.stack([P0, P0]), np.log([0.98, 0.02]), np.zeros(2))
    assert not b2.is_localized(0.99)


def test_likelihood_temper_scales_the_weight_update():
    # one scan's log-likelihood ratio between two modes scales with the temper exponent
    ratios = []
    for temper in (1.0, 0.3):
        w, s, tr = _setup([(1, 2.0, 1.0), (2, 2.0, 1.3), (3, 2.0, 0.7)])
        tr = MultiHypothesisTracker(tr.motion, s, TrackerConfig(likelihood_temper=temper))
        truth = np.array([1.0, 1.0, 0.0])
        b = GaussianMixtureBelief.uniform(np.array([truth, truth + [0.05, 0.0, 0.03]]), np.diag([1e-3, 1e-3, 1e-3]))
        nb, _ = tr.update_only(b, s.observe(truth), merge=False)
        ratios.append(nb.log_weights[0] - nb.log_weights[1])
    assert ratios[0] > 0
    assert ratios[1] == pytest.approx(0.3 * ratios[0], rel=1e-6)


def _reference_merge(means, covs, log_w, threshold):
    """The textbook greedy, pair by pair: heaviest first, absorb every unabsorbed neighbour."""
    from m3p.geometry import pose_residual

    M = len(means)
    order = np.argsort(-log_w, kind="stable")
    owner = -np.ones(M, dtype=int)
    for m in order:
        if owner[m] >= 0:
            continue
        owner[m] = m
        for l in order:
            if owner[l] >= 0:
                continue
            r = pose_residual(means[m], means[l])
            if r @ np.linalg.solve(covs[m] + covs[l], r) < threshold:
                owner[l] = m
    return owner


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_merging_matches_the_sequential_greedy_across_the_seam(seed):
    rng = np.random.default_rng(seed)
    M = 400  # above the all-pairs size: the periodic KD-tree path
    mu = np.column_stack([rng.uniform(0, 0.6, M), rng.uniform(0, 0.6, M),
                          np.where(rng.random(M) < 0.5, np.pi - 0.1, -np.pi) + rng.uniform(0, 0.1, M)])
    L = rng.normal(size=(M, 3, 3)) * np.array([0.02, 0.02, 0.1])[None, :, None]
    P = L @ np.swapaxes(L, 1, 2) + np.diag([1e-4, 1e-4, 1e-3])
    lw = rng.normal(size=M)
    owner = _reference_merge(mu, P, lw, 1.0)
    out_mu, out_P, out_lw, _, out_ids, n = merge_modes(mu, P, lw, np.zeros(M), 1.0, np.arange(M))
    assert n == M - len(np.unique(owner)) and n > 20  # merges happen, across the +-pi seam too
    assert sorted(out_ids.tolist()) == sorted(np.unique(owner).tolist())
    for g, lwg in zip(out_ids, out_lw):  # each group's weight is its members' total
        np.testing.assert_allclose(lwg, np.logaddexp.reduce(lw[owner == g]))


@pytest.mark.parametrize("model", [dict(weight_model="paper"), dict(weight_model="detection")])
def test_a_dense_prior_updated_in_chunks_equals_one_batch(monkeypatch, model):
    """Large beliefs (the dense prior) are stepped in chunks so memory stays bounded; the
    result must be what one batch gives: same survivors, weights, means and counts."""
    import m3p.belief.tracker as tmod
    from m3p.belief.initial import dense_prior
    from m3p.config import InitConfig
    from m3p.world import load_world

    w = load_world("four-rooms")
    s = LandmarkSensor(w)
    tr = MultiHypothesisTracker(UnicycleModel(w.motion), s, TrackerConfig(**model))
    prior = dense_prior(w, InitConfig())
    det = s.observe(w.sample_free(1, rng=np.random.default_rng(1))[0])  # a scan of two landmarks
    whole, info = tr.step(prior, np.zeros(2), det, merge=False)
    whole2, _ = tr.step(whole, np.zeros(2), det, merge=False)  # a second scan reads the accounts
    monkeypatch.setattr(tmod, "STEP_CHUNK", 997)
    parts, info_c = tr.step(prior, np.zeros(2), det, merge=False)
    parts2, _ = tr.step(parts, np.zeros(2), det, merge=False)
    assert np.array_equal(whole2.ids, parts2.ids) and np.allclose(whole2.log_weights, parts2.log_weights, atol=1e-9)
    if tr.keeps_accounts:
        assert len(whole.misses) > 0 and np.array_equal(whole.misses.keys, parts.misses.keys)
        assert np.array_equal(whole.misses.pd, parts.misses.pd)
    assert len(prior) > 20 * 997 and len(whole) > 0
    assert np.array_equal(whole.ids, parts.ids)
    assert np.allclose(whole.log_weights, parts.log_weights, atol=1e-9)
    assert np.array_equal(whole.means, parts.means) and np.array_equal(whole.covs, parts.covs)
    assert info.pruned == info_c.pruned and np.array_equal(info.n_matched, info_c.n_matched)
    assert info.inconsistent == info_c.inconsistent and info.max_loglik == pytest.approx(info_c.max_loglik)


def test_pruning_is_relative_to_the_heaviest_mode():
    """A mode goes when its weight is at most delta_w times the heaviest's: in a wide belief
    of near-equal modes one at a third of the heaviest stays (the paper's absolute rule, taken
    below 1 / delta_w modes, pruned every mode a little under the mean), and one under
    delta_w of the heaviest goes."""
    w, s, tr = _setup([(1, 2.0, 1.0)])
    n = 90
    means = np.column_stack([np.linspace(0.5, 5.5, n), np.full(n, 3.0), np.zeros(n)])
    raw = np.ones(n)
    raw[10], raw[20] = 0.34, 0.005
    b = GaussianMixtureBelief(means, np.stack([P0] * n), np.log(raw / raw.sum()), np.zeros(n))
    assert b.weights[10] < tr.cfg.delta_w  # under the absolute threshold
    nb, info = tr.update_only(b, Detections.empty(), merge=False)
    assert info.pruned == [int(b.ids[20])] and len(nb) == n - 1


def test_a_setting_that_another_setting_ignores_is_refused():
    from m3p.config import PlannerConfig
    from m3p.errors import ConfigError

    with pytest.raises(ConfigError, match="tracker.kappa is used only when tracker.weight_model is 'paper'"):
        TrackerConfig(kappa=1e-3)
    with pytest.raises(ConfigError, match="planner.rate_offset is used only when planner.objective"):
        PlannerConfig(rate_offset=2.0)
    assert TrackerConfig(weight_model="paper", kappa=1e-3).kappa == 1e-3
    assert PlannerConfig(objective="entropy_rate", rate_offset=2.0).rate_offset == 2.0
    assert TrackerConfig(temper_model="calibrated", calibration_decay=0.9).calibration_decay == 0.9
