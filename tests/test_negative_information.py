"""Negative information counted once (TrackerConfig.miss_charge = "new_information")."""

import numpy as np
import pytest

from m3p.belief import GaussianMixtureBelief, MultiHypothesisTracker
from m3p.belief.misses import MissLedger
from m3p.config import TrackerConfig
from m3p.models import LandmarkSensor, UnicycleModel
from m3p.world import world_from_dict

P0 = np.diag([0.02 ** 2, 0.02 ** 2, 0.03 ** 2])


def _world():
    return world_from_dict({"bounds": [0, 0, 10, 4], "landmarks": [
        {"id": 1, "x": 2.0, "y": 1.0}, {"id": 1, "x": 7.0, "y": 1.0}, {"id": 40, "x": 2.0, "y": 1.3}]})


def _tracker(w, miss_charge, temper=1.0):
    return MultiHypothesisTracker(UnicycleModel(w.motion), LandmarkSensor(w),
                                  TrackerConfig(likelihood_temper=temper, miss_charge=miss_charge))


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
    kept = {}
    for charge in ("every_scan", "new_information"):
        tr = _tracker(w, charge)
        b = GaussianMixtureBelief.uniform(np.array([true_mode, other]), P0)
        _, info = tr.update_only(b, s.observe(truth), merge=False)
        assert info.n_predicted[0] + (info.unexplained[0] > 0) >= 1  # it does expect the landmark
        for _ in range(50):
            b, _ = tr.update_only(b, s.observe(truth), merge=False)
        kept[charge] = 0 in b.ids
    assert kept == {"every_scan": False, "new_information": True}


def test_without_a_temper_a_wrong_mode_still_falls_to_the_unique_landmark():
    w = _world()
    s = LandmarkSensor(w)
    A, B = np.array([1.0, 1.15, 0.0]), np.array([6.0, 1.15, 0.0])  # B sees id 1 but no id 40
    tr = _tracker(w, "new_information", temper=1.0)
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
    tr = _tracker(w, "new_information")
    truth = np.array([1.0, 1.0, -(s.cfg.half_fov + 0.03)])
    b = GaussianMixtureBelief.uniform(np.array([truth + [0.01, 0.01, 0.05], [5.0, 3.0, 1.57], [1.5, 3.5, 0.0]]),
                                      P0)
    b, _ = tr.update_only(b, s.observe(truth), merge=False)
    assert isinstance(b.misses, MissLedger) and len(b.misses) >= 1
    L = tr.n_landmarks
    assert set((b.misses.keys // L).tolist()) <= set(b.ids.tolist())
    tiled = tr.batch_misses(b, 3)
    assert len(tiled) == 3 * len(b.misses)
    M = len(b)
    assert set((tiled.keys // L // M).tolist()) == {0, 1, 2}
    assert tr.batch_misses(b, 3) is not None and _tracker(w, "every_scan").batch_misses(b, 3) is None
