#!/usr/bin/env bash
# The core beyond the Cortex-M4F (BENCHMARKS.md, "Other targets"), as one command for
# CI: builds tests/link-check (learn, adapt and one setpoint of the core, linked
# without std or alloc) for thumbv7em-none-eabihf (Cortex-M4F), thumbv6m-none-eabi
# (Cortex-M0/M0+, no FPU: soft float) and riscv32imac-unknown-none-elf, and prints
# each image's flash (allocated sections with contents) and static RAM (writable
# allocated sections). With M0=1 it also builds the firmware of tests/qemu-m4 for
# thumbv6m-none-eabi and counts its instructions under QEMU with qemu_count.py,
# checking its results against x86-64 like qemu_m4.sh (run that first: it builds the
# x86-64 checker's output, target/qemu-m4/out/host.txt). QEMU's Cortex-M0 machine
# (-machine microbit) has 16 KiB of RAM and the workload needs 162 KiB, so the
# ARMv6-M image runs on mps2-an386 (an ARMv7-M core executes the ARMv6-M instruction
# set unchanged: the same instructions, so the same counts; cycles would differ).
#
# Installs nothing. Needs: the rustup targets above, python3 >= 3.11; qemu-system-arm
# for M0=1. Outputs: target/link-check/<target>/release/teachonce-link-check,
# target/qemu-m4/out-m0/{firmware.elf,qemu-m0.json} (M0=1).
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$root"
targets=(thumbv7em-none-eabihf thumbv6m-none-eabi riscv32imac-unknown-none-elf)
for t in "${targets[@]}"; do
    if [ ! -d "$(rustc --print sysroot)/lib/rustlib/$t" ]; then
        echo "targets.sh: the Rust target $t is not installed: rustup target add $t" >&2
        exit 3
    fi
done

echo "=== tests/link-check per target (flash = allocated sections with contents, RAM = writable allocated sections)"
for t in "${targets[@]}"; do
    (cd tests/link-check && cargo build --release --quiet --target "$t" --target-dir ../../target/link-check)
    python3 - "$t" "target/link-check/$t/release/teachonce-link-check" <<'PY'
import sys
from pathlib import Path
sys.path.insert(0, "tests/perf")
import qemu_count

SHF_WRITE, SHF_ALLOC, SHT_NOBITS = 0x1, 0x2, 8
target, path = sys.argv[1], Path(sys.argv[2])
elf = qemu_count.Elf(path)
alloc = [s for s in elf.sections if s.flags & SHF_ALLOC]
flash = sum(s.size for s in alloc if s.type != SHT_NOBITS)
ram = sum(s.size for s in alloc if s.flags & SHF_WRITE)
parts = ", ".join(f"{s.name} {s.size:,}" for s in alloc)
print(f"  {target:<30} flash {flash:>7,} B, static RAM {ram:>5,} B ({parts})")
PY
done

if [ "${M0:-0}" = 1 ]; then
    echo "=== tests/qemu-m4 for thumbv6m-none-eabi (Cortex-M0 instruction set, soft float) under QEMU"
    host="target/qemu-m4/out/host.txt"
    if [ ! -s "$host" ]; then
        echo "targets.sh: $host missing: run tests/perf/qemu_m4.sh first" >&2
        exit 3
    fi
    out=target/qemu-m4/out-m0
    mkdir -p "$out"
    (cd tests/qemu-m4 && cargo build --release --quiet --target thumbv6m-none-eabi)
    cp target/qemu-m4/thumbv6m-none-eabi/release/teachonce-qemu-m4 "$out/firmware.elf"
    python3 tests/perf/qemu_count.py --elf "$out/firmware.elf" --host "$host" --timeout 1800 \
        --json "$out/qemu-m0.json"
fi
