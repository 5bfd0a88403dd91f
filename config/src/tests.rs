use std::f64::consts::PI;

use crate::schema::*;
use crate::*;
use proptest::prelude::*;

fn file(text: &str) -> ConfigFile {
    ConfigFile {
        origin: "test.toml".into(),
        text: text.into(),
    }
}

#[test]
fn defaults_equal_the_liu_profile_and_validate() {
    let layered = Config::layered(None, None).unwrap();
    assert_eq!(layered, Config::default());
    Config::default().validate().unwrap();
}

#[test]
fn paper_profile_changes_only_its_keys() {
    let c = Config::layered(Some("paper"), None).unwrap();
    assert_eq!(c.profile, "paper");
    assert_eq!(c.controller.k1, 5.0);
    assert_eq!(c.controller.afsmc.r1, 5.0);
    assert_eq!(c.controller.afsmc.offset, 0.0);
    assert_eq!(c.reference.angular_frequency_rad_s, PI);
    assert_eq!(c.timing, TimingConfig::default());
    c.validate().unwrap();
}

#[test]
fn the_file_names_its_profile_and_overrides_keys() {
    let c = Config::layered(
        None,
        Some(&file("profile = \"paper\"\n[controller]\nk1 = 7.0\n")),
    )
    .unwrap();
    assert_eq!(c.profile, "paper");
    assert_eq!(c.controller.k1, 7.0);
    assert_eq!(c.controller.afsmc.r1, 5.0);
    let c = Config::layered(Some("liu"), Some(&file("profile = \"paper\"\n"))).unwrap();
    assert_eq!(c.profile, "liu");
}

#[test]
fn unknown_keys_and_wrong_types_name_the_key() {
    let e = Config::layered(None, Some(&file("[controller.afsmc]\nrr1 = 3.0\n"))).unwrap_err();
    let m = e.to_string();
    assert!(m.contains("controller.afsmc") && m.contains("rr1"), "{m}");
    let e = Config::layered(None, Some(&file("[timing]\nperiod-ns = \"fast\"\n"))).unwrap_err();
    assert!(e.to_string().contains("timing.period-ns"), "{e}");
    let e = Config::layered(None, Some(&file("this is not toml"))).unwrap_err();
    assert!(e.to_string().contains("not valid TOML"), "{e}");
    assert!(matches!(
        Config::layered(Some("nope"), None),
        Err(ConfigError::UnknownProfile { .. })
    ));
}

#[test]
fn out_of_range_values_name_key_value_and_range() {
    let mut c = Config::default();
    c.controller.afsmc.r1 = -1.0;
    c.timing.control_deadline_ns = 2_000_000;
    let m = c.validate().unwrap_err().to_string();
    assert!(m.contains("controller.afsmc.r1") && m.contains("-1"), "{m}");
    assert!(
        m.contains("timing.control-deadline-ns") && m.contains("2000000"),
        "{m}"
    );
    let mut c = Config::default();
    c.fuzzy.state_basis.inputs[1].terms[0].membership = afsmc_common::fuzzy::Membership::Gaussian {
        center: 0.0,
        width: 0.0,
    };
    let m = c.validate().unwrap_err().to_string();
    assert!(m.contains("fuzzy.state-basis.inputs[1].terms[0]"), "{m}");
}

#[test]
fn a_busy_waiting_controller_needs_a_cpu_of_its_own() {
    let spin = |extra: &str| {
        Config::layered(
            None,
            Some(&file(&format!(
                "[realtime]\ncontroller-spin-us = 100\n{extra}"
            ))),
        )
        .unwrap()
        .validate()
    };
    // Beside the plant (the default pinning), or unpinned: refused, naming the key.
    let m = spin("").unwrap_err().to_string();
    assert!(m.contains("realtime.controller-spin-us"), "{m}");
    let m = spin("controller-cpu = 0\n").unwrap_err().to_string();
    assert!(m.contains("realtime.controller-spin-us"), "{m}");
    let m = spin("pin-cpu = false\ncontroller-cpu = 1\n")
        .unwrap_err()
        .to_string();
    assert!(m.contains("realtime.controller-spin-us"), "{m}");
    let c = Config::layered(None, Some(&file("[realtime]\ncontroller-spin-us = 501\n"))).unwrap();
    assert!(c
        .validate()
        .unwrap_err()
        .to_string()
        .contains("at most 500"));
    let c = Config::layered(None, Some(&file("[soak]\nipc-probe = \"concurrent\"\n"))).unwrap();
    assert_eq!(c.soak.ipc_probe, IpcProbeMode::Concurrent);
    assert!(Config::layered(None, Some(&file("[soak]\nipc-probe = \"sometimes\"\n"))).is_err());
}

