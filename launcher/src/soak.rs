//! `afsmc soak`: the realtime loop for minutes or hours, optionally under load, judged
//! against a budget, with the machine's own timer measured alongside (the probe).
//! Writes `soak.json` (the run report plus the soak's environment, exceedance table and
//! per-minute maxima) and a readable `soak.md`.

use std::fmt::Write as _;
use std::path::Path;

use afsmc_config::Config;
use serde::Serialize;

use crate::ipc_probe::{Grid, IpcProbe};
use crate::launcher::LaunchOutcome;
use crate::record::{Ratio, Report, Stats};
use crate::timing::{Hist, Miss};

/// The version of `soak.json`'s own sections (docs/report.md). Version 2: the bare-IPC
/// probe, the attribution of misses, and the misses check judged on our misses only.
pub const SOAK_SCHEMA: &str = "afsmc-soak/5";

/// The largest of our misses listed in soak.md and soak.json.
pub const LARGEST_LISTED: usize = 10;

/// What the machine and the process set-up were.
#[derive(Clone, Debug, Serialize)]
pub struct Environment {
    pub cpu_model: String,
    pub cpus: usize,
    pub kernel: String,
    pub kernel_version: String,
    pub preemption: String,
    pub governor: String,
    pub scheduling: String,
    /// The plant's SCHED_FIFO priority (with the timer probe and the IPC probe's ping).
    pub priority: u8,
    /// The controller's (with the IPC probe's echo): one below the plant's under SCHED_FIFO.
    pub controller_priority: u8,
    pub affinity: String,
    /// realtime.controller-spin-us (0: the controller blocks until the state comes).
    pub controller_spin_us: u64,
    pub memory_locking: bool,
    pub load_threads: usize,
    /// Settings that could not be applied (from the children's logs).
    pub refused: Vec<String>,
}

fn read(path: &str) -> Option<String> {
    std::fs::read_to_string(path)
        .ok()
        .map(|s| s.trim().to_string())
}

impl Environment {
    /// Reads the machine's facts; `logs` are the children's log files (for refusals).
    pub fn probe(config: &Config, load_threads: usize, logs: &[&Path]) -> Self {
        let cpu_model = read("/proc/cpuinfo")
            .and_then(|c| {
                c.lines()
                    .find(|l| l.starts_with("model name"))
                    .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
            })
            .unwrap_or_else(|| "unknown".into());
        let kernel_version = read("/proc/sys/kernel/version").unwrap_or_default();
        let preemption = read("/sys/kernel/debug/sched/preempt")
            .map(|p| format!("{p} (sched/preempt)"))
            .unwrap_or_else(|| {
                ["PREEMPT_RT", "PREEMPT_DYNAMIC", "PREEMPT"]
                    .iter()
                    .find(|w| kernel_version.contains(*w))
                    .map_or_else(
                        || "none stated in the kernel version".into(),
                        |w| w.to_string(),
                    )
            });
        let rt = &config.realtime;
        let refused = logs
            .iter()
            .filter_map(|p| std::fs::read_to_string(p).ok())
            .flat_map(|text| {
                text.lines()
                    .filter(|l| l.contains("cannot "))
                    .map(str::to_owned)
                    .collect::<Vec<_>>()
            })
            .collect();
        Self {
            cpu_model,
            cpus: std::thread::available_parallelism().map_or(0, |n| n.get()),
            kernel: read("/proc/sys/kernel/osrelease").unwrap_or_default(),
            kernel_version,
            preemption,
            governor: read("/sys/devices/system/cpu/cpu0/cpufreq/scaling_governor")
                .unwrap_or_else(|| "not exposed (no cpufreq; typical of a VM)".into()),
            scheduling: if rt.fifo_priority > 0 {
                "SCHED_FIFO".into()
            } else {
                "SCHED_OTHER (normal)".into()
            },
            priority: rt.fifo_priority,
            controller_priority: rt.controller_fifo_priority(),
            affinity: match (rt.pin_cpu, rt.controller_cpu) {
                (true, Some(c)) if c != rt.cpu => format!(
                    "the plant, the timer probe and the IPC probe's ping on CPU {}; the \
                     controller and the IPC probe's echo on CPU {c}",
                    rt.cpu
                ),
                (true, _) => format!(
                    "both processes, the timer probe and the IPC probe's two threads on CPU {}",
                    rt.cpu
                ),
                (false, _) => "unpinned".into(),
            },
            controller_spin_us: rt.controller_spin_us,
            memory_locking: rt.mlockall,
            load_threads,
            refused,
        }
    }
}

/// Counts above the thresholds that matter for a 1 kHz loop.
#[derive(Clone, Debug, Serialize)]
pub struct Exceedance {
    pub quantity: &'static str,
    pub count: u64,
    pub over_50us: u64,
    pub over_100us: u64,
    pub over_one_period: u64,
}

fn exceedance(quantity: &'static str, h: &Hist, period_ns: u64) -> Exceedance {
    Exceedance {
        quantity,
        count: h.count(),
        over_50us: h.count_above(50_000),
        over_100us: h.count_above(100_000),
        over_one_period: h.count_above(period_ns),
    }
}

