//! The loop across the Zenoh bridge beside the loop on one host and a bare Zenoh
//! ping-pong, measured the same way in the same run (docs/distributed.md):
//!
//! ```text
//! cargo bench -p integration-tests --bench bridge
//! ```
//!
//! 1. **Bare Zenoh.** `afsmc-bridge zenoh-pong` and `afsmc-bridge zenoh-ping` on
//!    127.0.0.1: a 64-byte ping (a `PlantState`'s size) answered by a 48-byte pong (a
//!    `ControlInput`'s), peer mode, TCP, express, paced at 1 kHz, then free-running.
//! 2. **Direct.** The real `afsmc-controller` on one instance and this program as the
//!    plant on the same instance (`afsmc_common::plant_port`, the port `plant-sim` uses):
//!    publish a state at each 1 ms deadline, wait for its answer, time it on the plant's
//!    clock (received − published), as `plant-sim` does; then free-running, each state
//!    published as soon as the previous answer came (lockstep's pace).
//! 3. **Bridged.** The same, the controller on instance C behind `afsmc-bridge --side
//!    controller`, this plant on instance P behind `afsmc-bridge --side plant`, the two
//!    bridges talking Zenoh over 127.0.0.1 as two hosts would.
//!
//! A paced round trip that takes longer than a period sends the next state at the next
//! deadline still ahead (the plant's skip policy), as zenoh-ping does. The controller and
//! this plant are pinned to CPU 0 with the loop's default real-time settings, as in
//! `afsmc run`; the bridges and the ping-pong run on any CPU (`AFSMC_BENCH_PIN_BRIDGES=1`
//! pins the bridges to CPU 0 too). The machine is shared, so the paced measurements are
//! interleaved: rounds of 2 s of each kind in turn, pooled, so that a busy minute weighs
//! on all three alike. `AFSMC_BENCH_S` (default 10) sets the seconds of each kind.

#![allow(clippy::expect_used, clippy::unwrap_used, clippy::panic)]

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use afsmc_common::iox;
use afsmc_common::plant_port::{PlantPort, Take};
use afsmc_config::Config;
use afsmc_config::{Mode, PlantKind, RealtimeConfig};

/// The bridged p99 wanted, as a multiple of the bare Zenoh p99 of the same run.
const TARGET_RATIO: f64 = 1.5;
const PERIOD_NS: u64 = 1_000_000;
const WARMUP: u64 = 500;

