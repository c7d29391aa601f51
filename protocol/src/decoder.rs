//! The sans-IO streaming decoder: feed it any bytes, in any pieces; it yields messages or
//! typed errors, resynchronises at the next delimiter, holds at most one frame
//! ([`MAX_ENCODED_BODY_LEN`] bytes) and counts what it saw.
//!
//! ```
//! use kneexo_protocol::{decoder::{Decoder, Feed}, frame, Command, HostToDevice};
//! let mut wire = [0u8; frame::MAX_FRAME_LEN];
//! let msg = HostToDevice { request_id: 7, command: Command::Heartbeat };
//! let n = frame::encode(&msg, &mut wire).unwrap();
//!
//! let mut decoder = Decoder::<HostToDevice>::new();
//! let mut input = &wire[..n];
//! let mut got = None;
//! while !input.is_empty() {
//!     match decoder.feed(input) {
//!         Feed::Message { message, rest } => { got = Some(message); input = rest; }
//!         Feed::Error { rest, .. } => input = rest,
//!         Feed::Consumed => break,
//!     }
//! }
//! assert_eq!(got, Some(msg));
//! ```

use core::marker::PhantomData;

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::error::DecodeError;
use crate::frame::{CRC_LEN, Channel, DELIMITER, MAX_ENCODED_BODY_LEN, frame_check};
use crate::message::RxErrors;

/// What one call to [`Decoder::feed`] produced.
#[derive(Debug, PartialEq, Eq)]
pub enum Feed<'a, T> {
    /// Every byte was taken; no frame ended in them.
    Consumed,
    /// A frame ended and held a message; `rest` are the bytes after its delimiter.
    Message {
        /// The message.
        message: T,
        /// Bytes not yet fed.
        rest: &'a [u8],
    },
    /// A frame ended (or overflowed) and was rejected; `rest` are the bytes not yet fed.
    Error {
        /// Why.
        error: DecodeError,
        /// Bytes not yet fed.
        rest: &'a [u8],
    },
}

/// What the decoder has seen since it was made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DecoderStats {
    /// Bytes fed.
    pub bytes: u32,
    /// Messages yielded.
    pub frames: u32,
    /// Frames with invalid COBS.
    pub cobs_errors: u32,
    /// Frames shorter than the CRC.
    pub short_frames: u32,
    /// Frames whose CRC did not match.
    pub crc_errors: u32,
    /// Frames whose CRC matched but whose payload did not decode.
    pub payload_errors: u32,
    /// Frames longer than the maximum.
    pub overlong_frames: u32,
}

impl DecoderStats {
    /// The rejected frames per kind, as the device reports them in
    /// [`crate::LinkCounters::rx_errors`] (each saturated at 65 535).
    pub fn rx_errors(&self) -> RxErrors {
        let sat = |n: u32| n.min(u16::MAX as u32) as u16;
        RxErrors {
            too_long: sat(self.overlong_frames),
            cobs: sat(self.cobs_errors),
            too_short: sat(self.short_frames),
            crc: sat(self.crc_errors),
            payload: sat(self.payload_errors),
        }
    }
}

/// Postcard output that only compares each byte with `expected`: serializing a decoded
/// message through it fails at the first byte that differs from the payload, or past its
/// end.
struct SameBytes<'a> {
    expected: &'a [u8],
    at: usize,
}

impl postcard::ser_flavors::Flavor for SameBytes<'_> {
    type Output = ();

    fn try_push(&mut self, byte: u8) -> postcard::Result<()> {
        match self.expected.get(self.at) {
            Some(&b) if b == byte => {
                self.at += 1;
                Ok(())
            }
            _ => Err(postcard::Error::SerializeBufferFull),
        }
    }

    fn finalize(self) -> postcard::Result<()> {
        Ok(())
    }
}

/// Whether `payload`, which decoded to `message` with no byte left over, is exactly its
/// encoding: postcard's decoder also takes varints that are not in their shortest form
/// (`88 00` for 8), which WIRE.md §3 makes invalid, so that every message has one encoding.
/// An encoding that matches the payload byte for byte as far as it goes is all of it:
/// postcard reads a message's bytes in order and no further than it needs, so it would
/// have stopped decoding at the encoding's end, and nothing followed the message.
fn canonical<T: Serialize>(message: &T, payload: &[u8]) -> bool {
    postcard::serialize_with_flavor(
        message,
        SameBytes {
            expected: payload,
            at: 0,
        },
    )
    .is_ok()
}

