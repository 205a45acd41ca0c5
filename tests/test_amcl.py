"""The AMCL baseline (m3p.belief.amcl, m3p.amcl_agent): Nav2's particle filter, checked piece
by piece (KLD bound, odometry model, likelihood field, clusters) and as the agent a Nav2 user runs."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from m3p.belief.amcl import AMCLFilter, kld_bound
from m3p.config import AMCLConfig, Config
from m3p.models.lidar import LidarSensor
from m3p.world.generate import LIDAR
from m3p.world.loader import world_from_dict


def _box(x, y):
    return [[x, y], [x + 0.4, y], [x + 0.4, y + 0.4], [x, y + 0.4]]


def _rooms(second_box=(5.0, 2.2)):
    """Two closed 3.5 x 3 m rooms, a box in each (elsewhere in the second), a lidar, no markers."""
    return world_from_dict({"name": "two-rooms", "bounds": [0, 0, 7, 3], "landmarks": [], "lidar": LIDAR,
                            "walls": [[0, 0, 7, 0], [7, 0, 7, 3], [7, 3, 0, 3], [0, 3, 0, 0], [3.5, 0, 3.5, 3]],
                            "obstacles": [_box(0.6, 0.5), _box(*second_box)]})


@pytest.mark.parametrize("k", [2, 10, 100, 1000])
def test_the_kld_bound_is_the_chi_square_quantile_over_twice_the_error(k):
    exact = stats.chi2.ppf(0.99, k - 1) / (2 * 0.05)
    assert kld_bound(np.array([k]), 0.05, 0.99)[0] == pytest.approx(exact, rel=0.02, abs=1.0)


def test_the_odometry_model_moves_the_particles_with_the_alphas_spread():
    f = AMCLFilter(_rooms(), AMCLConfig(), np.random.default_rng(0))
    f.particles = np.tile([1.0, 1.0, 0.0], (20000, 1))
    f._move(np.zeros(3), np.array([1.0, 0.0, 0.0]))  # one metre straight ahead
    d = f.particles[:, :2] - 1.0
    # the first turn's noise, sqrt(alpha2) x 1 m (rotation from translation), bends the step: E cos = exp(-0.1)
    assert d[:, 0].mean() == pytest.approx(math.exp(-0.1), abs=0.02)
    assert np.hypot(*d.T).std() == pytest.approx(math.sqrt(0.2), rel=0.05)  # sqrt(alpha3) x 1 m along the step
    assert f.particles[:, 2].std() == pytest.approx(math.sqrt(2 * 0.2), rel=0.05)  # both turns' noise


def test_the_likelihood_field_prefers_the_true_pose():
    w = _rooms()
    truth = np.array([1.8, 1.6, -2.4])  # its box ahead (the likelihood field cannot see what a wall hides)
    scan = LidarSensor(w).sample(truth, rng=np.random.default_rng(1))
    f = AMCLFilter(w, AMCLConfig(), np.random.default_rng(0))
    f.particles = np.array([truth, truth + [0.3, 0.0, 0.0], truth + [0.0, 0.0, 0.2], [5.3, 1.6, -2.4]])
    f.weights = np.full(4, 0.25)
    f._weigh(np.where(scan.valid, scan.ranges, np.inf), scan.angles)
    # AMCL's 1 + sum pz^3 is a gentle weighting: one scan moves a particle's weight by tens of per cent
    assert np.argmax(f.weights) == 0 and f.weights[0] > 1.4 * f.weights[1:3].max() and f.weights[0] > f.weights[3]


def test_clusters_are_the_connected_bins_and_a_heading_near_pi_is_one():
    f = AMCLFilter(_rooms(), AMCLConfig(), np.random.default_rng(0))
    rng = np.random.default_rng(2)
    a = np.column_stack([rng.normal(1.0, 0.05, 300), rng.normal(1.0, 0.05, 300), rng.normal(0, 0.02, 300)])
    b = np.column_stack([rng.normal(5.0, 0.05, 100), rng.normal(2.0, 0.05, 100),
                         np.where(rng.random(100) < 0.5, math.pi - 0.01, -math.pi + 0.01)])
    f.particles, f.weights = np.concatenate([a, b]), np.full(400, 1 / 400)
    cl = f._clusters()
    assert len(cl) == 2 and cl[0].weight == pytest.approx(0.75) and cl[1].weight == pytest.approx(0.25)
    assert cl[0].mean[:2] == pytest.approx([1.0, 1.0], abs=0.02)
    assert abs(abs(cl[1].mean[2]) - math.pi) < 0.02 and cl[1].cov[2, 2] < 0.01  # across -pi / pi


@pytest.mark.parametrize("seed", range(3))
def test_amcl_tracks_a_driven_robot_from_particles_about_the_truth(seed):
    w = _rooms()
    rng = np.random.default_rng(seed)
    lidar = LidarSensor(w)
    f = AMCLFilter(w, AMCLConfig(), np.random.default_rng(seed))
    pose = np.array([1.8, 1.6, 0.0])
    f.particles = pose + rng.normal(0, [0.1, 0.1, 0.05], (500, 3))
    f.weights = np.full(500, 1 / 500)
    u, dt = (0.2, 0.15), 0.1
    for _ in range(80):  # an arc, 1.6 m
        th = pose[2]
        pose = pose + [u[0] * dt * math.cos(th + 0.5 * u[1] * dt), u[0] * dt * math.sin(th + 0.5 * u[1] * dt), u[1] * dt]
        scan = lidar.sample(pose, rng=rng)
        f.step(u, dt, np.where(scan.valid, scan.ranges, np.inf), scan.angles)
    e = f.best().mean
    assert math.hypot(e[0] - pose[0], e[1] - pose[1]) < 0.1 and abs(e[2] - pose[2]) < 0.1
    assert f.updates >= 5 and len(f.particles) <= AMCLConfig().max_particles


def test_the_amcl_agent_localizes_where_the_rooms_differ_and_repeats_for_a_seed():
    from m3p.sim import EpisodeOptions, run_episode

    w = _rooms()
    runs = [run_episode(w, Config(max_time=120.0), s, EpisodeOptions(planner="amcl")).summary for s in range(6)]
    assert sum(r["localized"] and r["correct"] for r in runs) >= 5, runs
    assert all(r["collisions"] == 0 and not r["certified"] for r in runs)
    again = run_episode(w, Config(max_time=120.0), 0, EpisodeOptions(planner="amcl")).summary
    assert again["time_to_localize_s"] == runs[0]["time_to_localize_s"] and again["path_length_m"] == runs[0][
        "path_length_m"]


def test_amcl_in_a_world_without_a_lidar_is_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "m3p.cli", "run", "maze", "--planner", "amcl", "--json"],
                       capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "no lidar" in r.stderr, r.stderr


def test_the_amcl_section_is_checked():
    from m3p.config_file import with_overrides
    from m3p.errors import ConfigError

    assert with_overrides(Config(), {"amcl": {"max_particles": 5000}}).amcl.max_particles == 5000
    with pytest.raises(ConfigError, match="amcl.min_particles must be <= amcl.max_particles"):
        with_overrides(Config(), {"amcl": {"min_particles": 3000}})
    json.dumps(AMCLConfig().__dict__)
