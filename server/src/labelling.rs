//! The labelling stage: after a take is written, its file is read back, labelled
//! (`vrgps-label`), and rewritten with the label channels; the catalog gets the new size,
//! hash and a label summary. It runs on its own thread, fed by a bounded channel, with its
//! own catalog connection. `vrgps relabel` runs the same [`label_episode`].

use std::path::{Path, PathBuf};
use std::sync::mpsc;

use std::collections::HashMap;

use serde::Serialize;
use vrgps_geometry::{CameraModel, Iso3};
use vrgps_label::{
    ClockFit, Fill, LabelConfig, Labeller, MotionConfig, MotionSummary, QaLimits, QaReport,
    TakeFacts, TakeLabels, Timing, apply_segments, assess,
};
use vrgps_protocol::{Handedness, Message, PartClass, RgbdFrame};
use vrgps_segment::{GeometricSegmenter, SegmentConfig, Segmenter, TakeCamera, mask_runs};
use vrgps_storage::{Catalog, LabelRecord, SegmentFrame, StorageError, TakeFile};

use crate::config::{LabelsConfig, SegmentSettings};

/// The takes waiting for the labeller or being labelled, in order, each with when it was
/// handed over: what `/metrics` says of how far behind labelling is. Shared by the writer
/// thread (which hands takes over) and the labeller (which finishes them).
#[derive(Debug)]
pub struct LabelBacklog {
    waiting: std::sync::Mutex<std::collections::VecDeque<(String, std::time::Instant)>>,
    /// Seconds from hand-over to labels in the catalog, per take.
    delays: prometheus_client::metrics::histogram::Histogram,
}

impl LabelBacklog {
    /// A backlog whose delays go into `delays`.
    pub fn new(delays: prometheus_client::metrics::histogram::Histogram) -> LabelBacklog {
        LabelBacklog { waiting: Default::default(), delays }
    }

    /// The take `id` is waiting to be labelled from now.
    pub fn queued(&self, id: &str) {
        if let Ok(mut w) = self.waiting.lock() {
            w.push_back((id.to_owned(), std::time::Instant::now()));
        }
    }

    /// The take `id` is labelled (or given up on): it waits no more.
    pub fn done(&self, id: &str) {
        let Ok(mut w) = self.waiting.lock() else { return };
        if let Some(i) = w.iter().position(|(e, _)| e == id)
            && let Some((_, since)) = w.remove(i)
        {
            self.delays.observe(since.elapsed().as_secs_f64());
        }
    }

    /// Takes waiting or being labelled, and how long the longest of them has waited.
    pub fn state(&self) -> (usize, std::time::Duration) {
        let Ok(w) = self.waiting.lock() else { return (0, std::time::Duration::ZERO) };
        let behind = w.iter().map(|(_, since)| since.elapsed()).max().unwrap_or_default();
        (w.len(), behind)
    }
}

/// How takes are segmented.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentPlan {
    /// The geometric segmenter's settings.
    pub config: SegmentConfig,
    /// Threads a take's frames are split over.
    pub threads: usize,
    /// Frames wider than this are segmented at a whole fraction of their size (0: full).
    pub max_width_px: u32,
}

impl SegmentPlan {
    /// From the `[segment]` table: `None` when segmentation is off.
    pub fn from_config(c: &SegmentSettings) -> Option<SegmentPlan> {
        c.enabled.then_some(SegmentPlan {
            config: c.geometric,
            threads: c.threads.max(1),
            max_width_px: c.max_width_px,
        })
    }
}

/// How episodes are labelled.
#[derive(Debug, Clone)]
pub struct LabelSettings {
    /// The labeller's settings.
    pub config: LabelConfig,
    /// The calibration.
    pub camera_from_headset: Iso3,
    /// Where the calibration came from (`config` until calibrations are stored).
    pub calibration_source: String,
    /// Limits of the quality checks.
    pub qa: QaLimits,
    /// Label with `camera_from_headset` even when the take's file names its own
    /// calibration (relabelling after a new calibration).
    pub override_file_calibration: bool,
    /// Segmentation, when on.
    pub segment: Option<SegmentPlan>,
    /// Threads the tracker's scoring of a take's frames is split over (`[segment]
    /// threads`, the machine's cores).
    pub threads: usize,
}

