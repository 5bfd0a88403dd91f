//! The cart's outer loop: it keeps the cart on its track by shifting the angle's
//! reference, with the paper's AFSMC (or a baseline SMC) left as the inner loop on the
//! angle. Two established schemes, from one set of gains (docs/control-problem.md, "The
//! cart on its track"):
//!
//! - `cascade`: the angle the cart needs, θc = −(kp·(x3 − x3d) + kd·x4)/g0 (holding the
//!   pole at θ takes a cart acceleration of about g0·θ), through a critically damped
//!   second-order filter of bandwidth ωf, whose state gives the shift and its first two
//!   derivatives exactly, for the inner law's ė and xd'';
//! - `decoupled`: Lo and Kuo's decoupled sliding surface (IEEE Transactions on Fuzzy
//!   Systems, 1998): the intermediate variable z = −zu·sat((c·(x3 − x3d) + x4)/Φ) shifts
//!   the angle's target directly, its derivatives taken as zero; with c = kp/kd and
//!   zu/Φ = kd/g0 it is the same law as the cascade's, unfiltered.
//!
//! Both bound the shift to ±max-angle-shift-rad. Where the plant measures x3 but not x4,
//! x4 is estimated from x3 by a second-order observer driven by the cart acceleration the
//! lean implies (g0·x1). The soft limit (`limits.cart-position-m`) latches the guard: the
//! angle's own reference is set aside and the cart's target becomes the centre, until the
//! cart is back within half the soft limit.

use serde::{Deserialize, Serialize};

use crate::reference::{Reference, ReferencePoint};

/// Which outer loop keeps the cart on its track.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum CartLoopKind {
    /// No outer loop: the law sees only the angle (the paper's controller).
    #[default]
    None,
    /// An outer loop on x3 and x4 sets the angle's reference through a filter.
    Cascade,
    /// Lo and Kuo's decoupled sliding surface: z shifts the angle's target.
    Decoupled,
}

/// The configuration's `[controller.cart]` table.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct CartLoopConfig {
    pub kind: CartLoopKind,
    /// kp (1/s²): the cart's position error to the acceleration it asks for.
    pub position_gain: f64,
    /// kd (1/s): the cart's velocity to the acceleration it asks for.
    pub velocity_gain: f64,
    /// ωf (rad/s), `cascade` only: the bandwidth of the filter that turns the angle the
    /// cart needs into the inner loop's reference.
    pub filter_rad_s: f64,
    /// |shift of the angle's reference| at most this (rad).
    pub max_angle_shift_rad: f64,
    /// The bandwidth (rad/s) of the observer that estimates x4 from x3 where the plant
    /// does not measure x4.
    pub velocity_estimate_rad_s: f64,
    /// g0 (m/s²) of the lean-to-acceleration relation.
    pub gravity_m_s2: f64,
    /// l (m), the pole's half-length as the loop assumes it: for the cart's motion that
    /// the angle's reference itself needs (the feed-forward).
    pub pole_half_length_m: f64,
    /// Drive a plant whose track is finite (`plant.track-half-length-m` > 0) with
    /// `kind = "none"`: a law that ignores the cart. Refused otherwise.
    pub allow_cart_blind: bool,
}

impl Default for CartLoopConfig {
    fn default() -> Self {
        Self {
            kind: CartLoopKind::None,
            position_gain: 1.0,
            velocity_gain: 1.5,
            filter_rad_s: 6.0,
            max_angle_shift_rad: 0.15,
            velocity_estimate_rad_s: 30.0,
            gravity_m_s2: 9.8,
            pole_half_length_m: 0.5,
            allow_cart_blind: false,
        }
    }
}

/// The cart's target x3d(t): the centre, or a square wave ±amplitude (the first half
/// period at +amplitude).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct CartReference {
    /// The square wave's amplitude (m); 0: the centre.
    pub square_amplitude_m: f64,
    /// The square wave's frequency (Hz).
    pub square_frequency_hz: f64,
}

