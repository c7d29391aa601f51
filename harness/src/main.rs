//! The `kneexo` binary: `main -> run -> ExitCode`. Parses the command line, runs the
//! subcommand through the library, prints its output, or its error once, whole. Exit codes:
//! 0 every expectation held, 1 an expectation failed (or traces differ), 2 the harness could
//! not run (bad file, no device, version mismatch, interrupted).

use std::path::Path;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use kneexo_harness::cli::{
    CampaignArgs, Cli, Command, ExportFormat, FlashArgs, ModelArgs, RunArgs, ServeArgs,
    SimSubcommand, SuiteArgs, TraceCommand,
};
use kneexo_harness::runner::{RunOptions, run_scenario_with};
use kneexo_harness::scenario::Scenario;
use kneexo_harness::serve::{Listen, ServeOptions, Server};
use kneexo_harness::session::Interrupt;
use kneexo_harness::targets::emulated_board;
use kneexo_harness::targets::line::Impairments;
use kneexo_harness::targets::sim::Exo;
use kneexo_harness::targets::sim::{plant_params, plant_setup};
use kneexo_harness::targets::transport::TargetSpec;
use kneexo_harness::trace::Trace;
use kneexo_harness::trace::tools::{self as trace_tools, Tolerances};
use kneexo_harness::trace::{export as trace_export, plot as trace_plot};
use kneexo_harness::{EXIT_COULD_NOT_RUN, EXIT_FAILED, EXIT_PASSED, ports, report, suite};
use kneexo_plant_sim::{ModelReport, Params};

/// Writes to stdout; a closed pipe (`kneexo … | head`) ends the output quietly instead of
/// panicking as `println!` would.
fn emit(text: std::fmt::Arguments<'_>) -> anyhow::Result<()> {
    use std::io::Write as _;
    let mut out = std::io::stdout().lock();
    match out.write_fmt(text).and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

macro_rules! out {
    ($($arg:tt)*) => { emit(format_args!($($arg)*))? };
}

macro_rules! outln {
    ($($arg:tt)*) => { emit(format_args!("{}\n", format_args!($($arg)*)))? };
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // `sim serve` logs its loop statistics and clients as it goes.
    let default_filter = match cli.command {
        Command::Sim(SimSubcommand::Serve(_)) => "warn,kneexo_harness::serve=info",
        _ => "warn",
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter)),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let interrupt = Interrupt::new();
    let flag = interrupt.clone();
    if let Err(e) = ctrlc::set_handler(move || flag.raise()) {
        tracing::warn!("Ctrl-C will not make the device safe: {e}");
    }
    match run(cli, &interrupt) {
        Ok(code) => ExitCode::from(code),
        Err(err) => {
            eprintln!("kneexo: {}", error_text(&err));
            ExitCode::from(EXIT_COULD_NOT_RUN)
        }
    }
}

/// The error and its causes, each cause once: a cause whose text its error already shows
/// (`{path}: {source}`) is not repeated.
fn error_text(err: &anyhow::Error) -> String {
    let mut text = err.to_string();
    for cause in err.chain().skip(1) {
        let said = cause.to_string();
        if !text.contains(&said) {
            text.push_str(": ");
            text.push_str(&said);
        }
    }
    text
}

