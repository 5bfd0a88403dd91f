//! `afsmc soak`: the realtime loop for minutes or hours, optionally under load, judged
//! against a budget, with the machine's own timer measured alongside (the probe).
//! Writes `soak.json` (the run report plus the soak's environment, exceedance table and
//! per-minute maxima) and a readable `soak.md`.

use std::fmt::Write as _;
use std::path::Path;

use afsmc_config::Config;
use serde::Serialize;

use crate::launcher::LaunchOutcome;
use crate::record::{Report, Stats};
use crate::timing::Hist;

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
    pub priority: u8,
    pub affinity: String,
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
            affinity: if rt.pin_cpu {
                format!("both processes and the probe on CPU {}", rt.cpu)
            } else {
                "unpinned".into()
            },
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

/// `soak.json`: the run report and the soak's own sections.
#[derive(Clone, Debug, Serialize)]
pub struct SoakReport {
    #[serde(flatten)]
    pub report: Report,
    pub environment: Environment,
    pub exceedance: Vec<Exceedance>,
    pub per_minute_max_lateness_us: Vec<f64>,
    pub per_minute_max_probe_us: Vec<f64>,
    pub lateness_histogram_us: Vec<(f64, u64)>,
    pub probe_histogram_us: Vec<(f64, u64)>,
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
        let t = &report.timing;
        let ticks = lt.lateness.count().max(1) as f64 + t.overruns as f64;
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
                what: "deadline misses per million ticks".into(),
                measured: Some(t.deadline_misses as f64 * 1e6 / ticks),
                budget: b.misses_per_million_budget,
                pass: (t.deadline_misses as f64 * 1e6 / ticks) <= b.misses_per_million_budget,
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
                format!("{}, priority {}", e.scheduling, e.priority),
            ),
            ("affinity", e.affinity.clone()),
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
        if let Some(q) = &t.loop_over_probe {
            let _ = writeln!(
                s,
                "\nLoop lateness over probe lateness: p50 {:.2}, p99 {:.2}, p99.9 {:.2}.",
                q.p50, q.p99, q.p999
            );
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