impl CartReference {
    /// x3d at t (s).
    pub fn at(&self, t: f64) -> f64 {
        if self.square_amplitude_m == 0.0 || self.square_frequency_hz <= 0.0 {
            return 0.0;
        }
        let phase = (t * self.square_frequency_hz).fract();
        if phase < 0.5 {
            self.square_amplitude_m
        } else {
            -self.square_amplitude_m
        }
    }
}

/// What the outer loop gives the law at one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CartCommand {
    /// The shift of the angle's reference, with its first two derivatives.
    pub shift: ReferencePoint,
    /// The guard is on: the law drops its own angle reference (only the shift remains).
    pub guard: bool,
    /// x3d, the cart's target (m).
    pub target_m: f64,
    /// x3 as measured (m).
    pub position_m: f64,
    /// x4 as used: measured, or estimated from x3 (m/s).
    pub velocity_m_s: f64,
}

/// The outer loop's state: the filter, the velocity observer and the guard.
#[derive(Clone, Debug)]
pub struct CartLoop {
    config: CartLoopConfig,
    reference: CartReference,
    /// The angle's own reference, whose cart motion the loop lets through.
    angle: Reference,
    /// |x3| beyond this latches the guard (∞: no soft limit).
    soft_limit_m: f64,
    period_s: f64,
    /// The filter's output and its rate (`cascade`).
    filtered: [f64; 2],
    /// The velocity observer's x̂3 and x̂4; `None` until its first sample.
    observer: Option<[f64; 2]>,
    guard: bool,
}

impl CartLoop {
    /// An outer loop of `config` with the cart's target `reference`, the soft limit
    /// `soft_limit_m` (0: none), ticking at `period_ns`.
    pub fn new(
        config: CartLoopConfig,
        reference: CartReference,
        soft_limit_m: f64,
        period_ns: u64,
    ) -> Self {
        Self {
            config,
            reference,
            angle: Reference {
                amplitude_rad: 0.0,
                ..Reference::default()
            },
            soft_limit_m: if soft_limit_m > 0.0 {
                soft_limit_m
            } else {
                f64::INFINITY
            },
            period_s: period_ns as f64 / 1e9,
            filtered: [0.0, 0.0],
            observer: None,
            guard: false,
        }
    }

    /// Whether the loop acts at all: an outer loop is configured, or a soft limit is set
    /// (whose guard uses the gains even with `kind = "none"`).
    pub fn is_active(&self) -> bool {
        self.config.kind != CartLoopKind::None || self.soft_limit_m.is_finite()
    }

    pub fn config(&self) -> &CartLoopConfig {
        &self.config
    }

    /// New gains and target from the next tick on (a live change); the filter, the
    /// observer and the guard are kept.
    pub fn set(&mut self, config: CartLoopConfig, reference: CartReference) {
        self.config = config;
        self.reference = reference;
    }

    /// The angle's reference the law follows: the cart's motion it needs is let through.
    pub fn set_angle_reference(&mut self, angle: Reference) {
        self.angle = angle;
    }

    /// The cart's position and velocity that holding the pole at the angle's reference
    /// A·sin(ωt) takes, periodic part: x3'' ≈ g0·x1 − (4l/3)·x1'' gives
    /// x3 = −K·A·sin(ωt)/ω², x4 = −K·A·cos(ωt)/ω with K = g0 + (4l/3)·ω². (0, 0) for a
    /// constant reference.
    fn feed_forward(&self, t: f64) -> (f64, f64) {
        let (a, w) = (self.angle.amplitude_rad, self.angle.angular_frequency_rad_s);
        if a == 0.0 || w <= 0.0 {
            return (0.0, 0.0);
        }
        let k = self.config.gravity_m_s2 + 4.0 / 3.0 * self.config.pole_half_length_m * w * w;
        let (sin, cos) = (w * t).sin_cos();
        (-k * a * sin / (w * w), -k * a * cos / w)
    }

