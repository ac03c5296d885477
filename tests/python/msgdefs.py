"""Print {type: definition} for ROS 2 Jazzy types as rosbags generates them (rosbag2 format).

usage: msgdefs.py TYPE..."""
import json
import sys

from rosbags.typesys import Stores, get_typestore

store = get_typestore(Stores.ROS2_JAZZY)
json.dump({t: store.generate_msgdef(t, ros_version=2)[0] for t in sys.argv[1:]}, sys.stdout)
