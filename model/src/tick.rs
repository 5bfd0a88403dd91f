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

use crate::estimator::{RateEstimateConfig, RateEstimator, RateEstimatorKind};
use crate::pendulum::{Actuation, Applied, FallbackPolicy, PendulumPlant, PlantSample, PlantSetup};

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
        }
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
        let obs = self.validate(k, x1, x2)?;
        Some(self.step(&obs))
    }

    /// The observation of tick `k` if the sample may be used: finite and within the
    /// physical limits. With a rate estimator, x2 is not read (it may be NaN): the
    /// estimator takes the angle and gives the rate, which must then be within the limits.
    /// A rejected sample changes nothing but the estimator's state.
    pub fn validate(&mut self, k: u64, x1: f64, x2: f64) -> Option<Observation> {
        // t_k from the integer k and the period, as the plant computes it.
        let t = tick_time_s(k, self.period_ns);
        if self.estimator.kind() == RateEstimatorKind::Measured {
            return self
                .limits
                .accepts(x1, x2)
                .then_some(Observation { k, t, x1, x2 });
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
        Some(Observation { k, t, x1, x2 })
    }

    /// Steps the law on a validated observation; the command is then kept within the
    /// actuator's limits (a no-op where the law kept it there itself).
    pub fn step(&mut self, obs: &Observation) -> ControlOutput {
        let mut out = self.law.step(obs);
        let (u, bits) = self.command_limits.apply(out.u, self.last_u);
        out.u = u;
        out.flags |= bits;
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
    /// has fallen (then [`PlantTick::settle`] ends the run there).
    pub fn is_last(&self, sample: &PlantSample) -> bool {
        sample.k >= self.last_tick || self.limits.fallen(sample.x[0])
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
        let mut bits = self.actuator(&mut applied) | sample.state_flags;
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
        if !fallen && sample.k < self.last_tick {
            self.plant.advance(applied.u);
        }
        Settled {
            applied,
            flags: bits,
            fallen,
        }
    }

    /// A tick whose deadline passed while the plant overran (realtime): no state goes out,
    /// the fallback is integrated, and the tick is flagged missed and skipped.
    pub fn skip(&mut self) -> (PlantSample, Settled) {
        let sample = self.plant.sample();
        let mut applied = self.actuation.apply_due(None);
        let bits = self.actuator(&mut applied) | sample.state_flags;
        self.plant.advance(applied.u);
        let settled = Settled {
            applied,
            flags: flags::DEADLINE_MISS | flags::SKIPPED_TICK | bits,
            fallen: false,
        };
        (sample, settled)
    }
}

/// How a closed loop ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LoopEnd {
    /// Every tick k = 0..=N ran.
    Completed,
    /// The pendulum fell at this tick (its row is the last).
    Fallen(u64),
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
        let [x1, x2] = sample.measured;
        let answer = control.answer(k, x1, x2);
        let settled = plant.settle(&sample, Due::ThisTick(answer.map(|o| o.u)));
        on_tick(&sample, answer.as_ref(), &settled);
        if settled.fallen {
            return LoopEnd::Fallen(k);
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
