//! Timing statistics of a run, in HDR histograms (fixed memory however long the run):
//! tick lateness, period error, round trip, state age and compute time from the per-tick
//! telemetry, and a timer probe thread that measures the bare OS timer on the loop's CPU
//! with the loop's policy at the same time (cyclictest's method), so a slow controller can
//! be told from a slow machine.

use std::sync::atomic::{AtomicBool, Ordering};

use afsmc_common::wire::{ControllerTelemetry, PlantTelemetry};
use afsmc_common::{flags, iox};
use afsmc_config::RealtimeConfig;
use hdrhistogram::Histogram;
use serde::Serialize;

use crate::record::{Ratio, Stats, Timing};

/// Signed values are stored shifted by this (ns), so a histogram can hold them.
const SIGNED_OFFSET_NS: i64 = 10_000_000_000;
const MAX_NS: u64 = 2 * SIGNED_OFFSET_NS as u64;

/// A latency histogram in nanoseconds, 3 significant digits, 1 ns to 20 s.
#[derive(Clone, Debug)]
pub struct Hist {
    h: Histogram<u64>,
    signed: bool,
}

impl Hist {
    #[allow(clippy::expect_used)]
    pub(crate) fn new(signed: bool) -> Self {
        // Constant bounds: `new_with_bounds` fails only for low < 1 or high < 2·low.
        let h =
            Histogram::new_with_bounds(1, MAX_NS, 3).expect("constant histogram bounds are valid");
        Self { h, signed }
    }

    /// Records one value in ns (clamped into the histogram's range).
    pub fn record(&mut self, ns: i64) {
        let v = if self.signed {
            ns + SIGNED_OFFSET_NS
        } else {
            ns
        };
        let _ = self.h.record(v.clamp(1, MAX_NS as i64) as u64);
    }

    pub fn count(&self) -> u64 {
        self.h.len()
    }

    fn value(&self, raw: u64) -> f64 {
        if self.signed {
            raw as f64 - SIGNED_OFFSET_NS as f64
        } else {
            raw as f64
        }
    }

    /// The summary in units of `scale_ns` (1000 for µs); `None` when empty.
    pub fn stats(&self, scale_ns: f64) -> Option<Stats> {
        if self.h.is_empty() {
            return None;
        }
        let q = |p: f64| self.value(self.h.value_at_quantile(p)) / scale_ns;
        Some(Stats {
            count: self.h.len(),
            min: self.value(self.h.min()) / scale_ns,
            mean: (self.h.mean()
                - if self.signed {
                    SIGNED_OFFSET_NS as f64
                } else {
                    0.0
                })
                / scale_ns,
            p50: q(0.5),
            p90: q(0.9),
            p99: q(0.99),
            p999: q(0.999),
            max: self.value(self.h.max()) / scale_ns,
        })
    }

    /// How many recorded values exceed `ns`.
    pub fn count_above(&self, ns: u64) -> u64 {
        self.h
            .iter_recorded()
            .filter(|v| v.value_iterated_to() > ns)
            .map(|v| v.count_at_value())
            .sum()
    }

    /// (bucket upper edge in µs, count) for a log-scale histogram plot.
    pub fn buckets_us(&self) -> Vec<(f64, u64)> {
        self.h
            .iter_log(1000, 1.25)
            .filter(|v| v.count_since_last_iteration() > 0)
            .map(|v| {
                (
                    self.value(v.value_iterated_to()) / 1e3,
                    v.count_since_last_iteration(),
                )
            })
            .collect()
    }
}

/// The largest value per minute of the run (µs), for drift and stalls over a soak.
#[derive(Clone, Debug, Default, Serialize)]
pub struct PerMinute {
    pub max_us: Vec<f64>,
}

impl PerMinute {
    fn record(&mut self, minute: usize, us: f64) {
        if self.max_us.len() <= minute {
            self.max_us.resize(minute + 1, 0.0);
        }
        if us > self.max_us[minute] {
            self.max_us[minute] = us;
        }
    }
}

/// Everything measured about the loop, fed row by row as the launcher drains telemetry.
#[derive(Clone, Debug)]
pub struct LoopTiming {
    realtime: bool,
    period_ns: u64,
    pub lateness: Hist,
    pub period_error: Hist,
    pub round_trip: Hist,
    pub state_age: Hist,
    pub compute: Hist,
    pub lateness_per_minute: PerMinute,
    previous: Option<(u64, u64, i64)>,
    deadline_misses: u64,
    first_miss_ticks: Vec<u64>,
    worst_miss: Option<(i64, u64)>,
    overruns: u64,
    /// Every deadline miss, in order, for its attribution (at most [`MAX_MISSES`]).
    pub misses: Vec<Miss>,
    /// The last controller rows' timing, for a miss whose plant row comes after them.
    recent_controller: [ControllerSide; RECENT_CONTROLLER_ROWS],
    recent_next: usize,
    /// Misses (indices into `misses`) whose controller row has not come yet.
    awaiting_controller: Vec<usize>,
}

