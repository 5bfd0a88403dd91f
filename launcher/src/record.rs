//! What a run leaves behind: one row per tick, fault counters and events, and the
//! writers of `telemetry.csv` and `report.json` (docs/report.md).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

use crate::metrics::{CartAccumulator, CartMetrics, TrackingMetrics, TrackingSamples};
use afsmc_common::flags;
use afsmc_common::operator::{EventKind, OperatorEvent};
use afsmc_config::live::{self, LiveError};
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
    /// The cart's true position (m) and velocity (m/s); NaN from a plant without a cart.
    pub x3: f64,
    pub x4: f64,
}

/// What the controller computed for a tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControllerColumns {
    pub s: f64,
    pub u: f64,
    pub f_hat: f64,
    pub g_hat: f64,
    pub h_hat: f64,
    /// x3d, the cart's target (m); NaN where no outer loop acts.
    pub x3d: f64,
}

/// The CSV header (docs/report.md).
pub const CSV_HEADER: &str =
    "epoch,k,t,x1,x2,xd,e,s,u,u_applied,f_hat,g_hat,h_hat,f,g,flags,x3,x4,x3d";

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
        let _ = write!(
            out,
            "{},{},{},{},{},",
            self.f, self.g, self.flags, self.x3, self.x4
        );
        match &self.controller {
            Some(c) => {
                let _ = writeln!(out, "{}", c.x3d);
            }
            None => out.push('\n'),
        }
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
    /// A change or a command of the operator (`afsmc set`, `stop`, `estop`, `resume`, or
    /// the configuration's `[[schedule]]`) took effect at this tick.
    pub const OPERATOR: &str = "operator";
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
/// `interrupted` is true whenever it did not complete. Version 3: the `operator` section
/// (what the operator changed and commanded) and the ending `operator-stop`.
pub const REPORT_SCHEMA: &str = "afsmc-report/4";

/// How many operator events a run lists in report.json (`operator.event_count` counts
/// them all): the launcher's memory and the report stay bounded whatever a script sends.
pub const OPERATOR_EVENTS_LISTED: usize = 10_000;

/// The file of the run folder holding the configuration in force at the run's end.
pub const CONFIG_AT_END: &str = "config-at-end.toml";

/// What the operator did during a run, as it took effect: the events (docs/wire.md §10)
/// in the order they came, and the value each changed key had at the end.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OperatorLog {
    /// The first [`OPERATOR_EVENTS_LISTED`] events. Their `epoch` is numbered as
    /// telemetry.csv's (0 for the first plant, 1 after its first restart, …).
    pub events: Vec<OperatorEvent>,
    /// Every event, listed or not.
    pub count: u64,
    /// The last value set of each key since the controller started (a restarted
    /// controller starts again from config.toml, and its schedule).
    in_force: BTreeMap<String, f64>,
}

impl OperatorLog {
    /// The log of `events`, in order (an in-process run's schedule).
    pub fn from_events(events: &[OperatorEvent]) -> Self {
        let mut log = Self::default();
        for e in events {
            log.push(e);
        }
        log
    }

    /// One more event.
    pub fn push(&mut self, e: &OperatorEvent) {
        self.count += 1;
        if self.events.len() < OPERATOR_EVENTS_LISTED {
            self.events.push(*e);
        }
        if e.kind == EventKind::Set as u32 && e.new.is_finite() {
            self.in_force.insert(e.key().to_string(), e.new);
        }
    }

    /// The controller was restarted: it read config.toml again, so what was changed
    /// before is no longer in force (its schedule comes again as new events).
    pub fn controller_restarted(&mut self) {
        self.in_force.clear();
    }

    /// The keys changed and still in force, with their values at the end.
    pub fn changed(&self) -> impl Iterator<Item = (&str, f64)> {
        self.in_force.iter().map(|(k, v)| (k.as_str(), *v))
    }

