//! The control laws as pure, allocation-free step functions: the AFSMC (eqs. 7, 10,
//! 15–17) and the classical SMC baselines (docs/control-problem.md).

use afsmc_common::flags;
use afsmc_common::fuzzy::{Basis, BasisError, FuzzyBasis, Normalisation, MAX_RULES};
use afsmc_config::{AfsmcConfig, Config, ControllerKind, SmcConfig};
use afsmc_model::{
    CartLoopConfig, CartSeen, CommandLimits, ControlTick, PendulumParams, Reference,
};
pub use afsmc_model::{ControlOutput, Controller, Observation};

/// Surface quantities shared by every law.
#[derive(Clone, Copy, Debug)]
struct Surface {
    xd: f64,
    xd_ddot: f64,
    e: f64,
    e_dot: f64,
    s: f64,
}

/// Eq. (7) on the angle's reference at this tick: the law's own, shifted by the cart's
/// outer loop where one acts.
fn sliding_surface(reference: &Reference, k1: f64, obs: &Observation) -> Surface {
    let r = obs.angle_reference(reference);
    let e = r.xd - obs.x1;
    let e_dot = r.xd_dot - obs.x2;
    Surface {
        xd: r.xd,
        xd_ddot: r.xd_ddot,
        e,
        e_dot,
        s: -(k1 * e + e_dot),
    }
}

/// Why a controller could not be built from a configuration.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// A rule base does not compile (validation should have caught it).
    #[error("fuzzy.{basis}: {source}")]
    Basis {
        basis: &'static str,
        #[source]
        source: BasisError,
    },
}

/// The entries of a basis or parameter vector as a fixed-size array (the hot path works
/// on plain arrays, which the compiler unrolls and vectorises).
#[inline(always)]
fn entries(v: &Basis) -> &[f64; MAX_RULES] {
    &v.data.0[0]
}

#[inline(always)]
fn entries_mut(v: &mut Basis) -> &mut [f64; MAX_RULES] {
    &mut v.data.0[0]
}

/// a·b over the first `len` entries, summed in nalgebra's order (eight partial sums over
/// the whole blocks of eight, combined pairwise 0+4, 1+5, 2+6, 3+7, then the rest one by
/// one), so the result is bit for bit what `a.rows(0, len).dot(&b.rows(0, len))` gives.
#[inline(always)]
fn dot(a: &[f64; MAX_RULES], b: &[f64; MAX_RULES], len: usize) -> f64 {
    let (a, b) = (&a[..len], &b[..len]);
    let mut acc = [0.0f64; 8];
    let blocks = len / 8;
    for (x, y) in a.chunks_exact(8).zip(b.chunks_exact(8)) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut sum = 0.0;
    sum += acc[0] + acc[4];
    sum += acc[1] + acc[5];
    sum += acc[2] + acc[6];
    sum += acc[3] + acc[7];
    for k in blocks * 8..len {
        sum += a[k] * b[k];
    }
    sum
}

/// θ += a·v over the first `len` entries (the rest of v is zero, so the rest of θ would
/// not change): nalgebra's `axpy(a, v, 1)` entry by entry.
#[inline(always)]
fn add_scaled(theta: &mut [f64; MAX_RULES], a: f64, v: &[f64; MAX_RULES], len: usize) {
    for (t, x) in theta[..len].iter_mut().zip(&v[..len]) {
        *t += a * x;
    }
}

/// ξ·ξ summed as [`dot`] sums it over the whole capacity (the entries past `len` are
/// zero), bit for bit, from the used entries only: the blocks of eight that hold them, in
/// the same lanes (the zero entries and the zero tail add nothing to a sum of squares).
#[inline(always)]
fn dot_self_over_capacity(a: &[f64; MAX_RULES], len: usize) -> f64 {
    if len > MAX_RULES / 8 * 8 {
        return dot(a, a, MAX_RULES);
    }
    let mut acc = [0.0f64; 8];
    let a = &a[..len];
    let mut blocks = a.chunks_exact(8);
    for x in blocks.by_ref() {
        for l in 0..8 {
            acc[l] += x[l] * x[l];
        }
    }
    for (l, x) in blocks.remainder().iter().enumerate() {
        acc[l] += x * x;
    }
    let mut sum = 0.0;
    sum += acc[0] + acc[4];
    sum += acc[1] + acc[5];
    sum += acc[2] + acc[6];
    sum += acc[3] + acc[7];
    sum
}

