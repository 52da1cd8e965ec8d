//! The FMU's variables and its `modelDescription.xml`: which value
//! reference stands for what (parameters, calculated parameters,
//! constants, inputs, recorded variables with their settable start values,
//! the states' derivatives), and the XML an importer reads. The library's
//! fmi2 functions use the same numbering, so the two always agree.

use quick_xml::events::attributes::Attribute;
use quick_xml::events::{BytesDecl, BytesStart, Event};
use quick_xml::name::QName;
use quick_xml::Writer;
use std::borrow::Cow;
use std::collections::HashSet;
use vib_compiler::flatten::flat;
use vib_compiler::{ScalarType, VarId};
use vib_runtime::{Compiled, Exchange, StartRole};

/// The FMI interfaces an FMU offers (`vibc export-fmu --kind cs|me|both`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FmuKind {
    ModelExchange,
    CoSimulation,
    Both,
}

impl FmuKind {
    /// Offers Model Exchange.
    pub fn model_exchange(self) -> bool {
        self != FmuKind::CoSimulation
    }

    /// Offers Co-Simulation.
    pub fn co_simulation(self) -> bool {
        self != FmuKind::ModelExchange
    }

    /// The interfaces by name: "Model Exchange", "Co-Simulation", or both.
    pub fn interfaces(self) -> &'static str {
        match self {
            FmuKind::ModelExchange => "Model Exchange",
            FmuKind::CoSimulation => "Co-Simulation",
            FmuKind::Both => "Model Exchange and Co-Simulation",
        }
    }
}

/// `cs`, `me` or `both`; the error says which spellings there are.
impl std::str::FromStr for FmuKind {
    type Err = String;

    fn from_str(s: &str) -> Result<FmuKind, String> {
        match s {
            "me" => Ok(FmuKind::ModelExchange),
            "cs" => Ok(FmuKind::CoSimulation),
            "both" => Ok(FmuKind::Both),
            _ => Err("`cs`, `me` or `both`".to_string()),
        }
    }
}

/// The spelling [`FmuKind::from_str`](std::str::FromStr::from_str) reads.
impl std::fmt::Display for FmuKind {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str(match self {
            FmuKind::ModelExchange => "me",
            FmuKind::CoSimulation => "cs",
            FmuKind::Both => "both",
        })
    }
}

/// What a value reference stands for.
#[derive(Clone, Debug, PartialEq)]
pub enum Kind {
    /// A parameter that can be set before initialization (its value).
    Parameter(VarId, f64),
    /// A structural parameter: its value shaped the compiled model, so it
    /// is a calculated parameter of the FMU (read, not set).
    Calculated(f64),
    /// A constant.
    Constant(f64),
    /// A top-level `input` of the model, with its start value: set by the
    /// importer at any time (held until set again).
    Input(VarId, f64),
    /// A recorded variable: its column in the simulation's results, and the
    /// start value that can be set before initialization, if any.
    Variable(usize, Option<Start>),
    /// The derivative of state `k` (Model Exchange), with the value
    /// reference of the state.
    Derivative(usize, u32),
}

/// A start value an importer can set: the variable it belongs to, the
/// model's value, and whether it is the initial value (`initial="exact"`)
/// or a guess of the initialization (`initial="approx"`).
#[derive(Clone, Debug, PartialEq)]
pub struct Start {
    pub var: VarId,
    pub value: f64,
    pub role: StartRole,
}

/// A variable of the FMU, value reference = its index.
#[derive(Clone, Debug)]
pub struct FmuVar {
    pub name: String,
    /// Real, Integer or Boolean (the fmi2 function that reads and sets it).
    pub ty: ScalarType,
    pub kind: Kind,
    /// A top-level `output` of the model (causality "output").
    pub output: bool,
    pub unit: Option<String>,
    pub description: Option<String>,
    /// The `min`, `max` and `nominal` attributes (Real variables): the
    /// importer's bounds and the scale of its absolute tolerance.
    pub min: Option<f64>,
    pub max: Option<f64>,
    pub nominal: Option<f64>,
}

/// The FMU's variables: the parameters and constants (settable ones first
/// in the model's order, then the others), every recorded variable, and the
/// states' derivatives. String variables are not exported.
pub fn variables(c: &Compiled) -> Vec<FmuVar> {
    variables_of(c, &c.simulator())
}

