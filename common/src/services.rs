//! Every service of an instance, opened in one place with the options of `iox`: each
//! port set (the plant's, the controller's, an observer's) takes its ports from here.

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventService;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubService;

use crate::iox::{self, IpcError, ServiceKind};
use crate::operator::{self, OperatorEvent};
use crate::wire::{
    ControlInput, ControllerStatus, ControllerTelemetry, PlantState, PlantStatus, PlantTelemetry,
    ServiceNames,
};

/// The services of one instance (`afsmc/<instance>/…`) and the node that opened them.
#[allow(missing_debug_implementations)]
pub struct InstanceServices {
    pub names: ServiceNames,
    pub state: PubSubService<ipc::Service, PlantState, ()>,
    pub state_event: EventService<ipc::Service>,
    pub control: PubSubService<ipc::Service, ControlInput, ()>,
    pub control_event: EventService<ipc::Service>,
    pub plant_telemetry: PubSubService<ipc::Service, PlantTelemetry, ()>,
    pub controller_telemetry: PubSubService<ipc::Service, ControllerTelemetry, ()>,
    pub plant_status: PubSubService<ipc::Service, PlantStatus, ()>,
    pub controller_status: PubSubService<ipc::Service, ControllerStatus, ()>,
    // Declared last: dropped after the services (and after the ports of whoever holds this).
    node: Node<ipc::Service>,
}

impl InstanceServices {
    /// Creates the node `node_name` and opens (or creates) every service of `instance`.
    /// A node of that name that still runs (a second plant, controller or launcher of the
    /// same instance) is refused, naming its pid; one left by a dead process is cleaned.
    pub fn open(node_name: &str, instance: &str) -> Result<Self, IpcError> {
        let names = ServiceNames::new(instance);
        if let Some(pid) = iox::live_node_pid(node_name) {
            let role = node_name.split('-').next().unwrap_or("a process");
            return Err(IpcError::Taken {
                what: format!("the {role} of instance {instance:?}"),
                holders: pid.to_string(),
            });
        }
        let node = iox::create_node(node_name)?;
        let sample = ServiceKind::Sample;
        let telemetry = ServiceKind::Telemetry;
        Ok(Self {
            state: iox::open_pubsub(&node, &names.state, sample)?,
            state_event: iox::open_event(&node, &names.state_event)?,
            control: iox::open_pubsub(&node, &names.control, sample)?,
            control_event: iox::open_event(&node, &names.control_event)?,
            plant_telemetry: iox::open_pubsub(&node, &names.plant_telemetry, telemetry)?,
            controller_telemetry: iox::open_pubsub(&node, &names.controller_telemetry, telemetry)?,
            plant_status: iox::open_pubsub(&node, &names.plant_status, sample)?,
            controller_status: iox::open_pubsub(&node, &names.controller_status, sample)?,
            names,
            node,
        })
    }

    /// The node, for anything else the holder opens on it.
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }
}

/// What a reader of an instance's records holds: the launcher and `afsmc watch` subscribe
/// to both telemetry streams, both statuses and the operator's events, and publish nothing.
#[allow(missing_debug_implementations)]
pub struct ObserverPort {
    pub plant_telemetry: Subscriber<ipc::Service, PlantTelemetry, ()>,
    pub controller_telemetry: Subscriber<ipc::Service, ControllerTelemetry, ()>,
    pub plant_status: Subscriber<ipc::Service, PlantStatus, ()>,
    pub controller_status: Subscriber<ipc::Service, ControllerStatus, ()>,
    /// `afsmc/<instance>/operator/events` (docs/wire.md §10): every change and command the
    /// controller took, with its tick. Its buffer holds [`operator::EVENT_BUFFER`] events.
    pub operator_events: Subscriber<ipc::Service, OperatorEvent, ()>,
    pub operator_events_service: PubSubService<ipc::Service, OperatorEvent, ()>,
    // Declared last: dropped after every port.
    pub services: InstanceServices,
}

impl ObserverPort {
    /// Opens the instance's services as the node `node_name` and subscribes to its records.
    /// A telemetry subscriber the service refuses (it allows two: the launcher and one
    /// watcher) is an `IpcError::Port`.
    pub fn open(node_name: &str, instance: &str) -> Result<Self, IpcError> {
        let services = InstanceServices::open(node_name, instance)?;
        let n = &services.names;
        let operator_events_service = operator::open_events(services.node(), instance)?;
        let operator_events = operator_events_service
            .subscriber_builder()
            .buffer_size(operator::EVENT_BUFFER)
            .create()
            .map_err(|e| IpcError::port("subscriber", &operator::events_service(instance), e))?;
        Ok(Self {
            operator_events,
            operator_events_service,
            plant_telemetry: iox::subscriber(
                &services.plant_telemetry,
                &n.plant_telemetry,
                ServiceKind::Telemetry,
            )?,
            controller_telemetry: iox::subscriber(
                &services.controller_telemetry,
                &n.controller_telemetry,
                ServiceKind::Telemetry,
            )?,
            plant_status: iox::subscriber(
                &services.plant_status,
                &n.plant_status,
                ServiceKind::Sample,
            )?,
            controller_status: iox::subscriber(
                &services.controller_status,
                &n.controller_status,
                ServiceKind::Sample,
            )?,
            services,
        })
    }
}

/// The one publisher a side listens to on a service, pinned at the first sample it takes:
/// a sample from any other publisher is foreign (counted by the caller, never used). A
/// restarted peer is a new publisher: it is pinned in turn once the pinned one has left
/// the service and the new one is the one there.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PeerPin {
    pinned: Option<u128>,
}

impl PeerPin {
    /// Whether a sample from publisher `id` may be used. `publishers` lists the ids now
    /// on the service; it is asked only when `id` is not the pinned one.
    pub fn admit(&mut self, id: u128, publishers: impl FnOnce() -> Vec<u128>) -> bool {
        match self.pinned {
            None => {
                self.pinned = Some(id);
                true
            }
            Some(p) if p == id => true,
            Some(p) => {
                let now = publishers();
                if !now.contains(&p) && now.contains(&id) {
                    self.pinned = Some(id);
                    true
                } else {
                    false
                }
            }
        }
    }

    /// The pinned publisher, once one was seen.
    pub fn pinned(&self) -> Option<u128> {
        self.pinned
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_publisher_is_foreign_and_a_restarted_one_is_pinned_once_the_first_left() {
        let mut pin = PeerPin::default();
        assert!(pin.admit(1, Vec::new));
        assert!(pin.admit(1, || unreachable!("not asked for the pinned one")));
        // 2 appears while 1 is still there: foreign.
        assert!(!pin.admit(2, || vec![1, 2]));
        assert_eq!(pin.pinned(), Some(1));
        // 1 has gone and 2 is the publisher now: a restarted peer.
        assert!(pin.admit(2, || vec![2]));
        assert!(!pin.admit(1, || vec![2]), "the old one is not taken back");
    }
}
