//! Benchmark: the lowest modes of a chain of N masses by the dense
//! eigendecomposition of A (with the dense linearization it needs) against
//! shift-invert Arnoldi on the sparse linearized system, in one process.
//!
//!     cargo run --release -p vib-runtime --example modes_bench [N] [COUNT]
//!
//! Defaults: N = 1000 masses (2,000 states), COUNT = 20 modes. Prints the
//! time of each and checks that they agree on the COUNT lowest ω_n
//! (above N = 2000 the dense one, O(n³), is skipped).

use std::time::Instant;
use vib_runtime::linear::{linearize, linearize_sparse, modes, OperatingPoint};
use vib_runtime::modal::lowest_modes;
use vib_runtime::Compiled;

fn main() {
    let mut args = std::env::args().skip(1).map(|a| a.parse::<usize>().expect("a whole number"));
    let n = args.next().unwrap_or(1000);
    let count = args.next().unwrap_or(20);
    let opts = vib_compiler::Options { model: None, overrides: vec![format!("N={n}")] };
    let c = Compiled::from_source_with("mass_chain.vib", include_str!("../../examples/mass_chain.vib"), &opts).expect("compiles");
    let exp = c.experiment();

    // Best of three for the sparse path (the first run also pays for
    // warming up the allocator and caches).
    let (mut t_sparse, mut t_arnoldi) = (f64::INFINITY, f64::INFINITY);
    let mut sparse = Vec::new();
    for _ in 0..3 {
        let t = Instant::now();
        let lin = linearize_sparse(&c.model, &[], &[], OperatingPoint::Start, &exp).expect("linearizes");
        let t1 = Instant::now();
        sparse = lowest_modes(&lin, count).expect("modes");
        t_arnoldi = t_arnoldi.min(t1.elapsed().as_secs_f64());
        t_sparse = t_sparse.min(t.elapsed().as_secs_f64());
    }
    if n > 2000 {
        println!("N = {n} masses ({} states): the {count} lowest modes by sparse linearization + shift-invert Arnoldi in {t_sparse:.3} s, of which Arnoldi {t_arnoldi:.3} s (dense skipped above 2000 masses)", 2 * n);
        return;
    }

    let t = Instant::now();
    let lin = linearize(&c.model, &[], &[], OperatingPoint::Start, &exp).expect("linearizes");
    let dense = modes(&lin).expect("modes");
    let t_dense = t.elapsed().as_secs_f64();

    let worst = sparse.iter().zip(&dense).map(|(a, b)| ((a.omega_n - b.omega_n) / b.omega_n).abs()).fold(0.0, f64::max);
    println!("N = {n} masses ({} states), the {count} lowest modes", 2 * n);
    println!("  dense linearization + eigendecomposition of A: {t_dense:8.3} s");
    println!("  sparse linearization + shift-invert Arnoldi:   {t_sparse:8.3} s  ({:.0}× faster; Arnoldi itself {t_arnoldi:.3} s)", t_dense / t_sparse);
    println!("  largest relative difference in ω_n: {worst:.1e}");
}
