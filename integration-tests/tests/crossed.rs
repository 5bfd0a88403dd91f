//! Nothing crossed: one plant, one controller, one owner per instance, and no sample that
//! can blind the loop. Each test plays a hostile or mistaken peer of the same Unix user
//! against the real binaries (docs/faults.md, "Security").

// The helpers are test code too (clippy's allow-unwrap-in-tests covers only #[test] fns).
#![allow(clippy::unwrap_used)]

use std::process::Command;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use afsmc_common::iox::{self, IpcError, ServiceKind};
use afsmc_common::plant_port::{PlantPort, Take};
use afsmc_common::wire::{ControlInput, PlantTelemetry, ServiceNames};
use afsmc_config::Mode;
use integration_tests::{
    assert_nothing_left, bin, children_of, instance, report, scratch, start_afsmc,
    start_controller, wait_for_child,
};

const BOUND: Duration = Duration::from_secs(120);

fn wait_for_controller(port: &PlantPort) {
    let start = Instant::now();
    while !(port.peers().state_subscriber && port.peers().control_publisher) {
        assert!(start.elapsed() < BOUND, "the controller did not connect");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// A second control publisher (u = 1e9 for seq + 1, before: applied, x1 reached 4,277 rad)
/// cannot attach: the control service admits one publisher, and the refusal names the
/// controller's pid. A second plant is refused the same way.
#[test]
fn a_second_control_publisher_or_a_second_plant_is_refused_naming_the_holder() {
    let dir = scratch("secondpub");
    let inst = instance("secondpub");
    let port = PlantPort::open(&inst, 1_000_000, 3).unwrap();
    let mut controller = start_controller(&dir, &inst, Mode::Lockstep);
    wait_for_controller(&port);
    let names = ServiceNames::new(&inst);
    let node = iox::create_node(&format!("hostile-{inst}")).unwrap();
    let service =
        iox::open_pubsub::<ControlInput>(&node, &names.control, ServiceKind::Sample).unwrap();
    match iox::publisher(&service, &names.control) {
        Err(e @ IpcError::Taken { .. }) => {
            let said = e.to_string();
            assert!(said.contains(&controller.pid().to_string()), "{said}");
        }
        Err(other) => panic!("refused, but without naming the holder: {other}"),
        Ok(_) => panic!("a second control publisher attached"),
    }
    match PlantPort::open(&inst, 1_000_000, 4) {
        Err(e @ IpcError::Taken { .. }) => {
            let said = e.to_string();
            assert!(said.contains("plant"), "{said}");
            assert!(said.contains(&std::process::id().to_string()), "{said}");
        }
        Err(other) => panic!("refused, but not as taken: {other}"),
        Ok(_) => panic!("a second plant attached"),
    }
    // Forged telemetry cannot get in either: the plant's telemetry has its one publisher.
    let telemetry =
        iox::open_pubsub::<PlantTelemetry>(&node, &names.plant_telemetry, ServiceKind::Telemetry)
            .unwrap();
    assert!(matches!(
        iox::publisher(&telemetry, &names.plant_telemetry),
        Err(IpcError::Taken { .. })
    ));
    controller.signal(libc::SIGTERM);
    assert!(controller.wait(BOUND).success());
    drop((telemetry, service, node, port));
    drop(controller);
    assert_nothing_left(&inst);
}

/// A NaN state with its seq far ahead (before: the controller took the seq first and was
/// blind for the rest of the run) is rejected and changes nothing: the next states are
/// answered, and nothing is counted lost.
#[test]
fn a_nan_state_far_ahead_is_counted_and_the_loop_goes_on() {
    let dir = scratch("nanahead");
    let inst = instance("nanahead");
    let stop = AtomicBool::new(false);
    let mut port = PlantPort::open(&inst, 1_000_000, 5).unwrap();
    let mut controller = start_controller(&dir, &inst, Mode::Lockstep);
    wait_for_controller(&port);
    let mut exchange = |seq: u64, x1: f64| {
        let published = port
            .publish_state(seq, seq as f64 / 1000.0, x1, 0.0, 0)
            .unwrap();
        matches!(
            port.take_control(seq, published + 300_000_000, &stop)
                .unwrap(),
            Take::Control { .. }
        )
    };
    assert!(exchange(0, 0.05));
    assert!(!exchange(10_000_000_000, f64::NAN), "rejected");
    for seq in 1..50 {
        assert!(exchange(seq, 0.05), "seq {seq} after the NaN is answered");
    }
    controller.signal(libc::SIGTERM);
    assert!(controller.wait(BOUND).success());
    // The counters of its last status, as its last log line gives them.
    let said = std::fs::read_to_string(dir.join("controller.err")).unwrap();
    assert!(
        said.contains("answered=50 rejected=1 ") && said.contains(" lost=0 "),
        "answered 50, rejected 1, lost none: {said}"
    );
    drop(controller);
    drop(port);
    assert_nothing_left(&inst);
}

/// The same --instance twice at once: the second run is refused and names the first's
/// pid (before: both ran and both pendulums fell); the first runs on to its end.
#[test]
fn the_same_instance_twice_is_refused_naming_the_holder() {
    let dir = scratch("twice");
    let inst = instance("twice");
    let out_a = dir.join("a").display().to_string();
    let out_b = dir.join("b").display().to_string();
    let (mut a, _log) = start_afsmc(
        &[
            "run",
            "--duration",
            "4",
            "--instance",
            &inst,
            "--out",
            &out_a,
        ],
        &inst,
    );
    wait_for_child(a.pid(), "plant-sim", BOUND);
    let b = Command::new(bin("afsmc"))
        .args([
            "run",
            "--duration",
            "4",
            "--instance",
            &inst,
            "--out",
            &out_b,
        ])
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&b.stderr).to_string();
    assert!(
        !b.status.success(),
        "the second run was not refused: {said}"
    );
    assert!(
        said.contains(&a.pid().to_string()) && said.contains("already"),
        "names the holder: {said}"
    );
    assert_eq!(
        a.wait(BOUND).code(),
        Some(0),
        "the first run was not disturbed"
    );
    let r = report(std::path::Path::new(&out_a));
    assert_eq!(r["faults"]["foreign_samples"], 0);
    drop(a);
    assert_nothing_left(&inst);
}

/// SIGKILL of the launcher: its children die with it (before: the controller ran on and
/// co-controlled the next run), and the next run of the same instance is clean.
#[test]
fn children_die_with_a_killed_launcher_and_the_next_run_is_clean() {
    let dir = scratch("killedlauncher");
    let inst = instance("killedlauncher");
    let out = dir.join("a").display().to_string();
    let (mut a, _log) = start_afsmc(
        &[
            "run",
            "--duration",
            "30",
            "--instance",
            &inst,
            "--out",
            &out,
        ],
        &inst,
    );
    let plant = wait_for_child(a.pid(), "plant-sim", BOUND);
    let controller = wait_for_child(a.pid(), "afsmc-controller", BOUND);
    std::thread::sleep(Duration::from_millis(500));
    assert!(!children_of(a.pid()).is_empty());
    a.signal(libc::SIGKILL);
    a.wait(BOUND);
    let start = Instant::now();
    let alive = |p: u32| {
        std::fs::read_to_string(format!("/proc/{p}/stat")).is_ok_and(|s| !s.contains(") Z "))
    };
    while alive(plant) || alive(controller) {
        assert!(start.elapsed() < BOUND, "a child outlived the launcher");
        std::thread::sleep(Duration::from_millis(10));
    }
    println!("children gone {:?} after the SIGKILL", start.elapsed());
    // The next run of the same instance starts clean and ends clean.
    let out_b = dir.join("b").display().to_string();
    let b = Command::new(bin("afsmc"))
        .args([
            "run",
            "--mode",
            "lockstep",
            "--duration",
            "1",
            "--instance",
            &inst,
            "--out",
            &out_b,
        ])
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    assert!(b.status.success(), "{}", String::from_utf8_lossy(&b.stderr));
    let r = report(std::path::Path::new(&out_b));
    assert_eq!(r["faults"]["foreign_samples"], 0);
    assert_eq!(r["timing"]["duplicate_samples"], 0);
    drop(a);
    assert_nothing_left(&inst);
}
