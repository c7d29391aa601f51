//! The `kneexo` binary: `main -> run -> ExitCode`. Parses the command line, runs the
//! subcommand through the library, prints its output, or its error once, whole. Exit codes:
//! 0 every expectation held, 1 an expectation failed (or traces differ), 2 the harness could
//! not run (bad file, no device, version mismatch, interrupted).

use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use kneexo_harness::cli::{Cli, Command, ModelArgs, RunArgs, SuiteArgs, TraceCommand};
use kneexo_harness::runner::{RunOptions, run_scenario};
use kneexo_harness::session::Interrupt;
use kneexo_harness::trace::Trace;
use kneexo_harness::trace_tools::{self, Tolerances};
use kneexo_harness::transport::TargetSpec;
use kneexo_harness::{EXIT_COULD_NOT_RUN, EXIT_FAILED, EXIT_PASSED, ports, report, suite};
use kneexo_plant_sim::{ModelReport, Params};

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let interrupt = Interrupt::new();
    let flag = interrupt.clone();
    if let Err(e) = ctrlc::set_handler(move || flag.raise()) {
        tracing::warn!("Ctrl-C will not make the device safe: {e}");
    }
    match run(cli, &interrupt) {
        Ok(code) => ExitCode::from(code),
        Err(err) => {
            eprintln!("kneexo: {err:#}");
            ExitCode::from(EXIT_COULD_NOT_RUN)
        }
    }
}

fn run(cli: Cli, interrupt: &Interrupt) -> anyhow::Result<u8> {
    match cli.command {
        Command::Run(args) => run_one(&args, interrupt),
        Command::Suite(args) => run_suite(&args, interrupt),
        Command::Model(args) => model(&args),
        Command::Trace(TraceCommand::Summary { trace }) => {
            let t = Trace::read(&trace)?;
            print!("{}", trace_tools::summary(&t));
            Ok(EXIT_PASSED)
        }
        Command::Trace(TraceCommand::Diff {
            a,
            b,
            pressure_bar,
            angle_deg,
            force_n,
            time_ms,
        }) => {
            let (ta, tb) = (Trace::read(&a)?, Trace::read(&b)?);
            let d = trace_tools::diff(
                &ta,
                &tb,
                Tolerances {
                    pressure_bar,
                    angle_deg,
                    force_n,
                    time_s: time_ms / 1e3,
                },
            );
            for line in &d.differences {
                println!("{line}");
            }
            let worst: Vec<String> = d.worst.iter().map(|(k, v)| format!("{k} {v:.4}")).collect();
            println!(
                "{}: largest deviations {}",
                if d.same() {
                    "same within tolerances"
                } else {
                    "traces differ"
                },
                worst.join(", ")
            );
            Ok(if d.same() { EXIT_PASSED } else { EXIT_FAILED })
        }
        Command::Ports => {
            let list = ports::list().context("cannot list serial ports")?;
            if list.is_empty() {
                println!("no serial ports");
            }
            for line in list {
                println!("{line}");
            }
            Ok(EXIT_PASSED)
        }
    }
}

fn run_one(args: &RunArgs, interrupt: &Interrupt) -> anyhow::Result<u8> {
    let target = TargetSpec::parse(&args.target)?;
    let result = run_scenario(
        &args.scenario,
        &RunOptions {
            target,
            trace: args.trace.clone(),
            interrupt: interrupt.clone(),
        },
    )?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "scenario": result.scenario.name,
                "target": result.target,
                "trace": result.trace,
                "passed": result.passed(),
                "analysis": result.analysis,
                "outcomes": result.outcomes,
            }))?
        );
    } else {
        print!(
            "{}",
            report::run_report(
                &result.scenario,
                &result.target,
                &result.analysis,
                &result.outcomes
            )
        );
        println!("trace: {}", result.trace.display());
    }
    Ok(if result.passed() {
        EXIT_PASSED
    } else {
        EXIT_FAILED
    })
}

fn run_suite(args: &SuiteArgs, interrupt: &Interrupt) -> anyhow::Result<u8> {
    let target = TargetSpec::parse(&args.target)?;
    let entries = suite::run_suite(&args.dir, &target, &args.traces, interrupt)?;
    if let Some(path) = &args.junit {
        suite::write_junit(&entries, path)?;
    }
    let (mut passed, mut failed, mut broken) = (0, 0, 0);
    for e in &entries {
        match &e.result {
            Ok(r) if r.passed() => {
                passed += 1;
                println!(
                    "PASS  {}  ({:.2} s)",
                    e.path.display(),
                    e.elapsed.as_secs_f64()
                );
            }
            Ok(r) => {
                failed += 1;
                println!("FAIL  {}", e.path.display());
                for o in r.outcomes.iter().filter(|o| !o.passed) {
                    println!("      {} ({}): {}", o.label, o.location, o.detail);
                }
            }
            Err(err) => {
                broken += 1;
                println!("ERROR {}: {err}", e.path.display());
            }
        }
    }
    println!("{passed} passed, {failed} failed, {broken} could not run");
    if interrupt.raised() {
        anyhow::bail!("interrupted");
    }
    Ok(if broken > 0 {
        EXIT_COULD_NOT_RUN
    } else if failed > 0 {
        EXIT_FAILED
    } else {
        EXIT_PASSED
    })
}

fn model(args: &ModelArgs) -> anyhow::Result<u8> {
    let report =
        ModelReport::compute(&Params::default()).context("could not compute the model report")?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("{report}");
    }
    Ok(EXIT_PASSED)
}
