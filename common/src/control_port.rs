//! The controller side of the protocol: the services the controller daemon opens, and
//! the few operations its loop needs (wait for a state, take the newest, answer, publish
//! telemetry and status). The plant side is [`crate::plant_port`].
//!
//! [`ControlPort`] holds iceoryx2 `ipc` ports, which are not `Send`: open and use it on
//! the thread that runs the tick.

use std::sync::atomic::AtomicBool;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::iox::{self, IpcError, ServiceKind, Wake};
use crate::plant_port::send_telemetry;
use crate::services::{InstanceServices, PeerPin};
use crate::wire::{
    ControlInput, ControllerStatus, ControllerTelemetry, PlantState, PlantStatus, ServiceNames,
};

/// The controller's end of an instance's services.
#[allow(missing_debug_implementations)]
pub struct ControlPort {
    names: ServiceNames,
    state: Subscriber<ipc::Service, PlantState, ()>,
    state_listener: Listener<ipc::Service>,
    control: Publisher<ipc::Service, ControlInput, ()>,
    control_notifier: Notifier<ipc::Service>,
    telemetry: Publisher<ipc::Service, ControllerTelemetry, ()>,
    status: Publisher<ipc::Service, ControllerStatus, ()>,
    /// The plant's status: its last one says the run is over (a clean end, not a loss).
    plant_status: Subscriber<ipc::Service, PlantStatus, ()>,
    /// Plant epochs whose final status was seen.
    finished_epoch: Option<u64>,
    /// The plant's state publisher, pinned at its first state.
    plant: PeerPin,
    // Declared last: dropped after every port.
    services: InstanceServices,
}

impl ControlPort {
    /// Opens (or creates) the services of `instance` as its controller.
    pub fn open(instance: &str) -> Result<Self, IpcError> {
        let services = InstanceServices::open(&format!("controller-{instance}"), instance)?;
        let n = services.names.clone();
        Ok(Self {
            state: iox::subscriber(&services.state, &n.state, ServiceKind::Sample)?,
            state_listener: iox::listener(&services.state_event, &n.state_event)?,
            control: iox::publisher(&services.control, &n.control)?,
            control_notifier: iox::notifier(&services.control_event, &n.control_event)?,
            telemetry: iox::publisher(&services.controller_telemetry, &n.controller_telemetry)?,
            status: iox::publisher(&services.controller_status, &n.controller_status)?,
            plant_status: iox::subscriber(
                &services.plant_status,
                &n.plant_status,
                ServiceKind::Sample,
            )?,
            finished_epoch: None,
            names: n,
            plant: PeerPin::default(),
            services,
        })
    }

    /// Waits for the plant's state event at most `timeout`, then drains the event.
    /// With `spin` = (from, until) on CLOCK_MONOTONIC, it busy-polls in that interval
    /// instead of blocking (realtime.controller-spin-us).
    pub fn wait_for_state(&self, timeout: Duration, spin: Option<(u64, u64)>) -> Wake {
        let ready = || self.state.has_samples().unwrap_or(false);
        match spin {
            Some((from, until)) => {
                iox::wait_for_event_spinning(&self.state_listener, timeout, from, until, ready)
            }
            None => iox::wait_for_event(&self.state_listener, timeout, ready),
        }
    }

    /// The next state sample received, oldest first, and whether it came from the plant
    /// pinned at its first state (false: a foreign publisher's, never to be used).
    pub fn receive_state(&mut self) -> Result<Option<(PlantState, bool)>, IpcError> {
        let Some((state, from)) = iox::receive_from(&self.state, &self.names.state)? else {
            return Ok(None);
        };
        let service = &self.services.state;
        let admitted = self.plant.admit(from, || iox::publisher_ids(service));
        Ok(Some((state, admitted)))
    }

    /// Whether the plant of `epoch` has announced the end of its run (its final status):
    /// silence after it is the end, not a lost plant. Called only when no state came.
    pub fn plant_finished(&mut self, epoch: u64) -> bool {
        while let Ok(Some(s)) = iox::receive(&self.plant_status, &self.names.plant_status) {
            if s.final_status == 1 {
                self.finished_epoch = Some(s.epoch);
            }
        }
        self.finished_epoch == Some(epoch)
    }

    /// Publishes a control and wakes the plant.
    pub fn publish_control(&self, input: ControlInput) -> Result<(), IpcError> {
        iox::send(&self.control, input, &self.names.control)?;
        iox::notify(&self.control_notifier, &self.names.control_event)
    }

    /// Publishes one row of controller telemetry. With `wait` (lockstep) it retries while
    /// the subscriber's buffer is full, up to `wait_limit`; returns false if it was dropped.
    pub fn publish_telemetry(
        &self,
        row: ControllerTelemetry,
        wait: bool,
        wait_limit: Duration,
        stop: &AtomicBool,
    ) -> Result<bool, IpcError> {
        send_telemetry(
            &self.telemetry,
            &self.services.controller_telemetry,
            row,
            &self.names.controller_telemetry,
            wait,
            wait_limit,
            stop,
        )
    }

    /// Publishes the controller's counters (at least once a second and at exit).
    pub fn publish_status(&self, status: ControllerStatus) -> Result<(), IpcError> {
        iox::send(&self.status, status, &self.names.controller_status).map(|_| ())
    }
}
