//! Benchmark: what solving the algebraic part at every output time costs
//! (`Options::consistent_outputs`, the default) against IDA's plain
//! interpolation, on Example 1 (1,001 output points, recording `mass.s`)
//! and on the 1,000-mass chain (501 output points, every variable).
//!
//!     cargo run --release -p vib-runtime --example consistent_outputs [REPEAT]
//!
//! The two settings run alternately in one process, best of REPEAT
//! (default 50; 5 for the chain).

use std::time::{Duration, Instant};
use vib_runtime::{Experiment, Simulator};

fn best_of(repeat: usize, simulator: &mut Simulator, exp: &Experiment) -> (Duration, Duration, usize) {
    let (mut on, mut off) = (Duration::MAX, Duration::MAX);
    let mut steps = 0;
    let mut interpolated = exp.clone();
    interpolated.solver.consistent_outputs = false;
    for _ in 0..repeat {
        let t = Instant::now();
        let r = simulator.run(exp, &mut |_| {}).expect("simulates");
        on = on.min(t.elapsed());
        steps = r.stats.steps as usize;
        let t = Instant::now();
        simulator.run(&interpolated, &mut |_| {}).expect("simulates");
        off = off.min(t.elapsed());
    }
    (on, off, steps)
}

fn report(name: &str, (on, off, steps): (Duration, Duration, usize)) {
    println!(
        "{name}: consistent {:.3} ms, interpolated {:.3} ms, ratio {:.2} ({steps} steps)",
        on.as_secs_f64() * 1e3,
        off.as_secs_f64() * 1e3,
        on.as_secs_f64() / off.as_secs_f64()
    );
}

fn main() {
    let repeat: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(50);
    let example1 = vib_runtime::Compiled::from_source("smd.vib", include_str!("../../examples/spring_mass_damper.vib"))
        .expect("compiles");
    let mut exp = example1.experiment();
    exp.variables = Some(vec!["mass.s".into()]);
    report("Example 1, 1,001 points, mass.s", best_of(repeat, &mut example1.simulator(), &exp));
    let exp = example1.experiment();
    report("Example 1, 1,001 points, all 20 variables", best_of(repeat, &mut example1.simulator(), &exp));
    let opts = vib_compiler::Options { model: None, overrides: vec!["N=1000".into()], ..Default::default() };
    let chain =
        vib_runtime::Compiled::from_source_with("chain.vib", include_str!("../../examples/mass_chain.vib"), &opts)
            .expect("compiles");
    let exp = chain.experiment();
    report(
        "1,000-mass chain, 501 points, all 13,000 variables",
        best_of(repeat.div_ceil(10).max(3), &mut chain.simulator(), &exp),
    );
    let mut exp = chain.experiment();
    exp.variables = Some(vec!["m[1000].s".into()]);
    report(
        "1,000-mass chain, 501 points, m[1000].s",
        best_of(repeat.div_ceil(10).max(3), &mut chain.simulator(), &exp),
    );
}
