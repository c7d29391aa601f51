//! Each safety rule provoked: the fault latches, the device disarms into the safe state,
//! and the fault clears only by `ClearFault` once its condition is gone.

mod common;

use common::{Rig, Si, hold, ramp, ramp_pressure};
use kneexo_firmware::limits::{CYLINDER_TRIP_FORCE_N, PUMP_TIMEOUT_US, SETPOINT_CEILING_PA};
use kneexo_firmware::measure::READ_FAILED;
use kneexo_firmware::{CONTROL_PERIOD_US, DEFAULT_CONFIG};
use kneexo_protocol::handshake::DEFAULT_HEARTBEAT_TIMEOUT_MS;
use kneexo_protocol::{
    Actuators, Cause, Command, EventKind, Fault, Leg, LegValves, Mode, NackReason, Phase, Valve,
    units,
};

/// Armed in assisted mode and charging, seated at 1 bar.
fn charging() -> Rig {
    let mut rig = Rig::armed(Mode::Assisted);
    rig.until(1_200, |r| r.phases() == [Phase::Charging; 2]);
    ramp_pressure(&mut rig, 1.0, 300);
    assert!(rig.tick().pump());
    rig
}

/// The fault is latched, raised once, the legs safe by `cause`, the output safe.
fn assert_tripped(rig: &mut Rig, fault: Fault, cause: Cause) {
    assert!(rig.ctl.faults().contains(fault), "{fault:?} not latched");
    assert!(!rig.ctl.armed());
    assert!(rig.tick().is_safe());
    let events = rig.events();
    assert_eq!(
        events
            .iter()
            .filter(|e| **e == EventKind::FaultRaised { fault })
            .count(),
        1
    );
    assert!(events.contains(&EventKind::ArmChanged { armed: false }));
    let (_, to, c) = *rig.phase_changes(Leg::Left).last().unwrap();
    assert_eq!((to, c), (Phase::Safe, cause));
}

#[test]
fn manifold_over_pressure_stops_the_pump_and_vents() {
    let mut rig = charging();
    ramp_pressure(&mut rig, 5.9, 3_000);
    assert!(rig.ctl.faults().is_empty());
    ramp_pressure(&mut rig, 6.1, 100);
    assert_tripped(&mut rig, Fault::ManifoldOverPressure, Cause::Fault);
    rig.refused(Command::ClearFault, NackReason::FaultPersists);
    rig.refused(Command::Arm, NackReason::FaultLatched);
    ramp_pressure(&mut rig, 0.0, 300);
    rig.ok(Command::ClearFault);
    assert!(rig.events().contains(&EventKind::FaultCleared {
        fault: Fault::ManifoldOverPressure
    }));
    rig.ok(Command::Arm);
}

#[test]
fn estimated_cylinder_over_pressure_trips() {
    let mut rig = charging();
    let mut si = rig.si;
    for i in 1..=100 {
        si.force_n[1] = (CYLINDER_TRIP_FORCE_N + 10.0) * i as f32 / 100.0;
        rig.set(si);
        rig.tick();
    }
    assert_tripped(&mut rig, Fault::CylinderOverPressure, Cause::Fault);
    rig.refused(Command::ClearFault, NackReason::FaultPersists);
}

#[test]
fn a_disconnected_or_shorted_pressure_sensor_faults() {
    for adc in [0, 1023, READ_FAILED] {
        let mut rig = charging();
        let mut raw = rig.si.sample();
        raw.pressure_adc = adc;
        rig.set_raw(raw);
        rig.tick();
        assert_tripped(&mut rig, Fault::PressureSensor, Cause::Fault);
        rig.refused(Command::ClearFault, NackReason::FaultPersists);
        let si = rig.si;
        rig.set(si);
        rig.tick();
        rig.ok(Command::ClearFault);
    }
}

#[test]
fn an_encoder_that_does_not_answer_or_reads_out_of_range_faults() {
    for counts in [
        READ_FAILED,
        4096,
        common::CAL.counts_from_angle_rad(160f32.to_radians()),
    ] {
        let mut rig = charging();
        let mut raw = rig.si.sample();
        raw.angle_counts[0] = counts;
        rig.set_raw(raw);
        rig.tick();
        assert_tripped(&mut rig, Fault::AngleSensorLeft, Cause::Fault);
        assert!(!rig.ctl.faults().contains(Fault::AngleSensorRight));
    }
}

#[test]
fn a_load_cell_out_of_its_window_faults() {
    let mut rig = charging();
    let mut raw = rig.si.sample();
    raw.force_adc[1] = 0;
    rig.set_raw(raw);
    rig.tick();
    assert_tripped(&mut rig, Fault::ForceSensorRight, Cause::Fault);
}

