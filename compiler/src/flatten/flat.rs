//! The flat model: the output IR of `flatten` and the input of the
//! structural stages. Variables are identified by [`VarId`]; names are for
//! display. Every equation keeps its origin and source span.

use crate::builtins::Func;
use crate::diagnostic::{SourceMap, Span};
/// Re-exported: other crates name it here.
pub use crate::fmt::fmt_num;
use serde::{Deserialize, Serialize};
use serde_json::Value as Json;
use std::fmt::Write as _;
use std::sync::Arc;

#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct VarId(pub u32);

#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScalarType {
    Real,
    Integer,
    Boolean,
    String,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Variability {
    Constant,
    Parameter,
    Discrete,
    Continuous,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Causality {
    None,
    Input,
    Output,
}

/// Modelica's `StateSelect`, ordered from "never" to "always".
#[derive(Copy, Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StateSelect {
    Never,
    Avoid,
    #[default]
    Default,
    Prefer,
    Always,
}

impl StateSelect {
    pub fn from_literal(s: &str) -> Option<StateSelect> {
        Some(match s {
            "never" => StateSelect::Never,
            "avoid" => StateSelect::Avoid,
            "default" => StateSelect::Default,
            "prefer" => StateSelect::Prefer,
            "always" => StateSelect::Always,
            _ => return None,
        })
    }
    pub fn literal(self) -> &'static str {
        match self {
            StateSelect::Never => "never",
            StateSelect::Avoid => "avoid",
            StateSelect::Default => "default",
            StateSelect::Prefer => "prefer",
            StateSelect::Always => "always",
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FlatVar {
    /// Instance path, e.g. `k[3].flange_b.f`.
    pub name: String,
    pub ty: ScalarType,
    pub variability: Variability,
    pub causality: Causality,
    pub flow: bool,
    /// An input of the simulated model itself: known from outside, not an
    /// unknown of the equation system.
    pub external_input: bool,
    pub protected: bool,
    pub fixed: Option<bool>,
    pub state_select: StateSelect,
    /// A parameter whose value shaped the model (an array size, a loop
    /// range, an `if`-equation condition, …) or that is `final`: only the
    /// compiler can change it (recompiling, or reporting why not); the
    /// others can change at run time.
    pub structural: bool,
    /// The binding of a parameter or constant (variables' bindings become
    /// equations). Boxed, as `start` is: most variables have neither, and
    /// a large model has hundreds of thousands of variables.
    pub binding: Option<Box<FExpr>>,
    /// The compile-time value of a parameter or constant (Booleans as 0/1).
    pub value: Option<f64>,
    pub start: Option<Box<FExpr>>,
    pub start_value: Option<f64>,
    /// Units and doc strings are shared between the many variables that
    /// declare the same one.
    pub unit: Option<Arc<str>>,
    pub doc: Option<Arc<str>>,
    /// `displayUnit`, `min`, `max` and `nominal`, out of line: set on few
    /// variables (read them with [`FlatVar::min`] and its siblings, set
    /// them through [`FlatVar::rare_mut`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rare: Option<Box<RareAttributes>>,
    /// The declaration in its class.
    pub span: Span,
    /// The declaration of the outermost component on the path, in the
    /// user's model: where to point when talking about this variable.
    pub user_span: Span,
}

/// The attributes of a [`FlatVar`] that most variables leave unset.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RareAttributes {
    pub display_unit: Option<Arc<str>>,
    pub min: Option<f64>,
    pub max: Option<f64>,
    pub nominal: Option<f64>,
}

impl FlatVar {
    /// A variable declared at `span`, with no attributes, binding or value
    /// yet (not an input, not a flow, not protected, not structural).
    pub fn new(name: String, ty: ScalarType, variability: Variability, span: Span) -> FlatVar {
        FlatVar {
            name,
            ty,
            variability,
            causality: Causality::None,
            flow: false,
            external_input: false,
            protected: false,
            fixed: None,
            state_select: StateSelect::Default,
            structural: false,
            binding: None,
            value: None,
            start: None,
            start_value: None,
            unit: None,
            doc: None,
            rare: None,
            span,
            user_span: span,
        }
    }

    /// `displayUnit`, if declared.
    pub fn display_unit(&self) -> Option<&Arc<str>> {
        self.rare.as_ref().and_then(|r| r.display_unit.as_ref())
    }

    /// `min`, if declared.
    pub fn min(&self) -> Option<f64> {
        self.rare.as_ref().and_then(|r| r.min)
    }

    /// `max`, if declared.
    pub fn max(&self) -> Option<f64> {
        self.rare.as_ref().and_then(|r| r.max)
    }

    /// `nominal`, if declared.
    pub fn nominal(&self) -> Option<f64> {
        self.rare.as_ref().and_then(|r| r.nominal)
    }

    /// The rarely set attributes, to set one (allocated on first use).
    pub fn rare_mut(&mut self) -> &mut RareAttributes {
        self.rare.get_or_insert_with(Box::default)
    }

    pub fn is_unknown(&self) -> bool {
        matches!(self.variability, Variability::Continuous | Variability::Discrete) && !self.external_input
    }

