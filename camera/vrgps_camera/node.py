"""vrgps-camera: a RealSense D435 (or a RealSense recording) into the vrgps protocol over zenoh.

    vrgps-camera [--serial SN] [--rig rig-1] [--connect tcp/127.0.0.1:7447]
    vrgps-camera --playback FILE.db3|FILE.bag [--fast]

Publishes CameraInfo (at start and every few seconds) and RgbdFrame on
``vrgps/rig/<rig>/camera/{camera_info,rgbd_frame}`` exactly as docs/protocol.md specifies.

Exit codes: 0 a recording played to its end (or Ctrl-C); 2 bad arguments or an unreadable
file; 3 the camera stopped delivering (unplugged); 4 no camera found.
"""

import argparse
import json
import queue
import signal
import sys
import threading
import time

from vrgps_camera import timing, wire

EXIT_OK, EXIT_BAD_INPUT, EXIT_CAMERA_LOST, EXIT_NO_CAMERA = 0, 2, 3, 4


class NodeError(Exception):
    """A failure with a message for the user and an exit code."""

    def __init__(self, message, code):
        super().__init__(message)
        self.code = code


def log(message):
    print("vrgps-camera: " + message, file=sys.stderr, flush=True)


def parse_args(argv):
    p = argparse.ArgumentParser(prog="vrgps-camera", description=__doc__.split("\n")[0])
    p.add_argument("--rig", default="rig-1", help="rig id (default rig-1)")
    p.add_argument("--connect", action="append",
                   help="the server's zenoh endpoint (default tcp/127.0.0.1:7447); repeat to "
                        "also reach other subscribers (a viewer, a test)")
    p.add_argument("--serial", help="camera serial number (default: the only D4xx attached)")
    p.add_argument("--width", type=int, default=848)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--fps", type=int, default=30)
    p.add_argument("--colour", choices=["jpeg", "rgb8"], default="jpeg",
                   help="colour encoding on the wire (default jpeg; depth is always lossless z16)")
    p.add_argument("--jpeg-quality", type=int, default=90)
    p.add_argument("--playback", metavar="FILE", help="play a RealSense recording (.db3 or .bag)")
    p.add_argument("--fast", action="store_true",
                   help="playback as fast as the server takes it, losing no frame (default: real time)")
    p.add_argument("--info-every", type=float, default=2.0, help="seconds between CameraInfo")
    p.add_argument("--wait-for-server", type=float, default=10.0,
                   help="seconds to wait for the server's subscriber before publishing")
    args = p.parse_args(argv)
    args.connect = args.connect or ["tcp/127.0.0.1:7447"]
    if not 1 <= args.jpeg_quality <= 100:
        p.error("--jpeg-quality must be 1-100")
    if not (0 < args.width < 65536 and 0 < args.height < 65536 and 0 < args.fps < 1000):
        p.error("--width, --height and --fps must be positive")
    return args


# ----- librealsense -----------------------------------------------------------------------

def import_realsense():
    try:
        import numpy as np  # noqa: F401  (pyrealsense2 hands numpy arrays out)
        import pyrealsense2 as rs
    except ImportError as e:
        raise NodeError("cannot load pyrealsense2 (%s); install the camera package: "
                        "pip install ./camera (and Debian's libusb-1.0-0)" % e, EXIT_BAD_INPUT)
    return rs


def domain_name(rs, domain):
    return {rs.timestamp_domain.global_time: timing.GLOBAL_TIME,
            rs.timestamp_domain.system_time: timing.SYSTEM_TIME}.get(domain, timing.HARDWARE_CLOCK)


def metadata(rs, frame, key):
    return int(frame.get_frame_metadata(key)) if frame.supports_frame_metadata(key) else None


def facts_of(rs, frame, stream, now_ns):
    return timing.FrameFacts(
        stream=stream,
        frame_number=int(frame.get_frame_number()),
        timestamp_ms=float(frame.get_timestamp()),
        domain=domain_name(rs, frame.get_frame_timestamp_domain()),
        sensor_timestamp_us=metadata(rs, frame, rs.frame_metadata_value.sensor_timestamp),
        frame_timestamp_us=metadata(rs, frame, rs.frame_metadata_value.frame_timestamp),
        arrival_host_ns=(lambda t: None if t is None else t * 1_000_000)(
            metadata(rs, frame, rs.frame_metadata_value.time_of_arrival)) or now_ns,
    )


