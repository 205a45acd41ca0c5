"""AMCL, the baseline a Nav2 user runs today (nav2_amcl, ported from ROS 1's amcl: Thrun,
Burgard and Fox, *Probabilistic Robotics*, and Fox's KLD-sampling), on the lidar's scans.

Global localization spreads ``global_particles`` uniformly over the free space. The odometry
accumulates; once the robot has moved ``update_min_d`` or turned ``update_min_a`` since the
last update, every particle is moved by the odometry model (rotate, translate, rotate, each
with noise from the alphas) and weighed by the likelihood field (m3p.belief.amcl_kernel), and
the set is resampled with KLD-sampling: particles drawn by weight until their count reaches the
chi-square bound for the histogram bins (0.5 m, 0.5 m, 10 degrees) they occupy, at least
``min_particles`` and at most ``max_particles``. The clusters are the connected sets of occupied
bins; what ``/amcl_pose`` publishes is the heaviest cluster's mean with the whole set's
covariance, and "localized" is that covariance under the thresholds (AMCLConfig). All in
arrays: nothing per particle in Python.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage, sparse, stats
from scipy.sparse import csgraph

from ..geometry import wrap_angle
from ..models.distance_field import DistanceField
from .amcl_kernel import likelihood

BIN = (0.5, 0.5, math.radians(10.0))  # m, m, rad: AMCL's kd-tree bins
N_HEADING_BINS = int(math.ceil(2 * math.pi / BIN[2]))


@dataclass
class Cluster:
    """A cluster of particles: its total weight, mean (x, y, theta) and (3, 3) covariance."""

    weight: float
    mean: np.ndarray
    cov: np.ndarray


class AMCLFilter:
    """AMCL's particle filter in ``world`` (with a lidar) by the AMCLConfig ``cfg``; its noise
    from ``rng`` (a numpy Generator: the same seed, the same run)."""

    def __init__(self, world, cfg, rng: np.random.Generator):
        if world.lidar is None:
            raise ValueError(f"{world.name}: AMCL needs a world with a lidar")
        self.world, self.cfg, self.rng = world, cfg, rng
        self.field = DistanceField(world.occluders, world.bounds, cap=cfg.laser_likelihood_max_dist)
        self.range_max = float(world.lidar.range_max)
        self.particles = world.sample_free(cfg.global_particles, rng=rng)
        self.weights = np.full(len(self.particles), 1.0 / len(self.particles))
        self.odom = np.zeros(3)  # the odometry's pose, integrated from the twists
        self.odom_at_update = None  # where the odometry stood at the last filter update
        self.updates = 0
        self.clusters = self._clusters()

    # ------------------------------------------------------------------ the cycle
    def step(self, u, dt: float, ranges, angles) -> bool:
        """One cycle: the twist u (v, omega) held for ``dt`` s, then the scan ``ranges`` (K,)
        (inf: no return) at ``angles`` (K,). Returns whether the filter updated (AMCL waits
        for ``update_min_d`` / ``update_min_a`` of motion, the first scan aside)."""
        v, w = float(u[0]), float(u[1])
        th = self.odom[2]
        self.odom = self.odom + np.array([v * dt * math.cos(th + 0.5 * w * dt), v * dt * math.sin(th + 0.5 * w * dt),
                                          w * dt])
        if self.odom_at_update is not None:
            d = self.odom - self.odom_at_update
            if math.hypot(d[0], d[1]) < self.cfg.update_min_d and abs(float(wrap_angle(d[2]))) < self.cfg.update_min_a:
                return False
            self._move(self.odom_at_update, self.odom)
        self.odom_at_update = self.odom.copy()
        self._weigh(np.asarray(ranges, dtype=float), np.asarray(angles, dtype=float))
        self._resample()
        self.clusters = self._clusters()
        self.updates += 1
        return True

    def _move(self, old, new):
        """AMCL's odometry model (sample_motion_model_odometry), every particle at once."""
        c = self.cfg
        dx, dy = new[0] - old[0], new[1] - old[1]
        trans = math.hypot(dx, dy)
        rot1 = 0.0 if trans < 0.01 else float(wrap_angle(math.atan2(dy, dx) - old[2]))
        rot2 = float(wrap_angle(new[2] - old[2] - rot1))
        # a backward motion's turns are small ones (AMCL's min over the two directions)
        r1n = min(abs(rot1), abs(float(wrap_angle(rot1 - math.pi))))
        r2n = min(abs(rot2), abs(float(wrap_angle(rot2 - math.pi))))
        n = len(self.particles)
        g = self.rng.standard_normal((n, 3))
        rot1_h = rot1 - g[:, 0] * math.sqrt(c.alpha1 * r1n ** 2 + c.alpha2 * trans ** 2)
        trans_h = trans - g[:, 1] * math.sqrt(c.alpha3 * trans ** 2 + c.alpha4 * (r1n ** 2 + r2n ** 2))
        rot2_h = rot2 - g[:, 2] * math.sqrt(c.alpha1 * r2n ** 2 + c.alpha2 * trans ** 2)
        p = self.particles
        heading = p[:, 2] + rot1_h
        self.particles = np.column_stack([p[:, 0] + trans_h * np.cos(heading), p[:, 1] + trans_h * np.sin(heading),
                                          wrap_angle(heading + rot2_h)])

    def _weigh(self, ranges, angles):
        c = self.cfg
        idx = np.unique(np.linspace(0, len(ranges) - 1, min(len(ranges), c.max_beams)).round().astype(np.int64))
        f = likelihood(self.particles, ranges[idx], angles[idx], self.field, c.z_hit, c.z_rand, c.sigma_hit,
                       self.range_max)
        w = self.weights * f
        total = w.sum()
        self.weights = w / total if total > 0 and np.isfinite(total) else np.full(len(w), 1.0 / len(w))

    def _resample(self):
        """KLD-sampling: draws by weight until the count reaches the bound for the bins filled."""
        c = self.cfg
        cum = np.cumsum(self.weights)
        draws = np.minimum(np.searchsorted(cum, self.rng.random(c.max_particles) * cum[-1], side="right"),
                           len(cum) - 1)
        keys = _bin_keys(self.particles[draws])
        _, first = np.unique(keys, return_index=True)
        new_bin = np.zeros(len(draws), dtype=bool)
        new_bin[first] = True
        k = np.cumsum(new_bin)  # bins filled by the first n + 1 draws
        n = np.arange(1, len(draws) + 1)
        enough = (n >= kld_bound(k, c.pf_err, c.pf_z)) & (n >= c.min_particles)
        count = int(n[np.argmax(enough)]) if enough.any() else len(draws)
        self.particles = self.particles[draws[:count]]
        self.weights = np.full(count, 1.0 / count)

    # ------------------------------------------------------------------ what it says
    def _clusters(self) -> list[Cluster]:
        """The connected sets of occupied bins (the heading wrapping round), heaviest first."""
        keys = _bin_index(self.particles)
        local = keys - keys.min(axis=0)
        grid = np.zeros(tuple(int(v) + 1 for v in local.max(axis=0)), dtype=bool)
        grid[tuple(local.T)] = True
        labels, n = ndimage.label(grid, structure=np.ones((3, 3, 3), dtype=bool))
        if keys[:, 2].min() == 0 and keys[:, 2].max() == N_HEADING_BINS - 1:
            labels = _joined_around(labels, n)
        _, lab = np.unique(labels[tuple(local.T)], return_inverse=True)
        return _cluster_stats(self.particles, self.weights, lab.reshape(-1))

    def best(self) -> Cluster:
        """The heaviest cluster (AMCL's pose)."""
        return self.clusters[0]

    def covariance(self) -> np.ndarray:
        """(3, 3) the whole particle set's covariance (``/amcl_pose``'s: two clusters far apart
        make it large, however tight each is)."""
        return _cluster_stats(self.particles, self.weights, np.zeros(len(self.particles), dtype=np.int64))[0].cov

    def localized(self) -> bool:
        """Whether the set's covariance is under the thresholds (after one update at least)."""
        if self.updates == 0:
            return False
        P = self.covariance()
        return bool(P[0, 0] < self.cfg.localized_var_xy and P[1, 1] < self.cfg.localized_var_xy
                    and P[2, 2] < self.cfg.localized_var_yaw)


