//! The real binaries as separate processes: lockstep over iceoryx2 is the same
//! computation as in-process, bit for bit; realtime is too, up to its first miss.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use integration_tests::{
    assert_nothing_left, instance, report, run_afsmc, scratch, telemetry_lines,
};

const BOUND: Duration = Duration::from_secs(300);

fn run(
    name: &str,
    profile: &str,
    mode: &str,
    duration: &str,
    extra: &[&str],
) -> (std::path::PathBuf, String) {
    let dir = scratch(name);
    let inst = instance(name);
    let out = dir.to_str().unwrap().to_string();
    let mut args = vec![
        "run",
        "--profile",
        profile,
        "--mode",
        mode,
        "--duration",
        duration,
        "--instance",
        &inst,
        "--out",
        &out,
    ];
    args.extend_from_slice(extra);
    let (status, text) = run_afsmc(&args, &inst, BOUND);
    assert!(status.success(), "afsmc {args:?} failed: {status}\n{text}");
    assert_nothing_left(&inst);
    (dir, text)
}

/// ∫ t·e² dt over [0, horizon] by the trapezoid rule, from the CSV alone.
fn itse_from_csv(lines: &[String], horizon_ticks: usize) -> f64 {
    let header: Vec<&str> = lines[0].split(',').collect();
    let (ti, ei) = (
        header.iter().position(|h| *h == "t").unwrap(),
        header.iter().position(|h| *h == "e").unwrap(),
    );
    let values: Vec<f64> = lines[1..=horizon_ticks + 1]
        .iter()
        .map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            let (t, e): (f64, f64) = (c[ti].parse().unwrap(), c[ei].parse().unwrap());
            t * e * e
        })
        .collect();
    values.windows(2).map(|w| 0.0005 * (w[0] + w[1])).sum()
}

#[test]
fn inprocess_reports_follow_the_spec_for_both_profiles() {
    for profile in ["paper", "liu"] {
        let (dir, _) = run(
            &format!("inproc-{profile}"),
            profile,
            "inprocess",
            "20",
            &[],
        );
        let r = report(&dir);
        assert_eq!(r["schema"], "afsmc-report/4");
        assert_eq!(r["complete"], true);
        assert_eq!(r["profile"], profile);
        assert_eq!(r["ticks"], 20001, "the ticks that ran, k = 0..=N");
        assert_eq!(r["configured_ticks"], 20001);
        assert_eq!(r["ended_by"], "completed");
        assert_eq!(
            r["timing"]["round_trip_us"],
            serde_json::Value::Null,
            "no timing in-process"
        );
        let lines = telemetry_lines(&dir);
        assert_eq!(
            lines[0],
            "epoch,k,t,x1,x2,xd,e,s,u,u_applied,f_hat,g_hat,h_hat,f,g,flags"
        );
        assert_eq!(lines.len(), 20002, "N + 1 rows and the header");
        for (key, ticks) in [("itse_10s", 10_000), ("itse_20s", 20_000)] {
            let reported = r["tracking"][key].as_f64().unwrap();
            let recomputed = itse_from_csv(&lines, ticks);
            assert!(
                (reported - recomputed).abs() <= 1e-12 * reported.abs().max(1e-300),
                "{profile} {key}: {reported} vs {recomputed}"
            );
        }
        for key in [
            "ise_10s",
            "iae_20s",
            "max_abs_e_after_2s",
            "min_g_hat",
            "max_abs_u",
            "u_total_variation_per_s",
            "u_power_share_above_50hz",
        ] {
            assert!(
                r["tracking"][key].as_f64().is_some_and(f64::is_finite),
                "{profile}: {key} = {}",
                r["tracking"][key]
            );
        }
    }
}

/// The encoder scenario over the wire: the plant sends the quantised angle and no rate,
/// the controller daemon estimates the rate with the nominal observer, and every row is
/// the in-process run's, bit for bit.
#[test]
fn the_encoder_scenario_in_lockstep_equals_inprocess_bit_for_bit() {
    let args = ["--scenario", "encoder"];
    let (a, _) = run("enc-inproc", "tuned", "inprocess", "5", &args);
    let (b, _) = run("enc-lock", "tuned", "lockstep", "5", &args);
    let (la, lb) = (telemetry_lines(&a), telemetry_lines(&b));
    assert_eq!(la.len(), lb.len(), "row counts differ");
    if let Some(i) = (0..la.len()).find(|&i| la[i] != lb[i]) {
        panic!(
            "first difference at line {i}:\n in-process {}\n lockstep   {}",
            la[i], lb[i]
        );
    }
    let (ra, rb) = (report(&a), report(&b));
    assert_eq!(ra["tracking"], rb["tracking"], "metrics differ");
    assert_eq!(rb["ended_by"], "completed", "{rb}");
    let config = std::fs::read_to_string(b.join("config.toml")).unwrap();
    assert!(config.contains("kind = \"nominal\""), "{config}");
    assert!(config.contains("rate-measured = false"), "{config}");
}

#[test]
fn a_short_run_reports_null_for_the_20s_metrics() {
    let (dir, _) = run("short", "liu", "inprocess", "10", &[]);
    let r = report(&dir);
    assert!(r["tracking"]["itse_10s"].is_f64());
    assert!(r["tracking"]["itse_20s"].is_null());
}

