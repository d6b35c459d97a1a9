//! CAN framing: datagrams ([`crate::link::wire`]) segmented into classic CAN frames (8 data
//! bytes) or CAN FD frames (64), over the `embedded-can` [`Frame`] trait, with
//! reassembly, sequence checks and a timeout; the node id is in the CAN identifier so
//! several controllers share one bus.
//!
//! Identifiers (11-bit, CANopen-like): host to node `n` is `0x600 + n`, node `n` to
//! host `0x580 + n`, `n` in `1..=127`. A node ignores every other identifier.
//!
//! Segmentation (first data byte, the protocol control byte):
//!
//! | frame | byte 0 | then |
//! |---|---|---|
//! | single | `0b00LL_LLLL`, `L` = length (0..=63) | the datagram, then padding |
//! | first | `0x40` | total length u16 LE, then data up to the end of the frame |
//! | consecutive | `0x80 \| (k & 0x3f)`, `k` = 1, 2, ... | data; the last frame may be padded |
//!
//! A consecutive frame that repeats the previous one is ignored (a duplicate); one
//! out of sequence, one without a first frame, a message longer
//! than the reassembly buffer, a malformed control byte or a silence longer than the
//! timeout within a message drops the message; the reliable delivery above
//! ([`crate::link::delivery`]) retransmits it. CAN FD frames are padded to the next valid FD
//! length (12, 16, 20, 24, 32, 48, 64 bytes).
//!
//! Why not `can-iso-tp` (0.2.0, looked at for this): it is young (one maintainer, a
//! 0.x series started in 2025), its node owns the CAN transmit and receive halves
//! through its own `embedded-can-interface` traits and a clock trait, so it does the
//! I/O itself, while this core is sans-IO (frames and `now` in, frames out), and its
//! flow-control frames add a round trip per block that our stop-and-wait delivery does
//! not need. The segmentation here is ISO-TP-like (single / first / consecutive with a
//! 4-bit-plus sequence) in about 200 lines, with no flow control and an explicit
//! length in every single frame so that CAN FD padding is unambiguous.

use core::time::Duration;

use embedded_can::{Frame, Id, StandardId};

use crate::link::delivery::Instant;
use crate::link::wire::MAX_DATAGRAM;

/// Largest CAN FD data field.
pub const FD_MAX: usize = 64;
/// Classic CAN data field.
pub const CLASSIC_MAX: usize = 8;

/// Classic CAN or CAN FD frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum FrameFormat {
    /// 8 data bytes per frame.
    Classic,
    /// Up to 64 data bytes per frame.
    Fd,
}

impl FrameFormat {
    /// Data bytes per frame.
    pub const fn payload(self) -> usize {
        match self {
            FrameFormat::Classic => CLASSIC_MAX,
            FrameFormat::Fd => FD_MAX,
        }
    }
}

/// The smallest valid CAN FD data length holding `len` bytes (`None` above 64).
pub const fn fd_length(len: usize) -> Option<usize> {
    match len {
        0..=8 => Some(len),
        9..=12 => Some(12),
        13..=16 => Some(16),
        17..=20 => Some(20),
        21..=24 => Some(24),
        25..=32 => Some(32),
        33..=48 => Some(48),
        49..=64 => Some(64),
        _ => None,
    }
}

/// Identifier of frames from the host to node `node` (1..=127).
pub fn request_id(node: u8) -> Id {
    standard(0x600 + u16::from(node & 0x7f))
}

/// Identifier of frames from node `node` to the host.
pub fn reply_id(node: u8) -> Id {
    standard(0x580 + u16::from(node & 0x7f))
}

fn standard(raw: u16) -> Id {
    // Both sums are below 0x800; ZERO is unreachable but keeps this panic-free.
    Id::Standard(StandardId::new(raw).unwrap_or(StandardId::ZERO))
}

/// A CAN or CAN FD data frame (the type the simulator and the tests use; any other
/// [`Frame`] implementation works with [`Segmenter`] and [`Reassembler`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CanFrame {
    id: Id,
    len: u8,
    data: [u8; FD_MAX],
}

impl CanFrame {
    /// Whether the frame needs CAN FD (more than 8 data bytes).
    pub fn is_fd(&self) -> bool {
        usize::from(self.len) > CLASSIC_MAX
    }
}

