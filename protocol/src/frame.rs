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

/// The CRC-32C of bytes, the plain check (its value over `123456789` is `0xE3069283`).
pub fn checksum(bytes: &[u8]) -> u32 {
    CRC32C.checksum(bytes)
}

/// The link and direction a message type travels on: a byte that the CRC of every frame of
/// that type covers but no frame carries (WIRE.md §2, in the spirit of MAVLink's
/// CRC_EXTRA). A frame is then valid only where it was meant to go: one sent on another
/// link, or the other way, fails the receiver's CRC check like a damaged frame (with
/// probability 1 − 2⁻³²) instead of decoding as a message of the receiver's type.
pub trait Channel {
    /// The link byte (WIRE.md §1).
    const LINK_BYTE: u8;
    /// Every byte of 0x80 or above in a valid payload of this type continues a varint: the
    /// type has no raw byte that can reach 0x80 (no `u8` beyond 127, no float). A payload
    /// of it is then in its one encoding exactly when no such byte is followed by 0x00
    /// (a varint's last byte is 0x00 only when it is not in its shortest form), which the
    /// decoder checks with a scan instead of serializing the message again (on the
    /// ATmega2560 the second serializer would cost ≈ 7 KB of flash and its time in the
    /// tick). `false`: the decoder compares the payload with the message serialized again.
    const VARINTS_ONLY: bool = false;
}

/// The frame check of a payload on the link `link_byte`: CRC-32C over the link byte, then
/// the payload. Never inlined: one copy of the table loop, and on AVR a firmware's long
/// control function stays within the reach of relative branches.
#[inline(never)]
pub fn frame_check(link_byte: u8, payload: &[u8]) -> u32 {
    let mut digest = CRC32C.digest();
    digest.update(&[link_byte]);
    digest.update(payload);
    digest.finalize()
}

/// Serializes `message` and frames it into `out`; returns the number of bytes written,
/// delimiter included.
///
/// The frame is built in place, without a buffer of its own: postcard writes the payload
/// at `out[1..]`, the CRC follows it, and COBS replaces each 0x00 of the body by its code
/// where it stands (a body of at most [`MAX_BODY_LEN`] < 254 bytes grows by exactly its
/// one overhead byte, `out[0]`); on the ATmega2560 this is several times faster than a
/// separate body buffer and `cobs::try_encode` (firmware/README.md, "Step time").
pub fn encode<T: Serialize + Channel>(message: &T, out: &mut [u8]) -> Result<usize, EncodeError> {
    let room = out.len().min(MAX_FRAME_LEN);
    let payload_len = match out.get_mut(1..room.saturating_sub(CRC_LEN + 1)) {
        Some(window) => match postcard::to_slice(message, window) {
            Ok(payload) => payload.len(),
            Err(_) => return Err(too_long_or_small(message, room)),
        },
        None => return Err(too_long_or_small(message, room)),
    };
    let body_len = payload_len + CRC_LEN;
    let crc = frame_check(T::LINK_BYTE, &out[1..=payload_len]).to_le_bytes();
    out[1 + payload_len..=body_len].copy_from_slice(&crc);
    cobs_in_place(out, body_len)
}

/// Why a message did not fit `room` bytes (at most [`MAX_FRAME_LEN`]): its payload is
/// longer than [`MAX_PAYLOAD_LEN`], or else the room is too small. Only on failure.
fn too_long_or_small<T: Serialize>(message: &T, room: usize) -> EncodeError {
    if room >= MAX_FRAME_LEN || postcard::to_slice(message, &mut [0u8; MAX_PAYLOAD_LEN]).is_err() {
        EncodeError::PayloadTooLong
    } else {
        EncodeError::BufferTooSmall
    }
}