/// One line of the verdict.
#[derive(Clone, Debug, Serialize)]
pub struct Check {
    pub what: String,
    pub measured: Option<f64>,
    pub budget: f64,
    pub pass: bool,
}

/// The bare-IPC probe's section of soak.json.
#[derive(Clone, Debug, Serialize)]
pub struct IpcProbeReport {
    /// `interleaved`, `concurrent` or `off` (soak.ipc-probe).
    pub mode: &'static str,
    /// Its exchanges' offset after the plant's deadlines (µs).
    pub offset_us: f64,
    /// Whether the plant's tick grid was found (else the probe ran at a phase of its own).
    pub grid_found: bool,
    pub exchanges: u64,
    pub answered: u64,
    pub missed: u64,
    pub skipped: u64,
    /// State published → answer received, of the exchanges answered in time (µs).
    pub round_trip_us: Option<Stats>,
    /// The loop's round trip over the probe's, at p50, p99 and p99.9.
    pub loop_over_ipc_probe: Option<Ratio>,
    /// Why the probe could not run, if it could not.
    pub failure: Option<String>,
}

/// A run of consecutive ticks that missed their deadline, all of them ours.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MissEpisode {
    pub first_tick: u64,
    pub last_tick: u64,
    pub ticks: u64,
    /// Of those, skipped (their deadline passed before the plant ran them).
    pub skipped: u64,
    /// The latest the plant woke for one of them (µs).
    pub max_lateness_us: f64,
    /// Of those, ticks the controller answered (it has a telemetry row for them).
    pub answered: u64,
    /// The longest the controller took to wake after one of their states was published
    /// (µs); `None` when it answered none of them.
    pub max_state_age_us: Option<f64>,
    /// The longest the control law took for one of them (µs).
    pub max_compute_us: Option<f64>,
    /// The longest hold-off a timer probe saw beside one of them (µs): a wake-up later
    /// than [`crate::timing::HOLD_OFF_NS`], within the miss's window; `None` if none.
    pub max_probe_held_off_us: Option<f64>,
}

/// Where our misses lost their time: the leg of the round trip that overran.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct OursByLeg {
    /// The plant skipped the tick: it woke only after the next tick's deadline (an overrun,
    /// docs/wire.md §5.4), so no state was published for it.
    pub plant_skipped: u64,
    /// The controller woke after the deadline had passed (state age + law ≥ the control
    /// deadline): it was not run in time after the state's notification.
    pub controller_woke_late: u64,
    /// The controller answered within the deadline, but the plant had not taken the
    /// control by then: the control's notification, or the plant's wake-up on it, was late.
    pub control_reached_the_plant_late: u64,
    /// The controller has no row for the tick: it never saw that state (a newer one had
    /// come, or it was not running), or its row was lost.
    pub unanswered: u64,
    /// The controller rejected the state (no law ran).
    pub rejected: u64,
}

impl OursByLeg {
    pub fn of(ours: &[Miss], deadline_ns: u64) -> Self {
        let mut by = Self::default();
        for m in ours {
            match m.controller {
                _ if m.skipped => by.plant_skipped += 1,
                None => by.unanswered += 1,
                Some(c) if c.rejected => by.rejected += 1,
                Some(c) if c.state_age_ns + c.compute_ns >= deadline_ns => {
                    by.controller_woke_late += 1;
                }
                Some(_) => by.control_reached_the_plant_late += 1,
            }
        }
        by
    }
}

/// The deadline misses, each classed as a platform stall or ours.
#[derive(Clone, Debug, Serialize)]
pub struct MissAttribution {
    pub total: u64,
    /// Not explained by a stall the timer probe saw: the misses the budget is judged on.
    pub ours: u64,
    /// The timer probe saw a stall beyond the control deadline in the miss's window.
    pub platform: u64,
    /// The stall threshold: timing.control-deadline-ns (µs).
    pub stall_threshold_us: f64,
    /// The window around tick k in which a stall makes its miss the platform's, in
    /// periods of the tick's own period [k·T, (k+1)·T): this many before and after.
    pub window_periods: u64,
    /// Stalls the timer probe saw (beyond the threshold).
    pub probe_stalls: u64,
    /// Stalls the second timer probe saw on the controller's own CPU, when the controller
    /// has one (`realtime.controller-cpu`); `None` when it shares the plant's.
    pub controller_cpu_probe_stalls: Option<u64>,
    /// Whether the plant's tick grid was found; without it every miss is counted ours.
    pub grid_found: bool,
    /// Tick 0's deadline on the grid, CLOCK_MONOTONIC (ns): tick k is due at
    /// origin + k·T, to find a miss in a scheduler trace of the same clock.
    pub grid_origin_ns: Option<u64>,
    /// Misses beyond the [`crate::timing::MAX_MISSES`] kept: not classed, counted ours.
    pub not_classed: u64,
    /// Our misses kept (all but `not_classed`), by the leg that overran.
    pub ours_by_leg: OursByLeg,
    /// A timer probe wake-up later than this is a hold-off (µs): the CPU was taken from a
    /// thread at the loop's policy for at least so long.
    pub hold_off_threshold_us: f64,
    /// Hold-offs the timer probes saw (later than the hold-off threshold, not beyond the
    /// stall threshold), on the plant's CPU and, when it has its own, the controller's.
    pub probe_hold_offs: u64,
    /// Hold-offs beyond the [`crate::timing::MAX_STALLS`] each probe keeps: counted in
    /// `probe_hold_offs`, but not looked for beside a miss (soak.md says so).
    #[serde(skip)]
    pub probe_hold_offs_not_kept: u64,
    /// Whether the hold-offs of the timer probe on the controller's own CPU are asked too:
    /// not when the controller busy-waits (`realtime.controller-spin-us`), since its spin
    /// holds that CPU at the probe's policy (soak.md says so).
    #[serde(skip)]
    pub controller_cpu_hold_offs_asked: bool,
    /// Of our misses kept, those with a hold-off within their window: the CPU was taken
    /// beside them, for less than the control deadline at the probe's own moment.
    pub ours_beside_a_hold_off: u64,
    /// The largest runs of our misses (longest first, then latest), at most
    /// [`LARGEST_LISTED`].
    pub largest_ours: Vec<MissEpisode>,
}