/// x within ±max, as `f64::clamp` gives it (NaN stays NaN), without its check of the
/// bounds' order.
#[inline(always)]
fn within(x: f64, max: f64) -> f64 {
    if x < -max {
        -max
    } else if x > max {
        max
    } else {
        x
    }
}

/// θ += a·v over the first `len` entries, then (with `max`) each entry clipped to ±max:
/// the same values, bit for bit, as [`add_scaled`] then a clip. Returns whether a clip
/// acted. The update pass only notes whether an entry is beyond ±max; the clip's pass
/// runs only then (rarely: the bounds are far), which halves the projection's cost.
#[inline(always)]
fn add_scaled_within(
    theta: &mut [f64; MAX_RULES],
    a: f64,
    v: &[f64; MAX_RULES],
    len: usize,
    max: Option<f64>,
) -> bool {
    match max {
        None => {
            add_scaled(theta, a, v, len);
            false
        }
        Some(max) => {
            let mut beyond = false;
            for (t, x) in theta[..len].iter_mut().zip(&v[..len]) {
                *t += a * x;
                beyond |= t.abs() > max;
            }
            if beyond {
                for t in &mut theta[..len] {
                    *t = within(*t, max);
                }
            }
            beyond
        }
    }
}

fn initial_theta(rules: usize, value: f64) -> Basis {
    let mut v = Basis::zeros();
    v.rows_mut(0, rules).fill(value);
    v
}

/// The adaptive fuzzy sliding mode controller.
#[derive(Clone, Debug)]
pub struct Afsmc {
    reference: Reference,
    k1: f64,
    period_s: f64,
    gains: AfsmcConfig,
    normalisation: Normalisation,
    fuzzy_basis: FuzzyBasis,
    switching_basis: FuzzyBasis,
    theta_f: Basis,
    theta_g: Basis,
    theta_h: Basis,
    xi: Basis,
    phi: Basis,
    /// u-max (with saturation) and the rate limit, applied before the adaptation so that
    /// θg learns from the u the plant is sent.
    command: CommandLimits,
    last_u: Option<f64>,
}

/// The actuator's limits of `[controller.afsmc]` for every law's command: ±u-max and a
/// non-finite u replaced by safe-u when saturation is on, and |Δu| ≤
/// u-rate-max-per-tick when that is > 0. With saturation off (the `paper` profile) only
/// the rate limit, if set, bounds the command.
pub fn command_limits(config: &Config) -> CommandLimits {
    let a = &config.controller.afsmc;
    CommandLimits {
        u_max: if a.saturation { a.u_max } else { f64::INFINITY },
        rate_max_per_tick: if a.u_rate_max_per_tick > 0.0 {
            a.u_rate_max_per_tick
        } else {
            f64::INFINITY
        },
        non_finite_to: a.saturation.then_some(config.controller.safe_u),
    }
}

impl Afsmc {
    /// An AFSMC with every θ at `theta-init`.
    pub fn new(config: &Config) -> Result<Self, BuildError> {
        let gains = config.controller.afsmc;
        let fuzzy_basis = FuzzyBasis::compile(&config.fuzzy.state_basis, 2).map_err(|source| {
            BuildError::Basis {
                basis: "state-basis",
                source,
            }
        })?;
        let switching_basis =
            FuzzyBasis::compile(&config.fuzzy.switching_basis, 1).map_err(|source| {
                BuildError::Basis {
                    basis: "switching-basis",
                    source,
                }
            })?;
        let init = |rules: usize| initial_theta(rules, gains.theta_init);
        Ok(Self {
            reference: config.reference,
            k1: config.controller.k1,
            period_s: config.period_s(),
            normalisation: if gains.offset > 0.0 {
                Normalisation::Offset(gains.offset)
            } else {
                Normalisation::Exact
            },
            theta_f: init(fuzzy_basis.rules()),
            theta_g: init(fuzzy_basis.rules()),
            theta_h: init(switching_basis.rules()),
            fuzzy_basis,
            switching_basis,
            gains,
            xi: Basis::zeros(),
            phi: Basis::zeros(),
            command: command_limits(config),
            last_u: None,
        })
    }

