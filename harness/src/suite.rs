//! `kneexo suite DIR`: every scenario of a folder (and its subfolders) in path order, each
//! one's verdict reported as it finishes with the elapsed time and an estimate of what is
//! left, a summary, and JUnit XML for CI (one test suite per scenario with the scenario's wall
//! time, one test case per expectation with its check's own time; a scenario that could not
//! run is one errored case). Traces are named as `kneexo run` names them (`NAME.sim.jsonl`,
//! `NAME.avr.jsonl`, `NAME.UNIXTIME.jsonl`), NAME being the scenario file's path below DIR
//! so that the folder structure is kept. On simulated targets `--jobs N` runs N scenarios
//! at once (each is independent and deterministic); results are still reported, and written
//! to JUnit, in path order.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use quick_junit::{NonSuccessKind, Report, TestCase, TestCaseStatus, TestSuite};

use crate::runner::{RunError, RunOptions, RunResult, run_scenario_with, trace_suffix};
use crate::session::Interrupt;
use crate::targets::transport::TargetSpec;

/// Errors of the suite itself (not of its scenarios).
#[derive(Debug, thiserror::Error)]
pub enum SuiteError {
    /// The folder could not be listed.
    #[error("{path}: cannot list scenarios: {source}")]
    Dir {
        /// The folder.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The folder has no scenario.
    #[error("{0}: no *.toml scenario in this folder or below")]
    Empty(PathBuf),
    /// The JUnit file could not be written.
    #[error("{path}: cannot write JUnit XML: {message}")]
    Junit {
        /// The file.
        path: PathBuf,
        /// Why.
        message: String,
    },
    /// Several scenarios at once on one device.
    #[error(
        "--jobs {0}: only the simulated targets (sim, avr) run scenarios side by side; a device or a served virtual exo runs one at a time"
    )]
    JobsNeedSimulation(usize),
}

/// One scenario's result in a suite.
pub struct SuiteEntry {
    /// The file.
    pub path: PathBuf,
    /// Its run, or why it could not run.
    pub result: Result<RunResult, RunError>,
    /// Wall time.
    pub elapsed: Duration,
}

/// Where a suite stands when a scenario has finished.
pub struct Progress<'a> {
    /// The scenario just finished.
    pub entry: &'a SuiteEntry,
    /// Scenarios finished, this one included.
    pub done: usize,
    /// Scenarios in the suite.
    pub total: usize,
    /// Wall time since the suite began.
    pub elapsed: Duration,
    /// What is left at the pace so far (`None` when nothing is left).
    pub eta: Option<Duration>,
}

/// How to run a suite.
pub struct SuiteOptions<'a> {
    /// Where.
    pub target: &'a TargetSpec,
    /// The simulator's control channel of a served virtual exo.
    pub sim_control: Option<&'a TargetSpec>,
    /// Folder for the traces.
    pub traces: &'a Path,
    /// Scenarios run at once (1: one after the other).
    pub jobs: usize,
    /// Ctrl-C.
    pub interrupt: &'a Interrupt,
}

