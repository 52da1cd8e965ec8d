//! `vibc sweep`: many simulations of one compiled model over a grid of
//! parameter values, in parallel, each reduced to metrics; a table (CSV or
//! JSON) and a plot of each metric against the first parameter.

use crate::error::{CliError, CliResult};
use crate::{render, ExperimentArgs, Input};

/// `println!` that ignores a closed standard output (`vibc sweep … | head -1`).
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}
use clap::Args;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use vib_runtime::sweep::{Grid, Metric, Shard, ShardFile, Statistic, Sweep, Table};
use vib_runtime::Compiled;

#[derive(Args)]
pub struct SweepArgs {
    #[command(flatten)]
    input: Option<Input>,
    /// A swept parameter: `NAME=START:STOP:COUNT` (COUNT evenly spaced
    /// values, both ends included), `NAME=START:STOP:COUNT:log` (a
    /// logarithmic scale) or `NAME=V1,V2,...`; several form the Cartesian
    /// product (the first varies slowest). `NAME` is a parameter (a
    /// structural one, such as an array size, compiles the model again for
    /// each of its values), or `x.start` for the start value of a variable.
    #[arg(long = "param", value_name = "NAME=START:STOP:COUNT", required_unless_present = "merge")]
    params: Vec<String>,
    /// A metric of each run: `max(EXPR)`, `min`, `mean`, `rms`, `argmax`,
    /// `argmin` (each with an optional window `, T`: the last T seconds),
    /// `final(EXPR)`, `amplitude(EXPR, T)`; EXPR is a variable or `abs(VAR)`.
    #[arg(long = "metric", value_name = "EXPR", required_unless_present = "merge")]
    metrics: Vec<String>,
    /// Run only slice K of N of the grid (1 ≤ K ≤ N; contiguous, in grid
    /// order), for a job array: each job writes its slice as JSON (with
    /// fingerprints of the model and the grid), and `--merge` joins them.
    #[arg(long, value_name = "K/N", conflicts_with = "merge")]
    shard: Option<String>,
    /// Join the N slices written by `--shard K/N` into the whole table
    /// (and plot), refusing slices of another model or grid, missing,
    /// repeated or interrupted ones. Takes no model, `--param` or `--metric`.
    #[arg(long, value_name = "SLICE.json", num_args = 1.., conflicts_with_all = ["params", "metrics", "file"])]
    merge: Vec<PathBuf>,
    /// Where to write the table, CSV or JSON by the extension (default:
    /// `<Model>_sweep.csv` in the current directory; with `--shard K/N`,
    /// JSON only, default `<Model>_sweep_K_of_N.json`).
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Where to draw each metric against the first parameter, SVG or PNG by
    /// the extension (default: `<Model>_sweep.svg`; a slice is not drawn).
    #[arg(long, value_name = "FILE.svg|FILE.png")]
    plot: Option<PathBuf>,
    /// Print the progress to standard error about once a second, as lines
    /// (for logs; a terminal shows a progress bar anyway).
    #[arg(long)]
    progress: bool,
    /// Worker threads (default: one per core).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..))]
    threads: Option<u16>,
    #[command(flatten)]
    experiment: ExperimentArgs,
}