def intrinsics_of(rs, profile):
    i = profile.as_video_stream_profile().get_intrinsics()
    model = {rs.distortion.none: "none", rs.distortion.brown_conrady: "brown_conrady",
             rs.distortion.inverse_brown_conrady: "inverse_brown_conrady",
             rs.distortion.modified_brown_conrady: "modified_brown_conrady"}.get(i.model)
    if model is None:
        raise NodeError("unsupported distortion model %s" % i.model, EXIT_BAD_INPUT)
    return {"width": i.width, "height": i.height, "fx": i.fx, "fy": i.fy, "cx": i.ppx, "cy": i.ppy,
            "model": model, "coeffs": list(i.coeffs)}


def info_of(rs, device, name):
    return device.get_info(name) if device.supports(name) else ""


class Source:
    """Frames from a camera or a recording, as (colour Timed, depth Timed) pairs on a queue.

    librealsense calls back on its own threads; the callbacks copy each frame's pixels out
    (its buffers are pooled) and hand them over through a bounded queue without waiting.
    Playback as fast as possible is paused while the queue is more than half full.
    """

    END = object()

    def __init__(self, fps, pairing_depth=4, queue_size=8):
        self.clock = timing.Clock()
        self.pairer = timing.Pairer(fps, pairing_depth)
        self.queue = queue.Queue(maxsize=queue_size)
        self.lost = 0  # pairs dropped because the queue was full
        self.playback = None  # set for a recording played as fast as possible
        self.paused = False
        self.start = lambda: None  # set by the opener: lets frames flow
        self.lock = threading.Lock()
        self.first_frame = threading.Event()
        self.in_flight = 0  # callbacks running now
        self.last_frame = time.monotonic()
        self.describe = None  # dict for CameraInfo (without host_ns and time_source)
        self.aligned = True

    def on_frame(self, rs, frame, stream):
        with self.lock:
            self.in_flight += 1
        try:
            self._on_frame(rs, frame, stream)
        finally:
            with self.lock:
                self.in_flight -= 1
                self.last_frame = time.monotonic()

    def _on_frame(self, rs, frame, stream):
        import numpy as np
        self.first_frame.set()
        now = time.time_ns()
        facts = facts_of(rs, frame, stream, now)
        pixels = np.array(np.asanyarray(frame.get_data()), copy=True)
        if stream == "colour":
            fmt = frame.get_profile().format()
            if fmt == rs.format.bgr8:
                pixels = np.ascontiguousarray(pixels[:, :, ::-1])
            elif fmt == rs.format.rgba8:
                pixels = np.ascontiguousarray(pixels[:, :, :3])
            elif fmt == rs.format.bgra8:
                pixels = np.ascontiguousarray(pixels[:, :, 2::-1])
        with self.lock:
            host_ns, source = self.clock.host_time(facts, now)
            pair = self.pairer.push(timing.Timed(facts, host_ns, source, pixels))
        if pair is not None:
            try:
                self.queue.put_nowait(pair)
            except queue.Full:
                # A callback must never wait: librealsense would drop frames behind it. A
                # live camera loses this one (the gap shows in the frame numbers); playback
                # is paused before its queue gets here.
                self.lost += 1


def describe(rs, device, colour_profile, depth_profile, depth_scale, fps, aligned):
    colour = intrinsics_of(rs, colour_profile)
    depth = colour if aligned else intrinsics_of(rs, depth_profile)
    if aligned:
        rotation, translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0, 0.0, 0.0]
    else:
        try:
            e = depth_profile.get_extrinsics_to(colour_profile)
        except RuntimeError:
            raise NodeError("depth is not registered to colour and the recording has no "
                            "depth-to-colour extrinsics (its streams' tf have different "
                            "references)", EXIT_BAD_INPUT)
        rotation = list(e.rotation)  # librealsense stores it column-major
        rotation = [rotation[c * 3 + r] for r in range(3) for c in range(3)]
        translation = list(e.translation)
    return {
        "serial": info_of(rs, device, rs.camera_info.serial_number),
        "model": info_of(rs, device, rs.camera_info.name),
        "firmware": info_of(rs, device, rs.camera_info.firmware_version),
        "fps": fps, "colour": colour, "depth": depth, "depth_scale_m": depth_scale,
        "colour_from_depth": {"rotation": rotation, "translation_m": translation},
    }