/// Which misses are platform stalls: a miss at tick k (of the grid's epoch) is one when a
/// stall interval (start, end) of the timer probe overlaps
/// [origin + (k − w)·T, origin + (k + 1 + w)·T), w = `window_periods`. `stalls` are in time
/// order and do not overlap (the probe is one thread). Misses of another epoch (a restarted
/// plant: another grid) are never the platform's.
pub fn platform_stalls(
    misses: &[Miss],
    grid: Option<Grid>,
    stalls: &[(u64, u64)],
    period_ns: u64,
    window_periods: u64,
) -> Vec<bool> {
    misses
        .iter()
        .map(|m| longest_overlap(m, grid, stalls, period_ns, window_periods).is_some())
        .collect()
}

/// The longest of `intervals` (in time order, not overlapping) that overlaps the miss's
/// window (as [`platform_stalls`] defines it), as its length in ns; `None` if none does,
/// or if the miss is not of the grid's epoch.
pub fn longest_overlap(
    m: &Miss,
    grid: Option<Grid>,
    intervals: &[(u64, u64)],
    period_ns: u64,
    window_periods: u64,
) -> Option<u64> {
    let g = grid.filter(|g| g.epoch == m.epoch)?;
    let start = (g.origin_ns + m.seq * period_ns).saturating_sub(window_periods * period_ns);
    let end = g.origin_ns + (m.seq + 1 + window_periods) * period_ns;
    // The intervals that begin before the window ends; of them, those that end after it
    // begins are the last ones (their ends rise too).
    let before_end = intervals.partition_point(|&(s, _)| s < end);
    intervals[..before_end]
        .iter()
        .rev()
        .take_while(|&&(_, e)| e > start)
        .map(|&(s, e)| e - s)
        .max()
}

/// Our misses as runs of consecutive ticks, the largest first.
/// `hold_offs[i]` is the longest probe hold-off beside `ours[i]` (ns), if any.
pub fn largest_episodes(
    ours: &[Miss],
    hold_offs: &[Option<u64>],
    limit: usize,
) -> Vec<MissEpisode> {
    let mut episodes: Vec<MissEpisode> = Vec::new();
    let mut last: Option<(u64, u64)> = None;
    let max = |a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(a), Some(b)) => Some(a.max(b)),
        (a, b) => a.or(b),
    };
    for (i, m) in ours.iter().enumerate() {
        let held_off_us = hold_offs.get(i).copied().flatten().map(|h| h as f64 / 1e3);
        let lateness_us = m.lateness_ns as f64 / 1e3;
        let age_us = m.controller.map(|c| c.state_age_ns as f64 / 1e3);
        let compute_us = m
            .controller
            .filter(|c| !c.rejected)
            .map(|c| c.compute_ns as f64 / 1e3);
        match episodes.last_mut() {
            Some(e) if last == Some((m.epoch, m.seq.wrapping_sub(1))) => {
                e.last_tick = m.seq;
                e.ticks += 1;
                e.skipped += u64::from(m.skipped);
                e.max_lateness_us = e.max_lateness_us.max(lateness_us);
                e.answered += u64::from(m.controller.is_some());
                e.max_state_age_us = max(e.max_state_age_us, age_us);
                e.max_compute_us = max(e.max_compute_us, compute_us);
                e.max_probe_held_off_us = max(e.max_probe_held_off_us, held_off_us);
            }
            _ => episodes.push(MissEpisode {
                first_tick: m.seq,
                last_tick: m.seq,
                ticks: 1,
                skipped: u64::from(m.skipped),
                max_lateness_us: lateness_us,
                answered: u64::from(m.controller.is_some()),
                max_state_age_us: age_us,
                max_compute_us: compute_us,
                max_probe_held_off_us: held_off_us,
            }),
        }
        last = Some((m.epoch, m.seq));
    }
    episodes.sort_by(|a, b| {
        b.ticks
            .cmp(&a.ticks)
            .then(b.max_lateness_us.total_cmp(&a.max_lateness_us))
            .then(a.first_tick.cmp(&b.first_tick))
    });
    episodes.truncate(limit);
    episodes
}