/// Serializes `message` and frames it into a 256-byte ring from index `start` on, wrapping
/// past its end, if the frame takes at most `room` bytes; returns its length, delimiter
/// included. Bytes past the frame, up to `room`, may be overwritten also when it does not
/// fit. The same bytes as [`encode`], built the same way in place, with `u8` indices that
/// wrap for free: no buffer, no copy, no bounds checks (a transmit ring of 256 bytes
/// frames straight into its free room). It is [`RingFrame`] in one go.
///
/// Errors: [`EncodeError::PayloadTooLong`] if the payload exceeds [`MAX_PAYLOAD_LEN`] with
/// room for the longest frame, else [`EncodeError::BufferTooSmall`] if the frame does not fit.
pub fn encode_into_ring<T: Serialize + Channel>(
    message: &T,
    ring: &mut [u8; RING_LEN],
    start: u8,
    room: usize,
) -> Result<usize, EncodeError> {
    let mut frame = RingFrame::begin(start, room, T::LINK_BYTE);
    if frame.append(ring, message).is_err() {
        return Err(too_long_or_small(message, room));
    }
    loop {
        if let Some(len) = frame.seal(ring, RING_LEN)? {
            return Ok(len);
        }
    }
}

/// A frame built in a [`RING_LEN`]-byte ring a piece at a time, for a device that frames
/// in the idle time between control ticks and cannot spare one stretch long enough for a
/// whole frame (on the ATmega2560 postcard takes ≈ 350 µs for a telemetry payload, the CRC
/// ≈ 90 µs and COBS ≈ 80 µs: firmware/README.md, "Step time").
///
/// 1. [`RingFrame::begin`] at the frame's first ring index with the room it may take and
///    the link byte of the message's type ([`Channel::LINK_BYTE`]);
/// 2. [`RingFrame::append`] serializes each part of the payload in order. Postcard writes a
///    struct, a tuple or an enum's content as its fields one after the other, with nothing
///    between them, so the parts of a message appended in order are its payload byte for
///    byte (`DeviceToHost::append_piece` splits a telemetry frame so);
/// 3. [`RingFrame::seal`] computes the CRC, then COBS-encodes the body in place, at most a
///    given number of bytes a call, and returns the frame's length when it is complete.
///
/// The bytes are exactly [`encode_into_ring`]'s (it is this in one go). Nothing outside
/// the frame's room is written; the ring's other bytes may be read and sent meanwhile.
#[derive(Clone)]
pub struct RingFrame {
    /// Ring index of the frame's first byte (its first COBS code).
    start: u8,
    /// Payload bytes that may still be written.
    left: u8,
    /// Payload bytes written so far.
    payload_len: u8,
    /// Body bytes (payload, then CRC) passed through the CRC so far, then through COBS.
    done: u8,
    /// The CRC over the link byte and `payload[..done]` while it runs.
    crc: crc::Digest<'static, u32, CrcTable>,
    /// The CRC is written behind the payload; COBS runs.
    checked: bool,
    cobs: cobs::EncoderState,
    /// The frame's room (at most [`MAX_FRAME_LEN`]), for the error of a payload too long.
    room: u8,
}

impl RingFrame {
    /// A frame to be built from ring index `start` on, in at most `room` bytes, checked
    /// for the link `link_byte`.
    pub fn begin(start: u8, room: usize, link_byte: u8) -> RingFrame {
        let room = room.min(MAX_FRAME_LEN);
        let mut crc = CRC32C.digest();
        crc.update(&[link_byte]);
        RingFrame {
            start,
            left: room.saturating_sub(CRC_LEN + 2) as u8,
            payload_len: 0,
            done: 0,
            crc,
            checked: false,
            cobs: cobs::EncoderState::default(),
            room: room as u8,
        }
    }

    /// Serializes `part` behind the payload written so far.
    ///
    /// Errors: if it does not fit, [`EncodeError::PayloadTooLong`] when the room is the
    /// longest frame's (the payload would exceed [`MAX_PAYLOAD_LEN`]), else
    /// [`EncodeError::BufferTooSmall`] (whether a larger room would do is not worked out:
    /// [`encode_into_ring`] does that for a whole message).
    pub fn append<T: Serialize + ?Sized>(
        &mut self,
        ring: &mut [u8; RING_LEN],
        part: &T,
    ) -> Result<(), EncodeError> {
        let writer = RingWriter {
            ring,
            at: self.start.wrapping_add(1).wrapping_add(self.payload_len),
            left: self.left,
        };
        match postcard::serialize_with_flavor(part, writer) {
            Ok((_, left)) => {
                self.payload_len += self.left - left;
                self.left = left;
                Ok(())
            }
            // With the room of the longest frame, only a payload too long fails.
            Err(_) if self.room as usize >= MAX_FRAME_LEN => Err(EncodeError::PayloadTooLong),
            Err(_) => Err(EncodeError::BufferTooSmall),
        }
    }

