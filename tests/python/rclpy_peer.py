"""A real ROS 2 peer (rclpy on Fast DDS) for the node-suite tests.

Publishes sensor_msgs/Image frames (rgb8, a known pattern, header stamp sec = 1, 2, ...) on
/camera/image_raw, and prints one JSON line per message it receives on /camera/enhanced and
/nerf/render, with every field (the pixel data as its CRC-32), until it has `--want` of each
or `--timeout` seconds pass. Also prints each /nerf/camera_info (size, K, stamp) and
/nerf/points (fields, size, whether every point decodes to finite coordinates). Only run it inside the tests' private network namespace.
"""

import argparse
import json
import sys
import time

import numpy as np
import rclpy
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

from peer_frames import frame_pixels, image_fields


def frame(k: int, width: int, height: int) -> Image:
    msg = Image()
    msg.header.stamp.sec = k
    msg.header.stamp.nanosec = 500
    msg.header.frame_id = "camera_optical_frame"
    msg.width, msg.height = width, height
    msg.encoding = "rgb8"
    msg.is_bigendian = 0
    msg.step = width * 3
    msg.data = frame_pixels(width, height)
    return msg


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
            print(json.dumps(image_fields(msg, topic=topic)), flush=True)

        return cb

    def on_info(msg):
        print(json.dumps({"topic": "/nerf/camera_info", "sec": msg.header.stamp.sec, "width": msg.width,
                          "height": msg.height, "k": list(msg.k), "frame_id": msg.header.frame_id}), flush=True)

    def on_points(msg):
        fields = [[f.name, f.offset, f.datatype, f.count] for f in msg.fields]
        dtype = np.dtype({"names": [f.name for f in msg.fields], "formats": ["<f4"] * len(msg.fields),
                          "offsets": [f.offset for f in msg.fields], "itemsize": msg.point_step})
        points = np.frombuffer(bytes(msg.data), dtype=dtype, count=msg.width * msg.height)
        finite = bool(all(np.isfinite(points[c]).all() for c in ("x", "y", "z")))
        print(json.dumps({"topic": "/nerf/points", "n": int(msg.width * msg.height), "fields": fields,
                          "point_step": msg.point_step, "frame_id": msg.header.frame_id, "finite": finite}),
              flush=True)

    node.create_subscription(CameraInfo, "/nerf/camera_info", on_info, qos_profile_sensor_data)
    node.create_subscription(PointCloud2, "/nerf/points", on_points, qos_profile_sensor_data)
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
