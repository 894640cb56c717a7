//! The export's IO edge: the plan from the catalog, then each unfinished shard made by a
//! reader thread (episode files streamed frame by frame), `threads` sample workers and the
//! writer (this thread), with at most `WINDOW` frames in flight, so memory does not grow
//! with the dataset. Finished shards are recorded in `.progress/`; a rerun with the same
//! plan skips those whose bytes read back whole. Shards are synced to the disk once, at
//! the end, before the manifest: a sync per shard stalled the other shard's writes.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};
use vrgps_storage::{Catalog, CatalogLocation, EpisodeSort, FrameStream, stream_frames};

use crate::ExportError;
use crate::files::{ShardRecord, ShardWriter, remove_any, sync_shard, verify_shard, write_atomic};
use crate::options::{ExportOptions, Format};
use crate::plan::{Plan, PlannedShard, SourceEpisode};
use crate::sample::{EpisodeContext, Sample, Skip, make_sample};
use crate::split::Split;

/// Frames between the reader and the writer at most.
const WINDOW: usize = 8;

/// The directory of an export's progress records.
const PROGRESS_DIR: &str = ".progress";

/// How far an export is.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Progress {
    /// Frames looked at (of shards made in this run).
    pub frames_done: u64,
    /// Frames of the shards this run makes.
    pub frames_total: u64,
    /// Samples written in this run.
    pub samples: u64,
    /// Shards finished, resumed ones included.
    pub shards_done: usize,
    /// Shards in the plan.
    pub shards_total: usize,
    /// Shards found finished by an earlier run.
    pub shards_resumed: usize,
}

/// What a finished shard's progress record holds.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
struct ShardDone {
    record: ShardRecord,
    split: Option<Split>,
    /// Samples per episode id.
    samples: BTreeMap<String, u64>,
    /// Frames without a sample, per reason.
    skipped: BTreeMap<String, u64>,
}

/// One episode in the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ManifestEpisode {
    /// Id.
    pub id: String,
    /// Object.
    pub object_id: String,
    /// Part class.
    pub part_class: String,
    /// Split.
    pub split: Split,
    /// The file, relative to the data directory.
    pub file: String,
    /// Its SHA-256 as catalogued.
    pub sha256: String,
    /// Frames in the file.
    pub frames: u64,
    /// Samples exported.
    pub samples: u64,
    /// The shard holding them.
    pub shard: String,
}

/// Counts of one split.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SplitCounts {
    /// Objects.
    pub objects: usize,
    /// Episodes.
    pub episodes: usize,
    /// Samples.
    pub samples: u64,
}

/// `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Version of this layout.
    pub format_version: u32,
    /// The vrgps version that wrote it.
    pub vrgps_version: String,
    /// The plan's fingerprint.
    pub fingerprint: String,
    /// The options.
    pub options: ExportOptions,
    /// Samples in all.
    pub samples: u64,
    /// Frames without a sample, per reason.
    pub skipped: BTreeMap<String, u64>,
    /// Counts per split.
    pub splits: BTreeMap<Split, SplitCounts>,
    /// Samples per part class.
    pub classes: BTreeMap<String, u64>,
    /// Objects per split.
    pub objects: BTreeMap<Split, Vec<String>>,
    /// The source episodes.
    pub episodes: Vec<ManifestEpisode>,
    /// The shards, with their split.
    pub shards: Vec<(Split, ShardRecord)>,
}

/// What [`export`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportReport {
    /// The manifest written.
    pub manifest: Manifest,
    /// Shards made in this run.
    pub written: usize,
    /// Shards an earlier run had finished.
    pub resumed: usize,
}

