//! `teachonce push` / `run` against the simulated device in-process, on a virtual
//! clock (deterministic, seeded): equality with `adapt`, faults, power cuts,
//! limits, signatures, version refusal, capacities, and the measured upload times.

use std::path::Path;
use std::time::Duration;

use embedded_storage::nor_flash::NorFlash;
use nalgebra::Vector3;
use teachonce::client::{
    execute, upload, DeviceError, Session, Transport, UploadPlan, DEFAULT_TIMEOUT_MS, DEFAULT_TRIES,
};
use teachonce::convert::pose_f32;
use teachonce::format::program_file::HostProgram;
use teachonce::generate::pick_place::PickPlace;
use teachonce::pipeline::{
    adapt_to, learn_parsed, setpoints, AdaptOptions, LearnOptions, NewScene, Scaling,
};
use teachonce_core::can::FrameFormat;
use teachonce_core::checksum::crc32;
use teachonce_core::device::program_tag;
use teachonce_core::link::Instant;
use teachonce_core::method::timescale::Limit;
use teachonce_core::wire::{
    encode_datagram, AdaptFault, BehaviorTag, Event, LimitField, LimitViolation, Limits,
    ProgramKind, Refusal, Reply, Request, RunState, SceneUpdate, Status, StopReason, Telemetry,
    ToDevice, WireObject, LIMIT_RANGES, MAX_RUN_SECONDS, MAX_TIMED_SCENES, PROTOCOL_VERSION,
};
use teachonce_core::{AdaptConfig, Setpoint};
use teachonce_firmware_sim::bench::{Bench, BenchLink};
use teachonce_firmware_sim::channel::Faults;
use teachonce_firmware_sim::flash::MemFlash;
use teachonce_firmware_sim::{sim_config, SIM_FLASH_SIZE};

struct BenchTransport<F: NorFlash>(Bench<F>);

impl<F: NorFlash> Transport for BenchTransport<F> {
    fn send(&mut self, datagram: &[u8]) -> std::io::Result<()> {
        self.0.send(datagram);
        Ok(())
    }
    fn recv(&mut self, deadline: Instant) -> std::io::Result<Option<Vec<u8>>> {
        Ok(self.0.recv(deadline))
    }
    fn now(&mut self) -> Instant {
        self.0.now()
    }
    fn describe(&self) -> String {
        "bench".into()
    }
    fn loss_grows_with_length(&self) -> bool {
        self.0.link_is_can()
    }
}

const SERIAL: BenchLink = BenchLink::Serial { baud: 115_200 };
const CAN: BenchLink = BenchLink::Can {
    bitrate: 1_000_000,
    format: FrameFormat::Classic,
    node: 3,
};

fn program_at(rate_hz: f64) -> (Box<HostProgram>, Vec<u8>) {
    program_with(rate_hz, None, &LearnOptions::default())
}

/// The pick-and-place program at `rate_hz`, its first object of kind `kind` if given,
/// learned with `options`.
fn program_with(
    rate_hz: f64,
    kind: Option<&str>,
    options: &LearnOptions,
) -> (Box<HostProgram>, Vec<u8>) {
    let g = PickPlace {
        rate_hz,
        ..PickPlace::default()
    };
    let mut scene = g.scene();
    if let Some(kind) = kind {
        scene.objects[0].kind = kind.into();
    }
    let p = Path::new("demo.csv");
    let learned = learn_parsed(&g.demonstration(), p, &scene, p, options).unwrap();
    let payload = teachonce::format::program_file::decode(&learned.bytes)
        .unwrap()
        .program
        .to_vec();
    (learned.program, payload)
}

fn plan(program: &HostProgram, payload: &[u8], key: Option<&[u8]>) -> UploadPlan {
    UploadPlan::new(program, payload.to_vec(), ProgramKind::Program, key).unwrap()
}

fn session<F: NorFlash>(
    flash: F,
    limits: Limits,
    key: Option<&[u8]>,
    link: BenchLink,
    faults: Faults,
    seed: u64,
) -> Session<BenchTransport<F>> {
    let bench = Bench::new(
        flash,
        sim_config(limits, key, 1000).unwrap(),
        link,
        faults,
        faults,
        seed,
    )
    .unwrap();
    Session::connect(BenchTransport(bench), Duration::from_millis(200), 16).unwrap()
}

fn new_scene(program: &HostProgram, which: usize) -> (NewScene, SceneUpdate) {
    let (name, file) = PickPlace::default()
        .new_scenes()
        .into_iter()
        .nth(which)
        .unwrap();
    let path = Path::new("scene.json").to_path_buf();
    let objects = teachonce::convert::scene_objects(&path, &file).unwrap();
    let start = file
        .start
        .as_ref()
        .map(pose_f32)
        .unwrap_or(program.frames()[0].pose);
    let update = SceneUpdate {
        tool: start,
        objects: objects
            .iter()
            .map(|o| WireObject {
                name: o.name.clone(),
                kind: o.kind.clone(),
                pose: o.pose,
                radius: o.radius,
            })
            .collect(),
    };
    let _ = name;
    (
        NewScene {
            path,
            file,
            start,
            objects,
        },
        update,
    )
}

/// Push, run with a new scene: the telemetry equals `adapt --rate 100` (bit for bit
/// here; the issue asks for f32 precision).
fn run_equals_adapt(link: BenchLink) {
    let (program, payload) = program_at(100.0);
    let mut s = session(
        MemFlash::new(SIM_FLASH_SIZE),
        Limits::default(),
        None,
        link,
        Faults::NONE,
        1,
    );
    let report = upload(&mut s, 1, &plan(&program, &payload, None), |_, _| {}).unwrap();
    assert_eq!(report.retries, 0);
    for which in 0..2 {
        let (scene, update) = new_scene(&program, which);
        let run = execute(&mut s, 1, update, 10, AdaptConfig::default(), 100.0).unwrap();
        assert_eq!(run.status.state, RunState::Done);
        assert_eq!(run.missing, 0);
        let adapted = adapt_to(&program, &scene, &AdaptConfig::default()).unwrap();
        let scaling = Scaling::device(&Limits::default(), 1000.0);
        let expected = setpoints(&adapted, Some(100.0), Some(&scaling)).unwrap();
        assert_eq!(run.rows.len(), expected.len());
        for (got, want) in run.rows.iter().zip(&expected) {
            assert!(
                (got.t - want.t).abs() <= 1e-6 * want.t.abs().max(1.0),
                "{got:?} {want:?}"
            );
            for (a, b) in got.pose.position.iter().zip(want.pose.position.iter()) {
                assert!((a - b).abs() <= 1e-6, "{got:?} {want:?}");
            }
            for (a, b) in got
                .pose
                .orientation
                .iter()
                .zip(want.pose.orientation.iter())
            {
                assert!((a - b).abs() <= 1e-6, "{got:?} {want:?}");
            }
            assert_eq!(got.gripper, want.gripper);
            assert_eq!(got.segment, want.segment);
        }
    }
}

/// The simulated gripper holds what it closed on: in every new scene of the demo the
/// arm grasps the cube where the scene has it, carries it and puts it down on the pad
/// (within the pad's radius, horizontally), and ends with the gripper empty.
#[test]
fn simulated_gripper_carries_the_cube_to_the_pad() {
    let (program, payload) = program_at(100.0);
    let mut s = session(
        MemFlash::new(SIM_FLASH_SIZE),
        Limits::default(),
        None,
        SERIAL,
        Faults::NONE,
        1,
    );
    upload(&mut s, 0, &plan(&program, &payload, None), |_, _| {}).unwrap();
    let scenes = PickPlace::default().new_scenes().len();
    for which in 0..scenes {
        let (scene, update) = new_scene(&program, which);
        let before = s.transport.0.arm().grips.len();
        let run = execute(&mut s, 0, update, 10, AdaptConfig::default(), 100.0).unwrap();
        assert_eq!(run.status.state, RunState::Done);
        let arm = s.transport.0.arm();
        let grips = &arm.grips[before..];
        let of = |name: &str| scene.objects.iter().find(|o| o.name == name).unwrap();
        let (cube, pad) = (of("cube"), of("pad"));
        assert_eq!(grips.len(), 2, "scene {which}: {grips:?}");
        assert!(grips[0].grasped && grips[0].object == "cube");
        assert_eq!(grips[0].pose, cube.pose);
        assert!(!grips[1].grasped && grips[1].object == "cube");
        let put = grips[1].pose.position;
        let off = ((put[0] - pad.pose.position[0]).powi(2)
            + (put[1] - pad.pose.position[1]).powi(2))
        .sqrt();
        assert!(off <= pad.radius, "scene {which}: {off} m from the pad");
        assert!(arm.held.is_none());
    }
}

#[test]
fn run_over_serial_equals_adapt() {
    run_equals_adapt(SERIAL);
}

#[test]
fn run_over_can_classic_equals_adapt() {
    run_equals_adapt(CAN);
}

/// 2,000 samples at 115200 baud and on classic CAN at 1 Mbit/s, on the simulated
/// bit rate (virtual time): the compact encoding within issue 12's budget (<= 4 s,
/// <= 0.8 s), at most 20 bytes per sample, and never faster than the payload's own
/// bits at the link's rate.
#[test]
fn upload_time_of_2000_samples() {
    let (program, payload) = program_of_2000_samples();
    assert!(
        payload.len() <= 20 * 2000,
        "{} bytes per sample",
        payload.len() as f64 / 2000.0
    );
    for (link, name, bits_per_s, max_s) in [
        (SERIAL, "115200 baud", 115_200.0, 4.0),
        (CAN, "CAN 1 Mbit/s classic", 1e6, 0.8),
        (
            BenchLink::Can {
                bitrate: 1_000_000,
                format: FrameFormat::Fd,
                node: 3,
            },
            "CAN FD 1 Mbit/s (no bit-rate switch)",
            1e6,
            0.8,
        ),
    ] {
        let mut s = session(
            MemFlash::new(SIM_FLASH_SIZE),
            Limits::default(),
            None,
            link,
            Faults::NONE,
            1,
        );
        let r = upload(&mut s, 0, &plan(&program, &payload, None), |_, _| {}).unwrap();
        eprintln!(
            "upload of 2000 samples ({} bytes, {:.2} per sample) over {name}: {:.3} s",
            r.bytes,
            r.bytes as f64 / 2000.0,
            r.seconds
        );
        let floor = r.bytes as f64 * 8.0 / bits_per_s;
        assert!(
            r.seconds > floor && r.seconds <= max_s,
            "{name}: {} s",
            r.seconds
        );
    }
}

/// The pick-and-place program with 2,000 samples.
fn program_of_2000_samples() -> (Box<HostProgram>, Vec<u8>) {
    let duration = PickPlace::default().demonstration().rows.last().unwrap().t;
    // The generator adds the end point when the grid misses it.
    let (program, payload) = [1999.5, 1998.5]
        .iter()
        .map(|n| program_at(n / duration))
        .find(|(p, _)| p.samples().len() == 2000)
        .unwrap();
    assert_eq!(program.samples().len(), 2000);
    (program, payload)
}

/// The faults of issue 10, both ways.
const LOSSY: Faults = Faults {
    drop: 0.2,
    corrupt: 0.01,
    duplicate: 0.05,
    delay_max: Duration::ZERO,
};

/// A session with `teachonce`'s default link options, to a device with `key`.
fn default_session(
    faults: Faults,
    seed: u64,
    key: Option<&[u8]>,
) -> Session<BenchTransport<MemFlash>> {
    let bench = Bench::new(
        MemFlash::new(SIM_FLASH_SIZE),
        sim_config(Limits::default(), key, 1000).unwrap(),
        SERIAL,
        faults,
        faults,
        seed,
    )
    .unwrap();
    Session::connect(
        BenchTransport(bench),
        Duration::from_millis(DEFAULT_TIMEOUT_MS),
        DEFAULT_TRIES,
    )
    .unwrap()
}

