//! A real take for the storage tests: the start of a simulated session written by the
//! episode writer, as the recorder writes it.

use std::path::{Path, PathBuf};

use vrgps_sim::session::{Session, SimConfig};
use vrgps_storage::{EpisodeFacts, EpisodeWriter, WriterOptions};

/// The first `seconds` of a simulated lid session at `width`×`height`, written into `dir`
/// with `options` (every message in the order a server receives it); the finished file.
pub(crate) fn simulated_take(
    dir: &Path,
    size: (u32, u32),
    seconds: f64,
    options: &WriterOptions,
) -> PathBuf {
    simulated_take_with_late_frames(dir, size, seconds, options, &[])
}

/// [`simulated_take`] with frames that arrive late: for each `(k, delay_ns)` of `late`,
/// frame `k` (counted from 0) arrives `delay_ns` after its time.
#[allow(dead_code)] // not every test binary has one
pub(crate) fn simulated_take_with_late_frames(
    dir: &Path,
    (width, height): (u32, u32),
    seconds: f64,
    options: &WriterOptions,
    late: &[(usize, i64)],
) -> PathBuf {
    let config = SimConfig { width, height, takes: 1, ..SimConfig::default() };
    let t0 = 1_800_000_000_000_000_000i64;
    let mut session = Session::new(config, t0);
    let (mut messages, _) = session.received_messages();
    let frames =
        messages.iter_mut().filter(|(_, m)| matches!(m, vrgps_protocol::Message::RgbdFrame(_)));
    for (k, (t, _)) in frames.enumerate() {
        *t += late.iter().filter(|(at, _)| *at == k).map(|(_, delay)| delay).sum::<i64>();
    }
    // In arrival order (the clock exchanges come first in the list, each at its own time).
    messages.sort_by_key(|(t, _)| *t);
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
