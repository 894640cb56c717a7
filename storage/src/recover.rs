//! `verify` and `recover`: what a reader can trust in an episode file, and a valid file
//! rebuilt from what can be read of a torn one.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use serde::Serialize;

use crate::StorageError;
use crate::episode::EpisodeStats;
use crate::read::TakeFile;

/// Channels every episode has.
pub const REQUIRED_TOPICS: &[&str] =
    &["/camera/colour", "/camera/depth", "/tf", "/gps/points", "/vrgps/raw/rgbd_frame"];

/// What `verify` found.
#[derive(Debug, Clone, Serialize)]
pub struct VerifyReport {
    /// Counts.
    pub stats: EpisodeStats,
    /// Channels by topic with their message counts.
    pub channels: BTreeMap<String, u64>,
    /// Problems; empty for a good file.
    pub problems: Vec<String>,
}

/// Checks a finished file: it reads to the end (CRCs, chunk and message structure), has a
/// summary with indexes, the required channels, and time order within every channel.
pub fn verify(path: &Path) -> Result<VerifyReport, StorageError> {
    let bytes = std::fs::read(path).map_err(StorageError::io(path))?;
    let mut problems = Vec::new();
    match mcap::Summary::read(&bytes) {
        Ok(Some(summary)) => {
            if summary.chunk_indexes.is_empty() {
                problems.push("no chunk indexes".to_owned());
            }
        }
        Ok(None) => problems.push("no summary section (a torn file?)".to_owned()),
        Err(e) => problems.push(format!("summary: {e}")),
    }
    let mut channels: BTreeMap<String, u64> = BTreeMap::new();
    let mut last: BTreeMap<u16, u64> = BTreeMap::new();
    let mut stats = EpisodeStats::default();
    let stream = match mcap::MessageStream::new(&bytes) {
        Ok(s) => Some(s),
        Err(e) => {
            problems.push(format!("not an MCAP file: {e}"));
            None
        }
    };
    for message in stream.into_iter().flatten() {
        let m = match message {
            Ok(m) => m,
            Err(e) => {
                problems.push(format!("unreadable after {} messages: {e}", stats.messages));
                break;
            }
        };
        *channels.entry(m.channel.topic.clone()).or_default() += 1;
        if last.insert(m.channel.id, m.log_time).is_some_and(|prev| m.log_time < prev) {
            problems.push(format!("{} goes back in time at {}", m.channel.topic, m.log_time));
        }
        stats.count(&m.channel.topic, m.log_time as i64);
    }
    for topic in REQUIRED_TOPICS {
        if !channels.contains_key(*topic) && *topic != "/camera/colour" {
            problems.push(format!("no messages on {topic}"));
        }
    }
    if !channels.contains_key("/camera/colour") && !channels.contains_key("/camera/colour_raw") {
        problems.push("no colour images".to_owned());
    }
    problems.dedup();
    Ok(VerifyReport { stats, channels, problems })
}