/// [`variables`], with the recorded variables of a simulator already
/// lowered from `c` (lowering is the expensive part).
fn variables_of(c: &Compiled, sim: &vib_runtime::Simulator) -> Vec<FmuVar> {
    let m = &c.model;
    let mut out = Vec::new();
    let var = |i: usize, kind: Kind| {
        let v = &m.variables[i];
        let output = v.causality == vib_compiler::Causality::Output && !v.name.contains('.');
        FmuVar {
            name: v.name.clone(),
            ty: v.ty,
            kind,
            output,
            unit: v.unit.as_deref().map(String::from),
            description: v.doc.as_deref().map(String::from),
            min: v.min(),
            max: v.max(),
            nominal: v.nominal().filter(|n| n.is_finite() && *n != 0.0).map(f64::abs),
        }
    };
    let exported = |i: usize| m.variables[i].ty != ScalarType::String;
    let settable = |i: usize| vib_runtime::parameters::settable_id(m, VarId(i as u32)).is_ok();
    for (i, v) in m.variables.iter().enumerate() {
        if exported(i) && v.variability == flat::Variability::Parameter && settable(i) {
            out.push(var(i, Kind::Parameter(VarId(i as u32), v.value.unwrap_or(0.0))));
        }
    }
    for (i, v) in m.variables.iter().enumerate() {
        let Some(value) = v.value else { continue };
        if !exported(i) || v.protected {
            continue;
        }
        match v.variability {
            flat::Variability::Parameter if !settable(i) => out.push(var(i, Kind::Calculated(value))),
            flat::Variability::Constant => out.push(var(i, Kind::Constant(value))),
            _ => {}
        }
    }
    let given = vib_runtime::parameters::evaluate(m, &mut c.system.pool.clone(), &[], &[]);
    for (i, v) in m.variables.iter().enumerate() {
        if exported(i) && v.external_input {
            out.push(var(i, Kind::Input(VarId(i as u32), given.start[i])));
        }
    }
    let index: std::collections::HashMap<&str, usize> =
        m.variables.iter().enumerate().map(|(i, v)| (v.name.as_str(), i)).collect();
    let roles = vib_runtime::StartRoles::of(&c.system);
    for (k, name) in sim.variable_names().enumerate() {
        let Some(&i) = index.get(name) else { continue };
        if !exported(i) {
            continue;
        }
        let mut v = var(i, Kind::Variable(k, None));
        // An output is calculated: it has no start value of its own.
        if !v.output {
            v.kind = Kind::Variable(k, settable_start(c, &roles, i, &given.start));
        }
        out.push(v);
    }
    // The states' derivatives, for Model Exchange.
    let vr_of: std::collections::HashMap<String, usize> =
        out.iter().enumerate().map(|(vr, v)| (v.name.clone(), vr)).collect();
    for (k, s) in c.system.states.iter().enumerate() {
        let name = c.system.sym_name(*s);
        if let Some(&vr) = vr_of.get(&name) {
            out.push(FmuVar {
                name: format!("der({name})"),
                ty: ScalarType::Real,
                kind: Kind::Derivative(k, vr as u32),
                output: false,
                unit: None,
                description: None,
                min: None,
                max: None,
                nominal: None,
            });
        }
    }
    out
}

/// The start value of Real variable `i` that an importer may set: an
/// initial value, or a guess the model gives explicitly.
fn settable_start(c: &Compiled, roles: &vib_runtime::StartRoles, i: usize, starts: &[f64]) -> Option<Start> {
    let v = &c.model.variables[i];
    if v.ty != ScalarType::Real {
        return None;
    }
    let var = VarId(i as u32);
    let role = roles.role(&c.model, var).ok()?;
    let explicit = v.start.is_some() || v.start_value.is_some();
    (role == StartRole::Initial || explicit).then(|| Start { var, value: starts[i], role })
}

/// Can the model be exported for Model Exchange (every state a
/// variable)? `vars` are its [`variables`].
pub fn supports_model_exchange(c: &Compiled, vars: &[FmuVar]) -> bool {
    vars.iter().filter(|v| matches!(v.kind, Kind::Derivative(..))).count() == c.system.states.len()
}

