//! Reliable delivery over an unreliable datagram link (serial frames or CAN
//! messages), sans-IO: the caller passes `now` in and moves the bytes.
//!
//! * The host ([`Requester`]) numbers every request and keeps up to `W` of them in
//!   flight (a window; `W = 1` is stop-and-wait), each until its reply arrives. The
//!   retransmission timeout is TCP's (RFC 6298, [`RetransmissionTimer`]): a smoothed
//!   round trip and its variation from replies to requests sent once (Karn's rule),
//!   at most twice the round trip (RFC 8985's probe timeout), backed off at an
//!   expiry, which sends only the oldest expired request again (a probe whose reply
//!   tells what became of the others). A request whose tries are used up gives
//!   [`LinkError::Timeout`] naming it. Every reply says which transmission it
//!   answers ([`Received::Reply`]'s `sent`), so a caller that knows what the device
//!   holds (an upload's selective acknowledgement, `wire::Reply::Stored`) finds the
//!   requests lost before it ([`Requester::overtaken`]) and sends them again at once
//!   ([`Requester::retransmit`]) instead of waiting for the timer: a link keeps the
//!   order of frames, so a request sent before an answered one and not held by the
//!   device was lost.
//! * The device ([`ReplyCache`]) remembers the last request's number and CRC and its
//!   reply: a duplicate (a retransmission whose reply was lost, or a frame the link
//!   doubled) gets the same reply again and is *not* executed twice. Requests that
//!   travel in a window (program chunks) are idempotent on the device, so an older
//!   duplicate executed again changes nothing.
//! * Replies carry the request's number; a reply to a request no longer outstanding
//!   (a late duplicate) is recognised as [`Received::Stale`] and ignored.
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
    /// The reply to outstanding request `seq` (which is now complete).
    Reply {
        /// The request's sequence number.
        seq: u16,
        /// The reply.
        reply: Reply,
        /// The transmission order ([`Requester::overtaken`]) of the request's first
        /// transmission: the device had processed every transmission before it that
        /// the link did not lose when it replied.
        sent: u32,
    },
    /// An event.
    Event(Event),
    /// A reply to a request no longer outstanding (a duplicate): ignore it.
    Stale {
        /// Its sequence number.
        seq: u16,
    },
    /// Damaged or not of this protocol: ignore it (the request is retransmitted).
    Bad(WireError),
}

/// Smallest retransmission timeout: the round trips of a serial line or a CAN bus
/// are milliseconds, far below RFC 6298's 1 s floor, which is for the Internet's;
/// but a large request after small ones (the first chunks after the upload's
/// header, 6 ms each at 115200 baud, several in flight) takes longer than their
/// round trips say, so the floor is above that.
pub const MIN_RTO: Duration = Duration::from_millis(40);
/// Expiries in a row without a reply after which the timeout backs off to the
/// ceiling ([`RetransmissionTimer::back_off`]): fewer are lost frames (under issue
/// 10's faults a probe and its reply get through about three times in five), more
/// a link that is gone for a while, which the tries must outlast (32 tries at twice
/// a 40 ms timeout are 2.6 s; backed off to 1 s, some 30 s).
const SILENT_EXPIRIES: u8 = 4;
/// Clock granularity `G` of RFC 6298 (the least variation term).
const GRANULARITY: Duration = Duration::from_millis(1);

/// The retransmission timeout of RFC 6298: `SRTT` and `RTTVAR` from round-trip
/// samples (gains 1/8 and 1/4), `RTO = min(SRTT + max(G, 4 RTTVAR), 2 SRTT)` within
/// `[MIN_RTO, ceiling]`; before the first sample it is the initial one;
/// [`back_off`] doubles it (to twice the sampled one at most, once there are
/// samples) until the next sample or [`end_back_off`].
///
/// [`end_back_off`]: RetransmissionTimer::end_back_off
///
/// [`back_off`]: RetransmissionTimer::back_off
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RetransmissionTimer {
    srtt: Option<Duration>,
    rttvar: Duration,
    rto: Duration,
    ceiling: Duration,
}