/// What `recover` did.
#[derive(Debug, Clone, Serialize)]
pub struct RecoverReport {
    /// What was rescued.
    pub stats: EpisodeStats,
    /// Whether the input ended before its end (something was lost).
    pub lost_tail: bool,
    /// Why reading stopped, if it stopped early.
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

/// Rewrites every record that can be read from `input` (schemas, channels, messages,
/// metadata, attachments; stopping at the first torn or corrupt record) into a new,
/// complete file at `output`.
pub fn recover(input: &Path, output: &Path) -> Result<RecoverReport, StorageError> {
    let bytes = std::fs::read(input).map_err(StorageError::io(input))?;
    rewrite(input, &bytes, output, &[], true)
}

/// Reads the episode at `input` once, asks `channels` which channels to add from what it
/// holds, and writes it with them merged in by log time (and any earlier channel of the
/// same topic left out, so labelling twice replaces the labels) to `<input>.amend`, then
/// renames that over `input`: a crash leaves either the old file or the new one. `input`
/// must be a complete file. Returns the new size, its SHA-256 and what `channels` returned
/// beside the channels.
pub fn amend_take<T>(
    input: &Path,
    channels: impl FnOnce(&TakeFile) -> Result<(Vec<ExtraChannel>, T), StorageError>,
) -> Result<(u64, String, T), StorageError> {
    let bytes = std::fs::read(input).map_err(StorageError::io(input))?;
    let (extra, out) = channels(&crate::read::parse_take(input, &bytes)?)?;
    let output = input.with_extension("mcap.amend");
    let report = rewrite(input, &bytes, &output, &extra, false)?;
    if report.lost_tail {
        let _ = std::fs::remove_file(&output);
        return Err(StorageError::Unreadable {
            path: input.display().to_string(),
            reason: report.stopped_because.unwrap_or_else(|| "no footer".into()),
        });
    }
    std::fs::rename(&output, input).map_err(StorageError::io(input))?;
    let (size, sha256) = crate::hash_file(input)?;
    Ok((size, sha256, out))
}

/// Channel and schema ids of added channels start here (episode writers use far fewer).
const EXTRA_IDS: u16 = 1000;

fn rewrite(
    input: &Path,
    bytes: &[u8],
    output: &Path,
    extra: &[ExtraChannel],
    tolerate_torn: bool,
) -> Result<RecoverReport, StorageError> {
    let unreadable =
        |reason: String| StorageError::Unreadable { path: input.display().to_string(), reason };
    let options = if tolerate_torn {
        enumset::EnumSet::only(mcap::read::Options::IgnoreEndMagic)
    } else {
        enumset::EnumSet::empty()
    };
    let records = mcap::read::ChunkFlattener::new_with_options(bytes, options)
        .map_err(|e| unreadable(e.to_string()))?;
    let file = File::create(output).map_err(StorageError::io(output))?;
    let mut writer = crate::episode::mcap_options(true)
        .create(BufWriter::new(file))
        .map_err(StorageError::mcap(output))?;
    let mut stats = EpisodeStats::default();
    let mut stopped_because = None;
    let mut saw_footer = false;
    let mut channel_topics: BTreeMap<u16, String> = BTreeMap::new();
    let replaced: Vec<&str> = extra.iter().map(|c| c.topic.as_str()).collect();
    // The added channels' messages, merged in as the file's messages pass their times.
    let mut pending: Vec<(u64, u16, &[u8])> = Vec::new();
    for (k, c) in extra.iter().enumerate() {
        let id = EXTRA_IDS + k as u16;
        writer
            .add_schema_with_id(id, &c.schema_name, &c.schema_encoding, &c.schema_data)
            .and_then(|_| {
                writer.add_channel_with_id(id, id, &c.topic, &c.message_encoding, &BTreeMap::new())
            })
            .map_err(StorageError::mcap(output))?;
        pending.extend(c.messages.iter().map(|(t, m)| (*t, id, m.as_slice())));
    }
    pending.sort_by_key(|(t, id, _)| (*t, *id));
    let mut pending = pending.into_iter().peekable();
    let mut sequence = 0u32;
    let mut chunk_bytes = 0usize;
    let mut put_extra =
        |w: &mut mcap::Writer<BufWriter<File>>, upto: u64| -> mcap::McapResult<()> {
            while let Some((t, id, data)) = pending.next_if(|(t, ..)| *t <= upto) {
                sequence += 1;
                let header = mcap::records::MessageHeader {
                    channel_id: id,
                    sequence,
                    log_time: t,
                    publish_time: t,
                };
                w.write_to_known_channel(&header, data)?;
            }
            Ok(())
        };
    use mcap::records::Record;
    for record in records {
        let record = match record {
            Ok(r) => r,
            Err(e) => {
                stopped_because = Some(e.to_string());
                break;
            }
        };
        let w = &mut writer;
        let result = match record {
            // Schemas of channels added by an earlier `amend_take` are replaced with the new ones.
            Record::Schema { header, .. } if !extra.is_empty() && header.id >= EXTRA_IDS => Ok(()),
            Record::Schema { header, data } => {
                w.add_schema_with_id(header.id, &header.name, &header.encoding, &data).map(|_| ())
            }
            Record::Channel(c) => {
                if replaced.contains(&c.topic.as_str()) {
                    Ok(())
                } else {
                    channel_topics.insert(c.id, c.topic.clone());
                    w.add_channel_with_id(
                        c.id,
                        c.schema_id,
                        &c.topic,
                        &c.message_encoding,
                        &c.metadata,
                    )
                    .map(|_| ())
                }
            }
            Record::Message { header, data } => match channel_topics.get(&header.channel_id) {
                Some(topic) => {
                    stats.count(topic, header.log_time as i64);
                    chunk_bytes += data.len();
                    put_extra(w, header.log_time).and_then(|()| {
                        w.write_to_known_channel(&header, &data)?;
                        // Chunks of about the writer's size, which Foxglove reads well.
                        if chunk_bytes > crate::episode::CHUNK_BYTES {
                            chunk_bytes = 0;
                            w.flush()?;
                        }
                        Ok(())
                    })
                }
                // A replaced channel, or a message before its channel.
                None => Ok(()),
            },
            Record::Metadata(m) => w.write_metadata(&m),
            Record::Attachment { header, data, .. } => w.attach(&mcap::Attachment {
                log_time: header.log_time,
                create_time: header.create_time,
                name: header.name,
                media_type: header.media_type,
                data,
            }),
            Record::Footer(_) | Record::DataEnd(_) => {
                saw_footer = true;
                Ok(())
            }
            _ => Ok(()),
        };
        if let Err(e) = result {
            stopped_because = Some(e.to_string());
            break;
        }
    }
    if stats.messages == 0 && channel_topics.is_empty() {
        drop(writer);
        let _ = std::fs::remove_file(output);
        return Err(unreadable(stopped_because.unwrap_or_else(|| "no records".into())));
    }
    put_extra(&mut writer, u64::MAX).map_err(StorageError::mcap(output))?;
    writer.finish().map_err(StorageError::mcap(output))?;
    let file = writer.into_inner().into_inner().map_err(|e| StorageError::Io {
        path: output.display().to_string(),
        source: e.into_error(),
    })?;
    file.sync_all().map_err(StorageError::io(output))?;
    Ok(RecoverReport {
        stats,
        lost_tail: !saw_footer || stopped_because.is_some(),
        stopped_because,
    })
}
