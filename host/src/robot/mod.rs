//! Robot profiles: the published limits of real arms (Cartesian, as their streaming
//! interfaces check the commanded tool pose, and per joint) and their kinematics
//! (`--robot NAME`, `teachonce robots`). Every figure names its source; where a
//! maker publishes none, the profile says so and the value is teachonce's choice.

pub mod check;
pub mod kinematics;
pub mod urdf;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use teachonce_core::TimeLimits;

use kinematics::Chain;

/// Share of a profile's published limits that time scaling plans within by default
/// (`--limit-scale`): headroom for what the scaler and the filter leave to rounding
/// and for the arm's own controller.
pub const DEFAULT_LIMIT_SCALE: f32 = 0.95;

/// Limits of one joint: rad, rad/s, rad/s², rad/s³.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLimits {
    /// Lowest angle.
    pub lower: f64,
    /// Highest angle.
    pub upper: f64,
    /// Speed.
    pub velocity: f64,
    /// Acceleration.
    pub acceleration: f64,
    /// Jerk.
    pub jerk: f64,
}

/// How the profile's kinematics are given.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Kinematics {
    /// Modified DH rows `(alpha_(i-1), d_i, a_(i-1))`, the flange along the last z.
    ModifiedDh {
        /// The rows.
        rows: &'static [(f64, f64, f64)],
        /// Flange offset along the last joint's z, m.
        flange: f64,
    },
    /// Standard DH rows `(d_i, a_i, alpha_i)`.
    StandardDh {
        /// The rows.
        rows: &'static [(f64, f64, f64)],
    },
}

/// A robot profile.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RobotProfile {
    /// `--robot` name.
    pub name: &'static str,
    /// The arm.
    pub description: &'static str,
    /// Cartesian limits of the tool (linear and angular speed, acceleration, jerk).
    pub cartesian: TimeLimits,
    /// Per joint, base first.
    pub joints: &'static [JointLimits],
    /// A posture away from limits and singularities that a redundant arm's inverse
    /// kinematics is pulled toward (and the seed without `--start-joints`).
    pub rest: &'static [f64],
    /// The kinematics from the base to the flange.
    pub kinematics: Kinematics,
    /// `tool2flange`: rotation about the flange's z (rad), then offset along z (m).
    pub tool_yaw: f64,
    /// See `tool_yaw`.
    pub tool_z: f64,
    /// Where the figures come from.
    pub sources: &'static str,
}

impl RobotProfile {
    /// The kinematic chain from the base to the tool centre point.
    pub fn chain(&self) -> Chain {
        let tool = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.tool_yaw),
        ) * Translation3::new(0.0, 0.0, self.tool_z);
        match self.kinematics {
            Kinematics::ModifiedDh { rows, flange } => Chain::from_modified_dh(rows, flange, tool),
            Kinematics::StandardDh { rows } => Chain::from_standard_dh(rows, tool),
        }
    }

    /// The Cartesian limits time scaling plans within: the published ones times
    /// `scale`.
    pub fn planning_limits(&self, scale: f32) -> TimeLimits {
        let c = &self.cartesian;
        TimeLimits {
            max_speed: c.max_speed * scale,
            max_acceleration: c.max_acceleration * scale,
            max_angular_speed: c.max_angular_speed * scale,
            max_angular_acceleration: c.max_angular_acceleration * scale,
            max_jerk: c.max_jerk * scale,
            max_angular_jerk: c.max_angular_jerk * scale,
            blend_time: 0.0,
        }
    }
}

const PI_2: f64 = core::f64::consts::FRAC_PI_2;
const PI_4: f64 = core::f64::consts::FRAC_PI_4;

const fn deg(d: f64) -> f64 {
    d.to_radians()
}

const fn joint(lower: f64, upper: f64, velocity: f64, acceleration: f64, jerk: f64) -> JointLimits {
    JointLimits {
        lower,
        upper,
        velocity,
        acceleration,
        jerk,
    }
}

/// Franka's Cartesian limits (the FCI's).
const FRANKA_CARTESIAN: TimeLimits = TimeLimits {
    max_speed: 1.7,
    max_acceleration: 13.0,
    max_angular_speed: 2.5,
    max_angular_acceleration: 25.0,
    max_jerk: 6500.0,
    max_angular_jerk: 12500.0,
    blend_time: 0.0,
};

