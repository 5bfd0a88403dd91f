//! `report.md`: the run report for a person, next to `report.json` — what ran, the
//! figures, the metrics table against the paper's Table 1, timing and faults — and
//! [`write_run_outputs`], which writes it with the plots and the MCAP recording.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use afsmc_config::Config;

use crate::plots::{self, Figure};
use crate::record::{Report, Row, Stats, PAPER_TABLE_1};
use crate::recording;

/// Four significant digits: plain between 0.01 and 10⁴ (1.162, 1372), else
/// scientific (7.0886e-5), so small errors and large variations both read at a glance.
pub(crate) fn cell(v: Option<f64>) -> String {
    v.map_or_else(
        || "—".to_string(),
        |v| {
            if v == 0.0 || (1e-2..1e4).contains(&v.abs()) {
                let decimals = if v == 0.0 {
                    0
                } else {
                    (3.0 - v.abs().log10().floor()).max(0.0) as usize
                };
                format!("{v:.decimals$}")
            } else {
                format!("{v:.4e}")
            }
        },
    )
}

/// A link to one of the project's own documents: to the file in the source tree this
/// binary was built from, while it exists there, else the document's name.
fn doc_link(doc: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../docs")
        .join(doc);
    match path.canonicalize() {
        Ok(abs) => format!("[docs/{doc}]({})", abs.display()),
        Err(_) => format!("docs/{doc} (in the afsmc-rt repository)"),
    }
}

fn stats_row(out: &mut String, name: &str, s: &Option<Stats>) {
    if let Some(s) = s {
        let _ = writeln!(
            out,
            "| {name} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
            s.count, s.min, s.mean, s.p50, s.p90, s.p99, s.p999, s.max
        );
    }
}

/// A "## Figures" section embedding `figures` by their file names, each with its
/// caption; empty when there are none. `report.md` and `soak.md` both use it.
pub fn figures_section(figures: &[Figure]) -> String {
    let mut md = String::new();
    if !figures.is_empty() {
        let _ = writeln!(md, "## Figures\n");
        for f in figures {
            let alt = f.file.trim_end_matches(".png");
            let _ = writeln!(md, "![{alt}]({})\n\n*{}*\n", f.file, f.caption);
        }
    }
    md
}

/// Rows of the operator's table in report.md; report.json lists the rest.
const OPERATOR_ROWS: usize = 100;

/// The "## Operator" section: what the operator changed and commanded, tick by tick,
/// and where the configuration in force at the end is.
pub fn operator_section(report: &Report) -> String {
    let op = &report.operator;
    let mut md = String::new();
    let _ = writeln!(md, "\n## Operator\n");
    let end_file = |md: &mut String, changed: bool| {
        let _ = match (&op.config_at_end, changed) {
            (Some(f), true) => writeln!(
                md,
                "The configuration in force at the end is [`{f}`]({f}): `config.toml` with the \
                 changes above (the `[[schedule]]` is kept as it was)."
            ),
            (Some(f), false) => writeln!(
                md,
                "The configuration in force at the end, [`{f}`]({f}), is `config.toml`."
            ),
            (None, _) if report.complete => writeln!(
                md,
                "The configuration in force at the end could not be written (see the log)."
            ),
            (None, _) => Ok(()),
        };
    };
    if op.event_count == 0 {
        let _ = writeln!(
            md,
            "No changes and no commands: nothing was set by `afsmc set` or `[[schedule]]`, and \
             no `afsmc stop`, `estop` or `resume` was taken.\n"
        );
        end_file(&mut md, false);
        return md;
    }
    let _ = writeln!(
        md,
        "Each change and command at the tick it took effect (the row of `telemetry.csv` \
         flagged OPERATOR). Latency: from the command sent to that tick's boundary.\n"
    );
    let _ = writeln!(
        md,
        "| tick | t (s) | key or command | old → new | by | latency (ms) |\n|---:|---:|---|---|---|---:|"
    );
    let epochs = op.events.iter().any(|e| e.epoch > 0);
    for e in op.events.iter().take(OPERATOR_ROWS) {
        let tick = if epochs {
            format!("{} (epoch {})", e.tick, e.epoch)
        } else {
            e.tick.to_string()
        };
        let change = match (e.old, e.new) {
            (Some(old), Some(new)) => format!("{old} → {new}"),
            _ => "—".to_string(),
        };
        let latency = if e.by_pid == 0 {
            "— (scheduled)".to_string()
        } else {
            format!("{:.3}", e.latency_ns as f64 / 1e6)
        };
        let key = if e.kind == "set" {
            format!("`{}`", e.key)
        } else {
            format!("**{}**", e.kind)
        };
        let _ = writeln!(
            md,
            "| {tick} | {:.3} | {key} | {change} | {} | {latency} |",
            e.t_s, e.by
        );
    }
    md.push('\n');
    let listed = op.events.len().min(OPERATOR_ROWS) as u64;
    if op.event_count > listed {
        let _ = writeln!(
            md,
            "The first {listed} of {} events are shown; `report.json` lists {} of them.\n",
            op.event_count,
            op.events.len()
        );
    }
    if op.estop_ticks > 0 {
        let _ = writeln!(
            md,
            "{} ticks were held in the safe state by `afsmc estop` (rows flagged ESTOP: \
             u = `controller.safe-u`, the adaptation frozen).\n",
            op.estop_ticks
        );
    }
    end_file(&mut md, op.events.iter().any(|e| e.kind == "set"));
    md
}

