//! Scenario files: what resolves, and how each kind of mistake is reported.

use super::*;
use kneexo_protocol::Config;

/// The firmware's boot configuration, which scenario files override key by key.
const DEFAULTS: Config = kneexo_firmware::DEFAULT_CONFIG;

fn parse(text: &str) -> Result<Scenario, ScenarioError> {
    Scenario::parse(text, "s.toml", DEFAULTS).map_err(|e| {
        assert_eq!(e.0.len(), 1, "one problem expected: {e}");
        e.first().clone()
    })
}

fn err(text: &str) -> String {
    parse(text)
        .expect_err("the file should be refused")
        .to_string()
}

const GOOD: &str = r#"
[scenario]
name = "two reps"
seed = 7

[device]
setpoint_bar_gauge = 3.0
[device.thresholds]
seated_angle_deg = 80

[sim]
pump = "BD-07A-35L"

[[motion]]
sit_s = 5.0

[[motion]]
repeat = 2
steps = [{ stand_up_s = 2.0 }, { stand_s = 3.0 }, { sit_down_s = 2.0 }, { sit_s = 4.0 }]

[[action]]
at_s = 1.5
do = "leak"
chamber = "pam_left"
diameter_um = 200

[[expect]]
kind = "pressure"
at = "standing"
bar_gauge = 1.85
tolerance_bar = 0.05
"#;