#[test]
fn an_empty_rule_base_is_refused() {
    let e = Config::layered(None, Some(&file("[fuzzy.switching-basis]\nrules = []\n")))
        .unwrap()
        .validate()
        .unwrap_err();
    assert!(e.to_string().contains("fuzzy.switching-basis.rules"), "{e}");
}

#[test]
fn changing_the_disturbance_kind_replaces_its_table() {
    let c = Config::layered(
        None,
        Some(&file(
            "[plant.disturbance]\nkind = \"step\"\namplitude = 1.0\nstart-s = 2.0\n",
        )),
    )
    .unwrap();
    assert_eq!(
        c.plant.disturbance,
        DisturbanceConfig::Step {
            amplitude: 1.0,
            start_s: 2.0
        }
    );
}

#[test]
fn a_kind_that_selects_no_keys_keeps_the_other_keys_of_the_profile() {
    let c = Config::layered(
        Some("paper"),
        Some(&file(
            "[controller]\nkind = \"smc\"\n[plant]\nkind = \"command\"\ncommand = [\"./rig\"]\n\
             allow-unprotected-law = true\n",
        )),
    )
    .unwrap();
    assert_eq!(c.controller.kind, ControllerKind::Smc);
    assert_eq!(c.controller.k1, 5.0, "paper's k1 stays");
    assert_eq!(c.controller.afsmc.r1, 5.0);
    assert_eq!(c.plant.kind, PlantKind::Command);
    assert_eq!(c.plant.command, vec!["./rig".to_string()]);
    c.validate().unwrap();
}

#[test]
fn the_plant_source_is_validated() {
    let hil = Config::layered(Some("hil-python"), None).unwrap();
    hil.validate().unwrap();
    assert_eq!(hil.plant.kind, PlantKind::Command);
    let mut c = Config::default();
    assert_eq!(c.plant.kind, PlantKind::Sim);
    c.plant.kind = PlantKind::Command;
    let m = c.validate().unwrap_err().to_string();
    assert!(m.contains("plant.command"), "{m}");
    c.plant.command = vec!["python3".into()];
    c.validate().unwrap();
    c.plant.kind = PlantKind::External;
    c.plant.external_timeout_ms = 0;
    c.run.mode = Mode::Inprocess;
    let m = c.validate().unwrap_err().to_string();
    assert!(
        m.contains("run.mode") && m.contains("plant.external-timeout-ms"),
        "{m}"
    );
}

#[test]
fn only_paper_turns_the_protections_off_and_a_real_plant_needs_them() {
    for name in ["liu", "tuned", "hil-python"] {
        let c = Config::layered(Some(name), None).unwrap();
        assert!(c.law_is_protected(), "{name}");
    }
    let paper = Config::layered(Some("paper"), None).unwrap();
    assert_eq!(
        paper.protections_off(),
        ["controller.afsmc.projection", "controller.afsmc.saturation"]
    );
    // On the simulator it runs (the printed law); on a command or external plant only
    // when the configuration says so.
    paper.validate().unwrap();
    for kind in [PlantKind::Command, PlantKind::External] {
        let mut c = paper.clone();
        c.plant.kind = kind;
        c.plant.command = vec!["python3".into()];
        let m = c.validate().unwrap_err().to_string();
        assert!(
            m.contains("controller.afsmc.projection")
                && m.contains("controller.afsmc.saturation")
                && m.contains("plant.allow-unprotected-law"),
            "{m}"
        );
        c.plant.allow_unprotected_law = true;
        c.validate().unwrap();
    }
    // An SMC needs only saturation.
    let mut c = Config::default();
    c.controller.kind = ControllerKind::Smc;
    c.controller.afsmc.projection = false;
    c.plant.kind = PlantKind::External;
    c.validate().unwrap();
    c.controller.afsmc.saturation = false;
    assert!(c.validate().is_err());
    c.controller.afsmc.u_rate_max_per_tick = -1.0;
    c.plant.kind = PlantKind::Sim;
    let m = c.validate().unwrap_err().to_string();
    assert!(m.contains("controller.afsmc.u-rate-max-per-tick"), "{m}");
}