    /// Starts afresh (a restarted plant).
    pub fn reset(&mut self) {
        self.filtered = [0.0, 0.0];
        self.observer = None;
        self.guard = false;
    }

    /// The command at t (s) for the cart at x3 (m) with velocity x4 (m/s; NaN where not
    /// measured) and the pole at x1 (rad); `None` where the loop does not act or x3 is not
    /// known (then the law sees the angle alone). Advances the filter and the observer by
    /// one period.
    pub fn step(&mut self, t: f64, x1: f64, x3: f64, x4: f64) -> Option<CartCommand> {
        if !self.is_active() || !x3.is_finite() {
            return None;
        }
        let c = self.config;
        let period = self.period_s;
        let velocity = if x4.is_finite() {
            x4
        } else {
            self.estimate_velocity(x1, x3)
        };
        if x3.abs() > self.soft_limit_m {
            self.guard = true;
        } else if self.guard && x3.abs() < 0.5 * self.soft_limit_m {
            self.guard = false;
        }
        // The target, and the cart motion the angle's reference takes (none while the
        // guard sets that reference aside).
        let (target, (swing, swing_rate)) = if self.guard {
            (0.0, (0.0, 0.0))
        } else {
            (self.reference.at(t), self.feed_forward(t))
        };
        // The guard of a cart-blind law (a soft limit with kind = "none") is the cascade.
        let kind = match c.kind {
            CartLoopKind::None => CartLoopKind::Cascade,
            kind => kind,
        };
        let needed = (-(c.position_gain * (x3 - target - swing)
            + c.velocity_gain * (velocity - swing_rate))
            / c.gravity_m_s2)
            .clamp(-c.max_angle_shift_rad, c.max_angle_shift_rad);
        let shift = match kind {
            CartLoopKind::Decoupled => ReferencePoint {
                xd: needed,
                xd_dot: 0.0,
                xd_ddot: 0.0,
            },
            _ => {
                // θf'' = ωf²·(θc − θf) − 2ωf·θf': the point of this tick, then one step.
                let w = c.filter_rad_s;
                let [z, z_dot] = self.filtered;
                let z_ddot = w * w * (needed - z) - 2.0 * w * z_dot;
                let z_dot_next = z_dot + period * z_ddot;
                self.filtered = [
                    (z + period * z_dot_next).clamp(-c.max_angle_shift_rad, c.max_angle_shift_rad),
                    z_dot_next,
                ];
                ReferencePoint {
                    xd: z,
                    xd_dot: z_dot,
                    xd_ddot: z_ddot,
                }
            }
        };
        Some(CartCommand {
            shift,
            guard: self.guard,
            target_m: target,
            position_m: x3,
            velocity_m_s: velocity,
        })
    }

