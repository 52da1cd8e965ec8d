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
use crate::{emit, outputs, plot, render, signals, ExperimentArgs, FlatEquations, Input};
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
pub(crate) fn compile_for_run(input: &Input, equations: FlatEquations) -> Run {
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
        let c = plain.compile();
        // Each setting is judged once, on the flat model: when a parameter
        // is structural (an array's size), the model with its own values
        // is not reduced only to be thrown away; a start value's role
        // alone needs the reduced system.
        let judged: Option<Vec<(Judged, f64)>> = match (&c.model, c.has_errors()) {
            (Some(model), false) => numeric.iter().map(|(n, x)| judge(model, n, *x).map(|j| (j, *x))).collect(),
            _ => None,
        };
        if let Some(judged) = judged {
            let (c, reduced) = plain.reduce_timed(c, equations);
            if let (Some(model), Some(sys), false) = (&c.model, &reduced, c.has_errors()) {
                use vib_runtime::Setting;
                let settings: Option<Vec<_>> = judged
                    .iter()
                    .map(|(j, x)| match j {
                        Judged::Parameter(v) => Some((Setting::Parameter(*v), *x)),
                        Judged::Start(var) => vib_runtime::parameters::start_role(model, sys, var)
                            .ok()
                            .map(|(id, role)| (Setting::Start(id, role), *x)),
                    })
                    .collect();
                if let Some(settings) = settings {
                    let (parameters, starts) = vib_runtime::parameters::split(&settings);
                    return (c, reduced, Settings { parameters, starts });
                }
            }
        }
    }
    let (c, reduced) = input.reduce_timed(input.compile(), equations);
    (c, reduced, Settings::default())
}

/// A `--set NAME=VALUE` that can be made at run time, as the flat model
/// tells it: a parameter's value, or the start value of variable `x`
/// (`NAME` = `x.start`), whose role the reduced system tells.
enum Judged<'n> {
    Parameter(vib_compiler::VarId),
    Start(&'n str),
}

