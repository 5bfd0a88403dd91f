//! `afsmc`: runs the AFSMC against the inverted pendulum and reports (docs/report.md).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use afsmc_common::bounded;
use afsmc_common::wire::check_instance_name;
use afsmc_config::{Config, ConfigFile, ControllerKind, Mode, PlantKind, Scenario};
use afsmc_launcher::inprocess::run_inprocess_streaming;
use afsmc_launcher::record::{summary, Ending, Report, Timing};
use afsmc_launcher::stream::RunSink;
use afsmc_launcher::{launcher, soak as soak_report_mod, tune};
use anyhow::Context as _;
use clap::{Parser, Subcommand, ValueEnum};

#[derive(Parser, Debug)]
#[command(
    name = "afsmc",
    version,
    about = "Adaptive fuzzy sliding mode control of an inverted pendulum, in real time.",
    long_about = "Runs the adaptive fuzzy sliding mode controller (AFSMC) of the paper against a \
                  simulated inverted pendulum and writes a report (tracking error, chattering, \
                  timing), the per-tick telemetry and the effective configuration."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the controller against the plant and write a report.
    Run(RunArgs),
    /// Run the realtime loop for minutes or hours, optionally under load, and judge its
    /// timing against a budget, beside the machine's own timer measured in the same run.
    Soak(SoakArgs),
    /// Search the AFSMC's gains over the robustness scenarios and write a profile TOML.
    Tune(TuneArgs),
    /// Print or check configurations.
    #[command(subcommand)]
    Config(ConfigCommand),
    /// Overlay the tracking and u of several runs in one PNG and print their metrics side
    /// by side with the paper's Table 1.
    Compare(CompareArgs),
    /// Show a running instance live in the terminal (read-only: it publishes nothing).
    Watch(WatchArgs),
    /// List this user's running instances: name, pids, profile, mode, tick, started, and
    /// the processes on each of their services.
    Ls,
    /// Change keys of a running instance at one tick, keeping its adaptation (`afsmc
    /// params` lists the keys that can change live).
    Set(SetArgs),
    /// Print the values in force of a running instance's live keys.
    Get(GetArgs),
    /// Print every key of a running instance that can change live, with its value.
    Params(OperatorArgs),
    /// Stop a running instance cleanly: the run ends at the next tick and its report is
    /// written, as on Ctrl-C.
    Stop(OperatorArgs),
    /// Put a running instance's controller into its safe state at the next tick
    /// (u = controller.safe-u, the adaptation frozen), held until `afsmc resume`.
    Estop(OperatorArgs),
    /// Leave an estop: the controller steps its law again, from the adaptation it kept.
    Resume(OperatorArgs),
}

#[derive(clap::Args, Debug)]
struct OperatorArgs {
    /// The running instance (the `--instance` of its `afsmc run`); left out, the one
    /// running instance (`afsmc ls` lists them).
    #[arg(long, value_name = "NAME")]
    instance: Option<String>,
    /// How long to wait for the controller's answer (s).
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    timeout_s: f64,
}

#[derive(clap::Args, Debug)]
struct SetArgs {
    #[command(flatten)]
    target: OperatorArgs,
    /// KEY=VALUE pairs, e.g. controller.k1=4.5 reference.amplitude-rad=0.2; checked as
    /// the configuration file is, all taking effect at the same tick.
    #[arg(required = true, num_args = 1.., value_name = "KEY=VALUE")]
    pairs: Vec<String>,
    /// Take effect at this tick (the first accepted state with seq ≥ it), not the next
    /// one; a tick already run is refused. The answer comes when it has taken effect
    /// (raise --timeout-s to wait for a tick far ahead).
    #[arg(long, value_name = "TICK")]
    at_tick: Option<u64>,
}

#[derive(clap::Args, Debug)]
struct GetArgs {
    #[command(flatten)]
    target: OperatorArgs,
    /// The keys to print (default: every live key).
    #[arg(value_name = "KEY")]
    keys: Vec<String>,
}

#[derive(clap::Args, Debug)]
struct CompareArgs {
    /// Run folders written by `afsmc run` (each with report.json and telemetry.csv).
    #[arg(required = true, num_args = 1.., value_name = "RUN_DIR")]
    runs: Vec<PathBuf>,
    /// Where to write the overlay figure.
    #[arg(long, value_name = "FILE", default_value = "compare.png")]
    out: PathBuf,
}

#[derive(clap::Args, Debug)]
struct WatchArgs {
    /// The instance to attach to (the `--instance` of its `afsmc run`); left out, the one
    /// running instance (`afsmc ls` lists them).
    #[arg(long, value_name = "NAME")]
    instance: Option<String>,
    /// Seconds of history in the charts.
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    window: f64,
    /// Redraws per second.
    #[arg(long, value_name = "HZ", default_value_t = 4.0)]
    refresh: f64,
    /// Leave as soon as the instance has ended (default: keep the last view until q).
    #[arg(long)]
    exit_when_ended: bool,
}

