//! The sweep's tests.
//!
//! In: the example models and small models written here. Out: grids,
//! metrics and tables checked against closed forms derived in each test
//! and against the requests that must be refused. Must not: take expected
//! values from the code under test.

use super::*;
use crate::Compiled;
use vib_compiler::Variability;

const EXAMPLE1: &str = include_str!("../../../examples/spring_mass_damper.vib");

fn example1() -> Compiled {
    Compiled::from_source("spring_mass_damper.vib", EXAMPLE1).expect("Example 1 compiles")
}

/// The steady-state amplitude of m x'' + c x' + k x = F0 cos(ω t),
/// derived here: with x = X cos(ω t − θ), the complex amplitude is
/// F0 / (k − m ω² + i c ω), so X = F0 / √((k − m ω²)² + (c ω)²).
fn closed_form_amplitude(m: f64, c: f64, k: f64, f0: f64, w: f64) -> f64 {
    f0 / ((k - m * w * w).powi(2) + (c * w).powi(2)).sqrt()
}

/// A structural parameter (the array size n) swept with a run-time one
/// (k): each n is compiled once, and x_i' = −k i x_i, x_i(0) = 1 gives
/// final(total) = Σ_{i=1..n} e^(−k i T), derived here. A value the
/// compiler refuses (n = −1) is that row's error, and the sweep goes on.
#[test]
fn structural_parameters_are_swept_by_compiling_again() {
    let src = r#"model P
  parameter Integer n = 1;
  parameter Real k = 1;
  Real x[n](each start = 1, each fixed = true);
  Real total = sum(x);
equation
  for i in 1:n loop
    der(x[i]) = -k*i*x[i];
  end for;
  annotation(experiment(StopTime = 0.5, Tolerance = 1e-9));
end P;
"#;
    let compiled = Compiled::from_source("p.vib", src).unwrap();
    let compiles = std::sync::atomic::AtomicUsize::new(0);
    let recompile = |overrides: &[String]| {
        compiles.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        Compiled::from_source_with(
            "p.vib",
            src,
            &vib_compiler::Options { model: None, overrides: overrides.to_vec(), ..Default::default() },
        )
    };
    let grid = Grid::parse(&["n=1,2,3,-1".to_string(), "k=1,2".to_string()]).unwrap();
    let sweep = Sweep::with_recompile(
        &compiled,
        compiled.experiment(),
        grid,
        vec![Metric::parse("final(total)").unwrap()],
        &recompile,
    )
    .unwrap();
    let table = sweep.run(&|| {});
    assert_eq!(compiles.load(std::sync::atomic::Ordering::SeqCst), 4, "once per value of n");
    for row in &table.rows {
        let (n, k) = (row.parameters[0], row.parameters[1]);
        if n < 0.0 {
            assert!(row.error.as_deref().is_some_and(|e| e.contains("compiling with n=-1")), "{:?}", row.error);
            continue;
        }
        let exact: f64 = (1..=n as usize).map(|i| (-k * i as f64 * 0.5).exp()).sum();
        assert!(row.error.is_none(), "{:?}", row.error);
        assert!((row.metrics[0] - exact).abs() < 1e-7, "n = {n}, k = {k}: {} against {exact}", row.metrics[0]);
    }
    // Without a way to compile again, a structural parameter is refused.
    let grid = Grid::parse(&["n=1,2".to_string()]).unwrap();
    let refused = Sweep::new(&compiled, compiled.experiment(), grid, vec![Metric::parse("final(total)").unwrap()])
        .err()
        .unwrap()
        .to_string();
    assert!(refused.contains("structural"), "{refused}");
}