/// Issue 10's faults: with 20 % of the frames lost, 1 % of the bytes corrupted and
/// 5 % of the frames doubled, both ways, the 2,000-sample upload at 115200 baud
/// with the default options completes for every seed and commits exactly the
/// program, on average within 2.5x of the loss-free time (virtual clock), none past
/// 3x (issue 10's bound; x1.5 to x2.0 measured: the sessions' random first sequence
/// numbers vary the bytes and so the faults). The serial framing's Reed-Solomon
/// code corrects the corrupted bytes, so what is left is the lost frames.
#[test]
fn upload_under_loss_completes_within_3x_of_loss_free() {
    let (program, payload) = program_of_2000_samples();
    let plan = plan(&program, &payload, None);
    let mut clean = default_session(Faults::NONE, 1, None);
    let base = upload(&mut clean, 0, &plan, |_, _| {}).unwrap();
    assert_eq!(base.retries, 0);
    let (mut worst, mut sum): (f64, f64) = (0.0, 0.0);
    let seeds = 1..=10;
    for seed in seeds.clone() {
        let mut s = default_session(LOSSY, seed, None);
        let r = upload(&mut s, 0, &plan, |_, _| {}).unwrap();
        let info = s.transport.0.controller().slot_info(0).unwrap().unwrap();
        assert_eq!(info.crc, crc32(&payload));
        let ratio = r.seconds / base.seconds;
        let (to_device, _) = s.transport.0.stats();
        eprintln!(
            "seed {seed}: {:.2} s under loss against {:.2} s loss-free (x{ratio:.2}), {} retransmissions, the wire to the device busy {:.1} s",
            r.seconds, base.seconds, r.retries, to_device.wire_micros as f64 * 1e-6
        );
        worst = worst.max(ratio);
        sum += ratio;
    }
    let mean = sum / seeds.count() as f64;
    eprintln!("mean x{mean:.2}, worst x{worst:.2}");
    assert!(
        mean <= 2.5 && worst <= 3.0,
        "mean x{mean:.2}, worst x{worst:.2}"
    );
}

/// Issue 10's faults on a keyed device: the window's chunks are each authenticated
/// with their own counter; retransmissions whose first copy arrived (and are not the
/// device's last request, so the reply cache cannot answer them) are refused as
/// replays and sent again as new requests; every upload still commits exactly the
/// program, signed, within 3x of the keyed loss-free time (139-158 s, x18-x20,
/// before the serial framing corrected corrupted bytes).
#[test]
fn keyed_upload_under_loss_commits_the_signed_program() {
    let (program, payload) = program_of_2000_samples();
    let key = [0x5a; 32];
    let plan = plan(&program, &payload, Some(&key));
    let mut clean = default_session(Faults::NONE, 1, Some(&key));
    let base = upload(&mut clean, 0, &plan, |_, _| {}).unwrap();
    for seed in 1..=2 {
        let mut s = default_session(LOSSY, seed, Some(&key));
        let r = upload(&mut s, 0, &plan, |_, _| {}).unwrap();
        let info = s.transport.0.controller().slot_info(0).unwrap().unwrap();
        assert_eq!((info.crc, info.signed), (crc32(&payload), true));
        assert!(r.retries > 0, "seed {seed}: no loss met");
        let ratio = r.seconds / base.seconds;
        eprintln!(
            "keyed, seed {seed}: {:.2} s against {:.2} s loss-free (x{ratio:.2}), {} retransmissions",
            r.seconds, base.seconds, r.retries
        );
        assert!(ratio <= 3.0, "seed {seed}: x{ratio:.2}");
    }
}

/// 100 seeded uploads with 5 % frames dropped, 1 % of bytes corrupted, 2 %
/// duplicated, up to 2 ms extra delay, both directions: each completes or fails with a
/// one-line error, and what is committed is always exactly one of the programs pushed.
#[test]
fn hundred_uploads_with_faults_never_commit_a_corrupted_program() {
    let (a, pa) = program_at(20.0);
    let (b, pb) = program_at(25.0);
    let faults = Faults {
        drop: 0.05,
        corrupt: 0.01,
        duplicate: 0.02,
        delay_max: Duration::from_millis(2),
    };
    for link in [SERIAL, CAN] {
        let mut s = session(
            MemFlash::new(SIM_FLASH_SIZE),
            Limits::default(),
            None,
            link,
            faults,
            42,
        );
        let (mut ok, mut failed) = (0, 0);
        for k in 0..50 {
            let (program, payload) = if k % 2 == 0 { (&a, &pa) } else { (&b, &pb) };
            match upload(&mut s, 0, &plan(program, payload, None), |_, _| {}) {
                Ok(r) => {
                    ok += 1;
                    assert_eq!(r.crc, crc32(payload));
                    let c = s.transport.0.controller();
                    let info = c.slot_info(0).unwrap().unwrap();
                    assert_eq!(info.crc, crc32(payload));
                    let (_, _, loaded) = c.loaded().unwrap();
                    assert_eq!(loaded.samples(), program.samples());
                    assert_eq!(loaded.segments(), program.segments());
                }
                Err(e) => {
                    failed += 1;
                    let m = e.to_string();
                    if failed < 4 {
                        eprintln!("upload {k} failed: {m}");
                    }
                    assert!(!m.contains('\n') && m.contains("fix:"), "{m}");
                    let c = s.transport.0.controller();
                    if let Some(info) = c.slot_info(0).unwrap() {
                        assert!(info.crc == crc32(&pa) || info.crc == crc32(&pb));
                    }
                }
            }
        }
        eprintln!(
            "{link:?}: {ok} uploads completed, {failed} failed with a clear error, {} retries",
            s.retries()
        );
        // Every upload completes or fails with a clear error (above); most complete.
        let least = if link == SERIAL { 45 } else { 30 };
        assert!(ok >= least, "{ok} of 50");
    }
}

fn handle<F: NorFlash>(
    c: &mut teachonce_core::device::Controller<F, Vec<u8>, 4096, 8, 64>,
    r: Request,
) -> Reply {
    c.handle(Instant::ZERO, r)
}

fn upload_direct<F: NorFlash>(
    c: &mut teachonce_core::device::Controller<F, Vec<u8>, 4096, 8, 64>,
    slot: u8,
    program: &HostProgram,
    payload: &[u8],
    tag: Option<[u8; 32]>,
) -> Reply {
    upload_behavior(c, slot, program, payload, tag, None)
}

fn upload_behavior<F: NorFlash>(
    c: &mut teachonce_core::device::Controller<F, Vec<u8>, 4096, 8, 64>,
    slot: u8,
    program: &HostProgram,
    payload: &[u8],
    tag: Option<[u8; 32]>,
    behavior: Option<(&str, u8)>,
) -> Reply {
    let version = c.slot_info(slot).unwrap().map_or(1, |i| i.version + 1);
    let header = header_of(slot, program, payload, tag, behavior, version);
    upload_with(|r| handle(c, r), header, payload)
}

fn header_of(
    slot: u8,
    program: &HostProgram,
    payload: &[u8],
    tag: Option<[u8; 32]>,
    behavior: Option<(&str, u8)>,
    version: u32,
) -> teachonce_core::wire::UploadHeader {
    teachonce_core::wire::UploadHeader {
        slot,
        kind: ProgramKind::Program,
        len: payload.len() as u32,
        crc: crc32(payload),
        samples: program.samples().len() as u32,
        frames: program.frames().len() as u16,
        segments: program.segments().len() as u16,
        tag,
        behavior: behavior.map(|(name, priority)| BehaviorTag {
            name: name.try_into().unwrap(),
            priority,
        }),
        version,
        rollback: false,
    }
}

/// Begin, chunks and commit through `send`; the first refusal.
fn upload_with(
    mut send: impl FnMut(Request) -> Reply,
    header: teachonce_core::wire::UploadHeader,
    payload: &[u8],
) -> Reply {
    let r = send(Request::BeginUpload(header));
    if r != Reply::Ack {
        return r;
    }
    for (k, chunk) in payload.chunks(200).enumerate() {
        let r = send(Request::Chunk {
            offset: (k * 200) as u32,
            data: heapless::Vec::from_slice(chunk).unwrap(),
        });
        if !matches!(r, Reply::Stored { .. }) {
            return r;
        }
    }
    send(Request::Commit)
}

/// Sends `r` authenticated with `key` in the controller's session.
fn sealed<F: NorFlash>(
    c: &mut teachonce_core::device::Controller<F, Vec<u8>, 4096, 8, 64>,
    key: &[u8],
    r: Request,
) -> Reply {
    let Reply::Session { nonce, counter } = handle(c, Request::OpenSession) else {
        panic!("no session");
    };
    let r = teachonce_core::device::session::seal(key, nonce, counter + 1, &r).unwrap();
    handle(c, r)
}

fn controller(
    flash: MemFlash,
    key: Option<&[u8]>,
) -> Box<teachonce_core::device::Controller<MemFlash, Vec<u8>, 4096, 8, 64>> {
    let mut c = Box::new(
        teachonce_core::device::Controller::new(
            flash,
            teachonce_firmware_sim::sim_buffer(),
            sim_config(Limits::default(), key, 1000).unwrap(),
        )
        .unwrap(),
    );
    assert!(matches!(
        handle(
            &mut c,
            Request::Hello {
                version: PROTOCOL_VERSION
            }
        ),
        Reply::Hello { .. }
    ));
    c
}

/// A power cut at every flash write and erase of an upload and its commit leaves the
/// old program or the new one active, valid and loadable, never neither.
#[test]
fn power_cut_at_every_write_keeps_old_or_new() {
    let (a, pa) = program_at(20.0);
    let (b, pb) = program_at(25.0);
    let mut c = controller(MemFlash::new(SIM_FLASH_SIZE), None);
    assert!(matches!(
        upload_direct(&mut c, 2, &a, &pa, None),
        Reply::Committed { .. }
    ));
    let base = c.flash().reboot();
    // Count the operations of a complete upload of B.
    let mut probe = controller(base.reboot(), None);
    assert!(matches!(
        upload_direct(&mut probe, 2, &b, &pb, None),
        Reply::Committed { .. }
    ));
    let ops = probe.flash().operations;
    assert!(ops > 10);
    let (mut old, mut new) = (0, 0);
    for cut in 0..=ops {
        let mut flash = base.reboot();
        flash.cut_at = Some(cut);
        let mut c = controller(flash, None);
        let _ = upload_direct(&mut c, 2, &b, &pb, None);
        let mut after = controller(c.into_flash().reboot(), None);
        let info = after.slot_info(2).unwrap().expect("a program stays active");
        // Loadable: a start refusal for lack of a scene comes after the load.
        assert_eq!(
            handle(
                &mut after,
                Request::Start {
                    slot: 2,
                    telemetry_every: 0,
                    config: AdaptConfig::default()
                }
            ),
            Reply::Nak(Refusal::NoScene)
        );
        let (_, _, loaded) = after.loaded().unwrap();
        if info.crc == crc32(&pa) {
            assert_eq!(loaded.samples(), a.samples());
            old += 1;
        } else {
            assert_eq!(info.crc, crc32(&pb));
            assert_eq!(loaded.samples(), b.samples());
            new += 1;
        }
    }
    // A cut before the header write keeps the old program; one during it (torn: the
    // header's data lies in the first half of its page) or after it gives the new one.
    assert!((1..=2).contains(&new), "old {old} new {new}");
    assert_eq!(old + new, ops + 1);
}

fn contradicts(reply: Reply) -> Vec<u8> {
    match reply {
        Reply::Committed { contradicts, .. } => contradicts.to_vec(),
        other => panic!("not committed: {other:?}"),
    }
}

