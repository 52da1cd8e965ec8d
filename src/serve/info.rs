//! What the page needs to know about a compiled model: its parameters and
//! settable start values (the gauges), grouped by component; its variables
//! (the plot's choices); the analyses' candidate inputs; and the
//! mechanism to animate, recognised from the variables' names.
//!
//! In: a flat model and its reduced system. Out: [`ModelInfo`], serialised
//! for `GET /api/model`.
//!
//! Must not: decide anything the runtime decides (which values can be set
//! at run time is `vib_runtime::parameters`'); guess a mechanism from
//! anything but the connector variables of vibc's and PlanarMechanics'
//! planar frames and of translational flanges.

use crate::Input;
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use vib_compiler::{Causality, FExpr, FlatModel, ReducedSystem, ScalarType, SourceMap, Variability};
use vib_runtime::parameters::{StartRole, StartRoles};

#[derive(Serialize, Debug)]
pub struct ModelInfo {
    pub name: String,
    /// The file or class given on the command line.
    pub source: String,
    pub doc: Option<String>,
    pub experiment: ExperimentInfo,
    pub parameters: Vec<Parameter>,
    pub starts: Vec<Start>,
    pub variables: Vec<Variable>,
    /// What the time plot shows first: the position states (up to 8).
    pub plot: Vec<String>,
    /// Candidate inputs of a frequency response: input connectors and
    /// top-level inputs (cut from their drivers by the linearization).
    pub inputs: Vec<String>,
    pub mechanism: Mechanism,
    /// The structural overrides this model was compiled with (`--set` and
    /// the page's structural gauges).
    pub set: Vec<String>,
    /// The compiler's warnings, as the command line prints them.
    pub warnings: String,
    /// The files read, watched for changes.
    #[serde(skip)]
    pub files: Vec<PathBuf>,
}

#[derive(Serialize, Debug)]
pub struct ExperimentInfo {
    pub start: f64,
    pub stop: f64,
    pub interval: f64,
    pub tolerance: f64,
}

/// One parameter of the model, as a gauge.
#[derive(Serialize, Debug)]
pub struct Parameter {
    pub name: String,
    /// The component it belongs to (`""` for the model's own).
    pub group: String,
    #[serde(rename = "type")]
    pub ty: &'static str,
    pub value: f64,
    pub unit: Option<String>,
    pub min: Option<f64>,
    pub max: Option<f64>,
    pub doc: Option<String>,
    /// Its value shaped the model: changing it recompiles.
    pub structural: bool,
    /// Its binding, when it is computed from other parameters (setting it
    /// overrides that).
    pub binding: Option<String>,
    /// An enumeration parameter's type and literals (its `value` is the
    /// literal's position, from 1); empty for the others.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub enumeration: Option<String>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub literals: Vec<String>,
}

/// A start value that the initialization uses, as a gauge (`name` is
/// `x.start`).
#[derive(Serialize, Debug)]
pub struct Start {
    pub name: String,
    pub variable: String,
    pub group: String,
    pub value: f64,
    pub unit: Option<String>,
    pub min: Option<f64>,
    pub max: Option<f64>,
    pub doc: Option<String>,
    /// `initial` (the variable's value at the start) or `guess` (the
    /// initialization's first guess).
    pub role: &'static str,
}

#[derive(Serialize, Debug)]
pub struct Variable {
    pub name: String,
    pub unit: Option<String>,
    pub doc: Option<String>,
    pub state: bool,
}

/// What to animate.
#[derive(Serialize, Debug, Default)]
pub struct Mechanism {
    /// `planar`, `translational` or `none`.
    pub kind: &'static str,
    pub parts: Vec<Part>,
    /// The variables the animation reads (x and y of every frame, or the
    /// flanges' positions).
    pub variables: Vec<String>,
}

/// One drawn part: a component and the variables it is drawn from.
#[derive(Serialize, Debug)]
pub struct Part {
    pub name: String,
    /// planar: `body`, `fixed`, `joint`, `slider`, `spring`, `rod`;
    /// translational: `mass`, `fixed`, `spring`, `damper`.
    pub kind: &'static str,
    /// planar: the frames' prefixes (`rod1.frame_a`), whose `.x` and `.y`
    /// are drawn; translational: the positions (`mass.s`).
    pub at: Vec<String>,
}

