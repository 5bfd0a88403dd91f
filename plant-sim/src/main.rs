//! `plant-sim`: the simulated inverted pendulum as a process. It owns the clock: in
//! `realtime` it wakes at absolute deadlines k·T, publishes the state, waits for the
//! control up to the control deadline (else applies the fallback and counts a miss) and
//! integrates the tick; in `lockstep` it waits for every answer, without sleeping.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use afsmc_common::plant_port::{PlantPort, StartupError, Take};
use afsmc_common::time::{every, tick_count};
use afsmc_common::wire::{check_instance_name, PlantStatus, PlantTelemetry, WIRE_VERSION};
use afsmc_common::{flags, iox};
use afsmc_config::{Config, ConfigFile, MissedTickPolicy, Mode};
use afsmc_model::{Due, PlantSample, PlantTick, Settled};
use anyhow::Context as _;
use clap::Parser;

#[derive(Parser, Debug)]
#[command(
    name = "plant-sim",
    version,
    about = "The simulated inverted pendulum: owns the clock and publishes the state each tick.",
    long_about = "The simulated inverted pendulum. Normally started by `afsmc run`; alone, it waits \
                  for a controller and a telemetry subscriber on the instance's services, then runs \
                  the configured duration in the configured mode (lockstep or realtime)."
)]
struct Args {
    /// The complete configuration of the run (as `afsmc run` writes it to config.toml).
    /// Default: $AFSMC_CONFIG.
    #[arg(long, env = "AFSMC_CONFIG", value_name = "FILE")]
    config: PathBuf,
    /// Instance name: the services are afsmc/<instance>/…. Default: $AFSMC_INSTANCE.
    #[arg(long, env = "AFSMC_INSTANCE", value_name = "NAME")]
    instance: String,
    /// Log level: error, warn, info, debug, trace. Default: RUST_LOG, else info.
    #[arg(long, value_name = "LEVEL")]
    log_level: Option<String>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    if let Err(e) = afsmc_common::logging::init(args.log_level.as_deref()) {
        eprintln!("plant-sim: {e}");
        return ExitCode::from(2);
    }
    let config = match load(&args) {
        Ok(c) => c,
        Err(e) => {
            tracing::error!("{e:#}");
            return ExitCode::from(2);
        }
    };
    match run(&args.instance, &config) {
        Ok(Ended::Completed) => ExitCode::SUCCESS,
        // Stopped by SIGINT / SIGTERM before the end: 128 + the signal, as a shell reports it.
        Ok(Ended::Signal(sig)) => ExitCode::from(128 + sig as u8),
        Err(e) => {
            tracing::error!("{e:#}");
            ExitCode::from(1)
        }
    }
}

fn load(args: &Args) -> anyhow::Result<Config> {
    check_instance_name(&args.instance)?;
    let file = ConfigFile::read(&args.config)?;
    let config = Config::layered(None, Some(&file))?;
    config.validate()?;
    if config.run.mode == Mode::Inprocess {
        anyhow::bail!("run.mode = \"inprocess\" runs without plant-sim; use lockstep or realtime");
    }
    Ok(config)
}

/// A number that differs at every start of a plant process.
fn new_epoch() -> u64 {
    let wall = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    wall ^ (u64::from(std::process::id()) << 48)
}

/// How the run ended.
enum Ended {
    Completed,
    Signal(i32),
}

