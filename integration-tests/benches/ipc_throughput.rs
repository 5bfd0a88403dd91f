//! Lockstep throughput through IPC beside iceoryx2's bare round trip, measured the same
//! way in the same run:
//!
//! ```text
//! cargo bench -p integration-tests --bench ipc_throughput
//! ```
//!
//! 1. **Bare round trip.** This binary starts itself again as a "pong" child process (the
//!    environment variable `AFSMC_BENCH_PONG` names the instance). The parent plays the
//!    plant, the child the controller, on the same services, message types and options as
//!    the loop (`afsmc_common::iox`): publish a `PlantState` and notify the state event;
//!    the child, woken by `ppoll` on its listener's descriptor, answers with a
//!    `ControlInput` and notifies the control event; the parent, woken the same way, takes
//!    the answer. Nothing else: no control law, no telemetry. Both processes are pinned to
//!    CPU 0 with the loop's default real-time settings (`RealtimeConfig::default()`). The
//!    round trip is the plant's: received − published, on one clock.
//! 2. **The real loop.** `afsmc run --mode lockstep --duration 120` with the release
//!    binaries (built first, so that compiling does not overlap the measurements). Ticks/s
//!    over the plant's loop (from the `running` and `finished` lines of `plant.log`) and
//!    over the whole `afsmc run` (start-up, CSV and report included); the round trip
//!    percentiles come from `report.json`.
//!
//! The bare round trip is measured before and after the loop; the table shows every rate
//! and the ratio of lockstep to the faster bare measurement against the target
//! (lockstep ≥ 0.5 × bare).
//! The machine is shared: run it several times. `AFSMC_BENCH_BARE_S` (default 5) and
//! `AFSMC_BENCH_LOCKSTEP` (default 120, seconds of simulated time) shorten a trial run.

#![allow(clippy::expect_used, clippy::unwrap_used, clippy::panic)]

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use afsmc_common::iox::{self, ServiceKind, Wake};
use afsmc_common::wire::{ControlInput, PlantState, ServiceNames, WIRE_VERSION};
use afsmc_config::RealtimeConfig;
use iceoryx2::prelude::*;

/// Set in the child: the instance whose services the pong side serves.
const PONG_ENV: &str = "AFSMC_BENCH_PONG";
/// Round trips before the measured window (page faults, first connections).
const WARMUP: u64 = 2_000;
/// The seq that tells the pong child to exit.
const STOP_SEQ: u64 = u64::MAX;
/// The lockstep rate wanted, as a fraction of the bare round-trip rate.
const TARGET_RATIO: f64 = 0.5;

fn main() {
    if let Ok(instance) = std::env::var(PONG_ENV) {
        pong(&instance);
        return;
    }
    let bare_s: f64 = env_number("AFSMC_BENCH_BARE_S", 5.0);
    let lockstep_s: f64 = env_number("AFSMC_BENCH_LOCKSTEP", 120.0);

    eprintln!("ipc_throughput: building the release binaries (once)");
    let bin_dir = integration_tests::bin_dir();

    // The bare round trip runs before and after the loop; the ratio is taken against the
    // faster of the two, the one other work on the machine disturbed least.
    eprintln!("ipc_throughput: bare iceoryx2 round trip for {bare_s} s");
    let before = bare_round_trip(bare_s);
    eprintln!("ipc_throughput: lockstep run of {lockstep_s} s of simulated time");
    let lockstep = lockstep_run(bin_dir, lockstep_s);
    eprintln!("ipc_throughput: bare iceoryx2 round trip again for {bare_s} s");
    let after = bare_round_trip(bare_s);
    print_table(&[before, after], &lockstep);
}

fn env_number(name: &str, default: f64) -> f64 {
    match std::env::var(name) {
        Ok(text) => text
            .parse()
            .unwrap_or_else(|_| panic!("{name}={text:?} is not a number")),
        Err(_) => default,
    }
}

/// Nearest-rank percentile of sorted values, in µs.
fn percentile_us(sorted_ns: &[u64], q: f64) -> f64 {
    if sorted_ns.is_empty() {
        return f64::NAN;
    }
    let n = sorted_ns.len();
    let rank = ((q * n as f64).ceil() as usize).clamp(1, n) - 1;
    sorted_ns[rank] as f64 / 1e3
}

// ---------------------------------------------------------------------------------------
// Bare round trip
// ---------------------------------------------------------------------------------------

struct Bare {
    round_trips: u64,
    wall_s: f64,
    p50_us: f64,
    p99_us: f64,
}

