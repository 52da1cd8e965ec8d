//! The runtime's error type: why a request to the runtime could not be
//! carried out, as data a caller can match on.
//!
//! In: what the runtime's entry points found wrong with a request — a
//! compiled model that does not load, a name the model does not have, a
//! value out of range, an analysis the model does not admit, a Model
//! Exchange step that cannot be solved, a sweep that is not well formed.
//! Out: [`Error`], one variant per kind of problem a caller must tell
//! apart (the C API and the FMU map them to their status codes), each
//! carrying the data; its `Display` is the one-line message that the
//! command line, the C API and FMU loggers print.
//!
//! Must not: describe why a *run* stopped (that is [`RunError`], the
//! run-time diagnostic with its stable code, which [`Error::Run`] wraps),
//! or render anything.
//!
//! # The variants
//!
//! | variant | meaning |
//! | --- | --- |
//! | [`Error::Model`] | the compiled model cannot be used: not one (JSON or format), or its parts do not fit together ([`ModelError`]) |
//! | [`Error::Name`] | a name the model does not have, or one that is not what the request needs (an input, a cuttable connector; [`NameError`]) |
//! | [`Error::Invalid`] | a value that is out of range or of the wrong kind: not finite, not whole, outside `min`/`max`, times out of order, too many or too few numbers ([`InvalidValue`]) |
//! | [`Error::Analysis`] | a linearization or modal analysis the model does not admit at that point: singular, not converging, no state-space form ([`AnalysisError`]) |
//! | [`Error::Exchange`] | a Model Exchange request that cannot be solved at the importer's (t, x) ([`ExchangeError`]) |
//! | [`Error::Sweep`] | a sweep request that is not well formed: its `--param`s or `--metric`s ([`SweepError`]) |
//! | [`Error::Run`] | a run (a simulation to a point, an initialization, a restart) stopped: the [`RunError`] |
//! | [`Error::Simulation`] | as [`Error::Run`], for a whole simulation that an analysis ran, with how far it got |

use crate::report::RunError;

/// Why the runtime could not do what was asked (see the [module
/// documentation](self) for what each variant means).
#[derive(Clone, Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Name(#[from] NameError),
    #[error(transparent)]
    Invalid(#[from] InvalidValue),
    #[error(transparent)]
    Analysis(#[from] AnalysisError),
    #[error(transparent)]
    Exchange(#[from] ExchangeError),
    #[error(transparent)]
    Sweep(#[from] SweepError),
    #[error(transparent)]
    Run(#[from] RunError),
    /// A simulation an analysis ran failed after `computed` output points.
    #[error("{error} ({computed} output points computed before)")]
    Simulation { error: RunError, computed: usize },
}

/// `Result` with the runtime's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// The message, for callers that pass errors on as text (the C API's
/// per-thread message, an FMU's logger).
impl From<Error> for String {
    fn from(e: Error) -> String {
        e.to_string()
    }
}

/// A compiled model that cannot be used.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// The text is not a compiled model: serde's reason.
    #[error("not a compiled vibc model: {0}")]
    NotAModel(String),
    /// A compiled model saved in another format than this vibc reads
    /// ([`crate::compiled::FORMAT`]): the format found (none in files from
    /// before formats were numbered) and the vibc that saved it.
    #[error(
        "this compiled model is in {}{}, and this vibc ({}) reads format {}: compile the model again with this vibc",
        .found.map_or("no numbered format (it predates them)".to_string(), |f| format!("format {f}")),
        .saved_by.as_ref().map_or(String::new(), |v| format!(" (saved by vibc {v})")),
        env!("CARGO_PKG_VERSION"),
        crate::compiled::FORMAT
    )]
    Format { found: Option<u64>, saved_by: Option<String> },
    /// An index out of range, found on loading: the check's reason.
    #[error("an inconsistent compiled model: {0}")]
    Inconsistent(String),
    /// The reduced system's residuals and unknowns differ in number.
    #[error("{residuals} residuals and {unknowns} unknowns (an inconsistent compiled model)")]
    Sizes { residuals: usize, unknowns: usize },
    /// The sparse LU refused the Jacobian's pattern.
    #[error("the Jacobian ∂F/∂(x′, z) cannot be factorized (an inconsistent compiled model)")]
    Unfactorizable,
}

/// A name the model does not have, or not of the kind asked for.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum NameError {
    /// No variable of that name; the closest one, if any is close.
    #[error("the model has no variable `{name}`{}", did_you_mean(.suggestion))]
    UnknownVariable { name: String, suggestion: Option<String> },
    /// An input was set that is not one of the model's top-level inputs.
    #[error("not an input of the model")]
    NotAnInput,
    /// An input was set, and the model has none.
    #[error("the model has no inputs")]
    NoInputs,
    /// An input to analyse is neither an input connector nor a parameter.
    #[error(
        "`{name}` is neither an input nor a parameter: inputs are input connector variables (such as a Force's `f`) or parameters"
    )]
    NotAnInputOrParameter { name: String },
    /// An input to cut is driven by more than one connection.
    #[error("`{name}` is driven by {connections} connections; an input to cut has one")]
    ManyConnections { name: String, connections: usize },
    /// A value was chosen for a parameter as if it were an input.
    #[error("`{name}` is a parameter: set its value with --set, not as an input value")]
    ParameterAsInput { name: String },
    /// An output alias whose target is an alias (never built by the compiler).
    #[error("`{name}` is an alias of an alias (not expected)")]
    AliasOfAlias { name: String },
}

