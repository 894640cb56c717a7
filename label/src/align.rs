//! Samples of a track, looked up at a camera frame's host time: interpolated between the
//! two neighbours (positions by a Catmull–Rom cubic through them and the samples on either
//! side, which follows curved and accelerating motion far better than a straight line;
//! rotations by slerp), and flagged, never silently filled, when the neighbours are too far
//! apart or the time is outside the track.

use vrgps_geometry::{Iso3, Point3, Vec3};

/// How a value at a frame time was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Fill {
    /// Between two samples no further apart than the allowed gap.
    Interpolated,
    /// Outside the track by at most the allowed extrapolation: the nearest sample, flagged.
    Extrapolated,
    /// The neighbours are further apart than the allowed gap: no value.
    Gap,
    /// No sample near enough: no value.
    Missing,
}

/// Limits of [`Track::at`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Largest interval between two samples to interpolate across, nanoseconds.
    pub max_gap_ns: i64,
    /// Furthest outside the track to use its end sample, nanoseconds.
    pub max_extrapolation_ns: i64,
}

/// Four samples around a time: `at[1] <= t <= at[2]`; `at[0]` and `at[3]` are the outer
/// neighbours (equal to the inner ones at the ends of a track or across a gap).
#[derive(Debug, Clone, Copy)]
pub struct Around<'a, T> {
    /// The sample times.
    pub at: [i64; 4],
    /// The values.
    pub values: [&'a T; 4],
    /// The fraction of the way from `at[1]` to `at[2]`.
    pub s: f64,
}

impl<'a, T> Around<'a, T> {
    /// Hermite basis `(h00, h10, h01, h11)` at `s`.
    fn hermite(&self) -> (f64, f64, f64, f64) {
        let s = self.s;
        let (s2, s3) = (s * s, s * s * s);
        (2.0 * s3 - 3.0 * s2 + 1.0, s3 - 2.0 * s2 + s, -2.0 * s3 + 3.0 * s2, s3 - s2)
    }

    /// The inner interval over the chord `from..to`: scales a chord into a tangent per
    /// unit of `s`.
    fn tangent_scale(&self, from: usize, to: usize) -> f64 {
        let span = (self.at[to] - self.at[from]) as f64;
        if span <= 0.0 { 0.0 } else { (self.at[2] - self.at[1]) as f64 / span }
    }

