//! Little-endian primitive readers and writers with offset-carrying, validating reads.

use bytes::Bytes;

use crate::error::{DecodeError, EncodeError};
use crate::messages::MAX_STRING_LEN;

/// How far a quaternion's norm may be from 1 before it is refused.
pub(crate) const UNIT_QUATERNION_TOLERANCE: f32 = 0.01;

/// Reads a payload held in a [`Bytes`], so byte fields are slices of it and never copied.
pub(crate) struct Reader {
    buf: Bytes,
    pos: usize,
    /// Offset of `buf[0]` within the frame, so errors report frame offsets.
    base: usize,
}

impl Reader {
    pub(crate) fn new(buf: Bytes, base: usize) -> Self {
        Reader { buf, pos: 0, base }
    }

    /// Frame offset of the next byte.
    pub(crate) fn offset(&self) -> usize {
        self.base + self.pos
    }

    pub(crate) fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }

    fn take(&mut self, field: &'static str, n: usize) -> Result<&[u8], DecodeError> {
        if self.remaining() < n {
            return Err(DecodeError::Truncated {
                field,
                offset: self.offset(),
                needed: n,
                available: self.remaining(),
            });
        }
        let start = self.pos;
        self.pos += n;
        Ok(&self.buf[start..start + n])
    }

    fn array<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], DecodeError> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(field, N)?);
        Ok(out)
    }

    pub(crate) fn u8(&mut self, field: &'static str) -> Result<u8, DecodeError> {
        Ok(self.array::<1>(field)?[0])
    }

    pub(crate) fn u16(&mut self, field: &'static str) -> Result<u16, DecodeError> {
        Ok(u16::from_le_bytes(self.array(field)?))
    }

    pub(crate) fn u32(&mut self, field: &'static str) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.array(field)?))
    }

    pub(crate) fn u64(&mut self, field: &'static str) -> Result<u64, DecodeError> {
        Ok(u64::from_le_bytes(self.array(field)?))
    }

    pub(crate) fn i64(&mut self, field: &'static str) -> Result<i64, DecodeError> {
        Ok(i64::from_le_bytes(self.array(field)?))
    }

    /// A 0/1 byte.
    pub(crate) fn bool(&mut self, field: &'static str) -> Result<bool, DecodeError> {
        let offset = self.offset();
        match self.u8(field)? {
            0 => Ok(false),
            1 => Ok(true),
            v => Err(DecodeError::InvalidValue { field, offset, value: f64::from(v) }),
        }
    }

    /// An enum byte mapped through `from`.
    pub(crate) fn enum_u8<T>(
        &mut self,
        field: &'static str,
        from: impl Fn(u8) -> Option<T>,
    ) -> Result<T, DecodeError> {
        let offset = self.offset();
        let v = self.u8(field)?;
        from(v).ok_or(DecodeError::InvalidValue { field, offset, value: f64::from(v) })
    }

    /// A finite `f32`.
    pub(crate) fn f32(&mut self, field: &'static str) -> Result<f32, DecodeError> {
        let offset = self.offset();
        let v = f32::from_le_bytes(self.array(field)?);
        if v.is_finite() {
            Ok(v)
        } else {
            Err(DecodeError::NonFinite { field, offset, value: f64::from(v) })
        }
    }

    /// A finite `f64`.
    pub(crate) fn f64(&mut self, field: &'static str) -> Result<f64, DecodeError> {
        let offset = self.offset();
        let v = f64::from_le_bytes(self.array(field)?);
        if v.is_finite() { Ok(v) } else { Err(DecodeError::NonFinite { field, offset, value: v }) }
    }

    /// A finite `f32` within `[lo, hi]`.
    pub(crate) fn f32_in(
        &mut self,
        field: &'static str,
        lo: f32,
        hi: f32,
    ) -> Result<f32, DecodeError> {
        let offset = self.offset();
        let v = self.f32(field)?;
        if (lo..=hi).contains(&v) {
            Ok(v)
        } else {
            Err(DecodeError::InvalidValue { field, offset, value: f64::from(v) })
        }
    }

    /// A finite `f32` strictly greater than zero.
    pub(crate) fn f32_positive(&mut self, field: &'static str) -> Result<f32, DecodeError> {
        let offset = self.offset();
        let v = self.f32(field)?;
        if v > 0.0 {
            Ok(v)
        } else {
            Err(DecodeError::InvalidValue { field, offset, value: f64::from(v) })
        }
    }

    pub(crate) fn vec3(&mut self, field: &'static str) -> Result<[f32; 3], DecodeError> {
        Ok([self.f32(field)?, self.f32(field)?, self.f32(field)?])
    }

    /// Four finite floats, not checked for unit length.
    pub(crate) fn quat_raw(&mut self, field: &'static str) -> Result<[f32; 4], DecodeError> {
        Ok([self.f32(field)?, self.f32(field)?, self.f32(field)?, self.f32(field)?])
    }

    /// A unit quaternion `[x, y, z, w]`.
    pub(crate) fn quat(&mut self, field: &'static str) -> Result<[f32; 4], DecodeError> {
        let offset = self.offset();
        let q = self.quat_raw(field)?;
        check_unit(field, offset, q)?;
        Ok(q)
    }

    /// A `u16`-length-prefixed UTF-8 string of at most [`MAX_STRING_LEN`] bytes.
    pub(crate) fn string(&mut self, field: &'static str) -> Result<String, DecodeError> {
        let offset = self.offset();
        let len = usize::from(self.u16(field)?);
        if len > MAX_STRING_LEN {
            return Err(DecodeError::InvalidString {
                field,
                offset,
                problem: "longer than 1024 bytes",
            });
        }
        let raw = self.take(field, len)?;
        std::str::from_utf8(raw).map(str::to_owned).map_err(|_| DecodeError::InvalidString {
            field,
            offset,
            problem: "not valid UTF-8",
        })
    }

    /// A `u32`-length-prefixed byte field, returned as a slice of the input (no copy).
    pub(crate) fn blob(&mut self, field: &'static str) -> Result<Bytes, DecodeError> {
        let len = self.u32(field)? as usize;
        let start = self.pos;
        self.take(field, len)?;
        Ok(self.buf.slice(start..start + len))
    }
}

