//! Property tests of the codec: every message round-trips, and a damaged byte stream never
//! panics the decoder, never yields a message that was not sent, and yields every frame that
//! the damage left intact.

use kneexo_protocol::plant::{BoardToPlant, PlantToBoard};
use kneexo_protocol::sim::{SimReply, SimRequest};
use kneexo_protocol::{
    Channel, DecodeError, Decoder, DeviceToHost, Feed, HostToDevice,
    frame::{self, MAX_FRAME_LEN},
};
use proptest::prelude::*;
use serde::{Serialize, de::DeserializeOwned};

fn round_trip<T: Serialize + DeserializeOwned + Channel + PartialEq + core::fmt::Debug>(msg: &T) {
    let mut wire = [0u8; MAX_FRAME_LEN];
    let n = frame::encode(msg, &mut wire).expect("every message fits a frame");
    assert!(n <= MAX_FRAME_LEN);
    assert_eq!(wire[n - 1], 0, "a frame ends with its delimiter");
    assert!(
        !wire[..n - 1].contains(&0),
        "COBS leaves no 0x00 inside a frame"
    );
    let mut decoder = Decoder::<T>::new();
    match decoder.feed(&wire[..n]) {
        Feed::Message { message, rest } => {
            assert_eq!(&message, msg);
            assert!(rest.is_empty());
        }
        other => panic!("expected the message back, got {other:?}"),
    }
}

/// The frame of `msg` fed to every receiver of the six link directions: the receiver of its
/// own type gives it back; every other one rejects it as a CRC mismatch, counts it, and
/// yields nothing.
fn only_its_own_link_takes<T: Serialize + Channel>(msg: &T) {
    let mut wire = [0u8; MAX_FRAME_LEN];
    let n = frame::encode(msg, &mut wire).expect("every message fits a frame");
    let frame = &wire[..n];
    fn receive<R: DeserializeOwned + Serialize + Channel>(frame: &[u8]) -> (bool, u32) {
        let mut decoder = Decoder::<R>::new();
        let taken = match decoder.feed(frame) {
            Feed::Message { .. } => true,
            Feed::Error { error, .. } => {
                assert_eq!(error, DecodeError::Crc);
                false
            }
            Feed::Consumed => panic!("a whole frame was fed"),
        };
        (taken, decoder.stats().crc_errors)
    }
    let results = [
        (HostToDevice::LINK_BYTE, receive::<HostToDevice>(frame)),
        (DeviceToHost::LINK_BYTE, receive::<DeviceToHost>(frame)),
        (SimRequest::LINK_BYTE, receive::<SimRequest>(frame)),
        (SimReply::LINK_BYTE, receive::<SimReply>(frame)),
        (PlantToBoard::LINK_BYTE, receive::<PlantToBoard>(frame)),
        (BoardToPlant::LINK_BYTE, receive::<BoardToPlant>(frame)),
    ];
    for (link, (taken, crc_errors)) in results {
        let own = link == T::LINK_BYTE;
        assert_eq!(
            taken,
            own,
            "link {link:#04x} of a {:#04x} frame",
            T::LINK_BYTE
        );
        assert_eq!(crc_errors, u32::from(!own), "counted on link {link:#04x}");
    }
}

#[test]
fn the_six_link_bytes_differ() {
    let mut bytes = [
        HostToDevice::LINK_BYTE,
        DeviceToHost::LINK_BYTE,
        SimRequest::LINK_BYTE,
        SimReply::LINK_BYTE,
        PlantToBoard::LINK_BYTE,
        BoardToPlant::LINK_BYTE,
    ];
    bytes.sort_unstable();
    assert!(bytes.windows(2).all(|w| w[0] != w[1]), "{bytes:?}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    // Every message of every link is rejected and counted on every other link.
    #[test]
    fn a_host_message_is_taken_on_the_device_link_towards_the_device_only(m: HostToDevice) {
        only_its_own_link_takes(&m);
    }

    #[test]
    fn a_device_message_is_taken_on_the_device_link_towards_the_host_only(m: DeviceToHost) {
        only_its_own_link_takes(&m);
    }

    #[test]
    fn a_simulator_request_is_taken_by_the_simulator_only(m: SimRequest) {
        only_its_own_link_takes(&m);
    }

    #[test]
    fn a_simulator_reply_is_taken_by_the_harness_only(m: SimReply) {
        only_its_own_link_takes(&m);
    }

    #[test]
    fn plant_link_messages_are_taken_in_their_own_direction_only(
        down: PlantToBoard,
        up: BoardToPlant,
    ) {
        only_its_own_link_takes(&down);
        only_its_own_link_takes(&up);
    }

    #[test]
    fn host_messages_round_trip(msg: HostToDevice) { round_trip(&msg); }

    #[test]
    fn device_messages_round_trip(msg: DeviceToHost) { round_trip(&msg); }

    #[test]
    fn sim_channel_round_trips(req: SimRequest, reply: SimReply) {
        round_trip(&req);
        round_trip(&reply);
    }

    #[test]
    fn plant_link_round_trips(down: PlantToBoard, up: BoardToPlant) {
        round_trip(&down);
        round_trip(&up);
    }

    #[test]
    fn arbitrary_bytes_never_panic_and_the_decoder_stays_bounded(
        chunks in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..300), 0..8)
    ) {
        let mut decoder = Decoder::<DeviceToHost>::new();
        for chunk in &chunks {
            let mut input = chunk.as_slice();
            loop {
                match decoder.feed(input) {
                    Feed::Consumed => break,
                    Feed::Message { rest, .. } | Feed::Error { rest, .. } => input = rest,
                }
            }
        }
        let total: usize = chunks.iter().map(Vec::len).sum();
        prop_assert_eq!(decoder.stats().bytes as usize, total);
    }
}

