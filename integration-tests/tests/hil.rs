//! Hardware in the loop: the reference Python plant (`integration-tests/hil/plant.py`, PyPI
//! `iceoryx2` 0.10.0) replaces `plant-sim` through `plant.kind = "command"` or
//! `"external"`, and the controller, which is not told, tracks the same and guards itself
//! the same.
//!
//! The Python environment is made here, pinned, under `target/hil-venv` (once per build
//! tree). When it cannot be made the tests fail and say why; they never skip.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use integration_tests::{
    assert_nothing_left, bin, column, instance, pinned_venv, report, run_afsmc, scratch, serial,
    start_afsmc, telemetry_lines, wait_for_child, workspace_root, Guard,
};
use serde_json::Value;

const BOUND: Duration = Duration::from_secs(300);

/// Lockstep: plant.py's pendulum is the model of docs/control-problem.md with its own classical RK4, the same
/// substeps, the same IEEE-754 operations in the same order and the same libm, so the
/// figures are equal to the bit (measured on nominal, sine, step and heavy, 20 s:
/// telemetry.csv identical, every figure's difference 0). The bound sits between the two
/// effects an integrator can explain, both measured with 20 s lockstep runs (docs/hil.md
/// §5): a libm that rounds f and g one ulp another way moves the tracking figures by
/// ≤ 3.6e-14 relative, while another step of the same RK4 (10 substeps instead of 1)
/// moves ITSE by 4.0e-11 and max |e| by 1.6e-10. So a rounding difference passes; any
/// other integrator, model or actuation fails.
const LOCKSTEP_RELATIVE: f64 = 1e-12;
/// The same two effects on the per-tick angle: one ulp on f and g moved x1 by at most
/// 1.4e-17 rad, 10 RK4 substeps by 7.1e-14 rad.
const X1_RAD: f64 = 1e-15;
/// Realtime with misses: identical to lockstep up to the first miss, and after it the
/// plant still integrates exactly what it applied (checked against `common`'s RK4
/// replayed over its u_applied, to X1_RAD). The tracking figures then differ only by what
/// the misses did (the fallback held u), which depends on the machine's load, not on the
/// plant: measured over 20 s on the 2-vCPU VM under a concurrent build, 365–1406 misses
/// moved ITSE by 0.2–11.4 %, plant-sim and the Python plant alike. This bound only says
/// the loop still tracks; the precision claims are the two checks above.
const REALTIME_RELATIVE: f64 = 0.5;

/// The interpreter of `target/hil-venv`, with `integration-tests/hil/requirements.txt`
/// installed (made once per build tree, `integration_tests::pinned_venv`).
fn python() -> &'static Path {
    static PYTHON: OnceLock<PathBuf> = OnceLock::new();
    PYTHON.get_or_init(|| pinned_venv("hil-venv", "integration-tests/hil/requirements.txt"))
}

/// A configuration file: `extra`, with the Python plant as the plant when `python_plant`.
fn config(dir: &Path, python_plant: bool, extra: &str) -> String {
    let plant = workspace_root().join("integration-tests/hil/plant.py");
    let mut text = String::new();
    if python_plant {
        // Dotted keys before any table, so `extra` may open tables of its own.
        text += &format!(
            "plant.kind = \"command\"\nplant.command = [{:?}, {:?}]\n",
            python().display().to_string(),
            plant.display().to_string()
        );
    }
    text += extra;
    let path = dir.join(if python_plant {
        "python.toml"
    } else {
        "sim.toml"
    });
    std::fs::write(&path, text).unwrap();
    path.display().to_string()
}

/// Runs `afsmc run` to success with the Python plant or plant-sim; returns the run folder.
fn run(name: &str, python_plant: bool, mode: &str, duration: &str, extra: &str) -> PathBuf {
    let dir = scratch(name);
    let cfg = config(&dir, python_plant, extra);
    let inst = instance(name);
    let out = dir.join("out").display().to_string();
    let args = [
        "run",
        "--config",
        &cfg,
        "--mode",
        mode,
        "--duration",
        duration,
        "--instance",
        &inst,
        "--out",
        &out,
    ];
    let (status, text) = run_afsmc(&args, &inst, BOUND);
    assert_run_succeeded(status, &text, Path::new(&out));
    assert_nothing_left(&inst);
    PathBuf::from(out)
}

