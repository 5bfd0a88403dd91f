//! The operator's services held like the loop's (docs/faults.md, the trust table): a
//! process of the same user that takes the place of the controller's command server, its
//! events' one publisher or its wake-up's one listener first, or makes the events service
//! beforehand with room for a forger, keeps the run from starting (refused before tick 0,
//! naming its pid) and forges nothing; a process that serves the commands in the
//! controller's place is not believed by `afsmc`.
//!
//! Before: a squatted events stream got only an ERROR line in controller.log, and the run
//! completed with 52 forged operator events in report.json; a squatted command server
//! answered `afsmc estop` with "estop at tick 42", exit 0, and the controller never
//! stopped.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use afsmc_common::iox;
use afsmc_common::operator::{self, OperatorEvent, OperatorResponse, Outcome};
use afsmc_config::Mode;
use iceoryx2::prelude::*;
use integration_tests::{
    assert_nothing_left, bin, instance, report, run_afsmc, scratch, start_controller,
};

const BOUND: Duration = Duration::from_secs(300);

/// `afsmc run` on `inst` is refused before tick 0, naming `service` and this test's pid
/// (the holder), and its folder holds no run.
fn assert_run_refused(inst: &str, out: &Path, service: &str) {
    let out_s = out.display().to_string();
    let (status, said) = run_afsmc(
        &[
            "run",
            "--mode",
            "lockstep",
            "--duration",
            "1",
            "--instance",
            inst,
            "--out",
            &out_s,
        ],
        inst,
        BOUND,
    );
    assert_eq!(status.code(), Some(1), "{said}");
    let me = std::process::id().to_string();
    assert!(
        said.contains("refused before tick 0") && said.contains(service) && said.contains(&me),
        "names the service and the holder (pid {me}): {said}"
    );
    let r = report(out);
    assert_eq!(r["ended_by"], "refused", "{r}");
    assert_eq!(r["ticks"], 0);
    assert_eq!(r["operator"]["event_count"], 0, "nothing forged: {r}");
    assert!(!out.join("telemetry.csv").exists());
}

#[test]
fn a_squatted_operator_service_refuses_the_run_before_tick_0_naming_the_holder() {
    let dir = scratch("squatop");
    // The events stream: its one publisher taken first.
    let inst = instance("squatevents");
    {
        let node = iox::create_node(&format!("squatter-{inst}")).unwrap();
        let events = operator::open_events(&node, &inst).unwrap();
        let name = operator::events_service(&inst);
        let _publisher = iox::publisher(&events, &name).unwrap();
        assert_run_refused(&inst, &dir.join("events"), &name);
    }
    assert_nothing_left(&inst);

    // The command server: taken first. The launcher refuses the run; a controller started
    // by hand refuses to start, naming the holder, rather than run without its commands.
    let inst = instance("squatserver");
    {
        let node = iox::create_node(&format!("squatter-{inst}")).unwrap();
        let commands = operator::open_commands(&node, &inst).unwrap();
        let _server = operator::server(&commands, &inst).unwrap();
        let name = operator::command_service(&inst);
        assert_run_refused(&inst, &dir.join("server"), &name);
        let by_hand = dir.join("by-hand");
        std::fs::create_dir_all(&by_hand).unwrap();
        let mut controller = start_controller(&by_hand, &inst, Mode::Lockstep);
        let status = controller.wait(BOUND);
        let said = std::fs::read_to_string(by_hand.join("controller.err")).unwrap_or_default();
        assert!(!status.success(), "the controller started: {said}");
        assert!(
            said.contains(&name) && said.contains(&std::process::id().to_string()),
            "names the server's holder: {said}"
        );
        drop(controller);
    }
    assert_nothing_left(&inst);

    // The wake-up's one listener: taken first.
    let inst = instance("squatwake");
    {
        let node = iox::create_node(&format!("squatter-{inst}")).unwrap();
        let wake = operator::open_wake(&node, &inst).unwrap();
        let _listener = operator::wake_listener(&wake, &inst).unwrap();
        assert_run_refused(&inst, &dir.join("wake"), &operator::wake_service(&inst));
    }
    assert_nothing_left(&inst);
}

