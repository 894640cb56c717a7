//! A fast encoder of 8-bit RGB PNGs (sans-IO), for the export's colour crops.
//!
//! Each row is filtered with PNG's Sub filter, and the filtered bytes go into one dynamic
//! Huffman deflate block whose code is built for the image: literals, and runs of zeros
//! (flat stretches, the crop's padding) as matches at distance 1, with no other matching.
//! Literals are coded two at a time from a table of byte pairs. This takes less than half
//! the time of the fastest general encoder (fdeflate, which had cost a quarter of the
//! export's time) and makes smaller files, because the code fits the image. Codes are at
//! most 12 bits long, so two pairs always fit the 64-bit bit buffer between flushes. The
//! same pixels give the same bytes.

/// Longest literal/length code.
const MAX_BITS: u8 = 12;
/// Symbols of the literal/length alphabet sent (0–255, end of block 256, lengths 257–285).
const LITLEN: usize = 286;
const END_OF_BLOCK: usize = 256;
/// Match lengths: the first length of each length symbol, and its extra bits (RFC 1951).
const LENGTH_BASE: [u16; 29] = [
    3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 15, 17, 19, 23, 27, 31, 35, 43, 51, 59, 67, 83, 99, 115, 131,
    163, 195, 227, 258,
];
const LENGTH_EXTRA: [u8; 29] =
    [0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4, 5, 5, 5, 5, 0];
/// Bytes per 8-byte word counted for the literals' code.
const SAMPLE: usize = 64;
/// The order code-length code lengths are sent in.
const CL_ORDER: [usize; 19] = [16, 17, 18, 0, 8, 7, 9, 6, 10, 5, 11, 4, 12, 3, 13, 2, 14, 1, 15];

/// An 8-bit RGB PNG of `pixels` (`width × height × 3` bytes, row-major).
///
/// # Panics
/// When `pixels` is not `width × height × 3` bytes long, or the image is empty.
pub fn rgb8(pixels: &[u8], width: u32, height: u32) -> Vec<u8> {
    let stride = width as usize * 3;
    assert_eq!(pixels.len(), stride * height as usize, "an RGB image of its size");
    rgb8_rows(width, height, |y, row| row.copy_from_slice(&pixels[y as usize * stride..][..stride]))
}

/// An 8-bit RGB PNG `width × height` whose rows `row(y, out)` writes (all of `out`, `width
/// × 3` bytes), so an image need not be put together first.
///
/// # Panics
/// When the image is empty.
pub fn rgb8_rows(width: u32, height: u32, mut row: impl FnMut(u32, &mut [u8])) -> Vec<u8> {
    let stride = width as usize * 3;
    assert!(stride > 0 && height > 0, "an image of at least one pixel");
    // The filtered rows: a filter byte (1, Sub) and each byte less the one a pixel before.
    let mut filtered = Vec::with_capacity((stride + 1) * height as usize);
    let mut pixels = vec![0u8; stride];
    for y in 0..height {
        row(y, &mut pixels);
        filtered.push(1u8);
        filtered.extend_from_slice(&pixels[..3]);
        filtered.extend(pixels[3..].iter().zip(&pixels).map(|(b, a)| b.wrapping_sub(*a)));
    }
    let mut adler = simd_adler32::Adler32::new();
    adler.write(&filtered);

    let mut out = Vec::new();
    out.extend_from_slice(b"\x89PNG\r\n\x1a\n");
    let mut ihdr = [0u8; 13];
    ihdr[..4].copy_from_slice(&width.to_be_bytes());
    ihdr[4..8].copy_from_slice(&height.to_be_bytes());
    // 8 bits, RGB, deflate, adaptive filtering, no interlace.
    ihdr[8..].copy_from_slice(&[8, 2, 0, 0, 0]);
    chunk(&mut out, b"IHDR", &ihdr);
    // IDAT: its length is patched in once the stream is written.
    let idat_at = out.len();
    out.extend_from_slice(&[0, 0, 0, 0]);
    out.extend_from_slice(b"IDAT");
    // zlib: deflate with a 32 KiB window, fastest (FCHECK makes it a multiple of 31).
    out.extend_from_slice(&[0x78, 0x01]);
    // Room for a third of the bytes: a crop codes to about that (more is made when needed).
    let mut bits = BitWriter::new(out, filtered.len() / 3 + 1024);
    deflate(&filtered, &mut bits);
    let mut out = bits.finish();
    out.extend_from_slice(&adler.finish().to_be_bytes());
    let idat_len = (out.len() - idat_at - 8) as u32;
    out[idat_at..idat_at + 4].copy_from_slice(&idat_len.to_be_bytes());
    let crc = crc32fast::hash(&out[idat_at + 4..]);
    out.extend_from_slice(&crc.to_be_bytes());
    chunk(&mut out, b"IEND", &[]);
    out
}

