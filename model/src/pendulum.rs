//! The inverted pendulum (eqs. 29–31) on its cart as pure code: f, g, the cart's equation
//! of motion, classical RK4 over one tick with u held (zero-order hold), optional viscous
//! friction on the cart and at the pivot, disturbance and sensor-noise profiles, and the
//! actuation rule (delay and fallback). The plant process, the in-process run and the
//! tuner all use it.
//!
//! The state is x1 (the pole's angle, rad), x2 (its rate, rad/s), x3 (the cart's position
//! on its track, m) and x4 (the cart's velocity, m/s). With F = −u the force on the cart
//! (gymnasium's CartPole sign), (mc + m)·x4' = F + m·l·(x2²·sin x1 − x2'·cos x1) − bc·x4.
//! On a frictionless track x3 and x4 do not enter the angle's equations, so the angle is
//! computed exactly as for the paper's two-state plant.

use nalgebra::Vector2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use afsmc_common::time::tick_time_s;

/// The pendulum's physical parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct PendulumParams {
    /// g0, gravitational acceleration (m/s²).
    pub gravity_m_s2: f64,
    /// m, the pole's mass (kg).
    pub pole_mass_kg: f64,
    /// mc, the cart's mass (kg).
    pub cart_mass_kg: f64,
    /// l, half the pole's length (m).
    pub half_length_m: f64,
    /// bc, viscous friction of the cart on its track (N·s/m): a force −bc·x4. 0 (the
    /// paper's plant): none.
    #[serde(default)]
    pub cart_friction_n_s_m: f64,
    /// bp, viscous friction at the pivot (N·m·s/rad): a torque −bp·x2. 0: none.
    #[serde(default)]
    pub pivot_friction_n_m_s: f64,
}

impl Default for PendulumParams {
    fn default() -> Self {
        Self {
            gravity_m_s2: 9.8,
            pole_mass_kg: 0.1,
            cart_mass_kg: 1.0,
            half_length_m: 0.5,
            cart_friction_n_s_m: 0.0,
            pivot_friction_n_m_s: 0.0,
        }
    }
}

impl PendulumParams {
    /// f(x) and g(x) of eqs. (30)–(31) at angle x1 (rad) and rate x2 (rad/s).
    pub fn f_and_g(&self, x1: f64, x2: f64) -> (f64, f64) {
        let (sin, cos) = x1.sin_cos();
        self.f_and_g_of(sin, cos, x2)
    }

    /// [`PendulumParams::f_and_g`] from sin x1 and cos x1.
    #[inline(always)]
    fn f_and_g_of(&self, sin: f64, cos: f64, x2: f64) -> (f64, f64) {
        let total = self.cart_mass_kg + self.pole_mass_kg;
        let s = self.half_length_m * (4.0 / 3.0 - self.pole_mass_kg * cos * cos / total);
        let f = (self.gravity_m_s2 * sin
            - self.pole_mass_kg * self.half_length_m * x2 * x2 * cos * sin / total)
            / s;
        let g = (cos / total) / s;
        (f, g)
    }

    /// Whether either friction is set (without, the angle's equations are the paper's).
    #[inline(always)]
    pub fn has_friction(&self) -> bool {
        self.cart_friction_n_s_m != 0.0 || self.pivot_friction_n_m_s != 0.0
    }

    /// What the two frictions add to x2' at cos x1, x2 and x4 (0 without friction):
    /// (cos x1·bc·x4/(mc + m) − bp·x2/(m·l)) / S, with S = l·(4/3 − m·cos²x1/(mc + m)).
    #[inline(always)]
    fn friction_of(&self, cos: f64, x2: f64, x4: f64) -> f64 {
        let total = self.cart_mass_kg + self.pole_mass_kg;
        let s = self.half_length_m * (4.0 / 3.0 - self.pole_mass_kg * cos * cos / total);
        (cos * self.cart_friction_n_s_m * x4 / total
            - self.pivot_friction_n_m_s * x2 / (self.pole_mass_kg * self.half_length_m))
            / s
    }

