//! `vibc`: the command-line front end. A thin layer: it parses arguments,
//! calls the compiler, renders diagnostics and chooses the exit code
//! (see [`EXIT_CODES`]).

mod analysis;
mod fmu;
mod outputs;
mod plot;
mod render;
mod signals;
mod sweep;

use clap::{Args, Parser, Subcommand};
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use vib_compiler::{compile_path, Compilation, Options};

/// The exit codes, as `vibc --help` lists them.
const EXIT_CODES: &str = "Exit codes:
  0    success (warnings, if any, on standard error)
  1    an error in the model, or a run that failed (what it computed is written)
  2    a bad command line (unknown option, bad value, an output path that cannot be written)
  130  interrupted by SIGINT (Ctrl-C): the results so far are written, marked incomplete
  143  stopped by SIGTERM: as for SIGINT";

#[derive(Parser)]
#[command(name = "vibc", version, about = "Compile and check acausal vibration models written in .vib", after_help = EXIT_CODES)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Compile and simulate a model with SUNDIALS IDA; write the results and a plot.
    Run {
        #[command(flatten)]
        input: Input,
        /// Where to write the results, CSV or JSON by the extension
        /// (default: `<Model>.csv` in the current directory).
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        /// Where to draw the plot, SVG or PNG by the extension (default:
        /// `<Model>.svg` in the current directory).
        #[arg(long, value_name = "FILE.svg|FILE.png")]
        plot: Option<PathBuf>,
        /// The variables to write and plot, comma-separated (default: write all, plot the states).
        #[arg(long, value_name = "A,B,...", value_delimiter = ',')]
        vars: Vec<String>,
        /// Do not draw the plot.
        #[arg(long, conflicts_with = "plot")]
        no_plot: bool,
        /// Print solver statistics.
        #[arg(long)]
        stats: bool,
        /// Print the progress to standard error about once a second, as
        /// lines (for logs; a terminal shows a progress bar anyway).
        #[arg(long)]
        progress: bool,
        #[command(flatten)]
        experiment: ExperimentArgs,
    },
    /// Linearize about an operating point: the state-space matrices A, B, C, D.
    Linearize {
        #[command(flatten)]
        input: Input,
        /// Inputs u: input connector variables (cut from what drives them) or parameters.
        #[arg(long = "input", value_name = "U", value_delimiter = ',')]
        inputs: Vec<String>,
        /// Outputs y: any variables.
        #[arg(long = "output", value_name = "Y", value_delimiter = ',')]
        outputs: Vec<String>,
        /// The operating point: `start` (the consistent initial point), `steady` (an equilibrium) or a time.
        #[arg(long, default_value = "start", value_name = "start|steady|T")]
        at: String,
        /// Hold a cut input at this value at the operating point instead of its driver's value there (repeatable).
        #[arg(long = "input-value", value_name = "U=V")]
        input_values: Vec<String>,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        experiment: ExperimentArgs,
    },
    /// Modal analysis: natural frequencies, damping ratios and mode shapes.
    Modes {
        #[command(flatten)]
        input: Input,
        /// The operating point: `start`, `steady` or a time.
        #[arg(long, default_value = "start", value_name = "start|steady|T")]
        at: String,
        /// Cut the input connector U from its driver and hold it at V at the operating point (repeatable).
        #[arg(long = "input-value", value_name = "U=V")]
        input_values: Vec<String>,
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
    },
    /// Frequency response G(jω) from an input to an output, with its peaks.
    Freqresp {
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
        /// The operating point: `start`, `steady` or a time.
        #[arg(long, default_value = "start", value_name = "start|steady|T")]
        at: String,
        /// Hold a cut input at this value at the operating point instead of its driver's value there (repeatable).
        #[arg(long = "input-value", value_name = "U=V")]
        input_values: Vec<String>,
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
    },
    /// Simulate a model over a grid of parameter values, in parallel; write one row of metrics per run and plot them.
    Sweep(sweep::SweepArgs),
    /// Export the model as an FMI 2.0 FMU (Model Exchange and Co-Simulation).
    ExportFmu {
        #[command(flatten)]
        input: Input,
        /// The FMU to write.
        #[arg(short = 'o', long = "out", value_name = "FILE.fmu")]
        out: PathBuf,
        /// The FMI interface: `cs` (Co-Simulation), `me` (Model Exchange) or `both`.
        #[arg(long, default_value = "both", value_name = "cs|me|both")]
        kind: String,
        /// The FMI version (2).
        #[arg(long, default_value_t = 2)]
        fmi: u32,
    },
    /// Parse, instantiate and flatten a model and check that it is balanced.
    Check {
        #[command(flatten)]
        input: Input,
    },
    /// Print the flat model (every scalar variable and equation, with
    /// origins), or with `--stage reduced` the index-reduced, sorted system.
    Flatten {
        #[command(flatten)]
        input: Input,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
        /// Which stage's output to print.
        #[arg(long, value_enum, default_value_t = Stage::Flat)]
        stage: Stage,
    },
}

