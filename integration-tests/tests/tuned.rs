//! The `tuned` profile (issue 8) over IPC: the real binaries in lockstep, in each of
//! the five scenarios of docs/control-problem.md, keep the pendulum up, every u finite and within u-max, never
//! saturate after 0.5 s, and divide by a ĝ ≥ g-min; and lockstep is the same computation
//! as in-process for this profile too, so every in-process figure of controller/tests/tune.rs
//! holds over IPC.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;
use std::time::Duration;

use afsmc_common::flags;
use integration_tests::{
    assert_nothing_left, assert_tune_left_nothing, bin, columns, instance, report, run_afsmc,
    scratch, telemetry_lines, tune, tune_runs, Guard,
};

const BOUND: Duration = Duration::from_secs(300);
const SCENARIOS: [&str; 5] = ["nominal", "sine", "step", "heavy", "noisy"];

/// One 20 s run of the `tuned` profile; the run folder.
fn run(mode: &str, scenario: &str) -> PathBuf {
    let name = format!("tuned-{mode}-{scenario}");
    let dir = scratch(&name);
    let inst = instance(&name);
    let out = dir.to_str().unwrap().to_string();
    let args = [
        "run",
        "--profile",
        "tuned",
        "--scenario",
        scenario,
        "--mode",
        mode,
        "--duration",
        "20",
        "--instance",
        &inst,
        "--out",
        &out,
    ];
    let (status, text) = run_afsmc(&args, &inst, BOUND);
    assert!(status.success(), "afsmc {args:?} failed: {status}\n{text}");
    assert_nothing_left(&inst);
    dir
}

/// The lockstep runs of the five scenarios, made once for every test of this file.
fn lockstep_runs() -> &'static BTreeMap<&'static str, PathBuf> {
    static RUNS: OnceLock<BTreeMap<&'static str, PathBuf>> = OnceLock::new();
    RUNS.get_or_init(|| SCENARIOS.iter().map(|&s| (s, run("lockstep", s))).collect())
}

fn number(v: &serde_json::Value, what: &str) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("{what} is not a number: {v}"))
}

#[test]
fn tuned_profile_in_lockstep_never_diverges_and_keeps_the_used_g_hat_above_g_min() {
    let mut itse = BTreeMap::new();
    for (&scenario, dir) in lockstep_runs() {
        let r = report(dir);
        assert_eq!(r["profile"], "tuned");
        assert_eq!(r["scenario"], scenario);
        assert_eq!(r["mode"], "lockstep");
        assert_eq!(r["interrupted"], false);
        let afsmc = &r["config"]["controller"]["afsmc"];
        assert_eq!(afsmc["projection"], true, "{scenario}: projection is off");
        assert_eq!(afsmc["saturation"], true, "{scenario}: saturation is off");
        let g_min = number(&afsmc["g-min"], "g-min");
        let u_max = number(&afsmc["u-max"], "u-max");
        let fallen = number(&r["config"]["limits"]["fallen-angle-rad"], "fallen angle");
        // Every tick answered, in order, none lost: the IPC loop ran the whole 20 s.
        let timing = &r["timing"];
        for key in [
            "deadline_misses",
            "lost_samples",
            "duplicate_samples",
            "out_of_order_samples",
            "lost_telemetry_rows",
        ] {
            assert_eq!(timing[key], 0, "{scenario}: {key}");
        }
        let faults = &r["faults"];
        for key in ["safe_state_entries", "rejected_samples"] {
            assert_eq!(faults[key], 0, "{scenario}: {key}");
        }
        assert!(
            faults["events"]
                .as_array()
                .unwrap()
                .iter()
                .all(|e| e["kind"] != "fallen" && e["kind"] != "non-finite-control"),
            "{scenario}: {}",
            faults["events"]
        );

        let lines = telemetry_lines(dir);
        assert_eq!(lines.len(), 20_002, "{scenario}: N + 1 rows and the header");
        let header = &lines[0];
        let mut min_g_hat = f64::INFINITY;
        for line in &lines[1..] {
            let c = columns(header, line);
            let value = |key: &str| -> f64 {
                c[key]
                    .parse()
                    .unwrap_or_else(|_| panic!("{scenario}: {key} = {:?} in {line}", c[key]))
            };
            let (k, t, x1, u) = (value("k"), value("t"), value("x1"), value("u"));
            let g_hat = value("g_hat");
            let row_flags: u32 = c["flags"].parse().unwrap();
            assert!(
                x1.abs() < fallen,
                "{scenario} tick {k}: x1 = {x1} rad, fallen"
            );
            assert!(
                u.is_finite() && u.abs() <= u_max,
                "{scenario} tick {k}: u = {u}"
            );
            assert_eq!(
                row_flags & (flags::FALLEN | flags::NON_FINITE_CONTROL | flags::SAFE_STATE),
                0,
                "{scenario} tick {k}: flags {row_flags:#x}"
            );
            // The law divides by max(ĝ, g-min): a raw ĝ below g-min must show the projection.
            assert!(
                g_hat >= g_min || row_flags & flags::PROJECTION != 0,
                "{scenario} tick {k}: raw ĝ = {g_hat} < g-min = {g_min} without the projection"
            );
            assert!(
                t <= 0.5 || row_flags & flags::SATURATED == 0,
                "{scenario} tick {k}: u saturated at t = {t} s"
            );
            min_g_hat = min_g_hat.min(g_hat);
        }
        let tracking = &r["tracking"];
        // serde_json reads a float to within an ulp or so, not always bit for bit.
        let reported = number(&tracking["min_g_hat"], "min_g_hat");
        assert!(
            (reported - min_g_hat).abs() <= 1e-12 * min_g_hat.abs(),
            "{scenario}: report's min ĝ {reported}, telemetry's {min_g_hat}"
        );
        itse.insert(scenario, number(&tracking["itse_10s"], "itse_10s"));
    }
    let nominal = itse["nominal"];
    for (scenario, v) in &itse {
        assert!(v.is_finite() && *v > 0.0, "{scenario}: ITSE {v}");
        println!(
            "tuned, lockstep, {scenario:<8} ITSE(10 s) {v:.3e} rad²·s² ({:.3} × nominal)",
            v / nominal
        );
    }
}

