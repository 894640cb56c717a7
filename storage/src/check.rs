//! An MCAP file walked record by record with every check its bytes allow: each record's
//! length against the bytes that remain, each chunk's CRC over its decompressed records,
//! each attachment's CRC, the data section's CRC (in `DataEnd`), the summary section's
//! CRC (in the footer), and the magic at both ends. Nothing is allocated from a length
//! read in the file before that length is checked against the file's size and
//! [`Limits`]; a chunk is decompressed into a buffer of exactly its stated size, which is
//! checked first.
//!
//! The walk never stops at the first damage: past a record it cannot trust it looks for
//! the next chunk that proves itself whole (its CRC), and for the summary through the
//! footer at the end, so [`recover`](crate::recover) keeps every chunk that verifies.
//! Sans-IO: bytes in, events and findings out.

use mcap::records::op;

/// The MCAP magic, at both ends of a file.
pub(crate) const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Opcode and length before every record's body.
pub(crate) const RECORD_HEAD: usize = 9;
/// A footer record: opcode, length, summary start, summary offset start, summary CRC.
const FOOTER_LEN: usize = RECORD_HEAD + 20;
/// A data end record: opcode, length, data section CRC.
const DATA_END_LEN: usize = RECORD_HEAD + 4;

/// What a reader of untrusted files may allocate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// The largest decompressed chunk accepted, bytes (the recorder closes chunks at
    /// 4 MiB; a frame larger than that gets a chunk of its own).
    pub max_chunk_bytes: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits { max_chunk_bytes: 256 << 20 }
    }
}

/// One finding: where in the file, and what.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Damage {
    /// Byte offset of the record (or field) that failed.
    pub offset: u64,
    /// What failed, in words.
    pub what: String,
}

/// What a walk delivers, in file order: `'r` borrows the walker's buffer, `'b` the file.
pub(crate) enum Event<'r, 'b> {
    /// A chunk whose records verified (its CRC matched, or it records none), with its
    /// decompressed records.
    Chunk {
        /// Its records, decompressed.
        records: &'r [u8],
    },
    /// A chunk left for the caller to decompress and check
    /// ([`Walker::chunk_records`]), from a walker made [`Walker::deferring_chunks`] only:
    /// its record's lengths checked, nothing else.
    Deferred {
        /// Its fields.
        chunk: ChunkFields<'b>,
        /// Its record's offset in the file.
        offset: u64,
    },
    /// A whole record outside chunks (lengths checked; an attachment's CRC checked).
    Record {
        /// Its opcode.
        opcode: u8,
        /// Its body.
        body: &'b [u8],
        /// It lies in the summary section (after `DataEnd`).
        in_summary: bool,
    },
}

/// What a walk found.
#[derive(Debug, Clone, Default)]
pub(crate) struct Walk {
    /// Every damage found, in file order.
    pub damage: Vec<Damage>,
    /// The file ends before its footer and end magic (a torn file), and where.
    pub torn_at: Option<u64>,
    /// Chunks delivered, and chunks dropped.
    pub chunks_ok: u64,
    /// See `chunks_ok`.
    pub chunks_dropped: u64,
    /// Bytes of the records of dropped chunks, as far as they can be told.
    pub bytes_dropped: u64,
    /// `DataEnd` was found and its CRC matched (or it records none).
    pub data_section_verified: bool,
    /// A `DataEnd` record was found.
    pub data_end_found: bool,
    /// The footer was found and the summary's CRC matched.
    pub summary_verified: bool,
    /// Chunk index records in the summary.
    pub chunk_indexes: u64,
    /// A summary section with records was found.
    pub has_summary: bool,
}

impl Walk {
    /// Whether nothing is wrong with the file: no damage and not torn.
    pub(crate) fn is_clean(&self) -> bool {
        self.damage.is_empty() && self.torn_at.is_none()
    }

