//! The operator's commands from the command line (`afsmc set`, `get`, `params`, `stop`,
//! `estop`, `resume`) and from `afsmc watch`'s prompt: one request to the instance's
//! controller (docs/wire.md §10), its answer in words.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use afsmc_common::iox;
use afsmc_common::operator::{
    self, Command, OperatorClient, OperatorError, OperatorRequest, Outcome, NEXT_TICK,
};
use afsmc_common::time::tick_time_s;

/// What a command came back with.
#[derive(Clone, Debug, PartialEq)]
pub struct Answer {
    pub outcome: Outcome,
    /// The tick it took effect at (for `get` and `params`: the last tick run).
    pub tick: u64,
    pub latency_ns: u64,
    pub text: String,
}

impl Answer {
    /// The answer as the command line prints it.
    pub fn describe(&self, command: Command, instance: &str, period_ns: Option<u64>) -> String {
        let at = |tick: u64| match period_ns {
            Some(p) => format!("tick {tick} (t = {} s)", tick_time_s(tick, p)),
            None => format!("tick {tick}"),
        };
        match (self.outcome, command) {
            (Outcome::Refused, _) => format!("refused: {}", self.text.trim_end()),
            (Outcome::Queued, _) => format!(
                "instance {instance}: {} taken, not yet in force: no tick has run since it was \
                 sent (the last was {}); it takes effect at its tick",
                command.name(),
                self.tick
            ),
            (Outcome::Done, Command::Get | Command::Params) => self.text.trim_end().to_string(),
            (Outcome::Done, _) => {
                let mut s = format!(
                    "instance {instance}: {} at {}, {:.3} ms after it was sent",
                    command.name(),
                    at(self.tick),
                    self.latency_ns as f64 / 1e6
                );
                for line in self.text.lines() {
                    s.push_str("\n  ");
                    s.push_str(line);
                }
                s
            }
        }
    }
}

/// Sends `command` with `text` to `instance`'s controller; a `set` takes effect at
/// `at_tick` (None: the next tick).
pub fn send(
    instance: &str,
    command: Command,
    text: &str,
    at_tick: Option<u64>,
    timeout: Duration,
) -> Result<Answer, OperatorError> {
    let request = OperatorRequest::new(command, text, at_tick.unwrap_or(NEXT_TICK))?;
    let response = operator::request(instance, request, timeout)?;
    Ok(Answer {
        outcome: Outcome::from_code(response.outcome).unwrap_or(Outcome::Refused),
        tick: response.tick,
        latency_ns: response.latency_ns,
        text: response.text().to_string(),
    })
}

/// An operator sending `get` requests at a fixed rate, from a thread of its own (`afsmc
/// soak --operator-gets-per-s`): what the command service costs the loop is then in the
/// soak's own loop/probe figures.
#[derive(Debug)]
pub struct GetLoad {
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<GetLoadResult>,
    rate_hz: f64,
}

/// What a [`GetLoad`] did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GetLoadResult {
    pub rate_hz: f64,
    pub answered: u64,
    pub failed: u64,
    /// Request sent → answer received (µs): p50 and max.
    pub round_trip_p50_us: f64,
    pub round_trip_max_us: f64,
    pub seconds: f64,
}

impl GetLoadResult {
    pub fn describe(&self) -> String {
        format!(
            "Operator load: `get` sent at {} per second for {:.0} s: {} answered, {} failed; \
             request → answer p50 {:.1} µs, max {:.1} µs.",
            self.rate_hz,
            self.seconds,
            self.answered,
            self.failed,
            self.round_trip_p50_us,
            self.round_trip_max_us
        )
    }
}

impl GetLoad {
    /// Starts sending once `instance`'s controller serves (it is looked for every 100 ms).
    pub fn start(instance: &str, rate_hz: f64) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let (flag, instance) = (Arc::clone(&stop), instance.to_string());
        let period = Duration::from_secs_f64(1.0 / rate_hz);
        let thread = std::thread::spawn(move || {
            let mut result = GetLoadResult {
                rate_hz,
                ..GetLoadResult::default()
            };
            let mut times = Vec::new();
            let client = loop {
                if flag.load(Ordering::Relaxed) {
                    return result;
                }
                if let Ok(c) = OperatorClient::connect(&instance) {
                    break c;
                }
                std::thread::sleep(Duration::from_millis(100));
            };
            let started = Instant::now();
            let mut next = Instant::now();
            while !flag.load(Ordering::Relaxed) {
                let sent = iox::monotonic_ns();
                let answer = OperatorRequest::new(Command::Get, "controller.k1", NEXT_TICK)
                    .map_err(OperatorError::from)
                    .and_then(|r| client.request(r, Duration::from_secs(1)));
                match answer {
                    Ok(_) => {
                        result.answered += 1;
                        times.push((iox::monotonic_ns() - sent) as f64 / 1e3);
                    }
                    // The controller has stopped serving: the run has ended (a soak's
                    // last requests met it; they were counted as failures before). The
                    // load ends with it.
                    Err(OperatorError::NoController { .. }) => break,
                    Err(_) => result.failed += 1,
                }
                next += period;
                let now = Instant::now();
                if next > now {
                    std::thread::sleep(next - now);
                } else {
                    next = now;
                }
            }
            result.seconds = started.elapsed().as_secs_f64();
            times.sort_by(f64::total_cmp);
            if let Some(max) = times.last() {
                result.round_trip_max_us = *max;
                result.round_trip_p50_us = times[times.len() / 2];
            }
            result
        });
        Self {
            stop,
            thread,
            rate_hz,
        }
    }

    /// Stops sending and says what was sent.
    pub fn finish(self) -> GetLoadResult {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.join().unwrap_or(GetLoadResult {
            rate_hz: self.rate_hz,
            ..GetLoadResult::default()
        })
    }
}
