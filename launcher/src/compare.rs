//! `afsmc compare RUN_DIR RUN_DIR…`: the tracking and u of several runs overlaid in one
//! PNG, and their metrics side by side with the paper's Table 1. Reads only what a run
//! folder holds (`report.json`, `telemetry.csv`), so runs of other builds compare too.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use plotters::style::RGBColor;

use crate::plots::{self, Panel, PlotError, Series, PALETTE};
use crate::record::PAPER_TABLE_1;
use crate::report_md::cell;

/// Why runs could not be compared.
#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    /// A run folder lacks a file, it cannot be read, or it is larger than such a file
    /// is read up to.
    #[error("{source} (is it a folder written by `afsmc run`?)")]
    Read {
        #[from]
        source: afsmc_common::bounded::BoundedReadError,
    },
    /// `report.json` is not JSON.
    #[error("{path} is not a report: {source}")]
    Json {
        path: String,
        #[source]
        source: serde_json::Error,
    },
    /// `telemetry.csv` lacks a column or has a line that does not parse.
    #[error("{path}: {detail}")]
    Csv { path: String, detail: String },
    /// Drawing the figure failed.
    #[error(transparent)]
    Plot(#[from] PlotError),
}

/// One run folder, as far as the comparison needs it (its last plant epoch).
#[derive(Clone, Debug)]
pub struct RunData {
    /// The folder's name.
    pub name: String,
    pub report: serde_json::Value,
    pub t: Vec<f64>,
    pub x1: Vec<f64>,
    pub xd: Vec<f64>,
    /// NaN where the controller did not answer.
    pub u: Vec<f64>,
}

impl RunData {
    fn text(&self, key: &str) -> String {
        self.report[key].as_str().unwrap_or("?").to_string()
    }

    /// "afsmc, profile liu, nominal".
    pub fn label(&self) -> String {
        format!(
            "{}: {}, profile {}, {}",
            self.name,
            self.text("controller"),
            self.text("profile"),
            self.text("scenario")
        )
    }
}

