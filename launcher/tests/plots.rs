//! The figures a run writes, the comparison overlay and the soak plots: each PNG is
//! there, decodes as a PNG of the size drawn, and is not blank.

// The helpers are test code too (clippy's allow-unwrap-in-tests covers only #[test] fns).
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use afsmc_config::{Config, ControllerKind, Mode, Scenario};
use afsmc_launcher::record::{write_telemetry_csv, Report, Timing};
use afsmc_launcher::{compare, plots, report_md, run_inprocess};

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("plots-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A PNG of more than `min_bytes` (a blank 1400-pixel-wide PNG compresses to a few kB).
fn assert_png(path: &Path, min_bytes: u64) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        bytes.starts_with(b"\x89PNG\r\n\x1a\n"),
        "{} is not a PNG",
        path.display()
    );
    assert!(
        bytes.len() as u64 > min_bytes,
        "{} is only {} bytes",
        path.display(),
        bytes.len()
    );
}

/// A whole run folder as `afsmc run` leaves it, for `kind`, `seconds` long.
fn run_folder(name: &str, kind: ControllerKind, seconds: f64) -> PathBuf {
    let mut config = Config::layered(Some("liu"), None).unwrap();
    config.apply_scenario(Scenario::Nominal);
    config.controller.kind = kind;
    config.run.duration_s = seconds;
    config.run.mode = Mode::Inprocess;
    config.validate().unwrap();
    let outcome = run_inprocess(&config, &AtomicBool::new(false)).unwrap();
    let out = scratch(name);
    write_telemetry_csv(&out.join("telemetry.csv"), &outcome.rows).unwrap();
    let report = Report::new(
        &config,
        &outcome.rows,
        Timing::default(),
        outcome.faults,
        false,
    );
    report.write(&out.join("report.json")).unwrap();
    // Drawn once directly, so a missing font fails here with what to install.
    plots::write_run_plots(&out, &report, &outcome.rows).unwrap_or_else(|e| panic!("{e}"));
    let written = report_md::write_run_outputs(&out, &config, &report, &outcome.rows);
    assert_eq!(
        written
            .figures
            .iter()
            .map(|f| f.file.as_str())
            .collect::<Vec<_>>(),
        [
            "tracking.png",
            "control.png",
            "estimates.png",
            "sliding.png",
            "cart.png"
        ]
    );
    assert!(written.recording.is_some() && written.report_md.is_some());
    out
}

#[test]
fn a_run_writes_its_figures_recording_and_readable_report() {
    let out = run_folder("afsmc", ControllerKind::Afsmc, 8.0);
    for f in [
        "tracking.png",
        "control.png",
        "estimates.png",
        "sliding.png",
        "cart.png",
    ] {
        assert_png(&out.join(f), 20_000);
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for needle in [
        "# Run report — profile liu · controller afsmc · scenario nominal · inprocess",
        "![tracking](tracking.png)",
        "![estimates](estimates.png)",
        "![cart](cart.png)",
        "| ITSE ∫t·e² dt (rad²·s²) |",
        "| AFSMC (paper) | 4.5870e-4 |",
        "[`recording.mcap`](recording.mcap)",
    ] {
        assert!(md.contains(needle), "report.md lacks {needle:?}");
    }
}

#[test]
fn compare_overlays_runs_and_prints_them_beside_table_1() {
    let a = run_folder("cmp-afsmc", ControllerKind::Afsmc, 1.0);
    let b = run_folder("cmp-smc", ControllerKind::Smc, 1.0);
    let png = scratch("cmp").join("compare.png");
    let table = compare::compare(&[a, b], &png).unwrap();
    assert_png(&png, 20_000);
    for needle in [
        "plots-cmp-afsmc",
        "plots-cmp-smc",
        "ITSE 0-10 s",
        "AFSMC (paper)",
        "MRC + type-2 fuzzy",
    ] {
        assert!(
            table.contains(needle),
            "the table lacks {needle:?}:\n{table}"
        );
    }
    let missing = compare::compare(&[scratch("cmp-empty")], &png).unwrap_err();
    assert!(missing.to_string().contains("report.json"), "{missing}");
}

/// A soak's series as `soak.json` holds them: log buckets 25 % apart, a peak near
/// 30 µs, a tail to 100 ms; 10.5 minutes.
fn soak_series() -> plots::SoakSeries {
    let buckets = |peak: f64, scale: f64| -> Vec<(f64, u64)> {
        (0..60)
            .map(|i| plots::SOAK_BUCKET_RATIO.powi(i))
            .map(|upper| {
                let distance = (upper / peak).ln().abs();
                (upper, (scale * (-2.0 * distance).exp()) as u64)
            })
            .filter(|(_, c)| *c > 0)
            .collect()
    };
    plots::SoakSeries {
        label: "10 min 30 s soak at 1000 Hz, no load, SCHED_OTHER (normal)".into(),
        loop_histogram_us: buckets(32.0, 200_000.0),
        probe_histogram_us: buckets(28.0, 250_000.0),
        loop_per_minute_max_us: (0..11)
            .map(|m| 100.0 * (1.0 + (m % 4) as f64 * 30.0))
            .collect(),
        probe_per_minute_max_us: (0..11)
            .map(|m| 80.0 * (1.0 + (m % 4) as f64 * 30.0))
            .collect(),
        duration_s: 630.0,
        period_us: 1000.0,
        lateness_p99_budget_us: 200.0,
    }
}

#[test]
fn a_soak_writes_its_histogram_and_per_minute_maxima() {
    let dir = scratch("soak");
    let figures = plots::write_soak_plots(&dir, &soak_series()).unwrap();
    assert_eq!(
        figures.iter().map(|f| f.file.as_str()).collect::<Vec<_>>(),
        ["lateness-histogram.png", "lateness-per-minute.png"]
    );
    for f in &figures {
        assert_png(&dir.join(&f.file), 15_000);
    }
    let md = report_md::figures_section(&figures);
    assert!(
        md.contains("![lateness-histogram](lateness-histogram.png)"),
        "{md}"
    );
    let empty = plots::SoakSeries::default();
    assert!(plots::write_soak_plots(&dir, &empty).is_err());
}