/// A change of the sensors between two samples, and the fault it must raise.
type Jump = (fn(&mut Si), Fault);

#[test]
fn jumps_between_samples_fault_the_sensor() {
    let cases: [Jump; 3] = [
        (|s| s.pressure_bar_gauge += 2.0, Fault::PressureSensor),
        (|s| s.angle_deg[1] -= 5.0, Fault::AngleSensorRight),
        (|s| s.force_n[0] += 300.0, Fault::ForceSensorLeft),
    ];
    for (jump, fault) in cases {
        let mut rig = charging();
        let mut si = rig.si;
        jump(&mut si);
        rig.set(si);
        rig.tick();
        assert_tripped(&mut rig, fault, Cause::Fault);
        // A jump is momentary: once the reading is plausible the fault clears.
        rig.ok(Command::ClearFault);
    }
}

#[test]
fn a_pressure_reading_that_does_not_rise_while_pumping_is_no_rise() {
    let mut rig = charging();
    hold(&mut rig, 2_900);
    assert!(rig.ctl.faults().is_empty());
    hold(&mut rig, 200);
    assert_tripped(&mut rig, Fault::PumpNoRise, Cause::Fault);
}

#[test]
fn a_pressure_reading_that_falls_in_the_sealed_hold_is_a_leak() {
    let mut rig = charging();
    ramp_pressure(&mut rig, 3.22, 300);
    hold(&mut rig, 100);
    assert_eq!(rig.phases(), [Phase::Charged; 2]);
    // Charged and sealed, the reading falls 0.3 bar (≈ 24 counts, within the jump
    // allowance) in one sample, before the top-up can start the pump.
    ramp_pressure(&mut rig, 2.92, 1);
    rig.tick();
    assert_tripped(&mut rig, Fault::AirLeak, Cause::Fault);
}

#[test]
fn an_encoder_that_stays_put_while_the_sealed_damper_compresses_is_stuck() {
    let mut rig = charging();
    ramp_pressure(&mut rig, 3.22, 300);
    ramp(&mut rig, 0.0, 1_500);
    hold(&mut rig, 300);
    assert_eq!(rig.phases(), [Phase::Damper; 2]);
    let mut si = rig.si;
    for i in 1..=200 {
        si.force_n[0] = 120.0 * i as f32 / 200.0;
        rig.set(si);
        rig.tick();
    }
    assert_tripped(&mut rig, Fault::AngleSensorLeft, Cause::Fault);
}

#[test]
fn an_encoder_that_stays_put_while_the_torque_phase_expands_is_stuck() {
    let mut rig = charging();
    ramp_pressure(&mut rig, 3.22, 300);
    // The rise: the knee extends fast enough for the rise detector, into torque.
    ramp(&mut rig, 60.0, 300);
    assert_eq!(rig.phases(), [Phase::Torque; 2]);
    // The encoders freeze while the joined air expands: manifold and both load cells fall
    // (0.3 bar on the piston is 14.7 N) over 0.2 s.
    let mut si = rig.si;
    for _ in 0..200 {
        si.pressure_bar_gauge -= 0.3 / 200.0;
        si.force_n[0] -= 14.7 / 200.0;
        si.force_n[1] -= 14.7 / 200.0;
        rig.set(si);
        rig.tick();
    }
    assert_tripped(&mut rig, Fault::AngleSensorLeft, Cause::Fault);
    assert!(rig.ctl.faults().contains(Fault::AngleSensorRight));
}

#[test]
fn the_pump_running_past_its_time_limit_faults() {
    let mut rig = Rig::armed(Mode::Bench);
    // Pump on with valve P venting: no closed manifold, so only the run time is watched.
    rig.ok(Command::Bench {
        actuators: Actuators::SAFE.with_pump(true),
    });
    hold(&mut rig, (PUMP_TIMEOUT_US / 1_000) as u32 - 10);
    assert!(rig.ctl.faults().is_empty());
    hold(&mut rig, 20);
    assert_tripped(&mut rig, Fault::PumpTimeout, Cause::Fault);
    rig.ok(Command::ClearFault);
}

