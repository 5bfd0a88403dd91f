//! `afsmc watch --instance NAME`: a live view of a running instance in the terminal
//! (ratatui), with the operator's changes as they happen and a prompt to make one.
//!
//! It attaches one more subscriber to the instance's two telemetry services (they allow
//! two: the launcher's and one watcher's), to its status services and to its operator
//! events, and publishes nothing on them, so the run goes on as if it were not there.
//! The telemetry buffers hold over a minute at 1 kHz; the watcher drains them a few times
//! a second. It says when the instance is not there, and when it has ended. The `s` key
//! opens a prompt whose `KEY=VALUE…` line goes to the controller as `afsmc set` would
//! send it (docs/wire.md §10).

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use afsmc_common::flags;
use afsmc_common::iox::{self, IpcError};
use afsmc_common::operator::{Command, EventKind, OperatorEvent};
use afsmc_common::services::ObserverPort;
use afsmc_common::wire::{
    ControllerStatus, ControllerTelemetry, PlantStatus, PlantTelemetry, ServiceNames,
};
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Chart, Dataset, GraphType, LegendPosition, Paragraph};
use ratatui::Frame;

use crate::record::Stats;

/// Why the watcher could not attach.
#[derive(Debug, thiserror::Error)]
pub enum WatchError {
    /// No instance of that name has services or live processes.
    #[error("no instance named {instance:?} is running{}", running_list(.running))]
    NotRunning {
        instance: String,
        running: Vec<String>,
    },
    /// The instance's services are there but none of its processes is alive.
    #[error("instance {instance:?} has ended (only resources its processes left remain)")]
    Ended { instance: String },
    /// Its telemetry already has a watcher (the services allow one).
    #[error(
        "cannot attach to instance {instance:?} (its telemetry allows one watcher besides \
         the launcher; is another `afsmc watch` attached?)"
    )]
    Busy {
        instance: String,
        #[source]
        source: IpcError,
    },
    /// Opening a service failed otherwise.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The terminal could not be set up or drawn.
    #[error("terminal: {0}")]
    Terminal(#[from] std::io::Error),
}

fn running_list(running: &[String]) -> String {
    if running.is_empty() {
        " (no afsmc instance is running)".into()
    } else {
        format!(" (running: {})", running.join(", "))
    }
}

/// The instances that have a live launcher, plant or controller.
pub fn running_instances() -> Vec<String> {
    let mut out: Vec<String> = iox::instance_resources("")
        .iter()
        .filter_map(|r| r.strip_prefix("live node "))
        .filter_map(|n| {
            ["launcher-", "plant-", "controller-"]
                .iter()
                .find_map(|p| n.strip_prefix(p))
        })
        .map(String::from)
        .collect();
    out.sort();
    out.dedup();
    out
}

/// Whether a process of `instance` is alive (its launcher, plant or controller node).
fn instance_alive(instance: &str) -> bool {
    iox::instance_resources(instance).iter().any(|r| {
        r.strip_prefix("live node ").is_some_and(|n| {
            ["launcher-", "plant-", "controller-"]
                .iter()
                .any(|p| n.strip_prefix(p) == Some(instance))
        })
    })
}

/// Checks that `instance` runs before anything is opened (opening creates a service).
pub fn check_instance(instance: &str) -> Result<(), WatchError> {
    let resources = iox::instance_resources(instance);
    let telemetry = format!("service {}", ServiceNames::new(instance).plant_telemetry);
    if instance_alive(instance) && resources.contains(&telemetry) {
        return Ok(());
    }
    if resources.is_empty() {
        Err(WatchError::NotRunning {
            instance: instance.into(),
            running: running_instances(),
        })
    } else if instance_alive(instance) {
        // Alive but its telemetry is not up yet: the launcher is starting.
        Ok(())
    } else {
        Err(WatchError::Ended {
            instance: instance.into(),
        })
    }
}

