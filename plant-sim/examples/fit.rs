//! Re-runs the calibration fit ([`kneexo_plant_sim::fit`]) and prints the fitted values as
//! the `FITTED` constant of `params.rs`, with the figures before and after, each marked
//! within or outside its tolerance.
//!
//! `cargo run -p kneexo-plant-sim --example fit --release [-- MAX_EVALUATIONS] [--pam-tau S]
//! [--restarts N]`: MAX_EVALUATIONS per Nelder–Mead run (default 600; 0 only evaluates the
//! current calibration); `--pam-tau` fits with that PAM heat time constant instead of the
//! default (plant-sim/README.md, "Where model and paper disagree" 4, runs it at 0.8, 1.5
//! and 3 s); `--restarts` runs Nelder–Mead that many times more, each from the last result.

use kneexo_plant_sim::fit::{self, FitOutcome};
use kneexo_plant_sim::params::{FITTED, Fitted, Params};
use kneexo_plant_sim::report::{CYCLE_TARGETS, FIGURES};

fn print_figures(title: &str, objective: f64, figures: &[f64; FIGURES]) {
    println!("{title}: objective {objective:.4}");
    for (t, v) in CYCLE_TARGETS.iter().zip(figures) {
        let error = v - t.paper;
        let within = if error.abs() <= t.tolerance {
            "within"
        } else {
            "OUTSIDE"
        };
        println!(
            "  {:<22} {:>8.3} {:<4} (paper {} ± {}, {:?}) error {:+.3} {within}",
            t.name, v, t.unit, t.paper, t.tolerance, t.role, error
        );
    }
}

fn print_const(f: &Fitted) {
    println!("pub const FITTED: Fitted = Fitted {{");
    println!("    braid_angle_rad: {:?},", f.braid_angle_rad);
    println!("    dead_volume_m3: {:?},", f.dead_volume_m3);
    println!("    thigh_mount_m: {:?},", f.thigh_mount_m);
    println!("    shank_mount_m: {:?},", f.shank_mount_m);
    println!(
        "    included_angle_at_extension_rad: {:?},",
        f.included_angle_at_extension_rad
    );
    println!("    seated_angle_rad: {:?},", f.seated_angle_rad);
    println!("}};");
    println!(
        "// braid {:.2}°, dead volume {:.3} cm³, a {:.1} mm, b {:.1} mm, ψ0 {:.2}°, seated {:.2}°",
        f.braid_angle_rad.to_degrees(),
        f.dead_volume_m3 * 1e6,
        f.thigh_mount_m * 1e3,
        f.shank_mount_m * 1e3,
        f.included_angle_at_extension_rad.to_degrees(),
        f.seated_angle_rad.to_degrees()
    );
}

fn main() {
    let mut max_evaluations = 600;
    let mut restarts = 0;
    let mut base = Params::default();
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = |name: &str| {
            args.next()
                .unwrap_or_else(|| panic!("{name} needs a value"))
        };
        match arg.as_str() {
            "--pam-tau" => {
                base.gas.pam_heat_time_constant_s =
                    value("--pam-tau").parse().expect("--pam-tau S: seconds")
            }
            "--restarts" => restarts = value("--restarts").parse().expect("--restarts N"),
            n => max_evaluations = n.parse().expect("MAX_EVALUATIONS is a number"),
        }
    }
    println!(
        "PAM heat time constant {} s, cylinder {} s",
        base.gas.pam_heat_time_constant_s, base.gas.cylinder_heat_time_constant_s
    );
    let (objective, figures) = fit::objective(&base, &FITTED);
    print_figures(
        "current calibration",
        objective,
        &figures.unwrap_or([f64::NAN; FIGURES]),
    );
    if max_evaluations == 0 {
        return;
    }
    let mut start = FITTED;
    let mut total = 0;
    let mut outcome = None;
    for _ in 0..=restarts {
        let run = fit::fit(&base, start, max_evaluations);
        total += run.evaluations;
        start = run.fitted;
        outcome = Some(run);
    }
    let FitOutcome {
        fitted,
        objective,
        figures,
        ..
    } = outcome.expect("at least one run");
    print_figures(
        &format!("fitted ({total} evaluations in {} runs)", restarts + 1),
        objective,
        &figures,
    );
    print_const(&fitted);
}
