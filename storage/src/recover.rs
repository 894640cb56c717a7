//! `verify` and `recover`: what a reader can trust in an episode file, and a valid file
//! rebuilt from what can be read of a torn one.

use std::collections::{BTreeMap, BTreeSet, HashSet};
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use serde::Serialize;

use mcap::records::{MessageHeader, Record, op};

use crate::StorageError;
use crate::check::{ChunkRecords, Event, Limits, Walker};
use crate::episode::EpisodeStats;
use crate::read::TakeFile;

/// Channels every episode has.
pub const REQUIRED_TOPICS: &[&str] =
    &["/camera/colour", "/camera/depth", "/tf", "/gps/points", "/vrgps/raw/rgbd_frame"];

/// What `verify` found.
#[derive(Debug, Clone, Serialize)]
pub struct VerifyReport {
    /// Counts (of what verified).
    pub stats: EpisodeStats,
    /// Channels by topic with their message counts.
    pub channels: BTreeMap<String, u64>,
    /// Problems; empty for a good file.
    pub problems: Vec<String>,
}

/// [`verify_with`] with the default [`Limits`].
pub fn verify(path: &Path) -> Result<VerifyReport, StorageError> {
    verify_with(path, &Limits::default())
}

/// Checks a finished file: every record's length against the bytes that remain, every CRC
/// it carries (chunks, data section, summary, attachments), the magic at both ends, a
/// summary with chunk indexes, the required channels, and time order within every
/// channel.
pub fn verify_with(path: &Path, limits: &Limits) -> Result<VerifyReport, StorageError> {
    let bytes = std::fs::read(path).map_err(StorageError::io(path))?;
    Ok(verify_bytes(&bytes, limits))
}

/// [`verify_with`] of a file already in memory.
pub(crate) fn verify_bytes(bytes: &[u8], limits: &Limits) -> VerifyReport {
    let mut channels: BTreeMap<String, u64> = BTreeMap::new();
    let mut topics: BTreeMap<u16, String> = BTreeMap::new();
    let mut last: BTreeMap<u16, u64> = BTreeMap::new();
    let mut stats = EpisodeStats::default();
    let mut problems = Vec::new();
    let mut take = |opcode: u8, body: &[u8], problems: &mut Vec<String>| match opcode {
        op::CHANNEL => match mcap::parse_record(op::CHANNEL, body) {
            Ok(Record::Channel(c)) => {
                topics.insert(c.id, c.topic);
            }
            _ => problems.push("a malformed channel record".to_owned()),
        },
        op::MESSAGE => match mcap::parse_record(op::MESSAGE, body) {
            Ok(Record::Message { header, .. }) => {
                let Some(topic) = topics.get(&header.channel_id) else {
                    problems.push(format!("a message on unknown channel {}", header.channel_id));
                    return;
                };
                *channels.entry(topic.clone()).or_default() += 1;
                if last
                    .insert(header.channel_id, header.log_time)
                    .is_some_and(|prev| header.log_time < prev)
                {
                    problems.push(format!("{topic} goes back in time at {}", header.log_time));
                }
                stats.count(topic, header.log_time as i64);
            }
            _ => problems.push("a malformed message record".to_owned()),
        },
        _ => {}
    };
    let walk = Walker::new(*limits).walk::<std::convert::Infallible>(bytes, &mut |event| {
        match event {
            Event::Chunk { records } => {
                for (opcode, body) in ChunkRecords(records, 0).flatten() {
                    take(opcode, body, &mut problems);
                }
            }
            Event::Record { opcode, body, in_summary: false } => take(opcode, body, &mut problems),
            // This walker does not defer chunks.
            Event::Record { .. } | Event::Deferred { .. } => {}
        }
        Ok(())
    });
    let walk = match walk {
        Ok(w) => w,
        Err(never) => match never {},
    };
    let mut found: Vec<String> = walk.damage.iter().map(|d| d.what.clone()).collect();
    if let Some(at) = walk.torn_at {
        found.push(format!("the file ends at {at} before its footer and end magic (a torn file?)"));
    }
    if walk.torn_at.is_none() && !walk.has_summary {
        found.push("no summary section".to_owned());
    } else if walk.torn_at.is_none() && walk.chunk_indexes == 0 {
        found.push("no chunk indexes".to_owned());
    }
    found.append(&mut problems);
    for topic in REQUIRED_TOPICS {
        if !channels.contains_key(*topic) && *topic != "/camera/colour" {
            found.push(format!("no messages on {topic}"));
        }
    }
    if !channels.contains_key("/camera/colour") && !channels.contains_key("/camera/colour_raw") {
        found.push("no colour images".to_owned());
    }
    found.dedup();
    VerifyReport { stats, channels, problems: found }
}

