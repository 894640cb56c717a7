//! The labelling rewrite's fast path: the added channels spliced in between the input's
//! chunks, which are copied byte for byte (never decompressed, never compressed again).
//!
//! The episode writer writes every message in log-time order and closes a chunk after
//! each frame ([`crate::episode::HOLD`]), so a frame's time is the end of its chunk: that
//! frame's labels and segmentation, logged at the same time, go in a small chunk of their
//! own right after it (after its message indexes), and the file stays in log-time order
//! through and through, as `mcap doctor` asks. The summary is written anew: the input's
//! schemas and channels, less the replaced ones, with the added ones; every index moved to
//! its record's new offset; the statistics counted from the message indexes.
//!
//! The splice applies only where it can prove the result in order from the input's
//! indexes; anything else (a frame written out of order, chunks from the full rewrite
//! with labels inside them, a file without message indexes) is [`Unfit`], and the caller
//! falls back to the full rewrite, which re-sorts every message.

use std::borrow::Cow;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::ops::Range;
use std::path::Path;
use std::sync::mpsc::SyncSender;

use mcap::records::{ChunkIndex, Record, op};
use sha2::{Digest, Sha256};

use crate::StorageError;
use crate::check::{
    ChunkRecords, Limits, MAGIC, RECORD_HEAD, Walker, chunk_fields, u32_at, u64_at,
};
use crate::recover::{EXTRA_IDS, ExtraChannel};

/// Why an input cannot be spliced (it is rewritten whole instead).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Unfit(pub String);

fn unfit<T>(why: impl Into<String>) -> Result<T, Unfit> {
    Err(Unfit(why.into()))
}

fn u16_at(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(at..at.checked_add(2)?)?.try_into().ok()?))
}

/// Top-level records from `from` to `to`: `(opcode, whole record's range)`.
fn records(bytes: &[u8], from: usize, to: usize) -> Result<Vec<(u8, Range<usize>)>, Unfit> {
    let mut out = Vec::new();
    let mut at = from;
    while at < to {
        let len = u64_at(bytes, at + 1)
            .and_then(|l| usize::try_from(l).ok())
            .and_then(|l| l.checked_add(at + RECORD_HEAD))
            .filter(|end| *end <= to);
        let Some(end) = len else { return unfit(format!("a record overruns at {at}")) };
        out.push((bytes[at], at..end));
        at = end;
    }
    Ok(out)
}

/// An added message: log time, channel id, data.
type Added<'b> = (u64, u16, &'b [u8]);

/// A kept chunk of the input.
struct KeptChunk {
    index: ChunkIndex,
    /// It holds messages (a chunk of schemas and channels only has no times).
    has_messages: bool,
}

/// What to write, found from the input's records and indexes alone.
struct Plan<'b> {
    /// Magic and header record.
    head: &'b [u8],
    /// Data-section records after the header, up to the data end, in file order, with
    /// whether each is copied.
    data: Vec<(u8, Range<usize>, bool)>,
    /// Added messages `(log time, channel id, data)` to write before data record `i`
    /// (`data.len()`: after the last), by `i`.
    slots: BTreeMap<usize, Vec<Added<'b>>>,
    /// Kept chunks by their offset in the input.
    chunks: BTreeMap<u64, KeptChunk>,
    /// Summary schemas and channels kept, as records.
    schemas: Vec<&'b [u8]>,
    channels: Vec<&'b [u8]>,
    /// Summary attachment and metadata indexes, as records (their offsets to be moved).
    attachment_indexes: Vec<&'b [u8]>,
    metadata_indexes: Vec<&'b [u8]>,
    /// Messages per kept channel, from the message indexes.
    counts: BTreeMap<u16, u64>,
    attachments: u32,
    metadata: u32,
    /// Compression of the added chunks: the input's.
    compression: String,
}

