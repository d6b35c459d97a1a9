//! The device client: the host side of the device link that `push` and `run` use.
//!
//! The protocol, framing and reliable delivery are the core's (`teachonce_core::wire`,
//! `serial`, `can`, `link`): the same code runs on the device. This module adds the
//! transports (a serial tty in raw mode, TCP, CAN on the simulator's bus or on
//! SocketCAN), a [`Session`] (hello, request/reply with retransmission, events), the
//! upload and run procedures, and the link flags ([`LinkArgs`]) with one-line errors.

use std::collections::{BTreeSet, VecDeque};
use std::fs::{File, OpenOptions};
use std::io::{self, Read, Write};
use std::net::TcpStream;
use std::os::fd::{AsFd, AsRawFd};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use embedded_can::Frame;
use teachonce_core::can::{
    decode_record, encode_record, reply_id, request_id, CanFrame, FrameFormat, Reassembler,
    Segmenter, RECORD_LEN,
};
use teachonce_core::checksum::crc32;
use teachonce_core::device::program_tag;
use teachonce_core::device::session::{open_to_anyone, seal};
use teachonce_core::link::{Instant, LinkError, Received, Requester};
use teachonce_core::serial::{encode_frame, max_frame_len, FrameAccumulator, MAX_FRAME};
use teachonce_core::wire::{
    AdaptFault, BehaviorTag, DeviceInfo, Event, ProgramInfo, ProgramKind, Refusal, Reply, Request,
    RunState, SceneUpdate, Status, Telemetry, UploadHeader, WireObject, MAX_CHUNK, MAX_DATAGRAM,
    MAX_OBJECTS, PROTOCOL_VERSION, RECEIVE_WINDOW,
};
use teachonce_core::{AdaptConfig, Pose};

use crate::convert::{demo_samples, pose_f32, scene_objects};
use crate::error::{CliError, CliResult};
use crate::format::demo_csv::read_demo;
use crate::format::program_file::{compact_bytes, empty_program, HostProgram};
use crate::format::scene::{read_scene, SceneFile};
use crate::rows::RowLog;

/// A datagram link to a device, with its clock.
pub trait Transport {
    /// Sends one datagram.
    fn send(&mut self, datagram: &[u8]) -> io::Result<()>;
    /// The next datagram that arrives before `deadline`, `None` at the deadline.
    fn recv(&mut self, deadline: Instant) -> io::Result<Option<Vec<u8>>>;
    /// Now on the transport's clock.
    fn now(&mut self) -> Instant;
    /// Where the device is, for messages (`serial /dev/ttyUSB0`).
    fn describe(&self) -> String;
    /// Whether a datagram is lost more often the longer it is: then an upload
    /// shrinks its chunks on loss. Not on a serial link, whose framing corrects
    /// corrupted bytes ([`teachonce_core::fec`]), so that a frame is lost (dropped,
    /// or a delimiter garbled) about as often whatever its length; a CAN transport
    /// sends a datagram in many frames, any of which a faulty bus may lose.
    fn loss_grows_with_length(&self) -> bool {
        false
    }
}

impl<T: Transport + ?Sized> Transport for Box<T> {
    fn send(&mut self, datagram: &[u8]) -> io::Result<()> {
        (**self).send(datagram)
    }
    fn recv(&mut self, deadline: Instant) -> io::Result<Option<Vec<u8>>> {
        (**self).recv(deadline)
    }
    fn now(&mut self) -> Instant {
        (**self).now()
    }
    fn describe(&self) -> String {
        (**self).describe()
    }
    fn loss_grows_with_length(&self) -> bool {
        (**self).loss_grows_with_length()
    }
}

/// Wall clock since `epoch` as an [`Instant`].
fn wall(epoch: &std::time::Instant) -> Instant {
    Instant::from_micros(epoch.elapsed().as_micros() as u64)
}

fn wait_readable(fd: impl AsFd, timeout: Duration) -> io::Result<bool> {
    use nix::poll::{poll, PollFd, PollFlags, PollTimeout};
    let ms = timeout.as_millis().min(u128::from(u16::MAX)) as u16;
    let mut fds = [PollFd::new(fd.as_fd(), PollFlags::POLLIN)];
    match poll(&mut fds, PollTimeout::from(ms)) {
        Ok(n) => Ok(n > 0),
        Err(nix::errno::Errno::EINTR) => Ok(false),
        Err(e) => Err(io::Error::from(e)),
    }
}

/// COBS frames on a byte stream: a serial tty or a TCP connection.
pub struct StreamTransport<S: Read + Write + AsFd> {
    stream: S,
    acc: Box<FrameAccumulator<MAX_FRAME>>,
    inbox: VecDeque<Vec<u8>>,
    epoch: std::time::Instant,
    what: String,
}

impl<S: Read + Write + AsFd> StreamTransport<S> {
    /// Frames on `stream`, described as `what` in messages.
    pub fn new(stream: S, what: String) -> Self {
        StreamTransport {
            stream,
            acc: Box::new(FrameAccumulator::new()),
            inbox: VecDeque::new(),
            epoch: std::time::Instant::now(),
            what,
        }
    }
}

impl<S: Read + Write + AsFd> Transport for StreamTransport<S> {
    fn send(&mut self, datagram: &[u8]) -> io::Result<()> {
        let mut frame = vec![0u8; max_frame_len(datagram.len())];
        let n = encode_frame(datagram, &mut frame)
            .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e.to_string()))?;
        // A leading delimiter ends any garbage the device may hold.
        self.stream.write_all(&[0])?;
        self.stream.write_all(&frame[..n])?;
        self.stream.flush()
    }

    fn recv(&mut self, deadline: Instant) -> io::Result<Option<Vec<u8>>> {
        let mut buf = [0u8; 4096];
        loop {
            if let Some(d) = self.inbox.pop_front() {
                return Ok(Some(d));
            }
            let now = wall(&self.epoch);
            if now >= deadline {
                return Ok(None);
            }
            if !wait_readable(&self.stream, deadline.since(now))? {
                continue;
            }
            let n = match self.stream.read(&mut buf) {
                Ok(0) => {
                    return Err(io::Error::new(
                        io::ErrorKind::UnexpectedEof,
                        "the other end closed the connection",
                    ))
                }
                Ok(n) => n,
                Err(e)
                    if e.kind() == io::ErrorKind::Interrupted
                        || e.kind() == io::ErrorKind::WouldBlock =>
                {
                    continue
                }
                Err(e) => return Err(e),
            };
            let inbox = &mut self.inbox;
            // A frame dropped by the framing is a fault of the link: delivery retries.
            self.acc.feed_datagrams(&buf[..n], |datagram| {
                if let Ok(d) = datagram {
                    inbox.push_back(d.to_vec());
                }
            });
        }
    }

    fn now(&mut self) -> Instant {
        wall(&self.epoch)
    }

    fn describe(&self) -> String {
        self.what.clone()
    }
}

/// Opens a serial device (a tty or a pseudo-terminal) in raw mode, 8N1, at `baud`
/// (unchanged when `None`; a pseudo-terminal has no baud rate).
pub fn open_serial(path: &Path, baud: Option<u32>) -> io::Result<File> {
    use nix::sys::termios::{self, BaudRate, SetArg};
    let file = OpenOptions::new()
        .read(true)
        .write(true)
        .custom_flags(nix::libc::O_NOCTTY)
        .open(path)?;
    let mut t = termios::tcgetattr(&file).map_err(io::Error::from)?;
    termios::cfmakeraw(&mut t);
    if let Some(b) = baud {
        let rate = match b {
            9600 => BaudRate::B9600,
            19200 => BaudRate::B19200,
            38400 => BaudRate::B38400,
            57600 => BaudRate::B57600,
            115_200 => BaudRate::B115200,
            230_400 => BaudRate::B230400,
            460_800 => BaudRate::B460800,
            921_600 => BaudRate::B921600,
            _ => {
                return Err(io::Error::new(
                    io::ErrorKind::InvalidInput,
                    format!("baud rate {b} is not supported (9600 ... 921600)"),
                ))
            }
        };
        termios::cfsetspeed(&mut t, rate).map_err(io::Error::from)?;
    }
    termios::tcsetattr(&file, SetArg::TCSANOW, &t).map_err(io::Error::from)?;
    let _ = file.as_raw_fd();
    Ok(file)
}

