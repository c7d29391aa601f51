//! `kneexo calibrate` and the calibration check of every session: the procedure finds
//! offsets given to the simulated plant's sensors and stores them on the device; a device
//! without a valid calibration is refused before anything arms it on hardware (here: the
//! virtual exo behind a transport that hides its simulator, as a served exo without
//! `--sim-control` is treated); a simulated one is given its plant's zeros.

use std::path::{Path, PathBuf};

use kneexo_harness::calibrate::{
    self, CalibrateError, CalibrateOptions, Pose, SimulatedSubject, Subject,
};
use kneexo_harness::scenario::Scenario;
use kneexo_harness::session::{Interrupt, Session, SessionError};
use kneexo_harness::targets::sim::{SimTarget, VirtualExo, plant_params, plant_setup};
use kneexo_harness::targets::transport::{SimulatorChannel, TargetSpec, Transport, TransportError};
use kneexo_harness::trace::{FORMAT, FORMAT_VERSION, Header, Record, Trace, TraceWriter};
use kneexo_protocol::sim::{PlantFault, SimCommand};
use kneexo_protocol::{
    CalibrationRecord, Command, DeviceMessage, PROTOCOL_VERSION, SCHEMA_ID, Sensor,
    StoredCalibration,
};

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("kneexo-calibrate-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn header() -> Header {
    Header {
        format: FORMAT.into(),
        format_version: FORMAT_VERSION,
        scenario: "test".into(),
        scenario_file: String::new(),
        scenario_source: String::new(),
        target: "sim".into(),
        seed: 1,
        harness_version: env!("CARGO_PKG_VERSION").into(),
        protocol_version: PROTOCOL_VERSION,
        schema_id: SCHEMA_ID,
        started_unix_s: None,
        firmware_sha256: None,
        emulator: None,
        unlike_sim: Vec::new(),
        identified: Vec::new(),
    }
}

fn scenario() -> Scenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper-assisted.toml");
    Scenario::load(&path, kneexo_firmware::DEFAULT_CONFIG).unwrap()
}

/// The virtual exo whose firmware holds `stored`, with the scenario's plant.
fn sim_with(stored: StoredCalibration) -> SimTarget {
    let s = scenario();
    let exo =
        VirtualExo::with_calibration(plant_params(&plant_setup(&s.sim, s.seed)), s.seed, stored)
            .unwrap();
    SimTarget::with_exo(exo)
}

/// A transport that hides the simulator: the harness takes it for hardware.
struct AsHardware(SimTarget);

impl Transport for AsHardware {
    fn describe(&self) -> String {
        "serial:/dev/ttyACM0".into()
    }
    fn now_s(&self) -> f64 {
        self.0.now_s()
    }
    fn send(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        self.0.send(bytes)
    }
    fn wait(&mut self, until_s: f64, rx: &mut Vec<u8>) -> Result<(), TransportError> {
        self.0.wait(until_s, rx)
    }
    fn simulator(&mut self) -> Option<&mut dyn SimulatorChannel> {
        None
    }
}

/// The records a trace file holds.
fn records(path: &Path) -> Vec<Record> {
    Trace::read(path).unwrap().records
}

fn sent(records: &[Record], command: Command) -> bool {
    records
        .iter()
        .any(|r| matches!(r, Record::Sent { message, .. } if message.command == command))
}