#[derive(Copy, Clone, PartialEq, Eq, clap::ValueEnum)]
enum Stage {
    /// The flat model, before any structural analysis.
    Flat,
    /// After alias elimination, index reduction, state selection and BLT.
    Reduced,
}

/// Overrides of the model's `experiment` annotation.
#[derive(Args, Clone, Copy, Default)]
struct ExperimentArgs {
    /// Start time (default: the model's StartTime, else 0).
    #[arg(long, value_name = "T0", allow_negative_numbers = true)]
    start_time: Option<f64>,
    /// Stop time (default: the model's StopTime, else start + 1).
    #[arg(long, value_name = "T", allow_negative_numbers = true)]
    stop_time: Option<f64>,
    /// Output interval (default: the model's Interval, else 500 intervals).
    #[arg(long, value_name = "DT", allow_negative_numbers = true)]
    interval: Option<f64>,
    /// Relative tolerance (default: the model's Tolerance, else 1e-6).
    #[arg(long, value_name = "RTOL")]
    tol: Option<f64>,
    /// Absolute tolerance of the variables without a `nominal` (default
    /// 1e-8); a variable with a `nominal` gets RTOL·|nominal|.
    #[arg(long, value_name = "ATOL")]
    atol: Option<f64>,
    /// A variable outside its `min`/`max` during the run is an error that
    /// stops it (E0503), not a warning (W0503).
    #[arg(long)]
    strict_bounds: bool,
    /// Record every internal step of the integrator instead of the output
    /// interval.
    #[arg(long)]
    every_step: bool,
}

impl ExperimentArgs {
    /// The experiment: the model's annotation with these overrides, checked.
    fn apply(
        &self,
        model: &vib_compiler::flatten::flat::FlatModel,
    ) -> Result<vib_runtime::simulate::Experiment, String> {
        let mut exp = vib_runtime::simulate::Experiment::of(model);
        let default_span = model.experiment.stop_time.is_none() && self.stop_time.is_none();
        if let Some(t0) = self.start_time {
            exp.start = t0;
            if default_span {
                exp.stop = t0 + 1.0;
            }
        }
        if let Some(t) = self.stop_time {
            exp.stop = t;
        }
        exp.interval = match (self.interval, model.experiment.interval) {
            (Some(dt), _) | (None, Some(dt)) => dt,
            (None, None) => (exp.stop - exp.start) / 500.0,
        };
        if let Some(tol) = self.tol {
            exp.solver.rtol = tol;
        }
        if let Some(atol) = self.atol {
            if !(atol > 0.0 && atol.is_finite()) {
                return Err(format!("the absolute tolerance must be positive (it is {atol})"));
            }
            exp.solver.atol = atol;
        }
        exp.every_step = self.every_step;
        exp.strict_bounds = self.strict_bounds;
        let finite = [exp.start, exp.stop, exp.interval, exp.solver.rtol].iter().all(|x| x.is_finite());
        if !finite || exp.stop <= exp.start {
            return Err(format!("the stop time ({}) must be after the start time ({})", exp.stop, exp.start));
        }
        if exp.interval <= 0.0 || (exp.stop - exp.start) / exp.interval > 1e8 {
            return Err(format!(
                "the output interval must be positive and give at most 10^8 points (it is {})",
                exp.interval
            ));
        }
        if !(exp.solver.rtol > 0.0 && exp.solver.rtol < 1.0) {
            return Err(format!("the tolerance must be between 0 and 1 (it is {})", exp.solver.rtol));
        }
        Ok(exp)
    }
}

