"""Benchmark of the camera node: a 848x480 recording at 30 fps played in real time through
the node with JPEG colour, into a zenoh subscriber of this process; prints the frame rate
and the node's CPU share of one core while streaming (target: 30 fps on under half a core).

    .venv/bin/python camera/bench.py [SECONDS]

The recording is written uncompressed (as the camera's USB frames are raw), in real time
(the recorder stamps frames with the time they arrive), with shaded, noisy content so JPEG
does real work.
"""

import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
import zenoh

from vrgps_camera.synthetic import SyntheticRecording

W, H, FPS = 848, 480, 30


def record(path, seconds):
    intrinsics = {"fx": 608.0, "fy": 607.5, "ppx": 423.1, "ppy": 241.2, "coeffs": [0.0] * 5}
    recording = SyntheticRecording(path, W, H, FPS, intrinsics, "000000000000", compressed=False)
    rng = np.random.default_rng(1)
    u = np.linspace(0, 1, W)[None, :]
    v = np.linspace(0, 1, H)[:, None]
    # One second of distinct frames, made before recording so that it runs at 30 fps.
    frames = []
    for i in range(FPS):
        shade = 80 + 120 * (0.5 + 0.5 * np.sin(6 * u + 4 * v + i * 0.2))
        colour = np.clip(shade[..., None] * np.array([1.0, 0.8, 0.6]) + rng.normal(0, 6, (H, W, 3)), 0, 255)
        depth = (600 + 200 * u + 100 * v + rng.normal(0, 2, (H, W))).astype(np.uint16)
        frames.append((np.ascontiguousarray(depth), np.ascontiguousarray(colour.astype(np.uint8))))
    start = time.time()
    for i in range(seconds * FPS):
        depth, colour = frames[i % FPS]
        recording.write(depth, colour, time.time() * 1000.0, i, i)
        time.sleep(max(0.0, start + (i + 1) / FPS - time.time()))
    recording.close()


def main():
    seconds = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench.db3")
        record(path, seconds)
        port = 17900 + os.getpid() % 50
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps("peer"))
        conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:%d" % port]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        session = zenoh.open(conf)
        got = {"frames": 0, "bytes": 0}

        def on_sample(sample):
            got["frames"] += 1
            got["bytes"] += len(sample.payload.to_bytes())

        session.declare_subscriber("vrgps/rig/rig-1/camera/rgbd_frame", on_sample)
        node = subprocess.run([os.path.join(os.path.dirname(sys.executable), "vrgps-camera"),
                               "--playback", path, "--connect", "tcp/127.0.0.1:%d" % port,
                               "--colour", "jpeg", "--jpeg-quality", "90"],
                              capture_output=True, text=True, check=True)
        time.sleep(0.5)
        session.close()
    report = json.loads(node.stdout)
    report.update(received=got["frames"], mean_frame_kb=round(got["bytes"] / max(got["frames"], 1) / 1024, 1))
    print(json.dumps(report))


if __name__ == "__main__":
    main()
