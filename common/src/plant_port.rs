//! The plant side of the protocol, as a library: what `plant-sim` uses to speak to the
//! controller, and what a Rust hardware-in-the-loop bridge can use unchanged
//! (docs/hil.md §3, docs/wire.md §5).
//!
//! A bridge's whole loop, with the rig stubbed as `read_sensors` and `write_actuator`
//! (`delay-ticks` = 0, realtime; `plant-sim/src/main.rs` adds lockstep, one tick of
//! delay, skipped ticks and the status every second):
//!
//! ```no_run
//! use std::sync::atomic::AtomicBool;
//! use std::time::Duration;
//! use afsmc_common::plant_port::{PlantPort, Take};
//! use afsmc_common::time::{tick_count, tick_time_s};
//! use afsmc_common::wire::{PlantStatus, PlantTelemetry, WIRE_VERSION};
//! use afsmc_common::{flags, iox};
//! # fn read_sensors() -> (f64, f64) { (0.05, 0.0) }
//! # fn write_actuator(_u: f64) {}
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! // A bridge reads these from the run's config.toml (timing.period-ns,
//! // timing.control-deadline-ns, timing.startup-timeout-ms, run.duration-s).
//! let (period_ns, control_deadline_ns, startup_timeout_ms, duration_s) =
//!     (1_000_000, 800_000, 10_000, 20.0);
//! let (instance, epoch) = ("demo", 42);
//! let stop = AtomicBool::new(false); // raised by SIGINT / SIGTERM (e.g. signal-hook)
//! let mut port = PlantPort::open(instance, period_ns, epoch)?;
//! port.wait_for_peers(Duration::from_millis(startup_timeout_ms), true, &stop)?;
//! let mut last_u = 0.0; // the fallback: hold the last u applied
//! let ticks = tick_count(duration_s, period_ns);
//! let mut misses = 0;
//! let start = iox::monotonic_ns() + 2 * period_ns;
//! for k in 0..=ticks {
//!     let deadline = start + k * period_ns;
//!     iox::sleep_until_ns(deadline);
//!     let lateness_ns = iox::monotonic_ns() as i64 - deadline as i64;
//!     let (x1, x2) = read_sensors();
//!     let t_s = tick_time_s(k, period_ns);
//!     let published = port.publish_state(k, t_s, x1, x2, 0)?;
//!     let control_deadline = published + control_deadline_ns;
//!     let (answer, round_trip_ns) = match port.take_control(k, control_deadline, &stop)? {
//!         Take::Control { input, received_ns } => {
//!             (Some(input.u), received_ns.saturating_sub(input.state_publish_ns))
//!         }
//!         Take::Missed | Take::Rejected | Take::Interrupted => (None, 0),
//!     };
//!     let missed = !answer.is_some_and(f64::is_finite);
//!     let u = if missed { last_u } else { answer.unwrap_or(last_u) };
//!     last_u = u;
//!     write_actuator(u);
//!     misses += u64::from(missed);
//!     let row = PlantTelemetry {
//!         epoch,
//!         seq: k,
//!         t_s,
//!         x1_rad: x1,
//!         x2_rad_s: x2,
//!         // This rig sends no cart (a cart-pole rig publishes x3 and x4 with
//!         // publish_cart_state and the CART_*_MEASURED bits).
//!         x3_m: f64::NAN,
//!         x4_m_s: f64::NAN,
//!         // What a rig without a model does not know (the plots skip NaN).
//!         f: f64::NAN,
//!         g: f64::NAN,
//!         d: f64::NAN,
//!         u_applied: u,
//!         u_received: answer.unwrap_or(f64::NAN),
//!         round_trip_ns,
//!         lateness_ns,
//!         flags: if missed { flags::DEADLINE_MISS } else { 0 },
//!         wire_version: WIRE_VERSION,
//!     };
//!     port.publish_telemetry(row, false, Duration::ZERO, &stop)?;
//!     // … and a PlantStatus (final_status 0) at least once a second.
//! }
//! let c = port.counters;
//! port.publish_status(PlantStatus {
//!     pid: std::process::id(),
//!     wire_version: WIRE_VERSION,
//!     final_status: 1,
//!     epoch,
//!     ticks: ticks + 1,
//!     deadline_misses: misses,
//!     duplicate_controls: c.duplicates,
//!     late_controls: c.late,
//!     other_epoch_controls: c.other_epoch,
//!     safe_state_controls: c.safe_state,
//!     wrong_version_controls: c.wrong_version,
//!     ..PlantStatus::default()
//! })?;
//! # Ok(()) }
//! ```
//!
//! [`PlantPort`] holds iceoryx2 `ipc` ports, which are not `Send`: open and use it on the
//! thread that runs the tick.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubService;

