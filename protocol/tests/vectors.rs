//! Exact-byte vectors: every message kind of every message set, as WIRE.md lists them.
//!
//! The hex in WIRE.md comes from `tools/wire_vectors.py`, an independent reference encoder
//! written from the specification (its own varint, zigzag, CRC-32C and COBS). This test
//! holds the Rust encoder and decoder to those bytes, in both directions, and requires the
//! table here and the vectors in WIRE.md to name the same set.

mod common;

use std::collections::BTreeMap;

use kneexo_protocol::plant::{BoardToPlant, PlantToBoard, SensorSample};
use kneexo_protocol::sim::{
    Chamber, Cue, Legs, LinkDamage, LinkSetup, Motion, PlantFault, PlantSetup, SimCommand, SimPump,
    SimRefusal, SimReply, SimRequest,
};
use kneexo_protocol::*;
use serde::{Serialize, de::DeserializeOwned};

use common::frame_of;

/// A message of any set, so one table holds them all.
#[derive(Debug)]
enum Any {
    Host(HostToDevice),
    Device(DeviceToHost),
    SimReq(SimRequest),
    SimRep(SimReply),
    Plant(PlantToBoard),
    Board(BoardToPlant),
}

fn host(request_id: u16, command: Command) -> Any {
    Any::Host(HostToDevice {
        request_id,
        command,
    })
}

fn device(seq: u16, message: DeviceMessage) -> Any {
    Any::Device(DeviceToHost { seq, message })
}

fn event(seq: u16, time_us: u64, kind: EventKind) -> Any {
    device(seq, DeviceMessage::Event(Event { time_us, kind }))
}

fn sim(request_id: u16, command: SimCommand) -> Any {
    Any::SimReq(SimRequest {
        request_id,
        command,
    })
}

fn inject(request_id: u16, fault: PlantFault) -> Any {
    sim(request_id, SimCommand::InjectFault(fault))
}

fn leg(knee_angle_mrad: i16, knee_velocity_mrad_s: i16, cylinder_force_dn: i16) -> LegTelemetry {
    LegTelemetry {
        knee_angle_mrad,
        knee_velocity_mrad_s,
        cylinder_force_dn,
        phase: Phase::Torque,
    }
}

fn actuators(bits: u8) -> Actuators {
    Actuators::from_bits(bits).unwrap()
}