/// Appends a PNG chunk.
fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    let start = out.len();
    out.extend_from_slice(kind);
    out.extend_from_slice(data);
    let crc = crc32fast::hash(&out[start..]);
    out.extend_from_slice(&crc.to_be_bytes());
}

/// Bits into bytes, least significant first, as deflate packs them (each flush stores
/// eight bytes and keeps the whole ones).
struct BitWriter {
    out: Vec<u8>,
    acc: u64,
    n: u32,
}

impl BitWriter {
    /// A writer appending to `out`, with room for about `bytes` more to begin with.
    fn new(mut out: Vec<u8>, bytes: usize) -> BitWriter {
        out.reserve(bytes + 8);
        BitWriter { out, acc: 0, n: 0 }
    }

    /// Adds `len` bits; the caller flushes before 57 bits are pending.
    #[inline(always)]
    fn put(&mut self, bits: u32, len: u32) {
        self.acc |= u64::from(bits) << self.n;
        self.n += len;
    }

    /// Moves the whole bytes pending to the output.
    #[inline(always)]
    fn flush(&mut self) {
        let bytes = self.n / 8;
        let keep = self.out.len() + bytes as usize;
        self.out.extend_from_slice(&self.acc.to_le_bytes());
        self.out.truncate(keep);
        // At most 7 bytes: the shift is below 64.
        self.acc >>= bytes * 8;
        self.n -= bytes * 8;
    }

    /// Pads to a whole byte and gives the output.
    fn finish(mut self) -> Vec<u8> {
        self.n = self.n.div_ceil(8) * 8;
        self.flush();
        self.out
    }
}

/// The runs of zeros the encoder codes as matches, `(start, len)` in order: each holds a
/// whole 8-byte word of zeros (at a multiple of 8 from the end of the run before) and the
/// zeros on either side of it.
fn zero_runs(data: &[u8]) -> Vec<(usize, usize)> {
    let word = |i: usize| data.get(i..i + 8).is_some_and(|w| w == [0; 8]);
    let mut runs = Vec::new();
    let (mut i, mut from) = (0usize, 0usize);
    while i + 8 <= data.len() {
        if word(i) {
            let mut start = i;
            while start > from && data[start - 1] == 0 {
                start -= 1;
            }
            let mut end = i + 8;
            while word(end) {
                end += 8;
            }
            while data.get(end) == Some(&0) {
                end += 1;
            }
            runs.push((start, end - start));
            (i, from) = (end, end);
        } else {
            i += 8;
        }
    }
    runs
}

/// The matches at distance 1 (3–258 long) that code a zero run after its first zero, a
/// literal; `left` zeros (at most two) remain after them, coded as literals.
struct Matches {
    left: usize,
}

impl Matches {
    /// The matches of a run of `len` zeros.
    fn of(len: usize) -> Matches {
        Matches { left: len - 1 }
    }
}

impl Iterator for Matches {
    type Item = usize;

    fn next(&mut self) -> Option<usize> {
        if self.left < 3 {
            return None;
        }
        // Never leave one or two behind a full match when a shorter one would take them.
        let take = if self.left > 258 && self.left - 258 < 3 { 256 } else { self.left.min(258) };
        self.left -= take;
        Some(take)
    }
}

/// The length symbol (index into `LENGTH_BASE`) of each match length 0–258.
fn length_symbols() -> [u8; 259] {
    let mut table = [0u8; 259];
    for (len, sym) in table.iter_mut().enumerate().skip(3) {
        *sym = if len == 258 {
            28
        } else {
            LENGTH_BASE[..28].iter().rposition(|b| usize::from(*b) <= len).unwrap_or(0) as u8
        };
    }
    table
}

