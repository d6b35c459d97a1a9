//! The workload of the performance budget (`BENCHMARKS.md`, "Performance budget"),
//! shared by the Cortex-M4F firmware (`tests/qemu-m4`) and the x86-64 checker and
//! callgrind runs (`tests/perf`), so that both sides compute exactly the same thing:
//!
//! * a deterministic demonstration of `n` samples at 100 Hz: a tour from the start
//!   over `k` objects (above each, down to it, up again, turning the tool to the
//!   object's yaw, closing and opening the gripper) and back to the start;
//! * the learning scene and moved scenes (objects shifted by up to 5 cm and turned
//!   by up to 0.4 rad, a new start pose);
//! * the control ticks: groups of consecutive 1 kHz ticks spread evenly over the
//!   demonstration, each group preceded by one unmeasured tick that brings the
//!   cursor there (so every measured tick is a steady-state control-loop tick);
//! * the time-scaled stream the device sends to a Franka Panda: the first scene's
//!   adaptation within the demonstration's own peaks capped by the Panda's Cartesian
//!   limits, jerk included ([`PANDA_CAPS`]), [`SCALED_TICKS`] consecutive 1 kHz ticks
//!   from rest (the corner blend and the jerk filter in every one);
//! * the output lines (sizes, learned segments, adaptation reports, every measured
//!   setpoint as f32 bit patterns, an FNV-1a checksum of them).
//!
//! Only `+ - * /` and `libm` are used to generate data, so the generated bits are the
//! same on every IEEE-754 target. The measured calls go through the
//! `#[inline(never)]` wrappers `measured_*`, which callgrind counts inclusively; the
//! firmware brackets them with its marker functions through [`Markers`].
#![no_std]
#![deny(unsafe_code)]

use core::fmt::Write;

use teachonce_core::{
    adapt, learn, AdaptConfig, AdaptReport, Adaptation, Adapted, Cursor, DemoSample, Error,
    LearnConfig, Name, Pose, Program, ScaleStatus, ScaledTick, SceneObject, SegmentKind, Setpoint,
    TimeLimits, TimeScaleError, TimeScaler, LOOKAHEAD,
};

/// Samples of the device workload (the "2,000 samples").
pub const SAMPLES: usize = 2_000;
/// Objects of the device workload: 8 frames = start + 7 objects.
pub const OBJECTS: usize = 7;
/// Frames of the device workload.
pub const FRAMES: usize = OBJECTS + 1;
/// Segment capacity (the tour needs `2 k + 1`; 64 leaves room).
pub const SEGMENTS: usize = 64;
/// The demonstration buffer of the device workload.
pub type DemoSampleArray = [DemoSample; SAMPLES];
/// The program of the device workload.
pub type DeviceProgram = Program<SAMPLES, FRAMES, SEGMENTS>;
/// Demonstration sample period, seconds (100 Hz).
pub const DEMO_DT: f32 = 0.01;
/// Control period, seconds (1 kHz).
pub const TICK_DT: f32 = 0.001;
/// Groups of consecutive ticks per scene.
pub const GROUPS: usize = 20;
/// Ticks per group.
pub const TICKS_PER_GROUP: usize = 5;
/// Measured ticks per scene.
pub const TICKS: usize = GROUPS * TICKS_PER_GROUP;

/// Time-scaled ticks measured (2 s from rest: the start, the first approach, knots
/// passed at every speed the limits allow).
pub const SCALED_TICKS: usize = 2_000;
/// Scene number of the time-scaled ticks in the `TICK` lines.
pub const SCALED_SCENE: u32 = 3;
/// A Franka Panda's Cartesian limits (the FCI's, as the host's `--robot panda`
/// profile, `teachonce robots`): m/s, m/s^2, rad/s, rad/s^2, m/s^3, rad/s^3.
pub const PANDA_CAPS: TimeLimits = cartesian([1.7, 13.0, 2.5, 25.0, 6500.0, 12500.0]);

/// Caps from `[v, a, w, alpha, j, angular j]`.
pub const fn cartesian([v, a, w, alpha, j, angular_j]: [f32; 6]) -> TimeLimits {
    TimeLimits {
        max_speed: v,
        max_acceleration: a,
        max_angular_speed: w,
        max_angular_acceleration: alpha,
        max_jerk: j,
        max_angular_jerk: angular_j,
        blend_time: 0.0,
    }
}

