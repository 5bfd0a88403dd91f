//! `afsmc ls`: this user's running instances, found by their processes' iceoryx2 nodes
//! (`launcher-<instance>`, `controller-<instance>`, `plant-<instance>`), and the one an
//! operator command addresses when `--instance` is left out.

use std::fmt::Write as _;
use std::path::Path;
use std::time::Duration;

use afsmc_common::iox;
use afsmc_common::operator::Command;

/// One running instance, as far as its processes tell.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunningInstance {
    pub name: String,
    pub launcher_pid: Option<u32>,
    pub controller_pid: Option<u32>,
    pub plant_pid: Option<u32>,
    /// From the configuration file its controller (else its plant) was started with.
    pub profile: Option<String>,
    pub mode: Option<String>,
    /// The last tick its controller ran, as it answers a `get`.
    pub tick: Option<u64>,
    /// The start of its oldest process, seconds since 1970-01-01 UTC.
    pub started_unix_s: Option<u64>,
    /// Each service of the instance and the nodes on it: `(service, [(node, pid)])`.
    pub services: Vec<(String, Vec<(String, u32)>)>,
}

/// Every instance with a live launcher, controller or plant of this user, by name.
pub fn running() -> Vec<RunningInstance> {
    let mut found: Vec<RunningInstance> = Vec::new();
    for (node, pid) in iox::live_nodes() {
        let Some((role, name)) = role_of(&node) else {
            continue;
        };
        let i = match found.iter().position(|r| r.name == name) {
            Some(i) => i,
            None => {
                found.push(RunningInstance {
                    name: name.to_string(),
                    ..RunningInstance::default()
                });
                found.len() - 1
            }
        };
        let slot = match role {
            "launcher" => &mut found[i].launcher_pid,
            "controller" => &mut found[i].controller_pid,
            _ => &mut found[i].plant_pid,
        };
        slot.get_or_insert(pid);
    }
    found.sort_by(|a, b| a.name.cmp(&b.name));
    found
}

/// The role and instance a node's name gives: `controller-rig1` is the controller of
/// `rig1`; the operator's own nodes (`controller-operator-…`, `operator-…`) are none.
fn role_of(node: &str) -> Option<(&'static str, &str)> {
    if node.starts_with("controller-operator-") {
        return None;
    }
    for role in ["launcher", "controller", "plant"] {
        if let Some(name) = node.strip_prefix(role).and_then(|r| r.strip_prefix('-')) {
            if afsmc_common::wire::check_instance_name(name).is_ok() {
                return Some((role, name));
            }
        }
    }
    None
}

impl RunningInstance {
    /// Fills in what the processes tell beyond their nodes: the configuration, the start,
    /// the tick (a `get` to the controller, waiting at most `timeout`), the services.
    pub fn describe(mut self, timeout: Duration) -> Self {
        let pids: Vec<u32> = [self.launcher_pid, self.controller_pid, self.plant_pid]
            .into_iter()
            .flatten()
            .collect();
        self.started_unix_s = pids.iter().filter_map(|p| started_unix_s(*p)).min();
        if let Some(table) = [self.controller_pid, self.plant_pid]
            .into_iter()
            .flatten()
            .find_map(config_of)
        {
            self.profile = Some(
                table
                    .get("profile")
                    .and_then(toml::Value::as_str)
                    .unwrap_or("liu")
                    .to_string(),
            );
            self.mode = table
                .get("run")
                .and_then(|r| r.get("mode"))
                .and_then(toml::Value::as_str)
                .map(str::to_owned);
        }
        if self.controller_pid.is_some() {
            self.tick = crate::operate::send(&self.name, Command::Get, "", None, timeout)
                .ok()
                .map(|a| a.tick);
        }
        self.services = iox::instance_services(&self.name);
        self
    }