/// Markdown text of the report; `figures` are embedded by their file names.
pub fn render(report: &Report, figures: &[Figure], files: &[String]) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "# Run report — {}\n", plots::run_label(report));
    let _ = writeln!(md, "| | |\n|---|---|");
    let _ = writeln!(
        md,
        "| afsmc | {} (wire version {}, schema `{}`) |",
        report.version, report.wire_version, report.schema
    );
    let _ = writeln!(md, "| profile | `{}` |", report.profile);
    let _ = writeln!(md, "| scenario | `{}` |", report.scenario);
    let _ = writeln!(md, "| controller | `{}` |", report.controller);
    let _ = writeln!(md, "| mode | `{}` |", report.mode);
    let _ = writeln!(
        md,
        "| length | {} s: {} of the {} ticks k = 0..{} ran, of {} ms |",
        report.duration_s,
        report.ticks,
        report.configured_ticks,
        report.configured_ticks.saturating_sub(1),
        report.period_ns as f64 / 1e6
    );
    let _ = writeln!(md, "| seed | {} |", report.seed);
    let _ = writeln!(
        md,
        "| ended by | {} |",
        if report.interrupted {
            format!("**{}**: {}", report.ended_by, report.ended_detail)
        } else {
            format!("{}: {}", report.ended_by, report.ended_detail)
        }
    );
    let _ = writeln!(
        md,
        "| θ at the start | {} |",
        report.theta_resumed_from.as_deref().map_or_else(
            || "the profile's (no checkpoint)".to_string(),
            |f| format!("**resumed** from the checkpoint `{f}`")
        )
    );
    let _ = writeln!(
        md,
        "| complete | {} |\n",
        match &report.recording_failure {
            Some(why) => format!(
                "**no**: {} of {} rows recorded; {}",
                report.recorded_ticks,
                report.configured_ticks,
                why.replace('|', "\\|")
            ),
            None if !report.complete => "**no**".to_string(),
            None => format!("yes, {} rows", report.recorded_ticks),
        }
    );

    md.push_str(&figures_section(figures));

    let t = &report.tracking;
    let _ = writeln!(md, "## Tracking and chattering\n");
    let _ = writeln!(
        md,
        "Metrics as {} defines them, on the true state.\n",
        doc_link("control-problem.md")
    );
    let _ = writeln!(md, "| metric | 0–10 s | 0–20 s |\n|---|---:|---:|");
    for (name, a, b) in [
        ("ITSE ∫t·e² dt (rad²·s²)", t.itse_10s, t.itse_20s),
        ("ISE ∫e² dt (rad²·s)", t.ise_10s, t.ise_20s),
        ("IAE ∫\\|e\\| dt (rad·s)", t.iae_10s, t.iae_20s),
    ] {
        let why = |v: Option<f64>, horizon: f64| match v {
            Some(_) => cell(v),
            None => match crate::record::missing_horizon_reason(report, horizon) {
                "run < 10 s" => "— (the run is shorter than 10 s)".to_string(),
                "run < 20 s" => "— (the run is shorter than 20 s)".to_string(),
                "ended < 10 s" => "— (the run ended before 10 s)".to_string(),
                _ => "— (the run ended before 20 s)".to_string(),
            },
        };
        let _ = writeln!(md, "| {name} | {} | {} |", why(a, 10.0), why(b, 20.0));
    }
    let _ = writeln!(md, "\n| metric | value |\n|---|---:|");
    for (name, v) in [
        ("max \\|e\\| after 2 s (rad)", t.max_abs_e_after_2s),
        ("min ĝ (rad/(s²·N))", t.min_g_hat),
        ("max \\|u\\| (N)", t.max_abs_u),
        ("u total variation per s (N/s)", t.u_total_variation_per_s),
        ("u power share above 50 Hz", t.u_power_share_above_50hz),
    ] {
        let _ = writeln!(md, "| {name} | {} |", cell(v));
    }

    let _ = writeln!(md, "\n## Against the paper's Table 1\n");
    let _ = writeln!(
        md,
        "The paper prints ITSE without its horizon; this run's ITSE is given over 10 s and 20 s.\n"
    );
    let _ = writeln!(md, "| controller | ITSE |\n|---|---:|");
    let _ = writeln!(
        md,
        "| **this run** ({}), 0–10 s | {} |",
        report.controller,
        cell(t.itse_10s)
    );
    let _ = writeln!(
        md,
        "| **this run** ({}), 0–20 s | {} |",
        report.controller,
        cell(t.itse_20s)
    );
    for (name, itse) in PAPER_TABLE_1 {
        let _ = writeln!(md, "| {name} | {itse:.4e} |");
    }

    md.push_str(&operator_section(report));

    let tm = &report.timing;
    let _ = writeln!(md, "\n## Timing\n");
    let any_stats = [
        &tm.tick_lateness_us,
        &tm.period_error_us,
        &tm.round_trip_us,
        &tm.state_age_us,
        &tm.compute_ns,
        &tm.probe_lateness_us,
    ]
    .iter()
    .any(|s| s.is_some());
    if any_stats {
        let _ = writeln!(
            md,
            "| quantity | count | min | mean | p50 | p90 | p99 | p99.9 | max |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|"
        );
        stats_row(&mut md, "tick lateness (µs)", &tm.tick_lateness_us);
        stats_row(&mut md, "period error (µs)", &tm.period_error_us);
        stats_row(&mut md, "round trip (µs)", &tm.round_trip_us);
        stats_row(&mut md, "state age (µs)", &tm.state_age_us);
        stats_row(&mut md, "compute (ns)", &tm.compute_ns);
        stats_row(&mut md, "probe lateness (µs)", &tm.probe_lateness_us);
        md.push('\n');
    } else {
        let _ = writeln!(
            md,
            "No timing: this mode runs without processes or a clock (`inprocess`).\n"
        );
    }
    let _ = writeln!(md, "| counter | value |\n|---|---:|");
    for (name, v) in [
        ("deadline misses", tm.deadline_misses),
        ("lost samples", tm.lost_samples),
        ("duplicate samples", tm.duplicate_samples),
        ("out-of-order samples", tm.out_of_order_samples),
        ("lost telemetry rows", tm.lost_telemetry_rows),
        ("overruns", tm.overruns),
    ] {
        let _ = writeln!(md, "| {name} | {v} |");
    }

    let f = &report.faults;
    let _ = writeln!(md, "\n## Faults\n");
    let _ = writeln!(md, "| counter | value |\n|---|---:|");
    for (name, v) in [
        ("safe-state entries", f.safe_state_entries),
        ("rejected samples", f.rejected_samples),
        ("projection-active ticks", f.projection_active_ticks),
        ("saturated ticks", f.saturated_ticks),
        ("basis-underflow ticks", f.basis_underflow_ticks),
        ("non-finite controls", f.non_finite_controls),
        ("child exits", f.child_exits.len() as u64),
    ] {
        let _ = writeln!(md, "| {name} | {v} |");
    }
    if !f.events.is_empty() {
        let _ = writeln!(
            md,
            "\nFirst events of each kind:\n\n| tick | kind | detail |\n|---:|---|---|"
        );
        for e in &f.events {
            let _ = writeln!(
                md,
                "| {} | `{}` | {} |",
                e.tick,
                e.kind,
                e.detail.replace('|', "\\|")
            );
        }
    }

    if !files.is_empty() {
        let _ = writeln!(md, "\n## Files\n");
        for file in files {
            let _ = writeln!(md, "- [`{file}`]({file})");
        }
    }
    md
}

