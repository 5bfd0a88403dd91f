//! The README's table for the paper's printed reference xd = 0.1·sin(πt) (issue 8): the
//! paper's claimed ITSE beside what `paper`, `liu`, `tuned` and the two classical SMC
//! baselines give on the paper's plant at 1 kHz; then the `tuned` profile in each of
//! the five scenarios of docs/control-problem.md, its ITSE next to the nominal one.
//!
//! ```text
//! cargo run --release -p afsmc-controller --example paper_reference
//! ```
//!
//! Every row is one 20 s in-process run, the same computation as `afsmc run --mode
//! inprocess` (the command is printed under each table) and, bit for bit, as `--mode
//! lockstep`; the figures are what `report.json`'s `tracking` block holds, with the
//! definitions of docs/control-problem.md.

use std::sync::atomic::AtomicBool;

use afsmc_common::flags;
use afsmc_config::{Config, ControllerKind, Mode, Scenario};
use afsmc_launcher::record::{tracking_metrics, PAPER_TABLE_1};
use afsmc_launcher::run_inprocess;
use afsmc_launcher::tune::SATURATION_FREE_S;

/// The paper's printed reference frequency, rad/s.
const PAPER_OMEGA: f64 = std::f64::consts::PI;

/// What one run gave.
struct Line {
    itse_10s: Option<f64>,
    itse_20s: Option<f64>,
    max_abs_e_after_2s: Option<f64>,
    total_variation: Option<f64>,
    power_share: Option<f64>,
    max_abs_u: Option<f64>,
    saturated_after: usize,
    min_g_hat: Option<f64>,
    projection_ticks: u64,
    /// When |x1| passed the fallen-pendulum limit, s.
    fallen_at_s: Option<f64>,
}

/// Runs `profile` with `controller` in `scenario`, on the paper's reference.
fn run(profile: &str, controller: ControllerKind, scenario: Scenario) -> anyhow::Result<Line> {
    let mut config = Config::layered(Some(profile), None)?;
    // `liu` is written for 0.1·sin(t); this table puts every row on the paper's 0.1·sin(πt).
    config.reference.angular_frequency_rad_s = PAPER_OMEGA;
    config.controller.kind = controller;
    config.run.mode = Mode::Inprocess;
    config.apply_scenario(scenario);
    config.validate()?;
    let outcome = run_inprocess(&config, &AtomicBool::new(false))?;
    let m = tracking_metrics(&config, &outcome.rows);
    Ok(Line {
        itse_10s: m.itse_10s,
        itse_20s: m.itse_20s,
        max_abs_e_after_2s: m.max_abs_e_after_2s,
        total_variation: m.u_total_variation_per_s,
        power_share: m.u_power_share_above_50hz,
        max_abs_u: m.max_abs_u,
        saturated_after: outcome
            .rows
            .iter()
            .filter(|r| r.t > SATURATION_FREE_S && r.flags & flags::SATURATED != 0)
            .count(),
        min_g_hat: m.min_g_hat,
        projection_ticks: outcome.faults.projection_active_ticks,
        fallen_at_s: outcome
            .fallen_at
            .map(|k| afsmc_common::time::tick_time_s(k, config.timing.period_ns)),
    })
}

fn sci(v: Option<f64>) -> String {
    v.map_or_else(|| "—".into(), |v| format!("{v:.3e}"))
}

fn fell(line: &Line) -> String {
    line.fallen_at_s
        .map_or_else(|| "no".into(), |t| format!("at {t:.3} s"))
}

fn main() -> anyhow::Result<()> {
    println!(
        "Paper's plant, xd = 0.1·sin(πt), nominal, 1 kHz, 20 s in process. ITSE = ∫t·e² dt (rad²·s²);"
    );
    println!(
        "TV: u's total variation per s and P>50Hz: u's power share above 50 Hz, both for t ≥ 2 s;"
    );
    println!(
        "sat: ticks with u saturated after {SATURATION_FREE_S} s; min ĝ: raw θgᵀξ (+ offset); SMC: k1 = 5, η = 1, Φ = 0.05."
    );
    println!();
    println!(
        "| controller | profile | ITSE 0–10 s | ITSE 0–20 s | max \\|e\\| after 2 s | TV (1/s) | P>50Hz | max \\|u\\| | sat | min ĝ | fell |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    println!(
        "| paper's Table 1 claim (AFSMC) | — | {} (horizon and reference not stated) | | | | | | | | |",
        sci(Some(PAPER_TABLE_1[0].1))
    );
    let rows = [
        ("AFSMC", "paper", ControllerKind::Afsmc),
        ("AFSMC", "liu", ControllerKind::Afsmc),
        ("AFSMC", "tuned", ControllerKind::Afsmc),
        ("SMC, sgn(s)", "paper", ControllerKind::Smc),
        ("SMC, boundary layer", "paper", ControllerKind::SmcBoundary),
    ];
    for (name, profile, kind) in rows {
        let l = run(profile, kind, Scenario::Nominal)?;
        println!(
            "| {name} | `{profile}` | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            sci(l.itse_10s),
            sci(l.itse_20s),
            sci(l.max_abs_e_after_2s),
            sci(l.total_variation),
            sci(l.power_share),
            sci(l.max_abs_u),
            l.saturated_after,
            sci(l.min_g_hat),
            fell(&l),
        );
    }
    println!();
    println!(
        "Each row alone: afsmc run --mode inprocess --profile paper|tuned [--controller smc|smc-boundary];"
    );
    println!(
        "`liu` on this reference: afsmc run --mode inprocess --profile liu --config FILE, FILE holding"
    );
    println!("[reference] angular-frequency-rad-s = {PAPER_OMEGA}.");
    println!();

    println!(
        "`tuned` in the five scenarios (projection and saturation on; proj: ticks the projection acted):"
    );
    println!();
    println!(
        "| scenario | ITSE 0–10 s | × nominal | ITSE 0–20 s | max \\|e\\| after 2 s | TV (1/s) | P>50Hz | sat | min ĝ | proj | fell |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let nominal = run("tuned", ControllerKind::Afsmc, Scenario::Nominal)?;
    for scenario in Scenario::PAPER_PLANT {
        let l = run("tuned", ControllerKind::Afsmc, scenario)?;
        let ratio = match (l.itse_10s, nominal.itse_10s) {
            (Some(a), Some(b)) if b > 0.0 => format!("{:.3}", a / b),
            _ => "—".into(),
        };
        println!(
            "| {} | {} | {ratio} | {} | {} | {} | {} | {} | {} | {} | {} |",
            scenario.name(),
            sci(l.itse_10s),
            sci(l.itse_20s),
            sci(l.max_abs_e_after_2s),
            sci(l.total_variation),
            sci(l.power_share),
            l.saturated_after,
            sci(l.min_g_hat),
            l.projection_ticks,
            fell(&l),
        );
    }
    println!();
    println!(
        "Each row alone: afsmc run --mode inprocess --profile tuned --scenario nominal|sine|step|heavy|noisy"
    );
    Ok(())
}