/// A child killed and reaped when dropped.
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(self.0.id() as i32, libc::SIGTERM) };
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(3) {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `program`; on any CPU unless `pinned` (then it inherits this process's CPU 0).
fn spawn_on(program: &PathBuf, args: &[&str], log: &str, pinned: bool) -> Proc {
    let log = std::fs::File::create(std::env::temp_dir().join(log)).unwrap();
    let mut command = Command::new(program);
    command
        .args(args)
        .env("NO_COLOR", "1")
        .stdin(Stdio::null())
        .stdout(log.try_clone().unwrap())
        .stderr(log);
    if !pinned {
        any_cpu(&mut command);
    }
    Proc(
        command
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {}: {e}", program.display())),
    )
}

/// The child may run on every CPU (this process is pinned to CPU 0).
fn any_cpu(command: &mut Command) {
    use std::os::unix::process::CommandExt as _;
    // SAFETY: only async-signal-safe calls between fork and exec: sched_setaffinity on
    // the child itself with a set on the stack.
    unsafe {
        command.pre_exec(|| {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            for cpu in 0..libc::CPU_SETSIZE as usize {
                libc::CPU_SET(cpu, &mut set);
            }
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
            Ok(())
        });
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Percentiles of round trips (ns in, µs out) and the rate.
#[derive(Debug, Clone, Default)]
struct Figures {
    count: u64,
    p50: f64,
    p99: f64,
    p999: f64,
    max: f64,
    per_s: f64,
    lost: u64,
}

impl Figures {
    fn of(mut ns: Vec<u64>, seconds: f64, lost: u64) -> Self {
        ns.sort_unstable();
        let q = |f: f64| {
            if ns.is_empty() {
                return f64::NAN;
            }
            let i = ((ns.len() as f64 * f).ceil() as usize).clamp(1, ns.len()) - 1;
            ns[i] as f64 / 1e3
        };
        Self {
            count: ns.len() as u64,
            p50: q(0.5),
            p99: q(0.99),
            p999: q(0.999),
            max: ns.last().map_or(f64::NAN, |m| *m as f64 / 1e3),
            per_s: ns.len() as f64 / seconds,
            lost,
        }
    }

    fn row(&self, what: &str) -> String {
        format!(
            "| {what} | {:.0} | {:.0} | {:.0} | {:.0} | {:.0} | {} | {} |",
            self.p50, self.p99, self.p999, self.max, self.per_s, self.count, self.lost
        )
    }
}

/// One zenoh-ping run: the measured round trips (ns), the seconds measured, the lost.
fn ping(bridge: &PathBuf, endpoint: &str, rate_hz: f64, seconds: f64) -> (Vec<u64>, f64, u64) {
    let samples = std::env::temp_dir().join(format!("bench-ping-{}.txt", std::process::id()));
    let mut command = Command::new(bridge);
    command
        .args([
            "zenoh-ping",
            "--connect",
            endpoint,
            "--rate-hz",
            &rate_hz.to_string(),
            "--duration-s",
            &seconds.to_string(),
            "--warmup",
            "200",
            "--samples-out",
        ])
        .arg(&samples)
        .env("NO_COLOR", "1");
    any_cpu(&mut command);
    let out = command.output().unwrap();
    assert!(
        out.status.success(),
        "zenoh-ping failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_str(line.trim()).unwrap();
    let ns: Vec<u64> = std::fs::read_to_string(&samples)
        .unwrap()
        .lines()
        .filter_map(|l| l.parse().ok())
        .collect();
    let _ = std::fs::remove_file(&samples);
    let elapsed = ns.len() as f64 / v["rate_per_s"].as_f64().unwrap().max(1e-9);
    (ns, elapsed, v["lost"].as_u64().unwrap())
}

/// This program as the plant on `instance`: paced at 1 kHz (`paced`) or free-running.
fn plant_loop(
    port: &mut PlantPort,
    seq: &mut u64,
    paced: bool,
    seconds: f64,
    warmup: u64,
) -> (Vec<u64>, f64, u64) {
    let stop = AtomicBool::new(false);
    let mut rtts = Vec::with_capacity((seconds * 1000.0) as usize + warmup as usize);
    let (mut lost, mut done) = (0u64, 0u64);
    let mut start = iox::monotonic_ns() + 2 * PERIOD_NS;
    let mut k = 0u64;
    let mut measured_from = None;
    loop {
        if paced {
            iox::sleep_until_ns(start + k * PERIOD_NS);
        }
        *seq += 1;
        let published = port
            .publish_state(*seq, *seq as f64 * 1e-3, 0.01, 0.0, 0)
            .unwrap();
        let answer = port
            .take_control(*seq, published + 100_000_000, &stop)
            .unwrap();
        done += 1;
        if measured_from.is_some() {
            match answer {
                Take::Control { received_ns, .. } => rtts.push(received_ns - published),
                _ => lost += 1,
            }
        }
        if done == warmup.max(1) {
            measured_from = Some(iox::monotonic_ns());
            start = iox::monotonic_ns() + PERIOD_NS;
            k = 0;
            continue;
        }
        if let Some(from) = measured_from {
            if iox::monotonic_ns() - from >= (seconds * 1e9) as u64 {
                let elapsed = (iox::monotonic_ns() - from) as f64 / 1e9;
                return (rtts, elapsed, lost);
            }
        }
        k += 1;
        let now = iox::monotonic_ns();
        while paced && start + k * PERIOD_NS < now {
            k += 1;
        }
    }
}

/// Opens the plant's port on `instance` and waits (at most a minute) for the controller.
fn plant_port(instance: &str) -> PlantPort {
    let port = PlantPort::open(instance, PERIOD_NS, 0x5eed ^ u64::from(std::process::id()))
        .expect("the plant's port");
    let start = Instant::now();
    loop {
        let p = port.peers();
        if p.state_subscriber && p.state_listener && p.control_publisher {
            return port;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no controller on {instance}: {p:?}"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn write_config(name: &str, c: &Config) -> String {
    let path = std::env::temp_dir().join(name);
    std::fs::write(&path, c.to_toml()).unwrap();
    path.display().to_string()
}

/// Samples pooled over rounds.
#[derive(Default)]
struct Pool {
    ns: Vec<u64>,
    seconds: f64,
    lost: u64,
}

impl Pool {
    fn add(&mut self, (ns, seconds, lost): (Vec<u64>, f64, u64)) {
        self.ns.extend(ns);
        self.seconds += seconds;
        self.lost += lost;
    }

    fn figures(self) -> Figures {
        Figures::of(self.ns, self.seconds, self.lost)
    }
}

fn main() {
    let seconds: f64 = std::env::var("AFSMC_BENCH_S")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10.0);
    let pin_bridges = std::env::var("AFSMC_BENCH_PIN_BRIDGES").is_ok_and(|v| v == "1");
    const ROUND_S: f64 = 2.0;
    let rounds = (seconds / ROUND_S).ceil().max(1.0) as usize;
    eprintln!("bridge bench: building the release binaries (once)");
    let bin_dir = integration_tests::bin_dir();
    let status = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
        .current_dir(integration_tests::workspace_root())
        .args(["build", "--release", "-p", "afsmc-bridge", "--bins"])
        .status()
        .unwrap();
    assert!(status.success(), "building afsmc-bridge failed");
    let bridge = bin_dir.join("afsmc-bridge");
    let controller = bin_dir.join("afsmc-controller");
    let tag = format!("{}", std::process::id());

    // The plant side of this process: the loop's default real-time settings (CPU 0).
    for refusal in afsmc_common::realtime::apply(&RealtimeConfig::default()) {
        eprintln!("bridge bench: {refusal}");
    }
    let mut config = Config::default();
    config.run.mode = Mode::Realtime;

    // Everything is started first and stays up; idle, it costs nothing.
    let zenoh_endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let _pong = spawn_on(
        &bridge,
        &["zenoh-pong", "--listen", &zenoh_endpoint],
        &format!("bench-pong-{tag}.log"),
        false,
    );
    let direct_instance = format!("bench-direct-{tag}");
    let direct_config = write_config(&format!("bench-direct-{tag}.toml"), &config);
    let _direct_controller = spawn_on(
        &controller,
        &["--config", &direct_config, "--instance", &direct_instance],
        &format!("bench-direct-controller-{tag}.log"),
        true,
    );
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut c = config.clone();
    c.bridge.link = format!("bench-link-{tag}");
    c.plant.kind = PlantKind::External;
    c.bridge.listen = vec![endpoint.clone()];
    let mut p = config.clone();
    p.bridge.link = c.bridge.link.clone();
    p.bridge.listen = Vec::new();
    p.bridge.connect = vec![endpoint];
    let (ci, pi) = (format!("bench-c-{tag}"), format!("bench-p-{tag}"));
    let cc = write_config(&format!("bench-c-{tag}.toml"), &c);
    let pc = write_config(&format!("bench-p-{tag}.toml"), &p);
    let _controller_bridge = spawn_on(
        &bridge,
        &[
            "run",
            "--side",
            "controller",
            "--config",
            &cc,
            "--instance",
            &ci,
        ],
        &format!("bench-bridge-c-{tag}.log"),
        pin_bridges,
    );
    let _bridged_controller = spawn_on(
        &controller,
        &["--config", &cc, "--instance", &ci],
        &format!("bench-bridged-controller-{tag}.log"),
        true,
    );
    let _plant_bridge = spawn_on(
        &bridge,
        &["run", "--side", "plant", "--config", &pc, "--instance", &pi],
        &format!("bench-bridge-p-{tag}.log"),
        pin_bridges,
    );
    let mut direct = plant_port(&direct_instance);
    let mut bridged = plant_port(&pi);
    let (mut direct_seq, mut bridged_seq) = (0, 0);
    plant_loop(&mut direct, &mut direct_seq, true, 0.5, WARMUP);
    plant_loop(&mut bridged, &mut bridged_seq, true, 0.5, WARMUP);

    eprintln!(
        "bridge bench: {rounds} rounds of {ROUND_S} s, paced at 1 kHz: bare Zenoh, one host, \
         bridged, in turn"
    );
    let (mut zenoh_paced, mut direct_paced, mut bridged_paced) =
        (Pool::default(), Pool::default(), Pool::default());
    for round in 0..rounds {
        for kind in (0..3).map(|i| (i + round) % 3) {
            match kind {
                0 => zenoh_paced.add(ping(&bridge, &zenoh_endpoint, 1000.0, ROUND_S)),
                1 => direct_paced.add(plant_loop(&mut direct, &mut direct_seq, true, ROUND_S, 100)),
                _ => bridged_paced.add(plant_loop(
                    &mut bridged,
                    &mut bridged_seq,
                    true,
                    ROUND_S,
                    100,
                )),
            }
        }
    }
    eprintln!("bridge bench: free-running (lockstep pace)");
    let free_s = seconds / 2.0;
    let mut zenoh_free = Pool::default();
    zenoh_free.add(ping(&bridge, &zenoh_endpoint, 0.0, free_s));
    let mut direct_free = Pool::default();
    direct_free.add(plant_loop(&mut direct, &mut direct_seq, false, free_s, 500));
    let mut bridged_free = Pool::default();
    bridged_free.add(plant_loop(
        &mut bridged,
        &mut bridged_seq,
        false,
        free_s,
        500,
    ));
    drop((direct, bridged));
    let (zenoh_paced, direct_paced, bridged_paced) = (
        zenoh_paced.figures(),
        direct_paced.figures(),
        bridged_paced.figures(),
    );
    let (zenoh_free, direct_free, bridged_free) = (
        zenoh_free.figures(),
        direct_free.figures(),
        bridged_free.figures(),
    );

    println!();
    println!(
        "Round trips on 127.0.0.1 (µs; rate = round trips, i.e. ticks, per second); paced: \
         {rounds} interleaved rounds of {ROUND_S} s each; bridges {}",
        if pin_bridges {
            "pinned to CPU 0"
        } else {
            "on any CPU"
        }
    );
    println!();
    println!("| what | p50 | p99 | p99.9 | max | rate /s | count | lost |");
    println!("|---|---:|---:|---:|---:|---:|---:|---:|");
    println!(
        "{}",
        zenoh_paced.row("bare Zenoh ping-pong (64 B / 48 B), paced at 1 kHz")
    );
    println!("{}", zenoh_free.row("bare Zenoh ping-pong, free-running"));
    println!(
        "{}",
        direct_paced.row("loop on one host (iceoryx2), paced at 1 kHz")
    );
    println!("{}", direct_free.row("loop on one host, lockstep pace"));
    println!(
        "{}",
        bridged_paced.row("loop through the bridge, paced at 1 kHz")
    );
    println!(
        "{}",
        bridged_free.row("loop through the bridge, lockstep pace")
    );
    println!();
    let ratio = bridged_paced.p99 / zenoh_paced.p99;
    println!(
        "bridged p99 / bare Zenoh p99 (paced at 1 kHz) = {ratio:.2} (target <= {TARGET_RATIO}): {}",
        if ratio <= TARGET_RATIO {
            "met"
        } else {
            "NOT met"
        }
    );
    println!(
        "bridged lockstep pace / bare Zenoh free-running = {:.2}",
        bridged_free.per_s / zenoh_free.per_s
    );
}