impl Frame for CanFrame {
    /// Data frames up to 8 bytes, or of a valid CAN FD length up to 64.
    fn new(id: impl Into<Id>, data: &[u8]) -> Option<Self> {
        let len = data.len();
        if fd_length(len) != Some(len) {
            return None;
        }
        let mut buf = [0u8; FD_MAX];
        buf.get_mut(..len)?.copy_from_slice(data);
        Some(CanFrame {
            id: id.into(),
            len: u8::try_from(len).ok()?,
            data: buf,
        })
    }

    /// Remote frames are not used.
    fn new_remote(_id: impl Into<Id>, _dlc: usize) -> Option<Self> {
        None
    }

    fn is_extended(&self) -> bool {
        matches!(self.id, Id::Extended(_))
    }

    fn is_remote_frame(&self) -> bool {
        false
    }

    fn id(&self) -> Id {
        self.id
    }

    fn dlc(&self) -> usize {
        usize::from(self.len)
    }

    fn data(&self) -> &[u8] {
        self.data.get(..usize::from(self.len)).unwrap_or_default()
    }
}

/// Bits on the wire of a data frame with `len` data bytes, worst-case bit stuffing
/// included (classic: 47 + 8 len + stuff bits; FD at one bit rate throughout, i.e.
/// without bit-rate switching: 67 + 8 len + stuff bits + fixed stuff bits). Used by
/// the simulated bus for its timing.
pub fn frame_bits(len: usize, extended: bool, fd: bool) -> u32 {
    let len = u32::try_from(len.min(FD_MAX)).unwrap_or(64);
    let id_extra = if extended { 20 } else { 0 };
    if fd {
        // SOF..DLC 27 (+18 extended), CRC 17 or 21 with its fixed stuff bits, then
        // delimiters, ACK, EOF, IFS.
        let crc = if len > 16 { 21 + 6 } else { 17 + 5 };
        let stuffed = 27 + id_extra + 8 * len;
        stuffed + stuffed.saturating_sub(1) / 4 + crc + 12
    } else {
        let stuffed = 34 + id_extra + 8 * len;
        stuffed + stuffed.saturating_sub(1) / 4 + 13
    }
}

const SINGLE: u8 = 0x00;
const FIRST: u8 = 0x40;
const CONSECUTIVE: u8 = 0x80;
const KIND_MASK: u8 = 0xc0;
const LOW_MASK: u8 = 0x3f;

/// Why a message could not be sent or was dropped while reassembling.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum CanError {
    /// The datagram is longer than the buffer (bytes announced or given).
    TooLong {
        /// Length.
        len: usize,
    },
    /// A consecutive frame with the wrong index.
    SequenceGap {
        /// Index expected (mod 64).
        expected: u8,
        /// Index received.
        got: u8,
    },
    /// A consecutive frame without a message in progress.
    Unexpected,
    /// A control byte or length that is not valid.
    Malformed,
    /// A message was interrupted by a new one.
    Interrupted,
    /// Silence within a message.
    Timeout,
    /// The frame type cannot carry the data (e.g. FD data in a classic-only type).
    FrameRefused,
}

/// Cuts datagrams into frames. Holds one datagram at a time.
pub struct Segmenter {
    id: Id,
    format: FrameFormat,
    buf: [u8; MAX_DATAGRAM],
    len: usize,
    pos: usize,
    index: u8,
    started: bool,
}

impl Segmenter {
    /// A segmenter sending with identifier `id` in `format` frames.
    pub const fn new(id: Id, format: FrameFormat) -> Self {
        Segmenter {
            id,
            format,
            buf: [0; MAX_DATAGRAM],
            len: 0,
            pos: 0,
            index: 0,
            started: false,
        }
    }

    /// Whether the last datagram has been sent completely.
    pub fn is_idle(&self) -> bool {
        !self.started
    }

    /// Takes `datagram` to send (drops what was left of the previous one).
    pub fn load(&mut self, datagram: &[u8]) -> Result<(), CanError> {
        let len = datagram.len();
        if len > MAX_DATAGRAM || len > usize::from(u16::MAX) {
            return Err(CanError::TooLong { len });
        }
        self.buf
            .get_mut(..len)
            .ok_or(CanError::TooLong { len })?
            .copy_from_slice(datagram);
        self.len = len;
        self.pos = 0;
        self.index = 0;
        self.started = true;
        Ok(())
    }