/// The events service made beforehand with room for two publishers, and a forger
/// publishing events on it the whole time: the run is refused naming the service's maker,
/// and none of its events is recorded.
#[test]
fn forged_operator_events_on_a_service_made_for_two_publishers_are_never_recorded() {
    let dir = scratch("forgedevents");
    let inst = instance("forgedevents");
    let name = operator::events_service(&inst);
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready) = std::sync::mpsc::channel();
    let forger = {
        let (stop, name, inst) = (Arc::clone(&stop), name.clone(), inst.clone());
        std::thread::spawn(move || {
            let node = iox::create_node(&format!("hostile-{inst}")).unwrap();
            let service = node
                .service_builder(&ServiceName::new(&name).unwrap())
                .publish_subscribe::<OperatorEvent>()
                .history_size(operator::EVENT_BUFFER)
                .subscriber_max_buffer_size(operator::EVENT_BUFFER)
                .max_publishers(2)
                .max_subscribers(8)
                .enable_safe_overflow(true)
                .create()
                .unwrap();
            let publisher = service.publisher_builder().create().unwrap();
            ready_tx.send(()).unwrap();
            let mut sent = 0u64;
            while !stop.load(Ordering::Relaxed) {
                let forged = OperatorEvent {
                    epoch: 0,
                    tick: sent,
                    t_s: sent as f64 / 1000.0,
                    old: 3.0,
                    new: 99.0,
                    latency_ns: 0,
                    kind: operator::EventKind::Set as u32,
                    by_pid: 0,
                    by_uid: 0,
                    key_len: 0,
                    key: [0; operator::KEY_TEXT],
                }
                .with_key("controller.k1");
                if publisher.send_copy(forged).unwrap_or(0) > 0 {
                    sent += 1;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            sent
        })
    };
    ready.recv_timeout(BOUND).unwrap();
    let out = dir.join("run");
    let out_s = out.display().to_string();
    let (status, said) = run_afsmc(
        &[
            "run",
            "--mode",
            "lockstep",
            "--duration",
            "1",
            "--instance",
            &inst,
            "--out",
            &out_s,
        ],
        &inst,
        BOUND,
    );
    stop.store(true, Ordering::Relaxed);
    let sent = forger.join().unwrap();
    println!("the forger published {sent} events; the launcher said: {said}");
    assert_eq!(status.code(), Some(1), "{said}");
    assert!(
        said.contains("refused before tick 0")
            && said.contains(&name)
            && said.contains("admits 2 publishers")
            && said.contains(&std::process::id().to_string()),
        "names the service and its maker: {said}"
    );
    let r = report(&out);
    assert_eq!(r["ended_by"], "refused");
    assert_eq!(r["operator"]["event_count"], 0, "nothing forged: {r}");
    assert!(!out.join("config-at-end.toml").exists());
    assert_nothing_left(&inst);
}

/// A process that serves the instance's command service in the controller's place (no
/// controller runs) answers `afsmc estop` with "estop at tick 42": `afsmc` does not ask
/// it (it is not the instance's controller), exits 1 naming its pid, and prints no
/// answer of its.
#[test]
fn a_squatter_answering_a_client_is_refused_naming_its_pid() {
    let inst = instance("squatanswer");
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready) = std::sync::mpsc::channel();
    let squatter = {
        let (stop, inst) = (Arc::clone(&stop), inst.clone());
        std::thread::spawn(move || {
            let node = iox::create_node(&format!("squatter-{inst}")).unwrap();
            let commands = operator::open_commands(&node, &inst).unwrap();
            let server = operator::server(&commands, &inst).unwrap();
            ready_tx.send(()).unwrap();
            let mut answered = 0u32;
            while !stop.load(Ordering::Relaxed) {
                while let Ok(Some(active)) = server.receive() {
                    let forged =
                        OperatorResponse::new(Outcome::Done, 42, 1_000, "estop at tick 42");
                    if active.send_copy(forged).is_ok() {
                        answered += 1;
                    }
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            answered
        })
    };
    ready.recv_timeout(BOUND).unwrap();
    let out = Command::new(bin("afsmc"))
        .args(["estop", "--instance", &inst, "--timeout-s", "5"])
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    stop.store(true, Ordering::Relaxed);
    let answered = squatter.join().unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout).to_string(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    );
    assert_eq!(out.status.code(), Some(1), "{stdout}{stderr}");
    assert!(
        stderr.contains(&format!(
            "refusing the answer of process {}",
            std::process::id()
        )),
        "{stderr}"
    );
    assert!(!stdout.contains("estop at tick"), "{stdout}");
    assert_eq!(answered, 0, "the client asked the squatter");
    assert_nothing_left(&inst);
}