/// What `recover` did.
#[derive(Debug, Clone, Serialize)]
pub struct RecoverReport {
    /// What was kept.
    pub stats: EpisodeStats,
    /// The input ended before its footer (a torn file: its tail is lost).
    pub lost_tail: bool,
    /// Something of the input was lost or could not be trusted: torn, a chunk dropped, a
    /// CRC that failed. False only for an input that verifies whole.
    pub lost: bool,
    /// Chunks kept, each proven whole by its CRC.
    pub chunks_kept: u64,
    /// Chunks dropped (damaged, cut short, or unprovable).
    pub chunks_dropped: u64,
    /// Records outside chunks (metadata, attachments) left out because nothing proves
    /// them whole.
    pub records_dropped: u64,
    /// Every damage found, with its byte offset.
    pub damage: Vec<String>,
    /// Why reading stopped early, if it did (the first damage, or the torn end).
    pub stopped_because: Option<String>,
}

/// A channel to add to an episode, with its messages `(log_time_ns, payload)` in time order.
#[derive(Debug, Clone, Default)]
pub struct ExtraChannel {
    /// Topic.
    pub topic: String,
    /// Schema name, encoding and data.
    pub schema_name: String,
    /// See `schema_name`.
    pub schema_encoding: String,
    /// See `schema_name`.
    pub schema_data: Vec<u8>,
    /// Message encoding (`json`, `protobuf`).
    pub message_encoding: String,
    /// The messages.
    pub messages: Vec<(u64, Vec<u8>)>,
}

/// [`recover_with`] with the default [`Limits`].
pub fn recover(input: &Path, output: &Path) -> Result<RecoverReport, StorageError> {
    recover_with(input, output, &Limits::default())
}

/// Writes what can be proven whole of `input` into a new, complete file at `output`: the
/// messages, schemas and channels of every chunk whose CRC verifies (a chunk that fails
/// is dropped, never rewritten under a new CRC), attachments whose CRCs verify, and the
/// metadata when the data section's CRC verifies (or the file is torn before it, where
/// nothing records one). What was lost is in the report; an input with nothing to keep is
/// [`StorageError::Unreadable`].
pub fn recover_with(
    input: &Path,
    output: &Path,
    limits: &Limits,
) -> Result<RecoverReport, StorageError> {
    let bytes = std::fs::read(input).map_err(StorageError::io(input))?;
    rewrite(input, &bytes, output, &[], true, limits)
}

