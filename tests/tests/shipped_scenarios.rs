//! Every shipped scenario (`scenarios/**/*.toml`) runs against the simulator, and its
//! discrete outcome (`snapshot::of`: phase transitions per repetition with quantised times,
//! rounded key figures, faults, verdicts) matches its reviewed insta snapshot, one snapshot
//! per file, named after it. A behaviour change shows up as a snapshot diff.

mod common;

use std::panic::{AssertUnwindSafe, catch_unwind};

use kneexo_harness::trace::snapshot;

#[test]
fn every_shipped_scenario_matches_its_snapshot() {
    let files = common::shipped_scenarios();
    assert!(
        files.len() >= 4,
        "expected the shipped scenarios under {}",
        common::scenarios_dir().display()
    );
    // Run them in parallel (each is independent and deterministic), compare in order.
    let workers = std::thread::available_parallelism().map_or(2, |n| n.get());
    let chunk = files.len().div_ceil(workers);
    let runs: Vec<_> = std::thread::scope(|s| {
        let handles: Vec<_> = files
            .chunks(chunk)
            .map(|part| {
                s.spawn(move || {
                    part.iter()
                        .map(|path| {
                            let trace = common::TempFile::new("shipped.jsonl");
                            let result = common::run(path, &trace.0).unwrap_or_else(|e| {
                                panic!("{} could not run: {e}", path.display())
                            });
                            (path.clone(), snapshot::of(&result))
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("a scenario run panicked"))
            .collect()
    });
    let mut mismatched = Vec::new();
    for (path, snap) in &runs {
        let name = common::snapshot_name(path);
        let held = catch_unwind(AssertUnwindSafe(|| {
            insta::with_settings!({
                info => &format!("scenarios/{}", common::relative(path)),
                omit_expression => true,
            }, {
                insta::assert_json_snapshot!(name.as_str(), snap);
            });
        }));
        if held.is_err() {
            mismatched.push(name);
        }
    }
    assert!(
        mismatched.is_empty(),
        "{} of {} scenarios differ from their snapshots: {}",
        mismatched.len(),
        runs.len(),
        mismatched.join(", ")
    );
}
