//! The ring of the latest telemetry rows: every row a run sends is numbered and kept
//! here until [`TELEMETRY_RING`] later rows replace it, so that the host can fetch a
//! row lost on the link again ([`Request::Rows`], [`Reply::Rows`]).
//!
//! [`Request::Rows`]: crate::link::wire::Request::Rows

use heapless::Vec;

use crate::link::wire::{Reply, Telemetry};

/// Rows the ring keeps: 2.56 s of telemetry at `teachonce run`'s default 100 Hz.
pub const TELEMETRY_RING: usize = 256;

/// See the module documentation.
#[derive(Default)]
pub(super) struct TelemetryRing {
    /// Row `r` is at `r % TELEMETRY_RING` (the ring fills in order, then wraps).
    rows: Vec<Telemetry, TELEMETRY_RING>,
    /// Rows numbered since the run's start.
    produced: u32,
}

/// `row`'s place in the ring.
fn place(row: u32) -> usize {
    // Lossless: the ring's length fits a u32 and the remainder is below it.
    (row % TELEMETRY_RING as u32) as usize
}

const _: () = assert!(TELEMETRY_RING <= u32::MAX as usize);

impl TelemetryRing {
    /// Forgets every row (a new run numbers from 0).
    pub(super) fn clear(&mut self) {
        self.rows.clear();
        self.produced = 0;
    }

    /// Numbers `telemetry` as the next row, keeps it (replacing the oldest when the
    /// ring is full) and returns it numbered.
    pub(super) fn record(&mut self, mut telemetry: Telemetry) -> Telemetry {
        telemetry.row = self.produced;
        if self.rows.is_full() {
            if let Some(slot) = self.rows.get_mut(place(self.produced)) {
                *slot = telemetry;
            }
        } else {
            let _ = self.rows.push(telemetry);
        }
        self.produced = self.produced.saturating_add(1);
        telemetry
    }

    /// The oldest row kept (`produced` when none is).
    fn oldest(&self) -> u32 {
        // The ring holds at most TELEMETRY_RING rows, all numbered below `produced`.
        self.produced.saturating_sub(self.rows.len() as u32)
    }

    /// The reply to [`Request::Rows`]`{ from, to }`: the rows of `from..to` still
    /// kept, from the first of them on, at most
    /// [`MAX_ROWS_PER_REPLY`](crate::link::wire::MAX_ROWS_PER_REPLY).
    ///
    /// [`Request::Rows`]: crate::link::wire::Request::Rows
    pub(super) fn rows(&self, from: u32, to: u32) -> Reply {
        let oldest = self.oldest();
        let mut rows = Vec::new();
        for row in from.max(oldest)..to.min(self.produced) {
            let Some(t) = self.rows.get(place(row)) else {
                break;
            };
            if rows.push(*t).is_err() {
                break;
            }
        }
        Reply::Rows {
            produced: self.produced,
            oldest,
            rows,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::wire::MAX_ROWS_PER_REPLY;
    use crate::Pose;

    fn telemetry(tick: u32) -> Telemetry {
        Telemetry {
            tick,
            t: tick as f32,
            pose: Pose::IDENTITY,
            gripper: 0.0,
            segment: 0,
            slot: 0,
            row: u32::MAX,
        }
    }

    fn fetched(ring: &TelemetryRing, from: u32, to: u32) -> (u32, u32, std::vec::Vec<(u32, u32)>) {
        match ring.rows(from, to) {
            Reply::Rows {
                produced,
                oldest,
                rows,
            } => (
                produced,
                oldest,
                rows.iter().map(|t| (t.row, t.tick)).collect(),
            ),
            other => panic!("{other:?}"),
        }
    }

    extern crate std;

    /// Every row recorded is fetched back by number while the ring holds it, in
    /// order and at most a reply's worth; older rows are reported gone.
    #[test]
    fn rows_are_numbered_kept_and_fetched_by_range() {
        let mut ring = TelemetryRing::default();
        let total = 3 * TELEMETRY_RING as u32 + 17;
        for k in 0..total {
            // Ticks of every 10th control tick: the row number is not the tick.
            assert_eq!(ring.record(telemetry(10 * k)).row, k);
            let oldest = (k + 1).saturating_sub(TELEMETRY_RING as u32);
            for from in [0, oldest, k.saturating_sub(2), k] {
                let (produced, old, rows) = fetched(&ring, from, k + 1);
                assert_eq!((produced, old), (k + 1, oldest));
                let first = from.max(oldest);
                let want: std::vec::Vec<(u32, u32)> = (first
                    ..(k + 1).min(first + MAX_ROWS_PER_REPLY as u32))
                    .map(|r| (r, 10 * r))
                    .collect();
                assert_eq!(rows, want, "from {from} after row {k}");
            }
        }
        // An empty or reversed range, and one beyond the rows produced.
        assert!(fetched(&ring, 900, 900).2.is_empty());
        assert!(fetched(&ring, 901, 900).2.is_empty());
        assert!(fetched(&ring, total, u32::MAX).2.is_empty());
        ring.clear();
        assert_eq!(fetched(&ring, 0, u32::MAX), (0, 0, std::vec::Vec::new()));
    }
}