fn run(instance: &str, config: &Config) -> anyhow::Result<Ended> {
    let stop = Arc::new(AtomicBool::new(false));
    let terminated = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&stop))
            .context("cannot install the signal handler")?;
    }
    signal_hook::flag::register(signal_hook::consts::SIGTERM, Arc::clone(&terminated))
        .context("cannot install the signal handler")?;
    let period_ns = config.timing.period_ns;
    let epoch = new_epoch();
    let mut port =
        PlantPort::open(instance, period_ns, epoch).context("cannot open the plant's services")?;
    for refusal in afsmc_common::realtime::apply(&config.realtime) {
        tracing::warn!("{refusal}");
    }
    tracing::info!(
        instance,
        epoch,
        mode = config.run.mode.name(),
        "waiting for the controller and the telemetry subscriber"
    );
    let signal_ending = || {
        Ended::Signal(if terminated.load(Ordering::Relaxed) {
            signal_hook::consts::SIGTERM
        } else {
            signal_hook::consts::SIGINT
        })
    };
    match port.wait_for_peers(
        Duration::from_millis(config.timing.startup_timeout_ms),
        config.timing.wait_for_telemetry_subscriber,
        &stop,
    ) {
        // A signal during the handshake is a stop like any other (128 + the signal).
        Err(StartupError::Interrupted) => {
            tracing::info!("stopped by a signal while waiting for the controller");
            return Ok(signal_ending());
        }
        other => other?,
    }

    let lockstep = config.run.mode == Mode::Lockstep;
    let ticks = tick_count(config.run.duration_s, period_ns);
    let lockstep_timeout_ns = config.timing.lockstep_timeout_ms * 1_000_000;
    // A few exchanges that are not ticks, so tick 0 finds everything warm (wire.md §5.1).
    let warmup = config.timing.warmup_exchanges;
    let warmed = port.warm_up(
        warmup,
        (
            config.plant.initial_angle_rad,
            config.plant.initial_rate_rad_s,
        ),
        lockstep.then_some(lockstep_timeout_ns),
        &stop,
    )?;
    tracing::info!(exchanges = warmup, answered = warmed, "warmed up");
    let telemetry_wait = Duration::from_millis(config.timing.lockstep_timeout_ms);
    let mut plant = config.plant_tick();
    let mut counts = Counts {
        warmup: (u64::from(warmup), warmed),
        ..Counts::default()
    };
    tracing::info!(ticks, "running");

    let faults = &config.faults;
    let mut next_status_ns = 0;
    let start_ns = iox::monotonic_ns() + 2 * period_ns;
    let mut k: u64 = 0;
    while k <= ticks {
        if stop.load(Ordering::Relaxed) {
            tracing::info!(tick = k, "stopped by a signal");
            break;
        }
        let now = iox::monotonic_ns();
        if now >= next_status_ns {
            next_status_ns = now + 1_000_000_000;
            counts.publish_status(&mut port, k, false)?;
        }
        let deadline = start_ns + k * period_ns;
        let mut lateness_ns = 0i64;
        if !lockstep {
            iox::sleep_until_ns(deadline);
            let wake = iox::monotonic_ns();
            lateness_ns = wake as i64 - deadline as i64;
            // Overrun past the next deadline: skip the ticks whose deadline has passed.
            if config.timing.missed_tick_policy == MissedTickPolicy::Skip {
                while k < ticks && start_ns + (k + 1) * period_ns <= wake {
                    skip_tick(&mut port, &mut plant, &stop, &mut counts)?;
                    k += 1;
                }
            }
        }
        if k == faults.stall_plant_at_tick && faults.stall_plant_ms > 0 {
            std::thread::sleep(Duration::from_millis(faults.stall_plant_ms));
        }
        // The plant's half of the tick (afsmc_model::tick): the state, the wire, settle.
        let sample = plant.sample();
        // Injected faults: a state not published (the controller never sees tick k), or NaN.
        let dropped = every(faults.drop_state_every, k);
        let x1_published = if every(faults.nan_state_every, k) {
            counts.corrupted += 1;
            f64::NAN
        } else {
            sample.measured[0]
        };
        let published = if dropped {
            counts.dropped += 1;
            iox::monotonic_ns()
        } else {
            // The last tick is announced on its state (LAST_TICK, wire.md §5.8).
            let last = if plant.is_last(&sample) {
                flags::LAST_TICK
            } else {
                0
            };
            port.publish_cart_state(
                k,
                sample.t,
                x1_published,
                sample.measured[1],
                sample.cart_measured,
                sample.state_flags | last,
            )?
        };

        let (answer, round_trip_ns) = if dropped {
            (None, 0)
        } else if lockstep {
            take(&mut port, k, published + lockstep_timeout_ns, &stop)?
        } else if config.timing.delay_ticks == 0 {
            take(
                &mut port,
                k,
                published + config.timing.control_deadline_ns,
                &stop,
            )?
        } else {
            (None, 0)
        };
        let due = if !lockstep && config.timing.delay_ticks == 1 {
            // The answer to k − 1 must have arrived by now (one period after its state).
            Due::Delayed(if k == 0 {
                Some(0.0)
            } else {
                take(&mut port, k - 1, 0, &stop)?.0
            })
        } else {
            Due::ThisTick(answer)
        };
        let settled = plant.settle(&sample, due);
        let stalled = k == faults.stall_plant_at_tick && faults.stall_plant_ms > 0;
        let injected = if dropped || x1_published.is_nan() || stalled {
            flags::INJECTED_FAULT
        } else {
            0
        };
        counts.misses += u64::from(settled.applied.missed);
        counts.actuator_limited += u64::from(settled.flags & flags::ACTUATOR_LIMITED != 0);
        let row = telemetry_row(
            port.epoch(),
            &sample,
            &settled,
            answer,
            round_trip_ns,
            lateness_ns,
            injected,
        );
        if !port.publish_telemetry(row, lockstep, telemetry_wait, &stop)? {
            counts.lost_telemetry += 1;
        }
        if settled.fallen {
            tracing::error!(
                tick = k,
                x1_rad = sample.x[0],
                "the pendulum fell: |x1| passed limits.fallen-angle-rad"
            );
            // Tick k ran (its row is published): the count of ticks is k + 1.
            k += 1;
            break;
        }
        if settled.track_end {
            tracing::error!(
                tick = k,
                x3_m = sample.cart[0],
                "the cart reached the end of its track: |x3| passed plant.track-half-length-m"
            );
            k += 1;
            break;
        }
        k += 1;
    }
    counts.publish_status(&mut port, k, true)?;
    tracing::info!(
        ticks = k,
        deadline_misses = counts.misses,
        skipped_ticks = counts.skipped,
        duplicate_controls = port.counters.duplicates,
        late_controls = port.counters.late,
        lost_telemetry_rows = counts.lost_telemetry,
        actuator_limited_ticks = counts.actuator_limited,
        "finished"
    );
    if stop.load(Ordering::Relaxed) {
        return Ok(signal_ending());
    }
    Ok(Ended::Completed)
}

