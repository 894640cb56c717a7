"""Unit tests of the camera node's frame timing and pairing (no camera, no network):
.venv/bin/python -m unittest discover camera/tests"""

import unittest

from vrgps_camera import timing


def facts(stream, n, ms, domain=timing.GLOBAL_TIME, sensor=None, frame=None, arrival=None):
    return timing.FrameFacts(stream, n, ms, domain, sensor, frame, arrival)


class ClockTest(unittest.TestCase):
    def test_mid_exposure_from_global_time_and_metadata(self):
        clock = timing.Clock()
        self.assertEqual(clock.host_time(facts("colour", 1, 1000.0, sensor=500, frame=8500), 0),
                         (992_000_000, timing.SENSOR_MID_EXPOSURE))
        self.assertEqual(clock.host_time(facts("colour", 1, 1000.0), 0),
                         (1_000_000_000, timing.GLOBAL_TIMESTAMP))

    def test_hardware_clock_is_anchored_at_first_arrival(self):
        clock = timing.Clock()
        hw = timing.HARDWARE_CLOCK
        self.assertEqual(clock.host_time(facts("depth", 1, 50.0, hw), 7_000), (7_000, timing.ARRIVAL))
        self.assertEqual(clock.host_time(facts("depth", 2, 83.5, hw), 0),
                         (7_000 + 33_500_000, timing.ARRIVAL))


class PairerTest(unittest.TestCase):
    def push(self, pairer, stream, n, ms):
        f = facts(stream, n, ms)
        host, source = timing.Clock().host_time(f, 0)
        pair = pairer.push(timing.Timed(f, host, source))
        return None if pair is None else (pair[0].facts.frame_number, pair[1].facts.frame_number)

    def test_nearest_partner_and_the_lonely_are_counted(self):
        p = timing.Pairer(30, depth=3)
        self.assertIsNone(self.push(p, "depth", 10, 0.0))
        self.assertIsNone(self.push(p, "depth", 11, 33.3))
        self.assertEqual(self.push(p, "colour", 1, 34.0), (1, 11))
        self.assertIsNone(self.push(p, "colour", 2, 66.7))
        self.assertEqual(self.push(p, "depth", 12, 67.0), (2, 12))
        self.assertEqual(p.unpaired, 1)

    def test_a_stream_far_ahead_loses_its_oldest_beyond_the_depth(self):
        p = timing.Pairer(30, depth=2)
        for n in range(4):
            self.assertIsNone(self.push(p, "depth", n, n * 33.3))
        self.assertEqual(p.unpaired, 2)
        p.drain()
        self.assertEqual(p.unpaired, 4)


if __name__ == "__main__":
    unittest.main()
