//! `afsmc tune` and the `tuned` profile it found: the search is deterministic, the profile
//! reads back as what was evaluated, and the profile meets its targets (issue 8) in every
//! scenario of docs/control-problem.md.

// Test helpers unwrap too: a failure there is the test's failure.
#![allow(clippy::unwrap_used)]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use afsmc_common::flags;
use afsmc_config::{Config, ConfigFile, Scenario};
use afsmc_launcher::tune::{self, Parameter, TuneOptions};
use afsmc_launcher::{run_inprocess, Outcome};

/// The `tuned` profile run in one scenario, in process, for its configured 20 s.
fn run_tuned(scenario: Scenario) -> (Config, Outcome) {
    let mut config = Config::layered(Some("tuned"), None).unwrap();
    config.apply_scenario(scenario);
    config.validate().unwrap();
    let outcome = run_inprocess(&config, &AtomicBool::new(false)).unwrap();
    (config, outcome)
}

/// A search small enough for a debug build: two parameters, two scenarios of 3 s.
fn small_search(seed: u64) -> TuneOptions {
    let mut base = Config::layered(Some("paper"), None).unwrap();
    base.run.duration_s = 3.0;
    TuneOptions {
        base,
        scenarios: vec![Scenario::Nominal, Scenario::Noisy],
        parameters: vec![Parameter::K1, Parameter::R3],
        budget: 6,
        seed,
        step_decades: tune::DEFAULT_STEP_DECADES,
        threads: 0,
        stop: Arc::new(AtomicBool::new(false)),
        evaluator: tune::Evaluator::InProcess,
    }
}

/// The file as `afsmc run --config` loads it: layered on its own `profile`, validated.
fn load_back(text: &str) -> Config {
    let config = Config::layered(
        None,
        Some(&ConfigFile {
            origin: "tuned.toml".into(),
            text: text.to_string(),
        }),
    )
    .unwrap();
    config.validate().unwrap();
    config
}

#[test]
fn any_number_of_threads_gives_the_same_profile() {
    let mut options = small_search(3);
    options.budget = 9;
    let text = |threads: usize| {
        let mut o = options.clone();
        o.threads = threads;
        let result = tune::tune(&o, &mut |_| {}).unwrap();
        (
            format!("{:?}", result.evaluations),
            tune::profile_toml(&result, "afsmc tune --test").unwrap(),
        )
    };
    let one = text(1);
    assert_eq!(one, text(3), "3 threads");
    assert_eq!(one, text(0), "one thread per run");
    assert!(one.1.contains("profile = \"tuned\""), "{}", one.1);
}

#[test]
fn a_stopped_search_returns_the_best_so_far_marked_interrupted() {
    let mut options = small_search(5);
    options.budget = 40;
    let stop = Arc::clone(&options.stop);
    let mut seen = 0;
    let result = tune::tune(&options, &mut |p| {
        seen = p.evaluation;
        if p.evaluation == 4 {
            stop.store(true, Ordering::Relaxed);
        }
    })
    .unwrap();
    assert!(result.interrupted);
    // The evaluations under way when the stop came (a first simplex runs as one batch)
    // finish; no new one starts.
    assert_eq!(result.evaluations.len(), seen);
    assert!((4..=6).contains(&seen), "{seen}");
    let best = result
        .evaluations
        .iter()
        .min_by(|a, b| a.cost.total_cmp(&b.cost))
        .unwrap();
    assert_eq!(result.best.values, best.values);
    let text = tune::profile_toml(&result, "afsmc tune --test").unwrap();
    assert!(
        text.contains(&format!(
            "# INTERRUPTED by a signal after {seen} of 40 evaluations"
        )),
        "{text}"
    );
    let mut expected = result.config.clone();
    expected.profile = "tuned".into();
    assert_eq!(load_back(&text), expected);

    // Stopped before anything ran: nothing to write, and it says so.
    options.stop.store(true, Ordering::Relaxed);
    assert!(matches!(
        tune::tune(&options, &mut |_| {}),
        Err(tune::TuneError::InterruptedBeforeFirst)
    ));
}

