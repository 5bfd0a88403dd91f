//! Opening an instance's iceoryx2 services with the options every peer must use, the
//! monotonic clock, waiting on a listener with a nanosecond timeout, and clean-up of what
//! dead processes leave.
//!
//! Every process opens the same services with the same options through this module, so
//! an option that differs between peers cannot happen (iceoryx2 refuses an open whose
//! explicit options differ from the creator's).

use std::time::Duration;

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::event::PortFactory as EventService;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubService;
use iceoryx2::service::static_config::messaging_pattern::MessagingPattern;

/// Shared-memory names start with this, then the Unix user id and `_` (in /dev/shm).
pub const SHM_PREFIX: &str = "afsmc_";
/// Without `$XDG_RUNTIME_DIR`, iceoryx2's node and service files live in this folder
/// followed by the Unix user id (`/tmp/afsmc-iox2-0/` for root).
pub const ROOT_PATH: &str = "/tmp/afsmc-iox2-";
/// The folder under `$XDG_RUNTIME_DIR` when it is set.
pub const RUNTIME_SUBDIR: &str = "afsmc-iox2";
/// Depth of the state and control buffers (the newest sample is what counts).
pub const SAMPLE_BUFFER: usize = 16;
/// Depth of the telemetry buffers: over a second at the highest lockstep rate measured.
pub const TELEMETRY_BUFFER: usize = 131_072;

/// iceoryx2's own error, kept as the cause of an [`IpcError`].
pub type Cause = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Why an IPC operation failed. Each variant keeps iceoryx2's typed error as its source,
/// so `{:#}` prints what failed and why.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// iceoryx2's configuration could not be made (a path or prefix it refuses).
    #[error("cannot configure iceoryx2 ({what})")]
    Config {
        what: &'static str,
        #[source]
        source: Cause,
    },
    /// The node could not be created.
    #[error("cannot create the iceoryx2 node {name:?}{hint}")]
    Node {
        name: String,
        /// Why it may have failed, in words ("" when nothing is known beyond the source).
        hint: String,
        #[source]
        source: Cause,
    },
    /// A service exists with a message layout this build does not have.
    #[error(
        "layout mismatch on service {service:?}: this process speaks {ours} ({our_size} bytes), \
         the service carries {theirs}; both sides must be built with the same wire version"
    )]
    LayoutMismatch {
        service: String,
        ours: String,
        our_size: usize,
        theirs: String,
    },
    /// A service could not be opened or created.
    #[error("cannot open service {service:?}")]
    Service {
        service: String,
        #[source]
        source: Cause,
    },
    /// A port could not be created.
    #[error("cannot create a {port} on {service:?}")]
    Port {
        port: &'static str,
        service: String,
        #[source]
        source: Cause,
    },
    /// The folder or a shared-memory file this user's processes use is not this user's
    /// alone: another user could read, replace or truncate it.
    #[error("refusing to use {path}: {why}")]
    Unsafe { path: String, why: String },
    /// The instance already has a process in this role, or the port's one place is taken.
    #[error(
        "{what} is already in use by process {holders}: stop that process first, or use \
         another --instance"
    )]
    Taken { what: String, holders: String },
    /// Sending or receiving failed.
    #[error("{operation} on {service:?} failed")]
    Transfer {
        operation: &'static str,
        service: String,
        #[source]
        source: Cause,
    },
}

impl IpcError {
    /// A failed send, receive or notify on `service`.
    pub fn transfer(
        operation: &'static str,
        service: &str,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        IpcError::Transfer {
            operation,
            service: service.into(),
            source: Box::new(source),
        }
    }

    pub fn port(
        port: &'static str,
        service: &str,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        IpcError::Port {
            port,
            service: service.into(),
            source: Box::new(source),
        }
    }

    pub fn service(service: &str, source: impl std::error::Error + Send + Sync + 'static) -> Self {
        IpcError::Service {
            service: service.into(),
            source: Box::new(source),
        }
    }
}

fn euid() -> u32 {
    // SAFETY: geteuid(2) has no preconditions.
    unsafe { libc::geteuid() }
}

/// The shared-memory prefix of this Unix user's processes: `afsmc_<uid>_`.
pub fn shm_prefix() -> String {
    format!("{SHM_PREFIX}{}_", euid())
}

