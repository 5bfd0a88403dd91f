//! The Zenoh side: its configuration from the `[bridge]` table, and the key expressions
//! an instance's samples and presence travel under.

use afsmc_config::BridgeConfig;

use crate::BridgeError;

/// Everything of instance link `link` lives under `afsmc/<link>/`.
pub fn data_key(link: &str, suffix: &str) -> String {
    format!("afsmc/{link}/{suffix}")
}

/// The liveliness tokens a side declares for the ports its local processes hold.
pub fn presence_prefix(link: &str, side: &str) -> String {
    format!("afsmc/{link}/presence/{side}")
}

/// Zenoh's configuration for a bridge: the mode, the endpoints, multicast scouting as
/// configured; connecting in the background and retrying for ever, so a bridge started
/// before its peer, or whose link broke, connects by itself when the other side is there.
pub fn zenoh_config(bridge: &BridgeConfig) -> Result<zenoh::Config, BridgeError> {
    let mut config = zenoh::Config::default();
    let json = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
    let settings = [
        ("mode", format!("\"{}\"", bridge.mode.name())),
        ("listen/endpoints", json(&bridge.listen)),
        ("connect/endpoints", json(&bridge.connect)),
        (
            "scouting/multicast/enabled",
            bridge.multicast_scouting.to_string(),
        ),
        // Never give up: a peer connects in the background (open returns at once), a
        // client waits for its router. (0 would mean "try once".)
        ("connect/timeout_ms", "-1".into()),
        ("connect/exit_on_failure", "false".into()),
        (
            "connect/retry",
            "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2.0}".into(),
        ),
        // A listen endpoint that cannot be had (a port in use) is an error at start.
        ("listen/exit_on_failure", "true".into()),
    ];
    for (key, value) in settings {
        config
            .insert_json5(key, &value)
            .map_err(|e| BridgeError::Zenoh {
                what: format!("cannot set Zenoh's {key} to {value}"),
                detail: e.to_string(),
            })?;
    }
    Ok(config)
}
