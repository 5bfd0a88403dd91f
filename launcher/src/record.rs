//! What a run leaves behind: one row per tick, fault counters and events, and the
//! writers of `telemetry.csv` and `report.json` (docs/report.md).

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

use crate::metrics::{TrackingMetrics, TrackingSamples};
use afsmc_common::flags;
use afsmc_config::Config;
use serde::Serialize;

/// One tick of a run, joined from both sides.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Row {
    pub epoch: u64,
    pub k: u64,
    pub t: f64,
    /// The plant's true state.
    pub x1: f64,
    pub x2: f64,
    pub xd: f64,
    /// xd − x1 on the true state.
    pub e: f64,
    /// The controller's columns; `None` where it did not answer the tick.
    pub controller: Option<ControllerColumns>,
    pub u_applied: f64,
    /// The plant's true f and g.
    pub f: f64,
    pub g: f64,
    pub flags: u32,
}

/// What the controller computed for a tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControllerColumns {
    pub s: f64,
    pub u: f64,
    pub f_hat: f64,
    pub g_hat: f64,
    pub h_hat: f64,
}

/// The CSV header (docs/report.md).
pub const CSV_HEADER: &str = "epoch,k,t,x1,x2,xd,e,s,u,u_applied,f_hat,g_hat,h_hat,f,g,flags";

impl Row {
    /// The row as CSV, floats in shortest round-trip form (equal text means equal bits).
    pub fn write_csv(&self, out: &mut String) {
        let _ = write!(
            out,
            "{},{},{},{},{},{},{},",
            self.epoch, self.k, self.t, self.x1, self.x2, self.xd, self.e
        );
        match &self.controller {
            Some(c) => {
                let _ = write!(out, "{},{},", c.s, c.u);
            }
            None => out.push_str(",,"),
        }
        let _ = write!(out, "{},", self.u_applied);
        match &self.controller {
            Some(c) => {
                let _ = write!(out, "{},{},{},", c.f_hat, c.g_hat, c.h_hat);
            }
            None => out.push_str(",,,"),
        }
        let _ = writeln!(out, "{},{},{}", self.f, self.g, self.flags);
    }
}

/// Writes `telemetry.csv`.
pub fn write_telemetry_csv(path: &Path, rows: &[Row]) -> std::io::Result<()> {
    let mut file = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(file, "{CSV_HEADER}")?;
    let mut line = String::with_capacity(256);
    for row in rows {
        line.clear();
        row.write_csv(&mut line);
        file.write_all(line.as_bytes())?;
    }
    file.flush()
}

/// The kinds of `faults.events` (documented in docs/faults.md).
pub mod event_kind {
    pub const FALLEN: &str = "fallen";
    pub const REJECTED_SAMPLE: &str = "rejected-sample";
    pub const DEADLINE_MISS: &str = "deadline-miss";
    pub const CONTROL_REFUSED: &str = "control-refused";
    pub const NON_FINITE_CONTROL: &str = "non-finite-control";
    pub const PROJECTION_ACTIVE: &str = "projection-active";
    pub const SATURATED: &str = "saturated";
    pub const BASIS_UNDERFLOW: &str = "basis-underflow";
    pub const SAFE_STATE: &str = "safe-state";
    pub const CHILD_EXIT: &str = "child-exit";
    pub const INTERRUPTED: &str = "interrupted";
    pub const INJECTED_FAULT: &str = "injected-fault";
    /// A child alive but not doing its part (supervision.stall-timeout-ms).
    pub const STALL: &str = "stall";
}

/// One entry of `faults.events`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Event {
    pub tick: u64,
    pub kind: &'static str,
    pub detail: String,
}

/// How many events of one kind are listed; the counters hold the totals.
const EVENTS_PER_KIND: usize = 10;

/// A child process's end, as `faults.child_exits` lists it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ChildExit {
    pub process: &'static str,
    pub pid: u32,
    pub code: Option<i32>,
    pub signal: Option<i32>,
    pub at_tick: Option<u64>,
}

/// `timing.warmup`: the exchanges before tick 0 that are not ticks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Warmup {
    /// Sent by the plant.
    pub exchanges: u64,
    /// Answered within a period (realtime) or the lockstep timeout.
    pub answered: u64,
}

/// `report.json`'s `faults` block.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Faults {
    pub safe_state_entries: u64,
    pub rejected_samples: u64,
    /// Samples from a publisher other than the pinned plant or controller, counted by
    /// whoever received them (controller, plant, launcher) and never used.
    pub foreign_samples: u64,
    pub projection_active_ticks: u64,
    pub saturated_ticks: u64,
    pub basis_underflow_ticks: u64,
    pub non_finite_controls: u64,
    pub child_exits: Vec<ChildExit>,
    pub events: Vec<Event>,
}

