//! `vibc`: the command-line front end. A thin layer: it parses arguments,
//! calls the compiler, renders diagnostics and chooses the exit code
//! (see [`EXIT_CODES`]).

mod analysis;
mod diagnostics_text;
mod error;
mod fmu;
mod outputs;
mod plot;
mod render;
mod run;
mod serve;
mod signals;
mod sweep;

use clap::{Args, Parser, Subcommand};
use error::{CliError, CliResult};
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
    Run(run::RunArgs),
    /// Linearize about an operating point: the state-space matrices A, B, C, D.
    Linearize(analysis::LinearizeArgs),
    /// Modal analysis: natural frequencies, damping ratios and mode shapes.
    Modes(analysis::ModesArgs),
    /// Frequency response G(jω) from an input to an output, with its peaks.
    Freqresp(analysis::FreqrespArgs),
    /// Simulate a model over a grid of parameter values, in parallel; write one row of metrics per run and plot them.
    Sweep(sweep::SweepArgs),
    /// Export the model as an FMI 2.0 FMU (Model Exchange and Co-Simulation).
    ExportFmu(ExportFmuArgs),
    /// Parse, instantiate and flatten a model and check that it is balanced.
    Check(CheckArgs),
    /// Serve the model as an interactive page: gauges, plots, modes, frequency response, animation.
    Serve(serve::ServeArgs),
    /// Print the flat model (every scalar variable and equation, with
    /// origins), or with `--stage reduced` the index-reduced, sorted system.
    Flatten(FlattenArgs),
}

/// `vibc export-fmu`.
#[derive(Args)]
struct ExportFmuArgs {
    #[command(flatten)]
    input: Input,
    /// The FMU to write.
    #[arg(short = 'o', long = "out", value_name = "FILE.fmu")]
    out: PathBuf,
    /// The FMI interface: `cs` (Co-Simulation), `me` (Model Exchange) or `both`.
    #[arg(long, value_enum, default_value_t = FmuInterfaces::Both)]
    kind: FmuInterfaces,
    /// The FMI version (2).
    #[arg(long, value_enum, default_value_t = FmiVersion::Two)]
    fmi: FmiVersion,
}

/// `--kind` of `vibc export-fmu`.
#[derive(Copy, Clone, PartialEq, Eq, clap::ValueEnum)]
enum FmuInterfaces {
    /// Co-Simulation: the FMU integrates itself.
    Cs,
    /// Model Exchange: the importer integrates.
    Me,
    /// Both interfaces in one FMU.
    Both,
}

/// `--fmi` of `vibc export-fmu`: the versions of the standard vibc writes.
#[derive(Copy, Clone, PartialEq, Eq, clap::ValueEnum)]
enum FmiVersion {
    /// FMI 2.0.
    #[value(name = "2")]
    Two,
}

/// `vibc check`.
#[derive(Args)]
struct CheckArgs {
    #[command(flatten)]
    input: Input,
}

/// `vibc flatten`.
#[derive(Args)]
struct FlattenArgs {
    #[command(flatten)]
    input: Input,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
    /// Which stage's output to print.
    #[arg(long, value_enum, default_value_t = Stage::Flat)]
    stage: Stage,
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
    fn apply(&self, model: &vib_compiler::FlatModel) -> Result<vib_runtime::Experiment, String> {
        let mut exp = vib_runtime::Experiment::of(model);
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
        exp.interval =
            self.interval.unwrap_or_else(|| vib_runtime::Experiment::default_interval(model, exp.start, exp.stop));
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
    /// The model: a `.vib` or `.mo` file (a `.mo` file inside a library is
    /// compiled with its library), or the full name of a class of a
    /// library on MODELICAPATH or `--lib`, e.g.
    /// `Modelica.Mechanics.Rotational.Examples.First`.
    #[arg(value_name = "FILE|CLASS")]
    file: PathBuf,
    /// The class to compile (default: the last non-package class in the file).
    #[arg(long, value_name = "NAME")]
    model: Option<String>,
    /// Override a parameter, e.g. `--set spring.c=2000`, or a start value,
    /// e.g. `--set mass.s.start=0.1` (repeatable).
    #[arg(long = "set", value_name = "NAME=VALUE")]
    set: Vec<String>,
    /// A Modelica library to load: a folder with `package.mo`, a `.mo`
    /// file, or a folder of libraries (repeatable; searched in order,
    /// before the folders of MODELICAPATH).
    #[arg(long = "lib", value_name = "PATH")]
    lib: Vec<PathBuf>,
    /// Print the time each compiler stage took, and how many files were
    /// loaded, to standard error.
    #[arg(long)]
    timings: bool,
}

impl Input {
    /// Compiles, and for a balanced model runs the structural stages; their
    /// diagnostics join the compilation's.
    fn compile_reduced(&self) -> (Compilation, Option<vib_compiler::ReducedSystem>) {
        self.reduce_timed(self.compile(), FlatEquations::Keep)
    }

