//! `teachonce-firmware-sim`: the device controller as firmware, on a pseudo-terminal,
//! a TCP socket or a simulated CAN bus. The first line on stdout is where to connect.
#![deny(unsafe_code)]

use std::io::{self, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::os::fd::{AsFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::Parser;
use embedded_can::Frame;
use teachonce_core::can::{
    decode_record, encode_record, reply_id, request_id, CanFrame, FrameFormat, Reassembler,
    Segmenter, RECORD_LEN,
};
use teachonce_core::device::session::{open_to_anyone, plain_or_sealed};
use teachonce_core::device::DeviceConfig;
use teachonce_core::link::Instant;
use teachonce_core::serial::{encode_frame, max_frame_len, FrameAccumulator, MAX_FRAME};
use teachonce_core::wire::{
    decode_datagram, encode_datagram, FromDevice, Limits, Refusal, Reply, Request, ToDevice,
    MAX_DATAGRAM,
};
use teachonce_firmware_sim::channel::{Faults, FrameSplitter, Item, Timing};
use teachonce_firmware_sim::flash::FileFlash;
use teachonce_firmware_sim::sim::{CanPort, LinkConfig, Port, SerialPort, Simulator};
use teachonce_firmware_sim::{
    sim_buffer, sim_config, SimArm, SimCanDevice, SimSerialDevice, SIM_FLASH_SIZE,
};

/// Simulated teachonce device: flash image, clock, arm, and a link.
#[derive(Parser, Debug)]
#[command(name = "teachonce-firmware-sim", version)]
struct Args {
    /// Create a pseudo-terminal and print its path (the serial port to use); with
    /// --tcp too, the device serves both (the TCP address is printed first).
    #[arg(long)]
    pty: bool,
    /// Listen on TCP (a byte stream like a serial line), e.g. 127.0.0.1:7400 (port 0: any).
    #[arg(long)]
    tcp: Option<String>,
    /// Run a simulated CAN bus on this TCP address (hosts connect with --can sim:ADDR).
    #[arg(long)]
    can: Option<String>,
    /// CAN node id of the device.
    #[arg(long, default_value_t = 1)]
    node: u8,
    /// Send CAN FD frames.
    #[arg(long)]
    fd: bool,
    /// Flash image file (created if missing).
    #[arg(long, default_value = "teachonce-flash.img")]
    flash: PathBuf,
    /// Simulated serial bit rate (10 bits a byte); 0: no limit.
    #[arg(long, default_value_t = 115_200)]
    baud: u32,
    /// Simulated CAN bit rate.
    #[arg(long, default_value_t = 1_000_000)]
    bitrate: u32,
    /// Control rate, Hz.
    #[arg(long, default_value_t = 1000)]
    rate: u32,
    /// Deterministic fast mode: a virtual clock that jumps from event to event.
    #[arg(long)]
    fast: bool,
    /// Pre-shared key file (16 to 64 raw bytes): accept signed programs only.
    #[arg(long)]
    key: Option<PathBuf>,
    /// Probability that a frame is lost (each direction).
    #[arg(long, default_value_t = 0.0)]
    drop: f64,
    /// Probability per byte of a flipped bit.
    #[arg(long, default_value_t = 0.0)]
    corrupt: f64,
    /// Probability that a frame arrives twice.
    #[arg(long, default_value_t = 0.0)]
    duplicate: f64,
    /// Largest extra latency, ms.
    #[arg(long, default_value_t = 0)]
    delay_ms: u64,
    /// A TCP client silent for this long (seconds, wall time) is disconnected, so
    /// that an abandoned connection does not lock others out; 0: never.
    #[arg(long, default_value_t = 60.0)]
    idle_timeout_s: f64,
    /// Seed of the fault generator.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Workspace box, `xmin,ymin,zmin,xmax,ymax,zmax` (m); negative numbers allowed.
    #[arg(
        long,
        allow_hyphen_values = true,
        value_parser = parse_numbers::<6>,
        value_name = "XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX",
        default_value_t = Numbers::workspace(&Limits::default())
    )]
    workspace: Numbers<6>,
    /// Largest tool speed, m/s.
    #[arg(long, default_value_t = Limits::default().max_speed)]
    max_speed: f32,
    /// Largest tool acceleration, m/s^2.
    #[arg(long, default_value_t = Limits::default().max_acceleration)]
    max_acceleration: f32,
    /// Largest angular tool speed, rad/s.
    #[arg(long, default_value_t = Limits::default().max_angular_speed)]
    max_angular_speed: f32,
    /// Largest angular tool acceleration, rad/s^2.
    #[arg(long, default_value_t = Limits::default().max_angular_acceleration)]
    max_angular_acceleration: f32,
    /// Largest tool jerk, m/s^3.
    #[arg(long, default_value_t = Limits::default().max_jerk)]
    max_jerk: f32,
    /// Largest angular tool jerk, rad/s^3.
    #[arg(long, default_value_t = Limits::default().max_angular_jerk)]
    max_angular_jerk: f32,
    /// Gripper range `min,max` (m).
    #[arg(
        long,
        allow_hyphen_values = true,
        value_parser = parse_numbers::<2>,
        value_name = "MIN,MAX",
        default_value_t = Numbers([Limits::default().gripper_min, Limits::default().gripper_max])
    )]
    gripper: Numbers<2>,
}