impl LabelSettings {
    /// From the `[labels]` and `[segment]` tables.
    pub fn from_config(config: &crate::config::Config) -> LabelSettings {
        let c: &LabelsConfig = &config.labels;
        LabelSettings {
            config: c.label_config(),
            camera_from_headset: c.camera_from_headset(),
            calibration_source: "config [labels] camera_from_headset".into(),
            qa: QaLimits::default(),
            override_file_calibration: false,
            segment: SegmentPlan::from_config(&config.segment),
            threads: config.segment.threads.max(1),
        }
    }
}

/// What labelling an episode gave, as stored in the catalog's `label_summary`.
#[derive(Debug, Clone, Serialize)]
pub struct LabelSummary {
    /// Frames in the file.
    pub frames: usize,
    /// Frames with q1, q2 and p.
    pub labelled: usize,
    /// Frames whose head pose was in a gap, extrapolated or missing.
    pub pose_not_interpolated: usize,
    /// Frames whose hand was in a gap, extrapolated or missing.
    pub hand_not_interpolated: usize,
    /// Frames with p outside the image or behind the camera.
    pub p_outside_image: usize,
    /// Camera frames missing from the take (gaps in the frame numbers).
    pub dropped_frames: u64,
    /// The clock fit: host minus headset (ms), rate (ppm), uncertainty (ms), exchanges.
    pub clock: Option<ClockSummary>,
    /// The calibration used.
    pub calibration: String,
    /// The axis is prismatic.
    pub prismatic: bool,
    /// What segmentation found (none when it is off).
    pub segmentation: Option<SegmentationSummary>,
    /// The moving part followed through the take: frames held, carried, without p (per
    /// reason), the tracking's measured accuracy (`label/src/motion.rs`).
    pub motion: Option<MotionSummary>,
    /// The quality checks and score.
    pub qa: QaReport,
}

/// A take's segmentation in numbers.
#[derive(Debug, Clone, Default, Serialize)]
pub struct SegmentationSummary {
    /// Frames segmented.
    pub frames: usize,
    /// Frames whose mask came out empty.
    pub empty: usize,
    /// Median confidence.
    pub median_confidence: f32,
    /// Prismatic parts: frames whose axis passes through the mask's part centre.
    pub part_centres: usize,
    /// How often each flag was raised.
    pub flags: std::collections::BTreeMap<String, usize>,
}

impl SegmentationSummary {
    fn of(frames: &[SegmentFrame]) -> SegmentationSummary {
        let mut confidences: Vec<f32> = frames.iter().map(|f| f.confidence).collect();
        confidences.sort_by(f32::total_cmp);
        let mut flags = std::collections::BTreeMap::new();
        for f in frames.iter().flat_map(|f| &f.flags) {
            *flags.entry(f.clone()).or_insert(0) += 1;
        }
        SegmentationSummary {
            frames: frames.len(),
            empty: frames.iter().filter(|f| f.pixels == 0).count(),
            median_confidence: confidences.get(confidences.len() / 2).copied().unwrap_or(0.0),
            part_centres: frames.iter().filter(|f| f.part_centre.is_some()).count(),
            flags,
        }
    }
}

impl LabelSummary {
    /// The catalog's fields for this summary of a file of `size_bytes` hashing to `sha256`.
    pub fn record<'a>(
        &self,
        size_bytes: u64,
        sha256: &'a str,
        json: &'a str,
        flags: &'a str,
    ) -> LabelRecord<'a> {
        LabelRecord {
            size_bytes,
            sha256,
            summary_json: json,
            labelled_ns: vrgps_transport::host_now_ns(),
            qa_score: self.qa.score,
            qa_flags: flags,
            dropped_frames: self.dropped_frames,
        }
    }
}

