"""ROS 2 bags without a ROS install (the ``rosbags`` library, extra ``m3p[ros]``).

``read_cycles`` turns a bag's odometry, detections and laser scans into the agent's cycles; ``McapWriter``
writes one ``.mcap`` file (opened by Foxglove and ``ros2 bag play``). Message definitions are
taken from the bag where it stores them (MCAP, and sqlite3 bags from Iron on); Humble's
definitions, vision_msgs included, are the fallback.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import M3PError, ScanError
from . import DETECTIONS, LASER_SCAN, ODOMETRY, CycleBuilder, detections_of, laser_scan_of, odometry_of

# vision_msgs as Humble (4.x) defines them: rosbags' own stores do not carry the package
VISION_MSGS = {
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": "vision_msgs/ObjectHypothesis hypothesis\n"
                                                "geometry_msgs/PoseWithCovariance pose\n",
    "vision_msgs/msg/BoundingBox3D": "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size\n",
    "vision_msgs/msg/Detection3D": "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
                                   "vision_msgs/BoundingBox3D bbox\nstring id\n",
    "vision_msgs/msg/Detection3DArray": "std_msgs/Header header\nvision_msgs/Detection3D[] detections\n",
}


class BagError(M3PError):
    """A bag that cannot be replayed: the message names the bag, the topic and the problem."""


def _rosbags():
    try:
        import rosbags  # noqa: F401
    except ImportError:
        raise BagError("ROS 2 bags need the rosbags library: pip install 'm3p[ros]'") from None


def typestore():
    """Humble's message types plus vision_msgs."""
    _rosbags()
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    for name, text in VISION_MSGS.items():
        types.update(get_types_from_msg(text, name))
    ts.register(types)
    return ts


def maker(ts):
    """``make(typename, **fields)`` over a typestore's message classes."""
    return lambda name, **kw: ts.types[name](**kw)


@dataclass
class BagContents:
    cycles: list
    skipped: dict = field(default_factory=dict)  # what was skipped and counted: reason -> count
    ground_truth: list = field(default_factory=list)  # (t, x, y, theta) where the bag has /ground_truth


def read_cycles(bag: Path, odom_topic: str = "/odom", detections_topic: str = "/landmarks",
                truth_topic: str = "/ground_truth", scan_topic: str | None = None) -> BagContents:
    """The bag's scans in time order, each with the odometry since the previous scan (twists
    averaged over the interval, weighted by how long each held). With ``scan_topic`` (a laser's
    sensor_msgs/LaserScan) the laser's scans are the cycles, each with the latest detections
    since the previous one; either observation topic may then be missing, not both."""
    _rosbags()
    from rosbags.highlevel import AnyReader

    bag = Path(bag)
    if not bag.exists():
        raise BagError(f"{bag}: no such bag")
    try:
        with AnyReader([bag], default_typestore=typestore()) as reader:
            conns = {c.topic: c for c in reader.connections}
            wanted = [(odom_topic, ODOMETRY, True), (detections_topic, DETECTIONS, scan_topic is None)]
            if scan_topic is not None:
                wanted.append((scan_topic, LASER_SCAN, detections_topic not in conns))
            use = [conns[odom_topic]] if odom_topic in conns else []
            for topic, want, required in wanted:
                if topic not in conns:
                    if required:
                        raise BagError(f"{bag}: no topic {topic} (topics: {', '.join(sorted(conns)) or 'none'})")
                    continue
                if conns[topic].msgtype != want:
                    raise BagError(f"{bag}: topic {topic} has type {conns[topic].msgtype}, expected {want}")
                if topic != odom_topic:
                    use.append(conns[topic])
            if truth_topic in conns and conns[truth_topic].msgtype == ODOMETRY:
                use.append(conns[truth_topic])
            msgs = []
            for con, _, raw in reader.messages(connections=use):
                msgs.append((con.topic, reader.deserialize(raw, con.msgtype)))
    except BagError:
        raise
    except Exception as e:  # a corrupt or foreign file: one line, never a traceback
        raise BagError(f"{bag}: cannot read as a ROS 2 bag ({type(e).__name__}: {str(e)[:120]})") from None
    laser = scan_topic if scan_topic in conns else None
    return _cycles(bag, msgs, odom_topic, detections_topic, laser)


