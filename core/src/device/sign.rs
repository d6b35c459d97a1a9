//! Program signatures: HMAC-SHA256 with a pre-shared key over a context string, the
//! kind, the length and the program's bytes. `teachonce push --key FILE` signs; a
//! device given a key accepts signed programs only and verifies the tag over the bytes
//! as read back from flash, before the commit.

use hmac::{Hmac, Mac};
use sha2::Sha256;

use crate::link::wire::{ProgramKind, TAG_LEN};

/// Domain separation: what the tag is for, and the layout version of the message.
pub const TAG_CONTEXT: &[u8] = b"teachonce program v1\0";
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

fn kind_byte(kind: ProgramKind) -> u8 {
    match kind {
        ProgramKind::Program => 0,
        ProgramKind::Trajectory => 1,
    }
}

/// Incremental tag computation.
pub struct Signer {
    mac: Hmac<Sha256>,
}

impl Signer {
    /// Starts the tag of a `len`-byte upload of `kind` (`None` for a key outside
    /// `MIN_KEY..=MAX_KEY` bytes).
    pub fn new(key: &[u8], kind: ProgramKind, len: u32) -> Option<Self> {
        if !(MIN_KEY..=MAX_KEY).contains(&key.len()) {
            return None;
        }
        let mut mac = <Hmac<Sha256> as Mac>::new_from_slice(key).ok()?;
        mac.update(TAG_CONTEXT);
        mac.update(&[kind_byte(kind)]);
        mac.update(&len.to_le_bytes());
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

/// The tag of a whole program (what the host sends); `None` for a bad key length.
pub fn program_tag(key: &[u8], kind: ProgramKind, payload: &[u8]) -> Option<[u8; TAG_LEN]> {
    let len = u32::try_from(payload.len()).ok()?;
    let mut s = Signer::new(key, kind, len)?;
    s.update(payload);
    Some(s.finish())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tags_depend_on_key_kind_and_bytes() {
        let key = [7u8; 32];
        let t = program_tag(&key, ProgramKind::Program, b"abc").unwrap();
        assert_ne!(
            t,
            program_tag(&[8u8; 32], ProgramKind::Program, b"abc").unwrap()
        );
        assert_ne!(
            t,
            program_tag(&key, ProgramKind::Trajectory, b"abc").unwrap()
        );
        assert_ne!(t, program_tag(&key, ProgramKind::Program, b"abd").unwrap());
        let mut s = Signer::new(&key, ProgramKind::Program, 3).unwrap();
        s.update(b"a");
        s.update(b"bc");
        assert!(s.verify(&t));
        assert!(program_tag(&[1u8; 8], ProgramKind::Program, b"abc").is_none());
    }
}
