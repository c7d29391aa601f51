//! The `kneexo` command line, parsed by clap. The binary resolves each subcommand through the
//! library; this module only describes the arguments.

use std::net::SocketAddr;
use std::path::PathBuf;

use crate::targets::transport::{TargetSpec, TransportError};
use clap::{Args, Parser, Subcommand};

/// `kneexo`: hardware-in-the-loop test harness of the JSI-KneExo knee exoskeleton.
#[derive(Debug, Parser)]
#[command(name = "kneexo", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run one scenario and print the per-repetition table and the verdict.
    Run(RunArgs),
    /// Run every scenario (*.toml) of a folder; optionally write JUnit XML.
    Suite(SuiteArgs),
    /// The fault campaign: every injectable fault at every phase of the cycle, on each leg,
    /// in the simulator; prints the table (docs/FAULTS.md).
    Campaign(CampaignArgs),
    /// Print the plant model's report: Table I and the calibrated sit-stand cycle.
    Model(ModelArgs),
    /// Look at traces.
    #[command(subcommand)]
    Trace(TraceCommand),
    /// List serial ports, with USB vendor and product ids.
    Ports,
    /// Write the board firmware onto the exo's Arduino Mega 2560 with avrdude, then confirm
    /// the handshake (schema id, firmware version, reset cause).
    Flash(FlashArgs),
    /// The virtual exo outside the harness.
    #[command(subcommand)]
    Sim(SimSubcommand),
    /// Zero the pressure sensor and both load cells (exo vented and unloaded) and the knee
    /// encoders (standing straight, checked sitting), and store the zeros on the device.
    Calibrate(CalibrateArgs),
    /// Identify the device's components on the rig or against the plant.
    #[command(subcommand)]
    Identify(IdentifyCommand),
}

/// `kneexo identify …`.
#[derive(Debug, Subcommand)]
pub enum IdentifyCommand {
    /// The paper's pump characterisation: vent, fill in bench mode, fit
    /// p(t) = p_max (1 − e^(−t/k)); prints p_max, k and R².
    Pump(IdentifyPumpArgs),
    /// The cylinder's dead volume: charge the PAMs, hold the knee (standing, then seated),
    /// share the air into each cylinder in turn, solve Boyle's law with the plant's
    /// geometry; prints the least-squares dead volume, its residual and its quantisation
    /// bound.
    Volume(IdentifyVolumeArgs),
}

/// Where a rig command (`calibrate`, `identify`) runs.
#[derive(Debug, Args)]
pub struct RigTarget {
    /// Where (see `kneexo run --target`; the simulated plant by default).
    #[arg(long, default_value = "sim", conflicts_with = "port")]
    pub target: String,
    /// The exo's serial port: the same as `--target serial:PORT`.
    #[arg(long)]
    pub port: Option<String>,
    /// A served virtual exo's control channel (see `kneexo run --sim-control`).
    #[arg(long)]
    pub sim_control: Option<String>,
}

impl RigTarget {
    /// The target (`--port P` is `serial:P`, else `--target`) and the simulator channel,
    /// if one is given.
    pub fn parse(&self) -> Result<(TargetSpec, Option<TargetSpec>), TransportError> {
        let target = match &self.port {
            Some(port) => TargetSpec::parse(&format!("serial:{port}"))?,
            None => TargetSpec::parse(&self.target)?,
        };
        let sim_control = self
            .sim_control
            .as_deref()
            .map(TargetSpec::parse)
            .transpose()?;
        Ok((target, sim_control))
    }
}