    /// x4', the cart's acceleration, from sin x1, cos x1, x2, the pole's angular
    /// acceleration x2' (`a2`), x4 and u: (−u + m·l·(x2²·sin x1 − x2'·cos x1) − bc·x4)/(mc + m).
    #[inline(always)]
    pub fn cart_acceleration(&self, sin: f64, cos: f64, x2: f64, a2: f64, x4: f64, u: f64) -> f64 {
        let total = self.cart_mass_kg + self.pole_mass_kg;
        let ml = self.pole_mass_kg * self.half_length_m;
        (-u + ml * (x2 * x2 * sin - a2 * cos) - self.cart_friction_n_s_m * x4) / total
    }

    /// One classical RK4 step of h seconds from x = (x1, x2), with u and d held and the
    /// library's sin and cos at every stage. (The plant process takes its later stages'
    /// sin and cos by angle addition: the same to rounding, tested.)
    pub fn rk4_step(&self, [x1, x2]: [f64; 2], u: f64, d: f64, h: f64) -> [f64; 2] {
        let rate = |x1: f64, x2: f64| {
            let (f, g) = self.f_and_g(x1, x2);
            f + g * u + d
        };
        let (a1, a2) = (x2, rate(x1, x2));
        let (b1, b2) = (
            x2 + 0.5 * h * a2,
            rate(x1 + 0.5 * h * a1, x2 + 0.5 * h * a2),
        );
        let (c1, c2) = (
            x2 + 0.5 * h * b2,
            rate(x1 + 0.5 * h * b1, x2 + 0.5 * h * b2),
        );
        let (d1, d2) = (x2 + h * c2, rate(x1 + h * c1, x2 + h * c2));
        [
            x1 + h / 6.0 * (a1 + 2.0 * b1 + 2.0 * c1 + d1),
            x2 + h / 6.0 * (a2 + 2.0 * b2 + 2.0 * c2 + d2),
        ]
    }
}

/// d(t) acting on x2'.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(
    tag = "kind",
    rename_all = "kebab-case",
    rename_all_fields = "kebab-case",
    deny_unknown_fields
)]
pub enum DisturbanceConfig {
    #[default]
    None,
    /// d = amplitude·sin(ω·t).
    Sine {
        amplitude: f64,
        angular_frequency_rad_s: f64,
    },
    /// d = amplitude for t ≥ start-s.
    Step { amplitude: f64, start_s: f64 },
    /// Gaussian noise through a first-order low-pass: stationary deviation `std`, cut-off in Hz.
    Noise { std: f64, cutoff_hz: f64 },
}

/// Gaussian noise on the published state.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct SensorNoiseConfig {
    pub angle_std_rad: f64,
    pub rate_std_rad_s: f64,
}

/// What the plant's sensors measure (the configuration's `[plant.sensor]` table).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct SensorConfig {
    /// An angle encoder: the published x1 is a whole number of counts of 2π/counts-per-rev
    /// (after the sensor noise, if any); 0: the angle is not quantised.
    pub encoder_counts_per_rev: u32,
    /// The rate x2 is measured; false: x2 is published as NaN with RATE_NOT_MEASURED.
    pub rate_measured: bool,
    /// The cart's position x3 is measured (CART_POSITION_MEASURED); false: published as NaN.
    pub cart_position_measured: bool,
    /// The cart's velocity x4 is measured (CART_VELOCITY_MEASURED); false: published as
    /// NaN, and a controller that needs it estimates it from x3.
    pub cart_velocity_measured: bool,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            encoder_counts_per_rev: 0,
            rate_measured: true,
            cart_position_measured: true,
            cart_velocity_measured: true,
        }
    }
}

impl SensorConfig {
    /// The plant bits every published state carries (RATE_NOT_MEASURED, and which of the
    /// cart's x3 and x4 are measured).
    pub fn state_flags(&self) -> u32 {
        use afsmc_common::flags;
        let mut bits = 0;
        if !self.rate_measured {
            bits |= flags::RATE_NOT_MEASURED;
        }
        if self.cart_position_measured {
            bits |= flags::CART_POSITION_MEASURED;
        }
        if self.cart_velocity_measured {
            bits |= flags::CART_VELOCITY_MEASURED;
        }
        bits
    }

    /// x1 as the encoder reads it.
    pub fn quantise(&self, x1: f64) -> f64 {
        if self.encoder_counts_per_rev == 0 {
            return x1;
        }
        let count = 2.0 * std::f64::consts::PI / f64::from(self.encoder_counts_per_rev);
        (x1 / count).round() * count
    }
}