impl RetransmissionTimer {
    /// Starts at `initial` (RFC 6298: 1 s), never above `ceiling` (at least `initial`).
    pub fn new(initial: Duration, ceiling: Duration) -> Self {
        let ceiling = ceiling.max(initial).max(MIN_RTO);
        RetransmissionTimer {
            srtt: None,
            rttvar: Duration::ZERO,
            rto: initial.clamp(MIN_RTO, ceiling),
            ceiling,
        }
    }

    /// Takes a round-trip sample (of a request sent once: Karn's rule is the caller's).
    pub fn sample(&mut self, rtt: Duration) {
        let (srtt, rttvar) = match self.srtt {
            None => (rtt, rtt / 2),
            Some(srtt) => {
                let delta = srtt.abs_diff(rtt);
                ((srtt * 7 + rtt) / 8, (self.rttvar * 3 + delta) / 4)
            }
        };
        self.srtt = Some(srtt);
        self.rttvar = rttvar;
        self.end_back_off();
    }

    /// The timeout the samples give: RFC 6298's, but at most twice the smoothed
    /// round trip, the probe timeout of RFC 8985 (a link that keeps the order of
    /// frames tells a loss from the next reply, so a timer that fires early costs
    /// one transmission, one that fires late idles the link); `None` before the
    /// first sample.
    fn sampled(&self) -> Option<Duration> {
        self.srtt.map(|srtt| {
            srtt.saturating_add((self.rttvar * 4).max(GRANULARITY))
                .min(srtt.saturating_mul(2))
                .clamp(MIN_RTO, self.ceiling)
        })
    }

    /// A reply came (even one that gives no sample): the link and the device are
    /// there, so a backed-off timeout goes back to the one the samples give, as
    /// Linux's TCP does on an acknowledgement; before the first sample it stays.
    pub fn end_back_off(&mut self) {
        if let Some(rto) = self.sampled() {
            self.rto = rto;
        }
    }

    /// A retransmission timer expired: doubles the RTO (RFC 6298 5.5), up to the
    /// ceiling; but once there are samples and unless the link has been `silent`
    /// long (an outage, which the tries must outlast), to twice the timeout they give
    /// at most: on a point-to-point link a short silence is lost frames, not a queue
    /// to drain, and each doubling more only idled the link (the 2,000-sample upload
    /// under issue 10's faults: worst x3.2 of its loss-free time against x2.4).
    pub fn back_off(&mut self, silent: bool) {
        let doubled = self.rto.saturating_mul(2).min(self.ceiling);
        self.rto = match self.sampled() {
            Some(rto) if !silent => doubled.min(rto.saturating_mul(2)),
            _ => doubled,
        };
    }

    /// The timeout now.
    pub fn rto(&self) -> Duration {
        self.rto
    }

    /// The smoothed round trip (`None` before the first sample).
    pub fn srtt(&self) -> Option<Duration> {
        self.srtt
    }
}

/// The timeout of a request: its own if it has one, else the timer's `rto`.
fn timeout_of(rto: Duration, own: Duration) -> Duration {
    if own.is_zero() {
        rto
    } else {
        own
    }
}

/// A request in flight.
struct Outstanding {
    seq: u16,
    first_sent: Instant,
    /// When it was last sent.
    last_sent: Instant,
    deadline: Instant,
    /// This request's own timeout, neither the timer's nor backed off (zero: the
    /// timer's).
    own: Duration,
    tries: u8,
    /// Transmission order of the first and of the last transmission.
    first_order: u32,
    last_order: u32,
    len: usize,
    datagram: [u8; MAX_DATAGRAM],
}

