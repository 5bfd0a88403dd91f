//! A failure late in a run keeps what came before: the launcher killed with SIGKILL half
//! way through, and a disk that fills while the run writes (a small tmpfs).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use integration_tests::{bin, instance, scratch, Guard};

const HEADER: &str = "epoch,k,t,x1,x2,xd,e,s,u,u_applied,f_hat,g_hat,h_hat,f,g,flags,x3,x4,x3d";

/// The rows of a telemetry.csv cut anywhere: every whole line after the header, checked
/// to have 19 fields and consecutive k; a last line without its newline is left out.
fn whole_rows(path: &Path) -> Vec<u64> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines: Vec<&str> = text.split_inclusive('\n').collect();
    if lines.last().is_some_and(|l| !l.ends_with('\n')) {
        lines.pop();
    }
    assert_eq!(lines.first().map(|l| l.trim_end()), Some(HEADER));
    let ks: Vec<u64> = lines[1..]
        .iter()
        .map(|line| {
            let fields: Vec<&str> = line.trim_end().split(',').collect();
            assert_eq!(fields.len(), 19, "a whole row has 19 fields: {line:?}");
            for f in [2, 3, 4, 9, 13, 14] {
                let _: f64 = fields[f].parse().expect("a number");
            }
            fields[1].parse().expect("k")
        })
        .collect();
    assert!(
        ks.windows(2).all(|w| w[1] == w[0] + 1),
        "the rows are consecutive ticks"
    );
    ks
}

/// The messages of a recording.mcap that may have been cut: (topic, k) in file order, read
/// with a streaming reader up to where the file stops being whole.
fn mcap_messages(path: &Path) -> (Vec<(String, u64)>, bool) {
    let bytes = std::fs::read(path).unwrap();
    let mut out = Vec::new();
    let mut cut = false;
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        match message {
            Ok(m) => {
                let json: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                out.push((m.channel.topic.clone(), json["k"].as_u64().unwrap()));
            }
            Err(_) => {
                cut = true;
                break;
            }
        }
    }
    (out, cut)
}

fn per_topic(messages: &[(String, u64)], topic: &str) -> Vec<u64> {
    messages
        .iter()
        .filter(|(t, _)| t == topic)
        .map(|(_, k)| *k)
        .collect()
}

#[test]
fn a_killed_launcher_leaves_every_row_up_to_its_last_flush() {
    let name = instance("killed-launcher");
    let dir = scratch("nothing-lost-kill");
    let out = dir.join("run");
    let mut command = Command::new(bin("afsmc"));
    command
        .args([
            "run",
            "--mode",
            "realtime",
            "--duration",
            "60",
            "--instance",
            &name,
        ])
        .arg("--out")
        .arg(&out)
        .env("NO_COLOR", "1")
        .stdout(std::fs::File::create(dir.join("afsmc.out")).unwrap())
        .stderr(std::fs::File::create(dir.join("afsmc.err")).unwrap());
    let guard = Guard::spawn(command, &name);
    // Kill at t = 30 s of the run (as the rows on disk say, not the wall clock: the
    // machine may be slow to start).
    let csv = out.join("telemetry.csv");
    let start = Instant::now();
    loop {
        let lines = std::fs::read(&csv)
            .map(|b| b.iter().filter(|c| **c == b'\n').count())
            .unwrap_or(0);
        if lines > 30_001 {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(600),
            "the run did not reach 30 s within 10 minutes"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    guard.signal(libc::SIGKILL);
    std::thread::sleep(Duration::from_millis(200));
    // The orphaned controller and plant are in the launcher's process group: end them
    // (the guard does not, its own child being gone already).
    // SAFETY: kill(2) on the process group this test started.
    unsafe { libc::kill(-(guard.pid() as i32), libc::SIGKILL) };
    drop(guard);

    let rows = whole_rows(&csv);
    assert!(
        rows.len() >= 29_000,
        "telemetry.csv has {} whole rows; at least 29,000 expected at t = 30 s",
        rows.len()
    );
    assert_eq!(rows[0], 0);

    let (messages, cut) = mcap_messages(&out.join("recording.mcap"));
    assert!(cut, "a killed run's recording has no footer");
    for topic in ["/afsmc/state", "/afsmc/control", "/afsmc/telemetry"] {
        let ks = per_topic(&messages, topic);
        assert!(
            ks.len() >= 29_000,
            "{topic}: {} messages read back; at least 29,000 expected",
            ks.len()
        );
        // The recording holds the same ticks as the CSV, in order, up to its last chunk.
        let n = ks.len().min(rows.len());
        assert_eq!(
            ks[..n],
            rows[..n],
            "{topic}: the same ticks as telemetry.csv"
        );
    }

    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap())
            .expect("report.json is whole JSON");
    assert_eq!(report["schema"], "afsmc-report/4");
    assert_eq!(
        report["complete"], false,
        "a killed run's report is incomplete"
    );
    assert!(report["recorded_ticks"].as_u64().unwrap() > 0);
    assert!(!out.join("report.md").exists());
}

/// A tmpfs of `size` mounted for one test, unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: PathBuf, size: &str) -> Self {
        std::fs::create_dir_all(&dir).unwrap();
        let status = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&dir)
            .status();
        match status {
            Ok(s) if s.success() => Tmpfs(dir),
            other => panic!(
                "the full-disk test mounts a small tmpfs and needs root (or CAP_SYS_ADMIN): \
                 `mount -t tmpfs -o size={size} tmpfs {}` gave {other:?}",
                dir.display()
            ),
        }
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_full_disk_stops_the_run_clearly_and_leaves_valid_files() {
    let dir = scratch("nothing-lost-full-disk");
    let disk = Tmpfs::mount(dir.join("disk"), "3m");
    let out = disk.0.join("run");
    // 60 s in process: about 15 MB of CSV and 11 MB of MCAP, on a 3 MB disk.
    let output = Command::new(bin("afsmc"))
        .args(["run", "--mode", "inprocess", "--duration", "60", "--out"])
        .arg(&out)
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "stderr: {stderr}");
    assert!(
        stderr.contains("No space left on device")
            && stderr.contains("the run stopped because its files could not be written"),
        "the message says the disk is full: {stderr}"
    );

    let rows = whole_rows(&out.join("telemetry.csv"));
    let csv = std::fs::read(out.join("telemetry.csv")).unwrap();
    assert_eq!(
        csv.last(),
        Some(&b'\n'),
        "telemetry.csv ends with a whole line"
    );
    assert!(rows.len() < 60_001, "the disk filled before the end");

    let (messages, _) = mcap_messages(&out.join("recording.mcap"));
    let ks = per_topic(&messages, "/afsmc/state");
    assert!(
        ks.iter().enumerate().all(|(i, k)| *k == i as u64),
        "the recording reads back tick by tick up to where it ends"
    );

    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap())
            .expect("report.json is whole JSON");
    assert_eq!(report["complete"], false);
    for entry in std::fs::read_dir(&out).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        assert!(!name.ends_with(".tmp"), "no temporary file left: {name}");
        if name.ends_with(".png") {
            let png = std::fs::read(&path).unwrap();
            assert!(
                png.len() > 12 && &png[png.len() - 8..png.len() - 4] == b"IEND",
                "{name} is a whole PNG"
            );
        }
    }
    drop(disk);
}

