//! `afsmc config check` and `afsmc run` refuse bad configuration with the key named and
//! exit code 2, before anything starts.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use integration_tests::{bin, scratch};
use std::process::Command;

fn check(name: &str, toml: &str) -> (i32, String) {
    let dir = scratch(&format!("config-{name}"));
    let file = dir.join("bad.toml");
    std::fs::write(&file, toml).unwrap();
    let out = Command::new(bin("afsmc"))
        .args(["config", "check"])
        .arg(&file)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).to_string() + &String::from_utf8_lossy(&out.stdout),
    )
}

#[test]
fn an_unknown_key_is_refused_with_its_path() {
    let (code, text) = check("unknown", "[controller.afsmc]\nr4 = 1.0\n");
    assert_eq!(code, 2, "{text}");
    assert!(
        text.contains("controller.afsmc") && text.contains("r4"),
        "{text}"
    );
}

#[test]
fn a_negative_rate_is_refused_with_key_value_and_range() {
    let (code, text) = check("negative", "[controller.afsmc]\nr1 = -5.0\n");
    assert_eq!(code, 2, "{text}");
    assert!(
        text.contains("controller.afsmc.r1") && text.contains("-5") && text.contains(">= 0"),
        "{text}"
    );
}

#[test]
fn a_zero_width_is_refused_naming_the_term() {
    let toml = r#"
[[fuzzy.state-basis.inputs]]
name = "x1"
terms = [{ name = "ZO", shape = "gaussian", center = 0.0, width = 0.0 }]
[[fuzzy.state-basis.inputs]]
name = "x2"
terms = [{ name = "ZO", shape = "gaussian", center = 0.0, width = 1.0 }]
"#;
    let (code, text) = check("width", toml);
    assert_eq!(code, 2, "{text}");
    assert!(
        text.contains("fuzzy.state-basis.inputs[0].terms[0]") && text.contains("width"),
        "{text}"
    );
}

#[test]
fn an_empty_rule_base_is_refused() {
    let (code, text) = check("empty", "[fuzzy.switching-basis]\nrules = []\n");
    assert_eq!(code, 2, "{text}");
    assert!(text.contains("fuzzy.switching-basis.rules"), "{text}");
}

#[test]
fn a_file_that_is_not_toml_is_refused() {
    let (code, text) = check("nottoml", "k1 = = 3\n");
    assert_eq!(code, 2, "{text}");
    assert!(text.contains("not valid TOML"), "{text}");
}

#[test]
fn a_deadline_longer_than_the_period_is_refused() {
    let (code, text) = check("deadline", "[timing]\ncontrol-deadline-ns = 2000000\n");
    assert_eq!(code, 2, "{text}");
    assert!(
        text.contains("timing.control-deadline-ns") && text.contains("period"),
        "{text}"
    );
}

