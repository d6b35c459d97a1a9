//! Uploads: a program's bytes written page by page into the inactive bank of a slot
//! ([`super::slots`]), the commit that reads them back from flash (CRC, signature),
//! decodes and validates them in place before the header goes down, and the load of
//! a slot's active program into RAM.

use embedded_storage::nor_flash::NorFlash;

use crate::link::checksum::Crc32;
use heapless::Vec;

use crate::behavior::{contradictory, Descriptor, GraspConfig};
use crate::link::delivery::Instant;
use crate::link::wire::{
    BehaviorTag, FlashOp, ProgramFault, ProgramInfo, ProgramKind, Refusal, Reply, Request,
    UploadHeader, MAX_CHUNK, MAX_CONTRADICTIONS, MAX_SACK_BLOCKS, RECEIVE_WINDOW,
};
use crate::Pose;
use core::time::Duration;

use super::sign::{Binding, Signer};
use super::slots::{self, Header, PAGE};
use super::{session, Controller};

pub(super) struct Upload {
    pub(super) header: UploadHeader,
    pub(super) bank_address: u32,
    pub(super) received: u32,
    pub(super) page: [u8; PAGE],
    pub(super) fill: usize,
    /// Payload bytes written (whole pages).
    pub(super) written: u32,
    /// Flash erased from the bank's start up to here.
    pub(super) erased_to: u32,
    /// Bytes that came after a lost chunk, until it arrives.
    pub(super) held: Held,
    /// When the host last sent a part of it.
    pub(super) touched: Instant,
}

/// Bytes of [`Held`].
pub(super) const HELD_BYTES: usize = size_of::<Held>();

/// Bytes of an upload beyond its contiguous part (flash is written in order), up to
/// [`RECEIVE_WINDOW`] ahead, at `offset % RECEIVE_WINDOW`, with a bit each that
/// says whether it is held.
pub(super) struct Held {
    bytes: [u8; RECEIVE_WINDOW],
    have: [u32; RECEIVE_WINDOW / 32],
}

impl Held {
    pub(super) const fn new() -> Self {
        Held {
            bytes: [0; RECEIVE_WINDOW],
            have: [0; RECEIVE_WINDOW / 32],
        }
    }

    fn index(offset: u32) -> usize {
        offset as usize % RECEIVE_WINDOW
    }

    fn has(&self, offset: u32) -> bool {
        let i = Self::index(offset);
        self.have
            .get(i / 32)
            .is_some_and(|w| w & (1 << (i % 32)) != 0)
    }

    fn mark(&mut self, offset: u32, held: bool) {
        let i = Self::index(offset);
        if let Some(w) = self.have.get_mut(i / 32) {
            if held {
                *w |= 1 << (i % 32);
            } else {
                *w &= !(1 << (i % 32));
            }
        }
    }

    /// Keeps `data` at `offset`; `false` (nothing kept) if it reaches
    /// [`RECEIVE_WINDOW`] or more beyond `received`.
    fn hold(&mut self, received: u32, offset: u32, data: &[u8]) -> bool {
        let end = u64::from(offset) + data.len() as u64;
        if end > u64::from(received) + RECEIVE_WINDOW as u64 {
            return false;
        }
        for (o, &b) in (offset..).zip(data) {
            if let Some(dst) = self.bytes.get_mut(Self::index(o)) {
                *dst = b;
            }
            self.mark(o, true);
        }
        true
    }

    /// Forgets `from..to` (now written in order).
    fn forget(&mut self, from: u32, to: u32) {
        for o in from..to {
            self.mark(o, false);
        }
    }

    /// Takes the held bytes from `offset` on, as many as `out` holds; how many.
    fn take(&mut self, offset: u32, out: &mut [u8]) -> usize {
        let mut n = 0;
        for (o, dst) in (offset..).zip(out.iter_mut()) {
            if !self.has(o) {
                break;
            }
            *dst = self.bytes.get(Self::index(o)).copied().unwrap_or(0);
            self.mark(o, false);
            n += 1;
        }
        n
    }

