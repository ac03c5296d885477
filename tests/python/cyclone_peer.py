"""A real Cyclone DDS peer (the `cyclonedds` Python binding) for the node-suite tests: speaks
ROS 2's DDS conventions by hand (topic `rt/...`, type `sensor_msgs::msg::dds_::Image_`, XCDR1
final structs), publishes sensor_msgs/Image frames on /camera/image_raw and prints one JSON line
per enhanced frame received on /camera/enhanced (the pixels as their CRC-32), until it has
`--want` of them or `--timeout` seconds pass. Only run it inside the tests' private network
namespace.

usage: cyclone_peer.py DOMAIN [--want N] [--timeout S]
"""

import argparse
import json
import sys
import time
from dataclasses import dataclass

import cyclonedds.idl.annotations as annotate
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import int32, sequence, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from peer_frames import frame_pixels, image_fields


@dataclass
@annotate.final
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
@annotate.final
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
@annotate.final
class Image(IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
    header: Header
    height: uint32
    width: uint32
    encoding: str
    is_bigendian: uint8
    step: uint32
    data: sequence[uint8]


def frame(k: int, width: int, height: int) -> Image:
    data = list(frame_pixels(width, height))
    return Image(Header(Time(k, 500), "camera_optical_frame"), height, width, "rgb8", 0, width * 3, data)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("domain", type=int)
    ap.add_argument("--want", type=int, default=3)
    ap.add_argument("--timeout", type=float, default=60)
    args = ap.parse_args()
    qos = Qos(
        Policy.Reliability.BestEffort,
        Policy.Durability.Volatile,
        Policy.History.KeepLast(5),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )
    dp = DomainParticipant(args.domain)
    writer = DataWriter(dp, Topic(dp, "rt/camera/image_raw", Image, qos=qos), qos=qos)
    reader = DataReader(dp, Topic(dp, "rt/camera/enhanced", Image, qos=qos), qos=qos)
    start = time.monotonic()
    got, k, next_pub = 0, 0, start
    while got < args.want and time.monotonic() - start < args.timeout:
        if time.monotonic() >= next_pub:
            k += 1
            writer.write(frame(k, 64, 48))
            next_pub += 0.2
        for msg in reader.take(N=10):
            got += 1
            print(json.dumps(image_fields(msg)), flush=True)
        time.sleep(0.02)
    print(json.dumps({"published": k, "got": got}), flush=True)
    return 0 if got >= args.want else 1


if __name__ == "__main__":
    sys.exit(main())
