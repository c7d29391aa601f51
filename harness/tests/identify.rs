//! `kneexo identify pump` against the plant: the plant's pump is built to reproduce the
//! paper's Eq. 1 when it fills one PAM (plant-sim's pump module), so the identification
//! must give back the paper's figure (BD-04A-20L: p_max 3.32 bar, k 1.8302 s); with both
//! PAMs on the manifold, twice the volume, k about doubles and p_max stays; the larger
//! pump is cut at the firmware's 5.5 bar ceiling and said so.
//!
//! `kneexo identify volume` against the plant gives back the plant's own dead volume within
//! the bound the sensors' quantisation sets, whatever its seated angle; result files carry
//! the values into a scenario's plant as measured, and bad files are pointed at by line
//! and column.

use kneexo_harness::identify::result::{Identified, Provenance, Values, write_pump, write_volume};
use kneexo_harness::identify::volume::{Resolution, VolumeFit, fit_dead_volume};
use kneexo_harness::identify::{PumpFit, PumpOptions, VolumeOptions, run_pump, run_volume};
use kneexo_harness::scenario::Scenario;
use kneexo_harness::session::Interrupt;
use kneexo_harness::targets::sim::scenario_plant;
use kneexo_harness::targets::transport::TargetSpec;
use kneexo_plant_sim::{BD_04A_20L, BD_07A_35L, PumpModel};
use kneexo_plant_sim::{Params, Provenance as Tag};
use kneexo_protocol::Leg;

