//! `afsmc tune`: a derivative-free search of the AFSMC's gains over the robustness
//! scenarios, and the profile TOML and tables it writes.
//!
//! # Where the candidates run
//! Every candidate runs once per scenario for the base configuration's duration (20 s by
//! default), with projection and saturation on, as [`TuneOptions::evaluator`] says: in
//! process on the configuration's model (`plant.kind = "sim"` only), or in lockstep over
//! the wire on the configured plant, whatever its kind ([`Evaluator::Lockstep`]: the
//! launcher's two-process run, each run on its own instance and in its own temporary
//! folder). Both ways a run is watched by the same safety [`envelope`]: the first tick at
//! which the pendulum has fallen, a value is not finite, or u has been at the actuator
//! limit for [`ENVELOPE_SATURATED_S`] ends it, and it counts as diverged.
//!
//! # The cost
//! Per scenario s:
//!
//! ```text
//! c_s = ITSE_s(10 s) / I0  +  (TV_s / V0)²  +  10·log10(1 + P_s / P0)  +  n_s  +  Σ_c price_c
//! ```
//!
//! - ITSE_s(10 s): the ∫₀¹⁰ t·e² dt on the true state. I0 = 4.6e-6 rad²·s², the
//!   `tuned` profile's nominal target, so 1 means "on target".
//! - TV_s: the total variation of the applied u per second (t ≥ 2 s). V0 = 60 /s,
//!   the noisy target; squared, so that a calm u costs next to nothing and chattering a
//!   lot.
//! - P_s: the share of u's power above 50 Hz (t ≥ 2 s), P0 = 1e-7, a tenth of the
//!   `tuned` profile's limit: 0.4 at 1e-8, 10 at 1e-6, 63 for a u that chatters. Only
//!   where the ideal u is smooth: not with sensor noise or an encoder (P then measures
//!   the sensor, which the total variation already prices) nor with a step disturbance
//!   (which asks for a step in u).
//! - n_s: the number of ticks after 0.5 s at which u was saturated.
//! - price_c: the price of each [`Constraint`] the run breaks, 0 for each it meets:
//!   w_c·B·(1 + e/(1 + e)) for its excess e > 0 (how far it is off), with B the
//!   [`violation_unit`], above the cost of any candidate that meets every constraint,
//!   and w_c = 1, or 2·12·(the number of constraints) + 1 = 145 for a run that diverged
//!   (the pendulum fell, the cart reached the track's end, u or a metric was not finite,
//!   a state sample was rejected, the envelope ended the run, or, over the wire, the run
//!   failed): more than all the other prices of the 12 scenarios together. The
//!   performance terms of a run that diverged are dropped, and those of a run that
//!   breaks another constraint are capped at B/12, the most that a run meeting them all
//!   can cost. So a candidate that breaks a
//!   constraint costs more than any that meets them all, and one that diverged more
//!   than one that stays up; a candidate that meets them all costs what it did before
//!   the constraints were priced, bit for bit.
//!
//! J = Σ_s c_s. The optimiser, argmin's Nelder–Mead, minimises ln J over log10 of each
//! parameter (clamped to [`Parameter::bounds`]). It explores first: up to four runs from
//! the base configuration's values, each from its own seeded random simplex and with an
//! equal share of half the budget (one run, unlimited, for a budget under 12·(n + 1) with
//! n parameters), since one simplex may settle in a poor basin (from the `paper`
//! profile's gains, a u that chatters at J ≈ 300 while the good basin has J ≈ 2). It then
//! refines: it restarts around the best point found, halving the step at every restart,
//! until the budget of evaluations is spent. The search is deterministic: the same options and seed give the same evaluations, bit for bit.
//! The sensor noise of the `noisy` scenario is drawn from the configuration's `run.seed`,
//! not from the tuner's seed, so every candidate meets the same noise.
//!
//! # On every core
//! The runs of an evaluation (one per scenario) go to [`TuneOptions::threads`] threads (by
//! default one per run, the system sharing the cores), and the vertices of each first
//! simplex are evaluated together, as one batch. Each run is deterministic and on its
//! own, and the evaluations are recorded in the order the sequential search makes them,
//! so the search is the same for any number of threads.
//!
//! # Stopping and checking
//! [`TuneOptions::stop`] ends the search after the evaluation under way; the result holds
//! the best so far and says it was interrupted. The search keeps the best candidate that
//! meets every [`Constraint`] beside the best overall, and its result is the best that
//! meets them ([`TuneResult::accepted`]); only when none did is it the best overall,
//! refused. [`constraint_failures`] lists what a candidate breaks, [`refusal`] what held
//! every candidate back, and [`profile_toml`] writes both, and an interruption, into the
//! profile's header; the file it writes always loads (a table whose keys have no
//! defaults, such as `[plant.model]`, is written whole).

use std::cell::RefCell;
use std::collections::HashMap;
use std::fmt::Write as _;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use afsmc_common::flags;
use afsmc_common::fuzzy::{BasisSpec, Membership};
use afsmc_config::DisturbanceConfig;
use afsmc_config::{Config, Mode, Scenario};
use argmin::core::{
    CostFunction, Error as ArgminError, Executor, IterState, Problem, Solver, TerminationReason,
    TerminationStatus, KV,
};
use argmin::solver::neldermead::NelderMead;
use rand::{Rng as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

use crate::inprocess::{run_inprocess_streaming, Outcome};
use crate::launcher::{run_two_process, Envelope, LaunchOptions};
use crate::record::{cart_metrics, tracking_metrics, Faults, Row};

/// I0 of the cost: the nominal ITSE(10 s) target, rad²·s².
pub const ITSE_SCALE: f64 = 4.6e-6;
/// V0 of the cost: the noisy total-variation target, per second.
pub const TOTAL_VARIATION_SCALE: f64 = 60.0;
/// Saturation only counts after this time (the start-up transient may use the limit).
pub const SATURATION_FREE_S: f64 = 0.5;
/// P0 of the cost: the power share above 50 Hz at which its term is 10·log10(2).
pub const POWER_SHARE_SCALE: f64 = 1e-7;
/// The first simplex's step unless told otherwise, in decades of every parameter.
pub const DEFAULT_STEP_DECADES: f64 = 2.0;
/// The safety envelope ends a run whose u has been at the actuator limit (SATURATED) on
/// every tick for this long, after [`SATURATION_FREE_S`].
pub const ENVELOPE_SATURATED_S: f64 = 1.0;
/// Exploring runs at most.
const MAX_STARTS: usize = 4;
/// Restarts halve the step down to this.
const MIN_STEP_DECADES: f64 = 0.05;
/// Nelder–Mead has converged when the standard deviation of ln J over the simplex is below this.
const SD_TOLERANCE: f64 = 1e-4;

/// A configuration key the tuner searches.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Parameter {
    /// `controller.k1`, eq. (7).
    K1,
    /// `controller.afsmc.r1`, eq. (15).
    R1,
    /// `controller.afsmc.r2`, eq. (16).
    R2,
    /// `controller.afsmc.r3`, eq. (17).
    R3,
    /// `controller.afsmc.g-min` of the projection.
    GMin,
    /// The width of the first Gaussian of ξ's basis; the others keep their ratio to it.
    StateWidth,
    /// The width of the first Gaussian of φ's basis (ZO in the paper's); the others keep
    /// their ratio to it.
    SwitchingWidth,
    /// `controller.afsmc.theta-init`, every θ's initial value: where ĝ = θgᵀξ (+ offset)
    /// starts (and f̂, ĥ with it).
    ThetaInit,
}

impl Parameter {
    /// k1, r1, r2, r3: what `afsmc tune` searches unless told otherwise.
    pub const GAINS: [Parameter; 4] = [Parameter::K1, Parameter::R1, Parameter::R2, Parameter::R3];
    /// Every parameter, in the order of `--params`.
    pub const ALL: [Parameter; 8] = [
        Parameter::K1,
        Parameter::R1,
        Parameter::R2,
        Parameter::R3,
        Parameter::GMin,
        Parameter::StateWidth,
        Parameter::SwitchingWidth,
        Parameter::ThetaInit,
    ];

    /// The name `--params` takes.
    pub fn name(self) -> &'static str {
        match self {
            Parameter::K1 => "k1",
            Parameter::R1 => "r1",
            Parameter::R2 => "r2",
            Parameter::R3 => "r3",
            Parameter::GMin => "g-min",
            Parameter::StateWidth => "state-width",
            Parameter::SwitchingWidth => "switching-width",
            Parameter::ThetaInit => "theta-init",
        }
    }

    /// The range searched (the log-space search is clamped to it).
    pub fn bounds(self) -> (f64, f64) {
        match self {
            Parameter::K1 => (0.1, 1000.0),
            Parameter::R1 | Parameter::R2 | Parameter::R3 => (1e-3, 1e7),
            Parameter::GMin => (1e-3, 1.0),
            Parameter::StateWidth | Parameter::SwitchingWidth => (1e-3, 10.0),
            Parameter::ThetaInit => (1e-3, 10.0),
        }
    }

    /// The parameter's value in `config` (NaN for a width the basis does not have).
    pub fn get(self, config: &Config) -> f64 {
        let c = &config.controller;
        match self {
            Parameter::K1 => c.k1,
            Parameter::R1 => c.afsmc.r1,
            Parameter::R2 => c.afsmc.r2,
            Parameter::R3 => c.afsmc.r3,
            Parameter::GMin => c.afsmc.g_min,
            Parameter::StateWidth => first_width(&config.fuzzy.state_basis),
            Parameter::SwitchingWidth => first_width(&config.fuzzy.switching_basis),
            Parameter::ThetaInit => c.afsmc.theta_init,
        }
    }

    /// Sets the parameter in `config`.
    pub fn set(self, config: &mut Config, value: f64) {
        let c = &mut config.controller;
        match self {
            Parameter::K1 => c.k1 = value,
            Parameter::R1 => c.afsmc.r1 = value,
            Parameter::R2 => c.afsmc.r2 = value,
            Parameter::R3 => c.afsmc.r3 = value,
            Parameter::GMin => c.afsmc.g_min = value,
            Parameter::StateWidth => scale_widths(&mut config.fuzzy.state_basis, value),
            Parameter::SwitchingWidth => scale_widths(&mut config.fuzzy.switching_basis, value),
            Parameter::ThetaInit => c.afsmc.theta_init = value,
        }
    }
}

impl std::fmt::Display for Parameter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Parameter {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Parameter::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| {
                let names: Vec<_> = Parameter::ALL.iter().map(|p| p.name()).collect();
                format!(
                    "unknown parameter {s:?}; the parameters are {}",
                    names.join(", ")
                )
            })
    }
}

/// A scenario by its name (for `--scenarios`).
pub fn parse_scenario(s: &str) -> Result<Scenario, String> {
    Scenario::ALL
        .into_iter()
        .find(|sc| sc.name() == s)
        .ok_or_else(|| {
            let names: Vec<_> = Scenario::ALL.iter().map(|sc| sc.name()).collect();
            format!(
                "unknown scenario {s:?}; the scenarios are {}",
                names.join(", ")
            )
        })
}

