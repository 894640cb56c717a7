//! Simple solids for tests against points and rays: the capsules a tracked hand is made of.

use crate::math::{Point3, Real, Vec3};

/// The points within `radius_m` of the segment `a`–`b` (a frame's choice: the caller says
/// which frame `a` and `b` are in).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Capsule {
    /// Segment start.
    pub a: Point3,
    /// Segment end.
    pub b: Point3,
    /// Radius, metres.
    pub radius_m: Real,
}

impl Capsule {
    /// The point of the capsule's segment nearest `q`.
    #[inline]
    pub fn closest_point(&self, q: &Point3) -> Point3 {
        let ab = self.b - self.a;
        let len2 = ab.norm_squared();
        // A degenerate segment is a sphere about `a`.
        let s = if len2 > 0.0 { ((q - self.a).dot(&ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
        self.a + ab * s
    }

    /// Distance from `q` to the capsule's segment (not its surface), metres.
    #[inline]
    pub fn segment_distance(&self, q: &Point3) -> Real {
        (q - self.closest_point(q)).norm()
    }

    /// The capsule moved by `by`.
    pub fn translated(&self, by: &Vec3) -> Capsule {
        Capsule { a: self.a + by, b: self.b + by, radius_m: self.radius_m }
    }

    /// Whether `q` lies inside the capsule grown by `margin_m`.
    #[inline]
    pub fn contains(&self, q: &Point3, margin_m: Real) -> bool {
        self.segment_distance(q) <= self.radius_m + margin_m
    }

    /// Smallest distance between the ray from the origin along `dir` (any length, not
    /// necessarily unit; the ray is `t·dir` for `t ≥ 0`) and the capsule's segment, metres.
    #[inline]
    pub fn ray_distance(&self, dir: &Vec3) -> Real {
        // Closest points of two segments: the ray is clipped to a generous length, since a
        // camera ray beyond 100 m never matters here.
        let d1 = dir * 100.0;
        let d2 = self.b - self.a;
        let r = -self.a.coords;
        let (a, e, f) = (d1.norm_squared(), d2.norm_squared(), d2.dot(&r));
        if a <= 0.0 {
            return self.segment_distance(&Point3::origin());
        }
        let c = d1.dot(&r);
        let (s, t) = if e <= 0.0 {
            ((-c / a).clamp(0.0, 1.0), 0.0)
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s = if denom > 0.0 { ((b * f - c * e) / denom).clamp(0.0, 1.0) } else { 0.0 };
            let mut t = (b * s + f) / e;
            if t < 0.0 {
                t = 0.0;
                s = (-c / a).clamp(0.0, 1.0);
            } else if t > 1.0 {
                t = 1.0;
                s = ((b - c) / a).clamp(0.0, 1.0);
            }
            (s, t)
        };
        let on_ray = Point3::from(d1 * s);
        let on_segment = self.a + d2 * t;
        (on_ray - on_segment).norm()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn capsule() -> Capsule {
        Capsule { a: Point3::new(-0.1, 0.0, 1.0), b: Point3::new(0.1, 0.0, 1.0), radius_m: 0.02 }
    }

    #[test]
    fn segment_distance_is_to_the_nearest_point_of_the_segment() {
        let c = capsule();
        assert!((c.segment_distance(&Point3::new(0.0, 0.05, 1.0)) - 0.05).abs() < 1e-12);
        // Beyond an end: distance to that end.
        assert!((c.segment_distance(&Point3::new(0.4, 0.0, 1.4)) - 0.5).abs() < 1e-12);
        assert!(c.contains(&Point3::new(0.05, 0.015, 1.0), 0.0));
        assert!(!c.contains(&Point3::new(0.05, 0.025, 1.0), 0.0));
        assert!(c.contains(&Point3::new(0.05, 0.025, 1.0), 0.01));
    }

    #[test]
    fn ray_distance_matches_geometry() {
        let c = capsule();
        // Straight through the middle.
        assert!(c.ray_distance(&Vec3::new(0.0, 0.0, 1.0)) < 1e-12);
        // Passing 0.03 above the segment at z = 1 (the ray is almost parallel to z there).
        let d = c.ray_distance(&Vec3::new(0.0, 0.03, 1.0));
        assert!((d - 0.03 / (1.0f64 + 0.03 * 0.03).sqrt()).abs() < 1e-9, "{d}");
        // Beside the end: the nearest point is the end (0.1, 0, 1) and the ray (0.2, 0, 1).
        let d = c.ray_distance(&Vec3::new(0.2, 0.0, 1.0));
        let expected = (Vec3::new(0.1, 0.0, 1.0).cross(&Vec3::new(0.2, 0.0, 1.0))).norm()
            / Vec3::new(0.2, 0.0, 1.0).norm();
        assert!((d - expected).abs() < 1e-9, "{d} vs {expected}");
        // Pointing away: the nearest point of the ray is the origin.
        let d = c.ray_distance(&Vec3::new(0.0, 0.0, -1.0));
        assert!((d - (1.0f64 + 0.0).sqrt()).abs() < 1e-9, "{d}");
    }
}
