"""Writes a ROS 2 bag (MCAP) of a known demonstration with the MCAP project's own
ROS 2 writer (mcap-ros2-support), independent of teachonce's reader, for
tests/tests/import.rs.

    python write_bag.py DEMO.csv SCENE.json OUT.mcap [--mode good|lz4|none|json-tf|cdr-bomb]

The ground truth is a demonstration CSV (t,x,y,z,qw,qx,qy,qz,gripper; the tool
pose in the robot base) and its scene JSON. The bag holds, at stamps
1.7e9 s + t (nanoseconds rounded):

* /tf_static: world -> base (A, a turn and a shift) and flange -> tool (F), plus
  a tree of its own, table_root -> marker, joined to nothing;
* /tf: base -> flange = P(t) F^-1 for every sample, where P(t) is the CSV's pose:
  every 7th pair written in swapped order, every 11th message twice, and every
  13th followed by a message at the same stamp with a wrong pose (tf2 keeps the
  first of a stamp); the objects as world -> NAME_link = A T(v t) O, every 5th
  sample and the last, where O is the scene's pose and T(v t) slides the object
  along the base's x at v = 0.1 m/s;
* /joint_states: arm_joint (0.3) and finger_joint = gripper / 2 (one finger of a
  two-finger gripper, so --gripper-scale 2);
* /tool_pose: geometry_msgs/PoseStamped, the tool pose A P(t) in `world`.

The chunks are zstd-compressed (the writer's default); mode lz4 writes the same
bag with lz4 chunks, mode none uncompressed, mode json-tf a bag whose /tf channel is
JSON-encoded instead (an unsupported encoding), mode cdr-bomb a bag whose one /tf
message (200 bytes of CDR) claims a frame name of 4 GiB.
"""

import csv
import json
import math
import sys

from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from mcap_ros2.writer import Writer

EPOCH_NS = 1_700_000_000 * 1_000_000_000
SLIDE = 0.1  # m/s along the base's x

TIME = "int32 sec\nuint32 nanosec\n"
HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
VECTOR3 = "float64 x\nfloat64 y\nfloat64 z\n"
QUATERNION = "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"
SEP = "=" * 80 + "\n"


def msgdef(main, deps):
    """A ROS 2 message definition as rosbag2 stores it: the main text, then each
    dependency after a separator line and `MSG: type`."""
    return main + "".join(f"{SEP}MSG: {name}\n{text}" for name, text in deps)