/// A regions of the workload that the firmware brackets with marker functions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Region {
    /// Nothing: calibrates the cost of the brackets themselves.
    Empty,
    /// Generating the demonstration (not part of the core).
    Generate,
    /// `learn`.
    Learn,
    /// The first `adapt` (to scene 1).
    Adapt,
    /// Re-adaptation to scene 2.
    Readapt,
    /// One control tick (`setpoint_at`).
    Tick,
    /// One time-scaled control tick (`TimeScaler::next` within [`PANDA_CAPS`]).
    Scaled,
    /// Receiving a serial frame of [`FEC_DATAGRAM`] bytes as it arrived (the
    /// accumulator, the Reed-Solomon syndromes, COBS).
    Frame,
    /// The same frame with [`FEC_ERRORS`] wrong bytes in every block, corrected.
    Fec,
}

/// Called around every measured region. The firmware's implementation calls one
/// `#[inline(never)]` marker function per region boundary (its address is what the
/// instruction counter looks for); the host's does nothing.
pub trait Markers {
    /// Just before the region.
    fn begin(region: Region);
    /// Just after it.
    fn end(region: Region);
}

/// No markers (the host side).
pub struct NoMarkers;

impl Markers for NoMarkers {
    #[inline(always)]
    fn begin(_: Region) {}
    #[inline(always)]
    fn end(_: Region) {}
}

fn name(i: usize) -> Name {
    let mut n = Name::new();
    // "obj" + up to two digits: never longer than the 15 bytes of a `Name`.
    let _ = n.push_str("obj");
    if i >= 10 {
        let _ = n.push(char::from(b'0' + (i / 10 % 10) as u8));
    }
    let _ = n.push(char::from(b'0' + (i % 10) as u8));
    n
}

/// `(sin x, cos x)` for `|x| <= 1.6` by Taylor polynomials to `x^13` / `x^14`
/// (error below 1e-8 there), with `+` and `*` only: the same bits on every IEEE-754
/// target, and cheap on a single-precision FPU (`libm::sinf` computes in `f64`,
/// which the Cortex-M4F emulates in software).
pub fn sin_cos(x: f32) -> (f32, f32) {
    let x2 = x * x;
    let s = x
        * (1.0
            - x2 / 6.0
                * (1.0
                    - x2 / 20.0
                        * (1.0
                            - x2 / 42.0
                                * (1.0 - x2 / 72.0 * (1.0 - x2 / 110.0 * (1.0 - x2 / 156.0))))));
    let c = 1.0
        - x2 / 2.0
            * (1.0
                - x2 / 12.0
                    * (1.0
                        - x2 / 30.0
                            * (1.0
                                - x2 / 56.0
                                    * (1.0
                                        - x2 / 90.0 * (1.0 - x2 / 132.0 * (1.0 - x2 / 182.0))))));
    (s, c)
}

/// Tool pointing down (`x` of the tool along world `x`), turned by `yaw` about up:
/// `qz(yaw) * [0, 1, 0, 0] = [0, cos(yaw/2), sin(yaw/2), 0]`.
pub fn down_yawed(yaw: f32) -> [f32; 4] {
    let (s, c) = sin_cos(0.5 * yaw);
    [0.0, c, s, 0.0]
}

fn yaw_about_up(yaw: f32) -> [f32; 4] {
    let (s, c) = sin_cos(0.5 * yaw);
    [c, 0.0, 0.0, s]
}

/// Yaw (rad) of object `i` in the learning scene.
fn learn_yaw(i: usize) -> f32 {
    0.3 * (i % 7) as f32 - 0.9
}