    /// x̂4 from x3: x̂3' = x̂4 + 2ω·(x3 − x̂3), x̂4' = g0·x1 + ω²·(x3 − x̂3), one Euler step
    /// a period (both poles at −ω); it starts at (x3, 0).
    fn estimate_velocity(&mut self, x1: f64, x3: f64) -> f64 {
        let w = self.config.velocity_estimate_rad_s;
        let period = self.period_s;
        let [p, v] = self.observer.unwrap_or([x3, 0.0]);
        let innovation = x3 - p;
        let p_next = p + period * (v + 2.0 * w * innovation);
        let v_next = v + period * (self.config.gravity_m_s2 * x1 + w * w * innovation);
        self.observer = Some([p_next, v_next]);
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_square_reference_starts_high_and_alternates_each_half_period() {
        let r = CartReference {
            square_amplitude_m: 0.2,
            square_frequency_hz: 0.1,
        };
        assert_eq!(r.at(0.0), 0.2);
        assert_eq!(r.at(4.999), 0.2);
        assert_eq!(r.at(5.0), -0.2);
        assert_eq!(r.at(10.0), 0.2);
        assert_eq!(CartReference::default().at(3.0), 0.0);
    }

    #[test]
    fn the_loop_leans_the_pole_toward_the_centre_and_bounds_the_shift() {
        let config = CartLoopConfig {
            kind: CartLoopKind::Decoupled,
            ..CartLoopConfig::default()
        };
        let mut cart = CartLoop::new(config, CartReference::default(), 0.0, 1_000_000);
        // Right of the centre: lean left, to accelerate the cart back.
        let c = cart.step(0.0, 0.0, 0.1, 0.0).expect("active");
        assert!(c.shift.xd < 0.0);
        assert_eq!(c.shift.xd, -config.position_gain * 0.1 / 9.8);
        // Far out: the shift is held to max-angle-shift-rad.
        let c = cart.step(0.001, 0.0, 10.0, 0.0).expect("active");
        assert_eq!(c.shift.xd, -config.max_angle_shift_rad);
        // x3 not known: nothing to do.
        assert!(cart.step(0.002, 0.0, f64::NAN, 0.0).is_none());
        // No loop and no soft limit: inactive.
        let mut none = CartLoop::new(
            CartLoopConfig::default(),
            CartReference::default(),
            0.0,
            1_000_000,
        );
        assert!(none.step(0.0, 0.0, 0.1, 0.0).is_none());
    }

    #[test]
    fn the_cascade_filter_gives_its_own_derivatives() {
        let config = CartLoopConfig {
            kind: CartLoopKind::Cascade,
            ..CartLoopConfig::default()
        };
        let mut cart = CartLoop::new(config, CartReference::default(), 0.0, 1_000_000);
        let mut last = cart.step(0.0, 0.0, 0.05, 0.0).expect("active").shift;
        for k in 1..2000 {
            let p = cart
                .step(k as f64 * 1e-3, 0.0, 0.05, 0.0)
                .expect("active")
                .shift;
            // The rate the filter reports is the one its value moves at.
            assert!(
                ((p.xd - last.xd) / 1e-3 - p.xd_dot).abs() < 1e-9,
                "tick {k}"
            );
            last = p;
        }
        // It settles on the angle the cart needs.
        let needed = -config.position_gain * 0.05 / 9.8;
        assert!((last.xd - needed).abs() < 1e-6, "{}", last.xd);
    }

    #[test]
    fn the_guard_latches_beyond_the_soft_limit_and_releases_within_half_of_it() {
        let mut cart = CartLoop::new(
            CartLoopConfig::default(),
            CartReference {
                square_amplitude_m: 0.2,
                square_frequency_hz: 0.1,
            },
            0.3,
            1_000_000,
        );
        // kind = "none" with a soft limit: active, the guard off inside the limit.
        let c = cart
            .step(0.0, 0.0, 0.0, 0.0)
            .expect("active with a soft limit");
        assert!(!c.guard);
        assert_eq!(c.target_m, 0.2);
        let c = cart.step(0.001, 0.0, 0.31, 0.0).expect("active");
        assert!(c.guard);
        assert_eq!(c.target_m, 0.0);
        assert!(cart.step(0.002, 0.0, 0.2, 0.0).expect("active").guard);
        assert!(!cart.step(0.003, 0.0, 0.14, 0.0).expect("active").guard);
    }

    #[test]
    fn the_velocity_observer_follows_a_cart_at_constant_speed() {
        let mut cart = CartLoop::new(
            CartLoopConfig {
                kind: CartLoopKind::Decoupled,
                ..CartLoopConfig::default()
            },
            CartReference::default(),
            0.0,
            1_000_000,
        );
        let mut v = 0.0;
        for k in 0..2000 {
            let x3 = 0.3 * k as f64 * 1e-3;
            v = cart
                .step(k as f64 * 1e-3, 0.0, x3, f64::NAN)
                .expect("active")
                .velocity_m_s;
        }
        assert!((v - 0.3).abs() < 1e-3, "{v}");
    }
}
