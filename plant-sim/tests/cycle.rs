//! The calibrated model's sit-stand cycle against the paper's figures and MODEL.md's
//! tolerances. Every figure is asserted as the model computes it; the gaps to the paper are
//! in the README.

use kneexo_plant_sim::fit;
use kneexo_plant_sim::params::Params;
use kneexo_plant_sim::report::CYCLE_TARGETS;
use kneexo_plant_sim::session::{self, SessionPlan};

#[test]
fn calibrated_cycle_is_within_model_md_tolerances() {
    let figures = fit::figures(&Params::default()).unwrap();
    for (t, v) in CYCLE_TARGETS.iter().zip(figures) {
        // MODEL.md: after the air return "≈2.46–2.5 bar ± 0.05" (the paper prints both).
        let (lo, hi) = if t.name == "after return" {
            (2.46 - t.tolerance, 2.5 + t.tolerance)
        } else {
            (t.paper - t.tolerance, t.paper + t.tolerance)
        };
        assert!(
            (lo..=hi).contains(&v),
            "{}: model {v:.3} {}, paper {} ± {}",
            t.name,
            t.unit,
            t.paper,
            t.tolerance
        );
    }
}

#[test]
fn the_model_misses_the_centre_of_the_quasi_passive_peak_and_the_rise_torque() {
    // Documented gap: isothermal, the sealed cylinder reaches ≈13.5 N·m, not 14.88, and the
    // rise starts at ≈6.3 N·m, not 6.7, while the air return lands at the top of its band
    // (see README). The assertion pins what the model computes.
    let f = fit::figures(&Params::default()).unwrap();
    assert!((13.0..14.0).contains(&f[5]), "sit peak {}", f[5]);
    assert!((6.0..6.6).contains(&f[3]), "rise start {}", f[3]);
    assert!((2.48..2.53).contains(&f[2]), "after return {}", f[2]);
}

#[test]
fn second_repetition_starts_from_the_topped_up_pressure_and_repeats_the_first() {
    let plan = SessionPlan {
        repetitions: 2,
        ..SessionPlan::default()
    };
    let record = session::run(Params::default(), &plan, 0).unwrap();
    assert!(record.completed);
    let (a, b) = (record.repetitions[0], record.repetitions[1]);
    assert!((a.charged_bar_gauge - b.charged_bar_gauge).abs() < 0.01);
    assert!((a.standing_bar_gauge - b.standing_bar_gauge).abs() < 0.01);
    assert!((a.after_return_bar_gauge - b.after_return_bar_gauge).abs() < 0.01);
    assert!((a.sit_peak_nm - b.sit_peak_nm).abs() < 0.1);
}

#[test]
fn assistance_lowers_the_subjects_modelled_knee_moment() {
    let assisted = session::run(Params::default(), &SessionPlan::single(), 0)
        .unwrap()
        .repetitions[0];
    let unassisted = session::run(
        Params::default(),
        &SessionPlan {
            assisted: false,
            ..SessionPlan::single()
        },
        0,
    )
    .unwrap()
    .repetitions[0];
    assert!(assisted.stand_up_subject_nm < unassisted.stand_up_subject_nm);
    assert!(assisted.sit_down_subject_nm < unassisted.sit_down_subject_nm);
    // Transparent is not free: the vented cylinder still breathes through valve 1.
    let drag = unassisted.stand_up_subject_nm - unassisted.stand_up_required_nm;
    assert!(drag.abs() < 0.5, "transparent-mode drag {drag} N·m");
}
