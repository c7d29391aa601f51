//! The stored sensor calibration (WIRE.md §5 "Calibration"): a device without a valid one
//! refuses to arm; `WriteCalibration` only while disarmed and only in range; the record in
//! force corrects every sample; the board's store sees each change once.

mod common;

use std::sync::atomic::{AtomicU32, Ordering};

use common::{Rig, Si};
use kneexo_protocol::calibration::{CALIBRATION_IMAGE_LEN, MAX_ZERO_OFFSET_COUNTS};
use kneexo_protocol::{
    CalibrationRecord, Command, DeviceMessage, Mode, NackReason, StoredCalibration,
};

fn read(rig: &mut Rig) -> StoredCalibration {
    match rig.request(Command::ReadCalibration) {
        DeviceMessage::Calibration { stored, .. } => stored,
        other => panic!("expected a calibration answer, got {other:?}"),
    }
}

/// A rig whose board found `stored` at boot, connected.
fn booted_with(stored: StoredCalibration) -> Rig {
    let mut rig = Rig::new();
    rig.ctl.load_calibration(stored);
    rig.ticks(5);
    let reply = rig.request(Command::Hello {
        protocol_version: kneexo_protocol::PROTOCOL_VERSION,
        schema_id: kneexo_protocol::SCHEMA_ID,
    });
    assert!(matches!(reply, DeviceMessage::HelloReply(r) if r.accepted));
    rig
}

fn offset_record() -> CalibrationRecord {
    CalibrationRecord {
        angle_zero_counts: [1024 + 50, 1024 - 30],
        pressure_zero_adc: 102 + 7,
        force_zero_adc: [512 - 12, 512 + 20],
    }
}

#[test]
fn an_erased_store_refuses_arm_until_a_calibration_is_written() {
    let erased = CalibrationRecord::from_image(&[0xFF; CALIBRATION_IMAGE_LEN]);
    let mut rig = booted_with(erased);
    assert_eq!(read(&mut rig), StoredCalibration::Missing);
    for mode in [Mode::Unassisted, Mode::Assisted, Mode::Bench] {
        rig.ok(Command::SetMode(mode));
        rig.refused(Command::Arm, NackReason::NotCalibrated);
        assert!(!rig.ctl.armed());
    }
    rig.ok(Command::WriteCalibration(CalibrationRecord::NOMINAL));
    assert_eq!(
        read(&mut rig),
        StoredCalibration::Valid(CalibrationRecord::NOMINAL)
    );
    rig.ok(Command::Arm);
    assert!(rig.ctl.armed());
}

#[test]
fn a_record_with_a_damaged_crc_or_another_version_refuses_arm() {
    let mut image = offset_record().to_image();
    image[CALIBRATION_IMAGE_LEN - 1] ^= 0x01;
    let mut rig = booted_with(CalibrationRecord::from_image(&image));
    assert_eq!(read(&mut rig), StoredCalibration::Corrupt);
    rig.refused(Command::Arm, NackReason::NotCalibrated);

    let mut rig = booted_with(StoredCalibration::OtherVersion { version: 9 });
    assert_eq!(
        read(&mut rig),
        StoredCalibration::OtherVersion { version: 9 }
    );
    rig.refused(Command::Arm, NackReason::NotCalibrated);
}

#[test]
fn writing_is_refused_while_armed_and_out_of_range_and_changes_nothing() {
    let mut rig = Rig::armed(Mode::Assisted);
    rig.refused(
        Command::WriteCalibration(offset_record()),
        NackReason::NotDisarmed,
    );
    assert_eq!(
        read(&mut rig),
        StoredCalibration::Valid(CalibrationRecord::NOMINAL)
    );
    rig.ok(Command::Disarm);
    let far = CalibrationRecord {
        force_zero_adc: [512 + MAX_ZERO_OFFSET_COUNTS + 1, 512],
        ..offset_record()
    };
    rig.refused(Command::WriteCalibration(far), NackReason::InvalidValue);
    let bad_angle = CalibrationRecord {
        angle_zero_counts: [4096, 0],
        ..offset_record()
    };
    rig.refused(
        Command::WriteCalibration(bad_angle),
        NackReason::InvalidValue,
    );
    assert_eq!(
        read(&mut rig),
        StoredCalibration::Valid(CalibrationRecord::NOMINAL)
    );
}