/// `; did you mean `x`?`, or nothing.
fn did_you_mean(suggestion: &Option<String>) -> String {
    suggestion.as_ref().map(|b| format!("; did you mean `{b}`?")).unwrap_or_default()
}

/// A value out of range or of the wrong kind.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum InvalidValue {
    /// A time given to Model Exchange.
    #[error("the time {0} is not finite")]
    Time(f64),
    /// A top-level input's value.
    #[error("the input value {0} is not finite")]
    Input(f64),
    /// A parameter's value.
    #[error("the value for `{name}` is not finite")]
    Parameter { name: String },
    /// A value chosen for a held input.
    #[error("the value {value} for `{name}` is not finite")]
    InputValue { name: String, value: f64 },
    /// An Integer parameter given a fraction (or beyond 2⁵³).
    #[error("`{name}` is an Integer; {value} is not a whole number")]
    NotWhole { name: String, value: f64 },
    /// A Boolean parameter given something else than 0 or 1.
    #[error("`{name}` is a Boolean; give 0 (false) or 1 (true), not {value}")]
    NotBoolean { name: String, value: f64 },
    /// A parameter's value below its `min` (E0308, as `vibc check` says;
    /// the numbers as the compiler writes them).
    #[error("E0308: parameter `{name}` = {value} violates min = {min}", value = fmt_num(*.value), min = fmt_num(*.min))]
    BelowMin { name: String, value: f64, min: f64 },
    /// A parameter's value above its `max` (E0308).
    #[error("E0308: parameter `{name}` = {value} violates max = {max}", value = fmt_num(*.value), max = fmt_num(*.max))]
    AboveMax { name: String, value: f64, max: f64 },
    /// As many states as the model has, and some other number given.
    #[error("{given} states given, the model has {states}")]
    StateCount { given: usize, states: usize },
    /// A seed of directional derivatives of the wrong length.
    #[error("{given} state changes given, the model has {states} states")]
    SeedCount { given: usize, states: usize },
    /// A state given as NaN or ±Inf.
    #[error("the state `{name}` is given as {value}")]
    State { name: String, value: f64 },
    /// An experiment's start or stop time not finite, or beyond ±1e100 s.
    #[error("the start and stop times must be finite and within ±1e100 s (they are {start} and {stop})")]
    Times { start: f64, stop: f64 },
    /// An experiment that stops before it starts.
    #[error("the stop time ({stop}) must not be before the start time ({start})")]
    StopBeforeStart { start: f64, stop: f64 },
    /// An operating time before the experiment's start.
    #[error("the operating time {time} is before the start time {start}")]
    OperatingTime { time: f64, start: f64 },
    /// An operating point that is not `start`, `steady` or a time.
    #[error("`{0}` is not `start`, `steady` or a time")]
    OperatingPoint(String),
    /// A frequency to look for modes near that is negative or not finite.
    #[error("the frequency to look near must be finite and not negative (it is {0})")]
    Near(f64),
}