    /// The first `stop` among the events.
    pub fn stop(&self) -> Option<&OperatorEvent> {
        self.events
            .iter()
            .find(|e| e.kind == EventKind::Stop as u32)
    }

    /// The configuration in force at the end: `config` (the run's config.toml) with the
    /// last value of every key changed set, checked as `afsmc set` checks a change.
    pub fn config_at_end(&self, config: &Config) -> Result<Config, LiveError> {
        if self.in_force.is_empty() {
            return Ok(config.clone());
        }
        let table = toml::Table::try_from(config).ok();
        let pairs: Vec<(String, String)> = self
            .changed()
            .map(|(key, new)| {
                // Each value as the file writes it: an integer key (timing.watchdog-ns)
                // as an integer, a float as Rust's shortest round-trip form.
                let integer = table
                    .as_ref()
                    .and_then(|t| lookup(t, key))
                    .is_some_and(toml::Value::is_integer);
                let text = if integer && new.fract() == 0.0 {
                    format!("{}", new as i64)
                } else {
                    format!("{new:?}")
                };
                (key.to_string(), text)
            })
            .collect();
        live::apply(config, &pairs).map(|(after, _)| after)
    }
}

fn lookup<'t>(table: &'t toml::Table, key: &str) -> Option<&'t toml::Value> {
    let mut parts = key.split('.');
    let mut v = table.get(parts.next()?)?;
    for p in parts {
        v = v.as_table()?.get(p)?;
    }
    Some(v)
}

/// Writes `config-at-end.toml` into the run folder `out`: the configuration in force at
/// the run's end (config.toml itself when nothing changed), whole or not at all. Returns
/// its file name, or None (said in the log) when it could not be made.
pub fn write_config_at_end(out: &Path, config: &Config, log: &OperatorLog) -> Option<String> {
    let path = out.join(CONFIG_AT_END);
    let end = match log.config_at_end(config) {
        Ok(end) => end,
        Err(e) => {
            tracing::warn!(
                "no {CONFIG_AT_END}: the changes recorded do not apply to config.toml: {e}"
            );
            return None;
        }
    };
    match crate::stream::write_atomically(&path, end.to_toml().as_bytes()) {
        Ok(()) => Some(CONFIG_AT_END.to_string()),
        Err(e) => {
            tracing::warn!("cannot write {}: {e}", path.display());
            None
        }
    }
}

/// One entry of `operator.events` in report.json.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OperatorEntry {
    /// The plant epoch, numbered as telemetry.csv's `epoch`.
    pub epoch: u64,
    /// The tick it took effect at: the row of telemetry.csv flagged OPERATOR.
    pub tick: u64,
    pub t_s: f64,
    /// set, stop, estop or resume.
    pub kind: &'static str,
    /// The key changed, or the command's name.
    pub key: String,
    /// Before and after (a `set`); null for a command.
    pub old: Option<f64>,
    pub new: Option<f64>,
    /// "schedule", or "pid N (uid U)".
    pub by: String,
    pub by_pid: u32,
    pub by_uid: u32,
    /// The command sent → the tick boundary it took effect at (ns); 0 when scheduled.
    pub latency_ns: u64,
}

impl OperatorEntry {
    pub fn of(e: &OperatorEvent) -> Self {
        let set = e.kind == EventKind::Set as u32;
        let value = |v: f64| (set && v.is_finite()).then_some(v);
        Self {
            epoch: e.epoch,
            tick: e.tick,
            t_s: e.t_s,
            kind: EventKind::from_code(e.kind).map_or("unknown", EventKind::name),
            key: e.key().to_string(),
            old: value(e.old),
            new: value(e.new),
            by: e.by(),
            by_pid: e.by_pid,
            by_uid: e.by_uid,
            latency_ns: e.latency_ns,
        }
    }