/// A byte-stream link: the pty master, or a TCP connection accepted on demand.
enum ByteLink {
    Pty {
        master: std::fs::File,
        _slave: OwnedFd,
    },
    Tcp {
        listener: TcpListener,
        client: Option<TcpStream>,
        /// A client connected or left since [`ByteLink::new_client`] was asked.
        changed: bool,
        /// A client neither heard from nor written to for this long is
        /// disconnected (`None`: never).
        idle_timeout: Option<Duration>,
        /// When the client last sent bytes or was sent some (a host receiving the
        /// telemetry of a run is not idle, whether or not it sends heartbeats).
        last_active: std::time::Instant,
        /// How the stations' bytes carry datagrams (the link's own framing).
        framing: Framing,
        /// Stations connected while another controls: status and stop only.
        observers: Vec<Observer>,
    },
}

/// How datagrams travel on a TCP link's byte stream.
#[derive(Clone, Copy, Debug)]
enum Framing {
    /// COBS frames, as on a serial line.
    Cobs,
    /// Records of CAN frames of the device's node ([`RECORD_LEN`] bytes each).
    Can { node: u8, format: FrameFormat },
}

/// A station's receive and transmit state, per client.
enum StationLink {
    Cobs(Box<FrameAccumulator<MAX_FRAME>>),
    Can {
        /// The bytes of a record not yet complete.
        records: Vec<u8>,
        rx: Box<Reassembler<MAX_DATAGRAM>>,
        tx: Box<Segmenter>,
    },
}

impl StationLink {
    fn new(framing: Framing) -> Self {
        match framing {
            Framing::Cobs => StationLink::Cobs(Box::new(FrameAccumulator::new())),
            Framing::Can { node, format } => StationLink::Can {
                records: Vec::new(),
                rx: Box::new(Reassembler::new(
                    request_id(node),
                    Duration::from_millis(100),
                )),
                tx: Box::new(Segmenter::new(reply_id(node), format)),
            },
        }
    }