    /// The payload bytes appended so far.
    pub fn payload_len(&self) -> usize {
        self.payload_len as usize
    }

    /// Ends the payload (the first call) and works on the body: the CRC over the link byte
    /// and the payload, written behind it (the call that finishes the CRC does only that),
    /// then COBS in place and the delimiter, at most
    /// `max_bytes` body bytes a call (at least one). Returns the frame's length, delimiter
    /// included, once it is complete, `None` while work remains.
    ///
    /// Errors: [`EncodeError::PayloadTooLong`] if a body ever had the 254-byte run that
    /// needs a second COBS overhead byte (never within [`MAX_BODY_LEN`]).
    pub fn seal(
        &mut self,
        ring: &mut [u8; RING_LEN],
        max_bytes: usize,
    ) -> Result<Option<usize>, EncodeError> {
        let max_bytes = max_bytes.clamp(1, RING_LEN) as u16;
        let first = self.start.wrapping_add(1);
        if !self.checked {
            let to = (self.done as u16 + max_bytes).min(self.payload_len as u16) as u8;
            let from = first.wrapping_add(self.done) as usize;
            let n = (to - self.done) as usize;
            if from + n <= RING_LEN {
                self.crc.update(&ring[from..from + n]);
            } else {
                self.crc.update(&ring[from..]);
                self.crc.update(&ring[..from + n - RING_LEN]);
            }
            self.done = to;
            if to < self.payload_len {
                return Ok(None);
            }
            let crc = self.crc.clone().finalize().to_le_bytes();
            let mut at = first.wrapping_add(self.payload_len);
            for b in crc {
                ring[at as usize] = b;
                at = at.wrapping_add(1);
            }
            self.checked = true;
            self.done = 0;
            return Ok(None);
        }
        let body_len = self.payload_len + CRC_LEN as u8;
        let pos = |i: u8| self.start.wrapping_add(i) as usize;
        let to = (self.done as u16 + max_bytes).min(body_len as u16) as u8;
        let mut next = first.wrapping_add(self.done);
        for _ in self.done..to {
            match self.cobs.push(ring[next as usize]) {
                cobs::PushResult::AddSingle(_) => {}
                cobs::PushResult::ModifyFromStartAndSkip((i, code)) => ring[pos(i as u8)] = code,
                cobs::PushResult::ModifyFromStartAndPushAndSkip(_) => {
                    return Err(EncodeError::PayloadTooLong);
                }
            }
            next = next.wrapping_add(1);
        }
        self.done = to;
        if to < body_len {
            return Ok(None);
        }
        let (i, code) = core::mem::take(&mut self.cobs).finalize();
        ring[pos(i as u8)] = code;
        ring[next as usize] = DELIMITER;
        Ok(Some(body_len as usize + 2))
    }
}

/// Length of the ring [`encode_into_ring`] frames into: its `u8` indices wrap at the end.
pub const RING_LEN: usize = 256;

/// Postcard's output into a [`RING_LEN`]-byte ring from `at` on, at most `left` bytes.
struct RingWriter<'a> {
    ring: &'a mut [u8; RING_LEN],
    at: u8,
    left: u8,
}

impl<'a> postcard::ser_flavors::Flavor for RingWriter<'a> {
    /// The ring back, and the bytes left unused.
    type Output = (&'a mut [u8; RING_LEN], u8);

    #[inline(always)]
    fn try_push(&mut self, byte: u8) -> postcard::Result<()> {
        if self.left == 0 {
            return Err(postcard::Error::SerializeBufferFull);
        }
        self.left -= 1;
        self.ring[self.at as usize] = byte;
        self.at = self.at.wrapping_add(1);
        Ok(())
    }

    fn finalize(self) -> postcard::Result<Self::Output> {
        Ok((self.ring, self.left))
    }
}

/// Byte positions of a frame being built, relative to its first byte: a `u8` is enough
/// (a frame is at most [`MAX_FRAME_LEN`] bytes) and keeps the arithmetic 8-bit on AVR.
trait Window {
    fn get(&self, i: u8) -> u8;
    fn set(&mut self, i: u8, byte: u8);
}

impl Window for [u8] {
    #[inline(always)]
    fn get(&self, i: u8) -> u8 {
        <[u8]>::get(self, i as usize).copied().unwrap_or(DELIMITER)
    }

