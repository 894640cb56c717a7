"""Checks a data directory's episodes with the official Python MCAP reader.

Usage: check_episodes.py DATA_DIR [TRUTH_DIR]

For every episode in the catalog (SQLite, read with the standard library): the file opens
with `mcap`, has a summary, every Foxglove channel decodes with Foxglove's own protobuf
classes (`foxglove-schemas-protobuf`, through `mcap-protobuf-support`), raw channels hold
protocol frames (magic `VRGP`), the frame and message counts, the size and the SHA-256
equal the catalog's, and Rerun's own MCAP reader (`rerun-sdk`, the importer behind
`rerun FILE.mcap`) turns the Foxglove channels into Rerun images, a pinhole, transforms
and poses, one row per message. A labelled episode has one `/gps/labels` JSON and one
`/gps/labels/scene` SceneUpdate per frame; with the simulator's TRUTH_DIR, the labels'
errors against the truth are reported (medians, millimetres).
Prints one JSON line per episode; exits non-zero on the first mismatch.
"""

import hashlib
import json
import pathlib
import sqlite3
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
import foxglove_schemas_protobuf.CameraCalibration_pb2 as CameraCalibration
import foxglove_schemas_protobuf.CompressedImage_pb2 as CompressedImage
import foxglove_schemas_protobuf.FrameTransforms_pb2 as FrameTransforms
import foxglove_schemas_protobuf.ImageAnnotations_pb2 as ImageAnnotations
import foxglove_schemas_protobuf.PointCloud_pb2 as PointCloud
import foxglove_schemas_protobuf.PosesInFrame_pb2 as PosesInFrame
import foxglove_schemas_protobuf.RawImage_pb2 as RawImage
import foxglove_schemas_protobuf.SceneUpdate_pb2 as SceneUpdate

FOXGLOVE = {
    "foxglove.RawImage": RawImage.RawImage,
    "foxglove.CompressedImage": CompressedImage.CompressedImage,
    "foxglove.CameraCalibration": CameraCalibration.CameraCalibration,
    "foxglove.FrameTransforms": FrameTransforms.FrameTransforms,
    "foxglove.PosesInFrame": PosesInFrame.PosesInFrame,
    "foxglove.SceneUpdate": SceneUpdate.SceneUpdate,
    "foxglove.ImageAnnotations": ImageAnnotations.ImageAnnotations,
    "foxglove.PointCloud": PointCloud.PointCloud,
}


def fail(message):
    sys.exit("check_episodes: " + message)


