"""Frozen dataclasses of every parameter, validated on construction.

Each field is declared with its legal range; a bad value raises ConfigError naming the
field, e.g. ``sensor.max_range must be > 0, got -1.0``. Degrees appear only at the file
boundary (world loader); inside, everything is SI and radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

from .errors import ConfigError


def _check(section: str, name: str, value, lo=None, hi=None, lo_open=False, hi_open=False, integer=False):
    label = f"{section}.{name}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{label} must be a number, got {value!r}")
    if integer and int(value) != value:
        raise ConfigError(f"{label} must be an integer, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{label} must be finite, got {value!r}")
    if lo is not None and (value <= lo if lo_open else value < lo):
        raise ConfigError(f"{label} must be {'>' if lo_open else '>='} {lo}, got {value!r}")
    if hi is not None and (value >= hi if hi_open else value > hi):
        raise ConfigError(f"{label} must be {'<' if hi_open else '<='} {hi}, got {value!r}")


class _Validated:
    SECTION = ""
    # name -> dict(lo=, hi=, lo_open=, hi_open=, integer=)
    RANGES: dict = {}

    def __post_init__(self):
        for f in fields(self):
            spec = self.RANGES.get(f.name)
            if spec is not None:
                _check(self.SECTION, f.name, getattr(self, f.name), **spec)
        self._extra_checks()

    def _extra_checks(self):
        pass

    def with_(self, **kw):
        return replace(self, **kw)


@dataclass(frozen=True)
class SensorConfig(_Validated):
    """Range-bearing-id landmark sensor (paper V-A). Defaults: the authors' values."""

    max_range: float = 1.61  # m, inclusive
    half_fov: float = math.radians(18.0)  # rad
    range_std: float = 0.01  # sigma_b^r, m
    range_std_growth: float = 0.05  # eta_r, std grows by this per metre of range
    bearing_std: float = math.radians(1.0)  # sigma_b^theta, rad
    bearing_std_growth: float = 0.0  # eta_theta, rad per metre of range
    # a marker with a facing (landmark yaw) is seen only within this angle of its face's normal
    max_incidence: float = math.radians(75.0)  # rad

    SECTION = "sensor"
    RANGES = {
        "max_range": dict(lo=0, lo_open=True),
        "half_fov": dict(lo=0, hi=math.pi, lo_open=True),
        "range_std": dict(lo=0, lo_open=True),
        "range_std_growth": dict(lo=0),
        "bearing_std": dict(lo=0, lo_open=True),
        "bearing_std_growth": dict(lo=0),
        "max_incidence": dict(lo=0, hi=math.pi / 2, lo_open=True),
    }


@dataclass(frozen=True)
class MotionConfig(_Validated):
    """Unicycle with velocity noise (paper V-A). Defaults: the authors' values."""

    dt: float = 0.1  # s
    max_speed: float = 0.5  # m/s
    max_turn_rate: float = 0.6  # rad/s
    speed_std: float = 0.005  # m/s at zero speed
    speed_std_growth: float = 0.05  # per m/s of |v|
    turn_rate_std: float = 0.015  # rad/s at zero turn rate
    turn_rate_std_growth: float = 0.05  # per rad/s of |omega|

    SECTION = "motion"
    RANGES = {
        "dt": dict(lo=0, hi=10, lo_open=True),
        "max_speed": dict(lo=0, lo_open=True),
        "max_turn_rate": dict(lo=0, lo_open=True),
        "speed_std": dict(lo=0, lo_open=True),
        "speed_std_growth": dict(lo=0),
        "turn_rate_std": dict(lo=0, lo_open=True),
        "turn_rate_std_growth": dict(lo=0),
    }


