//! Faults, bad input and isolation, with real processes: the loop stays safe when a peer
//! dies, lies or stalls, and the report says what happened at which tick.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use afsmc_common::flags;
use afsmc_common::iox::{self, ServiceKind};
use afsmc_common::plant_port::{PlantPort, Take};
use afsmc_common::wire::{ControllerStatus, ServiceNames};
use afsmc_config::Mode;
use integration_tests::{
    assert_nothing_left, bin, config_file, instance, report, run_afsmc, scratch, start_afsmc,
    start_controller, telemetry_lines, wait_for_child, wait_for_controller_of, wait_for_new_child,
};

const BOUND: Duration = Duration::from_secs(120);

fn rows(dir: &std::path::Path) -> Vec<Vec<String>> {
    telemetry_lines(dir)[1..]
        .iter()
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect()
}

fn flags_of(row: &[String]) -> u32 {
    row[15].parse().unwrap()
}

fn event_ticks(r: &serde_json::Value, kind: &str) -> Vec<u64> {
    r["faults"]["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["kind"] == kind)
        .map(|e| e["tick"].as_u64().unwrap())
        .collect()
}

/// Kills the named child of a running `afsmc run` once the run is `after` in.
fn kill_child_mid_run(
    name: &str,
    test: &str,
) -> (std::path::PathBuf, serde_json::Value, i32, Duration) {
    let dir = scratch(test);
    let inst = instance(test);
    let cfg = config_file(
        &dir,
        "[supervision]\nrestart = true\nrestart-backoff-ms = 100\n",
    );
    let out = dir.join("run");
    let out_s = out.display().to_string();
    let (mut guard, _log) = start_afsmc(
        &[
            "run",
            "--duration",
            "3",
            "--config",
            &cfg,
            "--instance",
            &inst,
            "--out",
            &out_s,
        ],
        &inst,
    );
    let pid = wait_for_child(guard.pid(), name, BOUND);
    std::thread::sleep(Duration::from_millis(1200));
    let killed_at = Instant::now();
    // SAFETY: kill(2) on a process this test's launcher started.
    unsafe { libc::kill(pid as i32, libc::SIGKILL) };
    let restarted = wait_for_new_child(guard.pid(), name, pid, BOUND);
    let to_restart = killed_at.elapsed();
    assert_ne!(restarted, pid, "the {name} is a new process");
    let status = guard.wait(BOUND);
    drop(guard);
    assert_nothing_left(&inst);
    (
        out.clone(),
        report(&out),
        status.code().unwrap_or(-1),
        to_restart,
    )
}

#[test]
fn a_killed_controller_is_restarted_and_resumes_from_its_checkpoint() {
    let (out, r, code, to_restart) = kill_child_mid_run("afsmc-controller", "killctl");
    println!(
        "controller killed → new controller process: {to_restart:?} (100 ms back-off included)"
    );
    assert_eq!(
        code, 1,
        "a child killed by a signal the launcher did not send fails the run"
    );
    let exits = r["faults"]["child_exits"].as_array().unwrap();
    assert!(
        exits
            .iter()
            .any(|e| e["process"] == "controller" && e["signal"] == 9),
        "{exits:?}"
    );
    // The plant kept running: every tick has a row, one epoch, and the ticks without a
    // controller were deadline misses with the fallback.
    let rows = rows(&out);
    assert_eq!(rows.len(), 3001);
    assert!(
        rows.iter().all(|r| r[0] == "0"),
        "the plant was not restarted"
    );
    let killed_tick = exits.iter().find(|e| e["signal"] == 9).unwrap()["at_tick"]
        .as_u64()
        .unwrap() as usize;
    assert!(
        flags_of(&rows[killed_tick + 5]) & flags::DEADLINE_MISS != 0,
        "misses while no controller runs"
    );
    assert!(
        !rows.last().unwrap()[8].is_empty(),
        "the restarted controller answers the last ticks"
    );
    let log = std::fs::read_to_string(out.join("controller.log")).unwrap();
    assert!(log.contains("θ restored from the checkpoint"), "{log}");
}

#[test]
fn a_killed_plant_is_restarted_and_the_controller_follows_the_new_epoch() {
    let (out, r, code, to_restart) = kill_child_mid_run("plant-sim", "killplant");
    println!("plant killed → new plant process: {to_restart:?} (100 ms back-off included)");
    assert_eq!(code, 1);
    assert!(r["faults"]["child_exits"]
        .as_array()
        .unwrap()
        .iter()
        .any(|e| e["process"] == "plant" && e["signal"] == 9));
    // The controller went to its safe state while no plant ran, and answers the new epoch.
    assert!(
        r["faults"]["safe_state_entries"].as_u64().unwrap() >= 1,
        "{}",
        r["faults"]
    );
    let rows = rows(&out);
    let second: Vec<&Vec<String>> = rows.iter().filter(|r| r[0] == "1").collect();
    assert_eq!(
        second.len(),
        3001,
        "the restarted plant ran its whole duration as epoch 1"
    );
    assert_eq!(second[0][1], "0", "seq restarts at 0 in the new epoch");
    // Followed at once: a controller that took seq 0 of the new epoch for an old state
    // would answer nothing before the old epoch's last seq (about 1,000, the plant is
    // killed 1.2 s after it starts). The count is loose: the ticks are realtime, and a
    // loaded machine misses some (CI's load left 2,900–3,001 answered; a heavier one
    // fewer).
    let answered = second.iter().filter(|r| !r[8].is_empty()).count();
    let first = second.iter().position(|r| !r[8].is_empty());
    assert!(
        first.is_some_and(|k| k < 500) && answered > 2000,
        "the controller answers the new epoch: {answered} of 3001 ticks, the first at {first:?}"
    );
}

#[test]
fn the_controller_rejects_bad_states_and_never_answers_old_ones() {
    let dir = scratch("validate");
    let inst = instance("validate");
    let stop = AtomicBool::new(false);
    let mut port = PlantPort::open(&inst, 1_000_000, 7).unwrap();
    let node = iox::create_node(&format!("test-{inst}")).unwrap();
    let names = ServiceNames::new(&inst);
    let status_service =
        iox::open_pubsub::<ControllerStatus>(&node, &names.controller_status, ServiceKind::Sample)
            .unwrap();
    let status_rx = iox::subscriber(
        &status_service,
        &names.controller_status,
        ServiceKind::Sample,
    )
    .unwrap();
    let mut controller = start_controller(&dir, &inst, Mode::Lockstep);
    wait_for_controller_of(&port, BOUND);
    let mut exchange = |seq: u64, x1: f64, x2: f64| {
        let t = seq as f64 / 1000.0;
        let published = port.publish_state(seq, t, x1, x2, 0).unwrap();
        // A bound against hangs; an unanswered state waits it out.
        port.take_control(seq, published + 300_000_000, &stop)
            .unwrap()
    };
    let answered = |t: &Take| matches!(t, Take::Control { .. });
    assert!(
        answered(&exchange(0, 0.05, 0.0)),
        "a valid state is answered"
    );
    // Rejected states next in the sequence are told so at once (REJECTED_STATE), so
    // the plant need not wait out its deadline.
    assert!(
        matches!(exchange(1, 2.0, 0.0), Take::Rejected),
        "an angle beyond limits.max-angle-rad is rejected"
    );
    assert!(
        matches!(exchange(2, f64::NAN, 0.0), Take::Rejected),
        "a state that is not finite is rejected"
    );
    assert!(
        matches!(exchange(3, 0.05, 25.0), Take::Rejected),
        "a rate beyond limits.max-rate-rad-s is rejected"
    );
    assert!(answered(&exchange(4, 0.05, 0.0)));
    assert!(
        matches!(exchange(2, 0.05, 0.0), Take::Missed),
        "a sequence number going backwards is not answered"
    );
    assert!(
        matches!(exchange(4, 0.05, 0.0), Take::Missed),
        "a repeated sample is not answered twice"
    );
    assert!(answered(&exchange(5, 0.05, 0.0)), "the loop goes on");
    let mut last = None;
    while let Ok(Some(s)) = status_rx.receive() {
        last = Some(*s);
    }
    assert!(last.is_some(), "a status at least once a second");
    controller.signal(libc::SIGTERM);
    let stopped_at = Instant::now();
    let exit = controller.wait(BOUND);
    println!("controller stop after SIGTERM: {:?}", stopped_at.elapsed());
    assert!(exit.success(), "a clean stop exits 0");
    while let Ok(Some(s)) = status_rx.receive() {
        last = Some(*s);
    }
    let s = last.expect("the controller published its status");
    assert_eq!(s.final_status, 1);
    assert_eq!(
        (s.answered, s.rejected, s.out_of_order, s.duplicates),
        (3, 3, 1, 1),
        "{s:?}"
    );
    drop(controller);
    drop((status_rx, status_service, node, port));
    assert_nothing_left(&inst);
}

/// The last tick is announced on its state (`LAST_TICK`): the silence after it is the end
/// of the run, not a lost plant, even before the plant's final status comes (before: at
/// load 12 the final status came more than the 5 ms watchdog after the last tick, and a
/// good realtime run reported a safe-state entry at its last tick). A later state of the
/// epoch re-arms the watchdog: a plant silent after it is lost.
#[test]
fn a_state_flagged_last_tick_ends_the_run_without_a_safe_state() {
    let dir = scratch("lasttick");
    let inst = instance("lasttick");
    let stop = AtomicBool::new(false);
    let mut port = PlantPort::open(&inst, 1_000_000, 11).unwrap();
    let mut controller = start_controller(&dir, &inst, Mode::Realtime);
    wait_for_controller_of(&port, BOUND);
    let mut exchange = |seq: u64, state_flags: u32| {
        let published = port
            .publish_state(seq, seq as f64 / 1000.0, 0.05, 0.0, state_flags)
            .unwrap();
        // A bound against hangs only: the answer ends the wait.
        let answer = port
            .take_control(seq, published + BOUND.as_nanos() as u64, &stop)
            .unwrap();
        assert!(matches!(answer, Take::Control { .. }), "seq {seq} answered");
    };
    for seq in 0..3 {
        exchange(seq, 0);
    }
    exchange(3, flags::LAST_TICK);
    // Forty watchdogs (5 ms each) of silence after the announced last tick.
    std::thread::sleep(Duration::from_millis(200));
    // A state after it re-arms the watchdog; then silence is a lost plant.
    exchange(4, 0);
    let silent = Instant::now();
    while port.counters.safe_state == 0 {
        assert!(
            silent.elapsed() < BOUND,
            "no safe state after the plant went silent"
        );
        let _ = port.take_control(5, iox::monotonic_ns() + 5_000_000, &stop);
    }
    controller.signal(libc::SIGTERM);
    assert!(controller.wait(BOUND).success(), "a clean stop exits 0");
    // The counters of its last status, as its last log line gives them.
    let said = std::fs::read_to_string(dir.join("controller.err")).unwrap();
    assert!(
        said.contains("answered=5 ") && said.contains(" safe_state_entries=1 "),
        "five states answered, and one safe state: after the silence that followed seq 4, \
         never after the announced last tick: {said}"
    );
    drop(controller);
    drop(port);
    assert_nothing_left(&inst);
}

/// A state of another period is counted and never answered; the controller goes on
/// (before: it exited 1, and with restart on was restarted until the pendulum fell).
#[test]
fn a_state_of_another_period_is_counted_and_the_controller_goes_on() {
    let dir = scratch("period");
    let inst = instance("period");
    let stop = AtomicBool::new(false);
    let mut port = PlantPort::open(&inst, 2_000_000, 9).unwrap();
    let mut controller = start_controller(&dir, &inst, Mode::Lockstep);
    let start = Instant::now();
    while !port.peers().state_listener {
        assert!(start.elapsed() < BOUND);
        std::thread::sleep(Duration::from_millis(5));
    }
    for seq in 0..3 {
        let published = port.publish_state(seq, 0.0, 0.05, 0.0, 0).unwrap();
        let answer = port
            .take_control(seq, published + 200_000_000, &stop)
            .unwrap();
        assert!(!matches!(answer, Take::Control { .. }), "never answered");
    }
    controller.signal(libc::SIGTERM);
    assert!(
        controller.wait(BOUND).success(),
        "it went on, then stopped cleanly"
    );

    let err = std::fs::read_to_string(dir.join("controller.err")).unwrap();
    assert!(
        err.contains("answered=0 rejected=3 wrong_period=3"),
        "its last counters: {err}"
    );
    assert!(
        err.contains("2000000") && err.contains("1000000"),
        "names both periods: {err}"
    );
}

mod mismatch {
    use iceoryx2::prelude::*;

    /// A plant state as an older build might lay it out.
    #[derive(Debug, Clone, Copy, ZeroCopySend)]
    #[repr(C)]
    #[type_name("afsmc/PlantState/v0")]
    pub struct OldPlantState {
        pub seq: u64,
        pub x1: f32,
        pub x2: f32,
    }
}

#[test]
fn a_process_with_another_message_layout_fails_at_start_naming_both_versions() {
    let dir = scratch("layout");
    let inst = instance("layout");
    let node = iox::create_node(&format!("old-{inst}")).unwrap();
    let names = ServiceNames::new(&inst);
    let old = iox::open_pubsub::<mismatch::OldPlantState>(&node, &names.state, ServiceKind::Sample)
        .unwrap();
    let mut controller = start_controller(&dir, &inst, Mode::Lockstep);
    let exit = controller.wait(BOUND);
    assert_eq!(exit.code(), Some(1), "not a hang");
    let err = std::fs::read_to_string(dir.join("controller.err")).unwrap();
    assert!(err.contains("layout mismatch"), "{err}");
    assert!(
        err.contains("afsmc/PlantState/v") && err.contains("afsmc/PlantState/v0"),
        "names both: {err}"
    );
    drop(controller);
    drop((old, node));
    assert_nothing_left(&inst);
}

#[test]
fn injected_faults_show_up_in_the_report_at_their_ticks() {
    let dir = scratch("inject");
    let inst = instance("inject");
    let cfg = config_file(
        &dir,
        "[faults]\ndrop-state-every = 500\nnan-state-every = 700\n",
    );
    let out = dir.join("run").display().to_string();
    let (status, text) = run_afsmc(
        &[
            "run",
            "--mode",
            "lockstep",
            "--duration",
            "2",
            "--config",
            &cfg,
            "--instance",
            &inst,
            "--out",
            &out,
        ],
        &inst,
        BOUND,
    );
    assert!(status.success(), "{text}");
    let r = report(std::path::Path::new(&out));
    assert_eq!(
        event_ticks(&r, "injected-fault"),
        vec![500, 700, 1000, 1400, 1500, 2000]
    );
    assert_eq!(
        event_ticks(&r, "deadline-miss"),
        vec![500, 700, 1000, 1400, 1500, 2000],
        "dropped and rejected states get the fallback"
    );
    assert_eq!(event_ticks(&r, "rejected-sample"), vec![700, 1400]);
    assert_eq!(r["faults"]["rejected_samples"], 2);
    assert_eq!(r["timing"]["deadline_misses"], 6);
    // The controller saw the gaps the dropped states left.
    assert_eq!(r["timing"]["lost_samples"], 3, "{}", r["timing"]);
    assert_nothing_left(&inst);
}

#[test]
fn a_delayed_answer_in_realtime_is_a_miss_at_that_tick() {
    let dir = scratch("delay");
    let inst = instance("delay");
    let cfg = config_file(
        &dir,
        "[faults]\ndelay-control-every = 400\ndelay-control-us = 3000\n",
    );
    let out = dir.join("run").display().to_string();
    let (status, text) = run_afsmc(
        &[
            "run",
            "--duration",
            "2",
            "--config",
            &cfg,
            "--instance",
            &inst,
            "--out",
            &out,
        ],
        &inst,
        BOUND,
    );
    assert!(status.success(), "{text}");
    let rows = rows(std::path::Path::new(&out));
    for k in [400, 800, 1200, 1600] {
        assert!(
            flags_of(&rows[k]) & flags::DEADLINE_MISS != 0,
            "the answer to tick {k} was held back 3 ms: a miss"
        );
    }
    let r = report(std::path::Path::new(&out));
    assert!(r["timing"]["deadline_misses"].as_u64().unwrap() >= 4);
}

#[test]
fn sigterm_to_the_launcher_stops_everything_and_still_writes_the_report() {
    let dir = scratch("sigterm");
    let inst = instance("sigterm");
    let out = dir.join("run");
    let out_s = out.display().to_string();
    let (mut guard, _log) = start_afsmc(
        &[
            "run",
            "--duration",
            "30",
            "--instance",
            &inst,
            "--out",
            &out_s,
        ],
        &inst,
    );
    wait_for_child(guard.pid(), "plant-sim", BOUND);
    std::thread::sleep(Duration::from_millis(800));
    guard.signal(libc::SIGTERM);
    let sent = Instant::now();
    let status = guard.wait(BOUND);
    println!(
        "launcher stop after SIGTERM (children stopped, report written): {:?}",
        sent.elapsed()
    );
    assert_eq!(status.code(), Some(143));
    let r = report(&out);
    assert_eq!(r["interrupted"], true);
    assert!(r["tracking"]["itse_20s"].is_null());
    drop(guard);
    assert_nothing_left(&inst);
}

#[test]
fn sigterm_to_the_plant_fails_the_run_naming_it() {
    let dir = scratch("sigplant");
    let inst = instance("sigplant");
    let out = dir.join("run");
    let out_s = out.display().to_string();
    let (mut guard, _log) = start_afsmc(
        &[
            "run",
            "--duration",
            "30",
            "--instance",
            &inst,
            "--out",
            &out_s,
        ],
        &inst,
    );
    let plant = wait_for_child(guard.pid(), "plant-sim", BOUND);
    std::thread::sleep(Duration::from_millis(500));
    // SAFETY: kill(2) on a process this test's launcher started.
    unsafe { libc::kill(plant as i32, libc::SIGTERM) };
    let status = guard.wait(BOUND);
    assert_eq!(status.code(), Some(1));
    let r = report(&out);
    let exits = r["faults"]["child_exits"].as_array().unwrap();
    assert!(
        exits
            .iter()
            .any(|e| e["process"] == "plant" && e["code"] == 143),
        "{exits:?}"
    );
    // The counts are the run's, not the configuration's, and the ending is named.
    assert_eq!(
        r["ticks"].as_u64(),
        Some(telemetry_lines(&out).len() as u64 - 1)
    );
    assert_eq!(r["ended_by"], "child-death");
    assert_eq!(r["interrupted"], true);
    drop(guard);
    assert_nothing_left(&inst);
}

#[test]
fn two_instances_at_once_never_see_each_others_samples() {
    let run_one = |profile: &'static str| {
        std::thread::spawn(move || {
            let name = format!("iso-{profile}");
            let dir = scratch(&name);
            let inst = instance(&name);
            let lock = dir.join("lock").display().to_string();
            let inproc = dir.join("inproc").display().to_string();
            let (a, _) = run_afsmc(
                &[
                    "run",
                    "--profile",
                    profile,
                    "--mode",
                    "lockstep",
                    "--duration",
                    "10",
                    "--instance",
                    &inst,
                    "--out",
                    &lock,
                ],
                &inst,
                BOUND,
            );
            let (b, _) = run_afsmc(
                &[
                    "run",
                    "--profile",
                    profile,
                    "--mode",
                    "inprocess",
                    "--duration",
                    "10",
                    "--out",
                    &inproc,
                ],
                &inst,
                BOUND,
            );
            assert!(a.success() && b.success());
            assert_eq!(
                telemetry_lines(std::path::Path::new(&lock)),
                telemetry_lines(std::path::Path::new(&inproc)),
                "{profile}"
            );
            assert_nothing_left(&inst);
        })
    };
    let (p, l) = (run_one("paper"), run_one("liu"));
    p.join().unwrap();
    l.join().unwrap();
}

