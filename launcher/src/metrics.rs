//! The tracking and chattering metrics of docs/control-problem.md, computed from the per-tick samples of a run.

use std::sync::{Arc, Mutex, PoisonError};

use rustfft::{num_complex::Complex, Fft, FftPlanner};
use serde::Serialize;

use afsmc_common::time::tick_time_s;

/// The samples the metrics need, one entry per tick k = 0..N of one run.
#[derive(Clone, Copy, Debug)]
pub struct TrackingSamples<'a> {
    pub period_ns: u64,
    /// e = xd − x1 on the true state.
    pub e: &'a [f64],
    /// The u the plant integrated.
    pub u_applied: &'a [f64],
    /// The controller's u (`NaN` where it did not answer).
    pub u: &'a [f64],
    /// The raw ĝ (`NaN` where there is none).
    pub g_hat: &'a [f64],
}

/// `report.json`'s `tracking` block; a metric the run cannot have is `None` (null).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct TrackingMetrics {
    pub itse_10s: Option<f64>,
    pub itse_20s: Option<f64>,
    pub ise_10s: Option<f64>,
    pub ise_20s: Option<f64>,
    pub iae_10s: Option<f64>,
    pub iae_20s: Option<f64>,
    pub max_abs_e_after_2s: Option<f64>,
    pub min_g_hat: Option<f64>,
    pub max_abs_u: Option<f64>,
    pub u_total_variation_per_s: Option<f64>,
    pub u_power_share_above_50hz: Option<f64>,
}

/// The six integrals of e over [0, 10 s] and [0, 20 s] by the trapezoid rule, in one
/// pass (each sum still taken in the order of k, so each is what its own pass gives):
/// (ITSE, ISE, IAE) up to 10 s and up to 20 s, each `None` for a run that is shorter.
fn integrals(s: &TrackingSamples) -> [[Option<f64>; 3]; 2] {
    let h = s.period_ns as f64 / 1e9;
    let ends =
        [10.0, 20.0].map(|horizon| afsmc_common::time::tick_count(horizon, s.period_ns) as usize);
    let weights = |k: usize| {
        let (t, e) = (tick_time_s(k as u64, s.period_ns), s.e[k]);
        [t * e * e, e * e, e.abs()]
    };
    let mut out = [[None; 3]; 2];
    if s.e.is_empty() {
        return out;
    }
    let mut sum = [0.0; 3];
    let mut previous = weights(0);
    let last = ends[1].min(s.e.len() - 1);
    for k in 1..=last {
        let current = weights(k);
        for w in 0..3 {
            sum[w] += 0.5 * h * (previous[w] + current[w]);
        }
        previous = current;
        for (horizon, &end) in ends.iter().enumerate() {
            if k == end {
                out[horizon] = sum.map(Some);
            }
        }
    }
    out
}

/// A Hann window and the forward FFT plan of its length.
type SpectrumTools = (Arc<[f64]>, Arc<dyn Fft<f64>>);

/// The Hann window of `n` samples and the forward FFT plan of that length, made once per
/// process and length and shared by every thread. A run's length repeats (every run of
/// the tuner, whose worker threads are new for every evaluation), and making them
/// (Bluestein's algorithm for 18,001 points: tens of thousands of sin and cos) costs as
/// much as the transform. Both are functions of the length alone: whichever thread made
/// them, the values are the same.
fn spectrum_tools(n: usize) -> SpectrumTools {
    /// Lengths kept: a process meets one or two (a run's, Welch's segment).
    const KEPT: usize = 4;
    static CACHE: Mutex<Vec<(usize, SpectrumTools)>> = Mutex::new(Vec::new());
    // Poisoned only by a panic while making them, which leaves the list whole.
    let mut cache = CACHE.lock().unwrap_or_else(PoisonError::into_inner);
    if let Some((_, tools)) = cache.iter().find(|(len, _)| *len == n) {
        return tools.clone();
    }
    let window: Arc<[f64]> = (0..n)
        .map(|i| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / (n - 1) as f64).cos())
        .collect();
    let fft = FftPlanner::new().plan_fft_forward(n);
    if cache.len() >= KEPT {
        cache.remove(0);
    }
    cache.push((n, (Arc::clone(&window), Arc::clone(&fft))));
    (window, fft)
}