@dataclass(frozen=True)
class TrackerConfig(_Validated):
    """EKF multi-hypothesis tracker (paper V-B.4, Alg. 3) and its weight models.

    weight_model: "detection" (default: probability of detection, clutter, normalised
    Gaussian on S = H P H^T + R) or "paper" (Eq. 4-5 on matched pairs with Alg. 3's gamma).
    """

    weight_model: str = "detection"
    delta_w: float = 0.01  # prune modes with weight <= delta_w (paper's table)
    kappa: float = 1e-4  # Alg. 3: gamma = exp(-alpha * beta * kappa)
    gate_prob: float = 0.999  # chi-square(2) gate on the association Mahalanobis distance
    p_detect: float = 0.95  # probability a predicted-visible landmark is detected
    clutter_rate: float = 0.02  # expected unexplained detections per step
    # The evidence model (m3p.belief.visibility; the README's "Evidence"). P(a predicted landmark
    # is in view): "pose" (each edge's margin - range, field of view, the shadow of a wall's
    # end - is uncertain by the mode's pose only, H P H^T, and softened by edge_range /
    # edge_bearing: visibility follows the true geometry, not the noisy measurement) or
    # "edges" (earlier versions: the range and field-of-view limits softened by the predicted
    # observation's std, S = H P H^T + R, plus edge_range / edge_bearing; three-point occlusion)
    visibility_model: str = "pose"
    # the edges' own softness, charged as independent at every scan: 0 for a sensor whose view
    # ends sharply (the simulator's); "edges" was built with 0.06 m and 2 degrees
    edge_range: float = 0.0  # m
    edge_bearing: float = 0.0  # rad
    # occlusion edges are soft too: a landmark is tested from the mode's mean and from points
    # shifted sideways by 2 position std (at least this, at most 0.1 m); a mode 1 mm from the
    # truth must not call a landmark grazing a wall's end clutter (measured: seed 11 lost so)
    edge_occlusion: float = 0.01  # m
    # exponent on each scan's likelihood in the weight update (a power likelihood). With the
    # "edges" model, misses charged at every scan and a chi-square gate it was what kept mirror
    # modes from drifting apart (maze seeds 1-30: 1.0 -> 23/30 correct, 0.3 -> 27/30). With the
    # default model it is a hedge against what no model here holds: the dense prior's grid (a
    # room's best-aligned mode wins over the true one) and views through gaps the three-point
    # occlusion test misses. Measured on maze seeds 0:50 (README): 1.0 and 0.5 lose 2 of 50
    # episodes for the entropy baseline, 0.3 none.
    likelihood_temper: float = 0.3
    # "fixed": likelihood_temper at every scan; "calibrated": the temper follows how often the
    # scans surprise the model, from likelihood_temper (its floor) to 1 (m3p.belief.calibration:
    # the share of evidence the best mode cannot explain against 1 - p_detect, its counts
    # decaying by calibration_decay a scan from calibration_prior items at the floor's rate)
    temper_model: str = "fixed"
    calibration_decay: float = 0.97
    calibration_prior: float = 20.0
    # how a missed prediction is charged: "conditioned" (the mode is conditioned on not seeing
    # it, its Gaussian truncated at the limiting edge, and charged the miss's probability: a
    # repeat from the same view costs almost nothing), "new_information" (only what a miss adds
    # to the largest pd already charged for that landmark by that mode since it came into view:
    # m3p.belief.misses) or "every_scan" (log(1 - pd) at each scan, the paper's reading)
    miss_charge: str = "conditioned"
    # "likelihood": a detection is matched where the landmark explains it better than a miss and
    # clutter do; "chi2": within the gate_prob chi-square gate (a 3.7-sigma detection then costs
    # a miss and clutter, 7 nats at full strength: maze seed 8 lost its true mode so)
    gate: str = "likelihood"
    # how a detection's visibility factor (pd / p_detect: the chance it is in view at all) is
    # charged: "new_information": a landmark detected at every scan since its account opened is
    # charged only when its factor falls below the smallest already charged (one latent pose
    # error decides every scan's visibility: P(in view now | in view at each scan before) =
    # Phi(min kappa) / Phi(the earlier min kappa)); or "every_scan"
    hit_charge: str = "new_information"
    # "new_information": a miss predicted within this squared Mahalanobis distance (under the
    # predicted S) of the observation its account was charged at is the same view again
    miss_new_view: float = 1.0
    iekf_iterations: int = 3  # relinearisations of the measurement update (1 = plain EKF)
    merge_mahalanobis: float = 1.0  # merge two modes whose squared distance is below this
    localized_weight: float = 0.99  # localized: one mode with weight >= this (paper)
    # a bumper contact is evidence: a mode whose commanded step would have stayed clear of
    # every wall (by bump_margin, or 2 position std if larger) explains it with this likelihood
    bump_free_likelihood: float = 0.05
    bump_margin: float = 0.03  # m
    # the kidnap detector's misses: only predicted landmarks at least this likely to be detected
    sure_miss_pd: float = 0.8

    SECTION = "tracker"
    RANGES = {
        "delta_w": dict(lo=0, hi=1, hi_open=True),
        "kappa": dict(lo=0),
        "gate_prob": dict(lo=0, hi=1, lo_open=True, hi_open=True),
        "p_detect": dict(lo=0, hi=1, lo_open=True, hi_open=True),
        "clutter_rate": dict(lo=0, lo_open=True),
        "edge_range": dict(lo=0),
        "edge_bearing": dict(lo=0),
        "edge_occlusion": dict(lo=0),
        "likelihood_temper": dict(lo=0, lo_open=True, hi=1),
        "calibration_decay": dict(lo=0, hi=1, lo_open=True, hi_open=True),
        "calibration_prior": dict(lo=0, lo_open=True),
        "miss_new_view": dict(lo=0),
        "merge_mahalanobis": dict(lo=0),
        "localized_weight": dict(lo=0.5, hi=1, hi_open=True),
        "iekf_iterations": dict(lo=1, hi=20, integer=True),
        "bump_free_likelihood": dict(lo=0, hi=1, lo_open=True),
        "bump_margin": dict(lo=0, hi=1),
        "sure_miss_pd": dict(lo=0, hi=1),
    }

    def _extra_checks(self):
        if self.temper_model not in ("fixed", "calibrated"):
            raise ConfigError(f"tracker.temper_model must be 'fixed' or 'calibrated', got {self.temper_model!r}")
        if self.weight_model not in ("detection", "paper"):
            raise ConfigError(f"tracker.weight_model must be 'detection' or 'paper', got {self.weight_model!r}")
        if self.miss_charge not in ("every_scan", "new_information", "conditioned"):
            raise ConfigError("tracker.miss_charge must be 'every_scan', 'new_information' or 'conditioned', "
                              f"got {self.miss_charge!r}")
        if self.visibility_model not in ("edges", "pose"):
            raise ConfigError(f"tracker.visibility_model must be 'edges' or 'pose', got {self.visibility_model!r}")
        if self.hit_charge not in ("every_scan", "new_information"):
            raise ConfigError(f"tracker.hit_charge must be 'every_scan' or 'new_information', got {self.hit_charge!r}")
        if self.hit_charge == "new_information" and self.miss_charge == "new_information":
            raise ConfigError("tracker.hit_charge 'new_information' cannot be combined with tracker.miss_charge "
                              "'new_information' (one account per landmark): set tracker.hit_charge to 'every_scan'")
        if self.gate not in ("chi2", "likelihood"):
            raise ConfigError(f"tracker.gate must be 'chi2' or 'likelihood', got {self.gate!r}")
        if self.miss_charge == "conditioned" and self.visibility_model != "pose":
            raise ConfigError("tracker.miss_charge 'conditioned' needs tracker.visibility_model 'pose'")


