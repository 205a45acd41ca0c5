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


def _choice(section: str, name: str, value, allowed: tuple):
    if value not in allowed:
        raise ConfigError(f"{section}.{name} must be one of {', '.join(map(repr, allowed))}, got {value!r}")


def _unused_unless(cfg, names: tuple, condition: str):
    """Refuse a setting that another setting makes the code ignore (it would be silently lost)."""
    for name in names:
        default = next(f.default for f in fields(cfg) if f.name == name)
        if getattr(cfg, name) != default:
            raise ConfigError(f"{cfg.SECTION}.{name} is used only when {cfg.SECTION}.{condition}: "
                              f"remove it or set that")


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
class LidarConfig(_Validated):
    """A 2D laser scanner, in sensor_msgs/LaserScan's terms (REP-103: beam i at angle_min + i *
    angle_increment, counter-clockwise from the robot's x axis, the scanner at the robot's
    centre). It sees every wall, obstacle and occupied map cell."""

    angle_min: float = -2.356  # rad
    angle_max: float = 2.356  # rad
    beams: int = 271
    range_min: float = 0.05  # m: a shorter return is no return, as in ROS
    range_max: float = 8.0  # m: a longer one too
    range_std: float = 0.02  # m, each return's noise

    SECTION = "lidar"
    RANGES = {
        "angle_min": dict(lo=-math.pi, hi=math.pi),
        "angle_max": dict(lo=-math.pi, hi=math.pi),
        "beams": dict(lo=1, hi=100_000, integer=True),
        "range_min": dict(lo=0),
        "range_max": dict(lo=0, lo_open=True),
        "range_std": dict(lo=0, lo_open=True),
    }

    def _extra_checks(self):
        if self.angle_max < self.angle_min or (self.beams > 1 and self.angle_max == self.angle_min):
            raise ConfigError(f"lidar.angle_max must be > lidar.angle_min, got {self.angle_max!r} <= {self.angle_min!r}")
        if self.range_max <= self.range_min:
            raise ConfigError(f"lidar.range_max must be > lidar.range_min, got {self.range_max!r}")

    @property
    def angle_increment(self) -> float:
        """rad between neighbouring beams (0 for one beam)."""
        return (self.angle_max - self.angle_min) / (self.beams - 1) if self.beams > 1 else 0.0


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
    """EKF multi-hypothesis tracker (paper V-B.4, Alg. 3) and its weight model.

    The evidence model is m3p's (m3p.belief.visibility; docs/design.md): a predicted landmark
    is in view with the probability its pose margins give, a miss conditions the mode on not
    seeing it, a detection's visibility is charged once while it stays in view, and a detection
    is matched where the landmark explains it better than a miss and clutter do.
    """

    # "detection": the detection likelihood above (use it); "paper": Eq. 4-5 on matched pairs
    # with Alg. 3's gamma, to reproduce the paper
    weight_model: str = "detection"
    delta_w: float = 0.01  # prune modes lighter than this times the heaviest (paper's delta_w)
    kappa: float = 1e-4  # weight_model "paper" only: Alg. 3's gamma = exp(-alpha * beta * kappa)
    p_detect: float = 0.95  # your detector's probability of detecting a landmark in view
    clutter_rate: float = 0.02  # your detector's expected spurious detections per scan
    # how soft the sensor's view ends, charged at every scan: 0 for a view that ends sharply
    edge_range: float = 0.0  # m
    edge_bearing: float = 0.0  # rad
    # occlusion edges are soft: a landmark is also tested from points shifted sideways by 2
    # position std, at least this (so that a mode a hair off a wall's end keeps its view)
    edge_occlusion: float = 0.01  # m
    # exponent on each scan's likelihood (a power likelihood): lower it where your maps or
    # detector break the model more often than p_detect and clutter_rate say
    likelihood_temper: float = 0.3
    # "fixed": likelihood_temper at every scan; "calibrated": the temper follows how often the
    # scans surprise the model, from likelihood_temper up to 1 (m3p.belief.calibration)
    temper_model: str = "fixed"
    calibration_decay: float = 0.97  # "calibrated" only: the surprise counts' decay per scan
    calibration_prior: float = 20.0  # "calibrated" only: items at the floor's rate a belief starts with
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
        "p_detect": dict(lo=0, hi=1, lo_open=True, hi_open=True),
        "clutter_rate": dict(lo=0, lo_open=True),
        "edge_range": dict(lo=0),
        "edge_bearing": dict(lo=0),
        "edge_occlusion": dict(lo=0),
        "likelihood_temper": dict(lo=0, lo_open=True, hi=1),
        "calibration_decay": dict(lo=0, hi=1, lo_open=True, hi_open=True),
        "calibration_prior": dict(lo=0, lo_open=True),
        "merge_mahalanobis": dict(lo=0),
        "localized_weight": dict(lo=0.5, hi=1, hi_open=True),
        "iekf_iterations": dict(lo=1, hi=20, integer=True),
        "bump_free_likelihood": dict(lo=0, hi=1, lo_open=True),
        "bump_margin": dict(lo=0, hi=1),
        "sure_miss_pd": dict(lo=0, hi=1),
    }

    def _extra_checks(self):
        _choice(self.SECTION, "temper_model", self.temper_model, ("fixed", "calibrated"))
        _choice(self.SECTION, "weight_model", self.weight_model, ("detection", "paper"))
        if self.weight_model != "paper":
            _unused_unless(self, ("kappa",), "weight_model is 'paper'")
        if self.temper_model != "calibrated":
            _unused_unless(self, ("calibration_decay", "calibration_prior"), "temper_model is 'calibrated'")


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
    # one view of one wall leaves heading and sideways position trading off; turning until that
    # is gone costs more time than it saves (docs/design.md)
    max_heading_std: float = 0.5  # rad: keep turning while a mode's heading is less sure than this
    max_position_std: float = 1.0  # m: keep turning while a mode's position is less sure than this
    # exponent on the scans' likelihood during initialization (1 is the paper's full strength)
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


