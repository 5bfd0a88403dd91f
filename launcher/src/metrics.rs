//! The tracking and chattering metrics of docs/control-problem.md, computed from the per-tick samples of a run.

use rustfft::{num_complex::Complex, FftPlanner};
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

/// ∫₀^horizon w(t, e) dt by the trapezoid rule on the tick samples; `None` if the run is shorter.
fn integral(s: &TrackingSamples, horizon_s: f64, w: impl Fn(f64, f64) -> f64) -> Option<f64> {
    let last = afsmc_common::time::tick_count(horizon_s, s.period_ns) as usize;
    if s.e.len() <= last {
        return None;
    }
    let h = s.period_ns as f64 / 1e9;
    let value = |k: usize| w(tick_time_s(k as u64, s.period_ns), s.e[k]);
    let mut sum = 0.0;
    let mut previous = value(0);
    for k in 1..=last {
        let current = value(k);
        sum += 0.5 * h * (previous + current);
        previous = current;
    }
    Some(sum)
}

/// Σ_{f>50 Hz} P / Σ_{f>0} P of the Hann-windowed, mean-removed signal (docs/control-problem.md).
pub fn power_share_above(signal: &[f64], sample_rate_hz: f64, cutoff_hz: f64) -> Option<f64> {
    let n = signal.len();
    if n < 4 {
        return None;
    }
    let mean = signal.iter().sum::<f64>() / n as f64;
    let mut buffer: Vec<Complex<f64>> = signal
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let w = 0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / (n - 1) as f64).cos();
            Complex::new((v - mean) * w, 0.0)
        })
        .collect();
    // One planner per thread: a run's length repeats (every evaluation of the tuner), and
    // planning it (Bluestein's algorithm for 18,001 points) costs as much as the transform.
    // The plan for a length is the same whichever planner makes it.
    thread_local! {
        static PLANNER: std::cell::RefCell<FftPlanner<f64>> = std::cell::RefCell::new(FftPlanner::new());
    }
    let fft = PLANNER.with(|p| p.borrow_mut().plan_fft_forward(n));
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
        let tail = |v: &[f64]| -> Vec<f64> {
            v.get(first_after_2s..)
                .map(<[f64]>::to_vec)
                .unwrap_or_default()
        };
        let e_tail = tail(s.e);
        let u_tail = tail(s.u_applied);
        let fold = |v: &[f64], init: f64, f: fn(f64, f64) -> f64| -> Option<f64> {
            let kept: Vec<f64> = v.iter().copied().filter(|x| !x.is_nan()).collect();
            if kept.is_empty() {
                None
            } else {
                Some(kept.into_iter().fold(init, f))
            }
        };
        let total_variation = if u_tail.len() >= 2 {
            let span = (u_tail.len() - 1) as f64 * s.period_ns as f64 / 1e9;
            Some(u_tail.windows(2).map(|w| (w[1] - w[0]).abs()).sum::<f64>() / span)
        } else {
            None
        };
        TrackingMetrics {
            itse_10s: integral(s, 10.0, |t, e| t * e * e),
            itse_20s: integral(s, 20.0, |t, e| t * e * e),
            ise_10s: integral(s, 10.0, |_, e| e * e),
            ise_20s: integral(s, 20.0, |_, e| e * e),
            iae_10s: integral(s, 10.0, |_, e| e.abs()),
            iae_20s: integral(s, 20.0, |_, e| e.abs()),
            max_abs_e_after_2s: fold(&e_tail, 0.0, |a, x| a.max(x.abs())),
            min_g_hat: fold(s.g_hat, f64::INFINITY, f64::min),
            max_abs_u: fold(s.u, 0.0, |a, x| a.max(x.abs())),
            u_total_variation_per_s: total_variation,
            u_power_share_above_50hz: power_share_above(&u_tail, 1e9 / s.period_ns as f64, 50.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
