//! Layering: the built-in defaults, a profile, the keys a file names and a scenario preset, later wins.

use crate::error::ConfigError;
use crate::schema::*;

/// The profiles built into every binary: (name, TOML text).
pub const PROFILES: &[(&str, &str)] = &[
    ("liu", include_str!("../liu.toml")),
    ("paper", include_str!("../paper.toml")),
    // The gains `afsmc tune` found for the paper's reference (issue 8).
    ("tuned", include_str!("../tuned.toml")),
    // The reference Python HIL plant as the plant (docs/hil.md).
    ("hil-python", include_str!("../hil-python.toml")),
];

/// The TOML text of a built-in profile.
pub fn profile_text(name: &str) -> Result<&'static str, ConfigError> {
    PROFILES
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, text)| *text)
        .ok_or_else(|| ConfigError::UnknownProfile {
            name: name.into(),
            available: PROFILES
                .iter()
                .map(|(n, _)| *n)
                .collect::<Vec<_>>()
                .join(", "),
        })
}

/// Parses one layer (a profile or a user's file): checks every key and type against the
/// schema, naming the key path on error, and returns it as a TOML table.
fn parse_layer(origin: &str, text: &str) -> Result<toml::Table, ConfigError> {
    let table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| ConfigError::Parse {
            origin: origin.into(),
            key_hint: "not valid TOML: ".into(),
            message: e.to_string(),
        })?;
    // The layer is checked over the built-in defaults, so that a table naming only some
    // of its keys (a partial [plant.model]) is checked, and later merged, key by key.
    let mut over_defaults =
        toml::Table::try_from(Config::default()).map_err(|e| ConfigError::Parse {
            origin: "built-in defaults".into(),
            key_hint: String::new(),
            message: e.to_string(),
        })?;
    merge(&mut over_defaults, table.clone(), "");
    if let Err(e) = serde_path_to_error::deserialize::<_, Config>(toml::Value::Table(over_defaults))
    {
        let path = e.path().to_string();
        return Err(ConfigError::Parse {
            origin: origin.into(),
            key_hint: if path == "." {
                String::new()
            } else {
                format!("key `{path}`: ")
            },
            message: e.into_inner().message().to_string(),
        });
    }
    Ok(table)
}

/// The tables whose `kind` selects which other keys they have (tagged enums): a layer
/// that changes the kind replaces the table whole. Other tables with a `kind` key
/// (`controller`, `plant`) merge key by key like every table.
const TAGGED_TABLES: [&str; 1] = ["plant.disturbance"];

/// Merges `over` into `base` (the table at `path`), key by key; a tagged table whose
/// `kind` changes is replaced whole.
fn merge(base: &mut toml::Table, over: toml::Table, path: &str) {
    for (key, value) in over {
        let here = if path.is_empty() {
            key.clone()
        } else {
            format!("{path}.{key}")
        };
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o))
                if !TAGGED_TABLES.contains(&here.as_str())
                    || b.get("kind") == o.get("kind")
                    || o.get("kind").is_none() =>
            {
                merge(b, o, &here)
            }
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// A configuration file given by the user: where it came from, and its text.
#[derive(Clone, Debug)]
pub struct ConfigFile {
    pub origin: String,
    pub text: String,
}

impl ConfigFile {
    /// Reads the file at `path`, refusing one beyond
    /// [`CONFIG_MAX_BYTES`](afsmc_common::bounded::CONFIG_MAX_BYTES) (1 MiB).
    pub fn read(path: &std::path::Path) -> Result<Self, ConfigError> {
        use afsmc_common::bounded;
        let text = bounded::read_text(path, "configuration file", bounded::CONFIG_MAX_BYTES)?;
        Ok(Self {
            origin: path.display().to_string(),
            text,
        })
    }
}

impl Config {
    /// The built-in defaults, then the profile (`profile`, else the file's `profile = …`,
    /// else `liu`), then the keys the file names. Not yet validated.
    pub fn layered(
        profile: Option<&str>,
        file: Option<&ConfigFile>,
    ) -> Result<Config, ConfigError> {
        let file_table = match file {
            Some(f) => Some(parse_layer(&f.origin, &f.text)?),
            None => None,
        };
        let file_profile = file_table
            .as_ref()
            .and_then(|t| t.get("profile"))
            .and_then(|v| v.as_str())
            .map(str::to_owned);
        let name = profile
            .map(str::to_owned)
            .or(file_profile)
            .unwrap_or_else(|| "liu".into());
        let profile_table =
            parse_layer(&format!("built-in profile {name:?}"), profile_text(&name)?)?;

        let mut table =
            toml::Table::try_from(Config::default()).map_err(|e| ConfigError::Parse {
                origin: "built-in defaults".into(),
                key_hint: String::new(),
                message: e.to_string(),
            })?;
        merge(&mut table, profile_table, "");
        if let Some(t) = file_table {
            merge(&mut table, t, "");
        }
        table.insert("profile".into(), toml::Value::String(name));
        let config: Config =
            toml::Value::Table(table)
                .try_into()
                .map_err(|e: toml::de::Error| ConfigError::Parse {
                    origin: "merged configuration".into(),
                    key_hint: String::new(),
                    message: e.to_string(),
                })?;
        Ok(config)
    }

