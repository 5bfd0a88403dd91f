//! The typed configuration: schema, defaults (equal to the `liu` profile and to SPEC.md's
//! defaults table), layering of profile, file and scenario, and validation.
//!
//! Every key is documented once, as comments, in `config/liu.toml`.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use crate::fuzzy::{paper_state_basis, paper_switching_basis, BasisSpec, FuzzyBasis};
use crate::pendulum::PendulumParams;
use crate::reference::Reference;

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
    pub limits: LimitsConfig,
    pub fuzzy: FuzzyConfig,
    pub realtime: RealtimeConfig,
    pub supervision: SupervisionConfig,
    pub faults: FaultsConfig,
    pub soak: SoakConfig,
    pub bridge: BridgeConfig,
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
            limits: LimitsConfig::default(),
            fuzzy: FuzzyConfig::default(),
            realtime: RealtimeConfig::default(),
            supervision: SupervisionConfig::default(),
            faults: FaultsConfig::default(),
            soak: SoakConfig::default(),
            bridge: BridgeConfig::default(),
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

/// SPEC.md's robustness scenarios: presets of the plant's keys.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Scenario {
    Nominal,
    Sine,
    Step,
    Heavy,
    Noisy,
}

impl Scenario {
    pub const ALL: [Scenario; 5] = [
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

/// The plant's action when the control due for a tick is missing or not finite.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FallbackPolicy {
    /// Hold the last applied u.
    Hold,
    /// Apply u = 0.
    Zero,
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
    pub afsmc: AfsmcConfig,
    pub smc: SmcConfig,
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
            afsmc: AfsmcConfig::default(),
            smc: SmcConfig::default(),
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
}

impl Default for SupervisionConfig {
    fn default() -> Self {
        Self {
            restart: false,
            restart_backoff_ms: 100,
            max_restarts: 5,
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
    /// Deadline misses at most this many per million ticks.
    pub misses_per_million_budget: f64,
}

impl Default for SoakConfig {
    fn default() -> Self {
        Self {
            lateness_p99_budget_us: 200.0,
            round_trip_p99_budget_us: 100.0,
            misses_per_million_budget: 1000.0,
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
}

impl FaultsConfig {
    /// True when tick `k` is a multiple of `every` (> 0).
    pub fn hits(every: u64, k: u64) -> bool {
        every > 0 && k > 0 && k.is_multiple_of(every)
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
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
}

impl Default for AfsmcConfig {
    fn default() -> Self {
        Self {
            r1: 50.0,
            r2: 1.0,
            r3: 10.0,
            theta_init: 0.1,
            offset: 0.001,
            projection: false,
            g_min: 0.05,
            theta_max: 1000.0,
            saturation: false,
            u_max: 50.0,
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
    pub model: PendulumParams,
    pub initial_angle_rad: f64,
    pub initial_rate_rad_s: f64,
    pub rk4_substeps: u32,
    pub disturbance: DisturbanceConfig,
    pub sensor_noise: SensorNoiseConfig,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            kind: PlantKind::Sim,
            command: Vec::new(),
            external_timeout_ms: 30_000,
            model: PendulumParams::default(),
            initial_angle_rad: PI / 60.0,
            initial_rate_rad_s: 0.0,
            rk4_substeps: 1,
            disturbance: DisturbanceConfig::None,
            sensor_noise: SensorNoiseConfig::default(),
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
pub struct LimitsConfig {
    /// |x1| beyond this: the pendulum fell, the run fails.
    pub fallen_angle_rad: f64,
    /// A state sample with |x1| or |x2| beyond these is rejected.
    pub max_angle_rad: f64,
    pub max_rate_rad_s: f64,
}

impl Default for LimitsConfig {
    fn default() -> Self {
        Self {
            fallen_angle_rad: PI / 3.0,
            max_angle_rad: PI / 3.0,
            max_rate_rad_s: 20.0,
        }
    }
}

impl LimitsConfig {
    /// A state sample the controller may use: finite and within the physical limits.
    pub fn accepts(&self, x1: f64, x2: f64) -> bool {
        x1.is_finite()
            && x2.is_finite()
            && x1.abs() <= self.max_angle_rad
            && x2.abs() <= self.max_rate_rad_s
    }

    /// The pendulum fell (or the state is not finite).
    pub fn fallen(&self, x1: f64) -> bool {
        !(x1.abs() <= self.fallen_angle_rad)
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

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields, rename_all = "kebab-case")]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority 1–99; 0 keeps the normal policy.
    pub fifo_priority: u8,
    /// Pin both processes to `cpu`.
    pub pin_cpu: bool,
    pub cpu: usize,
    pub mlockall: bool,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self {
            fifo_priority: 0,
            pin_cpu: true,
            cpu: 0,
            mlockall: false,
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

/// One key that failed validation.
#[derive(Clone, Debug, PartialEq)]
pub struct Invalid {
    pub key: String,
    pub value: String,
    pub allowed: String,
}

impl std::fmt::Display for Invalid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "`{}` = {}: {}", self.key, self.value, self.allowed)
    }
}

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read the configuration file {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    /// The text is not TOML, or a key is unknown or has the wrong type.
    #[error("{origin}: {key_hint}{message}")]
    Parse {
        origin: String,
        key_hint: String,
        message: String,
    },
    /// No profile of that name is built in.
    #[error("unknown profile {name:?}; the built-in profiles are: {available}")]
    UnknownProfile { name: String, available: String },
    /// Values out of range or inconsistent.
    #[error("invalid configuration:\n{}", .0.iter().map(|i| format!("  - {i}")).collect::<Vec<_>>().join("\n"))]
    Invalid(Vec<Invalid>),
}

/// The profiles built into every binary: (name, TOML text).
pub const PROFILES: &[(&str, &str)] = &[
    ("liu", include_str!("../../config/liu.toml")),
    ("paper", include_str!("../../config/paper.toml")),
    // The gains `afsmc tune` found for the paper's reference (issue 8).
    ("tuned", include_str!("../../config/tuned.toml")),
    // The reference Python HIL plant as the plant (docs/hil.md).
    ("hil-python", include_str!("../../config/hil-python.toml")),
];

/// The TOML text of a built-in profile.
pub fn profile_text(name: &str) -> Result<&'static str, ConfigError> {
    PROFILES
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, text)| *text)
        .ok_or_else(|| ConfigError::UnknownProfile {
            name: name.into(),
            available: PROFILES
                .iter()
                .map(|(n, _)| *n)
                .collect::<Vec<_>>()
                .join(", "),
        })
}

/// Parses one layer (a profile or a user's file): checks every key and type against the
/// schema, naming the key path on error, and returns it as a TOML table.
fn parse_layer(origin: &str, text: &str) -> Result<toml::Table, ConfigError> {
    let table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| ConfigError::Parse {
            origin: origin.into(),
            key_hint: "not valid TOML: ".into(),
            message: e.to_string(),
        })?;
    let deserializer = toml::Deserializer::new(text);
    if let Err(e) = serde_path_to_error::deserialize::<_, Config>(deserializer) {
        let path = e.path().to_string();
        return Err(ConfigError::Parse {
            origin: origin.into(),
            key_hint: if path == "." {
                String::new()
            } else {
                format!("key `{path}`: ")
            },
            message: e.into_inner().message().to_string(),
        });
    }
    Ok(table)
}

/// The tables whose `kind` selects which other keys they have (tagged enums): a layer
/// that changes the kind replaces the table whole. Other tables with a `kind` key
/// (`controller`, `plant`) merge key by key like every table.
const TAGGED_TABLES: [&str; 1] = ["plant.disturbance"];

/// Merges `over` into `base` (the table at `path`), key by key; a tagged table whose
/// `kind` changes is replaced whole.
fn merge(base: &mut toml::Table, over: toml::Table, path: &str) {
    for (key, value) in over {
        let here = if path.is_empty() {
            key.clone()
        } else {
            format!("{path}.{key}")
        };
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o))
                if !TAGGED_TABLES.contains(&here.as_str())
                    || b.get("kind") == o.get("kind")
                    || o.get("kind").is_none() =>
            {
                merge(b, o, &here)
            }
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// A configuration file given by the user: where it came from, and its text.
#[derive(Clone, Debug)]
pub struct ConfigFile {
    pub origin: String,
    pub text: String,
}

impl ConfigFile {
    /// Reads the file at `path`.
    pub fn read(path: &std::path::Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Ok(Self {
            origin: path.display().to_string(),
            text,
        })
    }
}

impl Config {
    /// The built-in defaults, then the profile (`profile`, else the file's `profile = …`,
    /// else `liu`), then the keys the file names. Not yet validated.
    pub fn layered(
        profile: Option<&str>,
        file: Option<&ConfigFile>,
    ) -> Result<Config, ConfigError> {
        let file_table = match file {
            Some(f) => Some(parse_layer(&f.origin, &f.text)?),
            None => None,
        };
        let file_profile = file_table
            .as_ref()
            .and_then(|t| t.get("profile"))
            .and_then(|v| v.as_str())
            .map(str::to_owned);
        let name = profile
            .map(str::to_owned)
            .or(file_profile)
            .unwrap_or_else(|| "liu".into());
        let profile_table =
            parse_layer(&format!("built-in profile {name:?}"), profile_text(&name)?)?;

        let mut table =
            toml::Table::try_from(Config::default()).map_err(|e| ConfigError::Parse {
                origin: "built-in defaults".into(),
                key_hint: String::new(),
                message: e.to_string(),
            })?;
        merge(&mut table, profile_table, "");
        if let Some(t) = file_table {
            merge(&mut table, t, "");
        }
        table.insert("profile".into(), toml::Value::String(name));
        let config: Config =
            toml::Value::Table(table)
                .try_into()
                .map_err(|e: toml::de::Error| ConfigError::Parse {
                    origin: "merged configuration".into(),
                    key_hint: String::new(),
                    message: e.to_string(),
                })?;
        Ok(config)
    }

    /// Applies a scenario preset (SPEC.md) to the plant's keys.
    pub fn apply_scenario(&mut self, scenario: Scenario) {
        self.run.scenario = scenario;
        match scenario {
            Scenario::Nominal => {}
            Scenario::Sine => {
                self.plant.disturbance = DisturbanceConfig::Sine {
                    amplitude: 0.5,
                    angular_frequency_rad_s: 1.0,
                }
            }
            Scenario::Step => {
                self.plant.disturbance = DisturbanceConfig::Step {
                    amplitude: 0.5,
                    start_s: 5.0,
                }
            }
            Scenario::Heavy => {
                self.plant.model.pole_mass_kg = 0.2;
                self.plant.model.half_length_m = 0.6;
            }
            Scenario::Noisy => {
                self.plant.sensor_noise = SensorNoiseConfig {
                    angle_std_rad: 1e-4,
                    rate_std_rad_s: 1e-4,
                }
            }
        }
    }

    /// The configuration as TOML text, complete.
    pub fn to_toml(&self) -> String {
        toml::to_string(self)
            .unwrap_or_else(|e| format!("# could not write the configuration as TOML: {e}\n"))
    }

    /// The period in seconds.
    pub fn period_s(&self) -> f64 {
        self.timing.period_ns as f64 / 1e9
    }

    /// Checks ranges and relations; every problem is listed with its key, value and what is allowed.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let mut bad = Vec::new();
        let mut check = |ok: bool, key: &str, value: String, allowed: &str| {
            if !ok {
                bad.push(Invalid {
                    key: key.into(),
                    value,
                    allowed: allowed.into(),
                });
            }
        };
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let non_negative = |v: f64| v.is_finite() && v >= 0.0;

        let t = &self.timing;
        check(
            (10_000..=1_000_000_000).contains(&t.period_ns),
            "timing.period-ns",
            t.period_ns.to_string(),
            "from 10000 (100 kHz) to 1000000000 (1 Hz)",
        );
        let r = &self.run;
        check(
            positive(r.duration_s) && r.duration_s <= 1e6,
            "run.duration-s",
            r.duration_s.to_string(),
            "a number of seconds > 0 and at most 1e6",
        );
        check(
            t.control_deadline_ns > 0 && t.control_deadline_ns <= t.period_ns,
            "timing.control-deadline-ns",
            t.control_deadline_ns.to_string(),
            &format!(
                "> 0 and at most the period, timing.period-ns = {}",
                t.period_ns
            ),
        );
        check(
            t.watchdog_ns > t.period_ns,
            "timing.watchdog-ns",
            t.watchdog_ns.to_string(),
            &format!("longer than the period, timing.period-ns = {}", t.period_ns),
        );
        check(
            t.delay_ticks <= 1,
            "timing.delay-ticks",
            t.delay_ticks.to_string(),
            "0 or 1",
        );
        check(
            t.startup_timeout_ms > 0,
            "timing.startup-timeout-ms",
            t.startup_timeout_ms.to_string(),
            "> 0",
        );
        check(
            t.lockstep_timeout_ms > 0,
            "timing.lockstep-timeout-ms",
            t.lockstep_timeout_ms.to_string(),
            "> 0",
        );

        let rf = &self.reference;
        check(
            rf.amplitude_rad.is_finite(),
            "reference.amplitude-rad",
            rf.amplitude_rad.to_string(),
            "a finite number",
        );
        check(
            non_negative(rf.angular_frequency_rad_s),
            "reference.angular-frequency-rad-s",
            rf.angular_frequency_rad_s.to_string(),
            "a finite number >= 0",
        );

        let c = &self.controller;
        check(
            positive(c.k1),
            "controller.k1",
            c.k1.to_string(),
            "a finite number > 0",
        );
        check(
            c.safe_u.is_finite(),
            "controller.safe-u",
            c.safe_u.to_string(),
            "a finite number",
        );
        let a = &c.afsmc;
        for (key, v) in [
            ("controller.afsmc.r1", a.r1),
            ("controller.afsmc.r2", a.r2),
            ("controller.afsmc.r3", a.r3),
        ] {
            check(
                non_negative(v),
                key,
                v.to_string(),
                "an adaptation rate: a finite number >= 0",
            );
        }
        check(
            a.theta_init.is_finite(),
            "controller.afsmc.theta-init",
            a.theta_init.to_string(),
            "a finite number",
        );
        check(
            non_negative(a.offset),
            "controller.afsmc.offset",
            a.offset.to_string(),
            "a finite number >= 0 (0.001 in the book, 0 for none)",
        );
        check(
            positive(a.g_min),
            "controller.afsmc.g-min",
            a.g_min.to_string(),
            "a finite number > 0",
        );
        check(
            positive(a.theta_max),
            "controller.afsmc.theta-max",
            a.theta_max.to_string(),
            "a finite number > 0",
        );
        check(
            positive(a.u_max),
            "controller.afsmc.u-max",
            a.u_max.to_string(),
            "a finite number > 0",
        );
        check(
            !a.projection || a.theta_init.abs() <= a.theta_max,
            "controller.afsmc.theta-init",
            a.theta_init.to_string(),
            &format!("within ±theta-max ({}) when projection is on", a.theta_max),
        );
        let s = &c.smc;
        check(
            positive(s.eta),
            "controller.smc.eta",
            s.eta.to_string(),
            "a finite number > 0",
        );
        check(
            positive(s.boundary_layer),
            "controller.smc.boundary-layer",
            s.boundary_layer.to_string(),
            "a finite number > 0",
        );
        check_model(&mut check, "controller.smc.nominal-model", &s.nominal_model);

        let p = &self.plant;
        check(
            p.kind != PlantKind::Command || p.command.first().is_some_and(|c| !c.is_empty()),
            "plant.command",
            format!("{:?}", p.command),
            "with plant.kind = \"command\": the program and its arguments, a non-empty list, \
             e.g. [\"python3\", \"integration-tests/hil/plant.py\"]",
        );
        check(
            p.external_timeout_ms > 0,
            "plant.external-timeout-ms",
            p.external_timeout_ms.to_string(),
            "> 0",
        );
        check(
            p.kind == PlantKind::Sim || r.mode != Mode::Inprocess,
            "run.mode",
            format!("\"{}\"", r.mode.name()),
            &format!(
                "lockstep or realtime with plant.kind = \"{}\" (inprocess simulates the plant \
                 inside the launcher)",
                p.kind.name()
            ),
        );
        check_model(&mut check, "plant.model", &p.model);
        let l = &self.limits;
        check(
            p.initial_angle_rad.is_finite() && p.initial_angle_rad.abs() < l.max_angle_rad,
            "plant.initial-angle-rad",
            p.initial_angle_rad.to_string(),
            &format!(
                "a finite angle within ±limits.max-angle-rad ({})",
                l.max_angle_rad
            ),
        );
        check(
            p.initial_rate_rad_s.is_finite() && p.initial_rate_rad_s.abs() < l.max_rate_rad_s,
            "plant.initial-rate-rad-s",
            p.initial_rate_rad_s.to_string(),
            &format!(
                "a finite rate within ±limits.max-rate-rad-s ({})",
                l.max_rate_rad_s
            ),
        );
        check(
            (1..=1000).contains(&p.rk4_substeps),
            "plant.rk4-substeps",
            p.rk4_substeps.to_string(),
            "from 1 to 1000",
        );
        match p.disturbance {
            DisturbanceConfig::None => {}
            DisturbanceConfig::Sine {
                amplitude,
                angular_frequency_rad_s,
            } => {
                check(
                    amplitude.is_finite(),
                    "plant.disturbance.amplitude",
                    amplitude.to_string(),
                    "a finite number",
                );
                check(
                    non_negative(angular_frequency_rad_s),
                    "plant.disturbance.angular-frequency-rad-s",
                    angular_frequency_rad_s.to_string(),
                    "a finite number >= 0",
                );
            }
            DisturbanceConfig::Step { amplitude, start_s } => {
                check(
                    amplitude.is_finite(),
                    "plant.disturbance.amplitude",
                    amplitude.to_string(),
                    "a finite number",
                );
                check(
                    non_negative(start_s),
                    "plant.disturbance.start-s",
                    start_s.to_string(),
                    "a finite time >= 0",
                );
            }
            DisturbanceConfig::Noise { std, cutoff_hz } => {
                check(
                    non_negative(std),
                    "plant.disturbance.std",
                    std.to_string(),
                    "a finite number >= 0",
                );
                let nyquist = 0.5e9 / t.period_ns as f64;
                check(
                    positive(cutoff_hz) && cutoff_hz <= nyquist,
                    "plant.disturbance.cutoff-hz",
                    cutoff_hz.to_string(),
                    &format!("> 0 and at most half the tick rate ({nyquist} Hz)"),
                );
            }
        }
        let n = &p.sensor_noise;
        check(
            non_negative(n.angle_std_rad),
            "plant.sensor-noise.angle-std-rad",
            n.angle_std_rad.to_string(),
            "a finite number >= 0",
        );
        check(
            non_negative(n.rate_std_rad_s),
            "plant.sensor-noise.rate-std-rad-s",
            n.rate_std_rad_s.to_string(),
            "a finite number >= 0",
        );

        check(
            positive(l.fallen_angle_rad) && l.fallen_angle_rad < PI,
            "limits.fallen-angle-rad",
            l.fallen_angle_rad.to_string(),
            "an angle > 0 and < π",
        );
        check(
            positive(l.max_angle_rad) && l.max_angle_rad < PI,
            "limits.max-angle-rad",
            l.max_angle_rad.to_string(),
            "an angle > 0 and < π",
        );
        check(
            positive(l.max_rate_rad_s),
            "limits.max-rate-rad-s",
            l.max_rate_rad_s.to_string(),
            "a finite rate > 0",
        );

        for (key, spec, inputs) in [
            ("fuzzy.state-basis", &self.fuzzy.state_basis, 2),
            ("fuzzy.switching-basis", &self.fuzzy.switching_basis, 1),
        ] {
            if let Err(e) = FuzzyBasis::compile(spec, inputs) {
                check(
                    false,
                    &format!("{key}.{}", e.at),
                    "(see message)".into(),
                    &e.message,
                );
            }
        }
        check(
            self.realtime.fifo_priority <= 99,
            "realtime.fifo-priority",
            self.realtime.fifo_priority.to_string(),
            "0 (normal scheduling) or a SCHED_FIFO priority from 1 to 99",
        );
        let b = &self.bridge;
        for (list, key) in [(&b.listen, "bridge.listen"), (&b.connect, "bridge.connect")] {
            for (i, endpoint) in list.iter().enumerate() {
                if let Some(why) = endpoint_problem(endpoint) {
                    check(false, &format!("{key}[{i}]"), format!("{endpoint:?}"), why);
                }
            }
        }
        check(
            b.link.is_empty() || crate::wire::check_instance_name(&b.link).is_ok(),
            "bridge.link",
            format!("{:?}", b.link),
            "empty (the instance name) or 1-48 characters from a-z A-Z 0-9 - _",
        );
        check(
            b.mode != ZenohMode::Client || !b.connect.is_empty(),
            "bridge.connect",
            format!("{:?}", b.connect),
            "with bridge.mode = \"client\": the Zenoh router's endpoint, \
             e.g. [\"tcp/192.168.1.10:7447\"]",
        );
        check(
            !b.listen.is_empty() || !b.connect.is_empty() || b.multicast_scouting,
            "bridge.listen",
            "[]".into(),
            "an endpoint to listen on, or one in bridge.connect: otherwise the bridge \
             can reach no other host",
        );
        check(
            !b.start || (p.kind == PlantKind::External && r.mode != Mode::Inprocess),
            "bridge.start",
            "true".into(),
            &format!(
                "with the plant on another host: plant.kind = \"external\" (it is \"{}\") \
                 and run.mode lockstep or realtime (it is \"{}\")",
                p.kind.name(),
                r.mode.name()
            ),
        );
        check(
            PROFILES.iter().any(|(n, _)| *n == self.profile),
            "profile",
            format!("{:?}", self.profile),
            "a built-in profile name",
        );
        if bad.is_empty() {
            Ok(())
        } else {
            Err(ConfigError::Invalid(bad))
        }
    }
}

fn check_model(check: &mut impl FnMut(bool, &str, String, &str), prefix: &str, m: &PendulumParams) {
    for (name, v) in [
        ("gravity-m-s2", m.gravity_m_s2),
        ("pole-mass-kg", m.pole_mass_kg),
        ("cart-mass-kg", m.cart_mass_kg),
        ("half-length-m", m.half_length_m),
    ] {
        check(
            v.is_finite() && v > 0.0,
            &format!("{prefix}.{name}"),
            v.to_string(),
            "a finite number > 0",
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn file(text: &str) -> ConfigFile {
        ConfigFile {
            origin: "test.toml".into(),
            text: text.into(),
        }
    }

    #[test]
    fn defaults_equal_the_liu_profile_and_validate() {
        let layered = Config::layered(None, None).unwrap();
        assert_eq!(layered, Config::default());
        Config::default().validate().unwrap();
    }

    #[test]
    fn paper_profile_changes_only_its_keys() {
        let c = Config::layered(Some("paper"), None).unwrap();
        assert_eq!(c.profile, "paper");
        assert_eq!(c.controller.k1, 5.0);
        assert_eq!(c.controller.afsmc.r1, 5.0);
        assert_eq!(c.controller.afsmc.offset, 0.0);
        assert_eq!(c.reference.angular_frequency_rad_s, PI);
        assert_eq!(c.timing, TimingConfig::default());
        c.validate().unwrap();
    }

    #[test]
    fn the_file_names_its_profile_and_overrides_keys() {
        let c = Config::layered(
            None,
            Some(&file("profile = \"paper\"\n[controller]\nk1 = 7.0\n")),
        )
        .unwrap();
        assert_eq!(c.profile, "paper");
        assert_eq!(c.controller.k1, 7.0);
        assert_eq!(c.controller.afsmc.r1, 5.0);
        let c = Config::layered(Some("liu"), Some(&file("profile = \"paper\"\n"))).unwrap();
        assert_eq!(c.profile, "liu");
    }

    #[test]
    fn unknown_keys_and_wrong_types_name_the_key() {
        let e = Config::layered(None, Some(&file("[controller.afsmc]\nrr1 = 3.0\n"))).unwrap_err();
        let m = e.to_string();
        assert!(m.contains("controller.afsmc") && m.contains("rr1"), "{m}");
        let e = Config::layered(None, Some(&file("[timing]\nperiod-ns = \"fast\"\n"))).unwrap_err();
        assert!(e.to_string().contains("timing.period-ns"), "{e}");
        let e = Config::layered(None, Some(&file("this is not toml"))).unwrap_err();
        assert!(e.to_string().contains("not valid TOML"), "{e}");
        assert!(matches!(
            Config::layered(Some("nope"), None),
            Err(ConfigError::UnknownProfile { .. })
        ));
    }

    #[test]
    fn out_of_range_values_name_key_value_and_range() {
        let mut c = Config::default();
        c.controller.afsmc.r1 = -1.0;
        c.timing.control_deadline_ns = 2_000_000;
        let m = c.validate().unwrap_err().to_string();
        assert!(m.contains("controller.afsmc.r1") && m.contains("-1"), "{m}");
        assert!(
            m.contains("timing.control-deadline-ns") && m.contains("2000000"),
            "{m}"
        );
        let mut c = Config::default();
        c.fuzzy.state_basis.inputs[1].terms[0].membership = crate::fuzzy::Membership::Gaussian {
            center: 0.0,
            width: 0.0,
        };
        let m = c.validate().unwrap_err().to_string();
        assert!(m.contains("fuzzy.state-basis.inputs[1].terms[0]"), "{m}");
    }

    #[test]
    fn an_empty_rule_base_is_refused() {
        let e = Config::layered(None, Some(&file("[fuzzy.switching-basis]\nrules = []\n")))
            .unwrap()
            .validate()
            .unwrap_err();
        assert!(e.to_string().contains("fuzzy.switching-basis.rules"), "{e}");
    }

    #[test]
    fn changing_the_disturbance_kind_replaces_its_table() {
        let c = Config::layered(
            None,
            Some(&file(
                "[plant.disturbance]\nkind = \"step\"\namplitude = 1.0\nstart-s = 2.0\n",
            )),
        )
        .unwrap();
        assert_eq!(
            c.plant.disturbance,
            DisturbanceConfig::Step {
                amplitude: 1.0,
                start_s: 2.0
            }
        );
    }

    #[test]
    fn a_kind_that_selects_no_keys_keeps_the_other_keys_of_the_profile() {
        let c = Config::layered(
            Some("paper"),
            Some(&file(
                "[controller]\nkind = \"smc\"\n[plant]\nkind = \"command\"\ncommand = [\"./rig\"]\n",
            )),
        )
        .unwrap();
        assert_eq!(c.controller.kind, ControllerKind::Smc);
        assert_eq!(c.controller.k1, 5.0, "paper's k1 stays");
        assert_eq!(c.controller.afsmc.r1, 5.0);
        assert_eq!(c.plant.kind, PlantKind::Command);
        assert_eq!(c.plant.command, vec!["./rig".to_string()]);
        c.validate().unwrap();
    }

    #[test]
    fn the_plant_source_is_validated() {
        let hil = Config::layered(Some("hil-python"), None).unwrap();
        hil.validate().unwrap();
        assert_eq!(hil.plant.kind, PlantKind::Command);
        let mut c = Config::default();
        assert_eq!(c.plant.kind, PlantKind::Sim);
        c.plant.kind = PlantKind::Command;
        let m = c.validate().unwrap_err().to_string();
        assert!(m.contains("plant.command"), "{m}");
        c.plant.command = vec!["python3".into()];
        c.validate().unwrap();
        c.plant.kind = PlantKind::External;
        c.plant.external_timeout_ms = 0;
        c.run.mode = Mode::Inprocess;
        let m = c.validate().unwrap_err().to_string();
        assert!(
            m.contains("run.mode") && m.contains("plant.external-timeout-ms"),
            "{m}"
        );
    }

    #[test]
    fn the_printed_configuration_reads_back_equal() {
        let mut c = Config::layered(Some("paper"), None).unwrap();
        c.apply_scenario(Scenario::Noisy);
        let back = Config::layered(None, Some(&file(&c.to_toml()))).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn the_bridge_table_is_validated_key_by_key() {
        let c = Config::default();
        assert_eq!(c.bridge.listen, vec!["tcp/127.0.0.1:7447".to_string()]);
        assert!(!c.bridge.multicast_scouting && !c.bridge.start);
        let c = Config::layered(
            None,
            Some(&file(
                "[plant]\nkind = \"external\"\n[bridge]\nstart = true\nlink = \"rig-1\"\n\
                 mode = \"client\"\nlisten = []\nconnect = [\"tcp/10.0.0.2:7447\"]\n",
            )),
        )
        .unwrap();
        c.validate().unwrap();
        assert_eq!(c.bridge.mode, ZenohMode::Client);
        let e = Config::layered(None, Some(&file("[bridge]\nlisen = []\n"))).unwrap_err();
        assert!(e.to_string().contains("lisen"), "{e}");
        let e = Config::layered(None, Some(&file("[bridge]\nmode = \"router\"\n"))).unwrap_err();
        assert!(e.to_string().contains("bridge.mode"), "{e}");

        let mut c = Config::default();
        c.bridge.listen = vec!["udp/127.0.0.1:7447".into(), "tcp/127.0.0.1".into()];
        c.bridge.connect = vec!["tcp/127.0.0.1:99999".into()];
        c.bridge.link = "a/b".into();
        c.bridge.start = true;
        let m = c.validate().unwrap_err().to_string();
        for key in [
            "bridge.listen[0]",
            "bridge.listen[1]",
            "bridge.connect[0]",
            "bridge.link",
            "bridge.start",
        ] {
            assert!(m.contains(key), "{key} in {m}");
        }
        let mut c = Config::default();
        c.bridge.mode = ZenohMode::Client;
        let m = c.validate().unwrap_err().to_string();
        assert!(m.contains("bridge.connect"), "{m}");
        c.bridge.connect = vec!["tcp/[::1]:7447".into()];
        c.validate().unwrap();
        c.bridge.listen.clear();
        c.bridge.connect.clear();
        c.bridge.mode = ZenohMode::Peer;
        let m = c.validate().unwrap_err().to_string();
        assert!(m.contains("bridge.listen"), "{m}");
    }

    proptest! {
        #[test]
        fn no_text_makes_the_loader_panic(text in "\\PC{0,200}") {
            if let Ok(c) = Config::layered(None, Some(&file(&text))) {
                let _ = c.validate();
            }
        }

        #[test]
        fn no_number_makes_validation_panic(v in proptest::num::f64::ANY, i in 0usize..6) {
            let mut c = Config::default();
            match i {
                0 => c.controller.k1 = v,
                1 => c.controller.afsmc.r2 = v,
                2 => c.plant.model.half_length_m = v,
                3 => c.reference.amplitude_rad = v,
                4 => c.limits.max_rate_rad_s = v,
                _ => c.run.duration_s = v,
            }
            let _ = c.validate();
        }
    }
}
