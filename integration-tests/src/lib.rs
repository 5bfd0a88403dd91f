//! Helpers for the end-to-end tests: building the real binaries once, running `afsmc`
//! under a guard that cleans up even when a test fails, and reading what a run wrote.
//!
//! `cargo test --workspace` does not necessarily build the other packages' executables,
//! so the first test that needs them builds them, once, with the same profile.

#![allow(clippy::expect_used, clippy::unwrap_used, clippy::panic)]

use std::collections::BTreeMap;
use std::os::fd::AsRawFd as _;
use std::os::unix::process::CommandExt as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// The folder holding `afsmc`, `afsmc-controller` and `plant-sim`, built once per test binary.
pub fn bin_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let status = Command::new(cargo)
            .current_dir(workspace_root())
            .args([
                "build",
                "--release",
                "-p",
                "afsmc-launcher",
                "-p",
                "afsmc-controller",
                "-p",
                "plant-sim",
                "--bins",
            ])
            .status()
            .expect("cannot run cargo to build the binaries");
        assert!(status.success(), "building the binaries failed");
        let target = std::env::var("CARGO_TARGET_DIR")
            .map_or_else(|_| workspace_root().join("target"), PathBuf::from);
        target.join("release")
    })
}

/// A path to one of the binaries.
pub fn bin(name: &str) -> PathBuf {
    bin_dir().join(name)
}

/// An instance name unique to this test and process.
pub fn instance(test: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    let short: String = test
        .chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .take(24)
        .collect();
    format!("t-{short}-{}-{nanos}", std::process::id())
}

/// A scratch folder under target/ for one test, removed when the guard drops.
pub fn scratch(name: &str) -> PathBuf {
    let dir = workspace_root().join("target").join("test-runs").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch folder");
    dir
}

/// A process group started by a test: killed, with its children, when dropped, and the
/// iceoryx2 resources of its instance removed, even when an assertion failed.
#[derive(Debug)]
pub struct Guard {
    child: Option<Child>,
    instance: String,
}

impl Guard {
    /// Starts `command` in a new process group for `instance`.
    pub fn spawn(mut command: Command, instance: &str) -> Guard {
        command.process_group(0).stdin(Stdio::null());
        let child = command.spawn().expect("cannot start the process");
        Guard {
            child: Some(child),
            instance: instance.into(),
        }
    }

    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    /// Waits for the exit, at most `limit` (a bound against hangs, not a timing check).
    pub fn wait(&mut self, limit: Duration) -> ExitStatus {
        let start = Instant::now();
        let child = self.child.as_mut().expect("running");
        loop {
            if let Some(status) = child.try_wait().expect("wait") {
                return status;
            }
            assert!(
                start.elapsed() < limit,
                "the process did not end within {limit:?}"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// The exit status if the process has ended, without waiting.
    pub fn try_wait(&mut self) -> Option<ExitStatus> {
        self.child
            .as_mut()
            .and_then(|c| c.try_wait().ok().flatten())
    }

    /// Sends `signal` to the process (not its group).
    pub fn signal(&self, signal: i32) {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(self.pid() as i32, signal) };
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            if child.try_wait().ok().flatten().is_none() {
                // SAFETY: kill(2) on the process group the child leads.
                unsafe { libc::kill(-(child.id() as i32), libc::SIGKILL) };
                let _ = child.wait();
            }
        }
        std::thread::sleep(Duration::from_millis(20));
        afsmc_common::iox::remove_dead_nodes();
        let _ = &self.instance;
    }
}

/// Runs `afsmc` with `args` to completion (bounded by `limit`); returns the exit status
/// and the combined output.
pub fn run_afsmc(args: &[&str], instance: &str, limit: Duration) -> (ExitStatus, String) {
    let log = std::env::temp_dir().join(format!("{instance}.out"));
    let file = std::fs::File::create(&log).expect("log file");
    let mut command = Command::new(bin("afsmc"));
    command
        .args(args)
        .env("NO_COLOR", "1")
        .stdout(file.try_clone().expect("log"))
        .stderr(file);
    let mut guard = Guard::spawn(command, instance);
    let status = guard.wait(limit);
    drop(guard);
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    let _ = std::fs::remove_file(&log);
    (status, text)
}

/// `afsmc tune` on `base` (a TOML file) with `flags`; the profile written (its "Found by"
/// line left out, as it names the command) and the output. Fails unless it exited 0.
pub fn tune(
    dir: &Path,
    name: &str,
    base: &str,
    flags: &[&str],
    limit: Duration,
) -> (String, String) {
    let cfg = dir.join(format!("{name}-base.toml"));
    std::fs::write(&cfg, base).unwrap();
    let out = dir.join(format!("{name}.toml"));
    let inst = instance(name);
    let (cfg, out_text) = (cfg.display().to_string(), out.display().to_string());
    let mut args = vec!["tune", "--config", &cfg, "--out", &out_text];
    args.extend_from_slice(flags);
    let (status, text) = run_afsmc(&args, &inst, limit);
    assert!(status.success(), "afsmc {args:?} failed: {status}\n{text}");
    let profile = std::fs::read_to_string(&out).unwrap();
    let profile = profile
        .lines()
        .filter(|l| !l.starts_with("# Found by:"))
        .collect::<Vec<_>>()
        .join("\n");
    (profile, text)
}

/// The number of `--instance PREFIX` runs the tuner started: the evaluations times the
/// scenarios.
pub fn tune_runs(output: &str, scenarios: usize) -> usize {
    let evaluations: usize = output
        .lines()
        .find_map(|l| {
            l.split_once(" evaluations in ")
                .map(|(n, _)| n.trim().to_string())
        })
        .and_then(|n| n.rsplit(' ').next().and_then(|n| n.parse().ok()))
        .unwrap_or_else(|| panic!("no \"N evaluations in\" line:\n{output}"));
    evaluations * scenarios
}

/// Nothing of the runs `prefix-1` … `prefix-runs` is left: no iceoryx2 service or node, no
/// temporary folder.
pub fn assert_tune_left_nothing(prefix: &str, runs: usize) {
    for n in 1..=runs + 1 {
        assert_nothing_left(&format!("{prefix}-{n}"));
    }
    let left: Vec<String> = std::fs::read_dir(std::env::temp_dir())
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&format!("afsmc-{prefix}-")))
        .collect();
    assert!(left.is_empty(), "temporary folders left behind: {left:?}");
}

