//! Program slots on NOR flash with atomic commits.
//!
//! Every slot has two banks (copies) of `bank_size` bytes. A bank is one header page
//! ([`PAGE`] bytes) followed by the program's bytes. An upload goes to the bank that
//! is *not* active: its first sector (holding the header) is erased first, so the
//! bank is invalid from then on; the bytes are written page by page (later sectors
//! erased as the writes reach them); at commit the bytes are read back from flash and
//! checked (length, CRC, signature, decoding, invariants) and only then is the header
//! written, as the last write. The header carries a sequence number and its own CRC:
//! a slot's active bank is the one with a valid header and the higher sequence number.
//! A power cut before the header is complete leaves the new bank without a valid
//! header, and the previous bank, untouched since its own commit, stays active.

use embedded_storage::nor_flash::NorFlash;

use crate::link::checksum::crc32;
use crate::link::wire::{BehaviorTag, FlashOp, ProgramInfo, ProgramKind, Refusal, TAG_LEN};
use crate::method::program::{Name, NAME_CAPACITY};
use crate::Pose;

/// Bytes of a header page and of every payload write.
pub const PAGE: usize = 256;
/// Bytes of the header that carry data (the rest of the page stays erased).
pub const HEADER_LEN: usize = 128;
const MAGIC: [u8; 4] = *b"TOP1";
const CRC_AT: usize = HEADER_LEN - 4;
/// Flag bit: the header carries a behavior (name and priority after the start pose;
/// headers written before behaviors have the bit clear and erased bytes there).
const FLAG_BEHAVIOR: u8 = 4;
/// Flag bit: the header carries the program's version and its tag at [`SIGNED_AT`]
/// (headers written before versions have the bit clear: version 0, no tag).
const FLAG_VERSION: u8 = 8;
/// Flag bit: the upload was signed as a rollback.
const FLAG_ROLLBACK: u8 = 16;
/// Where the version (u32) and the tag (32 bytes) are, after the behavior's place.
const SIGNED_AT: usize = 80;

/// Where the slots lie in flash.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SlotLayout {
    /// Address of slot 0, bank 0 (a multiple of the erase size).
    pub base: u32,
    /// Bytes per bank (a multiple of the erase size and of [`PAGE`]).
    pub bank_size: u32,
    /// Number of slots (each takes two banks).
    pub slots: u8,
}

/// Why a layout does not fit the flash.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum LayoutError {
    /// `base` or `bank_size` is not a multiple of the erase size or of [`PAGE`], or
    /// the write or read size does not divide [`PAGE`], or a bank is no larger than a page.
    Alignment,
    /// The banks do not fit into the flash.
    TooSmall,
    /// No slots.
    NoSlots,
}

impl SlotLayout {
    /// Checks the layout against `flash`.
    pub fn check<F: NorFlash>(&self, flash: &F) -> Result<(), LayoutError> {
        if self.slots == 0 {
            return Err(LayoutError::NoSlots);
        }
        let erase = u32::try_from(F::ERASE_SIZE).map_err(|_| LayoutError::Alignment)?;
        let page = PAGE as u32;
        let aligned = erase > 0
            && self.base.is_multiple_of(erase)
            && self.bank_size.is_multiple_of(erase)
            && self.bank_size.is_multiple_of(page)
            && self.bank_size > page
            && F::WRITE_SIZE > 0
            && PAGE.is_multiple_of(F::WRITE_SIZE)
            && F::READ_SIZE > 0
            && PAGE.is_multiple_of(F::READ_SIZE);
        if !aligned {
            return Err(LayoutError::Alignment);
        }
        let end = u64::from(self.base) + u64::from(self.bank_size) * 2 * u64::from(self.slots);
        if end > flash.capacity() as u64 || end > u64::from(u32::MAX) {
            return Err(LayoutError::TooSmall);
        }
        Ok(())
    }

    /// Address of `bank` (0 or 1) of `slot`.
    pub fn bank_address(&self, slot: u8, bank: u8) -> u32 {
        let index = u32::from(slot) * 2 + u32::from(bank & 1);
        self.base
            .saturating_add(index.saturating_mul(self.bank_size))
    }

    /// Bytes of program a bank holds.
    pub fn capacity(&self) -> u32 {
        self.bank_size.saturating_sub(PAGE as u32)
    }
}