/// Frames on a CAN bus.
pub trait CanBus {
    /// Sends a frame.
    fn send_frame(&mut self, frame: &CanFrame) -> io::Result<()>;
    /// The next frame within `timeout`.
    fn recv_frame(&mut self, timeout: Duration) -> io::Result<Option<CanFrame>>;
}

/// The simulator's CAN bus: frame records on a TCP connection.
pub struct SimCanBus {
    stream: TcpStream,
    partial: Vec<u8>,
}

impl SimCanBus {
    /// Connects to the simulator's bus at `addr`.
    pub fn connect(addr: &str) -> io::Result<Self> {
        let stream = TcpStream::connect(addr)?;
        stream.set_nodelay(true)?;
        Ok(SimCanBus {
            stream,
            partial: Vec::new(),
        })
    }
}

impl CanBus for SimCanBus {
    fn send_frame(&mut self, frame: &CanFrame) -> io::Result<()> {
        self.stream.write_all(&encode_record(frame))
    }

    fn recv_frame(&mut self, timeout: Duration) -> io::Result<Option<CanFrame>> {
        loop {
            if self.partial.len() >= RECORD_LEN {
                let record: [u8; RECORD_LEN] = self.partial[..RECORD_LEN]
                    .try_into()
                    .unwrap_or([0; RECORD_LEN]);
                self.partial.drain(..RECORD_LEN);
                if let Some(f) = decode_record(&record) {
                    return Ok(Some(f));
                }
                continue;
            }
            if !wait_readable(&self.stream, timeout)? {
                return Ok(None);
            }
            let mut buf = [0u8; 4096];
            match self.stream.read(&mut buf) {
                Ok(0) => {
                    return Err(io::Error::new(
                        io::ErrorKind::UnexpectedEof,
                        "the simulated bus closed the connection",
                    ))
                }
                Ok(n) => self.partial.extend_from_slice(&buf[..n]),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
    }
}

/// A SocketCAN interface (classic frames; Linux only).
#[cfg(target_os = "linux")]
pub struct SocketCanBus {
    socket: socketcan::CanSocket,
}

#[cfg(target_os = "linux")]
impl SocketCanBus {
    /// Opens interface `iface` (e.g. `can0`).
    pub fn open(iface: &str) -> io::Result<Self> {
        use socketcan::Socket;
        Ok(SocketCanBus {
            socket: socketcan::CanSocket::open(iface)?,
        })
    }
}

#[cfg(target_os = "linux")]
impl CanBus for SocketCanBus {
    fn send_frame(&mut self, frame: &CanFrame) -> io::Result<()> {
        use socketcan::Socket;
        let f = <socketcan::CanFrame as Frame>::new(frame.id(), frame.data()).ok_or_else(|| {
            io::Error::new(
                io::ErrorKind::InvalidInput,
                "SocketCAN carries classic frames only here; drop --fd",
            )
        })?;
        self.socket.write_frame(&f)
    }

    fn recv_frame(&mut self, timeout: Duration) -> io::Result<Option<CanFrame>> {
        use socketcan::Socket;
        match self.socket.read_frame_timeout(timeout) {
            Ok(f) => Ok(CanFrame::new(f.id(), f.data())),
            Err(e)
                if e.kind() == io::ErrorKind::WouldBlock || e.kind() == io::ErrorKind::TimedOut =>
            {
                Ok(None)
            }
            Err(e) => Err(e),
        }
    }
}

/// Datagrams segmented on a CAN bus to node `node`.
pub struct CanTransport<B: CanBus> {
    bus: B,
    segmenter: Box<Segmenter>,
    rx: Box<Reassembler<MAX_DATAGRAM>>,
    epoch: std::time::Instant,
    what: String,
}

impl<B: CanBus> CanTransport<B> {
    /// Talks to node `node` with `format` frames.
    pub fn new(bus: B, node: u8, format: FrameFormat, what: String) -> Self {
        CanTransport {
            bus,
            segmenter: Box::new(Segmenter::new(request_id(node), format)),
            rx: Box::new(Reassembler::new(reply_id(node), Duration::from_millis(100))),
            epoch: std::time::Instant::now(),
            what,
        }
    }
}

impl<B: CanBus> Transport for CanTransport<B> {
    fn loss_grows_with_length(&self) -> bool {
        true
    }

    fn send(&mut self, datagram: &[u8]) -> io::Result<()> {
        self.segmenter
            .load(datagram)
            .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, format!("{e:?}")))?;
        while let Some(f) = self.segmenter.next_frame::<CanFrame>() {
            let f = f.map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, format!("{e:?}")))?;
            self.bus.send_frame(&f)?;
        }
        Ok(())
    }

    fn recv(&mut self, deadline: Instant) -> io::Result<Option<Vec<u8>>> {
        loop {
            let now = wall(&self.epoch);
            if now >= deadline {
                return Ok(None);
            }
            let Some(frame) = self.bus.recv_frame(deadline.since(now))? else {
                continue;
            };
            let now = wall(&self.epoch);
            if let Some(Ok(d)) = self.rx.push(now, &frame) {
                return Ok(Some(d.to_vec()));
            }
        }
    }

    fn now(&mut self) -> Instant {
        wall(&self.epoch)
    }

    fn describe(&self) -> String {
        self.what.clone()
    }
}

/// Why talking to a device failed. Display is one line: what, where, and the fix.
#[derive(Debug)]
pub enum DeviceError {
    /// The transport failed.
    Io {
        /// Where (`serial /dev/ttyUSB0`).
        place: String,
        /// What was being done.
        what: String,
        /// The error.
        error: io::Error,
    },
    /// No reply.
    Timeout {
        /// Where.
        place: String,
        /// The request.
        what: String,
        /// Transmissions.
        tries: u8,
        /// The largest retransmission timeout.
        timeout: Duration,
    },
    /// The device refused.
    Refused {
        /// Where.
        place: String,
        /// The request.
        what: String,
        /// Why.
        refusal: Refusal,
    },
    /// The device answered something unexpected.
    Protocol {
        /// Where.
        place: String,
        /// What.
        what: String,
    },
}

impl std::fmt::Display for DeviceError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DeviceError::Io { place, what, error } => write!(
                f,
                "{place}: {what}: {error}; fix: check the port or address and that the device (or teachonce-firmware-sim) is running"
            ),
            DeviceError::Timeout {
                place,
                what,
                tries,
                timeout,
            } => write!(
                f,
                "{place}: no reply to {what} after {tries} tries (timeouts from the measured round trips, at most {} ms); fix: check the cable, the port and the baud rate, and that the device runs teachonce firmware (or raise --timeout-ms or --tries)",
                timeout.as_millis()
            ),
            DeviceError::Refused {
                place,
                what,
                refusal,
            } => write!(f, "{place}: the device refused {what}: {refusal}; fix: {}", fix_for(refusal)),
            DeviceError::Protocol { place, what } => write!(
                f,
                "{place}: {what}; fix: update the firmware or teachonce so that both speak protocol version {PROTOCOL_VERSION}"
            ),
        }
    }
}

impl std::error::Error for DeviceError {}

/// The fix for limits outside their ranges (`Refusal::BadLimits`, and `teachonce
/// limits` before it sends them).
pub const LIMITS_FIX: &str =
    "give a value within the range (teachonce robots lists real arms' limits)";

