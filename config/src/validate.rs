//! Validation: every range and relation a run depends on, each problem named by its key.

use std::f64::consts::PI;

use crate::error::{ConfigError, Invalid};
use crate::layers::PROFILES;
use crate::schema::*;

impl Config {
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
        // The launcher keeps every tick's row until the run ends: the run must fit.
        let max_duration_s = max_run_duration_s(t.period_ns);
        check(
            positive(r.duration_s) && r.duration_s <= max_duration_s,
            "run.duration-s",
            r.duration_s.to_string(),
            &format!(
                "a number of seconds > 0 and at most {max_duration_s:.0} (at this period, the \
                 rows of a longer run do not fit the {} GiB a run may keep; split it, or soak)",
                ROW_MEMORY_BYTES >> 30
            ),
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
            t.warmup_exchanges <= 10_000,
            "timing.warmup-exchanges",
            t.warmup_exchanges.to_string(),
            "0 (none) to 10000 (ten seconds at 1 kHz)",
        );
        check(
            t.watchdog_ns <= MAX_WAIT_MS * 1_000_000,
            "timing.watchdog-ns",
            t.watchdog_ns.to_string(),
            "at most one day (86400000000000 ns)",
        );
        for (key, v) in [
            ("timing.startup-timeout-ms", t.startup_timeout_ms),
            ("timing.lockstep-timeout-ms", t.lockstep_timeout_ms),
            ("plant.external-timeout-ms", self.plant.external_timeout_ms),
        ] {
            check(
                v > 0 && v <= MAX_WAIT_MS,
                key,
                v.to_string(),
                "> 0 and at most 86400000 (one day: waits are converted to ns and added to the \
                 clock, which a longer one would overflow)",
            );
        }

        let rf = &self.reference;
        // A reference beyond the fallen angle can only fail the run; one above the tick's
        // Nyquist frequency π/T is not sampled at all.
        check(
            rf.amplitude_rad.is_finite() && rf.amplitude_rad.abs() <= self.limits.fallen_angle_rad,
            "reference.amplitude-rad",
            rf.amplitude_rad.to_string(),
            &format!(
                "a finite number with |A| at most limits.fallen-angle-rad = {}",
                self.limits.fallen_angle_rad
            ),
        );
        let nyquist = PI / (t.period_ns as f64 / 1e9);
        check(
            non_negative(rf.angular_frequency_rad_s) && rf.angular_frequency_rad_s <= nyquist,
            "reference.angular-frequency-rad-s",
            rf.angular_frequency_rad_s.to_string(),
            &format!(
                "a finite number >= 0 and at most π/T = {nyquist:.1} rad/s (Nyquist of the tick)"
            ),
        );

