//! The device link's messages (protocol version [`PROTOCOL_VERSION`]) and their
//! *datagram* form: the postcard encoding of a message followed by its CRC-32/IEEE
//! (u32 little endian). Serial links wrap datagrams in COBS with Reed-Solomon parity
//! ([`crate::link::serial`], since version 5), CAN
//! links segment them into frames ([`crate::link::can`]); reliable delivery
//! ([`crate::link::delivery`]) numbers the host's requests and matches the device's replies.
//!
//! Everything on the wire is plain data: `[f32; 3]` positions, `[f32; 4]` unit
//! quaternions scalar first (the core's [`Pose`]), small integers, enums and short
//! strings; no nalgebra type. The layout of these types *is* protocol version 8: a test
//! pins the bytes of sample messages, so any change to them (or to [`Pose`],
//! [`AdaptConfig`]) must bump [`PROTOCOL_VERSION`].
//!
//! Compatibility: [`Request::Hello`] is variant 0 of [`Request`] and [`Reply::Hello`]
//! and [`Reply::Nak`] are variants 0 and 1 of [`Reply`], frozen for every version, so
//! that any host and device can always tell each other their versions: a device
//! refuses a host of another version with [`Refusal::VersionMismatch`] and every
//! other request before a successful hello with [`Refusal::HelloFirst`].

use heapless::Vec;
use serde::{de::DeserializeOwned, Deserialize, Serialize};

use crate::link::checksum::crc32;
use crate::method::program::Name;
use crate::method::timescale::Limit;
use crate::{AdaptConfig, Pose};

/// The protocol version this build speaks. 5: the serial framing carries
/// Reed-Solomon parity, an upload's bytes are the program's compact encoding
/// ([`crate::Program::encode_compact`]) instead of its postcard encoding, and
/// `StopReason::Host` carries the braking; 6: telemetry rows are numbered and
/// fetched again from the device's ring (`Request::Rows`, `Reply::Rows`); 7: the
/// [`Limits`] carry the jerk (`max_jerk`, `max_angular_jerk`); 8: limits are refused outside
/// their ranges with the culprit ([`Refusal::BadLimits`], [`LIMIT_RANGES`]) and a start
/// whose motion would outlast [`MAX_RUN_SECONDS`] is refused ([`Refusal::TooLong`]).
pub const PROTOCOL_VERSION: u16 = 8;
/// Largest program bytes carried by one [`Request::Chunk`].
pub const MAX_CHUNK: usize = 512;
/// Most objects in one [`SceneUpdate`] (a host program's 16 frames less the start).
pub const MAX_OBJECTS: usize = 15;
/// Largest datagram (message + CRC) either side sends or accepts.
pub const MAX_DATAGRAM: usize = 1024;
/// Bytes of an HMAC-SHA256 tag.
pub const TAG_LEN: usize = 32;
/// Bytes of the CRC after each datagram's message.
pub const CRC_LEN: usize = 4;
/// Most byte ranges beyond the contiguous part in one [`Reply::Stored`].
pub const MAX_SACK_BLOCKS: usize = 4;
/// An upload's receive window, bytes: the device holds chunks that came after a
/// lost one up to this far beyond the bytes it has in order (TCP's receive window).
pub const RECEIVE_WINDOW: usize = 4096;
/// Most telemetry rows in one [`Reply::Rows`] (so that it fits the device's reply
/// cache, [`crate::link::delivery::MAX_REPLY`], with every field at its largest).
pub const MAX_ROWS_PER_REPLY: usize = 4;

/// What a slot holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ProgramKind {
    /// A learnt program: adapted on the device to the scene it is given.
    Program,
    /// An already adapted trajectory for plain playback: a program without objects
    /// (every sample stays with the start frame), played at its own poses.
    Trajectory,
}

/// The behavior a slot holds: its name and its priority in the executive.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct BehaviorTag {
    /// Name (at most 15 bytes), e.g. `stir`; unique among the device's slots.
    pub name: Name,
    /// Priority (higher first).
    pub priority: u8,
}

/// Most slots a [`Reply::Committed`] names as contradictory with the new behavior.
pub const MAX_CONTRADICTIONS: usize = 8;

/// Opens an upload into `slot` (into its inactive copy; see the `device` module, feature `device`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct UploadHeader {
    /// Program slot, `0..DeviceInfo::slots`.
    pub slot: u8,
    /// What the bytes are.
    pub kind: ProgramKind,
    /// Bytes that follow in chunks (the postcard encoding of the program).
    pub len: u32,
    /// CRC-32/IEEE of those bytes.
    pub crc: u32,
    /// Samples of the program (checked against the device's capacity up front).
    pub samples: u32,
    /// Frames (start + objects).
    pub frames: u16,
    /// Segments.
    pub segments: u16,
    /// HMAC-SHA256 tag (`device::program_tag`); a keyed device requires it.
    pub tag: Option<[u8; TAG_LEN]>,
    /// The behavior the slot holds (`None`: a plain program, run with `Start`).
    pub behavior: Option<BehaviorTag>,
    /// The program's version (its security counter, as in MCUboot): bound by the
    /// tag; a keyed device refuses one not above the slot's unless `rollback`.
    pub version: u32,
    /// Install an older version on purpose (bound by the tag).
    pub rollback: bool,
}

/// An object of a scene update: matched to the program's frames like `adapt` does
/// (name and kind first, then the first unused object of the kind).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct WireObject {
    /// Object name.
    pub name: Name,
    /// Object kind.
    pub kind: Name,
    /// `object2world`.
    pub pose: Pose,
    /// Its radius, m (a gripper closing within it grasps it).
    pub radius: f32,
}

impl WireObject {
    /// The object as the core adapts to it (no `d_max` or `d_blend` override).
    pub fn scene_object(&self) -> crate::SceneObject {
        crate::SceneObject {
            name: self.name.clone(),
            kind: self.kind.clone(),
            pose: self.pose,
            radius: self.radius,
            d_max: None,
            d_blend: None,
        }
    }
}

/// The scene the device adapts to: the robot's current tool pose and the objects.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SceneUpdate {
    /// `tool2world` now (the new `f_0`).
    pub tool: Pose,
    /// The objects found.
    pub objects: Vec<WireObject, MAX_OBJECTS>,
}

/// The largest object radius a scene may give, metres (the workspace's bound,
/// [`LIMIT_RANGES`]).
pub const MAX_OBJECT_RADIUS: f32 = 10.0;

impl SceneUpdate {
    /// Checks what the device cannot check later: every object's radius finite and
    /// within `0..=`[`MAX_OBJECT_RADIUS`] (poses are checked by the adaptation).
    pub fn validate(&self) -> Result<(), AdaptFault> {
        for (object, o) in self.objects.iter().enumerate() {
            if !(o.radius >= 0.0 && o.radius <= MAX_OBJECT_RADIUS) {
                return Err(AdaptFault::BadObjectRadius {
                    object: u16::try_from(object).unwrap_or(u16::MAX),
                });
            }
        }
        Ok(())
    }
}

