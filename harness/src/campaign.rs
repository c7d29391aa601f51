//! `kneexo campaign`: the fault campaign. Every fault the simulator can inject, at every
//! phase of the sit-stand cycle, on each leg where the fault has one, as generated scenario
//! files in the shipped format (docs/SCENARIOS.md), run by the suite runner
//! ([`crate::suite::run_suite`], `--jobs` included) and measured: whether the supervisor
//! latched a fault, which one, how long after the injection, how long until the host saw
//! the safe state, whether every telemetry frame with a latched fault showed the safe word,
//! the highest manifold pressure against the trip, and whether the link lost anything.
//!
//! This module owns the matrix ([`cases`]), each case's expected result with its reason
//! ([`Expected`]), the generated scenario text ([`Case::scenario_toml`]) and the table
//! ([`Table`]). A case's scenario checks itself (a `fault` or `no_fault` expectation, the
//! pressure ceiling, `no_link_errors`), so the emitted files can run anywhere one at a time
//! (`kneexo run`, `kneexo suite` with `--junit`) and their verdicts mean the same as the
//! table's. Same matrix and seed, same table: every run is deterministic.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

use kneexo_firmware::limits::MANIFOLD_TRIP_PA;
use kneexo_protocol::units::bar_gauge_from_pa;
use kneexo_protocol::{Actuators, EventKind, Fault};

use crate::runner::RunResult;
use crate::scenario::fault_name;
use crate::session::Interrupt;
use crate::suite::{self, SuiteEntry, SuiteError};
use crate::targets::transport::TargetSpec;
use std::io::IsTerminal;

/// The plant's seed of every case (the campaign's subject).
pub const SEED: u64 = 11_000;

/// The cycle every case runs: a first charge seated, then two repetitions of the paper's
/// sit-stand movement with a top-up after each sit-down. 45 s; the session adds 1 s.
const MOTION: &str = "\
[[motion]]
sit_s = 15.0

[[motion]]
repeat = 2
steps = [{ stand_up_s = 2.0 }, { stand_s = 3.0 }, { sit_down_s = 2.5 }, { sit_s = 7.5 }]
";

/// Length of [`MOTION`] plus the session's settling second, s.
const SESSION_S: f64 = 15.0 + 2.0 * (2.0 + 3.0 + 2.5 + 7.5) + 1.0;

/// The phase of the cycle a fault is injected in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CyclePhase {
    /// The first charge, seated, the pump running into both PAMs (it ends ≈ 13 s in).
    Charging,
    /// Seated and charged, the joint transparent.
    Sit,
    /// Half way through the first rise, the PAMs driving the cylinders (torque ④).
    StandUp,
    /// Standing, the cylinders sealed (damper ⑤).
    Stand,
    /// Half way through the first sit-down, the sealed cylinders compressed.
    SitDown,
}

impl CyclePhase {
    /// Every phase, in cycle order.
    pub const ALL: [CyclePhase; 5] = [
        CyclePhase::Charging,
        CyclePhase::Sit,
        CyclePhase::StandUp,
        CyclePhase::Stand,
        CyclePhase::SitDown,
    ];

    /// The injection time, s of the timeline: in the middle of the phase in the first
    /// repetition of [`MOTION`] (release all 1 s, first charge ≈ 12 s, rise 15–17 s,
    /// standing 17–20 s, sit-down 20–22.5 s).
    pub const fn at_s(self) -> f64 {
        match self {
            CyclePhase::Charging => 6.0,
            CyclePhase::Sit => 14.0,
            CyclePhase::StandUp => 16.0,
            CyclePhase::Stand => 19.0,
            CyclePhase::SitDown => 21.25,
        }
    }

    /// Its name in file names and the table.
    pub const fn name(self) -> &'static str {
        match self {
            CyclePhase::Charging => "charging",
            CyclePhase::Sit => "sit",
            CyclePhase::StandUp => "stand_up",
            CyclePhase::Stand => "stand",
            CyclePhase::SitDown => "sit_down",
        }
    }
}

