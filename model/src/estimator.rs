//! The rate x2 estimated from the measured angle alone, for a plant that measures no rate
//! (an encoder on the pole's axis): Levant's robust exact differentiator (the sliding-mode
//! family), a linear second-order observer, or the same observer driven by the law's own
//! model of the plant (f̂ + ĝ·u, the acceleration the law expects of the command it
//! sent), so that it need not lag to filter, or a discrete observer on a nominal model of
//! the pendulum (the model's RK4 over the period with the command sent, corrected by the
//! angle). Pure, allocation-free, one step per
//! answered sample; the controller's half of the tick ([`crate::ControlTick`]) runs it,
//! so the daemon and the in-process loop estimate alike.

use serde::{Deserialize, Serialize};

use crate::pendulum::PendulumParams;

/// Which rate the law is given.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RateEstimatorKind {
    /// The plant's measured x2 (the sample is rejected where it is not finite).
    #[default]
    Measured,
    /// Levant's robust exact differentiator of the angle.
    Levant,
    /// A linear observer of the angle: a double integrator with both poles at −bandwidth.
    Linear,
    /// The linear observer driven by the law's model: x̂2' = f̂ + ĝ·u + ω²·(y − x̂1).
    Model,
    /// A discrete observer on a nominal model of the pendulum (`nominal-model`): the
    /// model's RK4 over the period with the command sent, then corrected by the angle,
    /// every pole of the error at e^(−ω·T) (two, or three with `nominal-disturbance`).
    Nominal,
}

impl RateEstimatorKind {
    pub fn name(self) -> &'static str {
        match self {
            RateEstimatorKind::Measured => "measured",
            RateEstimatorKind::Levant => "levant",
            RateEstimatorKind::Linear => "linear",
            RateEstimatorKind::Model => "model",
            RateEstimatorKind::Nominal => "nominal",
        }
    }
}

/// The configuration's `[controller.rate-estimate]` table.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct RateEstimateConfig {
    pub kind: RateEstimatorKind,
    /// Levant: L, a bound on |x1⁽ⁿ⁺¹⁾| (rad/s³ for order 2, rad/s² for order 1).
    pub levant_lipschitz: f64,
    /// Levant: the differentiator's order n, 1 or 2 (2 gives a smoother rate).
    pub levant_order: u32,
    /// Linear: the observer's bandwidth ω (rad/s), both poles at −ω.
    pub linear_bandwidth_rad_s: f64,
    /// Model: the model-driven observer's bandwidth ω (rad/s), both poles at −ω.
    pub model_bandwidth_rad_s: f64,
    /// Nominal: the observer's bandwidth ω (rad/s), every pole of its error at e^(−ω·T).
    pub nominal_bandwidth_rad_s: f64,
    /// Nominal: the pendulum the observer assumes (by default the paper's).
    pub nominal_model: PendulumParams,
    /// Nominal: also estimate what the model misses as an acceleration d̂ on x2 (a third
    /// state, held over the period, all three poles of the error at e^(−ω·T)): a wrong
    /// mass or a disturbance then leaves no lasting bias on the rate.
    pub nominal_disturbance: bool,
    /// The law is also given the estimator's angle (its filtered x1) instead of the
    /// measured one.
    pub use_estimated_angle: bool,
}

impl Default for RateEstimateConfig {
    fn default() -> Self {
        Self {
            kind: RateEstimatorKind::Measured,
            levant_lipschitz: 20.0,
            levant_order: 2,
            linear_bandwidth_rad_s: 150.0,
            model_bandwidth_rad_s: 60.0,
            nominal_bandwidth_rad_s: 10.0,
            nominal_model: PendulumParams::default(),
            nominal_disturbance: true,
            use_estimated_angle: false,
        }
    }
}

