"""A real ROS 2 peer (rclpy on Fast DDS) watching /diagnostics for the node-suite tests.

Publishes good sensor_msgs/Image frames on /camera/image_raw at 5 Hz. Once enhance_node has
reported OK with frames coming in, it publishes one frame whose data is too short, and goes on
with good ones. Prints every DiagnosticStatus it receives as a JSON line (with the array's stamp
and a "bad_sent" flag) until it has seen:
- a status of every node named in --names;
- enhance_node WARN after the bad frame, and OK again after that;
- keyframe_node WARN about images waiting for camera_info (none is published);
- nerf_node with a training_steps_per_s value;
or --timeout seconds pass (exit 1). Only run it inside the tests' private network namespace.
"""

import argparse
import json
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

from peer_frames import frame_pixels


def frame(k: int, good: bool) -> Image:
    msg = Image()
    msg.header.stamp.sec = k
    msg.header.frame_id = "camera_optical_frame"
    msg.width, msg.height = 64, 48
    msg.encoding = "rgb8"
    msg.step = 64 * 3
    pixels = frame_pixels(64, 48)
    msg.data = pixels if good else pixels[:100]
    return msg


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--names", default="enhance_node,keyframe_node,nerf_node")
    ap.add_argument("--timeout", type=float, default=60)
    args = ap.parse_args()
    names = args.names.split(",")
    rclpy.init()
    node = rclpy.create_node("rclpy_diagnostics")
    state = {"bad_sent": False, "enhance_warned": False, "enhance_ok_again": False, "keyframe_waiting": False,
             "nerf_training": False, "seen": set()}

    def on_diagnostics(msg):
        for s in msg.status:
            values = {kv.key: kv.value for kv in s.values}
            line = {"stamp": msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, "name": s.name,
                    "level": int.from_bytes(s.level, "little") if isinstance(s.level, bytes) else int(s.level),
                    "message": s.message, "hardware_id": s.hardware_id, "values": values,
                    "bad_sent": state["bad_sent"]}
            print(json.dumps(line), flush=True)
            state["seen"].add(s.name)
            level = line["level"]
            if s.name == "enhance_node":
                if level == 0 and state["enhance_warned"]:
                    state["enhance_ok_again"] = True
                if level == 1 and state["bad_sent"] and "rejected" in s.message:
                    state["enhance_warned"] = True
                if level == 0 and float(values.get("rate_in_hz", 0)) > 0 and not state["bad_sent"]:
                    pub.publish(frame(0, good=False))
                    state["bad_sent"] = True
            if s.name == "keyframe_node" and level == 1 and "waiting for camera_info" in s.message:
                state["keyframe_waiting"] = True
            if s.name == "nerf_node" and float(values.get("training_steps_per_s", 0)) > 0:
                state["nerf_training"] = True

    pub = node.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)

    def done():
        return (all(n in state["seen"] for n in names) and state["enhance_ok_again"] and state["keyframe_waiting"]
                and state["nerf_training"])

    start = time.monotonic()
    k, next_pub = 0, start
    while not done() and time.monotonic() - start < args.timeout:
        if time.monotonic() >= next_pub:
            k += 1
            pub.publish(frame(k, good=True))
            next_pub += 0.2
        rclpy.spin_once(node, timeout_sec=0.05)
    summary = {key: (sorted(v) if isinstance(v, set) else v) for key, v in state.items()}
    print(json.dumps({"summary": summary}), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0 if done() else 1


if __name__ == "__main__":
    sys.exit(main())
