//! `teachonce-firmware-sim`: the device controller as firmware, on a pseudo-terminal,
//! a TCP socket or a simulated CAN bus. The first line on stdout is where to connect.
#![deny(unsafe_code)]

use std::io::{self, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::os::fd::{AsFd, OwnedFd};
use std::path::PathBuf;
use std::time::Duration;

use clap::Parser;
use embedded_can::Frame;
use teachonce_core::can::{decode_record, encode_record, CanFrame, FrameFormat, RECORD_LEN};
use teachonce_core::link::Instant;
use teachonce_core::wire::Limits;
use teachonce_firmware_sim::channel::{Channel, Faults, FrameSplitter, Timing};
use teachonce_firmware_sim::flash::FileFlash;
use teachonce_firmware_sim::{
    sim_buffer, sim_config, SimArm, SimCanDevice, SimSerialDevice, SIM_FLASH_SIZE,
};

/// Simulated teachonce device: flash image, clock, arm, and a link.
#[derive(Parser, Debug)]
#[command(name = "teachonce-firmware-sim", version)]
struct Args {
    /// Create a pseudo-terminal and print its path (the serial port to use).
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
    /// Seed of the fault generator.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Workspace box, `xmin,ymin,zmin,xmax,ymax,zmax` (m).
    #[arg(long, value_delimiter = ',', num_args = 6)]
    workspace: Option<Vec<f32>>,
    /// Largest tool speed, m/s.
    #[arg(long)]
    max_speed: Option<f32>,
    /// Largest tool acceleration, m/s^2.
    #[arg(long)]
    max_acceleration: Option<f32>,
    /// Gripper range `min,max` (m).
    #[arg(long, value_delimiter = ',', num_args = 2)]
    gripper: Option<Vec<f32>>,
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
    },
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
            ByteLink::Tcp { listener, client } => {
                if client.is_none() {
                    let mut fds = [PollFd::new(listener.as_fd(), PollFlags::POLLIN)];
                    if poll(&mut fds, ms).map_err(io::Error::from)? == 0 {
                        return Ok(0);
                    }
                    let (s, peer) = listener.accept()?;
                    s.set_nodelay(true)?;
                    log::info!("host connected from {peer}");
                    *client = Some(s);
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
                    Ok(0) | Err(_) => {
                        log::info!("host disconnected");
                        *client = None;
                        Ok(0)
                    }
                    Ok(n) => Ok(n),
                }
            }
        }
    }

    fn write(&mut self, bytes: &[u8]) {
        let r = match self {
            ByteLink::Pty { master, .. } => master.write_all(bytes),
            ByteLink::Tcp { client, .. } => match client.as_mut() {
                Some(c) => c.write_all(bytes),
                None => Ok(()),
            },
        };
        if let Err(e) = r {
            log::debug!("write failed: {e}");
        }
    }
}

fn open_pty() -> io::Result<(ByteLink, PathBuf)> {
    use nix::sys::termios::{self, SetArg};
    let pty = nix::pty::openpty(None, None).map_err(io::Error::from)?;
    let path = nix::unistd::ttyname(&pty.slave).map_err(io::Error::from)?;
    let mut t = termios::tcgetattr(&pty.slave).map_err(io::Error::from)?;
    termios::cfmakeraw(&mut t);
    termios::tcsetattr(&pty.slave, SetArg::TCSANOW, &t).map_err(io::Error::from)?;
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
    if let Err(e) = run(args) {
        eprintln!("teachonce-firmware-sim: error: {e}");
        std::process::exit(1);
    }
}

fn limits(args: &Args) -> Limits {
    let mut l = Limits::default();
    if let Some(w) = &args.workspace {
        l.workspace_min = [w[0], w[1], w[2]];
        l.workspace_max = [w[3], w[4], w[5]];
    }
    if let Some(v) = args.max_speed {
        l.max_speed = v;
    }
    if let Some(a) = args.max_acceleration {
        l.max_acceleration = a;
    }
    if let Some(g) = &args.gripper {
        l.gripper_min = g[0];
        l.gripper_max = g[1];
    }
    l
}