/// The host's side of reliable delivery, `W` requests in flight at most. See the
/// module documentation.
pub struct Requester<const W: usize = 1> {
    next_seq: u16,
    timer: RetransmissionTimer,
    max_tries: u8,
    slots: [Option<Outstanding>; W],
    order: u32,
    retransmissions: u32,
    /// When the timer last backed off: requests expiring together back off once.
    backed_off_at: Option<Instant>,
    /// Expiries since the last reply.
    silent_expiries: u8,
    /// When the last reply arrived: a request sent before it waited behind the
    /// requests in flight until then, so its round trip counts from there.
    last_reply: Instant,
}

impl<const W: usize> Requester<W> {
    /// Sequence numbers start at `first_seq` (pick it at random per session, so that a
    /// device cannot mistake a new session's first request for the last one of the
    /// previous session); `timeout` is the initial retransmission timeout and its
    /// ceiling (RFC 6298's initial value is 1 s), `max_tries` transmissions of a
    /// request in all (at least 1).
    pub fn new(first_seq: u16, timeout: Duration, max_tries: u8) -> Self {
        Requester {
            next_seq: first_seq,
            timer: RetransmissionTimer::new(timeout, timeout),
            max_tries: max_tries.max(1),
            slots: [const { None }; W],
            order: 0,
            retransmissions: 0,
            backed_off_at: None,
            silent_expiries: 0,
            last_reply: Instant::ZERO,
        }
    }

    /// Encodes `request` with the next sequence number and returns the datagram to send.
    pub fn send(&mut self, now: Instant, request: Request) -> Result<&[u8], LinkError> {
        self.send_with_timeout(now, request, Duration::ZERO)
    }

    /// [`Requester::send`] with this request's own retransmission timeout (zero: the
    /// timer's): e.g. a commit's, a small request whose round trip is the device's
    /// verification of the whole program, nothing like the chunks' before it that
    /// the timer measured. [`LinkError::Busy`] when `W` requests are in flight.
    pub fn send_with_timeout(
        &mut self,
        now: Instant,
        request: Request,
        own: Duration,
    ) -> Result<&[u8], LinkError> {
        let rto = self.timer.rto();
        let order = self.order;
        let seq = self.next_seq;
        let slot = self
            .slots
            .iter_mut()
            .find(|s| s.is_none())
            .ok_or(LinkError::Busy)?;
        let mut datagram = [0u8; MAX_DATAGRAM];
        let message = ToDevice { seq, request };
        let len = encode_datagram(&message, &mut datagram).map_err(LinkError::Wire)?;
        self.next_seq = seq.wrapping_add(1);
        self.order = order.wrapping_add(1);
        let entry = slot.insert(Outstanding {
            seq,
            first_sent: now,
            last_sent: now,
            deadline: now.plus(timeout_of(rto, own)),
            own,
            tries: 1,
            first_order: order,
            last_order: order,
            len,
            datagram,
        });
        Ok(entry.datagram.get(..entry.len).unwrap_or_default())
    }

    /// When [`Requester::poll`] has something to do (`None`: nothing outstanding).
    pub fn poll_at(&self) -> Option<Instant> {
        self.slots.iter().flatten().map(|p| p.deadline).min()
    }

    /// Whether a request is outstanding.
    pub fn is_pending(&self) -> bool {
        self.in_flight() > 0
    }

    /// Requests outstanding.
    pub fn in_flight(&self) -> usize {
        self.slots.iter().flatten().count()
    }