/// Asserts that nothing of `instance` is left in iceoryx2 (services, nodes).
pub fn assert_nothing_left(instance: &str) {
    let left = afsmc_common::iox::instance_resources(instance);
    assert!(left.is_empty(), "instance {instance} left behind: {left:?}");
}

/// Reads `report.json`.
pub fn report(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("report.json")).expect("report.json");
    serde_json::from_str(&text).expect("report.json is JSON")
}

/// Reads `telemetry.csv` as its lines (header first).
pub fn telemetry_lines(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("telemetry.csv"))
        .expect("telemetry.csv")
        .lines()
        .map(str::to_owned)
        .collect()
}

/// One CSV line as column name → text.
pub fn columns(header: &str, line: &str) -> BTreeMap<String, String> {
    header
        .split(',')
        .map(str::to_owned)
        .zip(line.split(',').map(str::to_owned))
        .collect()
}

/// The child processes of `pid` with their command names (`/proc/<pid>/comm`, at most
/// 15 characters: `afsmc-controlle`, `plant-sim`).
pub fn children_of(pid: u32) -> Vec<(u32, String)> {
    let path = format!("/proc/{pid}/task/{pid}/children");
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|p| p.parse::<u32>().ok())
        .map(|p| {
            (
                p,
                std::fs::read_to_string(format!("/proc/{p}/comm"))
                    .unwrap_or_default()
                    .trim()
                    .to_string(),
            )
        })
        .collect()
}

/// Waits (at most `limit`) until `pid` has a child whose command starts with `name`.
pub fn wait_for_child(pid: u32, name: &str, limit: Duration) -> u32 {
    wait_for_new_child(pid, name, 0, limit)
}