/// Franka's modified DH rows and the flange 0.107 m along the last z (Panda and FR3).
const FRANKA_KINEMATICS: Kinematics = Kinematics::ModifiedDh {
    rows: FRANKA_DH,
    flange: 0.107,
};

/// Panda and FR3: modified DH (Craig), franka_description / the FCI documentation.
const FRANKA_DH: &[(f64, f64, f64)] = &[
    (0.0, 0.333, 0.0),
    (-PI_2, 0.0, 0.0),
    (PI_2, 0.316, 0.0),
    (PI_2, 0.0, 0.0825),
    (-PI_2, 0.384, -0.0825),
    (PI_2, 0.0, 0.0),
    (PI_2, 0.0, 0.088),
];

const PANDA_JOINTS: &[JointLimits] = &[
    joint(-2.8973, 2.8973, 2.175, 15.0, 7500.0),
    joint(-1.7628, 1.7628, 2.175, 7.5, 3750.0),
    joint(-2.8973, 2.8973, 2.175, 10.0, 5000.0),
    joint(-3.0718, -0.0698, 2.175, 12.5, 6250.0),
    joint(-2.8973, 2.8973, 2.61, 15.0, 7500.0),
    joint(-0.0175, 3.7525, 2.61, 20.0, 10000.0),
    joint(-2.8973, 2.8973, 2.61, 20.0, 10000.0),
];

const FR3_JOINTS: &[JointLimits] = &[
    joint(-2.7437, 2.7437, 2.62, 10.0, 5000.0),
    joint(-1.7837, 1.7837, 2.62, 10.0, 5000.0),
    joint(-2.9007, 2.9007, 2.62, 10.0, 5000.0),
    joint(-3.0421, -0.1518, 2.62, 10.0, 5000.0),
    joint(-2.8065, 2.8065, 5.26, 10.0, 5000.0),
    joint(0.5445, 4.5169, 4.18, 10.0, 5000.0),
    joint(-3.0159, 3.0159, 5.26, 10.0, 5000.0),
];

/// Franka's "ready" posture (franka_ros, MoveIt's `ready`).
const FRANKA_REST: &[f64] = &[0.0, -PI_4, 0.0, -3.0 * PI_4, 0.0, PI_2, PI_4];

/// KUKA LBR iiwa 14 R820: standard DH (d, a, alpha), flange 0.126 m after joint 7.
const IIWA14_DH: &[(f64, f64, f64)] = &[
    (0.36, 0.0, -PI_2),
    (0.0, 0.0, PI_2),
    (0.42, 0.0, PI_2),
    (0.0, 0.0, -PI_2),
    (0.4, 0.0, -PI_2),
    (0.0, 0.0, PI_2),
    (0.126, 0.0, 0.0),
];

const IIWA14_REST: &[f64] = &[0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0];

/// Universal Robots UR5e: standard DH (d, a, alpha), UR's published table.
const UR5E_DH: &[(f64, f64, f64)] = &[
    (0.1625, 0.0, PI_2),
    (0.0, -0.425, 0.0),
    (0.0, -0.3922, 0.0),
    (0.1333, 0.0, PI_2),
    (0.0997, 0.0, -PI_2),
    (0.0996, 0.0, 0.0),
];

const UR5E_REST: &[f64] = &[0.0, -1.9, 1.9, -1.57, -1.57, 0.0];

/// An iiwa joint: `+-range` degrees, `velocity` deg/s; acceleration and jerk are
/// not published (teachonce's choice).
const fn iiwa(range: f64, velocity: f64) -> JointLimits {
    joint(-deg(range), deg(range), deg(velocity), 10.0, 5000.0)
}

const IIWA14_JOINTS: &[JointLimits] = &[
    iiwa(170.0, 85.0),
    iiwa(120.0, 85.0),
    iiwa(170.0, 100.0),
    iiwa(120.0, 75.0),
    iiwa(170.0, 130.0),
    iiwa(120.0, 135.0),
    iiwa(175.0, 135.0),
];

/// A UR5e joint: +-360 degrees, 180 deg/s; acceleration and jerk not published.
const UR5E_JOINT: JointLimits = joint(-deg(360.0), deg(360.0), deg(180.0), 10.0, 5000.0);
const UR5E_JOINTS: &[JointLimits] = &[UR5E_JOINT; 6];

