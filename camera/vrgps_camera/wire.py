"""An independent Python implementation of the vrgps wire protocol, written from
docs/protocol.md alone (not from the Rust code): the camera node's encoder, and the
interop tests' (tests/python/).

Encodes the messages a headset or camera node sends, decodes what the server answers.
Only the standard library: struct for little-endian fields, zlib for CRC-32.
"""

import base64
import struct
import zlib

MAGIC = b"VRGP"
VERSION = 1
HEADER = struct.Struct("<4sHHII")

TYPE_IDS = {
    "hello": 0x0001,
    "headset_pose": 0x0002,
    "hands": 0x0003,
    "virtual_point": 0x0004,
    "session_control": 0x0005,
    "clock_ping": 0x0006,
    "clock_pong": 0x0007,
    "status": 0x0008,
    "camera_info": 0x0101,
    "rgbd_frame": 0x0102,
    "ack": 0x0201,
    "recording_state": 0x0202,
    "reject": 0x0203,
}
TYPE_NAMES = {v: k for k, v in TYPE_IDS.items()}

TRACKING = {"not_tracked": 0, "limited": 1, "tracked": 2}
DISTORTION = {"none": 0, "brown_conrady": 1, "inverse_brown_conrady": 2, "modified_brown_conrady": 3}
TIME_SOURCE = {"sensor_mid_exposure": 0, "global_timestamp": 1, "arrival": 2}
COLOUR_ENCODING = {"rgb8": 1, "jpeg": 2}
DEPTH_ENCODING = {"z16": 1}
REJECT_CODES = [
    "bad_magic", "unsupported_version", "unknown_type", "truncated", "oversize", "bad_checksum",
    "non_finite", "not_unit_quaternion", "image_size_mismatch", "invalid_value", "invalid_string",
    "trailing_bytes", "not_allowed", "unauthorized", "unavailable", "wrong_state",
]


def frame(type_name, payload):
    """Wraps a payload in a frame: header, then CRC-32 over header bytes 4..12 and payload."""
    return frame_parts(type_name, [payload])


def frame_parts(type_name, parts):
    """As frame() for a payload given in pieces (bytes-like), copied once into the result."""
    type_id = TYPE_IDS[type_name]
    length = sum(len(p) for p in parts)
    fields = struct.pack("<HHI", VERSION, type_id, length)
    crc = zlib.crc32(fields)
    for p in parts:
        crc = zlib.crc32(p, crc)
    return b"".join([MAGIC, fields, struct.pack("<I", crc & 0xFFFFFFFF)] + list(parts))


def _string(s):
    raw = s.encode("utf-8")
    return struct.pack("<H", len(raw)) + raw


def _blob(b):
    return struct.pack("<I", len(b)) + b


def _floats(values):
    return struct.pack("<%df" % len(values), *values)


def headset_pose(body):
    return frame("headset_pose", struct.pack("<qI", body["headset_ns"], body["seq"])
                 + _floats(body["position"]) + _floats(body["rotation"])
                 + struct.pack("<BB", TRACKING[body["tracking"]], int(body["recording"])))


def _hand(h):
    out = struct.pack("<Bff", int(h["tracked"]), h["confidence"], h["pinch_strength"])
    assert len(h["joints"]) == 26
    for j in h["joints"]:
        out += _floats(j["position"]) + _floats(j["rotation"]) + struct.pack("<fB", j["radius_m"], j["flags"])
    return out


def hands(body):
    return frame("hands", struct.pack("<qI", body["headset_ns"], body["seq"]) + _hand(body["left"]) + _hand(body["right"]))


def _intrinsics(i):
    return (struct.pack("<HHffff", i["width"], i["height"], i["fx"], i["fy"], i["cx"], i["cy"])
            + struct.pack("<B", DISTORTION[i["model"]]) + _floats(i["coeffs"]))


def camera_info(body):
    ext = body["colour_from_depth"]
    payload = (struct.pack("<q", body["host_ns"]) + _string(body["serial"]) + _string(body["model"])
               + _string(body["firmware"]) + struct.pack("<H", body["fps"])
               + _intrinsics(body["colour"]) + _intrinsics(body["depth"])
               + struct.pack("<f", body["depth_scale_m"]) + _floats(ext["rotation"])
               + _floats(ext["translation_m"]) + struct.pack("<B", TIME_SOURCE[body["time_source"]]))
    return frame("camera_info", payload)


def _bytes_like(data):
    """bytes stay; base64 text is decoded; a buffer (a contiguous numpy array, say) is viewed
    as its bytes without copying."""
    if isinstance(data, bytes):
        return data
    if isinstance(data, str):
        return base64.b64decode(data)
    return memoryview(data).cast("B")


def rgbd_frame(body):
    """Encodes an RgbdFrame; image data may be bytes, a contiguous buffer or base64 text."""
    c, d = body["colour"], body["depth"]
    cdata, ddata = _bytes_like(c["data"]), _bytes_like(d["data"])
    parts = [
        struct.pack("<qdQQ", body["host_ns"], body["sensor_timestamp_us"],
                    body["colour_frame_number"], body["depth_frame_number"])
        + struct.pack("<BHHI", COLOUR_ENCODING[c["encoding"]], c["width"], c["height"], len(cdata)),
        cdata,
        struct.pack("<BHHBI", DEPTH_ENCODING[d["encoding"]], d["width"], d["height"],
                    int(d["aligned_to_colour"]), len(ddata)),
        ddata,
    ]
    return frame_parts("rgbd_frame", parts)


def clock_ping(seq, t1_headset_ns):
    return frame("clock_ping", struct.pack("<Iq", seq, t1_headset_ns))


ENCODERS = {"headset_pose": headset_pose, "hands": hands, "camera_info": camera_info, "rgbd_frame": rgbd_frame}


def decode(data):
    """Decodes a server → client frame; returns (type_name, dict). Raises ValueError."""
    if len(data) < HEADER.size:
        raise ValueError("truncated header")
    magic, version, type_id, length, crc = HEADER.unpack_from(data)
    if magic != MAGIC or version != VERSION:
        raise ValueError("bad magic or version")
    payload = data[16:]
    if len(payload) != length:
        raise ValueError("length mismatch")
    if zlib.crc32(payload, zlib.crc32(data[4:12])) & 0xFFFFFFFF != crc:
        raise ValueError("bad checksum")
    name = TYPE_NAMES.get(type_id)
    if name == "clock_pong":
        seq, t1, t2, t3, t4 = struct.unpack("<Iqqqq", payload)
        return name, {"seq": seq, "t1_headset_ns": t1, "t2_host_ns": t2, "t3_host_ns": t3, "t4_headset_ns": t4}
    if name == "reject":
        request_id, rejected_type, code, n = struct.unpack_from("<IHHH", payload)
        reason = payload[10:10 + n].decode("utf-8")
        return name, {"request_id": request_id, "rejected_type": rejected_type,
                      "code": REJECT_CODES[code - 1], "reason": reason}
    if name == "ack":
        (request_id,) = struct.unpack("<I", payload)
        return name, {"request_id": request_id}
    raise ValueError("unexpected message type 0x%04x" % type_id)