fn assert_run_succeeded(status: ExitStatus, text: &str, out: &Path) {
    assert!(
        status.success(),
        "afsmc failed: {status}\n{text}\nplant.log:\n{}",
        std::fs::read_to_string(out.join("plant.log")).unwrap_or_default()
    );
}

/// Each tracking figure both reports have: (name, plant-sim's, Python's, |relative difference|).
fn tracking(reference: &Value, python: &Value) -> Vec<(String, f64, f64, f64)> {
    let figures = reference["tracking"].as_object().unwrap();
    figures
        .iter()
        .filter_map(|(key, a)| {
            let (a, b) = (a.as_f64()?, python["tracking"][key].as_f64()?);
            let relative = if a == b {
                0.0
            } else {
                (b - a).abs() / a.abs().max(b.abs())
            };
            Some((key.clone(), a, b, relative))
        })
        .collect()
}

fn print_tracking(title: &str, figures: &[(String, f64, f64, f64)]) {
    println!(
        "{title}\n  {:<26} {:>24} {:>24} {:>10}",
        "figure", "plant-sim", "Python", "|Δ|/|x|"
    );
    for (key, a, b, relative) in figures {
        println!("  {key:<26} {a:>24e} {b:>24e} {relative:>10.2e}");
    }
}

/// The first line where two telemetry files differ (0 is the header).
fn first_difference(a: &[String], b: &[String]) -> Option<usize> {
    (0..a.len().max(b.len())).find(|&i| a.get(i) != b.get(i))
}