    /// The datagrams complete in `bytes` (and what earlier bytes left unfinished).
    fn datagrams(&mut self, now: Instant, bytes: &[u8]) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        match self {
            StationLink::Cobs(rx) => rx.feed_datagrams(bytes, |datagram| {
                if let Ok(d) = datagram {
                    out.push(d.to_vec());
                }
            }),
            StationLink::Can { records, rx, .. } => {
                for frame in CanFrame::parse(records, bytes) {
                    if let Some(Ok(d)) = rx.push(now, &frame) {
                        out.push(d.to_vec());
                    }
                }
            }
        }
        out
    }

    /// The bytes that carry `datagram` to the station.
    fn encode(&mut self, datagram: &[u8]) -> Vec<u8> {
        match self {
            StationLink::Cobs(_) => {
                let mut frame = vec![0u8; max_frame_len(datagram.len())];
                let n = encode_frame(datagram, &mut frame).unwrap_or(0);
                frame.truncate(n);
                frame
            }
            StationLink::Can { tx, .. } => {
                let mut bytes = Vec::new();
                if tx.load(datagram).is_ok() {
                    while let Some(Ok(frame)) = tx.next_frame::<CanFrame>() {
                        bytes.extend_from_slice(&encode_record(&frame));
                    }
                }
                bytes
            }
        }
    }
}

/// A TCP client connected while another controls the device: its requests skip the
/// simulated link and are answered at once; it may say hello, read the status, the
/// limits and the slots, and stop the motion (stopping is never locked out).
struct Observer {
    stream: TcpStream,
    link: StationLink,
}

impl Observer {
    /// Reads what the station sent and answers each request with `answer` (the
    /// controller's) or a refusal; `false` when it has gone.
    fn serve(&mut self, now: Instant, answer: &mut impl FnMut(Request) -> Reply) -> bool {
        let mut buf = [0u8; 2048];
        let n = match self.stream.read(&mut buf) {
            Ok(0) => return false,
            Ok(n) => n,
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => return true,
            Err(_) => return false,
        };
        let mut replies = Vec::new();
        for datagram in self.link.datagrams(now, &buf[..n]) {
            let Ok(message) = decode_datagram::<ToDevice>(&datagram) else {
                continue;
            };
            let reply = if station_may(&message.request) {
                answer(message.request)
            } else {
                Reply::Nak(Refusal::NotController)
            };
            let mut datagram = [0u8; 512];
            let reply = FromDevice::Reply {
                seq: message.seq,
                reply,
            };
            if let Ok(k) = encode_datagram(&reply, &mut datagram) {
                replies.extend(self.link.encode(&datagram[..k]));
            }
        }
        self.stream.write_all(&replies).is_ok()
    }
}

/// Whether a station that does not control the device may send `request`: what a
/// keyed device takes from anyone (hello, status, limits, slots, the session's
/// opening, stop), plain or authenticated. It goes to the controller's `handle`
/// like every request, so a keyed device checks its tag and counter the same way.
fn station_may(request: &Request) -> bool {
    plain_or_sealed(request, open_to_anyone)
}