#[test]
fn sigterm_to_the_controller_stops_it_cleanly_and_the_run_names_it() {
    let dir = scratch("sigctl");
    let inst = instance("sigctl");
    let out = dir.join("run");
    let out_s = out.display().to_string();
    let (mut guard, _log) = start_afsmc(
        &[
            "run",
            "--duration",
            "30",
            "--instance",
            &inst,
            "--out",
            &out_s,
        ],
        &inst,
    );
    let controller = wait_for_child(guard.pid(), "afsmc-controller", BOUND);
    std::thread::sleep(Duration::from_millis(1500));
    let sent = Instant::now();
    // SAFETY: kill(2) on a process this test's launcher started.
    unsafe { libc::kill(controller as i32, libc::SIGTERM) };
    let status = guard.wait(BOUND);
    let stopped_in = sent.elapsed();
    eprintln!("SIGTERM to the controller: the run ended {stopped_in:?} later");
    // A controller that leaves before the end fails the run (restart is off by default),
    // and the report names it with its exit status.
    assert_eq!(status.code(), Some(1));
    let r = report(&out);
    let exits = r["faults"]["child_exits"].as_array().unwrap();
    assert!(
        exits
            .iter()
            .any(|e| e["process"] == "controller" && e["code"] == 0),
        "the controller stops cleanly (exit 0) on SIGTERM: {exits:?}"
    );
    // Its clean stop wrote the θ checkpoint.
    assert!(out.join("theta.checkpoint").exists());
    drop(guard);
    assert_nothing_left(&inst);
}

