#!/usr/bin/env python3
"""Baselines side by side with teachonce, on the same pairs, in the same run.

Pairwise cross validation as in the paper (Sec. IV) and `teachonce eval`: for
every ordered pair (A, B), A != B, of the demonstrations of a task directory
(NAME.csv + NAME.scene.json), learn from A, adapt to B's start (B's first sample
pose) and B's objects, and compare the result with B by the paper's MSD (a mean
distance, metres) and R^2 (its correlation over 3-D positions), after resampling
the shorter path to the longer one's length with a cubic Hermite spline
(Catmull-Rom tangents on a uniform index parameter): a line-by-line port of
host/src/metrics.rs, so that every method is scored by the same metric.

Methods (all get the same inputs: A's samples and scene, B's first sample pose
and B's objects; objects are paired by kind and name, as teachonce does):
  playback    A as recorded.
  rigid       All of A moved by the rigid map of its first object, new * old^-1
              (for tasks with several objects: the first object of A's scene).
  dmp         movement_primitives.dmp.CartesianDMP (50 weights per dimension,
              package defaults otherwise) fitted to A's positions and quaternions;
              start = B's start pose; goal = A's end pose moved rigidly, from A's
              scene into B's, with the frame nearest to A's end (an object; or the
              start frame for a task that returns to where it began); rolled out
              for A's duration at A's sample times.
  dmp-smooth  the same with smooth_scaling=True (Pastor et al. 2009): the
              package's option for a changed goal; a much stronger baseline here.
  tps         thin-plate-spline warp (PyPI thin-plate-spline, tps.ThinPlateSpline,
              alpha 0, order 2: in 3-D the kernel r) of A's positions; control
              points: for each frame (start and objects) its origin and the points
              +-0.05 m along its three axes, mapped from A's scene to B's.
  teachonce   `teachonce eval DIR --json --transfer MODEL` for each transfer model
              (two-frame, the default; stretch, the paper's), same pairs.
  floor (same situation)
              playback over the pairs whose start (within 5 cm) and objects
              (within 2 cm and 0.1 rad) are the same: two demonstrations of one
              situation (on RAIL: method.md's human floor).

With --demos K only K demonstrations per task (evenly spaced in file order) are
used, by every method: teachonce is run on a directory of links to the same K
files, so all methods still see exactly the same K (K - 1) ordered pairs.

Usage (from the repository root, after `cargo build --release -p teachonce` and
`python3 -m venv tests/baselines/.venv && tests/baselines/.venv/bin/pip install -r
tests/baselines/requirements.txt`):
  tests/baselines/.venv/bin/python tests/baselines/baselines.py \
      ../shared/data/rail/REACHING ../shared/data/rail/PUSHING [--json] [--quick --check]
"""

from __future__ import annotations

import os

# One BLAS thread per worker process: the parallelism is over pairs.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import csv
import importlib.metadata
import json
import multiprocessing as mp
import platform
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
DEFAULT_TEACHONCE = REPO / "target" / "release" / "teachonce"
PY_METHODS = ("playback", "rigid", "dmp", "dmp-smooth", "tps")
TEACHONCE_MODELS = ("two-frame", "stretch")
TPS_ARM = 0.05  # metres, half-length of the control crosses of the TPS
DMP_WEIGHTS = 50  # basis functions per dimension of the DMP's forcing term
# Pairs whose start and objects are this close are "the same situation": the
# playback MSD over them is the human floor (method.md).
FLOOR_START_TOL = 0.05
FLOOR_OBJECT_TOL = 0.02
FLOOR_ANGLE_TOL = 0.1  # radians, between the objects' orientations


# --------------------------------------------------------------------------
# Data


@dataclass
class Obj:
    name: str
    kind: str
    position: np.ndarray  # (3,)
    rotation: np.ndarray  # (3, 3)
    quat: np.ndarray  # (4,) w-first


