//! The start/stop pinch of the non-interacting hand, from hand-tracking samples.
//!
//! A pinch is *closed* when the thumb and index tips are within `close_distance_m` **and**
//! the runtime's pinch strength is at least `close_strength`; it is *open* again only when
//! the tips are past `open_distance_m` **or** the strength falls below `open_strength`
//! (hysteresis: noise around one threshold cannot toggle it; samples between the two are
//! neither). A state change counts only after `debounce_ns` without a clear sample of the
//! state it leaves. One closed-then-opened gesture gives exactly one
//! [`PinchEvent::Pinched`], at the moment the closing is confirmed. Samples with the hand
//! untracked are gaps: a gap up to `dropout_ns` changes nothing; a longer gap forgets any
//! half-confirmed change, and a pinch closed before it must open and close again.

use serde::{Deserialize, Serialize};
use vrgps_protocol::{Hand, INDEX_TIP, THUMB_TIP};

/// Thresholds of the detector (the `[recording.pinch]` config table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PinchConfig {
    /// Tips closer than this (and strong enough) close the pinch, metres.
    pub close_distance_m: f32,
    /// Tips farther than this open it, metres.
    pub open_distance_m: f32,
    /// Pinch strength at or above this (and close enough) closes it.
    pub close_strength: f32,
    /// Pinch strength below this opens it.
    pub open_strength: f32,
    /// A change must hold this long, nanoseconds.
    pub debounce_ns: i64,
    /// Tracking gaps up to this long are bridged, nanoseconds.
    pub dropout_ns: i64,
}

impl Default for PinchConfig {
    fn default() -> Self {
        PinchConfig {
            close_distance_m: 0.015,
            open_distance_m: 0.035,
            close_strength: 0.8,
            open_strength: 0.5,
            debounce_ns: 60_000_000,
            dropout_ns: 300_000_000,
        }
    }
}

/// What the detector reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PinchEvent {
    /// A pinch closed (confirmed) at this headset time.
    Pinched {
        /// Headset clock, nanoseconds, of the sample that confirmed it.
        headset_ns: i64,
    },
}

/// The detector for one hand.
#[derive(Debug, Clone)]
pub struct PinchDetector {
    config: PinchConfig,
    closed: bool,
    /// A change away from `closed` seen since this time, not yet confirmed.
    candidate_since: Option<i64>,
    last_tracked_ns: Option<i64>,
    /// A long gap left the state unknown: wait for an open before the next pinch.
    must_open: bool,
}

impl PinchDetector {
    /// A detector with these thresholds, open.
    pub fn new(config: PinchConfig) -> Self {
        PinchDetector {
            config,
            closed: false,
            candidate_since: None,
            last_tracked_ns: None,
            must_open: false,
        }
    }

    /// Whether the pinch is closed now.
    pub fn is_closed(&self) -> bool {
        self.closed
    }