/// Σ_{f>50 Hz} P / Σ_{f>0} P of the Hann-windowed, mean-removed signal (docs/control-problem.md).
pub fn power_share_above(signal: &[f64], sample_rate_hz: f64, cutoff_hz: f64) -> Option<f64> {
    let n = signal.len();
    if n < 4 {
        return None;
    }
    let mean = signal.iter().sum::<f64>() / n as f64;
    let (window, fft) = spectrum_tools(n);
    let mut buffer: Vec<Complex<f64>> = signal
        .iter()
        .zip(window.iter())
        .map(|(v, w)| Complex::new((v - mean) * w, 0.0))
        .collect();
    fft.process(&mut buffer);
    let (mut above, mut total) = (0.0, 0.0);
    for (m, x) in buffer.iter().enumerate().take(n / 2 + 1).skip(1) {
        // One-sided power: doubled except at the Nyquist bin of an even length.
        let p = if 2 * m == n {
            x.norm_sqr()
        } else {
            2.0 * x.norm_sqr()
        };
        total += p;
        if m as f64 * sample_rate_hz / n as f64 > cutoff_hz {
            above += p;
        }
    }
    if total > 0.0 {
        Some(above / total)
    } else {
        Some(0.0)
    }
}

impl TrackingMetrics {
    /// All the tracking metrics of one run.
    pub fn compute(s: &TrackingSamples) -> Self {
        let first_after_2s = afsmc_common::time::tick_count(2.0, s.period_ns) as usize;
        let e_tail = s.e.get(first_after_2s..).unwrap_or_default();
        let u_tail = s.u_applied.get(first_after_2s..).unwrap_or_default();
        // Over the values that are not NaN; None if there are none.
        let fold = |v: &[f64], init: f64, f: fn(f64, f64) -> f64| -> Option<f64> {
            let mut kept = v.iter().copied().filter(|x| !x.is_nan()).peekable();
            kept.peek()?;
            Some(kept.fold(init, f))
        };
        let total_variation = if u_tail.len() >= 2 {
            let span = (u_tail.len() - 1) as f64 * s.period_ns as f64 / 1e9;
            Some(u_tail.windows(2).map(|w| (w[1] - w[0]).abs()).sum::<f64>() / span)
        } else {
            None
        };
        let [[itse_10s, ise_10s, iae_10s], [itse_20s, ise_20s, iae_20s]] = integrals(s);
        TrackingMetrics {
            itse_10s,
            itse_20s,
            ise_10s,
            ise_20s,
            iae_10s,
            iae_20s,
            max_abs_e_after_2s: fold(e_tail, 0.0, |a, x| a.max(x.abs())),
            min_g_hat: fold(s.g_hat, f64::INFINITY, f64::min),
            max_abs_u: fold(s.u, 0.0, |a, x| a.max(x.abs())),
            u_total_variation_per_s: total_variation,
            u_power_share_above_50hz: power_share_above(u_tail, 1e9 / s.period_ns as f64, 50.0),
        }
    }
}

/// Up to this many samples of u after 2 s, the power share is the one FFT over all of
/// them that [`power_share_above`] computes; a longer run (from about 133 s at 1 kHz)
/// gets Welch's average over [`WELCH_SEGMENT`]-sample segments instead, so the memory a
/// run holds does not grow with its length.
pub const EXACT_SPECTRUM_MAX: usize = 1 << 17;

/// Welch's segments: 2¹⁶ samples (65.5 s at 1 kHz, 0.015 Hz resolution), Hann-windowed,
/// each its own mean removed, overlapping by half.
pub const WELCH_SEGMENT: usize = 1 << 16;