@dataclass(frozen=True)
class DetectorConfig(_Validated):
    """Kidnap detection: a CUSUM over scans of the evidence the belief cannot explain.

    Each scan, every mode counts the evidence it explains (matched pairs) and the evidence it
    does not (expected detections it missed, weighted by their probability of detection, plus
    detections of map ids it cannot match). Each item is scored as a Bernoulli log-likelihood
    ratio of "lost" (a fraction ``p_lost`` of items unexplained) against "tracking"
    (``p_nominal``, set to cover misses, clutter and excess noise); the scan's score is that of
    the mode that explains it best, so the test fires only when no hypothesis explains what the
    robot sees. The sum, floored at 0, fires at ``threshold``."""

    enabled: bool = True
    p_nominal: float = 0.25
    p_lost: float = 0.8
    threshold: float = 12.0
    # bumps: a second Page's test over bumper contacts, which scans cannot outweigh (a belief
    # whose modes are all a room off keeps matching its markers while it drives into a wall
    # that only the truth has). A contact that no mode predicted scores log(p_lost /
    # bump_surprise_nominal), one that some mode predicted log((1 - p_lost) / (1 -
    # bump_surprise_nominal)); it fires at the same threshold (the defaults: at the 5th
    # surprising bump in a row)
    bump_surprise_nominal: float = 0.05  # chance that no mode predicts a bump while one holds the truth

    SECTION = "detector"
    RANGES = {
        "p_nominal": dict(lo=0, hi=1, lo_open=True, hi_open=True),
        "p_lost": dict(lo=0, hi=1, lo_open=True, hi_open=True),
        "threshold": dict(lo=0, lo_open=True),
        "bump_surprise_nominal": dict(lo=0, hi=1, lo_open=True, hi_open=True),
    }

    def _extra_checks(self):
        if not isinstance(self.enabled, bool):
            raise ConfigError(f"detector.enabled must be true or false, got {self.enabled!r}")
        if self.p_lost <= self.p_nominal:
            raise ConfigError(f"detector.p_lost must be > detector.p_nominal, got {self.p_lost!r}")
        if self.p_lost <= self.bump_surprise_nominal:
            raise ConfigError(f"detector.p_lost must be > detector.bump_surprise_nominal, got {self.p_lost!r}")


