"""A real ROS 2 peer (rclpy on Fast DDS) using the parameter services of our nodes, as
`ros2 param` does, for the node-suite tests. Only run it inside the tests' private network
namespace.

For each node in --nodes: lists its parameters, describes and gets them all, and for every
live parameter with a range sets the range's upper end (must be accepted) and just above it
(must be refused), putting the value back after. Then it tries an unknown name, a value of the
wrong type and a read-only parameter (all must be refused), and checks that live changes take
effect: nerf_node's renders switch on and change size with render_rate_hz and render_scale,
enhance_node's output changes with gamma; and that /parameter_events reports the changes.
Prints one JSON line per finding; the last one is {"done": true} when everything worked.
"""

import argparse
import json
import sys
import time
import zlib

import rclpy
from rcl_interfaces.msg import ParameterEvent, ParameterType
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

from peer_frames import frame_pixels

node = None


def out(**fields):
    print(json.dumps(fields), flush=True)


def call(future, what, timeout=10.0):
    rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
    if not future.done() or future.result() is None:
        raise RuntimeError(f"{what}: no answer within {timeout} s")
    return future.result()


def set_one(client, name, value):
    result = call(client.set_parameters([Parameter(name, value=value)]), f"set {name}").results[0]
    return result.successful, result.reason


def check_node(name):
    client = AsyncParameterClient(node, name)
    if not client.wait_for_services(timeout_sec=20):
        raise RuntimeError(f"{name}: parameter services not found")
    names = list(call(client.list_parameters(), "list").result.names)
    values = call(client.get_parameters(names), "get").values
    current = {n: parameter_value_to_python(v) for n, v in zip(names, values)}
    descriptors = call(client.describe_parameters(names), "describe").descriptors
    types = call(client.get_parameter_types(names), "types").types
    described = []
    for d, t in zip(descriptors, types):
        assert d.type == t != ParameterType.PARAMETER_NOT_SET, (d.name, d.type, t)
        described.append({"name": d.name, "type": d.type, "read_only": d.read_only,
                          "description": d.description,
                          "float_range": [[r.from_value, r.to_value] for r in d.floating_point_range],
                          "int_range": [[r.from_value, r.to_value] for r in d.integer_range]})
    out(node=name, names=names, values=current, descriptors=described)
    # every range the node describes is the one its check applies
    for d in descriptors:
        if d.read_only:
            continue
        for r, step, cast in [(r, 1e-3 * max(1.0, abs(r.to_value)), float) for r in d.floating_point_range] + \
                             [(r, 1, int) for r in d.integer_range]:
            ok_top, reason_top = set_one(client, d.name, cast(r.to_value))
            ok_over, reason_over = set_one(client, d.name, cast(r.to_value + step))
            back, _ = set_one(client, d.name, current[d.name])
            out(node=name, range_check=d.name, top=[ok_top, reason_top], over=[ok_over, reason_over], restored=back)
    return client, current


def main() -> int:
    global node
    ap = argparse.ArgumentParser()
    ap.add_argument("--timeout", type=float, default=90)
    args = ap.parse_args()
    rclpy.init()
    node = rclpy.create_node("rclpy_params")
    events = []
    node.create_subscription(ParameterEvent, "/parameter_events", events.append, 10)
    renders, enhanced = [], []
    node.create_subscription(Image, "/nerf/render", renders.append, qos_profile_sensor_data)
    node.create_subscription(Image, "/camera/enhanced", enhanced.append, qos_profile_sensor_data)
    pub = node.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
    deadline = time.monotonic() + args.timeout

    def spin_for(seconds, until=lambda: False):
        end = min(time.monotonic() + seconds, deadline)
        k = 0
        while time.monotonic() < end and not until():
            k += 1
            msg = Image()
            msg.header.stamp.sec = k
            msg.header.frame_id = "camera_optical_frame"
            msg.width, msg.height, msg.encoding, msg.step = 64, 48, "rgb8", 64 * 3
            msg.data = frame_pixels(64, 48)
            pub.publish(msg)
            rclpy.spin_once(node, timeout_sec=0.1)

    nerf, nerf_values = check_node("nerf_node")
    enhance, enhance_values = check_node("enhance_node")
    keyframe, _ = check_node("keyframe_node")

    # refusals, with the reason
    out(refused="unknown", result=set_one(nerf, "render_speed", 1.0))
    out(refused="type", result=set_one(nerf, "render_scale", "half"))
    out(refused="read_only", result=set_one(nerf, "grid.levels", 8))
    out(refused="range", result=set_one(keyframe, "selection.w1", 1.5))
    atomic = call(nerf.set_parameters_atomically([Parameter("render_scale", value=0.75),
                                                 Parameter("grid.levels", value=8)]), "atomic").result
    out(refused="atomic", result=[atomic.successful, atomic.reason],
        render_scale=parameter_value_to_python(call(nerf.get_parameters(["render_scale"]), "get").values[0]))

    # live: renders switch on, then change size
    out(live="render_rate_hz", result=set_one(nerf, "render_rate_hz", 4))
    out(live="render_scale", result=set_one(nerf, "render_scale", 0.5))
    renders.clear()
    spin_for(20, lambda: any(r.width == 32 for r in renders))
    out(live="renders at 0.5", widths=sorted({r.width for r in renders}))
    out(live="render_scale", result=set_one(nerf, "render_scale", 0.25))
    spin_for(3)
    renders.clear()
    spin_for(20, lambda: len(renders) >= 2)
    out(live="renders at 0.25", widths=sorted({r.width for r in renders}))

    # live: enhance_node's output changes with gamma
    enhanced.clear()
    spin_for(10, lambda: len(enhanced) >= 2)
    before = sorted({zlib.crc32(bytes(m.data)) for m in enhanced})
    out(live="gamma", result=set_one(enhance, "gamma", 2.5))
    spin_for(2)
    enhanced.clear()
    spin_for(10, lambda: len(enhanced) >= 2)
    after = sorted({zlib.crc32(bytes(m.data)) for m in enhanced})
    out(live="enhanced crc", before=before, after=after)

    spin_for(1)
    seen = [(e.node, p.name, parameter_value_to_python(p.value)) for e in events for p in e.changed_parameters]
    out(events=seen)
    node.destroy_node()
    rclpy.shutdown()
    out(done=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