#[test]
fn sweep_example1_amplitude_matches_the_closed_form() {
    let compiled = example1();
    let mut exp = compiled.experiment();
    exp.solver.rtol = 1e-8;
    exp.solver.atol = 1e-10;
    // Drive frequencies in Hz, below, at and above resonance (ω_n = 10 rad/s = 1.59 Hz).
    let freqs = [0.5, 1.0, 10.0 / (2.0 * std::f64::consts::PI), 2.0, 3.0];
    let list = freqs.iter().map(|f| f.to_string()).collect::<Vec<_>>().join(",");
    let grid = Grid::parse(&[format!("source.f={list}")]).unwrap();
    let metrics = vec![Metric::parse("amplitude(mass.s, 3)").unwrap(), Metric::parse("max(abs(mass.s), 3)").unwrap()];
    let sweep = Sweep::new(&compiled, exp, grid, metrics).unwrap();
    let table = sweep.run(&|| {});
    assert_eq!(table.parameters, ["source.f"]);
    assert_eq!(table.metrics, ["amplitude(mass.s, 3)", "max(abs(mass.s), 3)"]);
    assert_eq!(table.rows.len(), freqs.len());
    for (row, f) in table.rows.iter().zip(freqs) {
        assert_eq!(row.parameters, [f]);
        assert!(row.error.is_none(), "{:?}", row.error);
        let x = closed_form_amplitude(10.0, 100.0, 1000.0, 100.0, 2.0 * std::f64::consts::PI * f);
        // The transient decays as e^(−ζ ω_n t) = e^(−5 t): gone by t = 7.
        for (k, got) in row.metrics.iter().enumerate() {
            let rel = (got - x).abs() / x;
            assert!(rel < 2e-6, "f = {f} Hz, metric {k}: {got} against X = {x} (relative error {rel:e})");
        }
    }
    // At ω = 8.16 rad/s, the seed's steady-state amplitude 0.1134089965 m.
    assert!((closed_form_amplitude(10.0, 100.0, 1000.0, 100.0, 8.16) - 0.1134089965).abs() < 1e-9);
}

/// The seed's Example 2 (spring pendulum) driven gently: the swept
/// steady-state amplitude of the nonlinear multibody model against the
/// small-angle closed form, and its peak at ω_n √(1 − 2ζ²).
#[test]
fn sweep_example2_resonance_of_the_spring_pendulum() {
    let compiled =
        Compiled::from_source("spring_pendulum.vib", include_str!("../../../examples/spring_pendulum.vib")).unwrap();
    let mut exp = compiled.experiment();
    exp.stop = 25.0;
    exp.interval = 0.01;
    // M(t) = M0 cos(ω t) with M0 = 0.1 N·m: about 1° of swing, where
    // sin θ ≈ θ to 5·10⁻⁵.
    let m0 = 0.1;
    exp.parameters.push((compiled.parameter("source.amplitude").unwrap(), m0));
    // Small angles, derived here: the point mass m at l, the
    // spring-damper (k, c) horizontal at l/2, gravity:
    // m l² θ'' + c (l/2)² θ' + (k (l/2)² + m g l) θ = M0 cos ω t.
    let (m, l, k, c, g) = (2.0f64, 0.5f64, 20.0f64, 20.0f64, 9.80665f64);
    let inertia = m * l * l;
    let damping = c * l * l / 4.0;
    let stiffness = k * l * l / 4.0 + m * g * l;
    let amplitude = |w: f64| m0 / ((stiffness - inertia * w * w).powi(2) + (damping * w).powi(2)).sqrt();
    let wn = (stiffness / inertia).sqrt();
    let zeta = damping / (2.0 * (stiffness * inertia).sqrt());
    let w_peak = wn * (1.0 - 2.0 * zeta * zeta).sqrt();
    assert!((w_peak - 4.358).abs() < 2e-3, "the README's 4.358 rad/s: {w_peak}");
    // ω from 3.6 to 5.2 rad/s in steps of 0.1, as drive frequencies in Hz.
    let omegas: Vec<f64> = (0..17).map(|i| 3.6 + 0.1 * i as f64).collect();
    let list = omegas.iter().map(|w| (w / (2.0 * std::f64::consts::PI)).to_string()).collect::<Vec<_>>().join(",");
    let grid = Grid::parse(&[format!("source.f={list}")]).unwrap();
    // The transient decays as e^(−ζ ω_n t) = e^(−1.25 t): gone by t = 20.
    let sweep = Sweep::new(&compiled, exp, grid, vec![Metric::parse("amplitude(revolute.phi, 5)").unwrap()]).unwrap();
    let table = sweep.run(&|| {});
    let got: Vec<f64> = table.rows.iter().map(|r| r.metrics[0]).collect();
    for (w, x) in omegas.iter().zip(&got) {
        let rel = (x - amplitude(*w)).abs() / amplitude(*w);
        assert!(rel < 1e-3, "ω = {w}: amplitude {x} against the small-angle {} (relative {rel:e})", amplitude(*w));
    }
    // The resonance from the sweep: the parabola through the largest
    // amplitude and its neighbours.
    let top = (1..got.len() - 1).max_by(|a, b| got[*a].total_cmp(&got[*b])).unwrap();
    let (y0, y1, y2) = (got[top - 1], got[top], got[top + 1]);
    let w_sweep = omegas[top] + 0.1 * 0.5 * (y0 - y2) / (y0 - 2.0 * y1 + y2);
    assert!((w_sweep - w_peak).abs() < 2e-3, "the swept resonance at {w_sweep} rad/s, the closed form's at {w_peak}");
}