/// What the view shows, folded from the telemetry and status messages.
#[derive(Debug)]
pub struct WatchState {
    pub instance: String,
    /// Seconds of history the charts show.
    pub window_s: f64,
    epoch: Option<u64>,
    /// Plant epochs seen since attaching: more than one means the plant restarted.
    epochs_seen: u64,
    /// (t, x1, u_applied, round trip µs, lateness µs, flags) of the plant, newest last.
    plant: VecDeque<PlantPoint>,
    /// (t, xd, u, ĝ, e) of the controller, newest last.
    controller: VecDeque<ControllerPoint>,
    pub plant_rows: u64,
    pub controller_rows: u64,
    /// Deadline misses seen in the telemetry since attaching.
    pub misses_seen: u64,
    plant_status: HashMap<u32, PlantStatus>,
    controller_status: HashMap<u32, ControllerStatus>,
    latest_controller_pid: Option<u32>,
    pub min_g_hat: f64,
    /// Set when the instance is seen to have ended, with the reason.
    pub ended: Option<String>,
    last_data: Option<Instant>,
    /// The operator's changes and commands, newest last, in words.
    pub events: VecDeque<String>,
    /// The `set` prompt's line while it is open.
    pub prompt: Option<String>,
    /// What the last command from the prompt came back with.
    pub answer: Option<String>,
}

/// Events the view keeps.
const EVENTS_SHOWN: usize = 4;

#[derive(Clone, Copy, Debug)]
struct PlantPoint {
    t: f64,
    x1: f64,
    round_trip_us: f64,
    lateness_us: f64,
    seq: u64,
}

#[derive(Clone, Copy, Debug)]
struct ControllerPoint {
    t: f64,
    xd: f64,
    u: f64,
    g_hat: f64,
    e: f64,
}

impl WatchState {
    pub fn new(instance: &str, window_s: f64) -> Self {
        Self {
            instance: instance.into(),
            window_s,
            epoch: None,
            epochs_seen: 0,
            plant: VecDeque::new(),
            controller: VecDeque::new(),
            plant_rows: 0,
            controller_rows: 0,
            misses_seen: 0,
            plant_status: HashMap::new(),
            controller_status: HashMap::new(),
            latest_controller_pid: None,
            min_g_hat: f64::INFINITY,
            ended: None,
            last_data: None,
            events: VecDeque::new(),
            prompt: None,
            answer: None,
        }
    }

    /// An operator's change or command, as it happened.
    pub fn operator_event(&mut self, e: &OperatorEvent) {
        let what = match EventKind::from_code(e.kind) {
            Some(EventKind::Set) => format!("{} {} → {}", e.key(), e.old, e.new),
            Some(kind) => kind.name().to_string(),
            None => format!("event {}", e.kind),
        };
        let latency = if e.by_pid == 0 {
            String::new()
        } else {
            format!(", {:.1} ms after it was sent", e.latency_ns as f64 / 1e6)
        };
        self.events.push_back(format!(
            "tick {} (t = {:.3} s): {what}, by {}{latency}",
            e.tick,
            e.t_s,
            e.by()
        ));
        while self.events.len() > EVENTS_SHOWN {
            self.events.pop_front();
        }
    }

    /// A plant restart starts a new time axis: the charts start over.
    fn epoch_seen(&mut self, epoch: u64) {
        if self.epoch != Some(epoch) {
            self.epoch = Some(epoch);
            self.epochs_seen += 1;
            self.plant.clear();
            self.controller.clear();
        }
    }

    pub fn plant_row(&mut self, p: &PlantTelemetry) {
        self.epoch_seen(p.epoch);
        self.plant_rows += 1;
        if p.flags & flags::DEADLINE_MISS != 0 {
            self.misses_seen += 1;
        }
        self.plant.push_back(PlantPoint {
            t: p.t_s,
            x1: p.x1_rad,
            round_trip_us: if p.round_trip_ns > 0 {
                p.round_trip_ns as f64 / 1e3
            } else {
                f64::NAN
            },
            lateness_us: p.lateness_ns as f64 / 1e3,
            seq: p.seq,
        });
        self.last_data = Some(Instant::now());
        let keep_from = p.t_s - self.window_s;
        while self.plant.front().is_some_and(|q| q.t < keep_from) {
            self.plant.pop_front();
        }
    }

