//! Embedding the vibc runtime in a Rust program, without the command line:
//! compile the seed's Example 1 once, then simulate it for several spring
//! stiffnesses with one lowered `Simulator`, and compare the steady-state
//! amplitude with the closed form F0/√((k − mω²)² + (cω)²).
//!
//!     cargo run --release --example embed

use vib_runtime::Compiled;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let source = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/spring_mass_damper.vib"))?;
    let compiled = Compiled::from_source("spring_mass_damper.vib", &source)?;
    let k = compiled.parameter("springDamper.c")?;
    let mut simulator = compiled.simulator();
    let (m, c, f0, w) = (10.0, 100.0, 100.0, 8.16);
    println!("{:>8} {:>14} {:>14}", "k [N/m]", "simulated [m]", "closed form [m]");
    for stiffness in [500.0, 666.0, 1000.0, 2000.0] {
        let mut experiment = compiled.experiment();
        experiment.parameters = vec![(k, stiffness)];
        experiment.variables = Some(vec!["mass.s".into()]);
        let results = simulator.run(&experiment, &mut |_| {})?;
        let s = results.column("mass.s").unwrap_or_default();
        // The transient (time constant 2m/c = 0.2 s) is gone after 5 s.
        let amplitude =
            results.times.iter().zip(&s).filter(|(t, _)| **t >= 5.0).map(|(_, x)| x.abs()).fold(0.0, f64::max);
        let exact = f0 / ((stiffness - m * w * w).powi(2) + (c * w).powi(2)).sqrt();
        println!("{stiffness:>8} {amplitude:>14.6} {exact:>14.6}");
    }
    Ok(())
}
