"""ROS 2 messages <-> m3p: the one place that knows their fields (REP-103/105 frames).

Read (duck-typed: rosbags' messages and rclpy's have the same fields):
- ``nav_msgs/msg/Odometry``: header stamp, ``twist.twist.linear.x`` (v) and ``angular.z`` (omega);
- ``vision_msgs/msg/Detection3DArray``: per detection, each result's class id (Humble and later:
  ``hypothesis.class_id``; earlier: ``id``) is the landmark id as a string, and
  ``pose.pose.position`` (x forward, y left, in the robot frame) the marker;
- ``sensor_msgs/msg/LaserScan``: ``ranges`` with ``angle_min``, ``angle_increment``,
  ``range_min``, ``range_max`` (the scanner at the robot's centre, its x axis the robot's).
Written (``make(typename, **fields)`` builds a message of the caller's library):
``/m3p/pose`` PoseWithCovarianceStamped, ``/m3p/modes`` PoseArray, ``/m3p/cmd_vel`` Twist,
``/ground_truth`` Odometry, ``/odom`` Odometry, ``/landmarks`` Detection3DArray and ``/scan``
LaserScan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..agent import Detection
from ..errors import ScanError
from ..models.lidar import LaserScan

ODOMETRY = "nav_msgs/msg/Odometry"
DETECTIONS = "vision_msgs/msg/Detection3DArray"
POSE = "geometry_msgs/msg/PoseWithCovarianceStamped"
POSES = "geometry_msgs/msg/PoseArray"
TWIST = "geometry_msgs/msg/Twist"
LASER_SCAN = "sensor_msgs/msg/LaserScan"


def stamp_seconds(header) -> float:
    """A ROS header's stamp in seconds."""
    return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)


def odometry_of(msg):
    """(stamp s, v m/s, omega rad/s) of an Odometry message."""
    tw = msg.twist.twist
    return stamp_seconds(msg.header), float(tw.linear.x), float(tw.angular.z)


def detections_of(msg):
    """(stamp s, [Detection], skipped): each detection's first result; a class id that is not
    an integer is skipped and counted."""
    out, skipped = [], 0
    for d in msg.detections:
        if not len(d.results):
            skipped += 1
            continue
        r = d.results[0]
        cid = r.hypothesis.class_id if hasattr(r, "hypothesis") else r.id
        try:
            lid = int(str(cid).strip())
        except ValueError:
            skipped += 1
            continue
        p = r.pose.pose.position
        x, y = float(p.x), float(p.y)
        if not (math.isfinite(x) and math.isfinite(y)) or lid < 0:
            skipped += 1
            continue
        out.append(Detection(lid, math.hypot(x, y), math.atan2(y, x)))
    return stamp_seconds(msg.header), out, skipped


def laser_scan_of(msg):
    """(stamp s, LaserScan) of a LaserScan message; ScanError where its fields are malformed."""
    try:
        ranges = np.asarray(msg.ranges, dtype=float)
    except (TypeError, ValueError):
        raise ScanError("ranges must be numbers") from None
    return stamp_seconds(msg.header), LaserScan(ranges, float(msg.angle_min), float(msg.angle_increment),
                                                float(msg.range_min), float(msg.range_max))


# ---------------------------------------------------------------- cycles
MAX_GAP = 1.0  # s: a longer gap between scans is replayed as this long (and counted)


@dataclass
class Cycle:
    """One agent cycle: the scan's stamp, its detections, the odometry since the last scan, and
    the laser's scan where there is one."""

    t: float
    detections: list
    odometry: tuple | None  # (v, omega, dt); None for the first scan
    laser: LaserScan | None = None


@dataclass
class CycleBuilder:
    """Odometry and scans (each in stamp order) -> the agent's cycles: each scan with the mean
    twist since the previous scan, an odometry message's twist being the one held since the
    previous message (after the last one, it holds on). Used by the bag reader and the node."""

    skipped: dict = field(default_factory=dict)
    _t: list = field(default_factory=list)
    _u: list = field(default_factory=list)
    _prev: float | None = None

    def odometry(self, t: float, v: float, omega: float):
        """Add an odometry message's twist at stamp ``t`` (held since the previous message)."""
        self._t.append(float(t))
        self._u.append((float(v), float(omega)))

    def scan(self, t: float, detections, laser: LaserScan | None = None) -> Cycle | None:
        """The cycle this scan (the detections, and the laser's scan where there is one) ends,
        or None (counted in ``skipped``) for a repeated stamp."""
        if self._prev is not None and t <= self._prev:
            self._count("scans with a repeated or older stamp")
            return None
        odometry = None
        if self._prev is not None:
            if t - self._prev > MAX_GAP:
                self._count("gaps longer than 1 s between scans (replayed as 1 s)")
            v, w = self._twist_over(self._prev, t) if self._t else (0.0, 0.0)
            odometry = (v, w, min(t - self._prev, MAX_GAP))
        self._prev = t
        drop = max(0, int(np.searchsorted(self._t, t, side="left")) - 1)  # older twists are spent
        del self._t[:drop], self._u[:drop]
        return Cycle(t, list(detections), odometry, laser)

    def _count(self, reason):
        self.skipped[reason] = self.skipped.get(reason, 0) + 1

    def _twist_over(self, a, b):
        ot, ou = np.asarray(self._t), np.asarray(self._u)
        edges = np.concatenate([[-np.inf], ot, [np.inf]])
        j = np.arange(np.searchsorted(ot, a, side="left"), np.searchsorted(ot, b, side="left") + 1)
        span = np.minimum(b, edges[j + 1]) - np.maximum(a, edges[j])
        k = np.minimum(j, len(ot) - 1)
        return tuple(float(x) for x in (span[:, None] * ou[k]).sum(axis=0) / span.sum())


