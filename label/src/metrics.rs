//! The paper's benchmark metrics (AADE, AAOE, APDE, APOE), as `docs/metrics.md` defines
//! them: points normalised into the cube [−1, 1]³ of the object's bounding box, axes as
//! undirected lines, offsets capped at 2 (the cube's side).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use vrgps_geometry::{Point3, Vec3};

/// Offsets are capped here: the side of the normalised cube (the paper's "maximum offset
/// error is 2").
pub const MAX_OFFSET: f64 = 2.0;

/// One GPS, camera frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Gps {
    /// First axis point.
    pub q1: [f64; 3],
    /// Second axis point.
    pub q2: [f64; 3],
    /// Part point.
    pub p: [f64; 3],
}

/// The object's bounding box, camera frame, metres: what normalises a sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BoundingBox {
    /// Smallest corner.
    pub min: [f64; 3],
    /// Largest corner.
    pub max: [f64; 3],
}

impl BoundingBox {
    /// The box of some points.
    pub fn of(points: &[[f64; 3]]) -> Option<BoundingBox> {
        let first = *points.first()?;
        let mut b = BoundingBox { min: first, max: first };
        for p in points {
            for (i, v) in p.iter().enumerate() {
                b.min[i] = b.min[i].min(*v);
                b.max[i] = b.max[i].max(*v);
            }
        }
        Some(b)
    }

    /// The point in normalised coordinates: the box's centre at 0, its largest half-extent
    /// scaled to 1 (so the object fits in [−1, 1]³).
    pub fn normalise(&self, p: [f64; 3]) -> Point3 {
        let centre = Vec3::from(self.min).lerp(&Vec3::from(self.max), 0.5);
        let half = (0..3).map(|i| (self.max[i] - self.min[i]) / 2.0).fold(0.0, f64::max);
        let scale = if half > 0.0 { 1.0 / half } else { 1.0 };
        Point3::from((Vec3::from(p) - centre) * scale)
    }
}

/// A ground-truth sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthSample {
    /// Sample id (predictions are matched by it).
    pub id: String,
    /// Category (part class, or the benchmark's object category).
    pub category: String,
    /// `revolute` or `prismatic`.
    pub joint: Joint,
    /// The true GPS.
    #[serde(flatten)]
    pub gps: Gps,
    /// The object's bounding box.
    pub bbox: BoundingBox,
}

/// A prediction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    /// The sample it predicts.
    pub id: String,
    /// The predicted GPS.
    #[serde(flatten)]
    pub gps: Gps,
}

/// Joint type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Joint {
    /// Rotation about the axis.
    Revolute,
    /// Translation along the axis.
    Prismatic,
}

/// The errors of one prediction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SampleErrors {
    /// Axis direction error, degrees, 0–90 (axes are undirected lines).
    pub axis_direction_deg: f64,
    /// Axis offset: distance between the two axis lines, normalised, at most 2.
    pub axis_offset: f64,
    /// Revolute: angle between the planes through the true axis and each p, degrees, 0–180.
    pub part_direction_deg: Option<f64>,
    /// Prismatic: distance between p's planes across the true axis, normalised, at most 2.
    pub part_offset: Option<f64>,
}

fn direction(a: &Point3, b: &Point3) -> Option<Vec3> {
    (b - a).try_normalize(1e-12)
}

/// The distance between the lines through `a` along `u` and through `b` along `v`.
pub fn line_distance(a: &Point3, u: &Vec3, b: &Point3, v: &Vec3) -> f64 {
    let w = b - a;
    let n = u.cross(v);
    if n.norm() < 1e-9 {
        // Parallel: the distance from b to the first line.
        w.cross(u).norm() / u.norm()
    } else {
        w.dot(&n).abs() / n.norm()
    }
}

/// The errors of `prediction` against `truth`, both normalised by the truth's box.
/// `None` when either axis has no direction (q1 = q2).
pub fn sample_errors(truth: &TruthSample, prediction: &Gps) -> Option<SampleErrors> {
    let n = |p: [f64; 3]| truth.bbox.normalise(p);
    let (tq1, tq2, tp) = (n(truth.gps.q1), n(truth.gps.q2), n(truth.gps.p));
    let (pq1, pq2, pp) = (n(prediction.q1), n(prediction.q2), n(prediction.p));
    let (tu, pu) = (direction(&tq1, &tq2)?, direction(&pq1, &pq2)?);
    let axis_direction_deg = tu.dot(&pu).abs().clamp(0.0, 1.0).acos().to_degrees();
    let axis_offset = line_distance(&tq1, &tu, &pq1, &pu).min(MAX_OFFSET);
    let (part_direction_deg, part_offset) = match truth.joint {
        Joint::Revolute => {
            // The paper's L_pd: the angle between (q2 − q1) × p and (q2 − q1) × p̂, both about
            // the true axis, p taken from q1 (the paper's motion equation writes points from
            // the axis's anchor q). The predicted axis does not enter: a shifted axis with
            // the right p costs nothing here (AAOE scores the shift).
            let normal = |p: &Point3| tu.cross(&(p - tq1)).try_normalize(1e-12);
            let angle = match (normal(&tp), normal(&pp)) {
                (Some(a), Some(b)) => a.dot(&b).clamp(-1.0, 1.0).acos().to_degrees(),
                // p on the axis: no direction, the worst error.
                _ => 180.0,
            };
            (Some(angle), None)
        }
        Joint::Prismatic => (None, Some((pp - tp).dot(&tu).abs().min(MAX_OFFSET))),
    };
    Some(SampleErrors { axis_direction_deg, axis_offset, part_direction_deg, part_offset })
}