fn fix_for(r: &Refusal) -> &'static str {
    match r {
        Refusal::VersionMismatch { .. } => {
            "use the teachonce release that matches the device's firmware, or update the firmware"
        }
        Refusal::BadSlot { .. } => "choose a slot the device has with --slot",
        Refusal::TooLarge { .. } | Refusal::TooManySamples { .. } => {
            "downsample the demonstration (e.g. keep every second row) and learn again"
        }
        Refusal::TooManyFrames { .. } => "remove objects the task does not use and learn again",
        Refusal::TooManySegments { .. } => "smooth the recording or learn with a larger --d-max",
        Refusal::SignatureRequired | Refusal::BadSignature => {
            "sign with the device's key: --key FILE"
        }
        Refusal::Unauthenticated | Refusal::BadTag | Refusal::NoSession => {
            "pass the device's key: --key FILE"
        }
        Refusal::Replayed { .. } => "retry (another client may be using the session)",
        Refusal::Rollback { .. } => {
            "push with a higher --version, or pass --allow-rollback to install an older one on purpose"
        }
        Refusal::TooSoon { .. } => "wait a moment and push again",
        Refusal::EmptySlot { .. } => "push a program into that slot first (teachonce push)",
        Refusal::NameTaken { .. } => {
            "choose another --name, or push into the slot that holds the name"
        }
        Refusal::Busy { .. } => "stop the motion first, or wait for it to end",
        Refusal::Limit { .. } => {
            "move the objects into the workspace, or raise the device's limits"
        }
        Refusal::Adapt {
            fault: AdaptFault::SamplesTooDense { .. },
        } => {
            "learn from the recording resampled to at most a quarter of the device's control rate (250 Hz at 1 kHz, e.g. every 4th row of a 1 kHz log)"
        }
        Refusal::Adapt {
            fault: AdaptFault::CannotSlowInTime { .. },
        } => "send the scene update earlier in the motion, or move the object less",
        Refusal::Adapt { .. } => "check the scene file against the program (teachonce inspect)",
        Refusal::CrcMismatch { .. } | Refusal::BadProgram { .. } => {
            "push the program again; if it persists, learn it again"
        }
        Refusal::Flash { .. } => "the device's flash failed: retry, then service the device",
        Refusal::NotABehavior { .. } => {
            "push the program again with --name NAME to keep it as a behavior"
        }
        Refusal::TooManyBehaviors { .. } => "request at most 8 behaviors in one run",
        Refusal::TimelineOrder { .. } | Refusal::TimelineFull { .. } => {
            "sort the timeline by time and keep at most 4 entries after t = 0"
        }
        Refusal::NotController => {
            "use the station that controls the device, or wait until it disconnects"
        }
        Refusal::BadLimits { .. } => LIMITS_FIX,
        Refusal::TooLong { .. } => {
            "raise the device's speed and acceleration limits (teachonce limits), or shorten the program"
        }
        _ => "retry; if it persists, power-cycle the device",
    }
}

/// Request names for messages.
fn request_name(r: &Request) -> &'static str {
    match r {
        Request::Hello { .. } => "hello",
        Request::Status => "status",
        Request::SlotInfo { .. } => "slot-info",
        Request::BeginUpload(_) => "the upload",
        Request::Chunk { .. } => "a program chunk",
        Request::Commit => "the commit",
        Request::AbortUpload => "abort",
        Request::Scene(_) => "the scene",
        Request::SceneAt { .. } => "a scheduled scene",
        Request::Start { .. } => "the start",
        Request::Pause => "pause",
        Request::Resume => "resume",
        Request::Stop => "stop",
        Request::SetLimits(_) => "set-limits",
        Request::GetLimits => "get-limits",
        Request::OpenSession => "open-session",
        Request::Authenticated { .. } => "an authenticated request",
        Request::Heartbeat => "the heartbeat",
        Request::QueueBehavior { .. } => "queue-behavior",
        Request::CancelBehavior { .. } => "cancel-behavior",
        Request::StartBehaviors { .. } => "start-behaviors",
        Request::Rows { .. } => "a rows request",
    }
}

/// Transmissions of the hello at most: a device that is not there is reported
/// after these (a few seconds), not after `--tries`.
const HELLO_TRIES: u8 = 8;
/// How often an authenticated request refused as a replay (another client of the
/// session took its counter first) goes again with a fresh counter.
const REPLAY_RETRIES: u8 = 4;

/// A conversation with one device.
pub struct Session<T: Transport> {
    /// The transport.
    pub transport: T,
    requester: Box<Requester<MAX_REQUESTS>>,
    /// What the device said in its hello.
    pub info: DeviceInfo,
    events: VecDeque<Event>,
    /// Requests put in flight with [`Session::send`] whose replies are awaited.
    awaited: BTreeSet<u16>,
    /// Their replies, as they came while another request was waited for.
    replies: VecDeque<(u16, Reply)>,
    timeout: Duration,
    /// Copies of each retransmission (more than 1 while an upload's window waits
    /// on its lost chunks and the link would idle).
    copies: usize,
    auth: Option<Auth>,
    /// Set (by a signal handler) to stop a motion [`execute`] is following: it sends
    /// `Stop` and returns an error.
    pub interrupt: Option<Arc<AtomicBool>>,
    /// While a motion runs: a heartbeat every period, and when the next is due.
    keepalive: Option<(Duration, Instant)>,
}

/// The key and the freshness values of an authenticated session.
struct Auth {
    key: Vec<u8>,
    nonce: u32,
    counter: u32,
}

impl<T: Transport> Session<T> {
    /// Says hello; refuses a device of another protocol version.
    pub fn connect(transport: T, timeout: Duration, tries: u8) -> Result<Self, DeviceError> {
        let mut s = Self::unintroduced(transport, timeout, tries);
        s.hello()?;
        Ok(s)
    }

    /// A session that has not said hello yet: for a request that every device takes
    /// before one (`Stop`, which must not wait for a hello that may fail).
    pub fn unintroduced(mut transport: T, timeout: Duration, tries: u8) -> Self {
        let seed = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(1, |d| d.subsec_nanos() ^ d.as_secs() as u32);
        let first = (seed ^ (seed >> 16) ^ std::process::id()) as u16;
        let _ = transport.now();
        Session {
            transport,
            requester: Box::new(Requester::new(first, timeout, tries)),
            info: DeviceInfo {
                max_chunk: 0,
                slots: 0,
                max_samples: 0,
                max_frames: 0,
                max_segments: 0,
                max_program_bytes: 0,
                control_rate_hz: 0,
                keyed: false,
            },
            events: VecDeque::new(),
            awaited: BTreeSet::new(),
            replies: VecDeque::new(),
            timeout,
            copies: 1,
            auth: None,
            interrupt: None,
            keepalive: None,
        }
    }

    /// Says hello (the device's capacities); refuses a device of another protocol
    /// version.
    pub fn hello(&mut self) -> Result<(), DeviceError> {
        // A device that is not there is reported after a few tries, not all.
        let tries = self.requester.max_tries();
        self.requester.set_max_tries(tries.min(HELLO_TRIES));
        let hello = self.call(Request::Hello {
            version: PROTOCOL_VERSION,
        });
        self.requester.set_max_tries(tries);
        match hello? {
            Reply::Hello { version, info } if version == PROTOCOL_VERSION => self.info = info,
            Reply::Hello { version, .. } => {
                return Err(DeviceError::Protocol {
                    place: self.transport.describe(),
                    what: format!("the device speaks protocol version {version}, this teachonce {PROTOCOL_VERSION}"),
                })
            }
            other => return Err(self.unexpected("hello", &other)),
        }
        Ok(())
    }

    fn unexpected(&self, what: &str, reply: &Reply) -> DeviceError {
        DeviceError::Protocol {
            place: self.transport.describe(),
            what: format!("unexpected reply to {what}: {reply:?}"),
        }
    }

    /// From now on sends every request a keyed device takes only authenticated with
    /// `key`, in the device's session (its nonce and next counter, asked for here).
    pub fn authenticate(&mut self, key: &[u8]) -> Result<(), DeviceError> {
        match self.call(Request::OpenSession)? {
            Reply::Session { nonce, counter } => {
                self.auth = Some(Auth {
                    key: key.to_vec(),
                    nonce,
                    counter,
                });
                Ok(())
            }
            other => Err(self.unexpected("open-session", &other)),
        }
    }

    /// Whether requests are authenticated.
    pub fn authenticated(&self) -> bool {
        self.auth.is_some()
    }

    /// `request` as it goes out: sealed with the next counter when authenticated.
    fn outgoing(&mut self, request: Request) -> Result<Request, DeviceError> {
        let Some(auth) = self.auth.as_mut() else {
            return Ok(request);
        };
        if open_to_anyone(&request) {
            return Ok(request);
        }
        auth.counter = auth.counter.wrapping_add(1);
        let what = request_name(&request);
        seal(&auth.key, auth.nonce, auth.counter, &request).ok_or_else(|| DeviceError::Protocol {
            place: self.transport.describe(),
            what: format!("{what} is too large to authenticate"),
        })
    }

    /// From now on sends a heartbeat every `period` (`None`: no more) whatever the
    /// session waits for, a blocking call's retransmissions included: each is a new
    /// request sent once, never retransmitted (a retransmission answered from the
    /// device's reply cache would not feed its watchdog), so under loss the device
    /// misses a heartbeat only when all of its timeout's heartbeats are lost.
    pub fn keep_alive(&mut self, period: Option<Duration>) {
        let now = self.transport.now();
        self.keepalive = period.map(|p| (p, now.plus(p)));
    }

