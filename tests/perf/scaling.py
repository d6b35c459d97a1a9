#!/usr/bin/env python3
"""How the core's costs grow with samples n and frames m (x86-64, callgrind Ir).

For every n in 500, 1000, 2000, 4000, 8000, 16000 and m in 2, 4, 8, 16 runs
``teachonce-perf scale n m`` (a tour over m - 1 objects at 100 Hz, a program of
capacity exactly n samples, m frames, 64 segments; learn once, adapt to two moved
scenes, 100 control ticks after each) under callgrind and prints markdown tables
of the instructions per learn, per adapt and per tick, counted inclusively in the
``#[inline(never)]`` wrappers (see callgrind.py).

Python 3.11 standard library only; needs valgrind and the built binary.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import callgrind  # noqa: E402

SAMPLES = [500, 1000, 2000, 4000, 8000, 16000]
FRAMES = [2, 4, 8, 16]


def one(binary: Path, n: int, m: int) -> dict:
    with tempfile.TemporaryDirectory(prefix=f"scale-{n}-{m}-") as tmp:
        result = callgrind.run(binary, ["scale", str(n), str(m)], Path(tmp))
    w = result["wrappers"]
    if set(w) != {"learn", "adapt", "tick"}:
        callgrind.fail(f"n={n} m={m}: wrappers missing: {sorted(w)}")
    line = result["stdout"].strip()
    segments = int(line.split("segments=")[1].split()[0]) if "segments=" in line else 0
    return {"n": n, "m": m, "segments": segments, "learn": w["learn"]["per_call"],
            "adapt": w["adapt"]["per_call"], "adapt_calls": w["adapt"]["calls"],
            "tick": w["tick"]["per_call"], "tick_calls": w["tick"]["calls"]}


def table(rows: list[dict], key: str, title: str, per_sample: bool = False) -> str:
    by = {(r["n"], r["m"]): r for r in rows}
    ms = sorted({r["m"] for r in rows})
    ns = sorted({r["n"] for r in rows})
    head = "| n \\ m | " + " | ".join(str(m) for m in ms) + " |"
    out = [f"{title}", "", head, "|" + "---|" * (len(ms) + 1)]
    for n in ns:
        cells = []
        for m in ms:
            v = by[(n, m)][key]
            cells.append(f"{v:,.0f}" + (f" ({v / n:,.0f}/sample)" if per_sample else ""))
        out.append(f"| {n:,} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def main() -> int:
    root = Path(__file__).resolve().parent.parent.parent
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bin", type=Path, default=root / "target/perf/release/teachonce-perf")
    ap.add_argument("--jobs", type=int, default=2, help="valgrind runs at once (default %(default)s)")
    ap.add_argument("--json", type=Path, help="write every row here")
    args = ap.parse_args()
    if not args.bin.is_file():
        callgrind.fail(f"{args.bin}: build it first (cd tests/perf && cargo build --release)")
    grid = [(n, m) for n in SAMPLES for m in FRAMES]
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        rows = list(pool.map(lambda nm: one(args.bin, *nm), grid))
    print("x86-64, callgrind Ir (instructions, not cycles); capacity = n samples, m frames, 64 segments")
    print()
    print(table(rows, "learn", "`learn` (instructions per call, and per sample)", per_sample=True))
    print()
    print(table(rows, "adapt", "`adapt` (instructions per call, mean of 2 scenes)"))
    print()
    print(table(rows, "tick", "control tick `setpoint_at` (instructions, mean of 200 ticks)"))
    print()
    print("segments: " + ", ".join(f"m={m}: {next(r['segments'] for r in rows if r['m'] == m)}"
                                  for m in FRAMES))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