    /// Does it change only at events: an Integer, a Boolean, or a
    /// `discrete` Real (a variable a `when` assigns is one too, which only
    /// the whole model tells: `FlatModel::when_assigned`)?
    pub fn is_discrete(&self) -> bool {
        self.ty != ScalarType::Real || self.variability == Variability::Discrete
    }
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
    Pow,
    Lt,
    Le,
    Gt,
    Ge,
    Eq,
    Ne,
    And,
    Or,
}

impl BinOp {
    pub fn symbol(self) -> &'static str {
        match self {
            BinOp::Add => "+",
            BinOp::Sub => "-",
            BinOp::Mul => "*",
            BinOp::Div => "/",
            BinOp::Pow => "^",
            BinOp::Lt => "<",
            BinOp::Le => "<=",
            BinOp::Gt => ">",
            BinOp::Ge => ">=",
            BinOp::Eq => "==",
            BinOp::Ne => "<>",
            BinOp::And => "and",
            BinOp::Or => "or",
        }
    }
    fn precedence(self) -> u8 {
        match self {
            BinOp::Or => 1,
            BinOp::And => 2,
            BinOp::Lt | BinOp::Le | BinOp::Gt | BinOp::Ge | BinOp::Eq | BinOp::Ne => 4,
            BinOp::Add | BinOp::Sub => 5,
            BinOp::Mul | BinOp::Div => 6,
            BinOp::Pow => 8,
        }
    }
}

/// A scalar expression over flat variables.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum FExpr {
    Const(f64),
    Bool(bool),
    Var(VarId),
    Time,
    /// `initial()`: true while the initial conditions are solved, false
    /// during the integration.
    Initial,
    /// `terminal()`: true at the stop time only, once the integration has
    /// reached it.
    Terminal,
    Der(Box<FExpr>),
    Neg(Box<FExpr>),
    Not(Box<FExpr>),
    Binary(BinOp, Box<FExpr>, Box<FExpr>),
    Call(Func, Vec<FExpr>),
    If(Box<FExpr>, Box<FExpr>, Box<FExpr>),
    /// A call of a Modelica function whose arguments vary in time and
    /// that could not be inlined: run by the function interpreter on the
    /// runtime's tape, differentiated by its derivative function.
    FnCall(Box<FnCall>),
    /// An event operator (`pre`, `edge`, `change`, `sample`) and its
    /// arguments; `pre`, `edge` and `change` take one variable.
    Event(EventOp, Vec<FExpr>),
}

/// A run-time call of a function of the compilation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FnCall {
    /// The function's full name.
    pub name: String,
    /// The function, in the model's table.
    pub func: crate::function::FnId,
    /// The sizes of each input's argument (empty: a scalar); `None` for an
    /// input left to its default. `args` holds the given ones' scalars.
    pub inputs: Vec<Option<Vec<usize>>>,
    /// Which output is the value (0: the first).
    pub output: usize,
    /// The element of an array output (indices from 0, outermost first);
    /// empty for a scalar output.
    pub element: Vec<usize>,
    /// The arguments' scalars, in order (array arguments element by
    /// element).
    pub args: Vec<FExpr>,
}

/// The event operators of Modelica (§3.7.5 of the specification).
/// Flattening lowers `sample` to a counter and a relation on time
/// (`flatten/samples.rs`); the flat model keeps the others.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EventOp {
    /// `pre(v)`: the value of `v` just before the event (known at it).
    Pre,
    /// `edge(b)`: `b and not pre(b)`.
    Edge,
    /// `change(v)`: `v <> pre(v)`.
    Change,
    /// `sample(start, interval)`: true at `start + i*interval`.
    Sample,
}

impl EventOp {
    pub fn name(self) -> &'static str {
        match self {
            EventOp::Pre => "pre",
            EventOp::Edge => "edge",
            EventOp::Change => "change",
            EventOp::Sample => "sample",
        }
    }
}

impl FExpr {
    pub fn binary(op: BinOp, a: FExpr, b: FExpr) -> FExpr {
        FExpr::Binary(op, Box::new(a), Box::new(b))
    }

    /// Calls `f` on every node, parents before children, left to right,
    /// without recursion; the children of a node are visited only if `f`
    /// returns true for it.
    pub fn walk<'e>(&'e self, f: &mut impl FnMut(&'e FExpr) -> bool) {
        let mut stack: Vec<&FExpr> = vec![self];
        while let Some(e) = stack.pop() {
            if !f(e) {
                continue;
            }
            match e {
                FExpr::Const(_) | FExpr::Bool(_) | FExpr::Var(_) | FExpr::Time | FExpr::Initial | FExpr::Terminal => {}
                FExpr::Der(x) | FExpr::Neg(x) | FExpr::Not(x) => stack.push(x),
                FExpr::Binary(_, a, b) => stack.extend([&**b, &**a]),
                FExpr::Call(_, args) | FExpr::Event(_, args) => stack.extend(args.iter().rev()),
                FExpr::FnCall(call) => stack.extend(call.args.iter().rev()),
                FExpr::If(c, a, b) => stack.extend([&**b, &**a, &**c]),
            }
        }
    }

    /// Calls `f` on every node, children before their parent (so that `f`
    /// may replace a node whose children it has seen).
    pub fn rewrite_up(&mut self, f: &mut impl FnMut(&mut FExpr)) {
        match self {
            FExpr::Const(_) | FExpr::Bool(_) | FExpr::Var(_) | FExpr::Time | FExpr::Initial | FExpr::Terminal => {}
            FExpr::Der(x) | FExpr::Neg(x) | FExpr::Not(x) => x.rewrite_up(f),
            FExpr::Binary(_, a, b) => {
                a.rewrite_up(f);
                b.rewrite_up(f);
            }
            FExpr::Call(_, args) | FExpr::Event(_, args) => args.iter_mut().for_each(|a| a.rewrite_up(f)),
            FExpr::FnCall(call) => call.args.iter_mut().for_each(|a| a.rewrite_up(f)),
            FExpr::If(c, a, b) => {
                c.rewrite_up(f);
                a.rewrite_up(f);
                b.rewrite_up(f);
            }
        }
        f(self);
    }

    /// Calls `f` on every node ([`FExpr::walk`] into every child).
    pub fn visit<'e>(&'e self, f: &mut impl FnMut(&'e FExpr)) {
        self.walk(&mut |e| {
            f(e);
            true
        });
    }

