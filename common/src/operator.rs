//! The operator's services: commands to a running controller (`afsmc set`, `get`,
//! `params`, `stop`, `estop`, `resume`) and the events that record what they changed.
//! docs/wire.md §10 documents both; a plant needs neither.
//!
//! - `afsmc/<instance>/operator`: request-response. A client sends an
//!   [`OperatorRequest`]; the controller's command thread answers with one
//!   [`OperatorResponse`], after the loop has taken the command at a tick boundary (a
//!   change, a stop, an estop) or at once (a `get`). The loop itself never waits on it.
//! - `afsmc/<instance>/operator/events`: publish-subscribe, the controller its one
//!   publisher. One [`OperatorEvent`] per key changed and per command taken, with the tick
//!   it took effect at; the launcher records them, `afsmc watch` shows them.
//!
//! Who may send: the services live under the user's own iceoryx2 root (0700) and their
//! shared memory is 0600, so only processes of the instance's Unix user can open them.

use iceoryx2::port::client::Client;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubService;
use iceoryx2::service::port_factory::request_response::PortFactory as RequestResponseService;

use crate::iox::{self, IpcError};

/// Bytes of text a request carries (`key=value` pairs, one per line, or key names).
pub const REQUEST_TEXT: usize = 1024;
/// Bytes of text a response carries.
pub const RESPONSE_TEXT: usize = 8192;
/// Bytes of a key's name in an event.
pub const KEY_TEXT: usize = 64;
/// `at_tick` when a command takes effect at the next tick.
pub const NEXT_TICK: u64 = u64::MAX;

/// What a request asks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum Command {
    /// Change keys (the text: `key=value` lines), atomically at one tick.
    Set = 1,
    /// The values in force of the keys named (one per line; none: every live key).
    Get = 2,
    /// Every key that can change live, its value and what it is.
    Params = 3,
    /// End the run cleanly.
    Stop = 4,
    /// The safe state at once, held until `Resume`.
    Estop = 5,
    /// Leave an estop, continuing from the kept adaptation.
    Resume = 6,
}

impl Command {
    pub const ALL: [Command; 6] = [
        Command::Set,
        Command::Get,
        Command::Params,
        Command::Stop,
        Command::Estop,
        Command::Resume,
    ];

    pub fn from_code(code: u32) -> Option<Command> {
        Command::ALL.into_iter().find(|c| *c as u32 == code)
    }

    pub fn name(self) -> &'static str {
        match self {
            Command::Set => "set",
            Command::Get => "get",
            Command::Params => "params",
            Command::Stop => "stop",
            Command::Estop => "estop",
            Command::Resume => "resume",
        }
    }
}

/// A command from an operator. On `afsmc/<instance>/operator` (request).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("afsmc/OperatorRequest/v2")]
pub struct OperatorRequest {
    /// A [`Command`] code.
    pub command: u32,
    /// Who sends it: its process id and Unix user id.
    pub client_pid: u32,
    pub client_uid: u32,
    /// Bytes of `text` used.
    pub text_len: u32,
    /// CLOCK_MONOTONIC when the client sent it (ns), stamped right before the send: the
    /// latency to its tick is measured from here.
    pub sent_ns: u64,
    /// The tick at which a `set` takes effect ([`NEXT_TICK`]: the next one). A tick
    /// already passed is refused.
    pub at_tick: u64,
    pub text: [u8; REQUEST_TEXT],
}

impl OperatorRequest {
    /// A request from this process, sent now; `text` beyond [`REQUEST_TEXT`] bytes is an
    /// error the caller reports.
    pub fn new(command: Command, text: &str, at_tick: u64) -> Result<Self, TextTooLong> {
        let mut buf = [0u8; REQUEST_TEXT];
        let len = put_text(&mut buf, text)?;
        Ok(Self {
            command: command as u32,
            client_pid: std::process::id(),
            // SAFETY: geteuid has no preconditions and cannot fail.
            client_uid: unsafe { libc::geteuid() },
            text_len: len as u32,
            sent_ns: iox::monotonic_ns(),
            at_tick,
            text: buf,
        })
    }