    /// At or after a deadline: the datagram to send again, or
    /// [`LinkError::Timeout`] when that request's tries are used up (it is dropped).
    /// Of the requests that expired, only the one sent first goes again, a probe
    /// (RFC 8985's tail loss probe): on a link that keeps the order its reply tells
    /// what became of the others ([`Requester::overtaken`]), whose timers restart.
    /// Each expiry backs the timeout off ([`RetransmissionTimer::back_off`]).
    pub fn poll(&mut self, now: Instant) -> Result<Option<&[u8]>, LinkError> {
        let max_tries = self.max_tries;
        let Some(p) = self
            .slots
            .iter_mut()
            .filter(|s| s.as_ref().is_some_and(|p| p.deadline <= now))
            .min_by_key(|s| s.as_ref().map(|p| p.last_order))
        else {
            return Ok(None);
        };
        if p.as_ref().is_some_and(|p| p.tries >= max_tries) {
            let e = p.as_ref().map(|p| LinkError::Timeout {
                seq: p.seq,
                tries: p.tries,
            });
            *p = None;
            return Err(e.unwrap_or(LinkError::Busy));
        }
        if self.backed_off_at != Some(now) {
            self.silent_expiries = self.silent_expiries.saturating_add(1);
            self.timer.back_off(self.silent_expiries > SILENT_EXPIRIES);
            self.backed_off_at = Some(now);
        }
        let rto = self.timer.rto();
        let order = self.order;
        self.order = order.wrapping_add(1);
        self.retransmissions = self.retransmissions.saturating_add(1);
        let probe = p.as_mut().map(|p| {
            p.tries = p.tries.saturating_add(1);
            p.last_order = order;
            p.last_sent = now;
            p.deadline = now.plus(timeout_of(rto, p.own));
            p.seq
        });
        for q in self.slots.iter_mut().flatten() {
            if q.deadline <= now {
                q.deadline = now.plus(timeout_of(rto, q.own));
            }
        }
        let p = self.slots.iter().flatten().find(|p| Some(p.seq) == probe);
        Ok(p.and_then(|p| p.datagram.get(..p.len)))
    }

    /// Sends outstanding request `seq` again now (a loss found by the caller, see
    /// the module documentation); `None` if it is not outstanding or its tries are
    /// used up (the timer then reports it).
    pub fn retransmit(&mut self, now: Instant, seq: u16) -> Option<&[u8]> {
        let rto = self.timer.rto();
        let order = self.order;
        let max_tries = self.max_tries;
        let p = self
            .slots
            .iter_mut()
            .flatten()
            .find(|p| p.seq == seq && p.tries < max_tries)?;
        self.order = order.wrapping_add(1);
        self.retransmissions = self.retransmissions.saturating_add(1);
        p.tries = p.tries.saturating_add(1);
        p.last_order = order;
        p.last_sent = now;
        p.deadline = now.plus(timeout_of(rto, p.own));
        p.datagram.get(..p.len)
    }

