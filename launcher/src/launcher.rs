//! The two-process run: starts `afsmc-controller` and `plant-sim` as children on a fresh
//! instance, supervises them, drains both telemetry streams on its own schedule (it is not
//! woken per tick, so it does not slow lockstep), and joins them by (epoch, seq) into rows.
//! It records the operator's events (docs/wire.md §10) as they come, and ends the run on
//! an `afsmc stop` as it does on SIGINT.

use std::collections::HashMap;
use std::fs::File;
use std::os::unix::process::ExitStatusExt as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use afsmc_common::flags;
use afsmc_common::iox::{self, IpcError};
use afsmc_common::operator::{self, EventKind, OperatorEvent};
use afsmc_common::services::{ObserverPort, PeerPin};
use afsmc_common::time::{tick_count, tick_time_s};
use afsmc_common::wire::{
    ControllerStatus, ControllerTelemetry, PlantStatus, PlantTelemetry, ServiceNames,
};
use afsmc_config::Config;
use afsmc_config::PlantKind;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{ipc, PortFactory as _, ZeroCopySend};

use crate::record::{
    event_kind, ChildExit, ControllerColumns, Faults, OperatorEntry, RecordingCost, Row, Timing,
    Warmup, OPERATOR_EVENTS_LISTED,
};
use crate::stream::{RunSink, SinkMessage, SinkThread};
use crate::timing::{run_probe, LoopTiming, Probe};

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
    /// The plant command of the configuration could not be started.
    #[error("cannot start the plant command {argv:?} (plant.command, from {cwd}): {source}")]
    PlantCommand {
        argv: Vec<String>,
        cwd: String,
        #[source]
        source: std::io::Error,
    },
    /// No plant appeared on the instance's services (`plant.kind = "external"`).
    #[error(
        "no plant appeared on {service:?} within {waited_ms} ms (plant.kind = \"external\", \
         plant.external-timeout-ms); start it with --config {config} --instance {instance}"
    )]
    NoExternalPlant {
        service: String,
        waited_ms: u64,
        config: String,
        instance: String,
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

/// How the launcher runs the two processes.
#[derive(Debug, Default)]
pub struct LaunchOptions {
    /// Busy threads the launcher runs as load while the loop runs.
    pub load_threads: usize,
    /// Where the joined rows go as the run goes (telemetry.csv, recording.mcap, the
    /// metrics); none for a soak, which keeps only its histograms.
    pub sink: Option<RunSink>,
    /// Keep every joined row in memory, in order ([`LaunchOutcome::rows`]): for a short
    /// run whose rows are scored (`afsmc tune`), not for a long one.
    pub keep_rows: bool,
    /// Sees every joined row in order; the first `Some(why)` ends the run at that row
    /// ([`LaunchOutcome::aborted`]), and no later row is kept.
    pub envelope: Option<Envelope>,
    /// Run the bare-IPC probe beside the loop (a soak, as `soak.ipc-probe` says).
    pub ipc_probe: bool,
}

/// A check of every joined row that may end the run early (`afsmc tune`'s safety
/// envelope): `Some(why)` ends it.
pub struct Envelope(pub Box<EnvelopeCheck>);

/// The check of [`Envelope`]: `Some(why)` ends the run at this row.
pub type EnvelopeCheck = dyn FnMut(&Row) -> Option<String> + Send;

impl std::fmt::Debug for Envelope {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Envelope")
    }
}

/// A plant row waits at most this many rows for its controller row before it is written
/// without one (2 s at 1 kHz: a controller that late has missed the deadline anyway).
const MAX_PENDING_ROWS: usize = 2000;

/// Controller rows the join holds at most while their plant rows are awaited (about 1 MB).
/// More than [`DRAIN_ROWS`], so the plant rows of the first pass are in before the bound
/// can be reached.
const MAX_CONTROLLER_ROWS: usize = 4 * MAX_PENDING_ROWS;

/// The join of the two telemetry streams by (epoch, seq) as they are drained: a plant
/// row goes out once the controller's row of the same tick has come, or once the
/// controller has answered a later tick (it answers in order, so this one never will),
/// or after [`MAX_PENDING_ROWS`]. Plant epochs are numbered 0, 1, … as they appear.
///
/// Its memory is bounded whatever the pinned controller publishes: at most
/// [`MAX_CONTROLLER_ROWS`] controller rows wait. A row that cannot be written is counted
/// in `surplus`, never kept: a repeat of a row taken, a row whose plant row is already out,
/// one of a plant epoch no plant row has shown when the bound is reached, one beyond the
/// bound, and at the end every row that joined no plant row.
#[derive(Default)]
struct Joiner {
    pending: std::collections::VecDeque<PlantTelemetry>,
    controller: HashMap<(u64, u64), ControllerTelemetry>,
    /// The newest controller seq of each plant epoch.
    newest: HashMap<u64, u64>,
    /// The last plant seq written of each epoch.
    released: HashMap<u64, u64>,
    epochs: Vec<u64>,
    /// Controller rows taken and not written (above).
    surplus: u64,
    /// The bound is reached and nothing could be dropped: until a plant row comes or goes,
    /// nothing can, so a further row is refused without looking again.
    full: bool,
}

impl Joiner {
    /// Takes a controller row to join; false (and counted) if it will not be written.
    fn add_controller(&mut self, c: &ControllerTelemetry) -> bool {
        let key = (c.epoch, c.seq);
        let written = self.released.get(&c.epoch).is_some_and(|&r| c.seq <= r);
        if written || self.controller.contains_key(&key) {
            self.surplus += 1;
            return false;
        }
        if self.controller.len() >= MAX_CONTROLLER_ROWS {
            if !self.full {
                self.make_room();
                self.full = self.controller.len() >= MAX_CONTROLLER_ROWS;
            }
            if self.full {
                self.surplus += 1;
                return false;
            }
        }
        self.controller.insert(key, *c);
        let newest = self.newest.entry(c.epoch).or_insert(c.seq);
        *newest = (*newest).max(c.seq);
        true
    }

    /// A plant row, to wait for its controller row.
    fn add_plant(&mut self, p: &PlantTelemetry) {
        self.pending.push_back(*p);
        self.full = false;
    }

    /// The bound is reached (a flood): drops, counting them, the rows that cannot join
    /// (their plant row is out) and those of epochs no plant row has shown.
    fn make_room(&mut self) {
        let live: std::collections::HashSet<u64> = self
            .pending
            .iter()
            .map(|p| p.epoch)
            .chain(self.released.keys().copied())
            .collect();
        let before = self.controller.len();
        let released = &self.released;
        self.controller
            .retain(|(e, s), _| live.contains(e) && released.get(e).is_none_or(|r| s > r));
        self.surplus += (before - self.controller.len()) as u64;
        let waiting: std::collections::HashSet<u64> =
            self.controller.keys().map(|(e, _)| *e).collect();
        self.newest
            .retain(|e, _| live.contains(e) || waiting.contains(e));
    }