/// A clock fit in units people read.
#[derive(Debug, Clone, Serialize)]
pub struct ClockSummary {
    /// Host minus headset at the fit's centre, milliseconds.
    pub offset_ms: f64,
    /// Rate error, parts per million.
    pub rate_ppm: f64,
    /// Uncertainty, milliseconds: a bound on the fit's error within the exchanges' span
    /// (`label/src/clock.rs`).
    pub uncertainty_ms: f64,
    /// Half the range of rates the exchanges allow, parts per million.
    pub rate_bound_ppm: f64,
    /// Headset time from the first exchange used to the last, seconds.
    pub span_s: f64,
    /// How far the exchanges had to be widened to agree on one line, milliseconds (0 when
    /// they agree).
    pub slack_ms: f64,
    /// The quickest exchange's round trip, milliseconds.
    pub min_delay_ms: f64,
    /// The fit exactly: headset time it is centred on and host minus headset there, ns.
    pub reference_headset_ns: i64,
    /// See `reference_headset_ns`.
    pub offset_ns: i64,
    /// Exchanges used and received.
    pub used: usize,
    /// See `used`.
    pub received: usize,
}

impl From<ClockFit> for ClockSummary {
    fn from(f: ClockFit) -> Self {
        ClockSummary {
            offset_ms: f.offset_ns as f64 * 1e-6,
            rate_ppm: f.rate * 1e6,
            uncertainty_ms: f.uncertainty_ns() * 1e-6,
            rate_bound_ppm: f.rate_bound * 1e6,
            span_s: (f.last_headset_ns - f.first_headset_ns) as f64 * 1e-9,
            slack_ms: f.slack_ns * 1e-6,
            min_delay_ms: f.min_delay_ns * 1e-6,
            reference_headset_ns: f.reference_headset_ns,
            offset_ns: f.offset_ns,
            used: f.used,
            received: f.received,
        }
    }
}

fn summarise(labels: &TakeLabels, settings: &LabelSettings) -> LabelSummary {
    let f = &labels.frames;
    LabelSummary {
        frames: f.len(),
        labelled: f.iter().filter(|l| l.q1.is_some() && l.q2.is_some() && l.p.is_some()).count(),
        pose_not_interpolated: f.iter().filter(|l| l.pose != Fill::Interpolated).count(),
        hand_not_interpolated: f.iter().filter(|l| l.hand != Fill::Interpolated).count(),
        p_outside_image: f.iter().filter(|l| l.p_in_image == Some(false)).count(),
        dropped_frames: vrgps_label::qa::dropped_frames(f.iter().map(|l| l.frame_number)),
        clock: labels.clock.map(ClockSummary::from),
        calibration: settings.calibration_source.clone(),
        prismatic: labels.prismatic,
        segmentation: None,
        motion: None,
        qa: assess(labels, &settings.qa),
    }
}

/// Labels the episode at `path` and rewrites it with the label channels (reading it
/// once). Returns the new size, SHA-256 and the summary.
pub fn label_episode(
    path: &Path,
    settings: &LabelSettings,
) -> Result<(u64, String, LabelSummary), StorageError> {
    let started = std::time::Instant::now();
    let mut inner = std::time::Duration::ZERO;
    let out = vrgps_storage::amend_take(path, |take| {
        let t = std::time::Instant::now();
        let (labels, segments, summary) = label_take(path, take, settings)?;
        inner = t.elapsed();
        let mut channels = vrgps_storage::label_channels(&labels);
        if !segments.is_empty() {
            channels.extend(vrgps_storage::segment_channels(&segments));
        }
        Ok((channels, summary))
    });
    tracing::debug!(
        file = %path.display(),
        label_s = inner.as_secs_f64(),
        read_write_s = (started.elapsed() - inner).as_secs_f64(),
        "labelling time"
    );
    let amended = out?;
    match &amended.resorted_because {
        // The slow path, and why: a camera link that often lags past the writer's hold
        // shows here.
        Some(why) => tracing::info!(file = %path.display(), why, "every message re-sorted"),
        None => tracing::debug!(file = %path.display(), "the recorded chunks copied whole"),
    }
    Ok((amended.size_bytes, amended.sha256, amended.out))
}