#[test]
fn calibrate_finds_offsets_given_to_the_plants_sensors_and_stores_them() {
    let trace = tmp("offsets.jsonl");
    let done = calibrate::run(&CalibrateOptions {
        target: TargetSpec::Sim,
        sim_control: None,
        trace: trace.clone(),
        samples: 100,
        yes: false,
        sim_offsets: vec![
            (Sensor::Pressure, 5),
            (Sensor::ForceLeft, -8),
            (Sensor::ForceRight, 11),
            (Sensor::AngleLeft, -21),
            (Sensor::AngleRight, 37),
        ],
        interrupt: Interrupt::new(),
    })
    .unwrap();
    let n = CalibrationRecord::NOMINAL;
    assert_eq!(done.before, StoredCalibration::Valid(n));
    // Encoder and pressure noise (0.5 and 0.3 count) average away over 100 frames: their
    // zeros are the offsets exactly (standing straight is 0 rad in the plant, the
    // atmosphere 102.3 counts).
    assert_eq!(done.after.angle_zero_counts, [1024 - 21, 1024 + 37]);
    assert_eq!(done.after.pressure_zero_adc, 102 + 5);
    // A load cell's true zero is 511.5 counts (mid-scale of 1023): its mean over noisy
    // readings lies half a count from two integers, either is the zero.
    for (i, offset) in [-8i32, 11].into_iter().enumerate() {
        let zero = i32::from(done.after.force_zero_adc[i]);
        assert!(
            (511 + offset..=512 + offset).contains(&zero),
            "load cell {i}: zero {zero}"
        );
    }
    // What the procedure measured before its record: the offsets in SI.
    let bar = (done.vented.pressure_pa - 101_325.0) / 1e5;
    assert!((0.055..0.07).contains(&bar), "{bar} bar vented");
    assert!(done.vented.force_n[0] < -15.0 && done.vented.force_n[1] > 22.0);
    assert!((done.sitting.angle_rad[0] - done.standing.angle_rad[0]).to_degrees() > 100.0);
    // Written, read back, and in the trace: the request and the device's answer.
    let rs = records(&trace);
    assert!(sent(&rs, Command::WriteCalibration(done.after)));
    assert!(
        rs.iter()
            .any(|r| matches!(r, Record::Received { message, .. }
        if matches!(message.message, DeviceMessage::Calibration { stored, .. }
            if stored == StoredCalibration::Valid(done.after))))
    );
}

/// After the offsets' calibration the device reads zero again where it read the offsets.
#[test]
fn a_calibrated_device_reads_zero_at_its_zeros() {
    let mut target = sim_with(StoredCalibration::Valid(CalibrationRecord::NOMINAL));
    let mut writer = TraceWriter::create(&tmp("rezero.jsonl"), header()).unwrap();
    let mut session = Session::new(&mut target, &mut writer, Interrupt::new());
    for (sensor, offset_counts) in [(Sensor::Pressure, -6), (Sensor::ForceLeft, 9)] {
        session
            .sim(SimCommand::InjectFault(PlantFault::SensorOffset {
                sensor,
                offset_counts,
            }))
            .unwrap();
    }
    session.handshake().unwrap();
    let done = calibrate::calibrate(&mut session, &mut SimulatedSubject, 100).unwrap();
    assert_eq!(done.after.pressure_zero_adc, 96);
    let before = session.recording.telemetry.len();
    session.pump(session.now_s() + 1.0).unwrap();
    session.heartbeat_if_due().unwrap();
    let after: Vec<_> = session.recording.telemetry[before..]
        .iter()
        .map(|t| t.value)
        .collect();
    assert!(after.len() > 50);
    let mean = |f: &dyn Fn(&kneexo_protocol::Telemetry) -> f64| {
        after.iter().map(f).sum::<f64>() / after.len() as f64
    };
    let gauge_pa = mean(&|t| f64::from(t.manifold_pressure_pa)) - 101_325.0;
    // Within half a pressure count (611 Pa) and a load-cell count (2.4 N).
    assert!(gauge_pa.abs() < 611.0, "{gauge_pa} Pa gauge vented");
    let force_n = mean(&|t| f64::from(t.legs[0].cylinder_force_dn) / 10.0);
    assert!(force_n.abs() < 2.4, "{force_n} N unloaded");
}

#[test]
fn an_uncalibrated_device_is_refused_on_hardware_before_anything_arms_it() {
    let path = tmp("uncalibrated.jsonl");
    let mut target = AsHardware(sim_with(StoredCalibration::Missing));
    let mut writer = TraceWriter::create(&path, header()).unwrap();
    let result = {
        let mut session = Session::new(&mut target, &mut writer, Interrupt::new());
        let result = session.run(&scenario());
        assert_eq!(
            session.recording.calibration,
            Some(StoredCalibration::Missing)
        );
        result
    };
    writer.flush().unwrap();
    let e = result.unwrap_err();
    assert!(matches!(e, SessionError::NotCalibrated { .. }), "{e}");
    let text = e.to_string();
    assert!(
        text.starts_with("the device has no valid sensor calibration (missing: nothing stored)")
            && text.contains("kneexo calibrate --target serial:/dev/ttyACM0"),
        "{text}"
    );
    let rs = records(&path);
    assert!(sent(&rs, Command::ReadCalibration));
    assert!(!sent(&rs, Command::Arm), "no Arm went out");
    assert!(!sent(
        &rs,
        Command::SetMode(kneexo_protocol::Mode::Assisted)
    ));
}

