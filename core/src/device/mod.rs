//! The device controller: a sans-IO, clock-free state machine that takes request
//! datagrams and `now`, and gives reply datagrams, events and setpoints
//! (smoltcp's `poll(now, ...)` shape). It keeps programs in flash slots with atomic
//! commits ([`slots`]), checks signatures ([`sign`]), adapts the active program to
//! the scene with the core's [`adapt`](crate::adapt), streams it at the control rate
//! time-scaled within its limits ([`crate::TimeScaler`], [`device_time_limits`]) and
//! checks them at every tick ([`limits`]).
//! [`SerialDevice`] and [`CanDevice`] put it on a byte stream or a CAN bus.
//!
//! RAM (x86-64 host; thumbv7em is equal or smaller), asserted below:
//! `size_of::<Controller<F, B, N, M, S>>() <= size_of::<F>() + size_of::<B>() +
//! size_of::<Program<N, M, S>>() + size_of::<Adaptation<M, S>>() + 15 * 88 +
//! TIMELINE_BYTES + BEHAVIORS_BYTES + HELD_UPLOAD_BYTES + TELEMETRY_RING_BYTES +
//! CONTROLLER_OVERHEAD`: the
//! program, its adaptation, the scene (15 objects of at most 88 bytes), the scheduled
//! scenes ([`TIMELINE_BYTES`]), the behaviors ([`BEHAVIORS_BYTES`]: the executive with
//! up to [`MAX_BEHAVIORS`] descriptors, its own adaptation and time scaler), the bytes
//! an upload holds after a lost chunk ([`HELD_UPLOAD_BYTES`]), the ring of the
//! latest [`TELEMETRY_RING`] telemetry rows ([`TELEMETRY_RING_BYTES`]), the upload page, the
//! limits, the run state with its time scaler (a look-ahead of [`crate::LOOKAHEAD`]
//! samples) and the tick monitor, the reply cache.
//! [`SerialDevice`] adds [`SERIAL_PORT_BYTES`], [`CanDevice`] [`CAN_PORT_BYTES`]. For
//! the simulator's `<4096, 8, 64>` on x86-64 (the test `ram_of_the_simulated_device`
//! asserts these exactly): controller 268,392 bytes (program 182,136, adaptation
//! 5,152, scene 1,200, time scaler 5,160, scheduled scenes 4,056, behaviors 49,280,
//! held upload bytes 4,608, telemetry ring 12,304 (256 rows of 48 bytes), the rest
//! 4,496), on a serial link 273,624, on CAN 274,648.
//! The caller also provides the load buffer `B` (at least the largest program
//! encoding: the program is read back from flash into it to be decoded in place, so
//! no program-sized temporary goes on the stack).
//!
//! By concern: [`Controller`]'s requests and state here, uploads and the read-back of
//! a program in `upload.rs`, runs and the control tick in `run.rs`, the behaviors
//! (the executive on the slots' named programs) in `behaviors.rs`, [`limits`],
//! [`slots`], [`sign`] and the transports in [`port`].

mod behaviors;
pub mod limits;
pub mod port;
mod run;
pub mod session;
pub mod sign;
pub mod slots;
mod telemetry;
mod upload;
mod watchdog;

use embedded_storage::nor_flash::NorFlash;
use heapless::{Deque, Vec};

use crate::link::delivery::{Instant, ReplyCache, MAX_REPLY};
use crate::link::wire::{
    encode_datagram, DeviceInfo, Event, FromDevice, LimitFault, Limits, ProgramInfo, Refusal,
    Reply, Request, RunState, SceneUpdate, Status, StopReason, ToDevice, MAX_CHUNK, MAX_OBJECTS,
    MAX_TIMED_SCENES, PROTOCOL_VERSION,
};
use crate::method::adapt::Adaptation;
use crate::method::program::SceneObject;
use crate::method::reproduce::Setpoint;
use crate::Program;

pub use behaviors::{DeviceConductor, EXECUTIVE_EVENTS, MAX_BEHAVIORS};
pub use run::{device_caps, device_time_limits};
use run::{Run, Scene};
use upload::Upload;
pub use upload::UPLOAD_IDLE;

pub use limits::TickMonitor;
pub use port::{CanDevice, SerialDevice, CAN_PORT_BYTES, SERIAL_PORT_BYTES};
pub use session::TripCounter;
pub use sign::{program_tag, Key, Signer};
pub use slots::{Header, LayoutError, SlotLayout, PAGE};
pub use telemetry::TELEMETRY_RING;

