//! Ticks per second of the in-process closed loop (`afsmc run --mode inprocess` and every
//! evaluation of `afsmc tune`), on one core and on the whole machine.
//!
//! `cargo bench -p afsmc-launcher --bench inprocess_loop` prints a table: for a 20 s run
//! of each profile (liu, tuned) in the nominal and the noisy scenario, the ticks per
//! second of
//! - `loop`: `run_inprocess`, the loop that records a row per tick (what the tuner and
//!   `afsmc run --mode inprocess` run before writing any file);
//! - `loop + metrics`: the same and the tracking metrics of the run (ITSE, total
//!   variation, the spectrum): what one scenario of one tuner evaluation costs;
//!
//! on one thread, and on as many threads as the machine has cores, each running its own
//! independent runs (the whole machine's throughput). Each figure is the median of
//! `AFSMC_BENCH_REPEATS` (default 5) timed batches, each of `AFSMC_BENCH_RUNS` (default 4)
//! runs per thread.
//!
//! The machine is shared: print `uptime` beside the table.

// Set-up failures here are bugs in the built-in profiles: panicking is the report.
#![allow(clippy::expect_used)]

use std::sync::atomic::AtomicBool;
use std::time::Instant;

use afsmc_config::{Config, Mode, Scenario};
use afsmc_launcher::record::tracking_metrics;
use afsmc_launcher::run_inprocess;

fn config(profile: &str, scenario: Scenario) -> Config {
    let mut config = Config::layered(Some(profile), None).expect("built-in profile");
    config.apply_scenario(scenario);
    config.run.mode = Mode::Inprocess;
    config.run.duration_s = 20.0;
    config.validate().expect("validates");
    config
}

/// Runs `runs` closed loops of `config` and returns the ticks run.
fn batch(config: &Config, runs: usize, metrics: bool) -> u64 {
    let stop = AtomicBool::new(false);
    let mut ticks = 0;
    for _ in 0..runs {
        let outcome = run_inprocess(config, &stop).expect("builds");
        assert!(outcome.fallen_at.is_none(), "the pendulum fell");
        ticks += outcome.rows.len() as u64;
        if metrics {
            std::hint::black_box(tracking_metrics(config, &outcome.rows));
        }
        std::hint::black_box(&outcome);
    }
    ticks
}

/// Ticks per second over `threads` threads, each running `runs` loops; the median of
/// `repeats` batches.
fn throughput(config: &Config, threads: usize, runs: usize, repeats: usize, metrics: bool) -> f64 {
    let mut rates: Vec<f64> = (0..repeats)
        .map(|_| {
            let start = Instant::now();
            let ticks: u64 = std::thread::scope(|scope| {
                let handles: Vec<_> = (0..threads)
                    .map(|_| scope.spawn(|| batch(config, runs, metrics)))
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().expect("a run panicked"))
                    .sum()
            });
            ticks as f64 / start.elapsed().as_secs_f64()
        })
        .collect();
    rates.sort_by(f64::total_cmp);
    rates[rates.len() / 2]
}

fn env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|&v| v > 0)
        .unwrap_or(default)
}

fn main() {
    // `cargo bench` passes `--bench`; a filter argument selects profiles by name.
    let filter: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let runs = env("AFSMC_BENCH_RUNS", 4);
    let repeats = env("AFSMC_BENCH_REPEATS", 5);
    // Warm up (page faults of the first row buffers, CPU frequency).
    batch(&config("liu", Scenario::Nominal), 2, true);
    println!(
        "in-process closed loop, 20 s runs (20,001 ticks), ticks per second: median of {repeats} batches of {runs} runs per thread; {cores} cores"
    );
    println!(
        "{:<8} {:<8} {:<16} {:>14} {:>14} {:>10}",
        "profile",
        "scenario",
        "what",
        "1 thread",
        format!("{cores} threads"),
        "ns/tick"
    );
    for profile in ["liu", "tuned"] {
        if !filter.is_empty() && !filter.iter().any(|f| profile.contains(f.as_str())) {
            continue;
        }
        for scenario in [Scenario::Nominal, Scenario::Noisy] {
            let config = config(profile, scenario);
            for (what, metrics) in [("loop", false), ("loop + metrics", true)] {
                let one = throughput(&config, 1, runs, repeats, metrics);
                let all = throughput(&config, cores, runs, repeats, metrics);
                println!(
                    "{:<8} {:<8} {:<16} {:>14.0} {:>14.0} {:>10.1}",
                    profile,
                    scenario.name(),
                    what,
                    one,
                    all,
                    1e9 / one
                );
            }
        }
    }
}