fn gaussian_widths(spec: &mut BasisSpec) -> impl Iterator<Item = &mut f64> {
    spec.inputs
        .iter_mut()
        .flat_map(|i| i.terms.iter_mut())
        .filter_map(|t| match &mut t.membership {
            Membership::Gaussian { width, .. } => Some(width),
            _ => None,
        })
}

fn first_width(spec: &BasisSpec) -> f64 {
    spec.inputs
        .iter()
        .flat_map(|i| i.terms.iter())
        .find_map(|t| match t.membership {
            Membership::Gaussian { width, .. } => Some(width),
            _ => None,
        })
        .unwrap_or(f64::NAN)
}

fn scale_widths(spec: &mut BasisSpec, first: f64) {
    let factor = first / first_width(spec);
    for w in gaussian_widths(spec) {
        *w *= factor;
    }
}

/// Why a search could not run.
#[derive(Debug, thiserror::Error)]
pub enum TuneError {
    /// `--scenarios` named none.
    #[error("no scenario to tune over: name at least one of nominal, sine, step, heavy, noisy")]
    NoScenarios,
    /// `--params` named none.
    #[error("no parameter to tune: name at least one of k1, r1, r2, r3, g-min, state-width, switching-width, theta-init")]
    NoParameters,
    /// The budget cannot even evaluate the first simplex.
    #[error("--budget {budget} is too small: the first simplex of {parameters} parameters needs {needed} evaluations")]
    BudgetTooSmall {
        budget: usize,
        parameters: usize,
        needed: usize,
    },
    /// The simplex step is not a positive number of decades.
    #[error("--step {step}: the first simplex's step must be a number of decades > 0")]
    BadStep { step: f64 },
    /// A width parameter was asked for but its basis has no Gaussian term.
    #[error("--params {parameter}: the basis has no Gaussian term whose width could be tuned")]
    NoGaussian { parameter: Parameter },
    /// The base configuration (with projection and saturation on) does not validate.
    #[error(transparent)]
    Invalid(#[from] afsmc_config::ConfigError),
    /// The controller could not be built from the base configuration.
    #[error(transparent)]
    Build(#[from] afsmc_controller::law::BuildError),
    /// The optimiser stopped with an error.
    #[error("the optimiser failed: {0}")]
    Optimiser(String),
    /// The profile could not be written as TOML.
    #[error("cannot write the profile as TOML: {0}")]
    Toml(String),
    /// In-process evaluation asked for a plant that is not the configuration's model.
    #[error("the candidates can run in process only on plant.kind = \"sim\" (the configuration's model); plant.kind = \"{kind}\" is tuned in lockstep over the wire (--mode lockstep)")]
    InProcessNeedsSim { kind: String },
    /// An external plant is started by its user, one run at a time.
    #[error("plant.kind = \"external\": the candidates run one at a time (--threads 1), each on the next instance <prefix>-1, -2, …, where the plant must be started")]
    ExternalInParallel,
    /// Stopped before the first candidate was evaluated: there is nothing to write.
    #[error("interrupted before the first evaluation finished: no profile to write")]
    InterruptedBeforeFirst,
}

/// What one scenario's run of a candidate gave.
#[derive(Clone, Debug, PartialEq)]
pub struct ScenarioScore {
    pub scenario: Scenario,
    /// ITSE over 10 s (over the whole run if the configured duration is shorter); NaN if
    /// the pendulum fell before 10 s.
    pub itse_10s: f64,
    pub itse_20s: Option<f64>,
    /// Total variation of the applied u per second, t ≥ 2 s.
    pub u_total_variation_per_s: f64,
    /// u's power share above 50 Hz, t ≥ 2 s.
    pub u_power_share_above_50hz: f64,
    pub saturated_ticks_after_0_5s: u64,
    /// The raw ĝ's minimum over the run.
    pub min_g_hat: f64,
    /// How far and how long the raw ĝ was below g-min: ∫ max(0, 1 − ĝ/g-min) dt over the
    /// answered ticks, in s (0 when ĝ ≥ g-min throughout).
    pub g_hat_shortfall_s: f64,
    pub projection_ticks: u64,
    /// Ticks with the cart beyond its soft limit (`limits.cart-position-m`, flag
    /// CART_LIMIT).
    pub cart_soft_limit_ticks: u64,
    /// The fraction of the configured run that was completed (1 for a whole run).
    pub completed: f64,
    /// Why the run counts as diverged, if it does.
    pub diverged: Option<String>,
    /// c_s of the cost (module doc).
    pub cost: f64,
}

/// One candidate: its parameter values and what every scenario gave.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluation {
    /// In the order of [`TuneOptions::parameters`].
    pub values: Vec<f64>,
    /// In the order of [`TuneOptions::scenarios`].
    pub scores: Vec<ScenarioScore>,
    /// J = Σ c_s.
    pub cost: f64,
}

impl Evaluation {
    /// The score of one scenario, if it was run.
    pub fn score(&self, scenario: Scenario) -> Option<&ScenarioScore> {
        self.scores.iter().find(|s| s.scenario == scenario)
    }

    /// No scenario diverged.
    pub fn robust(&self) -> bool {
        self.scores.iter().all(|s| s.diverged.is_none())
    }
}

/// What `afsmc tune` searches, over what, and for how long.
#[derive(Clone, Debug)]
pub struct TuneOptions {
    /// The starting point and everything not searched (the plant, the reference, …).
    pub base: Config,
    pub scenarios: Vec<Scenario>,
    pub parameters: Vec<Parameter>,
    /// The number of cost evaluations (each runs every scenario once).
    pub budget: usize,
    /// Seeds the simplexes of the search.
    pub seed: u64,
    /// The first simplex's step, in decades of every parameter (restarts halve it).
    pub step_decades: f64,
    /// Threads that run the scenarios of the candidates (0: one per run, the system
    /// shares the cores). The result does not depend on it.
    pub threads: usize,
    /// Raised (by SIGINT or SIGTERM): the search stops after the evaluation under way and
    /// returns the best so far, marked interrupted.
    pub stop: Arc<AtomicBool>,
    /// Where every candidate runs: in this process or on the configured plant over the wire.
    pub evaluator: Evaluator,
}

/// Where the candidates run.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum Evaluator {
    /// In this process, on the configuration's model of the plant (`plant-sim`'s
    /// equations, `[plant.model]`): what lockstep over the wire with `plant.kind = "sim"`
    /// gives bit for bit, many times faster. Refused for any other plant kind.
    #[default]
    InProcess,
    /// Each run in lockstep over the wire on the configured plant (`plant.kind` sim,
    /// command or external), as `afsmc run --mode lockstep` runs it, on its own instance
    /// `<instance>-<n>` (n = 1, 2, … in the order the runs start) and in its own
    /// temporary folder, removed after the run.
    Lockstep {
        /// The prefix of the runs' instance names.
        instance: String,
    },
}

impl Evaluator {
    /// "in process" or "lockstep over the wire".
    pub fn describe(&self) -> &'static str {
        match self {
            Evaluator::InProcess => "in process",
            Evaluator::Lockstep { .. } => "lockstep over the wire",
        }
    }
}

/// One evaluation's progress report.
#[derive(Clone, Copy, Debug)]
pub struct Progress<'a> {
    /// 1-based index of this evaluation.
    pub evaluation: usize,
    pub budget: usize,
    /// 0-based index of the Nelder–Mead run this evaluation belongs to.
    pub run: usize,
    /// The run explores from the base point (else it refines the best so far).
    pub exploring: bool,
    pub parameters: &'a [Parameter],
    pub current: &'a Evaluation,
    pub best: &'a Evaluation,
    /// This evaluation is a new best.
    pub improved: bool,
}

/// The search's result.
#[derive(Clone, Debug)]
pub struct TuneResult {
    pub parameters: Vec<Parameter>,
    pub scenarios: Vec<Scenario>,
    /// The base configuration's values (with projection and saturation on).
    pub before: Evaluation,
    /// The result: the candidate of lowest J among those that meet every [`Constraint`],
    /// or, if none did, the lowest J of all ([`TuneResult::accepted`] is then false).
    pub best: Evaluation,
    /// `best` meets every constraint.
    pub accepted: bool,
    /// The lowest J of all the evaluations (the same as `best` whenever a candidate that
    /// meets every constraint was found: each one broken costs more than any met).
    pub best_overall: Evaluation,
    /// Every evaluation, in order.
    pub evaluations: Vec<Evaluation>,
    /// Nelder–Mead runs (exploring and refining).
    pub runs: usize,
    /// The base configuration with the best values, projection and saturation on.
    pub config: Config,
    /// The search was stopped (`TuneOptions::stop`) before its budget was spent: `best`
    /// is the best so far.
    pub interrupted: bool,
    /// The budget the search was given.
    pub budget: usize,
}

/// The configuration of a candidate: `base` with `values`, projection and saturation on.
pub fn candidate(base: &Config, parameters: &[Parameter], values: &[f64]) -> Config {
    let mut config = base.clone();
    for (p, v) in parameters.iter().zip(values) {
        p.set(&mut config, *v);
    }
    config.controller.afsmc.projection = true;
    config.controller.afsmc.saturation = true;
    config
}

/// Scores one finished run of `config` (the configuration it ran with, scenario applied).
pub fn score_run(config: &Config, outcome: &Outcome) -> ScenarioScore {
    score_rows(
        config,
        &outcome.rows,
        &outcome.faults,
        outcome.fallen_at,
        None,
    )
}

/// The safety envelope of a candidate's run (in process and over the wire alike): the
/// first row at which the pendulum has fallen (|x1| beyond `limits.fallen-angle-rad`), a
/// state or u is not finite, or u has been at the actuator limit on every tick for
/// [`ENVELOPE_SATURATED_S`] after [`SATURATION_FREE_S`], ends the run, and says why.
pub fn envelope(config: &Config) -> impl FnMut(&Row) -> Option<String> + Send + 'static {
    let fallen_angle = config.limits.fallen_angle_rad;
    let period_s = config.period_s();
    let limit_ticks = (ENVELOPE_SATURATED_S / period_s).round().max(1.0) as u64;
    let mut saturated_since: Option<(u64, f64)> = None;
    move |row: &Row| {
        let u = row.controller.map_or(0.0, |c| c.u);
        if !(row.x1.is_finite() && row.x2.is_finite() && row.u_applied.is_finite() && u.is_finite())
        {
            return Some(format!(
                "a value was not finite at t = {} s (x1 = {}, x2 = {}, u = {}, applied u = {})",
                row.t, row.x1, row.x2, u, row.u_applied
            ));
        }
        if row.flags & flags::FALLEN != 0 || row.x1.abs() > fallen_angle {
            return Some(format!("fell at t = {} s", row.t));
        }
        if row.t > SATURATION_FREE_S && row.flags & flags::SATURATED != 0 {
            let (k0, t0) = *saturated_since.get_or_insert((row.k, row.t));
            if row.k + 1 - k0 >= limit_ticks {
                return Some(format!(
                    "u was at the actuator limit on every tick for {ENVELOPE_SATURATED_S} s (t = {t0} … {} s)",
                    row.t
                ));
            }
        } else {
            saturated_since = None;
        }
        None
    }
}

