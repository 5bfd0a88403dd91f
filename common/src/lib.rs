//! # afsmc-common — the contract between the afsmc processes
//!
//! Everything the controller, the plant and the tools must agree on, and nothing else:
//!
//! - [`fuzzy`]: membership functions, rule bases as data, the normalised basis vectors
//!   ξ(x) and φ(s) of the paper (eqs. 3–6, 32–39);
//! - [`pendulum`]: the inverted pendulum of eqs. 29–31, RK4 over one tick, disturbance
//!   and sensor-noise profiles, the actuation delay and fallback;
//! - [`config`]: the typed configuration, its built-in profiles and its validation;
//! - [`flags`]: the status bits of messages and telemetry;
//! - [`metrics`]: SPEC.md's tracking and chattering metrics;
//! - [`wire`] and [`iox`]: the messages, service names and options every process uses;
//! - [`plant_port`]: the plant side of the protocol, for `plant-sim` and HIL bridges;
//! - [`reference`] and [`time`]: the reference trajectory and the tick grid.
//!
//! ```
//! use afsmc_common::{Config, PendulumPlant};
//! let config = Config::layered(Some("paper"), None).unwrap();
//! config.validate().unwrap();
//! let mut plant = PendulumPlant::new(&config.plant, config.timing.period_ns, config.run.seed);
//! let sample = plant.sample();
//! assert_eq!(sample.k, 0);
//! plant.advance(0.0);
//! assert_eq!(plant.tick(), 1);
//! ```

pub mod config;
pub mod flags;
pub mod fuzzy;
pub mod iox;
pub mod metrics;
pub mod pendulum;
pub mod plant_port;
pub mod realtime;
pub mod reference;
pub mod time;
pub mod wire;

pub use config::{Config, ConfigError, ConfigFile, ControllerKind, Mode, Scenario};
pub use fuzzy::{Basis, FuzzyBasis, Normalisation, MAX_RULES};
pub use metrics::{TrackingMetrics, TrackingSamples};
pub use pendulum::{Actuation, Applied, PendulumParams, PendulumPlant, PlantSample};
pub use reference::{Reference, ReferencePoint};