impl Bare {
    fn rate(&self) -> f64 {
        self.round_trips as f64 / self.wall_s
    }
}

fn bare_round_trip(seconds: f64) -> Bare {
    let instance = integration_tests::instance("ipcbench-bare");
    let exe = std::env::current_exe().expect("the path of this benchmark binary");
    let mut child = Command::new(exe)
        .env(PONG_ENV, &instance)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()
        .expect("cannot start the pong child");
    // The ping side runs on its own thread: pinning it to CPU 0 leaves the main thread,
    // which later starts `afsmc run`, with the affinity it had.
    let ping_instance = instance.clone();
    let result = std::thread::spawn(move || ping(&ping_instance, seconds)).join();

    let start = Instant::now();
    while child.try_wait().ok().flatten().is_none() && start.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(10));
    }
    if child.try_wait().ok().flatten().is_none() {
        let _ = child.kill();
        let _ = child.wait();
    }
    iox::remove_dead_nodes();
    match result {
        Ok(bare) => bare,
        Err(panic) => std::panic::resume_unwind(panic),
    }
}

/// The plant's side of the bare round trip.
fn ping(instance: &str, seconds: f64) -> Bare {
    for refusal in afsmc_common::realtime::apply(&RealtimeConfig::default()) {
        eprintln!("ping: {refusal}");
    }
    let names = ServiceNames::new(instance);
    let node = iox::create_node(&format!("bench-ping-{instance}")).expect("ping node");
    let state_service = iox::open_pubsub::<PlantState>(&node, &names.state, ServiceKind::Sample)
        .expect("state service");
    let state = iox::publisher(&state_service, &names.state).expect("state publisher");
    let state_event = iox::open_event(&node, &names.state_event).expect("state event");
    let state_notifier = iox::notifier(&state_event, &names.state_event).expect("state notifier");
    let control_service =
        iox::open_pubsub::<ControlInput>(&node, &names.control, ServiceKind::Sample)
            .expect("control service");
    let control = iox::subscriber(&control_service, &names.control, ServiceKind::Sample)
        .expect("control subscriber");
    let control_event = iox::open_event(&node, &names.control_event).expect("control event");
    let control_listener =
        iox::listener(&control_event, &names.control_event).expect("control listener");

    // The plant's start-up handshake, plus the child's notifier.
    let waiting = Instant::now();
    while !(state_service.dynamic_config().number_of_subscribers() > 0
        && state_event.dynamic_config().number_of_listeners() > 0
        && control_service.dynamic_config().number_of_publishers() > 0
        && control_event.dynamic_config().number_of_notifiers() > 0)
    {
        assert!(
            waiting.elapsed() < Duration::from_secs(10),
            "the pong child did not connect within 10 s"
        );
        std::thread::sleep(Duration::from_millis(1));
    }

    let epoch = iox::monotonic_ns();
    let window_ns = (seconds * 1e9) as u64;
    let mut round_trips_ns: Vec<u64> = Vec::with_capacity(1 << 20);
    let mut window_start: Option<u64> = None;
    let mut seq: u64 = 0;
    let wall_ns = loop {
        let published = iox::monotonic_ns();
        let sample = PlantState {
            epoch,
            seq,
            period_ns: 1_000_000,
            publish_ns: published,
            t_s: 0.0,
            x1_rad: 0.0,
            x2_rad_s: 0.0,
            x3_m: f64::NAN,
            x4_m_s: f64::NAN,
            flags: 0,
            wire_version: WIRE_VERSION,
        };
        iox::send(&state, sample, &names.state).expect("send the state");
        state_notifier.notify().expect("notify the state event");
        let received = loop {
            let mut answered = false;
            while let Some(s) = control.receive().expect("receive a control") {
                answered |= s.epoch == epoch && s.seq == seq;
            }
            if answered {
                break iox::monotonic_ns();
            }
            let ready = || control.has_samples().unwrap_or(false);
            if iox::wait_for_event(&control_listener, Duration::from_secs(2), ready)
                == Wake::Timeout
            {
                panic!("the pong child did not answer seq {seq} within 2 s");
            }
        };
        if seq >= WARMUP {
            let start = *window_start.get_or_insert(published);
            round_trips_ns.push(received - published);
            if received - start >= window_ns {
                break received - start;
            }
        }
        seq += 1;
    };
    let stop = PlantState {
        epoch,
        seq: STOP_SEQ,
        period_ns: 1_000_000,
        publish_ns: iox::monotonic_ns(),
        t_s: 0.0,
        x1_rad: 0.0,
        x2_rad_s: 0.0,
        x3_m: f64::NAN,
        x4_m_s: f64::NAN,
        flags: 0,
        wire_version: WIRE_VERSION,
    };
    iox::send(&state, stop, &names.state).expect("send the stop");
    state_notifier.notify().expect("notify the stop");

    round_trips_ns.sort_unstable();
    Bare {
        round_trips: round_trips_ns.len() as u64,
        wall_s: wall_ns as f64 / 1e9,
        p50_us: percentile_us(&round_trips_ns, 0.50),
        p99_us: percentile_us(&round_trips_ns, 0.99),
    }
}

