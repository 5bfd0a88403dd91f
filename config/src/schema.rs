//! The schema: every table and key, with defaults equal to the `liu` profile (and to the
//! defaults table of docs/control-problem.md). Every key is documented once, as comments,
//! in `config/liu.toml`.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

pub use afsmc_common::fuzzy::{paper_state_basis, paper_switching_basis, BasisSpec, FuzzyBasis};
pub use afsmc_common::limits::StateLimits;
pub use afsmc_common::realtime::RealtimeConfig;
pub use afsmc_model::{
    CartLoopConfig, CartLoopKind, CartReference, DisturbanceConfig, FallbackPolicy, PendulumParams,
    PlantSetup, RateEstimateConfig, RateEstimatorKind, Reference, SensorConfig, SensorNoiseConfig,
};

/// The whole configuration of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct Config {
    /// The profile the settings start from.
    pub profile: String,
    pub run: RunConfig,
    pub timing: TimingConfig,
    pub reference: Reference,
    pub controller: ControllerConfig,
    pub plant: PlantConfig,
    pub limits: StateLimits,
    pub fuzzy: FuzzyConfig,
    pub realtime: RealtimeConfig,
    pub supervision: SupervisionConfig,
    pub faults: FaultsConfig,
    pub soak: SoakConfig,
    pub bridge: BridgeConfig,
    /// Changes to live keys at given times of the run (`[[schedule]]`), as `afsmc set`
    /// makes them by hand: for scripted experiments and tests.
    pub schedule: Vec<ScheduledChange>,
}

/// One scheduled change: `[[schedule]] at-s = 5.0, set = { "controller.k1" = 4.0 }`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct ScheduledChange {
    /// When it takes effect: at tick round(at-s / T).
    pub at_s: f64,
    /// The live keys it sets (`afsmc params` lists them) and their new values.
    pub set: toml::Table,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            profile: "liu".into(),
            run: RunConfig::default(),
            timing: TimingConfig::default(),
            reference: Reference::default(),
            controller: ControllerConfig::default(),
            plant: PlantConfig::default(),
            limits: StateLimits::default(),
            fuzzy: FuzzyConfig::default(),
            realtime: RealtimeConfig::default(),
            supervision: SupervisionConfig::default(),
            faults: FaultsConfig::default(),
            soak: SoakConfig::default(),
            bridge: BridgeConfig::default(),
            schedule: Vec::new(),
        }
    }
}

/// How the controller and the plant run together.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// One process, no IPC: the pure simulation.
    Inprocess,
    /// Two processes over iceoryx2, the plant waiting for each answer, no sleeping.
    Lockstep,
    /// Two processes, the plant paced at the configured period.
    Realtime,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Inprocess => "inprocess",
            Mode::Lockstep => "lockstep",
            Mode::Realtime => "realtime",
        }
    }
}

/// The robustness scenarios (docs/control-problem.md): presets of the plant's keys.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Scenario {
    Nominal,
    Sine,
    Step,
    Heavy,
    Noisy,
    /// A pole the controller was not derived for: 0.5 kg, half-length 0.3 m.
    Pole,
    /// A rig the size of gymnasium's InvertedPendulum: cart 10.5 kg, pole 5 kg,
    /// half-length 0.3 m, its actuator limited to ±300 N at the plant.
    Rig,
    /// An angle encoder of 4096 counts per revolution and no rate measurement.
    Encoder,
    /// On a ±0.4 m track: x1(0) = 3°, reference 0; the cart returns to the centre.
    Balance,
    /// On a ±0.4 m track: the cart follows a ±0.2 m square wave at 0.1 Hz, the pole up.
    CartSquare,
    /// On a ±0.4 m track: the paper's reference 0.1·sin(πt), the cart kept on the track.
    PaperTrack,
    /// `rig`'s masses and actuator limit on a ±0.5 m track, the paper's reference.
    RigTrack,
}

impl Scenario {
    /// Every scenario.
    pub const ALL: [Scenario; 12] = [
        Scenario::Nominal,
        Scenario::Sine,
        Scenario::Step,
        Scenario::Heavy,
        Scenario::Noisy,
        Scenario::Pole,
        Scenario::Rig,
        Scenario::Encoder,
        Scenario::Balance,
        Scenario::CartSquare,
        Scenario::PaperTrack,
        Scenario::RigTrack,
    ];

