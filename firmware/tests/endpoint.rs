//! The protocol endpoint: handshake, answers, refusals, telemetry, sequence numbers, link
//! counters and the step timing report.

mod common;

use common::{Rig, hold};
use kneexo_firmware::{
    Board, CONTROL_PERIOD_US, CONTROL_RATE_HZ, Controller, DEFAULT_CONFIG, FIRMWARE_VERSION,
    HostBoard, run_tick,
};
use kneexo_protocol::handshake::Identity;
use kneexo_protocol::plant::SensorSample;
use kneexo_protocol::{
    Actuators, Board as BoardKind, Cause, Command, DeviceMessage, EventKind, Leg, Mode, NackReason,
    Phase,
};

fn hello(version_offset: u16) -> Command {
    Command::Hello {
        protocol_version: Identity::LOCAL.protocol_version + version_offset,
        schema_id: Identity::LOCAL.schema_id,
    }
}

#[test]
fn before_a_hello_every_command_is_refused_and_nothing_streams() {
    let mut rig = Rig::new();
    rig.keepalive = false;
    for command in [
        Command::Arm,
        Command::SetMode(Mode::Assisted),
        Command::Ping { nonce: 1 },
        Command::ClearFault,
    ] {
        rig.refused(command, NackReason::NotConnected);
    }
    let id = rig.send(Command::Heartbeat);
    hold(&mut rig, 100);
    assert_eq!(rig.answer(id), None, "heartbeats are never answered");
    assert!(rig.telemetry().is_empty());
    assert!(rig.events().is_empty());
    assert!(!rig.ctl.armed());
    assert!(rig.board.driven().is_safe());
}

#[test]
fn the_hello_reply_says_who_the_device_is() {
    let mut rig = Rig::new();
    let DeviceMessage::HelloReply(reply) = rig.request(hello(0)) else {
        panic!("no hello reply");
    };
    assert!(reply.accepted);
    assert_eq!(reply.protocol_version, Identity::LOCAL.protocol_version);
    assert_eq!(reply.schema_id, Identity::LOCAL.schema_id);
    assert_eq!(reply.board, BoardKind::HostSimulator);
    assert_eq!(reply.control_rate_hz, CONTROL_RATE_HZ);
    assert_eq!(reply.firmware_version, FIRMWARE_VERSION);
    assert_eq!(
        reply.reset_cause,
        kneexo_protocol::ResetCause::Unknown,
        "not set"
    );
    assert_eq!(rig.ctl.session(), kneexo_firmware::endpoint::Session::Open);
}

#[test]
fn the_hello_reply_reports_the_reset_cause_the_board_set() {
    use kneexo_protocol::ResetCause;
    let mut rig = Rig::new();
    rig.ctl.set_reset_cause(ResetCause::Watchdog);
    for (offset, accepted) in [(1, false), (0, true)] {
        let DeviceMessage::HelloReply(reply) = rig.request(hello(offset)) else {
            panic!("no hello reply");
        };
        assert_eq!(
            (reply.accepted, reply.reset_cause),
            (accepted, ResetCause::Watchdog)
        );
    }
}

#[test]
fn a_mismatched_hello_is_answered_and_refused() {
    let mut rig = Rig::new();
    let DeviceMessage::HelloReply(reply) = rig.request(hello(1)) else {
        panic!("no hello reply");
    };
    assert!(!reply.accepted);
    rig.refused(Command::Arm, NackReason::VersionMismatch);
    assert!(matches!(rig.request(hello(0)), DeviceMessage::HelloReply(r) if r.accepted));
    rig.ok(Command::Arm);
}

#[test]
fn a_new_hello_restarts_the_session_and_disarms() {
    let mut rig = Rig::armed(Mode::Assisted);
    assert!(rig.ctl.armed());
    rig.request(hello(0));
    assert!(!rig.ctl.armed());
    assert!(
        rig.events()
            .contains(&EventKind::ArmChanged { armed: false })
    );
    assert_eq!(rig.phases(), [Phase::Safe; 2]);
}

