//! `recording.mcap` read back with the `mcap` crate: every tick of every channel is
//! there, in order, and each message says which tick it is.

// The helpers are test code too (clippy's allow-unwrap-in-tests covers only #[test] fns).
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Command;
use std::sync::atomic::AtomicBool;

use afsmc_config::{Config, Scenario};
use afsmc_launcher::recording::{write_mcap, TOPICS};
use afsmc_launcher::{run_inprocess, Row};

/// A run's start on the wall clock: 2025-12-16 06:00:00 UTC.
const START: u64 = 1_765_864_800_000_000_000;

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("recording-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn short_run(seconds: f64) -> (Config, Vec<Row>) {
    let mut config = Config::layered(Some("liu"), None).unwrap();
    config.apply_scenario(Scenario::Nominal);
    config.run.duration_s = seconds;
    config.validate().unwrap();
    let outcome = run_inprocess(&config, &AtomicBool::new(false)).unwrap();
    (config, outcome.rows)
}

/// Per topic: (sequence, log time, the message's JSON) in file order.
type Messages = BTreeMap<String, Vec<(u32, u64, serde_json::Value)>>;

fn read_back(path: &std::path::Path) -> Messages {
    let bytes = std::fs::read(path).unwrap();
    let mut by_topic = Messages::new();
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        assert_eq!(message.channel.message_encoding, "json");
        let schema = message.channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "jsonschema");
        let _: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
        assert_eq!(message.log_time, message.publish_time);
        by_topic
            .entry(message.channel.topic.clone())
            .or_default()
            .push((
                message.sequence,
                message.log_time,
                serde_json::from_slice(&message.data).unwrap(),
            ));
    }
    by_topic
}

#[test]
fn the_recording_has_every_tick_of_every_channel_in_order() {
    let (config, rows) = short_run(0.5);
    assert_eq!(rows.len(), 501);
    let path = scratch("every-tick").join("recording.mcap");
    let summary = write_mcap(&path, &config, &rows, START).unwrap();
    assert_eq!(summary.messages_per_channel, 501);

    let by_topic = read_back(&path);
    assert_eq!(
        by_topic.keys().map(String::as_str).collect::<Vec<_>>(),
        {
            let mut t = TOPICS.to_vec();
            t.sort();
            t
        },
        "exactly the three channels"
    );
    for topic in TOPICS {
        let messages = &by_topic[topic];
        assert_eq!(messages.len(), rows.len(), "{topic}: one message per tick");
        for (row, (sequence, log_time, json)) in rows.iter().zip(messages) {
            assert_eq!(
                u64::from(*sequence),
                row.k,
                "{topic}: sequence is k, in order"
            );
            assert_eq!(json["k"], row.k, "{topic}: the message is tick k's");
            assert_eq!(
                *log_time,
                START + (row.t * 1e9).round() as u64,
                "{topic}: log time is the run's start on the wall clock plus t"
            );
            assert_eq!(json["t"].as_f64(), Some(row.t), "{topic}");
        }
    }
    // The values are the telemetry's, bit for bit (JSON numbers round-trip an f64).
    let last = rows.last().unwrap();
    let (_, _, state) = by_topic["/afsmc/state"].last().unwrap();
    assert_eq!(state["x1"].as_f64(), Some(last.x1));
    let (_, _, control) = by_topic["/afsmc/control"].last().unwrap();
    assert_eq!(control["u"].as_f64(), last.controller.map(|c| c.u));
    assert_eq!(control["u_applied"].as_f64(), Some(last.u_applied));
    let (_, _, telemetry) = by_topic["/afsmc/telemetry"].last().unwrap();
    assert_eq!(
        telemetry["g_hat"].as_f64(),
        last.controller.map(|c| c.g_hat)
    );
    assert_eq!(telemetry["g"].as_f64(), Some(last.g));

    // The summary agrees, and the run's configuration travels with the file.
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let stats = summary.stats.unwrap();
    assert_eq!(stats.message_count, 3 * 501);
    assert_eq!(stats.channel_count, 3);
    assert_eq!(summary.metadata_indexes.len(), 1);
    let metadata = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
    assert_eq!(metadata.metadata["controller"], "afsmc");
    assert!(metadata.metadata["config.toml"].contains("period-ns"));
}

/// The text of `key`'s value in a flat JSON object as the writer wrote it (a number,
/// `null`, `true`), so a number compares exactly, parsed by Rust, not by a JSON reader.
fn raw_field<'a>(json: &'a str, key: &str) -> &'a str {
    let needle = format!("\"{key}\":");
    let at = json
        .find(&needle)
        .unwrap_or_else(|| panic!("no {key} in {json}"))
        + needle.len();
    let rest = &json[at..];
    &rest[..rest.find([',', '}']).unwrap()]
}