fn run(cli: Cli, interrupt: &Interrupt) -> anyhow::Result<u8> {
    match cli.command {
        Command::Run(args) => run_one(&args, interrupt),
        Command::Suite(args) => run_suite(&args, interrupt),
        Command::Campaign(args) => campaign(&args, interrupt),
        Command::Model(args) => model(&args),
        Command::Trace(TraceCommand::Summary { trace }) => {
            let t = Trace::read(&trace)?;
            out!("{}", trace_tools::summary(&t));
            Ok(EXIT_PASSED)
        }
        Command::Trace(TraceCommand::Export { trace, csv, mcap }) => {
            if csv.is_none() && mcap.is_none() {
                anyhow::bail!("say what to write: --csv OUT and/or --mcap OUT");
            }
            if let Some(out) = &csv {
                report_export(&trace_export::csv(&trace, out)?)?;
            }
            if let Some(out) = &mcap {
                report_export(&trace_export::mcap(&trace, out)?)?;
            }
            Ok(EXIT_PASSED)
        }
        Command::Trace(TraceCommand::Plot {
            trace,
            output,
            from,
            to,
        }) => {
            trace_plot::plot(
                &trace,
                &output,
                trace_plot::Window {
                    from_s: from,
                    to_s: to,
                },
            )?;
            outln!("figure: {}", output.display());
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
                outln!("{line}");
            }
            let worst: Vec<String> = d.worst.iter().map(|(k, v)| format!("{k} {v:.4}")).collect();
            outln!(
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
        Command::Sim(SimSubcommand::Serve(args)) => serve(&args, interrupt),
        Command::Flash(args) => flash(&args, interrupt.clone()),
        Command::Ports => {
            let list = ports::list().context("cannot list serial ports")?;
            if list.is_empty() {
                outln!("no serial ports");
            }
            for line in &list {
                outln!("{line}");
            }
            if !ports::has_mega(&list) {
                outln!("{}", ports::NO_MEGA_HINT);
            }
            Ok(EXIT_PASSED)
        }
    }
}

fn describe_export(done: &trace_export::Exported) -> String {
    let files: Vec<String> = done.files.iter().map(|f| f.display().to_string()).collect();
    format!(
        "exported {} telemetry samples, {} events, {} verdicts: {}",
        done.telemetry,
        done.events,
        done.verdicts,
        files.join(", ")
    )
}

fn report_export(done: &trace_export::Exported) -> anyhow::Result<()> {
    outln!("{}", describe_export(done));
    Ok(())
}

/// Writes the exports asked for beside a trace: `X.jsonl` → `X.csv` (+ `X.events.csv`),
/// `X.mcap`; says so on stderr (stdout may be JSON).
fn export_beside(trace: &std::path::Path, formats: &[ExportFormat]) -> anyhow::Result<()> {
    for f in formats {
        let done = match f {
            ExportFormat::Csv => trace_export::csv(trace, &trace.with_extension("csv"))?,
            ExportFormat::Mcap => trace_export::mcap(trace, &trace.with_extension("mcap"))?,
        };
        eprintln!("{}", describe_export(&done));
    }
    Ok(())
}

fn flash(args: &FlashArgs, interrupt: Interrupt) -> anyhow::Result<u8> {
    let unix_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let options = kneexo_harness::flash::FlashOptions {
        port: args.port.clone(),
        hex: args
            .hex
            .clone()
            .unwrap_or_else(|| std::path::PathBuf::from(kneexo_harness::flash::DEFAULT_HEX)),
        avrdude: args.avrdude.clone(),
        confirm_only: args.confirm_only,
        trace: args.trace.clone().unwrap_or_else(|| {
            std::path::PathBuf::from(format!("kneexo-traces/flash.{unix_s}.jsonl"))
        }),
    };
    let done = kneexo_harness::flash::flash(&options, interrupt)?;
    if let Some(command) = &done.command {
        outln!("flashed: {command}");
    }
    let h = done.hello;
    outln!(
        "{}: firmware {}.{}.{} on {:?}, protocol {}, schema id {:#010x} (matches this harness), control rate {} Hz, last reset: {:?}",
        done.port,
        h.firmware_version.major,
        h.firmware_version.minor,
        h.firmware_version.patch,
        h.board,
        h.protocol_version,
        h.schema_id,
        h.control_rate_hz,
        h.reset_cause
    );
    outln!("trace: {}", done.trace.display());
    Ok(EXIT_PASSED)
}

fn run_one(args: &RunArgs, interrupt: &Interrupt) -> anyhow::Result<u8> {
    let target = TargetSpec::parse(&args.target)?;
    let sim_control = args
        .sim_control
        .as_deref()
        .map(TargetSpec::parse)
        .transpose()?;
    let result = run_scenario_with(
        &args.scenario,
        &RunOptions {
            target,
            trace: args.trace.clone(),
            interrupt: interrupt.clone(),
        },
        sim_control.as_ref(),
    )?;
    if args.json {
        outln!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "scenario": result.scenario.name,
                "target": result.target,
                "firmware": result.firmware.as_ref().map(|f| serde_json::json!({
                    "sha256": f.sha256,
                    "emulator": f.emulator,
                    "unlike_sim": f.differences,
                })),
                "trace": result.trace,
                "passed": result.passed(),
                "analysis": result.analysis,
                "outcomes": result.outcomes,
            }))?
        );
    } else {
        out!(
            "{}",
            report::run_report(
                &result.scenario,
                &result.target,
                result.firmware.as_ref(),
                &result.analysis,
                &result.outcomes
            )
        );
        outln!("trace: {}", result.trace.display());
    }
    export_beside(&result.trace, &args.export)?;
    if let Some(fig) = &args.plot {
        trace_plot::plot(&result.trace, fig, trace_plot::Window::default())?;
        eprintln!("figure: {}", fig.display());
    }
    Ok(if result.passed() {
        EXIT_PASSED
    } else {
        EXIT_FAILED
    })
}

