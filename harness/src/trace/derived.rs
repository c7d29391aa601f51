//! Derived signals of a trace: what a person reading a session wants beside the wire's raw
//! units. Per telemetry sample: gauge bar beside absolute Pa, degrees beside radians, newtons
//! beside decinewtons, the pump's state, the paper's state number ①–⑦ per leg, and the knee
//! torque per leg from the measured cylinder force and knee angle through the plant model's
//! calibrated lever arm ([`crate::analysis::Model::torque_nm`], the function the analysis and
//! the model checks use). The column table [`COLUMNS`] is the one list of these signals: the
//! CSV header, the MCAP telemetry messages and their JSON schema are all made from it, so a
//! new telemetry field is one entry here.

use kneexo_plant_sim::Params;
use kneexo_protocol::units::{ATMOSPHERE_PA, bar_gauge_from_pa};
use kneexo_protocol::{Leg, Phase, Telemetry, Valve};

use crate::analysis::Model;
use crate::scenario::{Scenario, fault_name, phase_name};
use crate::targets::sim::{PlantModel, scenario_plant};
use crate::trace::Header;

/// The paper's state number (Mišković et al., the pressure and torque figures) of a
/// controller phase: ① release all, ② pumping, ③ charged and transparent, ④ torque
/// (standing up), ⑤ quasi-passive damper (standing, then sitting down), ⑥ air return
/// (seated), ⑦ transparent sitting holding the recovered air. `None` for the phases the
/// paper's experiment has no number for (the safe state, bench mode).
pub fn paper_state(phase: Phase) -> Option<u8> {
    match phase {
        Phase::ReleaseAll => Some(1),
        Phase::Charging => Some(2),
        Phase::Charged => Some(3),
        Phase::Torque => Some(4),
        Phase::Damper => Some(5),
        Phase::AirReturn => Some(6),
        Phase::Holding => Some(7),
        Phase::Safe | Phase::Bench => None,
    }
}

/// The circled digit of a state number, as the paper prints it.
pub fn circled(state: u8) -> &'static str {
    ["①", "②", "③", "④", "⑤", "⑥", "⑦"]
        .get(usize::from(state).wrapping_sub(1))
        .copied()
        .unwrap_or("?")
}

/// One telemetry sample with its derived signals.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Host time of arrival, s.
    pub t_s: f64,
    /// Device frame sequence number.
    pub seq: u16,
    /// The message as received.
    pub telemetry: Telemetry,
    /// Knee torque per leg (left, right), N·m.
    pub torque_nm: [f64; 2],
}

impl Sample {
    /// Manifold pressure, absolute Pa.
    pub fn manifold_pa(&self) -> f64 {
        f64::from(self.telemetry.manifold_pressure_pa)
    }
    /// Manifold pressure, bar gauge.
    pub fn manifold_bar_gauge(&self) -> f64 {
        bar_gauge_from_pa(self.manifold_pa())
    }
    /// Knee angle of a leg, rad (flexion positive).
    pub fn angle_rad(&self, leg: Leg) -> f64 {
        f64::from(self.telemetry.legs[leg.index()].knee_angle_mrad) / 1e3
    }
    /// Filtered knee angular speed of a leg, rad/s.
    pub fn velocity_rad_s(&self, leg: Leg) -> f64 {
        f64::from(self.telemetry.legs[leg.index()].knee_velocity_mrad_s) / 1e3
    }
    /// Cylinder force of a leg, N (pushing positive).
    pub fn force_n(&self, leg: Leg) -> f64 {
        f64::from(self.telemetry.legs[leg.index()].cylinder_force_dn) / 10.0
    }
    /// Controller phase of a leg.
    pub fn phase(&self, leg: Leg) -> Phase {
        self.telemetry.legs[leg.index()].phase
    }
    /// Whether the pump runs.
    pub fn pump_on(&self) -> bool {
        self.telemetry.actuators.pump()
    }
    /// Device time, s.
    pub fn device_time_s(&self) -> f64 {
        self.telemetry.time_us as f64 / 1e6
    }
}

/// Computes the derived signals with the plant model of a trace's scenario.
pub struct Deriver {
    model: PlantModel,
    params: Params,
    /// Where the plant parameters come from, in words.
    source: &'static str,
}

