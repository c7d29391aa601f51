//! The device's side of the protocol-3 rules (WIRE.md §2, §5): the boot delimiter, the
//! configuration read-back and what a new session starts with, a hello that ends a running
//! session, "no reading" for a sensor without a usable reading, and the mean step time.

mod common;

use common::{Rig, hold};
use kneexo_firmware::{Board, DEFAULT_CONFIG, HostBoard, run_tick};
use kneexo_protocol::handshake::Identity;
use kneexo_protocol::{
    Command, Config, DeviceMessage, EventKind, Mode, NO_READING, NO_READING_PA, NackReason, Phase,
};

fn hello(schema_id: u32) -> Command {
    Command::Hello {
        protocol_version: Identity::LOCAL.protocol_version,
        schema_id,
    }
}

fn read_config(rig: &mut Rig) -> Config {
    match rig.request(Command::ReadConfig) {
        DeviceMessage::Config { config, .. } => config,
        other => panic!("ReadConfig answered {other:?}"),
    }
}

fn custom() -> Config {
    let mut config = DEFAULT_CONFIG;
    config.pressure_setpoint_pa = 400_000;
    config.thresholds.dwell_ms = 150;
    config.telemetry_period_ms = 20;
    config
}

#[test]
fn the_first_byte_after_boot_is_a_lone_delimiter() {
    let mut board = HostBoard::new();
    let mut ctl = kneexo_firmware::Controller::new(
        HostBoard::KIND,
        common::CAL,
        kneexo_protocol::StoredCalibration::Valid(kneexo_protocol::CalibrationRecord::NOMINAL),
    );
    board.set_sample(common::Si::SEATED_AMBIENT.sample());
    board.wait_tick();
    run_tick(&mut board, &mut ctl);
    let mut out = [0u8; 64];
    let n = board.take_tx(&mut out);
    assert_eq!(out[..n], [0x00], "no session yet: only the boot delimiter");
}

#[test]
fn read_config_answers_the_configuration_in_force() {
    let mut rig = Rig::connected();
    assert_eq!(read_config(&mut rig), DEFAULT_CONFIG);
    rig.ok(Command::Configure(custom()));
    assert_eq!(read_config(&mut rig), custom());
    let mut bad = custom();
    bad.thresholds.dwell_ms = 0;
    rig.refused(Command::Configure(bad), NackReason::InvalidValue);
    assert_eq!(
        read_config(&mut rig),
        custom(),
        "a refused Configure changes nothing"
    );
}

#[test]
fn read_config_needs_a_session() {
    let mut rig = Rig::new();
    rig.ticks(3);
    rig.refused(Command::ReadConfig, NackReason::NotConnected);
}

#[test]
fn a_new_session_starts_from_the_default_configuration_in_the_selected_mode() {
    let mut rig = Rig::connected();
    rig.ok(Command::SetMode(Mode::Bench));
    rig.ok(Command::Configure(custom()));
    let reply = rig.request(hello(Identity::LOCAL.schema_id));
    assert!(matches!(reply, DeviceMessage::HelloReply(r) if r.accepted));
    assert_eq!(read_config(&mut rig), DEFAULT_CONFIG);
    assert_eq!(rig.ctl.settings().config(), DEFAULT_CONFIG);
    assert_eq!(rig.ctl.mode(), Mode::Bench, "the mode stays");
}

#[test]
fn a_refused_hello_ends_the_running_session_and_says_so_with_arm_changed() {
    let mut rig = Rig::armed(Mode::Assisted);
    hold(&mut rig, 20);
    rig.inbox.clear();
    let reply = rig.request(hello(Identity::LOCAL.schema_id ^ 1));
    assert!(matches!(reply, DeviceMessage::HelloReply(r) if !r.accepted));
    assert!(!rig.ctl.armed());
    let events = rig.events();
    assert!(
        events.contains(&EventKind::ArmChanged { armed: false }),
        "{events:?}"
    );
    assert_eq!(rig.phases(), [Phase::Safe; 2]);
    let reply_at = rig
        .inbox
        .iter()
        .position(|m| matches!(m.message, DeviceMessage::HelloReply(_)))
        .unwrap();
    let arm_at = rig
        .inbox
        .iter()
        .position(|m| {
            matches!(
                m.message,
                DeviceMessage::Event(e) if e.kind == (EventKind::ArmChanged { armed: false })
            )
        })
        .unwrap();
    assert!(
        arm_at < reply_at,
        "the old session sees its end before the reply"
    );
    rig.inbox.clear();
    hold(&mut rig, 50);
    assert!(
        rig.telemetry().is_empty(),
        "no stream after a refused hello"
    );
    rig.refused(Command::Arm, NackReason::VersionMismatch);
}

#[test]
fn an_accepted_hello_while_armed_disarms_with_arm_changed_too() {
    let mut rig = Rig::armed(Mode::Assisted);
    hold(&mut rig, 20);
    rig.inbox.clear();
    let reply = rig.request(hello(Identity::LOCAL.schema_id));
    assert!(matches!(reply, DeviceMessage::HelloReply(r) if r.accepted));
    assert!(
        rig.events()
            .contains(&EventKind::ArmChanged { armed: false })
    );
}

#[test]
fn a_sensor_without_a_usable_reading_shows_no_reading() {
    let mut rig = Rig::connected();
    hold(&mut rig, 20);
    let t = rig.last_telemetry();
    assert_ne!(t.legs[0].knee_angle_mrad, NO_READING);
    assert_ne!(t.manifold_pressure_pa, NO_READING_PA);
    let mut raw = rig.si.sample();
    raw.angle_counts[1] = kneexo_firmware::measure::READ_FAILED;
    raw.pressure_adc = 0;
    raw.force_adc[0] = 0;
    rig.set_raw(raw);
    hold(&mut rig, 20);
    let t = rig.last_telemetry();
    assert_eq!(t.legs[1].knee_angle_mrad, NO_READING);
    assert_eq!(t.legs[1].knee_velocity_mrad_s, NO_READING);
    assert_eq!(t.legs[0].cylinder_force_dn, NO_READING);
    assert_eq!(t.manifold_pressure_pa, NO_READING_PA);
    assert_ne!(
        t.legs[0].knee_angle_mrad, NO_READING,
        "the left encoder reads"
    );
    assert_ne!(
        t.legs[1].cylinder_force_dn, NO_READING,
        "the right load cell reads"
    );
}

#[test]
fn telemetry_carries_the_mean_step_time_since_the_previous_frame() {
    let mut rig = Rig::connected();
    for step_us in [200u32, 500] {
        // Each tick: a step of `step_us` reported as a board would, then the rig's own
        // tick, which reports 0 µs (its virtual clock does not move within a tick): the
        // mean over a frame's steps is half of `step_us`.
        for _ in 0..30 {
            rig.ctl.record_step_time(step_us);
            rig.tick();
        }
        let t = rig.last_telemetry();
        assert_eq!(u32::from(t.mean_step_us), step_us / 2, "{step_us} µs");
        assert_eq!(u32::from(t.worst_step_us), step_us, "the worst since boot");
    }
}
