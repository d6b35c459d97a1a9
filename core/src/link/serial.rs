//! Serial framing: a datagram ([`crate::link::wire`]: postcard + CRC-32) is COBS-encoded,
//! protected by Reed-Solomon parity ([`crate::link::fec`]) and ended by a `0x00`
//! delimiter, so a receiver corrects up to [`CORRECTABLE`](fec::CORRECTABLE) wrong bytes in each block,
//! and one that joins mid-stream, or sees a delimiter garbled, resynchronises at the
//! next delimiter.
//!
//! A frame is `C P_1 .. P_b 0x00`: `C` the COBS bytes (zero-free), cut into `b`
//! blocks of nearly equal length (the first `len % b` one longer) of at most
//! [`MAX_DATA`] bytes each, and `P_i` the [`PARITY`] parity symbols of block `i`
//! packed 7 bits to a byte with the high bit set ([`PACKED_PARITY`] bytes, never
//! zero). The code covers the COBS bytes rather than the datagram because a wrong
//! COBS code byte moves every zero after it (one wrong byte would become many);
//! the layout follows from the frame's length alone ([`frame_layout`]), so no header
//! byte can be garbled into a wrong one. The CRC-32 stays the final check.
//!
//! [`FrameAccumulator`] is the raw twin of postcard's
//! `postcard::accumulator::CobsAccumulator`: the same algorithm (collect bytes up to
//! a delimiter into a fixed buffer, decode COBS in place, on overflow drop the frame
//! and resume at the next delimiter), but it corrects the frame first and returns the
//! decoded datagram so that the CRC is checked *before* postcard sees the bytes
//! (`CobsAccumulator` decodes COBS and postcard in one step and has no place for a
//! CRC). Never panics, whatever the input.

use serde::{de::DeserializeOwned, Serialize};

use crate::link::checksum::Crc32;
use crate::link::fec::{self, FecError, MAX_DATA, PARITY};
use crate::link::wire::{decode_datagram, encode_datagram, WireError, CRC_LEN, MAX_DATAGRAM};

/// Bytes that carry one block's parity: [`PARITY`] symbols, 7 bits a byte.
pub const PACKED_PARITY: usize = (PARITY * 8).div_ceil(7);

/// Blocks of `cobs_len` COBS bytes.
const fn blocks_of(cobs_len: usize) -> usize {
    cobs_len.div_ceil(MAX_DATA)
}

/// Bytes of the frame of `len` datagram bytes at most: COBS, parity, delimiter.
pub const fn max_frame_len(len: usize) -> usize {
    let cobs_len = len + len / 254 + 1;
    cobs_len + blocks_of(cobs_len) * PACKED_PARITY + 1
}

/// Largest serial frame of a [`MAX_DATAGRAM`] datagram.
pub const MAX_FRAME: usize = max_frame_len(MAX_DATAGRAM);

/// The COBS bytes and the blocks of a frame of `frame_len` bytes (without the
/// delimiter); `None` if no frame has that length.
pub fn frame_layout(frame_len: usize) -> Option<(usize, usize)> {
    // A frame of b blocks is b * PACKED_PARITY plus (b - 1) * MAX_DATA + 1 to
    // b * MAX_DATA bytes long.
    let blocks = frame_len.div_ceil(MAX_DATA + PACKED_PARITY);
    let cobs_len = frame_len.checked_sub(blocks * PACKED_PARITY)?;
    (cobs_len > 0 && blocks_of(cobs_len) == blocks).then_some((cobs_len, blocks))
}

/// Where block `index` of `blocks` lies in `cobs_len` bytes (the COBS bytes are
/// cut into blocks as even as can be, the longer ones first).
pub fn block_range(cobs_len: usize, blocks: usize, index: usize) -> core::ops::Range<usize> {
    let base = cobs_len / blocks.max(1);
    let longer = cobs_len % blocks.max(1);
    let start = index * base + index.min(longer);
    start..start + base + usize::from(index < longer)
}

