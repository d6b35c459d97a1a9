#!/usr/bin/env python3
"""Instruction counts of teachonce-core on the Cortex-M4F, under QEMU.

Runs the firmware of tests/qemu-m4 under
``qemu-system-arm -cpu cortex-m4 -machine mps2-an386`` with one instruction per
translation block and an execution log (``-d exec,nochain``), so that the log has
one line per executed instruction. The firmware brackets every measured region
with ``#[inline(never)]`` marker functions (``marker_begin_tick``,
``marker_end_tick``, ...); their addresses come from the ELF's symbol table, and
the lines between a begin marker's entry and the end marker's entry are the
region's instructions, less the brackets' own cost (the ``empty`` region).
Exact and repeatable: the same ELF gives the same counts on every run.

It then checks the firmware's results against the same workload computed on the
host (``teachonce-perf check``, x86-64): learned segments and adaptation reports
exactly, every tick's setpoint within the tolerances; exits 1 on any mismatch.

Optional: ``--stack-elf`` (a build with ``--features stack-probe``) measures the
stack's high-water mark from QEMU's memory; ``--nocore-elf`` (``--features
no-core``) gives the flash share of the core; ``--profile`` breaks each region
down by function.

Python 3.11 standard library only; QEMU is the only outside program.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path

QEMU_MACHINE = ["-cpu", "cortex-m4", "-machine", "mps2-an386", "-nographic",
                "-semihosting-config", "enable=on,target=native"]
SHT_SYMTAB = 2
STT_FUNC = 2
STACK_PAINT = 0xCCCCCCCC


def fail(message: str, code: int = 1) -> None:
    print(f"qemu_count: error: {message}", file=sys.stderr)
    sys.exit(code)


# --- ELF (32-bit little-endian, as built for thumbv7em-none-eabihf) -------------

@dataclass
class Section:
    index: int
    name: str
    type: int
    flags: int
    addr: int
    offset: int
    size: int
    header_offset: int


@dataclass
class Symbol:
    name: str
    value: int
    size: int
    kind: int


class Elf:
    def __init__(self, path: Path):
        self.path = path
        self.data = path.read_bytes()
        d = self.data
        if d[:4] != b"\x7fELF" or d[4] != 1 or d[5] != 1:
            fail(f"{path}: not a 32-bit little-endian ELF")
        shoff = struct.unpack_from("<I", d, 0x20)[0]
        shentsize, shnum, shstrndx = struct.unpack_from("<HHH", d, 0x2E)
        raw = []
        for i in range(shnum):
            off = shoff + i * shentsize
            name, typ, flags, addr, offset, size = struct.unpack_from("<IIIIII", d, off)
            raw.append((i, name, typ, flags, addr, offset, size, off))
        strtab = raw[shstrndx]
        def cstr(base: int, at: int) -> str:
            end = d.index(b"\0", base + at)
            return d[base + at:end].decode("utf-8", "replace")
        self.sections = [Section(i, cstr(strtab[5], n), t, f, a, o, s, h)
                         for (i, n, t, f, a, o, s, h) in raw]
        self.symbols: list[Symbol] = []
        for sec in self.sections:
            if sec.type != SHT_SYMTAB:
                continue
            link = struct.unpack_from("<I", d, sec.header_offset + 24)[0]
            names = self.sections[link]
            for k in range(sec.size // 16):
                n, value, size, info, _other, _shndx = struct.unpack_from(
                    "<IIIBBH", d, sec.offset + 16 * k)
                self.symbols.append(Symbol(cstr(names.offset, n), value, size, info & 0xF))

    def section(self, name: str) -> Section | None:
        return next((s for s in self.sections if s.name == name), None)

    def symbol(self, name: str) -> Symbol | None:
        return next((s for s in self.symbols if s.name == name), None)

    def without_symbols(self, out: Path) -> Path:
        """A copy whose symbol table QEMU does not see: its log lines then carry no
        symbol names (less than half the bytes, and no lookup per instruction)."""
        d = bytearray(self.data)
        for sec in self.sections:
            if sec.type == SHT_SYMTAB:
                struct.pack_into("<I", d, sec.header_offset + 4, 0)
        out.write_bytes(bytes(d))
        return out


MARKER = re.compile(r"marker_(begin|end)_([a-z]+)")


def markers(elf: Elf) -> dict[int, tuple[str, str]]:
    found: dict[int, tuple[str, str]] = {}
    for s in elf.symbols:
        m = MARKER.search(s.name)
        if m and s.kind == STT_FUNC:
            found[s.value & ~1] = (m.group(1), m.group(2))
    regions = {r for (_, r) in found.values()}
    for r in regions:
        kinds = {k for (k, rr) in found.values() if rr == r}
        if kinds != {"begin", "end"}:
            fail(f"marker pair for region {r!r} incomplete in {elf.path}")
    if "empty" not in regions:
        fail(f"no marker_begin_empty/marker_end_empty in {elf.path}")
    return found


# --- QEMU -------------------------------------------------------------------------

def qemu_binary(name: str) -> str:
    path = shutil.which(name)
    if not path:
        fail(f"{name} not found: install QEMU's Arm system emulator "
             "(Debian/Ubuntu: apt-get install -y qemu-system-arm)", 3)
    return path


def one_insn_per_tb(qemu: str) -> list[str]:
    """QEMU before 8.1 spells it -singlestep; 8.1 and later -accel tcg,one-insn-per-tb=on."""
    out = subprocess.run([qemu, "--version"], capture_output=True, text=True).stdout
    m = re.search(r"version (\d+)\.(\d+)", out)
    if m and (int(m.group(1)), int(m.group(2))) >= (8, 1):
        return ["-accel", "tcg,one-insn-per-tb=on"]
    return ["-singlestep"]


def run_logged(qemu: str, elf: Elf, workdir: Path, timeout: int) -> tuple[str, Path, float]:
    kernel = elf.without_symbols(workdir / "firmware-nosyms.elf")
    log = workdir / "exec.log"
    cmd = [qemu, *QEMU_MACHINE, *one_insn_per_tb(qemu), "-d", "exec,nochain",
           "-D", str(log), "-kernel", str(kernel)]
    started = time.monotonic()
    try:
        proc = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                              timeout=timeout)
    except subprocess.TimeoutExpired:
        fail(f"QEMU did not finish within {timeout} s: {' '.join(cmd)}")
    seconds = time.monotonic() - started
    if proc.returncode != 0 or "END ok" not in proc.stdout:
        sys.stderr.write(proc.stdout[-3000:] + proc.stderr[-3000:])
        fail(f"the firmware failed (QEMU exit status {proc.returncode}): {' '.join(cmd)}")
    return proc.stdout, log, seconds


# --- counting ----------------------------------------------------------------------

@dataclass
class Interval:
    region: str
    start: int  # byte offset of the begin marker's log line
    end: int    # byte offset of the end marker's log line
    count: int  # instructions strictly between the two marker entries


def intervals(log: bytes, marks: dict[int, tuple[str, str]]) -> list[Interval]:
    # One log line per executed instruction:
    #   "Trace 0: 0x7f... [cs_base/pc/flags/cflags] "
    alternatives = b"|".join(b"%08x" % pc for pc in marks)
    pattern = re.compile(rb"\[[0-9a-f]{8}/(" + alternatives + rb")/")
    out: list[Interval] = []
    open_at: tuple[str, int] | None = None
    for m in pattern.finditer(log):
        kind, region = marks[int(m.group(1), 16)]
        line_start = log.rfind(b"\n", 0, m.start()) + 1
        if kind == "begin":
            if open_at is not None:
                fail(f"marker_begin_{region} inside region {open_at[0]}")
            open_at = (region, line_start)
        else:
            if open_at is None or open_at[0] != region:
                fail(f"marker_end_{region} without its begin")
            line_end = log.index(b"\n", open_at[1]) + 1
            count = log.count(b"Trace ", line_end, line_start)
            out.append(Interval(region, open_at[1], line_start, count))
            open_at = None
    if open_at is not None:
        fail(f"region {open_at[0]} never ended")
    return out


def stats(values: list[int]) -> dict:
    return {"calls": len(values), "mean": sum(values) / len(values), "min": min(values),
            "max": max(values), "total": sum(values)}


class Symbolizer:
    def __init__(self, elf: Elf):
        funcs = sorted(((s.value & ~1, s.size, s.name) for s in elf.symbols
                        if s.kind == STT_FUNC and s.size > 0))
        self.starts = [f[0] for f in funcs]
        self.funcs = funcs

    def name(self, pc: int) -> str:
        import bisect
        i = bisect.bisect_right(self.starts, pc) - 1
        if i >= 0:
            start, size, name = self.funcs[i]
            if pc < start + size:
                return name
        return f"?{pc:#x}"


def demangle(name: str) -> str:
    """Readable enough for a table: the path of a legacy Rust symbol, else the name."""
    if name.startswith("_ZN"):
        parts, i = [], 3
        while i < len(name) and name[i].isdigit():
            j = i
            while name[j].isdigit():
                j += 1
            n = int(name[i:j])
            parts.append(name[j:j + n])
            i = j + n
        if parts and re.fullmatch(r"h[0-9a-f]{16}", parts[-1]):
            parts.pop()
        text = "::".join(parts)
        for a, b in (("$LT$", "<"), ("$GT$", ">"), ("$u20$", " "), ("$RF$", "&"),
                     ("$C$", ","), ("..", "::"), ("$u7b$", "{"), ("$u7d$", "}")):
            text = text.replace(a, b)
        return text
    if name.startswith("_R"):
        # v0 mangling: the last identifier is "<length>[_]<bytes>" at the very end.
        for i in range(len(name) - 1, 1, -1):
            j = i
            while j > 2 and name[j - 1].isdigit():
                j -= 1
            if j == i or not name[j:i].isdigit():
                continue
            n = int(name[j:i])
            rest = name[i + 1:] if name[i:i + 1] == "_" else name[i:]
            if n > 0 and len(rest) == n:
                prefix = ""
                for c in ("compiler_builtins", "core"):
                    if c in name:
                        prefix = c + "::"
                        break
                return prefix + rest
        return name
    return name


def profile(log: bytes, spans: list[Interval], sym: Symbolizer, top: int) -> dict:
    pc_at = re.compile(rb"\[[0-9a-f]{8}/([0-9a-f]{8})/")
    by_region: dict[str, Counter] = defaultdict(Counter)
    calls: Counter = Counter()
    for iv in spans:
        calls[iv.region] += 1
        first = log.index(b"\n", iv.start) + 1
        counter = by_region[iv.region]
        for m in pc_at.finditer(log, first, iv.end):
            counter[int(m.group(1), 16)] += 1
    report = {}
    for region, pcs in by_region.items():
        per_func: Counter = Counter()
        for pc, n in pcs.items():
            per_func[demangle(sym.name(pc))] += n
        per_class: Counter = Counter()
        for f, n in per_func.items():
            per_class[classify(f)] += n
        report[region] = {
            "functions": [(f, n / calls[region]) for f, n in per_func.most_common(top)],
            "classes": [(c, n / calls[region]) for c, n in per_class.most_common()],
        }
    return report


def classify(function: str) -> str:
    if re.search(r"__(mul|add|sub|div)df3|__aeabi_(d|f2d|d2f)|__(extendsf|truncdf)", function):
        return "software double precision (compiler-builtins)"
    if "sqrtf" in function:
        return "libm::sqrtf (software square root)"
    if re.search(r"libm::.*(sinf|cosf|atan|expf|rem_pio2|k_sin|k_cos)", function):
        return "libm sin/cos/atan2 (their f32 parts)"
    if re.search(r"memcpy|memset|memclr|memmove|memcmp", function):
        return "memcpy/memcmp"
    return "everything else"


# --- comparison with the host ------------------------------------------------------

def f32(hexbits: str) -> float:
    return struct.unpack("<f", int(hexbits, 16).to_bytes(4, "little"))[0]


def quat_angle(a: list[float], b: list[float]) -> float:
    if sum(x * y for x, y in zip(a, b)) < 0:
        b = [-x for x in b]
    diff = math.sqrt(sum((x - y) ** 2 for x, y in zip(a, b)))
    summ = math.sqrt(sum((x + y) ** 2 for x, y in zip(a, b)))
    return 2.0 * math.atan2(diff, summ)


# Lines whose values depend on the pointer width (usize, references): not compared.
TARGET_DEPENDENT = ("BEGIN", "END", "SIZES", "PROGRAM", "WIRE")


def compare(device: list[str], host: list[str], tol_pos: float, tol_rot: float) -> dict:
    dev = [l for l in device if l.split(" ", 1)[0] not in TARGET_DEPENDENT]
    hst = [l for l in host if l.split(" ", 1)[0] not in TARGET_DEPENDENT]
    problems: list[str] = []
    worst = {"position_m": 0.0, "orientation_rad": 0.0, "gripper_m": 0.0}
    ticks = exact = 0
    if len(dev) != len(hst):
        problems.append(f"{len(dev)} comparable lines from the device, {len(hst)} from the host")
    for d, h in zip(dev, hst):
        df, hf = d.split(), h.split()
        if df[0] != hf[0]:
            problems.append(f"line kinds differ: {d!r} / {h!r}")
            continue
        if df[0] == "CHECKSUM":
            continue
        if df[0] != "TICK":
            if d != h:
                problems.append(f"device {d!r} != host {h!r}")
            continue
        ticks += 1
        exact += d == h
        if df[1:3] != hf[1:3] or df[-1] != hf[-1] or df[3] != hf[3]:
            problems.append(f"tick/time/segment differ: {d!r} / {h!r}")
            continue
        pd, ph = [f32(v) for v in df[4:7]], [f32(v) for v in hf[4:7]]
        qd, qh = [f32(v) for v in df[7:11]], [f32(v) for v in hf[7:11]]
        dpos = math.dist(pd, ph)
        drot = quat_angle(qd, qh)
        dgrip = abs(f32(df[11]) - f32(hf[11]))
        worst["position_m"] = max(worst["position_m"], dpos)
        worst["orientation_rad"] = max(worst["orientation_rad"], drot)
        worst["gripper_m"] = max(worst["gripper_m"], dgrip)
        if dpos > tol_pos or drot > tol_rot or dgrip > tol_pos:
            problems.append(f"scene {df[1]} tick {df[2]}: position off by {dpos:.3g} m, "
                            f"orientation by {drot:.3g} rad, gripper by {dgrip:.3g} m")
    checksum = lambda ls: next((l.split()[1] for l in ls if l.startswith("CHECKSUM")), None)
    return {"ticks_compared": ticks, "ticks_bit_identical": exact,
            "device_checksum": checksum(dev), "host_checksum": checksum(hst),
            "worst": worst, "tolerance": {"position_m": tol_pos, "orientation_rad": tol_rot},
            "problems": problems}


# --- sizes -------------------------------------------------------------------------

def section_sizes(elf: Elf) -> dict[str, int]:
    names = (".vector_table", ".text", ".rodata", ".data", ".bss", ".uninit")
    return {n: (elf.section(n).size if elf.section(n) else 0) for n in names}


CRATES = [("teachonce_core", "teachonce-core"), ("measured_", "teachonce-core (inlined into the measured_* wrappers)"),
          ("nalgebra", "nalgebra"), ("libm", "libm"), ("compiler_builtins", "compiler-builtins"),
          ("__aeabi", "compiler-builtins"), ("heapless", "heapless"),
          ("teachonce_perf_scenario", "workload (scenario)"), ("teachonce_qemu_m4", "firmware"),
          ("cortex_m", "cortex-m(-rt, -semihosting)"), ("core", "Rust core (fmt, ...)")]


def text_by_crate(elf: Elf) -> dict[str, int]:
    text = elf.section(".text")
    lo, hi = text.addr, text.addr + text.size
    sizes: Counter = Counter()
    for s in elf.symbols:
        if s.kind != STT_FUNC or not lo <= (s.value & ~1) < hi:
            continue
        owner = next((label for key, label in CRATES if key in s.name), "other (memcpy, startup, ...)")
        sizes[owner] += s.size
    return dict(sizes.most_common())


def firmware_sizes(lines: list[str]) -> dict[str, dict[str, int]]:
    out = {}
    for line in lines:
        head, *fields = line.split()
        if head in ("SIZES", "CONSTS", "PROGRAM"):
            out[head.lower()] = {k: int(v) for k, v in (f.split("=") for f in fields)}
    return out


# --- stack probe --------------------------------------------------------------------

PAINT_BYTES = 16384  # probe::PAINT_WORDS * 4 in tests/qemu-m4/src/main.rs


def stack_probe(qemu: str, elf: Elf, workdir: Path, timeout: int) -> int:
    """Runs a stack-probe build (tests/qemu-m4 `--features stack-probe-REGION`): it
    records its stack pointer in STACK_BASE, paints 16 KiB below it, runs the region
    and parks in `park`. Dumps that memory through QMP and returns how many bytes
    below STACK_BASE the region wrote (its peak stack, the call's frames included)."""
    base_sym = next((s for s in elf.symbols if "STACK_BASE" in s.name), None)
    park = next((s for s in elf.symbols if re.search(r"probe4park", s.name) and s.kind == STT_FUNC), None)
    if not base_sym or not park:
        fail(f"{elf.path}: not a stack-probe build (no STACK_BASE / probe::park)")
    park_lo, park_hi = park.value & ~1, (park.value & ~1) + max(park.size, 2)
    sock_path = workdir / f"qmp-{os.getpid()}.sock"
    cmd = [qemu, *QEMU_MACHINE, "-qmp", f"unix:{sock_path},server=on,wait=off",
           "-kernel", str(elf.path)]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + timeout
        while not sock_path.exists():
            if time.monotonic() > deadline or proc.poll() is not None:
                fail(f"QEMU did not open its QMP socket: {' '.join(cmd)}")
            time.sleep(0.02)
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(timeout)
            s.connect(str(sock_path))
            replies = s.makefile("r")
            def qmp(command: dict | None) -> dict:
                if command is not None:
                    s.sendall((json.dumps(command) + "\n").encode())
                while True:
                    reply = json.loads(replies.readline())
                    if "event" not in reply:
                        if "error" in reply:
                            fail(f"QMP {command}: {reply['error']}")
                        return reply
            def hmp(line: str) -> str:
                return qmp({"execute": "human-monitor-command",
                            "arguments": {"command-line": line}})["return"]
            def dump(addr: int, size: int) -> bytes:
                path = workdir / f"mem-{addr:08x}.bin"
                qmp({"execute": "pmemsave", "arguments": {"val": addr, "size": size,
                                                           "filename": str(path)}})
                return path.read_bytes()
            qmp(None)  # the greeting
            qmp({"execute": "qmp_capabilities"})
            while True:
                m = re.search(r"R15=([0-9a-fA-F]{8})", hmp("info registers"))
                if m and park_lo <= int(m.group(1), 16) < park_hi:
                    break
                if time.monotonic() > deadline or proc.poll() is not None:
                    fail(f"the stack probe never parked: {' '.join(cmd)}")
                time.sleep(0.05)
            qmp({"execute": "stop"})
            base = struct.unpack("<I", dump(base_sym.value, 4))[0]
            span = PAINT_BYTES + 1024
            data = dump(base - span, span)
            qmp({"execute": "quit"})
        proc.wait(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    words = struct.unpack(f"<{len(data) // 4}I", data)
    bottom = next((i for i, w in enumerate(words) if w == STACK_PAINT), None)
    if bottom is None or any(w != STACK_PAINT for w in words[bottom:bottom + 16]):
        fail(f"{elf.path}: the region used more than the {PAINT_BYTES} painted bytes")
    lowest = next(i for i in range(bottom, len(words)) if words[i] != STACK_PAINT)
    return base - (base - span + 4 * lowest)


# --- main ---------------------------------------------------------------------------

def main() -> int:
    here = Path(__file__).resolve().parent
    root = here.parent.parent
    default_elf = root / "target/qemu-m4/thumbv7em-none-eabihf/release/teachonce-qemu-m4"
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--elf", type=Path, default=default_elf, help="firmware ELF (default: %(default)s)")
    ap.add_argument("--host", type=Path, help="output of `teachonce-perf check` (x86-64) to compare with")
    ap.add_argument("--stack-elf", action="append", default=[], metavar="REGION=ELF",
                    help="a --features stack-probe-REGION build: measure that region's peak stack (repeatable)")
    ap.add_argument("--nocore-elf", type=Path, help="the --features no-core build: flash share of the core")
    ap.add_argument("--qemu", default="qemu-system-arm")
    ap.add_argument("--log-dir", type=Path, help="where the execution log goes (default: a temporary directory, removed)")
    ap.add_argument("--profile", type=int, default=0, metavar="N", help="also list the N costliest functions per region")
    ap.add_argument("--tol-pos", type=float, default=1e-5, help="metres (default %(default)s)")
    ap.add_argument("--tol-rot", type=float, default=1e-5, help="radians (default %(default)s)")
    ap.add_argument("--timeout", type=int, default=600, help="seconds per QEMU run")
    ap.add_argument("--json", type=Path, help="write every figure here")
    args = ap.parse_args()

    qemu = qemu_binary(args.qemu)
    if not args.elf.is_file():
        fail(f"{args.elf}: no firmware ELF (build it: cd tests/qemu-m4 && cargo build --release)")
    elf = Elf(args.elf)
    marks = markers(elf)

    tmp = None
    if args.log_dir:
        args.log_dir.mkdir(parents=True, exist_ok=True)
        workdir = args.log_dir
    else:
        tmp = tempfile.TemporaryDirectory(prefix="qemu-count-")
        workdir = Path(tmp.name)
    report: dict = {"elf": str(args.elf), "qemu": subprocess.run([qemu, "--version"], capture_output=True,
                                                               text=True).stdout.splitlines()[0]}
    try:
        stdout, log_path, qemu_seconds = run_logged(qemu, elf, workdir, args.timeout)
        lines = [l for l in stdout.splitlines() if l.strip()]
        t0 = time.monotonic()
        log = log_path.read_bytes()
        spans = intervals(log, marks)
        total_lines = log.count(b"Trace ")
        by_region: dict[str, list[int]] = defaultdict(list)
        for iv in spans:
            by_region[iv.region].append(iv.count)
        empty = by_region.pop("empty")
        bracket = empty[0]
        counts = {r: stats([c - bracket for c in v]) for r, v in by_region.items()}
        report.update({"logged_instructions": total_lines, "log_bytes": len(log),
                       "qemu_seconds": round(qemu_seconds, 1),
                       "bracket_instructions": bracket, "regions": counts})
        if args.profile:
            report["profile"] = profile(log, spans, Symbolizer(elf), args.profile)
        del log
        report["count_seconds"] = round(time.monotonic() - t0, 1)
    finally:
        if tmp:
            tmp.cleanup()

    samples = 2000
    learn_line = next((l for l in lines if l.startswith("LEARN ")), "")
    m = re.search(r"samples=(\d+)", learn_line)
    if m:
        samples = int(m.group(1))
    report["samples"] = samples
    # The host checker's line (tests/perf: the firmware does not carry the encoder).
    host_lines_all = args.host.read_text().splitlines() if args.host else []
    wire_line = next((l for l in host_lines_all if l.startswith("WIRE ")), "")
    m = re.search(r"bytes=(\d+) samples=(\d+)", wire_line)
    if m:
        report["wire_bytes"] = int(m.group(1))
        report["wire_bytes_per_sample"] = round(int(m.group(1)) / int(m.group(2)), 3)
    fs = report["firmware_sizes"] = firmware_sizes(lines)
    if "program" in fs and "consts" in fs:
        p, k = fs["program"], fs["consts"]
        report["ram_fixed_overhead"] = {
            "program": p["size_of_program"] - p["N"] * k["BYTES_PER_SAMPLE"]
            - p["M"] * k["BYTES_PER_FRAME"] - p["S"] * k["BYTES_PER_SEGMENT"],
            "adapted": p["size_of_adapted"] - p["M"] * k["BYTES_PER_FRAME_MAP"]
            - p["S"] * k["BYTES_PER_SEGMENT_MAP"],
        }
    report["sections"] = section_sizes(elf)
    report["text_by_crate"] = text_by_crate(elf)
    if args.nocore_elf:
        nocore = Elf(args.nocore_elf)
        report["sections_no_core"] = section_sizes(nocore)
    if args.stack_elf:
        report["stack_bytes"] = {}
        with tempfile.TemporaryDirectory(prefix="qemu-stack-") as probe_dir:
            for spec in args.stack_elf:
                region, _, path = spec.partition("=")
                report["stack_bytes"][region] = stack_probe(qemu, Elf(Path(path)), Path(probe_dir),
                                                            min(args.timeout, 120))

    ok = True
    if args.host:
        host_lines = [l for l in args.host.read_text().splitlines() if l.strip()]
        report["comparison"] = compare(lines, host_lines, args.tol_pos, args.tol_rot)
        ok = not report["comparison"]["problems"]

    print_report(report)
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    if not ok:
        for p in report["comparison"]["problems"][:20]:
            print(f"MISMATCH: {p}", file=sys.stderr)
        print("qemu_count: the Cortex-M4F results differ from the host's", file=sys.stderr)
        return 1
    return 0


def print_report(r: dict) -> None:
    c = r["regions"]
    n = r["samples"]
    print(f"Cortex-M4F (QEMU {r['qemu'].split('version ')[-1]}, mps2-an386), instructions executed "
          f"(not cycles); brackets ({r['bracket_instructions']}) subtracted")
    print(f"  log: {r['logged_instructions']:,} instructions in {r['qemu_seconds']} s, counted in {r['count_seconds']} s")
    def row(label: str, key: str, per: str = "") -> None:
        if key in c:
            s = c[key]
            extra = f"   ({s['mean'] / n:,.0f} per sample)" if per else ""
            print(f"  {label:<34} {s['mean']:>12,.0f}{extra}")
    row("learn (2,000 samples, 8 frames)", "learn", per="sample")
    row("adapt (first scene)", "adapt")
    row("adapt (re-adaptation, 2nd scene)", "readapt")
    if "tick" in c:
        t = c["tick"]
        print(f"  {'control tick (setpoint_at)':<34} {t['mean']:>12,.0f} mean, {t['min']:,} min, "
              f"{t['max']:,} max over {t['calls']} ticks")
    if "scaled" in c:
        t = c["scaled"]
        print(f"  {'time-scaled tick (Panda limits)':<34} {t['mean']:>12,.0f} mean, {t['min']:,} min, "
              f"{t['max']:,} max over {t['calls']} ticks")
    row("receive a 560-byte serial frame", "frame")
    row("  the same, 6 wrong bytes a block", "fec")
    row("generate the demonstration (not core)", "generate")
    s = r["sections"]
    flash = s[".vector_table"] + s[".text"] + s[".rodata"] + s[".data"]
    print(f"  flash: .text {s['.text']:,} + .rodata {s['.rodata']:,} + .vector_table "
          f"{s['.vector_table']:,} + .data {s['.data']:,} = {flash:,} bytes")
    if "sections_no_core" in r:
        s0 = r["sections_no_core"]
        print(f"  flash of the same image without the core: .text {s0['.text']:,}, .rodata {s0['.rodata']:,}; "
              f"the core adds .text {s['.text'] - s0['.text']:,} + .rodata {s['.rodata'] - s0['.rodata']:,} bytes")
    print(f"  RAM: .bss {s['.bss']:,} + .data {s['.data']:,} bytes (program + demonstration buffer)")
    if "wire_bytes" in r:
        print(f"  upload (compact encoding): {r['wire_bytes']:,} bytes, "
              f"{r['wire_bytes_per_sample']} per sample")
    if "stack_bytes" in r:
        st = r["stack_bytes"]
        print("  peak stack below the caller (bytes): " + ", ".join(f"{k} {v:,}" for k, v in st.items()))
    fs = r.get("firmware_sizes", {})
    if "ram_fixed_overhead" in r:
        p, k, fixed = fs["program"], fs["consts"], r["ram_fixed_overhead"]
        print(f"  RAM per stored sample {k['BYTES_PER_SAMPLE']}, per frame {k['BYTES_PER_FRAME']}, per segment "
              f"{k['BYTES_PER_SEGMENT']}, fixed {fixed['program']} (program); per frame map "
              f"{k['BYTES_PER_FRAME_MAP']}, per segment map {k['BYTES_PER_SEGMENT_MAP']}, fixed "
              f"{fixed['adapted']} (adaptation)")
        print(f"  size_of Program<{p['N']}, {p['M']}, {p['S']}> = {p['size_of_program']:,} "
              f"(bound {p['bound_program']:,}), Adapted = {p['size_of_adapted']:,} (bound {p['bound_adapted']:,})")
    if "profile" in r:
        for region, prof in r["profile"].items():
            if region in ("empty", "generate"):
                continue
            print(f"  where {region} goes (instructions per call):")
            for f, v in prof["classes"]:
                print(f"    {v:>12,.0f}  {f}")
            print("    costliest functions:")
            for f, v in prof["functions"]:
                print(f"    {v:>12,.0f}  {f[:100]}")
    if "comparison" in r:
        k = r["comparison"]
        w = k["worst"]
        same = "identical" if k["device_checksum"] == k["host_checksum"] else "different"
        print(f"  vs x86-64: {k['ticks_compared']} setpoints compared, {k['ticks_bit_identical']} bit-identical, "
              f"checksums {same}; worst difference {w['position_m']:.2g} m, {w['orientation_rad']:.2g} rad "
              f"(tolerance {k['tolerance']['position_m']:g} m, {k['tolerance']['orientation_rad']:g} rad): "
              f"{'OK' if not k['problems'] else 'MISMATCH'}")


if __name__ == "__main__":
    sys.exit(main())