fn ratio(a: &Option<Stats>, b: &Option<Stats>) -> Option<Ratio> {
    match (a, b) {
        (Some(a), Some(b)) if b.p50 > 0.0 && b.p99 > 0.0 && b.p999 > 0.0 => Some(Ratio {
            p50: a.p50 / b.p50,
            p99: a.p99 / b.p99,
            p999: a.p999 / b.p999,
        }),
        _ => None,
    }
}

fn ipc_probe_report(p: &IpcProbe, loop_round_trip: &Option<Stats>) -> IpcProbeReport {
    let round_trip_us = p.round_trip.stats(1e3);
    IpcProbeReport {
        mode: p.mode.name(),
        offset_us: p.offset_ns as f64 / 1e3,
        grid_found: p.grid.is_some(),
        exchanges: p.exchanges,
        answered: p.answered,
        missed: p.missed,
        skipped: p.skipped,
        loop_over_ipc_probe: ratio(loop_round_trip, &round_trip_us),
        round_trip_us,
        failure: p.failure.clone(),
    }
}

/// `soak.json`: the run report and the soak's own sections.
#[derive(Clone, Debug, Serialize)]
pub struct SoakReport {
    /// [`SOAK_SCHEMA`]: the version of the sections below (`schema` is report.json's).
    pub soak_schema: &'static str,
    #[serde(flatten)]
    pub report: Report,
    pub environment: Environment,
    pub exceedance: Vec<Exceedance>,
    pub per_minute_max_lateness_us: Vec<f64>,
    pub per_minute_max_probe_us: Vec<f64>,
    pub lateness_histogram_us: Vec<(f64, u64)>,
    pub probe_histogram_us: Vec<(f64, u64)>,
    pub round_trip_histogram_us: Vec<(f64, u64)>,
    pub ipc_probe_histogram_us: Vec<(f64, u64)>,
    /// The bare-IPC probe beside the loop.
    pub ipc_probe: Option<IpcProbeReport>,
    /// The deadline misses, ours and the platform's.
    pub misses: MissAttribution,
    pub verdict: Vec<Check>,
    /// The tick at which the pendulum fell (the soak ended early), if it did.
    pub fallen_at_tick: Option<u64>,
    pub pass: bool,
}