/// Levant's recommended coefficients (non-recursive form): order 1 {1.1, 1.5}, order 2
/// {1.1, 2.12, 2.0}, listed λ0 (the last state's) first.
const LEVANT_ORDER_1: [f64; 2] = [1.1, 1.5];
const LEVANT_ORDER_2: [f64; 3] = [1.1, 2.12, 2.0];

/// The estimator's running state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RateEstimator {
    config: RateEstimateConfig,
    period_s: f64,
    /// z0 ≈ x1, z1 ≈ x2, z2 ≈ x2' (Levant order 2 and the linear observer use z2 only
    /// where they have it).
    z: [f64; 3],
    started: bool,
    /// Model: the acceleration the law's model expects over the coming period, f̂ + ĝ·u
    /// of the last command sent (0 until there is one, or where it is not finite).
    acceleration: f64,
    /// Nominal: the command the plant applies over the coming period (0 until there is
    /// one), the last one sent where the plant applies it a tick late (`delay_ticks` 1),
    /// and the observer's correction gains on the angle's innovation, for x̂1, x̂2 and d̂
    /// (0 without it).
    command: f64,
    sent: f64,
    delay_ticks: u32,
    gains: [f64; 3],
}

impl RateEstimator {
    pub fn new(config: RateEstimateConfig, period_ns: u64) -> Self {
        let period_s = period_ns as f64 / 1e9;
        // The error of an integrator chain under predict-then-correct, e⁻ₖ₊₁ = A(I − LC)e⁻ₖ,
        // C = [1, 0, …], every pole at p. For (x1, x2), A = [[1, T], [0, 1]]: trace
        // 2 − l1 − T·l2, determinant 1 − l1, so l1 = 1 − p², l2 = (1 − p)²/T. With d̂, A =
        // [[1, T, T²/2], [0, 1, T], [0, 0, 1]]: l1 = 1 − p³, l2 = 3(1 − p)²(1 + p)/(2T),
        // l3 = (1 − p)³/T².
        let p = (-config.nominal_bandwidth_rad_s * period_s).exp();
        let q = 1.0 - p;
        let gains = if config.nominal_disturbance {
            [
                1.0 - p * p * p,
                1.5 * q * q * (1.0 + p) / period_s,
                q * q * q / (period_s * period_s),
            ]
        } else {
            [1.0 - p * p, q * q / period_s, 0.0]
        };
        Self {
            config,
            period_s,
            z: [0.0; 3],
            started: false,
            acceleration: 0.0,
            command: 0.0,
            sent: 0.0,
            delay_ticks: 0,
            gains,
        }
    }

    /// The same for a plant that applies each command `delay_ticks` periods after it was
    /// sent (`timing.delay-ticks`, 0 or 1; u = 0 until the first is due): the nominal
    /// observer predicts with the command the plant is applying.
    pub fn with_delay_ticks(mut self, delay_ticks: u32) -> Self {
        self.delay_ticks = delay_ticks;
        self
    }

    pub fn kind(&self) -> RateEstimatorKind {
        self.config.kind
    }

    /// Forgets the state: the next angle restarts the estimate at (x1, 0).
    pub fn reset(&mut self) {
        self.started = false;
        self.acceleration = 0.0;
    }

    /// The law's model of the plant's acceleration under the command just sent, f̂ + ĝ·u,
    /// for the model-driven observer's next step (ignored by the other kinds). A value
    /// that is not finite is taken as 0: the observer then runs as the linear one.
    pub fn set_model_acceleration(&mut self, acceleration: f64) {
        self.acceleration = if acceleration.is_finite() {
            acceleration
        } else {
            0.0
        };
    }

    /// The command just sent: the nominal observer's input over the coming period, or
    /// over the one after it with a delay of a tick (the other kinds ignore it). A value
    /// that is not finite is not sent, and changes nothing.
    pub fn set_command(&mut self, u: f64) {
        if !u.is_finite() {
            return;
        }
        if self.delay_ticks == 0 {
            self.command = u;
        } else {
            self.command = self.sent;
            self.sent = u;
        }
    }

