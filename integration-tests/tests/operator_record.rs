//! What a run records of its operator (docs/report.md, `operator`): a `[[schedule]]` change
//! in lockstep and in process, recorded alike in report.json, telemetry.csv, report.md,
//! recording.mcap and config-at-end.toml; and `afsmc stop` ending a realtime run as Ctrl-C
//! does (exit 130), with its report written.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use integration_tests::{
    assert_nothing_left, bin, columns, config_file, instance, report, run_afsmc, scratch,
    start_afsmc, telemetry_lines,
};

/// `flags` bit of the tick a change or command took effect at (docs/wire.md §4).
const OPERATOR: u64 = 1 << 8;

/// The k of every row of telemetry.csv flagged OPERATOR.
fn operator_rows(dir: &Path) -> Vec<u64> {
    let lines = telemetry_lines(dir);
    lines[1..]
        .iter()
        .map(|l| columns(&lines[0], l))
        .filter(|c| c["flags"].parse::<u64>().unwrap() & OPERATOR != 0)
        .map(|c| c["k"].parse().unwrap())
        .collect()
}

/// `pid` has not exited (a zombie has).
fn running(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .is_ok_and(|s| s.rsplit(')').next().is_some_and(|r| !r.starts_with(" Z")))
}

/// The lines of `a` that `b` does not have.
fn lines_only_in(a: &str, b: &str) -> Vec<String> {
    let b: Vec<&str> = b.lines().collect();
    a.lines()
        .filter(|l| !b.contains(l))
        .map(str::to_owned)
        .collect()
}

/// The messages of recording.mcap on `/operator/events`, as JSON.
fn mcap_operator_messages(dir: &Path) -> Vec<serde_json::Value> {
    let bytes = std::fs::read(dir.join("recording.mcap")).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(Result::unwrap)
        .filter(|m| m.channel.topic == "/operator/events")
        .map(|m| serde_json::from_slice(&m.data).unwrap())
        .collect()
}

#[test]
fn a_scheduled_change_is_recorded_alike_in_lockstep_and_in_process() {
    let dir = scratch("operator-record-schedule");
    let config = config_file(
        &dir,
        "[run]\nduration-s = 1.0\n\n[[schedule]]\nat-s = 0.5\nset = { \"controller.k1\" = 4.0 }\n",
    );
    let mut reports = Vec::new();
    for mode in ["lockstep", "inprocess"] {
        let inst = instance(&format!("oprec-{mode}"));
        let out = dir.join(mode);
        let (status, text) = run_afsmc(
            &[
                "run",
                "--mode",
                mode,
                "--config",
                &config,
                "--instance",
                &inst,
                "--out",
                out.to_str().unwrap(),
            ],
            &inst,
            Duration::from_secs(120),
        );
        assert!(status.success(), "{mode}: {text}");
        assert_nothing_left(&inst);

        let r = report(&out);
        assert_eq!(r["schema"], "afsmc-report/4", "{mode}");
        assert_eq!(r["ended_by"], "completed", "{mode}");
        let events = r["operator"]["events"].as_array().unwrap().clone();
        assert_eq!(events.len(), 1, "{mode}: {events:?}");
        let e = &events[0];
        assert_eq!(e["tick"], 500, "{mode}: at-s = 0.5 is tick 500");
        assert_eq!(e["kind"], "set", "{mode}");
        assert_eq!(e["key"], "controller.k1", "{mode}");
        assert_eq!(e["new"], 4.0, "{mode}");
        assert_eq!(e["by"], "schedule", "{mode}");
        assert_eq!(e["by_pid"], 0, "{mode}");
        assert_eq!(r["operator"]["estop_ticks"], 0, "{mode}");
        assert_eq!(r["operator"]["config_at_end"], "config-at-end.toml");
        let old = e["old"].as_f64().unwrap();
        assert_ne!(old, 4.0, "{mode}: the key changed");
        assert!(
            r["faults"]["events"]
                .as_array()
                .unwrap()
                .iter()
                .any(|f| f["kind"] == "operator" && f["tick"] == 500),
            "{mode}: {}",
            r["faults"]["events"]
        );

        // The OPERATOR flag on exactly that tick's row.
        assert_eq!(operator_rows(&out), vec![500], "{mode}");

        // config-at-end.toml: config.toml with that one key changed.
        let start = std::fs::read_to_string(out.join("config.toml")).unwrap();
        let end = std::fs::read_to_string(out.join("config-at-end.toml")).unwrap();
        assert_eq!(lines_only_in(&end, &start), vec!["k1 = 4.0"], "{mode}");
        assert_eq!(
            lines_only_in(&start, &end),
            vec![format!("k1 = {old:?}")],
            "{mode}"
        );

        // report.md's table.
        let md = std::fs::read_to_string(out.join("report.md")).unwrap();
        assert!(md.contains("## Operator"), "{mode}");
        assert!(
            md.contains("| tick | t (s) | key or command | old → new | by | latency (ms) |"),
            "{mode}"
        );
        assert!(
            md.contains(&format!(
                "| 500 | 0.500 | `controller.k1` | {old} → 4 | schedule |"
            )),
            "{mode}: {md}"
        );
        assert!(md.contains("config-at-end.toml"), "{mode}");

        // recording.mcap: one message on /operator/events, tick 500's.
        let messages = mcap_operator_messages(&out);
        assert_eq!(messages.len(), 1, "{mode}");
        assert_eq!(messages[0]["k"], 500, "{mode}");
        assert_eq!(messages[0]["key"], "controller.k1", "{mode}");
        reports.push(events);
    }
    assert_eq!(
        reports[0], reports[1],
        "lockstep and in-process record the same schedule"
    );
}

