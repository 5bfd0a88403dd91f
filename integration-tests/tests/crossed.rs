//! Nothing crossed: one plant, one controller, one owner per instance, and no sample that
//! can blind the loop. Each test plays a hostile or mistaken peer of the same Unix user
//! against the real binaries (docs/faults.md, "Security").

// The helpers are test code too (clippy's allow-unwrap-in-tests covers only #[test] fns).
#![allow(clippy::unwrap_used)]

use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use afsmc_common::flags;
use afsmc_common::iox::{self, IpcError, ServiceKind};
use afsmc_common::plant_port::{PlantPort, Take};
use afsmc_common::wire::{ControlInput, PlantTelemetry, ServiceNames, WIRE_VERSION};
use afsmc_config::Mode;
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use integration_tests::{
    assert_nothing_left, bin, children_of, columns, config_file, instance, report, run_afsmc,
    scratch, start_afsmc, start_controller, telemetry_lines, wait_for_child,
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
    // A refused run is not a completed one: exit 1, said so, and its folder says so too
    // (before: report.json said "completed", "every tick ran", beside an empty
    // telemetry.csv and recording.mcap).
    assert_eq!(b.status.code(), Some(1), "{said}");
    let last = said.lines().last().unwrap_or("");
    assert!(
        last.starts_with("afsmc: the run was refused before tick 0"),
        "{said}"
    );
    let refused = report(std::path::Path::new(&out_b));
    assert_eq!(refused["ended_by"], "refused", "{refused}");
    assert_eq!(refused["schema"], "afsmc-report/4");
    assert_eq!(refused["ticks"], 0);
    assert_eq!(refused["interrupted"], true);
    let detail = refused["ended_detail"].as_str().unwrap_or("");
    assert!(detail.contains(&a.pid().to_string()), "{detail}");
    for empty in ["telemetry.csv", "recording.mcap", "report.md"] {
        assert!(
            !std::path::Path::new(&out_b).join(empty).exists(),
            "{empty} of a refused run"
        );
    }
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

/// A plant telemetry row as a forger writes it: the pendulum fallen at `seq`.
fn forged_row(seq: u64) -> PlantTelemetry {
    PlantTelemetry {
        epoch: 0,
        seq,
        t_s: seq as f64 / 1000.0,
        x1_rad: 3.0,
        x2_rad_s: 0.0,
        x3_m: f64::NAN,
        x4_m_s: f64::NAN,
        f: 0.0,
        g: 1.0,
        d: 0.0,
        u_applied: 0.0,
        u_received: 0.0,
        round_trip_ns: 0,
        lateness_ns: 0,
        flags: flags::FALLEN,
        wire_version: WIRE_VERSION,
    }
}

/// The rows' k column: one row per tick is exactly 0, 1, …, ticks − 1, in order.
fn ticks_of(lines: &[String]) -> Vec<u64> {
    let header = &lines[0];
    lines[1..]
        .iter()
        .map(|l| columns(header, l)["k"].parse().unwrap())
        .collect()
}

/// Forged plant telemetry during a good run (before: rows with the FALLEN flag made the
/// run report "the pendulum fell at tick 100", with 2,494 forged CSV rows): the instance's
/// plant telemetry service admits one publisher, the plant's, so the forger is refused at
/// creation, naming the plant's pid, however it asks; the run completes, not fallen, with
/// one row per tick and nothing foreign.
#[test]
fn forged_plant_telemetry_is_refused_and_the_run_is_recorded_as_it_ran() {
    let dir = scratch("forgedtelemetry");
    let inst = instance("forgedtelemetry");
    let out = dir.join("run");
    let out_s = out.display().to_string();
    let (mut run, _log) = start_afsmc(
        &[
            "run",
            "--duration",
            "3",
            "--instance",
            &inst,
            "--out",
            &out_s,
        ],
        &inst,
    );
    let plant = wait_for_child(run.pid(), "plant-sim", BOUND);
    let names = ServiceNames::new(&inst);
    let node = iox::create_node(&format!("hostile-{inst}")).unwrap();
    let service =
        iox::open_pubsub::<PlantTelemetry>(&node, &names.plant_telemetry, ServiceKind::Telemetry)
            .unwrap();
    let start = Instant::now();
    while service.dynamic_config().number_of_publishers() == 0 {
        assert!(
            start.elapsed() < BOUND,
            "the plant never published telemetry"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    // Through the project's helper: refused, naming the plant.
    match iox::publisher(&service, &names.plant_telemetry) {
        Err(e @ IpcError::Taken { .. }) => {
            let said = e.to_string();
            assert!(said.contains(&plant.to_string()), "{said}");
        }
        Err(other) => panic!("refused, but without naming the holder: {other}"),
        Ok(p) => {
            let _ = p.send_copy(forged_row(100));
            panic!("a forger's publisher attached to the plant's telemetry");
        }
    }
    // Through iceoryx2 itself, as a peer written from docs/wire.md would: refused too.
    assert!(matches!(
        service.publisher_builder().create(),
        Err(PublisherCreateError::ExceedsMaxSupportedPublishers)
    ));
    // Asking the service for room for a second publisher: refused.
    let wider = node
        .service_builder(&ServiceName::new(&names.plant_telemetry).unwrap())
        .publish_subscribe::<PlantTelemetry>()
        .max_publishers(2)
        .open();
    assert!(
        matches!(
            wider,
            Err(PublishSubscribeOpenError::DoesNotSupportRequestedAmountOfPublishers)
        ),
        "{wider:?}"
    );
    drop((service, node));
    assert_eq!(run.wait(BOUND).code(), Some(0), "the run did not complete");
    let r = report(&out);
    assert_eq!(r["ended_by"], "completed", "{}", r["ended_detail"]);
    assert!(r["fallen_at"].is_null(), "{}", r["fallen_at"]);
    assert_eq!(r["faults"]["foreign_samples"], 0);
    assert_eq!(r["ticks"], 3001);
    let lines = telemetry_lines(&out);
    assert_eq!(ticks_of(&lines), (0..3001).collect::<Vec<_>>());
    assert!(lines[1..]
        .iter()
        .all(|l| columns(&lines[0], l)["flags"].parse::<u32>().unwrap() & flags::FALLEN == 0));
    drop(run);
    assert_nothing_left(&inst);
}

/// A same-user peer that makes the instance's plant telemetry service before the run,
/// with room for two publishers (iceoryx2 opens a service that admits more publishers than
/// the opener asks for), and publishes rows of a fallen pendulum on it from before the
/// plant starts: the run is refused at start, naming the service and the maker's pid, and
/// nothing is recorded.
#[test]
fn a_telemetry_service_made_beforehand_with_room_for_a_forger_is_refused() {
    let dir = scratch("madebeforehand");
    let inst = instance("madebeforehand");
    let out = dir.join("run");
    let out_s = out.display().to_string();
    let names = ServiceNames::new(&inst);
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let (ready_tx, ready) = std::sync::mpsc::channel();
    // The forger, on its own thread (iceoryx2's ports stay on the thread that made them).
    let forger = {
        let (stop, name, inst) = (stop.clone(), names.plant_telemetry.clone(), inst.clone());
        std::thread::spawn(move || {
            let node = iox::create_node(&format!("hostile-{inst}")).unwrap();
            let service = node
                .service_builder(&ServiceName::new(&name).unwrap())
                .publish_subscribe::<PlantTelemetry>()
                .history_size(0)
                .subscriber_max_buffer_size(iox::TELEMETRY_BUFFER)
                .max_subscribers(2)
                .max_publishers(2)
                .enable_safe_overflow(false)
                .create()
                .unwrap();
            let publisher = service.publisher_builder().create().unwrap();
            ready_tx.send(()).unwrap();
            let mut seq = 0;
            while !stop.load(Ordering::Relaxed) {
                if service.dynamic_config().number_of_subscribers() > 0
                    && publisher.send_copy(forged_row(seq)).unwrap_or(0) > 0
                {
                    seq += 1;
                }
                std::thread::sleep(Duration::from_micros(200));
            }
            seq
        })
    };
    ready.recv_timeout(BOUND).unwrap();
    let (status, said) = run_afsmc(
        &[
            "run",
            "--duration",
            "3",
            "--instance",
            &inst,
            "--out",
            &out_s,
        ],
        &inst,
        BOUND,
    );
    stop.store(true, Ordering::Relaxed);
    let forged = forger.join().unwrap();
    println!("{forged} forged rows taken by a subscriber; the launcher said: {said}");
    assert!(!status.success(), "the run was not refused: {said}");
    assert!(
        said.contains("refusing")
            && said.contains(&names.plant_telemetry)
            && said.contains(&std::process::id().to_string()),
        "names the service and its maker: {said}"
    );
    let rows = std::fs::read_to_string(out.join("telemetry.csv")).unwrap_or_default();
    assert!(rows.lines().count() <= 1, "rows were recorded: {rows}");
    assert_nothing_left(&inst);
}

/// The peak resident set (VmHWM, kB) of a running process: sampled every few ms until it
/// exits (a process that has exited has none).
fn peak_rss_kb(pid: u32) -> (u64, u64) {
    let (mut hwm, mut anon) = (0, 0);
    while let Ok(status) = std::fs::read_to_string(format!("/proc/{pid}/status")) {
        let field = |name: &str| {
            status
                .lines()
                .find(|l| l.starts_with(name))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse::<u64>().ok())
        };
        match (field("VmHWM:"), field("RssAnon:")) {
            (Some(h), Some(a)) => {
                hwm = hwm.max(h);
                anon = anon.max(a);
            }
            _ => break, // a zombie: it has ended
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    (hwm, anon)
}

/// One lockstep run of 2 s (2001 ticks) with `faults`; its folder, report and the
/// launcher's peak RSS and peak anonymous RSS (kB).
fn lockstep_run(name: &str, faults: &str) -> (std::path::PathBuf, serde_json::Value, u64, u64) {
    let dir = scratch(name);
    let inst = instance(name);
    let cfg = config_file(
        &dir,
        &format!("[run]\nmode = \"lockstep\"\n\n[faults]\n{faults}"),
    );
    let out = dir.join("run");
    let out_s = out.display().to_string();
    let (mut run, log) = start_afsmc(
        &[
            "run",
            "--duration",
            "2",
            "--config",
            &cfg,
            "--instance",
            &inst,
            "--out",
            &out_s,
        ],
        &inst,
    );
    let (hwm, anon) = peak_rss_kb(run.pid());
    let status = run.wait(BOUND);
    let said = std::fs::read_to_string(&log).unwrap_or_default();
    let _ = std::fs::remove_file(&log);
    assert!(status.success(), "{said}");
    drop(run);
    assert_nothing_left(&inst);
    let r = report(&out);
    (out, r, hwm, anon)
}

/// A flood of controller telemetry from the pinned controller (`faults.flood-telemetry-rows
/// = 1000` in lockstep: after each tick's row a repeat of it and 999 rows of a plant epoch
/// that does not exist, 2 million rows in a 2 s run; before, the launcher kept each one,
/// and such a flood grew it by 216 MB in 6 s) costs rows, counted, never memory: the
/// launcher's peak RSS stays within a bound of a run without the flood, telemetry.csv is
/// that run's, line for line (one row per tick, each with its controller's columns), and
/// every extra row is counted in timing.surplus_telemetry_rows.
#[test]
fn a_flood_of_controller_telemetry_costs_rows_counted_never_memory() {
    const FLOOD: u64 = 1000;
    let (plain, r0, hwm0, anon0) = lockstep_run("noflood", "");
    let (flooded, r1, hwm1, anon1) =
        lockstep_run("flood", &format!("flood-telemetry-rows = {FLOOD}\n"));
    println!(
        "launcher peak RSS: {hwm0} kB (anonymous {anon0} kB) without the flood, {hwm1} kB \
         (anonymous {anon1} kB) with {} surplus rows",
        r1["timing"]["surplus_telemetry_rows"]
    );
    assert_eq!(r0["timing"]["surplus_telemetry_rows"], 0);
    let ticks = r1["ticks"].as_u64().unwrap();
    assert_eq!(ticks, 2001);
    assert_eq!(r1["ended_by"], "completed");
    // Every extra row of every tick before the last (each was published before the next
    // tick's control), and of the last at most all: the launcher stops the controller
    // once the plant has ended, which may cut the last tick's flood short.
    let surplus = r1["timing"]["surplus_telemetry_rows"].as_u64().unwrap();
    assert!(
        (FLOOD * (ticks - 1)..=FLOOD * ticks).contains(&surplus),
        "{surplus} surplus rows for {ticks} ticks of {FLOOD}"
    );
    assert_eq!(r1["faults"]["foreign_samples"], 0);
    // The same rows as without the flood, line for line: nothing forged, nothing lost.
    let (a, b) = (telemetry_lines(&plain), telemetry_lines(&flooded));
    assert_eq!(ticks_of(&b), (0..ticks).collect::<Vec<_>>());
    assert!(
        a == b,
        "the flooded run's telemetry.csv differs from the plain run's"
    );
    // Bounded: the join holds at most 8,000 controller rows (about 1 MB); the rest of the
    // difference is the controller telemetry's shared memory, which the flood reads whole
    // (131,072 rows for each of two subscribers, 31 MB). Before the bound the launcher
    // kept the 2 million rows: this run peaked at 878 MB, 840 MB of it anonymous.
    assert!(
        hwm1 <= hwm0 + 96 * 1024,
        "peak RSS {hwm1} kB with the flood, {hwm0} kB without"
    );
    assert!(
        anon1 <= anon0 + 32 * 1024,
        "peak anonymous RSS {anon1} kB with the flood, {anon0} kB without"
    );
}
