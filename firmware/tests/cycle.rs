//! Each transition of the assisted cycle with its trigger, the pump's part in it, and the
//! other modes' phases.

mod common;

use common::{Rig, hold, ramp, ramp_pressure};
use kneexo_firmware::limits::{PUMP_VENT_US, RELEASE_ALL_US};
use kneexo_protocol::{Actuators, Cause, Command, EventKind, Leg, LegValves, Mode, Phase, Valve};

const BOTH: fn(Phase) -> [Phase; 2] = |p| [p; 2];

fn legs(a: Actuators) -> [LegValves; 2] {
    [a.leg(Leg::Left), a.leg(Leg::Right)]
}

/// Armed in assisted mode and charged just past the default 3.2 bar (the 10-bit ADC reads
/// 3.2 bar as 3.198), seated.
fn charged() -> Rig {
    let mut rig = Rig::armed(Mode::Assisted);
    rig.until(1_200, |r| r.phases() == BOTH(Phase::Charging));
    ramp_pressure(&mut rig, 3.22, 500);
    assert_eq!(rig.phases(), BOTH(Phase::Charged));
    rig
}

/// Charged, then risen to standing: in the damper.
fn standing() -> Rig {
    let mut rig = charged();
    ramp(&mut rig, 0.0, 1_500);
    hold(&mut rig, 300);
    assert_eq!(rig.phases(), BOTH(Phase::Damper));
    rig
}

#[test]
fn arming_assisted_releases_all_then_charges_after_the_vent_time() {
    let mut rig = Rig::armed(Mode::Assisted);
    let armed_at = rig.now_us();
    assert_eq!(rig.phases(), BOTH(Phase::ReleaseAll));
    assert_eq!(
        rig.phase_changes(Leg::Left),
        [(Phase::Safe, Phase::ReleaseAll, Cause::Command)]
    );
    let out = rig.tick();
    assert_eq!(legs(out), [LegValves::RELEASE_ALL; 2]);
    assert!(!out.pump());
    rig.until(2_000, |r| r.phases() == BOTH(Phase::Charging));
    let elapsed = rig.now_us() - armed_at;
    assert!(
        (RELEASE_ALL_US..RELEASE_ALL_US + 2_000).contains(&elapsed),
        "{elapsed}"
    );
    assert_eq!(
        rig.phase_changes(Leg::Right).last(),
        Some(&(Phase::ReleaseAll, Phase::Charging, Cause::Vented))
    );
}

#[test]
fn charging_holds_air_runs_the_pump_with_valve_p_closed_and_stops_at_the_setpoint() {
    let mut rig = Rig::armed(Mode::Assisted);
    rig.until(1_200, |r| r.phases() == BOTH(Phase::Charging));
    let out = rig.tick();
    assert_eq!(legs(out), [LegValves::HOLD_AIR; 2]);
    assert!(out.pump() && out.energised(Valve::Pump));
    ramp_pressure(&mut rig, 3.19, 500);
    assert_eq!(rig.phases(), BOTH(Phase::Charging));
    rig.set_pressure(3.21);
    let out = rig.tick();
    assert_eq!(rig.phases(), BOTH(Phase::Charged));
    assert_eq!(
        rig.phase_changes(Leg::Left).last(),
        Some(&(Phase::Charging, Phase::Charged, Cause::SetpointReached))
    );
    assert!(
        !out.pump() && !out.energised(Valve::Pump),
        "valve P vents the pump line"
    );
    assert_eq!(legs(out), [LegValves::HOLD_AIR; 2]);
    let pump_events: Vec<_> = rig
        .events()
        .into_iter()
        .filter_map(|e| match e {
            EventKind::PumpChanged {
                on,
                pump_on_total_ms,
            } => Some((on, pump_on_total_ms)),
            _ => None,
        })
        .collect();
    assert_eq!(pump_events.len(), 2);
    assert_eq!(pump_events[0], (true, 0));
    assert!(
        !pump_events[1].0 && (500..=503).contains(&pump_events[1].1),
        "{pump_events:?}"
    );
}