/// Object `i` of `k` in scene `scene` (0 = the learning scene). Objects stand on an
/// arc in front of the robot, alternately at 0.50 m and 0.58 m; in scene `s >= 1`
/// each is shifted by up to 5 cm and turned by up to 0.4 rad.
pub fn object(i: usize, k: usize, scene: u32) -> SceneObject {
    let spread = if k > 1 {
        -1.2 + 2.4 * i as f32 / (k - 1) as f32
    } else {
        0.0
    };
    let reach = 0.50 + 0.08 * (i % 2) as f32;
    let (sin_spread, cos_spread) = sin_cos(spread);
    let mut x = reach * cos_spread;
    let mut y = reach * sin_spread;
    let mut yaw = learn_yaw(i);
    if scene > 0 {
        let s = scene as f32;
        let a = 1.7 * i as f32 + s;
        x += 0.03 * libm::sinf(a);
        y += 0.04 * libm::cosf(1.3 * i as f32 + 2.0 * s);
        yaw += 0.4 * libm::sinf(0.9 * a + 0.5);
    }
    SceneObject {
        name: name(i),
        kind: name(i),
        pose: Pose {
            position: [x, y, 0.02],
            orientation: yaw_about_up(yaw),
        },
        radius: 0.03,
        d_max: None,
        d_blend: None,
    }
}

/// The `k` objects of scene `scene` into `out` (`out.len()` = k).
pub fn objects_into(scene: u32, out: &mut [SceneObject]) {
    let k = out.len();
    for (i, o) in out.iter_mut().enumerate() {
        *o = object(i, k, scene);
    }
}

/// The robot's start pose in scene `scene` (scene 0: the demonstration's first sample).
pub fn start(scene: u32) -> Pose {
    let s = scene as f32;
    Pose {
        position: [0.25 + 0.02 * s, -0.03 * s, 0.40 - 0.01 * s],
        orientation: down_yawed(0.1 * s),
    }
}

/// A via point of the tour: position, yaw, gripper opening.
#[derive(Clone, Copy)]
struct Via {
    p: [f32; 3],
    yaw: f32,
    gripper: f32,
}

fn via(objects: &[SceneObject], v: usize) -> Via {
    let home = Via {
        p: start(0).position,
        yaw: 0.0,
        gripper: 0.08,
    };
    if v == 0 {
        return home;
    }
    let (i, step) = ((v - 1) / 3, (v - 1) % 3);
    let Some(o) = objects.get(i) else {
        return home;
    };
    let [x, y, z] = o.pose.position;
    let yaw = learn_yaw(i);
    // Pick up at even objects, put down at odd ones.
    let held = if i % 2 == 0 { 0.02 } else { 0.08 };
    let free = if i % 2 == 0 { 0.08 } else { 0.02 };
    match step {
        0 => Via {
            p: [x, y, z + 0.15],
            yaw,
            gripper: free,
        },
        1 => Via {
            p: [x, y, z + 0.01],
            yaw,
            gripper: free,
        },
        _ => Via {
            p: [x, y, z + 0.15],
            yaw,
            gripper: held,
        },
    }
}

/// Sample `j` of an `n`-sample tour over `objects` (the learning scene's).
pub fn demo_sample(j: usize, n: usize, objects: &[SceneObject]) -> DemoSample {
    let legs = 3 * objects.len() + 1;
    let u = j as f32 / (n.max(2) - 1) as f32 * legs as f32;
    let leg = (u as usize).min(legs - 1);
    let s = u - leg as f32;
    let s = s * s * (3.0 - 2.0 * s);
    let (a, b) = (via(objects, leg), via(objects, leg + 1));
    let mix = |p: f32, q: f32| p + (q - p) * s;
    DemoSample {
        t: j as f32 * DEMO_DT,
        pose: Pose {
            position: [
                mix(a.p[0], b.p[0]),
                mix(a.p[1], b.p[1]),
                mix(a.p[2], b.p[2]),
            ],
            orientation: down_yawed(mix(a.yaw, b.yaw)),
        },
        gripper: mix(a.gripper, b.gripper),
    }
}

/// Fills `demo` with the tour over `objects`.
pub fn demo_into(objects: &[SceneObject], demo: &mut [DemoSample]) {
    let n = demo.len();
    for (j, s) in demo.iter_mut().enumerate() {
        *s = demo_sample(j, n, objects);
    }
}

/// Time of measured tick `k` (`0..GROUPS * per_group`) of a demonstration lasting
/// `duration` s: group `g` starts at `(g + 0.03) * duration / GROUPS`.
pub fn tick_time(k: usize, per_group: usize, groups: usize, duration: f32) -> f32 {
    let (g, i) = (k / per_group, k % per_group);
    (g as f32 + 0.03) * duration / groups as f32 + i as f32 * TICK_DT
}

