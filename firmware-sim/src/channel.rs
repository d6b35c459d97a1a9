//! One direction of a simulated link: bit-rate timing and seeded fault injection.
//!
//! Items are serial frames (the bytes of one COBS frame with its delimiter) or CAN
//! frames. Each item occupies the wire for its length at the bit rate (serial: 10 bits
//! a byte, 8N1; CAN: [`teachonce_core::can::frame_bits`]), one after the other; then
//! faults apply: *drop* (the item is sent but lost), *corrupt* (each byte has its
//! probability of one flipped bit), *duplicate* (sent twice), *delay* (a random extra
//! latency up to the maximum; the order is kept, as on a wire). All from one seeded
//! generator, so a run is reproducible.

use std::collections::BTreeMap;
use std::time::Duration;

use embedded_can::Frame;
use teachonce_core::can::{frame_bits, CanFrame};
use teachonce_core::link::Instant;

/// A small, seeded generator (xorshift64*).
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// Seeded (0 is replaced by a fixed odd constant).
    pub fn new(seed: u64) -> Self {
        Rng(if seed == 0 {
            0x9e37_79b9_7f4a_7c15
        } else {
            seed
        })
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        p > 0.0 && self.unit() < p
    }

    /// Uniform in `0..n` (0 for `n == 0`).
    pub fn below(&mut self, n: u64) -> u64 {
        if n == 0 {
            0
        } else {
            self.next_u64() % n
        }
    }
}

/// What goes wrong on a link.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Faults {
    /// Probability that an item is lost.
    pub drop: f64,
    /// Probability, per byte, of one flipped bit.
    pub corrupt: f64,
    /// Probability that an item arrives twice.
    pub duplicate: f64,
    /// Largest extra latency.
    pub delay_max: Duration,
}

impl Faults {
    /// No faults.
    pub const NONE: Faults = Faults {
        drop: 0.0,
        corrupt: 0.0,
        duplicate: 0.0,
        delay_max: Duration::ZERO,
    };
}

/// Counts of what the channel did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Stats {
    /// Items sent.
    pub sent: u64,
    /// Items lost.
    pub dropped: u64,
    /// Items with at least one flipped bit.
    pub corrupted: u64,
    /// Items doubled.
    pub duplicated: u64,
    /// Bytes (serial) or frames (CAN) sent.
    pub units: u64,
    /// Time the wire was busy, microseconds.
    pub wire_micros: u64,
    /// Items lost because [`MAX_QUEUE`] were in flight on a bounded channel (a
    /// receive buffer overrun).
    pub overruns: u64,
}

/// Items in flight on a [`Channel::bounded`] at most: beyond, the item is lost (as
/// a UART's receive buffer overruns), so that a flood cannot grow the queue without
/// bound.
pub const MAX_QUEUE: usize = 1024;

/// How long an item occupies the wire.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Timing {
    /// Instantaneous.
    None,
    /// A UART at this many baud, 10 bits a byte.
    Serial {
        /// Baud.
        baud: u32,
    },
    /// A CAN bus at this bit rate.
    Can {
        /// Bits per second.
        bitrate: u32,
    },
}

/// What can travel: bytes or CAN frames.
pub trait Item: Clone {
    /// Wire time under `timing`, microseconds.
    fn wire_micros(&self, timing: Timing) -> u64;
    /// Flips a bit of each byte with probability `p`; whether any was flipped.
    fn corrupt(&mut self, rng: &mut Rng, p: f64) -> bool;
}

impl Item for Vec<u8> {
    fn wire_micros(&self, timing: Timing) -> u64 {
        match timing {
            Timing::Serial { baud } if baud > 0 => {
                self.len() as u64 * 10 * 1_000_000 / u64::from(baud)
            }
            _ => 0,
        }
    }

    fn corrupt(&mut self, rng: &mut Rng, p: f64) -> bool {
        let mut any = false;
        for b in self.iter_mut() {
            if rng.chance(p) {
                *b ^= 1 << rng.below(8);
                any = true;
            }
        }
        any
    }
}

impl Item for CanFrame {
    fn wire_micros(&self, timing: Timing) -> u64 {
        match timing {
            Timing::Can { bitrate } if bitrate > 0 => {
                let bits = frame_bits(self.dlc(), self.is_extended(), self.is_fd());
                u64::from(bits) * 1_000_000 / u64::from(bitrate)
            }
            _ => 0,
        }
    }