#[test]
fn sweep_parallel_equals_sequential_and_keeps_grid_order() {
    let compiled = example1();
    let grid = Grid::parse(&["source.f=0.2:2.8:7", "springDamper.d=50,100"]).unwrap();
    let metrics = [
        "max(mass.s)",
        "argmax(mass.s)",
        "min(mass.v)",
        "argmin(mass.v)",
        "mean(mass.s)",
        "rms(mass.s, 2)",
        "final(mass.v)",
    ];
    let metrics: Vec<Metric> = metrics.iter().map(|m| Metric::parse(m).unwrap()).collect();
    let sweep = Sweep::new(&compiled, compiled.experiment(), grid.clone(), metrics).unwrap();
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let two = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let count = std::sync::atomic::AtomicUsize::new(0);
    let progress = || {
        count.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    };
    let a = one.install(|| sweep.run(&progress));
    let b = two.install(|| sweep.run(&progress));
    let c = sweep.run_sequential();
    assert_eq!(count.load(std::sync::atomic::Ordering::Relaxed), 28, "progress after every run");
    let bits = |t: &Table| {
        t.rows.iter().map(|r| r.metrics.iter().map(|x| x.to_bits()).collect::<Vec<_>>()).collect::<Vec<_>>()
    };
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(bits(&a), bits(&c));
    // Grid order: the first parameter varies slowest.
    for (i, r) in b.rows.iter().enumerate() {
        let f = 0.2 + (2.8 - 0.2) * (i / 2) as f64 / 6.0;
        assert!(
            (r.parameters[0] - f).abs() < 1e-12 && r.parameters[1] == [50.0, 100.0][i % 2],
            "row {i}: {:?}",
            r.parameters
        );
        assert!(r.error.is_none() && r.metrics.iter().all(|x| x.is_finite()));
    }
    // Less damping, more motion, at every frequency.
    for pair in b.rows.chunks(2) {
        assert!(pair[0].metrics[0] > pair[1].metrics[0]);
    }
}

#[test]
fn sweep_grid_parsing() {
    let p = Parameter::parse("source.f=0.1:3:30").unwrap();
    assert_eq!(p.name, "source.f");
    assert_eq!(p.values.len(), 30);
    assert_eq!((p.values[0], p.values[29]), (0.1, 3.0));
    assert!((p.values[1] - 0.2).abs() < 1e-12);
    let p = Parameter::parse("f=0.1:3:59").unwrap();
    assert_eq!((p.values[21], p.values[21].to_string()), (1.15, "1.15".to_string()));
    assert!(p.values.windows(2).all(|w| (w[1] - w[0] - 0.05).abs() < 1e-14));
    assert_eq!(Parameter::parse("k = 1, 2.5 ,-3e2").unwrap().values, [1.0, 2.5, -300.0]);
    assert_eq!(Parameter::parse("k=4").unwrap().values, [4.0]);
    assert_eq!(Parameter::parse("sd[3].c=1,2").unwrap().name, "sd[3].c");
    assert_eq!(Parameter::parse("k=2:5:1").unwrap().values, [2.0]);
    assert_eq!(Parameter::parse("k=3:1:3").unwrap().values, [3.0, 2.0, 1.0]);
    assert_eq!(Parameter::parse("w=1:1000:4:log").unwrap().values, [1.0, 10.0, 100.0, 1000.0]);
    assert_eq!(
        Parameter::parse("w=0.1:10:5: log ").unwrap().values,
        [0.1, 0.316227766016838, 1.0, 3.16227766016838, 10.0]
    );
    assert_eq!(Parameter::parse("w=1:2:3:lin").unwrap().values, [1.0, 1.5, 2.0]);
    for (bad, says) in [
        ("k", "no `=`"),
        ("=1:2:3", "not a parameter name"),
        ("k=", "no values"),
        ("k=1:2", "three parts"),
        ("k=1:2:3:4", "neither `log` nor `lin`"),
        ("k=1:2:3:log:5", "three parts"),
        ("k=0:2:3:log", "positive START and STOP"),
        ("k=-1:-2:3:log", "positive START and STOP"),
        ("k=1:2:0", "at least 1"),
        ("k=1:2:x", "whole number"),
        ("k=1:2:2.5", "whole number"),
        ("k=a:2:3", "start `a`"),
        ("k=1:inf:3", "stop `inf`"),
        ("k=1,,2", "value ``"),
        ("k=1,NaN", "value `NaN`"),
        ("2k=1", "not a parameter name"),
    ] {
        let e = Parameter::parse(bad).unwrap_err().to_string();
        assert!(e.contains(says) && e.contains("NAME=START:STOP:COUNT"), "{bad}: {e}");
    }
    let g = Grid::parse(&["a=1:3:3", "b=10,20"]).unwrap();
    assert_eq!(g.len(), 6);
    let points: Vec<Vec<f64>> = (0..6).map(|i| g.point(i)).collect();
    assert_eq!(points, [[1.0, 10.0], [1.0, 20.0], [2.0, 10.0], [2.0, 20.0], [3.0, 10.0], [3.0, 20.0]]);
    assert!(Grid::parse(&["a=1", "a=2"]).unwrap_err().to_string().contains("twice"));
    assert!(Grid::new(vec![Parameter { name: "a".into(), values: vec![] }])
        .unwrap_err()
        .to_string()
        .contains("no values"));
    assert!(Grid::parse::<&str>(&[]).unwrap_err().to_string().contains("at least one"));
    assert!(Grid::parse(&["a=0:1:10000", "b=0:1:10000"]).unwrap_err().to_string().contains("more than"));
}