/// Slots keep their behaviors' names and priorities across a reboot, a name lives in
/// one slot only, and the commit names the slots whose behaviors no scene tells apart
/// from the new one (same object kinds and conditions), not those that differ.
#[test]
fn behaviors_keep_names_and_contradictions_are_reported() {
    let (a, pa) = program_at(20.0);
    let (b, pb) = program_at(25.0);
    let (other, po) = program_with(20.0, Some("crate"), &LearnOptions::default());
    let mut c = controller(MemFlash::new(SIM_FLASH_SIZE), None);
    let first = upload_behavior(&mut c, 0, &a, &pa, None, Some(("pick", 2)));
    assert_eq!(contradicts(first), Vec::<u8>::new());
    assert_eq!(
        upload_behavior(&mut c, 1, &b, &pb, None, Some(("pick", 1))),
        Reply::Nak(Refusal::NameTaken { slot: 0 })
    );
    let other_kind = upload_behavior(&mut c, 2, &other, &po, None, Some(("crate", 1)));
    assert_eq!(contradicts(other_kind), Vec::<u8>::new());
    assert_eq!(
        contradicts(upload_behavior(&mut c, 3, &b, &pb, None, None)),
        Vec::<u8>::new(),
        "a plain program is no behavior"
    );
    let twin = upload_behavior(&mut c, 1, &b, &pb, None, Some(("pick-again", 1)));
    assert_eq!(contradicts(twin), vec![0]);
    // The same name again into its own slot replaces it.
    let again = upload_behavior(&mut c, 0, &a, &pa, None, Some(("pick", 5)));
    assert_eq!(contradicts(again), vec![1]);
    let mut after = controller(c.into_flash().reboot(), None);
    let tag = |c: &mut teachonce_core::device::Controller<MemFlash, Vec<u8>, 4096, 8, 64>, slot| {
        c.slot_info(slot)
            .unwrap()
            .unwrap()
            .behavior
            .map(|b| (b.name.to_string(), b.priority))
    };
    assert_eq!(tag(&mut after, 0), Some(("pick".into(), 5)));
    assert_eq!(tag(&mut after, 1), Some(("pick-again".into(), 1)));
    assert_eq!(tag(&mut after, 2), Some(("crate".into(), 1)));
    assert_eq!(tag(&mut after, 3), None);
}

/// Scheduled scenes: in increasing time, at most `MAX_TIMED_SCENES`; an untimed
/// scene drops the schedule.
#[test]
fn scheduled_scenes_are_ordered_bounded_and_dropped_by_a_scene() {
    let mut c = controller(MemFlash::new(SIM_FLASH_SIZE), None);
    let empty = SceneUpdate {
        tool: teachonce_core::Pose::IDENTITY,
        objects: heapless::Vec::new(),
    };
    let at = |c: &mut teachonce_core::device::Controller<MemFlash, Vec<u8>, 4096, 8, 64>,
              at: f32| {
        handle(
            c,
            Request::SceneAt {
                at,
                scene: empty.clone(),
            },
        )
    };
    assert_eq!(at(&mut c, 1.0), Reply::Ack);
    assert_eq!(
        at(&mut c, 0.5),
        Reply::Nak(Refusal::TimelineOrder { at: 0.5, last: 1.0 })
    );
    assert!(matches!(
        at(&mut c, f32::NAN),
        Reply::Nak(Refusal::TimelineOrder { .. })
    ));
    for k in 2..=MAX_TIMED_SCENES {
        assert_eq!(at(&mut c, k as f32), Reply::Ack);
    }
    assert_eq!(
        at(&mut c, 10.0),
        Reply::Nak(Refusal::TimelineFull {
            capacity: MAX_TIMED_SCENES as u8
        })
    );
    assert_eq!(handle(&mut c, Request::Scene(empty.clone())), Reply::Ack);
    assert_eq!(at(&mut c, 0.5), Reply::Ack);
}

/// A keyed device refuses unsigned and wrongly signed uploads and keeps its program.
#[test]
fn keyed_device_accepts_only_valid_signatures() {
    let key = [0x5au8; 32];
    let (a, pa) = program_at(20.0);
    let (b, pb) = program_at(25.0);
    let mut c = controller(MemFlash::new(SIM_FLASH_SIZE), Some(&key));
    let keyed = |c: &mut Box<_>, p: &HostProgram, bytes: &[u8], tag, version| {
        let header = header_of(0, p, bytes, tag, None, version);
        upload_with(|r| sealed(c, &key, r), header, bytes)
    };
    let tag_a = program_tag(&key, ProgramKind::Program, 0, 1, false, &pa).unwrap();
    assert!(matches!(
        keyed(&mut c, &a, &pa, Some(tag_a), 1),
        Reply::Committed { .. }
    ));
    let before = c.slot_info(0).unwrap().unwrap();
    assert!(before.signed);
    // Unauthenticated, even with a valid program tag: refused before anything.
    let tag_b = program_tag(&key, ProgramKind::Program, 0, 2, false, &pb).unwrap();
    assert_eq!(
        upload_direct(&mut c, 0, &b, &pb, Some(tag_b)),
        Reply::Nak(Refusal::Unauthenticated)
    );
    assert_eq!(
        keyed(&mut c, &b, &pb, None, 2),
        Reply::Nak(Refusal::SignatureRequired)
    );
    let wrong = program_tag(&[0x5bu8; 32], ProgramKind::Program, 0, 2, false, &pb).unwrap();
    assert_eq!(
        keyed(&mut c, &b, &pb, Some(wrong), 2),
        Reply::Nak(Refusal::BadSignature)
    );
    // A tag of A's bytes does not sign B's, nor one for another slot or version.
    let other_slot = program_tag(&key, ProgramKind::Program, 1, 2, false, &pb).unwrap();
    for tag in [tag_a, other_slot] {
        assert_eq!(
            keyed(&mut c, &b, &pb, Some(tag), 2),
            Reply::Nak(Refusal::BadSignature)
        );
    }
    assert_eq!(c.slot_info(0).unwrap().unwrap(), before);
    let mut rebooted = controller(c.into_flash().reboot(), Some(&key));
    assert_eq!(rebooted.slot_info(0).unwrap().unwrap(), before);
    // Through the host code: a refusal is one line with the reason.
    let mut s = session(
        MemFlash::new(SIM_FLASH_SIZE),
        Limits::default(),
        Some(&key),
        SERIAL,
        Faults::NONE,
        3,
    );
    let e = upload(&mut s, 0, &plan(&b, &pb, None), |_, _| {}).unwrap_err();
    assert!(matches!(
        e,
        DeviceError::Refused {
            refusal: Refusal::Unauthenticated,
            ..
        }
    ));
    assert!(
        e.to_string().contains(
            "takes this request only authenticated; fix: pass the device's key: --key FILE"
        ),
        "{e}"
    );
    let ok = upload(&mut s, 0, &plan(&b, &pb, Some(&key)), |_, _| {});
    assert!(ok.is_ok());
}

/// A speed limit below the program's speed slows the motion instead of refusing it:
/// the run ends, every control tick within the limit, and equals `adapt --rate 1000`
/// with the device's limits.
#[test]
fn low_speed_limit_slows_the_motion() {
    let limits = Limits {
        max_speed: 0.1,
        ..Limits::default()
    };
    let rows = run_equals_host_scaling(&limits);
    for w in rows.windows(2) {
        let d: f32 = (0..3)
            .map(|i| (w[1].pose.position[i] - w[0].pose.position[i]).powi(2))
            .sum();
        assert!(d.sqrt() * 1000.0 <= 0.1 * 1.001, "{w:?}");
    }
}

/// Runs the demo program at 100 Hz in new scene 0 on a device with `limits`: the run
/// ends, slower than the unscaled motion and equal to the host's scaling with the
/// device's limits, at every control tick; its telemetry.
fn run_equals_host_scaling(limits: &Limits) -> Vec<Telemetry> {
    let (program, payload) = program_at(100.0);
    let mut s = session(
        MemFlash::new(SIM_FLASH_SIZE),
        *limits,
        None,
        SERIAL,
        Faults::NONE,
        5,
    );
    upload(&mut s, 0, &plan(&program, &payload, None), |_, _| {}).unwrap();
    let (scene, update) = new_scene(&program, 0);
    // Every tick's row (1,000 a second of motion) drains at the link's rate: about
    // 170 rows a second at 115200 baud in 68-byte frames with their parity and row
    // numbers, so the 23 s of the slowed motion take some 136 s of the link's clock.
    let run = execute(&mut s, 0, update, 1, AdaptConfig::default(), 200.0).unwrap();
    assert_eq!(run.status.state, RunState::Done);
    eprintln!(
        "slowed run: {} rows in {:.1} s of the link's clock",
        run.rows.len(),
        s.transport.now().since(Instant::ZERO).as_secs_f64()
    );
    let adapted = adapt_to(&program, &scene, &AdaptConfig::default()).unwrap();
    let expected = setpoints(
        &adapted,
        Some(1000.0),
        Some(&Scaling::device(limits, 1000.0)),
    )
    .unwrap();
    let unscaled = setpoints(&adapted, Some(1000.0), None).unwrap();
    assert!(expected.len() > unscaled.len(), "not slowed");
    assert_eq!(run.rows.len(), expected.len());
    for (got, want) in run.rows.iter().zip(&expected) {
        assert_eq!((got.t, got.pose), (want.t, want.pose));
    }
    run.rows
}

/// Limits: a scene that leaves the workspace or a gripper opening outside the
/// limits is refused before motion, with the reason in the status; nothing moves.
#[test]
fn limits_refuse_before_motion() {
    let (program, payload) = program_at(100.0);
    for (limits, expect) in [
        (
            Limits {
                workspace_min: [-1.0, -0.1, -0.1],
                ..Limits::default()
            },
            "workspace",
        ),
        (
            Limits {
                gripper_max: 0.05,
                ..Limits::default()
            },
            "gripper",
        ),
    ] {
        let mut s = session(
            MemFlash::new(SIM_FLASH_SIZE),
            limits,
            None,
            SERIAL,
            Faults::NONE,
            5,
        );
        upload(&mut s, 0, &plan(&program, &payload, None), |_, _| {}).unwrap();
        let (_, update) = new_scene(&program, 0);
        let e = execute(&mut s, 0, update, 10, AdaptConfig::default(), 100.0).unwrap_err();
        let DeviceError::Refused {
            refusal: Refusal::Limit { violation },
            ..
        } = &e
        else {
            panic!("{e}");
        };
        let ok = match expect {
            "workspace" => matches!(violation, LimitViolation::Workspace { axis: 1, .. }),
            _ => matches!(violation, LimitViolation::Gripper { .. }),
        };
        assert!(ok, "{expect}: {violation:?}");
        assert!(e.to_string().contains("refused before motion"), "{e}");
        let status = s.status().unwrap();
        assert_eq!(status.state, RunState::Stopped);
        assert_eq!(status.reason, Some(StopReason::Limit(*violation)));
        assert!(s.transport.0.setpoints.is_empty());
    }
}

/// Stops the run and ticks until the braking came to rest (no setpoint).
fn brake(
    c: &mut teachonce_core::device::Controller<MemFlash, Vec<u8>, 4096, 8, 64>,
    now: &mut Instant,
) {
    assert_eq!(c.handle(*now, Request::Stop), Reply::Ack);
    loop {
        *now = c.poll_at().unwrap_or(*now);
        if c.tick(*now).setpoint.is_none() {
            break;
        }
    }
    assert_eq!(c.status().state, RunState::Stopped);
}