/// The folder of iceoryx2's node and service files for this Unix user:
/// `$XDG_RUNTIME_DIR/afsmc-iox2/` when that is set, else `/tmp/afsmc-iox2-<uid>/`.
pub fn root_path() -> std::path::PathBuf {
    match std::env::var_os("XDG_RUNTIME_DIR").filter(|d| !d.is_empty()) {
        Some(dir) => std::path::Path::new(&dir).join(RUNTIME_SUBDIR),
        None => std::path::PathBuf::from(format!("{ROOT_PATH}{}", euid())),
    }
}

/// Creates the root folder 0700 if it is missing, then checks that it is a folder (not a
/// link), owned by this user, and that no other user may read or write it. Another user
/// can create the folder first in /tmp; it is then refused, never used.
pub fn check_root() -> Result<std::path::PathBuf, IpcError> {
    use std::os::unix::fs::{DirBuilderExt as _, MetadataExt as _};
    let root = root_path();
    let unsafe_root = |why: String| IpcError::Unsafe {
        path: root.display().to_string(),
        why,
    };
    match std::fs::DirBuilder::new().mode(0o700).create(&root) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(unsafe_root(format!("cannot create it: {e}"))),
    }
    let meta = std::fs::symlink_metadata(&root)
        .map_err(|e| unsafe_root(format!("cannot inspect it: {e}")))?;
    if !meta.file_type().is_dir() {
        return Err(unsafe_root(
            "it is not a folder (a link or a file stands there); remove it".into(),
        ));
    }
    if meta.uid() != euid() {
        return Err(unsafe_root(format!(
            "it belongs to user id {}, this process runs as {}; an instance can only be \
             joined by processes of the user that owns it, and no other user's folder is \
             used (remove it, or set XDG_RUNTIME_DIR to a folder of your own)",
            meta.uid(),
            euid()
        )));
    }
    if meta.mode() & 0o077 != 0 {
        return Err(unsafe_root(format!(
            "its mode is {:o}: other users may read or write it; it must be 700 \
             (chmod 700 it, or remove it)",
            meta.mode() & 0o777
        )));
    }
    Ok(root)
}

/// This user's shared-memory files in /dev/shm: refuses any that another user owns (they
/// could be swapped or truncated under a run), and makes this user's own 0600 (iceoryx2
/// creates its node-id file 0666).
pub fn guard_shared_memory() -> Result<(), IpcError> {
    use std::os::unix::fs::{MetadataExt as _, PermissionsExt as _};
    let prefix = shm_prefix();
    let Ok(entries) = std::fs::read_dir("/dev/shm") else {
        return Ok(());
    };
    for entry in entries.flatten() {
        if !entry.file_name().to_string_lossy().starts_with(&prefix) {
            continue;
        }
        let path = entry.path();
        let Ok(meta) = std::fs::symlink_metadata(&path) else {
            continue;
        };
        if meta.uid() != euid() || !meta.file_type().is_file() {
            return Err(IpcError::Unsafe {
                path: path.display().to_string(),
                why: format!(
                    "it carries this user's prefix {prefix} but belongs to user id {} (or is \
                     not a plain file); remove it",
                    meta.uid()
                ),
            });
        }
        if meta.mode() & 0o077 != 0 {
            let _ = std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600));
        }
    }
    Ok(())
}

/// The iceoryx2 configuration every afsmc process uses (never a file in the working
/// folder): this user's prefix and root folder.
pub fn iceoryx_config() -> Result<Config, IpcError> {
    let mut cfg = Config::default();
    cfg.global.prefix =
        FileName::try_from(shm_prefix().as_str()).map_err(|e| IpcError::Config {
            what: "the shared-memory prefix",
            source: Box::new(e),
        })?;
    let mut root = root_path().display().to_string();
    if !root.ends_with('/') {
        root.push('/');
    }
    cfg.global.set_root_path(
        &Path::try_from(root.as_str()).map_err(|e| IpcError::Config {
            what: "the root folder",
            source: Box::new(e),
        })?,
    );
    Ok(cfg)
}

/// An iceoryx2 node named `name`; iceoryx2 installs no signal handler (each process
/// handles SIGINT and SIGTERM itself).
pub fn create_node(name: &str) -> Result<Node<ipc::Service>, IpcError> {
    create_node_of::<ipc::Service>(name)
}

