//! `kneexo model --json`'s shape (issues 3 and 14), with numbers that are computed.

use kneexo_plant_sim::ModelReport;
use kneexo_plant_sim::params::Params;
use kneexo_plant_sim::pump::BD_04A_20L;
use kneexo_plant_sim::report::CYCLE_TARGETS;

fn keys(v: &serde_json::Value) -> Vec<String> {
    let mut k: Vec<String> = v.as_object().expect("an object").keys().cloned().collect();
    k.sort();
    k
}

#[test]
fn json_has_exactly_the_issue_shape_and_computed_numbers() {
    let report = ModelReport::compute(&Params::default()).unwrap();
    let json = serde_json::to_value(&report).unwrap();
    assert_eq!(
        keys(&json),
        [
            "choices",
            "cycle",
            "figures",
            "pump_fill",
            "refused_steps",
            "sensitivity",
            "table1"
        ]
    );
    assert_eq!(json["refused_steps"], 0);
    // k = V p_max / (p_atm Q0) both ways: the volume from the small pump, k of the large.
    let fill = &report.pump_fill;
    let v = 1.8302 * 101_325.0 * (20e-3 / 60.0) / 3.32e5;
    assert!((fill.charged_volume_cm3 - v * 1e6).abs() < 1e-9);
    let k = v * 6.5e5 / (101_325.0 * 35e-3 / 60.0);
    assert!((fill.predicted_k_bd_07a_35l_s - k).abs() < 1e-9);
    // The model's one-PAM system is far from rigid (its PAM grows as it contracts), so no
    // linear pump curve fills it the way Eq. 1 does: the plant keeps Eq. 1's curve.
    let [at_0, at_3_2] = fill.model_system_cm3;
    assert!(at_3_2 > 2.0 * at_0, "{:?}", fill.model_system_cm3);
    assert!(fill.linear_max_deviation_bar > 0.2, "{fill:?}");
    assert!(
        (1.0..20.0).contains(&fill.linear_free_flow_l_per_min),
        "{fill:?}"
    );
    // Every cycle figure beside the paper's, with its role; the error is model − paper.
    let figures = json["figures"].as_array().unwrap();
    assert_eq!(figures.len(), CYCLE_TARGETS.len());
    for (f, t) in figures.iter().zip(CYCLE_TARGETS) {
        assert_eq!(f["name"], t.name);
        let (model, paper) = (f["model"].as_f64().unwrap(), f["paper"].as_f64().unwrap());
        assert_eq!(f["error"].as_f64().unwrap(), model - paper);
        assert_eq!(f["within"], (model - paper).abs() <= t.tolerance);
    }
    let roles: Vec<_> = figures
        .iter()
        .map(|f| f["role"].as_str().unwrap())
        .collect();
    assert!(roles.contains(&"fitted") && roles.contains(&"predicted"));
    // ±10 % of the cylinder's heat time constant moves the sit peak, and the two signs move
    // it in opposite directions.
    let row = json["sensitivity"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["parameter"] == "gas.cylinder_heat_time_constant_s")
        .unwrap();
    let (down, up) = (
        row["minus_10_percent"][6].as_f64().unwrap(),
        row["plus_10_percent"][6].as_f64().unwrap(),
    );
    assert!(down * up < 0.0 && down.abs() > 1e-3, "{down} {up}");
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
        ["after_return", "charged", "standing", "transparent"]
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