    /// The next frame of the datagram, `None` when it is complete.
    pub fn next_frame<F: Frame>(&mut self) -> Option<Result<F, CanError>> {
        if !self.started {
            return None;
        }
        let payload = self.format.payload();
        let mut out = [0u8; FD_MAX];
        let data = self.buf.get(..self.len).unwrap_or_default();
        let used = if self.index == 0 {
            let single_room = payload.saturating_sub(1).min(usize::from(LOW_MASK));
            if self.len <= single_room {
                *out.first_mut()? = SINGLE | (self.len as u8 & LOW_MASK);
                out.get_mut(1..1 + self.len)?.copy_from_slice(data);
                self.pos = self.len;
                1 + self.len
            } else {
                let [lo, hi] = (self.len as u16).to_le_bytes();
                out.get_mut(..3)?.copy_from_slice(&[FIRST, lo, hi]);
                let n = payload.saturating_sub(3).min(self.len);
                out.get_mut(3..3 + n)?.copy_from_slice(data.get(..n)?);
                self.pos = n;
                3 + n
            }
        } else {
            let n = payload
                .saturating_sub(1)
                .min(self.len.saturating_sub(self.pos));
            *out.first_mut()? = CONSECUTIVE | (self.index & LOW_MASK);
            out.get_mut(1..1 + n)?
                .copy_from_slice(data.get(self.pos..self.pos + n)?);
            self.pos += n;
            1 + n
        };
        self.index = self.index.wrapping_add(1);
        if self.pos >= self.len {
            self.started = false;
        }
        let frame_len = match self.format {
            FrameFormat::Classic => used,
            FrameFormat::Fd => fd_length(used).unwrap_or(FD_MAX),
        };
        // Padding bytes are 0xCC (as ISO-TP recommends), never read back.
        for b in out.get_mut(used..frame_len).unwrap_or_default() {
            *b = 0xcc;
        }
        Some(F::new(self.id, out.get(..frame_len)?).ok_or(CanError::FrameRefused))
    }
}

/// Reassembles datagrams from frames with one identifier. `N` is the largest datagram.
pub struct Reassembler<const N: usize> {
    id: Id,
    timeout: Duration,
    buf: [u8; N],
    expected: usize,
    len: usize,
    next_index: u8,
    active: bool,
    last_at: Instant,
    dropped: u32,
}

impl<const N: usize> Reassembler<N> {
    /// Accepts frames with identifier `id`; a message in progress is dropped after
    /// `timeout` without a frame.
    pub const fn new(id: Id, timeout: Duration) -> Self {
        Reassembler {
            id,
            timeout,
            buf: [0; N],
            expected: 0,
            len: 0,
            next_index: 1,
            active: false,
            last_at: Instant::ZERO,
            dropped: 0,
        }
    }

    /// Messages dropped so far (gaps, timeouts, malformed frames).
    pub fn dropped(&self) -> u32 {
        self.dropped
    }

    /// Drops a message in progress that has been silent for longer than the timeout.
    pub fn poll(&mut self, now: Instant) -> Option<CanError> {
        if self.active && now.since(self.last_at) > self.timeout {
            self.active = false;
            self.dropped = self.dropped.saturating_add(1);
            return Some(CanError::Timeout);
        }
        None
    }