    /// Calls `f` on every variable occurrence (inside `der` too).
    pub fn for_each_var(&self, f: &mut impl FnMut(VarId)) {
        self.visit(&mut |e| {
            if let FExpr::Var(v) = e {
                f(*v);
            }
        });
    }

    /// Calls `f` on every variable occurrence that makes the expression
    /// depend on the variable as an unknown: as [`FExpr::for_each_var`],
    /// but not inside `pre(...)`, which is a known value at an event.
    pub fn for_each_unknown(&self, f: &mut impl FnMut(VarId)) {
        self.walk(&mut |e| match e {
            FExpr::Var(v) => {
                f(*v);
                true
            }
            FExpr::Event(EventOp::Pre, _) => false,
            _ => true,
        });
    }

    /// The first event operator in the expression, if any.
    pub fn event_op(&self) -> Option<EventOp> {
        let mut found = None;
        self.walk(&mut |e| {
            if let (None, FExpr::Event(op, _)) = (found, e) {
                found = Some(*op);
            }
            found.is_none()
        });
        found
    }

    fn precedence(&self) -> u8 {
        match self {
            FExpr::Binary(op, ..) => op.precedence(),
            FExpr::Neg(_) => 5,
            FExpr::Not(_) => 3,
            FExpr::If(..) => 0,
            FExpr::Const(x) if *x < 0.0 => 5,
            _ => 10,
        }
    }

    /// Modelica-like text; `name` gives each variable's display name.
    pub fn write(&self, out: &mut String, name: &dyn Fn(VarId) -> String) {
        match self {
            FExpr::Const(x) => out.push_str(&fmt_num(*x)),
            FExpr::Bool(b) => out.push_str(if *b { "true" } else { "false" }),
            FExpr::Var(v) => out.push_str(&name(*v)),
            FExpr::Time => out.push_str("time"),
            FExpr::Initial => out.push_str("initial()"),
            FExpr::Terminal => out.push_str("terminal()"),
            FExpr::Der(x) => {
                out.push_str("der(");
                x.write(out, name);
                out.push(')');
            }
            FExpr::Neg(x) => {
                out.push('-');
                x.write_prec(out, name, 6);
            }
            FExpr::Not(x) => {
                out.push_str("not ");
                x.write_prec(out, name, 4);
            }
            FExpr::Binary(op, a, b) => {
                let p = op.precedence();
                a.write_prec(out, name, p);
                match op {
                    BinOp::Mul | BinOp::Div | BinOp::Pow => out.push_str(op.symbol()),
                    _ => {
                        out.push(' ');
                        out.push_str(op.symbol());
                        out.push(' ');
                    }
                }
                // Right operands of non-associative operators need parentheses
                // at equal precedence: a - (b - c), a / (b*c), a^(b^c).
                let right_min = match op {
                    BinOp::Sub | BinOp::Div | BinOp::Pow => p + 1,
                    _ if p == 4 => p + 1,
                    _ => p,
                };
                b.write_prec(out, name, right_min);
            }
            FExpr::FnCall(call) => {
                out.push_str(&call.name);
                out.push('(');
                for (i, a) in call.args.iter().enumerate() {
                    if i > 0 {
                        out.push_str(", ");
                    }
                    a.write(out, name);
                }
                out.push(')');
                if call.output > 0 {
                    let _ = write!(out, ".output{}", call.output + 1);
                }
                if !call.element.is_empty() {
                    let idx: Vec<String> = call.element.iter().map(|i| (i + 1).to_string()).collect();
                    let _ = write!(out, "[{}]", idx.join(","));
                }
            }
            FExpr::Call(f, args) => write_call(out, f.name(), args, name),
            FExpr::Event(op, args) => write_call(out, op.name(), args, name),
            FExpr::If(c, a, b) => {
                out.push_str("if ");
                c.write(out, name);
                out.push_str(" then ");
                a.write(out, name);
                out.push_str(" else ");
                b.write(out, name);
            }
        }
    }

    fn write_prec(&self, out: &mut String, name: &dyn Fn(VarId) -> String, min: u8) {
        if self.precedence() < min {
            out.push('(');
            self.write(out, name);
            out.push(')');
        } else {
            self.write(out, name);
        }
    }
}

fn write_call(out: &mut String, f: &str, args: &[FExpr], name: &dyn Fn(VarId) -> String) {
    out.push_str(f);
    out.push('(');
    for (i, a) in args.iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        a.write(out, name);
    }
    out.push(')');
}