#[test]
fn a_charged_seated_leg_gets_torque_when_the_rise_is_detected() {
    let mut rig = charged();
    hold(&mut rig, 1_000);
    assert_eq!(
        rig.phases(),
        BOTH(Phase::Charged),
        "sitting still is no rise"
    );
    ramp(&mut rig, 85.0, 250);
    assert_eq!(rig.phases(), BOTH(Phase::Torque));
    assert_eq!(
        rig.phase_changes(Leg::Left).last(),
        Some(&(Phase::Charged, Phase::Torque, Cause::RiseDetected))
    );
    let out = rig.tick();
    assert_eq!(legs(out), [LegValves::TORQUE; 2]);
    assert!(!out.pump());
}

#[test]
fn a_slow_movement_is_not_a_rise() {
    let mut rig = charged();
    ramp(&mut rig, 90.0, 2_000);
    assert_eq!(rig.phases(), BOTH(Phase::Charged));
}

#[test]
fn standing_detected_switches_torque_to_the_damper() {
    let mut rig = charged();
    ramp(&mut rig, 10.0, 1_500);
    assert_eq!(rig.phases(), BOTH(Phase::Torque));
    rig.until(400, |r| r.phases() == BOTH(Phase::Damper));
    assert_eq!(
        rig.phase_changes(Leg::Left).last(),
        Some(&(Phase::Torque, Phase::Damper, Cause::StandingDetected))
    );
    assert_eq!(legs(rig.tick()), [LegValves::DAMPER; 2]);
}

#[test]
fn seated_detected_switches_the_damper_to_air_return_then_holding_after_the_time() {
    let mut rig = standing();
    ramp(&mut rig, 69.0, 1_000);
    assert_eq!(rig.phases(), BOTH(Phase::Damper));
    ramp(&mut rig, 100.0, 100);
    rig.until(400, |r| r.phases() == BOTH(Phase::AirReturn));
    assert_eq!(
        rig.phase_changes(Leg::Left).last(),
        Some(&(Phase::Damper, Phase::AirReturn, Cause::SeatedDetected))
    );
    let entered = rig.now_us();
    assert_eq!(
        legs(rig.tick()),
        [LegValves::TORQUE; 2],
        "air return is (2,1)"
    );
    rig.until(600, |r| r.phases() == BOTH(Phase::Holding));
    let took = rig.now_us() - entered;
    let air_return_us = rig.ctl.settings().air_return_us;
    assert!(
        (air_return_us..air_return_us + 2_000).contains(&took),
        "{took}"
    );
    assert_eq!(
        rig.phase_changes(Leg::Right).last(),
        Some(&(Phase::AirReturn, Phase::Holding, Cause::AirReturned))
    );
    // Valve 2 isolates the PAM first; valve 1 vents the cylinder only once valve 2 has
    // switched (2 ms), so the recovered air never sees the atmosphere.
    assert_eq!(legs(rig.ctl.actuators()), [LegValves::DAMPER; 2]);
    assert_eq!(legs(rig.tick()), [LegValves::DAMPER; 2], "1 ms later");
    assert_eq!(legs(rig.tick()), [LegValves::HOLD_AIR; 2], "2 ms later");
}

#[test]
fn a_rise_closes_the_clutch_before_the_pam_feeds_the_cylinder() {
    let mut rig = charged();
    hold(&mut rig, 500);
    // Rising at the rate of `a_charged_seated_leg_gets_torque_when_the_rise_is_detected`,
    // the actuator word of every tick from the rise on.
    let mut words = Vec::new();
    for _ in 0..300 {
        if words.len() == 3 {
            break;
        }
        let angle = rig.si.angle_deg[0] - 85.0 / 250.0;
        rig.set_angles(angle);
        let out = rig.tick();
        if rig.phases() == BOTH(Phase::Torque) {
            words.push(legs(out));
        }
    }
    assert_eq!(
        words[..3],
        [
            [LegValves::DAMPER; 2],
            [LegValves::DAMPER; 2],
            [LegValves::TORQUE; 2]
        ],
        "valve 1 to '2' in the tick of the rise, valve 2 to '1' 2 ms later"
    );
}