/// An all-zero setpoint (initial value of buffers).
pub const ZERO_SETPOINT: Setpoint = Setpoint {
    t: 0.0,
    pose: Pose::IDENTITY,
    gripper: 0.0,
    segment: 0,
};

/// An all-zero demonstration sample (initial value of buffers).
pub const ZERO_SAMPLE: DemoSample = DemoSample {
    t: 0.0,
    pose: Pose::IDENTITY,
    gripper: 0.0,
};

/// `learn` with the default configuration: the measured call.
#[inline(never)]
pub fn measured_learn<const N: usize, const M: usize, const S: usize>(
    demo: &[DemoSample],
    objects: &[SceneObject],
    program: &mut Program<N, M, S>,
) -> Result<(), Error> {
    learn(demo, objects, &LearnConfig::default(), program)
}

/// `adapt`: the measured call.
#[inline(never)]
pub fn measured_adapt<'p, const N: usize, const M: usize, const S: usize>(
    program: &'p Program<N, M, S>,
    start: &Pose,
    objects: &[SceneObject],
    config: &AdaptConfig,
) -> Result<Adapted<'p, N, M, S>, Error> {
    adapt(program, start, objects, config)
}

/// A re-adaptation to a changed scene, in place ([`Adapted::update`] from segment 0,
/// as the device re-adapts): the measured call.
#[inline(never)]
pub fn measured_readapt<const N: usize, const M: usize, const S: usize>(
    adapted: &mut Adapted<'_, N, M, S>,
    start: &Pose,
    objects: &[SceneObject],
) -> Result<AdaptReport, Error> {
    adapted.update(start, objects, 0)
}

/// One control tick: the measured call.
#[inline(never)]
pub fn measured_tick<const N: usize, const M: usize, const S: usize>(
    adapted: &Adapted<'_, N, M, S>,
    cursor: &mut Cursor,
    t: f32,
) -> Result<Setpoint, Error> {
    adapted.setpoint_at(cursor, t)
}

/// One time-scaled control tick: the measured call.
#[inline(never)]
pub fn measured_scaled_tick<const N: usize, const M: usize, const S: usize>(
    scaler: &mut TimeScaler<LOOKAHEAD>,
    program: &Program<N, M, S>,
    adaptation: &Adaptation<M, S>,
) -> Result<ScaledTick, TimeScaleError> {
    scaler.next(program, adaptation)
}

/// The core error behind a time-scaling error (a workload's limits are always valid).
pub fn scale_error(e: TimeScaleError) -> Error {
    match e {
        TimeScaleError::Path(e) => e,
        _ => Error::BadRate,
    }
}

/// FNV-1a over 32-bit words.
#[derive(Clone, Copy, Debug)]
pub struct Fnv(pub u32);

impl Default for Fnv {
    fn default() -> Self {
        Fnv(0x811c_9dc5)
    }
}

impl Fnv {
    /// Adds one word, byte by byte (little end first).
    pub fn word(&mut self, w: u32) {
        for b in w.to_le_bytes() {
            self.0 = (self.0 ^ u32::from(b)).wrapping_mul(0x0100_0193);
        }
    }

    /// Adds every field of a setpoint.
    pub fn setpoint(&mut self, s: &Setpoint) {
        self.word(s.t.to_bits());
        for v in s.pose.position.iter().chain(s.pose.orientation.iter()) {
            self.word(v.to_bits());
        }
        self.word(s.gripper.to_bits());
        self.word(u32::from(s.segment));
    }
}

/// What learning derived beyond the segments and thresholds, exactly (compared
/// bit for bit with the host): an FNV-1a checksum of every stored sample's segment,
/// blend frame and blend position, and the demonstration's peaks as bit patterns.
fn write_learned<W: Write>(out: &mut W, program: &DeviceProgram) -> Result<(), RunError> {
    let mut fnv = Fnv::default();
    for s in program.samples() {
        fnv.word(u32::from(s.segment));
        fnv.word(u32::from(s.blend_frame));
        fnv.word(s.blend_d_norm.to_bits());
    }
    let m = program.demo_motion();
    writeln!(
        out,
        "LEARNED samples {:08x} peaks {:08x} {:08x} {:08x} {:08x}",
        fnv.0,
        m.peak_speed.to_bits(),
        m.peak_angular_speed.to_bits(),
        m.peak_acceleration.to_bits(),
        m.peak_angular_acceleration.to_bits()
    )?;
    Ok(())
}

