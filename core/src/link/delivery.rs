//! Reliable delivery over an unreliable datagram link (serial frames or CAN
//! messages), sans-IO: the caller passes `now` in and moves the bytes.
//!
//! * The host ([`Requester`]) numbers every request; one request is outstanding at a
//!   time (stop-and-wait: the device's replies are small, so the link idles only for
//!   the length of a reply). A request without a reply by its deadline is sent again
//!   with the same number, at most `max_tries` times in all, then
//!   [`LinkError::Timeout`] says which request gave up.
//! * The device ([`ReplyCache`]) remembers the last request's number and CRC and its
//!   reply: a duplicate (a retransmission whose reply was lost, or a frame the link
//!   doubled) gets the same reply again and is *not* executed twice.
//! * Replies carry the request's number; a reply to an older request (a late
//!   duplicate) is recognised as [`Received::Stale`] and ignored.
//! * Events (telemetry, end of motion) are not acknowledged: telemetry carries its
//!   control tick so the host sees gaps; the end of a motion can also be read with a
//!   status request.

use core::time::Duration;

use crate::link::wire::{
    check_datagram, decode_datagram, encode_datagram, Event, FromDevice, Reply, Request, ToDevice,
    WireError, CRC_LEN, MAX_DATAGRAM,
};

/// A point in time, microseconds since an arbitrary epoch (the caller's clock).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Instant {
    micros: u64,
}

impl Instant {
    /// The epoch.
    pub const ZERO: Instant = Instant { micros: 0 };

    /// From microseconds since the epoch.
    pub const fn from_micros(micros: u64) -> Self {
        Instant { micros }
    }

    /// From milliseconds since the epoch.
    pub const fn from_millis(millis: u64) -> Self {
        Instant {
            micros: millis.saturating_mul(1000),
        }
    }

    /// Microseconds since the epoch.
    pub const fn micros(self) -> u64 {
        self.micros
    }

    /// `self + d`, saturating.
    pub fn plus(self, d: Duration) -> Self {
        let d = u64::try_from(d.as_micros()).unwrap_or(u64::MAX);
        Instant {
            micros: self.micros.saturating_add(d),
        }
    }

    /// `self - earlier`, zero if `earlier` is later.
    pub fn since(self, earlier: Instant) -> Duration {
        Duration::from_micros(self.micros.saturating_sub(earlier.micros))
    }
}

/// Why the link gave up.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum LinkError {
    /// A request is still outstanding.
    Busy,
    /// The request does not encode.
    Wire(WireError),
    /// No reply after `tries` transmissions of request `seq`.
    Timeout {
        /// Sequence number.
        seq: u16,
        /// Transmissions made.
        tries: u8,
    },
}

impl core::fmt::Display for LinkError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            LinkError::Busy => write!(f, "a request is still outstanding"),
            LinkError::Wire(e) => write!(f, "{e}"),
            LinkError::Timeout { tries, .. } => {
                write!(f, "no reply after {tries} transmissions")
            }
        }
    }
}

/// What a datagram from the device was.
#[derive(Clone, Debug, PartialEq)]
pub enum Received {
    /// The reply to the outstanding request (which is now complete).
    Reply(Reply),
    /// An event.
    Event(Event),
    /// A reply to an earlier request (a duplicate): ignore it.
    Stale {
        /// Its sequence number.
        seq: u16,
    },
    /// Damaged or not of this protocol: ignore it (the request is retransmitted).
    Bad(WireError),
}

#[derive(Clone, Copy, Debug)]
struct Pending {
    seq: u16,
    deadline: Instant,
    timeout: Duration,
    tries: u8,
}

/// The host's side of reliable delivery. See the module documentation.
pub struct Requester {
    next_seq: u16,
    timeout: Duration,
    max_tries: u8,
    pending: Option<Pending>,
    datagram: [u8; MAX_DATAGRAM],
    len: usize,
    retransmissions: u32,
}

