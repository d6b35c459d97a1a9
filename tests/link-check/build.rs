//! No C runtime start files: the binary brings its own `_start`. libc stays on the
//! link line only for `memcpy`/`memset`, which the compiler may emit.
fn main() {
    println!("cargo:rustc-link-arg-bins=-nostartfiles");
    println!("cargo:rustc-link-arg-bins=-lc");
}
