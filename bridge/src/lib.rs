//! `afsmc-bridge`: one instance's samples between iceoryx2 on this host and Zenoh, byte
//! for byte, so the plant runs on one host and the controller on another, neither of them
//! changed (docs/distributed.md).
//!
//! One bridge runs on each host, for the same instance *link* (`bridge.link`, else the
//! instance name). Each service crosses in the direction of its publisher; the ports that
//! exist on each host cross as Zenoh liveliness tokens, so the plant's start-up handshake
//! and a peer that goes quiet mean on two hosts what they mean on one.
//!
//! ```no_run
//! use std::sync::{atomic::AtomicBool, Arc};
//! use afsmc_bridge::{run, Side};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let config = afsmc_config::Config::default();
//! run("rig1", &config, Side::Plant, Arc::new(AtomicBool::new(false)))?;
//! # Ok(()) }
//! ```

mod bridge;
mod bytes;
mod link;
mod pingpong;
mod ports;

pub use bridge::{run, BridgeError, Side};
pub use link::zenoh_config;
pub use pingpong::{ping, pong, PingReport};