OBJECTIVES = ("gain", "entropy_rate")  # PlannerConfig.objective (m3p.planning.infogain.objective_score)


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
    # berth_sigmas x the mode's position std (at most 0.1 m), a metre inside it costing the
    # search berth_cost metres (m3p.planning.berth); raise them for a robot that tracks its path
    # loosely, path_berth = berth_sigmas = 0 for the margin alone
    path_berth: float = 0.0  # m
    berth_sigmas: float = 2.0
    berth_cost: float = 1.25
    lookahead: float = 0.15  # m, pure-pursuit look-ahead of the feedback controller
    heading_gain: float = 1.5  # 1/s, turn rate per rad of heading error
    collision_check_steps: int = 10  # replan when a mode is expected to collide within this
    time_weight: float = 1e-3  # tie-break: score minus this per expected second
    # "gain": the paper's score, expected modes removed minus c_fail / T (to reproduce the
    # paper); "entropy_rate": the expected decrease of the weights' entropy per second of the
    # candidate's expected duration plus rate_offset, minus c_fail / T (faster to localize)
    objective: str = "gain"
    # objective "entropy_rate" only: s a decision costs besides its motion (the stop, the replan, the scans)
    rate_offset: float = 1.0
    # also weigh the local motion set (m3p.planning.motions: turns in place and 0.3-1 m moves
    # in 8 directions from the heaviest mode) beside the targets' candidates
    local_motions: bool = False
    max_targets_per_mode: int = 2  # candidates per mode (best targets by Alg. 2 + tie-breaks)
    # rollouts are exact (the tracker on candidates x modes mixtures) while candidates x modes^2
    # (mode-states per rollout step) stays at or under this; above, the gain is estimated by
    # counting the hypotheses each candidate leaves (m3p.planning.counting). A replan's time
    # grows with it (docs/performance.md): lower it on a slower computer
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
        _choice(self.SECTION, "objective", self.objective, OBJECTIVES)
        if self.objective != "entropy_rate":
            _unused_unless(self, ("rate_offset",), "objective is 'entropy_rate'")


