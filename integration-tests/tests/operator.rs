//! The operator's commands on a running instance (docs/wire.md §10): a live change is the
//! same computation as the change scheduled in process, bit for bit; refused commands
//! never reach the loop; another user cannot send any; estop holds the safe state from
//! its tick until resume.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use afsmc_common::operator::{self, Command as OpCommand, OperatorRequest, Outcome, NEXT_TICK};
use integration_tests::{
    assert_nothing_left, bin, columns, config_file, instance, report, run_afsmc, scratch,
    start_afsmc, telemetry_lines, wait_for_child,
};

const BOUND: Duration = Duration::from_secs(300);

/// `afsmc <args>` to completion: (exit code, stdout, stderr).
fn afsmc(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(bin("afsmc"))
        .args(args)
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).to_string(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

/// Waits until the instance's controller answers `afsmc params`.
fn wait_for_commands(inst: &str) {
    let start = Instant::now();
    loop {
        let (code, _, _) = afsmc(&["params", "--instance", inst, "--timeout-s", "5"]);
        if code == 0 {
            return;
        }
        assert!(
            start.elapsed() < BOUND,
            "the controller of {inst} never served commands"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn flags_of(header: &str, line: &str) -> u32 {
    columns(header, line)["flags"].parse().unwrap()
}

const OPERATOR: u32 = afsmc_common::flags::OPERATOR;
const ESTOP: u32 = afsmc_common::flags::ESTOP;

/// `afsmc set --at-tick 5000 controller.k1=4.5` on a lockstep run gives the telemetry of
/// an in-process run with `[[schedule]] at-s = 5.0, set = { "controller.k1" = 4.5 }`, row
/// for row and bit for bit; and a bad value, a key that cannot change live and a command
/// from another Unix user, sent to the same run, are refused and leave no trace in it.
#[test]
fn a_live_change_equals_the_same_change_scheduled_and_refused_ones_change_nothing() {
    let dir = scratch("operator-equal");
    let inst = instance("operator-equal");
    // The controller holds tick 1000 for 6 s (a fault injected on purpose, which changes
    // no number in lockstep: the plant waits), so the commands below are sure to come
    // before tick 5000 however loaded the machine is.
    let stalled = config_file(
        &dir,
        "[faults]\nstall-controller-at-tick = 1000\nstall-controller-ms = 6000\n",
    );
    let live_out = dir.join("live").display().to_string();
    let (mut guard, log) = start_afsmc(
        &[
            "run",
            "--mode",
            "lockstep",
            "--duration",
            "10",
            "--config",
            &stalled,
            "--instance",
            &inst,
            "--out",
            &live_out,
        ],
        &inst,
    );
    wait_for_commands(&inst);

    // Refused, each with its reason, exit 2; nothing staged.
    let (code, _, err) = afsmc(&["set", "--instance", &inst, "controller.k1=-1"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("controller.k1") && err.contains("> 0"),
        "{err}"
    );
    let (code, _, err) = afsmc(&["set", "--instance", &inst, "timing.period-ns=2000000"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("cannot change while the run goes on"), "{err}");
    let (code, _, err) = afsmc(&["set", "--instance", &inst, "plant.model.pole-mass-kg=0.2"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("the plant's keys belong to the plant process"),
        "{err}"
    );
    let (code, _, err) = afsmc(&["set", "--instance", &inst, "controller.k1"]);
    assert_eq!(code, 2, "{err}");
    another_user_cannot_operate(&inst);
    // A safe value beyond u-max is refused live, as in a file (before: accepted, and an
    // estop then applied u = 1e9).
    let (code, _, err) = afsmc(&["set", "--instance", &inst, "controller.safe-u=1e9"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("controller.safe-u") && err.contains("at most 50"),
        "{err}"
    );
    // A request that declares a pid not its own (0 was recorded as "schedule") is
    // refused, naming the sender's own pid as the command service knows it.
    for declared in [0, 1] {
        let mut forged =
            OperatorRequest::new(OpCommand::Set, "controller.k1=4", NEXT_TICK).unwrap();
        forged.client_pid = declared;
        let answer = operator::request(&inst, forged, Duration::from_secs(60)).unwrap();
        assert_eq!(
            Outcome::from_code(answer.outcome),
            Some(Outcome::Refused),
            "{}",
            answer.text()
        );
        assert!(
            answer.text().contains(&format!("pid {declared}"))
                && answer.text().contains(&std::process::id().to_string()),
            "{}",
            answer.text()
        );
    }
    // The value in force before the change (a `get` after it would race the end of the
    // run: in lockstep the 5,000 ticks after the change take a fraction of a second; the
    // realtime test below reads a changed value back).
    let (code, out, _) = afsmc(&["get", "--instance", &inst, "controller.k1"]);
    assert_eq!((code, out.trim()), (0, "controller.k1 = 3"));

    let (code, out, err) = afsmc(&[
        "set",
        "--instance",
        &inst,
        "--at-tick",
        "5000",
        "--timeout-s",
        "280",
        "controller.k1=4.5",
    ]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("set at tick 5000"), "{out}");
    assert!(out.contains("controller.k1 3 → 4.5"), "{out}");
    let status = guard.wait(BOUND);
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    assert!(status.success(), "{status}\n{text}");
    drop(guard);
    assert_nothing_left(&inst);

    let scheduled = dir.join("scheduled.toml");
    std::fs::write(
        &scheduled,
        "[[schedule]]\nat-s = 5.0\nset = { \"controller.k1\" = 4.5 }\n",
    )
    .unwrap();
    let inproc_inst = instance("operator-equal-inproc");
    let inproc_out = dir.join("inproc").display().to_string();
    let (status, text) = run_afsmc(
        &[
            "run",
            "--mode",
            "inprocess",
            "--duration",
            "10",
            "--config",
            scheduled.to_str().unwrap(),
            "--instance",
            &inproc_inst,
            "--out",
            &inproc_out,
        ],
        &inproc_inst,
        BOUND,
    );
    assert!(status.success(), "{status}\n{text}");

    let (live, inproc) = (
        telemetry_lines(Path::new(&live_out)),
        telemetry_lines(Path::new(&inproc_out)),
    );
    assert_eq!(live.len(), inproc.len(), "row counts differ");
    if let Some(i) = (0..live.len()).find(|&i| live[i] != inproc[i]) {
        panic!(
            "first difference at line {i}:\n lockstep   {}\n in-process {}",
            live[i], inproc[i]
        );
    }
    // The change is flagged on its tick's row, and on no other.
    let flagged: Vec<usize> = (1..live.len())
        .filter(|&i| flags_of(&live[0], &live[i]) & OPERATOR != 0)
        .collect();
    assert_eq!(
        flagged,
        vec![5001],
        "rows flagged OPERATOR (line 5001 is tick 5000)"
    );
    let (a, b) = (report(Path::new(&live_out)), report(Path::new(&inproc_out)));
    assert_eq!(a["tracking"], b["tracking"]);
    // The live change is recorded by its sender, the scheduled one as the schedule.
    assert_eq!(a["operator"]["events"].as_array().map(Vec::len), Some(1));
    assert_ne!(
        a["operator"]["events"][0]["by"], "schedule",
        "{}",
        a["operator"]
    );
    assert_eq!(
        b["operator"]["events"][0]["by"], "schedule",
        "{}",
        b["operator"]
    );
}

/// A command from another Unix user (`nobody`) reaches nothing: the instance's services
/// are under root's own 0700 folder, their shared memory 0600. Needs root to change user.
fn another_user_cannot_operate(inst: &str) {
    use std::os::unix::process::CommandExt as _;
    // SAFETY: geteuid(2) has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("skipped: running a process as another user needs root");
        return;
    }
    // nobody may not enter the build folder: it runs a copy of the program.
    let copy = std::env::temp_dir().join(format!("{inst}-afsmc"));
    std::fs::copy(bin("afsmc"), &copy).unwrap();
    std::fs::set_permissions(&copy, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    for args in [
        vec!["set", "--instance", inst, "controller.k1=9"],
        vec!["estop", "--instance", inst],
        vec!["get", "--instance", inst],
    ] {
        let out = Command::new(&copy)
            .args(&args)
            .env("NO_COLOR", "1")
            .env_remove("XDG_RUNTIME_DIR")
            .current_dir(std::env::temp_dir())
            .uid(65534)
            .gid(65534)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success(),
            "`afsmc {}` as nobody succeeded: {err}",
            args.join(" ")
        );
        eprintln!("as nobody, `afsmc {}`: {}", args.join(" "), err.trim());
    }
    let _ = std::fs::remove_file(&copy);
}

/// estop during a realtime run, 20 times: from the tick each took effect, every answered
/// tick is the safe value flagged ESTOP, until the tick resume took effect, where the law
/// steps again from the θ it kept. The latencies (command → its tick) are printed.
#[test]
fn estop_holds_the_safe_state_until_resume_twenty_times() {
    let dir = scratch("operator-estop");
    let inst = instance("operator-estop");
    let out_dir = dir.join("run").display().to_string();
    let (mut guard, log) = start_afsmc(
        &[
            "run",
            "--mode",
            "realtime",
            "--duration",
            "30",
            "--instance",
            &inst,
            "--out",
            &out_dir,
        ],
        &inst,
    );
    wait_for_commands(&inst);
    // Ticks run once the plant has started and warmed up.
    wait_for_child(guard.pid(), "plant-sim", BOUND);
    std::thread::sleep(Duration::from_millis(1500));
    let tick_of = |out: &str| -> u64 {
        let at = out.find("at tick ").expect("a tick") + "at tick ".len();
        out[at..]
            .split(|c: char| !c.is_ascii_digit())
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    let ms_of = |out: &str| -> f64 {
        let end = out.find(" ms after").expect("a latency");
        out[..end].rsplit(' ').next().unwrap().parse().unwrap()
    };
    // A changed value is what `get` reads back (the watchdog: a key no tick here tests).
    let (code, out, err) = afsmc(&["set", "--instance", &inst, "timing.watchdog-ns=6000000"]);
    assert_eq!(code, 0, "{out}{err}");
    let (code, out, _) = afsmc(&["get", "--instance", &inst, "timing.watchdog-ns"]);
    assert_eq!((code, out.trim()), (0, "timing.watchdog-ns = 6000000"));
    let mut spans = Vec::new();
    let mut latencies = Vec::new();
    for _ in 0..20 {
        let (code, out, err) = afsmc(&["estop", "--instance", &inst]);
        assert_eq!(code, 0, "{out}{err}");
        let (e, le) = (tick_of(&out), ms_of(&out));
        std::thread::sleep(Duration::from_millis(20));
        let (code, out, err) = afsmc(&["resume", "--instance", &inst]);
        assert_eq!(code, 0, "{out}{err}");
        let r = tick_of(&out);
        assert!(r > e, "resume at tick {r} is not after the estop at {e}");
        spans.push((e, r));
        latencies.push(le);
        std::thread::sleep(Duration::from_millis(300));
    }
    let status = guard.wait(BOUND);
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    assert!(status.success(), "{status}\n{text}");
    drop(guard);
    assert_nothing_left(&inst);

    let lines = telemetry_lines(Path::new(&out_dir));
    let header = &lines[0];
    let row = |k: u64| -> Option<&String> {
        lines[1..]
            .iter()
            .find(|l| columns(header, l)["k"] == k.to_string())
    };
    let in_span = |k: u64| spans.iter().any(|&(e, r)| k >= e && k < r);
    let mut estop_rows = 0;
    for l in &lines[1..] {
        let c = columns(header, l);
        let k: u64 = c["k"].parse().unwrap();
        let f: u32 = c["flags"].parse().unwrap();
        if f & ESTOP != 0 {
            estop_rows += 1;
            assert!(in_span(k), "tick {k} flagged ESTOP outside every estop");
            assert_eq!(c["u"], "0", "tick {k}: u in the estop is safe-u = 0");
        } else if in_span(k) && !c["u"].is_empty() {
            panic!("tick {k} was answered by the law during an estop: {l}");
        }
    }
    let mut kept = Vec::new();
    for &(e, r) in &spans {
        let first = row(e).expect("the estop's tick has its row");
        assert_ne!(flags_of(header, first) & (ESTOP | OPERATOR), 0);
        let back = row(r).expect("the resume's tick has its row");
        let f = flags_of(header, back);
        assert!(f & OPERATOR != 0 && f & ESTOP == 0, "tick {r}: {back}");
        let g = |l: &String| {
            columns(header, l)["g_hat"]
                .parse::<f64>()
                .unwrap_or(f64::NAN)
        };
        if let Some(before) = row(e - 1) {
            kept.push((g(before), g(back)));
        }
    }
    let rep = report(Path::new(&out_dir));
    assert_eq!(rep["ended_by"], "completed", "{}", rep["ended_by"]);
    latencies.sort_by(f64::total_cmp);
    eprintln!(
        "20 estops: safe state began at ticks {:?}; {estop_rows} ticks in ESTOP; latency \
         command → tick p50 {:.3} ms, max {:.3} ms; ĝ before estop → after resume {:?}",
        spans.iter().map(|s| s.0).collect::<Vec<_>>(),
        latencies[latencies.len() / 2],
        latencies[latencies.len() - 1],
        kept
    );
}
