//! Model conformance catches a leak: the same two-repetition paper session, clean and with
//! a 200 µm leak on the left PAM from 20 s on, checked against the replayed plant model with
//! MODEL.md's bands (±0.05 bar, ±0.7 N·m).

mod common;

const CLEAN: &str = r#"
[scenario]
name = "conformance"
seed = 1

[device]
setpoint_bar_gauge = 3.2

[device.thresholds]
seated_angle_deg = 88.0

[[motion]]
sit_s = 15.0

[[motion]]
repeat = 2
steps = [{ stand_up_s = 2.0 }, { stand_s = 3.0 }, { sit_down_s = 2.5 }, { sit_s = 10.0 }]

[[expect]]
kind = "model_conformance"
label = "conformance"
pressure_band_bar = 0.05
torque_band_nm = 0.7
"#;

const LEAK: &str = r#"
[[action]]
at_s = 20.0
do = "leak"
chamber = "pam_left"
diameter_um = 200
"#;

#[test]
fn a_leak_in_the_paper_session_breaks_model_conformance_and_the_clean_session_holds_it() {
    let clean = common::run_text("clean", CLEAN);
    let leaky = common::run_text("leaky", &format!("{CLEAN}{LEAK}"));
    let c = common::outcome(&clean, "conformance");
    let l = common::outcome(&leaky, "conformance");
    assert!(c.passed, "the clean session conforms: {}", c.detail);
    assert!(!l.passed, "the leak must break conformance: {}", l.detail);
}
