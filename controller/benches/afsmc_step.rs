//! One control step of each law on a moving, realistic state.
//!
//! The observations are precomputed along the closed-loop trajectory of a 20 s in-process
//! run of the same profile, and the benchmark cycles through them, so neither the state
//! nor the reference is constant (nothing can be folded) and θ adapts as it does in a
//! run. When the cycle wraps, the law is reset to its state at t = 0, so θ never drifts
//! over the millions of iterations criterion takes.
//!
//! `afsmc_parts` times the pieces of one AFSMC step on the same states, to say where
//! the step's time goes; `fuzzy_basis_xi_25_offset` takes the fast path of a Gaussian
//! grid, `fuzzy_basis_xi_25_offset_general` the general path on the same rule base.

// Set-up failures here are bugs in the built-in profiles: panicking is the report.
#![allow(clippy::expect_used)]

use std::sync::atomic::AtomicBool;

use afsmc_common::fuzzy::{Basis, FuzzyBasis, Normalisation};
use afsmc_config::Config;
use afsmc_config::ControllerKind;
use afsmc_controller::{Afsmc, Controller, Observation, Smc};
use afsmc_model::{closed_loop, LoopEnd};
use criterion::{black_box, criterion_group, criterion_main, Criterion};

/// The observations of a 20 s in-process AFSMC run of `profile` (the controller's view:
/// no sensor noise in these profiles, so measured = true state).
fn trajectory(profile: &str) -> (Config, Vec<Observation>) {
    let mut config = Config::layered(Some(profile), None).expect("built-in profile");
    config.validate().expect("built-in profile validates");
    config.controller.kind = ControllerKind::Afsmc;
    let mut control = afsmc_controller::control_tick(&config).expect("builds");
    let mut plant = config.plant_tick();
    let mut observations = Vec::new();
    let end = closed_loop(
        &mut plant,
        &mut control,
        &AtomicBool::new(false),
        |s, _, _| observations.push(Observation::angle(s.k, s.t, s.x[0], s.x[1])),
    );
    assert_eq!(end, LoopEnd::Completed, "{profile}: the pendulum fell");
    (config, observations)
}

/// Benchmarks `law.step` over `observations` in a cycle, resetting the law at each wrap.
fn bench_cycle<C: Controller + Clone>(
    c: &mut Criterion,
    name: &str,
    law: C,
    observations: &[Observation],
) {
    let initial = law.clone();
    let mut law = law;
    let mut i = 0;
    c.bench_function(name, |b| {
        b.iter(|| {
            if i == observations.len() {
                i = 0;
                law = initial.clone();
            }
            let out = law.step(black_box(&observations[i]));
            i += 1;
            black_box(out)
        })
    });
}

fn steps(c: &mut Criterion) {
    let (liu, liu_obs) = trajectory("liu");
    bench_cycle(
        c,
        "afsmc_step/liu",
        Afsmc::new(&liu).expect("builds"),
        &liu_obs,
    );

    let (paper, paper_obs) = trajectory("paper");
    bench_cycle(
        c,
        "afsmc_step/paper",
        Afsmc::new(&paper).expect("builds"),
        &paper_obs,
    );

    // The liu profile has projection and saturation on (as every profile but `paper`):
    // `liu_protected` is the profile as shipped, the same law as `afsmc_step/liu`, and
    // `liu_unprotected` the same without them, which says what protection costs.
    bench_cycle(
        c,
        "afsmc_step/liu_protected",
        Afsmc::new(&liu).expect("builds"),
        &liu_obs,
    );
    let mut unprotected = liu.clone();
    unprotected.controller.afsmc.projection = false;
    unprotected.controller.afsmc.saturation = false;
    bench_cycle(
        c,
        "afsmc_step/liu_unprotected",
        Afsmc::new(&unprotected).expect("builds"),
        &liu_obs,
    );

    bench_cycle(c, "smc_step/liu_sgn", Smc::new(&liu, false), &liu_obs);
    bench_cycle(c, "smc_step/liu_boundary", Smc::new(&liu, true), &liu_obs);
}

/// The pieces of one AFSMC step, on the liu trajectory.
fn parts(c: &mut Criterion) {
    let (liu, obs) = trajectory("liu");
    let xi_basis = FuzzyBasis::compile(&liu.fuzzy.state_basis, 2).expect("compiles");
    let phi_basis = FuzzyBasis::compile(&liu.fuzzy.switching_basis, 1).expect("compiles");
    let offset = Normalisation::Offset(liu.controller.afsmc.offset);
    let k1 = liu.controller.k1;
    let reference = liu.reference;
    let surfaces: Vec<f64> = obs
        .iter()
        .map(|o| {
            let r = reference.at(o.t);
            -(k1 * (r.xd - o.x1) + (r.xd_dot - o.x2))
        })
        .collect();

    let mut group = c.benchmark_group("afsmc_parts");
    let mut i = 0;
    group.bench_function("reference_at", |b| {
        b.iter(|| {
            i = (i + 1) % obs.len();
            black_box(reference.at(black_box(obs[i].t)))
        })
    });
    let mut out = Basis::zeros();
    group.bench_function("fuzzy_basis_xi_25_offset", |b| {
        b.iter(|| {
            i = (i + 1) % obs.len();
            let x = [obs[i].x1, obs[i].x2];
            black_box(xi_basis.evaluate(black_box(&x), offset, &mut out));
            black_box(&out);
        })
    });
    // The same ξ by the general path (what every rule base took before the fast path).
    group.bench_function("fuzzy_basis_xi_25_offset_general", |b| {
        b.iter(|| {
            i = (i + 1) % obs.len();
            let x = [obs[i].x1, obs[i].x2];
            black_box(xi_basis.evaluate_general(black_box(&x), offset, &mut out));
            black_box(&out);
        })
    });
    group.bench_function("fuzzy_basis_xi_25_exact", |b| {
        b.iter(|| {
            i = (i + 1) % obs.len();
            let x = [obs[i].x1, obs[i].x2];
            black_box(xi_basis.evaluate(black_box(&x), Normalisation::Exact, &mut out));
            black_box(&out);
        })
    });
    group.bench_function("switching_basis_phi_3_offset", |b| {
        b.iter(|| {
            i = (i + 1) % surfaces.len();
            let x = [surfaces[i], 0.0];
            black_box(phi_basis.evaluate(black_box(&x), offset, &mut out));
            black_box(&out);
        })
    });
    // Dot products and axpy updates over the full fixed capacity (49), as the law does.
    let theta = Basis::from_element(0.1);
    let mut xi = Basis::zeros();
    xi_basis.evaluate(&[obs[100].x1, obs[100].x2], offset, &mut xi);
    group.bench_function("theta_dot_xi_49", |b| {
        b.iter(|| black_box(black_box(&theta).dot(black_box(&xi))))
    });
    let mut theta_mut = theta;
    group.bench_function("theta_axpy_xi_49", |b| {
        b.iter(|| {
            theta_mut.axpy(black_box(1e-9), black_box(&xi), 1.0);
            black_box(&theta_mut);
        })
    });
    group.finish();
}

criterion_group!(benches, steps, parts);
criterion_main!(benches);
