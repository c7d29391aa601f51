//! Deferred framing (`Controller::set_deferred_framing`): the step only queues its messages
//! and the board frames them between ticks (`Controller::frame_pending`). Framed before
//! the next tick, the device's byte stream is the one of framing in the step, byte for
//! byte; framed more slowly, nothing is lost or reordered and `seq` has no gap.

mod common;

use common::{Rig, hold, ramp};
use kneexo_firmware::{Board, Controller, DEFAULT_CONFIG, HostBoard};
use kneexo_protocol::decoder::{Decoder, Feed};
use kneexo_protocol::handshake::Identity;
use kneexo_protocol::{Actuators, Command, DeviceToHost, HostToDevice, Mode, frame};

const HELLO: Command = Command::Hello {
    protocol_version: Identity::LOCAL.protocol_version,
    schema_id: Identity::LOCAL.schema_id,
};

/// A burst of requests in one tick's input, more than the answer hold takes.
fn burst(first_id: u16, n: u16) -> Vec<u8> {
    let mut bytes = Vec::new();
    for i in 0..n {
        let mut buf = [0u8; frame::MAX_FRAME_LEN];
        let len = frame::encode(
            &HostToDevice {
                request_id: first_id + i,
                command: Command::Ping { nonce: i as u32 },
            },
            &mut buf,
        )
        .unwrap();
        bytes.extend_from_slice(&buf[..len]);
    }
    bytes
}

/// Hello, configure (telemetry every tick), bench mode, arm, valve and pump commands,
/// pings, a burst, a refused command, an emergency stop and its clearing, a hello into an
/// armed session, assisted mode and a rise; ticks in between.
fn command_heavy(rig: &mut Rig) {
    let send_and_hold = |rig: &mut Rig, command: Command, ms: u32| {
        rig.send(command);
        hold(rig, ms);
    };
    hold(rig, 3);
    send_and_hold(rig, Command::Arm, 2);
    send_and_hold(rig, HELLO, 4);
    let mut config = DEFAULT_CONFIG;
    config.telemetry_period_ms = 1;
    send_and_hold(rig, Command::Configure(config), 3);
    send_and_hold(rig, Command::SetMode(Mode::Bench), 2);
    send_and_hold(rig, Command::Arm, 2);
    for i in 0..30u8 {
        let actuators = Actuators::from_bits(i & 0x1f)
            .unwrap()
            .with_pump(i % 3 == 0);
        send_and_hold(rig, Command::Bench { actuators }, 1 + u32::from(i % 4));
        send_and_hold(rig, Command::Ping { nonce: 1 << i }, 1);
    }
    let bytes = burst(5_000, 12);
    rig.push_bytes(&bytes);
    hold(rig, 20);
    send_and_hold(rig, Command::SetMode(Mode::Assisted), 2);
    send_and_hold(rig, Command::EmergencyStop, 3);
    send_and_hold(rig, Command::Arm, 2);
    send_and_hold(rig, Command::ClearFault, 3);
    send_and_hold(rig, Command::Disarm, 2);
    send_and_hold(rig, Command::SetMode(Mode::Assisted), 2);
    send_and_hold(rig, Command::Arm, 2);
    hold(rig, 1_200);
    send_and_hold(rig, HELLO, 3);
    send_and_hold(rig, Command::Arm, 1_500);
    config.telemetry_period_ms = 10;
    send_and_hold(rig, Command::Disarm, 2);
    send_and_hold(rig, Command::Configure(config), 2);
    send_and_hold(rig, Command::Arm, 3_000);
    ramp(rig, 0.0, 1_500);
    hold(rig, 500);
}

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
fn framing_one_message_a_tick_keeps_every_message_in_order() {
    let mut in_step = Rig::new();
    command_heavy(&mut in_step);
    let mut slow = Rig::new();
    slow.defer_framing(1);
    command_heavy(&mut slow);
    let got = decode(&slow.wire);
    assert!(gapless(&got), "a gap in seq");
    assert_eq!(slow.last_telemetry().link.tx_dropped, 0);
    assert_eq!(slow.events(), in_step.events());
    let answers = |rig: &Rig| {
        rig.inbox
            .iter()
            .filter(|m| m.message.request_id().is_some())
            .map(|m| m.message)
            .collect::<Vec<_>>()
    };
    assert_eq!(answers(&slow), answers(&in_step));
    assert!(
        slow.telemetry().len() < in_step.telemetry().len(),
        "paced by the framing"
    );
}

#[test]
fn under_deferred_framing_the_step_frames_nothing() {
    let mut board = HostBoard::new();
    let mut ctl = Controller::new(HostBoard::KIND, common::CAL);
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
