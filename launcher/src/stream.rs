//! A run written to disk as it goes: `telemetry.csv` and `recording.mcap` row by row,
//! flushed at least once a second, and `report.json` rewritten every few seconds with
//! `"complete": false` until the run's end. What the run holds in memory is bounded
//! whatever its length: the tracking metrics are accumulated as the rows come
//! ([`TrackingAccumulator`]) and the figures are drawn from [`PlotRows`], every row of
//! the first 20 s and a min/max-decimated rest.
//!
//! A write that fails (a full disk) stops the recording: each file is cut back to its
//! last whole line or chunk, so everything left on disk is valid up to where it ends,
//! and the run is told to stop ([`RunSink::failure`]).

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};

use afsmc_common::flags;
use afsmc_common::operator::OperatorEvent;
use afsmc_config::Config;

use crate::metrics::{CartAccumulator, CartMetrics, TrackingAccumulator, TrackingMetrics};
use crate::record::{Faults, OperatorLog, Report, Row, Timing, CSV_HEADER};
use crate::recording::McapStream;

/// Files are flushed at least this often.
pub const FLUSH_EVERY: Duration = Duration::from_millis(500);
/// `report.json` is rewritten at least this often while the run goes.
pub const REPORT_EVERY: Duration = Duration::from_secs(2);
/// The rows of the start drawn at full resolution (20 s at 1 kHz: every figure of a run
/// up to 20 s is drawn from every row).
pub const PLOT_FULL_ROWS: usize = 20_001;
/// The decimated rest holds at most this many buckets (each its min and max of u).
pub const PLOT_TAIL_BUCKETS: usize = 20_000;