TF_DEF = msgdef(
    "geometry_msgs/TransformStamped[] transforms\n",
    [
        ("geometry_msgs/TransformStamped", "std_msgs/Header header\nstring child_frame_id\nTransform transform\n"),
        ("std_msgs/Header", HEADER),
        ("builtin_interfaces/Time", TIME),
        ("geometry_msgs/Transform", "Vector3 translation\nQuaternion rotation\n"),
        ("geometry_msgs/Vector3", VECTOR3),
        ("geometry_msgs/Quaternion", QUATERNION),
    ],
)
POSE_DEF = msgdef(
    "std_msgs/Header header\nPose pose\n",
    [
        ("std_msgs/Header", HEADER),
        ("builtin_interfaces/Time", TIME),
        ("geometry_msgs/Pose", "Point position\nQuaternion orientation\n"),
        ("geometry_msgs/Point", VECTOR3),
        ("geometry_msgs/Quaternion", QUATERNION),
    ],
)
JOINT_DEF = msgdef(
    "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
    [("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME)],
)


# Poses as (position, quaternion w, x, y, z).
def qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def rotate(q, v):
    w, x, y, z = qmul(qmul(q, (0.0, *v)), (q[0], -q[1], -q[2], -q[3]))
    return (x, y, z)


def compose(a, b):
    (pa, qa), (pb, qb) = a, b
    r = rotate(qa, pb)
    return ((pa[0] + r[0], pa[1] + r[1], pa[2] + r[2]), qmul(qa, qb))


def inverse(a):
    p, q = a
    qi = (q[0], -q[1], -q[2], -q[3])
    r = rotate(qi, p)
    return ((-r[0], -r[1], -r[2]), qi)


def about(axis, angle, p):
    s = math.sin(angle / 2)
    return (p, (math.cos(angle / 2), axis[0] * s, axis[1] * s, axis[2] * s))


BASE_IN_WORLD = about((0, 0, 1), math.radians(30), (0.2, -0.1, 0.05))
TOOL_IN_FLANGE = about((0, 1, 0), math.radians(20), (0.0, 0.01, 0.12))


def stamp(ns):
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def transform(parent, child, ns, pose):
    (x, y, z), (qw, qx, qy, qz) = pose
    return {
        "header": {"stamp": stamp(ns), "frame_id": parent},
        "child_frame_id": child,
        "transform": {
            "translation": {"x": x, "y": y, "z": z},
            "rotation": {"x": qx, "y": qy, "z": qz, "w": qw},
        },
    }


def read_demo(path):
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(line for line in f if not line.startswith("#"))]
    return [
        (
            float(r["t"]),
            ((float(r["x"]), float(r["y"]), float(r["z"])),
             (float(r["qw"]), float(r["qx"]), float(r["qy"]), float(r["qz"]))),
            float(r["gripper"]),
        )
        for r in rows
    ]


def write_one_tf(out, profile, schema_encoding, schema, encoding, data):
    """A bag of one /tf message of `data` in `encoding`."""
    with open(out, "wb") as f:
        w = McapWriter(f)
        w.start(profile=profile, library="teachonce-test")
        schema_id = w.register_schema("tf2_msgs/msg/TFMessage", schema_encoding, schema)
        channel = w.register_channel("/tf", encoding, schema_id)
        w.add_message(channel, EPOCH_NS, data, EPOCH_NS)
        w.finish()


def write_json_tf(out):
    """A /tf channel in JSON: readable MCAP, an encoding teachonce refuses."""
    write_one_tf(out, "", "jsonschema", b"{}", "json", b'{"transforms": []}')


def write_cdr_bomb(out):
    """A /tf message whose first frame_id claims 0xFFFFFFF0 bytes."""
    body = bytes([0, 1, 0, 0]) + (1).to_bytes(4, "little") + (7).to_bytes(4, "little")
    body += (500).to_bytes(4, "little") + (0xFFFFFFF0).to_bytes(4, "little")
    write_one_tf(out, "ros2", "ros2msg", b"", "cdr", body + b"a" * (200 - len(body)))


def write_good(demo, scene, out, compression):
    samples = read_demo(demo)
    with open(scene) as f:
        objects = json.load(f)["objects"]
    stamps = [EPOCH_NS + round(t * 1e9) for t, _, _ in samples]
    flange_of_tool = inverse(TOOL_IN_FLANGE)

    # /tf in groups, one per sample (its message, its repeats) and one per object
    # update; every 7th pair of groups is written swapped, so a repeat never comes
    # before the message it repeats.
    groups = []
    for k, ((t, pose, _), ns) in enumerate(zip(samples, stamps)):
        msg = {"transforms": [transform("base", "flange", ns, compose(pose, flange_of_tool))]}
        group = [msg]
        if k % 11 == 0:
            group.append(msg)
        if k % 13 == 0:
            wrong = ((9.0, 9.0, 9.0), (0.0, 1.0, 0.0, 0.0))
            group.append({"transforms": [transform("base", "flange", ns, wrong)]})
        groups.append(group)
        if k % 5 == 0 or k == len(samples) - 1:
            groups.append([{"transforms": [
                transform(
                    "world",
                    f"{o['name']}_link",
                    ns,
                    compose(BASE_IN_WORLD, compose(
                        ((SLIDE * t, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),
                        (tuple(o["position"]), tuple(o["orientation_wxyz"])),
                    )),
                )
                for o in objects
            ]}])
    for k in range(0, len(groups) - 1, 7):
        groups[k], groups[k + 1] = groups[k + 1], groups[k]
    tf = [msg for group in groups for msg in group]

    with open(out, "wb") as f:
        w = Writer(f, compression=compression)
        tf_schema = w.register_msgdef("tf2_msgs/msg/TFMessage", TF_DEF)
        pose_schema = w.register_msgdef("geometry_msgs/msg/PoseStamped", POSE_DEF)
        joint_schema = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_DEF)
        w.write_message("/tf_static", tf_schema, {"transforms": [
            transform("world", "base", EPOCH_NS, BASE_IN_WORLD),
            transform("flange", "tool", EPOCH_NS, TOOL_IN_FLANGE),
            transform("table_root", "marker", EPOCH_NS, about((0, 0, 1), 0.0, (1.0, 0.0, 0.0))),
        ]}, log_time=EPOCH_NS)
        for k, msg in enumerate(tf):
            w.write_message("/tf", tf_schema, msg, log_time=EPOCH_NS + k)
        for (t, pose, gripper), ns in zip(samples, stamps):
            w.write_message("/joint_states", joint_schema, {
                "header": {"stamp": stamp(ns), "frame_id": ""},
                "name": ["arm_joint", "finger_joint"],
                "position": [0.3, gripper / 2],
                "velocity": [],
                "effort": [],
            }, log_time=ns)
            (x, y, z), (qw, qx, qy, qz) = compose(BASE_IN_WORLD, pose)
            w.write_message("/tool_pose", pose_schema, {
                "header": {"stamp": stamp(ns), "frame_id": "world"},
                "pose": {
                    "position": {"x": x, "y": y, "z": z},
                    "orientation": {"x": qx, "y": qy, "z": qz, "w": qw},
                },
            }, log_time=ns)
        w.finish()


def main(argv):
    demo, scene, out = argv[1:4]
    mode = argv[5] if len(argv) > 5 and argv[4] == "--mode" else "good"
    if mode == "json-tf":
        write_json_tf(out)
    elif mode == "cdr-bomb":
        write_cdr_bomb(out)
    elif mode == "lz4":
        write_good(demo, scene, out, CompressionType.LZ4)
    elif mode == "none":
        write_good(demo, scene, out, CompressionType.NONE)
    else:
        write_good(demo, scene, out, CompressionType.ZSTD)


if __name__ == "__main__":
    main(sys.argv)