fn run(args: Args) -> Result<(), String> {
    let key = match &args.key {
        Some(p) => Some(std::fs::read(p).map_err(|e| format!("{}: {e}", p.display()))?),
        None => None,
    };
    let flash = FileFlash::open(&args.flash, SIM_FLASH_SIZE).map_err(|e| e.to_string())?;
    let config = sim_config(limits(&args), key.as_deref(), args.rate);
    let faults = Faults {
        drop: args.drop,
        corrupt: args.corrupt,
        duplicate: args.duplicate,
        delay_max: Duration::from_millis(args.delay_ms),
    };
    let mut clock = Clock {
        fast: args.fast,
        epoch: std::time::Instant::now(),
        virtual_now: Instant::ZERO,
        last_wall: std::time::Instant::now(),
    };
    let dt = 1.0 / args.rate.max(1) as f32;
    let mut arm = SimArm::new(teachonce_core::Pose::IDENTITY, 0.005);
    if let Some(addr) = &args.can {
        let listener = TcpListener::bind(addr).map_err(|e| format!("--can {addr}: {e}"))?;
        println!("{}", listener.local_addr().map_err(|e| e.to_string())?);
        let _ = io::stdout().flush();
        let format = if args.fd {
            FrameFormat::Fd
        } else {
            FrameFormat::Classic
        };
        let mut device = Box::new(
            SimCanDevice::new(flash, sim_buffer(), config, args.node, format)
                .map_err(|e| format!("{e:?}"))?,
        );
        log::info!(
            "CAN node {} on the simulated bus {addr}, {} bit/s",
            args.node,
            args.bitrate
        );
        let timing = Timing::Can {
            bitrate: args.bitrate,
        };
        let mut to_device: Channel<CanFrame> = Channel::new(timing, faults, args.seed);
        let mut to_host: Channel<CanFrame> = Channel::new(timing, faults, args.seed ^ 0x5555);
        let mut link = ByteLink::Tcp {
            listener,
            client: None,
        };
        let mut partial: Vec<u8> = Vec::new();
        loop {
            let next = [device.poll_at(), to_device.next_at(), to_host.next_at()]
                .into_iter()
                .flatten()
                .min();
            let wait = clock.wait(next);
            let mut buf = [0u8; 8192];
            let n = link.read(&mut buf, wait).map_err(|e| e.to_string())?;
            let now = clock.now();
            partial.extend_from_slice(&buf[..n]);
            while partial.len() >= RECORD_LEN {
                let record: [u8; RECORD_LEN] =
                    partial[..RECORD_LEN].try_into().unwrap_or([0; RECORD_LEN]);
                partial.drain(..RECORD_LEN);
                if let Some(f) = decode_record(&record) {
                    to_device.send(now, f);
                }
            }
            let next = [device.poll_at(), to_device.next_at(), to_host.next_at()]
                .into_iter()
                .flatten()
                .min();
            clock.advance(next.filter(|_| n == 0));
            let now = clock.now();
            for f in to_device.arrived(now) {
                device.receive_frame(now, &f);
            }
            while device.poll_at().is_some_and(|t| t <= now) {
                if let Some(sp) = device.poll(now) {
                    arm.follow(&sp, dt);
                }
            }
            let _ = device.poll(now);
            while let Some(f) = device.transmit_frame::<CanFrame>() {
                to_host.send(now, f);
            }
            for f in to_host.arrived(now) {
                if f.dlc() <= 64 {
                    link.write(&encode_record(&f));
                }
            }
        }
    }
    let mut link = if args.pty {
        let (link, path) =
            open_pty().map_err(|e| format!("cannot create a pseudo-terminal: {e}"))?;
        println!("{}", path.display());
        link
    } else if let Some(addr) = &args.tcp {
        let listener = TcpListener::bind(addr).map_err(|e| format!("--tcp {addr}: {e}"))?;
        println!("{}", listener.local_addr().map_err(|e| e.to_string())?);
        ByteLink::Tcp {
            listener,
            client: None,
        }
    } else {
        return Err("no link; fix: pass --pty, --tcp ADDR or --can ADDR".into());
    };
    let _ = io::stdout().flush();
    let mut device =
        Box::new(SimSerialDevice::new(flash, sim_buffer(), config).map_err(|e| format!("{e:?}"))?);
    log::info!(
        "serial device at {} baud, control rate {} Hz, {} clock{}",
        args.baud,
        args.rate,
        if args.fast {
            "fast virtual"
        } else {
            "real-time"
        },
        if key.is_some() { ", keyed" } else { "" }
    );
    let timing = if args.baud > 0 {
        Timing::Serial { baud: args.baud }
    } else {
        Timing::None
    };
    let mut to_device: Channel<Vec<u8>> = Channel::new(timing, faults, args.seed);
    let mut to_host: Channel<Vec<u8>> = Channel::new(timing, faults, args.seed ^ 0x5555);
    let mut from_host = FrameSplitter::default();
    let mut from_device = FrameSplitter::default();
    let mut last_state = device.controller.status().state;
    loop {
        let next = [device.poll_at(), to_device.next_at(), to_host.next_at()]
            .into_iter()
            .flatten()
            .min();
        let wait = clock.wait(next);
        let mut buf = [0u8; 8192];
        let n = link.read(&mut buf, wait).map_err(|e| e.to_string())?;
        let now = clock.now();
        for frame in from_host.push(&buf[..n]) {
            to_device.send(now, frame);
        }
        let next = [device.poll_at(), to_device.next_at(), to_host.next_at()]
            .into_iter()
            .flatten()
            .min();
        clock.advance(next.filter(|_| n == 0));
        let now = clock.now();
        for frame in to_device.arrived(now) {
            device.receive(now, &frame);
        }
        while device.poll_at().is_some_and(|t| t <= now) {
            if let Some(sp) = device.poll(now) {
                arm.follow(&sp, dt);
            }
        }
        let mut out = vec![0u8; device.pending()];
        let m = device.transmit(&mut out);
        for frame in from_device.push(&out[..m]) {
            to_host.send(now, frame);
        }
        for frame in to_host.arrived(now) {
            link.write(&frame);
        }
        let status = device.controller.status();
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
    }
}