/// Σ_{f>cutoff} P / Σ_{f>0} P as the run goes: exact while the signal is short
/// ([`EXACT_SPECTRUM_MAX`]), Welch's averaged periodogram beyond.
pub struct StreamingPowerShare {
    sample_rate_hz: f64,
    cutoff_hz: f64,
    /// Every sample, while there are at most EXACT_SPECTRUM_MAX.
    exact: Option<Vec<f64>>,
    /// The last WELCH_SEGMENT samples (a ring), and how many came since the last segment.
    ring: Vec<f64>,
    ring_at: usize,
    since_segment: usize,
    seen: usize,
    above: f64,
    total: f64,
    segments: u64,
    /// The segment's Hann window and FFT plan ([`spectrum_tools`]).
    tools: Option<SpectrumTools>,
    scratch: Vec<Complex<f64>>,
}

impl std::fmt::Debug for StreamingPowerShare {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StreamingPowerShare")
            .field("exact", &self.exact)
            .field("seen", &self.seen)
            .field("segments", &self.segments)
            .finish_non_exhaustive()
    }
}

impl StreamingPowerShare {
    pub fn new(sample_rate_hz: f64, cutoff_hz: f64) -> Self {
        Self {
            sample_rate_hz,
            cutoff_hz,
            exact: Some(Vec::new()),
            ring: Vec::new(),
            ring_at: 0,
            since_segment: 0,
            seen: 0,
            above: 0.0,
            total: 0.0,
            segments: 0,
            tools: None,
            scratch: Vec::new(),
        }
    }

    pub fn push(&mut self, v: f64) {
        if let Some(exact) = self.exact.as_mut() {
            if exact.len() < EXACT_SPECTRUM_MAX {
                exact.push(v);
                return;
            }
            // Too long for one FFT: every sample so far through Welch's segments.
            let kept = self.exact.take().unwrap_or_default();
            for x in kept {
                self.welch(x);
            }
        }
        self.welch(v);
    }

    fn welch(&mut self, v: f64) {
        if self.ring.len() < WELCH_SEGMENT {
            self.ring.push(v);
        } else {
            self.ring[self.ring_at] = v;
        }
        self.ring_at = (self.ring_at + 1) % WELCH_SEGMENT;
        self.seen += 1;
        self.since_segment += 1;
        if self.seen >= WELCH_SEGMENT && self.since_segment >= WELCH_SEGMENT / 2 {
            self.since_segment = 0;
            self.segment();
        }
    }

    /// One Welch segment: the ring in time order, mean removed, Hann window, FFT.
    fn segment(&mut self) {
        let n = WELCH_SEGMENT;
        let (window, fft) = self.tools.get_or_insert_with(|| spectrum_tools(n)).clone();
        let mean = self.ring.iter().sum::<f64>() / n as f64;
        self.scratch.clear();
        for (i, w) in window.iter().enumerate() {
            let v = self.ring[(self.ring_at + i) % n];
            self.scratch.push(Complex::new((v - mean) * w, 0.0));
        }
        fft.process(&mut self.scratch);
        for (m, x) in self.scratch.iter().enumerate().take(n / 2 + 1).skip(1) {
            let p = if 2 * m == n {
                x.norm_sqr()
            } else {
                2.0 * x.norm_sqr()
            };
            self.total += p;
            if m as f64 * self.sample_rate_hz / n as f64 > self.cutoff_hz {
                self.above += p;
            }
        }
        self.segments += 1;
    }

    /// The share: [`power_share_above`] of every sample while they were few, else the
    /// ratio of Welch's averaged powers.
    pub fn share(&self) -> Option<f64> {
        match &self.exact {
            Some(all) => power_share_above(all, self.sample_rate_hz, self.cutoff_hz),
            None if self.total > 0.0 => Some(self.above / self.total),
            None => Some(0.0),
        }
    }

    /// How the share was computed: "fft" (one FFT over the whole signal) or
    /// "welch-65536" (averaged segments).
    pub fn method(&self) -> &'static str {
        if self.exact.is_some() {
            "fft"
        } else {
            "welch-65536"
        }
    }
}

