//! # afsmc-model — the loop's pure code
//!
//! What the plant process, the controller daemon, the in-process run and the tuner all
//! compute, with no IPC and no configuration format:
//!
//! - [`pendulum`]: the inverted pendulum of eqs. (29)–(31), RK4 over one tick with u held,
//!   disturbance and sensor-noise models, and the actuation rule (delay and fallback);
//! - [`reference`]: the reference trajectory xd(t) and its derivatives;
//! - [`cart`]: the cart's outer loop, which keeps the cart on its track by shifting the
//!   angle's reference, and the cart's target x3d(t);
//! - [`tick`]: the controller's and the plant's halves of one tick, and the closed loop
//!   that runs both in one process.
//!
//! The configuration crate maps its tables onto these types, never the other way round.
//!
//! ```
//! use std::sync::atomic::AtomicBool;
//! use afsmc_common::limits::StateLimits;
//! use afsmc_model::{closed_loop, ControlOutput, ControlTick, Controller, FallbackPolicy};
//! use afsmc_model::{LoopEnd, Observation, PlantSetup, PlantTick};
//!
//! /// u = 0: the pendulum falls.
//! struct Nothing;
//! impl Controller for Nothing {
//!     fn step(&mut self, o: &Observation) -> ControlOutput {
//!         ControlOutput { u: 0.0, xd: 0.0, e: -o.x1, s: 0.0, f_hat: 0.0, g_hat: 0.0, h_hat: 0.0, g_used: 0.0, flags: 0, cart: afsmc_model::CartSeen::NOT_SEEN }
//!     }
//! }
//! let limits = StateLimits::default();
//! let mut plant = PlantTick::new(&PlantSetup::default(), 1_000_000, 1, 0, FallbackPolicy::Hold, limits, 20_000);
//! let mut control = ControlTick::new(Nothing, limits, 1_000_000);
//! let end = closed_loop(&mut plant, &mut control, &AtomicBool::new(false), |_, _, _| {});
//! assert!(matches!(end, LoopEnd::Fallen(_)));
//! ```

pub mod cart;
pub mod estimator;
pub mod pendulum;
pub mod reference;
pub mod tick;

pub use cart::{CartCommand, CartLoop, CartLoopConfig, CartLoopKind, CartReference};
pub use estimator::{RateEstimateConfig, RateEstimator, RateEstimatorKind};
pub use pendulum::{
    Actuation, Applied, DisturbanceConfig, FallbackPolicy, PendulumParams, PendulumPlant,
    PlantSample, PlantSetup, SensorConfig, SensorNoiseConfig,
};
pub use reference::{Reference, ReferencePoint};
pub use tick::{
    closed_loop, closed_loop_with, CartSeen, CommandLimits, ControlOutput, ControlTick, Controller,
    Due, LoopEnd, Observation, PlantTick, Sensed, Settled,
};
