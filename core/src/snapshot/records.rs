//! Fortran-style records (a 4-byte length before and after each payload) over a
//! `Read + Seek` stream, shared by the snapshot and the group-catalogue readers: every marker
//! checked against its partner and against the stream's length before anything is allocated.

use std::io::{Read, Seek, SeekFrom};

use super::SnapshotError;
use super::gadget::Endian;

/// A record found in the stream: where its leading marker is and how long its payload is.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Span {
    pub(crate) offset: u64,
    pub(crate) payload: u64,
}

impl Span {
    pub(crate) fn data(&self) -> u64 {
        self.offset + 4
    }

    pub(crate) fn end(&self) -> u64 {
        self.offset + 8 + self.payload
    }
}

/// A stream with its start and length, offsets relative to the start.
pub(crate) struct Stream<'a, R> {
    r: &'a mut R,
    start: u64,
    pub(crate) len: u64,
    /// Current position relative to `start`, so sequential reads do not seek (a seek discards a
    /// `BufReader`'s buffer).
    at: u64,
}

impl<'a, R: Read + Seek> Stream<'a, R> {
    pub(crate) fn new(r: &'a mut R) -> Result<Self, SnapshotError> {
        let io = |source| SnapshotError::Io { offset: 0, source };
        let start = r.stream_position().map_err(io)?;
        let end = r.seek(SeekFrom::End(0)).map_err(io)?;
        r.seek(SeekFrom::Start(start)).map_err(io)?;
        Ok(Self {
            r,
            start,
            len: end.saturating_sub(start),
            at: 0,
        })
    }

    /// Reads exactly `buf.len()` bytes at `offset`; `block` names what is being read.
    pub(crate) fn read_at(
        &mut self,
        offset: u64,
        buf: &mut [u8],
        block: &str,
    ) -> Result<(), SnapshotError> {
        let needed = buf.len() as u64;
        if offset.checked_add(needed).is_none_or(|end| end > self.len) {
            return Err(SnapshotError::Truncated {
                block: block.to_string(),
                offset,
                needed,
            });
        }
        if self.at != offset {
            self.r
                .seek(SeekFrom::Start(self.start + offset))
                .map_err(|source| SnapshotError::Io { offset, source })?;
            self.at = offset;
        }
        // Keep `at` unknown until the read succeeds, so a failed read forces a seek next time.
        self.at = u64::MAX;
        self.r.read_exact(buf).map_err(|source| {
            if source.kind() == std::io::ErrorKind::UnexpectedEof {
                SnapshotError::Truncated {
                    block: block.to_string(),
                    offset,
                    needed,
                }
            } else {
                SnapshotError::Io { offset, source }
            }
        })?;
        self.at = offset + needed;
        Ok(())
    }

    pub(crate) fn marker(
        &mut self,
        offset: u64,
        block: &str,
        endian: Endian,
    ) -> Result<u64, SnapshotError> {
        let mut b = [0; 4];
        self.read_at(offset, &mut b, block)?;
        Ok(u64::from(endian.u32(b)))
    }

    /// Reads the leading marker of the record at `offset`, lets `check` reject a payload size
    /// before the bounds are tested (a corrupt marker is reported as such, not as a truncation),
    /// then checks that the record fits and that its trailing marker matches.
    pub(crate) fn record(
        &mut self,
        offset: u64,
        block: &str,
        endian: Endian,
        check: impl FnOnce(u64) -> Result<(), String>,
    ) -> Result<Span, SnapshotError> {
        let payload = self.marker(offset, block, endian)?;
        check(payload).map_err(|detail| SnapshotError::Corrupt {
            block: block.to_string(),
            offset,
            detail,
        })?;
        let span = Span { offset, payload };
        if span.end() > self.len {
            return Err(SnapshotError::Truncated {
                block: block.to_string(),
                offset,
                needed: payload + 8,
            });
        }
        let trailing = self.marker(span.end() - 4, block, endian)?;
        if trailing != payload {
            return Err(SnapshotError::Corrupt {
                block: block.to_string(),
                offset,
                detail: format!(
                    "leading record marker {payload} differs from trailing marker {trailing} at byte {}",
                    span.end() - 4
                ),
            });
        }
        Ok(span)
    }

    pub(crate) fn payload(&mut self, span: Span, block: &str) -> Result<Vec<u8>, SnapshotError> {
        // `record` has checked the span against the stream length, so this is bounded.
        let mut buf = vec![0u8; span.payload as usize];
        self.read_at(span.data(), &mut buf, block)?;
        Ok(buf)
    }
}