    fn corrupt(&mut self, rng: &mut Rng, p: f64) -> bool {
        let mut data = self.data().to_vec();
        let any = data.corrupt(rng, p);
        if any {
            if let Some(f) = CanFrame::new(self.id(), &data) {
                *self = f;
            }
        }
        any
    }
}

/// One direction of a link.
pub struct Channel<T: Item> {
    timing: Timing,
    faults: Faults,
    rng: Rng,
    busy_until: Instant,
    last_delivery: Instant,
    queue: BTreeMap<(Instant, u64), T>,
    /// Items in flight at most (`None`: no bound).
    max_queue: Option<usize>,
    order: u64,
    /// What happened so far.
    pub stats: Stats,
}

impl<T: Item> Channel<T> {
    /// A channel with `timing`, `faults` from `seed`.
    pub fn new(timing: Timing, faults: Faults, seed: u64) -> Self {
        Channel {
            timing,
            faults,
            rng: Rng::new(seed),
            busy_until: Instant::ZERO,
            last_delivery: Instant::ZERO,
            queue: BTreeMap::new(),
            max_queue: None,
            order: 0,
            stats: Stats::default(),
        }
    }

    /// At most [`MAX_QUEUE`] items in flight: for what a host sends, which may be a
    /// flood (what the device sends is bounded by its transmit queue and rate).
    pub fn bounded(mut self) -> Self {
        self.max_queue = Some(MAX_QUEUE);
        self
    }

    /// Sends `item` at `now`; returns when it leaves the sender (end of its wire time).
    pub fn send(&mut self, now: Instant, item: T) -> Instant {
        let copies = if self.faults.duplicate > 0.0 && self.rng.chance(self.faults.duplicate) {
            self.stats.duplicated += 1;
            2
        } else {
            1
        };
        let mut left = now;
        for _ in 0..copies {
            let start = self.busy_until.max(now);
            let wire = item.wire_micros(self.timing);
            self.stats.wire_micros += wire;
            let end = start.plus(Duration::from_micros(wire));
            self.busy_until = end;
            left = end;
            self.stats.sent += 1;
            if self.max_queue.is_some_and(|m| self.queue.len() >= m) {
                self.stats.overruns += 1;
                continue;
            }
            if self.rng.chance(self.faults.drop) {
                self.stats.dropped += 1;
                continue;
            }
            let mut copy = item.clone();
            if self.faults.corrupt > 0.0 && copy.corrupt(&mut self.rng, self.faults.corrupt) {
                self.stats.corrupted += 1;
            }
            let delay = self.rng.below(self.faults.delay_max.as_micros() as u64 + 1);
            // A wire keeps the order: a delay holds back what follows too.
            let at = end
                .plus(Duration::from_micros(delay))
                .max(self.last_delivery);
            self.last_delivery = at;
            self.order += 1;
            self.queue.insert((at, self.order), copy);
        }
        left
    }

    /// When the next item arrives.
    pub fn next_at(&self) -> Option<Instant> {
        self.queue.keys().next().map(|(at, _)| *at)
    }

    /// When the wire is free again.
    pub fn busy_until(&self) -> Instant {
        self.busy_until
    }

    /// Items that have arrived by `now`, in arrival order.
    pub fn arrived(&mut self, now: Instant) -> Vec<T> {
        let mut out = Vec::new();
        while let Some(entry) = self.queue.first_entry() {
            if entry.key().0 > now {
                break;
            }
            out.push(entry.remove());
        }
        out
    }

    /// Whether anything is in flight.
    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }
}

/// Splits a byte stream into frames at the `0x00` delimiters (so that faults hit
/// whole frames); keeps an unfinished frame for the next call.
/// Delimiters in a row count once: an empty frame carries nothing (a receiver skips
/// it), and a flood of them (4 MiB of zero bytes) must not fill the link with
/// items that each take the wire for a byte.
#[derive(Default)]
pub struct FrameSplitter {
    partial: Vec<u8>,
    after_empty: bool,
}

