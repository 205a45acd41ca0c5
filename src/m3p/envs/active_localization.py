"""``m3p/ActiveLocalization-v0``: a belief-space Gymnasium environment for active localization.

The simulated robot (:class:`m3p.sim.SimEnv`) and the tracker (a
:class:`m3p.agent.LocalizationAgent`) run inside the environment; the policy sees the belief,
never the truth, and chooses the velocity. Two policies come with it: :class:`M3PObservationPolicy`
acts from the observation alone (M3P's planner on the observed modes, with the map), and
:class:`M3PExpert` drives the environment's own agent (an expert that needs the environment:
its episodes are ``run_episode``'s).

Observation (a Dict; arrays padded and masked):
  ``weights`` (K,), ``means`` (K, 3) [x m, y m, theta rad], ``covs`` (K, 3, 3), ``mode_ids``
  (K,) the tracker's labels of its modes, ``mode_mask`` (K,) 1 for a real mode: the K heaviest
  modes, heaviest first; ``detections`` (D, 3) [id, range m, bearing rad] of the last scan with
  ``detection_mask`` (D,); ``n_modes`` (1,); ``initializing`` (1,) 1 while the agent
  initializes (the action is then ignored).
Action: ``(v, omega)`` in a Box within the world's motion limits (m/s, rad/s), held for one
  cycle of the motion model's dt.
Initialization: at ``reset`` the environment executes the initialization's own commands (stand
  still, turn in place) until it is done, before the first observation, at no cost. When the
  kidnap detector restarts global localization, each step executes at most
  ``init_cycles_per_step`` cycles of them (the action ignored), so that a step is a bounded
  amount of simulated time, and charges their time.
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
from ..belief import GaussianMixtureBelief
from ..config import Config
from ..sim.env import SimEnv
from ..sim.metrics import is_correct
from ..world import load_world


class ActiveLocalizationEnv(gym.Env):
    """``m3p/ActiveLocalization-v0`` (see the module's text): ``world`` a name, path or World; the
    reward's terms; the true robot's faults; ``init_cycles_per_step`` the initialization cycles
    one step runs at most."""
    metadata = {"render_modes": []}

    def __init__(self, world="maze", max_time: float = 300.0, planner: str = "m3p", config: Config | None = None,
                 max_modes: int = 16, max_detections: int = 16, time_cost: float = 1.0,
                 collision_cost: float = 10.0, correct_bonus: float = 100.0, wrong_penalty: float = 100.0,
                 p_miss: float = 0.0, false_positive_rate: float = 0.0, noise_scale: float = 1.0,
                 init_cycles_per_step: int = 50):
        if not (isinstance(init_cycles_per_step, int) and init_cycles_per_step >= 1):
            raise ValueError(f"init_cycles_per_step must be an integer >= 1, got {init_cycles_per_step!r}")
        self.init_cycles_per_step = init_cycles_per_step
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
            "mode_ids": spaces.Box(0, np.iinfo(np.int64).max, (self.K,), np.int64),
            "mode_mask": spaces.Box(0, 1, (self.K,), np.int8),
            "n_modes": spaces.Box(0, np.iinfo(np.int64).max, (1,), np.int64),
            "detections": spaces.Box(np.tile([0.0, 0.0, -pi], (self.D, 1)), np.tile([max_id, reach, pi], (self.D, 1)),
                                     dtype=np.float64),
            "detection_mask": spaces.Box(0, 1, (self.D,), np.int8),
            "initializing": spaces.Box(0, 1, (1,), np.int8),
        })
        self._context = None
        self.agent = self.sim = None

    # ------------------------------------------------------------------ gymnasium
    def reset(self, *, seed=None, options=None):
        """A new episode (``seed`` determines it), run through its initialization: (observation, info)."""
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
        self._init_cmd = self.agent.observe(det)
        det, _ = self._run_initialization(det, None)
        return self._obs(det), self._info()

    def step(self, action):
        """Hold ``action`` (v, omega) for one cycle (ignored while initializing): (observation,
        reward, terminated, truncated, info)."""
        a = np.clip(np.asarray(action, dtype=float).reshape(2), self.action_space.low, self.action_space.high)
        t0 = self.sim.t
        det, bumps = self.sim.last, 0
        if self._init_cmd is not None:  # a re-initialization under way: its own commands
            det, bumps = self._run_initialization(det, self.init_cycles_per_step)
        elif not self.agent.localized:  # (localized by the initialization alone: the episode is over)
            det, odom, bumped = self.sim.step(a)
            self._init_cmd = self.agent.observe(det, odom, bumped, commanded=a)  # not None: re-initializing
            bumps = int(bumped)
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
    def _run_initialization(self, det, cycles):
        """Execute the initialization's commands until the agent tracks, time is up or (with
        ``cycles``) for that many cycles. Returns (the last scan, bumps)."""
        bumps, n = 0, 0
        while (self._init_cmd is not None and self.agent.phase == INITIALIZING
               and self.sim.t < self.config.max_time - 1e-9 and (cycles is None or n < cycles)):
            det, odom, bumped = self.sim.step(self._init_cmd)
            bumps, n = bumps + int(bumped), n + 1
            self._init_cmd = self.agent.observe(det, odom, bumped)
        if self.agent.phase != INITIALIZING:
            self._init_cmd = None
        return det, bumps

    def _obs(self, det):
        K, D = self.K, self.D
        obs = {"weights": np.zeros(K), "means": np.zeros((K, 3)), "covs": np.zeros((K, 3, 3)),
               "mode_ids": np.zeros(K, dtype=np.int64), "mode_mask": np.zeros(K, dtype=np.int8),
               "n_modes": np.zeros(1, dtype=np.int64), "detections": np.zeros((D, 3)),
               "detection_mask": np.zeros(D, dtype=np.int8),
               "initializing": np.array([self.agent.phase == INITIALIZING], dtype=np.int8)}
        b = self.agent.belief
        if b is not None and len(b):
            order = np.argsort(-b.log_weights, kind="stable")[:K]
            k = len(order)
            obs["weights"][:k] = np.clip(b.weights[order], 0.0, 1.0)
            obs["means"][:k], obs["covs"][:k] = b.means[order], b.covs[order]
            obs["mode_ids"][:k] = b.ids[order]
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


class M3PExpert:
    """Plays :class:`ActiveLocalizationEnv` with the M3P planner of the environment's own agent:
    ``action = expert(obs)``. An expert that needs the environment (``env.unwrapped.agent``: the
    tracker's whole belief, its accounts and its plan), not an observation policy; the same
    seeds give the same episodes as ``run_episode``."""

    def __init__(self, env):
        self.env = env.unwrapped

    def __call__(self, obs=None) -> np.ndarray:
        if self.env.agent.phase == INITIALIZING:  # the environment runs the initialization itself
            return np.zeros(2)
        cmd = self.env.agent.decide()
        return np.array([cmd.v, cmd.omega])


class M3PObservationPolicy:
    """M3P acting from :class:`ActiveLocalizationEnv`'s observation alone: the observed modes
    (the K heaviest, their weights renormalised) are its belief, the world its map. It plans
    with M3P's targets and rollouts, follows the chosen path with the mode it was planned on,
    and replans on Alg. 1's conditions, as the agent's planner does. ``policy.reset()`` at each
    new episode (a vector environment's policies: one each)."""

    def __init__(self, world, config: Config | None = None, seed: int = 0):
        from ..planning.registry import make_planner
        from ..rng import make_streams

        self.world = load_world(world) if isinstance(world, str) else world
        self.context = make_context(self.world, config or Config())
        self.planner = make_planner("m3p", self.context)
        self.rng = make_streams(seed).planner
        self.reset()

    def reset(self):
        """Forget the plan (a new episode)."""
        self.policy = self.ids_at_plan = self.planned_ids = None

    def __call__(self, obs) -> np.ndarray:
        k = int(np.asarray(obs["mode_mask"]).sum())
        if obs["initializing"][0] or k == 0:
            self.reset()
            return np.zeros(2)
        belief = belief_from_observation(obs)
        if belief.is_localized(self.context.config.tracker.localized_weight):
            return np.zeros(2)
        reason = self.planner.needs_replan(self.policy, belief, self.ids_at_plan, planned_ids=self.planned_ids)
        if reason:
            d = self.planner.plan(belief, rng=self.rng)
            self.policy, self.ids_at_plan, self.planned_ids = d.policy, belief.ids.copy(), d.planned_ids
        return self.context.motion.clip_controls(self.policy.control(belief))


def belief_from_observation(obs) -> GaussianMixtureBelief:
    """The observed modes of an :class:`ActiveLocalizationEnv` observation as a belief (their
    weights renormalised over them)."""
    k = int(np.asarray(obs["mode_mask"]).sum())
    w = np.maximum(np.asarray(obs["weights"][:k], dtype=float), 1e-300)
    covs = np.asarray(obs["covs"][:k], dtype=float)
    return GaussianMixtureBelief(np.asarray(obs["means"][:k], dtype=float), 0.5 * (covs + covs.transpose(0, 2, 1)),
                                 np.log(w / w.sum()), np.zeros(k), np.asarray(obs["mode_ids"][:k], dtype=np.int64))
