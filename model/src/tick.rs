//! The tick, written once. Every mode runs the same two halves:
//!
//! - the controller's half, [`ControlTick::answer`]: validate the state sample against the
//!   physical limits, then step the law (or reject the sample, which changes nothing);
//! - the plant's half, [`PlantTick::sample`] then [`PlantTick::settle`]: take the state of
//!   tick k, then apply the control due with the actuation rules (delay, fallback), flag
//!   the tick and integrate it.
//!
//! The in-process loop ([`closed_loop`]) calls both halves directly; `plant-sim` calls the
//! plant's half around the wire, and the controller daemon the controller's half. So
//! lockstep over IPC equals the in-process run bit for bit by construction.

use std::sync::atomic::{AtomicBool, Ordering};

use afsmc_common::flags;
use afsmc_common::limits::StateLimits;
use afsmc_common::time::tick_time_s;

use crate::cart::{CartCommand, CartLoop, CartLoopConfig, CartReference};
use crate::estimator::{RateEstimateConfig, RateEstimator, RateEstimatorKind};
use crate::pendulum::{Actuation, Applied, FallbackPolicy, PendulumPlant, PlantSample, PlantSetup};
use crate::reference::{Reference, ReferencePoint};

/// A state sample as it reaches the controller: the angle and rate, and the cart's
/// position and velocity (NaN where the plant does not measure them).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sensed {
    pub x1: f64,
    pub x2: f64,
    pub x3: f64,
    pub x4: f64,
}

impl Sensed {
    /// What a state message carries: its cart values only where its flags say they are
    /// measured.
    pub fn of_state(state: &afsmc_common::wire::PlantState) -> Self {
        let measured = |bit: u32, v: f64| if state.flags & bit != 0 { v } else { f64::NAN };
        Self {
            x1: state.x1_rad,
            x2: state.x2_rad_s,
            x3: measured(flags::CART_POSITION_MEASURED, state.x3_m),
            x4: measured(flags::CART_VELOCITY_MEASURED, state.x4_m_s),
        }
    }

    /// A sample of the angle and rate only (no cart seen).
    pub fn angle(x1: f64, x2: f64) -> Self {
        Self {
            x1,
            x2,
            x3: f64::NAN,
            x4: f64::NAN,
        }
    }
}

/// The state a controller sees at one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    /// Tick index (the sample's sequence number).
    pub k: u64,
    /// t_k (s).
    pub t: f64,
    /// Measured angle (rad) and rate (rad/s).
    pub x1: f64,
    pub x2: f64,
    /// What the cart's outer loop asks of the law this tick (`None`: no outer loop, or
    /// no cart seen; the law follows its own angle reference alone).
    pub cart: Option<CartCommand>,
}

impl Observation {
    /// An observation of the angle alone.
    pub fn angle(k: u64, t: f64, x1: f64, x2: f64) -> Self {
        Self {
            k,
            t,
            x1,
            x2,
            cart: None,
        }
    }

    /// The angle's reference at this tick: `reference`'s own (set aside while the cart's
    /// guard is on), shifted by the cart's outer loop.
    #[inline(always)]
    pub fn angle_reference(&self, reference: &Reference) -> ReferencePoint {
        match self.cart {
            None => reference.at(self.t),
            Some(c) => {
                let own = if c.guard {
                    ReferencePoint {
                        xd: 0.0,
                        xd_dot: 0.0,
                        xd_ddot: 0.0,
                    }
                } else {
                    reference.at(self.t)
                };
                ReferencePoint {
                    xd: own.xd + c.shift.xd,
                    xd_dot: own.xd_dot + c.shift.xd_dot,
                    xd_ddot: own.xd_ddot + c.shift.xd_ddot,
                }
            }
        }
    }
}

/// The cart as the controller saw it at one tick (for its telemetry): NaN where no cart
/// was seen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CartSeen {
    /// x3 (m), as measured.
    pub x3_m: f64,
    /// x4 (m/s), measured or estimated.
    pub x4_m_s: f64,
    /// x3d, the cart's target (m); NaN where no outer loop acts.
    pub target_m: f64,
}