/// The same full disk in lockstep (two processes): with
/// `supervision.safe-state-when-unrecorded = true` the controller is put in its safe state
/// before the run stops, and says from which tick; off (the default) the run stops as it
/// is. Either way: a clear message, exit 1, valid partial files.
#[test]
fn a_full_disk_puts_the_controller_in_its_safe_state_when_the_configuration_asks() {
    let _serial = integration_tests::serial();
    let dir = scratch("nothing-lost-full-disk-safe");
    let disk = Tmpfs::mount(dir.join("disk"), "3m");
    for (asked, name) in [(true, "asked"), (false, "default")] {
        let text = if asked {
            "[run]\nmode = \"lockstep\"\nduration-s = 60.0\n\n[supervision]\n\
             safe-state-when-unrecorded = true\n"
        } else {
            "[run]\nmode = \"lockstep\"\nduration-s = 60.0\n"
        };
        let config = dir.join(format!("{name}.toml"));
        std::fs::write(&config, text).unwrap();
        let out = disk.0.join(name);
        let inst = instance(&format!("fulldisk{name}"));
        let (status, output) = integration_tests::run_afsmc(
            &[
                "run",
                "--config",
                &config.display().to_string(),
                "--instance",
                &inst,
                "--out",
                &out.display().to_string(),
            ],
            &inst,
            Duration::from_secs(600),
        );
        assert_eq!(status.code(), Some(1), "{name}: {output}");
        assert!(
            output.contains("the run stopped because its files could not be written"),
            "{name}: the message says the disk is full: {output}"
        );
        let safe = "the controller holds its safe state (u = controller.safe-u) from tick";
        if asked {
            assert!(output.contains(safe), "{name}: {output}");
        } else {
            assert!(!output.contains("safe state"), "{name}: {output}");
        }
        let rows = whole_rows(&out.join("telemetry.csv"));
        assert!(
            rows.len() < 60_001,
            "{name}: the disk filled before the end"
        );
        let (messages, _) = mcap_messages(&out.join("recording.mcap"));
        let ks = per_topic(&messages, "/afsmc/state");
        assert!(
            ks.iter().enumerate().all(|(i, k)| *k == i as u64),
            "{name}: the recording reads back tick by tick up to where it ends"
        );
        integration_tests::assert_nothing_left(&inst);
        // The next run gets the disk's space back.
        let _ = std::fs::remove_dir_all(&out);
    }
    drop(disk);
}

fn afsmc_in(cwd: &Path, args: &[&str]) -> (Option<i32>, String) {
    let output = Command::new(bin("afsmc"))
        .current_dir(cwd)
        .args(args)
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    (
        output.status.code(),
        String::from_utf8_lossy(&output.stdout).to_string()
            + &String::from_utf8_lossy(&output.stderr),
    )
}

