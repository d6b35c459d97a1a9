//! The event loop of the simulated device, once, for the binary and the [`crate::bench`]:
//! a [`Simulator`] holds the device on its [`Port`], the two directions of the link
//! ([`Channel`]s with timing and faults) and the arm. The caller puts what the host
//! sent on the link with [`Simulator::send`], asks [`Simulator::next_event`] when
//! something is due, and at that time calls [`Simulator::step`], which delivers what
//! has arrived to the device, runs its due control ticks (the arm follows each
//! setpoint), queues its replies and telemetry on the link, and returns what has
//! reached the host.

use embedded_storage::nor_flash::NorFlash;
use teachonce_core::can::CanFrame;
use teachonce_core::device::Controller;
use teachonce_core::link::Instant;
use teachonce_core::Setpoint;

use crate::channel::{Channel, Faults, FrameSplitter, Item, Stats, Timing};
use crate::{SimArm, SimCanDevice, SimSerialDevice, SIM_FRAMES, SIM_SAMPLES, SIM_SEGMENTS};

/// The controller of the simulated device.
pub type SimController<F> = Controller<F, Vec<u8>, SIM_SAMPLES, SIM_FRAMES, SIM_SEGMENTS>;

/// The device's side of a link: what it takes from the wire and gives to it.
pub trait Port {
    /// What travels on the wire: a serial frame's bytes or a CAN frame.
    type Item: Item;
    /// The flash of the controller.
    type Flash: NorFlash;
    /// The controller.
    fn controller(&self) -> &SimController<Self::Flash>;
    /// The controller, mutably.
    fn controller_mut(&mut self) -> &mut SimController<Self::Flash>;
    /// Takes one item from the wire.
    fn receive(&mut self, now: Instant, item: &Self::Item);
    /// When [`Port::poll`] is due next.
    fn poll_at(&self) -> Option<Instant>;
    /// Runs the control loop at `now`; the setpoint of this tick, if one was due.
    fn poll(&mut self, now: Instant) -> Option<Setpoint>;
    /// Moves everything the device has to send into `out`, at `now`.
    fn transmit(&mut self, now: Instant, out: &mut Vec<Self::Item>);
}

/// The device on a byte stream; its output split into frames at the delimiters (so
/// that faults hit whole frames).
pub struct SerialPort<F: NorFlash> {
    /// The device.
    pub device: Box<SimSerialDevice<F>>,
    splitter: FrameSplitter,
}

impl<F: NorFlash> SerialPort<F> {
    /// `device` on a byte stream.
    pub fn new(device: SimSerialDevice<F>) -> Self {
        SerialPort {
            device: Box::new(device),
            splitter: FrameSplitter::default(),
        }
    }
}

impl<F: NorFlash> Port for SerialPort<F> {
    type Item = Vec<u8>;
    type Flash = F;

    fn controller(&self) -> &SimController<F> {
        &self.device.controller
    }

    fn controller_mut(&mut self) -> &mut SimController<F> {
        &mut self.device.controller
    }

    fn receive(&mut self, now: Instant, frame: &Vec<u8>) {
        self.device.receive(now, frame);
    }

    fn poll_at(&self) -> Option<Instant> {
        self.device.poll_at()
    }

    fn poll(&mut self, now: Instant) -> Option<Setpoint> {
        self.device.poll(now)
    }

    fn transmit(&mut self, _now: Instant, out: &mut Vec<Vec<u8>>) {
        let mut bytes = vec![0u8; self.device.pending()];
        let n = self.device.transmit(&mut bytes);
        out.extend(self.splitter.push(bytes.get(..n).unwrap_or_default()));
    }
}

/// The device on a CAN bus.
pub struct CanPort<F: NorFlash> {
    /// The device.
    pub device: Box<SimCanDevice<F>>,
}

impl<F: NorFlash> CanPort<F> {
    /// `device` on a CAN bus.
    pub fn new(device: SimCanDevice<F>) -> Self {
        CanPort {
            device: Box::new(device),
        }
    }
}

impl<F: NorFlash> Port for CanPort<F> {
    type Item = CanFrame;
    type Flash = F;

    fn controller(&self) -> &SimController<F> {
        &self.device.controller
    }

    fn controller_mut(&mut self) -> &mut SimController<F> {
        &mut self.device.controller
    }

    fn receive(&mut self, now: Instant, frame: &CanFrame) {
        self.device.receive_frame(now, frame);
    }

    fn poll_at(&self) -> Option<Instant> {
        self.device.poll_at()
    }

    fn poll(&mut self, now: Instant) -> Option<Setpoint> {
        self.device.poll(now)
    }

    fn transmit(&mut self, now: Instant, out: &mut Vec<CanFrame>) {
        // The reassembly timeout runs at every step, not only on control ticks.
        let _ = self.device.poll(now);
        while let Some(f) = self.device.transmit_frame::<CanFrame>() {
            out.push(f);
        }
    }
}

/// The simulated link: timing, faults each way, and the seed of the faults.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkConfig {
    /// Wire time of an item.
    pub timing: Timing,
    /// Faults from the host to the device.
    pub to_device: Faults,
    /// Faults from the device to the host.
    pub to_host: Faults,
    /// Seed of the fault generator.
    pub seed: u64,
}

/// The device on its port, the link both ways, and the arm.
pub struct Simulator<P: Port> {
    /// The device.
    pub port: P,
    to_device: Channel<P::Item>,
    to_host: Channel<P::Item>,
    /// The arm.
    pub arm: SimArm,
    /// Seconds per control tick.
    dt: f32,
}

impl<P: Port> Simulator<P> {
    /// `port`, ticking at `control_rate_hz`, on `link`, driving `arm`.
    pub fn new(port: P, control_rate_hz: u32, link: LinkConfig, arm: SimArm) -> Self {
        Simulator {
            port,
            to_device: Channel::new(link.timing, link.to_device, link.seed).bounded(),
            to_host: Channel::new(link.timing, link.to_host, link.seed ^ 0x5555),
            arm,
            dt: 1.0 / control_rate_hz.max(1) as f32,
        }
    }

    /// What the link did so far: to the device, to the host.
    pub fn stats(&self) -> (Stats, Stats) {
        (self.to_device.stats, self.to_host.stats)
    }

    /// Puts `item` from the host on the link at `now`.
    pub fn send(&mut self, now: Instant, item: P::Item) {
        self.to_device.send(now, item);
    }

    /// When something is due next: a control tick or an arrival either way.
    pub fn next_event(&self) -> Option<Instant> {
        [
            self.port.poll_at(),
            self.to_device.next_at(),
            self.to_host.next_at(),
        ]
        .into_iter()
        .flatten()
        .min()
    }

    /// Processes everything due at `now`: arrivals to the device, its due control
    /// ticks (each setpoint goes to the arm, then to `on_setpoint`), its output onto
    /// the link; returns the items that have reached the host by `now`.
    pub fn step(&mut self, now: Instant, mut on_setpoint: impl FnMut(Setpoint)) -> Vec<P::Item> {
        for item in self.to_device.arrived(now) {
            self.port.receive(now, &item);
        }
        while self.port.poll_at().is_some_and(|t| t <= now) {
            if let Some(sp) = self.port.poll(now) {
                let scene = self.port.controller().scene_objects();
                self.arm.follow(&sp, self.dt, scene);
                on_setpoint(sp);
            }
        }
        let mut out = Vec::new();
        self.port.transmit(now, &mut out);
        for item in out {
            self.to_host.send(now, item);
        }
        self.to_host.arrived(now)
    }
}
