//! The operator's commands (docs/wire.md §10), served by a thread of the controller beside
//! the loop. The thread answers requests, checks every change as the configuration file
//! is checked, and stages what the loop must do; the loop takes what is due at a tick
//! boundary, with one atomic load per tick when nothing is staged and no allocation or
//! wait ever (a `try_lock` the command thread holds for microseconds). The thread then
//! publishes the events and answers with the tick the command took effect at. The thread
//! runs at the normal policy, nice 10, on every CPU but the loop's when there is another.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use afsmc_common::iox::{self, IpcError};
use afsmc_common::operator::{
    self, Command, EventKind, OperatorEvent, OperatorRequest, OperatorResponse, Outcome, NEXT_TICK,
};
use afsmc_config::live::{self, Change, LIVE_KEYS};
use afsmc_config::Config;

use crate::law::LiveParams;

/// What the loop does at a tick boundary. Copied through a fixed-capacity stage, never
/// boxed: boxing would allocate in the operator's thread and free in the loop.
#[derive(Clone, Copy, Debug, PartialEq)]
#[allow(clippy::large_enum_variant)]
pub enum Action {
    /// New values of the live keys.
    Retune(LiveParams),
    /// The run is to end: recorded (the launcher ends it).
    Stop,
    /// The safe state from this tick on, until `Resume`.
    Estop,
    Resume,
}

#[derive(Clone, Copy, Debug)]
struct Staged {
    id: u64,
    /// Due at the first tick ≥ this.
    at_tick: u64,
    action: Action,
    sent_ns: u64,
}

/// What the loop did with a staged action.
#[derive(Clone, Copy, Debug)]
struct Done {
    id: u64,
    epoch: u64,
    tick: u64,
    t_s: f64,
    latency_ns: u64,
}

/// Staged actions and their results, at most this many of each at once.
const SLOTS: usize = 64;

#[derive(Debug, Default)]
struct Slots {
    /// In the order they fall due.
    staged: Vec<Staged>,
    done: Vec<Done>,
}

/// What the loop and the command thread share.
#[derive(Debug)]
pub struct Shared {
    pending: AtomicBool,
    slots: Mutex<Slots>,
    /// The last tick the loop took (and its epoch), for `get` and for refusing a tick
    /// already passed.
    last_tick: AtomicU64,
    ticked: AtomicBool,
}

impl Shared {
    fn new() -> Self {
        Self {
            pending: AtomicBool::new(false),
            slots: Mutex::new(Slots {
                staged: Vec::with_capacity(SLOTS),
                done: Vec::with_capacity(SLOTS),
            }),
            last_tick: AtomicU64::new(0),
            ticked: AtomicBool::new(false),
        }
    }
}

/// The loop's side.
#[derive(Clone, Debug)]
pub struct LoopSide {
    shared: Arc<Shared>,
}

impl LoopSide {
    /// At the boundary of tick `tick`: calls `act` for every staged action due (in the
    /// order staged) and returns whether any was. Allocation-free; never waits (a staged
    /// action the command thread is still writing is taken at the next tick).
    #[inline]
    pub fn at_tick(&self, epoch: u64, tick: u64, t_s: f64, mut act: impl FnMut(Action)) -> bool {
        self.shared.last_tick.store(tick, Ordering::Relaxed);
        self.shared.ticked.store(true, Ordering::Relaxed);
        if !self.shared.pending.load(Ordering::Acquire) {
            return false;
        }
        let Ok(mut slots) = self.shared.slots.try_lock() else {
            return false;
        };
        let now = iox::monotonic_ns();
        let mut any = false;
        while slots.staged.first().is_some_and(|s| s.at_tick <= tick) {
            let s = slots.staged.remove(0);
            act(s.action);
            any = true;
            if slots.done.len() < SLOTS {
                slots.done.push(Done {
                    id: s.id,
                    epoch,
                    tick,
                    t_s,
                    latency_ns: if s.sent_ns == 0 {
                        0
                    } else {
                        now.saturating_sub(s.sent_ns)
                    },
                });
            }
        }
        self.shared
            .pending
            .store(!slots.staged.is_empty(), Ordering::Release);
        any
    }
}