    /// Sends the heartbeat if one is due.
    fn heartbeat_if_due(&mut self) -> Result<(), DeviceError> {
        let Some((period, next)) = self.keepalive else {
            return Ok(());
        };
        let now = self.transport.now();
        if now < next {
            return Ok(());
        }
        self.keepalive = Some((period, now.plus(period)));
        let seq = self.send_request(Request::Heartbeat, Duration::ZERO)?;
        // Its reply, if any, is stale: nothing waits for it.
        self.requester.complete(seq);
        Ok(())
    }

    /// `deadline`, or the next heartbeat's time when that is earlier.
    fn until_heartbeat(&self, deadline: Instant) -> Instant {
        self.keepalive
            .map_or(deadline, |(_, next)| next.min(deadline))
    }

    /// Retransmissions so far.
    pub fn retries(&self) -> u32 {
        self.requester.retransmissions()
    }

    /// Sends `request` and waits for its reply (a refusal is an error).
    pub fn call(&mut self, request: Request) -> Result<Reply, DeviceError> {
        self.call_with_timeout(request, Duration::ZERO)
    }

    /// [`Session::call`] with this request's own retransmission timeout (zero: the
    /// timer's; a commit verifies the whole program on the device).
    pub fn call_with_timeout(
        &mut self,
        request: Request,
        timeout: Duration,
    ) -> Result<Reply, DeviceError> {
        let what = request_name(&request);
        let again = (self.auth.is_some() && !open_to_anyone(&request)).then(|| request.clone());
        let mut seq = self.send_request(request, timeout)?;
        let mut refreshed = 0;
        loop {
            match self.pump(what)? {
                // Another client of the session took this counter first: nothing
                // was done; the request goes again above the device's highest.
                Some((s, Reply::Nak(Refusal::Replayed { highest, .. }), _))
                    if s == seq && refreshed < REPLAY_RETRIES && again.is_some() =>
                {
                    refreshed += 1;
                    if let Some(auth) = self.auth.as_mut() {
                        auth.counter = auth.counter.max(highest);
                    }
                    if let Some(request) = again.clone() {
                        seq = self.send_request(request, timeout)?;
                    }
                }
                Some((s, Reply::Nak(refusal), _)) if s == seq => {
                    return Err(DeviceError::Refused {
                        place: self.transport.describe(),
                        what: what.into(),
                        refusal,
                    })
                }
                Some((s, reply, _)) if s == seq => return Ok(reply),
                Some((s, reply, _)) if self.awaited.contains(&s) => {
                    self.replies.push_back((s, reply));
                }
                _ => {}
            }
        }
    }

    /// Puts `request` in flight without waiting for its reply: it comes from
    /// [`Session::next_incoming`] (retransmitted as [`Session::call`]'s are); its
    /// sequence number.
    pub fn send(&mut self, request: Request) -> Result<u16, DeviceError> {
        let seq = self.send_request(request, Duration::ZERO)?;
        self.awaited.insert(seq);
        Ok(seq)
    }

    /// The next event, or reply to a request of [`Session::send`], before
    /// `deadline`; retransmits those requests meanwhile (`what` names them in the
    /// timeout error).
    pub fn next_incoming(
        &mut self,
        deadline: Instant,
        what: &str,
    ) -> Result<Option<Incoming>, DeviceError> {
        loop {
            if let Some(e) = self.events.pop_front() {
                return Ok(Some(Incoming::Event(e)));
            }
            if let Some((seq, reply)) = self.replies.pop_front() {
                self.awaited.remove(&seq);
                return Ok(Some(Incoming::Reply(seq, reply)));
            }
            if self.awaited.is_empty() {
                return Ok(self.next_event(deadline)?.map(Incoming::Event));
            }
            if self.transport.now() >= deadline {
                return Ok(None);
            }
            if let Some((seq, reply, _)) = self.pump_until(what, Some(deadline))? {
                if self.awaited.remove(&seq) {
                    return Ok(Some(Incoming::Reply(seq, reply)));
                }
            }
        }
    }

    /// Puts `request` in flight, sealed with its own counter when authenticated (so
    /// a window of requests carries counters in order); its sequence number.
    fn send_request(&mut self, request: Request, timeout: Duration) -> Result<u16, DeviceError> {
        let what = request_name(&request);
        let request = self.outgoing(request)?;
        let now = self.transport.now();
        let datagram = self
            .requester
            .send_with_timeout(now, request, timeout)
            .map_err(|e| DeviceError::Protocol {
                place: self.transport.describe(),
                what: format!("{what}: {e}"),
            })?
            .to_vec();
        let seq =
            teachonce_core::wire::decode_datagram::<teachonce_core::wire::ToDevice>(&datagram)
                .map_or(0, |m| m.seq);
        self.send_datagram(&datagram, what)?;
        Ok(seq)
    }

    fn send_datagram(&mut self, datagram: &[u8], what: &str) -> Result<(), DeviceError> {
        self.transport
            .send(datagram)
            .map_err(|error| DeviceError::Io {
                place: self.transport.describe(),
                what: format!("sending {what}"),
                error,
            })
    }

    /// One step of the link: the next reply that arrives before the next
    /// retransmission deadline (`(seq, reply, sent)`, see [`Received::Reply`]), or
    /// `None` after sending the retransmissions due; events are queued. `what` names
    /// the requests in flight in errors.
    fn pump(&mut self, what: &str) -> Result<Option<(u16, Reply, u32)>, DeviceError> {
        self.pump_until(what, None)
    }

    /// [`Session::pump`], waiting until `cap` at most.
    fn pump_until(
        &mut self,
        what: &str,
        cap: Option<Instant>,
    ) -> Result<Option<(u16, Reply, u32)>, DeviceError> {
        self.heartbeat_if_due()?;
        let now = self.transport.now();
        let due = self.requester.poll_at().unwrap_or(now);
        let deadline = self.until_heartbeat(cap.map_or(due, |cap| due.min(cap)));
        let got = self
            .transport
            .recv(deadline)
            .map_err(|error| DeviceError::Io {
                place: self.transport.describe(),
                what: format!("waiting for the reply to {what}"),
                error,
            })?;
        if let Some(d) = got {
            let now = self.transport.now();
            match self.requester.receive(now, &d) {
                Received::Reply { seq, reply, sent } => return Ok(Some((seq, reply, sent))),
                Received::Event(e) => self.events.push_back(e),
                Received::Stale { .. } | Received::Bad(_) => {}
            }
            return Ok(None);
        }
        let now = self.transport.now();
        loop {
            match self.requester.poll(now) {
                Ok(Some(again)) => {
                    let again = again.to_vec();
                    for _ in 0..self.copies {
                        self.send_datagram(&again, what)?;
                    }
                }
                Ok(None) => return Ok(None),
                Err(LinkError::Timeout { tries, .. }) => {
                    return Err(DeviceError::Timeout {
                        place: self.transport.describe(),
                        what: what.into(),
                        tries,
                        timeout: self.timeout,
                    })
                }
                Err(e) => {
                    return Err(DeviceError::Protocol {
                        place: self.transport.describe(),
                        what: format!("{what}: {e}"),
                    })
                }
            }
        }
    }

    /// The next event before `deadline` (events that came with replies first).
    pub fn next_event(&mut self, deadline: Instant) -> Result<Option<Event>, DeviceError> {
        if let Some(e) = self.events.pop_front() {
            return Ok(Some(e));
        }
        loop {
            self.heartbeat_if_due()?;
            if self.transport.now() >= deadline {
                return Ok(None);
            }
            let place = self.transport.describe();
            let got = self
                .transport
                .recv(self.until_heartbeat(deadline))
                .map_err(|error| DeviceError::Io {
                    place,
                    what: "waiting for telemetry".into(),
                    error,
                })?;
            match got {
                None => {}
                Some(d) => {
                    let now = self.transport.now();
                    if let Received::Event(e) = self.requester.receive(now, &d) {
                        return Ok(Some(e));
                    }
                }
            }
        }
    }

    /// What `slot` holds.
    pub fn slot_info(&mut self, slot: u8) -> Result<Option<ProgramInfo>, DeviceError> {
        match self.call(Request::SlotInfo { slot })? {
            Reply::SlotInfo(info) => Ok(info),
            other => Err(self.unexpected("slot-info", &other)),
        }
    }

    /// The device's status.
    pub fn status(&mut self) -> Result<Status, DeviceError> {
        match self.call(Request::Status)? {
            Reply::Status(s) => Ok(s),
            other => Err(self.unexpected("status", &other)),
        }
    }
}

