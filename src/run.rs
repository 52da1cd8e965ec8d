//! `vibc run`: compile, reduce, simulate; write the results (CSV or
//! JSON) and a plot; and the compilation for a run that `linearize`,
//! `modes`, `freqresp` and `sweep` share (`--set` values applied at run
//! time where they can be).
//!
//! In: the command line's `RunArgs`. Out: the files it names, a summary
//! on standard output, diagnostics and the run's warnings on standard
//! error, a `CliError` for the exit code.
//!
//! Must not: write anything before the output paths are checked; lose
//! what a failed or interrupted run computed.

use crate::error::{CliError, CliResult};
use crate::{emit, outputs, plot, render, signals, ExperimentArgs, Input};
use clap::Args;
use std::io::Write;
use std::path::PathBuf;
use vib_compiler::Compilation;

/// `vibc run`.
#[derive(Args)]
pub struct RunArgs {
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
    /// Write the event log to this JSON file: for every event its time,
    /// what caused it (the relations that crossed), the `when` conditions
    /// that fired and the variables that changed, before and after.
    #[arg(long, value_name = "FILE.json")]
    events: Option<PathBuf>,
    /// Print the progress to standard error about once a second, as
    /// lines (for logs; a terminal shows a progress bar anyway).
    #[arg(long)]
    progress: bool,
    #[command(flatten)]
    experiment: ExperimentArgs,
}

pub(crate) type Run = (Compilation, Option<vib_compiler::ReducedSystem>, Settings);

/// The `--set` values applied at run time, as an experiment's parameter and
/// start overrides.
#[derive(Clone, Default)]
pub(crate) struct Settings {
    parameters: Vec<(vib_compiler::VarId, f64)>,
    starts: Vec<(vib_compiler::VarId, f64)>,
}

