//! Host time of a frame and depth/colour pairing: the same rules as the camera node's
//! `vrgps_camera/timing.py`, so a recording imported here and played through the node gives
//! the same frames.
//!
//! Best first: mid-exposure from global time and the `Sensor Timestamp` / `Frame Timestamp`
//! metadata; global time alone; otherwise the hardware clock anchored at the first frame's
//! arrival.

use vrgps_protocol::TimeSource;

/// Which stream a frame is from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Stream {
    /// The colour stream.
    Colour,
    /// The depth stream.
    Depth,
}

impl Stream {
    /// Its name in messages.
    pub fn name(self) -> &'static str {
        match self {
            Stream::Colour => "colour",
            Stream::Depth => "depth",
        }
    }
}

/// librealsense's timestamp domains.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Domain {
    /// The hardware clock mapped to the host clock by librealsense.
    GlobalTime,
    /// Host arrival time.
    SystemTime,
    /// The camera's own clock only.
    HardwareClock,
}

/// What the recording says about one frame.
#[derive(Debug, Clone)]
pub struct FrameFacts {
    /// Which stream.
    pub stream: Stream,
    /// The camera's frame counter.
    pub frame_number: u64,
    /// librealsense's timestamp, milliseconds, in `domain`.
    pub timestamp_ms: f64,
    /// The timestamp's domain.
    pub domain: Domain,
    /// Middle of exposure, hardware clock, microseconds.
    pub sensor_timestamp_us: Option<i64>,
    /// Start of readout, hardware clock, microseconds.
    pub frame_timestamp_us: Option<i64>,
    /// Host arrival time, nanoseconds, if recorded.
    pub arrival_host_ns: Option<i64>,
}

/// A frame with its host time.
#[derive(Debug)]
pub struct Timed<P> {
    /// What the recording says.
    pub facts: FrameFacts,
    /// Host clock, nanoseconds.
    pub host_ns: i64,
    /// How `host_ns` was found.
    pub source: TimeSource,
    /// The pixels.
    pub payload: P,
}

/// Host time from frame facts; keeps the anchor of hardware-clock-only streams.
#[derive(Debug, Default)]
pub struct Clock {
    anchor: Option<(f64, i64)>,
}

/// Rounds as Python's `round` does (half to even), so both implementations agree.
fn round_ns(x: f64) -> i64 {
    x.round_ties_even() as i64
}

impl Clock {
    /// `(host_ns, source)` of a frame; `now_host_ns` is used only to anchor.
    pub fn host_time(&mut self, f: &FrameFacts, now_host_ns: i64) -> (i64, TimeSource) {
        match f.domain {
            Domain::GlobalTime => match (f.sensor_timestamp_us, f.frame_timestamp_us) {
                (Some(sensor), Some(frame)) => {
                    let readout_to_mid_us = (frame - sensor) as f64;
                    (
                        round_ns(f.timestamp_ms * 1e6 - readout_to_mid_us * 1e3),
                        TimeSource::SensorMidExposure,
                    )
                }
                _ => (round_ns(f.timestamp_ms * 1e6), TimeSource::GlobalTimestamp),
            },
            Domain::SystemTime => (round_ns(f.timestamp_ms * 1e6), TimeSource::Arrival),
            Domain::HardwareClock => {
                let (ts0, host0) = *self
                    .anchor
                    .get_or_insert((f.timestamp_ms, f.arrival_host_ns.unwrap_or(now_host_ns)));
                (host0 + round_ns((f.timestamp_ms - ts0) * 1e6), TimeSource::Arrival)
            }
        }
    }
}

/// Pairs colour and depth frames within half a frame period of each other.
#[derive(Debug)]
pub struct Pairer<P> {
    tolerance_ns: i64,
    depth: usize,
    colour_pending: Vec<Timed<P>>,
    depth_pending: Vec<Timed<P>>,
    /// Frames that fell out without a partner.
    pub unpaired: u64,
}

