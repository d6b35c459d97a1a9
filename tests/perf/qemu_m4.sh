#!/usr/bin/env bash
# The Cortex-M4F part of BENCHMARKS.md "Performance budget", as one command for CI:
# builds the firmware of tests/qemu-m4 (and its no-core and stack-probe variants)
# for thumbv7em-none-eabihf and the x86-64 checker of tests/perf, runs the firmware
# under qemu-system-arm -machine mps2-an386 with an instruction log, prints the
# instruction counts, flash/RAM/stack figures, and fails if the Cortex-M4F results
# differ from the x86-64 ones beyond 1e-5 m / 1e-5 rad. Then prints the x86-64
# callgrind counts of the same workload (skipped with a notice without valgrind).
#
# Installs nothing. Needs: qemu-system-arm (Debian package qemu-system-arm), the
# rustup target thumbv7em-none-eabihf, python3 >= 3.11; valgrind for the x86 counts.
# Outputs: target/qemu-m4/out/{qemu-m4.json,callgrind.json,host.txt,*.elf}.
# Set PERF_TARGET_DIR to build elsewhere than target/; OPT_LEVEL=s (or z, 2, ...) to
# measure the firmware built with that opt-level instead of the profile's 3 (its
# own target directory, target/qemu-m4-opt-LEVEL).
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$root"
started=$(date +%s)

missing=0
if ! command -v qemu-system-arm >/dev/null 2>&1; then
    echo "qemu_m4.sh: qemu-system-arm not found: install it (Debian/Ubuntu: apt-get install -y qemu-system-arm)" >&2
    missing=1
fi
if ! command -v python3 >/dev/null 2>&1 || ! python3 -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
    echo "qemu_m4.sh: python3 >= 3.11 not found" >&2
    missing=1
fi
if [ ! -d "$(rustc --print sysroot)/lib/rustlib/thumbv7em-none-eabihf" ]; then
    echo "qemu_m4.sh: the Rust target thumbv7em-none-eabihf is not installed: rustup target add thumbv7em-none-eabihf" >&2
    missing=1
fi
[ "$missing" = 0 ] || exit 3

targets="${PERF_TARGET_DIR:-$root/target}"
fw_dir="$targets/qemu-m4"
opt=()
if [ -n "${OPT_LEVEL:-}" ]; then
    fw_dir="$targets/qemu-m4-opt-$OPT_LEVEL"
    opt=(--config "profile.release.opt-level=$( [[ $OPT_LEVEL =~ ^[0-9]$ ]] && echo "$OPT_LEVEL" || echo "\"$OPT_LEVEL\"" )")
fi
perf_dir="$targets/perf"
out="$fw_dir/out"
mkdir -p "$out"
elf="$fw_dir/thumbv7em-none-eabihf/release/teachonce-qemu-m4"

# The x86-64 checker builds in the background while the firmware builds.
(cd tests/perf && cargo build --release --quiet --target-dir "$perf_dir") >"$out/host-build.log" 2>&1 &
host_build=$!

echo "=== building tests/qemu-m4 for thumbv7em-none-eabihf (firmware, no-core and stack-probe variants${OPT_LEVEL:+, opt-level $OPT_LEVEL})"
for variant in no-core stack-probe-empty stack-probe-learn stack-probe-adapt stack-probe-tick stack-probe-scaled; do
    (cd tests/qemu-m4 && cargo build --release --quiet --target-dir "$fw_dir" ${opt[@]+"${opt[@]}"} --features "$variant")
    cp "$elf" "$out/$variant.elf"
done
(cd tests/qemu-m4 && cargo build --release --quiet --target-dir "$fw_dir" ${opt[@]+"${opt[@]}"})
cp "$elf" "$out/firmware.elf"

if ! wait "$host_build"; then
    cat "$out/host-build.log" >&2
    echo "qemu_m4.sh: building tests/perf (x86-64 checker) failed" >&2
    exit 1
fi
cat "$out/host-build.log"
"$perf_dir/release/teachonce-perf" check >"$out/host.txt"

echo "=== Cortex-M4F under QEMU (tests/perf/qemu_count.py)"
python3 tests/perf/qemu_count.py --elf "$out/firmware.elf" --host "$out/host.txt" \
    --nocore-elf "$out/no-core.elf" \
    --stack-elf empty="$out/stack-probe-empty.elf" --stack-elf learn="$out/stack-probe-learn.elf" \
    --stack-elf adapt="$out/stack-probe-adapt.elf" --stack-elf tick="$out/stack-probe-tick.elf" \
    --stack-elf scaled="$out/stack-probe-scaled.elf" \
    --json "$out/qemu-m4.json"

echo "=== x86-64 under callgrind (tests/perf/callgrind.py)"
if command -v valgrind >/dev/null 2>&1; then
    python3 tests/perf/callgrind.py --bin "$perf_dir/release/teachonce-perf" --json "$out/callgrind.json"
else
    echo "valgrind not found: x86-64 counts skipped (Debian/Ubuntu: apt-get install -y valgrind)"
fi
echo "qemu_m4.sh: passed in $(( $(date +%s) - started )) s"
