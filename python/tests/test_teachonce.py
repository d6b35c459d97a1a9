"""The Python package against the CLI: same programs, same trajectories, same messages.

The CLI binary is target/release/teachonce (built by `cargo test --workspace --release`),
or $TEACHONCE_BIN. The RAIL pairs need the data set beside the checkout
(../shared/data/rail) or $TEACHONCE_RAIL_DIR; without it those tests are skipped.
"""

import json
import os
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest

import teachonce

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(os.environ.get("TEACHONCE_BIN", ROOT / "target" / "release" / "teachonce"))
RAIL = Path(os.environ.get("TEACHONCE_RAIL_DIR", ROOT.parent / "shared" / "data" / "rail"))


def cli(*args):
    """Runs the CLI; returns (exit code, stdout, stderr)."""
    done = subprocess.run([str(BIN), *map(str, args)], capture_output=True, text=True)
    return done.returncode, done.stdout, done.stderr


def cli_ok(*args):
    code, out, err = cli(*args)
    assert code == 0, err
    return out


def cli_error(*args):
    """The CLI's error message (its stderr line without the `teachonce: error: ` prefix)."""
    code, _, err = cli(*args)
    assert code == 1, err
    lines = [l for l in err.splitlines() if l.startswith("teachonce: error: ")]
    assert len(lines) == 1, err
    return lines[0].removeprefix("teachonce: error: ")


def read_csv(path):
    """Header names and rows (float64) of a CSV the CLI reads or writes."""
    lines = [l for l in Path(path).read_text().splitlines() if l.strip() and not l.startswith("#")]
    header = lines[0].split(",")
    return header, np.array([[float(v) for v in l.split(",")] for l in lines[1:]])


def demonstration(path):
    """(t, pq, gripper or None) of a demonstration CSV."""
    header, rows = read_csv(path)
    assert header[:8] == ["t", "x", "y", "z", "qw", "qx", "qy", "qz"]
    gripper = rows[:, header.index("gripper")] if "gripper" in header else None
    return rows[:, 0], rows[:, 1:8], gripper


def scene(path):
    """(start pq or None, objects) of a scene JSON."""
    data = json.loads(Path(path).read_text())
    start = data.get("start")
    pq = None if start is None else np.r_[start["position"], start["orientation_wxyz"]]
    return pq, data["objects"]


def assert_same_trajectory(trajectory, csv_path):
    """The trajectory equals the CLI's CSV, every value as the f32 the CLI computed."""
    header, rows = read_csv(csv_path)
    f32 = np.float32
    assert len(trajectory.t) == len(rows)
    np.testing.assert_array_equal(f32(trajectory.t), f32(rows[:, 0]))
    np.testing.assert_array_equal(f32(trajectory.pq), f32(rows[:, 1:8]))
    np.testing.assert_array_equal(trajectory.segment, rows[:, header.index("segment")])
    if "gripper" in header:
        np.testing.assert_array_equal(f32(trajectory.gripper), f32(rows[:, header.index("gripper")]))
    else:
        assert trajectory.gripper is None


@pytest.fixture(scope="session")
def demo_dir(tmp_path_factory):
    """`teachonce demo`'s files: a pick-and-place demonstration with a gripper and its scenes."""
    out = tmp_path_factory.mktemp("demo")
    cli_ok("demo", "--out", out)
    return out


def rail_pairs():
    """(task, demonstration, new scene): the first file of each task in the second's scene."""
    return [
        pytest.param(task, f"{task}/u01_d01.csv", f"{task}/u01_d02.scene.json", id=task)
        for task in ("REACHING", "PUSHING")
    ]


def rail(relative):
    if not RAIL.is_dir():
        pytest.skip(f"RAIL data set {RAIL} not found (set TEACHONCE_RAIL_DIR)")
    return RAIL / relative


def learn_file(csv, scene_path, **options):
    t, pq, gripper = demonstration(csv)
    start, objects = scene(scene_path)
    return teachonce.learn(t, pq, objects, gripper=gripper, start_pq=start, **options)


