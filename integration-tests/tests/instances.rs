//! `afsmc ls` lists this user's running instances, and an operator command given without
//! `--instance` takes the one running instance, refusing with the list when there are
//! several. The test runs its instances under an iceoryx2 root of its own
//! (`XDG_RUNTIME_DIR` set for every process it starts), so the instances of other runs
//! on the machine are not in its list.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::os::unix::fs::PermissionsExt as _;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use integration_tests::{bin, instance, scratch, Guard};

const BOUND: Duration = Duration::from_secs(300);

/// `afsmc <args>` under the root folder `xdg`: (exit code, stdout, stderr).
fn afsmc_in(xdg: &Path, args: &[&str]) -> (i32, String, String) {
    let out = Command::new(bin("afsmc"))
        .args(args)
        .env("XDG_RUNTIME_DIR", xdg)
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).to_string(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

/// A realtime run of `inst` under `xdg`, long enough to be stopped by the test.
fn start_run(xdg: &Path, dir: &Path, inst: &str) -> Guard {
    let out = dir.join(inst).display().to_string();
    let log = std::fs::File::create(dir.join(format!("{inst}.out"))).unwrap();
    let mut command = Command::new(bin("afsmc"));
    command
        .args([
            "run",
            "--duration",
            "300",
            "--instance",
            inst,
            "--out",
            &out,
        ])
        .env("XDG_RUNTIME_DIR", xdg)
        .env("NO_COLOR", "1")
        .stdout(log.try_clone().unwrap())
        .stderr(log);
    Guard::spawn(command, inst)
}

fn wait_for_commands(xdg: &Path, inst: &str) {
    let start = Instant::now();
    while afsmc_in(xdg, &["params", "--instance", inst, "--timeout-s", "5"]).0 != 0 {
        assert!(start.elapsed() < BOUND, "{inst} never served commands");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn afsmc_ls_lists_the_running_instances_and_a_command_without_instance_takes_the_one() {
    let dir = scratch("instances-ls");
    // A short path: iceoryx2's event sockets live under it (a socket path is at most 107
    // bytes).
    let xdg = std::env::temp_dir().join(format!("afsmc-ls-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&xdg);
    std::fs::create_dir_all(&xdg).unwrap();
    std::fs::set_permissions(&xdg, std::fs::Permissions::from_mode(0o700)).unwrap();

    // None running: ls says so; a command without --instance says how to start one.
    let (code, out, _) = afsmc_in(&xdg, &["ls"]);
    assert_eq!(code, 0);
    assert!(out.contains("no instance is running"), "{out}");
    let (code, _, err) = afsmc_in(&xdg, &["params"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("no instance is running"), "{err}");

    let (a, b) = (instance("lsa"), instance("lsb"));
    let mut run_a = start_run(&xdg, &dir, &a);
    let mut run_b = start_run(&xdg, &dir, &b);
    wait_for_commands(&xdg, &a);
    wait_for_commands(&xdg, &b);

    // Both listed, each with its launcher's pid, profile, mode and services.
    let (code, out, err) = afsmc_in(&xdg, &["ls"]);
    assert_eq!(code, 0, "{err}");
    for (inst, guard) in [(&a, &run_a), (&b, &run_b)] {
        let block: String = out
            .split("\n\n")
            .flat_map(str::lines)
            .skip_while(|l| !l.starts_with(inst.as_str()))
            .take_while(|l| l.starts_with(inst.as_str()) || l.starts_with(' '))
            .collect::<Vec<_>>()
            .join("\n");
        assert!(
            block.contains("profile liu")
                && block.contains("mode realtime")
                && block.contains(&format!("launcher {}", guard.pid()))
                && block.contains(&format!("afsmc/{inst}/control")),
            "{inst}:\n{out}"
        );
    }
    // Two running: a command without --instance is refused with the list, exit 2.
    let (code, _, err) = afsmc_in(&xdg, &["params"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains(&a) && err.contains(&b), "{err}");

    // B stopped: A is the one, and a command without --instance reaches it.
    let (code, out, err) = afsmc_in(&xdg, &["stop", "--instance", &b]);
    assert_eq!(code, 0, "{out}{err}");
    assert_eq!(run_b.wait(BOUND).code(), Some(130));
    let (code, out, err) = afsmc_in(&xdg, &["get", "controller.k1"]);
    assert_eq!((code, out.trim()), (0, "controller.k1 = 3"), "{err}");
    let (code, out, err) = afsmc_in(&xdg, &["stop"]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains(&format!("instance {a}")), "{out}");
    assert_eq!(run_a.wait(BOUND).code(), Some(130));
    let (_, out, _) = afsmc_in(&xdg, &["ls"]);
    assert!(out.contains("no instance is running"), "{out}");
    drop((run_a, run_b));
    let _ = std::fs::remove_dir_all(&xdg);
}