    /// As [`Input::compile_reduced`], with `extra` overrides after those of
    /// `--set` (a structural change made on `vibc serve`'s page).
    fn compile_reduced_with(&self, extra: &[String]) -> (Compilation, Option<vib_compiler::ReducedSystem>) {
        self.reduce_timed(self.compile_with_overrides(extra), FlatEquations::Keep)
    }

    /// [`reduce`], its time printed with the front end's under `--timings`
    /// (the structural stages are a large model's largest).
    fn reduce_timed(
        &self,
        c: Compilation,
        equations: FlatEquations,
    ) -> (Compilation, Option<vib_compiler::ReducedSystem>) {
        let started = std::time::Instant::now();
        let reduced = reduce(c, equations);
        if self.timings {
            print_timing("reduce", started.elapsed());
        }
        reduced
    }

    fn compile(&self) -> Compilation {
        self.compile_with_overrides(&[])
    }

    /// Compiles with `extra` overrides after those of `--set` (a sweep of
    /// a structural parameter compiles once per value, `vibc serve` once
    /// per structural change); under `--timings`, each compilation prints
    /// its front end's stages.
    fn compile_with_overrides(&self, extra: &[String]) -> Compilation {
        let modelicapath = std::env::var("MODELICAPATH").ok();
        let opts = Options {
            model: self.model.clone(),
            overrides: self.set.iter().chain(extra).cloned().collect(),
            library_path: vib_compiler::LibraryPath::new(&self.lib, modelicapath.as_deref()),
        };
        let c = match self.class_name() {
            Some(class) => vib_compiler::compile_class(class, &Options { model: None, ..opts }),
            None => compile_path(&self.file, &opts),
        };
        if self.timings {
            for (stage, t) in &c.timings {
                print_timing(stage, *t);
            }
            let (files, kb, classes) = (c.loaded.files, c.loaded.bytes as f64 / 1e3, c.loaded.classes);
            eprintln!("{:>12}: {files} files, {kb:.1} kB, {classes} library classes", "loaded");
        }
        c
    }

    /// The model given as a class name (`Modelica.Mechanics.Rotational.
    /// Examples.First`) rather than a file: no such file exists, and it
    /// reads as a dotted Modelica name that does not end in `.vib`/`.mo`.
    fn class_name(&self) -> Option<&str> {
        let s = self.file.to_str()?;
        let ident = |p: &str| {
            p.chars().next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
                && p.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
        };
        let looks_like_class =
            s.contains('.') && s.split('.').all(ident) && !s.ends_with(".vib") && !s.ends_with(".mo");
        (looks_like_class && !self.file.exists()).then_some(s)
    }
}

/// One `--timings` line on standard error: the stage and its time in ms.
fn print_timing(stage: &str, took: std::time::Duration) {
    eprintln!("{stage:>12}: {:9.3} ms", took.as_secs_f64() * 1e3);
}

/// What becomes of the flat model's equations when it is reduced.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum FlatEquations {
    /// Kept: the command reads them, or reduces the model again
    /// (`linearize` of a model with inputs cut, `flatten`).
    Keep,
    /// Dropped as soon as the reduction has read them, before its memory
    /// peaks: a simulation needs the variables and the reduced system
    /// only (`run`, `sweep`), `flatten --stage reduced` the reduced system.
    Drop,
}