/// `data` as one final dynamic-Huffman deflate block.
fn deflate(data: &[u8], bits: &mut BitWriter) {
    let symbol_of = length_symbols();
    let runs = zero_runs(data);
    // How often each symbol is used. Literals are counted on one 8-byte word in every
    // `SAMPLE` bytes between the runs (a byte histogram of the whole image took longer
    // than coding it), and every literal gets a code, sampled or not; the runs' matches
    // are counted exactly.
    let mut freq = [0u32; LITLEN];
    let mut at = 0;
    for &(start, len) in runs.iter().chain([&(data.len(), 0)]) {
        for word in data[at..start].chunks(SAMPLE) {
            for b in &word[..word.len().min(8)] {
                freq[usize::from(*b)] += 1;
            }
        }
        at = start + len;
    }
    for f in &mut freq[..256] {
        *f = *f * (SAMPLE as u32 / 8) + 1;
    }
    freq[END_OF_BLOCK] = 1;
    for &(_, len) in &runs {
        for m in Matches::of(len) {
            freq[257 + usize::from(symbol_of[m])] += 1;
        }
    }
    let lengths = code_lengths(&freq, MAX_BITS);
    let codes = canonical_codes(&lengths);
    write_header(&lengths, bits);

    // Each literal's code in the low 24 bits and its length above, and the same for every
    // pair of bytes (the first byte's code first).
    let lit: Vec<u32> = (0..256).map(|s| codes[s] | (u32::from(lengths[s]) << 24)).collect();
    let mut pair: Vec<u32> = Vec::with_capacity(1 << 16);
    for &b in &lit {
        pair.extend(lit.iter().map(|&a| {
            let la = a >> 24;
            ((a & 0xFF_FFFF) | ((b & 0xFF_FFFF) << la)) | ((la + (b >> 24)) << 24)
        }));
    }
    let put = |bits: &mut BitWriter, e: u32| bits.put(e & 0xFF_FFFF, e >> 24);
    let literals = |bits: &mut BitWriter, seg: &[u8]| {
        let mut words = seg.chunks_exact(8);
        for w in &mut words {
            // Two pairs (at most 48 bits) between flushes.
            put(bits, pair[usize::from(u16::from_le_bytes([w[0], w[1]]))]);
            put(bits, pair[usize::from(u16::from_le_bytes([w[2], w[3]]))]);
            bits.flush();
            put(bits, pair[usize::from(u16::from_le_bytes([w[4], w[5]]))]);
            put(bits, pair[usize::from(u16::from_le_bytes([w[6], w[7]]))]);
            bits.flush();
        }
        for b in words.remainder() {
            put(bits, lit[usize::from(*b)]);
            bits.flush();
        }
    };
    let mut at = 0;
    for &(start, len) in &runs {
        literals(bits, &data[at..start]);
        put(bits, lit[0]);
        bits.flush();
        let mut matches = Matches::of(len);
        for m in &mut matches {
            let sym = usize::from(symbol_of[m]);
            let code = 257 + sym;
            bits.put(codes[code], u32::from(lengths[code]));
            let extra = u32::from(LENGTH_EXTRA[sym]);
            bits.put((m - usize::from(LENGTH_BASE[sym])) as u32, extra);
            // Distance 1: distance code 0, one bit long (code 0).
            bits.put(0, 1);
            bits.flush();
        }
        for _ in 0..matches.left {
            put(bits, lit[0]);
        }
        bits.flush();
        at = start + len;
    }
    literals(bits, &data[at..]);
    bits.put(codes[END_OF_BLOCK], u32::from(lengths[END_OF_BLOCK]));
    bits.flush();
}

/// The block header: final, dynamic, the literal/length code lengths and two one-bit
/// distance codes, themselves Huffman-coded.
fn write_header(litlen: &[u8], bits: &mut BitWriter) {
    // BFINAL = 1, BTYPE = 2 (dynamic).
    bits.put(0b101, 3);
    let mut all = litlen.to_vec();
    all.extend_from_slice(&[1, 1]);
    // The lengths as code-length symbols: 0–15 as themselves, zero runs as 17 (3–10) and
    // 18 (11–138), with their extra bits.
    let mut symbols: Vec<(u8, u32, u32)> = Vec::new();
    let mut i = 0;
    while i < all.len() {
        let zeros = all[i..].iter().take_while(|l| **l == 0).count().min(138);
        if zeros >= 11 {
            symbols.push((18, (zeros - 11) as u32, 7));
            i += zeros;
        } else if zeros >= 3 {
            symbols.push((17, (zeros - 3) as u32, 3));
            i += zeros;
        } else {
            symbols.push((all[i], 0, 0));
            i += 1;
        }
    }
    let mut freq = [0u32; 19];
    for (s, _, _) in &symbols {
        freq[usize::from(*s)] += 1;
    }
    let cl_lengths = code_lengths(&freq, 7);
    let cl_codes = canonical_codes(&cl_lengths);
    let sent = CL_ORDER.iter().rposition(|s| cl_lengths[*s] > 0).map_or(4, |p| (p + 1).max(4));
    bits.put((LITLEN - 257) as u32, 5);
    // Two distance codes.
    bits.put(1, 5);
    bits.put((sent - 4) as u32, 4);
    bits.flush();
    for s in &CL_ORDER[..sent] {
        bits.put(u32::from(cl_lengths[*s]), 3);
        bits.flush();
    }
    for (s, extra, extra_len) in symbols {
        let s = usize::from(s);
        bits.put(cl_codes[s], u32::from(cl_lengths[s]));
        bits.put(extra, extra_len);
        bits.flush();
    }
}

