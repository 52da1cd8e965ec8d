//! `vibc linearize`, `vibc modes`, `vibc freqresp`: the vibration analyses
//! of `vib_runtime::linear`, with text, JSON, CSV and plots. Every one
//! prints its operating point (text and JSON) and the linearization's
//! warnings (W0501) on standard error; `--input-value U=V` holds a cut
//! input at V.
//!
//! In: each command's arguments. Out: text or JSON on standard output, the
//! files asked for, a `CliError` for the exit code.
//!
//! Must not: compute anything of the analyses itself (that is the
//! runtime's `linear` and `modal`); only arrange and print.

use crate::error::{CliError, CliResult};
use crate::run::compile_for_run;
use crate::{render, ExperimentArgs, Input};
use clap::Args;
use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;
use vib_runtime::linear::{self, HeldBy, Linear, Mode, OperatingPoint};

/// A line (or, `sayn!`, a piece of one) of standard output, collected and
/// written at the end by `crate::emit`, which survives a closed pipe.
macro_rules! say {
    ($out:expr) => {
        $out.push('\n')
    };
    ($out:expr, $($arg:tt)*) => {{
        use std::fmt::Write as _;
        let _ = writeln!($out, $($arg)*);
    }};
}
macro_rules! sayn {
    ($out:expr, $($arg:tt)*) => {{
        use std::fmt::Write as _;
        let _ = write!($out, $($arg)*);
    }};
}

/// `vibc linearize`.
#[derive(Args)]
pub struct LinearizeArgs {
    #[command(flatten)]
    input: Input,
    /// Inputs u: input connector variables (cut from what drives them) or parameters.
    #[arg(long = "input", value_name = "U", value_delimiter = ',')]
    inputs: Vec<String>,
    /// Outputs y: any variables.
    #[arg(long = "output", value_name = "Y", value_delimiter = ',')]
    outputs: Vec<String>,
    #[command(flatten)]
    point: Point,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    experiment: ExperimentArgs,
}

/// `vibc modes`.
#[derive(Args)]
pub struct ModesArgs {
    #[command(flatten)]
    input: Input,
    #[command(flatten)]
    point: Point,
    /// How many of the lowest modes (default: all up to 64 states;
    /// above, the 20 lowest, by shift-invert Arnoldi on the sparse
    /// linearized system).
    #[arg(long, value_name = "N")]
    count: Option<usize>,
    /// The modes nearest this natural frequency (rad/s), however high
    /// (default --count 10).
    #[arg(long, value_name = "W")]
    near: Option<f64>,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
    /// Draw the mode shapes as bars (SVG or PNG).
    #[arg(long, value_name = "FILE.svg|FILE.png")]
    plot: Option<PathBuf>,
    #[command(flatten)]
    experiment: ExperimentArgs,
}

/// `vibc freqresp`.
#[derive(Args)]
pub struct FreqrespArgs {
    #[command(flatten)]
    input: Input,
    /// The input u (an input connector variable or a parameter).
    #[arg(long = "input", value_name = "U")]
    u: String,
    /// The output y (any variable).
    #[arg(long = "output", value_name = "Y")]
    y: String,
    /// Lowest frequency, rad/s (default: a tenth of the lowest natural frequency).
    #[arg(long, value_name = "W0")]
    from: Option<f64>,
    /// Highest frequency, rad/s (default: ten times the highest natural frequency).
    #[arg(long, value_name = "W1")]
    to: Option<f64>,
    /// Number of frequencies (default 500).
    #[arg(long, default_value_t = 500)]
    points: usize,
    /// A linear frequency grid instead of a logarithmic one.
    #[arg(long)]
    linear: bool,
    #[command(flatten)]
    point: Point,
    /// Write the curve: CSV (`omega,magnitude,phase`) or JSON by the extension.
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Draw a Bode plot (SVG or PNG).
    #[arg(long, value_name = "FILE.svg|FILE.png")]
    plot: Option<PathBuf>,
    /// Print the curve and its peaks as JSON.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    experiment: ExperimentArgs,
}