def already_aligned(rs, colour_profile, depth_profile):
    """A recording whose depth is registered to colour already (same intrinsics, identity
    extrinsics) is passed through; librealsense's align would only resample it."""
    c = colour_profile.as_video_stream_profile().get_intrinsics()
    d = depth_profile.as_video_stream_profile().get_intrinsics()
    same = (c.width, c.height, c.fx, c.fy, c.ppx, c.ppy, list(c.coeffs)) == \
           (d.width, d.height, d.fx, d.fy, d.ppx, d.ppy, list(d.coeffs))
    try:
        e = depth_profile.get_extrinsics_to(colour_profile)
    except RuntimeError:
        return False
    identity = list(e.rotation) == [1, 0, 0, 0, 1, 0, 0, 0, 1] and all(abs(t) < 1e-9 for t in e.translation)
    return same and identity


def open_playback(rs, path, fast):
    """A recording: its sensors streamed into a Source through callbacks."""
    try:
        device = rs.context().load_device(path)
    except RuntimeError as e:
        raise NodeError("%s is not a readable RealSense recording: %s" % (path, e), EXIT_BAD_INPUT)
    playback = device.as_playback()
    playback.set_real_time(not fast)
    colour_profile = depth_profile = depth_sensor = colour_sensor = None
    for sensor in device.query_sensors():
        for profile in sensor.get_stream_profiles():
            if profile.stream_type() == rs.stream.depth and profile.format() == rs.format.z16:
                depth_profile, depth_sensor = profile, sensor
            elif profile.stream_type() == rs.stream.color and profile.format() in (
                    rs.format.rgb8, rs.format.bgr8, rs.format.rgba8, rs.format.bgra8):
                colour_profile, colour_sensor = profile, sensor
    if colour_profile is None or depth_profile is None:
        raise NodeError("%s has no z16 depth and rgb8/bgr8 colour streams" % path, EXIT_BAD_INPUT)
    fps = colour_profile.fps()
    # Each sensor has its own dispatch thread, so one stream can run a second or so ahead of
    # the other when playing as fast as possible: wait that long for partners.
    source = Source(fps, pairing_depth=2 * fps, queue_size=4 * fps)
    if fast:
        source.playback = playback
    aligned = already_aligned(rs, colour_profile, depth_profile)
    scale = depth_sensor.as_depth_sensor().get_depth_scale() if depth_sensor.is_depth_sensor() else 0.001
    try:
        source.describe = describe(rs, device, colour_profile, depth_profile, scale, fps, aligned)
    except NodeError as e:
        raise NodeError("%s: %s" % (path, e), e.code)
    source.aligned = aligned
    if not aligned:
        log("depth in %s is not registered to colour: published unaligned, with its own "
            "intrinsics and colour_from_depth" % path)

    # Playback starts with the first sensor started and drops frames of streams not started
    # yet: hold it until both are.
    playback.pause()
    sensors = [(depth_sensor, depth_profile, "depth"), (colour_sensor, colour_profile, "colour")]
    if depth_sensor == colour_sensor:
        depth_sensor.open([depth_profile, colour_profile])
        depth_sensor.start(lambda f: source.on_frame(
            rs, f, "depth" if f.get_profile().stream_type() == rs.stream.depth else "colour"))
    else:
        for sensor, profile, stream in sensors:
            sensor.open(profile)
            sensor.start(lambda f, stream=stream: source.on_frame(rs, f, stream))

    def finish():
        # The status callback does not fire at the end of a file in 2.59, and the status
        # reads "stopped" before the first frame too: wait for a frame, then poll.
        deadline = time.time() + 10
        while not source.first_frame.wait(0.05):
            if time.time() > deadline or playback.current_status() == rs.playback_status.stopped \
                    and time.time() > deadline - 8:
                break
        while playback.current_status() != rs.playback_status.stopped:
            time.sleep(0.05)
        # "stopped" means the file is read, not that every frame was dispatched: stopping
        # the sensors now would drop the ones still queued. Wait for the callbacks to go quiet.
        while source.in_flight or time.monotonic() - source.last_frame < 0.3:
            time.sleep(0.05)
        for sensor in {id(s): s for s, _, _ in sensors}.values():
            try:
                sensor.stop()
                sensor.close()
            except RuntimeError:
                pass
        with source.lock:
            source.pairer.drain()
        source.queue.put(Source.END)

    def start():
        playback.resume()
        threading.Thread(target=finish, daemon=True).start()

    source.start = start
    return source