/// `NAME=VALUE` judged on the flat model: a start value, or a
/// non-structural Real or Integer parameter given a value of its type
/// (Booleans are written `true`/`false`, which the compiler takes);
/// `None` for anything else.
fn judge<'n>(model: &vib_compiler::FlatModel, name: &'n str, x: f64) -> Option<Judged<'n>> {
    use vib_runtime::parameters::{check_value, settable, start_of};
    if let Some(var) = start_of(model, name) {
        return Some(Judged::Start(var));
    }
    let v = settable(model, name).ok()?;
    let boolean = model.var(v).ty == vib_compiler::ScalarType::Boolean;
    (!boolean && check_value(model, v, x).is_ok()).then_some(Judged::Parameter(v))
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
    // The flat equations were the reduction's input, not the run's (the
    // reduced system keeps each equation's origin): dropped by the
    // reduction once read, before its memory peaks.
    let (mut c, reduced, settings) = compile_for_run(&args.input, FlatEquations::Drop);
    render::diagnostics(&c);
    if let (Some(model), Some(_)) = (c.model.as_mut(), &reduced) {
        model.initial_equations = Vec::new();
    }
    // The run owns the flat model: it is dropped, with the reduced
    // system, once the run has been initialized (`run_once`).
    let (Some(model), Some(sys)) = (c.model.take(), reduced) else { return Err(CliError::reported(1)) };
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
    let mut exp = args.experiment.apply(&model).map_err(CliError::usage)?;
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
    warn_if_large(&model, &sys, &exp, vars);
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
    // CSV is written as the run goes (its memory does not grow with the
    // output); JSON, whose columns are arrays, once the run has ended.
    let plotted: Vec<String> = if vars.is_empty() { states.clone() } else { vars.to_vec() };
    let mut csv = if plot::extension(&path).as_deref() == Some("json") {
        None
    } else {
        Some(CsvStream::new(&path, vars, plot_path.as_ref().map(|_| &plotted[..])))
    };
    // What is written and drawn after the run, of the model it drops
    // (the units only when there is a plot to label).
    let name = model.name.clone();
    let units: std::collections::HashMap<String, std::sync::Arc<str>> = plotted
        .iter()
        .filter(|_| plot_path.is_some())
        .filter_map(|n| model.variables.iter().find(|v| &v.name == n).and_then(|v| Some((n.clone(), v.unit.clone()?))))
        .collect();
    let outcome = match csv.as_mut() {
        Some(stream) => {
            let mut take = |r: &mut vib_runtime::Results| {
                if !stream.take(r, true) {
                    cancel.cancel();
                }
            };
            vib_runtime::run_once(model, sys, &exp, &mut progress, Some(&mut take))
        }
        None => vib_runtime::run_once(model, sys, &exp, &mut progress, None),
    };
    if let Some(b) = bar.take() {
        b.finish_and_clear();
    }
    let (mut results, mut failure) = match outcome {
        Ok(r) => (r, None),
        Err(f) => (f.partial, Some(f.error)),
    };
    let wall = started.elapsed();
    render::run_diagnostics(&c.sources, &results.warnings);
    if let Some(stream) = csv.as_mut() {
        stream.take(&mut results, false);
        if let Some(e) = stream.finish() {
            // A run stopped because its rows could not be written: that is
            // the error to report, not the interruption it caused.
            if failure.as_ref().is_some_and(|f| f.is_interrupt()) {
                failure = None;
            }
            if let Some(f) = failure {
                render::run_diagnostics(&c.sources, std::slice::from_ref(&*f.diagnostic));
            }
            return Err(CliError::io(format!("cannot write `{}`: {e}", path.display())));
        }
    }
    let interrupted = failure.as_ref().is_some_and(|e| e.is_interrupt());
    let failed_code = if interrupted { signals::exit_code(&cancel) } else { 1 };
    let rows = csv.as_ref().map_or(results.times.len(), |s| s.written);
    if rows == 0 {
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
    let (columns, end) = match csv.take() {
        Some(stream) => {
            let end = stream.last_time.unwrap_or(exp.start);
            let columns = stream.chosen.as_ref().map_or(0, Vec::len);
            // What the plot draws: the plotted columns, kept as they went
            // (with the run's statistics and end).
            let mut plotted = stream.plotted;
            plotted.stats = results.stats.clone();
            plotted.events = results.events;
            plotted.terminated = results.terminated.take();
            results = plotted;
            (columns, end)
        }
        None => {
            write_results(&path, &name, &results, wall.as_secs_f64())
                .map_err(|e| CliError::io(format!("cannot write `{}`: {e}", path.display())))?;
            (results.names.len(), results.times.last().copied().unwrap_or(exp.start))
        }
    };
    // Standard output is collected and written once by `emit`, which
    // survives a closed pipe (`vibc run … | head`).
    let incomplete = if failure.is_some() { ", incomplete" } else { "" };
    let mut text = format!(
        "wrote {} ({columns} variables, {rows} points, t = {} to {end}{incomplete})\n",
        path.display(),
        exp.start
    );
    if let Some(p) = &args.events {
        text += &format!("wrote {} ({} events)\n", p.display(), results.event_log.len());
    }
    if let Some((t, message)) = &results.terminated {
        text += &format!("terminated at t = {t}: {message}\n");
    }
    let unit_of = |n: &str| units.get(n).map(|u| u.to_string());
    let mut plot_failed = false;
    if let Some(plot_path) = &plot_path {
        match plot::plot(plot_path, &name, &results, &plotted, &unit_of) {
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

/// The rows of a run written to a CSV file as they are computed: the
/// chosen columns (all, or `--vars` in their order), and the plotted
/// columns kept in memory for the plot.
struct CsvStream {
    path: PathBuf,
    /// The file, opened at the first rows (a run that computes nothing
    /// leaves an earlier file of that name as it was).
    out: Option<std::io::BufWriter<std::fs::File>>,
    /// The columns written (indices into the run's names), known at the
    /// first rows; `None` before.
    chosen: Option<Vec<usize>>,
    plotted_chosen: Vec<usize>,
    vars: Vec<String>,
    plotted_names: Vec<String>,
    /// The rows written, and the last one's time.
    written: usize,
    last_time: Option<f64>,
    /// Whether a plot is drawn: then `plotted` keeps every row's time and
    /// plotted columns; without one it keeps nothing.
    plotting: bool,
    /// The plotted columns of every row, for the plot.
    plotted: vib_runtime::Results,
    line: String,
    error: Option<std::io::Error>,
}

impl CsvStream {
    fn new(path: &std::path::Path, vars: &[String], plotted: Option<&[String]>) -> CsvStream {
        CsvStream {
            plotting: plotted.is_some(),
            path: path.to_path_buf(),
            out: None,
            chosen: None,
            plotted_chosen: Vec::new(),
            vars: vars.to_vec(),
            plotted_names: plotted.unwrap_or_default().to_vec(),
            written: 0,
            last_time: None,
            plotted: vib_runtime::Results::default(),
            line: String::new(),
            error: None,
        }
    }

    /// Writes the rows of `r` and takes them out of it, all but the last
    /// when `keep_last` (the run may still replace it); false once a write
    /// failed (the run should stop).
    fn take(&mut self, r: &mut vib_runtime::Results, keep_last: bool) -> bool {
        if self.error.is_some() {
            return false;
        }
        let n = if keep_last { r.times.len().saturating_sub(1) } else { r.times.len() };
        if n == 0 {
            return true;
        }
        if self.chosen.is_none() {
            let index = |names: &[String]| -> Vec<usize> {
                names.iter().filter_map(|v| r.names.iter().position(|n| n == v)).collect()
            };
            let chosen = if self.vars.is_empty() { (0..r.names.len()).collect() } else { index(&self.vars) };
            let names: Vec<String> = chosen.iter().map(|k| r.names[*k].clone()).collect();
            // No names to plot: the plot draws the first columns
            // (`plot::plot`), so those are kept.
            self.plotted_chosen = if self.plotted_names.is_empty() {
                (0..r.names.len().min(plot::DEFAULT_LINES)).collect()
            } else {
                index(&self.plotted_names)
            };
            self.plotted =
                vib_runtime::Results::with_names(self.plotted_chosen.iter().map(|k| r.names[*k].clone()).collect());
            self.chosen = Some(chosen);
            let opened = std::fs::File::create(&self.path).map(std::io::BufWriter::new).and_then(|mut out| {
                vib_runtime::Results::write_csv_header(&names, &mut out)?;
                Ok(out)
            });
            match opened {
                Ok(out) => self.out = Some(out),
                Err(e) => {
                    self.error = Some(e);
                    return false;
                }
            }
        }
        let chosen = self.chosen.as_deref().unwrap_or_default();
        let Some(out) = self.out.as_mut() else { return false };
        let (line, plotted, plotted_chosen, plotting) =
            (&mut self.line, &mut self.plotted, &self.plotted_chosen, self.plotting);
        let (mut failed, mut last_time) = (None, None);
        r.drain_front(n, &mut |t, row| {
            if failed.is_none() {
                if let Err(e) = vib_runtime::Results::write_csv_row(t, chosen.iter().map(|k| row[*k]), line, out) {
                    failed = Some(e);
                }
            }
            if plotting {
                plotted.push(t, plotted_chosen.iter().map(|k| row[*k]));
            }
            last_time = Some(t);
        });
        self.written += n;
        self.last_time = last_time.or(self.last_time);
        if let Some(e) = failed {
            self.error = Some(e);
            return false;
        }
        true
    }

    /// Flushes the file; the first write error, if there was one.
    fn finish(&mut self) -> Option<std::io::Error> {
        if let (None, Some(out)) = (&self.error, self.out.as_mut()) {
            if let Err(e) = out.flush() {
                self.error = Some(e);
            }
        }
        self.error.take()
    }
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
        sys.outputs.iter().filter(|o| !matches!(o, vib_compiler::Output::Parameter(_))).count()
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
