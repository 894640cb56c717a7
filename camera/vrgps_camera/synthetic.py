"""A real RealSense recording from frames you make: a pyrealsense2 `software_device` with a
depth and a colour stream (registered to each other) streamed into `rs.recorder`. Used by
the camera-node test (tests/python/make_recording.py) and the benchmark (camera/bench.py).
"""

import pyrealsense2 as rs


class SyntheticRecording:
    """Opens `path` for writing; `write` adds one depth + colour pair; `close` finishes."""

    def __init__(self, path, width, height, fps, intrinsics, serial, firmware="",
                 compressed=True, queue_frames=16, depth_intrinsics=None, depth_to_colour=None,
                 extrinsics=True):
        """`depth_intrinsics` (default `intrinsics`) and `depth_to_colour`, librealsense's
        `rs2_extrinsics` from depth to colour as `(rotation column-major, translation_m)`
        (default identity), make an unregistered recording; `extrinsics=False` registers
        none at all."""
        self.width = width
        self.device = rs.software_device()
        self.depth_sensor = self.device.add_sensor("Stereo Module")
        self.colour_sensor = self.device.add_sensor("RGB Camera")
        def intrinsics_of(values):
            intr = rs.intrinsics()
            intr.width, intr.height = width, height
            intr.fx, intr.fy, intr.ppx, intr.ppy = (values[k] for k in ("fx", "fy", "ppx", "ppy"))
            intr.model = rs.distortion.brown_conrady
            intr.coeffs = values["coeffs"]
            return intr

        def stream(kind, uid, bpp, fmt, intr):
            s = rs.video_stream()
            s.type, s.index, s.uid = kind, 0, uid
            s.width, s.height, s.fps, s.bpp, s.fmt = width, height, fps, bpp, fmt
            s.intrinsics = intr
            return s

        colour_intr = intrinsics_of(intrinsics)
        depth_intr = intrinsics_of(depth_intrinsics or intrinsics)
        self.depth_profile = self.depth_sensor.add_video_stream(
            stream(rs.stream.depth, 0, 2, rs.format.z16, depth_intr))
        self.colour_profile = self.colour_sensor.add_video_stream(
            stream(rs.stream.color, 1, 3, rs.format.rgb8, colour_intr))
        self.depth_sensor.add_read_only_option(rs.option.depth_units, 0.001)
        self.device.register_info(rs.camera_info.name, "Intel RealSense D435")
        self.device.register_info(rs.camera_info.serial_number, serial)
        if firmware:
            self.device.register_info(rs.camera_info.firmware_version, firmware)
        if extrinsics:
            rotation, translation = depth_to_colour or ([1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0] * 3)
            e = rs.extrinsics()
            e.rotation = [float(x) for x in rotation]
            e.translation = [float(x) for x in translation]
            self.depth_profile.register_extrinsics_to(self.colour_profile, e)
        self.recorder = rs.recorder(path, self.device, compressed)
        sink = rs.frame_queue(queue_frames)
        for sensor, profile in ((self.depth_sensor, self.depth_profile),
                                (self.colour_sensor, self.colour_profile)):
            sensor.open(profile)
            sensor.start(sink)

    def write(self, depth, colour, timestamp_ms, depth_number, colour_number, sensor_us=None,
              readout_after_us=7000):
        """One pair in global time; with `sensor_us`, the mid-exposure (sensor) and readout
        (frame) timestamp metadata too."""
        for sensor, profile, bpp, pixels, number in (
                (self.depth_sensor, self.depth_profile, 2, depth, depth_number),
                (self.colour_sensor, self.colour_profile, 3, colour, colour_number)):
            if sensor_us is not None:
                sensor.set_metadata(rs.frame_metadata_value.sensor_timestamp, sensor_us)
                sensor.set_metadata(rs.frame_metadata_value.frame_timestamp, sensor_us + readout_after_us)
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride = pixels, bpp, self.width * bpp
            f.timestamp = timestamp_ms
            f.domain = rs.timestamp_domain.global_time
            f.frame_number = number
            f.profile = profile.as_video_stream_profile()
            sensor.on_video_frame(f)

    def close(self):
        for s in (self.depth_sensor, self.colour_sensor):
            s.stop()
            s.close()
        del self.recorder  # flushes and closes the file