/// Device-side limits, enforced before a start, on every scene update and at every
/// control tick. A violation stops the motion with a reason; nothing is clamped.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Limits {
    /// Lowest `x, y, z` of the tool position (metres, world frame).
    pub workspace_min: [f32; 3],
    /// Highest `x, y, z`.
    pub workspace_max: [f32; 3],
    /// Largest Cartesian tool speed, m/s.
    pub max_speed: f32,
    /// Largest Cartesian tool acceleration, m/s².
    pub max_acceleration: f32,
    /// Smallest gripper opening, metres.
    pub gripper_min: f32,
    /// Largest gripper opening, metres.
    pub gripper_max: f32,
    /// Largest angular tool speed, rad/s.
    pub max_angular_speed: f32,
    /// Largest angular tool acceleration, rad/s².
    pub max_angular_acceleration: f32,
    /// Largest Cartesian tool jerk, m/s³ (kept by the jerk filter behind the time
    /// scaler, [`crate::method::smooth`]).
    pub max_jerk: f32,
    /// Largest angular tool jerk, rad/s³.
    pub max_angular_jerk: f32,
}

/// Which of the [`Limits`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum LimitField {
    /// A coordinate of `workspace_min` or `workspace_max`.
    Workspace,
    /// `gripper_min` or `gripper_max`.
    Gripper,
    /// A speed, acceleration or jerk, linear or angular (the time scaler's names).
    Rate(Limit),
}

impl LimitField {
    /// The field's name and unit.
    pub fn describe(self) -> (&'static str, &'static str) {
        match self {
            LimitField::Workspace => ("workspace coordinate", "m"),
            LimitField::Gripper => ("gripper opening", "m"),
            LimitField::Rate(Limit::Speed) => ("max speed", "m/s"),
            LimitField::Rate(Limit::Acceleration) => ("max acceleration", "m/s^2"),
            LimitField::Rate(Limit::AngularSpeed) => ("max angular speed", "rad/s"),
            LimitField::Rate(Limit::AngularAcceleration) => ("max angular acceleration", "rad/s^2"),
            LimitField::Rate(Limit::Jerk) => ("max jerk", "m/s^3"),
            LimitField::Rate(Limit::AngularJerk) => ("max angular jerk", "rad/s^3"),
            LimitField::Rate(Limit::BlendTime) => ("blend time", "s"),
        }
    }
}

/// A limit outside its range ([`LIMIT_RANGES`]), or a `min` above its `max`
/// (`value` the min, `max` the max it exceeds).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct LimitFault {
    /// Which.
    pub field: LimitField,
    /// Its value.
    pub value: f32,
    /// The least it may be.
    pub min: f32,
    /// The most it may be.
    pub max: f32,
}

impl core::fmt::Display for LimitFault {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let (name, unit) = self.field.describe();
        write!(
            f,
            "{name} {} {unit} is outside {}..={} {unit}",
            self.value, self.min, self.max
        )
    }
}

/// The range of every limit, `(field, least, most)`, on keyed and unkeyed devices
/// alike. Floors: at the least speed a 1 kHz tick moves 10 um, ten times the `f32`
/// rounding of a coordinate within the workspace bound (the first row); at the least
/// jerk the filter's widest window at 1 kHz still allows 0.8 m/s^2
/// ([`crate::method::smooth`]); a motion slowed to the floors is refused
/// ([`Refusal::TooLong`]) when it would outlast [`MAX_RUN_SECONDS`].
/// Ceilings: above every arm's published limits (a Franka Panda's 1.7 m/s, 13 m/s^2,
/// 6,500 m/s^3, 2.5 rad/s, 25 rad/s^2, 12,500 rad/s^3; a UR5e's and an iiwa's are
/// lower) and the defaults', so that no value can switch the envelope off.
pub const LIMIT_RANGES: [(LimitField, f32, f32); 8] = [
    (LimitField::Workspace, -10.0, 10.0),
    (LimitField::Gripper, 0.0, 1.0),
    (LimitField::Rate(Limit::Speed), 0.01, 10.0),
    (LimitField::Rate(Limit::Acceleration), 0.1, 1000.0),
    (LimitField::Rate(Limit::AngularSpeed), 0.01, 50.0),
    (LimitField::Rate(Limit::AngularAcceleration), 0.1, 5000.0),
    (LimitField::Rate(Limit::Jerk), 100.0, 1.0e7),
    (LimitField::Rate(Limit::AngularJerk), 100.0, 1.0e8),
];

/// The longest motion a start accepts, seconds of the device's clock at its
/// limits: the device computes a motion through once before it starts it, so this
/// bounds that work ([`Refusal::TooLong`]).
pub const MAX_RUN_SECONDS: f32 = 600.0;

impl Limits {
    /// The limits' values by field, in [`LIMIT_RANGES`]' order.
    fn fields(&self) -> [(LimitField, f32); 14] {
        let (lo, hi) = (self.workspace_min, self.workspace_max);
        [
            (LimitField::Workspace, lo[0]),
            (LimitField::Workspace, lo[1]),
            (LimitField::Workspace, lo[2]),
            (LimitField::Workspace, hi[0]),
            (LimitField::Workspace, hi[1]),
            (LimitField::Workspace, hi[2]),
            (LimitField::Gripper, self.gripper_min),
            (LimitField::Gripper, self.gripper_max),
            (LimitField::Rate(Limit::Speed), self.max_speed),
            (LimitField::Rate(Limit::Acceleration), self.max_acceleration),
            (
                LimitField::Rate(Limit::AngularSpeed),
                self.max_angular_speed,
            ),
            (
                LimitField::Rate(Limit::AngularAcceleration),
                self.max_angular_acceleration,
            ),
            (LimitField::Rate(Limit::Jerk), self.max_jerk),
            (LimitField::Rate(Limit::AngularJerk), self.max_angular_jerk),
        ]
    }

    /// Checks every limit against its range ([`LIMIT_RANGES`]) and every `min`
    /// against its `max`: the first that fails, named with its value and range.
    pub fn validate(&self) -> Result<(), LimitFault> {
        for (field, value) in self.fields() {
            let Some(&(_, min, max)) = LIMIT_RANGES.iter().find(|(f, ..)| *f == field) else {
                continue;
            };
            if !(value >= min && value <= max) {
                return Err(LimitFault {
                    field,
                    value,
                    min,
                    max,
                });
            }
        }
        let ordered = [
            (
                LimitField::Workspace,
                self.workspace_min,
                self.workspace_max,
            ),
            (
                LimitField::Gripper,
                [self.gripper_min; 3],
                [self.gripper_max; 3],
            ),
        ];
        for (field, lo, hi) in ordered {
            for (&value, &max) in lo.iter().zip(hi.iter()) {
                if value > max {
                    return Err(LimitFault {
                        field,
                        value,
                        min: f32::NEG_INFINITY,
                        max,
                    });
                }
            }
        }
        Ok(())
    }
}

impl Default for Limits {
    /// A 2 m box around the base, 1.5 m/s, 50 m/s², 2e5 m/s³, gripper 0..0.2 m,
    /// 6 rad/s, 200 rad/s², 1e6 rad/s³: no arm's limits (the jerk ones filter nothing
    /// at 1 kHz); a robot profile (`teachonce limits --robot panda`) sets an arm's.
    fn default() -> Self {
        Limits {
            workspace_min: [-1.0, -1.0, -0.1],
            workspace_max: [1.0, 1.0, 1.5],
            max_speed: 1.5,
            max_acceleration: 50.0,
            gripper_min: 0.0,
            gripper_max: 0.2,
            max_angular_speed: 6.0,
            max_angular_acceleration: 200.0,
            max_jerk: 2.0e5,
            max_angular_jerk: 1.0e6,
        }
    }
}

