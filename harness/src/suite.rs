//! `kneexo suite DIR`: every scenario of a folder in name order, a progress bar, a summary,
//! and JUnit XML for CI (one test suite per scenario, one test case per expectation; a
//! scenario that could not run is one errored case).

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};
use quick_junit::{NonSuccessKind, Report, TestCase, TestCaseStatus, TestSuite};

use crate::runner::{RunError, RunOptions, RunResult, run_scenario_with};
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

/// Runs every scenario of `dir`; against a served virtual exo, `sim_control` is its control
/// channel, and each scenario begins by power-cycling it into the scenario's plant.
///
/// `jobs` scenarios run at once, each on its own thread, when the target is in process
/// (`sim`, `avr`): every run builds its own plant and device, so the runs share nothing and
/// each stays deterministic. A serial or TCP target is one device: its scenarios run one
/// after the other whatever `jobs` says. The entries come back in file order either way.
pub fn run_suite(
    dir: &Path,
    target: &TargetSpec,
    sim_control: Option<&TargetSpec>,
    traces: &Path,
    interrupt: &Interrupt,
    jobs: usize,
) -> Result<Vec<SuiteEntry>, SuiteError> {
    let files = scenarios_in(dir)?;
    let bar = ProgressBar::new(files.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let in_process = matches!(target, TargetSpec::Sim | TargetSpec::Avr { .. });
    let workers = if in_process {
        jobs.clamp(1, files.len())
    } else {
        1
    };
    let next = AtomicUsize::new(0);
    let slots: Vec<Mutex<Option<SuiteEntry>>> = files.iter().map(|_| Mutex::new(None)).collect();
    let work = || {
        loop {
            if interrupt.raised() {
                break;
            }
            let i = next.fetch_add(1, Ordering::Relaxed);
            let Some(path) = files.get(i) else { break };
            bar.set_message(relative(dir, path).display().to_string());
            let entry = run_one(dir, path, target, sim_control, traces, interrupt);
            if let Ok(mut slot) = slots[i].lock() {
                *slot = Some(entry);
            }
            bar.inc(1);
        }
    };
    std::thread::scope(|s| {
        for _ in 1..workers {
            s.spawn(work);
        }
        work();
    });
    bar.finish_and_clear();
    Ok(slots
        .into_iter()
        .filter_map(|slot| slot.into_inner().ok().flatten())
        .collect())
}

/// A scenario's place below the suite's folder, without its extension.
fn relative(dir: &Path, path: &Path) -> PathBuf {
    path.strip_prefix(dir).unwrap_or(path).with_extension("")
}

/// One scenario of a suite, its trace kept at its place below `traces`, so that `a/x.toml`
/// and `b/x.toml` do not write the same file.
fn run_one(
    dir: &Path,
    path: &Path,
    target: &TargetSpec,
    sim_control: Option<&TargetSpec>,
    traces: &Path,
    interrupt: &Interrupt,
) -> SuiteEntry {
    let started = Instant::now();
    let ext = match target {
        TargetSpec::Sim => "sim.jsonl",
        _ => "jsonl",
    };
    let trace = traces.join(format!("{}.{ext}", relative(dir, path).display()));
    let result = run_scenario_with(
        path,
        &RunOptions {
            target: target.clone(),
            trace: Some(trace),
            interrupt: interrupt.clone(),
        },
        sim_control,
    );
    SuiteEntry {
        path: path.to_path_buf(),
        result,
        elapsed: started.elapsed(),
    }
}

/// The JUnit XML of a suite run.
pub fn junit(entries: &[SuiteEntry]) -> Report {
    let mut report = Report::new("kneexo");
    for e in entries {
        let name = e.path.display().to_string();
        let mut suite = TestSuite::new(name.clone());
        match &e.result {
            Ok(r) => {
                let share = e.elapsed / r.outcomes.len().max(1) as u32;
                for o in &r.outcomes {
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
                    case.set_time(share);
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

/// Writes the JUnit XML.
pub fn write_junit(entries: &[SuiteEntry], path: &Path) -> Result<(), SuiteError> {
    let xml = junit(entries).to_string().map_err(|e| SuiteError::Junit {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    std::fs::write(path, xml).map_err(|e| SuiteError::Junit {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}