def open_camera(rs, args):
    """A live D4xx through a pipeline: global time on, depth aligned to colour."""
    ctx = rs.context()
    devices = [d for d in ctx.query_devices()]
    if args.serial:
        devices = [d for d in devices if info_of(rs, d, rs.camera_info.serial_number) == args.serial]
    if not devices:
        raise NodeError("no RealSense camera%s attached" % (
            " with serial " + args.serial if args.serial else ""), EXIT_NO_CAMERA)
    device = devices[0]
    for sensor in device.query_sensors():
        if sensor.supports(rs.option.global_time_enabled):
            sensor.set_option(rs.option.global_time_enabled, 1)
    pipeline = rs.pipeline(ctx)
    config = rs.config()
    config.enable_device(info_of(rs, device, rs.camera_info.serial_number))
    config.enable_stream(rs.stream.depth, args.width, args.height, rs.format.z16, args.fps)
    config.enable_stream(rs.stream.color, args.width, args.height, rs.format.rgb8, args.fps)
    try:
        profile = pipeline.start(config)
    except RuntimeError as e:
        raise NodeError("cannot start %dx%d at %d fps: %s" % (args.width, args.height, args.fps, e),
                        EXIT_NO_CAMERA)
    align = rs.align(rs.stream.color)
    colour_profile = profile.get_stream(rs.stream.color)
    depth_profile = profile.get_stream(rs.stream.depth)
    scale = profile.get_device().first_depth_sensor().get_depth_scale()
    source = Source(args.fps)
    source.describe = describe(rs, profile.get_device(), colour_profile, depth_profile, scale,
                               args.fps, aligned=True)

    def pump():
        try:
            while True:
                frames = align.process(pipeline.wait_for_frames(5000))
                colour, depth = frames.get_color_frame(), frames.get_depth_frame()
                if colour and depth:
                    source.on_frame(rs, colour, "colour")
                    source.on_frame(rs, depth, "depth")
        except RuntimeError as e:
            source.queue.put(NodeError("the camera stopped delivering frames (%s); is it still "
                                       "plugged in?" % e, EXIT_CAMERA_LOST))
        finally:
            try:
                pipeline.stop()
            except RuntimeError:
                pass

    source.start = lambda: threading.Thread(target=pump, daemon=True).start()
    return source


# ----- zenoh -------------------------------------------------------------------------------

def open_zenoh(connect):
    import zenoh
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("listen/endpoints", json.dumps([]))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    return zenoh, zenoh.open(conf)


class Publisher:
    def __init__(self, args):
        self.zenoh, self.session = open_zenoh(args.connect)
        congestion = self.zenoh.CongestionControl.BLOCK if args.fast else self.zenoh.CongestionControl.DROP
        prefix = "vrgps/rig/%s/camera/" % args.rig
        self.info = self.session.declare_publisher(prefix + "camera_info",
                                                   congestion_control=self.zenoh.CongestionControl.BLOCK)
        self.frames = self.session.declare_publisher(prefix + "rgbd_frame", congestion_control=congestion)
        deadline = time.time() + args.wait_for_server
        while not (self.frames.matching_status.matching and self.info.matching_status.matching):
            if time.time() > deadline:
                log("no server subscribed at %s yet; publishing anyway" % ", ".join(args.connect))
                break
            time.sleep(0.02)
        if len(args.connect) > 1:
            time.sleep(0.5)  # the first match may be any one of them: let the others declare too

    def close(self):
        self.session.close()


