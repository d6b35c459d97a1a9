//! Program file container around the postcard-encoded program and its notes.
//!
//! ```text
//! offset  size  field
//!      0     8  magic b"TEACHONC"
//!      8     2  format version, u16 LE (= FORMAT_VERSION = 3; 2 and 1 are still read)
//!     10     2  flags, u16 LE (= 0; none defined yet)
//!     12     4  program length N, u32 LE
//!     16     N  program: version 3 the core's compact encoding
//!               (`Program::encode_compact`, what a device gets); versions 1 and 2
//!               the postcard bytes of the core's `Program`
//!   16+N     4  notes length K, u32 LE                      (versions 2 and 3)
//!   20+N     K  notes (postcard bytes of [`ProgramNotes`])  (versions 2 and 3)
//!   end-4    4  CRC-32/IEEE, u32 LE, over every byte before it
//! ```
//!
//! The magic tells a program from a stray file, the version lets a future
//! layout be refused clearly, the lengths catch truncation and appended
//! bytes, and the CRC catches corruption, so postcard never sees damaged
//! bytes (it would either fail with an obscure message or, worse, decode
//! garbage into a valid-looking program). The notes are the host's record of
//! how the program was made (what conditioning changed, the behavior's resources);
//! a device never needs them. A version 1 file has no notes.
//!
//! The compact encoding keeps the samples on fixed grids (positions 2^-17 m,
//! quaternion components 2^-19, times and gripper 2^-20; `teachonce_core::method::compact`
//! states the bounds). A program read from a version 1 or 2 file is quantised on
//! reading ([`Program::quantise`]), so that it adapts and uploads as a new one does
//! (within those bounds of what it held).
//!
//! The notes grow by appending fields: postcard writes a struct as its fields one
//! after the other, so notes written before a field existed are a prefix of the
//! new layout and read with that field absent ([`ProgramNotes::decode`]).

use std::io;
use std::path::Path;

use serde::Serialize;
use teachonce_core::behavior::{Descriptor, Resources};
use teachonce_core::checksum::crc32;
use teachonce_core::{ConditionReport, Program};

use crate::atomic::write_atomic;
use crate::error::{CliError, CliResult};
use crate::format::demo_csv::{read_bounded, ReadError};

/// First 8 bytes of every program file.
pub const MAGIC: [u8; 8] = *b"TEACHONC";
/// The layout this build writes (the program in the compact encoding).
pub const FORMAT_VERSION: u16 = 3;
/// The postcard program with notes, still read.
pub const FORMAT_VERSION_2: u16 = 2;
/// The first layout (no notes), still read.
pub const FORMAT_VERSION_1: u16 = 1;
/// Magic, version, flags and length.
pub const HEADER_LEN: usize = 16;
/// The trailing CRC.
pub const CRC_LEN: usize = 4;

/// Why bytes are not a valid program container. Display is one line,
/// `what is wrong; fix: what to do` (the file name is added by
/// [`ProgramFileError`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ContainerError {
    /// Shorter than header and checksum.
    #[error("file is {len} bytes, shorter than the {} bytes of header and checksum; fix: the file is truncated, re-run `teachonce learn` or copy the file again", HEADER_LEN + CRC_LEN)]
    TooShort {
        /// Length of the file, bytes.
        len: usize,
    },
    /// The magic bytes are not a teachonce program's.
    #[error("not a teachonce program (bad magic); fix: pass a file written by `teachonce learn`")]
    BadMagic,
    /// A format version this build does not read.
    #[error("program format version {found} is not supported (this teachonce reads version {supported}); fix: use the teachonce release that wrote the file, or re-run `teachonce learn` with this one")]
    UnsupportedVersion {
        /// The file's version.
        found: u16,
        /// The version this build reads.
        supported: u16,
    },
    /// Fewer bytes than the header announces.
    #[error("file is truncated: its lengths announce {expected} bytes but the file has {found}; fix: re-run learn or copy the file again")]
    Truncated {
        /// Length the lengths announce, bytes.
        expected: u64,
        /// Length of the file, bytes.
        found: u64,
    },
    /// The checksum does not match the contents.
    #[error("checksum mismatch (stored {stored:#010x}, computed {computed:#010x}): the file is corrupted; fix: re-run learn or copy the file again")]
    CrcMismatch {
        /// The checksum stored in the file.
        stored: u32,
        /// The checksum of the contents.
        computed: u32,
    },
    /// Bytes after the checksum.
    #[error("{extra} unexpected byte{} after the checksum (the file was appended to or concatenated); fix: re-run learn or copy the file again", if *.extra == 1 { "" } else { "s" })]
    TrailingBytes {
        /// Number of bytes after the checksum.
        extra: u64,
    },
    /// Header flags this build does not know.
    #[error("unknown flags {flags:#06x} (this teachonce knows none); fix: use the teachonce release that wrote the file, or re-run `teachonce learn` with this one")]
    UnsupportedFlags {
        /// The header's flags.
        flags: u16,
    },
}

