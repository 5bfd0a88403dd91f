//! `afsmc watch` in a real terminal: tmux runs it beside a realtime run of the real
//! binaries, and its screen is read back with `capture-pane`. It shows the instance's
//! figures live, the very figures the run records; it says when the run has ended; and it
//! says clearly when no such instance runs.
//!
//! tmux is needed (Debian package `tmux`); without it the test fails and says so, it
//! never skips.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use afsmc_common::iox;
use afsmc_common::wire::ServiceNames;
use integration_tests::{
    assert_nothing_left, bin, columns, instance, report, run_afsmc, scratch, start_afsmc,
    telemetry_lines,
};

/// A bound against hangs, not a timing check.
const BOUND: Duration = Duration::from_secs(120);

/// The terminal the watcher draws into.
const COLS: u16 = 120;
const ROWS: u16 = 40;

/// What the pane's shell prints when the program has exited, before its status.
const EXITED: &str = "[exited with status ";

/// A tmux server of this test alone (its own socket), killed with what runs in it when
/// dropped, even when an assertion failed.
struct Tmux {
    socket: PathBuf,
    session: String,
}

impl Tmux {
    fn command(socket: &Path) -> Command {
        let mut c = Command::new("tmux");
        // -u: the pane's text is UTF-8 (ĝ, µs, the braille of the charts) whatever the
        // locale of the machine running the test.
        c.arg("-u").arg("-S").arg(socket).env("LANG", "C.UTF-8");
        c
    }