/// The episodes of the catalog at `catalog` that `options` selects, with their trims.
pub fn source_episodes(
    catalog: &CatalogLocation,
    options: &ExportOptions,
) -> Result<Vec<SourceEpisode>, ExportError> {
    let catalog = Catalog::connect(catalog)?;
    let mut out = Vec::new();
    let mut after = None;
    loop {
        let (page, next) =
            catalog.list_episodes(&options.filter, EpisodeSort::Newest, after.as_ref(), 500)?;
        for s in page {
            let Some(row) = catalog.episode(&s.id)? else { continue };
            let trims = catalog
                .frame_ranges(&s.id)?
                .into_iter()
                .filter(|r| r.kind == "trim")
                .map(|r| [r.first_frame.max(0) as u64, r.last_frame.max(0) as u64])
                .collect();
            out.push(SourceEpisode {
                id: s.id,
                object_id: s.object_id,
                part_class: s.part_class,
                file_path: row.file_path,
                sha256: row.sha256.unwrap_or_default(),
                frames: s.frames,
                trims,
                qa_flags: s.qa_flags,
                qa_score: s.qa_score,
                annotator: s.annotator,
            });
        }
        match next {
            Some(c) => after = Some(c),
            None => break,
        }
    }
    Ok(out)
}

/// Where an export reads episodes' frames: the data directory, the lab's store, or both.
pub trait EpisodeFiles: Sync {
    /// The frames of `episode`.
    fn open(&self, episode: &SourceEpisode) -> Result<FrameStream, ExportError>;
}

/// Episode files in a data directory.
pub struct LocalFiles<'a>(pub &'a Path);

impl EpisodeFiles for LocalFiles<'_> {
    fn open(&self, episode: &SourceEpisode) -> Result<FrameStream, ExportError> {
        Ok(stream_frames(&self.0.join(&episode.file_path))?)
    }
}

/// Exports the episodes that `options` selects from the catalog at `catalog` (their frames
/// from `files`) into `out`, resuming an interrupted export of the same plan there;
/// `progress` is called after every frame.
pub fn export(
    catalog: &CatalogLocation,
    files: &dyn EpisodeFiles,
    out: &Path,
    options: &ExportOptions,
    progress: &mut (dyn FnMut(&Progress) + Send),
) -> Result<ExportReport, ExportError> {
    let report = export_share(catalog, files, out, options, Share::default(), progress)?;
    match report.manifest {
        Some(manifest) => {
            Ok(ExportReport { manifest, written: report.written, resumed: report.resumed })
        }
        None => Err(ExportError::Episode {
            episode: String::new(),
            reason: "shards are missing after a whole export".into(),
        }),
    }
}

/// One worker's share of an export's shards (`vrgps export --worker I --workers N`): the
/// shards whose index is `I` modulo `N`. Workers on many machines write into one folder
/// (a shared file system); then one run of the whole export (`Share::default()`) finds
/// every shard made, checks each, and writes the manifest: the same bytes as one process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Share {
    /// This worker, from 0.
    pub worker: usize,
    /// Workers in all.
    pub workers: usize,
}

impl Default for Share {
    fn default() -> Share {
        Share { worker: 0, workers: 1 }
    }
}

impl Share {
    fn mine(self, shard: usize) -> bool {
        shard % self.workers.max(1) == self.worker
    }
}

/// What a share of an export did.
#[derive(Debug, Clone, PartialEq)]
pub struct ShareReport {
    /// The manifest, once every shard of the plan is made (always, for the whole export).
    pub manifest: Option<Manifest>,
    /// Shards made in this run.
    pub written: usize,
    /// Shards an earlier run (or another worker) had finished.
    pub resumed: usize,
    /// Shards of the plan.
    pub shards: usize,
}