#[test]
fn the_printed_configuration_reads_back_equal() {
    let mut c = Config::layered(Some("paper"), None).unwrap();
    c.apply_scenario(Scenario::Noisy);
    let back = Config::layered(None, Some(&file(&c.to_toml()))).unwrap();
    assert_eq!(back, c);
}

#[test]
fn the_bridge_table_is_validated_key_by_key() {
    let c = Config::default();
    assert_eq!(c.bridge.listen, vec!["tcp/127.0.0.1:7447".to_string()]);
    assert!(!c.bridge.multicast_scouting && !c.bridge.start);
    let c = Config::layered(
        None,
        Some(&file(
            "[plant]\nkind = \"external\"\n[bridge]\nstart = true\nlink = \"rig-1\"\n\
             mode = \"client\"\nlisten = []\nconnect = [\"tcp/10.0.0.2:7447\"]\n",
        )),
    )
    .unwrap();
    c.validate().unwrap();
    assert_eq!(c.bridge.mode, ZenohMode::Client);
    let e = Config::layered(None, Some(&file("[bridge]\nlisen = []\n"))).unwrap_err();
    assert!(e.to_string().contains("lisen"), "{e}");
    let e = Config::layered(None, Some(&file("[bridge]\nmode = \"router\"\n"))).unwrap_err();
    assert!(e.to_string().contains("bridge.mode"), "{e}");

    let mut c = Config::default();
    c.bridge.listen = vec!["udp/127.0.0.1:7447".into(), "tcp/127.0.0.1".into()];
    c.bridge.connect = vec!["tcp/127.0.0.1:99999".into()];
    c.bridge.link = "a/b".into();
    c.bridge.start = true;
    let m = c.validate().unwrap_err().to_string();
    for key in [
        "bridge.listen[0]",
        "bridge.listen[1]",
        "bridge.connect[0]",
        "bridge.link",
        "bridge.start",
    ] {
        assert!(m.contains(key), "{key} in {m}");
    }
    let mut c = Config::default();
    c.bridge.mode = ZenohMode::Client;
    let m = c.validate().unwrap_err().to_string();
    assert!(m.contains("bridge.connect"), "{m}");
    c.bridge.connect = vec!["tcp/[::1]:7447".into()];
    c.validate().unwrap();
    c.bridge.listen.clear();
    c.bridge.connect.clear();
    c.bridge.mode = ZenohMode::Peer;
    let m = c.validate().unwrap_err().to_string();
    assert!(m.contains("bridge.listen"), "{m}");
}

proptest! {
    #[test]
    fn no_text_makes_the_loader_panic(text in "\\PC{0,200}") {
        if let Ok(c) = Config::layered(None, Some(&file(&text))) {
            let _ = c.validate();
        }
    }

    #[test]
    fn no_number_makes_validation_panic(v in proptest::num::f64::ANY, i in 0usize..6) {
        let mut c = Config::default();
        match i {
            0 => c.controller.k1 = v,
            1 => c.controller.afsmc.r2 = v,
            2 => c.plant.model.half_length_m = v,
            3 => c.reference.amplitude_rad = v,
            4 => c.limits.max_rate_rad_s = v,
            _ => c.run.duration_s = v,
        }
        let _ = c.validate();
    }
}

/// Every leaf key of a TOML table, as (dotted path, value).
fn leaves(table: &toml::Table, path: &str, out: &mut Vec<(String, toml::Value)>) {
    for (key, value) in table {
        let here = if path.is_empty() {
            key.clone()
        } else {
            format!("{path}.{key}")
        };
        match value {
            toml::Value::Table(t) => leaves(t, &here, out),
            v => out.push((here, v.clone())),
        }
    }
}

/// A file holding only `path = value` (its tables written as headers).
fn file_with(path: &str, value: &toml::Value) -> ConfigFile {
    let (table, key) = path.rsplit_once('.').map_or(("", path), |(t, k)| (t, k));
    let mut text = String::new();
    if !table.is_empty() {
        text.push_str(&format!("[{table}]\n"));
    }
    text.push_str(&format!("{key} = {value}\n"));
    ConfigFile {
        origin: format!("one-key file for {path}"),
        text,
    }
}

/// Another value of the same type, so that the key's change can be seen; None where no
/// value can be made up generically (an enum's name, a list), which still checks that a
/// file naming just that key is accepted and changes nothing else.
fn changed(value: &toml::Value) -> Option<toml::Value> {
    match value {
        toml::Value::Float(f) => Some(toml::Value::Float(f * 0.5 + 0.25)),
        toml::Value::Integer(i) => Some(toml::Value::Integer(i + 1)),
        toml::Value::Boolean(b) => Some(toml::Value::Boolean(!b)),
        _ => None,
    }
}