/// Host to device. (A chunk is the largest variant by design: no allocation.)
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Request {
    /// The handshake (variant 0, frozen): the host's protocol version.
    Hello {
        /// [`PROTOCOL_VERSION`] of the host.
        version: u16,
    },
    /// Ask for the [`Status`].
    Status,
    /// Ask what `slot` holds.
    SlotInfo {
        /// Slot index.
        slot: u8,
    },
    /// Start an upload; chunks follow.
    BeginUpload(UploadHeader),
    /// Program bytes at `offset` (chunks come in order, without gaps).
    Chunk {
        /// Byte offset in the program.
        offset: u32,
        /// The bytes.
        data: Vec<u8, MAX_CHUNK>,
    },
    /// Verify (length, CRC, signature, content) and make the upload the slot's
    /// active program, atomically.
    Commit,
    /// Drop the upload in progress (the active program stays).
    AbortUpload,
    /// The scene to adapt to; while running, the motion is re-adapted. It also drops
    /// the scenes scheduled with [`Request::SceneAt`] (the scene from now on).
    Scene(SceneUpdate),
    /// Adapt the program in `slot` to the last scene and execute it.
    Start {
        /// Slot to run.
        slot: u8,
        /// Send a [`Telemetry`] every this many control ticks (and the last one); 0: none.
        telemetry_every: u16,
        /// Transfer model and blend.
        config: AdaptConfig,
    },
    /// Hold the current setpoint.
    Pause,
    /// Go on from where it was paused.
    Resume,
    /// Stop the motion (holds the last setpoint).
    Stop,
    /// Replace the device's limits.
    SetLimits(Limits),
    /// Ask for the device's limits.
    GetLimits,
    /// A complete scene that replaces the current one when the run's clock (seconds
    /// of control ticks since `Start`, pauses excluded) reaches `at`, as a
    /// [`Request::Scene`] at that tick would: on the device's clock, so a timeline
    /// sent before `Start` plays the same way every time. Up to
    /// [`MAX_TIMED_SCENES`], in increasing `at`.
    SceneAt {
        /// Run time, s.
        at: f32,
        /// The scene from then on.
        scene: SceneUpdate,
    },
    /// Ask for the session's freshness values ([`Reply::Session`]): what a keyed
    /// device's authenticated requests must carry.
    OpenSession,
    /// A request with its tag (keyed devices; see `device::session`): `request` is
    /// the postcard encoding of the inner [`Request`], `tag` the HMAC-SHA256 over the
    /// device's session nonce, `counter` and those bytes.
    Authenticated {
        /// Message counter, above every one accepted in this session (or within the
        /// replay window below the highest, and not seen).
        counter: u32,
        /// HMAC-SHA256 tag.
        tag: [u8; TAG_LEN],
        /// The inner request's bytes.
        request: Vec<u8, MAX_AUTHENTICATED>,
    },
    /// The host is alive: (re)arms the device's watchdog for the running motion
    /// ([`Reply::Watchdog`] says its timeout).
    Heartbeat,
    /// Request the behavior in `slot` (pushed with a name) from the executive when
    /// the behaviors' run clock reaches `at` seconds (before
    /// [`Request::StartBehaviors`]: `at` of the run to come), with `priority` or
    /// else the slot's own. Scheduled on the device's clock, so a run plays the
    /// same way every time.
    QueueBehavior {
        /// The behavior's slot.
        slot: u8,
        /// Its priority (higher first); `None`: the one it was pushed with.
        priority: Option<u8>,
        /// Run time, s.
        at: f32,
    },
    /// Cancel the behavior in `slot`: at once if it holds neither the arm nor an
    /// object, else at its next safe point.
    CancelBehavior {
        /// The behavior's slot.
        slot: u8,
    },
    /// Start the executive on the behaviors queued, in the last scene: it runs them
    /// segment by segment until every one requested finished or waits for what no
    /// scheduled scene brings ([`Event::Finished`]), sending [`Event::Behavior`]
    /// for each decision.
    StartBehaviors {
        /// Send a [`Telemetry`] every this many control ticks (of those with a
        /// setpoint: none while the arm holds); 0: none.
        telemetry_every: u16,
        /// Transfer model and blend.
        config: AdaptConfig,
    },
    /// Fetch the telemetry rows numbered `from..to` of the last run again (version
    /// 5): from the device's ring of the latest rows ([`Reply::Rows`]).
    Rows {
        /// First row number.
        from: u32,
        /// One past the last row number.
        to: u32,
    },
}

/// Largest inner request an [`Request::Authenticated`] carries, bytes.
pub const MAX_AUTHENTICATED: usize = MAX_DATAGRAM - 64;

/// Most scenes scheduled with [`Request::SceneAt`] at once.
pub const MAX_TIMED_SCENES: usize = 4;

/// Capacities and settings of a device, in the hello reply.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct DeviceInfo {
    /// Largest chunk accepted.
    pub max_chunk: u16,
    /// Program slots.
    pub slots: u8,
    /// Sample capacity `N` of the device's program.
    pub max_samples: u32,
    /// Frame capacity `M`.
    pub max_frames: u16,
    /// Segment capacity `S`.
    pub max_segments: u16,
    /// Largest program encoding accepted, bytes.
    pub max_program_bytes: u32,
    /// Control rate, Hz.
    pub control_rate_hz: u32,
    /// Whether the device holds a key and accepts signed programs only.
    pub keyed: bool,
}

/// What a slot holds (from its committed header; nothing is decoded to answer).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ProgramInfo {
    /// Kind.
    pub kind: ProgramKind,
    /// Commit sequence number of the slot (1 for the first upload).
    pub sequence: u32,
    /// Encoded bytes.
    pub len: u32,
    /// CRC-32/IEEE of the bytes.
    pub crc: u32,
    /// Samples.
    pub samples: u32,
    /// Frames.
    pub frames: u16,
    /// Segments.
    pub segments: u16,
    /// Seconds from the first to the last sample.
    pub duration: f32,
    /// Whether the demonstration had a gripper channel.
    pub has_gripper: bool,
    /// The demonstration's start pose (`f_0`).
    pub start: Pose,
    /// Whether the upload carried a signature the device verified.
    pub signed: bool,
    /// The behavior the slot holds, if it was pushed as one.
    pub behavior: Option<BehaviorTag>,
    /// The program's version ([`UploadHeader::version`]).
    pub version: u32,
}

/// Execution state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum RunState {
    /// Nothing started since power-up.
    Idle,
    /// Executing.
    Running,
    /// Holding, resumable.
    Paused,
    /// The program ran to its end.
    Done,
    /// Stopped before the end (see [`Status::reason`]).
    Stopped,
}

