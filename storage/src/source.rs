//! Where an episode's bytes come from: a local file, or anything else that reads a range of
//! bytes at an offset (the lab's object store, `vrgps-store`). Readers that go through the
//! MCAP index read the summary, then each chunk record with one ranged read, never the
//! whole file.

use std::collections::HashMap;
use std::io::SeekFrom;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use bytes::Bytes;
use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};

use crate::StorageError;

/// Bytes at offsets: an episode file wherever it is.
pub trait ReadAt: Send + Sync {
    /// The size in bytes.
    fn size(&self) -> Result<u64, StorageError>;
    /// Exactly `len` bytes from `offset` (an error past the end).
    fn read_at(&self, offset: u64, len: usize) -> Result<Bytes, StorageError>;
    /// For messages: the file or the object.
    fn name(&self) -> String;
}

/// A local file.
pub struct LocalFile {
    file: std::fs::File,
    path: PathBuf,
}

impl LocalFile {
    /// Opens `path`.
    pub fn open(path: &Path) -> Result<LocalFile, StorageError> {
        let file = std::fs::File::open(path).map_err(StorageError::io(path))?;
        Ok(LocalFile { file, path: path.to_owned() })
    }
}

impl ReadAt for LocalFile {
    fn size(&self) -> Result<u64, StorageError> {
        Ok(self.file.metadata().map_err(StorageError::io(&self.path))?.len())
    }

    fn read_at(&self, offset: u64, len: usize) -> Result<Bytes, StorageError> {
        use std::os::unix::fs::FileExt as _;
        let mut buf = vec![0u8; len];
        self.file.read_exact_at(&mut buf, offset).map_err(StorageError::io(&self.path))?;
        Ok(Bytes::from(buf))
    }

    fn name(&self) -> String {
        self.path.display().to_string()
    }
}

/// What an episode's MCAP index says: its channels' topics and its chunk records (offset
/// and length of each, in file order).
pub(crate) struct Index {
    pub(crate) channels: HashMap<u16, Arc<str>>,
    pub(crate) chunks: Vec<ChunkAt>,
}

/// One chunk record's place in the file.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ChunkAt {
    pub(crate) offset: u64,
    pub(crate) length: u64,
}

/// Reads that small requests share: blocks of at least `BLOCK` bytes, the last one kept
/// (the summary reader asks for a few bytes at a time).
struct Cursor<'a> {
    source: &'a dyn ReadAt,
    size: u64,
    pos: u64,
    block: Mutex<Option<(u64, Bytes)>>,
}

const BLOCK: u64 = 256 << 10;

impl Cursor<'_> {
    fn read(&mut self, out: &mut [u8]) -> Result<usize, StorageError> {
        let want = (out.len() as u64).min(self.size.saturating_sub(self.pos));
        if want == 0 {
            return Ok(0);
        }
        let mut block = self.block.lock().map_err(|_| poisoned())?;
        let cached = block.as_ref().is_some_and(|(start, b)| {
            self.pos >= *start && self.pos + want <= *start + b.len() as u64
        });
        if !cached {
            let len = BLOCK.max(want).min(self.size - self.pos);
            let bytes = self.source.read_at(self.pos, usize::try_from(len).unwrap_or(0))?;
            *block = Some((self.pos, bytes));
        }
        let Some((start, bytes)) = block.as_ref() else { return Err(poisoned()) };
        let from = usize::try_from(self.pos - start).unwrap_or(0);
        let n = usize::try_from(want).unwrap_or(0);
        out[..n].copy_from_slice(&bytes[from..from + n]);
        self.pos += want;
        Ok(n)
    }
}

fn poisoned() -> StorageError {
    StorageError::CatalogValue("a reader's lock is poisoned".into())
}

/// Reads the summary of the MCAP file in `source` through its footer: channels and chunk
/// indexes.
pub(crate) fn read_index(source: &dyn ReadAt) -> Result<Index, StorageError> {
    let size = source.size()?;
    let unreadable = |reason: String| StorageError::Unreadable { path: source.name(), reason };
    let mut cursor = Cursor { source, size, pos: 0, block: Mutex::new(None) };
    let mut reader =
        SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(size));
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| unreadable(e.to_string()))? {
            SummaryReadEvent::ReadRequest(need) => {
                let read = cursor.read(reader.insert(need))?;
                reader.notify_read(read);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = match to {
                    SeekFrom::Start(p) => Some(p),
                    SeekFrom::End(d) => size.checked_add_signed(d),
                    SeekFrom::Current(d) => cursor.pos.checked_add_signed(d),
                };
                let Some(pos) = pos.filter(|p| *p <= size) else {
                    return Err(unreadable(format!("a seek outside the file: {to:?}")));
                };
                cursor.pos = pos;
                reader.notify_seeked(pos);
            }
        }
    }
    let Some(summary) = reader.finish() else {
        return Err(unreadable("no summary (a torn file: recover it first)".into()));
    };
    let channels =
        summary.channels.iter().map(|(id, c)| (*id, Arc::from(c.topic.as_str()))).collect();
    let mut chunks: Vec<ChunkAt> = summary
        .chunk_indexes
        .iter()
        .map(|c| ChunkAt { offset: c.chunk_start_offset, length: c.chunk_length })
        .collect();
    chunks.sort_by_key(|c| c.offset);
    for c in &chunks {
        if c.offset.checked_add(c.length).is_none_or(|end| end > size) || c.length < 9 {
            return Err(unreadable(format!(
                "a chunk index of {} bytes at {} outside the file",
                c.length, c.offset
            )));
        }
    }
    Ok(Index { channels, chunks })
}