    fn damage(&mut self, offset: usize, what: String) {
        self.damage.push(Damage { offset: offset as u64, what });
    }
}

pub(crate) fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at.checked_add(4)?)?.try_into().ok()?))
}

pub(crate) fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at.checked_add(8)?)?.try_into().ok()?))
}

/// A length-prefixed string (u32 length) at `at` in `b`: its bytes and the offset after it.
pub(crate) fn string_at(b: &[u8], at: usize) -> Option<(&[u8], usize)> {
    let len = usize::try_from(u32_at(b, at)?).ok()?;
    let start = at + 4;
    let end = start.checked_add(len)?;
    Some((b.get(start..end)?, end))
}

/// A chunk record's fields, every length checked against the record.
pub(crate) struct ChunkFields<'a> {
    pub(crate) uncompressed_size: u64,
    uncompressed_crc: u32,
    pub(crate) compression: &'a [u8],
    pub(crate) compressed: &'a [u8],
}

pub(crate) fn chunk_fields(body: &[u8]) -> Result<ChunkFields<'_>, String> {
    // start time (8), end time (8), uncompressed size (8), CRC (4), compression, records
    // length (8), records.
    let uncompressed_size = u64_at(body, 16).ok_or("a chunk header cut short")?;
    let uncompressed_crc = u32_at(body, 24).ok_or("a chunk header cut short")?;
    let (compression, at) = string_at(body, 28).ok_or("a chunk's compression field overruns it")?;
    let records_len = u64_at(body, at).ok_or("a chunk header cut short")?;
    let start = at + 8;
    let remaining = (body.len() - start) as u64;
    if records_len != remaining {
        return Err(format!(
            "a chunk's records claim {records_len} bytes where its record leaves {remaining}"
        ));
    }
    Ok(ChunkFields { uncompressed_size, uncompressed_crc, compression, compressed: &body[start..] })
}

/// The walker's reusable state: the zstd context and the buffer chunks decompress into.
pub(crate) struct Walker {
    limits: Limits,
    zstd: Option<zstd::bulk::Decompressor<'static>>,
    buffer: Vec<u8>,
    /// Chunks are delivered as [`Event::Deferred`], not decompressed.
    defer_chunks: bool,
}

/// What became of one chunk.
enum ChunkResult {
    /// Its records are in the walker's buffer (or, uncompressed, in the file).
    Verified,
    Bad(String),
}

impl Walker {
    pub(crate) fn new(limits: Limits) -> Self {
        Walker {
            limits,
            zstd: zstd::bulk::Decompressor::new().ok(),
            buffer: Vec::new(),
            defer_chunks: false,
        }
    }

    /// A walker that leaves chunks to its caller ([`Event::Deferred`]), which can then
    /// decompress them on several threads, each with a walker of its own. A deferred chunk
    /// counts as delivered; one that [`Walker::chunk_records`] finds bad is the caller's
    /// to report.
    pub(crate) fn deferring_chunks(mut self) -> Self {
        self.defer_chunks = true;
        self
    }

    /// A chunk's records, decompressed and checked as a walk checks them, in a buffer of
    /// their own.
    pub(crate) fn chunk_records(&mut self, fields: &ChunkFields<'_>) -> Result<Vec<u8>, String> {
        match self.chunk(fields) {
            ChunkResult::Verified if fields.compression.is_empty() => {
                Ok(fields.compressed.to_vec())
            }
            ChunkResult::Verified => Ok(std::mem::take(&mut self.buffer)),
            ChunkResult::Bad(e) => Err(e),
        }
    }