/// ∫₀^horizon w dt by the trapezoid rule as the samples come (the same additions in the
/// same order as [`integral`], so the same bits).
#[derive(Clone, Copy, Debug)]
struct RunningIntegral {
    last: usize,
    sum: f64,
    previous: f64,
}

impl RunningIntegral {
    fn new(horizon_s: f64, period_ns: u64) -> Self {
        Self {
            last: afsmc_common::time::tick_count(horizon_s, period_ns) as usize,
            sum: 0.0,
            previous: 0.0,
        }
    }

    fn push(&mut self, index: usize, h: f64, value: f64) {
        if index > self.last {
            return;
        }
        if index > 0 {
            self.sum += 0.5 * h * (self.previous + value);
        }
        self.previous = value;
    }

    fn value(&self, samples: usize) -> Option<f64> {
        (samples > self.last).then_some(self.sum)
    }
}

fn fold_in(acc: &mut Option<f64>, x: f64, init: f64, f: fn(f64, f64) -> f64) {
    if !x.is_nan() {
        *acc = Some(f(acc.unwrap_or(init), x));
    }
}

/// [`TrackingMetrics::compute`] as the run goes, one sample at a time, in bounded memory:
/// every figure is bit for bit the one `compute` gives over the same samples, except the
/// power share of a run longer than [`EXACT_SPECTRUM_MAX`] samples after 2 s (Welch's).
pub struct TrackingAccumulator {
    period_ns: u64,
    h: f64,
    samples: usize,
    first_after_2s: usize,
    /// ITSE, ISE, IAE over 10 s and over 20 s.
    integrals: [RunningIntegral; 6],
    max_abs_e_after_2s: Option<f64>,
    min_g_hat: Option<f64>,
    max_abs_u: Option<f64>,
    tv_sum: f64,
    tv_previous: Option<f64>,
    tail: usize,
    spectrum: StreamingPowerShare,
}

impl std::fmt::Debug for TrackingAccumulator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrackingAccumulator")
            .field("samples", &self.samples)
            .field("spectrum", &self.spectrum)
            .finish_non_exhaustive()
    }
}

impl TrackingAccumulator {
    pub fn new(period_ns: u64) -> Self {
        let i10 = RunningIntegral::new(10.0, period_ns);
        let i20 = RunningIntegral::new(20.0, period_ns);
        Self {
            period_ns,
            h: period_ns as f64 / 1e9,
            samples: 0,
            first_after_2s: afsmc_common::time::tick_count(2.0, period_ns) as usize,
            integrals: [i10, i20, i10, i20, i10, i20],
            max_abs_e_after_2s: None,
            min_g_hat: None,
            max_abs_u: None,
            tv_sum: 0.0,
            tv_previous: None,
            tail: 0,
            spectrum: StreamingPowerShare::new(1e9 / period_ns as f64, 50.0),
        }
    }

    /// The next tick's samples (the same four [`TrackingSamples`] holds).
    pub fn push(&mut self, e: f64, u_applied: f64, u: f64, g_hat: f64) {
        let k = self.samples;
        let t = tick_time_s(k as u64, self.period_ns);
        let weights = [t * e * e, t * e * e, e * e, e * e, e.abs(), e.abs()];
        for (integral, w) in self.integrals.iter_mut().zip(weights) {
            integral.push(k, self.h, w);
        }
        if k >= self.first_after_2s {
            fold_in(&mut self.max_abs_e_after_2s, e, 0.0, |a, x| a.max(x.abs()));
            if let Some(previous) = self.tv_previous {
                self.tv_sum += (u_applied - previous).abs();
            }
            self.tv_previous = Some(u_applied);
            self.tail += 1;
            self.spectrum.push(u_applied);
        }
        fold_in(&mut self.min_g_hat, g_hat, f64::INFINITY, f64::min);
        fold_in(&mut self.max_abs_u, u, 0.0, |a, x| a.max(x.abs()));
        self.samples += 1;
    }

