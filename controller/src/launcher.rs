//! The two-process run: starts `afsmc-controller` and `plant-sim` as children on a fresh
//! instance, supervises them, drains both telemetry streams on its own schedule (it is not
//! woken per tick, so it does not slow lockstep), and joins them by (epoch, seq) into rows.

use std::collections::HashMap;
use std::fs::File;
use std::os::unix::process::ExitStatusExt as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use afsmc_common::iox::{self, IpcError, ServiceKind};
use afsmc_common::time::{tick_count, tick_time_s};
use afsmc_common::wire::{
    ControllerStatus, ControllerTelemetry, PlantStatus, PlantTelemetry, ServiceNames,
};
use afsmc_common::{flags, Config};

use crate::record::{event_kind, ChildExit, ControllerColumns, Faults, Row, Stats, Timing};

/// Why a two-process run could not be carried out.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// A daemon's executable is not where the launcher looks.
    #[error(
        "cannot find `{name}` next to this program (looked for {path}); build the whole workspace \
         first: cargo build --release --workspace"
    )]
    MissingBinary { name: &'static str, path: String },
    #[error("cannot start {name}: {source}")]
    Spawn {
        name: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot create the log file {path}: {source}")]
    Log {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// What a two-process run produced.
#[derive(Debug)]
pub struct LaunchOutcome {
    pub rows: Vec<Row>,
    pub timing: Timing,
    pub faults: Faults,
    pub fallen_at: Option<u64>,
    pub interrupted: bool,
    /// A child ended in a way that fails the run, said in words.
    pub failure: Option<String>,
}

/// Where the daemons' executables are: next to the running program.
pub fn binary_path(name: &'static str) -> Result<PathBuf, LaunchError> {
    let here = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf));
    let candidates = here
        .iter()
        .flat_map(|dir| [dir.join(name), dir.join("..").join(name)])
        .collect::<Vec<_>>();
    candidates
        .iter()
        .find(|p| p.is_file())
        .cloned()
        .ok_or_else(|| LaunchError::MissingBinary {
            name,
            path: candidates
                .first()
                .map_or_else(|| name.to_string(), |p| p.display().to_string()),
        })
}

/// A fresh instance name for one run.
pub fn fresh_instance() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    format!("run-{}-{nanos:09}", std::process::id())
}

struct Supervised {
    name: &'static str,
    child: Child,
    exit: Option<std::process::ExitStatus>,
    signalled_by_us: bool,
    /// Its death is already in the report.
    recorded: bool,
}

impl Supervised {
    fn poll(&mut self) -> bool {
        if self.exit.is_none() {
            if let Ok(Some(status)) = self.child.try_wait() {
                self.exit = Some(status);
            }
        }
        self.exit.is_some()
    }

    fn terminate(&mut self) {
        if !self.poll() {
            self.signalled_by_us = true;
            // SAFETY: kill(2) on our own child's pid with SIGTERM.
            unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        }
    }

    /// Waits up to `grace` for the exit, then kills.
    fn reap(&mut self, grace: Duration) {
        let start = Instant::now();
        while !self.poll() && start.elapsed() < grace {
            std::thread::sleep(Duration::from_millis(2));
        }
        if !self.poll() {
            self.signalled_by_us = true;
            let _ = self.child.kill();
            self.exit = self.child.wait().ok();
        }
    }

    fn record(&self, at_tick: Option<u64>) -> ChildExit {
        ChildExit {
            process: self.name,
            pid: self.child.id(),
            code: self.exit.and_then(|s| s.code()),
            signal: self.exit.and_then(|s| s.signal()),
            at_tick,
        }
    }

    /// The exit in words, if it fails the run.
    fn failure(&self) -> Option<String> {
        let status = self.exit?;
        if status.success()
            || (self.signalled_by_us
                && matches!(status.signal(), Some(libc::SIGTERM | libc::SIGKILL)))
        {
            return None;
        }
        Some(match (status.code(), status.signal()) {
            (Some(code), _) => format!("{} exited with status {code}", self.name),
            (None, Some(sig)) => format!("{} was killed by signal {sig}", self.name),
            _ => format!("{} ended: {status}", self.name),
        })
    }
}