impl Faults {
    /// Adds an event, keeping the first few of each kind.
    pub fn event(&mut self, tick: u64, kind: &'static str, detail: impl Into<String>) {
        if self.events.iter().filter(|e| e.kind == kind).count() < EVENTS_PER_KIND {
            self.events.push(Event {
                tick,
                kind,
                detail: detail.into(),
            });
        }
    }

    /// Counts what a row's flags say.
    pub fn count_row(&mut self, row: &Row) {
        self.count_flags(row.k, row.flags, row.x1, row.x2);
    }

    /// Counts what one tick's flags say (the plant's and the controller's bits are
    /// disjoint, so each side's rows can be counted on their own); x1, x2 name a
    /// rejected state.
    pub fn count_flags(&mut self, k: u64, f: u32, x1: f64, x2: f64) {
        if f & flags::PROJECTION != 0 {
            self.projection_active_ticks += 1;
            if self.projection_active_ticks == 1 {
                self.event(
                    k,
                    event_kind::PROJECTION_ACTIVE,
                    "the projection acted on ĝ or θ for the first time",
                );
            }
        }
        if f & flags::SATURATED != 0 {
            self.saturated_ticks += 1;
            if self.saturated_ticks == 1 {
                self.event(
                    k,
                    event_kind::SATURATED,
                    "u was clipped to ±u-max for the first time",
                );
            }
        }
        if f & flags::BASIS_UNDERFLOW != 0 {
            self.basis_underflow_ticks += 1;
            if self.basis_underflow_ticks == 1 {
                self.event(
                    k,
                    event_kind::BASIS_UNDERFLOW,
                    "the printed normalisation's sum underflowed (0/0 as printed)",
                );
            }
        }
        if f & flags::NON_FINITE_CONTROL != 0 {
            self.non_finite_controls += 1;
            self.event(
                k,
                event_kind::NON_FINITE_CONTROL,
                "the control law produced a u that is not finite",
            );
        }
        if f & flags::REJECTED_STATE != 0 {
            self.rejected_samples += 1;
            self.event(
                k,
                event_kind::REJECTED_SAMPLE,
                format!("state x1 = {x1}, x2 = {x2} rejected"),
            );
        }
        if f & flags::CONTROL_REFUSED != 0 {
            self.event(
                k,
                event_kind::CONTROL_REFUSED,
                "the plant refused a control that is not finite",
            );
        }
    }
}

impl Faults {
    /// The events of one tick's plant flags: a deadline miss, an injected fault.
    pub fn plant_events(&mut self, k: u64, f: u32) {
        if f & flags::DEADLINE_MISS != 0 {
            self.event(
                k,
                event_kind::DEADLINE_MISS,
                "no control by the deadline: fallback applied",
            );
        }
        if f & flags::INJECTED_FAULT != 0 {
            self.event(
                k,
                event_kind::INJECTED_FAULT,
                "a fault was injected here ([faults])",
            );
        }
    }

    /// Adds what `other` counted, and its events (keeping the first few of each kind).
    pub fn merge(&mut self, other: Faults) {
        self.rejected_samples += other.rejected_samples;
        self.foreign_samples += other.foreign_samples;
        self.projection_active_ticks += other.projection_active_ticks;
        self.saturated_ticks += other.saturated_ticks;
        self.basis_underflow_ticks += other.basis_underflow_ticks;
        self.non_finite_controls += other.non_finite_controls;
        self.child_exits.extend(other.child_exits);
        for e in other.events {
            self.event(e.tick, e.kind, e.detail);
        }
    }
}

/// Percentile summary of one timing quantity.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Stats {
    pub count: u64,
    pub min: f64,
    pub mean: f64,
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

/// Loop lateness over probe lateness at three percentiles.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Ratio {
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
}