/// The labels and summary of a take read from `path`.
fn label_take(
    path: &Path,
    take: &TakeFile,
    settings: &LabelSettings,
) -> Result<(TakeLabels, Vec<SegmentFrame>, LabelSummary), StorageError> {
    let unreadable =
        |reason: String| StorageError::Unreadable { path: path.display().to_string(), reason };
    let class_name = take.facts.get("part_class").map(String::as_str).unwrap_or_default();
    let part_class = PartClass::ALL
        .into_iter()
        .find(|c| c.name() == class_name)
        .ok_or_else(|| unreadable(format!("unknown part class {class_name:?} in its metadata")))?;
    let interacting = match take.facts.get("interacting_hand").map(String::as_str) {
        Some("left") => Handedness::Left,
        _ => Handedness::Right,
    };
    // The calibration the take was recorded with (its `calibration.json`), else the
    // settings'.
    let (camera_from_headset, calibration) =
        match take.attachments.get("calibration.json").and_then(|j| calibration_in(j)) {
            Some(found) if !settings.override_file_calibration => found,
            _ => (settings.camera_from_headset, settings.calibration_source.clone()),
        };
    let t0 = std::time::Instant::now();
    let mut labeller = Labeller::new(settings.config);
    for (t, m) in &take.messages {
        labeller.push(*t, m);
    }
    let facts = TakeFacts { part_class, interacting, camera_from_headset };
    let mut labels = labeller.label(&facts, Timing::ClockModel);
    let t1 = std::time::Instant::now();
    let segments = match settings.segment {
        Some(plan) => segment_take(take, &labeller, &mut labels, plan),
        None => Vec::new(),
    };
    let t2 = std::time::Instant::now();
    // After segmentation: a prismatic axis then passes through the mask's part centres.
    let threads = settings.threads;
    let split = move |n: usize, each: &(dyn Fn(usize) -> Option<Vec<f64>> + Sync)| {
        split_over(threads, n, each)
    };
    let motion = labeller.track_part_split(&mut labels, &MotionConfig::default(), &split);
    tracing::debug!(
        label_s = (t1 - t0).as_secs_f64(),
        segment_s = (t2 - t1).as_secs_f64(),
        track_s = t2.elapsed().as_secs_f64(),
        "labelling stages"
    );
    let mut summary = summarise(&labels, settings);
    summary.motion = Some(motion);
    summary.calibration = calibration;
    if settings.segment.is_some() {
        summary.segmentation = Some(SegmentationSummary::of(&segments));
    }
    Ok((labels, segments, summary))
}

/// `each(0)` to `each(n - 1)` in order, computed on `threads` threads: the tracker's
/// [`vrgps_label::Split`]. Thread `k` takes every `threads`-th index from `k`, so a stretch
/// of costly frames (the part moving, the hands in view) is shared, not one thread's.
fn split_over<T: Send>(threads: usize, n: usize, each: &(dyn Fn(usize) -> T + Sync)) -> Vec<T> {
    let threads = threads.clamp(1, n.max(1));
    if threads == 1 {
        return (0..n).map(each).collect();
    }
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|k| scope.spawn(move || (k..n).step_by(threads).map(each).collect::<Vec<T>>()))
            .collect();
        // A panic in the tracker is a bug; it propagates.
        let mut parts: Vec<std::vec::IntoIter<T>> = handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)).into_iter())
            .collect();
        // Index i is part i % threads's next.
        (0..n).filter_map(|i| parts[i % threads].next()).collect()
    })
}