/// Huffman code lengths for `freq`, none longer than `limit`: at least two symbols get a
/// code (so the code is complete, as inflaters require), and frequencies are halved until
/// the longest code fits (at worst all are equal and the code is balanced).
///
/// # Panics
/// When `limit` bits cannot code every symbol of `freq`.
fn code_lengths(freq: &[u32], limit: u8) -> Vec<u8> {
    assert!(freq.len() <= 1 << limit, "{} symbols in {limit} bits", freq.len());
    let mut f = freq.to_vec();
    // A second symbol where fewer than two are used.
    for s in 0..f.len() {
        if f.iter().filter(|x| **x > 0).count() >= 2 {
            break;
        }
        if f[s] == 0 {
            f[s] = 1;
        }
    }
    loop {
        let lengths = huffman_lengths(&f);
        if lengths.iter().all(|l| *l <= limit) {
            return lengths;
        }
        for x in f.iter_mut().filter(|x| **x > 0) {
            *x = x.div_ceil(2);
        }
    }
}

/// Unlimited Huffman code lengths of the symbols with a frequency (at least two; ties
/// broken by symbol, so the same frequencies give the same code).
fn huffman_lengths(freq: &[u32]) -> Vec<u8> {
    let mut leaves: Vec<(u64, usize)> =
        freq.iter().enumerate().filter(|(_, f)| **f > 0).map(|(s, f)| (u64::from(*f), s)).collect();
    leaves.sort_unstable();
    let n = leaves.len();
    // Nodes 0..n are the leaves in order, then the merged ones: two queues, both sorted.
    let mut weight: Vec<u64> = leaves.iter().map(|l| l.0).collect();
    let mut parent = vec![usize::MAX; 2 * n];
    let (mut leaf, mut inner) = (0usize, n);
    let take = |weight: &Vec<u64>, leaf: &mut usize, inner: &mut usize| -> usize {
        if *leaf < n && (*inner >= weight.len() || weight[*leaf] <= weight[*inner]) {
            *leaf += 1;
            *leaf - 1
        } else {
            *inner += 1;
            *inner - 1
        }
    };
    while weight.len() + 1 < 2 * n {
        let a = take(&weight, &mut leaf, &mut inner);
        let b = take(&weight, &mut leaf, &mut inner);
        let node = weight.len();
        weight.push(weight[a] + weight[b]);
        parent[a] = node;
        parent[b] = node;
    }
    // Parents come after their children: from the root down, each is one deeper.
    let mut depth = vec![0u8; 2 * n];
    for node in (0..weight.len().saturating_sub(1)).rev() {
        depth[node] = depth[parent[node]] + 1;
    }
    let mut lengths = vec![0u8; freq.len()];
    for (k, (_, s)) in leaves.iter().enumerate() {
        lengths[*s] = depth[k];
    }
    lengths
}

