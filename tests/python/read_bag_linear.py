"""Read an MCAP file front to back with the official mcap package's streaming reader, as far as
it is readable (a recording cut short by a crash ends in a partial record), decoding every
message with mcap-ros2-support.

usage: read_bag_linear.py BAG
Prints JSON: {"messages": {topic: count}, "stopped": null or why reading stopped}."""
import json
import sys

from mcap.stream_reader import StreamReader
from mcap.records import Channel, Message, Schema
from mcap_ros2.decoder import DecoderFactory


def main():
    counts, schemas, channels, stopped = {}, {}, {}, None
    decoders = {}
    factory = DecoderFactory()
    with open(sys.argv[1], "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False, emit_chunks=False, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels[record.channel_id]
                    schema = schemas[channel.schema_id]
                    key = (channel.message_encoding, schema.id)
                    if key not in decoders:
                        decoders[key] = factory.decoder_for(channel.message_encoding, schema)
                    decoders[key](record.data)
                    counts[channel.topic] = counts.get(channel.topic, 0) + 1
        except Exception as e:  # the partial record a kill leaves behind
            stopped = f"{type(e).__name__}: {e}"
    print(json.dumps({"messages": counts, "stopped": stopped}))


if __name__ == "__main__":
    main()