    /// Takes one sample of the hand at `headset_ns` (samples in time order).
    pub fn push(&mut self, headset_ns: i64, hand: &Hand) -> Option<PinchEvent> {
        let c = &self.config;
        if !hand.tracked {
            if self.last_tracked_ns.is_some_and(|t| headset_ns - t > c.dropout_ns) {
                self.candidate_since = None;
                if self.closed {
                    self.must_open = true;
                }
            }
            return None;
        }
        if self.last_tracked_ns.is_some_and(|t| headset_ns - t > c.dropout_ns) {
            self.candidate_since = None;
            if self.closed {
                self.must_open = true;
            }
        }
        self.last_tracked_ns = Some(headset_ns);
        let [tx, ty, tz] = hand.joints[THUMB_TIP].position;
        let [ix, iy, iz] = hand.joints[INDEX_TIP].position;
        let distance = ((tx - ix).powi(2) + (ty - iy).powi(2) + (tz - iz).powi(2)).sqrt();
        let clearly_closed =
            distance < c.close_distance_m && hand.pinch_strength >= c.close_strength;
        let clearly_open = distance > c.open_distance_m || hand.pinch_strength < c.open_strength;
        // Towards the other state: a clear sample starts (or continues) a candidate change,
        // a clear sample of the current state cancels it, a sample in the hysteresis band
        // between the thresholds does neither.
        let (towards, back) = if self.closed {
            (clearly_open, clearly_closed)
        } else {
            (clearly_closed, clearly_open)
        };
        if back {
            self.candidate_since = None;
            return None;
        }
        let since = self.candidate_since.or(towards.then_some(headset_ns))?;
        self.candidate_since = Some(since);
        if headset_ns - since < c.debounce_ns {
            return None;
        }
        self.candidate_since = None;
        self.closed = !self.closed;
        if !self.closed {
            self.must_open = false;
            return None;
        }
        if self.must_open {
            return None;
        }
        Some(PinchEvent::Pinched { headset_ns })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const MS: i64 = 1_000_000;

    fn hand(distance_m: f32, strength: f32, tracked: bool) -> Hand {
        let mut h = Hand { tracked, confidence: 1.0, pinch_strength: strength, ..Hand::default() };
        h.joints[THUMB_TIP].position = [0.1, 1.2, 0.3];
        h.joints[INDEX_TIP].position = [0.1 + distance_m, 1.2, 0.3];
        h
    }

    /// A trace at 60 Hz: open, closed for `hold_ms`, open again; `noise` adds jitter.
    fn trace(hold_ms: i64, noise: impl Fn(i64) -> (f32, f32)) -> Vec<(i64, Hand)> {
        (0..180)
            .map(|k| {
                let t = k * 1000 / 60 * MS;
                let closed = (1000 * MS..(1000 + hold_ms) * MS).contains(&t);
                let (dn, sn) = noise(k);
                let (d, s) = if closed { (0.008 + dn, 0.95 + sn) } else { (0.06 + dn, 0.1 + sn) };
                (t, hand(d.max(0.0), s.clamp(0.0, 1.0), true))
            })
            .collect()
    }

    fn count(samples: &[(i64, Hand)]) -> usize {
        let mut d = PinchDetector::new(PinchConfig::default());
        samples.iter().filter_map(|(t, h)| d.push(*t, h)).count()
    }

    #[test]
    fn one_clean_pinch_is_one_event() {
        assert_eq!(count(&trace(300, |_| (0.0, 0.0))), 1);
    }

    #[test]
    fn a_flicker_shorter_than_the_debounce_is_nothing() {
        assert_eq!(count(&trace(30, |_| (0.0, 0.0))), 0);
    }

    #[test]
    fn bouncing_at_the_close_threshold_gives_one_event() {
        // Closed but bouncing between 10 and 25 mm (inside the hysteresis band), strength
        // dipping to 0.6 now and then: never clearly open, so one pinch.
        let samples = trace(600, |k| if k % 3 == 0 { (0.017, -0.35) } else { (0.0, 0.0) });
        assert_eq!(count(&samples), 1);
    }

    #[test]
    fn a_short_tracking_dropout_inside_the_pinch_is_bridged() {
        let mut samples = trace(500, |_| (0.0, 0.0));
        for (t, h) in samples.iter_mut() {
            if (1100 * MS..1300 * MS).contains(t) {
                h.tracked = false;
            }
        }
        assert_eq!(count(&samples), 1);
    }

    #[test]
    fn a_long_dropout_does_not_invent_a_second_pinch() {
        let mut samples = trace(1500, |_| (0.0, 0.0));
        for (t, h) in samples.iter_mut() {
            if (1200 * MS..1800 * MS).contains(t) {
                h.tracked = false;
            }
        }
        assert_eq!(count(&samples), 1, "still closed after the gap: not a new pinch");
    }

    proptest! {
        #[test]
        fn noisy_traces_give_exactly_one_pinch(seed in any::<u64>(), hold in 150i64..900) {
            // ±4 mm and ±0.08 strength of noise on every sample, 10 % of samples dropped.
            let noise = |k: i64| {
                let h = (seed ^ k as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15);
                let a = ((h >> 20) & 0xff) as f32 / 255.0 - 0.5;
                let b = ((h >> 40) & 0xff) as f32 / 255.0 - 0.5;
                (a * 0.008, b * 0.16)
            };
            let mut samples = trace(hold, noise);
            for (k, (_, h)) in samples.iter_mut().enumerate() {
                let r = (seed.rotate_left(k as u32) ^ k as u64).wrapping_mul(0xbf58_476d_1ce4_e5b9);
                if r >> 60 == 0 && k % 7 != 0 {
                    h.tracked = false;
                }
            }
            prop_assert_eq!(count(&samples), 1);
        }
    }
}
