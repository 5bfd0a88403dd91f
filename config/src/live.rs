//! The keys a running controller can change (`afsmc set`, `[[schedule]]`), and a change
//! checked exactly as the configuration file is: the same parsing, the same validation,
//! the key named on error. Nothing here runs per tick: the controller's command thread
//! calls it, and hands the loop the checked result.

use crate::error::{ConfigError, Invalid};
use crate::schema::{Config, ScheduledChange};

/// A key that can change while the run goes on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LiveKey {
    pub key: &'static str,
    pub what: &'static str,
}

/// Every key that can change live. Each takes effect at one tick boundary; the adapted θ
/// is kept.
pub const LIVE_KEYS: &[LiveKey] = &[
    LiveKey {
        key: "controller.k1",
        what: "k1 of the sliding surface s = −(k1·e + ė)",
    },
    LiveKey {
        key: "controller.afsmc.r1",
        what: "adaptation rate of θf",
    },
    LiveKey {
        key: "controller.afsmc.r2",
        what: "adaptation rate of θg",
    },
    LiveKey {
        key: "controller.afsmc.r3",
        what: "adaptation rate of θh",
    },
    LiveKey {
        key: "controller.afsmc.g-min",
        what: "the projection's floor on ĝ",
    },
    LiveKey {
        key: "controller.afsmc.theta-max",
        what: "the projection's bound on every θ",
    },
    LiveKey {
        key: "controller.afsmc.u-max",
        what: "the controller's actuator limit |u| (N), with saturation on",
    },
    LiveKey {
        key: "controller.afsmc.u-rate-max-per-tick",
        what: "the rate limit |Δu| per tick (N); 0: none",
    },
    LiveKey {
        key: "controller.safe-u",
        what: "u in the safe state and during an estop (N)",
    },
    LiveKey {
        key: "controller.smc.eta",
        what: "η, the SMC's switching gain",
    },
    LiveKey {
        key: "controller.smc.boundary-layer",
        what: "Φ, the SMC's boundary layer",
    },
    LiveKey {
        key: "reference.amplitude-rad",
        what: "A of xd = A·sin(ω·t) (rad)",
    },
    LiveKey {
        key: "reference.angular-frequency-rad-s",
        what: "ω of xd = A·sin(ω·t) (rad/s)",
    },
    LiveKey {
        key: "timing.watchdog-ns",
        what: "the controller's watchdog: the safe state after this long without a state (ns)",
    },
];

/// Whether `key` can change live.
pub fn is_live(key: &str) -> bool {
    LIVE_KEYS.iter().any(|k| k.key == key)
}

/// Why a key of the schema cannot change while the run goes on.
pub fn fixed_reason(key: &str) -> &'static str {
    let starts = |p: &str| key == p || key.starts_with(&format!("{p}."));
    if key == "timing.period-ns" {
        "the period is the tick grid the plant and the controller agreed on at start"
    } else if starts("timing") {
        "the timing of the exchange is agreed with the plant at start"
    } else if starts("fuzzy") {
        "the rule bases fix the size of θ: a new base would discard the adaptation"
    } else if starts("plant") {
        "the plant's keys belong to the plant process, which read them at start"
    } else if key == "controller.kind" {
        "the law is chosen at start"
    } else if key == "controller.afsmc.theta-init" {
        "θ's initial value is used once, at start (and by a reset after a safe state)"
    } else if key == "controller.afsmc.projection" || key == "controller.afsmc.saturation" {
        "a protection of the law is on or off for the whole run"
    } else if key == "controller.afsmc.offset" {
        "the normalisation of the bases is fixed for a run"
    } else if starts("controller.rate-estimate") {
        "the rate estimator is built at start"
    } else if starts("controller.smc.nominal-model") {
        "the SMC's nominal model is fixed for a run"
    } else if starts("controller") {
        "read once when the controller starts"
    } else if starts("limits") {
        "the plant and the controller judge samples and the fall with the same limits, \
         fixed at start"
    } else if starts("run") {
        "the run's mode, length, seed and scenario are fixed at start"
    } else if starts("schedule") {
        "the schedule is part of the configuration a run starts with"
    } else {
        "read once when the processes start"
    }
}