impl FrameSplitter {
    /// Adds bytes; returns the complete frames (each with its delimiter).
    pub fn push(&mut self, bytes: &[u8]) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        for &b in bytes {
            if b == 0 && self.partial.is_empty() {
                // One empty frame still ends what a receiver may hold.
                if !self.after_empty {
                    out.push(vec![0]);
                }
                self.after_empty = true;
                continue;
            }
            self.partial.push(b);
            if b == 0 {
                out.push(std::mem::take(&mut self.partial));
                self.after_empty = false;
            }
        }
        // Bytes without a delimiter for long go out as they are (garbage).
        if self.partial.len() > 4096 {
            out.push(std::mem::take(&mut self.partial));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timing_and_order() {
        let mut c = Channel::new(Timing::Serial { baud: 115_200 }, Faults::NONE, 1);
        let t = c.send(Instant::ZERO, vec![1u8; 1152]);
        assert_eq!(t, Instant::from_micros(100_000));
        let t2 = c.send(Instant::ZERO, vec![2u8; 1152]);
        assert_eq!(t2, Instant::from_micros(200_000));
        assert!(c.arrived(Instant::from_micros(99_999)).is_empty());
        assert_eq!(c.arrived(Instant::from_micros(200_000)).len(), 2);
    }

    /// Issue 10: 4 MiB of zero bytes are one empty frame, not four million items.
    #[test]
    fn zero_bytes_in_a_row_are_one_empty_frame() {
        let mut s = FrameSplitter::default();
        let zeros = vec![0u8; 4 << 20];
        assert_eq!(s.push(&zeros), vec![vec![0u8]]);
        assert_eq!(s.push(&[0, 0, 5, 0, 0]), vec![vec![5, 0], vec![0]]);
    }

    /// A flood fills the queue up to its bound, the rest overruns.
    #[test]
    fn the_queue_is_bounded() {
        let mut c = Channel::new(Timing::Serial { baud: 115_200 }, Faults::NONE, 1).bounded();
        for _ in 0..MAX_QUEUE + 10 {
            c.send(Instant::ZERO, vec![1u8, 0]);
        }
        assert_eq!(c.queue.len(), MAX_QUEUE);
        assert_eq!(c.stats.overruns, 10);
    }

    /// The distribution the serial framing's code is chosen from: at issue 10's 1 %
    /// corrupted bytes, a block of 255 bytes (the longest Reed-Solomon block) has
    /// more wrong bytes than the code corrects (`CORRECTABLE`) in fewer than 2.5 %
    /// of the frames (Poisson with mean 2.55: 1.5 %), against 20 % frames dropped.
    #[test]
    fn wrong_bytes_per_block_at_issue_10_corruption() {
        use teachonce_core::fec::{CORRECTABLE, MAX_BLOCK};
        let faults = Faults {
            corrupt: 0.01,
            ..Faults::NONE
        };
        let mut c = Channel::new(Timing::None, faults, 10);
        let block = vec![0x5au8; MAX_BLOCK];
        let frames = 40_000;
        let mut histogram = [0usize; 12];
        for k in 0..frames {
            let t = Instant::from_millis(k);
            c.send(t, block.clone());
            for got in c.arrived(t) {
                let wrong = got.iter().zip(&block).filter(|(a, b)| a != b).count();
                histogram[wrong.min(histogram.len() - 1)] += 1;
            }
        }
        let beyond: usize = histogram[CORRECTABLE + 1..].iter().sum();
        eprintln!("wrong bytes per {MAX_BLOCK}-byte block in {frames}: {histogram:?}, more than {CORRECTABLE}: {beyond}");
        assert_eq!(histogram.iter().sum::<usize>(), frames as usize);
        assert!(beyond * 40 < frames as usize, "{histogram:?}");
        // Not hopeless either: most blocks have a wrong byte or more.
        assert!(histogram[0] * 2 < frames as usize, "{histogram:?}");
    }

    #[test]
    fn faults_are_seeded_and_roughly_at_their_rates() {
        let faults = Faults {
            drop: 0.05,
            corrupt: 0.01,
            duplicate: 0.02,
            delay_max: Duration::from_millis(2),
        };
        let run = |seed| {
            let mut c = Channel::new(Timing::None, faults, seed);
            for k in 0..10_000 {
                let t = Instant::from_millis(k);
                c.send(t, vec![0u8; 10]);
                c.arrived(t);
            }
            c.stats
        };
        let a = run(7);
        assert_eq!(a, run(7));
        assert!((400..600).contains(&a.dropped), "{a:?}");
        assert!((700..1200).contains(&a.corrupted), "{a:?}");
        assert!((120..300).contains(&a.duplicated), "{a:?}");
    }
}