/// A committed bank's header.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Header {
    /// What the slot holds.
    pub info: ProgramInfo,
    /// The program's tag, kept so that a keyed device verifies it at every load.
    pub tag: Option<[u8; TAG_LEN]>,
    /// Whether the tag was made for a rollback (part of what it binds).
    pub rollback: bool,
}

impl Header {
    /// The header's bytes.
    pub fn encode(&self) -> [u8; HEADER_LEN] {
        let i = &self.info;
        let mut out = [0xffu8; HEADER_LEN];
        let mut w = Writer {
            out: &mut out,
            at: 0,
        };
        w.put(&MAGIC);
        w.put(&i.sequence.to_le_bytes());
        w.put(&i.len.to_le_bytes());
        w.put(&i.crc.to_le_bytes());
        w.put(&[
            match i.kind {
                ProgramKind::Program => 0,
                ProgramKind::Trajectory => 1,
            },
            u8::from(i.has_gripper)
                | (u8::from(i.signed) << 1)
                | if i.behavior.is_some() {
                    FLAG_BEHAVIOR
                } else {
                    0
                }
                | FLAG_VERSION
                | if self.rollback { FLAG_ROLLBACK } else { 0 },
        ]);
        w.put(&i.frames.to_le_bytes());
        w.put(&i.samples.to_le_bytes());
        w.put(&i.segments.to_le_bytes());
        w.put(&[0, 0]);
        w.put(&i.duration.to_le_bytes());
        for v in i.start.position.iter().chain(i.start.orientation.iter()) {
            w.put(&v.to_le_bytes());
        }
        if let Some(b) = &i.behavior {
            let mut name = [0u8; NAME_CAPACITY];
            let bytes = b.name.as_bytes();
            if let Some(dst) = name.get_mut(..bytes.len()) {
                dst.copy_from_slice(bytes);
            }
            w.put(&[u8::try_from(bytes.len()).unwrap_or(0)]);
            w.put(&name);
            w.put(&[b.priority]);
        }
        w.at = SIGNED_AT;
        w.put(&i.version.to_le_bytes());
        if let Some(tag) = &self.tag {
            w.put(tag);
        }
        let crc = crc32(out.get(..CRC_AT).unwrap_or_default());
        if let Some(dst) = out.get_mut(CRC_AT..HEADER_LEN) {
            dst.copy_from_slice(&crc.to_le_bytes());
        }
        out
    }

    /// Reads a header, `None` unless magic and CRC are right.
    pub fn decode(bytes: &[u8]) -> Option<Header> {
        let body = bytes.get(..CRC_AT)?;
        let stored = u32::from_le_bytes(bytes.get(CRC_AT..HEADER_LEN)?.try_into().ok()?);
        if crc32(body) != stored || body.get(..4)? != MAGIC {
            return None;
        }
        let mut r = Reader { bytes: body, at: 4 };
        let sequence = r.u32()?;
        let len = r.u32()?;
        let crc = r.u32()?;
        let kind = match r.u8()? {
            0 => ProgramKind::Program,
            1 => ProgramKind::Trajectory,
            _ => return None,
        };
        let flags = r.u8()?;
        let frames = r.u16()?;
        let samples = r.u32()?;
        let segments = r.u16()?;
        r.u16()?;
        let duration = f32::from_bits(r.u32()?);
        let mut v = [0f32; 7];
        for x in &mut v {
            *x = f32::from_bits(r.u32()?);
        }
        let [px, py, pz, qw, qx, qy, qz] = v;
        let behavior = if flags & FLAG_BEHAVIOR != 0 {
            let len = usize::from(r.u8()?);
            let name: [u8; NAME_CAPACITY] = r.take()?;
            let text = core::str::from_utf8(name.get(..len)?).ok()?;
            Some(BehaviorTag {
                name: Name::try_from(text).ok()?,
                priority: r.u8()?,
            })
        } else {
            None
        };
        let (version, tag) = if flags & FLAG_VERSION != 0 {
            r.at = SIGNED_AT;
            let version = r.u32()?;
            let tag: [u8; TAG_LEN] = r.take()?;
            // A header without a tag keeps the bytes erased.
            (version, (tag != [0xff; TAG_LEN]).then_some(tag))
        } else {
            (0, None)
        };
        Some(Header {
            info: ProgramInfo {
                kind,
                sequence,
                len,
                crc,
                samples,
                frames,
                segments,
                duration,
                has_gripper: flags & 1 != 0,
                start: Pose {
                    position: [px, py, pz],
                    orientation: [qw, qx, qy, qz],
                },
                signed: flags & 2 != 0,
                behavior,
                version,
            },
            tag,
            rollback: flags & FLAG_ROLLBACK != 0,
        })
    }
}

