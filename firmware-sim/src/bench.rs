//! The simulated device in-process on a virtual clock: the host side sends and
//! receives datagrams, the bench moves them over simulated channels (timing, faults)
//! to the device, runs its control loop and the arm, and jumps the clock from event to
//! event. Deterministic for a given seed; used by the tests of `teachonce push`/`run`.

use std::time::Duration;

use embedded_storage::nor_flash::NorFlash;
use teachonce_core::can::{reply_id, request_id, CanFrame, FrameFormat, Reassembler, Segmenter};
use teachonce_core::device::{ConfigError, Controller, DeviceConfig};
use teachonce_core::link::Instant;
use teachonce_core::serial::{encode_frame, Feed, FrameAccumulator, MAX_FRAME};
use teachonce_core::wire::MAX_DATAGRAM;
use teachonce_core::{Pose, Setpoint};

use crate::channel::{Channel, Faults, FrameSplitter, Timing};
use crate::{
    sim_buffer, SimArm, SimCanDevice, SimSerialDevice, SIM_FRAMES, SIM_SAMPLES, SIM_SEGMENTS,
};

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

enum Side<F: NorFlash> {
    Serial {
        device: Box<SimSerialDevice<F>>,
        to_device: Channel<Vec<u8>>,
        to_host: Channel<Vec<u8>>,
        splitter: FrameSplitter,
        host_rx: Box<FrameAccumulator<MAX_FRAME>>,
    },
    Can {
        device: Box<SimCanDevice<F>>,
        to_device: Channel<CanFrame>,
        to_host: Channel<CanFrame>,
        host_tx: Box<Segmenter>,
        host_rx: Box<Reassembler<MAX_DATAGRAM>>,
    },
}

/// See the module documentation.
pub struct Bench<F: NorFlash> {
    side: Side<F>,
    now: Instant,
    rate: u32,
    /// The arm.
    pub arm: SimArm,
    /// Every setpoint commanded, in order.
    pub setpoints: Vec<Setpoint>,
    inbox: std::collections::VecDeque<Vec<u8>>,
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
        let side = match link {
            BenchLink::Serial { baud } => {
                let timing = Timing::Serial { baud };
                Side::Serial {
                    device: Box::new(SimSerialDevice::new(flash, sim_buffer(), config)?),
                    to_device: Channel::new(timing, to_device, seed),
                    to_host: Channel::new(timing, to_host, seed ^ 0x5555),
                    splitter: FrameSplitter::default(),
                    host_rx: Box::new(FrameAccumulator::new()),
                }
            }
            BenchLink::Can {
                bitrate,
                format,
                node,
            } => {
                let timing = Timing::Can { bitrate };
                Side::Can {
                    device: Box::new(SimCanDevice::new(
                        flash,
                        sim_buffer(),
                        config,
                        node,
                        format,
                    )?),
                    to_device: Channel::new(timing, to_device, seed),
                    to_host: Channel::new(timing, to_host, seed ^ 0x5555),
                    host_tx: Box::new(Segmenter::new(request_id(node), format)),
                    host_rx: Box::new(Reassembler::new(reply_id(node), Duration::from_millis(100))),
                }
            }
        };
        Ok(Bench {
            side,
            now: Instant::ZERO,
            rate,
            arm: SimArm::new(Pose::IDENTITY, 0.0),
            setpoints: Vec::new(),
            inbox: std::collections::VecDeque::new(),
        })
    }

    /// The virtual time.
    pub fn now(&self) -> Instant {
        self.now
    }

    /// The controller (to inspect flash and state).
    pub fn controller(
        &mut self,
    ) -> &mut Controller<F, Vec<u8>, SIM_SAMPLES, SIM_FRAMES, SIM_SEGMENTS> {
        match &mut self.side {
            Side::Serial { device, .. } => &mut device.controller,
            Side::Can { device, .. } => &mut device.controller,
        }
    }

    /// Sends a datagram from the host at the current time.
    pub fn send(&mut self, datagram: &[u8]) {
        let now = self.now;
        match &mut self.side {
            Side::Serial { to_device, .. } => {
                let mut frame = vec![0u8; datagram.len() + datagram.len() / 254 + 2];
                if let Ok(n) = encode_frame(datagram, &mut frame) {
                    frame.truncate(n);
                    to_device.send(now, frame);
                }
            }
            Side::Can {
                to_device, host_tx, ..
            } => {
                if host_tx.load(datagram).is_ok() {
                    while let Some(Ok(f)) = host_tx.next_frame::<CanFrame>() {
                        to_device.send(now, f);
                    }
                }
            }
        }
    }

    fn next_event(&self) -> Option<Instant> {
        let (a, b, c) = match &self.side {
            Side::Serial {
                device,
                to_device,
                to_host,
                ..
            } => (device.poll_at(), to_device.next_at(), to_host.next_at()),
            Side::Can {
                device,
                to_device,
                to_host,
                ..
            } => (device.poll_at(), to_device.next_at(), to_host.next_at()),
        };
        [a, b, c].into_iter().flatten().min()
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
        let dt = 1.0 / self.rate as f32;
        let inbox = &mut self.inbox;
        match &mut self.side {
            Side::Serial {
                device,
                to_device,
                to_host,
                splitter,
                host_rx,
            } => {
                for frame in to_device.arrived(now) {
                    device.receive(now, &frame);
                }
                while device.poll_at().is_some_and(|t| t <= now) {
                    if let Some(sp) = device.poll(now) {
                        self.arm.follow(&sp, dt);
                        self.setpoints.push(sp);
                    }
                }
                let mut out = vec![0u8; device.pending()];
                let n = device.transmit(&mut out);
                for frame in splitter.push(&out[..n]) {
                    to_host.send(now, frame);
                }
                for frame in to_host.arrived(now) {
                    let mut input: &[u8] = &frame;
                    loop {
                        match host_rx.feed(input) {
                            Feed::Consumed => break,
                            Feed::Dropped { remaining, .. } => input = remaining,
                            Feed::Datagram {
                                datagram,
                                remaining,
                            } => {
                                inbox.push_back(datagram.to_vec());
                                input = remaining;
                            }
                        }
                    }
                }
            }
            Side::Can {
                device,
                to_device,
                to_host,
                host_rx,
                ..
            } => {
                for frame in to_device.arrived(now) {
                    device.receive_frame(now, &frame);
                }
                while device.poll_at().is_some_and(|t| t <= now) {
                    if let Some(sp) = device.poll(now) {
                        self.arm.follow(&sp, dt);
                        self.setpoints.push(sp);
                    }
                }
                let _ = device.poll(now);
                while let Some(f) = device.transmit_frame::<CanFrame>() {
                    to_host.send(now, f);
                }
                for frame in to_host.arrived(now) {
                    if let Some(Ok(d)) = host_rx.push(now, &frame) {
                        inbox.push_back(d.to_vec());
                    }
                }
            }
        }
        self.inbox.pop_front()
    }
}
