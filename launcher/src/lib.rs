//! # afsmc-launcher — the `afsmc` command and its tools
//!
//! - [`launcher`]: the two-process run, supervision and the telemetry join;
//! - [`inprocess`]: the closed loop in one process (the reference the IPC modes match),
//!   recording a row per tick;
//! - [`record`]: per-tick rows, `telemetry.csv` and `report.json`;
//! - [`metrics`]: the tracking and chattering metrics of docs/control-problem.md;
//! - [`timing`]: HDR histograms of the loop's timing and the timer probe;
//! - [`ipc_probe`]: the bare-IPC probe of a soak (the round trip with nothing of ours);
//! - [`soak`]: `afsmc soak`'s report;
//! - [`plots`], [`recording`], [`report_md`]: the PNG figures, `recording.mcap` and
//!   `report.md`;
//! - [`stream`]: a run's files written as it goes, in bounded memory;
//! - [`compare`], [`watch`], [`tune`]: `afsmc compare`, `afsmc watch` and `afsmc tune`;
//! - [`operate`]: the operator's commands to a running instance (`afsmc set`, `stop`, …).
//!
//! ```
//! use std::sync::atomic::AtomicBool;
//! use afsmc_config::Config;
//! let mut config = Config::default();
//! config.run.duration_s = 0.5;
//! let run = afsmc_launcher::run_inprocess(&config, &AtomicBool::new(false)).unwrap();
//! assert_eq!(run.rows.len(), 501);
//! ```

pub mod compare;
pub mod inprocess;
pub mod instances;
pub mod ipc_probe;
pub mod launcher;
pub mod metrics;
pub mod operate;
pub mod plots;
pub mod record;
pub mod recording;
pub mod report_md;
pub mod soak;
pub mod stream;
pub mod timing;
pub mod tune;
pub mod watch;

pub use inprocess::{run_inprocess, Outcome};
pub use metrics::{TrackingMetrics, TrackingSamples};
pub use record::{Report, Row};