@dataclass(frozen=True)
class InitConfig(_Validated):
    """Global initialization (paper V-B, "To estimate b_0")."""

    position_step: float = 0.05  # m between sampled positions
    # memory bound: a prior of more modes than this (a floor of several hundred m^2) is sampled
    # with a position step grown by sqrt(modes / max_prior_modes), position_std growing with it
    # (its first scan holds about 0.5 kB per prior mode at its peak)
    max_prior_modes: int = 1_200_000
    heading_count: int = 16  # sampled headings per position
    position_std: float = 0.05  # m, initial std of each mode
    heading_std: float = math.radians(12.0)  # rad
    max_updates: int = 20  # stationary updates at most
    stable_updates: int = 3  # stop when the mode count is unchanged this many updates
    min_landmarks: int = 2  # turn in place until this many landmarks were seen (and modes few)
    max_modes_to_plan: int = 12  # keep turning in place while more modes than this remain
    max_turn_steps: int = 210  # at most this many in-place turning steps (one full turn)
    # one view of one wall leaves heading and sideways position trading off (errors of 0.1 m
    # and 0.14 rad seen); 0.03 / 0.03 turns until that is gone (36/36 init poses within
    # 0.1 m / 0.1 rad) but measured worse end to end (24/30 vs 27/30 on maze seeds 1-30)
    max_heading_std: float = 0.5  # rad: keep turning while a mode's heading is less sure than this
    max_position_std: float = 1.0  # m: keep turning while a mode's position is less sure than this
    # exponent on the scans' likelihood during initialization; full strength (the paper) gave
    # 24/30 on maze seeds 1-30, the tracker's tempered 0.3 gave 27/30
    likelihood_temper: float = 0.3

    SECTION = "init"
    RANGES = {
        "position_step": dict(lo=0, lo_open=True),
        "max_prior_modes": dict(lo=1, integer=True),
        "heading_count": dict(lo=1, integer=True),
        "position_std": dict(lo=0, lo_open=True),
        "heading_std": dict(lo=0, lo_open=True),
        "max_updates": dict(lo=1, integer=True),
        "stable_updates": dict(lo=1, integer=True),
        "min_landmarks": dict(lo=0, integer=True),
        "max_modes_to_plan": dict(lo=1, integer=True),
        "max_turn_steps": dict(lo=0, integer=True),
        "max_heading_std": dict(lo=0, lo_open=True),
        "max_position_std": dict(lo=0, lo_open=True),
        "likelihood_temper": dict(lo=0, lo_open=True, hi=1),
    }


@dataclass(frozen=True)
class GraphConfig(_Validated):
    """Uniqueness graph U_g (paper IV-A)."""

    n_nodes: int = 4000
    seed: int = 0  # node sampling is part of the offline map product, not of an episode

    SECTION = "graph"
    RANGES = {"n_nodes": dict(lo=2, integer=True), "seed": dict(lo=0, integer=True)}


OBJECTIVES = ("gain", "rate", "entropy_rate")  # PlannerConfig.objective (m3p.planning.infogain.objective_score)