    /// θf, θg, θh (only the first `rules` entries of each are used).
    pub fn parameters(&self) -> (&Basis, &Basis, &Basis) {
        (&self.theta_f, &self.theta_g, &self.theta_h)
    }

    /// Replaces θf, θg, θh (a checkpoint being restored).
    pub fn set_parameters(&mut self, theta_f: Basis, theta_g: Basis, theta_h: Basis) {
        self.theta_f = theta_f;
        self.theta_g = theta_g;
        self.theta_h = theta_h;
    }

    /// Clips the used entries to ±max (the rest stay 0): a test pass, and the clip's
    /// pass only where an entry is beyond.
    #[inline(always)]
    fn clip_theta(theta: &mut [f64; MAX_RULES], rules: usize, max: f64) -> bool {
        let beyond = theta[..rules]
            .iter()
            .fold(false, |b, v| b | (v.abs() > max));
        if beyond {
            for v in &mut theta[..rules] {
                *v = within(*v, max);
            }
        }
        beyond
    }

    /// The step for rule bases of `nx` and `ns` rules (the bases' own counts, passed in so
    /// that the common shape gets loops of known length, unrolled).
    #[inline(always)]
    fn step_sized(&mut self, obs: &Observation, nx: usize, ns: usize) -> ControlOutput {
        let g = &self.gains;
        let sf = sliding_surface(&self.reference, self.k1, obs);
        let mut flag_bits = 0;

        // The law's own ξ and φ: nothing else writes them, so their entries past the
        // rule counts stay the zeros they were built with.
        let xi_eval =
            self.fuzzy_basis
                .evaluate_used(&[obs.x1, obs.x2], self.normalisation, &mut self.xi);
        let phi_eval =
            self.switching_basis
                .evaluate_used(&[sf.s, 0.0], self.normalisation, &mut self.phi);
        if xi_eval.underflow || phi_eval.underflow {
            flag_bits |= flags::BASIS_UNDERFLOW;
        }
        // Only the used entries: the 49-entry capacity costs ~35 ns per step otherwise.
        let offset = if g.offset > 0.0 { g.offset } else { 0.0 };
        let xi = entries(&self.xi);
        let phi = entries(&self.phi);
        let f_hat = dot(entries(&self.theta_f), xi, nx);
        let g_hat = dot(entries(&self.theta_g), xi, nx) + offset;
        let h_hat = dot(entries(&self.theta_h), phi, ns);

        let g_used = if g.projection && g_hat < g.g_min {
            flag_bits |= flags::PROJECTION;
            g.g_min
        } else {
            g_hat
        };
        let u = (self.k1 * sf.e_dot + sf.xd_ddot - h_hat - f_hat) / g_used;
        if !u.is_finite() {
            flag_bits |= flags::NON_FINITE_CONTROL;
        }
        let (u, limited) = self.command.apply(u, self.last_u);
        flag_bits |= limited;
        if u.is_finite() {
            self.last_u = Some(u);
        }

        // Adaptive laws (15)–(17), one Euler step of the period, with the u published;
        // with projection, each θ clipped to ±theta-max in the same pass.
        let t = self.period_s;
        let max = g.projection.then_some(g.theta_max);
        let mut clipped =
            add_scaled_within(entries_mut(&mut self.theta_f), t * g.r1 * sf.s, xi, nx, max);
        let theta_g_step = t * g.r2 * sf.s * u;
        // With projection, a θg update that would lower ĝ below g-min at the current ξ is
        // not applied. (ξ·ξ as over the whole capacity, as before: the same sum, bit for
        // bit.)
        let refused = g.projection && {
            let delta_g_hat = theta_g_step * dot_self_over_capacity(xi, nx);
            delta_g_hat < 0.0 && g_hat + delta_g_hat < g.g_min
        };
        if refused {
            flag_bits |= flags::PROJECTION;
            clipped |= Self::clip_theta(entries_mut(&mut self.theta_g), nx, g.theta_max);
        } else {
            clipped |= add_scaled_within(entries_mut(&mut self.theta_g), theta_g_step, xi, nx, max);
        }
        clipped |= add_scaled_within(
            entries_mut(&mut self.theta_h),
            t * g.r3 * sf.s,
            phi,
            ns,
            max,
        );
        if clipped {
            flag_bits |= flags::PROJECTION;
        }

        ControlOutput {
            u,
            xd: sf.xd,
            e: sf.e,
            s: sf.s,
            f_hat,
            g_hat,
            h_hat,
            g_used,
            flags: flag_bits,
            cart: CartSeen::NOT_SEEN,
        }
    }
}

