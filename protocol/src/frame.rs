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

/// Lookup strategy of the CRC. On AVR a table would live in SRAM (no program-memory reads),
/// so the bitwise variant is used there: 0.69 ms per 41-byte telemetry frame at 16 MHz. The
/// 256-entry table was measured too (`bash firmware/ci.sh` with `Table<1>`, when the core used
/// 762 B): the core's static RAM grew to 1 810 B of its 2 KB budget and the worst step that
/// framed one telemetry frame fell only from 1 754 µs to 1 274 µs, still over the 1 ms period — the overrun is fixed by
/// framing outside the control step (the board crate), not by the table. Elsewhere the
/// sliced 16-table variant.
#[cfg(target_arch = "avr")]
type CrcTable = crc::NoTable;
#[cfg(not(target_arch = "avr"))]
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
