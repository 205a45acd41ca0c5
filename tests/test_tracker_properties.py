"""Property-based tests (hypothesis) of the tracker over long random episodes: random controls,
missed and spurious detections, noise larger than modelled. Whatever happens, every covariance
stays symmetric positive definite, weights stay finite and normalised, and a belief is never
emptied."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from m3p.belief import GaussianMixtureBelief, MultiHypothesisTracker
from m3p.config import TrackerConfig
from m3p.models import LandmarkSensor, UnicycleModel
from m3p.world import world_from_dict

WORLD = world_from_dict({
    "bounds": [0, 0, 6, 4],
    "walls": [[3.0, 0.0, 3.0, 1.6], [3.0, 2.4, 3.0, 4.0]],
    "landmarks": [{"id": i % 4, "x": 0.5 + 0.5 * i, "y": 3.995} for i in range(10)]
                 + [{"id": i % 4, "x": 0.5 + 0.5 * i, "y": 0.005} for i in range(10)]
                 + [{"id": 9, "x": 5.995, "y": 2.0}],
})
SENSOR = LandmarkSensor(WORLD)
MOTION = UnicycleModel(WORLD.motion)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), model=st.sampled_from(["detection", "paper"]),
       p_miss=st.floats(0.0, 0.6), fp_rate=st.floats(0.0, 2.0), noise=st.floats(0.5, 4.0),
       n_modes=st.integers(1, 12), temper=st.floats(0.05, 1.0))
def test_long_random_episodes_keep_the_belief_valid(seed, model, p_miss, fp_rate, noise, n_modes, temper):
    rng = np.random.default_rng(seed)
    tr = MultiHypothesisTracker(MOTION, SENSOR, TrackerConfig(weight_model=model, likelihood_temper=temper))
    truth = WORLD.sample_free(1, rng=rng, margin=0.2)[0]
    means = np.vstack([truth, WORLD.sample_free(n_modes - 1, rng=rng, margin=0.2)]) if n_modes > 1 else truth[None]
    b = GaussianMixtureBelief.uniform(means, np.diag([0.05 ** 2, 0.05 ** 2, 0.2 ** 2]))
    noisy = LandmarkSensor(WORLD, noise_scale=noise)
    for _ in range(120):
        u = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.6, 0.6)])
        nxt = UnicycleModel(WORLD.motion, noise_scale=noise).sample(truth, u, rng=rng)
        if not WORLD.in_collision(nxt[None])[0]:
            truth = nxt
        det = noisy.sample(truth, rng=rng, p_miss=p_miss, false_positive_rate=fp_rate)
        b, info = tr.step(b, u, det)
        assert len(b) >= 1
        b.check_invariants()
        assert np.all(np.isfinite(b.beta))


@settings(max_examples=30, deadline=None)
@given(theta=st.floats(-10.0, 10.0), n=st.integers(0, 6))
def test_a_scan_of_only_unexplained_ids_never_breaks_the_weights(theta, n):
    tr = MultiHypothesisTracker(MOTION, SENSOR, TrackerConfig())
    b = GaussianMixtureBelief.uniform(np.array([[1.0, 2.0, theta], [4.0, 2.0, theta]]), np.diag([1e-3, 1e-3, 1e-2]))
    from m3p.models.sensor import Detections
    det = Detections(np.full(n, 12345, dtype=np.int64), np.column_stack([np.full(n, 1.0), np.zeros(n)]))
    nb, info = tr.update_only(b, det)
    nb.check_invariants()
    assert info.inconsistent == (n >= 2)
