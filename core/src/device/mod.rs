//! The device controller: a sans-IO, clock-free state machine that takes request
//! datagrams and `now`, and gives reply datagrams, events and setpoints
//! (smoltcp's `poll(now, ...)` shape). It keeps programs in flash slots with atomic
//! commits ([`slots`]), checks signatures ([`sign`]), adapts the active program to
//! the scene with the core's [`adapt`], streams it at the control rate with
//! [`Adaptation::setpoint_at`] and enforces device-side limits ([`limits`]).
//! [`SerialDevice`] and [`CanDevice`] put it on a byte stream or a CAN bus.
//!
//! RAM (x86-64 host; thumbv7em is equal or smaller), asserted below:
//! `size_of::<Controller<F, B, N, M, S>>() <= size_of::<F>() + size_of::<B>() +
//! size_of::<Program<N, M, S>>() + size_of::<Adaptation<M, S>>() + 15 * 88 +
//! CONTROLLER_OVERHEAD`: the program, its adaptation, the scene (15 objects of at most
//! 88 bytes), the upload page, the limits, the run state and the tick monitor, the
//! reply cache. [`SerialDevice`] adds [`SERIAL_PORT_BYTES`], [`CanDevice`]
//! [`CAN_PORT_BYTES`]. For the simulator's `<4096, 8, 64>`: controller 190,592 bytes
//! (program 182,136, adaptation 4,656, scene 1,200, the rest 2,600), on a serial link
//! 195,752, on CAN 196,848.
//! The caller also provides the load buffer `B` (at least the largest program
//! encoding: the program is read back from flash into it to be decoded), and the
//! stack must hold one [`Program`] while one is decoded (postcard returns it by value).

pub mod limits;
pub mod port;
pub mod sign;
pub mod slots;

use core::time::Duration;

use embedded_storage::nor_flash::NorFlash;
use heapless::Vec;

use crate::link::checksum::Crc32;
use crate::link::delivery::{Instant, ReplyCache, MAX_REPLY};
use crate::link::wire::{
    encode_datagram, AdaptFault, DeviceInfo, Event, FlashOp, FromDevice, Limits, ProgramFault,
    ProgramInfo, ProgramKind, Refusal, Reply, Request, RunState, SceneUpdate, Status, StopReason,
    Telemetry, ToDevice, UploadHeader, MAX_CHUNK, MAX_OBJECTS, PROTOCOL_VERSION,
};
use crate::method::adapt::{adapt, Adaptation};
use crate::method::program::SceneObject;
use crate::method::reproduce::{grid_time, Cursor, Setpoint};
use crate::{AdaptConfig, Pose, Program};

pub use limits::TickMonitor;
pub use port::{CanDevice, SerialDevice, CAN_PORT_BYTES, SERIAL_PORT_BYTES};
pub use sign::{program_tag, Key, Signer};
pub use slots::{Header, LayoutError, SlotLayout, PAGE};

/// Settings of a device.
#[derive(Clone, Debug, PartialEq)]
pub struct DeviceConfig {
    /// Control rate, Hz (1000 by default).
    pub control_rate_hz: u32,
    /// Where the slots are in flash.
    pub layout: SlotLayout,
    /// Limits at power-up.
    pub limits: Limits,
    /// Pre-shared key: when set, only programs signed with it are accepted.
    pub key: Option<Key>,
}

/// Why a device could not be set up.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum ConfigError {
    /// The slot layout does not fit the flash.
    Layout(LayoutError),
    /// The control rate is 0 or above 1 MHz.
    BadRate,
    /// The key is shorter than 16 or longer than 64 bytes.
    BadKey,
    /// The limits are not valid.
    BadLimits,
}

/// What one control tick produced.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TickOutput {
    /// The setpoint for the arm (`None`: hold the last one).
    pub setpoint: Option<Setpoint>,
    /// Events for the host.
    pub events: Vec<Event, 2>,
}