def sha256(file):
    h = hashlib.sha256()
    with open(file, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# What Rerun makes of each Foxglove channel: (entity, archetype) -> Foxglove topic whose
# message count it must equal (for /tf, the number of transforms).
RERUN_VIEWS = {
    ("/camera/depth", "Image"): "/camera/depth",
    ("/camera/calibration", "Pinhole"): "/camera/calibration",
    ("/tf", "Transform3D"): "/tf",
    ("/hands/left", "InstancePoses3D"): "/hands/left",
    ("/hands/right", "InstancePoses3D"): "/hands/right",
}
RERUN_U16 = 8  # rerun.datatypes.ChannelDatatype.U16


def check_rerun(file, foxglove_counts):
    """Reads the file with Rerun's MCAP importer; returns rows per (entity, archetype)."""
    from rerun.experimental import McapReader

    rows = {}
    for chunk in McapReader(str(file)).stream():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        archetypes = {f.name.split(":")[0] for f in batch.schema if ":" in f.name}
        for archetype in archetypes:
            key = (chunk.entity_path, archetype)
            rows[key] = rows.get(key, 0) + chunk.num_rows
        if chunk.entity_path == "/camera/depth" and "Image:format" in batch.schema.names:
            for fmt in batch.column("Image:format").to_pylist():
                fmt = fmt[0] if isinstance(fmt, list) else fmt
                if fmt["channel_datatype"] != RERUN_U16 or fmt["color_model"] is not None:
                    fail("%s: Rerun reads depth as %r, not one u16 channel" % (file, fmt))
    views = dict(RERUN_VIEWS)
    if "/camera/colour" in foxglove_counts:
        views[("/camera/colour", "EncodedImage")] = "/camera/colour"
    if "/camera/colour_raw" in foxglove_counts:
        views[("/camera/colour_raw", "Image")] = "/camera/colour_raw"
    for key, topic in views.items():
        if rows.get(key, 0) != foxglove_counts.get(topic, 0):
            fail("%s: Rerun has %d %s rows on %s for %d messages on %s" % (
                file, rows.get(key, 0), key[1], key[0], foxglove_counts.get(topic, 0), topic))
    return {"%s %s" % key: n for key, n in sorted(rows.items()) if key in views}


def load_truth(truth_dir):
    """frame_number -> truth record, from the simulator's frames.jsonl."""
    if truth_dir is None:
        return None
    truth = {}
    with open(pathlib.Path(truth_dir) / "frames.jsonl") as f:
        for line in f:
            t = json.loads(line)
            truth[t["frame_number"]] = t
    return truth


def distance(a, b):
    return sum((x - y) ** 2 for x, y in zip(a, b)) ** 0.5


def median(values):
    v = sorted(values)
    return v[len(v) // 2] if v else None


def label_errors(labels, truth):
    """Median q1, q2 and p (while the hand holds the part) errors in mm against the truth."""
    q, p = [], []
    for label in labels:
        t = truth.get(label["frame_number"])
        if t is None or not t["recording"] or t["q1"] is None:
            continue
        if label["q1"] is not None and label["q2"] is not None:
            q.append(distance(label["q1"], t["q1"]) * 1e3)
            q.append(distance(label["q2"], t["q2"]) * 1e3)
        if t.get("contact") and label["p"] is not None:
            p.append(distance(label["p"], t["p"]) * 1e3)
    return {"q_median_mm": median(q), "p_median_mm": median(p), "q_frames": len(q) // 2,
            "p_frames": len(p)}


def check(data_dir, row, truth):
    (episode_id, path, state, frames, messages, size_bytes, catalog_sha256, labelled_ns,
     qa_score, qa_flags) = row
    file = data_dir / path
    if file.stat().st_size != size_bytes or sha256(file) != catalog_sha256:
        fail("%s: size or SHA-256 differ from the catalog's (%s bytes, %s)" % (
            file, size_bytes, catalog_sha256))
    counts, foxglove_counts, labels, segments, masks = {}, {}, [], [], []
    transforms, edges = 0, set()
    with open(file, "rb") as f:
        reader = make_reader(f)
        factory, decoders = DecoderFactory(), {}
        summary = reader.get_summary()
        if summary is None or not summary.chunk_indexes:
            fail("%s has no summary with chunk indexes" % file)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        if meta.get("vrgps.episode", {}).get("episode_id") != episode_id:
            fail("%s: metadata episode_id %r" % (file, meta.get("vrgps.episode")))
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.topic == "/vrgps/raw/rgbd_frame":
                # The frame without its pixels (stored once, in the Foxglove image channels).
                index = json.loads(message.data)
                if index["host_ns"] != message.log_time or index["depth"]["encoding"] != "z16":
                    fail("%s: bad frame index %r" % (file, index))
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                continue
            if channel.topic == "/segment/info":
                record = json.loads(message.data)
                if record["host_ns"] != message.log_time:
                    fail("%s: segmentation of frame %s at log time %d" % (
                        file, record["frame_number"], message.log_time))
                segments.append(record)
                continue
            if channel.topic == "/gps/labels":
                label = json.loads(message.data)
                if label["host_ns"] != message.log_time:
                    fail("%s: label of frame %s at log time %d" % (
                        file, label["frame_number"], message.log_time))
                labels.append(label)
                continue
            if channel.topic.startswith("/vrgps/raw/"):
                if message.data[:4] != b"VRGP":
                    fail("%s: raw message on %s is not a protocol frame" % (file, channel.topic))
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                continue
            if schema.name not in FOXGLOVE:
                fail("%s: unexpected schema %s" % (file, schema.name))
            # Decoded with the file's own schema (as Foxglove reads it), and again with
            # Foxglove's generated class: both must agree.
            if schema.id not in decoders:
                decoders[schema.id] = factory.decoder_for(channel.message_encoding, schema)
            decoded = decoders[schema.id](message.data)
            own = FOXGLOVE[schema.name]()
            own.ParseFromString(message.data)
            if own != decoded and own.SerializeToString() != decoded.SerializeToString():
                fail("%s: %s decodes differently" % (file, channel.topic))
            if schema.name == "foxglove.RawImage" and channel.topic == "/camera/depth":
                if own.encoding != "16UC1" or len(own.data) != own.width * own.height * 2:
                    fail("%s: depth image %s %dx%d with %d bytes" % (
                        file, own.encoding, own.width, own.height, len(own.data)))
            foxglove_counts[channel.topic] = foxglove_counts.get(channel.topic, 0) + 1
            if channel.topic == "/segment/mask":
                if own.format != "png" or own.frame_id != "camera":
                    fail("%s: mask image %r in %r" % (file, own.format, own.frame_id))
                masks.append(own.data)
            if schema.name == "foxglove.FrameTransforms":
                # Rerun has one row per transform; the frame tree must reach the camera.
                transforms += len(own.transforms)
                edges.update((t.parent_frame_id, t.child_frame_id) for t in own.transforms)
    got_frames = counts.get("/vrgps/raw/rgbd_frame", 0)
    got_messages = sum(counts.values())
    if (got_frames, got_messages) != (frames, messages):
        fail("%s: %d frames and %d messages, catalog says %d and %d" % (
            file, got_frames, got_messages, frames, messages))
    depth = foxglove_counts.get("/camera/depth", 0)
    if depth != frames:
        fail("%s: %d depth images for %d frames" % (file, depth, frames))
    for topic in ("/tf", "/hands/left", "/hands/right", "/gps/points"):
        if not foxglove_counts.get(topic):
            fail("%s: nothing on %s" % (file, topic))
    result = {"episode": episode_id, "state": state, "frames": frames, "messages": messages,
              "foxglove": foxglove_counts, "labelled": labelled_ns is not None,
              "qa_score": qa_score, "qa_flags": qa_flags}
    if labelled_ns is not None:
        scenes = foxglove_counts.get("/gps/labels/scene", 0)
        if len(labels) != frames or scenes != frames:
            fail("%s: %d labels and %d label scenes for %d frames" % (
                file, len(labels), scenes, frames))
        if truth is not None:
            result["label_errors"] = label_errors(labels, truth)
        result["segmentation"] = check_segments(file, segments, masks, frames, truth)
    if edges != {("world", "headset"), ("headset", "camera")}:
        fail("%s: frame tree %r, not world -> headset -> camera" % (file, sorted(edges)))
    result["rerun"] = check_rerun(file, dict(foxglove_counts, **{"/tf": transforms}))
    return result


def runs_to_mask(runs, label_runs=False):
    """A row-major mask (list of 0/1) from [zeros, ones, ...] runs, or, with label_runs,
    the object mask from the truth's [label, count, ...] runs (labels 3 and 4)."""
    out = []
    if label_runs:
        for label, count in zip(runs[0::2], runs[1::2]):
            out.extend([1 if label in (3, 4) else 0] * count)
    else:
        for k, count in enumerate(runs):
            out.extend([k % 2] * count)
    return out


def iou(a, b):
    inter = sum(x & y for x, y in zip(a, b))
    union = sum(x | y for x, y in zip(a, b))
    return inter / union if union else 1.0


def check_segments(file, segments, masks, frames, truth):
    """Every frame has its segmentation facts; masks are PNGs of the image's size whose
    pixel count matches; against the truth, the median IoU of the object mask."""
    if len(segments) != frames:
        fail("%s: %d segmentation records for %d frames" % (file, len(segments), frames))
    with_mask = [s for s in segments if s["pixels"] > 0]
    if len(masks) != len(with_mask):
        fail("%s: %d mask images for %d non-empty masks" % (file, len(masks), len(with_mask)))
    for png in masks[:5]:
        if png[:8] != b"\x89PNG\r\n\x1a\n":
            fail("%s: a mask is not a PNG" % file)
        width, height = int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")
        if (width, height, png[24]) != (segments[0]["width"], segments[0]["height"], 1):
            fail("%s: mask PNG %dx%d depth %d" % (file, width, height, png[24]))
    for s in with_mask:
        if sum(s["mask_runs"][1::2]) != s["pixels"]:
            fail("%s: frame %d: mask runs and pixel count differ" % (file, s["frame_number"]))
    result = {"segmented": len(with_mask)}
    if truth is not None:
        ious = []
        for s in with_mask[::5]:
            t = truth.get(s["frame_number"])
            if t is not None and t["recording"] and t.get("label_runs"):
                ious.append(iou(runs_to_mask(s["mask_runs"]), runs_to_mask(t["label_runs"], True)))
        result["median_iou"] = median(ious)
    return result


def main():
    data_dir = pathlib.Path(sys.argv[1])
    db = sqlite3.connect("file:%s?mode=ro" % (data_dir / "catalog.sqlite"), uri=True)
    truth = load_truth(sys.argv[2] if len(sys.argv) > 2 else None)
    rows = db.execute("SELECT id, file_path, state, frames, messages, size_bytes, sha256, "
                      "labelled_ns, qa_score, qa_flags FROM episodes "
                      "WHERE state IN ('complete', 'incomplete', 'recovered') ORDER BY started_ns").fetchall()
    for row in rows:
        print(json.dumps(check(data_dir, row, truth)), flush=True)


if __name__ == "__main__":
    main()