/// Canonical codes for `lengths` (RFC 1951, 3.2.2), bit-reversed for LSB-first packing.
fn canonical_codes(lengths: &[u8]) -> Vec<u32> {
    let mut count = [0u32; 16];
    for l in lengths.iter().filter(|l| **l > 0) {
        count[usize::from(*l)] += 1;
    }
    let mut next = [0u32; 16];
    let mut code = 0u32;
    for bits in 1..16 {
        code = (code + count[bits - 1]) << 1;
        next[bits] = code;
    }
    lengths
        .iter()
        .map(|l| {
            let l = usize::from(*l);
            if l == 0 {
                return 0;
            }
            let c = next[l];
            next[l] += 1;
            c.reverse_bits() >> (32 - l)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode(png_bytes: &[u8]) -> (u32, u32, Vec<u8>) {
        let decoder = png::Decoder::new(std::io::Cursor::new(png_bytes));
        let mut reader = decoder.read_info().expect("a PNG");
        let mut buf = vec![0; reader.output_buffer_size().expect("size")];
        let info = reader.next_frame(&mut buf).expect("a frame");
        assert_eq!(info.color_type, png::ColorType::Rgb);
        assert_eq!(info.bit_depth, png::BitDepth::Eight);
        buf.truncate(info.buffer_size());
        (info.width, info.height, buf)
    }

    /// A SplitMix64 stream.
    fn noise(seed: u64, n: usize) -> Vec<u8> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
                let mut z = s;
                z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                (z ^ (z >> 31)) as u8
            })
            .collect()
    }

    /// A smooth image with a little noise and a band of zeros, like a padded crop.
    fn crop_like(w: u32, h: u32) -> Vec<u8> {
        let n = (w * h * 3) as usize;
        let grain = noise(9, n);
        (0..n)
            .map(|i| {
                let (x, y) = ((i / 3) as u32 % w, (i / 3) as u32 / w);
                if y * 4 > h * 3 {
                    0
                } else {
                    ((x / 5 + y / 7 + i as u32 % 3 * 40) as u8).wrapping_add(grain[i] & 3)
                }
            })
            .collect()
    }

    #[test]
    fn images_decode_to_their_pixels() {
        let (w, h) = (97u32, 61u32);
        let n = (w * h * 3) as usize;
        let mut sparse = vec![0u8; n];
        sparse[n / 2..n / 2 + 700].copy_from_slice(&noise(3, 700));
        for pixels in [crop_like(w, h), noise(1, n), vec![0; n], vec![200; n], sparse] {
            assert_eq!(decode(&rgb8(&pixels, w, h)), (w, h, pixels));
        }
        // Tiny images, and long zero runs across rows (runs over 258 go in pieces).
        for (w, h) in [(1u32, 1u32), (2, 3), (1, 200), (640, 4)] {
            let pixels = noise(w.into(), (w * h * 3) as usize);
            assert_eq!(decode(&rgb8(&pixels, w, h)), (w, h, pixels));
            let zeros = vec![0u8; (w * h * 3) as usize];
            assert_eq!(decode(&rgb8(&zeros, w, h)), (w, h, zeros));
        }
    }

    #[test]
    fn zero_runs_of_every_length_decode() {
        // Filtered runs of 1 to 600 zeros between noise, in one row, at every alignment.
        for len in (1..40).chain([255, 256, 257, 258, 259, 260, 261, 262, 516, 517, 600]) {
            for offset in 0..8 {
                let mut row = noise(len as u64, 30 + offset);
                row.extend(std::iter::repeat_n(0, len));
                row.extend(noise(len as u64 + 1, 31));
                let w = row.len().div_ceil(3) as u32;
                row.resize(w as usize * 3, 9);
                // The pixels whose Sub filter gives `row`: its running sum a pixel apart.
                let mut pixels = row;
                for i in 3..pixels.len() {
                    pixels[i] = pixels[i].wrapping_add(pixels[i - 3]);
                }
                assert_eq!(decode(&rgb8(&pixels, w, 1)), (w, 1, pixels), "run {len}");
            }
        }
    }

    #[test]
    fn codes_are_complete_and_limited() {
        // Skewed frequencies that an unlimited code would give 20+ bit codes.
        let skewed = |n: usize| -> Vec<u32> { (0..n).map(|s| 1 << (s % 30)).collect() };
        for (n, limit) in [(LITLEN, 9u8), (LITLEN, 12), (LITLEN, 15), (19, 7), (19, 5)] {
            let lengths = code_lengths(&skewed(n), limit);
            assert!(lengths.iter().all(|l| *l >= 1 && *l <= limit), "{n} {limit}");
            let kraft: f64 = lengths.iter().map(|l| 0.5f64.powi(i32::from(*l))).sum();
            assert!((kraft - 1.0).abs() < 1e-12, "complete: {kraft}");
        }
        // One symbol used: a second gets a code too.
        let mut one = vec![0u32; 19];
        one[5] = 9;
        let lengths = code_lengths(&one, 7);
        assert_eq!(lengths.iter().filter(|l| **l > 0).count(), 2);
    }

    #[test]
    fn equal_pixels_give_equal_bytes_and_crops_compress() {
        let (w, h) = (640u32, 640u32);
        let pixels = crop_like(w, h);
        let a = rgb8(&pixels, w, h);
        assert_eq!(a, rgb8(&pixels, w, h));
        // Two bits of grain a byte over three quarters of the image, zeros below: under
        // a third of the raw size.
        assert!(a.len() * 3 < pixels.len(), "{} of {}", a.len(), pixels.len());
    }
}