/// Runs `vibc sweep`: `Ok` when every run succeeded; exit 1 for an error
/// in the model or the request or a failed run, 2 for a bad command line.
pub fn sweep(args: &SweepArgs) -> CliResult {
    if !args.merge.is_empty() {
        return merge(args);
    }
    let Some(input) = &args.input else {
        return Err(CliError::usage("vibc sweep needs a model (FILE|CLASS), or --merge and the slices' files"));
    };
    let shard = args.shard.as_deref().map(Shard::parse).transpose().map_err(CliError::usage)?;
    let table_kinds: &[&str] = if shard.is_some() { &["json"] } else { &["csv", "json"] };
    if let Some(p) = &args.out {
        crate::outputs::check(p, table_kinds, "--out").map_err(|e| match shard {
            Some(_) => CliError::bad_path(format!(
                "{e} (a slice is written as JSON: it carries the fingerprints `--merge` checks)"
            )),
            None => CliError::bad_path(e),
        })?;
    }
    if let Some(p) = &args.plot {
        if shard.is_some() {
            return Err(CliError::usage(
                "--plot: a slice (--shard) is not drawn; plot the merged table (--merge … --plot)",
            ));
        }
        crate::outputs::check(p, &["svg", "png"], "--plot").map_err(CliError::bad_path)?;
    }
    let grid = Grid::parse(&args.params).map_err(CliError::usage)?;
    // Each metric is a pseudo-file, so that an error points into it.
    let mut metric_sources = vib_compiler::SourceMap::new();
    let parsed: Result<Vec<Metric>, _> =
        args.metrics.iter().map(|m| Metric::parse_in(metric_sources.add("--metric", m.clone()), m)).collect();
    let metrics = parsed.map_err(|d| {
        render::run_diagnostics(&metric_sources, &[*d]);
        CliError::reported(2)
    })?;
    let (mut c, reduced, set) = crate::run::compile_for_run(input, crate::FlatEquations::Drop);
    render::diagnostics(&c);
    let (Some(model), Some(system)) = (c.model.take(), reduced) else { return Err(CliError::reported(1)) };
    let compiled = Compiled { model, system };
    let mut exp = args.experiment.apply(&compiled.model).map_err(CliError::usage)?;
    set.apply(&mut exp);
    let name = compiled.model.name.clone();
    let default_out = match shard {
        Some(s) => format!("{name}_sweep_{}_of_{}.json", s.index, s.count),
        None => format!("{name}_sweep.csv"),
    };
    let path = args.out.clone().unwrap_or_else(|| PathBuf::from(default_out));
    let plot_path = args.plot.clone().unwrap_or_else(|| PathBuf::from(format!("{name}_sweep.svg")));
    // The paths given were checked first; the defaults need the model's name.
    let defaults: [(bool, &PathBuf, &[&str], &str); 2] = [
        (args.out.is_none(), &path, table_kinds, "--out"),
        (args.plot.is_none() && shard.is_none(), &plot_path, &["svg", "png"], "--plot"),
    ];
    for (_, p, kinds, what) in defaults.into_iter().filter(|d| d.0) {
        crate::outputs::check(p, kinds, what).map_err(CliError::bad_path)?;
    }
    let cancel = crate::signals::cancel_on_signals();
    exp.cancel = Some(cancel.clone());
    for p in &grid.parameters {
        if input.set.iter().any(|s| s.split_once('=').is_some_and(|(n, _)| n.trim() == p.name)) {
            return Err(CliError::failed(format!(
                "--param {}: the parameter is also set (--set); give it once",
                p.name
            )));
        }
    }
    // Structural parameters are swept by compiling again, with the
    // `--set` overrides first.
    let file_name = input.file.display().to_string();
    let recompile = |overrides: &[String]| -> Result<Compiled, vib_runtime::CompileError> {
        Compiled::from_compilation(&input.compile_with_overrides(overrides), &file_name)
    };
    let sweep = Sweep::with_recompile(&compiled, exp, grid, metrics, &recompile).map_err(CliError::failed)?;
    let pool = match args.threads {
        Some(n) => rayon::ThreadPoolBuilder::new().num_threads(n as usize).build(),
        None => rayon::ThreadPoolBuilder::new().build(),
    };
    let pool = pool.map_err(|e| CliError::io(format!("cannot start the worker threads: {e}")))?;
    let range = match shard {
        Some(s) => s.range(sweep.grid().len()),
        None => 0..sweep.grid().len(),
    };
    let runs = range.len();
    let terminal = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let bar = if terminal { indicatif::ProgressBar::new(runs as u64) } else { indicatif::ProgressBar::hidden() };
    if let Ok(style) =
        indicatif::ProgressStyle::with_template("{spinner} sweeping [{bar:40}] {pos}/{len} runs ({eta} left)")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    let started = std::time::Instant::now();
    let finished = std::sync::atomic::AtomicUsize::new(0);
    let last_line = std::sync::Mutex::new(0.0f64);
    let step = || {
        bar.inc(1);
        let done = finished.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        let elapsed = started.elapsed().as_secs_f64();
        if let (true, false, Ok(mut last)) = (args.progress, terminal, last_line.lock()) {
            if elapsed >= *last + 1.0 {
                *last = elapsed;
                eprintln!("progress: {done} of {runs} runs ({elapsed:.0} s)");
            }
        }
    };
    let table = pool.install(|| sweep.run_range(range.clone(), &step));
    bar.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    let text = match shard {
        Some(s) => ShardFile::new(&sweep, s, &table).to_json(),
        None => table_text(&path, &name, &table),
    };
    std::fs::write(&path, text).map_err(|e| CliError::io(format!("cannot write `{}`: {e}", path.display())))?;
    let done = table.rows.len();
    let incomplete = if table.is_complete() { String::new() } else { format!(" of {runs}, incomplete") };
    let slice = match shard {
        Some(s) => {
            format!("slice {s} of the grid: runs {} to {} of {}, ", range.start + 1, range.end, sweep.grid().len())
        }
        None => String::new(),
    };
    say!(
        "wrote {} ({slice}{} run{}{incomplete}, {} metric{}; {:.3} s on {} thread{})",
        path.display(),
        done,
        if done == 1 { "" } else { "s" },
        table.metrics.len(),
        if table.metrics.len() == 1 { "" } else { "s" },
        wall,
        pool.current_num_threads(),
        if pool.current_num_threads() == 1 { "" } else { "s" }
    );
    let unit_of = |n: &str| {
        compiled.model.variables.iter().find(|v| v.name == n).and_then(|v| v.unit.as_deref().map(String::from))
    };
    let plotted = shard.is_some() || draw_table(&plot_path, &name, &table, sweep.metrics(), &unit_of);
    if !table.is_complete() {
        report_warnings(&table);
        eprintln!(
            "error[E0504]: the sweep was interrupted: {done} of {runs} runs finished; their rows are in `{}`",
            path.display()
        );
        return Err(CliError::reported(crate::signals::exit_code(&cancel)));
    }
    finish(&table, plotted)
}