#[derive(Args, Clone)]
struct Input {
    /// The .vib model file.
    file: PathBuf,
    /// The class to compile (default: the last non-package class in the file).
    #[arg(long, value_name = "NAME")]
    model: Option<String>,
    /// Override a parameter, e.g. `--set spring.c=2000`, or a start value,
    /// e.g. `--set mass.s.start=0.1` (repeatable).
    #[arg(long = "set", value_name = "NAME=VALUE")]
    set: Vec<String>,
    /// Print the time each compiler stage took to standard error.
    #[arg(long)]
    timings: bool,
}

impl Input {
    /// Compiles, and for a balanced model runs the structural stages; their
    /// diagnostics join the compilation's.
    fn compile_reduced(&self) -> (Compilation, Option<vib_compiler::structure::reduced::ReducedSystem>) {
        let mut c = self.compile();
        let reduced = match (&c.model, c.balanced) {
            (Some(model), true) => {
                let mut diags = Vec::new();
                let r = vib_compiler::structure::reduced::reduce_model(model, &mut diags);
                c.diagnostics.append(&mut diags);
                match r {
                    Ok(r) => Some(r),
                    Err(d) => {
                        c.diagnostics.push(d);
                        None
                    }
                }
            }
            _ => None,
        };
        (c, reduced)
    }

    fn compile(&self) -> Compilation {
        let opts = Options { model: self.model.clone(), overrides: self.set.clone() };
        let c = compile_path(&self.file, &opts);
        if self.timings {
            for (stage, t) in &c.timings {
                eprintln!("{stage:>12}: {:9.3} ms", t.as_secs_f64() * 1e3);
            }
        }
        c
    }
}

/// The compiler recurses on nesting depth; a large stack lets pathological
/// input reach the compiler's own depth limits instead of overflowing.
const STACK_SIZE: usize = 1 << 30;

fn main() -> ExitCode {
    let cli = Cli::parse();
    let worker = std::thread::Builder::new().stack_size(STACK_SIZE).spawn(move || {
        let code = run(cli);
        // Everything is written and flushed: exit without spending time on
        // freeing a large model piece by piece.
        std::process::exit(code as i32)
    });
    match worker.map(|h| h.join()) {
        Ok(Ok(())) => ExitCode::SUCCESS,
        _ => {
            eprintln!("vibc: internal error (this is a bug; please report it with the model that caused it)");
            ExitCode::from(101)
        }
    }
}

