//! Benchmark: the lowest modes of a chain of N masses by the dense
//! eigendecomposition of A (with the dense linearization it needs) against
//! shift-invert Arnoldi on the sparse linearized system, in one process.
//!
//!     cargo run --release -p vib-runtime --example modes_bench [N] [COUNT] [K] [sparse]
//!
//! Defaults: N = 1000 masses (2,000 states), COUNT = 20 modes, K = 1000 N/m
//! (the chain's spring stiffness; the spectrum scales with √K); a fourth
//! argument `sparse` skips the dense comparison. Prints the
//! time of each and checks that they agree on the COUNT lowest ω_n
//! (above N = 2000 the dense one, O(n³), is skipped).

use std::time::Instant;
use vib_runtime::linear::{linearize, linearize_sparse, modes, OperatingPoint};
use vib_runtime::modal::{modes_near_counted, ModalStats};
use vib_runtime::Compiled;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let whole =
        |i: usize, default: usize| args.get(i).map(|a| a.parse::<usize>().expect("a whole number")).unwrap_or(default);
    let (n, count) = (whole(0, 1000), whole(1, 20));
    let k = args.get(2).map(|a| a.parse::<f64>().expect("a stiffness")).unwrap_or(1000.0);
    let opts = vib_compiler::Options {
        model: None,
        overrides: vec![format!("N={n}"), format!("k={k}")],
        ..Default::default()
    };
    let c = Compiled::from_source_with("mass_chain.vib", include_str!("../../examples/mass_chain.vib"), &opts)
        .expect("compiles");
    let exp = c.experiment();

    // Best of three for the sparse path (the first run also pays for
    // warming up the allocator and caches).
    let (mut t_sparse, mut t_arnoldi) = (f64::INFINITY, f64::INFINITY);
    let mut sparse = Vec::new();
    let mut stats = ModalStats::default();
    for _ in 0..3 {
        let t = Instant::now();
        let lin = linearize_sparse(&c.model, &[], &[], OperatingPoint::Start, &exp).expect("linearizes");
        let t1 = Instant::now();
        (sparse, stats) = modes_near_counted(&lin, count, 0.0).expect("modes");
        t_arnoldi = t_arnoldi.min(t1.elapsed().as_secs_f64());
        t_sparse = t_sparse.min(t.elapsed().as_secs_f64());
    }
    let work = format!("{} solves, {} restarts, at most {} basis vectors", stats.solves, stats.restarts, stats.basis);
    if n > 2000 || args.get(3).is_some_and(|a| a == "sparse") {
        println!("N = {n} masses ({} states), k = {k}: the {count} lowest modes by sparse linearization + shift-invert Krylov–Schur in {t_sparse:.3} s, of which the iteration {t_arnoldi:.3} s ({work}; dense skipped)", 2 * n);
        return;
    }

    let t = Instant::now();
    let lin = linearize(&c.model, &[], &[], OperatingPoint::Start, &exp).expect("linearizes");
    let dense = modes(&lin).expect("modes");
    let t_dense = t.elapsed().as_secs_f64();

    let worst = sparse.iter().zip(&dense).map(|(a, b)| ((a.omega_n - b.omega_n) / b.omega_n).abs()).fold(0.0, f64::max);
    println!("N = {n} masses ({} states), the {count} lowest modes", 2 * n);
    println!("  dense linearization + eigendecomposition of A: {t_dense:8.3} s");
    println!("  sparse linearization + shift-invert Krylov–Schur: {t_sparse:8.3} s  ({:.0}× faster; the iteration itself {t_arnoldi:.3} s, {work})", t_dense / t_sparse);
    println!("  largest relative difference in ω_n: {worst:.1e}");
}
