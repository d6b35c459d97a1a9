//! `teachonce-firmware-sim`: the device controller of `teachonce-core` run as the
//! firmware runs it, on a host: a NOR flash image in a file (or in memory, with power
//! cuts for tests), a simulated link with bit-rate timing and seeded fault injection,
//! and a simulated arm that follows the setpoints. The binary puts it on a
//! pseudo-terminal, a TCP socket or a simulated CAN bus; [`bench`](mod@bench) runs it
//! in-process on a virtual clock for tests. Both run the one event loop of [`sim`].

#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod bench;
pub mod channel;
pub mod flash;
pub mod sim;

use teachonce_core::device::{CanDevice, ConfigError, DeviceConfig, SerialDevice, SlotLayout};
use teachonce_core::wire::Limits;
use teachonce_core::{Pose, Setpoint};

/// Sample capacity of the simulated device's program.
pub const SIM_SAMPLES: usize = 4096;
/// Frame capacity (start + 7 objects).
pub const SIM_FRAMES: usize = 8;
/// Segment capacity.
pub const SIM_SEGMENTS: usize = 64;
/// Bytes per bank: 256 KiB holds the largest program of these capacities.
pub const SIM_BANK_SIZE: u32 = 256 * 1024;
/// Program slots.
pub const SIM_SLOTS: u8 = 4;
/// Flash size: two banks per slot.
pub const SIM_FLASH_SIZE: usize = 2 * SIM_SLOTS as usize * SIM_BANK_SIZE as usize;

/// The simulated device on a byte stream.
pub type SimSerialDevice<F> = SerialDevice<F, Vec<u8>, SIM_SAMPLES, SIM_FRAMES, SIM_SEGMENTS>;
/// The simulated device on a CAN bus.
pub type SimCanDevice<F> = CanDevice<F, Vec<u8>, SIM_SAMPLES, SIM_FRAMES, SIM_SEGMENTS>;

/// The simulated device's configuration with these limits and key.
///
/// A key outside 16..=64 bytes is refused ([`ConfigError::BadKey`]), never dropped.
pub fn sim_config(
    limits: Limits,
    key: Option<&[u8]>,
    control_rate_hz: u32,
) -> Result<DeviceConfig, ConfigError> {
    let key = key
        .map(teachonce_core::device::sign::key_from)
        .transpose()?;
    Ok(DeviceConfig {
        control_rate_hz,
        layout: SlotLayout {
            base: 0,
            bank_size: SIM_BANK_SIZE,
            slots: SIM_SLOTS,
        },
        limits,
        key,
    })
}

/// The load buffer of the simulated device.
pub fn sim_buffer() -> Vec<u8> {
    vec![0u8; SIM_BANK_SIZE as usize]
}

/// A simulated arm: an ideal position-controlled tool that is commanded one setpoint
/// per control tick and follows it with a first-order lag.
#[derive(Clone, Debug)]
pub struct SimArm {
    /// The tool pose now.
    pub pose: Pose,
    /// The gripper opening now.
    pub gripper: f32,
    /// Time constant of the lag, s (0: exact).
    pub tau: f32,
    /// Setpoints received.
    pub commanded: u64,
    /// Largest distance between a setpoint and the tool, m.
    pub max_error: f32,
}

impl SimArm {
    /// An arm at `pose`.
    pub fn new(pose: Pose, tau: f32) -> Self {
        SimArm {
            pose,
            gripper: 0.0,
            tau,
            commanded: 0,
            max_error: 0.0,
        }
    }

    /// Follows `sp` for one tick of `dt` seconds.
    pub fn follow(&mut self, sp: &Setpoint, dt: f32) {
        let k = if self.tau > 0.0 {
            1.0 - (-dt / self.tau).exp()
        } else {
            1.0
        };
        for (p, s) in self.pose.position.iter_mut().zip(sp.pose.position.iter()) {
            *p += (s - *p) * k;
        }
        self.pose.orientation = sp.pose.orientation;
        self.gripper += (sp.gripper - self.gripper) * k;
        let e: f32 = self
            .pose
            .position
            .iter()
            .zip(sp.pose.position.iter())
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f32>()
            .sqrt();
        self.max_error = self.max_error.max(e);
        self.commanded += 1;
    }
}