fn campaign(args: &CampaignArgs, interrupt: &Interrupt) -> anyhow::Result<u8> {
    use kneexo_harness::campaign::{self, CampaignOptions};
    let cases = if args.subset {
        campaign::subset()
    } else {
        campaign::cases()
    };
    if args.emit_only {
        let dir = args.emit.as_deref().unwrap_or(Path::new("."));
        campaign::emit(&cases, dir)?;
        outln!("{} scenarios written below {}", cases.len(), dir.display());
        return Ok(EXIT_PASSED);
    }
    let scratch = std::env::temp_dir().join(format!("kneexo-campaign-{}", std::process::id()));
    let options = CampaignOptions {
        cases,
        emit: args
            .emit
            .clone()
            .unwrap_or_else(|| scratch.join("scenarios")),
        traces: args
            .traces
            .clone()
            .unwrap_or_else(|| scratch.join("traces")),
        jobs: args.jobs.unwrap_or_else(cores),
    };
    let result = campaign::run(&options, interrupt);
    if scratch.exists() {
        std::fs::remove_dir_all(&scratch)?;
    }
    let (table, entries, elapsed) = result?;
    if let Some(path) = &args.junit {
        suite::write_junit(&entries, path)?;
    }
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&table)?);
    } else {
        out!("{}", table.markdown());
        outln!(
            "\n{} ({:.1} s, {} jobs)",
            table.summary(),
            elapsed.as_secs_f64(),
            options.jobs
        );
    }
    if interrupt.raised() {
        anyhow::bail!("interrupted");
    }
    Ok(if table.as_expected() == table.rows.len() {
        EXIT_PASSED
    } else {
        EXIT_FAILED
    })
}

