//! `afsmc`: runs the AFSMC against the inverted pendulum and reports (REPORT.md).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use afsmc_common::wire::check_instance_name;
use afsmc_common::{Config, ConfigFile, ControllerKind, Mode, Scenario};
use afsmc_controller::record::{summary, write_telemetry_csv, Report, Timing};
use afsmc_controller::{launcher, run_inprocess, tune};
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
    /// Search the AFSMC's gains over the robustness scenarios and write a profile TOML.
    Tune(TuneArgs),
    /// Print or check configurations.
    #[command(subcommand)]
    Config(ConfigCommand),
}

#[derive(Subcommand, Debug)]
enum ConfigCommand {
    /// Print the effective configuration as TOML (every key).
    Print {
        /// Built-in profile to start from: liu (the book's code) or paper (as printed).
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
    /// Built-in profile: liu (the book's code, the default) or paper (constants as printed).
    /// Default: the file's `profile = "…"`, else liu.
    #[arg(long, value_name = "NAME")]
    profile: Option<String>,
    /// Robustness scenario: nominal, sine (d = 0.5·sin t), step (d = 0.5 from 5 s), heavy
    /// (m = 0.2 kg, l = 0.6 m in the plant only), noisy (sensor noise σ = 1e-4). Default:
    /// the configuration's run.scenario (nominal).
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
    /// Run length: seconds (20, 0.5) or with a unit (30s, 10m, 1h). Default: the
    /// configuration's run.duration-s (20 s).
    #[arg(long, value_name = "D")]
    duration: Option<String>,
    /// Instance name, which keeps this run's IPC services apart from any other's.
    /// Default: a fresh name per run.
    #[arg(long, value_name = "NAME")]
    instance: Option<String>,
    /// Output folder. Default: runs/<UTC timestamp>-<profile>-<mode>/.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Log level: error, warn, info, debug, trace. Default: RUST_LOG, else info.
    #[arg(long, value_name = "LEVEL")]
    log_level: Option<String>,
}

#[derive(clap::Args, Debug)]
#[command(
    long_about = "Searches the AFSMC's gains (k1, r1, r2, r3; optionally g-min and the \
                  Gaussian widths) with Nelder–Mead in log space, every candidate run in \
                  process in each scenario, in parallel, with projection and saturation on. \
                  Cost J = Σ over the scenarios of ITSE(10 s)/4.6e-6 + (TV(u)/60)² + \
                  10·log10(1 + P/1e-7) (P: u's power share above 50 Hz, where there is no \
                  sensor noise) + the saturated ticks after 0.5 s; a run that diverged costs \
                  1e8·(2 − completed fraction) instead. Writes the best as a profile TOML (only the keys that differ \
                  from liu) and prints a before/after table and the trade-off between \
                  nominal ITSE and noisy total variation."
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
    /// switching-width.
    #[arg(long, value_delimiter = ',', default_value = "k1,r1,r2,r3")]
    params: Vec<tune::Parameter>,
    /// Cost evaluations (each runs every scenario once).
    #[arg(long, value_name = "N", default_value_t = 200)]
    budget: usize,
    /// Seed of the search's simplexes (the sensor noise keeps the configuration's run.seed).
    #[arg(long, value_name = "N", default_value_t = 1)]
    seed: u64,
    /// The first simplex's step, in decades of every parameter (restarts halve it).
    #[arg(long, value_name = "DECADES", default_value_t = tune::DEFAULT_STEP_DECADES)]
    step: f64,
    /// Where to write the profile TOML.
    #[arg(long, value_name = "FILE", default_value = "tuned.toml")]
    out: PathBuf,
}

/// A failure the user must fix before anything runs (exit code 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct UsageError(String);

fn init_logging(level: Option<&str>) {
    use tracing_subscriber::EnvFilter;
    let filter = match level {
        Some(l) => EnvFilter::try_new(l).unwrap_or_else(|_| EnvFilter::new("info")),
        None => EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")),
    };
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(args) => {
            init_logging(args.log_level.as_deref());
            run(args)
        }
        Command::Config(cmd) => config_command(cmd),
        Command::Tune(args) => tune_command(args),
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
        "{stamp}-{}-{}",
        config.profile,
        config.run.mode.name()
    ))
}

