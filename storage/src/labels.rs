//! A take's GPS labels as episode channels: `/gps/labels` (one JSON `vrgps.GpsLabel` per
//! frame, at the frame's log time) and `/gps/labels/scene` (`foxglove.SceneUpdate` in the
//! camera frame, so Foxglove and Rerun draw the labels over the images).

use foxglove::Encode as _;
use vrgps_label::TakeLabels;

use crate::episode::{frames, gps_scene, topics};
use crate::recover::ExtraChannel;

/// Schema name of `/gps/labels`; `docs/labels.md` describes every field.
pub const GPS_LABEL_SCHEMA: &str = "vrgps.GpsLabel";

const GPS_LABEL_JSON_SCHEMA: &str = r#"{"type":"object","properties":{
"frame_number":{"type":"integer"},"host_ns":{"type":"integer"},
"q1":{"type":["array","null"],"items":{"type":"number"}},"q2":{"type":["array","null"],"items":{"type":"number"}},
"p":{"type":["array","null"],"items":{"type":"number"}},"m":{"type":["array","null"],"items":{"type":"number"}},
"pose":{"enum":["interpolated","extrapolated","gap","missing"]},"hand":{"enum":["interpolated","extrapolated","gap","missing"]},
"pose_degraded":{"type":"boolean"},"hand_confidence":{"type":"number"},"p_in_image":{"type":["boolean","null"]},
"world_from_camera":{"type":["array","null"]},
"axis_centre":{"enum":["mask","depth_near_part","placed",null]},"segment_confidence":{"type":["number","null"]},
"object_box":{"type":["object","null"]},"normalised":{"type":["object","null"]},
"hand_pinch":{"type":"number"},
"contact":{"type":["object","null"],"properties":{"held":{"type":"boolean"},"confidence":{"type":"number"},
"evidence":{"enum":["part_motion","pinch_only","no_hand","held_while_lost"]},"distance_mm":{"type":["number","null"]},"pinch":{"type":"number"}}},
"p_source":{"enum":["hand","carried",null]},
"p_missing":{"enum":["no_grasp","part_not_tracked","tracking_inaccurate","no_pose",null]},
"joint_deg":{"type":["number","null"]},"joint_mm":{"type":["number","null"]}}}"#;

/// The label channels of a take.
pub fn label_channels(labels: &TakeLabels) -> Vec<ExtraChannel> {
    let mut json = Vec::with_capacity(labels.frames.len());
    let mut scene = Vec::with_capacity(labels.frames.len());
    for f in &labels.frames {
        let t = f.host_ns.max(0) as u64;
        json.push((t, serde_json::to_vec(f).unwrap_or_default()));
        let mut buf = Vec::new();
        if gps_scene(f.host_ns, frames::CAMERA, f.q1, f.q2, f.p).encode(&mut buf).is_ok() {
            scene.push((t, buf));
        }
    }
    let schema = foxglove::schemas::SceneUpdate::get_schema();
    vec![
        ExtraChannel {
            topic: topics::GPS_LABELS.into(),
            schema_name: GPS_LABEL_SCHEMA.into(),
            schema_encoding: "jsonschema".into(),
            schema_data: GPS_LABEL_JSON_SCHEMA.as_bytes().to_vec(),
            message_encoding: "json".into(),
            messages: json,
        },
        ExtraChannel {
            topic: topics::GPS_LABEL_SCENE.into(),
            schema_name: schema.as_ref().map(|s| s.name.clone()).unwrap_or_default(),
            schema_encoding: schema.as_ref().map(|s| s.encoding.clone()).unwrap_or_default(),
            schema_data: schema.map(|s| s.data.into_owned()).unwrap_or_default(),
            message_encoding: foxglove::schemas::SceneUpdate::get_message_encoding(),
            messages: scene,
        },
    ]
}
