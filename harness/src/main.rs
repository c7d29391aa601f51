//! The `kneexo` binary: `main -> run -> ExitCode`. Parses the command line, runs the
//! subcommand through the library, prints its output, or its error once, whole. Exit codes:
//! 0 every expectation held, 1 an expectation failed (or traces differ, or an expected
//! movement was not detected and the session stopped), 2 the harness could not run (bad
//! file, no device, version mismatch, not confirmed) or was interrupted (Ctrl-C, the stop
//! key: the partial report is printed first).

use std::path::Path;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use kneexo_harness::cli::{
    CalibrateArgs, CampaignArgs, Cli, Command, ExportFormat, FlashArgs, IdentifyCommand,
    IdentifyPumpArgs, IdentifyVolumeArgs, ModelArgs, RunArgs, ServeArgs, SimSubcommand, SuiteArgs,
    TraceCommand,
};
use kneexo_harness::live::{AboveStatus, Live, LiveOptions};
use kneexo_harness::operator::{Operator, Terminal};
use kneexo_harness::runner::{RunError, RunOptions, run_scenario_operated};
use kneexo_harness::scenario::Scenario;
use kneexo_harness::serve::{Listen, ServeOptions, Server};
use kneexo_harness::session::Interrupt;
use kneexo_harness::targets::emulated_board;
use kneexo_harness::targets::line::Impairments;
use kneexo_harness::targets::sim::Exo;
use kneexo_harness::targets::sim::scenario_plant;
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
            let defaults = Tolerances::default();
            let d = trace_tools::diff(
                &ta,
                &tb,
                Tolerances {
                    pressure_bar: pressure_bar.unwrap_or(defaults.pressure_bar),
                    angle_deg: angle_deg.unwrap_or(defaults.angle_deg),
                    force_n: force_n.unwrap_or(defaults.force_n),
                    time_s: time_ms.map_or(defaults.time_s, |ms| ms / 1e3),
                },
            );
            for line in &d.setup {
                outln!("set-up: {line}");
            }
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
        Command::Calibrate(args) => calibrate(&args, interrupt.clone()),
        Command::Identify(IdentifyCommand::Pump(args)) => identify_pump(&args, interrupt.clone()),
        Command::Identify(IdentifyCommand::Volume(args)) => {
            identify_volume(&args, interrupt.clone())
        }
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

/// `kneexo-traces/NAME.sim.jsonl` (or `.avr.`) on a simulated target, `NAME.UNIXTIME.jsonl`
/// otherwise.
fn bench_trace(name: &str, target: &TargetSpec) -> std::path::PathBuf {
    let stem = match target {
        TargetSpec::Sim => "sim".to_string(),
        TargetSpec::Avr { .. } => "avr".to_string(),
        _ => std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0)
            .to_string(),
    };
    std::path::PathBuf::from(format!("kneexo-traces/{name}.{stem}.jsonl"))
}

fn identify_pump(args: &IdentifyPumpArgs, interrupt: Interrupt) -> anyhow::Result<u8> {
    use kneexo_harness::identify::{PumpOptions, run_pump};
    let (target, sim_control) = args.rig.parse()?;
    let pump = [kneexo_plant_sim::BD_04A_20L, kneexo_plant_sim::BD_07A_35L]
        .into_iter()
        .find(|p| p.name == args.pump)
        .ok_or_else(|| {
            anyhow::anyhow!(
                "--pump `{}`: expected `BD-04A-20L` or `BD-07A-35L`",
                args.pump
            )
        })?;
    let trace = args
        .trace
        .clone()
        .unwrap_or_else(|| bench_trace("identify-pump", &target));
    let measured = run_pump(&PumpOptions {
        target,
        sim_control,
        trace: trace.clone(),
        fill_s: args.fill_s,
        pump,
        one_pam: !args.both_pams,
        interrupt,
    })?;
    let fit = measured.fit;
    if let Some(out) = &args.out {
        kneexo_harness::identify::result::write_pump(
            out,
            &fit,
            if args.both_pams { 2 } else { 1 },
            &measured.provenance,
        )?;
    }
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&fit)?);
        return Ok(EXIT_PASSED);
    }
    outln!(
        "p(t) = p_max (1 - e^(-t/k)): p_max = {:.3} bar, k = {:.4} s, R² = {:.4} ({} samples over {:.2} s, last {:.3} bar gauge)",
        fit.p_max_bar,
        fit.k_s,
        fit.r2,
        fit.samples,
        fit.duration_s,
        fit.last_bar
    );
    if fit.stopped_early {
        outln!(
            "the pump stopped before the fill time: the firmware cuts a bench pump at 5.5 bar gauge, so p_max is extrapolated from the curve below it"
        );
    }
    outln!("trace: {}", trace.display());
    Ok(EXIT_PASSED)
}