fn run(args: RunArgs) -> anyhow::Result<ExitCode> {
    let config = run_config(&args)?;
    let instance = match &args.instance {
        Some(name) => {
            check_instance_name(name).map_err(usage)?;
            name.clone()
        }
        None => launcher::fresh_instance(),
    };
    let out = args.out.clone().unwrap_or_else(|| default_out_dir(&config));
    let mut config = config;
    if config.run.mode != Mode::Inprocess && config.controller.checkpoint_file.is_empty() {
        // A restarted controller finds what the one before it learned.
        config.controller.checkpoint_file = std::path::absolute(out.join("theta.checkpoint"))
            .unwrap_or_else(|_| out.join("theta.checkpoint"))
            .display()
            .to_string();
    }
    std::fs::create_dir_all(&out)
        .with_context(|| format!("cannot create the output folder {}", out.display()))?;
    std::fs::write(out.join("config.toml"), config.to_toml())
        .with_context(|| format!("cannot write {}", out.join("config.toml").display()))?;

    let interrupt = Arc::new(AtomicBool::new(false));
    let terminate = Arc::new(AtomicBool::new(false));
    let stop = Arc::new(AtomicBool::new(false));
    for (signal, flag) in [
        (signal_hook::consts::SIGINT, &interrupt),
        (signal_hook::consts::SIGTERM, &terminate),
    ] {
        signal_hook::flag::register(signal, Arc::clone(flag))
            .context("cannot install the signal handler")?;
        signal_hook::flag::register(signal, Arc::clone(&stop))
            .context("cannot install the signal handler")?;
    }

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
    let (rows, timing, faults, fallen_at, interrupted, failure) =
        if config.run.mode == Mode::Inprocess {
            let o = run_inprocess(&config, &stop)?;
            (
                o.rows,
                Timing::default(),
                o.faults,
                o.fallen_at,
                o.interrupted,
                None,
            )
        } else {
            let o = launcher::run_two_process(
                &config,
                &out.join("config.toml"),
                &out,
                &instance,
                args.log_level.as_deref(),
                &stop,
            )?;
            (
                o.rows,
                o.timing,
                o.faults,
                o.fallen_at,
                o.interrupted,
                o.failure,
            )
        };
    write_telemetry_csv(&out.join("telemetry.csv"), &rows)
        .with_context(|| format!("cannot write {}", out.join("telemetry.csv").display()))?;
    let report = Report::new(&config, &rows, timing, faults, interrupted);
    report
        .write(&out.join("report.json"))
        .with_context(|| format!("cannot write {}", out.join("report.json").display()))?;
    print!("{}", summary(&report));
    println!("  written to {}", out.display());

    if interrupted {
        let code = if terminate.load(Ordering::Relaxed) {
            143
        } else {
            130
        };
        return Ok(ExitCode::from(code));
    }
    if let Some(why) = failure {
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
    Ok(ExitCode::SUCCESS)
}

/// `afsmc tune`: the search, progress on stderr, the profile to `--out`, the tables to stdout.
fn tune_command(args: TuneArgs) -> anyhow::Result<ExitCode> {
    let base = load_config(args.config.as_deref(), args.profile.as_deref())?;
    base.validate().map_err(usage)?;
    let options = tune::TuneOptions {
        base,
        scenarios: args.scenarios.clone(),
        parameters: args.params.clone(),
        budget: args.budget,
        seed: args.seed,
        step_decades: args.step,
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
                "tune: {:>4}/{} restart {} · {:6.1} s · J {:.4e} · best {:.4e}{} · {}",
                p.evaluation,
                p.budget,
                p.restart,
                started.elapsed().as_secs_f64(),
                p.current.cost,
                p.best.cost,
                if p.improved { " (new)" } else { "" },
                values.join(" ")
            );
        }
    };
    let result = tune::tune(&options, &mut progress).map_err(|e| match e {
        tune::TuneError::Optimiser(_) | tune::TuneError::Toml(_) => anyhow::Error::from(e),
        other => usage(other),
    })?;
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
    Ok(ExitCode::SUCCESS)
}
