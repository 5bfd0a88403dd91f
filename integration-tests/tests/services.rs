//! The daemon and a plant run without the launcher: `afsmc-controller` and `plant-sim`
//! started by hand as two services, as the README shows, with `afsmc watch` attaching
//! later. Without `timing.wait-for-telemetry-subscriber` the plant does not wait for a
//! launcher.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::Command;
use std::time::Duration;

use integration_tests::{bin, instance, scratch, Guard};

#[test]
fn the_controller_and_the_plant_run_by_hand_and_watch_attaches_later() {
    let dir = scratch("services-by-hand");
    let inst = instance("services-by-hand");
    // A complete configuration, as `afsmc config print` gives it, 8 s of realtime.
    let printed = Command::new(bin("afsmc"))
        .args(["config", "print", "--profile", "liu"])
        .output()
        .unwrap();
    assert!(printed.status.success());
    let text = String::from_utf8(printed.stdout).unwrap();
    assert!(text.contains("wait-for-telemetry-subscriber = false"));
    let text = text.replace("duration-s = 20.0", "duration-s = 8.0");
    let config = dir.join("svc.toml");
    std::fs::write(&config, text).unwrap();

    let service = |name: &str| {
        let mut c = Command::new(bin(name));
        c.arg("--config")
            .arg(&config)
            .arg("--instance")
            .arg(&inst)
            .env("NO_COLOR", "1")
            .stdout(std::fs::File::create(dir.join(format!("{name}.log"))).unwrap())
            .stderr(std::fs::File::create(dir.join(format!("{name}.err"))).unwrap());
        Guard::spawn(c, &inst)
    };
    let _controller = service("afsmc-controller");
    let mut plant = service("plant-sim");
    // Nobody subscribes to the telemetry for the first 2 s: the plant runs all the same.
    std::thread::sleep(Duration::from_secs(2));
    let watch_out = dir.join("watch.out");
    let watch_cmd = format!(
        "{} watch --instance {inst} --exit-when-ended --refresh 2",
        bin("afsmc").display()
    );
    let mut watch = Command::new("script");
    watch
        .args(["-qec", &watch_cmd, "/dev/null"])
        .stdout(std::fs::File::create(&watch_out).unwrap())
        .stderr(std::fs::File::create(dir.join("watch.err")).unwrap());
    let mut watch = Guard::spawn(watch, &inst);
    let status = watch.wait(Duration::from_secs(120));
    assert!(status.success(), "afsmc watch failed: {status}");
    let plant_status = plant.wait(Duration::from_secs(120));
    let plant_log = std::fs::read_to_string(dir.join("plant-sim.err")).unwrap_or_default()
        + &std::fs::read_to_string(dir.join("plant-sim.log")).unwrap_or_default();
    assert!(
        plant_status.success(),
        "the plant ran its 8 s and exited 0: {plant_status}\n{plant_log}"
    );
    assert!(!plant_log.contains("still waiting"), "{plant_log}");

    let out = String::from_utf8_lossy(&std::fs::read(&watch_out).unwrap()).to_string();
    let summary = out
        .lines()
        .rev()
        .find_map(|l| l.find("afsmc watch: instance").map(|i| &l[i..]))
        .unwrap_or_else(|| panic!("no summary line from watch:\n{out}"));
    let rows: u64 = summary
        .split(": ")
        .nth(2)
        .and_then(|s| s.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{summary}"));
    assert!(rows > 0, "watch saw the plant's rows: {summary}");
    assert!(
        rows < 8001,
        "watch attached after the start, so it saw fewer than every row: {summary}"
    );
    assert!(
        summary.contains("ended: the plant finished its run"),
        "{summary}"
    );
}
