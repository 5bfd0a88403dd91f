//! The bridge loop: one per host and instance.
//!
//! Every service crosses in the direction of its publisher: state, plant telemetry and
//! plant status from the plant's host; control, controller telemetry and controller status
//! from the controller's. For a service this host *exports*, the bridge holds a local
//! subscriber (and, for state and control, a listener) only while the other host has a
//! subscriber (listener) on it, and puts every sample on Zenoh as its bytes. For a service
//! it *imports*, it holds a local publisher (and notifier) while the other host has a
//! publisher, and publishes what arrives, raising the event the waiting side sleeps on.
//! Which ports exist on each host crosses as Zenoh liveliness tokens, so the plant's
//! start-up handshake (docs/wire.md §5.1) sees the controller and the launcher behind the
//! bridge as it would see them on one host, and a bridge that dies or a link that breaks
//! takes them away again.

use std::os::fd::{AsRawFd as _, FromRawFd as _, OwnedFd};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use afsmc_common::iox::{self, IpcError, ServiceKind};
use afsmc_common::wire::{
    ControlInput, ControllerStatus, ControllerTelemetry, PlantState, PlantStatus, PlantTelemetry,
};
use afsmc_config::Config;
use afsmc_config::Mode;
use iceoryx2::prelude::*;
use zenoh::liveliness::LivelinessToken;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait as _};

use crate::bytes::{as_bytes, from_bytes, Wire};
use crate::link::{data_key, presence_prefix, zenoh_config};
use crate::ports::{self, Event, Listen, Notify, Pub, PubSub, Sub, Ts};

/// Which host this bridge is on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    /// The plant's host: exports state, plant telemetry and status; imports control.
    Plant,
    /// The controller's (and the launcher's) host: exports control, controller telemetry
    /// and status; imports state, plant telemetry and status.
    Controller,
}

impl Side {
    pub fn name(self) -> &'static str {
        match self {
            Side::Plant => "plant",
            Side::Controller => "controller",
        }
    }

    fn other(self) -> Side {
        match self {
            Side::Plant => Side::Controller,
            Side::Controller => Side::Plant,
        }
    }
}

/// Why the bridge could not run.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// A local iceoryx2 service or port.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// Zenoh refused something.
    #[error("{what}: {detail}")]
    Zenoh { what: String, detail: String },
    /// The operating system refused something the bridge needs.
    #[error("{what}: {source}")]
    Os {
        what: &'static str,
        #[source]
        source: std::io::Error,
    },
}

