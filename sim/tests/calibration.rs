//! The calibration session: every still frame shows the whole board, at 20 distinct poses.

use std::collections::BTreeSet;

use vrgps_geometry::Point3;
use vrgps_protocol::Message;
use vrgps_sim::Label;
use vrgps_sim::session::{Session, SimConfig};

#[test]
fn every_still_frame_shows_every_inner_corner_of_the_board() {
    let config = SimConfig { width: 424, height: 240, ..SimConfig::default() };
    let camera = vrgps_sim::d435_colour(424, 240);
    let mut still_poses = BTreeSet::new();
    let mut checked = 0;
    for event in Session::calibration(config, 0) {
        let (Message::RgbdFrame(frame), Some(truth)) = (&event.message, &event.truth) else {
            continue;
        };
        if truth.still != Some(true) {
            continue;
        }
        let pose = truth.world_from_camera.0.map(|v| (v * 1e6).round() as i64);
        still_poses.insert(pose);
        // Decode the labels and check each corner's pixel shows the board.
        let mut labels = Vec::with_capacity(424 * 240);
        for run in truth.label_runs.chunks(2) {
            labels.extend(std::iter::repeat_n(run[0] as u8, run[1] as usize));
        }
        let corners = truth.board_corners.as_ref().expect("calibration truth has corners");
        assert_eq!(corners.len(), 63);
        for c in corners {
            let px = camera.project(&Point3::new(c[0], c[1], c[2])).expect("in front");
            assert!(
                px[0] >= 1.0 && px[0] < 423.0 && px[1] >= 1.0 && px[1] < 239.0,
                "corner out of view: {px:?}"
            );
            let i = px[1].round() as usize * 424 + px[0].round() as usize;
            assert_eq!(
                labels[i],
                Label::Board as u8,
                "frame {}: corner pixel {px:?}",
                frame.colour_frame_number
            );
        }
        checked += 1;
    }
    assert!(checked > 500, "{checked} still frames");
    assert_eq!(still_poses.len(), 20, "20 distinct still poses");
}