@dataclass(frozen=True)
class PlannerConfig(_Validated):
    """M3P online phase (paper IV-B, Alg. 1, Alg. 2) and the paper's table of parameters."""

    neighbourhood_radius: float = 1.2  # R, m
    c_fail: float = 1e6  # collision penalty c_fail / T
    horizon: float = 60.0  # s, RHC horizon
    rrt_iterations: int = 5000  # RRT* stops on this iteration count
    rrt_wall_cap: float = 1.0  # s, safety cap only (runs repeat when it is not hit)
    rollout_wall_cap: float = 30.0  # s, safety cap only on a replan's rollouts (logged when hit)
    rrt_range: float = 0.3  # m, RRT* extension length
    clearance_margin: float = 0.015  # m, planned paths keep radius + this from walls
    # M3P's grid paths keep a berth where they can: radius + clearance_margin + path_berth +
    # berth_sigmas x the mode's position std (rounded up to 1 cm, at most 0.1 m), a metre inside
    # it costing the search berth_cost metres (m3p.planning.berth). Maze seeds 0:40, median time
    # to localize: no berth 13.85 s; berth_cost 1.25 14.15, 1.5 14.30, 4 14.70; path_berth 0.03
    # 16.25 (with 4). path_berth = berth_sigmas = 0: the margin alone
    path_berth: float = 0.0  # m
    berth_sigmas: float = 2.0
    berth_cost: float = 1.25
    lookahead: float = 0.15  # m, pure-pursuit look-ahead of the feedback controller
    heading_gain: float = 1.5  # 1/s, turn rate per rad of heading error
    collision_check_steps: int = 10  # replan when a mode is expected to collide within this
    time_weight: float = 1e-3  # tie-break: score minus this per expected second
    # "gain": the paper's score, expected modes removed (minus c_fail / T); "rate": that gain
    # per second of the candidate's expected duration plus rate_offset; "entropy_rate": the
    # expected decrease of the mode weights' entropy per second of expected duration plus
    # rate_offset, minus c_fail / T (m3p.planning.infogain.objective_score)
    objective: str = "gain"
    rate_offset: float = 1.0  # s: the stop, the replan and the scans a decision costs besides its motion
    # also weigh the local motion set (m3p.planning.motions: turns in place and 0.3-1 m moves
    # in 8 directions from the heaviest mode) beside the targets' candidates
    local_motions: bool = False
    max_targets_per_mode: int = 2  # candidates per mode (best targets by Alg. 2 + tie-breaks)
    # rollouts are exact (the tracker on candidates x modes mixtures) while candidates x modes^2
    # (mode-states per rollout step) stays at or under this; above, the gain is estimated by
    # counting the hypotheses each candidate leaves (m3p.planning.counting). The cost of exact
    # rollouts grows with it: 16 modes and 32 candidates (8,192) replan in about 1.3 s, 32
    # modes and 61 candidates (62,464) in 13 s, so 10,000 keeps an exact replan near 2 s on a
    # 2-core machine; the maze, the offices and 4 x 4 rooms (at most 16 modes planned) stay
    # exact. 150,000 before (replans of up to 18 s on rooms 8 x 8)
    exact_rollout_limit: int = 10_000
    # a belief wider than this is planned on its heaviest modes only (candidates, truths and
    # rollouts), which bounds a replan's memory and time; the tracker keeps every mode
    max_planning_modes: int = 64
    grid_resolution: float = 0.02  # m, clearance and line-of-sight grids

    SECTION = "planner"
    RANGES = {
        "neighbourhood_radius": dict(lo=0, lo_open=True),
        "c_fail": dict(lo=0),
        "horizon": dict(lo=0, lo_open=True),
        "rrt_iterations": dict(lo=1, integer=True),
        "rrt_wall_cap": dict(lo=0, lo_open=True),
        "rollout_wall_cap": dict(lo=0, lo_open=True),
        "rrt_range": dict(lo=0, lo_open=True),
        "clearance_margin": dict(lo=0),
        "path_berth": dict(lo=0, hi=0.1),
        "berth_sigmas": dict(lo=0),
        "berth_cost": dict(lo=1),
        "lookahead": dict(lo=0, lo_open=True),
        "heading_gain": dict(lo=0, lo_open=True),
        "collision_check_steps": dict(lo=1, integer=True),
        "time_weight": dict(lo=0),
        "rate_offset": dict(lo=0, lo_open=True),
        "max_targets_per_mode": dict(lo=1, integer=True),
        "exact_rollout_limit": dict(lo=0, integer=True),
        "max_planning_modes": dict(lo=2, integer=True),
        "grid_resolution": dict(lo=0.001, hi=0.2),
    }

    def _extra_checks(self):
        if not isinstance(self.local_motions, bool):
            raise ConfigError(f"planner.local_motions must be true or false, got {self.local_motions!r}")
        if self.objective not in OBJECTIVES:
            raise ConfigError(f"planner.objective must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}")


@dataclass(frozen=True)
class Config:
    """All parameters of an episode except the world's own sensor and motion."""

    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    init: InitConfig = field(default_factory=InitConfig)
    graph: GraphConfig = field(default_factory=GraphConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    max_time: float = 300.0  # s of simulated time

    def __post_init__(self):
        _check("episode", "max_time", self.max_time, lo=0, lo_open=True)