pub fn describe(
    model: &FlatModel,
    sys: &ReducedSystem,
    input: &Input,
    set: &[String],
    warnings: String,
    files: Vec<PathBuf>,
) -> ModelInfo {
    let exp = vib_runtime::Experiment::of(model);
    let recorded: BTreeSet<&str> = sys
        .outputs
        .iter()
        .zip(&sys.names)
        .filter(|(o, _)| !matches!(o, vib_compiler::Output::Parameter(_)))
        .map(|(_, n)| n.as_str())
        .collect();
    let states: BTreeSet<&str> = sys.states.iter().map(|s| model.var(s.var).name.as_str()).collect();
    let text = |s: &Option<std::sync::Arc<str>>| s.as_deref().map(String::from);
    let variables = model
        .variables
        .iter()
        .filter(|v| recorded.contains(v.name.as_str()) && !v.protected)
        .map(|v| Variable {
            name: v.name.clone(),
            unit: text(&v.unit),
            doc: text(&v.doc),
            state: states.contains(v.name.as_str()),
        })
        .collect();
    ModelInfo {
        name: model.name.clone(),
        source: input.file.display().to_string(),
        doc: model.doc.clone(),
        experiment: ExperimentInfo {
            start: exp.start,
            stop: exp.stop,
            interval: exp.interval,
            tolerance: exp.solver.rtol,
        },
        parameters: gauges(model),
        starts: starts(model, sys),
        variables,
        plot: default_plot(model, sys),
        inputs: model
            .variables
            .iter()
            .filter(|v| v.causality == Causality::Input && v.variability != Variability::Parameter && !v.protected)
            .map(|v| v.name.clone())
            .collect(),
        mechanism: mechanism(model, &recorded),
        set: set.to_vec(),
        warnings,
        files,
    }
}

/// The component a name belongs to: everything before its last dot.
fn group_of(name: &str) -> String {
    name.rsplit_once('.').map(|(g, _)| g.to_string()).unwrap_or_default()
}

/// The parameters a user can change: those that are not protected, of a
/// number or Boolean type, with a value; then the enumeration parameters
/// (structural: a choice among their literals recompiles).
fn gauges(model: &FlatModel) -> Vec<Parameter> {
    model
        .variables
        .iter()
        .filter(|v| v.variability == Variability::Parameter && !v.protected && v.ty != ScalarType::String)
        .filter_map(|v| {
            let value = v.value?;
            let computed = v.binding.as_deref().filter(|b| !matches!(b, FExpr::Const(_) | FExpr::Bool(_)));
            Some(Parameter {
                name: v.name.clone(),
                group: group_of(&v.name),
                ty: match v.ty {
                    ScalarType::Real => "Real",
                    ScalarType::Integer => "Integer",
                    _ => "Boolean",
                },
                value,
                unit: v.unit.as_deref().map(String::from),
                min: v.min(),
                max: v.max(),
                doc: v.doc.as_deref().map(String::from),
                structural: v.structural,
                binding: computed.map(|b| model.expr_text(b)),
                enumeration: None,
                literals: Vec::new(),
            })
        })
        .chain(model.enumerations.iter().map(|e| Parameter {
            name: e.name.clone(),
            group: group_of(&e.name),
            ty: "Enumeration",
            value: e.literals.iter().position(|l| *l == e.value).map_or(0.0, |i| i as f64 + 1.0),
            unit: None,
            min: None,
            max: None,
            doc: e.doc.clone(),
            structural: true,
            binding: None,
            enumeration: Some(e.ty.clone()),
            literals: e.literals.clone(),
        }))
        .collect()
}

/// The start values the initialization uses: initial values, then guesses.
fn starts(model: &FlatModel, sys: &ReducedSystem) -> Vec<Start> {
    let roles = StartRoles::of(sys);
    let mut out: Vec<Start> = model
        .variables
        .iter()
        .enumerate()
        .filter(|(_, v)| !v.protected)
        .filter_map(|(i, v)| {
            let role = match roles.role(model, vib_compiler::VarId(i as u32)).ok()? {
                StartRole::Initial => "initial",
                StartRole::Guess => "guess",
                StartRole::Input => return None,
            };
            Some(Start {
                name: format!("{}.start", v.name),
                variable: v.name.clone(),
                group: group_of(&v.name),
                value: v.start_value.unwrap_or(0.0),
                unit: v.unit.as_deref().map(String::from),
                min: v.min(),
                max: v.max(),
                doc: v.doc.as_deref().map(String::from),
                role,
            })
        })
        .collect();
    out.sort_by_key(|s| s.role != "initial");
    out
}