/// Errors of the derivation.
#[derive(Debug, thiserror::Error)]
pub enum DeriveError {
    /// The plant model could not be built.
    #[error("plant model: {0}")]
    Plant(#[from] kneexo_plant_sim::PlantError),
}

impl Deriver {
    /// The plant model the run's analysis used: the `[sim]` settings of the scenario the
    /// header carries; the calibrated defaults when the header's scenario does not parse
    /// (a trace of `kneexo flash`, or of a scenario this harness no longer reads). The joint
    /// geometry, and so the torque, is the calibrated one either way.
    pub fn for_header(header: &Header) -> Result<Deriver, DeriveError> {
        let scenario = Scenario::parse_recorded(
            &header.scenario_source,
            &header.scenario_file,
            kneexo_firmware::DEFAULT_CONFIG,
            &header.identified,
        )
        .ok();
        let params = scenario
            .as_ref()
            .map(|s| scenario_plant(&s.sim, s.seed))
            .unwrap_or_default();
        Ok(Deriver {
            model: PlantModel::new(params.clone())?,
            params,
            source: if scenario.is_some() {
                "from the trace's scenario [sim] settings"
            } else {
                "the calibrated defaults (the trace's scenario did not parse)"
            },
        })
    }

    /// The plant model of `params` (a served virtual exo's, before any scenario names one).
    pub fn for_params(params: Params) -> Result<Deriver, DeriveError> {
        Ok(Deriver {
            model: PlantModel::new(params.clone())?,
            params,
            source: "those the virtual exo was served with",
        })
    }

    /// The plant model.
    pub fn model(&self) -> &PlantModel {
        &self.model
    }

    /// A telemetry message with its derived signals.
    pub fn sample(&self, t_s: f64, seq: u16, telemetry: Telemetry) -> Sample {
        let mut s = Sample {
            t_s,
            seq,
            telemetry,
            torque_nm: [0.0; 2],
        };
        s.torque_nm = Leg::BOTH.map(|leg| self.model.torque_nm(s.angle_rad(leg), s.force_n(leg)));
        s
    }

    /// Where the torque comes from, in words (the exports carry it).
    pub fn provenance(&self) -> String {
        let j = &self.params.joint;
        format!(
            "knee torque = measured cylinder force x lever arm r(theta) at the measured knee angle; r from kneexo-plant-sim's calibrated joint (thigh mount {:.4} m, shank mount {:.4} m, included angle at extension {:.2} deg), r = a b sin(psi0 - theta) / D(theta); plant parameters {}; pressures: absolute Pa from the wire, bar gauge = (Pa - {ATMOSPHERE_PA}) / 1e5",
            j.thigh_mount_m,
            j.shank_mount_m,
            j.included_angle_at_extension_rad.to_degrees(),
            self.source
        )
    }
}

/// A cell of a derived row.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// A real number.
    Number(f64),
    /// An integer.
    Integer(i64),
    /// A true/false flag (0/1 in CSV).
    Flag(bool),
    /// A name.
    Text(String),
    /// Nothing (an empty CSV cell, JSON null).
    Missing,
}

/// The JSON-schema type of a column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// `number`.
    Number,
    /// `integer`.
    Integer,
    /// `boolean`.
    Flag,
    /// `string`.
    Text,
    /// `integer` or `null`.
    OptionalInteger,
    /// `string` or `null`.
    OptionalText,
}

/// One derived signal: its name (unit suffix), type, meaning and how to read it.
pub struct Column {
    /// Name, with its unit.
    pub name: &'static str,
    /// Type.
    pub kind: Kind,
    /// Meaning, for the MCAP schema.
    pub description: &'static str,
    /// The value of a sample.
    pub get: fn(&Sample) -> Value,
}

fn state_value(phase: Phase) -> Value {
    paper_state(phase).map_or(Value::Missing, |s| Value::Integer(i64::from(s)))
}

fn valve(s: &Sample, v: Valve) -> Value {
    Value::Flag(s.telemetry.actuators.energised(v))
}

