//! Vibration analysis on the compiled model: linearization, modal analysis
//! and frequency response.
//!
//! In: a flat model, the names of its inputs (input connector variables,
//! cut from what drives them, or parameters) and outputs (any variable),
//! and an operating point (where, and optionally the values at which to
//! hold cut inputs). Out: the linear model of deviations from that point,
//! from the analytic Jacobian of the reduced index-1 system: with
//! w = (x', z) the unknowns the integrator solves for,
//! `F_w dw = −(F_x dx + Σ_k F_u⁽ᵏ⁾ du⁽ᵏ⁾)` — a cut input enters with the
//! derivatives index reduction took of it (a prescribed position's velocity
//! in a damper) — so `x' = A x + Σ_k B_k u⁽ᵏ⁾`, and an output
//! `y = g(x, w, u⁽ᵏ⁾)`. When derivatives of an input enter, the states are
//! shifted, `x̃ = x − Σ_k M_k u⁽ᵏ⁻¹⁾`, so that `x̃' = A x̃ + B u,
//! y = C x̃ + D u` holds exactly; an output that depends on an input's
//! derivatives itself (an improper transfer function) has no such form:
//! [`linearize`] refuses it and says why, and the frequency response keeps
//! the polynomial part. Also the operating point itself (the inputs' held
//! values and where they came from, the states that moved from their start
//! values, warnings such as W0501 for a time-varying driver frozen), the
//! modes (eigenvalues and eigenvectors of A, rigid-body ones recognized
//! relative to the spectrum) and G(jω), from the state space or from the
//! sparse linearized DAE, where an input's k-th derivative is (jω)^k·u.
//! Must not: print (warnings are returned), or integrate itself (the
//! operating point at a time comes from `Simulator::run`).

use crate::error::{AnalysisError, Error, InvalidValue, NameError};
use crate::simulate::{Experiment, Simulator};
use crate::solve::sparse::SparseFactor;
pub use faer::{c64, Mat};
use vib_compiler::{
    reduce_model, Causality, ExprId, FExpr, FlatModel, OriginKind, Output, ReducedSystem, Sym, VarId, Variability,
};

/// Where to linearize.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum OperatingPoint {
    /// The consistent initial point of the experiment (default).
    Start,
    /// An equilibrium: all state derivatives zero, from the start values.
    Steady,
    /// The state a simulation reaches at this time.
    Time(f64),
}

impl std::str::FromStr for OperatingPoint {
    type Err = Error;
    fn from_str(s: &str) -> Result<OperatingPoint, Error> {
        match s {
            "start" => Ok(OperatingPoint::Start),
            "steady" => Ok(OperatingPoint::Steady),
            t => t
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .map(OperatingPoint::Time)
                .ok_or_else(|| InvalidValue::OperatingPoint(t.to_string()).into()),
        }
    }
}

impl OperatingPoint {
    /// `start`, `steady` or the time, as the command line writes it.
    pub fn name(self) -> String {
        match self {
            OperatingPoint::Start => "start".into(),
            OperatingPoint::Steady => "steady".into(),
            OperatingPoint::Time(t) => format!("{t}"),
        }
    }
}

/// A linear model `x' = A x + B u, y = C x + D u` (deviations from the
/// operating point).
#[derive(Clone, Debug)]
pub struct Linear {
    pub states: Vec<String>,
    pub inputs: Vec<String>,
    pub outputs: Vec<String>,
    pub a: Mat<f64>,
    pub b: Mat<f64>,
    pub c: Mat<f64>,
    pub d: Mat<f64>,
    /// When derivatives of an input drive the states (a prescribed
    /// position acting through a damper), A, B, C, D are of the shifted
    /// states `x̃ = x − Σ_k M_k u⁽ᵏ⁻¹⁾`: `shift[k − 1]` is M_k (states ×
    /// inputs). Empty when no derivative of an input enters.
    pub shift: Vec<Mat<f64>>,
    /// The part of G(s) that grows with s, `Σ_k P_k s^k` (`improper[k − 1]`
    /// is P_k, outputs × inputs): non-zero only when an output depends on
    /// an input's derivatives directly, and then the model has no
    /// state-space form ([`linearize`] refuses; [`linearize_sparse`] keeps
    /// it for the frequency response). Empty when no derivative enters.
    pub improper: Vec<Mat<f64>>,
    /// The operating point asked for, its time, and the states' values
    /// there and at the start of the experiment.
    pub at: OperatingPoint,
    pub time: f64,
    pub point: Vec<f64>,
    pub start: Vec<f64>,
    /// The inputs held constant at the operating point: every cut input
    /// (an analysed one or one given a value), and the model's own drives
    /// that vary with time (frozen at their value there).
    pub held: Vec<Held>,
    /// What the operating point hides (W0501: a driver that varies with
    /// time was frozen), for the caller to show.
    pub warnings: Vec<Warning>,
    /// Whether the matrices depend on the operating point (a nonlinear
    /// model): a linear model's are the same about any point, so a frozen
    /// drive only moves the point (no W0501).
    pub depends_on_point: bool,
    /// For each state, the state it is the derivative of (`v` of `s` when
    /// `der(s) = v`), so that mode shapes can show positions only.
    pub velocity_of: Vec<Option<usize>>,
    /// The linearized DAE itself, sparse: what large frequency responses
    /// solve instead of forming (jωI − A)⁻¹.
    pub pencil: Pencil,
}