/// A base whose plant differs from liu's in three of `[plant.model]`'s four keys: the
/// profile must still load (a file names only the keys it changes, table by table).
#[test]
fn a_profile_of_a_changed_plant_loads_back() {
    let mut options = small_search(2);
    options.base.plant.model.pole_mass_kg = 0.12;
    options.base.plant.model.cart_mass_kg = 1.1;
    options.base.plant.model.half_length_m = 0.45;
    options.budget = 4;
    let result = tune::tune(&options, &mut |_| {}).unwrap();
    let text = tune::profile_toml(&result, "afsmc tune --test").unwrap();
    assert!(text.contains("[plant.model]"), "{text}");
    let mut expected = result.config.clone();
    expected.profile = "tuned".into();
    assert_eq!(load_back(&text), expected);
}

#[test]
fn the_constraints_name_what_a_chattering_result_breaks() {
    let config = Config::layered(Some("tuned"), None).unwrap();
    // The paper's plant: the rig and encoder scenarios are plants `tuned` was not made for.
    let good = tune::evaluate(&config, &Scenario::PAPER_PLANT);
    let good = tune::Evaluation {
        values: vec![],
        cost: good.iter().map(|s| s.cost).sum(),
        scores: good,
    };
    assert_eq!(
        tune::constraint_failures(&config, &good),
        Vec::<String>::new()
    );
    // The figures of issue 17's `--budget 40` profile.
    let mut bad = good.clone();
    let nominal = &mut bad.scores[0];
    assert_eq!(nominal.scenario, Scenario::Nominal);
    nominal.u_total_variation_per_s = 127.0;
    nominal.u_power_share_above_50hz = 0.27;
    nominal.min_g_hat = -1.43;
    nominal.saturated_ticks_after_0_5s = 3;
    let noisy = bad
        .scores
        .iter_mut()
        .find(|s| s.scenario == Scenario::Noisy)
        .unwrap();
    // The power share is not a constraint where the sensor noise makes u rough.
    noisy.u_power_share_above_50hz = 0.5;
    noisy.min_g_hat = 0.01;
    let failures = tune::constraint_failures(&config, &bad);
    assert_eq!(failures.len(), 5, "{failures:#?}");
    assert!(
        failures[0].starts_with("nominal: u chatters: it varies by 127.0/s"),
        "{failures:#?}"
    );
    assert!(
        failures[1].contains("2.700e-1 of its power lies above 50 Hz"),
        "{failures:#?}"
    );
    assert!(
        failures[2].contains("saturated at 3 ticks after 0.5 s"),
        "{failures:#?}"
    );
    assert!(
        failures[3].contains("-1.430e0: at or below 0 it turns the control's sign around"),
        "{failures:#?}"
    );
    assert!(
        failures[4].starts_with("noisy: the raw ĝ went down to 1.000e-2, below g-min = 0.05"),
        "{failures:#?}"
    );
}

#[test]
fn the_same_seed_gives_the_same_search() {
    let a = tune::tune(&small_search(7), &mut |_| {}).unwrap();
    let b = tune::tune(&small_search(7), &mut |_| {}).unwrap();
    // The budget bounds the evaluations (cached points, e.g. clamped to a bound, are free).
    assert!(
        (3..=6).contains(&a.evaluations.len()),
        "{}",
        a.evaluations.len()
    );
    // Debug text compares every figure, NaN included, digit for digit.
    assert_eq!(
        format!("{:?}", a.evaluations),
        format!("{:?}", b.evaluations)
    );
    assert_eq!(a.best.values, b.best.values);
    assert_eq!(a.config, b.config);
    let c = tune::tune(&small_search(8), &mut |_| {}).unwrap();
    assert_ne!(
        a.evaluations[1].values, c.evaluations[1].values,
        "another seed, another simplex"
    );
    assert_eq!(
        format!("{:?}", a.before),
        format!("{:?}", c.before),
        "both start from the base configuration"
    );
    assert!(a.before.robust(), "{:?}", a.before);
}

#[test]
fn the_written_profile_reads_back_as_the_best_candidate() {
    let result = tune::tune(&small_search(1), &mut |_| {}).unwrap();
    let text = tune::profile_toml(&result, "afsmc tune --test").unwrap();
    assert!(text.contains("# Found by: afsmc tune --test"), "{text}");
    assert!(text.contains("profile = \"tuned\""), "{text}");
    for scenario in ["nominal", "noisy"] {
        assert!(text.contains(&format!("# {scenario} ")), "{text}");
    }
    let mut expected = result.config.clone();
    expected.profile = "tuned".into();
    assert_eq!(load_back(&text), expected);
}

