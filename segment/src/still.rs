//! Finding the stretches where the headset is held still, from its pose track alone.

use vrgps_geometry::{Iso3, UnitQuat, Vec3};

/// A still stretch: host times and the mean pose over its middle.
#[derive(Debug, Clone, PartialEq)]
pub struct Still {
    /// First and last host time of the stretch's middle part.
    pub from_ns: i64,
    /// See `from_ns`.
    pub to_ns: i64,
    /// The mean `world_from_headset` over it (SLAM jitter averages out).
    pub world_from_headset: Iso3,
    /// The mean's uncertainty: the poses' scatter about it over √n, metres and radians
    /// (1σ per axis; at least 10 µm and 1 µrad).
    pub sd: (f64, f64),
}

/// How still is still.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StillLimits {
    /// A window of this long is still when every pose in it is within the limits of the
    /// window's mean.
    pub window_ns: i64,
    /// Largest distance from the mean, metres.
    pub max_offset_m: f64,
    /// Largest rotation from the mean, radians.
    pub max_rotation_rad: f64,
    /// Shortest still stretch kept.
    pub min_still_ns: i64,
}

impl Default for StillLimits {
    fn default() -> Self {
        StillLimits {
            window_ns: 300_000_000,
            max_offset_m: 0.008,
            max_rotation_rad: 0.35f64.to_radians(),
            min_still_ns: 600_000_000,
        }
    }
}

/// The mean of close poses: translations averaged, rotations averaged in the tangent space
/// of the first. At least one pose.
pub(crate) fn mean_pose<'a>(poses: impl Iterator<Item = &'a Iso3> + Clone) -> Iso3 {
    let n = poses.clone().count().max(1) as f64;
    let r0 = poses.clone().next().map_or(UnitQuat::identity(), |p| p.rotation);
    let t = poses.clone().map(|p| p.translation.vector).sum::<Vec3>() / n;
    let w = poses.map(|p| (r0.inverse() * p.rotation).scaled_axis()).sum::<Vec3>() / n;
    Iso3::from_parts(t.into(), r0 * UnitQuat::from_scaled_axis(w))
}

fn mean(poses: &[(i64, Iso3)]) -> Iso3 {
    mean_pose(poses.iter().map(|(_, p)| p))
}

/// The still stretches of a pose track `(host_ns, world_from_headset)` sorted by time;
/// each is trimmed to its middle 60 % (away from the motion at its ends).
pub fn still_stretches(poses: &[(i64, Iso3)], limits: &StillLimits) -> Vec<Still> {
    let n = poses.len();
    let mut still = vec![false; n];
    let mut start = 0;
    for end in 0..n {
        while poses[end].0 - poses[start].0 > limits.window_ns {
            start += 1;
        }
        let window = &poses[start..=end];
        if poses[end].0 - poses[start].0 < limits.window_ns * 9 / 10 {
            continue;
        }
        let m = mean(window);
        let ok = window.iter().all(|(_, p)| {
            (p.translation.vector - m.translation.vector).norm() <= limits.max_offset_m
                && p.rotation.angle_to(&m.rotation) <= limits.max_rotation_rad
        });
        if ok {
            still[start..=end].iter_mut().for_each(|s| *s = true);
        }
    }
    let mut out = Vec::new();
    let mut i = 0;
    while i < n {
        if !still[i] {
            i += 1;
            continue;
        }
        let mut j = i;
        while j + 1 < n && still[j + 1] {
            j += 1;
        }
        let (t0, t1) = (poses[i].0, poses[j].0);
        if t1 - t0 >= limits.min_still_ns {
            let (a, b) = (t0 + (t1 - t0) / 5, t1 - (t1 - t0) / 5);
            let middle: Vec<(i64, Iso3)> =
                poses[i..=j].iter().filter(|(t, _)| (a..=b).contains(t)).copied().collect();
            if !middle.is_empty() {
                let m = mean(&middle);
                let k = middle.len() as f64;
                let var_t = middle
                    .iter()
                    .map(|(_, p)| (p.translation.vector - m.translation.vector).norm_squared())
                    .sum::<f64>()
                    / (3.0 * k);
                let var_r = middle
                    .iter()
                    .map(|(_, p)| p.rotation.angle_to(&m.rotation).powi(2))
                    .sum::<f64>()
                    / (3.0 * k);
                let sd = ((var_t / k).sqrt().max(1e-5), (var_r / k).sqrt().max(1e-6));
                out.push(Still { from_ns: a, to_ns: b, world_from_headset: m, sd });
            }
        }
        i = j + 1;
    }
    out
}