/// The table as the extension of `path` says: JSON, or CSV.
fn table_text(path: &Path, model: &str, table: &Table) -> String {
    if crate::plot::extension(path).as_deref() == Some("json") {
        let mut s = serde_json::to_string_pretty(&table.view(model)).unwrap_or_default();
        s.push('\n');
        s
    } else {
        table.to_csv()
    }
}

/// Draws the table, saying so; false when it could not.
fn draw_table(
    path: &Path,
    model: &str,
    table: &Table,
    metrics: &[Metric],
    unit_of: &dyn Fn(&str) -> Option<String>,
) -> bool {
    match plot(path, model, table, metrics, unit_of) {
        Ok(()) => {
            say!("plotted {}", path.display());
            true
        }
        Err(e) => {
            eprintln!("error: cannot draw `{}`: {e}", path.display());
            false
        }
    }
}

/// Says how many runs gave warnings, and the first.
fn report_warnings(table: &Table) {
    let warned: Vec<&vib_runtime::sweep::Row> = table.rows.iter().filter(|r| !r.warnings.is_empty()).collect();
    if let Some(r) = warned.first() {
        let at: Vec<String> = table.parameters.iter().zip(&r.parameters).map(|(n, v)| format!("{n} = {v}")).collect();
        eprintln!(
            "warning: {} of {} runs gave warnings (their metrics may be inaccurate); the first, at {}: {}",
            warned.len(),
            table.rows.len(),
            at.join(", "),
            r.warnings.join("; ")
        );
    }
}