    fn run(&self, args: &[&str]) -> Output {
        let out = Self::command(&self.socket)
            .args(args)
            .output()
            .expect("cannot run tmux");
        assert!(
            out.status.success(),
            "tmux {args:?} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        out
    }

    /// Starts `program args` in a detached session of COLS × ROWS; the pane stays after
    /// the program exits, so its last words can be read.
    fn start(socket: PathBuf, session: &str, program: &Path, args: &[&str]) -> Tmux {
        let available = Command::new("tmux").arg("-V").output();
        assert!(
            available.is_ok_and(|o| o.status.success()),
            "this test needs tmux to give `afsmc watch` a real terminal: install it \
             (Debian: apt-get install tmux); CI's .ci/run must provide it"
        );
        let _ = std::fs::remove_file(&socket);
        let tmux = Tmux {
            socket,
            session: session.into(),
        };
        let mut shell = shell_quote(&program.display().to_string());
        for a in args {
            shell.push(' ');
            shell.push_str(&shell_quote(a));
        }
        tmux.run(&[
            "new-session",
            "-d",
            "-s",
            session,
            "-x",
            &COLS.to_string(),
            "-y",
            &ROWS.to_string(),
            // The program starts once remain-on-exit is set (below); the shell says how it
            // exited, which the pane keeps.
            &format!("sleep 0.3; {shell}; echo \"{EXITED}$?]\""),
        ]);
        tmux.run(&["set-option", "-t", session, "remain-on-exit", "on"]);
        tmux
    }

    /// The screen as text, one line per row, with the lines that scrolled off it (a
    /// message printed just before the program ended may scroll into the history).
    fn capture(&self) -> String {
        let out = self.run(&["capture-pane", "-p", "-S", "-", "-t", &self.session]);
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// Waits until the program has exited; returns its exit status and the screen.
    fn wait_for_exit(&self) -> (i32, String) {
        let screen = self.wait_for("the program's exit", |s| s.contains(EXITED));
        let status = number_after(&screen, EXITED)
            .map(|v| v as i32)
            .unwrap_or_else(|| panic!("no exit status on screen:\n{screen}"));
        (status, screen)
    }

    /// Captures until `done` holds for the screen (at most BOUND); returns that screen.
    fn wait_for(&self, what: &str, done: impl Fn(&str) -> bool) -> String {
        let start = Instant::now();
        loop {
            let screen = self.capture();
            if done(&screen) {
                return screen;
            }
            assert!(
                start.elapsed() < BOUND,
                "the watcher's screen never showed {what}; it shows:\n{screen}"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    fn send_keys(&self, keys: &str) {
        self.run(&["send-keys", "-t", &self.session, keys]);
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = Self::command(&self.socket).arg("kill-server").output();
        let _ = std::fs::remove_file(&self.socket);
    }
}

fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// The number after `label` on the screen (`tick 1234`, `ĝ 0.250`): the first place
/// where a number follows it (a label may also stand in a title).
fn number_after(screen: &str, label: &str) -> Option<f64> {
    screen.match_indices(label).find_map(|(at, _)| {
        screen[at + label.len()..]
            .split_whitespace()
            .next()?
            .trim_end_matches([',', ']'])
            .parse()
            .ok()
    })
}

/// Waits until the instance's processes and its plant telemetry service are up, so the
/// watcher finds it at its first look.
fn wait_until_running(inst: &str) {
    let telemetry = format!("service {}", ServiceNames::new(inst).plant_telemetry);
    let start = Instant::now();
    loop {
        let resources = iox::instance_resources(inst);
        if resources.contains(&telemetry) && resources.iter().any(|r| r.starts_with("live node")) {
            return;
        }
        assert!(
            start.elapsed() < BOUND,
            "instance {inst} never came up: {resources:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Whether `shown` is `value` as the watcher prints it: 3 decimals, or 4 significant
/// digits below 0.01 and from 10⁴ on.
fn shown_as(shown: f64, value: f64) -> bool {
    let scientific = value != 0.0 && (value.abs() < 1e-2 || value.abs() >= 1e4);
    let tolerance = if scientific { 1e-3 * value.abs() } else { 1e-3 };
    (shown - value).abs() <= tolerance
}

#[test]
fn watch_shows_a_realtime_instance_live_and_says_when_it_has_ended() {
    let name = "watch-live";
    let dir = scratch(name);
    let inst = instance(name);
    let out = dir.join("run");
    let out_s = out.display().to_string();
    let (mut run, _log) = start_afsmc(
        &[
            "run",
            "--mode",
            "realtime",
            "--duration",
            "15",
            "--instance",
            &inst,
            "--out",
            &out_s,
        ],
        &inst,
    );
    wait_until_running(&inst);
    let tmux = Tmux::start(
        std::env::temp_dir().join(format!("{inst}.tmux")),
        "watch",
        &bin("afsmc"),
        &[
            "watch",
            "--instance",
            &inst,
            "--window",
            "5",
            "--refresh",
            "5",
        ],
    );

    // Live: the instance's name, its charts and numbers, and a tick that moves on. The
    // plant's rows and the controller's arrive on two services; the numbers line shows
    // ĝ as "—" until the first controller row since attaching has come in.
    let live = tmux.wait_for("LIVE with the first seconds of both telemetries", |s| {
        s.contains("LIVE")
            && number_after(s, "\ntick ").is_some_and(|k| k >= 200.0)
            && number_after(s, "ĝ ").is_some()
    });
    for needle in [
        &format!("afsmc watch — instance {inst}"),
        "tracking: x1 against xd",
        "x1 (rad)",
        "xd (rad)",
        "control input u",
        "u (N)",
        "t (s)",
        "round trip (µs)     p50",
        "tick lateness (µs)  p50",
        "deadline misses ",
        "safe-state entries ",
    ] {
        assert!(
            live.contains(needle),
            "{needle:?} is not on screen:\n{live}"
        );
    }
    let g_hat =
        number_after(&live, "ĝ ").unwrap_or_else(|| panic!("ĝ is not a number on screen:\n{live}"));
    assert!(g_hat > 0.0, "ĝ {g_hat} on screen:\n{live}");
    assert!(
        number_after(&live, "round trip (µs)     p50").is_some_and(|v| v > 0.0),
        "a round-trip median on screen:\n{live}"
    );
    let first_tick = number_after(&live, "\ntick ").unwrap();
    tmux.wait_for("a later tick", |s| {
        number_after(s, "\ntick ").is_some_and(|k| k > first_tick)
    });
    std::fs::write(dir.join("watch-live.txt"), &live).unwrap();

    // The operator at work from the live view: `s` opens the prompt, the line goes to
    // the controller as `afsmc set` would send it, and the change shows as it took effect.
    tmux.send_keys("s");
    tmux.wait_for("the set prompt", |s| s.contains("set> "));
    tmux.send_keys("controller.k1=4.5");
    tmux.send_keys("Enter");
    let changed = tmux.wait_for("the change, at its tick", |s| {
        s.contains("controller.k1 3 → 4.5, by pid")
    });
    let changed_at = number_after(&changed, "set controller.k1=4.5: instance")
        .or_else(|| {
            let at = changed.find("controller.k1 3 → 4.5")?;
            let line_start = changed[..at].rfind('\n').map_or(0, |i| i + 1);
            number_after(&changed[line_start..], "tick ")
        })
        .unwrap_or_else(|| panic!("no tick for the change on screen:\n{changed}"));
    std::fs::write(dir.join("watch-set.txt"), &changed).unwrap();

    // The run goes on undisturbed to its end, and the watcher says it has ended.
    let status = run.wait(BOUND);
    assert!(status.success(), "the watched run failed: {status}");
    let ended = tmux.wait_for("ENDED", |s| s.contains("ENDED:"));
    std::fs::write(dir.join("watch-ended.txt"), &ended).unwrap();
    // The change is the run's own: its report has it at the tick the view showed.
    let r = integration_tests::report(&out);
    let events = r["operator"]["events"].as_array().unwrap();
    assert_eq!(events.len(), 1, "{}", r["operator"]);
    assert_eq!(events[0]["key"], "controller.k1");
    assert_eq!(events[0]["new"], 4.5);
    assert_eq!(
        events[0]["tick"].as_f64(),
        Some(changed_at),
        "{}",
        r["operator"]
    );

    // What it shows at the end are the run's own last figures, as telemetry.csv has them.
    let lines = telemetry_lines(&out);
    let k_last: f64 = columns(&lines[0], lines.last().unwrap())["k"]
        .parse()
        .unwrap();
    // The controller's last answer (a realtime run's last tick may have gone unanswered).
    let last = lines[1..]
        .iter()
        .rev()
        .map(|l| columns(&lines[0], l))
        .find(|c| !c["g_hat"].is_empty())
        .expect("the controller answered some tick");
    let g_last: f64 = last["g_hat"].parse().unwrap();
    let e_last: f64 = last["e"].parse().unwrap();
    assert_eq!(
        number_after(&ended, "\ntick "),
        Some(k_last),
        "the last tick shown is the run's last:\n{ended}"
    );
    let g_shown = number_after(&ended, "ĝ ")
        .unwrap_or_else(|| panic!("ĝ is not a number on screen:\n{ended}"));
    assert!(
        shown_as(g_shown, g_last),
        "ĝ shown {g_shown}, last ĝ of the run {g_last}:\n{ended}"
    );
    let e_shown = number_after(&ended, "e = xd − x1 ")
        .unwrap_or_else(|| panic!("e is not a number on screen:\n{ended}"));
    assert!(
        shown_as(e_shown, e_last),
        "e shown {e_shown}, last e of the run {e_last}:\n{ended}"
    );
    // The watched run wrote all it writes unwatched.
    for file in [
        "report.json",
        "report.md",
        "recording.mcap",
        "tracking.png",
        "control.png",
        "estimates.png",
        "sliding.png",
    ] {
        assert!(out.join(file).is_file(), "the run wrote no {file}");
    }
    let r = report(&out);
    assert_eq!(r["mode"], "realtime");
    assert_eq!(r["interrupted"], false);
    for (label, key) in [
        ("deadline misses ", &r["timing"]["deadline_misses"]),
        ("safe-state entries ", &r["faults"]["safe_state_entries"]),
    ] {
        assert_eq!(
            number_after(&ended, label),
            key.as_f64(),
            "{label}as the report counts them:\n{ended}"
        );
    }

    // q leaves; the watcher says what it saw, and exits 0.
    tmux.send_keys("q");
    let summary = tmux.wait_for("the summary line", |s| s.contains("afsmc watch: instance"));
    assert!(
        summary.contains(&format!("afsmc watch: instance {inst}: ")) && summary.contains("ended:"),
        "{summary}"
    );
    let (status, _) = tmux.wait_for_exit();
    assert_eq!(status, 0, "{summary}");
    drop(tmux);
    drop(run);
    assert_nothing_left(&inst);

    // Attached again after the end: it says the instance is not running.
    let (status, text) = run_afsmc(&["watch", "--instance", &inst], &inst, BOUND);
    assert_eq!(status.code(), Some(1), "{text}");
    assert!(
        text.contains(&format!("no instance named \"{inst}\" is running")),
        "{text}"
    );
}

#[test]
fn watch_says_clearly_when_the_instance_is_not_there() {
    let name = "watch-missing";
    let inst = instance(name);
    let dir = scratch(name);
    // In a terminal, as a person would run it.
    let tmux = Tmux::start(
        std::env::temp_dir().join(format!("{inst}.tmux")),
        "missing",
        &bin("afsmc"),
        &["watch", "--instance", &inst],
    );
    let screen = tmux.wait_for("the error", |s| s.contains("afsmc:"));
    std::fs::write(dir.join("watch-missing.txt"), &screen).unwrap();
    assert!(
        screen.contains(&format!("afsmc: no instance named \"{inst}\" is running")),
        "{screen}"
    );
    let (status, _) = tmux.wait_for_exit();
    assert_eq!(status, 1, "exit code 1: {screen}");
    drop(tmux);
    assert_nothing_left(&inst);
}
