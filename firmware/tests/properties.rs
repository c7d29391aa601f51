//! Property tests over random sensor traces and command sequences (quinn-style: a
//! `Vec<Op>` drives the core). After every tick: no valve or pump energised while a fault
//! is latched; the safe state within one control period after the watchdog expires; the
//! setpoint never above its ceiling. No input may panic, and every frame the device sends
//! must decode. Deferred framing, framed before each next tick, sends the same bytes.

mod common;

use common::{Rig, Si};
use kneexo_firmware::CONTROL_PERIOD_US;
use kneexo_firmware::endpoint::Session;
use kneexo_firmware::limits::SETPOINT_CEILING_PA;
use kneexo_protocol::handshake::Identity;
use kneexo_protocol::plant::SensorSample;
use kneexo_protocol::{Actuators, Command, Config, Mode, Thresholds};
use proptest::prelude::*;

#[derive(Debug, Clone)]
enum Op {
    Ticks(u16),
    Silence(u16),
    Raw(SensorSample),
    Plausible(Si),
    Ramp { to_deg: f32, ms: u16 },
    Send(Command),
    Garbage(Vec<u8>),
}

fn mode() -> impl Strategy<Value = Mode> {
    prop_oneof![
        Just(Mode::Unassisted),
        Just(Mode::Assisted),
        Just(Mode::Bench)
    ]
}

fn config() -> impl Strategy<Value = Config> {
    (
        (0u32..800_000, 0u32..150_000),
        (-500i16..3_000, -500i16..3_000, -100i16..3_000),
        (0u16..3_000, 0u16..6_000, 0u16..600),
        (0u16..1_500, 0u16..100),
    )
        .prop_map(
            |((sp, hy), (seated, standing, rise), (dwell, ret, filt), (hb, tel))| Config {
                pressure_setpoint_pa: sp,
                pressure_hysteresis_pa: hy,
                thresholds: Thresholds {
                    seated_angle_mrad: seated,
                    standing_angle_mrad: standing,
                    rise_velocity_mrad_s: rise,
                    dwell_ms: dwell,
                    air_return_ms: ret,
                    velocity_filter_ms: filt,
                },
                heartbeat_timeout_ms: hb,
                telemetry_period_ms: tel,
            },
        )
}

fn command() -> impl Strategy<Value = Command> {
    let hello = Command::Hello {
        protocol_version: Identity::LOCAL.protocol_version,
        schema_id: Identity::LOCAL.schema_id,
    };
    prop_oneof![
        3 => Just(hello),
        1 => any::<u32>().prop_map(|schema_id| Command::Hello { protocol_version: Identity::LOCAL.protocol_version, schema_id }),
        2 => Just(Command::Heartbeat),
        3 => mode().prop_map(Command::SetMode),
        2 => config().prop_map(Command::Configure),
        4 => Just(Command::Arm),
        1 => Just(Command::Disarm),
        1 => Just(Command::EmergencyStop),
        3 => Just(Command::ClearFault),
        1 => any::<u32>().prop_map(|nonce| Command::Ping { nonce }),
        3 => (0u8..64).prop_map(|b| Command::Bench { actuators: Actuators::from_bits(b).unwrap() }),
    ]
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        4 => (1u16..400).prop_map(Op::Ticks),
        1 => (1u16..600).prop_map(Op::Silence),
        1 => (any::<[u16; 2]>(), any::<u16>(), any::<[u16; 2]>()).prop_map(|(a, p, f)| {
            Op::Raw(SensorSample { angle_counts: a, pressure_adc: p, force_adc: f })
        }),
        2 => (0f32..130.0, 0f32..7.0, -50f32..450.0).prop_map(|(a, p, f)| {
            Op::Plausible(Si { angle_deg: [a, a], pressure_bar_gauge: p, force_n: [f, f * 0.5] })
        }),
        3 => (0f32..110.0, 1u16..2_500).prop_map(|(to_deg, ms)| Op::Ramp { to_deg, ms }),
        6 => command().prop_map(Op::Send),
        1 => proptest::collection::vec(any::<u8>(), 0..30).prop_map(Op::Garbage),
    ]
}

/// The checker: runs ticks and asserts the invariants after each.
struct Checker {
    rig: Rig,
    /// Device time of the tick that consumed the last valid host frame.
    last_frame_us: u64,
}

impl Checker {
    fn tick(&mut self) {
        // Every byte queued before a tick is consumed by it (ops queue < 64 bytes each).
        let frames_before = self.rig.frames_sent;
        let out = self.rig.tick();
        if self.rig.frames_sent != frames_before {
            self.last_frame_us = self.rig.now_us();
        }
        let ctl = &self.rig.ctl;
        if !ctl.faults().is_empty() {
            assert!(out.is_safe(), "{out:?} with faults {:?}", ctl.faults());
        }
        if ctl.session() == Session::Open {
            let deadline =
                self.last_frame_us + ctl.settings().heartbeat_timeout_us + CONTROL_PERIOD_US as u64;
            if self.rig.now_us() >= deadline {
                assert!(out.is_safe(), "{out:?} after the watchdog deadline");
            }
        }
        assert!(ctl.settings().setpoint_pa <= SETPOINT_CEILING_PA as f32);
        assert!(ctl.settings().config().pressure_setpoint_pa <= SETPOINT_CEILING_PA);
    }

    fn run(&mut self, op: Op) {
        match op {
            Op::Ticks(n) => (0..n).for_each(|_| self.tick()),
            Op::Silence(n) => {
                self.rig.keepalive = false;
                (0..n).for_each(|_| self.tick());
                self.rig.keepalive = true;
            }
            Op::Raw(sample) => {
                self.rig.set_raw(sample);
                self.tick();
            }
            Op::Plausible(si) => {
                self.rig.set(si);
                self.tick();
            }
            Op::Ramp { to_deg, ms } => {
                let from = self.rig.si.angle_deg[0];
                for i in 1..=ms {
                    self.rig
                        .set_angles(from + (to_deg - from) * i as f32 / ms as f32);
                    self.tick();
                }
            }
            Op::Send(command) => {
                self.rig.send(command);
                self.last_frame_us = self.rig.now_us() + CONTROL_PERIOD_US as u64;
                self.tick();
            }
            Op::Garbage(mut bytes) => {
                bytes.push(0);
                self.rig.push_bytes(&bytes);
                self.tick();
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn safety_invariants_hold_for_any_trace(ops in proptest::collection::vec(op(), 1..40)) {
        let mut checker = Checker { rig: Rig::new(), last_frame_us: 0 };
        for op in ops {
            checker.run(op);
        }
    }

    #[test]
    fn deferred_framing_sends_the_same_bytes_for_any_trace(
        ops in proptest::collection::vec(op(), 1..40)
    ) {
        let mut in_step = Checker { rig: Rig::new(), last_frame_us: 0 };
        let mut deferred = Checker { rig: Rig::new(), last_frame_us: 0 };
        deferred.rig.defer_framing(usize::MAX);
        for op in ops {
            in_step.run(op.clone());
            deferred.run(op);
        }
        prop_assert!(in_step.rig.wire == deferred.rig.wire, "the byte streams differ");
    }

    #[test]
    fn safety_invariants_hold_for_any_trace_of_an_armed_assisted_session(
        ops in proptest::collection::vec(op(), 1..40)
    ) {
        let rig = Rig::armed(Mode::Assisted);
        let last_frame_us = rig.now_us();
        let mut checker = Checker { rig, last_frame_us };
        for op in ops {
            checker.run(op);
        }
    }
}
