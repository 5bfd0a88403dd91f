//! The bare-IPC probe of `afsmc soak`: the loop's round trip with nothing of ours in it.
//!
//! Two threads of the launcher play plant and controller with no law, no telemetry and no
//! checks: the "ping" thread wakes at absolute deadlines on the plant's own tick grid,
//! publishes a [`PlantState`] and notifies; the "echo" thread, woken by that event as the
//! controller is, answers with a [`ControlInput`] and notifies back; the ping thread waits
//! for it with the plant's control deadline and records the round trip exactly as the
//! plant does (answer received − state published, on CLOCK_MONOTONIC). Same message types
//! (so the same sizes), same service options (`common::iox`), same wake-up path (an
//! iceoryx2 event waited on with `ppoll`), same CPUs, policy and priority as the plant
//! and the controller, same busy-wait when `realtime.controller-spin-us` asks for one.
//!
//! Its services are the instance's (`afsmc/<instance>/ipc-probe/…`, nodes
//! `ipc-probe-<instance>` and `ipc-probe-echo-<instance>`) and go when its threads end.
//!
//! Before it starts, the ping thread reads the plant's first states (a subscriber held for
//! a few dozen ticks, then dropped) to find the plant's grid: tick k of the first epoch is
//! due at `origin + k·T`. The probe then exchanges at `origin + k·T + offset`: half a
//! period after the plant's deadlines (`interleaved`, the default) or at them
//! (`concurrent`). The attribution of misses maps the timer probe's stalls onto the same
//! grid.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use afsmc_common::flags;
use afsmc_common::iox::{self, IpcError, ServiceKind, Wake};
use afsmc_common::realtime::RealtimeConfig;
use afsmc_common::wire::{ControlInput, PlantState, ServiceNames, WIRE_VERSION};
use afsmc_config::{Config, IpcProbeMode};
use iceoryx2::service::port_factory::PortFactory as _;

use crate::timing::Hist;

/// The plant's tick grid, as found from its first states.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Grid {
    /// The plant's epoch the grid is of (a restarted plant has another grid).
    pub epoch: u64,
    /// CLOCK_MONOTONIC (ns) of tick 0's deadline: tick k is due at `origin_ns + k·T`.
    pub origin_ns: u64,
}

/// States read to find the grid (the earliest publication of them is taken as on time).
const GRID_STATES: usize = 50;

/// What the bare-IPC probe measured.
#[derive(Clone, Debug)]
pub struct IpcProbe {
    pub mode: IpcProbeMode,
    /// Its exchanges' offset from the plant's deadlines (ns).
    pub offset_ns: u64,
    pub grid: Option<Grid>,
    /// State published → answer received (ns), of the exchanges answered in time.
    pub round_trip: Hist,
    /// Exchanges made (states published) after the warm-up.
    pub exchanges: u64,
    /// Of those, answered within the control deadline.
    pub answered: u64,
    /// Of those, not answered within it.
    pub missed: u64,
    /// Grid points passed without an exchange (the thread woke after the next one was due).
    pub skipped: u64,
    /// Why the probe could not run, if it could not.
    pub failure: Option<String>,
}

impl IpcProbe {
    fn new(mode: IpcProbeMode, offset_ns: u64) -> Self {
        Self {
            mode,
            offset_ns,
            grid: None,
            round_trip: Hist::new(false),
            exchanges: 0,
            answered: 0,
            missed: 0,
            skipped: 0,
            failure: None,
        }
    }
}

/// The probe's service names under the instance's.
struct ProbeNames {
    state: String,
    state_event: String,
    control: String,
    control_event: String,
}

impl ProbeNames {
    fn new(instance: &str) -> Self {
        let base = format!("afsmc/{instance}/ipc-probe");
        Self {
            state: format!("{base}/state"),
            state_event: format!("{base}/state/event"),
            control: format!("{base}/control"),
            control_event: format!("{base}/control/event"),
        }
    }
}

/// Runs the probe until `stop` (the run's end): finds the plant's grid, then (unless
/// `soak.ipc-probe = "off"`) exchanges once a period on it. Never fails the run: what
/// goes wrong is in `failure`.
pub fn run(config: &Config, instance: &str, stop: &AtomicBool) -> IpcProbe {
    let period = config.timing.period_ns;
    let mode = config.soak.ipc_probe;
    let offset_ns = match mode {
        IpcProbeMode::Interleaved => period / 2,
        IpcProbeMode::Concurrent | IpcProbeMode::Off => 0,
    };
    let mut probe = IpcProbe::new(mode, offset_ns);
    // The plant's CPU, policy and priority (memory locking is the process's business).
    let rt = RealtimeConfig {
        mlockall: false,
        ..config.realtime.clone()
    };
    let _ = afsmc_common::realtime::apply(&rt);
    if let Err(e) = exchange(config, instance, stop, &mut probe) {
        probe.failure = Some(format!("{e:#}"));
    }
    probe
}