/// Reads `report.json` and `telemetry.csv` of a run folder.
pub fn load_run(dir: &Path) -> Result<RunData, CompareError> {
    use afsmc_common::bounded;
    use std::io::BufRead as _;
    let report_path = dir.join("report.json");
    let text = bounded::read_text(&report_path, "run report", bounded::REPORT_MAX_BYTES)?;
    let report: serde_json::Value =
        serde_json::from_str(&text).map_err(|source| CompareError::Json {
            path: report_path.display().to_string(),
            source,
        })?;
    let csv_file = dir.join("telemetry.csv");
    let csv_path = csv_file.display().to_string();
    // Read a line at a time: the rows kept are a fifth of the text.
    let mut csv = std::io::BufReader::new(bounded::open(
        &csv_file,
        "telemetry file",
        bounded::TELEMETRY_MAX_BYTES,
    )?);
    // A row is about 200 bytes; a line far longer is not one (a file of zeros, say).
    const LINE_MAX_BYTES: u64 = 64 << 10;
    let mut line = String::new();
    let mut next_line = |line: &mut String| -> Result<bool, CompareError> {
        line.clear();
        match std::io::Read::take(&mut csv, LINE_MAX_BYTES).read_line(line) {
            Ok(0) => Ok(false),
            Ok(_) if !line.ends_with('\n') && line.len() as u64 >= LINE_MAX_BYTES => {
                Err(CompareError::Csv {
                    path: csv_path.clone(),
                    detail: format!(
                        "a line of more than {} bytes: not a telemetry row",
                        LINE_MAX_BYTES
                    ),
                })
            }
            Ok(_) => {
                while line.ends_with('\n') || line.ends_with('\r') {
                    line.pop();
                }
                Ok(true)
            }
            Err(e) if e.kind() == std::io::ErrorKind::InvalidData => Err(CompareError::Csv {
                path: csv_path.clone(),
                detail: "not UTF-8 text".into(),
            }),
            Err(e) => Err(csv.get_ref().error(e).into()),
        }
    };
    next_line(&mut line)?;
    let header_line = std::mem::take(&mut line);
    let header: Vec<&str> = header_line.split(',').collect();
    let index = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| CompareError::Csv {
                path: csv_path.clone(),
                detail: format!("no column {name:?} in the header"),
            })
    };
    let [epoch_i, t_i, x1_i, xd_i, u_i] = [
        index("epoch")?,
        index("t")?,
        index("x1")?,
        index("xd")?,
        index("u")?,
    ];
    let mut rows: Vec<(u64, [f64; 4])> = Vec::new();
    let mut n = 0;
    while next_line(&mut line)? {
        n += 1;
        let fields: Vec<&str> = line.split(',').collect();
        let bad = |what: &str| CompareError::Csv {
            path: csv_path.clone(),
            detail: format!("line {}: {what}", n + 1),
        };
        let get = |i: usize| fields.get(i).copied().ok_or_else(|| bad("too few fields"));
        let num = |i: usize| -> Result<f64, CompareError> {
            let s = get(i)?;
            if s.is_empty() {
                Ok(f64::NAN)
            } else {
                s.parse()
                    .map_err(|_| bad(&format!("{s:?} is not a number")))
            }
        };
        let epoch: u64 = get(epoch_i)?
            .parse()
            .map_err(|_| bad("the epoch is not an integer"))?;
        rows.push((epoch, [num(t_i)?, num(x1_i)?, num(xd_i)?, num(u_i)?]));
    }
    let last_epoch = rows.last().map_or(0, |r| r.0);
    let mut run = RunData {
        name: dir
            .file_name()
            .map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into()),
        report,
        t: Vec::new(),
        x1: Vec::new(),
        xd: Vec::new(),
        u: Vec::new(),
    };
    for (_, [t, x1, xd, u]) in rows.into_iter().filter(|r| r.0 == last_epoch) {
        run.t.push(t);
        run.x1.push(x1);
        run.xd.push(xd);
        run.u.push(u);
    }
    Ok(run)
}

fn zip(t: &[f64], y: &[f64]) -> Vec<(f64, f64)> {
    t.iter().copied().zip(y.iter().copied()).collect()
}