#[test]
fn sweep_metric_parsing() {
    let m = Metric::parse(" max ( abs( mass.s ) ) ").unwrap();
    assert_eq!(m, Metric { statistic: Statistic::Max, signal: Signal::Abs("mass.s".into()), window: None });
    assert_eq!(m.to_string(), "max(abs(mass.s))");
    let m = Metric::parse("amplitude(mass.s,2.5)").unwrap();
    assert_eq!(
        (m.statistic, m.window, m.to_string()),
        (Statistic::Amplitude, Some(2.5), "amplitude(mass.s, 2.5)".to_string())
    );
    assert_eq!(Metric::parse("argmin(x_1, 1e-1)").unwrap().window, Some(0.1));
    assert_eq!(Metric::parse("final(abs)").unwrap().signal, Signal::Var("abs".into()));
    assert_eq!(Metric::parse("max(abs(m[2].s))").unwrap().signal, Signal::Abs("m[2].s".into()));
    assert_eq!(Metric::parse("rms(plate[1, 2].v)").unwrap().signal, Signal::Var("plate[1,2].v".into()));
    for (bad, says) in [
        ("", "expected a function"),
        ("maxx(mass.s)", "did you mean `max`"),
        ("peak(mass.s)", "unknown function `peak`"),
        ("max mass.s", "expected `(` after `max`"),
        ("max(mass.s", "expected `)` or `, T`"),
        ("max()", "expected a variable"),
        ("max(abs())", "inside `abs(...)`"),
        ("max(abs(x)", "expected `)`"),
        ("max(sin(x))", "not a signal"),
        ("max(x, 0)", "positive"),
        ("max(x, -2)", "positive"),
        ("max(x, y)", "window in seconds"),
        ("max(x) + 1", "unexpected `+`"),
        ("max(x, +)", "unexpected `+`"),
        ("max(x))", "after the metric"),
        ("amplitude(x)", "needs a window"),
        ("final(x, 2)", "no window"),
        ("max(x.)", "not a variable name"),
        ("max(x, 1e999)", "not a number"),
        ("max(x; 2)", "unexpected `;`"),
        ("max(ü)", "unexpected `ü`"),
        ("ümax(x)", "unexpected `ü`"),
        ("max(x, 1ü)", "unexpected `ü`"),
        ("max(m[1.s)", "unexpected `[`"),
        ("max(m[].s)", "unexpected `[`"),
    ] {
        let e = Metric::parse(bad).unwrap_err().to_string();
        assert!(e.contains(says), "{bad:?}: {e}");
        assert!(e.starts_with(&format!("--metric `{bad}`")), "{e}");
    }
}

/// No input makes the parsers panic: random strings over the characters
/// that matter (and some that do not).
#[test]
fn sweep_parsers_never_panic() {
    let alphabet: Vec<char> = "maxbsfinlrtpud(),.:=[]0123456789eE+- _;ü→\"".chars().collect();
    let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut next = || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (state >> 33) as usize
    };
    for _ in 0..20_000 {
        let len = next() % 16;
        let text: String = (0..len).map(|_| alphabet[next() % alphabet.len()]).collect();
        for prefix in ["", "max(", "amplitude(m[1].s, ", "k="] {
            let t = format!("{prefix}{text}");
            let _ = Metric::parse(&t);
            let _ = Parameter::parse(&t);
        }
    }
}

