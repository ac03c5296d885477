"""Turn decoded ROS 2 messages (mcap_ros2 or rosbags objects) into plain JSON values, and
compare two JSON values with a float tolerance. Shared by the interop scripts."""
import dataclasses
import math


def to_plain(value):
    """Messages become dicts in field order (constants, upper-case, left out: rosbags lists
    them as fields); bytes, numpy arrays and lists become lists."""
    if isinstance(value, (bytes, bytearray, memoryview)):
        return list(bytes(value))
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return to_plain(value.tolist())
    if isinstance(value, (list, tuple)):
        return [to_plain(v) for v in value]
    if dataclasses.is_dataclass(value):
        return {f.name: to_plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                if f.name != "__msgtype__" and not f.name.isupper()}
    slots = getattr(type(value), "__slots__", None)
    if slots:
        return {name: to_plain(getattr(value, name)) for name in slots}
    return value


def diff(a, b, path="$"):
    """First difference between JSON values a and b (floats: relative 1e-6), or None."""
    if isinstance(a, bool) or isinstance(b, bool):
        return None if bool(a) == bool(b) and type(a) in (bool, int) and type(b) in (bool, int) else f"{path}: {a!r} != {b!r}"
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        if a == b or math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-9):
            return None
        return f"{path}: {a!r} != {b!r}"
    if isinstance(a, dict) and isinstance(b, dict):
        if list(a.keys()) != list(b.keys()):
            return f"{path}: fields {list(a.keys())} != {list(b.keys())}"
        for k in a:
            d = diff(a[k], b[k], f"{path}.{k}")
            if d:
                return d
        return None
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f"{path}: length {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            d = diff(x, y, f"{path}[{i}]")
            if d:
                return d
        return None
    return None if a == b else f"{path}: {a!r} != {b!r}"
