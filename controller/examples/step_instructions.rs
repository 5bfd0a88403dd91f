//! Instructions per AFSMC step and per ξ evaluation, counted by callgrind: a measure that
//! does not move with the machine's load, unlike the wall-clock figures of `cargo bench`.
//!
//! ```text
//! cargo build --release -p afsmc-controller --example step_instructions
//! valgrind --tool=callgrind --toggle-collect='*measured*' --callgrind-out-file=/tmp/cg.out \
//!     target/release/examples/step_instructions liu 20000
//! callgrind_annotate /tmp/cg.out | head -30
//! ```
//!
//! The first argument says what is timed: `liu` (the profile as shipped, projection and
//! saturation on), `liu-unprotected` (the same without them), `paper`, `xi` (the liu ξ
//! basis alone) or `phi` (the liu φ basis alone); the second how many steps (default
//! 20,000). The law steps along the states of a 20 s in-process run of its profile, as the
//! benchmark `afsmc_step` does. The instructions counted, divided by the steps, are the
//! instructions of one step; the program prints that quotient's denominator and a
//! checksum of the outputs.

// Set-up failures here are bugs in the built-in profiles: panicking is the report.
#![allow(clippy::expect_used)]

use std::hint::black_box;
use std::sync::atomic::AtomicBool;

use afsmc_common::fuzzy::{Basis, FuzzyBasis, Normalisation};
use afsmc_config::{Config, ControllerKind};
use afsmc_controller::{Afsmc, Controller, Observation};
use afsmc_model::{closed_loop, LoopEnd};

fn trajectory(config: &Config) -> Vec<Observation> {
    let mut control = afsmc_controller::control_tick(config).expect("builds");
    let mut plant = config.plant_tick();
    let mut observations = Vec::new();
    let end = closed_loop(
        &mut plant,
        &mut control,
        &AtomicBool::new(false),
        |s, _, _| observations.push(Observation::angle(s.k, s.t, s.x[0], s.x[1])),
    );
    assert_eq!(end, LoopEnd::Completed, "the pendulum fell");
    observations
}

/// The counted part: `steps` steps of the law along the trajectory.
#[inline(never)]
fn measured_steps(law: &mut Afsmc, observations: &[Observation], steps: usize) -> f64 {
    let mut sum = 0.0;
    for i in 0..steps {
        sum += law.step(black_box(&observations[i % observations.len()])).u;
    }
    sum
}

/// The counted part: `steps` evaluations of a basis at `inputs`.
#[inline(never)]
fn measured_basis(
    basis: &FuzzyBasis,
    inputs: &[[f64; 2]],
    normalisation: Normalisation,
    steps: usize,
) -> f64 {
    let mut out = Basis::zeros();
    let mut sum = 0.0;
    for i in 0..steps {
        basis.evaluate(
            black_box(&inputs[i % inputs.len()]),
            normalisation,
            &mut out,
        );
        sum += black_box(&out)[0];
    }
    sum
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let what = args.first().map_or("liu", String::as_str);
    let steps: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(20_000);
    let profile = if what == "paper" { "paper" } else { "liu" };
    let mut config = Config::layered(Some(profile), None).expect("built-in profile");
    config.validate().expect("built-in profile validates");
    config.controller.kind = ControllerKind::Afsmc;
    let observations = trajectory(&config);
    if what == "liu-unprotected" {
        config.controller.afsmc.projection = false;
        config.controller.afsmc.saturation = false;
    }
    let offset = Normalisation::Offset(config.controller.afsmc.offset);
    let sum = match what {
        "xi" => {
            let basis = FuzzyBasis::compile(&config.fuzzy.state_basis, 2).expect("compiles");
            let x: Vec<[f64; 2]> = observations.iter().map(|o| [o.x1, o.x2]).collect();
            measured_basis(&basis, &x, offset, steps)
        }
        "phi" => {
            let basis = FuzzyBasis::compile(&config.fuzzy.switching_basis, 1).expect("compiles");
            let (k1, reference) = (config.controller.k1, config.reference);
            let s: Vec<[f64; 2]> = observations
                .iter()
                .map(|o| {
                    let r = reference.at(o.t);
                    [-(k1 * (r.xd - o.x1) + (r.xd_dot - o.x2)), 0.0]
                })
                .collect();
            measured_basis(&basis, &s, offset, steps)
        }
        "liu" | "liu-unprotected" | "paper" => {
            let mut law = Afsmc::new(&config).expect("builds");
            measured_steps(&mut law, &observations, steps)
        }
        other => {
            eprintln!("unknown {other:?}: liu, liu-unprotected, paper, xi or phi");
            std::process::exit(2);
        }
    };
    println!("{what}: {steps} steps, checksum {sum:e}");
}