/// Where a limit was violated: `t` is the program time in seconds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum LimitViolation {
    /// The tool would leave the workspace box along `axis` (0 = x, 1 = y, 2 = z).
    Workspace {
        /// Program time, s.
        t: f32,
        /// Axis.
        axis: u8,
        /// The coordinate, m.
        value: f32,
        /// The box along that axis.
        min: f32,
        /// The box along that axis.
        max: f32,
    },
    /// Tool speed above the limit.
    Speed {
        /// Program time, s.
        t: f32,
        /// m/s.
        value: f32,
        /// m/s.
        limit: f32,
    },
    /// Tool acceleration above the limit.
    Acceleration {
        /// Program time, s.
        t: f32,
        /// m/s².
        value: f32,
        /// m/s².
        limit: f32,
    },
    /// Gripper opening outside its range.
    Gripper {
        /// Program time, s.
        t: f32,
        /// m.
        value: f32,
        /// m.
        min: f32,
        /// m.
        max: f32,
    },
    /// Angular tool speed above the limit.
    AngularSpeed {
        /// Program time, s.
        t: f32,
        /// rad/s.
        value: f32,
        /// rad/s.
        limit: f32,
    },
    /// Tool jerk (third difference of consecutive setpoints) above the limit.
    Jerk {
        /// Program time, s.
        t: f32,
        /// m/s³.
        value: f32,
        /// m/s³.
        limit: f32,
    },
    /// Angular tool jerk above the limit.
    AngularJerk {
        /// Program time, s.
        t: f32,
        /// rad/s³.
        value: f32,
        /// rad/s³.
        limit: f32,
    },
}

/// Why adaptation on the device failed (the core's [`crate::Error`], as plain data).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum AdaptFault {
    /// The scene has no object for this frame of the program.
    MissingObject {
        /// Frame index.
        frame: u16,
    },
    /// A scene object has a kind the program does not use.
    UnknownObjectKind {
        /// Object index in the scene update.
        object: u16,
    },
    /// A scene object's pose is not finite or its quaternion not unit.
    BadObjectPose {
        /// Object index.
        object: u16,
    },
    /// The tool pose is not finite or its quaternion not unit.
    BadToolPose,
    /// Two frames would coincide.
    CoincidentFrames {
        /// First frame.
        a: u16,
        /// Second frame.
        b: u16,
    },
    /// Any other core error (its `Display` on the device log).
    Other,
    /// The time scaler's look-ahead window cannot pass this sample: the samples
    /// around it are less than about 4 control periods apart (a recording at the
    /// control rate).
    SamplesTooDense {
        /// Sample index.
        sample: u16,
    },
    /// After a scene update the motion cannot slow down in time, within the
    /// limits, for this sample of the changed path.
    CannotSlowInTime {
        /// Sample index.
        sample: u16,
    },
    /// A scene object's radius is not finite or outside `0..=`[`MAX_OBJECT_RADIUS`]
    /// (version 8).
    BadObjectRadius {
        /// Object index in the scene update.
        object: u16,
    },
    /// This sample of the adapted path lies beyond the jerk filter's range
    /// ([`crate::method::smooth::FILTER_RANGE`] m from the world origin; version 8).
    OutOfRange {
        /// Sample index.
        sample: u16,
    },
}

impl AdaptFault {
    /// The plain-data form of a core error.
    pub fn from_error(e: crate::Error) -> Self {
        let small = |v: usize| u16::try_from(v).unwrap_or(u16::MAX);
        match e {
            crate::Error::MissingObject { frame } => AdaptFault::MissingObject {
                frame: small(frame),
            },
            crate::Error::UnknownObjectKind { object } => AdaptFault::UnknownObjectKind {
                object: small(object),
            },
            crate::Error::BadObjectPose { object, .. } => AdaptFault::BadObjectPose {
                object: small(object),
            },
            crate::Error::BadStartPose { .. } => AdaptFault::BadToolPose,
            crate::Error::CoincidentFrames { a, b } => AdaptFault::CoincidentFrames {
                a: small(a),
                b: small(b),
            },
            _ => AdaptFault::Other,
        }
    }

    /// The plain-data form of a time-scaling error.
    pub fn from_time_scale(e: crate::TimeScaleError) -> Self {
        let small = |v: usize| u16::try_from(v).unwrap_or(u16::MAX);
        match e {
            crate::TimeScaleError::WindowTooShort { sample, .. } => AdaptFault::SamplesTooDense {
                sample: small(sample),
            },
            crate::TimeScaleError::CannotSlowInTime { sample } => AdaptFault::CannotSlowInTime {
                sample: small(sample),
            },
            crate::TimeScaleError::Path(e) => AdaptFault::from_error(e),
            crate::TimeScaleError::OutOfRange { sample } => AdaptFault::OutOfRange {
                sample: small(sample),
            },
            crate::TimeScaleError::BadLimit { .. } | crate::TimeScaleError::BadRate => {
                AdaptFault::Other
            }
        }
    }
}

/// Why a program's bytes were refused at commit or at load.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum ProgramFault {
    /// The bytes are not a postcard program of this device's capacities.
    Decode,
    /// The decoded program breaks an invariant at this segment or sample.
    Invalid {
        /// Culprit index.
        at: u32,
    },
    /// The counts in the upload header differ from the decoded program's.
    HeaderMismatch,
    /// A trajectory upload that has objects.
    NotATrajectory,
}

/// Which flash operation failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum FlashOp {
    /// Erase.
    Erase,
    /// Write.
    Write,
    /// Read.
    Read,
    /// The header read back is not what was written.
    Verify,
}

/// Why the device refused a request. Each variant carries its culprit.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Refusal {
    /// The host speaks another protocol version.
    VersionMismatch {
        /// The device's version.
        device: u16,
        /// The host's version.
        host: u16,
    },
    /// A request other than hello before a successful hello.
    HelloFirst,
    /// No such slot.
    BadSlot {
        /// Asked for.
        slot: u8,
        /// Slots the device has.
        slots: u8,
    },
    /// The program's bytes exceed what a slot (or the load buffer) holds.
    TooLarge {
        /// Bytes announced.
        len: u32,
        /// Bytes accepted.
        max: u32,
    },
    /// More samples than the device's program capacity.
    TooManySamples {
        /// Samples announced.
        samples: u32,
        /// Capacity.
        capacity: u32,
    },
    /// More frames than the device's capacity.
    TooManyFrames {
        /// Frames announced.
        frames: u16,
        /// Capacity.
        capacity: u16,
    },
    /// More segments than the device's capacity.
    TooManySegments {
        /// Segments announced.
        segments: u16,
        /// Capacity.
        capacity: u16,
    },
    /// The device has a key and the upload carries no signature.
    SignatureRequired,
    /// The signature does not match the bytes received (wrong key or altered bytes).
    BadSignature,
    /// A chunk or commit without an upload in progress.
    NoUpload,
    /// A chunk not at the next offset.
    WrongOffset {
        /// The offset expected.
        expected: u32,
        /// The offset received.
        got: u32,
    },
    /// A chunk past the announced length.
    PastEnd {
        /// Announced length.
        len: u32,
    },
    /// Commit before all bytes arrived.
    Incomplete {
        /// Bytes received.
        received: u32,
        /// Bytes announced.
        len: u32,
    },
    /// The bytes in flash do not have the announced CRC.
    CrcMismatch {
        /// Announced.
        expected: u32,
        /// Computed over the flash contents.
        computed: u32,
    },
    /// The program's bytes do not decode or validate.
    BadProgram {
        /// What is wrong.
        fault: ProgramFault,
    },
    /// The flash failed.
    Flash {
        /// Operation.
        op: FlashOp,
        /// Byte address.
        address: u32,
    },
    /// Nothing committed in this slot.
    EmptySlot {
        /// Slot.
        slot: u8,
    },
    /// Not possible in this state (e.g. an upload while running).
    Busy {
        /// The state.
        state: RunState,
    },
    /// Start of a program before any scene update.
    NoScene,
    /// The scene does not fit the program.
    Adapt {
        /// What is wrong.
        fault: AdaptFault,
    },
    /// The motion would violate a limit (nothing moved).
    Limit {
        /// Which, where.
        violation: LimitViolation,
    },
    /// Pause or stop while nothing runs, resume while not paused.
    NotRunning {
        /// The state.
        state: RunState,
    },
    /// A limit outside its range or not ordered ([`Limits::validate`]).
    BadLimits {
        /// Which, and its range.
        fault: LimitFault,
    },
    /// The request did not decode (its CRC was fine: another protocol?).
    Undecodable,
    /// Another slot holds a behavior of the name pushed.
    NameTaken {
        /// That slot.
        slot: u8,
    },
    /// A scheduled scene's time is not finite, negative or not after the last one's.
    TimelineOrder {
        /// Its time.
        at: f32,
        /// The last scheduled scene's time (0 if none).
        last: f32,
    },
    /// [`MAX_TIMED_SCENES`] scenes are scheduled already.
    TimelineFull {
        /// How many the device keeps.
        capacity: u8,
    },
    /// A keyed device takes this request only authenticated ([`Request::Authenticated`]).
    Unauthenticated,
    /// The request's tag does not match (wrong key, altered bytes, or the freshness
    /// values of another session).
    BadTag,
    /// The counter was accepted before or is below the replay window.
    Replayed {
        /// The request's counter.
        counter: u32,
        /// The highest accepted in this session.
        highest: u32,
    },
    /// An authenticated request before [`Request::OpenSession`].
    NoSession,
    /// The upload's version is not above the slot's (and no rollback was asked for).
    Rollback {
        /// Version of the upload.
        version: u32,
        /// Version in the slot.
        current: u32,
    },
    /// Too many upload attempts: try again after this long.
    TooSoon {
        /// Milliseconds.
        retry_ms: u32,
    },
    /// The slot holds a program pushed without a behavior name.
    NotABehavior {
        /// The slot.
        slot: u8,
    },
    /// The executive holds this many behaviors (or scheduled requests) already.
    TooManyBehaviors {
        /// How many it keeps.
        capacity: u8,
    },
    /// This link may read the status and stop the motion only: another one
    /// controls the device (version 4).
    NotController,
    /// The motion would take longer than [`MAX_RUN_SECONDS`] within the limits
    /// (at least `seconds`): refused before the device computes it through
    /// (version 8).
    TooLong {
        /// Its least duration within the limits, seconds.
        seconds: f32,
        /// [`MAX_RUN_SECONDS`].
        limit: f32,
    },
}