/// A stable GUID for a compiled model (from its JSON).
pub fn guid(model_json: &str) -> String {
    // FNV-1a, twice with different seeds, as 32 hex digits.
    let hash = |seed: u64| model_json.bytes().fold(seed, |h, b| (h ^ b as u64).wrapping_mul(0x100000001b3));
    let (a, b) = (hash(0xcbf29ce484222325), hash(0x84222325cbf29ce4));
    format!(
        "{{{:08x}-{:04x}-{:04x}-{:04x}-{:012x}}}",
        a >> 32,
        (a >> 16) & 0xffff,
        a & 0xffff,
        b >> 48,
        b & 0xffff_ffff_ffff
    )
}

/// An attribute value as XML 1.0 can carry it: `&`, `<`, `>` and `"` as
/// entities; tab, line feed and carriage return as character references
/// (written as they are, a reader would turn them into spaces); and the
/// characters XML 1.0 cannot represent at all, not even as references (the
/// other C0 controls, U+FFFE, U+FFFF), replaced by U+FFFD, the replacement
/// character. Everything else as it is.
fn xml_escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\t' => out.push_str("&#9;"),
            '\n' => out.push_str("&#10;"),
            '\r' => out.push_str("&#13;"),
            c if !is_xml_char(c) => out.push('\u{FFFD}'),
            c => out.push(c),
        }
    }
    out
}

/// XML 1.0's `Char` production (§2.2): #x9 | #xA | #xD | [#x20-#xD7FF] |
/// [#xE000-#xFFFD] | [#x10000-#x10FFFF] (a Rust `char` is never a surrogate).
pub(crate) fn is_xml_char(c: char) -> bool {
    matches!(c, '\t' | '\n' | '\r' | '\u{20}'..='\u{FFFD}' | '\u{10000}'..)
}

/// A `<ScalarVariable>`'s causality (FMI 2.0, §2.2.7).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Causality {
    Parameter,
    CalculatedParameter,
    Input,
    Output,
    Local,
}

impl Causality {
    fn as_str(self) -> &'static str {
        match self {
            Causality::Parameter => "parameter",
            Causality::CalculatedParameter => "calculatedParameter",
            Causality::Input => "input",
            Causality::Output => "output",
            Causality::Local => "local",
        }
    }
}

/// A `<ScalarVariable>`'s variability (FMI 2.0, §2.2.7).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Variability {
    Constant,
    Fixed,
    Discrete,
    Continuous,
}

impl Variability {
    fn as_str(self) -> &'static str {
        match self {
            Variability::Constant => "constant",
            Variability::Fixed => "fixed",
            Variability::Discrete => "discrete",
            Variability::Continuous => "continuous",
        }
    }
}

/// A `<ScalarVariable>`'s `initial` attribute (FMI 2.0, §2.2.7).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Initial {
    Exact,
    Approx,
    Calculated,
}

impl Initial {
    fn as_str(self) -> &'static str {
        match self {
            Initial::Exact => "exact",
            Initial::Approx => "approx",
            Initial::Calculated => "calculated",
        }
    }
}