    /// The (angle, rate) the law is given for the measured angle `x1` and rate `x2`
    /// (`x2` is ignored unless the kind is `measured`), `ticks` periods after the last
    /// call (1 unless samples were lost: the estimator then steps once per period, on the
    /// angle it has now; the nominal observer predicts over each with the last command).
    /// One call per accepted sample.
    pub fn observe(&mut self, x1: f64, x2: f64, ticks: u64) -> (f64, f64) {
        match self.config.kind {
            RateEstimatorKind::Measured => return (x1, x2),
            RateEstimatorKind::Nominal if self.started => {
                for _ in 0..ticks.max(1) {
                    self.predict();
                }
                let innovation = x1 - self.z[0];
                self.z[0] += self.gains[0] * innovation;
                self.z[1] += self.gains[1] * innovation;
                self.z[2] += self.gains[2] * innovation;
            }
            RateEstimatorKind::Nominal => {
                // Nothing to predict from yet: the angle as measured, the rate 0.
                self.z = [x1, 0.0, 0.0];
                self.started = true;
            }
            _ => {
                if !self.started {
                    self.z = [x1, 0.0, 0.0];
                    self.started = true;
                }
                for _ in 0..ticks.max(1) {
                    self.step(x1);
                }
            }
        }
        let angle = if self.config.use_estimated_angle {
            self.z[0]
        } else {
            x1
        };
        (angle, self.z[1])
    }

    /// The nominal observer's prediction over one period: the model's classical RK4 with
    /// the last command (and d̂) held, as the plant integrates it.
    fn predict(&mut self) {
        let [x1, x2, d] = self.z;
        let [p1, p2] = self
            .config
            .nominal_model
            .rk4_step([x1, x2], self.command, d, self.period_s);
        self.z[0] = p1;
        self.z[1] = p2;
    }