/// Datagram bytes of the serial-framing measurement: the largest request the host
/// sends on a serial link (a 512-byte program chunk with its header and tag).
pub const FEC_DATAGRAM: usize = 560;
/// Wrong bytes per block in the corrected frame: all the code corrects.
pub const FEC_ERRORS: usize = teachonce_core::fec::CORRECTABLE;
const FEC_FRAME: usize = teachonce_core::serial::max_frame_len(FEC_DATAGRAM);

/// Receives `frame` (with its delimiter) into `accumulator` and copies the datagram
/// into `out`: its length, or `None` if the frame was dropped.
#[inline(never)]
pub fn measured_receive(
    accumulator: &mut teachonce_core::serial::FrameAccumulator<FEC_FRAME>,
    frame: &[u8],
    out: &mut [u8; FEC_DATAGRAM],
) -> Option<usize> {
    let mut got = None;
    accumulator.feed_datagrams(frame, |datagram| {
        if let (Ok(d), Some(to)) = (datagram, out.get_mut(..datagram.map_or(0, <[u8]>::len))) {
            to.copy_from_slice(d);
            got = Some(d.len());
        }
    });
    got
}

/// FNV-1a of the first `len` bytes of `bytes`, with the length.
fn fnv_of(bytes: &[u8], len: Option<usize>) -> Option<(usize, u32)> {
    let len = len?;
    let mut fnv = Fnv::default();
    for &b in bytes.get(..len)? {
        fnv.word(u32::from(b));
    }
    Some((len, fnv.0))
}

/// The serial framing's receive side: a chunk-sized frame as sent, then with
/// [`FEC_ERRORS`] wrong bytes in each block (none a delimiter), both received and
/// checked against the datagram; prints `FEC datagram=... frame=... blocks=...
/// clean=... corrected=...` (lengths and checksums, the same on every target).
pub fn fec_frames<K: Markers, W: Write>(out: &mut W) -> Result<(), RunError> {
    use teachonce_core::serial::{block_range, encode_frame, frame_layout, FrameAccumulator};
    use teachonce_core::wire::CRC_LEN;
    // A datagram as the wire makes them: a body (every byte value, zeros, COBS's
    // work, among them) and its CRC-32.
    let mut datagram = [0u8; FEC_DATAGRAM];
    let (body, trailer) = datagram.split_at_mut(FEC_DATAGRAM - CRC_LEN);
    for (i, b) in body.iter_mut().enumerate() {
        *b = (i.wrapping_mul(151) % 256) as u8;
    }
    trailer.copy_from_slice(&teachonce_core::checksum::crc32(body).to_le_bytes());
    let want = fnv_of(&datagram, Some(FEC_DATAGRAM));
    let mut got = [0u8; FEC_DATAGRAM];
    let mut frame = [0u8; FEC_FRAME];
    let len = encode_frame(&datagram, &mut frame).map_err(|_| RunError::Output)?;
    let (cobs_len, blocks) = len
        .checked_sub(1)
        .and_then(frame_layout)
        .ok_or(RunError::Output)?;
    let mut accumulator = FrameAccumulator::<FEC_FRAME>::new();
    let sent = frame.get(..len).ok_or(RunError::Output)?;
    K::begin(Region::Frame);
    let clean = measured_receive(&mut accumulator, sent, &mut got);
    K::end(Region::Frame);
    let clean = fnv_of(&got, clean);
    got = [0; FEC_DATAGRAM];
    let mut corrupted = frame;
    for index in 0..blocks {
        let range = block_range(cobs_len, blocks, index);
        let step = range.len() / FEC_ERRORS;
        for k in 0..FEC_ERRORS {
            if let Some(b) = corrupted.get_mut(range.start + k * step) {
                *b = if *b == 0x5a { 0xa5 } else { *b ^ 0x5a };
            }
        }
    }
    let received = corrupted.get(..len).ok_or(RunError::Output)?;
    K::begin(Region::Fec);
    let corrected = measured_receive(&mut accumulator, received, &mut got);
    K::end(Region::Fec);
    let corrected = fnv_of(&got, corrected);
    let show = |got: Option<(usize, u32)>| if got == want { "ok" } else { "WRONG" };
    writeln!(
        out,
        "FEC datagram={FEC_DATAGRAM} frame={len} blocks={blocks} errors_per_block={FEC_ERRORS} clean={} corrected={}",
        show(clean),
        show(corrected)
    )?;
    if clean == want && corrected == want {
        Ok(())
    } else {
        Err(RunError::Output)
    }
}