/// Arguments of `kneexo identify volume`.
#[derive(Debug, Args)]
pub struct IdentifyVolumeArgs {
    /// Where it runs.
    #[command(flatten)]
    pub rig: RigTarget,
    /// Charge the PAMs to this pressure before each share, bar gauge.
    #[arg(long, default_value_t = crate::identify::volume::DEFAULT_CHARGE_BAR)]
    pub charge_bar: f64,
    /// Take each pose without confirming with Enter: 5 s each, announced on the terminal.
    #[arg(long)]
    pub yes: bool,
    /// The simulated plant's dead volume, cm³ (default: the plant's fitted one).
    #[arg(long)]
    pub sim_dead_volume_cm3: Option<f64>,
    /// The trace (default: kneexo-traces/identify-volume.sim.jsonl on the simulator,
    /// identify-volume.UNIXTIME.jsonl otherwise).
    #[arg(long)]
    pub trace: Option<PathBuf>,
    /// Write the result here (TOML) for a scenario's `[sim] identified`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print `{"dead_volume_cm3", "residual_cm3", "quantisation_cm3", "shares"}` as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `kneexo identify pump`.
#[derive(Debug, Args)]
pub struct IdentifyPumpArgs {
    /// Where it runs.
    #[command(flatten)]
    pub rig: RigTarget,
    /// How long the pump fills, s (the firmware cuts a pump after 30 s).
    #[arg(long, default_value_t = crate::identify::DEFAULT_FILL_S)]
    pub fill_s: f64,
    /// The simulated plant's pump: `BD-04A-20L` (the device's) or `BD-07A-35L`.
    #[arg(long, default_value = "BD-04A-20L")]
    pub pump: String,
    /// Both PAMs on the manifold, as the exo is built (default: one, as in the paper's pump
    /// figure): the simulated plant's, and on the rig what the result file records.
    #[arg(long)]
    pub both_pams: bool,
    /// The trace (default: kneexo-traces/identify-pump.sim.jsonl on the simulator,
    /// identify-pump.UNIXTIME.jsonl otherwise).
    #[arg(long)]
    pub trace: Option<PathBuf>,
    /// Write the result here (TOML) for a scenario's `[sim] identified`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print `{"p_max_bar", "k_s", "r2", …}` as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `kneexo calibrate`.
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    /// Where it runs.
    #[command(flatten)]
    pub rig: RigTarget,
    /// Take each pose without confirming with Enter: 5 s each, announced on the terminal.
    #[arg(long)]
    pub yes: bool,
    /// Telemetry frames averaged per pose.
    #[arg(long, default_value_t = crate::calibrate::DEFAULT_SAMPLES)]
    pub samples: usize,
    /// On a simulated target, offset a sensor of the plant first, `SENSOR=COUNTS`
    /// (`angle_left`, `angle_right`, `pressure`, `force_left`, `force_right`): something
    /// for the calibration to find. Repeatable.
    #[arg(long, value_name = "SENSOR=COUNTS", value_parser = parse_sensor_offset)]
    pub sim_offset: Vec<(kneexo_protocol::Sensor, i16)>,
    /// The trace (default: kneexo-traces/calibrate.sim.jsonl on the simulator,
    /// calibrate.UNIXTIME.jsonl otherwise).
    #[arg(long)]
    pub trace: Option<PathBuf>,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `SENSOR=COUNTS` of `--sim-offset`.
pub fn parse_sensor_offset(s: &str) -> Result<(kneexo_protocol::Sensor, i16), String> {
    let (name, counts) = s
        .split_once('=')
        .ok_or_else(|| format!("`{s}`: expected SENSOR=COUNTS"))?;
    let sensor = crate::scenario::named(crate::scenario::SENSORS, name).ok_or_else(|| {
        let names: Vec<&str> = crate::scenario::SENSORS.iter().map(|(n, _)| *n).collect();
        format!("`{name}`: not a sensor (one of {})", names.join(", "))
    })?;
    let counts = counts
        .parse::<i16>()
        .map_err(|e| format!("`{counts}`: not a count ({e})"))?;
    Ok((sensor, counts))
}

/// Arguments of `kneexo flash`.
#[derive(Debug, Args)]
pub struct FlashArgs {
    /// The board's serial port (default: the one attached Arduino Mega 2560, by USB id).
    #[arg(long)]
    pub port: Option<String>,
    /// The Intel HEX to write (default: what `firmware/boards/mega2560/build.sh` produces).
    #[arg(long)]
    pub hex: Option<PathBuf>,
    /// The avrdude program.
    #[arg(long, default_value = "avrdude")]
    pub avrdude: String,
    /// Write nothing; only confirm the handshake with the firmware already on the board.
    #[arg(long)]
    pub confirm_only: bool,
    /// The confirmation's trace (default: kneexo-traces/flash.UNIXTIME.jsonl).
    #[arg(long)]
    pub trace: Option<PathBuf>,
}

/// `kneexo sim …`.
#[derive(Debug, Subcommand)]
pub enum SimSubcommand {
    /// Serve the virtual exo in real time on a pseudo-terminal (default) or a TCP port, with
    /// the simulator's control channel on a second one; runs until Ctrl-C.
    Serve(ServeArgs),
}

/// Arguments of `kneexo sim serve`.
#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Serve the device link on a new pseudo-terminal (the default).
    #[arg(long, conflicts_with = "tcp")]
    pub pty: bool,
    /// Serve the device link on TCP instead: `ADDR:PORT`, or `PORT` for 127.0.0.1.
    #[arg(long, value_parser = parse_listen_addr)]
    pub tcp: Option<SocketAddr>,
    /// The control channel on TCP (default: a second pty, or the next port after `--tcp`).
    #[arg(long, value_parser = parse_listen_addr)]
    pub control_tcp: Option<SocketAddr>,
    /// Allow `--tcp` / `--control-tcp` on an address other than loopback: whoever connects
    /// there commands the exo and its simulator.
    #[arg(long)]
    pub allow_remote: bool,
    /// Take the plant settings (`[sim]`) and seed from this scenario.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Serve the board firmware (an ATmega2560 ELF) in the emulator instead of the host
    /// core (needs the `avr` feature).
    #[arg(long, value_name = "ELF")]
    pub firmware: Option<PathBuf>,
    /// The plant's seed (default: the scenario's, or 1).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Line rate of the device link, baud 8N1; 0: unlimited.
    #[arg(long, default_value_t = crate::targets::transport::DEFAULT_BAUD)]
    pub baud: u32,
    /// Probability that a bit on the device link flips.
    #[arg(long, default_value_t = 0.0)]
    pub flip_rate: f64,
    /// Probability that a byte on the device link is lost.
    #[arg(long, default_value_t = 0.0)]
    pub drop_rate: f64,
    /// Probability that a byte on the device link arrives twice.
    #[arg(long, default_value_t = 0.0)]
    pub dup_rate: f64,
    /// Extra delay of every byte on the device link, ms.
    #[arg(long, default_value_t = 0.0)]
    pub delay_ms: f64,
    /// Seed of the link's damage.
    #[arg(long, default_value_t = 1)]
    pub link_seed: u64,
    /// The last part of each control period spun instead of slept, µs (0: sleep only,
    /// 1000: spin always). The default keeps the loop on time on a noisy machine at the cost
    /// of most of a core; lower it to spare the CPU.
    #[arg(long, default_value_t = crate::serve::DEFAULT_SPIN_US)]
    pub spin_us: u64,
    /// Run the control loop under the real-time FIFO scheduler (needs root or
    /// CAP_SYS_NICE; without it the loop runs on and says so).
    #[arg(long)]
    pub realtime: bool,
    /// Log the loop statistics this often, s (0: only at the end).
    #[arg(long, default_value_t = 10.0)]
    pub report_s: f64,
    /// Publish the session live to Foxglove over its WebSocket protocol (`ws://ADDR`;
    /// default 127.0.0.1:8765, the app's default): telemetry with the derived signals, each
    /// leg's phase, events, verdicts. Give the address as `--live=ADDR`.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, require_equals = true, default_missing_value = "127.0.0.1:8765", value_parser = parse_listen_addr)]
    pub live: Option<SocketAddr>,
    /// Let `--live` listen on an address other than loopback (anyone who reaches it can
    /// watch the session).
    #[arg(long, requires = "live")]
    pub live_allow_remote: bool,
}

/// `ADDR:PORT`, or a bare `PORT` on the loopback address.
pub fn parse_listen_addr(s: &str) -> Result<SocketAddr, String> {
    if let Ok(port) = s.parse::<u16>() {
        return Ok(SocketAddr::from(([127, 0, 0, 1], port)));
    }
    s.parse::<SocketAddr>()
        .map_err(|e| format!("`{s}`: expected ADDR:PORT or PORT ({e})"))
}

/// Arguments of `kneexo run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// The scenario file.
    pub scenario: PathBuf,
    /// Where: `sim` (built-in simulator), `avr[:ELF]` (the board firmware in an emulator
    /// against the built-in plant; needs the `avr` feature), `serial:PATH[@BAUD]` (the exo;
    /// 115200 baud by default), `tcp:HOST:PORT` (a served virtual exo).
    #[arg(long, default_value = "sim")]
    pub target: String,
    /// The simulator's control channel of a served virtual exo (`kneexo sim serve` prints
    /// it): `serial:PATH` or `tcp:HOST:PORT`. The harness power-cycles the virtual exo into
    /// the scenario's plant (`[sim]`, seed) and link (`[link]`) through it, then sends the
    /// scenario's cues, fault injections and link cuts there.
    #[arg(long)]
    pub sim_control: Option<String>,
    /// The trace file (default: kneexo-traces/NAME.sim.jsonl, or NAME.UNIXTIME.jsonl on hardware).
    #[arg(long)]
    pub trace: Option<PathBuf>,
    /// Print the figures and verdicts as JSON instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Also export the trace when the run ends, beside it (`NAME.sim.csv` with
    /// `NAME.sim.events.csv`, `NAME.sim.mcap`); repeat for both.
    #[arg(long, value_enum)]
    pub export: Vec<ExportFormat>,
    /// Also draw the paper's figures of the run here (`.svg` or `.png`).
    #[arg(long, value_name = "FIG")]
    pub plot: Option<PathBuf>,
    /// Publish the session live to Foxglove over its WebSocket protocol (`ws://ADDR`;
    /// default 127.0.0.1:8765, the app's default): telemetry with the derived signals, each
    /// leg's phase, events, verdicts. Give the address as `--live=ADDR`.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, require_equals = true, default_missing_value = "127.0.0.1:8765", value_parser = parse_listen_addr)]
    pub live: Option<SocketAddr>,
    /// Let `--live` listen on an address other than loopback (anyone who reaches it can
    /// watch the session).
    #[arg(long, requires = "live")]
    pub live_allow_remote: bool,
    /// On hardware, arm without asking (an unattended rig). Without it the harness asks on
    /// the terminal before it sends anything, and refuses when stdin is not a terminal.
    #[arg(long, short = 'y')]
    pub yes: bool,
}