/// The plant's action when the control due for a tick is missing or not finite.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FallbackPolicy {
    /// Hold the last applied u.
    Hold,
    /// Apply u = 0.
    Zero,
}

/// Everything the simulated pendulum needs to start: its parameters, x(0), the integrator
/// and the disturbance and sensor models. The configuration's `[plant]` table maps onto it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantSetup {
    pub model: PendulumParams,
    /// x1(0) (rad) and x2(0) (rad/s).
    pub initial_angle_rad: f64,
    pub initial_rate_rad_s: f64,
    /// x3(0) (m) and x4(0) (m/s).
    pub initial_cart_position_m: f64,
    pub initial_cart_velocity_m_s: f64,
    /// The cart's track runs over ±this (m) around 0: the run ends when |x3| passes it.
    /// 0: unlimited (the paper's plant).
    pub track_half_length_m: f64,
    /// RK4 steps per tick.
    pub rk4_substeps: u32,
    pub disturbance: DisturbanceConfig,
    pub sensor_noise: SensorNoiseConfig,
    pub sensor: SensorConfig,
}

impl Default for PlantSetup {
    /// The paper's run: x(0) = [π/60, 0], one RK4 step per tick, no disturbance or noise.
    fn default() -> Self {
        Self {
            model: PendulumParams::default(),
            initial_angle_rad: std::f64::consts::PI / 60.0,
            initial_rate_rad_s: 0.0,
            initial_cart_position_m: 0.0,
            initial_cart_velocity_m_s: 0.0,
            track_half_length_m: 0.0,
            rk4_substeps: 1,
            disturbance: DisturbanceConfig::None,
            sensor_noise: SensorNoiseConfig::default(),
            sensor: SensorConfig::default(),
        }
    }
}

/// d(t) acting on x2' (rad/s²).
#[derive(Clone, Debug)]
pub struct Disturbance {
    config: DisturbanceConfig,
    rng: ChaCha8Rng,
    /// Band-limited noise: the filtered value held over the current tick.
    noise: f64,
    noise_pole: f64,
}

impl Disturbance {
    fn new(config: DisturbanceConfig, period_ns: u64, seed: u64) -> Self {
        let period_s = period_ns as f64 / 1e9;
        let noise_pole = match config {
            DisturbanceConfig::Noise { cutoff_hz, .. } => {
                (-2.0 * std::f64::consts::PI * cutoff_hz * period_s).exp()
            }
            _ => 0.0,
        };
        Self {
            config,
            rng: ChaCha8Rng::seed_from_u64(seed).tap_stream(1),
            noise: 0.0,
            noise_pole,
        }
    }

    /// Draws the next tick's noise value (first-order low-pass of white noise, scaled so
    /// its stationary standard deviation is `std`). Called once per tick.
    fn next_tick(&mut self) {
        if let DisturbanceConfig::Noise { std, .. } = self.config {
            let w: f64 = StandardNormal.sample(&mut self.rng);
            let a = self.noise_pole;
            self.noise = a * self.noise + (1.0 - a * a).sqrt() * std * w;
        }
    }

    /// d at time t (s) within the current tick.
    pub fn at(&self, t: f64) -> f64 {
        match self.config {
            DisturbanceConfig::None => 0.0,
            DisturbanceConfig::Sine {
                amplitude,
                angular_frequency_rad_s,
            } => amplitude * (angular_frequency_rad_s * t).sin(),
            DisturbanceConfig::Step { amplitude, start_s } => {
                if t >= start_s {
                    amplitude
                } else {
                    0.0
                }
            }
            DisturbanceConfig::Noise { .. } => self.noise,
        }
    }
}

trait TapStream {
    fn tap_stream(self, stream: u64) -> Self;
}
impl TapStream for ChaCha8Rng {
    fn tap_stream(mut self, stream: u64) -> Self {
        self.set_stream(stream);
        self
    }
}

/// Gaussian noise added to the published state, seeded.
#[derive(Clone, Debug)]
struct SensorNoise {
    config: SensorNoiseConfig,
    rng: ChaCha8Rng,
}

