//! Uploads in the catalog: which finished episodes still go to the lab's object store, the
//! parts of an upload under way (so a restarted server resumes it), and what happened.
//! The uploading itself is `vrgps-store`'s; this is its record.

use crate::StorageError;
use crate::catalog::Catalog;
use crate::sql::{Sql, Tx, TxKind, params};

/// An episode waiting for its upload.
#[derive(Debug, Clone, PartialEq)]
pub struct UploadItem {
    /// Id.
    pub id: String,
    /// Rig.
    pub rig: String,
    /// Its file, relative to the data directory (and its object's key under the prefix).
    pub file_path: String,
    /// The catalog's SHA-256 of the file, hex: what the object must hash to.
    pub sha256: String,
    /// The catalog's size.
    pub size_bytes: u64,
    /// The multipart upload under way, if one was started.
    pub multipart_id: Option<String>,
    /// Attempts so far.
    pub attempts: u32,
}

/// Uploads of a set of rigs, for `/metrics`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct UploadCounts {
    /// Finished episodes not uploaded yet.
    pub pending: u64,
    /// Episodes whose upload is confirmed.
    pub uploaded: u64,
    /// Uploaded episodes whose local copy was removed.
    pub local_removed: u64,
}

/// The rigs `rigs` as a SQL list of parameters from `?first` on.
fn rig_list(rigs: &[String], first: usize) -> String {
    (0..rigs.len().max(1)).map(|i| format!("?{}", first + i)).collect::<Vec<_>>().join(", ")
}

fn rig_values(rigs: &[String]) -> Vec<crate::sql::Value> {
    if rigs.is_empty() {
        // No rig matches the empty string (rig ids are 1 to 64 characters).
        return vec!["".into()];
    }
    rigs.iter().map(|r| r.as_str().into()).collect()
}

/// Forgets an episode's upload (its file was rewritten): it is uploaded again.
pub(crate) fn forget_upload(tx: &mut Tx<'_>, id: &str) -> Result<(), StorageError> {
    tx.execute("DELETE FROM upload_parts WHERE episode_id = ?1", params![id])?;
    tx.execute(
        "UPDATE episodes SET upload_state = NULL, multipart_id = NULL, object_key = NULL, \
         uploaded_ns = NULL WHERE id = ?1",
        params![id],
    )?;
    Ok(())
}

impl Catalog {
    /// Finished episodes of `rigs` not uploaded yet, oldest first, at most `limit`: those
    /// complete, incomplete or recovered with their hash, and labelled unless
    /// `labelled_only` is false (a server that does not label).
    pub fn upload_queue(
        &self,
        rigs: &[String],
        labelled_only: bool,
        limit: usize,
    ) -> Result<Vec<UploadItem>, StorageError> {
        let labelled = if labelled_only { "AND labelled_ns IS NOT NULL" } else { "" };
        let sql = format!(
            "SELECT id, rig, file_path, sha256, size_bytes, multipart_id, upload_attempts \
             FROM episodes WHERE rig IN ({}) AND upload_state IS NULL \
             AND state IN ('complete', 'incomplete', 'recovered') AND sha256 IS NOT NULL \
             AND size_bytes IS NOT NULL AND local_removed_ns IS NULL {labelled} \
             ORDER BY started_ns, id LIMIT {}",
            rig_list(rigs, 1),
            limit.max(1)
        );
        let rows = self.conn().query(&sql, &rig_values(rigs))?;
        rows.iter()
            .map(|r| {
                Ok(UploadItem {
                    id: r.get(0)?,
                    rig: r.get(1)?,
                    file_path: r.get(2)?,
                    sha256: r.get(3)?,
                    size_bytes: r.get(4)?,
                    multipart_id: r.get(5)?,
                    attempts: r.get::<i64>(6)?.clamp(0, i64::from(u32::MAX)) as u32,
                })
            })
            .collect()
    }

    /// Records the multipart upload started for an episode (its earlier parts forgotten).
    pub fn upload_started(&mut self, id: &str, multipart_id: &str) -> Result<(), StorageError> {
        self.in_tx(TxKind::Plain, |tx| {
            tx.execute("DELETE FROM upload_parts WHERE episode_id = ?1", params![id])?;
            tx.execute(
                "UPDATE episodes SET multipart_id = ?2 WHERE id = ?1",
                params![id, multipart_id],
            )?;
            Ok(())
        })
    }

