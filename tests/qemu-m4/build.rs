//! Puts memory.x on the linker's search path (cortex-m-rt's link.x includes it) and
//! sets `cfg(stack_probe)` when any `stack-probe-*` feature is on.
use std::{env, fs, path::PathBuf};

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    fs::copy("memory.x", out.join("memory.x")).expect("memory.x is next to Cargo.toml");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo::rustc-check-cfg=cfg(stack_probe)");
    if env::vars().any(|(k, _)| k.starts_with("CARGO_FEATURE_STACK_PROBE_")) {
        println!("cargo:rustc-cfg=stack_probe");
    }
}