#[derive(Default)]
struct Counts {
    misses: u64,
    skipped: u64,
    lost_telemetry: u64,
    dropped: u64,
    corrupted: u64,
    /// Ticks whose u the plant's own actuator limit clipped (plant.actuator-u-max).
    actuator_limited: u64,
    /// Warm-up exchanges sent and answered.
    warmup: (u64, u64),
}

impl Counts {
    fn publish_status(
        &self,
        port: &mut PlantPort,
        ticks: u64,
        final_status: bool,
    ) -> anyhow::Result<()> {
        let c = port.counters;
        port.publish_status(PlantStatus {
            pid: std::process::id(),
            wire_version: WIRE_VERSION,
            final_status: u32::from(final_status),
            foreign_controls: port.counters.foreign.min(u64::from(u32::MAX)) as u32,
            epoch: port.epoch(),
            ticks,
            deadline_misses: self.misses,
            skipped_ticks: self.skipped,
            duplicate_controls: c.duplicates,
            late_controls: c.late,
            other_epoch_controls: c.other_epoch,
            safe_state_controls: c.safe_state,
            wrong_version_controls: c.wrong_version,
            lost_telemetry: self.lost_telemetry,
            dropped_states: self.dropped,
            corrupted_states: self.corrupted,
            warmup_exchanges: self.warmup.0,
            warmup_answered: self.warmup.1,
        })?;
        Ok(())
    }
}

/// Takes the control answering `seq` by `deadline_ns`: its u and the round trip.
fn take(
    port: &mut PlantPort,
    seq: u64,
    deadline_ns: u64,
    stop: &AtomicBool,
) -> anyhow::Result<(Option<f64>, u64)> {
    Ok(match port.take_control(seq, deadline_ns, stop)? {
        // The echoed publish time is the plant's own: the round trip needs one clock only.
        Take::Control { input, received_ns } => (
            Some(input.u),
            received_ns.saturating_sub(input.state_publish_ns),
        ),
        Take::Missed | Take::Rejected | Take::Interrupted => (None, 0),
    })
}

/// One row of plant telemetry: what only the plant knows about tick `sample.k`.
fn telemetry_row(
    epoch: u64,
    sample: &PlantSample,
    settled: &Settled,
    answer: Option<f64>,
    round_trip_ns: u64,
    lateness_ns: i64,
    extra_flags: u32,
) -> PlantTelemetry {
    PlantTelemetry {
        epoch,
        seq: sample.k,
        t_s: sample.t,
        x1_rad: sample.x[0],
        x2_rad_s: sample.x[1],
        x3_m: sample.cart[0],
        x4_m_s: sample.cart[1],
        f: sample.f,
        g: sample.g,
        d: sample.d,
        u_applied: settled.applied.u,
        u_received: answer.unwrap_or(f64::NAN),
        round_trip_ns,
        lateness_ns,
        flags: settled.flags | extra_flags,
        wire_version: WIRE_VERSION,
    }
}

/// A tick whose deadline passed while the plant overran: no state is published, the
/// fallback is integrated, and the tick is recorded as missed and skipped.
fn skip_tick(
    port: &mut PlantPort,
    plant: &mut PlantTick,
    stop: &AtomicBool,
    counts: &mut Counts,
) -> anyhow::Result<()> {
    let (sample, settled) = plant.skip();
    counts.misses += 1;
    counts.skipped += 1;
    let row = telemetry_row(port.epoch(), &sample, &settled, None, 0, 0, 0);
    if !port.publish_telemetry(row, false, Duration::ZERO, stop)? {
        counts.lost_telemetry += 1;
    }
    Ok(())
}