/// A change refused. Nothing was changed.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error(
        "`{0}` is not a key of the configuration (`afsmc params` lists those that can change live)"
    )]
    Unknown(String),
    #[error("`{key}` cannot change while the run goes on: {reason}")]
    Fixed { key: String, reason: &'static str },
    #[error("`{0}`: write KEY=VALUE, e.g. controller.k1=4.5")]
    Malformed(String),
    #[error("nothing to change: give at least one KEY=VALUE")]
    Empty,
    #[error(transparent)]
    Invalid(#[from] ConfigError),
}

/// One key changed: its value before and after.
#[derive(Clone, Debug, PartialEq)]
pub struct Change {
    pub key: &'static str,
    pub old: f64,
    pub new: f64,
}

/// `KEY=VALUE` pairs, one per item, as a user writes them.
pub fn parse_pairs<'a>(
    items: impl IntoIterator<Item = &'a str>,
) -> Result<Vec<(String, String)>, LiveError> {
    let mut out = Vec::new();
    for item in items {
        let item = item.trim();
        if item.is_empty() {
            continue;
        }
        let Some((k, v)) = item.split_once('=') else {
            return Err(LiveError::Malformed(item.into()));
        };
        let (k, v) = (k.trim(), v.trim());
        if k.is_empty() || v.is_empty() {
            return Err(LiveError::Malformed(item.into()));
        }
        out.push((k.to_string(), v.to_string()));
    }
    if out.is_empty() {
        return Err(LiveError::Empty);
    }
    Ok(out)
}

fn table_of(config: &Config) -> Result<toml::Table, ConfigError> {
    toml::Table::try_from(config).map_err(|e| ConfigError::Parse {
        origin: "the configuration in force".into(),
        key_hint: String::new(),
        message: e.to_string(),
    })
}

fn lookup<'t>(table: &'t toml::Table, key: &str) -> Option<&'t toml::Value> {
    let mut parts = key.split('.');
    let mut v = table.get(parts.next()?)?;
    for p in parts {
        v = v.as_table()?.get(p)?;
    }
    Some(v)
}

fn number(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Float(f) => Some(*f),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

/// The value in force of a live key (None for a key that is not live).
pub fn value_of(config: &Config, key: &str) -> Option<f64> {
    if !is_live(key) {
        return None;
    }
    let table = table_of(config).ok()?;
    lookup(&table, key).and_then(number)
}

/// `config` with the pairs applied, checked as a configuration file is (types, ranges,
/// relations), and what changed. A key that is not live, or a value the file would not
/// accept, refuses the whole change.
pub fn apply(
    config: &Config,
    pairs: &[(String, String)],
) -> Result<(Config, Vec<Change>), LiveError> {
    if pairs.is_empty() {
        return Err(LiveError::Empty);
    }
    let mut table = table_of(config)?;
    let mut keys = Vec::new();
    for (key, text) in pairs {
        let Some(live) = LIVE_KEYS.iter().find(|k| k.key == key) else {
            return Err(if lookup(&table, key).is_some() {
                LiveError::Fixed {
                    key: key.clone(),
                    reason: fixed_reason(key),
                }
            } else {
                LiveError::Unknown(key.clone())
            });
        };
        // The value as TOML reads it in a file.
        let value = format!("v = {text}")
            .parse::<toml::Table>()
            .ok()
            .and_then(|mut t| t.remove("v"))
            .ok_or_else(|| {
                ConfigError::Invalid(vec![Invalid {
                    key: key.clone(),
                    value: text.clone(),
                    allowed: "a number".into(),
                }])
            })?;
        set(&mut table, key, value);
        keys.push(live.key);
    }
    let new: Config = serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| {
        ConfigError::Parse {
            origin: "afsmc set".into(),
            key_hint: format!("key `{}`: ", e.path()),
            message: e.into_inner().message().to_string(),
        }
    })?;
    // The schedule is checked against the configuration it starts from, not again here.
    let mut checked = new.clone();
    checked.schedule.clear();
    checked.validate()?;
    let changes = keys
        .into_iter()
        .map(|key| Change {
            key,
            old: value_of(config, key).unwrap_or(f64::NAN),
            new: value_of(&new, key).unwrap_or(f64::NAN),
        })
        .collect();
    Ok((new, changes))
}

fn set(table: &mut toml::Table, key: &str, value: toml::Value) {
    let mut parts: Vec<&str> = key.split('.').collect();
    let Some(last) = parts.pop() else { return };
    let mut t = table;
    for p in parts {
        let Some(next) = t.get_mut(p).and_then(toml::Value::as_table_mut) else {
            return;
        };
        t = next;
    }
    t.insert(last.to_string(), value);
}

impl ScheduledChange {
    /// The change as `KEY=VALUE` pairs: `set = { "controller.k1" = 4.0 }` and
    /// `set = { controller = { k1 = 4.0 } }` say the same.
    pub fn pairs(&self) -> Vec<(String, String)> {
        fn walk(prefix: &str, t: &toml::Table, out: &mut Vec<(String, String)>) {
            for (k, v) in t {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                match v {
                    toml::Value::Table(inner) => walk(&key, inner, out),
                    other => out.push((key, other.to_string())),
                }
            }
        }
        let mut out = Vec::new();
        walk("", &self.set, &mut out);
        out
    }

    /// The tick it takes effect at: round(at-s / T).
    pub fn tick(&self, period_ns: u64) -> u64 {
        afsmc_common::time::tick_count(self.at_s, period_ns)
    }
}

