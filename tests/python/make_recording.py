"""Writes a real RealSense recording with Intel's own library: a pyrealsense2
software_device streamed into rs.recorder, with known intrinsics, depth, colour, frame
numbers and timestamps.

Usage: make_recording.py OUT.db3 WIDTH HEIGHT FRAMES [--uncompressed]

Pixel values follow formulas that tests/camera_node.rs recomputes:
  depth_mm[v][u] = 0 if (u + v + i) % 29 == 0 else 300 + (7u + 13v + 17i) % 2000
  colour[v][u]   = ((3u + i) % 256, (5v) % 256, (u + v + 9i) % 256)
Frame i has colour frame number 1000 + i, depth frame number 5000 + i, global time
T0_MS + i * 1000 / 30, sensor (mid-exposure) timestamp 10_000_000 + 33_333 i us and frame
(readout) timestamp 7000 us later. Prints a JSON line of what it wrote.
"""

import json
import sys

import numpy as np
import pyrealsense2 as rs

T0_MS = 1_800_000_000_000.0
SERIAL = "832112070255"
FIRMWARE = "5.16.0.1"
INTRINSICS = {"fx": 421.5, "fy": 420.25, "ppx": 212.75, "ppy": 119.5,
              "coeffs": [-0.0552, 0.0631, -0.0004, 0.0009, -0.0201]}


def depth_image(width, height, i):
    u = np.arange(width)[None, :]
    v = np.arange(height)[:, None]
    d = 300 + (7 * u + 13 * v + 17 * i) % 2000
    d = np.where((u + v + i) % 29 == 0, 0, d)
    return d.astype(np.uint16)


def colour_image(width, height, i):
    u = np.arange(width)[None, :].repeat(height, 0)
    v = np.arange(height)[:, None].repeat(width, 1)
    return np.dstack([(3 * u + i) % 256, (5 * v) % 256, (u + v + 9 * i) % 256]).astype(np.uint8)


def main():
    path, width, height, frames = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    compressed = "--uncompressed" not in sys.argv[5:]
    device = rs.software_device()
    depth_sensor = device.add_sensor("Stereo Module")
    colour_sensor = device.add_sensor("RGB Camera")
    intr = rs.intrinsics()
    intr.width, intr.height = width, height
    intr.fx, intr.fy, intr.ppx, intr.ppy = (INTRINSICS[k] for k in ("fx", "fy", "ppx", "ppy"))
    intr.model = rs.distortion.brown_conrady
    intr.coeffs = INTRINSICS["coeffs"]

    def stream(kind, uid, bpp, fmt):
        s = rs.video_stream()
        s.type, s.index, s.uid = kind, 0, uid
        s.width, s.height, s.fps, s.bpp, s.fmt = width, height, 30, bpp, fmt
        s.intrinsics = intr
        return s

    depth_profile = depth_sensor.add_video_stream(stream(rs.stream.depth, 0, 2, rs.format.z16))
    colour_profile = colour_sensor.add_video_stream(stream(rs.stream.color, 1, 3, rs.format.rgb8))
    depth_sensor.add_read_only_option(rs.option.depth_units, 0.001)
    device.register_info(rs.camera_info.name, "Intel RealSense D435")
    device.register_info(rs.camera_info.serial_number, SERIAL)
    device.register_info(rs.camera_info.firmware_version, FIRMWARE)
    identity = rs.extrinsics()
    identity.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    identity.translation = [0.0, 0.0, 0.0]
    depth_profile.register_extrinsics_to(colour_profile, identity)

    recorder = rs.recorder(path, device, compressed)
    sink = rs.frame_queue(frames * 2 + 4)
    depth_sensor.open(depth_profile)
    colour_sensor.open(colour_profile)
    depth_sensor.start(sink)
    colour_sensor.start(sink)
    for i in range(frames):
        sensor_us = 10_000_000 + 33_333 * i
        for sensor, profile, bpp, pixels, number in (
                (depth_sensor, depth_profile, 2, depth_image(width, height, i), 5000 + i),
                (colour_sensor, colour_profile, 3, colour_image(width, height, i), 1000 + i)):
            sensor.set_metadata(rs.frame_metadata_value.sensor_timestamp, sensor_us)
            sensor.set_metadata(rs.frame_metadata_value.frame_timestamp, sensor_us + 7000)
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride = pixels, bpp, width * bpp
            f.timestamp = T0_MS + i * 1000.0 / 30.0
            f.domain = rs.timestamp_domain.global_time
            f.frame_number = number
            f.profile = profile.as_video_stream_profile()
            sensor.on_video_frame(f)
    for s in (depth_sensor, colour_sensor):
        s.stop()
        s.close()
    del recorder  # flushes and closes the file
    print(json.dumps({"path": path, "width": width, "height": height, "frames": frames,
                      "serial": SERIAL, "firmware": FIRMWARE, "intrinsics": INTRINSICS,
                      "t0_ms": T0_MS, "compressed": compressed}))


if __name__ == "__main__":
    main()
