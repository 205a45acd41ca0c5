"""Target selection's shortcut: ranking by expected confusion without computing it for every
candidate must keep the same first targets and the same values."""

import numpy as np
import pytest

from m3p.belief import GaussianMixtureBelief
from m3p.config import GraphConfig
from m3p.models import LandmarkSensor
from m3p.planning.graph import build_graph
from m3p.planning.confusion import expected_confusion, ranked_confusion
from m3p.world import world_from_dict
from m3p.world.generate import rooms_world


@pytest.fixture(scope="module")
def rooms():
    d = rooms_world(3, 4, seed=1)
    w = world_from_dict(d, source="rooms-3x4")
    s = LandmarkSensor(w)
    return d, w, s, build_graph(w, s, GraphConfig(n_nodes=3000, seed=0), use_cache=False)


def _belief(d, w, rng):
    """Modes at the same place in several rooms (look-alikes), jittered, and a few anywhere."""
    p = np.array(d["start_pose"], dtype=float)
    rooms = [(r, c) for r in range(3) for c in range(4)]
    pick = rng.choice(len(rooms), size=rng.integers(2, 12), replace=False)
    alike = np.array([[p[0] + rooms[k][1] * 1.2, p[1] + rooms[k][0] * 1.9, p[2]] for k in pick])
    alike += rng.normal(0, [0.02, 0.02, 0.02], alike.shape)
    means = np.vstack([alike, w.sample_free(int(rng.integers(0, 3)), rng=rng)])
    weights = rng.dirichlet(np.ones(len(means)))
    return GaussianMixtureBelief(means=means, covs=np.tile(np.diag([1e-4] * 3), (len(means), 1, 1)),
                                 log_weights=np.log(weights), beta=np.zeros(len(means)))


@pytest.mark.parametrize("k", [1, 2, 3])
def test_ranked_confusion_keeps_the_first_k_and_their_values(rooms, k):
    """Over the candidates of several modes at once, as target selection calls it."""
    d, w, s, g = rooms
    rng = np.random.default_rng(10 + k)
    set_aside = 0
    for _ in range(12):
        b = _belief(d, w, rng)
        modes = np.flatnonzero(rng.random(len(b)) < 0.7)
        poses = [g.nodes[g.neighbourhood(b.means[i], 1.2)] for i in modes]
        # ties, as the graph's weights have; sometimes few of the lowest weight
        alg2 = [rng.choice(3, size=len(p), p=rng.dirichlet(np.ones(3))).astype(float) for p in poses]
        dist = [np.hypot(*(p[:, :2] - b.means[i, :2]).T) for i, p in zip(modes, poses)]
        ranked = ranked_confusion(b, modes, poses, g.id_values, w, s, alg2, dist, k)
        for i, p, a2, dd, conf in zip(modes, poses, alg2, dist, ranked):
            full = expected_confusion(b, i, p, g.id_values, w, s)
            kept = np.isfinite(conf)
            np.testing.assert_array_equal(conf[kept], full[kept])
            total = float(b.weights.sum() - b.weights[i])

            def first(c):
                return np.lexsort((dd, c, a2, c >= total - 1e-12))[:k]

            np.testing.assert_array_equal(first(conf), first(full))
            set_aside += int((~kept).sum())
    assert set_aside > 0  # the shortcut was taken
