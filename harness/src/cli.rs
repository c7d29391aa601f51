//! The `kneexo` command line, parsed by clap. The binary resolves each subcommand through the
//! library; this module only describes the arguments.

use std::net::SocketAddr;
use std::path::PathBuf;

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
    /// Scenarios run at once on an in-process target (`sim`, `avr`); a serial or TCP
    /// target runs them one by one. Default: the machine's cores.
    #[arg(long, short = 'j')]
    pub jobs: Option<usize>,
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
    /// Compare two traces signal by signal; exit 1 when they differ beyond the tolerances.
    Diff {
        /// Trace A.
        a: PathBuf,
        /// Trace B.
        b: PathBuf,
        /// Manifold pressure tolerance, bar.
        #[arg(long, default_value_t = 0.02)]
        pressure_bar: f64,
        /// Knee angle tolerance, degrees.
        #[arg(long, default_value_t = 0.5)]
        angle_deg: f64,
        /// Cylinder force tolerance, N.
        #[arg(long, default_value_t = 2.0)]
        force_n: f64,
        /// Event and sample time tolerance, ms.
        #[arg(long, default_value_t = 20.0)]
        time_ms: f64,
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