#[test]
fn a_good_file_resolves_into_si_units_and_a_timeline() {
    let s = parse(GOOD).unwrap();
    assert_eq!(s.name, "two reps");
    assert_eq!(s.seed, 7);
    assert_eq!(s.config.pressure_setpoint_pa, 401_325);
    assert_eq!(s.config.thresholds.seated_angle_mrad, 1_396);
    assert_eq!(
        s.config.thresholds.standing_angle_mrad, 262,
        "unset keys keep the defaults"
    );
    assert_eq!(s.sim.pump, SimPump::Bd07a35l);
    assert_eq!(s.motion.len(), 9);
    assert_eq!(s.repetitions(), 2);
    assert_eq!(s.motion_end_s(), 5.0 + 2.0 * 11.0);
    assert_eq!(s.motion[5].start_s, 16.0);
    assert_eq!(s.motion[5].motion, Motion::StandUp);
    assert!(s.needs_simulator().is_some());
    match &s.expectations[0].check {
        Check::PressureAt {
            point,
            pa,
            tolerance_pa,
            ..
        } => {
            assert_eq!(*point, Point::Standing);
            assert!((pa - 286_325.0).abs() < 1e-6);
            assert!((tolerance_pa - 5_000.0).abs() < 1e-6);
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(
        s.expectations[0].location.line, 27,
        "the `[[expect]]` header line"
    );
}

#[test]
fn an_unknown_key_is_an_error_at_its_line() {
    let e = err("[scenario]\nname = \"x\"\n\n[device]\nsetpoint_bar = 3.2\n");
    assert!(
        e.starts_with("s.toml:5:1: unknown field `setpoint_bar`"),
        "{e}"
    );
}

#[test]
fn a_wrong_type_names_what_was_expected() {
    let e = err("[scenario]\nname = \"x\"\n[device]\nsetpoint_bar_gauge = \"high\"\n");
    assert!(e.starts_with("s.toml:4:22:"), "{e}");
    assert!(e.contains("expected"), "{e}");
}

#[test]
fn a_value_out_of_range_points_at_the_value() {
    let e = err("[scenario]\nname = \"x\"\n[device]\nsetpoint_bar_gauge = -3\n");
    assert!(
        e.starts_with("s.toml:4:22: device.setpoint_bar_gauge must be 0.1"),
        "{e}"
    );
}

#[test]
fn a_key_that_belongs_to_another_expectation_kind_is_refused() {
    let e = err("[scenario]\nname = \"x\"\n[[expect]]\nkind = \"no_link_errors\"\nnm = 3.0\n");
    assert_eq!(e, "s.toml:5:6: expectation `no_link_errors` takes no `nm`");
}

#[test]
fn a_missing_key_names_the_table() {
    let e = err(
        "[scenario]\nname = \"x\"\n\n[[expect]]\nkind = \"torque\"\nat = \"sit_peak\"\nnm = 14.9\n",
    );
    assert_eq!(e, "s.toml:4:1: missing key `tolerance_nm`");
}

#[test]
fn an_unknown_enum_name_lists_the_choices() {
    let e = err(
        "[scenario]\nname = \"x\"\n[[action]]\nat_s = 1\ndo = \"leak\"\nchamber = \"lung\"\ndiameter_um = 3\n",
    );
    assert!(
        e.starts_with("s.toml:6:11: unknown chamber `lung`, expected `pam_left`"),
        "{e}"
    );
    let e = err("[scenario]\nname = \"x\"\n[[expect]]\nkind = \"presure\"\n");
    assert!(
        e.starts_with("s.toml:4:8: unknown expectation kind `presure`"),
        "{e}"
    );
}

#[test]
fn a_motion_entry_with_two_movements_is_refused() {
    let e = err("[scenario]\nname = \"x\"\n[[motion]]\nsit_s = 1\nstand_s = 2\n");
    assert!(
        e.starts_with("s.toml:3:1: a motion entry takes exactly one of"),
        "{e}"
    );
    let e = err("[scenario]\nname = \"x\"\n[[motion]]\nrepeat = 0\nsteps = [{ sit_s = 1 }]\n");
    assert!(e.starts_with("s.toml:4:10: repeat must be 1"), "{e}");
}

#[test]
fn a_toml_syntax_error_has_a_location() {
    let e = err("[scenario]\nname = \"x\n");
    assert!(e.starts_with("s.toml:2:"), "{e}");
}

#[test]
fn columns_count_characters_not_bytes() {
    let e = err("[scenario]\nname = \"ö\"\n[device]\nmode = \"fast\" # ö\n");
    assert!(
        e.starts_with("s.toml:4:8: unknown device.mode `fast`"),
        "{e}"
    );
}

#[test]
fn a_link_section_resolves_into_the_simulator_channel_settings() {
    let s = parse(
        "[scenario]\nname = \"x\"\nseed = 4\n[link]\nflip_rate = 1e-4\ndelay_ms = 5\n\
         [[action]]\nat_s = 1\ndo = \"cut_link\"\nduration_s = 0.6\n",
    )
    .unwrap();
    let link = s.link.as_ref().expect("a [link] section");
    assert_eq!(
        (
            link.setup.baud,
            link.setup.flip_ppb,
            link.setup.drop_ppb,
            link.setup.delay_us,
            link.setup.seed
        ),
        (115_200, 100_000, 0, 5_000, 4),
        "115 200 baud unless told, the scenario's seed unless told"
    );
    assert_eq!(link.location.line, 4);
    assert_eq!(s.actions[0].action, Action::CutLink { duration_s: 0.6 });
    let (location, what) = s.needs_simulator().expect("a link needs the simulator");
    assert_eq!((location.line, what.as_str()), (4, "[link] impairments"));
    assert!(parse("[scenario]\nname = \"x\"\n").unwrap().link.is_none());
}

#[test]
fn bad_link_settings_point_at_the_value() {
    let e = err("[scenario]\nname = \"x\"\n[link]\nbaud = 100\n");
    assert_eq!(
        e,
        "s.toml:4:8: link.baud must be 0 (unlimited) or 300 … 4000000, got 100"
    );
    let e = err("[scenario]\nname = \"x\"\n[link]\nflip_rate = 0.5\n");
    assert!(
        e.starts_with("s.toml:4:13: link.flip_rate must be 0 … 0.1"),
        "{e}"
    );
    let e = err("[scenario]\nname = \"x\"\n[link]\nloss = 0.1\n");
    assert!(e.starts_with("s.toml:4:1: unknown field `loss`"), "{e}");
    let e = err(
        "[scenario]\nname = \"x\"\n[[expect]]\nkind = \"link_damage\"\nmin_lost = 5\nmax_lost = 2\n",
    );
    assert_eq!(
        e,
        "s.toml:6:12: max_lost (2) must not be below min_lost (5)"
    );
    let e = err("[scenario]\nname = \"x\"\n[[action]]\nat_s = 1\ndo = \"cut_link\"\n");
    assert_eq!(e, "s.toml:3:1: missing key `duration_s`");
    let e = err("[scenario]\nname = \"x\"\n[[expect]]\nkind = \"link_damage\"\n");
    assert!(
        e.starts_with("s.toml:3:1: expectation `link_damage` needs at least one bound"),
        "{e}"
    );
}

#[test]
fn every_problem_is_reported_in_file_order() {
    // Three independent mistakes: the device section's is found first, the action's comes
    // first in the file.
    let text = "[scenario]\nname = \"x\"\n\n[[action]]\nat_s = 1\ndo = \"leak\"\nchamber = \"lung\"\ndiameter_um = 3\n\n[device]\nsetpoint_bar_gauge = -3\n\n[[expect]]\nkind = \"presure\"\n";
    let e = Scenario::parse(text, "s.toml", DEFAULTS).expect_err("three problems");
    let at: Vec<(usize, usize)> =
        e.0.iter()
            .map(|p| (p.location.line, p.location.col))
            .collect();
    assert_eq!(at, [(7, 11), (11, 22), (14, 8)], "{e}");
    let shown = e.to_string();
    assert!(shown.ends_with("(3 problems)"), "{shown}");
    assert_eq!(shown.lines().count(), 4, "{shown}");
    assert_eq!(e.first().location.line, 7);
}

#[test]
fn a_misspelled_phase_points_at_its_name() {
    let e = err(
        "[scenario]\nname = \"x\"\n[[expect]]\nkind = \"phase_sequence\"\nsequence = [\"charging\", \"chargd\"]\n",
    );
    assert!(
        e.starts_with("s.toml:5:25: unknown phase `chargd` in sequence"),
        "{e}"
    );
}

#[test]
fn cues_take_a_driver_and_bounds_with_documented_defaults() {
    let s = parse(GOOD).unwrap();
    assert_eq!(s.cues, CueSettings::default());
    assert_eq!(s.cues.driven_by, None, "the target's default");
    let with = |cues: &str| format!("{GOOD}\n[cues]\n{cues}\n");
    let s = parse(&with("driven_by = \"device\"\nmovement_stop_s = 9.5")).unwrap();
    assert_eq!(s.cues.driven_by, Some(CueDriver::Device));
    assert_eq!(s.cues.movement_stop_s, 9.5);
    assert_eq!(s.cues.movement_warn_s, DEFAULT_MOVEMENT_WARN_S);
    let e = err(&with("driven_by = \"wall\""));
    assert!(
        e.contains("unknown cues.driven_by `wall`, expected `clock` or `device`"),
        "{e}"
    );
    let e = err(&with("charge_warn_s = 40.0\ncharge_stop_s = 20.0"));
    assert!(
        e.contains("cues.charge_warn_s (40 s) must not be above cues.charge_stop_s (20 s)"),
        "{e}"
    );
}