    /// The same times with other values.
    fn with<U>(&self, values: [&'a U; 4]) -> Around<'a, U> {
        Around { at: self.at, values, s: self.s }
    }
}

/// Values that can be interpolated.
pub trait Interpolate: Clone {
    /// The value at `around.s` between `values[1]` and `values[2]`.
    fn interpolate(around: &Around<'_, Self>) -> Self;
}

/// Non-uniform Catmull–Rom: a cubic through the inner samples with chord tangents.
fn catmull_rom(around: &Around<'_, Vec3>) -> Vec3 {
    let [p0, p1, p2, p3] = around.values;
    let m1 = (p2 - p0) * around.tangent_scale(0, 2);
    let m2 = (p3 - p1) * around.tangent_scale(1, 3);
    let (h00, h10, h01, h11) = around.hermite();
    p1 * h00 + m1 * h10 + p2 * h01 + m2 * h11
}

impl Interpolate for Point3 {
    fn interpolate(around: &Around<'_, Self>) -> Self {
        Point3::from(catmull_rom(&around.with(around.values.map(|p| &p.coords))))
    }
}

impl Interpolate for Iso3 {
    fn interpolate(around: &Around<'_, Self>) -> Self {
        let translation = catmull_rom(&around.with(around.values.map(|p| &p.translation.vector)));
        let (a, b) = (around.values[1].rotation, around.values[2].rotation);
        // Slerp, with nalgebra's fallback to the first rotation for exact opposites.
        let rotation = a.try_slerp(&b, around.s, 1e-9).unwrap_or(a);
        Iso3::from_parts(translation.into(), rotation)
    }
}

impl Interpolate for f64 {
    /// Linear: confidences and flags stay within their neighbours' range.
    fn interpolate(around: &Around<'_, Self>) -> Self {
        let (a, b) = (around.values[1], around.values[2]);
        a + (b - a) * around.s
    }
}

impl<A: Interpolate, B: Interpolate> Interpolate for (A, B) {
    fn interpolate(around: &Around<'_, Self>) -> Self {
        let a = A::interpolate(&around.with(around.values.map(|v| &v.0)));
        let b = B::interpolate(&around.with(around.values.map(|v| &v.1)));
        (a, b)
    }
}

/// The sample at `j` when it exists and is within `gap` of `inner`, else `inner`.
fn outer<'a, T>(
    s: &'a [(i64, T)],
    j: Option<usize>,
    inner: &'a (i64, T),
    gap: i64,
) -> &'a (i64, T) {
    match j.and_then(|j| s.get(j)) {
        Some(o) if (o.0 - inner.0).abs() <= gap => o,
        _ => inner,
    }
}

/// Samples `(host_ns, value)`, sorted by time.
#[derive(Debug, Clone)]
pub struct Track<T> {
    samples: Vec<(i64, T)>,
}

impl<T: Interpolate> Track<T> {
    /// A track from samples in any order (equal times keep the later one).
    pub fn new(mut samples: Vec<(i64, T)>) -> Track<T> {
        samples.sort_by_key(|s| s.0);
        samples.dedup_by(|later, earlier| {
            if later.0 == earlier.0 {
                std::mem::swap(later, earlier);
                true
            } else {
                false
            }
        });
        Track { samples }
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// No samples.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The samples.
    pub fn samples(&self) -> &[(i64, T)] {
        &self.samples
    }

    /// The value at `t_ns` and how it was obtained.
    pub fn at(&self, t_ns: i64, limits: Limits) -> (Option<T>, Fill) {
        let s = &self.samples;
        let Some(first) = s.first() else { return (None, Fill::Missing) };
        let last = &s[s.len() - 1];
        if t_ns < first.0 || t_ns > last.0 {
            let end = if t_ns < first.0 { first } else { last };
            return if (t_ns - end.0).abs() <= limits.max_extrapolation_ns {
                (Some(end.1.clone()), Fill::Extrapolated)
            } else {
                (None, Fill::Missing)
            };
        }
        // First sample at or after t.
        let i = s.partition_point(|(t, _)| *t < t_ns);
        if s[i].0 == t_ns {
            return (Some(s[i].1.clone()), Fill::Interpolated);
        }
        let (a, b) = (&s[i - 1], &s[i]);
        if b.0 - a.0 > limits.max_gap_ns {
            return (None, Fill::Gap);
        }
        // The outer neighbours, where they exist and are not across a gap.
        let gap = limits.max_gap_ns;
        let (before, after) = (outer(s, i.checked_sub(2), a, gap), outer(s, Some(i + 1), b, gap));
        let around = Around {
            at: [before.0, a.0, b.0, after.0],
            values: [&before.1, &a.1, &b.1, &after.1],
            s: (t_ns - a.0) as f64 / (b.0 - a.0) as f64,
        };
        (Some(T::interpolate(&around)), Fill::Interpolated)
    }

    /// The latest sample at or before `t_ns` (what a tool without interpolation uses).
    pub fn latest(&self, t_ns: i64) -> Option<&T> {
        let i = self.samples.partition_point(|(t, _)| *t <= t_ns);
        i.checked_sub(1).map(|i| &self.samples[i].1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vrgps_geometry::{UnitQuat, Vec3};

    const LIMITS: Limits = Limits { max_gap_ns: 100, max_extrapolation_ns: 10 };

    #[test]
    fn positions_interpolate_linearly_and_rotations_by_slerp() {
        let a = Iso3::from_parts(Vec3::new(0.0, 0.0, 0.0).into(), UnitQuat::identity());
        let b = Iso3::from_parts(
            Vec3::new(1.0, 2.0, 0.0).into(),
            UnitQuat::from_axis_angle(&Vec3::z_axis(), 1.0),
        );
        let track = Track::new(vec![(100, b), (0, a)]);
        let (v, fill) = track.at(25, LIMITS);
        let v = v.expect("value");
        assert_eq!(fill, Fill::Interpolated);
        assert!((v.translation.vector - Vec3::new(0.25, 0.5, 0.0)).norm() < 1e-12);
        assert!((v.rotation.angle() - 0.25).abs() < 1e-12);
    }

    #[test]
    fn the_cubic_follows_accelerating_motion_far_better_than_a_line() {
        // x = t², unevenly sampled.
        let track = Track::new(
            [0i64, 10, 25, 40, 50].map(|t| (t, Point3::new((t * t) as f64, 0.0, 0.0))).to_vec(),
        );
        let limits = Limits { max_gap_ns: 100, max_extrapolation_ns: 0 };
        let cubic = track.at(30, limits).0.expect("value").x;
        let line = 625.0 + (1600.0 - 625.0) / 3.0;
        assert!(
            (cubic - 900.0).abs() < (line - 900.0f64).abs() / 4.0,
            "cubic {cubic}, line {line}"
        );
        // Exact at the samples, and linear data stays linear.
        assert_eq!(track.at(25, limits).0.expect("value").x, 625.0);
        let straight =
            Track::new([0i64, 10, 25, 40].map(|t| (t, Point3::new(t as f64, 0.0, 0.0))).to_vec());
        assert!((straight.at(17, limits).0.expect("value").x - 17.0).abs() < 1e-9);
    }

    #[test]
    fn gaps_and_ends_are_flagged() {
        let track = Track::new(vec![(0, 0.0), (50, 1.0), (300, 2.0)]);
        assert_eq!(track.at(100, LIMITS), (None, Fill::Gap));
        assert_eq!(track.at(305, LIMITS), (Some(2.0), Fill::Extrapolated));
        assert_eq!(track.at(-11, LIMITS), (None, Fill::Missing));
        assert_eq!(track.at(50, LIMITS), (Some(1.0), Fill::Interpolated));
        assert_eq!(Track::<f64>::new(vec![]).at(0, LIMITS), (None, Fill::Missing));
        assert_eq!(track.latest(299), Some(&1.0));
        assert_eq!(track.latest(-1), None);
    }
}