/// The sections of a program file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sections<'a> {
    /// The file's format version.
    pub version: u16,
    /// The bytes of the program (compact in version 3, else postcard).
    pub program: &'a [u8],
    /// The postcard bytes of its [`ProgramNotes`] (empty in a version 1 file).
    pub notes: &'a [u8],
}

/// How a program was made, kept beside it in the file for `inspect`. Fields are
/// only ever appended (see the module doc).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ProgramNotes {
    /// What conditioning changed in the recording (`None`: learned unconditioned,
    /// or a version 1 file).
    pub condition: Option<ConditionReport>,
    /// The behavior's resources as learned, with the names the user required
    /// (`None`: a file from before behaviors; [`ProgramNotes::resources`] extracts
    /// them from the program then).
    pub behavior: Option<HostResources>,
}

impl ProgramNotes {
    /// Decodes notes of this layout or of an older one (a prefix of it: the fields
    /// it lacks are absent).
    pub fn decode(bytes: &[u8]) -> Result<Self, postcard::Error> {
        let (condition, rest) = postcard::take_from_bytes::<Option<ConditionReport>>(bytes)?;
        let behavior = if rest.is_empty() {
            None
        } else {
            postcard::from_bytes(rest)?
        };
        Ok(ProgramNotes {
            condition,
            behavior,
        })
    }

    /// The behavior's resources: as stored, else extracted from `program` (no name
    /// required).
    pub fn resources(&self, program: &HostProgram) -> Result<HostResources, teachonce_core::Error> {
        match &self.behavior {
            Some(r) => Ok(r.clone()),
            None => Resources::of(program),
        }
    }
}

fn length_field(len: usize) -> [u8; 4] {
    // A section over u32::MAX bytes cannot be described; a saturated length makes
    // `decode` refuse the file, so it is never mistaken for a valid one.
    u32::try_from(len).unwrap_or(u32::MAX).to_le_bytes()
}