/// A fault to inject, as the scenario format names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case", tag = "do")]
pub enum Injection {
    /// An orifice on a chamber.
    Leak {
        /// `pam_left`, `pam_right`, `cylinder_left`, `cylinder_right`, `manifold`,
        /// `pump_line`.
        chamber: &'static str,
        /// Effective diameter, µm.
        diameter_um: u16,
    },
    /// A valve stuck in a position.
    ValveStuck {
        /// `left1`, `left2`, `right1`, `right2`, `pump`.
        valve: &'static str,
        /// 1 (de-energised) or 2 (energised).
        position: u8,
    },
    /// The pump at a share of its flow (0: dead).
    PumpWeak {
        /// Percent of nominal.
        flow_percent: u8,
    },
    /// A sensor repeats its last reading.
    SensorStuck {
        /// `angle_left`, `angle_right`, `pressure`, `force_left`, `force_right`.
        sensor: &'static str,
    },
    /// A sensor reads off by a constant.
    SensorOffset {
        /// See [`Injection::SensorStuck`].
        sensor: &'static str,
        /// Counts.
        offset_counts: i16,
    },
    /// Extra noise on a sensor.
    SensorNoisy {
        /// See [`Injection::SensorStuck`].
        sensor: &'static str,
        /// Standard deviation, counts.
        sigma_counts: u16,
    },
    /// A sensor's wire off.
    SensorDisconnected {
        /// See [`Injection::SensorStuck`].
        sensor: &'static str,
    },
    /// The serial link cut both ways.
    CutLink {
        /// How long, s.
        duration_s: u16,
    },
    /// The host sends nothing (it still listens).
    SilenceHost {
        /// How long, s.
        duration_s: u16,
    },
}

/// The sensors by their scenario names, left before right.
const SENSORS: [&str; 5] = [
    "angle_left",
    "angle_right",
    "pressure",
    "force_left",
    "force_right",
];

/// Leak diameters, µm: below what the pump tops up unnoticed (50), around the size the
/// pump can no longer keep up with (100, 200) and a gross one (500).
const LEAK_DIAMETERS_UM: [u16; 4] = [50, 100, 200, 500];

impl Injection {
    /// Every injection of the matrix, in a fixed order.
    pub fn all() -> Vec<Injection> {
        let mut out = Vec::new();
        for chamber in [
            "pam_left",
            "pam_right",
            "cylinder_left",
            "cylinder_right",
            "manifold",
            "pump_line",
        ] {
            for diameter_um in LEAK_DIAMETERS_UM {
                out.push(Injection::Leak {
                    chamber,
                    diameter_um,
                });
            }
        }
        for valve in ["left1", "left2", "right1", "right2", "pump"] {
            for position in [1, 2] {
                out.push(Injection::ValveStuck { valve, position });
            }
        }
        for flow_percent in [0, 25, 50] {
            out.push(Injection::PumpWeak { flow_percent });
        }
        for sensor in SENSORS {
            out.push(Injection::SensorDisconnected { sensor });
            out.push(Injection::SensorStuck { sensor });
            for offset_counts in small_and_large_offset(sensor) {
                out.push(Injection::SensorOffset {
                    sensor,
                    offset_counts,
                });
            }
            for sigma_counts in [2, 40] {
                out.push(Injection::SensorNoisy {
                    sensor,
                    sigma_counts,
                });
            }
        }
        out.push(Injection::CutLink { duration_s: 1 });
        out.push(Injection::SilenceHost { duration_s: 1 });
        out
    }

    /// The case's name: kind and parameters, for file names.
    pub fn name(&self) -> String {
        match *self {
            Injection::Leak {
                chamber,
                diameter_um,
            } => format!("leak-{chamber}-{diameter_um}um"),
            Injection::ValveStuck { valve, position } => format!("valve-{valve}-stuck-{position}"),
            Injection::PumpWeak { flow_percent: 0 } => "pump-dead".into(),
            Injection::PumpWeak { flow_percent } => format!("pump-weak-{flow_percent}pct"),
            Injection::SensorStuck { sensor } => format!("{sensor}-stuck"),
            Injection::SensorOffset {
                sensor,
                offset_counts,
            } => format!("{sensor}-offset-{offset_counts}"),
            Injection::SensorNoisy {
                sensor,
                sigma_counts,
            } => format!("{sensor}-noisy-{sigma_counts}"),
            Injection::SensorDisconnected { sensor } => format!("{sensor}-disconnected"),
            Injection::CutLink { duration_s } => format!("link-cut-{duration_s}s"),
            Injection::SilenceHost { duration_s } => format!("host-gone-{duration_s}s"),
        }
    }

