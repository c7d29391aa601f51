//! The `kneexo` command line, parsed by clap. The binary resolves each subcommand through the
//! library; this module only describes the arguments.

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
    /// Print the plant model's report: Table I and the calibrated sit-stand cycle.
    Model(ModelArgs),
    /// Look at traces.
    #[command(subcommand)]
    Trace(TraceCommand),
    /// List serial ports, with USB vendor and product ids.
    Ports,
}

/// Arguments of `kneexo run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// The scenario file.
    pub scenario: PathBuf,
    /// Where: `sim` (built-in simulator), `serial:PATH[@BAUD]` (the exo; 115200 baud by default).
    #[arg(long, default_value = "sim")]
    pub target: String,
    /// The trace file (default: kneexo-traces/NAME.sim.jsonl, or NAME.UNIXTIME.jsonl on hardware).
    #[arg(long)]
    pub trace: Option<PathBuf>,
    /// Print the figures and verdicts as JSON instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `kneexo suite`.
#[derive(Debug, Args)]
pub struct SuiteArgs {
    /// The folder of scenarios.
    pub dir: PathBuf,
    /// Where (see `kneexo run --target`).
    #[arg(long, default_value = "sim")]
    pub target: String,
    /// Write JUnit XML here.
    #[arg(long)]
    pub junit: Option<PathBuf>,
    /// Folder for the traces.
    #[arg(long, default_value = "kneexo-traces")]
    pub traces: PathBuf,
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