impl Requester {
    /// Sequence numbers start at `first_seq` (pick it at random per session, so that a
    /// device cannot mistake a new session's first request for the last one of the
    /// previous session); every request waits `timeout` for its reply before it is
    /// sent again, `max_tries` transmissions in all (at least 1).
    pub fn new(first_seq: u16, timeout: Duration, max_tries: u8) -> Self {
        Requester {
            next_seq: first_seq,
            timeout,
            max_tries: max_tries.max(1),
            pending: None,
            datagram: [0; MAX_DATAGRAM],
            len: 0,
            retransmissions: 0,
        }
    }

    /// Encodes `request` with the next sequence number and returns the datagram to send.
    pub fn send(&mut self, now: Instant, request: Request) -> Result<&[u8], LinkError> {
        let timeout = self.timeout;
        self.send_with_timeout(now, request, timeout)
    }

    /// [`Requester::send`] with a timeout for this request (e.g. a commit, which
    /// verifies the whole program on the device).
    pub fn send_with_timeout(
        &mut self,
        now: Instant,
        request: Request,
        timeout: Duration,
    ) -> Result<&[u8], LinkError> {
        if self.pending.is_some() {
            return Err(LinkError::Busy);
        }
        let seq = self.next_seq;
        let message = ToDevice { seq, request };
        self.len = encode_datagram(&message, &mut self.datagram).map_err(LinkError::Wire)?;
        self.next_seq = seq.wrapping_add(1);
        self.pending = Some(Pending {
            seq,
            deadline: now.plus(timeout),
            timeout,
            tries: 1,
        });
        Ok(self.datagram.get(..self.len).unwrap_or_default())
    }

    /// When [`Requester::poll`] has something to do (`None`: nothing outstanding).
    pub fn poll_at(&self) -> Option<Instant> {
        self.pending.map(|p| p.deadline)
    }

    /// Whether a request is outstanding.
    pub fn is_pending(&self) -> bool {
        self.pending.is_some()
    }

    /// At or after the deadline: the datagram to send again, or
    /// [`LinkError::Timeout`] when the tries are used up (the request is dropped).
    pub fn poll(&mut self, now: Instant) -> Result<Option<&[u8]>, LinkError> {
        let Some(p) = self.pending.as_mut() else {
            return Ok(None);
        };
        if now < p.deadline {
            return Ok(None);
        }
        if p.tries >= self.max_tries {
            let e = LinkError::Timeout {
                seq: p.seq,
                tries: p.tries,
            };
            self.pending = None;
            return Err(e);
        }
        p.tries = p.tries.saturating_add(1);
        p.deadline = now.plus(p.timeout);
        self.retransmissions = self.retransmissions.saturating_add(1);
        Ok(Some(self.datagram.get(..self.len).unwrap_or_default()))
    }

    /// Transmissions per request from the next request on (at least 1).
    pub fn set_max_tries(&mut self, max_tries: u8) {
        self.max_tries = max_tries.max(1);
    }

    /// Transmissions per request.
    pub fn max_tries(&self) -> u8 {
        self.max_tries
    }

    /// Gives up on the outstanding request.
    pub fn cancel(&mut self) {
        self.pending = None;
    }

    /// Retransmissions so far.
    pub fn retransmissions(&self) -> u32 {
        self.retransmissions
    }

    /// Reads a datagram from the device.
    pub fn receive(&mut self, datagram: &[u8]) -> Received {
        match decode_datagram::<FromDevice>(datagram) {
            Err(e) => Received::Bad(e),
            Ok(FromDevice::Event(e)) => Received::Event(e),
            Ok(FromDevice::Reply { seq, reply }) => match self.pending {
                Some(p) if p.seq == seq => {
                    self.pending = None;
                    Received::Reply(reply)
                }
                _ => Received::Stale { seq },
            },
        }
    }
}

/// Largest reply datagram the device caches for duplicates.
pub const MAX_REPLY: usize = 256;

/// The device's side: the last request's identity and its reply.
pub struct ReplyCache {
    last: Option<(u16, u32)>,
    reply: [u8; MAX_REPLY],
    len: usize,
}

impl Default for ReplyCache {
    fn default() -> Self {
        Self::new()
    }
}

impl ReplyCache {
    /// Empty.
    pub const fn new() -> Self {
        ReplyCache {
            last: None,
            reply: [0; MAX_REPLY],
            len: 0,
        }
    }

