//! A real take for the storage tests: the start of a simulated session written by the
//! episode writer, as the recorder writes it.

use std::path::{Path, PathBuf};

use vrgps_sim::session::{Session, SimConfig};
use vrgps_storage::{EpisodeFacts, EpisodeWriter, WriterOptions};

/// The first `seconds` of a simulated lid session at `width`×`height`, written into `dir`
/// with `options` (every message in the order a server receives it); the finished file.
pub(crate) fn simulated_take(
    dir: &Path,
    (width, height): (u32, u32),
    seconds: f64,
    options: &WriterOptions,
) -> PathBuf {
    let config = SimConfig { width, height, takes: 1, ..SimConfig::default() };
    let t0 = 1_800_000_000_000_000_000i64;
    let mut session = Session::new(config, t0);
    let (messages, _) = session.received_messages();
    let facts = EpisodeFacts {
        episode_id: "take".into(),
        rig: "rig-1".into(),
        take: 1,
        object_id: session.object_id().into(),
        part_class: "lid".into(),
        view_index: 0,
        annotator: "sim".into(),
        camera_serial: "SIM".into(),
        headset_device: "quest".into(),
        started_host_ns: t0,
        calibration_id: String::new(),
    };
    let mut w =
        EpisodeWriter::create(dir, &facts, "{\"config\":1}", Some("{\"calibration\":1}"), options)
            .expect("create");
    let end = t0 + (seconds * 1e9) as i64;
    for (t, m) in messages.iter().filter(|(t, _)| *t < end) {
        w.write(*t, m).expect("write");
    }
    w.finish().expect("finish").path
}