impl SensorNoise {
    fn measure(&mut self, x: &Vector2<f64>) -> Vector2<f64> {
        if self.config.angle_std_rad == 0.0 && self.config.rate_std_rad_s == 0.0 {
            return *x;
        }
        let n1: f64 = StandardNormal.sample(&mut self.rng);
        let n2: f64 = StandardNormal.sample(&mut self.rng);
        Vector2::new(
            x[0] + self.config.angle_std_rad * n1,
            x[1] + self.config.rate_std_rad_s * n2,
        )
    }
}

/// What the plant knows at tick k, before it integrates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantSample {
    /// Tick index.
    pub k: u64,
    /// t_k = k·T (s), from the integer k.
    pub t: f64,
    /// The true state [x1 (rad), x2 (rad/s)].
    pub x: [f64; 2],
    /// The state as published (with sensor noise and the encoder where configured; x2
    /// NaN where the rate is not measured).
    pub measured: [f64; 2],
    /// The cart's true state [x3 (m), x4 (m/s)].
    pub cart: [f64; 2],
    /// The cart's state as published (NaN where not measured).
    pub cart_measured: [f64; 2],
    /// The plant bits of the published state (RATE_NOT_MEASURED, CART_*_MEASURED).
    pub state_flags: u32,
    /// f(x) and g(x) of the true state with the plant's own parameters.
    pub f: f64,
    pub g: f64,
    /// d(t_k).
    pub d: f64,
}

impl PlantSample {
    /// The sample as the controller receives it: the published angle, rate and cart.
    pub fn sensed(&self) -> crate::tick::Sensed {
        crate::tick::Sensed {
            x1: self.measured[0],
            x2: self.measured[1],
            x3: self.cart_measured[0],
            x4: self.cart_measured[1],
        }
    }
}

/// The simulated pendulum, stepped one tick at a time.
#[derive(Clone, Debug)]
pub struct PendulumPlant {
    params: PendulumParams,
    x: Vector2<f64>,
    /// The cart: [x3 (m), x4 (m/s)].
    cart: [f64; 2],
    k: u64,
    period_ns: u64,
    substeps: u32,
    disturbance: Disturbance,
    sensor: SensorNoise,
    sensor_model: SensorConfig,
    /// sin x1, cos x1, f(x), g(x) and d(t) of the current tick, as the last sample
    /// computed them: the first RK4 stage of the next advance needs the same values.
    sampled: Option<Sampled>,
}

impl PendulumPlant {
    /// A plant at x(0) of `config`, ticking at `period_ns`; `seed` drives every random draw.
    pub fn new(config: &PlantSetup, period_ns: u64, seed: u64) -> Self {
        Self {
            params: config.model,
            x: Vector2::new(config.initial_angle_rad, config.initial_rate_rad_s),
            cart: [
                config.initial_cart_position_m,
                config.initial_cart_velocity_m_s,
            ],
            k: 0,
            period_ns,
            substeps: config.rk4_substeps,
            disturbance: Disturbance::new(config.disturbance, period_ns, seed),
            sensor: SensorNoise {
                config: config.sensor_noise,
                rng: ChaCha8Rng::seed_from_u64(seed).tap_stream(2),
            },
            sensor_model: config.sensor,
            sampled: None,
        }
    }

    /// The current tick index.
    pub fn tick(&self) -> u64 {
        self.k
    }

    /// The sample of the current tick. Draws the tick's random values: call once per tick.
    pub fn sample(&mut self) -> PlantSample {
        let t = tick_time_s(self.k, self.period_ns);
        self.disturbance.next_tick();
        let measured = self.sensor.measure(&self.x);
        let (sin, cos) = self.x[0].sin_cos();
        let (mut f, g) = self.params.f_and_g_of(sin, cos, self.x[1]);
        if self.params.has_friction() {
            f += self.params.friction_of(cos, self.x[1], self.cart[1]);
        }
        let d = self.disturbance.at(t);
        self.sampled = Some(Sampled { sin, cos, f, g, d });
        PlantSample {
            k: self.k,
            t,
            x: [self.x[0], self.x[1]],
            measured: [
                self.sensor_model.quantise(measured[0]),
                if self.sensor_model.rate_measured {
                    measured[1]
                } else {
                    f64::NAN
                },
            ],
            cart: self.cart,
            cart_measured: [
                if self.sensor_model.cart_position_measured {
                    self.cart[0]
                } else {
                    f64::NAN
                },
                if self.sensor_model.cart_velocity_measured {
                    self.cart[1]
                } else {
                    f64::NAN
                },
            ],
            state_flags: self.sensor_model.state_flags(),
            f,
            g,
            d,
        }
    }