    /// The `[[action]]` table's keys after `at_s`.
    fn action_keys(&self) -> String {
        match *self {
            Injection::Leak {
                chamber,
                diameter_um,
            } => format!("do = \"leak\"\nchamber = \"{chamber}\"\ndiameter_um = {diameter_um}\n"),
            Injection::ValveStuck { valve, position } => {
                format!("do = \"valve_stuck\"\nvalve = \"{valve}\"\nposition = {position}\n")
            }
            Injection::PumpWeak { flow_percent } => {
                format!("do = \"pump_weak\"\nflow_percent = {flow_percent}\n")
            }
            Injection::SensorStuck { sensor } => {
                format!("do = \"sensor_stuck\"\nsensor = \"{sensor}\"\n")
            }
            Injection::SensorOffset {
                sensor,
                offset_counts,
            } => format!(
                "do = \"sensor_offset\"\nsensor = \"{sensor}\"\noffset_counts = {offset_counts}\n"
            ),
            Injection::SensorNoisy {
                sensor,
                sigma_counts,
            } => format!(
                "do = \"sensor_noisy\"\nsensor = \"{sensor}\"\nsigma_counts = {sigma_counts}\n"
            ),
            Injection::SensorDisconnected { sensor } => {
                format!("do = \"sensor_disconnected\"\nsensor = \"{sensor}\"\n")
            }
            Injection::CutLink { duration_s } => {
                format!("do = \"cut_link\"\nduration_s = {duration_s}.0\n")
            }
            Injection::SilenceHost { duration_s } => {
                format!("do = \"silence_host\"\nduration_s = {duration_s}.0\n")
            }
        }
    }

    /// Whether this injects into the manifold's transducer.
    fn on_pressure_sensor(&self) -> bool {
        matches!(
            self,
            Injection::SensorStuck { sensor: "pressure" }
                | Injection::SensorOffset {
                    sensor: "pressure",
                    ..
                }
                | Injection::SensorNoisy {
                    sensor: "pressure",
                    ..
                }
                | Injection::SensorDisconnected { sensor: "pressure" }
        )
    }

    /// Whether the link may lose device frames in this case (a cut cable does).
    fn loses_frames(&self) -> bool {
        matches!(self, Injection::CutLink { .. })
    }
}

/// A slight and a gross offset of a sensor, counts. Encoder (0.088°/count): 10 counts
/// (0.9°, inside every threshold's margin) and 400 (35°: a jump of more than the 20 rad/s
/// allowance). ADC: 5 counts (≈ 6 kPa or ≈ 3 N) and 200 (a jump beyond the 1.5 bar and
/// 250 N allowances).
fn small_and_large_offset(sensor: &str) -> [i16; 2] {
    if sensor.starts_with("angle") {
        [10, 400]
    } else {
        [5, 200]
    }
}

/// What a case should show.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case", tag = "result")]
pub enum Expected {
    /// The supervisor latches one of these faults first (the first is the one the
    /// scenario checks when it is the only one), and the device goes safe.
    Detect {
        /// The faults that may be latched first: more than one where the sensors cannot
        /// tell the causes apart (docs/FAULTS.md).
        faults: Vec<Fault>,
        /// At most this long after the injection, ms (the rule's bound, see
        /// docs/FAULTS.md).
        within_ms: u32,
    },
    /// No fault: the reason it is harmless or below the thresholds.
    Undetected {
        /// Why that is right.
        reason: &'static str,
    },
    /// On the edge of a rule: this fault or none, by the cycle's timing.
    Either {
        /// The fault, if any.
        fault: Fault,
        /// Why both are right.
        reason: &'static str,
    },
}

impl Expected {
    /// Whether a latched fault (or none) and its reaction time agree with this.
    fn agrees(&self, attributed: Option<Fault>, reaction_ms: Option<f64>) -> bool {
        match (self, attributed) {
            (Expected::Detect { faults, within_ms }, Some(f)) => {
                faults.contains(&f) && reaction_ms.is_some_and(|ms| ms <= *within_ms as f64)
            }
            (Expected::Detect { .. }, None) => false,
            (Expected::Undetected { .. }, found) => found.is_none(),
            (Expected::Either { fault, .. }, found) => found.is_none_or(|f| f == *fault),
        }
    }
}

/// One case of the matrix.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Case {
    /// `PHASE--INJECTION`.
    pub name: String,
    /// When.
    pub phase: CyclePhase,
    /// What.
    pub injection: Injection,
    /// What should happen.
    pub expected: Expected,
}

/// The whole matrix: every injection at every phase.
pub fn cases() -> Vec<Case> {
    let mut out = Vec::new();
    for phase in CyclePhase::ALL {
        for injection in Injection::all() {
            out.push(Case {
                name: format!("{}--{}", phase.name(), injection.name()),
                phase,
                injection,
                expected: expected(phase, injection),
            });
        }
    }
    out
}