impl SoakReport {
    pub fn new(
        config: &Config,
        report: Report,
        outcome: &LaunchOutcome,
        environment: Environment,
    ) -> Self {
        let period = config.timing.period_ns;
        let lt = &outcome.loop_timing;
        let mut exceedance = vec![
            exceedance("loop tick lateness", &lt.lateness, period),
            exceedance("round trip", &lt.round_trip, period),
        ];
        if let Some(p) = &outcome.probe {
            exceedance.push(exceedance_probe(&p.lateness, period));
        }
        if let Some(p) = &outcome.ipc_probe {
            exceedance.push(self::exceedance(
                "IPC probe round trip",
                &p.round_trip,
                period,
            ));
        }
        let t = &report.timing;
        let ticks = lt.lateness.count().max(1) as f64 + t.overruns as f64;
        let grid = outcome.ipc_probe.as_ref().and_then(|p| p.grid);
        let stalls: &[(u64, u64)] = outcome.probe.as_ref().map_or(&[], |p| &p.stalls);
        let window_periods = 1;
        let mut classed = platform_stalls(&lt.misses, grid, stalls, period, window_periods);
        // A controller on a CPU of its own has a timer probe there too: a stall of either
        // CPU makes the miss the platform's.
        if let Some(p) = &outcome.controller_cpu_probe {
            let there = platform_stalls(&lt.misses, grid, &p.stalls, period, window_periods);
            for (c, t) in classed.iter_mut().zip(there) {
                *c |= t;
            }
        }
        let platform = classed.iter().filter(|&&p| p).count() as u64;
        let ours_kept: Vec<Miss> = lt
            .misses
            .iter()
            .zip(&classed)
            .filter(|(_, &p)| !p)
            .map(|(m, _)| *m)
            .collect();
        // The longest hold-off either probe saw beside each of ours. With a busy-wait the
        // controller and the IPC probe's echo thread hold their CPU at the probe's policy
        // for up to twice the spin: a hold-off of the probe there may be our own, so only
        // the plant's CPU is asked then.
        let spin = config.realtime.controller_spin_us > 0;
        let probes = [
            outcome.probe.as_ref(),
            outcome.controller_cpu_probe.as_ref().filter(|_| !spin),
        ];
        let hold_offs: Vec<Option<u64>> = ours_kept
            .iter()
            .map(|m| {
                probes
                    .iter()
                    .flatten()
                    .filter_map(|p| longest_overlap(m, grid, &p.hold_offs, period, window_periods))
                    .max()
            })
            .collect();
        // Misses beyond those kept cannot be classed: they count as ours.
        let ours = t.deadline_misses.saturating_sub(platform);
        let misses = MissAttribution {
            total: t.deadline_misses,
            ours,
            platform,
            stall_threshold_us: config.timing.control_deadline_ns as f64 / 1e3,
            window_periods,
            probe_stalls: outcome
                .probe
                .as_ref()
                .map_or(0, |p| p.stalls.len() as u64 + p.stalls_not_kept),
            controller_cpu_probe_stalls: outcome
                .controller_cpu_probe
                .as_ref()
                .map(|p| p.stalls.len() as u64 + p.stalls_not_kept),
            grid_found: grid.is_some(),
            grid_origin_ns: grid.map(|g| g.origin_ns),
            not_classed: t.deadline_misses.saturating_sub(lt.misses.len() as u64),
            ours_by_leg: OursByLeg::of(&ours_kept, config.timing.control_deadline_ns),
            hold_off_threshold_us: crate::timing::HOLD_OFF_NS as f64 / 1e3,
            probe_hold_offs: probes
                .iter()
                .flatten()
                .map(|p| p.hold_offs.len() as u64 + p.hold_offs_not_kept)
                .sum(),
            probe_hold_offs_not_kept: probes.iter().flatten().map(|p| p.hold_offs_not_kept).sum(),
            controller_cpu_hold_offs_asked: outcome.controller_cpu_probe.is_some() && !spin,
            ours_beside_a_hold_off: hold_offs.iter().filter(|h| h.is_some()).count() as u64,
            largest_ours: largest_episodes(&ours_kept, &hold_offs, LARGEST_LISTED),
        };
        let ours_per_million = ours as f64 * 1e6 / ticks;
        let b = &config.soak;
        let p99 = |s: &Option<Stats>| s.as_ref().map(|s| s.p99);
        let verdict = vec![
            Check {
                what: "loop tick lateness p99 (µs)".into(),
                measured: p99(&t.tick_lateness_us),
                budget: b.lateness_p99_budget_us,
                pass: p99(&t.tick_lateness_us).is_some_and(|v| v <= b.lateness_p99_budget_us),
            },
            Check {
                what: "round trip p99 (µs)".into(),
                measured: p99(&t.round_trip_us),
                budget: b.round_trip_p99_budget_us,
                pass: p99(&t.round_trip_us).is_some_and(|v| v <= b.round_trip_p99_budget_us),
            },
            Check {
                what: format!(
                    "our deadline misses per million ticks ({ours} ours, {platform} platform \
                     stalls aside)"
                ),
                measured: Some(ours_per_million),
                budget: b.misses_per_million_budget,
                pass: ours_per_million <= b.misses_per_million_budget,
            },
        ];
        let pass = verdict.iter().all(|c| c.pass)
            && !report.interrupted
            && outcome.fallen_at.is_none()
            && outcome.failure.is_none();
        Self {
            per_minute_max_lateness_us: lt.lateness_per_minute.max_us.clone(),
            per_minute_max_probe_us: outcome
                .probe
                .as_ref()
                .map(|p| p.per_minute.max_us.clone())
                .unwrap_or_default(),
            lateness_histogram_us: lt.lateness.buckets_us(),
            probe_histogram_us: outcome
                .probe
                .as_ref()
                .map(|p| p.lateness.buckets_us())
                .unwrap_or_default(),
            round_trip_histogram_us: lt.round_trip.buckets_us(),
            ipc_probe_histogram_us: outcome
                .ipc_probe
                .as_ref()
                .map(|p| p.round_trip.buckets_us())
                .unwrap_or_default(),
            ipc_probe: outcome
                .ipc_probe
                .as_ref()
                .map(|p| ipc_probe_report(p, &t.round_trip_us)),
            misses,
            soak_schema: SOAK_SCHEMA,
            report,
            environment,
            exceedance,
            verdict,
            fallen_at_tick: outcome.fallen_at,
            pass,
        }
    }

