//! The chattering comparison the paper makes in words (docs/control-problem.md, metrics): on the same
//! scenario, the classical SMC with sgn(s) chatters, the AFSMC does not.

// The helpers are test code too (clippy's allow-unwrap-in-tests covers only #[test] fns).
#![allow(clippy::unwrap_used)]

use std::sync::atomic::AtomicBool;

use afsmc_config::{Config, ControllerKind, Scenario};
use afsmc_launcher::record::tracking_metrics;
use afsmc_launcher::run_inprocess;

/// Total variation per second of the applied u over t ≥ 2 s, liu profile, nominal, 20 s.
fn total_variation_per_s(kind: ControllerKind) -> f64 {
    let mut config = Config::layered(Some("liu"), None).unwrap();
    config.apply_scenario(Scenario::Nominal);
    config.controller.kind = kind;
    config.validate().unwrap();
    let outcome = run_inprocess(&config, &AtomicBool::new(false)).unwrap();
    assert_eq!(
        outcome.fallen_at,
        None,
        "{}: the pendulum fell",
        kind.name()
    );
    assert_eq!(
        outcome.rows.len(),
        20_001,
        "{}: the run is short",
        kind.name()
    );
    tracking_metrics(&config, &outcome.rows)
        .u_total_variation_per_s
        .unwrap()
}

#[test]
fn sgn_smc_chatters_at_least_a_hundred_times_more_than_the_afsmc() {
    let afsmc = total_variation_per_s(ControllerKind::Afsmc);
    let smc = total_variation_per_s(ControllerKind::Smc);
    let boundary = total_variation_per_s(ControllerKind::SmcBoundary);
    println!("total variation of u per second (t ≥ 2 s), liu profile, nominal, 20 s:");
    println!("  afsmc        {afsmc:.6e}");
    println!("  smc (sgn)    {smc:.6e}  ({:.1}× the afsmc)", smc / afsmc);
    println!(
        "  smc-boundary {boundary:.6e}  ({:.1}× the afsmc)",
        boundary / afsmc
    );
    assert!(afsmc.is_finite() && afsmc > 0.0, "afsmc: {afsmc}");
    assert!(
        smc >= 100.0 * afsmc,
        "sgn-SMC total variation {smc} is not 100× the AFSMC's {afsmc}"
    );
}
