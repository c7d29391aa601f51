//! `kneexo model --json`'s shape (issue 3), with numbers that are computed.

use kneexo_plant_sim::ModelReport;
use kneexo_plant_sim::params::Params;
use kneexo_plant_sim::pump::BD_04A_20L;

fn keys(v: &serde_json::Value) -> Vec<String> {
    let mut k: Vec<String> = v.as_object().expect("an object").keys().cloned().collect();
    k.sort();
    k
}

#[test]
fn json_has_exactly_the_issue_shape_and_computed_numbers() {
    let report = ModelReport::compute(&Params::default()).unwrap();
    let json = serde_json::to_value(&report).unwrap();
    assert_eq!(keys(&json), ["cycle", "table1"]);
    assert_eq!(keys(&json["table1"]), ["paper_inputs", "simulated"]);
    for side in ["paper_inputs", "simulated"] {
        assert_eq!(keys(&json["table1"][side]), ["BD-04A-20L", "BD-07A-35L"]);
        for pump in ["BD-04A-20L", "BD-07A-35L"] {
            let p = &json["table1"][side][pump];
            assert_eq!(
                keys(p),
                ["endurance_ratio", "max_frequency_per_min", "refill_s"]
            );
            assert_eq!(keys(&p["refill_s"]), ["with_recovery", "without_recovery"]);
            for r in ["with_recovery", "without_recovery"] {
                assert_eq!(keys(&p["refill_s"][r]), ["both_legs", "one_leg"]);
                assert!(p["refill_s"][r]["one_leg"].as_f64().unwrap() > 0.0);
            }
            assert_eq!(
                keys(&p["max_frequency_per_min"]),
                ["with_recovery", "without_recovery"]
            );
            assert!(p["endurance_ratio"].as_f64().unwrap() > 1.0);
        }
    }
    assert_eq!(keys(&json["cycle"]), ["pressure_bar", "torque_nm"]);
    assert_eq!(
        keys(&json["cycle"]["pressure_bar"]),
        ["after_return", "charged", "standing"]
    );
    assert_eq!(
        keys(&json["cycle"]["torque_nm"]),
        ["rise_start", "sit_peak", "standing"]
    );

    // Computed, not copied: Eq. 1 gives 3.604 s where Table I prints 3.61 s.
    let small = &report.table1.paper_inputs.bd_04a_20l;
    let expected = BD_04A_20L.eq1_fill_time_s(2.46, 3.2);
    assert_eq!(small.refill_s.with_recovery.one_leg, expected);
    assert!((small.refill_s.with_recovery.one_leg - 3.61).abs() > 1e-3);
    assert!((small.max_frequency_per_min.with_recovery - 60.0 / (2.0 * expected)).abs() < 1e-12);
    let text = report.to_string();
    assert!(text.contains("Table I") && text.contains("sit peak torque"));
}