/// Reads the episode at `input` once, asks `channels` which channels to add from what it
/// holds, and writes it with them merged in by log time (and any earlier channel of the
/// same topic left out, so labelling twice replaces the labels) to `<input>.amend`, then
/// renames that over `input`: a crash leaves either the old file or the new one. `input`
/// must be a complete file that verifies whole.
pub fn amend_take<T>(
    input: &Path,
    channels: impl FnOnce(&TakeFile) -> Result<(Vec<ExtraChannel>, T), StorageError>,
) -> Result<Amended<T>, StorageError> {
    let bytes = std::fs::read(input).map_err(StorageError::io(input))?;
    let parsed = crate::read::parse_take(input, &bytes)?;
    let (extra, out) = channels(&parsed)?;
    // The frames' pixels are not needed any more.
    drop(parsed);
    let output = input.with_extension("mcap.amend");
    // The input's chunks copied whole where the splice can prove the result in order,
    // else every message re-sorted.
    let written =
        crate::splice::splice(&bytes, &output, &extra).and_then(|spliced| match spliced {
            Ok((size, sha256)) => Ok((size, sha256, None)),
            Err(unfit) => rewrite(input, &bytes, &output, &extra, false, &Limits::default())
                .and_then(|_| crate::hash_file(&output))
                .map(|(size, sha256)| (size, sha256, Some(unfit.0))),
        });
    let (size_bytes, sha256, resorted_because) = match written {
        Ok(w) => w,
        Err(e) => {
            let _ = std::fs::remove_file(&output);
            return Err(e);
        }
    };
    std::fs::rename(&output, input).map_err(StorageError::io(input))?;
    Ok(Amended { size_bytes, sha256, out, resorted_because })
}

/// What [`amend_take`] wrote.
#[derive(Debug, Clone)]
pub struct Amended<T> {
    /// The new file's size.
    pub size_bytes: u64,
    /// Its SHA-256, hex.
    pub sha256: String,
    /// What `channels` returned beside the channels.
    pub out: T,
    /// Why every message was re-sorted (the full rewrite), when the input's indexes did not
    /// prove the splice in order (a frame written out of order, a file from before the
    /// writer's hold); `None`: the recorded chunks were copied whole.
    pub resorted_because: Option<String>,
}

/// How far behind the latest log time a rewrite holds messages to write them in log-time
/// order: well past a camera's lag behind the poses (15–50 ms).
const REORDER_NS: u64 = 2_000_000_000;

/// Channel and schema ids of added channels start here (episode writers use far fewer).
pub(crate) const EXTRA_IDS: u16 = 1000;

/// Bytes a message adds to a chunk beside its data: its record's opcode, length and
/// header, and its entry in the chunk's message index.
const MESSAGE_OVERHEAD: usize = 9 + 22 + 16;

/// The file being written by a rewrite: messages go out a group at a time (the messages
/// of one log time, which is one frame's records, and the added channels' messages up to
/// it), each group inside one chunk, and a chunk closed before a group would take it past
/// [`CHUNK_BYTES`](crate::episode::CHUNK_BYTES), as the episode writer does.
///
/// Groups go out in log-time order: the recorder writes in log-time order only what arrives
/// within its hold (a frame, logged at mid-exposure, arrives after poses logged up to the
/// camera's lag later), and files from before it wrote in arrival order, so groups are
/// held for [`REORDER_NS`] of log time and released oldest first. The rewritten file's
/// messages are then in log-time order, as `mcap doctor` asks.
struct Output<'x> {
    path: &'x Path,
    writer: mcap::Writer<BufWriter<File>>,
    replaced: Vec<&'x str>,
    /// Added channels' messages not yet written, by log time.
    pending: BTreeMap<u64, Vec<(u16, &'x [u8])>>,
    /// The log times of the input's messages: an added message at one of these goes into
    /// that time's group (its frame's chunk), whatever the order of the input.
    input_times: HashSet<u64>,
    /// Topic by channel id, of the input's channels written.
    topics: BTreeMap<u16, String>,
    schemas: BTreeSet<u16>,
    /// Ids of the added channels (an input channel with one of them is an earlier amend's).
    extra_ids: BTreeSet<u16>,
    /// Groups held for reordering, by log time; the latest log time seen.
    held: BTreeMap<u64, Vec<(MessageHeader, Vec<u8>)>>,
    latest: u64,
    chunk_bytes: usize,
    sequence: u32,
    stats: EpisodeStats,
    /// Messages left out because their channel was not (provably) defined.
    orphans: u64,
    /// The rewrite replaces added channels (`amend_take`): old schemas of added channels
    /// are left out.
    amending: bool,
}