#[derive(Subcommand, Debug)]
enum ConfigCommand {
    /// Print the effective configuration as TOML (every key).
    Print {
        /// Built-in profile to start from: liu (the book's code), paper (as printed) or
        /// tuned (found by `afsmc tune` for the paper's reference).
        #[arg(long, default_value = "liu")]
        profile: String,
    },
    /// Validate a configuration file; exit 0 if it is valid, 2 if not. Nothing runs.
    Check {
        /// The TOML file to check.
        file: PathBuf,
    },
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum ModeArg {
    Inprocess,
    Lockstep,
    Realtime,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum ScenarioArg {
    Nominal,
    Sine,
    Step,
    Heavy,
    Noisy,
    Pole,
    Rig,
    Encoder,
    Balance,
    CartSquare,
    PaperTrack,
    RigTrack,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum ControllerArg {
    Afsmc,
    Smc,
    SmcBoundary,
}

#[derive(clap::Args, Debug)]
struct RunArgs {
    /// TOML file whose keys override the profile (only the keys it names).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Built-in profile: liu (the book's code, the default), paper (constants as printed)
    /// or tuned (found by `afsmc tune` for the paper's reference 0.1·sin(πt)).
    /// Default: the file's `profile = "…"`, else liu.
    #[arg(long, value_name = "NAME")]
    profile: Option<String>,
    /// Robustness scenario: nominal, sine (d = 0.5·sin t), step (d = 0.5 from 5 s), heavy
    /// (m = 0.2 kg, l = 0.6 m in the plant only), noisy (sensor noise σ = 1e-4), pole
    /// (m = 0.5 kg, l = 0.3 m), rig (mc = 10.5 kg, m = 5 kg, l = 0.3 m, the plant's
    /// actuator limited to ±300 N), encoder (4096 counts per revolution, no rate: the
    /// controller estimates it). On a ±0.4 m track, with the cart's outer loop (cascade
    /// unless the configuration chose one) and its soft limit 0.1 m inside the ends:
    /// balance (x1(0) = 3°, reference 0), cart-square (the cart follows ±0.2 m at 0.1 Hz),
    /// paper-track (the paper's reference 0.1·sin(πt)); rig-track: rig's masses and
    /// actuator on a ±0.5 m track, the paper's reference. Default: the configuration's
    /// run.scenario (nominal).
    #[arg(long, value_enum)]
    scenario: Option<ScenarioArg>,
    /// inprocess: one process, no IPC (the pure simulation); lockstep: two processes over
    /// iceoryx2, the plant waiting for every answer (deterministic, as fast as IPC allows);
    /// realtime: two processes, the plant paced at the period (1 kHz). Default: the
    /// configuration's run.mode (realtime).
    #[arg(long, value_enum)]
    mode: Option<ModeArg>,
    /// Control law: afsmc, smc (classical, sgn(s)) or smc-boundary (sat(s/Φ)).
    /// Default: the configuration's controller.kind (afsmc).
    #[arg(long, value_enum)]
    controller: Option<ControllerArg>,
    /// Run length: seconds (20, 0.5) or with units (30s, 10m, 1h, 1m30s, 500ms). Default:
    /// the configuration's run.duration-s (20 s).
    #[arg(long, value_name = "D", allow_hyphen_values = true)]
    duration: Option<String>,
    /// Instance name, which keeps this run's IPC services apart from any other's.
    /// Default: a fresh name per run.
    #[arg(long, value_name = "NAME")]
    instance: Option<String>,
    /// Output folder. Default: runs/<UTC timestamp>-<profile>-<controller>-<mode>/, with
    /// -2, -3, … added when that name is taken. A folder that already holds a run is
    /// refused unless --force.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Let --out name a folder that holds a run: its run files are removed first.
    #[arg(long)]
    force: bool,
    /// Start θ from this checkpoint (a theta.checkpoint of an earlier lockstep or realtime
    /// run) instead of the profile's; report.json and report.md name it. Without this
    /// flag a run never resumes from an earlier run.
    #[arg(long, value_name = "FILE")]
    resume_theta: Option<PathBuf>,
    /// Log level: error, warn, info, debug, trace. Default: RUST_LOG, else info.
    #[arg(long, value_name = "LEVEL")]
    log_level: Option<String>,
}

#[derive(clap::Args, Debug)]
#[command(
    long_about = "Searches the AFSMC's gains (k1, r1, r2, r3; optionally g-min and the \
                  Gaussian widths) with Nelder–Mead in log space, every candidate run in each \
                  scenario, in parallel, with projection and saturation on, on the configured \
                  plant: in process on the configuration's model when plant.kind = \"sim\" \
                  (the default there: lockstep over the wire gives the same runs bit for bit), \
                  in lockstep over the wire otherwise (plant.kind = \"command\" or \
                  \"external\", or --mode lockstep), each run on its own instance and in its \
                  own temporary folder, removed afterwards. A safety envelope ends a run at the \
                  first tick the pendulum has fallen, a value is not finite, or u has been at \
                  the actuator limit on every tick for 1 s after 0.5 s: that run counts as \
                  diverged and the search goes on. \
                  The constraints: in every scenario the run completes, u varies by less \
                  than 60/s, is never saturated after 0.5 s and the raw ĝ stays at or above \
                  g-min; where the ideal u is smooth (no sensor noise, encoder or step \
                  disturbance), less than 1e-6 of u's power lies above 50 Hz. \
                  Cost J = Σ over the scenarios of ITSE(10 s)/4.6e-6 + (TV(u)/60)² + \
                  10·log10(1 + P/1e-7) (P: u's power share above 50 Hz, where u should be \
                  smooth) + the saturated ticks after 0.5 s + a price for each constraint \
                  broken, above the cost of any candidate that meets them all (a divergence's \
                  above all the others'). Writes the best candidate that meets every \
                  constraint as a profile TOML (only the keys that differ from liu) and \
                  prints a before/after table and the trade-off between nominal ITSE and \
                  noisy total variation. When no candidate met them, it writes the best \
                  overall, and the file's header and the end of the output say what it \
                  breaks, which constraint held every candidate back, the closest it came \
                  and what can change it; the exit code is then 1 unless --allow-failing. \
                  Ctrl-C (SIGINT) or SIGTERM stops the search \
                  after the evaluation under way and writes the best profile so far, marked \
                  INTERRUPTED in its header (exit code 130 or 143). Every file written loads \
                  with `afsmc run --config`."
)]
struct TuneArgs {
    /// TOML file whose keys override the profile: the starting point, the plant and the
    /// reference to tune for.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Built-in profile to start from. Default: the file's `profile = "…"`, else liu.
    #[arg(long, value_name = "NAME")]
    profile: Option<String>,
    /// Scenarios of the cost, comma-separated.
    #[arg(long, value_delimiter = ',', value_parser = tune::parse_scenario,
          default_value = "nominal,sine,step,heavy,noisy")]
    scenarios: Vec<Scenario>,
    /// Parameters to search, comma-separated: k1, r1, r2, r3, g-min, state-width,
    /// switching-width, theta-init.
    #[arg(long, value_delimiter = ',', default_value = "k1,r1,r2,r3")]
    params: Vec<tune::Parameter>,
    /// Cost evaluations (each runs every scenario once).
    #[arg(long, value_name = "N", default_value_t = 200)]
    budget: usize,
    /// Seed of the search's simplexes (the sensor noise keeps the configuration's run.seed).
    #[arg(long, value_name = "N", default_value_t = 1)]
    seed: u64,
    /// The exploring simplexes' step, in decades of every parameter (the refining
    /// restarts halve it).
    #[arg(long, value_name = "DECADES", default_value_t = tune::DEFAULT_STEP_DECADES)]
    step: f64,
    /// Where to write the profile TOML.
    #[arg(long, value_name = "FILE", default_value = "tuned.toml")]
    out: PathBuf,
    /// Threads running the candidates' scenarios. Default: one per run, the cores shared
    /// by the system. The result is the same for any number.
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    /// Exit 0 even when no candidate met the tuner's constraints (chattering, saturation
    /// after 0.5 s, a raw ĝ below g-min, a divergence); the file says what the best fails.
    #[arg(long)]
    allow_failing: bool,
    /// Where the candidates run: inprocess (on the configuration's model; only for
    /// plant.kind = "sim") or lockstep (over the wire, on the configured plant, as
    /// `afsmc run --mode lockstep`). Default: inprocess for plant.kind = "sim", lockstep
    /// for "command" and "external".
    #[arg(long, value_name = "MODE")]
    mode: Option<TuneModeArg>,
    /// Lockstep: the runs' instances are PREFIX-1, PREFIX-2, … in the order they start
    /// (an external plant must be started on each in turn). Default: tune-<process id>.
    #[arg(long, value_name = "PREFIX")]
    instance: Option<String>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum TuneModeArg {
    Inprocess,
    Lockstep,
}