/// [`create_node`] for any iceoryx2 service variant (the bridge uses the thread-safe one).
pub fn create_node_of<S: Service>(name: &str) -> Result<Node<S>, IpcError> {
    set_log_level_from_env_or(LogLevel::Warn);
    check_root()?;
    guard_shared_memory()?;
    let cfg = iceoryx_config()?;
    let node_name = NodeName::new(name).map_err(|e| IpcError::Node {
        name: name.into(),
        hint: String::new(),
        source: Box::new(e),
    })?;
    NodeBuilder::new()
        .name(&node_name)
        .config(&cfg)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<S>()
        .map_err(|e| IpcError::Node {
            name: name.into(),
            hint: access_hint(),
            source: Box::new(e),
        })
        .inspect(|_| {
            // The node-id file appears with the first node: make it this user's alone.
            let _ = guard_shared_memory();
        })
}

/// Why a node can fail to be created when iceoryx2 only says "InternalError": its root
/// folder belongs to another Unix user (it is 0750, its shared memory 0600).
fn access_hint() -> String {
    use std::os::unix::fs::MetadataExt as _;
    let root = root_path();
    let Ok(meta) = std::fs::metadata(&root) else {
        return String::new();
    };
    let me = euid();
    if meta.uid() == me {
        return String::new();
    }
    format!(
        ": {} belongs to user id {}, this process runs as {me}: an instance can only be \
         joined by processes of the user that owns it",
        root.display(),
        meta.uid()
    )
}

/// An iceoryx2 service name, or why it is not one.
pub fn service_name(name: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(name).map_err(|e| IpcError::service(name, e))
}

/// The payload type name of an existing publish-subscribe service, if one is found.
fn existing_type_name(name: &str) -> Option<String> {
    let cfg = iceoryx_config().ok()?;
    let mut found = None;
    let _ = ipc::Service::list(&cfg, |details| {
        if details.static_details.name().as_str() == name {
            if let MessagingPattern::PublishSubscribe(p) =
                details.static_details.messaging_pattern()
            {
                let payload = &p.message_type_details().payload;
                found = Some(format!(
                    "{:?} ({} bytes)",
                    payload.type_name(),
                    payload.size()
                ));
            }
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    found
}

/// Which kind of publish-subscribe service: each has its own fixed options.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ServiceKind {
    /// State or control: a short buffer, the newest sample wins.
    Sample,
    /// Telemetry: a deep buffer that never overwrites; publishers discard or wait.
    Telemetry,
}

/// Opens (or creates) a publish-subscribe service with the options of its kind.
pub fn open_pubsub<T>(
    node: &Node<ipc::Service>,
    name: &str,
    kind: ServiceKind,
) -> Result<PubSubService<ipc::Service, T, ()>, IpcError>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    open_pubsub_on::<ipc::Service, T>(node, name, kind)
}

/// [`open_pubsub`] for any iceoryx2 service variant.
pub fn open_pubsub_on<S: Service, T>(
    node: &Node<S>,
    name: &str,
    kind: ServiceKind,
) -> Result<PubSubService<S, T, ()>, IpcError>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    let builder = node
        .service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .history_size(0);
    let builder = match kind {
        // One publisher each (the plant's state, the controller's control, each one's
        // status): a second plant or controller cannot attach (docs/faults.md, security).
        ServiceKind::Sample => builder
            .subscriber_max_buffer_size(SAMPLE_BUFFER)
            .max_publishers(1)
            .max_subscribers(4)
            .enable_safe_overflow(true),
        ServiceKind::Telemetry => builder
            .subscriber_max_buffer_size(TELEMETRY_BUFFER)
            .max_publishers(1)
            .max_subscribers(2)
            .enable_safe_overflow(false),
    };
    let service = builder.open_or_create().map_err(|e| match e {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            PublishSubscribeOpenError::IncompatibleTypes,
        ) => {
            IpcError::LayoutMismatch {
                service: name.into(),
                // SAFETY: `type_name` only returns the static name the derive wrote.
                ours: unsafe {
                    <T as iceoryx2_bb_elementary_traits::type_name::TypeName>::type_name()
                }
                .to_string(),
                our_size: std::mem::size_of::<T>(),
                theirs: existing_type_name(name).unwrap_or_else(|| "another layout".into()),
            }
        }
        other => IpcError::service(name, other),
    })?;
    // iceoryx2 opens a service that admits more publishers than asked for: one made so
    // beforehand would let a second plant, controller or forger publish beside the one.
    admits_one(
        &service,
        name,
        "publishers",
        service.static_config().max_publishers(),
    )?;
    Ok(service)
}