    /// The text, as far as it is UTF-8.
    pub fn text(&self) -> &str {
        get_text(&self.text, self.text_len)
    }
}

/// How a command ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum Outcome {
    /// Done: `tick` says when it took effect (for `get` and `params`, the last tick run).
    Done = 0,
    /// Refused: a bad value, a key that cannot change live, a tick already passed; the
    /// text says why. Nothing changed.
    Refused = 1,
    /// Taken, but no tick has run since (the plant is not ticking): it takes effect at
    /// the next tick.
    Queued = 2,
}

impl Outcome {
    pub fn from_code(code: u32) -> Option<Outcome> {
        [Outcome::Done, Outcome::Refused, Outcome::Queued]
            .into_iter()
            .find(|o| *o as u32 == code)
    }
}

/// The answer to one request. On `afsmc/<instance>/operator` (response).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("afsmc/OperatorResponse/v2")]
pub struct OperatorResponse {
    /// An [`Outcome`] code.
    pub outcome: u32,
    /// Bytes of `text` used.
    pub text_len: u32,
    /// The tick at which the command took effect.
    pub tick: u64,
    /// Request sent → the tick boundary at which it took effect (ns, CLOCK_MONOTONIC).
    pub latency_ns: u64,
    pub text: [u8; RESPONSE_TEXT],
}

impl OperatorResponse {
    /// A response whose text is cut at [`RESPONSE_TEXT`] bytes (on a character boundary).
    pub fn new(outcome: Outcome, tick: u64, latency_ns: u64, text: &str) -> Self {
        let mut buf = [0u8; RESPONSE_TEXT];
        let len = put_text_cut(&mut buf, text);
        Self {
            outcome: outcome as u32,
            text_len: len as u32,
            tick,
            latency_ns,
            text: buf,
        }
    }

    pub fn text(&self) -> &str {
        get_text(&self.text, self.text_len)
    }
}

/// What an event records.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum EventKind {
    /// A key changed (`key`, `old` → `new`).
    Set = 1,
    Stop = 4,
    Estop = 5,
    Resume = 6,
}

impl EventKind {
    pub fn from_code(code: u32) -> Option<EventKind> {
        [
            EventKind::Set,
            EventKind::Stop,
            EventKind::Estop,
            EventKind::Resume,
        ]
        .into_iter()
        .find(|k| *k as u32 == code)
    }

    pub fn name(self) -> &'static str {
        match self {
            EventKind::Set => "set",
            EventKind::Stop => "stop",
            EventKind::Estop => "estop",
            EventKind::Resume => "resume",
        }
    }
}

/// One change or command, at the tick it took effect. On `afsmc/<instance>/operator/events`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("afsmc/OperatorEvent/v2")]
pub struct OperatorEvent {
    /// The plant's epoch and the tick at which it took effect.
    pub epoch: u64,
    pub tick: u64,
    /// t of that tick (s).
    pub t_s: f64,
    /// The key's value before and after (a `set`); NaN for a command.
    pub old: f64,
    pub new: f64,
    /// Request sent → tick boundary (ns); 0 for a scheduled change.
    pub latency_ns: u64,
    /// An [`EventKind`] code.
    pub kind: u32,
    /// Who sent it: process id and Unix user id; pid 0: the configuration's `[[schedule]]`.
    pub by_pid: u32,
    pub by_uid: u32,
    pub key_len: u32,
    pub key: [u8; KEY_TEXT],
}

impl OperatorEvent {
    pub fn key(&self) -> &str {
        get_text(&self.key, self.key_len)
    }

    /// Who sent it, in words.
    pub fn by(&self) -> String {
        if self.by_pid == 0 {
            "schedule".into()
        } else {
            format!("pid {} (uid {})", self.by_pid, self.by_uid)
        }
    }