/// Checks that a quaternion has unit length within [`UNIT_QUATERNION_TOLERANCE`].
pub(crate) fn check_unit(
    field: &'static str,
    offset: usize,
    q: [f32; 4],
) -> Result<(), DecodeError> {
    let norm = q.iter().map(|c| c * c).sum::<f32>().sqrt();
    if (norm - 1.0).abs() <= UNIT_QUATERNION_TOLERANCE {
        Ok(())
    } else {
        Err(DecodeError::NotUnitQuaternion { field, offset, norm })
    }
}

/// Appends little-endian fields to a buffer.
pub(crate) struct Writer<'a> {
    pub(crate) out: &'a mut Vec<u8>,
}

impl Writer<'_> {
    pub(crate) fn u8(&mut self, v: u8) {
        self.out.push(v);
    }
    pub(crate) fn bool(&mut self, v: bool) {
        self.out.push(u8::from(v));
    }
    pub(crate) fn u16(&mut self, v: u16) {
        self.out.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn u32(&mut self, v: u32) {
        self.out.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn u64(&mut self, v: u64) {
        self.out.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn i64(&mut self, v: i64) {
        self.out.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn f32(&mut self, v: f32) {
        self.out.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn f64(&mut self, v: f64) {
        self.out.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn floats(&mut self, v: &[f32]) {
        for x in v {
            self.f32(*x);
        }
    }
    pub(crate) fn string(&mut self, field: &'static str, s: &str) -> Result<(), EncodeError> {
        if s.len() > MAX_STRING_LEN {
            return Err(EncodeError::StringTooLong { field, len: s.len(), max: MAX_STRING_LEN });
        }
        self.u16(s.len() as u16);
        self.out.extend_from_slice(s.as_bytes());
        Ok(())
    }
    pub(crate) fn blob(&mut self, data: &[u8]) -> Result<(), EncodeError> {
        let len = u32::try_from(data.len()).map_err(|_| EncodeError::Oversize {
            length: data.len(),
            max: crate::MAX_PAYLOAD_LEN,
        })?;
        self.u32(len);
        self.out.extend_from_slice(data);
        Ok(())
    }
}