    pub fn controller_row(&mut self, c: &ControllerTelemetry) {
        if self.epoch.is_some_and(|e| e != c.epoch) {
            // A row of an epoch the plant has left (or not yet reached): nothing to align.
            return;
        }
        self.controller_rows += 1;
        if c.flags & flags::REJECTED_STATE != 0 {
            return;
        }
        if c.g_hat.is_finite() {
            self.min_g_hat = self.min_g_hat.min(c.g_hat);
        }
        self.controller.push_back(ControllerPoint {
            t: c.t_s,
            xd: c.xd_rad,
            u: c.u,
            g_hat: c.g_hat,
            e: c.e_rad,
        });
        let keep_from = c.t_s - self.window_s;
        while self.controller.front().is_some_and(|q| q.t < keep_from) {
            self.controller.pop_front();
        }
    }

    pub fn plant_status(&mut self, s: &PlantStatus) {
        self.plant_status.insert(s.pid, *s);
        if s.final_status == 1 && self.ended.is_none() {
            self.ended = Some(format!(
                "the plant finished its run ({} ticks, k = 0..{})",
                s.ticks,
                s.ticks.saturating_sub(1)
            ));
        }
    }

    pub fn controller_status(&mut self, s: &ControllerStatus) {
        self.controller_status.insert(s.pid, *s);
        self.latest_controller_pid = Some(s.pid);
    }

    /// Deadline misses: the plant's own count where its status came, else what was seen.
    pub fn deadline_misses(&self) -> u64 {
        if self.plant_status.is_empty() {
            self.misses_seen
        } else {
            self.plant_status.values().map(|s| s.deadline_misses).sum()
        }
    }

    pub fn safe_state_entries(&self) -> u64 {
        self.controller_status
            .values()
            .map(|s| s.safe_state_entries)
            .sum()
    }

    pub fn in_safe_state(&self) -> bool {
        self.latest_controller_pid
            .and_then(|p| self.controller_status.get(&p))
            .is_some_and(|s| s.in_safe_state == 1)
    }

    /// The time span the charts show: the window ending at the newest row.
    fn span(&self) -> (f64, f64) {
        let t1 = self.plant.back().map_or(self.window_s, |p| p.t);
        let t0 = (t1 - self.window_s).max(0.0);
        (t0, t1.max(t0 + 1e-3))
    }

    /// Seconds since the last telemetry row, if any came.
    pub fn silent_for(&self) -> Option<Duration> {
        self.last_data.map(|t| t.elapsed())
    }
}

/// Nearest-rank percentiles of the window (a few thousand values, a few times a second).
fn stats(mut values: Vec<f64>) -> Option<Stats> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    let n = values.len();
    let rank = |q: f64| values[(((q * n as f64).ceil() as usize).max(1) - 1).min(n - 1)];
    Some(Stats {
        count: n as u64,
        min: values[0],
        mean: values.iter().sum::<f64>() / n as f64,
        p50: rank(0.5),
        p90: rank(0.9),
        p99: rank(0.99),
        p999: rank(0.999),
        max: values[n - 1],
    })
}

/// At most `buckets` (min, max) pairs over [t0, t1]: chattering stays visible as a band.
fn envelope(
    points: impl Iterator<Item = (f64, f64)>,
    t0: f64,
    t1: f64,
    buckets: usize,
) -> Vec<(f64, f64)> {
    let buckets = buckets.max(1);
    let width = (t1 - t0) / buckets as f64;
    let mut lo = vec![f64::INFINITY; buckets];
    let mut hi = vec![f64::NEG_INFINITY; buckets];
    for (t, y) in points {
        if !y.is_finite() || t < t0 || t > t1 {
            continue;
        }
        let i = (((t - t0) / width) as usize).min(buckets - 1);
        lo[i] = lo[i].min(y);
        hi[i] = hi[i].max(y);
    }
    let mut out = Vec::with_capacity(2 * buckets);
    for i in 0..buckets {
        if lo[i].is_finite() {
            let t = t0 + (i as f64 + 0.5) * width;
            out.push((t, lo[i]));
            if hi[i] > lo[i] {
                out.push((t, hi[i]));
            }
        }
    }
    out
}