#[test]
fn holding_below_the_band_tops_up_and_the_next_repetition_starts_charged() {
    let mut rig = standing();
    ramp(&mut rig, 100.0, 1_500);
    rig.until(1_000, |r| r.phases() == BOTH(Phase::AirReturn));
    // The air return ends below the band: the cylinders' air does not refill the PAMs to
    // the setpoint. (A sealed hold whose reading falls that far is a leak.)
    ramp_pressure(&mut rig, 2.46, 200);
    rig.until(1_000, |r| r.phases() == BOTH(Phase::Charging));
    assert_eq!(
        rig.phase_changes(Leg::Left).last(),
        Some(&(Phase::Holding, Phase::Charging, Cause::TopUp))
    );
    // The pump waits until the line vented since its last stop.
    rig.until(PUMP_VENT_US as u32 / 1_000 + 5, |r| r.board.driven().pump());
    ramp_pressure(&mut rig, 3.22, 800);
    assert_eq!(rig.phases(), BOTH(Phase::Charged));
    ramp(&mut rig, 85.0, 250);
    assert_eq!(rig.phases(), BOTH(Phase::Torque));
}

#[test]
fn holding_within_the_band_goes_straight_to_torque_on_a_rise() {
    let mut rig = standing();
    ramp(&mut rig, 100.0, 1_500);
    hold(&mut rig, 1_000);
    assert_eq!(rig.phases(), BOTH(Phase::Holding));
    ramp(&mut rig, 85.0, 250);
    assert_eq!(
        rig.phase_changes(Leg::Left).last(),
        Some(&(Phase::Holding, Phase::Torque, Cause::RiseDetected))
    );
}

#[test]
fn a_charged_manifold_that_leaks_below_the_band_tops_up() {
    let mut rig = charged();
    ramp_pressure(&mut rig, 3.05, 1_000);
    assert_eq!(rig.phases(), BOTH(Phase::Charging));
    assert_eq!(
        rig.phase_changes(Leg::Left).last(),
        Some(&(Phase::Charged, Phase::Charging, Cause::TopUp))
    );
}

#[test]
fn a_rise_given_up_returns_the_air_when_seated_again() {
    let mut rig = charged();
    ramp(&mut rig, 50.0, 700);
    hold(&mut rig, 300);
    assert_eq!(rig.phases(), BOTH(Phase::Torque));
    ramp(&mut rig, 100.0, 700);
    rig.until(400, |r| r.phases() == BOTH(Phase::AirReturn));
    assert_eq!(
        rig.phase_changes(Leg::Left).last(),
        Some(&(Phase::Torque, Phase::AirReturn, Cause::SeatedDetected))
    );
}

#[test]
fn a_charged_leg_does_not_top_up_while_the_other_leg_exchanges_air() {
    let mut rig = charged();
    // Right leg rises alone; the shared manifold then drops below the band.
    let mut si = rig.si;
    for i in 1..=250 {
        si.angle_deg = [100.0, 100.0 - 15.0 * i as f32 / 250.0];
        rig.set(si);
        rig.tick();
    }
    assert_eq!(rig.phases(), [Phase::Charged, Phase::Torque]);
    ramp_pressure(&mut rig, 2.8, 300);
    assert_eq!(
        rig.phases(),
        [Phase::Charged, Phase::Torque],
        "the drop is the right PAM feeding its cylinder, not a loss to top up"
    );
}