/// Scores a run's rows; `aborted` is the safety envelope's reason, if it ended the run.
fn score_rows(
    config: &Config,
    rows: &[Row],
    faults: &Faults,
    fallen_at: Option<u64>,
    aborted: Option<String>,
) -> ScenarioScore {
    let metrics = tracking_metrics(config, rows);
    let cart = cart_metrics(config, rows);
    let saturated_ticks_after_0_5s = rows
        .iter()
        .filter(|r| r.t > SATURATION_FREE_S && r.flags & flags::SATURATED != 0)
        .count() as u64;
    let cut = aborted.is_some();
    let itse_10s = match (metrics.itse_10s, fallen_at.is_some() || cut) {
        (Some(v), _) => v,
        // A run shorter than 10 s (a quick search): ITSE over all of it.
        (None, false) => itse_whole_run(config, rows),
        (None, true) => f64::NAN,
    };
    let total_variation = metrics.u_total_variation_per_s.unwrap_or(f64::NAN);
    let ticks = afsmc_common::time::tick_count(config.run.duration_s, config.timing.period_ns);
    let f = faults;
    let diverged = if let Some(why) = aborted {
        Some(why)
    } else if let Some(k) = fallen_at {
        Some(format!(
            "fell at t = {} s",
            afsmc_common::time::tick_time_s(k, config.timing.period_ns)
        ))
    } else if let Some(k) = cart.track_end_tick {
        Some(format!(
            "the cart reached the end of its track at t = {} s",
            afsmc_common::time::tick_time_s(k, config.timing.period_ns)
        ))
    } else if f.non_finite_controls > 0 {
        Some(format!("{} controls not finite", f.non_finite_controls))
    } else if f.rejected_samples > 0 {
        Some(format!("{} state samples rejected", f.rejected_samples))
    } else if !itse_10s.is_finite() || !total_variation.is_finite() {
        Some("a metric is not finite".into())
    } else {
        None
    };
    let power_share = metrics.u_power_share_above_50hz.unwrap_or(f64::NAN);
    let g_min = config.controller.afsmc.g_min;
    let period_s = config.period_s();
    let g_hat_shortfall_s = rows
        .iter()
        .filter_map(|r| r.controller)
        .map(|c| (1.0 - c.g_hat / g_min).max(0.0) * period_s)
        .sum();
    let completed = if diverged.is_some() {
        (rows.len().saturating_sub(1) as f64 / ticks.max(1) as f64).min(1.0)
    } else {
        1.0
    };
    let mut score = ScenarioScore {
        scenario: config.run.scenario,
        itse_10s,
        itse_20s: metrics.itse_20s,
        u_total_variation_per_s: total_variation,
        u_power_share_above_50hz: power_share,
        saturated_ticks_after_0_5s,
        min_g_hat: metrics.min_g_hat.unwrap_or(f64::NAN),
        g_hat_shortfall_s,
        projection_ticks: f.projection_active_ticks,
        cart_soft_limit_ticks: cart.soft_limit_ticks,
        completed,
        diverged,
        cost: 0.0,
    };
    score.cost = scenario_cost(config, &score);
    score
}

/// c_s of the cost (module doc): the performance terms of a run that did not diverge,
/// plus the price of every [`Constraint`] it breaks.
pub fn scenario_cost(config: &Config, score: &ScenarioScore) -> f64 {
    let performance = if score.diverged.is_some() {
        0.0
    } else {
        let chattering = if !smooth(config) || !score.u_power_share_above_50hz.is_finite() {
            0.0
        } else {
            10.0 * (1.0 + score.u_power_share_above_50hz / POWER_SHARE_SCALE).log10()
        };
        score.itse_10s / ITSE_SCALE
            + (score.u_total_variation_per_s / TOTAL_VARIATION_SCALE).powi(2)
            + chattering
            + score.saturated_ticks_after_0_5s as f64
    };
    let prices: Vec<f64> = Constraint::ALL
        .iter()
        .map(|c| c.price(config, c.excess(config, score)))
        .collect();
    // A run that breaks a constraint: its performance terms at most what those of a run
    // that meets them all can be (they rarely come near), so that its prices order it.
    let performance = if prices.iter().any(|p| *p > 0.0) {
        performance.min(accepted_scenario_bound(config))
    } else {
        performance
    };
    prices
        .into_iter()
        .fold(performance, |sum, price| sum + price)
}

/// ∫ t·e² dt over every row, by the trapezoid rule (the ITSE, for a short run).
fn itse_whole_run(config: &Config, rows: &[Row]) -> f64 {
    let h = config.period_s();
    rows.windows(2)
        .map(|w| 0.5 * h * (w[0].t * w[0].e * w[0].e + w[1].t * w[1].e * w[1].e))
        .sum()
}

/// Runs `config` in every scenario, in parallel, in process, and scores each run.
pub fn evaluate(config: &Config, scenarios: &[Scenario]) -> Vec<ScenarioScore> {
    let runner = Runner::new(&Evaluator::InProcess, Arc::new(AtomicBool::new(false)));
    evaluate_batch(&runner, std::slice::from_ref(config), scenarios, 0)
        .pop()
        .unwrap_or_default()
}

/// What runs one candidate in one scenario: the evaluator, the count of runs started
/// over the wire (each its own instance) and the stop flag.
#[derive(Debug)]
pub struct Runner {
    evaluator: Evaluator,
    started: AtomicUsize,
    stop: Arc<AtomicBool>,
}

impl Runner {
    pub fn new(evaluator: &Evaluator, stop: Arc<AtomicBool>) -> Self {
        Self {
            evaluator: evaluator.clone(),
            started: AtomicUsize::new(0),
            stop,
        }
    }

    /// Runs over the wire started so far.
    pub fn runs_started(&self) -> usize {
        self.started.load(Ordering::Relaxed)
    }
}

/// Runs every candidate of `configs` in every scenario with `runner`, on `threads`
/// threads (0: one per run), and scores each run: one list of scores per candidate, in
/// the order of `scenarios`. Each run is independent and deterministic, so the scores
/// do not depend on the number of threads nor on which thread ran what.
pub fn evaluate_batch(
    runner: &Runner,
    configs: &[Config],
    scenarios: &[Scenario],
    threads: usize,
) -> Vec<Vec<ScenarioScore>> {
    let jobs = configs.len() * scenarios.len();
    let job = |j: usize| {
        let scenario = scenarios[j % scenarios.len()];
        (scenario, &configs[j / scenarios.len()])
    };
    let workers = if threads == 0 {
        jobs
    } else {
        threads.min(jobs)
    };
    let slots: Vec<Mutex<Option<ScenarioScore>>> = (0..jobs).map(|_| Mutex::new(None)).collect();
    if workers <= 1 {
        for (j, slot) in slots.iter().enumerate() {
            let (scenario, config) = job(j);
            store(slot, evaluate_caught(runner, config, scenario));
        }
    } else {
        let next = AtomicUsize::new(0);
        std::thread::scope(|scope| {
            for _ in 0..workers {
                scope.spawn(|| loop {
                    let j = next.fetch_add(1, Ordering::Relaxed);
                    if j >= jobs {
                        break;
                    }
                    let (scenario, config) = job(j);
                    store(&slots[j], evaluate_caught(runner, config, scenario));
                });
            }
        });
    }
    let mut scores = slots.into_iter().enumerate().map(|(j, slot)| {
        let score = slot.into_inner().ok().flatten();
        let (scenario, config) = job(j);
        score.unwrap_or_else(|| failed(config, scenario, "the run panicked".into()))
    });
    (0..configs.len())
        .map(|_| scores.by_ref().take(scenarios.len()).collect())
        .collect()
}

/// One run, a panic in it scored as a failed run (the search goes on).
fn evaluate_caught(runner: &Runner, config: &Config, scenario: Scenario) -> ScenarioScore {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        evaluate_one(runner, config, scenario)
    }))
    .unwrap_or_else(|_| failed(config, scenario, "the run panicked".into()))
}

fn store(slot: &Mutex<Option<ScenarioScore>>, score: ScenarioScore) {
    if let Ok(mut s) = slot.lock() {
        *s = Some(score);
    }
}

/// A run that failed before it gave any row: diverged at once (`config`: the candidate's).
fn failed(config: &Config, scenario: Scenario, why: String) -> ScenarioScore {
    let mut score = ScenarioScore {
        scenario,
        itse_10s: f64::NAN,
        itse_20s: None,
        u_total_variation_per_s: f64::NAN,
        u_power_share_above_50hz: f64::NAN,
        saturated_ticks_after_0_5s: 0,
        min_g_hat: f64::NAN,
        g_hat_shortfall_s: 0.0,
        projection_ticks: 0,
        cart_soft_limit_ticks: 0,
        completed: 0.0,
        diverged: Some(why),
        cost: 0.0,
    };
    score.cost = scenario_cost(config, &score);
    score
}

fn evaluate_one(runner: &Runner, base: &Config, scenario: Scenario) -> ScenarioScore {
    let mut config = base.clone();
    config.apply_scenario(scenario);
    match &runner.evaluator {
        Evaluator::InProcess => {
            config.run.mode = Mode::Inprocess;
            if let Err(e) = config.validate() {
                return failed(&config, scenario, format!("invalid: {e}"));
            }
            evaluate_inprocess(&config, scenario)
        }
        Evaluator::Lockstep { instance } => {
            let n = runner.started.fetch_add(1, Ordering::Relaxed) + 1;
            evaluate_lockstep(config, scenario, &format!("{instance}-{n}"), &runner.stop)
        }
    }
}

/// One run in process, inside the safety envelope.
fn evaluate_inprocess(config: &Config, scenario: Scenario) -> ScenarioScore {
    let mut check = envelope(config);
    let mut aborted = None;
    let mut rows = Vec::with_capacity(config.plant_tick().last_tick() as usize + 1);
    let outcome = run_inprocess_streaming(config, &AtomicBool::new(false), |row| {
        rows.push(*row);
        aborted = check(row);
        aborted.is_none()
    });
    match outcome {
        Ok(outcome) => score_rows(config, &rows, &outcome.faults, outcome.fallen_at, aborted),
        Err(e) => failed(config, scenario, e.to_string()),
    }
}

