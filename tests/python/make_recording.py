"""Writes a real RealSense recording with Intel's own library: a pyrealsense2
software_device streamed into rs.recorder, with known intrinsics, depth, colour, frame
numbers and timestamps.

Usage: make_recording.py OUT.db3 WIDTH HEIGHT FRAMES [--uncompressed]

Pixel values follow formulas that tests/e2e/camera_node.rs recomputes:
  depth_mm[v][u] = 0 if (u + v + i) % 29 == 0 else 300 + (7u + 13v + 17i) % 2000
  colour[v][u]   = ((3u + i) % 256, (5v) % 256, (u + v + 9i) % 256)
Frame i has colour frame number 1000 + i, depth frame number 5000 + i, global time
T0_MS + i * 1000 / 30, sensor (mid-exposure) timestamp 10_000_000 + 33_333 i us and frame
(readout) timestamp 7000 us later. Prints a JSON line of what it wrote.
"""

import json
import sys

import numpy as np

from vrgps_camera.synthetic import SyntheticRecording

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
    recording = SyntheticRecording(path, width, height, 30, INTRINSICS, SERIAL, FIRMWARE,
                                   compressed=compressed, queue_frames=frames * 2 + 4)
    for i in range(frames):
        recording.write(depth_image(width, height, i), colour_image(width, height, i),
                        T0_MS + i * 1000.0 / 30.0, 5000 + i, 1000 + i,
                        sensor_us=10_000_000 + 33_333 * i)
    recording.close()
    print(json.dumps({"path": path, "width": width, "height": height, "frames": frames,
                      "serial": SERIAL, "firmware": FIRMWARE, "intrinsics": INTRINSICS,
                      "t0_ms": T0_MS, "compressed": compressed}))


if __name__ == "__main__":
    main()