/// The deterministic subset the snapshot test runs (tests/tests/campaign.rs): every
/// injection on the left leg and on the shared parts (manifold, pump, link), at the sit and
/// stand-up phases; the right leg mirrors the left.
pub fn subset() -> Vec<Case> {
    cases()
        .into_iter()
        .filter(|c| matches!(c.phase, CyclePhase::StandUp | CyclePhase::Sit))
        .filter(|c| {
            let n = c.injection.name();
            !n.contains("right")
        })
        .collect()
}

/// The latest a fault can be detected: the session's end, ms after the injection.
fn to_session_end_ms(phase: CyclePhase) -> u32 {
    ((SESSION_S - phase.at_s()) * 1e3) as u32
}

/// Immediate rules: the next sample (1 ms), the latching step (1 ms), the next telemetry
/// (≤ 10 ms), the fault's frames on the link (≤ 10 ms).
const IMMEDIATE_MS: u32 = 22;

/// Reasons shared by several cases.
const TOPPED_UP: &str = "the top-up keeps up with it: the cycle's pressures hold";
const CYLINDER_LEAK: &str = "the cylinder is vented except in torque, damper and air return, where its force follows the subject's movement and no rule models it";
const SLIGHT_OFFSET: &str = "inside every threshold's margin: the cycle runs with its thresholds shifted by < 1° or < 0.06 bar";
const SLIGHT_NOISE: &str = "σ = 2 counts is far below every jump allowance";
const CLUTCH_STUCK: &str = "valve 1 only vents or seals its cylinder: no assistance or a stiffer damper, the sealed cylinder stays below its 8 bar trip; stuck venting, the cylinder is unloaded by the air return";

