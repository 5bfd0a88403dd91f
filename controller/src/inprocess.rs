//! The closed loop in one process, without IPC: the pure simulation that lockstep runs
//! over IPC must reproduce bit for bit.

use std::sync::atomic::{AtomicBool, Ordering};

use afsmc_common::{flags, time::tick_count, Actuation, Config, PendulumPlant};

use crate::law::{AnyController, BuildError, Controller, Observation};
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
}

/// Runs controller and plant in this process for the configured duration.
pub fn run_inprocess(config: &Config, stop: &AtomicBool) -> Result<Outcome, BuildError> {
    let mut controller = AnyController::from_config(config)?;
    let mut plant = PendulumPlant::new(&config.plant, config.timing.period_ns, config.run.seed);
    let mut actuation = Actuation::new(config.timing.delay_ticks, config.timing.fallback);
    let ticks = tick_count(config.run.duration_s, config.timing.period_ns);
    let mut rows = Vec::with_capacity(ticks as usize + 1);
    let mut faults = Faults::default();
    let mut fallen_at = None;
    let mut interrupted = false;

    for k in 0..=ticks {
        if stop.load(Ordering::Relaxed) {
            interrupted = true;
            faults.event(k, event_kind::INTERRUPTED, "stopped by a signal");
            break;
        }
        let sample = plant.sample();
        let [x1, x2] = sample.measured;
        let mut row_flags = 0;
        let answer = if config.limits.accepts(x1, x2) {
            let out = controller.step(&Observation {
                k,
                t: sample.t,
                x1,
                x2,
            });
            row_flags |= out.flags;
            Some(out)
        } else {
            row_flags |= flags::REJECTED_STATE;
            None
        };
        let applied = actuation.apply(k, answer.map(|o| o.u));
        if applied.missed {
            row_flags |= flags::DEADLINE_MISS;
        }
        if applied.refused {
            row_flags |= flags::CONTROL_REFUSED;
        }
        let fallen = config.limits.fallen(sample.x[0]);
        if fallen {
            row_flags |= flags::FALLEN;
        }
        let xd = config.reference.at(sample.t).xd;
        let row = Row {
            epoch: 0,
            k,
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
            u_applied: applied.u,
            f: sample.f,
            g: sample.g,
            flags: row_flags,
        };
        faults.count_row(&row);
        rows.push(row);
        if fallen {
            fallen_at = Some(k);
            faults.event(
                k,
                event_kind::FALLEN,
                format!(
                    "|x1| = {} rad is beyond limits.fallen-angle-rad",
                    sample.x[0].abs()
                ),
            );
            break;
        }
        if k < ticks {
            plant.advance(applied.u);
        }
    }
    Ok(Outcome {
        rows,
        faults,
        fallen_at,
        interrupted,
    })
}
