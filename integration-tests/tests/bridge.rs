//! The plant and the controller on two "hosts", bridged over Zenoh on 127.0.0.1: each side
//! has its own iceoryx2 instance (as two hosts would have), its own `afsmc-bridge`, and
//! the bridges meet under one link name. The controller's side is `afsmc run` with
//! `plant.kind = "external"` and `bridge.start = true`; the plant's side is `plant-sim`
//! and a bridge this test starts, kills, stops and restarts.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

use afsmc_common::flags;
use afsmc_config::Config;
use afsmc_config::{ControllerKind, Mode, PlantKind};
use integration_tests::{
    assert_nothing_left, bin, bin_dir, instance, report, run_afsmc, scratch, start_afsmc,
    telemetry_lines, wait_for_child, workspace_root, Guard,
};

const BOUND: Duration = Duration::from_secs(180);

/// The bridged runs share two CPUs with everything else: one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

/// `afsmc-bridge`, built once (release, like the other binaries) after them.
fn bridge_bin() -> PathBuf {
    static BUILT: OnceLock<PathBuf> = OnceLock::new();
    BUILT
        .get_or_init(|| {
            let dir = bin_dir();
            let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
            let status = Command::new(cargo)
                .current_dir(workspace_root())
                .args(["build", "--release", "-p", "afsmc-bridge", "--bins"])
                .status()
                .expect("cannot run cargo to build afsmc-bridge");
            assert!(status.success(), "building afsmc-bridge failed");
            dir.join("afsmc-bridge")
        })
        .clone()
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// One bridged set-up: the two hosts' instances, configuration files and folders.
struct Hosts {
    dir: PathBuf,
    controller_instance: String,
    plant_instance: String,
    controller_config: String,
    plant_config: String,
    out: PathBuf,
}

impl Hosts {
    fn new(test: &str, adjust: impl Fn(&mut Config)) -> Self {
        let dir = scratch(test);
        let link = instance(&format!("{test}link"));
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let mut base = Config::default();
        base.bridge.link = link;
        adjust(&mut base);

        let mut controller = base.clone();
        controller.plant.kind = PlantKind::External;
        controller.bridge.start = true;
        controller.bridge.listen = vec![endpoint.clone()];
        controller.bridge.connect = Vec::new();
        controller.validate().unwrap();
        let mut plant = base;
        plant.bridge.listen = Vec::new();
        plant.bridge.connect = vec![endpoint];
        plant.validate().unwrap();

        let write = |name: &str, c: &Config| {
            let path = dir.join(name);
            std::fs::write(&path, c.to_toml()).unwrap();
            path.display().to_string()
        };
        Hosts {
            controller_config: write("controller-host.toml", &controller),
            plant_config: write("plant-host.toml", &plant),
            controller_instance: instance(&format!("{test}c")),
            plant_instance: instance(&format!("{test}p")),
            out: dir.join("run"),
            dir,
        }
    }

    /// `afsmc run` on the controller's host: the controller and its bridge.
    fn start_launcher(&self) -> (Guard, PathBuf) {
        let out = self.out.display().to_string();
        start_afsmc(
            &[
                "run",
                "--config",
                &self.controller_config,
                "--instance",
                &self.controller_instance,
                "--out",
                &out,
            ],
            &self.controller_instance,
        )
    }

    /// The plant host's bridge; `n` numbers its log (a restarted one gets another).
    fn start_plant_bridge(&self, n: u32) -> Guard {
        let log = self.dir.join(format!("plant-bridge-{n}.log"));
        let mut command = Command::new(bridge_bin());
        command
            .args([
                "run",
                "--side",
                "plant",
                "--config",
                &self.plant_config,
                "--instance",
                &self.plant_instance,
            ])
            .env("NO_COLOR", "1")
            .stdout(std::fs::File::create(&log).unwrap())
            .stderr(std::fs::File::create(log.with_extension("err")).unwrap());
        Guard::spawn(command, &self.plant_instance)
    }

    fn start_plant(&self) -> Guard {
        let mut command = Command::new(bin("plant-sim"));
        command
            .args([
                "--config",
                &self.plant_config,
                "--instance",
                &self.plant_instance,
            ])
            .env("NO_COLOR", "1")
            .stdout(std::fs::File::create(self.dir.join("plant.out")).unwrap())
            .stderr(std::fs::File::create(self.plant_log()).unwrap());
        Guard::spawn(command, &self.plant_instance)
    }

    fn plant_log(&self) -> PathBuf {
        self.dir.join("plant.log")
    }

    /// Waits (bounded) until the plant's log says it has passed its start-up handshake.
    fn wait_until_running(&self) {
        let start = Instant::now();
        while !std::fs::read_to_string(self.plant_log())
            .unwrap_or_default()
            .contains("running")
        {
            assert!(
                start.elapsed() < BOUND,
                "the plant never started:\n{}",
                std::fs::read_to_string(self.plant_log()).unwrap_or_default()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Ends the plant side (plant done, bridge stopped) after the launcher ended, and
    /// checks that neither host's instance left anything behind.
    fn finish(&self, plant: &mut Guard, mut bridge: Guard) {
        let status = plant.wait(BOUND);
        assert!(
            status.success(),
            "plant-sim failed: {status}\n{}",
            std::fs::read_to_string(self.plant_log()).unwrap_or_default()
        );
        bridge.signal(libc::SIGTERM);
        let status = bridge.wait(BOUND);
        assert!(status.success(), "the plant's bridge failed: {status}");
        drop(bridge);
        assert_nothing_left(&self.plant_instance);
        assert_nothing_left(&self.controller_instance);
    }
}

fn lock() -> std::sync::MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Runs a whole bridged run with nothing done to it; returns the launcher's exit status
/// and its output.
fn bridged_run(hosts: &Hosts) -> (std::process::ExitStatus, String) {
    let (mut launcher, log) = hosts.start_launcher();
    let bridge = hosts.start_plant_bridge(0);
    let mut plant = hosts.start_plant();
    let status = launcher.wait(BOUND);
    drop(launcher);
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    hosts.finish(&mut plant, bridge);
    (status, text)
}

fn rows(dir: &Path) -> Vec<Vec<String>> {
    telemetry_lines(dir)[1..]
        .iter()
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect()
}

/// The number after `key=` in the plant's "finished" line.
fn plant_counter(hosts: &Hosts, key: &str) -> u64 {
    let log = std::fs::read_to_string(hosts.plant_log()).unwrap();
    let line = log
        .lines()
        .find(|l| l.contains("finished"))
        .unwrap_or_else(|| panic!("no finished line in the plant's log:\n{log}"));
    line.split_whitespace()
        .find_map(|w| w.strip_prefix(&format!("{key}=")))
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no {key} in {line}"))
}

#[test]
fn lockstep_through_the_bridge_equals_inprocess_bit_for_bit() {
    let _serial = lock();
    bridge_bin();
    let hosts = Hosts::new("brlockstep", |c| {
        c.run.mode = Mode::Lockstep;
        c.run.duration_s = 2.0;
    });
    let (status, text) = bridged_run(&hosts);
    assert!(status.success(), "the bridged lockstep run failed\n{text}");

    let reference = scratch("brlockstep-inprocess");
    let inst = instance("brlockstepref");
    let out = reference.display().to_string();
    let (status, text) = run_afsmc(
        &[
            "run",
            "--mode",
            "inprocess",
            "--duration",
            "2",
            "--instance",
            &inst,
            "--out",
            &out,
        ],
        &inst,
        BOUND,
    );
    assert!(status.success(), "{text}");
    let bridged = telemetry_lines(&hosts.out);
    let inprocess = telemetry_lines(&reference);
    assert_eq!(bridged.len(), 2002, "N + 1 rows and the header");
    assert_eq!(bridged.len(), inprocess.len());
    for (k, (a, b)) in bridged.iter().zip(&inprocess).enumerate() {
        assert_eq!(a, b, "row {k} differs");
    }
    let r = report(&hosts.out);
    assert_eq!(r["timing"]["lost_telemetry_rows"], 0);
    assert_eq!(r["timing"]["deadline_misses"], 0);
}

#[test]
fn a_realtime_run_through_the_bridge_completes_and_reports_its_round_trip() {
    let _serial = lock();
    bridge_bin();
    let hosts = Hosts::new("brrealtime", |c| {
        c.run.mode = Mode::Realtime;
        c.run.duration_s = 2.0;
    });
    let (status, text) = bridged_run(&hosts);
    assert!(status.success(), "the bridged realtime run failed\n{text}");
    let r = report(&hosts.out);
    let round_trip = &r["timing"]["round_trip_us"];
    let answered = round_trip["count"].as_u64().unwrap();
    println!(
        "bridged round trip (µs): p50 {} p99 {}, {answered} answered in time, {} misses",
        round_trip["p50"], round_trip["p99"], r["timing"]["deadline_misses"]
    );
    assert!(answered > 0, "{round_trip}");
    assert!(round_trip["p50"].as_f64().unwrap() > 0.0);
    // Every tick the launcher got was answered in time or missed: nothing else.
    let rows = rows(&hosts.out);
    assert_eq!(
        answered + r["timing"]["deadline_misses"].as_u64().unwrap(),
        rows.len() as u64
    );
    assert!(rows.iter().all(|row| row[0] == "0"), "one plant epoch");
}

/// A realtime run of `seconds` in which `fault` is done to the plant host's bridge once
/// the loop has run a second; returns the hosts and the launcher's exit status.
fn faulted_run(
    test: &str,
    seconds: f64,
    fault: impl FnOnce(&Hosts, &mut Guard) -> Option<Guard>,
) -> Hosts {
    // The pendulum at rest on its equilibrium, held there by a law whose output there is
    // exactly 0 (the boundary-layer SMC: its model's f is 0 at the origin): x stays 0 to
    // the bit however long the fault leaves the plant without control. With liu's moving
    // reference, a fault stretched by a loaded machine let the pendulum fall (it goes
    // from 0.1 to 1.05 rad in about half a second uncontrolled), and the run failed for
    // the physics, not the transport these tests are about.
    let hosts = Hosts::new(test, |c| {
        c.run.mode = Mode::Realtime;
        c.run.duration_s = seconds;
        c.controller.kind = ControllerKind::SmcBoundary;
        c.reference.amplitude_rad = 0.0;
        c.plant.initial_angle_rad = 0.0;
        c.plant.initial_rate_rad_s = 0.0;
    });
    let (mut launcher, log) = hosts.start_launcher();
    let controller = wait_for_child(launcher.pid(), "afsmc-controller", BOUND);
    let mut bridge = hosts.start_plant_bridge(0);
    let mut plant = hosts.start_plant();
    hosts.wait_until_running();
    std::thread::sleep(Duration::from_millis(1000));
    let bridge = fault(&hosts, &mut bridge).unwrap_or(bridge);
    let status = launcher.wait(BOUND);
    drop(launcher);
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    assert!(status.success(), "the run failed: {status}\n{text}");
    // Neither the plant nor the controller ended early or was restarted: the one
    // controller process seen at the start is the one that ended with the run.
    let r = report(&hosts.out);
    let events = r["faults"]["events"].as_array().unwrap();
    assert!(
        events.iter().all(|e| e["kind"] != "child-exit"),
        "{events:?}"
    );
    let exits = r["faults"]["child_exits"].as_array().unwrap();
    assert!(
        exits
            .iter()
            .filter(|e| e["process"] == "controller")
            .all(|e| e["pid"] == controller && e["code"] == 0),
        "{exits:?}"
    );
    hosts.finish(&mut plant, bridge);
    hosts
}

/// What a bridge fault must have done: the controller went to its safe state and came
/// back, the plant applied its fallback, and the loop ran on to the end, one epoch.
fn assert_quiet_peer_then_resumed(hosts: &Hosts) {
    let r = report(&hosts.out);
    assert!(
        r["faults"]["safe_state_entries"].as_u64().unwrap() >= 1,
        "{}",
        r["faults"]
    );
    let controller_log = std::fs::read_to_string(hosts.out.join("controller.log")).unwrap();
    assert!(
        controller_log.contains("safe state") && controller_log.contains("leaving the safe state"),
        "{controller_log}"
    );
    // A fault of a few hundred ms at 1 kHz: at least that many ticks fell back.
    let misses = plant_counter(hosts, "deadline_misses");
    assert!(misses >= 100, "the plant missed only {misses} controls");
    let rows = rows(&hosts.out);
    assert!(rows.iter().all(|row| row[0] == "0"), "one plant epoch");
    // The loop runs again after the fault: ticks near the end are answered in time (not
    // necessarily the very last one: on a loaded machine any single tick can miss).
    let tail = &rows[rows.len().saturating_sub(500)..];
    let on_time = tail
        .iter()
        .filter(|row| {
            !row[8].is_empty() && (flags::DEADLINE_MISS & row[15].parse::<u32>().unwrap()) == 0
        })
        .count();
    assert!(
        on_time > 0,
        "the loop runs again at the end: none of the last {} ticks answered in time",
        tail.len()
    );
}

#[test]
fn a_killed_bridge_is_a_quiet_peer_and_a_restarted_one_resumes_the_loop() {
    let _serial = lock();
    bridge_bin();
    let hosts = faulted_run("brkill", 4.0, |hosts, bridge| {
        bridge.signal(libc::SIGKILL);
        let _ = bridge.wait(BOUND);
        std::thread::sleep(Duration::from_millis(500));
        Some(hosts.start_plant_bridge(1))
    });
    assert_quiet_peer_then_resumed(&hosts);
    let r = report(&hosts.out);
    // Telemetry crosses the same link: what the plant published while no bridge ran is
    // lost, and counted.
    assert!(
        r["timing"]["lost_telemetry_rows"].as_u64().unwrap() > 0,
        "{}",
        r["timing"]
    );
}

#[test]
fn a_stalled_bridge_is_a_quiet_peer_and_the_loop_resumes_when_it_goes_on() {
    let _serial = lock();
    bridge_bin();
    let hosts = faulted_run("brstall", 3.0, |_, bridge| {
        bridge.signal(libc::SIGSTOP);
        std::thread::sleep(Duration::from_millis(400));
        bridge.signal(libc::SIGCONT);
        None
    });
    assert_quiet_peer_then_resumed(&hosts);
    // The stalled bridge's local buffer held the plant's rows: none is lost.
    let r = report(&hosts.out);
    assert_eq!(r["timing"]["lost_telemetry_rows"], 0, "{}", r["timing"]);
    assert_eq!(rows(&hosts.out).len(), 3001);
}