/// Limits outside their ranges are refused naming the limit and its range, and the
/// device keeps its limits: a speed of 1e-5 m/s (which used to block the start for
/// 16.5 s at 100 % CPU), an acceleration of 1e-6, extreme values (1e38, `f32::MAX`,
/// -1e38), NaN, a zero jerk, a workspace beyond 10 m. At the least speed the
/// pick-and-place program moves within it past its first ticks (the tick monitor
/// allows for its own rounding) and a Stop is answered; at every floor of
/// [`LIMIT_RANGES`] at once it starts (the slowed motion computed through within
/// [`MAX_RUN_SECONDS`]); a path too long to run within [`MAX_RUN_SECONDS`] at the least
/// speed is refused as such from its length, before the device streams it.
#[test]
fn limits_outside_their_ranges_are_refused_and_the_floors_run() {
    let (program, payload) = program_at(100.0);
    let mut c = controller(MemFlash::new(SIM_FLASH_SIZE), None);
    assert!(matches!(
        upload_direct(&mut c, 0, &program, &payload, None),
        Reply::Committed { .. }
    ));
    let limits_now =
        |c: &mut teachonce_core::device::Controller<MemFlash, Vec<u8>, 4096, 8, 64>| match handle(
            c,
            Request::GetLimits,
        ) {
            Reply::Limits(l) => l,
            other => panic!("{other:?}"),
        };
    let before = limits_now(&mut c);
    let default = Limits::default();
    for (limits, field) in [
        (
            Limits {
                max_speed: 1e-5,
                ..default
            },
            LimitField::Rate(Limit::Speed),
        ),
        (
            Limits {
                max_acceleration: 1e-6,
                ..default
            },
            LimitField::Rate(Limit::Acceleration),
        ),
        (
            Limits {
                max_speed: 1e38,
                ..default
            },
            LimitField::Rate(Limit::Speed),
        ),
        (
            Limits {
                max_angular_speed: f32::MAX,
                ..default
            },
            LimitField::Rate(Limit::AngularSpeed),
        ),
        (
            Limits {
                max_angular_acceleration: -1e38,
                ..default
            },
            LimitField::Rate(Limit::AngularAcceleration),
        ),
        (
            Limits {
                max_jerk: 0.0,
                ..default
            },
            LimitField::Rate(Limit::Jerk),
        ),
        (
            Limits {
                max_angular_jerk: f32::NAN,
                ..default
            },
            LimitField::Rate(Limit::AngularJerk),
        ),
        (
            Limits {
                workspace_max: [1.0, 11.0, 1.5],
                ..default
            },
            LimitField::Workspace,
        ),
        (
            Limits {
                gripper_min: 0.3,
                ..default
            },
            LimitField::Gripper,
        ),
    ] {
        let reply = handle(&mut c, Request::SetLimits(limits));
        let Reply::Nak(Refusal::BadLimits { fault }) = reply else {
            panic!("{limits:?}: {reply:?}");
        };
        assert_eq!(fault.field, field, "{limits:?}");
        let said = Refusal::BadLimits { fault }.to_string();
        assert!(said.contains(field.describe().0), "{said}");
        assert_eq!(limits_now(&mut c), before);
    }
    let floor = |field: LimitField| {
        LIMIT_RANGES
            .iter()
            .find(|(f, ..)| *f == field)
            .map(|r| r.1)
            .unwrap()
    };
    let start = |slot: u8| Request::Start {
        slot,
        telemetry_every: 1,
        config: AdaptConfig::default(),
    };
    // The least speed: the motion slows within it, past its first ticks.
    let slowest = Limits {
        max_speed: floor(LimitField::Rate(Limit::Speed)),
        ..default
    };
    assert_eq!(handle(&mut c, Request::SetLimits(slowest)), Reply::Ack);
    let (_, scene) = new_scene(&program, 0);
    assert_eq!(handle(&mut c, Request::Scene(scene)), Reply::Ack);
    let mut now = Instant::ZERO;
    assert_eq!(c.handle(now, start(0)), Reply::Ack);
    let mut rows = Vec::new();
    for k in 0..2000 {
        now = c.poll_at().unwrap_or(now);
        if let Some(sp) = c.tick(now).setpoint {
            rows.push(sp);
        }
        if k % 100 == 0 {
            c.handle(now, Request::Heartbeat);
        }
    }
    assert_eq!(
        c.status().state,
        RunState::Running,
        "{:?}",
        c.status().reason
    );
    for w in rows.windows(2) {
        let d: f32 = (0..3)
            .map(|i| (w[1].pose.position[i] - w[0].pose.position[i]).powi(2))
            .sum();
        assert!(d.sqrt() * 1000.0 <= slowest.max_speed * 1.02, "{w:?}");
    }
    brake(&mut c, &mut now);
    // Every floor at once: the start computes the slowed motion through and runs it.
    let floors = Limits {
        max_speed: floor(LimitField::Rate(Limit::Speed)),
        max_acceleration: floor(LimitField::Rate(Limit::Acceleration)),
        max_angular_speed: floor(LimitField::Rate(Limit::AngularSpeed)),
        max_angular_acceleration: floor(LimitField::Rate(Limit::AngularAcceleration)),
        max_jerk: floor(LimitField::Rate(Limit::Jerk)),
        max_angular_jerk: floor(LimitField::Rate(Limit::AngularJerk)),
        ..default
    };
    assert_eq!(handle(&mut c, Request::SetLimits(floors)), Reply::Ack);
    assert_eq!(c.handle(now, start(0)), Reply::Ack);
    for _ in 0..100 {
        now = c.poll_at().unwrap_or(now);
        c.tick(now);
    }
    assert_eq!(
        c.status().state,
        RunState::Running,
        "{:?}",
        c.status().reason
    );
    brake(&mut c, &mut now);
    assert_eq!(handle(&mut c, Request::SetLimits(slowest)), Reply::Ack);
    // Back and forth over 0.4 m for 40 s: 16 m of path, over 1,600 s at 0.01 m/s.
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("long.csv");
    let mut text = String::from("t,x,y,z,qw,qx,qy,qz\n");
    for k in 0..4000 {
        let t = k as f64 * 0.01;
        let x = 0.3 + 0.2 * (std::f64::consts::PI * t).sin();
        text += &format!("{t},{x},0,0.3,0,1,0,0\n");
    }
    std::fs::write(&csv, text).unwrap();
    let (long, bytes) = teachonce::client::trajectory_program(&csv).unwrap();
    assert!(matches!(
        upload_direct(&mut c, 1, &long, &bytes, None),
        Reply::Committed { .. }
    ));
    let here = SceneUpdate {
        tool: long.frames()[0].pose,
        objects: heapless::Vec::new(),
    };
    assert_eq!(handle(&mut c, Request::Scene(here)), Reply::Ack);
    // Refused from its length alone (`TimeLimits::least_duration`): 16 m at 0.01 m/s.
    let reply = c.handle(now, start(1));
    let Reply::Nak(Refusal::TooLong { seconds, limit }) = reply else {
        panic!("{reply:?}");
    };
    assert!(seconds > 1500.0 && limit == MAX_RUN_SECONDS, "{seconds} s");
    assert!(Refusal::TooLong { seconds, limit }
        .to_string()
        .contains("longer than the device's 600 s"));
}

/// Object radii that are NaN, negative or 1e30 m are refused in a scene and in a
/// scheduled scene, naming the object (they were accepted silently).
#[test]
fn object_radii_outside_their_range_are_refused() {
    let (program, _) = program_at(100.0);
    let mut c = controller(MemFlash::new(SIM_FLASH_SIZE), None);
    let (_, scene) = new_scene(&program, 0);
    for radius in [f32::NAN, -0.01, 1e30] {
        let mut bad = scene.clone();
        bad.objects[1].radius = radius;
        let expected = Reply::Nak(Refusal::Adapt {
            fault: AdaptFault::BadObjectRadius { object: 1 },
        });
        assert_eq!(handle(&mut c, Request::Scene(bad.clone())), expected);
        let later = Request::SceneAt {
            at: 1.0,
            scene: bad,
        };
        assert_eq!(handle(&mut c, later), expected);
    }
    assert_eq!(handle(&mut c, Request::Scene(scene)), Reply::Ack);
}

/// Hello with another version is refused clearly; nothing else goes before a hello.
#[test]
fn version_mismatch_and_hello_first() {
    let mut c = Box::new(
        teachonce_core::device::Controller::<_, _, 4096, 8, 64>::new(
            MemFlash::new(SIM_FLASH_SIZE),
            teachonce_firmware_sim::sim_buffer(),
            sim_config(Limits::default(), None, 1000).unwrap(),
        )
        .unwrap(),
    );
    assert_eq!(
        c.handle(Instant::ZERO, Request::Status),
        Reply::Nak(Refusal::HelloFirst)
    );
    let other = PROTOCOL_VERSION + 1;
    let r = c.handle(Instant::ZERO, Request::Hello { version: other });
    assert_eq!(
        r,
        Reply::Nak(Refusal::VersionMismatch {
            device: PROTOCOL_VERSION,
            host: other
        })
    );
    let Reply::Nak(refusal) = r else {
        unreachable!()
    };
    assert_eq!(
        refusal.to_string(),
        format!(
            "protocol version mismatch: the device speaks version {PROTOCOL_VERSION}, the host version {other}"
        )
    );
    // As datagrams, duplicates get the cached reply and are not executed twice.
    let mut buf = [0u8; 64];
    let n = encode_datagram(
        &ToDevice {
            seq: 9,
            request: Request::Hello {
                version: PROTOCOL_VERSION,
            },
        },
        &mut buf,
    )
    .unwrap();
    let mut reply = [0u8; 256];
    let r1 = c.on_datagram(Instant::ZERO, &buf[..n], &mut reply).unwrap();
    let first = reply[..r1].to_vec();
    let r2 = c.on_datagram(Instant::ZERO, &buf[..n], &mut reply).unwrap();
    assert_eq!(first, reply[..r2].to_vec());
    // A refused hello (another station's, of another version) leaves the session.
    assert!(matches!(
        c.handle(Instant::ZERO, Request::Hello { version: other }),
        Reply::Nak(Refusal::VersionMismatch { .. })
    ));
    assert!(matches!(
        c.handle(Instant::ZERO, Request::Status),
        Reply::Status(_)
    ));
}

/// A program over the device's sample capacity is refused up front with the reason.
#[test]
fn oversize_program_is_refused_with_the_reason() {
    // 400 Hz, not thinned (conditioning would thin it to 200 Hz, within the device).
    let unthinned = LearnOptions {
        condition_min_step_ms: Some(0.0),
        ..LearnOptions::default()
    };
    let (program, payload) = program_with(400.0, None, &unthinned);
    assert!(program.samples().len() > 4096);
    let mut s = session(
        MemFlash::new(SIM_FLASH_SIZE),
        Limits::default(),
        None,
        SERIAL,
        Faults::NONE,
        7,
    );
    let e = upload(&mut s, 0, &plan(&program, &payload, None), |_, _| {}).unwrap_err();
    let m = e.to_string();
    assert!(
        m.contains("the device holds at most 4096") && m.contains("fix: downsample"),
        "{m}"
    );
}

/// A loss-free serial session to a device holding the 100 Hz program in slot 0.
fn uploaded_100_hz_program() -> (Box<HostProgram>, Session<BenchTransport<MemFlash>>) {
    let (program, payload) = program_at(100.0);
    let mut s = session(
        MemFlash::new(SIM_FLASH_SIZE),
        Limits::default(),
        None,
        SERIAL,
        Faults::NONE,
        9,
    );
    upload(&mut s, 0, &plan(&program, &payload, None), |_, _| {}).unwrap();
    (program, s)
}

