//! What the controller reports of its last step (the accessors the in-process target and
//! the harness read), and the knee detector forgetting its history while an encoder fault
//! is latched.

mod common;

use common::{Rig, Si, hold, ramp};
use kneexo_firmware::measure::READ_FAILED;
use kneexo_protocol::{Fault, Leg, Mode, units};

#[test]
fn the_last_sample_and_its_measurements_are_what_the_step_read() {
    let mut rig = Rig::connected();
    let si = Si {
        angle_deg: [80.0, 95.0],
        pressure_bar_gauge: 2.5,
        force_n: [120.0, 60.0],
    };
    rig.set(si);
    rig.tick();
    // The nominal calibration corrects nothing: the sample is the one read.
    assert_eq!(rig.ctl.sample(), si.sample());
    let m = rig.ctl.measurements();
    let pa = units::pa_from_bar_gauge_f32(2.5);
    assert!((m.pressure_pa - pa).abs() < 1_000.0, "{} Pa", m.pressure_pa);
    assert!((m.angle_rad[0] - 80f32.to_radians()).abs() < 0.01);
    assert!((m.angle_rad[1] - 95f32.to_radians()).abs() < 0.01);
    for (leg, deg) in [(Leg::Left, 80f32), (Leg::Right, 95.0)] {
        let knee = rig.ctl.knee(leg).angle_rad();
        assert!((knee - deg.to_radians()).abs() < 0.01, "{leg:?} {knee} rad");
    }
}

#[test]
fn the_pump_on_total_counts_the_milliseconds_the_pump_ran() {
    let mut rig = Rig::armed(Mode::Assisted);
    assert_eq!(rig.ctl.pump_on_total_ms(rig.now_us()), 0);
    // Seated at ambient pressure the cycle starts charging: the pump runs.
    rig.until(1_200, |r| r.ctl.actuators().pump());
    let mut on_ms = 0;
    for _ in 0..200 {
        if rig.tick().pump() {
            on_ms += 1;
        }
    }
    assert!(on_ms >= 190, "pump on {on_ms} ms of 200");
    let total = rig.ctl.pump_on_total_ms(rig.now_us());
    assert!(
        total.abs_diff(on_ms) <= 2,
        "pump on {total} ms by the controller, {on_ms} ms seen"
    );
}

#[test]
fn a_knee_whose_encoder_fault_is_latched_forgets_its_history_each_step() {
    let mut rig = Rig::connected();
    hold(&mut rig, 50);
    let mut raw = rig.si.sample();
    raw.angle_counts[0] = READ_FAILED;
    rig.set_raw(raw);
    rig.tick();
    assert!(rig.ctl.faults().contains(Fault::AngleSensorLeft));
    // The encoder answers again, and both knees extend together: the left one's fault is
    // still latched (only ClearFault clears it), so its detector starts afresh every step
    // and sees no motion, while the right one follows the movement.
    rig.set(Si::SEATED_AMBIENT);
    ramp(&mut rig, 60.0, 200);
    assert!(rig.ctl.faults().contains(Fault::AngleSensorLeft));
    let (left, right) = (rig.ctl.knee(Leg::Left), rig.ctl.knee(Leg::Right));
    assert_eq!(left.velocity, 0, "{left:?}");
    assert!(right.velocity < 0, "{right:?}");
    assert_eq!(left.angle_counts, right.angle_counts);
}
