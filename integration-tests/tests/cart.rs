//! The cart on its track, end to end: the scenarios on a track run the same over the
//! wire as in process, the paper's law drives the cart into the end of a limited track
//! and the run says so, the soft limit brings back a cart that starts near the end, and a
//! law that ignores the cart is refused on a finite track.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use integration_tests::{
    assert_nothing_left, column, config_file, instance, report, run_afsmc, scratch, telemetry_lines,
};

const BOUND: Duration = Duration::from_secs(300);

/// `afsmc run` with `args` (an instance and an --out of its own); the exit code, the
/// output and the run folder.
fn run(name: &str, args: &[&str]) -> (Option<i32>, String, std::path::PathBuf) {
    let dir = scratch(name);
    let inst = instance(name);
    let out = dir.to_str().unwrap().to_string();
    let mut all = vec!["run", "--instance", &inst, "--out", &out];
    all.extend_from_slice(args);
    let (status, text) = run_afsmc(&all, &inst, BOUND);
    assert_nothing_left(&inst);
    (status.code(), text, dir)
}

#[test]
fn every_track_scenario_in_lockstep_equals_inprocess_bit_for_bit() {
    for scenario in ["balance", "cart-square", "paper-track", "rig-track"] {
        let common = ["--scenario", scenario, "--duration", "8"];
        let with = |mode: &'static str| {
            let mut a = common.to_vec();
            a.extend_from_slice(&["--mode", mode]);
            a
        };
        let (ca, ta, a) = run(&format!("track-in-{scenario}"), &with("inprocess"));
        let (cb, tb, b) = run(&format!("track-lock-{scenario}"), &with("lockstep"));
        assert_eq!(ca, Some(0), "{scenario} in process: {ta}");
        assert_eq!(cb, Some(0), "{scenario} in lockstep: {tb}");
        let (la, lb) = (telemetry_lines(&a), telemetry_lines(&b));
        assert_eq!(la.len(), lb.len(), "{scenario}: row counts differ");
        if let Some(i) = (0..la.len()).find(|&i| la[i] != lb[i]) {
            panic!(
                "{scenario}: first difference at line {i}:\n in-process {}\n lockstep   {}",
                la[i], lb[i]
            );
        }
        let (ra, rb) = (report(&a), report(&b));
        assert_eq!(
            ra["cart"], rb["cart"],
            "{scenario}: the cart's figures differ"
        );
        assert_eq!(rb["cart"]["seen"], true, "{scenario}: {}", rb["cart"]);
        let x3 = column(&lb, "x3");
        let largest = x3.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let half_length = if scenario == "rig-track" { 0.5 } else { 0.4 };
        assert!(
            largest < half_length,
            "{scenario}: |x3| reached {largest} m"
        );
    }
}

#[test]
fn the_papers_law_on_a_limited_track_ends_the_run_at_the_track_end_naming_the_tick() {
    let dir = scratch("track-end-config");
    let file = config_file(
        &dir,
        "[plant]\ntrack-half-length-m = 0.4\n[controller.cart]\nallow-cart-blind = true\n",
    );
    let (code, text, out) = run(
        "track-end",
        &["--config", &file, "--mode", "lockstep", "--duration", "20"],
    );
    assert_eq!(code, Some(1), "the run failed: {text}");
    let r = report(&out);
    assert_eq!(r["ended_by"], "track-end", "{}", r["ended_detail"]);
    let tick = r["cart"]["track_end_tick"].as_u64().expect("a tick");
    // The cart passes 0.4 m at about 1.22 s on the book's reference (replayed from the
    // default run's telemetry).
    assert!((1100..1400).contains(&tick), "track end at tick {tick}");
    assert!(
        r["ended_detail"]
            .as_str()
            .unwrap()
            .contains(&tick.to_string()),
        "{}",
        r["ended_detail"]
    );
    assert!(text.contains("end of its track"), "{text}");
    let lines = telemetry_lines(&out);
    assert_eq!(
        lines.len() as u64,
        tick + 2,
        "the track end's row is the last"
    );
}

#[test]
fn a_cart_started_near_the_end_is_brought_back_by_the_soft_limit_before_the_stop() {
    let dir = scratch("soft-limit-config");
    // The pole upright on ±0.4 m with the soft limit at 0.3 m, the cart starting beyond
    // it at 0.33 m and moving outward at 0.1 m/s.
    let file = config_file(
        &dir,
        "[reference]\namplitude-rad = 0.0\n\
         [plant]\ninitial-angle-rad = 0.0\ntrack-half-length-m = 0.4\n\
         initial-cart-position-m = 0.33\ninitial-cart-velocity-m-s = 0.1\n\
         [limits]\ncart-position-m = 0.3\n[controller.cart]\nkind = \"cascade\"\n",
    );
    for mode in ["inprocess", "lockstep"] {
        let (code, text, out) = run(
            &format!("soft-limit-{mode}"),
            &["--config", &file, "--mode", mode, "--duration", "20"],
        );
        assert_eq!(code, Some(0), "{mode}: {text}");
        let r = report(&out);
        let cart = &r["cart"];
        assert_eq!(r["ended_by"], "completed", "{mode}: {}", r["ended_detail"]);
        assert_eq!(cart["first_soft_limit_tick"], 0, "{mode}: {cart}");
        assert!(cart["soft_limit_ticks"].as_u64().unwrap() > 0, "{cart}");
        let largest = cart["max_abs_x3_m"].as_f64().unwrap();
        assert!(largest < 0.4, "{mode}: the cart reached {largest} m");
        let last = cart["final_x3_m"].as_f64().unwrap();
        assert!(last.abs() < 0.05, "{mode}: the cart ended at {last} m");
    }
}

#[test]
fn a_law_that_ignores_the_cart_is_refused_on_a_finite_track_naming_the_keys() {
    let dir = scratch("cart-blind-config");
    let file = config_file(&dir, "[plant]\ntrack-half-length-m = 0.4\n");
    let (code, text, _) = run("cart-blind", &["--config", &file, "--mode", "inprocess"]);
    assert_eq!(code, Some(2), "{text}");
    for key in [
        "controller.cart.kind",
        "plant.track-half-length-m",
        "controller.cart.allow-cart-blind",
    ] {
        assert!(text.contains(key), "the refusal names {key}: {text}");
    }
}