/// Why a motion stopped.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum StopReason {
    /// The host asked ([`Request::Stop`], from any station): the device braked to
    /// rest within its limits (version 5; before, it held the setpoint at once).
    Host {
        /// How long the braking took, ms (0 while braking).
        braking_ms: u32,
        /// How far the tool moved while braking, mm.
        braking_mm: u32,
    },
    /// A limit was (or would have been) violated.
    Limit(LimitViolation),
    /// A scene update does not fit the program.
    Adapt(AdaptFault),
    /// The core failed while streaming.
    Fault,
    /// The host's heartbeats stopped: the device braked to a stop within its limits.
    Watchdog {
        /// How long the host had been silent when the device began to brake, ms.
        silent_ms: u32,
        /// How long the braking took, ms (0 while braking).
        braking_ms: u32,
        /// How far the tool moved while braking, mm.
        braking_mm: u32,
    },
}

/// The device's state, in reply to [`Request::Status`] and in [`Event::Finished`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Status {
    /// Execution state.
    pub state: RunState,
    /// Slot being (or last) executed.
    pub slot: Option<u8>,
    /// Program segment of the last setpoint.
    pub segment: u16,
    /// Program time of the last setpoint, s.
    pub t: f32,
    /// Control ticks executed.
    pub tick: u32,
    /// Why it stopped, for [`RunState::Stopped`] (and a refused start).
    pub reason: Option<StopReason>,
    /// Telemetry messages that did not fit the transmit queue (the device's ring of
    /// rows still holds the latest: [`Request::Rows`]).
    pub telemetry_dropped: u32,
    /// Whether an upload is in progress.
    pub uploading: bool,
}

/// Device to host: a reply to the request with the same sequence number.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Reply {
    /// Handshake accepted (variant 0, frozen).
    Hello {
        /// [`PROTOCOL_VERSION`] of the device.
        version: u16,
        /// Capacities.
        info: DeviceInfo,
    },
    /// Refused (variant 1, frozen), with the reason.
    Nak(Refusal),
    /// Done.
    Ack,
    /// The status.
    Status(Status),
    /// What a slot holds (`None`: empty).
    SlotInfo(Option<ProgramInfo>),
    /// The upload is the slot's active program now.
    Committed {
        /// Slot.
        slot: u8,
        /// Its commit sequence number.
        sequence: u32,
        /// Bytes.
        len: u32,
        /// Slots holding behaviors contradictory with this one (same conditions and
        /// resources: no scene tells them apart), lowest first.
        contradicts: Vec<u8, MAX_CONTRADICTIONS>,
    },
    /// The limits.
    Limits(Limits),
    /// The freshness values of the session: the nonce (the device's boot counter,
    /// kept in flash) and the highest counter accepted so far.
    Session {
        /// Session nonce.
        nonce: u32,
        /// Highest counter accepted (the next request uses a higher one).
        counter: u32,
    },
    /// The watchdog's timeout (0: this device has none).
    Watchdog {
        /// Milliseconds.
        timeout_ms: u32,
    },
    /// The reply to a [`Request::Chunk`] (version 4): what the upload holds, as a
    /// selective acknowledgement (RFC 2018's SACK): every byte before `next`, and
    /// the ranges `[start, end)` of `held` beyond it (chunks that came after a lost
    /// one, kept until it arrives, within [`RECEIVE_WINDOW`]), lowest first, at most
    /// [`MAX_SACK_BLOCKS`].
    Stored {
        /// Bytes `0..next` are stored.
        next: u32,
        /// Ranges held beyond `next`.
        held: Vec<[u32; 2], MAX_SACK_BLOCKS>,
    },
    /// The reply to [`Request::Rows`] (version 6): the rows asked for that the
    /// device's ring still holds, from the first of them on, at most
    /// [`MAX_ROWS_PER_REPLY`]; rows below `oldest` are gone.
    Rows {
        /// Rows the last run has numbered so far (`0..produced`).
        produced: u32,
        /// The oldest row the ring still holds (`produced` when it holds none).
        oldest: u32,
        /// The rows, in increasing number.
        rows: Vec<Telemetry, MAX_ROWS_PER_REPLY>,
    },
}

/// One executed setpoint.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Telemetry {
    /// Control tick (0 at start).
    pub tick: u32,
    /// Program time, s.
    pub t: f32,
    /// `tool2world` commanded.
    pub pose: Pose,
    /// Gripper opening commanded, m.
    pub gripper: f32,
    /// Program segment.
    pub segment: u16,
    /// The slot whose program (behavior) the setpoint belongs to.
    pub slot: u8,
    /// Row number (version 6): 0 for the run's first row, one more for each row
    /// after; gaps tell the host what to fetch again ([`Request::Rows`]).
    pub row: u32,
}

/// Device to host, unsolicited (not acknowledged, not retransmitted).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Event {
    /// A setpoint sent to the arm.
    Telemetry(Telemetry),
    /// The motion ended (done or stopped).
    Finished(Status),
    /// A decision of the executive (started, paused: waiting for `bowl`, resumed,
    /// preempted, refused: gripper held by `stir`, finished, ...) at its run time.
    Behavior(crate::behavior::Event),
}