/// What [`write_run_outputs`] wrote.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunOutputs {
    pub figures: Vec<Figure>,
    pub recording: Option<PathBuf>,
    pub report_md: Option<PathBuf>,
}

/// Writes the figures, `recording.mcap` and `report.md` into the run folder `out`, after
/// `report.json`. A failure here is logged and does not fail the run: the run's result
/// is in `report.json` and `telemetry.csv` already.
pub fn write_run_outputs(out: &Path, config: &Config, report: &Report, rows: &[Row]) -> RunOutputs {
    let mcap_path = out.join("recording.mcap");
    let recording = match recording::write_mcap(&mcap_path, config, rows, report.start_unix_ns) {
        Ok(_) => Some(mcap_path),
        Err(e) => {
            tracing::warn!("no recording: {e}");
            None
        }
    };
    write_figures_and_markdown(out, report, rows, recording)
}

/// Writes the figures (drawn from `plot_rows`) and `report.md` into `out`, where
/// `recording.mcap` and `telemetry.csv` were written as the run went. A figure or a
/// report.md that cannot be written whole is not left behind half-written.
pub fn write_figures_and_markdown(
    out: &Path,
    report: &Report,
    plot_rows: &[Row],
    recording: Option<PathBuf>,
) -> RunOutputs {
    let mut outputs = RunOutputs {
        recording,
        ..RunOutputs::default()
    };
    match plots::write_run_plots(out, report, plot_rows) {
        Ok(figures) => outputs.figures = figures,
        Err(e) => tracing::warn!("no plots: {e}"),
    }
    let mut files: Vec<String> = ["report.json", "telemetry.csv", "config.toml"]
        .into_iter()
        .map(String::from)
        .collect();
    if let Some(f) = &report.operator.config_at_end {
        files.push(f.clone());
    }
    if outputs.recording.is_some() {
        files.push("recording.mcap".into());
    }
    files.extend(outputs.figures.iter().map(|f| f.file.clone()));
    for log in ["controller.log", "plant.log", "bridge.log"] {
        if out.join(log).is_file() && report.mode != "inprocess" {
            files.push(log.into());
        }
    }
    let md_path = out.join("report.md");
    let text = render(report, &outputs.figures, &files);
    match crate::stream::write_atomically(&md_path, text.as_bytes()) {
        Ok(()) => outputs.report_md = Some(md_path),
        Err(e) => tracing::warn!("cannot write {}: {e}", md_path.display()),
    }
    outputs
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::{Ending, Faults, OperatorLog, Timing, CONFIG_AT_END};
    use afsmc_common::operator::{EventKind, OperatorEvent, KEY_TEXT};

    fn event(tick: u64, kind: EventKind, key: &str, old: f64, new: f64, pid: u32) -> OperatorEvent {
        OperatorEvent {
            epoch: 0,
            tick,
            t_s: tick as f64 * 1e-3,
            old,
            new,
            latency_ns: if pid == 0 { 0 } else { 1_250_000 },
            kind: kind as u32,
            by_pid: pid,
            by_uid: 1000,
            key_len: 0,
            key: [0; KEY_TEXT],
        }
        .with_key(key)
    }

    fn report(log: &OperatorLog, estop_ticks: u64) -> Report {
        Report::new(
            &Config::default(),
            &[],
            Timing::default(),
            Faults::default(),
            false,
        )
        .ended(&Ending::Completed)
        .with_operator(log, estop_ticks, Some(CONFIG_AT_END.into()))
    }

    #[test]
    fn the_operator_section_has_one_row_per_event_and_names_the_end_configuration() {
        let log = OperatorLog::from_events(&[
            event(5000, EventKind::Set, "controller.k1", 3.0, 4.0, 0),
            event(6000, EventKind::Estop, "estop", f64::NAN, f64::NAN, 4242),
            event(6500, EventKind::Resume, "resume", f64::NAN, f64::NAN, 4242),
        ]);
        let md = render(&report(&log, 500), &[], &[]);
        let section = &md[md.find("## Operator").unwrap()..];
        let section = &section[..section.find("\n## ").unwrap_or(section.len())];
        assert!(
            section.contains("| tick | t (s) | key or command | old → new | by | latency (ms) |"),
            "{section}"
        );
        assert!(
            section
                .contains("| 5000 | 5.000 | `controller.k1` | 3 → 4 | schedule | — (scheduled) |"),
            "{section}"
        );
        assert!(
            section.contains("| 6000 | 6.000 | **estop** | — | pid 4242 (uid 1000) | 1.250 |"),
            "{section}"
        );
        assert!(
            section.contains("| 6500 | 6.500 | **resume** |"),
            "{section}"
        );
        assert!(
            section.contains("500 ticks were held in the safe state"),
            "{section}"
        );
        assert!(
            section.contains(
                "[`config-at-end.toml`](config-at-end.toml): `config.toml` with the changes above"
            ),
            "{section}"
        );
    }

    #[test]
    fn a_run_without_the_operator_says_so() {
        let md = render(&report(&OperatorLog::default(), 0), &[], &[]);
        let section = &md[md.find("## Operator").unwrap()..];
        assert!(section.contains("No changes and no commands"), "{section}");
        assert!(section.contains("is `config.toml`"), "{section}");
        assert!(!section.contains("| tick |"), "{section}");
    }
}