    /// Decompresses and checks a chunk's records (into `self.buffer` when compressed).
    fn chunk(&mut self, fields: &ChunkFields<'_>) -> ChunkResult {
        let size = fields.uncompressed_size;
        if size > self.limits.max_chunk_bytes {
            return ChunkResult::Bad(format!(
                "a chunk claims {size} decompressed bytes, over the limit of {}",
                self.limits.max_chunk_bytes
            ));
        }
        let records: &[u8] = match fields.compression {
            b"" => {
                if fields.compressed.len() as u64 != size {
                    return ChunkResult::Bad(format!(
                        "an uncompressed chunk of {} bytes claims {size}",
                        fields.compressed.len()
                    ));
                }
                fields.compressed
            }
            b"zstd" => {
                let Some(zstd) = self.zstd.as_mut() else {
                    return ChunkResult::Bad("no zstd decompressor".into());
                };
                self.buffer.clear();
                // `size` is at most the configured limit here.
                self.buffer.reserve_exact(size as usize);
                match zstd.decompress_to_buffer(fields.compressed, &mut self.buffer) {
                    Ok(n) if n as u64 == size => {}
                    Ok(n) => {
                        return ChunkResult::Bad(format!(
                            "a chunk decompresses to {n} bytes, not the {size} it claims"
                        ));
                    }
                    Err(e) => return ChunkResult::Bad(format!("a chunk does not decompress: {e}")),
                }
                &self.buffer
            }
            other => {
                return ChunkResult::Bad(format!(
                    "a chunk compressed with {:?}, which this reader does not read",
                    String::from_utf8_lossy(other)
                ));
            }
        };
        if fields.uncompressed_crc != 0 {
            let crc = crc32fast::hash(records);
            if crc != fields.uncompressed_crc {
                return ChunkResult::Bad(format!(
                    "the chunk's CRC is {:08x}, its records' {crc:08x}",
                    fields.uncompressed_crc
                ));
            }
        }
        if let Err(e) = check_records(records) {
            return ChunkResult::Bad(e);
        }
        ChunkResult::Verified
    }

    /// The next offset after `from` (before `end`) where a record that proves itself whole
    /// by its own CRC starts: a chunk, or an attachment.
    fn resync(&mut self, bytes: &[u8], from: usize, end: usize) -> Option<usize> {
        let mut at = from;
        while at + RECORD_HEAD <= end {
            let Some(k) =
                bytes[at..end].iter().position(|b| *b == op::CHUNK || *b == op::ATTACHMENT)
            else {
                break;
            };
            let pos = at + k;
            at = pos + 1;
            let Some(len) = u64_at(bytes, pos + 1) else { break };
            let Some(stop) =
                usize::try_from(len).ok().and_then(|l| (pos + RECORD_HEAD).checked_add(l))
            else {
                continue;
            };
            if stop > end {
                continue;
            }
            if bytes[pos] == op::ATTACHMENT {
                let body = &bytes[pos + RECORD_HEAD..stop];
                if u32_at(body, body.len().saturating_sub(4)).is_some_and(|crc| crc != 0)
                    && check_attachment(body).is_ok()
                {
                    return Some(pos);
                }
                continue;
            }
            let Ok(fields) = chunk_fields(&bytes[pos + RECORD_HEAD..stop]) else { continue };
            if !matches!(fields.compression, b"" | b"zstd") || fields.uncompressed_crc == 0 {
                continue;
            }
            if matches!(self.chunk(&fields), ChunkResult::Verified) {
                return Some(pos);
            }
        }
        None
    }