macro_rules! leg_columns {
    ($leg:expr, $p:literal) => {
        [
            Column {
                name: concat!($p, "_angle_rad"),
                kind: Kind::Number,
                description: "knee angle, rad, flexion positive, 0 = straight",
                get: |s| Value::Number(s.angle_rad($leg)),
            },
            Column {
                name: concat!($p, "_angle_deg"),
                kind: Kind::Number,
                description: "knee angle, degrees, flexion positive",
                get: |s| Value::Number(s.angle_rad($leg).to_degrees()),
            },
            Column {
                name: concat!($p, "_velocity_rad_s"),
                kind: Kind::Number,
                description: "filtered knee angular speed, rad/s",
                get: |s| Value::Number(s.velocity_rad_s($leg)),
            },
            Column {
                name: concat!($p, "_force_n"),
                kind: Kind::Number,
                description: "cylinder force from the load cell, N, pushing (extending) positive",
                get: |s| Value::Number(s.force_n($leg)),
            },
            Column {
                name: concat!($p, "_torque_nm"),
                kind: Kind::Number,
                description: "knee torque, N m: cylinder force x the plant model's lever arm at the knee angle",
                get: |s| Value::Number(s.torque_nm[$leg.index()]),
            },
            Column {
                name: concat!($p, "_phase"),
                kind: Kind::Text,
                description: "controller phase",
                get: |s| Value::Text(phase_name(s.phase($leg)).to_string()),
            },
            Column {
                name: concat!($p, "_state"),
                kind: Kind::OptionalInteger,
                description: "the paper's state number 1-7 of the phase; null in the safe state and bench mode",
                get: |s| state_value(s.phase($leg)),
            },
            Column {
                name: concat!($p, "_valve1_energised"),
                kind: Kind::Flag,
                description: "valve 1 (clutch) energised, position 2",
                get: |s| valve(s, Valve::clutch($leg)),
            },
            Column {
                name: concat!($p, "_valve2_energised"),
                kind: Kind::Flag,
                description: "valve 2 (transfer) energised, position 2",
                get: |s| valve(s, Valve::transfer($leg)),
            },
        ]
    };
}

const COMMON: [Column; 7] = [
    Column {
        name: "t_s",
        kind: Kind::Number,
        description: "host time of arrival, s since the session opened its transport",
        get: |s| Value::Number(s.t_s),
    },
    Column {
        name: "device_time_s",
        kind: Kind::Number,
        description: "device time, s since boot",
        get: |s| Value::Number(s.device_time_s()),
    },
    Column {
        name: "seq",
        kind: Kind::Integer,
        description: "device frame sequence number",
        get: |s| Value::Integer(i64::from(s.seq)),
    },
    Column {
        name: "p_manifold_pa",
        kind: Kind::Number,
        description: "manifold pressure, absolute Pa",
        get: |s| Value::Number(s.manifold_pa()),
    },
    Column {
        name: "p_manifold_bar_gauge",
        kind: Kind::Number,
        description: "manifold pressure, bar above atmosphere (101325 Pa)",
        get: |s| Value::Number(s.manifold_bar_gauge()),
    },
    Column {
        name: "pump_on",
        kind: Kind::Flag,
        description: "the pump runs",
        get: |s| Value::Flag(s.pump_on()),
    },
    Column {
        name: "valve_p_energised",
        kind: Kind::Flag,
        description: "valve P (pump tube vent) energised",
        get: |s| valve(s, Valve::Pump),
    },
];