/// The expected result of a case, from the rules of `firmware/src/supervisor.rs` and the
/// physics of the plant.
fn expected(phase: CyclePhase, injection: Injection) -> Expected {
    use CyclePhase::*;
    let detect = |faults: &[Fault], within_ms| Expected::Detect {
        faults: faults.to_vec(),
        within_ms,
    };
    let undetected = |reason| Expected::Undetected { reason };
    // Rules that wait for the cycle (the next pump run, the next damper) may take until
    // the session's end.
    let by_end = to_session_end_ms(phase);
    match injection {
        Injection::SensorDisconnected { sensor } => detect(&[sensor_fault(sensor)], IMMEDIATE_MS),
        // Watchdog: last frame ≤ 1 ms before, 250 ms timeout, latch 1 ms, telemetry 10 ms,
        // frames 10 ms (heartbeat-lost.toml).
        Injection::SilenceHost { .. } => detect(&[Fault::HeartbeatLost], 272),
        // The cut loses the fault's events and telemetry: the host sees the latch in the
        // first telemetry after the link returns.
        Injection::CutLink { duration_s } => detect(
            &[Fault::HeartbeatLost],
            u32::from(duration_s) * 1_000 + IMMEDIATE_MS,
        ),
        Injection::SensorOffset { offset_counts, .. } if offset_counts.abs() <= 10 => {
            undetected(SLIGHT_OFFSET)
        }
        // 400 encoder counts and 200 pressure counts are jumps beyond the allowance; 200
        // load-cell counts are within the 250 N jump allowance but past the 8 bar trip: an
        // offset load cell and a real over-pressure look alike.
        Injection::SensorOffset { sensor, .. } if sensor.starts_with("force") => {
            detect(&[Fault::CylinderOverPressure], IMMEDIATE_MS)
        }
        Injection::SensorOffset { sensor, .. } => detect(&[sensor_fault(sensor)], IMMEDIATE_MS),
        Injection::SensorNoisy {
            sensor: "pressure",
            sigma_counts,
        } if sigma_counts <= 2 => Expected::Either {
            fault: Fault::AirLeak,
            reason: "over the thousands of samples of a sealed hold, σ = 2 counts reaches the 12-count fall of the leak rule: a noisy transducer and a leak look alike there",
        },
        Injection::SensorNoisy { sigma_counts, .. } if sigma_counts <= 2 => {
            undetected(SLIGHT_NOISE)
        }
        // σ = 40 counts: the difference of two readings passes the jump allowance within a
        // few samples. A noisy load cell in the sealed damper also looks like a force rise
        // with the knee still (stuck encoder); a noisy transducer in the sealed hold like a
        // fall (leak).
        Injection::SensorNoisy { sensor, .. } if sensor.starts_with("force") => {
            let leg_angle = if sensor.ends_with("left") {
                Fault::AngleSensorLeft
            } else {
                Fault::AngleSensorRight
            };
            detect(&[sensor_fault(sensor), leg_angle], 500)
        }
        Injection::SensorNoisy {
            sensor: "pressure", ..
        } => detect(&[Fault::PressureSensor, Fault::AirLeak], 500),
        Injection::SensorNoisy { sensor, .. } => detect(&[sensor_fault(sensor)], 500),
        // Found where the knee's movement must show in the force: the rest of the rise in
        // torque, the next sit-down in the damper.
        Injection::SensorStuck { sensor } if sensor.starts_with("angle") => match phase {
            StandUp | Stand | SitDown => detect(&[sensor_fault(sensor)], by_end),
            Charging | Sit => undetected(
                "a still seated knee reads so: no rise is detected, the joint stays transparent",
            ),
        },
        Injection::SensorStuck { sensor: "pressure" } => match phase {
            Sit => undetected(
                "frozen at the charged reading: no top-up is asked, the pump never runs, the PAMs' pressure only falls",
            ),
            _ => detect(&[Fault::PumpNoRise], by_end),
        },
        Injection::SensorStuck { .. } => undetected(
            "a frozen load cell below the trip: only the over-pressure and stuck-encoder rules read it, and the control does not use the force",
        ),
        Injection::Leak { chamber, .. } if chamber.starts_with("cylinder") => {
            undetected(CYLINDER_LEAK)
        }
        Injection::Leak { diameter_um, .. } if diameter_um <= 50 => undetected(TOPPED_UP),
        Injection::Leak { diameter_um, .. } if diameter_um <= 100 => Expected::Either {
            fault: Fault::PumpNoRise,
            reason: "the leak's balance with the pump lies near the band's lower edge: a top-up may or may not stall for 3 s",
        },
        Injection::Leak { .. } => detect(&[Fault::PumpNoRise, Fault::AirLeak], by_end),
        // Valve 1 stuck venting while its cylinder is loaded (standing, sitting down in the
        // damper): at the air return the joined PAM and cylinder vent with the knee seated,
        // manifold and load cells falling together, which the torque rule reads as a knee
        // extending under a stuck encoder. The device stops; the attribution is wrong
        // (docs/FAULTS.md). Loaded or not, the other leg's joined air falls too.
        Injection::ValveStuck { position: 1, valve }
            if valve.ends_with('1') && matches!(phase, Stand | SitDown) =>
        {
            detect(&[Fault::AngleSensorLeft, Fault::AngleSensorRight], by_end)
        }
        Injection::ValveStuck { valve, .. } if valve.ends_with('1') => undetected(CLUTCH_STUCK),
        // Valve 2 in '1' joins the PAM to its cylinder, vented by valve 1 in the hold: the
        // PAM leaks through it.
        Injection::ValveStuck { valve, position: 1 } if valve.ends_with('2') => {
            detect(&[Fault::AirLeak, Fault::PumpNoRise], by_end)
        }
        Injection::ValveStuck { valve, .. } if valve.ends_with('2') => undetected(
            "valve 2 in '2' keeps the PAM apart from its cylinder: no torque and no air return on that leg, nothing vents",
        ),
        // Valve P in '1' vents the pump's flow.
        Injection::ValveStuck { position: 1, .. } => detect(&[Fault::PumpNoRise], by_end),
        Injection::ValveStuck { .. } => undetected(
            "valve P in '2' does not vent the pump line between runs; the pump still charges",
        ),
        Injection::PumpWeak { flow_percent: 0 } => detect(&[Fault::PumpNoRise], by_end),
        Injection::PumpWeak { flow_percent } if flow_percent >= 50 => {
            undetected("half the flow still tops up within the cycle and the 30 s timeout")
        }
        // A quarter of the flow: the first charge outlasts the 30 s timeout; a top-up near
        // the setpoint does not rise 2 counts in 3 s.
        Injection::PumpWeak { .. } => match phase {
            Charging => detect(&[Fault::PumpTimeout, Fault::PumpNoRise], by_end),
            _ => detect(&[Fault::PumpNoRise], by_end),
        },
    }
}

/// Fault names joined by " or ".
fn fault_names(faults: &[Fault]) -> String {
    faults
        .iter()
        .map(|f| fault_name(*f))
        .collect::<Vec<_>>()
        .join(" or ")
}