#[test]
fn lockstep_telemetry_equals_inprocess_bit_for_bit() {
    for profile in ["paper", "liu"] {
        let (a, _) = run(
            &format!("eq-inproc-{profile}"),
            profile,
            "inprocess",
            "20",
            &[],
        );
        let (b, _) = run(
            &format!("eq-lock-{profile}"),
            profile,
            "lockstep",
            "20",
            &[],
        );
        let (la, lb) = (telemetry_lines(&a), telemetry_lines(&b));
        assert_eq!(la.len(), lb.len(), "{profile}: row counts differ");
        if let Some(i) = (0..la.len()).find(|&i| la[i] != lb[i]) {
            panic!(
                "{profile}: first difference at line {i}:\n in-process {}\n lockstep   {}",
                la[i], lb[i]
            );
        }
        let (ra, rb) = (report(&a), report(&b));
        assert_eq!(ra["tracking"], rb["tracking"], "{profile}: metrics differ");
        // The warm-up ran before tick 0, every exchange answered, and changed nothing.
        assert_eq!(rb["timing"]["warmup"]["exchanges"], 20, "{}", rb["timing"]);
        assert_eq!(rb["timing"]["warmup"]["answered"], 20, "{}", rb["timing"]);
        assert_eq!(ra["timing"]["warmup"], serde_json::Value::Null);
        assert_eq!(rb["timing"]["deadline_misses"], 0);
        assert!(rb["timing"]["round_trip_us"]["count"].as_u64().unwrap() >= 20000);
    }
}

#[test]
fn lockstep_equals_inprocess_with_noise_and_one_tick_of_delay() {
    let dir = scratch("eq-noisy-config");
    let file = dir.join("delay.toml");
    std::fs::write(&file, "[timing]\ndelay-ticks = 1\n").unwrap();
    let file = file.to_str().unwrap();
    let (a, _) = run(
        "eq-noisy-inproc",
        "liu",
        "inprocess",
        "5",
        &["--scenario", "noisy", "--config", file],
    );
    let (b, _) = run(
        "eq-noisy-lock",
        "liu",
        "lockstep",
        "5",
        &["--scenario", "noisy", "--config", file],
    );
    let (la, lb) = (telemetry_lines(&a), telemetry_lines(&b));
    assert_eq!(la, lb);
    // With one tick of delay the plant applies the previous answer: u_applied(k) = u(k−1).
    let row = |l: &str| l.split(',').map(str::to_owned).collect::<Vec<_>>();
    let (r1, r2) = (row(&la[2]), row(&la[3]));
    assert_eq!(r2[9], r1[8], "u_applied at k = 2 is u at k = 1");
}

#[test]
fn realtime_equals_lockstep_up_to_the_first_reported_miss() {
    let (lock, _) = run("rt-lock", "liu", "lockstep", "3", &[]);
    let (rt, _) = run("rt-rt", "liu", "realtime", "3", &[]);
    let (ll, lr) = (telemetry_lines(&lock), telemetry_lines(&rt));
    assert_eq!(ll.len(), lr.len(), "every tick has a row, missed or not");
    let r = report(&rt);
    // The plant announced its end: the silence after it is no safe state. A safe-state
    // entry in a report always means a real loss of the plant: on a loaded machine a
    // stall longer than the watchdog (5 ms) mid-run is one, and it shows as misses; an
    // entry at the last tick would be the end taken for a loss.
    let entries = r["faults"]["safe_state_entries"].as_u64().unwrap();
    if entries > 0 {
        let at: Vec<u64> = r["faults"]["events"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|e| e["kind"] == "safe-state")
            .filter_map(|e| e["tick"].as_u64())
            .collect();
        assert!(
            r["timing"]["deadline_misses"].as_u64().unwrap() > 0 && at.iter().all(|&k| k < 3000),
            "safe-state entries at ticks {at:?} without a stall mid-run: {}",
            r["faults"]
        );
        eprintln!("a stall mid-run put the controller in its safe state at ticks {at:?}");
    }
    assert_eq!(r["ended_by"], "completed");
    // The warm-up's own record: 20 exchanges before tick 0 (answered in time or not: a
    // loaded machine may make one late, which is what the warm-up is there to absorb).
    let warmup = &r["timing"]["warmup"];
    assert_eq!(warmup["exchanges"], 20, "{warmup}");
    assert!(warmup["answered"].as_u64() <= Some(20), "{warmup}");
    let first_miss = r["timing"]["first_miss_ticks"]
        .as_array()
        .unwrap()
        .first()
        .and_then(|v| v.as_u64());
    let misses = r["timing"]["deadline_misses"].as_u64().unwrap();
    assert_eq!(first_miss.is_some(), misses > 0);
    let first_difference = (1..ll.len())
        .find(|&i| ll[i] != lr[i])
        .map(|i| (i - 1) as u64);
    match (first_difference, first_miss) {
        (None, _) => {}
        (Some(k), Some(m)) => assert!(
            k >= m,
            "tick {k} differs before the first reported miss {m}"
        ),
        (Some(k), None) => panic!("tick {k} differs but the report names no miss"),
    }
    // Every tick is accounted for: on time or missed.
    assert_eq!(
        r["timing"]["round_trip_us"]["count"].as_u64().unwrap() + misses,
        3001,
        "{}",
        r["timing"]
    );
    // The lateness histogram holds every tick the plant ran, the skipped ones aside.
    assert_eq!(
        r["timing"]["tick_lateness_us"]["count"].as_u64().unwrap()
            + r["timing"]["overruns"].as_u64().unwrap(),
        3001,
        "{}",
        r["timing"]
    );
}