    /// Walks `bytes`, a whole MCAP file or the start of a torn one, calling `visit` with
    /// every chunk and record that verifies, in file order.
    pub(crate) fn walk<'b, E>(
        &mut self,
        bytes: &'b [u8],
        visit: &mut dyn FnMut(Event<'_, 'b>) -> Result<(), E>,
    ) -> Result<Walk, E> {
        let mut walk = Walk::default();
        let len = bytes.len();
        if len < MAGIC.len() {
            walk.damage(0, format!("{len} bytes: not an MCAP file"));
            walk.torn_at = Some(0);
            return Ok(walk);
        }
        if &bytes[..MAGIC.len()] != MAGIC {
            walk.damage(0, "no MCAP magic at the start".into());
        }
        // Where the data section ends, by the footer at the end of the file (if it is
        // there): where a walk that lost its way goes on.
        let tail = tail_data_end(bytes);
        let mut pos = MAGIC.len();
        let mut in_summary = false;
        let mut summary_start = None;
        let mut ended = false;
        while pos < len {
            let lost = |walk: &mut Walk, this: &mut Self, pos: usize, what: String| {
                walk.damage(pos, what);
                let end = tail.unwrap_or(len);
                match this.resync(bytes, pos + 1, end) {
                    Some(next) => Some(next),
                    None if tail.is_some_and(|t| t > pos) => tail,
                    None => None,
                }
            };
            // Damage here: on at the next record that proves itself, or the walk ends.
            macro_rules! resync_or_end {
                ($what:expr) => {
                    match lost(&mut walk, self, pos, $what) {
                        Some(n) => {
                            pos = n;
                            continue;
                        }
                        None => break,
                    }
                };
            }
            if len - pos < RECORD_HEAD {
                walk.torn_at = Some(pos as u64);
                break;
            }
            let opcode = bytes[pos];
            let claimed = u64_at(bytes, pos + 1).unwrap_or(u64::MAX);
            let remain = (len - pos - RECORD_HEAD) as u64;
            if claimed > remain {
                // A torn file's last record, or a damaged length.
                let next = lost(
                    &mut walk,
                    self,
                    pos,
                    format!(
                        "a record (opcode {opcode:#04x}) at {pos} claims {claimed} bytes; {remain} remain"
                    ),
                );
                match next {
                    Some(n) => {
                        pos = n;
                        if opcode == op::CHUNK {
                            walk.chunks_dropped += 1;
                        }
                        continue;
                    }
                    None => {
                        if opcode == op::CHUNK {
                            walk.chunks_dropped += 1;
                            walk.bytes_dropped += remain;
                        }
                        if tail.is_none() {
                            // A last record cut short, with no footer after it: a torn
                            // file, not more damage.
                            walk.damage.pop();
                            walk.torn_at = Some(pos as u64);
                        } else {
                            ended = true;
                        }
                        break;
                    }
                }
            }
            let body_start = pos + RECORD_HEAD;
            let body_end = body_start + claimed as usize;
            let body = &bytes[body_start..body_end];
            let next = body_end;
            match opcode {
                op::CHUNK if !in_summary => {
                    let fields = match chunk_fields(body) {
                        Ok(f) => f,
                        Err(e) => {
                            walk.chunks_dropped += 1;
                            walk.bytes_dropped += claimed;
                            resync_or_end!(format!("chunk at {pos}: {e}"))
                        }
                    };
                    if self.defer_chunks {
                        walk.chunks_ok += 1;
                        visit(Event::Deferred { chunk: fields, offset: pos as u64 })?;
                        pos = next;
                        continue;
                    }
                    match self.chunk(&fields) {
                        ChunkResult::Verified => {
                            walk.chunks_ok += 1;
                            let records = if fields.compression.is_empty() {
                                fields.compressed
                            } else {
                                &self.buffer
                            };
                            visit(Event::Chunk { records })?;
                        }
                        ChunkResult::Bad(e) => {
                            walk.chunks_dropped += 1;
                            walk.bytes_dropped += fields.uncompressed_size.min(claimed);
                            resync_or_end!(format!("chunk at {pos} dropped: {e}"))
                        }
                    }
                }
                // A data end record is 4 bytes, and where the footer says it is: one
                // anywhere else is a damaged opcode, and the chunks after it still count.
                op::DATA_END if !in_summary && (claimed != 4 || tail.is_some_and(|t| t != pos)) => {
                    resync_or_end!(format!("a stray data end record at {pos}"))
                }
                op::DATA_END if !in_summary => {
                    walk.data_end_found = true;
                    // The arm above took every data end record that is not 4 bytes.
                    if let Some(saved) = u32_at(body, 0) {
                        let computed = crc32fast::hash(&bytes[..pos]);
                        if saved != 0 && saved != computed {
                            walk.damage(
                                pos,
                                format!(
                                    "the data section's CRC is {saved:08x}, its bytes' {computed:08x}"
                                ),
                            );
                        } else {
                            walk.data_section_verified = walk.damage.is_empty();
                        }
                    }
                    in_summary = true;
                    summary_start = Some(next);
                }
                // The footer ends the file (but for its magic): one anywhere else is a
                // damaged opcode.
                op::FOOTER if claimed != 20 || next + MAGIC.len() < len => {
                    resync_or_end!(format!("a stray footer at {pos}"))
                }
                op::FOOTER => {
                    ended = true;
                    let start = summary_start.unwrap_or(pos);
                    // The arm above took every footer that is not 20 bytes.
                    if let (Some(stated_start), Some(saved)) = (u64_at(body, 0), u32_at(body, 16)) {
                        if stated_start != 0 && stated_start != start as u64 {
                            walk.damage(
                                pos,
                                format!(
                                    "the footer puts the summary at {stated_start}, not {start}"
                                ),
                            );
                        }
                        let computed = crc32fast::hash(&bytes[start..body_start + 16]);
                        if saved != 0 && saved != computed {
                            walk.damage(
                                pos,
                                format!(
                                    "the summary's CRC is {saved:08x}, its bytes' {computed:08x}"
                                ),
                            );
                        } else {
                            walk.summary_verified = saved != 0;
                        }
                    }
                    match bytes.get(next..) {
                        Some(m) if m == MAGIC => {}
                        Some(m) if m.len() < MAGIC.len() && MAGIC.starts_with(m) => {
                            walk.torn_at = Some(next as u64);
                        }
                        _ => walk.damage(next, "no MCAP magic after the footer".into()),
                    }
                    break;
                }
                op::ATTACHMENT => match check_attachment(body) {
                    Ok(()) => visit(Event::Record { opcode, body, in_summary })?,
                    Err(e) => walk.damage(pos, format!("attachment at {pos}: {e}")),
                },
                op::CHUNK_INDEX if in_summary => {
                    walk.chunk_indexes += 1;
                    walk.has_summary = true;
                    visit(Event::Record { opcode, body, in_summary })?;
                }
                0x00 => resync_or_end!(format!("opcode 0 at {pos}")),
                _ => {
                    walk.has_summary |= in_summary;
                    visit(Event::Record { opcode, body, in_summary })?;
                }
            }
            pos = next;
        }
        if !ended && walk.torn_at.is_none() {
            walk.torn_at = Some(len as u64);
        }
        Ok(walk)
    }
}