    /// The four on a finite track, with the cart's outer loop.
    pub const ON_TRACK: [Scenario; 4] = [
        Scenario::Balance,
        Scenario::CartSquare,
        Scenario::PaperTrack,
        Scenario::RigTrack,
    ];

    /// The five on the plant the paper's law was derived for (the nominal plant, its
    /// disturbances and sensor noise, the heavier pole of `heavy`): what `afsmc tune`
    /// weighs by default and the `tuned` profile was made for.
    pub const PAPER_PLANT: [Scenario; 5] = [
        Scenario::Nominal,
        Scenario::Sine,
        Scenario::Step,
        Scenario::Heavy,
        Scenario::Noisy,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Scenario::Nominal => "nominal",
            Scenario::Sine => "sine",
            Scenario::Step => "step",
            Scenario::Heavy => "heavy",
            Scenario::Noisy => "noisy",
            Scenario::Pole => "pole",
            Scenario::Rig => "rig",
            Scenario::Encoder => "encoder",
            Scenario::Balance => "balance",
            Scenario::CartSquare => "cart-square",
            Scenario::PaperTrack => "paper-track",
            Scenario::RigTrack => "rig-track",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct RunConfig {
    pub mode: Mode,
    pub duration_s: f64,
    pub seed: u64,
    pub scenario: Scenario,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Realtime,
            duration_s: 20.0,
            seed: 1,
            scenario: Scenario::Nominal,
        }
    }
}

/// What the plant does after it overran a tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MissedTickPolicy {
    /// Skip to the next absolute deadline, counting the skipped ticks.
    Skip,
    /// Run the late ticks back to back until on time again.
    CatchUp,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct TimingConfig {
    pub period_ns: u64,
    pub control_deadline_ns: u64,
    pub watchdog_ns: u64,
    pub delay_ticks: u32,
    pub fallback: FallbackPolicy,
    pub missed_tick_policy: MissedTickPolicy,
    pub startup_timeout_ms: u64,
    pub lockstep_timeout_ms: u64,
    /// Exchanges before tick 0 that are not ticks (docs/wire.md §5.1); 0 for none.
    pub warmup_exchanges: u32,
    /// The plant waits at start-up for a subscriber of its telemetry (the launcher's)
    /// besides the controller. Off for services started by hand (`afsmc watch` can
    /// attach at any time); `afsmc run` sets it in the configuration it writes, so that
    /// its recording starts at tick 0.
    pub wait_for_telemetry_subscriber: bool,
}

impl Default for TimingConfig {
    fn default() -> Self {
        Self {
            period_ns: 1_000_000,
            control_deadline_ns: 800_000,
            watchdog_ns: 5_000_000,
            delay_ticks: 0,
            fallback: FallbackPolicy::Hold,
            missed_tick_policy: MissedTickPolicy::Skip,
            startup_timeout_ms: 10_000,
            lockstep_timeout_ms: 10_000,
            warmup_exchanges: 20,
            wait_for_telemetry_subscriber: false,
        }
    }
}

/// Which control law runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    /// The adaptive fuzzy sliding mode controller of the paper.
    Afsmc,
    /// Classical SMC with sgn(s) on the nominal model.
    Smc,
    /// Classical SMC with the boundary layer sat(s/Φ).
    SmcBoundary,
}

impl ControllerKind {
    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::Afsmc => "afsmc",
            ControllerKind::Smc => "smc",
            ControllerKind::SmcBoundary => "smc-boundary",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct ControllerConfig {
    pub kind: ControllerKind,
    /// k1 of the sliding surface s = −(k1·e + ė), eq. (7).
    pub k1: f64,
    /// u in the safe state.
    pub safe_u: f64,
    /// After a safe state: keep the adapted θ, or reset it to theta-init.
    pub after_safe_state: AfterSafeState,
    /// Where the controller checkpoints θ (at most once a second and at a clean stop);
    /// empty for none. The launcher sets it to the run folder's `theta.checkpoint`.
    pub checkpoint_file: String,
    /// A restarted controller resumes from the checkpoint (of the same instance), or starts fresh.
    pub resume_from_checkpoint: bool,
    /// The rate the law is given: the measured x2, or an estimate from the angle.
    pub rate_estimate: RateEstimateConfig,
    pub afsmc: AfsmcConfig,
    pub smc: SmcConfig,
    /// The cart's outer loop, which keeps the cart on its track.
    pub cart: CartLoopConfig,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            kind: ControllerKind::Afsmc,
            k1: 3.0,
            safe_u: 0.0,
            after_safe_state: AfterSafeState::Keep,
            checkpoint_file: String::new(),
            resume_from_checkpoint: true,
            rate_estimate: RateEstimateConfig::default(),
            afsmc: AfsmcConfig::default(),
            smc: SmcConfig::default(),
            cart: CartLoopConfig::default(),
        }
    }
}