#[test]
fn host_silence_beyond_the_timeout_reaches_the_safe_state_within_one_period() {
    let mut rig = charging();
    rig.keepalive = false;
    rig.send(Command::Heartbeat);
    rig.tick();
    let last_frame = rig.now_us();
    let timeout_us = DEFAULT_HEARTBEAT_TIMEOUT_MS as u64 * 1_000;
    while rig.now_us() < last_frame + timeout_us {
        assert!(!rig.tick().is_safe());
    }
    let out = rig.tick();
    assert!(rig.now_us() <= last_frame + timeout_us + CONTROL_PERIOD_US as u64);
    assert!(out.is_safe());
    let events = rig.events();
    let expired = events
        .iter()
        .position(|e| matches!(e, EventKind::WatchdogExpired { silent_ms } if *silent_ms > 250))
        .expect("WatchdogExpired");
    assert_eq!(
        events[expired + 1],
        EventKind::FaultRaised {
            fault: Fault::HeartbeatLost
        }
    );
    assert_tripped(&mut rig, Fault::HeartbeatLost, Cause::Watchdog);
    // A lone ClearFault after the silence is the first frame since: the heartbeats have
    // not resumed, and the fault stays (else the watchdog would expire again 250 ms on).
    rig.refused(Command::ClearFault, NackReason::HeartbeatNotResumed);
    assert!(rig.ctl.faults().contains(Fault::HeartbeatLost));
    rig.refused(Command::Arm, NackReason::FaultLatched);
    // The refused ClearFault was a frame after the silence: the next one clears it.
    rig.ok(Command::ClearFault);
    assert!(rig.ctl.faults().is_empty());
    rig.keepalive = true;
    rig.ok(Command::Arm);
}

#[test]
fn heartbeat_lost_clears_once_a_heartbeat_came_before_the_clear_fault() {
    let mut rig = charging();
    rig.keepalive = false;
    rig.send(Command::Heartbeat);
    rig.ticks(300);
    assert!(rig.ctl.faults().contains(Fault::HeartbeatLost));
    rig.send(Command::Heartbeat);
    rig.tick();
    rig.ok(Command::ClearFault);
    assert!(rig.ctl.faults().is_empty());
}

#[test]
fn heartbeat_not_resumed_gives_way_to_fault_persists_when_another_fault_remains() {
    let mut rig = charging();
    rig.keepalive = false;
    rig.send(Command::Heartbeat);
    rig.ticks(300);
    let mut raw = rig.si.sample();
    raw.force_adc[0] = 1023;
    rig.set_raw(raw);
    rig.tick();
    assert!(rig.ctl.faults().contains(Fault::ForceSensorLeft));
    rig.refused(Command::ClearFault, NackReason::FaultPersists);
}

#[test]
fn emergency_stop_latches_and_is_safe_at_once() {
    let mut rig = charging();
    rig.ok(Command::EmergencyStop);
    assert_tripped(&mut rig, Fault::EmergencyStop, Cause::EmergencyStop);
    rig.refused(Command::Arm, NackReason::FaultLatched);
    rig.ok(Command::ClearFault);
    rig.ok(Command::Arm);
}

#[test]
fn a_fault_stays_latched_after_its_condition_went_away() {
    let mut rig = charging();
    let mut raw = rig.si.sample();
    raw.force_adc[0] = 1023;
    rig.set_raw(raw);
    rig.tick();
    let si = rig.si;
    rig.set(si);
    let out = hold(&mut rig, 500);
    assert!(out.is_safe());
    assert!(rig.ctl.faults().contains(Fault::ForceSensorLeft));
    rig.ok(Command::ClearFault);
    assert!(rig.ctl.faults().is_empty());
}

#[test]
fn a_setpoint_beyond_the_ceiling_is_refused() {
    let mut rig = Rig::connected();
    let mut config = DEFAULT_CONFIG;
    config.pressure_setpoint_pa = units::wire_pa_from_bar_gauge(6.0);
    rig.refused(Command::Configure(config), NackReason::AboveCeiling);
    config.pressure_setpoint_pa = SETPOINT_CEILING_PA + 1;
    rig.refused(Command::Configure(config), NackReason::AboveCeiling);
    assert_eq!(rig.ctl.settings().config(), DEFAULT_CONFIG);
    config.pressure_setpoint_pa = SETPOINT_CEILING_PA;
    rig.ok(Command::Configure(config));
}

#[test]
fn bench_pumping_is_refused_and_cut_at_the_ceiling() {
    let mut rig = Rig::armed(Mode::Bench);
    let pump = Actuators::SAFE
        .with_pump(true)
        .with_valve(Valve::Pump, kneexo_protocol::ValvePosition::Two)
        .with_leg(Leg::Left, LegValves::HOLD_AIR)
        .with_leg(Leg::Right, LegValves::HOLD_AIR);
    rig.ok(Command::Bench { actuators: pump });
    ramp_pressure(&mut rig, 5.0, 2_000);
    assert!(rig.tick().pump());
    ramp_pressure(&mut rig, 5.6, 500);
    let out = rig.tick();
    assert!(!out.pump(), "cut at the setpoint ceiling");
    assert!(rig.ctl.faults().is_empty());
    rig.refused(Command::Bench { actuators: pump }, NackReason::AboveCeiling);
    rig.ok(Command::Bench {
        actuators: pump.with_pump(false),
    });
}