impl ByteLink {
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        use nix::poll::{poll, PollFd, PollFlags, PollTimeout};
        let ms = PollTimeout::from(timeout.as_millis().min(1000) as u16);
        match self {
            ByteLink::Pty { master, .. } => {
                let mut fds = [PollFd::new(master.as_fd(), PollFlags::POLLIN)];
                if poll(&mut fds, ms).map_err(io::Error::from)? == 0 {
                    return Ok(0);
                }
                match master.read(buf) {
                    Ok(n) => Ok(n),
                    Err(e)
                        if e.kind() == io::ErrorKind::WouldBlock
                            || e.kind() == io::ErrorKind::Interrupted =>
                    {
                        Ok(0)
                    }
                    // EIO: no slave open right now (between two host sessions).
                    Err(e) if e.raw_os_error() == Some(5) => {
                        std::thread::sleep(timeout.min(Duration::from_millis(10)));
                        Ok(0)
                    }
                    Err(e) => Err(e),
                }
            }
            ByteLink::Tcp {
                listener,
                client,
                changed,
                idle_timeout,
                last_active,
                ..
            } => {
                if client.is_none() {
                    let mut fds = [PollFd::new(listener.as_fd(), PollFlags::POLLIN)];
                    if poll(&mut fds, ms).map_err(io::Error::from)? == 0 {
                        return Ok(0);
                    }
                    let (s, peer) = listener.accept()?;
                    s.set_nodelay(true)?;
                    // Polled before reading; written without waiting (`write`).
                    s.set_nonblocking(true)?;
                    log::info!("host connected from {peer}");
                    *client = Some(s);
                    *changed = true;
                    *last_active = std::time::Instant::now();
                    return Ok(0);
                }
                if idle_timeout.is_some_and(|t| last_active.elapsed() > t) {
                    log::info!("host idle for {:?}: disconnected", last_active.elapsed());
                    *client = None;
                    *changed = true;
                    return Ok(0);
                }
                let Some(c) = client.as_mut() else {
                    return Ok(0);
                };
                let mut fds = [PollFd::new(c.as_fd(), PollFlags::POLLIN)];
                if poll(&mut fds, ms).map_err(io::Error::from)? == 0 {
                    return Ok(0);
                }
                match c.read(buf) {
                    Err(e)
                        if e.kind() == io::ErrorKind::WouldBlock
                            || e.kind() == io::ErrorKind::Interrupted =>
                    {
                        Ok(0)
                    }
                    Ok(0) | Err(_) => {
                        log::info!("host disconnected");
                        *client = None;
                        *changed = true;
                        Ok(0)
                    }
                    Ok(n) => {
                        *last_active = std::time::Instant::now();
                        Ok(n)
                    }
                }
            }
        }
    }

    /// Accepts stations while another controls, and answers theirs with `answer`
    /// (also once the controller has gone: a station's `stop` waits for the arm at
    /// rest after the run's client has left).
    fn serve_observers(&mut self, now: Instant, mut answer: impl FnMut(Request) -> Reply) {
        let ByteLink::Tcp {
            listener,
            client,
            framing,
            observers,
            ..
        } = self
        else {
            return;
        };
        use nix::poll::{poll, PollFd, PollFlags, PollTimeout};
        let mut fds = [PollFd::new(listener.as_fd(), PollFlags::POLLIN)];
        if client.is_some() && poll(&mut fds, PollTimeout::ZERO).is_ok_and(|n| n > 0) {
            if let Ok((stream, peer)) = listener.accept() {
                if stream.set_nonblocking(true).is_ok() {
                    log::info!("station connected from {peer}: may read the status and stop");
                    let _ = stream.set_nodelay(true);
                    observers.push(Observer {
                        stream,
                        link: StationLink::new(*framing),
                    });
                }
            }
        }
        observers.retain_mut(|o| o.serve(now, &mut answer));
    }

    /// Whether a client connected or left since the last call: what it left
    /// unfinished must not be read as the start of the next one's bytes.
    fn new_client(&mut self) -> bool {
        match self {
            ByteLink::Pty { .. } => false,
            ByteLink::Tcp { changed, .. } => std::mem::take(changed),
        }
    }

    /// Sends `bytes` as far as the link takes them, waiting for room only on the
    /// fast clock (`wait`: there the host's reading paces the virtual time) and then
    /// at most [`WRITE_WAIT`]: what a full buffer does not take is dropped, as a
    /// UART's bits are when nobody listens (the receiver's framing drops the cut
    /// frame), so a peer that stops reading cannot stall the real-time device.
    fn write(&mut self, bytes: &[u8], wait: bool) {
        let r = match self {
            ByteLink::Pty { master, .. } => write_now(master, bytes, wait),
            ByteLink::Tcp {
                client,
                last_active,
                ..
            } => match client.as_mut() {
                Some(c) => write_now(c, bytes, wait).map(|()| {
                    *last_active = std::time::Instant::now();
                }),
                None => Ok(()),
            },
        };
        if let Err(e) = r {
            log::debug!("write failed: {e}");
        }
    }
}