impl CartSeen {
    /// No cart seen.
    pub const NOT_SEEN: CartSeen = CartSeen {
        x3_m: f64::NAN,
        x4_m_s: f64::NAN,
        target_m: f64::NAN,
    };
}

/// What a controller computed at one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControlOutput {
    /// The control published (after saturation).
    pub u: f64,
    pub xd: f64,
    /// e = xd − x1 on the observed state.
    pub e: f64,
    /// s = −(k1·e + ė), eq. (7).
    pub s: f64,
    /// f̂, the raw ĝ (before the projection's max) and ĥ; for the SMC, the nominal f and g
    /// it inverts and its switching term.
    pub f_hat: f64,
    pub g_hat: f64,
    pub h_hat: f64,
    /// The ĝ the command was computed with: g-min where the projection held ĝ up, else ĝ.
    pub g_used: f64,
    /// Bits of [`afsmc_common::flags`].
    pub flags: u32,
    /// The cart as seen (filled in by [`ControlTick::step`]; a law leaves it
    /// [`CartSeen::NOT_SEEN`]).
    pub cart: CartSeen,
}

/// A control law stepped once per answered sample.
pub trait Controller {
    /// Computes u_k from the observation and advances the internal state one period.
    fn step(&mut self, obs: &Observation) -> ControlOutput;

    /// Forgets what was learned: the adaptive parameters back to their initial values.
    fn reset(&mut self) {}

    /// A command `u` was sent that this law did not compute (an estop's safe value).
    fn note_sent(&mut self, _u: f64) {}
}

/// The actuator's limits every command that leaves the controller obeys, whatever the
/// law computed: |u| ≤ u-max and |u_k − u_(k−1)| ≤ the rate limit, and never a u that is
/// not finite (replaced by the safe value, then limited the same way).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CommandLimits {
    /// |u| at most this (`f64::INFINITY`: no limit, the printed law).
    pub u_max: f64,
    /// |Δu| per tick at most this (`f64::INFINITY`: none).
    pub rate_max_per_tick: f64,
    /// What a non-finite u is replaced by (`None`: it is sent as it is, the printed law).
    pub non_finite_to: Option<f64>,
}

impl CommandLimits {
    /// No limit at all: the law's u goes out as computed.
    pub const NONE: CommandLimits = CommandLimits {
        u_max: f64::INFINITY,
        rate_max_per_tick: f64::INFINITY,
        non_finite_to: None,
    };

    /// Whether every command is bounded (u-max set and non-finite values replaced).
    pub fn protects(&self) -> bool {
        self.u_max.is_finite() && self.non_finite_to.is_some()
    }

    /// `u` within the limits, given the last command sent (`None` before the first), and
    /// the flags that say what acted: SATURATED (u-max), RATE_LIMITED.
    pub fn apply(&self, u: f64, last: Option<f64>) -> (f64, u32) {
        let mut bits = 0;
        let mut u = match self.non_finite_to {
            Some(safe) if !u.is_finite() => safe,
            _ => u,
        };
        if let Some(last) = last {
            let (lo, hi) = (last - self.rate_max_per_tick, last + self.rate_max_per_tick);
            if u < lo || u > hi {
                u = u.clamp(lo, hi);
                bits |= flags::RATE_LIMITED;
            }
        }
        if u.abs() > self.u_max {
            u = u.clamp(-self.u_max, self.u_max);
            bits |= flags::SATURATED;
        }
        (u, bits)
    }
}

/// The controller's half of a tick: a law behind the sample validation, its command
/// within the actuator's limits.
#[derive(Clone, Debug)]
pub struct ControlTick<C> {
    law: C,
    limits: StateLimits,
    period_ns: u64,
    command_limits: CommandLimits,
    /// The last command sent (for the rate limit).
    last_u: Option<f64>,
    /// The rate (and angle) the law is given.
    estimator: RateEstimator,
    /// The tick of the last sample the estimator took.
    estimated_k: Option<u64>,
    /// Periods between a command's sending and the plant applying it (for the estimator).
    delay_ticks: u32,
    /// The law's last f̂ and ĝ, for the model-driven estimator's acceleration f̂ + ĝ·u
    /// when a command is sent that the law did not compute.
    model: (f64, f64),
    /// The cart's outer loop (inactive unless configured).
    cart: CartLoop,
}