impl<'x> Output<'x> {
    fn create(
        path: &'x Path,
        extra: &'x [ExtraChannel],
        input_times: HashSet<u64>,
    ) -> Result<Self, StorageError> {
        let file = File::create(path).map_err(StorageError::io(path))?;
        let mut writer = crate::episode::mcap_options(true)
            .create(BufWriter::new(file))
            .map_err(StorageError::mcap(path))?;
        let mut pending: BTreeMap<u64, Vec<(u16, &[u8])>> = BTreeMap::new();
        let topics = BTreeMap::new();
        let mut schemas = BTreeSet::new();
        let mut extra_ids = BTreeSet::new();
        for (k, c) in extra.iter().enumerate() {
            let id = EXTRA_IDS + k as u16;
            writer
                .add_schema_with_id(id, &c.schema_name, &c.schema_encoding, &c.schema_data)
                .and_then(|_| {
                    writer.add_channel_with_id(
                        id,
                        id,
                        &c.topic,
                        &c.message_encoding,
                        &BTreeMap::new(),
                    )
                })
                .map_err(StorageError::mcap(path))?;
            schemas.insert(id);
            extra_ids.insert(id);
            for (t, m) in &c.messages {
                pending.entry(*t).or_default().push((id, m.as_slice()));
            }
        }
        Ok(Output {
            path,
            writer,
            replaced: extra.iter().map(|c| c.topic.as_str()).collect(),
            pending,
            input_times,
            topics,
            schemas,
            extra_ids,
            held: BTreeMap::new(),
            latest: 0,
            chunk_bytes: 0,
            sequence: 0,
            stats: EpisodeStats::default(),
            orphans: 0,
            amending: !extra.is_empty(),
        })
    }