    /// The cart's true state [x3 (m), x4 (m/s)] now.
    pub fn cart(&self) -> [f64; 2] {
        self.cart
    }

    /// Integrates over [kT, (k+1)T] with `u` held, by classical RK4 in `substeps` steps.
    /// The cart's x3 and x4 are integrated in the same stages, from the same sin, cos and
    /// x2'; the angle's operations are the two-state plant's, unchanged, when there is no
    /// friction.
    pub fn advance(&mut self, u: f64) {
        let t0 = tick_time_s(self.k, self.period_ns);
        let h = self.period_ns as f64 / 1e9 / f64::from(self.substeps);
        let p = &self.params;
        let friction = p.has_friction();
        let d = &self.disturbance;
        let mut x = self.x;
        let [mut x3, mut x4] = self.cart;
        // The sample's sin x1, cos x1, f, g and d are those of this x and t0: the first
        // stage re-uses them.
        let mut first = self.sampled.take();
        for i in 0..self.substeps {
            let t = t0 + f64::from(i) * h;
            let (sin, cos, k1) = match first.take() {
                Some(s) => (s.sin, s.cos, Vector2::new(x[1], s.f + s.g * u + s.d)),
                None => {
                    let (sin, cos) = x[0].sin_cos();
                    let (mut f, g) = p.f_and_g_of(sin, cos, x[1]);
                    if friction {
                        f += p.friction_of(cos, x[1], x4);
                    }
                    (sin, cos, Vector2::new(x[1], f + g * u + d.at(t)))
                }
            };
            let c1 = p.cart_acceleration(sin, cos, x[1], k1[1], x4, u);
            // The later stages' angles are within a few mrad of x1: their sine and cosine
            // by angle addition from x1's (one library sin_cos a step, not four). Each
            // stage gives the angle's derivative and the cart's acceleration.
            let rate = |xs: Vector2<f64>, v: f64, d: f64| {
                let (sin_s, cos_s) = sin_cos_near(sin, cos, x[0], xs[0]);
                let (mut f, g) = p.f_and_g_of(sin_s, cos_s, xs[1]);
                if friction {
                    f += p.friction_of(cos_s, xs[1], v);
                }
                let a2 = f + g * u + d;
                (
                    Vector2::new(xs[1], a2),
                    p.cart_acceleration(sin_s, cos_s, xs[1], a2, v, u),
                )
            };
            let d_mid = d.at(t + h / 2.0);
            let v2 = x4 + c1 * (h / 2.0);
            let (k2, c2) = rate(x + k1 * (h / 2.0), v2, d_mid);
            let v3 = x4 + c2 * (h / 2.0);
            let (k3, c3) = rate(x + k2 * (h / 2.0), v3, d_mid);
            let v4 = x4 + c3 * h;
            let (k4, c4) = rate(x + k3 * h, v4, d.at(t + h));
            x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
            x3 += (x4 + v2 * 2.0 + v3 * 2.0 + v4) * (h / 6.0);
            x4 += (c1 + c2 * 2.0 + c3 * 2.0 + c4) * (h / 6.0);
        }
        self.x = x;
        self.cart = [x3, x4];
        self.k += 1;
    }
}

/// The largest |δ| for which [`sin_cos_near`] takes sin and cos of a + δ from those of
/// a: 1/64 rad, a rate of 31 rad/s over half a 1 ms step.
const NEAR_MAX_RAD: f64 = 1.0 / 64.0;

/// sin and cos of `at` from sin a and cos a (`sin_a`, `cos_a`, `a`), for |at − a| ≤
/// [`NEAR_MAX_RAD`]: by the angle-addition formulas, with sin δ and cos δ − 1 from their
/// Taylor series to δ⁷ and δ⁸ (the remainders are below 1e-20 of them), so within an ulp
/// or two of the library's sin and cos of `at` (tested). Farther, the library's.
#[inline(always)]
fn sin_cos_near(sin_a: f64, cos_a: f64, a: f64, at: f64) -> (f64, f64) {
    let delta = at - a;
    if !(delta.abs() <= NEAR_MAX_RAD) {
        return at.sin_cos();
    }
    let d2 = delta * delta;
    let sin_d =
        delta * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0) * (1.0 - d2 * (1.0 / 42.0))));
    let cos_d_minus_1 = -d2
        * 0.5
        * (1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0) * (1.0 - d2 * (1.0 / 56.0))));
    (
        sin_a + (sin_a * cos_d_minus_1 + cos_a * sin_d),
        cos_a + (cos_a * cos_d_minus_1 - sin_a * sin_d),
    )
}