    /// Applies a scenario preset (docs/control-problem.md) to the plant's keys.
    pub fn apply_scenario(&mut self, scenario: Scenario) {
        self.run.scenario = scenario;
        match scenario {
            Scenario::Nominal => {}
            Scenario::Sine => {
                self.plant.disturbance = DisturbanceConfig::Sine {
                    amplitude: 0.5,
                    angular_frequency_rad_s: 1.0,
                }
            }
            Scenario::Step => {
                self.plant.disturbance = DisturbanceConfig::Step {
                    amplitude: 0.5,
                    start_s: 5.0,
                }
            }
            Scenario::Heavy => {
                self.plant.model.pole_mass_kg = 0.2;
                self.plant.model.half_length_m = 0.6;
            }
            Scenario::Noisy => {
                self.plant.sensor_noise = SensorNoiseConfig {
                    angle_std_rad: 1e-4,
                    rate_std_rad_s: 1e-4,
                }
            }
            Scenario::Pole => {
                self.plant.model.pole_mass_kg = 0.5;
                self.plant.model.half_length_m = 0.3;
            }
            Scenario::Rig => {
                self.plant.model.cart_mass_kg = 10.5;
                self.plant.model.pole_mass_kg = 5.0;
                self.plant.model.half_length_m = 0.3;
                // gymnasium's InvertedPendulum: ctrlrange ±3 with gear 100.
                self.plant.actuator_u_max = 300.0;
            }
            Scenario::Encoder => {
                self.plant.sensor.encoder_counts_per_rev = 4096;
                self.plant.sensor.rate_measured = false;
                // The plant sends no rate: the controller estimates it from the angle
                // (unless the configuration already chose an estimator), with the
                // observer on the nominal model, whose filtered angle the law is given.
                if self.controller.rate_estimate.kind == RateEstimatorKind::Measured {
                    self.controller.rate_estimate.kind = RateEstimatorKind::Nominal;
                    self.controller.rate_estimate.use_estimated_angle = true;
                }
            }
            Scenario::Balance => {
                self.plant.initial_angle_rad = 3f64.to_radians();
                self.reference.amplitude_rad = 0.0;
                self.on_track(0.4);
            }
            Scenario::CartSquare => {
                self.plant.initial_angle_rad = 0.0;
                self.reference.amplitude_rad = 0.0;
                self.reference.cart = CartReference {
                    square_amplitude_m: 0.2,
                    square_frequency_hz: 0.1,
                };
                self.on_track(0.4);
            }
            Scenario::PaperTrack => {
                self.reference.amplitude_rad = 0.1;
                self.reference.angular_frequency_rad_s = std::f64::consts::PI;
                self.on_track(0.4);
            }
            Scenario::RigTrack => {
                self.apply_scenario(Scenario::Rig);
                self.run.scenario = Scenario::RigTrack;
                self.reference.amplitude_rad = 0.1;
                self.reference.angular_frequency_rad_s = std::f64::consts::PI;
                self.on_track(0.5);
            }
        }
    }

    /// A track of ±`half_length_m` with the soft limit 0.1 m inside its ends, and the
    /// cascade on the cart where the configuration chose no outer loop.
    fn on_track(&mut self, half_length_m: f64) {
        self.plant.track_half_length_m = half_length_m;
        self.limits.cart_position_m = half_length_m - 0.1;
        if self.controller.cart.kind == CartLoopKind::None {
            self.controller.cart.kind = CartLoopKind::Cascade;
        }
    }

    /// The configuration as TOML text, complete.
    pub fn to_toml(&self) -> String {
        toml::to_string(self)
            .unwrap_or_else(|e| format!("# could not write the configuration as TOML: {e}\n"))
    }

    /// The period in seconds.
    pub fn period_s(&self) -> f64 {
        self.timing.period_ns as f64 / 1e9
    }
}