/// A gap in the samples longer than this restarts the rate estimate.
const ESTIMATOR_MAX_GAP_TICKS: u64 = 50;

impl<C: Controller> ControlTick<C> {
    /// A law with no command limits (see [`ControlTick::with_command_limits`]).
    pub fn new(law: C, limits: StateLimits, period_ns: u64) -> Self {
        Self {
            law,
            limits,
            period_ns,
            command_limits: CommandLimits::NONE,
            last_u: None,
            estimator: RateEstimator::new(RateEstimateConfig::default(), period_ns),
            estimated_k: None,
            delay_ticks: 0,
            model: (0.0, 0.0),
            cart: CartLoop::new(
                CartLoopConfig::default(),
                CartReference::default(),
                0.0,
                period_ns,
            ),
        }
    }

    /// The same, with the cart kept on its track by the outer loop of `config`, toward
    /// `reference`, with the soft limit `soft_limit_m` (0: none).
    pub fn with_cart_loop(
        mut self,
        config: CartLoopConfig,
        angle: Reference,
        soft_limit_m: f64,
    ) -> Self {
        self.cart = CartLoop::new(config, angle.cart, soft_limit_m, self.period_ns);
        self.cart.set_angle_reference(angle);
        self
    }

    /// New gains and references for the cart's outer loop from the next tick on (a live
    /// change).
    pub fn set_cart_loop(&mut self, config: CartLoopConfig, angle: Reference) {
        self.cart.set(config, angle.cart);
        self.cart.set_angle_reference(angle);
    }

    /// The same, with the law given the rate `estimate` makes from the angle.
    pub fn with_rate_estimate(mut self, estimate: RateEstimateConfig) -> Self {
        self.estimator =
            RateEstimator::new(estimate, self.period_ns).with_delay_ticks(self.delay_ticks);
        self
    }

    /// The same, for a plant that applies each command `delay_ticks` periods after it is
    /// sent (`timing.delay-ticks`): what the nominal rate estimate predicts with.
    pub fn with_actuation_delay(mut self, delay_ticks: u32) -> Self {
        self.delay_ticks = delay_ticks;
        self.estimator = self.estimator.with_delay_ticks(delay_ticks);
        self
    }

    /// The same, with every command kept within `command_limits`.
    pub fn with_command_limits(mut self, command_limits: CommandLimits) -> Self {
        self.command_limits = command_limits;
        self
    }

    pub fn command_limits(&self) -> &CommandLimits {
        &self.command_limits
    }

    /// New command limits from the next step on (a live change); the last command sent
    /// is kept, so the rate limit goes on from it.
    pub fn set_command_limits(&mut self, command_limits: CommandLimits) {
        self.command_limits = command_limits;
    }

    /// A command was sent that the law did not compute (the safe value of an estop): the
    /// rate limit goes on from it, and the law learns it was the last one.
    pub fn note_sent(&mut self, u: f64) {
        if u.is_finite() {
            self.last_u = Some(u);
            self.law.note_sent(u);
            self.estimator
                .set_model_acceleration(self.model.0 + self.model.1 * u);
            self.estimator.set_command(u);
        }
    }

    /// Answers the state (x1, x2) of tick `k`: the law's output, or `None` when the sample
    /// is not finite or beyond the physical limits (rejected: the law is not stepped).
    pub fn answer(&mut self, k: u64, x1: f64, x2: f64) -> Option<ControlOutput> {
        self.answer_sensed(k, &Sensed::angle(x1, x2))
    }

    /// [`ControlTick::answer`] for a sample that may carry the cart.
    pub fn answer_sensed(&mut self, k: u64, sensed: &Sensed) -> Option<ControlOutput> {
        let obs = self.validate_sensed(k, sensed)?;
        Some(self.step(&obs))
    }