/// Segments every labelled frame of `take` (on `plan.threads` threads) and puts what the
/// labels need into them. No camera info, no frames: nothing.
fn segment_take(
    take: &TakeFile,
    labeller: &Labeller,
    labels: &mut TakeLabels,
    plan: SegmentPlan,
) -> Vec<SegmentFrame> {
    let Some(info) = take.messages.iter().rev().find_map(|(_, m)| match m {
        Message::CameraInfo(c) => Some(c),
        _ => None,
    }) else {
        return Vec::new();
    };
    let Ok(model) = CameraModel::from_intrinsics(&info.colour) else { return Vec::new() };
    let camera = TakeCamera::at_most(model, info.depth_scale_m, plan.max_width_px);
    let by_number: HashMap<u64, &RgbdFrame> = take
        .messages
        .iter()
        .filter_map(|(_, m)| match m {
            Message::RgbdFrame(f) => Some((f.colour_frame_number, f)),
            _ => None,
        })
        .collect();
    let priors = labeller.frame_priors(labels);
    let pairs: Vec<(&RgbdFrame, &vrgps_label::FramePrior)> =
        priors.iter().filter_map(|p| Some((*by_number.get(&p.frame_number)?, p))).collect();
    let config = plan.config;
    let make = move || Box::new(GeometricSegmenter::new(config)) as Box<dyn Segmenter>;
    let frames = vrgps_segment::segment_take(
        &pairs,
        &camera,
        plan.threads,
        config.colour_refine,
        &make,
        &|f, seg| SegmentFrame {
            frame_number: f.colour_frame_number,
            host_ns: f.host_ns,
            width: seg.width,
            height: seg.height,
            pixels: seg.pixels,
            confidence: seg.confidence,
            part_centre: seg.part_centre,
            object_box: seg.object_box,
            flags: seg
                .flags
                .iter()
                .map(|f| {
                    serde_json::to_value(f)
                        .ok()
                        .and_then(|v| v.as_str().map(str::to_owned))
                        .unwrap_or_default()
                })
                .collect(),
            mask_runs: if seg.mask.is_empty() { Vec::new() } else { mask_runs(&seg.mask) },
            outlines: seg.contours,
            points: seg.points,
        },
    );
    let summaries: Vec<vrgps_label::FrameSegment> = frames
        .iter()
        .map(|f| vrgps_label::FrameSegment {
            frame_number: f.frame_number,
            part_centre: f.part_centre,
            object_box: f.object_box,
            confidence: f.confidence,
        })
        .collect();
    apply_segments(labels, &summaries);
    frames
}

/// `camera_from_headset` and a description of it from a `calibration.json`.
fn calibration_in(json: &[u8]) -> Option<(Iso3, String)> {
    let v: serde_json::Value = serde_json::from_slice(json).ok()?;
    let c = v.get("camera_from_headset")?;
    let three = |k: &str| -> Option<[f64; 3]> {
        let a = c.get(k)?.as_array()?;
        Some([a.first()?.as_f64()?, a.get(1)?.as_f64()?, a.get(2)?.as_f64()?])
    };
    let (t, r) = (three("translation_m")?, three("rotation_vector_rad")?);
    let source = v.get("source").and_then(|s| s.as_str()).unwrap_or("calibration.json");
    let id = v.get("id").and_then(|s| s.as_str()).unwrap_or_default();
    let what = if id.is_empty() { source.to_owned() } else { format!("{source} {id}") };
    Some((Iso3::new(t.into(), r.into()), what))
}

/// An episode to label.
#[derive(Debug, Clone)]
pub(crate) struct LabelJob {
    pub(crate) id: String,
    pub(crate) path: PathBuf,
}

/// Labels `job` and records it in `catalog`; failures are logged (the episode stays
/// unlabelled and is retried at the next start). False when it failed.
pub(crate) fn run_job(job: &LabelJob, settings: &LabelSettings, catalog: &mut Catalog) -> bool {
    match label_episode(&job.path, settings) {
        Ok((size, sha256, summary)) => {
            let json = serde_json::to_string(&summary).unwrap_or_default();
            let flags = summary.qa.flags().join(",");
            if let Err(e) =
                catalog.set_labels(&job.id, &summary.record(size, &sha256, &json, &flags))
            {
                tracing::error!(episode = job.id, "catalog: {e}");
                return false;
            }
            tracing::info!(
                episode = job.id,
                frames = summary.frames,
                labelled = summary.labelled,
                qa_score = summary.qa.score,
                qa_flags = summary.qa.flags().join(","),
                "episode labelled"
            );
            true
        }
        Err(e) => {
            tracing::error!(episode = job.id, "labelling failed: {e}");
            false
        }
    }
}

