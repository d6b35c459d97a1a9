//! Learn and adapt time for a 2,000-sample demonstration with 4 objects, reported
//! per sample (criterion's throughput in elements = samples).
//!
//! Run: `cargo bench -p teachonce-tests --bench core`

// criterion_group! defines the undocumented `pub fn core_benches`.
#![allow(missing_docs)]

use criterion::{black_box, criterion_group, criterion_main, Criterion, Throughput};
use teachonce_core::{
    adapt, learn, AdaptConfig, Cursor, DemoSample, LearnConfig, Name, Pose, Program, SceneObject,
    Setpoint, TimeLimits, TimeScaler, TransferModel, LOOKAHEAD,
};

const SAMPLES: usize = 2_000;
type BenchProgram = Program<2_048, 8, 64>;

fn object(i: usize, x: f32, y: f32, yaw: f32) -> SceneObject {
    let name = Name::try_from(format!("obj{i}").as_str()).expect("short name");
    SceneObject {
        name: name.clone(),
        kind: name,
        pose: Pose {
            position: [x, y, 0.02],
            orientation: [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()],
        },
        radius: 0.03,
        d_max: None,
        d_blend: None,
    }
}

/// A tour from the start over four objects (down to each, up again), 2,000 samples.
fn tour(objects: &[SceneObject]) -> Vec<DemoSample> {
    let start = [0.3f32, 0.0, 0.45];
    let mut via = vec![start];
    for o in objects {
        let [x, y, z] = o.pose.position;
        via.extend([[x, y, z + 0.15], [x, y, z + 0.01], [x, y, z + 0.15]]);
    }
    via.push(start);
    let legs = via.len() - 1;
    (0..SAMPLES)
        .map(|j| {
            let u = j as f32 / (SAMPLES - 1) as f32 * legs as f32;
            let leg = (u as usize).min(legs - 1);
            let s = u - leg as f32;
            let s = s * s * (3.0 - 2.0 * s);
            let (a, b) = (via[leg], via[leg + 1]);
            DemoSample {
                t: j as f32 * 0.01,
                pose: Pose {
                    position: [0, 1, 2].map(|k| a[k] + (b[k] - a[k]) * s),
                    orientation: [0.0, 1.0, 0.0, 0.0],
                },
                gripper: 0.08,
            }
        })
        .collect()
}

fn benches(c: &mut Criterion) {
    let objects = [
        object(1, 0.55, -0.25, 0.2),
        object(2, 0.60, 0.05, -0.4),
        object(3, 0.45, 0.30, 0.9),
        object(4, 0.30, -0.35, 0.0),
    ];
    let demo = tour(&objects);
    let mut program = Box::new(BenchProgram::new());
    learn(&demo, &objects, &LearnConfig::default(), &mut program).expect("learns");
    let moved: Vec<SceneObject> = objects
        .iter()
        .enumerate()
        .map(|(i, o)| {
            let mut o = o.clone();
            o.pose.position[0] += 0.05;
            o.pose.position[1] -= 0.03 * i as f32;
            let yaw = 0.3 * i as f32;
            o.pose.orientation = [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()];
            o
        })
        .collect();
    let start = Pose {
        position: [0.32, 0.05, 0.43],
        orientation: [0.0, 1.0, 0.0, 0.0],
    };

    let mut group = c.benchmark_group("2000 samples, 4 objects");
    group.throughput(Throughput::Elements(SAMPLES as u64));
    group.bench_function("learn", |b| {
        let mut p = Box::new(BenchProgram::new());
        b.iter(|| {
            learn(
                black_box(&demo),
                black_box(&objects),
                &LearnConfig::default(),
                &mut p,
            )
        });
    });
    let mut out = vec![
        Setpoint {
            t: 0.0,
            pose: Pose::IDENTITY,
            gripper: 0.0,
            segment: 0
        };
        SAMPLES
    ];
    for (label, model) in [
        ("adapt two-frame", TransferModel::TwoFrame),
        ("adapt stretch", TransferModel::Stretch),
    ] {
        let config = AdaptConfig {
            transfer: model,
            ..AdaptConfig::default()
        };
        group.bench_function(label, |b| {
            b.iter(|| {
                let adapted =
                    adapt(&program, black_box(&start), black_box(&moved), &config).expect("adapts");
                adapted.reproduce_into(&mut out).expect("fits")
            });
        });
    }
    group.bench_function("stream at 1 kHz (per tick)", |b| {
        let adapted = adapt(&program, &start, &moved, &AdaptConfig::default()).expect("adapts");
        b.iter(|| {
            let mut cursor = Cursor::default();
            let mut last = 0.0;
            for k in 0..SAMPLES {
                last += adapted
                    .setpoint_at(&mut cursor, k as f32 * 0.001)
                    .expect("ok")
                    .pose
                    .position[0];
            }
            last
        });
    });
    // Slowed to half the demonstration's own peaks: path coordinates, knots
    // entering the look-ahead window, the backward pass.
    group.bench_function("time-scaled stream at 1 kHz (per tick)", |b| {
        let adapted = adapt(&program, &start, &moved, &AdaptConfig::default()).expect("adapts");
        let own = TimeLimits::from_demonstration(&program, 1000.0).expect("limits");
        let limits = TimeLimits {
            max_speed: own.max_speed * 0.5,
            max_acceleration: own.max_acceleration * 0.5,
            ..own
        };
        let mut scaler = TimeScaler::<LOOKAHEAD>::new(&limits, 1000.0).expect("limits");
        b.iter(|| {
            scaler.reset();
            let mut last = 0.0;
            for _ in 0..SAMPLES {
                last += scaler
                    .next(adapted.program(), adapted.adaptation())
                    .expect("ok")
                    .setpoint
                    .pose
                    .position[0];
            }
            last
        });
    });
    group.finish();
}

criterion_group!(core_benches, benches);
criterion_main!(core_benches);