/// How long a write on the fast clock waits for a host to read, at most.
const WRITE_WAIT: Duration = Duration::from_secs(1);

/// Writes what the non-blocking `to` takes of `bytes`, waiting for room (each time
/// up to [`WRITE_WAIT`]) if `wait`; the rest is dropped, with an error saying how
/// much.
fn write_now(to: &mut (impl Write + AsFd), bytes: &[u8], wait: bool) -> io::Result<()> {
    use nix::poll::{poll, PollFd, PollFlags, PollTimeout};
    let mut rest = bytes;
    while !rest.is_empty() {
        match to.write(rest) {
            Ok(0) => break,
            Ok(n) => rest = rest.get(n..).unwrap_or_default(),
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) if e.kind() == io::ErrorKind::WouldBlock && wait => {
                let ms = PollTimeout::from(WRITE_WAIT.as_millis() as u16);
                let mut fds = [PollFd::new(to.as_fd(), PollFlags::POLLOUT)];
                if poll(&mut fds, ms).map_err(io::Error::from)? == 0 {
                    break;
                }
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
            Err(e) => return Err(e),
        }
    }
    if rest.is_empty() {
        Ok(())
    } else {
        Err(io::Error::other(format!(
            "the link's buffer is full: {} of {} bytes dropped",
            rest.len(),
            bytes.len()
        )))
    }
}

fn open_pty() -> io::Result<(ByteLink, PathBuf)> {
    use nix::sys::termios::{self, SetArg};
    let pty = nix::pty::openpty(None, None).map_err(io::Error::from)?;
    let path = nix::unistd::ttyname(&pty.slave).map_err(io::Error::from)?;
    let mut t = termios::tcgetattr(&pty.slave).map_err(io::Error::from)?;
    termios::cfmakeraw(&mut t);
    termios::tcsetattr(&pty.slave, SetArg::TCSANOW, &t).map_err(io::Error::from)?;
    // Never blocks the device on a full line (`ByteLink::write`); reads are polled.
    let flags =
        nix::fcntl::fcntl(&pty.master, nix::fcntl::FcntlArg::F_GETFL).map_err(io::Error::from)?;
    let flags = nix::fcntl::OFlag::from_bits_truncate(flags) | nix::fcntl::OFlag::O_NONBLOCK;
    nix::fcntl::fcntl(&pty.master, nix::fcntl::FcntlArg::F_SETFL(flags))
        .map_err(io::Error::from)?;
    let master = std::fs::File::from(pty.master);
    Ok((
        ByteLink::Pty {
            master,
            _slave: pty.slave,
        },
        path,
    ))
}

/// The clock: real time, or virtual in fast mode.
struct Clock {
    fast: bool,
    epoch: std::time::Instant,
    virtual_now: Instant,
    last_wall: std::time::Instant,
}

impl Clock {
    fn new(fast: bool) -> Self {
        Clock {
            fast,
            epoch: std::time::Instant::now(),
            virtual_now: Instant::ZERO,
            last_wall: std::time::Instant::now(),
        }
    }

    fn now(&mut self) -> Instant {
        if self.fast {
            self.virtual_now
        } else {
            Instant::from_micros(self.epoch.elapsed().as_micros() as u64)
        }
    }

    /// Fast mode: idle time passes as wall time; pending events are jumped to.
    fn advance(&mut self, next_event: Option<Instant>) {
        let wall = std::time::Instant::now();
        let idle = wall.duration_since(self.last_wall);
        self.last_wall = wall;
        if self.fast {
            self.virtual_now = match next_event {
                Some(t) => self.virtual_now.max(t),
                None => self.virtual_now.plus(idle),
            };
        }
    }

    fn wait(&mut self, next_event: Option<Instant>) -> Duration {
        if self.fast && next_event.is_some() {
            return Duration::ZERO;
        }
        let now = self.now();
        match next_event {
            Some(t) => t.since(now).min(Duration::from_millis(20)),
            None => Duration::from_millis(20),
        }
    }
}