/// A message index record's entries `(log time, offset in the chunk's records)`, checked
/// to be one for `channel`.
fn message_index(bytes: &[u8], at: usize, channel: u16) -> Result<Vec<(u64, u64)>, Unfit> {
    let bad = || Unfit(format!("no message index of channel {channel} at {at}"));
    if bytes.get(at) != Some(&op::MESSAGE_INDEX) {
        return Err(bad());
    }
    let len = u64_at(bytes, at + 1).ok_or_else(bad)? as usize;
    let body = bytes.get(at + RECORD_HEAD..at + RECORD_HEAD + len).ok_or_else(bad)?;
    if u16_at(body, 0) != Some(channel) {
        return Err(bad());
    }
    let n = u32_at(body, 2).ok_or_else(bad)? as usize;
    let entries = body.get(6..6 + n).filter(|e| e.len() % 16 == 0).ok_or_else(bad)?;
    Ok(entries.chunks_exact(16).filter_map(|e| Some((u64_at(e, 0)?, u64_at(e, 8)?))).collect())
}

/// The decompressed records of the chunk record at `range`, checked as a walk checks them.
fn chunk_records(bytes: &[u8], range: &Range<usize>) -> Result<Vec<u8>, Unfit> {
    let body = bytes.get(range.start + RECORD_HEAD..range.end).unwrap_or_default();
    let fields = chunk_fields(body).map_err(Unfit)?;
    Walker::new(Limits::default()).chunk_records(&fields).map_err(Unfit)
}

impl<'b> Plan<'b> {
    fn of(bytes: &'b [u8], extra: &'b [ExtraChannel]) -> Result<Self, Unfit> {
        if bytes.len() < 2 * MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
            return unfit("no MCAP magic");
        }
        let footer_at = bytes.len() - MAGIC.len() - RECORD_HEAD - 20;
        if bytes[footer_at] != op::FOOTER {
            return unfit("no footer");
        }
        let summary_start = u64_at(bytes, footer_at + RECORD_HEAD).unwrap_or(0) as usize;
        let data_end_at = summary_start.checked_sub(RECORD_HEAD + 4).filter(|_| summary_start > 0);
        let Some(data_end_at) = data_end_at.filter(|at| bytes.get(*at) == Some(&op::DATA_END))
        else {
            return unfit("no summary");
        };
        let all = records(bytes, MAGIC.len(), data_end_at)?;
        let Some((op::HEADER, header)) = all.first().cloned() else {
            return unfit("no header record first");
        };
        let topics: BTreeSet<&str> = extra.iter().map(|c| c.topic.as_str()).collect();

        // The summary: schemas and channels (less the replaced), indexes, counts.
        let mut schemas = Vec::new();
        let mut channels = Vec::new();
        let mut replaced: BTreeSet<u16> = BTreeSet::new();
        let mut chunk_indexes: Vec<ChunkIndex> = Vec::new();
        let mut attachment_indexes = Vec::new();
        let mut metadata_indexes = Vec::new();
        let (mut attachments, mut metadata) = (0u32, 0u32);
        for (opcode, range) in records(bytes, summary_start, footer_at)? {
            let record = &bytes[range.clone()];
            let body = &record[RECORD_HEAD..];
            match opcode {
                op::SCHEMA => {
                    let id = u16_at(body, 0).unwrap_or(0);
                    if id < EXTRA_IDS {
                        schemas.push(record);
                    }
                }
                op::CHANNEL => match mcap::parse_record(opcode, body) {
                    Ok(Record::Channel(c)) if c.id >= EXTRA_IDS || topics.contains(&*c.topic) => {
                        replaced.insert(c.id);
                    }
                    Ok(Record::Channel(c)) if c.schema_id >= EXTRA_IDS => {
                        return unfit(format!("channel {} has an added channel's schema", c.id));
                    }
                    Ok(_) => channels.push(record),
                    Err(e) => return unfit(e.to_string()),
                },
                op::CHUNK_INDEX => match mcap::parse_record(opcode, body) {
                    Ok(Record::ChunkIndex(c)) => chunk_indexes.push(c),
                    _ => return unfit("a malformed chunk index"),
                },
                op::ATTACHMENT_INDEX => {
                    attachments += 1;
                    attachment_indexes.push(record);
                }
                op::METADATA_INDEX => {
                    metadata += 1;
                    metadata_indexes.push(record);
                }
                _ => {}
            }
        }
        if chunk_indexes.is_empty() {
            return unfit("no chunk indexes");
        }

