//! The little piece of OMG CDR (XCDR1, little-endian) that ROS 2 messages in librealsense
//! recordings use: a 4-byte encapsulation header, then primitives aligned to their size
//! relative to the end of the header, strings and sequences as a u32 length and bytes.

use crate::RealsenseError;

/// A reader over one serialised message.
pub(crate) struct Cdr<'a> {
    data: &'a [u8],
    /// Position, counted from the start of `data` (the header is 4 bytes).
    pos: usize,
    topic: &'a str,
}

impl<'a> Cdr<'a> {
    /// Checks the encapsulation header (CDR little-endian, `00 01`).
    pub(crate) fn new(data: &'a [u8], topic: &'a str) -> Result<Self, RealsenseError> {
        let mut cdr = Cdr { data, pos: 0, topic };
        if data.len() < 4 {
            return Err(cdr.error("shorter than the encapsulation header"));
        }
        if data[0..2] != [0x00, 0x01] {
            return Err(cdr.error("not little-endian CDR"));
        }
        cdr.pos = 4;
        Ok(cdr)
    }

    fn error(&self, reason: &'static str) -> RealsenseError {
        RealsenseError::Cdr { topic: self.topic.to_owned(), offset: self.pos, reason }
    }

    fn align(&mut self, n: usize) {
        let rel = self.pos - 4;
        self.pos += (n - rel % n) % n;
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], RealsenseError> {
        let end = self.pos.checked_add(n).filter(|e| *e <= self.data.len());
        let Some(end) = end else { return Err(self.error("ends early")) };
        let out = &self.data[self.pos..end];
        self.pos = end;
        Ok(out)
    }

    /// A u32.
    pub(crate) fn u32(&mut self) -> Result<u32, RealsenseError> {
        self.align(4);
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    /// An i32.
    pub(crate) fn i32(&mut self) -> Result<i32, RealsenseError> {
        Ok(self.u32()? as i32)
    }

    /// A u8.
    pub(crate) fn u8(&mut self) -> Result<u8, RealsenseError> {
        Ok(self.take(1)?[0])
    }

    /// A string (length includes the terminating NUL, which is dropped).
    pub(crate) fn string(&mut self) -> Result<&'a str, RealsenseError> {
        let n = self.u32()? as usize;
        let raw = self.take(n)?;
        let raw = raw.strip_suffix(&[0]).unwrap_or(raw);
        std::str::from_utf8(raw).map_err(|_| self.error("string is not UTF-8"))
    }

    /// A sequence of bytes.
    pub(crate) fn bytes(&mut self) -> Result<&'a [u8], RealsenseError> {
        let n = self.u32()? as usize;
        self.take(n)
    }

    /// A `std_msgs/Header`: stamp and frame id.
    pub(crate) fn header(&mut self) -> Result<(), RealsenseError> {
        self.i32()?;
        self.u32()?;
        self.string()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strings_and_alignment() {
        // header, "ab\0" (len 3), one pad byte, u32 7
        let data = [0, 1, 0, 0, 3, 0, 0, 0, b'a', b'b', 0, 0xee, 7, 0, 0, 0];
        let mut c = Cdr::new(&data, "t").expect("header");
        assert_eq!(c.string().expect("string"), "ab");
        assert_eq!(c.u32().expect("u32"), 7);
        assert!(matches!(c.u32(), Err(RealsenseError::Cdr { offset: 16, .. })));
    }

    #[test]
    fn lengths_past_the_end_are_errors_not_panics() {
        let data = [0, 1, 0, 0, 0xff, 0xff, 0xff, 0xff, 1, 2];
        let mut c = Cdr::new(&data, "t").expect("header");
        assert!(c.bytes().is_err());
        assert!(Cdr::new(&[1, 0, 0, 0], "t").is_err(), "big-endian is refused");
        assert!(Cdr::new(&[0, 1], "t").is_err());
    }
}