    /// The held ranges beyond `received`, lowest first.
    fn sack(&self, received: u32) -> Vec<[u32; 2], MAX_SACK_BLOCKS> {
        let mut blocks: Vec<[u32; 2], MAX_SACK_BLOCKS> = Vec::new();
        let mut start = None;
        let end = received.saturating_add(RECEIVE_WINDOW as u32);
        for o in received..=end {
            match (start, o < end && self.has(o)) {
                (None, true) => start = Some(o),
                (Some(s), false) => {
                    if blocks.push([s, o]).is_err() {
                        break;
                    }
                    start = None;
                }
                _ => {}
            }
        }
        blocks
    }
}

/// Whether `request` is a chunk, plain or authenticated.
pub(super) fn is_chunk(request: &Request) -> bool {
    session::plain_or_sealed(request, plain_chunk)
}

/// Whether the inner request's bytes of an authenticated one are a chunk.
pub(super) fn sealed_chunk(inner: &[u8]) -> bool {
    session::decode_inner(inner).is_ok_and(|r| plain_chunk(&r))
}

fn plain_chunk(request: &Request) -> bool {
    matches!(request, Request::Chunk { .. })
}

/// An upload the host has not continued for this long is dropped (the active
/// program stays), so that an abandoned one never locks the device.
pub const UPLOAD_IDLE: Duration = Duration::from_secs(10);