        // Each chunk: kept (its messages in order, after the chunks before it), or dropped
        // (an earlier splice's added messages only).
        let mut chunks = BTreeMap::new();
        let mut skip: BTreeSet<usize> = BTreeSet::new();
        let mut counts: BTreeMap<u16, u64> = BTreeMap::new();
        let mut latest = 0u64;
        let mut compression = String::new();
        chunk_indexes.sort_by_key(|c| c.chunk_start_offset);
        for index in chunk_indexes {
            let start = index.chunk_start_offset as usize;
            let ids: BTreeSet<u16> = index.message_index_offsets.keys().copied().collect();
            if !ids.is_empty() && ids.is_subset(&replaced) {
                skip.insert(start);
                skip.extend(index.message_index_offsets.values().map(|o| *o as usize));
                continue;
            }
            if !ids.is_disjoint(&replaced) {
                return unfit(format!("the chunk at {start} mixes added channels with others"));
            }
            if chunks.is_empty() {
                compression.clone_from(&index.compression);
            }
            let mut entries = Vec::new();
            for (channel, at) in &index.message_index_offsets {
                let these = message_index(bytes, *at as usize, *channel)?;
                *counts.entry(*channel).or_default() += these.len() as u64;
                entries.extend(these.into_iter().map(|(t, offset)| (offset, t)));
            }
            entries.sort_unstable();
            let has_messages = !entries.is_empty();
            // The first chunk kept holds the writer's schemas and channels (and, written by
            // the full rewrite, the added ones); one without indexed messages may hold
            // anything. Neither may define an added channel, nor hold unindexed messages.
            if chunks.is_empty() || !has_messages {
                let end = start.saturating_add(index.chunk_length as usize).min(data_end_at);
                let records = chunk_records(bytes, &(start..end))?;
                check_definitions(&records, &replaced, &topics, has_messages)?;
            }
            if has_messages {
                if index.message_start_time < latest {
                    return unfit(format!(
                        "the chunk at {start} starts before the one before ends"
                    ));
                }
                if entries.windows(2).any(|w| w[1].1 < w[0].1) {
                    return unfit(format!("the chunk at {start} is not in log-time order"));
                }
                latest = index.message_end_time;
            }
            chunks.insert(index.chunk_start_offset, KeptChunk { index, has_messages });
        }

        // The data section: every record copied but the dropped chunks and their indexes.
        let mut data = Vec::new();
        for (opcode, range) in all.into_iter().skip(1) {
            let copied = match opcode {
                op::CHUNK | op::MESSAGE_INDEX => !skip.contains(&range.start),
                op::MESSAGE => return unfit("a message outside chunks"),
                op::SCHEMA | op::CHANNEL => {
                    let id = u16_at(&bytes[range.clone()], RECORD_HEAD).unwrap_or(0);
                    if id >= EXTRA_IDS || replaced.contains(&id) {
                        return unfit("an added channel defined outside chunks");
                    }
                    true
                }
                _ => true,
            };
            if opcode == op::CHUNK && copied && !chunks.contains_key(&(range.start as u64)) {
                return unfit(format!("the chunk at {} has no index", range.start));
            }
            data.push((opcode, range, copied));
        }

        // Each added message goes before the first kept chunk that ends after it, which
        // must not start before it.
        let mut added: Vec<Added<'_>> = Vec::new();
        for (k, c) in extra.iter().enumerate() {
            let id = EXTRA_IDS + k as u16;
            added.extend(c.messages.iter().map(|(t, m)| (*t, id, m.as_slice())));
        }
        if added.is_empty() {
            return unfit("nothing to add");
        }
        added.sort_by_key(|(t, ..)| *t);
        let timed: Vec<(usize, &ChunkIndex)> = data
            .iter()
            .enumerate()
            .filter(|(_, (opcode, _, copied))| *opcode == op::CHUNK && *copied)
            .filter_map(|(i, (_, range, _))| {
                let c = &chunks[&(range.start as u64)];
                c.has_messages.then_some((i, &c.index))
            })
            .collect();
        let mut slots: BTreeMap<usize, Vec<Added<'_>>> = BTreeMap::new();
        let mut next = 0;
        for m in added {
            while timed.get(next).is_some_and(|(_, c)| c.message_end_time <= m.0) {
                next += 1;
            }
            let slot = match timed.get(next) {
                Some((_, c)) if c.message_start_time < m.0 => {
                    return unfit(format!("an added message at {} falls inside a chunk", m.0));
                }
                // Right after the chunk before (and its message indexes).
                Some((i, _)) => *i,
                None => data.len(),
            };
            slots.entry(slot).or_default().push(m);
        }
        Ok(Plan {
            head: &bytes[..header.end],
            data,
            slots,
            chunks,
            schemas,
            channels,
            attachment_indexes,
            metadata_indexes,
            counts,
            attachments,
            metadata,
            compression,
        })
    }
}