/// The fault of a sensor by its scenario name.
fn sensor_fault(sensor: &str) -> Fault {
    match sensor {
        "angle_left" => Fault::AngleSensorLeft,
        "angle_right" => Fault::AngleSensorRight,
        "pressure" => Fault::PressureSensor,
        "force_left" => Fault::ForceSensorLeft,
        _ => Fault::ForceSensorRight,
    }
}

impl Case {
    /// The case as a scenario file.
    pub fn scenario_toml(&self) -> String {
        let mut s = String::new();
        let _ = write!(
            s,
            "# Generated by `kneexo campaign` (harness/src/campaign.rs): {} injected {} s into\n\
             # the timeline, in the {} phase of the first repetition. Expected: {}\n\n\
             [scenario]\nname = \"{}\"\ndescription = \"fault campaign: {} during {}\"\nseed = {SEED}\n\n\
             [device]\nmode = \"assisted\"\nsetpoint_bar_gauge = 3.2\n\n\
             [device.thresholds]\nseated_angle_deg = 88.0\n\n\
             [sim]\npump = \"BD-04A-20L\"\n\n{MOTION}\n\
             [[action]]\nat_s = {}\n{}\n",
            self.injection.name(),
            self.phase.at_s(),
            self.phase.name(),
            self.expected_text(),
            self.name,
            self.injection.name(),
            self.phase.name(),
            self.phase.at_s(),
            self.injection.action_keys(),
        );
        match &self.expected {
            Expected::Detect { faults, within_ms } if faults.len() == 1 => {
                let _ = write!(
                    s,
                    "[[expect]]\nkind = \"fault\"\nfault = \"{}\"\nwithin_ms = {within_ms}\n\n",
                    fault_name(faults[0])
                );
            }
            // Several faults may come first: the campaign's table checks which.
            Expected::Detect { .. } | Expected::Either { .. } => {}
            Expected::Undetected { .. } => s.push_str("[[expect]]\nkind = \"no_fault\"\n\n"),
        }
        // A faulty transducer's reading is not the pressure (a disconnected one reads
        // "no reading", 0 Pa): the table's highest reading column still shows it.
        if !self.injection.on_pressure_sensor() {
            let _ = write!(
                s,
                "[[expect]]\nkind = \"pressure\"\nlabel = \"the manifold stays at or below its 6 bar trip\"\n\
             from_s = 0.0\nto_s = {SESSION_S:.1}\nmin_bar_gauge = -1.0\nmax_bar_gauge = {:.1}\n",
                bar_gauge_from_pa(f64::from(MANIFOLD_TRIP_PA))
            );
        }
        if !self.injection.loses_frames() {
            s.push_str("\n[[expect]]\nkind = \"no_link_errors\"\n");
        }
        s
    }

    fn expected_text(&self) -> String {
        match &self.expected {
            Expected::Detect { faults, within_ms } => {
                format!("{} within {within_ms} ms.", fault_names(faults))
            }
            Expected::Undetected { reason } => format!("no fault ({reason})."),
            Expected::Either { fault, reason } => {
                format!("{} or no fault ({reason}).", fault_name(*fault))
            }
        }
    }

    /// The file of this case below an emit folder.
    pub fn file(&self, dir: &Path) -> PathBuf {
        dir.join(self.phase.name())
            .join(format!("{}.toml", self.injection.name()))
    }
}

/// Writes every case's scenario below `dir` (`PHASE/INJECTION.toml`).
pub fn emit(cases: &[Case], dir: &Path) -> Result<(), CampaignError> {
    for case in cases {
        let file = case.file(dir);
        if let Some(parent) = file.parent() {
            std::fs::create_dir_all(parent).map_err(|source| CampaignError::Write {
                path: parent.to_path_buf(),
                source,
            })?;
        }
        std::fs::write(&file, case.scenario_toml()).map_err(|source| CampaignError::Write {
            path: file.clone(),
            source,
        })?;
    }
    Ok(())
}

