//! Every value `config check` accepts is one a run survives. Generated from the schema:
//! every numeric key of the configuration (walked from the defaults, so a new key is
//! covered the day it is added) is set, alone, to NaN, ±inf, −1, 0, 1e308 and its type's
//! largest value, in a file layered as a user's would be. Each case must either be refused
//! (what `afsmc config check` reports with exit 2) or run in process to its end, with its
//! report's metrics and its figures written, within a bound.
//!
//! The keys that reach the actuator (`afsmc_config::validate::ACTUATOR_KEYS`) are also
//! tried just inside and just beyond u-max, on both sides, and at ±1e9; every accepted case
//! of every key must keep each value the controller applies on its own (safe-u) within
//! u-max and the plant's actuator limit, and its run's command within ±u-max when saturation
//! is on and its applied u within the plant's limit when one is set.

// The helpers are test code too (clippy's allow-unwrap-in-tests covers only #[test] fns).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use afsmc_config::validate::ACTUATOR_KEYS;
use afsmc_config::{Config, ConfigFile};
use afsmc_launcher::record::{Report, Timing};
use afsmc_launcher::{plots, run_inprocess};

/// Every numeric leaf of the default configuration: its key path and whether it is an
/// integer in TOML.
fn numeric_keys() -> Vec<(Vec<String>, bool)> {
    fn walk(path: &mut Vec<String>, value: &toml::Value, out: &mut Vec<(Vec<String>, bool)>) {
        match value {
            toml::Value::Float(_) => out.push((path.clone(), false)),
            toml::Value::Integer(_) => out.push((path.clone(), true)),
            toml::Value::Table(t) => {
                for (k, v) in t {
                    path.push(k.clone());
                    walk(path, v, out);
                    path.pop();
                }
            }
            _ => {}
        }
    }
    let mut out = Vec::new();
    walk(
        &mut Vec::new(),
        &toml::Value::try_from(Config::default()).unwrap(),
        &mut out,
    );
    out
}

/// Whether `key` (dotted) names a value of `table`.
fn lookup(table: &toml::Table, key: &str) -> bool {
    let mut parts = key.split('.');
    let Some(first) = parts.next() else {
        return false;
    };
    let mut value = table.get(first);
    for p in parts {
        value = value.and_then(|v| v.as_table()).and_then(|t| t.get(p));
    }
    value.is_some()
}

/// A TOML file setting `path` to `value` (and a short run, unless `path` is the duration).
fn file_with(path: &[String], value: &str) -> String {
    let (table, key) = path.split_at(path.len() - 1);
    let mut text = String::new();
    if path != ["run", "duration-s"] {
        text.push_str("[run]\nduration-s = 0.2\n");
    }
    if table.is_empty() {
        text.push_str(&format!("{} = {value}\n", key[0]));
    } else {
        text.push_str(&format!("[{}]\n{} = {value}\n", table.join("."), key[0]));
    }
    text
}

#[test]
fn every_numeric_key_at_every_extreme_is_refused_or_runs_to_its_end() {
    let floats = [
        "nan",
        "inf",
        "-inf",
        "-1.0",
        "0.0",
        "1e308",
        "1.7976931348623157e308",
    ];
    let integers = ["-1", "0", "9223372036854775807"];
    // Around the default u-max (50 N), on both sides, and the 1e9.
    let u_max = Config::default().controller.afsmc.u_max;
    let around_u_max: Vec<String> = [u_max, u_max * 1.02, 1e9]
        .into_iter()
        .flat_map(|v| [format!("{v:?}"), format!("{:?}", -v)])
        .collect();
    let keys = numeric_keys();
    let schema = toml::Table::try_from(Config::default()).unwrap();
    for (key, _) in ACTUATOR_KEYS {
        assert!(
            lookup(&schema, key),
            "{key}: an actuator key that is not in the schema"
        );
    }
    let out_dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("every-value");
    let _ = std::fs::remove_dir_all(&out_dir);
    std::fs::create_dir_all(&out_dir).unwrap();
    let (mut refused, mut ran) = (0, 0);
    let mut slowest = (Duration::ZERO, String::new());
    let mut actuator_cases = 0;
    for (path, integer) in keys {
        let key = path.join(".");
        let reaches_the_actuator = ACTUATOR_KEYS.iter().any(|(k, _)| *k == key);
        let mut values: Vec<&str> = if integer {
            integers.to_vec()
        } else {
            floats.to_vec()
        };
        if reaches_the_actuator && !integer {
            values.extend(around_u_max.iter().map(String::as_str));
        }
        for value in values {
            let case = format!("{} = {value}", path.join("."));
            let file = ConfigFile {
                origin: case.clone(),
                text: file_with(&path, value),
            };
            let config = match Config::layered(None, Some(&file)) {
                Ok(c) => c,
                Err(_) => {
                    refused += 1;
                    continue;
                }
            };
            if config.validate().is_err() {
                refused += 1;
                continue;
            }
            // Accepted: what the controller applies on its own is within the actuator.
            let (bound, _) = config.own_output_bound();
            let a = &config.controller.afsmc;
            let plant_limit = config.plant.actuator_u_max;
            assert!(
                config.controller.safe_u.abs() <= a.u_max
                    && (plant_limit <= 0.0 || config.controller.safe_u.abs() <= plant_limit)
                    && config.controller.safe_u.abs() <= bound,
                "{case}: accepted with safe-u = {} beyond the actuator (u-max {}, plant {})",
                config.controller.safe_u,
                a.u_max,
                plant_limit
            );
            if reaches_the_actuator {
                actuator_cases += 1;
            }
            // The run, its report and its figures must come to an end.
            let start = Instant::now();
            let outcome = run_inprocess(&config, &AtomicBool::new(false))
                .unwrap_or_else(|e| panic!("{case}: accepted, then the law failed: {e}"));
            for row in &outcome.rows {
                let u = row.controller.map_or(f64::NAN, |c| c.u);
                if a.saturation && u.is_finite() {
                    assert!(u.abs() <= a.u_max, "{case}: tick {}: u = {u}", row.k);
                }
                if plant_limit > 0.0 {
                    assert!(
                        row.u_applied.abs() <= plant_limit,
                        "{case}: tick {}: applied u = {}",
                        row.k,
                        row.u_applied
                    );
                }
            }
            let report = Report::new(
                &config,
                &outcome.rows,
                Timing::default(),
                outcome.faults.clone(),
                false,
            );
            let dir = out_dir.join(format!("case-{ran}"));
            std::fs::create_dir_all(&dir).unwrap();
            plots::write_run_plots(&dir, &report, &outcome.rows)
                .unwrap_or_else(|e| panic!("{case}: figures: {e}"));
            let _ = std::fs::remove_dir_all(&dir);
            let took = start.elapsed();
            if took > slowest.0 {
                slowest = (took, case.clone());
            }
            // A bound against a hang (a 0.2 s run and its figures take well under a second).
            assert!(took < Duration::from_secs(60), "{case}: took {took:?}");
            ran += 1;
        }
    }
    println!(
        "{} cases: {refused} refused, {ran} ran to their end ({actuator_cases} of them set a \
         key that reaches the actuator); slowest {:?} ({})",
        refused + ran,
        slowest.0,
        slowest.1
    );
    assert!(refused > 0 && ran > 0 && actuator_cases > 0);
}