/// An attachment record's fields, each length checked against the record, and its CRC
/// (over everything before it) when it records one.
fn check_attachment(body: &[u8]) -> Result<(), String> {
    // log time (8), create time (8), name, media type, data length (8), data, CRC (4).
    let (_, at) = string_at(body, 16).ok_or("its name overruns it")?;
    let (_, at) = string_at(body, at).ok_or("its media type overruns it")?;
    let data_len = u64_at(body, at).ok_or("cut short")?;
    let crc_at = usize::try_from(data_len).ok().and_then(|n| (at + 8).checked_add(n));
    if crc_at.and_then(|c| c.checked_add(4)) != Some(body.len()) {
        return Err(format!("its data claims {data_len} bytes of a {}-byte record", body.len()));
    }
    let crc_at = body.len() - 4;
    let saved = u32_at(body, crc_at).ok_or("cut short")?;
    let computed = crc32fast::hash(&body[..crc_at]);
    if saved != 0 && saved != computed {
        return Err(format!("its CRC is {saved:08x}, its bytes' {computed:08x}"));
    }
    Ok(())
}

/// The records of a decompressed chunk, each length checked against the chunk.
pub(crate) fn check_records(records: &[u8]) -> Result<(), String> {
    for item in ChunkRecords(records, 0) {
        item?;
    }
    Ok(())
}

