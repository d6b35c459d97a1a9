//! The device link's decoders never panic on arbitrary bytes: the serial frame
//! accumulator (COBS path), CAN reassembly, and message decoding, 120,000 cases in all.
//! Valid messages survive being embedded in garbage; a serial frame with up to
//! `CORRECTABLE` wrong bytes is corrected, one with more is dropped, never taken for
//! another message.

use core::time::Duration;

use embedded_can::Frame;
use proptest::prelude::*;
use teachonce_core::can::{request_id, CanFrame, FrameFormat, Reassembler, Segmenter};
use teachonce_core::fec::CORRECTABLE;
use teachonce_core::link::Instant;
use teachonce_core::serial::{encode_message, FrameAccumulator, MAX_FRAME};
use teachonce_core::wire::{decode_datagram, FromDevice, Request, ToDevice, MAX_DATAGRAM};

fn config(cases: u32) -> ProptestConfig {
    ProptestConfig {
        cases,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

proptest! {
    #![proptest_config(config(40_000))]
    #[test]
    fn serial_accumulator_never_panics(chunks in prop::collection::vec(prop::collection::vec(any::<u8>(), 0..300), 1..4)) {
        let mut acc = FrameAccumulator::<MAX_FRAME>::new();
        let mut small = FrameAccumulator::<16>::new();
        for c in &chunks {
            acc.feed_messages::<ToDevice>(c, |_| {});
            small.feed_messages::<FromDevice>(c, |_| {});
        }
    }
}

proptest! {
    #![proptest_config(config(40_000))]
    #[test]
    fn message_decoding_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        let _ = decode_datagram::<ToDevice>(&bytes);
        let _ = decode_datagram::<FromDevice>(&bytes);
        // Bytes with a valid CRC reach postcard.
        let mut sealed = bytes.clone();
        sealed.extend_from_slice(&teachonce_core::checksum::crc32(&bytes).to_le_bytes());
        let _ = decode_datagram::<ToDevice>(&sealed);
        let _ = decode_datagram::<FromDevice>(&sealed);
    }
}

proptest! {
    #![proptest_config(config(30_000))]
    #[test]
    fn can_reassembly_never_panics(frames in prop::collection::vec((0u8..3, prop::collection::vec(any::<u8>(), 0..65), 0u64..300), 1..40)) {
        let mut r = Reassembler::<MAX_DATAGRAM>::new(request_id(1), Duration::from_millis(100));
        let mut small = Reassembler::<32>::new(request_id(1), Duration::from_millis(100));
        let mut now = 0u64;
        for (node, data, dt) in &frames {
            now += dt * 1000;
            let len = teachonce_core::can::fd_length(data.len()).unwrap_or(64).min(64);
            let mut d = data.clone();
            d.resize(len, 0);
            let Some(f) = CanFrame::new(request_id(*node), &d) else { continue };
            let _ = r.push(Instant::from_micros(now), &f);
            let _ = small.push(Instant::from_micros(now), &f);
            let _ = r.poll(Instant::from_micros(now));
        }
    }
}

proptest! {
    #![proptest_config(config(10_000))]
    #[test]
    fn valid_frames_survive_surrounding_garbage(
        before in prop::collection::vec(any::<u8>(), 0..64),
        after in prop::collection::vec(any::<u8>(), 0..64),
        seq in any::<u16>(),
        offset in any::<u32>(),
        data in prop::collection::vec(any::<u8>(), 0..256),
    ) {
        let msg = ToDevice { seq, request: Request::Chunk { offset, data: heapless::Vec::from_slice(&data).unwrap() } };
        let mut frame = [0u8; MAX_FRAME];
        let n = encode_message(&msg, &mut frame).unwrap();
        // Garbage, a delimiter, the frame, garbage: the frame is decoded.
        let stream = [&before[..], &[0], &frame[..n], &after[..]].concat();
        let mut acc = FrameAccumulator::<MAX_FRAME>::new();
        let mut got = Vec::new();
        acc.feed_messages::<ToDevice>(&stream, |m| got.push(m));
        prop_assert!(got.iter().any(|m| m.as_ref() == Ok(&msg)));
        // The same datagram over CAN, classic and FD, reassembles exactly.
        let mut datagram = [0u8; MAX_DATAGRAM];
        let dn = teachonce_core::wire::encode_datagram(&msg, &mut datagram).unwrap();
        for format in [FrameFormat::Classic, FrameFormat::Fd] {
            let mut s = Segmenter::new(request_id(9), format);
            s.load(&datagram[..dn]).unwrap();
            let mut r = Reassembler::<MAX_DATAGRAM>::new(request_id(9), Duration::from_millis(100));
            let mut out = None;
            while let Some(f) = s.next_frame::<CanFrame>() {
                if let Some(res) = r.push(Instant::ZERO, &f.unwrap()) {
                    out = Some(res.map(<[u8]>::to_vec));
                }
            }
            prop_assert_eq!(out, Some(Ok(datagram[..dn].to_vec())));
        }
    }
}

/// A program chunk of `data` and its serial frame.
fn chunk_frame(seq: u16, data: &[u8]) -> (ToDevice, Vec<u8>) {
    let msg = ToDevice {
        seq,
        request: Request::Chunk {
            offset: 7,
            data: heapless::Vec::from_slice(data).unwrap(),
        },
    };
    let mut frame = [0u8; MAX_FRAME];
    let n = encode_message(&msg, &mut frame).unwrap();
    (msg, frame[..n].to_vec())
}

/// Flips `bit` of the frame's byte `at` (not the delimiter) unless that makes it a
/// delimiter (which cuts the frame: a loss, not an error to correct).
fn flip(frame: &mut [u8], at: usize, bit: u8) {
    let body = frame.len() - 1;
    let b = &mut frame[at % body];
    if *b ^ (1 << bit) != 0 {
        *b ^= 1 << bit;
    }
}

proptest! {
    #![proptest_config(config(5_000))]
    /// Up to CORRECTABLE wrong bytes anywhere in a frame (so in any of its blocks)
    /// are corrected: the message arrives exactly.
    #[test]
    fn frames_with_up_to_t_wrong_bytes_are_corrected(
        seq in any::<u16>(),
        data in prop::collection::vec(any::<u8>(), 0..256),
        flips in prop::collection::vec((any::<usize>(), 0u8..8), 0..=CORRECTABLE),
    ) {
        let (msg, mut frame) = chunk_frame(seq, &data);
        for &(at, bit) in &flips {
            flip(&mut frame, at, bit);
        }
        let mut acc = FrameAccumulator::<MAX_FRAME>::new();
        let mut got = Vec::new();
        acc.feed_messages::<ToDevice>(&frame, |m| got.push(m));
        prop_assert_eq!(got, vec![Ok(msg)]);
    }

    /// Many wrong bytes (one in ten): the frame is corrected or dropped, never
    /// decoded into another message (the CRC-32 catches what the code miscorrects).
    #[test]
    fn frames_with_many_wrong_bytes_are_exact_or_dropped(
        seq in any::<u16>(),
        data in prop::collection::vec(any::<u8>(), 0..256),
        flips in prop::collection::vec((any::<usize>(), 0u8..8), 0..60),
    ) {
        let (msg, mut frame) = chunk_frame(seq, &data);
        for &(at, bit) in &flips {
            flip(&mut frame, at, bit);
        }
        let mut acc = FrameAccumulator::<MAX_FRAME>::new();
        acc.feed_messages::<ToDevice>(&frame, |m| {
            if let Ok(m) = m {
                assert_eq!(m, msg);
            }
        });
    }
}
