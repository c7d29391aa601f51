//! Framing: how one message becomes bytes on the wire.
//!
//! ```text
//! frame   = cobs(payload ‖ crc32c_le(payload)) ‖ 0x00
//! payload = postcard(message)
//! ```
//!
//! The CRC is CRC-32C (Castagnoli, `crc::CRC_32_ISCSI`: poly 0x1EDC6F41, reflected, init and
//! xorout 0xFFFFFFFF) over the payload bytes, appended little-endian. COBS removes every 0x00
//! from the body, so 0x00 delimits frames and a receiver resynchronises at the next one.
//! A transmitter may send a lone 0x00 at any time (an empty frame); receivers ignore it.

use serde::Serialize;

use crate::error::EncodeError;

/// Longest postcard payload a frame may carry, bytes.
pub const MAX_PAYLOAD_LEN: usize = 80;
/// Bytes of the CRC trailer.
pub const CRC_LEN: usize = 4;
/// Longest body before COBS: payload and CRC.
pub const MAX_BODY_LEN: usize = MAX_PAYLOAD_LEN + CRC_LEN;
/// Longest COBS-encoded body, without the delimiter.
pub const MAX_ENCODED_BODY_LEN: usize = cobs::max_encoding_length(MAX_BODY_LEN);
/// Longest frame on the wire, delimiter included.
pub const MAX_FRAME_LEN: usize = MAX_ENCODED_BODY_LEN + 1;
/// The frame delimiter.
pub const DELIMITER: u8 = 0x00;

/// Lookup strategy of the CRC; every one gives the same checksum. With the `crc-table`
/// feature the 256-entry table (`Table<1>`, 1 KB; on AVR it lives in SRAM, which has no
/// program-memory reads): on the ATmega2560 it frames a telemetry frame in a fraction of
/// the bitwise variant's time (firmware/README.md, "Step time"). Without the feature, on AVR
/// the bitwise variant (`NoTable`, no RAM: 0.69 ms per 41-byte telemetry frame at 16 MHz),
/// elsewhere the sliced 16-table variant.
#[cfg(feature = "crc-table")]
type CrcTable = crc::Table<1>;
#[cfg(all(not(feature = "crc-table"), target_arch = "avr"))]
type CrcTable = crc::NoTable;
#[cfg(all(not(feature = "crc-table"), not(target_arch = "avr")))]
type CrcTable = crc::Table<16>;

/// The frame check: CRC-32C. A `static`, so its table exists once.
pub static CRC32C: crc::Crc<u32, CrcTable> = crc::Crc::<u32, CrcTable>::new(&crc::CRC_32_ISCSI);

/// The CRC-32C of a payload. Never inlined: one copy of the table loop, and on AVR a
/// firmware's long control function stays within the reach of relative branches.
#[inline(never)]
pub fn checksum(payload: &[u8]) -> u32 {
    CRC32C.checksum(payload)
}

/// Serializes `message` and frames it into `out`; returns the number of bytes written,
/// delimiter included.
pub fn encode<T: Serialize>(message: &T, out: &mut [u8]) -> Result<usize, EncodeError> {
    let mut body = [0u8; MAX_BODY_LEN];
    let payload_len = postcard::to_slice(message, &mut body[..MAX_PAYLOAD_LEN])
        .map_err(|_| EncodeError::PayloadTooLong)?
        .len();
    let crc = checksum(&body[..payload_len]).to_le_bytes();
    body[payload_len..payload_len + CRC_LEN].copy_from_slice(&crc);
    let body_len = payload_len + CRC_LEN;
    let n = cobs::try_encode(&body[..body_len], out).map_err(|_| EncodeError::BufferTooSmall)?;
    *out.get_mut(n).ok_or(EncodeError::BufferTooSmall)? = DELIMITER;
    Ok(n + 1)
}

/// A frame held in a fixed buffer, for callers that want one by value.
#[derive(Clone, Copy)]
pub struct Frame {
    bytes: [u8; MAX_FRAME_LEN],
    len: u8,
}

impl Frame {
    /// Frames `message`.
    pub fn new<T: Serialize>(message: &T) -> Result<Frame, EncodeError> {
        let mut bytes = [0u8; MAX_FRAME_LEN];
        let len = encode(message, &mut bytes)?;
        Ok(Frame {
            bytes,
            len: len as u8,
        })
    }

    /// The bytes to send, delimiter included.
    #[inline]
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes[..self.len as usize]
    }
}

impl core::fmt::Debug for Frame {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("Frame[")?;
        for (i, b) in self.as_bytes().iter().enumerate() {
            if i > 0 {
                f.write_str(" ")?;
            }
            write!(f, "{b:02x}")?;
        }
        f.write_str("]")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The table strategies agree, so a frame is the same whichever one a build selects
    /// (`crc-table` or not, AVR or not).
    #[test]
    fn every_crc_table_strategy_gives_the_same_checksum() {
        let no_table = crc::Crc::<u32, crc::NoTable>::new(&crc::CRC_32_ISCSI);
        let table_1 = crc::Crc::<u32, crc::Table<1>>::new(&crc::CRC_32_ISCSI);
        let table_16 = crc::Crc::<u32, crc::Table<16>>::new(&crc::CRC_32_ISCSI);
        let mut payload = [0u8; MAX_PAYLOAD_LEN];
        let mut x: u32 = 0x1234_5678;
        for len in 0..=MAX_PAYLOAD_LEN {
            for b in payload.iter_mut() {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                *b = x as u8;
            }
            let data = &payload[..len];
            let crc = checksum(data);
            assert_eq!(no_table.checksum(data), crc, "{len}");
            assert_eq!(table_1.checksum(data), crc, "{len}");
            assert_eq!(table_16.checksum(data), crc, "{len}");
        }
        assert_eq!(
            checksum(b"123456789"),
            0xE306_9283,
            "the CRC-32C check value"
        );
    }
}
