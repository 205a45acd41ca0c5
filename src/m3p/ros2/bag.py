"""ROS 2 bags without a ROS install (the ``rosbags`` library, extra ``m3p[ros]``).

``read_cycles`` turns a bag's odometry and detections into the agent's cycles; ``McapWriter``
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

from ..errors import M3PError
from . import DETECTIONS, ODOMETRY, CycleBuilder, detections_of, odometry_of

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
                truth_topic: str = "/ground_truth") -> BagContents:
    """The bag's scans in time order, each with the odometry since the previous scan (twists
    averaged over the interval, weighted by how long each held)."""
    _rosbags()
    from rosbags.highlevel import AnyReader

    bag = Path(bag)
    if not bag.exists():
        raise BagError(f"{bag}: no such bag")
    try:
        with AnyReader([bag], default_typestore=typestore()) as reader:
            conns = {c.topic: c for c in reader.connections}
            for topic, want in ((odom_topic, ODOMETRY), (detections_topic, DETECTIONS)):
                if topic not in conns:
                    raise BagError(f"{bag}: no topic {topic} (topics: {', '.join(sorted(conns)) or 'none'})")
                if conns[topic].msgtype != want:
                    raise BagError(f"{bag}: topic {topic} has type {conns[topic].msgtype}, expected {want}")
            use = [conns[odom_topic], conns[detections_topic]]
            has_truth = truth_topic in conns and conns[truth_topic].msgtype == ODOMETRY
            if has_truth:
                use.append(conns[truth_topic])
            msgs = []
            for con, _, raw in reader.messages(connections=use):
                msgs.append((con.topic, reader.deserialize(raw, con.msgtype)))
    except BagError:
        raise
    except Exception as e:  # a corrupt or foreign file: one line, never a traceback
        raise BagError(f"{bag}: cannot read as a ROS 2 bag ({type(e).__name__}: {str(e)[:120]})") from None
    return _cycles(bag, msgs, odom_topic, detections_topic, truth_topic)


def _cycles(bag, msgs, odom_topic, det_topic, truth_topic) -> BagContents:
    odo, scans, truth, skipped = [], [], [], {}
    for topic, m in msgs:
        if topic == odom_topic:
            odo.append(odometry_of(m))
        elif topic == det_topic:
            t, dets, n_bad = detections_of(m)
            scans.append((t, dets))
            if n_bad:
                key = "detections without an integer class id"
                skipped[key] = skipped.get(key, 0) + n_bad
        else:
            t, _, _ = odometry_of(m)
            p, q = m.pose.pose.position, m.pose.pose.orientation
            truth.append((t, float(p.x), float(p.y), 2.0 * math.atan2(float(q.z), float(q.w))))
    for name, seq in ((odom_topic, odo), (det_topic, scans)):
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
    for t, dets in scans:
        c = cycles.scan(t, dets)
        if c is not None:
            out.append(c)
    for reason, n in cycles.skipped.items():
        skipped[reason] = skipped.get(reason, 0) + n
    return BagContents(out, skipped, truth)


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