/// One run in lockstep over the wire on the configured plant, on `instance`, in a
/// temporary folder removed afterwards, inside the safety envelope.
fn evaluate_lockstep(
    mut config: Config,
    scenario: Scenario,
    instance: &str,
    stop: &AtomicBool,
) -> ScenarioScore {
    config.run.mode = Mode::Lockstep;
    // The recording starts at tick 0; no θ checkpoint, no restart: one run, scored whole.
    config.timing.wait_for_telemetry_subscriber = true;
    config.controller.checkpoint_file.clear();
    config.controller.resume_from_checkpoint = false;
    config.supervision.restart = false;
    if let Err(e) = config.validate() {
        return failed(&config, scenario, format!("invalid: {e}"));
    }
    let dir = std::env::temp_dir().join(format!("afsmc-{instance}"));
    let _ = std::fs::remove_dir_all(&dir);
    if let Err(e) = std::fs::create_dir_all(&dir) {
        return failed(
            &config,
            scenario,
            format!("cannot create {}: {e}", dir.display()),
        );
    }
    let config_path = dir.join("config.toml");
    let score = match std::fs::write(&config_path, config.to_toml()) {
        Err(e) => failed(
            &config,
            scenario,
            format!("cannot write {}: {e}", config_path.display()),
        ),
        Ok(()) => {
            let options = LaunchOptions {
                keep_rows: true,
                envelope: Some(Envelope(Box::new(envelope(&config)))),
                ..LaunchOptions::default()
            };
            match run_two_process(&config, &config_path, &dir, instance, None, options, stop) {
                Err(e) => failed(&config, scenario, format!("{e:#}")),
                Ok(o) => {
                    let lost = o.timing.lost_telemetry_rows;
                    if o.interrupted && o.aborted.is_none() {
                        failed(&config, scenario, "interrupted by a signal".into())
                    } else if let (Some(why), None, None) = (&o.failure, &o.aborted, o.fallen_at) {
                        failed(&config, scenario, plant_said(why, &dir))
                    } else if lost > 0 {
                        failed(
                            &config,
                            scenario,
                            format!("{lost} telemetry rows were lost"),
                        )
                    } else {
                        score_rows(&config, &o.rows, &o.faults, o.fallen_at, o.aborted)
                    }
                }
            }
        }
    };
    let _ = std::fs::remove_dir_all(&dir);
    score
}

/// `why`, with the last line of the plant's log if it wrote one (the folder goes).
fn plant_said(why: &str, dir: &std::path::Path) -> String {
    let log = std::fs::read_to_string(dir.join("plant.log")).unwrap_or_default();
    match log.lines().rev().find(|l| !l.trim().is_empty()) {
        Some(line) => format!("{why}; plant.log ends: {}", line.trim()),
        None => why.to_string(),
    }
}

/// The search's shared state: every evaluation, a cache by parameter bits, the progress sink.
struct Search<'a> {
    options: &'a TuneOptions,
    runner: Runner,
    evaluations: Vec<Evaluation>,
    cache: HashMap<Vec<u64>, f64>,
    /// The lowest J so far.
    best: usize,
    /// The lowest J so far among the candidates that meet every constraint.
    best_accepted: Option<usize>,
    run: usize,
    exploring: bool,
    progress: &'a mut dyn FnMut(&Progress),
}

impl Search<'_> {
    /// log10 coordinates → clamped values.
    fn values(&self, x: &[f64]) -> Vec<f64> {
        self.options
            .parameters
            .iter()
            .zip(x)
            .map(|(p, v)| {
                let (lo, hi) = p.bounds();
                significant(10f64.powf(v.clamp(lo.log10(), hi.log10())))
            })
            .collect()
    }

    fn key(values: &[f64]) -> Vec<u64> {
        values.iter().map(|v| v.to_bits()).collect()
    }

    /// No more evaluations: the budget is spent or the search was stopped.
    fn closed(&self) -> bool {
        self.evaluations.len() >= self.options.budget || self.options.stop.load(Ordering::Relaxed)
    }

    /// Evaluates, in parallel, the points among `xs` that [`Search::ln_cost`] would
    /// evaluate if called on each in order (not cached, not repeated, within the budget),
    /// and records them in that order, as it would. The calls that follow then find
    /// every one in the cache: the search is the same, evaluation for evaluation.
    fn prefetch(&mut self, xs: &[Vec<f64>]) {
        let mut batch: Vec<Vec<f64>> = Vec::new();
        for x in xs {
            let values = self.values(x);
            if self.evaluations.len() + batch.len() >= self.options.budget {
                break;
            }
            if self.cache.contains_key(&Self::key(&values)) || batch.contains(&values) {
                continue;
            }
            batch.push(values);
        }
        if batch.len() < 2 || self.options.stop.load(Ordering::Relaxed) {
            return;
        }
        let configs: Vec<Config> = batch
            .iter()
            .map(|v| candidate(&self.options.base, &self.options.parameters, v))
            .collect();
        let scores = evaluate_batch(
            &self.runner,
            &configs,
            &self.options.scenarios,
            self.options.threads,
        );
        for (values, scores) in batch.into_iter().zip(scores) {
            self.record(values, scores);
        }
    }

    fn ln_cost(&mut self, x: &[f64]) -> f64 {
        let values = self.values(x);
        if let Some(c) = self.cache.get(&Self::key(&values)) {
            return *c;
        }
        if self.closed() {
            // Spent: Nelder–Mead's last shrink sees the rest as infinitely bad.
            return f64::INFINITY;
        }
        let config = candidate(&self.options.base, &self.options.parameters, &values);
        let scores = evaluate_batch(
            &self.runner,
            std::slice::from_ref(&config),
            &self.options.scenarios,
            self.options.threads,
        )
        .pop()
        .unwrap_or_default();
        self.record(values, scores)
    }

    /// Adds an evaluation (in the cache, the list, the best, the progress) and returns
    /// its ln J.
    fn record(&mut self, values: Vec<f64>, scores: Vec<ScenarioScore>) -> f64 {
        let key = Self::key(&values);
        let cost: f64 = scores.iter().map(|s| s.cost).sum();
        let ln = if cost.is_nan() { f64::MAX } else { cost.ln() };
        self.cache.insert(key, ln);
        let config = candidate(&self.options.base, &self.options.parameters, &values);
        let evaluation = Evaluation {
            values,
            scores,
            cost,
        };
        let accepted = meets_constraints(&config, &evaluation);
        self.evaluations.push(evaluation);
        let index = self.evaluations.len() - 1;
        let improved = index == 0 || cost < self.evaluations[self.best].cost;
        if improved {
            self.best = index;
        }
        if accepted
            && self
                .best_accepted
                .is_none_or(|b| cost < self.evaluations[b].cost)
        {
            self.best_accepted = Some(index);
        }
        (self.progress)(&Progress {
            evaluation: index + 1,
            budget: self.options.budget,
            run: self.run,
            exploring: self.exploring,
            parameters: &self.options.parameters,
            current: &self.evaluations[index],
            best: &self.evaluations[self.best],
            improved,
        });
        ln
    }
}

/// `v` to 4 significant digits, as the nearest f64 to that decimal: the profile then
/// holds short numbers, and exactly the values that were evaluated.
fn significant(v: f64) -> f64 {
    format!("{v:.3e}").parse().unwrap_or(v)
}

/// argmin's view of the search: ln J of a point in log10 space.
struct Objective<'s, 'a> {
    search: &'s RefCell<Search<'a>>,
}

impl CostFunction for Objective<'_, '_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, x: &Vec<f64>) -> Result<f64, ArgminError> {
        Ok(self.search.borrow_mut().ln_cost(x))
    }
}

type NmState = IterState<Vec<f64>, (), (), (), (), f64>;

/// Nelder–Mead that also stops when its share of the budget is spent.
struct WithinBudget<'s, 'a> {
    inner: NelderMead<Vec<f64>, f64>,
    /// The first simplex, evaluated in parallel before Nelder–Mead asks for it.
    vertices: Vec<Vec<f64>>,
    search: &'s RefCell<Search<'a>>,
    /// Stop once this many evaluations (of the whole search) are done.
    limit: usize,
}

impl<'s, 'a> Solver<Objective<'s, 'a>, NmState> for WithinBudget<'s, 'a> {
    fn name(&self) -> &str {
        "Nelder-Mead within a budget of evaluations"
    }

    fn init(
        &mut self,
        problem: &mut Problem<Objective<'s, 'a>>,
        state: NmState,
    ) -> Result<(NmState, Option<KV>), ArgminError> {
        self.search.borrow_mut().prefetch(&self.vertices);
        self.inner.init(problem, state)
    }

    fn next_iter(
        &mut self,
        problem: &mut Problem<Objective<'s, 'a>>,
        state: NmState,
    ) -> Result<(NmState, Option<KV>), ArgminError> {
        self.inner.next_iter(problem, state)
    }

    fn terminate(&mut self, state: &NmState) -> TerminationStatus {
        let search = self.search.borrow();
        if search.evaluations.len() >= self.limit || search.options.stop.load(Ordering::Relaxed) {
            return TerminationStatus::Terminated(TerminationReason::SolverExit(
                "this run's share of the budget is spent".into(),
            ));
        }
        drop(search);
        <NelderMead<Vec<f64>, f64> as Solver<Objective<'s, 'a>, NmState>>::terminate(
            &mut self.inner,
            state,
        )
    }
}

/// A seeded simplex around `center`: vertex i steps `step` decades along axis i (random
/// sign), with a jitter of up to a fifth of the step on the other axes.
fn simplex(center: &[f64], step: f64, rng: &mut ChaCha8Rng) -> Vec<Vec<f64>> {
    let mut vertices = vec![center.to_vec()];
    for i in 0..center.len() {
        let mut v = center.to_vec();
        for (j, x) in v.iter_mut().enumerate() {
            if i == j {
                *x += if rng.gen::<bool>() { step } else { -step };
            } else {
                *x += rng.gen_range(-0.2..=0.2) * step;
            }
        }
        vertices.push(v);
    }
    vertices
}

/// Keeps the memory a run frees for the next run, in whichever thread it runs.
///
/// Each in-process run allocates its rows (2.7 MB for 20 s) and its metrics' series
/// afresh. With glibc's defaults, in the worker threads' heaps blocks this large are
/// mapped for a run and given back after it, so every run faults its pages in again: a
/// `--budget 60` search had 195,000 page faults on two threads, against 3,600 on one.
/// Fixed mapping and trimming thresholds keep the blocks in the heaps: 6,000 faults on
/// two threads. (The search's result does not depend on where its memory comes from.)
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; the values are in range.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 512 << 20);
    }
}

