import numpy as np
import pytest

from m3p.config import MotionConfig
from m3p.geometry import rays_cross
from m3p.models import LandmarkSensor, UnicycleModel
from m3p.world import world_from_dict

from conftest import numerical_jacobian


@pytest.mark.parametrize("theta", [0.3, np.pi - 1e-4, -np.pi + 1e-4, 2.0])
def test_motion_jacobians_match_numerical(theta):
    m = UnicycleModel(MotionConfig())
    x = np.array([1.0, 2.0, theta])
    u = np.array([0.4, 0.5])
    J = numerical_jacobian(lambda xx: m.f(xx, u), x, wrap_out=(2,))
    np.testing.assert_allclose(m.df_dx(x, u), J, atol=1e-6)
    Jw = numerical_jacobian(lambda w: m.f(x, u, w), np.zeros(2), wrap_out=(2,))
    np.testing.assert_allclose(m.df_dw(x, u), Jw, atol=1e-6)


def test_the_compiled_prediction_is_f_and_F_P_Ft_plus_G_Q_Gt():
    m = UnicycleModel(MotionConfig())
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(0, 3, (5, 40)).ravel(), rng.uniform(0, 3, 200), rng.uniform(-np.pi, np.pi, 200)])
    x = x.reshape(5, 40, 3)
    A = rng.normal(0, 0.1, (5, 40, 3, 3))
    P = A @ np.swapaxes(A, -1, -2)
    u = np.column_stack([rng.uniform(-0.5, 0.5, 5), rng.uniform(-0.6, 0.6, 5)])[:, None, :]  # one per batch
    for dt in (None, 0.37):
        F, G, Q = m.df_dx(x, u, dt), m.df_dw(x, u, dt), m.Q(u)
        want = F @ P @ np.swapaxes(F, -1, -2) + G @ Q @ np.swapaxes(G, -1, -2)
        uu = np.broadcast_to(u, x.shape[:-1] + (2,))
        mean, got = m.predict(x.reshape(-1, 3), P.reshape(-1, 3, 3), uu.reshape(-1, 2), dt)
        got = got.reshape(P.shape)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(got, np.swapaxes(got, -1, -2))
        np.testing.assert_allclose(mean.reshape(x.shape), m.f(x, u, dt=dt), rtol=1e-13, atol=1e-15)


def test_motion_noise_grows_with_speed():
    m = UnicycleModel(MotionConfig())
    s0, s1 = m.noise_std(np.array([0.0, 0.0])), m.noise_std(np.array([0.5, -0.6]))
    np.testing.assert_allclose(s0, [0.005, 0.015])
    np.testing.assert_allclose(s1, [0.005 + 0.05 * 0.5, 0.015 + 0.05 * 0.6])


def _world(landmarks, walls=()):
    return world_from_dict({"bounds": [0, 0, 4, 4], "walls": [list(w) for w in walls],
                            "landmarks": [{"id": i, "x": x, "y": y} for i, x, y in landmarks]})


@pytest.mark.parametrize("theta", [0.1, np.pi - 0.01, -np.pi + 0.01])
def test_sensor_jacobian_matches_numerical(theta):
    s = LandmarkSensor(_world([(1, 3.0, 3.0)]))
    x = np.array([1.0, 1.5, theta])
    lm = np.array([0.2, 3.5])
    J = numerical_jacobian(lambda xx: s.h(xx, lm), x, wrap_out=(1,))
    np.testing.assert_allclose(s.dh_dx(x, lm), J, atol=1e-6)


def test_visibility_range_fov_and_occlusion():
    # landmarks: ahead in range, ahead out of range, off the field of view, behind a wall
    w = _world([(1, 2.0, 1.0), (2, 3.0, 1.0), (3, 1.0, 2.0), (4, 2.5, 2.0)],
               walls=[(2.0, 1.8, 2.0, 2.5)])
    s = LandmarkSensor(w)
    pose = np.array([0.6, 1.0, 0.0])
    det = s.observe(pose)
    assert sorted(det.ids.tolist()) == [1]
    np.testing.assert_allclose(det.z[0], [1.4, 0.0], atol=1e-12)
    # id 4 is hidden by the wall from (1.0, 2.0) looking +x, visible from (2.2, 2.0)
    assert 4 not in s.observe(np.array([1.0, 2.0, 0.0])).ids
    assert 4 in s.observe(np.array([2.2, 2.0, 0.0])).ids
    # range is inclusive
    s2 = LandmarkSensor(_world([(1, 2.0, 1.0)]))
    assert 1 in s2.observe(np.array([2.0 - s2.cfg.max_range, 1.0, 0.0])).ids
    assert 1 not in s2.observe(np.array([2.0 - s2.cfg.max_range - 1e-3, 1.0, 0.0])).ids


def test_marker_on_wall_face_is_seen_from_its_own_side_only():
    w = _world([(5, 2.0, 2.005)], walls=[(1.0, 2.0, 3.0, 2.0)])
    s = LandmarkSensor(w)
    assert 5 in s.observe(np.array([2.0, 3.0, -np.pi / 2])).ids
    assert 5 not in s.observe(np.array([2.0, 1.0, np.pi / 2])).ids


def test_polar_visibility_map_agrees_with_exact_test(maze):
    s = LandmarkSensor(maze)
    rng = np.random.default_rng(3)
    poses = maze.sample_free(3000, rng=rng)
    dx = s.lm_xy[None, :, 0] - poses[:, None, 0]
    dy = s.lm_xy[None, :, 1] - poses[:, None, 1]
    n, l = np.nonzero(dx ** 2 + dy ** 2 <= s.cfg.max_range ** 2)
    fast = s.occluded(poses[n, :2], l)
    exact = rays_cross(poses[n, :2], s.lm_xy[l], maze.occluders[None], end_tol=s._tol)
    assert np.array_equal(fast, exact) and fast.any() and not fast.all()


@pytest.mark.parametrize("name", ["maze", "four-rooms"])
def test_potentially_visible_sets_never_change_what_is_visible(name):
    from m3p.world import load_world
    w = load_world(name)
    s = LandmarkSensor(w)
    poses = w.sample_free(5000, rng=np.random.default_rng(4))
    assert (s._pvs < len(s.lm_xy)).sum(axis=1).mean() < 0.5 * len(s.lm_xy)  # it does prune
    for margins in [(0.0, 0.0), (0.06, 0.3)]:
        fast = s.visible(poses, *margins)
        pvs, s._pvs = s._pvs, None  # the full scan over every landmark
        full = s.visible(poses, *margins)
        s._pvs = pvs
        assert len(fast[0]) > 0
        for a, b in zip(fast, full):
            assert np.array_equal(a, b)


def test_noisy_scan_statistics():
    s = LandmarkSensor(_world([(1, 2.0, 1.0)]))
    rng = np.random.default_rng(0)
    zs = np.array([s.sample(np.array([1.0, 1.0, 0.0]), rng=rng).z[0] for _ in range(2000)])
    std = s.noise_std(1.0)
    np.testing.assert_allclose(zs.std(axis=0), std, rtol=0.1)
    assert np.all(np.abs(zs.mean(axis=0) - [1.0, 0.0]) < 4 * std / np.sqrt(2000) + 1e-4)