#[derive(clap::Args, Debug)]
struct SoakArgs {
    /// TOML file whose keys override the profile (the budget is in its [soak] table).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// How long: seconds (600) or with units (10m, 1h, 1h30m). Default: 10m.
    #[arg(
        long,
        value_name = "D",
        default_value = "10m",
        allow_hyphen_values = true
    )]
    duration: String,
    /// Busy threads the launcher runs as load while the loop runs. Default: 0.
    #[arg(long, value_name = "N", default_value_t = 0)]
    load: usize,
    /// An operator at work during the soak: this many `afsmc get` requests per second to
    /// the running controller (0: none), to measure what the command service costs the
    /// loop against the same run's timer probe.
    #[arg(long, value_name = "HZ", default_value_t = 0.0)]
    operator_gets_per_s: f64,
    /// Instance name. Default: a fresh name.
    #[arg(long, value_name = "NAME")]
    instance: Option<String>,
    /// Output folder for soak.json and soak.md. Default: runs/<UTC timestamp>-soak/ (with
    /// -2, -3, … when taken). A folder that already holds a run is refused unless --force.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Let --out name a folder that holds a run: its run files are removed first.
    #[arg(long)]
    force: bool,
    /// Log level: error, warn, info, debug, trace. Default: RUST_LOG, else info.
    #[arg(long, value_name = "LEVEL")]
    log_level: Option<String>,
}

/// A failure the user must fix before anything runs (exit code 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct UsageError(String);

fn init_logging(level: Option<&str>) -> anyhow::Result<()> {
    afsmc_common::logging::init(level).map_err(usage)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(args) => init_logging(args.log_level.as_deref()).and_then(|()| run(args)),
        Command::Config(cmd) => config_command(cmd),
        Command::Soak(args) => init_logging(args.log_level.as_deref()).and_then(|()| soak(args)),
        Command::Tune(args) => tune_command(args),
        Command::Compare(args) => compare_command(args),
        Command::Watch(args) => watch_command(args),
        Command::Ls => ls_command(),
        Command::Set(args) => {
            let text = args.pairs.join("\n");
            operator_command(
                &args.target,
                afsmc_common::operator::Command::Set,
                &text,
                args.at_tick,
            )
        }
        Command::Get(args) => operator_command(
            &args.target,
            afsmc_common::operator::Command::Get,
            &args.keys.join("\n"),
            None,
        ),
        Command::Params(args) => {
            operator_command(&args, afsmc_common::operator::Command::Params, "", None)
        }
        Command::Stop(args) => {
            operator_command(&args, afsmc_common::operator::Command::Stop, "", None)
        }
        Command::Estop(args) => {
            operator_command(&args, afsmc_common::operator::Command::Estop, "", None)
        }
        Command::Resume(args) => {
            operator_command(&args, afsmc_common::operator::Command::Resume, "", None)
        }
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            if e.downcast_ref::<UsageError>().is_some() {
                eprintln!("afsmc: {e}");
                ExitCode::from(2)
            } else {
                eprintln!("afsmc: {e:#}");
                ExitCode::from(1)
            }
        }
    }
}

/// One operator command to a running instance: prints its answer; exit 2 when it was
/// refused (a bad value, a key that cannot change live), 1 when nothing answered.
fn operator_command(
    target: &OperatorArgs,
    command: afsmc_common::operator::Command,
    text: &str,
    at_tick: Option<u64>,
) -> anyhow::Result<ExitCode> {
    use afsmc_common::operator::Outcome;
    let instance = instance_or_the_one(target.instance.as_deref())?;
    if !(target.timeout_s.is_finite() && target.timeout_s > 0.0 && target.timeout_s <= 86_400.0) {
        return Err(usage(
            "--timeout-s: a number of seconds > 0 and at most 86400",
        ));
    }
    if command == afsmc_common::operator::Command::Set {
        // The form is checked here; the values by the controller, against what is in force.
        afsmc_config::live::parse_pairs(text.lines()).map_err(usage)?;
    }
    let answer = afsmc_launcher::operate::send(
        &instance,
        command,
        text,
        at_tick,
        std::time::Duration::from_secs_f64(target.timeout_s),
    )?;
    let said = answer.describe(command, &instance, None);
    // A reader that left (`| head`) is no failure of the command, which is done.
    use std::io::Write as _;
    if answer.outcome == Outcome::Refused {
        let _ = writeln!(std::io::stderr(), "afsmc {}: {said}", command.name());
        return Ok(ExitCode::from(2));
    }
    let _ = writeln!(std::io::stdout(), "{said}");
    Ok(ExitCode::SUCCESS)
}

/// `--instance NAME` as given, else the one instance of this user with a running
/// controller: several are refused with their list (exit 2), none with how to start one
/// (exit 1).
fn instance_or_the_one(given: Option<&str>) -> anyhow::Result<String> {
    use afsmc_launcher::instances::{self, NoSingleInstance};
    match given {
        Some(name) => {
            check_instance_name(name).map_err(usage)?;
            Ok(name.to_string())
        }
        None => instances::the_one().map_err(|e| match e {
            NoSingleInstance::Several(_) => usage(e),
            NoSingleInstance::None => anyhow::Error::from(e),
        }),
    }
}