/// Searches the parameters; `progress` hears of every evaluation.
pub fn tune(
    options: &TuneOptions,
    progress: &mut dyn FnMut(&Progress),
) -> Result<TuneResult, TuneError> {
    if options.scenarios.is_empty() {
        return Err(TuneError::NoScenarios);
    }
    let n = options.parameters.len();
    if n == 0 {
        return Err(TuneError::NoParameters);
    }
    keep_freed_memory();
    if !(options.step_decades > 0.0 && options.step_decades.is_finite()) {
        return Err(TuneError::BadStep {
            step: options.step_decades,
        });
    }
    if options.budget < n + 1 {
        return Err(TuneError::BudgetTooSmall {
            budget: options.budget,
            parameters: n,
            needed: n + 1,
        });
    }
    match (&options.evaluator, options.base.plant.kind) {
        (Evaluator::InProcess, kind) if kind != afsmc_config::PlantKind::Sim => {
            return Err(TuneError::InProcessNeedsSim {
                kind: kind.name().into(),
            })
        }
        (Evaluator::Lockstep { .. }, afsmc_config::PlantKind::External) if options.threads != 1 => {
            return Err(TuneError::ExternalInParallel)
        }
        _ => {}
    }
    for &parameter in &options.parameters {
        if !parameter.get(&options.base).is_finite() {
            return Err(TuneError::NoGaussian { parameter });
        }
    }
    let start: Vec<f64> = options
        .parameters
        .iter()
        .map(|p| {
            let (lo, hi) = p.bounds();
            p.get(&options.base).clamp(lo, hi).log10()
        })
        .collect();
    let first = candidate(
        &options.base,
        &options.parameters,
        &start
            .iter()
            .map(|x| significant(10f64.powf(*x)))
            .collect::<Vec<_>>(),
    );
    first.validate()?;
    afsmc_controller::law::AnyController::from_config(&first)?;

    let search = RefCell::new(Search {
        options,
        runner: Runner::new(&options.evaluator, Arc::clone(&options.stop)),
        evaluations: Vec::with_capacity(options.budget),
        cache: HashMap::new(),
        best: 0,
        best_accepted: None,
        run: 0,
        exploring: true,
        progress,
    });
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let spent = || search.borrow().evaluations.len();
    let mut runs = 0;
    let mut nelder_mead = |center: &[f64], step: f64, limit: usize| -> Result<(), TuneError> {
        search.borrow_mut().run = runs;
        let vertices = simplex(center, step, &mut rng);
        let solver = WithinBudget {
            inner: NelderMead::new(vertices.clone())
                .with_sd_tolerance(SD_TOLERANCE)
                .map_err(|e| TuneError::Optimiser(e.to_string()))?,
            vertices,
            search: &search,
            limit,
        };
        Executor::new(Objective { search: &search }, solver)
            .configure(|state| state.max_iters(options.budget as u64))
            .run()
            .map_err(|e| TuneError::Optimiser(e.to_string()))?;
        runs += 1;
        Ok(())
    };
    let best_point = || -> Vec<f64> {
        let s = search.borrow();
        s.evaluations[s.best]
            .values
            .iter()
            .map(|v| v.log10())
            .collect()
    };

    // Explore: runs from the base point, each with its own simplex and share.
    let stopped = || options.stop.load(Ordering::Relaxed);
    let starts = (options.budget / (12 * (n + 1))).clamp(1, MAX_STARTS);
    let share = options.budget / (2 * starts);
    for _ in 0..starts {
        if stopped() {
            break;
        }
        let limit = if starts == 1 {
            options.budget
        } else {
            (spent() + share).min(options.budget)
        };
        // Every run after the first re-uses the cached centre: n new evaluations at least.
        if spent() + n > limit {
            break;
        }
        nelder_mead(&start, options.step_decades, limit)?;
    }
    // Refine: restarts around the best point, halving the step.
    search.borrow_mut().exploring = false;
    let mut step = options.step_decades;
    while spent() + n < options.budget && !stopped() {
        step = (step * 0.5).max(MIN_STEP_DECADES);
        nelder_mead(&best_point(), step, options.budget)?;
    }
    let s = search.into_inner();
    if s.evaluations.is_empty() {
        return Err(TuneError::InterruptedBeforeFirst);
    }
    let interrupted = stopped() && s.evaluations.len() < options.budget;
    let best_overall = s.evaluations[s.best].clone();
    let best = s
        .best_accepted
        .map_or_else(|| best_overall.clone(), |b| s.evaluations[b].clone());
    let before = s.evaluations[0].clone();
    Ok(TuneResult {
        accepted: s.best_accepted.is_some(),
        best_overall,
        interrupted,
        budget: options.budget,
        parameters: options.parameters.clone(),
        scenarios: options.scenarios.clone(),
        config: candidate(&options.base, &options.parameters, &best.values),
        before,
        best,
        evaluations: s.evaluations,
        runs,
    })
}

/// The most u may vary, per second, in any scenario (the cost's V0, the noisy target).
pub const MAX_TOTAL_VARIATION_PER_S: f64 = TOTAL_VARIATION_SCALE;
/// The largest share of u's power above 50 Hz where the ideal u is smooth (ten times the
/// cost's P0: the `tuned` profile's limit).
pub const MAX_POWER_SHARE_ABOVE_50HZ: f64 = 10.0 * POWER_SHARE_SCALE;

/// A constraint a candidate must meet in every scenario to be accepted. This one list is
/// both what the acceptance checks ([`constraint_failures`]) and what the cost prices
/// ([`scenario_cost`]): a new constraint is a new variant, with its measure, its limit
/// and its words here, and nothing else to change.
///
/// Each constraint has an excess in every scenario's run ([`Constraint::excess`]): 0 when
/// the run meets it, a positive figure of how far it is off when not. Its price in the
/// cost is 0 when met, else `weight · B · (1 + e/(1 + e))` for excess e, with B (the
/// [`violation_unit`]) above the cost of any candidate that meets every constraint. So a
/// candidate that breaks a constraint costs more than any that breaks none, the search
/// still sees which of two such candidates is nearer, and a run that diverged (whose
/// weight is above the sum of the others' prices) costs more than one that stays up.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Constraint {
    /// The run completes: no fall, every value finite, no state sample rejected, not
    /// ended by the safety envelope (excess: 2 − the completed fraction).
    Completes,
    /// u varies by less than [`MAX_TOTAL_VARIATION_PER_S`] (t ≥ 2 s; excess: TV/limit).
    TotalVariation,
    /// Where the ideal u is smooth (no sensor noise, no encoder, no step in d), less than
    /// [`MAX_POWER_SHARE_ABOVE_50HZ`] of u's power lies above 50 Hz (excess: share/limit).
    PowerAbove50Hz,
    /// u is never saturated after [`SATURATION_FREE_S`] (excess: the saturated time, s).
    NoLateSaturation,
    /// The raw ĝ stays at or above g-min (a raw ĝ at or below 0 turns the control's sign
    /// around; one between 0 and g-min is only held up by the projection). Excess: how
    /// far and how long, ∫ max(0, 1 − ĝ/g-min) dt in s.
    GHatAboveGMin,
    /// The cart stays within its soft limit (`limits.cart-position-m`): a candidate whose
    /// cart needs the guard fails (excess: the time beyond it, s). The track's end itself
    /// ends the run, which then did not complete.
    CartWithinSoftLimit,
}

impl Constraint {
    /// Every constraint, in the order the failures are listed.
    pub const ALL: [Constraint; 6] = [
        Constraint::Completes,
        Constraint::TotalVariation,
        Constraint::PowerAbove50Hz,
        Constraint::NoLateSaturation,
        Constraint::GHatAboveGMin,
        Constraint::CartWithinSoftLimit,
    ];

    /// In a few words.
    pub fn describe(self) -> &'static str {
        match self {
            Constraint::Completes => "the run completes (no fall, nothing non-finite)",
            Constraint::TotalVariation => "u varies by less than the limit per second",
            Constraint::PowerAbove50Hz => "u's power above 50 Hz below the limit",
            Constraint::NoLateSaturation => "u never saturated after the start",
            Constraint::GHatAboveGMin => "the raw ĝ at or above g-min",
            Constraint::CartWithinSoftLimit => "the cart within its soft limit",
        }
    }

    /// The constraint applies to this run (`config`: the scenario's): only a run that did
    /// not diverge is held to the others, and the power share only where u should be smooth.
    fn applies(self, config: &Config, score: &ScenarioScore) -> bool {
        match self {
            Constraint::Completes => true,
            _ if score.diverged.is_some() => false,
            Constraint::PowerAbove50Hz => smooth(config),
            _ => true,
        }
    }

    /// 0 when the run (of `config`, the scenario's) meets the constraint; how far it is
    /// off, > 0, when not.
    pub fn excess(self, config: &Config, score: &ScenarioScore) -> f64 {
        if !self.applies(config, score) {
            return 0.0;
        }
        let ratio = |value: f64, limit: f64| match value < limit {
            true => 0.0,
            false if value.is_finite() => value / limit,
            false => 1.0,
        };
        match self {
            Constraint::Completes => match score.diverged {
                Some(_) => 2.0 - score.completed,
                None => 0.0,
            },
            Constraint::TotalVariation => {
                ratio(score.u_total_variation_per_s, MAX_TOTAL_VARIATION_PER_S)
            }
            Constraint::PowerAbove50Hz => {
                ratio(score.u_power_share_above_50hz, MAX_POWER_SHARE_ABOVE_50HZ)
            }
            Constraint::NoLateSaturation => {
                score.saturated_ticks_after_0_5s as f64 * config.period_s()
            }
            Constraint::GHatAboveGMin => {
                let g_min = config.controller.afsmc.g_min;
                if score.min_g_hat >= g_min {
                    0.0
                } else {
                    // At least the deepest tick's share (a score made by hand may lack the
                    // integral); 1 tick at g-min's depth when ĝ is not a number.
                    let deepest = (1.0 - score.min_g_hat / g_min) * config.period_s();
                    let floor = if deepest.is_finite() {
                        deepest
                    } else {
                        config.period_s()
                    };
                    score.g_hat_shortfall_s.max(floor)
                }
            }
            Constraint::CartWithinSoftLimit => {
                score.cart_soft_limit_ticks as f64 * config.period_s()
            }
        }
    }

    /// The run's figure that the constraint bounds: the completed fraction, TV(u)/s, the
    /// power share above 50 Hz, the saturated ticks after 0.5 s, the raw ĝ's minimum.
    pub fn value(self, score: &ScenarioScore) -> f64 {
        match self {
            Constraint::Completes => score.completed,
            Constraint::TotalVariation => score.u_total_variation_per_s,
            Constraint::PowerAbove50Hz => score.u_power_share_above_50hz,
            Constraint::NoLateSaturation => score.saturated_ticks_after_0_5s as f64,
            Constraint::GHatAboveGMin => score.min_g_hat,
            Constraint::CartWithinSoftLimit => score.cart_soft_limit_ticks as f64,
        }
    }

    /// A larger [`Constraint::value`] is nearer to meeting it.
    fn higher_is_better(self) -> bool {
        matches!(self, Constraint::Completes | Constraint::GHatAboveGMin)
    }

    /// The limit of [`Constraint::value`], in words.
    fn limit(self, config: &Config) -> String {
        match self {
            Constraint::Completes => "1 (the whole run)".into(),
            Constraint::TotalVariation => format!("below {MAX_TOTAL_VARIATION_PER_S}/s"),
            Constraint::PowerAbove50Hz => format!("below {MAX_POWER_SHARE_ABOVE_50HZ:e}"),
            Constraint::NoLateSaturation => "0".into(),
            Constraint::GHatAboveGMin => format!("g-min = {}", config.controller.afsmc.g_min),
            Constraint::CartWithinSoftLimit => format!(
                "0 ticks beyond limits.cart-position-m = {} m",
                config.limits.cart_position_m
            ),
        }
    }

    /// The price weight: 1, and for a run that diverged more than every other
    /// constraint's price in every scenario together.
    fn weight(self) -> f64 {
        match self {
            Constraint::Completes => (2 * Scenario::ALL.len() * Constraint::ALL.len() + 1) as f64,
            _ => 1.0,
        }
    }

    /// The constraint's price in the cost for `excess` (0 when met).
    pub fn price(self, config: &Config, excess: f64) -> f64 {
        if excess > 0.0 {
            self.weight() * violation_unit(config) * (1.0 + excess / (1.0 + excess))
        } else {
            0.0
        }
    }

    /// The failure in plain words (`config`: the scenario's), `None` if the run meets it.
    pub fn failure(self, config: &Config, score: &ScenarioScore) -> Option<String> {
        if self.excess(config, score) <= 0.0 {
            return None;
        }
        let name = score.scenario.name();
        Some(match self {
            Constraint::Completes => format!(
                "{name}: the run diverged ({})",
                score.diverged.as_deref().unwrap_or("")
            ),
            Constraint::TotalVariation => format!(
                "{name}: u chatters: it varies by {:.1}/s, the limit is {MAX_TOTAL_VARIATION_PER_S}/s",
                score.u_total_variation_per_s
            ),
            Constraint::PowerAbove50Hz => format!(
                "{name}: u chatters: {:.3e} of its power lies above 50 Hz, the limit is {MAX_POWER_SHARE_ABOVE_50HZ:e}",
                score.u_power_share_above_50hz
            ),
            Constraint::NoLateSaturation => format!(
                "{name}: u was saturated at {} ticks after {SATURATION_FREE_S} s (allowed: none)",
                score.saturated_ticks_after_0_5s
            ),
            Constraint::GHatAboveGMin if score.min_g_hat <= 0.0 => format!(
                "{name}: the raw ĝ went down to {:.3e}: at or below 0 it turns the control's sign around",
                score.min_g_hat
            ),
            Constraint::GHatAboveGMin => format!(
                "{name}: the raw ĝ went down to {:.3e}, below g-min = {}: only the projection held it up",
                score.min_g_hat, config.controller.afsmc.g_min
            ),
            Constraint::CartWithinSoftLimit => format!(
                "{name}: the cart was beyond its soft limit (limits.cart-position-m = {} m) for {} ticks",
                config.limits.cart_position_m, score.cart_soft_limit_ticks
            ),
        })
    }

    /// What can change a constraint that held back every candidate of a search over
    /// `searched` (a remedy already in use is not named).
    fn remedies(self, searched: &[Parameter]) -> Vec<String> {
        let unsearched = |p: Parameter| !searched.contains(&p);
        let mut r = Vec::new();
        match self {
            Constraint::Completes => r.push(
                "start from gains that hold this plant (--config or --profile), or a smaller --step to stay near them".into(),
            ),
            Constraint::TotalVariation | Constraint::PowerAbove50Hz => {
                for p in [Parameter::StateWidth, Parameter::SwitchingWidth] {
                    if unsearched(p) {
                        r.push(format!("search the basis too (--params …,{p})"));
                    }
                }
                r.push("a limit on u's rate (controller.afsmc.u-rate-max-per-tick)".into());
            }
            Constraint::NoLateSaturation => r.push(
                "a larger controller.afsmc.u-max, up to what the actuator can give (plant.actuator-u-max)".into(),
            ),
            Constraint::CartWithinSoftLimit => r.push(
                "other gains of the cart's outer loop ([controller.cart] position-gain, \
                 velocity-gain, filter-rad-s), or a profile whose inner loop tracks the \
                 reference more closely"
                    .into(),
            ),
            Constraint::GHatAboveGMin => {
                if unsearched(Parameter::ThetaInit) {
                    r.push(format!(
                        "search where ĝ starts too (--params …,{})",
                        Parameter::ThetaInit
                    ));
                }
            }
        }
        r
    }
}