/// Why a run's files could not be started.
#[derive(Debug, thiserror::Error)]
pub enum SinkError {
    #[error("cannot create {path}: {source}")]
    Create {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Recording(#[from] crate::recording::RecordingError),
}

/// Writes `bytes` to `path` whole or not at all: to `path.tmp`, then renamed over it. A
/// reader (or a killed writer) never sees half a file.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    let result = std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, path));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// `telemetry.csv` as it is written: whole lines only reach the file's end.
struct CsvStream {
    file: Option<std::fs::File>,
    buf: String,
    /// The file's length after the last successful write (a line boundary).
    good_len: u64,
    /// Rows in `buf`, and rows whole in the file.
    buffered_rows: u64,
    written_rows: u64,
}

impl CsvStream {
    fn create(path: &Path) -> Result<Self, SinkError> {
        let file = std::fs::File::create(path).map_err(|source| SinkError::Create {
            path: path.display().to_string(),
            source,
        })?;
        let mut stream = Self {
            file: Some(file),
            buf: String::with_capacity(1 << 16),
            good_len: 0,
            buffered_rows: 0,
            written_rows: 0,
        };
        stream.buf.push_str(CSV_HEADER);
        stream.buf.push('\n');
        Ok(stream)
    }

    fn push(&mut self, row: &Row) -> Result<(), std::io::Error> {
        if self.file.is_none() {
            return Ok(());
        }
        row.write_csv(&mut self.buf);
        self.buffered_rows += 1;
        if self.buf.len() >= 1 << 20 {
            self.flush()?;
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<(), std::io::Error> {
        let Some(file) = self.file.as_mut() else {
            return Ok(());
        };
        match file.write_all(self.buf.as_bytes()) {
            Ok(()) => {
                self.good_len += self.buf.len() as u64;
                self.written_rows += self.buffered_rows;
                self.buffered_rows = 0;
                self.buf.clear();
                Ok(())
            }
            Err(e) => {
                // Cut back to the last whole line, and write nothing more.
                let _ = file.set_len(self.good_len);
                self.file = None;
                self.buf = String::new();
                Err(e)
            }
        }
    }
}

/// The rows the figures are drawn from, in bounded memory: every row of the first
/// [`PLOT_FULL_ROWS`], then buckets of `stride` rows each kept as the rows of their least
/// and greatest applied u (so a chattering u keeps its envelope); when the buckets fill
/// [`PLOT_TAIL_BUCKETS`], neighbours merge and the stride doubles. Only the last plant
/// epoch is kept, as the figures draw.
#[derive(Debug, Default)]
pub struct PlotRows {
    epoch: Option<u64>,
    full: Vec<Row>,
    tail: Vec<(Row, Row)>,
    stride: usize,
    bucket: Option<(Row, Row, usize)>,
    last: Option<Row>,
}

fn by_u(rows: &[Row]) -> (Row, Row) {
    let mut lo = rows[0];
    let mut hi = rows[0];
    for r in &rows[1..] {
        if r.u_applied < lo.u_applied {
            lo = *r;
        }
        if r.u_applied > hi.u_applied {
            hi = *r;
        }
    }
    if lo.t <= hi.t {
        (lo, hi)
    } else {
        (hi, lo)
    }
}

impl PlotRows {
    pub fn push(&mut self, row: &Row) {
        if self.epoch != Some(row.epoch) {
            *self = PlotRows {
                epoch: Some(row.epoch),
                stride: 1,
                ..PlotRows::default()
            };
        }
        self.last = Some(*row);
        if self.full.len() < PLOT_FULL_ROWS {
            self.full.push(*row);
            return;
        }
        let (lo, hi, n) = match self.bucket.take() {
            None => (*row, *row, 1),
            Some((lo, hi, n)) => {
                let (a, b) = by_u(&[lo, hi, *row]);
                (a, b, n + 1)
            }
        };
        if n < self.stride {
            self.bucket = Some((lo, hi, n));
            return;
        }
        self.tail.push((lo, hi));
        if self.tail.len() >= PLOT_TAIL_BUCKETS {
            self.tail = self
                .tail
                .chunks(2)
                .map(|pair| {
                    let rows: Vec<Row> = pair.iter().flat_map(|(a, b)| [*a, *b]).collect();
                    by_u(&rows)
                })
                .collect();
            self.stride *= 2;
        }
    }

    /// The rows to draw, in time order.
    pub fn rows(&self) -> Vec<Row> {
        let mut out = self.full.clone();
        for (a, b) in self
            .tail
            .iter()
            .copied()
            .chain(self.bucket.map(|(a, b, _)| (a, b)))
        {
            out.push(a);
            if b.k != a.k {
                out.push(b);
            }
        }
        if let Some(last) = self.last {
            if out.last().is_none_or(|r| r.k != last.k) {
                out.push(last);
            }
        }
        out
    }

    /// Every row was kept (nothing decimated).
    pub fn is_whole(&self) -> bool {
        self.tail.is_empty() && self.bucket.is_none()
    }
}

/// What a finished [`RunSink`] hands back.
#[derive(Debug)]
pub struct SinkEnd {
    /// The tracking metrics of the run's last plant epoch.
    pub tracking: TrackingMetrics,
    /// The cart's figures of the run's last plant epoch.
    pub cart: CartMetrics,
    /// How the power share was computed ("fft" or "welch-65536").
    pub spectrum_method: &'static str,
    /// The rows the figures draw (see [`PlotRows`]).
    pub plot_rows: Vec<Row>,
    /// Every row was kept for the figures.
    pub plot_whole: bool,
    /// Rows written.
    pub rows: u64,
    /// recording.mcap is complete (its summary and footer written).
    pub recording_complete: bool,
    /// The first write that failed, in words.
    pub failure: Option<String>,
    /// What the operator changed and commanded, as it took effect.
    pub operator: OperatorLog,
    /// Rows flagged ESTOP (held in the safe state by `afsmc estop`).
    pub estop_ticks: u64,
}

/// What a run writes as it goes (see the module's documentation).
pub struct RunSink {
    out: PathBuf,
    config: Config,
    csv: CsvStream,
    mcap: Option<McapStream>,
    tracking: TrackingAccumulator,
    cart: CartAccumulator,
    epoch: Option<u64>,
    plot: PlotRows,
    rows: u64,
    last_flush: Instant,
    last_report: Instant,
    failure: Option<String>,
    failed: Arc<AtomicBool>,
    /// What the rewritten report.json says besides the rows.
    pub faults: Faults,
    pub start_unix_ns: u64,
    pub theta_resumed_from: Option<String>,
    operator: OperatorLog,
    estop_ticks: u64,
}

impl std::fmt::Debug for RunSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunSink")
            .field("out", &self.out)
            .field("rows", &self.rows)
            .field("failure", &self.failure)
            .finish_non_exhaustive()
    }
}

impl RunSink {
    /// Creates `telemetry.csv` and `recording.mcap` in `out` and writes a first
    /// `report.json` (`"complete": false`, no ticks yet).
    pub fn create(
        out: &Path,
        config: &Config,
        start_unix_ns: u64,
        theta_resumed_from: Option<String>,
    ) -> Result<Self, SinkError> {
        let csv = CsvStream::create(&out.join("telemetry.csv"))?;
        let mcap = McapStream::create(&out.join("recording.mcap"), config, start_unix_ns)?;
        let mut sink = Self {
            out: out.to_path_buf(),
            config: config.clone(),
            csv,
            mcap: Some(mcap),
            tracking: TrackingAccumulator::new(config.timing.period_ns),
            cart: CartAccumulator::new(config.timing.period_ns),
            epoch: None,
            plot: PlotRows::default(),
            rows: 0,
            last_flush: Instant::now(),
            last_report: Instant::now(),
            failure: None,
            failed: Arc::new(AtomicBool::new(false)),
            faults: Faults::default(),
            start_unix_ns,
            theta_resumed_from,
            operator: OperatorLog::default(),
            estop_ticks: 0,
        };
        sink.flush();
        sink.write_partial_report();
        Ok(sink)
    }

    /// Raised once a write has failed.
    pub fn failed_flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.failed)
    }