/// What [`Session::next_incoming`] gives.
#[derive(Clone, Debug)]
pub enum Incoming {
    /// An event.
    Event(Event),
    /// The reply to the request [`Session::send`] numbered so.
    Reply(u16, Reply),
}

/// What to upload.
#[derive(Clone, Debug)]
pub struct UploadPlan {
    /// Program or trajectory.
    pub kind: ProgramKind,
    /// The postcard encoding of the program.
    pub payload: Vec<u8>,
    /// Samples.
    pub samples: u32,
    /// Frames.
    pub frames: u16,
    /// Segments.
    pub segments: u16,
    /// The key to sign with (the tag binds the slot and the version, so it is made
    /// by [`upload`]).
    pub key: Option<Vec<u8>>,
    /// The behavior's name and priority (`None`: a plain program).
    pub behavior: Option<BehaviorTag>,
    /// The program's version (`None`: one above the slot's).
    pub version: Option<u32>,
    /// Install an older version on purpose.
    pub rollback: bool,
}

impl UploadPlan {
    /// The plan for `program` with its postcard bytes, signed with `key` if given
    /// (`None` for a key outside 16..=64 bytes).
    pub fn new(
        program: &HostProgram,
        payload: Vec<u8>,
        kind: ProgramKind,
        key: Option<&[u8]>,
    ) -> Option<Self> {
        if let Some(k) = key {
            teachonce_core::device::sign::key_from(k).ok()?;
        }
        Some(UploadPlan {
            kind,
            samples: program.samples().len() as u32,
            frames: program.frames().len() as u16,
            segments: program.segments().len() as u16,
            payload,
            key: key.map(<[u8]>::to_vec),
            behavior: None,
            version: None,
            rollback: false,
        })
    }
}

/// What an upload did.
#[derive(Clone, Debug, PartialEq)]
pub struct UploadReport {
    /// Program bytes.
    pub bytes: usize,
    /// Seconds on the transport's clock.
    pub seconds: f64,
    /// Retransmissions.
    pub retries: u32,
    /// The slot's commit sequence number.
    pub sequence: u32,
    /// CRC-32 of the bytes.
    pub crc: u32,
    /// The program's version.
    pub version: u32,
    /// Slots whose behaviors the device found contradictory with the one pushed.
    pub contradicts: Vec<u8>,
}

/// Smallest chunk while losses shrink it.
const MIN_CHUNK: usize = 16;
/// Bytes a chunk grows by each time one is stored without a retransmission.
const CHUNK_GROWTH: usize = 8;

/// Chunk bytes in flight at most: enough to keep the link busy between a chunk
/// and its reply, with room for the jitter; more would only wait in the link's
/// queue, lengthen the round trips the timer measures and delay the repair of a
/// lost chunk, which waits behind them. Four of the largest chunks: under 20 %
/// lost frames each way, with three the link idled for a timeout more often,
/// whenever all of them or their replies were lost (the 2,000-sample upload at
/// 115200 baud: x1.6-2.2 of its loss-free time with 1,536 bytes and the commit's
/// full timeout, x1.5-2.0 with 2,048 and a quarter of it).
const BYTES_IN_FLIGHT: usize = 2048;
/// Chunk bytes in flight at most where a datagram's loss grows with its length
/// ([`Transport::loss_grows_with_length`]: CAN), with first chunks of an eighth of
/// the largest: under 5 % lost frames, 2,048 bytes and a quarter took 153 s for
/// the 50 uploads of `hundred_uploads_with_faults_never_commit_a_corrupted_program`,
/// these 119 s.
const SEGMENTED_BYTES_IN_FLIGHT: usize = 768;
/// Requests in flight at most: the bytes in flight on CAN in the smallest chunks
/// (serial chunks do not shrink: at most 16 of 128 bytes).
const MAX_REQUESTS: usize = SEGMENTED_BYTES_IN_FLIGHT / MIN_CHUNK;

/// Copies of a retransmission at most while the window waits.
const MAX_COPIES: usize = 2;

/// A chunk of an upload's window.
struct WindowChunk {
    /// Its request while in flight; `None`: to be sent (again, as a new request).
    seq: Option<u16>,
    offset: usize,
    end: usize,
    stored: bool,
}

/// Uploads `plan` into `slot` and commits it.
///
/// Up to 2,048 chunk bytes (four of the largest chunks; 768 on CAN) are in flight, within the device's
/// [`RECEIVE_WINDOW`] from the first byte not known stored; every chunk's reply is
/// a selective acknowledgement of what the device holds ([`Reply::Stored`]), so a
/// chunk whose reply was lost is known stored from a later reply, and one sent
/// before an answered chunk and not held was lost and goes again at once; the timer
/// (RFC 6298) catches the rest. While the window waits on lost chunks, their
/// retransmissions go in copies (the link would idle). The chunks start at a
/// quarter of the largest (an eighth on CAN: the first round trips the timer
/// measures are short)
/// and grow by 8 bytes with each chunk stored. Where a datagram's loss grows with
/// its length ([`Transport::loss_grows_with_length`]: CAN) the size also adapts to
/// the losses: each retransmission takes a quarter off (so it settles where
/// `loss x size / 4 = 8`), and a chunk sent twice in vain that is larger than the
/// size now is cut into chunks of that size. On serial links it does not shrink:
/// the framing corrects corrupted bytes, and smaller chunks would only carry more
/// overhead.
pub fn upload<T: Transport>(
    session: &mut Session<T>,
    slot: u8,
    plan: &UploadPlan,
    mut progress: impl FnMut(usize, usize),
) -> Result<UploadReport, DeviceError> {
    let start = session.transport.now();
    let retries0 = session.retries();
    let crc = crc32(&plan.payload);
    let len = plan.payload.len();
    if let (Some(key), false) = (&plan.key, session.authenticated()) {
        session.authenticate(key)?;
    }
    let version = match plan.version {
        Some(v) => v,
        None => session
            .slot_info(slot)?
            .map_or(1, |info| info.version.saturating_add(1)),
    };
    let place = session.transport.describe();
    let tag = match &plan.key {
        Some(key) => Some(
            program_tag(key, plan.kind, slot, version, plan.rollback, &plan.payload).ok_or_else(
                || DeviceError::Protocol {
                    place: place.clone(),
                    what: "the key must be 16 to 64 bytes".into(),
                },
            )?,
        ),
        None => None,
    };
    let header = UploadHeader {
        slot,
        kind: plan.kind,
        len: len as u32,
        crc,
        samples: plan.samples,
        frames: plan.frames,
        segments: plan.segments,
        tag,
        behavior: plan.behavior.clone(),
        version,
        rollback: plan.rollback,
    };
    // Upload attempts are rate-limited on the device: wait as long as it says.
    loop {
        match session.call(Request::BeginUpload(header.clone())) {
            Err(DeviceError::Refused {
                refusal: Refusal::TooSoon { retry_ms },
                ..
            }) => std::thread::sleep(Duration::from_millis(u64::from(retry_ms.max(1)))),
            other => {
                other?;
                break;
            }
        }
    }
    let max = usize::from(session.info.max_chunk).clamp(MIN_CHUNK, MAX_CHUNK);
    let (limit, first) = if session.transport.loss_grows_with_length() {
        (SEGMENTED_BYTES_IN_FLIGHT, max / 8)
    } else {
        (BYTES_IN_FLIGHT, max / 4)
    };
    // A part of the largest at first: 48 (serial) or 56 chunks stored reach it on a
    // clean link.
    let mut chunk = first.max(MIN_CHUNK);
    let mut offset = 0usize;
    let mut window: VecDeque<WindowChunk> = VecDeque::new();
    let mut retries_seen = session.retries();
    let what = "a program chunk";
    while offset < len || !window.is_empty() {
        send_window(session, plan, &mut window, &mut offset, chunk, limit)?;
        // No new chunk can go (the window waits on lost ones, or all are sent): the
        // link would idle, so each retransmission goes in copies that fill it.
        let in_flight = bytes_in_flight(&window).max(1);
        session.copies = if !window_open(&window, offset, chunk, len) {
            (limit / in_flight).clamp(1, MAX_COPIES)
        } else {
            1
        };
        let got = session.pump(what)?;
        shrink_on_loss(session, &mut retries_seen, &mut chunk);
        if let Some((seq, reply, sent)) = got {
            let (next, held) = match reply {
                Reply::Stored { next, held } => (next, held),
                // Beyond the receive window (a copy arrived late), or a keyed device
                // took this chunk's counter before (its reply was lost, and the reply
                // cache answers only the last request) or it fell below the replay
                // window while the chunk was lost: the device's replies say whether
                // it is stored; until then it goes again as a new request (with a
                // fresh counter; chunks are idempotent on the device).
                Reply::Nak(refusal @ (Refusal::WrongOffset { .. } | Refusal::Replayed { .. })) => {
                    for c in window.iter_mut().filter(|c| c.seq == Some(seq)) {
                        c.seq = None;
                    }
                    let next = match refusal {
                        Refusal::WrongOffset { expected, .. } => expected,
                        _ => 0,
                    };
                    (next, heapless::Vec::new())
                }
                Reply::Nak(refusal) => {
                    return Err(DeviceError::Refused {
                        place: session.transport.describe(),
                        what: what.into(),
                        refusal,
                    })
                }
                other => return Err(session.unexpected(what, &other)),
            };
            let has = |c: &WindowChunk| {
                c.end as u32 <= next
                    || held
                        .iter()
                        .any(|[s, e]| *s as usize <= c.offset && c.end <= *e as usize)
            };
            for c in window.iter_mut().filter(|c| !c.stored) {
                if c.seq == Some(seq) || has(c) {
                    c.stored = true;
                    if let Some(s) = c.seq.take() {
                        session.requester.complete(s);
                    }
                    chunk = (chunk + CHUNK_GROWTH).min(max);
                }
            }
            // Sent before the answered chunk, not stored: lost on the way (a link
            // keeps the order of frames).
            let lost: Vec<u16> = session.requester.overtaken(sent).collect();
            for s in lost {
                let now = session.transport.now();
                if let Some(again) = session.requester.retransmit(now, s) {
                    let again = again.to_vec();
                    for _ in 0..session.copies {
                        session.send_datagram(&again, what)?;
                    }
                }
            }
            shrink_on_loss(session, &mut retries_seen, &mut chunk);
        }
        recut(session, &mut window, chunk);
        while window.front().is_some_and(|c| c.stored) {
            window.pop_front();
        }
        progress(window.front().map_or(offset, |c| c.offset), len);
    }
    session.copies = 1;
    // The commit verifies the whole program on the device: it goes again after a
    // quarter of the initial timeout each time, not after the timer's timeout,
    // which measured the chunks and would back off (a copy that comes while the
    // device verifies is answered from its reply cache: the commit is the last
    // request). Longer waits cost the most under loss: the initial timeout left
    // uploads idle 2-3 s after two lost commits, and 4x of it outlasted the
    // device's idle drop of the upload, `UPLOAD_IDLE`; the timer's, backed off,
    // left them 1-2.5 s idle after the last chunk.
    let commit_timeout = session.timeout / 4;
    let (sequence, contradicts) =
        match session.call_with_timeout(Request::Commit, commit_timeout)? {
            Reply::Committed {
                sequence,
                contradicts,
                ..
            } => (sequence, contradicts.to_vec()),
            other => return Err(session.unexpected("the commit", &other)),
        };
    let seconds = session.transport.now().since(start).as_secs_f64();
    Ok(UploadReport {
        bytes: len,
        seconds,
        retries: session.retries() - retries0,
        sequence,
        crc,
        version,
        contradicts,
    })
}

