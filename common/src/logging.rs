//! One way every afsmc binary logs: to stderr, at the level asked for, in colour only on a
//! terminal.

use std::io::IsTerminal as _;

use tracing_subscriber::EnvFilter;

/// The levels `--log-level` takes.
pub const LEVELS: [&str; 5] = ["error", "warn", "info", "debug", "trace"];

/// A `--log-level` that is not one of [`LEVELS`].
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("--log-level {given:?} is not a level: write one of error, warn, info, debug, trace")]
pub struct LevelError {
    pub given: String,
}

/// Logs to stderr at `level` (one of [`LEVELS`]), else at `RUST_LOG`'s filter, else at
/// info. ANSI colour only when stderr is a terminal, so log files stay plain text.
pub fn init(level: Option<&str>) -> Result<(), LevelError> {
    init_with(level, "")
}

/// [`init`], with `extra` filter directives after the level (e.g. `zenoh=warn`, so a
/// library's own chatter stays out of the log).
pub fn init_with(level: Option<&str>, extra: &str) -> Result<(), LevelError> {
    let with_extra = |l: &str| {
        if extra.is_empty() {
            EnvFilter::new(l)
        } else {
            EnvFilter::new(format!("{l},{extra}"))
        }
    };
    let filter = match level {
        Some(l) if LEVELS.contains(&l.to_ascii_lowercase().as_str()) => {
            with_extra(&l.to_ascii_lowercase())
        }
        Some(l) => {
            return Err(LevelError {
                given: l.to_string(),
            })
        }
        None => EnvFilter::try_from_default_env().unwrap_or_else(|_| with_extra("info")),
    };
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_target(false)
        .try_init();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unknown_level_is_refused_with_the_levels_named() {
        let e = init(Some("verbose")).unwrap_err();
        assert!(
            e.to_string().contains("error, warn, info, debug, trace"),
            "{e}"
        );
    }
}