#[test]
fn tuned_profile_in_lockstep_equals_inprocess_bit_for_bit() {
    for (&scenario, lockstep) in lockstep_runs() {
        let inprocess = run("inprocess", scenario);
        let (a, b) = (telemetry_lines(&inprocess), telemetry_lines(lockstep));
        assert_eq!(a.len(), b.len(), "{scenario}: row counts differ");
        if let Some(i) = (0..a.len()).find(|&i| a[i] != b[i]) {
            panic!(
                "{scenario}: first difference at line {i}:\n in-process {}\n lockstep   {}",
                a[i], b[i]
            );
        }
        assert_eq!(
            report(&inprocess)["tracking"],
            report(lockstep)["tracking"],
            "{scenario}: metrics differ"
        );
    }
}

/// Issue 13: `afsmc tune --mode lockstep` evaluates every candidate over the wire on the
/// configured plant (here plant-sim), each run on its own instance. Lockstep on plant-sim
/// is the in-process computation, so the search finds the in-process profile, byte for
/// byte; the same seed on the same plant gives the same profile again; and no run leaves
/// anything behind.
#[test]
fn afsmc_tune_in_lockstep_on_plant_sim_finds_the_in_process_profile_and_leaves_nothing() {
    let dir = scratch("tune-lockstep-sim");
    // 3 s runs (the total variation is measured from 2 s on), two scenarios, 8 evaluations.
    let base = "profile = \"liu\"\n[run]\nduration-s = 3.0\n";
    let common = [
        "--scenarios",
        "nominal,heavy",
        "--budget",
        "8",
        "--seed",
        "3",
        "--allow-failing",
    ];
    let prefix = instance("tunels");
    let lockstep = |name: &str, prefix: &str| {
        let mut flags = common.to_vec();
        flags.extend_from_slice(&["--mode", "lockstep", "--instance", prefix]);
        tune(&dir, name, base, &flags, BOUND)
    };
    let (first, output) = lockstep("first", &prefix);
    assert!(
        output.contains("every run in lockstep over the wire on plant-sim (plant.kind = \"sim\")"),
        "{output}"
    );
    assert!(output.contains("tune:    1/8 run 0 (explore)"), "{output}");
    let runs = tune_runs(&output, 2);
    assert!(runs >= 2 * 5, "{runs} runs:\n{output}");
    assert_tune_left_nothing(&prefix, runs);

    let again = instance("tunels2");
    let (second, _) = lockstep("second", &again);
    assert_eq!(first, second, "the same seed on the same plant");
    assert_tune_left_nothing(&again, runs);

    let mut flags = common.to_vec();
    flags.extend_from_slice(&["--mode", "inprocess"]);
    let (inprocess, _) = tune(&dir, "inprocess", base, &flags, BOUND);
    assert_eq!(first, inprocess, "lockstep on plant-sim against in process");
}

