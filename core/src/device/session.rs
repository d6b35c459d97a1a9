//! Authenticated sessions of a keyed device, after AUTOSAR SecOC's freshness values:
//! every state-changing request travels inside [`Request::Authenticated`] with a
//! message counter and an HMAC-SHA256 tag over the session nonce, the counter and the
//! inner request's bytes (whose first byte is the request's kind; the slot, the
//! program's version and the other fields follow). The nonce is the device's boot
//! counter (SecOC's trip counter), kept in flash ([`TripCounter`]) and advanced,
//! power-cut safe, before the first session of a power-up is granted; the counter is
//! checked against an anti-replay window (IPsec's, RFC 4303 §3.4.3): above the
//! highest accepted, or within [`REPLAY_WINDOW`] below it and not seen. So a replay
//! of any earlier exchange, of this power-up or an earlier one, is refused. `Stop`
//! and the read-only requests are taken from anyone. Uploads are also limited to
//! ten attempts a second ([`UPLOAD_BURST`], [`UPLOAD_REFILL`]) before anything is
//! erased.

use core::time::Duration;

use embedded_storage::nor_flash::NorFlash;
use hmac::Mac;

use crate::link::delivery::Instant;
use crate::link::wire::{FlashOp, Refusal, Reply, Request, MAX_AUTHENTICATED, TAG_LEN};

use super::sign::mac;
use super::slots::flash_error;
use super::Controller;

/// Domain separation of request tags.
pub const REQUEST_CONTEXT: &[u8] = b"teachonce request v4\0";
/// Counters below the highest accepted that are still taken (once each).
pub const REPLAY_WINDOW: u32 = 64;
/// Upload attempts allowed in a burst.
pub const UPLOAD_BURST: u32 = 16;
/// One more upload attempt is allowed every this long.
pub const UPLOAD_REFILL: Duration = Duration::from_millis(100);

/// The tag of `request` (its postcard bytes) in the session `nonce` with `counter`.
pub fn request_tag(key: &[u8], nonce: u32, counter: u32, request: &[u8]) -> Option<[u8; TAG_LEN]> {
    let mut m = mac(key)?;
    m.update(REQUEST_CONTEXT);
    m.update(&nonce.to_le_bytes());
    m.update(&counter.to_le_bytes());
    m.update(request);
    Some(m.finalize().into_bytes().into())
}

/// `request` authenticated for the session `nonce` with `counter` (the host's side);
/// `None` for a bad key or a request too large to carry.
pub fn seal(key: &[u8], nonce: u32, counter: u32, request: &Request) -> Option<Request> {
    let mut bytes = [0u8; MAX_AUTHENTICATED];
    let inner = postcard::to_slice(request, &mut bytes).ok()?;
    let tag = request_tag(key, nonce, counter, inner)?;
    Some(Request::Authenticated {
        counter,
        tag,
        request: heapless::Vec::from_slice(inner).ok()?,
    })
}

/// Whether a keyed device takes `request` without a tag: the read-only requests, the
/// session's opening, and `Stop` (stopping is never locked out). Every other request
/// changes the device's state (a heartbeat keeps a motion going) and needs a tag.
/// No wildcard: a new request must be placed here.
pub fn open_to_anyone(request: &Request) -> bool {
    match request {
        Request::Hello { .. }
        | Request::Status
        | Request::SlotInfo { .. }
        | Request::GetLimits
        | Request::OpenSession
        | Request::Stop
        | Request::Rows { .. } => true,
        Request::BeginUpload(_)
        | Request::Chunk { .. }
        | Request::Commit
        | Request::AbortUpload
        | Request::Scene(_)
        | Request::SceneAt { .. }
        | Request::Start { .. }
        | Request::Pause
        | Request::Resume
        | Request::SetLimits(_)
        | Request::Authenticated { .. }
        | Request::Heartbeat
        | Request::QueueBehavior { .. }
        | Request::CancelBehavior { .. }
        | Request::StartBehaviors { .. } => false,
    }
}

/// Whether `request`, or the inner request an [`Request::Authenticated`] carries,
/// passes `test`. The inner bytes are decoded as [`Controller`]'s
/// unsealing decodes them, but the tag is not checked: for classifying a request
/// (a chunk, one open to anyone), never for acting on it.
pub fn plain_or_sealed(request: &Request, test: impl Fn(&Request) -> bool) -> bool {
    match request {
        Request::Authenticated { request, .. } => decode_inner(request).is_ok_and(|r| test(&r)),
        r => test(r),
    }
}

