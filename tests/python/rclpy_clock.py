"""A real ROS 2 peer (rclpy on Fast DDS) publishing simulated time on /clock
(rosgraph_msgs/Clock, 20 Hz), for the node-suite tests of use_sim_time. The clock starts at
1000 s and advances 0.1 s per message; after --jump-after seconds it starts over at 10 s (a bag
played again). Prints every /diagnostics status as a JSON line with its stamp and whether the
jump has happened, for --duration seconds. Only run it inside the tests' private network
namespace."""

import argparse
import json
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rosgraph_msgs.msg import Clock


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--jump-after", type=float, default=6)
    ap.add_argument("--duration", type=float, default=12)
    args = ap.parse_args()
    rclpy.init()
    node = rclpy.create_node("rclpy_clock")
    state = {"jumped": False}

    def on_diagnostics(msg):
        for s in msg.status:
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            print(json.dumps({"name": s.name, "stamp": stamp, "jumped": state["jumped"]}), flush=True)

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
    pub = node.create_publisher(Clock, "/clock", 10)
    start = time.monotonic()
    sim, next_pub = 1000.0, start
    while time.monotonic() - start < args.duration:
        if time.monotonic() >= next_pub:
            if not state["jumped"] and time.monotonic() - start >= args.jump_after:
                state["jumped"], sim = True, 10.0
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = int(sim), int(round((sim % 1) * 1e9)) % 1_000_000_000
            pub.publish(msg)
            sim += 0.1
            next_pub += 0.05
        rclpy.spin_once(node, timeout_sec=0.01)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