/// What went wrong in [`run`].
#[derive(Debug)]
pub enum RunError {
    /// The core refused something.
    Core(Error),
    /// The output sink failed.
    Output,
}

impl From<Error> for RunError {
    fn from(e: Error) -> Self {
        RunError::Core(e)
    }
}

impl From<core::fmt::Error> for RunError {
    fn from(_: core::fmt::Error) -> Self {
        RunError::Output
    }
}

/// Prints the RAM figures of the device program as the target sees them.
pub fn write_sizes<W: Write>(out: &mut W) -> core::fmt::Result {
    use core::mem::size_of;
    use teachonce_core as c;
    writeln!(
        out,
        "SIZES stored_sample={} frame={} segment={} demo_sample={} scene_object={} setpoint={} cursor={}",
        size_of::<c::StoredSample>(),
        size_of::<c::Frame>(),
        size_of::<c::Segment>(),
        size_of::<DemoSample>(),
        size_of::<SceneObject>(),
        size_of::<Setpoint>(),
        size_of::<Cursor>(),
    )?;
    writeln!(
        out,
        "CONSTS BYTES_PER_SAMPLE={} BYTES_PER_FRAME={} BYTES_PER_SEGMENT={} PROGRAM_OVERHEAD={} BYTES_PER_FRAME_MAP={} BYTES_PER_SEGMENT_MAP={} ADAPTATION_OVERHEAD={}",
        c::BYTES_PER_SAMPLE,
        c::BYTES_PER_FRAME,
        c::BYTES_PER_SEGMENT,
        c::PROGRAM_OVERHEAD,
        c::BYTES_PER_FRAME_MAP,
        c::BYTES_PER_SEGMENT_MAP,
        c::ADAPTATION_OVERHEAD,
    )?;
    writeln!(
        out,
        "PROGRAM N={} M={} S={} size_of_program={} size_of_adapted={} bound_program={} bound_adapted={}",
        SAMPLES,
        FRAMES,
        SEGMENTS,
        size_of::<DeviceProgram>(),
        size_of::<Adapted<'static, SAMPLES, FRAMES, SEGMENTS>>(),
        SAMPLES * c::BYTES_PER_SAMPLE
            + FRAMES * c::BYTES_PER_FRAME
            + SEGMENTS * c::BYTES_PER_SEGMENT
            + c::PROGRAM_OVERHEAD,
        FRAMES * c::BYTES_PER_FRAME_MAP
            + SEGMENTS * c::BYTES_PER_SEGMENT_MAP
            + c::ADAPTATION_OVERHEAD,
    )
}

/// A short ASCII line built without `core::fmt` (which costs ~5,000 instructions a
/// line on the Cortex-M4F and would dominate the instruction log).
struct Line {
    buf: [u8; 128],
    len: usize,
}

impl Line {
    fn new(prefix: &[u8]) -> Self {
        let mut line = Line {
            buf: [0; 128],
            len: 0,
        };
        line.bytes(prefix);
        line
    }

    fn bytes(&mut self, bytes: &[u8]) {
        for &b in bytes {
            if let Some(slot) = self.buf.get_mut(self.len) {
                *slot = b;
                self.len += 1;
            }
        }
    }

    fn hex(&mut self, v: u32) {
        const DIGITS: &[u8; 16] = b"0123456789abcdef";
        self.bytes(b" ");
        for shift in (0..8).rev() {
            let d = DIGITS.get(((v >> (4 * shift)) & 0xf) as usize).copied();
            self.bytes(&[d.unwrap_or(b'?')]);
        }
    }