/// Draws the overlay: tracking over the whole run and zoomed, u over the whole run and
/// zoomed; one colour per run, the first run's reference dashed.
pub fn plot_overlay(path: &Path, runs: &[RunData]) -> Result<(), PlotError> {
    let t_end = runs
        .iter()
        .filter_map(|r| r.t.last().copied())
        .fold(0.0, f64::max);
    let full = (0.0, t_end.max(1e-3));
    let zoom = plots::zoom_window(t_end);
    let mut tracking = Vec::new();
    let mut control = Vec::new();
    // The most chattering u is drawn first, so its band does not hide the smooth ones;
    // each run keeps its colour.
    let mut order: Vec<usize> = (0..runs.len()).collect();
    let variation = |r: &RunData| {
        r.report["tracking"]["u_total_variation_per_s"]
            .as_f64()
            .unwrap_or(0.0)
    };
    order.sort_by(|a, b| variation(&runs[*b]).total_cmp(&variation(&runs[*a])));
    for i in order {
        let run = &runs[i];
        let color = PALETTE[i % PALETTE.len()];
        tracking.push(Series::new(
            format!("x1 — {}", run.label()),
            color,
            zip(&run.t, &run.x1),
        ));
        // A chattering u is a band of thin lines; a smooth one reads better thicker.
        let width = if variation(run) > 100.0 { 1 } else { 2 };
        control.push(
            Series::new(format!("u — {}", run.label()), color, zip(&run.t, &run.u)).width(width),
        );
    }
    // Each reference once: the first run's in black, any run's that differs (the paper's
    // profile tracks 0.1·sin(πt), liu's 0.1·sin t) dashed in that run's colour.
    if let Some(first) = runs.first() {
        let same_as_first = |r: &RunData| {
            r.xd.len() == first.xd.len()
                && r.xd
                    .iter()
                    .zip(&first.xd)
                    .all(|(a, b)| (a - b).abs() <= 1e-12 || (a.is_nan() && b.is_nan()))
        };
        let all_same = runs.iter().all(same_as_first);
        tracking.push(
            Series::new(
                if all_same {
                    "xd, reference (the same in every run)".to_string()
                } else {
                    format!("xd, reference of {}", first.name)
                },
                RGBColor(0, 0, 0),
                zip(&first.t, &first.xd),
            )
            .dashed(),
        );
        for (i, run) in runs.iter().enumerate().skip(1) {
            if !same_as_first(run) {
                tracking.push(
                    Series::new(
                        format!("xd, reference of {}", run.name),
                        PALETTE[i % PALETTE.len()],
                        zip(&run.t, &run.xd),
                    )
                    .dashed()
                    .width(1),
                );
            }
        }
    }
    let zoom_note = if zoom == plots::PAPER_ZOOM_S {
        "zoom on 7.6–7.8 s (the paper's window)".to_string()
    } else {
        format!("zoom on {:.2}–{:.2} s", zoom.0, zoom.1)
    };
    let panel = |caption: String, y: &str, range, series: &Vec<Series>| Panel {
        caption,
        x_label: "t (s)".into(),
        y_label: y.into(),
        x_range: range,
        series: series.clone(),
        empty_note: "no data".into(),
        include_zero: false,
    };
    let panels = [
        panel("tracking, whole run".into(), "angle (rad)", full, &tracking),
        panel(
            format!("tracking, {zoom_note}"),
            "angle (rad)",
            zoom,
            &tracking,
        ),
        panel("control input u, whole run".into(), "u (N)", full, &control),
        panel(
            format!("control input u, {zoom_note}"),
            "u (N)",
            zoom,
            &control,
        ),
    ];
    let names: Vec<&str> = runs.iter().map(|r| r.name.as_str()).collect();
    plots::draw_panels(
        path,
        &format!("Comparison of {} runs: {}", runs.len(), names.join(" · ")),
        &panels,
    )
}

fn number(v: &serde_json::Value) -> Option<f64> {
    v.as_f64()
}

