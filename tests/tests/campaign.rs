//! The fault campaign's deterministic subset (`kneexo campaign --subset`: every injection
//! on the left leg and the shared parts, at the sit and stand-up phases) runs through the
//! suite runner, and its cases match the reviewed snapshot: per case whether a fault was
//! latched, which, its reaction and time to the safe state in whole ms, and whether the
//! case showed what it should. The whole matrix is `kneexo campaign` (docs/FAULTS.md).

mod common;

use kneexo_harness::campaign::{self, CampaignOptions};
use kneexo_harness::scenario::fault_name;
use kneexo_harness::session::Interrupt;

#[test]
fn the_campaign_subset_matches_its_snapshot_and_every_case_is_as_expected() {
    let scratch = common::temp_path("campaign");
    let options = CampaignOptions {
        cases: campaign::subset(),
        emit: scratch.join("scenarios"),
        traces: scratch.join("traces"),
        jobs: std::thread::available_parallelism().map_or(2, |n| n.get()),
    };
    let result = campaign::run(&options, &Interrupt::new());
    std::fs::remove_dir_all(&scratch).expect("the scratch folder");
    let (table, _, _) = result.expect("the campaign ran");
    assert_eq!(table.rows.len(), options.cases.len());
    let cases: Vec<String> = table
        .rows
        .iter()
        .map(|r| {
            format!(
                "{}: {} {} reaction {} safe {}{}",
                r.case.name,
                if r.detected { "detected" } else { "undetected" },
                r.attributed.map_or("–", fault_name),
                r.reaction_ms.map_or("–".into(), |ms| format!("{ms:.0} ms")),
                r.safe_ms.map_or("–".into(), |ms| format!("{ms:.0} ms")),
                if r.as_expected() {
                    ""
                } else {
                    " NOT AS EXPECTED"
                },
            )
        })
        .collect();
    insta::assert_json_snapshot!("campaign_subset", cases);
    let unexpected: Vec<&String> = cases.iter().filter(|c| c.ends_with("EXPECTED")).collect();
    assert!(unexpected.is_empty(), "{unexpected:#?}");
}