    /// The instance in a few lines, as `afsmc ls` prints it.
    pub fn render(&self) -> String {
        let pid = |p: Option<u32>| p.map_or_else(|| "—".to_string(), |p| p.to_string());
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{}  profile {} · mode {} · tick {} · started {}",
            self.name,
            self.profile.as_deref().unwrap_or("?"),
            self.mode.as_deref().unwrap_or("?"),
            self.tick.map_or_else(|| "?".into(), |t| t.to_string()),
            self.started_unix_s.map_or_else(|| "?".into(), utc_text),
        );
        let _ = writeln!(
            s,
            "  pids: launcher {} · controller {} · plant {}",
            pid(self.launcher_pid),
            pid(self.controller_pid),
            pid(self.plant_pid)
        );
        for (service, nodes) in &self.services {
            let held: Vec<String> = nodes.iter().map(|(n, p)| format!("{n} ({p})")).collect();
            let _ = writeln!(s, "  {service:<44} {}", held.join(", "));
        }
        s
    }
}

/// The one running instance with a controller, for a command given without `--instance`;
/// otherwise why not, with the list.
pub fn the_one() -> Result<String, NoSingleInstance> {
    let with_controller: Vec<RunningInstance> = running()
        .into_iter()
        .filter(|r| r.controller_pid.is_some())
        .collect();
    match with_controller.as_slice() {
        [one] => Ok(one.name.clone()),
        [] => Err(NoSingleInstance::None),
        many => Err(NoSingleInstance::Several(
            many.iter()
                .map(|r| {
                    format!(
                        "{} (controller pid {})",
                        r.name,
                        r.controller_pid.unwrap_or(0)
                    )
                })
                .collect(),
        )),
    }
}

/// Why no single instance is the default.
#[derive(Debug, thiserror::Error)]
pub enum NoSingleInstance {
    #[error("no instance is running as this user (`afsmc ls` lists them; `afsmc run` starts one)")]
    None,
    #[error(
        "{} instances are running; name one with --instance NAME:\n{}",
        .0.len(),
        .0.iter().map(|n| format!("  {n}")).collect::<Vec<_>>().join("\n")
    )]
    Several(Vec<String>),
}

/// The configuration file a process was started with (`--config FILE`, else
/// `AFSMC_CONFIG`), parsed as TOML; None if it cannot be read.
fn config_of(pid: u32) -> Option<toml::Table> {
    let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
    let args: Vec<String> = cmdline
        .split(|b| *b == 0)
        .map(|a| String::from_utf8_lossy(a).into_owned())
        .collect();
    let path = args
        .iter()
        .position(|a| a == "--config")
        .and_then(|i| args.get(i + 1))
        .cloned()
        .or_else(|| {
            let env = std::fs::read(format!("/proc/{pid}/environ")).ok()?;
            env.split(|b| *b == 0)
                .filter_map(|v| std::str::from_utf8(v).ok())
                .find_map(|v| v.strip_prefix("AFSMC_CONFIG=").map(str::to_owned))
        })?;
    // A relative path is the process's own working folder's.
    let path = Path::new(&format!("/proc/{pid}/cwd")).join(path);
    use afsmc_common::bounded;
    let text = bounded::read_text(&path, "configuration file", bounded::CONFIG_MAX_BYTES).ok()?;
    text.parse().ok()
}

/// When process `pid` started, seconds since 1970 (from /proc: its start in clock ticks
/// after boot, and the boot time).
fn started_unix_s(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The fields after the command name, which is in parentheses and may hold spaces.
    let after = stat.rsplit_once(')')?.1;
    let start_ticks: u64 = after.split_whitespace().nth(19)?.parse().ok()?;
    let boot: u64 = std::fs::read_to_string("/proc/stat")
        .ok()?
        .lines()
        .find_map(|l| l.strip_prefix("btime "))?
        .trim()
        .parse()
        .ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    (hz > 0).then(|| boot + start_ticks / hz as u64)
}

/// `2026-12-25 13:50:02 UTC`.
fn utc_text(unix_s: u64) -> String {
    humantime::format_rfc3339_seconds(std::time::UNIX_EPOCH + Duration::from_secs(unix_s))
        .to_string()
        .replace('T', " ")
        .replace('Z', " UTC")
}
