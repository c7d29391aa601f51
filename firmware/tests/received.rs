//! The split receive path (`Controller::decode_rx`, `prepare_decoded`, `carry_out`), which
//! a board uses to decode requests and derive a `Configure`'s settings between ticks:
//! decoded and derived before their tick, the requests have the effects, the answers and
//! the byte stream of `handle_rx`, byte for byte; a `Configure` not yet derived waits, with
//! everything behind it, and is carried out in order once it is.

mod common;

use common::{HELLO, Rig, command_heavy};
use kneexo_firmware::received::Stage;
use kneexo_firmware::{Board, Controller, DEFAULT_CONFIG, HostBoard};
use kneexo_protocol::{Command, HostToDevice, Mode, frame};

#[test]
fn the_split_path_sends_the_same_bytes_as_handle_rx_over_a_command_heavy_sequence() {
    for framing in [None, Some(usize::MAX)] {
        let mut whole = Rig::new();
        let mut split = Rig::new();
        split.split_receive = true;
        if let Some(per_tick) = framing {
            whole.defer_framing(per_tick);
            split.defer_framing(per_tick);
        }
        command_heavy(&mut whole);
        command_heavy(&mut split);
        // Configurations refused and accepted, armed and disarmed, back to back.
        for rig in [&mut whole, &mut split] {
            let mut invalid = DEFAULT_CONFIG;
            invalid.thresholds.dwell_ms = 0;
            let mut config = DEFAULT_CONFIG;
            config.pressure_setpoint_pa -= 20_000;
            for command in [
                Command::ClearFault,
                Command::Arm,
                Command::Configure(invalid),
                Command::Disarm,
                Command::Configure(invalid),
                Command::Configure(config),
                Command::Arm,
            ] {
                rig.send(command);
            }
            common::hold(rig, 200);
        }
        assert!(whole.wire.len() > 10_000, "a sequence with traffic");
        assert_eq!(
            split.ctl.settings().setpoint_pa,
            (DEFAULT_CONFIG.pressure_setpoint_pa - 20_000) as f32,
            "the last configuration took effect"
        );
        assert_eq!(split.ctl.settings(), whole.ctl.settings());
        if whole.wire != split.wire {
            let i = whole
                .inbox
                .iter()
                .zip(&split.inbox)
                .position(|(a, b)| a != b);
            let i = i.unwrap_or(whole.inbox.len().min(split.inbox.len()));
            panic!(
                "the byte streams differ ({framing:?}) at message {i}: {:?} / {:?}",
                whole.inbox.get(i.saturating_sub(1)..i + 2),
                split.inbox.get(i.saturating_sub(1)..i + 2)
            );
        }
    }
}

fn frame_of(request_id: u16, command: Command) -> Vec<u8> {
    let mut buf = [0u8; frame::MAX_FRAME_LEN];
    let n = frame::encode(
        &HostToDevice {
            request_id,
            command,
        },
        &mut buf,
    )
    .unwrap();
    buf[..n].to_vec()
}

/// A host core with the nominal stored calibration.
fn calibrated() -> Controller {
    Controller::new(
        HostBoard::KIND,
        common::CAL,
        kneexo_protocol::StoredCalibration::Valid(kneexo_protocol::CalibrationRecord::NOMINAL),
    )
}

#[test]
fn a_configure_not_yet_derived_waits_with_what_follows_it() {
    let mut board = HostBoard::new();
    let mut ctl = calibrated();
    ctl.prepare();
    board.set_sample(common::Si::SEATED_AMBIENT.sample());
    let tick = |ctl: &mut Controller, board: &mut HostBoard| {
        board.wait_tick();
        let now = board.now_us();
        ctl.carry_out(now);
        ctl.step(now, &board.read_sensors());
    };
    let mut config = DEFAULT_CONFIG;
    config.pressure_setpoint_pa -= 50_000;
    let mut bytes = frame_of(1, HELLO);
    bytes.extend(frame_of(2, Command::Configure(config)));
    bytes.extend(frame_of(3, Command::SetMode(Mode::Bench)));
    let mut input = bytes.as_slice();
    assert!(!ctl.request_ready(), "nothing decoded yet");
    while !input.is_empty() {
        let used = ctl.decode_rx(input);
        assert!(used > 0);
        input = &input[used..];
    }
    assert_eq!(ctl.decoded_requests().count(), 3);
    assert!(ctl.request_ready(), "the hello is ready");
    assert_eq!(ctl.stage_due(), Some(Stage::Settings));
    tick(&mut ctl, &mut board);
    assert!(!ctl.request_ready(), "the Configure is not derived");
    assert_eq!(
        ctl.decoded_requests().count(),
        2,
        "the hello was carried out"
    );
    assert_eq!(
        ctl.mode(),
        Mode::Unassisted,
        "the mode waits behind the Configure"
    );
    ctl.prepare_decoded();
    assert_eq!(ctl.stage_due(), Some(Stage::Band));
    assert!(!ctl.request_ready(), "half derived");
    tick(&mut ctl, &mut board);
    assert_eq!(
        ctl.decoded_requests().count(),
        2,
        "half derived: still waiting"
    );
    ctl.prepare_decoded();
    assert_eq!(ctl.stage_due(), None);
    assert!(ctl.request_ready(), "derived");
    tick(&mut ctl, &mut board);
    assert_eq!(ctl.decoded_requests().count(), 0);
    assert!(!ctl.request_ready());
    assert_eq!(
        ctl.settings().setpoint_pa,
        config.pressure_setpoint_pa as f32
    );
    assert_eq!(ctl.mode(), Mode::Bench);
}

