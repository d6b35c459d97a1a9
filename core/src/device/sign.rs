//! Program signatures: HMAC-SHA256 with a pre-shared key over a context string, the
//! kind, the length, the slot, the version and the rollback flag, then the program's
//! bytes: a tag made for one slot and version installs nowhere else (the signed
//! security counter of MCUboot images, bound to the slot). `teachonce push --key FILE`
//! signs; a device given a key accepts signed programs only, verifies the tag over
//! the bytes as read back from flash before the commit, keeps it in the slot's
//! header and verifies it again at every load.

use hmac::{Hmac, Mac};
use sha2::Sha256;

use crate::link::wire::{ProgramKind, UploadHeader, TAG_LEN};

/// Domain separation: what the tag is for, and the layout version of the message.
pub const TAG_CONTEXT: &[u8] = b"teachonce program v2\0";
/// Shortest key accepted, bytes.
pub const MIN_KEY: usize = 16;
/// Longest key accepted, bytes (one SHA-256 block).
pub const MAX_KEY: usize = 64;

/// A pre-shared key.
pub type Key = heapless::Vec<u8, MAX_KEY>;

/// The key of `bytes`: refused (never truncated, never dropped) unless it is
/// `MIN_KEY..=MAX_KEY` bytes long.
pub fn key_from(bytes: &[u8]) -> Result<Key, super::ConfigError> {
    if !(MIN_KEY..=MAX_KEY).contains(&bytes.len()) {
        return Err(super::ConfigError::BadKey);
    }
    Key::from_slice(bytes).map_err(|_| super::ConfigError::BadKey)
}

/// A keyed HMAC-SHA256 (`None` for a key outside `MIN_KEY..=MAX_KEY` bytes).
pub(super) fn mac(key: &[u8]) -> Option<Hmac<Sha256>> {
    if !(MIN_KEY..=MAX_KEY).contains(&key.len()) {
        return None;
    }
    <Hmac<Sha256> as Mac>::new_from_slice(key).ok()
}

fn kind_byte(kind: ProgramKind) -> u8 {
    match kind {
        ProgramKind::Program => 0,
        ProgramKind::Trajectory => 1,
    }
}

/// What a program's tag binds besides its bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Binding {
    /// Kind.
    pub kind: ProgramKind,
    /// Bytes.
    pub len: u32,
    /// Slot it is for.
    pub slot: u8,
    /// Its version.
    pub version: u32,
    /// Whether it may replace a newer version.
    pub rollback: bool,
}

impl Binding {
    /// The binding an upload header announces.
    pub fn of(header: &UploadHeader) -> Self {
        Binding {
            kind: header.kind,
            len: header.len,
            slot: header.slot,
            version: header.version,
            rollback: header.rollback,
        }
    }
}

/// Incremental tag computation.
pub struct Signer {
    mac: Hmac<Sha256>,
}

impl Signer {
    /// Starts the tag of an upload bound to `binding` (`None` for a key outside
    /// `MIN_KEY..=MAX_KEY` bytes).
    pub fn new(key: &[u8], binding: &Binding) -> Option<Self> {
        let mut mac = mac(key)?;
        mac.update(TAG_CONTEXT);
        mac.update(&[kind_byte(binding.kind)]);
        mac.update(&binding.len.to_le_bytes());
        mac.update(&[binding.slot]);
        mac.update(&binding.version.to_le_bytes());
        mac.update(&[u8::from(binding.rollback)]);
        Some(Signer { mac })
    }

    /// Adds program bytes.
    pub fn update(&mut self, bytes: &[u8]) {
        self.mac.update(bytes);
    }

    /// The tag.
    pub fn finish(self) -> [u8; TAG_LEN] {
        self.mac.finalize().into_bytes().into()
    }

    /// Compares with `tag` in constant time.
    pub fn verify(self, tag: &[u8; TAG_LEN]) -> bool {
        self.mac.verify_slice(tag).is_ok()
    }
}

/// The tag of a whole program (what the host sends) for `slot`, `version` and
/// `rollback`; `None` for a bad key length or a payload of 4 GiB or more.
pub fn program_tag(
    key: &[u8],
    kind: ProgramKind,
    slot: u8,
    version: u32,
    rollback: bool,
    payload: &[u8],
) -> Option<[u8; TAG_LEN]> {
    let binding = Binding {
        kind,
        len: u32::try_from(payload.len()).ok()?,
        slot,
        version,
        rollback,
    };
    let mut s = Signer::new(key, &binding)?;
    s.update(payload);
    Some(s.finish())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tags_depend_on_key_kind_slot_version_and_bytes() {
        let key = [7u8; 32];
        let tag = |key: &[u8], kind, slot, version, rollback, bytes: &[u8]| {
            program_tag(key, kind, slot, version, rollback, bytes)
        };
        let p = ProgramKind::Program;
        let t = tag(&key, p, 1, 2, false, b"abc").unwrap();
        for other in [
            tag(&[8u8; 32], p, 1, 2, false, b"abc"),
            tag(&key, ProgramKind::Trajectory, 1, 2, false, b"abc"),
            tag(&key, p, 0, 2, false, b"abc"),
            tag(&key, p, 1, 3, false, b"abc"),
            tag(&key, p, 1, 2, true, b"abc"),
            tag(&key, p, 1, 2, false, b"abd"),
        ] {
            assert_ne!(Some(t), other);
        }
        let binding = Binding {
            kind: p,
            len: 3,
            slot: 1,
            version: 2,
            rollback: false,
        };
        let mut s = Signer::new(&key, &binding).unwrap();
        s.update(b"a");
        s.update(b"bc");
        assert!(s.verify(&t));
        assert!(tag(&[1u8; 8], p, 1, 2, false, b"abc").is_none());
        assert!(tag(&[1u8; 65], p, 1, 2, false, b"abc").is_none());
    }
}