fn main() {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    let args = Args::parse();
    if let Err(e) = run(&args) {
        eprintln!("teachonce-firmware-sim: error: {e}");
        std::process::exit(1);
    }
}

/// `N` comma-separated numbers, as given to `--workspace` and `--gripper`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Numbers<const N: usize>([f32; N]);

impl Numbers<6> {
    /// The workspace box of `limits`.
    fn workspace(limits: &Limits) -> Self {
        let ([a, b, c], [d, e, f]) = (limits.workspace_min, limits.workspace_max);
        Numbers([a, b, c, d, e, f])
    }
}

impl<const N: usize> std::fmt::Display for Numbers<N> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (i, v) in self.0.iter().enumerate() {
            if i > 0 {
                write!(f, ",")?;
            }
            write!(f, "{v}")?;
        }
        Ok(())
    }
}

fn parse_numbers<const N: usize>(text: &str) -> Result<Numbers<N>, String> {
    let values = text
        .split(',')
        .map(|v| {
            v.trim()
                .parse::<f32>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("`{v}` is not a finite number"))
        })
        .collect::<Result<Vec<f32>, String>>()?;
    let count = values.len();
    values
        .try_into()
        .map(Numbers)
        .map_err(|_| format!("{count} numbers, expected {N} separated by commas"))
}

fn limits(args: &Args) -> Limits {
    let [x0, y0, z0, x1, y1, z1] = args.workspace.0;
    let [g0, g1] = args.gripper.0;
    Limits {
        workspace_min: [x0, y0, z0],
        workspace_max: [x1, y1, z1],
        max_speed: args.max_speed,
        max_acceleration: args.max_acceleration,
        max_angular_speed: args.max_angular_speed,
        max_angular_acceleration: args.max_angular_acceleration,
        max_jerk: args.max_jerk,
        max_angular_jerk: args.max_angular_jerk,
        gripper_min: g0,
        gripper_max: g1,
    }
}

/// How the items of a link travel on the byte stream to the host.
trait StreamItem: Item + Sized {
    /// Collects items from the bytes read so far.
    type Parser: Default;
    /// The complete items in `bytes` (and what an earlier call left unfinished).
    fn parse(parser: &mut Self::Parser, bytes: &[u8]) -> Vec<Self>;
    /// The bytes of this item on the stream; `None` if it has none.
    fn to_stream(&self) -> Option<Vec<u8>>;
}

impl StreamItem for Vec<u8> {
    type Parser = FrameSplitter;

    fn parse(parser: &mut FrameSplitter, bytes: &[u8]) -> Vec<Self> {
        parser.push(bytes)
    }

    fn to_stream(&self) -> Option<Vec<u8>> {
        Some(self.clone())
    }
}

/// The simulated CAN bus carries fixed-size records of frames over TCP.
impl StreamItem for CanFrame {
    type Parser = Vec<u8>;

    fn parse(partial: &mut Vec<u8>, bytes: &[u8]) -> Vec<Self> {
        partial.extend_from_slice(bytes);
        let whole = partial.len() - partial.len() % RECORD_LEN;
        let frames = partial[..whole]
            .chunks_exact(RECORD_LEN)
            .filter_map(|r| r.try_into().ok().and_then(|r| decode_record(&r)))
            .collect();
        partial.drain(..whole);
        frames
    }

    fn to_stream(&self) -> Option<Vec<u8>> {
        (self.dlc() <= 64).then(|| encode_record(self).to_vec())
    }
}