@dataclass
class Demo:
    name: str
    t: np.ndarray  # (n,)
    pos: np.ndarray  # (n, 3)
    quat: np.ndarray  # (n, 4) w-first
    objects: list[Obj] = field(default_factory=list)
    # B's positions as teachonce compares them (through f32), for the metric.
    ref: np.ndarray | None = None


def quat_normalise(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = quat_normalise(np.asarray(q, dtype=float))
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product, w-first; broadcasts over leading axes."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    return np.asarray(q, dtype=float) * np.array([1.0, -1.0, -1.0, -1.0])


def read_demo(csv_path: Path) -> Demo:
    with open(csv_path, newline="", encoding="utf-8-sig") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    header = [h.strip() for h in rows[0]]
    col = {h: i for i, h in enumerate(header)}
    data = np.array([[float(v) for v in r] for r in rows[1:]], dtype=float)
    pos = data[:, [col["x"], col["y"], col["z"]]]
    quat = data[:, [col["qw"], col["qx"], col["qy"], col["qz"]]]
    scene = json.loads(csv_path.with_suffix(".scene.json").read_text())
    objects = [
        Obj(
            name=o.get("name", ""),
            kind=o.get("kind", ""),
            position=np.array(o["position"], dtype=float),
            rotation=quat_to_matrix(o["orientation_wxyz"]),
            quat=quat_normalise(np.array(o["orientation_wxyz"], dtype=float)),
        )
        for o in scene.get("objects", [])
    ]
    return Demo(
        name=csv_path.stem,
        t=data[:, col["t"]],
        pos=pos,
        quat=quat,
        objects=objects,
        ref=pos.astype(np.float32).astype(np.float64),
    )


def list_demos(task_dir: Path) -> list[Path]:
    return sorted(
        p for p in task_dir.iterdir() if p.suffix == ".csv" and p.with_suffix(".scene.json").exists()
    )


def pick_evenly(paths: list[Path], k: int | None) -> list[Path]:
    if not k or k >= len(paths):
        return paths
    idx = sorted({round(i * (len(paths) - 1) / (k - 1)) for i in range(k)}) if k > 1 else [0]
    return [paths[i] for i in idx]


def match_objects(a: Demo, b: Demo) -> list[tuple[Obj, Obj]]:
    """A's objects paired with B's: same kind and name where given, else the
    next unused object of the same kind (teachonce matches by kind and name)."""
    used: set[int] = set()
    pairs = []
    for oa in a.objects:
        cands = [i for i, ob in enumerate(b.objects) if i not in used and ob.kind == oa.kind]
        named = [i for i in cands if oa.name and b.objects[i].name == oa.name]
        pick = (named or cands or [None])[0]
        if pick is None:
            raise ValueError(f"{b.name}: no object of kind {oa.kind!r} for {a.name}'s {oa.name!r}")
        used.add(pick)
        pairs.append((oa, b.objects[pick]))
    return pairs


# --------------------------------------------------------------------------
# Metric: a port of host/src/metrics.rs


def resample_hermite(points: np.ndarray, n: int) -> np.ndarray:
    length = len(points)
    if n == length or length == 0:
        return points
    if length == 1 or n == 1:
        return np.repeat(points[:1], n, axis=0)
    idx = np.arange(length)
    lo = np.maximum(idx - 1, 0)
    hi = np.minimum(idx + 1, length - 1)
    tangents = (points[hi] - points[lo]) / (hi - lo)[:, None].astype(float)
    u = np.arange(n, dtype=float) * float(length - 1) / float(n - 1)
    i = np.minimum(np.floor(u).astype(int), length - 2)
    s = (u - i)[:, None]
    h00 = 2.0 * s**3 - 3.0 * s * s + 1.0
    h10 = s**3 - 2.0 * s * s + s
    h01 = -2.0 * s**3 + 3.0 * s * s
    h11 = s**3 - s * s
    return h00 * points[i] + h10 * tangents[i] + h01 * points[i + 1] + h11 * tangents[i + 1]


def similarity(reproduced: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    n = max(len(reproduced), len(reference))
    a = resample_hermite(reproduced, n)
    b = resample_hermite(reference, n)
    if a.shape == b.shape and np.array_equal(a, b):
        return 0.0, 1.0
    msd = float(np.linalg.norm(a - b, axis=1).sum() / max(n, 1))
    da = a - (a / len(a)).sum(axis=0)
    db = b - (b / len(b)).sum(axis=0)
    va, vb = float((da * da).sum()), float((db * db).sum())
    r2 = float((da * db).sum() / np.sqrt(va * vb)) if va > 0 and vb > 0 else 0.0
    return msd, r2


# --------------------------------------------------------------------------
# Baselines. Each `fit_*` learns from A once; the returned function adapts to B.


def rigid_map(old: Obj, new: Obj):
    """Rigid map new * old^-1 of positions."""
    rot = new.rotation @ old.rotation.T

    def apply(p: np.ndarray) -> np.ndarray:
        return (p - old.position) @ rot.T + new.position

    return apply, rot


def start_frame(d: Demo) -> Obj:
    """f_0: the tool pose of the first sample."""
    q = quat_normalise(d.quat[0])
    return Obj(name="start", kind="start", position=d.pos[0], rotation=quat_to_matrix(q), quat=q)


def fit_playback(a: Demo):
    return lambda b: a.pos


def fit_rigid(a: Demo):
    if not a.objects:
        raise ValueError(f"{a.name}: rigid needs an object")

    def adapt(b: Demo) -> np.ndarray:
        oa, ob = match_objects(a, b)[0]
        apply, _ = rigid_map(oa, ob)
        return apply(a.pos)

    return adapt


def frame_crosses(origin: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """The origin and the points +-TPS_ARM along the frame's three axes: (7, 3)."""
    axes = rotation.T  # rows: the frame's x, y, z axes in the world
    return np.vstack([origin, origin + TPS_ARM * axes, origin - TPS_ARM * axes])


def fit_tps(a: Demo):
    from tps import ThinPlateSpline

    def adapt(b: Demo) -> np.ndarray:
        src, dst = [], []
        for oa, ob in [(start_frame(a), start_frame(b))] + match_objects(a, b):
            src.append(frame_crosses(oa.position, oa.rotation))
            dst.append(frame_crosses(ob.position, ob.rotation))
        spline = ThinPlateSpline(alpha=0.0)
        spline.fit(np.vstack(src), np.vstack(dst))
        return spline.transform(a.pos)

    return adapt


def fit_dmp(a: Demo, n_weights: int | None = None, smooth: bool = False):
    """CartesianDMP fitted to A. Returns adapt(b) for the positions on B, and
    adapt_full(b), the package's full Cartesian rollout (positions and quaternions).

    The package's position system is linear in start and goal (its forcing term is
    not scaled by goal - start: `_dmp_acc` is (alpha (beta (g - y) - tau y') + f) /
    tau^2), and so is its RK4 step. So the positions rolled out for any start y0 and
    goal g are those rolled out for A's own (y0_A, g_A) plus (y0 - y0_A) s(t) + (g -
    g_A) c(t), with s and c the package's rollouts from start 1 to goal 0 and from 0
    to 1 without forcing (one 3-D rollout). `adapt` uses that (two package
    rollouts per A, then O(n) per pair); `adapt_full` is the package's rollout per pair, run on one B per
    A to check that both agree and to time the DMP honestly."""
    from movement_primitives.dmp import CartesianDMP
    from movement_primitives.dmp._cartesian_dmp import (
        CARTESIAN_DMP_STEP_FUNCTIONS,
        DEFAULT_CARTESIAN_DMP_STEP_FUNCTION,
    )
    from movement_primitives.dmp._dmp import DEFAULT_DMP_STEP_FUNCTION, DMP_STEP_FUNCTIONS
    from movement_primitives.dmp._forcing_term import ForcingTerm

    n_weights = n_weights or DMP_WEIGHTS

    t = a.t - a.t[0]
    quat = a.quat.copy()
    # Continuous quaternion signs (the data already are; this makes sure).
    for j in range(1, len(quat)):
        if np.dot(quat[j], quat[j - 1]) < 0:
            quat[j] = -quat[j]
    sample_dt = float(np.median(np.diff(t)))
    dmp = CartesianDMP(execution_time=float(t[-1]), dt=sample_dt, n_weights_per_dim=n_weights, smooth_scaling=smooth)
    dmp.imitate(t, np.hstack([a.pos, quat]))
    step_pos = DMP_STEP_FUNCTIONS[DEFAULT_DMP_STEP_FUNCTION]
    step_rot = CARTESIAN_DMP_STEP_FUNCTIONS[DEFAULT_CARTESIAN_DMP_STEP_FUNCTION]
    # The position system takes one RK4 step per sample whatever int_dt is (as in
    # dmp.open_loop); the quaternion system takes Euler steps of int_dt. Orientations
    # do not enter the metric, so they are integrated at the sample interval, not the
    # default 1 ms (ten times the cost for no number here).
    rot_int_dt = sample_dt
    zeros = np.zeros(3)
    unforced = ForcingTerm(3, n_weights, float(t[-1]), 0.0, dmp.forcing_term_pos.overlap,
                           dmp.forcing_term_pos.alpha_z)  # weights all zero

    def rollout_pos(start: np.ndarray, goal: np.ndarray, forcing) -> np.ndarray:
        """movement_primitives' dmp_open_loop, at A's sample times."""
        y, yd = start.astype(float).copy(), np.zeros(3)
        out = np.empty((len(t), 3))
        out[0] = y
        for j in range(1, len(t)):
            step_pos(
                t[j - 1], t[j], y, yd,
                goal_y=goal, goal_yd=zeros, goal_ydd=zeros,
                start_y=start, start_yd=zeros, start_ydd=zeros,
                goal_t=dmp.execution_time_, start_t=0.0,
                alpha_y=dmp.alpha_y[:3], beta_y=dmp.beta_y[:3],
                forcing_term=forcing, coupling_term=None,
                int_dt=dmp.int_dt, smooth_scaling=dmp.smooth_scaling,
            )
            out[j] = y
        return out

    def rollout_rot(start: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """movement_primitives' dmp_open_loop_quaternion, at A's sample times."""
        y, yd = start.astype(float).copy(), np.zeros(3)
        out = np.empty((len(t), 4))
        out[0] = y
        for j in range(1, len(t)):
            step_rot(
                t[j - 1], t[j], y, yd,
                goal_y=goal, goal_yd=zeros, goal_ydd=zeros,
                start_y=start, start_yd=zeros, start_ydd=zeros,
                goal_t=dmp.execution_time_, start_t=0.0,
                alpha_y=dmp.alpha_y[3:], beta_y=dmp.beta_y[3:],
                forcing_term=dmp.forcing_term_rot, coupling_term=None,
                int_dt=rot_int_dt, smooth_scaling=dmp.smooth_scaling,
            )
            out[j] = y
        return out

    end_pos, end_quat = a.pos[-1], quat[-1]
    # The goal moves with the frame nearest to A's end: an object, or the start
    # frame f_0 for a task that returns to where it began (T2's S5-S7).
    frames_a = [start_frame(a)] + a.objects
    nearest = int(np.argmin([np.linalg.norm(end_pos - f.position) for f in frames_a]))

    def start_goal(b: Demo):
        oa, ob = (start_frame(a), start_frame(b)) if nearest == 0 else match_objects(a, b)[nearest - 1]
        apply, _ = rigid_map(oa, ob)
        goal_pos = apply(end_pos)
        goal_quat = quat_mul(quat_mul(ob.quat, quat_conj(oa.quat)), end_quat)
        start_quat = b.quat[0] if np.dot(b.quat[0], goal_quat) >= 0 else -b.quat[0]
        return np.hstack([b.pos[0], start_quat]), np.hstack([goal_pos, goal_quat])

    def adapt_full(b: Demo) -> np.ndarray:
        start, goal = start_goal(b)
        dmp.configure(start_y=start, goal_y=goal)
        pos = rollout_pos(dmp.start_y[:3], dmp.goal_y[:3], dmp.forcing_term_pos)
        rollout_rot(dmp.start_y[3:], dmp.goal_y[3:])  # the package's full Cartesian rollout
        return pos

    start_a, goal_a = a.pos[0].copy(), end_pos.copy()
    base = rollout_pos(start_a, goal_a, dmp.forcing_term_pos)
    unit = rollout_pos(np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), unforced)
    s_resp, g_resp = unit[:, :1], unit[:, 1:2]

    def adapt(b: Demo) -> np.ndarray:
        start, goal = start_goal(b)
        return base + (start[:3] - start_a) * s_resp + (goal[:3] - goal_a) * g_resp

    adapt.full = adapt_full
    adapt.goal_frame = frames_a[nearest].name or frames_a[nearest].kind
    return adapt


FITTERS = {
    "playback": fit_playback,
    "rigid": fit_rigid,
    "dmp": fit_dmp,
    "dmp-smooth": lambda a: fit_dmp(a, smooth=True),
    "tps": fit_tps,
}


# --------------------------------------------------------------------------
# Running the pairs


_DEMOS: list[Demo] = []  # set in the parent before the pool forks


def f32(p: np.ndarray) -> np.ndarray:
    """Through f32, as teachonce's outputs and references are, so that an unchanged
    demonstration compares exactly (MSD 0, R^2 1)."""
    return p.astype(np.float32).astype(np.float64)


def run_row(job: tuple[str, int]) -> dict:
    """All pairs (A, B) of one row A under one method, plus the self-mapping A->A.
    CPU times: learning from A, and adapting (the metric excluded)."""
    method, i = job
    demos = _DEMOS
    n = len(demos)
    a = demos[i]
    results: list[tuple[float, float] | None] = []
    self_result = None
    fit_cpu, adapt_cpu, adapt_count = 0.0, 0.0, 0
    check = None  # DMP: (max |superposition - package rollout|, B's index)
    err = None
    t0 = time.process_time()
    try:
        adapt = FITTERS[method](a)
    except Exception as e:  # noqa: BLE001 - counted as failures, not hidden
        adapt, err = None, repr(e)
    fit_cpu = time.process_time() - t0
    full = getattr(adapt, "full", None)
    goal_frame = getattr(adapt, "goal_frame", None)
    for k, b in enumerate(demos):
        res = None
        if adapt is not None:
            try:
                t0 = time.process_time()
                out = adapt(b)
                dt = time.process_time() - t0
                if full is not None and k == (i + 1) % n:
                    t0 = time.process_time()
                    out_full = full(b)
                    dt = time.process_time() - t0
                    check = (float(np.abs(out_full - out).max()), k)
                    adapt_cpu, adapt_count = adapt_cpu + dt, adapt_count + 1
                elif full is None and k != i:
                    adapt_cpu, adapt_count = adapt_cpu + dt, adapt_count + 1
                res = similarity(f32(out), b.ref) if np.all(np.isfinite(out)) else None
            except Exception as e:  # noqa: BLE001
                err = repr(e)
        if k == i:
            self_result = res
        else:
            results.append(res)
    return {"row": i, "results": results, "self": self_result, "fit_cpu": fit_cpu,
            "adapt_cpu": adapt_cpu, "adapt_count": adapt_count, "check": check, "error": err,
            "goal_frame": goal_frame}


def summarise(task: str, method: str, results, self_results, wall: float, cpu: float | None, note: str = ""):
    ok = [r for r in results if r is not None]
    msds = sorted(r[0] for r in ok)
    count = max(len(ok), 1)
    self_ok = [r for r in self_results if r is not None]
    return {
        "task": task,
        "method": method,
        "pairs": len(results),
        "failed": len(results) - len(ok),
        "mean_msd": sum(msds) / count,
        "median_msd": msds[len(msds) // 2] if msds else 0.0,
        "mean_r2": sum(r[1] for r in ok) / count,
        "share_r2_ge_07": sum(1 for r in ok if r[1] >= 0.7) / count,
        "wall_ms_per_pair": 1e3 * wall / max(len(results), 1),
        "cpu_ms_per_pair": None if cpu is None else 1e3 * cpu / max(len(results), 1),
        "self_max_msd": max((r[0] for r in self_ok), default=None) if len(self_ok) == len(self_results) else None,
        "self_min_r2": min((r[1] for r in self_ok), default=None) if len(self_ok) == len(self_results) else None,
        "self_exact": bool(self_ok) and len(self_ok) == len(self_results) and all(r == (0.0, 1.0) for r in self_ok),
        "note": note,
    }


def same_situation(a: Demo, b: Demo) -> bool:
    if np.linalg.norm(a.pos[0] - b.pos[0]) > FLOOR_START_TOL or len(a.objects) != len(b.objects):
        return False
    try:
        return all(
            np.linalg.norm(oa.position - ob.position) <= FLOOR_OBJECT_TOL
            and 2 * np.arccos(min(1.0, abs(float(np.dot(oa.quat, ob.quat))))) <= FLOOR_ANGLE_TOL
            for oa, ob in match_objects(a, b)
        )
    except ValueError:
        return False


def run_teachonce(binary: Path, task_dir: Path, model: str, n_demos: int) -> dict:
    cmd = [str(binary), "eval", str(task_dir), "--json", "--transfer", model]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr}")
    (res,) = json.loads(proc.stdout)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    pairs = res["pairs"]
    assert pairs == n_demos * (n_demos - 1), (pairs, n_demos)
    return {
        "task": None,
        "method": f"teachonce {model}",
        "pairs": pairs,
        "failed": res["failed"],
        "mean_msd": res["mean_msd"],
        "median_msd": res["median_msd"],
        "mean_r2": res["mean_r2"],
        "share_r2_ge_07": res["share_r2_ge_07"],
        "wall_ms_per_pair": 1e3 * wall / pairs,
        "cpu_ms_per_pair": 1e3 * cpu / pairs,
        "self_max_msd": 0.0 if res["self_mappings_exact"] else None,
        "self_min_r2": 1.0 if res["self_mappings_exact"] else None,
        "self_exact": bool(res["self_mappings_exact"]),
        "note": "wall time of the `teachonce eval` process: includes file loading, learning and the self-mappings",
    }


def evaluate_task(task_dir: Path, args, pool_size: int) -> list[dict]:
    global _DEMOS
    paths = pick_evenly(list_demos(task_dir), args.demos)
    if len(paths) < 2:
        raise SystemExit(f"{task_dir}: fewer than two demonstrations with a scene")
    task = task_dir.name
    _DEMOS = [read_demo(p) for p in paths]
    n = len(_DEMOS)
    rows = []
    ctx = mp.get_context("fork")
    with ctx.Pool(pool_size) as pool:
        for method in args.methods:
            progress(f"{task}: {method} on {n * (n - 1)} pairs")
            t0 = time.perf_counter()
            parts = pool.map(run_row, [(method, i) for i in range(n)], chunksize=1)
            wall = time.perf_counter() - t0
            parts.sort(key=lambda p: p["row"])
            results = [r for p in parts for r in p["results"]]
            self_results = [p["self"] for p in parts]
            errors = sorted({p["error"] for p in parts if p["error"]})
            note = {
                "playback": "",
                "rigid": "whole demonstration moved with its first object",
                "dmp": f"CartesianDMP, {DMP_WEIGHTS} weights per dimension, package defaults; goal: end pose moved with the frame nearest to it",
                "dmp-smooth": f"the same with smooth_scaling=True (Pastor et al. 2009)",
                "tps": f"ThinPlateSpline(alpha=0), 7 control points per frame (origin, +-{TPS_ARM} m on each axis)",
            }[method]
            if errors:
                note += ("; " if note else "") + "errors: " + "; ".join(errors[:3])
            pairs = len(results)
            adapt_count = sum(p["adapt_count"] for p in parts)
            mean_adapt = sum(p["adapt_cpu"] for p in parts) / max(adapt_count, 1)
            cpu = sum(p["fit_cpu"] for p in parts) + mean_adapt * pairs
            row = summarise(task, method, results, self_results, wall, cpu, note)
            if method.startswith("dmp"):
                checks = [p["check"] for p in parts if p["check"]]
                worst = max((c[0] for c in checks), default=float("nan"))
                goals: dict[str, int] = {}
                for p in parts:
                    goals[p["goal_frame"]] = goals.get(p["goal_frame"], 0) + 1
                row["dmp_goal_frames"] = goals
                row["note"] += " (" + ", ".join(f"{k}: {v} demos" for k, v in sorted(goals.items())) + ")"
                row["dmp_check_max_abs_m"] = worst
                row["dmp_check_pairs"] = len(checks)
                # The pass above used the superposition: its wall time is not the DMP's.
                row["wall_ms_per_pair"] = row["cpu_ms_per_pair"] / pool_size
                row["wall_estimated"] = True
                row["note"] += (f"; positions by superposition of package rollouts, checked against the "
                                f"package's full rollout on {len(checks)} pairs: max diff {worst:.1e} m; "
                                f"time: the full rollout's")
                if not worst <= 1e-6:
                    raise SystemExit(f"{task}: DMP superposition disagrees with the package's rollout by {worst} m")
            rows.append(row)
        # Human floor: playback over the pairs that share start and object poses.
        floor = [
            similarity(f32(a.pos), b.ref)
            for i, a in enumerate(_DEMOS)
            for k, b in enumerate(_DEMOS)
            if i != k and same_situation(a, b)
        ]
        if floor:
            row = summarise(task, "floor (same situation)", floor, [], 0.0, None,
                            f"playback over the {len(floor)} pairs with the same situation "
                            f"(start within {FLOOR_START_TOL} m, objects within {FLOOR_OBJECT_TOL} m "
                            f"and {FLOOR_ANGLE_TOL} rad)")
            row["wall_ms_per_pair"] = None
            rows.append(row)
    if not args.no_teachonce:
        with tempfile.TemporaryDirectory(prefix=f"baselines-{task}-") as tmp:
            if len(paths) == len(list_demos(task_dir)):
                eval_dir = task_dir
            else:
                eval_dir = Path(tmp) / task
                eval_dir.mkdir()
                for p in paths:
                    for f in (p, p.with_suffix(".scene.json")):
                        (eval_dir / f.name).symlink_to(f.resolve())
            for model in TEACHONCE_MODELS:
                progress(f"{task}: teachonce {model} on {n * (n - 1)} pairs")
                row = run_teachonce(args.teachonce, eval_dir, model, n)
                row["task"] = task
                rows.append(row)
    return rows


def progress(msg: str) -> None:
    print(f"[baselines] {msg}", file=sys.stderr, flush=True)


def fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def markdown(rows: list[dict]) -> str:
    out = [
        "| task | method | pairs | failed | mean MSD (m) | median MSD (m) | mean R² | R² ≥ 0.7 | wall ms/pair | cpu ms/pair | self A→A: max MSD / min R² |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        if r["method"] == "floor (same situation)":
            self_col = "-"
        elif r["self_exact"]:
            self_col = "exact (0 / 1)"
        elif r["self_max_msd"] is None:
            self_col = "failed"
        else:
            self_col = f"{r['self_max_msd']:.2e} / {r['self_min_r2']:.6f}"
        out.append(
            f"| {r['task']} | {r['method']} | {r['pairs']} | {r['failed']} | {r['mean_msd']:.4f} | "
            f"{r['median_msd']:.4f} | {r['mean_r2']:.3f} | {100 * r['share_r2_ge_07']:.1f} % | "
            f"{'≈' if r.get('wall_estimated') else ''}{fmt(r['wall_ms_per_pair'], '.2f')} | "
            f"{fmt(r['cpu_ms_per_pair'], '.2f')} | {self_col} |"
        )
    return "\n".join(out)


def versions() -> dict:
    out = {"python": platform.python_version()}
    for pkg in ("numpy", "scipy", "movement-primitives", "thin-plate-spline", "pytransform3d"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def main(argv=None) -> int:
    global DMP_WEIGHTS
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dirs", nargs="+", type=Path, help="task directories (NAME.csv + NAME.scene.json)")
    ap.add_argument("--json", action="store_true", help="print JSON instead of the Markdown table")
    ap.add_argument("--json-out", type=Path, help="also write the JSON to this file")
    ap.add_argument("--methods", nargs="+", default=list(PY_METHODS), choices=PY_METHODS)
    ap.add_argument("--demos", type=int, default=None,
                    help="use only K demonstrations per task (evenly spaced), by every method: K (K-1) pairs")
    ap.add_argument("--quick", action="store_true", help="smoke test: --demos 8 (56 pairs per task)")
    ap.add_argument("--dmp-weights", type=int, default=DMP_WEIGHTS,
                    help=f"n_weights_per_dim of the CartesianDMP [{DMP_WEIGHTS}]")
    ap.add_argument("--workers", type=int, default=2, help="worker processes for the Python baselines [2]")
    ap.add_argument("--teachonce", type=Path, default=DEFAULT_TEACHONCE,
                    help=f"teachonce binary [{DEFAULT_TEACHONCE.relative_to(REPO)}]")
    ap.add_argument("--no-teachonce", action="store_true", help="skip the teachonce rows")
    ap.add_argument("--check", action="store_true",
                    help="exit 1 unless playback and teachonce self-mappings are exact and no pair failed")
    args = ap.parse_args(argv)
    DMP_WEIGHTS = args.dmp_weights
    if args.quick and args.demos is None:
        args.demos = 8
    if args.demos is not None and args.demos < 2:
        ap.error("--demos must be at least 2")
    if not args.no_teachonce and not args.teachonce.exists():
        ap.error(f"{args.teachonce} not found: run `cargo build --release -p teachonce` first, or pass --no-teachonce")

    t0 = time.perf_counter()
    rows = []
    for d in args.dirs:
        rows.extend(evaluate_task(d, args, args.workers))
    total = time.perf_counter() - t0

    doc = json.dumps({"rows": rows, "seconds": total, "workers": args.workers,
                      "demos_per_task": args.demos, "dmp_weights": DMP_WEIGHTS, "versions": versions()}, indent=1)
    if args.json_out:
        args.json_out.write_text(doc + "\n")
    if args.json:
        print(doc)
    else:
        print(markdown(rows))
        print()
        print(f"MSD: the paper's mean distance (m); R²: its correlation over 3-D positions. "
              f"Python baselines on {args.workers} worker processes, teachonce eval on its own threads. "
              f"Total {total:.1f} s.")
    if args.check:
        must_be_exact = ("playback", "teachonce two-frame", "teachonce stretch")
        bad = [r for r in rows if r["failed"] or (r["method"] in must_be_exact and not r["self_exact"])]
        if bad:
            for r in bad:
                print(f"check failed: {r['task']} {r['method']}: failed {r['failed']}, self exact {r['self_exact']}",
                      file=sys.stderr)
            return 1
        print("baselines check: ok", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