    /// The first write that failed, in words.
    pub fn failure(&self) -> Option<&str> {
        self.failure.as_deref()
    }

    fn fail(&mut self, what: String) {
        if self.failure.is_none() {
            tracing::error!("{what}");
            self.failure = Some(what);
        }
        self.failed.store(true, Ordering::Relaxed);
    }

    /// One row, in order.
    pub fn push(&mut self, row: &Row) {
        if self.epoch != Some(row.epoch) {
            // The metrics are those of the last plant epoch, as tracking_metrics computes.
            self.epoch = Some(row.epoch);
            self.tracking = TrackingAccumulator::new(self.config.timing.period_ns);
            self.cart = CartAccumulator::new(self.config.timing.period_ns);
        }
        self.cart.push(
            row.k,
            row.x3,
            row.x4,
            row.controller.map_or(f64::NAN, |c| c.x3d),
            row.flags,
        );
        self.tracking.push(
            row.e,
            row.u_applied,
            row.controller.map_or(f64::NAN, |c| c.u),
            row.controller.map_or(f64::NAN, |c| c.g_hat),
        );
        self.plot.push(row);
        if row.flags & flags::ESTOP != 0 {
            self.estop_ticks += 1;
        }
        if self.failure.is_some() {
            return;
        }
        self.rows += 1;
        if let Err(e) = self.csv.push(row) {
            let what = self.disk_error("telemetry.csv", &e);
            self.fail(what);
            self.stop_recording();
            return;
        }
        if let Some(mcap) = self.mcap.as_mut() {
            if let Err(e) = mcap.push(row) {
                self.mcap = None;
                self.fail(format!("{e}"));
                self.stop_csv();
            }
        }
    }

    /// One operator event (docs/wire.md §10), its `epoch` numbered as the rows': kept
    /// for the report and written to recording.mcap's `/operator/events`.
    pub fn push_operator(&mut self, event: &OperatorEvent) {
        self.operator.push(event);
        if self.failure.is_some() {
            return;
        }
        if let Some(mcap) = self.mcap.as_mut() {
            if let Err(e) = mcap.push_operator(event) {
                self.mcap = None;
                self.fail(format!("{e}"));
                self.stop_csv();
            }
        }
    }

    /// The controller was restarted: it starts again from config.toml.
    pub fn controller_restarted(&mut self) {
        self.operator.controller_restarted();
    }

    fn disk_error(&self, file: &str, e: &std::io::Error) -> String {
        format!(
            "cannot write {}: {e}; the recording stopped: telemetry.csv holds the first {} rows \
             whole, recording.mcap its whole chunks",
            self.out.join(file).display(),
            self.csv.written_rows
        )
    }