def test_adapted_to_its_own_scene_a_program_reproduces_its_demonstration(demo_dir):
    t, pq, gripper = demonstration(demo_dir / "demo.csv")
    start, objects = scene(demo_dir / "scene.json")
    program = teachonce.learn(t, pq, objects, gripper=gripper, start_pq=start, no_condition=True)
    # From the demonstration's own start (None), learned as recorded and not retimed:
    # the samples as the program keeps them, on the compact encoding's grids (time
    # and gripper within 4.8e-7, a coordinate within 3.9e-6 m, a quaternion
    # component within 3.3e-6).
    own = program.adapt(None, objects, no_time_scaling=True)
    np.testing.assert_allclose(own.t, np.float32(t), rtol=0, atol=5e-7)
    np.testing.assert_allclose(own.pq, pq, rtol=0, atol=6e-6)
    np.testing.assert_allclose(own.gripper, np.float32(gripper), rtol=0, atol=5e-7)
    # Object and transfer segments alternate, from the start's to the last object's,
    # and cover every sample.
    kinds = [s["kind"] for s in program.segments]
    assert kinds == ["object", "transfer"] * (len(kinds) // 2) + ["object"], kinds
    assert program.segments[0]["first_sample"] == 0
    assert program.segments[-1]["last_sample"] == len(t) - 1
    for first, second in zip(program.segments, program.segments[1:]):
        assert second["first_sample"] == first["last_sample"] + 1
    assert own.segment[0] == 0 and own.segment[-1] == len(program.segments) - 1


def test_the_demo_program_and_its_adaptations_equal_the_clis(demo_dir, tmp_path):
    program = learn_file(demo_dir / "demo.csv", demo_dir / "scene.json")
    cli_ok("learn", demo_dir / "demo.csv", "--scene", demo_dir / "scene.json", "-o", tmp_path / "cli.teach")
    program.save(tmp_path / "py.teach")
    assert (tmp_path / "py.teach").read_bytes() == (tmp_path / "cli.teach").read_bytes()
    for name in ("scene.json", "scene-moved.json", "scene-swapped-sides.json"):
        start, objects = scene(demo_dir / name)
        out = tmp_path / f"cli-{name}.csv"
        said = cli_ok("adapt", tmp_path / "cli.teach", "--scene", demo_dir / name, "-o", out, "--rate", 100)
        trajectory = program.adapt(start, objects, rate=100)
        assert_same_trajectory(trajectory, out)
        assert f"; {trajectory.moved_frames} of " in said, said


@pytest.mark.parametrize("task, demo, new_scene", rail_pairs())
def test_a_rail_pair_equals_the_clis_adapt(task, demo, new_scene, tmp_path):
    csv = rail(demo)
    own_scene = csv.with_name(csv.name.replace(".csv", ".scene.json"))
    program = learn_file(csv, own_scene)
    cli_ok("learn", csv, "--scene", own_scene, "-o", tmp_path / "cli.teach")
    program.save(tmp_path / "py.teach")
    assert (tmp_path / "py.teach").read_bytes() == (tmp_path / "cli.teach").read_bytes(), task
    cli_ok("adapt", tmp_path / "cli.teach", "--scene", rail(new_scene), "-o", tmp_path / "cli.csv")
    start, objects = scene(rail(new_scene))
    trajectory = program.adapt(start, objects)
    assert_same_trajectory(trajectory, tmp_path / "cli.csv")
    # The other scene moved the target: the reproduction ends elsewhere than the demonstration.
    _, pq, _ = demonstration(csv)
    assert np.linalg.norm(trajectory.pq[-1, :3] - pq[-1, :3]) > 0.01


def test_a_saved_program_is_read_by_the_cli_and_a_cli_program_by_load(demo_dir, tmp_path):
    program = learn_file(demo_dir / "demo.csv", demo_dir / "scene.json", d_max=0.06)
    program.save(tmp_path / "py.teach")
    moved = demo_dir / "scene-moved.json"
    cli_ok("adapt", tmp_path / "py.teach", "--scene", moved, "-o", tmp_path / "out.csv", "--transfer", "stretch")
    start, objects = scene(moved)
    loaded = teachonce.Program.load(tmp_path / "py.teach")
    assert loaded.segments == program.segments
    assert_same_trajectory(loaded.adapt(start, objects, transfer="stretch"), tmp_path / "out.csv")
    inspected = json.loads(cli_ok("inspect", tmp_path / "py.teach", "--json"))
    assert inspected["segments"] == program.segments


def write_demo(path, t, pq):
    # Rust's spelling of not-a-number (the package writes the arrays as Rust prints them).
    text = lambda v: "NaN" if np.isnan(v) else repr(float(v))
    rows = "\n".join(",".join(text(v) for v in (ti, *row)) for ti, row in zip(t, pq))
    path.write_text("t,x,y,z,qw,qx,qy,qz\n" + rows + "\n")


def write_scene(path, start, objects):
    # The text the package makes of the same values, so that line and column agree.
    start_dict = {"position": list(start[:3]), "orientation_wxyz": list(start[3:])}
    path.write_text(json.dumps({"start": start_dict, "objects": objects}))


@pytest.mark.parametrize(
    "breakage",
    [
        pytest.param(lambda t, pq: pq.__setitem__((3, 3), 2.0), id="quaternion-not-unit"),
        pytest.param(lambda t, pq: t.__setitem__(5, t[4]), id="time-repeated"),
        pytest.param(lambda t, pq: pq.__setitem__((2, 0), np.nan), id="not-finite"),
    ],
)
def test_a_bad_demonstration_raises_the_clis_message(demo_dir, tmp_path, breakage):
    t, pq, _ = demonstration(demo_dir / "demo.csv")
    start, objects = scene(demo_dir / "scene.json")
    breakage(t, pq)
    write_demo(tmp_path / "bad.csv", t, pq)
    write_scene(tmp_path / "scene.json", start, objects)
    message = cli_error("learn", tmp_path / "bad.csv", "--scene", tmp_path / "scene.json", "-o", tmp_path / "p.teach")
    with pytest.raises(teachonce.Error) as raised:
        teachonce.learn(t, pq, objects, start_pq=start)
    assert str(raised.value) == message.replace(str(tmp_path / "bad.csv"), "<demonstration>")
    assert isinstance(raised.value, ValueError)


@pytest.mark.parametrize(
    "field, value",
    [("radius", -0.01), ("orientation_wxyz", [1.0, 1.0, 0.0, 0.0]), ("colour", "red"), ("name", "")],
)
def test_a_bad_scene_raises_the_clis_message(demo_dir, tmp_path, field, value):
    program = learn_file(demo_dir / "demo.csv", demo_dir / "scene.json")
    program.save(tmp_path / "p.teach")
    start, objects = scene(demo_dir / "scene-moved.json")
    objects[1][field] = value
    write_scene(tmp_path / "bad.json", start, objects)
    message = cli_error("adapt", tmp_path / "p.teach", "--scene", tmp_path / "bad.json", "-o", tmp_path / "o.csv")
    with pytest.raises(teachonce.Error) as raised:
        program.adapt(start, objects)
    assert str(raised.value) == message.replace(str(tmp_path / "bad.json"), "<scene>")


def test_bad_options_raise_the_clis_messages(demo_dir, tmp_path):
    program = learn_file(demo_dir / "demo.csv", demo_dir / "scene.json")
    program.save(tmp_path / "p.teach")
    start, objects = scene(demo_dir / "scene-moved.json")
    scene_file = demo_dir / "scene-moved.json"
    message = cli_error("adapt", tmp_path / "p.teach", "--scene", scene_file, "-o", tmp_path / "o.csv", "--rate", 7)
    with pytest.raises(teachonce.Error, match="^" + message.replace("(", r"\(").replace(")", r"\)") + "$"):
        program.adapt(start, objects, rate=7)
    with pytest.raises(teachonce.Error, match=r"--max-speed -1: must be positive"):
        program.adapt(start, objects, max_speed=-1)
    with pytest.raises(teachonce.Error, match=r"unexpected argument '--d-mx'.*'--d-max'"):
        learn_file(demo_dir / "demo.csv", demo_dir / "scene.json", d_mx=0.1)
    with pytest.raises(teachonce.Error, match=r"invalid value 'bent' for '--transfer"):
        program.adapt(start, objects, transfer="bent")
    t, pq, _ = demonstration(demo_dir / "demo.csv")
    with pytest.raises(teachonce.Error, match=r"pq: shape \(\d+, 6\), expected \(\d+, 7\)"):
        teachonce.learn(t, pq[:, :6], objects)
    with pytest.raises(teachonce.Error, match=r"start_pq: 3 values, expected 7"):
        program.adapt(start[:3], objects)


def test_warnings_are_the_clis_and_strict_refuses_as_the_cli(demo_dir, tmp_path):
    t, pq, gripper = demonstration(demo_dir / "demo.csv")
    start, objects = scene(demo_dir / "scene.json")
    millimetres = [dict(o, position=[1000 * v for v in o["position"]]) for o in objects]
    start_mm = np.r_[1000 * start[:3], start[3:]]
    write_scene(tmp_path / "mm.json", start_mm, millimetres)
    code, _, err = cli("learn", demo_dir / "demo.csv", "--scene", tmp_path / "mm.json", "-o", tmp_path / "p.teach")
    cli_warnings = [
        l.removeprefix("teachonce: warning: ").replace(str(tmp_path / "mm.json"), "<scene>")
        for l in err.splitlines()
        if l.startswith("teachonce: warning: ")
    ]
    assert code == 0 and cli_warnings, err
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        teachonce.learn(t, pq, millimetres, gripper=gripper, start_pq=start_mm)
    assert [str(w.message) for w in caught] == cli_warnings
    assert all(issubclass(w.category, teachonce.PlausibilityWarning) for w in caught)
    strict = cli_error("learn", demo_dir / "demo.csv", "--scene", tmp_path / "mm.json", "-o", tmp_path / "p.teach", "--strict")
    with pytest.raises(teachonce.Error) as raised:
        teachonce.learn(t, pq, millimetres, gripper=gripper, start_pq=start_mm, strict=True)
    assert str(raised.value) == strict.replace(str(tmp_path / "mm.json"), "<scene>")


def test_load_of_a_missing_file_raises_the_clis_message(tmp_path):
    missing = tmp_path / "none.teach"
    message = cli_error("inspect", missing)
    with pytest.raises(teachonce.Error) as raised:
        teachonce.Program.load(missing)
    assert str(raised.value) == message