/// What the controller does with its adaptation when samples return after a safe state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AfterSafeState {
    Keep,
    Reset,
}

/// What the launcher does when a child process dies.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct SupervisionConfig {
    /// Restart a child that died (true), or stop the run (false).
    pub restart: bool,
    /// Wait before the first restart; doubled at each further restart of the same child.
    pub restart_backoff_ms: u64,
    /// Give up after this many restarts of one child.
    pub max_restarts: u32,
    /// Realtime: a plant that records no tick for this long has stalled, and a controller
    /// that misses every deadline for this long has too; either ends the run, named (ms).
    pub stall_timeout_ms: u64,
    /// When the run's files can no longer be written (a full disk), put the controller in
    /// its safe state (as `afsmc estop`) before the run stops, so the plant's last
    /// controls are the safe state's and not the law's, unrecorded. Off: the run stops
    /// as it is. Two-process modes; an in-process run has no controller process.
    pub safe_state_when_unrecorded: bool,
}

impl Default for SupervisionConfig {
    fn default() -> Self {
        Self {
            restart: false,
            restart_backoff_ms: 100,
            stall_timeout_ms: 2_000,
            max_restarts: 5,
            safe_state_when_unrecorded: false,
        }
    }
}

/// The budget an `afsmc soak` is judged against.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct SoakConfig {
    /// Loop tick lateness p99 at most this (µs).
    pub lateness_p99_budget_us: f64,
    /// Round trip p99 at most this (µs).
    pub round_trip_p99_budget_us: f64,
    /// Deadline misses at most this many per million ticks (the misses not attributed to
    /// a platform stall: docs/report.md).
    pub misses_per_million_budget: f64,
    /// The bare-IPC probe beside the loop: between the loop's ticks, at the same moment
    /// as them, or not at all.
    pub ipc_probe: IpcProbeMode,
}

/// When the bare-IPC probe of `afsmc soak` exchanges its samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum IpcProbeMode {
    /// Half a period after each of the plant's deadlines: the probe and the loop share
    /// the CPUs but do not want them at the same moment.
    Interleaved,
    /// At the plant's deadlines: the probe and the loop compete for the CPU at every tick.
    Concurrent,
    /// No IPC probe (the plant's tick grid is still found, for the attribution of misses).
    Off,
}

impl IpcProbeMode {
    pub fn name(self) -> &'static str {
        match self {
            IpcProbeMode::Interleaved => "interleaved",
            IpcProbeMode::Concurrent => "concurrent",
            IpcProbeMode::Off => "off",
        }
    }
}

impl Default for SoakConfig {
    fn default() -> Self {
        Self {
            lateness_p99_budget_us: 200.0,
            round_trip_p99_budget_us: 100.0,
            misses_per_million_budget: 1000.0,
            ipc_probe: IpcProbeMode::Interleaved,
        }
    }
}

/// Faults injected on purpose, for tests and demonstrations. 0 means off.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct FaultsConfig {
    /// Plant: every n-th tick's state is not published (k = n, 2n, …).
    pub drop_state_every: u64,
    /// Plant: every n-th tick's published x1 is NaN.
    pub nan_state_every: u64,
    /// Controller: every n-th answer is held back by `delay-control-us` before publishing.
    pub delay_control_every: u64,
    pub delay_control_us: u64,
    /// Controller: at this tick (when > 0), stall for `stall-controller-ms` before answering.
    pub stall_controller_at_tick: u64,
    pub stall_controller_ms: u64,
    /// Plant: at this tick (when > 0), stall for `stall-plant-ms` before publishing.
    pub stall_plant_at_tick: u64,
    pub stall_plant_ms: u64,
    /// Controller: after each tick's telemetry row, publish this many more (a flood from
    /// the pinned controller): one repeat of the row, the rest rows of a plant epoch that
    /// does not exist.
    pub flood_telemetry_rows: u64,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct AfsmcConfig {
    /// Adaptation rates r1, r2, r3 of eqs. (15)–(17).
    pub r1: f64,
    pub r2: f64,
    pub r3: f64,
    /// Initial value of every element of θf, θg and θh.
    pub theta_init: f64,
    /// The book's offset: 0.001 in both normalisations and in ĝ; 0 for none.
    pub offset: f64,
    pub projection: bool,
    pub g_min: f64,
    pub theta_max: f64,
    pub saturation: bool,
    pub u_max: f64,
    /// |u_k − u_(k−1)| at most this (N per tick); 0: no rate limit.
    pub u_rate_max_per_tick: f64,
}