    /// `key`, cut at [`KEY_TEXT`] bytes.
    pub fn with_key(mut self, key: &str) -> Self {
        self.key = [0; KEY_TEXT];
        self.key_len = put_text_cut(&mut self.key, key) as u32;
        self
    }
}

/// Text longer than a message holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("the command's text is {len} bytes; at most {max} fit in one request")]
pub struct TextTooLong {
    pub len: usize,
    pub max: usize,
}

fn put_text(buf: &mut [u8], text: &str) -> Result<usize, TextTooLong> {
    if text.len() > buf.len() {
        return Err(TextTooLong {
            len: text.len(),
            max: buf.len(),
        });
    }
    buf[..text.len()].copy_from_slice(text.as_bytes());
    Ok(text.len())
}

fn put_text_cut(buf: &mut [u8], text: &str) -> usize {
    let mut end = text.len().min(buf.len());
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    buf[..end].copy_from_slice(&text.as_bytes()[..end]);
    end
}

fn get_text(buf: &[u8], len: u32) -> &str {
    let bytes = &buf[..(len as usize).min(buf.len())];
    match std::str::from_utf8(bytes) {
        Ok(s) => s,
        Err(e) => std::str::from_utf8(&bytes[..e.valid_up_to()]).unwrap_or(""),
    }
}

/// The names of an instance's operator services.
pub fn command_service(instance: &str) -> String {
    format!("afsmc/{instance}/operator")
}

pub fn events_service(instance: &str) -> String {
    format!("afsmc/{instance}/operator/events")
}

/// The event service a client notifies after each request, so the controller's command
/// thread sleeps until there is one (no polling while nobody operates).
pub fn wake_service(instance: &str) -> String {
    format!("afsmc/{instance}/operator/wake")
}