#[test]
fn telemetry_streams_at_the_period_with_gapless_seq() {
    let mut rig = Rig::connected();
    hold(&mut rig, 1_000);
    let t = rig.telemetry();
    assert!((99..=101).contains(&t.len()), "{}", t.len());
    assert!(t.windows(2).all(|w| w[1].time_us - w[0].time_us == 10_000));
    let seqs: Vec<u16> = rig.inbox.iter().map(|m| m.seq).collect();
    assert!(seqs.windows(2).all(|w| w[1] == w[0].wrapping_add(1)));
    let last = rig.last_telemetry();
    assert_eq!(last.mode, Mode::Unassisted);
    assert!(!last.armed && last.faults.is_empty());
    assert_eq!(last.legs[0].knee_angle_mrad, 1_745, "100° seated");
    assert!(
        last.link.rx_frames >= 20 && last.link.rx_errors.total() == 0 && last.link.tx_dropped == 0
    );

    let mut config = DEFAULT_CONFIG;
    config.telemetry_period_ms = 0;
    rig.ok(Command::Configure(config));
    rig.inbox.clear();
    hold(&mut rig, 200);
    assert!(rig.telemetry().is_empty());
}

#[test]
fn ping_is_answered_with_its_nonce() {
    let mut rig = Rig::connected();
    let answer = rig.request(Command::Ping { nonce: 0xC0FFEE });
    assert!(matches!(
        answer,
        DeviceMessage::Pong {
            nonce: 0xC0FFEE,
            ..
        }
    ));
}

#[test]
fn mode_and_configuration_change_only_while_disarmed() {
    let mut rig = Rig::armed(Mode::Assisted);
    rig.refused(Command::SetMode(Mode::Bench), NackReason::NotDisarmed);
    rig.refused(Command::Configure(DEFAULT_CONFIG), NackReason::NotDisarmed);
    rig.ok(Command::Disarm);
    rig.ok(Command::SetMode(Mode::Bench));
    assert!(rig.events().contains(&EventKind::ModeChanged {
        from: Mode::Assisted,
        to: Mode::Bench
    }));
    rig.ok(Command::Configure(DEFAULT_CONFIG));
}

#[test]
fn bench_commands_need_bench_mode_and_arming() {
    let mut rig = Rig::connected();
    let word = Actuators::SAFE.with_pump(true);
    rig.refused(Command::Bench { actuators: word }, NackReason::WrongMode);
    rig.ok(Command::SetMode(Mode::Bench));
    rig.refused(Command::Bench { actuators: word }, NackReason::NotArmed);
    rig.ok(Command::EmergencyStop);
    rig.refused(Command::Bench { actuators: word }, NackReason::FaultLatched);
}

#[test]
fn damaged_frames_are_counted_and_not_answered() {
    let mut rig = Rig::connected();
    let mut buf = [0u8; kneexo_protocol::frame::MAX_FRAME_LEN];
    let n = kneexo_protocol::frame::encode(
        &kneexo_protocol::HostToDevice {
            request_id: 999,
            command: Command::Arm,
        },
        &mut buf,
    )
    .unwrap();
    buf[2] ^= 0x40;
    rig.push_bytes(&buf[..n]);
    hold(&mut rig, 20);
    assert_eq!(rig.answer(999), None);
    assert!(!rig.ctl.armed());
    let errors = rig.last_telemetry().link.rx_errors;
    assert_eq!(
        errors,
        kneexo_protocol::RxErrors {
            crc: 1,
            ..Default::default()
        },
        "a flipped bit is a CRC mismatch"
    );
}

/// A host board whose clock advances by a fixed amount on every read, so each tick
/// "takes" that long.
struct SlowBoard {
    inner: HostBoard,
    per_read_us: u64,
    extra_us: u64,
}