fn identify_volume(args: &IdentifyVolumeArgs, interrupt: Interrupt) -> anyhow::Result<u8> {
    use kneexo_harness::identify::{VolumeOptions, run_volume};
    let (target, sim_control) = args.rig.parse()?;
    if !(args.charge_bar > 0.2 && args.charge_bar < 5.5) {
        anyhow::bail!(
            "--charge-bar {}: expected above 0.2 and below the firmware's 5.5 bar gauge ceiling",
            args.charge_bar
        );
    }
    let mut plant = Params::default();
    if let Some(cm3) = args.sim_dead_volume_cm3 {
        if !(cm3 > 0.0 && cm3 < 200.0) {
            anyhow::bail!("--sim-dead-volume-cm3 {cm3}: expected in (0, 200)");
        }
        plant.cylinder.dead_volume_m3 = cm3 * 1e-6;
    }
    let trace = args
        .trace
        .clone()
        .unwrap_or_else(|| bench_trace("identify-volume", &target));
    let measured = run_volume(&VolumeOptions {
        target,
        sim_control,
        trace: trace.clone(),
        charge_bar: args.charge_bar,
        plant,
        yes: args.yes,
        interrupt,
    })?;
    let fit = &measured.fit;
    if let Some(out) = &args.out {
        kneexo_harness::identify::result::write_volume(out, fit, &measured.provenance)?;
    }
    if args.json {
        outln!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "dead_volume_cm3": fit.dead_volume_m3 * 1e6,
                "residual_cm3": fit.residual_m3 * 1e6,
                "quantisation_cm3": fit.quantisation_m3 * 1e6,
                "shares": fit.shares,
            }))?
        );
        return Ok(EXIT_PASSED);
    }
    for s in &fit.shares {
        outln!(
            "{:?} cylinder at {:.1}° ({:.1}°): {:.3} -> {:.3} bar gauge, swept {:.2} cm³, dead volume {:.2} ± {:.2} cm³",
            s.share.leg,
            s.share.knee_rad[s.share.leg.index()].to_degrees(),
            s.share.knee_rad[1 - s.share.leg.index()].to_degrees(),
            (s.share.charged_pa - kneexo_protocol::units::ATMOSPHERE_PA) / 1e5,
            (s.share.shared_pa - kneexo_protocol::units::ATMOSPHERE_PA) / 1e5,
            s.swept_m3 * 1e6,
            s.dead_volume_m3 * 1e6,
            s.bound_m3 * 1e6
        );
    }
    outln!(
        "dead volume {:.2} cm³ (least squares over {} shares; residual {:.3} cm³; quantisation bound ± {:.2} cm³)",
        fit.dead_volume_m3 * 1e6,
        fit.shares.len(),
        fit.residual_m3 * 1e6,
        fit.quantisation_m3 * 1e6
    );
    outln!("trace: {}", trace.display());
    Ok(EXIT_PASSED)
}