    /// The event in words, for `faults.events` and the log.
    pub fn sentence(&self) -> String {
        let by = if self.by_pid == 0 {
            "by the schedule".to_string()
        } else {
            format!(
                "by {}, {:.3} ms after it was sent",
                self.by,
                self.latency_ns as f64 / 1e6
            )
        };
        match (self.kind, self.old, self.new) {
            ("set", Some(old), Some(new)) => format!("{} {old} → {new}, {by}", self.key),
            ("stop", ..) => format!("stop, {by}: the run ends here"),
            ("estop", ..) => format!("estop, {by}: the controller holds its safe state"),
            ("resume", ..) => format!("resume, {by}: the controller steps its law again"),
            (kind, ..) => format!("{kind} {}, {by}", self.key),
        }
    }
}

/// `report.json`'s `operator` section.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct OperatorSection {
    /// Every change and command as it took effect (the first [`OPERATOR_EVENTS_LISTED`]).
    pub events: Vec<OperatorEntry>,
    /// All of them, listed or not.
    pub event_count: u64,
    /// Rows of telemetry.csv flagged ESTOP: ticks held in the safe state by `afsmc estop`.
    pub estop_ticks: u64,
    /// The file holding the configuration in force at the end (`config-at-end.toml`),
    /// or null when it could not be written (and while the run goes).
    pub config_at_end: Option<String>,
}

/// How a run ended (`ended_by` in report.json).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Ending {
    /// Every configured tick ran.
    Completed,
    /// SIGINT or SIGTERM to the launcher.
    Signal,
    /// |x1| passed the fallen-pendulum limit at this tick.
    Fallen(u64),
    /// |x3| passed the end of the track (`plant.track-half-length-m`) at this tick.
    TrackEnd(u64),
    /// A child process died or ended early.
    ChildDeath(String),
    /// A child stayed alive but stalled (supervision.stall-timeout-ms).
    Stall(String),
    /// `afsmc stop` (from process `by_pid`) took effect at tick `tick`.
    OperatorStop { by_pid: u32, tick: u64 },
    /// The run never started: refused before tick 0, for this reason.
    Refused(String),
}

impl Ending {
    pub fn name(&self) -> &'static str {
        match self {
            Ending::Completed => "completed",
            Ending::Signal => "signal",
            Ending::Fallen(_) => "fallen",
            Ending::TrackEnd(_) => "track-end",
            Ending::ChildDeath(_) => "child-death",
            Ending::Stall(_) => "stall",
            Ending::OperatorStop { .. } => "operator-stop",
            Ending::Refused(_) => "refused",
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
            Ending::TrackEnd(k) => format!(
                "the cart reached the end of its track (plant.track-half-length-m) at tick \
                 {k} (t = {} s)",
                afsmc_common::time::tick_time_s(*k, period_ns)
            ),
            Ending::ChildDeath(why) | Ending::Stall(why) => why.clone(),
            Ending::Refused(why) => format!("refused before tick 0: {why}"),
            Ending::OperatorStop { by_pid, tick } => {
                format!("stopped by `afsmc stop` (pid {by_pid}) at tick {tick}")
            }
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
    /// completed, signal, fallen, track-end, child-death, stall or operator-stop.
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
    /// The cart on its track (schema 4).
    pub cart: CartMetrics,
    /// What the operator changed and commanded (schema 3).
    pub operator: OperatorSection,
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
        report.operator.estop_ticks =
            rows.iter().filter(|r| r.flags & flags::ESTOP != 0).count() as u64;
        report.cart = cart_metrics(config, rows);
        report.ended_by_track()
    }