impl Board for SlowBoard {
    const KIND: BoardKind = BoardKind::HostSimulator;
    fn wait_tick(&mut self) {
        self.inner.wait_tick();
    }
    fn now_us(&mut self) -> u64 {
        self.extra_us += self.per_read_us;
        self.inner.now_us() + self.extra_us
    }
    fn read_sensors(&mut self) -> SensorSample {
        self.inner.read_sensors()
    }
    fn drive(&mut self, actuators: Actuators) {
        self.inner.drive(actuators);
    }
    fn receive(&mut self, buf: &mut [u8]) -> usize {
        self.inner.receive(buf)
    }
    fn transmit(&mut self, bytes: &[u8]) -> usize {
        self.inner.transmit(bytes)
    }
}

#[test]
fn the_driver_measures_the_step_and_counts_overruns() {
    let mut ctl = Controller::new(
        SlowBoard::KIND,
        common::CAL,
        kneexo_protocol::StoredCalibration::Valid(kneexo_protocol::CalibrationRecord::NOMINAL),
    );
    let mut board = SlowBoard {
        inner: HostBoard::new(),
        per_read_us: 300,
        extra_us: 0,
    };
    board.inner.set_sample(common::Si::SEATED_AMBIENT.sample());
    for _ in 0..10 {
        board.wait_tick();
        run_tick(&mut board, &mut ctl);
    }
    assert_eq!((ctl.timing().worst_us(), ctl.timing().overruns()), (300, 0));
    board.per_read_us = CONTROL_PERIOD_US as u64 + 1;
    board.wait_tick();
    run_tick(&mut board, &mut ctl);
    assert_eq!(
        (ctl.timing().worst_us(), ctl.timing().overruns()),
        (CONTROL_PERIOD_US + 1, 1)
    );
}

#[test]
fn telemetry_reports_the_worst_step_and_overruns() {
    let mut rig = Rig::connected();
    rig.ctl.record_step_time(1_500);
    rig.ctl.record_step_time(40);
    hold(&mut rig, 20);
    let t = rig.last_telemetry();
    assert_eq!((t.worst_step_us, t.overruns), (1_500, 1));
}

#[test]
fn ending_the_session_disarms_closes_the_link_and_stops_the_watchdog() {
    let mut rig = Rig::armed(Mode::Assisted);
    rig.keepalive = false;
    rig.inbox.clear();
    // Half a frame received before the session ends is dropped with it: it does not
    // swallow the next session's first request.
    let mut half = [0u8; kneexo_protocol::frame::MAX_FRAME_LEN];
    let n = kneexo_protocol::frame::encode(
        &kneexo_protocol::HostToDevice {
            request_id: 900,
            command: Command::Ping { nonce: 7 },
        },
        &mut half,
    )
    .unwrap();
    rig.push_bytes(&half[..n / 2]);
    hold(&mut rig, 1);
    let now = rig.now_us();
    rig.ctl.end_session(now);
    assert!(!rig.ctl.armed());
    assert_ne!(rig.ctl.session(), kneexo_firmware::endpoint::Session::Open);
    hold(&mut rig, 1);
    // The disarm's events are the old session's last: the arm and both legs to Safe.
    assert_eq!(rig.events()[0], EventKind::ArmChanged { armed: false });
    for leg in Leg::BOTH {
        assert_eq!(
            rig.phase_changes(leg)
                .last()
                .map(|&(_, to, cause)| (to, cause)),
            Some((Phase::Safe, Cause::Command))
        );
    }
    rig.inbox.clear();
    // Silent for four heartbeat timeouts: with the session ended nothing streams and the
    // watchdog, stopped, raises no fault.
    hold(&mut rig, 4 * u32::from(DEFAULT_CONFIG.heartbeat_timeout_ms));
    assert!(rig.inbox.is_empty(), "{:?}", rig.inbox);
    assert_eq!(rig.ctl.faults(), kneexo_protocol::FaultFlags::NONE);
    rig.refused(Command::Arm, NackReason::NotConnected);
}