impl Controller for Afsmc {
    fn note_sent(&mut self, u: f64) {
        self.last_u = Some(u);
    }

    fn reset(&mut self) {
        self.theta_f = initial_theta(self.fuzzy_basis.rules(), self.gains.theta_init);
        self.theta_g = initial_theta(self.fuzzy_basis.rules(), self.gains.theta_init);
        self.theta_h = initial_theta(self.switching_basis.rules(), self.gains.theta_init);
    }

    /// Eq. (10) with θ_k, then θ_{k+1} = θ_k + T·θ' by eqs. (15)–(17) (forward Euler).
    fn step(&mut self, obs: &Observation) -> ControlOutput {
        match (self.fuzzy_basis.rules(), self.switching_basis.rules()) {
            // The paper's ξ (5 × 5) and φ (3): loops of known length.
            (25, 3) => self.step_sized(obs, 25, 3),
            (nx, ns) => self.step_sized(obs, nx, ns),
        }
    }
}

/// Classical SMC on the nominal model: u = (−f + xd'' + k1·ė − η·sw(s))/g, with
/// sw = sgn or the boundary layer's sat(s/Φ).
#[derive(Clone, Debug)]
pub struct Smc {
    reference: Reference,
    k1: f64,
    config: SmcConfig,
    model: PendulumParams,
    boundary_layer: bool,
}

impl Smc {
    pub fn new(config: &Config, boundary_layer: bool) -> Self {
        Self {
            reference: config.reference,
            k1: config.controller.k1,
            model: config.controller.smc.nominal_model,
            config: config.controller.smc.clone(),
            boundary_layer,
        }
    }
}

impl Controller for Smc {
    fn step(&mut self, obs: &Observation) -> ControlOutput {
        let sf = sliding_surface(&self.reference, self.k1, obs);
        let (f, g) = self.model.f_and_g(obs.x1, obs.x2);
        let switching = if self.boundary_layer {
            (sf.s / self.config.boundary_layer).clamp(-1.0, 1.0)
        } else if sf.s > 0.0 {
            1.0
        } else if sf.s < 0.0 {
            -1.0
        } else {
            0.0
        };
        let h = self.config.eta * switching;
        let u = (-f + sf.xd_ddot + self.k1 * sf.e_dot - h) / g;
        ControlOutput {
            u,
            xd: sf.xd,
            e: sf.e,
            s: sf.s,
            f_hat: f,
            g_hat: g,
            h_hat: h,
            g_used: g,
            flags: if u.is_finite() {
                0
            } else {
                flags::NON_FINITE_CONTROL
            },
            cart: CartSeen::NOT_SEEN,
        }
    }
}

/// Any of the configured laws, dispatched by a match (no virtual call). The AFSMC's
/// parameter vectors are boxed once, when the law is built, so the enum stays small; the
/// step itself allocates nothing.
#[derive(Clone, Debug)]
pub enum AnyController {
    Afsmc(Box<Afsmc>),
    Smc(Smc),
}

