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
    /// Bits of [`afsmc_common::flags`].
    pub flags: u32,
}

/// A control law stepped once per answered sample.
pub trait Controller {
    /// Computes u_k from the observation and advances the internal state one period.
    fn step(&mut self, obs: &Observation) -> ControlOutput;

    /// Forgets what was learned: the adaptive parameters back to their initial values.
    fn reset(&mut self) {}
}

/// The controller's half of a tick: a law behind the sample validation.
#[derive(Clone, Debug)]
pub struct ControlTick<C> {
    law: C,
    limits: StateLimits,
    period_ns: u64,
}

impl<C: Controller> ControlTick<C> {
    pub fn new(law: C, limits: StateLimits, period_ns: u64) -> Self {
        Self {
            law,
            limits,
            period_ns,
        }
    }

    /// Answers the state (x1, x2) of tick `k`: the law's output, or `None` when the sample
    /// is not finite or beyond the physical limits (rejected: the law is not stepped).
    pub fn answer(&mut self, k: u64, x1: f64, x2: f64) -> Option<ControlOutput> {
        let obs = self.validate(k, x1, x2)?;
        Some(self.step(&obs))
    }

    /// The observation of tick `k` if the sample may be used: finite and within the
    /// physical limits. A rejected sample changes nothing.
    pub fn validate(&self, k: u64, x1: f64, x2: f64) -> Option<Observation> {
        // t_k from the integer k and the period, as the plant computes it.
        self.limits.accepts(x1, x2).then(|| Observation {
            k,
            t: tick_time_s(k, self.period_ns),
            x1,
            x2,
        })
    }

    /// Steps the law on a validated observation.
    pub fn step(&mut self, obs: &Observation) -> ControlOutput {
        self.law.step(obs)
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

    /// The state of the current tick (draws the tick's random values: once per tick).
    pub fn sample(&mut self) -> PlantSample {
        self.plant.sample()
    }

    /// Applies the control due, flags the tick and integrates it (unless the pendulum fell
    /// or this is the last tick). Call once after each [`PlantTick::sample`].
    pub fn settle(&mut self, sample: &PlantSample, due: Due) -> Settled {
        let applied = match due {
            Due::ThisTick(answer) => self.actuation.apply(sample.k, answer),
            Due::Delayed(answer) => self.actuation.apply_due(answer),
        };
        let mut bits = 0;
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
        let applied = self.actuation.apply_due(None);
        self.plant.advance(applied.u);
        let settled = Settled {
            applied,
            flags: flags::DEADLINE_MISS | flags::SKIPPED_TICK,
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
    mut on_tick: impl FnMut(&PlantSample, Option<&ControlOutput>, &Settled),
) -> LoopEnd {
    for k in 0..=plant.last_tick() {
        if stop.load(Ordering::Relaxed) {
            return LoopEnd::Interrupted(k);
        }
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