/// A request with its sequence number.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ToDevice {
    /// Sequence number; a retransmission repeats it.
    pub seq: u16,
    /// The request.
    pub request: Request,
}

/// Everything a device sends.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum FromDevice {
    /// The reply to request `seq`.
    Reply {
        /// The request's sequence number.
        seq: u16,
        /// The reply.
        reply: Reply,
    },
    /// An event.
    Event(Event),
}

/// Why a datagram could not be made or read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum WireError {
    /// The output buffer is too small for the datagram (bytes available).
    BufferTooSmall {
        /// Bytes available.
        available: usize,
    },
    /// Shorter than a CRC.
    TooShort {
        /// Bytes received.
        len: usize,
    },
    /// The CRC does not match.
    BadCrc {
        /// Stored after the message.
        stored: u32,
        /// Computed over the message.
        computed: u32,
    },
    /// The CRC matches but the bytes are not a message of this protocol version.
    Undecodable,
    /// The message decodes but bytes are left over.
    TrailingBytes {
        /// How many.
        extra: usize,
    },
}

impl core::fmt::Display for WireError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            WireError::BufferTooSmall { available } => {
                write!(f, "message does not fit {available} bytes")
            }
            WireError::TooShort { len } => write!(f, "datagram of {len} bytes is too short"),
            WireError::BadCrc { stored, computed } => write!(
                f,
                "CRC mismatch (stored {stored:#010x}, computed {computed:#010x})"
            ),
            WireError::Undecodable => {
                write!(f, "not a message of protocol version {PROTOCOL_VERSION}")
            }
            WireError::TrailingBytes { extra } => {
                write!(f, "{extra} bytes after the message")
            }
        }
    }
}

/// Writes the datagram of `message` (postcard + CRC-32 LE) into `out`; returns its length.
pub fn encode_datagram<T: Serialize>(message: &T, out: &mut [u8]) -> Result<usize, WireError> {
    let available = out.len();
    let too_small = WireError::BufferTooSmall { available };
    let body_room = available.checked_sub(CRC_LEN).ok_or(too_small)?;
    let (body, _) = out.split_at_mut(body_room);
    let len = postcard::to_slice(message, body)
        .map_err(|_| too_small)?
        .len();
    let crc = crc32(out.get(..len).ok_or(too_small)?);
    out.get_mut(len..len.saturating_add(CRC_LEN))
        .ok_or(too_small)?
        .copy_from_slice(&crc.to_le_bytes());
    Ok(len.saturating_add(CRC_LEN))
}

/// Checks a datagram's CRC and decodes its message; refuses bytes left over.
pub fn decode_datagram<T: DeserializeOwned>(datagram: &[u8]) -> Result<T, WireError> {
    let body = check_datagram(datagram)?;
    let (message, rest) =
        postcard::take_from_bytes::<T>(body).map_err(|_| WireError::Undecodable)?;
    if !rest.is_empty() {
        return Err(WireError::TrailingBytes { extra: rest.len() });
    }
    Ok(message)
}

/// Checks a datagram's CRC and returns the message bytes.
pub fn check_datagram(datagram: &[u8]) -> Result<&[u8], WireError> {
    let len = datagram.len();
    let body_len = len
        .checked_sub(CRC_LEN)
        .ok_or(WireError::TooShort { len })?;
    let (body, tail) = datagram.split_at(body_len);
    let mut stored = [0u8; CRC_LEN];
    stored.copy_from_slice(tail);
    let stored = u32::from_le_bytes(stored);
    let computed = crc32(body);
    if stored != computed {
        return Err(WireError::BadCrc { stored, computed });
    }
    Ok(body)
}

impl core::fmt::Display for LimitViolation {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            LimitViolation::Workspace {
                t,
                axis,
                value,
                min,
                max,
            } => {
                let name = match axis {
                    0 => "x",
                    1 => "y",
                    _ => "z",
                };
                write!(
                    f,
                    "at t = {t:.3} s the tool would leave the workspace: {name} = {value:.4} m outside [{min}, {max}]"
                )
            }
            LimitViolation::Speed { t, value, limit } => write!(
                f,
                "at t = {t:.3} s the tool speed would be {value:.3} m/s, above the limit of {limit} m/s"
            ),
            LimitViolation::Acceleration { t, value, limit } => write!(
                f,
                "at t = {t:.3} s the tool acceleration would be {value:.2} m/s^2, above the limit of {limit} m/s^2"
            ),
            LimitViolation::Gripper { t, value, min, max } => write!(
                f,
                "at t = {t:.3} s the gripper opening would be {value:.4} m, outside [{min}, {max}]"
            ),
            LimitViolation::AngularSpeed { t, value, limit } => write!(
                f,
                "at t = {t:.3} s the tool would turn at {value:.3} rad/s, above the limit of {limit} rad/s"
            ),
            LimitViolation::Jerk { t, value, limit } => write!(
                f,
                "at t = {t:.3} s the tool jerk would be {value:.0} m/s^3, above the limit of {limit} m/s^3"
            ),
            LimitViolation::AngularJerk { t, value, limit } => write!(
                f,
                "at t = {t:.3} s the tool's angular jerk would be {value:.0} rad/s^3, above the limit of {limit} rad/s^3"
            ),
        }
    }
}

impl core::fmt::Display for AdaptFault {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            AdaptFault::MissingObject { frame } => {
                write!(
                    f,
                    "the scene has no object for frame {frame} of the program"
                )
            }
            AdaptFault::UnknownObjectKind { object } => write!(
                f,
                "scene object {object} has a kind the program does not use"
            ),
            AdaptFault::BadObjectPose { object } => write!(
                f,
                "scene object {object}: pose not finite or quaternion not unit"
            ),
            AdaptFault::BadToolPose => {
                write!(f, "the tool pose is not finite or its quaternion not unit")
            }
            AdaptFault::CoincidentFrames { a, b } => {
                write!(f, "frames {a} and {b} are at the same position")
            }
            AdaptFault::Other => write!(f, "the program cannot be adapted to the scene"),
            AdaptFault::SamplesTooDense { sample } => write!(
                f,
                "the samples around sample {sample} are less than about 4 control periods apart, too dense for the time scaler to brake between them (a recording at the control rate)"
            ),
            AdaptFault::CannotSlowInTime { sample } => write!(
                f,
                "after the scene update the motion cannot slow down in time for sample {sample} within the limits"
            ),
            AdaptFault::BadObjectRadius { object } => write!(
                f,
                "scene object {object}: its radius is not a number within 0..={MAX_OBJECT_RADIUS} m"
            ),
            AdaptFault::OutOfRange { sample } => write!(
                f,
                "sample {sample} of the adapted path is more than {} m from the world origin",
                crate::method::smooth::FILTER_RANGE
            ),
        }
    }
}