/// An export format of `--export`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ExportFormat {
    /// CSV: one row per telemetry sample, and an events file.
    Csv,
    /// MCAP with JSON schemas, for Foxglove.
    Mcap,
}

/// Arguments of `kneexo suite`.
#[derive(Debug, Args)]
pub struct SuiteArgs {
    /// The folder of scenarios.
    pub dir: PathBuf,
    /// Where (see `kneexo run --target`).
    #[arg(long, default_value = "sim")]
    pub target: String,
    /// The simulator's control channel of a served virtual exo (see `kneexo run
    /// --sim-control`); each scenario power-cycles it into the scenario's plant first.
    #[arg(long)]
    pub sim_control: Option<String>,
    /// Write JUnit XML here.
    #[arg(long)]
    pub junit: Option<PathBuf>,
    /// Folder for the traces.
    #[arg(long, default_value = "kneexo-traces")]
    pub traces: PathBuf,
    /// Also export each scenario's trace beside it (see `kneexo run --export`).
    #[arg(long, value_enum)]
    pub export: Vec<ExportFormat>,
    /// Scenarios run at once on the simulated targets (`sim`, `avr`); output and JUnit
    /// keep the path order.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..))]
    pub jobs: u16,
}

/// Arguments of `kneexo campaign`.
#[derive(Debug, Args)]
pub struct CampaignArgs {
    /// Scenarios at once (default: the machine's cores).
    #[arg(long, short = 'j')]
    pub jobs: Option<usize>,
    /// Write the generated scenarios here (`PHASE/INJECTION.toml`) and keep them, to run
    /// elsewhere with `kneexo run` or `kneexo suite`; without it they go to a temporary
    /// folder that is removed.
    #[arg(long, value_name = "DIR")]
    pub emit: Option<PathBuf>,
    /// Only write the scenarios (with `--emit`); run nothing.
    #[arg(long, requires = "emit")]
    pub emit_only: bool,
    /// Keep the traces here (default: a temporary folder, removed).
    #[arg(long, value_name = "DIR")]
    pub traces: Option<PathBuf>,
    /// Print the table as JSON instead of Markdown.
    #[arg(long)]
    pub json: bool,
    /// Write JUnit XML here (one suite per case, one test case per expectation).
    #[arg(long, value_name = "FILE")]
    pub junit: Option<PathBuf>,
    /// Run the deterministic subset the snapshot test holds instead of the whole matrix.
    #[arg(long)]
    pub subset: bool,
}