def encode_pair(args, colour, depth, aligned, jpeg):
    pixels = colour.payload
    height, width = pixels.shape[0], pixels.shape[1]
    if args.colour == "jpeg":
        data = jpeg(pixels, quality=args.jpeg_quality, colorspace="RGB")
        encoding = "jpeg"
    else:
        data, encoding = pixels, "rgb8"
    d = depth.payload
    sensor_us = colour.facts.sensor_timestamp_us
    return wire.rgbd_frame({
        "host_ns": colour.host_ns,
        "sensor_timestamp_us": float(sensor_us if sensor_us is not None else colour.facts.timestamp_ms * 1000.0),
        "colour_frame_number": colour.facts.frame_number,
        "depth_frame_number": depth.facts.frame_number,
        "colour": {"encoding": encoding, "width": width, "height": height, "data": data},
        "depth": {"encoding": "z16", "width": d.shape[1], "height": d.shape[0],
                  "aligned_to_colour": aligned, "data": d},
    })


def flow_control(source):
    """Pauses fast playback while the queue is over half full, resumes it under a quarter."""
    if source.playback is None:
        return
    filled = source.queue.qsize() / source.queue.maxsize
    if filled > 0.5 and not source.paused:
        source.playback.pause()
        source.paused = True
    elif filled < 0.25 and source.paused:
        source.playback.resume()
        source.paused = False


def run(args):
    rs = import_realsense()
    jpeg = None
    if args.colour == "jpeg":
        import simplejpeg
        jpeg = simplejpeg.encode_jpeg
    # The source first (a bad file or no camera fails at once), the publisher next, and only
    # then the frames, so that none waits for zenoh.
    source = open_playback(rs, args.playback, args.fast) if args.playback else open_camera(rs, args)
    publisher = Publisher(args)
    source.start()
    what = args.playback or "camera %s" % source.describe["serial"]
    log("publishing %s as rig %s to %s (%s colour)" % (what, args.rig, ", ".join(args.connect), args.colour))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    sent, time_source, last_info = 0, None, 0.0
    first_wall = first_cpu = None
    started = time.time()
    try:
        while not stop.is_set():
            flow_control(source)
            try:
                item = source.queue.get(timeout=0.5)
            except queue.Empty:
                continue
            if item is Source.END:
                break
            if isinstance(item, NodeError):
                raise item
            colour, depth = item
            if time.time() - last_info >= args.info_every or colour.time_source != time_source:
                time_source = colour.time_source
                publisher.info.put(wire.camera_info(dict(source.describe, host_ns=time.time_ns(),
                                                         time_source=time_source)))
                last_info = time.time()
            publisher.frames.put(encode_pair(args, colour, depth, source.aligned, jpeg))
            if sent == 0:
                first_wall, first_cpu = time.monotonic(), time.process_time()
            sent += 1
    except KeyboardInterrupt:
        pass
    finally:
        publisher.close()
    elapsed = time.time() - started
    log("done: %d frames in %.1f s, %d unpaired, %d lost to a full queue, host time from %s" % (
        sent, elapsed, source.pairer.unpaired, source.lost, time_source))
    report = {"frames": sent, "unpaired": source.pairer.unpaired, "lost": source.lost,
              "time_source": time_source}
    if sent > 1:
        # This process's CPU time (all threads, librealsense's included) while streaming.
        wall, cpu = time.monotonic() - first_wall, time.process_time() - first_cpu
        report.update(stream_wall_s=round(wall, 3), stream_cpu_s=round(cpu, 3),
                      fps=round((sent - 1) / wall, 2), cpu_share=round(cpu / wall, 3))
    return report


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        report = run(args)
    except NodeError as e:
        log(str(e))
        return e.code
    print(json.dumps(report), flush=True)
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