/// One impairment of the byte stream.
#[derive(Debug, Clone)]
enum Damage {
    /// Flip one bit of the byte at this position (modulo the stream length).
    FlipBit { at: usize, bit: u8 },
    /// Remove the byte.
    Drop { at: usize },
    /// Insert a byte before the position.
    Insert { at: usize, byte: u8 },
    /// Repeat `len` bytes starting at the position.
    Duplicate { at: usize, len: usize },
    /// Cut the stream short, keeping this share (per mille) of it.
    Truncate { keep_per_mille: u16 },
}

fn damage() -> impl Strategy<Value = Damage> {
    prop_oneof![
        (any::<usize>(), 0u8..8).prop_map(|(at, bit)| Damage::FlipBit { at, bit }),
        any::<usize>().prop_map(|at| Damage::Drop { at }),
        (any::<usize>(), any::<u8>()).prop_map(|(at, byte)| Damage::Insert { at, byte }),
        (any::<usize>(), 1usize..80).prop_map(|(at, len)| Damage::Duplicate { at, len }),
        (0u16..1000).prop_map(|keep_per_mille| Damage::Truncate { keep_per_mille }),
    ]
}

/// A byte of the damaged stream: its value and, if it is an untouched original, which frame
/// it came from.
#[derive(Clone, Copy)]
struct Byte {
    value: u8,
    origin: Option<usize>,
}

fn apply(stream: &mut Vec<Byte>, d: &Damage) {
    if stream.is_empty() {
        return;
    }
    let len = stream.len();
    match *d {
        Damage::FlipBit { at, bit } => {
            let b = &mut stream[at % len];
            b.value ^= 1 << bit;
            b.origin = None;
        }
        Damage::Drop { at } => {
            stream.remove(at % len);
        }
        Damage::Insert { at, byte } => stream.insert(
            at % (len + 1),
            Byte {
                value: byte,
                origin: None,
            },
        ),
        Damage::Duplicate { at, len: n } => {
            let at = at % len;
            let end = (at + n).min(len);
            let copy: Vec<Byte> = stream[at..end]
                .iter()
                .map(|b| Byte {
                    value: b.value,
                    origin: None,
                })
                .collect();
            stream.splice(end..end, copy);
        }
        Damage::Truncate { keep_per_mille } => {
            stream.truncate(len * keep_per_mille as usize / 1000);
        }
    }
}

/// Frames that survive: all their original bytes present, unmodified, contiguous, ending in
/// their delimiter, and preceded by an intact delimiter (or the start of the stream).
fn intact_frames(stream: &[Byte], frame_lens: &[usize]) -> Vec<usize> {
    let mut intact = Vec::new();
    for (idx, &flen) in frame_lens.iter().enumerate() {
        let Some(start) = stream.iter().position(|b| b.origin == Some(idx)) else {
            continue;
        };
        let run = &stream[start..];
        if run.len() < flen || !run[..flen].iter().all(|b| b.origin == Some(idx)) {
            continue;
        }
        // No second copy of an original byte of this frame elsewhere (cannot happen: copies
        // lose their origin), and the byte before is a delimiter.
        let preceded_ok = start == 0 || stream[start - 1].value == 0;
        if preceded_ok {
            intact.push(idx);
        }
    }
    intact
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(768))]

    #[test]
    fn damaged_streams_yield_only_sent_frames_and_all_intact_ones(
        messages in proptest::collection::vec(any::<DeviceToHost>(), 1..12),
        damages in proptest::collection::vec(damage(), 0..6),
        chunk in 1usize..70,
    ) {
        let mut stream = Vec::new();
        let mut frame_lens = Vec::new();
        for (idx, msg) in messages.iter().enumerate() {
            let mut wire = [0u8; MAX_FRAME_LEN];
            let n = frame::encode(msg, &mut wire).unwrap();
            frame_lens.push(n);
            stream.extend(wire[..n].iter().map(|&value| Byte { value, origin: Some(idx) }));
        }
        for d in &damages {
            apply(&mut stream, d);
        }
        let expected = intact_frames(&stream, &frame_lens);
        let bytes: Vec<u8> = stream.iter().map(|b| b.value).collect();

        let mut decoder = Decoder::<DeviceToHost>::new();
        let mut got = Vec::new();
        for piece in bytes.chunks(chunk) {
            let mut input = piece;
            loop {
                match decoder.feed(input) {
                    Feed::Consumed => break,
                    Feed::Message { message, rest } => { got.push(message); input = rest; }
                    Feed::Error { rest, .. } => input = rest,
                }
            }
        }
        for m in &got {
            prop_assert!(messages.contains(m), "decoded a message that was never sent: {m:?}");
        }
        // Every intact frame comes out, in order (as a subsequence of what was decoded).
        let mut it = got.iter();
        for idx in expected {
            prop_assert!(it.any(|m| *m == messages[idx]), "intact frame {idx} was lost");
        }
        prop_assert_eq!(decoder.stats().frames as usize, got.len());
    }
}