/// The inner request of an authenticated one: one whole request, no trailing bytes,
/// not itself authenticated, a hello or a session's opening.
pub(super) fn decode_inner(bytes: &[u8]) -> Result<Request, Refusal> {
    let (inner, rest) =
        postcard::take_from_bytes::<Request>(bytes).map_err(|_| Refusal::Undecodable)?;
    let nested = matches!(
        inner,
        Request::Authenticated { .. } | Request::Hello { .. } | Request::OpenSession
    );
    if !rest.is_empty() || nested {
        return Err(Refusal::Undecodable);
    }
    Ok(inner)
}

/// The boot counter in two flash sectors at `address`: a log of 8-byte entries
/// (counter, its complement) written into erased space; the valid entry with the
/// highest counter wins. The other sector is erased only when the current one is
/// full, so a power cut at any point leaves the highest counter readable.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TripCounter {
    /// Address of the first of the two sectors (a multiple of the erase size).
    pub address: u32,
}

const ENTRY: usize = 8;

impl TripCounter {
    fn entries<F: NorFlash>() -> u32 {
        u32::try_from(F::ERASE_SIZE / ENTRY).unwrap_or(0)
    }

    fn entry_address<F: NorFlash>(&self, sector: u32, index: u32) -> u32 {
        let sector_size = u32::try_from(F::ERASE_SIZE).unwrap_or(0);
        self.address
            .saturating_add(sector.saturating_mul(sector_size))
            .saturating_add(index.saturating_mul(ENTRY as u32))
    }

    /// Whether the two sectors fit `flash` and entries can be written there.
    pub fn fits<F: NorFlash>(&self, flash: &F) -> bool {
        let sector = F::ERASE_SIZE as u64;
        sector >= ENTRY as u64
            && ENTRY.is_multiple_of(F::WRITE_SIZE)
            && ENTRY.is_multiple_of(F::READ_SIZE)
            && u64::from(self.address).is_multiple_of(sector)
            && u64::from(self.address) + 2 * sector <= flash.capacity() as u64
    }

    /// The highest counter and where it is (sector, entry), `None` if none is valid.
    fn highest<F: NorFlash>(&self, flash: &mut F) -> Option<(u32, u32, u32)> {
        let mut best: Option<(u32, u32, u32)> = None;
        for sector in 0..2 {
            for index in 0..Self::entries::<F>() {
                let mut e = [0u8; ENTRY];
                if flash
                    .read(self.entry_address::<F>(sector, index), &mut e)
                    .is_err()
                {
                    continue;
                }
                let [a0, a1, a2, a3, b0, b1, b2, b3] = e;
                let (a, b) = (
                    u32::from_le_bytes([a0, a1, a2, a3]),
                    u32::from_le_bytes([b0, b1, b2, b3]),
                );
                if b == !a && best.is_none_or(|(v, _, _)| a > v) {
                    best = Some((a, sector, index));
                }
            }
        }
        best
    }

    fn erased<F: NorFlash>(&self, flash: &mut F, sector: u32, index: u32) -> bool {
        let mut e = [0u8; ENTRY];
        flash
            .read(self.entry_address::<F>(sector, index), &mut e)
            .is_ok()
            && e == [0xff; ENTRY]
    }

    /// Reads the counter, writes the next one and returns it.
    pub fn advance<F: NorFlash>(&self, flash: &mut F) -> Result<u32, Refusal> {
        let (next, sector, from) = match self.highest(flash) {
            Some((v, sector, index)) => (v.saturating_add(1), sector, index.saturating_add(1)),
            None => (1, 0, 0),
        };
        let free = (from..Self::entries::<F>()).find(|i| self.erased(flash, sector, *i));
        let (sector, index) = match free {
            Some(i) => (sector, i),
            None => {
                let other = 1 - sector;
                let from = self.entry_address::<F>(other, 0);
                let to = self.entry_address::<F>(other + 1, 0);
                flash
                    .erase(from, to)
                    .map_err(|_| flash_error(FlashOp::Erase, from))?;
                (other, 0)
            }
        };
        let address = self.entry_address::<F>(sector, index);
        let mut e = [0u8; ENTRY];
        let (a, b) = e.split_at_mut(4);
        a.copy_from_slice(&next.to_le_bytes());
        b.copy_from_slice(&(!next).to_le_bytes());
        flash
            .write(address, &e)
            .map_err(|_| flash_error(FlashOp::Write, address))?;
        match self.highest(flash) {
            Some((v, _, _)) if v == next => Ok(next),
            _ => Err(flash_error(FlashOp::Verify, address)),
        }
    }
}

/// The freshness state of this power-up.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(super) struct Freshness {
    /// The session nonce, once the boot counter was advanced.
    nonce: Option<u32>,
    /// Highest counter accepted.
    highest: u32,
    /// Bit `k`: counter `highest - k` was accepted.
    seen: u64,
}

