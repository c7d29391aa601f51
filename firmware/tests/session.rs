//! A ten-repetition assisted session through the protocol bytes, against a kinematic test
//! double: a scripted subject (minimum-jerk sit-to-stand and back, 90° ↔ 0°) and an
//! isothermal lumped-volume stand-in for the pneumatics. The double is coarse on purpose
//! (instant valve flow, straight-line piston geometry); it exists to close the loop, not to
//! reproduce the paper's figures, which is the plant simulator's job.

mod common;

use common::Rig;
use kneexo_protocol::{Actuators, Cause, Command, EventKind, Leg, LegValves, Mode, Phase, Valve};

/// Volume of both PAMs and the manifold, ml.
const V_MANIFOLD_ML: f32 = 200.0;
/// Piston area, ml per mm of stroke (490.9 mm²).
const A_ML_PER_MM: f32 = 0.4909;
/// Dead volume of a cylinder and its tube, ml.
const V_DEAD_ML: f32 = 20.0;
/// Knee angle at which the piston bottoms out, degrees (paper: 107°).
const BOTTOM_DEG: f32 = 107.0;
/// Large pump (BD-07A-35L, paper Eq. 1): p_max 6.5 bar gauge, k 2.0713 s for one PAM.
const PUMP_MAX_BAR_ABS: f32 = 7.5;
const PUMP_K_BOTH_S: f32 = 2.0 * 2.0713;
const SEATED_DEG: f32 = 90.0;

/// Air in each chamber as p_abs · V (bar · ml).
struct Pneumatics {
    manifold: f32,
    cylinder: [f32; 2],
}

fn cylinder_volume_ml(angle_deg: f32) -> f32 {
    let z_mm = 100.0 * (1.0 - angle_deg / BOTTOM_DEG).clamp(0.0, 1.0);
    A_ML_PER_MM * z_mm + V_DEAD_ML
}

impl Pneumatics {
    fn new() -> Pneumatics {
        Pneumatics {
            manifold: V_MANIFOLD_ML,
            cylinder: [cylinder_volume_ml(SEATED_DEG); 2],
        }
    }

    /// One millisecond with the driven actuators; returns (manifold bar gauge, forces N).
    fn step(&mut self, a: Actuators, angle_deg: f32) -> (f32, [f32; 2]) {
        let dt = 1e-3;
        let v_cyl = cylinder_volume_ml(angle_deg);
        let p_man = self.manifold / V_MANIFOLD_ML;
        let venting = Leg::BOTH
            .iter()
            .any(|&l| a.leg(l) == LegValves::RELEASE_ALL);
        if venting {
            self.manifold += (V_MANIFOLD_ML - self.manifold) * dt / 0.05;
        } else if a.pump() && a.energised(Valve::Pump) {
            self.manifold += V_MANIFOLD_ML * (PUMP_MAX_BAR_ABS - p_man) / PUMP_K_BOTH_S * dt;
        }
        let mut joined_air = self.manifold;
        let mut joined_volume = V_MANIFOLD_ML;
        for leg in Leg::BOTH {
            let i = leg.index();
            let valves = a.leg(leg);
            if valves.clutch == kneexo_protocol::ValvePosition::One {
                self.cylinder[i] = v_cyl;
            } else if valves == LegValves::TORQUE {
                joined_air += self.cylinder[i];
                joined_volume += v_cyl;
            }
        }
        let p_joined = joined_air / joined_volume;
        self.manifold = p_joined * V_MANIFOLD_ML;
        let mut force = [0.0; 2];
        for leg in Leg::BOTH {
            let i = leg.index();
            if a.leg(leg) == LegValves::TORQUE {
                self.cylinder[i] = p_joined * v_cyl;
            }
            let p_cyl_gauge = self.cylinder[i] / v_cyl - 1.0;
            force[i] = p_cyl_gauge * 1e5 * 490.9e-6;
        }
        (self.manifold / V_MANIFOLD_ML - 1.0, force)
    }
}

struct Session {
    rig: Rig,
    air: Pneumatics,
    angle_deg: f32,
}

impl Session {
    fn tick(&mut self) {
        let (p, f) = self.air.step(self.rig.board.driven(), self.angle_deg);
        self.rig.set(common::Si {
            angle_deg: [self.angle_deg; 2],
            pressure_bar_gauge: p,
            force_n: f,
        });
        self.rig.tick();
    }

    /// Minimum-jerk movement to `to_deg` over `ms`.
    fn move_to(&mut self, to_deg: f32, ms: u32) {
        let from = self.angle_deg;
        for i in 1..=ms {
            let t = i as f32 / ms as f32;
            self.angle_deg =
                from + (to_deg - from) * (10.0 * t.powi(3) - 15.0 * t.powi(4) + 6.0 * t.powi(5));
            self.tick();
        }
    }

    fn stay(&mut self, ms: u32) {
        for _ in 0..ms {
            self.tick();
        }
    }