/// The largest per-tick |a − b| of a telemetry column of two runs (rows compared by k).
fn max_abs_difference(a: &[String], b: &[String], name: &str) -> f64 {
    column(a, name)
        .iter()
        .zip(column(b, name))
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Integrates `common`'s pendulum (plant-sim's model and RK4, with the run's own
/// configuration) over the u the plant applied at each tick of `out`, and returns the
/// largest per-tick |x1 − x1 replayed|: the plant's integrator alone, whatever the timing.
fn replay_difference(out: &Path) -> f64 {
    let file = afsmc_config::ConfigFile::read(&out.join("config.toml")).unwrap();
    let config = afsmc_config::Config::layered(None, Some(&file)).unwrap();
    let mut plant = afsmc_model::PendulumPlant::new(
        &config.plant.setup(),
        config.timing.period_ns,
        config.run.seed,
    );
    let lines = telemetry_lines(out);
    let (x1, u) = (column(&lines, "x1"), column(&lines, "u_applied"));
    let mut worst = 0.0f64;
    for (k, (x1, u)) in x1.iter().zip(u).enumerate() {
        worst = worst.max((plant.sample().x[0] - x1).abs());
        if k + 1 < lines.len() - 1 {
            plant.advance(u);
        }
    }
    worst
}

#[test]
fn the_python_plant_in_lockstep_tracks_like_plant_sim() {
    let _one = serial();
    let python = python();
    let reference = run("hil-lock-sim", false, "lockstep", "10", "");
    // The built-in profile, as docs/hil.md runs it: from the workspace root.
    let dir = scratch("hil-lock-py");
    let inst = instance("hil-lock-py");
    let out = dir.join("out");
    let mut command = Command::new(bin("afsmc"));
    command
        .current_dir(workspace_root())
        .args(["run", "--profile", "hil-python", "--mode", "lockstep"])
        .args(["--duration", "10", "--instance", &inst, "--out"])
        .arg(&out)
        .env("NO_COLOR", "1")
        .stdout(std::fs::File::create(dir.join("afsmc.out")).unwrap())
        .stderr(std::fs::File::create(dir.join("afsmc.err")).unwrap());
    let started = Instant::now();
    let mut afsmc = Guard::spawn(command, &inst);
    let status = afsmc.wait(BOUND);
    let elapsed = started.elapsed();
    drop(afsmc);
    let text = std::fs::read_to_string(dir.join("afsmc.err")).unwrap_or_default();
    assert_run_succeeded(status, &text, &out);
    assert_nothing_left(&inst);
    assert!(python.is_file());

    let (r, p) = (report(&reference), report(&out));
    assert_eq!(p["profile"], "hil-python");
    assert_eq!(p["config"]["plant"]["kind"], "command");
    assert_eq!(p["ticks"], r["ticks"]);
    assert_eq!(p["timing"]["deadline_misses"], 0, "{}", p["timing"]);
    let figures = tracking(&r, &p);
    print_tracking("lockstep, 10 s, liu, nominal", &figures);
    assert!(figures.len() >= 7, "{figures:?}");
    for (key, a, b, relative) in &figures {
        // The share of u's power above 50 Hz is ~1e-15 here: a share, compared absolutely.
        let ok = if key == "u_power_share_above_50hz" {
            (a - b).abs() <= LOCKSTEP_RELATIVE
        } else {
            *relative <= LOCKSTEP_RELATIVE
        };
        assert!(
            ok,
            "{key}: plant-sim {a:e}, Python {b:e} (relative {relative:e})"
        );
    }
    let (lr, lp) = (telemetry_lines(&reference), telemetry_lines(&out));
    assert_eq!(lr.len(), lp.len(), "every tick has a row");
    let (dx1, replayed) = (max_abs_difference(&lr, &lp, "x1"), replay_difference(&out));
    println!(
        "  max per-tick |Δx1|: {dx1:e} rad against plant-sim, {replayed:e} rad against \
         common's RK4 replayed over the Python plant's u_applied"
    );
    assert!(
        dx1 <= X1_RAD && replayed <= X1_RAD,
        "|Δx1| {dx1:e}, replay {replayed:e}"
    );
    let differing = (0..lr.len()).filter(|&i| lr[i] != lp[i]).count();
    println!(
        "  telemetry.csv rows that differ: {differing} of {} (first: {:?}); Python run took {:.2} s \
         of wall time for {} ticks",
        lr.len() - 1,
        first_difference(&lr, &lp),
        elapsed.as_secs_f64(),
        lp.len() - 1
    );
    println!(
        "  round trip (µs), Python plant, lockstep: {}",
        p["timing"]["round_trip_us"]
    );
}

#[test]
fn the_python_plant_in_realtime_tracks_like_plant_sim_up_to_its_misses() {
    let _one = serial();
    python();
    let reference = run("hil-rt-ref", false, "lockstep", "10", "");
    let out = run("hil-rt-py", true, "realtime", "10", "");
    let (r, p) = (report(&reference), report(&out));
    let timing = &p["timing"];
    let misses = timing["deadline_misses"].as_u64().unwrap();
    println!(
        "realtime, 10 s, Python plant: {misses} deadline misses ({} skipped ticks), {} safe-state \
         entries\n  round trip (µs): {}\n  tick lateness (µs): {}",
        timing["overruns"],
        p["faults"]["safe_state_entries"],
        timing["round_trip_us"],
        timing["tick_lateness_us"]
    );
    // Every tick is accounted for: answered in time, or missed.
    assert_eq!(
        timing["round_trip_us"]["count"].as_u64().unwrap() + misses,
        10_001,
        "{timing}"
    );
    // Equal to the lockstep run of plant-sim up to the first reported miss.
    let (lr, lp) = (telemetry_lines(&reference), telemetry_lines(&out));
    assert_eq!(lr.len(), lp.len(), "every tick has a row, missed or not");
    let first_miss = timing["first_miss_ticks"]
        .as_array()
        .unwrap()
        .first()
        .and_then(Value::as_u64);
    assert_eq!(first_miss.is_some(), misses > 0);
    match (first_difference(&lr, &lp).map(|i| i as u64 - 1), first_miss) {
        (None, _) => {}
        (Some(k), Some(m)) => assert!(k >= m, "tick {k} differs before the first miss {m}"),
        (Some(k), None) => panic!("tick {k} differs but the report names no miss"),
    }
    // Whatever the misses, the Python plant integrated exactly what it applied.
    let replayed = replay_difference(&out);
    println!(
        "  max per-tick |Δx1| against common's RK4 replayed over the Python plant's \
         u_applied: {replayed:e} rad; against lockstep plant-sim: {:e} rad",
        max_abs_difference(&lr, &lp, "x1")
    );
    assert!(replayed <= X1_RAD, "replay {replayed:e}");
    let figures = tracking(&r, &p);
    print_tracking(
        "realtime Python plant against lockstep plant-sim, 10 s, liu, nominal",
        &figures,
    );
    for key in ["itse_10s", "ise_10s", "iae_10s", "max_abs_e_after_2s"] {
        let (_, a, b, relative) = figures.iter().find(|f| f.0 == key).unwrap();
        assert!(
            *relative
                <= if misses == 0 {
                    LOCKSTEP_RELATIVE
                } else {
                    REALTIME_RELATIVE
                },
            "{key}: plant-sim {a:e}, Python {b:e} (relative {relative:e}) with {misses} misses"
        );
    }
}

#[test]
fn the_controller_rejects_bad_states_from_the_python_plant_as_from_plant_sim() {
    let _one = serial();
    python();
    // Dropped states and NaN states; a rejected state gets no answer, so the lockstep
    // timeout is short.
    let faults = "[faults]\ndrop-state-every = 500\nnan-state-every = 700\n\
                  [timing]\nlockstep-timeout-ms = 100\n";
    let sim = run("hil-bad-sim", false, "lockstep", "2", faults);
    let py = run("hil-bad-py", true, "lockstep", "2", faults);
    let (rs, rp) = (report(&sim), report(&py));
    assert_eq!(rp["faults"]["rejected_samples"], 2, "{}", rp["faults"]);
    for (section, key) in [
        ("faults", "rejected_samples"),
        ("faults", "events"),
        ("timing", "deadline_misses"),
        ("timing", "lost_samples"),
        ("timing", "first_miss_ticks"),
    ] {
        assert_eq!(rp[section][key], rs[section][key], "{section}.{key}");
    }
    assert_eq!(telemetry_lines(&sim), telemetry_lines(&py));
}

#[test]
fn a_stalled_python_plant_puts_the_controller_in_its_safe_state() {
    let _one = serial();
    python();
    // 50 ms without a state, ten times the watchdog.
    let stall = "[faults]\nstall-plant-at-tick = 1000\nstall-plant-ms = 50\n";
    let out = run("hil-stall-py", true, "realtime", "3", stall);
    let r = report(&out);
    assert!(
        r["faults"]["safe_state_entries"].as_u64().unwrap() >= 1,
        "{}",
        r["faults"]
    );
    let events = r["faults"]["events"].as_array().unwrap();
    let at = |kind: &str| {
        events
            .iter()
            .filter(|e| e["kind"] == kind)
            .map(|e| e["tick"].as_u64().unwrap())
            .collect::<Vec<_>>()
    };
    assert!(at("injected-fault").contains(&1000), "{events:?}");
    // Dated by the last tick before the loss: the plant stalls before tick 1000's state.
    assert!(at("safe-state").iter().any(|&k| k >= 999), "{events:?}");
    // The ticks the stall overran were skipped, each a miss with the fallback.
    assert!(
        r["timing"]["overruns"].as_u64().unwrap() >= 40,
        "{}",
        r["timing"]
    );
}

#[test]
fn an_external_plant_is_waited_for_and_reported_like_a_child() {
    let _one = serial();
    let python = python();
    let reference = run("hil-ext-ref", false, "lockstep", "2", "");
    let dir = scratch("hil-ext");
    let cfg = config(&dir, false, "[plant]\nkind = \"external\"\n");
    let inst = instance("hil-ext");
    let out = dir.join("out");
    let out_text = out.display().to_string();
    let args = [
        "run",
        "--config",
        &cfg,
        "--mode",
        "lockstep",
        "--duration",
        "2",
    ];
    let (mut afsmc, log) = start_afsmc(
        &[&args[..], &["--instance", &inst, "--out", &out_text]].concat(),
        &inst,
    );
    // The launcher started only the controller; the plant is ours, started by hand.
    let controller = wait_for_child(afsmc.pid(), "afsmc-controller", Duration::from_secs(20));
    let config_toml = out.join("config.toml");
    let mut plant = Command::new(python);
    plant
        .arg(workspace_root().join("integration-tests/hil/plant.py"))
        .arg("--config")
        .arg(&config_toml)
        .arg("--instance")
        .arg(&inst)
        .stderr(std::fs::File::create(dir.join("plant.err")).unwrap());
    let mut plant = Guard::spawn(plant, &inst);
    let plant_status = plant.wait(BOUND);
    let status = afsmc.wait(BOUND);
    drop((plant, afsmc));
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    assert!(
        plant_status.success(),
        "{}",
        std::fs::read_to_string(dir.join("plant.err")).unwrap()
    );
    assert_run_succeeded(status, &text, &out);
    assert!(controller > 0);
    assert!(
        text.contains("plant.kind = \"external\": waiting"),
        "{text}"
    );
    assert_nothing_left(&inst);
    assert_eq!(telemetry_lines(&reference), telemetry_lines(&out));
    let r = report(&out);
    assert_eq!(r["config"]["plant"]["kind"], "external");
    assert!(r["faults"]["child_exits"]
        .as_array()
        .unwrap()
        .iter()
        .all(|e| e["process"] != "plant" || e["signal"].is_null()));
}

#[test]
fn no_external_plant_fails_the_run_naming_the_key() {
    let dir = scratch("hil-ext-none");
    let cfg = config(
        &dir,
        false,
        "[plant]\nkind = \"external\"\nexternal-timeout-ms = 300\n",
    );
    let inst = instance("hil-ext-none");
    let out = dir.join("out").display().to_string();
    let args = [
        "run",
        "--config",
        &cfg,
        "--mode",
        "lockstep",
        "--instance",
        &inst,
        "--out",
        &out,
    ];
    let (status, text) = run_afsmc(&args, &inst, BOUND);
    assert_eq!(status.code(), Some(1), "{text}");
    assert!(
        text.contains("no plant appeared")
            && text.contains("plant.external-timeout-ms")
            && text.contains(&format!("--instance {inst}")),
        "{text}"
    );
    assert_nothing_left(&inst);
}

#[test]
fn a_plant_command_that_cannot_start_fails_the_run_naming_the_key() {
    let dir = scratch("hil-cmd-missing");
    let cfg = dir.join("missing.toml");
    std::fs::write(
        &cfg,
        "[plant]\nkind = \"command\"\ncommand = [\"/nonexistent/rig-bridge\", \"--fast\"]\n",
    )
    .unwrap();
    let inst = instance("hil-cmd-missing");
    let out = dir.join("out").display().to_string();
    let cfg = cfg.display().to_string();
    let args = [
        "run",
        "--config",
        &cfg,
        "--mode",
        "lockstep",
        "--instance",
        &inst,
        "--out",
        &out,
    ];
    let (status, text) = run_afsmc(&args, &inst, BOUND);
    assert_eq!(status.code(), Some(1), "{text}");
    assert!(
        text.contains("cannot start the plant command") && text.contains("plant.command"),
        "{text}"
    );
    assert_nothing_left(&inst);
}

#[test]
fn a_stopped_run_stops_the_python_plant_and_it_leaves_nothing_behind() {
    let _one = serial();
    python();
    let dir = scratch("hil-stop");
    let cfg = config(&dir, true, "");
    let inst = instance("hil-stop");
    let out = dir.join("out");
    let out_text = out.display().to_string();
    let args = [
        "run",
        "--config",
        &cfg,
        "--mode",
        "realtime",
        "--duration",
        "60",
        "--instance",
        &inst,
        "--out",
        &out_text,
    ];
    let (mut afsmc, log) = start_afsmc(&args, &inst);
    wait_for_child(afsmc.pid(), "python3", Duration::from_secs(20));
    // Stop it once the plant is ticking.
    let started = Instant::now();
    while !std::fs::read_to_string(out.join("plant.log"))
        .unwrap_or_default()
        .contains("running")
    {
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "the plant never ran"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(500));
    afsmc.signal(libc::SIGTERM);
    let status = afsmc.wait(BOUND);
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    assert_eq!(status.code(), Some(143), "{text}");
    let r = report(&out);
    assert_eq!(r["interrupted"], true);
    let plant_log = std::fs::read_to_string(out.join("plant.log")).unwrap();
    assert!(plant_log.contains("stopped by a signal"), "{plant_log}");
    assert!(!plant_log.contains("Traceback"), "{plant_log}");
    drop(afsmc);
    assert_nothing_left(&inst);
}

/// The plant alone, on a complete configuration whose start-up timeout is `timeout_ms`.
fn plant_alone(dir: &Path, inst: &str, timeout_ms: u64) -> Guard {
    let mut config = afsmc_config::Config::default();
    config.run.mode = afsmc_config::Mode::Lockstep;
    config.timing.startup_timeout_ms = timeout_ms;
    let path = dir.join("config.toml");
    std::fs::write(&path, config.to_toml()).unwrap();
    let mut plant = Command::new(python());
    plant
        .arg(workspace_root().join("integration-tests/hil/plant.py"))
        .env("AFSMC_CONFIG", &path)
        .env("AFSMC_INSTANCE", inst)
        .stderr(std::fs::File::create(dir.join("plant.err")).unwrap());
    Guard::spawn(plant, inst)
}

#[test]
fn the_python_plant_deletes_its_iceoryx2_objects_when_it_fails_or_is_stopped() {
    let _one = serial();
    let dir = scratch("hil-alone");
    // Nobody connects: it fails after its start-up timeout, naming what is missing.
    let inst = instance("hil-alone-timeout");
    let mut plant = plant_alone(&dir, &inst, 300);
    let status = plant.wait(BOUND);
    let err = std::fs::read_to_string(dir.join("plant.err")).unwrap();
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(
        err.contains("no tick published: after")
            && err.contains("the controller")
            && err.contains("telemetry subscriber"),
        "{err}"
    );
    // Checked before the guard cleans dead nodes: the plant left nothing itself.
    assert_nothing_left(&inst);
    drop(plant);
    // Stopped by SIGTERM while it waits for its peers.
    let inst = instance("hil-alone-term");
    let mut plant = plant_alone(&dir, &inst, 60_000);
    let started = Instant::now();
    while afsmc_common::iox::instance_resources(&inst).is_empty() {
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "the plant never opened its services"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(100));
    plant.signal(libc::SIGTERM);
    let status = plant.wait(BOUND);
    let err = std::fs::read_to_string(dir.join("plant.err")).unwrap();
    assert_eq!(status.code(), Some(143), "{err}");
    assert_nothing_left(&inst);
    drop(plant);
}

#[test]
fn the_python_plant_keeps_an_answer_to_a_later_tick_for_that_tick() {
    // delay-ticks = 1: the answer to k may be read while the plant looks for k − 1
    // (common's plant_port has the same rule and its own unit test).
    let dir = scratch("hil-early");
    let inst = instance("hil-early");
    let mut check = Command::new(python());
    check
        .arg(workspace_root().join("integration-tests/hil/check_scan.py"))
        .arg(&inst)
        .stdout(std::fs::File::create(dir.join("check.out")).unwrap())
        .stderr(std::fs::File::create(dir.join("check.err")).unwrap());
    let mut check = Guard::spawn(check, &inst);
    let status = check.wait(BOUND);
    let err = std::fs::read_to_string(dir.join("check.err")).unwrap();
    assert!(status.success(), "{err}");
    assert_nothing_left(&inst);
    drop(check);
}