use crate::flags;
use crate::iox::{self, IpcError, ServiceKind};
use crate::services::{InstanceServices, PeerPin};
use crate::wire::{
    ControlInput, PlantState, PlantStatus, PlantTelemetry, ServiceNames, WIRE_VERSION,
};

/// Which peers are connected to the plant's services.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Peers {
    /// A subscriber on the state service (the controller).
    pub state_subscriber: bool,
    /// A listener on the state event (the controller waits on it).
    pub state_listener: bool,
    /// A publisher on the control service (the controller).
    pub control_publisher: bool,
    /// A subscriber on the plant telemetry (the launcher).
    pub telemetry_subscriber: bool,
}

impl Peers {
    /// What is still missing, in words; empty when everyone is there.
    pub fn missing(&self) -> Vec<&'static str> {
        self.missing_of(true)
    }

    /// What is still missing, the telemetry subscriber only if `telemetry` asks for it.
    pub fn missing_of(&self, telemetry: bool) -> Vec<&'static str> {
        let mut m = Vec::new();
        if !self.state_subscriber || !self.state_listener || !self.control_publisher {
            m.push(
                "the controller (a subscriber and listener on the state, a publisher of controls)",
            );
        }
        if telemetry && !self.telemetry_subscriber {
            m.push("the launcher's telemetry subscriber (timing.wait-for-telemetry-subscriber)");
        }
        m
    }
}

/// Why the plant could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartupError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The peers did not connect within the start-up timeout.
    #[error("no tick published: after {waited_ms} ms still waiting for {}", .missing.join(" and "))]
    PeersMissing {
        waited_ms: u64,
        missing: Vec<&'static str>,
    },
    /// Stopped by a signal while waiting.
    #[error("stopped by a signal while waiting for the peers")]
    Interrupted,
}

/// What [`PlantPort::take_control`] got.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Take {
    /// The first control answering (epoch, seq), and when it was received (CLOCK_MONOTONIC ns).
    Control {
        input: ControlInput,
        received_ns: u64,
    },
    /// No control for that seq by the deadline.
    Missed,
    /// The controller rejected that state (not finite, or beyond its physical limits, as
    /// a fallen pendulum is) and said so at once, flagged REJECTED_STATE, with no output
    /// of its law: the tick has no control, and the fallback applies now.
    Rejected,
    /// The stop flag was raised while waiting.
    Interrupted,
}

/// Counters of what arrived that was not the answer being waited for.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ControlCounters {
    /// A second control for a seq already answered.
    pub duplicates: u64,
    /// A control for an older seq that came after its tick was settled.
    pub late: u64,
    /// Controls for another plant epoch.
    pub other_epoch: u64,
    /// Safe-state controls (the controller's watchdog; they answer no tick).
    pub safe_state: u64,
    /// Controls whose layout version differs.
    pub wrong_version: u64,
    /// Controls from a publisher other than the pinned controller (never applied).
    pub foreign: u64,
}

/// The plant's end of an instance's services.
#[allow(missing_debug_implementations)]
pub struct PlantPort {
    names: ServiceNames,
    epoch: u64,
    period_ns: u64,
    state: Publisher<ipc::Service, PlantState, ()>,
    state_notifier: Notifier<ipc::Service>,
    control: Subscriber<ipc::Service, ControlInput, ()>,
    control_listener: Listener<ipc::Service>,
    telemetry: Publisher<ipc::Service, PlantTelemetry, ()>,
    status: Publisher<ipc::Service, PlantStatus, ()>,
    /// The last seq whose control was taken.
    answered: Option<u64>,
    /// An answer to a later seq than the one being looked for, kept for its own tick: with
    /// `delay-ticks` = 1 the answer to k can arrive while the plant looks for k − 1.
    early: Option<(ControlInput, u64)>,
    pub counters: ControlCounters,
    /// The controller's control publisher, pinned at its first control.
    controller: PeerPin,
    // Declared last: dropped after every port.
    services: InstanceServices,
}