fn bounds(series: &[&[(f64, f64)]]) -> [f64; 2] {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for s in series {
        for (_, y) in s.iter() {
            lo = lo.min(*y);
            hi = hi.max(*y);
        }
    }
    if !lo.is_finite() {
        return [-1.0, 1.0];
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    [lo - pad, hi + pad]
}

fn fmt(v: f64) -> String {
    if !v.is_finite() {
        "—".into()
    } else if v != 0.0 && (v.abs() < 1e-2 || v.abs() >= 1e4) {
        format!("{v:.3e}")
    } else {
        format!("{v:.3}")
    }
}

/// An axis label with as many digits as the axis' span needs: "0.11", "0", "-1.26".
fn axis_label(v: f64, span: f64) -> String {
    if !v.is_finite() {
        return "—".into();
    }
    if v.abs() < span * 5e-3 {
        return "0".into();
    }
    if span < 1e-3 || v.abs() >= 1e5 {
        return format!("{v:.2e}");
    }
    let decimals = (2.0 - span.log10().floor()).clamp(0.0, 7.0) as usize;
    format!("{v:.decimals$}")
}

fn axis_labels(b: [f64; 2]) -> Vec<Span<'static>> {
    let span = b[1] - b[0];
    vec![
        Span::raw(axis_label(b[0], span)),
        Span::raw(axis_label(0.5 * (b[0] + b[1]), span)),
        Span::raw(axis_label(b[1], span)),
    ]
}

/// Draws the whole view.
pub fn render(frame: &mut Frame, state: &WatchState) {
    let [header, top, middle, bottom, operator_area, footer] = Layout::vertical([
        Constraint::Length(2),
        Constraint::Min(8),
        Constraint::Min(8),
        Constraint::Length(7),
        Constraint::Length(EVENTS_SHOWN as u16 + 3),
        Constraint::Length(1),
    ])
    .areas(frame.area());

    let (t0, t1) = state.span();
    let tick = state.plant.back().map(|p| p.seq);
    let (status, color) = match (&state.ended, state.silent_for()) {
        (Some(why), _) => (format!("ENDED: {why}"), Color::Red),
        (None, None) => (
            "WAITING for the first telemetry row".to_string(),
            Color::Yellow,
        ),
        (None, Some(d)) if d > Duration::from_secs(2) => (
            format!("NO DATA for {:.0} s", d.as_secs_f64()),
            Color::Yellow,
        ),
        (None, Some(_)) => ("LIVE".to_string(), Color::Green),
    };
    let head = vec![
        Line::from(vec![
            Span::styled(
                format!("afsmc watch — instance {} ", state.instance),
                Style::default().add_modifier(Modifier::BOLD),
            ),
            Span::styled(
                format!(" {status} "),
                Style::default().fg(Color::Black).bg(color),
            ),
        ]),
        Line::from(format!(
            "tick {} · t = {:.3} s · {} plant rows, {} controller rows since attaching{}",
            tick.map_or_else(|| "—".into(), |k| k.to_string()),
            t1,
            state.plant_rows,
            state.controller_rows,
            match state.epochs_seen {
                0 | 1 => String::new(),
                n => format!(" · the plant restarted {}× (charts start over)", n - 1),
            }
        )),
    ];
    frame.render_widget(Paragraph::new(head), header);

    let buckets = (top.width as usize).saturating_sub(12).max(10);
    let x1 = envelope(state.plant.iter().map(|p| (p.t, p.x1)), t0, t1, buckets);
    let xd = envelope(
        state.controller.iter().map(|c| (c.t, c.xd)),
        t0,
        t1,
        buckets,
    );
    let u = envelope(state.controller.iter().map(|c| (c.t, c.u)), t0, t1, buckets);
    let x_axis = |title: &'static str| {
        Axis::default()
            .title(title)
            .bounds([t0, t1])
            .labels(axis_labels([t0, t1]))
            .style(Style::default().fg(Color::Gray))
    };
    let angle_bounds = bounds(&[&x1, &xd]);
    let tracking = Chart::new(vec![
        Dataset::default()
            .name("x1 (rad)")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Cyan))
            .data(&x1),
        Dataset::default()
            .name("xd (rad)")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Yellow))
            .data(&xd),
    ])
    .block(Block::bordered().title(format!(
        " tracking: x1 against xd, last {:.0} s ",
        state.window_s
    )))
    .legend_position(Some(LegendPosition::TopRight))
    .hidden_legend_constraints((Constraint::Ratio(1, 1), Constraint::Ratio(1, 1)))
    .x_axis(x_axis("t (s)"))
    .y_axis(
        Axis::default()
            .title("rad")
            .bounds(angle_bounds)
            .labels(axis_labels(angle_bounds)),
    );
    frame.render_widget(tracking, top);

    let u_bounds = bounds(&[&u]);
    let control = Chart::new(vec![Dataset::default()
        .name("u (N)")
        .marker(Marker::Braille)
        .graph_type(GraphType::Line)
        .style(Style::default().fg(Color::Magenta))
        .data(&u)])
    .block(Block::bordered().title(" control input u (min/max per column) "))
    .legend_position(Some(LegendPosition::TopRight))
    .hidden_legend_constraints((Constraint::Ratio(1, 1), Constraint::Ratio(1, 1)))
    .x_axis(x_axis("t (s)"))
    .y_axis(
        Axis::default()
            .title("N")
            .bounds(u_bounds)
            .labels(axis_labels(u_bounds)),
    );
    frame.render_widget(control, middle);

    render_numbers(frame, bottom, state);
    let mut lines: Vec<Line> = if state.events.is_empty() {
        vec![Line::from("no change since attaching")]
    } else {
        state
            .events
            .iter()
            .map(|e| Line::from(e.as_str()))
            .collect()
    };
    if let Some(answer) = &state.answer {
        lines.push(Line::styled(
            answer.as_str(),
            Style::default().fg(Color::Yellow),
        ));
    }
    frame.render_widget(
        Paragraph::new(lines).block(Block::bordered().title(
            " operator: changes and commands as they take effect (afsmc set, stop, estop, resume) ",
        )),
        operator_area,
    );
    match &state.prompt {
        Some(line) => frame.render_widget(
            Paragraph::new(format!("set> {line}█   (Enter: send · Esc: cancel)")).style(
                Style::default()
                    .fg(Color::White)
                    .add_modifier(Modifier::BOLD),
            ),
            footer,
        ),
        None => frame.render_widget(
            Paragraph::new(
                "s: set a key (e.g. controller.k1=4) · q or Esc: quit · telemetry is only read",
            )
            .style(Style::default().fg(Color::DarkGray)),
            footer,
        ),
    }
}