/// `report.json`'s `timing` block.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Timing {
    pub tick_lateness_us: Option<Stats>,
    pub period_error_us: Option<Stats>,
    pub round_trip_us: Option<Stats>,
    pub state_age_us: Option<Stats>,
    pub compute_ns: Option<Stats>,
    pub probe_lateness_us: Option<Stats>,
    pub loop_over_probe: Option<Ratio>,
    pub deadline_misses: u64,
    pub lost_samples: u64,
    pub duplicate_samples: u64,
    pub out_of_order_samples: u64,
    pub lost_telemetry_rows: u64,
    /// Telemetry rows taken from the pinned plant or controller and not written: repeats,
    /// controller rows that joined no plant row, rows beyond the join's bound (a flood).
    pub surplus_telemetry_rows: u64,
    pub overruns: u64,
    pub first_miss_ticks: Vec<u64>,
    pub worst_miss_tick: Option<u64>,
    /// The warm-up before tick 0 (docs/wire.md §5.1), as the plant recorded it; null
    /// in-process.
    pub warmup: Option<Warmup>,
    /// What recording costs the loop, measured in the same run (two-process modes).
    pub recording: Option<RecordingCost>,
}

/// The cost of recording, from the controller's counters: every tick's telemetry row is
/// published after its control, so it never lengthens the round trip; this is the time it
/// takes from the controller's tick, beside the control law's own.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RecordingCost {
    /// Rows published.
    pub rows: u64,
    /// Mean time to publish one telemetry row, ns.
    pub telemetry_publish_mean_ns: f64,
    /// The longest, ns.
    pub telemetry_publish_max_ns: f64,
    /// The controller's tick without recording: the control law's mean compute time, ns.
    pub compute_mean_ns: Option<f64>,
}

/// The schema of `report.json` (docs/report.md). Version 2: `ticks` counts the ticks that
/// ran, `configured_ticks` the ones asked for, `ended_by` says how the run ended, and
/// `interrupted` is true whenever it did not complete.
pub const REPORT_SCHEMA: &str = "afsmc-report/2";

/// How a run ended (`ended_by` in report.json).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Ending {
    /// Every configured tick ran.
    Completed,
    /// SIGINT or SIGTERM to the launcher.
    Signal,
    /// |x1| passed the fallen-pendulum limit at this tick.
    Fallen(u64),
    /// A child process died or ended early.
    ChildDeath(String),
    /// A child stayed alive but stalled (supervision.stall-timeout-ms).
    Stall(String),
}

impl Ending {
    pub fn name(&self) -> &'static str {
        match self {
            Ending::Completed => "completed",
            Ending::Signal => "signal",
            Ending::Fallen(_) => "fallen",
            Ending::ChildDeath(_) => "child-death",
            Ending::Stall(_) => "stall",
        }
    }

    /// The ending in words, for the summary and report.md.
    pub fn detail(&self, period_ns: u64) -> String {
        match self {
            Ending::Completed => "every tick ran".into(),
            Ending::Signal => "stopped by a signal".into(),
            Ending::Fallen(k) => format!(
                "the pendulum fell at tick {k} (t = {} s)",
                afsmc_common::time::tick_time_s(*k, period_ns)
            ),
            Ending::ChildDeath(why) | Ending::Stall(why) => why.clone(),
        }
    }
}

/// `report.json`, schema [`REPORT_SCHEMA`].
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub schema: &'static str,
    /// False while the run goes (the file is rewritten every few seconds) and when the
    /// run's files could not be written whole; true once the run has ended and every
    /// file is written.
    pub complete: bool,
    pub version: &'static str,
    pub wire_version: u32,
    pub seed: u64,
    pub profile: String,
    pub scenario: &'static str,
    pub mode: &'static str,
    pub controller: &'static str,
    pub period_ns: u64,
    pub duration_s: f64,
    /// The ticks that ran (rows of telemetry.csv, every plant epoch).
    pub ticks: u64,
    /// Rows written to telemetry.csv (one per tick joined).
    pub recorded_ticks: u64,
    /// The wall clock of the run's start, ns since the UNIX epoch (recording.mcap's log
    /// times are this plus t).
    pub start_unix_ns: u64,
    /// The ticks the configuration asked for: k = 0..N, N + 1 of them.
    pub configured_ticks: u64,
    /// completed, signal, fallen, child-death or stall.
    pub ended_by: &'static str,
    /// The ending in words.
    pub ended_detail: String,
    /// True whenever the run did not complete, whatever the cause.
    pub interrupted: bool,
    /// The checkpoint θ was restored from at the start, if any (`--resume-theta`).
    pub theta_resumed_from: Option<String>,
    /// Why the run's files stopped being written (a full disk), if they did.
    pub recording_failure: Option<String>,
    /// How `tracking.u_power_share_above_50hz` was computed: "fft" (one FFT over every
    /// sample after 2 s) or "welch-65536" (a run longer than about 133 s at 1 kHz).
    pub power_share_method: &'static str,
    pub tracking: TrackingMetrics,
    pub timing: Timing,
    pub faults: Faults,
    pub config: serde_json::Value,
}