struct Writer<'a> {
    out: &'a mut [u8],
    at: usize,
}

impl Writer<'_> {
    fn put(&mut self, bytes: &[u8]) {
        let end = self.at.saturating_add(bytes.len());
        if let Some(dst) = self.out.get_mut(self.at..end) {
            dst.copy_from_slice(bytes);
        }
        self.at = end;
    }
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take<const K: usize>(&mut self) -> Option<[u8; K]> {
        let end = self.at.checked_add(K)?;
        let out: [u8; K] = self.bytes.get(self.at..end)?.try_into().ok()?;
        self.at = end;
        Some(out)
    }
    fn u8(&mut self) -> Option<u8> {
        self.take::<1>().map(|[b]| b)
    }
    fn u16(&mut self) -> Option<u16> {
        self.take::<2>().map(u16::from_le_bytes)
    }
    fn u32(&mut self) -> Option<u32> {
        self.take::<4>().map(u32::from_le_bytes)
    }
}

/// The valid header of `bank` of `slot`, if any.
pub fn read_header<F: NorFlash>(
    flash: &mut F,
    layout: &SlotLayout,
    slot: u8,
    bank: u8,
) -> Option<Header> {
    let mut page = [0u8; PAGE];
    flash
        .read(layout.bank_address(slot, bank), &mut page)
        .ok()?;
    Header::decode(&page)
}

/// The active bank of `slot` and its header: the valid header with the higher sequence
/// number (serial-number arithmetic, so it survives a wrap).
pub fn active<F: NorFlash>(flash: &mut F, layout: &SlotLayout, slot: u8) -> Option<(u8, Header)> {
    let a = read_header(flash, layout, slot, 0);
    let b = read_header(flash, layout, slot, 1);
    match (a, b) {
        (Some(a), Some(b)) => {
            let b_newer = b.info.sequence.wrapping_sub(a.info.sequence) as i32 > 0;
            Some(if b_newer { (1, b) } else { (0, a) })
        }
        (Some(a), None) => Some((0, a)),
        (None, Some(b)) => Some((1, b)),
        (None, None) => None,
    }
}

/// Refusal for a failed flash operation at `address`.
pub fn flash_error(op: FlashOp, address: u32) -> Refusal {
    Refusal::Flash { op, address }
}

/// Writes the header of a verified upload into its bank and reads it back.
pub fn write_header<F: NorFlash>(
    flash: &mut F,
    bank_address: u32,
    header: &Header,
) -> Result<(), Refusal> {
    let mut page = [0xffu8; PAGE];
    let bytes = header.encode();
    if let Some(dst) = page.get_mut(..HEADER_LEN) {
        dst.copy_from_slice(&bytes);
    }
    flash
        .write(bank_address, &page)
        .map_err(|_| flash_error(FlashOp::Write, bank_address))?;
    let mut back = [0u8; PAGE];
    flash
        .read(bank_address, &mut back)
        .map_err(|_| flash_error(FlashOp::Read, bank_address))?;
    if Header::decode(&back).as_ref() != Some(header) {
        return Err(flash_error(FlashOp::Verify, bank_address));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_round_trip_and_damage() {
        let h = Header {
            info: ProgramInfo {
                kind: ProgramKind::Trajectory,
                sequence: 9,
                len: 1234,
                crc: 0xdead_beef,
                samples: 77,
                frames: 1,
                segments: 1,
                duration: 2.5,
                has_gripper: true,
                start: Pose::IDENTITY,
                signed: true,
                behavior: None,
                version: 3,
            },
            tag: Some([0x5a; TAG_LEN]),
            rollback: true,
        };
        let mut named = h.clone();
        named.info.behavior = Some(BehaviorTag {
            name: Name::try_from("fifteen-bytes-n").unwrap(),
            priority: 7,
        });
        for h in [h, named] {
            let bytes = h.encode();
            assert_eq!(Header::decode(&bytes), Some(h.clone()));
            for k in 0..HEADER_LEN {
                let mut b = bytes;
                b[k] ^= 0x10;
                assert_eq!(Header::decode(&b), None, "byte {k}");
            }
        }
        assert_eq!(Header::decode(&[0xff; HEADER_LEN]), None);
    }
}
