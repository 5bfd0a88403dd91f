//! A bare Zenoh ping-pong with the loop's payload sizes, paced like the loop: the baseline
//! the bridged round trip is judged against (docs/distributed.md).
//!
//! The pong side answers from Zenoh's receive callback; the ping side sends at absolute
//! deadlines k·T, wakes on the answer in its own thread (as the plant does) and times it
//! on its own clock. Same Zenoh options as the bridge's state and control: peer mode, TCP,
//! express, real-time priority, blocking congestion control.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use afsmc_common::iox;
use afsmc_config::{BridgeConfig, ZenohMode};
use hdrhistogram::Histogram;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait as _;

use crate::link::zenoh_config;
use crate::BridgeError;

/// What a ping run measured (µs).
#[derive(Debug, Clone, PartialEq)]
pub struct PingReport {
    pub count: u64,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    /// Round trips per second over the measured window.
    pub rate_per_s: f64,
    /// Pings without an answer within a second.
    pub lost: u64,
    /// Deadlines passed over because an answer came after the next one.
    pub skipped: u64,
}

impl PingReport {
    /// One line of JSON, for scripts and the benchmark.
    pub fn json(&self) -> String {
        serde_json::json!({
            "count": self.count,
            "p50_us": self.p50_us,
            "p90_us": self.p90_us,
            "p99_us": self.p99_us,
            "p999_us": self.p999_us,
            "max_us": self.max_us,
            "rate_per_s": self.rate_per_s,
            "lost": self.lost,
            "skipped": self.skipped,
        })
        .to_string()
    }
}

fn session(endpoints: (Vec<String>, Vec<String>)) -> Result<zenoh::Session, BridgeError> {
    let config = zenoh_config(&BridgeConfig {
        start: false,
        link: String::new(),
        mode: ZenohMode::Peer,
        listen: endpoints.0,
        connect: endpoints.1,
        multicast_scouting: false,
    })?;
    zenoh::open(config).wait().map_err(|e| BridgeError::Zenoh {
        what: "cannot open the Zenoh session".into(),
        detail: e.to_string(),
    })
}

fn err(what: &str) -> impl FnOnce(zenoh::Error) -> BridgeError + '_ {
    move |e| BridgeError::Zenoh {
        what: what.into(),
        detail: e.to_string(),
    }
}

/// Answers every ping on `<key>/ping` with `pong_bytes` bytes on `<key>/pong` (the first
/// 16 bytes, seq and send time, echoed) until `stop`.
pub fn pong(
    listen: Vec<String>,
    connect: Vec<String>,
    key: &str,
    pong_bytes: usize,
    stop: &AtomicBool,
) -> Result<(), BridgeError> {
    let session = session((listen, connect))?;
    let publisher = session
        .declare_publisher(format!("{key}/pong"))
        .congestion_control(CongestionControl::Block)
        .priority(Priority::RealTime)
        .express(true)
        .wait()
        .map_err(err("cannot declare the pong publisher"))?;
    let size = pong_bytes.max(16);
    let _subscriber = session
        .declare_subscriber(format!("{key}/ping"))
        .callback(move |sample| {
            let ping = sample.payload().to_bytes();
            let mut answer = vec![0u8; size];
            let n = ping.len().min(16);
            answer[..n].copy_from_slice(&ping[..n]);
            let _ = publisher.put(answer).wait();
        })
        .wait()
        .map_err(err("cannot declare the ping subscriber"))?;
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = session.close().wait();
    Ok(())
}