/// Starts the labelling thread: it first labels what an earlier run left unlabelled, then
/// each job sent. Ends when every sender is dropped.
///
/// What is left unlabelled is this server's rigs' only (`own_rigs`): in a lab's shared
/// catalog the others are other servers' to label.
pub(crate) fn spawn(
    data_dir: &Path,
    location: &vrgps_storage::CatalogLocation,
    own_rigs: &std::collections::BTreeSet<String>,
    settings: LabelSettings,
    capacity: usize,
    backlog: std::sync::Arc<LabelBacklog>,
) -> Result<(mpsc::SyncSender<LabelJob>, std::thread::JoinHandle<()>), StorageError> {
    let mut catalog = Catalog::connect(location)?;
    let own_rigs = own_rigs.clone();
    remove_torn_rewrites(data_dir);
    let (tx, rx) = mpsc::sync_channel::<LabelJob>(capacity.max(1));
    let data_dir = data_dir.to_owned();
    let handle = std::thread::Builder::new()
        .name("labeller".into())
        .spawn(move || {
            // Takes in the catalog that no job brings: what an earlier run left, and takes
            // that found the queue full. Looked for at the start and whenever the queue is
            // empty; a take whose labelling failed is not tried again in this run.
            let mut given_up: std::collections::HashSet<String> = Default::default();
            let mut labelled_unqueued: std::collections::HashSet<String> = Default::default();
            let left_over =
                |catalog: &mut Catalog, given_up: &std::collections::HashSet<String>| {
                    let rows = catalog.unlabelled().unwrap_or_default();
                    rows.into_iter()
                        .filter(|r| own_rigs.contains(&r.rig) && !given_up.contains(&r.id))
                        .map(|row| LabelJob { id: row.id, path: data_dir.join(&row.file_path) })
                        .filter(|job| job.path.is_file())
                        .collect::<Vec<_>>()
                };
            let left = left_over(&mut catalog, &given_up);
            for job in &left {
                backlog.queued(&job.id);
            }
            let mut pending: std::collections::VecDeque<LabelJob> = left.into();
            loop {
                let (job, queued) = match pending.pop_front() {
                    Some(job) => (job, false),
                    None => match rx.try_recv() {
                        Ok(job) => (job, true),
                        Err(mpsc::TryRecvError::Disconnected) => break,
                        Err(mpsc::TryRecvError::Empty) => {
                            // The queue is empty: anything unlabelled now found the queue
                            // full (or failed, and is skipped).
                            pending.extend(left_over(&mut catalog, &given_up));
                            if !pending.is_empty() {
                                continue;
                            }
                            match rx.recv_timeout(std::time::Duration::from_secs(5)) {
                                Ok(job) => (job, true),
                                Err(mpsc::RecvTimeoutError::Timeout) => continue,
                                Err(mpsc::RecvTimeoutError::Disconnected) => break,
                            }
                        }
                    },
                };
                // A queued take labelled already, when it was found unlabelled before its
                // job arrived.
                if queued && labelled_unqueued.remove(&job.id) {
                    continue;
                }
                if !run_job(&job, &settings, &mut catalog) {
                    given_up.insert(job.id.clone());
                } else if !queued {
                    labelled_unqueued.insert(job.id.clone());
                }
                backlog.done(&job.id);
            }
        })
        .map_err(|e| StorageError::Io { path: "labeller thread".into(), source: e })?;
    Ok((tx, handle))
}

/// A crash while an episode was being rewritten leaves `<id>.mcap.amend` beside the intact
/// `<id>.mcap`: it is removed (the episode is labelled again, being unlabelled).
fn remove_torn_rewrites(data_dir: &Path) {
    let Ok(rigs) = std::fs::read_dir(data_dir.join("episodes")) else { return };
    for rig in rigs.flatten() {
        let Ok(files) = std::fs::read_dir(rig.path()) else { continue };
        for file in files.flatten() {
            let path = file.path();
            if path.to_string_lossy().ends_with(".mcap.amend") {
                match std::fs::remove_file(&path) {
                    Ok(()) => tracing::warn!(file = %path.display(), "removed a torn rewrite"),
                    Err(e) => {
                        tracing::error!(file = %path.display(), "removing a torn rewrite: {e}")
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_split_over_threads_returns_every_result_in_order() {
        for threads in [1, 2, 3, 8] {
            for n in [0, 1, 2, 5, 207] {
                let out = split_over(threads, n, &|i| i * i);
                assert_eq!(
                    out,
                    (0..n).map(|i| i * i).collect::<Vec<_>>(),
                    "{threads} threads, {n}"
                );
            }
        }
    }
}