/// What a key does in the view.
#[derive(Clone, Debug, PartialEq)]
enum KeyAction {
    None,
    Quit,
    /// The prompt's line, to send as `afsmc set`.
    Send(String),
}

/// A key press: the prompt takes every key while it is open.
fn on_key(state: &mut WatchState, code: KeyCode, modifiers: KeyModifiers) -> KeyAction {
    let ctrl_c = code == KeyCode::Char('c') && modifiers.contains(KeyModifiers::CONTROL);
    if ctrl_c {
        return KeyAction::Quit;
    }
    if let Some(line) = &mut state.prompt {
        match code {
            KeyCode::Esc => state.prompt = None,
            KeyCode::Enter => {
                let line = line.trim().to_string();
                state.prompt = None;
                if !line.is_empty() {
                    return KeyAction::Send(line);
                }
            }
            KeyCode::Backspace => {
                line.pop();
            }
            KeyCode::Char(c) if line.len() < 512 => line.push(c),
            _ => {}
        }
        return KeyAction::None;
    }
    match code {
        KeyCode::Char('q') | KeyCode::Esc => KeyAction::Quit,
        KeyCode::Char('s') => {
            state.prompt = Some(String::new());
            state.answer = None;
            KeyAction::None
        }
        _ => KeyAction::None,
    }
}

/// Sends the prompt's `KEY=VALUE…` line as `afsmc set` does; the answer in one line.
fn send_set(instance: &str, line: &str) -> String {
    let pairs: Vec<&str> = line.split_whitespace().collect();
    if let Err(e) = afsmc_config::live::parse_pairs(pairs.iter().copied()) {
        return format!("set {line}: {e}");
    }
    match crate::operate::send(
        instance,
        Command::Set,
        &pairs.join("\n"),
        None,
        Duration::from_secs(5),
    ) {
        Ok(answer) => format!(
            "set {line}: {}",
            answer
                .describe(Command::Set, instance, None)
                .replace('\n', ";")
        ),
        Err(e) => format!("set {line}: {e}"),
    }
}