#[test]
fn a_device_with_a_damaged_record_refuses_arm_itself() {
    let mut image = CalibrationRecord::NOMINAL.to_image();
    image[3] ^= 0x40;
    let mut target = AsHardware(sim_with(CalibrationRecord::from_image(&image)));
    let mut writer = TraceWriter::create(&tmp("corrupt.jsonl"), header()).unwrap();
    let mut session = Session::new(&mut target, &mut writer, Interrupt::new());
    session.handshake().unwrap();
    assert_eq!(
        session.recording.calibration,
        Some(StoredCalibration::Corrupt)
    );
    // Asked directly, the device refuses too.
    let reply = session.request(Command::Arm, "arming").unwrap();
    assert!(
        matches!(
            reply,
            DeviceMessage::Nack {
                reason: kneexo_protocol::NackReason::NotCalibrated,
                ..
            }
        ),
        "{reply:?}"
    );
}

#[test]
fn a_simulated_device_without_a_calibration_gets_its_plants_zeros_and_runs() {
    let mut target = sim_with(StoredCalibration::Missing);
    let path = tmp("sim-missing.jsonl");
    let mut writer = TraceWriter::create(&path, header()).unwrap();
    let mut session = Session::new(&mut target, &mut writer, Interrupt::new());
    session.run(&scenario()).unwrap();
    assert_eq!(
        session.recording.calibration,
        Some(StoredCalibration::Valid(CalibrationRecord::NOMINAL))
    );
    writer.flush().unwrap();
    assert!(sent(
        &records(&path),
        Command::WriteCalibration(CalibrationRecord::NOMINAL)
    ));
}

/// An operator who never stands up: the sit check finds no flexion, nothing is written.
struct StaysSeated;

impl Subject for StaysSeated {
    fn take(&mut self, _: &mut Session<'_>, _: Pose) -> Result<(), CalibrateError> {
        Ok(())
    }
}

#[test]
fn poses_not_taken_write_nothing() {
    let mut target = AsHardware(sim_with(StoredCalibration::Missing));
    let mut writer = TraceWriter::create(&tmp("seated.jsonl"), header()).unwrap();
    let mut session = Session::new(&mut target, &mut writer, Interrupt::new());
    session.handshake().unwrap();
    let e = calibrate::calibrate(&mut session, &mut StaysSeated, 50).unwrap_err();
    assert!(matches!(e, CalibrateError::Pose { leg: "left", .. }), "{e}");
    assert!(
        e.to_string().contains("is its encoder reversed or loose"),
        "{e}"
    );
    assert_eq!(
        calibrate::read(&mut session).unwrap(),
        StoredCalibration::Missing
    );
}

#[test]
fn writing_while_armed_is_refused() {
    let mut target = sim_with(StoredCalibration::Valid(CalibrationRecord::NOMINAL));
    let mut writer = TraceWriter::create(&tmp("armed.jsonl"), header()).unwrap();
    let mut session = Session::new(&mut target, &mut writer, Interrupt::new());
    session.handshake().unwrap();
    assert!(matches!(
        session.request(Command::Arm, "arming").unwrap(),
        DeviceMessage::Ack { .. }
    ));
    let other = CalibrationRecord {
        pressure_zero_adc: 110,
        ..CalibrationRecord::NOMINAL
    };
    let reply = session
        .request(Command::WriteCalibration(other), "the calibration")
        .unwrap();
    assert!(
        matches!(
            reply,
            DeviceMessage::Nack {
                reason: kneexo_protocol::NackReason::NotDisarmed,
                ..
            }
        ),
        "{reply:?}"
    );
    assert_eq!(
        calibrate::read(&mut session).unwrap(),
        StoredCalibration::Valid(CalibrationRecord::NOMINAL)
    );
}