/// An XML element's start tag with its attributes, in order.
struct Tag(BytesStart<'static>);

impl Tag {
    fn new(name: &'static str) -> Tag {
        Tag(BytesStart::new(name))
    }

    /// Adds `key="value"`, the value escaped.
    fn attr(mut self, key: &'static str, value: impl AsRef<str>) -> Tag {
        self.0.push_attribute(Attribute { key: QName(key), value: Cow::Owned(xml_escape(value.as_ref())) });
        self
    }

    /// Adds the attribute if there is a value.
    fn attr_opt(self, key: &'static str, value: Option<impl AsRef<str>>) -> Tag {
        match value {
            Some(v) => self.attr(key, v),
            None => self,
        }
    }
}

/// `modelDescription.xml` as it is written: two-space indentation, one
/// element a line.
struct Xml(Writer<Vec<u8>>);

impl Xml {
    /// `<tag …/>`.
    fn empty(&mut self, tag: Tag) -> std::io::Result<()> {
        self.0.write_event(Event::Empty(tag.0))
    }

    /// `<tag …>`, what `inner` writes, `</tag>`.
    fn element(&mut self, tag: Tag, inner: impl FnOnce(&mut Xml) -> std::io::Result<()>) -> std::io::Result<()> {
        let end = tag.0.to_end().into_owned();
        self.0.write_event(Event::Start(tag.0))?;
        inner(self)?;
        self.0.write_event(Event::End(end))
    }

    /// `<tag>` with an `<Unknown index="…"/>` for each of `indices`, if
    /// there are any.
    fn unknowns(&mut self, tag: &'static str, indices: &[usize]) -> std::io::Result<()> {
        if indices.is_empty() {
            return Ok(());
        }
        self.element(Tag::new(tag), |x| {
            indices.iter().try_for_each(|i| x.empty(Tag::new("Unknown").attr("index", i.to_string())))
        })
    }
}

/// `modelDescription.xml`, with the Model Exchange and/or Co-Simulation
/// interface (Model Exchange only if the model supports it).
pub fn model_description(c: &Compiled, model_identifier: &str, guid: &str, kind: FmuKind) -> String {
    let mut xml = Xml(Writer::new_with_indent(Vec::new(), b' ', 2));
    write_description(&mut xml, c, model_identifier, guid, kind).expect("writing XML to memory cannot fail");
    let mut text = String::from_utf8(xml.0.into_inner()).expect("the XML is written from strings");
    text.push('\n');
    text
}

fn write_description(
    x: &mut Xml,
    c: &Compiled,
    model_identifier: &str,
    guid: &str,
    kind: FmuKind,
) -> std::io::Result<()> {
    let exp = c.experiment();
    // One lowering for the variables and the event indicators.
    let sim = c.simulator();
    let vars = variables_of(c, &sim);
    let me = kind.model_exchange() && supports_model_exchange(c, &vars);
    x.0.write_event(Event::Decl(BytesDecl::new("1.0", Some("UTF-8"), None)))?;
    let root = Tag::new("fmiModelDescription")
        .attr("fmiVersion", "2.0")
        .attr("modelName", &c.model.name)
        .attr("guid", guid)
        .attr("description", c.model.doc.as_deref().unwrap_or(""))
        .attr("generationTool", concat!("vibc ", env!("CARGO_PKG_VERSION")))
        .attr("variableNamingConvention", "structured")
        .attr("numberOfEventIndicators", (if me { Exchange::indicator_count(&sim) } else { 0 }).to_string());
    x.element(root, |x| {
        if me {
            x.empty(
                Tag::new("ModelExchange")
                    .attr("modelIdentifier", model_identifier)
                    .attr("canNotUseMemoryManagementFunctions", "true")
                    .attr("providesDirectionalDerivative", "true"),
            )?;
        }
        if kind.co_simulation() {
            x.empty(
                Tag::new("CoSimulation")
                    .attr("modelIdentifier", model_identifier)
                    .attr("canHandleVariableCommunicationStepSize", "true")
                    .attr("canBeInstantiatedOnlyOncePerProcess", "false")
                    .attr("canNotUseMemoryManagementFunctions", "true"),
            )?;
        }
        let mut units: Vec<&str> = vars.iter().filter_map(|v| v.unit.as_deref()).collect();
        units.sort_unstable();
        units.dedup();
        if !units.is_empty() {
            x.element(Tag::new("UnitDefinitions"), |x| {
                units.iter().try_for_each(|u| x.empty(Tag::new("Unit").attr("name", u)))
            })?;
        }
        x.empty(
            Tag::new("DefaultExperiment")
                .attr("startTime", exp.start.to_string())
                .attr("stopTime", exp.stop.to_string())
                .attr("tolerance", exp.solver.rtol.to_string())
                .attr("stepSize", exp.interval.to_string()),
        )?;
        x.element(Tag::new("ModelVariables"), |x| {
            vars.iter().enumerate().try_for_each(|(vr, v)| scalar_variable(x, vr, v))
        })?;
        x.element(Tag::new("ModelStructure"), |x| {
            let outputs: Vec<usize> = vars.iter().enumerate().filter(|(_, v)| v.output).map(|(i, _)| i + 1).collect();
            x.unknowns("Outputs", &outputs)?;
            if me {
                let derivatives: Vec<usize> = vars
                    .iter()
                    .enumerate()
                    .filter(|(_, v)| matches!(v.kind, Kind::Derivative(..)))
                    .map(|(i, _)| i + 1)
                    .collect();
                x.unknowns("Derivatives", &derivatives)?;
            }
            x.unknowns("InitialUnknowns", &initial_unknowns(&vars, me))
        })
    })
}

/// What the importer computes in initialization mode (1-based indices, in
/// order): the outputs, the calculated parameters and, for Model Exchange,
/// the states without an exact start value and every state derivative.
fn initial_unknowns(vars: &[FmuVar], me: bool) -> Vec<usize> {
    let state_vrs: HashSet<u32> =
        vars.iter().filter_map(|v| if let Kind::Derivative(_, s) = v.kind { Some(s) } else { None }).collect();
    let exact = |v: &FmuVar| matches!(&v.kind, Kind::Variable(_, Some(s)) if s.role == StartRole::Initial);
    (0..vars.len())
        .filter(|&vr| match &vars[vr].kind {
            _ if vars[vr].output => true,
            Kind::Calculated(_) => true,
            Kind::Derivative(..) => me,
            Kind::Variable(..) => me && state_vrs.contains(&(vr as u32)) && !exact(&vars[vr]),
            _ => false,
        })
        .map(|vr| vr + 1)
        .collect()
}

/// One `<ScalarVariable>` element.
fn scalar_variable(x: &mut Xml, vr: usize, v: &FmuVar) -> std::io::Result<()> {
    let (ty, continuous) = match v.ty {
        ScalarType::Integer => ("Integer", Variability::Discrete),
        ScalarType::Boolean => ("Boolean", Variability::Discrete),
        _ => ("Real", Variability::Continuous),
    };
    let number = |x: f64| match v.ty {
        ScalarType::Boolean => (if x != 0.0 { "true" } else { "false" }).to_string(),
        ScalarType::Integer => format!("{}", x as i64),
        _ => format!("{x:?}"),
    };
    let mut typed = Tag::new(ty);
    let (causality, variability, initial) = match &v.kind {
        Kind::Parameter(_, value) => {
            typed = typed.attr("start", number(*value));
            (Causality::Parameter, Variability::Fixed, Some(Initial::Exact))
        }
        Kind::Calculated(_) => (Causality::CalculatedParameter, Variability::Fixed, Some(Initial::Calculated)),
        Kind::Input(_, value) => {
            typed = typed.attr("start", number(*value));
            (Causality::Input, continuous, None)
        }
        Kind::Constant(value) => {
            typed = typed.attr("start", number(*value));
            (Causality::Local, Variability::Constant, Some(Initial::Exact))
        }
        Kind::Variable(_, start) => match start {
            Some(s) => {
                typed = typed.attr("start", number(s.value));
                let initial = if s.role == StartRole::Initial { Initial::Exact } else { Initial::Approx };
                (Causality::Local, continuous, Some(initial))
            }
            None => (if v.output { Causality::Output } else { Causality::Local }, continuous, None),
        },
        Kind::Derivative(_, state) => {
            typed = typed.attr("derivative", (state + 1).to_string());
            (Causality::Local, Variability::Continuous, None)
        }
    };
    if let (Some(u), ScalarType::Real) = (&v.unit, v.ty) {
        typed = typed.attr("unit", u);
    }
    for (attr, value) in [("min", v.min), ("max", v.max), ("nominal", v.nominal)] {
        if let (Some(x), ScalarType::Real | ScalarType::Integer) = (value.filter(|x| x.is_finite()), v.ty) {
            if attr != "nominal" || v.ty == ScalarType::Real {
                typed = typed.attr(attr, number(x));
            }
        }
    }
    let variable = Tag::new("ScalarVariable")
        .attr("name", &v.name)
        .attr("valueReference", vr.to_string())
        .attr("causality", causality.as_str())
        .attr("variability", variability.as_str())
        .attr_opt("initial", initial.map(Initial::as_str))
        .attr_opt("description", v.description.as_deref());
    x.element(variable, |x| x.empty(typed))
}