/// Where an export is kept beyond the folder its shards are made in: the lab's object
/// store (`vrgps export --out s3://…`), the folder then only staging. A finished shard's
/// files go there, then its progress record, so a record there means a whole shard; the
/// manifest goes last. Workers on many machines share a destination (each with its own
/// staging folder), and a final run finds every shard's record there.
pub trait Destination: Sync {
    /// Its name in messages (`s3://bucket/prefix`).
    fn name(&self) -> String;
    /// The plan fingerprint kept there, if any.
    fn plan(&self) -> Result<Option<String>, ExportError>;
    /// Whether it holds anything but an export's files (`ours` knows a shard's name).
    fn foreign(&self, ours: &dyn Fn(&str) -> bool) -> Result<bool, ExportError>;
    /// Keeps the plan fingerprint there.
    fn set_plan(&self, fingerprint: &str) -> Result<(), ExportError>;
    /// The progress record kept there of the shard `name`, if any.
    fn record(&self, name: &str) -> Result<Option<Vec<u8>>, ExportError>;
    /// Whether the shard `record` describes is there whole (its objects' lengths).
    fn whole(&self, record: &ShardRecord) -> Result<bool, ExportError>;
    /// Keeps a finished shard (its files under `staging`, as `record` says), then its
    /// progress record; the staged files may then go.
    fn keep(
        &self,
        staging: &Path,
        record: &ShardRecord,
        progress: &[u8],
    ) -> Result<(), ExportError>;
    /// Keeps the manifest: the export is whole.
    fn manifest(&self, bytes: &[u8]) -> Result<(), ExportError>;
}

/// As [`export`], the shards of `share` only; the manifest is written when the plan's
/// every shard is made.
pub fn export_share(
    catalog: &CatalogLocation,
    files: &dyn EpisodeFiles,
    out: &Path,
    options: &ExportOptions,
    share: Share,
    progress: &mut (dyn FnMut(&Progress) + Send),
) -> Result<ShareReport, ExportError> {
    run_share(catalog, files, out, None, options, share, progress)
}

/// As [`export_share`], kept in `destination`; `staging` is where the shards are made.
pub fn export_share_to(
    catalog: &CatalogLocation,
    files: &dyn EpisodeFiles,
    staging: &Path,
    destination: &dyn Destination,
    options: &ExportOptions,
    share: Share,
    progress: &mut (dyn FnMut(&Progress) + Send),
) -> Result<ShareReport, ExportError> {
    run_share(catalog, files, staging, Some(destination), options, share, progress)
}