/// Settings of a device.
#[derive(Clone, Debug, PartialEq)]
pub struct DeviceConfig {
    /// Control rate, Hz (1000 by default).
    pub control_rate_hz: u32,
    /// Where the slots are in flash.
    pub layout: SlotLayout,
    /// Limits at power-up.
    pub limits: Limits,
    /// Pre-shared key: when set, only programs signed with it are accepted and
    /// only authenticated requests change anything ([`session`]).
    pub key: Option<Key>,
    /// Where the boot counter (the session nonce) is kept: required with a key.
    pub trip_counter: Option<TripCounter>,
    /// The host watchdog's timeout (`None`: heartbeats are acknowledged and ignored,
    /// e.g. on a virtual clock that cannot be compared with the host's).
    pub watchdog: Option<core::time::Duration>,
}

/// Why a device could not be set up.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum ConfigError {
    /// The slot layout does not fit the flash.
    Layout(LayoutError),
    /// The control rate is 0 or above 1 MHz.
    BadRate,
    /// The key is shorter than 16 or longer than 64 bytes.
    BadKey,
    /// A limit is outside its range ([`crate::link::wire::Limits::validate`]).
    BadLimits(LimitFault),
    /// A key without a trip counter, or a trip counter that does not fit the flash.
    TripCounter,
}

/// A scene update's own check ([`SceneUpdate::validate`]) as a refusal.
fn scene_checked(scene: &SceneUpdate) -> Result<(), Refusal> {
    scene.validate().map_err(|fault| Refusal::Adapt { fault })
}

/// What one control tick produced.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TickOutput {
    /// The setpoint for the arm (`None`: hold the last one).
    pub setpoint: Option<Setpoint>,
    /// Events for the host.
    pub events: Vec<Event, 8>,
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
    /// Scenes scheduled by run time ([`Request::SceneAt`]), earliest first.
    timeline: Deque<(f32, SceneUpdate), MAX_TIMED_SCENES>,
    upload: Option<Upload>,
    freshness: session::Freshness,
    budget: session::UploadBudget,
    watchdog: watchdog::Watchdog,
    run: Option<Run>,
    state: RunState,
    reason: Option<StopReason>,
    last: Option<Setpoint>,
    hello: bool,
    cache: ReplyCache,
    telemetry_dropped: u32,
    behaviors: behaviors::Behaviors<M, S>,
    /// The run's latest telemetry rows, numbered, for [`Request::Rows`].
    telemetry: telemetry::TelemetryRing,
}

/// Upper bound of the controller's fixed bytes beyond flash, buffer, program,
/// adaptation and scene (upload page, run state with its time scaler, tick monitor,
/// reply cache, limits, the braking's copy of the scaler's jerk filter).
pub const CONTROLLER_OVERHEAD: usize = 3072
    + size_of::<crate::TimeScaler<{ crate::LOOKAHEAD }>>()
    + size_of::<crate::method::smooth::JerkFilter>();
/// Bytes of the scheduled scenes ([`MAX_TIMED_SCENES`] of them, in wire form).
pub const TIMELINE_BYTES: usize = size_of::<Deque<(f32, SceneUpdate), MAX_TIMED_SCENES>>();
/// Bytes of the behaviors (the executive with its descriptors, its adaptation and
/// time scaler, the queue) of a device of 8 frames and 64 segments.
pub const BEHAVIORS_BYTES: usize = size_of::<behaviors::Behaviors<8, 64>>();
/// Bytes an upload holds after a lost chunk (the receive window and its bits).
pub const HELD_UPLOAD_BYTES: usize = upload::HELD_BYTES;
/// Bytes of the ring of the latest telemetry rows ([`TELEMETRY_RING`] of them).
pub const TELEMETRY_RING_BYTES: usize = size_of::<telemetry::TelemetryRing>();
/// Bytes of one scene object in RAM.
pub const BYTES_PER_SCENE_OBJECT: usize = size_of::<SceneObject>();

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
    size_of::<Controller<NoFlash, &'static mut [u8], 4096, 8, 64>>()
        <= size_of::<&'static mut [u8]>()
            + size_of::<Program<4096, 8, 64>>()
            + size_of::<Adaptation<8, 64>>()
            + MAX_OBJECTS * BYTES_PER_SCENE_OBJECT
            + TIMELINE_BYTES
            + BEHAVIORS_BYTES
            + HELD_UPLOAD_BYTES
            + TELEMETRY_RING_BYTES
            + CONTROLLER_OVERHEAD
);

