//! The controller daemon's loop: woken by each state sample (no busy wait, no assumed
//! rate), it validates the sample, runs the configured law, publishes the control and its
//! telemetry. Without samples for longer than the watchdog it publishes the safe value,
//! flagged, until samples return. Nothing in the loop allocates, logs per tick or blocks
//! on anything but the listener; counters go out in a status message once a second.
//!
//! Nothing here knows which plant is attached: simulator, Python or hardware bridge
//! speak the same services (docs/wire.md).

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use afsmc_common::control_port::ControlPort;
use afsmc_common::flags;
use afsmc_common::iox::{self, IpcError};
use afsmc_common::time::every;
use afsmc_common::wire::{
    ControlInput, ControllerStatus, ControllerTelemetry, PlantState, WIRE_VERSION,
};
use afsmc_config::{AfterSafeState, Config, Mode};
use afsmc_model::{ControlTick, Controller, Observation, Sensed};

use crate::checkpoint::{self, Checkpointer, Snapshot};
use crate::law::{AnyController, BuildError, LiveParams};
use crate::operator::{self, Action};

/// Why the daemon stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Build(#[from] BuildError),
    #[error(transparent)]
    Checkpoint(#[from] checkpoint::CheckpointError),
    #[error(transparent)]
    Operator(#[from] operator::StartError),
}

const STATUS_INTERVAL_NS: u64 = 1_000_000_000;

/// In realtime, the law is warmed up (law::WarmUp) this long before the next state is
/// due, one period after the last one came: long enough that a late timer still fires
/// before the state, short enough that the caches are still warm when it comes.
const WARM_UP_LEAD_NS: u64 = 100_000;

fn snapshot(law: &AnyController, seq: u64) -> Option<Snapshot> {
    match law {
        AnyController::Afsmc(a) => {
            let (f, g, h) = a.parameters();
            Some(Snapshot {
                theta_f: *f,
                theta_g: *g,
                theta_h: *h,
                seq,
            })
        }
        AnyController::Smc(_) => None,
    }
}

/// Runs until `stop` is raised; returns the final counters.
pub fn run(
    instance: &str,
    config: &Config,
    stop: &AtomicBool,
) -> Result<ControllerStatus, DaemonError> {
    let mut port = ControlPort::open(instance)?;

    // The controller's half of the tick as the in-process loop builds it (law.rs).
    let mut tick = crate::law::control_tick(config)?;
    let mut status = ControllerStatus {
        pid: std::process::id(),
        wire_version: WIRE_VERSION,
        ..ControllerStatus::default()
    };
    let c = &config.controller;
    let checkpointer = if c.checkpoint_file.is_empty() {
        None
    } else {
        let path = PathBuf::from(&c.checkpoint_file);
        if c.resume_from_checkpoint {
            if let (Some(saved), AnyController::Afsmc(a)) =
                (checkpoint::read(&path, instance)?, tick.law_mut())
            {
                a.set_parameters(saved.theta_f, saved.theta_g, saved.theta_h);
                status.resumed_from_checkpoint = 1;
                tracing::info!(
                    after_tick = saved.seq,
                    "θ restored from the checkpoint {}",
                    path.display()
                );
            }
        }
        Some(Checkpointer::start(path, instance))
    };

    // The operator's commands (docs/wire.md §10): served beside the loop, taken at tick
    // boundaries.
    let operator_stop = std::sync::Arc::new(AtomicBool::new(false));
    let (operator, operator_thread) =
        operator::start(instance, config, std::sync::Arc::clone(&operator_stop))?;
    let mut live = LiveParams::of(config);
    let mut estopped = false;

    let lockstep = config.run.mode == Mode::Lockstep;
    let telemetry_wait = Duration::from_millis(config.timing.lockstep_timeout_ms);
    let faults = &config.faults;
    let mut last: Option<(u64, u64)> = None;
    // Rejected samples of the current epoch since the last accepted one.
    let mut rejected_in_gap = 0u64;
    // The epoch whose plant flagged its last tick on the newest state (wire.md §5.8).
    let mut announced_end: Option<u64> = None;
    let mut safe = false;
    let mut batch = [None::<(PlantState, u64)>; iox::SAMPLE_BUFFER];
    let mut next_status_ns = iox::monotonic_ns();
    let mut warm_up = crate::law::WarmUp::new(tick.law());
    // The last observation stepped and when the next state is due after it (realtime).
    let mut warm_up_at: Option<(u64, Observation)> = None;
    let spin_ns = config.realtime.controller_spin_us * 1000;
    // The publication time of the last state taken (for the busy-wait's window).
    let mut last_publish_ns: Option<u64> = None;

    tracing::info!(
        instance,
        controller = c.kind.name(),
        mode = config.run.mode.name(),
        "waiting for state samples"
    );
    while !stop.load(Ordering::Relaxed) {
        let now = iox::monotonic_ns();
        if now >= next_status_ns {
            next_status_ns = now + STATUS_INTERVAL_NS;
            status.in_safe_state = u32::from(safe);
            port.publish_status(status)?;
            if let (Some(cp), Some((_, seq))) = (&checkpointer, last) {
                if let Some(snap) = snapshot(tick.law(), seq) {
                    cp.offer(&snap);
                }
            }
        }
        // In lockstep there is no watchdog: wake now and then only to check the stop flag.
        let timeout = if lockstep {
            Duration::from_millis(100)
        } else {
            Duration::from_nanos(live.watchdog_ns)
        };
        // realtime.controller-spin-us: busy-poll around the moment the next state is
        // expected (one period after the last one's publication), never in lockstep.
        let spin = (spin_ns > 0 && !lockstep)
            .then_some(last_publish_ns)
            .flatten()
            .map(|p| {
                let expected = p + config.timing.period_ns;
                (expected.saturating_sub(spin_ns), expected + spin_ns)
            });
        let wake = match warm_up_at.take() {
            // Wait until shortly before the next state is due, warm the law up, then wait
            // out the rest of the watchdog (busy-polling in its window if so configured).
            Some((at, obs)) if !lockstep && at > now && at - now < live.watchdog_ns => {
                let first = port.wait_for_state(Duration::from_nanos(at - now), None);
                if first == iox::Wake::Timeout {
                    warm_up.run(tick.law(), &obs);
                    let spent = iox::monotonic_ns().saturating_sub(now);
                    port.wait_for_state(
                        Duration::from_nanos(live.watchdog_ns.saturating_sub(spent)),
                        spin,
                    )
                } else {
                    first
                }
            }
            _ => port.wait_for_state(timeout, spin),
        };
        let wake_ns = iox::monotonic_ns();

        let mut count = 0;
        while let Some((sample, from_plant)) = port.receive_state()? {
            if !from_plant {
                // Not the plant pinned at its first state: counted, never used.
                status.foreign_samples += 1;
                continue;
            }
            if count == batch.len() {
                status.skipped_stale += 1;
                batch.copy_within(1.., 0);
                count -= 1;
            }
            batch[count] = Some((sample, wake_ns));
            count += 1;
        }

        if count == 0 {
            let ended = |port: &mut ControlPort| {
                last.is_some_and(|(epoch, _)| {
                    announced_end == Some(epoch) || port.plant_finished(epoch)
                })
            };
            if wake == iox::Wake::Timeout && !lockstep && last.is_some() && !ended(&mut port) {
                // Watchdog: no state for longer than timing.watchdog-ns, and the plant
                // did not announce the end of its run: the plant is lost.
                if !safe {
                    safe = true;
                    status.safe_state_entries += 1;
                    // Said now, not at the next status second: the launcher dates the
                    // entry by the tick it has when it hears of it.
                    next_status_ns = 0;
                    tracing::warn!(
                        watchdog_ns = live.watchdog_ns,
                        safe_u = live.safe_u,
                        "no state sample within the watchdog: safe state"
                    );
                }
                let (epoch, seq) = last.unwrap_or((0, 0));
                port.publish_control(ControlInput {
                    epoch,
                    seq,
                    state_publish_ns: 0,
                    publish_ns: iox::monotonic_ns(),
                    u: live.safe_u,
                    flags: flags::SAFE_STATE,
                    wire_version: WIRE_VERSION,
                })?;
                status.safe_controls += 1;
            }
            continue;
        }
        status.skipped_stale += count as u64 - 1;
        let Some((sample, wake_ns)) = batch[count - 1] else {
            continue;
        };
        last_publish_ns = Some(sample.publish_ns);
        // Queued samples passed over were received, not lost.
        let passed_over = batch[..count - 1]
            .iter()
            .flatten()
            .filter(|(s, _)| s.epoch == sample.epoch)
            .count() as u64;

        // A warm-up state (docs/wire.md §5.1) is answered at once with u = 0 and changes
        // nothing else: no step of the law, no sequence, no telemetry, no watchdog.
        if sample.flags & flags::WARMUP != 0 && sample.wire_version == WIRE_VERSION {
            port.publish_control(ControlInput::answering(&sample, 0.0, flags::WARMUP_ANSWER))?;
            status.warmup_answered += 1;
            continue;
        }
        // Validate, then believe: nothing of a sample (seq, epoch, period) is taken into
        // the loop's state before the whole sample is found valid. A rejected sample
        // changes nothing but its counters (and is recorded, flagged, in telemetry).
        let period_ok = sample.period_ns == config.timing.period_ns;
        // The plant announces its last tick on its state (LAST_TICK): the silence after it
        // is the end of the run, not a lost plant. Any later state of the epoch re-arms.
        if sample.wire_version == WIRE_VERSION && period_ok {
            announced_end = (sample.flags & flags::LAST_TICK != 0).then_some(sample.epoch);
        }
        let observation = if sample.wire_version == WIRE_VERSION && period_ok {
            tick.validate_sensed(sample.seq, &Sensed::of_state(&sample))
        } else {
            None
        };
        if !period_ok {
            status.wrong_period += 1;
            if status.wrong_period == 1 {
                tracing::warn!(
                    plant_period_ns = sample.period_ns,
                    our_period_ns = config.timing.period_ns,
                    "a state of another period: the plant ticks at {} ns, this controller is \
                     configured for {} ns (timing.period-ns); such states are counted and \
                     never answered",
                    sample.period_ns,
                    config.timing.period_ns
                );
            }
        }
        let in_sequence = match last {
            Some((epoch, seq)) if epoch == sample.epoch => {
                if sample.seq == seq {
                    status.duplicates += 1;
                    continue;
                }
                if sample.seq < seq {
                    status.out_of_order += 1;
                    continue;
                }
                Some(sample.seq - seq - 1)
            }
            _ => None,
        };
        if observation.is_some() {
            match (in_sequence, last) {
                (Some(gap), _) => {
                    // Passed-over and rejected samples of the gap were received, not lost.
                    status.lost += gap.saturating_sub(passed_over + rejected_in_gap);
                }
                (None, Some(_)) => {
                    status.epoch_changes += 1;
                    tracing::info!(
                        epoch = sample.epoch,
                        "a new plant epoch: the plant restarted"
                    );
                }
                (None, None) => {}
            }
            rejected_in_gap = 0;
            last = Some((sample.epoch, sample.seq));
        } else if in_sequence.is_some() {
            rejected_in_gap += 1;
        }
        // A well-formed state of this plant, next in its sequence, whose values were
        // rejected (not finite, or beyond the physical limits: a fallen pendulum) is
        // answered at once, flagged REJECTED_STATE, so the plant applies its fallback now
        // instead of waiting out its deadline (in lockstep, the whole lockstep timeout).
        // A state of another version or period, or with a seq out of sequence, is not.
        let next_in_sequence = match in_sequence {
            Some(gap) => gap == rejected_in_gap.saturating_sub(1),
            None => sample.seq == 0,
        };
        if observation.is_none()
            && sample.wire_version == WIRE_VERSION
            && period_ok
            && next_in_sequence
        {
            port.publish_control(ControlInput::answering(
                &sample,
                live.safe_u,
                flags::REJECTED_STATE,
            ))?;
        }
        // A tick boundary: what the operator staged for this tick takes effect now, before
        // the law takes the state (only at an accepted state: a rejected one, whatever
        // its seq, moves nothing).
        let changed = observation.is_some()
            && operator.at_tick(
                sample.epoch,
                sample.seq,
                sample.t_s,
                |action| match action {
                    Action::Retune(params) => {
                        params.apply(&mut tick);
                        live = params;
                    }
                    Action::Stop => {}
                    Action::Estop => estopped = true,
                    Action::Resume => estopped = false,
                },
            );

        let mut row = ControllerTelemetry {
            epoch: sample.epoch,
            seq: sample.seq,
            t_s: sample.t_s,
            x1_rad: sample.x1_rad,
            x2_rad_s: sample.x2_rad_s,
            xd_rad: f64::NAN,
            e_rad: f64::NAN,
            s: f64::NAN,
            u: f64::NAN,
            f_hat: f64::NAN,
            g_hat: f64::NAN,
            h_hat: f64::NAN,
            x3_m: f64::NAN,
            x4_m_s: f64::NAN,
            x3d_m: f64::NAN,
            compute_ns: 0,
            state_age_ns: wake_ns.saturating_sub(sample.publish_ns),
            flags: flags::REJECTED_STATE,
            wire_version: WIRE_VERSION,
        };
        // The controller's half of the tick (afsmc_model::tick): validated above, now step.
        if observation.is_some() {
            if safe {
                safe = false;
                if c.after_safe_state == AfterSafeState::Reset {
                    tick.law_mut().reset();
                }
                tracing::info!(
                    seq = sample.seq,
                    "state samples are back: leaving the safe state"
                );
            }
            if sample.seq == faults.stall_controller_at_tick && faults.stall_controller_ms > 0 {
                std::thread::sleep(Duration::from_millis(faults.stall_controller_ms));
            }
        }
        if estopped && observation.is_some() {
            // An operator's estop: the safe value answers the tick; the law is not
            // stepped, so θ is kept as it was.
            port.publish_control(ControlInput::answering(&sample, live.safe_u, flags::ESTOP))?;
            tick.note_sent(live.safe_u);
            status.answered += 1;
            status.safe_controls += 1;
            // The reference goes on (the tracking error is that of the safe value); the
            // law's quantities were not computed.
            row.xd_rad = live.reference().at(sample.t_s).xd;
            row.e_rad = row.xd_rad - sample.x1_rad;
            row.u = live.safe_u;
            row.flags = flags::ESTOP | if changed { flags::OPERATOR } else { 0 };
            if !port.publish_telemetry(row, lockstep, telemetry_wait, stop)? {
                status.lost_telemetry += 1;
            }
            continue;
        }
        let before = iox::monotonic_ns();
        let answer = observation.map(|obs| tick.step(&obs));
        let compute_ns = iox::monotonic_ns() - before;
        if let Some(obs) = observation {
            let due = wake_ns + config.timing.period_ns;
            warm_up_at = Some((due.saturating_sub(WARM_UP_LEAD_NS), obs));
        }
        if let Some(out) = answer {
            if every(faults.delay_control_every, sample.seq) {
                std::thread::sleep(Duration::from_micros(faults.delay_control_us));
            }
            port.publish_control(ControlInput::answering(&sample, out.u, out.flags))?;
            status.answered += 1;
            row.xd_rad = out.xd;
            row.e_rad = out.e;
            row.s = out.s;
            row.u = out.u;
            row.f_hat = out.f_hat;
            row.g_hat = out.g_hat;
            row.h_hat = out.h_hat;
            row.x3_m = out.cart.x3_m;
            row.x4_m_s = out.cart.x4_m_s;
            row.x3d_m = out.cart.target_m;
            row.compute_ns = compute_ns;
        } else {
            status.rejected += 1;
        }
        row.flags = ControlTick::<AnyController>::flags_of(answer.as_ref())
            | if changed { flags::OPERATOR } else { 0 };
        let recording_from = iox::monotonic_ns();
        if !port.publish_telemetry(row, lockstep, telemetry_wait, stop)? {
            status.lost_telemetry += 1;
        }
        let recording_ns = iox::monotonic_ns() - recording_from;
        status.telemetry_publish_ns_total += recording_ns;
        status.telemetry_publish_ns_max = status.telemetry_publish_ns_max.max(recording_ns);
        flood_telemetry(
            &port,
            &row,
            faults.flood_telemetry_rows,
            lockstep,
            telemetry_wait,
            stop,
        )?;
    }
    operator_stop.store(true, Ordering::Relaxed);
    let _ = operator_thread.join();
    status.final_status = 1;
    status.in_safe_state = u32::from(safe);
    port.publish_status(status)?;
    if let Some(cp) = checkpointer {
        cp.finish(last.and_then(|(_, seq)| snapshot(tick.law(), seq)));
    }
    Ok(status)
}

/// `faults.flood-telemetry-rows`: `n` more rows after the tick's, from this (the pinned)
/// publisher: one repeat of the row, then rows of the epoch `!epoch`, which no plant has.
/// In lockstep they wait for room as the tick's row does, so each reaches the launcher.
fn flood_telemetry(
    port: &ControlPort,
    row: &ControllerTelemetry,
    n: u64,
    lockstep: bool,
    wait: Duration,
    stop: &AtomicBool,
) -> Result<(), IpcError> {
    for i in 0..n {
        let extra = if i == 0 {
            *row
        } else {
            ControllerTelemetry {
                epoch: !row.epoch,
                seq: row.seq.wrapping_mul(n).wrapping_add(i),
                ..*row
            }
        };
        port.publish_telemetry(extra, lockstep, wait, stop)?;
    }
    Ok(())
}