    /// Takes one frame. Frames with another identifier, and remote frames, give
    /// `None`; a complete datagram gives `Some(Ok(bytes))`; a dropped message
    /// `Some(Err(reason))`.
    pub fn push<F: Frame>(&mut self, now: Instant, frame: &F) -> Option<Result<&[u8], CanError>> {
        if frame.id() != self.id || frame.is_remote_frame() {
            return None;
        }
        let timed_out = self.poll(now);
        let data = frame.data();
        let Some((&pci, rest)) = data.split_first() else {
            return Some(self.fail(CanError::Malformed));
        };
        let interrupted = self.active;
        match pci & KIND_MASK {
            SINGLE => {
                self.active = false;
                let n = usize::from(pci & LOW_MASK);
                let (Some(body), Some(dst)) = (rest.get(..n), self.buf.get_mut(..n)) else {
                    return Some(self.fail(CanError::Malformed));
                };
                dst.copy_from_slice(body);
                if interrupted {
                    self.dropped = self.dropped.saturating_add(1);
                }
                Some(Ok(self.buf.get(..n).unwrap_or_default()))
            }
            FIRST => {
                if interrupted {
                    self.dropped = self.dropped.saturating_add(1);
                }
                self.active = false;
                let (Some(&lo), Some(&hi)) = (rest.first(), rest.get(1)) else {
                    return Some(self.fail(CanError::Malformed));
                };
                let total = usize::from(u16::from_le_bytes([lo, hi]));
                if total > N {
                    return Some(self.fail(CanError::TooLong { len: total }));
                }
                let body = rest.get(2..).unwrap_or_default();
                let n = body.len().min(total);
                let (Some(src), Some(dst)) = (body.get(..n), self.buf.get_mut(..n)) else {
                    return Some(self.fail(CanError::Malformed));
                };
                dst.copy_from_slice(src);
                self.expected = total;
                self.len = n;
                self.next_index = 1;
                self.last_at = now;
                self.active = true;
                self.complete()
            }
            CONSECUTIVE => {
                if !self.active {
                    // A stale tail after a drop or timeout: reported once per frame.
                    let _ = timed_out;
                    return Some(self.fail(CanError::Unexpected));
                }
                let got = pci & LOW_MASK;
                let expected = self.next_index & LOW_MASK;
                // A frame the bus (or a driver's retry) delivered twice: ignore it.
                if got == self.next_index.wrapping_sub(1) & LOW_MASK && self.len > 0 {
                    self.last_at = now;
                    return None;
                }
                if got != expected {
                    self.active = false;
                    return Some(self.fail(CanError::SequenceGap { expected, got }));
                }
                let n = rest.len().min(self.expected.saturating_sub(self.len));
                let end = self.len.saturating_add(n);
                let (Some(src), Some(dst)) = (rest.get(..n), self.buf.get_mut(self.len..end))
                else {
                    self.active = false;
                    return Some(self.fail(CanError::Malformed));
                };
                dst.copy_from_slice(src);
                self.len = end;
                self.next_index = self.next_index.wrapping_add(1);
                self.last_at = now;
                self.complete()
            }
            _ => {
                self.active = false;
                Some(self.fail(CanError::Malformed))
            }
        }
    }

    fn complete(&mut self) -> Option<Result<&[u8], CanError>> {
        if self.active && self.len >= self.expected {
            self.active = false;
            return Some(Ok(self.buf.get(..self.expected).unwrap_or_default()));
        }
        None
    }

    fn fail(&mut self, e: CanError) -> Result<&[u8], CanError> {
        self.dropped = self.dropped.saturating_add(1);
        Err(e)
    }
}

/// Bytes of one frame record of the simulated bus (a byte stream between the
/// simulator and a host, see `teachonce-firmware-sim`): flags (bit 0 extended
/// identifier), data length, identifier u32 LE, two zero bytes, 64 data bytes.
pub const RECORD_LEN: usize = 72;

/// The record of `frame` for the simulated bus.
pub fn encode_record<F: Frame>(frame: &F) -> [u8; RECORD_LEN] {
    let mut out = [0u8; RECORD_LEN];
    let (flags, raw) = match frame.id() {
        Id::Standard(s) => (0u8, u32::from(s.as_raw())),
        Id::Extended(e) => (1u8, e.as_raw()),
    };
    let data = frame.data();
    let len = data.len().min(FD_MAX);
    out[0] = flags;
    out[1] = len as u8;
    out[2..6].copy_from_slice(&raw.to_le_bytes());
    if let (Some(dst), Some(src)) = (out.get_mut(8..8 + len), data.get(..len)) {
        dst.copy_from_slice(src);
    }
    out
}