@dataclass(frozen=True)
class ScanConfig(_Validated):
    """How a laser scan weighs and moves each mode (m3p.belief.scan_update): a likelihood field
    as AMCL's (each return's distance to the map's nearest wall), each mode matched to the scan
    by Gauss-Newton from its mean, and the beams that see through a wall the mode expects, stop
    short of it, or return nothing where it expects one, counted against it."""

    hit_std: float = 0.05  # m: a return's distance to the nearest wall (AMCL's sigma_hit: the scanner's and the map's error)
    z_rand: float = 0.05  # share of returns from what the map does not hold (people, furniture), uniform in range
    max_beams: int = 60  # beams used of a scan, evenly spread (neighbours' errors are correlated)
    outlier_dist: float = 0.15  # m (3 hit_std): a return farther than this from every wall does not pull the pose, and tells
    through_margin: float = 0.15  # m: a return this far beyond (or short of) the wall a mode expects tells against it
    item_turn: float = 0.03  # rad: a short return tells against a pose only if short for it turned this much either way
    p_dropout: float = 0.05  # a beam that should hit a wall within range returns nothing (glass, black paint)
    iterations: int = 5  # Gauss-Newton steps of the scan match
    # the global initialization's grid (m3p.belief.scan_init): coarser is faster on a large floor
    init_step: float = 0.1  # m between positions
    init_turn: float = 0.05  # rad between headings

    SECTION = "scan"
    RANGES = {
        "hit_std": dict(lo=0, lo_open=True),
        "z_rand": dict(lo=0, hi=1, lo_open=True, hi_open=True),
        "max_beams": dict(lo=1, hi=10_000, integer=True),
        "outlier_dist": dict(lo=0, lo_open=True),
        "item_turn": dict(lo=0, hi=0.5),
        "through_margin": dict(lo=0, lo_open=True),
        "p_dropout": dict(lo=0, hi=1, lo_open=True, hi_open=True),
        "iterations": dict(lo=1, hi=50, integer=True),
        "init_step": dict(lo=0, lo_open=True),
        "init_turn": dict(lo=0, hi=math.pi, lo_open=True),
    }


@dataclass(frozen=True)
class AMCLConfig(_Validated):
    """The AMCL baseline (m3p.belief.amcl), Nav2's nav2_amcl defaults: global localization from
    uniform particles, the odometry model's alphas, the likelihood field (its ``p += pz^3``
    weighting), KLD-sampling, and localized where the particles' covariance (``/amcl_pose``'s)
    falls under the thresholds of Nav2's first IsLocalized check (navigation2 #504)."""

    min_particles: int = 500
    max_particles: int = 2000
    global_particles: int = 2000  # spread uniformly over the free space by the global localization
    alpha1: float = 0.2  # rotation noise from rotation
    alpha2: float = 0.2  # rotation noise from translation
    alpha3: float = 0.2  # translation noise from translation
    alpha4: float = 0.2  # translation noise from rotation
    z_hit: float = 0.5
    z_rand: float = 0.5
    sigma_hit: float = 0.2  # m
    laser_likelihood_max_dist: float = 2.0  # m: the likelihood field's cap
    max_beams: int = 60
    pf_err: float = 0.05  # KLD-sampling's bound on the error
    pf_z: float = 0.99  # its quantile
    update_min_d: float = 0.25  # m travelled before a filter update
    update_min_a: float = 0.2  # rad turned before a filter update
    localized_var_xy: float = 0.25  # m^2: the particles' x and y variances under this, and
    localized_var_yaw: float = math.pi / 4  # rad^2: its heading's, is localized

    SECTION = "amcl"
    RANGES = {
        "min_particles": dict(lo=1, hi=10_000_000, integer=True),
        "max_particles": dict(lo=1, hi=10_000_000, integer=True),
        "global_particles": dict(lo=1, hi=10_000_000, integer=True),
        **{f"alpha{i}": dict(lo=0) for i in range(1, 5)},
        "z_hit": dict(lo=0, hi=1),
        "z_rand": dict(lo=0, hi=1),
        "sigma_hit": dict(lo=0, lo_open=True),
        "laser_likelihood_max_dist": dict(lo=0, lo_open=True),
        "max_beams": dict(lo=2, hi=10_000, integer=True),
        "pf_err": dict(lo=0, hi=1, lo_open=True, hi_open=True),
        "pf_z": dict(lo=0, hi=1, lo_open=True, hi_open=True),
        "update_min_d": dict(lo=0),
        "update_min_a": dict(lo=0),
        "localized_var_xy": dict(lo=0, lo_open=True),
        "localized_var_yaw": dict(lo=0, lo_open=True),
    }

    def _extra_checks(self):
        if self.min_particles > self.max_particles:
            raise ConfigError(f"amcl.min_particles must be <= amcl.max_particles, got {self.min_particles} > "
                              f"{self.max_particles}")


@dataclass(frozen=True)
class Config:
    """All parameters of an episode except the world's own sensor and motion."""

    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    init: InitConfig = field(default_factory=InitConfig)
    graph: GraphConfig = field(default_factory=GraphConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    scan: ScanConfig = field(default_factory=ScanConfig)
    amcl: AMCLConfig = field(default_factory=AMCLConfig)
    max_time: float = 300.0  # s of simulated time

    def __post_init__(self):
        _check("episode", "max_time", self.max_time, lo=0, lo_open=True)