# ---------------------------------------------------------------- building messages
def _stamp(make, t: float):
    ns = int(round(t * 1e9))
    return make("builtin_interfaces/msg/Time", sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header(make, t: float, frame: str):
    """A std_msgs/Header at time ``t`` in ``frame`` (``make``: the bag's message factory)."""
    return make("std_msgs/msg/Header", stamp=_stamp(make, t), frame_id=frame)


def _pose(make, x, y, theta, z=0.0):
    return make("geometry_msgs/msg/Pose", position=make("geometry_msgs/msg/Point", x=float(x), y=float(y), z=float(z)),
                orientation=make("geometry_msgs/msg/Quaternion", x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2)))


def _cov6(cov3):
    """A (3, 3) covariance of (x, y, theta) in ROS's row-major 6x6 (x, y, z, roll, pitch, yaw)."""
    c = np.zeros((6, 6))
    k = [0, 1, 5]
    c[np.ix_(k, k)] = cov3
    return c.ravel()


def pose_msg(make, t, est, frame="map"):
    """PoseWithCovarianceStamped of an Estimate (the heaviest mode)."""
    pwc = make("geometry_msgs/msg/PoseWithCovariance", pose=_pose(make, est.x, est.y, est.theta), covariance=_cov6(est.cov))
    return make(POSE, header=header(make, t, frame), pose=pwc)


def modes_msg(make, t, estimates, frame="map"):
    """A geometry_msgs/PoseArray of the modes' means."""
    return make(POSES, header=header(make, t, frame), poses=[_pose(make, e.x, e.y, e.theta) for e in estimates])


def twist_msg(make, v, omega):
    """A geometry_msgs/Twist of a command."""
    vec = lambda x=0.0, z=0.0: make("geometry_msgs/msg/Vector3", x=float(x), y=0.0, z=float(z))  # noqa: E731
    return make(TWIST, linear=vec(x=v), angular=vec(z=omega))


def odometry_msg(make, t, pose, v, omega, frame="odom", child="base_link", cov=None):
    """A nav_msgs/Odometry of a pose and twist (with the pose's covariance where given)."""
    c = _cov6(np.zeros((3, 3)) if cov is None else cov)
    return make(ODOMETRY, header=header(make, t, frame), child_frame_id=child,
                pose=make("geometry_msgs/msg/PoseWithCovariance", pose=_pose(make, *pose), covariance=c),
                twist=make("geometry_msgs/msg/TwistWithCovariance", twist=twist_msg(make, v, omega),
                           covariance=np.zeros(36)))


def detections_msg(make, t, ids, z, frame="base_link"):
    """Detection3DArray of one scan: ids (D,), z (D, 2) range and bearing."""
    dets = []
    zero = make("geometry_msgs/msg/Vector3", x=0.0, y=0.0, z=0.0)
    for lid, (r, b) in zip(ids, z):
        pose = _pose(make, r * math.cos(b), r * math.sin(b), 0.0)
        res = make("vision_msgs/msg/ObjectHypothesisWithPose",
                   hypothesis=make("vision_msgs/msg/ObjectHypothesis", class_id=str(int(lid)), score=1.0),
                   pose=make("geometry_msgs/msg/PoseWithCovariance", pose=pose, covariance=np.zeros(36)))
        dets.append(make("vision_msgs/msg/Detection3D", header=header(make, t, frame), results=[res],
                         bbox=make("vision_msgs/msg/BoundingBox3D", center=_pose(make, 0, 0, 0), size=zero), id=""))
    return make(DETECTIONS, header=header(make, t, frame), detections=dets)


def laser_scan_msg(make, t, scan: LaserScan, frame="base_link"):
    """sensor_msgs/LaserScan of a scan (its fields float32, as the message holds them)."""
    n = len(scan)
    r = np.asarray(scan.ranges, dtype=np.float32)
    return make(LASER_SCAN, header=header(make, t, frame), angle_min=scan.angle_min,
                angle_max=scan.angle_min + max(n - 1, 0) * scan.angle_increment, angle_increment=scan.angle_increment,
                time_increment=0.0, scan_time=0.0, range_min=scan.range_min, range_max=scan.range_max, ranges=r,
                intensities=np.zeros(0, dtype=np.float32))