/// Sends `ping_bytes`-byte pings at `rate_hz` (0: as fast as the answers come) for
/// `duration` after `warmup` round trips, and reports the round trips; with
/// `samples_out`, also writes every measured round trip (ns), one per line, there.
#[allow(clippy::too_many_arguments)]
pub fn ping(
    listen: Vec<String>,
    connect: Vec<String>,
    key: &str,
    ping_bytes: usize,
    rate_hz: f64,
    duration: Duration,
    warmup: u64,
    samples_out: Option<&std::path::Path>,
    stop: &AtomicBool,
) -> Result<PingReport, BridgeError> {
    let session = session((listen, connect))?;
    let publisher = session
        .declare_publisher(format!("{key}/ping"))
        .congestion_control(CongestionControl::Block)
        .priority(Priority::RealTime)
        .express(true)
        .wait()
        .map_err(err("cannot declare the ping publisher"))?;
    let answers = session
        .declare_subscriber(format!("{key}/pong"))
        .wait()
        .map_err(err("cannot declare the pong subscriber"))?;
    let mut payload = vec![0u8; ping_bytes.max(16)];
    let send = |seq: u64, payload: &mut Vec<u8>| -> u64 {
        let now = iox::monotonic_ns();
        payload[..8].copy_from_slice(&seq.to_ne_bytes());
        payload[8..16].copy_from_slice(&now.to_ne_bytes());
        let _ = publisher.put(payload.clone()).wait();
        now
    };
    // Wait for the pong side: ping every 10 ms until one is answered (at most 30 s).
    let mut seq = 0u64;
    let found = (0..3000).any(|_| {
        seq += 1;
        send(seq, &mut payload);
        answers
            .recv_timeout(Duration::from_millis(10))
            .ok()
            .flatten()
            .is_some()
            || stop.load(Ordering::Relaxed)
    });
    if !found {
        return Err(BridgeError::Zenoh {
            what: format!("no pong answered on {key}/pong within 30 s"),
            detail: "is `afsmc-bridge zenoh-pong` running and reachable?".into(),
        });
    }
    while answers.try_recv().ok().flatten().is_some() {}

    let period_ns = if rate_hz > 0.0 {
        (1e9 / rate_hz) as u64
    } else {
        0
    };
    let mut hist = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).map_err(|e| {
        BridgeError::Zenoh {
            what: "cannot make a histogram".into(),
            detail: e.to_string(),
        }
    })?;
    let (mut lost, mut skipped, mut k, mut done) = (0u64, 0u64, 0u64, 0u64);
    let mut samples = Vec::with_capacity(if samples_out.is_some() {
        (duration.as_secs_f64() * rate_hz.max(10_000.0)) as usize
    } else {
        0
    });
    let mut start = iox::monotonic_ns() + 2 * period_ns;
    let mut measure_from = (warmup == 0).then(iox::monotonic_ns);
    let end_ns = |from: u64| from + duration.as_nanos() as u64;
    while !stop.load(Ordering::Relaxed) {
        if period_ns > 0 {
            iox::sleep_until_ns(start + k * period_ns);
        }
        seq += 1;
        let sent = send(seq, &mut payload);
        let mut answered = None;
        while answered.is_none() {
            match answers.recv_timeout(Duration::from_secs(1)) {
                Ok(Some(sample)) => {
                    let b = sample.payload().to_bytes();
                    if b.len() >= 8 && b[..8] == seq.to_ne_bytes() {
                        answered = Some(iox::monotonic_ns());
                    }
                }
                _ => break,
            }
        }
        done += 1;
        match (answered, measure_from) {
            (Some(at), Some(_)) => {
                let _ = hist.record((at - sent).max(1));
                if samples_out.is_some() {
                    samples.push(at - sent);
                }
            }
            (None, Some(_)) => lost += 1,
            _ => {}
        }
        if done == warmup {
            measure_from = Some(iox::monotonic_ns());
            if period_ns > 0 {
                start = iox::monotonic_ns() + period_ns;
                k = 0;
                continue;
            }
        }
        if let Some(from) = measure_from {
            if iox::monotonic_ns() >= end_ns(from) {
                break;
            }
        }
        k += 1;
        if period_ns > 0 {
            // Passed over: every deadline already behind us.
            let now = iox::monotonic_ns();
            while start + k * period_ns < now {
                k += 1;
                if measure_from.is_some() {
                    skipped += 1;
                }
            }
        }
    }
    let elapsed_s = measure_from.map_or(1.0, |from| {
        (iox::monotonic_ns().saturating_sub(from)) as f64 / 1e9
    });
    let us = |q: f64| hist.value_at_quantile(q) as f64 / 1e3;
    let report = PingReport {
        count: hist.len(),
        p50_us: us(0.5),
        p90_us: us(0.9),
        p99_us: us(0.99),
        p999_us: us(0.999),
        max_us: hist.max() as f64 / 1e3,
        rate_per_s: hist.len() as f64 / elapsed_s.max(1e-9),
        lost,
        skipped,
    };
    let _ = session.close().wait();
    if let Some(path) = samples_out {
        let text: String = samples.iter().map(|ns| format!("{ns}\n")).collect();
        std::fs::write(path, text).map_err(|source| BridgeError::Os {
            what: "cannot write the round-trip samples",
            source,
        })?;
    }
    Ok(report)
}