/// Wraps a program's bytes and its notes' bytes in the container (version 3).
pub fn encode(program: &[u8], notes: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER_LEN + program.len() + 4 + notes.len() + CRC_LEN);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out.extend_from_slice(&length_field(program.len()));
    out.extend_from_slice(program);
    out.extend_from_slice(&length_field(notes.len()));
    out.extend_from_slice(notes);
    let crc = crc32(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

fn u32_at(bytes: &[u8], at: usize) -> Option<u32> {
    let field = bytes.get(at..at.checked_add(4)?)?;
    Some(u32::from_le_bytes(field.try_into().ok()?))
}

/// Checks the container and returns its sections.
///
/// Checks run in an order that gives the most useful message: magic (is it
/// ours at all), version (a newer file says so instead of "corrupt"),
/// lengths, CRC, and flags last so a flipped flag bit reads as corruption.
pub fn decode(bytes: &[u8]) -> Result<Sections<'_>, ContainerError> {
    let prefix = bytes.get(..MAGIC.len()).unwrap_or(bytes);
    if prefix != &MAGIC[..prefix.len()] {
        return Err(ContainerError::BadMagic);
    }
    let (Some(header), Some(_)) = (bytes.get(..HEADER_LEN), bytes.get(..HEADER_LEN + CRC_LEN))
    else {
        return Err(ContainerError::TooShort { len: bytes.len() });
    };
    let u16_at = |i: usize| u16::from_le_bytes([header[i], header[i + 1]]);
    let version = u16_at(8);
    let flags = u16_at(10);
    if ![FORMAT_VERSION, FORMAT_VERSION_2, FORMAT_VERSION_1].contains(&version) {
        return Err(ContainerError::UnsupportedVersion {
            found: version,
            supported: FORMAT_VERSION,
        });
    }

    // u64 so the sums cannot overflow on any target.
    let found = bytes.len() as u64;
    let program_len = u64::from(u32_at(header, 12).unwrap_or(u32::MAX));
    let program_end = HEADER_LEN as u64 + program_len;
    let mut expected = program_end + CRC_LEN as u64;
    let mut notes_len = 0;
    if version != FORMAT_VERSION_1 {
        expected += 4;
        // The notes length sits right after the program, if the file reaches it.
        let notes_field = usize::try_from(program_end)
            .ok()
            .and_then(|at| u32_at(bytes, at));
        match notes_field {
            Some(k) if found >= expected => notes_len = u64::from(k),
            _ => return Err(ContainerError::Truncated { expected, found }),
        }
        expected += notes_len;
    }
    if found < expected {
        return Err(ContainerError::Truncated { expected, found });
    }
    if found > expected {
        return Err(ContainerError::TrailingBytes {
            extra: found - expected,
        });
    }

    // Lengths now agree, so the splits are in range.
    let (body, crc_bytes) = bytes.split_at(bytes.len() - CRC_LEN);
    let mut stored = [0u8; CRC_LEN];
    stored.copy_from_slice(crc_bytes);
    let stored = u32::from_le_bytes(stored);
    let computed = crc32(body);
    if stored != computed {
        return Err(ContainerError::CrcMismatch { stored, computed });
    }

    if flags != 0 {
        return Err(ContainerError::UnsupportedFlags { flags });
    }
    let at = |from: u64, len: u64| {
        let from = usize::try_from(from).unwrap_or(usize::MAX);
        let to = from.saturating_add(usize::try_from(len).unwrap_or(usize::MAX));
        body.get(from..to).unwrap_or_default()
    };
    Ok(Sections {
        version,
        program: at(HEADER_LEN as u64, program_len),
        notes: at(program_end + 4, notes_len),
    })
}

/// A program file that cannot be used. Display is one line naming the file.
#[derive(Debug, thiserror::Error)]
pub enum ProgramFileError {
    /// The file cannot be read.
    #[error("{file}: cannot read: {cause}; fix: check the path and the permissions")]
    Unreadable {
        /// The file's path, as given.
        file: String,
        /// The error of the read.
        cause: io::Error,
    },
    /// The file is larger than any program file ([`MAX_PROGRAM_FILE_BYTES`]).
    #[error("{file}: at least {len} bytes, more than any teachonce program ({MAX_PROGRAM_FILE_BYTES} bytes); fix: give the file `teachonce learn` wrote")]
    TooLarge {
        /// The file's path, as given.
        file: String,
        /// Its size in bytes (at least).
        len: u64,
    },
    /// The file's bytes are not a valid container.
    #[error("{file}: {error}")]
    Invalid {
        /// The file's path, as given.
        file: String,
        /// Why the bytes are not valid.
        error: ContainerError,
    },
}

/// The largest program file read: a program of [`MAX_SAMPLES`] samples is a few MiB
/// at most (its compact encoding about 10 bytes a sample, the notes a few KiB); the
/// bound is read before the magic is checked.
pub const MAX_PROGRAM_FILE_BYTES: u64 = 64 << 20;