const DEVICE: [Column; 15] = [
    Column {
        name: "actuators",
        kind: Kind::Integer,
        description: "actuator word as driven (bit 0 left valve 1, 1 left valve 2, 2 right valve 1, 3 right valve 2, 4 valve P, 5 pump)",
        get: |s| Value::Integer(i64::from(s.telemetry.actuators.bits())),
    },
    Column {
        name: "mode",
        kind: Kind::Text,
        description: "device mode",
        get: |s| Value::Text(format!("{:?}", s.telemetry.mode).to_lowercase()),
    },
    Column {
        name: "armed",
        kind: Kind::Flag,
        description: "actuation enabled",
        get: |s| Value::Flag(s.telemetry.armed),
    },
    Column {
        name: "faults",
        kind: Kind::Text,
        description: "latched faults, names joined by '+'; empty when none",
        get: |s| {
            let names: Vec<&str> = s.telemetry.faults.iter().map(fault_name).collect();
            Value::Text(names.join("+"))
        },
    },
    Column {
        name: "worst_step_us",
        kind: Kind::Integer,
        description: "worst control step since boot, microseconds",
        get: |s| Value::Integer(i64::from(s.telemetry.worst_step_us)),
    },
    Column {
        name: "mean_step_us",
        kind: Kind::Integer,
        description: "mean execution time of the control steps since the previous telemetry frame, µs",
        get: |s| Value::Integer(i64::from(s.telemetry.mean_step_us)),
    },
    Column {
        name: "overruns",
        kind: Kind::Integer,
        description: "control steps that overran their period since boot",
        get: |s| Value::Integer(i64::from(s.telemetry.overruns)),
    },
    Column {
        name: "link_rx_frames",
        kind: Kind::Integer,
        description: "host frames the device accepted",
        get: |s| Value::Integer(i64::from(s.telemetry.link.rx_frames)),
    },
    Column {
        name: "link_rx_errors",
        kind: Kind::Integer,
        description: "host frames the device rejected, every kind",
        get: |s| Value::Integer(i64::from(s.telemetry.link.rx_errors.total())),
    },
    Column {
        name: "link_rx_errors_too_long",
        kind: Kind::Integer,
        description: "host frames the device rejected: no delimiter within the longest frame",
        get: |s| Value::Integer(i64::from(s.telemetry.link.rx_errors.too_long)),
    },
    Column {
        name: "link_rx_errors_cobs",
        kind: Kind::Integer,
        description: "host frames the device rejected: not valid COBS",
        get: |s| Value::Integer(i64::from(s.telemetry.link.rx_errors.cobs)),
    },
    Column {
        name: "link_rx_errors_too_short",
        kind: Kind::Integer,
        description: "host frames the device rejected: too short for the CRC",
        get: |s| Value::Integer(i64::from(s.telemetry.link.rx_errors.too_short)),
    },
    Column {
        name: "link_rx_errors_crc",
        kind: Kind::Integer,
        description: "host frames the device rejected: CRC mismatch (damage, or a frame of another link)",
        get: |s| Value::Integer(i64::from(s.telemetry.link.rx_errors.crc)),
    },
    Column {
        name: "link_rx_errors_payload",
        kind: Kind::Integer,
        description: "host frames the device rejected: CRC matched, payload not a message of this link",
        get: |s| Value::Integer(i64::from(s.telemetry.link.rx_errors.payload)),
    },
    Column {
        name: "link_tx_dropped",
        kind: Kind::Integer,
        description: "device frames the device could not send",
        get: |s| Value::Integer(i64::from(s.telemetry.link.tx_dropped)),
    },
];

const LEFT: [Column; 9] = leg_columns!(Leg::Left, "left");
const RIGHT: [Column; 9] = leg_columns!(Leg::Right, "right");

/// Every derived signal, in CSV column order.
pub static COLUMNS: [&[Column]; 4] = [&COMMON, &LEFT, &RIGHT, &DEVICE];

/// The columns, flat.
pub fn columns() -> impl Iterator<Item = &'static Column> {
    COLUMNS.iter().flat_map(|c| c.iter())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_seven_numbered_phases_carry_the_papers_numbers_in_cycle_order() {
        let cycle = [
            Phase::ReleaseAll,
            Phase::Charging,
            Phase::Charged,
            Phase::Torque,
            Phase::Damper,
            Phase::AirReturn,
            Phase::Holding,
        ];
        let numbers: Vec<Option<u8>> = cycle.iter().map(|&p| paper_state(p)).collect();
        assert_eq!(numbers, (1..=7).map(Some).collect::<Vec<_>>());
        assert_eq!(paper_state(Phase::Safe), None);
        assert_eq!(paper_state(Phase::Bench), None);
        assert_eq!(circled(4), "④");
    }

    #[test]
    fn column_names_are_unique_and_carry_no_spaces() {
        let names: Vec<&str> = columns().map(|c| c.name).collect();
        let mut sorted = names.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), names.len(), "{names:?}");
        assert!(names.iter().all(|n| !n.contains(' ') && !n.contains(',')));
    }
}