/// A `Start` whose reply was lost and that is sent again after heartbeats and status
/// requests (the host's heartbeats go on during every call) gets its cached reply,
/// not "busy": read-only requests and heartbeats leave the reply cache in place.
#[test]
fn a_start_sent_again_after_heartbeats_gets_its_own_reply() {
    let (program, mut s) = uploaded_100_hz_program();
    let (_, scene) = new_scene(&program, 0);
    s.call(Request::Scene(scene)).unwrap();
    let c = s.transport.0.controller();
    let datagram = |seq: u16, request: Request| {
        let mut buf = [0u8; 128];
        let n = encode_datagram(&ToDevice { seq, request }, &mut buf).unwrap();
        buf[..n].to_vec()
    };
    let start = datagram(
        500,
        Request::Start {
            slot: 0,
            telemetry_every: 0,
            config: AdaptConfig::default(),
        },
    );
    let mut reply = [0u8; 256];
    let n = c.on_datagram(Instant::ZERO, &start, &mut reply).unwrap();
    let first = reply[..n].to_vec();
    for (seq, request) in [
        (501, Request::Heartbeat),
        (502, Request::Status),
        (503, Request::Rows { from: 0, to: 1 }),
        (504, Request::Heartbeat),
    ] {
        c.on_datagram(Instant::ZERO, &datagram(seq, request), &mut reply)
            .unwrap();
    }
    let n = c.on_datagram(Instant::ZERO, &start, &mut reply).unwrap();
    assert_eq!(reply[..n].to_vec(), first);
    // A state-changing request takes the cache's place: the start is executed
    // again, and refused while the motion runs.
    c.on_datagram(Instant::ZERO, &datagram(505, Request::Pause), &mut reply)
        .unwrap();
    let n = c.on_datagram(Instant::ZERO, &start, &mut reply).unwrap();
    assert_ne!(reply[..n].to_vec(), first);
}

/// A scene update while running re-adapts: after it, the setpoints follow the new scene.
#[test]
fn scene_update_while_running_readapts() {
    let (program, mut s) = uploaded_100_hz_program();
    let (_, first) = new_scene(&program, 0);
    let (scene2, second) = new_scene(&program, 0);
    // The same scene with the objects 2 mm further along x.
    let mut second = second;
    for o in &mut second.objects {
        o.pose.position[0] += 0.002;
    }
    let mut scene2 = scene2;
    for o in &mut scene2.objects {
        o.pose.position[0] += 0.002;
    }
    s.call(Request::Scene(first)).unwrap();
    s.call(Request::Start {
        slot: 0,
        telemetry_every: 0,
        config: AdaptConfig::default(),
    })
    .unwrap();
    let t_update = s.transport.0.now().plus(Duration::from_millis(2));
    s.transport.0.run_until(t_update);
    s.call(Request::Scene(second)).unwrap();
    let end = s.transport.0.now().plus(Duration::from_secs(20));
    s.transport.0.run_until(end);
    assert_eq!(s.status().unwrap().state, RunState::Done);
    let adapted = adapt_to(&program, &scene2, &AdaptConfig::default()).unwrap();
    let scaling = Scaling::device(&Limits::default(), 1000.0);
    let expected = setpoints(&adapted, Some(1000.0), Some(&scaling)).unwrap();
    let got = &s.transport.0.setpoints;
    assert_eq!(got.len(), expected.len());
    // Well after the update, every setpoint is the new scene's.
    for (g, w) in got.iter().zip(&expected).skip(100) {
        for (a, b) in g.pose.position.iter().zip(w.pose.position.iter()) {
            assert!((a - b).abs() <= 1e-6, "{g:?} {w:?}");
        }
    }
}

/// The core's CRC (framing, slots) is CRC-32/IEEE (its catalogue check value) and is
/// the one the host's program file container stores after its body.
#[test]
fn one_crc_on_host_and_device() {
    assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    let (_, payload) = program_at(20.0);
    for bytes in [payload, Vec::new(), vec![7u8; 1000]] {
        let c = teachonce::format::program_file::encode(&bytes, b"notes");
        let (body, stored) = c.split_at(c.len() - 4);
        assert_eq!(u32::from_le_bytes(stored.try_into().unwrap()), crc32(body));
    }
}

/// An adapted trajectory uploaded for plain playback plays back its own samples.
#[test]
fn trajectory_upload_plays_back() {
    // Loading a host program decodes 0.8 MB on the stack: more than a test thread has.
    std::thread::Builder::new()
        .stack_size(64 << 20)
        .spawn(trajectory_upload_plays_back_inner)
        .unwrap()
        .join()
        .unwrap();
}

fn trajectory_upload_plays_back_inner() {
    let dir = tempfile::tempdir().unwrap();
    let g = PickPlace::default();
    let demo = dir.path().join("demo.csv");
    let scene = dir.path().join("scene.json");
    std::fs::write(
        &demo,
        teachonce::format::demo_csv::format_demo(&g.demonstration()),
    )
    .unwrap();
    std::fs::write(&scene, teachonce::format::scene::format_scene(&g.scene())).unwrap();
    let program = dir.path().join("p.teach");
    teachonce::cmd::learn::learn(
        &demo,
        &scene,
        &program,
        &LearnOptions::default(),
        false,
        false,
    )
    .unwrap();
    let (name, new) = g.new_scenes().into_iter().next().unwrap();
    let new_path = dir.path().join(format!("{name}.json"));
    std::fs::write(&new_path, teachonce::format::scene::format_scene(&new)).unwrap();
    let csv = dir.path().join("adapted.csv");
    teachonce::cmd::adapt::adapt(
        &program,
        &new_path,
        &csv,
        &AdaptOptions {
            config: AdaptConfig::default(),
            rate: None,
            strict_objects: false,
            scaling: None,
            joint_check: Default::default(),
        },
        false,
        false,
    )
    .unwrap();
    let (traj, bytes) = teachonce::client::trajectory_program(&csv).unwrap();
    let plan = UploadPlan::new(&traj, bytes, ProgramKind::Trajectory, None).unwrap();
    let mut s = session(
        MemFlash::new(SIM_FLASH_SIZE),
        Limits::default(),
        None,
        SERIAL,
        Faults::NONE,
        11,
    );
    upload(&mut s, 3, &plan, |_, _| {}).unwrap();
    assert_eq!(
        s.slot_info(3).unwrap().unwrap().kind,
        ProgramKind::Trajectory
    );
    let scene = SceneUpdate {
        tool: traj.frames()[0].pose,
        objects: heapless::Vec::new(),
    };
    let run = execute(&mut s, 3, scene, 10, AdaptConfig::default(), 100.0).unwrap();
    // The trajectory's own samples (100 Hz) come back: the stored times lie on the
    // compact encoding's 2^-20 s grid, within 0.5 us of the 1 kHz ticks, so a row
    // is the stream between two samples that close to one of them.
    for (got, want) in run.rows.iter().zip(traj.samples()) {
        let (p, q) = (got.pose, want.sample.pose);
        let moved = p
            .position
            .iter()
            .zip(q.position)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        // |p - q| (or |p + q|) bounds half the rotation angle between them.
        let apart = |sign: f32| {
            p.orientation
                .iter()
                .zip(q.orientation)
                .map(|(a, b)| (a - sign * b).powi(2))
                .sum::<f32>()
                .sqrt()
        };
        let turned = apart(1.0).min(apart(-1.0));
        assert!(moved < 1e-6 && turned < 1e-6, "{p:?} / {q:?}");
        assert!((got.t - want.sample.t).abs() < 1e-5);
    }
    assert_eq!(run.rows.len(), traj.samples().len());
}

/// Distance (m) from `p` to the polyline through `knots`' positions (the adapted
/// path: positions are linear between reproduced samples).
fn off_path(p: [f32; 3], knots: &[Setpoint]) -> f32 {
    let p = Vector3::from(p);
    knots
        .windows(2)
        .map(|w| {
            let (a, b) = (
                Vector3::from(w[0].pose.position),
                Vector3::from(w[1].pose.position),
            );
            let ab = b - a;
            let along = if ab.norm_squared() > 0.0 {
                ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0)
            } else {
                0.0
            };
            (a + ab * along - p).norm()
        })
        .fold(f32::INFINITY, f32::min)
}

/// Pause slows the motion along its path within the limits and holds it at rest
/// (the ticks stop); resume goes on from rest to the path's end within the limits;
/// a resume while it still slows goes on from the speed it has. Up to the pause the
/// stream is the unpaused one bit for bit, and it ends where that one ends.
#[test]
fn pause_slows_on_the_path_and_resume_goes_on() {
    let (program, payload) = program_at(50.0);
    let limits = Limits::default();
    let rate = 1000.0f32;
    let (scene, update) = new_scene(&program, 1);
    let adapted = adapt_to(&program, &scene, &AdaptConfig::default()).unwrap();
    let scaling = Scaling::device(&limits, 1000.0);
    let unpaused = setpoints(&adapted, Some(1000.0), Some(&scaling)).unwrap();
    let knots = setpoints(&adapted, None, None).unwrap();
    // At rest from the slow start of the motion; resumed while slowing at speed.
    for (pause_after_ms, resume_while_slowing) in [(350, false), (1500, true)] {
        let mut s = session(
            MemFlash::new(SIM_FLASH_SIZE),
            limits,
            None,
            SERIAL,
            Faults::NONE,
            13,
        );
        upload(&mut s, 0, &plan(&program, &payload, None), |_, _| {}).unwrap();
        s.call(Request::Scene(update.clone())).unwrap();
        s.call(Request::Start {
            slot: 0,
            telemetry_every: 0,
            config: AdaptConfig::default(),
        })
        .unwrap();
        let t = s
            .transport
            .0
            .now()
            .plus(Duration::from_millis(pause_after_ms));
        s.transport.0.run_until(t);
        s.call(Request::Pause).unwrap();
        assert_eq!(s.status().unwrap().state, RunState::Paused);
        let paused_at = s.transport.0.setpoints.len();
        if resume_while_slowing {
            // Once it slows (the stream leaves the unpaused one), 5 ms on.
            let slowing = |got: &[Setpoint]| {
                got.last().is_some_and(|g| {
                    unpaused
                        .get(got.len() - 1)
                        .is_some_and(|w| w.pose != g.pose)
                })
            };
            while !slowing(&s.transport.0.setpoints) {
                let t = s.transport.0.now().plus(Duration::from_millis(1));
                s.transport.0.run_until(t);
            }
            let t = s.transport.0.now().plus(Duration::from_millis(5));
            s.transport.0.run_until(t);
            let n = s.transport.0.setpoints.len();
            let last = &s.transport.0.setpoints[n - 2..];
            let v = (Vector3::from(last[1].pose.position) - Vector3::from(last[0].pose.position))
                .norm()
                * rate;
            assert!(v > 0.01, "{v} m/s: at rest already");
            s.call(Request::Resume).unwrap();
        } else {
            let t = s.transport.0.now().plus(Duration::from_secs(1));
            s.transport.0.run_until(t);
            let held = s.status().unwrap();
            assert_eq!(held.state, RunState::Paused);
            for _ in 0..20 {
                s.call(Request::Heartbeat).unwrap();
                let t = s.transport.0.now().plus(Duration::from_millis(100));
                s.transport.0.run_until(t);
            }
            assert_eq!(s.status().unwrap().tick, held.tick, "at rest, no ticks");
            assert!(matches!(
                s.call(Request::Pause),
                Err(DeviceError::Refused {
                    refusal: Refusal::NotRunning { .. },
                    ..
                })
            ));
            s.call(Request::Resume).unwrap();
        }
        let t = s.transport.0.now().plus(Duration::from_secs(20));
        s.transport.0.run_until(t);
        assert_eq!(s.status().unwrap().state, RunState::Done);
        let got = &s.transport.0.setpoints;
        let same = got
            .iter()
            .zip(&unpaused)
            .take_while(|(g, w)| g.pose == w.pose)
            .count();
        assert!(
            same >= 300 && same <= paused_at + 100,
            "{same} setpoints as unpaused, the pause at {paused_at}"
        );
        assert_eq!(got.last().unwrap().pose, unpaused.last().unwrap().pose);
        assert!(got.len() > unpaused.len(), "{} ticks", got.len());
        let off = got
            .iter()
            .map(|g| off_path(g.pose.position, &knots))
            .fold(0.0f32, f32::max);
        assert!(off < 2e-6, "{off} m off the path");
        // Finite differences tick to tick, the tool at rest before and after.
        let (mut peak_v, mut peak_a, mut peak_w, mut slowest) = (0.0f32, 0.0f32, 0.0f32, f32::MAX);
        let mut previous: Option<Vector3<f32>> = None;
        for (k, w) in got.windows(2).enumerate() {
            let v = (Vector3::from(w[1].pose.position) - Vector3::from(w[0].pose.position)) * rate;
            let turn = teachonce_core::rotation_between(
                &w[0].pose.try_rotation().unwrap(),
                &w[1].pose.try_rotation().unwrap(),
            )
            .norm()
                * rate;
            peak_v = peak_v.max(v.norm());
            peak_w = peak_w.max(turn);
            if k > paused_at && k < paused_at + 200 {
                slowest = slowest.min(v.norm());
            }
            if let Some(p) = previous {
                peak_a = peak_a.max((v - p).norm() * rate);
            }
            previous = Some(v);
        }
        println!(
            "pause (resume {}): {} ticks against {} unpaused, {same} the same; peaks {peak_v:.3} m/s, {peak_a:.2} m/s², {peak_w:.3} rad/s; slowest after the pause {slowest:.4} m/s; {off:.1e} m off the path",
            if resume_while_slowing { "while slowing" } else { "from rest" },
            got.len(),
            unpaused.len()
        );
        assert!(peak_v <= limits.max_speed * 1.01, "{peak_v} m/s");
        assert!(peak_w <= limits.max_angular_speed * 1.01, "{peak_w} rad/s");
        assert!(peak_a <= limits.max_acceleration * 1.02, "{peak_a} m/s²");
        if !resume_while_slowing {
            assert!(slowest < 1e-3, "{slowest} m/s: not at rest");
        }
    }
}

