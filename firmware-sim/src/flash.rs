//! NOR flash for the simulator: erased bytes are `0xFF`, a write can only clear bits
//! (it is ANDed into the contents), erases are per 4 KiB sector. [`MemFlash`] can
//! lose power after a given number of writes (the cutting write is torn: only its
//! first half lands), [`FileFlash`] keeps the image in a file so that programs
//! survive a restart of the simulator.

use std::fs::{File, OpenOptions};
use std::io;
use std::os::unix::fs::FileExt;
use std::path::Path;

use embedded_storage::nor_flash::{
    ErrorType, NorFlash, NorFlashError, NorFlashErrorKind, ReadNorFlash,
};

/// Erase sector size.
pub const SECTOR: usize = 4096;
/// Write granularity.
pub const WORD: usize = 4;

/// A flash error.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FlashError {
    /// Out of bounds or misaligned.
    Kind(NorFlashErrorKind),
    /// The power was cut.
    PowerCut,
    /// The image file could not be written.
    Io,
}

impl NorFlashError for FlashError {
    fn kind(&self) -> NorFlashErrorKind {
        match self {
            FlashError::Kind(k) => *k,
            _ => NorFlashErrorKind::Other,
        }
    }
}

/// Flash in memory.
#[derive(Clone, Debug)]
pub struct MemFlash {
    /// The contents.
    pub bytes: Vec<u8>,
    /// Writes and erases done.
    pub operations: usize,
    /// Sectors erased.
    pub erases: usize,
    /// Power is cut at this write or erase (0-based count of operations); it is torn.
    pub cut_at: Option<usize>,
    /// Whether the power is gone.
    pub dead: bool,
}

impl MemFlash {
    /// Erased flash of `size` bytes.
    pub fn new(size: usize) -> Self {
        MemFlash {
            bytes: vec![0xff; size],
            operations: 0,
            erases: 0,
            cut_at: None,
            dead: false,
        }
    }

    /// The same contents with the power back on (a reboot).
    pub fn reboot(&self) -> MemFlash {
        MemFlash {
            bytes: self.bytes.clone(),
            operations: 0,
            erases: 0,
            cut_at: None,
            dead: false,
        }
    }

    fn range(
        &self,
        offset: u32,
        len: usize,
        align: usize,
    ) -> Result<std::ops::Range<usize>, FlashError> {
        let start = offset as usize;
        if !start.is_multiple_of(align) || !len.is_multiple_of(align) {
            return Err(FlashError::Kind(NorFlashErrorKind::NotAligned));
        }
        let end = start.checked_add(len).filter(|e| *e <= self.bytes.len());
        end.map(|end| start..end)
            .ok_or(FlashError::Kind(NorFlashErrorKind::OutOfBounds))
    }

    /// Counts an operation; `Some(torn)` when it is the cut one (do half of it).
    fn power(&mut self) -> Result<bool, FlashError> {
        if self.dead {
            return Err(FlashError::PowerCut);
        }
        let n = self.operations;
        self.operations += 1;
        if self.cut_at == Some(n) {
            self.dead = true;
            return Ok(true);
        }
        Ok(false)
    }
}

impl ErrorType for MemFlash {
    type Error = FlashError;
}

impl ReadNorFlash for MemFlash {
    const READ_SIZE: usize = 1;

    fn read(&mut self, offset: u32, bytes: &mut [u8]) -> Result<(), FlashError> {
        if self.dead {
            return Err(FlashError::PowerCut);
        }
        let r = self.range(offset, bytes.len(), 1)?;
        bytes.copy_from_slice(&self.bytes[r]);
        Ok(())
    }

    fn capacity(&self) -> usize {
        self.bytes.len()
    }
}

impl NorFlash for MemFlash {
    const WRITE_SIZE: usize = WORD;
    const ERASE_SIZE: usize = SECTOR;

