"""Reads a rerun recording with the rerun SDK (rerun-sdk's RrdReader) and prints JSON: per
entity its components, timelines, row count and whether it is static; the view coordinates of
every entity that has them; the first translation and pinhole axes of every camera entity; and
the first JPEG of each encoded-image entity decoded (its size) with OpenCV.

usage: check_rrd.py RECORDING.rrd"""
import json
import sys

import cv2
import numpy as np
from rerun.experimental import RrdReader

entities = {}
for chunk in RrdReader(sys.argv[1]).stream():
    e = entities.setdefault(
        chunk.entity_path, {"components": set(), "timelines": set(), "rows": 0, "static": chunk.is_static}
    )
    e["timelines"].update(n for n in chunk.timeline_names if n != "log_time")
    e["rows"] += chunk.num_rows
    batch = chunk.to_record_batch()
    names = [n for n in batch.schema.names if ":" in n]
    e["components"].update(names)
    cols = {n: batch.column(n) for n in names}

    def first(name):
        for v in cols[name].to_pylist():
            if v:
                return v[0]
        return None

    if "ViewCoordinates:xyz" in cols:
        e["view_coordinates"] = list(first("ViewCoordinates:xyz"))
    if "Pinhole:camera_xyz" in cols and "camera_xyz" not in e:
        e["camera_xyz"] = list(first("Pinhole:camera_xyz"))
        e["image_from_camera"] = list(first("Pinhole:image_from_camera"))
        e["resolution"] = list(first("Pinhole:resolution"))
    if "Transform3D:translation" in cols and "translation" not in e:
        e["translation"] = list(first("Transform3D:translation"))
    if "EncodedImage:blob" in cols and "decoded" not in e:
        blob = np.frombuffer(bytes(first("EncodedImage:blob")), dtype=np.uint8)
        img = cv2.imdecode(blob, cv2.IMREAD_COLOR)
        e["decoded"] = None if img is None else [img.shape[1], img.shape[0]]
    if "Points3D:positions" in cols:
        e["points"] = max(e.get("points", 0), max(len(v or []) for v in cols["Points3D:positions"].to_pylist()))

for e in entities.values():
    e["components"] = sorted(e["components"])
    e["timelines"] = sorted(e["timelines"])
print(json.dumps(entities))