#[test]
fn the_record_in_force_corrects_every_reading() {
    let mut rig = booted_with(StoredCalibration::Valid(CalibrationRecord::NOMINAL));
    let r = offset_record();
    // The sensors read exactly the record's zeros: straight knees, vented, unloaded.
    rig.set_raw(kneexo_protocol::plant::SensorSample {
        angle_counts: r.angle_zero_counts,
        pressure_adc: r.pressure_zero_adc,
        force_adc: r.force_zero_adc,
    });
    rig.ticks(20);
    let before = rig.last_telemetry();
    // Uncorrected: 50 counts are 77 mrad, 7 pressure counts ≈ 8.6 kPa, 12 counts ≈ 29 N.
    assert!(before.legs[0].knee_angle_mrad > 70);
    assert!(before.manifold_pressure_pa > 101_325 + 8_000);
    assert!(before.legs[0].cylinder_force_dn < -250);
    rig.ok(Command::WriteCalibration(r));
    rig.ticks(20);
    let after = rig.last_telemetry();
    for leg in after.legs {
        assert_eq!(leg.knee_angle_mrad, 0);
        assert!(leg.cylinder_force_dn.abs() <= 12, "{leg:?}");
    }
    // Within the half count the nominal zero rounds away (102.3 counts is the atmosphere).
    assert!(after.manifold_pressure_pa.abs_diff(101_325) < 600);
    // A seated knee on the corrected encoder reads its angle from the new zero.
    let mut seated = Si::SEATED_AMBIENT.sample();
    seated.angle_counts[0] += 50;
    rig.set_raw(seated);
    rig.ticks(300);
    let deg = rig.last_telemetry().legs[0].knee_angle_mrad as f32 / 1000.0;
    assert!(
        (deg.to_degrees() - 100.0).abs() < 0.2,
        "{}",
        deg.to_degrees()
    );
}

#[test]
fn a_record_found_at_boot_corrects_the_readings_from_the_first_tick() {
    let r = offset_record();
    let mut rig = booted_with(StoredCalibration::Valid(r));
    assert_eq!(read(&mut rig), StoredCalibration::Valid(r));
    // The sensors read exactly the record's zeros: straight knees, vented, unloaded.
    rig.set_raw(kneexo_protocol::plant::SensorSample {
        angle_counts: r.angle_zero_counts,
        pressure_adc: r.pressure_zero_adc,
        force_adc: r.force_zero_adc,
    });
    rig.ticks(20);
    let t = rig.last_telemetry();
    for leg in t.legs {
        assert_eq!(leg.knee_angle_mrad, 0, "{leg:?}");
        assert!(leg.cylinder_force_dn.abs() <= 12, "{leg:?}");
    }
    // (Uncorrected, or with the nominal zeros, the left knee would read 77 mrad there.)
    assert!(t.manifold_pressure_pa.abs_diff(101_325) < 600, "{t:?}");
}

static STORED: AtomicU32 = AtomicU32::new(0);

fn store(record: &CalibrationRecord) {
    assert!(record.is_valid());
    STORED.fetch_add(1, Ordering::SeqCst);
}

#[test]
fn the_store_sees_each_change_once() {
    let mut rig = booted_with(StoredCalibration::Missing);
    rig.ctl.set_calibration_store(store);
    rig.ok(Command::WriteCalibration(offset_record()));
    rig.ok(Command::WriteCalibration(offset_record()));
    assert_eq!(
        STORED.load(Ordering::SeqCst),
        1,
        "an unchanged record is not stored"
    );
    rig.ok(Command::WriteCalibration(CalibrationRecord::NOMINAL));
    assert_eq!(STORED.load(Ordering::SeqCst), 2);
    rig.refused(
        Command::WriteCalibration(CalibrationRecord {
            pressure_zero_adc: 0,
            ..CalibrationRecord::NOMINAL
        }),
        NackReason::InvalidValue,
    );
    assert_eq!(STORED.load(Ordering::SeqCst), 2);
}

/// As the Mega 2560 runs the core: deferred framing (one message framed after each tick)
/// and the split receive path. The write is answered, and the step its new zeros make in
/// the corrected readings (20 load-cell counts ≈ 48 N in one tick, beyond the jump rule)
/// is not taken for a sensor fault: the device arms.
#[test]
fn a_write_is_answered_under_deferred_framing_and_its_step_is_no_sensor_jump() {
    let mut rig = booted_with(StoredCalibration::Valid(CalibrationRecord::NOMINAL));
    rig.defer_framing(1);
    rig.split_receive = true;
    rig.ok(Command::WriteCalibration(offset_record()));
    rig.ticks(50);
    assert!(rig.ctl.faults().is_empty(), "{:?}", rig.ctl.faults());
    rig.ok(Command::SetMode(Mode::Assisted));
    rig.ok(Command::Arm);
    assert_eq!(read(&mut rig), StoredCalibration::Valid(offset_record()));
}