fn render_numbers(frame: &mut Frame, area: Rect, state: &WatchState) {
    let last = state.controller.back();
    let max_e = state
        .controller
        .iter()
        .map(|c| c.e.abs())
        .fold(f64::NAN, f64::max);
    let rt = stats(
        state
            .plant
            .iter()
            .map(|p| p.round_trip_us)
            .filter(|v| v.is_finite())
            .collect(),
    );
    let late = stats(state.plant.iter().map(|p| p.lateness_us).collect());
    let pct = |s: &Option<Stats>| {
        s.as_ref().map_or_else(
            || "—".to_string(),
            |s| {
                format!(
                    "p50 {:>8.1}  p99 {:>8.1}  p99.9 {:>8.1}  max {:>8.1}",
                    s.p50, s.p99, s.p999, s.max
                )
            },
        )
    };
    // Once the run has ended the controller's watchdog puts it in the safe state, as it
    // should: no alarm then.
    let safe = if state.in_safe_state() && state.ended.is_none() {
        Span::styled(
            " IN SAFE STATE ",
            Style::default().fg(Color::Black).bg(Color::Red),
        )
    } else {
        Span::raw("")
    };
    let lines = vec![
        Line::from(format!(
            "ĝ {:<12} min ĝ {:<12} e = xd − x1 {:<12} max |e| {:<12} u {}",
            last.map_or_else(|| "—".into(), |c| fmt(c.g_hat)),
            fmt(state.min_g_hat),
            last.map_or_else(|| "—".into(), |c| fmt(c.e)),
            fmt(max_e),
            last.map_or_else(|| "—".into(), |c| fmt(c.u)),
        )),
        Line::from(format!("round trip (µs)     {}", pct(&rt))),
        Line::from(format!(
            "tick lateness (µs)  {}   (0 in lockstep)",
            pct(&late)
        )),
        Line::from(vec![
            Span::raw(format!(
                "deadline misses {} · safe-state entries {} ",
                state.deadline_misses(),
                state.safe_state_entries()
            )),
            safe,
        ]),
    ];
    frame.render_widget(
        Paragraph::new(lines).block(Block::bordered().title(format!(
            " numbers over the last {:.0} s (e and ĝ as the controller saw them) ",
            state.window_s
        ))),
        area,
    );
}

/// How `afsmc watch` runs.
#[derive(Clone, Debug)]
pub struct WatchOptions {
    pub instance: String,
    /// Seconds of history in the charts.
    pub window_s: f64,
    /// Redraws per second.
    pub refresh_hz: f64,
    /// Leave as soon as the instance has ended (else wait for q).
    pub exit_when_ended: bool,
}