    fn decimal(&mut self, v: u32) {
        let mut digits = [0u8; 10];
        let mut n = 0;
        let mut v = v;
        loop {
            if let Some(slot) = digits.get_mut(n) {
                *slot = b'0' + (v % 10) as u8;
            }
            n += 1;
            v /= 10;
            if v == 0 || n == digits.len() {
                break;
            }
        }
        self.bytes(b" ");
        for i in (0..n).rev() {
            let d = digits.get(i).copied();
            self.bytes(&[d.unwrap_or(b'?')]);
        }
    }

    fn finish<W: Write>(mut self, out: &mut W) -> core::fmt::Result {
        self.bytes(b"\n");
        let text = self.buf.get(..self.len).ok_or(core::fmt::Error)?;
        out.write_str(core::str::from_utf8(text).map_err(|_| core::fmt::Error)?)
    }
}

/// `TICK scene k t x y z qw qx qy qz gripper segment`, floats as their bits in hex.
fn write_setpoint<W: Write>(out: &mut W, scene: u32, k: usize, s: &Setpoint) -> core::fmt::Result {
    let mut line = Line::new(b"TICK");
    line.decimal(scene);
    line.decimal(k as u32);
    line.hex(s.t.to_bits());
    for v in s.pose.position.iter().chain(s.pose.orientation.iter()) {
        line.hex(v.to_bits());
    }
    line.hex(s.gripper.to_bits());
    line.decimal(u32::from(s.segment));
    line.finish(out)
}

fn ticks<K: Markers, W: Write, const N: usize, const M: usize, const S: usize>(
    out: &mut W,
    adapted: &Adapted<'_, N, M, S>,
    scene: u32,
    duration: f32,
    fnv: &mut Fnv,
) -> Result<(), RunError> {
    let mut cursor = Cursor::default();
    for k in 0..TICKS {
        let t = tick_time(k, TICKS_PER_GROUP, GROUPS, duration);
        if k % TICKS_PER_GROUP == 0 {
            // Bring the cursor to the group (unmeasured): a control loop arrives
            // there tick by tick.
            adapted.setpoint_at(&mut cursor, t - TICK_DT)?;
        }
        K::begin(Region::Tick);
        let s = measured_tick(adapted, &mut cursor, t);
        K::end(Region::Tick);
        let s = s?;
        fnv.setpoint(&s);
        write_setpoint(out, scene, k, &s)?;
    }
    Ok(())
}

/// [`SCALED_TICKS`] time-scaled ticks of `adapted` from rest, within its
/// demonstration's peaks capped by [`PANDA_CAPS`] at 1 kHz, as the device streams
/// them to a Panda; each one measured and written as a `TICK` line of scene
/// [`SCALED_SCENE`].
fn scaled_ticks<K: Markers, W: Write, const N: usize, const M: usize, const S: usize>(
    out: &mut W,
    adapted: &Adapted<'_, N, M, S>,
    fnv: &mut Fnv,
) -> Result<(), RunError> {
    let program = adapted.program();
    let limits = TimeLimits::from_demonstration(program, 1.0 / TICK_DT)
        .map_err(scale_error)?
        .capped_by(&PANDA_CAPS);
    let mut scaler = TimeScaler::<LOOKAHEAD>::new(&limits, 1.0 / TICK_DT).map_err(scale_error)?;
    scaler
        .prime(program, adapted.adaptation())
        .map_err(scale_error)?;
    for k in 0..SCALED_TICKS {
        K::begin(Region::Scaled);
        let tick = measured_scaled_tick(&mut scaler, program, adapted.adaptation());
        K::end(Region::Scaled);
        let tick = tick.map_err(scale_error)?;
        fnv.setpoint(&tick.setpoint);
        write_setpoint(out, SCALED_SCENE, k, &tick.setpoint)?;
        if tick.status == ScaleStatus::Finished {
            break;
        }
    }
    Ok(())
}

/// Bit patterns [`write_sqrt_check`] takes: every `SQRT_STRIDE`-th of the 2^32.
pub const SQRT_STRIDE: u32 = 196_613;