fn zenoh_error(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> BridgeError {
    let what = what.into();
    move |e| BridgeError::Zenoh {
        what,
        detail: e.to_string(),
    }
}

/// What the other host holds on one service, as its liveliness tokens say.
#[derive(Debug, Default)]
struct Remote {
    publisher: AtomicBool,
    subscriber: AtomicBool,
    listener: AtomicBool,
}

/// One service of the instance, as the bridge sees it.
#[derive(Clone, Copy, Debug)]
struct Spec {
    /// The name under `afsmc/<instance>/` and `afsmc/<link>/`.
    suffix: &'static str,
    /// Its event service, for state and control.
    event_suffix: Option<&'static str>,
    kind: ServiceKind,
    /// Whose host publishes it.
    from: Side,
    /// Who reads it, in words.
    reader: &'static str,
    /// Status: forwarded after the telemetry that was published before it, so the
    /// launcher never sees a final status ahead of the last rows.
    staged: bool,
}

const STATE: Spec = Spec {
    suffix: "state",
    event_suffix: Some("state/event"),
    kind: ServiceKind::Sample,
    from: Side::Plant,
    reader: "the controller",
    staged: false,
};
const CONTROL: Spec = Spec {
    suffix: "control",
    event_suffix: Some("control/event"),
    kind: ServiceKind::Sample,
    from: Side::Controller,
    reader: "the plant",
    staged: false,
};
const PLANT_TELEMETRY: Spec = Spec {
    suffix: "telemetry/plant",
    event_suffix: None,
    kind: ServiceKind::Telemetry,
    from: Side::Plant,
    reader: "the launcher",
    staged: false,
};
const CONTROLLER_TELEMETRY: Spec = Spec {
    suffix: "telemetry/controller",
    event_suffix: None,
    kind: ServiceKind::Telemetry,
    from: Side::Controller,
    reader: "the launcher",
    staged: false,
};
const PLANT_STATUS: Spec = Spec {
    suffix: "status/plant",
    event_suffix: None,
    kind: ServiceKind::Sample,
    from: Side::Plant,
    reader: "the launcher",
    staged: true,
};
const CONTROLLER_STATUS: Spec = Spec {
    suffix: "status/controller",
    event_suffix: None,
    kind: ServiceKind::Sample,
    from: Side::Controller,
    reader: "the launcher",
    staged: true,
};

/// What both kinds of route share: names, the other host's presence, this host's tokens.
struct Common {
    spec: Spec,
    name: String,
    event_name: Option<String>,
    remote: Arc<Remote>,
    /// Token key prefix for this host's ports on this service.
    token_prefix: String,
}

impl Common {
    fn new(spec: Spec, instance: &str, link: &str, side: Side) -> Self {
        let base = format!("afsmc/{instance}/");
        Self {
            spec,
            name: format!("{base}{}", spec.suffix),
            event_name: spec.event_suffix.map(|e| format!("{base}{e}")),
            remote: Arc::new(Remote::default()),
            token_prefix: format!("{}/{}", presence_prefix(link, side.name()), spec.suffix),
        }
    }
}

/// Declares or undeclares this host's token for `port` to match `present`.
fn set_token(
    session: &Session,
    token: &mut Option<LivelinessToken>,
    key: String,
    present: bool,
) -> Result<(), BridgeError> {
    match (present, token.is_some()) {
        (true, false) => {
            *token = Some(
                session
                    .liveliness()
                    .declare_token(key.clone())
                    .wait()
                    .map_err(zenoh_error(format!("cannot declare the Zenoh token {key}")))?,
            );
        }
        (false, true) => {
            if let Some(t) = token.take() {
                let _ = t.undeclare().wait();
            }
        }
        _ => {}
    }
    Ok(())
}

/// The parts of a route the main loop drives.
trait Route {
    /// Matches the local ports to the other host's presence and announces this host's.
    fn maintain(&mut self, session: &Session) -> Result<(), BridgeError>;
    /// Export: receives what is queued (staged routes keep it for [`Route::forward`]).
    fn stage(&mut self) {}
    /// Export: puts what was received on Zenoh.
    fn forward(&mut self) {}
    /// Export: the listener's descriptor, when one is open.
    fn listener_fd(&self) -> Option<i32> {
        None
    }
    /// Export: takes in the notifications already pending before the loop polls the
    /// descriptor; true if there were any, or if samples wait that the next
    /// [`Route::forward`] sends. A notify that lands while notifications are taken in can
    /// leave iceoryx2's event marked notified with its datagram read, and the descriptor
    /// silent until they are taken in again (`afsmc_common::iox::wait_for_event`).
    fn pending(&self) -> bool {
        false
    }
    /// Counters, in words, for the summary at exit.
    fn summary(&self) -> String;
    fn spec(&self) -> &Spec;
    /// The other host's presence on this service, as its tokens say.
    fn remote(&self) -> Arc<Remote> {
        Arc::clone(&self.common().remote)
    }
    fn common(&self) -> &Common;
}

/// A service this host exports: local subscriber → Zenoh.
struct Export<T: Wire> {
    c: Common,
    other: Side,
    service: PubSub<T>,
    event: Option<Event>,
    subscriber: Option<Sub<T>>,
    listener: Option<Listen>,
    zenoh: zenoh::pubsub::Publisher<'static>,
    publisher_token: Option<LivelinessToken>,
    held: Vec<T>,
    forwarded: u64,
    failed: u64,
}

impl<T: Wire + ZeroCopySend> Export<T> {
    fn new(
        c: Common,
        node: &Node<Ts>,
        session: &Session,
        link: &str,
        side: Side,
        lockstep: bool,
    ) -> Result<Self, BridgeError> {
        let service = ports::open_pubsub::<T>(node, &c.name, c.spec.kind)?;
        let event = match &c.event_name {
            Some(n) => Some(ports::open_event(node, n)?),
            None => None,
        };
        let key = data_key(link, c.spec.suffix);
        // Lockstep loses nothing (a full queue waits); realtime keeps the newest.
        let congestion = if lockstep {
            CongestionControl::Block
        } else {
            CongestionControl::Drop
        };
        // State and control are the loop: sent at once, ahead of telemetry.
        let (priority, express) = if c.spec.event_suffix.is_some() {
            (Priority::RealTime, true)
        } else {
            (Priority::Data, false)
        };
        let zenoh = session
            .declare_publisher(key.clone())
            .congestion_control(congestion)
            .priority(priority)
            .express(express)
            .wait()
            .map_err(zenoh_error(format!(
                "cannot declare the Zenoh publisher {key}"
            )))?;
        Ok(Self {
            c,
            other: side.other(),
            service,
            event,
            subscriber: None,
            listener: None,
            zenoh,
            publisher_token: None,
            held: Vec::with_capacity(iox::SAMPLE_BUFFER),
            forwarded: 0,
            failed: 0,
        })
    }

    fn put(&mut self, value: &T) {
        match self.zenoh.put(as_bytes(value).to_vec()).wait() {
            Ok(()) => self.forwarded += 1,
            Err(_) => self.failed += 1,
        }
    }

    fn receive_into_held(&mut self) {
        let Some(sub) = &self.subscriber else { return };
        loop {
            match sub.receive() {
                Ok(Some(sample)) => {
                    let value = *sample;
                    drop(sample);
                    self.held.push(value);
                    if self.held.len() >= self.held.capacity() && self.c.spec.staged {
                        break;
                    }
                }
                Ok(None) => break,
                Err(_) => {
                    self.failed += 1;
                    break;
                }
            }
        }
    }
}

impl<T: Wire + ZeroCopySend> Route for Export<T> {
    fn spec(&self) -> &Spec {
        &self.c.spec
    }

    fn common(&self) -> &Common {
        &self.c
    }

    fn maintain(&mut self, session: &Session) -> Result<(), BridgeError> {
        let here = self.service.dynamic_config().number_of_publishers() > 0;
        set_token(
            session,
            &mut self.publisher_token,
            format!("{}/publisher", self.c.token_prefix),
            here,
        )?;
        let spec = self.c.spec;
        let wanted = self.c.remote.subscriber.load(Ordering::Acquire);
        if wanted && self.subscriber.is_none() {
            self.subscriber = Some(ports::subscriber(&self.service, &self.c.name, spec.kind)?);
            tracing::info!(
                "{}: {} on the {} host is reading; forwarding this host's samples",
                spec.suffix,
                spec.reader,
                self.other.name()
            );
        } else if !wanted && self.subscriber.is_some() {
            self.subscriber = None;
            self.held.clear();
            tracing::info!(
                "{}: nobody reads on the {} host any more (or the link is down); stopped \
                 forwarding",
                spec.suffix,
                self.other.name()
            );
        }
        if let (Some(event), Some(name)) = (&self.event, &self.c.event_name) {
            let wanted = self.c.remote.listener.load(Ordering::Acquire);
            if wanted && self.listener.is_none() {
                self.listener = Some(ports::listener(event, name)?);
            } else if !wanted {
                self.listener = None;
            }
        }
        Ok(())
    }

    fn stage(&mut self) {
        if self.c.spec.staged {
            self.receive_into_held();
        }
    }

    fn forward(&mut self) {
        if let Some(listener) = &self.listener {
            let _ = listener.try_wait(|_| {});
        }
        if !self.c.spec.staged {
            self.receive_into_held();
        }
        let held = std::mem::take(&mut self.held);
        for value in &held {
            self.put(value);
        }
        self.held = held;
        self.held.clear();
    }

    fn listener_fd(&self) -> Option<i32> {
        self.listener
            .as_ref()
            // SAFETY: the descriptor stays owned by the listener, which outlives the poll.
            .map(|l| unsafe { l.file_descriptor().native_handle() })
    }

    fn pending(&self) -> bool {
        let Some(listener) = &self.listener else {
            return false;
        };
        let mut any = false;
        let _ = listener.try_wait(|_| any = true);
        // A staged route keeps its samples queued until maintenance on purpose.
        any || (!self.c.spec.staged
            && self
                .subscriber
                .as_ref()
                .is_some_and(|s| s.has_samples().unwrap_or(false)))
    }

    fn summary(&self) -> String {
        format!(
            "{}: {} sent to the {} host, {} failed",
            self.c.spec.suffix,
            self.forwarded,
            self.other.name(),
            self.failed
        )
    }
}

/// The local end of an imported service, used from Zenoh's receive callback.
struct ImportPorts<T: Wire> {
    name: String,
    event_name: Option<String>,
    kind: ServiceKind,
    service: PubSub<T>,
    event: Option<Event>,
    publisher: Option<Pub<T>>,
    notifier: Option<Notify>,
    /// Lockstep telemetry: wait (up to the lockstep timeout) while the reader's buffer is full.
    wait_limit: Option<Duration>,
    stop: Arc<AtomicBool>,
    delivered: u64,
    dropped: u64,
    malformed: u64,
    failed: u64,
}

impl<T: Wire + ZeroCopySend> ImportPorts<T> {
    fn open(&mut self) -> Result<(), IpcError> {
        if self.publisher.is_none() {
            self.publisher = Some(ports::publisher(&self.service, &self.name)?);
        }
        if let (None, Some(event), Some(name)) = (&self.notifier, &self.event, &self.event_name) {
            self.notifier = Some(ports::notifier(event, name)?);
        }
        Ok(())
    }

    fn close(&mut self) {
        self.notifier = None;
        self.publisher = None;
    }

    /// One sample from the other host: publish it here, then raise the event.
    fn deliver(&mut self, bytes: &[u8]) {
        let Some(value) = from_bytes::<T>(bytes) else {
            self.malformed += 1;
            return;
        };
        // Samples can overtake the token that announces their publisher.
        if self.publisher.is_none() && self.open().is_err() {
            self.failed += 1;
            return;
        }
        let Some(publisher) = &self.publisher else {
            return;
        };
        let started = iox::monotonic_ns();
        loop {
            match publisher.send_copy(value) {
                Ok(n) if n > 0 => {
                    self.delivered += 1;
                    break;
                }
                Ok(_) => {
                    let waiting = self.wait_limit.is_some_and(|limit| {
                        self.service.dynamic_config().number_of_subscribers() > 0
                            && !self.stop.load(Ordering::Relaxed)
                            && iox::monotonic_ns() - started < limit.as_nanos() as u64
                    });
                    if !waiting {
                        self.dropped += 1;
                        break;
                    }
                    std::thread::sleep(Duration::from_micros(50));
                }
                Err(_) => {
                    self.failed += 1;
                    break;
                }
            }
        }
        if let Some(notifier) = &self.notifier {
            let _ = notifier.notify();
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// A service this host imports: Zenoh → local publisher.
struct Import<T: Wire> {
    c: Common,
    other: Side,
    ports: Arc<Mutex<ImportPorts<T>>>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
    subscriber_token: Option<LivelinessToken>,
    listener_token: Option<LivelinessToken>,
    remote_publisher_was: bool,
}

impl<T: Wire + ZeroCopySend> Import<T> {
    fn new(
        c: Common,
        node: &Node<Ts>,
        session: &Session,
        link: &str,
        side: Side,
        wait_limit: Option<Duration>,
        stop: Arc<AtomicBool>,
    ) -> Result<Self, BridgeError> {
        let service = ports::open_pubsub::<T>(node, &c.name, c.spec.kind)?;
        let event = match &c.event_name {
            Some(n) => Some(ports::open_event(node, n)?),
            None => None,
        };
        let ports = Arc::new(Mutex::new(ImportPorts {
            name: c.name.clone(),
            event_name: c.event_name.clone(),
            kind: c.spec.kind,
            service,
            event,
            publisher: None,
            notifier: None,
            wait_limit: wait_limit.filter(|_| c.spec.kind == ServiceKind::Telemetry),
            stop,
            delivered: 0,
            dropped: 0,
            malformed: 0,
            failed: 0,
        }));
        let key = data_key(link, c.spec.suffix);
        let target = Arc::clone(&ports);
        let subscriber = session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                let payload = sample.payload().to_bytes();
                lock(&target).deliver(&payload);
            })
            .wait()
            .map_err(zenoh_error(format!(
                "cannot declare the Zenoh subscriber {key}"
            )))?;
        Ok(Self {
            c,
            other: side.other(),
            ports,
            _subscriber: subscriber,
            subscriber_token: None,
            listener_token: None,
            remote_publisher_was: false,
        })
    }
}

impl<T: Wire + ZeroCopySend> Route for Import<T> {
    fn spec(&self) -> &Spec {
        &self.c.spec
    }

    fn common(&self) -> &Common {
        &self.c
    }

    fn maintain(&mut self, session: &Session) -> Result<(), BridgeError> {
        let (subscribers, listeners) = {
            let p = lock(&self.ports);
            (
                p.service.dynamic_config().number_of_subscribers(),
                p.event
                    .as_ref()
                    .map_or(0, |e| e.dynamic_config().number_of_listeners()),
            )
        };
        set_token(
            session,
            &mut self.subscriber_token,
            format!("{}/subscriber", self.c.token_prefix),
            subscribers > 0,
        )?;
        set_token(
            session,
            &mut self.listener_token,
            format!("{}/listener", self.c.token_prefix),
            listeners > 0,
        )?;
        // Opened when the other host's publisher appears (or its first sample arrives);
        // closed when it goes.
        let now = self.c.remote.publisher.load(Ordering::Acquire);
        if now != self.remote_publisher_was {
            self.remote_publisher_was = now;
            let mut p = lock(&self.ports);
            if now {
                p.open()?;
                tracing::info!(
                    "{}: the {} host publishes; delivering its samples here",
                    self.c.spec.suffix,
                    self.other.name()
                );
            } else {
                p.close();
                tracing::info!(
                    "{}: the {} host's publisher is gone (or the link is down)",
                    self.c.spec.suffix,
                    self.other.name()
                );
            }
        }
        Ok(())
    }

    fn summary(&self) -> String {
        let p = lock(&self.ports);
        let kind = match p.kind {
            ServiceKind::Sample => "sample",
            ServiceKind::Telemetry => "telemetry",
        };
        format!(
            "{} ({kind}): {} received from the {} host and published, {} dropped (no reader or \
             its buffer full), {} malformed, {} failed",
            self.c.spec.suffix,
            p.delivered,
            self.other.name(),
            p.dropped,
            p.malformed,
            p.failed
        )
    }
}

/// What every route is made with.
struct Ctx<'a> {
    side: Side,
    instance: &'a str,
    link: &'a str,
    node: &'a Node<Ts>,
    session: &'a Session,
    lockstep: bool,
    wait_limit: Duration,
    stop: &'a Arc<AtomicBool>,
}

impl Ctx<'_> {
    /// The route for `spec`: an export on the publisher's side, an import on the other.
    fn route<T: Wire + ZeroCopySend>(&self, spec: Spec) -> Result<Box<dyn Route>, BridgeError> {
        let c = Common::new(spec, self.instance, self.link, self.side);
        Ok(if spec.from == self.side {
            Box::new(Export::<T>::new(
                c,
                self.node,
                self.session,
                self.link,
                self.side,
                self.lockstep,
            )?)
        } else {
            Box::new(Import::<T>::new(
                c,
                self.node,
                self.session,
                self.link,
                self.side,
                self.lockstep.then_some(self.wait_limit),
                Arc::clone(self.stop),
            )?)
        })
    }

    /// Every route of this side, in the order a pass serves them.
    fn routes(&self) -> Result<Vec<Box<dyn Route>>, BridgeError> {
        Ok(vec![
            self.route::<PlantState>(STATE)?,
            self.route::<ControlInput>(CONTROL)?,
            self.route::<PlantTelemetry>(PLANT_TELEMETRY)?,
            self.route::<ControllerTelemetry>(CONTROLLER_TELEMETRY)?,
            self.route::<PlantStatus>(PLANT_STATUS)?,
            self.route::<ControllerStatus>(CONTROLLER_STATUS)?,
        ])
    }
}