/// The statistics on signals whose values are known exactly.
#[test]
fn sweep_metric_values() {
    // y = sin(t) sampled every 0.1 over [0, 10]: refined extremes are
    // near 1 and −1 at π/2 + 2kπ and 3π/2 + 2kπ.
    let t: Vec<f64> = (0..=100).map(|i| i as f64 * 0.1).collect();
    let y: Vec<f64> = t.iter().map(|t| t.sin()).collect();
    let eval = |m: &str| Metric::parse(m).unwrap().evaluate(&t, &y);
    let pi = std::f64::consts::PI;
    assert!((eval("max(y)") - 1.0).abs() < 1e-4, "{}", eval("max(y)"));
    assert!((eval("min(y)") + 1.0).abs() < 1e-4);
    // Two maxima of 1 (π/2 and 5π/2): the larger sample, sin(1.6) > sin(7.9), decides.
    assert!((eval("argmax(y)") - pi / 2.0).abs() < 1e-4, "{}", eval("argmax(y)"));
    assert!((eval("argmin(y)") - 1.5 * pi).abs() < 1e-4, "{}", eval("argmin(y)"));
    assert!((eval("argmax(y, 5)") - 2.5 * pi).abs() < 1e-4, "{}", eval("argmax(y, 5)"));
    assert!((eval("amplitude(y, 7)") - 1.0).abs() < 1e-4);
    assert!((eval("max(abs(y), 4)") - 1.0).abs() < 1e-4);
    // On [8, 10] |sin| is largest at the window's first sample.
    assert!((eval("max(abs(y), 2)") - 8f64.sin()).abs() < 1e-12);
    assert!((eval("min(abs(y))")).abs() < 1e-12, "|sin| is 0 at t = 0");
    assert_eq!(eval("final(y)"), 10f64.sin());
    // Mean of sin over [0, 10] is (1 − cos 10)/10; rms² is 1/2 − sin(20)/40.
    assert!((eval("mean(y)") - (1.0 - 10f64.cos()) / 10.0).abs() < 1e-3);
    assert!((eval("rms(y)") - (0.5 - 20f64.sin() / 40.0).sqrt()).abs() < 1e-3);
    // Over the last 1 s (t in [9, 10]) sin decreases from sin 9 to sin 10.
    assert!((eval("max(y, 1)") - 9f64.sin()).abs() < 1e-12);
    assert!((eval("argmin(y, 1)") - 10.0).abs() < 1e-12);
    assert!((eval("mean(y, 1)") - (9f64.cos() - 10f64.cos())).abs() < 1e-3);
    // A NaN sample poisons the extremes; no samples give NaN.
    let mut z = y.clone();
    z[50] = f64::NAN;
    assert!(Metric::parse("max(y)").unwrap().evaluate(&t, &z).is_nan());
    assert!(Metric::parse("max(y)").unwrap().evaluate(&[], &[]).is_nan());
}

#[test]
fn sweep_errors_before_any_run() {
    let compiled = example1();
    let exp = compiled.experiment();
    let check = |params: &[&str], metrics: &[&str]| {
        let grid = Grid::parse(params).unwrap();
        let metrics = metrics.iter().map(|m| Metric::parse(m).unwrap()).collect();
        Sweep::new(&compiled, exp.clone(), grid, metrics).err().map(|e| e.to_string()).unwrap_or_default()
    };
    let e = check(&["source.ff=1,2"], &["max(mass.s)"]);
    assert!(e.contains("no parameter `source.ff`") && e.contains("did you mean `source.f`"), "{e}");
    let e = check(&["mass.s=1,2"], &["max(mass.s)"]);
    assert!(e.contains("`mass.s` is not a parameter"), "{e}");
    let e = check(&["source.f=1,2"], &["max(mass.ss)"]);
    assert!(
        e.contains("--metric `max(mass.ss)`")
            && e.contains("no variable `mass.ss`")
            && e.contains("did you mean `mass.s`"),
        "{e}"
    );
    let e = check(&["source.f=1,2"], &["max(mass.m)"]);
    assert!(e.contains("parameter or constant"), "{e}");
    let e = check(&["source.f=1,2"], &["amplitude(mass.s, 11)"]);
    assert!(e.contains("longer than the run"), "{e}");
    let e = check(&["source.f=1,2"], &[]);
    assert!(e.contains("at least one --metric"), "{e}");
    let mut set = exp.clone();
    set.parameters.push((compiled.parameter("source.f").unwrap(), 1.0));
    let grid = Grid::parse(&["source.f=1,2"]).unwrap();
    let e = Sweep::new(&compiled, set, grid, vec![Metric::parse("max(mass.s)").unwrap()])
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(e.contains("also set"), "{e}");
    // A structural parameter: its value shaped the compiled model.
    let chain = Compiled::from_source("chain.vib", include_str!("../../../examples/mass_chain.vib")).unwrap();
    let structural = chain
        .model
        .variables
        .iter()
        .find(|v| v.structural && v.variability == Variability::Parameter)
        .unwrap()
        .name
        .clone();
    let grid = Grid::parse(&[format!("{structural}=2,3")]).unwrap();
    let e = Sweep::new(&chain, chain.experiment(), grid, vec![Metric::parse("max(time)").unwrap()])
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        e.contains(&format!("--param {structural}")) && e.contains("structural") && e.contains("with_recompile"),
        "{e}"
    );
}

