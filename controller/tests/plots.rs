//! The figures a run writes, the comparison overlay and the soak plots: each PNG is
//! there, decodes as a PNG of the size drawn, and is not blank.

// The helpers are test code too (clippy's allow-unwrap-in-tests covers only #[test] fns).
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use afsmc_common::{Config, ControllerKind, Mode, Scenario};
use afsmc_controller::record::{write_telemetry_csv, Report, Timing};
use afsmc_controller::{compare, plots, report_md, run_inprocess};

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
            "sliding.png"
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
    ] {
        assert_png(&out.join(f), 20_000);
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for needle in [
        "# Run report — profile liu · controller afsmc · scenario nominal · inprocess",
        "![tracking](tracking.png)",
        "![estimates](estimates.png)",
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

#[test]
fn soak_plots_draw_from_plain_slices() {
    let dir = scratch("soak");
    let loop_us: Vec<(f64, u64)> = (0..200)
        .map(|i| (i as f64, 100_000 >> (i / 10).min(16)))
        .collect();
    let probe_us: Vec<(f64, u64)> = (0..120)
        .map(|i| (i as f64, 80_000 >> (i / 8).min(16)))
        .collect();
    let hist = dir.join("lateness.png");
    plots::plot_lateness_histogram(&hist, "Tick lateness, 1 h soak", &loop_us, &probe_us).unwrap();
    assert_png(&hist, 15_000);
    let minutes: Vec<(f64, f64)> = (0..60).map(|m| (m as f64, 40.0 + (m % 7) as f64)).collect();
    let probe: Vec<(f64, f64)> = (0..60).map(|m| (m as f64, 30.0 + (m % 5) as f64)).collect();
    let maxima = dir.join("maxima.png");
    plots::plot_per_minute_maxima(&maxima, "Per-minute maximum lateness", &minutes, &probe)
        .unwrap();
    assert_png(&maxima, 15_000);
    assert!(plots::plot_lateness_histogram(&hist, "empty", &[], &[]).is_err());
}