/// Where an equation came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum OriginKind {
    /// An equation of a component's class (`component` empty: the model).
    Equation { component: Arc<str>, class: Arc<str> },
    /// A declaration binding `Real x = ...` or modifier `x = ...`.
    Binding { variable: VarId },
    /// A connection set (potentials equal, or flows summing to zero).
    Connection { members: Arc<[String]> },
    /// A flow variable of a connector that is connected to nothing.
    UnconnectedFlow { variable: VarId },
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Origin {
    pub kind: OriginKind,
    pub span: Span,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FlatEquation {
    pub lhs: FExpr,
    pub rhs: FExpr,
    pub origin: Origin,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FlatAssert {
    pub condition: FExpr,
    pub message: String,
    pub origin: Origin,
    /// `level = AssertionLevel.warning`: a false condition is a warning,
    /// and the run goes on.
    #[serde(default)]
    pub warning: bool,
}

/// A `when`-equation: the `when` branch, then each `elsewhen`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FlatWhen {
    pub branches: Vec<WhenBranch>,
    /// The component and class it was written in, and the whole equation.
    pub origin: Origin,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct WhenBranch {
    /// The condition; an array condition `{c1, c2}` holds its elements,
    /// and the branch is activated when any of them becomes true.
    pub conditions: Vec<FExpr>,
    /// `v = expr`, each with a variable on the left.
    pub equations: Vec<FlatEquation>,
    /// `reinit`, `assert` and `terminate`: not equations.
    pub actions: Vec<FlatStatement>,
}

impl FlatWhen {
    /// The variables the equation assigns (those of its first branch:
    /// flattening checked that every branch assigns the same), once per
    /// equation: it counts as one equation for each.
    pub fn assigned(&self) -> Vec<VarId> {
        let Some(first) = self.branches.first() else { return Vec::new() };
        first
            .equations
            .iter()
            .filter_map(|eq| match eq.lhs {
                FExpr::Var(v) => Some(v),
                _ => None,
            })
            .collect()
    }
}

/// An `algorithm` (or `initial algorithm`) section of one instance.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FlatAlgorithm {
    pub statements: Vec<FlatStatement>,
    /// The distinct variables assigned in it, in order of first
    /// assignment: the section counts as one equation for each
    /// (specification §11.1.2).
    pub assigned: Vec<VarId>,
    pub origin: Origin,
    /// Why it is still a section: the construct that the lowering to
    /// equations (`flatten::algorithm`) cannot handle yet, and where.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unsupported: Option<(String, Span)>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FlatStatement {
    pub kind: FlatStatementKind,
    pub span: Span,
}

/// A statement over flat variables. Array assignments are split into
/// scalars, `if`s with parameter conditions are decided.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum FlatStatementKind {
    Assign {
        target: VarId,
        value: FExpr,
    },
    If {
        branches: Vec<(FExpr, Vec<FlatStatement>)>,
        otherwise: Vec<FlatStatement>,
    },
    /// A `for` loop, unrolled: its body once per value of the index (a
    /// `break` leaves the whole loop).
    For {
        iterations: Vec<Vec<FlatStatement>>,
    },
    While {
        condition: FExpr,
        body: Vec<FlatStatement>,
    },
    /// Each branch: its conditions (as [`WhenBranch::conditions`]) and body.
    When {
        branches: Vec<(Vec<FExpr>, Vec<FlatStatement>)>,
    },
    Reinit {
        var: VarId,
        value: FExpr,
    },
    Assert {
        condition: FExpr,
        message: String,
        warning: bool,
    },
    Terminate {
        message: String,
    },
    Break,
    Return,
}

impl FlatStatement {
    /// Calls `f` on every expression of the statement and of those nested
    /// in it (targets as `FExpr::Var`).
    pub fn for_each_expr(&self, f: &mut dyn FnMut(&FExpr)) {
        use FlatStatementKind::*;
        match &self.kind {
            Assign { target, value } => {
                f(&FExpr::Var(*target));
                f(value);
            }
            If { branches, otherwise } => {
                for (c, body) in branches {
                    f(c);
                    body.iter().for_each(|s| s.for_each_expr(f));
                }
                otherwise.iter().for_each(|s| s.for_each_expr(f));
            }
            For { iterations } => iterations.iter().flatten().for_each(|s| s.for_each_expr(f)),
            While { condition, body } => {
                f(condition);
                body.iter().for_each(|s| s.for_each_expr(f));
            }
            When { branches } => {
                for (cs, body) in branches {
                    cs.iter().for_each(&mut *f);
                    body.iter().for_each(|s| s.for_each_expr(f));
                }
            }
            Reinit { var, value } => {
                f(&FExpr::Var(*var));
                f(value);
            }
            Assert { condition, .. } => f(condition),
            Terminate { .. } | Break | Return => {}
        }
    }
}

/// The `experiment` annotation of the simulated model.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Experiment {
    #[serde(rename = "StartTime", skip_serializing_if = "Option::is_none")]
    pub start_time: Option<f64>,
    #[serde(rename = "StopTime", skip_serializing_if = "Option::is_none")]
    pub stop_time: Option<f64>,
    #[serde(rename = "Tolerance", skip_serializing_if = "Option::is_none")]
    pub tolerance: Option<f64>,
    #[serde(rename = "Interval", skip_serializing_if = "Option::is_none")]
    pub interval: Option<f64>,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct FlatModel {
    pub name: String,
    pub doc: Option<String>,
    pub variables: Vec<FlatVar>,
    pub equations: Vec<FlatEquation>,
    pub initial_equations: Vec<FlatEquation>,
    pub asserts: Vec<FlatAssert>,
    /// `when`-equations (simulated through the reduced system's discrete part).
    #[serde(default)]
    pub whens: Vec<FlatWhen>,
    /// `algorithm` sections, one per section of each instance.
    #[serde(default)]
    pub algorithms: Vec<FlatAlgorithm>,
    #[serde(default)]
    pub initial_algorithms: Vec<FlatAlgorithm>,
    pub experiment: Experiment,
    /// The functions the model's equations call at run time (`FExpr::FnCall`).
    #[serde(default)]
    pub functions: crate::function::FunctionTable,
    /// The external objects, in declaration order: a run constructs them
    /// before it evaluates the parameters (whose bindings may call
    /// external functions on them) and destroys them in reverse order.
    #[serde(default)]
    pub objects: Vec<FlatObject>,
    /// The model's enumeration parameters that are not protected: not
    /// flat variables (their values are structural, read when compiling),
    /// listed for tools that offer the choice (`vibc serve`).
    #[serde(default)]
    pub enumerations: Vec<FlatEnumeration>,
}

/// An enumeration parameter: its value and its type's literals. Setting
/// another value means compiling again (`--set mode=Mode.fast`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FlatEnumeration {
    /// Instance path, e.g. `table.smoothness`.
    pub name: String,
    /// The type's full name (`StateSelect`, `Modelica.Blocks.Types.Smoothness`).
    pub ty: String,
    /// The literal it has.
    pub value: String,
    pub literals: Vec<String>,
    pub doc: Option<String>,
}