#[test]
fn a_valid_file_passes_and_the_printed_configuration_checks() {
    let dir = scratch("config-print");
    let out = Command::new(bin("afsmc"))
        .args(["config", "print", "--profile", "paper"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let file = dir.join("paper.toml");
    std::fs::write(&file, &out.stdout).unwrap();
    let (code, text) = check("valid", &String::from_utf8_lossy(&out.stdout));
    assert_eq!(code, 0, "{text}");
    assert!(text.contains("profile paper"), "{text}");
}

#[test]
fn run_refuses_bad_flags_before_starting() {
    let dir = scratch("config-run");
    let out = Command::new(bin("afsmc"))
        .args(["run", "--mode", "inprocess", "--duration", "soon", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--duration"));
    assert!(!dir.join("report.json").exists(), "nothing may run");
    let out = Command::new(bin("afsmc"))
        .args(["run", "--profile", "nope"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown profile"));
}

fn afsmc(args: &[&str]) -> (i32, String) {
    let out = Command::new(bin("afsmc"))
        .args(args)
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr),
    )
}

#[test]
fn durations_are_read_as_people_write_them_and_a_negative_one_is_said_plainly() {
    let dir = scratch("config-durations");
    let (code, text) = afsmc(&["run", "--mode", "inprocess", "--duration", "-5"]);
    assert_eq!(code, 2, "{text}");
    assert!(
        text.contains("--duration")
            && text.contains("positive")
            && !text.contains("unexpected argument"),
        "{text}"
    );
    // 500 ms: too short for ITSE(10 s), and the summary and report.md say why.
    let out = dir.join("short");
    let out_s = out.display().to_string();
    let (code, text) = afsmc(&[
        "run",
        "--mode",
        "inprocess",
        "--duration",
        "500ms",
        "--out",
        &out_s,
    ]);
    assert_eq!(code, 0, "{text}");
    assert!(text.contains("501 of 501 ticks of 1 ms"), "{text}");
    assert!(text.contains("— (run < 10 s)"), "{text}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("— (the run is shorter than 10 s)"), "{md}");
    let out = dir.join("ninety");
    let out_s = out.display().to_string();
    let (code, text) = afsmc(&[
        "run",
        "--mode",
        "inprocess",
        "--duration",
        "1m30s",
        "--out",
        &out_s,
    ]);
    assert_eq!(code, 0, "{text}");
    assert!(text.contains("90001 of 90001 ticks of 1 ms"), "{text}");
}

#[test]
fn a_file_naming_three_of_the_plant_models_four_keys_runs() {
    let (code, text) = check(
        "partial-model",
        "[plant.model]\ncart-mass-kg = 2.0\npole-mass-kg = 0.2\nhalf-length-m = 0.6\n",
    );
    assert_eq!(code, 0, "{text}");
}

#[test]
fn a_safe_value_beyond_u_max_is_refused_by_config_check() {
    let (code, text) = check("safeu", "[controller]\nsafe-u = 1e9\n");
    assert_eq!(code, 2, "{text}");
    assert!(
        text.contains("controller.safe-u") && text.contains("u-max") && text.contains("estop"),
        "{text}"
    );
}

/// A configuration that does not end (a device) or a sparse file of 1 GB is refused at
/// the bound, naming it, exit 2 (before: `--config /dev/zero` read 23.7 GB and was killed
/// by the kernel, exit 137, no message). The time taken is printed, not asserted.
#[test]
fn an_endless_or_huge_configuration_is_refused_at_its_bound_naming_it() {
    let dir = scratch("config-huge");
    let sparse = dir.join("sparse.toml");
    let file = std::fs::File::create(&sparse).unwrap();
    file.set_len(1 << 30).unwrap();
    drop(file);
    let out_dir = dir.join("out").display().to_string();
    for (what, path) in [
        ("/dev/zero", std::path::PathBuf::from("/dev/zero")),
        ("a sparse 1 GB file", sparse.clone()),
    ] {
        for args in [
            vec!["config".to_string(), "check".into()],
            vec![
                "run".to_string(),
                "--mode".into(),
                "inprocess".into(),
                "--out".into(),
                out_dir.clone(),
                "--config".into(),
            ],
        ] {
            let start = std::time::Instant::now();
            let out = Command::new(bin("afsmc"))
                .args(&args)
                .arg(&path)
                .output()
                .unwrap();
            let took = start.elapsed();
            let text = String::from_utf8_lossy(&out.stderr).to_string();
            println!(
                "{} {what}: exit {:?} in {took:?}",
                args[0],
                out.status.code()
            );
            assert_eq!(out.status.code(), Some(2), "{what}: {text}");
            assert!(
                text.contains(&path.display().to_string()) && text.contains("1 MiB"),
                "{what}: {text}"
            );
        }
    }
    assert!(
        !std::path::Path::new(&out_dir).join("report.json").exists(),
        "nothing ran"
    );
    let _ = std::fs::remove_file(&sparse);
}