/// Every scheduled change checked in order, each against the configuration the ones
/// before it left, naming `schedule[i]` on error.
pub fn check_schedule(config: &Config) -> Result<(), Vec<Invalid>> {
    let mut bad = Vec::new();
    let mut now = config.clone();
    now.schedule.clear();
    let mut last_tick = 0;
    for (i, entry) in config.schedule.iter().enumerate() {
        let at = &entry.at_s;
        if !(at.is_finite() && *at >= 0.0 && *at <= config.run.duration_s) {
            bad.push(Invalid {
                key: format!("schedule[{i}].at-s"),
                value: at.to_string(),
                allowed: format!(
                    "a time from 0 to the run's length, run.duration-s = {}",
                    config.run.duration_s
                ),
            });
            continue;
        }
        let tick = entry.tick(config.timing.period_ns);
        if i > 0 && tick < last_tick {
            bad.push(Invalid {
                key: format!("schedule[{i}].at-s"),
                value: at.to_string(),
                allowed: "the changes in the order they happen (at-s not before the one above)"
                    .into(),
            });
        }
        last_tick = tick;
        match apply(&now, &entry.pairs()) {
            Ok((next, _)) => now = next,
            Err(e) => bad.push(Invalid {
                key: format!("schedule[{i}].set"),
                value: entry
                    .pairs()
                    .iter()
                    .map(|(k, v)| format!("{k}={v}"))
                    .collect::<Vec<_>>()
                    .join(" "),
                allowed: e.to_string().replace('\n', " "),
            }),
        }
    }
    if bad.is_empty() {
        Ok(())
    } else {
        Err(bad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pairs(items: &[&str]) -> Vec<(String, String)> {
        parse_pairs(items.iter().copied()).unwrap()
    }

    #[test]
    fn a_live_change_is_checked_like_the_file_and_says_what_changed() {
        let config = Config::default();
        let (new, changes) = apply(
            &config,
            &pairs(&["controller.k1=4", "reference.amplitude-rad=0.2"]),
        )
        .unwrap();
        assert_eq!(new.controller.k1, 4.0);
        assert_eq!(new.reference.amplitude_rad, 0.2);
        assert_eq!(
            changes,
            vec![
                Change {
                    key: "controller.k1",
                    old: 3.0,
                    new: 4.0
                },
                Change {
                    key: "reference.amplitude-rad",
                    old: 0.1,
                    new: 0.2
                },
            ]
        );
        // Nothing else moved.
        let mut back = new.clone();
        back.controller.k1 = 3.0;
        back.reference.amplitude_rad = 0.1;
        assert_eq!(back, config);
    }

    #[test]
    fn bad_values_fixed_keys_and_unknown_keys_are_refused_naming_the_key() {
        let config = Config::default();
        let e = apply(&config, &pairs(&["controller.k1=-1"]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("controller.k1"), "{e}");
        let e = apply(&config, &pairs(&["controller.k1=abc"]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("controller.k1"), "{e}");
        let e = apply(&config, &pairs(&["timing.period-ns=2000000"])).unwrap_err();
        assert!(matches!(e, LiveError::Fixed { .. }), "{e}");
        assert!(e.to_string().contains("tick grid"), "{e}");
        let e = apply(&config, &pairs(&["fuzzy.state-basis=1"])).unwrap_err();
        assert!(matches!(e, LiveError::Fixed { .. }), "{e}");
        let e = apply(&config, &pairs(&["controller.k9=1"])).unwrap_err();
        assert!(matches!(e, LiveError::Unknown(_)), "{e}");
        assert!(parse_pairs(["controller.k1"]).is_err());
        assert!(parse_pairs([""]).is_err());
    }

    #[test]
    fn a_live_safe_value_or_u_max_that_leaves_the_safe_value_beyond_the_actuator_is_refused() {
        let config = Config::default();
        let e = apply(&config, &pairs(&["controller.safe-u=1e9"]))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("controller.safe-u") && e.contains("at most 50"),
            "{e}"
        );
        let (at_bound, _) = apply(&config, &pairs(&["controller.safe-u=-50"])).unwrap();
        // Lowering u-max below the safe value in force is refused too, naming safe-u;
        // both in one change, consistent, are taken.
        let e = apply(&at_bound, &pairs(&["controller.afsmc.u-max=10"]))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("controller.safe-u") && e.contains("at most 10"),
            "{e}"
        );
        let (both, _) = apply(
            &at_bound,
            &pairs(&["controller.afsmc.u-max=10", "controller.safe-u=-10"]),
        )
        .unwrap();
        assert_eq!(both.controller.safe_u, -10.0);
    }

    #[test]
    fn every_live_key_is_a_number_of_the_schema() {
        let config = Config::default();
        for k in LIVE_KEYS {
            assert!(value_of(&config, k.key).is_some(), "{}", k.key);
        }
    }
}