fn exchange(
    config: &Config,
    instance: &str,
    stop: &AtomicBool,
    probe: &mut IpcProbe,
) -> Result<(), IpcError> {
    let period = config.timing.period_ns;
    let node = iox::create_node(&format!("ipc-probe-{instance}"))?;
    let names = ProbeNames::new(instance);
    let echo_stop = Arc::new(AtomicBool::new(false));
    let echo = if probe.mode == IpcProbeMode::Off {
        None
    } else {
        let (config, instance, echo_stop) =
            (config.clone(), instance.to_string(), Arc::clone(&echo_stop));
        Some(std::thread::spawn(move || {
            echo(&config, &instance, &echo_stop)
        }))
    };
    let result = (|| {
        probe.grid = find_grid(&node, instance, config, stop)?;
        if probe.mode == IpcProbeMode::Off {
            return Ok(());
        }
        let (state_service, state) =
            iox::open_publisher::<PlantState>(&node, &names.state, ServiceKind::Sample)?;
        let (_, state_notifier) = iox::open_notifier(&node, &names.state_event)?;
        let (_, control) =
            iox::open_subscriber::<ControlInput>(&node, &names.control, ServiceKind::Sample)?;
        let (_, control_listener) = iox::open_listener(&node, &names.control_event)?;
        // The echo is ready once it subscribes (bounded: the start-up timeout).
        let ready_by = iox::monotonic_ns() + config.timing.startup_timeout_ms * 1_000_000;
        while state_service.dynamic_config().number_of_subscribers() == 0 {
            if stop.load(Ordering::Relaxed) || iox::monotonic_ns() > ready_by {
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let origin = probe.grid.map_or_else(iox::monotonic_ns, |g| g.origin_ns);
        let first = (iox::monotonic_ns().saturating_sub(origin)) / period + 2;
        let warmup = u64::from(config.timing.warmup_exchanges);
        let mut k = first;
        let mut seq = 0u64;
        while !stop.load(Ordering::Relaxed) {
            let deadline = origin + k * period + probe.offset_ns;
            iox::sleep_until_ns(deadline);
            let publish_ns = iox::monotonic_ns();
            iox::send(
                &state,
                PlantState {
                    epoch: 1,
                    seq,
                    period_ns: period,
                    publish_ns,
                    t_s: 0.0,
                    x1_rad: 0.0,
                    x2_rad_s: 0.0,
                    x3_m: f64::NAN,
                    x4_m_s: f64::NAN,
                    flags: 0,
                    wire_version: WIRE_VERSION,
                },
                &names.state,
            )?;
            iox::notify(&state_notifier, &names.state_event)?;
            let control_deadline = publish_ns + config.timing.control_deadline_ns;
            let answer = take(&control, &control_listener, &names, seq, control_deadline)?;
            if seq >= warmup {
                probe.exchanges += 1;
                match answer {
                    Some(rt) => {
                        probe.answered += 1;
                        probe.round_trip.record(rt as i64);
                    }
                    None => probe.missed += 1,
                }
            }
            seq += 1;
            k += 1;
            // Like the plant: after an overrun, the next grid point still ahead.
            let now = iox::monotonic_ns();
            let next = origin + k * period + probe.offset_ns;
            if now > next {
                let ahead = (now - origin - probe.offset_ns) / period + 1;
                probe.skipped += ahead - k;
                k = ahead;
            }
        }
        Ok(())
    })();
    echo_stop.store(true, Ordering::Relaxed);
    if let Some(t) = echo {
        match t.join() {
            Ok(Err(e)) if result.is_ok() => return Err(e),
            _ => {}
        }
    }
    result
}

/// The answer to `seq` by `deadline_ns`: its round trip (ns), or `None` (missed).
fn take(
    control: &iceoryx2::port::subscriber::Subscriber<
        iceoryx2::prelude::ipc::Service,
        ControlInput,
        (),
    >,
    listener: &iceoryx2::port::listener::Listener<iceoryx2::prelude::ipc::Service>,
    names: &ProbeNames,
    seq: u64,
    deadline_ns: u64,
) -> Result<Option<u64>, IpcError> {
    loop {
        while let Some(input) = iox::receive(control, &names.control)? {
            let received_ns = iox::monotonic_ns();
            if input.seq == seq {
                return Ok((received_ns <= deadline_ns)
                    .then(|| received_ns.saturating_sub(input.state_publish_ns)));
            }
        }
        let now = iox::monotonic_ns();
        if now >= deadline_ns {
            return Ok(None);
        }
        let ready = || control.has_samples().unwrap_or(false);
        if wait_for(
            listener,
            Duration::from_nanos(deadline_ns - now),
            None,
            ready,
        ) == Wake::Interrupted
        {
            return Ok(None);
        }
    }
}

fn wait_for(
    listener: &iceoryx2::port::listener::Listener<iceoryx2::prelude::ipc::Service>,
    timeout: Duration,
    spin: Option<(u64, u64)>,
    ready: impl Fn() -> bool,
) -> Wake {
    match spin {
        Some((from, until)) => iox::wait_for_event_spinning(listener, timeout, from, until, ready),
        None => iox::wait_for_event(listener, timeout, ready),
    }
}

/// The controller's part: on the controller's CPU with its policy, woken by the state
/// event (with the controller's busy-wait, if any), it answers the newest state.
fn echo(config: &Config, instance: &str, stop: &AtomicBool) -> Result<(), IpcError> {
    let _ = afsmc_common::realtime::apply(&RealtimeConfig {
        mlockall: false,
        ..config.realtime.for_controller()
    });
    let node = iox::create_node(&format!("ipc-probe-echo-{instance}"))?;
    let names = ProbeNames::new(instance);
    let (_, state) = iox::open_subscriber::<PlantState>(&node, &names.state, ServiceKind::Sample)?;
    let (_, state_listener) = iox::open_listener(&node, &names.state_event)?;
    let (_, control) =
        iox::open_publisher::<ControlInput>(&node, &names.control, ServiceKind::Sample)?;
    let (_, control_notifier) = iox::open_notifier(&node, &names.control_event)?;
    let period = config.timing.period_ns;
    let spin_ns = config.realtime.controller_spin_us * 1000;
    let timeout = Duration::from_nanos(config.timing.watchdog_ns);
    let mut last_publish_ns: Option<u64> = None;
    while !stop.load(Ordering::Relaxed) {
        let spin = (spin_ns > 0).then_some(last_publish_ns).flatten().map(|p| {
            let expected = p + period;
            (expected.saturating_sub(spin_ns), expected + spin_ns)
        });
        let _ = wait_for(&state_listener, timeout, spin, || {
            state.has_samples().unwrap_or(false)
        });
        let mut newest = None;
        while let Some(s) = iox::receive(&state, &names.state)? {
            newest = Some(s);
        }
        if let Some(s) = newest {
            last_publish_ns = Some(s.publish_ns);
            iox::send(
                &control,
                ControlInput::answering(&s, 0.0, 0),
                &names.control,
            )?;
            iox::notify(&control_notifier, &names.control_event)?;
        }
    }
    Ok(())
}

/// Reads the plant's first [`GRID_STATES`] states of one epoch (warm-up states aside) and
/// takes the earliest `publish − k·T` as the grid's origin: the plant publishes a little
/// after each deadline, never before. Waits at most the start-up timeout plus a second.
fn find_grid(
    node: &iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
    instance: &str,
    config: &Config,
    stop: &AtomicBool,
) -> Result<Option<Grid>, IpcError> {
    let names = ServiceNames::new(instance);
    let period = config.timing.period_ns;
    let service = iox::open_pubsub::<PlantState>(node, &names.state, ServiceKind::Sample)?;
    let subscriber = iox::subscriber(&service, &names.state, ServiceKind::Sample)?;
    let give_up = iox::monotonic_ns() + (config.timing.startup_timeout_ms + 1000) * 1_000_000;
    let mut epoch = None;
    let mut origin = u64::MAX;
    let mut seen = 0;
    while seen < GRID_STATES && !stop.load(Ordering::Relaxed) && iox::monotonic_ns() < give_up {
        while let Some(s) = iox::receive(&subscriber, &names.state)? {
            if s.flags & flags::WARMUP != 0 || s.seq >= flags::WARMUP_SEQ_BASE {
                continue;
            }
            if *epoch.get_or_insert(s.epoch) != s.epoch {
                continue;
            }
            origin = origin.min(s.publish_ns.saturating_sub(s.seq.saturating_mul(period)));
            seen += 1;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(epoch.filter(|_| seen > 0).map(|epoch| Grid {
        epoch,
        origin_ns: origin,
    }))
}