/// The frame in a record, `None` if the record is not valid.
pub fn decode_record(record: &[u8; RECORD_LEN]) -> Option<CanFrame> {
    let [flags, len, a, b, c, d, ..] = *record;
    let raw = u32::from_le_bytes([a, b, c, d]);
    let id = match flags {
        0 => Id::Standard(StandardId::new(u16::try_from(raw).ok()?)?),
        1 => Id::Extended(embedded_can::ExtendedId::new(raw)?),
        _ => return None,
    };
    let data = record.get(8..8 + usize::from(len))?;
    CanFrame::new(id, data)
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec::Vec;

    use super::*;

    fn frames(datagram: &[u8], node: u8, format: FrameFormat) -> Vec<CanFrame> {
        let mut s = Segmenter::new(request_id(node), format);
        s.load(datagram).unwrap();
        let mut out = Vec::new();
        while let Some(f) = s.next_frame::<CanFrame>() {
            out.push(f.unwrap());
        }
        assert!(s.is_idle());
        out
    }

    #[test]
    fn round_trip_every_length_classic_and_fd() {
        for format in [FrameFormat::Classic, FrameFormat::Fd] {
            for len in [0usize, 1, 6, 7, 8, 60, 63, 64, 100, 500, MAX_DATAGRAM] {
                let datagram: Vec<u8> = (0..len).map(|i| (i * 7 + 3) as u8).collect();
                let fs = frames(&datagram, 5, format);
                for f in &fs {
                    assert!(f.dlc() <= format.payload());
                }
                let mut r =
                    Reassembler::<MAX_DATAGRAM>::new(request_id(5), Duration::from_millis(50));
                let mut got = None;
                for (k, f) in fs.iter().enumerate() {
                    let res = r.push(Instant::from_micros(k as u64), f);
                    if k + 1 < fs.len() {
                        assert!(res.is_none(), "{format:?} len {len} frame {k}");
                    } else {
                        got = res.map(|r| r.unwrap().to_vec());
                    }
                }
                assert_eq!(got.as_deref(), Some(&datagram[..]), "{format:?} len {len}");
            }
        }
    }

    #[test]
    fn classic_frame_counts() {
        assert_eq!(frames(&[1; 7], 1, FrameFormat::Classic).len(), 1);
        // 5 in the first frame, 7 in each consecutive one.
        assert_eq!(frames(&[1; 12], 1, FrameFormat::Classic).len(), 2);
        assert_eq!(frames(&[1; 13], 1, FrameFormat::Classic).len(), 3);
        assert_eq!(frames(&[1; 63], 1, FrameFormat::Fd).len(), 1);
    }

    #[test]
    fn other_nodes_frames_are_ignored_and_gaps_drop_the_message() {
        let datagram: Vec<u8> = (0..40u8).collect();
        let mine = frames(&datagram, 5, FrameFormat::Classic);
        let theirs = frames(&datagram, 6, FrameFormat::Classic);
        let mut r = Reassembler::<MAX_DATAGRAM>::new(request_id(5), Duration::from_millis(50));
        // Interleaved on one bus: node 5 reassembles its own message only.
        let mut got = Vec::new();
        for (a, b) in mine.iter().zip(theirs.iter()) {
            assert!(r.push(Instant::ZERO, b).is_none());
            if let Some(res) = r.push(Instant::ZERO, a) {
                got.push(res.map(<[u8]>::to_vec));
            }
        }
        assert_eq!(got, [Ok(datagram.clone())]);
        // A lost consecutive frame drops the message.
        let mut r = Reassembler::<MAX_DATAGRAM>::new(request_id(5), Duration::from_millis(50));
        let mut results = Vec::new();
        for (k, f) in mine.iter().enumerate() {
            if k == 2 {
                continue;
            }
            if let Some(res) = r.push(Instant::ZERO, f) {
                results.push(res.map(<[u8]>::to_vec));
            }
        }
        assert_eq!(
            results[0],
            Err(CanError::SequenceGap {
                expected: 2,
                got: 3
            })
        );
        assert!(results.iter().all(Result::is_err));
    }

    #[test]
    fn silence_times_out() {
        let datagram: Vec<u8> = (0..40u8).collect();
        let fs = frames(&datagram, 5, FrameFormat::Classic);
        let mut r = Reassembler::<MAX_DATAGRAM>::new(request_id(5), Duration::from_millis(10));
        assert!(r.push(Instant::from_millis(0), &fs[0]).is_none());
        assert_eq!(r.poll(Instant::from_millis(11)), Some(CanError::Timeout));
        assert_eq!(
            r.push(Instant::from_millis(12), &fs[1]),
            Some(Err(CanError::Unexpected))
        );
    }

    #[test]
    fn records_round_trip_and_bit_counts() {
        let f = CanFrame::new(reply_id(3), &[1, 2, 3]).unwrap();
        assert_eq!(decode_record(&encode_record(&f)), Some(f));
        assert!(CanFrame::new(reply_id(3), &[0; 9]).is_none());
        assert!(CanFrame::new(reply_id(3), &[0; 12]).unwrap().is_fd());
        // A classic 8-byte standard frame: 111 bits without stuffing, at most 135 with.
        assert_eq!(frame_bits(8, false, false), 98 + 24 + 13);
    }
}
