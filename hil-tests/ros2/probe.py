"""A ROS 2 node (rclpy, the PyPI Jazzy wheels) that checks what viwod publishes.

Run inside a network namespace with only loopback (hil-tests/tests/ros2.rs does):

    probe.py OUT.json --listen S --cmd-vel-s S [--linear V --angular W]

It subscribes /odom, /imu/data and /diagnostics for --listen seconds and records every
/odom message (with its arrival in system time, for the latency); then reads the graph
(topic types and the publishers' QoS); then publishes /cmd_vel at 10 Hz for --cmd-vel-s
seconds; then, as a late joiner, subscribes /map (transient local) and records the grid
it is given. Everything goes to OUT.json for the test to compare with the bus.
"""

import argparse
import json
import time

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from geometry_msgs.msg import Twist
from nav_msgs.msg import OccupancyGrid, Odometry
from sensor_msgs.msg import Imu

try:
    from diagnostic_msgs.msg import DiagnosticArray
except ImportError:  # the wheel is optional
    DiagnosticArray = None


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--listen", type=float, default=10.0)
    ap.add_argument("--wait-first", type=float, default=30.0)
    ap.add_argument("--cmd-vel-s", type=float, default=3.0)
    ap.add_argument("--linear", type=float, default=0.3)
    ap.add_argument("--angular", type=float, default=0.5)
    a = ap.parse_args()

    rclpy.init()
    node = Node("viwo_probe")
    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    odom, imu, diag = [], [0], [0]

    def on_odom(m):
        p, q = m.pose.pose.position, m.pose.pose.orientation
        odom.append([time.monotonic(), m.header.stamp.sec, m.header.stamp.nanosec,
                     m.header.frame_id, m.child_frame_id,
                     p.x, p.y, p.z, q.x, q.y, q.z, q.w, time.time_ns()])

    node.create_subscription(Odometry, "/odom", on_odom, reliable)
    node.create_subscription(Imu, "/imu/data", lambda m: imu.__setitem__(0, imu[0] + 1), reliable)
    if DiagnosticArray is not None:
        node.create_subscription(DiagnosticArray, "/diagnostics",
                                 lambda m: diag.__setitem__(0, diag[0] + 1), reliable)

    # Discovery and viwod's start (the filter waits for its standstill) take a while.
    t0 = time.monotonic()
    while not odom and time.monotonic() - t0 < a.wait_first:
        rclpy.spin_once(node, timeout_sec=0.05)
    first_after_s = time.monotonic() - t0
    t1 = time.monotonic()
    while odom and time.monotonic() - t1 < a.listen:
        rclpy.spin_once(node, timeout_sec=0.01)

    topics = {name: types for name, types in node.get_topic_names_and_types()}
    qos = {}
    for t in ["/odom", "/tf", "/tf_static", "/imu/data", "/map", "/diagnostics"]:
        infos = node.get_publishers_info_by_topic(t)
        qos[t] = [{
            "node": i.node_name,
            "type": i.topic_type,
            "reliability": i.qos_profile.reliability.name,
            "durability": i.qos_profile.durability.name,
        } for i in infos]

    pub = node.create_publisher(Twist, "/cmd_vel", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    # wait until viwod's subscription matched, then drive
    t2 = time.monotonic()
    while pub.get_subscription_count() == 0 and time.monotonic() - t2 < 10:
        rclpy.spin_once(node, timeout_sec=0.05)
    matched = pub.get_subscription_count()
    sent = []
    t3 = time.monotonic()
    next_t = t3
    while time.monotonic() - t3 < a.cmd_vel_s:
        now = time.monotonic()
        if now >= next_t:
            m = Twist()
            m.linear.x = a.linear
            m.angular.z = a.angular
            pub.publish(m)
            sent.append(now)
            next_t += 0.1  # 10 Hz, as teleop and Nav2's controller send
        rclpy.spin_once(node, timeout_sec=max(0.0, min(0.01, next_t - time.monotonic())))

    # A late joiner: /map was sent long before this subscription exists; only a
    # transient-local publisher still hands it over.
    grids = []

    def on_map(m):
        data = list(m.data)
        grids.append({
            "sec": m.header.stamp.sec, "nanosec": m.header.stamp.nanosec,
            "frame_id": m.header.frame_id, "width": m.info.width, "height": m.info.height,
            "resolution": m.info.resolution,
            "origin": [m.info.origin.position.x, m.info.origin.position.y],
            "free": sum(1 for v in data if v == 0),
            "occupied": sum(1 for v in data if v == 100),
            "unknown": sum(1 for v in data if v == -1),
        })

    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    late_sub = node.create_subscription(OccupancyGrid, "/map", on_map, latched)
    t4 = time.monotonic()
    while not grids and time.monotonic() - t4 < 10:
        rclpy.spin_once(node, timeout_sec=0.05)
    map_after_s = time.monotonic() - t4
    node.destroy_subscription(late_sub)
    with open(a.out, "w") as f:
        json.dump({
            "first_odom_after_s": first_after_s,
            "odom": odom,
            "imu": imu[0],
            "diagnostics": diag[0] if DiagnosticArray is not None else None,
            "topics": topics,
            "qos": qos,
            "cmd_vel_matched": matched,
            "cmd_vel_sent": sent,
            "late_map": grids,
            "late_map_after_s": map_after_s,
            "monotonic_at_end": time.monotonic(),
        }, f)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