/// What a sample computed of the current x that the next advance's first stage needs.
#[derive(Clone, Copy, Debug)]
struct Sampled {
    sin: f64,
    cos: f64,
    f: f64,
    g: f64,
    d: f64,
}

/// Decides the u the plant integrates at each tick: the actuation delay (`timing.delay-ticks`) and the fallback for a control that is missing or not finite.
#[derive(Clone, Copy, Debug)]
pub struct Actuation {
    delay_ticks: u32,
    fallback: FallbackPolicy,
    last_applied: f64,
    /// With one tick of delay: the answer to the previous tick, if it came.
    pending: Option<f64>,
}

/// Result of [`Actuation::apply`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Applied {
    /// The u integrated over this tick.
    pub u: f64,
    /// The control due for this tick was missing: the fallback was applied.
    pub missed: bool,
    /// The control due was not finite: refused, the fallback was applied.
    pub refused: bool,
}

impl Actuation {
    pub fn new(delay_ticks: u32, fallback: FallbackPolicy) -> Self {
        Self {
            delay_ticks,
            fallback,
            last_applied: 0.0,
            pending: None,
        }
    }

    fn fallback_u(&self) -> f64 {
        match self.fallback {
            FallbackPolicy::Hold => self.last_applied,
            FallbackPolicy::Zero => 0.0,
        }
    }

    /// The u to apply at tick `k` given the control answering seq `k` (`None` if none came).
    pub fn apply(&mut self, k: u64, answer: Option<f64>) -> Applied {
        let due = if self.delay_ticks == 0 {
            answer
        } else {
            let due = if k == 0 { Some(0.0) } else { self.pending };
            self.pending = answer;
            due
        };
        self.apply_due(due)
    }

