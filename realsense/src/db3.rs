//! The I/O edge: a `.db3` file (rosbag2's SQLite storage) read in id order, a batch of rows
//! at a time, so memory stays bounded whatever the recording's length.

use std::path::Path;

use rusqlite::{Connection, OpenFlags};
use vrgps_protocol::{CameraInfo, RgbdFrame, TimeSource};

use crate::RealsenseError;
use crate::recording::{Description, Frames, Row};

const BATCH: i64 = 64;

/// An open recording.
pub struct Recording {
    conn: Connection,
    path: String,
    description: Description,
    frames: Frames,
    next_id: i64,
    done: bool,
}

impl Recording {
    /// Opens `path` read-only and reads its static topics.
    pub fn open(path: &Path) -> Result<Self, RealsenseError> {
        let name = path.display().to_string();
        let not = |reason: String| RealsenseError::NotARecording { path: name.clone(), reason };
        if !path.is_file() {
            return Err(not("no such file".into()));
        }
        let conn = Connection::open_with_flags(path, OpenFlags::SQLITE_OPEN_READ_ONLY)
            .map_err(|e| not(e.to_string()))?;
        let sqlite = |source| RealsenseError::Sqlite { path: name.clone(), source };
        let tables: i64 = conn
            .query_row(
                "SELECT count(*) FROM sqlite_master WHERE type = 'table' AND name IN ('topics', 'messages')",
                [],
                |r| r.get(0),
            )
            .map_err(|e| not(e.to_string()))?;
        if tables != 2 {
            return Err(not("no rosbag2 topics and messages tables".into()));
        }
        let mut description = Description::default();
        {
            let mut stmt = conn
                .prepare(
                    "SELECT t.name, t.type, m.data FROM messages m JOIN topics t ON t.id = m.topic_id \
                     WHERE t.name NOT LIKE '%/image/%' ORDER BY m.id",
                )
                .map_err(sqlite)?;
            let mut rows = stmt.query([]).map_err(sqlite)?;
            while let Some(r) = rows.next().map_err(sqlite)? {
                let (topic, msg_type, data): (String, String, Vec<u8>) = (
                    r.get(0).map_err(sqlite)?,
                    r.get(1).map_err(sqlite)?,
                    r.get(2).map_err(sqlite)?,
                );
                description.push(&Row { topic: &topic, msg_type: &msg_type, data: &data })?;
            }
        }
        let frames = Frames::new(&description)?;
        Ok(Recording { conn, path: name, description, frames, next_id: 0, done: false })
    }

    /// Where the frames' host times come from, as of the last frame (mid-exposure until a
    /// frame says otherwise).
    pub fn time_source(&self) -> TimeSource {
        self.frames.time_source.unwrap_or(TimeSource::SensorMidExposure)
    }

    /// The camera description, stamped `host_ns`, with [`Recording::time_source`].
    pub fn camera_info(&self, host_ns: i64) -> Result<CameraInfo, RealsenseError> {
        self.description.camera_info(host_ns, self.time_source())
    }

    /// Frames that never found a partner.
    pub fn unpaired(&self) -> u64 {
        self.frames.unpaired()
    }

    /// The next frame, or `None` at the end of the file.
    pub fn next_frame(&mut self, now_host_ns: i64) -> Result<Option<RgbdFrame>, RealsenseError> {
        let sqlite = |source| RealsenseError::Sqlite { path: self.path.clone(), source };
        while !self.done {
            let mut stmt = self
                .conn
                .prepare_cached(
                    "SELECT m.id, t.name, t.type, m.data FROM messages m JOIN topics t ON t.id = m.topic_id \
                     WHERE m.id > ?1 AND t.name LIKE '%/image/%' ORDER BY m.id LIMIT ?2",
                )
                .map_err(sqlite)?;
            let batch: Vec<(i64, String, String, Vec<u8>)> = stmt
                .query_map([self.next_id, BATCH], |r| {
                    Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?))
                })
                .map_err(sqlite)?
                .collect::<Result<_, _>>()
                .map_err(sqlite)?;
            drop(stmt);
            if batch.is_empty() {
                self.done = true;
                self.frames.finish();
                break;
            }
            let mut found = None;
            for (id, topic, msg_type, data) in &batch {
                self.next_id = *id;
                if let Some(frame) =
                    self.frames.push(&Row { topic, msg_type, data }, now_host_ns)?
                {
                    found = Some(frame);
                    break;
                }
            }
            if found.is_some() {
                return Ok(found);
            }
        }
        Ok(None)
    }
}