/// The controller's side of the bare round trip: answer every state at once.
fn pong(instance: &str) {
    for refusal in afsmc_common::realtime::apply(&RealtimeConfig::default()) {
        eprintln!("pong: {refusal}");
    }
    let names = ServiceNames::new(instance);
    let node = iox::create_node(&format!("bench-pong-{instance}")).expect("pong node");
    let state_service = iox::open_pubsub::<PlantState>(&node, &names.state, ServiceKind::Sample)
        .expect("state service");
    let state =
        iox::subscriber(&state_service, &names.state, ServiceKind::Sample).expect("subscriber");
    let state_event = iox::open_event(&node, &names.state_event).expect("state event");
    let state_listener = iox::listener(&state_event, &names.state_event).expect("state listener");
    let control_service =
        iox::open_pubsub::<ControlInput>(&node, &names.control, ServiceKind::Sample)
            .expect("control service");
    let control = iox::publisher(&control_service, &names.control).expect("control publisher");
    let control_event = iox::open_event(&node, &names.control_event).expect("control event");
    let control_notifier =
        iox::notifier(&control_event, &names.control_event).expect("control notifier");

    let mut last_seen = Instant::now();
    loop {
        let ready = || state.has_samples().unwrap_or(false);
        if iox::wait_for_event(&state_listener, Duration::from_secs(1), ready) == Wake::Timeout
            && last_seen.elapsed() > Duration::from_secs(30)
        {
            eprintln!("pong: no state for 30 s, the parent is gone; exiting");
            return;
        }
        while let Some(sample) = state.receive().expect("receive a state") {
            let s = *sample;
            drop(sample);
            last_seen = Instant::now();
            if s.seq == STOP_SEQ {
                return;
            }
            let answer = ControlInput::answering(&s, 0.0, 0);
            iox::send(&control, answer, &names.control).expect("send the control");
            control_notifier.notify().expect("notify the control event");
        }
    }
}

// ---------------------------------------------------------------------------------------
// The real loop
// ---------------------------------------------------------------------------------------

struct Lockstep {
    /// Ticks the plant ran (k = 0..=N).
    ticks: u64,
    /// The plant's loop alone: `running` → `finished` in plant.log.
    loop_s: Option<f64>,
    /// The whole `afsmc run` process.
    process_s: f64,
    p50_us: f64,
    p99_us: f64,
    deadline_misses: u64,
    out: std::path::PathBuf,
}

fn lockstep_run(bin_dir: &Path, simulated_s: f64) -> Lockstep {
    let instance = integration_tests::instance("ipcbench-lockstep");
    let out = integration_tests::scratch("bench-ipc-throughput");
    let out_text = out.to_str().expect("a UTF-8 path").to_string();
    let duration = format!("{simulated_s}");
    let args = [
        "run",
        "--mode",
        "lockstep",
        "--duration",
        &duration,
        "--out",
        &out_text,
        "--instance",
        &instance,
    ];
    assert!(
        bin_dir.join("afsmc").is_file(),
        "no afsmc in {}",
        bin_dir.display()
    );
    let started = Instant::now();
    let (status, text) = integration_tests::run_afsmc(&args, &instance, Duration::from_secs(1_800));
    let process_s = started.elapsed().as_secs_f64();
    assert!(status.success(), "afsmc {args:?} failed: {status}\n{text}");

    let report = integration_tests::report(&out);
    let timing = &report["timing"];
    let round_trip = &timing["round_trip_us"];
    let number = |v: &serde_json::Value, what: &str| {
        v.as_f64()
            .unwrap_or_else(|| panic!("report.json has no number at {what}: {v}"))
    };
    let configured = report["configured_ticks"]
        .as_u64()
        .expect("report.json has `configured_ticks`")
        .saturating_sub(1);
    let log = std::fs::read_to_string(out.join("plant.log")).unwrap_or_default();
    let (loop_s, finished) = plant_loop_time(&log);
    Lockstep {
        ticks: finished.unwrap_or(configured + 1),
        loop_s,
        process_s,
        p50_us: number(&round_trip["p50"], "timing.round_trip_us.p50"),
        p99_us: number(&round_trip["p99"], "timing.round_trip_us.p99"),
        deadline_misses: timing["deadline_misses"].as_u64().unwrap_or(0),
        out,
    }
}