/// Chunk bytes in flight.
fn bytes_in_flight(window: &VecDeque<WindowChunk>) -> usize {
    window
        .iter()
        .filter(|c| c.seq.is_some())
        .map(|c| c.end - c.offset)
        .sum()
}

/// Whether a new chunk of `chunk` bytes from `offset` fits the device's receive
/// window (counted from the first byte not known stored).
fn window_open(window: &VecDeque<WindowChunk>, offset: usize, chunk: usize, len: usize) -> bool {
    let first = window
        .iter()
        .find(|c| !c.stored)
        .map_or(offset, |c| c.offset);
    offset < len && (offset + chunk).min(len) - first <= RECEIVE_WINDOW
}

/// Sends the window's chunks waiting to go (again), then new ones from `offset`
/// of `chunk` bytes, while fewer than `limit` are in flight and the receive window
/// has room.
fn send_window<T: Transport>(
    session: &mut Session<T>,
    plan: &UploadPlan,
    window: &mut VecDeque<WindowChunk>,
    offset: &mut usize,
    chunk: usize,
    limit: usize,
) -> Result<(), DeviceError> {
    let len = plan.payload.len();
    loop {
        if bytes_in_flight(window) >= limit || session.requester.in_flight() >= MAX_REQUESTS {
            return Ok(());
        }
        let index = match window.iter().position(|c| !c.stored && c.seq.is_none()) {
            Some(i) => i,
            None if window_open(window, *offset, chunk, len) => {
                let end = (*offset + chunk).min(len);
                window.push_back(WindowChunk {
                    seq: None,
                    offset: *offset,
                    end,
                    stored: false,
                });
                *offset = end;
                window.len() - 1
            }
            None => return Ok(()),
        };
        let Some(c) = window.get_mut(index) else {
            return Ok(());
        };
        let data = heapless::Vec::from_slice(&plan.payload[c.offset..c.end]).unwrap_or_default();
        let request = Request::Chunk {
            offset: c.offset as u32,
            data,
        };
        let (first, end) = (c.offset, c.end);
        let seq = session.send_request(request, Duration::ZERO)?;
        if let Some(c) = window
            .iter_mut()
            .find(|c| (c.offset, c.end) == (first, end))
        {
            c.seq = Some(seq);
        }
    }
}

/// Cuts the chunks in flight that were sent twice in vain and are larger than
/// `chunk` into chunks of about that size (sent as new requests).
fn recut<T: Transport>(session: &mut Session<T>, window: &mut VecDeque<WindowChunk>, chunk: usize) {
    let mut i = 0;
    while i < window.len() {
        let cut = window.get(i).and_then(|c| {
            let seq = c.seq?;
            let tries = session.requester.tries(seq)?;
            let pieces = (c.end - c.offset).div_ceil(chunk);
            (tries >= 2 && pieces > 1).then_some((seq, c.offset, c.end, pieces))
        });
        if let Some((seq, first, end, pieces)) = cut {
            let piece = (end - first).div_ceil(pieces);
            session.requester.complete(seq);
            window.remove(i);
            let mut at = first;
            let mut k = i;
            while at < end {
                let to = (at + piece).min(end);
                window.insert(
                    k,
                    WindowChunk {
                        seq: None,
                        offset: at,
                        end: to,
                        stored: false,
                    },
                );
                at = to;
                k += 1;
            }
            i = k;
        } else {
            i += 1;
        }
    }
}

/// A quarter off the chunk size for each retransmission since the last look, on a
/// transport whose losses grow with the length.
fn shrink_on_loss<T: Transport>(session: &Session<T>, seen: &mut u32, chunk: &mut usize) {
    let retries = session.retries();
    let shrinks = if session.transport.loss_grows_with_length() {
        *seen..retries
    } else {
        retries..retries
    };
    for _ in shrinks {
        *chunk = (*chunk - *chunk / 4).max(MIN_CHUNK);
    }
    *seen = retries;
}

/// What a run did.
#[derive(Clone, Debug)]
pub struct RunReport {
    /// Telemetry received (streamed or fetched again), by row number.
    pub rows: Vec<Telemetry>,
    /// The final status.
    pub status: Status,
    /// Telemetry rows lost on the link and gone from the device's ring before they
    /// could be fetched again.
    pub missing: usize,
    /// Telemetry rows lost on the link and fetched again from the device's ring.
    pub refetched: usize,
}

/// Sends the scene, starts `slot` and records the telemetry until the motion ends.
pub fn execute<T: Transport>(
    session: &mut Session<T>,
    slot: u8,
    scene: SceneUpdate,
    telemetry_every: u16,
    config: AdaptConfig,
    max_seconds: f64,
) -> Result<RunReport, DeviceError> {
    execute_timeline(
        session,
        slot,
        scene,
        &[],
        telemetry_every,
        config,
        max_seconds,
    )
}