fn table() -> Vec<(&'static str, Any)> {
    let config = Config {
        pressure_setpoint_pa: 421_325,
        pressure_hysteresis_pa: 10_000,
        thresholds: Thresholds {
            seated_angle_mrad: 1_500,
            standing_angle_mrad: 300,
            rise_velocity_mrad_s: 400,
            dwell_ms: 100,
            air_return_ms: 800,
            velocity_filter_ms: 20,
        },
        heartbeat_timeout_ms: 250,
        telemetry_period_ms: 10,
    };
    let telemetry = Telemetry {
        time_us: 152_345_000,
        legs: [leg(1867, -1520, 1890), leg(1859, -1498, 1874)],
        manifold_pressure_pa: 286_325,
        actuators: Actuators::SAFE
            .with_leg(Leg::Left, LegValves::TORQUE)
            .with_leg(Leg::Right, LegValves::TORQUE),
        mode: Mode::Assisted,
        armed: true,
        faults: FaultFlags::NONE,
        worst_step_us: 212,
        mean_step_us: 87,
        overruns: 0,
        link: LinkCounters {
            rx_frames: 1523,
            rx_errors: RxErrors::default(),
            tx_dropped: 0,
        },
    };
    let record = CalibrationRecord {
        angle_zero_counts: [1_100, 990],
        pressure_zero_adc: 98,
        force_zero_adc: [520, 505],
    };
    vec![
        (
            "host.hello",
            host(
                1,
                Command::Hello {
                    protocol_version: PROTOCOL_VERSION,
                    schema_id: SCHEMA_ID,
                },
            ),
        ),
        ("host.heartbeat", host(2, Command::Heartbeat)),
        ("host.set_mode", host(3, Command::SetMode(Mode::Assisted))),
        ("host.configure", host(4, Command::Configure(config))),
        ("host.arm", host(5, Command::Arm)),
        ("host.disarm", host(6, Command::Disarm)),
        ("host.emergency_stop", host(7, Command::EmergencyStop)),
        ("host.clear_fault", host(8, Command::ClearFault)),
        ("host.ping", host(9, Command::Ping { nonce: 0xDEAD_BEEF })),
        ("host.read_config", host(11, Command::ReadConfig)),
        ("host.read_calibration", host(12, Command::ReadCalibration)),
        (
            "host.write_calibration",
            host(13, Command::WriteCalibration(record)),
        ),
        (
            "host.bench",
            host(
                10,
                Command::Bench {
                    actuators: actuators(0b10_0011),
                },
            ),
        ),
        (
            "device.hello_reply",
            device(
                0,
                DeviceMessage::HelloReply(HelloReply {
                    request_id: 1,
                    protocol_version: PROTOCOL_VERSION,
                    schema_id: SCHEMA_ID,
                    accepted: true,
                    firmware_version: FirmwareVersion {
                        major: 0,
                        minor: 1,
                        patch: 0,
                    },
                    board: Board::HostSimulator,
                    control_rate_hz: 1000,
                    reset_cause: ResetCause::Watchdog,
                }),
            ),
        ),
        (
            "device.ack",
            device(1, DeviceMessage::Ack { request_id: 3 }),
        ),
        (
            "device.nack",
            device(
                2,
                DeviceMessage::Nack {
                    request_id: 4,
                    reason: NackReason::AboveCeiling,
                },
            ),
        ),
        (
            "device.nack.heartbeat_not_resumed",
            device(
                3,
                DeviceMessage::Nack {
                    request_id: 8,
                    reason: NackReason::HeartbeatNotResumed,
                },
            ),
        ),
        (
            "device.config",
            device(
                48,
                DeviceMessage::Config {
                    request_id: 11,
                    config,
                },
            ),
        ),
        (
            "device.calibration",
            device(
                49,
                DeviceMessage::Calibration {
                    request_id: 12,
                    stored: StoredCalibration::Valid(record),
                },
            ),
        ),
        (
            "device.calibration.missing",
            device(
                50,
                DeviceMessage::Calibration {
                    request_id: 12,
                    stored: StoredCalibration::Missing,
                },
            ),
        ),
        (
            "device.calibration.other_version",
            device(
                51,
                DeviceMessage::Calibration {
                    request_id: 12,
                    stored: StoredCalibration::OtherVersion { version: 2 },
                },
            ),
        ),
        (
            "device.nack.not_calibrated",
            device(
                52,
                DeviceMessage::Nack {
                    request_id: 5,
                    reason: NackReason::NotCalibrated,
                },
            ),
        ),
        (
            "device.telemetry",
            device(1234, DeviceMessage::Telemetry(telemetry)),
        ),
        (
            "device.event.phase_changed",
            event(
                40,
                150_001_000,
                EventKind::PhaseChanged {
                    leg: Leg::Left,
                    from: Phase::Charged,
                    to: Phase::Torque,
                    cause: Cause::RiseDetected,
                },
            ),
        ),
        (
            "device.event.mode_changed",
            event(
                41,
                1_000,
                EventKind::ModeChanged {
                    from: Mode::Unassisted,
                    to: Mode::Assisted,
                },
            ),
        ),
        (
            "device.event.arm_changed",
            event(42, 2_000, EventKind::ArmChanged { armed: true }),
        ),
        (
            "device.event.fault_raised",
            event(
                43,
                3_000,
                EventKind::FaultRaised {
                    fault: Fault::HeartbeatLost,
                },
            ),
        ),
        (
            "device.event.fault_cleared",
            event(
                44,
                4_000,
                EventKind::FaultCleared {
                    fault: Fault::HeartbeatLost,
                },
            ),
        ),
        (
            "device.event.watchdog_expired",
            event(45, 5_000, EventKind::WatchdogExpired { silent_ms: 251 }),
        ),
        (
            "device.event.pump_changed",
            event(
                46,
                6_000,
                EventKind::PumpChanged {
                    on: false,
                    pump_on_total_ms: 7_212,
                },
            ),
        ),
        (
            "device.pong",
            device(
                47,
                DeviceMessage::Pong {
                    request_id: 9,
                    nonce: 0xDEAD_BEEF,
                },
            ),
        ),
        (
            "sim.cue",
            sim(
                1,
                SimCommand::Cue(Cue {
                    legs: Legs::Both,
                    motion: Motion::StandUp,
                    duration_ms: 1_800,
                }),
            ),
        ),
        (
            "sim.inject.leak",
            inject(
                2,
                PlantFault::Leak {
                    chamber: Chamber::PamLeft,
                    diameter_um: 300,
                },
            ),
        ),
        (
            "sim.inject.valve_stuck",
            inject(
                3,
                PlantFault::ValveStuck {
                    valve: Valve::Right2,
                    position: ValvePosition::Two,
                },
            ),
        ),
        (
            "sim.inject.pump_weak",
            inject(4, PlantFault::PumpWeak { flow_percent: 40 }),
        ),
        (
            "sim.inject.sensor_stuck",
            inject(
                5,
                PlantFault::SensorStuck {
                    sensor: Sensor::Pressure,
                },
            ),
        ),
        (
            "sim.inject.sensor_offset",
            inject(
                6,
                PlantFault::SensorOffset {
                    sensor: Sensor::AngleLeft,
                    offset_counts: -25,
                },
            ),
        ),
        (
            "sim.inject.sensor_noisy",
            inject(
                7,
                PlantFault::SensorNoisy {
                    sensor: Sensor::ForceRight,
                    sigma_counts: 12,
                },
            ),
        ),
        (
            "sim.inject.sensor_disconnected",
            inject(
                8,
                PlantFault::SensorDisconnected {
                    sensor: Sensor::AngleRight,
                },
            ),
        ),
        ("sim.clear_faults", sim(9, SimCommand::ClearFaults)),
        ("sim.status", sim(10, SimCommand::Status)),
        (
            "sim.reset",
            sim(
                11,
                SimCommand::Reset(PlantSetup {
                    pump: SimPump::Bd07a35l,
                    seated_angle_urad: Some(1_618_443),
                    right_leg_delay_us: 150_000,
                    right_seated_offset_urad: -20_000,
                    tremor_urad: 2_000,
                    seed: 7,
                }),
            ),
        ),
        ("sim.set_link", sim(12, SimCommand::SetLink(LINK))),
        ("sim.get_link", sim(13, SimCommand::GetLink)),
        (
            "sim.get_link_counters",
            sim(14, SimCommand::GetLinkCounters),
        ),
        (
            "sim.cut_link",
            sim(15, SimCommand::CutLink { duration_ms: 600 }),
        ),
        (
            "sim.reply.link",
            Any::SimRep(SimReply::Link {
                request_id: 13,
                setup: LINK,
            }),
        ),
        (
            "sim.reply.link_counters",
            Any::SimRep(SimReply::LinkCounters {
                request_id: 14,
                to_device: LinkDamage {
                    bytes: 3_644,
                    flipped_bits: 7,
                    dropped: 0,
                    duplicated: 0,
                    cut: 0,
                },
                to_host: LinkDamage {
                    bytes: 75_661,
                    flipped_bits: 57,
                    dropped: 9,
                    duplicated: 6,
                    cut: 0,
                },
                input_waited_ticks: 3_412,
            }),
        ),
        (
            "sim.reply.ack",
            Any::SimRep(SimReply::Ack { request_id: 1 }),
        ),
        (
            "sim.reply.nack",
            Any::SimRep(SimReply::Nack {
                request_id: 2,
                reason: SimRefusal::InvalidValue,
            }),
        ),
        (
            "sim.reply.status",
            Any::SimRep(SimReply::Status {
                request_id: 10,
                sim_time_us: 12_500_000,
                knee_angle_mrad: [1867, 0],
                injected_faults: 1,
            }),
        ),
        (
            "plant.sample",
            Any::Plant(PlantToBoard::Sample {
                tick: 4242,
                sample: SensorSample {
                    angle_counts: [2889, 2889],
                    pressure_adc: 392,
                    force_adc: [526, 526],
                },
            }),
        ),
        (
            "plant.outputs",
            Any::Board(BoardToPlant::Outputs {
                tick: 4242,
                actuators: actuators(0b10_1010),
            }),
        ),
    ]
}