#[test]
fn the_tuned_profile_header_names_the_command_that_found_it() {
    let text = afsmc_config::profile_text("tuned").unwrap();
    assert!(text.contains("# Found by: afsmc tune "), "{text}");
}

#[test]
fn the_tuned_profile_meets_the_nominal_targets() {
    let (config, outcome) = run_tuned(Scenario::Nominal);
    assert_eq!(
        config.reference.angular_frequency_rad_s,
        std::f64::consts::PI
    );
    assert!(config.controller.afsmc.projection && config.controller.afsmc.saturation);
    let score = tune::score_run(&config, &outcome);
    assert!(score.diverged.is_none(), "{score:?}");
    assert!(score.itse_10s <= 4.6e-6, "ITSE(10 s) = {}", score.itse_10s);
    assert!(
        score.u_power_share_above_50hz < 1e-6,
        "power share above 50 Hz = {}",
        score.u_power_share_above_50hz
    );
    assert_eq!(score.saturated_ticks_after_0_5s, 0, "{score:?}");
}

#[test]
fn the_tuned_profile_meets_the_noisy_targets() {
    let (config, outcome) = run_tuned(Scenario::Noisy);
    let score = tune::score_run(&config, &outcome);
    assert!(score.diverged.is_none(), "{score:?}");
    assert!(
        score.u_total_variation_per_s < 60.0,
        "TV(u) = {} /s",
        score.u_total_variation_per_s
    );
    assert!(score.itse_10s < 1e-5, "ITSE(10 s) = {}", score.itse_10s);
}

/// Everything a run breaks of issue 8's robustness requirement: it must run its whole
/// duration without diverging (the fall, a non-finite u or metric, a rejected
/// sample), every u finite, and the ĝ the law divides by, max(raw ĝ, g-min), ≥ g-min: a
/// raw ĝ below g-min must carry the PROJECTION flag.
fn robustness_violations(config: &Config, outcome: &Outcome) -> Vec<String> {
    let mut bad = Vec::new();
    let score = tune::score_run(config, outcome);
    if let Some(why) = &score.diverged {
        bad.push(format!("diverged: {why}"));
    }
    let ticks = afsmc_common::time::tick_count(config.run.duration_s, config.timing.period_ns);
    if outcome.rows.len() as u64 != ticks + 1 {
        bad.push(format!(
            "{} rows instead of {}",
            outcome.rows.len(),
            ticks + 1
        ));
    }
    let g_min = config.controller.afsmc.g_min;
    for row in &outcome.rows {
        let Some(c) = row.controller else {
            bad.push(format!("tick {}: no control", row.k));
            continue;
        };
        if !c.u.is_finite() {
            bad.push(format!("tick {}: u = {}", row.k, c.u));
        }
        if c.g_hat < g_min && row.flags & flags::PROJECTION == 0 {
            bad.push(format!(
                "tick {}: raw ĝ = {} < g-min = {g_min} without the projection",
                row.k, c.g_hat
            ));
        }
        if bad.len() > 10 {
            break;
        }
    }
    bad
}

#[test]
fn the_tuned_profile_never_diverges_and_keeps_the_used_g_hat_above_g_min() {
    let nominal = run_tuned(Scenario::Nominal);
    let nominal_itse = tune::score_run(&nominal.0, &nominal.1).itse_10s;
    for scenario in Scenario::PAPER_PLANT {
        let (config, outcome) = run_tuned(scenario);
        let bad = robustness_violations(&config, &outcome);
        assert!(bad.is_empty(), "{}: {}", scenario.name(), bad.join("; "));
        let itse = tune::score_run(&config, &outcome).itse_10s;
        println!(
            "tuned, in process, {:<8} ITSE(10 s) {itse:.3e} ({:.3} × nominal)",
            scenario.name(),
            itse / nominal_itse
        );
    }
}