#[test]
fn a_fallen_pendulum_ends_the_run_as_a_failure_naming_the_tick() {
    // The printed profile with its adaptation gain r1 raised and the protection off: ĝ
    // crosses zero and the pendulum falls (the gain-grid example lists such sets).
    let dir = scratch("fallen");
    let inst = instance("fallen");
    let cfg = config_file(&dir, FALLING_GAINS);
    let out = dir.join("run");
    let out_s = out.display().to_string();
    let (status, output) = run_afsmc(
        &[
            "run",
            "--profile",
            "paper",
            "--mode",
            "lockstep",
            "--config",
            &cfg,
            "--instance",
            &inst,
            "--out",
            &out_s,
        ],
        &inst,
        BOUND,
    );
    assert_eq!(status.code(), Some(1), "{output}");
    assert!(output.contains("the pendulum fell at tick"), "{output}");
    assert!(
        output.contains("ENDED EARLY: the pendulum fell at tick"),
        "{output}"
    );
    let r = report(&out);
    assert_eq!(r["ended_by"], "fallen");
    assert_eq!(r["interrupted"], true);
    assert_eq!(
        r["ticks"].as_u64(),
        Some(telemetry_lines(&out).len() as u64 - 1)
    );
    assert!(r["ticks"].as_u64() < r["configured_ticks"].as_u64());
    let fallen = event_ticks(&r, "fallen");
    assert_eq!(fallen.len(), 1, "one fall, named once: {fallen:?}");
    // The plant stops at the fall: no tick after it is in the telemetry.
    let lines = telemetry_lines(&out);
    let last: u64 = lines
        .last()
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(
        last <= fallen[0] + 1,
        "last tick {last}, fell at {}",
        fallen[0]
    );
    assert_nothing_left(&inst);
}

