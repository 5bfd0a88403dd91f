//! The operator's commands from the command line (`afsmc set`, `get`, `params`, `stop`,
//! `estop`, `resume`) and from `afsmc watch`'s prompt: one request to the instance's
//! controller (docs/wire.md §10), its answer in words.

use std::time::Duration;

use afsmc_common::operator::{self, Command, OperatorError, OperatorRequest, Outcome, NEXT_TICK};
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