/// What the device's decoder does with `payload` framed on the host's link: whether it
/// takes it.
fn device_takes(payload: &[u8]) -> bool {
    let mut body = payload.to_vec();
    body.extend_from_slice(&frame::frame_check(HostToDevice::LINK_BYTE, payload).to_le_bytes());
    let mut wire = vec![0u8; cobs::max_encoding_length(body.len())];
    let n = cobs::encode(&body, &mut wire);
    wire.truncate(n);
    wire.push(0);
    matches!(
        Decoder::<HostToDevice>::new().feed(&wire),
        Feed::Message { .. }
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2_000))]

    /// The host's commands are checked for their one encoding by a byte scan
    /// (`Channel::VARINTS_ONLY`): the device takes a payload exactly when postcard decodes
    /// all of it and the message serialized again gives the same bytes — for encoded
    /// commands, for the same with one byte lengthened into a two-byte varint (`b | 0x80`,
    /// `00`), and for bytes at random.
    #[test]
    fn the_device_takes_a_command_exactly_in_its_one_encoding(
        m: HostToDevice,
        at in any::<prop::sample::Index>(),
        lengthen: bool,
        noise in prop::collection::vec(any::<u8>(), 1..12),
        random: bool,
    ) {
        let mut payload = postcard::to_allocvec(&m).unwrap();
        if lengthen {
            let i = at.index(payload.len());
            payload[i] |= 0x80;
            payload.insert(i + 1, 0x00);
        }
        if random {
            payload = noise;
        }
        let one_encoding = match postcard::take_from_bytes::<HostToDevice>(&payload) {
            Ok((message, [])) => postcard::to_allocvec(&message).unwrap() == payload,
            _ => false,
        };
        prop_assert_eq!(device_takes(&payload), one_encoding, "{:02x?}", payload);
        if !lengthen && !random {
            prop_assert!(one_encoding);
        }
    }
}

/// A device message framed piece by piece ([`frame::RingFrame`], as the board frames
/// between control ticks) from `start` in a ring, sealed `chunk` bytes a call: the one-go
/// frame byte for byte, nothing written outside it, and the number of calls as documented.
fn framed_piece_by_piece(msg: DeviceToHost, start: u8, chunk: usize) -> Result<(), TestCaseError> {
    let mut wire = [0u8; MAX_FRAME_LEN];
    let n = frame::encode(&msg, &mut wire).expect("every message fits a frame");
    let mut ring = [0xa5u8; frame::RING_LEN];
    let mut building = frame::RingFrame::begin(start, MAX_FRAME_LEN, DeviceToHost::LINK_BYTE);
    for k in 0..msg.pieces() {
        msg.append_piece(k, &mut building, &mut ring)
            .expect("every piece fits");
    }
    let payload = building.payload_len();
    prop_assert_eq!(payload + frame::CRC_LEN + 2, n);
    let mut calls = 0;
    let len = loop {
        calls += 1;
        if let Some(len) = building
            .seal(&mut ring, chunk)
            .expect("a body needs one COBS overhead byte")
        {
            break len;
        }
    };
    prop_assert_eq!(len, n);
    let at = |i: usize| ring[(start as usize + i) % frame::RING_LEN];
    let got: Vec<u8> = (0..n).map(at).collect();
    prop_assert_eq!(&got[..], &wire[..n]);
    prop_assert!(
        (n..frame::RING_LEN).all(|i| at(i) == 0xa5),
        "a byte outside the frame was written"
    );
    // Each call takes up to `chunk` bytes, of the payload for the CRC (the last of them
    // writes the CRC), then of the body for COBS.
    let body = payload + frame::CRC_LEN;
    prop_assert_eq!(calls, payload.div_ceil(chunk).max(1) + body.div_ceil(chunk));
    Ok(())
}

#[test]
fn a_device_message_framed_piece_by_piece_is_its_frame() {
    // The strategy of a device message with two more values nests deeper than a test
    // thread's stack allows in a debug build: run it on a thread of its own.
    std::thread::Builder::new()
        .stack_size(64 << 20)
        .spawn(|| {
            let mut runner =
                proptest::test_runner::TestRunner::new(ProptestConfig::with_cases(768));
            let strategy = (any::<DeviceToHost>(), any::<u8>(), 1usize..100);
            if let Err(e) = runner.run(&strategy, |(msg, start, chunk)| {
                framed_piece_by_piece(msg, start, chunk)
            }) {
                panic!("{e}");
            }
        })
        .expect("a test thread")
        .join()
        .expect("no failure");
}