def kld_bound(k, err: float, z_quantile: float):
    """Fox's bound on the particles for ``k`` filled bins (arrays): the chi-square quantile by
    Wilson-Hilferty, (k - 1) / (2 err) (1 - 2 / (9 (k - 1)) + sqrt(2 / (9 (k - 1))) z)^3."""
    k = np.asarray(k, dtype=float)
    z = stats.norm.ppf(z_quantile)
    km = np.maximum(k - 1.0, 1.0)
    b = km / (2.0 * err) * (1.0 - 2.0 / (9.0 * km) + np.sqrt(2.0 / (9.0 * km)) * z) ** 3
    return np.where(k <= 1, 0.0, np.ceil(b))


def _bin_index(p):
    return np.column_stack([np.floor(p[:, 0] / BIN[0]), np.floor(p[:, 1] / BIN[1]),
                            np.floor((p[:, 2] + math.pi) / BIN[2])]).astype(np.int64)


def _bin_keys(p):
    b = _bin_index(p)
    return (b[:, 0] * 1_000_003 + b[:, 1]) * 64 + b[:, 2]


def _joined_around(labels, n):
    """Labels with those that touch across the heading's wrap (-pi is pi) made one."""
    last = np.pad(labels[:, :, -1], 1)
    a, b = [], []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            shifted = last[1 + dx:last.shape[0] - 1 + dx, 1 + dy:last.shape[1] - 1 + dy]
            touch = (labels[:, :, 0] > 0) & (shifted > 0)
            a.append(labels[:, :, 0][touch])
            b.append(shifted[touch])
    a, b = np.concatenate(a), np.concatenate(b)
    g = sparse.coo_matrix((np.ones(len(a)), (a, b)), shape=(n + 1, n + 1))
    _, comp = csgraph.connected_components(g, directed=False)
    return comp[labels]


def _cluster_stats(p, w, lab) -> list[Cluster]:
    """The clusters of particles p (N, 3) of weights w labelled lab (N,) 0..C-1, heaviest first."""
    C = int(lab.max()) + 1
    W = np.bincount(lab, w, C)
    Ws = np.where(W > 0, W, 1.0)

    def mean(v):
        return np.bincount(lab, w * v, C) / Ws

    mx, my, c, s = mean(p[:, 0]), mean(p[:, 1]), mean(np.cos(p[:, 2])), mean(np.sin(p[:, 2]))
    dx, dy = p[:, 0] - mx[lab], p[:, 1] - my[lab]
    cov = np.zeros((C, 3, 3))
    cov[:, 0, 0], cov[:, 1, 1], cov[:, 0, 1] = mean(dx * dx), mean(dy * dy), mean(dx * dy)
    cov[:, 1, 0] = cov[:, 0, 1]
    cov[:, 2, 2] = -2.0 * np.log(np.maximum(np.hypot(c, s), 1e-12))  # the circular variance (amcl's, as fixed)
    means = np.column_stack([mx, my, np.arctan2(s, c)])
    return [Cluster(float(W[q]), means[q], cov[q]) for q in np.argsort(-W, kind="stable")]