    /// [`ControlTick::validate_sensed`] of the angle and rate alone.
    pub fn validate(&mut self, k: u64, x1: f64, x2: f64) -> Option<Observation> {
        self.validate_sensed(k, &Sensed::angle(x1, x2))
    }

    /// The observation of tick `k` with the cart's outer loop stepped on it, if the
    /// sample may be used (finite and within the physical limits, see [`ControlTick::validate`]).
    pub fn validate_sensed(&mut self, k: u64, sensed: &Sensed) -> Option<Observation> {
        let mut obs = self.validate_angle(k, sensed.x1, sensed.x2)?;
        if self.cart.is_active() {
            obs.cart = self.cart.step(obs.t, obs.x1, sensed.x3, sensed.x4);
        }
        Some(obs)
    }

    /// The observation of tick `k` if the sample may be used: finite and within the
    /// physical limits. With a rate estimator, x2 is not read (it may be NaN): the
    /// estimator takes the angle and gives the rate, which must then be within the limits.
    /// A rejected sample changes nothing but the estimator's state.
    fn validate_angle(&mut self, k: u64, x1: f64, x2: f64) -> Option<Observation> {
        // t_k from the integer k and the period, as the plant computes it.
        let t = tick_time_s(k, self.period_ns);
        if self.estimator.kind() == RateEstimatorKind::Measured {
            return self
                .limits
                .accepts(x1, x2)
                .then_some(Observation::angle(k, t, x1, x2));
        }
        if !self.limits.accepts(x1, 0.0) {
            return None;
        }
        if self.estimated_k == Some(k) {
            // The same tick again (a duplicate): the estimate has taken it already.
            return None;
        }
        let gap = self.estimated_k.map_or(1, |last| k.saturating_sub(last));
        if gap == 0 || gap > ESTIMATOR_MAX_GAP_TICKS {
            // Backwards (a restarted plant) or after a long gap: start again from here.
            self.estimator.reset();
        }
        self.estimated_k = Some(k);
        let (x1, x2) = self
            .estimator
            .observe(x1, x2, gap.clamp(1, ESTIMATOR_MAX_GAP_TICKS));
        if !self.limits.accepts(x1, x2) {
            // An estimate beyond the limits (or not finite) is not believed, nor kept to
            // build on: the next angle restarts it.
            self.estimator.reset();
            return None;
        }
        Some(Observation::angle(k, t, x1, x2))
    }

    /// Steps the law on a validated observation; the command is then kept within the
    /// actuator's limits (a no-op where the law kept it there itself).
    pub fn step(&mut self, obs: &Observation) -> ControlOutput {
        let mut out = self.law.step(obs);
        let (u, bits) = self.command_limits.apply(out.u, self.last_u);
        out.u = u;
        out.flags |= bits;
        if let Some(c) = obs.cart {
            out.cart = CartSeen {
                x3_m: c.position_m,
                x4_m_s: c.velocity_m_s,
                target_m: c.target_m,
            };
            if c.guard {
                out.flags |= flags::CART_LIMIT;
            }
        }
        if u.is_finite() {
            self.last_u = Some(u);
        }
        self.estimator.set_command(u);
        if self.estimator.kind() == RateEstimatorKind::Model {
            // What the law's model expects of the command as sent (after the limits), with
            // the ĝ it divided by (g-min where the projection held ĝ up).
            self.model = (out.f_hat, out.g_used);
            self.estimator
                .set_model_acceleration(out.f_hat + out.g_used * u);
        }
        out
    }

    /// The flags of an answer: the law's, or REJECTED_STATE when there was none.
    pub fn flags_of(answer: Option<&ControlOutput>) -> u32 {
        answer.map_or(flags::REJECTED_STATE, |o| o.flags)
    }

    pub fn law(&self) -> &C {
        &self.law
    }

    pub fn law_mut(&mut self) -> &mut C {
        &mut self.law
    }
}

/// The control due at a tick, as the plant found it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Due {
    /// The answer to this tick's state (`None`: none came in time). With one tick of delay
    /// the actuation keeps it for the next tick and applies the previous one.
    ThisTick(Option<f64>),
    /// The answer to the previous tick, collected by the caller (one tick of delay in
    /// realtime, where the plant looks for it right after publishing this tick's state).
    Delayed(Option<f64>),
}