/// Another Unix user can neither attach to an instance nor create, truncate or replace
/// anything a run of root uses: the root folder is root's own, 0700, and every shared-memory
/// file of root's prefix 0600. Shown by trying each as `nobody` while a run goes on; needs
/// root to change user, and says so when it is not.
#[test]
fn another_unix_user_cannot_attach_to_create_truncate_or_replace_an_instance() {
    use std::os::unix::fs::{MetadataExt as _, PermissionsExt as _};
    use std::os::unix::process::CommandExt as _;
    // SAFETY: geteuid(2) has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("skipped: running a process as another user needs root");
        return;
    }
    let dir = scratch("otheruser");
    let inst = instance("otheruser");
    let out = dir.join("run");
    let out_s = out.display().to_string();
    let (mut guard, _log) = start_afsmc(
        &[
            "run",
            "--duration",
            "6",
            "--instance",
            &inst,
            "--out",
            &out_s,
        ],
        &inst,
    );
    wait_for_child(guard.pid(), "plant-sim", BOUND);
    std::thread::sleep(Duration::from_millis(1000));
    let root = iox::root_path();
    let meta = std::fs::metadata(&root).unwrap();
    assert_eq!(
        (meta.uid(), meta.mode() & 0o777),
        (0, 0o700),
        "{}",
        root.display()
    );
    let prefix = iox::shm_prefix();
    let shm: Vec<_> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .collect();
    assert!(!shm.is_empty(), "the run's shared memory is under {prefix}");
    for e in &shm {
        let mode = e.metadata().unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600, "{:?} is {mode:o}", e.file_name());
    }
    let global = shm
        .iter()
        .find(|e| e.file_name().to_string_lossy().ends_with("global_mgmt"))
        .expect("iceoryx2's node-id file")
        .path();
    // Each attempt as nobody must fail.
    let as_nobody = |script: &str| {
        let out = Command::new("sh")
            .args(["-c", script])
            .uid(65534)
            .gid(65534)
            .output()
            .unwrap();
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    };
    let r = root.display();
    for (what, script) in [
        (
            "create a file in the root folder",
            format!("touch {r}/intruder"),
        ),
        ("list the root folder", format!("ls {r}/services")),
        (
            "replace the services folder",
            format!("mv {r}/services /tmp/stolen-{inst}"),
        ),
        (
            "truncate the node-id file",
            format!(": > {}", global.display()),
        ),
        ("read the node-id file", format!("cat {}", global.display())),
    ] {
        let (ok, said) = as_nobody(&script);
        assert!(!ok, "nobody could {what}: {said}");
    }
    // The instance ran on to its end: its own two processes, each ending with 0.
    let status = guard.wait(BOUND);
    assert_eq!(status.code(), Some(0));
    let r = report(&out);
    let exits = r["faults"]["child_exits"].as_array().unwrap();
    assert_eq!(exits.len(), 2, "{exits:?}");
    assert!(exits.iter().all(|e| e["code"] == 0), "{exits:?}");
    drop(guard);
    assert_nothing_left(&inst);
}