/// Regression: in the closed loop, the right leg's rise a few ms before the left's drained
/// the shared manifold below the band, the left leg went Charged → Charging (TopUp) and lost
/// its torque phase and that repetition.
#[test]
fn regression_second_leg_keeps_its_rise_when_the_first_drains_the_manifold() {
    let mut rig = charged();
    let mut si = rig.si;
    for i in 1..=250 {
        // The left leg starts 20 ms after the right; from the right's valve opening on, the
        // manifold pressure falls below the band and stays there.
        let l = (i as f32 - 20.0).max(0.0);
        si.angle_deg = [100.0 - 15.0 * l / 250.0, 100.0 - 15.0 * i as f32 / 250.0];
        if rig.phases()[1] == Phase::Torque {
            si.pressure_bar_gauge = 2.8;
        }
        rig.set(si);
        rig.tick();
    }
    assert_eq!(rig.phases(), [Phase::Torque, Phase::Torque]);
    assert_eq!(
        rig.phase_changes(Leg::Left).last(),
        Some(&(Phase::Charged, Phase::Torque, Cause::RiseDetected))
    );
}

#[test]
fn disarm_returns_both_legs_to_safe_by_command() {
    let mut rig = standing();
    rig.ok(Command::Disarm);
    assert_eq!(rig.phases(), BOTH(Phase::Safe));
    assert_eq!(
        rig.phase_changes(Leg::Left).last(),
        Some(&(Phase::Damper, Phase::Safe, Cause::Command))
    );
    assert!(rig.tick().is_safe());
}

#[test]
fn unassisted_releases_all_and_bench_drives_what_the_host_asks() {
    let mut rig = Rig::armed(Mode::Unassisted);
    assert_eq!(rig.phases(), BOTH(Phase::Safe));
    assert!(hold(&mut rig, 100).is_safe());
    rig.ok(Command::Disarm);
    rig.ok(Command::SetMode(Mode::Bench));
    rig.ok(Command::Arm);
    assert_eq!(rig.phases(), BOTH(Phase::Bench));
    let word = Actuators::SAFE
        .with_leg(Leg::Left, LegValves::DAMPER)
        .with_pump(true);
    rig.ok(Command::Bench { actuators: word });
    assert_eq!(rig.tick(), word);
}

#[test]
fn charging_stops_at_a_configured_setpoint() {
    // 2.5 bar (gauge), well below the default 3.2: the band in force follows a Configure.
    let mut config = kneexo_firmware::DEFAULT_CONFIG;
    config.pressure_setpoint_pa = kneexo_protocol::units::wire_pa_from_bar_gauge(2.5);
    let mut rig = Rig::connected();
    rig.ok(Command::Configure(config));
    rig.ok(Command::SetMode(Mode::Assisted));
    rig.ok(Command::Arm);
    rig.until(1_200, |r| r.phases() == BOTH(Phase::Charging));
    ramp_pressure(&mut rig, 2.48, 300);
    assert_eq!(rig.phases(), BOTH(Phase::Charging), "below the setpoint");
    rig.set_pressure(2.52);
    let out = rig.tick();
    assert_eq!(rig.phases(), BOTH(Phase::Charged));
    assert_eq!(
        rig.phase_changes(Leg::Left).last(),
        Some(&(Phase::Charging, Phase::Charged, Cause::SetpointReached))
    );
    assert!(!out.pump());
}

#[test]
fn re_armed_after_a_disarm_in_the_damper_every_valve_vents_at_once() {
    // The safe state forgets the damper's (2,2): arming again starts from the released
    // valves, so "release all" is driven in the first tick, not one valve at a time.
    let mut rig = standing();
    rig.ok(Command::Disarm);
    rig.ok(Command::Arm);
    let out = rig.tick();
    assert_eq!(rig.phases(), BOTH(Phase::ReleaseAll));
    assert_eq!(legs(out), [LegValves::RELEASE_ALL; 2]);
}
