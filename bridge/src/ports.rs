//! The instance's services opened from a thread-safe iceoryx2 node, with exactly the options
//! of `afsmc_common::iox` (docs/wire.md §2).
//!
//! The bridge publishes what arrives over Zenoh from inside Zenoh's receive callback, so
//! that a sample costs no extra thread hand-off on its way to the controller or the plant:
//! those ports must be `Send`, which `ipc::Service` ports are not. `ipc_threadsafe` is the
//! same shared-memory layout behind a mutex, so its ports meet the other processes' `ipc`
//! ports on the same services.

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use afsmc_common::iox::{self, IpcError, ServiceKind, SAMPLE_BUFFER, TELEMETRY_BUFFER};

/// The service variant the bridge uses.
pub type Ts = ipc_threadsafe::Service;
pub type PubSub<T> = PubSubFactory<Ts, T, ()>;
pub type Event = EventFactory<Ts>;
pub type Pub<T> = Publisher<Ts, T, ()>;
pub type Sub<T> = Subscriber<Ts, T, ()>;
pub type Notify = Notifier<Ts>;
pub type Listen = Listener<Ts>;

/// Publishers and subscribers a service of `kind` allows (docs/wire.md §2).
fn max_ports(kind: ServiceKind) -> usize {
    match kind {
        ServiceKind::Sample => 4,
        ServiceKind::Telemetry => 2,
    }
}

fn depth(kind: ServiceKind) -> usize {
    match kind {
        ServiceKind::Sample => SAMPLE_BUFFER,
        ServiceKind::Telemetry => TELEMETRY_BUFFER,
    }
}

fn service_name(name: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(name).map_err(|e| IpcError::Service {
        service: name.into(),
        detail: format!("{e:?}"),
    })
}

/// A node of the thread-safe variant, with afsmc's iceoryx2 configuration.
pub fn node(name: &str) -> Result<Node<Ts>, IpcError> {
    set_log_level_from_env_or(LogLevel::Warn);
    let cfg = iox::iceoryx_config()?;
    let node_name = NodeName::new(name).map_err(|e| IpcError::Node {
        name: name.into(),
        detail: format!("{e:?}"),
    })?;
    NodeBuilder::new()
        .name(&node_name)
        .config(&cfg)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ts>()
        .map_err(|e| IpcError::Node {
            name: name.into(),
            detail: format!("{e:?}"),
        })
}

/// Opens (or creates) a publish-subscribe service with the options of its kind.
pub fn open_pubsub<T>(node: &Node<Ts>, name: &str, kind: ServiceKind) -> Result<PubSub<T>, IpcError>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .history_size(0)
        .subscriber_max_buffer_size(depth(kind))
        .max_publishers(max_ports(kind))
        .max_subscribers(max_ports(kind))
        .enable_safe_overflow(kind == ServiceKind::Sample)
        .open_or_create()
        .map_err(|e| IpcError::Service {
            service: name.into(),
            detail: format!("{e:?}"),
        })
}

/// Opens (or creates) an event service.
pub fn open_event(node: &Node<Ts>, name: &str) -> Result<Event, IpcError> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(4)
        .max_listeners(4)
        .open_or_create()
        .map_err(|e| IpcError::Service {
            service: name.into(),
            detail: format!("{e:?}"),
        })
}

fn port_error(port: &'static str, name: &str, e: impl std::fmt::Debug) -> IpcError {
    IpcError::Port {
        port,
        service: name.into(),
        detail: format!("{e:?}"),
    }
}

pub fn publisher<T>(service: &PubSub<T>, name: &str) -> Result<Pub<T>, IpcError>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    service
        .publisher_builder()
        .backpressure_strategy(BackpressureStrategy::DiscardData)
        .create()
        .map_err(|e| port_error("publisher", name, e))
}

pub fn subscriber<T>(service: &PubSub<T>, name: &str, kind: ServiceKind) -> Result<Sub<T>, IpcError>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    service
        .subscriber_builder()
        .buffer_size(depth(kind))
        .create()
        .map_err(|e| port_error("subscriber", name, e))
}

pub fn notifier(service: &Event, name: &str) -> Result<Notify, IpcError> {
    service
        .notifier_builder()
        .create()
        .map_err(|e| port_error("notifier", name, e))
}

pub fn listener(service: &Event, name: &str) -> Result<Listen, IpcError> {
    service
        .listener_builder()
        .create()
        .map_err(|e| port_error("listener", name, e))
}
