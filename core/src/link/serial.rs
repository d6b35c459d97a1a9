//! Serial framing: a datagram ([`crate::link::wire`]: postcard + CRC-32) is COBS-encoded
//! and ended by a `0x00` delimiter, so a receiver that joins mid-stream, or sees a
//! garbled byte, resynchronises at the next delimiter.
//!
//! [`FrameAccumulator`] is the raw twin of postcard's
//! `postcard::accumulator::CobsAccumulator`: the same algorithm (collect bytes up to
//! a delimiter into a fixed buffer, decode COBS in place, on overflow drop the frame
//! and resume at the next delimiter), but it returns the decoded datagram so that the
//! CRC is checked *before* postcard sees the bytes (`CobsAccumulator` decodes COBS and
//! postcard in one step and has no place for a CRC). Never panics, whatever the input.

use serde::{de::DeserializeOwned, Serialize};

use crate::link::wire::{decode_datagram, encode_datagram, WireError, MAX_DATAGRAM};

/// Bytes of the COBS encoding of `len` bytes, plus the delimiter.
pub const fn max_frame_len(len: usize) -> usize {
    len + len / 254 + 2
}

/// Largest serial frame of a [`MAX_DATAGRAM`] datagram.
pub const MAX_FRAME: usize = max_frame_len(MAX_DATAGRAM);

/// Why a frame was dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum FrameError {
    /// The frame was longer than the accumulator; skipped up to the next delimiter.
    Overflow,
    /// Not valid COBS (or empty).
    BadCobs,
    /// The datagram inside is bad (CRC, decoding).
    Wire(WireError),
}

impl core::fmt::Display for FrameError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            FrameError::Overflow => write!(f, "frame longer than the receive buffer"),
            FrameError::BadCobs => write!(f, "not a valid COBS frame"),
            FrameError::Wire(e) => write!(f, "{e}"),
        }
    }
}

/// COBS-encodes `datagram` plus the delimiter into `out`; returns the frame length.
pub fn encode_frame(datagram: &[u8], out: &mut [u8]) -> Result<usize, WireError> {
    let available = out.len();
    let too_small = WireError::BufferTooSmall { available };
    let room = available.checked_sub(1).ok_or(too_small)?;
    let body = out.get_mut(..room).ok_or(too_small)?;
    let n = cobs::try_encode(datagram, body).map_err(|_| too_small)?;
    *out.get_mut(n).ok_or(too_small)? = 0;
    Ok(n.saturating_add(1))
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
    /// A complete, COBS-decoded datagram (CRC not yet checked), and the input that follows it.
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

/// Collects serial bytes into frames. `N` is the largest frame (COBS bytes, without
/// the delimiter) it holds; use [`MAX_FRAME`] for any datagram of this protocol.
pub struct FrameAccumulator<const N: usize> {
    buf: [u8; N],
    len: usize,
    /// Dropping the rest of an over-long frame, up to the next delimiter.
    skipping: bool,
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
        }
    }

    /// Drops a partial frame.
    pub fn reset(&mut self) {
        self.len = 0;
        self.skipping = false;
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
        self.len = 0;
        self.skipping = false;
        if skipped {
            return Feed::Dropped {
                error: FrameError::Overflow,
                remaining,
            };
        }
        let frame = self.buf.get_mut(..len).unwrap_or_default();
        match cobs::decode_in_place(frame) {
            Ok(n) => Feed::Datagram {
                datagram: self.buf.get(..n).unwrap_or_default(),
                remaining,
            },
            Err(_) => Feed::Dropped {
                error: FrameError::BadCobs,
                remaining,
            },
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
            }
        }
    }

    /// Feeds `input` completely, calling `on_datagram` with every complete datagram
    /// (CRC not yet checked) or the reason a frame was dropped, in order: the one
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
        let mut acc = FrameAccumulator::<16>::new();
        let long = [1u8; 40];
        let mut got = Vec::new();
        acc.feed_messages::<ToDevice>(&long, |m| got.push(m));
        acc.feed_messages::<ToDevice>(&[0], |m| got.push(m));
        acc.feed_messages::<ToDevice>(&frame(&a), |m| got.push(m));
        assert_eq!(got, [Err(FrameError::Overflow), Ok(a)]);
    }
}