/// A run that fails in the middle of a sweep gives NaN metrics and its
/// error; the runs around it are unaffected.
#[test]
fn sweep_a_failing_run_does_not_abort() {
    // x' = 1/(p − t): x = −ln(1 − t/p) for t < p; p = 0.5 makes the
    // derivative infinite inside the run, which IDA cannot pass.
    let src = "model Blow parameter Real p = 2; Real x(start = 0, fixed = true); \
               equation der(x) = 1/(p - time); annotation(experiment(StopTime = 1)); end Blow;";
    let compiled = Compiled::from_source("blow.vib", src).unwrap();
    let grid = Grid::parse(&["p=2,3,0.5,4,5"]).unwrap();
    let metrics = vec![Metric::parse("final(x)").unwrap(), Metric::parse("final(time)").unwrap()];
    let sweep = Sweep::new(&compiled, compiled.experiment(), grid, metrics).unwrap();
    let table = sweep.run(&|| {});
    assert_eq!(table.rows.len(), 5);
    assert_eq!(table.failures(), 1);
    let bad = &table.rows[2];
    assert_eq!(bad.parameters, [0.5]);
    assert!(bad.metrics[0].is_nan());
    assert!(bad.error.as_deref().unwrap_or("").contains("IDA failed"), "{:?}", bad.error);
    for (i, p) in [(0, 2.0f64), (1, 3.0), (3, 4.0), (4, 5.0)] {
        let r = &table.rows[i];
        assert!(r.error.is_none());
        let exact = -(1.0 - 1.0 / p).ln();
        assert!((r.metrics[0] - exact).abs() < 1e-4, "p = {p}: {} against {exact}", r.metrics[0]);
        assert_eq!(r.metrics[1], 1.0, "the run reached the StopTime");
    }
    let csv = table.to_csv();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], "p,final(x),final(time),error");
    assert!(
        lines[3].starts_with("0.5,NaN,NaN,\"E0505: IDA failed")
            || lines[3].starts_with("0.5,NaN,NaN,E0505: IDA failed"),
        "{}",
        lines[3]
    );
    assert!(lines[1].starts_with("2,") && lines[1].ends_with(','));
    let json = table.to_json("Blow");
    assert_eq!(json["model"], "Blow");
    assert_eq!(json["rows"][2]["metrics"][0], serde_json::Value::Null);
    assert!(json["rows"][2]["error"].is_string() && json["rows"][1]["error"].is_null());
}

#[test]
fn sweep_csv_quotes_metric_texts() {
    let t = Table {
        parameters: vec!["a".into()],
        metrics: vec!["amplitude(x, 2)".into()],
        rows: vec![Row { parameters: vec![1.0], metrics: vec![0.5], error: None, warnings: Vec::new() }],
        first: 0,
        runs: 1,
    };
    assert_eq!(t.to_csv(), "a,\"amplitude(x, 2)\",error\n1,0.5,\n");
}

