//! # afsmc-controller — control laws, the controller daemon and the launcher
//!
//! - [`law`]: the AFSMC (eqs. 7, 10, 15–17) and the classical SMC baselines as pure,
//!   allocation-free step functions behind one [`Controller`] trait;
//! - [`inprocess`]: the closed loop in one process (the reference the IPC modes match);
//! - [`record`]: per-tick rows, `telemetry.csv` and `report.json`.
//!
//! ```
//! use afsmc_common::Config;
//! use afsmc_controller::{AnyController, Controller, Observation};
//! let config = Config::default();
//! let mut law = AnyController::from_config(&config).unwrap();
//! let out = law.step(&Observation { k: 0, t: 0.0, x1: 0.05, x2: 0.0 });
//! assert!(out.u.is_finite());
//! ```

pub mod inprocess;
pub mod law;
pub mod record;

pub use inprocess::{run_inprocess, Outcome};
pub use law::{Afsmc, AnyController, ControlOutput, Controller, Observation, Smc};
pub use record::{Report, Row};