/// Controller rows remembered for the misses' plant rows that come after them.
const RECENT_CONTROLLER_ROWS: usize = 64;
/// Misses waiting for their controller row at most; the oldest gives up first.
const AWAITING_CONTROLLER: usize = 256;

/// The controller's side of one tick, as its telemetry row says it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ControllerSide {
    pub epoch: u64,
    pub seq: u64,
    /// State published → controller awake (ns).
    pub state_age_ns: u64,
    /// Time in the control law (ns); 0 for a rejected state.
    pub compute_ns: u64,
    /// The state was rejected: no law ran for it.
    pub rejected: bool,
}

/// One deadline miss of the loop, as the plant's telemetry row says it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Miss {
    /// The plant's epoch (as the plant numbers it) and the tick.
    pub epoch: u64,
    pub seq: u64,
    /// How late the plant woke for that tick (ns).
    pub lateness_ns: i64,
    /// The tick was skipped: its deadline passed before the plant could run it.
    pub skipped: bool,
    /// State published → control received, on the plant's clock (ns); 0 if none came
    /// before the plant moved on.
    pub round_trip_ns: u64,
    /// The controller's row of that tick, if it answered it.
    pub controller: Option<ControllerSide>,
}

impl LoopTiming {
    pub fn new(realtime: bool, period_ns: u64) -> Self {
        Self {
            realtime,
            period_ns,
            lateness: Hist::new(false),
            period_error: Hist::new(false),
            round_trip: Hist::new(false),
            state_age: Hist::new(false),
            compute: Hist::new(false),
            lateness_per_minute: PerMinute::default(),
            previous: None,
            deadline_misses: 0,
            first_miss_ticks: Vec::new(),
            worst_miss: None,
            overruns: 0,
            misses: Vec::new(),
            recent_controller: [ControllerSide {
                epoch: u64::MAX,
                seq: u64::MAX,
                state_age_ns: 0,
                compute_ns: 0,
                rejected: false,
            }; RECENT_CONTROLLER_ROWS],
            recent_next: 0,
            awaiting_controller: Vec::with_capacity(AWAITING_CONTROLLER),
        }
    }

    /// One row of plant telemetry.
    pub fn add_plant(&mut self, p: &PlantTelemetry) {
        if p.flags & flags::DEADLINE_MISS != 0 {
            self.deadline_misses += 1;
            if self.first_miss_ticks.len() < 10 {
                self.first_miss_ticks.push(p.seq);
            }
            if self.worst_miss.is_none_or(|(l, _)| p.lateness_ns > l) {
                self.worst_miss = Some((p.lateness_ns, p.seq));
            }
            if self.misses.len() < MAX_MISSES {
                let controller = self
                    .recent_controller
                    .iter()
                    .find(|c| c.epoch == p.epoch && c.seq == p.seq)
                    .copied();
                if controller.is_none() {
                    if self.awaiting_controller.len() == AWAITING_CONTROLLER {
                        self.awaiting_controller.remove(0);
                    }
                    self.awaiting_controller.push(self.misses.len());
                }
                self.misses.push(Miss {
                    epoch: p.epoch,
                    seq: p.seq,
                    lateness_ns: p.lateness_ns,
                    skipped: p.flags & flags::SKIPPED_TICK != 0,
                    round_trip_ns: p.round_trip_ns,
                    controller,
                });
            }
        }
        if p.flags & flags::SKIPPED_TICK != 0 {
            self.overruns += 1;
            return;
        }
        if p.round_trip_ns > 0 {
            self.round_trip.record(p.round_trip_ns as i64);
        }
        if self.realtime {
            self.lateness.record(p.lateness_ns);
            let minute = (p.seq.saturating_mul(self.period_ns) / 60_000_000_000) as usize;
            self.lateness_per_minute
                .record(minute, p.lateness_ns as f64 / 1e3);
            if let Some((epoch, seq, lateness)) = self.previous {
                if epoch == p.epoch && seq + 1 == p.seq {
                    // |actual period − T|: a histogram keeps 3 digits relative to the
                    // value, so a signed offset would swamp microseconds.
                    self.period_error.record((p.lateness_ns - lateness).abs());
                }
            }
        }
        self.previous = Some((p.epoch, p.seq, p.lateness_ns));
    }

