"""Unicycle motion model, paper Eq. (unicycle-motion-model).

x_{k+1} = f(x_k, u_k, w_k) = [x + (V + n_v) dt cos(theta), y + (V + n_v) dt sin(theta),
theta + (omega + n_omega) dt], with n_v ~ N(0, (speed_std + speed_std_growth |V|)^2) and
n_omega ~ N(0, (turn_rate_std + turn_rate_std_growth |omega|)^2).
"""

from __future__ import annotations

import math

import numpy as np

from ..config import MotionConfig
from ..geometry import wrap_angle, wrap_scalar
from ..jit import njit


class UnicycleModel:
    """Batch-first: poses (..., 3), controls (..., 2) [V m/s, omega rad/s], noise (..., 2)."""

    def __init__(self, cfg: MotionConfig, noise_scale: float = 1.0):
        self.cfg = cfg
        self.dt = cfg.dt
        self.noise_scale = float(noise_scale)

    def f(self, x, u, w=None, dt: float | None = None):
        """The pose after one step of ``dt`` seconds (default: the model's dt)."""
        dt = self.dt if dt is None else dt
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        v = u[..., 0] if w is None else u[..., 0] + np.asarray(w)[..., 0]
        om = u[..., 1] if w is None else u[..., 1] + np.asarray(w)[..., 1]
        th = x[..., 2]
        out = np.empty(np.broadcast_shapes(x.shape, u.shape[:-1] + (3,)))
        out[..., 0] = x[..., 0] + v * dt * np.cos(th)
        out[..., 1] = x[..., 1] + v * dt * np.sin(th)
        out[..., 2] = wrap_angle(th + om * dt)
        return out

    def df_dx(self, x, u, dt: float | None = None):
        """Jacobian (..., 3, 3) of f with respect to the state, at zero noise."""
        dt = self.dt if dt is None else dt
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        F = np.zeros(shape + (3, 3))
        F[..., 0, 0] = F[..., 1, 1] = F[..., 2, 2] = 1.0
        F[..., 0, 2] = -u[..., 0] * dt * np.sin(x[..., 2])
        F[..., 1, 2] = u[..., 0] * dt * np.cos(x[..., 2])
        return F

    def df_dw(self, x, u, dt: float | None = None):
        """Jacobian (..., 3, 2) of f with respect to the noise (n_v, n_omega)."""
        dt = self.dt if dt is None else dt
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        G = np.zeros(shape + (3, 2))
        G[..., 0, 0] = dt * np.cos(x[..., 2])
        G[..., 1, 0] = dt * np.sin(x[..., 2])
        G[..., 2, 1] = dt
        return G

    def predict(self, x, P, u, dt: float | None = None):
        """The EKF prediction (f(x, u), F P F^T + G Q G^T) of poses x (N, 3) with covariances
        P (N, 3, 3) under controls u (N, 2), compiled: pose by pose, F = I but for F[0, 2] and
        F[1, 2], G three entries and Q diagonal, so each entry is a few multiply-adds."""
        dt = self.dt if dt is None else dt
        c = self.cfg
        return _predict_kernel(np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(P, dtype=float),
                               np.ascontiguousarray(u, dtype=float), float(dt), float(c.speed_std),
                               float(c.speed_std_growth), float(c.turn_rate_std), float(c.turn_rate_std_growth))

    def noise_std(self, u):
        """(..., 2) standard deviations of (n_v, n_omega) for controls u."""
        u = np.asarray(u, dtype=float)
        c = self.cfg
        return np.stack([c.speed_std + c.speed_std_growth * np.abs(u[..., 0]),
                         c.turn_rate_std + c.turn_rate_std_growth * np.abs(u[..., 1])], axis=-1)

    def Q(self, u):
        """(..., 2, 2) process noise covariance Q_k of the model (what the filter assumes)."""
        s = self.noise_std(u)
        Q = np.zeros(s.shape[:-1] + (2, 2))
        Q[..., 0, 0] = s[..., 0] ** 2
        Q[..., 1, 1] = s[..., 1] ** 2
        return Q

    def sample(self, x, u, *, rng: np.random.Generator, dt: float | None = None):
        """One noisy step of the true robot (noise scaled by ``noise_scale``) of ``dt`` s."""
        std = self.noise_std(u) * self.noise_scale
        w = rng.standard_normal(std.shape) * std
        return self.f(x, u, w, dt=dt)

    def clip_controls(self, u):
        """u (..., 2) clipped to the speed and turn-rate limits."""
        u = np.asarray(u, dtype=float).copy()
        u[..., 0] = np.clip(u[..., 0], -self.cfg.max_speed, self.cfg.max_speed)
        u[..., 1] = np.clip(u[..., 1], -self.cfg.max_turn_rate, self.cfg.max_turn_rate)
        return u


@njit
def _predict_kernel(x, P, u, dt, v_std, v_growth, w_std, w_growth):
    """:meth:`UnicycleModel.predict` pose by pose."""
    n = x.shape[0]
    xo = np.empty((n, 3))
    Po = np.empty((n, 3, 3))
    for i in range(n):
        th, v, om = x[i, 2], u[i, 0], u[i, 1]
        c, s = math.cos(th), math.sin(th)
        xo[i, 0] = x[i, 0] + v * dt * c
        xo[i, 1] = x[i, 1] + v * dt * s
        xo[i, 2] = wrap_scalar(th + om * dt)
        f0, f1 = -v * dt * s, v * dt * c
        a, b = (v_std + v_growth * abs(v)) * dt, (w_std + w_growth * abs(om)) * dt
        q0, q1 = a * a, b * b
        p02, p12, p22 = P[i, 0, 2], P[i, 1, 2], P[i, 2, 2]
        Po[i, 0, 0] = P[i, 0, 0] + 2.0 * f0 * p02 + f0 * f0 * p22 + q0 * c * c
        Po[i, 1, 1] = P[i, 1, 1] + 2.0 * f1 * p12 + f1 * f1 * p22 + q0 * s * s
        Po[i, 0, 1] = P[i, 0, 1] + f0 * p12 + f1 * p02 + f0 * f1 * p22 + q0 * c * s
        Po[i, 0, 2] = p02 + f0 * p22
        Po[i, 1, 2] = p12 + f1 * p22
        Po[i, 2, 2] = p22 + q1
        Po[i, 1, 0], Po[i, 2, 0], Po[i, 2, 1] = Po[i, 0, 1], Po[i, 0, 2], Po[i, 1, 2]
    return xo, Po
