//! The closed loop in one process, without IPC: the pure simulation that lockstep runs
//! over IPC must reproduce bit for bit. The tick itself is `afsmc_model::tick`, the same
//! code `plant-sim` and the controller daemon run; this module only records it.

use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};

use afsmc_common::flags;
use afsmc_common::operator::{EventKind, OperatorEvent, KEY_TEXT};
use afsmc_config::live::{self, Change};
use afsmc_config::Config;
use afsmc_controller::law::{control_tick, AnyController, BuildError, LiveParams};
use afsmc_model::{closed_loop_with, ControlTick, LoopEnd};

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
    /// The configuration's `[[schedule]]` as it took effect, one event per key changed.
    pub operator_events: Vec<OperatorEvent>,
}

/// The configuration's schedule as the loop applies it: (tick, the values from then on,
/// what changed), in order. The schedule was checked with the configuration.
pub fn schedule(config: &Config) -> Vec<(u64, LiveParams, Vec<Change>)> {
    let mut now = config.clone();
    let mut out = Vec::new();
    for entry in &config.schedule {
        if let Ok((after, changes)) = live::apply(&now, &entry.pairs()) {
            out.push((
                entry.tick(config.timing.period_ns),
                LiveParams::of(&after),
                changes,
            ));
            now = after;
        }
    }
    out
}

/// The event of one scheduled change (by pid 0: the schedule).
pub fn schedule_event(epoch: u64, tick: u64, t_s: f64, change: &Change) -> OperatorEvent {
    OperatorEvent {
        epoch,
        tick,
        t_s,
        old: change.old,
        new: change.new,
        latency_ns: 0,
        kind: EventKind::Set as u32,
        by_pid: 0,
        by_uid: 0,
        key_len: 0,
        key: [0; KEY_TEXT],
    }
    .with_key(change.key)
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
    let planned = schedule(config);
    let mut next = 0;
    let changed = Cell::new(None::<(usize, usize)>);
    let reference = Cell::new(config.reference);
    let mut operator_events = Vec::new();
    let end = closed_loop_with(
        &mut plant,
        &mut control,
        &halt,
        |k, control| {
            // A tick boundary: the scheduled changes due take effect before the law takes
            // tick k's state, as the daemon applies an operator's.
            let from = next;
            while planned.get(next).is_some_and(|(at, _, _)| *at <= k) {
                let (_, params, _) = &planned[next];
                params.apply(control);
                reference.set(params.reference());
                next += 1;
            }
            if next > from {
                changed.set(Some((from, next)));
            }
        },
        |sample, answer, settled| {
            // The law computed xd at this tick's t from the same reference: re-use it
            // (unless the cart's outer loop shifted it: the row's xd is the reference's).
            let xd = match answer {
                Some(o) if o.cart.target_m.is_nan() => o.xd,
                _ => reference.get().at(sample.t).xd,
            };
            let mut operator_bit = 0;
            if let Some((from, to)) = changed.take() {
                operator_bit = flags::OPERATOR;
                for (_, _, changes) in &planned[from..to] {
                    for c in changes {
                        operator_events.push(schedule_event(0, sample.k, sample.t, c));
                    }
                }
            }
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
                    x3d: o.cart.target_m,
                }),
                u_applied: settled.applied.u,
                f: sample.f,
                g: sample.g,
                flags: ControlTick::<AnyController>::flags_of(answer)
                    | settled.flags
                    | operator_bit,
                x3: sample.cart[0],
                x4: sample.cart[1],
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
        // The row is flagged TRACK_END: the report says so from the rows.
        LoopEnd::TrackEnd(_) => (None, false),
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
        operator_events,
    })
}