impl Freshness {
    /// Takes `counter` once: refuses one seen or below the window.
    fn accept(&mut self, counter: u32) -> Result<(), Refusal> {
        let replayed = Refusal::Replayed {
            counter,
            highest: self.highest,
        };
        if counter > self.highest || (self.highest == 0 && self.seen == 0) {
            let shift = counter - self.highest;
            self.seen = if shift >= 64 { 0 } else { self.seen << shift };
            self.seen |= 1;
            self.highest = counter;
            return Ok(());
        }
        let back = self.highest - counter;
        if back >= REPLAY_WINDOW || self.seen & (1u64 << back) != 0 {
            return Err(replayed);
        }
        self.seen |= 1u64 << back;
        Ok(())
    }
}

/// A token bucket of upload attempts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct UploadBudget {
    tokens: u32,
    since: Option<Instant>,
}

impl Default for UploadBudget {
    fn default() -> Self {
        UploadBudget {
            tokens: UPLOAD_BURST,
            since: None,
        }
    }
}

impl UploadBudget {
    /// Takes one attempt at `now`, or says how long to wait.
    pub(super) fn take(&mut self, now: Instant) -> Result<(), Refusal> {
        let refill = UPLOAD_REFILL.as_micros().max(1);
        if let Some(since) = self.since {
            let gained = now.since(since).as_micros() / refill;
            if gained > 0 {
                let gained = u32::try_from(gained).unwrap_or(u32::MAX);
                self.tokens = self.tokens.saturating_add(gained).min(UPLOAD_BURST);
                let step = u64::try_from(refill).unwrap_or(u64::MAX);
                self.since = Some(since.plus(Duration::from_micros(
                    step.saturating_mul(u64::from(gained)),
                )));
            }
        }
        if self.tokens == 0 {
            let waited = self.since.map_or(0, |s| now.since(s).as_micros());
            let ms = refill.saturating_sub(waited).div_ceil(1000);
            return Err(Refusal::TooSoon {
                retry_ms: u32::try_from(ms).unwrap_or(u32::MAX),
            });
        }
        if self.tokens == UPLOAD_BURST {
            self.since = Some(now);
        }
        self.tokens -= 1;
        Ok(())
    }
}

impl<F: NorFlash, B: AsMut<[u8]>, const N: usize, const M: usize, const S: usize>
    Controller<F, B, N, M, S>
{
    /// The session's freshness values; the first call of a power-up advances the boot
    /// counter in flash.
    pub(super) fn open_session(&mut self) -> Result<Reply, Refusal> {
        let nonce = match self.freshness.nonce {
            Some(n) => n,
            None => {
                let counter = self.config.trip_counter.ok_or(Refusal::NoSession)?;
                let n = counter.advance(&mut self.flash)?;
                self.freshness = Freshness {
                    nonce: Some(n),
                    ..Freshness::default()
                };
                n
            }
        };
        Ok(Reply::Session {
            nonce,
            counter: self.freshness.highest,
        })
    }

    /// The inner request of an authenticated one, if its tag and counter are good.
    pub(super) fn unseal(
        &mut self,
        counter: u32,
        tag: &[u8; TAG_LEN],
        bytes: &[u8],
    ) -> Result<Request, Refusal> {
        let key = self.config.key.as_ref().ok_or(Refusal::BadTag)?;
        let nonce = self.freshness.nonce.ok_or(Refusal::NoSession)?;
        let mut m = mac(key).ok_or(Refusal::BadTag)?;
        m.update(REQUEST_CONTEXT);
        m.update(&nonce.to_le_bytes());
        m.update(&counter.to_le_bytes());
        m.update(bytes);
        // Constant time (the `hmac` crate's `verify_slice`, `subtle` underneath).
        m.verify_slice(tag).map_err(|_| Refusal::BadTag)?;
        self.freshness.accept(counter)?;
        decode_inner(bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_window_takes_each_counter_once() {
        let mut f = Freshness::default();
        for c in [1, 3, 2, 70, 10] {
            assert_eq!(f.accept(c), Ok(()), "{c}");
        }
        for c in [1, 2, 3, 70, 6, 0] {
            assert!(matches!(f.accept(c), Err(Refusal::Replayed { .. })), "{c}");
        }
        assert_eq!(f.accept(69), Ok(()));
        assert_eq!(f.accept(200), Ok(()));
        assert!(f.accept(70).is_err());
    }

    #[test]
    fn the_budget_refills() {
        let mut b = UploadBudget::default();
        let t0 = Instant::from_micros(1_000_000);
        for _ in 0..UPLOAD_BURST {
            assert_eq!(b.take(t0), Ok(()));
        }
        assert!(matches!(
            b.take(t0),
            Err(Refusal::TooSoon { retry_ms: 100 })
        ));
        let later = t0.plus(UPLOAD_REFILL);
        assert_eq!(b.take(later), Ok(()));
        assert!(b.take(later).is_err());
    }
}
