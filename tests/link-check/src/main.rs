//! Calls learning, adaptation and streaming of the core without std, alloc or a
//! global allocator (see Cargo.toml).
#![no_std]
#![no_main]
#![deny(unsafe_code)]

use core::panic::PanicInfo;

use teachonce_core::{
    adapt, learn, AdaptConfig, Cursor, DemoSample, LearnConfig, Name, Pose, Program, SceneObject,
};

#[panic_handler]
fn panic(_: &PanicInfo) -> ! {
    loop {}
}

fn run() -> bool {
    let down = [0.0, 1.0, 0.0, 0.0];
    let mut demo = [DemoSample {
        t: 0.0,
        pose: Pose {
            position: [0.3, 0.0, 0.4],
            orientation: down,
        },
        gripper: 0.08,
    }; 32];
    for (j, s) in demo.iter_mut().enumerate() {
        let a = j as f32 / 31.0;
        s.t = j as f32 * 0.01;
        s.pose.position = [0.3 + 0.3 * a, 0.0, 0.4 - 0.35 * a];
    }
    let (Ok(name), Ok(kind)) = (Name::try_from("cup"), Name::try_from("cup")) else {
        return false;
    };
    let mut cup = SceneObject {
        name,
        kind,
        pose: Pose {
            position: [0.6, 0.0, 0.05],
            orientation: [1.0, 0.0, 0.0, 0.0],
        },
        radius: 0.04,
        d_max: None,
        d_blend: None,
    };
    let mut program = Program::<32, 2, 4>::new();
    if learn(
        &demo,
        core::slice::from_ref(&cup),
        &LearnConfig::default(),
        &mut program,
    )
    .is_err()
    {
        return false;
    }
    cup.pose.position[1] = 0.1;
    let Ok(adapted) = adapt(
        &program,
        &demo[0].pose,
        core::slice::from_ref(&cup),
        &AdaptConfig::default(),
    ) else {
        return false;
    };
    let mut cursor = Cursor::default();
    adapted.setpoint_at(&mut cursor, 0.155).is_ok()
}

// The ELF entry point must carry an unmangled name: the one unsafe attribute of the
// project, in a binary that exists only to be linked.
#[allow(unsafe_code)]
#[no_mangle]
pub extern "C" fn _start() -> ! {
    core::hint::black_box(run());
    // Never run (only linked); parks if it were.
    loop {
        core::hint::spin_loop();
    }
}