/// A copied chunk's records define no added or replaced channel (nor its schema).
fn check_definitions(
    records: &[u8],
    replaced: &BTreeSet<u16>,
    topics: &BTreeSet<&str>,
    indexed: bool,
) -> Result<(), Unfit> {
    for item in ChunkRecords(records, 0) {
        let (opcode, body) = item.map_err(Unfit)?;
        let clash = match opcode {
            op::SCHEMA => u16_at(body, 0).is_none_or(|id| id >= EXTRA_IDS),
            op::CHANNEL => match mcap::parse_record(opcode, body) {
                Ok(Record::Channel(c)) => {
                    c.id >= EXTRA_IDS || replaced.contains(&c.id) || topics.contains(&*c.topic)
                }
                _ => true,
            },
            op::MESSAGE if indexed => false,
            op::MESSAGE => return unfit("a chunk with messages and no message indexes"),
            _ => true,
        };
        if clash {
            return unfit("a chunk defines an added channel");
        }
    }
    Ok(())
}

/// Record building.
fn record(out: &mut Vec<u8>, opcode: u8, body: impl FnOnce(&mut Vec<u8>)) {
    out.push(opcode);
    let at = out.len();
    out.extend_from_slice(&[0; 8]);
    body(out);
    let len = (out.len() - at - 8) as u64;
    out[at..at + 8].copy_from_slice(&len.to_le_bytes());
}

fn string(out: &mut Vec<u8>, s: &str) {
    out.extend_from_slice(&(s.len() as u32).to_le_bytes());
    out.extend_from_slice(s.as_bytes());
}

/// A map or array: its byte length, then what `items` writes.
fn sized(out: &mut Vec<u8>, items: impl FnOnce(&mut Vec<u8>)) {
    let at = out.len();
    out.extend_from_slice(&[0; 4]);
    items(out);
    let len = (out.len() - at - 4) as u32;
    out[at..at + 4].copy_from_slice(&len.to_le_bytes());
}

/// The output: every byte goes through the data section's CRC (until the data end), the
/// summary's CRC (after it), and to the thread that hashes the file (SHA-256 costs as
/// much as the copy: on the other core, it costs no time).
struct Out<'p, 'b> {
    path: &'p Path,
    file: BufWriter<File>,
    at: u64,
    crc: crc32fast::Hasher,
    hash: SyncSender<Cow<'b, [u8]>>,
    /// Asks the syncing thread to write back what the OS holds so far, every
    /// [`SYNC_EVERY`] bytes (a request while it is still syncing is dropped).
    sync: SyncSender<()>,
}

/// How often the file's pages are written back while it is written: the final sync then
/// waits only for the last of them, not the whole file.
const SYNC_EVERY: u64 = 16 << 20;

impl<'b> Out<'_, 'b> {
    fn put(&mut self, bytes: impl Into<Cow<'b, [u8]>>) -> Result<(), StorageError> {
        let bytes = bytes.into();
        self.file.write_all(&bytes).map_err(StorageError::io(self.path))?;
        self.crc.update(&bytes);
        let before = self.at;
        self.at += bytes.len() as u64;
        if before / SYNC_EVERY != self.at / SYNC_EVERY {
            let _ = self.sync.try_send(());
        }
        self.hash.send(bytes).map_err(|_| StorageError::Io {
            path: self.path.display().to_string(),
            source: std::io::Error::other("the hashing thread stopped"),
        })
    }
}