/// How the plant's half settled a tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Settled {
    /// The u integrated over the tick and whether it was a fallback.
    pub applied: Applied,
    /// DEADLINE_MISS, CONTROL_REFUSED, FALLEN, SKIPPED_TICK as they apply.
    pub flags: u32,
    /// |x1| passed the fallen-pendulum limit: the run ends at this tick.
    pub fallen: bool,
    /// |x3| passed the end of the track (`plant.track-half-length-m`): the run ends at
    /// this tick.
    pub track_end: bool,
}

impl Settled {
    /// The run ends at this tick: the pendulum fell or the cart reached the track's end.
    pub fn ends_run(&self) -> bool {
        self.fallen || self.track_end
    }
}

/// The plant's half of a tick: the pendulum, the actuation rules and the limits.
#[derive(Clone, Debug)]
pub struct PlantTick {
    plant: PendulumPlant,
    actuation: Actuation,
    limits: StateLimits,
    /// N: the last tick, whose control is recorded but not integrated.
    last_tick: u64,
    /// The plant's own actuator limit: |u applied| at most this (∞: none).
    actuator_u_max: f64,
    /// |x3| beyond this ends the run (∞: an unlimited track).
    track_half_length_m: f64,
}

impl PlantTick {
    /// A plant at x(0) of `setup`; `ticks` is N, `seed` drives every random draw.
    pub fn new(
        setup: &PlantSetup,
        period_ns: u64,
        seed: u64,
        delay_ticks: u32,
        fallback: FallbackPolicy,
        limits: StateLimits,
        ticks: u64,
    ) -> Self {
        Self {
            plant: PendulumPlant::new(setup, period_ns, seed),
            actuation: Actuation::new(delay_ticks, fallback),
            limits,
            last_tick: ticks,
            actuator_u_max: f64::INFINITY,
            track_half_length_m: if setup.track_half_length_m > 0.0 {
                setup.track_half_length_m
            } else {
                f64::INFINITY
            },
        }
    }

    /// The same plant with its own actuator limit: whoever sent u, the plant applies at
    /// most ±`u_max` and flags the tick ACTUATOR_LIMITED where it clipped.
    pub fn with_actuator_limit(mut self, u_max: f64) -> Self {
        self.actuator_u_max = u_max;
        self
    }

    /// Clips u to the actuator's limit; the flag where it acted.
    fn actuator(&self, applied: &mut Applied) -> u32 {
        if applied.u.abs() > self.actuator_u_max {
            applied.u = applied.u.clamp(-self.actuator_u_max, self.actuator_u_max);
            flags::ACTUATOR_LIMITED
        } else {
            0
        }
    }

    /// The tick about to be sampled.
    pub fn k(&self) -> u64 {
        self.plant.tick()
    }

    /// N, the run's last tick.
    pub fn last_tick(&self) -> u64 {
        self.last_tick
    }

    /// Whether `sample`'s tick is the run's last: tick N, or a tick at which the pendulum
    /// has fallen or the cart has reached the track's end (then [`PlantTick::settle`]
    /// ends the run there).
    pub fn is_last(&self, sample: &PlantSample) -> bool {
        sample.k >= self.last_tick || self.limits.fallen(sample.x[0]) || self.off_track(sample)
    }

    /// |x3| is beyond the track's end (or not finite).
    fn off_track(&self, sample: &PlantSample) -> bool {
        !(sample.cart[0].abs() <= self.track_half_length_m)
    }

    /// The state of the current tick (draws the tick's random values: once per tick).
    pub fn sample(&mut self) -> PlantSample {
        self.plant.sample()
    }

