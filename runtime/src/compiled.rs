//! A compiled model as one value: the flat model and its reduced system,
//! compiled from source once, simulated any number of times, saved to JSON
//! and loaded again (checked on loading) — the runtime's embedding API.
//!
//! ```
//! use vib_runtime::Compiled;
//!
//! let source = r#"
//! model Decay
//!   parameter Real k = 2 "rate";
//!   Real x(start = 1, fixed = true);
//! equation
//!   der(x) = -k*x;
//!   annotation(experiment(StopTime = 1));
//! end Decay;
//! "#;
//! let compiled = Compiled::from_source("decay.vib", source).expect("compiles");
//!
//! // Simulate with the model's experiment, then with another k.
//! let mut experiment = compiled.experiment();
//! let results = compiled.simulate(&experiment).expect("simulates");
//! let x = results.column("x").expect("x is recorded");
//! assert!((x.last().unwrap() - (-2.0f64).exp()).abs() < 1e-5);
//!
//! experiment.parameters.push((compiled.parameter("k").expect("k can be set"), 3.0));
//! let results = compiled.simulate(&experiment).expect("simulates");
//! assert!((results.column("x").unwrap().last().unwrap() - (-3.0f64).exp()).abs() < 1e-5);
//!
//! // Compile once, simulate later.
//! let saved = compiled.to_json();
//! let loaded = Compiled::from_json(&saved).expect("loads");
//! assert_eq!(loaded.simulate(&experiment).unwrap().times, results.times);
//! ```

use crate::error::{Error, ModelError};
use crate::parameters::{NotSettable, StartNotSettable, StartRole};
use crate::simulate::{Experiment, Failure, Results, Simulator};
use serde::{Deserialize, Serialize};
use vib_compiler::{FlatModel, ReducedSystem, VarId};

/// The flat model and its reduced index-1 system.
#[derive(Clone, Serialize, Deserialize)]
pub struct Compiled {
    pub model: FlatModel,
    pub system: ReducedSystem,
}

/// Why a model did not compile: its diagnostics, one line each, as
/// `file:line:column: error[CODE]: message`, with the hint when there is one.
#[derive(Clone, Debug, PartialEq)]
pub struct CompileError {
    pub messages: Vec<String>,
}

impl std::fmt::Display for CompileError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.messages.join("\n"))
    }
}

impl std::error::Error for CompileError {}

impl Compiled {
    /// Compiles `text` (named `file_name` in messages) with the standard
    /// library: the last non-package class of the file is the model.
    pub fn from_source(file_name: &str, text: &str) -> Result<Compiled, CompileError> {
        Compiled::from_source_with(file_name, text, &vib_compiler::Options::default())
    }

    /// As [`Compiled::from_source`], with options (the class to compile,
    /// `--set`-style overrides, which are compiled in).
    pub fn from_source_with(
        file_name: &str,
        text: &str,
        opts: &vib_compiler::Options,
    ) -> Result<Compiled, CompileError> {
        let c = vib_compiler::compile_bytes(file_name, text.as_bytes(), opts);
        Compiled::from_compilation(&c, file_name)
    }

    /// The compiled model of a finished compilation (of a file, or of a
    /// library class by name): its errors as messages when it has any or
    /// is not balanced; reduced for simulation otherwise.
    pub fn from_compilation(c: &vib_compiler::Compilation, name: &str) -> Result<Compiled, CompileError> {
        let lines = |diags: &[vib_compiler::Diagnostic]| -> Vec<String> {
            diags
                .iter()
                .filter(|d| d.is_error())
                .map(|d| {
                    let at = d.labels.first().map(|l| format!("{}: ", c.sources.location(l.span))).unwrap_or_default();
                    let hint = d.hint.as_ref().map(|h| format!(" (hint: {h})")).unwrap_or_default();
                    format!("{at}error[{}]: {}{hint}", d.code, d.message)
                })
                .collect()
        };
        let (Some(model), true, false) = (&c.model, c.balanced, c.has_errors()) else {
            let mut messages = lines(&c.diagnostics);
            if messages.is_empty() {
                messages.push(format!("{name}: the model is not balanced"));
            }
            return Err(CompileError { messages });
        };
        let mut warnings = Vec::new();
        match vib_compiler::reduce_model(model, &mut warnings) {
            Ok(system) => Ok(Compiled { model: model.clone(), system }),
            Err(d) => Err(CompileError { messages: lines(&[d]) }),
        }
    }