/// Where to linearize: `--at` and the `--input-value`s.
#[derive(Args)]
pub struct Point {
    /// The operating point: `start` (the consistent initial point), `steady`
    /// (an equilibrium) or a time T (the state a simulation reaches).
    #[arg(long, default_value = "start", value_name = "start|steady|T")]
    at: OperatingPoint,
    /// Cut the input U from its driver and hold it at V at the operating
    /// point, instead of its driver's value there (repeatable).
    #[arg(long = "input-value", value_name = "U=V")]
    input_values: Vec<String>,
}

/// Compiles and linearizes to a state-space model (or, `sparse`, for a
/// frequency response or modes: the sparse form above 64 states, and
/// outputs that depend on an input's derivatives allowed); prints
/// diagnostics and the operating point's warnings.
fn linearized_as(
    input: &Input,
    experiment: &ExperimentArgs,
    (inputs, outputs): (&[String], &[String]),
    point: &Point,
    sparse: bool,
) -> Result<Linear, CliError> {
    let input_values = input_values(&point.input_values).map_err(|e| CliError::usage(format!("--input-value: {e}")))?;
    // `linearize` with inputs cut reduces the model again.
    let (c, reduced, settings) = compile_for_run(input, crate::FlatEquations::Keep);
    render::diagnostics(&c);
    let (Some(model), Some(reduced)) = (&c.model, reduced) else { return Err(CliError::reported(1)) };
    let mut exp = experiment.apply(model).map_err(CliError::usage)?;
    settings.apply(&mut exp);
    if let Some(w) = (!sparse).then(|| large_state_matrix(&model.name, reduced.states.len())).flatten() {
        eprintln!("{w}");
    }
    let options = linear::Options { input_values, state_space: !sparse };
    // The system is the command's to give: linearized without a copy.
    let lin =
        linear::linearize_reduced(model, std::borrow::Cow::Owned(reduced), (inputs, outputs), point.at, &exp, &options)
            .map_err(CliError::failed)?;
    for w in &lin.warnings {
        eprintln!("warning[{}]: {}\n  = help: {}", w.code, w.message, w.hint);
    }
    Ok(lin)
}

/// The warning (W0508) before `linearize` makes a dense state matrix A
/// whose text would pass [`crate::outputs::LARGE_OUTPUT`]: every entry prints in
/// 15 characters, and holds 8 bytes in memory meanwhile.
fn large_state_matrix(model: &str, states: usize) -> Option<String> {
    let entries = (states as f64).powi(2);
    let text = 15.0 * entries;
    (text > crate::outputs::LARGE_OUTPUT).then(|| {
        format!(
            "warning[W0508]: the state matrix A of `{model}` has {states} × {states} entries: {:.0} MB in memory, about {:.0} MB as text\n  = help: `vibc modes` and `vibc freqresp` work on the sparse system without forming A",
            8.0 * entries / 1e6,
            text / 1e6
        )
    })
}

/// `NAME=VALUE` pairs with numbers for values.
fn input_values(given: &[String]) -> Result<Vec<(String, f64)>, String> {
    given
        .iter()
        .map(|s| {
            let (name, value) = s
                .split_once('=')
                .ok_or_else(|| format!("`{s}` is not NAME=VALUE (e.g. `--input-value moment.tau=0`)"))?;
            let x = value
                .trim()
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("`{s}`: the value `{}` is not a finite number", value.trim()))?;
            Ok((name.trim().to_string(), x))
        })
        .collect()
}

/// A number as `{}` prints it, or with an exponent when that is shorter
/// (rounding left at an equilibrium prints as `-6.2e-18`).
fn number(x: f64) -> String {
    let plain = format!("{x}");
    let exp = format!("{x:e}");
    if exp.len() < plain.len() {
        exp
    } else {
        plain
    }
}

