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

use afsmc_common::iox::{self, IpcError, ServiceKind};

/// The service variant the bridge uses.
pub type Ts = ipc_threadsafe::Service;
pub type PubSub<T> = PubSubFactory<Ts, T, ()>;
pub type Event = EventFactory<Ts>;
pub type Pub<T> = Publisher<Ts, T, ()>;
pub type Sub<T> = Subscriber<Ts, T, ()>;
pub type Notify = Notifier<Ts>;
pub type Listen = Listener<Ts>;

/// A node of the thread-safe variant, with afsmc's iceoryx2 configuration (and the same
/// hint as every other process when the root folder belongs to another user).
pub fn node(name: &str) -> Result<Node<Ts>, IpcError> {
    iox::create_node_of::<Ts>(name)
}

/// Opens (or creates) a publish-subscribe service with the options of its kind.
pub fn open_pubsub<T>(node: &Node<Ts>, name: &str, kind: ServiceKind) -> Result<PubSub<T>, IpcError>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    iox::open_pubsub_on::<Ts, T>(node, name, kind)
}

pub use iox::{listener, notifier, open_event, publisher, subscriber};