/// Reads a program file and returns its version and its sections' bytes:
/// (version, program, notes).
pub fn read_program_bytes(path: &Path) -> Result<(u16, Vec<u8>, Vec<u8>), ProgramFileError> {
    let file = || path.display().to_string();
    let bytes = match read_bounded(path, MAX_PROGRAM_FILE_BYTES) {
        Ok(bytes) => bytes,
        Err(ReadError::Io(cause)) => {
            return Err(ProgramFileError::Unreadable {
                file: file(),
                cause,
            })
        }
        Err(ReadError::TooLarge { len }) => {
            return Err(ProgramFileError::TooLarge { file: file(), len })
        }
    };
    decode(&bytes)
        .map(|s| (s.version, s.program.to_vec(), s.notes.to_vec()))
        .map_err(|error| ProgramFileError::Invalid {
            file: file(),
            error,
        })
}

/// Writes a program's bytes and its notes' bytes as a program file, atomically.
pub fn write_program_bytes(path: &Path, program: &[u8], notes: &[u8]) -> io::Result<()> {
    write_atomic(path, &encode(program, notes))
}

/// Samples a host program holds (at 100 Hz: 163 s of demonstration).
pub const MAX_SAMPLES: usize = 16_384;
/// Frames a host program holds (the start and 15 objects).
pub const MAX_FRAMES: usize = 16;
/// Segments a host program holds.
pub const MAX_SEGMENTS: usize = 128;
/// The program type of the host tool.
pub type HostProgram = Program<MAX_SAMPLES, MAX_FRAMES, MAX_SEGMENTS>;
/// The resources of a host program's behavior.
pub type HostResources = Resources<MAX_FRAMES, MAX_SEGMENTS>;
/// A host program's behavior as the executive and selection see it.
pub type HostDescriptor = Descriptor<MAX_FRAMES, MAX_SEGMENTS>;

/// A boxed empty host program (about 0.8 MB: kept off the stack).
pub fn empty_program() -> Box<HostProgram> {
    Box::new(HostProgram::new())
}

/// A program's compact encoding (what the file holds and a device gets).
pub fn compact_bytes<const N: usize, const M: usize, const S: usize>(
    program: &Program<N, M, S>,
) -> CliResult<Vec<u8>> {
    let encode_error =
        |e: teachonce_core::Error| CliError(format!("cannot encode the program: {e}"));
    let mut bytes = vec![0; program.compact_len().map_err(encode_error)?];
    program.encode_compact(&mut bytes).map_err(encode_error)?;
    Ok(bytes)
}

/// Serialises a program and its notes into the file container.
pub fn program_bytes(program: &HostProgram, notes: &ProgramNotes) -> CliResult<Vec<u8>> {
    let payload = compact_bytes(program)?;
    let notes = postcard::to_stdvec(notes)
        .map_err(|e| CliError(format!("cannot encode the program's notes: {e}")))?;
    Ok(encode(&payload, &notes))
}

/// Reads, checks (container, postcard, invariants) and returns a program file.
pub fn load_program(path: &Path) -> CliResult<Box<HostProgram>> {
    load_program_with_notes(path).map(|(program, _)| program)
}

/// [`load_program`], with its behavior's resources (stored, or extracted from an
/// older file's program).
pub fn load_behavior(path: &Path) -> CliResult<(Box<HostProgram>, HostResources)> {
    let (program, notes) = load_program_with_notes(path)?;
    let resources = notes.resources(&program).map_err(|e| {
        CliError(format!(
            "{}: the program's resources cannot be extracted ({e}); fix: re-run `teachonce learn`",
            path.display()
        ))
    })?;
    Ok((program, resources))
}

