"""Interop check: the official Python eclipse-zenoh package speaks the vrgps protocol to a
running server. Usage: zenoh_interop.py ZENOH_PORT RIG FIXTURES_DIR

1. Encodes golden fixtures from their JSON with vrgps_wire and checks the bytes are the
   fixtures' .bin files (the protocol doc is implementable independently).
2. Publishes headset and camera frames over zenoh, plus one corrupt frame, and waits for the
   server's Reject of the corrupt one.
3. Runs one clock-sync query.
Prints one JSON line with what it sent and got; exits non-zero on any mismatch.
"""

import json
import pathlib
import sys
import time

import zenoh

from vrgps_camera import wire


def main():
    port, rig, fixtures = int(sys.argv[1]), sys.argv[2], pathlib.Path(sys.argv[3])

    for name, encode in wire.ENCODERS.items():
        message = json.loads((fixtures / (name + ".json")).read_text())
        assert message["type"] == name
        expected = (fixtures / (name + ".bin")).read_bytes()
        got = encode(message["body"])
        if got != expected:
            sys.exit("python encoding of %s differs from the golden fixture" % name)

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("listen/endpoints", json.dumps([]))
    conf.insert_json5("connect/endpoints", json.dumps(["tcp/127.0.0.1:%d" % port]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)

    rejects = []
    sub = session.declare_subscriber("vrgps/rig/%s/server/reject" % rig,
                                     lambda sample: rejects.append(wire.decode(bytes(sample.payload.to_bytes()))))

    def publisher(source, kind):
        pub = session.declare_publisher("vrgps/rig/%s/%s/%s" % (rig, source, kind),
                                        congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.time() + 20
        while not pub.matching_status.matching:
            if time.time() > deadline:
                sys.exit("the server's subscriber never matched " + kind)
            time.sleep(0.02)
        return pub

    sent = {}
    pose_pub = publisher("headset", "headset_pose")
    for seq in range(5):
        pose_pub.put(wire.headset_pose({"headset_ns": 10_000 + seq, "seq": seq, "position": [0.1, 1.6, -0.2],
                                        "rotation": [0.0, 0.0, 0.0, 1.0], "tracking": "tracked", "recording": False}))
    sent["headset_pose"] = 5

    hands_body = json.loads((fixtures / "hands.json").read_text())["body"]
    hands_pub = publisher("headset", "hands")
    for seq in range(3):
        hands_body["seq"] = seq
        hands_pub.put(wire.hands(hands_body))
    sent["hands"] = 3

    info = json.loads((fixtures / "camera_info.json").read_text())["body"]
    publisher("camera", "camera_info").put(wire.camera_info(info))
    sent["camera_info"] = 1

    width, height = 848, 480
    rgbd_pub = publisher("camera", "rgbd_frame")
    colour = bytes(range(256)) * (width * height * 3 // 256)
    depth = (b"\x90\x01" * (width * height))  # 400 mm everywhere
    for n in range(4):
        rgbd_pub.put(wire.rgbd_frame({
            "host_ns": time.time_ns(), "sensor_timestamp_us": 1000.0 * n,
            "colour_frame_number": n, "depth_frame_number": n,
            "colour": {"encoding": "rgb8", "width": width, "height": height, "data": colour},
            "depth": {"encoding": "z16", "width": width, "height": height, "aligned_to_colour": True, "data": depth},
        }))
    sent["rgbd_frame"] = 4
    sent["rgbd_frame_bytes"] = 4 * (16 + 41 + width * height * 3 + 10 + width * height * 2)

    corrupt = bytearray(wire.headset_pose({"headset_ns": 1, "seq": 99, "position": [0.0, 0.0, 0.0],
                                           "rotation": [0.0, 0.0, 0.0, 1.0], "tracking": "tracked",
                                           "recording": False}))
    corrupt[20] ^= 0xFF
    pose_pub.put(bytes(corrupt))

    deadline = time.time() + 20
    while not rejects and time.time() < deadline:
        time.sleep(0.02)
    if not rejects:
        sys.exit("no Reject arrived for the corrupt frame")

    pong = None
    for reply in session.get("vrgps/rig/%s/clock" % rig, payload=wire.clock_ping(7, 4242), timeout=10.0):
        pong = wire.decode(bytes(reply.ok.payload.to_bytes()))
    if pong is None or pong[0] != "clock_pong" or pong[1]["t1_headset_ns"] != 4242:
        sys.exit("bad clock reply: %r" % (pong,))

    print(json.dumps({"sent": sent, "reject": rejects[0][1], "pong": pong[1]}))
    sub.undeclare()
    session.close()


if __name__ == "__main__":
    main()