/// `afsmc tune` with `plant.kind = "external"`: the tuner starts no plant and waits for
/// one on each instance PREFIX-1, PREFIX-2, … in turn, as a rig's side would start it.
/// Here that side is this test, starting `plant-sim` by hand on each instance as the
/// previous one ends. The search finds the in-process profile byte for byte, every plant
/// ran one whole run and ended well, and nothing is left.
#[test]
fn afsmc_tune_on_an_external_plant_waits_for_it_on_each_instance_and_finds_the_in_process_profile()
{
    let dir = scratch("tune-external");
    // A plant started for the next run waits for its controller: long enough for any gap
    // between two runs on a loaded machine.
    let plant_side = "profile = \"liu\"\n[run]\nduration-s = 3.0\nmode = \"lockstep\"\n\
                      [timing]\nstartup-timeout-ms = 120000\n";
    let plant_cfg = dir.join("plant.toml");
    std::fs::write(&plant_cfg, plant_side).unwrap();
    let base = format!("{plant_side}[plant]\nkind = \"external\"\n");
    let common = [
        "--scenarios",
        "nominal",
        "--budget",
        "6",
        "--seed",
        "5",
        "--allow-failing",
    ];
    let prefix = instance("tuneext");
    let stop = AtomicBool::new(false);
    let (profile, output, plants) = std::thread::scope(|scope| {
        // The rig's side: a plant on the next instance whenever the last one has ended.
        let starter = scope.spawn(|| {
            let mut ended = Vec::new();
            for n in 1.. {
                let inst = format!("{prefix}-{n}");
                let mut plant = Command::new(bin("plant-sim"));
                plant
                    .arg("--config")
                    .arg(&plant_cfg)
                    .arg("--instance")
                    .arg(&inst)
                    .stdout(std::fs::File::create(dir.join(format!("plant-{n}.log"))).unwrap())
                    .stderr(std::fs::File::create(dir.join(format!("plant-{n}.err"))).unwrap());
                let mut plant = Guard::spawn(plant, &inst);
                loop {
                    if let Some(status) = plant.try_wait() {
                        ended.push(status);
                        break;
                    }
                    if stop.load(Ordering::Relaxed) {
                        // The tuner has ended. The last run's plant may still be on its way
                        // out (the run ends on its final status, before it exits): a grace
                        // to end by itself. Then this is the plant waiting for a run that
                        // never comes: SIGTERM, which it answers by leaving cleanly (a
                        // SIGKILL while it opens its services could leave one half made).
                        // A plant that had finished its run still exits 0; the spare,
                        // stopped in its handshake, exits 128 + SIGTERM.
                        let grace = std::time::Instant::now();
                        while grace.elapsed() < Duration::from_secs(1) {
                            if let Some(status) = plant.try_wait() {
                                ended.push(status);
                                return ended;
                            }
                            std::thread::sleep(Duration::from_millis(5));
                        }
                        plant.signal(libc::SIGTERM);
                        let last = plant.wait(BOUND);
                        if last.code() != Some(128 + libc::SIGTERM) {
                            ended.push(last);
                        }
                        return ended;
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
            ended
        });
        let mut flags = common.to_vec();
        flags.extend_from_slice(&["--instance", &prefix]);
        let tuned = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            tune(&dir, "external", &base, &flags, BOUND)
        }));
        stop.store(true, Ordering::Relaxed);
        let plants = starter.join().unwrap();
        let (profile, output) = tuned.unwrap_or_else(|e| std::panic::resume_unwind(e));
        (profile, output, plants)
    });
    assert!(
        output.contains("plant.kind = \"external\""),
        "the tuner names the external plant: {output}"
    );
    let runs = tune_runs(&output, 1);
    assert!(runs >= 5, "{runs} runs:\n{output}");
    assert_eq!(
        plants.len(),
        runs,
        "one plant per run: {plants:?}\n{output}"
    );
    assert!(
        plants.iter().all(|s| s.success()),
        "every plant ended well: {plants:?}"
    );
    assert_tune_left_nothing(&prefix, runs);

    let mut flags = common.to_vec();
    flags.extend_from_slice(&["--mode", "inprocess"]);
    let (inprocess, _) = tune(&dir, "inprocess", plant_side, &flags, BOUND);
    // The profile keeps the file's keys, the plant's kind among them; nothing else differs.
    let plant_kind = "[plant]\nkind = \"external\"\n\n";
    assert!(profile.contains(plant_kind), "{profile}");
    assert_eq!(
        profile.replacen(plant_kind, "", 1),
        inprocess,
        "lockstep on an external plant against in process"
    );
}