impl AnyController {
    /// The law `controller.kind` names.
    pub fn from_config(config: &Config) -> Result<Self, BuildError> {
        Ok(match config.controller.kind {
            ControllerKind::Afsmc => AnyController::Afsmc(Box::new(Afsmc::new(config)?)),
            ControllerKind::Smc => AnyController::Smc(Smc::new(config, false)),
            ControllerKind::SmcBoundary => AnyController::Smc(Smc::new(config, true)),
        })
    }
}

/// The controller's half of the tick for this configuration: its law behind the sample
/// validation of `[limits]`.
pub fn control_tick(config: &Config) -> Result<ControlTick<AnyController>, BuildError> {
    Ok(ControlTick::new(
        AnyController::from_config(config)?,
        config.limits,
        config.timing.period_ns,
    )
    .with_command_limits(command_limits(config))
    .with_actuation_delay(config.timing.delay_ticks)
    .with_rate_estimate(config.controller.rate_estimate)
    .with_cart_loop(
        config.controller.cart,
        config.reference,
        config.limits.cart_position_m,
    ))
}

/// The values of the live keys (afsmc_config::live) that the controller's half of the
/// tick uses, copied out of a checked configuration: a live change hands the loop one of
/// these, applied at a tick boundary without allocating. The adapted θ, the law's
/// internal state and the last command are kept.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LiveParams {
    reference: Reference,
    k1: f64,
    afsmc: AfsmcConfig,
    eta: f64,
    boundary_layer: f64,
    command: CommandLimits,
    cart: CartLoopConfig,
    /// The watchdog (ns) and the safe value, which the daemon reads.
    pub watchdog_ns: u64,
    pub safe_u: f64,
}

impl LiveParams {
    pub fn of(config: &Config) -> Self {
        Self {
            reference: config.reference,
            k1: config.controller.k1,
            afsmc: config.controller.afsmc,
            eta: config.controller.smc.eta,
            boundary_layer: config.controller.smc.boundary_layer,
            command: command_limits(config),
            cart: config.controller.cart,
            watchdog_ns: config.timing.watchdog_ns,
            safe_u: config.controller.safe_u,
        }
    }

    /// The reference in force with these values.
    pub fn reference(&self) -> Reference {
        self.reference
    }

    /// Puts these values in force from the next step on.
    pub fn apply(&self, tick: &mut ControlTick<AnyController>) {
        tick.set_command_limits(self.command);
        tick.set_cart_loop(self.cart, self.reference);
        match tick.law_mut() {
            AnyController::Afsmc(a) => {
                a.reference = self.reference;
                a.k1 = self.k1;
                // The structure (offset, projection, saturation, θ's initial value) cannot
                // change live; the configuration this came from has the same.
                a.gains = self.afsmc;
                a.command = self.command;
            }
            AnyController::Smc(c) => {
                c.reference = self.reference;
                c.k1 = self.k1;
                c.config.eta = self.eta;
                c.config.boundary_layer = self.boundary_layer;
            }
        }
    }
}

/// A copy of the AFSMC stepped shortly before the next state is due (the daemon's
/// warm-up): copying reads every byte of the law's state into the caches, and the copy's
/// step brings in the code and trains the branch predictors, so that the real step finds
/// them warm after the sleep between ticks. Built once; each warm-up copies without
/// allocating. The law itself is not changed. Nothing to do for the SMC, whose step is
/// a few dozen instructions on a handful of numbers.
#[derive(Debug)]
pub struct WarmUp {
    scratch: Option<Box<Afsmc>>,
}

impl WarmUp {
    pub fn new(law: &AnyController) -> Self {
        Self {
            scratch: match law {
                AnyController::Afsmc(a) => Some(a.clone()),
                AnyController::Smc(_) => None,
            },
        }
    }