/// An input held constant at the operating point.
#[derive(Clone, Debug, PartialEq)]
pub struct Held {
    pub name: String,
    pub value: f64,
    pub by: HeldBy,
    /// One of the linearization's inputs (a column of B).
    pub analysed: bool,
}

/// Where a held input's value came from.
#[derive(Clone, Debug, PartialEq)]
pub enum HeldBy {
    /// A parameter taken as an input: its value.
    Parameter,
    /// A top-level `input` of the model: its start value.
    TopLevel,
    /// The value the caller chose (`--input-value`).
    Chosen,
    /// Its driver's value at the operating time: the driver (the other
    /// side of its connection), and whether that varies with time (then
    /// the value was frozen there, and a W0501 warning says so).
    Driver { driver: String, varies: bool },
}

/// A warning about the operating point, with its stable code.
#[derive(Clone, Debug, PartialEq)]
pub struct Warning {
    pub code: &'static str,
    pub message: String,
    pub hint: String,
}

impl Linear {
    /// The states whose value at the operating point differs from their
    /// start value (beyond rounding): (index, start, value).
    pub fn moved(&self) -> Vec<(usize, f64, f64)> {
        let scale = self.start.iter().chain(&self.point).fold(0.0f64, |m, x| m.max(x.abs()));
        (0..self.point.len())
            .map(|k| (k, self.start.get(k).copied().unwrap_or(f64::NAN), self.point[k]))
            .filter(|(_, x0, x)| !((x - x0).abs() <= 1e-9 * (x0.abs() + x.abs()) || (x - x0).abs() <= 1e-14 * scale))
            .collect()
    }

    /// The operating point as JSON: `{"at", "time", "inputs": [{"name",
    /// "value", "source", "driver", "frozen", "analysed"}], "states":
    /// {name: value}, "moved": {name: {"start", "value"}}, "warnings":
    /// [{"code", "message", "hint"}]}`.
    pub fn operating_point_json(&self) -> serde_json::Value {
        serde_json::to_value(self.operating_point_view()).unwrap_or_default()
    }

    /// The operating point as a typed view (what
    /// [`Linear::operating_point_json`] serializes), keys in the order above.
    pub fn operating_point_view(&self) -> OperatingPointView<'_> {
        let inputs = self
            .held
            .iter()
            .map(|h| {
                let (source, driver, frozen) = match &h.by {
                    HeldBy::Parameter => ("parameter", None, false),
                    HeldBy::TopLevel => ("top-level input", None, false),
                    HeldBy::Chosen => ("chosen", None, false),
                    HeldBy::Driver { driver, varies } => ("driver", Some(driver.as_str()), *varies),
                };
                HeldInputView { name: &h.name, value: h.value, source, driver, frozen, analysed: h.analysed }
            })
            .collect();
        let moved = self
            .moved()
            .into_iter()
            .map(|(k, start, value)| (self.states[k].as_str(), MovedView { start, value }))
            .collect();
        OperatingPointView {
            at: match self.at {
                OperatingPoint::Time(t) => AtView::Time(t),
                other => AtView::Name(other.name()),
            },
            time: self.time,
            inputs,
            states: self.states.iter().map(String::as_str).zip(self.point.iter().copied()).collect(),
            moved,
            warnings: self
                .warnings
                .iter()
                .map(|w| WarningView { code: w.code, message: &w.message, hint: &w.hint })
                .collect(),
        }
    }
}

