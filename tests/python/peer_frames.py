"""What the DDS peer scripts (rclpy_peer.py, cyclone_peer.py) share: the test frame they
publish and the JSON description of an Image they receive (every field; the pixels as their
CRC-32), which the Rust tests check."""

import zlib


def frame_pixels(width: int, height: int) -> bytes:
    """The rgb8 pattern of the published frames (the Rust tests compute the same)."""
    return bytes(v for i in range(width * height) for v in (20 + i % 30, 90 + i % 50, 110 + i % 40))


def image_fields(msg, **extra) -> dict:
    """An Image-shaped message (any binding) as a dict of its fields."""
    return {
        **extra,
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