fn run(cli: Cli) -> u8 {
    match cli.command {
        Command::Run { input, out, plot, vars, no_plot, stats, progress, experiment } => {
            let vars: Vec<String> = vars.iter().map(|v| v.trim().to_string()).filter(|v| !v.is_empty()).collect();
            let plot = if no_plot { Plot::None } else { plot.map(Plot::To).unwrap_or(Plot::Default) };
            simulate(&input, out, plot, &vars, Report { stats, progress }, experiment)
        }
        Command::Linearize { input, inputs, outputs, at, input_values, json, experiment } => {
            analysis::linearize(&input, experiment, &inputs, &outputs, &analysis::Point { at, input_values }, json)
        }
        Command::Modes { input, at, input_values, count, near, json, plot, experiment } => {
            let (point, wanted) = (analysis::Point { at, input_values }, analysis::Wanted { count, near });
            analysis::modes(&input, experiment, &point, wanted, json, plot)
        }
        Command::Freqresp { input, u, y, from, to, points, linear, at, input_values, out, plot, json, experiment } => {
            analysis::freqresp(
                &input,
                experiment,
                &u,
                &y,
                (from, to, points, linear),
                &analysis::Point { at, input_values },
                out,
                plot,
                json,
            )
        }
        Command::Sweep(args) => sweep::sweep(&args),
        Command::ExportFmu { input, out, kind, fmi } => export_fmu(&input, &out, &kind, fmi),
        Command::Check { input } => {
            let c = input.compile();
            render::diagnostics(&c);
            if c.has_errors() {
                return 1;
            }
            let Some(model) = &c.model else { return 1 };
            let s = model.summary();
            let text = render::summary_paragraph(model, &input.file.display().to_string(), &s, c.balanced) + "\n";
            if emit(&text) {
                0
            } else {
                1
            }
        }
        Command::Flatten { input, json, stage: Stage::Reduced } => {
            let (c, reduced) = input.compile_reduced();
            render::diagnostics(&c);
            let Some(r) = reduced else { return 1 };
            let text = if json {
                let mut s = serde_json::to_string_pretty(&r.to_json()).unwrap_or_default();
                s.push('\n');
                s
            } else {
                r.to_text()
            };
            if emit(&text) {
                0
            } else {
                1
            }
        }
        Command::Flatten { input, json, stage: Stage::Flat } => {
            let c = input.compile();
            render::diagnostics(&c);
            // An unbalanced model still flattens; the errors explain why it
            // cannot be simulated.
            let Some(model) = &c.model else { return 1 };
            let text = if json {
                let mut s = serde_json::to_string_pretty(&model.to_json(&c.sources)).unwrap_or_default();
                s.push('\n');
                s
            } else {
                model.to_text()
            };
            if !emit(&text) || c.has_errors() {
                1
            } else {
                0
            }
        }
    }
}

/// `vibc export-fmu`.
fn export_fmu(input: &Input, out: &std::path::Path, kind: &str, fmi: u32) -> u8 {
    if fmi != 2 {
        eprintln!("error: --fmi {fmi}: only FMI 2.0 is supported");
        return 2;
    }
    if !matches!(kind, "cs" | "me" | "both") {
        eprintln!("error: --kind {kind}: `cs`, `me` or `both`");
        return 2;
    }
    let (c, reduced) = input.compile_reduced();
    render::diagnostics(&c);
    let (Some(model), Some(system)) = (c.model, reduced) else { return 1 };
    let compiled = vib_runtime::Compiled { model, system };
    let (me, cs) = (kind != "cs", kind != "me");
    let interfaces = match kind {
        "cs" => "Co-Simulation",
        "me" => "Model Exchange",
        _ => "Model Exchange and Co-Simulation",
    };
    match fmu::export(&compiled, out, me, cs) {
        Ok(()) => {
            if emit(&format!("wrote {} (FMI 2.0 {interfaces})\n", out.display())) {
                0
            } else {
                1
            }
        }
        Err(e) => {
            eprintln!("error: {e}");
            1
        }
    }
}

/// Writes `text` to standard output; false if that failed (a closed pipe).
fn emit(text: &str) -> bool {
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes()).and_then(|_| out.flush()).is_ok()
}

type Run = (Compilation, Option<vib_compiler::structure::reduced::ReducedSystem>, Settings);

/// The `--set` values applied at run time, as an experiment's parameter and
/// start overrides.
#[derive(Clone, Default)]
struct Settings {
    parameters: Vec<(vib_compiler::flatten::flat::VarId, f64)>,
    starts: Vec<(vib_compiler::flatten::flat::VarId, f64)>,
}

impl Settings {
    fn apply(&self, exp: &mut vib_runtime::simulate::Experiment) {
        exp.parameters = self.parameters.clone();
        exp.starts = self.starts.clone();
    }
}