/// `afsmc ls`: every running instance of this user, a few lines each.
fn ls_command() -> anyhow::Result<ExitCode> {
    use std::io::Write as _;
    let running = afsmc_launcher::instances::running();
    let mut out = std::io::stdout().lock();
    if running.is_empty() {
        let _ = writeln!(
            out,
            "no instance is running as this user (`afsmc run` starts one)"
        );
    }
    for instance in running {
        let _ = write!(
            out,
            "{}",
            instance
                .describe(std::time::Duration::from_secs(1))
                .render()
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn usage(e: impl std::fmt::Display) -> anyhow::Error {
    UsageError(e.to_string()).into()
}

fn config_command(cmd: ConfigCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        ConfigCommand::Print { profile } => {
            let config = Config::layered(Some(&profile), None).map_err(usage)?;
            print!("{}", config.to_toml());
            Ok(ExitCode::SUCCESS)
        }
        ConfigCommand::Check { file } => {
            let config = load_config(Some(&file), None)?;
            config.validate().map_err(usage)?;
            println!("{}: valid (profile {})", file.display(), config.profile);
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn load_config(file: Option<&Path>, profile: Option<&str>) -> anyhow::Result<Config> {
    let file = file.map(ConfigFile::read).transpose().map_err(usage)?;
    let mut config = Config::layered(profile, file.as_ref()).map_err(usage)?;
    let scenario = config.run.scenario;
    config.apply_scenario(scenario);
    Ok(config)
}

/// The effective configuration of `afsmc run`: defaults, profile, file, scenario, flags.
fn run_config(args: &RunArgs) -> anyhow::Result<Config> {
    let mut config = load_config(args.config.as_deref(), args.profile.as_deref())?;
    if let Some(s) = args.scenario {
        let scenario = match s {
            ScenarioArg::Nominal => Scenario::Nominal,
            ScenarioArg::Sine => Scenario::Sine,
            ScenarioArg::Step => Scenario::Step,
            ScenarioArg::Heavy => Scenario::Heavy,
            ScenarioArg::Noisy => Scenario::Noisy,
            ScenarioArg::Pole => Scenario::Pole,
            ScenarioArg::Rig => Scenario::Rig,
            ScenarioArg::Encoder => Scenario::Encoder,
            ScenarioArg::Balance => Scenario::Balance,
            ScenarioArg::CartSquare => Scenario::CartSquare,
            ScenarioArg::PaperTrack => Scenario::PaperTrack,
            ScenarioArg::RigTrack => Scenario::RigTrack,
        };
        config.apply_scenario(scenario);
    }
    if let Some(m) = args.mode {
        config.run.mode = match m {
            ModeArg::Inprocess => Mode::Inprocess,
            ModeArg::Lockstep => Mode::Lockstep,
            ModeArg::Realtime => Mode::Realtime,
        };
    }
    if let Some(c) = args.controller {
        config.controller.kind = match c {
            ControllerArg::Afsmc => ControllerKind::Afsmc,
            ControllerArg::Smc => ControllerKind::Smc,
            ControllerArg::SmcBoundary => ControllerKind::SmcBoundary,
        };
    }
    if let Some(d) = &args.duration {
        config.run.duration_s = afsmc_common::time::parse_duration_s(d)
            .map_err(|e| usage(format!("--duration: {e}")))?;
    }
    config.validate().map_err(usage)?;
    Ok(config)
}

fn default_out_dir(config: &Config) -> PathBuf {
    let stamp: String = humantime::format_rfc3339_seconds(std::time::SystemTime::now())
        .to_string()
        .chars()
        .filter(|c| *c != '-' && *c != ':')
        .collect();
    PathBuf::from("runs").join(format!(
        "{stamp}-{}-{}-{}",
        config.profile,
        config.controller.kind.name(),
        config.run.mode.name()
    ))
}

/// The files a run (or a soak) writes into its folder: what `--force` removes.
const RUN_FILES: &[&str] = &[
    "config.toml",
    "config-at-end.toml",
    "config-at-end.toml.tmp",
    "report.json",
    "report.json.tmp",
    "report.md",
    "report.md.tmp",
    "telemetry.csv",
    "recording.mcap",
    "theta.checkpoint",
    "controller.log",
    "plant.log",
    "bridge.log",
    "tracking.png",
    "control.png",
    "estimates.png",
    "sliding.png",
    "soak.json",
    "soak.md",
    "lateness-histogram.png",
    "lateness-per-minute.png",
];

/// The files of `RUN_FILES` in `dir`.
fn run_files_in(dir: &Path) -> Vec<String> {
    RUN_FILES
        .iter()
        .filter(|f| dir.join(f).exists())
        .map(|f| f.to_string())
        .collect()
}

/// A fresh folder: `base`, else `base-2`, `base-3`, … (created here, so two runs started
/// at once never share one).
fn create_unique_dir(base: &Path) -> anyhow::Result<PathBuf> {
    if let Some(parent) = base.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| {
            usage(format!(
                "cannot create the output folder {}: {e}",
                parent.display()
            ))
        })?;
    }
    for n in 1..10_000 {
        let candidate = if n == 1 {
            base.to_path_buf()
        } else {
            let mut name = base.as_os_str().to_owned();
            name.push(format!("-{n}"));
            PathBuf::from(name)
        };
        match std::fs::create_dir(&candidate) {
            Ok(()) => return Ok(candidate),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => {
                return Err(usage(format!(
                    "cannot create the output folder {}: {e}",
                    candidate.display()
                )))
            }
        }
    }
    Err(usage(format!(
        "no free output folder name from {} to {}-9999",
        base.display(),
        base.display()
    )))
}

/// An explicit `--out`: created if needed; refused if it holds a run, unless `force`,
/// which removes that run's files first.
fn claim_out_dir(out: &Path, force: bool) -> anyhow::Result<()> {
    if out.exists() && !out.is_dir() {
        return Err(usage(format!(
            "--out {}: this is a file, not a folder; name a folder (it is created if needed)",
            out.display()
        )));
    }
    std::fs::create_dir_all(out).map_err(|e| {
        usage(format!(
            "--out {}: cannot create the output folder: {e}",
            out.display()
        ))
    })?;
    let old = run_files_in(out);
    if old.is_empty() {
        return Ok(());
    }
    if !force {
        return Err(usage(format!(
            "--out {} already holds a run ({}); choose another folder, leave --out out for a \
             fresh one, or add --force to remove those files first",
            out.display(),
            old.join(", ")
        )));
    }
    for f in &old {
        std::fs::remove_file(out.join(f))
            .with_context(|| format!("--force: cannot remove {}", out.join(f).display()))?;
    }
    tracing::info!(
        "--force: removed the earlier run's files from {}: {}",
        out.display(),
        old.join(", ")
    );
    Ok(())
}

/// SIGINT and SIGTERM raise `stop`; which one came decides the exit code.
struct Signals {
    stop: Arc<AtomicBool>,
    terminate: Arc<AtomicBool>,
}

impl Signals {
    fn install() -> anyhow::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let terminate = Arc::new(AtomicBool::new(false));
        for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register(signal, Arc::clone(&stop))
                .context("cannot install the signal handler")?;
        }
        signal_hook::flag::register(signal_hook::consts::SIGTERM, Arc::clone(&terminate))
            .context("cannot install the signal handler")?;
        Ok(Self { stop, terminate })
    }

    /// 130 after SIGINT, 143 after SIGTERM.
    fn exit_code(&self) -> ExitCode {
        ExitCode::from(if self.terminate.load(Ordering::Relaxed) {
            143
        } else {
            130
        })
    }
}

/// The instance name, the output folder (created, with config.toml written) and the
/// configuration completed with the run's own paths.
fn prepare_run(
    mut config: Config,
    instance: Option<&String>,
    out: Option<PathBuf>,
    force: bool,
    default_out: impl FnOnce(&Config) -> PathBuf,
) -> anyhow::Result<(Config, String, PathBuf)> {
    let instance = match instance {
        Some(name) => {
            check_instance_name(name).map_err(usage)?;
            name.clone()
        }
        None => launcher::fresh_instance(),
    };
    let out = match out {
        Some(out) => {
            claim_out_dir(&out, force)?;
            out
        }
        None => create_unique_dir(&default_out(&config))?,
    };
    if config.run.mode != Mode::Inprocess {
        // The plant waits for the launcher's telemetry subscriber, so the run's recording
        // starts at tick 0 (services started by hand do not wait).
        config.timing.wait_for_telemetry_subscriber = true;
    }
    if config.run.mode != Mode::Inprocess && config.controller.checkpoint_file.is_empty() {
        // A restarted controller finds what the one before it learned.
        config.controller.checkpoint_file = std::path::absolute(out.join("theta.checkpoint"))
            .unwrap_or_else(|_| out.join("theta.checkpoint"))
            .display()
            .to_string();
    }
    std::fs::write(out.join("config.toml"), config.to_toml())
        .with_context(|| format!("cannot write {}", out.join("config.toml").display()))?;
    Ok((config, instance, out))
}

/// `--resume-theta FILE`: the checkpoint copied to where this run's controller reads
/// it, made this instance's; without the flag, the checkpoint file named by the
/// configuration, if it is there for this instance (a configuration that asks for it).
/// Returns the file θ resumes from, for the report.
fn resume_theta(
    config: &Config,
    instance: &str,
    from: Option<&Path>,
) -> anyhow::Result<Option<String>> {
    let target = PathBuf::from(&config.controller.checkpoint_file);
    let Some(from) = from else {
        let resumes = config.controller.resume_from_checkpoint
            && bounded::read_text(&target, "θ checkpoint", bounded::CHECKPOINT_MAX_BYTES)
                .ok()
                .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
                .is_some_and(|v| v["instance"] == instance);
        return Ok(resumes.then(|| target.display().to_string()));
    };
    if config.controller.kind != ControllerKind::Afsmc {
        return Err(usage(
            "--resume-theta: only the AFSMC adapts θ; leave it out for smc and smc-boundary",
        ));
    }
    if !config.controller.resume_from_checkpoint {
        return Err(usage(
            "--resume-theta: the configuration sets controller.resume-from-checkpoint = false; \
             set it to true (or leave it out) to resume",
        ));
    }
    let text = bounded::read_text(from, "θ checkpoint", bounded::CHECKPOINT_MAX_BYTES)
        .map_err(|e| usage(format!("--resume-theta: {e}")))?;
    let mut checkpoint: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
        usage(format!(
            "--resume-theta {}: not a θ checkpoint (a theta.checkpoint of a lockstep or \
             realtime run): {e}",
            from.display()
        ))
    })?;
    if checkpoint.get("theta_f").is_none() || checkpoint.get("instance").is_none() {
        return Err(usage(format!(
            "--resume-theta {}: not a θ checkpoint (a theta.checkpoint of a lockstep or \
             realtime run): it has no theta_f or instance",
            from.display()
        )));
    }
    checkpoint["instance"] = serde_json::Value::String(instance.to_string());
    std::fs::write(&target, serde_json::to_string_pretty(&checkpoint)? + "\n")
        .with_context(|| format!("cannot write {}", target.display()))?;
    let from = std::path::absolute(from).unwrap_or_else(|_| from.to_path_buf());
    tracing::info!("θ resumes from the checkpoint {}", from.display());
    Ok(Some(from.display().to_string()))
}