/// As [`execute`], with the scenes of `later` scheduled on the device at their run
/// times (seconds, increasing): the device applies each at the tick that reaches it.
pub fn execute_timeline<T: Transport>(
    session: &mut Session<T>,
    slot: u8,
    scene: SceneUpdate,
    later: &[(f32, SceneUpdate)],
    telemetry_every: u16,
    config: AdaptConfig,
    max_seconds: f64,
) -> Result<RunReport, DeviceError> {
    send_scenes(session, scene, later)?;
    start_heartbeats(session)?;
    session.call(Request::Start {
        slot,
        telemetry_every,
        config,
    })?;
    let mut log = RowLog::new(Some(slot));
    let status = until_finished(session, max_seconds, "the motion", &mut log, |_| {})?;
    Ok(RunReport {
        missing: log.missing(),
        refetched: log.refetched(),
        rows: log.into_rows(),
        status,
    })
}

/// `--timeout-ms`'s default: RFC 6298's initial retransmission timeout.
pub const DEFAULT_TIMEOUT_MS: u64 = 1000;
/// `--tries`'s default: enough for 20 % lost frames and 1 % corrupted bytes.
pub const DEFAULT_TRIES: u8 = 32;

/// Sends the first heartbeat, before the start, to learn the device's watchdog
/// timeout (the start arms the watchdog), and from then on one every eighth of it
/// ([`Session::keep_alive`]; none if the device has no watchdog): at 20 % lost frames
/// eight in a row are lost once in 390,000 timeouts.
fn start_heartbeats<T: Transport>(session: &mut Session<T>) -> Result<(), DeviceError> {
    let period = match session.call(Request::Heartbeat)? {
        Reply::Watchdog { timeout_ms } if timeout_ms > 0 => {
            Some(Duration::from_millis(u64::from(timeout_ms / 8).max(1)))
        }
        _ => None,
    };
    session.keep_alive(period);
    Ok(())
}

/// How to reach the device: the link flags of `push` and `run`.
#[derive(clap::Args, Clone, Debug)]
pub struct LinkArgs {
    /// Serial port (a tty, or the pseudo-terminal teachonce-firmware-sim prints).
    #[arg(long)]
    pub port: Option<PathBuf>,
    /// Baud rate of --port (unchanged if not given).
    #[arg(long)]
    pub baud: Option<u32>,
    /// TCP address of the device, HOST:PORT.
    #[arg(long)]
    pub tcp: Option<String>,
    /// CAN bus: `sim:HOST:PORT` (teachonce-firmware-sim's bus) or `socketcan:IFACE`.
    // Parsed by `CanAddress` once the link is opened, so that a wrong one is a
    // one-line error like every other link problem.
    #[arg(long)]
    pub can: Option<String>,
    /// CAN node id of the device (1..=127).
    #[arg(long, default_value_t = 1)]
    pub node: u8,
    /// Use CAN FD frames (64 bytes).
    #[arg(long)]
    pub fd: bool,
    /// Initial and largest retransmission timeout, milliseconds (the timeout follows
    /// the measured round trips, RFC 6298).
    #[arg(long, default_value_t = DEFAULT_TIMEOUT_MS)]
    pub timeout_ms: u64,
    /// Transmissions per request before giving up (the hello: at most 8).
    #[arg(long, default_value_t = DEFAULT_TRIES)]
    pub tries: u8,
    /// The device's pre-shared key (a file of 16 to 64 raw bytes): signs programs
    /// and authenticates every request that changes anything on a keyed device.
    #[arg(long)]
    pub key: Option<PathBuf>,
}

/// A CAN bus address: `sim:HOST:PORT` or `socketcan:IFACE`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CanAddress {
    /// teachonce-firmware-sim's simulated bus at `HOST:PORT`.
    Sim(String),
    /// A SocketCAN interface (Linux).
    SocketCan(String),
}

impl std::str::FromStr for CanAddress {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        if let Some(addr) = text.strip_prefix("sim:") {
            Ok(CanAddress::Sim(addr.to_string()))
        } else if let Some(iface) = text.strip_prefix("socketcan:") {
            Ok(CanAddress::SocketCan(iface.to_string()))
        } else {
            Err("not `sim:HOST:PORT` or `socketcan:IFACE`; fix: e.g. --can sim:127.0.0.1:7410 or --can socketcan:can0".into())
        }
    }
}

impl std::fmt::Display for CanAddress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CanAddress::Sim(addr) => write!(f, "sim:{addr}"),
            CanAddress::SocketCan(iface) => write!(f, "socketcan:{iface}"),
        }
    }
}

/// Opens the link the options name.
pub fn open_link(link: &LinkArgs) -> CliResult<Box<dyn Transport>> {
    let chosen = [link.port.is_some(), link.tcp.is_some(), link.can.is_some()]
        .iter()
        .filter(|b| **b)
        .count();
    if chosen != 1 {
        return Err(CliError(
            "no device link, or more than one; fix: pass exactly one of --port PATH, --tcp HOST:PORT, --can sim:HOST:PORT|socketcan:IFACE".into(),
        ));
    }
    if let Some(path) = &link.port {
        let place = format!("serial {}", path.display());
        let file = open_serial(path, link.baud).map_err(|e| {
            CliError(format!(
                "{place}: cannot open: {e}; fix: check the path (ls /dev/tty*) and the permissions"
            ))
        })?;
        return Ok(Box::new(StreamTransport::new(file, place)));
    }
    if let Some(addr) = &link.tcp {
        let place = format!("tcp {addr}");
        let stream = TcpStream::connect(addr).map_err(|e| {
            CliError(format!(
                "{place}: cannot connect: {e}; fix: check the address and that the device listens"
            ))
        })?;
        let _ = stream.set_nodelay(true);
        return Ok(Box::new(StreamTransport::new(stream, place)));
    }
    let spec = link.can.clone().unwrap_or_default();
    let format = if link.fd {
        FrameFormat::Fd
    } else {
        FrameFormat::Classic
    };
    if !(1..=127).contains(&link.node) {
        return Err(CliError(format!(
            "--node {}: CAN node ids are 1..=127; fix: pass the device's node id",
            link.node
        )));
    }
    let place = format!("can {spec} node {}", link.node);
    let address: CanAddress = spec
        .parse()
        .map_err(|e| CliError(format!("--can {spec}: {e}")))?;
    match address {
        CanAddress::Sim(addr) => {
            let bus = SimCanBus::connect(&addr).map_err(|e| {
                CliError(format!("{place}: cannot connect to the simulated bus: {e}; fix: start teachonce-firmware-sim --can {addr}"))
            })?;
            Ok(Box::new(CanTransport::new(bus, link.node, format, place)))
        }
        #[cfg(target_os = "linux")]
        CanAddress::SocketCan(iface) => {
            let bus = SocketCanBus::open(&iface).map_err(|e| {
                CliError(format!("{place}: cannot open SocketCAN interface `{iface}`: {e}; fix: check `ip link show {iface}` (and that it is up)"))
            })?;
            Ok(Box::new(CanTransport::new(bus, link.node, format, place)))
        }
        #[cfg(not(target_os = "linux"))]
        CanAddress::SocketCan(_) => Err(CliError(format!("{place}: SocketCAN exists on Linux only; fix: use --can sim:HOST:PORT or a serial link"))),
    }
}

/// Opens the link without saying hello ([`Session::unintroduced`]).
pub(crate) fn unintroduced(link: &LinkArgs) -> CliResult<Session<Box<dyn Transport>>> {
    let transport = open_link(link)?;
    Ok(Session::unintroduced(
        transport,
        Duration::from_millis(link.timeout_ms.max(1)),
        link.tries.max(1),
    ))
}

/// Opens the link, says hello, and authenticates with `--key` if given.
pub(crate) fn connect(link: &LinkArgs) -> CliResult<Session<Box<dyn Transport>>> {
    let key = link.key.as_deref().map(read_key).transpose()?;
    let mut session = unintroduced(link)?;
    session.hello().map_err(CliError::from_display)?;
    if let Some(key) = key {
        session.authenticate(&key).map_err(CliError::from_display)?;
    }
    Ok(session)
}