/// The operating point in text: where, the inputs held there and where
/// their values came from, and the states that moved from their start.
fn point_text(text: &mut String, lin: &Linear) {
    let how = match lin.at {
        OperatingPoint::Start => "the consistent start point (--at start)",
        OperatingPoint::Steady => "an equilibrium, all state derivatives zero (--at steady)",
        OperatingPoint::Time(_) => "the state a simulation reaches (--at T)",
    };
    say!(text, "operating point: t = {}, {how}", lin.time);
    for h in &lin.held {
        let role = if h.analysed { "input" } else { "held " };
        let from = match &h.by {
            HeldBy::Parameter => "a parameter".to_string(),
            HeldBy::TopLevel => "a top-level input, at its start value".to_string(),
            HeldBy::Chosen => "chosen by --input-value".to_string(),
            HeldBy::Driver { driver, varies: true } => {
                format!("`{driver}` at t = {}, which varies with time: frozen there", lin.time)
            }
            HeldBy::Driver { driver, varies: false } => format!("`{driver}` at t = {}", lin.time),
        };
        say!(text, "  {role} {} = {} ({from})", h.name, number(h.value));
    }
    let moved = lin.moved();
    for (k, x0, x) in moved.iter().take(SHAPE_ENTRIES) {
        say!(text, "  moved {} = {} (from {} at the start)", lin.states[*k], number(*x), number(*x0));
    }
    if moved.len() > SHAPE_ENTRIES {
        say!(text, "  … ({} more states moved; --json gives them all)", moved.len() - SHAPE_ENTRIES);
    }
}

/// A matrix as JSON, a list of rows, written from where it is (a large
/// model's A is not copied to be written).
struct Rows<'a>(&'a linear::Mat<f64>);

impl Serialize for Rows<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeSeq;
        struct Row<'a>(&'a linear::Mat<f64>, usize);
        impl Serialize for Row<'_> {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.collect_seq((0..self.0.ncols()).map(|j| self.0[(self.1, j)]))
            }
        }
        let mut seq = s.serialize_seq(Some(self.0.nrows()))?;
        for i in 0..self.0.nrows() {
            seq.serialize_element(&Row(self.0, i))?;
        }
        seq.end()
    }
}

/// Text is written out whenever it has grown past this, so that the text
/// of a large model's matrices (240 MB for A of 4,000 states) is never
/// held whole.
const EMIT_AT: usize = 1 << 20;

/// `vibc linearize --json`, keys in the documented order.
#[derive(Serialize)]
struct LinearizeJson<'a> {
    states: &'a [String],
    inputs: &'a [String],
    outputs: &'a [String],
    time: f64,
    operating_point: linear::OperatingPointView<'a>,
    #[serde(rename = "A")]
    a: Rows<'a>,
    #[serde(rename = "B")]
    b: Rows<'a>,
    #[serde(rename = "C")]
    c: Rows<'a>,
    #[serde(rename = "D")]
    d: Rows<'a>,
    shift: Vec<Rows<'a>>,
}

/// `vibc modes --json`.
#[derive(Serialize)]
struct ModesJson<'a> {
    states: usize,
    time: f64,
    operating_point: linear::OperatingPointView<'a>,
    method: &'static str,
    near: Option<f64>,
    modes: Vec<ModeJson<'a>>,
}

/// One mode of `vibc modes --json`.
#[derive(Serialize)]
struct ModeJson<'a> {
    omega_n: f64,
    freq_hz: f64,
    omega_d: f64,
    zeta: Option<f64>,
    kind: &'static str,
    /// `[re, im]`.
    eigenvalue: [f64; 2],
    /// By name, in name order.
    shape: BTreeMap<&'a str, f64>,
}

impl<'a> ModeJson<'a> {
    fn of(m: &'a Mode) -> ModeJson<'a> {
        ModeJson {
            omega_n: m.omega_n,
            freq_hz: m.freq_hz,
            omega_d: m.omega_d,
            zeta: m.zeta,
            kind: m.kind.name(),
            eigenvalue: [m.eigenvalue.re, m.eigenvalue.im],
            shape: m.shape.iter().map(|(n, x)| (n.as_str(), *x)).collect(),
        }
    }
}

/// `vibc freqresp --json` and its `--out FILE.json`.
#[derive(Serialize)]
struct FreqrespJson<'a> {
    input: &'a str,
    output: &'a str,
    omega: &'a [f64],
    magnitude: &'a [f64],
    phase: &'a [f64],
    peaks: Vec<PeakJson>,
    operating_point: linear::OperatingPointView<'a>,
}

/// A resonance peak of `vibc freqresp --json`.
#[derive(Serialize)]
struct PeakJson {
    omega: f64,
    magnitude: f64,
    phase: f64,
}

/// Pretty JSON and a newline.
fn pretty(v: &impl Serialize) -> String {
    serde_json::to_string_pretty(v).unwrap_or_default() + "\n"
}