impl<P> Pairer<P> {
    /// For `fps` frames per second, waiting at most `depth` frames per stream.
    pub fn new(fps: u16, depth: usize) -> Self {
        Pairer {
            tolerance_ns: (0.5e9 / f64::from(fps.max(1))) as i64,
            depth: depth.max(1),
            colour_pending: Vec::new(),
            depth_pending: Vec::new(),
            unpaired: 0,
        }
    }

    /// Adds a frame; returns `(colour, depth)` when it completes a pair.
    pub fn push(&mut self, timed: Timed<P>) -> Option<(Timed<P>, Timed<P>)> {
        let stream = timed.facts.stream;
        let (mine, other) = match stream {
            Stream::Colour => (&mut self.colour_pending, &mut self.depth_pending),
            Stream::Depth => (&mut self.depth_pending, &mut self.colour_pending),
        };
        let best = other
            .iter()
            .enumerate()
            .map(|(i, c)| (i, (c.host_ns - timed.host_ns).abs()))
            .filter(|(_, gap)| *gap <= self.tolerance_ns)
            .min_by_key(|(i, gap)| (*gap, *i));
        let Some((i, _)) = best else {
            mine.push(timed);
            if mine.len() > self.depth {
                mine.remove(0);
                self.unpaired += 1;
            }
            return None;
        };
        // Anything older than the partner can no longer pair.
        self.unpaired += i as u64;
        let partner = other.drain(..=i).last()?;
        let cutoff = timed.host_ns - self.tolerance_ns;
        let before = mine.len();
        mine.retain(|p| p.host_ns >= cutoff);
        self.unpaired += (before - mine.len()) as u64;
        Some(match stream {
            Stream::Colour => (timed, partner),
            Stream::Depth => (partner, timed),
        })
    }

    /// At the end: counts what never paired.
    pub fn drain(&mut self) {
        self.unpaired += (self.colour_pending.len() + self.depth_pending.len()) as u64;
        self.colour_pending.clear();
        self.depth_pending.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn facts(stream: Stream, n: u64, ms: f64) -> FrameFacts {
        FrameFacts {
            stream,
            frame_number: n,
            timestamp_ms: ms,
            domain: Domain::GlobalTime,
            sensor_timestamp_us: None,
            frame_timestamp_us: None,
            arrival_host_ns: None,
        }
    }

    #[test]
    fn mid_exposure_is_readout_less_the_metadata_gap() {
        let mut clock = Clock::default();
        let mut f = facts(Stream::Colour, 1, 1000.0);
        f.sensor_timestamp_us = Some(500);
        f.frame_timestamp_us = Some(8500);
        assert_eq!(clock.host_time(&f, 0), (992_000_000, TimeSource::SensorMidExposure));
        f.sensor_timestamp_us = None;
        assert_eq!(clock.host_time(&f, 0), (1_000_000_000, TimeSource::GlobalTimestamp));
        let mut hw = facts(Stream::Colour, 1, 50.0);
        hw.domain = Domain::HardwareClock;
        assert_eq!(clock.host_time(&hw, 7_000), (7_000, TimeSource::Arrival));
        hw.timestamp_ms = 83.5;
        assert_eq!(clock.host_time(&hw, 0), (7_000 + 33_500_000, TimeSource::Arrival));
    }

    #[test]
    fn pairs_by_time_and_counts_the_lonely() {
        let mut p = Pairer::new(30, 3);
        let mut clock = Clock::default();
        let mut push = |s, n, ms: f64| {
            let f = facts(s, n, ms);
            let (host_ns, source) = clock.host_time(&f, 0);
            p.push(Timed { facts: f, host_ns, source, payload: () })
                .map(|(c, d)| (c.facts.frame_number, d.facts.frame_number))
        };
        assert_eq!(push(Stream::Depth, 10, 0.0), None);
        assert_eq!(push(Stream::Depth, 11, 33.3), None);
        assert_eq!(push(Stream::Colour, 1, 34.0), Some((1, 11)), "the nearest partner");
        assert_eq!(push(Stream::Colour, 2, 66.7), None);
        assert_eq!(push(Stream::Depth, 12, 67.0), Some((2, 12)));
        assert_eq!(p.unpaired, 1, "depth 10 lost its chance");
    }
}