/// A request taken and staged, waiting for its tick.
struct InFlight {
    id: u64,
    request: Option<Active>,
    command: Command,
    by_pid: u32,
    by_uid: u32,
    /// A `set`'s pairs, and what they change and lead to on top of the changes staged
    /// for earlier ticks (recomputed whenever a change is staged before it).
    pairs: Vec<(String, String)>,
    changes: Vec<Change>,
    config_after: Option<Config>,
    taken_at: Instant,
    queued_answered: bool,
}

/// Why the command thread could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error("cannot start the thread that serves the operator's commands")]
    Thread(#[source] std::io::Error),
    /// A service of the operator could not be opened, or its one place is another
    /// process's (a squatted command server or events stream): the controller does not
    /// start, since its commands and their record would not be its own.
    #[error("the operator's commands cannot be served")]
    Services(#[source] IpcError),
}

/// Starts the command thread for `instance`; the loop gets its side. The thread ends when
/// `stop` is raised. A thread that cannot open the services (one held by another process:
/// the command server, the events' one publisher, the wake-up's one listener) returns why,
/// and the controller does not start.
pub fn start(
    instance: &str,
    config: &Config,
    stop: Arc<AtomicBool>,
) -> Result<(LoopSide, std::thread::JoinHandle<()>), StartError> {
    let shared = Arc::new(Shared::new());
    let side = LoopSide {
        shared: Arc::clone(&shared),
    };
    let (instance, config) = (instance.to_string(), config.clone());
    // The thread stages the schedule and opens its services, then says so; the loop
    // starts only then, so a thread slow to start (a loaded machine, nice 10) cannot let
    // it run past a scheduled tick, nor end before the tick's event has a publisher.
    let (staged_tx, staged_rx) = std::sync::mpsc::channel::<Result<(), IpcError>>();
    let handle = std::thread::Builder::new()
        .name("operator".into())
        .spawn(move || {
            if let Err(e) = serve(&instance, config, &shared, &stop, &staged_tx) {
                // Before staging, the caller is told (and refuses to start); after, only
                // the log can say it.
                let said = format!(
                    "the operator's commands are not served: {:#}",
                    anyhow_like(&e)
                );
                if staged_tx.send(Err(e)).is_err() {
                    tracing::error!("{said}");
                }
            }
        })
        .map_err(StartError::Thread)?;
    match staged_rx.recv() {
        Ok(Ok(())) => Ok((side, handle)),
        Ok(Err(e)) => {
            let _ = handle.join();
            Err(StartError::Services(e))
        }
        // The thread ended without a word (it panicked): no commands, said as such.
        Err(_) => Err(StartError::Thread(std::io::Error::other(
            "the operator's thread ended before it was ready",
        ))),
    }
}

fn anyhow_like(e: &IpcError) -> String {
    let mut s = e.to_string();
    let mut source = std::error::Error::source(e);
    while let Some(cause) = source {
        s.push_str(": ");
        s.push_str(&cause.to_string());
        source = cause.source();
    }
    s
}

/// Why a request whose sender is not the process it names is refused.
fn sender_mismatch(req: &OperatorRequest, found: Option<u32>) -> String {
    match found {
        Some(pid) => format!(
            "the request says it comes from pid {}, but its sender on the command \
             service is process {pid}; a command is recorded with the sender's own pid, never \
             one it declares",
            req.client_pid
        ),
        None => format!(
            "the request (saying pid {}) has no sender on the command service to \
             record it by",
            req.client_pid
        ),
    }
}

/// How long a command for the next tick may wait for it before the sender is told it is
/// queued.
const QUEUED_AFTER: Duration = Duration::from_secs(1);

fn serve(
    instance: &str,
    config: Config,
    shared: &Shared,
    stop: &AtomicBool,
    staged: &std::sync::mpsc::Sender<Result<(), IpcError>>,
) -> Result<(), IpcError> {
    // The configuration in force (every change the loop has taken, once its event is out).
    let mut in_force = config.clone();
    let period_ns = config.timing.period_ns;
    let mut next_id = 1u64;
    let mut in_flight: Vec<InFlight> = Vec::new();

    // The configuration's schedule, staged at once (checked with the file).
    for entry in &config.schedule {
        let id = next_id;
        next_id += 1;
        in_flight.push(InFlight {
            id,
            request: None,
            command: Command::Set,
            by_pid: 0,
            by_uid: 0,
            pairs: entry.pairs(),
            changes: Vec::new(),
            config_after: None,
            taken_at: Instant::now(),
            queued_answered: true,
        });
        if let Err(e) = stage_set(
            shared,
            &in_force,
            &mut in_flight,
            id,
            entry.tick(period_ns),
            0,
        ) {
            tracing::error!("[[schedule]] entry {} not staged: {e}", id);
            in_flight.pop();
        }
    }

    let node = iox::create_node(&format!("controller-operator-{instance}"))?;
    let commands = operator::open_commands(&node, instance)?;
    let events = operator::open_events(&node, instance)?;
    let server = operator::server(&commands, instance)?;
    let event_publisher = iox::publisher(&events, &operator::events_service(instance))?;
    let wake = operator::open_wake(&node, instance)?;
    let wake_listener = operator::wake_listener(&wake, instance)?;
    let events_name = operator::events_service(instance);
    // The loop may start: what is scheduled is staged and the events have their publisher.
    let _ = staged.send(Ok(()));
    // Then off the loop's CPU and below its priority: the loop is what must keep time.
    // (Not before: at nice 10 on a loaded machine, opening the services took long enough
    // to hold the loop's start back.)
    afsmc_common::realtime::apply_to_helper_thread(&config.realtime.for_controller());

    loop {
        // Once stopping, one pass more: what the loop took last is published and answered.
        let stopping = stop.load(Ordering::Relaxed);
        // New requests.
        while let Ok(Some(active)) = server.receive() {
            let req: OperatorRequest = *active.payload();
            let last_tick = shared.last_tick.load(Ordering::Relaxed);
            let answer_now = |active: &Active, outcome, text: &str| {
                respond(active, OperatorResponse::new(outcome, last_tick, 0, text));
            };
            let Some(command) = Command::from_code(req.command) else {
                answer_now(&active, Outcome::Refused, "an unknown command code");
                continue;
            };
            match command {
                Command::Get => {
                    let text = get_text(&in_force, req.text());
                    let outcome = if text.is_ok() {
                        Outcome::Done
                    } else {
                        Outcome::Refused
                    };
                    answer_now(&active, outcome, &text.unwrap_or_else(|e| e));
                }
                Command::Params => answer_now(&active, Outcome::Done, &params_text(&in_force)),
                Command::Set | Command::Stop | Command::Estop | Command::Resume => {
                    if in_flight.len() >= SLOTS {
                        answer_now(
                            &active,
                            Outcome::Refused,
                            "too many commands wait for their tick; try again",
                        );
                        continue;
                    }
                    let at_tick = if req.at_tick == NEXT_TICK {
                        0
                    } else {
                        req.at_tick
                    };
                    if req.at_tick != NEXT_TICK
                        && shared.ticked.load(Ordering::Relaxed)
                        && req.at_tick <= last_tick
                    {
                        answer_now(
                            &active,
                            Outcome::Refused,
                            &format!(
                                "tick {} has already run (the run is at tick {last_tick})",
                                req.at_tick
                            ),
                        );
                        continue;
                    }
                    // Who sent it is what the command service knows of the client's
                    // node, not what the request says: the record tells a schedule
                    // (pid 0, staged above) from a request by the channel.
                    let by_pid = match operator::sender_pid(&commands, &active) {
                        Some(pid) if pid != 0 && pid == req.client_pid => pid,
                        found => {
                            answer_now(&active, Outcome::Refused, &sender_mismatch(&req, found));
                            continue;
                        }
                    };
                    let id = next_id;
                    next_id += 1;
                    let mut flight = InFlight {
                        id,
                        request: None,
                        command,
                        by_pid,
                        by_uid: req.client_uid,
                        pairs: Vec::new(),
                        changes: Vec::new(),
                        config_after: None,
                        taken_at: Instant::now(),
                        // A change asked for a tick of its own is answered at that tick,
                        // however long the sender is willing to wait.
                        queued_answered: req.at_tick != NEXT_TICK,
                    };
                    if command == Command::Set {
                        match live::parse_pairs(req.text().lines()) {
                            Ok(p) => flight.pairs = p,
                            Err(e) => {
                                answer_now(&active, Outcome::Refused, &e.to_string());
                                continue;
                            }
                        }
                        in_flight.push(flight);
                        if let Err(e) =
                            stage_set(shared, &in_force, &mut in_flight, id, at_tick, req.sent_ns)
                        {
                            in_flight.pop();
                            answer_now(&active, Outcome::Refused, &e.to_string());
                            continue;
                        }
                    } else {
                        let action = match command {
                            Command::Stop => Action::Stop,
                            Command::Estop => Action::Estop,
                            _ => Action::Resume,
                        };
                        stage(
                            shared,
                            Staged {
                                id,
                                at_tick,
                                action,
                                sent_ns: req.sent_ns,
                            },
                        );
                        in_flight.push(flight);
                    }
                    if let Some(f) = in_flight.last_mut() {
                        f.request = Some(active);
                    }
                }
            }
        }

        // What the loop did.
        let done: Vec<Done> = match shared.slots.lock() {
            Ok(mut slots) => slots.done.drain(..).collect(),
            Err(_) => Vec::new(),
        };
        for d in done {
            let Some(i) = in_flight.iter().position(|f| f.id == d.id) else {
                continue;
            };
            let f = in_flight.remove(i);
            let event = OperatorEvent {
                epoch: d.epoch,
                tick: d.tick,
                t_s: d.t_s,
                old: f64::NAN,
                new: f64::NAN,
                latency_ns: d.latency_ns,
                kind: EventKind::Set as u32,
                by_pid: f.by_pid,
                by_uid: f.by_uid,
                key_len: 0,
                key: [0; operator::KEY_TEXT],
            };
            let mut text = String::new();
            if f.command == Command::Set {
                for c in &f.changes {
                    let e = OperatorEvent {
                        old: c.old,
                        new: c.new,
                        ..event
                    }
                    .with_key(c.key);
                    let _ = iox::send(&event_publisher, e, &events_name);
                    text.push_str(&format!("{} {} → {}\n", c.key, c.old, c.new));
                }
                if let Some(after) = f.config_after {
                    in_force = after;
                }
            } else {
                let kind = match f.command {
                    Command::Stop => EventKind::Stop,
                    Command::Estop => EventKind::Estop,
                    _ => EventKind::Resume,
                };
                let e = OperatorEvent {
                    kind: kind as u32,
                    ..event
                }
                .with_key(kind.name());
                let _ = iox::send(&event_publisher, e, &events_name);
                text.push_str(match f.command {
                    Command::Stop => "the run stops (the launcher ends it and writes the report)\n",
                    Command::Estop => "the controller holds its safe state until `afsmc resume`\n",
                    _ => "the controller steps its law again, from the kept θ\n",
                });
            }
            tracing::info!(
                tick = d.tick,
                latency_us = d.latency_ns as f64 / 1e3,
                by = event.by(),
                "{}: {}",
                f.command.name(),
                text.trim_end().replace('\n', ", ")
            );
            if let Some(active) = &f.request {
                respond(
                    active,
                    OperatorResponse::new(Outcome::Done, d.tick, d.latency_ns, &text),
                );
            }
        }

        // Staged, but no tick ran for a while: say so (once), and keep it staged.
        let last_tick = shared.last_tick.load(Ordering::Relaxed);
        for f in &mut in_flight {
            if !f.queued_answered && f.taken_at.elapsed() >= QUEUED_AFTER {
                if let Some(active) = f.request.take() {
                    f.queued_answered = true;
                    respond(
                        &active,
                        OperatorResponse::new(
                            Outcome::Queued,
                            last_tick,
                            0,
                            "taken; it takes effect at its tick (the last tick run is the one \
                             given)",
                        ),
                    );
                }
            }
        }
        if stopping {
            break;
        }
        // A sender waits for its tick: look again soon. Else sleep until a client wakes us
        // (or now and then: the stop flag, and scheduled changes' events, which may wait).
        if in_flight.iter().any(|f| f.request.is_some()) {
            let _ = iox::wait_for_event(&wake_listener, Duration::from_micros(200), || false);
        } else {
            let _ = iox::wait_for_event(&wake_listener, Duration::from_millis(100), || false);
        }
    }
    Ok(())
}

/// Stages the `set` in flight `id` for `at_tick`, then recomputes every staged `set`
/// in tick order on top of what is in force (and of what the loop has taken but this
/// thread not yet recorded): each carries the values in force at its own tick, so a
/// change staged for an earlier tick than another is not overwritten by it, nor the
/// other taken early. Refused (nothing changed) when the new change, or a later one on
/// top of it, does not pass the validation.
fn stage_set(
    shared: &Shared,
    in_force: &Config,
    in_flight: &mut [InFlight],
    id: u64,
    at_tick: u64,
    sent_ns: u64,
) -> Result<(), live::LiveError> {
    let Ok(mut slots) = shared.slots.lock() else {
        return Ok(());
    };
    let find = |id: u64| in_flight.iter().position(|f| f.id == id);
    let mut base = in_force.clone();
    for d in &slots.done {
        if let Some(after) = find(d.id).and_then(|i| in_flight[i].config_after.as_ref()) {
            base = after.clone();
        }
    }
    let insert_at = slots
        .staged
        .iter()
        .position(|s| s.at_tick > at_tick)
        .unwrap_or(slots.staged.len());
    let mut chain: Vec<u64> = slots
        .staged
        .iter()
        .filter(|s| matches!(s.action, Action::Retune(_)))
        .map(|s| s.id)
        .collect();
    let before = slots.staged[..insert_at]
        .iter()
        .filter(|s| matches!(s.action, Action::Retune(_)))
        .count();
    chain.insert(before, id);
    let mut results = Vec::with_capacity(chain.len());
    for &cid in &chain {
        let Some(i) = find(cid) else { continue };
        let (after, changes) = live::apply(&base, &in_flight[i].pairs)?;
        results.push((i, cid, LiveParams::of(&after), changes, after.clone()));
        base = after;
    }
    for (i, cid, params, changes, after) in results {
        in_flight[i].changes = changes;
        in_flight[i].config_after = Some(after);
        if let Some(s) = slots.staged.iter_mut().find(|s| s.id == cid) {
            s.action = Action::Retune(params);
        } else if cid == id {
            slots.staged.insert(
                insert_at,
                Staged {
                    id,
                    at_tick,
                    action: Action::Retune(params),
                    sent_ns,
                },
            );
        }
    }
    shared.pending.store(true, Ordering::Release);
    Ok(())
}

fn stage(shared: &Shared, staged: Staged) {
    if let Ok(mut slots) = shared.slots.lock() {
        // In the order they fall due; equal ticks in the order taken.
        let at = slots
            .staged
            .iter()
            .position(|s| s.at_tick > staged.at_tick)
            .unwrap_or(slots.staged.len());
        slots.staged.insert(at, staged);
        shared.pending.store(true, Ordering::Release);
    }
}

use afsmc_common::operator::ActiveRequest as Active;

fn respond(active: &Active, response: OperatorResponse) {
    // A sender that left is no error of ours.
    let _ = active.send_copy(response);
}

/// `key = value` lines of the keys asked (every live key when none).
fn get_text(config: &Config, asked: &str) -> Result<String, String> {
    let keys: Vec<&str> = asked
        .lines()
        .map(str::trim)
        .filter(|k| !k.is_empty())
        .collect();
    let keys: Vec<&str> = if keys.is_empty() {
        LIVE_KEYS.iter().map(|k| k.key).collect()
    } else {
        keys
    };
    let mut out = String::new();
    for key in keys {
        match live::value_of(config, key) {
            Some(v) => out.push_str(&format!("{key} = {v}\n")),
            None if live::is_live(key) => return Err(format!("`{key}` has no value")),
            None => {
                return Err(format!(
                    "`{key}` is not a key that can change live (`afsmc params` lists them)"
                ))
            }
        }
    }
    Ok(out)
}

fn params_text(config: &Config) -> String {
    let mut out = String::new();
    for k in LIVE_KEYS {
        let v = live::value_of(config, k.key).unwrap_or(f64::NAN);
        out.push_str(&format!("{} = {v}\t# {}\n", k.key, k.what));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flight(id: u64, pairs: &[(&str, &str)]) -> InFlight {
        InFlight {
            id,
            request: None,
            command: Command::Set,
            by_pid: 0,
            by_uid: 0,
            pairs: pairs
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
            changes: Vec::new(),
            config_after: None,
            taken_at: Instant::now(),
            queued_answered: true,
        }
    }

    fn staged_params(shared: &Shared) -> Vec<(u64, LiveParams)> {
        let slots = shared.slots.lock().unwrap();
        slots
            .staged
            .iter()
            .filter_map(|s| match s.action {
                Action::Retune(p) => Some((s.at_tick, p)),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn a_change_staged_before_another_is_neither_overwritten_nor_taken_early() {
        let config = Config::default();
        let shared = Shared::new();
        let mut flights = vec![flight(1, &[("controller.k1", "4")])];
        stage_set(&shared, &config, &mut flights, 1, 5000, 0).unwrap();
        flights.push(flight(2, &[("controller.afsmc.r1", "20")]));
        stage_set(&shared, &config, &mut flights, 2, 0, 0).unwrap();

        let mut at_next = config.clone();
        at_next.controller.afsmc.r1 = 20.0;
        let mut at_5000 = at_next.clone();
        at_5000.controller.k1 = 4.0;
        assert_eq!(
            staged_params(&shared),
            vec![
                (0, LiveParams::of(&at_next)),
                (5000, LiveParams::of(&at_5000))
            ]
        );
        // What each says it changes is against what is in force at its own tick.
        assert_eq!(flights[0].changes[0].old, 3.0);
        assert_eq!(flights[1].changes[0].old, 50.0);

        // The loop takes the first at tick 10 and the second at 5000, in that order.
        let side = LoopSide {
            shared: Arc::new(shared),
        };
        let mut taken = Vec::new();
        side.at_tick(1, 10, 0.01, |a| taken.push((10, a)));
        side.at_tick(1, 4999, 4.999, |a| taken.push((4999, a)));
        side.at_tick(1, 5000, 5.0, |a| taken.push((5000, a)));
        assert_eq!(
            taken,
            vec![
                (10, Action::Retune(LiveParams::of(&at_next))),
                (5000, Action::Retune(LiveParams::of(&at_5000)))
            ]
        );
    }

    #[test]
    fn a_change_that_breaks_a_later_one_is_refused_and_nothing_moves() {
        let config = Config::default();
        let shared = Shared::new();
        let mut flights = vec![flight(1, &[("controller.k1", "4")])];
        stage_set(&shared, &config, &mut flights, 1, 5000, 0).unwrap();
        flights.push(flight(2, &[("controller.k1", "-1")]));
        assert!(stage_set(&shared, &config, &mut flights, 2, 0, 0).is_err());
        let mut at_5000 = config.clone();
        at_5000.controller.k1 = 4.0;
        assert_eq!(
            staged_params(&shared),
            vec![(5000, LiveParams::of(&at_5000))]
        );
    }
}