fn temp_dir() -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("kneexo-identify-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn identify(pump: PumpModel, one_pam: bool, name: &str) -> PumpFit {
    let dir = temp_dir();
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

fn identify_volume(plant: Params, name: &str) -> VolumeFit {
    run_volume(&VolumeOptions {
        target: TargetSpec::Sim,
        sim_control: None,
        trace: temp_dir().join(name),
        charge_bar: 2.5,
        plant,
        yes: false,
        interrupt: Interrupt::new(),
    })
    .unwrap()
    .fit
}

/// A plant whose dead volume (25 cm³) and seated angles (100°, the right 88°) are not the
/// calibrated ones (33.24 cm³, 107°).
fn other_rig() -> Params {
    let mut p = Params::default();
    p.cylinder.dead_volume_m3 = 25e-6;
    p.human.seated_angle_rad = 100f64.to_radians();
    p.human.right_seated_offset_rad = (-12f64).to_radians();
    p
}

#[test]
fn the_shares_give_back_the_plants_own_dead_volume_within_the_quantisation_bound() {
    let f = identify_volume(other_rig(), "volume.jsonl");
    // Measured here: 24.83 cm³ (residual 0.17 cm³, bound ± 1.56 cm³) over four shares.
    assert_eq!(f.shares.len(), 4, "{f:?}");
    let legs: Vec<Leg> = f.shares.iter().map(|s| s.share.leg).collect();
    assert_eq!(legs, [Leg::Left, Leg::Right, Leg::Left, Leg::Right]);
    // The angles are the encoder's: standing, then the subject's two seated angles.
    let deg = |i: usize| f.shares[i].share.knee_rad[f.shares[i].share.leg.index()].to_degrees();
    for (i, want) in [(0, 0.0), (1, 0.0), (2, 100.0), (3, 88.0)] {
        assert!((deg(i) - want).abs() < 0.2, "share {i}: {}° {f:?}", deg(i));
    }
    assert!(
        (f.dead_volume_m3 - 25e-6).abs() <= f.quantisation_m3,
        "{:.3} cm³ ± {:.3} {f:?}",
        f.dead_volume_m3 * 1e6,
        f.quantisation_m3 * 1e6
    );
    for s in &f.shares {
        assert!((s.dead_volume_m3 - 25e-6).abs() <= s.bound_m3, "{s:?}");
    }
    // The bound is half a pressure count (611 Pa) on each reading seen through the share:
    // about a cm³, far below the 8 cm³ the plant is off from the calibrated device.
    assert!(
        f.quantisation_m3 > 0.3e-6 && f.quantisation_m3 < 3e-6,
        "{f:?}"
    );
    assert!(f.residual_m3 < f.quantisation_m3, "{f:?}");
    // The model's own dead volume is only the reference of a linear balance: the paper
    // device's model (33.24 cm³, seated 107°) fits the same shares to the same volume.
    let shares: Vec<_> = f.shares.iter().map(|s| s.share).collect();
    let again = fit_dead_volume(
        &Params::default(),
        &shares,
        Resolution::of(&Params::default()),
    )
    .unwrap();
    assert!(
        (again.dead_volume_m3 - f.dead_volume_m3).abs() < 1e-12,
        "{again:?} {f:?}"
    );
}

#[test]
fn a_volume_result_file_gives_a_scenarios_plant_its_dead_volume_as_measured() {
    let dir = temp_dir().join("scenario-volume");
    std::fs::create_dir_all(&dir).unwrap();
    let f = identify_volume(other_rig(), "volume-file.jsonl");
    let who = Provenance::now("sim".into(), None);
    write_volume(&dir.join("rig-volume.toml"), &f, &who).unwrap();
    let loaded = Identified::load(&dir.join("rig-volume.toml"), "rig-volume.toml").unwrap();
    // The file holds cm³ in decimal: the volume comes back to within an ulp.
    let same = |m3: f64| (m3 - f.dead_volume_m3).abs() <= f64::EPSILON * f.dead_volume_m3;
    let Values::Volume { dead_volume_m3 } = loaded.values else {
        panic!("a volume result, got {:?}", loaded.values);
    };
    assert!(
        same(dead_volume_m3),
        "{dead_volume_m3:e} vs {:e}",
        f.dead_volume_m3
    );
    assert_eq!(loaded.provenance, who);
    std::fs::write(
        dir.join("rig.toml"),
        "[scenario]\nname = \"rig\"\n\n[sim]\nidentified = [\"rig-volume.toml\"]\n",
    )
    .unwrap();
    let s = Scenario::load(&dir.join("rig.toml"), kneexo_firmware::DEFAULT_CONFIG).unwrap();
    assert_eq!(s.sim.identified.len(), 1);
    let plant = scenario_plant(&s.sim, s.seed);
    assert_eq!(plant.cylinder.dead_volume_m3, dead_volume_m3);
    assert!(same(plant.cylinder.dead_volume_m3));
    let row = |name| plant.table().into_iter().find(|r| r.name == name).unwrap();
    assert_eq!(row("cylinder.dead_volume").provenance, Tag::Measured);
    assert_eq!(row("human.seated_angle").provenance, Tag::Fitted);
}

#[test]
fn a_two_pam_pump_result_becomes_the_plants_one_pam_pump() {
    let dir = temp_dir().join("scenario-pump");
    std::fs::create_dir_all(&dir).unwrap();
    let both = identify(BD_04A_20L, false, "pump-file.jsonl");
    let path = dir.join("rig-pump.toml");
    write_pump(&path, &both, 2, &Provenance::now("sim".into(), None)).unwrap();
    let loaded = Identified::load(&path, "rig-pump.toml").unwrap();
    let mut plant = Params::default();
    loaded.apply(&mut plant);
    // The fill of both PAMs has k ≈ 3.65 s; converted by the compliance ratio it is the
    // plant's own one-PAM pump again (BD-04A-20L: 1.8302 s, 3.32 bar; measured here
    // 1.8276 s, 3.317 bar).
    assert!(both.k_s > 3.0, "{both:?}");
    assert!(
        (plant.pump.time_constant_s - 1.8302).abs() < 0.05,
        "{} {both:?}",
        plant.pump.time_constant_s
    );
    assert!((plant.pump.max_pressure_bar_gauge - 3.32).abs() < 0.03);
    let row = |name| plant.table().into_iter().find(|r| r.name == name).unwrap();
    assert_eq!(row("pump.time_constant").provenance, Tag::Measured);
    assert_eq!(row("pump.max_pressure").provenance, Tag::Measured);
    assert_eq!(row("pump.free_flow").provenance, Tag::Paper);
}

#[test]
fn bad_result_files_are_pointed_at_by_file_line_and_column() {
    let dir = temp_dir().join("bad");
    std::fs::create_dir_all(&dir).unwrap();
    let head = "kind = \"volume\"\ntarget = \"sim\"\ndate = \"2026-01-01T00:00:00Z\"\n";
    let cases = [
        (
            format!("{head}dead_volume_cm3 = -3.0\n"),
            "bad.toml:4:19: dead_volume_cm3 = -3 is outside (0, 200) cm³",
        ),
        (
            format!("{head}dead_volume_cm3 = 30.0\nvolume_cm3 = 1.0\n"),
            "bad.toml:5:1: unknown field `volume_cm3`",
        ),
        (
            head.replace("volume", "valve"),
            "bad.toml:1:8: unknown kind `valve`, expected `pump` or `volume`",
        ),
        (
            head.to_string(),
            "bad.toml:1:8: a `volume` result needs `dead_volume_cm3`",
        ),
    ];
    for (text, want) in cases {
        std::fs::write(dir.join("bad.toml"), &text).unwrap();
        let e = Identified::load(&dir.join("bad.toml"), "bad.toml").unwrap_err();
        assert!(e.to_string().starts_with(want), "{e}\n{text}");
    }
    // A scenario naming a file that is not there points at the name in the scenario.
    let text = "[scenario]\nname = \"rig\"\n\n[sim]\nidentified = [\"bad.toml\", \"gone.toml\"]\n";
    std::fs::write(
        dir.join("bad.toml"),
        format!("{head}dead_volume_cm3 = 30.0\n"),
    )
    .unwrap();
    std::fs::write(dir.join("rig.toml"), text).unwrap();
    let e = Scenario::load(&dir.join("rig.toml"), kneexo_firmware::DEFAULT_CONFIG).unwrap_err();
    let shown = dir.join("rig.toml").display().to_string();
    assert!(
        e.to_string().starts_with(&format!(
            "{shown}:5:27: sim.identified `gone.toml`: cannot read"
        )),
        "{e}"
    );
    // And one naming two results of one kind points at the second.
    let text = "[scenario]\nname = \"rig\"\n\n[sim]\nidentified = [\"bad.toml\", \"bad.toml\"]\n";
    std::fs::write(dir.join("rig.toml"), text).unwrap();
    let e = Scenario::load(&dir.join("rig.toml"), kneexo_firmware::DEFAULT_CONFIG).unwrap_err();
    assert!(
        e.to_string().starts_with(&format!(
            "{shown}:5:27: sim.identified `bad.toml`: a second volume result"
        )),
        "{e}"
    );
}
