//! No C runtime start files: the binary brings its own `_start`. libc stays on the
//! link line only for `memcpy`/`memset`, which the compiler may emit. On a
//! bare-metal target (`target_os = "none"`: thumbv6m, thumbv7em, riscv32imac, as
//! `tests/perf/targets.sh` builds it) there is no C library: rust-lld links the
//! image alone and compiler-builtins brings `memcpy`/`memset`.
fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    if std::env::var("CARGO_CFG_TARGET_OS").as_deref() != Ok("none") {
        println!("cargo:rustc-link-arg-bins=-nostartfiles");
        println!("cargo:rustc-link-arg-bins=-lc");
    }
}