fn run(args: RunArgs) -> anyhow::Result<ExitCode> {
    let config = run_config(&args)?;
    if args.resume_theta.is_some() && config.run.mode == Mode::Inprocess {
        return Err(usage(
            "--resume-theta: θ checkpoints are kept by the controller daemon; use --mode \
             lockstep or realtime to resume from one",
        ));
    }
    let (config, instance, out) = prepare_run(
        config,
        args.instance.as_ref(),
        args.out.clone(),
        args.force,
        default_out_dir,
    )?;
    let theta_resumed_from = resume_theta(&config, &instance, args.resume_theta.as_deref())?;
    let signals = Signals::install()?;
    let stop = Arc::clone(&signals.stop);

    tracing::info!(
        profile = %config.profile,
        scenario = config.run.scenario.name(),
        controller = config.controller.kind.name(),
        mode = config.run.mode.name(),
        duration_s = config.run.duration_s,
        instance = %instance,
        out = %out.display(),
        "running"
    );
    let off = config.protections_off();
    if !off.is_empty() {
        tracing::warn!(
            profile = %config.profile,
            "protections off ({} = false): the printed law, its command is not bounded",
            off.join(", ")
        );
    }
    let start_unix_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let sink = RunSink::create(&out, &config, start_unix_ns, theta_resumed_from.clone())
        .with_context(|| format!("cannot start writing the run into {}", out.display()))?;
    let (sink, timing, faults, fallen_at, interrupted, failure, stalled, operator_stop) =
        if config.run.mode == Mode::Inprocess {
            let mut sink = sink;
            let mut n: u32 = 0;
            let o = run_inprocess_streaming(&config, &stop, |row| {
                sink.push(row);
                n = n.wrapping_add(1);
                if n.is_multiple_of(1024) {
                    sink.tick();
                }
                sink.failure().is_none()
            })?;
            for e in &o.operator_events {
                sink.push_operator(e);
            }
            (
                Some(sink),
                Timing::default(),
                o.faults,
                o.fallen_at,
                o.interrupted,
                None,
                false,
                None,
            )
        } else {
            let launched = launcher::run_two_process(
                &config,
                &out.join("config.toml"),
                &out,
                &instance,
                args.log_level.as_deref(),
                launcher::LaunchOptions {
                    load_threads: 0,
                    sink: Some(sink),
                    ..launcher::LaunchOptions::default()
                },
                &stop,
            );
            // Every error out of the launcher comes before tick 0 (a child that cannot be
            // restarted during the run ends it as a child's death): the run never started.
            let o = match launched {
                Ok(o) => o,
                Err(e) => return refused_run(&config, &out, start_unix_ns, &e),
            };
            (
                o.sink,
                o.timing,
                o.faults,
                o.fallen_at,
                o.interrupted,
                o.failure,
                o.stalled,
                o.operator_stop,
            )
        };
    // How the run ended. A fall ends the run whatever the plant's exit says after it.
    let ending = match (&failure, fallen_at) {
        _ if operator_stop.is_some() => Ending::OperatorStop {
            by_pid: operator_stop.map_or(0, |s| s.by_pid),
            tick: operator_stop.map_or(0, |s| s.tick),
        },
        _ if interrupted => Ending::Signal,
        (_, Some(k)) => Ending::Fallen(k),
        (Some(why), None) if stalled => Ending::Stall(why.clone()),
        (Some(why), None) => Ending::ChildDeath(why.clone()),
        (None, None) => Ending::Completed,
    };
    let Some(sink) = sink else {
        anyhow::bail!("the telemetry writer thread ended unexpectedly; see the log above");
    };
    let end = sink.finish();
    let config_at_end = afsmc_launcher::record::write_config_at_end(&out, &config, &end.operator);
    let mut report = Report::from_tracking(&config, end.tracking, timing, faults, interrupted)
        .ended(&ending)
        .with_operator(&end.operator, end.estop_ticks, config_at_end);
    report.cart = end.cart;
    let mut report = report.ended_by_track();
    let track_end = report
        .cart
        .track_end_tick
        .filter(|_| report.ended_by == "track-end");
    report.complete = end.failure.is_none();
    report.recorded_ticks = end.rows;
    report.ticks = end.rows;
    report.start_unix_ns = start_unix_ns;
    report.theta_resumed_from = theta_resumed_from;
    report.recording_failure.clone_from(&end.failure);
    report.power_share_method = end.spectrum_method;
    if let Err(e) = report.write(&out.join("report.json")) {
        eprintln!(
            "afsmc: cannot write {}: {e}; the report.json left there is the last one written while the run went (\"complete\": false)",
            out.join("report.json").display()
        );
    }
    let recording = end.recording_complete.then(|| out.join("recording.mcap"));
    afsmc_launcher::report_md::write_figures_and_markdown(&out, &report, &end.plot_rows, recording);
    print!("{}", summary(&report));
    println!("  written to {}", out.display());

    if let Some(why) = &end.failure {
        eprintln!(
            "afsmc: the run stopped because its files could not be written: {why}. Free some \
             space (or choose another --out) and run again."
        );
        return Ok(ExitCode::from(1));
    }
    if let Ending::OperatorStop { .. } = ending {
        // A stop the operator asked for, as Ctrl-C is.
        return Ok(ExitCode::from(130));
    }
    if interrupted {
        return Ok(signals.exit_code());
    }
    if let (Some(why), None) = (&failure, fallen_at) {
        eprintln!("afsmc: the run failed: {why} (see {})", out.display());
        return Ok(ExitCode::from(1));
    }
    if let Some(k) = fallen_at {
        eprintln!(
            "afsmc: the pendulum fell at tick {k} (t = {} s): |x1| passed limits.fallen-angle-rad = {} rad",
            afsmc_common::time::tick_time_s(k, config.timing.period_ns),
            config.limits.fallen_angle_rad
        );
        return Ok(ExitCode::from(1));
    }
    if let Some(k) = track_end {
        eprintln!(
            "afsmc: the cart reached the end of its track at tick {k} (t = {} s): |x3| passed \
             plant.track-half-length-m = {} m",
            afsmc_common::time::tick_time_s(k, config.timing.period_ns),
            config.plant.track_half_length_m
        );
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}

/// A run refused before tick 0 (its instance taken, its root folder another user's, a
/// service of it held by another process, a daemon missing): report.json says so
/// (`"ended_by": "refused"`, why, no tick), the empty telemetry.csv and recording.mcap
/// opened for it are removed, and nothing is printed as if it had run. Exit 1.
fn refused_run(
    config: &Config,
    out: &Path,
    start_unix_ns: u64,
    why: &launcher::LaunchError,
) -> anyhow::Result<ExitCode> {
    let why = format!("{why:#}");
    let mut report = Report::from_tracking(
        config,
        afsmc_launcher::TrackingMetrics::default(),
        Timing::default(),
        afsmc_launcher::record::Faults::default(),
        true,
    )
    .ended(&Ending::Refused(why.clone()));
    report.start_unix_ns = start_unix_ns;
    for empty in ["telemetry.csv", "recording.mcap"] {
        let _ = std::fs::remove_file(out.join(empty));
    }
    let written = match report.write(&out.join("report.json")) {
        Ok(()) => format!("{} says so", out.join("report.json").display()),
        Err(e) => format!(
            "and {} could not be written: {e}",
            out.join("report.json").display()
        ),
    };
    eprintln!("afsmc: the run was refused before tick 0: {why}; nothing ran ({written})");
    Ok(ExitCode::from(1))
}

/// The soak's command line as soak.md states it: every option that changes what was
/// measured (the configuration file as it was given, the load, the operator's requests),
/// so that the line reruns the same soak.
fn soak_command_line(args: &SoakArgs) -> String {
    let mut command = format!("afsmc soak --duration {}", args.duration);
    if let Some(config) = &args.config {
        let path = config.display().to_string();
        if path.contains(char::is_whitespace) {
            command.push_str(&format!(" --config '{path}'"));
        } else {
            command.push_str(&format!(" --config {path}"));
        }
    }
    command.push_str(&format!(" --load {}", args.load));
    if args.operator_gets_per_s > 0.0 {
        command.push_str(&format!(
            " --operator-gets-per-s {}",
            args.operator_gets_per_s
        ));
    }
    command
}

/// `afsmc soak`: the realtime loop for the duration, then soak.json and soak.md.
fn soak(args: SoakArgs) -> anyhow::Result<ExitCode> {
    let mut config = load_config(args.config.as_deref(), None)?;
    config.run.mode = Mode::Realtime;
    config.run.duration_s = afsmc_common::time::parse_duration_s(&args.duration)
        .map_err(|e| usage(format!("--duration: {e}")))?;
    config.validate().map_err(usage)?;
    let (config, instance, out) = prepare_run(
        config,
        args.instance.as_ref(),
        args.out.clone(),
        args.force,
        |c| {
            default_out_dir(c).with_file_name(format!(
                "{}-soak",
                default_out_dir(c)
                    .file_name()
                    .and_then(|n| n.to_str())
                    .unwrap_or("run")
                    .split('-')
                    .next()
                    .unwrap_or("run")
            ))
        },
    )?;
    if !(args.operator_gets_per_s.is_finite()
        && (0.0..=10_000.0).contains(&args.operator_gets_per_s))
    {
        return Err(usage(
            "--operator-gets-per-s: a rate from 0 to 10000 per second",
        ));
    }
    let signals = Signals::install()?;
    tracing::info!(duration_s = config.run.duration_s, load_threads = args.load, instance = %instance, out = %out.display(), "soak running");
    let operator_load = (args.operator_gets_per_s > 0.0)
        .then(|| afsmc_launcher::operate::GetLoad::start(&instance, args.operator_gets_per_s));
    let options = launcher::LaunchOptions {
        load_threads: args.load,
        sink: None,
        ipc_probe: true,
        ..launcher::LaunchOptions::default()
    };
    let outcome = launcher::run_two_process(
        &config,
        &out.join("config.toml"),
        &out,
        &instance,
        args.log_level.as_deref(),
        options,
        &signals.stop,
    )?;
    let mut report = Report::new(
        &config,
        &[],
        outcome.timing.clone(),
        outcome.faults.clone(),
        outcome.interrupted,
    );
    // How the soak ended, as for `run`: an operator's stop, a fall, a stall or a child's
    // death is said so (a signal is already, by `interrupted`).
    let ending = match (&outcome.failure, outcome.fallen_at, outcome.operator_stop) {
        (_, _, Some(stop)) => Some(Ending::OperatorStop {
            by_pid: stop.by_pid,
            tick: stop.tick,
        }),
        _ if outcome.interrupted => None,
        (_, Some(k), None) => Some(Ending::Fallen(k)),
        (Some(why), None, None) if outcome.stalled => Some(Ending::Stall(why.clone())),
        (Some(why), None, None) => Some(Ending::ChildDeath(why.clone())),
        (None, None, None) => None,
    };
    if let Some(ending) = ending {
        report = report.ended(&ending);
    }
    // A soak keeps no rows: the ticks that ran are those timed and those skipped.
    report.ticks = outcome.loop_timing.lateness.count() + outcome.timing.overruns;
    let environment = soak_report_mod::Environment::probe(
        &config,
        args.load,
        &[&out.join("plant.log"), &out.join("controller.log")],
    );
    let soak_report = soak_report_mod::SoakReport::new(&config, report, &outcome, environment);
    soak_report
        .write_json(&out.join("soak.json"))
        .with_context(|| format!("cannot write {}", out.join("soak.json").display()))?;
    let command = soak_command_line(&args);
    let mut markdown = soak_report.markdown(&command);
    if let Some(load) = operator_load {
        markdown.push_str(&format!(
            "
{}
",
            load.finish().describe()
        ));
    }
    let series = afsmc_launcher::plots::SoakSeries::new(&config, &soak_report);
    match afsmc_launcher::plots::write_soak_plots(&out, &series) {
        Ok(figures) => markdown.push_str(&format!(
            "\n{}",
            afsmc_launcher::report_md::figures_section(&figures)
        )),
        Err(e) => tracing::warn!("no soak plots: {e}"),
    }
    std::fs::write(out.join("soak.md"), &markdown)
        .with_context(|| format!("cannot write {}", out.join("soak.md").display()))?;
    print!("{markdown}");
    println!("\nwritten to {}", out.display());
    if outcome.interrupted {
        return Ok(signals.exit_code());
    }
    if let Some(why) = outcome.failure {
        eprintln!("afsmc: the soak failed: {why} (see {})", out.display());
        return Ok(ExitCode::from(1));
    }
    if let Some(k) = outcome.fallen_at {
        eprintln!(
            "afsmc: the soak ended early: the pendulum fell at tick {k} (t = {} s)",
            afsmc_common::time::tick_time_s(k, config.timing.period_ns)
        );
        return Ok(ExitCode::from(1));
    }
    Ok(if soak_report.pass {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

/// `afsmc tune`: the search, progress on stderr, the profile to `--out`, the tables to stdout.
fn tune_command(args: TuneArgs) -> anyhow::Result<ExitCode> {
    let base = load_config(args.config.as_deref(), args.profile.as_deref())?;
    base.validate().map_err(usage)?;
    if args.threads == Some(0) {
        return Err(usage(
            "--threads 0: give at least 1 thread (or leave it out: one per run)",
        ));
    }
    let kind = base.plant.kind;
    let mode = args.mode.unwrap_or(if kind == PlantKind::Sim {
        TuneModeArg::Inprocess
    } else {
        TuneModeArg::Lockstep
    });
    let evaluator = match mode {
        TuneModeArg::Inprocess => tune::Evaluator::InProcess,
        TuneModeArg::Lockstep => {
            let instance = args
                .instance
                .clone()
                .unwrap_or_else(|| format!("tune-{}", std::process::id()));
            // The runs' names add "-<n>": the prefix leaves room for 8 digits.
            check_instance_name(&format!("{instance}-12345678")).map_err(|_| {
                usage(format!(
                    "--instance {instance:?}: a prefix of at most 39 letters, digits, '-' or '_'"
                ))
            })?;
            tune::Evaluator::Lockstep { instance }
        }
    };
    // Over the wire a run is two processes; one run per core (one at a time for an
    // external plant, which its user starts on each instance in turn).
    let threads = args.threads.unwrap_or(match (&evaluator, kind) {
        (tune::Evaluator::InProcess, _) => 0,
        (_, PlantKind::External) => 1,
        _ => std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get),
    });
    if let tune::Evaluator::Lockstep { instance } = &evaluator {
        let plant = match kind {
            PlantKind::Sim => "plant-sim".to_string(),
            PlantKind::Command => format!("the plant command {:?}", base.plant.command),
            PlantKind::External => "an external plant".to_string(),
        };
        eprintln!(
            "tune: every run in lockstep over the wire on {plant} (plant.kind = \"{}\"), {threads} at a time, on the instances {instance}-1, {instance}-2, …",
            kind.name()
        );
    }
    let signals = Signals::install()?;
    let options = tune::TuneOptions {
        base,
        scenarios: args.scenarios.clone(),
        parameters: args.params.clone(),
        budget: args.budget,
        seed: args.seed,
        step_decades: args.step,
        threads,
        stop: Arc::clone(&signals.stop),
        evaluator,
    };
    let started = std::time::Instant::now();
    let mut progress = |p: &tune::Progress| {
        if p.improved || p.evaluation.is_multiple_of(10) || p.evaluation == p.budget {
            let values: Vec<String> = p
                .parameters
                .iter()
                .zip(&p.best.values)
                .map(|(name, v)| format!("{name}={v}"))
                .collect();
            eprintln!(
                "tune: {:>4}/{} run {} ({}) · {:6.1} s · J {:.4e} · best {:.4e}{} · {}",
                p.evaluation,
                p.budget,
                p.run,
                if p.exploring { "explore" } else { "refine" },
                started.elapsed().as_secs_f64(),
                p.current.cost,
                p.best.cost,
                if p.improved { " (new)" } else { "" },
                values.join(" ")
            );
        }
    };
    let result = match tune::tune(&options, &mut progress) {
        Ok(result) => result,
        Err(tune::TuneError::InterruptedBeforeFirst) => {
            eprintln!("afsmc tune: {}", tune::TuneError::InterruptedBeforeFirst);
            return Ok(signals.exit_code());
        }
        Err(e @ (tune::TuneError::Optimiser(_) | tune::TuneError::Toml(_))) => {
            return Err(anyhow::Error::from(e))
        }
        Err(other) => return Err(usage(other)),
    };
    let command: Vec<String> = std::iter::once("afsmc".to_string())
        .chain(std::env::args().skip(1).map(|a| {
            if a.chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_=.,/:".contains(c))
            {
                a
            } else {
                format!("'{}'", a.replace('\'', "'\\''"))
            }
        }))
        .collect();
    let text = tune::profile_toml(&result, &command.join(" "))?;
    std::fs::write(&args.out, text)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    print!("{}", tune::before_after_table(&result));
    println!();
    print!("{}", tune::pareto_table(&result, 12));
    println!(
        "{} evaluations in {:.1} s · written to {}",
        result.evaluations.len(),
        started.elapsed().as_secs_f64(),
        args.out.display()
    );
    if result.interrupted {
        eprintln!(
            "afsmc tune: interrupted after {} of {} evaluations: {} holds the best profile so far, marked INTERRUPTED in its header",
            result.evaluations.len(),
            result.budget,
            args.out.display()
        );
    }
    if result.accepted {
        if result.best_overall.values != result.best.values {
            eprintln!(
                "afsmc tune: the profile is the best candidate that meets every constraint (J {:.4e}); the best overall (J {:.4e}) breaks one ({}'s header says which)",
                result.best.cost,
                result.best_overall.cost,
                args.out.display()
            );
        }
    } else {
        eprintln!(
            "afsmc tune: no candidate met the tuner's constraints; the best found FAILS them (listed in {}'s header too):",
            args.out.display()
        );
        for f in tune::constraint_failures(&result.config, &result.best) {
            eprintln!("  {f}");
        }
        for line in tune::refusal(&result) {
            eprintln!("  {line}.");
        }
        if args.allow_failing {
            eprintln!("  --allow-failing: written anyway (exit 0)");
        }
    }
    Ok(if result.interrupted {
        signals.exit_code()
    } else if !result.accepted && !args.allow_failing {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

/// `afsmc compare`: the overlay figure to `--out`, the table to stdout.
fn compare_command(args: CompareArgs) -> anyhow::Result<ExitCode> {
    use afsmc_launcher::compare::{self, CompareError};
    let table = compare::compare(&args.runs, &args.out).map_err(|e| match e {
        CompareError::Plot(_) => anyhow::Error::from(e),
        other => usage(other),
    })?;
    print!("{table}");
    println!("overlay written to {}", args.out.display());
    Ok(ExitCode::SUCCESS)
}

/// `afsmc watch`: exit 1 when the instance is not there (said on stderr).
fn watch_command(args: WatchArgs) -> anyhow::Result<ExitCode> {
    use afsmc_launcher::watch::{self, WatchOptions};
    let instance = instance_or_the_one(args.instance.as_deref())?;
    if !(args.window > 0.0) || !(args.refresh > 0.0) {
        return Err(usage("--window and --refresh must be positive"));
    }
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&stop))
            .context("cannot install the signal handler")?;
    }
    let options = WatchOptions {
        instance: instance.clone(),
        window_s: args.window,
        refresh_hz: args.refresh,
        exit_when_ended: args.exit_when_ended,
    };
    let state = watch::watch(&options, &stop)?;
    println!(
        "afsmc watch: instance {}: {} plant rows and {} controller rows seen, {} deadline misses, {} safe-state entries{}",
        instance,
        state.plant_rows,
        state.controller_rows,
        state.deadline_misses(),
        state.safe_state_entries(),
        state
            .ended
            .as_deref()
            .map_or_else(String::new, |why| format!("; ended: {why}"))
    );
    Ok(ExitCode::SUCCESS)
}
