//! # afsmc-common — the contract between the afsmc processes
//!
//! What the controller, the plant and the tools must agree on, and nothing else:
//!
//! - [`wire`]: the messages (`#[repr(C)]`, versioned type names) and service names;
//! - [`iox`]: the iceoryx2 options every process opens them with, the monotonic clock and
//!   waiting with a nanosecond timeout;
//! - [`plant_port`] and [`control_port`]: the two ends of an instance's services, for
//!   `plant-sim` (or a HIL bridge) and for the controller daemon;
//! - [`services`]: every service of an instance opened in one place, and the observer's
//!   subscribers (launcher, `afsmc watch`);
//! - [`flags`]: the status bits of messages and telemetry;
//! - [`limits`]: what a valid state sample is, and when the pendulum has fallen;
//! - [`fuzzy`]: membership functions, rule bases as data, the normalised bases ξ(x) and
//!   φ(s) of the paper (eqs. 3–6, 32–39);
//! - [`time`]: the tick grid and durations as people write them;
//! - [`realtime`]: CPU affinity, SCHED_FIFO and mlockall for a process;
//! - [`logging`]: the one way every binary logs;
//! - [`operator`]: the commands an operator sends a running controller, and their events;
//! - [`bounded`]: reading a file up to a stated size.
//!
//! ```
//! use afsmc_common::fuzzy::{paper_state_basis, Basis, FuzzyBasis, Normalisation};
//! let xi = FuzzyBasis::compile(&paper_state_basis(), 2).unwrap();
//! let mut out = Basis::zeros();
//! xi.evaluate(&[0.0, 0.0], Normalisation::Exact, &mut out);
//! assert!((out.sum() - 1.0).abs() < 1e-12);
//! ```

pub mod bounded;
pub mod control_port;
pub mod flags;
pub mod fuzzy;
pub mod iox;
pub mod limits;
pub mod logging;
pub mod operator;
pub mod plant_port;
pub mod realtime;
pub mod services;
pub mod time;
pub mod wire;

pub use fuzzy::{Basis, FuzzyBasis, Normalisation, MAX_RULES};
pub use limits::StateLimits;
