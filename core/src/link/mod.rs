//! The device link (feature `link`): the messages and their datagram form
//! ([`wire`], with the project's one CRC in [`checksum`]), forward error correction ([`fec`]: Reed-Solomon), two framings of datagrams
//! (COBS on a byte stream, [`serial`]; segmentation into CAN frames, [`can`]) and
//! reliable delivery over either ([`delivery`], whose items are re-exported here).

pub mod can;
pub mod checksum;
pub mod delivery;
pub mod fec;
pub mod serial;
pub mod wire;

pub use delivery::*;