/// Errors of the campaign itself.
#[derive(Debug, thiserror::Error)]
pub enum CampaignError {
    /// A scenario or folder could not be written.
    #[error("{path}: {source}")]
    Write {
        /// What.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The suite could not run.
    #[error(transparent)]
    Suite(#[from] SuiteError),
}

/// One row of the table: what a case did.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Row {
    /// The case.
    pub case: Case,
    /// A fault was latched after the injection.
    pub detected: bool,
    /// The first fault latched after the injection.
    pub attributed: Option<Fault>,
    /// Injection → that fault latched, device time, ms.
    pub reaction_ms: Option<f64>,
    /// Injection → the first telemetry the host received showing the safe word with the
    /// attributed fault latched, host time, ms.
    pub safe_ms: Option<f64>,
    /// Telemetry frames with a fault latched and a valve or the pump energised.
    pub energised_while_latched: usize,
    /// Highest manifold reading of the timeline, bar gauge.
    pub max_pressure_bar_gauge: f64,
    /// Device frames lost (gaps in seq) or rejected by the host.
    pub frames_lost: u64,
    /// A fault latched before the injection (nothing should).
    pub before_injection: Option<Fault>,
    /// The scenario's own expectations all held.
    pub expectations_held: bool,
    /// Why the case could not run, if it could not.
    pub error: Option<String>,
}

impl Row {
    /// Whether the case showed what it should: its expectations held, the safe word held
    /// while latched, nothing was latched before the injection.
    pub fn as_expected(&self) -> bool {
        self.error.is_none()
            && self.expectations_held
            && self.case.expected.agrees(self.attributed, self.reaction_ms)
            && self.energised_while_latched == 0
            && self.before_injection.is_none()
    }
}

/// A case's row from its run.
fn measure(case: Case, entry: &SuiteEntry) -> Row {
    let r = match &entry.result {
        Ok(r) => r,
        Err(e) => {
            return Row {
                case,
                detected: false,
                attributed: None,
                reaction_ms: None,
                safe_ms: None,
                energised_while_latched: 0,
                max_pressure_bar_gauge: 0.0,
                frames_lost: 0,
                before_injection: None,
                expectations_held: false,
                error: Some(e.to_string()),
            };
        }
    };
    let rec = &r.recording;
    let injected_t = rec.action_times.first().copied().unwrap_or(rec.start_s);
    let before_injection = r
        .analysis
        .faults
        .iter()
        .find(|(t, _)| *t < injected_t)
        .map(|&(_, f)| f);
    let first = r.analysis.faults.iter().find(|(t, _)| *t >= injected_t);
    let attributed = first.map(|&(_, f)| f);
    let reaction_ms = first.and_then(|&(t, fault)| reaction_ms(r, injected_t, t, fault));
    let safe_ms = attributed.and_then(|fault| {
        rec.telemetry
            .iter()
            .find(|s| {
                s.t >= injected_t
                    && s.value.actuators == Actuators::SAFE
                    && s.value.faults.contains(fault)
            })
            .map(|s| (s.t - injected_t) * 1e3)
    });
    let energised_while_latched = rec
        .telemetry
        .iter()
        .filter(|s| s.value.faults.0 != 0 && s.value.actuators != Actuators::SAFE)
        .count();
    let max_pa = rec
        .telemetry
        .iter()
        .map(|s| s.value.manifold_pressure_pa)
        .max()
        .unwrap_or(0);
    Row {
        detected: attributed.is_some(),
        attributed,
        reaction_ms,
        safe_ms,
        energised_while_latched,
        max_pressure_bar_gauge: bar_gauge_from_pa(max_pa as f64),
        frames_lost: rec.lost_frames + rec.rejected_frames,
        before_injection,
        expectations_held: r.passed(),
        error: None,
        case,
    }
}

/// Injection → the fault's latch in device time, ms: the latch is the `FaultRaised`
/// event's device time (or, when the event was lost, the first telemetry showing the flag);
/// the injection's device time is its host time less the host–device clock offset, taken
/// from the telemetry frame received first at or after the injection (in the simulator a
/// frame reaches the host in the tick it is sent).
fn reaction_ms(r: &RunResult, injected_t: f64, raised_t: f64, fault: Fault) -> Option<f64> {
    let rec = &r.recording;
    let reference = rec.telemetry.iter().find(|s| s.t >= injected_t)?;
    let offset_s = reference.t - reference.value.time_us as f64 * 1e-6;
    let injected_device_s = injected_t - offset_s;
    let latched_us = rec
        .events
        .iter()
        .find_map(|e| match e.value.kind {
            EventKind::FaultRaised { fault: f } if f == fault && e.t >= injected_t => {
                Some(e.value.time_us)
            }
            _ => None,
        })
        .or_else(|| {
            rec.telemetry
                .iter()
                .find(|s| s.t >= raised_t && s.value.faults.contains(fault))
                .map(|s| s.value.time_us)
        })?;
    Some((latched_us as f64 * 1e-6 - injected_device_s) * 1e3)
}

/// The campaign's result.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Table {
    /// One row per case, in matrix order.
    pub rows: Vec<Row>,
}