/// The scenario files (`*.toml`) of a folder and its subfolders, sorted by path.
pub fn scenarios_in(dir: &Path) -> Result<Vec<PathBuf>, SuiteError> {
    let mut files = Vec::new();
    let mut pending = vec![dir.to_path_buf()];
    while let Some(d) = pending.pop() {
        let read = std::fs::read_dir(&d).map_err(|source| SuiteError::Dir {
            path: d.clone(),
            source,
        })?;
        for entry in read.filter_map(Result::ok) {
            let p = entry.path();
            if p.is_dir() {
                pending.push(p);
            } else if p.extension().is_some_and(|e| e == "toml") {
                files.push(p);
            }
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(SuiteError::Empty(dir.to_path_buf()));
    }
    Ok(files)
}

/// The trace of a scenario file of a suite: its path below `dir`, as `kneexo run` names
/// traces on that target.
pub fn trace_path(dir: &Path, file: &Path, target: &TargetSpec, traces: &Path) -> PathBuf {
    let relative = file.strip_prefix(dir).unwrap_or(file).with_extension("");
    traces.join(format!(
        "{}.{}.jsonl",
        relative.display(),
        trace_suffix(target)
    ))
}

/// Runs every scenario of `dir`; against a served virtual exo, `sim_control` is its control
/// channel, and each scenario begins by power-cycling it into the scenario's plant.
/// `on_done` hears of each scenario as it finishes, in path order.
pub fn run_suite(
    dir: &Path,
    options: &SuiteOptions<'_>,
    on_done: &mut dyn FnMut(Progress<'_>),
) -> Result<Vec<SuiteEntry>, SuiteError> {
    let simulated = matches!(options.target, TargetSpec::Sim | TargetSpec::Avr { .. })
        && options.sim_control.is_none();
    let jobs = options.jobs.max(1);
    if jobs > 1 && !simulated {
        return Err(SuiteError::JobsNeedSimulation(jobs));
    }
    let files = scenarios_in(dir)?;
    let total = files.len();
    let started = Instant::now();
    let run_one = |path: &PathBuf| {
        let t0 = Instant::now();
        let result = run_scenario_with(
            path,
            &RunOptions {
                target: options.target.clone(),
                trace: Some(trace_path(dir, path, options.target, options.traces)),
                interrupt: options.interrupt.clone(),
            },
            options.sim_control,
        );
        SuiteEntry {
            path: path.clone(),
            result,
            elapsed: t0.elapsed(),
        }
    };
    let mut out: Vec<SuiteEntry> = Vec::with_capacity(total);
    let mut report = |entry: SuiteEntry, out: &mut Vec<SuiteEntry>| {
        out.push(entry);
        let done = out.len();
        let elapsed = started.elapsed();
        let eta = (done < total).then(|| elapsed.mul_f64((total - done) as f64 / done as f64));
        on_done(Progress {
            entry: &out[done - 1],
            done,
            total,
            elapsed,
            eta,
        });
    };
    if jobs == 1 {
        for path in &files {
            if options.interrupt.raised() {
                break;
            }
            report(run_one(path), &mut out);
        }
        return Ok(out);
    }
    // Workers take the next file; finished entries wait in their slot until every earlier
    // one is reported, so the output keeps the path order.
    let next = AtomicUsize::new(0);
    let slots: Mutex<Vec<Option<SuiteEntry>>> = Mutex::new((0..total).map(|_| None).collect());
    let (tx, rx) = std::sync::mpsc::channel::<()>();
    std::thread::scope(|scope| {
        for _ in 0..jobs.min(total) {
            let tx = tx.clone();
            let (next, slots, files, run_one) = (&next, &slots, &files, &run_one);
            scope.spawn(move || {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    if i >= files.len() || options.interrupt.raised() {
                        break;
                    }
                    let entry = run_one(&files[i]);
                    if let Ok(mut s) = slots.lock() {
                        s[i] = Some(entry);
                    }
                    if tx.send(()).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        while rx.recv().is_ok() {
            loop {
                let ready = slots
                    .lock()
                    .ok()
                    .and_then(|mut s| s.get_mut(out.len()).and_then(Option::take));
                match ready {
                    Some(entry) => report(entry, &mut out),
                    None => break,
                }
            }
        }
    });
    Ok(out)
}

/// The JUnit XML of a suite run that took `elapsed`.
pub fn junit(entries: &[SuiteEntry], elapsed: Duration) -> Report {
    let mut report = Report::new("kneexo");
    report.set_time(elapsed);
    for e in entries {
        let name = e.path.display().to_string();
        let mut suite = TestSuite::new(name.clone());
        suite.set_time(e.elapsed);
        match &e.result {
            Ok(r) => {
                for (o, took) in r.outcomes.iter().zip(&r.check_durations) {
                    let status = if o.passed {
                        TestCaseStatus::success()
                    } else {
                        let mut s = TestCaseStatus::non_success(NonSuccessKind::Failure);
                        s.set_message(o.detail.clone());
                        s.set_description(format!("{}: {}", o.location, o.detail));
                        s
                    };
                    let mut case = TestCase::new(o.label.clone(), status);
                    case.set_classname(r.scenario.name.clone());
                    case.set_time(*took);
                    suite.add_test_case(case);
                }
            }
            Err(err) => {
                let mut s = TestCaseStatus::non_success(NonSuccessKind::Error);
                s.set_message(err.to_string());
                let mut case = TestCase::new("could not run", s);
                case.set_classname(name);
                case.set_time(e.elapsed);
                suite.add_test_case(case);
            }
        }
        report.add_test_suite(suite);
    }
    report
}

/// Writes the JUnit XML of a suite run that took `elapsed`.
pub fn write_junit(
    entries: &[SuiteEntry],
    elapsed: Duration,
    path: &Path,
) -> Result<(), SuiteError> {
    let xml = junit(entries, elapsed)
        .to_string()
        .map_err(|e| SuiteError::Junit {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    std::fs::write(path, xml).map_err(|e| SuiteError::Junit {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}