#[test]
fn a_refused_configure_needs_only_its_first_stage() {
    let mut ctl = calibrated();
    let mut invalid = DEFAULT_CONFIG;
    invalid.thresholds.dwell_ms = 0;
    let bytes = frame_of(1, Command::Configure(invalid));
    assert_eq!(ctl.decode_rx(&bytes), bytes.len());
    assert_eq!(ctl.stage_due(), Some(Stage::Settings));
    ctl.prepare_decoded();
    assert_eq!(ctl.stage_due(), None, "refused: nothing more to derive");
    assert!(ctl.request_ready(), "refused is ready to be answered");
    ctl.carry_out(1_000);
    assert_eq!(ctl.decoded_requests().count(), 0);
}

/// A board carries the decoded requests out one at a time between ticks
/// (`Controller::carry_out_next`), in order, with the time it gives: here the next tick's.
#[test]
fn requests_are_carried_out_one_at_a_time_in_order() {
    let mut ctl = calibrated();
    ctl.prepare();
    let mut bytes = frame_of(1, HELLO);
    bytes.extend(frame_of(2, Command::SetMode(Mode::Bench)));
    let mut input = bytes.as_slice();
    while !input.is_empty() {
        let used = ctl.decode_rx(input);
        assert!(used > 0);
        input = &input[used..];
    }
    assert_eq!(ctl.decoded_requests().count(), 2);
    assert!(ctl.carry_out_next(1_000));
    assert_eq!(ctl.decoded_requests().count(), 1, "only the hello so far");
    assert_eq!(ctl.mode(), Mode::Unassisted);
    assert!(ctl.carry_out_next(1_000));
    assert_eq!(ctl.mode(), Mode::Bench);
    assert!(!ctl.carry_out_next(1_000), "none left");
    assert!(!ctl.request_ready());
}

/// The board's test build measures one stretch of ticks: restarting the accounting forgets
/// the worst step and the overruns before it, and counts what comes after.
#[test]
fn restarting_the_step_timing_forgets_what_came_before() {
    let mut c = Controller::new(
        kneexo_protocol::Board::Mega2560,
        kneexo_protocol::sensor::SensorCalibration::DEFAULT,
        kneexo_protocol::StoredCalibration::Valid(kneexo_protocol::CalibrationRecord::NOMINAL),
    );
    c.record_step_time(1_500);
    assert_eq!((c.timing().worst_us(), c.timing().overruns()), (1_500, 1));
    c.restart_step_timing();
    assert_eq!((c.timing().worst_us(), c.timing().overruns()), (0, 0));
    c.record_step_time(300);
    assert_eq!((c.timing().worst_us(), c.timing().overruns()), (300, 0));
}

/// With four decoded requests waiting, the bytes of the next frame are still taken (they
/// decode nothing yet) but its delimiter, which would complete a fifth, waits.
#[test]
fn a_full_queue_takes_a_frames_bytes_but_not_its_delimiter() {
    let mut c = Controller::new(
        kneexo_protocol::Board::Mega2560,
        kneexo_protocol::sensor::SensorCalibration::DEFAULT,
        kneexo_protocol::StoredCalibration::Valid(kneexo_protocol::CalibrationRecord::NOMINAL),
    );
    for id in 1..=4 {
        let f = frame_of(id, Command::Heartbeat);
        assert_eq!(c.decode_rx(&f), f.len(), "request {id} decoded whole");
    }
    assert_eq!(c.decoded_requests().count(), 4);
    let fifth = frame_of(5, Command::Heartbeat);
    let (body, delimiter) = fifth.split_at(fifth.len() - 1);
    assert_eq!(c.decode_rx(&fifth), body.len(), "up to its delimiter");
    assert_eq!(c.decode_rx(delimiter), 0, "the delimiter waits");
    assert_eq!(c.decoded_requests().count(), 4);
}