/// Arguments of `kneexo model`.
#[derive(Debug, Args)]
pub struct ModelArgs {
    /// Print JSON (pressures bar gauge, times s, frequencies per minute, torques N·m).
    #[arg(long)]
    pub json: bool,
    /// An identification result (`kneexo identify pump|volume --out`) whose values the
    /// model takes, shown as measured; repeatable, one of each kind.
    #[arg(long, value_name = "FILE")]
    pub identified: Vec<PathBuf>,
}

/// `kneexo trace …`.
#[derive(Debug, Subcommand)]
pub enum TraceCommand {
    /// What a trace holds: identities, frames, errors, transitions, faults, verdicts.
    Summary {
        /// The trace.
        trace: PathBuf,
    },
    /// Export a trace as CSV (one row per telemetry sample, units in the column names, and
    /// an events file beside it) and/or MCAP (for Foxglove).
    Export {
        /// The trace.
        trace: PathBuf,
        /// Write the telemetry CSV here, and the events to `STEM.events.csv` beside it.
        #[arg(long, value_name = "OUT")]
        csv: Option<PathBuf>,
        /// Write the MCAP file here.
        #[arg(long, value_name = "OUT")]
        mcap: Option<PathBuf>,
    },
    /// Draw the paper's figures of a trace: pressure vs time with the states, torque vs
    /// time per leg, torque vs knee angle beside the model's.
    Plot {
        /// The trace.
        trace: PathBuf,
        /// The figure (`.svg` or `.png`).
        #[arg(short, long, value_name = "FIG")]
        output: PathBuf,
        /// Draw from this host time on, s.
        #[arg(long, value_name = "S")]
        from: Option<f64>,
        /// Draw up to this host time, s.
        #[arg(long, value_name = "S")]
        to: Option<f64>,
    },
    /// What changed in behaviour between two traces: verdicts first (and set-up
    /// differences), then a trace ending early, transitions and faults paired by time, then
    /// the signals up to the shorter trace's end; exit 1 when they differ beyond the
    /// tolerances.
    Diff {
        /// Trace A.
        a: PathBuf,
        /// Trace B.
        b: PathBuf,
        /// Manifold pressure tolerance, bar (default: 1.5 pressure-transducer counts,
        /// 0.0183 bar).
        #[arg(long)]
        pressure_bar: Option<f64>,
        /// Knee angle tolerance, degrees (default 0.5).
        #[arg(long)]
        angle_deg: Option<f64>,
        /// Cylinder force tolerance, N (default: 1.5 load-cell counts, 3.6 N).
        #[arg(long)]
        force_n: Option<f64>,
        /// Transition, fault and sample time tolerance, ms (default 20).
        #[arg(long)]
        time_ms: Option<f64>,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bare_port_listens_on_loopback_and_an_address_is_taken_as_given() {
        assert_eq!(
            parse_listen_addr("7070").unwrap(),
            SocketAddr::from(([127, 0, 0, 1], 7070))
        );
        assert_eq!(
            parse_listen_addr("0.0.0.0:7070").unwrap(),
            SocketAddr::from(([0, 0, 0, 0], 7070))
        );
        let e = parse_listen_addr("localhost").unwrap_err();
        assert!(
            e.starts_with("`localhost`: expected ADDR:PORT or PORT"),
            "{e}"
        );
    }
}
