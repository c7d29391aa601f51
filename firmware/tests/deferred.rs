//! Deferred framing (`Controller::set_deferred_framing`): the step only queues its messages
//! and the board frames them between ticks (`Controller::frame_pending`, or a piece at a
//! time, `Controller::frame_piece`). Framed before the next tick, the device's byte stream
//! is the one of framing in the step, byte for byte; framed more slowly, nothing is lost
//! or reordered and `seq` has no gap.

mod common;

use common::{HELLO, Rig, command_heavy};
use kneexo_firmware::{Board, Controller, HostBoard};
use kneexo_protocol::decoder::{Decoder, Feed};
use kneexo_protocol::{Command, DeviceToHost, HostToDevice, Mode, frame};

fn decode(wire: &[u8]) -> Vec<DeviceToHost> {
    let mut decoder = Decoder::<DeviceToHost>::new();
    let mut got = Vec::new();
    let mut input = wire;
    loop {
        match decoder.feed(input) {
            Feed::Consumed => return got,
            Feed::Message { message, rest } => {
                got.push(message);
                input = rest;
            }
            Feed::Error { error, .. } => panic!("bad frame: {error:?}"),
        }
    }
}

fn gapless(got: &[DeviceToHost]) -> bool {
    got.windows(2).all(|w| w[1].seq == w[0].seq.wrapping_add(1))
}

#[test]
fn deferred_framing_sends_the_same_bytes_over_a_command_heavy_sequence() {
    let mut in_step = Rig::new();
    command_heavy(&mut in_step);
    let mut deferred = Rig::new();
    deferred.defer_framing(usize::MAX);
    command_heavy(&mut deferred);
    let got = decode(&in_step.wire);
    let answers = got.iter().filter(|m| m.message.request_id().is_some());
    assert!(answers.count() > 80, "the sequence is answered");
    assert!(in_step.events().len() > 20, "{:?}", in_step.events());
    assert!(in_step.wire == deferred.wire, "the byte streams differ");
}

#[test]
fn framing_piece_by_piece_sends_the_same_bytes_over_a_command_heavy_sequence() {
    let mut in_step = Rig::new();
    command_heavy(&mut in_step);
    let mut pieces = Rig::new();
    pieces.defer_framing_in_pieces(usize::MAX);
    command_heavy(&mut pieces);
    assert!(in_step.wire == pieces.wire, "the byte streams differ");
}

/// `Controller::next_piece_converts`, which the board schedules the converting piece by,
/// names one piece per telemetry frame: its first.
#[test]
fn one_piece_of_each_telemetry_frame_converts() {
    let mut pieces = Rig::new();
    pieces.defer_framing_in_pieces(usize::MAX);
    command_heavy(&mut pieces);
    let frames = pieces.telemetry().len() as u64;
    assert!(frames > 100, "{frames} telemetry frames");
    assert_eq!(pieces.converting_pieces, frames);
}

#[test]
fn framing_a_few_pieces_a_tick_keeps_every_message_in_order() {
    let mut in_step = Rig::new();
    command_heavy(&mut in_step);
    let mut slow = Rig::new();
    // A telemetry frame takes 10 pieces or more: less than one frame a tick.
    slow.defer_framing_in_pieces(4);
    command_heavy(&mut slow);
    assert_paced_in_order(&slow, &in_step);
}

#[test]
fn framing_one_message_a_tick_keeps_every_message_in_order() {
    let mut in_step = Rig::new();
    command_heavy(&mut in_step);
    let mut slow = Rig::new();
    slow.defer_framing(1);
    command_heavy(&mut slow);
    assert_paced_in_order(&slow, &in_step);
}

#[test]
fn under_deferred_framing_the_step_frames_nothing() {
    let mut board = HostBoard::new();
    let mut ctl = Controller::new(
        HostBoard::KIND,
        common::CAL,
        kneexo_protocol::StoredCalibration::Valid(kneexo_protocol::CalibrationRecord::NOMINAL),
    );
    ctl.set_deferred_framing(true);
    board.set_sample(common::Si::SEATED_AMBIENT.sample());
    assert_eq!(
        ctl.pending_tx(),
        [0x00],
        "the boot delimiter waits from the start"
    );
    ctl.consume_tx(1);
    let mut wire = Vec::new();
    for (i, command) in [HELLO, Command::SetMode(Mode::Bench), Command::Arm]
        .into_iter()
        .enumerate()
    {
        let mut buf = [0u8; frame::MAX_FRAME_LEN];
        let request = HostToDevice {
            request_id: i as u16,
            command,
        };
        let n = frame::encode(&request, &mut buf).unwrap();
        board.wait_tick();
        let now = board.now_us();
        ctl.handle_rx(now, &buf[..n]);
        assert!(ctl.pending_tx().is_empty(), "handle_rx framed");
        ctl.step(now, &board.read_sensors());
        assert!(ctl.pending_tx().is_empty(), "step framed");
        assert!(
            ctl.queued_messages() >= 2,
            "the tick's telemetry and answer"
        );
        while ctl.frame_pending() {
            assert!(!ctl.pending_tx().is_empty());
        }
        assert_eq!(ctl.queued_messages(), 0);
        while !ctl.pending_tx().is_empty() {
            let chunk = ctl.pending_tx().to_vec();
            ctl.consume_tx(chunk.len());
            wire.extend(chunk);
        }
    }
    let got = decode(&wire);
    assert!(gapless(&got) && got[0].seq == 0);
    assert_eq!(
        got.iter()
            .filter_map(|m| m.message.request_id())
            .collect::<Vec<_>>(),
        [0, 1, 2]
    );
    assert!(ctl.armed());
}

/// `slow`, framed less than a tick's output a tick, sent every message of `in_step` in
/// order with no gap and nothing dropped: the same events and answers, less telemetry.
fn assert_paced_in_order(slow: &Rig, in_step: &Rig) {
    let got = decode(&slow.wire);
    assert!(gapless(&got), "a gap in seq");
    assert_eq!(slow.last_telemetry().link.tx_dropped, 0);
    assert_eq!(slow.events(), in_step.events());
    assert_eq!(slow.answers(), in_step.answers());
    assert!(
        slow.telemetry().len() < in_step.telemetry().len(),
        "paced by the framing"
    );
}