/// Pretty JSON and a newline, written to standard output as it is made.
fn emit_json(v: &impl Serialize) -> CliResult {
    use std::io::Write as _;
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    serde_json::to_writer_pretty(&mut out, v)
        .map_err(std::io::Error::other)
        .and_then(|_| out.write_all(b"\n"))
        .and_then(|_| out.flush())
        .map_err(|_| CliError::reported(1))
}

/// A matrix's text, added to `text`, which is written out (and emptied)
/// as it passes [`EMIT_AT`].
fn print_matrix(text: &mut String, name: &str, m: &linear::Mat<f64>, rows: &[String], cols: &[String]) -> CliResult {
    say!(text, "{name} ({} × {}):", m.nrows(), m.ncols());
    if m.nrows() == 0 || m.ncols() == 0 {
        say!(text, "  (empty)");
        return Ok(());
    }
    let width = rows.iter().map(|r| r.len()).max().unwrap_or(0);
    sayn!(text, "  {:width$}", "");
    for c in cols {
        sayn!(text, " {c:>14}");
    }
    say!(text);
    for (i, r) in rows.iter().enumerate() {
        sayn!(text, "  {r:width$}");
        for j in 0..m.ncols() {
            sayn!(text, " {:>14.6e}", m[(i, j)]);
        }
        say!(text);
        if text.len() >= EMIT_AT {
            crate::emit(text)?;
            text.clear();
        }
    }
    Ok(())
}

/// `vibc linearize`.
pub fn linearize(args: &LinearizeArgs) -> CliResult {
    let lin = linearized_as(&args.input, &args.experiment, (&args.inputs, &args.outputs), &args.point, false)?;
    let mut text = String::new();
    if args.json {
        let v = LinearizeJson {
            states: &lin.states,
            inputs: &lin.inputs,
            outputs: &lin.outputs,
            time: lin.time,
            operating_point: lin.operating_point_view(),
            a: Rows(&lin.a),
            b: Rows(&lin.b),
            c: Rows(&lin.c),
            d: Rows(&lin.d),
            shift: lin.shift.iter().map(Rows).collect(),
        };
        return emit_json(&v);
    }
    say!(text, "x' = A x + B u, y = C x + D u about t = {} (deviations from the operating point)", lin.time);
    point_text(&mut text, &lin);
    say!(text, "states there:");
    for (n, x) in lin.states.iter().zip(&lin.point) {
        say!(text, "  {n} = {x}");
    }
    if !lin.shift.is_empty() {
        // x̃ = x − M1 u − M2 u′ − …: the inputs' derivatives drive the states.
        let terms: Vec<String> = (1..=lin.shift.len())
            .map(|k| format!("M{k} {}", if k == 1 { "u".to_string() } else { format!("u^({})", k - 1) }))
            .collect();
        say!(text, "the inputs' derivatives enter the model, so x is the shifted state x̃ = x − {}:", terms.join(" − "));
        for (k, m) in lin.shift.iter().enumerate() {
            print_matrix(&mut text, &format!("M{}", k + 1), m, &lin.states, &lin.inputs)?;
        }
    }
    print_matrix(&mut text, "A", &lin.a, &lin.states, &lin.states)?;
    print_matrix(&mut text, "B", &lin.b, &lin.states, &lin.inputs)?;
    print_matrix(&mut text, "C", &lin.c, &lin.outputs, &lin.states)?;
    print_matrix(&mut text, "D", &lin.d, &lin.outputs, &lin.inputs)?;
    crate::emit(&text)
}