fn calibrate(args: &CalibrateArgs, interrupt: Interrupt) -> anyhow::Result<u8> {
    use kneexo_harness::calibrate::{self, CalibrateOptions, describe};
    let (target, sim_control) = args.rig.parse()?;
    let trace = args
        .trace
        .clone()
        .unwrap_or_else(|| bench_trace("calibrate", &target));
    let done = calibrate::run(&CalibrateOptions {
        target,
        sim_control,
        trace: trace.clone(),
        samples: args.samples,
        yes: args.yes,
        sim_offsets: args.sim_offset.clone(),
        interrupt,
    })?;
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&done)?);
        return Ok(EXIT_PASSED);
    }
    let v = &done.vented;
    outln!(
        "vented and unloaded: {:.4} bar gauge, load cells {:.1} / {:.1} N",
        (v.pressure_pa - kneexo_protocol::units::ATMOSPHERE_PA) / 1e5,
        v.force_n[0],
        v.force_n[1]
    );
    let deg = |r: [f64; 2]| format!("{:.2}° / {:.2}°", r[0].to_degrees(), r[1].to_degrees());
    outln!("standing straight: knees {}", deg(done.standing.angle_rad));
    outln!("sitting: knees {}", deg(done.sitting.angle_rad));
    outln!("before: {}", describe(&done.before));
    outln!(
        "after:  {} (written, read back)",
        describe(&kneexo_protocol::StoredCalibration::Valid(done.after))
    );
    outln!("trace: {}", trace.display());
    Ok(EXIT_PASSED)
}

fn run_one(args: &RunArgs, interrupt: &Interrupt) -> anyhow::Result<u8> {
    let target = TargetSpec::parse(&args.target)?;
    let sim_control = args
        .sim_control
        .as_deref()
        .map(TargetSpec::parse)
        .transpose()?;
    // A bench user watches the status line; the simulator is done before it could be read.
    let status_line = !matches!(target, TargetSpec::Sim) || args.live.is_some();
    let live = if status_line {
        let live = Live::start(LiveOptions {
            publish: args.live,
            allow_remote: args.live_allow_remote,
            status_line,
            params: Params::default(),
        })?;
        if let Some(addr) = live.addr() {
            eprintln!("live view: ws://{addr} (in Foxglove: Open connection)");
        }
        Some(live)
    } else {
        None
    };
    let tap = live.as_ref().map(Live::tap);
    // On a live view's terminal the operator's lines go above its status line.
    let mut terminal = Terminal::new(args.yes);
    let mut above;
    let operator: &mut dyn Operator = match &tap {
        Some(tap) => {
            above = AboveStatus::new(&mut terminal, tap.clone());
            &mut above
        }
        None => &mut terminal,
    };
    let run = run_scenario_operated(
        &args.scenario,
        &RunOptions {
            target,
            trace: args.trace.clone(),
            interrupt: interrupt.clone(),
        },
        sim_control.as_ref(),
        tap.as_ref(),
        operator,
    );
    if let Some(live) = live {
        live.finish();
    }
    // Ctrl-C and the stop key: what was measured so far, then the error (exit 2).
    let (result, interrupted) = match run {
        Err(RunError::Interrupted { how, partial }) => {
            let e = RunError::Interrupted {
                how,
                partial: partial.clone(),
            };
            (*partial, Some(e))
        }
        other => (other?, None),
    };
    if args.json {
        outln!(
            "{}",
            serde_json::to_string_pretty(&report::run_json(&result))?
        );
    } else {
        out!("{}", report::ending_report(&result));
        outln!("trace: {}", result.trace.display());
    }
    export_beside(&result.trace, &args.export)?;
    if let Some(fig) = &args.plot {
        trace_plot::plot(&result.trace, fig, trace_plot::Window::default())?;
        eprintln!("figure: {}", fig.display());
    }
    if let Some(e) = interrupted {
        return Err(e.into());
    }
    Ok(if result.passed() {
        EXIT_PASSED
    } else {
        EXIT_FAILED
    })
}

