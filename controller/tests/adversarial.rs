//! No profile's command exceeds its limits, whatever the plant does: every protected
//! profile and law against plants that are adversarial — an actuator of the wrong sign,
//! a huge mass, a stuck angle sensor, a sensor that sends garbage — run through the same
//! controller half of the tick the daemon runs (`control_tick`). Every tick: |u| ≤ u-max,
//! |Δu| ≤ the rate limit where one is set, and u finite.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use afsmc_config::{Config, ControllerKind, Scenario};
use afsmc_controller::law::control_tick;
use afsmc_model::{Controller, Due};

#[derive(Clone, Copy, Debug)]
enum Adversary {
    /// The actuator pushes the other way: the plant integrates −u.
    WrongSign,
    /// Cart and pole a thousand times heavier than the law assumes.
    HugeMass,
    /// The angle sensor is stuck at 0.3 rad, whatever the pendulum does.
    StuckSensor,
    /// The sensor alternates between the limits and garbage (NaN, ±∞, huge values).
    Garbage,
}

/// Runs `config` against `adversary` for 5 s, checking every command; returns how many
/// ticks the controller answered.
fn run(config: &Config, adversary: Adversary, rate_max: f64) -> u64 {
    let mut config = config.clone();
    config.run.duration_s = 5.0;
    if let Adversary::HugeMass = adversary {
        config.plant.model.cart_mass_kg *= 1000.0;
        config.plant.model.pole_mass_kg *= 1000.0;
    }
    let u_max = config.controller.afsmc.u_max;
    let mut plant = config.plant_tick();
    let mut control = control_tick(&config).unwrap();
    let mut last: Option<f64> = None;
    let mut answered = 0;
    for k in 0..=plant.last_tick() {
        let sample = plant.sample();
        let [x1, x2] = sample.measured;
        let (x1, x2) = match adversary {
            Adversary::StuckSensor => (0.3, 0.0),
            Adversary::Garbage => match k % 5 {
                0 => (f64::NAN, 0.0),
                1 => (1.0, 19.9),
                2 => (-1.0, -19.9),
                3 => (f64::INFINITY, 1e300),
                _ => (x1, x2),
            },
            _ => (x1, x2),
        };
        let answer = control.answer(k, x1, x2);
        if let Some(out) = answer {
            answered += 1;
            let label = format!(
                "{} {:?} {adversary:?} tick {k}",
                config.profile, config.controller.kind
            );
            assert!(out.u.is_finite(), "{label}: u = {}", out.u);
            assert!(out.u.abs() <= u_max, "{label}: |u| = {} > {u_max}", out.u);
            if let Some(l) = last {
                assert!(
                    (out.u - l).abs() <= rate_max * (1.0 + 1e-12),
                    "{label}: |Δu| = {} > {rate_max}",
                    (out.u - l).abs()
                );
            }
            last = Some(out.u);
        }
        let u = answer.map(|o| match adversary {
            Adversary::WrongSign => -o.u,
            _ => o.u,
        });
        let settled = plant.settle(&sample, Due::ThisTick(u));
        if settled.fallen {
            break;
        }
    }
    // The learned state stays usable: reset must not panic.
    control.law_mut().reset();
    answered
}

#[test]
fn every_command_of_every_protected_profile_is_within_its_limits_against_adversarial_plants() {
    let adversaries = [
        Adversary::WrongSign,
        Adversary::HugeMass,
        Adversary::StuckSensor,
        Adversary::Garbage,
    ];
    let mut runs = 0;
    for profile in ["liu", "tuned", "hil-python"] {
        for kind in [
            ControllerKind::Afsmc,
            ControllerKind::Smc,
            ControllerKind::SmcBoundary,
        ] {
            for scenario in [Scenario::Nominal, Scenario::Rig, Scenario::Encoder] {
                for rate in [0.0, 0.5] {
                    let mut config = Config::layered(Some(profile), None).unwrap();
                    config.controller.kind = kind;
                    config.controller.afsmc.u_rate_max_per_tick = rate;
                    config.apply_scenario(scenario);
                    assert!(config.law_is_protected(), "{profile}");
                    let rate_max = if rate > 0.0 { rate } else { f64::INFINITY };
                    for adversary in adversaries {
                        let answered = run(&config, adversary, rate_max);
                        assert!(answered > 0, "{profile} {kind:?} {adversary:?}");
                        runs += 1;
                    }
                }
            }
        }
    }
    assert_eq!(runs, 3 * 3 * 3 * 2 * 4);
}

#[test]
fn without_the_protections_the_same_plant_gets_commands_beyond_u_max() {
    // The witness that the test above can fail: `paper` (protections off) on the rig.
    let mut config = Config::layered(Some("paper"), None).unwrap();
    config.apply_scenario(Scenario::Rig);
    config.run.duration_s = 5.0;
    let mut plant = config.plant_tick();
    let mut control = control_tick(&config).unwrap();
    let mut beyond = 0;
    for k in 0..=plant.last_tick() {
        let sample = plant.sample();
        let answer = control.answer(k, sample.measured[0], sample.measured[1]);
        beyond += usize::from(answer.is_some_and(|o| !(o.u.abs() <= 50.0)));
        if plant
            .settle(&sample, Due::ThisTick(answer.map(|o| o.u)))
            .fallen
        {
            break;
        }
    }
    assert!(beyond > 0);
}