/// The parity symbols, 7 bits to a byte from the first symbol's highest bit, each
/// byte's high bit set.
fn pack(parity: &[u8; PARITY]) -> [u8; PACKED_PARITY] {
    let mut out = [0x80u8; PACKED_PARITY];
    let mut bytes = out.iter_mut();
    let (mut bits, mut held) = (0u32, 0u32);
    for &symbol in parity {
        bits = (bits << 8) | u32::from(symbol);
        held += 8;
        while held >= 7 {
            held -= 7;
            if let Some(b) = bytes.next() {
                *b |= ((bits >> held) & 0x7f) as u8;
            }
        }
    }
    if let Some(b) = bytes.next() {
        *b |= ((bits << (7 - held)) & 0x7f) as u8;
    }
    out
}

/// [`pack`] undone (the high bits ignored: one flipped there costs nothing).
fn unpack(packed: &[u8]) -> [u8; PARITY] {
    let mut out = [0u8; PARITY];
    let mut symbols = out.iter_mut();
    let (mut bits, mut held) = (0u32, 0u32);
    for &b in packed {
        bits = (bits << 7) | u32::from(b & 0x7f);
        held += 7;
        if held >= 8 {
            held -= 8;
            if let Some(s) = symbols.next() {
                *s = (bits >> held) as u8;
            }
        }
    }
    out
}

/// Why a frame was dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum FrameError {
    /// The frame was longer than the accumulator; skipped up to the next delimiter.
    Overflow,
    /// Not valid COBS (or empty).
    BadCobs,
    /// No frame has this length (a delimiter lost or garbled in).
    BadLength {
        /// Frame bytes without the delimiter.
        len: usize,
    },
    /// A block with more wrong bytes than the code corrects.
    Uncorrectable {
        /// The block (from 0).
        block: usize,
    },
    /// The datagram inside is bad (CRC, decoding).
    Wire(WireError),
}

impl core::fmt::Display for FrameError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            FrameError::Overflow => write!(f, "frame longer than the receive buffer"),
            FrameError::BadCobs => write!(f, "not a valid COBS frame"),
            FrameError::BadLength { len } => write!(f, "no frame is {len} bytes long"),
            FrameError::Uncorrectable { block } => {
                write!(f, "block {block}: {}", FecError::Uncorrectable)
            }
            FrameError::Wire(e) => write!(f, "{e}"),
        }
    }
}

/// Frames `datagram` into `out` (COBS, parity, delimiter); returns the frame length.
pub fn encode_frame(datagram: &[u8], out: &mut [u8]) -> Result<usize, WireError> {
    let available = out.len();
    let too_small = WireError::BufferTooSmall { available };
    let cobs_len = cobs::try_encode(datagram, out).map_err(|_| too_small)?;
    let blocks = blocks_of(cobs_len);
    let (cobs_bytes, rest) = out.split_at_mut(cobs_len);
    let mut parity_bytes = rest.chunks_exact_mut(PACKED_PARITY);
    for index in 0..blocks {
        let block = cobs_bytes
            .get(block_range(cobs_len, blocks, index))
            .ok_or(too_small)?;
        let parity = fec::parity(block).map_err(|_| too_small)?;
        parity_bytes
            .next()
            .ok_or(too_small)?
            .copy_from_slice(&pack(&parity));
    }
    let len = cobs_len + blocks * PACKED_PARITY;
    *out.get_mut(len).ok_or(too_small)? = 0;
    Ok(len + 1)
}

/// CRC-32/IEEE of a message followed by its own CRC (little end first): the same
/// for every message.
const CRC_RESIDUE: u32 = 0x2144_DF1C;

/// Whether the COBS bytes `cobs_bytes` decode to a datagram whose CRC-32 trailer
/// holds (decoded on the fly, nothing written): such a frame needs no correction.
fn arrived_intact(cobs_bytes: &[u8]) -> bool {
    let mut crc = Crc32::new();
    let mut decoded = 0usize;
    let mut at = 0usize;
    while let Some(&code) = cobs_bytes.get(at) {
        let run = usize::from(code);
        let Some(data) = cobs_bytes.get(at + 1..at + run) else {
            return false;
        };
        crc.update(data);
        decoded += data.len();
        at += run;
        // Each group but the last and the full ones ends with an implicit zero.
        if code != 0xFF && at < cobs_bytes.len() {
            crc.update(&[0]);
            decoded += 1;
        }
    }
    decoded >= CRC_LEN && crc.finish() == CRC_RESIDUE
}