fn spawn(
    name: &'static str,
    binary: &Path,
    config_path: &Path,
    instance: &str,
    log_path: &Path,
    log_level: Option<&str>,
) -> Result<Supervised, LaunchError> {
    let log = File::create(log_path).map_err(|source| LaunchError::Log {
        path: log_path.display().to_string(),
        source,
    })?;
    let log_err = log.try_clone().map_err(|source| LaunchError::Log {
        path: log_path.display().to_string(),
        source,
    })?;
    let mut command = Command::new(binary);
    command
        .arg("--config")
        .arg(config_path)
        .arg("--instance")
        .arg(instance)
        .env("AFSMC_CONFIG", config_path)
        .env("AFSMC_INSTANCE", instance)
        .env("NO_COLOR", "1")
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(log_err);
    if let Some(level) = log_level {
        command.arg("--log-level").arg(level);
    }
    let child = command
        .spawn()
        .map_err(|source| LaunchError::Spawn { name, source })?;
    Ok(Supervised {
        name,
        child,
        exit: None,
        signalled_by_us: false,
        recorded: false,
    })
}

/// The children's latest status messages, one per process (a restart is another pid).
#[derive(Debug, Default)]
struct StatusBoard {
    controller: HashMap<u32, ControllerStatus>,
    plant: HashMap<u32, PlantStatus>,
}

impl StatusBoard {
    fn controller_sum(&self, f: impl Fn(&ControllerStatus) -> u64) -> u64 {
        self.controller.values().map(f).sum()
    }
    fn plant_sum(&self, f: impl Fn(&PlantStatus) -> u64) -> u64 {
        self.plant.values().map(f).sum()
    }
}