/// `SQRT values checksum`: the FNV-1a checksum of `teachonce_core::math::sqrt` over
/// every [`SQRT_STRIDE`]-th bit pattern (both signs, zeros, subnormals, infinities,
/// NaNs), so that the device's square root (`vsqrt.f32` on the Cortex-M4F) is
/// compared bit for bit with the host's (libm). A NaN counts as one value: its sign
/// and payload are the target's (x86-64 makes `sqrt(-1)` negative, Arm positive).
pub fn write_sqrt_check<W: Write>(out: &mut W) -> core::fmt::Result {
    let mut fnv = Fnv::default();
    let mut values = 0u32;
    for k in 0..=u32::MAX / SQRT_STRIDE {
        let root = teachonce_core::math::sqrt(f32::from_bits(k * SQRT_STRIDE));
        fnv.word(if root.is_nan() { f32::NAN } else { root }.to_bits());
        values += 1;
    }
    writeln!(out, "SQRT {values} {:08x}", fnv.0)
}

/// The device workload: generate the 2,000-sample, 8-frame demonstration into `demo`,
/// learn `program` from it, adapt to scene 1, run [`TICKS`] ticks, re-adapt to
/// scene 2, run [`TICKS`] ticks; every result goes to `out`. Returns the checksum
/// of all tick setpoints.
pub fn run<K: Markers, W: Write>(
    out: &mut W,
    demo: &mut [DemoSample; SAMPLES],
    program: &mut DeviceProgram,
) -> Result<u32, RunError> {
    write_sizes(out)?;
    write_sqrt_check(out)?;
    K::begin(Region::Empty);
    K::end(Region::Empty);

    let mut objects: [SceneObject; OBJECTS] = core::array::from_fn(|i| object(i, OBJECTS, 0));
    K::begin(Region::Generate);
    demo_into(&objects, demo);
    K::end(Region::Generate);

    K::begin(Region::Learn);
    let learned = measured_learn(demo, &objects, program);
    K::end(Region::Learn);
    learned?;
    writeln!(
        out,
        "LEARN samples={} frames={} segments={}",
        program.samples().len(),
        program.frames().len(),
        program.segments().len()
    )?;
    for (k, seg) in program.segments().iter().enumerate() {
        let (kind, a, b) = match seg.kind {
            SegmentKind::Object { frame } => ("object", frame, frame),
            SegmentKind::Transfer { from, to } => ("transfer", from, to),
        };
        writeln!(
            out,
            "SEG {k} {kind} {a} {b} {} {} {} {}",
            seg.first, seg.last, seg.reach_first, seg.reach_last
        )?;
    }
    for (i, f) in program.frames().iter().enumerate() {
        writeln!(
            out,
            "FRAME {i} {} {:08x} {:08x}",
            f.name,
            f.d_max.to_bits(),
            f.d_blend.to_bits()
        )?;
    }

    write_learned(out, program)?;

    let config = AdaptConfig::default();
    let duration = program.duration();
    let mut fnv = Fnv::default();

    objects_into(1, &mut objects);
    let start1 = start(1);
    K::begin(Region::Adapt);
    let adapted = measured_adapt(program, &start1, &objects, &config);
    K::end(Region::Adapt);
    let mut adapted = adapted?;
    let r = adapted.report();
    writeln!(
        out,
        "ADAPT 1 moved={} squashed={} limited={}",
        r.moved_frames, r.squashed_transfers, r.limited_windows
    )?;
    ticks::<K, W, SAMPLES, FRAMES, SEGMENTS>(out, &adapted, 1, duration, &mut fnv)?;
    scaled_ticks::<K, W, SAMPLES, FRAMES, SEGMENTS>(out, &adapted, &mut fnv)?;

    objects_into(2, &mut objects);
    let start2 = start(2);
    K::begin(Region::Readapt);
    let readapted = measured_readapt(&mut adapted, &start2, &objects);
    K::end(Region::Readapt);
    let r = readapted?;
    writeln!(
        out,
        "ADAPT 2 moved={} squashed={} limited={}",
        r.moved_frames, r.squashed_transfers, r.limited_windows
    )?;
    ticks::<K, W, SAMPLES, FRAMES, SEGMENTS>(out, &adapted, 2, duration, &mut fnv)?;

    fec_frames::<K, W>(out)?;
    writeln!(out, "CHECKSUM {:08x}", fnv.0)?;
    Ok(fnv.0)
}