    fn stop_csv(&mut self) {
        // The CSV's whole lines stay; nothing more is written.
        let _ = self.csv.flush();
        self.csv.file = None;
    }

    fn stop_recording(&mut self) {
        if let Some(mut mcap) = self.mcap.take() {
            let _ = mcap.flush();
        }
    }

    /// Flushes both files.
    pub fn flush(&mut self) {
        self.last_flush = Instant::now();
        if self.failure.is_some() {
            return;
        }
        if let Err(e) = self.csv.flush() {
            let what = self.disk_error("telemetry.csv", &e);
            self.fail(what);
            self.stop_recording();
            return;
        }
        if let Some(mcap) = self.mcap.as_mut() {
            if let Err(e) = mcap.flush() {
                self.mcap = None;
                self.fail(format!("{e}"));
                self.stop_csv();
            }
        }
    }

    /// Flushes and rewrites report.json when their time has come; call it often.
    pub fn tick(&mut self) {
        if self.last_flush.elapsed() >= FLUSH_EVERY {
            self.flush();
        }
        if self.last_report.elapsed() >= REPORT_EVERY {
            self.write_partial_report();
        }
    }

    /// The report of the rows so far, `"complete": false`.
    pub fn partial_report(&self) -> Report {
        let mut report = Report::from_tracking(
            &self.config,
            self.tracking.metrics(false),
            Timing::default(),
            self.faults.clone(),
            false,
        );
        report.complete = false;
        report.cart = self.cart.metrics();
        report.recorded_ticks = self.rows;
        report.ticks = self.rows;
        report.start_unix_ns = self.start_unix_ns;
        report
            .theta_resumed_from
            .clone_from(&self.theta_resumed_from);
        report.recording_failure.clone_from(&self.failure);
        report.with_operator(&self.operator, self.estop_ticks, None)
    }

    fn write_partial_report(&mut self) {
        self.last_report = Instant::now();
        let report = self.partial_report();
        if let Ok(text) = serde_json::to_string_pretty(&report) {
            // A full disk here leaves the previous report.json whole.
            if let Err(e) =
                write_atomically(&self.out.join("report.json"), (text + "\n").as_bytes())
            {
                tracing::warn!("cannot rewrite report.json while the run goes: {e}");
            }
        }
    }

    /// Flushes, completes recording.mcap, and returns what the report needs.
    pub fn finish(mut self) -> SinkEnd {
        self.flush();
        let mut recording_complete = false;
        if let Some(mcap) = self.mcap.take() {
            if self.failure.is_none() {
                match mcap.finish() {
                    Ok(_) => recording_complete = true,
                    Err(e) => self.fail(format!("{e}")),
                }
            }
        }
        if self.failure.is_some() {
            let _ = self.csv.flush();
        }
        SinkEnd {
            tracking: self.tracking.metrics(true),
            cart: self.cart.metrics(),
            spectrum_method: self.tracking.spectrum_method(),
            plot_rows: self.plot.rows(),
            plot_whole: self.plot.is_whole(),
            rows: if self.failure.is_some() {
                self.csv.written_rows
            } else {
                self.rows
            },
            recording_complete,
            failure: self.failure,
            operator: self.operator,
            estop_ticks: self.estop_ticks,
        }
    }
}

/// What the launcher's drain loop sends to the writer thread.
#[derive(Debug)]
pub enum SinkMessage {
    Rows(Vec<Row>),
    /// The faults so far, for the rewritten report.json.
    Faults(Faults),
    /// Operator events as they came (their epoch numbered as the rows').
    Operator(Vec<OperatorEvent>),
    /// The controller was restarted (what the operator changed before is not in force).
    ControllerRestarted,
}

/// A [`RunSink`] on its own thread, fed by a channel of 32 batches (of at most 1024 rows): the launcher's drain loop
/// hands it batches of joined rows and never waits on the disk (unless the writer falls
/// behind by the whole channel).
pub struct SinkThread {
    tx: Option<mpsc::SyncSender<SinkMessage>>,
    handle: Option<std::thread::JoinHandle<RunSink>>,
    failed: Arc<AtomicBool>,
}