/// Behavior requests on the controller: only a slot pushed with a name can be
/// queued, the executive needs a scene, a behavior waiting for its object is
/// paused at the boundary (telling which object), a cancel retires it, and the run
/// ends once nothing more can happen (no scene left to come), every decision an
/// event.
#[test]
fn behavior_requests_queue_cancel_and_the_end_of_a_run() {
    use teachonce_core::behavior::{EventKind, Reason};
    let (a, pa) = program_at(20.0);
    let mut c = controller(MemFlash::new(SIM_FLASH_SIZE), None);
    assert!(matches!(
        upload_behavior(&mut c, 0, &a, &pa, None, Some(("pick", 2))),
        Reply::Committed { .. }
    ));
    assert!(matches!(
        upload_direct(&mut c, 1, &a, &pa, None),
        Reply::Committed { .. }
    ));
    let queue = |slot| Request::QueueBehavior {
        slot,
        priority: None,
        at: 0.0,
    };
    assert_eq!(
        handle(&mut c, queue(1)),
        Reply::Nak(Refusal::NotABehavior { slot: 1 })
    );
    assert_eq!(
        handle(&mut c, queue(2)),
        Reply::Nak(Refusal::EmptySlot { slot: 2 })
    );
    let start = Request::StartBehaviors {
        telemetry_every: 10,
        config: AdaptConfig::default(),
    };
    assert_eq!(handle(&mut c, start.clone()), Reply::Nak(Refusal::NoScene));
    let no_objects = SceneUpdate {
        tool: a.frames()[0].pose,
        objects: heapless::Vec::new(),
    };
    assert_eq!(
        handle(&mut c, Request::Scene(no_objects.clone())),
        Reply::Ack
    );
    // A scene still to come keeps the run going while pick waits.
    let later = Request::SceneAt {
        at: 20.0,
        scene: no_objects,
    };
    assert_eq!(handle(&mut c, later), Reply::Ack);
    assert_eq!(handle(&mut c, queue(0)), Reply::Ack);
    assert_eq!(handle(&mut c, start), Reply::Ack);
    let mut said = Vec::new();
    let mut end = None;
    let mut cancelled = false;
    while let Some(now) = c.poll_at() {
        for event in c.tick(now).events {
            match event {
                Event::Behavior(e) => said.push(e.kind),
                Event::Finished(s) => end = Some(s),
                Event::Telemetry(_) => {}
            }
        }
        if !cancelled && said.iter().any(|k| matches!(k, EventKind::Paused { .. })) {
            assert_eq!(
                handle(&mut c, Request::CancelBehavior { slot: 0 }),
                Reply::Ack
            );
            cancelled = true;
        }
    }
    let object = a.frames()[1].name.clone();
    assert_eq!(
        said,
        vec![
            EventKind::Requested { priority: 2 },
            EventKind::Started,
            EventKind::Paused {
                reason: Reason::Missing { object }
            },
            EventKind::Cancelled,
        ]
    );
    let end = end.expect("the run ends");
    assert_eq!(end.state, RunState::Done);
    assert_eq!(end.slot, Some(0));
    assert_eq!(end.tick, 20 * 1000 + 1, "at the last scheduled scene");
}

/// The host watchdog: a motion whose heartbeats stop is stopped `T` after the last
/// one and brakes to rest within the limits, in at most `v / a` and `v² / 2a` from the
/// speed it had; the state says why. A motion fed all along runs to its end.
#[test]
fn the_watchdog_brakes_a_motion_whose_host_fell_silent() {
    let timeout = Duration::from_millis(500);
    let (program, payload) = program_at(100.0);
    let (_, update) = new_scene(&program, 0);
    let limits = Limits::default();
    let mut config = sim_config(limits, None, 1000).unwrap();
    config.watchdog = Some(timeout);
    let mut c = Box::new(
        teachonce_core::device::Controller::new(
            MemFlash::new(SIM_FLASH_SIZE),
            teachonce_firmware_sim::sim_buffer(),
            config,
        )
        .unwrap(),
    );
    let hello = Request::Hello {
        version: PROTOCOL_VERSION,
    };
    assert!(matches!(handle(&mut c, hello), Reply::Hello { .. }));
    assert!(matches!(
        upload_direct(&mut c, 0, &program, &payload, None),
        Reply::Committed { .. }
    ));
    let start = |c: &mut Box<_>, at: Instant| {
        let c: &mut teachonce_core::device::Controller<_, _, 4096, 8, 64> = c;
        assert_eq!(c.handle(at, Request::Scene(update.clone())), Reply::Ack);
        let go = Request::Start {
            slot: 0,
            telemetry_every: 0,
            config: AdaptConfig::default(),
        };
        assert_eq!(c.handle(at, go), Reply::Ack);
        assert_eq!(
            c.handle(at, Request::Heartbeat),
            Reply::Watchdog { timeout_ms: 500 }
        );
    };
    // Silent from 1 s on: the setpoints until the device is at rest.
    let t0 = Instant::from_millis(1000);
    start(&mut c, t0);
    let silent_from = t0.plus(Duration::from_secs(1));
    let mut last_beat = t0;
    let mut poses = Vec::new();
    let mut tripped_at = None;
    while let Some(due) = c.poll_at() {
        if due < silent_from && due.since(last_beat) >= Duration::from_millis(100) {
            assert!(matches!(
                c.handle(due, Request::Heartbeat),
                Reply::Watchdog { .. }
            ));
            last_beat = due;
        }
        if let Some(sp) = c.tick(due).setpoint {
            poses.push((due, sp.pose.position));
        }
        if tripped_at.is_none() && c.status().state == RunState::Stopped {
            tripped_at = Some((due, poses.len()));
        }
    }
    let (tripped, index) = tripped_at.expect("the motion was not stopped");
    let silent = tripped.since(last_beat);
    assert!(
        silent > timeout && silent <= timeout + Duration::from_millis(1),
        "{silent:?}"
    );
    let speed = |k: usize| {
        let (a, b) = (poses[k - 1].1, poses[k].1);
        ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2) + (b[2] - a[2]).powi(2)).sqrt() * 1000.0
    };
    let v = speed(index - 1);
    let braking = &poses[index - 1..];
    let travelled: f32 = (index..poses.len()).map(|k| speed(k) / 1000.0).sum();
    let duration = braking.last().unwrap().0.since(braking[0].0).as_secs_f32();
    let a = limits.max_acceleration;
    assert!(v > 0.01, "the motion was at rest already: {v} m/s");
    assert!(duration <= v / a + 0.002, "{duration} s from {v} m/s");
    assert!(
        travelled <= v * v / (2.0 * a) + v * 0.002,
        "{travelled} m from {v} m/s"
    );
    for k in index..poses.len() {
        assert!(
            speed(k) <= speed(k - 1) + 1e-3,
            "speeding up while braking at {k}"
        );
    }
    let Some(StopReason::Watchdog {
        silent_ms,
        braking_ms,
        braking_mm,
    }) = c.status().reason
    else {
        panic!("{:?}", c.status().reason)
    };
    assert_eq!(silent_ms, silent.as_millis() as u32);
    assert!(braking_ms as f32 <= duration * 1000.0 + 1.0);
    assert!((braking_mm as f32 - travelled * 1000.0).abs() <= 1.0);
    println!(
        "silent {silent_ms} ms, then braking from {v:.3} m/s: {braking_ms} ms, {braking_mm} mm"
    );
    // Fed all along: the motion ends on its own.
    let t1 = Instant::from_millis(100_000);
    start(&mut c, t1);
    let mut beat = t1;
    while let Some(due) = c.poll_at() {
        if due.since(beat) >= Duration::from_millis(100) {
            c.handle(due, Request::Heartbeat);
            beat = due;
        }
        c.tick(due);
    }
    assert_eq!(c.status().state, RunState::Done);
}

/// A bench on a fast serial link (every tick's telemetry fits) with `limits` and the
/// watchdog's timeout `watchdog`, the pick-and-place program in slot 0.
fn braking_bench(
    limits: Limits,
    watchdog: Option<Duration>,
) -> (Session<BenchTransport<MemFlash>>, SceneUpdate) {
    let (program, payload) = program_at(100.0);
    let mut config = sim_config(limits, None, 1000).unwrap();
    config.watchdog = watchdog;
    let bench = Bench::new(
        MemFlash::new(SIM_FLASH_SIZE),
        config,
        BenchLink::Serial { baud: 4_000_000 },
        Faults::NONE,
        Faults::NONE,
        1,
    )
    .unwrap();
    let mut s = Session::connect(BenchTransport(bench), Duration::from_millis(200), 16).unwrap();
    upload(&mut s, 0, &plan(&program, &payload, None), |_, _| {}).unwrap();
    let (_, update) = new_scene(&program, 0);
    (s, update)
}

/// Starts slot 0 with telemetry at every tick and records it until the motion ends;
/// sends `Stop` once after the row for which `stop_now` says so.
fn record_run(
    s: &mut Session<BenchTransport<MemFlash>>,
    update: SceneUpdate,
    mut stop_now: impl FnMut(&[Telemetry]) -> bool,
) -> (Vec<Telemetry>, Status) {
    s.call(Request::Scene(update)).unwrap();
    s.call(Request::Start {
        slot: 0,
        telemetry_every: 1,
        config: AdaptConfig::default(),
    })
    .unwrap();
    let mut rows: Vec<Telemetry> = Vec::new();
    let mut stopped = false;
    loop {
        let deadline = s.transport.now().plus(Duration::from_secs(5));
        match s.next_event(deadline).unwrap() {
            Some(Event::Telemetry(t)) => {
                rows.push(t);
                if !stopped && stop_now(&rows) {
                    assert_eq!(s.call(Request::Stop).unwrap(), Reply::Ack);
                    stopped = true;
                }
            }
            Some(Event::Finished(status)) => return (rows, status),
            Some(Event::Behavior(_)) => {}
            None => panic!("no event for 5 s after {} rows", rows.len()),
        }
    }
}