    /// Samples so far.
    pub fn samples(&self) -> usize {
        self.samples
    }

    /// How the power share is computed (see [`StreamingPowerShare::method`]).
    pub fn spectrum_method(&self) -> &'static str {
        self.spectrum.method()
    }

    /// The metrics of the samples so far; with `spectrum` false the power share is left
    /// out (`None`), as in the reports rewritten while a run goes.
    pub fn metrics(&self, spectrum: bool) -> TrackingMetrics {
        let n = self.samples;
        let [itse10, itse20, ise10, ise20, iae10, iae20] = self.integrals;
        let total_variation = (self.tail >= 2).then(|| {
            let span = (self.tail - 1) as f64 * self.period_ns as f64 / 1e9;
            self.tv_sum / span
        });
        TrackingMetrics {
            itse_10s: itse10.value(n),
            itse_20s: itse20.value(n),
            ise_10s: ise10.value(n),
            ise_20s: ise20.value(n),
            iae_10s: iae10.value(n),
            iae_20s: iae20.value(n),
            max_abs_e_after_2s: self.max_abs_e_after_2s,
            min_g_hat: self.min_g_hat,
            max_abs_u: self.max_abs_u,
            u_total_variation_per_s: total_variation,
            u_power_share_above_50hz: if spectrum {
                self.spectrum.share()
            } else {
                None
            },
        }
    }
}

/// `report.json`'s `cart` block: the cart on its track, from the plant's true x3 and the
/// controller's target x3d (the centre where no outer loop set one).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct CartMetrics {
    /// The plant sent the cart's true position (false: a plant without a cart, and every
    /// figure below is null).
    pub seen: bool,
    /// max |x3| over the run (m).
    pub max_abs_x3_m: Option<f64>,
    /// x3 at the last tick (m).
    pub final_x3_m: Option<f64>,
    /// x4 at the last tick (m/s).
    pub final_x4_m_s: Option<f64>,
    /// The cart's ITSE, ∫ t·(x3d − x3)² dt over [0, 10 s] and [0, 20 s] (m²·s²).
    pub itse_10s: Option<f64>,
    pub itse_20s: Option<f64>,
    /// Ticks beyond the soft limit `limits.cart-position-m` (flagged CART_LIMIT).
    pub soft_limit_ticks: u64,
    /// The first tick beyond the soft limit.
    pub first_soft_limit_tick: Option<u64>,
    /// The tick at which |x3| passed `plant.track-half-length-m` (the run ended there).
    pub track_end_tick: Option<u64>,
}

/// [`CartMetrics`] as the run goes, one tick at a time.
#[derive(Clone, Copy, Debug)]
pub struct CartAccumulator {
    period_ns: u64,
    h: f64,
    samples: usize,
    integrals: [RunningIntegral; 2],
    seen: bool,
    max_abs_x3: Option<f64>,
    last: Option<(f64, f64)>,
    soft_limit_ticks: u64,
    first_soft_limit_tick: Option<u64>,
    track_end_tick: Option<u64>,
}

impl CartAccumulator {
    pub fn new(period_ns: u64) -> Self {
        Self {
            period_ns,
            h: period_ns as f64 / 1e9,
            samples: 0,
            integrals: [
                RunningIntegral::new(10.0, period_ns),
                RunningIntegral::new(20.0, period_ns),
            ],
            seen: false,
            max_abs_x3: None,
            last: None,
            soft_limit_ticks: 0,
            first_soft_limit_tick: None,
            track_end_tick: None,
        }
    }

