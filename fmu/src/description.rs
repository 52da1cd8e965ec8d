//! The FMU's variables and its `modelDescription.xml`: which value
//! reference stands for what (parameters, calculated parameters,
//! constants, inputs, recorded variables with their settable start values,
//! the states' derivatives), and the XML an importer reads. The library's
//! fmi2 functions use the same numbering, so the two always agree.

use std::collections::HashSet;
use vib_compiler::flatten::flat::{ScalarType, VarId, Variability};
use vib_runtime::exchange::Exchange;
use vib_runtime::parameters::StartRole;
use vib_runtime::Compiled;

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
fn variables_of(c: &Compiled, sim: &vib_runtime::simulate::Simulator) -> Vec<FmuVar> {
    let m = &c.model;
    let mut out = Vec::new();
    let var = |i: usize, kind: Kind| {
        let v = &m.variables[i];
        let output = v.causality == vib_compiler::flatten::flat::Causality::Output && !v.name.contains('.');
        FmuVar {
            name: v.name.clone(),
            ty: v.ty,
            kind,
            output,
            unit: v.unit.as_deref().map(String::from),
            description: v.doc.as_deref().map(String::from),
            min: v.min,
            max: v.max,
            nominal: v.nominal.filter(|n| n.is_finite() && *n != 0.0).map(f64::abs),
        }
    };
    let exported = |i: usize| m.variables[i].ty != ScalarType::String;
    let settable = |i: usize| vib_runtime::parameters::settable_id(m, VarId(i as u32)).is_ok();
    for (i, v) in m.variables.iter().enumerate() {
        if exported(i) && v.variability == Variability::Parameter && settable(i) {
            out.push(var(i, Kind::Parameter(VarId(i as u32), v.value.unwrap_or(0.0))));
        }
    }
    for (i, v) in m.variables.iter().enumerate() {
        let Some(value) = v.value else { continue };
        if !exported(i) || v.protected {
            continue;
        }
        match v.variability {
            Variability::Parameter if !settable(i) => out.push(var(i, Kind::Calculated(value))),
            Variability::Constant => out.push(var(i, Kind::Constant(value))),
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
    let roles = vib_runtime::parameters::StartRoles::of(&c.system);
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
fn settable_start(
    c: &Compiled,
    roles: &vib_runtime::parameters::StartRoles,
    i: usize,
    starts: &[f64],
) -> Option<Start> {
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

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// `modelDescription.xml`, with the Model Exchange and/or Co-Simulation
/// interface (Model Exchange only if the model supports it).
pub fn model_description(c: &Compiled, model_identifier: &str, guid: &str, kind: FmuKind) -> String {
    let exp = c.experiment();
    // One lowering for the variables and the event indicators.
    let sim = c.simulator();
    let vars = variables_of(c, &sim);
    let me = kind.model_exchange() && supports_model_exchange(c, &vars);
    let mut x = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    x += &format!(
        "<fmiModelDescription fmiVersion=\"2.0\" modelName=\"{}\" guid=\"{guid}\" description=\"{}\" generationTool=\"vibc {}\" variableNamingConvention=\"structured\" numberOfEventIndicators=\"{}\">\n",
        xml_escape(&c.model.name),
        xml_escape(c.model.doc.as_deref().unwrap_or("")),
        env!("CARGO_PKG_VERSION"),
        if me { Exchange::indicator_count(&sim) } else { 0 }
    );
    if me {
        x += &format!("  <ModelExchange modelIdentifier=\"{}\" canNotUseMemoryManagementFunctions=\"true\" providesDirectionalDerivative=\"true\"/>\n", xml_escape(model_identifier));
    }
    if kind.co_simulation() {
        x += &format!("  <CoSimulation modelIdentifier=\"{}\" canHandleVariableCommunicationStepSize=\"true\" canBeInstantiatedOnlyOncePerProcess=\"false\" canNotUseMemoryManagementFunctions=\"true\"/>\n", xml_escape(model_identifier));
    }
    let mut units: Vec<&str> = vars.iter().filter_map(|v| v.unit.as_deref()).collect();
    units.sort_unstable();
    units.dedup();
    if !units.is_empty() {
        x += "  <UnitDefinitions>\n";
        for u in units {
            x += &format!("    <Unit name=\"{}\"/>\n", xml_escape(u));
        }
        x += "  </UnitDefinitions>\n";
    }
    x += &format!(
        "  <DefaultExperiment startTime=\"{}\" stopTime=\"{}\" tolerance=\"{}\" stepSize=\"{}\"/>\n",
        exp.start, exp.stop, exp.solver.rtol, exp.interval
    );
    x += "  <ModelVariables>\n";
    for (vr, v) in vars.iter().enumerate() {
        x += &scalar_variable(vr, v);
    }
    x += "  </ModelVariables>\n  <ModelStructure>\n";
    let outputs: Vec<usize> = vars.iter().enumerate().filter(|(_, v)| v.output).map(|(i, _)| i + 1).collect();
    if !outputs.is_empty() {
        x += "    <Outputs>\n";
        for i in &outputs {
            x += &format!("      <Unknown index=\"{i}\"/>\n");
        }
        x += "    </Outputs>\n";
    }
    let derivatives: Vec<usize> =
        vars.iter().enumerate().filter(|(_, v)| matches!(v.kind, Kind::Derivative(..))).map(|(i, _)| i + 1).collect();
    if me && !derivatives.is_empty() {
        x += "    <Derivatives>\n";
        for i in &derivatives {
            x += &format!("      <Unknown index=\"{i}\"/>\n");
        }
        x += "    </Derivatives>\n";
    }
    let initial = initial_unknowns(&vars, me);
    if !initial.is_empty() {
        x += "    <InitialUnknowns>\n";
        for i in initial {
            x += &format!("      <Unknown index=\"{i}\"/>\n");
        }
        x += "    </InitialUnknowns>\n";
    }
    x += "  </ModelStructure>\n</fmiModelDescription>\n";
    x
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
fn scalar_variable(vr: usize, v: &FmuVar) -> String {
    let desc = v.description.as_ref().map(|d| format!(" description=\"{}\"", xml_escape(d))).unwrap_or_default();
    let (ty, continuous) = match v.ty {
        ScalarType::Integer => ("Integer", "discrete"),
        ScalarType::Boolean => ("Boolean", "discrete"),
        _ => ("Real", "continuous"),
    };
    let number = |x: f64| match v.ty {
        ScalarType::Boolean => (if x != 0.0 { "true" } else { "false" }).to_string(),
        ScalarType::Integer => format!("{}", x as i64),
        _ => format!("{x:?}"),
    };
    let mut type_attrs = String::new();
    let (causality, variability, initial) = match &v.kind {
        Kind::Parameter(_, value) => {
            type_attrs += &format!(" start=\"{}\"", number(*value));
            ("parameter", "fixed", Some("exact"))
        }
        Kind::Calculated(_) => ("calculatedParameter", "fixed", Some("calculated")),
        Kind::Input(_, value) => {
            type_attrs += &format!(" start=\"{}\"", number(*value));
            ("input", continuous, None)
        }
        Kind::Constant(value) => {
            type_attrs += &format!(" start=\"{}\"", number(*value));
            ("local", "constant", Some("exact"))
        }
        Kind::Variable(_, start) => match start {
            Some(s) => {
                type_attrs += &format!(" start=\"{}\"", number(s.value));
                ("local", continuous, Some(if s.role == StartRole::Initial { "exact" } else { "approx" }))
            }
            None => (if v.output { "output" } else { "local" }, continuous, None),
        },
        Kind::Derivative(_, state) => {
            type_attrs += &format!(" derivative=\"{}\"", state + 1);
            ("local", "continuous", None)
        }
    };
    if let (Some(u), ScalarType::Real) = (&v.unit, v.ty) {
        type_attrs += &format!(" unit=\"{}\"", xml_escape(u));
    }
    for (attr, value) in [("min", v.min), ("max", v.max), ("nominal", v.nominal)] {
        if let (Some(x), ScalarType::Real | ScalarType::Integer) = (value.filter(|x| x.is_finite()), v.ty) {
            if attr != "nominal" || v.ty == ScalarType::Real {
                type_attrs += &format!(" {attr}=\"{}\"", number(x));
            }
        }
    }
    let initial = initial.map(|i| format!(" initial=\"{i}\"")).unwrap_or_default();
    format!(
        "    <ScalarVariable name=\"{}\" valueReference=\"{vr}\" causality=\"{causality}\" variability=\"{variability}\"{initial}{desc}>\n      <{ty}{type_attrs}/>\n    </ScalarVariable>\n",
        xml_escape(&v.name)
    )
}