impl Default for AfsmcConfig {
    fn default() -> Self {
        Self {
            r1: 50.0,
            r2: 1.0,
            r3: 10.0,
            theta_init: 0.1,
            offset: 0.001,
            projection: true,
            g_min: 0.05,
            theta_max: 1000.0,
            saturation: true,
            u_max: 50.0,
            u_rate_max_per_tick: 0.0,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct SmcConfig {
    /// η, the switching gain.
    pub eta: f64,
    /// Φ, the boundary layer's half width (for `smc-boundary`).
    pub boundary_layer: f64,
    /// The nominal model the SMC inverts.
    pub nominal_model: PendulumParams,
}

impl Default for SmcConfig {
    fn default() -> Self {
        Self {
            eta: 1.0,
            boundary_layer: 0.05,
            nominal_model: PendulumParams::default(),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct PlantConfig {
    /// Which process is the plant (docs/hil.md); the keys below describe the pendulum
    /// that `plant-sim` (and the reference Python plant) simulate.
    pub kind: PlantKind,
    /// With `kind = "command"`: the program and its arguments; the launcher appends
    /// `--config FILE --instance NAME`.
    pub command: Vec<String>,
    /// With `kind = "external"`: how long the launcher waits for a plant to appear on
    /// the instance's services, and how long it may then stay silent (ms).
    pub external_timeout_ms: u64,
    /// With `kind = "command"` or `"external"`: drive the plant even with an unprotected
    /// law (projection or saturation off).
    pub allow_unprotected_law: bool,
    /// The plant's own actuator limit: the plant applies at most ±this u (N), whoever
    /// sent it, and flags the tick; 0: none.
    pub actuator_u_max: f64,
    pub model: PendulumParams,
    pub initial_angle_rad: f64,
    pub initial_rate_rad_s: f64,
    /// x3(0) (m) and x4(0) (m/s).
    pub initial_cart_position_m: f64,
    pub initial_cart_velocity_m_s: f64,
    /// The track runs over ±this (m): the plant ends the run when |x3| passes it; 0: an
    /// unlimited track.
    pub track_half_length_m: f64,
    pub rk4_substeps: u32,
    pub disturbance: DisturbanceConfig,
    pub sensor_noise: SensorNoiseConfig,
    pub sensor: SensorConfig,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            kind: PlantKind::Sim,
            command: Vec::new(),
            external_timeout_ms: 30_000,
            allow_unprotected_law: false,
            actuator_u_max: 0.0,
            model: PendulumParams::default(),
            initial_angle_rad: PI / 60.0,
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

impl Config {
    /// N = round(D/T): the run's last tick.
    pub fn ticks(&self) -> u64 {
        afsmc_common::time::tick_count(self.run.duration_s, self.timing.period_ns)
    }

    /// The plant's half of the tick for this run: the pendulum of `[plant]`, the actuation
    /// of `[timing]`, the limits of `[limits]`, the seed of `[run]`.
    pub fn plant_tick(&self) -> afsmc_model::PlantTick {
        afsmc_model::PlantTick::new(
            &self.plant.setup(),
            self.timing.period_ns,
            self.run.seed,
            self.timing.delay_ticks,
            self.timing.fallback,
            self.limits,
            self.ticks(),
        )
        .with_actuator_limit(if self.plant.actuator_u_max > 0.0 {
            self.plant.actuator_u_max
        } else {
            f64::INFINITY
        })
    }
}

impl Config {
    /// Whether the configured law is protected: the AFSMC with projection and saturation,
    /// an SMC with saturation (its command within ±u-max).
    pub fn law_is_protected(&self) -> bool {
        let a = &self.controller.afsmc;
        match self.controller.kind {
            ControllerKind::Afsmc => a.projection && a.saturation,
            ControllerKind::Smc | ControllerKind::SmcBoundary => a.saturation,
        }
    }

    /// The protections that are off, as the keys that turn them on (empty when protected).
    pub fn protections_off(&self) -> Vec<&'static str> {
        let a = &self.controller.afsmc;
        let mut off = Vec::new();
        if self.controller.kind == ControllerKind::Afsmc && !a.projection {
            off.push("controller.afsmc.projection");
        }
        if !a.saturation {
            off.push("controller.afsmc.saturation");
        }
        off
    }
}

impl PlantConfig {
    /// The simulated pendulum these keys describe.
    pub fn setup(&self) -> PlantSetup {
        PlantSetup {
            model: self.model,
            initial_angle_rad: self.initial_angle_rad,
            initial_rate_rad_s: self.initial_rate_rad_s,
            initial_cart_position_m: self.initial_cart_position_m,
            initial_cart_velocity_m_s: self.initial_cart_velocity_m_s,
            track_half_length_m: self.track_half_length_m,
            rk4_substeps: self.rk4_substeps,
            disturbance: self.disturbance,
            sensor_noise: self.sensor_noise,
            sensor: self.sensor,
        }
    }
}

/// Which process is the plant. After start-up the launcher treats all three alike: the
/// same supervision, the same report; the controller cannot tell them apart.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlantKind {
    /// The launcher starts `plant-sim`.
    Sim,
    /// The launcher starts `plant.command` (a hardware-in-the-loop plant in any language).
    Command,
    /// The launcher starts nothing and waits for a plant on the instance's services.
    External,
}

impl PlantKind {
    pub fn name(self) -> &'static str {
        match self {
            PlantKind::Sim => "sim",
            PlantKind::Command => "command",
            PlantKind::External => "external",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct FuzzyConfig {
    /// ξ(x) on (x1, x2).
    pub state_basis: BasisSpec,
    /// φ(s) on s.
    pub switching_basis: BasisSpec,
}

impl Default for FuzzyConfig {
    fn default() -> Self {
        Self {
            state_basis: paper_state_basis(),
            switching_basis: paper_switching_basis(false),
        }
    }
}

/// The cross-host bridge (docs/distributed.md): this host's end of the Zenoh link that
/// carries an instance's samples to and from the other host, byte for byte.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct BridgeConfig {
    /// `afsmc run` starts this host's bridge (the controller's side) beside the
    /// controller; the plant runs on another host behind its own bridge.
    pub start: bool,
    /// The name both hosts' bridges meet under (Zenoh keys `afsmc/<link>/…`); empty: the
    /// instance name, which both hosts then use.
    pub link: String,
    /// Zenoh's mode: the bridges connect to each other (peer) or through a router (client).
    pub mode: ZenohMode,
    /// Zenoh endpoints this bridge listens on and connects to, `tcp/<address>:<port>`.
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    /// Zenoh's multicast scouting (finds peers on the local network by itself).
    pub multicast_scouting: bool,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            start: false,
            link: String::new(),
            mode: ZenohMode::Peer,
            listen: vec!["tcp/127.0.0.1:7447".into()],
            connect: Vec::new(),
            multicast_scouting: false,
        }
    }
}

/// How a bridge joins the Zenoh network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ZenohMode {
    /// Straight to the other bridge (its `listen` endpoint in our `connect`, or the reverse).
    Peer,
    /// Through a Zenoh router named in `connect`.
    Client,
}

impl ZenohMode {
    pub fn name(self) -> &'static str {
        match self {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
        }
    }
}

/// Why an endpoint is not one this build's bridge can use; None when it can.
pub fn endpoint_problem(endpoint: &str) -> Option<&'static str> {
    let Some(rest) = endpoint.strip_prefix("tcp/") else {
        return Some("the bridge is built with Zenoh's TCP transport only: tcp/<address>:<port>");
    };
    let Some((host, port)) = rest.rsplit_once(':') else {
        return Some("a port is missing: tcp/<address>:<port>");
    };
    if host.is_empty() || host.contains('/') || host.contains('#') || host.contains('?') {
        return Some("an address is missing or malformed: tcp/<address>:<port>");
    }
    match port.parse::<u16>() {
        Ok(p) if p > 0 => None,
        _ => Some("the port must be a number from 1 to 65535"),
    }
}