fn minutes_seconds(d: std::time::Duration) -> String {
    let s = d.as_secs_f64();
    if s < 60.0 {
        format!("{s:.1} s")
    } else {
        format!("{}:{:02} min", (s / 60.0) as u64, (s % 60.0) as u64)
    }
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
        suite::write_junit(&entries, elapsed, path)?;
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
    let (mut passed, mut failed, mut broken) = (0, 0, 0);
    let mut trouble: Option<anyhow::Error> = None;
    let mut on_done = |p: suite::Progress<'_>| {
        let e = p.entry;
        let progress = format!(
            "[{}/{}, {} elapsed{}]",
            p.done,
            p.total,
            minutes_seconds(p.elapsed),
            p.eta
                .map(|eta| format!(", about {} left", minutes_seconds(eta)))
                .unwrap_or_default()
        );
        let mut lines = Vec::new();
        match &e.result {
            Ok(r) if r.passed() => {
                passed += 1;
                lines.push(format!(
                    "PASS  {}  ({:.2} s)  {progress}",
                    e.path.display(),
                    e.elapsed.as_secs_f64()
                ));
            }
            Ok(r) => {
                failed += 1;
                lines.push(format!(
                    "FAIL  {}  ({:.2} s)  {progress}",
                    e.path.display(),
                    e.elapsed.as_secs_f64()
                ));
                for o in r.outcomes.iter().filter(|o| !o.passed) {
                    lines.push(format!("      {} ({}): {}", o.label, o.location, o.detail));
                }
            }
            Err(err) => {
                broken += 1;
                lines.push(format!("ERROR {}: {err}  {progress}", e.path.display()));
            }
        }
        for line in lines {
            if let Err(err) = emit(format_args!("{line}\n")) {
                trouble.get_or_insert(err);
            }
        }
        if let Ok(r) = &e.result
            && let Err(err) = export_beside(&r.trace, &args.export)
        {
            trouble.get_or_insert(err);
        }
    };
    let started = std::time::Instant::now();
    let entries = suite::run_suite(
        &args.dir,
        &suite::SuiteOptions {
            target: &target,
            sim_control: sim_control.as_ref(),
            traces: &args.traces,
            jobs: usize::from(args.jobs),
            interrupt,
        },
        &mut on_done,
    )?;
    if let Some(err) = trouble {
        return Err(err);
    }
    let elapsed = started.elapsed();
    if let Some(path) = &args.junit {
        suite::write_junit(&entries, elapsed, path)?;
    }
    outln!(
        "{passed} passed, {failed} failed, {broken} could not run, in {}",
        minutes_seconds(elapsed)
    );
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
            (scenario_plant(&s.sim, s.seed), Some(s.seed))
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
    let live = args
        .live
        .map(|addr| {
            Live::start(LiveOptions {
                publish: Some(addr),
                allow_remote: args.live_allow_remote,
                status_line: false,
                params: options.params.clone(),
            })
        })
        .transpose()?;
    match &args.firmware {
        Some(elf) => {
            let exo = emulated_board(Some(elf), options.params.clone(), options.seed)?;
            run_server(Server::with_exo(exo, &options)?, live, interrupt)
        }
        None => run_server(Server::bind(&options)?, live, interrupt),
    }
}

fn run_server<E: Exo>(
    mut server: Server<E>,
    live: Option<Live>,
    interrupt: &Interrupt,
) -> anyhow::Result<u8> {
    if let Some(live) = &live {
        server.set_live(live.tap());
        if let Some(addr) = live.addr() {
            outln!("live view:       ws://{addr} (in Foxglove: Open connection)");
        }
    }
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
    let report = server.run();
    if let Some(live) = live {
        live.finish();
    }
    outln!("{}", report?);
    Ok(EXIT_PASSED)
}

fn model(args: &ModelArgs) -> anyhow::Result<u8> {
    let mut params = Params::default();
    let mut kinds = Vec::new();
    for path in &args.identified {
        let shown = path.display().to_string();
        let identified = kneexo_harness::identify::result::Identified::load(path, &shown)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let kind = identified.values.kind();
        if kinds.contains(&kind) {
            anyhow::bail!("--identified {shown}: a second {kind} result");
        }
        kinds.push(kind);
        identified.apply(&mut params);
    }
    let report = ModelReport::compute(&params).context("could not compute the model report")?;
    if args.json {
        outln!(
            "{}",
            serde_json::to_string_pretty(&report::model_json(&report))?
        );
    } else {
        outln!("{report}");
    }
    Ok(EXIT_PASSED)
}
