"""An unregistered RealSense recording, and what librealsense's own playback makes of it:
the oracle for the depth-to-colour convention (tests/e2e/camera_node.rs).

Usage: extrinsics_oracle.py OUT.db3 [--no-extrinsics]

Writes a short recording with pyrealsense2 (software device, rs.recorder) whose depth has
its own intrinsics and a depth-to-colour extrinsic of 1.2 degrees and 14 mm, plays it back
with pyrealsense2, and prints one JSON line: the playback's `get_extrinsics_to` (depth to
colour, rotation row-major) and, for a grid of depth pixels at 0.7 to 1.3 m, where
librealsense's rs2_deproject_pixel_to_point, rs2_transform_point_to_point and
rs2_project_point_to_pixel put them in colour.
"""

import json
import math
import sys

import numpy as np
import pyrealsense2 as rs

from vrgps_camera.synthetic import SyntheticRecording

WIDTH, HEIGHT, FRAMES = 320, 240, 6
COLOUR = {"fx": 421.5, "fy": 420.25, "ppx": 160.75, "ppy": 119.5,
          "coeffs": [-0.0552, 0.0631, -0.0004, 0.0009, -0.0201]}
DEPTH = {"fx": 385.0, "fy": 385.0, "ppx": 158.25, "ppy": 121.0, "coeffs": [0.0, 0.0, 0.0, 0.0, 0.0]}


def rotation_column_major():
    # 1.2 degrees about an oblique axis (Rodrigues), stored column-major as librealsense does.
    axis = np.array([0.3, -0.8, 0.5])
    axis /= np.linalg.norm(axis)
    a = math.radians(1.2)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    r = np.eye(3) + math.sin(a) * k + (1 - math.cos(a)) * k @ k
    return [float(x) for x in r.T.reshape(-1)]


def main():
    path = sys.argv[1]
    with_extrinsics = "--no-extrinsics" not in sys.argv[2:]
    depth_to_colour = (rotation_column_major(), [0.0147, -0.0021, 0.0009])
    recording = SyntheticRecording(path, WIDTH, HEIGHT, 30, COLOUR, "832112070256", "5.16.0.1",
                                   queue_frames=FRAMES * 2 + 4, depth_intrinsics=DEPTH,
                                   depth_to_colour=depth_to_colour, extrinsics=with_extrinsics)
    for i in range(FRAMES):
        depth = np.full((HEIGHT, WIDTH), 1000, dtype=np.uint16)
        colour = np.zeros((HEIGHT, WIDTH, 3), dtype=np.uint8)
        recording.write(depth, colour, 1_800_000_000_000.0 + i * 1000.0 / 30.0, 5000 + i, 1000 + i,
                        sensor_us=10_000_000 + 33_333 * i)
    recording.close()
    out = {"path": path, "written": {"rotation_column_major": depth_to_colour[0],
                                     "translation_m": depth_to_colour[1]}}
    if with_extrinsics:
        pipe = rs.pipeline()
        config = rs.config()
        config.enable_device_from_file(path, repeat_playback=False)
        profile = pipe.start(config)
        profile.get_device().as_playback().set_real_time(False)
        depth_p = profile.get_stream(rs.stream.depth)
        colour_p = profile.get_stream(rs.stream.color)
        e = depth_p.get_extrinsics_to(colour_p)
        di = depth_p.as_video_stream_profile().get_intrinsics()
        ci = colour_p.as_video_stream_profile().get_intrinsics()
        pixels = []
        for u in (10.0, 80.5, 160.0, 241.25, 310.0):
            for v in (8.0, 120.0, 231.5):
                for depth_m in (0.7, 1.0, 1.3):
                    p = rs.rs2_deproject_pixel_to_point(di, [u, v], depth_m)
                    q = rs.rs2_transform_point_to_point(e, p)
                    pixels.append([u, v, depth_m] + list(rs.rs2_project_point_to_pixel(ci, q)))
        pipe.stop()
        rot = list(e.rotation)
        out["playback"] = {"rotation": [rot[c * 3 + r] for r in range(3) for c in range(3)],
                           "translation_m": list(e.translation)}
        out["pixels"] = pixels
    print(json.dumps(out))


if __name__ == "__main__":
    main()