/// Runs `sim` on `links` for ever: bytes from a host go onto the simulated link
/// (each link with its own parser), what reaches the host is written back to every
/// link (a host ignores replies to requests it did not send); state changes are
/// logged.
fn serve<P: Port>(mut sim: Simulator<P>, links: Vec<ByteLink>, fast: bool) -> Result<(), String>
where
    P::Item: StreamItem,
{
    let mut clock = Clock::new(fast);
    let mut links: Vec<(ByteLink, <P::Item as StreamItem>::Parser)> =
        links.into_iter().map(|l| (l, Default::default())).collect();
    let mut last_state = sim.port.controller().status().state;
    let mut grips_logged = 0;
    let mut buf = vec![0u8; 8192];
    loop {
        let wait = clock.wait(sim.next_event()) / links.len().max(1) as u32;
        let mut read = 0;
        for (link, parser) in &mut links {
            let n = link.read(&mut buf, wait).map_err(|e| e.to_string())?;
            let now = clock.now();
            link.serve_observers(now, |r| sim.port.controller_mut().handle(now, r));
            if link.new_client() {
                *parser = Default::default();
            }
            for item in P::Item::parse(parser, &buf[..n]) {
                sim.send(now, item);
            }
            read += n;
        }
        clock.advance(sim.next_event().filter(|_| read == 0));
        let now = clock.now();
        for item in sim.step(now, |_| {}) {
            if let Some(bytes) = item.to_stream() {
                for (link, _) in &mut links {
                    link.write(&bytes, fast);
                }
            }
        }
        let status = sim.port.controller().status();
        if status.state != last_state {
            log::info!(
                "state {:?} -> {:?} at t = {:.3} s, tick {}{}",
                last_state,
                status.state,
                status.t,
                status.tick,
                status.reason.map_or(String::new(), |r| format!(": {r}"))
            );
            last_state = status.state;
        }
        for grip in sim.arm.grips.iter().skip(grips_logged) {
            let what = if grip.grasped { "grasped" } else { "released" };
            let p = grip.pose.position;
            log::info!(
                "gripper {what} `{}` at [{:.3}, {:.3}, {:.3}], setpoint {}",
                grip.object,
                p[0],
                p[1],
                p[2],
                grip.commanded
            );
        }
        grips_logged = sim.arm.grips.len();
    }
}

/// Binds `addr` for `option` and prints where to connect.
fn listen(
    option: &str,
    addr: &str,
    idle_timeout: Option<Duration>,
    framing: Framing,
) -> Result<ByteLink, String> {
    let listener = TcpListener::bind(addr).map_err(|e| format!("{option} {addr}: {e}"))?;
    println!("{}", listener.local_addr().map_err(|e| e.to_string())?);
    let _ = io::stdout().flush();
    Ok(ByteLink::Tcp {
        listener,
        client: None,
        changed: false,
        idle_timeout,
        last_active: std::time::Instant::now(),
        framing,
        observers: Vec::new(),
    })
}

/// `--idle-timeout-s` as a timeout (0: none).
fn idle_timeout(args: &Args) -> Option<Duration> {
    (args.idle_timeout_s > 0.0).then(|| Duration::from_secs_f64(args.idle_timeout_s))
}

/// The device on `flash` with the limits, key and rate of `args`.
fn device_config(args: &Args) -> Result<(FileFlash, DeviceConfig), String> {
    let key = match &args.key {
        Some(p) => Some(std::fs::read(p).map_err(|e| format!("{}: {e}", p.display()))?),
        None => None,
    };
    let limits = limits(args);
    limits.validate().map_err(|fault| {
        format!("the limits: {fault}; fix: give --workspace, --gripper and the --max-* options within the range")
    })?;
    let flash = FileFlash::open(&args.flash, SIM_FLASH_SIZE).map_err(|e| e.to_string())?;
    let mut config = sim_config(limits, key.as_deref(), args.rate).map_err(|_| {
        let (path, len) = (
            args.key.as_deref().unwrap_or(Path::new("")),
            key.as_ref().map_or(0, Vec::len),
        );
        format!(
            "{}: the key is {len} bytes; it must be {} to {} bytes (it is never truncated); fix: e.g. `head -c 32 /dev/urandom > device.key`",
            path.display(),
            teachonce_core::device::sign::MIN_KEY,
            teachonce_core::device::sign::MAX_KEY
        )
    })?;
    if !args.fast {
        // (The virtual clock jumps ahead of the host's: heartbeats cannot keep up.)
        config.watchdog = Some(teachonce_firmware_sim::SIM_WATCHDOG);
    }
    Ok((flash, config))
}