/// From plant.log: the seconds between the `running` and `finished` lines, and the tick
/// count the `finished` line states.
fn plant_loop_time(log: &str) -> (Option<f64>, Option<u64>) {
    let stamp = |line: &str| -> Option<std::time::SystemTime> {
        humantime::parse_rfc3339_weak(line.split_whitespace().next()?).ok()
    };
    let mut running = None;
    let mut finished = None;
    let mut ticks = None;
    for line in log.lines() {
        let line = &strip_ansi(line);
        if line.contains(" running") && line.contains("ticks=") {
            running = stamp(line);
        } else if line.contains(" finished") && line.contains("ticks=") {
            finished = stamp(line);
            ticks = line
                .split_whitespace()
                .find_map(|w| w.strip_prefix("ticks="))
                .and_then(|n| n.parse().ok());
        }
    }
    let seconds = match (running, finished) {
        (Some(a), Some(b)) => b.duration_since(a).ok().map(|d| d.as_secs_f64()),
        _ => None,
    };
    (seconds, ticks)
}

/// The line without ANSI colour sequences (`ESC [ … letter`), should a log have them.
fn strip_ansi(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for c in chars.by_ref() {
                if c.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

fn print_table(bare: &[Bare], lockstep: &Lockstep) {
    let bare_rate = bare.iter().map(Bare::rate).fold(0.0, f64::max);
    let process_rate = lockstep.ticks as f64 / lockstep.process_s;
    let loop_rate = lockstep.loop_s.map(|s| lockstep.ticks as f64 / s);
    println!();
    println!("ipc_throughput — both sides pinned to CPU 0, RealtimeConfig::default()");
    println!(
        "{:<44} {:>12} {:>9} {:>9}",
        "", "per second", "p50 µs", "p99 µs"
    );
    for (b, when) in bare.iter().zip(["before", "after"]) {
        println!(
            "{:<44} {:>12.0} {:>9.1} {:>9.1}   ({} round trips in {:.2} s)",
            format!("bare iceoryx2 round trips, {when} the loop"),
            b.rate(),
            b.p50_us,
            b.p99_us,
            b.round_trips,
            b.wall_s
        );
    }
    match (loop_rate, lockstep.loop_s) {
        (Some(rate), Some(s)) => println!(
            "{:<44} {:>12.0} {:>9.1} {:>9.1}   ({} ticks in {:.2} s)",
            "lockstep ticks, the plant's loop",
            rate,
            lockstep.p50_us,
            lockstep.p99_us,
            lockstep.ticks,
            s
        ),
        _ => println!(
            "{:<44} {:>12} {:>9.1} {:>9.1}   (plant.log had no running/finished times)",
            "lockstep ticks, the plant's loop", "?", lockstep.p50_us, lockstep.p99_us
        ),
    }
    println!(
        "{:<44} {:>12.0} {:>9} {:>9}   ({} ticks in {:.2} s, start-up and writing included)",
        "lockstep ticks, the whole `afsmc run`",
        process_rate,
        "",
        "",
        lockstep.ticks,
        lockstep.process_s
    );
    let verdict = |ratio: f64| {
        if ratio >= TARGET_RATIO {
            "meets the target"
        } else {
            "BELOW the target"
        }
    };
    if let Some(rate) = loop_rate {
        let ratio = rate / bare_rate;
        println!(
            "{:<44} {:>12.2}   target ≥ {TARGET_RATIO}: {}",
            "ratio lockstep (loop) / faster bare",
            ratio,
            verdict(ratio)
        );
    }
    let ratio = process_rate / bare_rate;
    println!(
        "{:<44} {:>12.2}   target ≥ {TARGET_RATIO}: {}",
        "ratio lockstep (whole run) / faster bare",
        ratio,
        verdict(ratio)
    );
    if lockstep.deadline_misses > 0 {
        println!(
            "note: the lockstep run counted {} deadline misses (lockstep timeouts)",
            lockstep.deadline_misses
        );
    }
    println!("lockstep run written to {}", lockstep.out.display());
}