/// The runs' metrics side by side, then the ITSE of each against the paper's Table 1.
pub fn metrics_table(runs: &[RunData]) -> String {
    let rows: [(&str, &[&str]); 15] = [
        ("ITSE 0-10 s (rad²·s²)", &["tracking", "itse_10s"]),
        ("ITSE 0-20 s (rad²·s²)", &["tracking", "itse_20s"]),
        ("ISE 0-10 s (rad²·s)", &["tracking", "ise_10s"]),
        ("ISE 0-20 s (rad²·s)", &["tracking", "ise_20s"]),
        ("IAE 0-10 s (rad·s)", &["tracking", "iae_10s"]),
        ("IAE 0-20 s (rad·s)", &["tracking", "iae_20s"]),
        (
            "max |e| after 2 s (rad)",
            &["tracking", "max_abs_e_after_2s"],
        ),
        ("min ĝ (rad/(s²·N))", &["tracking", "min_g_hat"]),
        ("max |u| (N)", &["tracking", "max_abs_u"]),
        (
            "u total variation (N/s)",
            &["tracking", "u_total_variation_per_s"],
        ),
        (
            "u power share > 50 Hz",
            &["tracking", "u_power_share_above_50hz"],
        ),
        ("round trip p99 (µs)", &["timing", "round_trip_us", "p99"]),
        (
            "tick lateness p99 (µs)",
            &["timing", "tick_lateness_us", "p99"],
        ),
        ("deadline misses", &["timing", "deadline_misses"]),
        ("safe-state entries", &["faults", "safe_state_entries"]),
    ];
    let lookup = |run: &RunData, path: &[&str]| {
        let mut v = &run.report;
        for key in path {
            v = &v[*key];
        }
        number(v)
    };
    let width = runs
        .iter()
        .map(|r| r.name.chars().count())
        .max()
        .unwrap_or(0)
        .clamp(12, 40);
    let mut s = String::new();
    let _ = write!(s, "{:<28}", "metric");
    for run in runs {
        let _ = write!(s, " {:>width$}", run.name);
    }
    s.push('\n');
    for (key, label) in [
        ("controller", "controller"),
        ("profile", "profile"),
        ("scenario", "scenario"),
        ("mode", "mode"),
    ] {
        let _ = write!(s, "{label:<28}");
        for run in runs {
            let _ = write!(s, " {:>width$}", run.text(key));
        }
        s.push('\n');
    }
    for (label, path) in rows {
        let _ = write!(s, "{label:<28}");
        for run in runs {
            let v = lookup(run, path);
            let text = if path[0] == "tracking" {
                cell(v)
            } else if path.len() == 2 {
                // Counters.
                v.map_or_else(|| "—".into(), |v| format!("{v}"))
            } else {
                // Percentiles in µs.
                v.map_or_else(|| "—".into(), |v| format!("{v:.1}"))
            };
            let _ = write!(s, " {text:>width$}");
        }
        s.push('\n');
    }
    let _ = writeln!(
        s,
        "\nITSE against the paper's Table 1 (the paper does not state its horizon):"
    );
    for (name, itse) in PAPER_TABLE_1 {
        let _ = writeln!(s, "  {name:<26} {itse:>12.4e}");
    }
    for run in runs {
        let a = lookup(run, &["tracking", "itse_10s"]);
        let b = lookup(run, &["tracking", "itse_20s"]);
        let ratio = a.map_or_else(
            || "—".into(),
            |a| format!("{:.2}× the paper's AFSMC", a / PAPER_TABLE_1[0].1),
        );
        let _ = writeln!(
            s,
            "  {:<26} {:>12} (0-10 s, {ratio}) · {} (0-20 s)",
            run.name,
            cell(a),
            cell(b)
        );
    }
    s
}

/// Loads the runs, writes the overlay to `out_png`, returns the table to print.
pub fn compare(dirs: &[PathBuf], out_png: &Path) -> Result<String, CompareError> {
    let runs = dirs
        .iter()
        .map(|d| load_run(d))
        .collect::<Result<Vec<_>, _>>()?;
    plot_overlay(out_png, &runs)?;
    Ok(metrics_table(&runs))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_folder_whose_files_go_beyond_their_bounds_is_refused_naming_the_file() {
        let dir = std::env::temp_dir().join(format!("afsmc-compare-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let report = dir.join("report.json");
        let csv = dir.join("telemetry.csv");
        std::fs::write(&report, r#"{"controller": "afsmc"}"#).unwrap();
        std::fs::write(
            &csv,
            format!(
                "{}\n0,0,0,0.1,0,0,0.1,0,1,1,0,0,0,0,0,0\n",
                crate::record::CSV_HEADER
            ),
        )
        .unwrap();
        let run = load_run(&dir).unwrap();
        assert_eq!(run.t.len(), 1);
        // A sparse report beyond 16 MiB: refused by its size, not read.
        std::fs::File::create(&report)
            .unwrap()
            .set_len(afsmc_common::bounded::REPORT_MAX_BYTES + 1)
            .unwrap();
        let e = load_run(&dir).unwrap_err().to_string();
        assert!(e.contains("report.json") && e.contains("16 MiB"), "{e}");
        // A telemetry line that does not end (zeros): refused at 64 KiB, not read on.
        std::fs::write(&report, r#"{"controller": "afsmc"}"#).unwrap();
        std::fs::write(&csv, vec![0u8; 1 << 20]).unwrap();
        let e = load_run(&dir).unwrap_err().to_string();
        assert!(
            e.contains("telemetry.csv") && e.contains("not a telemetry row"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