fn fmt_num(x: f64) -> String {
    vib_compiler::fmt::fmt_num(x)
}

/// A vibration analysis the model does not admit (at that point).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum AnalysisError {
    /// The model with its inputs cut does not reduce: the compiler's message.
    #[error("{0}")]
    Reduce(String),
    /// ∂F/∂(x′, z) at the operating point has no inverse.
    #[error("the system is singular at the operating point: it cannot be linearized there")]
    Singular,
    /// The residuals are NaN or ±Inf at the operating point.
    #[error("the residuals are not finite at the operating point")]
    NotFinite,
    /// Newton's method for the unknowns met a singular step.
    #[error("the system is singular at the operating point")]
    SingularUnknowns,
    /// Newton's method for the unknowns did not converge.
    #[error("the unknowns at the operating point did not converge")]
    UnknownsNotConverged,
    /// The steady-state system is singular.
    #[error("no equilibrium found: the steady-state system is singular (a free rigid-body motion?)")]
    SingularEquilibrium,
    /// Newton's method for the equilibrium did not converge.
    #[error("no equilibrium found: Newton's method did not converge")]
    EquilibriumNotConverged,
    /// An output depends on the `order`-th derivative of an input: no
    /// state-space form.
    #[error(
        "`{output}` depends directly on the {} derivative of the input `{input}` (its response grows like ω^{order}): it has no state-space form x' = A x + B u, y = C x + D u; `vibc freqresp` computes its frequency response exactly",
        ordinal(*.order)
    )]
    Improper { output: String, input: String, order: u8 },
    /// faer's eigendecomposition failed.
    #[error("the eigenvalue problem failed: {0}")]
    Eigen(String),
    /// The pencil has no perfect matching (structurally singular).
    #[error("the linearized system has no perfect matching: its modes cannot be computed")]
    NoMatching,
    /// Every shift the Arnoldi iteration tried is singular.
    #[error("the linearized system is singular at every shift tried: its modes cannot be computed")]
    SingularShifts,
}

/// "1st", "2nd", "3rd", "4th", ….
pub(crate) fn ordinal(k: u8) -> String {
    match k {
        1 => "1st".into(),
        2 => "2nd".into(),
        3 => "3rd".into(),
        k => format!("{k}th"),
    }
}

/// A Model Exchange request that cannot be solved.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ExchangeError {
    /// ∂F/∂(x′, z) is singular (at `t`, when factorizing).
    #[error("the Jacobian ∂F/∂(x′, z) is singular{}", .t.map(|t| format!(" at t = {t}")).unwrap_or_default())]
    Singular { t: Option<f64> },
    /// Newton's method for (x′, z) failed at `t`: why.
    #[error("the unknowns could not be solved for at t = {t} and the states given: {why}")]
    Unsolved { t: f64, why: String },
    /// A residual is NaN or ±Inf at the states given.
    #[error("residual {row} is {value} at the states given")]
    Residual { row: usize, value: f64 },
    /// The relations kept switching in the event iteration.
    #[error("event iteration at t = {t}: the relations still switch after {updates} updates")]
    EventIteration { t: f64, updates: usize },
}