/// A sweep of a model with events: the clutch of
/// `library_hybrid_tests` (J1 = 1 at 10 rad/s, J2 = 2 at rest, pressed at
/// t = 0.5 s with the torque T = 0.1·0.3·fn_max), swept over fn_max.
/// Derived here: J2 speeds up at T/J2 until the lock-up at
/// 0.5 + 10/(T·(1/J1 + 1/J2)), then both turn at 10/3 rad/s; at t = 1.5
/// (the stop time) J2 has T/J2 · 1 s if not locked yet.
#[test]
fn a_sweep_of_a_clutch_with_events_follows_the_lock_up() {
    let compiled = Compiled::from_source("clutch.vib", crate::library_hybrid_tests::CLUTCH_LOCK_UP).expect("compiles");
    let forces = [100.0, 200.0, 400.0];
    let grid = Grid::parse(&["clutch.fn_max=100,200,400".to_string()]).unwrap();
    let metrics = vec![Metric::parse("final(J2.w)").unwrap(), Metric::parse("final(J1.w)").unwrap()];
    let mut exp = compiled.experiment();
    exp.stop = 1.5;
    let sweep = Sweep::new(&compiled, exp, grid, metrics).unwrap();
    let table = sweep.run(&|| {});
    assert_eq!(table.rows.len(), 3);
    for (row, fn_max) in table.rows.iter().zip(forces) {
        assert!(row.error.is_none(), "{:?}", row.error);
        let torque = 0.1 * 0.3 * fn_max;
        let t_lock = 0.5 + 10.0 / (torque * 1.5);
        let (w1, w2) = if t_lock < 1.5 { (10.0 / 3.0, 10.0 / 3.0) } else { (10.0 - torque, torque / 2.0) };
        assert!((row.metrics[0] - w2).abs() < 1e-6, "fn_max = {fn_max}: J2.w = {} against {w2}", row.metrics[0]);
        assert!((row.metrics[1] - w1).abs() < 1e-6, "fn_max = {fn_max}: J1.w = {} against {w1}", row.metrics[1]);
    }
}

/// A sweep over the seed of a noise source gives, bit for bit, what a run
/// of each seed alone gives, and a seed twice in the grid the same twice.
#[test]
fn a_sweep_over_noise_seeds_repeats_each_seed_bit_for_bit() {
    let compiled = Compiled::from_source("noise.vib", crate::library_hybrid_tests::NOISE).expect("compiles");
    let grid = Grid::parse(&["noise.seed=7,8,7".to_string()]).unwrap();
    let metrics = vec![Metric::parse("final(x)").unwrap(), Metric::parse("max(noise.y)").unwrap()];
    let mut exp = compiled.experiment();
    exp.stop = 2.0;
    let sweep = Sweep::new(&compiled, exp.clone(), grid, metrics).unwrap();
    let table = sweep.run(&|| {});
    let bits = |row: &table::Row| row.metrics.iter().map(|m| m.to_bits()).collect::<Vec<u64>>();
    assert!(
        table.rows.iter().all(|r| r.error.is_none()),
        "{:?}",
        table.rows.iter().map(|r| &r.error).collect::<Vec<_>>()
    );
    assert_eq!(bits(&table.rows[0]), bits(&table.rows[2]), "seed 7 twice");
    assert_ne!(bits(&table.rows[0]), bits(&table.rows[1]), "seeds 7 and 8");
    let seed = compiled.parameter("noise.seed").expect("a run-time parameter");
    exp.parameters.push((seed, 7.0));
    let r = compiled.simulate(&exp).expect("runs");
    let x = r.column("x").expect("x");
    let y = r.column("noise.y").expect("y");
    let max_y = y.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    assert_eq!(
        bits(&table.rows[0]),
        vec![x.last().unwrap().to_bits(), max_y.to_bits()],
        "the sweep's row is the run alone"
    );
}

/// The slices of a grid cover it exactly once, in order, and differ in
/// size by at most one, for grids smaller and larger than the number of
/// slices.
#[test]
fn shards_partition_the_grid() {
    for runs in [0usize, 1, 2, 7, 10, 2000, 10_000_001] {
        for count in [1usize, 2, 3, 8, 13] {
            let ranges: Vec<std::ops::Range<usize>> =
                (1..=count).map(|index| Shard { index, count }.range(runs)).collect();
            assert_eq!(ranges[0].start, 0);
            assert_eq!(ranges[count - 1].end, runs);
            for w in ranges.windows(2) {
                assert_eq!(w[0].end, w[1].start, "{runs} runs in {count}");
            }
            let (lo, hi) = (ranges.iter().map(|r| r.len()).min(), ranges.iter().map(|r| r.len()).max());
            assert!(hi.unwrap() - lo.unwrap() <= 1, "{runs} runs in {count}: {ranges:?}");
        }
    }
    assert_eq!(Shard::parse(" 3/8").unwrap(), Shard { index: 3, count: 8 });
    for bad in ["3", "0/2", "3/2", "a/2", "1/0", "-1/2"] {
        let e = Shard::parse(bad).expect_err(bad).to_string();
        assert!(e.starts_with(&format!("--shard `{bad}`")), "{e}");
    }
}