impl<F: NorFlash, B: AsMut<[u8]>, const N: usize, const M: usize, const S: usize>
    Controller<F, B, N, M, S>
{
    /// Drops an upload abandoned for longer than [`UPLOAD_IDLE`].
    pub(super) fn drop_abandoned_upload(&mut self, now: Instant) {
        if self
            .upload
            .as_ref()
            .is_some_and(|u| now.since(u.touched) > UPLOAD_IDLE)
        {
            self.upload = None;
        }
    }

    /// A chunk that came again still continues its upload (it is not dropped as
    /// abandoned): a window of chunks is in flight and the reply cache answers a
    /// retransmission of the last request only, so a chunk whose reply was lost comes
    /// again as a cached duplicate, or (keyed) is refused as a replay while the host
    /// sends it again as a new request.
    pub(super) fn touch_upload(&mut self, now: Instant) {
        if let Some(upload) = self.upload.as_mut() {
            upload.touched = now;
        }
    }

    pub(super) fn begin(&mut self, now: Instant, header: UploadHeader) -> Result<(), Refusal> {
        self.check_slot(header.slot)?;
        if self.moving() {
            return Err(Refusal::Busy { state: self.state });
        }
        let max = self.max_program_bytes();
        if header.len > max {
            return Err(Refusal::TooLarge {
                len: header.len,
                max,
            });
        }
        let capacity = u32::try_from(N).unwrap_or(u32::MAX);
        if header.samples > capacity {
            return Err(Refusal::TooManySamples {
                samples: header.samples,
                capacity,
            });
        }
        let small = |v: usize| u16::try_from(v).unwrap_or(u16::MAX);
        if usize::from(header.frames) > M {
            return Err(Refusal::TooManyFrames {
                frames: header.frames,
                capacity: small(M),
            });
        }
        if usize::from(header.segments) > S {
            return Err(Refusal::TooManySegments {
                segments: header.segments,
                capacity: small(S),
            });
        }
        if self.config.key.is_some() && header.tag.is_none() {
            return Err(Refusal::SignatureRequired);
        }
        let layout = self.config.layout;
        let current = slots::active(&mut self.flash, &layout, header.slot);
        if let Some((_, h)) = &current {
            if self.config.key.is_some() && !header.rollback && header.version <= h.info.version {
                return Err(Refusal::Rollback {
                    version: header.version,
                    current: h.info.version,
                });
            }
        }
        if let Some(tag) = &header.behavior {
            if let Some(slot) = self.slot_named(&tag.name, header.slot) {
                return Err(Refusal::NameTaken { slot });
            }
        }
        let bank = match current {
            Some((active, _)) => 1 - active,
            None => 0,
        };
        // The last check: every attempt that gets here may erase a sector.
        self.budget.take(now)?;
        let bank_address = layout.bank_address(header.slot, bank);
        self.upload = None;
        let mut upload = Upload {
            header,
            bank_address,
            received: 0,
            page: [0xff; PAGE],
            fill: 0,
            written: 0,
            erased_to: bank_address,
            held: Held::new(),
            touched: now,
        };
        // The header's sector goes first: from here on this bank is invalid.
        self.erase_to(&mut upload, bank_address.saturating_add(PAGE as u32))?;
        self.upload = Some(upload);
        Ok(())
    }

    fn erase_to(&mut self, upload: &mut Upload, end: u32) -> Result<(), Refusal> {
        let sector = u32::try_from(F::ERASE_SIZE).unwrap_or(u32::MAX);
        while upload.erased_to < end {
            let from = upload.erased_to;
            let to = from.saturating_add(sector);
            self.flash
                .erase(from, to)
                .map_err(|_| slots::flash_error(FlashOp::Erase, from))?;
            upload.erased_to = to;
        }
        Ok(())
    }

    fn flush_page(&mut self, upload: &mut Upload) -> Result<(), Refusal> {
        let address = upload
            .bank_address
            .saturating_add(PAGE as u32)
            .saturating_add(upload.written);
        self.erase_to(upload, address.saturating_add(PAGE as u32))?;
        self.flash
            .write(address, &upload.page)
            .map_err(|_| slots::flash_error(FlashOp::Write, address))?;
        upload.written = upload.written.saturating_add(PAGE as u32);
        upload.page = [0xff; PAGE];
        upload.fill = 0;
        Ok(())
    }

    /// Stores a chunk: at the contiguous end it is written (with the held chunks it
    /// joins), beyond it held, before it (a duplicate) ignored; the reply says what
    /// the upload holds (a selective acknowledgement), so chunks may come in any
    /// order within the window and again.
    pub(super) fn chunk(
        &mut self,
        now: Instant,
        offset: u32,
        data: &[u8],
    ) -> Result<Reply, Refusal> {
        let mut upload = self.upload.take().ok_or(Refusal::NoUpload)?;
        upload.touched = now;
        let result = self.chunk_into(&mut upload, offset, data);
        let reply = Reply::Stored {
            next: upload.received,
            held: upload.held.sack(upload.received),
        };
        // A refused chunk (overlapping, past the end) keeps the upload open: the
        // host may go on from the right offset. A flash failure ends it.
        if !matches!(result, Err(Refusal::Flash { .. })) {
            self.upload = Some(upload);
        }
        result.map(|()| reply)
    }

    fn chunk_into(&mut self, upload: &mut Upload, offset: u32, data: &[u8]) -> Result<(), Refusal> {
        let len = u32::try_from(data.len()).unwrap_or(u32::MAX);
        let end = offset.saturating_add(len);
        if end > upload.header.len {
            return Err(Refusal::PastEnd {
                len: upload.header.len,
            });
        }
        if offset > upload.received {
            return if upload.held.hold(upload.received, offset, data) {
                Ok(())
            } else {
                Err(Refusal::WrongOffset {
                    expected: upload.received,
                    got: offset,
                })
            };
        }
        // At the end, or bytes sent again (a duplicate, or cut otherwise): what is
        // new goes on from the end.
        let skip = usize::try_from(upload.received - offset).unwrap_or(usize::MAX);
        match data.get(skip..) {
            Some(new) if !new.is_empty() => self.write_chunk(upload, new),
            _ => Ok(()),
        }
    }

    /// Writes `data` at the contiguous end of the upload, then the held chunks it
    /// joins.
    fn write_chunk(&mut self, upload: &mut Upload, data: &[u8]) -> Result<(), Refusal> {
        let from = upload.received;
        self.write_contiguous(upload, data)?;
        upload.held.forget(from, upload.received);
        let mut next = [0u8; MAX_CHUNK];
        loop {
            let n = upload.held.take(upload.received, &mut next);
            if n == 0 {
                return Ok(());
            }
            self.write_contiguous(upload, next.get(..n).unwrap_or_default())?;
        }
    }

    fn write_contiguous(&mut self, upload: &mut Upload, data: &[u8]) -> Result<(), Refusal> {
        let len = u32::try_from(data.len()).unwrap_or(u32::MAX);
        let mut rest = data;
        while !rest.is_empty() {
            let room = PAGE.saturating_sub(upload.fill);
            let n = room.min(rest.len());
            let (now, later) = rest.split_at(n);
            if let Some(dst) = upload.page.get_mut(upload.fill..upload.fill + n) {
                dst.copy_from_slice(now);
            }
            upload.fill += n;
            rest = later;
            if upload.fill == PAGE {
                self.flush_page(upload)?;
            }
        }
        upload.received = upload.received.saturating_add(len);
        Ok(())
    }

    pub(super) fn commit(&mut self) -> Result<Reply, Refusal> {
        let mut upload = self.upload.take().ok_or(Refusal::NoUpload)?;
        let h = upload.header.clone();
        if upload.received != h.len {
            let received = upload.received;
            self.upload = Some(upload);
            return Err(Refusal::Incomplete {
                received,
                len: h.len,
            });
        }
        if upload.fill > 0 {
            self.flush_page(&mut upload)?;
        }
        // Read back what flash holds: CRC, signature, and the bytes to decode.
        let payload = upload.bank_address.saturating_add(PAGE as u32);
        let mut signer = match &self.config.key {
            Some(key) => Some(Signer::new(key, &Binding::of(&h)).ok_or(Refusal::BadSignature)?),
            None => None,
        };
        let len = h.len as usize;
        self.read_back(payload, len, h.crc, signer.as_mut())?;
        if let Some(s) = signer {
            let ok = h.tag.is_some_and(|tag| s.verify(&tag));
            if !ok {
                return Err(Refusal::BadSignature);
            }
        }
        // Decode into RAM (what was loaded is replaced: nothing is running).
        self.loaded = None;
        self.adaptation = None;
        self.decode(len, &h)?;
        let sequence = slots::active(&mut self.flash, &self.config.layout, h.slot)
            .map_or(1, |(_, a)| a.info.sequence.wrapping_add(1));
        let start = self
            .program
            .frames()
            .first()
            .map_or(Pose::IDENTITY, |f| f.pose);
        let header = Header {
            info: ProgramInfo {
                kind: h.kind,
                sequence,
                len: h.len,
                crc: h.crc,
                samples: h.samples,
                frames: h.frames,
                segments: h.segments,
                duration: self.program.duration(),
                has_gripper: self.program.has_gripper(),
                start,
                signed: h.tag.is_some() && self.config.key.is_some(),
                behavior: h.behavior.clone(),
                version: h.version,
            },
            tag: if self.config.key.is_some() {
                h.tag
            } else {
                None
            },
            rollback: h.rollback,
        };
        slots::write_header(&mut self.flash, upload.bank_address, &header)?;
        self.loaded = Some((h.slot, sequence));
        let contradicts = match &h.behavior {
            Some(tag) => self.contradictions(h.slot, tag),
            None => Vec::new(),
        };
        Ok(Reply::Committed {
            slot: h.slot,
            sequence,
            len: h.len,
            contradicts,
        })
    }

    /// The slot other than `except` whose behavior is called `name`.
    fn slot_named(&mut self, name: &str, except: u8) -> Option<u8> {
        let layout = self.config.layout;
        (0..layout.slots).filter(|s| *s != except).find(|s| {
            slots::active(&mut self.flash, &layout, *s)
                .and_then(|(_, h)| h.info.behavior)
                .is_some_and(|b| b.name == name)
        })
    }

    /// The other slots whose behaviors are contradictory with the one of `slot` (in
    /// RAM, just committed). Their programs are loaded one after the other to build
    /// their descriptors; a slot that does not load is left out (starting it is
    /// refused with the reason).
    fn contradictions(&mut self, slot: u8, tag: &BehaviorTag) -> Vec<u8, MAX_CONTRADICTIONS> {
        let mut found = Vec::new();
        let grasp = GraspConfig::default();
        let Ok(new) = Descriptor::<M, S>::of(tag.name.clone(), &self.program, &grasp) else {
            return found;
        };
        for other in (0..self.config.layout.slots).filter(|s| *s != slot) {
            let Ok(ProgramInfo {
                behavior: Some(b), ..
            }) = self.load(other)
            else {
                continue;
            };
            let same = Descriptor::<M, S>::of(b.name, &self.program, &grasp)
                .is_ok_and(|d| contradictory(&new, &d));
            if same && found.push(other).is_err() {
                break;
            }
        }
        found
    }

    /// Decodes and validates `len` bytes of the load buffer into the RAM program.
    fn decode(&mut self, len: usize, h: &UploadHeader) -> Result<(), Refusal> {
        let bytes = self
            .buffer
            .as_mut()
            .get(..len)
            .ok_or(Refusal::TooLarge { len: h.len, max: 0 })?;
        // In place: a decoded-by-value program would need its whole size on the stack.
        let bad = |fault| Refusal::BadProgram { fault };
        if self.program.decode_compact(bytes) != Ok(bytes.len()) {
            self.program.clear();
            return Err(bad(ProgramFault::Decode));
        }
        if let Err(e) = self.program.validate() {
            let at = match e {
                crate::Error::CorruptProgram { at } => u32::try_from(at).unwrap_or(u32::MAX),
                _ => 0,
            };
            self.program.clear();
            return Err(bad(ProgramFault::Invalid { at }));
        }
        let p = &self.program;
        let counts = (p.samples().len(), p.frames().len(), p.segments().len());
        if counts
            != (
                h.samples as usize,
                usize::from(h.frames),
                usize::from(h.segments),
            )
        {
            self.program.clear();
            return Err(bad(ProgramFault::HeaderMismatch));
        }
        if h.kind == ProgramKind::Trajectory && p.frames().len() != 1 {
            self.program.clear();
            return Err(bad(ProgramFault::NotATrajectory));
        }
        Ok(())
    }

    /// Reads `len` bytes of a program from flash at `payload` into the load buffer,
    /// page by page, feeding the CRC (and the signature check, if any); refuses a CRC
    /// other than `expected`.
    fn read_back(
        &mut self,
        payload: u32,
        len: usize,
        expected: u32,
        mut signer: Option<&mut Signer>,
    ) -> Result<(), Refusal> {
        let mut page = [0u8; PAGE];
        let mut crc = Crc32::new();
        let mut done = 0usize;
        while done < len {
            let address = payload.saturating_add(done as u32);
            self.flash
                .read(address, &mut page)
                .map_err(|_| slots::flash_error(FlashOp::Read, address))?;
            let n = PAGE.min(len - done);
            let bytes = page.get(..n).unwrap_or_default();
            crc.update(bytes);
            if let Some(s) = signer.as_deref_mut() {
                s.update(bytes);
            }
            if let Some(dst) = self.buffer.as_mut().get_mut(done..done + n) {
                dst.copy_from_slice(bytes);
            }
            done += n;
        }
        let computed = crc.finish();
        if computed != expected {
            return Err(Refusal::CrcMismatch { expected, computed });
        }
        Ok(())
    }

    /// Loads the active program of `slot` into RAM (if it is not there already).
    pub(super) fn load(&mut self, slot: u8) -> Result<ProgramInfo, Refusal> {
        self.check_slot(slot)?;
        let layout = self.config.layout;
        let (bank, header) =
            slots::active(&mut self.flash, &layout, slot).ok_or(Refusal::EmptySlot { slot })?;
        let info = header.info;
        if self.loaded == Some((slot, info.sequence)) {
            return Ok(info);
        }
        self.loaded = None;
        self.adaptation = None;
        let max = self.max_program_bytes();
        if info.len > max {
            return Err(Refusal::TooLarge { len: info.len, max });
        }
        let payload = layout.bank_address(slot, bank).saturating_add(PAGE as u32);
        let len = info.len as usize;
        let stored = header.tag;
        let h = UploadHeader {
            slot,
            kind: info.kind,
            len: info.len,
            crc: info.crc,
            samples: info.samples,
            frames: info.frames,
            segments: info.segments,
            tag: stored,
            behavior: info.behavior.clone(),
            version: info.version,
            rollback: header.rollback,
        };
        // A keyed device loads only what its key signed, checked again on the bytes
        // in flash now (the tag kept in the header binds slot and version).
        let mut signer = match &self.config.key {
            Some(key) => {
                let tag = stored.ok_or(Refusal::SignatureRequired)?;
                Some((
                    Signer::new(key, &Binding::of(&h)).ok_or(Refusal::BadSignature)?,
                    tag,
                ))
            }
            None => None,
        };
        self.read_back(payload, len, info.crc, signer.as_mut().map(|(s, _)| s))?;
        if let Some((s, tag)) = signer {
            if !s.verify(&tag) {
                return Err(Refusal::BadSignature);
            }
        }
        self.decode(len, &h)?;
        self.loaded = Some((slot, info.sequence));
        Ok(info)
    }
}