fn run_share(
    catalog: &CatalogLocation,
    files: &dyn EpisodeFiles,
    out: &Path,
    destination: Option<&dyn Destination>,
    options: &ExportOptions,
    share: Share,
    progress: &mut (dyn FnMut(&Progress) + Send),
) -> Result<ShareReport, ExportError> {
    options.check()?;
    if share.workers == 0 || share.worker >= share.workers {
        return Err(ExportError::Episode {
            episode: String::new(),
            reason: format!("worker {} of {}: workers are 0 to N-1", share.worker, share.workers),
        });
    }
    let plan = Plan::new(source_episodes(catalog, options)?, options);
    if let Some(dest) = destination {
        match dest.plan()? {
            Some(found) if found != plan.fingerprint => {
                return Err(ExportError::OtherExport {
                    dir: dest.name(),
                    found,
                    wanted: plan.fingerprint.clone(),
                });
            }
            Some(_) => {}
            None => {
                let ours = |name: &str| plan.shards.iter().any(|s| s.name == name);
                if dest.foreign(&ours)? {
                    return Err(ExportError::OtherExport {
                        dir: dest.name(),
                        found: "none (objects that are not an export)".into(),
                        wanted: plan.fingerprint.clone(),
                    });
                }
                dest.set_plan(&plan.fingerprint)?;
            }
        }
    }

    let state = out.join(PROGRESS_DIR);
    std::fs::create_dir_all(&state).map_err(ExportError::io(&state))?;
    let plan_file = state.join("plan.json");
    match std::fs::read_to_string(&plan_file) {
        Ok(found) if found.trim() != plan.fingerprint => {
            return Err(ExportError::OtherExport {
                dir: out.display().to_string(),
                found: found.trim().to_owned(),
                wanted: plan.fingerprint.clone(),
            });
        }
        Ok(_) => {}
        Err(_) => {
            // Other workers' shards (made or being made) are this export's.
            let ours = |name: &str| {
                let name = name.strip_suffix(".part").unwrap_or(name);
                plan.shards.iter().any(|s| s.name == name)
            };
            let leftovers = std::fs::read_dir(out)
                .map_err(ExportError::io(out))?
                .filter_map(Result::ok)
                .any(|e| e.file_name() != PROGRESS_DIR && !ours(&e.file_name().to_string_lossy()));
            if leftovers {
                return Err(ExportError::OtherExport {
                    dir: out.display().to_string(),
                    found: "none (files that are not an export)".into(),
                    wanted: plan.fingerprint.clone(),
                });
            }
            write_atomic(&plan_file, plan.fingerprint.as_bytes(), true)?;
        }
    }
    // Only this share's torn shards: another worker's `.part` may be being written.
    for (i, shard) in plan.shards.iter().enumerate() {
        if share.mine(i) {
            let part = out.join(format!("{}.part", shard.name));
            if std::fs::symlink_metadata(&part).is_ok() {
                remove_any(&part)?;
            }
        }
    }
    let folder = options.format == Format::Folder;
    let done_path = |s: &PlannedShard| state.join(format!("{}.json", s.name));
    // A recorded shard counts only if its bytes read back whole: it was not yet synced when
    // it was recorded.
    let finished = |s: &PlannedShard| -> Option<ShardDone> {
        let done: ShardDone = serde_json::from_slice(&std::fs::read(done_path(s)).ok()?).ok()?;
        verify_shard(out, &done.record).then_some(done)
    };
    let mut dones: Vec<Option<ShardDone>> = match destination {
        None => plan.shards.iter().map(finished).collect(),
        // What counts is what the destination keeps; a shard of this share staged whole
        // but not kept (the run stopped between) is kept now. Another share's is left to
        // its worker (workers given one staging folder would race on it).
        Some(dest) => {
            let mut dones = Vec::with_capacity(plan.shards.len());
            for (i, s) in plan.shards.iter().enumerate() {
                let kept = match dest.record(&s.name)? {
                    Some(bytes) => serde_json::from_slice::<ShardDone>(&bytes).ok(),
                    None => None,
                };
                let kept = match kept {
                    Some(done) if dest.whole(&done.record)? => Some(done),
                    _ if !share.mine(i) => None,
                    _ => match finished(s) {
                        Some(done) => {
                            let record = serde_json::to_vec(&done).unwrap_or_default();
                            dest.keep(out, &done.record, &record)?;
                            Some(done)
                        }
                        None => None,
                    },
                };
                dones.push(kept);
            }
            dones
        }
    };
    let mut p = Progress {
        shards_total: plan.shards.len(),
        shards_resumed: dones.iter().filter(|d| d.is_some()).count(),
        ..Default::default()
    };
    p.shards_done = p.shards_resumed;
    p.frames_total = plan
        .shards
        .iter()
        .zip(&dones)
        .enumerate()
        .filter(|(i, (_, d))| share.mine(*i) && d.is_none())
        .map(|(_, (s, _))| s.frames)
        .sum();
    progress(&p);
    // Shards to make, shared by up to two pipelines (one reader each: reading an episode
    // file is serial, so two shards at once keep both cores busy).
    let todo: Vec<usize> =
        (0..plan.shards.len()).filter(|i| share.mine(*i) && dones[*i].is_none()).collect();
    // Each pipeline has all the workers: when one shard is small, the other keeps them busy
    // (a worker waiting on an empty queue costs nothing).
    let pipelines = todo.len().clamp(1, 2);
    let workers = options.threads;
    let reporter = Reporter { state: Mutex::new((p, progress)) };
    let rays = RayCache::default();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let made: Mutex<Vec<(usize, ShardDone)>> = Mutex::new(Vec::new());
    let failure: Mutex<Option<ExportError>> = Mutex::new(None);
    std::thread::scope(|scope| {
        for _ in 0..pipelines {
            scope.spawn(|| {
                loop {
                    let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let stop = failure.lock().map_or(true, |f| f.is_some());
                    let Some(&i) = todo.get(k).filter(|_| !stop) else { return };
                    let shard = &plan.shards[i];
                    let result = make_shard(
                        files, out, folder, &plan, shard, options, workers, &reporter, &rays,
                    );
                    let fail = |e: ExportError| {
                        if let Ok(mut f) = failure.lock() {
                            f.get_or_insert(e);
                        }
                    };
                    let done = match result {
                        Ok(made) => made,
                        Err(e) => return fail(e),
                    };
                    let record = serde_json::to_vec(&done).unwrap_or_default();
                    if let Err(e) = write_atomic(&done_path(shard), &record, false) {
                        return fail(e);
                    }
                    if let Some(dest) = destination
                        && let Err(e) = dest.keep(out, &done.record, &record)
                    {
                        return fail(e);
                    }
                    if let Ok(mut m) = made.lock() {
                        m.push((i, done));
                    }
                    reporter.add(0, 0, 1);
                }
            });
        }
    });
    if let Some(e) = failure.into_inner().unwrap_or(None) {
        return Err(e);
    }
    for (i, done) in made.into_inner().unwrap_or_default() {
        dones[i] = Some(done);
    }
    let p = reporter.state.into_inner().map(|(p, _)| p).unwrap_or_default();
    let written = p.shards_done - p.shards_resumed;
    let shards = plan.shards.len();
    if dones.iter().any(Option::is_none) {
        // Other workers' shards are still to come: their own runs, then the final one.
        if destination.is_some() {
            return Ok(ShareReport { manifest: None, written, resumed: p.shards_resumed, shards });
        }
        for d in
            dones.iter().enumerate().filter(|(i, _)| share.mine(*i)).filter_map(|(_, d)| d.as_ref())
        {
            sync_shard(out, &d.record)?;
        }
        std::fs::File::open(out).and_then(|d| d.sync_all()).map_err(ExportError::io(out))?;
        return Ok(ShareReport { manifest: None, written, resumed: p.shards_resumed, shards });
    }
    let dones: Vec<ShardDone> = dones.into_iter().flatten().collect();
    let manifest = manifest(&plan, options, &dones);
    let mut bytes = serde_json::to_vec_pretty(&manifest).unwrap_or_default();
    bytes.push(b'\n');
    match destination {
        // Every shard kept (each object whole once written) before the manifest.
        Some(dest) => dest.manifest(&bytes)?,
        None => {
            // Every shard on the disk, and their names in the directory, before the
            // manifest says the export is whole.
            for d in &dones {
                sync_shard(out, &d.record)?;
            }
            std::fs::File::open(out).and_then(|d| d.sync_all()).map_err(ExportError::io(out))?;
            write_atomic(&out.join("manifest.json"), &bytes, true)?;
        }
    }
    Ok(ShareReport { manifest: Some(manifest), written, resumed: p.shards_resumed, shards })
}

