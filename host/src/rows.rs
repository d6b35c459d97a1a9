//! The telemetry of a run by row number: rows lost on the link are found from the
//! gaps in the numbers and fetched again from the device's ring of the latest rows
//! ([`Request::Rows`]); rows the ring no longer holds are counted as missing.

use std::collections::{BTreeMap, BTreeSet};

use teachonce_core::link::Instant;
use teachonce_core::wire::{Event, Reply, Request, Telemetry, MAX_ROWS_PER_REPLY};

use crate::client::{DeviceError, Incoming, Session, Transport};

/// Rows requests in flight at most while the run streams ([`RowLog::ask`]).
pub const ROWS_IN_FLIGHT: usize = 8;
/// A rows request unanswered for this long is sent again as a new request beside
/// it (twice the requests in flight at most): the retransmission timer the requests
/// share backs off to its ceiling (1 s) under loss, and the ring's reach at 100 Hz
/// is 2.56 s.
pub const ASK_AGAIN_AFTER: std::time::Duration = std::time::Duration::from_millis(250);

/// See the module documentation.
#[derive(Debug, Default)]
pub struct RowLog {
    /// Rows received (as events or fetched again), by number.
    rows: BTreeMap<u32, Telemetry>,
    /// One past the highest row number seen.
    next: u32,
    /// Rows below `next` neither received nor known gone: lost on the link.
    gaps: BTreeSet<u32>,
    /// The gaps a request in flight asks for.
    asked: BTreeSet<u32>,
    /// The rows requests in flight: sequence number, rows `from..to`, when sent
    /// (`None` once asked again).
    in_flight: BTreeMap<u16, (u32, u32, Option<Instant>)>,
    /// Rows lost on the link that the device's ring no longer held.
    gone: usize,
    /// Rows fetched again.
    refetched: usize,
    /// The slot every row must belong to (`None`: any, as in a behaviors run).
    slot: Option<u8>,
    /// Rows asked for in one request: halved when requests had to be sent again
    /// (a long reply is the likelier to be corrupted), one more after a reply
    /// without, up to [`MAX_ROWS_PER_REPLY`].
    span: u32,
    /// The session's retransmissions at the last reply.
    retries: u32,
}

impl RowLog {
    /// An empty log; with `slot`, a row of another slot is a protocol error.
    pub fn new(slot: Option<u8>) -> Self {
        RowLog {
            slot,
            span: MAX_ROWS_PER_REPLY as u32,
            ..RowLog::default()
        }
    }

    /// Takes a row that arrived; a row numbered past the next one expected leaves
    /// the ones in between as gaps (the links keep the order of what they carry).
    fn take<T: Transport>(
        &mut self,
        session: &Session<T>,
        telemetry: Telemetry,
    ) -> Result<(), DeviceError> {
        if let Some(slot) = self.slot.filter(|s| *s != telemetry.slot) {
            return Err(DeviceError::Protocol {
                place: session.transport.describe(),
                what: format!(
                    "telemetry of slot {} while running slot {slot}",
                    telemetry.slot
                ),
            });
        }
        let row = telemetry.row;
        if row >= self.next {
            self.gaps.extend(self.next..row);
            self.next = row.saturating_add(1);
        }
        self.gaps.remove(&row);
        self.asked.remove(&row);
        self.rows.insert(row, telemetry);
        Ok(())
    }

    /// Takes a row streamed by the device, then asks for the gaps again.
    pub fn stream<T: Transport>(
        &mut self,
        session: &mut Session<T>,
        telemetry: Telemetry,
    ) -> Result<(), DeviceError> {
        self.take(session, telemetry)?;
        self.ask(session)
    }

    /// Asks for the oldest gaps not asked for yet (the first to leave the device's
    /// ring), up to [`ROWS_IN_FLIGHT`] requests in flight: promptly, without waiting for
    /// the replies, so that the stream is read on meanwhile.
    pub fn ask<T: Transport>(&mut self, session: &mut Session<T>) -> Result<(), DeviceError> {
        let now = session.transport.now();
        let late: Vec<(u16, u32, u32)> = self
            .in_flight
            .iter()
            .filter_map(|(seq, (from, to, sent))| {
                sent.filter(|t| now.since(*t) >= ASK_AGAIN_AFTER)
                    .map(|_| (*seq, *from, *to))
            })
            .collect();
        for (seq, from, to) in late {
            if self.in_flight.len() >= 2 * ROWS_IN_FLIGHT {
                break;
            }
            if let Some(entry) = self.in_flight.get_mut(&seq) {
                entry.2 = None;
            }
            let again = session.send(Request::Rows { from, to })?;
            self.in_flight.insert(again, (from, to, Some(now)));
        }
        while self.in_flight.len() < ROWS_IN_FLIGHT {
            let Some(from) = self.gaps.difference(&self.asked).next().copied() else {
                return Ok(());
            };
            let mut to = from.saturating_add(1);
            while to - from < self.span && self.gaps.contains(&to) && !self.asked.contains(&to) {
                to += 1;
            }
            let seq = session.send(Request::Rows { from, to })?;
            self.asked.extend(from..to);
            self.in_flight.insert(seq, (from, to, Some(now)));
        }
        Ok(())
    }

