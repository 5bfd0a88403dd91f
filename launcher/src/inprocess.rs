//! The closed loop in one process, without IPC: the pure simulation that lockstep runs
//! over IPC must reproduce bit for bit. The tick itself is `afsmc_model::tick`, the same
//! code `plant-sim` and the controller daemon run; this module only records it.

use std::sync::atomic::{AtomicBool, Ordering};

use afsmc_config::Config;
use afsmc_controller::law::{control_tick, AnyController, BuildError};
use afsmc_model::{closed_loop, ControlTick, LoopEnd};

use crate::record::{event_kind, ControllerColumns, Faults, Row};

/// How a run ended.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    pub rows: Vec<Row>,
    pub faults: Faults,
    /// The tick at which |x1| passed the fallen-pendulum limit.
    pub fallen_at: Option<u64>,
    /// Stopped early by a signal.
    pub interrupted: bool,
    /// Stopped early because `on_row` asked (its recording failed).
    pub halted: bool,
}

/// Runs controller and plant in this process for the configured duration, keeping
/// every row in `Outcome::rows` (for a short run; `afsmc run` streams them instead with
/// [`run_inprocess_streaming`]).
pub fn run_inprocess(config: &Config, stop: &AtomicBool) -> Result<Outcome, BuildError> {
    let capacity = config.plant_tick().last_tick() as usize + 1;
    let mut rows = Vec::with_capacity(capacity);
    let mut outcome = run_inprocess_streaming(config, stop, |row| {
        rows.push(*row);
        true
    })?;
    outcome.rows = rows;
    Ok(outcome)
}

/// Runs controller and plant in this process, handing each row to `on_row` as it comes
/// (nothing is kept: `Outcome::rows` is empty); `on_row` returning false stops the run.
pub fn run_inprocess_streaming(
    config: &Config,
    stop: &AtomicBool,
    mut on_row: impl FnMut(&Row) -> bool,
) -> Result<Outcome, BuildError> {
    let mut control = control_tick(config)?;
    let mut plant = config.plant_tick();
    let mut faults = Faults::default();
    let halt = AtomicBool::new(false);
    let mut halted = false;
    let end = closed_loop(
        &mut plant,
        &mut control,
        &halt,
        |sample, answer, settled| {
            // The law computed xd at this tick's t from the same reference: re-use it.
            let xd = match answer {
                Some(o) => o.xd,
                None => config.reference.at(sample.t).xd,
            };
            let row = Row {
                epoch: 0,
                k: sample.k,
                t: sample.t,
                x1: sample.x[0],
                x2: sample.x[1],
                xd,
                e: xd - sample.x[0],
                controller: answer.map(|o| ControllerColumns {
                    s: o.s,
                    u: o.u,
                    f_hat: o.f_hat,
                    g_hat: o.g_hat,
                    h_hat: o.h_hat,
                }),
                u_applied: settled.applied.u,
                f: sample.f,
                g: sample.g,
                flags: ControlTick::<AnyController>::flags_of(answer) | settled.flags,
            };
            faults.count_row(&row);
            if !on_row(&row) {
                halted = true;
                halt.store(true, Ordering::Relaxed);
            }
            if stop.load(Ordering::Relaxed) {
                halt.store(true, Ordering::Relaxed);
            }
            if settled.fallen {
                faults.event(
                    sample.k,
                    event_kind::FALLEN,
                    format!(
                        "|x1| = {} rad is beyond limits.fallen-angle-rad",
                        sample.x[0].abs()
                    ),
                );
            }
        },
    );
    let (fallen_at, interrupted) = match end {
        LoopEnd::Completed => (None, false),
        LoopEnd::Fallen(k) => (Some(k), false),
        LoopEnd::Interrupted(_) if halted => (None, false),
        LoopEnd::Interrupted(k) => {
            faults.event(k, event_kind::INTERRUPTED, "stopped by a signal");
            (None, true)
        }
    };
    Ok(Outcome {
        rows: Vec::new(),
        faults,
        fallen_at,
        interrupted,
        halted,
    })
}