impl Report {
    /// Assembles the report of a run from its rows.
    pub fn new(
        config: &Config,
        rows: &[Row],
        timing: Timing,
        faults: Faults,
        interrupted: bool,
    ) -> Self {
        let mut report = Self::from_tracking(
            config,
            tracking_metrics(config, rows),
            timing,
            faults,
            interrupted,
        );
        report.recorded_ticks = rows.len() as u64;
        report.ticks = rows.len() as u64;
        report
    }

    /// Assembles the report of a run from its metrics (computed as the run went).
    pub fn from_tracking(
        config: &Config,
        tracking: TrackingMetrics,
        timing: Timing,
        faults: Faults,
        interrupted: bool,
    ) -> Self {
        let ending = if interrupted {
            Ending::Signal
        } else {
            Ending::Completed
        };
        Report {
            schema: REPORT_SCHEMA,
            complete: true,
            recorded_ticks: 0,
            start_unix_ns: 0,
            theta_resumed_from: None,
            recording_failure: None,
            power_share_method: "fft",
            version: env!("CARGO_PKG_VERSION"),
            wire_version: afsmc_common::wire::WIRE_VERSION,
            seed: config.run.seed,
            profile: config.profile.clone(),
            scenario: config.run.scenario.name(),
            mode: config.run.mode.name(),
            controller: config.controller.kind.name(),
            period_ns: config.timing.period_ns,
            duration_s: config.run.duration_s,
            // The ticks that ran: set from the rows by whoever has them.
            ticks: 0,
            configured_ticks: config.ticks() + 1,
            ended_by: ending.name(),
            ended_detail: ending.detail(config.timing.period_ns),
            interrupted,
            tracking,
            timing,
            faults,
            config: serde_json::to_value(config).unwrap_or(serde_json::Value::Null),
        }
    }

    /// Records how the run ended; `interrupted` follows (true unless it completed).
    pub fn ended(mut self, ending: &Ending) -> Self {
        self.ended_by = ending.name();
        self.ended_detail = ending.detail(self.period_ns);
        self.interrupted = *ending != Ending::Completed;
        self
    }

    /// Writes it as pretty JSON, whole or not at all (a temporary file renamed).
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        crate::stream::write_atomically(path, (text + "\n").as_bytes())
    }
}

/// The metrics of docs/control-problem.md over the rows of the run's last plant epoch.
pub fn tracking_metrics(config: &Config, rows: &[Row]) -> TrackingMetrics {
    let epoch = rows.last().map(|r| r.epoch).unwrap_or(0);
    let rows: Vec<&Row> = rows.iter().filter(|r| r.epoch == epoch).collect();
    let e: Vec<f64> = rows.iter().map(|r| r.e).collect();
    let u_applied: Vec<f64> = rows.iter().map(|r| r.u_applied).collect();
    let u: Vec<f64> = rows
        .iter()
        .map(|r| r.controller.map_or(f64::NAN, |c| c.u))
        .collect();
    let g_hat: Vec<f64> = rows
        .iter()
        .map(|r| r.controller.map_or(f64::NAN, |c| c.g_hat))
        .collect();
    TrackingMetrics::compute(&TrackingSamples {
        period_ns: config.timing.period_ns,
        e: &e,
        u_applied: &u_applied,
        u: &u,
        g_hat: &g_hat,
    })
}

/// The paper's Table 1 (ITSE; the horizon is not stated).
pub const PAPER_TABLE_1: [(&str, f64); 4] = [
    ("AFSMC (paper)", 0.0004587),
    ("MRC", 0.00144),
    ("MRC + type-1 fuzzy", 0.0008619),
    ("MRC + type-2 fuzzy", 0.0008128),
];

fn cell(v: Option<f64>) -> String {
    v.map_or_else(|| "—".to_string(), |v| format!("{v:.6e}"))
}

/// Why a metric over the first `horizon_s` is missing, in a few words: the run is
/// configured shorter, or it ended before (a fall, a signal, a full disk).
pub fn missing_horizon_reason(report: &Report, horizon_s: f64) -> &'static str {
    let needed = afsmc_common::time::tick_count(horizon_s, report.period_ns);
    if report.ticks < needed {
        if horizon_s <= 10.0 {
            "run < 10 s"
        } else {
            "run < 20 s"
        }
    } else if horizon_s <= 10.0 {
        "ended < 10 s"
    } else {
        "ended < 20 s"
    }
}

