"""Write a rosbag2-style MCAP with mcap-ros2-support's writer, using the real ROS 2 Jazzy
message definitions (as rosbags generates them), and print what was written as JSON.

usage: write_bag.py OUT.mcap > expected.json"""
import json
import sys

from mcap_ros2.writer import Writer
from rosbags.typesys import Stores, get_typestore


def header(sec, frame):
    return {"stamp": {"sec": sec, "nanosec": 250}, "frame_id": frame}


def messages():
    cov = [i * 0.25 for i in range(36)]
    pose = {"position": {"x": 1.5, "y": -2.0, "z": 3.25}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.6, "w": 0.8}}
    yield "/camera/image_raw", "sensor_msgs/msg/Image", {
        "header": header(10, "camera_optical_frame"), "height": 2, "width": 3, "encoding": "bgr8",
        "is_bigendian": 0, "step": 10, "data": list(range(20))}
    yield "/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage", {
        "header": header(11, "camera_optical_frame"), "format": "rgb8; jpeg compressed bgr8", "data": [255, 216, 255, 1, 2, 3]}
    yield "/camera/camera_info", "sensor_msgs/msg/CameraInfo", {
        "header": header(12, "camera_optical_frame"), "height": 480, "width": 640, "distortion_model": "plumb_bob",
        "d": [0.1, -0.2, 0.001, 0.002, 0.0], "k": [500.0, 0, 320.0, 0, 501.0, 240.0, 0, 0, 1.0],
        "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], "p": [500.0, 0, 320.0, 0, 0, 501.0, 240.0, 0, 0, 0, 1.0, 0],
        "binning_x": 1, "binning_y": 2,
        "roi": {"x_offset": 1, "y_offset": 2, "height": 3, "width": 4, "do_rectify": True}}
    yield "/odom", "nav_msgs/msg/Odometry", {
        "header": header(13, "odom"), "child_frame_id": "base_link",
        "pose": {"pose": pose, "covariance": cov},
        "twist": {"twist": {"linear": {"x": 0.3, "y": 0.0, "z": -0.1}, "angular": {"x": 0.0, "y": 0.01, "z": 0.2}}, "covariance": cov}}
    yield "/tf_static", "tf2_msgs/msg/TFMessage", {"transforms": [
        {"header": header(14, "base_link"), "child_frame_id": "camera_optical_frame",
         "transform": {"translation": {"x": 0.4, "y": 0.0, "z": -0.2}, "rotation": {"x": 0.5, "y": -0.5, "z": 0.5, "w": -0.5}}},
        {"header": header(14, "base_link"), "child_frame_id": "dvl",
         "transform": {"translation": {"x": -0.1, "y": 0.0, "z": -0.3}, "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}]}
    yield "/nerf/render_request", "geometry_msgs/msg/PoseStamped", {"header": header(15, "odom"), "pose": pose}


def main():
    typestore = get_typestore(Stores.ROS2_JAZZY)
    written = []
    with open(sys.argv[1], "wb") as f:
        writer = Writer(f)
        schemas = {}
        for i, (topic, typ, msg) in enumerate(messages()):
            if typ not in schemas:
                text, _ = typestore.generate_msgdef(typ, ros_version=2)
                schemas[typ] = writer.register_msgdef(typ, text)
            t = 1_000_000_000 + i * 1000
            writer.write_message(topic=topic, schema=schemas[typ], message=msg, log_time=t, publish_time=t, sequence=i)
            written.append({"topic": topic, "type": typ, "log_time": t, "message": msg})
        writer.finish()
    json.dump(written, sys.stdout)


if __name__ == "__main__":
    main()