impl PlantPort {
    /// Opens (or creates) the services of `instance` as the plant of epoch `epoch`.
    pub fn open(instance: &str, period_ns: u64, epoch: u64) -> Result<Self, IpcError> {
        let services = InstanceServices::open(&format!("plant-{instance}"), instance)?;
        let n = services.names.clone();
        let state = iox::publisher(&services.state, &n.state)?;
        let state_notifier = iox::notifier(&services.state_event, &n.state_event)?;
        let control = iox::subscriber(&services.control, &n.control, ServiceKind::Sample)?;
        let control_listener = iox::listener(&services.control_event, &n.control_event)?;
        let telemetry = iox::publisher(&services.plant_telemetry, &n.plant_telemetry)?;
        let status = iox::publisher(&services.plant_status, &n.plant_status)?;
        Ok(Self {
            names: n,
            epoch,
            period_ns,
            state,
            state_notifier,
            control,
            control_listener,
            telemetry,
            status,
            answered: None,
            early: None,
            counters: ControlCounters::default(),
            controller: PeerPin::default(),
            services,
        })
    }

    /// This plant's epoch.
    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// Who is connected now.
    pub fn peers(&self) -> Peers {
        Peers {
            state_subscriber: self.services.state.dynamic_config().number_of_subscribers() > 0,
            state_listener: self
                .services
                .state_event
                .dynamic_config()
                .number_of_listeners()
                > 0,
            control_publisher: self
                .services
                .control
                .dynamic_config()
                .number_of_publishers()
                > 0,
            telemetry_subscriber: self
                .services
                .plant_telemetry
                .dynamic_config()
                .number_of_subscribers()
                > 0,
        }
    }