/// Like [`wait_for_child`], for a child other than `old` (a restarted one).
pub fn wait_for_new_child(pid: u32, name: &str, old: u32, limit: Duration) -> u32 {
    let start = Instant::now();
    loop {
        let alive = |p: u32| {
            std::fs::read_to_string(format!("/proc/{p}/stat"))
                .map(|s| !s.contains(") Z "))
                .unwrap_or(false)
        };
        if let Some((p, _)) = children_of(pid).into_iter().find(|(p, c)| {
            // The kernel keeps 15 characters of a command name; a child between fork and
            // exec still carries its parent's name ("afsmc"), which must not match.
            *p != old && alive(*p) && (c == name || (c.len() >= 15 && name.starts_with(c.as_str())))
        }) {
            return p;
        }
        assert!(
            start.elapsed() < limit,
            "no child {name} of {pid} within {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Starts `afsmc` with `args` under a guard, its output going to a file; returns the
/// guard and the output file.
pub fn start_afsmc(args: &[&str], instance: &str) -> (Guard, PathBuf) {
    let log = std::env::temp_dir().join(format!("{instance}.out"));
    let file = std::fs::File::create(&log).expect("log file");
    let mut command = Command::new(bin("afsmc"));
    command
        .args(args)
        .env("NO_COLOR", "1")
        .stdout(file.try_clone().expect("log"))
        .stderr(file);
    (Guard::spawn(command, instance), log)
}

/// Writes a configuration file for a test and returns its path as text.
pub fn config_file(dir: &Path, text: &str) -> String {
    let path = dir.join("test.toml");
    std::fs::write(&path, text).expect("config file");
    path.display().to_string()
}

/// Starts `afsmc-controller` alone for `instance` in `mode` with the default configuration,
/// its log in `dir` (controller.log, controller.err), under a guard.
/// Waits (at most `bound`) until a controller has attached to `port`'s instance: its state
/// subscriber, its control publisher and its state-event listener are there.
pub fn wait_for_controller_of(port: &afsmc_common::plant_port::PlantPort, bound: Duration) {
    let start = Instant::now();
    while !(port.peers().state_subscriber
        && port.peers().control_publisher
        && port.peers().state_listener)
    {
        assert!(start.elapsed() < bound, "the controller did not connect");
        std::thread::sleep(Duration::from_millis(5));
    }
}

pub fn start_controller(dir: &Path, instance: &str, mode: afsmc_config::Mode) -> Guard {
    let mut config = afsmc_config::Config::default();
    config.run.mode = mode;
    let mut command = Command::new(bin("afsmc-controller"));
    command
        .args([
            "--config",
            &config_file(dir, &config.to_toml()),
            "--instance",
            instance,
        ])
        .stdout(std::fs::File::create(dir.join("controller.log")).expect("log file"))
        .stderr(std::fs::File::create(dir.join("controller.err")).expect("log file"));
    Guard::spawn(command, instance)
}

/// The interpreter of the Python environment `target/<name>`, with the pinned
/// `requirements` (a path from the workspace root) installed. Made once per build tree: a
/// lock file `target/<name>.lock` keeps parallel test processes from racing, and a copy of
/// the requirements inside says it is complete and current. When it cannot be made the
/// caller's tests fail and say why; they never skip.
pub fn pinned_venv(name: &str, requirements: &str) -> PathBuf {
    let target = workspace_root().join("target");
    let venv = target.join(name);
    let requirements = workspace_root().join(requirements);
    let wanted = std::fs::read_to_string(&requirements).expect("the requirements file");
    std::fs::create_dir_all(&target).unwrap();
    let lock = std::fs::File::create(target.join(format!("{name}.lock"))).unwrap();
    // SAFETY: flock(2) on a descriptor owned by `lock`; closing it releases the lock.
    let locked = unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX) };
    assert_eq!(locked, 0, "cannot lock target/{name}.lock");
    let marker = venv.join("afsmc-requirements.txt");
    let python = venv.join("bin").join("python3");
    if std::fs::read_to_string(&marker).ok() != Some(wanted.clone()) || !python.is_file() {
        make_venv(name, &venv, &requirements);
        std::fs::write(&marker, &wanted).unwrap();
    }
    drop(lock);
    python
}

fn make_venv(name: &str, venv: &Path, requirements: &Path) {
    let base = std::env::var("AFSMC_PYTHON").unwrap_or_else(|_| "python3".into());
    let _ = std::fs::remove_dir_all(venv);
    let step = |what: &str, command: &mut Command| {
        let out = command.output().unwrap_or_else(|e| {
            panic!(
                "these tests need Python 3.11 or newer to make target/{name}: cannot run \
                 {command:?} ({what}): {e}; install python3 with its venv module, or set \
                 AFSMC_PYTHON to an interpreter"
            )
        });
        assert!(
            out.status.success(),
            "these tests cannot make their Python environment target/{name}: {what} \
             failed ({}):\n{}{}",
            out.status,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    };
    step(
        "Python 3.11 or newer is needed (tomllib); this one is",
        Command::new(&base).args([
            "-c",
            "import sys; print(sys.version); sys.exit(sys.version_info < (3, 11))",
        ]),
    );
    step(
        "python3 -m venv (on Debian/Ubuntu: apt install python3-venv)",
        Command::new(&base).args(["-m", "venv"]).arg(venv),
    );
    step(
        &format!(
            "pip install -r {} (wheels from PyPI)",
            requirements.display()
        ),
        Command::new(venv.join("bin").join("python3"))
            .args(["-m", "pip", "install", "--disable-pip-version-check"])
            .args(["--no-input", "--only-binary", ":all:", "-r"])
            .arg(requirements),
    );
}

/// One numeric column of telemetry.csv's `lines` (header first), one value per tick (NaN
/// where the cell is empty).
pub fn column(lines: &[String], name: &str) -> Vec<f64> {
    let index = lines[0]
        .split(',')
        .position(|c| c == name)
        .unwrap_or_else(|| panic!("telemetry.csv has no column {name}"));
    lines[1..]
        .iter()
        .map(|line| {
            let cell = line.split(',').nth(index).unwrap();
            if cell.is_empty() {
                f64::NAN
            } else {
                cell.parse().unwrap()
            }
        })
        .collect()
}

/// One run at a time within a test binary: realtime runs must not share the CPUs with
/// each other.
pub fn serial() -> MutexGuard<'static, ()> {
    static SERIAL: Mutex<()> = Mutex::new(());
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}