/// An external object (a parameter of a class that `extends
/// ExternalObject`, such as MSL's tables): its variable (whose value at
/// run time is the object's handle) and its constructor call, with the
/// arguments evaluated when compiling (the parameters they read are
/// structural).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FlatObject {
    pub var: VarId,
    pub constructor: crate::function::FnId,
    /// One per input of the constructor; `None`: its default.
    pub args: Vec<Option<crate::value::Value>>,
    pub destructor: Option<crate::function::FnId>,
}

impl FlatModel {
    /// Calls `f` on every expression of the equations, initial equations,
    /// asserts and `when`s (conditions, assigned values, `reinit` values and
    /// `assert` conditions), with the origin of what holds it; not on
    /// algorithm sections.
    pub fn expressions_mut(&mut self, f: &mut impl FnMut(&mut FExpr, &Origin)) {
        for eq in self.equations.iter_mut().chain(self.initial_equations.iter_mut()) {
            f(&mut eq.lhs, &eq.origin);
            f(&mut eq.rhs, &eq.origin);
        }
        for a in &mut self.asserts {
            f(&mut a.condition, &a.origin);
        }
        for w in &mut self.whens {
            for b in &mut w.branches {
                b.conditions.iter_mut().for_each(|c| f(c, &w.origin));
                b.equations.iter_mut().for_each(|eq| f(&mut eq.rhs, &w.origin));
                for st in &mut b.actions {
                    if let FlatStatementKind::Reinit { value: e, .. } | FlatStatementKind::Assert { condition: e, .. } =
                        &mut st.kind
                    {
                        f(e, &w.origin);
                    }
                }
            }
        }
    }

    /// Checks that every variable reference is in range (for models loaded
    /// from a file).
    pub fn check(&self) -> Result<(), String> {
        let n = self.variables.len();
        let mut bad = None;
        let mut look = |e: &FExpr| {
            e.for_each_var(&mut |v| {
                if v.0 as usize >= n {
                    bad = Some(v.0)
                }
            })
        };
        for v in &self.variables {
            v.binding.iter().chain(&v.start).for_each(|e| look(e));
        }
        for eq in self.equations.iter().chain(&self.initial_equations) {
            look(&eq.lhs);
            look(&eq.rhs);
        }
        for a in &self.asserts {
            look(&a.condition);
        }
        for w in &self.whens {
            for b in &w.branches {
                b.conditions.iter().for_each(&mut look);
                for eq in &b.equations {
                    look(&eq.lhs);
                    look(&eq.rhs);
                }
                b.actions.iter().for_each(|s| s.for_each_expr(&mut look));
            }
        }
        for a in self.algorithms.iter().chain(&self.initial_algorithms) {
            a.statements.iter().for_each(|s| s.for_each_expr(&mut look));
            a.assigned.iter().for_each(|v| look(&FExpr::Var(*v)));
        }
        for o in &self.objects {
            look(&FExpr::Var(o.var));
            let known = |f: crate::function::FnId| (f.0 as usize) < self.functions.functions.len();
            if !known(o.constructor) || o.destructor.is_some_and(|d| !known(d)) {
                return Err(format!("the external object of variable {} calls an unknown function", o.var.0));
            }
        }
        match bad {
            Some(v) => Err(format!("the flat model refers to variable {v}, beyond its {n} variables")),
            None => Ok(()),
        }
    }
}

/// Counts for `vibc check`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Summary {
    pub variables: usize,
    pub unknowns: usize,
    pub parameters: usize,
    pub constants: usize,
    pub inputs: usize,
    pub equations: usize,
    pub initial_equations: usize,
    /// Variables that appear differentiated: candidates for states.
    pub differentiated: usize,
}

impl FlatModel {
    pub fn var(&self, id: VarId) -> &FlatVar {
        &self.variables[id.0 as usize]
    }

    pub fn summary(&self) -> Summary {
        let count = |v: Variability| self.variables.iter().filter(|x| x.variability == v).count();
        let mut differentiated = vec![false; self.variables.len()];
        for eq in &self.equations {
            for side in [&eq.lhs, &eq.rhs] {
                mark_differentiated(side, &mut differentiated);
            }
        }
        Summary {
            variables: self.variables.len(),
            unknowns: self.variables.iter().filter(|v| v.is_unknown()).count(),
            parameters: count(Variability::Parameter),
            constants: count(Variability::Constant),
            inputs: self.variables.iter().filter(|v| v.external_input).count(),
            equations: self.equations.len()
                + self.whens.iter().map(|w| w.assigned().len()).sum::<usize>()
                + self.algorithms.iter().map(|a| a.assigned.len()).sum::<usize>(),
            initial_equations: self.initial_equations.len()
                + self.initial_algorithms.iter().map(|a| a.assigned.len()).sum::<usize>(),
            differentiated: differentiated.iter().filter(|d| **d).count(),
        }
    }

    /// For each variable: is it assigned by a `when`-equation? Such a
    /// variable is discrete: it keeps its value between events, and the
    /// continuous equations read it as known.
    pub fn when_assigned(&self) -> Vec<bool> {
        let mut held = vec![false; self.variables.len()];
        for w in &self.whens {
            for b in &w.branches {
                for eq in &b.equations {
                    if let FExpr::Var(v) = eq.lhs {
                        held[v.0 as usize] = true;
                    }
                }
            }
        }
        held
    }

