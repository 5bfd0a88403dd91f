//! The README's robustness table: every built-in control profile (liu, paper, tuned)
//! against every scenario of docs/control-problem.md, including the plants the law was
//! not derived for (`pole`, `rig`) and the encoder without a rate (`encoder`).
//!
//! ```text
//! cargo run --release -p afsmc-launcher --example robustness
//! ```
//!
//! Every cell is one 20 s in-process run of the profile as it is (its own reference and
//! protections), the same computation as `afsmc run --mode inprocess --profile P
//! --scenario S` and, bit for bit, as `--mode lockstep`.

use std::sync::atomic::AtomicBool;

use afsmc_common::flags;
use afsmc_config::{Config, Mode, Scenario};
use afsmc_launcher::record::tracking_metrics;
use afsmc_launcher::run_inprocess;

fn sci(v: Option<f64>) -> String {
    v.map_or_else(|| "—".into(), |v| format!("{v:.3e}"))
}

fn main() -> anyhow::Result<()> {
    println!(
        "20 s in process, 1 kHz, each profile as built in (liu: xd = 0.1·sin t; paper, tuned: 0.1·sin πt)."
    );
    println!(
        "ITSE = ∫₀¹⁰ t·e² dt on the true state (— when the run fell before 10 s); TV: u's total variation per s for t ≥ 2 s;"
    );
    println!(
        "sat: ticks the controller clipped u to ±u-max; act: ticks the plant's own actuator limit clipped u; max |u|: the controller's command."
    );
    println!();
    println!(
        "| profile | scenario | fell | ITSE 0–10 s | TV(u) (1/s) | sat | act | max \\|u\\| (N) |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for profile in ["liu", "paper", "tuned"] {
        for scenario in Scenario::ALL {
            let mut config = Config::layered(Some(profile), None)?;
            config.run.mode = Mode::Inprocess;
            config.apply_scenario(scenario);
            config.validate()?;
            let outcome = run_inprocess(&config, &AtomicBool::new(false))?;
            let m = tracking_metrics(&config, &outcome.rows);
            let count = |bit: u32| outcome.rows.iter().filter(|r| r.flags & bit != 0).count();
            let fell = outcome.fallen_at.map_or_else(
                || "no".to_string(),
                |k| {
                    format!(
                        "at {:.3} s",
                        afsmc_common::time::tick_time_s(k, config.timing.period_ns)
                    )
                },
            );
            let max_u = outcome
                .rows
                .iter()
                .filter_map(|r| r.controller.map(|c| c.u.abs()))
                .fold(None, |a: Option<f64>, u| Some(a.map_or(u, |a| a.max(u))));
            println!(
                "| {profile} | {} | {fell} | {} | {} | {} | {} | {} |",
                scenario.name(),
                sci(m.itse_10s),
                sci(m.u_total_variation_per_s),
                count(flags::SATURATED),
                count(flags::ACTUATOR_LIMITED),
                sci(max_u),
            );
        }
    }
    Ok(())
}
