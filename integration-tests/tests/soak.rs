//! `afsmc soak` with the real binaries: every tick is accounted for, the histograms hold
//! as many values as there were ticks, an injected stall shows up as misses from its
//! tick on, the bare-IPC probe's exchanges are all accounted for, and every miss is
//! classed once (ours or a platform stall). Counts and orderings only: no wall-clock figure is asserted.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use integration_tests::{assert_nothing_left, config_file, instance, run_afsmc, scratch};

const BOUND: Duration = Duration::from_secs(300);
const STALL_TICK: u64 = 1500;
const STALL_MS: u64 = 50;

fn u(v: &serde_json::Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("not a count: {v}"))
}

/// Runs `afsmc soak` with `config` and `args` on an instance of its own, checks that it
/// ended with a verdict (exit 0 or 1) and left nothing, and returns its exit status,
/// soak.json and soak.md.
fn soak(
    name: &str,
    config: &str,
    args: &[&str],
) -> (std::process::ExitStatus, serde_json::Value, String) {
    let dir = scratch(name);
    let inst = instance(name);
    let cfg = config_file(&dir, config);
    let out = dir.join("soak");
    let out_s = out.display().to_string();
    let mut argv = vec!["soak"];
    argv.extend_from_slice(args);
    argv.extend_from_slice(&["--config", &cfg, "--instance", &inst, "--out", &out_s]);
    let (status, text) = run_afsmc(&argv, &inst, BOUND);
    // The verdict may pass or fail on a shared machine (exit 0 or 1); nothing else.
    assert!(matches!(status.code(), Some(0 | 1)), "{status}\n{text}");
    assert_nothing_left(&inst);
    let soak: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("soak.json")).unwrap()).unwrap();
    let markdown = std::fs::read_to_string(out.join("soak.md")).unwrap();
    // soak.md's command line names what was measured: the configuration file as given.
    let command = markdown
        .lines()
        .find(|l| l.starts_with("Command: `afsmc soak --duration "))
        .unwrap_or_else(|| panic!("no command line in soak.md:\n{markdown}"));
    assert!(command.contains(&format!(" --config {cfg}")), "{command}");
    (status, soak, markdown)
}