/// Opens (or creates) the instance's wake-up event service.
pub fn open_wake(
    node: &Node<ipc::Service>,
    instance: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, IpcError> {
    let name = wake_service(instance);
    let service = node
        .service_builder(&iox::service_name(&name)?)
        .event()
        .max_notifiers(MAX_CLIENTS)
        .max_listeners(1)
        .open_or_create()
        .map_err(|e| IpcError::service(&name, e))?;
    iox::guard_shared_memory()?;
    Ok(service)
}

/// Clients that may be connected at once (operators, `afsmc watch` prompts, scripts).
pub const MAX_CLIENTS: usize = 16;
/// Events a subscriber keeps (and a late one is given: the newest of them).
pub const EVENT_BUFFER: usize = 256;

/// A request the controller took from the service, to be answered.
pub type ActiveRequest = iceoryx2::active_request::ActiveRequest<
    ipc::Service,
    OperatorRequest,
    (),
    OperatorResponse,
    (),
>;

/// The command service of an instance.
pub type CommandService =
    RequestResponseService<ipc::Service, OperatorRequest, (), OperatorResponse, ()>;

/// Opens (or creates) the instance's command service.
pub fn open_commands(
    node: &Node<ipc::Service>,
    instance: &str,
) -> Result<RequestResponseService<ipc::Service, OperatorRequest, (), OperatorResponse, ()>, IpcError>
{
    let name = command_service(instance);
    let service = node
        .service_builder(&iox::service_name(&name)?)
        .request_response::<OperatorRequest, OperatorResponse>()
        .max_servers(1)
        .max_clients(MAX_CLIENTS)
        .max_active_requests_per_client(4)
        .max_response_buffer_size(4)
        .enable_safe_overflow_for_requests(false)
        .enable_safe_overflow_for_responses(false)
        .open_or_create()
        .map_err(|e| IpcError::service(&name, e))?;
    iox::guard_shared_memory()?;
    // A service made beforehand for two servers would let a second one answer beside the
    // controller (iceoryx2 opens it although one is asked for).
    iox::admits_one(
        &service,
        &name,
        "servers",
        service.static_config().max_servers(),
    )?;
    Ok(service)
}

/// The pid of the node whose client sent `active`, as the command service lists it (the
/// channel the request came through, not what the request declares).
pub fn sender_pid(commands: &CommandService, active: &ActiveRequest) -> Option<u32> {
    let client = active.header().client_id();
    let mut pid = None;
    commands.dynamic_config().list_clients(|d| {
        if d.client_id == client {
            pid = d
                .node_id
                .pid::<ipc::Service>()
                .ok()
                .map(|p| p.value() as u32);
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    pid
}

/// Opens (or creates) the instance's event service.
pub fn open_events(
    node: &Node<ipc::Service>,
    instance: &str,
) -> Result<PubSubService<ipc::Service, OperatorEvent, ()>, IpcError> {
    let name = events_service(instance);
    let service = node
        .service_builder(&iox::service_name(&name)?)
        .publish_subscribe::<OperatorEvent>()
        .history_size(EVENT_BUFFER)
        .subscriber_max_buffer_size(EVENT_BUFFER)
        .max_publishers(1)
        .max_subscribers(8)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| IpcError::service(&name, e))?;
    iox::guard_shared_memory()?;
    // One made beforehand for two publishers would let a forger publish events beside the
    // controller's.
    iox::admits_one(
        &service,
        &name,
        "publishers",
        service.static_config().max_publishers(),
    )?;
    Ok(service)
}

/// The controller's end: the one server of the command service. A server already there
/// (another process serving the instance's commands) is refused, naming its pid.
pub fn server(
    service: &RequestResponseService<ipc::Service, OperatorRequest, (), OperatorResponse, ()>,
    instance: &str,
) -> Result<Server<ipc::Service, OperatorRequest, (), OperatorResponse, ()>, IpcError> {
    service.server_builder().create().map_err(|e| {
        let holders = server_pids(service);
        if holders.is_empty() {
            IpcError::port("server", &command_service(instance), e)
        } else {
            IpcError::Taken {
                what: format!("the one server of {:?}", command_service(instance)),
                holders: join_pids(&holders),
            }
        }
    })
}

/// The controller's end of the wake-up service: its one listener. A listener already
/// there is refused, naming its pid.
pub fn wake_listener(
    wake: &iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
    instance: &str,
) -> Result<iceoryx2::port::listener::Listener<ipc::Service>, IpcError> {
    let name = wake_service(instance);
    iox::listener(wake, &name).map_err(|e| {
        let holders = listener_pids(wake);
        if holders.is_empty() {
            e
        } else {
            IpcError::Taken {
                what: format!("the one listener of {name:?}"),
                holders: join_pids(&holders),
            }
        }
    })
}

/// The process ids of the servers now on the command service.
pub fn server_pids(service: &CommandService) -> Vec<u32> {
    let mut pids = Vec::new();
    service.dynamic_config().list_servers(|d| {
        if let Ok(pid) = d.node_id.pid::<ipc::Service>() {
            pids.push(pid.value() as u32);
        }
        CallbackProgression::Continue
    });
    pids
}

/// The process ids of the listeners now on an event service.
pub fn listener_pids(
    service: &iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
) -> Vec<u32> {
    let mut pids = Vec::new();
    service.dynamic_config().list_listeners(|d| {
        if let Ok(pid) = d.node_id.pid::<ipc::Service>() {
            pids.push(pid.value() as u32);
        }
        CallbackProgression::Continue
    });
    pids
}

fn join_pids(pids: &[u32]) -> String {
    pids.iter()
        .map(u32::to_string)
        .collect::<Vec<_>>()
        .join(", ")
}

/// Every operator service of `instance` whose one place (the command server, the events'
/// one publisher, the wake-up's one listener) is already held, with its holders: what a
/// launcher checks before it starts a controller, which would otherwise find them taken.
/// Opens (or creates) the services on `node`.
pub fn held_places(
    node: &Node<ipc::Service>,
    instance: &str,
) -> Result<Vec<(String, String)>, IpcError> {
    let mut held = Vec::new();
    let commands = open_commands(node, instance)?;
    let servers = server_pids(&commands);
    if !servers.is_empty() {
        held.push((
            format!("the one server of {:?}", command_service(instance)),
            join_pids(&servers),
        ));
    }
    let events = open_events(node, instance)?;
    let publishers = iox::publisher_pids(&events);
    if !publishers.is_empty() {
        held.push((
            format!("the one publisher of {:?}", events_service(instance)),
            publishers.join(", "),
        ));
    }
    let wake = open_wake(node, instance)?;
    let listeners = listener_pids(&wake);
    if !listeners.is_empty() {
        held.push((
            format!("the one listener of {:?}", wake_service(instance)),
            join_pids(&listeners),
        ));
    }
    Ok(held)
}

/// An operator's end.
pub fn client(
    service: &RequestResponseService<ipc::Service, OperatorRequest, (), OperatorResponse, ()>,
    instance: &str,
) -> Result<Client<ipc::Service, OperatorRequest, (), OperatorResponse, ()>, IpcError> {
    service
        .client_builder()
        .create()
        .map_err(|e| IpcError::port("client", &command_service(instance), e))
}

/// Why a command got no answer.
#[derive(Debug, thiserror::Error)]
pub enum OperatorError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Text(#[from] TextTooLong),
    /// Nothing serves the instance's commands: no controller runs for it (as this user).
    #[error(
        "no controller of instance {instance:?} is running as this user (nothing serves \
         {service:?}); `afsmc run --instance {instance}` starts one"
    )]
    NoController { instance: String, service: String },
    /// What serves the command service is not the instance's controller: its answer
    /// would not be the controller's, so it is not asked (or not believed).
    #[error(
        "refusing the answer of process {server} on {service:?}: it is not the controller of \
         instance {instance:?} ({controller}); a process of this user has taken the command \
         service's place, and the command was not carried out by the controller"
    )]
    NotTheController {
        instance: String,
        service: String,
        server: String,
        controller: String,
    },
    /// The controller took the request but did not answer in time.
    #[error(
        "instance {instance:?} did not answer within {waited_s} s (its controller may be \
         stalled, or the change waits for a tick not yet run)"
    )]
    NoAnswer { instance: String, waited_s: f64 },
}