    /// The first construct of the model that the structural stages and
    /// the runtime cannot handle yet (an algorithm section the lowering of
    /// algorithms kept): what it is, and where. `when`-equations, `pre`,
    /// `edge`, `change` and `sample` (lowered by flattening) are simulated.
    pub fn first_hybrid(&self) -> Option<(String, Span)> {
        let sections = self.algorithms.iter().map(|a| (a, "algorithm"));
        let (a, keyword) = sections.chain(self.initial_algorithms.iter().map(|a| (a, "initial algorithm"))).next()?;
        Some(match &a.unsupported {
            Some((what, span)) => (format!("{what} in an `{keyword}` section is"), *span),
            None => (format!("`{keyword}` sections are"), a.origin.span),
        })
    }

    fn name_fn(&self) -> impl Fn(VarId) -> String + '_ {
        move |v: VarId| self.variables[v.0 as usize].name.clone()
    }

    pub fn expr_text(&self, e: &FExpr) -> String {
        let mut s = String::new();
        e.write(&mut s, &self.name_fn());
        s
    }

    pub fn equation_text(&self, eq: &FlatEquation) -> String {
        format!("{} = {}", self.expr_text(&eq.lhs), self.expr_text(&eq.rhs))
    }

    fn origin_text(&self, o: &Origin) -> String {
        match &o.kind {
            OriginKind::Equation { component, class } if component.is_empty() => format!("{} (the model)", class),
            OriginKind::Equation { component, class } => format!("{component}: {class}"),
            OriginKind::Binding { variable } => format!("binding of {}", self.var(*variable).name),
            OriginKind::Connection { members } => format!("connection {{{}}}", members.join(", ")),
            OriginKind::UnconnectedFlow { variable } => {
                format!("{} is not connected", connector_of(&self.var(*variable).name))
            }
        }
    }

    /// Readable Modelica-like text, deterministic for golden tests.
    pub fn to_text(&self) -> String {
        let mut out = String::new();
        match &self.doc {
            Some(d) => writeln!(out, "model {} {}", self.name, quote(d)).ok(),
            None => writeln!(out, "model {}", self.name).ok(),
        };
        for v in &self.variables {
            out.push_str("  ");
            out.push_str(&self.declaration_text(v));
            out.push_str(";\n");
        }
        self.write_equations(&mut out, "initial equation", &self.initial_equations);
        self.write_algorithms(&mut out, "initial algorithm", &self.initial_algorithms);
        self.write_equations(&mut out, "equation", &self.equations);
        if (!self.asserts.is_empty() || !self.whens.is_empty()) && self.equations.is_empty() {
            out.push_str("equation\n");
        }
        for w in &self.whens {
            writeln!(out, "  // {}", self.origin_text(&w.origin)).ok();
            for (i, b) in w.branches.iter().enumerate() {
                let conds: Vec<String> = b.conditions.iter().map(|c| self.expr_text(c)).collect();
                let cond = if conds.len() == 1 { conds[0].clone() } else { format!("{{{}}}", conds.join(", ")) };
                writeln!(out, "  {} {cond} then", if i == 0 { "when" } else { "elsewhen" }).ok();
                for eq in &b.equations {
                    writeln!(out, "    {};", self.equation_text(eq)).ok();
                }
                for st in &b.actions {
                    self.write_statement(&mut out, st, 2);
                }
            }
            out.push_str("  end when;\n");
        }
        for a in &self.asserts {
            writeln!(
                out,
                "  assert({}, {});  // {}",
                self.expr_text(&a.condition),
                quote(&a.message),
                self.origin_text(&a.origin)
            )
            .ok();
        }
        self.write_algorithms(&mut out, "algorithm", &self.algorithms);
        if self.experiment != Experiment::default() {
            let e = &self.experiment;
            let mut parts = Vec::new();
            for (k, v) in [
                ("StartTime", e.start_time),
                ("StopTime", e.stop_time),
                ("Tolerance", e.tolerance),
                ("Interval", e.interval),
            ] {
                if let Some(v) = v {
                    parts.push(format!("{k} = {}", fmt_num(v)));
                }
            }
            writeln!(out, "  annotation(experiment({}));", parts.join(", ")).ok();
        }
        writeln!(out, "end {};", self.name).ok();
        out
    }

    fn write_algorithms(&self, out: &mut String, keyword: &str, algs: &[FlatAlgorithm]) {
        for a in algs {
            writeln!(out, "{keyword}  // {}", self.origin_text(&a.origin)).ok();
            for st in &a.statements {
                self.write_statement(out, st, 1);
            }
        }
    }

    fn write_statement(&self, out: &mut String, st: &FlatStatement, depth: usize) {
        use FlatStatementKind::*;
        let pad = "  ".repeat(depth);
        let body =
            |out: &mut String, b: &[FlatStatement]| b.iter().for_each(|s| self.write_statement(out, s, depth + 1));
        match &st.kind {
            Assign { target, value } => {
                writeln!(out, "{pad}{} := {};", self.var(*target).name, self.expr_text(value)).ok();
            }
            If { branches, otherwise } => {
                for (i, (c, b)) in branches.iter().enumerate() {
                    writeln!(out, "{pad}{} {} then", if i == 0 { "if" } else { "elseif" }, self.expr_text(c)).ok();
                    body(out, b);
                }
                if !otherwise.is_empty() {
                    writeln!(out, "{pad}else").ok();
                    body(out, otherwise);
                }
                writeln!(out, "{pad}end if;").ok();
            }
            For { iterations } => {
                writeln!(out, "{pad}for each of {} iterations loop", iterations.len()).ok();
                for (i, b) in iterations.iter().enumerate() {
                    writeln!(out, "{pad}  // iteration {}", i + 1).ok();
                    body(out, b);
                }
                writeln!(out, "{pad}end for;").ok();
            }
            While { condition, body: b } => {
                writeln!(out, "{pad}while {} loop", self.expr_text(condition)).ok();
                body(out, b);
                writeln!(out, "{pad}end while;").ok();
            }
            When { branches } => {
                for (i, (cs, b)) in branches.iter().enumerate() {
                    let conds: Vec<String> = cs.iter().map(|c| self.expr_text(c)).collect();
                    let cond = if conds.len() == 1 { conds[0].clone() } else { format!("{{{}}}", conds.join(", ")) };
                    writeln!(out, "{pad}{} {cond} then", if i == 0 { "when" } else { "elsewhen" }).ok();
                    body(out, b);
                }
                writeln!(out, "{pad}end when;").ok();
            }
            Reinit { var, value } => {
                writeln!(out, "{pad}reinit({}, {});", self.var(*var).name, self.expr_text(value)).ok();
            }
            Assert { condition, message, .. } => {
                writeln!(out, "{pad}assert({}, {});", self.expr_text(condition), quote(message)).ok();
            }
            Terminate { message } => {
                writeln!(out, "{pad}terminate({});", quote(message)).ok();
            }
            Break => {
                writeln!(out, "{pad}break;").ok();
            }
            Return => {
                writeln!(out, "{pad}return;").ok();
            }
        }
    }

    fn write_equations(&self, out: &mut String, keyword: &str, eqs: &[FlatEquation]) {
        if eqs.is_empty() {
            return;
        }
        writeln!(out, "{keyword}").ok();
        let mut last: Option<String> = None;
        for eq in eqs {
            let origin = self.origin_text(&eq.origin);
            if last.as_deref() != Some(origin.as_str()) {
                writeln!(out, "  // {origin}").ok();
                last = Some(origin);
            }
            writeln!(out, "  {};", self.equation_text(eq)).ok();
        }
    }

    pub fn declaration_text(&self, v: &FlatVar) -> String {
        let mut s = String::new();
        if v.protected {
            s.push_str("protected ");
        }
        match v.variability {
            Variability::Constant => s.push_str("constant "),
            Variability::Parameter => s.push_str("parameter "),
            Variability::Discrete => s.push_str("discrete "),
            Variability::Continuous => {}
        }
        if v.flow {
            s.push_str("flow ");
        }
        match v.causality {
            Causality::Input => s.push_str("input "),
            Causality::Output => s.push_str("output "),
            Causality::None => {}
        }
        s.push_str(match v.ty {
            ScalarType::Real => "Real",
            ScalarType::Integer => "Integer",
            ScalarType::Boolean => "Boolean",
            ScalarType::String => "String",
        });
        s.push(' ');
        s.push_str(&v.name);
        let mut attrs: Vec<String> = Vec::new();
        if let Some(u) = &v.unit {
            attrs.push(format!("unit = {}", quote(u)));
        }
        if let Some(u) = v.display_unit() {
            attrs.push(format!("displayUnit = {}", quote(u)));
        }
        if let Some(x) = v.min() {
            attrs.push(format!("min = {}", fmt_num(x)));
        }
        if let Some(x) = v.max() {
            attrs.push(format!("max = {}", fmt_num(x)));
        }
        if let Some(x) = v.nominal() {
            attrs.push(format!("nominal = {}", fmt_num(x)));
        }
        if let Some(st) = &v.start {
            attrs.push(format!("start = {}", self.expr_text(st)));
        }
        if let Some(f) = v.fixed {
            attrs.push(format!("fixed = {f}"));
        }
        if v.state_select != StateSelect::Default {
            attrs.push(format!("stateSelect = StateSelect.{}", v.state_select.literal()));
        }
        if !attrs.is_empty() {
            write!(s, "({})", attrs.join(", ")).ok();
        }
        if let Some(b) = &v.binding {
            write!(s, " = {}", self.expr_text(b)).ok();
        }
        if let Some(d) = &v.doc {
            write!(s, " {}", quote(d)).ok();
        }
        s
    }

    /// The flat model as JSON (see `docs/language.md` for the schema), as
    /// a `serde_json` value (its maps are sorted by key).
    pub fn to_json(&self, sources: &SourceMap) -> Json {
        serde_json::to_value(self.json_view(sources)).unwrap_or_default()
    }

    /// The flat model as a typed view (what [`FlatModel::to_json`]
    /// serializes): keys in docs/language.md's order, the optional ones of
    /// a variable only when they apply.
    pub fn json_view<'a>(&'a self, sources: &'a SourceMap) -> FlatModelView<'a> {
        let location = |span: Span| {
            let f = sources.get(span.file);
            let (line, column) = f.line_col(span.start);
            LocationView { file: &f.name, line, column }
        };
        let variables = self
            .variables
            .iter()
            .map(|v| VariableView {
                name: &v.name,
                ty: v.ty,
                variability: v.variability,
                causality: v.causality,
                flow: v.flow,
                input: v.external_input,
                protected: v.protected,
                fixed: v.fixed.unwrap_or(matches!(v.variability, Variability::Parameter | Variability::Constant)),
                state_select: v.state_select,
                declared: location(v.span),
                binding: v.binding.as_ref().map(|b| self.expr_text(b)),
                value: v.value.map(|x| JsonNumber::of(x, v.ty)),
                start_expr: v.start.as_ref().map(|st| self.expr_text(st)),
                start: v.start_value.map(|x| JsonNumber::of(x, v.ty)),
                unit: v.unit.as_deref(),
                display_unit: v.display_unit().map(|u| &**u),
                min: v.min(),
                max: v.max(),
                nominal: v.nominal(),
                doc: v.doc.as_deref(),
            })
            .collect();
        let equation = |eq: &'a FlatEquation| EquationView {
            lhs: self.expr_text(&eq.lhs),
            rhs: self.expr_text(&eq.rhs),
            text: self.equation_text(eq),
            origin: OriginView {
                kind: match &eq.origin.kind {
                    OriginKind::Equation { component, class } => OriginKindView::Equation { component, class },
                    OriginKind::Binding { variable } => OriginKindView::Binding { variable: &self.var(*variable).name },
                    OriginKind::Connection { members } => OriginKindView::Connection { members },
                    OriginKind::UnconnectedFlow { variable } => {
                        OriginKindView::UnconnectedFlow { variable: &self.var(*variable).name }
                    }
                },
                location: location(eq.origin.span),
            },
        };
        FlatModelView {
            model: &self.name,
            doc: self.doc.as_deref(),
            summary: self.summary(),
            variables,
            equations: self.equations.iter().map(equation).collect(),
            initial_equations: self.initial_equations.iter().map(equation).collect(),
            asserts: self
                .asserts
                .iter()
                .map(|a| AssertView {
                    condition: self.expr_text(&a.condition),
                    message: &a.message,
                    location: location(a.origin.span),
                })
                .collect(),
            experiment: &self.experiment,
        }
    }
}