impl Settings {
    pub(crate) fn apply(&self, exp: &mut vib_runtime::Experiment) {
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
pub(crate) fn compile_for_run(input: &Input) -> Run {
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
    model: &vib_compiler::FlatModel,
    sys: &vib_compiler::ReducedSystem,
    name: &str,
    x: f64,
) -> Option<vib_runtime::Setting> {
    use vib_runtime::parameters::{check_value, setting};
    use vib_runtime::Setting;
    match setting(model, sys, name).ok()? {
        Setting::Parameter(v) if model.var(v).ty == vib_compiler::ScalarType::Boolean => None,
        Setting::Parameter(v) => check_value(model, v, x).ok().map(|_| Setting::Parameter(v)),
        s => Some(s),
    }
}

/// `vibc run`: compile, reduce, simulate, write the results and a plot.
/// The output paths are checked before anything is computed; a failed or
/// interrupted run still writes what it computed, and says why.
pub fn run(args: &RunArgs) -> CliResult {
    let vars: Vec<String> = args.vars.iter().map(|v| v.trim().to_string()).filter(|v| !v.is_empty()).collect();
    let vars = &vars[..];
    if let Some(p) = &args.out {
        outputs::check(p, &["csv", "json"], "--out").map_err(CliError::bad_path)?;
    }
    if let (Some(p), false) = (&args.plot, args.no_plot) {
        outputs::check(p, &["svg", "png"], "--plot").map_err(CliError::bad_path)?;
    }
    if let Some(p) = &args.events {
        outputs::check(p, &["json"], "--events").map_err(CliError::bad_path)?;
    }
    let (c, reduced, settings) = compile_for_run(&args.input);
    render::diagnostics(&c);
    let (Some(model), Some(sys)) = (&c.model, reduced) else { return Err(CliError::reported(1)) };
    // Check the requested variables before spending time on the run.
    for v in vars {
        if !model.variables.iter().any(|x| &x.name == v) {
            let names: Vec<&str> = model.variables.iter().map(|x| x.name.as_str()).collect();
            let hint = vib_compiler::diagnostic::did_you_mean(v, names.iter().copied())
                .map(|b| format!("; did you mean `{b}`?"))
                .unwrap_or_default();
            return Err(CliError::failed(format!("--vars: the model has no variable `{v}`{hint}")));
        }
    }
    // Plotted by default: the states (up to 8), the variables that carry the motion.
    let states: Vec<String> =
        sys.states.iter().filter(|s| s.order == 0).map(|s| model.var(s.var).name.clone()).take(8).collect();
    let mut exp = args.experiment.apply(model).map_err(CliError::usage)?;
    settings.apply(&mut exp);
    if !vars.is_empty() {
        exp.variables = Some(vars.to_vec());
    }
    // The paths given were checked before compiling; the defaults, which
    // need the model's name, are checked now.
    let path = match &args.out {
        Some(p) => p.clone(),
        None => {
            let p = PathBuf::from(format!("{}.csv", model.name));
            outputs::check(&p, &["csv", "json"], "--out").map_err(CliError::bad_path)?;
            p
        }
    };
    let plot_path = match (&args.plot, args.no_plot) {
        (_, true) => None,
        (Some(p), false) => Some(p.clone()),
        (None, false) => {
            let p = PathBuf::from(format!("{}.svg", model.name));
            outputs::check(&p, &["svg", "png"], "--plot").map_err(CliError::bad_path)?;
            Some(p)
        }
    };
    exp.log_events = args.events.is_some();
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
        if args.progress && !terminal && elapsed >= last_line + 1.0 {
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
    let failed_code = if interrupted { signals::exit_code(&cancel) } else { 1 };
    if results.times.is_empty() {
        if let Some(e) = failure {
            render::run_diagnostics(&c.sources, std::slice::from_ref(&*e.diagnostic));
            eprintln!("vibc: nothing was computed");
        }
        return Err(CliError::reported(failed_code));
    }
    if let Some(p) = &args.events {
        write_events(p, &results.event_log)
            .map_err(|e| CliError::io(format!("cannot write `{}`: {e}", p.display())))?;
    }
    if !vars.is_empty() {
        results = results.select(vars);
    }
    write_results(&path, &model.name, &results, wall.as_secs_f64())
        .map_err(|e| CliError::io(format!("cannot write `{}`: {e}", path.display())))?;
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
    if let Some(p) = &args.events {
        text += &format!("wrote {} ({} events)\n", p.display(), results.event_log.len());
    }
    if let Some((t, message)) = &results.terminated {
        text += &format!("terminated at t = {t}: {message}\n");
    }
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
    if args.stats {
        let s = &results.stats;
        text += &format!(
            "steps {}, residual evaluations {}, Jacobian evaluations {}, error test failures {}, convergence failures {}, events {}, wall time {:.3} s\n",
            s.steps, s.residual_evals, s.jacobian_evals, s.error_test_failures, s.convergence_failures, results.events, wall.as_secs_f64()
        );
    }
    let printed = emit(&text);
    if let Some(e) = failure {
        render::run_diagnostics(&c.sources, std::slice::from_ref(&*e.diagnostic));
        eprintln!("vibc: the results up to t = {end} are in `{}` (incomplete)", path.display());
        return Err(CliError::reported(failed_code));
    }
    if plot_failed {
        return Err(CliError::reported(1));
    }
    printed
}

/// Writes the event log as JSON: an array with one object per event.
fn write_events(path: &std::path::Path, log: &[vib_runtime::events::EventRecord]) -> std::io::Result<()> {
    let file = std::fs::File::create(path)?;
    let mut w = std::io::BufWriter::new(file);
    serde_json::to_writer_pretty(&mut w, log).map_err(std::io::Error::other)?;
    w.write_all(b"\n")?;
    w.flush()
}

/// Writes the results as CSV or JSON by the extension of `path`.
fn write_results(
    path: &std::path::Path,
    model: &str,
    results: &vib_runtime::Results,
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
    sys: &vib_compiler::ReducedSystem,
    exp: &vib_runtime::Experiment,
    vars: &[String],
) {
    if exp.every_step {
        return;
    }
    let columns = if vars.is_empty() {
        sys.outputs.iter().filter(|(_, o)| !matches!(o, vib_compiler::Output::Parameter(_))).count()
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

/// The JSON form of results (`--out FILE.json`): the time axis, one array
/// per variable (in name order), and the solver statistics.
#[derive(serde::Serialize)]
struct ResultsJson<'a> {
    model: &'a str,
    time: &'a [f64],
    variables: std::collections::BTreeMap<&'a str, Vec<f64>>,
    stats: StatsJson,
}

/// The solver statistics of [`ResultsJson`].
#[derive(serde::Serialize)]
struct StatsJson {
    steps: i64,
    residual_evals: i64,
    jacobian_evals: i64,
    error_test_failures: i64,
    convergence_failures: i64,
    events: usize,
    wall_time_s: f64,
}

fn results_json<'a>(model: &'a str, r: &'a vib_runtime::Results, wall: f64) -> ResultsJson<'a> {
    let variables =
        r.names.iter().enumerate().map(|(k, n)| (n.as_str(), r.rows().map(|row| row[k]).collect())).collect();
    let s = &r.stats;
    ResultsJson {
        model,
        time: &r.times,
        variables,
        stats: StatsJson {
            steps: s.steps,
            residual_evals: s.residual_evals,
            jacobian_evals: s.jacobian_evals,
            error_test_failures: s.error_test_failures,
            convergence_failures: s.convergence_failures,
            events: r.events,
            wall_time_s: wall,
        },
    }
}
