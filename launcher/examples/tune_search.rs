//! What `afsmc tune --profile paper --budget N --seed S` simulates: the runs and ticks of
//! its search, and how far each candidate's cost J lies above the best so far. The
//! README's speed section takes from it the ticks a search costs, and the room an early
//! stop of poor candidates would have.
//!
//! ```text
//! cargo run --release -p afsmc-launcher --example tune_search -- [BUDGET [SEED]]
//! ```
//!
//! BUDGET defaults to 400 and SEED to 1; the search is the tuner's own, on its default
//! scenarios and parameters, in process, one run per thread as `afsmc tune` runs it.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use afsmc_config::{Config, Mode, Scenario};
use afsmc_launcher::tune::{self, Evaluator, Parameter, TuneOptions};

/// Counts of evaluations by how far their J lies above the best before them.
#[derive(Default)]
struct Above {
    within_5_percent: usize,
    to_20_percent: usize,
    to_twice: usize,
    beyond: usize,
}

impl Above {
    fn add(&mut self, ratio: f64) {
        if ratio <= 1.05 {
            self.within_5_percent += 1;
        } else if ratio <= 1.2 {
            self.to_20_percent += 1;
        } else if ratio <= 2.0 {
            self.to_twice += 1;
        } else {
            self.beyond += 1;
        }
    }
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let budget: usize = args.next().map_or(Ok(400), |a| a.parse())?;
    let seed: u64 = args.next().map_or(Ok(1), |a| a.parse())?;
    let mut base = Config::layered(Some("paper"), None)?;
    base.run.mode = Mode::Inprocess;
    // Ticks k = 0 … periods: a whole run's rows.
    let periods = afsmc_common::time::tick_count(base.run.duration_s, base.timing.period_ns);
    // `afsmc tune`'s defaults: --scenarios nominal,sine,step,heavy,noisy, --params
    // k1,r1,r2,r3, --step 2.
    let options = TuneOptions {
        base,
        scenarios: vec![
            Scenario::Nominal,
            Scenario::Sine,
            Scenario::Step,
            Scenario::Heavy,
            Scenario::Noisy,
        ],
        parameters: Parameter::GAINS.to_vec(),
        budget,
        seed,
        step_decades: 2.0,
        threads: 0,
        stop: Arc::new(AtomicBool::new(false)),
        evaluator: Evaluator::InProcess,
    };
    let (mut runs, mut cut_short, mut ticks) = (0u64, 0u64, 0.0f64);
    let (mut exploring, mut refining) = (Above::default(), Above::default());
    let mut best = f64::INFINITY;
    let mut progress = |p: &tune::Progress| {
        for score in &p.current.scores {
            runs += 1;
            if score.diverged.is_some() {
                cut_short += 1;
            }
            let completed = score.completed;
            ticks += (completed * periods as f64).round() + 1.0;
        }
        if p.evaluation > 1 {
            let phase = if p.exploring {
                &mut exploring
            } else {
                &mut refining
            };
            phase.add(p.current.cost / best);
        }
        best = best.min(p.current.cost);
    };
    let result = tune::tune(&options, &mut progress)?;
    println!(
        "afsmc tune --profile paper --budget {budget} --seed {seed}: {} evaluations, {} Nelder–Mead runs, best J {:.4e}",
        result.evaluations.len(),
        result.runs,
        result.best.cost
    );
    println!(
        "{runs} runs of {} ticks; {cut_short} cut short by the safety envelope; {:.2} M ticks simulated",
        periods + 1,
        ticks / 1e6
    );
    println!("J over the best before it:   ≤ 1.05   ≤ 1.2    ≤ 2     > 2");
    for (name, a) in [("exploring", &exploring), ("refining", &refining)] {
        println!(
            "  {name:<26} {:>6} {:>7} {:>6} {:>7}",
            a.within_5_percent, a.to_20_percent, a.to_twice, a.beyond
        );
    }
    Ok(())
}