    /// Applies the control due, flags the tick and integrates it (unless the pendulum fell
    /// or this is the last tick). Call once after each [`PlantTick::sample`].
    pub fn settle(&mut self, sample: &PlantSample, due: Due) -> Settled {
        let mut applied = match due {
            Due::ThisTick(answer) => self.actuation.apply(sample.k, answer),
            Due::Delayed(answer) => self.actuation.apply_due(answer),
        };
        let mut bits = self.actuator(&mut applied) | telemetry_bits(sample.state_flags);
        if applied.missed {
            bits |= flags::DEADLINE_MISS;
        }
        if applied.refused {
            bits |= flags::CONTROL_REFUSED;
        }
        let fallen = self.limits.fallen(sample.x[0]);
        if fallen {
            bits |= flags::FALLEN;
        }
        let track_end = !fallen && self.off_track(sample);
        if track_end {
            bits |= flags::TRACK_END;
        }
        if !fallen && !track_end && sample.k < self.last_tick {
            self.plant.advance(applied.u);
        }
        Settled {
            applied,
            flags: bits,
            fallen,
            track_end,
        }
    }

    /// A tick whose deadline passed while the plant overran (realtime): no state goes out,
    /// the fallback is integrated, and the tick is flagged missed and skipped.
    pub fn skip(&mut self) -> (PlantSample, Settled) {
        let sample = self.plant.sample();
        let mut applied = self.actuation.apply_due(None);
        let bits = self.actuator(&mut applied) | telemetry_bits(sample.state_flags);
        self.plant.advance(applied.u);
        let settled = Settled {
            applied,
            flags: flags::DEADLINE_MISS | flags::SKIPPED_TICK | bits,
            fallen: false,
            track_end: false,
        };
        (sample, settled)
    }
}

/// The state's bits that the plant's telemetry repeats: all but which of the cart's
/// values are measured, which only a state carries.
fn telemetry_bits(state_flags: u32) -> u32 {
    state_flags & !(flags::CART_POSITION_MEASURED | flags::CART_VELOCITY_MEASURED)
}

/// How a closed loop ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LoopEnd {
    /// Every tick k = 0..=N ran.
    Completed,
    /// The pendulum fell at this tick (its row is the last).
    Fallen(u64),
    /// The cart reached the track's end at this tick (its row is the last).
    TrackEnd(u64),
    /// `stop` was raised before this tick ran.
    Interrupted(u64),
}

/// The closed loop in one process: both halves of every tick, k = 0..=N, with `on_tick`
/// called once per tick with the plant's sample, the controller's answer and the
/// settlement.
pub fn closed_loop<C: Controller>(
    plant: &mut PlantTick,
    control: &mut ControlTick<C>,
    stop: &AtomicBool,
    on_tick: impl FnMut(&PlantSample, Option<&ControlOutput>, &Settled),
) -> LoopEnd {
    closed_loop_with(plant, control, stop, |_, _| {}, on_tick)
}

