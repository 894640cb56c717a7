"""Frame timing and depth/colour pairing, without I/O (unit-tested in camera/tests/).

Host time of a frame, best first (FACTS.md: arrival lags capture by 15-50 ms, so arrival is
the last resort):

1. ``sensor_mid_exposure``: the frame's timestamp is in librealsense's global time (the
   camera's hardware clock mapped to the host clock by librealsense's own linear fit), and
   the frame has both the ``sensor_timestamp`` (middle of exposure) and ``frame_timestamp``
   (start of readout) metadata, in hardware-clock microseconds. Mid-exposure on the host
   clock is then ``global_ms - (frame_timestamp_us - sensor_timestamp_us) / 1000``.
2. ``global_timestamp``: global time without that metadata (the start of readout).
3. ``arrival``: anything else (a hardware-clock-only recording, say): the hardware clock is
   anchored to the host at the first frame's arrival and advanced by its own deltas.
"""

from dataclasses import dataclass
from typing import Optional

SENSOR_MID_EXPOSURE = "sensor_mid_exposure"
GLOBAL_TIMESTAMP = "global_timestamp"
ARRIVAL = "arrival"

# librealsense's timestamp domains, as the Python binding names them.
GLOBAL_TIME = "global_time"
SYSTEM_TIME = "system_time"
HARDWARE_CLOCK = "hardware_clock"


@dataclass(frozen=True)
class FrameFacts:
    """What librealsense says about one frame."""

    stream: str  # "colour" or "depth"
    frame_number: int
    timestamp_ms: float
    domain: str
    sensor_timestamp_us: Optional[int] = None
    frame_timestamp_us: Optional[int] = None
    arrival_host_ns: Optional[int] = None


@dataclass(frozen=True, eq=False)
class Timed:
    """A frame with its host time."""

    facts: FrameFacts
    host_ns: int
    time_source: str
    payload: object = None


class Clock:
    """Turns FrameFacts into host time; keeps the anchor of hardware-clock-only streams."""

    def __init__(self):
        self._anchor = None  # (timestamp_ms, host_ns) of the first hardware-clock frame

    def host_time(self, f, now_host_ns):
        """(host_ns, time_source) of frame f; now_host_ns is used only to anchor."""
        if f.domain == GLOBAL_TIME:
            if f.sensor_timestamp_us is not None and f.frame_timestamp_us is not None:
                readout_to_mid_us = f.frame_timestamp_us - f.sensor_timestamp_us
                return round(f.timestamp_ms * 1e6 - readout_to_mid_us * 1e3), SENSOR_MID_EXPOSURE
            return round(f.timestamp_ms * 1e6), GLOBAL_TIMESTAMP
        if f.domain == SYSTEM_TIME:
            return round(f.timestamp_ms * 1e6), ARRIVAL
        if self._anchor is None:
            arrival = f.arrival_host_ns if f.arrival_host_ns is not None else now_host_ns
            self._anchor = (f.timestamp_ms, arrival)
        ts0, host0 = self._anchor
        return host0 + round((f.timestamp_ms - ts0) * 1e6), ARRIVAL


class Pairer:
    """Pairs depth and colour frames whose host times are within half a frame period.

    Frames come in any interleaving; each waits (at most ``depth`` frames per stream) for its
    partner. Unpaired frames that fall out are counted, never silently lost.
    """

    def __init__(self, fps, depth=4):
        self.tolerance_ns = int(0.5e9 / fps)
        self.depth = depth
        self.pending = {"colour": [], "depth": []}
        self.unpaired = 0

    def push(self, timed):
        """Adds one Timed frame; returns a (colour, depth) pair or None."""
        mine = timed.facts.stream
        other = "depth" if mine == "colour" else "colour"
        candidates = self.pending[other]
        best = None
        for i, c in enumerate(candidates):
            gap = abs(c.host_ns - timed.host_ns)
            if gap <= self.tolerance_ns and (best is None or gap < best[1]):
                best = (i, gap)
        if best is None:
            self.pending[mine].append(timed)
            if len(self.pending[mine]) > self.depth:
                self.pending[mine].pop(0)
                self.unpaired += 1
            return None
        i = best[0]
        partner = candidates[i]
        # Anything older than the partner can no longer pair.
        self.unpaired += i
        del candidates[: i + 1]
        keep = [p for p in self.pending[mine] if p.host_ns >= timed.host_ns - self.tolerance_ns]
        self.unpaired += len(self.pending[mine]) - len(keep)
        self.pending[mine] = keep
        return (timed, partner) if mine == "colour" else (partner, timed)

    def drain(self):
        """At the end of a stream: counts what never paired."""
        self.unpaired += len(self.pending["colour"]) + len(self.pending["depth"])
        self.pending = {"colour": [], "depth": []}