/// The position states (derivative order 0), up to 8: what `vibc run`
/// plots by default.
pub fn default_plot(model: &FlatModel, sys: &ReducedSystem) -> Vec<String> {
    sys.states.iter().filter(|s| s.order == 0).map(|s| model.var(s.var).name.clone()).take(8).collect()
}

/// The files a compilation read that exist on disk.
pub fn source_paths(sources: &SourceMap) -> Vec<PathBuf> {
    sources.files().map(|(_, f)| PathBuf::from(&f.name)).filter(|p| p.is_file()).collect()
}

/// The mechanism, recognised from connector variables: planar frames
/// (`C.frame_a.x`, `.y`, `.phi`) or, failing those, translational flanges.
fn mechanism(model: &FlatModel, recorded: &BTreeSet<&str>) -> Mechanism {
    let planar = planar(model, recorded);
    if !planar.parts.is_empty() {
        return planar;
    }
    translational(model, recorded)
}

/// The names of a model's parameters and variables, by component.
fn members(model: &FlatModel) -> BTreeMap<String, BTreeSet<String>> {
    let mut by: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for v in &model.variables {
        if let Some((c, m)) = v.name.rsplit_once('.') {
            by.entry(c.to_string()).or_default().insert(m.to_string());
        }
    }
    by
}

fn planar(model: &FlatModel, recorded: &BTreeSet<&str>) -> Mechanism {
    let frame = |f: &str| ["x", "y", "phi"].iter().all(|c| recorded.contains(format!("{f}.{c}").as_str()));
    let by = members(model);
    let mut parts = Vec::new();
    for (c, m) in &by {
        let a = format!("{c}.frame_a");
        let b = format!("{c}.frame_b");
        let kind = match (frame(&a), frame(&b)) {
            (true, true) if m.contains("s_unstretched") || (m.contains("c") && m.contains("d")) => "spring",
            (true, true) if m.contains("phi") && m.contains("w") => "joint",
            (true, true) if m.contains("s") && m.contains("v") => "slider",
            (true, true) => "rod",
            (true, false) if m.contains("m") => "body",
            (false, true) if !m.contains("m") => "fixed",
            _ => continue,
        };
        let at: Vec<String> = [a, b].into_iter().filter(|f| frame(f)).collect();
        parts.push(Part { name: c.clone(), kind, at });
    }
    let variables = parts
        .iter()
        .flat_map(|p| p.at.iter().flat_map(|f| [format!("{f}.x"), format!("{f}.y")]))
        .collect::<BTreeSet<_>>();
    Mechanism {
        kind: if parts.is_empty() { "none" } else { "planar" },
        parts,
        variables: variables.into_iter().collect(),
    }
}

fn translational(model: &FlatModel, recorded: &BTreeSet<&str>) -> Mechanism {
    let has = |n: String| recorded.contains(n.as_str()).then_some(n);
    let by = members(model);
    let mut parts = Vec::new();
    for (c, m) in &by {
        let part = if m.contains("m") && m.contains("s") && m.contains("v") {
            has(format!("{c}.s")).map(|s| ("mass", vec![s]))
        } else if m.contains("s0") && by.contains_key(&format!("{c}.flange")) {
            has(format!("{c}.flange.s")).map(|s| ("fixed", vec![s]))
        } else if by.contains_key(&format!("{c}.flange_a")) && by.contains_key(&format!("{c}.flange_b")) {
            let kind = if m.contains("c") {
                "spring"
            } else if m.contains("d") {
                "damper"
            } else {
                continue;
            };
            match (has(format!("{c}.flange_a.s")), has(format!("{c}.flange_b.s"))) {
                (Some(a), Some(b)) => Some((kind, vec![a, b])),
                _ => None,
            }
        } else {
            None
        };
        if let Some((kind, at)) = part {
            parts.push(Part { name: c.clone(), kind, at });
        }
    }
    if !parts.iter().any(|p| p.kind == "mass") {
        return Mechanism { kind: "none", ..Mechanism::default() };
    }
    let variables = parts.iter().flat_map(|p| p.at.iter().cloned()).collect::<BTreeSet<_>>();
    Mechanism { kind: "translational", parts, variables: variables.into_iter().collect() }
}