/// The largest angle amplitude a scenario preset sets (`paper-track`, `rig-track`): the
/// presets on a track set the reference, so a scenario's amplitude may not be the
/// configuration's.
const PRESET_AMPLITUDE_MAX_RAD: f64 = 0.1;

/// Above c_s of any run that meets every constraint, in any scenario of `config`: it
/// stays within `limits.fallen-angle-rad` for its 10 s, so |e| ≤ fallen angle +
/// |amplitude| (the configuration's, or a preset's, whichever is larger) and ITSE(10 s)
/// ≤ 50·(that)²; its total variation term is below 1, its power term below
/// 10·log10(11), and it has no saturated tick.
fn accepted_scenario_bound(config: &Config) -> f64 {
    let amplitude = config
        .reference
        .amplitude_rad
        .abs()
        .max(PRESET_AMPLITUDE_MAX_RAD);
    let e_max = config.limits.fallen_angle_rad.abs() + amplitude;
    let itse_max = 50.0 * e_max * e_max;
    itse_max / ITSE_SCALE
        + 1.0
        + 10.0 * (1.0 + MAX_POWER_SHARE_ABOVE_50HZ / POWER_SHARE_SCALE).log10()
}

/// B of the constraints' price: above the cost of any candidate that meets every
/// constraint in up to every scenario (as many times the most such a run can cost as
/// there are scenarios).
pub fn violation_unit(config: &Config) -> f64 {
    (accepted_scenario_bound(config) * Scenario::ALL.len() as f64).ceil()
}

/// The constraints, checked on one evaluation in the configuration it ran with: each
/// failure in plain words, none if the candidate meets them all.
pub fn constraint_failures(config: &Config, evaluation: &Evaluation) -> Vec<String> {
    let mut failures = Vec::new();
    for sc in &evaluation.scores {
        let mut scenario = config.clone();
        scenario.apply_scenario(sc.scenario);
        failures.extend(
            Constraint::ALL
                .iter()
                .filter_map(|c| c.failure(&scenario, sc)),
        );
    }
    failures
}

/// The candidate meets every constraint in every scenario.
pub fn meets_constraints(config: &Config, evaluation: &Evaluation) -> bool {
    evaluation.scores.iter().all(|sc| {
        let mut scenario = config.clone();
        scenario.apply_scenario(sc.scenario);
        Constraint::ALL
            .iter()
            .all(|c| c.excess(&scenario, sc) <= 0.0)
    })
}

/// A constraint that candidates of a search broke, and the one nearest to meeting it.
#[derive(Clone, Debug, PartialEq)]
pub struct HeldBack {
    pub constraint: Constraint,
    /// How many of the evaluated candidates broke it.
    pub broken_by: usize,
    /// Of the evaluated candidates that it applied to (in at least one scenario: only a
    /// run that did not diverge is held to the constraints beside divergence).
    pub of: usize,
    /// The constraint's figure ([`Constraint::value`]) in the candidate nearest to
    /// meeting it, taken in that candidate's worst scenario.
    pub closest: f64,
    /// That candidate's values (in the order of [`TuneResult::parameters`]).
    pub closest_values: Vec<f64>,
    /// The limit, in words.
    pub limit: String,
}

/// Every constraint that some evaluated candidate broke, in the order of
/// [`Constraint::ALL`].
pub fn held_back(result: &TuneResult) -> Vec<HeldBack> {
    let configs: Vec<Config> = result
        .evaluations
        .iter()
        .map(|e| candidate(&result.config, &result.parameters, &e.values))
        .collect();
    let mut out = Vec::new();
    for c in Constraint::ALL {
        let (mut broken_by, mut of) = (0, 0);
        let mut closest: Option<(f64, &Evaluation)> = None;
        for (e, config) in result.evaluations.iter().zip(&configs) {
            let mut worst: Option<f64> = None;
            let mut broken = false;
            for sc in &e.scores {
                let mut scenario = config.clone();
                scenario.apply_scenario(sc.scenario);
                if !c.applies(&scenario, sc) {
                    continue;
                }
                broken |= c.excess(&scenario, sc) > 0.0;
                let v = c.value(sc);
                worst = Some(match worst {
                    None => v,
                    Some(w) if c.higher_is_better() => w.min(v),
                    Some(w) => w.max(v),
                });
            }
            broken_by += usize::from(broken);
            of += usize::from(worst.is_some());
            if let Some(w) = worst.filter(|w| !w.is_nan()) {
                let nearer = closest.is_none_or(|(best, _)| {
                    if c.higher_is_better() {
                        w > best
                    } else {
                        w < best
                    }
                });
                if nearer {
                    closest = Some((w, e));
                }
            }
        }
        if broken_by > 0 {
            out.push(HeldBack {
                constraint: c,
                broken_by,
                of,
                closest: closest.map_or(f64::NAN, |(v, _)| v),
                closest_values: closest.map_or_else(Vec::new, |(_, e)| e.values.clone()),
                limit: c.limit(&result.config),
            });
        }
    }
    out
}

/// Why a search that found no candidate meeting every constraint ends in a refusal, in
/// plain words: the constraints that every candidate broke, the closest each came, and
/// what can change it (only what the search did not already try). Empty when a
/// candidate was accepted.
pub fn refusal(result: &TuneResult) -> Vec<String> {
    if result.accepted {
        return Vec::new();
    }
    let mut lines = vec![format!(
        "none of the {} evaluated candidates met every constraint",
        result.evaluations.len()
    )];
    let held = held_back(result);
    let mut remedies: Vec<String> = Vec::new();
    for h in held.iter().filter(|h| h.broken_by == h.of) {
        lines.push(format!(
            "every candidate{} broke \"{}\": the closest came to {} ({}), at {}",
            if h.of < result.evaluations.len() {
                " that stayed up"
            } else {
                ""
            },
            h.constraint.describe(),
            sci(h.closest),
            h.limit,
            values_text(&result.parameters, &h.closest_values)
        ));
        for r in h.constraint.remedies(&result.parameters) {
            if !remedies.contains(&r) {
                remedies.push(r);
            }
        }
    }
    if held.iter().all(|h| h.broken_by < h.of) {
        lines.push(
            "each constraint was met by some candidate, never all of them by one: a larger --budget or another --seed may find one that meets them all".into(),
        );
    } else if remedies.is_empty() {
        lines.push("no parameter of this search moves what held them back".into());
    } else {
        lines.push(format!("what can change it: {}", remedies.join("; ")));
    }
    lines
}

/// The ideal u is smooth: no sensor noise, no encoder's quantisation (noise of its own:
/// a rate estimated from whole counts passes some of it into u) and no step in d (where
/// the cost prices the power above 50 Hz).
fn smooth(config: &Config) -> bool {
    let noise = &config.plant.sensor_noise;
    noise.angle_std_rad == 0.0
        && noise.rate_std_rad_s == 0.0
        && config.plant.sensor.encoder_counts_per_rev == 0
        && !matches!(config.plant.disturbance, DisturbanceConfig::Step { .. })
}