/// How often the bridge re-reads local presence and forwards telemetry and status.
const MAINTENANCE_NS: u64 = 2_000_000;

/// An eventfd the liveliness callback writes to wake the loop.
fn wake_fd() -> Result<Arc<OwnedFd>, BridgeError> {
    // SAFETY: eventfd(2) with valid flags; the descriptor is owned from here on.
    let fd = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
    if fd < 0 {
        return Err(BridgeError::Os {
            what: "cannot create an eventfd",
            source: std::io::Error::last_os_error(),
        });
    }
    // SAFETY: `fd` is a fresh descriptor nobody else owns.
    Ok(Arc::new(unsafe { OwnedFd::from_raw_fd(fd) }))
}

fn poke(fd: &OwnedFd) {
    let one: u64 = 1;
    // SAFETY: writes 8 bytes from a valid u64 to our own eventfd.
    unsafe { libc::write(fd.as_raw_fd(), (&one as *const u64).cast(), 8) };
}

fn clear(fd: &OwnedFd) {
    let mut value: u64 = 0;
    // SAFETY: reads 8 bytes into a valid u64 from our own non-blocking eventfd.
    unsafe { libc::read(fd.as_raw_fd(), (&mut value as *mut u64).cast(), 8) };
}

/// Counts of presence changes seen, for the summary.
static PRESENCE_CHANGES: AtomicU64 = AtomicU64::new(0);