    /// The model's `experiment` annotation, with the runtime's defaults.
    pub fn experiment(&self) -> Experiment {
        Experiment::of(&self.model)
    }

    /// A parameter that can change at run time (see
    /// [`crate::parameters::settable`]), for [`Experiment::parameters`].
    pub fn parameter(&self, name: &str) -> Result<VarId, NotSettable> {
        crate::parameters::settable(&self.model, name)
    }

    /// A variable whose start value can change at run time, and what its
    /// start value does (see [`crate::parameters::start_role`]), for
    /// [`Experiment::starts`].
    pub fn start_value(&self, name: &str) -> Result<(VarId, StartRole), StartNotSettable> {
        crate::parameters::start_role(&self.model, &self.system, name)
    }

    /// Lowers the model for simulation; reuse the simulator for many runs.
    pub fn simulator(&self) -> Simulator<'_> {
        Simulator::new(&self.model, self.system.clone())
    }

    /// Lowers and simulates once.
    pub fn simulate(&self, experiment: &Experiment) -> Result<Results, Box<Failure>> {
        self.simulator().run(experiment, &mut |_| {})
    }

    /// The compiled model as JSON: `{"format", "vibc", "model", "system"}`,
    /// the [`FORMAT`] it is written in and the vibc version that wrote it
    /// first, so that another vibc refuses it with a clear message.
    pub fn to_json(&self) -> String {
        let saved = Saved { format: FORMAT, vibc: env!("CARGO_PKG_VERSION"), model: &self.model, system: &self.system };
        serde_json::to_string(&saved).unwrap_or_default()
    }

    /// Loads a compiled model saved by [`Compiled::to_json`]: refused
    /// ([`ModelError::Format`]) if it is in another format than
    /// [`FORMAT`], else checked that every index in it is in range.
    pub fn from_json(text: &str) -> Result<Compiled, Error> {
        // The header first, skipping the rest without building it: a file
        // of another format may not parse as this one's model at all.
        let header: Header = serde_json::from_str(text).map_err(|e| ModelError::NotAModel(e.to_string()))?;
        if header.format != Some(FORMAT) {
            return Err(ModelError::Format { found: header.format, saved_by: header.vibc }.into());
        }
        let c: Compiled = serde_json::from_str(text).map_err(|e| ModelError::NotAModel(e.to_string()))?;
        c.system.check(&c.model).map_err(ModelError::Inconsistent)?;
        Ok(c)
    }
}

/// The format of [`Compiled::to_json`]'s JSON. It changes whenever the
/// flat model's or the reduced system's serialized form changes in a way
/// that a reader of the other format would misread; a field added with a
/// default (`#[serde(default)]`, such as `FlatModel::enumerations`), which
/// both read alike, leaves it. A file in another format is refused on
/// loading (compile the model again).
/// Format 3: the reduced system's `outputs` lost their names (one
/// `Output` per flat variable, named by `names`). Format 4: a flat
/// variable's `displayUnit`, `min`, `max` and `nominal` moved into its
/// `rare` attributes (a format-3 reader would drop them silently).
pub const FORMAT: u64 = 4;

/// What [`Compiled::to_json`] writes.
#[derive(Serialize)]
struct Saved<'a> {
    format: u64,
    vibc: &'a str,
    model: &'a FlatModel,
    system: &'a ReducedSystem,
}

/// The part of a saved model that says which format it is in.
#[derive(Deserialize)]
struct Header {
    format: Option<u64>,
    vibc: Option<String>,
}