/// Compiles for `vibc run`. `--set` values that are numbers for
/// non-structural parameters, or for `x.start` of a variable whose start
/// value the initialization uses, are applied at run time to the model
/// compiled once with its own values; anything else (structural
/// parameters, expressions, unknown names, whose diagnostics the compiler
/// gives) compiles with the overrides as modifiers.
fn compile_for_run(input: &Input) -> Run {
    let numeric: Option<Vec<(String, f64)>> = input
        .set
        .iter()
        .map(|s| {
            let (name, value) = s.split_once('=')?;
            Some((name.trim().to_string(), value.trim().parse::<f64>().ok().filter(|x| x.is_finite())?))
        })
        .collect();
    if let (Some(numeric), false) = (numeric, input.set.is_empty()) {
        let plain = Input { set: Vec::new(), ..input.clone() };
        let (c, reduced) = plain.compile_reduced();
        if let (Some(model), Some(sys), false) = (&c.model, &reduced, c.has_errors()) {
            let settings: Option<Vec<_>> =
                numeric.iter().map(|(n, x)| run_time_setting(model, sys, n, *x).map(|s| (s, *x))).collect();
            if let Some(settings) = settings {
                let (parameters, starts) = vib_runtime::parameters::split(&settings);
                return (c, reduced, Settings { parameters, starts });
            }
        }
    }
    let (c, reduced) = input.compile_reduced();
    (c, reduced, Settings::default())
}

/// `NAME=VALUE` as a run-time setting, if it is one: a non-structural
/// Real or Integer parameter given a value of its type (Booleans are
/// written `true`/`false`, which the compiler takes), or a start value.
fn run_time_setting(
    model: &vib_compiler::flatten::flat::FlatModel,
    sys: &vib_compiler::structure::reduced::ReducedSystem,
    name: &str,
    x: f64,
) -> Option<vib_runtime::parameters::Setting> {
    use vib_runtime::parameters::{check_value, setting, Setting};
    match setting(model, sys, name).ok()? {
        Setting::Parameter(v) if model.var(v).ty == vib_compiler::flatten::flat::ScalarType::Boolean => None,
        Setting::Parameter(v) => check_value(model, v, x).ok().map(|_| Setting::Parameter(v)),
        s => Some(s),
    }
}

/// Where `vibc run` draws its plot.
enum Plot {
    /// `<Model>.svg` in the current directory.
    Default,
    To(PathBuf),
    /// `--no-plot`.
    None,
}

/// `vibc run`: compile, reduce, simulate, write the results and a plot.
/// The output paths are checked before anything is computed; a failed or
/// interrupted run still writes what it computed, and says why.
/// What `vibc run` prints besides the files it writes.
#[derive(Clone, Copy)]
struct Report {
    /// Solver statistics at the end.
    stats: bool,
    /// Progress lines on standard error.
    progress: bool,
}

