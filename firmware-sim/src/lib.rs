//! `teachonce-firmware-sim`: the device controller of `teachonce-core` run as the
//! firmware runs it, on a host: a NOR flash image in a file (or in memory, with power
//! cuts for tests), a simulated link with bit-rate timing and seeded fault injection,
//! and a simulated arm that follows the setpoints, its gripper holding what it closed
//! on. The binary puts it on a
//! pseudo-terminal, a TCP socket or a simulated CAN bus; [`bench`](mod@bench) runs it
//! in-process on a virtual clock for tests. Both run the one event loop of [`sim`].

#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod bench;
pub mod channel;
pub mod flash;
pub mod sim;

use teachonce_core::behavior::{GraspConfig, GripEdge, GripTracker};
use teachonce_core::device::{
    CanDevice, ConfigError, DeviceConfig, SerialDevice, SlotLayout, TripCounter,
};
use teachonce_core::wire::Limits;
use teachonce_core::{Name, Pose, SceneObject, Setpoint};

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
/// Where the boot counter (the session nonce of a keyed device) is: two sectors
/// after the slots.
pub const SIM_TRIP_COUNTER: u32 = 2 * SIM_SLOTS as u32 * SIM_BANK_SIZE;
/// Flash size: two banks per slot, then the boot counter's two sectors.
pub const SIM_FLASH_SIZE: usize = SIM_TRIP_COUNTER as usize + 2 * flash::SECTOR;
/// The watchdog's timeout on a real-time clock.
pub const SIM_WATCHDOG: std::time::Duration = std::time::Duration::from_millis(500);

/// The simulated device on a byte stream.
pub type SimSerialDevice<F> = SerialDevice<F, Vec<u8>, SIM_SAMPLES, SIM_FRAMES, SIM_SEGMENTS>;
/// The simulated device on a CAN bus.
pub type SimCanDevice<F> = CanDevice<F, Vec<u8>, SIM_SAMPLES, SIM_FRAMES, SIM_SEGMENTS>;

/// The simulated device's configuration with these limits and key and the boot
/// counter at [`SIM_TRIP_COUNTER`]; no watchdog (the binary sets [`SIM_WATCHDOG`] on
/// a real-time clock; a virtual one cannot be compared with the host's).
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
        trip_counter: Some(TripCounter {
            address: SIM_TRIP_COUNTER,
        }),
        watchdog: None,
    })
}

/// The load buffer of the simulated device.
pub fn sim_buffer() -> Vec<u8> {
    vec![0u8; SIM_BANK_SIZE as usize]
}

/// An object in the simulated gripper.
#[derive(Clone, Debug, PartialEq)]
pub struct Held {
    /// The object as it was grasped.
    pub object: SceneObject,
    /// Its pose in the tool frame (`object2tool`), fixed while held.
    pub in_tool: Pose,
}

/// A grasp or a release of the simulated gripper.
#[derive(Clone, Debug, PartialEq)]
pub struct Grip {
    /// Setpoints received when it happened.
    pub commanded: u64,
    /// The object.
    pub object: Name,
    /// Grasped (`true`) or released.
    pub grasped: bool,
    /// The object's pose then (`object2world`; where a release puts it down).
    pub pose: Pose,
}

/// A simulated arm: an ideal position-controlled tool that is commanded one setpoint
/// per control tick and follows it with a first-order lag. Its gripper holds what it
/// closed on: a closing (read with the hysteresis of the core's [`GraspConfig`], as
/// learning reads the demonstration's grasps) with the tool within an object's radius
/// of the device's current scene grasps the nearest such object, which then moves
/// with the tool until the gripper opens and puts it down there.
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
    /// The object in the gripper.
    pub held: Option<Held>,
    /// Every grasp and release, in order.
    pub grips: Vec<Grip>,
    grip: Option<GripTracker>,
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
            held: None,
            grips: Vec::new(),
            grip: None,
        }
    }

    /// Where the held object is now.
    pub fn held_pose(&self) -> Option<Pose> {
        let held = self.held.as_ref()?;
        let tool = self.pose.try_isometry().ok()?;
        Some(Pose::from_isometry(
            &(tool * held.in_tool.try_isometry().ok()?),
        ))
    }

    /// Follows `sp` for one tick of `dt` seconds, the gripper closing on the objects
    /// of `scene`.
    pub fn follow(&mut self, sp: &Setpoint, dt: f32, scene: &[SceneObject]) {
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
        let opening = self.gripper;
        let edge = self
            .grip
            .get_or_insert_with(|| GripTracker::new(&GraspConfig::default(), opening))
            .step(opening);
        match edge {
            Some(GripEdge::Closed) => self.grasp(scene),
            Some(GripEdge::Opened) => self.release(),
            None => {}
        }
    }

    fn grasp(&mut self, scene: &[SceneObject]) {
        let tool = self.pose.point();
        let distance = |o: &SceneObject| (o.pose.point() - tool).norm();
        let nearest = scene
            .iter()
            .filter(|o| distance(o) <= o.radius)
            .min_by(|a, b| distance(a).total_cmp(&distance(b)));
        let (Some(object), Ok(tool_iso)) = (nearest, self.pose.try_isometry()) else {
            return;
        };
        let Ok(object_iso) = object.pose.try_isometry() else {
            return;
        };
        self.grips.push(Grip {
            commanded: self.commanded,
            object: object.name.clone(),
            grasped: true,
            pose: object.pose,
        });
        self.held = Some(Held {
            object: object.clone(),
            in_tool: Pose::from_isometry(&(tool_iso.inverse() * object_iso)),
        });
    }

    fn release(&mut self) {
        let pose = self.held_pose();
        if let (Some(held), Some(pose)) = (self.held.take(), pose) {
            self.grips.push(Grip {
                commanded: self.commanded,
                object: held.object.name,
                grasped: false,
                pose,
            });
        }
    }
}