/// `vibc flatten --json`: the flat model ([`FlatModel::json_view`]).
#[derive(Serialize)]
pub struct FlatModelView<'a> {
    pub model: &'a str,
    pub doc: Option<&'a str>,
    pub summary: Summary,
    pub variables: Vec<VariableView<'a>>,
    pub equations: Vec<EquationView<'a>>,
    pub initial_equations: Vec<EquationView<'a>>,
    pub asserts: Vec<AssertView<'a>>,
    pub experiment: &'a Experiment,
}

/// Where something was written.
#[derive(Serialize)]
pub struct LocationView<'a> {
    pub file: &'a str,
    pub line: usize,
    pub column: usize,
}

/// A variable of a [`FlatModelView`]; the `Option`s are left out when `None`.
#[derive(Serialize)]
pub struct VariableView<'a> {
    pub name: &'a str,
    #[serde(rename = "type")]
    pub ty: ScalarType,
    pub variability: Variability,
    pub causality: Causality,
    pub flow: bool,
    pub input: bool,
    pub protected: bool,
    pub fixed: bool,
    #[serde(rename = "stateSelect")]
    pub state_select: StateSelect,
    pub declared: LocationView<'a>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub binding: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub value: Option<JsonNumber>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start_expr: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start: Option<JsonNumber>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub unit: Option<&'a str>,
    #[serde(rename = "displayUnit", skip_serializing_if = "Option::is_none")]
    pub display_unit: Option<&'a str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub min: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub nominal: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub doc: Option<&'a str>,
}