/// Averages of one category.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CategoryMetrics {
    /// Samples with a prediction.
    pub count: usize,
    /// Ground-truth samples without a usable prediction (missing, or q1 = q2): they count
    /// as the worst error.
    pub missing: usize,
    /// Average axis direction error, degrees.
    pub aade: f64,
    /// Average axis offset error (normalised).
    pub aaoe: f64,
    /// Average part direction error, degrees (revolute samples).
    pub apde: Option<f64>,
    /// Average part offset error (normalised; prismatic samples).
    pub apoe: Option<f64>,
}

/// The metrics per category (and `all`) of `predictions` against `truth`.
pub fn evaluate(
    truth: &[TruthSample],
    predictions: &[Prediction],
) -> BTreeMap<String, CategoryMetrics> {
    let by_id: BTreeMap<&str, &Gps> = predictions.iter().map(|p| (p.id.as_str(), &p.gps)).collect();
    let mut groups: BTreeMap<String, Vec<(Joint, Option<SampleErrors>)>> = BTreeMap::new();
    for t in truth {
        let e = by_id.get(t.id.as_str()).and_then(|g| sample_errors(t, g));
        groups.entry(t.category.clone()).or_default().push((t.joint, e));
        groups.entry("all".into()).or_default().push((t.joint, e));
    }
    groups
        .into_iter()
        .map(|(category, errors)| {
            let mean =
                |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
            // A missing prediction costs the worst error of each metric.
            let worst = SampleErrors {
                axis_direction_deg: 90.0,
                axis_offset: MAX_OFFSET,
                part_direction_deg: Some(180.0),
                part_offset: Some(MAX_OFFSET),
            };
            let missing = errors.iter().filter(|(_, e)| e.is_none()).count();
            let all: Vec<(Joint, SampleErrors)> =
                errors.iter().map(|(j, e)| (*j, e.unwrap_or(worst))).collect();
            let of = |joint: Joint, f: fn(&SampleErrors) -> Option<f64>| {
                mean(all.iter().filter(|(j, _)| *j == joint).filter_map(|(_, e)| f(e)).collect())
            };
            let metrics = CategoryMetrics {
                count: errors.len() - missing,
                missing,
                aade: mean(all.iter().map(|(_, e)| e.axis_direction_deg).collect())
                    .unwrap_or(f64::NAN),
                aaoe: mean(all.iter().map(|(_, e)| e.axis_offset).collect()).unwrap_or(f64::NAN),
                apde: of(Joint::Revolute, |e| e.part_direction_deg),
                apoe: of(Joint::Prismatic, |e| e.part_offset),
            };
            (category, metrics)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 2 × 2 × 2 box centred on the origin: normalised coordinates equal metres.
    const BOX: BoundingBox = BoundingBox { min: [-1.0; 3], max: [1.0; 3] };

    fn truth(joint: Joint, gps: Gps) -> TruthSample {
        TruthSample { id: "a".into(), category: "lid".into(), joint, gps, bbox: BOX }
    }

    const Z_AXIS: Gps = Gps { q1: [0.0, 0.0, 0.0], q2: [0.0, 0.0, 1.0], p: [0.5, 0.0, 0.5] };

    #[test]
    fn identical_gps_has_no_error() {
        let e = sample_errors(&truth(Joint::Revolute, Z_AXIS), &Z_AXIS).expect("errors");
        assert_eq!(
            (e.axis_direction_deg, e.axis_offset, e.part_direction_deg),
            (0.0, 0.0, Some(0.0))
        );
    }

    #[test]
    fn a_flipped_axis_is_the_same_line() {
        let flipped = Gps { q1: Z_AXIS.q2, q2: Z_AXIS.q1, ..Z_AXIS };
        let e = sample_errors(&truth(Joint::Revolute, Z_AXIS), &flipped).expect("errors");
        assert!(e.axis_direction_deg.abs() < 1e-9 && e.axis_offset.abs() < 1e-12);
        // p's direction from the axis is unchanged.
        assert!(e.part_direction_deg.expect("revolute") < 1e-6);
    }

    #[test]
    fn a_parallel_axis_is_off_by_its_distance() {
        // Moved 0.3 along x and 0.4 along y: 0.5 away, same direction.
        let moved = Gps { q1: [0.3, 0.4, 0.2], q2: [0.3, 0.4, 0.9], p: [0.8, 0.4, 0.5] };
        let e = sample_errors(&truth(Joint::Revolute, Z_AXIS), &moved).expect("errors");
        assert!((e.axis_offset - 0.5).abs() < 1e-12, "{}", e.axis_offset);
        assert!(e.axis_direction_deg.abs() < 1e-9);
        // p = (0.8, 0.4) from the true axis, against the truth's (0.5, 0): atan(0.5) off.
        let expected = 0.5f64.atan().to_degrees();
        assert!((e.part_direction_deg.expect("revolute") - expected).abs() < 1e-9);
    }

    #[test]
    fn skew_axes_are_off_by_their_common_perpendicular() {
        // A line along x through (0, 0.25, 0.7) against the z axis: perpendicular, and their
        // common perpendicular runs along y with length 0.25.
        let skew = Gps { q1: [0.0, 0.25, 0.7], q2: [1.0, 0.25, 0.7], p: [0.0, 1.0, 0.7] };
        let e = sample_errors(&truth(Joint::Revolute, Z_AXIS), &skew).expect("errors");
        assert!((e.axis_direction_deg - 90.0).abs() < 1e-9);
        assert!((e.axis_offset - 0.25).abs() < 1e-12, "{}", e.axis_offset);
    }

    #[test]
    fn offsets_are_capped_and_normalised_by_the_box() {
        let far = Gps { q1: [9.0, 0.0, 0.0], q2: [9.0, 0.0, 1.0], p: [9.5, 0.0, 0.5] };
        let e = sample_errors(&truth(Joint::Revolute, Z_AXIS), &far).expect("errors");
        assert_eq!(e.axis_offset, MAX_OFFSET);
        // A box twice as large halves the offset.
        let mut t = truth(Joint::Revolute, Z_AXIS);
        t.bbox = BoundingBox { min: [-2.0; 3], max: [2.0; 3] };
        let moved = Gps { q1: [0.6, 0.0, 0.0], q2: [0.6, 0.0, 1.0], p: [1.1, 0.0, 0.5] };
        assert!((sample_errors(&t, &moved).expect("errors").axis_offset - 0.3).abs() < 1e-12);
    }

    #[test]
    fn prismatic_part_offset_is_along_the_axis() {
        let drawer = Gps { q1: [0.0, 0.0, 0.0], q2: [0.0, 0.0, 1.0], p: [0.2, 0.1, 0.4] };
        let pred = Gps { p: [0.9, -0.3, 0.55], ..drawer };
        let e = sample_errors(&truth(Joint::Prismatic, drawer), &pred).expect("errors");
        assert!((e.part_offset.expect("prismatic") - 0.15).abs() < 1e-12);
        assert_eq!(e.part_direction_deg, None);
    }

    /// The paper's L_pd measures p about the true axis: an axis moved 0.05 sideways with
    /// the right p costs no part direction (about its own axis, p would be atan(0.05 / 0.2)
    /// = 14.04° off).
    #[test]
    fn part_direction_is_measured_about_the_true_axis() {
        let near = Gps { p: [0.2, 0.0, 0.5], ..Z_AXIS };
        let shifted = Gps { q1: [0.0, 0.05, 0.0], q2: [0.0, 0.05, 1.0], p: [0.2, 0.0, 0.5] };
        let e = sample_errors(&truth(Joint::Revolute, near), &shifted).expect("errors");
        assert!(e.part_direction_deg.expect("revolute").abs() < 1e-9);
        assert!((e.axis_offset - 0.05).abs() < 1e-12);
        // p turned 45° about the true axis, and moved along it (which L_pd ignores).
        let turned = Gps { p: [0.2, 0.2, 0.9], ..Z_AXIS };
        let e = sample_errors(&truth(Joint::Revolute, near), &turned).expect("errors");
        assert!((e.part_direction_deg.expect("revolute") - 45.0).abs() < 1e-9);
    }

    #[test]
    fn a_part_point_on_the_other_side_is_180_degrees_off() {
        let other = Gps { p: [-0.5, 0.0, 0.5], ..Z_AXIS };
        let e = sample_errors(&truth(Joint::Revolute, Z_AXIS), &other).expect("errors");
        assert!((e.part_direction_deg.expect("revolute") - 180.0).abs() < 1e-6);
    }

    #[test]
    fn categories_average_and_missing_predictions_count_as_worst() {
        let truths = vec![
            TruthSample { id: "a".into(), ..truth(Joint::Revolute, Z_AXIS) },
            TruthSample { id: "b".into(), ..truth(Joint::Revolute, Z_AXIS) },
        ];
        let predictions = vec![Prediction { id: "a".into(), gps: Z_AXIS }];
        let m = evaluate(&truths, &predictions);
        let lid = &m["lid"];
        assert_eq!((lid.count, lid.missing), (1, 1));
        assert!((lid.aade - 45.0).abs() < 1e-9 && (lid.aaoe - 1.0).abs() < 1e-9);
        assert_eq!(lid.apde, Some(90.0));
        assert_eq!(lid.apoe, None);
        assert_eq!(m["all"].count, 1);
    }
}