struct Upload {
    header: UploadHeader,
    bank_address: u32,
    received: u32,
    page: [u8; PAGE],
    fill: usize,
    /// Payload bytes written (whole pages).
    written: u32,
    /// Flash erased from the bank's start up to here.
    erased_to: u32,
}

struct Scene {
    tool: Pose,
    objects: Vec<SceneObject, MAX_OBJECTS>,
}

struct Run {
    slot: u8,
    kind: ProgramKind,
    config: AdaptConfig,
    tick: u32,
    ticks: u32,
    origin: Instant,
    paused_at: Option<Instant>,
    cursor: Cursor,
    every: u16,
    t0: f32,
    duration: f32,
    t_end: f32,
    monitor: TickMonitor,
}

/// The controller. `F` is the flash, `B` the load buffer, `N`, `M`, `S` the
/// program's capacities. See the module documentation.
pub struct Controller<F: NorFlash, B: AsMut<[u8]>, const N: usize, const M: usize, const S: usize> {
    flash: F,
    buffer: B,
    config: DeviceConfig,
    limits: Limits,
    program: Program<N, M, S>,
    /// Slot and sequence number of the program in RAM.
    loaded: Option<(u8, u32)>,
    adaptation: Option<Adaptation<M, S>>,
    scene: Option<Scene>,
    upload: Option<Upload>,
    run: Option<Run>,
    state: RunState,
    reason: Option<StopReason>,
    last: Option<Setpoint>,
    hello: bool,
    cache: ReplyCache,
    telemetry_dropped: u32,
}

/// Upper bound of the controller's fixed bytes beyond flash, buffer, program,
/// adaptation and scene (upload page, run state, tick monitor, reply cache, limits).
pub const CONTROLLER_OVERHEAD: usize = 3072;
/// Bytes of one scene object in RAM.
pub const BYTES_PER_SCENE_OBJECT: usize = core::mem::size_of::<SceneObject>();

/// A flash of no size, for the size assertions.
#[doc(hidden)]
pub struct NoFlash;

impl embedded_storage::nor_flash::ErrorType for NoFlash {
    type Error = embedded_storage::nor_flash::NorFlashErrorKind;
}
impl embedded_storage::nor_flash::ReadNorFlash for NoFlash {
    const READ_SIZE: usize = 1;
    fn read(&mut self, _: u32, _: &mut [u8]) -> Result<(), Self::Error> {
        Err(embedded_storage::nor_flash::NorFlashErrorKind::OutOfBounds)
    }
    fn capacity(&self) -> usize {
        0
    }
}
impl NorFlash for NoFlash {
    const WRITE_SIZE: usize = 1;
    const ERASE_SIZE: usize = 1;
    fn erase(&mut self, _: u32, _: u32) -> Result<(), Self::Error> {
        Err(embedded_storage::nor_flash::NorFlashErrorKind::OutOfBounds)
    }
    fn write(&mut self, _: u32, _: &[u8]) -> Result<(), Self::Error> {
        Err(embedded_storage::nor_flash::NorFlashErrorKind::OutOfBounds)
    }
}

const _: () = assert!(BYTES_PER_SCENE_OBJECT <= 88);
const _: () = assert!(
    core::mem::size_of::<Controller<NoFlash, &'static mut [u8], 4096, 8, 64>>()
        <= core::mem::size_of::<&'static mut [u8]>()
            + core::mem::size_of::<Program<4096, 8, 64>>()
            + core::mem::size_of::<Adaptation<8, 64>>()
            + MAX_OBJECTS * BYTES_PER_SCENE_OBJECT
            + CONTROLLER_OVERHEAD
);

fn refuse(r: Refusal) -> Reply {
    Reply::Nak(r)
}