/// An operator's connection to one instance: its own node, the command service and a
/// client, kept for as many requests as needed.
#[allow(missing_debug_implementations)]
pub struct OperatorClient {
    instance: String,
    client: Client<ipc::Service, OperatorRequest, (), OperatorResponse, ()>,
    service: RequestResponseService<ipc::Service, OperatorRequest, (), OperatorResponse, ()>,
    wake: iceoryx2::port::notifier::Notifier<ipc::Service>,
    _wake_service: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
    // Declared last: dropped after the ports.
    _node: Node<ipc::Service>,
}

impl OperatorClient {
    /// Connects to `instance` as the node `operator-<pid>-<n>-<instance>`.
    pub fn connect(instance: &str) -> Result<Self, OperatorError> {
        static CONNECTIONS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let n = CONNECTIONS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let node = iox::create_node(&format!("operator-{}-{n}-{instance}", std::process::id()))?;
        let service = open_commands(&node, instance)?;
        if service.dynamic_config().number_of_servers() == 0 {
            return Err(no_controller(instance));
        }
        served_by_the_controller(&service, instance)?;
        let client = client(&service, instance)?;
        let wake_service = open_wake(&node, instance)?;
        let wake = iox::notifier(&wake_service, &self::wake_service(instance))?;
        Ok(Self {
            instance: instance.into(),
            client,
            service,
            wake,
            _wake_service: wake_service,
            _node: node,
        })
    }

