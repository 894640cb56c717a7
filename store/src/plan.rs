//! The sans-IO part of uploading: an object's parts, which of them an upload under way
//! still needs, the ETag the store will give the finished object, and when a failed
//! episode is tried again.

use std::ops::Range;
use std::time::Duration;

/// S3's smallest part (all but the last).
pub const MIN_PART_BYTES: u64 = 5 << 20;
/// S3's most parts in one upload.
pub const MAX_PARTS: u64 = 10_000;

/// The byte ranges of a file of `size` bytes in parts of `part_bytes` (raised to S3's
/// minimum, and so that there are at most [`MAX_PARTS`]); one part for an empty file.
pub fn parts(size: u64, part_bytes: u64) -> Vec<Range<u64>> {
    let part = part_bytes.max(MIN_PART_BYTES).max(size.div_ceil(MAX_PARTS));
    if size == 0 {
        return std::iter::once(0..0).collect();
    }
    (0..size.div_ceil(part)).map(|i| i * part..((i + 1) * part).min(size)).collect()
}

/// The parts of `all` not among `done` (indices confirmed by the store).
pub fn missing(all: usize, done: &[u32]) -> Vec<usize> {
    (0..all).filter(|i| !done.iter().any(|d| *d as usize == *i)).collect()
}

/// The ETag an S3 store gives an object completed from parts with these MD5s: the MD5 of
/// the parts' MD5s, `-` and the count (AWS's, MinIO's, Garage's and `s3s-fs`'s; stores
/// that encrypt with their own keys give another, see [`is_multipart_md5_etag`]).
pub fn multipart_etag(part_md5s: &[[u8; 16]]) -> String {
    use md5::Digest as _;
    let mut all = md5::Md5::new();
    for m in part_md5s {
        all.update(m);
    }
    let digest: [u8; 16] = all.finalize().into();
    format!("{}-{}", crate::store::hex(&digest), part_md5s.len())
}

/// Whether `etag` (quotes allowed) has the shape of [`multipart_etag`]'s: 32 hex digits,
/// `-`, a count. Another shape is no digest of the bytes, and the upload is verified by
/// reading the object back.
pub fn is_multipart_md5_etag(etag: &str) -> bool {
    let etag = etag.trim_matches('"');
    etag.split_once('-').is_some_and(|(md5, n)| {
        md5.len() == 32
            && md5.bytes().all(|b| b.is_ascii_hexdigit())
            && !n.is_empty()
            && n.bytes().all(|b| b.is_ascii_digit())
    })
}

/// How long after its `attempts`-th failure an episode is tried again: doubling from
/// `first`, at most `max`.
pub fn backoff(attempts: u32, first: Duration, max: Duration) -> Duration {
    let factor = 2u32.saturating_pow(attempts.saturating_sub(1).min(20));
    first.saturating_mul(factor).min(max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_multipart_etag_is_the_md5_of_the_parts_md5s() {
        // Two parts, "a" and "b" (`md5sum`: 0cc175b9…, 92eb5ffe…); the MD5 of their 32
        // bytes from Python's hashlib.
        let a = hex16("0cc175b9c0f1b6a831c399e269772661");
        let b = hex16("92eb5ffee6ae2fec3ad71c777531578f");
        assert_eq!(multipart_etag(&[a, b]), "96e024ba2074fe77e8e965ba43a704be-2");
        assert!(is_multipart_md5_etag("\"0cc175b9c0f1b6a831c399e269772661-12\""));
        assert!(!is_multipart_md5_etag("0cc175b9c0f1b6a831c399e269772661"));
        assert!(!is_multipart_md5_etag("kms-0cc175b9c0f1b6a831c399e2697726-2"));
    }

    #[test]
    fn parts_cover_the_file_once_at_the_minimum_size_or_more() {
        let p = parts(20 << 20, 8 << 20);
        assert_eq!(p, vec![0..8 << 20, 8 << 20..16 << 20, 16 << 20..20 << 20]);
        let one = |r: std::ops::Range<u64>| std::iter::once(r).collect::<Vec<_>>();
        assert_eq!(parts(100, 8 << 20), one(0..100), "a small file is one part");
        assert_eq!(parts(0, 8 << 20), one(0..0));
        assert_eq!(parts(12 << 20, 1), vec![0..5 << 20, 5 << 20..10 << 20, 10 << 20..12 << 20]);
        let huge = parts(MAX_PARTS * (6 << 20), 5 << 20);
        assert!(huge.len() as u64 <= MAX_PARTS, "{}", huge.len());
        assert_eq!(huge.last().map(|r| r.end), Some(MAX_PARTS * (6 << 20)));
    }

    #[test]
    fn an_upload_under_way_needs_only_its_missing_parts() {
        assert_eq!(missing(5, &[0, 2, 3]), vec![1, 4]);
        assert_eq!(missing(2, &[]), vec![0, 1]);
        assert!(missing(2, &[1, 0]).is_empty());
    }

    #[test]
    fn backoff_doubles_to_its_cap() {
        let (first, max) = (Duration::from_secs(1), Duration::from_secs(60));
        let d: Vec<u64> = (1..=8).map(|a| backoff(a, first, max).as_secs()).collect();
        assert_eq!(d, [1, 2, 4, 8, 16, 32, 60, 60]);
        assert_eq!(backoff(u32::MAX, first, max), max);
    }

    fn hex16(text: &str) -> [u8; 16] {
        let mut out = [0u8; 16];
        for (i, o) in out.iter_mut().enumerate() {
            *o = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).expect("hex");
        }
        out
    }
}