/// Linear (m/s) and angular (rad/s) velocity from row `a` to row `b`, one tick apart.
fn tool_velocity(a: &Telemetry, b: &Telemetry, rate: f32) -> (Vector3<f32>, Vector3<f32>) {
    let p = |t: &Telemetry| Vector3::from(t.pose.position);
    let q = |t: &Telemetry| t.pose.try_rotation().unwrap();
    (
        (p(b) - p(a)) * rate,
        teachonce_core::rotation_between(&q(a), &q(b)) * rate,
    )
}

/// The braking at the end of `rows` (the rows from `first` on: the program time
/// frozen, every tick there): linear and angular speed fall by at most the limits'
/// accelerations a tick (and never rise), the arm is at rest in at most
/// `max(v / a, ω / α)` plus a tick and after at most `v² / 2a` plus a tick's travel,
/// from the speeds `v`, `ω` of the last streamed tick. Returns (v, ω, ticks, metres).
fn check_braking(rows: &[Telemetry], first: usize, limits: &Limits) -> (f32, f32, usize, f32) {
    let rate = 1000.0;
    let (a, alpha) = (limits.max_acceleration, limits.max_angular_acceleration);
    for w in rows[first - 2..].windows(2) {
        assert_eq!(w[1].tick, w[0].tick + 1, "a telemetry row is missing");
    }
    let (v0, w0) = tool_velocity(&rows[first - 2], &rows[first - 1], rate);
    let mut previous = (v0, w0);
    let mut travelled = 0.0;
    for k in first..rows.len() {
        assert_eq!(
            rows[k].t,
            rows[first - 1].t,
            "program time goes on while braking"
        );
        let (v, w) = tool_velocity(&rows[k - 1], &rows[k], rate);
        let slack = 1e-3;
        assert!(
            (v - previous.0).norm() <= a / rate * (1.0 + slack) + 1e-3,
            "tick {}: linear deceleration {} m/s² above {a}",
            rows[k].tick,
            (v - previous.0).norm() * rate
        );
        assert!(
            w.norm() <= previous.1.norm() + 1e-3
                && previous.1.norm() - w.norm() <= alpha / rate * (1.0 + slack) + 1e-3,
            "tick {}: angular speed {} -> {} rad/s (limit {alpha} rad/s²)",
            rows[k].tick,
            previous.1.norm(),
            w.norm()
        );
        assert!(
            v.norm() <= previous.0.norm() + 1e-4,
            "speeding up at tick {}",
            rows[k].tick
        );
        travelled += v.norm() / rate;
        previous = (v, w);
    }
    let (v, w) = (v0.norm(), w0.norm());
    assert!(
        previous.0.norm() < 1e-3 && previous.1.norm() < 1e-2,
        "not at rest: {previous:?}"
    );
    let ticks = rows.len() - first;
    let bound = (v / a).max(w / alpha) * rate + 1.0;
    assert!(
        ticks as f32 <= bound + 1.0,
        "{ticks} ticks to rest, bound {bound}"
    );
    assert!(
        travelled <= v * v / (2.0 * a) + v / rate + 1e-4,
        "{travelled} m from {v} m/s"
    );
    (v, w, ticks, travelled)
}

/// With a Franka Panda's limits (x0.95, as `limits --robot panda` sets them) the
/// device's whole stream, `Stop`'s braking and the watchdog's included, keeps every
/// 1 ms finite difference within its limit, the jerk too (linear and angular), and
/// comes to rest.
#[test]
fn with_a_jerk_limit_stops_brake_within_every_limit() {
    let panda = teachonce::robot::profile("panda").unwrap();
    let limits = teachonce::cmd::limits::with_robot(Limits::default(), &panda, 0.95);
    let planned = panda.planning_limits(0.95);
    let bound = [
        planned.max_speed,
        planned.max_acceleration,
        planned.max_jerk,
        planned.max_angular_speed,
        planned.max_angular_acceleration,
        planned.max_angular_jerk,
    ];
    let setpoint = |t: &Telemetry| Setpoint {
        t: t.t,
        pose: t.pose,
        gripper: 0.0,
        segment: 0,
    };
    for (what, watchdog) in [
        ("stop", None),
        ("watchdog", Some(Duration::from_millis(1000))),
    ] {
        // Stop while speeding up, and at speed.
        for stop_at in [0.05f32, 0.15] {
            let (mut s, update) = braking_bench(limits, watchdog);
            let (rows, status) = if watchdog.is_some() {
                // No heartbeats: the watchdog stops the motion.
                record_run(&mut s, update, |_| false)
            } else {
                record_run(&mut s, update, |rows| {
                    let n = rows.len();
                    n >= 2 && tool_velocity(&rows[n - 2], &rows[n - 1], 1000.0).0.norm() >= stop_at
                })
            };
            assert_eq!(status.state, RunState::Stopped, "{what}");
            for w in rows.windows(2) {
                assert_eq!(
                    w[1].tick,
                    w[0].tick + 1,
                    "{what}: a telemetry row is missing"
                );
            }
            let label = if watchdog.is_some() {
                "after 1 s without heartbeats".to_string()
            } else {
                format!("at {stop_at} m/s")
            };
            let stream: Vec<Setpoint> = rows.iter().map(setpoint).collect();
            let peaks = teachonce::robot::check::cartesian_peaks(&stream, 1e-3);
            for (k, (peak, limit)) in peaks.iter().zip(bound).enumerate() {
                // Speed and acceleration as the scaler bounds them; the jerk within
                // the filter's plan plus the setpoints' rounding.
                assert!(
                    *peak <= f64::from(limit) * 1.001 + 1e-3,
                    "{what} {label}: quantity {k} (v, a, j, w, alpha, angular j) {peak} above {limit}"
                );
            }
            let braking_ms = match status.reason {
                Some(
                    StopReason::Host { braking_ms, .. } | StopReason::Watchdog { braking_ms, .. },
                ) => braking_ms,
                other => panic!("{what}: {other:?}"),
            };
            let n = stream.len();
            let before = teachonce::robot::check::cartesian_peaks(
                &stream[n - braking_ms as usize - 3..n - braking_ms as usize],
                1e-3,
            );
            println!(
                "{what} {label}: {:.3} m/s, {:.3} rad/s, at rest in {braking_ms} ms; peaks {peaks:.1?}",
                before[0], before[3]
            );
            // Stopped while moving: braking takes longer than the filter's window.
            assert!(
                before[0] > 0.01 && braking_ms > 5,
                "{what}: {before:?}, {braking_ms} ms"
            );
            // The last row is the rest: the step into it is the end of the
            // deceleration, less than a tick's worth of it.
            let last = teachonce::robot::check::cartesian_peaks(&stream[n - 2..], 1e-3);
            assert!(
                last[0] <= f64::from(bound[1]) * 1e-3 && last[3] <= f64::from(bound[4]) * 1e-3,
                "{what}: not at rest: {last:?}"
            );
            if watchdog.is_some() {
                break;
            }
        }
    }
}

/// `Stop` brakes the motion to rest within the acceleration limits (linear and
/// angular), within the documented time and distance, the telemetry going on to the
/// row at rest; the status says `Host` with the braking's figures.
#[test]
fn stop_brakes_to_rest_within_the_limits() {
    let limits = Limits {
        max_acceleration: 2.0,
        max_angular_acceleration: 20.0,
        ..Limits::default()
    };
    let (mut s, update) = braking_bench(limits, None);
    let mut peak = 0.0f32;
    let (rows, status) = record_run(&mut s, update, |rows| {
        let n = rows.len();
        if n < 2 {
            return false;
        }
        let speed = tool_velocity(&rows[n - 2], &rows[n - 1], 1000.0).0.norm();
        peak = peak.max(speed);
        // Stop on the way, moving fast.
        speed >= 0.15
    });
    assert_eq!(status.state, RunState::Stopped);
    let Some(StopReason::Host {
        braking_ms,
        braking_mm,
    }) = status.reason
    else {
        panic!("{:?}", status.reason)
    };
    let last_tick = rows.last().unwrap().tick;
    assert_eq!(status.tick, last_tick + 1, "the braking ticks are counted");
    let first = rows.len() - braking_ms as usize;
    assert_ne!(rows[first].t, rows[first - 2].t, "the motion was streaming");
    let (v, w, ticks, travelled) = check_braking(&rows, first, &limits);
    assert!(v >= 0.15, "{v} m/s");
    assert_eq!(ticks, braking_ms as usize);
    assert!(
        (braking_mm as f32 - travelled * 1000.0).abs() <= 1.0,
        "{braking_mm} mm"
    );
    println!(
        "stopped at {v:.3} m/s, {w:.3} rad/s: at rest in {braking_ms} ms over {braking_mm} mm (bound {:.1} ms, {:.1} mm)",
        (v / limits.max_acceleration).max(w / limits.max_angular_acceleration) * 1000.0 + 1.0,
        (v * v / (2.0 * limits.max_acceleration) + v / 1000.0) * 1000.0
    );
    // Stopping a paused motion takes a tick: it is at rest.
    let (mut s, update) = braking_bench(limits, None);
    s.call(Request::Scene(update)).unwrap();
    s.call(Request::Start {
        slot: 0,
        telemetry_every: 0,
        config: AdaptConfig::default(),
    })
    .unwrap();
    s.call(Request::Pause).unwrap();
    s.call(Request::Stop).unwrap();
    let deadline = s.transport.now().plus(Duration::from_secs(1));
    let Some(Event::Finished(end)) = s.next_event(deadline).unwrap() else {
        panic!("no end of the motion");
    };
    assert_eq!(
        end.reason,
        Some(StopReason::Host {
            braking_ms: 1,
            braking_mm: 0
        })
    );
}

/// The start arms the watchdog: a run whose host never sends a heartbeat is stopped
/// `T` after the start and brakes to rest within the limits and the stated time.
#[test]
fn a_run_without_heartbeats_stops_after_the_timeout() {
    let timeout = Duration::from_millis(500);
    let limits = Limits::default();
    let (mut s, update) = braking_bench(limits, Some(timeout));
    let (rows, status) = record_run(&mut s, update, |_| false);
    let Some(StopReason::Watchdog {
        silent_ms,
        braking_ms,
        ..
    }) = status.reason
    else {
        panic!("{:?}", status.reason)
    };
    assert!((500..=502).contains(&silent_ms), "{silent_ms} ms");
    let first = rows.len() - braking_ms as usize;
    let (v, w, ticks, _) = check_braking(&rows, first, &limits);
    // From the start (tick 0): the timeout, then the braking.
    let stated = timeout.as_secs_f32() * 1000.0
        + (v / limits.max_acceleration).max(w / limits.max_angular_acceleration) * 1000.0
        + 2.0;
    assert!(
        status.tick as f32 <= stated,
        "{} ticks, stated {stated}",
        status.tick
    );
    assert_eq!(ticks, braking_ms as usize);
}

/// An upload abandoned for longer than `UPLOAD_IDLE` is dropped: a start is no longer
/// refused, and the slot keeps its program.
#[test]
fn an_abandoned_upload_is_dropped() {
    let (program, payload) = program_at(20.0);
    let mut c = controller(MemFlash::new(SIM_FLASH_SIZE), None);
    assert!(matches!(
        upload_direct(&mut c, 0, &program, &payload, None),
        Reply::Committed { .. }
    ));
    let header = header_of(0, &program, &payload, None, None, 2);
    let t0 = Instant::from_millis(1000);
    assert_eq!(c.handle(t0, Request::BeginUpload(header)), Reply::Ack);
    assert!(c.status().uploading);
    let (_, update) = new_scene(&program, 0);
    let go = Request::Start {
        slot: 0,
        telemetry_every: 0,
        config: AdaptConfig::default(),
    };
    let soon = t0.plus(Duration::from_secs(5));
    assert_eq!(c.handle(soon, Request::Scene(update.clone())), Reply::Ack);
    assert!(matches!(
        c.handle(soon, go.clone()),
        Reply::Nak(Refusal::Busy { .. })
    ));
    let late = t0.plus(teachonce_core::device::UPLOAD_IDLE + Duration::from_millis(1));
    assert_eq!(c.handle(late, go), Reply::Ack);
    assert!(!c.status().uploading);
    assert_eq!(c.slot_info(0).unwrap().unwrap().sequence, 1);
}

