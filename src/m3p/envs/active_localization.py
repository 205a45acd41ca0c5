"""``m3p/ActiveLocalization-v0``: a belief-space Gymnasium environment for active localization.

The simulated robot (:class:`m3p.sim.SimEnv`) and the tracker (a
:class:`m3p.agent.LocalizationAgent`, whose planner only :class:`M3PPolicy` uses) run inside
the environment; the policy sees the belief, never the truth, and chooses the velocity.

Observation (a Dict; float64 arrays, padded and masked):
  ``weights`` (K,), ``means`` (K, 3) [x m, y m, theta rad], ``covs`` (K, 3, 3), ``mode_mask``
  (K,) 1 for a real mode: the K heaviest modes, heaviest first; ``detections`` (D, 3)
  [id, range m, bearing rad] of the last scan with ``detection_mask`` (D,); ``n_modes`` (1,).
Action: ``(v, omega)`` in a Box within the world's motion limits (m/s, rad/s), held for one
  cycle of the motion model's dt.
Initialization: at ``reset`` and whenever the kidnap detector restarts global localization,
  the environment executes the initialization's own commands (stand still, turn in place)
  until it is done (reset's initialization is before the first observation and costs nothing;
  a re-initialization's time is charged in the step that triggered it).
Reward per step: ``-time_cost`` per simulated second, ``-collision_cost`` per bump, and at the
  end ``+correct_bonus`` (localized within 0.2 m and 0.3 rad of the truth) or
  ``-wrong_penalty`` (localized elsewhere).
Ends: ``terminated`` when a mode reaches the localization weight (a belief localized by the
  initialization alone ends at the first step, which then does not move); ``truncated`` at
  ``max_time``.
``reset(seed=s)`` determines everything: the episode equals ``run_episode(world, seed=s)``'s
  for the same actions. ``info`` holds the truth (``true_pose``) for evaluation only.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..agent import INITIALIZING, LocalizationAgent, make_context
from ..config import Config
from ..sim.env import SimEnv
from ..sim.metrics import is_correct
from ..world import load_world


class ActiveLocalizationEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, world="maze", max_time: float = 300.0, planner: str = "m3p", config: Config | None = None,
                 max_modes: int = 16, max_detections: int = 16, time_cost: float = 1.0,
                 collision_cost: float = 10.0, correct_bonus: float = 100.0, wrong_penalty: float = 100.0,
                 p_miss: float = 0.0, false_positive_rate: float = 0.0, noise_scale: float = 1.0):
        self.world = load_world(world) if isinstance(world, str) else world
        self.config = dataclasses.replace(config or Config(), max_time=float(max_time))
        self.planner_name = planner
        self.K, self.D = int(max_modes), int(max_detections)
        self.time_cost, self.collision_cost = float(time_cost), float(collision_cost)
        self.correct_bonus, self.wrong_penalty = float(correct_bonus), float(wrong_penalty)
        self.faults = dict(p_miss=p_miss, false_positive_rate=false_positive_rate, noise_scale=noise_scale)
        m = self.world.motion
        self.action_space = spaces.Box(np.array([-m.max_speed, -m.max_turn_rate]),
                                       np.array([m.max_speed, m.max_turn_rate]), dtype=np.float64)
        b, pi, big = self.world.bounds, np.pi, 1e9  # covariances beyond 1e9 are clipped: meaningless anyway
        lo_pose = np.array([b[0] - 1.0, b[1] - 1.0, -pi])
        hi_pose = np.array([b[2] + 1.0, b[3] + 1.0, pi])
        max_id = float(self.world.landmark_ids.max()) if len(self.world.landmark_ids) else 0.0
        reach = 2.0 * self.world.sensor.max_range + 1.0
        self.observation_space = spaces.Dict({
            "weights": spaces.Box(0.0, 1.0, (self.K,), np.float64),
            "means": spaces.Box(np.tile(lo_pose, (self.K, 1)), np.tile(hi_pose, (self.K, 1)), dtype=np.float64),
            "covs": spaces.Box(-big, big, (self.K, 3, 3), np.float64),
            "mode_mask": spaces.Box(0, 1, (self.K,), np.int8),
            "n_modes": spaces.Box(0, np.iinfo(np.int64).max, (1,), np.int64),
            "detections": spaces.Box(np.tile([0.0, 0.0, -pi], (self.D, 1)), np.tile([max_id, reach, pi], (self.D, 1)),
                                     dtype=np.float64),
            "detection_mask": spaces.Box(0, 1, (self.D,), np.int8),
        })
        self._context = None
        self.agent = self.sim = None

    # ------------------------------------------------------------------ gymnasium
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(2 ** 31 - 1))
        self.sim = SimEnv(self.world, episode_seed, start_clearance=self.config.planner.clearance_margin,
                          **self.faults)
        if self._context is None:  # the models, grid and graph: built once, shared by every episode
            self._context = make_context(self.world, self.config)
        self.agent = LocalizationAgent(self.world, self.planner_name, episode_seed, self.config,
                                       context=self._context)
        self.collisions = 0
        det = self.sim.reset()
        cmd = self.agent.observe(det)
        det, _ = self._run_initialization(cmd, det)
        return self._obs(det), self._info()

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=float).reshape(2), self.action_space.low, self.action_space.high)
        t0 = self.sim.t
        det, bumps = self.sim.last, 0
        if not self.agent.localized:  # (localized by the initialization alone: the episode is over)
            det, odom, bumped = self.sim.step(a)
            cmd = self.agent.observe(det, odom, bumped, commanded=a)
            det, more = self._run_initialization(cmd, det)
            bumps = int(bumped) + more
        self.collisions += bumps
        reward = -self.time_cost * (self.sim.t - t0) - self.collision_cost * bumps
        terminated = self.agent.localized
        truncated = not terminated and self.sim.t >= self.config.max_time - 1e-9
        info = self._info()
        if terminated:
            best = self.agent.estimate
            info["correct"] = is_correct((best.x, best.y, best.theta), self.sim.pose)
            reward += self.correct_bonus if info["correct"] else -self.wrong_penalty
        return self._obs(det), float(reward), bool(terminated), bool(truncated), info

    # ------------------------------------------------------------------ parts
    def _run_initialization(self, cmd, det):
        """Execute the initialization's commands until the agent tracks (or time is up)."""
        bumps = 0
        while cmd is not None and self.agent.phase == INITIALIZING and self.sim.t < self.config.max_time - 1e-9:
            det, odom, bumped = self.sim.step(cmd)
            bumps += int(bumped)
            cmd = self.agent.observe(det, odom, bumped)
        return det, bumps

    def _obs(self, det):
        K, D = self.K, self.D
        obs = {"weights": np.zeros(K), "means": np.zeros((K, 3)), "covs": np.zeros((K, 3, 3)),
               "mode_mask": np.zeros(K, dtype=np.int8), "n_modes": np.zeros(1, dtype=np.int64),
               "detections": np.zeros((D, 3)), "detection_mask": np.zeros(D, dtype=np.int8)}
        b = self.agent.belief
        if b is not None and len(b):
            order = np.argsort(-b.log_weights, kind="stable")[:K]
            k = len(order)
            obs["weights"][:k] = np.clip(b.weights[order], 0.0, 1.0)
            obs["means"][:k], obs["covs"][:k] = b.means[order], b.covs[order]
            obs["mode_mask"][:k] = 1
            obs["n_modes"][0] = len(b)
        n = min(len(det), D)
        obs["detections"][:n, 0] = det.ids[:n]
        obs["detections"][:n, 1:] = det.z[:n]
        obs["detection_mask"][:n] = 1
        for key in ("means", "covs", "detections"):  # within the declared bounds (a far-drifted mode)
            box = self.observation_space[key]
            obs[key] = np.clip(obs[key], box.low, box.high)
        return obs

    def _info(self):
        return {"t": self.sim.t, "phase": self.agent.phase, "true_pose": self.sim.pose, "collisions": self.collisions}


class M3PPolicy:
    """Plays :class:`ActiveLocalizationEnv` with the M3P planner of the env's own agent:
    ``action = policy(obs)``. The same seeds give the same episodes as ``run_episode``."""

    def __init__(self, env):
        self.env = env.unwrapped

    def __call__(self, obs=None) -> np.ndarray:
        cmd = self.env.agent.decide()
        return np.array([cmd.v, cmd.omega])