const LINK: LinkSetup = LinkSetup {
    baud: 115_200,
    flip_ppb: 100_000,
    drop_ppb: 0,
    dup_ppb: 1_000,
    delay_us: 5_000,
    seed: 3,
};

struct Vector {
    payload: Vec<u8>,
    frame: Vec<u8>,
}

fn parse_hex(line: &str) -> Vec<u8> {
    line.split_whitespace()
        .map(|h| u8::from_str_radix(h, 16).unwrap_or_else(|_| panic!("bad hex {h:?}")))
        .collect()
}

fn wire_md_vectors() -> BTreeMap<String, Vector> {
    let text = include_str!("../WIRE.md");
    let mut out = BTreeMap::new();
    let mut lines = text.lines();
    while let Some(line) = lines.next() {
        let Some(name) = line.strip_prefix("vector:") else {
            continue;
        };
        let payload = lines
            .next()
            .and_then(|l| l.strip_prefix("payload:"))
            .expect("payload line");
        let frame = lines
            .next()
            .and_then(|l| l.strip_prefix("frame:"))
            .expect("frame line");
        let prev = out.insert(
            name.trim().to_string(),
            Vector {
                payload: parse_hex(payload),
                frame: parse_hex(frame),
            },
        );
        assert!(prev.is_none(), "vector {name} twice in WIRE.md");
    }
    out
}

