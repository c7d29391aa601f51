//! The streaming decoder's counters, one of each kind of rejected frame, and `reset`
//! dropping a half-received frame.

mod common;

use common::frame_of;
use kneexo_protocol::frame::MAX_FRAME_LEN;
use kneexo_protocol::{Channel, DeviceToHost, HostToDevice};
use kneexo_protocol::{DecodeError, Decoder, Feed};

/// Request id 8, Heartbeat: a valid host frame.
const HEARTBEAT: [u8; 2] = [0x08, 0x01];

/// Everything the decoder yields for `wire`, in order.
fn decode_all(decoder: &mut Decoder<HostToDevice>, wire: &[u8]) -> Vec<Result<(), DecodeError>> {
    let mut out = Vec::new();
    let mut rest = wire;
    loop {
        match decoder.feed(rest) {
            Feed::Message { rest: r, .. } => {
                out.push(Ok(()));
                rest = r;
            }
            Feed::Error { error, rest: r } => {
                out.push(Err(error));
                rest = r;
            }
            Feed::Consumed => return out,
        }
    }
}

#[test]
fn each_rejected_frame_is_counted_under_its_own_kind_and_each_good_one_once() {
    let mut wire = Vec::new();
    wire.extend(frame_of(HostToDevice::LINK_BYTE, &HEARTBEAT));
    // Longer than any frame: rejected when the buffer is full, the rest discarded up to
    // the delimiter.
    wire.extend(std::iter::repeat_n(0x01, MAX_FRAME_LEN + 10));
    wire.push(0);
    // A COBS code that promises four more bytes before the delimiter, and gets one.
    wire.extend([0x05, 0x01, 0x00]);
    // Valid COBS of three bytes: shorter than the CRC.
    wire.extend([0x04, 0x01, 0x02, 0x03, 0x00]);
    // A device frame on the host's link: its CRC does not match this direction's.
    wire.extend(frame_of(DeviceToHost::LINK_BYTE, &HEARTBEAT));
    // A good CRC around a request id that is not in its shortest form.
    wire.extend(frame_of(HostToDevice::LINK_BYTE, &[0x88, 0x00, 0x01]));
    wire.extend(frame_of(HostToDevice::LINK_BYTE, &HEARTBEAT));

    let mut decoder = Decoder::<HostToDevice>::new();
    let yielded = decode_all(&mut decoder, &wire);
    assert_eq!(
        yielded,
        vec![
            Ok(()),
            Err(DecodeError::FrameTooLong),
            Err(DecodeError::Cobs),
            Err(DecodeError::TooShort),
            Err(DecodeError::Crc),
            Err(DecodeError::Payload),
            Ok(()),
        ]
    );
    let s = decoder.stats();
    assert_eq!(s.frames, 2);
    assert_eq!(s.overlong_frames, 1);
    assert_eq!(s.cobs_errors, 1);
    assert_eq!(s.short_frames, 1);
    assert_eq!(s.crc_errors, 1);
    assert_eq!(s.payload_errors, 1);
    assert_eq!(s.bytes, wire.len() as u32);
    let kinds = s.rx_errors();
    assert_eq!(
        (
            kinds.too_long,
            kinds.cobs,
            kinds.too_short,
            kinds.crc,
            kinds.payload
        ),
        (1, 1, 1, 1, 1)
    );
}

#[test]
fn reset_drops_a_half_received_frame() {
    let good = frame_of(HostToDevice::LINK_BYTE, &HEARTBEAT);
    let half = &good[..good.len() / 2];

    let mut decoder = Decoder::<HostToDevice>::new();
    assert!(decode_all(&mut decoder, half).is_empty());
    decoder.reset();
    assert_eq!(decode_all(&mut decoder, &good), vec![Ok(())]);

    // Without the reset the two run together into one frame that is not valid.
    let mut decoder = Decoder::<HostToDevice>::new();
    assert!(decode_all(&mut decoder, half).is_empty());
    let merged = decode_all(&mut decoder, &good);
    assert_eq!(merged.len(), 1);
    assert!(merged[0].is_err(), "{merged:?}");
}
