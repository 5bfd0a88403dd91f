//! # afsmc-config — the typed configuration of a run
//!
//! The schema beside the TOML profiles it embeds (`liu`, `paper`, `tuned`, `hil-python`),
//! the layering of defaults, profile, file and scenario, and the validation that names the
//! key, the value and what is allowed. The tables map onto the types of the pure code
//! (`afsmc-model`, `afsmc-common`); nothing here runs per tick.
//!
//! - [`schema`]: every table and key, with the defaults of the `liu` profile;
//! - [`layers`]: the built-in profiles, a user's file, scenario presets, TOML out;
//! - [`validate`]: ranges and relations;
//! - [`live`]: the keys a running controller can change, and a change checked as a file is;
//! - [`error`]: why a configuration was refused.
//!
//! ```
//! use afsmc_config::{Config, Scenario};
//! let mut config = Config::layered(Some("paper"), None).unwrap();
//! config.apply_scenario(Scenario::Heavy);
//! config.validate().unwrap();
//! assert_eq!(config.controller.k1, 5.0);
//! assert_eq!(config.plant.model.pole_mass_kg, 0.2);
//! ```

pub mod error;
pub mod layers;
pub mod live;
pub mod schema;
pub mod validate;

#[cfg(test)]
mod tests;

pub use error::{ConfigError, Invalid};
pub use layers::{profile_text, ConfigFile, PROFILES};
pub use schema::*;
