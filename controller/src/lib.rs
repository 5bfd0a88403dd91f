//! # afsmc-controller — control laws, the controller daemon and the launcher
//!
//! - [`law`]: the AFSMC (eqs. 7, 10, 15–17) and the classical SMC baselines as pure,
//!   allocation-free step functions behind one [`Controller`] trait;
//! - [`checkpoint`]: θ checkpoints written off the real-time thread;
//! - [`daemon`]: the `afsmc-controller` loop over iceoryx2;
//! - [`inprocess`]: the closed loop in one process (the reference the IPC modes match);
//! - [`launcher`]: the two-process run, supervision and the telemetry join;
//! - [`soak`]: `afsmc soak`'s report;
//! - [`timing`]: HDR histograms of the loop's timing and the timer probe;
//! - [`record`]: per-tick rows, `telemetry.csv` and `report.json`;
//! - [`plots`]: the run's PNG figures (the paper's figs. 4–6, s), the soak's histograms;
//! - [`recording`]: `recording.mcap`, the run as JSON-schema MCAP channels;
//! - [`report_md`]: `report.md`, the readable report with the figures embedded;
//! - [`compare`]: `afsmc compare`, several runs overlaid and side by side with Table 1;
//! - [`watch`]: `afsmc watch`, a read-only live view of a running instance;
//! - [`tune`]: `afsmc tune`, the derivative-free search of the gains over SPEC.md's
//!   scenarios, and the profile it writes.
//!
//! ```
//! use afsmc_common::Config;
//! use afsmc_controller::{AnyController, Controller, Observation};
//! let config = Config::default();
//! let mut law = AnyController::from_config(&config).unwrap();
//! let out = law.step(&Observation { k: 0, t: 0.0, x1: 0.05, x2: 0.0 });
//! assert!(out.u.is_finite());
//! ```

pub mod checkpoint;
pub mod compare;
pub mod daemon;
pub mod inprocess;
pub mod launcher;
pub mod law;
pub mod plots;
pub mod record;
pub mod recording;
pub mod report_md;
pub mod soak;
pub mod timing;
pub mod tune;
pub mod watch;

pub use inprocess::{run_inprocess, Outcome};
pub use law::{Afsmc, AnyController, ControlOutput, Controller, Observation, Smc};
pub use record::{Report, Row};

/// Logs to stderr at `level` (error … trace), else RUST_LOG, else info.
pub fn init_logging(level: Option<&str>) {
    use tracing_subscriber::EnvFilter;
    let filter = level
        .and_then(|l| EnvFilter::try_new(l).ok())
        .or_else(|| EnvFilter::try_from_default_env().ok())
        .unwrap_or_else(|| EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}