/// Whether no byte of `payload` at or above 0x80 is followed by 0x00: for a type whose
/// bytes at or above 0x80 all continue varints ([`Channel::VARINTS_ONLY`]), whether every
/// varint is in its shortest form.
/// Never inlined: one small loop, called once per frame.
#[inline(never)]
fn shortest_varints(payload: &[u8]) -> bool {
    let mut continued = false;
    for &byte in payload {
        if continued && byte == 0 {
            return false;
        }
        continued = byte >= 0x80;
    }
    true
}

/// Whether `payload` is `message`'s one encoding: by a scan where the type allows it
/// ([`Channel::VARINTS_ONLY`]), else by serializing it again.
fn one_encoding<T: Serialize + Channel>(message: &T, payload: &[u8]) -> bool {
    if T::VARINTS_ONLY {
        shortest_varints(payload)
    } else {
        canonical(message, payload)
    }
}

/// A streaming decoder of frames carrying messages of type `T`.
pub struct Decoder<T> {
    buf: [u8; MAX_ENCODED_BODY_LEN],
    len: usize,
    /// Set after an overflow: bytes are dropped until the next delimiter.
    discarding: bool,
    stats: DecoderStats,
    _message: PhantomData<fn() -> T>,
}

impl<T> Default for Decoder<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T> Decoder<T> {
    /// An empty decoder.
    pub const fn new() -> Self {
        Decoder {
            buf: [0; MAX_ENCODED_BODY_LEN],
            len: 0,
            discarding: false,
            stats: DecoderStats {
                bytes: 0,
                frames: 0,
                cobs_errors: 0,
                short_frames: 0,
                crc_errors: 0,
                payload_errors: 0,
                overlong_frames: 0,
            },
            _message: PhantomData,
        }
    }

    /// The counters.
    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Drops a partly received frame (for example after the link was reopened).
    pub fn reset(&mut self) {
        self.len = 0;
        self.discarding = false;
    }
}

impl<T: DeserializeOwned + Serialize + Channel> Decoder<T> {
    /// Feeds bytes until a frame ends or the input is used up.
    pub fn feed<'a>(&mut self, input: &'a [u8]) -> Feed<'a, T> {
        for (i, &byte) in input.iter().enumerate() {
            self.stats.bytes = self.stats.bytes.wrapping_add(1);
            let rest = &input[i + 1..];
            if byte == DELIMITER {
                if self.discarding {
                    self.discarding = false;
                    continue;
                }
                let len = core::mem::replace(&mut self.len, 0);
                if len == 0 {
                    continue;
                }
                return match self.finish(len) {
                    Ok(message) => Feed::Message { message, rest },
                    Err(error) => Feed::Error { error, rest },
                };
            }
            if self.discarding {
                continue;
            }
            if self.len == self.buf.len() {
                self.len = 0;
                self.discarding = true;
                self.stats.overlong_frames += 1;
                return Feed::Error {
                    error: DecodeError::FrameTooLong,
                    rest,
                };
            }
            self.buf[self.len] = byte;
            self.len += 1;
        }
        Feed::Consumed
    }

    /// Decodes the `len` bytes gathered before a delimiter.
    fn finish(&mut self, len: usize) -> Result<T, DecodeError> {
        let body = &mut self.buf[..len];
        let Ok(n) = cobs::decode_in_place(body) else {
            self.stats.cobs_errors += 1;
            return Err(DecodeError::Cobs);
        };
        if n <= CRC_LEN {
            self.stats.short_frames += 1;
            return Err(DecodeError::TooShort);
        }
        let (payload, crc) = body[..n].split_at(n - CRC_LEN);
        let sent = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
        if frame_check(T::LINK_BYTE, payload) != sent {
            self.stats.crc_errors += 1;
            return Err(DecodeError::Crc);
        }
        // A complete message followed by unread bytes means the sender's layout differs:
        // refuse it rather than guess; so is one in another than its shortest encoding.
        match postcard::take_from_bytes::<T>(payload) {
            Ok((message, [])) if one_encoding(&message, payload) => {
                self.stats.frames += 1;
                Ok(message)
            }
            _ => {
                self.stats.payload_errors += 1;
                Err(DecodeError::Payload)
            }
        }
    }
}