/// The records of a decompressed chunk: `(opcode, body)`, or why one overruns it.
pub(crate) struct ChunkRecords<'a>(pub &'a [u8], pub usize);

impl<'a> Iterator for ChunkRecords<'a> {
    type Item = Result<(u8, &'a [u8]), String>;

    fn next(&mut self) -> Option<Self::Item> {
        let (records, at) = (self.0, self.1);
        if at >= records.len() {
            return None;
        }
        let end = u64_at(records, at + 1)
            .and_then(|l| usize::try_from(l).ok())
            .and_then(|l| (at + RECORD_HEAD).checked_add(l))
            .filter(|e| *e <= records.len());
        let Some(end) = end else {
            self.1 = records.len();
            return Some(Err(format!("a record in a chunk overruns it at {at}")));
        };
        self.1 = end;
        Some(Ok((records[at], &records[at + RECORD_HEAD..end])))
    }
}

/// Where the data end record is, by the footer at the end of the file, if the file ends
/// with a footer and the magic.
fn tail_data_end(bytes: &[u8]) -> Option<usize> {
    let len = bytes.len();
    let footer = len.checked_sub(MAGIC.len() + FOOTER_LEN)?;
    if &bytes[len - MAGIC.len()..] != MAGIC
        || bytes[footer] != op::FOOTER
        || u64_at(bytes, footer + 1) != Some(20)
    {
        return None;
    }
    let summary_start = usize::try_from(u64_at(bytes, footer + RECORD_HEAD)?).ok()?;
    let data_end =
        if summary_start == 0 { footer } else { summary_start }.checked_sub(DATA_END_LEN)?;
    (data_end >= MAGIC.len() && bytes[data_end] == op::DATA_END).then_some(data_end)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_attachment_whose_data_overruns_its_crc_is_damage_not_a_panic() {
        let mut body = vec![0u8; 16];
        body.extend_from_slice(&1u32.to_le_bytes());
        body.push(b'a');
        body.extend_from_slice(&0u32.to_le_bytes());
        body.extend_from_slice(&2u64.to_le_bytes());
        body.extend_from_slice(b"xy"); // no room for the CRC
        assert!(check_attachment(&body).is_err());
        body.extend_from_slice(&0u32.to_le_bytes());
        assert_eq!(check_attachment(&body), Ok(()), "CRC 0: none recorded");
    }

    #[test]
    fn garbage_and_short_files_are_torn_or_damaged_never_a_panic() {
        let mut walker = Walker::new(Limits::default());
        for bytes in
            [&b""[..], b"\x89MCAP0\r", b"not an mcap file at all", b"\x89MCAP0\r\n\x06\xff\xff"]
        {
            let walk = walker.walk::<()>(bytes, &mut |_| Ok(())).expect("walk");
            assert!(!walk.is_clean(), "{bytes:?}");
        }
        // A chunk claiming more than the limit is not decompressed.
        let mut chunk = vec![0u8; 16];
        chunk.extend_from_slice(&u64::MAX.to_le_bytes());
        chunk.extend_from_slice(&1u32.to_le_bytes());
        chunk.extend_from_slice(&4u32.to_le_bytes());
        chunk.extend_from_slice(b"zstd");
        chunk.extend_from_slice(&3u64.to_le_bytes());
        chunk.extend_from_slice(b"abc");
        let mut file = MAGIC.to_vec();
        file.push(op::CHUNK);
        file.extend_from_slice(&(chunk.len() as u64).to_le_bytes());
        file.extend_from_slice(&chunk);
        let walk = walker.walk::<()>(&file, &mut |_| Ok(())).expect("walk");
        assert_eq!(walk.chunks_dropped, 1);
        assert!(walk.damage[0].what.contains("over the limit"), "{:?}", walk.damage);
    }
}
