//! The one CRC-32 of the project: CRC-32/IEEE (the `crc` crate's `CRC_32_ISO_HDLC`,
//! reflected polynomial 0xEDB88320, the same as zlib, PNG and `crc32fast`, which the
//! host's program file uses), for the wire framing and the flash slots alike, on the
//! host and on the device.

use crc::{Crc, Digest, CRC_32_ISO_HDLC};

/// The CRC-32/IEEE engine (a 1 KiB table in flash).
pub const CRC32: Crc<u32> = Crc::<u32>::new(&CRC_32_ISO_HDLC);

/// CRC-32/IEEE of `bytes` (`crc32(b"123456789") == 0xCBF4_3926`).
pub fn crc32(bytes: &[u8]) -> u32 {
    CRC32.checksum(bytes)
}

/// An incremental CRC-32/IEEE, for data that arrives (or is read back) in pieces.
pub struct Crc32 {
    digest: Digest<'static, u32>,
}

impl Default for Crc32 {
    fn default() -> Self {
        Self::new()
    }
}

impl Crc32 {
    /// A CRC over nothing yet.
    pub fn new() -> Self {
        Crc32 {
            digest: CRC32.digest(),
        }
    }

    /// Adds `bytes`.
    pub fn update(&mut self, bytes: &[u8]) {
        self.digest.update(bytes);
    }

    /// The CRC of everything added.
    pub fn finish(self) -> u32 {
        self.digest.finalize()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_value_and_incremental() {
        assert_eq!(crc32(b"123456789"), 0xcbf4_3926);
        let mut c = Crc32::new();
        c.update(b"1234");
        c.update(b"56789");
        assert_eq!(c.finish(), 0xcbf4_3926);
    }
}