fn check<T>(name: &str, msg: &T, v: &Vector)
where
    T: Serialize + DeserializeOwned + kneexo_protocol::Channel + PartialEq + core::fmt::Debug,
{
    let payload = postcard::to_allocvec(msg).unwrap();
    assert_eq!(
        hex(&payload),
        hex(&v.payload),
        "{name}: payload differs from WIRE.md\n  message: {msg:?}"
    );
    let mut wire = [0u8; frame::MAX_FRAME_LEN];
    let n = frame::encode(msg, &mut wire).unwrap();
    assert_eq!(
        hex(&wire[..n]),
        hex(&v.frame),
        "{name}: frame differs from WIRE.md"
    );
    let mut decoder = Decoder::<T>::new();
    match decoder.feed(&v.frame) {
        Feed::Message { message, rest } => {
            assert_eq!(
                &message, msg,
                "{name}: WIRE.md frame decodes to another message"
            );
            assert!(rest.is_empty());
        }
        other => panic!("{name}: WIRE.md frame does not decode: {other:?}"),
    }
}

fn hex(b: &[u8]) -> String {
    b.iter()
        .map(|x| format!("{x:02x}"))
        .collect::<Vec<_>>()
        .join(" ")
}

#[test]
fn every_message_matches_its_wire_md_vector() {
    let vectors = wire_md_vectors();
    let table = table();
    let names: Vec<&str> = table.iter().map(|(n, _)| *n).collect();
    let documented: Vec<&str> = vectors.keys().map(String::as_str).collect();
    let mut sorted = names.clone();
    sorted.sort_unstable();
    assert_eq!(
        sorted, documented,
        "the vectors in WIRE.md and in this test differ"
    );
    for (name, msg) in &table {
        let v = &vectors[*name];
        match msg {
            Any::Host(m) => check(name, m, v),
            Any::Device(m) => check(name, m, v),
            Any::SimReq(m) => check(name, m, v),
            Any::SimRep(m) => check(name, m, v),
            Any::Plant(m) => check(name, m, v),
            Any::Board(m) => check(name, m, v),
        }
    }
}

#[test]
fn every_command_device_message_and_event_kind_has_a_vector() {
    // Variant counts, kept honest by exhaustive matches: adding a variant breaks the build
    // here until a vector is added.
    let table = table();
    let mut commands = [false; 13];
    let mut device_msgs = [false; 8];
    let mut events = [false; 7];
    for (_, m) in &table {
        match m {
            Any::Host(h) => {
                commands[match h.command {
                    Command::Hello { .. } => 0,
                    Command::Heartbeat => 1,
                    Command::SetMode(_) => 2,
                    Command::Configure(_) => 3,
                    Command::Arm => 4,
                    Command::Disarm => 5,
                    Command::EmergencyStop => 6,
                    Command::ClearFault => 7,
                    Command::Ping { .. } => 8,
                    Command::Bench { .. } => 9,
                    Command::ReadConfig => 10,
                    Command::ReadCalibration => 11,
                    Command::WriteCalibration(_) => 12,
                }] = true
            }
            Any::Device(d) => {
                device_msgs[match d.message {
                    DeviceMessage::HelloReply(_) => 0,
                    DeviceMessage::Ack { .. } => 1,
                    DeviceMessage::Nack { .. } => 2,
                    DeviceMessage::Telemetry(_) => 3,
                    DeviceMessage::Event(e) => {
                        events[match e.kind {
                            EventKind::PhaseChanged { .. } => 0,
                            EventKind::ModeChanged { .. } => 1,
                            EventKind::ArmChanged { .. } => 2,
                            EventKind::FaultRaised { .. } => 3,
                            EventKind::FaultCleared { .. } => 4,
                            EventKind::WatchdogExpired { .. } => 5,
                            EventKind::PumpChanged { .. } => 6,
                        }] = true;
                        4
                    }
                    DeviceMessage::Pong { .. } => 5,
                    DeviceMessage::Config { .. } => 6,
                    DeviceMessage::Calibration { .. } => 7,
                }] = true
            }
            _ => {}
        }
    }
    assert!(
        commands.iter().all(|&x| x),
        "a command kind lacks a vector: {commands:?}"
    );
    assert!(
        device_msgs.iter().all(|&x| x),
        "a device message lacks a vector"
    );
    assert!(events.iter().all(|&x| x), "an event kind lacks a vector");
}

