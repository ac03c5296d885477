"""Decode a bag written by uwrecon with the official mcap + mcap-ros2-support packages and with
rosbags, field by field, and compare with the values uwrecon meant to write.

usage: check_our_bag.py BAG EXPECTED_JSON
EXPECTED_JSON: list of {"topic", "type", "log_time", "message"} in log-time order.
Exits 1 with the first difference."""
import json
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

from rosmsg_json import diff, to_plain


def main():
    bag, expected_path = sys.argv[1], sys.argv[2]
    expected = json.load(open(expected_path))
    typestore = get_typestore(Stores.ROS2_JAZZY)
    got = []
    with open(bag, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == "ros2", header.profile
        summary = reader.get_summary()
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr", ch
            assert "offered_qos_profiles" in ch.metadata, ch.metadata
        for s in summary.schemas.values():
            assert s.encoding == "ros2msg", s
            if s.name.startswith("uw_msgs/"):
                # our own types: let rosbags parse the definition text from the bag itself
                typestore.register(get_types_from_msg(s.data.decode(), s.name))
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            by_rosbags = to_plain(typestore.deserialize_cdr(message.data, schema.name))
            by_mcap = to_plain(decoded)
            d = diff(by_mcap, by_rosbags)
            if d:
                sys.exit(f"{channel.topic} @ {message.log_time}: mcap_ros2 and rosbags disagree: {d}")
            got.append({"topic": channel.topic, "type": schema.name, "log_time": message.log_time, "message": by_mcap})
    if len(got) != len(expected):
        sys.exit(f"{len(got)} messages read, {len(expected)} expected")
    for g, e in zip(got, expected):
        d = diff(g, e)
        if d:
            sys.exit(f"{g['topic']} @ {g['log_time']}: {d}")
    print(f"ok: {len(got)} messages decoded identically by mcap_ros2 and rosbags")


if __name__ == "__main__":
    main()