        let c = &self.controller;
        check(
            positive(c.k1),
            "controller.k1",
            c.k1.to_string(),
            "a finite number > 0",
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
            non_negative(a.u_rate_max_per_tick),
            "controller.afsmc.u-rate-max-per-tick",
            a.u_rate_max_per_tick.to_string(),
            "a finite number of newtons per tick >= 0 (0: no rate limit)",
        );
        check(
            !a.projection || a.theta_init.abs() <= a.theta_max,
            "controller.afsmc.theta-init",
            a.theta_init.to_string(),
            &format!("within ±theta-max ({}) when projection is on", a.theta_max),
        );
        let re = &c.rate_estimate;
        check(
            positive(re.levant_lipschitz),
            "controller.rate-estimate.levant-lipschitz",
            re.levant_lipschitz.to_string(),
            "a finite number > 0",
        );
        check(
            (1..=2).contains(&re.levant_order),
            "controller.rate-estimate.levant-order",
            re.levant_order.to_string(),
            "1 or 2",
        );
        let tick_rate_hz = 1e9 / t.period_ns as f64;
        for (key, bandwidth) in [
            ("linear", re.linear_bandwidth_rad_s),
            ("model", re.model_bandwidth_rad_s),
            ("nominal", re.nominal_bandwidth_rad_s),
        ] {
            check(
                positive(bandwidth) && bandwidth < tick_rate_hz,
                &format!("controller.rate-estimate.{key}-bandwidth-rad-s"),
                bandwidth.to_string(),
                &format!("> 0 and below the tick rate in 1/s ({tick_rate_hz})"),
            );
        }
        check_model(
            &mut check,
            "controller.rate-estimate.nominal-model",
            &re.nominal_model,
        );
        check(
            self.plant.sensor.rate_measured || re.kind != RateEstimatorKind::Measured,
            "controller.rate-estimate.kind",
            "\"measured\"".into(),
            "levant, linear, model or nominal with plant.sensor.rate-measured = false: the plant \
             sends no rate, the controller must estimate it from the angle",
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
        let off = self.protections_off();
        check(
            p.kind == PlantKind::Sim || off.is_empty() || p.allow_unprotected_law,
            &off.join(", "),
            "false".into(),
            &format!(
                "true with plant.kind = \"{}\": an unprotected law may send any u (the \
                 unprojected ĝ can cross zero) to an actuator nobody has simulated; turn the \
                 protection on, or set plant.allow-unprotected-law = true to drive this plant \
                 with it anyway",
                p.kind.name()
            ),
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
        check_cart(&mut check, self);
        check(
            non_negative(p.actuator_u_max),
            "plant.actuator-u-max",
            p.actuator_u_max.to_string(),
            "a finite force in N >= 0 (0: no limit at the plant)",
        );
        // The values the controller applies on its own, not the law: safe-u (the watchdog's
        // safe state, an estop, a full disk's safe state, a non-finite u replaced). Each
        // must be a force the actuator may take.
        let (bound, what) = self.own_output_bound();
        check(
            c.safe_u.is_finite() && c.safe_u.abs() <= bound,
            "controller.safe-u",
            c.safe_u.to_string(),
            &format!(
                "a finite force in N with |safe-u| at most {bound} ({what}): the controller \
                 applies it on its own, in its safe state when the plant falls silent, during \
                 an `afsmc estop` and in place of a u that is not finite, and the law's \
                 saturation never clips it"
            ),
        );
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
        let cpus = online_cpus();
        check(
            !self.realtime.pin_cpu || self.realtime.cpu < cpus,
            "realtime.cpu",
            self.realtime.cpu.to_string(),
            &format!("a CPU of this machine: 0 to {}", cpus.saturating_sub(1)),
        );
        let rt = &self.realtime;
        if let Some(c) = rt.controller_cpu {
            check(
                !rt.pin_cpu || c < cpus,
                "realtime.controller-cpu",
                c.to_string(),
                &format!("a CPU of this machine: 0 to {}", cpus.saturating_sub(1)),
            );
        }
        check(
            rt.controller_spin_us <= 500,
            "realtime.controller-spin-us",
            rt.controller_spin_us.to_string(),
            "at most 500 µs (half the default period): the busy-wait is a bounded one",
        );
        let shares_the_plants_cpu = !rt.pin_cpu || rt.controller_cpu.is_none_or(|c| c == rt.cpu);
        check(
            rt.controller_spin_us == 0 || !shares_the_plants_cpu,
            "realtime.controller-spin-us",
            rt.controller_spin_us.to_string(),
            "0 unless the controller has a CPU of its own (realtime.pin-cpu = true and \
             realtime.controller-cpu other than realtime.cpu): a controller busy-waiting on \
             the plant's CPU takes the CPU the plant needs to publish the state it waits for",
        );
        let so = &self.soak;
        for (key, v) in [
            ("soak.lateness-p99-budget-us", so.lateness_p99_budget_us),
            ("soak.round-trip-p99-budget-us", so.round_trip_p99_budget_us),
            (
                "soak.misses-per-million-budget",
                so.misses_per_million_budget,
            ),
        ] {
            check(non_negative(v), key, v.to_string(), "a finite number >= 0");
        }
        let sv = &self.supervision;
        check(
            sv.restart_backoff_ms <= 60_000,
            "supervision.restart-backoff-ms",
            sv.restart_backoff_ms.to_string(),
            "at most 60000 (it doubles at each restart)",
        );
        check(
            sv.max_restarts <= 20,
            "supervision.max-restarts",
            sv.max_restarts.to_string(),
            "at most 20 (the back-off doubles at each one: 2^20 times the first)",
        );
        check(
            sv.stall_timeout_ms > 0 && sv.stall_timeout_ms <= MAX_WAIT_MS,
            "supervision.stall-timeout-ms",
            sv.stall_timeout_ms.to_string(),
            "> 0 and at most 86400000 (one day)",
        );
        let fa = &self.faults;
        for (key, v) in [
            ("faults.stall-controller-ms", fa.stall_controller_ms),
            ("faults.stall-plant-ms", fa.stall_plant_ms),
        ] {
            check(
                v <= 60_000,
                key,
                v.to_string(),
                "at most 60000 (one minute)",
            );
        }
        check(
            fa.delay_control_us <= 1_000_000,
            "faults.delay-control-us",
            fa.delay_control_us.to_string(),
            "at most 1000000 (one second)",
        );
        check(
            fa.flood_telemetry_rows <= MAX_FLOOD_ROWS,
            "faults.flood-telemetry-rows",
            fa.flood_telemetry_rows.to_string(),
            "at most 10000 rows per tick (each costs the controller about 1.3 µs: a tick's \
             flood stays within about 13 ms, and the run ends)",
        );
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
            b.link.is_empty() || afsmc_common::wire::check_instance_name(&b.link).is_ok(),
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
        // Every other number: finite and of a magnitude the law, the integrator and the
        // figures survive (below).
        let named: Vec<String> = bad.iter().map(|i| i.key.clone()).collect();
        for (key, v) in floats(self) {
            let in_range = v.is_finite() && v.abs() <= MAX_MAGNITUDE;
            if !in_range && !named.contains(&key) {
                bad.push(Invalid {
                    key,
                    value: v.to_string(),
                    allowed: format!(
                        "a finite number of magnitude at most {MAX_MAGNITUDE:e} (the law \
                         multiplies up to three configured numbers and the state per tick; \
                         beyond this the product leaves f64's range within a run)"
                    ),
                });
            }
        }
        // Each scheduled change, as `afsmc set` would check it at its time.
        if !self.schedule.is_empty() && bad.is_empty() {
            if let Err(more) = crate::live::check_schedule(self) {
                bad.extend(more);
            }
        }
        if bad.is_empty() {
            Ok(())
        } else {
            Err(ConfigError::Invalid(bad))
        }
    }
}

/// Every key whose value reaches the actuator, with how. The first is a force the
/// controller applies on its own, bounded by [`Config::own_output_bound`]; the others bound
/// or shape the law's command, or choose what the plant applies without one.
pub const ACTUATOR_KEYS: &[(&str, &str)] = &[
    (
        "controller.safe-u",
        "applied by the controller on its own: its safe state when the plant falls silent \
         (timing.watchdog-ns), an `afsmc estop`, the safe state of a full disk \
         (supervision.safe-state-when-unrecorded), a u that is not finite replaced",
    ),
    (
        "controller.afsmc.u-max",
        "the law's command is within ±u-max (with saturation on), and the bound on safe-u",
    ),
    (
        "controller.afsmc.saturation",
        "whether the law's command is clipped to ±u-max",
    ),
    (
        "controller.afsmc.u-rate-max-per-tick",
        "|Δu| per tick of the law's command",
    ),
    (
        "plant.actuator-u-max",
        "the plant applies at most ±this, whoever sent u; the bound on safe-u when below u-max",
    ),
    (
        "timing.fallback",
        "what the plant applies on a tick without a control in time: the last applied u \
         (hold) or 0 (zero), both within the bounds above",
    ),
];

impl Config {
    /// The bound on every value the controller applies on its own (`controller.safe-u`),
    /// and where it comes from: u-max, the actuator's limit (with saturation off too: the
    /// law's command is then unclipped, but a value the controller chooses itself is
    /// not the law's), or the plant's actuator limit when one is set below it.
    pub fn own_output_bound(&self) -> (f64, String) {
        let u_max = self.controller.afsmc.u_max;
        let actuator = self.plant.actuator_u_max;
        if actuator > 0.0 && actuator < u_max {
            (
                actuator,
                format!("plant.actuator-u-max, the plant's actuator limit, below u-max = {u_max}"),
            )
        } else {
            (u_max, "controller.afsmc.u-max, the actuator's limit".into())
        }
    }
}

/// The largest magnitude of any configured real number: three of them multiplied by a
/// state of at most 1e3 and summed over 1e8 ticks stay below 1e27·1e3·1e8 = 1e38, far
/// inside f64's 1.8e308, so no gain, rate or limit can overflow u, θ or the integrals.
pub const MAX_MAGNITUDE: f64 = 1e9;

/// The longest wait (startup, lockstep, external-plant timeouts), ms: one day.
pub const MAX_WAIT_MS: u64 = 86_400_000;

/// The most rows `faults.flood-telemetry-rows` adds per tick. Each costs the controller
/// about 1.3 µs (measured in lockstep, where it waits for the launcher to drain: 20 million
/// rows in 27 s), so a tick's flood stays within about 13 ms and a run with it ends.
pub const MAX_FLOOD_ROWS: u64 = 10_000;

/// The memory a run's rows may take: the launcher keeps about 400 bytes per tick (the two
/// telemetry rows and the joined row) until it writes them at the end.
pub const ROW_MEMORY_BYTES: u64 = 16 << 30;

const BYTES_PER_TICK: u64 = 400;

/// The longest run whose rows fit [`ROW_MEMORY_BYTES`] at `period_ns`.
pub fn max_run_duration_s(period_ns: u64) -> f64 {
    (ROW_MEMORY_BYTES / BYTES_PER_TICK) as f64 * period_ns as f64 / 1e9
}

/// The CPUs this machine has online (at least 1).
fn online_cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Every real number of the configuration, with its key path.
fn floats(config: &Config) -> Vec<(String, f64)> {
    fn walk(path: &str, value: &toml::Value, out: &mut Vec<(String, f64)>) {
        match value {
            toml::Value::Float(v) => out.push((path.to_string(), *v)),
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let p = if path.is_empty() {
                        k.clone()
                    } else {
                        format!("{path}.{k}")
                    };
                    walk(&p, v, out);
                }
            }
            toml::Value::Array(a) => {
                for (i, v) in a.iter().enumerate() {
                    walk(&format!("{path}[{i}]"), v, out);
                }
            }
            _ => {}
        }
    }
    let mut out = Vec::new();
    if let Ok(value) = toml::Value::try_from(config) {
        walk("", &value, &mut out);
    }
    out
}

