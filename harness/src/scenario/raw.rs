//! The scenario file as written: TOML deserialized into plain structs that mirror it, every
//! table closed to unknown keys, every value that a later check may reject kept with its span.
//! [`super::resolve`] turns this into the [`super::Scenario`] that runs.

use serde::Deserialize;
use toml::Spanned;

/// A whole scenario file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct File {
    pub scenario: Meta,
    #[serde(default)]
    pub device: Device,
    #[serde(default)]
    pub sim: Sim,
    pub link: Option<Spanned<Link>>,
    pub cues: Option<Spanned<Cues>>,
    #[serde(default)]
    pub motion: Vec<Spanned<MotionItem>>,
    #[serde(default)]
    pub action: Vec<Spanned<Action>>,
    #[serde(default)]
    pub expect: Vec<Spanned<Expect>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Meta {
    pub name: Spanned<String>,
    #[serde(default)]
    pub description: String,
    /// Seed of the simulator's noise; ignored on hardware.
    #[serde(default)]
    pub seed: u64,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Device {
    pub mode: Option<Spanned<String>>,
    pub setpoint_bar_gauge: Option<Spanned<f64>>,
    pub hysteresis_bar: Option<Spanned<f64>>,
    pub heartbeat_timeout_ms: Option<Spanned<u32>>,
    pub telemetry_period_ms: Option<Spanned<u32>>,
    #[serde(default)]
    pub thresholds: Thresholds,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Thresholds {
    pub seated_angle_deg: Option<Spanned<f64>>,
    pub standing_angle_deg: Option<Spanned<f64>>,
    pub rise_velocity_deg_s: Option<Spanned<f64>>,
    pub dwell_ms: Option<Spanned<u32>>,
    pub air_return_ms: Option<Spanned<u32>>,
    pub velocity_filter_ms: Option<Spanned<u32>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sim {
    pub pump: Option<Spanned<String>>,
    pub seated_angle_deg: Option<Spanned<f64>>,
    /// The right leg starts each movement this much later, s.
    pub right_leg_delay_s: Option<Spanned<f64>>,
    /// The right knee's seated angle minus the left's, degrees.
    pub right_seated_offset_deg: Option<Spanned<f64>>,
    /// Standard deviation of the knee-angle tremor the subject adds, degrees.
    pub tremor_deg: Option<Spanned<f64>>,
    /// Identification result files, relative to the scenario file.
    pub identified: Option<Vec<Spanned<String>>>,
}

/// The virtual serial link's impairments (simulator only).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Link {
    pub baud: Option<Spanned<u32>>,
    pub flip_rate: Option<Spanned<f64>>,
    pub drop_rate: Option<Spanned<f64>>,
    pub dup_rate: Option<Spanned<f64>>,
    pub delay_ms: Option<Spanned<f64>>,
    pub seed: Option<Spanned<u64>>,
}

/// What the cues wait for, and how long.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cues {
    pub driven_by: Option<Spanned<String>>,
    pub movement_warn_s: Option<Spanned<f64>>,
    pub movement_stop_s: Option<Spanned<f64>>,
    pub charge_warn_s: Option<Spanned<f64>>,
    pub charge_stop_s: Option<Spanned<f64>>,
}

/// One entry of the motion script: a single movement or a repeat block.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionItem {
    pub sit_s: Option<Spanned<f64>>,
    pub stand_up_s: Option<Spanned<f64>>,
    pub stand_s: Option<Spanned<f64>>,
    pub sit_down_s: Option<Spanned<f64>>,
    pub repeat: Option<Spanned<u32>>,
    pub steps: Option<Vec<Spanned<MotionItem>>>,
}

/// Something the harness does at a time.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Action {
    pub at_s: Spanned<f64>,
    #[serde(rename = "do")]
    pub what: Spanned<String>,
    // Parameters, by action.
    pub chamber: Option<Spanned<String>>,
    pub diameter_um: Option<Spanned<u32>>,
    pub valve: Option<Spanned<String>>,
    pub position: Option<Spanned<u8>>,
    pub flow_percent: Option<Spanned<u32>>,
    pub sensor: Option<Spanned<String>>,
    pub offset_counts: Option<Spanned<i32>>,
    pub sigma_counts: Option<Spanned<u32>>,
    pub duration_s: Option<Spanned<f64>>,
    pub setpoint_bar_gauge: Option<Spanned<f64>>,
}

/// An expectation.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Expect {
    pub kind: Spanned<String>,
    pub label: Option<String>,
    // Parameters, by kind.
    pub leg: Option<Spanned<String>>,
    pub sequence: Option<Spanned<Vec<Spanned<String>>>>,
    pub repetitions: Option<Spanned<u32>>,
    pub at: Option<Spanned<String>>,
    pub repetition: Option<Spanned<u32>>,
    pub bar_gauge: Option<Spanned<f64>>,
    pub tolerance_bar: Option<Spanned<f64>>,
    pub min_bar_gauge: Option<Spanned<f64>>,
    pub max_bar_gauge: Option<Spanned<f64>>,
    pub from_s: Option<Spanned<f64>>,
    pub to_s: Option<Spanned<f64>>,
    pub nm: Option<Spanned<f64>>,
    pub tolerance_nm: Option<Spanned<f64>>,
    pub s: Option<Spanned<f64>>,
    pub tolerance_s: Option<Spanned<f64>>,
    pub max_s: Option<Spanned<f64>>,
    pub min_bar: Option<Spanned<f64>>,
    pub fault: Option<Spanned<String>>,
    pub within_ms: Option<Spanned<f64>>,
    pub after_s: Option<Spanned<f64>>,
    pub reason: Option<Spanned<String>>,
    pub pressure_band_bar: Option<Spanned<f64>>,
    pub torque_band_nm: Option<Spanned<f64>>,
    pub min_rejected: Option<Spanned<u32>>,
    pub max_rejected: Option<Spanned<u32>>,
    pub min_lost: Option<Spanned<u32>>,
    pub max_lost: Option<Spanned<u32>>,
    pub min_device_rejected: Option<Spanned<u32>>,
    pub max_device_rejected: Option<Spanned<u32>>,
}