/// [`closed_loop`] with `before_tick(k, control)` called at each tick boundary, before
/// the controller takes tick k's state: where scheduled live changes are applied.
pub fn closed_loop_with<C: Controller>(
    plant: &mut PlantTick,
    control: &mut ControlTick<C>,
    stop: &AtomicBool,
    mut before_tick: impl FnMut(u64, &mut ControlTick<C>),
    mut on_tick: impl FnMut(&PlantSample, Option<&ControlOutput>, &Settled),
) -> LoopEnd {
    for k in 0..=plant.last_tick() {
        if stop.load(Ordering::Relaxed) {
            return LoopEnd::Interrupted(k);
        }
        before_tick(k, control);
        let sample = plant.sample();
        let answer = control.answer_sensed(k, &sample.sensed());
        let settled = plant.settle(&sample, Due::ThisTick(answer.map(|o| o.u)));
        on_tick(&sample, answer.as_ref(), &settled);
        if settled.fallen {
            return LoopEnd::Fallen(k);
        }
        if settled.track_end {
            return LoopEnd::TrackEnd(k);
        }
    }
    LoopEnd::Completed
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A law that commands a fixed u and says its model expects acceleration f + g·u.
    #[derive(Clone)]
    struct Fixed {
        u: f64,
        f: f64,
        g: f64,
    }

    impl Controller for Fixed {
        fn step(&mut self, o: &Observation) -> ControlOutput {
            ControlOutput {
                u: self.u,
                xd: 0.0,
                e: -o.x1,
                s: 0.0,
                f_hat: self.f,
                g_hat: self.g,
                h_hat: 0.0,
                g_used: self.g,
                flags: 0,
                cart: CartSeen::NOT_SEEN,
            }
        }
    }

    fn tick(kind: RateEstimatorKind, f: f64) -> ControlTick<Fixed> {
        ControlTick::new(
            Fixed { u: 2.0, f, g: 0.5 },
            StateLimits::default(),
            1_000_000,
        )
        .with_rate_estimate(RateEstimateConfig {
            kind,
            ..RateEstimateConfig::default()
        })
    }

    #[test]
    fn the_model_observer_takes_the_laws_expected_acceleration_and_a_duplicate_moves_nothing() {
        // A pendulum held still: the model-driven rate moves only by what the law's model
        // expects (f + g·u = 1 + 0.5·2 = 2 rad/s² here), the linear one not at all.
        let mut model = tick(RateEstimatorKind::Model, 1.0);
        let mut linear = tick(RateEstimatorKind::Linear, 1.0);
        for k in 0..3 {
            for t in [&mut model, &mut linear] {
                let obs = t.validate(k, 0.0, f64::NAN).expect("accepted");
                t.step(&obs);
            }
        }
        let m = model.validate(3, 0.0, f64::NAN).expect("accepted");
        let l = linear.validate(3, 0.0, f64::NAN).expect("accepted");
        assert_eq!(l.x2, 0.0);
        assert!(m.x2 > 0.0, "{}", m.x2);
        // The same tick again is not taken: the next one continues from where it was.
        let mut again = model.clone();
        assert!(again.validate(3, 0.0, f64::NAN).is_none());
        assert_eq!(
            again.validate(4, 0.0, f64::NAN),
            model.validate(4, 0.0, f64::NAN)
        );
    }

    #[test]
    fn a_cart_past_the_end_of_its_track_ends_the_loop_there_flagged() {
        // u = −1 N pushes the cart toward +x3 (F = −u = +1 N) on a ±5 cm track; the pole
        // is held by nothing, but the cart leaves the track long before it falls.
        let setup = PlantSetup {
            initial_angle_rad: 0.0,
            track_half_length_m: 0.05,
            ..PlantSetup::default()
        };
        let limits = StateLimits::default();
        let mut plant = PlantTick::new(
            &setup,
            1_000_000,
            1,
            0,
            FallbackPolicy::Hold,
            limits,
            20_000,
        );
        let mut control = ControlTick::new(
            Fixed {
                u: -1.0,
                f: 0.0,
                g: 0.0,
            },
            limits,
            1_000_000,
        );
        let mut last = None;
        let end = closed_loop(
            &mut plant,
            &mut control,
            &AtomicBool::new(false),
            |s, _, st| {
                last = Some((s.k, s.cart[0], st.flags));
            },
        );
        let (k, x3, bits) = last.expect("ticks ran");
        assert_eq!(end, LoopEnd::TrackEnd(k));
        assert!(x3 > 0.05 && x3 < 0.06, "{x3}");
        assert!(bits & flags::TRACK_END != 0 && bits & flags::FALLEN == 0);
        // The telemetry's bits do not repeat which cart values the state carried.
        assert_eq!(bits & flags::CART_POSITION_MEASURED, 0);
    }

    #[test]
    fn an_estimate_beyond_the_limits_is_rejected_and_the_next_angle_starts_afresh() {
        // A model that expects an absurd acceleration drives the estimate past
        // max-rate-rad-s: that sample is rejected, and the estimator restarts at (x1, 0).
        let mut t = tick(RateEstimatorKind::Model, 1e9);
        let obs = t
            .validate(0, 0.0, f64::NAN)
            .expect("the first sample starts at rest");
        t.step(&obs);
        assert!(t.validate(1, 0.0, f64::NAN).is_none());
        let next = t.validate(2, 0.01, f64::NAN).expect("restarted");
        assert_eq!(next.x2, 0.0);
    }
}