/// Runs the configured duration with both daemons as child processes.
pub fn run_two_process(
    config: &Config,
    config_path: &Path,
    out: &Path,
    instance: &str,
    log_level: Option<&str>,
    stop: &AtomicBool,
) -> Result<LaunchOutcome, LaunchError> {
    let controller_bin = binary_path("afsmc-controller")?;
    let plant_bin = binary_path("plant-sim")?;
    let names = ServiceNames::new(instance);

    // The launcher's telemetry subscribers exist before the plant starts, so the plant's
    // start-up handshake finds them.
    let node = iox::create_node(&format!("launcher-{instance}"))?;
    let plant_service =
        iox::open_pubsub::<PlantTelemetry>(&node, &names.plant_telemetry, ServiceKind::Telemetry)?;
    let plant_rx = iox::subscriber(
        &plant_service,
        &names.plant_telemetry,
        ServiceKind::Telemetry,
    )?;
    let controller_service = iox::open_pubsub::<ControllerTelemetry>(
        &node,
        &names.controller_telemetry,
        ServiceKind::Telemetry,
    )?;
    let controller_rx = iox::subscriber(
        &controller_service,
        &names.controller_telemetry,
        ServiceKind::Telemetry,
    )?;
    let controller_status_service =
        iox::open_pubsub::<ControllerStatus>(&node, &names.controller_status, ServiceKind::Sample)?;
    let controller_status_rx = iox::subscriber(
        &controller_status_service,
        &names.controller_status,
        ServiceKind::Sample,
    )?;
    let plant_status_service =
        iox::open_pubsub::<PlantStatus>(&node, &names.plant_status, ServiceKind::Sample)?;
    let plant_status_rx = iox::subscriber(
        &plant_status_service,
        &names.plant_status,
        ServiceKind::Sample,
    )?;

    let start_child = |name: &'static str| -> Result<Supervised, LaunchError> {
        let (binary, log) = match name {
            "controller" => (&controller_bin, "controller.log"),
            _ => (&plant_bin, "plant.log"),
        };
        spawn(
            name,
            binary,
            config_path,
            instance,
            &out.join(log),
            log_level,
        )
    };
    let mut controller = start_child("controller")?;
    let mut plant = match start_child("plant") {
        Ok(p) => p,
        Err(e) => {
            controller.terminate();
            controller.reap(Duration::from_secs(2));
            return Err(e);
        }
    };

    let ticks = tick_count(config.run.duration_s, config.timing.period_ns);
    let mut plant_rows: Vec<PlantTelemetry> = Vec::with_capacity(ticks as usize + 1);
    let mut controller_rows: Vec<ControllerTelemetry> = Vec::with_capacity(ticks as usize + 1);
    let mut board = StatusBoard::default();
    let drain = |plant_rows: &mut Vec<PlantTelemetry>,
                 controller_rows: &mut Vec<ControllerTelemetry>,
                 board: &mut StatusBoard| {
        while let Ok(Some(s)) = plant_rx.receive() {
            plant_rows.push(*s);
        }
        while let Ok(Some(s)) = controller_rx.receive() {
            controller_rows.push(*s);
        }
        while let Ok(Some(s)) = controller_status_rx.receive() {
            board.controller.insert(s.pid, *s);
        }
        while let Ok(Some(s)) = plant_status_rx.receive() {
            board.plant.insert(s.pid, *s);
        }
    };

    let mut faults = Faults::default();
    let sv = &config.supervision;
    let mut restarts = [0u32; 2];
    let started = Instant::now();
    let mut last_progress = Instant::now();
    let mut interrupted = false;
    let mut failure = None;
    let mut safe_entries_seen = 0;
    loop {
        drain(&mut plant_rows, &mut controller_rows, &mut board);
        let last_tick = plant_rows.last().map(|r| r.seq);
        let safe_entries = board.controller_sum(|c| c.safe_state_entries);
        if safe_entries > safe_entries_seen {
            safe_entries_seen = safe_entries;
            faults.event(
                last_tick.unwrap_or(0),
                event_kind::SAFE_STATE,
                "the controller entered its safe state (no state samples within the watchdog)",
            );
        }
        if stop.load(Ordering::Relaxed) {
            interrupted = true;
            break;
        }
        // A child that ended: the plant finishing is the end of the run; anything else is
        // a death, which stops the run or, if configured, restarts the child.
        let mut died = None;
        if plant.poll() {
            if plant.exit.is_some_and(|s| s.success()) {
                break;
            }
            died = Some(0);
        } else if controller.poll() {
            died = Some(1);
        }
        if let Some(which) = died {
            let child = if which == 0 {
                &mut plant
            } else {
                &mut controller
            };
            let why = child
                .failure()
                .unwrap_or_else(|| format!("{} ended early", child.name));
            tracing::error!("{why}");
            faults.event(last_tick.unwrap_or(0), event_kind::CHILD_EXIT, why.clone());
            faults.child_exits.push(child.record(last_tick));
            failure.get_or_insert(why);
            if !sv.restart || restarts[which] >= sv.max_restarts {
                child.recorded = true;
                break;
            }
            let backoff = sv
                .restart_backoff_ms
                .saturating_mul(1 << restarts[which].min(16));
            restarts[which] += 1;
            iox::remove_dead_nodes();
            let wait_until = Instant::now() + Duration::from_millis(backoff);
            while Instant::now() < wait_until && !stop.load(Ordering::Relaxed) {
                drain(&mut plant_rows, &mut controller_rows, &mut board);
                std::thread::sleep(Duration::from_millis(2));
            }
            let name = child.name;
            tracing::info!(
                "restarting the {name} (restart {} of at most {})",
                restarts[which],
                sv.max_restarts
            );
            *child = start_child(name)?;
            continue;
        }
        if last_progress.elapsed() >= Duration::from_secs(5) {
            last_progress = Instant::now();
            let done = last_tick.unwrap_or(0);
            tracing::info!(
                "tick {done} of {ticks} (t = {:.1} s of {} s), {:.0} s elapsed, {} deadline misses",
                tick_time_s(done, config.timing.period_ns),
                config.run.duration_s,
                started.elapsed().as_secs_f64(),
                board.plant_sum(|p| p.deadline_misses)
            );
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    // Stop whoever is left, then collect everything they published.
    plant.terminate();
    plant.reap(Duration::from_secs(3));
    drain(&mut plant_rows, &mut controller_rows, &mut board);
    controller.terminate();
    controller.reap(Duration::from_secs(3));
    drain(&mut plant_rows, &mut controller_rows, &mut board);
    drop((
        controller_rx,
        plant_rx,
        controller_status_rx,
        plant_status_rx,
    ));
    drop((
        plant_service,
        controller_service,
        controller_status_service,
        plant_status_service,
    ));
    drop(node);
    iox::remove_dead_nodes();

    let last_tick = plant_rows.last().map(|r| r.seq);
    for child in [&plant, &controller] {
        if child.exit.is_some() && !child.recorded {
            if let Some(why) = child.failure() {
                faults.event(last_tick.unwrap_or(0), event_kind::CHILD_EXIT, why.clone());
                failure.get_or_insert(why);
            }
            faults.child_exits.push(child.record(last_tick));
        }
    }
    if interrupted {
        faults.event(
            last_tick.unwrap_or(0),
            event_kind::INTERRUPTED,
            "stopped by a signal",
        );
    }

    let (rows, lost_rows) = join(config, &plant_rows, &controller_rows);
    let mut fallen_at = None;
    for row in &rows {
        faults.count_row(row);
        if row.flags & flags::FALLEN != 0 && fallen_at.is_none() {
            fallen_at = Some(row.k);
            faults.event(
                row.k,
                event_kind::FALLEN,
                format!(
                    "|x1| = {} rad is beyond limits.fallen-angle-rad",
                    row.x1.abs()
                ),
            );
        }
        if row.flags & flags::DEADLINE_MISS != 0 {
            faults.event(
                row.k,
                event_kind::DEADLINE_MISS,
                "no control by the deadline: fallback applied",
            );
        }
        if row.flags & flags::INJECTED_FAULT != 0 {
            faults.event(
                row.k,
                event_kind::INJECTED_FAULT,
                "a fault was injected here ([faults])",
            );
        }
    }
    faults.safe_state_entries = board.controller_sum(|c| c.safe_state_entries);
    let mut timing = timing_from(config, &plant_rows, &controller_rows);
    timing.lost_telemetry_rows = lost_rows;
    timing.lost_samples = board.controller_sum(|c| c.lost);
    timing.duplicate_samples =
        board.controller_sum(|c| c.duplicates) + board.plant_sum(|p| p.duplicate_controls);
    timing.out_of_order_samples =
        board.controller_sum(|c| c.out_of_order) + board.plant_sum(|p| p.late_controls);
    Ok(LaunchOutcome {
        rows,
        timing,
        faults,
        fallen_at,
        interrupted,
        failure,
    })
}

/// Joins the plant's and the controller's telemetry by (epoch, seq); plant epochs are
/// numbered 0, 1, … in the order they appear. Returns the rows and how many plant rows
/// are missing (gaps in seq).
fn join(
    config: &Config,
    plant: &[PlantTelemetry],
    controller: &[ControllerTelemetry],
) -> (Vec<Row>, u64) {
    let by_key: HashMap<(u64, u64), &ControllerTelemetry> =
        controller.iter().map(|c| ((c.epoch, c.seq), c)).collect();
    let mut epochs: Vec<u64> = Vec::new();
    let mut rows = Vec::with_capacity(plant.len());
    let mut lost = 0;
    let mut previous: Option<(u64, u64)> = None;
    for p in plant {
        let index = match epochs.iter().position(|e| *e == p.epoch) {
            Some(i) => i,
            None => {
                epochs.push(p.epoch);
                epochs.len() - 1
            }
        } as u64;
        match previous {
            Some((e, s)) if e == p.epoch && p.seq > s + 1 => lost += p.seq - s - 1,
            None if p.seq > 0 => lost += p.seq,
            _ => {}
        }
        previous = Some((p.epoch, p.seq));
        let c = by_key.get(&(p.epoch, p.seq));
        let controller_flags = c.map_or(0, |c| c.flags);
        let xd = config.reference.at(p.t_s).xd;
        rows.push(Row {
            epoch: index,
            k: p.seq,
            t: p.t_s,
            x1: p.x1_rad,
            x2: p.x2_rad_s,
            xd,
            e: xd - p.x1_rad,
            controller: c.filter(|c| c.flags & flags::REJECTED_STATE == 0).map(|c| {
                ControllerColumns {
                    s: c.s,
                    u: c.u,
                    f_hat: c.f_hat,
                    g_hat: c.g_hat,
                    h_hat: c.h_hat,
                }
            }),
            u_applied: p.u_applied,
            f: p.f,
            g: p.g,
            flags: p.flags | controller_flags,
        });
    }
    (rows, lost)
}

/// Exact percentiles of a sample (nearest rank).
pub fn stats(mut values: Vec<f64>) -> Option<Stats> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    let n = values.len();
    let rank = |q: f64| values[(((q * n as f64).ceil() as usize).max(1) - 1).min(n - 1)];
    Some(Stats {
        count: n as u64,
        min: values[0],
        mean: values.iter().sum::<f64>() / n as f64,
        p50: rank(0.5),
        p90: rank(0.9),
        p99: rank(0.99),
        p999: rank(0.999),
        max: values[n - 1],
    })
}