#[test]
fn the_robustness_check_catches_a_fall_and_an_unprojected_g_hat() {
    // Started at 1 rad with u clipped to ±0.001: gravity wins within the second.
    let mut config = Config::layered(Some("tuned"), None).unwrap();
    config.plant.initial_angle_rad = 1.0;
    config.controller.afsmc.u_max = 1e-3;
    let outcome = run_inprocess(&config, &AtomicBool::new(false)).unwrap();
    let bad = robustness_violations(&config, &outcome);
    assert!(
        bad.iter().any(|b| b.starts_with("diverged: fell")),
        "{bad:?}"
    );
    assert!(
        bad.iter().any(|b| b.contains(" rows instead of 20001")),
        "{bad:?}"
    );

    // The tuned ĝ stays near its initial 0.1; a g-min above it without the projection
    // leaves the law dividing by a ĝ below g-min, which the check must see.
    let mut config = Config::layered(Some("tuned"), None).unwrap();
    config.run.duration_s = 1.0;
    config.controller.afsmc.projection = false;
    config.controller.afsmc.g_min = 0.2;
    let outcome = run_inprocess(&config, &AtomicBool::new(false)).unwrap();
    let bad = robustness_violations(&config, &outcome);
    assert!(
        bad.iter().any(|b| b.contains("without the projection")),
        "{bad:?}"
    );
}

