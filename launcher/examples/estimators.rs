//! The README's rate-estimate tables: `liu` and `tuned` on the `encoder` scenario (4096
//! counts per revolution, no rate measured) with each estimator of
//! `[controller.rate-estimate]`, and the `noisy` scenario's front (TV(u) on `noisy`
//! against ITSE on `nominal`) with and without an estimator.
//!
//! ```text
//! cargo run --release -p afsmc-launcher --example estimators            # the tables
//! cargo run --release -p afsmc-launcher --example estimators -- --sweep # and the parameter sweeps
//! ```
//!
//! Every row is one 20 s in-process run, the same computation as `afsmc run --mode
//! inprocess --profile P --scenario S` with the estimator keys set in a `--config` file.

use std::sync::atomic::AtomicBool;

use afsmc_config::{Config, Mode, RateEstimateConfig, RateEstimatorKind, Scenario};
use afsmc_launcher::record::tracking_metrics;
use afsmc_launcher::run_inprocess;

/// ITSE(10 s), TV(u)/s, and when it fell (s).
fn run(
    profile: &str,
    scenario: Scenario,
    estimate: RateEstimateConfig,
) -> anyhow::Result<(Option<f64>, Option<f64>, Option<f64>)> {
    run_on(profile, &[scenario], estimate)
}

/// The same on the scenarios applied in turn (the plant's keys of each: `encoder`'s sensor
/// on `heavy`'s pendulum, say).
fn run_on(
    profile: &str,
    scenarios: &[Scenario],
    estimate: RateEstimateConfig,
) -> anyhow::Result<(Option<f64>, Option<f64>, Option<f64>)> {
    let mut config = Config::layered(Some(profile), None)?;
    config.run.mode = Mode::Inprocess;
    config.controller.rate_estimate = estimate;
    for &scenario in scenarios {
        config.apply_scenario(scenario);
    }
    config.validate()?;
    let outcome = run_inprocess(&config, &AtomicBool::new(false))?;
    let m = tracking_metrics(&config, &outcome.rows);
    let fell = outcome
        .fallen_at
        .map(|k| afsmc_common::time::tick_time_s(k, config.timing.period_ns));
    Ok((m.itse_10s, m.u_total_variation_per_s, fell))
}

fn sci(v: Option<f64>) -> String {
    v.map_or_else(|| "—".into(), |v| format!("{v:.3e}"))
}

fn fell(v: Option<f64>) -> String {
    v.map_or_else(|| "no".into(), |t| format!("at {t:.3} s"))
}

fn describe(e: &RateEstimateConfig) -> String {
    let angle = if e.use_estimated_angle {
        ", estimated angle"
    } else {
        ""
    };
    match e.kind {
        RateEstimatorKind::Measured => "measured x2".into(),
        RateEstimatorKind::Levant => format!(
            "levant, order {}, L = {}{angle}",
            e.levant_order, e.levant_lipschitz
        ),
        RateEstimatorKind::Linear => {
            format!("linear, ω = {} rad/s{angle}", e.linear_bandwidth_rad_s)
        }
        RateEstimatorKind::Model => {
            format!("model, ω = {} rad/s{angle}", e.model_bandwidth_rad_s)
        }
        RateEstimatorKind::Nominal => format!(
            "nominal, ω = {} rad/s, {}{angle}",
            e.nominal_bandwidth_rad_s,
            if e.nominal_disturbance {
                "with d̂"
            } else {
                "no d̂"
            }
        ),
    }
}

fn estimators() -> Vec<RateEstimateConfig> {
    let d = RateEstimateConfig::default();
    let mut list = Vec::new();
    for kind in [
        RateEstimatorKind::Levant,
        RateEstimatorKind::Linear,
        RateEstimatorKind::Model,
        RateEstimatorKind::Nominal,
    ] {
        for use_estimated_angle in [false, true] {
            list.push(RateEstimateConfig {
                kind,
                use_estimated_angle,
                ..d
            });
        }
    }
    for use_estimated_angle in [false, true] {
        list.push(RateEstimateConfig {
            kind: RateEstimatorKind::Nominal,
            nominal_disturbance: false,
            use_estimated_angle,
            ..d
        });
    }
    list
}

