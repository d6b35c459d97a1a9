//! The files teachonce reads and writes: demonstration CSV, scene JSON, the
//! timeline JSON, the program file, and the adapted trajectory CSV.

pub mod adapted_csv;
pub mod demo_csv;
pub mod program_file;
pub mod scene;
pub mod timeline;