    /// The outstanding requests whose last transmission came before transmission
    /// `sent` (of a [`Received::Reply`]): lost, if the device does not hold them.
    pub fn overtaken(&self, sent: u32) -> impl Iterator<Item = u16> + '_ {
        // Orders wrap after 2^32 transmissions: compare as a window, like TCP's.
        self.slots
            .iter()
            .flatten()
            .filter(move |p| (sent.wrapping_sub(p.last_order) as i32) > 0)
            .map(|p| p.seq)
    }

    /// Forgets outstanding request `seq`: the device said it has it (a selective
    /// acknowledgement in another reply).
    pub fn complete(&mut self, seq: u16) {
        for s in &mut self.slots {
            if s.as_ref().is_some_and(|p| p.seq == seq) {
                *s = None;
            }
        }
    }

    /// Transmissions of outstanding request `seq` so far.
    pub fn tries(&self, seq: u16) -> Option<u8> {
        self.slots
            .iter()
            .flatten()
            .find(|p| p.seq == seq)
            .map(|p| p.tries)
    }

    /// Transmissions per request from the next request on (at least 1).
    pub fn set_max_tries(&mut self, max_tries: u8) {
        self.max_tries = max_tries.max(1);
    }

    /// Transmissions per request.
    pub fn max_tries(&self) -> u8 {
        self.max_tries
    }

    /// Gives up on every outstanding request.
    pub fn cancel(&mut self) {
        self.slots.iter_mut().for_each(|s| *s = None);
    }

    /// Retransmissions so far.
    pub fn retransmissions(&self) -> u32 {
        self.retransmissions
    }

    /// The retransmission timer.
    pub fn timer(&self) -> &RetransmissionTimer {
        &self.timer
    }

    /// Reads a datagram from the device at `now`.
    pub fn receive(&mut self, now: Instant, datagram: &[u8]) -> Received {
        match decode_datagram::<FromDevice>(datagram) {
            Err(e) => Received::Bad(e),
            Ok(FromDevice::Event(e)) => Received::Event(e),
            Ok(FromDevice::Reply { seq, reply }) => {
                let Some(slot) = self
                    .slots
                    .iter_mut()
                    .find(|s| s.as_ref().is_some_and(|p| p.seq == seq))
                else {
                    return Received::Stale { seq };
                };
                let Some(p) = slot.take() else {
                    return Received::Stale { seq };
                };
                // Karn's rule: a retransmitted request's reply may answer either
                // copy, so it gives no sample; but before the first sample (the
                // hello was lost) its last copy's round trip is better than the
                // initial timeout, and any reply ends a backoff.
                let waited_from = p.first_sent.max(self.last_reply);
                if p.tries == 1 {
                    self.timer.sample(now.since(waited_from));
                } else if self.timer.srtt().is_none() {
                    self.timer
                        .sample(now.since(p.last_sent.max(self.last_reply)));
                } else {
                    self.timer.end_back_off();
                }
                self.last_reply = now;
                self.silent_expiries = 0;
                // RFC 6298 5.3: a reply restarts the timer of the requests still in
                // flight (they waited behind this one on the link).
                let rto = self.timer.rto();
                for q in self.slots.iter_mut().flatten() {
                    q.deadline = q.deadline.max(now.plus(timeout_of(rto, q.own)));
                }
                Received::Reply {
                    seq,
                    reply,
                    sent: p.first_order,
                }
            }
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

    fn ms(m: u64) -> Instant {
        Instant::from_millis(m)
    }

    #[test]
    fn retransmits_with_backoff_then_times_out() {
        let mut r: Requester = Requester::new(10, Duration::from_millis(100), 3);
        r.send(ms(0), Request::Status).unwrap();
        assert_eq!(r.send(ms(0), Request::Status), Err(LinkError::Busy));
        assert_eq!(r.poll(ms(99)), Ok(None));
        // The ceiling is the initial timeout: backing off keeps 100 ms.
        assert!(r.poll(ms(100)).unwrap().is_some());
        assert_eq!(r.poll_at(), Some(ms(200)));
        assert!(r.poll(ms(200)).unwrap().is_some());
        assert_eq!(
            r.poll(ms(300)),
            Err(LinkError::Timeout { seq: 10, tries: 3 })
        );
        assert_eq!(r.retransmissions(), 2);
        assert!(!r.is_pending());
    }

    #[test]
    fn replies_match_by_sequence_number() {
        let mut r: Requester = Requester::new(u16::MAX, Duration::from_millis(100), 3);
        r.send(
            Instant::ZERO,
            Request::Hello {
                version: PROTOCOL_VERSION,
            },
        )
        .unwrap();
        let (stale, n) = reply_datagram(7, Reply::Ack);
        assert_eq!(r.receive(ms(1), &stale[..n]), Received::Stale { seq: 7 });
        let (good, n) = reply_datagram(u16::MAX, Reply::Ack);
        assert!(matches!(
            r.receive(ms(1), &good[..n]),
            Received::Reply {
                seq: u16::MAX,
                reply: Reply::Ack,
                ..
            }
        ));
        // The duplicate of the same reply is stale now.
        assert_eq!(
            r.receive(ms(1), &good[..n]),
            Received::Stale { seq: u16::MAX }
        );
        // Sequence numbers wrap.
        let d = r.send(Instant::ZERO, Request::Status).unwrap();
        assert_eq!(decode_datagram::<ToDevice>(d).unwrap().seq, 0);
    }

    /// RFC 6298's equations on a known series: the first sample sets SRTT = R and
    /// RTTVAR = R/2; later ones smooth with gains 1/8 and 1/4; the RTO is at most
    /// twice SRTT (RFC 8985's probe timeout) and stays within the floor and the
    /// ceiling; a backoff doubles it, to twice the sampled one at most once there
    /// are samples (to the ceiling before, and in a long silence); a reply ends the
    /// backoff.
    #[test]
    fn timer_follows_rfc_6298() {
        let mut t = RetransmissionTimer::new(Duration::from_millis(100), Duration::from_secs(1));
        assert_eq!(t.rto(), Duration::from_millis(100));
        for doubled in [200, 400, 800, 1000, 1000] {
            t.back_off(false);
            assert_eq!(t.rto(), Duration::from_millis(doubled));
        }
        t.end_back_off();
        assert_eq!(t.rto(), Duration::from_secs(1));
        t.sample(Duration::from_millis(40));
        assert_eq!(t.srtt(), Some(Duration::from_millis(40)));
        // min(SRTT + 4 RTTVAR = 120, 2 SRTT = 80).
        assert_eq!(t.rto(), Duration::from_millis(80));
        t.sample(Duration::from_millis(80));
        // SRTT = 7/8 40 + 1/8 80 = 45; RTTVAR = 3/4 20 + 1/4 |40 - 80| = 25.
        assert_eq!(t.srtt(), Some(Duration::from_millis(45)));
        assert_eq!(t.rto(), Duration::from_millis(90));
        for _ in 0..100 {
            t.sample(Duration::from_millis(45));
        }
        // RTTVAR decays to below G: SRTT + G.
        assert_eq!(t.rto(), Duration::from_millis(46));
        t.back_off(false);
        assert_eq!(t.rto(), Duration::from_millis(92));
        t.back_off(false);
        assert_eq!(t.rto(), Duration::from_millis(92));
        // A long silence: doubled to the ceiling.
        t.back_off(true);
        assert_eq!(t.rto(), Duration::from_millis(184));
        t.end_back_off();
        assert_eq!(t.rto(), Duration::from_millis(46));
        for _ in 0..100 {
            t.sample(Duration::from_micros(100));
        }
        assert_eq!(t.rto(), MIN_RTO);
    }

    /// Karn's rule: the reply to a retransmitted request gives no sample, but ends
    /// the backoff; before the first sample its last copy's round trip is one.
    #[test]
    fn karn_no_sample_from_retransmissions() {
        let mut r: Requester = Requester::new(0, Duration::from_millis(500), 5);
        r.send(ms(0), Request::Status).unwrap();
        assert!(r.poll(ms(500)).unwrap().is_some());
        let (d, n) = reply_datagram(0, Reply::Ack);
        assert!(matches!(
            r.receive(ms(510), &d[..n]),
            Received::Reply { .. }
        ));
        assert_eq!(r.timer().srtt(), Some(Duration::from_millis(10)));
        r.send(ms(600), Request::Status).unwrap();
        assert!(r.poll(ms(640)).unwrap().is_some());
        assert_eq!(r.timer().rto(), Duration::from_millis(80));
        let (d, n) = reply_datagram(1, Reply::Ack);
        r.receive(ms(700), &d[..n]);
        assert_eq!(r.timer().srtt(), Some(Duration::from_millis(10)));
        assert_eq!(r.timer().rto(), MIN_RTO);
        r.send(ms(800), Request::Status).unwrap();
        let (d, n) = reply_datagram(2, Reply::Ack);
        r.receive(ms(830), &d[..n]);
        // SRTT = 7/8 10 + 1/8 30.
        assert_eq!(r.timer().srtt(), Some(Duration::from_micros(12_500)));
    }

    /// Expiries without a reply back off to twice the sampled timeout, and after
    /// `SILENT_EXPIRIES` of them to the ceiling, so that the tries outlast an outage;
    /// a reply starts over.
    #[test]
    fn a_long_silence_backs_off_to_the_ceiling() {
        let mut r: Requester = Requester::new(0, Duration::from_secs(1), 32);
        r.send(ms(0), Request::Status).unwrap();
        let (d, n) = reply_datagram(0, Reply::Ack);
        r.receive(ms(10), &d[..n]);
        assert_eq!(r.timer().rto(), MIN_RTO);
        r.send(ms(100), Request::Status).unwrap();
        let mut waits = heapless::Vec::<u64, 16>::new();
        let mut now = ms(100);
        for _ in 0..10 {
            let at = r.poll_at().unwrap();
            waits.push(at.since(now).as_millis() as u64).unwrap();
            now = at;
            assert!(r.poll(now).unwrap().is_some());
        }
        assert_eq!(waits, [40, 80, 80, 80, 80, 160, 320, 640, 1000, 1000]);
        let (d, n) = reply_datagram(1, Reply::Ack);
        r.receive(now, &d[..n]);
        assert_eq!(r.timer().rto(), MIN_RTO);
    }

    /// The timer's expiry sends again only the oldest of the requests that expired
    /// (a probe); a request sent behind others counts its round trip from the reply
    /// before its own; a request with its own timeout keeps it.
    #[test]
    fn expiry_probes_the_oldest() {
        let mut r: Requester<4> = Requester::new(0, Duration::from_millis(100), 8);
        for _ in 0..3 {
            r.send(ms(0), Request::Status).unwrap();
        }
        let probe = r.poll(ms(100)).unwrap().unwrap().to_vec();
        assert_eq!(decode_datagram::<ToDevice>(&probe).unwrap().seq, 0);
        assert_eq!(r.poll(ms(100)), Ok(None));
        assert_eq!((r.tries(1), r.tries(2)), (Some(1), Some(1)));
        assert_eq!(r.poll_at(), Some(ms(200)));
        // 0's probe came back at 150 (the first sample: 50 ms); 1 waited behind it
        // until then (20 ms, not 170).
        let (d, n) = reply_datagram(0, Reply::Ack);
        r.receive(ms(150), &d[..n]);
        assert_eq!(r.timer().srtt(), Some(Duration::from_millis(50)));
        let (d, n) = reply_datagram(1, Reply::Ack);
        r.receive(ms(170), &d[..n]);
        assert_eq!(r.timer().srtt(), Some(Duration::from_micros(46_250)));
        r.complete(2);
        r.send_with_timeout(ms(200), Request::Commit, Duration::from_millis(250))
            .unwrap();
        assert_eq!(r.poll_at(), Some(ms(450)));
        assert!(r.poll(ms(450)).unwrap().is_some());
        assert_eq!(r.poll_at(), Some(ms(700)));
    }

    /// A window: requests in flight up to `W`; replies in any order; a request sent
    /// before an answered one is overtaken (lost) and sent again at once; one the
    /// device acknowledged selectively is completed without its reply.
    #[test]
    fn window_finds_overtaken_requests() {
        let mut r: Requester<4> = Requester::new(100, Duration::from_millis(200), 4);
        for _ in 0..4 {
            r.send(ms(0), Request::Status).unwrap();
        }
        assert_eq!(r.send(ms(0), Request::Status), Err(LinkError::Busy));
        assert_eq!(r.in_flight(), 4);
        let (d, n) = reply_datagram(102, Reply::Ack);
        let Received::Reply { seq: 102, sent, .. } = r.receive(ms(5), &d[..n]) else {
            panic!("not the reply");
        };
        let mut lost: heapless::Vec<u16, 4> = r.overtaken(sent).collect();
        lost.sort_unstable();
        assert_eq!(lost.as_slice(), &[100, 101]);
        assert!(r.retransmit(ms(5), 100).is_some());
        // 100 was sent again after 102: no longer overtaken by it.
        assert_eq!(r.overtaken(sent).collect::<heapless::Vec<u16, 4>>(), [101]);
        r.complete(101);
        assert_eq!(r.in_flight(), 2);
        assert_eq!(r.retransmissions(), 1);
        assert!(r.retransmit(ms(5), 102).is_none());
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