/// Ray tables by camera, shared by every episode and shard of an export (a table takes
/// about 100 ms to compute; a rig's episodes share one camera).
#[derive(Default)]
struct RayCache(Mutex<Vec<(vrgps_protocol::Intrinsics, Arc<vrgps_geometry::RayTable>)>>);

impl RayCache {
    fn rays_for(
        &self,
        camera: &vrgps_protocol::CameraInfo,
    ) -> Option<Arc<vrgps_geometry::RayTable>> {
        let mut cache = self.0.lock().ok()?;
        if let Some((_, rays)) = cache.iter().find(|(c, _)| *c == camera.colour) {
            return Some(Arc::clone(rays));
        }
        let rays = Arc::new(crate::sample::rays_of(camera)?);
        cache.push((camera.colour.clone(), Arc::clone(&rays)));
        Some(rays)
    }
}

/// The caller's progress callback.
type ProgressFn<'a> = &'a mut (dyn FnMut(&Progress) + Send);

/// The progress of shards made at once, and the caller's callback.
struct Reporter<'a> {
    state: Mutex<(Progress, ProgressFn<'a>)>,
}

impl Reporter<'_> {
    fn add(&self, frames: u64, samples: u64, shards: usize) {
        if let Ok(mut guard) = self.state.lock() {
            let (p, callback) = &mut *guard;
            p.frames_done += frames;
            p.samples += samples;
            p.shards_done += shards;
            callback(p);
        }
    }
}