#[test]
fn crc32c_is_the_castagnoli_check_value() {
    // The CRC catalogue's check value of CRC-32/ISCSI over "123456789".
    assert_eq!(frame::checksum(b"123456789"), 0xE306_9283);
}

#[test]
fn a_frame_with_a_corrupted_crc_is_rejected_and_the_next_one_still_decodes() {
    let vectors = wire_md_vectors();
    let good = &vectors["host.heartbeat"].frame;
    let mut bad = good.clone();
    bad[4] ^= 0x01; // inside the CRC trailer
    let mut stream = bad.clone();
    stream.extend_from_slice(good);
    let mut decoder = Decoder::<HostToDevice>::new();
    let Feed::Error { error, rest } = decoder.feed(&stream) else {
        panic!("the corrupted frame was accepted")
    };
    assert_eq!(error, DecodeError::Crc);
    assert!(matches!(decoder.feed(rest), Feed::Message { .. }));
    assert_eq!(decoder.stats().crc_errors, 1);
    assert_eq!(decoder.stats().frames, 1);
}

/// WIRE.md §3: a varint must be in its shortest form. `88 00` is 8 in two bytes; postcard's
/// own decoder takes it, the receiver refuses the frame as an invalid payload. The same
/// message in its one encoding decodes.
#[test]
fn a_varint_not_in_its_shortest_form_is_an_invalid_payload() {
    // request id 8 as `88 00`, then Heartbeat; and request id 1, then Ping with its nonce 5
    // as `85 80 00`.
    for long in [&[0x88, 0x00, 0x01][..], &[0x01, 0x08, 0x85, 0x80, 0x00]] {
        let mut decoder = Decoder::<HostToDevice>::new();
        let wire = frame_of(HostToDevice::LINK_BYTE, long);
        assert!(
            matches!(
                decoder.feed(&wire),
                Feed::Error {
                    error: DecodeError::Payload,
                    ..
                }
            ),
            "{long:02x?} was taken"
        );
        assert_eq!(decoder.stats().payload_errors, 1);
        assert_eq!(decoder.stats().rx_errors().payload, 1);
    }
    for short in [&[0x08, 0x01][..], &[0x01, 0x08, 0x05]] {
        let mut decoder = Decoder::<HostToDevice>::new();
        let wire = frame_of(HostToDevice::LINK_BYTE, short);
        assert!(
            matches!(decoder.feed(&wire), Feed::Message { .. }),
            "{short:02x?}"
        );
    }
}

/// The same rule on the device's link, whose decoder checks a payload by serializing its
/// message again: `seq` 8 as `88 00` before an ack of request 1, and a pong whose nonce 5
/// is `85 80 00` at the payload's end, are invalid payloads; their shortest forms decode.
#[test]
fn a_device_message_with_a_varint_not_in_its_shortest_form_is_an_invalid_payload() {
    let ack = DeviceToHost {
        seq: 8,
        message: DeviceMessage::Ack { request_id: 1 },
    };
    let pong = DeviceToHost {
        seq: 1,
        message: DeviceMessage::Pong {
            request_id: 1,
            nonce: 5,
        },
    };
    for (long, short, message) in [
        (&[0x88, 0x00, 0x01, 0x01][..], &[0x08, 0x01, 0x01][..], ack),
        (
            &[0x01, 0x05, 0x01, 0x85, 0x80, 0x00],
            &[0x01, 0x05, 0x01, 0x05],
            pong,
        ),
    ] {
        assert_eq!(postcard::to_allocvec(&message).unwrap(), short);
        let mut decoder = Decoder::<DeviceToHost>::new();
        let wire = frame_of(DeviceToHost::LINK_BYTE, long);
        assert!(
            matches!(
                decoder.feed(&wire),
                Feed::Error {
                    error: DecodeError::Payload,
                    ..
                }
            ),
            "{long:02x?} was taken"
        );
        assert_eq!(decoder.stats().payload_errors, 1);
        let wire = frame_of(DeviceToHost::LINK_BYTE, short);
        assert!(
            matches!(decoder.feed(&wire), Feed::Message { message: m, .. } if m == message),
            "{short:02x?}"
        );
    }
}