impl core::fmt::Display for Refusal {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Refusal::VersionMismatch { device, host } => write!(
                f,
                "protocol version mismatch: the device speaks version {device}, the host version {host}"
            ),
            Refusal::HelloFirst => write!(f, "the device expects a hello first"),
            Refusal::BadSlot { slot, slots } => write!(
                f,
                "slot {slot} does not exist (the device has slots 0..{})",
                slots.saturating_sub(1)
            ),
            Refusal::TooLarge { len, max } => write!(
                f,
                "the program is {len} bytes; the device accepts at most {max}"
            ),
            Refusal::TooManySamples { samples, capacity } => write!(
                f,
                "the program has {samples} samples; the device holds at most {capacity}"
            ),
            Refusal::TooManyFrames { frames, capacity } => write!(
                f,
                "the program has {frames} frames; the device holds at most {capacity}"
            ),
            Refusal::TooManySegments { segments, capacity } => write!(
                f,
                "the program has {segments} segments; the device holds at most {capacity}"
            ),
            Refusal::SignatureRequired => write!(
                f,
                "the device holds a key and accepts signed programs only"
            ),
            Refusal::BadSignature => write!(
                f,
                "the program's signature does not match (wrong key?); the active program is unchanged"
            ),
            Refusal::NoUpload => write!(f, "no upload in progress"),
            Refusal::TimelineOrder { at, last } => write!(
                f,
                "a scene scheduled at {at} s, not after the last one at {last} s"
            ),
            Refusal::TimelineFull { capacity } => {
                write!(f, "{capacity} scenes are scheduled already")
            }
            Refusal::NotController => write!(
                f,
                "another station controls the device; this one may read the status and stop it"
            ),
            Refusal::NameTaken { slot } => {
                write!(f, "slot {slot} holds a behavior of that name already")
            }
            Refusal::NotABehavior { slot } => write!(
                f,
                "slot {slot} holds a program pushed without a behavior name"
            ),
            Refusal::TooManyBehaviors { capacity } => {
                write!(f, "the executive keeps at most {capacity} behaviors")
            }
            Refusal::WrongOffset { expected, got } => {
                write!(f, "chunk at offset {got}, expected {expected}")
            }
            Refusal::PastEnd { len } => write!(f, "chunk past the announced {len} bytes"),
            Refusal::Incomplete { received, len } => {
                write!(f, "commit after {received} of {len} bytes")
            }
            Refusal::CrcMismatch { expected, computed } => write!(
                f,
                "the bytes in flash have CRC {computed:#010x}, not the announced {expected:#010x}"
            ),
            Refusal::BadProgram { fault } => match fault {
                ProgramFault::Decode => write!(f, "the program bytes do not decode"),
                ProgramFault::Invalid { at } => {
                    write!(f, "the program is inconsistent at {at}")
                }
                ProgramFault::HeaderMismatch => write!(
                    f,
                    "the program's counts differ from those announced"
                ),
                ProgramFault::NotATrajectory => {
                    write!(f, "a trajectory upload must have no objects")
                }
            },
            Refusal::Flash { op, address } => {
                let op = match op {
                    FlashOp::Erase => "erase",
                    FlashOp::Write => "write",
                    FlashOp::Read => "read",
                    FlashOp::Verify => "verify",
                };
                write!(f, "flash {op} failed at {address:#x}")
            }
            Refusal::EmptySlot { slot } => write!(f, "slot {slot} holds no program"),
            Refusal::Busy { state } => write!(f, "not possible while {}", state_text(state)),
            Refusal::NoScene => write!(f, "no scene was sent before the start"),
            Refusal::Adapt { fault } => write!(f, "{fault}"),
            Refusal::Limit { violation } => write!(f, "refused before motion: {violation}"),
            Refusal::NotRunning { state } => {
                write!(f, "not possible while {}", state_text(state))
            }
            Refusal::BadLimits { fault } => write!(f, "refused limits: {fault}"),
            Refusal::TooLong { seconds, limit } => write!(
                f,
                "the motion would take at least {seconds:.0} s within the limits, longer than the device's {limit:.0} s"
            ),
            Refusal::Undecodable => write!(f, "the request does not decode"),
            Refusal::Unauthenticated => write!(
                f,
                "the device holds a key and takes this request only authenticated"
            ),
            Refusal::BadTag => write!(
                f,
                "the request's tag does not match (wrong key, altered bytes or another session)"
            ),
            Refusal::Replayed { counter, highest } => write!(
                f,
                "request counter {counter} was used before (highest accepted {highest}): a replay"
            ),
            Refusal::NoSession => write!(f, "no session opened"),
            Refusal::Rollback { version, current } => write!(
                f,
                "version {version} is not above the slot's version {current} (a rollback)"
            ),
            Refusal::TooSoon { retry_ms } => {
                write!(f, "too many uploads; try again in {retry_ms} ms")
            }
        }
    }
}

/// Lower-case words for a state ("running", "idle", ...).
pub fn state_text(state: RunState) -> &'static str {
    match state {
        RunState::Idle => "idle",
        RunState::Running => "running",
        RunState::Paused => "paused",
        RunState::Done => "done",
        RunState::Stopped => "stopped",
    }
}