fn timing_from(
    config: &Config,
    plant: &[PlantTelemetry],
    controller: &[ControllerTelemetry],
) -> Timing {
    let realtime = config.run.mode == afsmc_common::Mode::Realtime;
    let published: Vec<&PlantTelemetry> = plant
        .iter()
        .filter(|p| p.flags & flags::SKIPPED_TICK == 0)
        .collect();
    let misses: Vec<&PlantTelemetry> = plant
        .iter()
        .filter(|p| p.flags & flags::DEADLINE_MISS != 0)
        .collect();
    let lateness: Vec<f64> = published
        .iter()
        .map(|p| p.lateness_ns as f64 / 1e3)
        .collect();
    let period_error: Vec<f64> = published
        .windows(2)
        .filter(|w| w[1].seq == w[0].seq + 1 && w[1].epoch == w[0].epoch)
        .map(|w| (w[1].lateness_ns - w[0].lateness_ns) as f64 / 1e3)
        .collect();
    Timing {
        tick_lateness_us: if realtime { stats(lateness) } else { None },
        period_error_us: if realtime { stats(period_error) } else { None },
        round_trip_us: stats(
            published
                .iter()
                .filter(|p| p.round_trip_ns > 0)
                .map(|p| p.round_trip_ns as f64 / 1e3)
                .collect(),
        ),
        state_age_us: stats(
            controller
                .iter()
                .map(|c| c.state_age_ns as f64 / 1e3)
                .collect(),
        ),
        compute_ns: stats(
            controller
                .iter()
                .filter(|c| c.flags & flags::REJECTED_STATE == 0)
                .map(|c| c.compute_ns as f64)
                .collect(),
        ),
        probe_lateness_us: None,
        loop_over_probe: None,
        deadline_misses: misses.len() as u64,
        first_miss_ticks: misses.iter().take(10).map(|p| p.seq).collect(),
        worst_miss_tick: misses.iter().max_by_key(|p| p.lateness_ns).map(|p| p.seq),
        overruns: plant
            .iter()
            .filter(|p| p.flags & flags::SKIPPED_TICK != 0)
            .count() as u64,
        ..Timing::default()
    }
}
