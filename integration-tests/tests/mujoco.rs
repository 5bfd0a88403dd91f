//! The MuJoCo cart-pole (`integration-tests/hil/mujoco_plant.py`, PyPI `mujoco` 4.1.0) as
//! a `plant.kind = "command"` plant: a physics engine, not the paper's equations, speaking
//! docs/wire.md through plant.py's protocol code. docs/hil.md "A MuJoCo cart-pole".
//!
//! The Python environment is made here, pinned, under `target/mujoco-venv` (once per
//! build tree, from `integration-tests/hil/mujoco-requirements.txt`). When it cannot be
//! made the tests fail and say why; they never skip.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus};
use std::sync::OnceLock;
use std::time::Duration;

use integration_tests::{
    assert_nothing_left, assert_tune_left_nothing, column, instance, pinned_venv, report,
    run_afsmc, scratch, serial, telemetry_lines, tune, tune_runs, workspace_root,
};
use serde_json::Value;

const BOUND: Duration = Duration::from_secs(300);

/// Open loop, 300 ms from π/60 rad with u = 0, ±1 N and a ±2 N square wave
/// (check_mujoco_model.py): MuJoCo's RK4 at T/10 and the paper's equations with RK4 at T
/// differed by at most 5.1e-13 rad (paper's masses), 4.3e-12 (pole 0.5 kg, 0.3 m) and
/// 2.2e-12 (cart 10.5 kg, pole 5 kg, 0.3 m): the integrators' step, nothing else. A wrong
/// sign of u or of the angle, or the pole's inertia about its end (m·l² instead of the
/// rod's m·l²/3 about its centre), moves x1 by more than 1e-3 rad within 300 ms.
const OPEN_LOOP_RAD: f64 = 1e-9;
/// Closed loop in lockstep against plant-sim, 10 s: ITSE differed by 1.1e-11 relative
/// (liu), 5.3e-11 (tuned) and 4.3e-11 (liu on the rig), every tick's x1 by at most
/// 7.0e-14, 2.5e-14 and 6.9e-13 rad. That is the integrator's step: docs/hil.md §5
/// measured 4.0e-11 on ITSE for plant-sim's own RK4 at T/10 instead of T. The bounds leave
/// two orders of magnitude for another MuJoCo build's rounding; a model that is not the
/// paper's cart-pole is far outside them.
const LOCKSTEP_RELATIVE: f64 = 1e-8;
const LOCKSTEP_X1_RAD: f64 = 1e-10;
/// Realtime with misses against lockstep plant-sim: the misses hold u (the fallback) and
/// move the figures by what the machine's load did, not by the plant (docs/hil.md §4
/// measured 0.2-11.4 % on 20 s for either Python plant or plant-sim). As in hil.rs, this
/// only says the loop still tracks.
const REALTIME_RELATIVE: f64 = 0.5;

/// `afsmc tune` on the MuJoCo plant for the `rig` masses, in CI: 80 evaluations of one
/// 10 s lockstep run each, without `--allow-failing` (issue 33: the search returns the
/// best candidate that meets every constraint). In process on plant-sim the same search
/// is accepted with ITSE(10 s) 5.213e-6 and the raw ĝ down to 0.1004 (g-min 0.05).
const TUNE_BUDGET: &str = "80";
/// What the profile found with [`TUNE_BUDGET`] must reach on the rig, through the MuJoCo
/// plant: the target.
const TUNED_RIG_ITSE: f64 = 1e-5;
/// The same search on the MuJoCo plant and on plant-sim (issue 13: within 5 %).
const TUNE_AGREEMENT: f64 = 0.05;

/// The interpreter of `target/mujoco-venv`, with the MuJoCo plant's pinned requirements.
fn python() -> &'static Path {
    static PYTHON: OnceLock<PathBuf> = OnceLock::new();
    PYTHON.get_or_init(|| {
        pinned_venv(
            "mujoco-venv",
            "integration-tests/hil/mujoco-requirements.txt",
        )
    })
}

fn hil(file: &str) -> String {
    workspace_root()
        .join("integration-tests/hil")
        .join(file)
        .display()
        .to_string()
}

/// `afsmc run` with the MuJoCo plant (`mujoco`) or plant-sim; `extra` is TOML after the
/// plant's keys, `args` more flags. Returns the exit status, the output and the run folder.
fn run(name: &str, mujoco: bool, args: &[&str], extra: &str) -> (ExitStatus, String, PathBuf) {
    let dir = scratch(name);
    let mut text = String::new();
    if mujoco {
        // Dotted keys before any table, so `extra` may open tables of its own.
        text += &format!(
            "plant.kind = \"command\"\nplant.command = [{:?}, {:?}]\n",
            python().display().to_string(),
            hil("mujoco_plant.py")
        );
    }
    text += extra;
    let cfg = dir.join("test.toml");
    std::fs::write(&cfg, text).unwrap();
    let inst = instance(name);
    let out = dir.join("out");
    let (cfg_text, out_text) = (cfg.display().to_string(), out.display().to_string());
    let mut all = vec![
        "run",
        "--config",
        &cfg_text,
        "--instance",
        &inst,
        "--out",
        &out_text,
    ];
    all.extend_from_slice(args);
    let (status, output) = run_afsmc(&all, &inst, BOUND);
    assert_nothing_left(&inst);
    (status, output, out)
}