/// Runs the structural stages on a balanced model; their diagnostics join
/// the compilation's.
fn reduce(mut c: Compilation, equations: FlatEquations) -> (Compilation, Option<vib_compiler::ReducedSystem>) {
    let reduced = match (c.model.as_mut(), c.balanced) {
        (Some(model), true) => {
            let mut diags = Vec::new();
            let r = match equations {
                FlatEquations::Keep => vib_compiler::reduce_model(model, &mut diags),
                FlatEquations::Drop => vib_compiler::reduce_model_dropping_equations(model, &mut diags),
            };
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

/// The compiler recurses on nesting depth; a large stack lets pathological
/// input reach the compiler's own depth limits instead of overflowing.
const STACK_SIZE: usize = 1 << 30;

/// mimalloc, not glibc's malloc: faster on the compiler's millions of
/// small allocations (the 10,000-mass chain's run: 1.9–2.4 s against
/// 2.6–3.2 s on glibc, README "Dependencies").
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    let cli = Cli::parse();
    let worker = std::thread::Builder::new().stack_size(STACK_SIZE).spawn(move || {
        // The compiler needs no thread of its own on this one.
        vib_compiler::declare_stack(STACK_SIZE);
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
    let done = match cli.command {
        Command::Run(args) => run::run(&args),
        Command::Linearize(args) => analysis::linearize(&args),
        Command::Modes(args) => analysis::modes(&args),
        Command::Freqresp(args) => analysis::freqresp(&args),
        Command::Sweep(args) => sweep::sweep(&args),
        Command::ExportFmu(args) => export_fmu(&args),
        Command::Check(args) => check(&args.input),
        Command::Flatten(args) => flatten(&args),
        Command::Serve(args) => serve::serve(&args),
    };
    match done {
        Ok(()) => 0,
        Err(e) => {
            e.print();
            e.exit_code()
        }
    }
}

/// `vibc check`.
fn check(input: &Input) -> CliResult {
    let c = input.compile();
    render::diagnostics(&c);
    let model = c.model.as_ref().filter(|_| !c.has_errors()).ok_or(CliError::reported(1))?;
    let s = model.summary();
    emit(&(render::summary_paragraph(model, &input.file.display().to_string(), &s, c.balanced) + "\n"))
}

/// `vibc flatten`: the flat model (an unbalanced one too: the errors say
/// why it cannot be simulated) or the reduced system.
fn flatten(args: &FlattenArgs) -> CliResult {
    fn pretty(v: &impl serde::Serialize) -> String {
        serde_json::to_string_pretty(v).unwrap_or_default() + "\n"
    }
    if args.stage == Stage::Reduced {
        // Only the reduced system is printed.
        let (c, reduced) = args.input.reduce_timed(args.input.compile(), FlatEquations::Drop);
        render::diagnostics(&c);
        let r = reduced.ok_or(CliError::reported(1))?;
        return emit(&if args.json { pretty(&r.json_view()) } else { r.to_text() });
    }
    let c = args.input.compile();
    render::diagnostics(&c);
    let model = c.model.as_ref().ok_or(CliError::reported(1))?;
    emit(&if args.json { pretty(&model.json_view(&c.sources)) } else { model.to_text() })?;
    if c.has_errors() {
        return Err(CliError::reported(1));
    }
    Ok(())
}

/// `vibc export-fmu`.
fn export_fmu(args: &ExportFmuArgs) -> CliResult {
    let FmiVersion::Two = args.fmi;
    let (c, reduced) = args.input.compile_reduced();
    render::diagnostics(&c);
    let (Some(model), Some(system)) = (c.model, reduced) else { return Err(CliError::reported(1)) };
    let compiled = vib_runtime::Compiled { model, system };
    let kind = match args.kind {
        FmuInterfaces::Cs => vib_fmu::FmuKind::CoSimulation,
        FmuInterfaces::Me => vib_fmu::FmuKind::ModelExchange,
        FmuInterfaces::Both => vib_fmu::FmuKind::Both,
    };
    fmu::export(&compiled, &args.out, kind).map_err(CliError::failed)?;
    emit(&format!("wrote {} (FMI 2.0 {})\n", args.out.display(), kind.interfaces()))
}

/// Writes `text` to standard output; an error (exit 1, nothing more to
/// say) if that failed (a closed pipe).
fn emit(text: &str) -> CliResult {
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes()).and_then(|_| out.flush()).map_err(|_| CliError::reported(1))
}