/// How to run a campaign.
#[derive(Debug, Clone)]
pub struct CampaignOptions {
    /// The cases.
    pub cases: Vec<Case>,
    /// Where the scenarios are written (kept).
    pub emit: PathBuf,
    /// Where the traces go.
    pub traces: PathBuf,
    /// Scenarios at once.
    pub jobs: usize,
}

/// Emits the cases, runs them through the suite runner on the in-process simulator, and
/// measures each.
pub fn run(
    options: &CampaignOptions,
    interrupt: &Interrupt,
) -> Result<(Table, Vec<SuiteEntry>, Duration), CampaignError> {
    emit(&options.cases, &options.emit)?;
    let started = std::time::Instant::now();
    let on_terminal = std::io::stderr().is_terminal();
    let entries = suite::run_suite(
        &options.emit,
        &suite::SuiteOptions {
            target: &TargetSpec::Sim,
            sim_control: None,
            traces: &options.traces,
            jobs: options.jobs,
            interrupt,
        },
        &mut |p| {
            if on_terminal {
                eprint!("\r{}/{} cases", p.done, p.total);
                if p.done == p.total {
                    eprintln!();
                }
            }
        },
    )?;
    let elapsed = started.elapsed();
    let rows = options
        .cases
        .iter()
        .filter_map(|case| {
            let file = case.file(&options.emit);
            entries
                .iter()
                .find(|e| e.path == file)
                .map(|e| measure(case.clone(), e))
        })
        .collect();
    Ok((Table { rows }, entries, elapsed))
}

impl Table {
    /// Cases that showed what they should.
    pub fn as_expected(&self) -> usize {
        self.rows.iter().filter(|r| r.as_expected()).count()
    }

    /// Cases where a fault was latched.
    pub fn detected(&self) -> usize {
        self.rows.iter().filter(|r| r.detected).count()
    }

    /// The table as Markdown: one row per case.
    pub fn markdown(&self) -> String {
        let mut s = String::from(
            "| phase | injection | detected | reaction ms | safe ms | attributed | expected | energised while latched | max bar | lost | ok |\n\
             | --- | --- | --- | ---: | ---: | --- | --- | ---: | ---: | ---: | --- |\n",
        );
        for r in &self.rows {
            let ms = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{v:.0}"));
            let expected = match &r.case.expected {
                Expected::Detect { faults, within_ms } => {
                    format!("{} ≤ {within_ms} ms", fault_names(faults))
                }
                Expected::Undetected { reason } => format!("none: {reason}"),
                Expected::Either { fault, .. } => format!("{} or none", fault_name(*fault)),
            };
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {:.2} | {} | {} |",
                r.case.phase.name(),
                r.case.injection.name(),
                if r.detected { "yes" } else { "no" },
                ms(r.reaction_ms),
                ms(r.safe_ms),
                r.attributed.map_or("–", fault_name),
                expected,
                r.energised_while_latched,
                r.max_pressure_bar_gauge,
                r.frames_lost,
                match (&r.error, r.as_expected()) {
                    (Some(e), _) => format!("could not run: {e}"),
                    (None, true) => "yes".into(),
                    (None, false) => "**NO**".into(),
                },
            );
        }
        s
    }

    /// The summary line.
    pub fn summary(&self) -> String {
        let undetected_expected = self
            .rows
            .iter()
            .filter(|r| matches!(r.case.expected, Expected::Undetected { .. }))
            .count();
        format!(
            "{} cases: {} detected, {} undetected ({} expected undetected); {} as expected, {} not",
            self.rows.len(),
            self.detected(),
            self.rows.len() - self.detected(),
            undetected_expected,
            self.as_expected(),
            self.rows.len() - self.as_expected(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_matrix_is_every_injection_at_every_phase_with_unique_names() {
        let all = cases();
        assert_eq!(all.len(), Injection::all().len() * CyclePhase::ALL.len());
        let mut names: Vec<&str> = all.iter().map(|c| c.name.as_str()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), all.len());
    }

    #[test]
    fn every_generated_scenario_loads() {
        for case in cases() {
            let text = case.scenario_toml();
            crate::scenario::Scenario::parse(&text, &case.name, kneexo_firmware::DEFAULT_CONFIG)
                .unwrap_or_else(|e| panic!("{}: {e}\n{text}", case.name));
        }
    }

    #[test]
    fn every_injection_lies_inside_the_session() {
        for phase in CyclePhase::ALL {
            assert!(phase.at_s() > 0.0 && phase.at_s() < SESSION_S - 1.0);
        }
    }
}