/// Reads a key file: its raw bytes, 16 to 64 of them.
pub fn read_key(path: &Path) -> CliResult<Vec<u8>> {
    use crate::format::demo_csv::ReadError;
    let wrong_length = |len: String| {
        CliError(format!(
            "{}: the key is {len} bytes; it must be {} to {} bytes (it is never truncated); fix: e.g. `head -c 32 /dev/urandom > device.key`",
            path.display(),
            teachonce_core::device::sign::MIN_KEY,
            teachonce_core::device::sign::MAX_KEY
        ))
    };
    // A key longer than the longest is refused by its length: reading stops there.
    let cap = teachonce_core::device::sign::MAX_KEY as u64;
    let key = match crate::format::demo_csv::read_bounded(path, cap) {
        Ok(key) => key,
        Err(ReadError::TooLarge { len }) => return Err(wrong_length(format!("at least {len}"))),
        Err(ReadError::Io(e)) => {
            return Err(CliError(format!(
                "{}: cannot read the key: {e}; fix: check the path and the permissions",
                path.display()
            )))
        }
    };
    teachonce_core::device::sign::key_from(&key)
        .map_err(|_| wrong_length(key.len().to_string()))?;
    Ok(key)
}

/// A trajectory CSV (as `adapt` writes it) as a playback program: learnt without
/// objects, so every sample stays with the start frame and plays back as it is.
pub fn trajectory_program(path: &Path) -> CliResult<(Box<HostProgram>, Vec<u8>)> {
    let demo = read_demo(path).map_err(CliError::from_display)?;
    let samples = demo_samples(&demo);
    let mut program = empty_program();
    teachonce_core::learn(
        &samples,
        &[],
        &teachonce_core::LearnConfig::default(),
        &mut program,
    )
    .map_err(|e| {
        CliError(format!(
            "{}: cannot use as a trajectory: {e}",
            path.display()
        ))
    })?;
    program.set_has_gripper(demo.has_gripper);
    let bytes = compact_bytes(&*program)?;
    Ok((program, bytes))
}

/// The scene file as a wire scene update; `start` of the program if the file has none.
pub fn scene_update(path: &Path, program_start: Pose) -> CliResult<SceneUpdate> {
    let file = read_scene(path).map_err(CliError::from_display)?;
    wire_scene(path, &file, program_start)
}

/// `file` (read from `path`) as a wire scene update; `start` of the program if the
/// scene has none.
pub fn wire_scene(path: &Path, file: &SceneFile, program_start: Pose) -> CliResult<SceneUpdate> {
    let objects = scene_objects(path, file)?;
    if objects.len() > MAX_OBJECTS {
        return Err(CliError(format!(
            "{}: {} objects; a scene update carries at most {MAX_OBJECTS}; fix: remove objects the task does not use",
            path.display(),
            objects.len()
        )));
    }
    let tool = file.start.as_ref().map_or(program_start, pose_f32);
    let mut wire = heapless::Vec::new();
    for o in objects {
        let _ = wire.push(WireObject {
            name: o.name,
            kind: o.kind,
            pose: o.pose,
            radius: o.radius,
        });
    }
    Ok(SceneUpdate {
        tool,
        objects: wire,
    })
}

/// What a behaviors run did on the device.
#[derive(Clone, Debug)]
pub struct BehaviorsReport {
    /// Telemetry received (streamed or fetched again), by row number.
    pub rows: Vec<Telemetry>,
    /// The final status.
    pub status: Status,
    /// Telemetry rows lost on the link and gone from the device's ring before they
    /// could be fetched again.
    pub missing: usize,
    /// Telemetry rows lost on the link and fetched again from the device's ring.
    pub refetched: usize,
}

/// What a behaviors run sends before the start.
#[derive(Clone, Debug)]
pub struct BehaviorsPlan<'a> {
    /// The scene at t = 0.
    pub scene: SceneUpdate,
    /// The later scenes, by run time.
    pub later: &'a [(f32, SceneUpdate)],
    /// The requests: slot, run time.
    pub requests: &'a [(u8, f32)],
    /// A telemetry row every this many ticks with a setpoint.
    pub telemetry_every: u16,
    /// Transfer model and blend.
    pub config: AdaptConfig,
}

/// Sends the plan's scene (and the later ones, scheduled), queues its requests,
/// starts the executive and records the telemetry until the run ends; each
/// executive event goes to `on_event` as it arrives.
pub fn execute_behaviors<T: Transport>(
    session: &mut Session<T>,
    plan: BehaviorsPlan<'_>,
    max_seconds: f64,
    mut on_event: impl FnMut(teachonce_core::behavior::Event),
) -> Result<BehaviorsReport, DeviceError> {
    let BehaviorsPlan {
        scene,
        later,
        requests,
        telemetry_every,
        config,
    } = plan;
    send_scenes(session, scene, later)?;
    for &(slot, at) in requests {
        session.call(Request::QueueBehavior {
            slot,
            priority: None,
            at,
        })?;
    }
    start_heartbeats(session)?;
    session.call(Request::StartBehaviors {
        telemetry_every,
        config,
    })?;
    let mut log = RowLog::new(None);
    let status = until_finished(session, max_seconds, "the behaviors", &mut log, |e| {
        if let Event::Behavior(e) = e {
            on_event(e);
        }
    })?;
    Ok(BehaviorsReport {
        missing: log.missing(),
        refetched: log.refetched(),
        rows: log.into_rows(),
        status,
    })
}

/// Hands every telemetry row to `log` (which fetches the rows lost on the link
/// again as it goes) and every other event to `on_event` until the run ends (its
/// [`Event::Finished`], or a status saying so when that was lost), then those still
/// in flight (50 ms); then `log` fetches the rows still missing. The final status.
/// The heartbeats [`start_heartbeats`] began end with it. `what` names the run in
/// the timeout error.
fn until_finished<T: Transport>(
    session: &mut Session<T>,
    max_seconds: f64,
    what: &str,
    log: &mut RowLog,
    on_event: impl FnMut(Event),
) -> Result<Status, DeviceError> {
    let status = follow_run(session, max_seconds, what, log, on_event);
    session.keep_alive(None);
    status
}

/// [`until_finished`] but for the end of the heartbeats.
fn follow_run<T: Transport>(
    session: &mut Session<T>,
    max_seconds: f64,
    what: &str,
    log: &mut RowLog,
    mut on_event: impl FnMut(Event),
) -> Result<Status, DeviceError> {
    let begun = session.transport.now();
    let mut interrupted = false;
    let status = loop {
        let now = session.transport.now();
        if now.since(begun).as_secs_f64() > max_seconds {
            return Err(DeviceError::Protocol {
                place: session.transport.describe(),
                what: format!("{what} did not end within {max_seconds:.0} s"),
            });
        }
        let stop = session
            .interrupt
            .as_ref()
            .is_some_and(|flag| flag.load(Ordering::SeqCst));
        if stop && !interrupted {
            interrupted = true;
            // Refused only if the motion has ended already: the status says.
            let _ = session.call(Request::Stop);
        }
        let poll = Duration::from_millis(500);
        match session.next_incoming(now.plus(poll), "a rows request")? {
            Some(Incoming::Event(Event::Finished(s))) => break s,
            Some(Incoming::Event(Event::Telemetry(t))) => log.stream(session, t)?,
            Some(Incoming::Event(e)) => on_event(e),
            Some(Incoming::Reply(seq, reply)) => {
                log.on_reply(session, seq, reply)?;
                log.ask(session)?;
            }
            None => {
                // The end-of-run event may have been lost: ask.
                let s = session.status()?;
                if matches!(s.state, RunState::Done | RunState::Stopped) {
                    break s;
                }
            }
        }
    };
    // Telemetry sent just before the end may still be in flight.
    let settle = session.transport.now().plus(Duration::from_millis(50));
    while let Some(incoming) = session.next_incoming(settle, "a rows request")? {
        match incoming {
            Incoming::Event(Event::Telemetry(t)) => log.stream(session, t)?,
            Incoming::Event(Event::Finished(_)) => {}
            Incoming::Event(e) => on_event(e),
            Incoming::Reply(seq, reply) => {
                log.on_reply(session, seq, reply)?;
            }
        }
    }
    if interrupted {
        return Err(DeviceError::Protocol {
            place: session.transport.describe(),
            what: format!(
                "interrupted: {what} {} at t = {:.3} s",
                teachonce_core::wire::state_text(status.state),
                status.t
            ),
        });
    }
    log.complete(session)?;
    Ok(status)
}

/// Sends `scene` (the scene from now on) and schedules `later` at their run times.
fn send_scenes<T: Transport>(
    session: &mut Session<T>,
    scene: SceneUpdate,
    later: &[(f32, SceneUpdate)],
) -> Result<(), DeviceError> {
    session.call(Request::Scene(scene))?;
    for (at, scene) in later {
        session.call(Request::SceneAt {
            at: *at,
            scene: scene.clone(),
        })?;
    }
    Ok(())
}