#[test]
fn a_file_naming_one_key_overrides_only_that_key_for_every_key_of_the_schema() {
    let base = Config::layered(Some("liu"), None).unwrap();
    let base_table = toml::Table::try_from(&base).unwrap();
    let mut keys = Vec::new();
    leaves(&base_table, "", &mut keys);
    assert!(keys.len() > 60, "the schema has {} keys", keys.len());
    let mut changed_keys = 0;
    for (path, value) in &keys {
        if path == "profile" {
            continue;
        }
        let new = changed(value).unwrap_or_else(|| value.clone());
        let file = file_with(path, &new);
        let layered = Config::layered(Some("liu"), Some(&file))
            .unwrap_or_else(|e| panic!("a file with just {path} is refused: {e}\n{}", file.text));
        let mut got = Vec::new();
        leaves(&toml::Table::try_from(&layered).unwrap(), "", &mut got);
        let differing: Vec<&String> = got
            .iter()
            .zip(&keys)
            .filter(|((_, a), (_, b))| a != b)
            .map(|((p, _), _)| p)
            .collect();
        if new != *value {
            changed_keys += 1;
            assert_eq!(differing, vec![path], "a file with just {path}");
        } else {
            assert!(
                differing.is_empty(),
                "a file with just {path}: {differing:?}"
            );
        }
    }
    assert!(changed_keys > 50, "{changed_keys} keys changed one by one");
}

#[test]
fn three_of_the_plant_models_four_keys_are_accepted() {
    let file = ConfigFile {
        origin: "partial.toml".into(),
        text: "[plant.model]\ncart-mass-kg = 2.0\npole-mass-kg = 0.2\nhalf-length-m = 0.6\n".into(),
    };
    let c = Config::layered(Some("paper"), Some(&file)).unwrap();
    let paper = Config::layered(Some("paper"), None).unwrap();
    assert_eq!(c.plant.model.cart_mass_kg, 2.0);
    assert_eq!(c.plant.model.gravity_m_s2, paper.plant.model.gravity_m_s2);
}

#[test]
fn a_safe_value_beyond_the_actuator_is_refused_saying_what_the_bound_protects() {
    // The case: safe-u = 1e9 with u-max at its default 50.
    let e = Config::layered(None, Some(&file("[controller]\nsafe-u = 1e9\n")))
        .unwrap()
        .validate()
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("controller.safe-u") && e.contains("at most 50") && e.contains("estop"),
        "{e}"
    );
    // At the bound, on either side, it is accepted; just beyond, refused.
    for (u, ok) in [
        (50.0, true),
        (-50.0, true),
        (50.000001, false),
        (-50.1, false),
    ] {
        let c =
            Config::layered(None, Some(&file(&format!("[controller]\nsafe-u = {u}\n")))).unwrap();
        assert_eq!(c.validate().is_ok(), ok, "safe-u = {u}");
    }
    // A lower u-max takes the bound with it, with saturation off too.
    let c = Config::layered(
        None,
        Some(&file(
            "[controller]\nsafe-u = 20.0\n[controller.afsmc]\nu-max = 10.0\n",
        )),
    )
    .unwrap();
    assert!(c.validate().is_err());
    let paper =
        Config::layered(Some("paper"), Some(&file("[controller]\nsafe-u = 60.0\n"))).unwrap();
    assert!(!paper.controller.afsmc.saturation);
    let e = paper.validate().unwrap_err().to_string();
    assert!(e.contains("controller.safe-u"), "{e}");
    // The plant's own actuator limit, when set below u-max, is the bound, named.
    let c = Config::layered(
        None,
        Some(&file(
            "[controller]\nsafe-u = 5.0\n[plant]\nactuator-u-max = 4.0\n",
        )),
    )
    .unwrap();
    let e = c.validate().unwrap_err().to_string();
    assert!(
        e.contains("plant.actuator-u-max") && e.contains("at most 4"),
        "{e}"
    );
    let c = Config::layered(
        None,
        Some(&file(
            "[controller]\nsafe-u = -4.0\n[plant]\nactuator-u-max = 4.0\n",
        )),
    )
    .unwrap();
    c.validate().unwrap();
}