/// The keys of `config` that differ from `reference` (recursively, tables key by key).
fn diff(config: &toml::Table, reference: &toml::Table) -> toml::Table {
    let mut out = toml::Table::new();
    for (key, value) in config {
        match (value, reference.get(key)) {
            (toml::Value::Table(a), Some(toml::Value::Table(b))) => {
                let d = diff(a, b);
                if !d.is_empty() {
                    out.insert(key.clone(), toml::Value::Table(d));
                }
            }
            (a, Some(b)) if a == b => {}
            (a, _) => {
                out.insert(key.clone(), a.clone());
            }
        }
    }
    out
}

/// Adds to `out` the keys of `extra` that `out` lacks, taking their values from `config`.
fn add_keys(out: &mut toml::Table, extra: &toml::Table, config: &toml::Table) {
    for (key, value) in extra {
        let Some(source) = config.get(key) else {
            continue;
        };
        match (value, source) {
            (toml::Value::Table(e), toml::Value::Table(c)) => {
                let entry = out
                    .entry(key.clone())
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()));
                if let toml::Value::Table(o) = entry {
                    add_keys(o, e, c);
                }
            }
            _ => {
                out.entry(key.clone()).or_insert_with(|| source.clone());
            }
        }
    }
}

/// The tables below `table`, as key paths, parents before their children.
fn table_paths(table: &toml::Table, prefix: &[String], out: &mut Vec<Vec<String>>) {
    for (key, value) in table {
        if let toml::Value::Table(t) = value {
            let mut path = prefix.to_vec();
            path.push(key.clone());
            out.push(path.clone());
            table_paths(t, &path, out);
        }
    }
}

fn table_at<'t>(table: &'t toml::Table, path: &[String]) -> Option<&'t toml::Table> {
    path.iter().try_fold(table, |t, key| t.get(key)?.as_table())
}

fn table_at_mut<'t>(table: &'t mut toml::Table, path: &[String]) -> Option<&'t mut toml::Table> {
    path.iter()
        .try_fold(table, |t, key| t.get_mut(key)?.as_table_mut())
}

/// Whether a file of only the table at `path` of `keys` loads.
fn loads_alone(keys: &toml::Table, path: &[String]) -> bool {
    let Some(own) = table_at(keys, path) else {
        return true;
    };
    let leaves: toml::Table = own
        .iter()
        .filter(|(_, v)| !v.is_table())
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    let mut alone = toml::Value::Table(leaves);
    for key in path.iter().rev() {
        let mut parent = toml::Table::new();
        parent.insert(key.clone(), alone);
        alone = toml::Value::Table(parent);
    }
    let Ok(text) = toml::to_string(&alone) else {
        return false;
    };
    loads(&text).is_ok()
}

/// The file as `afsmc run --config` reads it.
fn loads(text: &str) -> Result<Config, afsmc_config::ConfigError> {
    Config::layered(
        None,
        Some(&afsmc_config::ConfigFile {
            origin: "the written profile".into(),
            text: text.to_string(),
        }),
    )
}

/// Completes, from `config`, every table of `keys` that a file cannot name in part (a
/// table whose keys have no defaults, such as `[plant.model]`): the file then loads.
fn complete_tables(keys: &mut toml::Table, config: &toml::Table) {
    let mut paths = Vec::new();
    table_paths(keys, &[], &mut paths);
    for path in paths {
        if loads_alone(keys, &path) {
            continue;
        }
        let (Some(full), Some(own)) = (table_at(config, &path), table_at_mut(keys, &path)) else {
            continue;
        };
        for (key, value) in full {
            if !value.is_table() {
                own.entry(key.clone()).or_insert_with(|| value.clone());
            }
        }
    }
}

fn to_table(config: &Config) -> Result<toml::Table, TuneError> {
    toml::Table::try_from(config).map_err(|e| TuneError::Toml(e.to_string()))
}

/// Formats a figure the way every table here does.
fn sci(v: f64) -> String {
    if v.is_nan() {
        "—".into()
    } else {
        format!("{v:.3e}")
    }
}

/// The result as a profile TOML: `profile = "tuned"` and only the keys that differ from
/// `liu` (and from the built-in `tuned`, so the file reads back the same on top of
/// either), with the search and every scenario's cost as comments. `command` is the
/// command line that ran the search.
pub fn profile_toml(result: &TuneResult, command: &str) -> Result<String, TuneError> {
    let tuned = to_table(&result.config)?;
    let liu = to_table(&Config::layered(Some("liu"), None)?)?;
    let mut keys = diff(&tuned, &liu);
    if let Ok(builtin) = Config::layered(Some("tuned"), None) {
        let builtin_diff = diff(&to_table(&builtin)?, &liu);
        add_keys(&mut keys, &builtin_diff, &tuned);
    }
    keys.remove("profile");
    complete_tables(&mut keys, &tuned);
    let body = toml::to_string(&keys).map_err(|e| TuneError::Toml(e.to_string()))?;

    let mut s = String::new();
    let r = &result.config.reference;
    let _ = writeln!(
        s,
        "# afsmc-rt — profile `tuned`: the AFSMC's gains found by `afsmc tune` for the reference"
    );
    let _ = writeln!(
        s,
        "# xd = {}·sin({}·t), with projection and saturation on. Every key is documented in",
        r.amplitude_rad, r.angular_frequency_rad_s
    );
    let _ = writeln!(s, "# liu.toml; this file names only what differs from it.");
    let _ = writeln!(s, "#");
    let _ = writeln!(s, "# Found by: {command}");
    if result.interrupted {
        let _ = writeln!(
            s,
            "# INTERRUPTED by a signal after {} of {} evaluations: the best profile so far, not the search's result.",
            result.evaluations.len(),
            result.budget
        );
    }
    let failures = constraint_failures(&result.config, &result.best);
    if !failures.is_empty() {
        let _ = writeln!(s, "# FAILS the tuner's constraints:");
        for f in &failures {
            let _ = writeln!(s, "#   {f}");
        }
        for line in refusal(result) {
            let _ = writeln!(s, "# {line}.");
        }
    } else if result.best_overall.values != result.best.values {
        let overall = candidate(
            &result.config,
            &result.parameters,
            &result.best_overall.values,
        );
        let _ = writeln!(
            s,
            "# The best that meets every constraint (J = {}); the best overall, {} (J = {}), fails:",
            sci(result.best.cost),
            values_text(&result.parameters, &result.best_overall.values),
            sci(result.best_overall.cost)
        );
        for f in constraint_failures(&overall, &result.best_overall) {
            let _ = writeln!(s, "#   {f}");
        }
    }
    let names: Vec<_> = result.parameters.iter().map(|p| p.name()).collect();
    let _ = writeln!(
        s,
        "# Nelder–Mead (argmin) on ln J over log10 of {}: {} evaluations, {} run(s).",
        names.join(", "),
        result.evaluations.len(),
        result.runs
    );
    let _ = writeln!(
        s,
        "# Cost J = Σ_s ITSE_s(10 s)/{ITSE_SCALE:e} + (TV_s/{TOTAL_VARIATION_SCALE})² + 10·log10(1 + P_s/{POWER_SHARE_SCALE:e})"
    );
    let _ = writeln!(
        s,
        "# (P_s: u's power share above 50 Hz; not with sensor noise, an encoder or a step in d) + saturated ticks after {SATURATION_FREE_S} s"
    );
    let _ = writeln!(
        s,
        "# (+ for each constraint broken w·B·(1 + e/(1 + e)), e its excess, B = {}, w = 1, {} for a divergence); J = {} (before: {}).",
        sci(violation_unit(&result.config)),
        Constraint::Completes.weight(),
        sci(result.best.cost),
        sci(result.before.cost)
    );
    let _ = writeln!(
        s,
        "# {:<8} {:>10} {:>10} {:>10} {:>10} {:>6} {:>10} {:>10}",
        "scenario", "ITSE(10s)", "ITSE(20s)", "TV(u)/s", "P>50Hz", "sat", "min ĝ", "cost"
    );
    for sc in &result.best.scores {
        let _ = writeln!(
            s,
            "# {:<8} {:>10} {:>10} {:>10} {:>10} {:>6} {:>10} {:>10}{}",
            sc.scenario.name(),
            sci(sc.itse_10s),
            sci(sc.itse_20s.unwrap_or(f64::NAN)),
            sci(sc.u_total_variation_per_s),
            sci(sc.u_power_share_above_50hz),
            sc.saturated_ticks_after_0_5s,
            sci(sc.min_g_hat),
            sci(sc.cost),
            sc.diverged
                .as_ref()
                .map(|d| format!("  DIVERGED: {d}"))
                .unwrap_or_default()
        );
    }
    let _ = writeln!(s);
    let _ = writeln!(s, "profile = \"tuned\"");
    let _ = writeln!(s);
    s.push_str(&body);
    if let Err(e) = loads(&s) {
        return Err(TuneError::Toml(format!(
            "the profile would not load back with `afsmc run --config`: {e}"
        )));
    }
    Ok(s)
}

/// Before and after, per scenario.
pub fn before_after_table(result: &TuneResult) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "before → after, per scenario (projection and saturation on; sat = saturated ticks after {SATURATION_FREE_S} s)"
    );
    let _ = writeln!(
        s,
        "  {:<8} {:>10} {:>10}   {:>10} {:>10}   {:>10} {:>10}   {:>5} {:>5}   {:>10} {:>10}",
        "scenario",
        "ITSE10 bef",
        "ITSE10 aft",
        "TV/s bef",
        "TV/s aft",
        "P>50 bef",
        "P>50 aft",
        "sat b",
        "sat a",
        "cost bef",
        "cost aft"
    );
    for (b, a) in result.before.scores.iter().zip(&result.best.scores) {
        let mark = |x: &ScenarioScore| if x.diverged.is_some() { "!" } else { "" };
        let _ = writeln!(
            s,
            "  {:<8} {:>10} {:>10}   {:>10} {:>10}   {:>10} {:>10}   {:>5} {:>5}   {:>10} {:>10}",
            b.scenario.name(),
            sci(b.itse_10s),
            sci(a.itse_10s),
            sci(b.u_total_variation_per_s),
            sci(a.u_total_variation_per_s),
            sci(b.u_power_share_above_50hz),
            sci(a.u_power_share_above_50hz),
            b.saturated_ticks_after_0_5s,
            a.saturated_ticks_after_0_5s,
            format!("{}{}", sci(b.cost), mark(b)),
            format!("{}{}", sci(a.cost), mark(a)),
        );
    }
    let _ = writeln!(
        s,
        "  {:<8} {:>72} {:>10}",
        "total J",
        sci(result.before.cost),
        sci(result.best.cost)
    );
    let names: Vec<String> = result
        .parameters
        .iter()
        .zip(result.before.values.iter().zip(&result.best.values))
        .map(|(p, (b, a))| format!("{p} {} → {}", short(*b), short(*a)))
        .collect();
    let _ = writeln!(s, "  {}", names.join(" · "));
    s
}

