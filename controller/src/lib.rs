//! # afsmc-controller — the control laws and the controller daemon
//!
//! - [`law`]: the AFSMC (eqs. 7, 10, 15–17) and the classical SMC baselines as pure,
//!   allocation-free step functions behind `afsmc_model`'s [`Controller`] trait;
//! - [`daemon`]: the `afsmc-controller` loop over iceoryx2: the controller's half of the
//!   tick (`afsmc_model::tick`) between the wire and the watchdog;
//! - [`checkpoint`]: θ checkpoints written off the real-time thread.
//!
//! This crate links no plotting, terminal UI, recording or optimiser code: the daemon that
//! runs on a rig is built from what it runs.
//!
//! ```
//! use afsmc_config::Config;
//! use afsmc_controller::{AnyController, Controller, Observation};
//! let config = Config::default();
//! let mut law = AnyController::from_config(&config).unwrap();
//! let out = law.step(&Observation::angle(0, 0.0, 0.05, 0.0));
//! assert!(out.u.is_finite());
//! ```

pub mod checkpoint;
pub mod daemon;
pub mod law;
pub mod operator;

pub use law::{
    control_tick, Afsmc, AnyController, BuildError, ControlOutput, Controller, Observation, Smc,
};
