"""Reads an export with the `webdataset` package and NumPy and checks it against the
catalog and the episode files: shapes and dtypes, labels equal to the episodes'
/gps/labels, metadata equal to the catalog's, splits by object, trims honoured, points
that project into the mask with the crop's intrinsics.

usage: check_export.py EXPORT_DIR DATA_DIR TRIMMED_EPISODE FIRST LAST
"""

import glob
import json
import os
import sqlite3
import sys

import numpy as np
import xxhash
import webdataset as wds
from mcap.reader import make_reader


def labels_of(path):
    """frame_number -> /gps/labels message of an episode file."""
    out = {}
    with open(path, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=["/gps/labels"]):
            label = json.loads(message.data)
            out[label["frame_number"]] = label
    return out


def main():
    out, data, trimmed, first, last = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
    manifest = json.load(open(os.path.join(out, "manifest.json")))
    size, count = manifest["options"]["crop_px"], manifest["options"]["points"]
    db = sqlite3.connect(os.path.join(data, "catalog.sqlite"))
    catalog = {
        row[0]: row[1:]
        for row in db.execute("SELECT id, object_id, part_class, file_path, sha256, review_state FROM episodes")
    }
    for e in manifest["episodes"]:
        object_id, part_class, file_path, sha256, review = catalog[e["id"]]
        assert (e["object_id"], e["part_class"], e["file"], e["sha256"]) == (object_id, part_class, file_path, sha256), e
        assert review == "accepted", (e["id"], review)
    # Every shard's length and digest as the manifest gives them (XXH3-128, as `xxhsum -H2`).
    for _, shard in manifest["shards"]:
        blob = open(os.path.join(out, shard["path"]), "rb").read()
        assert len(blob) == shard["bytes"], shard
        assert xxhash.xxh3_128_hexdigest(blob) == shard["xxh3_128"], shard
    exported = {e["id"] for e in manifest["episodes"]}
    accepted = {k for k, v in catalog.items() if v[4] == "accepted"}
    assert exported == accepted, (exported, accepted)

    labels = {e["id"]: labels_of(os.path.join(data, e["file"])) for e in manifest["episodes"]}
    split_objects = {s: set(objs) for s, objs in manifest["objects"].items()}
    seen, per_split, inside = 0, {}, []
    for split in ("train", "val", "test"):
        urls = sorted(glob.glob(os.path.join(out, f"{split}-*.tar")))
        if not urls:
            continue
        for sample in wds.WebDataset(urls, shardshuffle=False).decode("rgb8"):
            meta = sample["json"]
            assert meta["split"] == split and meta["object_id"] in split_objects[split], meta["key"]
            per_split.setdefault(split, set()).add(meta["object_id"])
            colour, depth, mask = sample["colour.png"], sample["depth.npy"], sample["mask.png"]
            xyz, rgb = sample["xyz.npy"], sample["rgb.npy"]
            assert colour.shape == (size, size, 3) and colour.dtype == np.uint8, colour.shape
            assert depth.shape == (size, size) and depth.dtype == np.uint16, (depth.shape, depth.dtype)
            assert mask.shape == (size, size, 3) and set(np.unique(mask)) <= {0, 255}
            assert xyz.shape == (count, 3) and xyz.dtype == np.float32
            assert rgb.shape == (count, 3) and rgb.dtype == np.uint8
            assert (mask[..., 0] > 0).sum() > 100, meta["key"]
            # Labels: exactly the episode file's.
            truth = labels[meta["episode_id"]][meta["frame_number"]]
            for k in ("q1", "q2", "p", "m"):
                assert meta["gps"][k] == truth[k], (meta["key"], k, meta["gps"][k], truth[k])
            object_id, part_class = catalog[meta["episode_id"]][:2]
            assert (meta["object_id"], meta["part_class"]) == (object_id, part_class)
            assert meta["joint_type"] == ("prismatic" if part_class == "drawer" else "revolute")
            # The normalisation maps the object's box (1st to 99th percentile per axis, so a
            # few flying pixels lie outside) into [-1, 1]^3.
            n = meta["normalisation"]
            cube = (xyz - np.array(n["centre"])) / n["scale"]
            share = (np.abs(cube) <= 1.0 + 1e-6).all(axis=1).mean()
            assert share > 0.9, (meta["key"], share)
            q1 = (np.array(meta["gps"]["q1"]) - np.array(n["centre"])) / n["scale"]
            assert np.allclose(q1, meta["gps_normalised"]["q1"], atol=1e-9)
            # Points project into the mask through the crop's intrinsics.
            k = meta["intrinsics"]
            u = np.rint(k["fx"] * xyz[:, 0] / xyz[:, 2] + k["cx"]).astype(int)
            v = np.rint(k["fy"] * xyz[:, 1] / xyz[:, 2] + k["cy"]).astype(int)
            ok = (u >= 0) & (u < size) & (v >= 0) & (v < size)
            hit = np.zeros(count, bool)
            hit[ok] = mask[v[ok], u[ok], 0] > 0
            inside.append(hit.mean())
            # Trims are honoured.
            if meta["episode_id"] == trimmed:
                assert not first <= meta["frame_index"] <= last, meta["key"]
            seen += 1
    assert seen == manifest["samples"], (seen, manifest["samples"])
    for a in per_split:
        for b in per_split:
            assert a == b or not (per_split[a] & per_split[b]), (a, b, per_split)
    assert manifest["skipped"].get("trimmed", 0) == last - first + 1, manifest["skipped"]
    median_inside = float(np.median(inside))
    assert median_inside > 0.95, median_inside
    print(json.dumps({"samples": seen, "splits": {k: sorted(v) for k, v in per_split.items()}, "points_in_mask": median_inside}))


if __name__ == "__main__":
    main()