/// A value as its type writes it: a Boolean as `true`/`false`, an Integer
/// as an integer, anything else as a number.
#[derive(Serialize)]
#[serde(untagged)]
pub enum JsonNumber {
    Boolean(bool),
    Integer(i64),
    Real(f64),
}

impl JsonNumber {
    fn of(x: f64, ty: ScalarType) -> JsonNumber {
        match ty {
            ScalarType::Boolean => JsonNumber::Boolean(x != 0.0),
            ScalarType::Integer => JsonNumber::Integer(x as i64),
            _ => JsonNumber::Real(x),
        }
    }
}

/// An equation of a [`FlatModelView`].
#[derive(Serialize)]
pub struct EquationView<'a> {
    pub lhs: String,
    pub rhs: String,
    pub text: String,
    pub origin: OriginView<'a>,
}

/// Where an equation came from: its kind's fields, then `location`.
#[derive(Serialize)]
pub struct OriginView<'a> {
    #[serde(flatten)]
    pub kind: OriginKindView<'a>,
    pub location: LocationView<'a>,
}

/// `origin.kind` and the fields that go with it.
#[derive(Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum OriginKindView<'a> {
    Equation { component: &'a str, class: &'a str },
    Binding { variable: &'a str },
    Connection { members: &'a [String] },
    UnconnectedFlow { variable: &'a str },
}

/// An assert of a [`FlatModelView`].
#[derive(Serialize)]
pub struct AssertView<'a> {
    pub condition: String,
    pub message: &'a str,
    pub location: LocationView<'a>,
}

fn mark_differentiated(e: &FExpr, marks: &mut [bool]) {
    let mut stack = vec![e];
    while let Some(e) = stack.pop() {
        match e {
            FExpr::Der(x) => x.for_each_var(&mut |v| marks[v.0 as usize] = true),
            FExpr::Const(_) | FExpr::Bool(_) | FExpr::Time | FExpr::Initial | FExpr::Terminal | FExpr::Var(_) => {}
            FExpr::Neg(x) | FExpr::Not(x) => stack.push(x),
            FExpr::Binary(_, a, b) => {
                stack.push(a);
                stack.push(b);
            }
            FExpr::Call(_, args) | FExpr::Event(_, args) => stack.extend(args.iter()),
            FExpr::FnCall(call) => stack.extend(call.args.iter()),
            FExpr::If(c, a, b) => {
                stack.push(c);
                stack.push(a);
                stack.push(b);
            }
        }
    }
}

/// `a.b.f` → `a.b`: the connector owning a flow variable.
fn connector_of(var: &str) -> &str {
    var.rsplit_once('.').map_or(var, |(c, _)| c)
}

fn quote(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            '\r' => out.push_str("\\r"),
            '\u{07}' => out.push_str("\\a"),
            '\u{08}' => out.push_str("\\b"),
            '\u{0B}' => out.push_str("\\v"),
            '\u{0C}' => out.push_str("\\f"),
            // Other control characters have no Modelica escape.
            c if c.is_control() => {}
            c => out.push(c),
        }
    }
    out.push('"');
    out
}