/// A frame to make a sample of.
struct Job {
    seq: u64,
    ctx: Arc<EpisodeContext>,
    frame: vrgps_storage::StoredFrame,
}

type Made = (u64, Arc<EpisodeContext>, Result<Sample, Skip>);

#[allow(clippy::too_many_arguments)]
fn make_shard(
    files: &dyn EpisodeFiles,
    out: &Path,
    folder: bool,
    plan: &Plan,
    shard: &PlannedShard,
    options: &ExportOptions,
    workers: usize,
    progress: &Reporter<'_>,
    rays: &RayCache,
) -> Result<ShardDone, ExportError> {
    let mut writer = ShardWriter::create(out, &shard.name, folder)?;
    let mut done = ShardDone { split: Some(shard.split), ..Default::default() };
    for i in &shard.episodes {
        done.samples.insert(plan.episodes[*i].0.id.clone(), 0);
    }
    let (jobs_tx, jobs_rx) = sync_channel::<Job>(WINDOW);
    let (made_tx, made_rx) = sync_channel::<Made>(WINDOW);
    let (tickets_tx, tickets_rx) = sync_channel::<()>(WINDOW);
    for _ in 0..WINDOW {
        let _ = tickets_tx.send(());
    }
    let jobs_rx = Arc::new(Mutex::new(jobs_rx));
    std::thread::scope(|scope| -> Result<(), ExportError> {
        let reader = scope.spawn(|| read_shard(files, plan, shard, rays, jobs_tx, tickets_rx));
        for _ in 0..workers {
            let (rx, tx) = (Arc::clone(&jobs_rx), made_tx.clone());
            scope.spawn(move || work(&rx, &tx, options));
        }
        drop(made_tx);
        let mut next = 0u64;
        let mut waiting: BTreeMap<u64, (Arc<EpisodeContext>, Result<Sample, Skip>)> =
            BTreeMap::new();
        let mut failed = None;
        for (seq, ctx, result) in made_rx.iter() {
            waiting.insert(seq, (ctx, result));
            while let Some((ctx, result)) = waiting.remove(&next) {
                next += 1;
                let _ = tickets_tx.send(());
                let mut wrote = 0;
                match result {
                    Ok(sample) if failed.is_none() => {
                        if let Err(e) = writer.add(&sample) {
                            failed = Some(e);
                            continue;
                        }
                        *done.samples.entry(ctx.episode.id.clone()).or_default() += 1;
                        wrote = 1;
                    }
                    Ok(_) => {}
                    Err(skip) => *done.skipped.entry(skip.name().to_owned()).or_default() += 1,
                }
                progress.add(1, wrote, 0);
            }
            if failed.is_some() {
                break;
            }
        }
        // Let a reader blocked on a full window end.
        drop(tickets_tx);
        drop(made_rx);
        let read = reader.join().map_err(|_| ExportError::Worker("the reader panicked".into()))?;
        if let Some(e) = failed {
            return Err(e);
        }
        read
    })?;
    done.record = writer.finish()?;
    Ok(done)
}