/// Corrects the frame `frame` (without its delimiter) in place and decodes its COBS;
/// returns the datagram's length (at the start of `frame`). A frame whose datagram's
/// CRC holds as it arrived is taken without computing a syndrome (a sixth of the
/// instructions on a Cortex-M4F, BENCHMARKS.md): the CRC is the final check either
/// way, so a datagram it passes was taken before too.
fn decode_frame_in_place(frame: &mut [u8]) -> Result<usize, FrameError> {
    let len = frame.len();
    let (cobs_len, blocks) = frame_layout(len).ok_or(FrameError::BadLength { len })?;
    let (cobs_bytes, parity_bytes) = frame.split_at_mut(cobs_len);
    if arrived_intact(cobs_bytes) {
        return cobs::decode_in_place(cobs_bytes).map_err(|_| FrameError::BadCobs);
    }
    for (index, packed) in parity_bytes.chunks_exact(PACKED_PARITY).enumerate() {
        let block = cobs_bytes
            .get_mut(block_range(cobs_len, blocks, index))
            .ok_or(FrameError::BadLength { len })?;
        let mut parity = unpack(packed);
        fec::correct(block, &mut parity).map_err(|_| FrameError::Uncorrectable { block: index })?;
    }
    cobs::decode_in_place(cobs_bytes).map_err(|_| FrameError::BadCobs)
}

/// Encodes `message` as a datagram and frames it into `out`; returns the frame length.
pub fn encode_message<T: Serialize>(message: &T, out: &mut [u8]) -> Result<usize, WireError> {
    let mut datagram = [0u8; MAX_DATAGRAM];
    let n = encode_datagram(message, &mut datagram)?;
    encode_frame(datagram.get(..n).unwrap_or_default(), out)
}

/// What one [`FrameAccumulator::feed`] step found.
#[derive(Debug, PartialEq, Eq)]
pub enum Feed<'a, 'b> {
    /// All input consumed, the frame is not complete yet.
    Consumed,
    /// A complete datagram, corrected and COBS-decoded (CRC not yet checked), and
    /// the input that follows it.
    Datagram {
        /// The decoded bytes.
        datagram: &'a [u8],
        /// Input after the delimiter.
        remaining: &'b [u8],
    },
    /// A frame was dropped; input after it.
    Dropped {
        /// Why.
        error: FrameError,
        /// Input after the delimiter.
        remaining: &'b [u8],
    },
}

/// Collects serial bytes into frames. `N` is the largest frame (without the
/// delimiter) it holds; use [`MAX_FRAME`] for any datagram of this protocol.
pub struct FrameAccumulator<const N: usize> {
    buf: [u8; N],
    len: usize,
    /// Dropping the rest of an over-long frame, up to the next delimiter.
    skipping: bool,
    /// Bytes at the start of `buf` that are the last frame dropped and a stand-in
    /// for the delimiter that ended it (0: none): a corrupted byte that became
    /// `0x00` cuts a frame in two, and the two pieces joined are the frame with one
    /// wrong byte, which the code corrects.
    piece: u16,
}

impl<const N: usize> Default for FrameAccumulator<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> FrameAccumulator<N> {
    /// An empty accumulator.
    pub const fn new() -> Self {
        FrameAccumulator {
            buf: [0; N],
            len: 0,
            skipping: false,
            piece: 0,
        }
    }

    /// Drops a partial frame.
    pub fn reset(&mut self) {
        self.len = 0;
        self.skipping = false;
        self.piece = 0;
    }

