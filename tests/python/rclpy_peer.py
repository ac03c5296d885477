"""A real ROS 2 peer (rclpy on Fast DDS) for the node-suite tests.

Publishes sensor_msgs/Image frames (rgb8, a known pattern, header stamp sec = 1, 2, ...) on
/camera/image_raw, and prints one JSON line per message it receives on /camera/enhanced and
/nerf/render, with every field (the pixel data as its CRC-32), until it has `--want` of each
or `--timeout` seconds pass. Only run it inside the tests' private network namespace.
"""

import argparse
import json
import sys
import time
import zlib

import rclpy
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image


def frame(k: int, width: int, height: int) -> Image:
    msg = Image()
    msg.header.stamp.sec = k
    msg.header.stamp.nanosec = 500
    msg.header.frame_id = "camera_optical_frame"
    msg.width, msg.height = width, height
    msg.encoding = "rgb8"
    msg.is_bigendian = 0
    msg.step = width * 3
    msg.data = bytes(
        v for i in range(width * height) for v in (20 + i % 30, 90 + i % 50, 110 + i % 40)
    )
    return msg


def fields(topic: str, msg: Image) -> dict:
    return {
        "topic": topic,
        "sec": msg.header.stamp.sec,
        "nanosec": msg.header.stamp.nanosec,
        "frame_id": msg.header.frame_id,
        "width": msg.width,
        "height": msg.height,
        "encoding": msg.encoding,
        "is_bigendian": msg.is_bigendian,
        "step": msg.step,
        "len": len(msg.data),
        "crc32": zlib.crc32(bytes(msg.data)),
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--want", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=60)
    ap.add_argument("--size", default="64x48")
    args = ap.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    rclpy.init()
    node = rclpy.create_node("rclpy_peer")
    got = {"/camera/enhanced": 0, "/nerf/render": 0}

    def on(topic):
        def cb(msg):
            got[topic] += 1
            print(json.dumps(fields(topic, msg)), flush=True)

        return cb

    pub = node.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
    for topic in got:
        node.create_subscription(Image, topic, on(topic), qos_profile_sensor_data)
    start = time.monotonic()
    k = 0
    next_pub = start
    while min(got.values()) < args.want and time.monotonic() - start < args.timeout:
        if time.monotonic() >= next_pub:
            k += 1
            pub.publish(frame(k, width, height))
            next_pub += 0.2
        rclpy.spin_once(node, timeout_sec=0.05)
    print(json.dumps({"published": k, "got": got}), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0 if min(got.values()) >= args.want else 1


if __name__ == "__main__":
    sys.exit(main())