    #[inline(always)]
    fn set(&mut self, i: u8, byte: u8) {
        if let Some(b) = self.get_mut(i as usize) {
            *b = byte;
        }
    }
}

/// COBS-encodes the body at positions `1..=body_len` of `frame` where it stands and puts the
/// delimiter after it; returns the frame's length. The `cobs` crate's encoder state decides
/// every code: a non-zero byte stays where it is (COBS moves the body one place on, into
/// the positions it already has), a 0x00 becomes the next code's place and the code of the
/// run before it is written to that run's place, position 0 first. A body of at most
/// [`MAX_BODY_LEN`] bytes never has the 254-byte run that would need a second overhead byte.
#[inline(always)]
fn cobs_in_place<W: Window + ?Sized>(frame: &mut W, body_len: usize) -> Result<usize, EncodeError> {
    let body_len = body_len as u8;
    let mut state = cobs::EncoderState::default();
    for i in 1..=body_len {
        match state.push(frame.get(i)) {
            cobs::PushResult::AddSingle(_) => {}
            cobs::PushResult::ModifyFromStartAndSkip((at, code)) => frame.set(at as u8, code),
            cobs::PushResult::ModifyFromStartAndPushAndSkip(_) => {
                return Err(EncodeError::PayloadTooLong);
            }
        }
    }
    let (at, code) = state.finalize();
    frame.set(at as u8, code);
    frame.set(body_len + 1, DELIMITER);
    Ok(body_len as usize + 2)
}

/// A frame held in a fixed buffer, for callers that want one by value.
#[derive(Clone, Copy)]
pub struct Frame {
    bytes: [u8; MAX_FRAME_LEN],
    len: u8,
}

impl Frame {
    /// Frames `message`.
    pub fn new<T: Serialize + Channel>(message: &T) -> Result<Frame, EncodeError> {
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
    use crate::{DeviceMessage, DeviceToHost, Event, EventKind};

    #[test]
    fn a_frame_by_value_holds_the_encoded_bytes_and_shows_them_in_hex() {
        for message in messages() {
            let mut bytes = [0u8; MAX_FRAME_LEN];
            let n = encode(&message, &mut bytes).unwrap();
            let frame = Frame::new(&message).unwrap();
            assert_eq!(frame.as_bytes(), &bytes[..n]);
            let hex: Vec<String> = bytes[..n].iter().map(|b| format!("{b:02x}")).collect();
            assert_eq!(format!("{frame:?}"), format!("Frame[{}]", hex.join(" ")));
        }
    }

    fn messages() -> Vec<DeviceToHost> {
        let mut messages = Vec::new();
        for seq in [0, 5, 300, u16::MAX] {
            messages.push(DeviceToHost {
                seq,
                message: DeviceMessage::Ack { request_id: 0 },
            });
            messages.push(DeviceToHost {
                seq,
                message: DeviceMessage::Pong {
                    request_id: 0x1234,
                    nonce: u32::MAX,
                },
            });
            messages.push(DeviceToHost {
                seq,
                message: DeviceMessage::Event(Event {
                    time_us: 1 << 40,
                    kind: EventKind::WatchdogExpired { silent_ms: 0 },
                }),
            });
        }
        messages
    }

    /// The frame of `encode` built the plain way: a body buffer, the CRC over the link byte
    /// and the payload, then `cobs::encode`.
    fn reference_frame(message: &DeviceToHost) -> Vec<u8> {
        let mut body = postcard::to_allocvec(message).unwrap();
        let mut covered = vec![DeviceToHost::LINK_BYTE];
        covered.extend_from_slice(&body);
        let crc = CRC32C.checksum(&covered);
        body.extend_from_slice(&crc.to_le_bytes());
        let mut frame = vec![0u8; cobs::max_encoding_length(body.len())];
        let n = cobs::encode(&body, &mut frame);
        frame.truncate(n);
        frame.push(DELIMITER);
        frame
    }

    #[test]
    fn encode_builds_the_frame_of_cobs_over_payload_and_crc() {
        for message in messages() {
            let mut out = [0xAAu8; MAX_FRAME_LEN];
            let n = encode(&message, &mut out).unwrap();
            assert_eq!(out[..n], reference_frame(&message)[..], "{message:?}");
        }
    }

    #[test]
    fn encode_into_ring_gives_the_same_bytes_at_every_start_also_across_the_wrap() {
        for message in messages() {
            let want = reference_frame(&message);
            for start in 0..=u8::MAX {
                let mut ring = [0x55u8; RING_LEN];
                let n = encode_into_ring(&message, &mut ring, start, want.len()).unwrap();
                let got: Vec<u8> = (0..n)
                    .map(|i| ring[start.wrapping_add(i as u8) as usize])
                    .collect();
                assert_eq!(got, want, "{message:?} at {start}");
                let untouched =
                    (n..RING_LEN).all(|i| ring[start.wrapping_add(i as u8) as usize] == 0x55);
                assert!(untouched, "nothing written past the frame");
            }
        }
    }

    #[test]
    fn encode_into_ring_with_more_room_than_the_frame_needs_gives_the_same_frame() {
        for message in messages() {
            let want = reference_frame(&message);
            for room in [want.len() + 1, MAX_FRAME_LEN, RING_LEN] {
                let mut ring = [0x55u8; RING_LEN];
                let n = encode_into_ring(&message, &mut ring, 200, room).unwrap();
                let got: Vec<u8> = (0..n)
                    .map(|i| ring[200u8.wrapping_add(i as u8) as usize])
                    .collect();
                assert_eq!(got, want, "{message:?} with room {room}");
            }
        }
    }

    #[test]
    fn a_frame_longer_than_the_room_is_refused() {
        for message in messages() {
            let len = reference_frame(&message).len();
            let mut ring = [0u8; RING_LEN];
            assert_eq!(
                encode_into_ring(&message, &mut ring, 250, len - 1),
                Err(EncodeError::BufferTooSmall)
            );
            let mut out = vec![0u8; len - 1];
            assert_eq!(encode(&message, &mut out), Err(EncodeError::BufferTooSmall));
        }
        // A byte slice of 80 bytes: a one-byte length and 80 bytes of payload.
        #[derive(serde::Serialize)]
        struct Long<'a>(&'a [u8]);
        impl Channel for Long<'_> {
            const LINK_BYTE: u8 = 0;
        }
        let long = Long(&[7u8; MAX_PAYLOAD_LEN][..]);
        let mut ring = [0u8; RING_LEN];
        assert_eq!(
            encode_into_ring(&long, &mut ring, 0, RING_LEN),
            Err(EncodeError::PayloadTooLong)
        );
        let mut out = [0u8; 2 * MAX_FRAME_LEN];
        assert_eq!(encode(&long, &mut out), Err(EncodeError::PayloadTooLong));
        assert_eq!(
            encode(&long, &mut out[..10]),
            Err(EncodeError::PayloadTooLong)
        );
    }

    #[test]
    fn a_part_that_does_not_fit_is_too_long_in_the_longest_room_else_the_room_is_too_small() {
        let ack = DeviceToHost {
            seq: 0,
            message: DeviceMessage::Ack { request_id: 0 },
        };
        let frame_len = reference_frame(&ack).len();
        let mut ring = [0u8; RING_LEN];
        let mut frame = RingFrame::begin(10, frame_len - 1, DeviceToHost::LINK_BYTE);
        assert_eq!(
            frame.append(&mut ring, &ack),
            Err(EncodeError::BufferTooSmall)
        );
        // In the longest room 80 one-byte parts fit, the payload's longest; an 81st does not.
        let mut frame = RingFrame::begin(10, RING_LEN, DeviceToHost::LINK_BYTE);
        for _ in 0..MAX_PAYLOAD_LEN {
            assert_eq!(frame.append(&mut ring, &7u8), Ok(()));
        }
        assert_eq!(frame.payload_len(), MAX_PAYLOAD_LEN);
        assert_eq!(
            frame.append(&mut ring, &7u8),
            Err(EncodeError::PayloadTooLong)
        );
    }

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
