"""Candidate policies (paper IV-B.2): a local feedback controller that drives a mode along its
path to its target pose, using that mode's estimate. Batched over rollouts.

The controller is pure pursuit on the path with turning in place when the heading error is
large (a unicycle cannot do better in 0.255 m doors), then a final turn to the target's heading
(the target is a pose: what it sees depends on where it looks). Controls stay within the speed
and turn-rate limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .controller_kernel import control_rows


@dataclass
class PathSet:
    """Paths padded to a common length: pts (C, P, 2), s (C, P) cumulative arc length,
    total (C,), final_heading (C,)."""

    pts: np.ndarray
    s: np.ndarray
    total: np.ndarray
    final_heading: np.ndarray

    @staticmethod
    def from_paths(paths, headings):
        P = max(len(p) for p in paths)
        C = len(paths)
        pts = np.empty((C, P, 2))
        for c, p in enumerate(paths):
            pts[c, :len(p)] = p
            pts[c, len(p):] = p[-1]
        seg = np.hypot(*np.diff(pts, axis=1).transpose(2, 0, 1))
        s = np.concatenate([np.zeros((C, 1)), np.cumsum(seg, axis=1)], axis=1)
        return PathSet(pts, s, s[:, -1].copy(), np.asarray(headings, dtype=float))

    def take(self, idx):
        return PathSet(self.pts[idx], self.s[idx], self.total[idx], self.final_heading[idx])


def drive_alongside(controller, motion, x_own, x, paths, progress, a):
    """One noise-free step of candidates ``a``: each one's own mode x_own (C, 3) follows its
    path by the controller, and every pose of x (C, K, 3) makes the same motion from where it
    is (the collision pricing's rollouts). Updates x_own, x and progress in place; returns
    (x[a] after the step, done (len(a),))."""
    u, progress[a], done = controller.control(x_own[a], paths, progress[a], rows=a)
    x_own[a] = motion.f(x_own[a], u)
    xa = motion.f(x[a], u[:, None, :])
    x[a] = xa
    return xa, done


class Controller:
    """u = control(est, paths, progress): pure pursuit + turn in place + final alignment
    (compiled: :mod:`m3p.planning.controller_kernel`)."""

    def __init__(self, motion_cfg, lookahead: float, heading_gain: float, goal_tol: float = 0.04,
                 heading_tol: float = 0.05, turn_in_place: float = 0.6):
        self.vmax = motion_cfg.max_speed
        self.wmax = motion_cfg.max_turn_rate
        self.lookahead = lookahead
        self.k = heading_gain
        self.goal_tol = goal_tol
        self.heading_tol = heading_tol
        self.turn_in_place = turn_in_place

    def control(self, est, paths: PathSet, progress, rows=None):
        """est (B, 3); paths with B rows, or ``rows`` (B,) the path row of each estimate;
        progress (B,) arc length reached. Returns (u (B, 2), progress (B,), done (B,))."""
        rows = np.arange(len(est)) if rows is None else np.asarray(rows, dtype=np.int64)
        return control_rows(np.ascontiguousarray(est, dtype=float), rows, paths.pts, paths.s, paths.total,
                            paths.final_heading, np.asarray(progress, dtype=float), float(self.vmax),
                            float(self.wmax), float(self.lookahead), float(self.k), float(self.goal_tol),
                            float(self.heading_tol), float(self.turn_in_place))


class PathPolicy:
    """The executed policy pi_i: follow a path with the estimate of mode ``mode_id``."""

    finished_reason = "policy finished"  # the replan reason once it is done

    def __init__(self, mode_id: int, path, final_heading: float, controller: Controller, horizon_steps: int):
        self.mode_id = int(mode_id)
        self.paths = PathSet.from_paths([np.asarray(path)], [final_heading])
        self.controller = controller
        self.progress = np.zeros(1)
        self.steps = 0
        self.horizon_steps = horizon_steps
        self.finished = False

    def estimate(self, belief):
        k = np.flatnonzero(belief.ids == self.mode_id)
        return None if len(k) == 0 else belief.means[k[0]]

    def control(self, belief):
        est = self.estimate(belief)
        if est is None:
            self.finished = True
            return np.zeros(2)
        u, self.progress, done = self.controller.control(est[None], self.paths, self.progress)
        self.steps += 1
        self.finished = bool(done[0])
        return u[0]

    @property
    def expired(self) -> bool:
        """The receding horizon has passed (Alg. 1 replans then: reason "horizon")."""
        return self.steps >= self.horizon_steps

    def preview(self, belief, motion, steps: int):
        """Noise-free controls of the next ``steps`` steps, simulated on the tracked estimate."""
        est = self.estimate(belief)
        if est is None:
            return np.zeros((0, 2))
        x = est[None].copy()
        prog = self.progress.copy()
        out = []
        for _ in range(steps):
            u, prog, done = self.controller.control(x, self.paths, prog)
            out.append(u[0])
            if done[0]:
                break
            x = motion.f(x, u)
        return np.array(out)


class ConstantPolicy:
    """A fixed control for a number of steps (open loop)."""

    finished_reason = "done"
    mode_id = -1
    expired = False  # open loop for a fixed count: no horizon of its own

    def __init__(self, u, steps: int):
        self.u = np.asarray(u, dtype=float)
        self.steps_left = int(steps)
        self.finished = self.steps_left <= 0

    def control(self, belief):
        self.steps_left -= 1
        self.finished = self.steps_left <= 0
        return self.u.copy()

    def preview(self, belief, motion, steps):
        return np.tile(self.u, (min(steps, max(self.steps_left, 0)), 1))


class SpinPolicy(ConstantPolicy):
    """The safe fallback: turn in place (safe for every hypothesis of a disc robot)."""

    finished_reason = "fallback done"

    def __init__(self, turn_rate: float, steps: int):
        super().__init__([0.0, turn_rate], steps)
        self.turn_rate = turn_rate


class BumpRecovery(ConstantPolicy):
    """After a bumper contact: retrace the blocked step's direction for ``distance`` (the robot
    just came from there, so that space was free), then hand back to the planner. A plan made
    from a pose touching a wall would collide under every hypothesis at its first step.
    ``wedged``: the back-off itself bumped (walls ahead and behind, within a step): turn in
    place a quarter turn instead, which a disc robot always can; backing off again would only
    bounce between the two walls."""

    finished_reason = "backed off"

    def __init__(self, blocked_u, motion_cfg, distance: float = 0.1, wedged: bool = False):
        self.wedged = wedged
        if wedged:
            rate = motion_cfg.max_turn_rate
            super().__init__([0.0, rate], int(np.ceil(0.5 * np.pi / (rate * motion_cfg.dt))))
            return
        v = float(blocked_u[0])
        speed = 0.5 * motion_cfg.max_speed
        sign = -1.0 if v >= 0 else 1.0
        super().__init__([sign * speed, 0.0], int(np.ceil(distance / (speed * motion_cfg.dt))))


class SequencePolicy:
    """Policies one after another (a waypoint then a turn in place; a spin then a back-up)."""

    finished_reason = "done"

    def __init__(self, parts):
        self.parts = list(parts)
        self.k = 0
        self.steps = 0
        self.finished = not self.parts
        self.expired = False  # each part keeps its own horizon

    @property
    def mode_id(self):
        return self.parts[min(self.k, len(self.parts) - 1)].mode_id

    def control(self, belief):
        while self.k < len(self.parts) and (self.parts[self.k].finished or self.parts[self.k].expired):
            self.k += 1
        if self.k >= len(self.parts):
            self.finished = True
            return np.zeros(2)
        u = self.parts[self.k].control(belief)
        self.steps += 1
        last = self.parts[self.k]
        self.finished = self.k == len(self.parts) - 1 and (last.finished or last.expired)
        return u

    def preview(self, belief, motion, steps):
        k = self.k
        while k < len(self.parts) and (self.parts[k].finished or self.parts[k].expired):
            k += 1
        return self.parts[k].preview(belief, motion, steps) if k < len(self.parts) else np.zeros((0, 2))