/// "k1 = 3, r1 = 50, …".
fn values_text(parameters: &[Parameter], values: &[f64]) -> String {
    let v: Vec<String> = parameters
        .iter()
        .zip(values)
        .map(|(p, v)| format!("{p} = {v}"))
        .collect();
    v.join(", ")
}

fn short(v: f64) -> String {
    format!("{v:.4}")
}

/// The evaluations on the front of nominal ITSE(10 s) against noisy total variation:
/// robust in every scenario, no nominal saturation after 0.5 s, and no other such
/// evaluation better in both. Sorted by noisy total variation.
pub fn pareto_front(result: &TuneResult) -> Vec<&Evaluation> {
    let point = |e: &Evaluation| -> Option<(f64, f64)> {
        let nominal = e.score(Scenario::Nominal)?;
        let noisy = e.score(Scenario::Noisy)?;
        (e.robust() && nominal.saturated_ticks_after_0_5s == 0)
            .then_some((noisy.u_total_variation_per_s, nominal.itse_10s))
    };
    let candidates: Vec<(&Evaluation, (f64, f64))> = result
        .evaluations
        .iter()
        .filter_map(|e| point(e).map(|p| (e, p)))
        .collect();
    let mut front: Vec<(&Evaluation, (f64, f64))> = candidates
        .iter()
        .filter(|(_, (tv, itse))| {
            !candidates
                .iter()
                .any(|(_, (tv2, itse2))| tv2 <= tv && itse2 <= itse && (tv2 < tv || itse2 < itse))
        })
        .copied()
        .collect();
    front.sort_by(|a, b| a.1 .0.total_cmp(&b.1 .0));
    front.dedup_by(|a, b| a.1 == b.1);
    front.into_iter().map(|(e, _)| e).collect()
}

/// The front as a table of about `rows` rows, spaced evenly in log(noisy TV), both ends
/// and the chosen point kept.
pub fn pareto_table(result: &TuneResult, rows: usize) -> String {
    let mut s = String::new();
    if !result.scenarios.contains(&Scenario::Nominal)
        || !result.scenarios.contains(&Scenario::Noisy)
    {
        let _ = writeln!(
            s,
            "trade-off: needs both the nominal and the noisy scenario (--scenarios)"
        );
        return s;
    }
    let front = pareto_front(result);
    let _ = writeln!(
        s,
        "trade-off nominal ITSE(10 s) ↔ noisy TV(u)/s: {} non-dominated of {} evaluations (robust, no nominal saturation after {SATURATION_FREE_S} s; * = chosen)",
        front.len(),
        result.evaluations.len()
    );
    let names: Vec<String> = result
        .parameters
        .iter()
        .map(|p| format!("{:>10}", p.name()))
        .collect();
    let _ = writeln!(
        s,
        "  {:>10} {:>12} {:>12} {:>10} {}",
        "noisy TV/s",
        "nominal ITSE",
        "noisy ITSE",
        "cost J",
        names.join(" ")
    );
    let log_tv = |e: &Evaluation| {
        e.score(Scenario::Noisy)
            .map_or(0.0, |x| x.u_total_variation_per_s.max(1e-12).ln())
    };
    let mut picked: Vec<&Evaluation> = if front.len() <= rows || rows < 2 {
        front.clone()
    } else {
        let (lo, hi) = (log_tv(front[0]), log_tv(front[front.len() - 1]));
        let mut p: Vec<&Evaluation> = (0..rows)
            .filter_map(|i| {
                let target = lo + (hi - lo) * i as f64 / (rows - 1) as f64;
                front
                    .iter()
                    .min_by(|a, b| {
                        (log_tv(a) - target)
                            .abs()
                            .total_cmp(&(log_tv(b) - target).abs())
                    })
                    .copied()
            })
            .collect();
        p.dedup_by(|a, b| std::ptr::eq(*a, *b));
        p
    };
    if !picked.iter().any(|e| e.values == result.best.values) {
        picked.push(&result.best);
        picked.sort_by(|a, b| log_tv(a).total_cmp(&log_tv(b)));
    }
    for e in picked {
        let nominal = e.score(Scenario::Nominal).map_or(f64::NAN, |x| x.itse_10s);
        let noisy = e.score(Scenario::Noisy);
        let values: Vec<String> = e
            .values
            .iter()
            .map(|v| format!("{:>10}", short(*v)))
            .collect();
        let _ = writeln!(
            s,
            "{} {:>10} {:>12} {:>12} {:>10} {}",
            if e.values == result.best.values {
                "*"
            } else {
                " "
            },
            sci(noisy.map_or(f64::NAN, |x| x.u_total_variation_per_s)),
            sci(nominal),
            sci(noisy.map_or(f64::NAN, |x| x.itse_10s)),
            sci(e.cost),
            values.join(" ")
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::inprocess::run_inprocess;

    #[test]
    fn values_are_kept_to_four_significant_digits() {
        assert_eq!(significant(3378.123456), 3378.0);
        assert_eq!(significant(0.00123456), 0.001235);
        assert_eq!(significant(25.8249), 25.82);
    }

    #[test]
    fn parameters_and_scenarios_parse_by_their_names() {
        for p in Parameter::ALL {
            assert_eq!(p.name().parse::<Parameter>(), Ok(p));
        }
        assert!("k2".parse::<Parameter>().unwrap_err().contains("k1, r1"));
        for s in Scenario::ALL {
            assert_eq!(parse_scenario(s.name()), Ok(s));
        }
        assert!(parse_scenario("windy").is_err());
    }

    #[test]
    fn a_width_parameter_scales_every_gaussian_of_its_basis() {
        let mut config = Config::default();
        let before = Parameter::StateWidth.get(&config);
        Parameter::StateWidth.set(&mut config, 2.0 * before);
        assert_eq!(Parameter::StateWidth.get(&config), 2.0 * before);
        for input in &config.fuzzy.state_basis.inputs {
            for t in &input.terms {
                if let Membership::Gaussian { width, .. } = t.membership {
                    assert!((width - 2.0 * before).abs() < 1e-15);
                }
            }
        }
        // The sigmoids of φ have no width; its one Gaussian (ZO) is scaled.
        Parameter::SwitchingWidth.set(&mut config, 0.5);
        assert_eq!(Parameter::SwitchingWidth.get(&config), 0.5);
    }

    #[test]
    fn the_diff_keeps_only_changed_keys() {
        let liu = to_table(&Config::default()).unwrap();
        let mut c = Config::default();
        c.controller.k1 = 7.0;
        let d = diff(&to_table(&c).unwrap(), &liu);
        assert_eq!(d.to_string().trim(), "[controller]\nk1 = 7.0");
    }

    fn row(k: u64, x1: f64, u: f64, bits: u32) -> Row {
        Row {
            epoch: 0,
            k,
            t: k as f64 * 1e-3,
            x1,
            x2: 0.0,
            xd: 0.0,
            e: -x1,
            controller: None,
            u_applied: u,
            f: 0.0,
            g: 0.0,
            flags: bits,
            x3: f64::NAN,
            x4: f64::NAN,
        }
    }

    #[test]
    fn the_envelope_ends_a_run_at_a_fall_a_non_finite_value_or_a_second_at_the_limit() {
        let config = Config::default();
        let mut check = envelope(&config);
        assert_eq!(check(&row(0, 0.05, 1.0, 0)), None);
        let fallen = config.limits.fallen_angle_rad + 0.01;
        assert!(check(&row(1, fallen, 1.0, 0))
            .unwrap()
            .starts_with("fell at t = 0.001 s"));
        let mut check = envelope(&config);
        assert!(check(&row(3, 0.0, f64::NAN, 0))
            .unwrap()
            .starts_with("a value was not finite at t = 0.003 s"));
        // Saturated from t = 0 is free until 0.5 s; then 1 s on the limit without a break.
        let mut check = envelope(&config);
        let sat = flags::SATURATED;
        for k in 0..1500 {
            assert_eq!(check(&row(k, 0.0, 50.0, sat)), None, "tick {k}");
        }
        let why = check(&row(1500, 0.0, 50.0, sat)).unwrap();
        assert!(
            why.contains("at the actuator limit on every tick for 1 s"),
            "{why}"
        );
        // A break restarts the count.
        let mut check = envelope(&config);
        for k in 501..1400 {
            assert_eq!(check(&row(k, 0.0, 50.0, sat)), None);
        }
        assert_eq!(check(&row(1400, 0.0, 49.0, 0)), None);
        for k in 1401..2400 {
            assert_eq!(check(&row(k, 0.0, 50.0, sat)), None, "tick {k}");
        }
        assert!(check(&row(2400, 0.0, 50.0, sat)).is_some());
    }

    #[test]
    fn in_process_evaluation_is_refused_for_a_plant_that_is_not_the_model() {
        let mut base = Config::default();
        base.plant.kind = afsmc_config::PlantKind::Command;
        base.plant.command = vec!["my-rig".into()];
        let options = TuneOptions {
            base,
            scenarios: vec![Scenario::Nominal],
            parameters: Parameter::GAINS.to_vec(),
            budget: 5,
            seed: 1,
            step_decades: DEFAULT_STEP_DECADES,
            threads: 1,
            stop: Arc::new(AtomicBool::new(false)),
            evaluator: Evaluator::InProcess,
        };
        assert!(matches!(
            tune(&options, &mut |_| {}),
            Err(TuneError::InProcessNeedsSim { .. })
        ));
    }

    #[test]
    fn a_fallen_run_costs_more_than_any_run_that_stays_up() {
        // Started at 1 rad with u clipped to ±0.001, gravity wins well within the second.
        let mut config = Config::layered(Some("paper"), None).unwrap();
        config.run.duration_s = 1.0;
        config.plant.initial_angle_rad = 1.0;
        config.controller.afsmc.saturation = true;
        config.controller.afsmc.u_max = 1e-3;
        let outcome = run_inprocess(&config, &AtomicBool::new(false)).unwrap();
        let score = score_run(&config, &outcome);
        assert!(outcome.fallen_at.is_some());
        assert!(
            score.diverged.as_deref().unwrap_or("").starts_with("fell"),
            "{score:?}"
        );
        assert!(score.completed < 1.0, "{score:?}");
        let unit = violation_unit(&config);
        assert!(
            score.cost >= Constraint::Completes.weight() * unit,
            "{score:?}"
        );
        // The most a run meeting every constraint costs, in each of the scenarios: it
        // stays within ±π/3 for 10 s (ITSE < 50·(π/3 + 0.1)²), its total variation term
        // is below 1 and its power term below 10·log10(1 + 1e-6/1e-7).
        let worst_itse = 50.0 * (std::f64::consts::FRAC_PI_3 + 0.1_f64).powi(2);
        let worst_accepted = worst_itse / ITSE_SCALE + 1.0 + 10.0 * 11f64.log10();
        let scenarios = Scenario::ALL.len() as f64;
        assert!(scenarios * worst_accepted <= unit, "{unit}");
        assert!(scenarios * worst_accepted > unit - 1.0, "{unit}");
    }
}
