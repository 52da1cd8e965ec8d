//! Benchmark: one Model Exchange derivative call (set the states, then the
//! derivatives: what an FMU's fmi2SetContinuousStates + fmi2GetDerivatives
//! cost) on a chain of N masses (default 1000: 2N states), the runtime's
//! `exchange::Exchange` against the evaluator FMUs used before it — Newton
//! with the expression pool's tree-walking `eval` and a dense LU of
//! ∂F/∂(x′, z), copied below as `linear::Dynamics` had it before the
//! Exchange replaced it.
//!
//!     cargo run --release -p vib-runtime --example me_derivatives [N] [CALLS]
//!
//! Both evaluate the same states (a different point per call, so nothing
//! is cached) in one process; each figure is the median of CALLS calls
//! (default 5 for the old evaluator, 200 for the Exchange), and the first
//! Exchange call (which factorizes) is reported on its own. The two sets
//! of derivatives are compared, so the timing is of equal answers.

use std::time::{Duration, Instant};
use vib_compiler::{reduce_model, ExprId, ReducedSystem, Sym};
use vib_runtime::linear::Mat;
use vib_runtime::Exchange;
use vib_runtime::{Compiled, Simulator};

/// The old evaluator: residuals and ∂F/∂w (w = (x′, z)) as pool
/// expressions, evaluated by walking the trees; Newton with a dense LU.
struct PoolNewton {
    sys: ReducedSystem,
    residuals: Vec<ExprId>,
    /// (row, column of w, expression)
    f_w: Vec<(usize, usize, ExprId)>,
    /// Where each symbol lives: 0 = state, 1 = state derivative, 2 = algebraic.
    where_is: rustc_hash::FxHashMap<Sym, (u8, usize)>,
    values: Vec<f64>,
    y: Vec<f64>,
    yp: Vec<f64>,
    t: f64,
}

impl PoolNewton {
    fn new(c: &Compiled) -> PoolNewton {
        let mut sys = reduce_model(&c.model, &mut Vec::new()).expect("reduces");
        let mut sim = Simulator::new(&c.model, sys.clone());
        let (values, y, yp) = sim.initial_point(&c.experiment()).expect("initializes");
        let ns = sys.states.len();
        let mut where_is = rustc_hash::FxHashMap::default();
        for (k, s) in sys.states.iter().enumerate() {
            where_is.insert(*s, (0u8, k));
            where_is.insert(s.der(), (1u8, k));
        }
        for (j, s) in sys.algebraic.iter().enumerate() {
            where_is.insert(*s, (2u8, j));
        }
        let residuals: Vec<ExprId> = sys.equations.iter().map(|e| e.residual).collect();
        let mut f_w = Vec::new();
        for (row, &r) in residuals.iter().enumerate() {
            for s in sys.pool.symbols(r) {
                let Some(&(kind, k)) = where_is.get(&s) else { continue };
                let d = sys.pool.diff(r, s);
                if sys.pool.as_const(d) == Some(0.0) {
                    continue;
                }
                match kind {
                    1 => f_w.push((row, k, d)),
                    2 => f_w.push((row, ns + k, d)),
                    _ => {}
                }
            }
        }
        PoolNewton { sys, residuals, f_w, where_is, values, y, yp, t: c.experiment().start }
    }

    fn value(&self, s: Sym) -> f64 {
        let ns = self.sys.states.len();
        match self.where_is.get(&s) {
            Some((0, k)) => self.y[*k],
            Some((1, k)) => self.yp[*k],
            Some((2, j)) => self.y[ns + j],
            _ if s.order == 0 => self.values.get(s.var.0 as usize).copied().unwrap_or(f64::NAN),
            _ => 0.0,
        }
    }