    /// Takes bytes up to and including the next delimiter (or all of `input`).
    /// Call again with `remaining` until it returns [`Feed::Consumed`].
    pub fn feed<'a, 'b>(&'a mut self, input: &'b [u8]) -> Feed<'a, 'b> {
        // Delimiters that would end an empty frame (a sender may flush the line with
        // them) are skipped, so the delimiter found below always ends a frame.
        let input = if self.len == 0 && !self.skipping {
            let start = input.iter().position(|&b| b != 0).unwrap_or(input.len());
            input.get(start..).unwrap_or_default()
        } else {
            input
        };
        if input.is_empty() {
            return Feed::Consumed;
        }
        let Some(zero) = input.iter().position(|&b| b == 0) else {
            if !self.skipping {
                self.append(input);
            }
            return Feed::Consumed;
        };
        let (take, rest) = input.split_at(zero);
        let remaining = rest.get(1..).unwrap_or_default();
        if !self.skipping {
            self.append(take);
        }
        let skipped = self.skipping;
        let len = self.len;
        let start = usize::from(self.piece);
        self.len = 0;
        self.skipping = false;
        self.piece = 0;
        if skipped {
            return Feed::Dropped {
                error: FrameError::Overflow,
                remaining,
            };
        }
        let frame = self.buf.get_mut(start..len).unwrap_or_default();
        let error = match decode_frame_in_place(frame) {
            Ok(n) => {
                return Feed::Datagram {
                    datagram: self.buf.get(start..start + n).unwrap_or_default(),
                    remaining,
                }
            }
            Err(error) => error,
        };
        // The last frame dropped and this one may be the two pieces of one frame
        // (a failed decode changes nothing).
        if start > 0 {
            if let Ok(n) = decode_frame_in_place(self.buf.get_mut(..len).unwrap_or_default()) {
                return Feed::Datagram {
                    datagram: self.buf.get(..n).unwrap_or_default(),
                    remaining,
                };
            }
        }
        self.keep_piece(start, len);
        Feed::Dropped { error, remaining }
    }

    /// Keeps the dropped frame `buf[start..end]` at the start of the buffer, with a
    /// stand-in byte for its delimiter, to be joined with the next frame.
    fn keep_piece(&mut self, start: usize, end: usize) {
        let piece = end.saturating_sub(start);
        if piece == 0 || piece >= N {
            return;
        }
        self.buf.copy_within(start..end, 0);
        if let (Some(stand_in), Ok(held)) = (self.buf.get_mut(piece), u16::try_from(piece + 1)) {
            // Any byte but the delimiter: it counts as one wrong symbol.
            *stand_in = 0x01;
            self.len = piece + 1;
            self.piece = held;
        }
    }

    fn append(&mut self, bytes: &[u8]) {
        let end = self.len.saturating_add(bytes.len());
        match self.buf.get_mut(self.len..end) {
            Some(dst) => {
                dst.copy_from_slice(bytes);
                self.len = end;
            }
            None => {
                self.len = 0;
                self.skipping = true;
                self.piece = 0;
            }
        }
    }

    /// Feeds `input` completely, calling `on_datagram` with every complete datagram
    /// (corrected, CRC not yet checked) or the reason a frame was dropped, in order: the one
    /// receive loop of every serial endpoint.
    pub fn feed_datagrams(
        &mut self,
        mut input: &[u8],
        mut on_datagram: impl FnMut(Result<&[u8], FrameError>),
    ) {
        loop {
            match self.feed(input) {
                Feed::Consumed => return,
                Feed::Datagram {
                    datagram,
                    remaining,
                } => {
                    on_datagram(Ok(datagram));
                    input = remaining;
                }
                Feed::Dropped { error, remaining } => {
                    on_datagram(Err(error));
                    input = remaining;
                }
            }
        }
    }

