//! Samples of a track, looked up at a camera frame's host time: interpolated between the
//! two neighbours (linear for positions, slerp for rotations), and flagged, never silently
//! filled, when the neighbours are too far apart or the time is outside the track.

use vrgps_geometry::{Iso3, Point3};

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

/// Values that can be interpolated.
pub trait Lerp: Clone {
    /// The value a fraction `s` (0..=1) of the way from `self` to `other`.
    fn lerp(&self, other: &Self, s: f64) -> Self;
}

impl Lerp for Point3 {
    fn lerp(&self, other: &Self, s: f64) -> Self {
        Point3::from(self.coords.lerp(&other.coords, s))
    }
}

impl Lerp for Iso3 {
    fn lerp(&self, other: &Self, s: f64) -> Self {
        let translation = self.translation.vector.lerp(&other.translation.vector, s);
        // Slerp, with nalgebra's fallback to the first rotation for exact opposites.
        let rotation = self.rotation.try_slerp(&other.rotation, s, 1e-9).unwrap_or(self.rotation);
        Iso3::from_parts(translation.into(), rotation)
    }
}

impl Lerp for f64 {
    fn lerp(&self, other: &Self, s: f64) -> Self {
        self + (other - self) * s
    }
}

impl<A: Lerp, B: Lerp> Lerp for (A, B) {
    fn lerp(&self, other: &Self, s: f64) -> Self {
        (self.0.lerp(&other.0, s), self.1.lerp(&other.1, s))
    }
}

/// Samples `(host_ns, value)`, sorted by time.
#[derive(Debug, Clone)]
pub struct Track<T> {
    samples: Vec<(i64, T)>,
}

impl<T: Lerp> Track<T> {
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
        let frac = (t_ns - a.0) as f64 / (b.0 - a.0) as f64;
        (Some(a.1.lerp(&b.1, frac)), Fill::Interpolated)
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