    /// The u to apply given the control due now (the answer to tick k − delay-ticks), for a
    /// plant that collects the delayed answer itself.
    pub fn apply_due(&mut self, due: Option<f64>) -> Applied {
        let applied = match due {
            Some(u) if u.is_finite() => Applied {
                u,
                missed: false,
                refused: false,
            },
            Some(_) => Applied {
                u: self.fallback_u(),
                missed: false,
                refused: true,
            },
            None => Applied {
                u: self.fallback_u(),
                missed: true,
                refused: false,
            },
        };
        self.last_applied = applied.u;
        applied
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn f_and_g_at_known_states() {
        let p = PendulumParams::default();
        // Upright at rest: f = 0, g = (1/1.1) / (0.5·(4/3 − 0.1/1.1)).
        let (f, g) = p.f_and_g(0.0, 0.0);
        assert_eq!(f, 0.0);
        let s = 0.5 * (4.0 / 3.0 - 0.1 / 1.1);
        assert!((g - (1.0 / 1.1) / s).abs() < 1e-15);
        // x1 = π/6, x2 = 1: by hand.
        let (sin, cos) = ((PI / 6.0).sin(), (PI / 6.0).cos());
        let s = 0.5 * (4.0 / 3.0 - 0.1 * cos * cos / 1.1);
        let f_hand = (9.8 * sin - 0.1 * 0.5 * cos * sin / 1.1) / s;
        let (f, g) = p.f_and_g(PI / 6.0, 1.0);
        assert!((f - f_hand).abs() < 1e-12);
        assert!((g - cos / 1.1 / s).abs() < 1e-15);
        // Numbers by hand: S = 0.5·(4/3 − 0.075/1.1) = 0.632576,
        // f = (4.9 − 0.019682)/S = 7.7150, g = 0.866025/1.1/S = 1.2446.
        assert!((f - 7.7150).abs() < 1e-4, "{f}");
        assert!((g - 1.2446).abs() < 1e-4, "{g}");
    }

    #[test]
    fn rk4_of_free_fall_matches_a_fine_integration() {
        let config = PlantSetup::default();
        let mut coarse = PendulumPlant::new(&config, 1_000_000, 1);
        let mut fine_cfg = config;
        fine_cfg.rk4_substeps = 50;
        let mut fine = PendulumPlant::new(&fine_cfg, 1_000_000, 1);
        for _ in 0..300 {
            coarse.sample();
            fine.sample();
            coarse.advance(0.0);
            fine.advance(0.0);
        }
        assert!((coarse.x[0] - fine.x[0]).abs() < 1e-10);
        // It falls away from upright.
        assert!(coarse.x[0] > config.initial_angle_rad);
    }

    /// Angle addition against the library, over angles a pendulum has and every shift
    /// it takes (and beyond, where the library answers): within 2 ulp of the larger of the
    /// value and the shift for the sine, 2 ulp of 1 for the cosine.
    #[test]
    fn sin_cos_near_is_within_two_ulp_of_the_library() {
        let mut worst = (0.0f64, 0.0f64);
        for i in -400..=400 {
            let a = f64::from(i) * (PI / 400.0) + 1e-3;
            let (sin_a, cos_a) = a.sin_cos();
            for j in -300..=300 {
                let delta = f64::from(j) * (NEAR_MAX_RAD / 250.0) * 1.000_1;
                let at = a + delta;
                let (sin, cos) = sin_cos_near(sin_a, cos_a, a, at);
                let (sin_lib, cos_lib) = at.sin_cos();
                let sin_ulp =
                    (sin - sin_lib).abs() / (f64::EPSILON * sin_lib.abs().max((at - a).abs()));
                let cos_ulp = (cos - cos_lib).abs() / f64::EPSILON;
                worst = (worst.0.max(sin_ulp), worst.1.max(cos_ulp));
                assert!(
                    sin_ulp <= 2.0 && cos_ulp <= 2.0,
                    "a = {a}, δ = {delta}: {sin_ulp} / {cos_ulp} ulp"
                );
            }
        }
        assert!(
            worst.0 > 0.0,
            "some shift rounds differently from the library: {worst:?}"
        );
    }

    /// The integrator with angle addition against the same RK4 with the library's sin and
    /// cos at every stage, each held up by a PD law with a swinging term for 20 s: the
    /// angle within 1e-16 rad on every tick (measured: 6.9e-18 at most; one ulp on f and
    /// g moves a closed loop's angle by about 1.4e-17).
    #[test]
    fn angle_addition_keeps_the_rk4_of_the_library_to_rounding() {
        let config = PlantSetup {
            initial_angle_rad: 0.3,
            ..PlantSetup::default()
        };
        let mut plant = PendulumPlant::new(&config, 1_000_000, 1);
        let p = config.model;
        let h = 1e-3;
        let mut x = [0.3, 0.0];
        let mut largest = 0.0f64;
        for k in 0..20_000 {
            let law = |x: [f64; 2]| 5.0 * (k as f64 * 0.003).sin() - 100.0 * x[0] - 20.0 * x[1];
            plant.sample();
            plant.advance(law([plant.x[0], plant.x[1]]));
            x = p.rk4_step(x, law(x), 0.0, h);
            largest = largest.max((plant.x[0] - x[0]).abs());
            assert!(
                largest <= 1e-16,
                "tick {k}: {} against {}",
                plant.x[0],
                x[0]
            );
        }
        assert!(largest > 0.0, "no tick differs: the test compares nothing");
    }

    /// The first RK4 stage re-uses the sample's f and g: the same trajectory, bit for bit,
    /// as one that computes them again (an advance without a sample).
    #[test]
    fn reusing_the_sampled_f_and_g_changes_no_bit() {
        let config = PlantSetup {
            disturbance: DisturbanceConfig::Sine {
                amplitude: 0.5,
                angular_frequency_rad_s: 1.0,
            },
            rk4_substeps: 2,
            ..PlantSetup::default()
        };
        let mut sampled = PendulumPlant::new(&config, 1_000_000, 1);
        let mut unsampled = PendulumPlant::new(&config, 1_000_000, 1);
        for k in 0..2000 {
            let u = (k as f64 * 0.01).sin();
            sampled.sample();
            sampled.advance(u);
            unsampled.advance(u);
            assert_eq!(sampled.x[0].to_bits(), unsampled.x[0].to_bits(), "tick {k}");
            assert_eq!(sampled.x[1].to_bits(), unsampled.x[1].to_bits(), "tick {k}");
        }
    }

    /// The cart's RK4 against 50 substeps, the pole swinging and the cart pushed: its
    /// position is the integral of its velocity, and with friction the cart's velocity
    /// decays while the angle's equations are the paper's without it.
    #[test]
    fn the_cart_integrates_with_the_pole_and_friction_slows_it() {
        let config = PlantSetup {
            initial_angle_rad: 0.2,
            initial_cart_velocity_m_s: 0.5,
            ..PlantSetup::default()
        };
        let mut fine_cfg = config;
        fine_cfg.rk4_substeps = 50;
        let (mut coarse, mut fine) = (
            PendulumPlant::new(&config, 1_000_000, 1),
            PendulumPlant::new(&fine_cfg, 1_000_000, 1),
        );
        for k in 0..500 {
            let u = (k as f64 * 0.01).sin();
            coarse.sample();
            fine.sample();
            coarse.advance(u);
            fine.advance(u);
        }
        let (c, f) = (coarse.cart(), fine.cart());
        assert!(
            (c[0] - f[0]).abs() < 1e-9 && (c[1] - f[1]).abs() < 1e-9,
            "{c:?} {f:?}"
        );
        // Free cart, pole hanging still at 0: x4 stays, x3 moves at x4 (0.5 m/s for 1 s).
        let still = PlantSetup {
            initial_angle_rad: 0.0,
            initial_cart_velocity_m_s: 0.5,
            ..PlantSetup::default()
        };
        let mut free = PendulumPlant::new(&still, 1_000_000, 1);
        let mut rubbing = PendulumPlant::new(
            &PlantSetup {
                model: PendulumParams {
                    cart_friction_n_s_m: 1.0,
                    ..PendulumParams::default()
                },
                ..still
            },
            1_000_000,
            1,
        );
        for _ in 0..1000 {
            free.sample();
            free.advance(0.0);
            rubbing.sample();
            rubbing.advance(0.0);
        }
        assert!((free.cart()[0] - 0.5).abs() < 1e-12, "{:?}", free.cart());
        assert_eq!(free.cart()[1], 0.5);
        assert!(rubbing.cart()[1] < 0.3, "{:?}", rubbing.cart());
    }

    #[test]
    fn delay_zero_applies_this_ticks_answer_and_falls_back_on_a_miss() {
        let mut a = Actuation::new(0, FallbackPolicy::Hold);
        assert_eq!(a.apply(0, Some(1.5)).u, 1.5);
        let miss = a.apply(1, None);
        assert!(miss.missed);
        assert_eq!(miss.u, 1.5);
        let refused = a.apply(2, Some(f64::NAN));
        assert!(refused.refused);
        assert_eq!(refused.u, 1.5);
        let mut z = Actuation::new(0, FallbackPolicy::Zero);
        z.apply(0, Some(2.0));
        assert_eq!(z.apply(1, None).u, 0.0);
    }

    #[test]
    fn delay_one_applies_the_previous_answer_and_zero_first() {
        let mut a = Actuation::new(1, FallbackPolicy::Hold);
        assert_eq!(a.apply(0, Some(1.0)).u, 0.0);
        assert_eq!(a.apply(1, Some(2.0)).u, 1.0);
        assert_eq!(a.apply(2, None).u, 2.0);
        let late = a.apply(3, Some(4.0));
        assert!(late.missed);
        assert_eq!(late.u, 2.0);
        assert_eq!(a.apply(4, Some(5.0)).u, 4.0);
    }

    #[test]
    fn seeded_noise_is_reproducible() {
        let config = PlantSetup {
            sensor_noise: SensorNoiseConfig {
                angle_std_rad: 1e-4,
                rate_std_rad_s: 1e-4,
            },
            disturbance: DisturbanceConfig::Noise {
                std: 0.5,
                cutoff_hz: 20.0,
            },
            ..PlantSetup::default()
        };
        let run = |seed| {
            let mut p = PendulumPlant::new(&config, 1_000_000, seed);
            (0..10)
                .map(|_| {
                    let s = p.sample();
                    p.advance(0.0);
                    (s.measured, s.d)
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(run(1), run(1));
        assert_ne!(run(1), run(2));
        let first = run(1)[0];
        assert_ne!(first.0[0], config.initial_angle_rad);
    }
}
