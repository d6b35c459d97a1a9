#!/usr/bin/env python3
"""x86-64 instruction counts (callgrind ``Ir``) of the budget's workload.

Runs ``teachonce-perf check`` (the same workload as the Cortex-M4F firmware:
2,000 samples, 8 frames, learn, adapt, 100 ticks, re-adapt, 100 ticks) under
``valgrind --tool=callgrind`` and reports the inclusive instruction count per call
of the ``#[inline(never)]`` wrappers ``measured_learn``, ``measured_adapt``,
``measured_readapt`` (the in-place re-adaptation), ``measured_tick`` and
``measured_scaled_tick`` (the time-scaled tick within a Panda's limits; tests/qemu-m4/scenario). Repeatable: callgrind counts
instructions, not time.

Python 3.11 standard library only; needs valgrind.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

WRAPPER = re.compile(r"measured_(learn|adapt|readapt|tick|scaled_tick)\b")


def fail(message: str, code: int = 1) -> None:
    print(f"callgrind: error: {message}", file=sys.stderr)
    sys.exit(code)


def parse(path: Path) -> tuple[dict[str, int], dict[str, int]]:
    """Inclusive cost and call count of every function in a callgrind output file
    (first event only: Ir)."""
    names: dict[str, str] = {}
    inclusive: dict[str, int] = defaultdict(int)
    calls: dict[str, int] = defaultdict(int)
    current = None
    pending_call: str | None = None

    def name(spec: str) -> str:
        m = re.match(r"\((\d+)\)(?: (.*))?", spec)
        if not m:
            return spec
        if m.group(2) is not None:
            names[m.group(1)] = m.group(2)
        return names.get(m.group(1), spec)

    cfn = None
    with path.open() as f:
        for line in f:
            line = line.rstrip("\n")
            if not line:
                continue
            if line.startswith("fn="):
                current = name(line[3:])
                continue
            if line.startswith("cfn="):
                cfn = name(line[4:])
                continue
            if line.startswith("calls="):
                count = int(line[6:].split()[0])
                calls[cfn] += count
                pending_call = cfn
                continue
            c = line[0]
            if c.isdigit() or c in "+-*":
                fields = line.split()
                cost = int(fields[1]) if len(fields) > 1 else 0
                if current is not None:
                    # Self cost, or the inclusive cost of the call just announced.
                    inclusive[current] += cost
                pending_call = None
                continue
            # fl= fi= fe= ob= cob= cfi= cfl= jump= jcnd= and header lines: no cost.
    return dict(inclusive), dict(calls)


def run(binary: Path, args: list[str], workdir: Path) -> dict[str, dict]:
    if not shutil.which("valgrind"):
        fail("valgrind not found (Debian/Ubuntu: apt-get install -y valgrind)", 3)
    out = workdir / "callgrind.out"
    cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", str(binary), *args]
    proc = subprocess.run(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr[-3000:])
        fail(f"{' '.join(cmd)} exited with {proc.returncode}")
    inclusive, calls = parse(out)
    found: dict[str, dict] = {}
    for fn, cost in inclusive.items():
        m = WRAPPER.search(fn)
        if not m:
            continue
        key = m.group(1)
        entry = found.setdefault(key, {"instructions": 0, "calls": 0})
        entry["instructions"] += cost
        entry["calls"] += calls.get(fn, 0)
    for key, entry in found.items():
        entry["per_call"] = entry["instructions"] / entry["calls"] if entry["calls"] else 0.0
    return {"wrappers": found, "stdout": proc.stdout}


def main() -> int:
    root = Path(__file__).resolve().parent.parent.parent
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bin", type=Path, default=root / "target/perf/release/teachonce-perf",
                    help="teachonce-perf binary (default: %(default)s)")
    ap.add_argument("--json", type=Path, help="write the figures here")
    args = ap.parse_args()
    if not args.bin.is_file():
        fail(f"{args.bin}: build it first (cd tests/perf && cargo build --release)")
    with tempfile.TemporaryDirectory(prefix="callgrind-") as tmp:
        result = run(args.bin, ["check"], Path(tmp))
    w = result["wrappers"]
    samples = 2000
    m = re.search(r"LEARN samples=(\d+)", result["stdout"])
    if m:
        samples = int(m.group(1))
    print("x86-64 (callgrind Ir: instructions, not cycles), same workload as the Cortex-M4F image")
    if "learn" in w:
        print(f"  learn (2,000 samples, 8 frames)    {w['learn']['per_call']:>12,.0f}   "
              f"({w['learn']['per_call'] / samples:,.0f} per sample)")
    if "adapt" in w:
        print(f"  adapt (mean of {w['adapt']['calls']} adaptations)      {w['adapt']['per_call']:>12,.0f}")
    if "readapt" in w:
        print(f"  re-adaptation (mean of {w['readapt']['calls']})        {w['readapt']['per_call']:>12,.0f}")
    if "tick" in w:
        print(f"  control tick (mean of {w['tick']['calls']})         {w['tick']['per_call']:>12,.0f}")
    if "scaled_tick" in w:
        print(f"  time-scaled tick (mean of {w['scaled_tick']['calls']})   {w['scaled_tick']['per_call']:>12,.0f}")
    if args.json:
        args.json.write_text(json.dumps({"samples": samples, "wrappers": w}, indent=2) + "\n")
    if set(w) != {"learn", "adapt", "readapt", "tick", "scaled_tick"}:
        fail(f"wrappers missing from the profile: found {sorted(w)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