    /// The next tick: its k, the true x3 and x4 (NaN from a plant without a cart), the
    /// target x3d (NaN: the centre) and the tick's flags.
    pub fn push(&mut self, k: u64, x3: f64, x4: f64, target: f64, bits: u32) {
        use afsmc_common::flags;
        let index = self.samples;
        self.samples += 1;
        if bits & flags::CART_LIMIT != 0 {
            self.soft_limit_ticks += 1;
            self.first_soft_limit_tick.get_or_insert(k);
        }
        if bits & flags::TRACK_END != 0 {
            self.track_end_tick.get_or_insert(k);
        }
        if x3.is_nan() {
            return;
        }
        self.seen = true;
        let t = tick_time_s(index as u64, self.period_ns);
        let error = if target.is_nan() { x3 } else { target - x3 };
        for integral in &mut self.integrals {
            integral.push(index, self.h, t * error * error);
        }
        fold_in(&mut self.max_abs_x3, x3, 0.0, |a, x| a.max(x.abs()));
        self.last = Some((x3, x4));
    }

    pub fn metrics(&self) -> CartMetrics {
        let seen = self.seen;
        let n = self.samples;
        CartMetrics {
            seen,
            max_abs_x3_m: self.max_abs_x3,
            final_x3_m: self.last.map(|(x3, _)| x3),
            final_x4_m_s: self.last.map(|(_, x4)| x4).filter(|v| !v.is_nan()),
            itse_10s: self.integrals[0].value(n).filter(|_| seen),
            itse_20s: self.integrals[1].value(n).filter(|_| seen),
            soft_limit_ticks: self.soft_limit_ticks,
            first_soft_limit_tick: self.first_soft_limit_tick,
            track_end_tick: self.track_end_tick,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cart_block_says_where_the_cart_went_and_is_null_without_one() {
        let mut acc = CartAccumulator::new(1_000_000);
        for k in 0..=20_000u64 {
            // x3 = 0.1 m held off a target of 0: ∫ t·0.01 dt over 10 s = 0.5.
            let bits = if k == 7 {
                afsmc_common::flags::CART_LIMIT
            } else {
                0
            };
            acc.push(k, if k == 3 { -0.3 } else { 0.1 }, 0.0, f64::NAN, bits);
        }
        let m = acc.metrics();
        assert!(m.seen);
        assert_eq!(m.max_abs_x3_m, Some(0.3));
        assert_eq!(m.final_x3_m, Some(0.1));
        assert!((m.itse_10s.unwrap() - 0.5).abs() < 1e-6, "{:?}", m.itse_10s);
        assert_eq!((m.soft_limit_ticks, m.first_soft_limit_tick), (1, Some(7)));
        let mut none = CartAccumulator::new(1_000_000);
        for k in 0..=20_000u64 {
            none.push(k, f64::NAN, f64::NAN, f64::NAN, 0);
        }
        let m = none.metrics();
        assert!(!m.seen);
        assert_eq!(
            (m.max_abs_x3_m, m.itse_10s, m.final_x3_m),
            (None, None, None)
        );
    }

    #[test]
    fn trapezoid_integrals_match_closed_forms() {
        // e = 1 everywhere: ISE(10) = 10, ITSE(10) = 50 exactly under the trapezoid rule.
        let e = vec![1.0; 20_001];
        let u = vec![0.0; 20_001];
        let m = TrackingMetrics::compute(&TrackingSamples {
            period_ns: 1_000_000,
            e: &e,
            u_applied: &u,
            u: &u,
            g_hat: &u,
        });
        assert!((m.ise_10s.unwrap() - 10.0).abs() < 1e-9);
        assert!((m.itse_10s.unwrap() - 50.0).abs() < 1e-9);
        assert!((m.itse_20s.unwrap() - 200.0).abs() < 1e-8);
        assert_eq!(m.u_total_variation_per_s, Some(0.0));
    }

    #[test]
    fn a_short_run_has_no_20s_metrics() {
        let e = vec![0.5; 10_001];
        let m = TrackingMetrics::compute(&TrackingSamples {
            period_ns: 1_000_000,
            e: &e,
            u_applied: &e,
            u: &e,
            g_hat: &e,
        });
        assert!(m.itse_10s.is_some());
        assert_eq!(m.itse_20s, None);
        assert_eq!(m.iae_20s, None);
    }

    #[test]
    fn power_share_separates_slow_from_fast() {
        let n = 18_001;
        let slow: Vec<f64> = (0..n)
            .map(|k| (2.0 * std::f64::consts::PI * 1.0 * k as f64 / 1000.0).sin())
            .collect();
        let fast: Vec<f64> = (0..n)
            .map(|k| if k % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        assert!(power_share_above(&slow, 1000.0, 50.0).unwrap() < 1e-6);
        assert!(power_share_above(&fast, 1000.0, 50.0).unwrap() > 0.999);
    }

    #[test]
    fn total_variation_per_second() {
        // u alternates ±1 after 2 s: |Δu| = 2 per tick, 2000 per second.
        let n = 3001;
        let u: Vec<f64> = (0..n)
            .map(|k| if k % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let m = TrackingMetrics::compute(&TrackingSamples {
            period_ns: 1_000_000,
            e: &u,
            u_applied: &u,
            u: &u,
            g_hat: &u,
        });
        assert!((m.u_total_variation_per_s.unwrap() - 2000.0).abs() < 1e-9);
        assert_eq!(m.max_abs_e_after_2s, Some(1.0));
    }

    fn noisy(n: usize, seed: u64) -> Vec<f64> {
        let mut x = seed;
        (0..n)
            .map(|k| {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (k as f64 * 0.01).sin() + ((x >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.1
            })
            .collect()
    }

    #[test]
    fn the_accumulator_gives_the_same_bits_as_compute() {
        for n in [0, 1, 3, 1999, 2001, 2005, 10_001, 18_001, 20_001, 25_000] {
            let e = noisy(n, 1);
            let u_applied = noisy(n, 2);
            let mut u = noisy(n, 3);
            if n > 10 {
                u[5] = f64::NAN;
            }
            let g_hat = noisy(n, 4);
            let whole = TrackingMetrics::compute(&TrackingSamples {
                period_ns: 1_000_000,
                e: &e,
                u_applied: &u_applied,
                u: &u,
                g_hat: &g_hat,
            });
            let mut acc = TrackingAccumulator::new(1_000_000);
            for k in 0..n {
                acc.push(e[k], u_applied[k], u[k], g_hat[k]);
            }
            let streamed = acc.metrics(true);
            let bits = |m: &TrackingMetrics| {
                [
                    m.itse_10s,
                    m.itse_20s,
                    m.ise_10s,
                    m.ise_20s,
                    m.iae_10s,
                    m.iae_20s,
                    m.max_abs_e_after_2s,
                    m.min_g_hat,
                    m.max_abs_u,
                    m.u_total_variation_per_s,
                    m.u_power_share_above_50hz,
                ]
                .map(|v| v.map(f64::to_bits))
            };
            assert_eq!(bits(&whole), bits(&streamed), "n = {n}");
            assert_eq!(acc.spectrum_method(), "fft");
        }
    }

    #[test]
    fn a_long_signal_goes_to_welch_and_still_separates_slow_from_fast() {
        let n = EXACT_SPECTRUM_MAX + 3 * WELCH_SEGMENT;
        let mut slow = StreamingPowerShare::new(1000.0, 50.0);
        let mut fast = StreamingPowerShare::new(1000.0, 50.0);
        let mut mixed = StreamingPowerShare::new(1000.0, 50.0);
        for k in 0..n {
            let s = (2.0 * std::f64::consts::PI * k as f64 / 1000.0).sin();
            let f = (2.0 * std::f64::consts::PI * 200.0 * k as f64 / 1000.0).sin();
            slow.push(s);
            fast.push(f);
            mixed.push(s + f);
        }
        assert_eq!(slow.method(), "welch-65536");
        assert!(slow.share().unwrap() < 1e-6);
        assert!(fast.share().unwrap() > 0.999);
        // Equal amplitudes: half the power above 50 Hz.
        assert!((mixed.share().unwrap() - 0.5).abs() < 1e-3);
    }
}