/// A metric over the first `horizon_s`, or "— (run < 10 s)" with its reason.
fn horizon_cell(report: &Report, v: Option<f64>, horizon_s: f64) -> String {
    match v {
        Some(_) => cell(v),
        None => format!("— ({})", missing_horizon_reason(report, horizon_s)),
    }
}

/// The summary table printed at the end of a run.
pub fn summary(report: &Report) -> String {
    let t = &report.tracking;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "profile {} · scenario {} · controller {} · mode {} · {} of {} ticks of {} ms{}",
        report.profile,
        report.scenario,
        report.controller,
        report.mode,
        report.ticks,
        report.configured_ticks,
        report.period_ns as f64 / 1e6,
        match (report.interrupted, report.complete) {
            (true, _) => format!(" · ENDED EARLY: {}", report.ended_detail),
            (false, false) => " · INCOMPLETE (the run's files could not be written whole)".into(),
            _ => String::new(),
        }
    );
    let _ = writeln!(s, "  {:<34} {:>14} {:>14}", "tracking", "0-10 s", "0-20 s");
    let _ = writeln!(
        s,
        "  {:<34} {:>14} {:>14}",
        "ITSE  ∫t·e² dt (rad²·s²)",
        horizon_cell(report, t.itse_10s, 10.0),
        horizon_cell(report, t.itse_20s, 20.0)
    );
    let _ = writeln!(
        s,
        "  {:<34} {:>14} {:>14}",
        "ISE   ∫e² dt (rad²·s)",
        horizon_cell(report, t.ise_10s, 10.0),
        horizon_cell(report, t.ise_20s, 20.0)
    );
    let _ = writeln!(
        s,
        "  {:<34} {:>14} {:>14}",
        "IAE   ∫|e| dt (rad·s)",
        horizon_cell(report, t.iae_10s, 10.0),
        horizon_cell(report, t.iae_20s, 20.0)
    );
    let _ = writeln!(
        s,
        "  {:<34} {:>14}",
        "paper's Table 1, AFSMC ITSE",
        cell(Some(PAPER_TABLE_1[0].1))
    );
    let _ = writeln!(
        s,
        "  {:<34} {:>14}",
        "max |e| after 2 s (rad)",
        cell(t.max_abs_e_after_2s)
    );
    let _ = writeln!(s, "  {:<34} {:>14}", "min ĝ", cell(t.min_g_hat));
    let _ = writeln!(s, "  {:<34} {:>14}", "max |u|", cell(t.max_abs_u));
    let _ = writeln!(
        s,
        "  {:<34} {:>14}",
        "u total variation per s",
        cell(t.u_total_variation_per_s)
    );
    let _ = writeln!(
        s,
        "  {:<34} {:>14}",
        "u power share above 50 Hz",
        cell(t.u_power_share_above_50hz)
    );
    let afsmc = &report.config["controller"]["afsmc"];
    let off: Vec<&str> = ["projection", "saturation"]
        .into_iter()
        .filter(|key| afsmc[*key] == serde_json::Value::Bool(false))
        .collect();
    if !off.is_empty() {
        let _ = writeln!(
            s,
            "  PROTECTIONS OFF: controller.afsmc.{} = false (the printed law; u is not bounded)",
            off.join(", controller.afsmc.")
        );
    }
    let tm = &report.timing;
    if let Some(rt) = &tm.round_trip_us {
        let _ = writeln!(
            s,
            "  timing (µs)      p50 {:>8.1}  p99 {:>8.1}  p99.9 {:>8.1}  max {:>8.1}  (round trip)",
            rt.p50, rt.p99, rt.p999, rt.max
        );
    }
    if let Some(l) = &tm.tick_lateness_us {
        let _ = writeln!(
            s,
            "                   p50 {:>8.1}  p99 {:>8.1}  p99.9 {:>8.1}  max {:>8.1}  (tick lateness)",
            l.p50, l.p99, l.p999, l.max
        );
    }
    if let Some(r) = &tm.recording {
        let _ = writeln!(
            s,
            "  recording: {:.0} ns per telemetry row (max {:.0} ns), after the control; control law {} ns",
            r.telemetry_publish_mean_ns,
            r.telemetry_publish_max_ns,
            r.compute_mean_ns.map_or_else(|| "—".to_string(), |c| format!("{c:.0}"))
        );
    }
    let f = &report.faults;
    let _ = writeln!(
        s,
        "  deadline misses {} · lost samples {} · rejected samples {} · safe-state entries {} · projection ticks {} · saturated ticks {}",
        tm.deadline_misses, tm.lost_samples, f.rejected_samples, f.safe_state_entries, f.projection_active_ticks, f.saturated_ticks
    );
    s
}
