//! A bad scenario file is refused before anything runs, as "could not run" (the `kneexo`
//! binary's exit code 2; `harness/tests/cli.rs` checks the code itself), with a
//! `file:line:col: what was expected` message.

mod common;

use kneexo_harness::runner::RunError;
use kneexo_harness::scenario::LoadError;

#[test]
fn a_bad_scenario_is_a_could_not_run_error_with_file_line_col() {
    let file = common::TempFile::with_text(
        "bad.toml",
        "[scenario]\nname = \"bad\"\n\n[device]\nsetpoint_bar_gauge = 3.2\npressure = 3\n",
    );
    let trace = common::TempFile::new("bad.jsonl");
    let err = match common::run(&file.0, &trace.0) {
        Ok(_) => panic!("a bad file must not run"),
        Err(e) => e,
    };
    assert!(
        matches!(err, RunError::Scenario(LoadError::Invalid(_))),
        "an invalid scenario, got {err:?}"
    );
    let message = err.to_string();
    let expected = format!("{}:6:1: unknown field `pressure`", file.0.display());
    assert!(message.starts_with(&expected), "{message}");
    assert!(
        message.contains("expected"),
        "says what was expected: {message}"
    );
    assert!(!trace.0.exists(), "no trace for a scenario that never ran");
    assert_eq!(kneexo_harness::EXIT_COULD_NOT_RUN, 2);
}

#[test]
fn a_value_out_of_range_points_at_the_value() {
    let file = common::TempFile::with_text(
        "range.toml",
        "[scenario]\nname = \"r\"\n\n[[motion]]\nsit_s = 5.0\n\n[[expect]]\nkind = \"pressure\"\nat = \"standing\"\nbar_gauge = 1.85\ntolerance_bar = -1\n",
    );
    let trace = common::TempFile::new("range.jsonl");
    let message = common::run(&file.0, &trace.0)
        .expect_err("refused")
        .to_string();
    let expected = format!("{}:11:17: tolerance_bar must be 0", file.0.display());
    assert!(message.starts_with(&expected), "{message}");
}
