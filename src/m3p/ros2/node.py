"""A thin ROS 2 node for machines with ROS 2 (rclpy is not on PyPI, so this file is untested
here): ``python -m m3p.ros2.node --world W``.

Subscribes to ``/odom`` (nav_msgs/msg/Odometry) and ``/landmarks`` (vision_msgs/msg/Detection3DArray),
and ``/scan`` (sensor_msgs/msg/LaserScan) where the world has a lidar: then each laser scan is a
cycle, with the latest detections since the one before; publishes ``/cmd_vel``
(geometry_msgs/msg/Twist) and ``/m3p/pose`` (geometry_msgs/msg/PoseWithCovarianceStamped) at each
cycle. Every conversion and the cycle logic are m3p.ros2's, tested without ROS; this file only wires them to rclpy.
"""

from __future__ import annotations

import argparse

import rclpy
from geometry_msgs import msg as geometry_msgs
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import LaserScan
from vision_msgs.msg import Detection3DArray

from m3p.agent import LocalizationAgent
from m3p.ros2 import CycleBuilder, detections_of, laser_scan_of, odometry_of, pose_msg, twist_msg
from m3p.world import load_world


def _make(name, **fields):
    pkg, _, typ = name.split("/")
    module = {"geometry_msgs": geometry_msgs}.get(pkg) or __import__(f"{pkg}.msg", fromlist=[typ])
    return getattr(module, typ)(**fields)


class M3PNode(Node):
    def __init__(self, world, planner: str, seed: int):
        super().__init__("m3p")
        self.agent = LocalizationAgent(world, planner=planner, seed=seed)
        self.cycles = CycleBuilder()
        self.cmd = self.create_publisher(geometry_msgs.Twist, "/cmd_vel", 10)
        self.pose = self.create_publisher(geometry_msgs.PoseWithCovarianceStamped, "/m3p/pose", 10)
        self.create_subscription(Odometry, "/odom", lambda m: self.cycles.odometry(*odometry_of(m)), 50)
        self.latest = []  # a lidar world's detections since the last laser scan
        if world.lidar is None:
            self.create_subscription(Detection3DArray, "/landmarks", self._markers, 10)
        else:
            self.create_subscription(Detection3DArray, "/landmarks", self._keep, 10)
            self.create_subscription(LaserScan, "/scan", self._laser, 10)

    def _markers(self, msg):
        t, dets, _ = detections_of(msg)
        self._cycle(self.cycles.scan(t, dets))

    def _keep(self, msg):
        self.latest = detections_of(msg)[1]

    def _laser(self, msg):
        t, scan = laser_scan_of(msg)
        self._cycle(self.cycles.scan(t, self.latest, scan))
        self.latest = []

    def _cycle(self, c):
        if c is None:
            return
        cmd = self.agent.step(c.detections, c.odometry, scan=c.laser)
        self.cmd.publish(twist_msg(_make, cmd.v, cmd.omega))
        if self.agent.estimate is not None:
            self.pose.publish(pose_msg(_make, c.t, self.agent.estimate))


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m m3p.ros2.node")
    p.add_argument("--world", required=True)
    p.add_argument("--planner", default="m3p")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    rclpy.init()
    node = M3PNode(load_world(a.world), a.planner, a.seed)
    try:
        rclpy.spin(node)
    finally:
        node.destroy_node()
        rclpy.shutdown()


if __name__ == "__main__":
    main()