/// `vibc modes`.
pub fn modes(args: &ModesArgs) -> CliResult {
    let (count, near, as_json) = (args.count, args.near, args.json);
    if let Some(w) = near {
        if !(w.is_finite() && w >= 0.0) {
            return Err(CliError::usage(format!("--near must be a frequency in rad/s, not negative (it is {w})")));
        }
    }
    crate::plot::check_extension(args.plot.as_deref())?;
    let lin = linearized_as(&args.input, &args.experiment, (&[], &[]), &args.point, true)?;
    // Up to 64 states, every mode from the dense eigendecomposition of A;
    // above, the lowest ones by shift-invert Arnoldi on the sparse system.
    let dense = lin.a.nrows() == lin.states.len();
    let found = vib_runtime::modal::modes_of(&lin, count, near);
    let modes = found.map_err(CliError::failed)?;
    let mut text = String::new();
    if as_json {
        let report = ModesJson {
            states: lin.states.len(),
            time: lin.time,
            operating_point: lin.operating_point_view(),
            method: if dense { "dense" } else { "shift-invert Arnoldi" },
            near,
            modes: modes.iter().map(ModeJson::of).collect(),
        };
        text += &pretty(&report);
    } else if let Some(w) = near {
        say!(
            text,
            "the {} modes nearest {w} rad/s, of {} states{}, about t = {}:",
            modes.len(),
            lin.states.len(),
            if dense { "" } else { " (shift-invert Arnoldi)" },
            lin.time
        );
    } else if dense {
        say!(text, "{} modes of {} states, about t = {}:", modes.len(), lin.states.len(), lin.time);
    } else {
        say!(
            text,
            "the {} lowest modes of {} states (shift-invert Arnoldi with Krylov–Schur restarts on the sparse linearized system; --count N for more), about t = {}:",
            modes.len(),
            lin.states.len(),
            lin.time
        );
    }
    if !as_json {
        point_text(&mut text, &lin);
        say!(text, "  {:>4} {:>12} {:>12} {:>12} {:>10}  kind", "mode", "ω_n [rad/s]", "f [Hz]", "ω_d [rad/s]", "ζ");
        for (k, m) in modes.iter().enumerate() {
            let zeta = m.zeta.map(|z| format!("{z:.6}")).unwrap_or_else(|| "—".into());
            say!(
                text,
                "  {:>4} {:>12.6} {:>12.6} {:>12.6} {:>10}  {}",
                k + 1,
                m.omega_n,
                m.freq_hz,
                m.omega_d,
                zeta,
                m.kind.name()
            );
            let mut shape: Vec<String> =
                m.shape.iter().take(SHAPE_ENTRIES).map(|(n, x)| format!("{n} {x:+.4}")).collect();
            if m.shape.len() > SHAPE_ENTRIES {
                shape.push(format!("… ({} more; --json gives them all)", m.shape.len() - SHAPE_ENTRIES));
            }
            say!(text, "       shape: {}", shape.join(", "));
        }
    }
    if let Some(p) = &args.plot {
        crate::plot::with_backend(p, SIZE, |root| draw_modes(root, &modes), |root| draw_modes(root, &modes))
            .map_err(|e| CliError::io(format!("cannot draw `{}`: {e}", p.display())))?;
        if !as_json {
            say!(text, "plotted {}", p.display());
        }
    }
    crate::emit(&text)
}

/// How many entries of a mode shape the text output shows.
const SHAPE_ENTRIES: usize = 12;