    /// Moves the rows that can be joined into `out`; with `all`, every pending row, and
    /// the controller rows left over (they joined no plant row) are counted.
    fn release(&mut self, config: &Config, all: bool, out: &mut Vec<Row>) {
        while let Some(p) = self.pending.front().copied() {
            let key = (p.epoch, p.seq);
            let ready = all
                || self.pending.len() > MAX_PENDING_ROWS
                || self.controller.contains_key(&key)
                || self.newest.get(&p.epoch).is_some_and(|&s| s > p.seq);
            if !ready {
                break;
            }
            self.pending.pop_front();
            self.full = false;
            let c = self.controller.remove(&key);
            self.released.insert(p.epoch, p.seq);
            out.push(joined_row(config, &mut self.epochs, &p, c.as_ref()));
        }
        if all {
            self.surplus += self.controller.len() as u64;
            self.controller.clear();
        }
    }
}

/// Telemetry as it is drained: rows (if joined), histograms, status messages.
struct Collected {
    join: Option<Joiner>,
    board: StatusBoard,
    timing: LoopTiming,
    last: Option<(u64, u64)>,
    /// Plant rows missing (gaps in seq within an epoch, or an epoch not starting at 0).
    lost_rows: u64,
    /// Telemetry rows from a publisher other than the pinned plant or controller.
    foreign_rows: u64,
    /// Plant rows of a tick already taken (a repeat, or a seq gone backwards): not written.
    surplus_plant_rows: u64,
    /// When the last new plant row came in.
    last_row_at: Instant,
    /// The first tick of the current run of consecutive deadline misses.
    misses_since: Option<u64>,
    /// The first tick the plant flagged the pendulum fallen.
    fallen_at: Option<u64>,
    /// Counts and events, when no rows are kept.
    faults: Faults,
    /// The operator's events, the first [`OPERATOR_EVENTS_LISTED`] (and how many came).
    operator_events: Vec<OperatorEvent>,
    operator_event_count: u64,
    /// Events not yet handed to the writer.
    operator_unsent: Vec<OperatorEvent>,
    /// The operator's first `stop`: the run ends at the next look.
    operator_stop: Option<OperatorEvent>,
}

impl Collected {
    fn add_plant(&mut self, p: &PlantTelemetry) {
        if self.last.is_some_and(|(e, s)| e == p.epoch && p.seq <= s) {
            // A plant publishes each tick once, in order: this tick is already taken.
            self.surplus_plant_rows += 1;
            return;
        }
        match self.last {
            Some((e, s)) if e == p.epoch && p.seq > s + 1 => self.lost_rows += p.seq - s - 1,
            Some((e, _)) if e != p.epoch => self.lost_rows += p.seq,
            None => self.lost_rows += p.seq,
            _ => {}
        }
        self.last = Some((p.epoch, p.seq));
        self.last_row_at = Instant::now();
        if p.flags & flags::DEADLINE_MISS == 0 {
            self.misses_since = None;
        } else if self.misses_since.is_none() {
            self.misses_since = Some(p.seq);
        }
        if p.flags & flags::FALLEN != 0 && self.fallen_at.is_none() {
            self.fallen_at = Some(p.seq);
        }
        self.timing.add_plant(p);
        if let Some(join) = self.join.as_mut() {
            join.add_plant(p);
        } else {
            // No rows kept (a soak): count and name the events as they come.
            self.faults
                .count_flags(p.seq, p.flags, p.x1_rad, p.x2_rad_s);
            self.faults.plant_events(p.seq, p.flags);
        }
    }

    /// One operator event: its epoch numbered as the rows' (0, 1, … in order of
    /// appearance), kept, and logged.
    fn add_operator(&mut self, e: &OperatorEvent) {
        let mut e = *e;
        if let Some(join) = self.join.as_mut() {
            e.epoch = epoch_index(&mut join.epochs, e.epoch);
        }
        let entry = OperatorEntry::of(&e);
        tracing::info!(tick = e.tick, "operator: {}", entry.sentence());
        if e.kind == EventKind::Stop as u32 && self.operator_stop.is_none() {
            self.operator_stop = Some(e);
        }
        self.operator_event_count += 1;
        if self.operator_events.len() < OPERATOR_EVENTS_LISTED {
            self.operator_events.push(e);
        }
        if self.join.is_some() {
            self.operator_unsent.push(e);
        }
    }

    fn add_controller(&mut self, c: &ControllerTelemetry) {
        if let Some(join) = self.join.as_mut() {
            // Only the rows that can be written count in the timing figures.
            if join.add_controller(c) {
                self.timing.add_controller(c);
            }
        } else {
            self.timing.add_controller(c);
            self.faults
                .count_flags(c.seq, c.flags, c.x1_rad, c.x2_rad_s);
        }
    }
}

/// What a two-process run produced.
pub struct LaunchOutcome {
    /// The run's sink, every row written to it (when one was given).
    pub sink: Option<RunSink>,
    pub timing: Timing,
    /// The loop's histograms, for the soak report.
    pub loop_timing: LoopTiming,
    /// The timer probe's, in realtime.
    pub probe: Option<Probe>,
    /// A second timer probe's, on the controller's own CPU (`realtime.controller-cpu`),
    /// when the controller has one: stalls there are the platform's too.
    pub controller_cpu_probe: Option<Probe>,
    /// The bare-IPC probe's, when asked for ([`LaunchOptions::ipc_probe`]), in realtime.
    pub ipc_probe: Option<crate::ipc_probe::IpcProbe>,
    pub faults: Faults,
    pub fallen_at: Option<u64>,
    /// Stopped before its end on request: by SIGINT/SIGTERM, or by the operator
    /// (`operator_stop` then says so).
    pub interrupted: bool,
    /// The operator's `afsmc stop` that ended the run.
    pub operator_stop: Option<OperatorEvent>,
    /// What the operator changed and commanded, as it took effect (docs/wire.md §10), in
    /// the order the controller published it; at most [`OPERATOR_EVENTS_LISTED`]. Each
    /// event's `epoch` is numbered as telemetry.csv's (0 for the first plant, …).
    pub operator_events: Vec<OperatorEvent>,
    /// Every operator event, listed or not.
    pub operator_event_count: u64,
    /// A child ended in a way that fails the run, said in words.
    pub failure: Option<String>,
    /// A child alive but stalled (supervision.stall-timeout-ms) was the failure.
    pub stalled: bool,
    /// The run stopped because its files could not be written (a full disk).
    pub recording_failed: bool,
    /// Every joined row up to the end (or to the envelope's abort), when
    /// [`LaunchOptions::keep_rows`] asked for them.
    pub rows: Vec<Row>,
    /// Why [`LaunchOptions::envelope`] ended the run, if it did.
    pub aborted: Option<String>,
}

impl std::fmt::Debug for LaunchOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LaunchOutcome")
            .field("sink", &self.sink)
            .field("timing", &self.timing)
            .field("faults", &self.faults)
            .field("fallen_at", &self.fallen_at)
            .field("interrupted", &self.interrupted)
            .field("operator_stop", &self.operator_stop)
            .field("operator_events", &self.operator_events.len())
            .field("failure", &self.failure)
            .field("recording_failed", &self.recording_failed)
            .field("stalled", &self.stalled)
            .field("rows", &self.rows.len())
            .field("aborted", &self.aborted)
            .finish_non_exhaustive()
    }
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

