//! The controller daemon's loop: woken by each state sample (no busy wait, no assumed
//! rate), it validates the sample, runs the configured law, publishes the control and its
//! telemetry. Without samples for longer than the watchdog it publishes the safe value,
//! flagged, until samples return. Nothing in the loop allocates, logs per tick or blocks
//! on anything but the listener.
//!
//! Nothing here knows which plant is attached: simulator, Python or hardware bridge
//! speak the same services (docs/wire.md).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use afsmc_common::config::Mode;
use afsmc_common::iox::{self, IpcError, ServiceKind};
use afsmc_common::plant_port::send_telemetry;
use afsmc_common::wire::{
    ControlInput, ControllerTelemetry, PlantState, ServiceNames, WIRE_VERSION,
};
use afsmc_common::{flags, Config};

use crate::law::{AnyController, BuildError, Controller, Observation};

/// Why the daemon stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Build(#[from] BuildError),
    /// The plant ticks at another period than this controller is configured for.
    #[error(
        "the plant's period is {plant_ns} ns but this controller is configured for {ours_ns} ns \
         (timing.period-ns); refusing to run"
    )]
    PeriodMismatch { plant_ns: u64, ours_ns: u64 },
}

/// What the daemon counted, reported at exit.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counters {
    pub answered: u64,
    pub rejected: u64,
    pub lost: u64,
    pub duplicates: u64,
    pub out_of_order: u64,
    /// Samples passed over because a newer one was already queued.
    pub skipped_stale: u64,
    pub safe_state_entries: u64,
    pub safe_controls: u64,
    pub lost_telemetry: u64,
    pub epoch_changes: u64,
}