/// The command as a user runs it: Ctrl-C during `afsmc tune` writes the best profile so
/// far, marked interrupted, exits 130, and the file runs with `afsmc run --config`, for a
/// base whose plant differs from liu's in three of `[plant.model]`'s four keys.
#[test]
fn sigint_during_afsmc_tune_writes_the_best_so_far_and_it_runs() {
    use std::io::{BufRead, BufReader};
    use std::process::{Command, Stdio};
    let dir = std::env::temp_dir().join(format!("afsmc-tune-sigint-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let base = dir.join("plant.toml");
    std::fs::write(
        &base,
        "profile = \"paper\"\n[run]\nduration-s = 2.0\n[plant.model]\ngravity-m-s2 = 9.8\npole-mass-kg = 0.12\ncart-mass-kg = 1.1\nhalf-length-m = 0.45\n",
    )
    .unwrap();
    let out = dir.join("tuned.toml");
    let mut child = Command::new(env!("CARGO_BIN_EXE_afsmc"))
        .args([
            "tune",
            "--budget",
            "400",
            "--scenarios",
            "nominal,noisy",
            "--config",
        ])
        .arg(&base)
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stderr = BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    // The first progress line: at least one evaluation is done.
    while stderr.read_line(&mut line).unwrap() > 0 && !line.starts_with("tune:") {
        line.clear();
    }
    assert!(line.starts_with("tune:"), "no progress line");
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stderr, &mut rest).unwrap();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{rest}");
    assert!(rest.contains("interrupted after"), "{rest}");
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(text.contains("# INTERRUPTED by a signal after "), "{text}");
    assert!(text.contains("pole-mass-kg = 0.12"), "{text}");
    let run = Command::new(env!("CARGO_BIN_EXE_afsmc"))
        .args([
            "run",
            "--mode",
            "inprocess",
            "--duration",
            "0.2",
            "--config",
        ])
        .arg(&out)
        .arg("--out")
        .arg(dir.join("run"))
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "afsmc run --config refused the written profile: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A run of `scenario` that meets every constraint with the least margin there is: the
/// ITSE of a pendulum at the fall limit for 10 s, u varying just under the limit, its
/// power share just under the limit, the raw ĝ at g-min.
fn worst_accepted(config: &Config, scenario: Scenario) -> tune::ScenarioScore {
    let e = config.limits.fallen_angle_rad + config.reference.amplitude_rad;
    tune::ScenarioScore {
        scenario,
        itse_10s: 50.0 * e * e,
        itse_20s: None,
        u_total_variation_per_s: tune::MAX_TOTAL_VARIATION_PER_S * (1.0 - 1e-12),
        u_power_share_above_50hz: tune::MAX_POWER_SHARE_ABOVE_50HZ * (1.0 - 1e-12),
        saturated_ticks_after_0_5s: 0,
        min_g_hat: config.controller.afsmc.g_min,
        g_hat_shortfall_s: 0.0,
        projection_ticks: 0,
        cart_soft_limit_ticks: 0,
        completed: 1.0,
        diverged: None,
        cost: 0.0,
    }
}

/// A run of `scenario` as good as can be but for breaking `constraint` by the least
/// amount there is. Every constraint has its arm: a new one does not compile until it
/// has one here.
fn just_broken(
    config: &Config,
    scenario: Scenario,
    constraint: tune::Constraint,
) -> tune::ScenarioScore {
    use tune::Constraint as C;
    let mut s = worst_accepted(config, scenario);
    s.itse_10s = 0.0;
    s.u_total_variation_per_s = 0.0;
    s.u_power_share_above_50hz = 0.0;
    s.min_g_hat = 1.0;
    match constraint {
        C::Completes => {
            s.diverged = Some("a value was not finite at t = 20 s".into());
            s.completed = 1.0;
        }
        C::TotalVariation => s.u_total_variation_per_s = tune::MAX_TOTAL_VARIATION_PER_S,
        C::PowerAbove50Hz => s.u_power_share_above_50hz = tune::MAX_POWER_SHARE_ABOVE_50HZ,
        C::NoLateSaturation => s.saturated_ticks_after_0_5s = 1,
        C::GHatAboveGMin => {
            s.min_g_hat = config.controller.afsmc.g_min * (1.0 - 1e-9);
            s.g_hat_shortfall_s = 1e-12;
        }
        C::CartWithinSoftLimit => s.cart_soft_limit_ticks = 1,
    }
    s
}

fn evaluation(config: &Config, scores: Vec<tune::ScenarioScore>) -> tune::Evaluation {
    let scores: Vec<_> = scores
        .into_iter()
        .map(|mut s| {
            let mut scenario = config.clone();
            scenario.apply_scenario(s.scenario);
            s.cost = tune::scenario_cost(&scenario, &s);
            s
        })
        .collect();
    tune::Evaluation {
        values: vec![],
        cost: scores.iter().map(|s| s.cost).sum(),
        scores,
    }
}

/// Issue 33: the cost prices every constraint that the acceptance checks. In all twelve
/// scenarios, the candidate that meets every constraint by the least margin costs less
/// than one that is perfect in eleven of them and breaks one constraint, by the least
/// amount, in the twelfth; and one that diverged costs more than one that breaks every
/// other constraint in every scenario.
#[test]
fn a_candidate_that_breaks_any_constraint_costs_more_than_any_that_meets_them_all() {
    let mut config = Config::layered(Some("tuned"), None).unwrap();
    config.run.duration_s = 20.0;
    let worst = evaluation(
        &config,
        Scenario::ALL
            .iter()
            .map(|&s| worst_accepted(&config, s))
            .collect(),
    );
    assert!(tune::meets_constraints(&config, &worst), "{worst:?}");
    assert_eq!(
        tune::constraint_failures(&config, &worst),
        Vec::<String>::new()
    );
    let mut checked = 0;
    for c in tune::Constraint::ALL {
        for broken_in in Scenario::ALL {
            let mut scenario = config.clone();
            scenario.apply_scenario(broken_in);
            // The power share is held to its limit only where u should be smooth.
            let smooth = !matches!(
                broken_in,
                Scenario::Noisy | Scenario::Step | Scenario::Encoder
            );
            if c == tune::Constraint::PowerAbove50Hz && !smooth {
                let s = just_broken(&config, broken_in, c);
                assert_eq!(c.excess(&scenario, &s), 0.0, "{}", broken_in.name());
                continue;
            }
            let scores = Scenario::ALL
                .iter()
                .map(|&s| {
                    let mut best = just_broken(&config, s, c);
                    if s != broken_in {
                        best = worst_accepted(&config, s);
                        best.itse_10s = 0.0;
                        best.u_total_variation_per_s = 0.0;
                        best.u_power_share_above_50hz = 0.0;
                        best.min_g_hat = 1.0;
                    }
                    best
                })
                .collect();
            let bad = evaluation(&config, scores);
            assert!(!tune::meets_constraints(&config, &bad), "{c:?}");
            let failures = tune::constraint_failures(&config, &bad);
            assert_eq!(
                failures.len(),
                1,
                "{c:?} in {}: {failures:?}",
                broken_in.name()
            );
            assert!(
                failures[0].starts_with(&format!("{}: ", broken_in.name())),
                "{failures:?}"
            );
            assert!(
                bad.cost > worst.cost,
                "{c:?} broken in {}: J {} ≤ the worst accepted J {}",
                broken_in.name(),
                bad.cost,
                worst.cost
            );
            checked += 1;
        }
    }
    // Six constraints in twelve scenarios, the power share in the nine where u should be
    // smooth.
    assert_eq!(checked, 5 * 12 + 9);

    // Diverged, just: worse than breaking every other constraint everywhere, a lot.
    let everything_else = evaluation(
        &config,
        Scenario::ALL
            .iter()
            .map(|&s| {
                let mut x = worst_accepted(&config, s);
                x.u_total_variation_per_s = 1e9;
                x.u_power_share_above_50hz = 1.0;
                x.saturated_ticks_after_0_5s = 20_000;
                x.min_g_hat = -1e9;
                x.g_hat_shortfall_s = 1e9;
                x
            })
            .collect(),
    );
    let fell = evaluation(
        &config,
        vec![just_broken(
            &config,
            Scenario::Nominal,
            tune::Constraint::Completes,
        )],
    );
    assert!(
        fell.cost > everything_else.cost,
        "{} ≤ {}",
        fell.cost,
        everything_else.cost
    );
    // Nearer is cheaper: a shallower or shorter ĝ dip, a u nearer its limit.
    let dip = |depth: f64, seconds: f64| {
        let mut s = worst_accepted(&config, Scenario::Rig);
        s.min_g_hat = config.controller.afsmc.g_min * (1.0 - depth);
        s.g_hat_shortfall_s = depth * seconds;
        let mut rig = config.clone();
        rig.apply_scenario(Scenario::Rig);
        tune::scenario_cost(&rig, &s)
    };
    assert!(dip(0.1, 1.0) < dip(0.2, 1.0));
    assert!(dip(0.1, 1.0) < dip(0.1, 2.0));
}

/// Issue 33: when no candidate can meet a constraint, the search says which held every
/// candidate back, the closest it came, and a remedy that works: here g-min above where
/// ĝ starts (0.1: g-min = 0.15), with k1 and r3 searched; searching ĝ's start (theta-init) as well
/// finds a candidate that meets every constraint, and that is the result.
#[test]
fn a_refusal_names_what_held_every_candidate_back_and_the_remedy_works() {
    let mut options = small_search(1);
    options.base.controller.afsmc.g_min = 0.15;
    options.base.controller.afsmc.projection = true;
    options.budget = 8;
    let result = tune::tune(&options, &mut |_| {}).unwrap();
    assert!(!result.accepted);
    assert_eq!(result.best.values, result.best_overall.values);
    let held = tune::held_back(&result);
    let g_hat = held
        .iter()
        .find(|h| h.constraint == tune::Constraint::GHatAboveGMin)
        .unwrap();
    // Every candidate that stayed up broke it (one that diverged everywhere is held
    // back by that first).
    assert_eq!(g_hat.broken_by, g_hat.of);
    assert!(g_hat.of >= result.evaluations.len() / 2, "{g_hat:?}");
    assert!(g_hat.closest < 0.15 && g_hat.closest > 0.0, "{g_hat:?}");
    let lines = tune::refusal(&result);
    assert!(
        lines.iter().any(|l| l.starts_with("every candidate")
            && l.contains(" broke \"the raw ĝ at or above g-min\": the closest came to ")
            && l.contains("(g-min = 0.15)")),
        "{lines:#?}"
    );
    let hint = lines.last().unwrap();
    assert!(hint.contains("--params …,theta-init"), "{hint}");
    assert!(!hint.contains("--budget"), "{hint}");
    let text = tune::profile_toml(&result, "afsmc tune --test").unwrap();
    assert!(text.contains("# FAILS the tuner's constraints:"), "{text}");
    assert!(
        text.contains(" broke \"the raw ĝ at or above g-min\""),
        "{text}"
    );

    options.parameters.push(Parameter::ThetaInit);
    options.budget = 24;
    options.step_decades = 0.5;
    let result = tune::tune(&options, &mut |_| {}).unwrap();
    assert!(result.accepted, "{:#?}", tune::refusal(&result));
    assert!(tune::meets_constraints(&result.config, &result.best));
    assert!(result.config.controller.afsmc.theta_init >= 0.15);
    // The best accepted is the lowest J of those accepted.
    for e in &result.evaluations {
        let config = tune::candidate(&options.base, &options.parameters, &e.values);
        if tune::meets_constraints(&config, e) {
            assert!(result.best.cost <= e.cost);
        }
    }
    assert!(tune::refusal(&result).is_empty());
}