    pub fn write_json(&self, path: &Path) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        std::fs::write(path, text + "\n")
    }

    /// The readable version.
    pub fn markdown(&self, command: &str) -> String {
        let mut s = String::new();
        let r = &self.report;
        let e = &self.environment;
        let _ = writeln!(
            s,
            "# Soak: {} s of the realtime loop at {} Hz\n",
            r.duration_s,
            1e9 / r.period_ns as f64
        );
        let _ = writeln!(s, "Command: `{command}`\n");
        let _ = writeln!(
            s,
            "Verdict: **{}**{}\n",
            if self.pass { "PASS" } else { "FAIL" },
            if r.interrupted { " (interrupted)" } else { "" }
        );
        if let Some(k) = self.fallen_at_tick {
            let _ = writeln!(s, "The pendulum fell at tick {k}: the soak ended early.\n");
        }
        let _ = writeln!(s, "| check | measured | budget | |\n|---|---|---|---|");
        for c in &self.verdict {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} |",
                c.what,
                c.measured.map_or("—".into(), |v| format!("{v:.1}")),
                c.budget,
                if c.pass { "pass" } else { "FAIL" }
            );
        }
        let _ = writeln!(s, "\n## Environment\n");
        let _ = writeln!(s, "| | |\n|---|---|");
        for (k, v) in [
            ("CPU", format!("{} ({} CPUs)", e.cpu_model, e.cpus)),
            ("kernel", format!("{} — {}", e.kernel, e.kernel_version)),
            ("preemption", e.preemption.clone()),
            ("CPU governor", e.governor.clone()),
            (
                "scheduling",
                if e.priority > 0 {
                    format!(
                        "{}, priority {} (the plant, the IPC probe's ping, the timer probe \
                         on the plant's CPU); {} (the controller, the IPC probe's echo, the \
                         timer probe on the controller's own CPU if it has one)",
                        e.scheduling, e.priority, e.controller_priority
                    )
                } else {
                    e.scheduling.clone()
                },
            ),
            ("affinity", e.affinity.clone()),
            (
                "controller busy-wait",
                if e.controller_spin_us > 0 {
                    format!(
                        "{} µs each side of the expected state",
                        e.controller_spin_us
                    )
                } else {
                    "off (it blocks until the state's event)".into()
                },
            ),
            ("memory locking", e.memory_locking.to_string()),
            ("load threads", e.load_threads.to_string()),
        ] {
            let _ = writeln!(s, "| {k} | {v} |");
        }
        for refusal in &e.refused {
            let _ = writeln!(s, "\nRefused: {refusal}");
        }
        let _ = writeln!(s, "\n## Timing (µs; compute in ns)\n");
        let _ = writeln!(s, "| quantity | count | min | mean | p50 | p90 | p99 | p99.9 | max |\n|---|---|---|---|---|---|---|---|---|");
        let t = &r.timing;
        for (name, st) in [
            ("loop tick lateness", &t.tick_lateness_us),
            ("timer probe lateness", &t.probe_lateness_us),
            ("period error", &t.period_error_us),
            ("round trip", &t.round_trip_us),
            ("state age", &t.state_age_us),
            ("compute (ns)", &t.compute_ns),
        ] {
            if let Some(x) = st {
                let _ = writeln!(
                    s,
                    "| {name} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
                    x.count, x.min, x.mean, x.p50, x.p90, x.p99, x.p999, x.max
                );
            }
        }
        if let Some(x) = self
            .ipc_probe
            .as_ref()
            .and_then(|p| p.round_trip_us.as_ref())
        {
            let _ = writeln!(
                s,
                "| IPC probe round trip | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
                x.count, x.min, x.mean, x.p50, x.p90, x.p99, x.p999, x.max
            );
        }
        if let Some(q) = &t.loop_over_probe {
            let _ = writeln!(
                s,
                "\nLoop lateness over probe lateness: p50 {:.2}, p99 {:.2}, p99.9 {:.2}.",
                q.p50, q.p99, q.p999
            );
        }
        if let Some(p) = &self.ipc_probe {
            let _ = write!(
                s,
                "\nIPC probe ({}, {:.0} µs after the plant's deadlines{}): {} exchanges, {} answered within the control deadline, {} missed, {} skipped.",
                p.mode,
                p.offset_us,
                if p.grid_found { "" } else { "; the plant's grid was not found, so at a phase of its own" },
                p.exchanges,
                p.answered,
                p.missed,
                p.skipped
            );
            if let Some(q) = &p.loop_over_ipc_probe {
                let _ = write!(
                    s,
                    " Loop round trip over IPC-probe round trip: p50 {:.2}, p99 {:.2}, p99.9 {:.2}.",
                    q.p50, q.p99, q.p999
                );
            }
            if let Some(f) = &p.failure {
                let _ = write!(s, " The probe could not run: {f}.");
            }
            let _ = writeln!(s);
        }
        if let Some(r) = &t.recording {
            let _ = writeln!(
                s,
                "\nRecording, measured in the same run: publishing a telemetry row takes {:.0} ns on average ({:.0} ns at most) of the controller's tick, after the control is sent; the control law itself takes {} ns on average.",
                r.telemetry_publish_mean_ns,
                r.telemetry_publish_max_ns,
                r.compute_mean_ns.map_or_else(|| "—".to_string(), |c| format!("{c:.0}"))
            );
        }
        let _ = writeln!(
            s,
            "\nDeadline misses {} (first at ticks {}; worst at tick {}), skipped ticks {}, lost samples {}, duplicates {}, out of order or after their deadline {}, lost telemetry rows {}.",
            t.deadline_misses,
            if t.first_miss_ticks.is_empty() { "none".to_string() } else { t.first_miss_ticks.iter().map(u64::to_string).collect::<Vec<_>>().join(", ") },
            t.worst_miss_tick.map_or_else(|| "none".to_string(), |k| k.to_string()),
            t.overruns, t.lost_samples, t.duplicate_samples, t.out_of_order_samples, t.lost_telemetry_rows
        );
        let m = &self.misses;
        let _ = writeln!(
            s,
            "\n## Misses attributed\n\nOf {} deadline misses, {} are platform stalls and {} are ours. A miss at tick k is a platform stall when the timer probe, on the plant's CPU with its policy (and a second one on the controller's CPU when the controller has its own), woke more than {:.0} µs (the control deadline) late at a moment within tick k's period widened by {} period on each side; otherwise it is ours.{}{} The budget is judged on ours. The timer probe saw {} such stalls{}.",
            m.total,
            m.platform,
            m.ours,
            m.stall_threshold_us,
            m.window_periods,
            if m.grid_found { "" } else { " The plant's tick grid was not found, so every miss is counted ours." },
            if m.not_classed > 0 { format!(" {} misses beyond those kept could not be classed and are counted ours.", m.not_classed) } else { String::new() },
            m.probe_stalls,
            m.controller_cpu_probe_stalls.map_or_else(String::new, |n| format!(", the one on the controller's CPU {n}"))
        );
        if m.ours > 0 {
            let b = &m.ours_by_leg;
            let _ = writeln!(
                s,
                "\nWhere our misses lost their time (from the plant's row and the controller's row of each missed tick): the plant skipped the tick (it woke only after the next tick's deadline) in {}; the controller woke after the control deadline had passed in {}; it answered within the deadline but the plant had not taken the control by then in {}; it has no row for the tick (it never saw that state) in {}; it rejected the state in {}.",
                b.plant_skipped, b.controller_woke_late, b.control_reached_the_plant_late, b.unanswered, b.rejected
            );
            if m.grid_found {
                let _ = writeln!(
                    s,
                    "\nOf our misses, {} had a timer probe held off beside them: it woke more than {:.0} µs (but not more than the deadline) late within the miss's window, so at that moment something else held the CPU at the loop's policy (another process, the kernel, the hypervisor, or one of the loop's own threads), for less than the deadline at the probe's one moment per period but possibly longer at the loop's. The probes saw {} such hold-offs in the whole run{}{}.",
                    m.ours_beside_a_hold_off,
                    m.hold_off_threshold_us,
                    m.probe_hold_offs,
                    if m.probe_hold_offs_not_kept > 0 { format!(" ({} beyond those kept, not looked for beside a miss)", m.probe_hold_offs_not_kept) } else { String::new() },
                    if m.controller_cpu_probe_stalls.is_some() && !m.controller_cpu_hold_offs_asked { "; the probe on the controller's CPU is not asked, since the controller's busy-wait holds that CPU at its policy" } else { "" }
                );
            } else {
                let _ = writeln!(
                    s,
                    "\nWithout the plant's grid, the hold-offs beside our misses cannot be told."
                );
            }
        }
        if !m.largest_ours.is_empty() {
            let _ = writeln!(
                s,
                "\nThe largest of our misses (runs of consecutive missed ticks):\n\n| ticks | missed ticks | of them skipped | latest plant wake-up (µs) | answered by the controller | its longest wake after the state (µs) | its longest law (µs) | longest probe hold-off beside them (µs) |\n|---|---|---|---|---|---|---|---|"
            );
            let us = |v: Option<f64>| v.map_or_else(|| "—".to_string(), |v| format!("{v:.1}"));
            for e in &m.largest_ours {
                let span = if e.first_tick == e.last_tick {
                    e.first_tick.to_string()
                } else {
                    format!("{}–{}", e.first_tick, e.last_tick)
                };
                let _ = writeln!(
                    s,
                    "| {span} | {} | {} | {:.1} | {} | {} | {} | {} |",
                    e.ticks,
                    e.skipped,
                    e.max_lateness_us,
                    e.answered,
                    us(e.max_state_age_us),
                    us(e.max_compute_us),
                    us(e.max_probe_held_off_us)
                );
            }
        }
        let _ = writeln!(s, "\n## Exceedances\n\n| quantity | count | > 50 µs | > 100 µs | > 1 period |\n|---|---|---|---|---|");
        for x in &self.exceedance {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} |",
                x.quantity, x.count, x.over_50us, x.over_100us, x.over_one_period
            );
        }
        let _ = writeln!(s, "\n## Per-minute maxima (µs)\n\n| minute | loop lateness | probe lateness |\n|---|---|---|");
        for (i, l) in self.per_minute_max_lateness_us.iter().enumerate() {
            let p = self
                .per_minute_max_probe_us
                .get(i)
                .map_or("—".into(), |v| format!("{v:.1}"));
            let _ = writeln!(s, "| {i} | {l:.1} | {p} |");
        }
        s
    }
}