/// `vibc freqresp`.
pub fn freqresp(args: &FreqrespArgs) -> CliResult {
    crate::plot::check_extension(args.plot.as_deref())?;
    let (u, y, as_json) = (args.u.as_str(), args.y.as_str(), args.json);
    let (from, to, points, linear_grid) = (args.from, args.to, args.points, args.linear);
    if !(2..=10_000_000).contains(&points) {
        return Err(CliError::usage("--points must be between 2 and 10^7"));
    }
    let (inputs, outputs) = ([u.to_string()], [y.to_string()]);
    let lin = linearized_as(&args.input, &args.experiment, (&inputs, &outputs), &args.point, true)?;
    // The default band: a decade below the lowest mode to a decade above
    // the highest (for models too large for the dense eigendecomposition,
    // the highest of the 20 lowest modes).
    let band = || -> Option<(f64, f64)> {
        let found = vib_runtime::modal::modes_of(&lin, None, None);
        let w: Vec<f64> = found.ok()?.iter().map(|x| x.omega_n).filter(|w| *w > 0.0).collect();
        let (a, b) = (w.iter().cloned().fold(f64::INFINITY, f64::min), w.iter().cloned().fold(0.0, f64::max));
        (a.is_finite() && b > 0.0).then_some((a / 10.0, b * 10.0))
    };
    let (lo, hi) = if from.is_some() && to.is_some() { (0.0, 0.0) } else { band().unwrap_or((0.1, 100.0)) };
    let (w0, w1) = (from.unwrap_or(lo), to.unwrap_or(hi));
    if !(w0.is_finite() && w1.is_finite() && w0 < w1 && (linear_grid || w0 > 0.0)) {
        return Err(CliError::usage(format!(
            "the frequency range must be increasing{} (got {w0} to {w1})",
            if linear_grid { "" } else { " and positive for a log grid" }
        )));
    }
    let omegas = linear::grid(w0, w1, points, !linear_grid);
    let g = linear::frequency_response(&lin, 0, 0, &omegas);
    let phase = linear::unwrapped_phase(&g);
    let peaks = linear::peaks(&lin, 0, 0, &omegas, &g);
    let mag: Vec<f64> = g.iter().map(|z| z.norm()).collect();
    let mut text = String::new();
    let doc = FreqrespJson {
        input: u,
        output: y,
        omega: &omegas,
        magnitude: &mag,
        phase: &phase,
        peaks: peaks.iter().map(|p| PeakJson { omega: p.omega, magnitude: p.magnitude, phase: p.phase }).collect(),
        operating_point: lin.operating_point_view(),
    };
    if as_json {
        text += &pretty(&doc);
    } else {
        say!(
            text,
            "G(jω) = {y} / {u}, ω from {w0} to {w1} rad/s ({points} points, {} grid)",
            if linear_grid { "linear" } else { "log" }
        );
        point_text(&mut text, &lin);
        if peaks.is_empty() {
            say!(text, "  no resonance peak in this band");
        }
        for p in &peaks {
            say!(
                text,
                "  peak at ω = {:.9} rad/s ({:.9} Hz): |G| = {:.9e}, phase = {:.6} rad",
                p.omega,
                p.omega / (2.0 * std::f64::consts::PI),
                p.magnitude,
                p.phase
            );
        }
    }
    if let Some(path) = &args.out {
        let file = if path.extension().is_some_and(|e| e == "json") {
            pretty(&doc)
        } else {
            let mut s = String::from("omega,magnitude,phase\n");
            for k in 0..omegas.len() {
                s.push_str(&format!("{},{},{}\n", omegas[k], mag[k], phase[k]));
            }
            s
        };
        std::fs::write(path, file).map_err(|e| CliError::io(format!("cannot write `{}`: {e}", path.display())))?;
        if !as_json {
            say!(text, "wrote {}", path.display());
        }
    }
    if let Some(p) = &args.plot {
        crate::plot::with_backend(
            p,
            SIZE,
            |root| draw_bode(root, &format!("{y} / {u}"), &omegas, &mag, &phase, !linear_grid),
            |root| draw_bode(root, &format!("{y} / {u}"), &omegas, &mag, &phase, !linear_grid),
        )
        .map_err(|e| CliError::io(format!("cannot draw `{}`: {e}", p.display())))?;
        if !as_json {
            say!(text, "plotted {}", p.display());
        }
    }
    crate::emit(&text)
}

const SIZE: (u32, u32) = (960, 640);

fn err(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// Mode shapes as bars: one panel per mode (at most 6), a bar per coordinate.
fn draw_modes<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, modes: &[Mode]) -> Result<(), String> {
    root.fill(&WHITE).map_err(err)?;
    let shown: Vec<&Mode> = modes.iter().take(6).collect();
    if shown.is_empty() {
        root.titled("no modes", ("sans-serif", 22)).map_err(err)?;
        return root.present().map_err(err);
    }
    let rows = shown.len().div_ceil(2);
    let cols = if shown.len() == 1 { 1 } else { 2 };
    let panels = root.split_evenly((rows, cols));
    for (m, area) in shown.iter().zip(panels.iter()) {
        let n = m.shape.len().max(1);
        let title = match m.zeta {
            Some(z) => format!("ω_n = {:.4} rad/s ({:.4} Hz), ζ = {:.4}", m.omega_n, m.freq_hz, z),
            None => format!("{} mode, ω_n = {:.4} rad/s", m.kind.name(), m.omega_n),
        };
        let mut chart = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d((0..n).into_segmented(), -1.1f64..1.1f64)
            .map_err(err)?;
        let names: Vec<String> = m.shape.iter().map(|(name, _)| name.clone()).collect();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_label_formatter(&|x| match x {
                SegmentValue::CenterOf(i) => names.get(*i).cloned().unwrap_or_default(),
                _ => String::new(),
            })
            .y_desc("shape")
            .draw()
            .map_err(err)?;
        chart
            .draw_series(m.shape.iter().enumerate().map(|(i, (_, x))| {
                let (lo, hi) = if *x >= 0.0 { (0.0, *x) } else { (*x, 0.0) };
                let mut bar = Rectangle::new(
                    [(SegmentValue::Exact(i), lo), (SegmentValue::Exact(i + 1), hi)],
                    BLUE.mix(0.6).filled(),
                );
                bar.set_margin(0, 0, 8, 8);
                bar
            }))
            .map_err(err)?;
    }
    root.present().map_err(err)
}