/// The reader: every frame of the shard's episodes, in order, as jobs.
fn read_shard(
    files: &dyn EpisodeFiles,
    plan: &Plan,
    shard: &PlannedShard,
    rays: &RayCache,
    jobs: SyncSender<Job>,
    tickets: Receiver<()>,
) -> Result<(), ExportError> {
    let mut seq = 0u64;
    for i in &shard.episodes {
        let (episode, split) = &plan.episodes[*i];
        let mut frames = files.open(episode)?;
        let mut ctx: Option<Arc<EpisodeContext>> = None;
        while let Some(frame) = frames.next() {
            let frame = frame?;
            let ctx = match &ctx {
                Some(c) => Arc::clone(c),
                None => {
                    let camera = frames.camera().cloned().ok_or_else(|| ExportError::Episode {
                        episode: episode.id.clone(),
                        reason: "no camera description before its first frame".into(),
                    })?;
                    let made = EpisodeContext::new(
                        episode.clone(),
                        *split,
                        camera.clone(),
                        rays.rays_for(&camera),
                    )
                    .ok_or_else(|| ExportError::Episode {
                        episode: episode.id.clone(),
                        reason: "its camera cannot be modelled".into(),
                    })?;
                    Arc::clone(ctx.insert(Arc::new(made)))
                }
            };
            // The writer has stopped: nothing more to read.
            if tickets.recv().is_err() || jobs.send(Job { seq, ctx, frame }).is_err() {
                return Ok(());
            }
            seq += 1;
        }
    }
    Ok(())
}

/// A sample worker.
fn work(jobs: &Mutex<Receiver<Job>>, made: &SyncSender<Made>, options: &ExportOptions) {
    loop {
        let job = match jobs.lock() {
            Ok(rx) => rx.recv(),
            Err(_) => return,
        };
        let Ok(job) = job else { return };
        let result = make_sample(&job.ctx, &job.frame, options);
        if made.send((job.seq, job.ctx, result)).is_err() {
            return;
        }
    }
}

fn manifest(plan: &Plan, options: &ExportOptions, dones: &[ShardDone]) -> Manifest {
    let mut samples_of: BTreeMap<&str, (u64, &str)> = BTreeMap::new();
    let mut skipped: BTreeMap<String, u64> = BTreeMap::new();
    for d in dones {
        for (id, n) in &d.samples {
            samples_of.insert(id.as_str(), (*n, d.record.name.as_str()));
        }
        for (why, n) in &d.skipped {
            *skipped.entry(why.clone()).or_default() += n;
        }
    }
    let mut splits: BTreeMap<Split, SplitCounts> = BTreeMap::new();
    let mut objects: BTreeMap<Split, Vec<String>> = BTreeMap::new();
    let mut classes: BTreeMap<String, u64> = BTreeMap::new();
    let mut episodes = Vec::new();
    for (e, split) in &plan.episodes {
        let (samples, shard) = samples_of.get(e.id.as_str()).copied().unwrap_or((0, ""));
        let c = splits.entry(*split).or_default();
        c.episodes += 1;
        c.samples += samples;
        let objs = objects.entry(*split).or_default();
        if !objs.contains(&e.object_id) {
            objs.push(e.object_id.clone());
        }
        *classes.entry(e.part_class.clone()).or_default() += samples;
        episodes.push(ManifestEpisode {
            id: e.id.clone(),
            object_id: e.object_id.clone(),
            part_class: e.part_class.clone(),
            split: *split,
            file: e.file_path.clone(),
            sha256: e.sha256.clone(),
            frames: e.frames,
            samples,
            shard: shard.to_owned(),
        });
    }
    for (split, objs) in objects.iter_mut() {
        objs.sort();
        splits.entry(*split).or_default().objects = objs.len();
    }
    Manifest {
        format_version: 1,
        vrgps_version: env!("CARGO_PKG_VERSION").to_owned(),
        fingerprint: plan.fingerprint.clone(),
        options: ExportOptions { threads: 0, ..options.clone() },
        samples: episodes.iter().map(|e| e.samples).sum(),
        skipped,
        splits,
        classes,
        objects,
        episodes,
        shards: dones.iter().map(|d| (d.split.unwrap_or(Split::Train), d.record.clone())).collect(),
    }
}

/// Removes what an interrupted run left half-written (`*.part`) in `out`.
pub fn clean_partial(out: &Path) -> Result<(), ExportError> {
    let Ok(entries) = std::fs::read_dir(out) else { return Ok(()) };
    for e in entries.filter_map(Result::ok) {
        if e.file_name().to_string_lossy().ends_with(".part") {
            remove_any(&e.path())?;
        }
    }
    Ok(())
}