fn simulate(
    input: &Input,
    out: Option<PathBuf>,
    plot: Plot,
    vars: &[String],
    report: Report,
    experiment: ExperimentArgs,
) -> u8 {
    let bad_path = |e: String| {
        eprintln!("error[E0506]: {e}");
        2
    };
    if let Some(p) = &out {
        if let Err(e) = outputs::check(p, &["csv", "json"], "--out") {
            return bad_path(e);
        }
    }
    if let Plot::To(p) = &plot {
        if let Err(e) = outputs::check(p, &["svg", "png"], "--plot") {
            return bad_path(e);
        }
    }
    let (c, reduced, settings) = compile_for_run(input);
    render::diagnostics(&c);
    let (Some(model), Some(sys)) = (&c.model, reduced) else { return 1 };
    // Check the requested variables before spending time on the run.
    for v in vars {
        if !model.variables.iter().any(|x| &x.name == v) {
            let names: Vec<&str> = model.variables.iter().map(|x| x.name.as_str()).collect();
            let hint = vib_compiler::diagnostic::did_you_mean(v, names.iter().copied())
                .map(|b| format!("; did you mean `{b}`?"))
                .unwrap_or_default();
            eprintln!("error: --vars: the model has no variable `{v}`{hint}");
            return 1;
        }
    }
    // Plotted by default: the states (up to 8), the variables that carry the motion.
    let states: Vec<String> =
        sys.states.iter().filter(|s| s.order == 0).map(|s| model.var(s.var).name.clone()).take(8).collect();
    let mut exp = match experiment.apply(model) {
        Ok(e) => e,
        Err(e) => {
            eprintln!("error: {e}");
            return 2;
        }
    };
    settings.apply(&mut exp);
    if !vars.is_empty() {
        exp.variables = Some(vars.to_vec());
    }
    // The paths given were checked before compiling; the defaults, which
    // need the model's name, are checked now.
    let path = match out {
        Some(p) => p,
        None => {
            let p = PathBuf::from(format!("{}.csv", model.name));
            if let Err(e) = outputs::check(&p, &["csv", "json"], "--out") {
                return bad_path(e);
            }
            p
        }
    };
    let plot_path = match plot {
        Plot::Default => {
            let p = PathBuf::from(format!("{}.svg", model.name));
            if let Err(e) = outputs::check(&p, &["svg", "png"], "--plot") {
                return bad_path(e);
            }
            Some(p)
        }
        Plot::To(p) => Some(p),
        Plot::None => None,
    };
    warn_if_large(model, &sys, &exp, vars);
    let cancel = signals::cancel_on_signals();
    exp.cancel = Some(cancel.clone());
    let started = std::time::Instant::now();
    // A progress bar on a terminal, once a run has taken a second.
    let terminal = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let mut bar: Option<indicatif::ProgressBar> = None;
    let span = (exp.stop - exp.start).max(1e-300);
    let mut last_line = 0.0f64;
    let mut progress = |t: f64| {
        let elapsed = started.elapsed().as_secs_f64();
        if report.progress && !terminal && elapsed >= last_line + 1.0 {
            last_line = elapsed;
            eprintln!("progress: t = {t} of {} ({:.0} %, {elapsed:.0} s)", exp.stop, 100.0 * (t - exp.start) / span);
        }
        if !terminal || elapsed < 1.0 {
            return;
        }
        let b = bar.get_or_insert_with(|| {
            let b = indicatif::ProgressBar::new(1000);
            if let Ok(style) =
                indicatif::ProgressStyle::with_template("{spinner} simulating [{bar:40}] t = {msg} ({eta} left)")
            {
                b.set_style(style.progress_chars("=> "));
            }
            b
        });
        b.set_position((1000.0 * (t - exp.start) / span) as u64);
        b.set_message(format!("{t:.4}"));
    };
    let outcome = vib_runtime::simulate::simulate_with_progress(model, sys, &exp, &mut progress);
    if let Some(b) = bar.take() {
        b.finish_and_clear();
    }
    let (mut results, failure) = match outcome {
        Ok(r) => (r, None),
        Err(f) => (f.partial, Some(f.error)),
    };
    let wall = started.elapsed();
    render::run_diagnostics(&c.sources, &results.warnings);
    let interrupted = failure.as_ref().is_some_and(|e| e.is_interrupt());
    if results.times.is_empty() {
        if let Some(e) = failure {
            render::run_diagnostics(&c.sources, std::slice::from_ref(&*e.diagnostic));
            eprintln!("vibc: nothing was computed");
        }
        return if interrupted { signals::exit_code(&cancel) } else { 1 };
    }
    if !vars.is_empty() {
        results = results.select(vars);
    }
    if let Err(e) = write_results(&path, &model.name, &results, wall.as_secs_f64()) {
        eprintln!("vibc: cannot write `{}`: {e}", path.display());
        return 1;
    }
    let end = results.times.last().copied().unwrap_or(exp.start);
    // Standard output is collected and written once by `emit`, which
    // survives a closed pipe (`vibc run … | head`).
    let incomplete = if failure.is_some() { ", incomplete" } else { "" };
    let mut text = format!(
        "wrote {} ({} variables, {} points, t = {} to {end}{incomplete})\n",
        path.display(),
        results.names.len(),
        results.times.len(),
        exp.start
    );
    let unit_of =
        |n: &str| model.variables.iter().find(|v| v.name == n).and_then(|v| v.unit.as_deref().map(String::from));
    let plotted = if vars.is_empty() { &states[..] } else { vars };
    let mut plot_failed = false;
    if let Some(plot_path) = &plot_path {
        match plot::plot(plot_path, &model.name, &results, plotted, &unit_of) {
            Ok(()) => text += &format!("plotted {}\n", plot_path.display()),
            Err(e) => {
                eprintln!("error: cannot draw `{}`: {e}", plot_path.display());
                plot_failed = true;
            }
        }
    }
    if report.stats {
        let s = &results.stats;
        text += &format!(
            "steps {}, residual evaluations {}, Jacobian evaluations {}, error test failures {}, convergence failures {}, events {}, wall time {:.3} s\n",
            s.steps, s.residual_evals, s.jacobian_evals, s.error_test_failures, s.convergence_failures, results.events, wall.as_secs_f64()
        );
    }
    let printed = emit(&text);
    let code = match failure {
        None => u8::from(plot_failed),
        Some(e) => {
            render::run_diagnostics(&c.sources, std::slice::from_ref(&*e.diagnostic));
            eprintln!("vibc: the results up to t = {end} are in `{}` (incomplete)", path.display());
            if interrupted {
                signals::exit_code(&cancel)
            } else {
                1
            }
        }
    };
    code.max(if printed { 0 } else { 1 })
}