impl core::fmt::Display for StopReason {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            StopReason::Host {
                braking_ms,
                braking_mm,
            } => write!(
                f,
                "stopped by the host: braked to rest in {braking_ms} ms over {braking_mm} mm"
            ),
            StopReason::Limit(v) => write!(f, "{v}"),
            StopReason::Adapt(a) => write!(f, "{a}"),
            StopReason::Fault => write!(f, "internal fault while streaming"),
            StopReason::Watchdog {
                silent_ms,
                braking_ms,
                braking_mm,
            } => write!(
                f,
                "the host was silent for {silent_ms} ms: the watchdog braked to a stop in {braking_ms} ms over {braking_mm} mm"
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn datagram_round_trip_and_refusals() {
        let msg = ToDevice {
            seq: 7,
            request: Request::Hello {
                version: PROTOCOL_VERSION,
            },
        };
        let mut buf = [0u8; 64];
        let n = encode_datagram(&msg, &mut buf).unwrap();
        assert_eq!(decode_datagram::<ToDevice>(&buf[..n]).unwrap(), msg);
        let mut bad = buf;
        bad[1] ^= 0x40;
        assert!(matches!(
            decode_datagram::<ToDevice>(&bad[..n]),
            Err(WireError::BadCrc { .. })
        ));
        assert_eq!(
            decode_datagram::<ToDevice>(&buf[..3]),
            Err(WireError::TooShort { len: 3 })
        );
        let mut tiny = [0u8; 4];
        assert!(matches!(
            encode_datagram(&msg, &mut tiny),
            Err(WireError::BufferTooSmall { .. })
        ));
    }

    /// The bytes of protocol version 4 (3 had no program versions in uploads and no
    /// angular limits; 2 had no behaviors in uploads, slots and commits; 1 had no
    /// start mapping in [`AdaptConfig`]): a change here breaks compatibility with
    /// deployed devices and must bump `PROTOCOL_VERSION`.
    #[test]
    fn version_4_bytes_are_pinned() {
        let mut buf = [0u8; 128];
        let hello = ToDevice {
            seq: 0x1234,
            request: Request::Hello { version: 1 },
        };
        let n = postcard::to_slice(&hello, &mut buf).unwrap().len();
        assert_eq!(&buf[..n], &[0xb4, 0x24, 0, 1]);
        let nak = FromDevice::Reply {
            seq: 5,
            reply: Reply::Nak(Refusal::VersionMismatch { device: 1, host: 2 }),
        };
        let n = postcard::to_slice(&nak, &mut buf).unwrap().len();
        assert_eq!(&buf[..n], &[0, 5, 1, 0, 1, 2]);
        let tele = FromDevice::Event(Event::Telemetry(Telemetry {
            tick: 3,
            t: 1.0,
            pose: Pose::IDENTITY,
            gripper: 0.5,
            segment: 2,
            slot: 4,
            row: 6,
        }));
        let n = postcard::to_slice(&tele, &mut buf).unwrap().len();
        assert_eq!(n, 1 + 1 + 1 + 4 + 28 + 4 + 1 + 1 + 1);
        assert_eq!(&buf[n - 3..n], &[2, 4, 6]);
        assert_eq!(&buf[..3], &[1, 0, 3]);
        let start = Request::Start {
            slot: 1,
            telemetry_every: 10,
            config: AdaptConfig::default(),
        };
        let n = postcard::to_slice(&start, &mut buf).unwrap().len();
        // ... then the start mapping: variant 1 (heading), share 0 as f32 LE.
        assert_eq!(&buf[..n], &[8, 1, 10, 1, 0, 2, 1, 0, 0, 0, 0]);
        let begin = Request::BeginUpload(UploadHeader {
            slot: 1,
            kind: ProgramKind::Program,
            len: 2,
            crc: 3,
            samples: 4,
            frames: 2,
            segments: 1,
            tag: None,
            behavior: Some(BehaviorTag {
                name: Name::try_from("stir").unwrap(),
                priority: 7,
            }),
            version: 9,
            rollback: true,
        });
        let n = postcard::to_slice(&begin, &mut buf).unwrap().len();
        // Variant 3, the counts as varints, no tag, then the behavior: some, the name
        // (length, UTF-8), the priority; the version (varint), rollback.
        assert_eq!(
            &buf[..n],
            &[3, 1, 0, 2, 3, 4, 2, 1, 0, 1, 4, b's', b't', b'i', b'r', 7, 9, 1]
        );
        let sealed = Request::Authenticated {
            counter: 2,
            tag: [0xaa; TAG_LEN],
            request: Vec::from_slice(&[10]).unwrap(),
        };
        let n = postcard::to_slice(&sealed, &mut buf).unwrap().len();
        // Variant 16, the counter, the tag's 32 bytes (no length), the inner bytes.
        assert_eq!(
            (&buf[..2], &buf[n - 2..n], n),
            (&[16u8, 2][..], &[1u8, 10][..], 36)
        );
        let committed = Reply::Committed {
            slot: 1,
            sequence: 2,
            len: 3,
            contradicts: Vec::from_slice(&[0, 4]).unwrap(),
        };
        let n = postcard::to_slice(&committed, &mut buf).unwrap().len();
        assert_eq!(&buf[..n], &[5, 1, 2, 3, 2, 0, 4]);
    }

    /// Version 4 also appended [`Reply::Stored`] (variant 9, after the session's
    /// and the watchdog's replies) and [`Refusal::NotController`] (variant 35, after
    /// the behaviors' refusals).
    #[test]
    fn version_4_stored_bytes_are_pinned() {
        let mut buf = [0u8; 32];
        let stored = Reply::Stored {
            next: 300,
            held: Vec::from_slice(&[[400, 500]]).unwrap(),
        };
        let n = postcard::to_slice(&stored, &mut buf).unwrap().len();
        assert_eq!(&buf[..n], &[9, 0xac, 2, 1, 0x90, 3, 0xf4, 3]);
        let not_controller = Reply::Nak(Refusal::NotController);
        let n = postcard::to_slice(&not_controller, &mut buf).unwrap().len();
        assert_eq!(&buf[..n], &[1, 35]);
    }

    /// Version 8 gave [`Refusal::BadLimits`] (variant 22) the limit and its range and
    /// appended [`Refusal::TooLong`] (variant 36).
    #[test]
    fn version_8_limit_refusal_bytes_are_pinned() {
        let mut buf = [0u8; 32];
        let bad = Reply::Nak(Refusal::BadLimits {
            fault: LimitFault {
                field: LimitField::Rate(Limit::Speed),
                value: 0.0,
                min: 0.01,
                max: 10.0,
            },
        });
        let n = postcard::to_slice(&bad, &mut buf).unwrap().len();
        assert_eq!(n, 16);
        assert_eq!(&buf[..4], &[1, 22, 2, 0]);
        for (k, x) in [0.0f32, 0.01, 10.0].into_iter().enumerate() {
            assert_eq!(&buf[4 + 4 * k..8 + 4 * k], &x.to_le_bytes());
        }
        let long = Reply::Nak(Refusal::TooLong {
            seconds: 700.0,
            limit: MAX_RUN_SECONDS,
        });
        let n = postcard::to_slice(&long, &mut buf).unwrap().len();
        assert_eq!(&buf[..n], &[1, 36, 0, 0, 0x2f, 0x44, 0, 0, 0x16, 0x44]);
    }

    /// Version 5 gave [`StopReason::Host`] the braking's duration and distance
    /// (variant 0, then both as varints).
    #[test]
    fn version_5_host_stop_bytes_are_pinned() {
        let mut buf = [0u8; 8];
        let host = StopReason::Host {
            braking_ms: 30,
            braking_mm: 300,
        };
        let n = postcard::to_slice(&host, &mut buf).unwrap().len();
        assert_eq!(&buf[..n], &[0, 30, 0xac, 2]);
    }

    /// Version 6 appended [`Request::Rows`] (variant 21) and [`Reply::Rows`]
    /// (variant 10), and the row number at the end of [`Telemetry`] (above).
    #[test]
    fn version_6_rows_bytes_are_pinned() {
        let mut buf = [0u8; 32];
        let request = Request::Rows { from: 3, to: 300 };
        let n = postcard::to_slice(&request, &mut buf).unwrap().len();
        assert_eq!(&buf[..n], &[21, 3, 0xac, 2]);
        let reply = Reply::Rows {
            produced: 300,
            oldest: 44,
            rows: Vec::new(),
        };
        let n = postcard::to_slice(&reply, &mut buf).unwrap().len();
        assert_eq!(&buf[..n], &[10, 0xac, 2, 44, 0]);
    }

    /// The largest [`Reply::Rows`] (every varint at its longest) fits the device's
    /// reply cache.
    #[test]
    fn a_full_rows_reply_fits_the_reply_cache() {
        let row = Telemetry {
            tick: u32::MAX,
            t: f32::MAX,
            pose: Pose::IDENTITY,
            gripper: 0.0,
            segment: u16::MAX,
            slot: u8::MAX,
            row: u32::MAX,
        };
        let reply = FromDevice::Reply {
            seq: u16::MAX,
            reply: Reply::Rows {
                produced: u32::MAX,
                oldest: u32::MAX,
                rows: Vec::from_slice(&[row; MAX_ROWS_PER_REPLY]).unwrap(),
            },
        };
        let mut buf = [0u8; crate::link::delivery::MAX_REPLY];
        let n = encode_datagram(&reply, &mut buf).unwrap();
        assert!(n <= crate::link::delivery::MAX_REPLY, "{n}");
    }

    #[test]
    fn refusals_read_as_sentences() {
        extern crate std;
        use std::string::ToString;
        let r = Refusal::TooManySamples {
            samples: 5000,
            capacity: 4096,
        };
        assert_eq!(
            r.to_string(),
            "the program has 5000 samples; the device holds at most 4096"
        );
        let v = Refusal::Limit {
            violation: LimitViolation::Speed {
                t: 1.5,
                value: 2.0,
                limit: 1.0,
            },
        };
        assert!(v.to_string().contains("above the limit of 1 m/s"));
    }
}