/// A plant the launcher did not start (`plant.kind = "external"`): it knows it only by
/// what it publishes, and it never signals it.
struct External {
    /// Silent for longer than this (plant.external-timeout-ms): gone.
    timeout: Duration,
    /// The newest (epoch, seq) seen, and when it changed.
    seen: (Option<(u64, u64)>, Instant),
    /// Its pid can be checked in /proc (false for a plant in another pid namespace).
    pid_visible: bool,
    /// When its pid was first seen gone. Its final status may still be on its way (through
    /// a bridge, behind a backlog of telemetry): it is given [`FINAL_STATUS_GRACE`] to come.
    vanished: Option<Instant>,
    /// Ok after its final status; Err(why) when it went without one.
    gone: Option<Result<(), String>>,
}

/// How long the final status of an external plant whose process has gone may take to
/// arrive (a bridge forwards it behind the telemetry it still holds).
const FINAL_STATUS_GRACE: Duration = Duration::from_secs(2);

/// A child process, or an external plant: after start-up the launcher treats both alike.
struct Supervised {
    name: &'static str,
    /// None for an external plant.
    child: Option<Child>,
    external: Option<External>,
    /// The process id (an external plant's, from its status messages; 0 until one came).
    pid: u32,
    exit: Option<std::process::ExitStatus>,
    signalled_by_us: bool,
    /// Its death is already in the report.
    recorded: bool,
}

/// True while `pid` is a process that has not exited.
fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| {
        stat.rsplit(')')
            .next()
            .is_some_and(|s| !s.starts_with(" Z"))
    })
}

impl Supervised {
    fn external(timeout: Duration) -> Self {
        Self {
            name: "plant",
            child: None,
            external: Some(External {
                timeout,
                seen: (None, Instant::now()),
                pid_visible: false,
                vanished: None,
                gone: None,
            }),
            pid: 0,
            exit: None,
            signalled_by_us: false,
            recorded: false,
        }
    }

    /// An external plant: follows its epoch's status and liveness (no-op for a child).
    fn watch(&mut self, last: Option<(u64, u64)>, plants: &HashMap<u32, PlantStatus>) {
        let Some(x) = self.external.as_mut().filter(|x| x.gone.is_none()) else {
            return;
        };
        if last != x.seen.0 {
            x.seen = (last, Instant::now());
        }
        let status = last.and_then(|(epoch, _)| plants.values().find(|s| s.epoch == epoch));
        if let Some(s) = status {
            if s.final_status == 1 {
                x.gone = Some(Ok(()));
                return;
            }
            if self.pid != s.pid {
                self.pid = s.pid;
                x.pid_visible = alive(s.pid);
                x.vanished = None;
            } else if x.pid_visible && !alive(s.pid) {
                let since = *x.vanished.get_or_insert_with(Instant::now);
                if since.elapsed() >= FINAL_STATUS_GRACE {
                    x.gone = Some(Err(format!(
                        "the external plant (pid {}) ended without a final status",
                        s.pid
                    )));
                }
            }
        }
        if x.gone.is_none() && x.seen.1.elapsed() > x.timeout {
            x.gone = Some(Err(format!(
                "the external plant published nothing for {} ms (plant.external-timeout-ms)",
                x.timeout.as_millis()
            )));
        }
    }

    fn poll(&mut self) -> bool {
        if let Some(child) = self.child.as_mut() {
            if self.exit.is_none() {
                if let Ok(Some(status)) = child.try_wait() {
                    self.exit = Some(status);
                }
            }
        }
        self.ended()
    }

    /// It exited, or (external) it went.
    fn ended(&self) -> bool {
        self.exit.is_some() || self.external.as_ref().is_some_and(|x| x.gone.is_some())
    }

    /// It ended as a finished run does: exit status 0, or (external) its final status.
    fn succeeded(&self) -> bool {
        self.exit.is_some_and(|s| s.success())
            || self
                .external
                .as_ref()
                .is_some_and(|x| matches!(x.gone, Some(Ok(()))))
    }

    fn terminate(&mut self) {
        if !self.poll() && self.child.is_some() {
            self.signalled_by_us = true;
            // SAFETY: kill(2) on our own child's pid with SIGTERM.
            unsafe { libc::kill(self.pid as i32, libc::SIGTERM) };
        }
    }

    /// Waits up to `grace` for the exit, then kills (a child; an external plant is not ours).
    fn reap(&mut self, grace: Duration) {
        if self.child.is_none() {
            return;
        }
        let start = Instant::now();
        while !self.poll() && start.elapsed() < grace {
            std::thread::sleep(Duration::from_millis(2));
        }
        if let Some(child) = self.child.as_mut().filter(|_| self.exit.is_none()) {
            self.signalled_by_us = true;
            let _ = child.kill();
            self.exit = child.wait().ok();
        }
    }

    fn record(&self, at_tick: Option<u64>) -> ChildExit {
        ChildExit {
            process: self.name,
            pid: self.pid,
            code: self.exit.and_then(|s| s.code()),
            signal: self.exit.and_then(|s| s.signal()),
            at_tick,
        }
    }

    /// The end in words, if it fails the run.
    fn failure(&self) -> Option<String> {
        if let Some(Some(Err(why))) = self.external.as_ref().map(|x| &x.gone) {
            return Some(why.clone());
        }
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

/// The run can no longer be recorded and `supervision.safe-state-when-unrecorded` is set:
/// puts the controller in its safe state, as `afsmc estop` does, and says so. Returns the
/// tick from which it holds the safe state, when the controller answered.
fn safe_state_unrecorded(instance: &str) -> Option<u64> {
    match crate::operate::send(
        instance,
        operator::Command::Estop,
        "",
        None,
        Duration::from_secs(5),
    ) {
        Ok(answer) if answer.outcome != operator::Outcome::Refused => {
            tracing::error!(
                "the run's files can no longer be written: the controller holds its safe state \
                 (u = controller.safe-u) from tick {} on (supervision.safe-state-when-unrecorded)",
                answer.tick
            );
            Some(answer.tick)
        }
        Ok(answer) => {
            tracing::error!(
                "the run's files can no longer be written, and the controller refused its safe \
                 state: {}",
                answer.text.trim_end()
            );
            None
        }
        Err(e) => {
            tracing::error!(
                "the run's files can no longer be written, and the controller could not be put \
                 in its safe state: {e}"
            );
            None
        }
    }
}

/// A child never outlives the launcher: the kernel sends it SIGTERM when the launcher
/// dies, even by SIGKILL (PR_SET_PDEATHSIG), so no orphan keeps driving an instance. The
/// children are started from the launcher's main thread, whose end is the process's end.
///
/// A child also starts with the launcher's own CPU affinity, not the one the launcher's
/// threads keep during a pinned realtime run ([`OffLoopCpus`]): a plant command that does
/// not pin itself runs where it would have run.
fn die_with_launcher(command: &mut Command) {
    use std::os::unix::process::CommandExt as _;
    let launcher = std::process::id();
    let affinity = LAUNCHER_AFFINITY.get().copied().flatten();
    // SAFETY: the closure runs in the child between fork and exec and calls only
    // async-signal-safe functions (prctl, getppid, sched_setaffinity, _exit).
    unsafe {
        command.pre_exec(move || {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            // The launcher died before the prctl took effect: leave at once.
            if libc::getppid() as u32 != launcher {
                libc::_exit(1);
            }
            if let Some(set) = &affinity {
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), set);
            }
            Ok(())
        });
    }
}