#[test]
fn afsmc_stop_ends_a_realtime_run_as_ctrl_c_does_and_its_report_is_written() {
    let dir = scratch("operator-record-stop");
    let inst = instance("oprec-stop");
    let out = dir.join("run");
    let (mut run, log) = start_afsmc(
        &[
            "run",
            "--mode",
            "realtime",
            "--duration",
            "60",
            "--instance",
            &inst,
            "--out",
            out.to_str().unwrap(),
        ],
        &inst,
    );
    // The run is going once its rows reach the file (flushed every 0.5 s).
    let started = Instant::now();
    while std::fs::read_to_string(out.join("telemetry.csv")).map_or(0, |t| t.lines().count()) < 500
    {
        assert!(
            running(run.pid()),
            "the run ended before it was stopped: {}",
            std::fs::read_to_string(&log).unwrap_or_default()
        );
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "no rows within 60 s"
        );
        std::thread::sleep(Duration::from_millis(50));
    }

    let stop = Command::new(bin("afsmc"))
        .args(["stop", "--instance", &inst])
        .env("NO_COLOR", "1")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stop_pid = stop.id();
    let answer = stop.wait_with_output().unwrap();
    assert!(
        answer.status.success(),
        "afsmc stop: {}{}",
        String::from_utf8_lossy(&answer.stdout),
        String::from_utf8_lossy(&answer.stderr)
    );

    let status = run.wait(Duration::from_secs(60));
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    assert_eq!(status.code(), Some(130), "{text}");
    drop(run);
    assert_nothing_left(&inst);

    let r = report(&out);
    assert_eq!(r["complete"], true, "the report was written at the end");
    assert_eq!(r["ended_by"], "operator-stop");
    assert_eq!(r["interrupted"], true);
    let events = r["operator"]["events"].as_array().unwrap();
    let stops: Vec<_> = events.iter().filter(|e| e["kind"] == "stop").collect();
    assert_eq!(stops.len(), 1, "{events:?}");
    let s = stops[0];
    assert_eq!(s["by_pid"], stop_pid, "by whom: the afsmc stop process");
    assert_eq!(s["old"], serde_json::Value::Null);
    let tick = s["tick"].as_u64().unwrap();
    assert_eq!(
        r["ended_detail"],
        format!("stopped by `afsmc stop` (pid {stop_pid}) at tick {tick}")
    );
    // It took effect at a tick the run recorded, flagged there; the run went no further
    // than the 60 s asked and stopped before them.
    assert!(operator_rows(&out).contains(&tick), "tick {tick}");
    let ticks = r["ticks"].as_u64().unwrap();
    assert!(tick < ticks && ticks < r["configured_ticks"].as_u64().unwrap());
    assert!(s["latency_ns"].as_u64().unwrap() > 0, "measured");
    assert!(out.join("report.md").is_file() && out.join("config-at-end.toml").is_file());
    assert_eq!(
        std::fs::read_to_string(out.join("config-at-end.toml")).unwrap(),
        std::fs::read_to_string(out.join("config.toml")).unwrap(),
        "a stop changes no key"
    );
    let _ = std::fs::remove_file(&log);
}
