//! `afsmc-controller`: the controller daemon alone. It waits for state samples on the
//! instance's services, answers each with a control, and publishes its telemetry.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use afsmc_common::wire::check_instance_name;
use afsmc_config::{Config, ConfigFile};
use anyhow::Context as _;
use clap::Parser;

#[derive(Parser, Debug)]
#[command(
    name = "afsmc-controller",
    version,
    about = "The AFSMC controller daemon: answers every state sample of an instance with a control.",
    long_about = "The controller daemon. Normally started by `afsmc run`; alone, it serves the \
                  instance's services for any plant that speaks docs/wire.md, until SIGINT or SIGTERM."
)]
struct Args {
    /// The complete configuration (as `afsmc run` writes it to config.toml). Default: $AFSMC_CONFIG.
    #[arg(long, env = "AFSMC_CONFIG", value_name = "FILE")]
    config: PathBuf,
    /// Instance name: the services are afsmc/<instance>/…. Default: $AFSMC_INSTANCE.
    #[arg(long, env = "AFSMC_INSTANCE", value_name = "NAME")]
    instance: String,
    /// Log level: error, warn, info, debug, trace. Default: RUST_LOG, else info.
    #[arg(long, value_name = "LEVEL")]
    log_level: Option<String>,
}

fn load(args: &Args) -> anyhow::Result<Config> {
    check_instance_name(&args.instance)?;
    let config = Config::layered(None, Some(&ConfigFile::read(&args.config)?))?;
    config.validate()?;
    Ok(config)
}

fn main() -> ExitCode {
    let args = Args::parse();
    if let Err(e) = afsmc_common::logging::init(args.log_level.as_deref()) {
        eprintln!("afsmc-controller: {e}");
        return ExitCode::from(2);
    }
    let config = match load(&args) {
        Ok(c) => c,
        Err(e) => {
            tracing::error!("{e:#}");
            return ExitCode::from(2);
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    let run = || -> anyhow::Result<()> {
        for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register(signal, Arc::clone(&stop))
                .context("cannot install the signal handler")?;
        }
        for refusal in afsmc_common::realtime::apply(&config.realtime.for_controller()) {
            tracing::warn!("{refusal}");
        }
        let c = afsmc_controller::daemon::run(&args.instance, &config, &stop)?;
        tracing::info!(
            answered = c.answered,
            rejected = c.rejected,
            wrong_period = c.wrong_period,
            foreign_samples = c.foreign_samples,
            lost = c.lost,
            duplicates = c.duplicates,
            out_of_order = c.out_of_order,
            skipped_stale = c.skipped_stale,
            safe_state_entries = c.safe_state_entries,
            lost_telemetry_rows = c.lost_telemetry,
            "stopped"
        );
        Ok(())
    };
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            ExitCode::from(1)
        }
    }
}
