//! `afsmc-bridge`: this host's end of the Zenoh link of an afsmc instance, and a bare
//! Zenoh ping-pong to compare it with.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use afsmc_bridge::Side;
use afsmc_common::wire::check_instance_name;
use afsmc_config::{Config, ConfigFile};
use anyhow::Context as _;
use clap::{Parser, Subcommand, ValueEnum};

#[derive(Parser, Debug)]
#[command(
    name = "afsmc-bridge",
    version,
    about = "Carries an afsmc instance's samples between this host's iceoryx2 and Zenoh, byte \
             for byte, so the plant and the controller can run on two hosts (docs/distributed.md)."
)]
struct Cli {
    /// Log level: error, warn, info, debug, trace. Default: RUST_LOG, else info.
    #[arg(long, value_name = "LEVEL", global = true)]
    log_level: Option<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum SideArg {
    /// The plant's host: sends state, plant telemetry and status; receives controls.
    Plant,
    /// The controller's (and launcher's) host: sends controls; receives the plant's samples.
    Controller,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run this host's bridge until SIGINT or SIGTERM.
    Run {
        /// Which host this is.
        #[arg(long, value_enum)]
        side: SideArg,
        /// The configuration (its [bridge] table, run.mode, timing). Default: $AFSMC_CONFIG.
        #[arg(long, env = "AFSMC_CONFIG", value_name = "FILE")]
        config: PathBuf,
        /// This host's instance name (services afsmc/<instance>/…). Default: $AFSMC_INSTANCE.
        #[arg(long, env = "AFSMC_INSTANCE", value_name = "NAME")]
        instance: String,
    },
    /// Answer zenoh-ping (the bare Zenoh baseline of the benchmark).
    ZenohPong {
        #[arg(long)]
        listen: Vec<String>,
        #[arg(long)]
        connect: Vec<String>,
        /// Key prefix of the ping and pong keys.
        #[arg(long, default_value = "afsmc-bench")]
        key: String,
        /// Size of an answer (a ControlInput is 48 bytes).
        #[arg(long, default_value_t = 48)]
        pong_bytes: usize,
    },
    /// Time round trips to zenoh-pong; prints one line of JSON (µs).
    ZenohPing {
        #[arg(long)]
        listen: Vec<String>,
        #[arg(long)]
        connect: Vec<String>,
        #[arg(long, default_value = "afsmc-bench")]
        key: String,
        /// Size of a ping (a PlantState is 64 bytes).
        #[arg(long, default_value_t = 64)]
        ping_bytes: usize,
        /// Pings per second at absolute deadlines; 0 = as fast as the answers come.
        #[arg(long, default_value_t = 1000.0)]
        rate_hz: f64,
        /// Seconds measured, after the warm-up.
        #[arg(long, default_value_t = 10.0)]
        duration_s: f64,
        /// Round trips before the measured window.
        #[arg(long, default_value_t = 500)]
        warmup: u64,
        /// Also write every measured round trip (ns), one per line, to this file.
        #[arg(long, value_name = "FILE")]
        samples_out: Option<PathBuf>,
    },
}

fn stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&stop))
            .context("cannot install the signal handler")?;
    }
    Ok(stop)
}

fn load(config: &std::path::Path, instance: &str) -> anyhow::Result<Config> {
    check_instance_name(instance)?;
    let file = ConfigFile::read(config)?;
    let config = Config::layered(None, Some(&file))?;
    config.validate()?;
    Ok(config)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Zenoh's own info lines are for Zenoh's developers.
    let quiet = "zenoh=warn,zenoh_transport=warn,zenoh_link_tcp=warn,zenoh_config=warn";
    if let Err(e) = afsmc_common::logging::init_with(cli.log_level.as_deref(), quiet) {
        eprintln!("afsmc-bridge: {e}");
        return ExitCode::from(2);
    }
    let stop = match stop_flag() {
        Ok(s) => s,
        Err(e) => {
            tracing::error!("{e:#}");
            return ExitCode::from(1);
        }
    };
    let result = match cli.command {
        Command::Run {
            side,
            config,
            instance,
        } => {
            let config = match load(&config, &instance) {
                Ok(c) => c,
                Err(e) => {
                    tracing::error!("{e:#}");
                    return ExitCode::from(2);
                }
            };
            let side = match side {
                SideArg::Plant => Side::Plant,
                SideArg::Controller => Side::Controller,
            };
            // Its normal end is a signal: stopped that way, it exits 0.
            afsmc_bridge::run(&instance, &config, side, stop).context("the bridge stopped")
        }
        Command::ZenohPong {
            listen,
            connect,
            key,
            pong_bytes,
        } => afsmc_bridge::pong(listen, connect, &key, pong_bytes, &stop)
            .context("zenoh-pong stopped"),
        Command::ZenohPing {
            listen,
            connect,
            key,
            ping_bytes,
            rate_hz,
            duration_s,
            warmup,
            samples_out,
        } => afsmc_bridge::ping(
            listen,
            connect,
            &key,
            ping_bytes,
            rate_hz,
            Duration::try_from_secs_f64(duration_s).unwrap_or(Duration::from_secs(10)),
            warmup,
            samples_out.as_deref(),
            &stop,
        )
        .map(|report| println!("{}", report.json()))
        .context("zenoh-ping failed"),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            ExitCode::from(1)
        }
    }
}