/// Refuses a service made beforehand so that it admits `admits` ports of the kind that
/// must be alone (`what`: "publishers", "servers"), naming the process that made it.
pub fn admits_one<F: iceoryx2::service::port_factory::PortFactory>(
    service: &F,
    name: &str,
    what: &str,
    admits: usize,
) -> Result<(), IpcError> {
    if admits == 1 {
        return Ok(());
    }
    let mut makers = Vec::new();
    let _ = service.nodes(|state| {
        if let NodeState::Alive(v) = state {
            if let Some(pid) = v.details().as_ref().map(|d| d.process_id().value() as u32) {
                if pid != std::process::id() {
                    makers.push(pid.to_string());
                }
            }
        }
        CallbackProgression::Continue
    });
    Err(IpcError::Unsafe {
        path: format!("service {name:?}"),
        why: format!(
            "it admits {admits} {what}, not one (docs/wire.md §2): a process of this user \
             (pid {}) made it so beforehand, and a second of them could join it; stop \
             that process, or use another --instance",
            if makers.is_empty() {
                "unknown".into()
            } else {
                makers.join(", ")
            }
        ),
    })
}

/// Opens (or creates) an event service.
pub fn open_event<S: Service>(node: &Node<S>, name: &str) -> Result<EventService<S>, IpcError> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(4)
        .max_listeners(4)
        .open_or_create()
        .map_err(|e| IpcError::service(name, e))
}

/// A publisher on `service`. `wait_when_full`: telemetry in lockstep, where no row may be lost.
pub fn publisher<S: Service, T>(
    service: &PubSubService<S, T, ()>,
    name: &str,
) -> Result<Publisher<S, T, ()>, IpcError>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    service
        .publisher_builder()
        .backpressure_strategy(BackpressureStrategy::DiscardData)
        .create()
        .map_err(|e| {
            // The service admits one publisher: name who holds it.
            let holders = publisher_pids(service);
            if matches!(e, PublisherCreateError::ExceedsMaxSupportedPublishers)
                && !holders.is_empty()
            {
                IpcError::Taken {
                    what: format!("the one publisher of {name:?}"),
                    holders: holders.join(", "),
                }
            } else {
                IpcError::port("publisher", name, e)
            }
        })
}

/// The process ids of the publishers now on `service`.
pub fn publisher_pids<S: Service, T>(service: &PubSubService<S, T, ()>) -> Vec<String>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    let mut pids = Vec::new();
    service.dynamic_config().list_publishers(|d| {
        if let Ok(pid) = d.node_id.pid::<S>() {
            pids.push(pid.value().to_string());
        }
        CallbackProgression::Continue
    });
    pids
}

/// The unique ids of the publishers now on `service` (to pin a peer, or re-pin a
/// restarted one).
pub fn publisher_ids<S: Service, T>(service: &PubSubService<S, T, ()>) -> Vec<u128>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    let mut ids = Vec::new();
    service.dynamic_config().list_publishers(|d| {
        ids.push(d.publisher_id.value());
        CallbackProgression::Continue
    });
    ids
}

/// The pids of every live node named exactly `name` (afsmc's own processes refuse a
/// second of a name, another process need not).
pub fn live_node_pids(name: &str) -> Vec<u32> {
    let Ok(cfg) = iceoryx_config() else {
        return Vec::new();
    };
    let mut found = Vec::new();
    let _ = Node::<ipc::Service>::list(&cfg, |state| {
        if let NodeState::Alive(v) = state {
            if let Some(d) = v.details() {
                if d.name().as_str() == name {
                    found.push(d.process_id().value() as u32);
                }
            }
        }
        CallbackProgression::Continue
    });
    found
}

/// The unique ids of the publishers on `service` whose node is process `pid`.
pub fn publisher_ids_of_pid<S: Service, T>(service: &PubSubService<S, T, ()>, pid: u32) -> Vec<u128>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    let mut ids = Vec::new();
    service.dynamic_config().list_publishers(|d| {
        if d.node_id.pid::<S>().is_ok_and(|p| p.value() as u32 == pid) {
            ids.push(d.publisher_id.value());
        }
        CallbackProgression::Continue
    });
    ids
}

