//! The speed limit of a whole `vibc run` of Example 1: a hand-written
//! residual and Jacobian of the spring-mass-damper, integrated by the same
//! IDA with vibc's default options (rtol 1e-6, atol 1e-8) from 0 to 10 s,
//! writing `time,mass.s,mass.v` every 0.01 s to a CSV file with vibc's own
//! CSV writer and number formatter — what
//! `vibc run examples/spring_mass_damper.vib --vars mass.s,mass.v --no-plot`
//! does, without compiling anything. `bench/fixed_cost.sh` times the two
//! processes alternately.
//!
//!     cargo build --release -p vib-runtime --example baseline_process
//!     target/release/examples/baseline_process out.csv

use std::io::Write;
use vib_runtime::ida::{Ida, Reached};
use vib_runtime::{Options, Results};

#[path = "common/oscillator.rs"]
mod oscillator;
use oscillator::Oscillator;

fn main() -> std::io::Result<()> {
    let path = std::env::args().nth(1).unwrap_or_else(|| "baseline.csv".into());
    let p = Oscillator { m: 10.0, c: 100.0, k: 1000.0, f0: 100.0, w: 8.16 };
    let (x0, v0) = (0.01, 0.01);
    let a0 = (p.f0 - p.c * v0 - p.k * x0) / p.m;
    let mut ida = Ida::new(p, 0.0, &[x0, v0], &[v0, a0], &Options::default()).expect("IDA starts");
    ida.set_stop_time(10.0);
    let mut out = std::io::BufWriter::new(std::fs::File::create(&path)?);
    let mut line = String::new();
    Results::write_csv_header(&["mass.s".to_string(), "mass.v".to_string()], &mut out)?;
    Results::write_csv_row(0.0, [x0, v0].into_iter(), &mut line, &mut out)?;
    for k in 1..=1000 {
        let tout = if k == 1000 { 10.0 } else { k as f64 * 0.01 };
        match ida.solve_to(tout) {
            Ok(Reached::Time(t)) => Results::write_csv_row(t, ida.y().iter().copied(), &mut line, &mut out)?,
            other => panic!("IDA stopped: {other:?}"),
        }
    }
    out.flush()
}
