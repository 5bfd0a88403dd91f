//! The `paper` profile over the gain grid, k1 ∈ {5, 10, 20}, r1 ∈ {5, 50, 1000},
//! r2 ∈ {1, 10}, r3 ∈ {10, 100}, with the protection (projection and saturation) off and
//! on: what the paper's law does without it, and what the protection changes.
//!
//! ```text
//! cargo run --release -p afsmc-launcher --example gain_grid
//! ```

use std::sync::atomic::AtomicBool;

use afsmc_config::Config;
use afsmc_launcher::record::tracking_metrics;
use afsmc_launcher::run_inprocess;

/// One run's line of the table.
struct Cell {
    fallen_at: Option<u64>,
    non_finite_controls: u64,
    basis_underflow_ticks: u64,
    projection_ticks: u64,
    min_g_hat: Option<f64>,
    itse_20s: Option<f64>,
}

fn run(k1: f64, r1: f64, r2: f64, r3: f64, protection: bool) -> anyhow::Result<Cell> {
    let mut config = Config::layered(Some("paper"), None)?;
    config.controller.k1 = k1;
    let a = &mut config.controller.afsmc;
    (a.r1, a.r2, a.r3) = (r1, r2, r3);
    a.projection = protection;
    a.saturation = protection;
    config.validate()?;
    let outcome = run_inprocess(&config, &AtomicBool::new(false))?;
    let tracking = tracking_metrics(&config, &outcome.rows);
    Ok(Cell {
        fallen_at: outcome.fallen_at,
        non_finite_controls: outcome.faults.non_finite_controls,
        basis_underflow_ticks: outcome.faults.basis_underflow_ticks,
        projection_ticks: outcome.faults.projection_active_ticks,
        min_g_hat: tracking.min_g_hat,
        itse_20s: tracking.itse_20s,
    })
}

fn cells(c: &Cell, protection: bool) -> String {
    let fell = c
        .fallen_at
        .map_or_else(|| "-".to_string(), |k| k.to_string());
    let min_g = c
        .min_g_hat
        .map_or_else(|| "-".to_string(), |v| format!("{v:.3e}"));
    let itse = c
        .itse_20s
        .map_or_else(|| "-".to_string(), |v| format!("{v:.4e}"));
    let mut s = format!(
        "{fell:>6} {:>6} {:>6} {min_g:>10} {itse:>11}",
        c.non_finite_controls, c.basis_underflow_ticks
    );
    if protection {
        s += &format!(" {:>6}", c.projection_ticks);
    }
    s
}

fn main() -> anyhow::Result<()> {
    println!(
        "paper profile (xd = 0.1·sin(πt), printed PB, no offsets), 20 s, in-process, nominal plant"
    );
    println!(
        "fell: tick at which |x1| > π/3 (the run stops there); nonfin: ticks with a non-finite u;"
    );
    println!(
        "undfl: ticks where the printed normalisation is 0/0 (basis underflow); min ĝ: raw θgᵀξ;"
    );
    println!(
        "ITSE: ∫₀²⁰ t·e² dt (- if the run fell before 20 s); proj: ticks the projection acted."
    );
    println!();
    println!(
        "{:>4} {:>5} {:>3} {:>4} | {:^43} | {:^50}",
        "", "", "", "", "protection OFF", "protection ON (projection + saturation)"
    );
    println!(
        "{:>4} {:>5} {:>3} {:>4} | {:>6} {:>6} {:>6} {:>10} {:>11} | {:>6} {:>6} {:>6} {:>10} {:>11} {:>6}",
        "k1", "r1", "r2", "r3", "fell", "nonfin", "undfl", "min ĝ", "ITSE", "fell", "nonfin", "undfl",
        "min ĝ", "ITSE", "proj"
    );
    let (mut fell_off, mut fell_on, mut nonfinite_off, mut nonfinite_on) = (0, 0, 0, 0);
    for k1 in [5.0, 10.0, 20.0] {
        for r1 in [5.0, 50.0, 1000.0] {
            for r2 in [1.0, 10.0] {
                for r3 in [10.0, 100.0] {
                    let off = run(k1, r1, r2, r3, false)?;
                    let on = run(k1, r1, r2, r3, true)?;
                    fell_off += usize::from(off.fallen_at.is_some());
                    fell_on += usize::from(on.fallen_at.is_some());
                    nonfinite_off += usize::from(off.non_finite_controls > 0);
                    nonfinite_on += usize::from(on.non_finite_controls > 0);
                    println!(
                        "{k1:>4} {r1:>5} {r2:>3} {r3:>4} | {} | {}",
                        cells(&off, false),
                        cells(&on, true)
                    );
                }
            }
        }
    }
    println!();
    println!(
        "of 36: fell {fell_off} (off) / {fell_on} (on); a non-finite u in {nonfinite_off} (off) / {nonfinite_on} (on)"
    );
    Ok(())
}