    /// Waits until the controller (and, with `telemetry`, a telemetry subscriber) is
    /// connected (the start-up handshake), polling every millisecond, at most `timeout`.
    pub fn wait_for_peers(
        &self,
        timeout: Duration,
        telemetry: bool,
        stop: &AtomicBool,
    ) -> Result<(), StartupError> {
        let start = iox::monotonic_ns();
        loop {
            let peers = self.peers();
            if peers.missing_of(telemetry).is_empty() {
                return Ok(());
            }
            if stop.load(Ordering::Relaxed) {
                return Err(StartupError::Interrupted);
            }
            let waited = iox::monotonic_ns() - start;
            if waited >= timeout.as_nanos() as u64 {
                return Err(StartupError::PeersMissing {
                    waited_ms: waited / 1_000_000,
                    missing: peers.missing_of(telemetry),
                });
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Publishes the state of tick `seq` of a plant that sends no cart (x3 and x4 NaN,
    /// neither CART_*_MEASURED bit) and wakes the controller; returns the publish time.
    pub fn publish_state(
        &mut self,
        seq: u64,
        t_s: f64,
        x1_rad: f64,
        x2_rad_s: f64,
        flag_bits: u32,
    ) -> Result<u64, IpcError> {
        self.publish_cart_state(seq, t_s, x1_rad, x2_rad_s, [f64::NAN; 2], flag_bits)
    }

    /// Publishes the state of tick `seq` with the cart's [x3 (m), x4 (m/s)] (NaN where not
    /// measured; `flag_bits` says which are, with CART_POSITION_MEASURED and
    /// CART_VELOCITY_MEASURED) and wakes the controller; returns the publish time.
    pub fn publish_cart_state(
        &mut self,
        seq: u64,
        t_s: f64,
        x1_rad: f64,
        x2_rad_s: f64,
        [x3_m, x4_m_s]: [f64; 2],
        flag_bits: u32,
    ) -> Result<u64, IpcError> {
        let publish_ns = iox::monotonic_ns();
        let state = PlantState {
            epoch: self.epoch,
            seq,
            period_ns: self.period_ns,
            publish_ns,
            t_s,
            x1_rad,
            x2_rad_s,
            x3_m,
            x4_m_s,
            flags: flag_bits,
            wire_version: WIRE_VERSION,
        };
        iox::send(&self.state, state, &self.names.state)?;
        iox::notify(&self.state_notifier, &self.names.state_event)?;
        Ok(publish_ns)
    }

    /// Looks through the controls received so far for the answer to `seq`.
    fn scan(&mut self, seq: u64) -> Result<Option<(ControlInput, u64)>, IpcError> {
        let mut found = None;
        match self.early.take() {
            Some(early) if early.0.seq == seq => found = Some(early),
            Some(early) if early.0.seq > seq => self.early = Some(early),
            Some(_) => self.counters.late += 1,
            None => {}
        }
        while let Some((input, from)) = iox::receive_from(&self.control, &self.names.control)? {
            let received_ns = iox::monotonic_ns();
            let kept = self.early.map(|(e, _)| e.seq);
            let control = &self.services.control;
            if !self.controller.admit(from, || iox::publisher_ids(control)) {
                // Not the controller pinned at the handshake: never applied.
                self.counters.foreign += 1;
            } else if input.wire_version != WIRE_VERSION {
                self.counters.wrong_version += 1;
            } else if input.flags & flags::WARMUP_ANSWER != 0 {
                // The answer to a warm-up state: taken only while warming up, for its seq.
                if input.seq == seq && input.epoch == self.epoch && found.is_none() {
                    found = Some((input, received_ns));
                }
            } else if seq >= flags::WARMUP_SEQ_BASE {
                // Warming up: a control that answers a tick cannot be for us yet.
                self.counters.late += 1;
            } else if input.flags & flags::SAFE_STATE != 0 {
                self.counters.safe_state += 1;
            } else if input.epoch != self.epoch {
                self.counters.other_epoch += 1;
            } else if input.seq == seq && found.is_none() {
                found = Some((input, received_ns));
            } else if input.seq == seq
                || Some(input.seq) == self.answered
                || Some(input.seq) == kept
            {
                self.counters.duplicates += 1;
            } else if input.seq > seq && kept.is_none() {
                // The answer to a later tick, before that tick looks for it (delay-ticks = 1).
                self.early = Some((input, received_ns));
            } else {
                // An answer to a tick already settled by its deadline.
                self.counters.late += 1;
            }
        }
        Ok(found)
    }

    /// Waits for the first control answering `seq` of this epoch until `deadline_ns`
    /// (CLOCK_MONOTONIC); a control seen after the deadline is late and the tick missed.
    /// `deadline_ns` = 0 only looks at what has already arrived.
    pub fn take_control(
        &mut self,
        seq: u64,
        deadline_ns: u64,
        stop: &AtomicBool,
    ) -> Result<Take, IpcError> {
        loop {
            if let Some((input, received_ns)) = self.scan(seq)? {
                if received_ns > deadline_ns && deadline_ns > 0 {
                    // It came, but after the deadline: the tick is missed.
                    self.counters.late += 1;
                    return Ok(Take::Missed);
                }
                self.answered = Some(seq);
                if input.flags & flags::REJECTED_STATE != 0 {
                    return Ok(Take::Rejected);
                }
                return Ok(Take::Control { input, received_ns });
            }
            let now = iox::monotonic_ns();
            if now >= deadline_ns {
                return Ok(Take::Missed);
            }
            let control = &self.control;
            if let iox::Wake::Interrupted = iox::wait_for_event(
                &self.control_listener,
                Duration::from_nanos(deadline_ns - now),
                || control.has_samples().unwrap_or(false),
            ) {
                if stop.load(Ordering::Relaxed) {
                    return Ok(Take::Interrupted);
                }
            }
        }
    }

    /// The warm-up before tick 0 (docs/wire.md §5.1): `exchanges` states flagged WARMUP,
    /// at the true state `(x1, x2)`, each answered by the controller without a step of its
    /// law, one period apart in realtime (back to back in lockstep), so that the first
    /// ticks find the connections, the caches and the scheduler's path warm. Returns how
    /// many were answered within a period (within `lockstep_timeout_ns` in lockstep).
    pub fn warm_up(
        &mut self,
        exchanges: u32,
        state: (f64, f64),
        lockstep_timeout_ns: Option<u64>,
        stop: &AtomicBool,
    ) -> Result<u64, IpcError> {
        let mut answered = 0;
        let mut next = iox::monotonic_ns();
        for i in 0..u64::from(exchanges) {
            if stop.load(Ordering::Relaxed) {
                break;
            }
            if lockstep_timeout_ns.is_none() {
                iox::sleep_until_ns(next);
                next += self.period_ns;
            }
            let seq = flags::WARMUP_SEQ_BASE + i;
            let published = self.publish_state(seq, 0.0, state.0, state.1, flags::WARMUP)?;
            let deadline = published + lockstep_timeout_ns.unwrap_or(self.period_ns);
            if let Take::Control { .. } = self.take_control(seq, deadline, stop)? {
                answered += 1;
            }
        }
        // What the warm-up left is not a tick's business.
        self.answered = None;
        self.early = None;
        Ok(answered)
    }

    /// Publishes the plant's counters (at least once a second and at exit).
    pub fn publish_status(&self, status: PlantStatus) -> Result<(), IpcError> {
        iox::send(&self.status, status, &self.names.plant_status).map(|_| ())
    }

    /// Publishes one row of plant telemetry. With `wait` (lockstep) it retries while the
    /// subscriber's buffer is full, up to `wait_limit`; returns false if the row was dropped.
    pub fn publish_telemetry(
        &self,
        row: PlantTelemetry,
        wait: bool,
        wait_limit: Duration,
        stop: &AtomicBool,
    ) -> Result<bool, IpcError> {
        send_telemetry(
            &self.telemetry,
            &self.services.plant_telemetry,
            row,
            &self.names.plant_telemetry,
            wait,
            wait_limit,
            stop,
        )
    }
}

/// Sends a telemetry row; with `wait`, retries while every subscriber's buffer is full.
pub fn send_telemetry<T>(
    publisher: &Publisher<ipc::Service, T, ()>,
    service: &PubSubService<ipc::Service, T, ()>,
    row: T,
    name: &str,
    wait: bool,
    wait_limit: Duration,
    stop: &AtomicBool,
) -> Result<bool, IpcError>
where
    T: std::fmt::Debug + ZeroCopySend + Copy + 'static,
{
    let start = iox::monotonic_ns();
    loop {
        if iox::send(publisher, row, name)? > 0 {
            return Ok(true);
        }
        let no_subscriber = service.dynamic_config().number_of_subscribers() == 0;
        if !wait
            || no_subscriber
            || stop.load(Ordering::Relaxed)
            || iox::monotonic_ns() - start > wait_limit.as_nanos() as u64
        {
            return Ok(false);
        }
        std::thread::sleep(Duration::from_micros(50));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `delay-ticks` = 1: right after publishing state k the plant looks for the answer to
    /// k − 1, and the answer to k may already be there. It is kept for tick k, not dropped.
    #[test]
    fn an_answer_to_a_later_tick_seen_early_is_kept_for_that_tick() {
        let instance = format!("plant-port-early-{}", std::process::id());
        let names = ServiceNames::new(&instance);
        let stop = AtomicBool::new(false);
        let mut port = PlantPort::open(&instance, 1_000_000, 7).unwrap();
        let node = iox::create_node(&format!("controller-{instance}")).unwrap();
        let service =
            iox::open_pubsub::<ControlInput>(&node, &names.control, ServiceKind::Sample).unwrap();
        let control = iox::publisher(&service, &names.control).unwrap();
        let answer = |seq: u64, u: f64| ControlInput {
            epoch: 7,
            seq,
            state_publish_ns: 0,
            publish_ns: 0,
            u,
            flags: 0,
            wire_version: WIRE_VERSION,
        };
        let u_of = |take: Take| match take {
            Take::Control { input, .. } => Some(input.u),
            Take::Missed | Take::Rejected | Take::Interrupted => None,
        };
        iox::send(&control, answer(0, 1.0), &names.control).unwrap();
        iox::send(&control, answer(1, 2.0), &names.control).unwrap();
        assert_eq!(u_of(port.take_control(0, 0, &stop).unwrap()), Some(1.0));
        assert_eq!(u_of(port.take_control(1, 0, &stop).unwrap()), Some(2.0));
        assert_eq!(port.counters, ControlCounters::default());
        // A kept answer whose tick was skipped is late; a second copy is a duplicate.
        iox::send(&control, answer(3, 3.0), &names.control).unwrap();
        iox::send(&control, answer(3, 3.0), &names.control).unwrap();
        assert_eq!(u_of(port.take_control(2, 0, &stop).unwrap()), None);
        assert_eq!(port.counters.duplicates, 1);
        assert_eq!(u_of(port.take_control(4, 0, &stop).unwrap()), None);
        assert_eq!(port.counters.late, 1);
    }
}