/// The still views of a session's messages `(received_host_ns, message)`: head poses are
/// put on the host clock through the clock fit of the session's exchanges, still stretches
/// found, and each paired with the camera frame nearest its middle. Also the colour camera
/// of the session's `CameraInfo`. Without clock exchanges nothing can be paired.
pub fn session_views(
    messages: &[(i64, vrgps_protocol::Message)],
    limits: &StillLimits,
) -> (Vec<crate::StillView>, Option<vrgps_geometry::camera::CameraModel>) {
    use vrgps_protocol::Message;
    let mut clock = vrgps_label::ClockModel::new(vrgps_label::ClockConfig::default());
    let mut camera = None;
    for (_, m) in messages {
        match m {
            Message::ClockPong(p) => {
                clock.push(p);
            }
            Message::CameraInfo(c) => {
                camera = vrgps_geometry::camera::CameraModel::from_intrinsics(&c.colour).ok()
            }
            _ => {}
        }
    }
    let Some(fit) = clock.fit() else { return (Vec::new(), camera) };
    let mut poses: Vec<(i64, Iso3)> = messages
        .iter()
        .filter_map(|(_, m)| match m {
            Message::HeadsetPose(p) => {
                let pose = vrgps_geometry::unity::pose_from_unity(p.position, p.rotation)?;
                Some((fit.to_host_ns(p.headset_ns), pose))
            }
            _ => None,
        })
        .collect();
    poses.sort_by_key(|p| p.0);
    let mut frames: Vec<&vrgps_protocol::RgbdFrame> = messages
        .iter()
        .filter_map(|(_, m)| if let Message::RgbdFrame(f) = m { Some(f) } else { None })
        .collect();
    frames.sort_by_key(|f| f.host_ns);
    let views = still_stretches(&poses, limits)
        .into_iter()
        .filter_map(|s| {
            let mid = s.from_ns + (s.to_ns - s.from_ns) / 2;
            let frame = frames
                .iter()
                .filter(|f| (s.from_ns..=s.to_ns).contains(&f.host_ns))
                .min_by_key(|f| (f.host_ns - mid).abs())?;
            Some(crate::StillView {
                world_from_headset: s.world_from_headset,
                frame: (*frame).clone(),
                pose_sd: s.sd,
            })
        })
        .collect();
    (views, camera)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_holds_with_a_move_between() {
        let mut poses = Vec::new();
        for k in 0..300 {
            let t = i64::from(k) * 10_000_000; // 100 Hz, 3 s
            let x = match k {
                0..100 => 0.0,
                100..150 => f64::from(k - 100) * 0.004, // 20 cm in 0.5 s
                _ => 0.2,
            };
            poses.push((t, Iso3::translation(x, 0.0, 0.0)));
        }
        let s = still_stretches(&poses, &StillLimits::default());
        assert_eq!(s.len(), 2, "{s:?}");
        assert!(s[0].world_from_headset.translation.vector.x.abs() < 1e-12);
        assert!((s[1].world_from_headset.translation.vector.x - 0.2).abs() < 1e-12);
        assert!(s[0].to_ns < 1_000_000_000 && s[1].from_ns > 1_500_000_000);
    }
}