/// Like [`run`], for a run that must complete every tick.
fn completed(name: &str, mujoco: bool, args: &[&str], extra: &str) -> PathBuf {
    let (status, text, out) = run(name, mujoco, args, extra);
    assert!(
        status.success(),
        "afsmc failed: {status}\n{text}\nplant.log:\n{}",
        std::fs::read_to_string(out.join("plant.log")).unwrap_or_default()
    );
    out
}

fn max_abs_difference(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn relative(a: f64, b: f64) -> f64 {
    if a == b {
        0.0
    } else {
        (a - b).abs() / a.abs().max(b.abs())
    }
}

/// The run completed, with one row per tick k = 0..=N in order.
fn assert_every_tick(out: &Path, ticks: u64) -> Vec<String> {
    let r = report(out);
    assert_eq!(r["ended_by"], "completed", "{}", r["ended_detail"]);
    assert_eq!(r["recorded_ticks"].as_u64(), Some(ticks + 1));
    let lines = telemetry_lines(out);
    let k = column(&lines, "k");
    assert_eq!(k.len() as u64, ticks + 1, "one row per tick");
    for (i, k) in k.iter().enumerate() {
        assert_eq!(*k, i as f64, "row {i} is tick {k}");
    }
    lines
}

#[test]
fn the_mujoco_cart_pole_moves_as_the_papers_equations_open_loop() {
    for masses in [
        ["1.0", "0.1", "0.5"],
        ["1.0", "0.5", "0.3"],
        ["10.5", "5.0", "0.3"],
    ] {
        let out = Command::new(python())
            .arg(hil("check_mujoco_model.py"))
            .args(masses)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        println!("{text}{}", String::from_utf8_lossy(&out.stderr));
        assert!(
            out.status.success(),
            "check_mujoco_model.py {masses:?} failed"
        );
        let worst: f64 = text
            .lines()
            .find_map(|l| l.strip_prefix("max |dx1| = "))
            .unwrap()
            .parse()
            .unwrap();
        assert!(
            worst <= OPEN_LOOP_RAD,
            "{masses:?}: max |Δx1| {worst:e} rad"
        );
    }
}

#[test]
fn the_mujoco_plant_in_lockstep_tracks_like_plant_sim() {
    let _one = serial();
    python();
    for (profile, scenario) in [("liu", "nominal"), ("tuned", "nominal"), ("liu", "rig")] {
        let args = [
            "--mode",
            "lockstep",
            "--duration",
            "10",
            "--profile",
            profile,
            "--scenario",
            scenario,
        ];
        let name = format!("mujoco-ls-{profile}-{scenario}");
        let sim = completed(&format!("{name}-sim"), false, &args, "");
        let mj = completed(&name, true, &args, "");
        let (ls, lm) = (
            assert_every_tick(&sim, 10_000),
            assert_every_tick(&mj, 10_000),
        );
        let (rs, rm) = (report(&sim), report(&mj));
        assert_eq!(rm["config"]["plant"]["kind"], "command");
        assert_eq!(rm["timing"]["deadline_misses"], 0, "{}", rm["timing"]);
        let itse = |r: &Value| r["tracking"]["itse_10s"].as_f64().unwrap();
        let (a, b) = (itse(&rs), itse(&rm));
        let dx1 = max_abs_difference(&column(&ls, "x1"), &column(&lm, "x1"));
        println!(
            "{profile}, {scenario}, lockstep 10 s: ITSE(10 s) plant-sim {a:e}, MuJoCo {b:e} \
             (relative {:.2e}); max per-tick |Δx1| {dx1:.2e} rad",
            relative(a, b)
        );
        assert!(relative(a, b) <= LOCKSTEP_RELATIVE, "ITSE {a:e} vs {b:e}");
        assert!(dx1 <= LOCKSTEP_X1_RAD, "max |Δx1| {dx1:e} rad");
    }
}

#[test]
fn the_mujoco_plant_in_realtime_tracks_like_plant_sim_up_to_its_misses() {
    let _one = serial();
    python();
    let sim = completed(
        "mujoco-rt-sim",
        false,
        &["--mode", "lockstep", "--duration", "10"],
        "",
    );
    let mj = completed(
        "mujoco-rt",
        true,
        &["--mode", "realtime", "--duration", "10"],
        "",
    );
    assert_every_tick(&mj, 10_000);
    let (rs, rm) = (report(&sim), report(&mj));
    let timing = &rm["timing"];
    let misses = timing["deadline_misses"].as_u64().unwrap();
    println!(
        "realtime, 10 s, MuJoCo plant: {misses} deadline misses ({} skipped ticks)\n  round \
         trip (µs): {}\n  tick lateness (µs): {}",
        timing["overruns"], timing["round_trip_us"], timing["tick_lateness_us"]
    );
    // Every tick is accounted for: answered in time, or missed.
    assert_eq!(
        timing["round_trip_us"]["count"].as_u64().unwrap() + misses,
        10_001,
        "{timing}"
    );
    let itse = |r: &Value| r["tracking"]["itse_10s"].as_f64().unwrap();
    let (a, b) = (itse(&rs), itse(&rm));
    println!(
        "  ITSE(10 s): lockstep plant-sim {a:e}, realtime MuJoCo {b:e} (relative {:.2e})",
        relative(a, b)
    );
    assert!(relative(a, b) <= REALTIME_RELATIVE, "ITSE {a:e} vs {b:e}");
}

#[test]
fn the_mujoco_plant_applies_the_actuator_limit_as_plant_sim() {
    let _one = serial();
    python();
    // liu's first command is 0.99 N and its largest 1.15 N: a 0.8 N actuator clips the
    // start. Held or fallen, both plants must clip the same ticks the same way.
    let args = ["--mode", "lockstep", "--duration", "3"];
    let extra = "plant.actuator-u-max = 0.8\n";
    let (_, _, sim) = run("mujoco-limit-sim", false, &args, extra);
    let (_, _, mj) = run("mujoco-limit", true, &args, extra);
    let (ls, lm) = (telemetry_lines(&sim), telemetry_lines(&mj));
    assert_eq!(ls.len(), lm.len(), "the same number of ticks");
    const ACTUATOR_LIMITED: u32 = 1 << 21;
    let limited = |lines: &[String]| -> Vec<usize> {
        column(lines, "flags")
            .iter()
            .enumerate()
            .filter(|(_, f)| **f as u32 & ACTUATOR_LIMITED != 0)
            .map(|(i, _)| i)
            .collect()
    };
    let (a, b) = (limited(&ls), limited(&lm));
    println!(
        "actuator-u-max = 0.8 N, 3 s: {} of {} ticks limited (plant-sim {}); ended {} / {}",
        b.len(),
        lm.len() - 1,
        a.len(),
        report(&sim)["ended_by"],
        report(&mj)["ended_by"]
    );
    assert!(!a.is_empty());
    assert_eq!(a, b, "the same ticks limited");
    let (us, um) = (column(&ls, "u_applied"), column(&lm, "u_applied"));
    assert!(um.iter().all(|u| u.abs() <= 0.8), "no u beyond the limit");
    assert!(max_abs_difference(&us, &um) <= 1e-6);
}

#[test]
fn the_mujoco_plant_refuses_what_it_does_not_simulate() {
    let _one = serial();
    python();
    let (status, text, out) = run(
        "mujoco-refuses",
        true,
        &[
            "--mode",
            "lockstep",
            "--duration",
            "1",
            "--scenario",
            "sine",
        ],
        "",
    );
    let log = std::fs::read_to_string(out.join("plant.log")).unwrap_or_default();
    assert!(!status.success(), "{text}");
    assert!(
        log.contains("plant.disturbance.kind = 'sine'") && log.contains("simulates no"),
        "{log}"
    );
}

/// The ITSE(10 s) of the `# rig …` row of a profile's header.
fn header_itse(profile: &str, scenario: &str) -> f64 {
    profile
        .lines()
        .find_map(|l| l.strip_prefix(&format!("# {scenario} ")))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no {scenario} row in the header:\n{profile}"))
}

/// Issue 13, "tune on the plant you have": `afsmc tune` on the MuJoCo plant (a `command`
/// plant: every candidate a lockstep run over the wire, on its own instance) for the
/// `rig` masses, accepted (exit 0, no `--allow-failing`). The profile it writes loads
/// back and, run on the MuJoCo plant, holds the rig: no fall, ITSE(10 s) ≤ 1e-5, no
/// saturation after 0.5 s, no power above 50 Hz to speak of, the raw ĝ at or above g-min
/// and no projection tick. The same search on plant-sim finds the same ITSE within 5 %, and no run
/// leaves anything behind.
#[test]
fn afsmc_tune_on_the_mujoco_plant_tunes_the_rig_and_the_profile_holds() {
    let _one = serial();
    python();
    let dir = scratch("mujoco-tune");
    let run_10s = "[run]\nduration-s = 10.0\n";
    let mujoco = format!(
        "plant.kind = \"command\"\nplant.command = [{:?}, {:?}]\n{run_10s}",
        python().display().to_string(),
        hil("mujoco_plant.py")
    );
    let prefix = instance("mjtune");
    let flags = ["--scenarios", "rig", "--budget", TUNE_BUDGET, "--seed", "1"];
    let mut on_mujoco = flags.to_vec();
    on_mujoco.extend_from_slice(&["--instance", &prefix]);
    let started = std::time::Instant::now();
    let (profile, output) = tune(&dir, "mujoco", &mujoco, &on_mujoco, BOUND * 4);
    let took = started.elapsed();
    assert!(
        output.contains("every run in lockstep over the wire on the plant command"),
        "{output}"
    );
    assert_tune_left_nothing(&prefix, tune_runs(&output, 1));
    let itse_mujoco = header_itse(&profile, "rig");
    println!("afsmc tune --budget {TUNE_BUDGET} on the MuJoCo plant, rig: {took:.1?}, ITSE(10 s) {itse_mujoco:e}");

    // The written profile, as a user runs it: on the MuJoCo plant, the rig's masses.
    let inst = instance("mjtuned");
    let out = dir.join("run");
    let (cfg, out_text) = (
        dir.join("mujoco.toml").display().to_string(),
        out.display().to_string(),
    );
    let args = [
        "run",
        "--config",
        &cfg,
        "--scenario",
        "rig",
        "--mode",
        "lockstep",
        "--instance",
        &inst,
        "--out",
        &out_text,
    ];
    let (status, text) = run_afsmc(&args, &inst, BOUND);
    assert_nothing_left(&inst);
    assert!(status.success(), "afsmc {args:?} failed: {status}\n{text}");
    let r = report(&out);
    assert_eq!(r["config"]["plant"]["kind"], "command");
    assert_eq!(r["ended_by"], "completed", "{}", r["ended_by"]);
    let itse = r["tracking"]["itse_10s"].as_f64().unwrap();
    let power = r["tracking"]["u_power_share_above_50hz"].as_f64().unwrap();
    let lines = telemetry_lines(&out);
    let (t, bits) = (column(&lines, "t"), column(&lines, "flags"));
    let saturated_late = t
        .iter()
        .zip(&bits)
        .filter(|(t, f)| **t > 0.5 && (**f as u32) & afsmc_common::flags::SATURATED != 0)
        .count();
    println!(
        "the tuned profile on the MuJoCo plant, rig, lockstep 10 s: ITSE(10 s) {itse:e}, \
         power above 50 Hz {power:e}, saturated after 0.5 s {saturated_late}"
    );
    // The header's figures have 4 significant digits.
    assert!(
        relative(itse, itse_mujoco) <= 1e-3,
        "the run is the tuner's best: {itse:e} vs {itse_mujoco:e}"
    );
    assert!(itse <= TUNED_RIG_ITSE, "ITSE(10 s) {itse:e}");
    assert!(power < 1e-6, "power share above 50 Hz {power:e}");
    assert_eq!(saturated_late, 0);
    let g_min = r["config"]["controller"]["afsmc"]["g-min"]
        .as_f64()
        .unwrap();
    let min_g_hat = r["tracking"]["min_g_hat"].as_f64().unwrap();
    assert!(
        min_g_hat >= g_min,
        "raw ĝ down to {min_g_hat:e}, g-min {g_min}"
    );
    let projected = bits
        .iter()
        .filter(|f| (**f as u32) & afsmc_common::flags::PROJECTION != 0)
        .count();
    assert_eq!(projected, 0, "projection ticks");

    // The same seed on the same plant gives the same profile, one run at a time as well
    // as one per core (the first search ran one per core).
    let again = instance("mjtune2");
    let mut one_at_a_time = flags.to_vec();
    one_at_a_time.extend_from_slice(&["--instance", &again, "--threads", "1"]);
    let (repeated, output) = tune(&dir, "mujoco-again", &mujoco, &one_at_a_time, BOUND * 4);
    assert_tune_left_nothing(&again, tune_runs(&output, 1));
    assert_eq!(
        repeated, profile,
        "the same search on the MuJoCo plant, one run at a time"
    );

    // The same search on plant-sim, the same masses (in process: what lockstep on
    // plant-sim gives bit for bit, tests/tuned.rs).
    let (sim_profile, _) = tune(&dir, "plant-sim", run_10s, &flags, BOUND);
    let itse_sim = header_itse(&sim_profile, "rig");
    println!(
        "the same search on plant-sim: ITSE(10 s) {itse_sim:e} (relative {:.2e})",
        relative(itse_sim, itse_mujoco)
    );
    assert!(
        relative(itse_sim, itse_mujoco) <= TUNE_AGREEMENT,
        "{itse_sim:e} vs {itse_mujoco:e}"
    );
}