/// The simulated link of `args` with `timing`: the same faults both ways.
fn link_config(args: &Args, timing: Timing) -> LinkConfig {
    let faults = Faults {
        drop: args.drop,
        corrupt: args.corrupt,
        duplicate: args.duplicate,
        delay_max: Duration::from_millis(args.delay_ms),
    };
    LinkConfig {
        timing,
        to_device: faults,
        to_host: faults,
        seed: args.seed,
    }
}

/// The arm of the simulated device: at the origin, a 5 ms lag.
fn arm() -> SimArm {
    SimArm::new(teachonce_core::Pose::IDENTITY, 0.005)
}

fn run(args: &Args) -> Result<(), String> {
    if args.can.is_none() && args.tcp.is_none() && !args.pty {
        return Err("no link; fix: pass --pty, --tcp ADDR or --can ADDR".into());
    }
    // Flash and key first: a bad one fails before the link is announced.
    let (flash, config) = device_config(args)?;
    if let Some(bus) = &args.can {
        return run_can(args, bus, flash, config);
    }
    // Both: one device on two links (the TCP address first, then the pty's path),
    // e.g. a second station that stops what the first one started.
    let mut links = Vec::new();
    if let Some(addr) = &args.tcp {
        links.push(listen("--tcp", addr, idle_timeout(args), Framing::Cobs)?);
    }
    if args.pty {
        let (link, path) =
            open_pty().map_err(|e| format!("cannot create a pseudo-terminal: {e}"))?;
        println!("{}", path.display());
        let _ = io::stdout().flush();
        links.push(link);
    }
    run_serial(args, links, flash, config)
}

/// The device as a node on the simulated CAN bus at `bus`.
fn run_can(args: &Args, bus: &str, flash: FileFlash, config: DeviceConfig) -> Result<(), String> {
    let format = if args.fd {
        FrameFormat::Fd
    } else {
        FrameFormat::Classic
    };
    let framing = Framing::Can {
        node: args.node,
        format,
    };
    let link = listen("--can", bus, idle_timeout(args), framing)?;
    let device = SimCanDevice::new(flash, sim_buffer(), config, args.node, format)
        .map_err(|e| format!("{e:?}"))?;
    log::info!(
        "CAN node {} on the simulated bus {bus}, {} bit/s",
        args.node,
        args.bitrate
    );
    let timing = Timing::Can {
        bitrate: args.bitrate,
    };
    let sim = Simulator::new(
        CanPort::new(device),
        args.rate,
        link_config(args, timing),
        arm(),
    );
    serve(sim, vec![link], args.fast)
}

/// The device on byte streams (pseudo-terminal, TCP or both).
fn run_serial(
    args: &Args,
    links: Vec<ByteLink>,
    flash: FileFlash,
    config: DeviceConfig,
) -> Result<(), String> {
    let keyed = config.key.is_some();
    let device = SimSerialDevice::new(flash, sim_buffer(), config).map_err(|e| format!("{e:?}"))?;
    log::info!(
        "serial device at {} baud, control rate {} Hz, {} clock{}",
        args.baud,
        args.rate,
        if args.fast {
            "fast virtual"
        } else {
            "real-time"
        },
        if keyed { ", keyed" } else { "" }
    );
    let timing = if args.baud > 0 {
        Timing::Serial { baud: args.baud }
    } else {
        Timing::None
    };
    let sim = Simulator::new(
        SerialPort::new(device),
        args.rate,
        link_config(args, timing),
        arm(),
    );
    serve(sim, links, args.fast)
}