/// [`load_program`], with the notes the file keeps beside the program.
pub fn load_program_with_notes(path: &Path) -> CliResult<(Box<HostProgram>, ProgramNotes)> {
    let (version, payload, notes) = read_program_bytes(path).map_err(CliError::from_display)?;
    let notes = if notes.is_empty() {
        ProgramNotes::default()
    } else {
        ProgramNotes::decode(&notes).map_err(|e| {
            CliError(format!(
                "{}: the program's notes do not decode ({e}); fix: re-run `teachonce learn` with this version of teachonce",
                path.display()
            ))
        })?
    };
    let mut program = empty_program();
    let decoded = if version == FORMAT_VERSION {
        program.decode_compact(&payload)
    } else {
        program.decode_in_place(&payload)
    };
    match decoded {
        Ok(used) if used == payload.len() => {}
        Ok(used) => {
            return Err(CliError(format!(
                "{}: {} bytes after the program; fix: re-run `teachonce learn` with this version of teachonce",
                path.display(),
                payload.len() - used
            )))
        }
        Err(e) => {
            return Err(CliError(format!(
                "{}: the program does not decode ({e}); fix: re-run `teachonce learn` with this version of teachonce",
                path.display()
            )))
        }
    }
    let inconsistent = |e| {
        CliError(format!(
            "{}: the program is inconsistent ({e}); fix: re-run `teachonce learn`",
            path.display()
        ))
    };
    program.validate().map_err(inconsistent)?;
    if version != FORMAT_VERSION {
        program.quantise().map_err(inconsistent)?;
    }
    Ok((program, notes))
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAYLOAD: &[u8] = b"\x01\x02postcard bytes\x00\xff";
    const NOTES: &[u8] = b"\x01notes";

    fn sections<'a>(program: &'a [u8], notes: &'a [u8]) -> Sections<'a> {
        Sections {
            version: FORMAT_VERSION,
            program,
            notes,
        }
    }

    /// A version 1 file as the first release wrote it.
    fn version_1(payload: &[u8]) -> Vec<u8> {
        let mut b = MAGIC.to_vec();
        b.extend_from_slice(&1u16.to_le_bytes());
        b.extend_from_slice(&0u16.to_le_bytes());
        b.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        b.extend_from_slice(payload);
        let crc = crc32(&b);
        b.extend_from_slice(&crc.to_le_bytes());
        b
    }

    #[test]
    fn notes_written_before_the_behavior_field_still_decode() {
        /// The notes as the first version 2 files wrote them.
        #[derive(Serialize)]
        struct NotesBeforeBehavior {
            condition: Option<ConditionReport>,
        }
        let condition = Some(ConditionReport {
            samples_in: 120,
            merged: 3,
            ..ConditionReport::default()
        });
        for old in [condition, None] {
            let bytes = postcard::to_stdvec(&NotesBeforeBehavior { condition: old }).unwrap();
            let notes = ProgramNotes::decode(&bytes).unwrap();
            assert_eq!(notes.condition, old);
            assert_eq!(notes.behavior, None);
        }
        // The new layout round-trips, with and without conditioning.
        let mut resources = HostResources {
            objects: heapless::Vec::new(),
            gripper: true,
            holds: heapless::Vec::new(),
        };
        resources
            .objects
            .push(teachonce_core::behavior::ObjectNeed {
                frame: 1,
                kind: "cup".try_into().unwrap(),
                name: "red_cup".try_into().unwrap(),
                name_required: true,
                position: [0.4, -0.1, 0.02],
            })
            .unwrap();
        for condition in [condition, None] {
            let notes = ProgramNotes {
                condition,
                behavior: Some(resources.clone()),
            };
            let bytes = postcard::to_stdvec(&notes).unwrap();
            assert_eq!(ProgramNotes::decode(&bytes).unwrap(), notes);
            // A cut-off behavior section is an error, not silently absent.
            assert!(ProgramNotes::decode(&bytes[..bytes.len() - 1]).is_err());
        }
    }

    #[test]
    fn layout_is_as_documented() {
        let b = encode(PAYLOAD, NOTES);
        let n = PAYLOAD.len();
        assert_eq!(b.len(), 16 + n + 4 + NOTES.len() + 4);
        assert_eq!(&b[..8], b"TEACHONC");
        assert_eq!(&b[8..10], &[3, 0]);
        assert_eq!(&b[10..12], &[0, 0]);
        assert_eq!(&b[12..16], &(n as u32).to_le_bytes());
        assert_eq!(&b[16..16 + n], PAYLOAD);
        assert_eq!(&b[16 + n..20 + n], &(NOTES.len() as u32).to_le_bytes());
        assert_eq!(&b[20 + n..20 + n + NOTES.len()], NOTES);
        let crc = crc32(&b[..b.len() - 4]);
        assert_eq!(&b[b.len() - 4..], &crc.to_le_bytes());
        // CRC-32/IEEE check value, to pin the algorithm.
        assert_eq!(crc32(b"123456789"), 0xcbf4_3926);
    }

    #[test]
    fn round_trip_including_empty_payload() {
        assert_eq!(
            decode(&encode(PAYLOAD, NOTES)).unwrap(),
            sections(PAYLOAD, NOTES)
        );
        assert_eq!(decode(&encode(b"", b"")).unwrap(), sections(b"", b""));
        let big: Vec<u8> = (0..100_000u32).map(|i| (i * 7) as u8).collect();
        assert_eq!(decode(&encode(&big, &big)).unwrap(), sections(&big, &big));
    }

    #[test]
    fn version_1_files_still_read_without_notes() {
        assert_eq!(
            decode(&version_1(PAYLOAD)).unwrap(),
            Sections {
                version: FORMAT_VERSION_1,
                ..sections(PAYLOAD, b"")
            }
        );
        let b = version_1(PAYLOAD);
        for n in 0..b.len() {
            assert!(decode(&b[..n]).is_err(), "len {n}");
        }
    }

    #[test]
    fn every_truncation_is_refused() {
        let b = encode(PAYLOAD, NOTES);
        // Before the notes length is read, a file can only be known to be longer
        // than the program section.
        let before_notes = (16 + PAYLOAD.len() + 4 + 4) as u64;
        for n in 0..b.len() {
            let e = decode(&b[..n]).unwrap_err();
            match n {
                0..=19 => assert_eq!(e, ContainerError::TooShort { len: n }, "len {n}"),
                _ => assert!(
                    matches!(e, ContainerError::Truncated { expected, found }
                        if found == n as u64 && (expected == b.len() as u64 || expected == before_notes)),
                    "len {n}: {e:?}"
                ),
            }
        }
    }

    #[test]
    fn every_bit_flip_is_refused() {
        let b = encode(PAYLOAD, NOTES);
        let notes_length = 16 + PAYLOAD.len()..20 + PAYLOAD.len();
        for byte in 0..b.len() {
            for bit in 0..8 {
                let mut c = b.clone();
                c[byte] ^= 1 << bit;
                let e = decode(&c).unwrap_err();
                let ok = match byte {
                    0..=7 => e == ContainerError::BadMagic,
                    // Bit 1 of the version byte turns 2 into 1 (no notes: the
                    // file then reads as too long or its CRC fails).
                    8..=9 => matches!(
                        e,
                        ContainerError::UnsupportedVersion { .. }
                            | ContainerError::TrailingBytes { .. }
                            | ContainerError::CrcMismatch { .. }
                    ),
                    _ if (12..=15).contains(&byte) || notes_length.contains(&byte) => matches!(
                        e,
                        ContainerError::Truncated { .. } | ContainerError::TrailingBytes { .. }
                    ),
                    // Flags, payload and the CRC itself.
                    _ => matches!(e, ContainerError::CrcMismatch { .. }),
                };
                assert!(ok, "byte {byte} bit {bit}: {e:?}");
            }
        }
    }

    #[test]
    fn trailing_bytes_are_refused() {
        let mut b = encode(PAYLOAD, NOTES);
        b.push(0);
        assert_eq!(decode(&b), Err(ContainerError::TrailingBytes { extra: 1 }));
        let one = encode(PAYLOAD, NOTES);
        let twice = [one.clone(), one.clone()].concat();
        let e = decode(&twice).unwrap_err();
        assert_eq!(
            e,
            ContainerError::TrailingBytes {
                extra: one.len() as u64
            }
        );
        assert!(e.to_string().contains("concatenated"), "{e}");
    }

    #[test]
    fn foreign_files_are_refused_as_bad_magic() {
        let foreign: [&[u8]; 6] = [
            b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR\0\0\0\0\0\0\0\0",
            b"t,x,y,z,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n",
            b"{\"objects\": []}",
            b"\x7fELF",
            b"TEACH", // a prefix of the magic is just short...
            b"teachonc________________",
        ];
        for f in &foreign[..4] {
            assert_eq!(decode(f), Err(ContainerError::BadMagic));
        }
        assert_eq!(decode(foreign[4]), Err(ContainerError::TooShort { len: 5 }));
        assert_eq!(decode(foreign[5]), Err(ContainerError::BadMagic));
        assert_eq!(decode(b""), Err(ContainerError::TooShort { len: 0 }));
    }

    #[test]
    fn future_version_and_unknown_flags_with_valid_crc() {
        let reseal = |mut b: Vec<u8>| {
            let n = b.len() - 4;
            let crc = crc32(&b[..n]);
            b[n..].copy_from_slice(&crc.to_le_bytes());
            b
        };
        let mut b = encode(PAYLOAD, NOTES);
        b[8] = 4;
        let e = decode(&reseal(b)).unwrap_err();
        assert_eq!(
            e,
            ContainerError::UnsupportedVersion {
                found: 4,
                supported: 3
            }
        );
        assert!(e
            .to_string()
            .contains("version 4 is not supported (this teachonce reads version 3)"));

        let mut b = encode(PAYLOAD, NOTES);
        b[10] = 0x01;
        b[11] = 0x80;
        let e = decode(&reseal(b)).unwrap_err();
        assert_eq!(e, ContainerError::UnsupportedFlags { flags: 0x8001 });
        assert!(e.to_string().starts_with("unknown flags 0x8001"), "{e}");
    }

    #[test]
    fn messages_are_one_line_with_a_fix() {
        let all = [
            ContainerError::TooShort { len: 3 },
            ContainerError::BadMagic,
            ContainerError::UnsupportedVersion {
                found: 9,
                supported: 1,
            },
            ContainerError::Truncated {
                expected: 40,
                found: 30,
            },
            ContainerError::CrcMismatch {
                stored: 0xdead_beef,
                computed: 0x0000_0001,
            },
            ContainerError::TrailingBytes { extra: 2 },
            ContainerError::UnsupportedFlags { flags: 1 },
        ];
        for e in all {
            let m = e.to_string();
            assert!(!m.contains('\n') && m.contains("; fix: "), "{m}");
        }
        assert_eq!(
            ContainerError::BadMagic.to_string(),
            "not a teachonce program (bad magic); fix: pass a file written by `teachonce learn`"
        );
        assert_eq!(
            ContainerError::CrcMismatch {
                stored: 0xdead_beef,
                computed: 1
            }
            .to_string(),
            "checksum mismatch (stored 0xdeadbeef, computed 0x00000001): the file is corrupted; fix: re-run learn or copy the file again"
        );
        assert!(ContainerError::Truncated {
            expected: 40,
            found: 30
        }
        .to_string()
        .contains(
            "announce 40 bytes but the file has 30; fix: re-run learn or copy the file again"
        ));
    }

    #[test]
    fn program_file_read_write_and_errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("prog.bin");
        write_program_bytes(&p, PAYLOAD, NOTES).unwrap();
        assert_eq!(
            read_program_bytes(&p).unwrap(),
            (FORMAT_VERSION, PAYLOAD.to_vec(), NOTES.to_vec())
        );

        std::fs::write(&p, b"t,x,y,z\n").unwrap();
        let e = read_program_bytes(&p).unwrap_err();
        assert!(matches!(
            e,
            ProgramFileError::Invalid {
                error: ContainerError::BadMagic,
                ..
            }
        ));
        assert_eq!(
            e.to_string(),
            format!(
                "{}: not a teachonce program (bad magic); fix: pass a file written by `teachonce learn`",
                p.display()
            )
        );

        let e = read_program_bytes(&dir.path().join("missing.bin")).unwrap_err();
        assert!(matches!(e, ProgramFileError::Unreadable { .. }));
        let m = e.to_string();
        assert!(
            m.contains("missing.bin: cannot read:") && m.contains("; fix: "),
            "{m}"
        );
    }
}