/// The launcher's CPU affinity before a pinned run kept its threads off the loop's CPUs.
static LAUNCHER_AFFINITY: std::sync::OnceLock<Option<libc::cpu_set_t>> = std::sync::OnceLock::new();

/// While it lives, the calling thread (the launcher's main thread, which drains the
/// telemetry every 5 ms) and the threads it starts (the telemetry writer) stay off the
/// CPUs of a pinned loop, when another CPU exists: on the loop's CPU they would take
/// turns with the controller and the plant under the normal scheduler, and a woken
/// controller can wait behind them for hundreds of µs. The probes and a soak's busy load
/// set their own CPUs. Dropped, it gives the thread its affinity back.
struct OffLoopCpus {
    before: Option<libc::cpu_set_t>,
}

impl OffLoopCpus {
    fn keep(config: &afsmc_config::RealtimeConfig) -> Self {
        let before = afsmc_common::realtime::current_affinity();
        LAUNCHER_AFFINITY.get_or_init(|| before);
        let moved = afsmc_common::realtime::avoid_cpus(&afsmc_common::realtime::loop_cpus(config));
        if moved {
            tracing::debug!(
                "the launcher's threads run off the loop's CPUs {:?}",
                afsmc_common::realtime::loop_cpus(config)
            );
        }
        Self {
            before: before.filter(|_| moved),
        }
    }
}

impl Drop for OffLoopCpus {
    fn drop(&mut self) {
        if let Some(set) = &self.before {
            afsmc_common::realtime::set_affinity(set);
        }
    }
}

/// What the launcher starts: one of the workspace's daemons, or `plant.command`.
enum Program {
    Daemon(PathBuf),
    Command(Vec<String>),
}

fn spawn(
    name: &'static str,
    program: &Program,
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
    let mut command = match program {
        Program::Daemon(binary) => Command::new(binary),
        Program::Command(argv) => {
            tracing::info!("starting the plant command {argv:?} (plant.command)");
            let mut c = Command::new(&argv[0]);
            c.args(&argv[1..]);
            c
        }
    };
    die_with_launcher(&mut command);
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
    match (log_level, program) {
        (Some(level), Program::Daemon(_)) => {
            command.arg("--log-level").arg(level);
        }
        // A plant command gets only what docs/cli.md promises on its command line.
        (Some(level), Program::Command(_)) => {
            command.env("AFSMC_LOG_LEVEL", level);
        }
        (None, _) => {}
    }
    let child = command.spawn().map_err(|source| match program {
        Program::Daemon(_) => LaunchError::Spawn { name, source },
        Program::Command(argv) => LaunchError::PlantCommand {
            argv: argv.clone(),
            cwd: std::env::current_dir().map_or_else(|_| "?".into(), |d| d.display().to_string()),
            source,
        },
    })?;
    Ok(Supervised {
        name,
        pid: child.id(),
        child: Some(child),
        external: None,
        exit: None,
        signalled_by_us: false,
        recorded: false,
    })
}