    /// Takes the reply to request `seq` if it is one of [`RowLog::ask`]'s (false
    /// if not): its rows, and the rows asked for that the ring no longer holds
    /// are gone (the others are asked for again).
    pub fn on_reply<T: Transport>(
        &mut self,
        session: &mut Session<T>,
        seq: u16,
        reply: Reply,
    ) -> Result<bool, DeviceError> {
        let Some((from, to, _)) = self.in_flight.remove(&seq) else {
            return Ok(false);
        };
        let (_, oldest) = self.take_rows(session, reply)?;
        for row in from..to {
            self.asked.remove(&row);
            if row < oldest && self.gaps.remove(&row) {
                self.gone += 1;
            }
        }
        Ok(true)
    }

    /// Takes the rows of a [`Reply::Rows`] (a protocol error for another reply);
    /// the rows produced and the oldest the ring holds. Adapts the span to the
    /// retransmissions since the last reply.
    fn take_rows<T: Transport>(
        &mut self,
        session: &Session<T>,
        reply: Reply,
    ) -> Result<(u32, u32), DeviceError> {
        let Reply::Rows {
            produced,
            oldest,
            rows,
        } = reply
        else {
            return Err(DeviceError::Protocol {
                place: session.transport.describe(),
                what: format!("unexpected reply to a rows request: {reply:?}"),
            });
        };
        for telemetry in rows {
            if !self.rows.contains_key(&telemetry.row) {
                self.refetched += 1;
            }
            self.take(session, telemetry)?;
        }
        let retries = session.retries();
        self.span = if retries > self.retries {
            (self.span / 2).max(1)
        } else {
            (self.span + 1).min(MAX_ROWS_PER_REPLY as u32)
        };
        self.retries = retries;
        Ok((produced, oldest))
    }

    /// After the run's end: waits for the requests in flight, asks the device how
    /// many rows the run numbered and fetches every one not received (the gaps,
    /// and the tail lost after the last row that arrived).
    pub fn complete<T: Transport>(&mut self, session: &mut Session<T>) -> Result<(), DeviceError> {
        while !self.in_flight.is_empty() {
            let deadline = session
                .transport
                .now()
                .plus(std::time::Duration::from_secs(1));
            match session.next_incoming(deadline, "a rows request")? {
                Some(Incoming::Reply(seq, reply)) => {
                    self.on_reply(session, seq, reply)?;
                }
                Some(Incoming::Event(Event::Telemetry(t))) => self.take(session, t)?,
                Some(Incoming::Event(_)) | None => {}
            }
        }
        loop {
            let from = self.gaps.first().copied().unwrap_or(self.next);
            let mut to = from.saturating_add(1);
            while to - from < self.span && (to >= self.next || self.gaps.contains(&to)) {
                to += 1;
            }
            let reply = session.call(Request::Rows { from, to })?;
            let (produced, oldest) = self.take_rows(session, reply)?;
            if produced > self.next {
                self.gaps.extend(self.next..produced);
                self.next = produced;
            }
            // Below the ring's oldest row, or asked for and not given (the device
            // has not produced it: another run began), the rows will not come.
            let lost: Vec<u32> = self
                .gaps
                .iter()
                .copied()
                .take_while(|r| *r < oldest || *r == from)
                .collect();
            for row in lost {
                self.gaps.remove(&row);
                self.gone += 1;
            }
            if self.gaps.is_empty() {
                return Ok(());
            }
        }
    }

    /// Rows lost on the link and gone from the device's ring before they could be
    /// fetched again.
    pub fn missing(&self) -> usize {
        self.gone + self.gaps.len()
    }

    /// Rows fetched again from the device's ring.
    pub fn refetched(&self) -> usize {
        self.refetched
    }

    /// The rows received, in order.
    pub fn into_rows(self) -> Vec<Telemetry> {
        self.rows.into_values().collect()
    }
}