/// Runs until `stop` is raised.
pub fn run(instance: &str, config: &Config, stop: &AtomicBool) -> Result<Counters, DaemonError> {
    let names = ServiceNames::new(instance);
    let node = iox::create_node(&format!("controller-{instance}"))?;
    let state_service = iox::open_pubsub::<PlantState>(&node, &names.state, ServiceKind::Sample)?;
    let state = iox::subscriber(&state_service, &names.state, ServiceKind::Sample)?;
    let state_event = iox::open_event(&node, &names.state_event)?;
    let state_listener = iox::listener(&state_event, &names.state_event)?;
    let control_service =
        iox::open_pubsub::<ControlInput>(&node, &names.control, ServiceKind::Sample)?;
    let control = iox::publisher(&control_service, &names.control)?;
    let control_event = iox::open_event(&node, &names.control_event)?;
    let control_notifier = iox::notifier(&control_event, &names.control_event)?;
    let telemetry_service = iox::open_pubsub::<ControllerTelemetry>(
        &node,
        &names.controller_telemetry,
        ServiceKind::Telemetry,
    )?;
    let telemetry = iox::publisher(&telemetry_service, &names.controller_telemetry)?;

    let mut law = AnyController::from_config(config)?;
    let lockstep = config.run.mode == Mode::Lockstep;
    let watchdog = Duration::from_nanos(config.timing.watchdog_ns);
    let telemetry_wait = Duration::from_millis(config.timing.lockstep_timeout_ms);
    let mut counters = Counters::default();
    let mut last: Option<(u64, u64)> = None;
    let mut safe = false;
    let mut batch = [None::<(PlantState, u64)>; iox::SAMPLE_BUFFER];

    let publish_control = |input: ControlInput| -> Result<(), IpcError> {
        iox::send(&control, input, &names.control)?;
        control_notifier.notify().map_err(|e| IpcError::Transfer {
            operation: "notify",
            service: names.control_event.clone(),
            detail: format!("{e:?}"),
        })?;
        Ok(())
    };

    tracing::info!(
        instance,
        controller = config.controller.kind.name(),
        mode = config.run.mode.name(),
        "waiting for state samples"
    );
    while !stop.load(Ordering::Relaxed) {
        // In lockstep there is no watchdog: wake now and then only to check the stop flag.
        let timeout = if lockstep {
            Duration::from_millis(100)
        } else {
            watchdog
        };
        let wake = iox::wait_for_event(&state_listener, timeout);
        let wake_ns = iox::monotonic_ns();
        iox::drain(&state_listener);

        let mut count = 0;
        while let Some(sample) = state.receive().map_err(|e| IpcError::Transfer {
            operation: "receive",
            service: names.state.clone(),
            detail: format!("{e:?}"),
        })? {
            if count == batch.len() {
                counters.skipped_stale += 1;
                batch.copy_within(1.., 0);
                count -= 1;
            }
            batch[count] = Some((*sample, wake_ns));
            count += 1;
        }

        if count == 0 {
            if wake == iox::Wake::Timeout && !lockstep && last.is_some() {
                // Watchdog: no state for longer than timing.watchdog-ns.
                if !safe {
                    safe = true;
                    counters.safe_state_entries += 1;
                    tracing::warn!(
                        watchdog_ns = config.timing.watchdog_ns,
                        safe_u = config.controller.safe_u,
                        "no state sample within the watchdog: safe state"
                    );
                }
                let (epoch, seq) = last.unwrap_or((0, 0));
                publish_control(ControlInput {
                    epoch,
                    seq,
                    state_publish_ns: 0,
                    publish_ns: iox::monotonic_ns(),
                    u: config.controller.safe_u,
                    flags: flags::SAFE_STATE,
                    wire_version: WIRE_VERSION,
                })?;
                counters.safe_controls += 1;
            }
            continue;
        }
        counters.skipped_stale += count as u64 - 1;
        let Some((sample, wake_ns)) = batch[count - 1] else {
            continue;
        };
        // Queued samples passed over were received, not lost.
        let passed_over = batch[..count - 1]
            .iter()
            .flatten()
            .filter(|(s, _)| s.epoch == sample.epoch)
            .count() as u64;

        if sample.period_ns != config.timing.period_ns {
            return Err(DaemonError::PeriodMismatch {
                plant_ns: sample.period_ns,
                ours_ns: config.timing.period_ns,
            });
        }
        // Sequence checks within an epoch: never answer an old or repeated sample.
        match last {
            Some((epoch, seq)) if epoch == sample.epoch => {
                if sample.seq == seq {
                    counters.duplicates += 1;
                    continue;
                }
                if sample.seq < seq {
                    counters.out_of_order += 1;
                    continue;
                }
                counters.lost += (sample.seq - seq - 1).saturating_sub(passed_over);
            }
            Some(_) => {
                counters.epoch_changes += 1;
                tracing::info!(
                    epoch = sample.epoch,
                    "a new plant epoch: the plant restarted"
                );
            }
            None => {}
        }
        last = Some((sample.epoch, sample.seq));

        let valid = sample.wire_version == WIRE_VERSION
            && config.limits.accepts(sample.x1_rad, sample.x2_rad_s);
        let state_age_ns = wake_ns.saturating_sub(sample.publish_ns);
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
            compute_ns: 0,
            state_age_ns,
            flags: flags::REJECTED_STATE,
            wire_version: WIRE_VERSION,
        };
        if valid {
            if safe {
                safe = false;
                tracing::info!(
                    seq = sample.seq,
                    "state samples are back: leaving the safe state"
                );
            }
            let before = iox::monotonic_ns();
            // t_k from the integer seq and the period, as the plant computes it.
            let t = afsmc_common::time::tick_time_s(sample.seq, config.timing.period_ns);
            let out = law.step(&Observation {
                k: sample.seq,
                t,
                x1: sample.x1_rad,
                x2: sample.x2_rad_s,
            });
            let compute_ns = iox::monotonic_ns() - before;
            publish_control(ControlInput {
                epoch: sample.epoch,
                seq: sample.seq,
                state_publish_ns: sample.publish_ns,
                publish_ns: iox::monotonic_ns(),
                u: out.u,
                flags: out.flags,
                wire_version: WIRE_VERSION,
            })?;
            counters.answered += 1;
            row.xd_rad = out.xd;
            row.e_rad = out.e;
            row.s = out.s;
            row.u = out.u;
            row.f_hat = out.f_hat;
            row.g_hat = out.g_hat;
            row.h_hat = out.h_hat;
            row.compute_ns = compute_ns;
            row.flags = out.flags;
        } else {
            counters.rejected += 1;
        }
        if !send_telemetry(
            &telemetry,
            &telemetry_service,
            row,
            &names.controller_telemetry,
            lockstep,
            telemetry_wait,
            stop,
        )? {
            counters.lost_telemetry += 1;
        }
    }
    Ok(counters)
}