    /// The identity of a request datagram: its sequence number and CRC (the last
    /// four bytes), `None` if the datagram is damaged.
    pub fn identity(seq: u16, datagram: &[u8]) -> Option<(u16, u32)> {
        check_datagram(datagram).ok()?;
        let tail = datagram.get(datagram.len().checked_sub(CRC_LEN)?..)?;
        let mut crc = [0u8; CRC_LEN];
        crc.copy_from_slice(tail);
        Some((seq, u32::from_le_bytes(crc)))
    }

    /// The cached reply if `identity` is the last request's.
    pub fn lookup(&self, identity: (u16, u32)) -> Option<&[u8]> {
        (self.last == Some(identity)).then(|| self.reply.get(..self.len).unwrap_or_default())
    }

    /// Remembers the reply to `identity` (a reply too long to cache is not, and its
    /// request would then be executed again if repeated: replies are far shorter).
    pub fn store(&mut self, identity: (u16, u32), reply: &[u8]) {
        match self.reply.get_mut(..reply.len()) {
            Some(dst) => {
                dst.copy_from_slice(reply);
                self.len = reply.len();
                self.last = Some(identity);
            }
            None => self.last = None,
        }
    }

    /// Forgets everything.
    pub fn clear(&mut self) {
        self.last = None;
        self.len = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::wire::PROTOCOL_VERSION;

    fn reply_datagram(seq: u16, reply: Reply) -> ([u8; 64], usize) {
        let mut buf = [0u8; 64];
        let n = encode_datagram(&FromDevice::Reply { seq, reply }, &mut buf).unwrap();
        (buf, n)
    }

    #[test]
    fn retransmits_then_times_out() {
        let mut r = Requester::new(10, Duration::from_millis(100), 3);
        let t0 = Instant::from_millis(0);
        r.send(t0, Request::Status).unwrap();
        assert_eq!(r.send(t0, Request::Status), Err(LinkError::Busy));
        assert_eq!(r.poll(Instant::from_millis(99)), Ok(None));
        assert!(r.poll(Instant::from_millis(100)).unwrap().is_some());
        assert!(r.poll(Instant::from_millis(200)).unwrap().is_some());
        assert_eq!(
            r.poll(Instant::from_millis(300)),
            Err(LinkError::Timeout { seq: 10, tries: 3 })
        );
        assert_eq!(r.retransmissions(), 2);
        assert!(!r.is_pending());
    }

    #[test]
    fn replies_match_by_sequence_number() {
        let mut r = Requester::new(u16::MAX, Duration::from_millis(100), 3);
        r.send(
            Instant::ZERO,
            Request::Hello {
                version: PROTOCOL_VERSION,
            },
        )
        .unwrap();
        let (stale, n) = reply_datagram(7, Reply::Ack);
        assert_eq!(r.receive(&stale[..n]), Received::Stale { seq: 7 });
        let (good, n) = reply_datagram(u16::MAX, Reply::Ack);
        assert_eq!(r.receive(&good[..n]), Received::Reply(Reply::Ack));
        // The duplicate of the same reply is stale now.
        assert_eq!(r.receive(&good[..n]), Received::Stale { seq: u16::MAX });
        // Sequence numbers wrap.
        let d = r.send(Instant::ZERO, Request::Status).unwrap();
        assert_eq!(decode_datagram::<ToDevice>(d).unwrap().seq, 0);
    }

    #[test]
    fn reply_cache_answers_duplicates_only() {
        let mut buf = [0u8; 64];
        let n = encode_datagram(
            &ToDevice {
                seq: 4,
                request: Request::Commit,
            },
            &mut buf,
        )
        .unwrap();
        let id = ReplyCache::identity(4, &buf[..n]).unwrap();
        let mut cache = ReplyCache::new();
        assert_eq!(cache.lookup(id), None);
        cache.store(id, b"reply");
        assert_eq!(cache.lookup(id), Some(&b"reply"[..]));
        assert_eq!(cache.lookup((4, id.1 ^ 1)), None);
        assert_eq!(cache.lookup((5, id.1)), None);
    }
}