#[test]
fn a_soak_accounts_for_every_tick_and_shows_an_injected_stall_at_its_tick() {
    let (status, soak, markdown) = soak(
        "soak",
        &format!("[faults]\nstall-plant-at-tick = {STALL_TICK}\nstall-plant-ms = {STALL_MS}\n"),
        &["--duration", "3s", "--load", "1"],
    );
    assert!(markdown.contains("## Exceedances"), "{markdown}");
    assert_eq!(
        soak["pass"].as_bool().unwrap(),
        status.code() == Some(0),
        "the exit code follows the verdict"
    );

    let t = &soak["timing"];
    let ticks = u(&soak["ticks"]); // the ticks that ran, k = 0 ..= N
    assert_eq!(ticks, 3001);
    assert_eq!(u(&soak["configured_ticks"]), 3001);
    assert_eq!(soak["ended_by"], "completed", "every tick ran");
    let misses = u(&t["deadline_misses"]);
    let skipped = u(&t["overruns"]);
    // Every tick is on time or missed; every tick the plant ran is in the lateness
    // histogram, the skipped ones aside.
    assert_eq!(u(&t["round_trip_us"]["count"]) + misses, ticks, "{t}");
    assert_eq!(u(&t["tick_lateness_us"]["count"]) + skipped, ticks, "{t}");
    assert!(
        u(&t["probe_lateness_us"]["count"]) > 0,
        "the probe ran: {t}"
    );

    // The stall: the plant holds tick 1500 for 50 ms before publishing it, so at least the
    // 49 deadlines that pass meanwhile are skipped, each a miss. The stalled tick itself
    // may be answered in time: its control deadline counts from its publication.
    let injected: Vec<u64> = soak["faults"]["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["kind"] == "injected-fault")
        .map(|e| u(&e["tick"]))
        .collect();
    assert_eq!(injected, vec![STALL_TICK], "{}", soak["faults"]);
    assert!(skipped >= STALL_MS - 1, "{skipped} skipped ticks");
    assert!(
        misses >= skipped,
        "{misses} misses, {skipped} skipped ticks"
    );

    // The bare-IPC probe ran beside the loop, on the plant's grid, half a period off it;
    // every exchange is answered in time or missed, and each answered one is timed.
    assert_eq!(soak["soak_schema"], "afsmc-soak/5");
    // The test's set-up runs the normal policy: no priority for either process.
    let env = &soak["environment"];
    assert_eq!(
        (u(&env["priority"]), u(&env["controller_priority"])),
        (0, 0),
        "{env}"
    );
    let ipc = &soak["ipc_probe"];
    assert_eq!(ipc["mode"], "interleaved", "{ipc}");
    assert!(ipc["failure"].is_null(), "{ipc}");
    assert_eq!(ipc["grid_found"], true, "{ipc}");
    let exchanges = u(&ipc["exchanges"]);
    assert!(exchanges > 0, "{ipc}");
    assert_eq!(u(&ipc["answered"]) + u(&ipc["missed"]), exchanges, "{ipc}");
    assert_eq!(
        u(&ipc["round_trip_us"]["count"]),
        u(&ipc["answered"]),
        "{ipc}"
    );
    // At most one exchange per tick the loop ran, plus the ticks of its shutdown (the
    // probe stops when the launcher has seen both children end: bounded by 10 s here).
    assert!(exchanges + u(&ipc["skipped"]) <= ticks + 10_000, "{ipc}");
    assert!(
        ipc["loop_over_ipc_probe"]["p99"].as_f64().is_some(),
        "{ipc}"
    );

    // Every miss is classed once: ours or a platform stall.
    let m = &soak["misses"];
    let (ours, platform) = (u(&m["ours"]), u(&m["platform"]));
    assert_eq!(u(&m["total"]), misses, "{m}");
    assert_eq!(ours + platform, misses, "{m}");
    assert_eq!(m["grid_found"], true, "{m}");
    assert!(u(&m["grid_origin_ns"]) > 0, "{m}");
    let largest = m["largest_ours"].as_array().unwrap();
    let listed: u64 = largest.iter().map(|e| u(&e["ticks"])).sum();
    assert!(listed <= ours, "{m}");
    for e in largest {
        let (first, last, n) = (u(&e["first_tick"]), u(&e["last_tick"]), u(&e["ticks"]));
        assert_eq!(last - first + 1, n, "a run of consecutive ticks: {e}");
        assert!(u(&e["skipped"]) <= n, "{e}");
    }
    // Each of our misses kept is told by one leg of the round trip; the controller shares
    // the plant's CPU here, so there is no second timer probe.
    let by = &m["ours_by_leg"];
    let legs: u64 = [
        "plant_skipped",
        "controller_woke_late",
        "control_reached_the_plant_late",
        "unanswered",
        "rejected",
    ]
    .iter()
    .map(|k| u(&by[*k]))
    .sum();
    assert_eq!(legs, ours - u(&m["not_classed"]), "{m}");
    assert!(m["controller_cpu_probe_stalls"].is_null(), "{m}");
    // Hold-offs: shorter probe delays, told beside our misses, never reclassing one.
    assert_eq!(m["hold_off_threshold_us"].as_f64(), Some(200.0), "{m}");
    let beside = u(&m["ours_beside_a_hold_off"]);
    assert!(beside <= ours - u(&m["not_classed"]), "{m}");
    assert!(beside == 0 || u(&m["probe_hold_offs"]) > 0, "{m}");
    for e in largest {
        let held = &e["max_probe_held_off_us"];
        assert!(
            held.is_null() || held.as_f64().is_some_and(|h| h > 200.0 && h <= 800.0),
            "a hold-off is later than 200 µs and not beyond the deadline: {e}"
        );
    }
    // The injected stall is the plant's own, invisible to the timer probe: unless the
    // machine stalled at the same moment, its skipped ticks are ours, the largest run,
    // and told as ticks the plant skipped.
    if platform == 0 {
        let e = &largest[0];
        assert!(
            u(&e["first_tick"]) <= STALL_TICK + 1
                && u(&e["last_tick"]) >= STALL_TICK + STALL_MS - 1,
            "the stall's misses are ours: {m}"
        );
        assert!(u(&by["plant_skipped"]) >= STALL_MS - 1, "{m}");
    }
    // The verdict's misses check counts ours only.
    let check = soak["verdict"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["what"].as_str().unwrap().contains("deadline misses"))
        .unwrap();
    let per_million = check["measured"].as_f64().unwrap();
    let expected = ours as f64 * 1e6 / ticks as f64;
    assert!(
        (per_million - expected).abs() <= 1e-6 * expected.max(1.0),
        "{check}"
    );

    // Exceedances nest, and each histogram's buckets add up to its count.
    for row in soak["exceedance"].as_array().unwrap() {
        let (n, a, b, c) = (
            u(&row["count"]),
            u(&row["over_50us"]),
            u(&row["over_100us"]),
            u(&row["over_one_period"]),
        );
        assert!(c <= b && b <= a && a <= n, "{row}");
    }
    for (name, count) in [
        ("lateness_histogram_us", &t["tick_lateness_us"]["count"]),
        ("probe_histogram_us", &t["probe_lateness_us"]["count"]),
        ("round_trip_histogram_us", &t["round_trip_us"]["count"]),
        ("ipc_probe_histogram_us", &ipc["round_trip_us"]["count"]),
    ] {
        let total: u64 = soak[name]
            .as_array()
            .unwrap()
            .iter()
            .map(|bucket| u(&bucket[1]))
            .sum();
        assert_eq!(total, u(count), "{name}");
    }
    // One (partial) minute, one maximum per series.
    assert_eq!(
        soak["per_minute_max_lateness_us"].as_array().unwrap().len(),
        1
    );
    assert_eq!(soak["per_minute_max_probe_us"].as_array().unwrap().len(), 1);
}

/// A controller on a CPU of its own gets a timer probe of its own: its stalls are
/// counted, and every miss is still classed once. Needs a second CPU.
#[test]
fn a_controller_on_its_own_cpu_has_its_own_timer_probe() {
    if std::thread::available_parallelism().map_or(1, |n| n.get()) < 2 {
        eprintln!("one CPU: no CPU of its own for the controller; nothing to check");
        return;
    }
    let (_, soak, markdown) = soak(
        "soak-own-cpu",
        "[realtime]\ncontroller-cpu = 1\n",
        &["--duration", "2s"],
    );
    let m = &soak["misses"];
    assert!(
        m["controller_cpu_probe_stalls"].as_u64().is_some(),
        "the second probe ran: {m}"
    );
    assert_eq!(
        u(&m["ours"]) + u(&m["platform"]),
        u(&soak["timing"]["deadline_misses"]),
        "{m}"
    );
    assert!(
        markdown.contains("the one on the controller's CPU"),
        "{markdown}"
    );
}
