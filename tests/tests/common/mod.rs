//! Helpers shared by the end-to-end tests: where the shipped scenarios are, unique temporary
//! paths (std only), and running a scenario file or text against the simulator.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use kneexo_harness::runner::{RunError, RunOptions, RunResult, run_scenario};
use kneexo_harness::session::Interrupt;
use kneexo_harness::targets::transport::TargetSpec;

/// The repository's `scenarios/` folder.
pub fn scenarios_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios")
}

/// Every `*.toml` under `scenarios/`, subfolders included, sorted (as `kneexo suite` finds
/// them).
pub fn shipped_scenarios() -> Vec<PathBuf> {
    kneexo_harness::suite::scenarios_in(&scenarios_dir()).expect("the shipped scenarios")
}

/// A shipped scenario's path under `scenarios/`, with `/` separators.
pub fn relative(path: &Path) -> String {
    path.strip_prefix(scenarios_dir())
        .expect("a shipped scenario is under scenarios/")
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect::<Vec<_>>()
        .join("/")
}

/// A scenario's name for its snapshot: its path under `scenarios/` without `.toml`, with
/// `/` as `__` (`faults/heartbeat-lost.toml` → `faults__heartbeat-lost`).
pub fn snapshot_name(path: &Path) -> String {
    relative(path).trim_end_matches(".toml").replace('/', "__")
}

/// A fresh path in the system's temporary folder; nothing is created.
pub fn temp_path(name: &str) -> PathBuf {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    std::env::temp_dir().join(format!("kneexo-tests-{}-{n}-{name}", std::process::id()))
}

/// Removes a file when dropped (traces are several MB).
pub struct TempFile(pub PathBuf);

impl TempFile {
    /// A fresh temporary path.
    pub fn new(name: &str) -> TempFile {
        TempFile(temp_path(name))
    }

    /// A temporary file holding `text`.
    pub fn with_text(name: &str, text: &str) -> TempFile {
        let f = TempFile::new(name);
        std::fs::write(&f.0, text).expect("write a temporary file");
        f
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Runs a scenario file on the simulator, tracing into `trace`.
pub fn run(path: &Path, trace: &Path) -> Result<RunResult, RunError> {
    run_scenario(
        path,
        &RunOptions {
            target: TargetSpec::Sim,
            trace: Some(trace.to_path_buf()),
            interrupt: Interrupt::new(),
        },
    )
}

/// Runs scenario text (written to a temporary file) and returns the result; the trace is
/// removed.
pub fn run_text(name: &str, text: &str) -> RunResult {
    let file = TempFile::with_text(&format!("{name}.toml"), text);
    let trace = TempFile::new(&format!("{name}.jsonl"));
    run(&file.0, &trace.0).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// The outcome of the expectation with this label.
pub fn outcome<'a>(result: &'a RunResult, label: &str) -> &'a kneexo_harness::analysis::Outcome {
    result
        .outcomes
        .iter()
        .find(|o| o.label == label)
        .unwrap_or_else(|| panic!("no expectation labelled `{label}`"))
}