/// Writes the added messages of one slot as a chunk with its message indexes; returns its
/// index. The first added chunk also defines the added schemas and channels.
fn write_added(
    out: &mut Out<'_, '_>,
    messages: &[Added<'_>],
    definitions: Option<&[u8]>,
    compression: &str,
    sequence: &mut u32,
) -> Result<ChunkIndex, StorageError> {
    let mut records = definitions.map(<[u8]>::to_vec).unwrap_or_default();
    let mut entries: BTreeMap<u16, Vec<(u64, u64)>> = BTreeMap::new();
    for (t, id, data) in messages {
        entries.entry(*id).or_default().push((*t, records.len() as u64));
        *sequence += 1;
        record(&mut records, op::MESSAGE, |b| {
            b.extend_from_slice(&id.to_le_bytes());
            b.extend_from_slice(&sequence.to_le_bytes());
            b.extend_from_slice(&t.to_le_bytes());
            b.extend_from_slice(&t.to_le_bytes());
            b.extend_from_slice(data);
        });
    }
    let (start, end) = (messages[0].0, messages[messages.len() - 1].0);
    let compressed = match compression {
        "zstd" => zstd::bulk::compress(&records, 1).map_err(StorageError::io(out.path))?,
        _ => records.clone(),
    };
    let mut chunk = Vec::with_capacity(compressed.len() + 64);
    record(&mut chunk, op::CHUNK, |b| {
        b.extend_from_slice(&start.to_le_bytes());
        b.extend_from_slice(&end.to_le_bytes());
        b.extend_from_slice(&(records.len() as u64).to_le_bytes());
        b.extend_from_slice(&crc32fast::hash(&records).to_le_bytes());
        string(b, if compression == "zstd" { "zstd" } else { "" });
        b.extend_from_slice(&(compressed.len() as u64).to_le_bytes());
        b.extend_from_slice(&compressed);
    });
    let chunk_start_offset = out.at;
    let chunk_length = chunk.len() as u64;
    out.put(chunk)?;
    let mut indexes = Vec::new();
    let mut message_index_offsets = BTreeMap::new();
    for (id, list) in &entries {
        message_index_offsets.insert(*id, out.at + indexes.len() as u64);
        record(&mut indexes, op::MESSAGE_INDEX, |b| {
            b.extend_from_slice(&id.to_le_bytes());
            sized(b, |b| {
                for (t, offset) in list {
                    b.extend_from_slice(&t.to_le_bytes());
                    b.extend_from_slice(&offset.to_le_bytes());
                }
            });
        });
    }
    let message_index_length = indexes.len() as u64;
    out.put(indexes)?;
    Ok(ChunkIndex {
        message_start_time: start,
        message_end_time: end,
        chunk_start_offset,
        chunk_length,
        message_index_offsets,
        message_index_length,
        compression: if compression == "zstd" { "zstd".into() } else { String::new() },
        compressed_size: compressed.len() as u64,
        uncompressed_size: records.len() as u64,
    })
}

fn chunk_index(out: &mut Vec<u8>, c: &ChunkIndex) {
    record(out, op::CHUNK_INDEX, |b| {
        for v in [c.message_start_time, c.message_end_time, c.chunk_start_offset, c.chunk_length] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        sized(b, |b| {
            for (id, offset) in &c.message_index_offsets {
                b.extend_from_slice(&id.to_le_bytes());
                b.extend_from_slice(&offset.to_le_bytes());
            }
        });
        b.extend_from_slice(&c.message_index_length.to_le_bytes());
        string(b, &c.compression);
        b.extend_from_slice(&c.compressed_size.to_le_bytes());
        b.extend_from_slice(&c.uncompressed_size.to_le_bytes());
    });
}

/// Writes `bytes` (a complete file that verifies whole) with `extra` spliced in to
/// `output`, synced; its size and SHA-256. `Ok(Err(_))`: the input does not fit the splice
/// (nothing is written), and why.
pub(crate) fn splice(
    bytes: &[u8],
    output: &Path,
    extra: &[ExtraChannel],
) -> Result<Result<(u64, String), Unfit>, StorageError> {
    let plan = match Plan::of(bytes, extra) {
        Ok(plan) => plan,
        Err(unfit) => return Ok(Err(unfit)),
    };
    let file = File::create(output).map_err(StorageError::io(output))?;
    let early = file.try_clone().map_err(StorageError::io(output))?;
    std::thread::scope(|scope| {
        let (hash, to_hash) = std::sync::mpsc::sync_channel::<Cow<'_, [u8]>>(64);
        let hasher = scope.spawn(move || {
            let mut sha = Sha256::new();
            for bytes in to_hash {
                sha.update(&bytes);
            }
            crate::hash::hex(sha)
        });
        // Early write-back only saves time; the final sync_all is what makes the file
        // durable, so an error here is left to it.
        let (sync, to_sync) = std::sync::mpsc::sync_channel::<()>(1);
        scope.spawn(move || {
            for () in to_sync {
                let _ = early.sync_data();
            }
        });
        let out = Out {
            path: output,
            file: BufWriter::with_capacity(1 << 20, file),
            at: 0,
            crc: crc32fast::Hasher::new(),
            hash,
            sync,
        };
        let size = write(&plan, bytes, extra, out)?;
        let sha256 = hasher.join().unwrap_or_else(|e| std::panic::resume_unwind(e));
        Ok(Ok((size, sha256)))
    })
}

/// Writes the file `plan` says, synced; its size.
fn write<'b>(
    plan: &Plan<'b>,
    bytes: &'b [u8],
    extra: &[ExtraChannel],
    mut out: Out<'_, 'b>,
) -> Result<u64, StorageError> {
    let output = out.path;
    // The added schemas and channels, defined in the first added chunk and the summary.
    let mut added_schemas = Vec::new();
    let mut added_channels = Vec::new();
    for (k, c) in extra.iter().enumerate() {
        let id = EXTRA_IDS + k as u16;
        record(&mut added_schemas, op::SCHEMA, |b| {
            b.extend_from_slice(&id.to_le_bytes());
            string(b, &c.schema_name);
            string(b, &c.schema_encoding);
            b.extend_from_slice(&(c.schema_data.len() as u32).to_le_bytes());
            b.extend_from_slice(&c.schema_data);
        });
        record(&mut added_channels, op::CHANNEL, |b| {
            b.extend_from_slice(&id.to_le_bytes());
            b.extend_from_slice(&id.to_le_bytes());
            string(b, &c.topic);
            string(b, &c.message_encoding);
            sized(b, |_| {});
        });
    }
    let definitions: Vec<u8> = [added_schemas.as_slice(), added_channels.as_slice()].concat();

    out.put(plan.head)?;
    let mut moved: HashMap<u64, u64> = HashMap::new();
    // Chunk indexes, each with whether it is a kept chunk's (its message indexes still at
    // their old offsets).
    let mut chunk_indexes: Vec<(ChunkIndex, bool)> = Vec::new();
    let mut sequence = 0u32;
    let mut counts = plan.counts.clone();
    for i in 0..=plan.data.len() {
        if let Some(messages) = plan.slots.get(&i) {
            let index = write_added(
                &mut out,
                messages,
                (sequence == 0).then_some(definitions.as_slice()),
                &plan.compression,
                &mut sequence,
            )?;
            for (_, id, _) in messages {
                *counts.entry(*id).or_default() += 1;
            }
            chunk_indexes.push((index, false));
        }
        let Some((opcode, range, copied)) = plan.data.get(i) else { break };
        if !copied {
            continue;
        }
        moved.insert(range.start as u64, out.at);
        if *opcode == op::CHUNK
            && let Some(kept) = plan.chunks.get(&(range.start as u64))
        {
            let mut index = kept.index.clone();
            index.chunk_start_offset = out.at;
            chunk_indexes.push((index, true));
        }
        out.put(&bytes[range.clone()])?;
    }
    // The kept chunks' message indexes moved with them.
    for (c, _) in chunk_indexes.iter_mut().filter(|(_, kept)| *kept) {
        for offset in c.message_index_offsets.values_mut() {
            *offset = moved.get(offset).copied().unwrap_or(*offset);
        }
    }
    let chunk_indexes: Vec<ChunkIndex> = chunk_indexes.into_iter().map(|(c, _)| c).collect();
    let data_crc = out.crc.clone().finalize();
    let mut data_end = Vec::new();
    record(&mut data_end, op::DATA_END, |b| b.extend_from_slice(&data_crc.to_le_bytes()));
    out.put(data_end)?;

    // The summary, with an offset record per group.
    let summary_start = out.at;
    out.crc = crc32fast::Hasher::new();
    let mut summary = Vec::new();
    let mut groups: Vec<(u8, u64, u64)> = Vec::new();
    let mut group = |summary: &mut Vec<u8>, opcode: u8, write: &mut dyn FnMut(&mut Vec<u8>)| {
        let from = summary.len();
        write(summary);
        if summary.len() > from {
            groups.push((opcode, summary_start + from as u64, (summary.len() - from) as u64));
        }
    };
    group(&mut summary, op::SCHEMA, &mut |s| {
        plan.schemas.iter().for_each(|r| s.extend_from_slice(r));
        s.extend_from_slice(&added_schemas);
    });
    group(&mut summary, op::CHANNEL, &mut |s| {
        plan.channels.iter().for_each(|r| s.extend_from_slice(r));
        s.extend_from_slice(&added_channels);
    });
    let timed = || chunk_indexes.iter().filter(|c| !c.message_index_offsets.is_empty());
    let message_start = timed().map(|c| c.message_start_time).min().unwrap_or(0);
    let message_end = timed().map(|c| c.message_end_time).max().unwrap_or(0);
    group(&mut summary, op::STATISTICS, &mut |s| {
        record(s, op::STATISTICS, |b| {
            b.extend_from_slice(&counts.values().sum::<u64>().to_le_bytes());
            b.extend_from_slice(&((plan.schemas.len() + extra.len()) as u16).to_le_bytes());
            b.extend_from_slice(&((plan.channels.len() + extra.len()) as u32).to_le_bytes());
            b.extend_from_slice(&plan.attachments.to_le_bytes());
            b.extend_from_slice(&plan.metadata.to_le_bytes());
            b.extend_from_slice(&(chunk_indexes.len() as u32).to_le_bytes());
            b.extend_from_slice(&message_start.to_le_bytes());
            b.extend_from_slice(&message_end.to_le_bytes());
            sized(b, |b| {
                for (id, n) in &counts {
                    b.extend_from_slice(&id.to_le_bytes());
                    b.extend_from_slice(&n.to_le_bytes());
                }
            });
        });
    });
    group(&mut summary, op::CHUNK_INDEX, &mut |s| {
        chunk_indexes.iter().for_each(|c| chunk_index(s, c));
    });
    // An attachment or metadata index starts with its record's offset.
    let moved_index = |s: &mut Vec<u8>, r: &[u8]| {
        let offset = u64_at(r, RECORD_HEAD).unwrap_or(0);
        s.extend_from_slice(r);
        let at = s.len() - r.len() + RECORD_HEAD;
        let to = moved.get(&offset).copied().unwrap_or(offset);
        s[at..at + 8].copy_from_slice(&to.to_le_bytes());
    };
    group(&mut summary, op::ATTACHMENT_INDEX, &mut |s| {
        plan.attachment_indexes.iter().for_each(|r| moved_index(s, r));
    });
    group(&mut summary, op::METADATA_INDEX, &mut |s| {
        plan.metadata_indexes.iter().for_each(|r| moved_index(s, r));
    });
    let summary_offset_start = summary_start + summary.len() as u64;
    for (opcode, start, length) in groups {
        record(&mut summary, op::SUMMARY_OFFSET, |b| {
            b.push(opcode);
            b.extend_from_slice(&start.to_le_bytes());
            b.extend_from_slice(&length.to_le_bytes());
        });
    }
    // The footer: summary start, summary offsets' start, and the CRC of the summary
    // through those two fields.
    let mut footer = vec![op::FOOTER];
    footer.extend_from_slice(&20u64.to_le_bytes());
    footer.extend_from_slice(&summary_start.to_le_bytes());
    footer.extend_from_slice(&summary_offset_start.to_le_bytes());
    out.put(summary)?;
    out.put(footer)?;
    let summary_crc = out.crc.clone().finalize();
    out.put(summary_crc.to_le_bytes().to_vec())?;
    out.put(&MAGIC[..])?;
    // Dropping `out` ends the hashing thread's input.
    let Out { file, at, .. } = out;
    let file = file.into_inner().map_err(|e| StorageError::Io {
        path: output.display().to_string(),
        source: e.into_error(),
    })?;
    file.sync_all().map_err(StorageError::io(output))?;
    Ok(at)
}