    fn erase(&mut self, from: u32, to: u32) -> Result<(), FlashError> {
        if to < from {
            return Err(FlashError::Kind(NorFlashErrorKind::OutOfBounds));
        }
        let r = self.range(from, (to - from) as usize, SECTOR)?;
        let torn = self.power()?;
        self.erases += r.len() / SECTOR;
        let r = if torn {
            r.start..r.start + r.len() / 2
        } else {
            r
        };
        self.bytes[r].fill(0xff);
        if torn {
            return Err(FlashError::PowerCut);
        }
        Ok(())
    }

    fn write(&mut self, offset: u32, bytes: &[u8]) -> Result<(), FlashError> {
        let r = self.range(offset, bytes.len(), WORD)?;
        let torn = self.power()?;
        let n = if torn { bytes.len() / 2 } else { bytes.len() };
        for (dst, src) in self.bytes[r].iter_mut().zip(bytes.iter()).take(n) {
            *dst &= *src;
        }
        if torn {
            return Err(FlashError::PowerCut);
        }
        Ok(())
    }
}

/// Flash backed by an image file (created erased if missing).
pub struct FileFlash {
    mem: MemFlash,
    file: File,
}

impl FileFlash {
    /// Opens (or creates) the image `path` of `size` bytes.
    pub fn open(path: &Path, size: usize) -> io::Result<Self> {
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)?;
        let mut mem = MemFlash::new(size);
        let len = file.metadata()?.len() as usize;
        if len == 0 {
            file.write_all_at(&mem.bytes, 0)?;
        } else if len != size {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!(
                    "{}: the flash image is {len} bytes, expected {size}; fix: delete it or pass the matching --flash-size",
                    path.display()
                ),
            ));
        } else {
            file.read_exact_at(&mut mem.bytes, 0)?;
        }
        Ok(FileFlash { mem, file })
    }

    fn sync(&mut self, start: usize, len: usize) -> Result<(), FlashError> {
        let end = (start + len).min(self.mem.bytes.len());
        self.file
            .write_all_at(&self.mem.bytes[start..end], start as u64)
            .map_err(|_| FlashError::Io)
    }
}

impl ErrorType for FileFlash {
    type Error = FlashError;
}

impl ReadNorFlash for FileFlash {
    const READ_SIZE: usize = 1;

    fn read(&mut self, offset: u32, bytes: &mut [u8]) -> Result<(), FlashError> {
        self.mem.read(offset, bytes)
    }

    fn capacity(&self) -> usize {
        self.mem.capacity()
    }
}

impl NorFlash for FileFlash {
    const WRITE_SIZE: usize = WORD;
    const ERASE_SIZE: usize = SECTOR;

    fn erase(&mut self, from: u32, to: u32) -> Result<(), FlashError> {
        self.mem.erase(from, to)?;
        // Tests count these (flash wear) with RUST_LOG=teachonce_firmware_sim::flash=debug.
        log::debug!(
            "flash: erased {from:#x}..{to:#x}, {} sectors erased since start",
            self.mem.erases
        );
        self.sync(from as usize, to.saturating_sub(from) as usize)
    }

    fn write(&mut self, offset: u32, bytes: &[u8]) -> Result<(), FlashError> {
        self.mem.write(offset, bytes)?;
        self.sync(offset as usize, bytes.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nor_semantics_and_power_cut() {
        let mut f = MemFlash::new(2 * SECTOR);
        f.write(0, &[0x0f, 0xf0, 0xff, 0x00]).unwrap();
        f.write(0, &[0xff, 0xff, 0x0f, 0xff]).unwrap();
        assert_eq!(&f.bytes[..4], &[0x0f, 0xf0, 0x0f, 0x00]);
        assert!(f.write(1, &[0; 4]).is_err());
        f.erase(0, SECTOR as u32).unwrap();
        assert_eq!(&f.bytes[..4], &[0xff; 4]);
        f.cut_at = Some(f.operations);
        assert_eq!(f.write(0, &[0; 8]), Err(FlashError::PowerCut));
        assert_eq!(&f.bytes[..8], &[0, 0, 0, 0, 0xff, 0xff, 0xff, 0xff]);
        assert_eq!(f.write(8, &[0; 4]), Err(FlashError::PowerCut));
        let mut g = f.reboot();
        g.write(8, &[0; 4]).unwrap();
    }
}