/// The body of a chunk record (after its opcode and length) from the bytes that hold it.
fn chunk_body(source: &dyn ReadAt, at: ChunkAt, record: Bytes) -> Result<Bytes, StorageError> {
    if record.first() != Some(&mcap::records::op::CHUNK) || record.len() < 9 {
        return Err(StorageError::Unreadable {
            path: source.name(),
            reason: format!("no chunk record at {}", at.offset),
        });
    }
    Ok(record.slice(9..))
}

/// Chunks read together in one ranged read: neighbours in the file, at most `SPAN` bytes
/// from the first's start to the last's end (what lies between them, their message
/// indexes, comes along).
struct Span {
    offset: u64,
    length: u64,
    chunks: Vec<ChunkAt>,
}

/// The most one read covers.
const SPAN: u64 = 8 << 20;
/// Reads in flight ahead of the reader.
const AHEAD: usize = 3;

fn spans(chunks: Vec<ChunkAt>) -> std::collections::VecDeque<Span> {
    let mut out: std::collections::VecDeque<Span> = std::collections::VecDeque::new();
    for c in chunks {
        match out.back_mut() {
            Some(s) if c.offset >= s.offset && c.offset + c.length - s.offset <= SPAN => {
                s.length = c.offset + c.length - s.offset;
                s.chunks.push(c);
            }
            _ => out.push_back(Span { offset: c.offset, length: c.length, chunks: vec![c] }),
        }
    }
    out
}

type SpanRead = std::thread::JoinHandle<Result<(Span, Bytes), StorageError>>;

/// The chunk records of an episode in file order, read through its index: neighbouring
/// chunks in one ranged read of up to 8 MiB, three such reads ahead on threads of their
/// own (a remote store's latency hidden behind the decompression of what came before).
pub(crate) struct Chunks {
    source: Arc<dyn ReadAt>,
    spans: std::collections::VecDeque<Span>,
    reading: std::collections::VecDeque<SpanRead>,
    ready: std::collections::VecDeque<Bytes>,
}

impl Chunks {
    pub(crate) fn new(source: Arc<dyn ReadAt>, chunks: Vec<ChunkAt>) -> Chunks {
        Chunks {
            source,
            spans: spans(chunks),
            reading: Default::default(),
            ready: Default::default(),
        }
    }

    fn start_reads(&mut self) {
        while self.reading.len() < AHEAD {
            let Some(span) = self.spans.pop_front() else { return };
            let source = Arc::clone(&self.source);
            self.reading.push_back(std::thread::spawn(move || {
                let len = usize::try_from(span.length).map_err(|_| StorageError::Unreadable {
                    path: source.name(),
                    reason: "a span too large".into(),
                })?;
                let bytes = source.read_at(span.offset, len)?;
                Ok((span, bytes))
            }));
        }
    }
}

impl Iterator for Chunks {
    type Item = Result<Bytes, StorageError>;

    /// The next chunk record's body.
    fn next(&mut self) -> Option<Self::Item> {
        if let Some(chunk) = self.ready.pop_front() {
            return Some(Ok(chunk));
        }
        self.start_reads();
        let read = self.reading.pop_front()?;
        self.start_reads();
        let (span, bytes) = match read.join() {
            Ok(Ok(done)) => done,
            Ok(Err(e)) => return Some(Err(e)),
            Err(_) => {
                return Some(Err(StorageError::Unreadable {
                    path: self.source.name(),
                    reason: "a read thread panicked".into(),
                }));
            }
        };
        for at in span.chunks {
            let from = usize::try_from(at.offset - span.offset).unwrap_or(usize::MAX);
            let to = usize::try_from(at.offset + at.length - span.offset).unwrap_or(usize::MAX);
            let Some(record) = (to <= bytes.len()).then(|| bytes.slice(from..to)) else {
                return Some(Err(StorageError::Unreadable {
                    path: self.source.name(),
                    reason: format!("a short read at {}", span.offset),
                }));
            };
            match chunk_body(self.source.as_ref(), at, record) {
                Ok(body) => self.ready.push_back(body),
                Err(e) => return Some(Err(e)),
            }
        }
        self.ready.pop_front().map(Ok)
    }
}

/// Calls `f` with each record (opcode, body) of a decompressed chunk; an error if one is
/// cut short.
pub(crate) fn for_each_record(
    chunk: &Bytes,
    mut f: impl FnMut(u8, Bytes) -> Result<(), StorageError>,
    cut_short: impl Fn(usize) -> StorageError,
) -> Result<(), StorageError> {
    let mut at = 0usize;
    while at < chunk.len() {
        let len = chunk
            .get(at + 1..at + 9)
            .map(|b| u64::from_le_bytes(b.try_into().unwrap_or_default()))
            .and_then(|len| usize::try_from(len).ok());
        let end = len.and_then(|len| (at + 9).checked_add(len)).filter(|e| *e <= chunk.len());
        let Some(end) = end else { return Err(cut_short(at)) };
        f(chunk[at], chunk.slice(at + 9..end))?;
        at = end;
    }
    Ok(())
}

/// A message record's channel, log time and data (channel 2 bytes, sequence 4, log time 8,
/// publish time 8, then the data).
pub(crate) fn message_parts(body: &Bytes) -> Option<(u16, u64, Bytes)> {
    if body.len() < 22 {
        return None;
    }
    let channel = u16::from_le_bytes([body[0], body[1]]);
    let at = u64::from_le_bytes(body[6..14].try_into().ok()?);
    Some((channel, at, body.slice(22..)))
}
