//! `afsmc tune` and the `tuned` profile it found: the search is deterministic, the profile
//! reads back as what was evaluated, and the profile meets its targets (issue 8) in every
//! scenario of docs/control-problem.md.

// Test helpers unwrap too: a failure there is the test's failure.
#![allow(clippy::unwrap_used)]

use std::sync::atomic::AtomicBool;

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
    }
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
    let back = Config::layered(
        None,
        Some(&ConfigFile {
            origin: "tuned.toml".into(),
            text,
        }),
    )
    .unwrap();
    let mut expected = result.config.clone();
    expected.profile = "tuned".into();
    assert_eq!(back, expected);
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