/// Whether a repeat of `request` is answered by executing it again (it reads, or
/// feeds the watchdog) rather than from the reply cache.
fn answered_afresh(request: &Request) -> bool {
    matches!(
        request,
        Request::Status
            | Request::SlotInfo { .. }
            | Request::GetLimits
            | Request::Rows { .. }
            | Request::Heartbeat
    )
}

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
        config.limits.validate().map_err(ConfigError::BadLimits)?;
        let counter_fits = config.trip_counter.is_none_or(|c| c.fits(&flash));
        if !counter_fits || (config.key.is_some() && config.trip_counter.is_none()) {
            return Err(ConfigError::TripCounter);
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
            timeline: Deque::new(),
            upload: None,
            freshness: session::Freshness::default(),
            budget: session::UploadBudget::default(),
            watchdog: watchdog::Watchdog::default(),
            run: None,
            state: RunState::Idle,
            reason: None,
            last: None,
            hello: false,
            cache: ReplyCache::new(),
            telemetry_dropped: 0,
            behaviors: behaviors::Behaviors::default(),
            telemetry: telemetry::TelemetryRing::default(),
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
            slot: self.run.as_ref().map(|r| r.slot).or(self
                .behaviors
                .run
                .as_ref()
                .and_then(|r| r.slot)),
            segment: self.last.map_or(0, |s| s.segment),
            t: self.last.map_or(0.0, |s| s.t),
            tick: self
                .run
                .as_ref()
                .map(|r| r.tick)
                .or(self.behaviors_ticks())
                .unwrap_or(0)
                .saturating_add(self.watchdog.braking_ticks()),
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
    /// the same reply without being executed again (a repeated chunk still keeps its
    /// upload from being dropped as abandoned); read-only requests and heartbeats are
    /// executed again and leave the cached reply in place.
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
        if request.as_ref().is_some_and(upload::is_chunk) && self.cache.lookup(identity).is_some() {
            self.touch_upload(now);
        }
        if let Some(cached) = self.cache.lookup(identity) {
            let n = cached.len();
            reply.get_mut(..n)?.copy_from_slice(cached);
            return Some(n);
        }
        // Read-only requests and heartbeats are executed again when repeated, so their
        // replies must not take the place of one a state-changing request may still
        // need (a `Start` whose reply was lost, retransmitted after a heartbeat).
        let fresh = request
            .as_ref()
            .is_some_and(|r| session::plain_or_sealed(r, answered_afresh));
        let answer = match request {
            Some(r) => self.handle(now, r),
            None => refuse(Refusal::Undecodable),
        };
        let n = encode_datagram(&FromDevice::Reply { seq, reply: answer }, reply).ok()?;
        if !fresh {
            self.cache.store(identity, reply.get(..n)?);
        }
        Some(n)
    }

    /// Executes one request.
    pub fn handle(&mut self, now: Instant, request: Request) -> Reply {
        if let Request::Hello { version } = request {
            // A refused hello changes nothing: on a device with several links, a
            // station of another version must not end the session of the host that
            // drives it.
            if version != PROTOCOL_VERSION {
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
        self.drop_abandoned_upload(now);
        let request = match request {
            Request::Authenticated {
                counter,
                tag,
                request,
            } => match self.unseal(counter, &tag, &request) {
                Ok(inner) => inner,
                // Stopping is never locked out: a stop that carries a bad tag or a
                // used counter stops as an untagged one does.
                Err(_) if session::decode_inner(&request) == Ok(Request::Stop) => Request::Stop,
                Err(r) => {
                    if matches!(r, Refusal::Replayed { .. }) && upload::sealed_chunk(&request) {
                        self.touch_upload(now);
                    }
                    return refuse(r);
                }
            },
            r if self.config.key.is_some() && !session::open_to_anyone(&r) => {
                return refuse(Refusal::Unauthenticated)
            }
            r => r,
        };
        let result = match request {
            Request::Hello { .. } => Ok(Reply::Ack),
            Request::Status => Ok(Reply::Status(self.status())),
            Request::SlotInfo { slot } => self.slot_info(slot).map(Reply::SlotInfo),
            Request::BeginUpload(header) => self.begin(now, header).map(|()| Reply::Ack),
            Request::Chunk { offset, data } => self.chunk(now, offset, &data),
            Request::Commit => self.commit(),
            Request::AbortUpload => {
                self.upload = None;
                Ok(Reply::Ack)
            }
            Request::Scene(scene) => scene_checked(&scene).and_then(|()| {
                self.timeline.clear();
                self.scene(now, scene).map(|()| Reply::Ack)
            }),
            Request::SceneAt { at, scene } => scene_checked(&scene)
                .and_then(|()| self.schedule(at, scene))
                .map(|()| Reply::Ack),
            Request::Start {
                slot,
                telemetry_every,
                config,
            } => self
                .start(now, slot, telemetry_every, config)
                .map(|()| Reply::Ack),
            Request::Pause => self.pause(now).map(|()| Reply::Ack),
            Request::Resume => self.resume(now).map(|()| Reply::Ack),
            Request::Stop => self.stop(now).map(|()| Reply::Ack),
            Request::SetLimits(limits) => match limits.validate() {
                Ok(()) => {
                    self.limits = limits;
                    Ok(Reply::Ack)
                }
                Err(fault) => Err(Refusal::BadLimits { fault }),
            },
            Request::GetLimits => Ok(Reply::Limits(self.limits)),
            Request::OpenSession => self.open_session(),
            Request::Heartbeat => Ok(Reply::Watchdog {
                timeout_ms: self.heartbeat(now),
            }),
            // Unwrapped above; one inside another is refused by `unseal`.
            Request::Authenticated { .. } => Err(Refusal::Undecodable),
            Request::QueueBehavior { slot, priority, at } => {
                self.queue_behavior(slot, priority, at).map(|()| Reply::Ack)
            }
            Request::CancelBehavior { slot } => self.cancel_behavior(slot).map(|()| Reply::Ack),
            Request::StartBehaviors {
                telemetry_every,
                config,
            } => self
                .start_behaviors(now, telemetry_every, config)
                .map(|()| Reply::Ack),
            Request::Rows { from, to } => Ok(self.telemetry.rows(from, to)),
        };
        result.unwrap_or_else(refuse)
    }

    fn moving(&self) -> bool {
        matches!(self.state, RunState::Running | RunState::Paused)
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    /// The numbers of the documentation (x86-64), exactly.
    #[test]
    fn ram_of_the_simulated_device() {
        type C = Controller<NoFlash, &'static mut [u8], 4096, 8, 64>;
        let controller = size_of::<C>();
        let program = size_of::<Program<4096, 8, 64>>();
        let adaptation = size_of::<Adaptation<8, 64>>();
        let scene = MAX_OBJECTS * BYTES_PER_SCENE_OBJECT;
        let scaler = size_of::<crate::TimeScaler<{ crate::LOOKAHEAD }>>();
        let timeline = TIMELINE_BYTES;
        let behaviors = BEHAVIORS_BYTES;
        let held = HELD_UPLOAD_BYTES;
        let ring = TELEMETRY_RING_BYTES;
        let rest =
            controller - program - adaptation - scene - scaler - timeline - behaviors - held - ring;
        let serial = size_of::<SerialDevice<NoFlash, &'static mut [u8], 4096, 8, 64>>();
        let can = size_of::<CanDevice<NoFlash, &'static mut [u8], 4096, 8, 64>>();
        std::println!(
            "controller {controller} = program {program} + adaptation {adaptation} + scene {scene} + time scaler {scaler} + timeline {timeline} + behaviors {behaviors} + held upload bytes {held} + telemetry ring {ring} + rest {rest}; serial device {serial}; CAN device {can}"
        );
        assert!(serial - controller <= SERIAL_PORT_BYTES);
        assert!(can - controller <= CAN_PORT_BYTES);
        if cfg!(target_arch = "x86_64") {
            assert_eq!(
                (controller, program, adaptation, scene, scaler, timeline, behaviors, held, rest),
                (269_648, 182_136, 5_152, 1_200, 5_664, 4_056, 49_784, 4_608, 4_744)
            );
            assert_eq!((ring, TELEMETRY_RING), (12_304, 256));
            assert_eq!((serial, can), (274_880, 275_904));
        }
    }
}