impl std::fmt::Debug for SinkThread {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SinkThread")
            .field("failed", &self.failed)
            .finish_non_exhaustive()
    }
}

impl SinkThread {
    pub fn start(sink: RunSink) -> std::io::Result<Self> {
        let failed = sink.failed_flag();
        let (tx, rx) = mpsc::sync_channel::<SinkMessage>(32);
        let handle = std::thread::Builder::new()
            .name("afsmc-writer".into())
            .spawn(move || {
                let mut sink = sink;
                loop {
                    match rx.recv_timeout(Duration::from_millis(100)) {
                        Ok(SinkMessage::Rows(rows)) => {
                            for row in &rows {
                                sink.push(row);
                            }
                        }
                        Ok(SinkMessage::Faults(f)) => sink.faults = f,
                        Ok(SinkMessage::Operator(events)) => {
                            for e in &events {
                                sink.push_operator(e);
                            }
                        }
                        Ok(SinkMessage::ControllerRestarted) => sink.controller_restarted(),
                        Err(mpsc::RecvTimeoutError::Timeout) => {}
                        Err(mpsc::RecvTimeoutError::Disconnected) => break,
                    }
                    sink.tick();
                }
                sink
            })?;
        Ok(Self {
            tx: Some(tx),
            handle: Some(handle),
            failed,
        })
    }

    pub fn send(&self, message: SinkMessage) {
        if let Some(tx) = &self.tx {
            let _ = tx.send(message);
        }
    }

    /// A write has failed: the run should stop.
    pub fn failed(&self) -> bool {
        self.failed.load(Ordering::Relaxed)
    }

    /// Waits for the writer to take every row, and returns its sink.
    pub fn join(mut self) -> Option<RunSink> {
        drop(self.tx.take());
        self.handle.take().and_then(|h| h.join().ok())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(k: u64, u: f64) -> Row {
        Row {
            epoch: 0,
            k,
            t: k as f64 * 1e-3,
            x1: 0.0,
            x2: 0.0,
            xd: 0.0,
            e: 0.0,
            controller: None,
            u_applied: u,
            f: 0.0,
            g: 0.0,
            flags: 0,
            x3: f64::NAN,
            x4: f64::NAN,
        }
    }

    #[test]
    fn a_short_run_is_drawn_from_every_row() {
        let mut plot = PlotRows::default();
        for k in 0..PLOT_FULL_ROWS as u64 {
            plot.push(&row(k, k as f64));
        }
        assert!(plot.is_whole());
        let rows = plot.rows();
        assert_eq!(rows.len(), PLOT_FULL_ROWS);
        assert!(rows.iter().enumerate().all(|(i, r)| r.k == i as u64));
    }

    #[test]
    fn a_long_run_is_bounded_and_keeps_the_envelope_and_the_end() {
        let mut plot = PlotRows::default();
        let n: u64 = 3_000_000;
        for k in 0..n {
            // A chattering u with a spike at one tick in the middle.
            let u = if k == n / 2 + 7 {
                50.0
            } else if k % 2 == 0 {
                1.0
            } else {
                -1.0
            };
            plot.push(&row(k, u));
        }
        let rows = plot.rows();
        assert!(!plot.is_whole());
        assert!(rows.len() <= PLOT_FULL_ROWS + 2 * PLOT_TAIL_BUCKETS + 3);
        assert!(rows.windows(2).all(|w| w[0].k < w[1].k), "in time order");
        assert_eq!(
            rows.last().map(|r| r.k),
            Some(n - 1),
            "the last row is kept"
        );
        assert!(
            rows.iter().any(|r| r.u_applied == 50.0),
            "the spike is kept"
        );
        let tail = &rows[PLOT_FULL_ROWS..];
        assert!(tail.iter().any(|r| r.u_applied == -1.0));
        assert!(tail.iter().any(|r| r.u_applied == 1.0));
    }

    #[test]
    fn a_new_epoch_starts_the_figures_again() {
        let mut plot = PlotRows::default();
        for k in 0..10 {
            plot.push(&row(k, 0.0));
        }
        let mut r = row(0, 0.0);
        r.epoch = 1;
        plot.push(&r);
        assert_eq!(plot.rows().len(), 1);
    }
}