impl<F: NorFlash, B: AsMut<[u8]>, const N: usize, const M: usize, const S: usize>
    Controller<F, B, N, M, S>
{
    /// A controller on `flash` with the load buffer `buffer`. Nothing is read yet:
    /// programs are loaded when they are started.
    pub fn new(flash: F, buffer: B, config: DeviceConfig) -> Result<Self, ConfigError> {
        config.layout.check(&flash).map_err(ConfigError::Layout)?;
        if config.control_rate_hz == 0 || config.control_rate_hz > 1_000_000 {
            return Err(ConfigError::BadRate);
        }
        if let Some(key) = &config.key {
            if key.len() < sign::MIN_KEY {
                return Err(ConfigError::BadKey);
            }
        }
        if !config.limits.is_valid() {
            return Err(ConfigError::BadLimits);
        }
        Ok(Controller {
            flash,
            buffer,
            limits: config.limits,
            config,
            program: Program::new(),
            loaded: None,
            adaptation: None,
            scene: None,
            upload: None,
            run: None,
            state: RunState::Idle,
            reason: None,
            last: None,
            hello: false,
            cache: ReplyCache::new(),
            telemetry_dropped: 0,
        })
    }

    /// The flash (e.g. to inspect it in tests).
    pub fn flash(&mut self) -> &mut F {
        &mut self.flash
    }

    /// Gives the flash back.
    pub fn into_flash(self) -> F {
        self.flash
    }

    /// The program in RAM and its slot and sequence number, if one is loaded.
    pub fn loaded(&self) -> Option<(u8, u32, &Program<N, M, S>)> {
        self.loaded.map(|(slot, seq)| (slot, seq, &self.program))
    }

    /// Capacities and settings.
    pub fn info(&mut self) -> DeviceInfo {
        let small = |v: usize| u16::try_from(v).unwrap_or(u16::MAX);
        DeviceInfo {
            max_chunk: small(MAX_CHUNK),
            slots: self.config.layout.slots,
            max_samples: u32::try_from(N).unwrap_or(u32::MAX),
            max_frames: small(M),
            max_segments: small(S),
            max_program_bytes: self.max_program_bytes(),
            control_rate_hz: self.config.control_rate_hz,
            keyed: self.config.key.is_some(),
        }
    }

    fn max_program_bytes(&mut self) -> u32 {
        let buffer = u32::try_from(self.buffer.as_mut().len()).unwrap_or(u32::MAX);
        buffer.min(self.config.layout.capacity())
    }

    /// The status.
    pub fn status(&self) -> Status {
        Status {
            state: self.state,
            slot: self.run.as_ref().map(|r| r.slot),
            segment: self.last.map_or(0, |s| s.segment),
            t: self.last.map_or(0.0, |s| s.t),
            tick: self.run.as_ref().map_or(0, |r| r.tick),
            reason: self.reason,
            telemetry_dropped: self.telemetry_dropped,
            uploading: self.upload.is_some(),
        }
    }

    /// What `slot` holds (from its header).
    pub fn slot_info(&mut self, slot: u8) -> Result<Option<ProgramInfo>, Refusal> {
        self.check_slot(slot)?;
        Ok(slots::active(&mut self.flash, &self.config.layout, slot).map(|(_, h)| h.info))
    }

    fn check_slot(&self, slot: u8) -> Result<(), Refusal> {
        let slots = self.config.layout.slots;
        if slot >= slots {
            return Err(Refusal::BadSlot { slot, slots });
        }
        Ok(())
    }

    /// Counts a telemetry event the transport could not queue.
    pub fn count_dropped_telemetry(&mut self) {
        self.telemetry_dropped = self.telemetry_dropped.saturating_add(1);
    }

    /// Handles one request datagram; writes the reply datagram into `reply` and
    /// returns its length (`None`: the datagram was damaged and is ignored; the host
    /// sends it again). A repeated request (same number and CRC as the last one) gets
    /// the same reply without being executed again.
    pub fn on_datagram(
        &mut self,
        now: Instant,
        datagram: &[u8],
        reply: &mut [u8; MAX_REPLY],
    ) -> Option<usize> {
        let body = crate::link::wire::check_datagram(datagram).ok()?;
        let (seq, request) = match crate::link::wire::decode_datagram::<ToDevice>(datagram) {
            Ok(m) => (m.seq, Some(m.request)),
            // The CRC is right but the request does not decode: refuse it clearly if
            // its sequence number can be read.
            Err(_) => (postcard::take_from_bytes::<u16>(body).ok()?.0, None),
        };
        let identity = ReplyCache::identity(seq, datagram)?;
        if let Some(cached) = self.cache.lookup(identity) {
            let n = cached.len();
            reply.get_mut(..n)?.copy_from_slice(cached);
            return Some(n);
        }
        let answer = match request {
            Some(r) => self.handle(now, r),
            None => refuse(Refusal::Undecodable),
        };
        let n = encode_datagram(&FromDevice::Reply { seq, reply: answer }, reply).ok()?;
        self.cache.store(identity, reply.get(..n)?);
        Some(n)
    }

    /// Executes one request.
    pub fn handle(&mut self, now: Instant, request: Request) -> Reply {
        if let Request::Hello { version } = request {
            if version != PROTOCOL_VERSION {
                self.hello = false;
                return refuse(Refusal::VersionMismatch {
                    device: PROTOCOL_VERSION,
                    host: version,
                });
            }
            self.hello = true;
            return Reply::Hello {
                version: PROTOCOL_VERSION,
                info: self.info(),
            };
        }
        if !self.hello {
            return refuse(Refusal::HelloFirst);
        }
        let result = match request {
            Request::Hello { .. } => Ok(Reply::Ack),
            Request::Status => Ok(Reply::Status(self.status())),
            Request::SlotInfo { slot } => self.slot_info(slot).map(Reply::SlotInfo),
            Request::BeginUpload(header) => self.begin(header).map(|()| Reply::Ack),
            Request::Chunk { offset, data } => self.chunk(offset, &data).map(|()| Reply::Ack),
            Request::Commit => self.commit(),
            Request::AbortUpload => {
                self.upload = None;
                Ok(Reply::Ack)
            }
            Request::Scene(scene) => self.scene(now, scene).map(|()| Reply::Ack),
            Request::Start {
                slot,
                telemetry_every,
                config,
            } => self
                .start(now, slot, telemetry_every, config)
                .map(|()| Reply::Ack),
            Request::Pause => self.pause(now).map(|()| Reply::Ack),
            Request::Resume => self.resume(now).map(|()| Reply::Ack),
            Request::Stop => self.stop().map(|()| Reply::Ack),
            Request::SetLimits(limits) => {
                if limits.is_valid() {
                    self.limits = limits;
                    Ok(Reply::Ack)
                } else {
                    Err(Refusal::BadLimits)
                }
            }
            Request::GetLimits => Ok(Reply::Limits(self.limits)),
        };
        result.unwrap_or_else(refuse)
    }

    fn moving(&self) -> bool {
        matches!(self.state, RunState::Running | RunState::Paused)
    }

    // ---- uploads -------------------------------------------------------------

    fn begin(&mut self, header: UploadHeader) -> Result<(), Refusal> {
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
        let bank = match slots::active(&mut self.flash, &layout, header.slot) {
            Some((active, _)) => 1 - active,
            None => 0,
        };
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

    fn chunk(&mut self, offset: u32, data: &[u8]) -> Result<(), Refusal> {
        let mut upload = self.upload.take().ok_or(Refusal::NoUpload)?;
        let result = self.chunk_into(&mut upload, offset, data);
        // A refused chunk (wrong offset, past the end) keeps the upload open: the
        // host may go on from the right offset. A flash failure ends it.
        if !matches!(result, Err(Refusal::Flash { .. })) {
            self.upload = Some(upload);
        }
        result
    }

    fn chunk_into(&mut self, upload: &mut Upload, offset: u32, data: &[u8]) -> Result<(), Refusal> {
        if offset != upload.received {
            return Err(Refusal::WrongOffset {
                expected: upload.received,
                got: offset,
            });
        }
        let len = u32::try_from(data.len()).unwrap_or(u32::MAX);
        if upload.received.saturating_add(len) > upload.header.len {
            return Err(Refusal::PastEnd {
                len: upload.header.len,
            });
        }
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

    fn commit(&mut self) -> Result<Reply, Refusal> {
        let mut upload = self.upload.take().ok_or(Refusal::NoUpload)?;
        let h = upload.header;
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
            Some(key) => Some(Signer::new(key, h.kind, h.len).ok_or(Refusal::BadSignature)?),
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
            },
        };
        slots::write_header(&mut self.flash, upload.bank_address, &header)?;
        self.loaded = Some((h.slot, sequence));
        Ok(Reply::Committed {
            slot: h.slot,
            sequence,
            len: h.len,
        })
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
        if self.program.decode_in_place(bytes) != Ok(bytes.len()) {
            self.program.clear();
            return Err(bad(ProgramFault::Decode));
        }
        if let Err(e) = self.program.validate() {
            let at = match e {
                crate::Error::CorruptProgram { at } => u32::try_from(at).unwrap_or(u32::MAX),
                _ => 0,
            };
            self.program = Program::new();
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
            self.program = Program::new();
            return Err(bad(ProgramFault::HeaderMismatch));
        }
        if h.kind == ProgramKind::Trajectory && p.frames().len() != 1 {
            self.program = Program::new();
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
    fn load(&mut self, slot: u8) -> Result<ProgramInfo, Refusal> {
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
        self.read_back(payload, len, info.crc, None)?;
        let h = UploadHeader {
            slot,
            kind: info.kind,
            len: info.len,
            crc: info.crc,
            samples: info.samples,
            frames: info.frames,
            segments: info.segments,
            tag: None,
        };
        self.decode(len, &h)?;
        self.loaded = Some((slot, info.sequence));
        Ok(info)
    }

    // ---- motion --------------------------------------------------------------

    fn adapt_now(
        &self,
        config: &AdaptConfig,
        kind: ProgramKind,
    ) -> Result<Adaptation<M, S>, Refusal> {
        let p = &self.program;
        let result = match kind {
            ProgramKind::Trajectory => {
                let start = p.frames().first().map_or(Pose::IDENTITY, |f| f.pose);
                adapt(p, &start, &[], config)
            }
            ProgramKind::Program => {
                let scene = self.scene.as_ref().ok_or(Refusal::NoScene)?;
                adapt(p, &scene.tool, &scene.objects, config)
            }
        };
        result
            .map(|a| a.into_adaptation())
            .map_err(|e| Refusal::Adapt {
                fault: AdaptFault::from_error(e),
            })
    }

    fn check_limits(&self, adaptation: &Adaptation<M, S>, from_t: f32) -> Result<(), Refusal> {
        match limits::check_trajectory(&self.program, adaptation, &self.limits, from_t) {
            Ok(Ok(())) => Ok(()),
            Ok(Err(violation)) => Err(Refusal::Limit { violation }),
            Err(e) => Err(Refusal::Adapt {
                fault: AdaptFault::from_error(e),
            }),
        }
    }

    fn start(
        &mut self,
        now: Instant,
        slot: u8,
        every: u16,
        config: AdaptConfig,
    ) -> Result<(), Refusal> {
        if self.moving() {
            return Err(Refusal::Busy { state: self.state });
        }
        if self.upload.is_some() {
            return Err(Refusal::Busy { state: self.state });
        }
        let info = self.load(slot)?;
        let refused = |this: &mut Self, r: Refusal| {
            this.state = RunState::Stopped;
            this.reason = Some(match r {
                Refusal::Limit { violation } => StopReason::Limit(violation),
                Refusal::Adapt { fault } => StopReason::Adapt(fault),
                _ => StopReason::Fault,
            });
            r
        };
        let adaptation = match self.adapt_now(&config, info.kind) {
            Ok(a) => a,
            Err(r @ Refusal::NoScene) => return Err(r),
            Err(r) => return Err(refused(self, r)),
        };
        if let Err(r) = self.check_limits(&adaptation, f32::NEG_INFINITY) {
            return Err(refused(self, r));
        }
        let rate = self.config.control_rate_hz as f32;
        let p = &self.program;
        let ticks = adaptation
            .resample_len(p, rate)
            .map_err(|_| Refusal::Adapt {
                fault: AdaptFault::Other,
            })?;
        let n = p.samples().len();
        let period = if n > 1 {
            p.duration() / (n - 1) as f32
        } else {
            0.0
        };
        let t0 = p.samples().first().map_or(0.0, |s| s.sample.t);
        let t_end = p.samples().last().map_or(t0, |s| s.sample.t);
        self.run = Some(Run {
            slot,
            kind: info.kind,
            config,
            tick: 0,
            ticks: u32::try_from(ticks).unwrap_or(u32::MAX),
            origin: now,
            paused_at: None,
            cursor: Cursor::default(),
            every,
            t0,
            duration: p.duration(),
            t_end,
            monitor: TickMonitor::new(1.0 / rate, TickMonitor::window_for(period, rate)),
        });
        self.adaptation = Some(adaptation);
        self.state = RunState::Running;
        self.reason = None;
        self.last = None;
        Ok(())
    }

    fn scene(&mut self, now: Instant, update: SceneUpdate) -> Result<(), Refusal> {
        let _ = now;
        let mut objects: Vec<SceneObject, MAX_OBJECTS> = Vec::new();
        for o in update.objects.iter() {
            let object = SceneObject {
                name: o.name.clone(),
                kind: o.kind.clone(),
                pose: o.pose,
                radius: 0.0,
                d_max: None,
                d_blend: None,
            };
            // Same capacity on both sides: cannot fail.
            let _ = objects.push(object);
        }
        self.scene = Some(Scene {
            tool: update.tool,
            objects,
        });
        // While moving, re-adapt from the current segment on, recomputing only what
        // depends on frames that moved, and check the rest of the motion before it
        // takes effect (on a copy, so a refusal leaves the running one as it was).
        let Some(run) = self.run.as_ref() else {
            return Ok(());
        };
        if !self.moving() || run.kind == ProgramKind::Trajectory {
            return Ok(());
        }
        let config = run.config;
        let from_t = self.last.map_or(f32::NEG_INFINITY, |s| s.t);
        let from_segment = self.last.map_or(0, |s| usize::from(s.segment));
        let updated = match (self.adaptation.clone(), self.scene.as_ref()) {
            (Some(mut a), Some(scene)) => a
                .update(&self.program, &scene.tool, &scene.objects, from_segment)
                .map(|_| a)
                .map_err(|e| Refusal::Adapt {
                    fault: AdaptFault::from_error(e),
                }),
            _ => self.adapt_now(&config, ProgramKind::Program),
        };
        let result = updated.and_then(|a| self.check_limits(&a, from_t).map(|()| a));
        match result {
            Ok(a) => {
                self.adaptation = Some(a);
                Ok(())
            }
            Err(r) => {
                self.state = RunState::Stopped;
                self.reason = Some(match r {
                    Refusal::Limit { violation } => StopReason::Limit(violation),
                    Refusal::Adapt { fault } => StopReason::Adapt(fault),
                    _ => StopReason::Fault,
                });
                Err(r)
            }
        }
    }

    fn pause(&mut self, now: Instant) -> Result<(), Refusal> {
        match (self.state, self.run.as_mut()) {
            (RunState::Running, Some(run)) => {
                run.paused_at = Some(now);
                self.state = RunState::Paused;
                Ok(())
            }
            (state, _) => Err(Refusal::NotRunning { state }),
        }
    }

    fn resume(&mut self, now: Instant) -> Result<(), Refusal> {
        match (self.state, self.run.as_mut()) {
            (RunState::Paused, Some(run)) => {
                if let Some(at) = run.paused_at.take() {
                    run.origin = run.origin.plus(now.since(at));
                }
                self.state = RunState::Running;
                Ok(())
            }
            (state, _) => Err(Refusal::NotRunning { state }),
        }
    }

    fn stop(&mut self) -> Result<(), Refusal> {
        if !self.moving() {
            return Err(Refusal::NotRunning { state: self.state });
        }
        self.state = RunState::Stopped;
        self.reason = Some(StopReason::Host);
        Ok(())
    }

    fn tick_at(&self, run: &Run, tick: u32) -> Instant {
        let rate = u64::from(self.config.control_rate_hz.max(1));
        run.origin.plus(Duration::from_micros(
            u64::from(tick).saturating_mul(1_000_000) / rate,
        ))
    }

    /// When [`Controller::tick`] is due next (`None`: nothing is running).
    pub fn poll_at(&self) -> Option<Instant> {
        if self.state != RunState::Running {
            return None;
        }
        self.run.as_ref().map(|run| self.tick_at(run, run.tick))
    }

    /// Runs the control tick if it is due at `now` (one tick per call: call again
    /// while [`Controller::poll_at`] is not after `now`).
    pub fn tick(&mut self, now: Instant) -> TickOutput {
        let mut out = TickOutput::default();
        let Some(due) = self.poll_at() else {
            return out;
        };
        if now < due {
            return out;
        }
        let rate = self.config.control_rate_hz as f32;
        let (Some(run), Some(adaptation)) = (self.run.as_mut(), self.adaptation.as_ref()) else {
            return out;
        };
        let k = run.tick;
        let last_tick = k.saturating_add(1) >= run.ticks;
        let t = if last_tick {
            run.t_end
        } else {
            grid_time(run.t0, run.duration, rate, k as usize)
        };
        let setpoint = match adaptation.setpoint_at(&self.program, &mut run.cursor, t) {
            Ok(s) => s,
            Err(_) => {
                self.state = RunState::Stopped;
                self.reason = Some(StopReason::Fault);
                let _ = out.events.push(Event::Finished(self.status()));
                return out;
            }
        };
        if let Err(v) = run.monitor.check(&setpoint, &self.limits) {
            self.state = RunState::Stopped;
            self.reason = Some(StopReason::Limit(v));
            let _ = out.events.push(Event::Finished(self.status()));
            return out;
        }
        let every = u32::from(run.every);
        if every > 0 && (k % every == 0 || last_tick) {
            let _ = out.events.push(Event::Telemetry(Telemetry {
                tick: k,
                t: setpoint.t,
                pose: setpoint.pose,
                gripper: setpoint.gripper,
                segment: setpoint.segment,
            }));
        }
        run.tick = k.saturating_add(1);
        self.last = Some(setpoint);
        if last_tick {
            self.state = RunState::Done;
            let _ = out.events.push(Event::Finished(self.status()));
        }
        out.setpoint = Some(setpoint);
        out
    }

    /// Why the last motion stopped, if it did.
    pub fn stop_reason(&self) -> Option<StopReason> {
        self.reason
    }

    /// The limits in force.
    pub fn limits(&self) -> Limits {
        self.limits
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    /// The numbers of the documentation (x86-64).
    #[test]
    fn ram_of_the_simulated_device() {
        type C = Controller<NoFlash, &'static mut [u8], 4096, 8, 64>;
        let controller = core::mem::size_of::<C>();
        let program = core::mem::size_of::<Program<4096, 8, 64>>();
        let adaptation = core::mem::size_of::<Adaptation<8, 64>>();
        let serial = core::mem::size_of::<SerialDevice<NoFlash, &'static mut [u8], 4096, 8, 64>>();
        let can = core::mem::size_of::<CanDevice<NoFlash, &'static mut [u8], 4096, 8, 64>>();
        std::println!(
            "controller {controller} = program {program} + adaptation {adaptation} + scene {} + rest {}; serial device {serial}; CAN device {can}",
            MAX_OBJECTS * BYTES_PER_SCENE_OBJECT,
            controller - program - adaptation - MAX_OBJECTS * BYTES_PER_SCENE_OBJECT
        );
        assert!(serial - controller <= SERIAL_PORT_BYTES);
        assert!(can - controller <= CAN_PORT_BYTES);
    }
}