/// The JSON of an operating point ([`Linear::operating_point_view`]).
#[derive(Clone, Debug, serde::Serialize)]
pub struct OperatingPointView<'a> {
    /// `"start"`, `"steady"` or the time asked for.
    pub at: AtView,
    pub time: f64,
    pub inputs: Vec<HeldInputView<'a>>,
    /// Each state's value there, by name (in name order).
    pub states: std::collections::BTreeMap<&'a str, f64>,
    /// The states that moved from their start values, by name.
    pub moved: std::collections::BTreeMap<&'a str, MovedView>,
    pub warnings: Vec<WarningView<'a>>,
}

/// `at` of an [`OperatingPointView`]: a name, or the time asked for.
#[derive(Clone, Debug, serde::Serialize)]
#[serde(untagged)]
pub enum AtView {
    Time(f64),
    Name(String),
}

/// A held input of an [`OperatingPointView`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct HeldInputView<'a> {
    pub name: &'a str,
    pub value: f64,
    /// `"driver"`, `"parameter"`, `"top-level input"` or `"chosen"`.
    pub source: &'static str,
    pub driver: Option<&'a str>,
    /// A time-varying driver frozen at the operating point.
    pub frozen: bool,
    pub analysed: bool,
}

/// A state that moved from its start, in an [`OperatingPointView`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct MovedView {
    pub start: f64,
    pub value: f64,
}

/// A warning of an [`OperatingPointView`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct WarningView<'a> {
    pub code: &'static str,
    pub message: &'a str,
    pub hint: &'a str,
}

/// The linearized reduced system `F_x X + jω F_x′ X + F_z Z = −Σ_k (jω)^k F_u⁽ᵏ⁾ U`
/// (rows: the residuals in BLT order; columns: the states, then the
/// algebraic unknowns) and each output's
/// `g_x X + jω g_x′ X + g_z Z + Σ_k (jω)^k g_u⁽ᵏ⁾ U`.
#[derive(Clone, Debug, Default)]
pub struct Pencil {
    /// (row, column, F_x, F_x′) for state columns; (row, column, F_z, 0)
    /// for algebraic ones.
    pub entries: Vec<(usize, usize, f64, f64)>,
    /// Per input: (row, k, ∂F/∂u⁽ᵏ⁾), the input's k-th derivative.
    pub inputs: Vec<Vec<(usize, u8, f64)>>,
    /// Per output: (column, ∂g/∂x or ∂g/∂z, ∂g/∂x′) and per input
    /// (k, ∂g/∂u⁽ᵏ⁾).
    pub outputs: Vec<PencilOutput>,
    /// The column each row is solved for (the BLT matching).
    pub matching: Vec<usize>,
}

/// One output's row of the pencil: (column, ∂g/∂x or ∂g/∂z, ∂g/∂x′) for
/// the columns it depends on, and per input (k, ∂g/∂u⁽ᵏ⁾).
pub type PencilOutput = (Vec<(usize, f64, f64)>, Vec<Vec<(u8, f64)>>);

/// How to linearize, beyond where.
#[derive(Clone, Debug, Default)]
pub struct Options {
    /// Values at which to hold cut inputs (name, value) instead of their
    /// drivers' values at the operating time. An input connector named
    /// here but not among the inputs is cut and held too (so that, say,
    /// the modes about an undriven equilibrium can be asked for).
    pub input_values: Vec<(String, f64)>,
    /// A state-space model is wanted: always dense, and an error where
    /// there is none (an output depends on an input's derivatives).
    /// Otherwise above 64 states only the sparse [`Pencil`] is built.
    pub state_space: bool,
}

mod linearize;
mod modes;
mod response;
#[cfg(test)]
mod tests;

pub use linearize::{linearize, linearize_reduced, linearize_sparse, linearize_with};
pub(crate) use modes::classify;
pub use modes::{modes, Mode, ModeKind, RIGID_BODY_TOLERANCE};
pub(crate) use response::PencilLu;
pub use response::{frequency_response, grid, peaks, unwrapped_phase, Peak, Response};