/// Every live node of this user's iceoryx2: its name and pid.
pub fn live_nodes() -> Vec<(String, u32)> {
    let Ok(cfg) = iceoryx_config() else {
        return Vec::new();
    };
    let mut found = Vec::new();
    let _ = Node::<ipc::Service>::list(&cfg, |state| {
        if let NodeState::Alive(v) = state {
            if let Some(d) = v.details() {
                found.push((d.name().as_str().to_string(), d.process_id().value() as u32));
            }
        }
        CallbackProgression::Continue
    });
    found
}

/// Each service of `instance` (`afsmc/<instance>/…`), by name, with the live nodes on it
/// (name and pid): who holds what.
pub fn instance_services(instance: &str) -> Vec<(String, Vec<(String, u32)>)> {
    let Ok(cfg) = iceoryx_config() else {
        return Vec::new();
    };
    let prefix = format!("afsmc/{instance}/");
    let mut found = Vec::new();
    let _ = ipc::Service::list(&cfg, |details| {
        let name = details.static_details.name().as_str();
        if name.starts_with(&prefix) {
            let mut nodes: Vec<(String, u32)> = details
                .dynamic_details
                .as_ref()
                .map(|d| {
                    d.nodes
                        .iter()
                        .filter_map(|n| match n {
                            NodeState::Alive(v) => v.details().as_ref().map(|d| {
                                (d.name().as_str().to_string(), d.process_id().value() as u32)
                            }),
                            _ => None,
                        })
                        .collect()
                })
                .unwrap_or_default();
            nodes.sort();
            found.push((name.to_string(), nodes));
        }
        CallbackProgression::Continue
    });
    found.sort();
    found
}

/// The pid of a live node named exactly `name`, if one runs (a dead one is cleaned).
pub fn live_node_pid(name: &str) -> Option<u32> {
    let cfg = iceoryx_config().ok()?;
    let mut found = None;
    let _ = Node::<ipc::Service>::list(&cfg, |state| {
        match state {
            NodeState::Alive(v) => {
                if let Some(d) = v.details() {
                    if d.name().as_str() == name {
                        found = Some(d.process_id().value() as u32);
                        return CallbackProgression::Stop;
                    }
                }
            }
            NodeState::Dead(v) => {
                let is_it = v
                    .details()
                    .as_ref()
                    .is_some_and(|d| d.name().as_str() == name);
                if is_it {
                    let _ = v.try_remove_stale_resources();
                }
            }
            _ => {}
        }
        CallbackProgression::Continue
    });
    found
}

/// Opens (or creates) the service `name` and a subscriber on it: the pair every reader
/// of telemetry and status needs. Errors of the subscriber are `IpcError::Port`, of the
/// service the other kinds, as with [`open_pubsub`] and [`subscriber`] called in turn.
#[allow(clippy::type_complexity)]
pub fn open_subscriber<T>(
    node: &Node<ipc::Service>,
    name: &str,
    kind: ServiceKind,
) -> Result<
    (
        PubSubService<ipc::Service, T, ()>,
        Subscriber<ipc::Service, T, ()>,
    ),
    IpcError,
>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    let service = open_pubsub::<T>(node, name, kind)?;
    let subscriber = subscriber(&service, name, kind)?;
    Ok((service, subscriber))
}

/// Opens (or creates) the service `name` and a publisher on it.
#[allow(clippy::type_complexity)]
pub fn open_publisher<T>(
    node: &Node<ipc::Service>,
    name: &str,
    kind: ServiceKind,
) -> Result<
    (
        PubSubService<ipc::Service, T, ()>,
        Publisher<ipc::Service, T, ()>,
    ),
    IpcError,
>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    let service = open_pubsub::<T>(node, name, kind)?;
    let publisher = publisher(&service, name)?;
    Ok((service, publisher))
}