/// `plant.kind = "external"`: starts nothing and waits until a plant publishes on the
/// instance's plant telemetry (a plant opens its ports before its start-up handshake).
/// Stopped by a signal, it returns at once and the run ends as interrupted.
fn wait_for_external_plant(
    publishers: impl Fn() -> usize,
    config: &Config,
    config_path: &Path,
    instance: &str,
    stop: &AtomicBool,
) -> Result<Supervised, LaunchError> {
    let service = ServiceNames::new(instance).plant_telemetry;
    let timeout = Duration::from_millis(config.plant.external_timeout_ms);
    tracing::info!(
        "plant.kind = \"external\": waiting up to {} ms for a plant on {service}; start it \
         with --config {} --instance {instance}",
        timeout.as_millis(),
        config_path.display()
    );
    let start = Instant::now();
    while publishers() == 0 && !stop.load(Ordering::Relaxed) {
        if start.elapsed() >= timeout {
            return Err(LaunchError::NoExternalPlant {
                service,
                waited_ms: start.elapsed().as_millis() as u64,
                config: config_path.display().to_string(),
                instance: instance.into(),
            });
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    tracing::info!("a plant appeared on {service}");
    Ok(Supervised::external(timeout))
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

/// This host's end of the cross-host bridge (`bridge.start`, docs/distributed.md): started
/// before the controller, so the plant behind the other host's bridge finds it; stopped
/// (SIGTERM, then SIGKILL) when the run ends, however it ends.
struct BridgeChild(Supervised);

impl BridgeChild {
    fn start(
        config: &Config,
        config_path: &Path,
        instance: &str,
        log_path: &Path,
        log_level: Option<&str>,
    ) -> Result<Self, LaunchError> {
        let binary = binary_path("afsmc-bridge")?;
        let log = File::create(log_path).map_err(|source| LaunchError::Log {
            path: log_path.display().to_string(),
            source,
        })?;
        let log_err = log.try_clone().map_err(|source| LaunchError::Log {
            path: log_path.display().to_string(),
            source,
        })?;
        let mut command = Command::new(binary);
        die_with_launcher(&mut command);
        command
            .args(["run", "--side", "controller", "--config"])
            .arg(config_path)
            .arg("--instance")
            .arg(instance)
            .env("NO_COLOR", "1")
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(log_err);
        if let Some(level) = log_level {
            command.arg("--log-level").arg(level);
        }
        let child = command.spawn().map_err(|source| LaunchError::Spawn {
            name: "afsmc-bridge",
            source,
        })?;
        tracing::info!(
            "started this host's bridge (pid {}), link {:?}, listening on {:?}, connecting to {:?}",
            child.id(),
            if config.bridge.link.is_empty() {
                instance
            } else {
                config.bridge.link.as_str()
            },
            config.bridge.listen,
            config.bridge.connect
        );
        Ok(Self(Supervised {
            name: "bridge",
            pid: child.id(),
            child: Some(child),
            external: None,
            exit: None,
            signalled_by_us: false,
            recorded: false,
        }))
    }

    /// Why the bridge ended before the run did, if it did.
    fn failure(&mut self) -> Option<String> {
        self.0.poll();
        self.0.failure()
    }
}

impl Drop for BridgeChild {
    fn drop(&mut self) {
        self.0.terminate();
        self.0.reap(Duration::from_secs(3));
    }
}

/// Runs the configured duration with both daemons as child processes.
pub fn run_two_process(
    config: &Config,
    config_path: &Path,
    out: &Path,
    instance: &str,
    log_level: Option<&str>,
    options: LaunchOptions,
    stop: &AtomicBool,
) -> Result<LaunchOutcome, LaunchError> {
    let controller_bin = Program::Daemon(binary_path("afsmc-controller")?);
    // The one place the plant's kind matters; from start-up on, all three are supervised
    // and reported alike.
    let plant_program = match config.plant.kind {
        PlantKind::Sim => Some(Program::Daemon(binary_path("plant-sim")?)),
        PlantKind::Command => Some(Program::Command(config.plant.command.clone())),
        PlantKind::External => None,
    };

    // The launcher's telemetry subscribers exist before the plant starts, so the plant's
    // start-up handshake finds them.
    let observer = ObserverPort::open(&format!("launcher-{instance}"), instance)?;
    let plant_rx = &observer.plant_telemetry;
    let controller_rx = &observer.controller_telemetry;
    let controller_status_rx = &observer.controller_status;
    let plant_status_rx = &observer.plant_status;
    let plant_service = &observer.services.plant_telemetry;
    let controller_service = &observer.services.controller_telemetry;
    let operator_rx = &observer.operator_events;
    let operator_events_name = operator::events_service(instance);
    // Every service of the instance is held, or the run does not start: the plant's and
    // the controller's are refused to a second holder by the children themselves; the
    // operator's (the command server, the events' one publisher, the wake-up's one
    // listener) must be free for the controller, or its commands and their record would be
    // another process's.
    if let Some((what, holders)) = operator::held_places(observer.services.node(), instance)?
        .into_iter()
        .next()
    {
        return Err(IpcError::Taken { what, holders }.into());
    }

    let start_child = |name: &'static str| -> Result<Supervised, LaunchError> {
        let (program, log) = match (name, &plant_program) {
            ("controller", _) => (&controller_bin, "controller.log"),
            (_, Some(program)) => (program, "plant.log"),
            (_, None) => {
                return wait_for_external_plant(
                    || plant_service.dynamic_config().number_of_publishers(),
                    config,
                    config_path,
                    instance,
                    stop,
                )
            }
        };
        spawn(
            name,
            program,
            config_path,
            instance,
            &out.join(log),
            log_level,
        )
    };
    let mut bridge = if config.bridge.start {
        Some(BridgeChild::start(
            config,
            config_path,
            instance,
            &out.join("bridge.log"),
            log_level,
        )?)
    } else {
        None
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
    let realtime = config.run.mode == afsmc_config::Mode::Realtime;
    let _off_loop_cpus = realtime.then(|| OffLoopCpus::keep(&config.realtime));
    let writer = match options.sink {
        Some(sink) => Some(
            SinkThread::start(sink).map_err(|source| LaunchError::Spawn {
                name: "the telemetry writer thread",
                source,
            })?,
        ),
        None => None,
    };
    let joins = writer.is_some() || options.keep_rows || options.envelope.is_some();
    let mut collected = Collected {
        join: joins.then(Joiner::default),
        board: StatusBoard::default(),
        timing: LoopTiming::new(realtime, config.timing.period_ns),
        last: None,
        lost_rows: 0,
        foreign_rows: 0,
        surplus_plant_rows: 0,
        last_row_at: Instant::now(),
        misses_since: None,
        fallen_at: None,
        faults: Faults::default(),
        operator_events: Vec::new(),
        operator_event_count: 0,
        operator_unsent: Vec::new(),
        operator_stop: None,
    };
    // Telemetry is taken only from the plant's and the controller's pinned publishers: a
    // row from any other is counted and never recorded. At most DRAIN_ROWS of each stream
    // per pass (the rows between passes wait in the services' buffers, not in the
    // launcher); true if a stream had more.
    let mut plant_pin = PeerPin::default();
    let mut controller_pin = PeerPin::default();
    let controller_pid = std::cell::Cell::new(controller.pid);
    let mut operator_publishers: Vec<u128> = Vec::new();
    let plant_names = ServiceNames::new(instance);
    let mut drain = |c: &mut Collected| -> bool {
        let mut foreign = 0;
        let more_plant = drain_stream(
            plant_rx,
            &plant_names.plant_telemetry,
            &mut plant_pin,
            || iox::publisher_ids(plant_service),
            &mut foreign,
            |s| c.add_plant(s),
        );
        let more_controller = drain_stream(
            controller_rx,
            &plant_names.controller_telemetry,
            &mut controller_pin,
            || iox::publisher_ids(controller_service),
            &mut foreign,
            |s| c.add_controller(s),
        );
        let more = more_plant || more_controller;
        while let Ok(Some(s)) = controller_status_rx.receive() {
            c.board.controller.insert(s.pid, *s);
        }
        while let Ok(Some(s)) = plant_status_rx.receive() {
            c.board.plant.insert(s.pid, *s);
        }
        // Operator events only from the controller's own publisher: one whose node is the
        // controller child's process (learnt while it is on the service); any other
        // publisher's events are counted and never recorded.
        let controller_pid = controller_pid.get();
        iox::publisher_ids_of_pid(&observer.operator_events_service, controller_pid)
            .into_iter()
            .for_each(|id| {
                if !operator_publishers.contains(&id) {
                    operator_publishers.push(id);
                }
            });
        while let Ok(Some((e, from))) = iox::receive_from(operator_rx, &operator_events_name) {
            if operator_publishers.contains(&from) {
                c.add_operator(&e);
            } else {
                foreign += 1;
            }
        }
        c.foreign_rows += foreign;
        more
    };
    // The platform baseline: a timer probe on the loop's CPU with its policy, and the
    // optional busy load of a soak.
    let probe_stop = std::sync::Arc::new(AtomicBool::new(false));
    let spawn_probe = |rt: afsmc_config::RealtimeConfig| {
        let (stop, period, stall) = (
            std::sync::Arc::clone(&probe_stop),
            config.timing.period_ns,
            config.timing.control_deadline_ns,
        );
        std::thread::spawn(move || run_probe(&rt, period, stall, &stop))
    };
    let probe = realtime.then(|| spawn_probe(config.realtime.clone()));
    // A controller on a CPU of its own gets a probe there too.
    let rt = &config.realtime;
    let own_cpu = rt.pin_cpu && rt.controller_cpu.is_some_and(|c| c != rt.cpu);
    let controller_cpu_probe =
        (realtime && own_cpu).then(|| spawn_probe(config.realtime.for_controller()));
    // The bare-IPC probe (a soak's): it also finds the plant's tick grid, which the
    // attribution of misses needs.
    let ipc_probe = (realtime && options.ipc_probe).then(|| {
        let (stop, config, instance) = (
            std::sync::Arc::clone(&probe_stop),
            config.clone(),
            instance.to_string(),
        );
        std::thread::spawn(move || crate::ipc_probe::run(&config, &instance, &stop))
    });
    let load: Vec<_> = (0..options.load_threads)
        .map(|_| {
            let stop = std::sync::Arc::clone(&probe_stop);
            std::thread::spawn(move || {
                // The load goes where the scheduler puts it, the loop's CPUs included.
                if let Some(Some(set)) = LAUNCHER_AFFINITY.get() {
                    afsmc_common::realtime::set_affinity(set);
                }
                let mut x = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            })
        })
        .collect();

    let mut faults = Faults::default();
    let sv = &config.supervision;
    let mut restarts = [0u32; 2];
    let started = Instant::now();
    let mut last_progress = Instant::now();
    let mut interrupted = false;
    // The `afsmc stop` that ended the run (one drained after the run ended did not).
    let mut operator_stop = None;
    let mut failure = None;
    let mut stalled_child = false;
    let mut safe_entries_seen = 0;
    let mut rows_out = RowsOut {
        keep_rows: options.keep_rows,
        envelope: options.envelope,
        ..RowsOut::default()
    };
    let mut recording_failed = false;
    loop {
        let behind = drain(&mut collected);
        rows_out.release(&mut collected, config, false, writer.as_ref(), &faults);
        if writer.as_ref().is_some_and(SinkThread::failed) {
            // The disk is full (or the files cannot be written): stop the run cleanly,
            // the controller put in its safe state first if the configuration asks.
            recording_failed = true;
            if config.supervision.safe_state_when_unrecorded {
                let tick = safe_state_unrecorded(instance);
                faults.event(
                    tick.or(collected.last.map(|(_, seq)| seq)).unwrap_or(0),
                    event_kind::SAFE_STATE,
                    "the run's files could no longer be written: the controller was put in its \
                     safe state (supervision.safe-state-when-unrecorded)",
                );
            }
            break;
        }
        if let Some(why) = &rows_out.aborted {
            tracing::info!("the run ends early: {why}");
            break;
        }
        let last_tick = collected.last.map(|(_, seq)| seq);
        let safe_entries = collected.board.controller_sum(|c| c.safe_state_entries);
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
        if let Some(e) = collected.operator_stop {
            // `afsmc stop`: the run ends here, as on SIGINT.
            operator_stop = Some(e);
            interrupted = true;
            break;
        }
        // A child that ended: the plant finishing is the end of the run; anything else is
        // a death, which stops the run or, if configured, restarts the child.
        let mut died = None;
        plant.watch(collected.last, &collected.board.plant);
        if plant.poll() {
            if plant.succeeded() {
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
                let _ = drain(&mut collected);
                rows_out.release(&mut collected, config, false, writer.as_ref(), &faults);
                std::thread::sleep(Duration::from_millis(2));
            }
            let name = child.name;
            tracing::info!(
                "restarting the {name} (restart {} of at most {})",
                restarts[which],
                sv.max_restarts
            );
            match start_child(name) {
                Ok(new) => {
                    *child = new;
                    if which == 1 {
                        controller_pid.set(child.pid);
                    }
                }
                Err(e) => {
                    // The run has run: it ends as the child's death, with why it stays dead.
                    let why = format!("the {name} could not be restarted: {e:#}");
                    tracing::error!("{why}");
                    faults.event(last_tick.unwrap_or(0), event_kind::CHILD_EXIT, why.clone());
                    failure = Some(why);
                    child.recorded = true;
                    break;
                }
            }
            if which == 1 {
                // The new controller reads config.toml again: earlier changes are gone.
                rows_out.release(&mut collected, config, false, writer.as_ref(), &faults);
                if let Some(w) = writer.as_ref() {
                    w.send(SinkMessage::ControllerRestarted);
                }
            }
            continue;
        }
        // Liveness (realtime): a plant that records nothing, or a controller that answers
        // nothing in time, for supervision.stall-timeout-ms ends the run, named.
        let stall = Duration::from_millis(sv.stall_timeout_ms);
        if realtime && last_tick.is_some() {
            let stalled = if collected.last_row_at.elapsed() >= stall {
                Some(format!(
                    "the plant (pid {}) stalled: no tick recorded for {} ms after tick {} \
                     (supervision.stall-timeout-ms)",
                    plant.pid,
                    sv.stall_timeout_ms,
                    last_tick.unwrap_or(0)
                ))
            } else {
                collected.misses_since.and_then(|from| {
                    let missed = last_tick.unwrap_or(from).saturating_sub(from) + 1;
                    (missed * config.timing.period_ns >= sv.stall_timeout_ms * 1_000_000).then(
                        || {
                            format!(
                                "the controller (pid {}) stalled: every deadline missed from tick \
                             {from} on, {missed} ticks (supervision.stall-timeout-ms = {} ms)",
                                controller.pid, sv.stall_timeout_ms
                            )
                        },
                    )
                })
            };
            if let Some(why) = stalled {
                stalled_child = failure.is_none();
                tracing::error!("{why}");
                faults.event(last_tick.unwrap_or(0), event_kind::STALL, why.clone());
                failure.get_or_insert(why);
                break;
            }
        }
        if last_progress.elapsed() >= Duration::from_secs(5) {
            last_progress = Instant::now();
            let done = last_tick.unwrap_or(0);
            tracing::info!(
                "tick {done} of {ticks} (t = {:.1} s of {} s), {:.0} s elapsed, {} deadline misses",
                tick_time_s(done, config.timing.period_ns),
                config.run.duration_s,
                started.elapsed().as_secs_f64(),
                collected.board.plant_sum(|p| p.deadline_misses)
            );
        }
        if !behind {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    // Stop whoever is left, then collect everything they published.
    let mut drain_all = |c: &mut Collected, rows_out: &mut RowsOut, faults: &Faults| {
        while drain(c) {
            rows_out.release(c, config, false, writer.as_ref(), faults);
        }
    };
    plant.terminate();
    plant.reap(Duration::from_secs(3));
    drain_all(&mut collected, &mut rows_out, &faults);
    controller.terminate();
    controller.reap(Duration::from_secs(3));
    drain_all(&mut collected, &mut rows_out, &faults);
    if let Some(why) = bridge.as_mut().and_then(BridgeChild::failure) {
        let at = collected.last.map_or(0, |(_, seq)| seq);
        faults.event(at, event_kind::CHILD_EXIT, why.clone());
        failure.get_or_insert(why);
    }
    drop(observer);
    iox::remove_dead_nodes();

    let last_tick = collected.last.map(|(_, seq)| seq);
    for child in [&plant, &controller] {
        if child.ended() && !child.recorded {
            if let Some(why) = child.failure() {
                faults.event(last_tick.unwrap_or(0), event_kind::CHILD_EXIT, why.clone());
                failure.get_or_insert(why);
            }
            faults.child_exits.push(child.record(last_tick));
        }
    }
    if interrupted && operator_stop.is_none() {
        faults.event(
            last_tick.unwrap_or(0),
            event_kind::INTERRUPTED,
            "stopped by a signal",
        );
    }

    probe_stop.store(true, Ordering::Relaxed);
    let probe = probe.and_then(|t| t.join().ok());
    let controller_cpu_probe = controller_cpu_probe.and_then(|t| t.join().ok());
    let ipc_probe = ipc_probe.and_then(|t| t.join().ok());
    for t in load {
        let _ = t.join();
    }
    rows_out.release(&mut collected, config, true, writer.as_ref(), &faults);
    let sink = writer.and_then(SinkThread::join);
    let Collected {
        timing: loop_timing,
        lost_rows,
        fallen_at: fallen_in_telemetry,
        faults: streamed_faults,
        operator_events,
        operator_event_count,
        ..
    } = collected;
    let RowsOut {
        faults: row_faults,
        fallen_at: fallen_in_rows,
        rows,
        aborted,
        ..
    } = rows_out;
    let mut fallen_at = fallen_in_rows;
    faults.merge(row_faults);
    faults.merge(streamed_faults);
    if fallen_at.is_none() {
        if let Some(k) = fallen_in_telemetry {
            fallen_at = Some(k);
            faults.event(k, event_kind::FALLEN, "|x1| passed limits.fallen-angle-rad");
        }
    }
    faults.safe_state_entries = collected.board.controller_sum(|c| c.safe_state_entries);
    // The controller's own counts, exactly (rows of rejected samples need not join).
    faults.rejected_samples = collected.board.controller_sum(|c| c.rejected);
    faults.foreign_samples = collected.board.controller_sum(|c| c.foreign_samples)
        + collected.board.plant_sum(|p| u64::from(p.foreign_controls))
        + collected.foreign_rows;
    let mut timing = loop_timing.timing(probe.as_ref().map(|p| &p.lateness));
    timing.lost_telemetry_rows = lost_rows;
    timing.surplus_telemetry_rows =
        collected.surplus_plant_rows + collected.join.as_ref().map_or(0, |j| j.surplus);
    // The first plant process's warm-up (a restarted plant warms up again).
    timing.warmup = collected
        .board
        .plant
        .values()
        .min_by_key(|p| p.epoch)
        .map(|p| Warmup {
            exchanges: p.warmup_exchanges,
            answered: p.warmup_answered,
        });
    timing.lost_samples = collected.board.controller_sum(|c| c.lost);
    timing.duplicate_samples = collected.board.controller_sum(|c| c.duplicates)
        + collected.board.plant_sum(|p| p.duplicate_controls);
    timing.out_of_order_samples = collected.board.controller_sum(|c| c.out_of_order)
        + collected.board.plant_sum(|p| p.late_controls);
    let recorded_rows = collected.board.controller_sum(|c| c.answered + c.rejected);
    if recorded_rows > 0 {
        timing.recording = Some(RecordingCost {
            rows: recorded_rows,
            telemetry_publish_mean_ns: collected
                .board
                .controller_sum(|c| c.telemetry_publish_ns_total)
                as f64
                / recorded_rows as f64,
            telemetry_publish_max_ns: collected
                .board
                .controller
                .values()
                .map(|c| c.telemetry_publish_ns_max)
                .max()
                .unwrap_or(0) as f64,
            compute_mean_ns: timing.compute_ns.as_ref().map(|c| c.mean),
        });
    }
    let stalled = stalled_child;
    Ok(LaunchOutcome {
        sink,
        timing,
        loop_timing,
        probe,
        controller_cpu_probe,
        ipc_probe,
        faults,
        fallen_at,
        interrupted,
        operator_stop,
        operator_events,
        operator_event_count,
        failure,
        stalled,
        recording_failed,
        rows,
        aborted,
    })
}

/// Rows of each telemetry stream the drain takes per pass.
const DRAIN_ROWS: usize = 4096;

/// Takes at most [`DRAIN_ROWS`] rows of one telemetry stream: a row of the pinned
/// publisher goes to `take`; a row of any other (`publishers` lists those on the service)
/// is counted in `foreign` and dropped. True if the stream may hold more.
fn drain_stream<T>(
    rx: &Subscriber<ipc::Service, T, ()>,
    name: &str,
    pin: &mut PeerPin,
    publishers: impl Fn() -> Vec<u128>,
    foreign: &mut u64,
    mut take: impl FnMut(&T),
) -> bool
where
    T: std::fmt::Debug + ZeroCopySend + Copy + 'static,
{
    for _ in 0..DRAIN_ROWS {
        let Ok(Some((row, from))) = iox::receive_from(rx, name) else {
            return false;
        };
        if pin.admit(from, &publishers) {
            take(&row);
        } else {
            *foreign += 1;
        }
    }
    true
}

/// Rows per message to the writer thread.
const SINK_BATCH: usize = 1024;

/// The joined rows on their way to the writer: counted (faults, the fall) here, in
/// order, and sent in batches; every few seconds the faults so far go too, for the
/// rewritten report.json.
#[derive(Default)]
struct RowsOut {
    batch: Vec<Row>,
    faults: Faults,
    fallen_at: Option<u64>,
    last_faults_sent: Option<Instant>,
    /// Every row is kept in `rows` (up to an abort).
    keep_rows: bool,
    rows: Vec<Row>,
    envelope: Option<Envelope>,
    /// The envelope's first objection: no row after it is counted, kept or written.
    aborted: Option<String>,
}

impl RowsOut {
    fn release(
        &mut self,
        collected: &mut Collected,
        config: &Config,
        all: bool,
        writer: Option<&SinkThread>,
        launcher_faults: &Faults,
    ) {
        let Some(join) = collected.join.as_mut() else {
            return;
        };
        if let Some(writer) = writer {
            if !collected.operator_unsent.is_empty() {
                writer.send(SinkMessage::Operator(std::mem::take(
                    &mut collected.operator_unsent,
                )));
            }
        }
        join.release(config, all, &mut self.batch);
        if self.aborted.is_some() {
            self.batch.clear();
        }
        if let Some(Envelope(check)) = self.envelope.as_mut() {
            if let Some(at) = self.batch.iter().position(|row| {
                let why = check(row);
                let stop = why.is_some();
                self.aborted = self.aborted.take().or(why);
                stop
            }) {
                self.batch.truncate(at + 1);
            }
        }
        if self.batch.is_empty() {
            return;
        }
        if self.keep_rows {
            self.rows.extend_from_slice(&self.batch);
        }
        for row in &self.batch {
            self.faults.count_row(row);
            if row.flags & flags::FALLEN != 0 && self.fallen_at.is_none() {
                self.fallen_at = Some(row.k);
                self.faults.event(
                    row.k,
                    event_kind::FALLEN,
                    format!(
                        "|x1| = {} rad is beyond limits.fallen-angle-rad",
                        row.x1.abs()
                    ),
                );
            }
            self.faults.plant_events(row.k, row.flags);
        }
        let Some(writer) = writer else {
            self.batch.clear();
            return;
        };
        // In batches of at most SINK_BATCH rows: the writer's channel holds a bounded
        // number of rows, however far a drain got behind.
        for chunk in self.batch.chunks(SINK_BATCH) {
            writer.send(SinkMessage::Rows(chunk.to_vec()));
        }
        self.batch.clear();
        if self
            .last_faults_sent
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
        {
            self.last_faults_sent = Some(Instant::now());
            let mut so_far = launcher_faults.clone();
            so_far.merge(self.faults.clone());
            writer.send(SinkMessage::Faults(so_far));
        }
    }
}

/// The number of plant epoch `epoch` in order of appearance (0, 1, …), as telemetry.csv's
/// `epoch` column has it; a new one is numbered next.
fn epoch_index(epochs: &mut Vec<u64>, epoch: u64) -> u64 {
    (match epochs.iter().position(|e| *e == epoch) {
        Some(i) => i,
        None => {
            epochs.push(epoch);
            epochs.len() - 1
        }
    }) as u64
}

/// One row of the join: the plant's row of a tick with the controller's, if it came
/// (and was not a rejected state); plant epochs are numbered in the order they appear.
fn joined_row(
    config: &Config,
    epochs: &mut Vec<u64>,
    p: &PlantTelemetry,
    c: Option<&ControllerTelemetry>,
) -> Row {
    let index = epoch_index(epochs, p.epoch);
    let controller_flags = c.map_or(0, |c| c.flags);
    let xd = config.reference.at(p.t_s).xd;
    Row {
        epoch: index,
        k: p.seq,
        t: p.t_s,
        x1: p.x1_rad,
        x2: p.x2_rad_s,
        xd,
        e: xd - p.x1_rad,
        controller: c
            .filter(|c| c.flags & flags::REJECTED_STATE == 0)
            .map(|c| ControllerColumns {
                s: c.s,
                u: c.u,
                f_hat: c.f_hat,
                g_hat: c.g_hat,
                h_hat: c.h_hat,
                x3d: c.x3d_m,
            }),
        u_applied: p.u_applied,
        f: p.f,
        g: p.g,
        flags: p.flags | controller_flags,
        x3: p.x3_m,
        x4: p.x4_m_s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plant_row(epoch: u64, seq: u64) -> PlantTelemetry {
        PlantTelemetry {
            epoch,
            seq,
            t_s: seq as f64 * 1e-3,
            x1_rad: 0.05,
            x2_rad_s: 0.0,
            x3_m: f64::NAN,
            x4_m_s: f64::NAN,
            f: 0.0,
            g: 1.0,
            d: 0.0,
            u_applied: 0.5,
            u_received: 0.5,
            round_trip_ns: 1,
            lateness_ns: 0,
            flags: 0,
            wire_version: afsmc_common::wire::WIRE_VERSION,
        }
    }

    fn controller_row(epoch: u64, seq: u64) -> ControllerTelemetry {
        ControllerTelemetry {
            epoch,
            seq,
            t_s: seq as f64 * 1e-3,
            x1_rad: 0.05,
            x2_rad_s: 0.0,
            xd_rad: 0.0,
            e_rad: -0.05,
            s: 0.1,
            u: 0.5,
            f_hat: 0.0,
            g_hat: 1.0,
            h_hat: 0.0,
            x3_m: f64::NAN,
            x4_m_s: f64::NAN,
            x3d_m: f64::NAN,
            compute_ns: 100,
            state_age_ns: 100,
            flags: 0,
            wire_version: afsmc_common::wire::WIRE_VERSION,
        }
    }

    /// A flood from the pinned controller (each row repeated, and rows of a plant epoch
    /// that does not exist) costs rows, counted, never memory: the join holds at most
    /// MAX_CONTROLLER_ROWS, and every tick's row is still joined with its controller row.
    #[test]
    fn a_flood_of_controller_rows_is_bounded_counted_and_never_written() {
        let config = Config::default();
        let mut join = Joiner::default();
        let mut out = Vec::new();
        let (epoch, ticks, extra) = (7u64, 3000u64, 50u64);
        let mut most = 0;
        for k in 0..ticks {
            assert!(join.add_controller(&controller_row(epoch, k)));
            assert!(!join.add_controller(&controller_row(epoch, k)), "a repeat");
            for i in 1..extra {
                join.add_controller(&controller_row(!epoch, k * extra + i));
            }
            most = most.max(join.controller.len());
            join.add_plant(&plant_row(epoch, k));
            join.release(&config, false, &mut out);
        }
        join.release(&config, true, &mut out);
        assert!(most <= MAX_CONTROLLER_ROWS, "held {most}");
        assert!(join.newest.len() <= 2);
        assert_eq!(out.len() as u64, ticks, "one row per tick");
        assert!(out
            .iter()
            .enumerate()
            .all(|(i, r)| r.k == i as u64 && r.epoch == 0 && r.controller.is_some()));
        assert_eq!(join.surplus, ticks * extra, "every extra row counted, once");
        assert!(join.controller.is_empty());
        // A row for a tick already written is counted, not kept.
        assert!(!join.add_controller(&controller_row(epoch, 5)));
        assert_eq!(join.surplus, ticks * extra + 1);
    }

    /// Rows of the plant's own epoch far ahead fill the bound; the ones beyond it are
    /// refused, and all are counted: none is kept past the bound, none is written.
    #[test]
    fn controller_rows_far_ahead_fill_the_bound_and_the_rest_are_refused_and_counted() {
        let config = Config::default();
        let mut join = Joiner::default();
        let mut out = Vec::new();
        join.add_plant(&plant_row(1, 0));
        let beyond = 100;
        for i in 0..MAX_CONTROLLER_ROWS as u64 + beyond {
            join.add_controller(&controller_row(1, 1_000_000 + i));
        }
        assert_eq!(join.controller.len(), MAX_CONTROLLER_ROWS);
        assert_eq!(join.surplus, beyond);
        join.release(&config, true, &mut out);
        assert_eq!(out.len(), 1, "the plant's row, without a controller row");
        assert!(out[0].controller.is_none());
        assert_eq!(join.surplus, MAX_CONTROLLER_ROWS as u64 + beyond);
    }

    /// The drain takes the pinned publisher's rows and counts another's without using
    /// them (end to end a second publisher cannot attach: the service admits one).
    #[test]
    fn the_drain_counts_rows_of_a_second_publisher_as_foreign_and_never_takes_them() {
        let instance = format!("launcher-drain-{}", std::process::id());
        let name = ServiceNames::new(&instance).plant_telemetry;
        let node = iox::create_node(&format!("test-{instance}")).unwrap();
        // Made here with room for two publishers, as iox::open_pubsub never would.
        let service = node
            .service_builder(&iceoryx2::prelude::ServiceName::new(&name).unwrap())
            .publish_subscribe::<PlantTelemetry>()
            .max_publishers(2)
            .subscriber_max_buffer_size(64)
            .create()
            .unwrap();
        let rx = service
            .subscriber_builder()
            .buffer_size(64)
            .create()
            .unwrap();
        let pinned = service.publisher_builder().create().unwrap();
        let other = service.publisher_builder().create().unwrap();
        let mut pin = PeerPin::default();
        let mut foreign = 0;
        let mut taken = Vec::new();
        let ids = || iox::publisher_ids(&service);
        pinned.send_copy(plant_row(1, 0)).unwrap();
        assert!(!drain_stream(
            &rx,
            &name,
            &mut pin,
            ids,
            &mut foreign,
            |r| { taken.push(r.seq) }
        ));
        for seq in 1..4 {
            other.send_copy(plant_row(1, 100 + seq)).unwrap();
            pinned.send_copy(plant_row(1, seq)).unwrap();
        }
        assert!(!drain_stream(
            &rx,
            &name,
            &mut pin,
            ids,
            &mut foreign,
            |r| { taken.push(r.seq) }
        ));
        assert_eq!(taken, [0, 1, 2, 3]);
        assert_eq!(foreign, 3);
    }
}