    /// Sends `request` (its `sent_ns` stamped now) and waits up to `timeout` for its
    /// answer.
    pub fn request(
        &self,
        mut request: OperatorRequest,
        timeout: std::time::Duration,
    ) -> Result<OperatorResponse, OperatorError> {
        let name = command_service(&self.instance);
        let deadline = std::time::Instant::now() + timeout;
        // A request that reached no server while the service lists one was sent before
        // the connection to it was made (seen under load, one `set` in six): it was
        // delivered to no one, so sending it again cannot duplicate it.
        let pending = loop {
            request.sent_ns = iox::monotonic_ns();
            let pending = self
                .client
                .send_copy(request)
                .map_err(|e| IpcError::transfer("send", &name, e))?;
            if pending.number_of_server_connections() > 0 {
                break pending;
            }
            if self.service.dynamic_config().number_of_servers() == 0 {
                return Err(no_controller(&self.instance));
            }
            if std::time::Instant::now() >= deadline {
                return Err(OperatorError::NoAnswer {
                    instance: self.instance.clone(),
                    waited_s: timeout.as_secs_f64(),
                });
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        };
        iox::notify(&self.wake, &wake_service(&self.instance))?;
        loop {
            if let Some(response) = pending
                .receive()
                .map_err(|e| IpcError::transfer("receive", &name, e))?
            {
                // Believed only while the one server is still the controller's.
                served_by_the_controller(&self.service, &self.instance)?;
                return Ok(*response);
            }
            if std::time::Instant::now() >= deadline {
                return Err(OperatorError::NoAnswer {
                    instance: self.instance.clone(),
                    waited_s: timeout.as_secs_f64(),
                });
            }
            if self.service.dynamic_config().number_of_servers() == 0 {
                return Err(no_controller(&self.instance));
            }
            std::thread::sleep(std::time::Duration::from_micros(100));
        }
    }
}

/// Whether the one server of the command service is the instance's controller: the
/// process of the one live node `controller-<instance>` (the controller's own node, which
/// a second controller of the instance is refused). Its operator thread serves from a node
/// of its own in the same process, so the pids are equal.
fn served_by_the_controller(service: &CommandService, instance: &str) -> Result<(), OperatorError> {
    let servers = server_pids(service);
    let controllers = iox::live_node_pids(&format!("controller-{instance}"));
    match (servers.as_slice(), controllers.as_slice()) {
        ([s], [c]) if s == c => Ok(()),
        ([], _) => Err(no_controller(instance)),
        _ => Err(OperatorError::NotTheController {
            instance: instance.into(),
            service: command_service(instance),
            server: join_pids(&servers),
            controller: match controllers.as_slice() {
                [] => format!("no node controller-{instance} runs"),
                [c] => format!("its controller is process {c}"),
                many => format!(
                    "{} nodes named controller-{instance} run: processes {}",
                    many.len(),
                    join_pids(many)
                ),
            },
        }),
    }
}

fn no_controller(instance: &str) -> OperatorError {
    OperatorError::NoController {
        instance: instance.into(),
        service: command_service(instance),
    }
}

/// Sends one request to the controller of `instance` and waits up to `timeout` for its
/// answer, on a connection of its own.
pub fn request(
    instance: &str,
    request: OperatorRequest,
    timeout: std::time::Duration,
) -> Result<OperatorResponse, OperatorError> {
    OperatorClient::connect(instance)?.request(request, timeout)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_round_trips_and_is_cut_on_a_character_boundary() {
        let r = OperatorRequest::new(Command::Set, "controller.k1=4", NEXT_TICK).unwrap();
        assert_eq!(r.text(), "controller.k1=4");
        assert!(OperatorRequest::new(Command::Set, &"x".repeat(REQUEST_TEXT + 1), 0).is_err());
        let long = "θ".repeat(RESPONSE_TEXT);
        let resp = OperatorResponse::new(Outcome::Done, 1, 2, &long);
        assert!(resp.text().len() <= RESPONSE_TEXT && resp.text().starts_with('θ'));
        for c in Command::ALL {
            assert_eq!(Command::from_code(c as u32), Some(c));
        }
    }

    #[test]
    fn sizes_are_those_of_docs_wire_md() {
        assert_eq!(std::mem::size_of::<OperatorRequest>(), 1056);
        assert_eq!(std::mem::size_of::<OperatorResponse>(), 8216);
        assert_eq!(std::mem::size_of::<OperatorEvent>(), 128);
    }
}