/// Writes the results as CSV or JSON by the extension of `path`.
fn write_results(
    path: &std::path::Path,
    model: &str,
    results: &vib_runtime::simulate::Results,
    wall: f64,
) -> std::io::Result<()> {
    let file = std::fs::File::create(path)?;
    let mut w = std::io::BufWriter::new(file);
    if path.extension().is_some_and(|e| e == "json") {
        serde_json::to_writer_pretty(&mut w, &results_json(model, results, wall)).map_err(std::io::Error::other)?;
        w.write_all(b"\n")?;
    } else {
        results.write_csv(&mut w)?;
    }
    w.flush()
}

/// Warns (W0504) before a run whose results would be larger than 100 MB.
fn warn_if_large(
    model: &vib_compiler::FlatModel,
    sys: &vib_compiler::structure::reduced::ReducedSystem,
    exp: &vib_runtime::simulate::Experiment,
    vars: &[String],
) {
    if exp.every_step {
        return;
    }
    let columns = if vars.is_empty() {
        sys.outputs.iter().filter(|(_, o)| !matches!(o, vib_compiler::structure::reduced::Output::Parameter(_))).count()
    } else {
        vars.len()
    };
    let points = ((exp.stop - exp.start) / exp.interval).round() + 1.0;
    let bytes = outputs::estimated_csv_bytes(points, columns);
    if bytes > outputs::LARGE_OUTPUT {
        eprintln!(
            "warning[W0504]: the results of `{}` will be about {:.0} MB ({points} points of {columns} variables)\n  = help: write only the variables you need with `--vars a,b,…`, or a longer `--interval`",
            model.name,
            bytes / 1e6
        );
    }
}

/// The JSON form of results: the time axis, one array per variable, and
/// the solver statistics.
fn results_json(model: &str, r: &vib_runtime::simulate::Results, wall: f64) -> serde_json::Value {
    let mut vars = serde_json::Map::new();
    for (k, n) in r.names.iter().enumerate() {
        vars.insert(n.clone(), serde_json::json!(r.rows().map(|row| row[k]).collect::<Vec<_>>()));
    }
    let s = &r.stats;
    serde_json::json!({
        "model": model,
        "time": r.times,
        "variables": vars,
        "stats": {
            "steps": s.steps,
            "residual_evals": s.residual_evals,
            "jacobian_evals": s.jacobian_evals,
            "error_test_failures": s.error_test_failures,
            "convergence_failures": s.convergence_failures,
            "events": r.events,
            "wall_time_s": wall,
        },
    })
}
