//! Benchmark: vibc's compiled Example 1 against a hand-written residual
//! passed to the same IDA with the same settings (dense solver, rtol 1e-6,
//! atol 1e-8, output every 0.01 s over 10 s, analytic Jacobian).
//!
//!     cargo run --release -p vib-runtime --example baseline [REPEAT]
//!
//! Both run alternately in one process, so the ratio is robust to the
//! machine's load; each figure is the best of REPEAT runs (default 200).

use std::time::{Duration, Instant};
use vib_runtime::ida::{Ida, Reached};
use vib_runtime::simulate::simulate;
use vib_runtime::Options;
use vib_runtime::{Experiment, Simulator};

#[path = "common/oscillator.rs"]
mod oscillator;
use oscillator::Oscillator;

fn hand_written(opts: &Options) -> (Duration, f64, vib_runtime::Stats) {
    let started = Instant::now();
    let p = Oscillator { m: 10.0, c: 100.0, k: 1000.0, f0: 100.0, w: 8.16 };
    let (x0, v0) = (0.01, 0.01);
    let a0 = (p.f0 - p.c * v0 - p.k * x0) / p.m;
    let mut ida = Ida::new(p, 0.0, &[x0, v0], &[v0, a0], opts).expect("IDA");
    ida.set_stop_time(10.0);
    let mut last = 0.0;
    for k in 1..=1000 {
        let tout = if k == 1000 { 10.0 } else { k as f64 * 0.01 };
        match ida.solve_to(tout) {
            Ok(Reached::Time(_)) => last = ida.y()[0],
            other => panic!("{other:?}"),
        }
    }
    (started.elapsed(), last, ida.stats())
}

fn main() {
    let repeat: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(200);
    let src = include_str!("../../examples/spring_mass_damper.vib");
    let c = vib_compiler::compile_bytes("spring_mass_damper.vib", src.as_bytes(), &vib_compiler::Options::default());
    let model = c.model.expect("model");
    let sys = vib_compiler::reduce_model(&model, &mut Vec::new()).expect("reduces");
    // Record what the hand-written run records: the mass's position.
    let mut exp = Experiment::of(&model);
    exp.variables = Some(vec!["mass.s".to_string()]);
    let (mut best_vibc, mut best_hand) = (Duration::MAX, Duration::MAX);
    let (mut x_vibc, mut x_hand) = (0.0, 0.0);
    let (mut stats_vibc, mut stats_hand) = Default::default();
    // Lowering (symbolic Jacobian, tape, initialization plan) happens once,
    // as compiling the hand-written residual does; each run fills in the
    // values and integrates.
    let lowering = Instant::now();
    let mut simulator = Simulator::new(&model, sys.clone());
    let lowering = lowering.elapsed();
    for _ in 0..repeat {
        let started = Instant::now();
        let r = simulator.run(&exp, &mut |_| {}).expect("simulates");
        best_vibc = best_vibc.min(started.elapsed());
        x_vibc = *r.column("mass.s").expect("mass.s").last().expect("a row");
        stats_vibc = r.stats;
        let (t, x, steps) = hand_written(&exp.solver);
        best_hand = best_hand.min(t);
        x_hand = x;
        stats_hand = steps;
    }
    println!("Example 1, 0–10 s, rtol {:e}, best of {repeat}:", exp.solver.rtol);
    println!("  vibc lowering, once per compiled model: {:.3} ms", lowering.as_secs_f64() * 1e3);
    println!(
        "  vibc (Simulator::run, in-process): {:8.3} ms, x(10) = {x_vibc:.9}, {}",
        best_vibc.as_secs_f64() * 1e3,
        describe(&stats_vibc)
    );
    println!(
        "  hand-written residual, same IDA settings:   {:8.3} ms, x(10) = {x_hand:.9}, {}",
        best_hand.as_secs_f64() * 1e3,
        describe(&stats_hand)
    );
    println!("  ratio vibc / hand-written: {:.2}", best_vibc.as_secs_f64() / best_hand.as_secs_f64());
    if std::env::var_os("VIBC_BASELINE_SETUP").is_some() {
        let mut short = exp.clone();
        short.stop = 1e-3;
        short.interval = 1e-3;
        let mut best = Duration::MAX;
        for _ in 0..repeat {
            let started = Instant::now();
            simulator.run(&short, &mut |_| {}).expect("simulates");
            best = best.min(started.elapsed());
        }
        println!("  vibc fixed cost (a run to t = 1 ms): {:.3} ms", best.as_secs_f64() * 1e3);
        let mut best = Duration::MAX;
        for _ in 0..repeat {
            let started = Instant::now();
            std::hint::black_box(simulate(&model, sys.clone(), &exp).expect("simulates"));
            best = best.min(started.elapsed());
        }
        println!("  vibc simulate() (lowering and run): {:.3} ms", best.as_secs_f64() * 1e3);
        let mut sparse_out = exp.clone();
        sparse_out.interval = 10.0;
        let mut best = Duration::MAX;
        let mut steps = 0;
        for _ in 0..repeat {
            let started = Instant::now();
            steps = simulator.run(&sparse_out, &mut |_| {}).expect("simulates").stats.steps;
            best = best.min(started.elapsed());
        }
        println!("  vibc with one output point instead of 1,001: {:.3} ms ({steps} steps)", best.as_secs_f64() * 1e3);
    }
}

fn describe(s: &vib_runtime::Stats) -> String {
    format!("{} steps, {} residual / {} Jacobian evaluations", s.steps, s.residual_evals, s.jacobian_evals)
}
