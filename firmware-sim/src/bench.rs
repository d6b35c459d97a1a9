//! The simulated device in-process on a virtual clock: the host side sends and
//! receives datagrams, the bench frames them for the link (COBS or CAN segments), runs
//! the [`Simulator`] and jumps the clock from event to event. Deterministic for a
//! given seed; used by the tests of `teachonce push`/`run`.

use std::collections::VecDeque;
use std::time::Duration;

use embedded_storage::nor_flash::NorFlash;
use teachonce_core::can::{reply_id, request_id, FrameFormat, Reassembler, Segmenter};
use teachonce_core::device::{ConfigError, DeviceConfig};
use teachonce_core::link::Instant;
use teachonce_core::serial::{encode_frame, max_frame_len, FrameAccumulator, MAX_FRAME};
use teachonce_core::wire::MAX_DATAGRAM;
use teachonce_core::{Pose, Setpoint};

use crate::channel::{Faults, Stats, Timing};
use crate::sim::{CanPort, LinkConfig, Port, SerialPort, SimController, Simulator};
use crate::{sim_buffer, SimArm, SimCanDevice, SimSerialDevice};

/// The link of a bench.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BenchLink {
    /// A UART at `baud`.
    Serial {
        /// Baud.
        baud: u32,
    },
    /// A CAN bus.
    Can {
        /// Bits per second.
        bitrate: u32,
        /// Classic or FD frames.
        format: FrameFormat,
        /// The device's node id.
        node: u8,
    },
}

/// The simulator and the host's end of its link.
enum Side<F: NorFlash> {
    Serial {
        sim: Simulator<SerialPort<F>>,
        host_rx: Box<FrameAccumulator<MAX_FRAME>>,
    },
    Can {
        sim: Simulator<CanPort<F>>,
        host_tx: Box<Segmenter>,
        host_rx: Box<Reassembler<MAX_DATAGRAM>>,
    },
}

/// See the module documentation.
pub struct Bench<F: NorFlash> {
    side: Side<F>,
    now: Instant,
    /// Every setpoint commanded, in order.
    pub setpoints: Vec<Setpoint>,
    inbox: VecDeque<Vec<u8>>,
}

impl<F: NorFlash> Bench<F> {
    /// A bench with the device on `flash`; `to_device` and `to_host` faults, `seed`.
    pub fn new(
        flash: F,
        config: DeviceConfig,
        link: BenchLink,
        to_device: Faults,
        to_host: Faults,
        seed: u64,
    ) -> Result<Self, ConfigError> {
        let rate = config.control_rate_hz;
        let arm = SimArm::new(Pose::IDENTITY, 0.0);
        let link_config = |timing| LinkConfig {
            timing,
            to_device,
            to_host,
            seed,
        };
        let side = match link {
            BenchLink::Serial { baud } => {
                let device = SimSerialDevice::new(flash, sim_buffer(), config)?;
                Side::Serial {
                    sim: Simulator::new(
                        SerialPort::new(device),
                        rate,
                        link_config(Timing::Serial { baud }),
                        arm,
                    ),
                    host_rx: Box::new(FrameAccumulator::new()),
                }
            }
            BenchLink::Can {
                bitrate,
                format,
                node,
            } => {
                let device = SimCanDevice::new(flash, sim_buffer(), config, node, format)?;
                Side::Can {
                    sim: Simulator::new(
                        CanPort::new(device),
                        rate,
                        link_config(Timing::Can { bitrate }),
                        arm,
                    ),
                    host_tx: Box::new(Segmenter::new(request_id(node), format)),
                    host_rx: Box::new(Reassembler::new(reply_id(node), Duration::from_millis(100))),
                }
            }
        };
        Ok(Bench {
            side,
            now: Instant::ZERO,
            setpoints: Vec::new(),
            inbox: VecDeque::new(),
        })
    }

    /// The virtual time.
    pub fn now(&self) -> Instant {
        self.now
    }

    /// The controller (to inspect flash and state).
    pub fn controller(&mut self) -> &mut SimController<F> {
        match &mut self.side {
            Side::Serial { sim, .. } => sim.port.controller_mut(),
            Side::Can { sim, .. } => sim.port.controller_mut(),
        }
    }

    /// The arm.
    pub fn arm(&self) -> &SimArm {
        match &self.side {
            Side::Serial { sim, .. } => &sim.arm,
            Side::Can { sim, .. } => &sim.arm,
        }
    }

    /// Whether the link is a CAN bus (a datagram goes in many frames).
    pub fn link_is_can(&self) -> bool {
        matches!(self.side, Side::Can { .. })
    }

    /// What the link did so far: to the device, to the host.
    pub fn stats(&self) -> (Stats, Stats) {
        match &self.side {
            Side::Serial { sim, .. } => sim.stats(),
            Side::Can { sim, .. } => sim.stats(),
        }
    }

    /// Sends a datagram from the host at the current time.
    pub fn send(&mut self, datagram: &[u8]) {
        let now = self.now;
        match &mut self.side {
            Side::Serial { sim, .. } => {
                let mut frame = vec![0u8; max_frame_len(datagram.len())];
                if let Ok(n) = encode_frame(datagram, &mut frame) {
                    frame.truncate(n);
                    sim.send(now, frame);
                }
            }
            Side::Can { sim, host_tx, .. } => {
                if host_tx.load(datagram).is_ok() {
                    while let Some(Ok(f)) = host_tx.next_frame() {
                        sim.send(now, f);
                    }
                }
            }
        }
    }

    fn next_event(&self) -> Option<Instant> {
        match &self.side {
            Side::Serial { sim, .. } => sim.next_event(),
            Side::Can { sim, .. } => sim.next_event(),
        }
    }

    /// Runs the simulation until a datagram reaches the host (returned) or `deadline`.
    pub fn recv(&mut self, deadline: Instant) -> Option<Vec<u8>> {
        loop {
            if let Some(d) = self.step_at(self.now) {
                return Some(d);
            }
            match self.next_event() {
                Some(t) if t <= deadline => self.now = self.now.max(t),
                _ => {
                    self.now = self.now.max(deadline);
                    return self.step_at(self.now);
                }
            }
        }
    }

    /// Runs until `t`, discarding what reaches the host.
    pub fn run_until(&mut self, t: Instant) {
        while self.recv(t).is_some() {}
    }

    /// Processes everything due at `now`; the first datagram that reached the host.
    fn step_at(&mut self, now: Instant) -> Option<Vec<u8>> {
        if let Some(d) = self.inbox.pop_front() {
            return Some(d);
        }
        let setpoints = &mut self.setpoints;
        let inbox = &mut self.inbox;
        match &mut self.side {
            Side::Serial { sim, host_rx } => {
                for frame in sim.step(now, |sp| setpoints.push(sp)) {
                    // A frame the framing drops (a fault of the link) never reaches
                    // the host, as on a real serial line.
                    host_rx.feed_datagrams(&frame, |datagram| {
                        if let Ok(d) = datagram {
                            inbox.push_back(d.to_vec());
                        }
                    });
                }
            }
            Side::Can { sim, host_rx, .. } => {
                for frame in sim.step(now, |sp| setpoints.push(sp)) {
                    if let Some(Ok(d)) = host_rx.push(now, &frame) {
                        inbox.push_back(d.to_vec());
                    }
                }
            }
        }
        self.inbox.pop_front()
    }
}