    /// Feeds `input` completely, calling `on_message` with every message decoded
    /// (or the reason a frame was dropped), in order.
    pub fn feed_messages<T: DeserializeOwned>(
        &mut self,
        input: &[u8],
        mut on_message: impl FnMut(Result<T, FrameError>),
    ) {
        self.feed_datagrams(input, |datagram| {
            on_message(datagram.and_then(|d| decode_datagram::<T>(d).map_err(FrameError::Wire)));
        });
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec::Vec;

    use super::*;
    use crate::link::wire::{Request, ToDevice};

    fn frame(msg: &ToDevice) -> Vec<u8> {
        let mut out = [0u8; MAX_FRAME];
        let n = encode_message(msg, &mut out).unwrap();
        out[..n].to_vec()
    }

    /// The CRC of any message followed by its CRC is the residue; a frame is intact
    /// as encoded (zeros in its datagram included) and not after any one wrong COBS
    /// byte, which the correction then repairs.
    #[test]
    fn an_intact_frame_skips_the_correction_and_only_an_intact_one() {
        for message in [&b"123456789"[..], b"", &[0u8; 300], &[7u8; 600]] {
            let mut with_crc = message.to_vec();
            with_crc.extend_from_slice(&crate::checksum::crc32(message).to_le_bytes());
            assert_eq!(crate::checksum::crc32(&with_crc), CRC_RESIDUE);
            let mut out = [0u8; MAX_FRAME];
            let n = encode_frame(&with_crc, &mut out).unwrap();
            let (cobs_len, _) = frame_layout(n - 1).unwrap();
            assert!(arrived_intact(&out[..cobs_len]));
            for at in 0..cobs_len {
                let mut bad = out;
                bad[at] = if bad[at] == 0x33 { 0x44 } else { 0x33 };
                assert!(!arrived_intact(&bad[..cobs_len]), "byte {at}");
                let len = decode_frame_in_place(&mut bad[..n - 1]).unwrap();
                assert_eq!(&bad[..len], &with_crc[..], "byte {at}");
            }
        }
    }

    fn decode_all(
        acc: &mut FrameAccumulator<MAX_FRAME>,
        bytes: &[u8],
    ) -> Vec<Result<ToDevice, FrameError>> {
        let mut out = Vec::new();
        acc.feed_messages(bytes, |m| out.push(m));
        out
    }

    #[test]
    fn frames_round_trip_in_any_split() {
        let a = ToDevice {
            seq: 1,
            request: Request::Status,
        };
        let b = ToDevice {
            seq: 2,
            request: Request::Commit,
        };
        let stream = [frame(&a), frame(&b)].concat();
        for split in 0..stream.len() {
            let mut acc = FrameAccumulator::<MAX_FRAME>::new();
            let mut got = decode_all(&mut acc, &stream[..split]);
            got.extend(decode_all(&mut acc, &stream[split..]));
            assert_eq!(got, [Ok(a.clone()), Ok(b.clone())], "split {split}");
        }
    }

    #[test]
    fn garbage_resynchronises_at_the_next_delimiter() {
        let a = ToDevice {
            seq: 9,
            request: Request::Pause,
        };
        let stream = [&[0x13, 0x37, 0x00, 0xff][..], &frame(&a)].concat();
        let mut acc = FrameAccumulator::<MAX_FRAME>::new();
        let got = decode_all(&mut acc, &stream);
        // The garbage frame fails; the 0xff joins the next frame, which fails too.
        assert_eq!(got.len(), 2);
        assert!(got.iter().all(Result::is_err), "{got:?}");
        let got = decode_all(&mut acc, &frame(&a));
        assert_eq!(got, [Ok(a)]);
    }

    #[test]
    fn overflow_drops_one_frame_only() {
        let a = ToDevice {
            seq: 3,
            request: Request::Stop,
        };
        let mut acc = FrameAccumulator::<32>::new();
        let long = [1u8; 40];
        let mut got = Vec::new();
        acc.feed_messages::<ToDevice>(&long, |m| got.push(m));
        acc.feed_messages::<ToDevice>(&[0], |m| got.push(m));
        acc.feed_messages::<ToDevice>(&frame(&a), |m| got.push(m));
        assert_eq!(got, [Err(FrameError::Overflow), Ok(a)]);
    }

    /// A corrupted byte that became the delimiter cuts a frame in two: the pieces
    /// both fail, and joined they are the frame with one wrong byte, which the code
    /// corrects, wherever the cut (also just before the delimiter; not at the first
    /// byte, a delimiter of an empty frame to the receiver). A good frame after a
    /// dropped one still decodes by itself.
    #[test]
    fn a_frame_cut_by_a_false_delimiter_is_joined() {
        let a = ToDevice {
            seq: 7,
            request: Request::Chunk {
                offset: 512,
                data: heapless::Vec::from_slice(&[1u8; 400]).unwrap(),
            },
        };
        let b = ToDevice {
            seq: 8,
            request: Request::Commit,
        };
        let clean = frame(&a);
        for cut in 1..clean.len() - 1 {
            let mut cut_frame = clean.clone();
            cut_frame[cut] = 0;
            let mut acc = FrameAccumulator::<MAX_FRAME>::new();
            let got = decode_all(&mut acc, &[&cut_frame[..], &frame(&b)].concat());
            let decoded: Vec<_> = got.iter().filter_map(|m| m.as_ref().ok()).collect();
            assert_eq!(decoded, [&a, &b], "cut at {cut}: {got:?}");
        }
        let mut acc = FrameAccumulator::<MAX_FRAME>::new();
        let got = decode_all(&mut acc, &[&[0x13, 0x37, 0x00][..], &frame(&b)].concat());
        assert_eq!(got.last(), Some(&Ok(b)));
    }
}