    /// A schema, channel or message record of the input (from a chunk that verified, or
    /// otherwise proven whole).
    fn record(&mut self, opcode: u8, body: &[u8]) -> Result<(), StorageError> {
        let record = match mcap::parse_record(opcode, body) {
            Ok(r) => r,
            // A record in a chunk that verified is as its writer wrote it; one it wrote
            // malformed is left out like any unreadable record.
            Err(_) => {
                self.orphans += u64::from(opcode == op::MESSAGE);
                return Ok(());
            }
        };
        let path = self.path;
        match record {
            // Schemas of channels added by an earlier `amend_take` are replaced.
            Record::Schema { header, .. } if self.amending && header.id >= EXTRA_IDS => Ok(()),
            Record::Schema { header, data } => {
                if self.schemas.insert(header.id) {
                    self.chunk_bytes += body.len() + 9;
                    self.writer
                        .add_schema_with_id(header.id, &header.name, &header.encoding, &data)
                        .map_err(StorageError::mcap(path))?;
                }
                Ok(())
            }
            Record::Channel(c) => {
                if self.replaced.contains(&c.topic.as_str())
                    || self.topics.contains_key(&c.id)
                    || self.extra_ids.contains(&c.id)
                {
                    return Ok(());
                }
                if c.schema_id != 0 && !self.schemas.contains(&c.schema_id) {
                    return Ok(()); // its schema was lost: its messages will be too
                }
                self.chunk_bytes += body.len() + 9;
                self.writer
                    .add_channel_with_id(
                        c.id,
                        c.schema_id,
                        &c.topic,
                        &c.message_encoding,
                        &c.metadata,
                    )
                    .map_err(StorageError::mcap(path))?;
                self.topics.insert(c.id, c.topic);
                Ok(())
            }
            Record::Message { header, data } => {
                let Some(topic) = self.topics.get(&header.channel_id).cloned() else {
                    // A replaced channel's message, or one whose channel was lost.
                    // (An amend's input verified whole: only replaced channels are missing.)
                    self.orphans += u64::from(!self.amending);
                    return Ok(());
                };
                self.stats.count(&topic, header.log_time as i64);
                self.latest = self.latest.max(header.log_time);
                self.held.entry(header.log_time).or_default().push((header, data.into_owned()));
                let release_before = self.latest.saturating_sub(REORDER_NS);
                while self.held.first_key_value().is_some_and(|(t, _)| *t < release_before) {
                    self.write_group()?;
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// Writes the oldest held group in one chunk, with the added messages of its time and,
    /// before them, the earlier added messages that belong to no input message's time.
    fn write_group(&mut self) -> Result<(), StorageError> {
        let Some((upto, group)) = self.held.pop_first() else {
            return Ok(());
        };
        let mut extras: Vec<(u64, u16, &[u8])> = Vec::new();
        let loose: Vec<u64> = self
            .pending
            .range(..upto)
            .map(|(t, _)| *t)
            .filter(|t| !self.input_times.contains(t))
            .collect();
        for t in loose.into_iter().chain(std::iter::once(upto)) {
            for (id, data) in self.pending.remove(&t).unwrap_or_default() {
                extras.push((t, id, data));
            }
        }
        self.write_messages(&extras, &group)
    }

    /// Writes added messages then input messages, closing the chunk first if they would
    /// take it past the limit.
    fn write_messages(
        &mut self,
        extras: &[(u64, u16, &[u8])],
        group: &[(MessageHeader, Vec<u8>)],
    ) -> Result<(), StorageError> {
        let size: usize = extras.iter().map(|(.., d)| d.len() + MESSAGE_OVERHEAD).sum::<usize>()
            + group.iter().map(|(_, d)| d.len() + MESSAGE_OVERHEAD).sum::<usize>();
        let path = self.path;
        if self.chunk_bytes > 0 && self.chunk_bytes + size > crate::episode::CHUNK_BYTES {
            self.writer.flush().map_err(StorageError::mcap(path))?;
            self.chunk_bytes = 0;
        }
        self.chunk_bytes += size;
        for (t, id, data) in extras {
            self.sequence += 1;
            let header = MessageHeader {
                channel_id: *id,
                sequence: self.sequence,
                log_time: *t,
                publish_time: *t,
            };
            self.writer.write_to_known_channel(&header, data).map_err(StorageError::mcap(path))?;
        }
        for (header, data) in group {
            self.writer.write_to_known_channel(header, data).map_err(StorageError::mcap(path))?;
        }
        Ok(())
    }

    fn finish(mut self) -> Result<EpisodeStats, StorageError> {
        while !self.held.is_empty() {
            self.write_group()?;
        }
        // Added messages at no input message's time, or after the last: a group each.
        while let Some((t, items)) = self.pending.pop_first() {
            let extras: Vec<(u64, u16, &[u8])> =
                items.into_iter().map(|(id, d)| (t, id, d)).collect();
            self.write_messages(&extras, &[])?;
        }
        let path = self.path;
        self.writer.finish().map_err(StorageError::mcap(path))?;
        let file = self.writer.into_inner().into_inner().map_err(|e| StorageError::Io {
            path: path.display().to_string(),
            source: e.into_error(),
        })?;
        file.sync_all().map_err(StorageError::io(path))?;
        Ok(self.stats)
    }
}

fn rewrite(
    input: &Path,
    bytes: &[u8],
    output: &Path,
    extra: &[ExtraChannel],
    tolerate_damage: bool,
    limits: &Limits,
) -> Result<RecoverReport, StorageError> {
    let unreadable =
        |reason: String| StorageError::Unreadable { path: input.display().to_string(), reason };
    let mut walker = Walker::new(*limits);
    // First the findings, and the summary's schemas and channels (trusted only if the
    // summary's CRC verifies): a chunk lost early need not take its channels with it.
    let mut summary_defs: Vec<(u8, Vec<u8>)> = Vec::new();
    let mut input_times: HashSet<u64> = HashSet::new();
    let first = walker.walk::<std::convert::Infallible>(bytes, &mut |event| {
        if let Event::Chunk { records } = event {
            // A message's body: channel (2), sequence (4), log time (8), …
            input_times.extend(
                ChunkRecords(records, 0)
                    .flatten()
                    .filter(|(opcode, _)| *opcode == op::MESSAGE)
                    .filter_map(|(_, body)| {
                        Some(u64::from_le_bytes(body.get(6..14)?.try_into().ok()?))
                    }),
            );
        } else if let Event::Record {
            opcode: opcode @ (op::SCHEMA | op::CHANNEL),
            body,
            in_summary: true,
        } = event
        {
            summary_defs.push((opcode, body.to_vec()));
        }
        Ok(())
    });
    let first = match first {
        Ok(w) => w,
        Err(never) => match never {},
    };
    let mut damage: Vec<String> =
        first.damage.iter().map(|d| format!("at {}: {}", d.offset, d.what)).collect();
    if let Some(at) = first.torn_at {
        damage.push(format!("at {at}: the file ends before its footer"));
    }
    if !tolerate_damage && !first.is_clean() {
        return Err(unreadable(damage.join("; ")));
    }
    // Records outside chunks with no CRC of their own (metadata) are proven only by the
    // data section's CRC; a torn file records none, and its records are taken as read.
    let trust_data = first.data_section_verified || !first.data_end_found;
    let mut out = Output::create(output, extra, input_times)?;
    if first.summary_verified {
        // Schemas first: channels refer to them.
        summary_defs.sort_by_key(|(opcode, _)| *opcode);
        for (opcode, body) in &summary_defs {
            out.record(*opcode, body)?;
        }
    }
    let mut records_dropped = 0u64;
    let second = walker.walk::<StorageError>(bytes, &mut |event| {
        match event {
            Event::Chunk { records } => {
                for (opcode, body) in ChunkRecords(records, 0).flatten() {
                    out.record(opcode, body)?;
                }
            }
            Event::Record { opcode, body, in_summary: false } => match opcode {
                op::SCHEMA | op::CHANNEL | op::MESSAGE if trust_data => out.record(opcode, body)?,
                op::METADATA if trust_data => {
                    if let Ok(Record::Metadata(m)) = mcap::parse_record(opcode, body) {
                        out.writer.write_metadata(&m).map_err(StorageError::mcap(output))?;
                    }
                }
                op::ATTACHMENT => match mcap::parse_record(opcode, body) {
                    Ok(Record::Attachment { header, data, crc }) if crc != 0 || trust_data => {
                        out.writer
                            .attach(&mcap::Attachment {
                                log_time: header.log_time,
                                create_time: header.create_time,
                                name: header.name,
                                media_type: header.media_type,
                                data,
                            })
                            .map_err(StorageError::mcap(output))?;
                    }
                    _ => records_dropped += 1,
                },
                op::SCHEMA | op::CHANNEL | op::MESSAGE | op::METADATA => records_dropped += 1,
                _ => {}
            },
            // This walker does not defer chunks.
            Event::Record { .. } | Event::Deferred { .. } => {}
        }
        Ok(())
    });
    let second = match second {
        Ok(w) => w,
        Err(e) => {
            drop(out);
            let _ = std::fs::remove_file(output);
            return Err(e);
        }
    };
    debug_assert_eq!(second.damage, first.damage);
    let orphans = out.orphans;
    if out.stats.messages == 0 {
        drop(out);
        let _ = std::fs::remove_file(output);
        let reason = damage.first().cloned().unwrap_or_else(|| "no messages".into());
        return Err(unreadable(reason));
    }
    let stats = out.finish()?;
    if orphans > 0 {
        damage.push(format!("{orphans} messages whose channel was lost"));
    }
    Ok(RecoverReport {
        stats,
        lost_tail: first.torn_at.is_some(),
        lost: !first.is_clean() || records_dropped > 0 || orphans > 0,
        chunks_kept: first.chunks_ok,
        chunks_dropped: first.chunks_dropped,
        records_dropped,
        stopped_because: damage.first().cloned(),
        damage,
    })
}