/// Opens (or creates) the event service `name` and a notifier on it.
pub fn open_notifier(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<(EventService<ipc::Service>, Notifier<ipc::Service>), IpcError> {
    let service = open_event(node, name)?;
    let notifier = notifier(&service, name)?;
    Ok((service, notifier))
}

/// Opens (or creates) the event service `name` and a listener on it.
pub fn open_listener(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<(EventService<ipc::Service>, Listener<ipc::Service>), IpcError> {
    let service = open_event(node, name)?;
    let listener = listener(&service, name)?;
    Ok((service, listener))
}

/// Wakes the listeners of an event service.
pub fn notify<S: Service>(notifier: &Notifier<S>, name: &str) -> Result<(), IpcError> {
    notifier
        .notify()
        .map(|_| ())
        .map_err(|e| IpcError::transfer("notify", name, e))
}

/// Takes the next sample a subscriber holds, copied out, with its publisher's unique id.
pub fn receive_from<S: Service, T>(
    subscriber: &Subscriber<S, T, ()>,
    name: &str,
) -> Result<Option<(T, u128)>, IpcError>
where
    T: std::fmt::Debug + ZeroCopySend + Copy + 'static,
{
    subscriber
        .receive()
        .map(|sample| sample.map(|s| (*s, s.header().publisher_id().value())))
        .map_err(|e| IpcError::transfer("receive", name, e))
}

/// Takes the next sample a subscriber holds, copied out.
pub fn receive<S: Service, T>(
    subscriber: &Subscriber<S, T, ()>,
    name: &str,
) -> Result<Option<T>, IpcError>
where
    T: std::fmt::Debug + ZeroCopySend + Copy + 'static,
{
    subscriber
        .receive()
        .map(|sample| sample.map(|s| *s))
        .map_err(|e| IpcError::transfer("receive", name, e))
}

/// A subscriber on `service` with the service's full buffer.
pub fn subscriber<S: Service, T>(
    service: &PubSubService<S, T, ()>,
    name: &str,
    kind: ServiceKind,
) -> Result<Subscriber<S, T, ()>, IpcError>
where
    T: std::fmt::Debug + ZeroCopySend + 'static,
{
    let depth = match kind {
        ServiceKind::Sample => SAMPLE_BUFFER,
        ServiceKind::Telemetry => TELEMETRY_BUFFER,
    };
    service
        .subscriber_builder()
        .buffer_size(depth)
        .create()
        .map_err(|e| IpcError::port("subscriber", name, e))
}

/// A notifier on `service`.
pub fn notifier<S: Service>(
    service: &EventService<S>,
    name: &str,
) -> Result<Notifier<S>, IpcError> {
    service
        .notifier_builder()
        .create()
        .map_err(|e| IpcError::port("notifier", name, e))
}

/// A listener on `service`.
pub fn listener<S: Service>(
    service: &EventService<S>,
    name: &str,
) -> Result<Listener<S>, IpcError> {
    service
        .listener_builder()
        .create()
        .map_err(|e| IpcError::port("listener", name, e))
}

/// Sends `value`; returns how many subscribers took it (0 when every buffer was full).
pub fn send<S: Service, T>(
    publisher: &Publisher<S, T, ()>,
    value: T,
    name: &str,
) -> Result<usize, IpcError>
where
    T: std::fmt::Debug + ZeroCopySend + Copy + 'static,
{
    publisher
        .send_copy(value)
        .map_err(|e| IpcError::transfer("send", name, e))
}

/// CLOCK_MONOTONIC in nanoseconds.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn timespec_from_ns(ns: u64) -> libc::timespec {
    libc::timespec {
        tv_sec: (ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (ns % 1_000_000_000) as libc::c_long,
    }
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (absolute, so no drift).
/// Returns early (false) if a signal interrupted the sleep.
pub fn sleep_until_ns(deadline_ns: u64) -> bool {
    let ts = timespec_from_ns(deadline_ns);
    // SAFETY: `ts` is a valid timespec; the remainder pointer may be null with TIMER_ABSTIME.
    let rc = unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
    rc == 0
}

/// What [`wait_for_event`] saw.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Wake {
    /// The listener had notifications (taken in), or what it announces was already there.
    Event,
    /// The timeout passed.
    Timeout,
    /// A signal arrived.
    Interrupted,
}

/// Waits until `listener` has a notification or `ready()` says that what it announces is
/// already there (a subscriber's samples), until `timeout`, or until a signal.
/// Nanosecond resolution (ppoll), unlike iceoryx2's millisecond WaitSet timeouts.
///
/// It first takes in the notifications already pending, and returns at once if there
/// were any or if `ready()`. That is needed because iceoryx2 0.10's event is a Unix
/// datagram plus a notification state in shared memory, and a notifier sends the datagram
/// only when the state is not already "notified". A notify that lands while the listener
/// is taking notifications in (between its reset of the state and its read of the socket)
/// leaves the state "notified" with its datagram read: the descriptor then stays silent,
/// and every later notify is skipped, until the listener takes notifications in again.
/// Polled bare, the controller's descriptor slept until its watchdog, four ticks later:
/// 106 of 110 deadline misses in a 5-minute soak were ticks it never answered, and 7
/// misses were left once it waited this way. Taking them in here clears such a state,
/// and `ready()` finds the sample whose datagram was read.
pub fn wait_for_event(
    listener: &Listener<ipc::Service>,
    timeout: Duration,
    ready: impl Fn() -> bool,
) -> Wake {
    let mut pending = false;
    let _ = listener.try_wait(|_| pending = true);
    if pending || ready() {
        return Wake::Event;
    }
    // SAFETY: the descriptor stays owned by `listener`, which outlives this call.
    let fd = unsafe { listener.file_descriptor().native_handle() };
    let mut pfd = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let ts = timespec_from_ns(timeout.as_nanos().min(u128::from(u64::MAX)) as u64);
    // SAFETY: one valid pollfd, a valid timespec, no signal mask change.
    let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
    match rc {
        n if n > 0 => Wake::Event,
        0 => Wake::Timeout,
        _ => Wake::Interrupted,
    }
}

/// [`wait_for_event`] with a bounded busy-wait: blocks until `spin_from_ns`
/// (CLOCK_MONOTONIC), then polls the listener without blocking until `spin_until_ns`, then
/// blocks again for what is left of `timeout` (counted from the call). The busy part keeps
/// the thread running when the event is expected, so its arrival costs no wake-up from
/// idle; it also keeps the CPU busy, so it belongs only on a CPU of its own.
pub fn wait_for_event_spinning(
    listener: &Listener<ipc::Service>,
    timeout: Duration,
    spin_from_ns: u64,
    spin_until_ns: u64,
    ready: impl Fn() -> bool,
) -> Wake {
    let start = monotonic_ns();
    let end = start.saturating_add(timeout.as_nanos().min(u128::from(u64::MAX)) as u64);
    let spin_from = spin_from_ns.clamp(start, end);
    let spin_until = spin_until_ns.clamp(spin_from, end);
    if spin_from > start {
        match wait_for_event(listener, Duration::from_nanos(spin_from - start), &ready) {
            Wake::Timeout => {}
            other => return other,
        }
    }
    loop {
        match wait_for_event(listener, Duration::ZERO, &ready) {
            Wake::Timeout => {}
            other => return other,
        }
        let now = monotonic_ns();
        if now >= spin_until {
            return wait_for_event(
                listener,
                Duration::from_nanos(end.saturating_sub(now)),
                &ready,
            );
        }
        std::hint::spin_loop();
    }
}

/// Removes what dead afsmc processes left (nodes, their ports and segments); returns how
/// many dead nodes were cleaned. Costs milliseconds: never call it from the tick.
pub fn remove_dead_nodes() -> usize {
    let Ok(cfg) = iceoryx_config() else { return 0 };
    let mut cleaned = 0;
    let _ = Node::<ipc::Service>::list(&cfg, |state| {
        if let NodeState::Dead(view) = state {
            if view.try_remove_stale_resources().is_ok() {
                cleaned += 1;
            }
        }
        CallbackProgression::Continue
    });
    cleaned
}

/// The services and live or dead nodes whose names contain `instance`: what an
/// instance still holds. Empty once every process of it has ended and been cleaned.
pub fn instance_resources(instance: &str) -> Vec<String> {
    let Ok(cfg) = iceoryx_config() else {
        return Vec::new();
    };
    let mut found = Vec::new();
    let _ = ipc::Service::list(&cfg, |details| {
        let name = details.static_details.name().as_str().to_string();
        if name.contains(instance) {
            found.push(format!("service {name}"));
        }
        CallbackProgression::Continue
    });
    let _ = Node::<ipc::Service>::list(&cfg, |state| {
        let (kind, name) = match &state {
            NodeState::Alive(v) => (
                "live node",
                v.details().as_ref().map(|d| d.name().as_str().to_string()),
            ),
            NodeState::Dead(v) => (
                "dead node",
                v.details().as_ref().map(|d| d.name().as_str().to_string()),
            ),
            _ => ("node", None),
        };
        if let Some(name) = name.filter(|n| n.contains(instance)) {
            found.push(format!("{kind} {name}"));
        }
        CallbackProgression::Continue
    });
    found
}
