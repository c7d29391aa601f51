//! The protocol's errors: one flat enum for encoding, one for decoding.

/// Why a message could not be framed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum EncodeError {
    /// The serialized message is longer than [`crate::frame::MAX_PAYLOAD_LEN`].
    PayloadTooLong,
    /// The output buffer is shorter than the encoded frame
    /// (at most [`crate::frame::MAX_FRAME_LEN`]).
    BufferTooSmall,
}

/// Why received bytes did not yield a message. The decoder has already resynchronised at
/// the next 0x00 when it reports one of these.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum DecodeError {
    /// The bytes between two delimiters are not valid COBS.
    Cobs,
    /// The frame is shorter than its CRC.
    TooShort,
    /// The CRC-32C over the payload does not match.
    Crc,
    /// CRC matched but the payload is not a message of the expected set.
    Payload,
    /// No delimiter within [`crate::frame::MAX_FRAME_LEN`] bytes; the bytes up to the next
    /// delimiter are discarded.
    FrameTooLong,
}

impl core::fmt::Display for EncodeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            EncodeError::PayloadTooLong => "message longer than the maximum payload",
            EncodeError::BufferTooSmall => "output buffer too small for the frame",
        })
    }
}

impl core::fmt::Display for DecodeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            DecodeError::Cobs => "invalid COBS encoding",
            DecodeError::TooShort => "frame shorter than its CRC",
            DecodeError::Crc => "CRC-32C mismatch",
            DecodeError::Payload => "payload is not a valid message",
            DecodeError::FrameTooLong => "frame exceeds the maximum length",
        })
    }
}

impl core::error::Error for EncodeError {}
impl core::error::Error for DecodeError {}