    /// A run whose cart reached the end of its track ended there: `ended_by`
    /// "track-end" (unless it ended otherwise already: a signal, a fall, a child).
    pub fn ended_by_track(self) -> Self {
        match self.cart.track_end_tick {
            Some(k) if self.ended_by == Ending::Completed.name() => {
                self.ended(&Ending::TrackEnd(k))
            }
            _ => self,
        }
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
            cart: CartMetrics::default(),
            operator: OperatorSection::default(),
            config: serde_json::to_value(config).unwrap_or(serde_json::Value::Null),
        }
    }

    /// Records what the operator did: the `operator` section, and one `operator` entry
    /// per event in `faults.events` (the first few, as for every kind). `estop_ticks`
    /// counts the rows flagged ESTOP; `config_at_end` names the file written, if it was.
    pub fn with_operator(
        mut self,
        log: &OperatorLog,
        estop_ticks: u64,
        config_at_end: Option<String>,
    ) -> Self {
        let events: Vec<OperatorEntry> = log.events.iter().map(OperatorEntry::of).collect();
        for e in &events {
            self.faults
                .event(e.tick, event_kind::OPERATOR, e.sentence());
        }
        self.operator = OperatorSection {
            events,
            event_count: log.count,
            estop_ticks,
            config_at_end,
        };
        self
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
/// The cart's figures of the rows of the run's last plant epoch.
pub fn cart_metrics(config: &Config, rows: &[Row]) -> CartMetrics {
    let epoch = rows.last().map(|r| r.epoch).unwrap_or(0);
    let mut acc = CartAccumulator::new(config.timing.period_ns);
    for r in rows.iter().filter(|r| r.epoch == epoch) {
        acc.push(
            r.k,
            r.x3,
            r.x4,
            r.controller.map_or(f64::NAN, |c| c.x3d),
            r.flags,
        );
    }
    acc.metrics()
}

pub fn tracking_metrics(config: &Config, rows: &[Row]) -> TrackingMetrics {
    let epoch = rows.last().map(|r| r.epoch).unwrap_or(0);
    let n = rows.len();
    let (mut e, mut u_applied, mut u, mut g_hat) = (
        Vec::with_capacity(n),
        Vec::with_capacity(n),
        Vec::with_capacity(n),
        Vec::with_capacity(n),
    );
    for r in rows.iter().filter(|r| r.epoch == epoch) {
        e.push(r.e);
        u_applied.push(r.u_applied);
        u.push(r.controller.map_or(f64::NAN, |c| c.u));
        g_hat.push(r.controller.map_or(f64::NAN, |c| c.g_hat));
    }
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
    let c = &report.cart;
    if c.seen {
        let _ = writeln!(
            s,
            "  {:<34} {:>14} {:>14}",
            "cart: max |x3|, final x3 (m)",
            cell(c.max_abs_x3_m),
            cell(c.final_x3_m)
        );
        let _ = writeln!(
            s,
            "  {:<34} {:>14} {:>14}",
            "cart ITSE ∫t·(x3d−x3)² dt",
            horizon_cell(report, c.itse_10s, 10.0),
            horizon_cell(report, c.itse_20s, 20.0)
        );
        if c.soft_limit_ticks > 0 {
            let _ = writeln!(
                s,
                "  {:<34} {:>14}",
                "cart beyond its soft limit (ticks)", c.soft_limit_ticks
            );
        }
    } else {
        let _ = writeln!(s, "  {:<34} {:>14}", "cart", "not seen");
    }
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
    let op = &report.operator;
    if op.event_count > 0 {
        let sets = op.events.iter().filter(|e| e.kind == "set").count();
        let commands = op.events.len() - sets;
        let _ = writeln!(
            s,
            "  operator: {sets} key change{} and {commands} command{}{}{}{}",
            if sets == 1 { "" } else { "s" },
            if commands == 1 { "" } else { "s" },
            if op.event_count > op.events.len() as u64 {
                format!(" listed, of {} events in all", op.event_count)
            } else {
                String::new()
            },
            if op.estop_ticks > 0 {
                format!(" · {} ticks held by estop", op.estop_ticks)
            } else {
                String::new()
            },
            op.config_at_end
                .as_deref()
                .map_or_else(String::new, |f| format!(
                    " · the configuration at the end is in {f}"
                ))
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use afsmc_common::operator::KEY_TEXT;

    fn set(tick: u64, key: &str, old: f64, new: f64) -> OperatorEvent {
        OperatorEvent {
            epoch: 0,
            tick,
            t_s: tick as f64 * 1e-3,
            old,
            new,
            latency_ns: 0,
            kind: EventKind::Set as u32,
            by_pid: 0,
            by_uid: 0,
            key_len: 0,
            key: [0; KEY_TEXT],
        }
        .with_key(key)
    }

    fn command(tick: u64, kind: EventKind, pid: u32) -> OperatorEvent {
        OperatorEvent {
            old: f64::NAN,
            new: f64::NAN,
            kind: kind as u32,
            by_pid: pid,
            by_uid: 1000,
            latency_ns: 420_000,
            ..set(tick, kind.name(), 0.0, 0.0)
        }
        .with_key(kind.name())
    }

    /// The lines of `a` that are not in `b`.
    fn lines_only_in(a: &str, b: &str) -> Vec<String> {
        let b: Vec<&str> = b.lines().collect();
        a.lines()
            .filter(|l| !b.contains(l))
            .map(str::to_owned)
            .collect()
    }

    #[test]
    fn the_configuration_at_the_end_is_the_start_with_the_last_value_of_each_key_changed() {
        let config = Config::default();
        // Nothing changed: config.toml itself.
        let none = OperatorLog::default();
        assert_eq!(
            none.config_at_end(&config).unwrap().to_toml(),
            config.to_toml()
        );

        let log = OperatorLog::from_events(&[
            set(100, "controller.k1", 3.0, 4.0),
            command(200, EventKind::Estop, 77),
            // A float that only round-trips in its shortest form, and an integer key.
            set(300, "controller.k1", 4.0, 0.1 + 0.2),
            set(300, "timing.watchdog-ns", 5_000_000.0, 7_000_000.0),
            command(400, EventKind::Resume, 77),
        ]);
        assert_eq!(log.count, 5);
        let end = log.config_at_end(&config).unwrap();
        assert_eq!(end.controller.k1.to_bits(), (0.1f64 + 0.2).to_bits());
        assert_eq!(end.timing.watchdog_ns, 7_000_000);
        // Only those two lines differ from config.toml.
        let (start, after) = (config.to_toml(), end.to_toml());
        let mut changed = lines_only_in(&after, &start);
        changed.sort();
        assert_eq!(
            changed,
            vec!["k1 = 0.30000000000000004", "watchdog-ns = 7000000"],
            "{after}"
        );
        assert_eq!(lines_only_in(&start, &after).len(), 2);
        // A restarted controller starts again from config.toml.
        let mut restarted = log.clone();
        restarted.controller_restarted();
        assert_eq!(
            restarted.config_at_end(&config).unwrap().to_toml(),
            config.to_toml()
        );
        assert_eq!(restarted.events.len(), 5, "the record itself stays");
    }

    #[test]
    fn config_at_end_toml_is_written_beside_config_toml() {
        let dir = std::env::temp_dir().join(format!("afsmc-config-at-end-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let config = Config::default();
        let log = OperatorLog::from_events(&[set(5, "controller.k1", 3.0, 4.5)]);
        assert_eq!(
            write_config_at_end(&dir, &config, &log).as_deref(),
            Some(CONFIG_AT_END)
        );
        let text = std::fs::read_to_string(dir.join(CONFIG_AT_END)).unwrap();
        let read: Config = toml::from_str(&text).unwrap();
        assert_eq!(read.controller.k1, 4.5);
        // A change that the file would refuse is not written (and says so in the log).
        let bad = OperatorLog::from_events(&[set(5, "controller.k1", 3.0, -1.0)]);
        std::fs::remove_file(dir.join(CONFIG_AT_END)).unwrap();
        assert_eq!(write_config_at_end(&dir, &config, &bad), None);
        assert!(!dir.join(CONFIG_AT_END).exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_report_lists_every_event_and_names_them_in_faults() {
        let config = Config::default();
        let mut events = vec![set(5000, "controller.k1", 3.0, 4.0)];
        events.extend((0..12).map(|i| command(6000 + i, EventKind::Estop, 42)));
        events.push(command(7000, EventKind::Stop, 42));
        let log = OperatorLog::from_events(&events);
        assert_eq!(log.stop().map(|e| e.tick), Some(7000));
        let report = Report::new(&config, &[], Timing::default(), Faults::default(), false)
            .ended(&Ending::OperatorStop {
                by_pid: 42,
                tick: 7000,
            })
            .with_operator(&log, 3, Some(CONFIG_AT_END.into()));
        assert_eq!(report.schema, "afsmc-report/4");
        assert_eq!(report.ended_by, "operator-stop");
        assert_eq!(
            report.ended_detail,
            "stopped by `afsmc stop` (pid 42) at tick 7000"
        );
        assert!(report.interrupted);
        let json = serde_json::to_value(&report).unwrap();
        let op = &json["operator"];
        assert_eq!(op["events"].as_array().unwrap().len(), 14);
        assert_eq!(op["event_count"], 14);
        assert_eq!(op["estop_ticks"], 3);
        assert_eq!(op["config_at_end"], CONFIG_AT_END);
        let first = &op["events"][0];
        for (field, value) in [
            ("tick", serde_json::json!(5000)),
            ("kind", serde_json::json!("set")),
            ("key", serde_json::json!("controller.k1")),
            ("old", serde_json::json!(3.0)),
            ("new", serde_json::json!(4.0)),
            ("by", serde_json::json!("schedule")),
            ("by_pid", serde_json::json!(0)),
            ("latency_ns", serde_json::json!(0)),
        ] {
            assert_eq!(first[field], value, "{field}");
        }
        let stop = &op["events"][13];
        assert_eq!(stop["kind"], "stop");
        assert_eq!(stop["old"], serde_json::Value::Null);
        assert_eq!(stop["new"], serde_json::Value::Null);
        assert_eq!(stop["by"], "pid 42 (uid 1000)");
        // faults.events: the first EVENTS_PER_KIND, as for every kind.
        let named: Vec<&Event> = report
            .faults
            .events
            .iter()
            .filter(|e| e.kind == event_kind::OPERATOR)
            .collect();
        assert_eq!(named.len(), EVENTS_PER_KIND);
        assert_eq!(named[0].tick, 5000);
        assert_eq!(named[0].detail, "controller.k1 3 → 4, by the schedule");
        assert!(named[1]
            .detail
            .starts_with("estop, by pid 42 (uid 1000), 0.420 ms"));
        let printed = summary(&report);
        assert!(
            printed.contains(
                "operator: 1 key change and 13 commands · 3 ticks held by estop · the \
                 configuration at the end is in config-at-end.toml"
            ),
            "{printed}"
        );
        assert!(
            printed.contains("ENDED EARLY: stopped by `afsmc stop` (pid 42) at tick 7000"),
            "{printed}"
        );
    }

    #[test]
    fn the_list_is_bounded_and_the_count_goes_on() {
        let mut log = OperatorLog::default();
        for k in 0..(OPERATOR_EVENTS_LISTED as u64 + 5) {
            log.push(&set(k, "controller.k1", 3.0, 3.0 + k as f64));
        }
        assert_eq!(log.events.len(), OPERATOR_EVENTS_LISTED);
        assert_eq!(log.count, OPERATOR_EVENTS_LISTED as u64 + 5);
        let end = log.config_at_end(&Config::default()).unwrap();
        assert_eq!(
            end.controller.k1,
            3.0 + (OPERATOR_EVENTS_LISTED + 4) as f64,
            "the last value, listed or not"
        );
    }
}