    /// Moves to (t, x) and solves for w there (as `Dynamics::set` did).
    fn set(&mut self, t: f64, x: &[f64]) {
        use faer::linalg::solvers::Solve;
        let ns = self.sys.states.len();
        self.t = t;
        self.y[..ns].copy_from_slice(x);
        let n = self.residuals.len();
        for _ in 0..50 {
            let r: Vec<f64> =
                self.residuals.iter().map(|e| self.sys.pool.eval(*e, &|s| self.value(s), self.t)).collect();
            if r.iter().fold(0.0f64, |m, v| m.max(v.abs())) < 1e-12 {
                return;
            }
            let mut j = Mat::<f64>::zeros(n, n);
            for &(row, col, e) in &self.f_w {
                j[(row, col)] += self.sys.pool.eval(e, &|s| self.value(s), self.t);
            }
            let step = j.partial_piv_lu().solve(Mat::from_fn(n, 1, |i, _| -r[i]));
            for col in 0..n {
                if col < ns {
                    self.yp[col] += step[(col, 0)];
                } else {
                    self.y[col] += step[(col, 0)];
                }
            }
        }
        panic!("the old evaluator did not converge");
    }

    fn derivatives(&self) -> &[f64] {
        &self.yp[..self.sys.states.len()]
    }
}

/// The states of call `k`: the start moved along a fixed pattern.
fn point(x0: &[f64], k: usize) -> Vec<f64> {
    x0.iter().enumerate().map(|(i, x)| x + 1e-3 * (k as f64 + 1.0) * ((i as f64) * 0.7).sin()).collect()
}

fn median(mut d: Vec<Duration>) -> Duration {
    d.sort();
    d[d.len() / 2]
}

fn main() {
    let args: Vec<usize> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    let n = args.first().copied().unwrap_or(1000);
    let exchange_calls = args.get(1).copied().unwrap_or(200);
    let old_calls = 5;
    let c = Compiled::from_source_with(
        "mass_chain.vib",
        include_str!("../../examples/mass_chain.vib"),
        &vib_compiler::Options { model: None, overrides: vec![format!("N={n}")], ..Default::default() },
    )
    .expect("compiles");
    let t = 0.05;
    let mut old = PoolNewton::new(&c);
    let mut sim = c.simulator();
    let mut ex = Exchange::new(&mut sim, &c.experiment()).expect("starts");
    let x0 = ex.states().to_vec();
    println!("chain of {n} masses: {} states, {} unknowns in Newton's system", x0.len(), old.residuals.len());

    let mut old_times = Vec::new();
    let mut worst: f64 = 0.0;
    for k in 0..old_calls {
        let x = point(&x0, k);
        let started = Instant::now();
        old.set(t, &x);
        let d_old = old.derivatives().to_vec();
        old_times.push(started.elapsed());
        ex.set_time(t).expect("time");
        ex.set_states(&x).expect("states");
        let d_new = ex.derivatives().expect("derivatives");
        let scale = d_old.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        worst = worst.max(d_old.iter().zip(d_new).map(|(a, b)| (a - b).abs() / scale).fold(0.0, f64::max));
    }

    // The Exchange again from its start, so that its first call factorizes.
    let mut ex = Exchange::new(&mut sim, &c.experiment()).expect("starts");
    let mut new_times = Vec::new();
    let mut first = Duration::ZERO;
    for k in 0..exchange_calls {
        let x = point(&x0, k);
        let started = Instant::now();
        ex.set_time(t).expect("time");
        ex.set_states(&x).expect("states");
        std::hint::black_box(ex.derivatives().expect("derivatives"));
        let took = started.elapsed();
        if k == 0 {
            first = took;
        } else {
            new_times.push(took);
        }
    }
    let (old_median, new_median) = (median(old_times), median(new_times));
    println!("old (pool eval, dense LU):  {:>12.3?} per call (median of {old_calls})", old_median);
    println!("Exchange, first call:       {:>12.3?} (evaluates and factorizes the Jacobian)", first);
    println!("Exchange, later calls:      {:>12.3?} per call (median of {})", new_median, exchange_calls - 1);
    println!(
        "ratio old / Exchange:       {:>12.0}× (later calls), {:.0}× (first call)",
        old_median.as_secs_f64() / new_median.as_secs_f64(),
        old_median.as_secs_f64() / first.as_secs_f64()
    );
    println!("largest difference of the derivatives: {worst:.1e} of the largest");
}