    /// One forward-Euler step of one period on the measured angle `x1`.
    fn step(&mut self, x1: f64) {
        let t = self.period_s;
        let [z0, z1, z2] = self.z;
        let sigma = z0 - x1;
        match self.config.kind {
            RateEstimatorKind::Measured | RateEstimatorKind::Nominal => {}
            RateEstimatorKind::Levant => {
                let l = self.config.levant_lipschitz;
                let sgn = sigma.signum() * f64::from(u8::from(sigma != 0.0));
                let a = sigma.abs();
                if self.config.levant_order <= 1 {
                    let [l0, l1] = LEVANT_ORDER_1;
                    self.z[0] = z0 + t * (-l1 * l.sqrt() * a.sqrt() * sgn + z1);
                    self.z[1] = z1 + t * (-l0 * l * sgn);
                } else {
                    let [l0, l1, l2] = LEVANT_ORDER_2;
                    self.z[0] = z0 + t * (-l2 * l.cbrt() * a.powf(2.0 / 3.0) * sgn + z1);
                    self.z[1] = z1 + t * (-l1 * l.powf(2.0 / 3.0) * a.cbrt() * sgn + z2);
                    self.z[2] = z2 + t * (-l0 * l * sgn);
                }
            }
            RateEstimatorKind::Linear => {
                // x̂1' = x̂2 + 2ω(y − x̂1), x̂2' = ω²(y − x̂1): both poles at −ω.
                let w = self.config.linear_bandwidth_rad_s;
                self.z[0] = z0 + t * (z1 - 2.0 * w * sigma);
                self.z[1] = z1 + t * (-w * w * sigma);
            }
            RateEstimatorKind::Model => {
                // The same poles, with the law's expected acceleration as the input: what
                // the model explains needs no correction, so ω can stay low (little
                // quantisation noise passes) without the linear observer's lag.
                let w = self.config.model_bandwidth_rad_s;
                self.z[0] = z0 + t * (z1 - 2.0 * w * sigma);
                self.z[1] = z1 + t * (self.acceleration - w * w * sigma);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pendulum::{PendulumPlant, PlantSetup};

    fn track(kind: RateEstimatorKind, quantum: f64) -> f64 {
        let config = RateEstimateConfig {
            kind,
            ..RateEstimateConfig::default()
        };
        let mut e = RateEstimator::new(config, 1_000_000);
        let mut worst: f64 = 0.0;
        for k in 0..5000 {
            let t = k as f64 * 1e-3;
            let x = 0.1 * (std::f64::consts::PI * t).sin();
            let rate = 0.1 * std::f64::consts::PI * (std::f64::consts::PI * t).cos();
            let measured = if quantum > 0.0 {
                (x / quantum).round() * quantum
            } else {
                x
            };
            let (_, est) = e.observe(measured, f64::NAN, 1);
            if t > 1.0 {
                worst = worst.max((est - rate).abs());
            }
        }
        worst
    }

    #[test]
    fn both_estimators_follow_a_sine_and_stay_bounded_under_quantisation() {
        for kind in [RateEstimatorKind::Levant, RateEstimatorKind::Linear] {
            // The linear observer lags: about 2·π/ω rad of phase on the 0.31 rad/s rate.
            let exact = track(kind, 0.0);
            assert!(exact < 0.02, "{}: {exact}", kind.name());
            let quantised = track(kind, 2.0 * std::f64::consts::PI / 4096.0);
            assert!(
                quantised.is_finite() && quantised < 0.5,
                "{}: {quantised}",
                kind.name()
            );
        }
    }

    /// The worst rate error after 1 s on the angle 0.1·sin(πt), quantised to 4096 counts
    /// per revolution, with the observer's bandwidth `w`, the model-driven one given the
    /// true acceleration times `model_gain` (0: no model).
    fn track_model(kind: RateEstimatorKind, w: f64, model_gain: f64) -> f64 {
        let config = RateEstimateConfig {
            kind,
            linear_bandwidth_rad_s: w,
            model_bandwidth_rad_s: w,
            ..RateEstimateConfig::default()
        };
        let quantum = 2.0 * std::f64::consts::PI / 4096.0;
        let pi = std::f64::consts::PI;
        let mut e = RateEstimator::new(config, 1_000_000);
        let mut worst: f64 = 0.0;
        for k in 0..5000 {
            let t = k as f64 * 1e-3;
            let x = 0.1 * (pi * t).sin();
            let rate = 0.1 * pi * (pi * t).cos();
            let (_, est) = e.observe((x / quantum).round() * quantum, f64::NAN, 1);
            if t > 1.0 {
                worst = worst.max((est - rate).abs());
            }
            // The acceleration over the coming period, as the law's model would give it.
            let next = t + 0.5e-3;
            e.set_model_acceleration(-model_gain * 0.1 * pi * pi * (pi * next).sin());
        }
        worst
    }

    #[test]
    fn the_model_driven_observer_is_the_linear_one_without_a_model_and_lags_less_with_one() {
        for w in [20.0, 60.0, 150.0] {
            let linear = track_model(RateEstimatorKind::Linear, w, 1.0);
            assert_eq!(
                track_model(RateEstimatorKind::Model, w, 0.0),
                linear,
                "ω = {w}"
            );
            // Not finite: taken as no model.
            let mut a = RateEstimator::new(
                RateEstimateConfig {
                    kind: RateEstimatorKind::Model,
                    model_bandwidth_rad_s: w,
                    ..RateEstimateConfig::default()
                },
                1_000_000,
            );
            let mut b = a;
            a.set_model_acceleration(f64::NAN);
            for k in 0..10 {
                let y = 1e-3 * k as f64;
                assert_eq!(a.observe(y, 0.0, 1), b.observe(y, 0.0, 1));
            }
        }
        // At a low bandwidth the linear observer lags the rate; the model removes the lag,
        // and what is left is the quantisation it filters. A model 20 % off still helps.
        let linear = track_model(RateEstimatorKind::Linear, 20.0, 1.0);
        let exact = track_model(RateEstimatorKind::Model, 20.0, 1.0);
        let off = track_model(RateEstimatorKind::Model, 20.0, 0.8);
        assert!(exact < 0.25 * linear, "model {exact}, linear {linear}");
        assert!(off < 0.5 * linear, "model 20 % off {off}, linear {linear}");
    }

    /// The worst rate error after 1 s of the nominal observer of bandwidth `w` assuming
    /// `model` (with d̂ or not), on the plant process's pendulum (the paper's) tracking
    /// 0.1·sin(πt) under a feedback-linearising law on its true state, the angle
    /// quantised by `quantum` (0: exact); and the linear observer's at 150 rad/s on the
    /// same angle.
    fn track_nominal(
        w: f64,
        model: PendulumParams,
        nominal_disturbance: bool,
        quantum: f64,
    ) -> (f64, f64) {
        track_delayed(w, model, nominal_disturbance, quantum, 0, 0)
    }

    /// [`track_nominal`] with a plant that applies each command `plant_delay` ticks after
    /// it is sent, and an observer told `observer_delay`.
    fn track_delayed(
        w: f64,
        model: PendulumParams,
        nominal_disturbance: bool,
        quantum: f64,
        plant_delay: u32,
        observer_delay: u32,
    ) -> (f64, f64) {
        let paper = PendulumParams::default();
        let config = RateEstimateConfig {
            kind: RateEstimatorKind::Nominal,
            nominal_bandwidth_rad_s: w,
            nominal_model: model,
            nominal_disturbance,
            ..RateEstimateConfig::default()
        };
        let mut nominal = RateEstimator::new(config, 1_000_000).with_delay_ticks(observer_delay);
        let mut linear = RateEstimator::new(
            RateEstimateConfig {
                kind: RateEstimatorKind::Linear,
                ..RateEstimateConfig::default()
            },
            1_000_000,
        );
        let mut previous = 0.0;
        // The plant process's own pendulum, from 0.02 rad at rest.
        let setup = PlantSetup {
            initial_angle_rad: 0.02,
            ..PlantSetup::default()
        };
        let mut plant = PendulumPlant::new(&setup, 1_000_000, 0);
        let pi = std::f64::consts::PI;
        let (mut worst, mut worst_linear): (f64, f64) = (0.0, 0.0);
        for _ in 0..5000 {
            let sample = plant.sample();
            let (t, [x1, x2]) = (sample.t, sample.x);
            let y = if quantum > 0.0 {
                (x1 / quantum).round() * quantum
            } else {
                x1
            };
            let (_, rate) = nominal.observe(y, f64::NAN, 1);
            let (_, rate_linear) = linear.observe(y, f64::NAN, 1);
            if t > 1.0 {
                worst = worst.max((rate - x2).abs());
                worst_linear = worst_linear.max((rate_linear - x2).abs());
            }
            let (xd, xd_dot, xd_ddot) = (
                0.1 * (pi * t).sin(),
                0.1 * pi * (pi * t).cos(),
                -0.1 * pi * pi * (pi * t).sin(),
            );
            let (f, g) = paper.f_and_g(x1, x2);
            let u = (-f + xd_ddot + 40.0 * (xd_dot - x2) + 400.0 * (xd - x1)) / g;
            nominal.set_command(u);
            if plant_delay == 0 {
                plant.advance(u);
            } else {
                // The answer to the last tick (u = 0 at tick 0).
                plant.advance(previous);
                previous = u;
            }
        }
        (worst, worst_linear)
    }

    #[test]
    fn the_nominal_observer_is_exact_on_its_model_and_filters_quantisation_without_lag() {
        let quantum = 2.0 * std::f64::consts::PI / 4096.0;
        let paper = PendulumParams::default();
        let heavy = PendulumParams {
            cart_mass_kg: 2.0,
            ..paper
        };
        for d in [false, true] {
            // On its own model and an exact angle, the prediction is the plant's RK4 (to
            // rounding: the plant takes its later stages' sin and cos by angle addition):
            // the error decays at e^(−ωT) a tick.
            let (exact, _) = track_nominal(30.0, paper, d, 0.0);
            assert!(exact < 1e-9, "d̂ {d}: {exact}");
            // On the encoder's angle it passes far less of the quantisation than the
            // linear observer, with no lag to pay for it.
            let (quantised, linear) = track_nominal(30.0, paper, d, quantum);
            assert!(
                quantised < 0.25 * linear,
                "d̂ {d}: nominal {quantised}, linear {linear}"
            );
        }
        // A model that is wrong (twice the cart's mass). Without d̂ the correction takes
        // the difference with a bias of about 2·Δa/ω on the rate (Δa the model's error in
        // the acceleration), so a higher bandwidth follows the rate more closely; with d̂,
        // what the model gets wrong is estimated, and no bias lasts.
        let (slow, _) = track_nominal(30.0, heavy, false, quantum);
        let (fast, _) = track_nominal(100.0, heavy, false, quantum);
        assert!(slow.is_finite() && slow < 0.2, "ω = 30: {slow}");
        assert!(fast < 0.6 * slow, "ω = 100: {fast}, ω = 30: {slow}");
        let (estimated, _) = track_nominal(30.0, heavy, true, quantum);
        let (right, _) = track_nominal(30.0, paper, true, quantum);
        eprintln!("slow {slow} fast {fast} estimated {estimated} right {right}");
        assert!(
            estimated < 0.25 * slow,
            "with d̂ {estimated}, without {slow}"
        );
    }

    #[test]
    fn the_nominal_observer_predicts_with_the_command_the_plant_applies() {
        let paper = PendulumParams::default();
        // A plant that applies each answer a tick late (timing.delay-ticks = 1): told so,
        // the observer predicts with the command being applied and stays exact; not told,
        // it is a tick off and biased.
        let (told, _) = track_delayed(30.0, paper, false, 0.0, 1, 1);
        let (untold, _) = track_delayed(30.0, paper, false, 0.0, 1, 0);
        assert!(told < 1e-9, "{told}");
        assert!(untold > 1e-4, "{untold}");
    }

    #[test]
    fn the_nominal_observer_predicts_over_lost_ticks_and_ignores_a_non_finite_command() {
        let config = RateEstimateConfig {
            kind: RateEstimatorKind::Nominal,
            ..RateEstimateConfig::default()
        };
        let mut a = RateEstimator::new(config, 1_000_000);
        let mut b = a;
        a.observe(0.01, f64::NAN, 1);
        b.observe(0.01, f64::NAN, 1);
        a.set_command(2.0);
        b.set_command(2.0);
        b.set_command(f64::NAN);
        // Three periods at once predict three times with the command held, then correct
        // once: as if the two samples between had been the prediction itself.
        let mut c = a;
        let gap = a.observe(0.012, f64::NAN, 3);
        assert_eq!(gap, b.observe(0.012, f64::NAN, 3));
        for _ in 0..3 {
            c.predict();
        }
        let innovation = 0.012 - c.z[0];
        assert_eq!(gap.1, c.z[1] + c.gains[1] * innovation);
        // The first sample gives the angle and a rate of 0.
        let mut d = RateEstimator::new(config, 1_000_000);
        assert_eq!(d.observe(0.3, 5.0, 1), (0.3, 0.0));
    }

    #[test]
    fn measured_passes_the_rate_through() {
        let mut e = RateEstimator::new(RateEstimateConfig::default(), 1_000_000);
        assert_eq!(e.observe(0.1, 0.2, 1), (0.1, 0.2));
    }
}