/// A Bode plot: magnitude (log scale) above, phase below, against ω.
fn draw_bode<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    omegas: &[f64],
    mag: &[f64],
    phase: &[f64],
    log: bool,
) -> Result<(), String> {
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(title, ("sans-serif", 20)).map_err(err)?;
    let (top, bottom) = root.split_vertically(SIZE.1 / 2 - 20);
    let (w0, w1) = (omegas[0], *omegas.last().unwrap_or(&omegas[0]));
    let positive: Vec<f64> = mag.iter().copied().filter(|m| *m > 0.0 && m.is_finite()).collect();
    let (m0, m1) =
        (positive.iter().copied().fold(f64::INFINITY, f64::min), positive.iter().copied().fold(0.0, f64::max));
    let (m0, m1) = if m0.is_finite() && m1 > m0 { (m0 / 1.5, m1 * 1.5) } else { (1e-3, 1.0) };
    let (p0, p1) =
        (phase.iter().copied().fold(f64::INFINITY, f64::min), phase.iter().copied().fold(f64::NEG_INFINITY, f64::max));
    let (p0, p1) = if p0.is_finite() && p1 > p0 { (p0 - 0.1, p1 + 0.1) } else { (-3.3, 0.2) };
    macro_rules! panel {
        ($area:expr, $x:expr, $y:expr, $ydesc:expr, $data:expr) => {{
            let mut chart = ChartBuilder::on(&$area)
                .margin(12)
                .x_label_area_size(36)
                .y_label_area_size(70)
                .build_cartesian_2d($x, $y)
                .map_err(err)?;
            chart.configure_mesh().x_desc("ω [rad/s]").y_desc($ydesc).draw().map_err(err)?;
            chart
                .draw_series(LineSeries::new(omegas.iter().copied().zip($data.iter().copied()), BLUE.stroke_width(2)))
                .map_err(err)?;
        }};
    }
    if log {
        panel!(top, (w0..w1).log_scale(), (m0..m1).log_scale(), "|G|", mag);
        panel!(bottom, (w0..w1).log_scale(), p0..p1, "phase [rad]", phase);
    } else {
        panel!(top, w0..w1, (m0..m1).log_scale(), "|G|", mag);
        panel!(bottom, w0..w1, p0..p1, "phase [rad]", phase);
    }
    root.present().map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// W0508 comes when A's text passes 100 MB (4,000 states: 240 MB; 2,000:
    /// 60 MB), with its sizes; and its estimate is the printed size: every
    /// entry is 15 characters, whatever its value.
    #[test]
    fn a_state_matrix_whose_text_passes_100_mb_is_warned_of() {
        assert!(large_state_matrix("Chain", 2_000).is_none());
        let w = large_state_matrix("Chain", 4_000).expect("a warning");
        assert!(w.starts_with("warning[W0508]: the state matrix A of `Chain` has 4000 × 4000 entries"), "{w}");
        assert!(w.contains("128 MB in memory, about 240 MB as text") && w.contains("= help: `vibc modes`"), "{w}");
        let values = [-1.5e-300, 0.0, -0.0, 1e300, -123456.789, f64::MIN, 7.0, -1e-5, 1.0 / 3.0];
        let m = linear::Mat::<f64>::from_fn(3, 3, |i, j| values[3 * i + j]);
        let names: Vec<String> = ["x", "y", "z"].iter().map(|s| s.to_string()).collect();
        let mut text = String::new();
        print_matrix(&mut text, "A", &m, &names, &names).expect("printed");
        let rows: Vec<&str> = text.lines().skip(2).collect();
        assert_eq!(rows.len(), 3, "{text}");
        for (row, name) in rows.iter().zip(&names) {
            let entries = row.strip_prefix(&format!("  {name}")).expect("the row's name first");
            assert_eq!(entries.chars().count(), 3 * 15, "{row:?}");
        }
    }
}