    /// Stays until the device has reported both legs charged `n` times.
    fn wait_charged(&mut self, n: usize, max_ms: u32) {
        for _ in 0..max_ms {
            let charged = |leg| {
                self.rig
                    .phase_changes(leg)
                    .iter()
                    .filter(|c| c.1 == Phase::Charged)
                    .count()
            };
            if charged(Leg::Left) >= n && charged(Leg::Right) >= n {
                return;
            }
            self.tick();
        }
        panic!(
            "not charged a {n}. time: faults {:?}, phases {:?}, {:?}",
            self.rig.ctl.faults(),
            self.rig.phases(),
            self.rig.ctl.measurements()
        );
    }
}

/// The ten repetitions, from a connected rig to disarmed.
fn ten_repetitions(rig: Rig) -> Session {
    let mut s = Session {
        rig,
        air: Pneumatics::new(),
        angle_deg: common::Si::SEATED_AMBIENT.angle_deg[0],
    };
    s.move_to(SEATED_DEG, 1_000);
    s.rig.ok(Command::SetMode(Mode::Assisted));
    s.rig.ok(Command::Arm);
    for rep in 1..=10 {
        s.wait_charged(rep, 10_000);
        s.stay(500);
        s.move_to(0.0, 2_000);
        s.stay(1_500);
        s.move_to(SEATED_DEG, 2_000);
    }
    s.wait_charged(11, 10_000);
    s.rig.ok(Command::Disarm);
    s
}

/// A connected rig framing in the step (`None`) or deferred, `per_tick` frames after a tick.
fn connected(frames_per_tick: Option<usize>) -> Rig {
    let mut rig = Rig::new();
    if let Some(per_tick) = frames_per_tick {
        rig.defer_framing(per_tick);
    }
    rig.ticks(5);
    let reply = rig.request(Command::Hello {
        protocol_version: kneexo_protocol::handshake::Identity::LOCAL.protocol_version,
        schema_id: kneexo_protocol::handshake::Identity::LOCAL.schema_id,
    });
    assert!(matches!(reply, kneexo_protocol::DeviceMessage::HelloReply(r) if r.accepted));
    rig
}

#[test]
fn deferred_framing_sends_the_same_bytes_over_a_whole_session() {
    let in_step = ten_repetitions(connected(None));
    let deferred = ten_repetitions(connected(Some(usize::MAX)));
    assert!(
        in_step.rig.wire.len() > 100_000,
        "{}",
        in_step.rig.wire.len()
    );
    assert!(
        in_step.rig.wire == deferred.rig.wire,
        "the byte streams differ"
    );
}

#[test]
fn framing_one_message_a_tick_loses_and_reorders_nothing() {
    let s = ten_repetitions(connected(Some(1)));
    let inbox = &s.rig.inbox;
    assert!(
        inbox
            .windows(2)
            .all(|w| w[1].seq == w[0].seq.wrapping_add(1)),
        "a gap in seq"
    );
    let t = s.rig.last_telemetry();
    assert_eq!(t.link.tx_dropped, 0);
    // The same events and answers, in order; a request waits for its answer here, so the
    // times shift by a tick now and then.
    let in_step = ten_repetitions(connected(None));
    let (events, expected) = (s.rig.events(), in_step.rig.events());
    assert!(
        events == expected,
        "{} events, {} framing in the step",
        events.len(),
        expected.len()
    );
    assert_eq!(s.rig.answers(), in_step.rig.answers());
}

#[test]
fn ten_assisted_repetitions_follow_the_papers_phase_sequence() {
    let s = ten_repetitions(Rig::connected());

    assert!(s.rig.ctl.faults().is_empty(), "{:?}", s.rig.ctl.faults());
    let start = [
        (Phase::Safe, Phase::ReleaseAll, Cause::Command),
        (Phase::ReleaseAll, Phase::Charging, Cause::Vented),
        (Phase::Charging, Phase::Charged, Cause::SetpointReached),
    ];
    let repetition = [
        (Phase::Charged, Phase::Torque, Cause::RiseDetected),
        (Phase::Torque, Phase::Damper, Cause::StandingDetected),
        (Phase::Damper, Phase::AirReturn, Cause::SeatedDetected),
        (Phase::AirReturn, Phase::Holding, Cause::AirReturned),
        (Phase::Holding, Phase::Charging, Cause::TopUp),
        (Phase::Charging, Phase::Charged, Cause::SetpointReached),
    ];
    let mut expected = start.to_vec();
    for _ in 0..10 {
        expected.extend_from_slice(&repetition);
    }
    expected.push((Phase::Charged, Phase::Safe, Cause::Command));
    for leg in Leg::BOTH {
        assert_eq!(s.rig.phase_changes(leg), expected, "{leg:?}");
    }

    // Energy: every top-up is shorter than the first charge, thanks to the recovered air.
    let mut on_intervals = Vec::new();
    let mut last_total = 0;
    for e in s.rig.events() {
        if let EventKind::PumpChanged {
            on: false,
            pump_on_total_ms,
        } = e
        {
            on_intervals.push(pump_on_total_ms - last_total);
            last_total = pump_on_total_ms;
        }
    }
    assert_eq!(on_intervals.len(), 11, "{on_intervals:?}");
    assert!(
        on_intervals[1..].iter().all(|&t| t * 2 < on_intervals[0]),
        "{on_intervals:?}"
    );
    let t = s.rig.last_telemetry();
    assert_eq!(t.link.tx_dropped, 0);
}