/// The built-in profiles.
pub fn profiles() -> Vec<RobotProfile> {
    vec![
        RobotProfile {
            name: "panda",
            description: "Franka Emika Panda with the Franka Hand (FCI, 1 kHz)",
            cartesian: FRANKA_CARTESIAN,
            joints: PANDA_JOINTS,
            rest: FRANKA_REST,
            kinematics: FRANKA_KINEMATICS,
            tool_yaw: -PI_4,
            tool_z: 0.1034,
            sources: "limits: libfranka include/franka/rate_limiting.h (and the FCI documentation, \"Robot and interface specifications\"); kinematics: the FCI documentation's DH table, franka_description panda_hand_tcp",
        },
        RobotProfile {
            name: "fr3",
            description: "Franka Research 3 with the Franka Hand (FCI, 1 kHz)",
            cartesian: FRANKA_CARTESIAN,
            joints: FR3_JOINTS,
            rest: FRANKA_REST,
            kinematics: FRANKA_KINEMATICS,
            tool_yaw: -PI_4,
            tool_z: 0.1034,
            sources: "joint limits: the FR3 page of the FCI documentation (\"Robot and interface specifications\", FR3); Cartesian limits: taken as the Panda's (libfranka rate_limiting.h); kinematics as the Panda's (franka_description fr3)",
        },
        RobotProfile {
            name: "iiwa14",
            description: "KUKA LBR iiwa 14 R820, flange (no tool)",
            cartesian: TimeLimits {
                max_speed: 1.0,
                max_acceleration: 5.0,
                max_angular_speed: 2.0,
                max_angular_acceleration: 10.0,
                max_jerk: 2500.0,
                max_angular_jerk: 5000.0,
                blend_time: 0.0,
            },
            joints: IIWA14_JOINTS,
            rest: IIWA14_REST,
            kinematics: Kinematics::StandardDh { rows: IIWA14_DH },
            tool_yaw: 0.0,
            tool_z: 0.0,
            sources: "joint ranges and speeds: KUKA LBR iiwa specification (14 R820: +-170/120/170/120/170/120/175 deg, 85/85/100/75/130/135/135 deg/s); kinematics: iiwa14 description (0.36, 0.42, 0.4, 0.126 m); KUKA publishes no Cartesian limits and no joint acceleration or jerk: teachonce's conservative choice (1 m/s, 5 m/s^2, 2,500 m/s^3; 10 rad/s^2, 5,000 rad/s^3 per joint)",
        },
        RobotProfile {
            name: "ur5e",
            description: "Universal Robots UR5e, tool flange (no tool)",
            cartesian: TimeLimits {
                max_speed: 1.0,
                max_acceleration: 5.0,
                max_angular_speed: core::f32::consts::PI, // 180 deg/s
                max_angular_acceleration: 15.0,
                max_jerk: 2500.0,
                max_angular_jerk: 7500.0,
                blend_time: 0.0,
            },
            joints: UR5E_JOINTS,
            rest: UR5E_REST,
            kinematics: Kinematics::StandardDh { rows: UR5E_DH },
            tool_yaw: 0.0,
            tool_z: 0.0,
            sources: "joint ranges (+-360 deg), joint speed (180 deg/s) and TCP speed (1 m/s): UR5e technical specifications; kinematics: UR's DH parameters for the UR5e; UR publishes no Cartesian acceleration or jerk and no joint acceleration or jerk limit: teachonce's conservative choice (5 m/s^2, 2,500 m/s^3; 10 rad/s^2, 5,000 rad/s^3 per joint)",
        },
    ]
}

/// The profile named `name`.
pub fn profile(name: &str) -> Option<RobotProfile> {
    profiles().into_iter().find(|p| p.name == name)
}

/// The names of the built-in profiles, for messages.
pub fn names() -> String {
    profiles()
        .iter()
        .map(|p| p.name)
        .collect::<Vec<_>>()
        .join(", ")
}

/// What `check` needs of an arm, from a profile or a URDF.
#[derive(Clone, Debug, PartialEq)]
pub struct Arm {
    /// Its name (the profile's, or the URDF's robot name).
    pub name: String,
    /// Base to tool centre point.
    pub chain: Chain,
    /// Per joint.
    pub joints: Vec<JointLimits>,
    /// The posture redundancy is resolved toward (and the seed).
    pub rest: Vec<f64>,
}

impl RobotProfile {
    /// The arm of the profile.
    pub fn arm(&self) -> Arm {
        Arm {
            name: self.name.to_string(),
            chain: self.chain(),
            joints: self.joints.to_vec(),
            rest: self.rest.to_vec(),
        }
    }
}
