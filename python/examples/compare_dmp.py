#!/usr/bin/env python3
"""teachonce against movement_primitives' Cartesian DMP on one RAIL pair (A, B).

Both learn from demonstration A (its samples; teachonce also its scene), are adapted
to B's start (B's first sample pose) and B's objects, and are compared with B's
recording by the paper's MSD (mean distance after resampling to a common length,
metres). The DMP, its goal rule and the metric are those of tests/baselines/
baselines.py (the DMP rolled out by the package, the metric a port of
host/src/metrics.rs), so the numbers are the baselines' for this pair; teachonce is
run as `teachonce eval` runs it (demonstrated timing, at the recorder's rate).

Usage (a venv with the teachonce wheel and tests/baselines/requirements.txt):
  python python/examples/compare_dmp.py [A.csv B.csv]
Default: RAIL REACHING u01_d01 -> u01_d02 from ../shared/data/rail beside the
checkout, or $TEACHONCE_RAIL_DIR.
"""

import json
import os
import sys
from pathlib import Path

import numpy as np

import teachonce

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "baselines"))
from baselines import fit_dmp, read_demo, similarity  # noqa: E402


def objects_of(csv_path):
    """The scene JSON's object dicts beside a demonstration CSV (NAME.scene.json)."""
    return json.loads(csv_path.with_suffix(".scene.json").read_text())["objects"]


def main(a_path, b_path):
    a, b = read_demo(a_path), read_demo(b_path)

    program = teachonce.learn(a.t, np.hstack([a.pos, a.quat]), objects_of(a_path))
    recorder_rate = (len(a.t) - 1) / (a.t[-1] - a.t[0])
    start_b = np.hstack([b.pos[0], b.quat[0]])
    reproduced = program.adapt(start_b, objects_of(b_path), rate=recorder_rate, no_time_scaling=True)
    msd_teachonce, r2_teachonce = similarity(reproduced.pq[:, :3], b.ref)

    dmp = fit_dmp(a)  # CartesianDMP, 50 weights per dimension, fitted to A
    msd_dmp, r2_dmp = similarity(dmp.full(b), b.ref)
    smooth = fit_dmp(a, smooth=True)
    msd_smooth, r2_smooth = similarity(smooth.full(b), b.ref)

    print(f"A = {a_path.name} (learned from), B = {b_path.name} (start and objects; compared with)")
    print(f"  program: {program}; DMP goal moves with {dmp.goal_frame!r}")
    print(f"  teachonce             MSD {msd_teachonce:.4f} m  R^2 {r2_teachonce:.4f}")
    print(f"  CartesianDMP          MSD {msd_dmp:.4f} m  R^2 {r2_dmp:.4f}")
    print(f"  CartesianDMP smooth   MSD {msd_smooth:.4f} m  R^2 {r2_smooth:.4f}")


if __name__ == "__main__":
    if len(sys.argv) == 3:
        pair = Path(sys.argv[1]), Path(sys.argv[2])
    elif len(sys.argv) == 1:
        rail = Path(os.environ.get("TEACHONCE_RAIL_DIR", ROOT.parent / "shared" / "data" / "rail"))
        if not rail.is_dir():
            sys.exit(f"compare_dmp.py: RAIL data set {rail} not found; give A.csv B.csv or set TEACHONCE_RAIL_DIR")
        pair = rail / "REACHING" / "u01_d01.csv", rail / "REACHING" / "u01_d02.csv"
    else:
        sys.exit(__doc__)
    main(*pair)