/// The end of a finished sweep (or merge): its warnings and failed runs,
/// and the exit status.
fn finish(table: &Table, plotted: bool) -> CliResult {
    report_warnings(table);
    let failed = table.failures();
    if failed == 0 {
        return if plotted { Ok(()) } else { Err(CliError::reported(1)) };
    }
    let first = table.rows.iter().find(|r| r.error.is_some());
    if let Some(r) = first {
        let at: Vec<String> = table.parameters.iter().zip(&r.parameters).map(|(n, v)| format!("{n} = {v}")).collect();
        eprintln!(
            "error: {failed} of {} runs failed (their metrics are NaN, the error is in the `error` column); the first, at {}: {}",
            table.runs,
            at.join(", "),
            r.error.as_deref().unwrap_or("")
        );
    }
    Err(CliError::reported(1))
}

/// `vibc sweep --merge SLICES…`: the whole table from its slices.
fn merge(args: &SweepArgs) -> CliResult {
    if args.shard.is_some() || args.input.is_some() {
        return Err(CliError::usage("--merge takes the slices' files only (no model, --param, --metric or --shard)"));
    }
    if let Some(p) = &args.out {
        crate::outputs::check(p, &["csv", "json"], "--out").map_err(CliError::bad_path)?;
    }
    if let Some(p) = &args.plot {
        crate::outputs::check(p, &["svg", "png"], "--plot").map_err(CliError::bad_path)?;
    }
    let mut files = Vec::new();
    for p in &args.merge {
        let text =
            std::fs::read_to_string(p).map_err(|e| CliError::io(format!("cannot read `{}`: {e}", p.display())))?;
        let file = ShardFile::from_json(&text).map_err(|e| CliError::failed(format!("`{}`: {e}", p.display())))?;
        files.push((p.display().to_string(), file));
    }
    let (name, table) = vib_runtime::sweep::merge(files).map_err(CliError::failed)?;
    let path = args.out.clone().unwrap_or_else(|| PathBuf::from(format!("{name}_sweep.csv")));
    let plot_path = args.plot.clone().unwrap_or_else(|| PathBuf::from(format!("{name}_sweep.svg")));
    std::fs::write(&path, table_text(&path, &name, &table))
        .map_err(|e| CliError::io(format!("cannot write `{}`: {e}", path.display())))?;
    say!("wrote {} ({} runs merged from {} slices)", path.display(), table.rows.len(), args.merge.len());
    // The metrics as written parsed again, for the plot's labels.
    let metrics: Vec<Metric> = table.metrics.iter().filter_map(|m| Metric::parse(m).ok()).collect();
    let plotted = metrics.len() == table.metrics.len() && draw_table(&plot_path, &name, &table, &metrics, &|_| None);
    finish(&table, plotted)
}