/// Attaches to the instance and shows it until the user quits (or it ends, with
/// `exit_when_ended`). Returns the last state, for a summary line.
pub fn watch(options: &WatchOptions, stop: &Arc<AtomicBool>) -> Result<WatchState, WatchError> {
    let instance = options.instance.as_str();
    check_instance(instance)?;
    // The node is named after the instance, so what a watcher leaves is found with it.
    // A telemetry subscriber the instance refuses (another watcher attached) is `Busy`.
    let observer = ObserverPort::open(
        &format!("watch-{instance}-{}", std::process::id()),
        instance,
    )
    .map_err(|e| match e {
        e @ IpcError::Port { .. } => WatchError::Busy {
            instance: instance.into(),
            source: e,
        },
        other => WatchError::Ipc(other),
    })?;
    let plant_rx = &observer.plant_telemetry;
    let controller_rx = &observer.controller_telemetry;
    let plant_status_rx = &observer.plant_status;
    let controller_status_rx = &observer.controller_status;
    // The operator's events (a late watcher is given the recent ones).
    let events_rx = &observer.operator_events;

    let mut state = WatchState::new(instance, options.window_s);
    let frame_time = Duration::from_secs_f64(1.0 / options.refresh_hz.clamp(0.5, 30.0));
    let mut terminal = ratatui::try_init()?;
    let mut last_alive_check = Instant::now();
    let result = (|| -> Result<(), WatchError> {
        loop {
            while let Ok(Some(s)) = plant_rx.receive() {
                state.plant_row(&s);
            }
            while let Ok(Some(s)) = controller_rx.receive() {
                state.controller_row(&s);
            }
            while let Ok(Some(s)) = plant_status_rx.receive() {
                state.plant_status(&s);
            }
            while let Ok(Some(s)) = controller_status_rx.receive() {
                state.controller_status(&s);
            }
            while let Ok(Some(e)) = events_rx.receive() {
                state.operator_event(&e);
            }
            // Listing nodes costs milliseconds: once a second is enough.
            if state.ended.is_none() && last_alive_check.elapsed() >= Duration::from_secs(1) {
                last_alive_check = Instant::now();
                if !instance_alive(instance) {
                    state.ended = Some("its processes are gone".into());
                }
            }
            terminal.draw(|f| render(f, &state))?;
            if stop.load(Ordering::Relaxed) || (options.exit_when_ended && state.ended.is_some()) {
                return Ok(());
            }
            if event::poll(frame_time)? {
                if let Event::Key(key) = event::read()? {
                    if key.kind != KeyEventKind::Press {
                        continue;
                    }
                    match on_key(&mut state, key.code, key.modifiers) {
                        KeyAction::Quit => return Ok(()),
                        KeyAction::Send(line) => {
                            state.answer = Some(format!("set {line}: sent, waiting for its tick…"));
                            terminal.draw(|f| render(f, &state))?;
                            state.answer = Some(send_set(instance, &line));
                        }
                        KeyAction::None => {}
                    }
                }
            }
        }
    })();
    ratatui::restore();
    result.map(|()| state)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;

    fn plant(seq: u64, x1: f64, flags: u32) -> PlantTelemetry {
        PlantTelemetry {
            epoch: 7,
            seq,
            t_s: seq as f64 * 1e-3,
            x1_rad: x1,
            x2_rad_s: 0.0,
            x3_m: f64::NAN,
            x4_m_s: f64::NAN,
            f: 0.0,
            g: 0.0,
            d: 0.0,
            u_applied: 0.0,
            u_received: 0.0,
            round_trip_ns: 20_000 + seq,
            lateness_ns: 3_000,
            flags,
            wire_version: 1,
        }
    }

    fn controller(seq: u64, u: f64, g_hat: f64) -> ControllerTelemetry {
        ControllerTelemetry {
            epoch: 7,
            seq,
            t_s: seq as f64 * 1e-3,
            x1_rad: 0.0,
            x2_rad_s: 0.0,
            xd_rad: 0.1,
            e_rad: 0.1,
            s: 0.0,
            u,
            f_hat: 0.0,
            g_hat,
            h_hat: 0.0,
            x3_m: f64::NAN,
            x4_m_s: f64::NAN,
            x3d_m: f64::NAN,
            compute_ns: 0,
            state_age_ns: 0,
            flags: 0,
            wire_version: 1,
        }
    }

    #[test]
    fn the_window_keeps_only_the_last_seconds_and_a_restart_clears_it() {
        let mut s = WatchState::new("x", 1.0);
        for k in 0..3000 {
            s.plant_row(&plant(k, 0.0, 0));
        }
        assert!(s.plant.len() <= 1001);
        assert_eq!(s.plant_rows, 3000);
        let mut restarted = plant(0, 0.0, 0);
        restarted.epoch = 8;
        s.plant_row(&restarted);
        assert_eq!(s.plant.len(), 1);
        // A late row of the old epoch is not drawn on the new time axis.
        s.controller_row(&controller(2999, 1.0, 0.5));
        assert!(s.controller.is_empty());
    }

    #[test]
    fn misses_and_safe_state_entries_come_from_status_where_there_is_one() {
        let mut s = WatchState::new("x", 5.0);
        s.plant_row(&plant(0, 0.0, flags::DEADLINE_MISS));
        assert_eq!(s.deadline_misses(), 1);
        s.plant_status(&PlantStatus {
            pid: 1,
            deadline_misses: 4,
            ..PlantStatus::default()
        });
        assert_eq!(s.deadline_misses(), 4);
        s.controller_status(&ControllerStatus {
            pid: 2,
            safe_state_entries: 2,
            in_safe_state: 1,
            ..ControllerStatus::default()
        });
        assert_eq!(s.safe_state_entries(), 2);
        assert!(s.in_safe_state());
        s.plant_status(&PlantStatus {
            pid: 1,
            final_status: 1,
            ticks: 20001,
            ..PlantStatus::default()
        });
        assert!(s.ended.as_deref().is_some_and(|w| w.contains("20001")));
    }

    #[test]
    fn axis_labels_round_to_the_span() {
        assert_eq!(axis_label(-1.195e-4, 0.22), "0");
        assert_eq!(axis_label(0.110, 0.22), "0.110");
        assert_eq!(axis_label(-1.264, 2.5), "-1.26");
        assert_eq!(axis_label(14.403, 10.0), "14.4");
    }

    #[test]
    fn the_envelope_keeps_the_extremes_of_each_column() {
        let points = (0..1000).map(|k| (k as f64 * 1e-3, if k % 2 == 0 { 50.0 } else { -50.0 }));
        let e = envelope(points, 0.0, 1.0, 10);
        assert_eq!(e.len(), 20);
        assert!(e.iter().any(|p| p.1 == 50.0) && e.iter().any(|p| p.1 == -50.0));
    }

    #[test]
    fn the_view_shows_the_figures_of_the_instance() {
        let mut s = WatchState::new("demo-1", 10.0);
        for k in 0..2000 {
            s.plant_row(&plant(k, 0.1 * (k as f64 * 1e-3).sin(), 0));
            s.controller_row(&controller(k, 3.0, 0.25));
        }
        let mut terminal = Terminal::new(TestBackend::new(120, 40)).unwrap();
        terminal.draw(|f| render(f, &s)).unwrap();
        let text: String = terminal
            .backend()
            .buffer()
            .content()
            .iter()
            .map(|c| c.symbol())
            .collect();
        for needle in [
            "instance demo-1",
            "LIVE",
            "x1 (rad)",
            "xd (rad)",
            "u (N)",
            "ĝ 0.250",
            "round trip (µs)",
            "deadline misses 0",
            "safe-state entries 0",
        ] {
            assert!(text.contains(needle), "{needle:?} not on screen");
        }
        s.ended = Some("the plant finished at tick 2000".into());
        terminal.draw(|f| render(f, &s)).unwrap();
        let text: String = terminal
            .backend()
            .buffer()
            .content()
            .iter()
            .map(|c| c.symbol())
            .collect();
        assert!(text.contains("ENDED: the plant finished"));
    }

    #[test]
    fn the_prompt_takes_every_key_until_enter_or_esc() {
        let mut state = WatchState::new("demo", 10.0);
        let none = KeyModifiers::NONE;
        assert_eq!(
            on_key(&mut state, KeyCode::Char('s'), none),
            KeyAction::None
        );
        for c in "controller.k1=4q".chars() {
            // 'q' is text inside the prompt, not quit.
            assert_eq!(on_key(&mut state, KeyCode::Char(c), none), KeyAction::None);
        }
        assert_eq!(
            on_key(&mut state, KeyCode::Backspace, none),
            KeyAction::None
        );
        assert_eq!(
            on_key(&mut state, KeyCode::Enter, none),
            KeyAction::Send("controller.k1=4".into())
        );
        assert_eq!(state.prompt, None);
        on_key(&mut state, KeyCode::Char('s'), none);
        on_key(&mut state, KeyCode::Char('x'), none);
        assert_eq!(on_key(&mut state, KeyCode::Esc, none), KeyAction::None);
        assert_eq!(state.prompt, None);
        assert_eq!(
            on_key(&mut state, KeyCode::Char('q'), none),
            KeyAction::Quit
        );
    }

    #[test]
    fn operator_events_are_shown_newest_last() {
        let mut state = WatchState::new("demo", 10.0);
        for tick in 0..6u64 {
            let e = OperatorEvent {
                epoch: 1,
                tick,
                t_s: tick as f64 / 1000.0,
                old: 3.0,
                new: 4.0,
                latency_ns: 250_000,
                kind: EventKind::Set as u32,
                by_pid: 42,
                by_uid: 0,
                key_len: 0,
                key: [0; afsmc_common::operator::KEY_TEXT],
            }
            .with_key("controller.k1");
            state.operator_event(&e);
        }
        assert_eq!(state.events.len(), EVENTS_SHOWN);
        let last = state.events.back().unwrap();
        assert!(last.starts_with("tick 5 "), "{last}");
        assert!(last.contains("controller.k1 3 → 4"), "{last}");
        assert!(last.contains("by pid 42"), "{last}");
    }

    #[test]
    fn a_missing_instance_is_said_clearly() {
        let e = check_instance("no-such-instance-for-watch-test").unwrap_err();
        assert!(
            e.to_string()
                .starts_with("no instance named \"no-such-instance-for-watch-test\" is running"),
            "{e}"
        );
    }
}