/// A sweep request that is not well formed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SweepError {
    /// A `--param` spec that does not parse: the spec and why.
    #[error("--param `{spec}`: {why} (write NAME=START:STOP:COUNT, e.g. `source.f=0.1:3:30`, or NAME=V1,V2,...)")]
    Spec { spec: String, why: String },
    /// No `--param`.
    #[error("a sweep needs at least one --param")]
    NoParameters,
    /// A `--param` with no values.
    #[error("--param `{name}` has no values")]
    NoValues { name: String },
    /// A `--param` given twice.
    #[error("--param `{name}` is given twice")]
    Twice { name: String },
    /// More grid points than `max` ([`crate::sweep::MAX_RUNS`]).
    #[error("the grid has more than {max} points; sweep fewer values")]
    TooManyPoints { max: usize },
    /// A swept parameter the model cannot vary at run time, or a value
    /// it cannot take: its name and why.
    #[error("--param {name}: {why}")]
    Parameter { name: String, why: String },
    /// No `--metric`.
    #[error("a sweep needs at least one --metric")]
    NoMetrics,
    /// A metric that does not parse: its text, the (1-based) column and why.
    #[error("--metric `{text}`: {why} (at column {column}); a metric is e.g. `max(abs(mass.s))`, `amplitude(mass.s, 3)` or `final(mass.v)`")]
    MetricSyntax { text: String, column: usize, why: String },
    /// A metric the model cannot give: its text and why.
    #[error("--metric `{metric}`: {why}")]
    Metric { metric: String, why: String },
    /// A setting not found in a model compiled again for a structural value.
    #[error("`{name}` in the model compiled again: {why}")]
    Recompiled { name: String, why: String },
    /// A slice of a sweep (`--shard`) or a merge of slices (`--merge`)
    /// that cannot be: why.
    #[error("{why}")]
    Shard { why: String },
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Callers tell the kinds apart by variant, and the text is the
    /// message the command line, the C API and FMUs have always printed.
    #[test]
    fn variants_carry_their_data_and_keep_the_messages() {
        let e = crate::Compiled::from_json("{").err().expect("not a model");
        assert!(matches!(&e, Error::Model(ModelError::NotAModel(_))), "{e:?}");
        assert!(e.to_string().starts_with("not a compiled vibc model: "), "{e}");
        let src = "model M\n  parameter Real k(min = 0) = 1;\n  parameter Integer n = 2;\n  Real x(start = 1, fixed = true);\nequation\n  der(x) = -k*n*x;\nend M;\n";
        let c = crate::Compiled::from_source("m.vib", src).expect("compiles");
        let (k, n) = (c.parameter("k").unwrap(), c.parameter("n").unwrap());
        let e = crate::parameters::check_bounds(&c.model, k, -0.5).unwrap_err();
        assert!(
            matches!(&e, Error::Invalid(InvalidValue::BelowMin { name, value, min }) if name == "k" && *value == -0.5 && *min == 0.0)
        );
        assert_eq!(e.to_string(), "E0308: parameter `k` = -0.5 violates min = 0");
        let e = crate::parameters::check_value(&c.model, n, 2.5).unwrap_err();
        assert!(matches!(&e, Error::Invalid(InvalidValue::NotWhole { .. })), "{e:?}");
        assert_eq!(e.to_string(), "`n` is an Integer; 2.5 is not a whole number");
        let e = "soon".parse::<crate::linear::OperatingPoint>().unwrap_err();
        assert_eq!(e.to_string(), "`soon` is not `start`, `steady` or a time");
        let e = crate::linear::linearize(
            &c.model,
            &["y".into()],
            &[],
            crate::linear::OperatingPoint::Start,
            &c.experiment(),
        )
        .unwrap_err();
        assert!(matches!(&e, Error::Name(NameError::UnknownVariable { name, .. }) if name == "y"), "{e:?}");
        let e = Error::from(AnalysisError::Improper { output: "a".into(), input: "u".into(), order: 2 });
        assert!(e.to_string().starts_with("`a` depends directly on the 2nd derivative of the input `u`"), "{e}");
        assert_eq!(
            String::from(Error::from(ExchangeError::Singular { t: Some(1.5) })),
            "the Jacobian ∂F/∂(x′, z) is singular at t = 1.5"
        );
    }
}