/// Draws each metric against the first parameter, one panel per metric
/// (at most 8), a line per combination of the other parameters' values.
fn plot(
    path: &Path,
    title: &str,
    table: &Table,
    metrics: &[Metric],
    unit_of: &dyn Fn(&str) -> Option<String>,
) -> Result<(), String> {
    let panels = metrics.len().clamp(1, 8);
    let size = (960, (120 + 300 * panels as u32).min(2000));
    crate::plot::with_backend(
        path,
        size,
        |root| draw(root, title, table, metrics, unit_of),
        |root| draw(root, title, table, metrics, unit_of),
    )
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    table: &Table,
    metrics: &[Metric],
    unit_of: &dyn Fn(&str) -> Option<String>,
) -> Result<(), String> {
    let err = |e: &dyn std::fmt::Display| e.to_string();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root = root
        .titled(&format!("{title}: sweep over {}", table.parameters.join(", ")), ("sans-serif", 22))
        .map_err(|e| err(&e))?;
    // The lines: rows with the same values of the other parameters, in grid order.
    let mut groups: Vec<(Vec<f64>, Vec<usize>)> = Vec::new();
    for (i, r) in table.rows.iter().enumerate() {
        let key = r.parameters[1..].to_vec();
        match groups.iter_mut().find(|(k, _)| k.iter().zip(&key).all(|(a, b)| a.to_bits() == b.to_bits())) {
            Some((_, rows)) => rows.push(i),
            None => groups.push((key, vec![i])),
        }
    }
    let xs: Vec<f64> = table.rows.iter().map(|r| r.parameters[0]).collect();
    let (mut x0, mut x1) = xs.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(*x), b.max(*x)));
    if x1.is_nan() || x0.is_nan() || x1 <= x0 {
        (x0, x1) = (x0 - 0.5 * x0.abs().max(1.0), x1 + 0.5 * x1.abs().max(1.0));
    }
    let x_name = &table.parameters[0];
    let x_label = match unit_of(x_name) {
        Some(u) => format!("{x_name} [{u}]"),
        None => x_name.clone(),
    };
    let panels = root.split_evenly((metrics.len().clamp(1, 8), 1));
    for (k, (area, m)) in panels.iter().zip(metrics).enumerate() {
        let ys: Vec<f64> = table.rows.iter().map(|r| r.metrics[k]).collect();
        let (mut lo, mut hi) = ys
            .iter()
            .filter(|y| y.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| (a.min(*y), b.max(*y)));
        if !lo.is_finite() {
            (lo, hi) = (-1.0, 1.0);
        }
        if hi - lo < 1e-12 * (1.0 + hi.abs()) {
            (lo, hi) = (lo - 0.5 * lo.abs().max(1e-12), hi + 0.5 * hi.abs().max(1e-12));
        }
        let pad = 0.05 * (hi - lo);
        let unit = match m.statistic {
            Statistic::Argmax | Statistic::Argmin => Some("s".to_string()),
            _ => unit_of(m.signal.variable()),
        };
        let y_label = match unit {
            Some(u) => format!("{m} [{u}]"),
            None => m.to_string(),
        };
        let mut chart = ChartBuilder::on(area)
            .margin(14)
            .x_label_area_size(40)
            .y_label_area_size(80)
            .build_cartesian_2d(x0..x1, (lo - pad)..(hi + pad))
            .map_err(|e| err(&e))?;
        chart.configure_mesh().x_desc(x_label.as_str()).y_desc(y_label.as_str()).draw().map_err(|e| err(&e))?;
        let markers = table.rows.len() / groups.len().max(1) <= 60;
        for (g, (key, rows)) in groups.iter().enumerate().take(12) {
            let color = Palette99::pick(g).to_rgba();
            let label = if key.is_empty() {
                m.to_string()
            } else {
                table.parameters[1..].iter().zip(key).map(|(n, v)| format!("{n} = {v}")).collect::<Vec<_>>().join(", ")
            };
            // Lines break at failed runs.
            let mut segments: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
            for &i in rows {
                let (x, y) = (xs[i], ys[i]);
                if y.is_finite() {
                    if let Some(s) = segments.last_mut() {
                        s.push((x, y));
                    }
                } else if segments.last().is_some_and(|s| !s.is_empty()) {
                    segments.push(Vec::new());
                }
            }
            let mut first = true;
            for seg in segments.into_iter().filter(|s| !s.is_empty()) {
                let series = chart
                    .draw_series(LineSeries::new(seg.iter().copied(), color.stroke_width(2)))
                    .map_err(|e| err(&e))?;
                if first {
                    series
                        .label(label.clone())
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
                    first = false;
                }
                if markers {
                    chart.draw_series(seg.iter().map(|p| Circle::new(*p, 3, color.filled()))).map_err(|e| err(&e))?;
                }
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
