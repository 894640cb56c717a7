"""Reads a Rerun recording written by `vrgps export --format rerun` with Rerun's own reader
(`rerun-sdk`) and checks its entities: the pinhole, one colour and one depth image per
frame, and points, axis and GPS points per labelled frame.

usage: check_rrd.py FILE.rrd FRAMES LABELLED
"""

import json
import sys

from rerun.experimental import RrdReader


def main():
    path, frames, labelled = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    rows, static = {}, set()
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        archetypes = {f.name.split(":")[0] for f in batch.schema if ":" in f.name}
        for archetype in archetypes:
            key = "%s %s" % (chunk.entity_path, archetype)
            if chunk.is_static:
                static.add(key)
            else:
                rows[key] = rows.get(key, 0) + chunk.num_rows
    want = {
        "/camera/image/colour EncodedImage": frames,
        "/camera/image/depth DepthImage": frames,
        "/camera/object Points3D": labelled,
        "/camera/axis LineStrips3D": labelled,
        "/camera/gps Points3D": labelled,
    }
    colour = rows.get("/camera/image/colour EncodedImage", 0) + rows.get("/camera/image/colour Image", 0)
    rows["/camera/image/colour EncodedImage"] = colour
    for key, n in want.items():
        assert rows.get(key, 0) == n, (key, rows.get(key, 0), n, rows)
    assert "/camera/image Pinhole" in static, static
    print(json.dumps({"rows": rows, "static": sorted(static)}))


if __name__ == "__main__":
    main()