    /// One row of controller telemetry.
    pub fn add_controller(&mut self, c: &ControllerTelemetry) {
        self.state_age.record(c.state_age_ns as i64);
        let rejected = c.flags & flags::REJECTED_STATE != 0;
        if !rejected {
            self.compute.record(c.compute_ns as i64);
        }
        let side = ControllerSide {
            epoch: c.epoch,
            seq: c.seq,
            state_age_ns: c.state_age_ns,
            compute_ns: if rejected { 0 } else { c.compute_ns },
            rejected,
        };
        self.recent_controller[self.recent_next] = side;
        self.recent_next = (self.recent_next + 1) % RECENT_CONTROLLER_ROWS;
        if let Some(at) = self.awaiting_controller.iter().position(|&i| {
            self.misses
                .get(i)
                .is_some_and(|m| m.epoch == c.epoch && m.seq == c.seq)
        }) {
            let i = self.awaiting_controller.remove(at);
            if let Some(m) = self.misses.get_mut(i) {
                m.controller = Some(side);
            }
        }
    }

    /// The report's `timing` block (counters the launcher owns are filled by it).
    pub fn timing(&self, probe: Option<&Hist>) -> Timing {
        let lateness = if self.realtime {
            self.lateness.stats(1e3)
        } else {
            None
        };
        let probe_stats = probe.and_then(|p| p.stats(1e3));
        let loop_over_probe = match (&lateness, &probe_stats) {
            (Some(l), Some(p)) => Some(Ratio {
                p50: l.p50 / p.p50,
                p99: l.p99 / p.p99,
                p999: l.p999 / p.p999,
            }),
            _ => None,
        };
        Timing {
            tick_lateness_us: lateness,
            period_error_us: if self.realtime {
                self.period_error.stats(1e3)
            } else {
                None
            },
            round_trip_us: self.round_trip.stats(1e3),
            state_age_us: self.state_age.stats(1e3),
            compute_ns: self.compute.stats(1.0),
            probe_lateness_us: probe_stats,
            loop_over_probe,
            deadline_misses: self.deadline_misses,
            first_miss_ticks: self.first_miss_ticks.clone(),
            worst_miss_tick: self.worst_miss.map(|(_, k)| k),
            overruns: self.overruns,
            ..Timing::default()
        }
    }
}

/// The stalls the timer probe keeps at most (each 16 bytes: 1 MB); beyond, they are counted.
pub const MAX_STALLS: usize = 65_536;

/// A probe wake-up later than this, but not beyond the stall threshold, is kept as a
/// hold-off (ns): the CPU was taken from a thread at the loop's policy for at least this
/// long, too short at the probe's own moment to make a miss the platform's, but seen
/// beside our misses (soak.md says which).
pub const HOLD_OFF_NS: u64 = 200_000;

/// The misses the loop keeps for their attribution at most (each 80 bytes: 80 MB).
pub const MAX_MISSES: usize = 1 << 20;

/// What the timer probe measured.
#[derive(Clone, Debug)]
pub struct Probe {
    pub lateness: Hist,
    pub per_minute: PerMinute,
    /// Every wake-up later than the stall threshold, as the interval the thread could not
    /// run: (its deadline, the moment it woke), CLOCK_MONOTONIC ns, in time order.
    pub stalls: Vec<(u64, u64)>,
    /// Stalls beyond [`MAX_STALLS`], not kept.
    pub stalls_not_kept: u64,
    /// Every wake-up later than [`HOLD_OFF_NS`] and not beyond the stall threshold, as
    /// `stalls` are kept (at most [`MAX_STALLS`]).
    pub hold_offs: Vec<(u64, u64)>,
    /// Hold-offs beyond [`MAX_STALLS`], not kept.
    pub hold_offs_not_kept: u64,
}

