//! `kneexo identify pump` against the plant: the plant's pump is built to reproduce the
//! paper's Eq. 1 when it fills one PAM (plant-sim's pump module), so the identification
//! must give back the paper's figure (BD-04A-20L: p_max 3.32 bar, k 1.8302 s); with both
//! PAMs on the manifold, twice the volume, k about doubles and p_max stays; the larger
//! pump is cut at the firmware's 5.5 bar ceiling and said so.

use kneexo_harness::identify::{PumpFit, PumpOptions, run_pump};
use kneexo_harness::session::Interrupt;
use kneexo_harness::targets::transport::TargetSpec;
use kneexo_plant_sim::{BD_04A_20L, BD_07A_35L, PumpModel};

fn identify(pump: PumpModel, one_pam: bool, name: &str) -> PumpFit {
    let dir = std::env::temp_dir().join(format!("kneexo-identify-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    run_pump(&PumpOptions {
        target: TargetSpec::Sim,
        sim_control: None,
        trace: dir.join(name),
        fill_s: 10.0,
        pump,
        one_pam,
        interrupt: Interrupt::new(),
    })
    .unwrap()
    .fit
}

#[test]
fn the_plants_one_pam_fill_gives_back_the_papers_pump_figure() {
    let f = identify(BD_04A_20L, true, "one.jsonl");
    // Measured here: 3.318 bar, 1.8255 s, R² 1.0000 over 1001 samples.
    assert!((f.p_max_bar - 3.32).abs() < 0.03, "{f:?}");
    assert!((f.k_s - 1.8302).abs() < 0.05, "{f:?}");
    assert!(f.r2 > 0.999, "{f:?}");
    assert!(f.samples > 900 && !f.stopped_early, "{f:?}");
}

#[test]
fn both_pams_double_the_time_constant_and_keep_p_max() {
    let one = identify(BD_04A_20L, true, "one-b.jsonl");
    let both = identify(BD_04A_20L, false, "both.jsonl");
    let ratio = both.k_s / one.k_s;
    // Less than 2: the manifold and pump line are shared (Table I's one-leg time doubles).
    assert!((1.8..2.05).contains(&ratio), "{ratio}: {one:?} {both:?}");
    assert!(
        (both.p_max_bar - one.p_max_bar).abs() < 0.05,
        "{one:?} {both:?}"
    );
}

#[test]
fn the_larger_pump_is_cut_at_the_ceiling_and_its_p_max_extrapolated() {
    let f = identify(BD_07A_35L, true, "large.jsonl");
    assert!(f.stopped_early, "{f:?}");
    assert!(f.last_bar > 5.4 && f.last_bar < 5.6, "{f:?}");
    assert!(
        (f.p_max_bar - 6.5).abs() < 0.2 && (f.k_s - 2.0713).abs() < 0.15,
        "{f:?}"
    );
}