fn exceedance_probe(h: &Hist, period_ns: u64) -> Exceedance {
    exceedance("timer probe lateness", h, period_ns)
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: u64 = 1_000_000;

    fn miss(seq: u64) -> Miss {
        Miss {
            epoch: 7,
            seq,
            lateness_ns: seq as i64,
            skipped: false,
            round_trip_ns: 0,
            controller: None,
        }
    }

    #[test]
    fn our_misses_are_classed_by_the_leg_that_overran() {
        let side = |age_us: u64, rejected: bool| {
            Some(crate::timing::ControllerSide {
                epoch: 7,
                seq: 0,
                state_age_ns: age_us * 1000,
                compute_ns: 2000,
                rejected,
            })
        };
        let mut ours: Vec<Miss> = (0..6).map(miss).collect();
        ours[0].controller = side(799, false); // 799 + 2 µs ≥ 800 µs
        ours[1].controller = side(900, false);
        ours[2].controller = side(30, false);
        ours[3].controller = side(30, true);
        ours[5].skipped = true;
        let by = OursByLeg::of(&ours, 800_000);
        assert_eq!(
            by,
            OursByLeg {
                plant_skipped: 1,
                controller_woke_late: 2,
                control_reached_the_plant_late: 1,
                unanswered: 1,
                rejected: 1,
            }
        );
        let e = largest_episodes(&ours, &[], 1);
        assert_eq!((e[0].ticks, e[0].answered), (6, 4));
        assert_eq!(e[0].max_state_age_us, Some(900.0));
        // A rejected state ran no law: its compute is not the law's.
        assert_eq!(e[0].max_compute_us, Some(2.0));
    }

    #[test]
    fn a_miss_is_the_platforms_only_when_a_stall_overlaps_its_window() {
        let grid = Some(Grid {
            epoch: 7,
            origin_ns: 10 * T,
        });
        // A stall of 3 periods over ticks 100–102, and a short one inside tick 200.
        let stalls = [
            (10 * T + 100 * T + T / 2, 10 * T + 103 * T),
            (10 * T + 200 * T + 100, 10 * T + 200 * T + 900_000),
        ];
        let misses: Vec<Miss> = [98, 99, 101, 104, 105, 199, 201, 202, 300]
            .into_iter()
            .map(miss)
            .collect();
        let classed = platform_stalls(&misses, grid, &stalls, T, 1);
        // Tick 98's window ends at tick 100's start; tick 104's begins at 103's.
        assert_eq!(
            classed,
            vec![false, true, true, false, false, true, true, false, false]
        );
        // Another epoch (a restarted plant) or no grid: never the platform's.
        let other = [Miss {
            epoch: 8,
            ..miss(101)
        }];
        assert_eq!(platform_stalls(&other, grid, &stalls, T, 1), vec![false]);
        assert_eq!(
            platform_stalls(&misses[..2], None, &stalls, T, 1),
            vec![false, false]
        );
        // Ours + platform = every miss, whatever the window.
        for w in 0..3 {
            assert_eq!(
                platform_stalls(&misses, grid, &stalls, T, w).len(),
                misses.len()
            );
        }
    }

    #[test]
    fn the_longest_hold_off_within_a_miss_window_is_found_and_none_outside_it() {
        let grid = Some(Grid {
            epoch: 7,
            origin_ns: 10 * T,
        });
        let at = |k: u64, offset: u64| 10 * T + k * T + offset;
        // Hold-offs of 300 µs in tick 49, 250 µs and 400 µs in ticks 50 and 51, 600 µs in 53.
        let hold_offs = [
            (at(49, 100_000), at(49, 400_000)),
            (at(50, 700_000), at(50, 950_000)),
            (at(51, 100_000), at(51, 500_000)),
            (at(53, 0), at(53, 600_000)),
        ];
        let longest = |seq: u64| longest_overlap(&miss(seq), grid, &hold_offs, T, 1);
        // Tick 50's window is ticks 49–51: 400 µs is the longest there.
        assert_eq!(longest(50), Some(400_000));
        // Tick 52's window (51–53) holds 400 µs and 600 µs.
        assert_eq!(longest(52), Some(600_000));
        // Tick 47's window (46–48) ends where tick 49's hold-off has not begun.
        assert_eq!(longest(47), None);
        assert_eq!(longest(55), None);
        let ours: Vec<Miss> = [50, 51, 55].into_iter().map(miss).collect();
        let held: Vec<Option<u64>> = ours
            .iter()
            .map(|m| longest_overlap(m, grid, &hold_offs, T, 1))
            .collect();
        let e = largest_episodes(&ours, &held, 10);
        assert_eq!(
            (e[0].first_tick, e[0].max_probe_held_off_us),
            (50, Some(400.0))
        );
        assert_eq!((e[1].first_tick, e[1].max_probe_held_off_us), (55, None));
    }

    #[test]
    fn our_misses_are_listed_as_runs_of_ticks_longest_first() {
        let mut ours: Vec<Miss> = [5, 6, 7, 20, 40, 41].into_iter().map(miss).collect();
        ours[1].skipped = true;
        let e = largest_episodes(&ours, &[], 2);
        assert_eq!(e.len(), 2);
        assert_eq!(
            (e[0].first_tick, e[0].last_tick, e[0].ticks, e[0].skipped),
            (5, 7, 3, 1)
        );
        assert_eq!((e[1].first_tick, e[1].ticks), (40, 2));
        let all = largest_episodes(&ours, &[], 10);
        assert_eq!(all.iter().map(|e| e.ticks).sum::<u64>(), ours.len() as u64);
    }
}
