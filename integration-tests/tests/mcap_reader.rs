//! A run's recording.mcap as the field's tools read it: the Python `mcap` reader (PyPI
//! `mcap`) and a JSON-schema validator (PyPI `jsonschema`), pinned in
//! integration-tests/mcap/requirements.txt and installed under `target/mcap-venv` (once
//! per build tree). The log times are on the wall clock of the run, and every message
//! validates against its channel's schema (the schemas derived from the message types).
//! When the Python environment cannot be made the test fails and says why; it never skips.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use integration_tests::{
    config_file, instance, pinned_venv, report, run_afsmc, scratch, workspace_root,
};
use serde_json::Value;

fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

#[test]
fn the_python_mcap_reader_sees_wall_clock_times_and_every_message_valid_against_its_schema() {
    let python = pinned_venv("mcap-venv", "integration-tests/mcap/requirements.txt");
    let dir = scratch("mcap-reader");
    // A scheduled change, so the operator's channel is there too.
    let config = config_file(
        &dir,
        "[run]\nduration-s = 2.0\n\n[[schedule]]\nat-s = 1.0\nset = { \"controller.k1\" = 4.0 }\n",
    );
    let out = dir.join("run");
    let inst = instance("mcapreader");
    let before = unix_ns();
    let (status, text) = run_afsmc(
        &[
            "run",
            "--mode",
            "inprocess",
            "--config",
            &config,
            "--instance",
            &inst,
            "--out",
            &out.display().to_string(),
        ],
        &inst,
        Duration::from_secs(300),
    );
    let after = unix_ns();
    assert!(status.success(), "{text}");

    let script = workspace_root().join("integration-tests/mcap/read_recording.py");
    let output = Command::new(&python)
        .arg(&script)
        .arg(out.join("recording.mcap"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "the Python reader found invalid messages or failed ({}):\n{stdout}\n{stderr}",
        output.status
    );
    let read: Value = serde_json::from_str(stdout.trim()).expect("the reader prints JSON");
    assert_eq!(read["invalid_count"], 0, "{read}");
    assert_eq!(read["profile"], "afsmc");

    let start = report(&out)["start_unix_ns"].as_u64().unwrap();
    assert!(
        (before..=after).contains(&start),
        "the run started between {before} and {after} ns after the epoch, not at {start}"
    );
    let topics = read["topics"].as_object().unwrap();
    for (topic, schema, messages) in [
        ("/afsmc/state", "afsmc.State", 2001),
        ("/afsmc/control", "afsmc.Control", 2001),
        ("/afsmc/telemetry", "afsmc.Telemetry", 2001),
        ("/operator/events", "afsmc.OperatorEvent", 1),
    ] {
        let t = &topics
            .get(topic)
            .unwrap_or_else(|| panic!("no {topic}: {read}"));
        assert_eq!(t["schema"], schema, "{topic}");
        assert_eq!(t["messages"], messages, "{topic}");
        assert_eq!(t["log_times_increase"], true, "{topic}");
        // Wall clock: the run's start plus the tick time, so within the run's span.
        let first = t["first_log_time"].as_u64().unwrap();
        let last = t["last_log_time"].as_u64().unwrap();
        assert!(first >= start && last >= first, "{topic}: {t}");
        assert!(last <= start + 2_000_000_000, "{topic}: {t}");
    }
    assert_eq!(topics["/afsmc/state"]["first_log_time"], start);
    assert_eq!(
        topics["/operator/events"]["first_log_time"],
        start + 1_000_000_000
    );
}