    /// Copies `law` into the scratch law and steps the copy on `obs`.
    pub fn run(&mut self, law: &AnyController, obs: &Observation) {
        if let (Some(scratch), AnyController::Afsmc(a)) = (&mut self.scratch, law) {
            scratch.as_mut().clone_from(a);
            std::hint::black_box(scratch.step(std::hint::black_box(obs)));
        }
    }
}

impl Controller for AnyController {
    fn step(&mut self, obs: &Observation) -> ControlOutput {
        match self {
            AnyController::Afsmc(c) => c.step(obs),
            AnyController::Smc(c) => c.step(obs),
        }
    }

    fn note_sent(&mut self, u: f64) {
        if let AnyController::Afsmc(c) = self {
            c.note_sent(u);
        }
    }

    fn reset(&mut self) {
        if let AnyController::Afsmc(c) = self {
            c.reset();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// One AFSMC step from x(0) = [π/60, 0] of the `paper` profile, by hand.
    #[test]
    fn first_afsmc_step_matches_hand_computation() {
        let config = Config::layered(Some("paper"), None).unwrap();
        let mut c = Afsmc::new(&config).unwrap();
        let x1 = PI / 60.0;
        let out = c.step(&Observation::angle(0, 0.0, x1, 0.0));
        // xd = 0, xd' = 0.1π, xd'' = 0; e = −π/60, ė = 0.1π; s = −(5e + ė) = π/12 − 0.1π.
        let e = -x1;
        let e_dot = 0.1 * PI;
        let s = -(5.0 * e + e_dot);
        assert!((out.s - s).abs() < 1e-15);
        // Every θ is 0.1 and the bases sum to 1 (no offsets), so f̂ = ĝ = ĥ = 0.1.
        assert!((out.f_hat - 0.1).abs() < 1e-15);
        assert!((out.g_hat - 0.1).abs() < 1e-15);
        assert!((out.h_hat - 0.1).abs() < 1e-15);
        let u = (5.0 * e_dot + 0.0 - 0.1 - 0.1) / 0.1;
        assert!((out.u - u).abs() < 1e-12, "{} vs {u}", out.u);
        // After the step Σθf = 25·0.1 + T·r1·s·Σξ = 2.5 + 0.001·5·s.
        let (tf, tg, th) = c.parameters();
        assert!((tf.sum() - (2.5 + 0.001 * 5.0 * s)).abs() < 1e-14);
        assert!((tg.sum() - (2.5 + 0.001 * 1.0 * s * u)).abs() < 1e-12);
        assert!((th.sum() - (0.3 + 0.001 * 10.0 * s)).abs() < 1e-14);
    }

    /// The array forms are nalgebra's dot and axpy bit for bit (the θ update must not
    /// change a run's figures).
    #[test]
    fn array_dot_and_update_equal_nalgebra_bit_for_bit() {
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        for len in [1, 3, 7, 8, 9, 16, 25, 31, 48, 49] {
            for _ in 0..200 {
                let mut a = Basis::zeros();
                let mut b = Basis::zeros();
                for k in 0..len {
                    a[k] = next() * 10f64.powf(3.0 * next());
                    b[k] = next();
                }
                let expected = a.rows(0, len).dot(&b.rows(0, len));
                assert_eq!(
                    dot(entries(&a), entries(&b), len).to_bits(),
                    expected.to_bits()
                );
                assert_eq!(
                    dot(entries(&b), entries(&b), MAX_RULES).to_bits(),
                    b.dot(&b).to_bits()
                );
                let scale = next();
                let mut ours = a;
                add_scaled(entries_mut(&mut ours), scale, entries(&b), len);
                let mut theirs = a;
                theirs.axpy(scale, &b, 1.0);
                assert!(ours
                    .iter()
                    .zip(theirs.iter())
                    .all(|(x, y)| x.to_bits() == y.to_bits()));
            }
        }
    }

    #[test]
    fn book_offsets_enter_g_hat() {
        let config = Config::default();
        let mut c = Afsmc::new(&config).unwrap();
        let out = c.step(&Observation::angle(0, 0.0, 0.0, 0.0));
        let mut xi = Basis::zeros();
        FuzzyBasis::compile(&config.fuzzy.state_basis, 2)
            .unwrap()
            .evaluate(&[0.0, 0.0], Normalisation::Offset(0.001), &mut xi);
        assert!((out.g_hat - (0.1 * xi.sum() + 0.001)).abs() < 1e-15);
    }

    #[test]
    fn projection_keeps_the_used_g_hat_above_g_min_and_saturation_clips_u() {
        let mut config = Config::layered(Some("paper"), None).unwrap();
        config.controller.afsmc.projection = true;
        config.controller.afsmc.saturation = true;
        config.controller.afsmc.theta_init = 0.01; // ĝ = 0.01 < g-min = 0.05
        let mut c = Afsmc::new(&config).unwrap();
        let out = c.step(&Observation::angle(0, 0.0, 0.05, 0.0));
        assert!(out.flags & flags::PROJECTION != 0);
        assert!(out.u.abs() <= 50.0);
        assert!(
            (out.g_hat - 0.01).abs() < 1e-15,
            "the reported ĝ is the raw one"
        );
    }

    #[test]
    fn every_command_is_within_u_max_and_the_rate_limit_whatever_the_law() {
        for kind in [
            ControllerKind::Afsmc,
            ControllerKind::Smc,
            ControllerKind::SmcBoundary,
        ] {
            let mut config = Config::default();
            config.controller.kind = kind;
            config.controller.afsmc.u_max = 2.0;
            config.controller.afsmc.u_rate_max_per_tick = 0.5;
            // A far-off state: every law asks for much more than 2 N at once.
            let mut tick = control_tick(&config).unwrap();
            let mut last: Option<f64> = None;
            let mut rate_limited = 0;
            for k in 0..50 {
                let out = tick.answer(k, 0.9, -15.0).unwrap();
                assert!(
                    out.u.is_finite() && out.u.abs() <= 2.0,
                    "{kind:?} {k}: {}",
                    out.u
                );
                if let Some(l) = last {
                    assert!((out.u - l).abs() <= 0.5 + 1e-12, "{kind:?} {k}");
                }
                rate_limited += usize::from(out.flags & flags::RATE_LIMITED != 0);
                last = Some(out.u);
            }
            assert!(rate_limited > 0, "{kind:?}");
        }
    }

    #[test]
    fn a_non_finite_u_goes_out_as_safe_u_when_saturation_is_on() {
        let mut config = Config::default();
        config.controller.kind = ControllerKind::Smc;
        config.controller.safe_u = 0.25;
        // A nominal model with infinite mass: g = 0, u = ±∞ or NaN.
        config.controller.smc.nominal_model.cart_mass_kg = f64::INFINITY;
        let mut tick = control_tick(&config).unwrap();
        let out = tick.answer(0, 0.01, 0.0).unwrap();
        assert_eq!(out.u, 0.25);
        assert!(out.flags & flags::NON_FINITE_CONTROL != 0);
        config.controller.afsmc.saturation = false;
        let mut printed = control_tick(&config).unwrap();
        assert!(!printed.answer(0, 0.01, 0.0).unwrap().u.is_finite());
    }

    #[test]
    fn smc_inverts_the_nominal_model() {
        let config = Config::default();
        let mut c = Smc::new(&config, false);
        let out = c.step(&Observation::angle(0, 0.0, 0.0, 0.0));
        let (f, g) = PendulumParams::default().f_and_g(0.0, 0.0);
        // e = 0, ė = 0.1, s = −0.1 < 0: sgn = −1.
        let u = (-f + 0.0 + 3.0 * 0.1 + 1.0) / g;
        assert!((out.u - u).abs() < 1e-12);
        let mut b = Smc::new(&config, true);
        let out = b.step(&Observation::angle(0, 0.0, 0.0, 0.0));
        // |s| = 0.1 > Φ = 0.05: sat = −1, same as sgn.
        assert!((out.u - u).abs() < 1e-12);
    }
}