/// A root folder that another user made first (as /tmp allows) is refused, never used,
/// and so is a shared-memory file of this user's prefix that another user owns.
#[test]
fn a_root_folder_or_shared_memory_file_of_another_user_is_refused() {
    use std::os::unix::fs::PermissionsExt as _;
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("skipped: making a folder of another user needs root");
        return;
    }
    let dir = scratch("foreignroot");
    let inst = instance("foreignroot");
    let runtime = dir.join("xdg");
    std::fs::create_dir_all(runtime.join("afsmc-iox2")).unwrap();
    std::fs::set_permissions(
        runtime.join("afsmc-iox2"),
        std::fs::Permissions::from_mode(0o700),
    )
    .unwrap();
    std::os::unix::fs::chown(runtime.join("afsmc-iox2"), Some(65534), Some(65534)).unwrap();
    let out = dir.join("run").display().to_string();
    let run = Command::new(bin("afsmc"))
        .args([
            "run",
            "--mode",
            "lockstep",
            "--duration",
            "0.2",
            "--instance",
            &inst,
        ])
        .args(["--out", &out])
        .env("XDG_RUNTIME_DIR", &runtime)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&run.stderr).to_string();
    assert!(!run.status.success(), "{said}");
    assert!(said.contains("belongs to user id 65534"), "{said}");
}

/// A gain set of the gain grid that falls with the protection off (at tick 252 in-process:
/// `cargo run --release -p afsmc-controller --example gain_grid`).
const FALLING_GAINS: &str =
    "[controller]\nk1 = 20.0\n\n[controller.afsmc]\nr1 = 1000.0\nr2 = 10.0\nr3 = 100.0\n";