    /// Records a part the object store confirmed (its index from 0, and its ETag).
    pub fn upload_part(&mut self, id: &str, part: u32, etag: &str) -> Result<(), StorageError> {
        self.conn().execute(
            "INSERT INTO upload_parts (episode_id, part, etag) VALUES (?1, ?2, ?3) \
             ON CONFLICT (episode_id, part) DO UPDATE SET etag = ?3",
            params![id, part, etag],
        )?;
        Ok(())
    }

    /// The confirmed parts of an episode's upload under way, by index.
    pub fn upload_parts(&self, id: &str) -> Result<Vec<(u32, String)>, StorageError> {
        let rows = self.conn().query(
            "SELECT part, etag FROM upload_parts WHERE episode_id = ?1 ORDER BY part",
            params![id],
        )?;
        rows.iter().map(|r| Ok((r.get(0)?, r.get(1)?))).collect()
    }

    /// Records a confirmed upload (the object hashed to the catalog's SHA-256).
    pub fn upload_done(
        &mut self,
        id: &str,
        object_key: &str,
        at_ns: i64,
    ) -> Result<(), StorageError> {
        self.in_tx(TxKind::Plain, |tx| {
            tx.execute("DELETE FROM upload_parts WHERE episode_id = ?1", params![id])?;
            tx.execute(
                "UPDATE episodes SET upload_state = 'uploaded', object_key = ?2, \
                 uploaded_ns = ?3, multipart_id = NULL, upload_error = NULL, \
                 upload_attempts = upload_attempts + 1 WHERE id = ?1",
                params![id, object_key, at_ns],
            )?;
            Ok(())
        })
    }

    /// Records a failed attempt and why; `restart` forgets the upload under way (the store
    /// no longer has it, or the object did not verify).
    pub fn upload_failed(
        &mut self,
        id: &str,
        reason: &str,
        restart: bool,
    ) -> Result<(), StorageError> {
        self.in_tx(TxKind::Plain, |tx| {
            if restart {
                tx.execute("DELETE FROM upload_parts WHERE episode_id = ?1", params![id])?;
                tx.execute("UPDATE episodes SET multipart_id = NULL WHERE id = ?1", params![id])?;
            }
            tx.execute(
                "UPDATE episodes SET upload_attempts = upload_attempts + 1, upload_error = ?2 \
                 WHERE id = ?1",
                params![id, reason],
            )?;
            Ok(())
        })
    }

    /// Records that an uploaded episode's local copy was removed.
    pub fn local_removed(&mut self, id: &str, at_ns: i64) -> Result<(), StorageError> {
        self.conn().execute(
            "UPDATE episodes SET local_removed_ns = ?2 WHERE id = ?1 AND upload_state = 'uploaded'",
            params![id, at_ns],
        )?;
        Ok(())
    }

    /// Where an episode's object is, once uploaded.
    pub fn object_key(&self, id: &str) -> Result<Option<String>, StorageError> {
        let row = self.conn().query_opt(
            "SELECT object_key FROM episodes WHERE id = ?1 AND upload_state = 'uploaded'",
            params![id],
        )?;
        Ok(row.map(|r| r.get::<Option<String>>(0)).transpose()?.flatten())
    }

    /// Upload counts of `rigs`.
    pub fn upload_counts(&self, rigs: &[String]) -> Result<UploadCounts, StorageError> {
        let sql = format!(
            "SELECT \
             CAST(COALESCE(SUM(CASE WHEN upload_state IS NULL THEN 1 ELSE 0 END), 0) AS BIGINT), \
             CAST(COALESCE(SUM(CASE WHEN upload_state = 'uploaded' THEN 1 ELSE 0 END), 0) AS BIGINT), \
             CAST(COALESCE(SUM(CASE WHEN local_removed_ns IS NOT NULL THEN 1 ELSE 0 END), 0) AS BIGINT) \
             FROM episodes WHERE rig IN ({}) AND state IN ('complete', 'incomplete', 'recovered')",
            rig_list(rigs, 1)
        );
        let row = self.conn().query_opt(&sql, &rig_values(rigs))?;
        let Some(r) = row else { return Ok(UploadCounts::default()) };
        Ok(UploadCounts { pending: r.get(0)?, uploaded: r.get(1)?, local_removed: r.get(2)? })
    }
}
