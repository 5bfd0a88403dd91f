//! Every service of an instance, opened in one place with the options of `iox`: each
//! port set (the plant's, the controller's, an observer's) takes its ports from here.

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventService;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubService;

use crate::iox::{self, IpcError, ServiceKind};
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
    pub fn open(node_name: &str, instance: &str) -> Result<Self, IpcError> {
        let names = ServiceNames::new(instance);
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
/// to both telemetry streams and both statuses, and publish nothing.
#[allow(missing_debug_implementations)]
pub struct ObserverPort {
    pub plant_telemetry: Subscriber<ipc::Service, PlantTelemetry, ()>,
    pub controller_telemetry: Subscriber<ipc::Service, ControllerTelemetry, ()>,
    pub plant_status: Subscriber<ipc::Service, PlantStatus, ()>,
    pub controller_status: Subscriber<ipc::Service, ControllerStatus, ()>,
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
        Ok(Self {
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