/// The boot counter survives a power cut at every one of its writes and erases: it
/// never goes back, over enough boots to fill and switch its sectors.
#[test]
fn the_boot_counter_survives_power_cuts() {
    let counter = teachonce_core::device::TripCounter {
        address: teachonce_firmware_sim::SIM_TRIP_COUNTER,
    };
    let mut flash = MemFlash::new(SIM_FLASH_SIZE);
    let mut highest = 0;
    let per_sector = teachonce_firmware_sim::flash::SECTOR / 8;
    for boot in 0..(2 * per_sector + 50) {
        // Every 7th boot loses power at its first or second flash operation.
        if boot % 7 == 3 {
            let mut cut = flash.reboot();
            cut.cut_at = Some(boot % 2);
            let _ = counter.advance(&mut cut);
            flash = cut.reboot();
        }
        let next = counter.advance(&mut flash).unwrap();
        assert!(next > highest, "boot {boot}: {next} after {highest}");
        highest = next;
        flash = flash.reboot();
    }
}

/// A keyed device runs only what its key signed: an unsigned program left in flash
/// by an unkeyed device, or one signed with another key, is refused at the start.
#[test]
fn keyed_device_loads_only_signed_programs() {
    let (program, payload) = program_at(20.0);
    let (_, update) = new_scene(&program, 0);
    let other = [0x77u8; 32];
    let mut unkeyed = controller(MemFlash::new(SIM_FLASH_SIZE), None);
    assert!(matches!(
        upload_direct(&mut unkeyed, 0, &program, &payload, None),
        Reply::Committed { .. }
    ));
    let mut signed_elsewhere = controller(MemFlash::new(SIM_FLASH_SIZE), Some(&other));
    let tag = program_tag(&other, ProgramKind::Program, 0, 1, false, &payload).unwrap();
    let header = header_of(0, &program, &payload, Some(tag), None, 1);
    let c = &mut signed_elsewhere;
    assert!(matches!(
        upload_with(|r| sealed(c, &other, r), header, &payload),
        Reply::Committed { .. }
    ));
    let key = [0x5au8; 32];
    for (flash, refusal) in [
        (unkeyed.into_flash(), Refusal::SignatureRequired),
        (signed_elsewhere.into_flash(), Refusal::BadSignature),
    ] {
        let mut c = controller(flash.reboot(), Some(&key));
        assert_eq!(sealed_start(&mut c, &key, &update), Reply::Nak(refusal));
        assert_eq!(c.status().state, RunState::Idle);
    }
}

/// Sends `update` and starts slot 0 (no telemetry), both authenticated with `key`;
/// the start's reply.
fn sealed_start(
    c: &mut teachonce_core::device::Controller<MemFlash, Vec<u8>, 4096, 8, 64>,
    key: &[u8],
    update: &SceneUpdate,
) -> Reply {
    assert_eq!(sealed(c, key, Request::Scene(update.clone())), Reply::Ack);
    let go = Request::Start {
        slot: 0,
        telemetry_every: 0,
        config: AdaptConfig::default(),
    };
    sealed(c, key, go)
}

/// `Stop` is never locked out on a keyed device: untagged, and inside an
/// authenticated request with a wrong key, it stops a signed program's motion.
#[test]
fn a_stop_with_a_bad_tag_still_stops() {
    let (program, payload) = program_at(20.0);
    let (_, update) = new_scene(&program, 0);
    let key = [0x5au8; 32];
    let mut c = controller(MemFlash::new(SIM_FLASH_SIZE), Some(&key));
    let tag = program_tag(&key, ProgramKind::Program, 0, 1, false, &payload).unwrap();
    let header = header_of(0, &program, &payload, Some(tag), None, 1);
    let k = &mut c;
    assert!(matches!(
        upload_with(|r| sealed(k, &key, r), header, &payload),
        Reply::Committed { .. }
    ));
    for stop in [Request::Stop, {
        let Reply::Session { nonce, counter } = handle(&mut c, Request::OpenSession) else {
            panic!("no session")
        };
        teachonce_core::device::session::seal(&[0x43; 32], nonce, counter + 1, &Request::Stop)
            .unwrap()
    }] {
        assert_eq!(sealed_start(&mut c, &key, &update), Reply::Ack);
        let mut now = Instant::ZERO;
        for _ in 0..100 {
            now = c.poll_at().unwrap();
            c.tick(now);
        }
        assert_eq!(c.handle(now, stop), Reply::Ack);
        while let Some(due) = c.poll_at() {
            c.tick(due);
        }
        assert!(
            matches!(c.status().reason, Some(StopReason::Host { .. })),
            "{:?}",
            c.status()
        );
    }
}

/// An angular speed limit below the program's slows the motion as the linear one
/// does: the run ends, equal to the host's scaling with the device's limits, every
/// control tick turning within the limit.
#[test]
fn low_angular_speed_limit_slows_the_motion() {
    let (program, _) = program_at(100.0);
    let (scene, _) = new_scene(&program, 0);
    let adapted = adapt_to(&program, &scene, &AdaptConfig::default()).unwrap();
    let unscaled = setpoints(&adapted, Some(1000.0), None).unwrap();
    let turn = |a: &teachonce_core::Pose, b: &teachonce_core::Pose| {
        let (qa, qb) = (a.try_rotation().unwrap(), b.try_rotation().unwrap());
        teachonce_core::method::pose::rotation_between(&qa, &qb).norm() * 1000.0
    };
    let peak = unscaled
        .windows(2)
        .map(|w| turn(&w[0].pose, &w[1].pose))
        .fold(0.0f32, f32::max);
    let limits = Limits {
        max_angular_speed: peak / 2.0,
        ..Limits::default()
    };
    for w in run_equals_host_scaling(&limits).windows(2) {
        let rate = turn(&w[0].pose, &w[1].pose);
        assert!(rate <= limits.max_angular_speed * 1.001, "{rate} rad/s");
    }
}

/// A bench transport whose host end hears nothing during `outage` (virtual time):
/// a cable pulled out and put back, everything the device sent meanwhile lost.
struct OutageTransport<F: NorFlash> {
    bench: Bench<F>,
    outage: Option<(Instant, Instant)>,
}

impl<F: NorFlash> Transport for OutageTransport<F> {
    fn send(&mut self, datagram: &[u8]) -> std::io::Result<()> {
        self.bench.send(datagram);
        Ok(())
    }
    fn recv(&mut self, deadline: Instant) -> std::io::Result<Option<Vec<u8>>> {
        loop {
            let got = self.bench.recv(deadline);
            let now = self.bench.now();
            let deaf = self
                .outage
                .is_some_and(|(from, to)| now >= from && now < to);
            if got.is_none() || !deaf {
                return Ok(got);
            }
        }
    }
    fn now(&mut self) -> Instant {
        self.bench.now()
    }
    fn describe(&self) -> String {
        "bench".into()
    }
}

/// Pushes the pick-and-place program over `faults` (both ways, `seed`, the default
/// link options) and runs it in the first new scene at 100 Hz telemetry, the host
/// deaf for `outage` (seconds from the start: from, length).
fn run_with_faults(
    faults: Faults,
    seed: u64,
    outage: Option<(f64, f64)>,
) -> teachonce::client::RunReport {
    let (program, payload) = program_at(100.0);
    let bench = Bench::new(
        MemFlash::new(SIM_FLASH_SIZE),
        sim_config(Limits::default(), None, 1000).unwrap(),
        SERIAL,
        faults,
        faults,
        seed,
    )
    .unwrap();
    let transport = OutageTransport {
        bench,
        outage: None,
    };
    let timeout = Duration::from_millis(DEFAULT_TIMEOUT_MS);
    let mut s = Session::connect(transport, timeout, DEFAULT_TRIES).unwrap();
    upload(&mut s, 1, &plan(&program, &payload, None), |_, _| {}).unwrap();
    let (_, update) = new_scene(&program, 0);
    let now = s.transport.now();
    s.transport.outage = outage.map(|(from, len)| {
        let from = now.plus(Duration::from_secs_f64(from));
        (from, from.plus(Duration::from_secs_f64(len)))
    });
    execute(&mut s, 1, update, 10, AdaptConfig::default(), 100.0).unwrap()
}

/// 20 % of the frames lost and 5 % doubled, both ways (no corruption: the scene
/// and the start get through; see the e2e test for the corrupted link): every
/// telemetry row lost on the link is fetched again from the device's ring, and the
/// run's rows equal the loss-free run's, bit for bit and numbered alike.
#[test]
fn telemetry_lost_on_the_link_is_fetched_again_from_the_ring() {
    let clean = run_with_faults(Faults::NONE, 1, None);
    assert_eq!(
        (clean.status.state, clean.missing, clean.refetched),
        (RunState::Done, 0, 0)
    );
    assert!(clean
        .rows
        .iter()
        .enumerate()
        .all(|(i, t)| t.row as usize == i));
    let faults = Faults {
        drop: 0.2,
        duplicate: 0.05,
        ..Faults::NONE
    };
    for seed in 1..=3 {
        let run = run_with_faults(faults, seed, None);
        eprintln!(
            "seed {seed}: {} rows, {} lost on the link and fetched again",
            run.rows.len(),
            run.refetched
        );
        assert_eq!(run.status.state, RunState::Done);
        assert_eq!(run.missing, 0, "seed {seed}");
        // About a fifth of the rows are lost on the way.
        assert!(
            run.refetched * 10 > clean.rows.len(),
            "seed {seed}: {}",
            run.refetched
        );
        assert_eq!(run.rows, clean.rows, "seed {seed}");
    }
}

/// An outage well within the ring's reach (1 s against 256 rows, 2.56 s at
/// 100 Hz: after it, a request waiting for its retransmission may wait up to the
/// timer's ceiling of 1 s more) loses nothing; a longer one loses the rows the ring no longer holds when the link
/// comes back, and the run reports exactly those: the rows received plus the
/// missing ones are the run's rows, and the ones received are the loss-free ones.
#[test]
fn an_outage_longer_than_the_ring_reports_the_rows_gone() {
    let clean = run_with_faults(Faults::NONE, 1, None);
    let short = run_with_faults(Faults::NONE, 1, Some((1.0, 1.0)));
    assert_eq!((short.missing, short.rows.len()), (0, clean.rows.len()));
    assert!(short.refetched >= 90, "{}", short.refetched);
    assert_eq!(short.rows, clean.rows);
    let long = run_with_faults(Faults::NONE, 1, Some((1.0, 5.0)));
    eprintln!(
        "outage of 5 s: {} of {} rows missing, {} fetched again",
        long.missing,
        clean.rows.len(),
        long.refetched
    );
    assert_eq!(long.status.state, RunState::Done);
    assert_eq!(long.missing + long.rows.len(), clean.rows.len());
    // 500 rows sent into the outage; the ring keeps the last 256 of them at most.
    let ring = teachonce_core::device::TELEMETRY_RING;
    assert!(
        (500 - ring..=500).contains(&long.missing),
        "{}",
        long.missing
    );
    for t in &long.rows {
        assert_eq!(*t, clean.rows[t.row as usize]);
    }
}