/// The timer probe: wakes at absolute deadlines k·T like the plant, on the loop's CPU and
/// with its policy and priority, and records how late each wake-up is, until `stop`. A
/// wake-up later than `stall_ns` (the control deadline) is kept as a stall, a shorter one
/// later than [`HOLD_OFF_NS`] as a hold-off.
pub fn run_probe(
    realtime: &RealtimeConfig,
    period_ns: u64,
    stall_ns: u64,
    stop: &AtomicBool,
) -> Probe {
    // Applied to this thread only (Linux scheduling and affinity are per thread).
    let _ = afsmc_common::realtime::apply(&RealtimeConfig {
        mlockall: false,
        ..realtime.clone()
    });
    let mut probe = Probe {
        lateness: Hist::new(false),
        per_minute: PerMinute::default(),
        stalls: Vec::with_capacity(MAX_STALLS),
        stalls_not_kept: 0,
        hold_offs: Vec::with_capacity(MAX_STALLS),
        hold_offs_not_kept: 0,
    };
    let start = iox::monotonic_ns() + period_ns;
    let mut k: u64 = 0;
    while !stop.load(Ordering::Relaxed) {
        let deadline = start + k * period_ns;
        iox::sleep_until_ns(deadline);
        let late = iox::monotonic_ns().saturating_sub(deadline);
        probe.lateness.record(late as i64);
        if late > stall_ns {
            if probe.stalls.len() < MAX_STALLS {
                probe.stalls.push((deadline, deadline + late));
            } else {
                probe.stalls_not_kept += 1;
            }
        } else if late > HOLD_OFF_NS {
            if probe.hold_offs.len() < MAX_STALLS {
                probe.hold_offs.push((deadline, deadline + late));
            } else {
                probe.hold_offs_not_kept += 1;
            }
        }
        probe
            .per_minute
            .record((k * period_ns / 60_000_000_000) as usize, late as f64 / 1e3);
        // Like cyclictest: after an overrun, the next deadline still on the grid.
        k += 1;
        let now = iox::monotonic_ns();
        if now > start + k * period_ns {
            k = (now - start) / period_ns + 1;
        }
    }
    probe
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_percentiles_and_exceedances() {
        let mut h = Hist::new(false);
        for v in 1..=1000 {
            h.record(v * 1000);
        }
        let s = h.stats(1e3).unwrap();
        assert_eq!(s.count, 1000);
        assert!((s.p50 - 500.0).abs() < 1.0, "{s:?}");
        assert!((s.max - 1000.0).abs() < 1.0);
        // Counted by bucket: 3 significant digits put the edge within one value.
        assert!(
            (99..=101).contains(&h.count_above(900_000)),
            "{}",
            h.count_above(900_000)
        );
    }

    /// A plant row of epoch 1, 10 µs late, with `flags` and `round_trip_ns`.
    fn plant_row(seq: u64, flags: u32, round_trip_ns: u64) -> PlantTelemetry {
        PlantTelemetry {
            epoch: 1,
            seq,
            t_s: 0.0,
            x1_rad: 0.0,
            x2_rad_s: 0.0,
            x3_m: f64::NAN,
            x4_m_s: f64::NAN,
            f: 0.0,
            g: 0.0,
            d: 0.0,
            u_applied: 0.0,
            u_received: 0.0,
            round_trip_ns,
            lateness_ns: 10_000,
            flags,
            wire_version: 1,
        }
    }

    #[test]
    fn every_tick_is_counted_once() {
        let mut t = LoopTiming::new(true, 1_000_000);
        let row = plant_row;
        t.add_plant(&row(0, 0, 20_000));
        t.add_plant(&row(1, flags::DEADLINE_MISS, 0));
        t.add_plant(&row(2, flags::DEADLINE_MISS | flags::SKIPPED_TICK, 0));
        t.add_plant(&row(3, 0, 30_000));
        let timing = t.timing(None);
        assert_eq!(timing.deadline_misses, 2);
        assert_eq!(timing.overruns, 1);
        assert_eq!(timing.first_miss_ticks, vec![1, 2]);
        assert_eq!(
            timing.round_trip_us.unwrap().count + timing.deadline_misses,
            4
        );
        assert_eq!(timing.tick_lateness_us.unwrap().count, 3);
    }

    #[test]
    fn a_miss_gets_its_controller_row_whichever_comes_first() {
        let mut t = LoopTiming::new(true, 1_000_000);
        let plant = |seq| PlantTelemetry {
            u_received: f64::NAN,
            ..plant_row(seq, flags::DEADLINE_MISS, 0)
        };
        let controller = |seq, state_age_ns| ControllerTelemetry {
            epoch: 1,
            seq,
            t_s: 0.0,
            x1_rad: 0.0,
            x2_rad_s: 0.0,
            xd_rad: 0.0,
            e_rad: 0.0,
            s: 0.0,
            u: 0.0,
            f_hat: 0.0,
            g_hat: 0.0,
            h_hat: 0.0,
            x3_m: f64::NAN,
            x4_m_s: f64::NAN,
            x3d_m: f64::NAN,
            compute_ns: 1_500,
            state_age_ns,
            flags: 0,
            wire_version: 1,
        };
        // Tick 5: the controller's row first; tick 6: the plant's first; tick 7: none.
        t.add_controller(&controller(5, 900_000));
        t.add_plant(&plant(5));
        t.add_plant(&plant(6));
        t.add_plant(&plant(7));
        t.add_controller(&controller(6, 40_000));
        let sides: Vec<_> = t
            .misses
            .iter()
            .map(|m| m.controller.map(|c| c.state_age_ns))
            .collect();
        assert_eq!(sides, vec![Some(900_000), Some(40_000), None]);
        // A row of another epoch is not that tick's.
        t.add_controller(&ControllerTelemetry {
            epoch: 2,
            ..controller(7, 1)
        });
        assert_eq!(t.misses[2].controller, None);
    }
}