def _cycles(bag, msgs, odom_topic, det_topic, scan_topic) -> BagContents:
    odo, dets, lasers, truth, skipped = [], [], [], [], {}
    for topic, m in msgs:
        if topic == odom_topic:
            odo.append(odometry_of(m))
        elif topic == det_topic:
            t, found, n_bad = detections_of(m)
            dets.append((t, found))
            if n_bad:
                key = "detections without an integer class id"
                skipped[key] = skipped.get(key, 0) + n_bad
        elif topic == scan_topic:
            try:
                lasers.append(laser_scan_of(m))
            except ScanError as e:
                raise BagError(f"{bag}: {scan_topic} message {len(lasers)}: {e}") from None
        else:
            t, _, _ = odometry_of(m)
            p, q = m.pose.pose.position, m.pose.pose.orientation
            truth.append((t, float(p.x), float(p.y), 2.0 * math.atan2(float(q.z), float(q.w))))
    clock = [(t, d, None) for t, d in dets] if scan_topic is None else _with_detections(lasers, dets, skipped)
    for name, seq in ((odom_topic, odo), (scan_topic or det_topic, clock)):
        if not seq:
            raise BagError(f"{bag}: topic {name} has no messages")
        stamps = [s[0] for s in seq]
        back = next((i for i in range(1, len(stamps)) if stamps[i] < stamps[i - 1]), None)
        if back is not None:
            raise BagError(f"{bag}: {name} stamps go backwards at message {back} "
                           f"({stamps[back - 1]:.3f} s, then {stamps[back]:.3f} s)")
    cycles = CycleBuilder()
    for t, v, w in odo:
        cycles.odometry(t, v, w)
    out = []
    for t, found, laser in clock:
        c = cycles.scan(t, found, laser)
        if c is not None:
            out.append(c)
    for reason, n in cycles.skipped.items():
        skipped[reason] = skipped.get(reason, 0) + n
    return BagContents(out, skipped, truth)


def _with_detections(lasers, dets, skipped):
    """The laser's scans (t, LaserScan) as cycles (t, detections, scan): each with the latest
    detections stamped after the previous scan and not after it (older ones counted, unused)."""
    stamps = np.array([t for t, _ in dets])
    out, prev = [], -np.inf
    for t, laser in lasers:
        k = np.flatnonzero((stamps > prev) & (stamps <= t)) if len(dets) else np.zeros(0, dtype=int)
        if len(k) > 1:
            skipped["detection messages followed by another before the next laser scan"] = (
                skipped.get("detection messages followed by another before the next laser scan", 0) + len(k) - 1)
        out.append((t, dets[k[-1]][1] if len(k) else [], laser))
        prev = max(prev, t)
    return out


class McapWriter:
    """Write messages to one ``.mcap`` file (through a rosbag2 folder, whose file is moved to
    ``path`` on close)."""

    def __init__(self, path: Path):
        _rosbags()
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.path = Path(path)
        self.ts = typestore()
        self.make = maker(self.ts)
        self._tmp = Path(tempfile.mkdtemp(prefix="m3p-bag-", dir=self.path.parent))
        self._w = Writer(self._tmp / "bag", version=9, storage_plugin=StoragePlugin.MCAP)
        self._w.open()
        self._conns = {}

    def write(self, topic: str, typename: str, t: float, msg):
        """Write ``msg`` of ``typename`` on ``topic`` at time ``t`` (the connection made on first use)."""
        if topic not in self._conns:
            self._conns[topic] = self._w.add_connection(topic, typename, typestore=self.ts)
        self._w.write(self._conns[topic], int(round(t * 1e9)), self.ts.serialize_cdr(msg, typename))

    def close(self):
        """Finish the MCAP file."""
        self._w.close()
        files = list((self._tmp / "bag").glob("*.mcap"))
        shutil.move(str(files[0]), self.path)
        shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if exc[0] is None:
            self.close()
        else:
            self._w.close()
            shutil.rmtree(self._tmp, ignore_errors=True)
