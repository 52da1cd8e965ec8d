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
use vib_runtime::ida::{DaeProblem, Ida, Reached};
use vib_runtime::{Options, Results};

/// m x'' + c x' + k x = F0 cos(ω t) as y = [x, v] (seed Example 1).
struct Oscillator {
    m: f64,
    c: f64,
    k: f64,
    f0: f64,
    w: f64,
}

impl DaeProblem for Oscillator {
    fn size(&self) -> usize {
        2
    }
    fn differential(&self) -> Vec<bool> {
        vec![true, true]
    }
    fn residual(&mut self, t: f64, y: &[f64], yp: &[f64], r: &mut [f64]) -> bool {
        r[0] = y[1] - yp[0];
        r[1] = (self.f0 * (self.w * t).cos() - self.c * y[1] - self.k * y[0]) / self.m - yp[1];
        true
    }
    fn jacobian(&mut self, _t: f64, cj: f64, _y: &[f64], _yp: &[f64], out: &mut dyn FnMut(usize, usize, f64)) {
        out(0, 0, -cj);
        out(0, 1, 1.0);
        out(1, 0, -self.k / self.m);
        out(1, 1, -self.c / self.m - cj);
    }
}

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