/// Whether the recording's text and the CSV's text are the same value: the same f64 bit
/// for bit, or null where the CSV cell is empty (a tick the controller did not answer).
fn same_value(recorded: &str, csv: &str) -> bool {
    if csv.is_empty() {
        return recorded == "null";
    }
    recorded.parse::<f64>().map(f64::to_bits) == csv.parse::<f64>().map(f64::to_bits)
}

#[test]
fn the_recording_in_a_run_folder_has_every_row_of_its_telemetry_on_every_channel() {
    // The real command, as a user runs it; the recording is what it leaves.
    let dir = scratch("run-folder");
    let output = Command::new(env!("CARGO_BIN_EXE_afsmc"))
        .args(["run", "--mode", "inprocess", "--duration", "2", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "afsmc run failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    let csv = std::fs::read_to_string(dir.join("telemetry.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let rows: Vec<BTreeMap<&str, &str>> = lines
        .map(|l| header.iter().copied().zip(l.split(',')).collect())
        .collect();
    // Ticks k = 0..N: N + 1 rows.
    assert_eq!(report["ticks"], 2001);
    assert_eq!(report["configured_ticks"], 2001);
    assert_eq!(rows.len(), 2001);

    // Every channel's messages, in file order, as the writer wrote them.
    let bytes = std::fs::read(dir.join("recording.mcap")).unwrap();
    let mut by_topic: BTreeMap<String, Vec<(u32, u64, String)>> = BTreeMap::new();
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        by_topic
            .entry(message.channel.topic.clone())
            .or_default()
            .push((
                message.sequence,
                message.log_time,
                String::from_utf8(message.data.into_owned()).unwrap(),
            ));
    }
    assert_eq!(
        by_topic.keys().map(String::as_str).collect::<Vec<_>>(),
        ["/afsmc/control", "/afsmc/state", "/afsmc/telemetry"]
    );
    let fields: [(&str, &[&str]); 3] = [
        ("/afsmc/state", &["t", "x1", "x2", "xd", "e"]),
        ("/afsmc/control", &["t", "u", "u_applied"]),
        (
            "/afsmc/telemetry",
            &["t", "s", "f_hat", "g_hat", "h_hat", "f", "g", "flags"],
        ),
    ];
    for (topic, columns) in fields {
        let messages = &by_topic[topic];
        assert_eq!(messages.len(), rows.len(), "{topic}: one message per tick");
        assert!(
            messages.windows(2).all(|w| w[1].1 > w[0].1),
            "{topic}: log times increase"
        );
        for (i, (row, (sequence, _, json))) in rows.iter().zip(messages).enumerate() {
            assert_eq!(
                u64::from(*sequence),
                i as u64,
                "{topic}: message {i} is tick {i}"
            );
            assert_eq!(raw_field(json, "k"), row["k"], "{topic}, tick {i}");
            assert_eq!(raw_field(json, "epoch"), row["epoch"], "{topic}, tick {i}");
            for column in columns {
                assert!(
                    same_value(raw_field(json, column), row[column]),
                    "{topic}, tick {i}: {column} is {} in the recording, {} in telemetry.csv",
                    raw_field(json, column),
                    row[column]
                );
            }
        }
    }
}

#[test]
fn a_tick_without_an_answer_and_a_plant_restart_stay_in_the_recording() {
    let (config, mut rows) = short_run(0.01);
    rows[3].controller = None;
    // A second plant epoch: t starts from 0 again, the log time carries on.
    let restart: Vec<Row> = rows.iter().map(|r| Row { epoch: 1, ..*r }).collect();
    rows.extend(restart);
    let path = scratch("restart").join("recording.mcap");
    write_mcap(&path, &config, &rows, START).unwrap();
    let by_topic = read_back(&path);
    for topic in TOPICS {
        let messages = &by_topic[topic];
        assert_eq!(messages.len(), rows.len(), "{topic}");
        assert!(
            messages.windows(2).all(|w| w[1].1 > w[0].1),
            "{topic}: log times increase across the restart"
        );
        let epochs: Vec<u64> = messages
            .iter()
            .map(|m| m.2["epoch"].as_u64().unwrap())
            .collect();
        assert_eq!(epochs.iter().filter(|e| **e == 1).count(), rows.len() / 2);
    }
    let (_, _, control) = &by_topic["/afsmc/control"][3];
    assert!(control["u"].is_null());
    assert_eq!(control["answered"], false);
}
