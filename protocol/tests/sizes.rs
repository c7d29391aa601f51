//! Frame-size budget of the telemetry stream (WIRE.md §8): the full two-leg telemetry frame
//! fits 51 bytes on the wire over a long session, and every message's largest form fits the
//! frame limit.

use kneexo_protocol::*;

fn frame_len<T: serde::Serialize + Channel>(msg: &T) -> usize {
    let mut buf = [0u8; frame::MAX_FRAME_LEN];
    frame::encode(msg, &mut buf).expect("fits")
}

fn leg(angle: i16, velocity: i16, force: i16) -> LegTelemetry {
    LegTelemetry {
        knee_angle_mrad: angle,
        knee_velocity_mrad_s: velocity,
        cylinder_force_dn: force,
        phase: Phase::Damper,
    }
}

/// The corner WIRE.md names: 9.5 h of device time, the sequence number past 16 384, two
/// million frames received, every error counter at 127, a mean and worst step of 16 ms, a flexed knee moving at 8.19 rad/s and
/// the largest force the 8-bar cylinder can make, two faults latched.
#[test]
fn two_leg_telemetry_fits_51_bytes_over_a_long_session() {
    let msg = DeviceToHost {
        seq: u16::MAX,
        message: DeviceMessage::Telemetry(Telemetry {
            time_us: (1 << 35) - 1,
            legs: [leg(2356, -8191, 3927), leg(-174, 8191, -3927)],
            manifold_pressure_pa: 901_325,
            actuators: Actuators::from_bits(Actuators::VALID_BITS).unwrap(),
            mode: Mode::Bench,
            armed: true,
            faults: FaultFlags::NONE
                .with(Fault::PumpTimeout)
                .with(Fault::HeartbeatLost),
            worst_step_us: 16_383,
            mean_step_us: 16_383,
            overruns: 127,
            link: LinkCounters {
                rx_frames: 2_097_151,
                rx_errors: RxErrors {
                    too_long: 127,
                    cobs: 127,
                    too_short: 127,
                    crc: 127,
                    payload: 127,
                },
                tx_dropped: 127,
            },
        }),
    };
    let n = frame_len(&msg);
    assert!(n <= 51, "long-session telemetry frame is {n} bytes");
}

#[test]
fn largest_telemetry_fits_the_frame_limit() {
    let big = leg(i16::MIN, i16::MIN, i16::MIN);
    let msg = DeviceToHost {
        seq: u16::MAX,
        message: DeviceMessage::Telemetry(Telemetry {
            time_us: u64::MAX,
            legs: [big, big],
            manifold_pressure_pa: u32::MAX,
            actuators: Actuators::from_bits(Actuators::VALID_BITS).unwrap(),
            mode: Mode::Bench,
            armed: true,
            faults: FaultFlags(u16::MAX),
            worst_step_us: u16::MAX,
            mean_step_us: u16::MAX,
            overruns: u32::MAX,
            link: LinkCounters {
                rx_frames: u32::MAX,
                rx_errors: RxErrors {
                    too_long: u16::MAX,
                    cobs: u16::MAX,
                    too_short: u16::MAX,
                    crc: u16::MAX,
                    payload: u16::MAX,
                },
                tx_dropped: u16::MAX,
            },
        }),
    };
    assert!(frame_len(&msg) <= frame::MAX_FRAME_LEN);
}

/// The simulator channel's largest requests and replies, every field at its widest.
#[test]
fn largest_simulator_messages_fit_the_frame_limit() {
    use kneexo_protocol::sim::*;
    let damage = LinkDamage {
        bytes: u32::MAX,
        flipped_bits: u32::MAX,
        dropped: u32::MAX,
        duplicated: u32::MAX,
        cut: u32::MAX,
    };
    let setup = LinkSetup {
        baud: u32::MAX,
        flip_ppb: u32::MAX,
        drop_ppb: u32::MAX,
        dup_ppb: u32::MAX,
        delay_us: u32::MAX,
        seed: u64::MAX,
    };
    let plant = PlantSetup {
        pump: SimPump::Bd07a35l,
        seated_angle_urad: Some(u32::MAX),
        right_leg_delay_us: u32::MAX,
        right_seated_offset_urad: i32::MIN,
        tremor_urad: u32::MAX,
        seed: u64::MAX,
    };
    for command in [SimCommand::Reset(plant), SimCommand::SetLink(setup)] {
        let n = frame_len(&SimRequest {
            request_id: u16::MAX,
            command,
        });
        assert!(n <= frame::MAX_FRAME_LEN, "{command:?}: {n} bytes");
    }
    for reply in [
        SimReply::Link {
            request_id: u16::MAX,
            setup,
        },
        SimReply::LinkCounters {
            request_id: u16::MAX,
            to_device: damage,
            to_host: damage,
            input_waited_ticks: u32::MAX,
        },
    ] {
        let n = frame_len(&reply);
        assert!(n <= frame::MAX_FRAME_LEN, "{reply:?}: {n} bytes");
    }
}
