//! docs/control-problem.md, "What the paper lacks": with projection and saturation on, no gain of the grid
//! k1 ∈ {5, 10, 20}, r1 ∈ {5, 50, 1000}, r2 ∈ {1, 10}, r3 ∈ {10, 100} makes the `paper`
//! profile (0.1·sin(πt), printed PB, no offsets, 20 s) produce a value that is not
//! finite, and the ĝ the law divides by never goes below g-min.
//!
//! The 36 closed loops run in-process on two worker threads.

// The helpers are test code too (clippy's allow-unwrap-in-tests covers only #[test] fns).
#![allow(clippy::unwrap_used)]

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

use afsmc_common::{flags, time::tick_count};
use afsmc_config::Config;
use afsmc_launcher::{run_inprocess, Outcome};

const K1: [f64; 3] = [5.0, 10.0, 20.0];
const R1: [f64; 3] = [5.0, 50.0, 1000.0];
const R2: [f64; 2] = [1.0, 10.0];
const R3: [f64; 2] = [10.0, 100.0];

/// The gains of one grid point.
#[derive(Clone, Copy, Debug)]
struct Gains {
    k1: f64,
    r1: f64,
    r2: f64,
    r3: f64,
}

fn grid() -> Vec<Gains> {
    let mut all = Vec::new();
    for k1 in K1 {
        for r1 in R1 {
            for r2 in R2 {
                for r3 in R3 {
                    all.push(Gains { k1, r1, r2, r3 });
                }
            }
        }
    }
    all
}

/// The `paper` profile with these gains and the protection on.
fn protected_paper(g: Gains) -> Config {
    let mut config = Config::layered(Some("paper"), None).unwrap();
    config.controller.k1 = g.k1;
    let a = &mut config.controller.afsmc;
    (a.r1, a.r2, a.r3) = (g.r1, g.r2, g.r3);
    a.projection = true;
    a.saturation = true;
    config.validate().unwrap();
    config
}

/// Everything the outcome of one protected run breaks of the requirement.
fn violations(config: &Config, outcome: &Outcome) -> Vec<String> {
    let mut bad = Vec::new();
    let g_min = config.controller.afsmc.g_min;
    let u_max = config.controller.afsmc.u_max;
    let ticks = tick_count(config.run.duration_s, config.timing.period_ns);

    if outcome.interrupted {
        bad.push("the run was interrupted".into());
    }
    if outcome.faults.non_finite_controls != 0 {
        bad.push(format!(
            "{} non-finite controls",
            outcome.faults.non_finite_controls
        ));
    }
    // A run may end early only because the pendulum fell, with a finite state.
    let full = outcome.rows.len() as u64 == ticks + 1;
    let fell_finitely = outcome.fallen_at.is_some()
        && outcome
            .rows
            .last()
            .is_some_and(|r| r.x1.is_finite() && r.x2.is_finite());
    if !full && !fell_finitely {
        bad.push(format!(
            "stopped after {} of {} rows without a finite fall (fallen_at {:?})",
            outcome.rows.len(),
            ticks + 1,
            outcome.fallen_at
        ));
    }

    for row in &outcome.rows {
        let c = row.controller;
        let values = [
            ("x1", row.x1),
            ("x2", row.x2),
            ("u_applied", row.u_applied),
            ("s", c.map_or(0.0, |c| c.s)),
            ("u", c.map_or(0.0, |c| c.u)),
            ("f_hat", c.map_or(0.0, |c| c.f_hat)),
            ("g_hat", c.map_or(0.0, |c| c.g_hat)),
            ("h_hat", c.map_or(0.0, |c| c.h_hat)),
        ];
        if let Some(c) = &row.controller {
            // The raw ĝ may fall below g-min; the law then divides by g-min and says so.
            if c.g_hat < g_min && row.flags & flags::PROJECTION == 0 {
                bad.push(format!(
                    "tick {}: raw ĝ = {} < g-min = {g_min} without the PROJECTION flag",
                    row.k, c.g_hat
                ));
            }
            if !(c.u.abs() <= u_max) {
                bad.push(format!(
                    "tick {}: |u| = {} beyond u-max = {u_max}",
                    row.k,
                    c.u.abs()
                ));
            }
        }
        for (name, v) in values {
            if !v.is_finite() {
                bad.push(format!("tick {}: {name} = {v}", row.k));
            }
        }
        if row.flags & flags::NON_FINITE_CONTROL != 0 {
            bad.push(format!("tick {}: NON_FINITE_CONTROL flag", row.k));
        }
        if bad.len() > 20 {
            break;
        }
    }
    bad
}

#[test]
fn protected_afsmc_stays_finite_and_keeps_g_hat_above_g_min_over_the_gain_grid() {
    let grid = grid();
    assert_eq!(grid.len(), 36);
    let next = AtomicUsize::new(0);
    let failures = Mutex::new(Vec::new());
    let projected_rows = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);

    std::thread::scope(|scope| {
        for _ in 0..2 {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(&gains) = grid.get(i) else { break };
                let config = protected_paper(gains);
                let outcome = run_inprocess(&config, &stop).unwrap();
                let projected = outcome
                    .rows
                    .iter()
                    .filter(|r| {
                        r.controller
                            .is_some_and(|c| c.g_hat < config.controller.afsmc.g_min)
                    })
                    .count();
                projected_rows.fetch_add(projected, Ordering::Relaxed);
                let bad = violations(&config, &outcome);
                if !bad.is_empty() {
                    failures
                        .lock()
                        .unwrap()
                        .push(format!("{gains:?}:\n    {}", bad.join("\n    ")));
                }
            });
        }
    });

    let failures = failures.into_inner().unwrap();
    assert!(
        failures.is_empty(),
        "{} of 36 grid points break the requirement:\n{}",
        failures.len(),
        failures.join("\n")
    );
    println!(
        "36 protected runs: every value finite; {} rows had a raw ĝ below g-min, all flagged PROJECTION",
        projected_rows.into_inner()
    );
}