fn main() -> anyhow::Result<()> {
    let sweep = std::env::args().any(|a| a == "--sweep");
    println!("`encoder`: 4096 counts/rev, no rate measured; 20 s in process; the estimator's other keys at their defaults.");
    println!();
    println!("| profile | rate estimate | ITSE 0–10 s | TV(u) (1/s) | fell |");
    println!("|---|---|---|---|---|");
    for profile in ["liu", "tuned"] {
        for e in estimators() {
            let (itse, tv, f) = run(profile, Scenario::Encoder, e)?;
            println!(
                "| {profile} | {} | {} | {} | {} |",
                describe(&e),
                sci(itse),
                sci(tv),
                fell(f)
            );
        }
    }
    println!();
    println!("The noisy front, `tuned`: TV(u) on `noisy` (σ = 1e-4 on x1 and x2) against ITSE on `nominal`, same estimator.");
    println!();
    println!("| rate estimate | nominal ITSE 0–10 s | noisy ITSE 0–10 s | noisy TV(u) (1/s) |");
    println!("|---|---|---|---|");
    let mut front = vec![RateEstimateConfig::default()];
    front.extend(estimators());
    for e in front {
        let (nominal, _, _) = run("tuned", Scenario::Nominal, e)?;
        let (itse, tv, _) = run("tuned", Scenario::Noisy, e)?;
        println!(
            "| {} | {} | {} | {} |",
            describe(&e),
            sci(nominal),
            sci(itse),
            sci(tv)
        );
    }
    println!();
    println!("The nominal observer on plants that are not its model, `tuned`, estimated angle: the `encoder` sensor on each scenario's plant, the observer assuming the paper's pendulum (\"paper's\") or the plant's own masses (\"own\"); encoder ITSE 0–10 s / TV(u) (1/s), — where the run fell.");
    println!();
    let bandwidths = [10.0, 20.0, 30.0, 60.0, 100.0];
    print!("| plant | observer's model | d̂ |");
    for w in bandwidths {
        print!(" ω = {w} rad/s |");
    }
    println!();
    println!("|---|---|---|{}", "---|".repeat(bandwidths.len()));
    for scenario in [
        Scenario::Nominal,
        Scenario::Sine,
        Scenario::Step,
        Scenario::Heavy,
        Scenario::Pole,
    ] {
        let mut plant = Config::default();
        plant.apply_scenario(scenario);
        let own = plant.plant.model;
        let models = if own == Config::default().plant.model {
            vec![("paper's", own)]
        } else {
            vec![("paper's", Config::default().plant.model), ("own", own)]
        };
        for (name, model) in models {
            for nominal_disturbance in [true, false] {
                print!(
                    "| {} | {name} | {} |",
                    scenario.name(),
                    if nominal_disturbance { "yes" } else { "no" }
                );
                for w in bandwidths {
                    let e = RateEstimateConfig {
                        kind: RateEstimatorKind::Nominal,
                        nominal_bandwidth_rad_s: w,
                        nominal_model: model,
                        nominal_disturbance,
                        use_estimated_angle: true,
                        ..RateEstimateConfig::default()
                    };
                    let (itse, tv, f) = run_on("tuned", &[scenario, Scenario::Encoder], e)?;
                    if f.is_some() {
                        print!(" — |");
                    } else {
                        print!(" {} / {} |", sci(itse), sci(tv));
                    }
                }
                println!();
            }
        }
    }
    if !sweep {
        return Ok(());
    }
    println!();
    println!("Sweep (tuned): encoder ITSE / TV, nominal ITSE, noisy TV.");
    println!();
    println!("| rate estimate | encoder ITSE | encoder TV | nominal ITSE | noisy TV |");
    println!("|---|---|---|---|---|");
    let d = RateEstimateConfig::default();
    let mut list = Vec::new();
    for use_estimated_angle in [false, true] {
        for order in [1, 2] {
            for l in [2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 300.0] {
                list.push(RateEstimateConfig {
                    kind: RateEstimatorKind::Levant,
                    levant_order: order,
                    levant_lipschitz: l,
                    use_estimated_angle,
                    ..d
                });
            }
        }
        for w in [30.0, 50.0, 80.0, 100.0, 150.0, 200.0, 300.0, 500.0] {
            list.push(RateEstimateConfig {
                kind: RateEstimatorKind::Linear,
                linear_bandwidth_rad_s: w,
                use_estimated_angle,
                ..d
            });
        }
        for w in [10.0, 20.0, 30.0, 60.0, 100.0, 150.0, 300.0] {
            list.push(RateEstimateConfig {
                kind: RateEstimatorKind::Model,
                model_bandwidth_rad_s: w,
                use_estimated_angle,
                ..d
            });
        }
        for nominal_disturbance in [true, false] {
            for w in [5.0, 10.0, 20.0, 30.0, 60.0, 100.0] {
                list.push(RateEstimateConfig {
                    kind: RateEstimatorKind::Nominal,
                    nominal_bandwidth_rad_s: w,
                    nominal_disturbance,
                    use_estimated_angle,
                    ..d
                });
            }
        }
    }
    for e in list {
        let (ei, et, ef) = run("tuned", Scenario::Encoder, e)?;
        let (ni, _, _) = run("tuned", Scenario::Nominal, e)?;
        let (_, nt, _) = run("tuned", Scenario::Noisy, e)?;
        let ei = if ef.is_some() { None } else { ei };
        println!(
            "| {} | {} | {} | {} | {} |",
            describe(&e),
            sci(ei),
            sci(et),
            sci(ni),
            sci(nt)
        );
    }
    Ok(())
}