/// Runs the bridge of `instance` on `side` until `stop` is raised.
pub fn run(
    instance: &str,
    config: &Config,
    side: Side,
    stop: Arc<AtomicBool>,
) -> Result<(), BridgeError> {
    let b = &config.bridge;
    let link = if b.link.is_empty() {
        instance.to_string()
    } else {
        b.link.clone()
    };
    let lockstep = config.run.mode == Mode::Lockstep;
    let wait_limit = Duration::from_millis(config.timing.lockstep_timeout_ms);

    let node = ports::node(&format!("bridge-{}-{instance}", side.name()))?;
    let session = zenoh::open(zenoh_config(b)?)
        .wait()
        .map_err(zenoh_error(format!(
            "cannot open the Zenoh session (bridge.mode = \"{}\", bridge.listen = {:?}, \
         bridge.connect = {:?})",
            b.mode.name(),
            b.listen,
            b.connect
        )))?;
    let mut routes = Ctx {
        side,
        instance,
        link: &link,
        node: &node,
        session: &session,
        lockstep,
        wait_limit,
        stop: &stop,
    }
    .routes()?;

    // The other host's tokens: afsmc/<link>/presence/<other side>/<service>/<port>.
    let wake = wake_fd()?;
    let remote_prefix = format!("{}/", presence_prefix(&link, side.other().name()));
    let table: Vec<(String, Arc<Remote>)> = routes
        .iter()
        .map(|r| (r.spec().suffix.to_string(), r.remote()))
        .collect();
    let (cb_wake, cb_prefix) = (Arc::clone(&wake), remote_prefix.clone());
    let presence = session
        .liveliness()
        .declare_subscriber(format!("{remote_prefix}**"))
        .history(true)
        .callback(move |sample| {
            let on = sample.kind() == SampleKind::Put;
            let key = sample.key_expr().as_str();
            let Some((service, port)) = key
                .strip_prefix(cb_prefix.as_str())
                .and_then(|rest| rest.rsplit_once('/'))
            else {
                return;
            };
            if let Some((_, remote)) = table.iter().find(|(s, _)| s == service) {
                let flag = match port {
                    "publisher" => &remote.publisher,
                    "subscriber" => &remote.subscriber,
                    "listener" => &remote.listener,
                    _ => return,
                };
                flag.store(on, Ordering::Release);
                PRESENCE_CHANGES.fetch_add(1, Ordering::Relaxed);
                poke(&cb_wake);
            }
        })
        .wait()
        .map_err(zenoh_error(format!(
            "cannot subscribe to the Zenoh tokens {remote_prefix}**"
        )))?;
    tracing::info!(
        instance,
        link,
        side = side.name(),
        mode = if lockstep { "lockstep" } else { "realtime" },
        "bridge up: listening on {:?}, connecting to {:?}",
        b.listen,
        b.connect
    );

    let mut next_maintenance = 0;
    while !stop.load(Ordering::Relaxed) {
        let now = iox::monotonic_ns();
        let maintenance = now >= next_maintenance;
        if maintenance {
            for route in routes.iter_mut() {
                if let Err(e) = route.maintain(&session) {
                    // A port that cannot be had now (a service full of dead peers' ports)
                    // may be had at the next pass: say so, and go on.
                    tracing::warn!("{}: {e}", route.spec().suffix);
                }
            }
            next_maintenance = now + MAINTENANCE_NS;
        }
        // State and control at every wake; telemetry and status at maintenance, the
        // status after the telemetry published before it.
        for route in routes.iter_mut() {
            if route.spec().event_suffix.is_some() {
                route.forward();
            }
        }
        if maintenance {
            for route in routes.iter_mut().filter(|r| r.spec().staged) {
                route.stage();
            }
            for route in routes
                .iter_mut()
                .filter(|r| r.spec().kind == ServiceKind::Telemetry)
            {
                route.forward();
            }
            for route in routes.iter_mut().filter(|r| r.spec().staged) {
                route.forward();
            }
        }

        // Every route's notifications taken in (no short cut), then poll only if none
        // was pending.
        let pending = routes.iter().fold(false, |any, r| r.pending() | any);
        if pending {
            continue;
        }
        let mut fds = [libc::pollfd {
            fd: -1,
            events: libc::POLLIN,
            revents: 0,
        }; 8];
        fds[0].fd = wake.as_raw_fd();
        let mut n = 1;
        for fd in routes.iter().filter_map(|r| r.listener_fd()) {
            if n < fds.len() {
                fds[n].fd = fd;
                n += 1;
            }
        }
        let left = next_maintenance.saturating_sub(iox::monotonic_ns());
        let ts = libc::timespec {
            tv_sec: (left / 1_000_000_000) as libc::time_t,
            tv_nsec: (left % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: `n` valid pollfds, a valid timespec, no signal mask change.
        let rc = unsafe { libc::ppoll(fds.as_mut_ptr(), n as libc::nfds_t, &ts, std::ptr::null()) };
        if rc > 0 && fds[0].revents != 0 {
            clear(&wake);
            next_maintenance = 0;
        }
    }

    tracing::info!("stopping the bridge");
    for route in &routes {
        tracing::info!("{}", route.summary());
    }
    tracing::info!(
        "{} presence changes seen from the {} host",
        PRESENCE_CHANGES.load(Ordering::Relaxed),
        side.other().name()
    );
    let _ = presence.undeclare().wait();
    routes.clear();
    let _ = session.close().wait();
    drop(node);
    Ok(())
}