fn non_negative(v: f64) -> bool {
    v.is_finite() && v >= 0.0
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
    for (name, v) in [
        ("cart-friction-n-s-m", m.cart_friction_n_s_m),
        ("pivot-friction-n-m-s", m.pivot_friction_n_m_s),
    ] {
        check(
            non_negative(v),
            &format!("{prefix}.{name}"),
            v.to_string(),
            "a finite friction >= 0 (0: none)",
        );
    }
}

/// The cart's keys: the track and its soft limit, the outer loop's gains, and the
/// refusal of a law that ignores the cart on a finite track.
fn check_cart(check: &mut impl FnMut(bool, &str, String, &str), config: &Config) {
    let p = &config.plant;
    let cart = &config.controller.cart;
    let soft = config.limits.cart_position_m;
    let track = p.track_half_length_m;
    check(
        non_negative(track),
        "plant.track-half-length-m",
        track.to_string(),
        "a finite half-length in m >= 0 (0: an unlimited track)",
    );
    check(
        non_negative(soft) && (track == 0.0 || soft < track),
        "limits.cart-position-m",
        soft.to_string(),
        &format!(
            "a finite position in m >= 0 (0: none), inside the track's end \
             plant.track-half-length-m = {track}"
        ),
    );
    for (name, v) in [
        ("initial-cart-position-m", p.initial_cart_position_m),
        ("initial-cart-velocity-m-s", p.initial_cart_velocity_m_s),
    ] {
        check(
            v.is_finite(),
            &format!("plant.{name}"),
            v.to_string(),
            "a finite number",
        );
    }
    check(
        track == 0.0 || p.initial_cart_position_m.abs() < track,
        "plant.initial-cart-position-m",
        p.initial_cart_position_m.to_string(),
        &format!("a position on the track, within ±plant.track-half-length-m = {track}"),
    );
    for (name, v) in [
        ("position-gain", cart.position_gain),
        ("velocity-gain", cart.velocity_gain),
        ("filter-rad-s", cart.filter_rad_s),
        ("max-angle-shift-rad", cart.max_angle_shift_rad),
        ("velocity-estimate-rad-s", cart.velocity_estimate_rad_s),
        ("gravity-m-s2", cart.gravity_m_s2),
        ("pole-half-length-m", cart.pole_half_length_m),
    ] {
        check(
            v.is_finite() && v > 0.0,
            &format!("controller.cart.{name}"),
            v.to_string(),
            "a finite number > 0",
        );
    }
    check(
        cart.max_angle_shift_rad < config.limits.max_angle_rad,
        "controller.cart.max-angle-shift-rad",
        cart.max_angle_shift_rad.to_string(),
        "an angle below limits.max-angle-rad",
    );
    // The filter is stepped by forward Euler once a period: stable for ω·T < 1.
    check(
        cart.filter_rad_s * config.period_s() < 0.5
            && cart.velocity_estimate_rad_s * config.period_s() < 0.5,
        "controller.cart.filter-rad-s",
        cart.filter_rad_s.to_string(),
        "below 0.5/T (and so controller.cart.velocity-estimate-rad-s): both are stepped \
         once a period",
    );
    let r = &config.reference.cart;
    check(
        r.square_amplitude_m.is_finite() && (track == 0.0 || r.square_amplitude_m.abs() < track),
        "reference.cart.square-amplitude-m",
        r.square_amplitude_m.to_string(),
        &format!("a finite position on the track (±{track} m)"),
    );
    check(
        non_negative(r.square_frequency_hz),
        "reference.cart.square-frequency-hz",
        r.square_frequency_hz.to_string(),
        "a finite frequency >= 0",
    );
    check(
        track == 0.0 || cart.kind != CartLoopKind::None || cart.allow_cart_blind,
        "controller.cart.kind",
        "\"none\"".into(),
        &format!(
            "an outer loop on the cart (\"cascade\" or \"decoupled\") with a finite track \
             (plant.track-half-length-m = {track}): a law that ignores the cart drives it into \
             the end of the track on most references; set controller.cart.allow-cart-blind = \
             true to run it anyway"
        ),
    );
}