/// The machine's cores (1 when they cannot be told).
fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn run_suite(args: &SuiteArgs, interrupt: &Interrupt) -> anyhow::Result<u8> {
    let target = TargetSpec::parse(&args.target)?;
    let sim_control = args
        .sim_control
        .as_deref()
        .map(TargetSpec::parse)
        .transpose()?;
    let entries = suite::run_suite(
        &args.dir,
        &target,
        sim_control.as_ref(),
        &args.traces,
        interrupt,
        args.jobs.unwrap_or_else(cores),
    )?;
    if let Some(path) = &args.junit {
        suite::write_junit(&entries, path)?;
    }
    let (mut passed, mut failed, mut broken) = (0, 0, 0);
    for e in &entries {
        if let Ok(r) = &e.result {
            export_beside(&r.trace, &args.export)?;
        }
        match &e.result {
            Ok(r) if r.passed() => {
                passed += 1;
                outln!(
                    "PASS  {}  ({:.2} s)",
                    e.path.display(),
                    e.elapsed.as_secs_f64()
                );
            }
            Ok(r) => {
                failed += 1;
                outln!("FAIL  {}", e.path.display());
                for o in r.outcomes.iter().filter(|o| !o.passed) {
                    outln!("      {} ({}): {}", o.label, o.location, o.detail);
                }
            }
            Err(err) => {
                broken += 1;
                outln!("ERROR {}: {err}", e.path.display());
            }
        }
    }
    outln!("{passed} passed, {failed} failed, {broken} could not run");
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

fn serve(args: &ServeArgs, interrupt: &Interrupt) -> anyhow::Result<u8> {
    let (params, scenario_seed) = match &args.scenario {
        Some(path) => {
            let s = Scenario::load(path, kneexo_firmware::DEFAULT_CONFIG)?;
            (plant_params(&plant_setup(&s.sim, s.seed)), Some(s.seed))
        }
        None => (Params::default(), None),
    };
    let device = match args.tcp {
        Some(addr) => Listen::Tcp(addr),
        None => Listen::Pty,
    };
    let control = match (args.control_tcp, args.tcp) {
        (Some(addr), _) => Listen::Tcp(addr),
        (None, Some(addr)) if addr.port() != 0 => {
            let mut next = addr;
            next.set_port(addr.port().checked_add(1).context("no port after --tcp")?);
            Listen::Tcp(next)
        }
        (None, Some(addr)) => Listen::Tcp(addr),
        (None, None) => Listen::Pty,
    };
    let impairments = Impairments {
        baud: (args.baud > 0).then_some(args.baud),
        flip_rate: args.flip_rate,
        drop_rate: args.drop_rate,
        dup_rate: args.dup_rate,
        delay_s: args.delay_ms / 1e3,
    };
    impairments
        .check([
            "--baud",
            "--flip-rate",
            "--drop-rate",
            "--dup-rate",
            "--delay-ms",
        ])
        .map_err(anyhow::Error::msg)?;
    let options = ServeOptions {
        params,
        seed: args.seed.or(scenario_seed).unwrap_or(1),
        device,
        control,
        impairments,
        link_seed: args.link_seed,
        spin: std::time::Duration::from_micros(args.spin_us),
        report_every: (args.report_s > 0.0)
            .then(|| std::time::Duration::from_secs_f64(args.report_s)),
        realtime: args.realtime,
        allow_remote: args.allow_remote,
    };
    match &args.firmware {
        Some(elf) => {
            let exo = emulated_board(Some(elf), options.params.clone(), options.seed)?;
            run_server(Server::with_exo(exo, &options)?, interrupt)
        }
        None => run_server(Server::bind(&options)?, interrupt),
    }
}

fn run_server<E: Exo>(server: Server<E>, interrupt: &Interrupt) -> anyhow::Result<u8> {
    outln!("device link:     {}", server.device_target());
    outln!("control channel: {}", server.control_target());
    outln!(
        "run a scenario:  kneexo run SCENARIO --target {} --sim-control {}",
        server.device_target(),
        server.control_target()
    );
    outln!("Ctrl-C stops.");
    let handle = server.handle();
    let watch = interrupt.clone();
    std::thread::spawn(move || {
        while !watch.raised() {
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        handle.stop();
    });
    let report = server.run()?;
    outln!("{report}");
    Ok(EXIT_PASSED)
}

fn model(args: &ModelArgs) -> anyhow::Result<u8> {
    let report =
        ModelReport::compute(&Params::default()).context("could not compute the model report")?;
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        outln!("{report}");
    }
    Ok(EXIT_PASSED)
}