fn report_of(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap()
}

#[test]
fn default_folders_are_unique_and_an_explicit_one_is_never_overwritten() {
    let cwd = scratch("nothing-lost-folders");
    let mut written = Vec::new();
    for c in ["afsmc", "smc", "smc-boundary", "afsmc"] {
        let (code, text) = afsmc_in(
            &cwd,
            &[
                "run",
                "--mode",
                "inprocess",
                "--duration",
                "0.3",
                "--controller",
                c,
            ],
        );
        assert_eq!(code, Some(0), "{text}");
        let line = text.lines().find(|l| l.contains("written to")).unwrap();
        let dir = line.trim().trim_start_matches("written to ").to_string();
        assert!(
            dir.contains(&format!("-{c}-inprocess")),
            "{dir} names the controller"
        );
        assert_eq!(report_of(&cwd.join(&dir))["controller"], c);
        written.push(dir);
    }
    let mut unique = written.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(unique.len(), 4, "four runs, four folders: {written:?}");

    // An explicit --out that holds a run: refused (exit 2, says --force), untouched.
    let (code, _) = afsmc_in(
        &cwd,
        &[
            "run",
            "--mode",
            "lockstep",
            "--duration",
            "0.3",
            "--out",
            "o",
        ],
    );
    assert_eq!(code, Some(0));
    let before = std::fs::read(cwd.join("o/telemetry.csv")).unwrap();
    let (code, text) = afsmc_in(
        &cwd,
        &[
            "run",
            "--mode",
            "inprocess",
            "--duration",
            "0.2",
            "--out",
            "o",
        ],
    );
    assert_eq!(code, Some(2), "{text}");
    assert!(
        text.contains("already holds a run") && text.contains("--force"),
        "{text}"
    );
    assert_eq!(std::fs::read(cwd.join("o/telemetry.csv")).unwrap(), before);
    // --force removes the old files first: no lockstep log is left beside an in-process run.
    let (code, text) = afsmc_in(
        &cwd,
        &[
            "run",
            "--mode",
            "inprocess",
            "--duration",
            "0.2",
            "--out",
            "o",
            "--force",
        ],
    );
    assert_eq!(code, Some(0), "{text}");
    assert!(!cwd.join("o/controller.log").exists());
    assert!(!cwd.join("o/theta.checkpoint").exists());
    assert_eq!(report_of(&cwd.join("o"))["mode"], "inprocess");
    let md = std::fs::read_to_string(cwd.join("o/report.md")).unwrap();
    assert!(
        !md.contains("controller.log"),
        "an in-process report links no daemon log"
    );

    // A bad --out: exit 2.
    std::fs::write(cwd.join("a-file"), "x").unwrap();
    let (code, text) = afsmc_in(
        &cwd,
        &[
            "run",
            "--mode",
            "inprocess",
            "--duration",
            "0.2",
            "--out",
            "a-file",
        ],
    );
    assert_eq!(code, Some(2), "{text}");
}

#[test]
fn theta_resumes_from_a_checkpoint_only_when_asked_and_the_report_says_from_which() {
    let cwd = scratch("nothing-lost-theta");
    let name = instance("theta-resume");
    let lockstep = |out: &str, extra: &[&str]| {
        let mut args = vec![
            "run",
            "--mode",
            "lockstep",
            "--duration",
            "10",
            "--instance",
            &name,
            "--out",
            out,
        ];
        args.extend_from_slice(extra);
        let (code, text) = afsmc_in(&cwd, &args);
        assert_eq!(code, Some(0), "{text}");
        report_of(&cwd.join(out))
    };
    let first = lockstep("a", &[]);
    assert_eq!(first["theta_resumed_from"], serde_json::Value::Null);
    let first_csv = std::fs::read(cwd.join("a/telemetry.csv")).unwrap();
    // The same instance and folder again (--force): θ starts from the profile, not from
    // the checkpoint the first run left there.
    let again = lockstep("a", &["--force"]);
    assert_eq!(again["theta_resumed_from"], serde_json::Value::Null);
    assert_eq!(again["tracking"]["itse_10s"], first["tracking"]["itse_10s"]);
    assert_eq!(
        std::fs::read(cwd.join("a/telemetry.csv")).unwrap(),
        first_csv,
        "the same run again, bit for bit"
    );
    // Asked: from the first run's checkpoint, and the report names it.
    std::fs::copy(cwd.join("a/theta.checkpoint"), cwd.join("saved.checkpoint")).unwrap();
    let resumed = lockstep("b", &["--resume-theta", "saved.checkpoint"]);
    let from = resumed["theta_resumed_from"].as_str().unwrap();
    assert!(from.ends_with("saved.checkpoint"), "{from}");
    assert_ne!(
        resumed["tracking"]["itse_10s"],
        first["tracking"]["itse_10s"]
    );
    let md = std::fs::read_to_string(cwd.join("b/report.md")).unwrap();
    assert!(md.contains("**resumed** from the checkpoint") && md.contains("saved.checkpoint"));
}