/// Three slices of Example 1's sweep over k, run apart (through their
/// files) and merged in a scrambled order, give the whole sweep's table
/// to the last bit; each steady amplitude against the closed form. The
/// merge refuses a slice twice, a slice missing, an interrupted slice, and
/// slices of another grid or another model.
#[test]
fn shards_merge_into_the_whole_sweep() {
    fn sweep_of<'c>(compiled: &'c Compiled, specs: &[&str]) -> Sweep<'c> {
        let grid = Grid::parse(specs).unwrap();
        let metrics = vec![Metric::parse("amplitude(mass.s, 3)").unwrap()];
        let mut exp = compiled.experiment();
        exp.stop = 30.0;
        Sweep::new(compiled, exp, grid, metrics).unwrap()
    }
    let compiled = example1();
    let specs = ["springDamper.c=800:1200:7"];
    let whole = sweep_of(&compiled, &specs).run(&|| {});
    assert!(whole.is_complete() && whole.failures() == 0);
    for row in &whole.rows {
        let k = row.parameters[0];
        let x = closed_form_amplitude(10.0, 100.0, k, 100.0, 8.16);
        assert!((row.metrics[0] - x).abs() < 1e-4 * x, "k = {k}: {} against {x}", row.metrics[0]);
    }
    let file = |index: usize, count: usize, compiled: &Compiled, specs: &[&str]| {
        let sweep = sweep_of(compiled, specs);
        let shard = Shard { index, count };
        let table = sweep.run_range(shard.range(sweep.grid().len()), &|| {});
        let text = ShardFile::new(&sweep, shard, &table).to_json();
        (format!("part{index}.json"), ShardFile::from_json(&text).expect("reads back"))
    };
    let parts = vec![file(3, 3, &compiled, &specs), file(1, 3, &compiled, &specs), file(2, 3, &compiled, &specs)];
    assert_eq!(parts.iter().map(|p| p.1.rows.len()).collect::<Vec<_>>(), [3, 2, 2]);
    let (name, merged) = merge(parts.clone()).expect("merges");
    assert_eq!(name, "SpringMassDamper");
    assert_eq!(merged, whole, "the merged table is the whole sweep's, bit for bit");
    assert_eq!(merged.to_csv(), whole.to_csv());

    let refused = |files: Vec<(String, ShardFile)>| merge(files).expect_err("refused").to_string();
    let e = refused(vec![parts[0].clone(), parts[1].clone(), parts[1].clone()]);
    assert!(e.contains("slice 1/3 is given twice: `part1.json` and `part1.json`"), "{e}");
    let e = refused(vec![parts[0].clone()]);
    assert!(e.contains("the slices 1/3, 2/3 are missing"), "{e}");
    let mut cut = parts[2].clone();
    cut.1.rows.pop();
    let e = refused(vec![parts[0].clone(), parts[1].clone(), cut]);
    assert!(e.contains("`part2.json` (slice 2) is incomplete: 1 of its 2 runs finished"), "{e}");
    let other_grid = file(2, 3, &compiled, &["springDamper.c=800:1200:8"]);
    let e = refused(vec![parts[0].clone(), parts[1].clone(), other_grid]);
    assert!(e.contains("`part2.json` is a slice of another grid than `part3.json`"), "{e}");
    let heavier = Compiled::from_source("smd.vib", &EXAMPLE1.replace("m = 10", "m = 11")).expect("compiles");
    let other_model = file(2, 3, &heavier, &specs);
    let e = refused(vec![parts[0].clone(), parts[1].clone(), other_model]);
    assert!(e.contains("`part2.json` is a slice of a sweep of another model"), "{e}");
}

/// Numbers read back from JSON (compiled models, pickles, slices) are the
/// bits written, for values whose shortest decimal form is long.
#[test]
fn json_numbers_read_back_to_their_bits() {
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    for _ in 0..20_000 {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let v = f64::from_bits(x);
        if !v.is_finite() {
            continue;
        }
        let text = serde_json::to_string(&v).unwrap();
        let back: f64 = serde_json::from_str(&text).unwrap();
        assert_eq!(back.to_bits(), v.to_bits(), "{text}");
    }
}
