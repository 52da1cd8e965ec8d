//! The reduced index-1 system as data: the output IR of the structural
//! stages and everything the runtime needs.
//!
//! In: nothing (the types; `reduce.rs` fills them in). Out:
//! [`ReducedSystem`] — states and their derivatives, algebraic unknowns
//! (dummy derivatives among them), residual equations in BLT order with
//! their blocks and tearing variables, the Jacobian's sparsity, the
//! initialization system, how every user-visible name is computed — and
//! its readable text and JSON (`vibc flatten --stage reduced`) and
//! [`ReducedSystem::check`] for a system loaded from a file. Must not:
//! run any structural algorithm.

use crate::flatten::flat::{FlatModel, Origin, VarId};
use crate::symbolic::{ExprId, ExprPool, Sym};
use serde::{Deserialize, Serialize};
use serde_json::Value as Json;
use std::fmt::Write as _;

/// An unknown of the reduced system.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Unknown {
    /// The derivative of state `i`.
    StateDerivative(usize),
    /// Algebraic unknown `i` (dummy derivatives included).
    Algebraic(usize),
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReducedEquation {
    /// `0 = residual`.
    pub residual: ExprId,
    pub origin: Origin,
    /// How often index reduction differentiated it.
    pub differentiated: u8,
    /// The unknown the BLT matching assigns to it.
    pub solves: Unknown,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReducedBlock {
    /// Indices into `ReducedSystem::equations` (contiguous, BLT order).
    pub equations: std::ops::Range<usize>,
    pub unknowns: Vec<Unknown>,
    /// Newton unknowns after tearing (empty: solved equation by equation).
    pub tearing: Vec<Unknown>,
}

/// How a user-visible variable is obtained from the solution.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Output {
    State(usize),
    Algebraic(usize),
    /// `sign * output` of another variable.
    Alias {
        sign: f64,
        of: VarId,
    },
    /// An expression of parameters and constants.
    Known(ExprId),
    /// An unknown eliminated by an explicit equation: an expression of the
    /// remaining unknowns, the states and their derivatives.
    Observed(ExprId),
    /// A parameter or constant (its value, when known at compile time).
    Parameter(Option<f64>),
    /// A variable a `when`-equation assigns: held between events, its
    /// value is the runtime's ([`Discrete::held`]).
    Held,
}

/// The initialization problem: every symbol is unknown; the equations are
/// the system's, plus `v = start` for `fixed` variables, the model's
/// initial equations, and `x = start` for states that nothing else fixes.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Initialization {
    pub unknowns: Vec<Sym>,
    pub equations: Vec<(ExprId, Origin)>,
    /// States given `x = start` because the model left them free (as
    /// OpenModelica does; reported as a warning).
    pub added_start: Vec<Sym>,
    /// What building it cost (not saved with a compiled model).
    #[serde(skip)]
    pub stats: InitializationStats,
}

/// The work of building the initialization system, for tests that check
/// it grows linearly with the model.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct InitializationStats {
    /// Unknowns visited by the augmenting-path searches that decide which
    /// free states get `x = start` (`matching::GrowingMatching::visits`).
    pub augmenting_path_visits: u64,
}

#[derive(Clone, Serialize, Deserialize)]
pub struct ReducedSystem {
    pub name: String,
    pub pool: ExprPool,
    /// Display names of the flat variables (index: `VarId`).
    pub names: Vec<String>,
    pub states: Vec<Sym>,
    pub algebraic: Vec<Sym>,
    pub dummy_derivatives: Vec<Sym>,
    pub equations: Vec<ReducedEquation>,
    pub blocks: Vec<ReducedBlock>,
    /// The structural differential index of the model as written.
    pub index: u32,
    /// Non-zeros of dF/dy + cj·dF/dy' as (equation, column) with columns
    /// `y = [states…, algebraic…]`.
    pub jacobian: Vec<(u32, u32)>,
    /// How each flat variable is obtained (index: `VarId`; its name is
    /// `names`' at the same index).
    pub outputs: Vec<Output>,
    pub initialization: Initialization,
    /// Flat equations removed as aliases or found trivially satisfied.
    pub eliminated_equations: usize,
    /// Unknowns given explicitly by their equation and eliminated from the
    /// integrator's system, in evaluation order, with their expressions.
    pub observed: Vec<(Sym, ExprId)>,
    /// The equation each observed definition came from (same order).
    #[serde(default)]
    pub observed_origins: Vec<Origin>,
    /// What happens at events: the `when`-equations and the variables
    /// they assign (empty for a model without them).
    #[serde(default)]
    pub discrete: Discrete,
}

/// The discrete part of a hybrid model. Between events every variable in
/// `held` keeps its value and the continuous system reads it as known;
/// at an event the runtime's event iteration evaluates the `when`s.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Discrete {
    /// The variables `when`-equations assign, in the order their equations
    /// are evaluated at an event (after the variables their values read).
    pub held: Vec<VarId>,
    pub whens: Vec<ReducedWhen>,
}

impl Discrete {
    pub fn is_empty(&self) -> bool {
        self.whens.is_empty()
    }
}

/// A `when`-equation: the `when` branch, then each `elsewhen`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReducedWhen {
    pub branches: Vec<ReducedBranch>,
    pub origin: Origin,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReducedBranch {
    /// The branch is activated when one of these becomes true.
    pub conditions: Vec<ExprId>,
    /// Does a condition read `initial()` (so that it can fire at the
    /// initialization, where the others cannot)?
    pub at_initial: Vec<bool>,
    /// `v = expr`, in the order of [`Discrete::held`].
    pub assign: Vec<(VarId, ExprId)>,
    /// `reinit`, `assert` and `terminate`, in the order written.
    pub actions: Vec<WhenAction>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub enum WhenAction {
    /// `reinit(x, value)`: state `state` (`y[state]`) is set to
    /// `sign * value` (`x = sign * state`, through an alias).
    Reinit {
        var: VarId,
        state: usize,
        sign: f64,
        value: ExprId,
        span: crate::diagnostic::Span,
    },
    Assert {
        condition: ExprId,
        message: String,
        warning: bool,
        span: crate::diagnostic::Span,
    },
    Terminate {
        message: String,
        span: crate::diagnostic::Span,
    },
}

impl ReducedSystem {
    pub fn sym_name(&self, s: Sym) -> String {
        let mut n = self.names[s.var.0 as usize].clone();
        for _ in 0..s.order {
            n = format!("der({n})");
        }
        n
    }

    /// Does the model have events of its own (`when`-equations, `pre`),
    /// which need the runtime's event iteration?
    pub fn is_hybrid(&self) -> bool {
        !self.discrete.is_empty()
            || (0..self.pool.len()).any(|i| matches!(self.pool.node(ExprId(i as u32)), crate::symbolic::Node::Pre(_)))
    }

    /// The column of an unknown in `y = [states…, algebraic…]` (a state's
    /// derivative shares its state's column).
    pub fn column(&self, u: Unknown) -> usize {
        match u {
            Unknown::StateDerivative(k) => k,
            Unknown::Algebraic(j) => self.states.len() + j,
        }
    }

    /// For each equation, the column of the unknown BLT matched it to.
    pub fn matching(&self) -> Vec<usize> {
        self.equations.iter().map(|e| self.column(e.solves)).collect()
    }

    pub fn unknown_name(&self, u: Unknown) -> String {
        match u {
            Unknown::StateDerivative(i) => self.sym_name(self.states[i].der()),
            Unknown::Algebraic(i) => self.sym_name(self.algebraic[i]),
        }
    }

    pub fn expr_text(&self, e: ExprId) -> String {
        self.pool.text(e, &|s| self.names[s.var.0 as usize].clone())
    }
}

impl ReducedSystem {
    /// Readable text for `vibc flatten --stage reduced`.
    pub fn to_text(&self) -> String {
        let mut out = String::new();
        let list = |v: &[Sym]| v.iter().map(|s| self.sym_name(*s)).collect::<Vec<_>>().join(", ");
        writeln!(out, "reduced system {}", self.name).ok();
        writeln!(out, "  structural index: {}", self.index).ok();
        writeln!(out, "  states ({}): {}", self.states.len(), list(&self.states)).ok();
        writeln!(out, "  algebraic ({}): {}", self.algebraic.len(), list(&self.algebraic)).ok();
        writeln!(out, "  dummy derivatives ({}): {}", self.dummy_derivatives.len(), list(&self.dummy_derivatives)).ok();
        let given = match self.observed.len() {
            1 => "1 unknown given explicitly".to_string(),
            k => format!("{k} unknowns given explicitly"),
        };
        writeln!(
            out,
            "  equations: {} ({} flat equations eliminated as aliases; {given})",
            self.equations.len(),
            self.eliminated_equations
        )
        .ok();
        writeln!(out, "blocks").ok();
        for (k, b) in self.blocks.iter().enumerate() {
            let unknowns: Vec<String> = b.unknowns.iter().map(|u| self.unknown_name(*u)).collect();
            if b.tearing.is_empty() && b.unknowns.len() == 1 {
                writeln!(out, "  block {} solves {}", k + 1, unknowns[0]).ok();
            } else {
                let tear: Vec<String> = b.tearing.iter().map(|u| self.unknown_name(*u)).collect();
                writeln!(
                    out,
                    "  block {} (algebraic loop of size {}) solves {}; tearing variables: {}",
                    k + 1,
                    b.unknowns.len(),
                    unknowns.join(", "),
                    tear.join(", ")
                )
                .ok();
            }
            for e in b.equations.clone() {
                let eq = &self.equations[e];
                let mark = if eq.differentiated > 0 {
                    format!("  // differentiated {}×", eq.differentiated)
                } else {
                    String::new()
                };
                writeln!(out, "    0 = {}{mark}", self.expr_text(eq.residual)).ok();
            }
        }
        if !self.observed.is_empty() {
            writeln!(out, "observed (computed from the unknowns above)").ok();
            for (x, e) in &self.observed {
                writeln!(out, "  {} := {}", self.sym_name(*x), self.expr_text(*e)).ok();
            }
        }
        if !self.discrete.is_empty() {
            self.write_discrete(&mut out);
        }
        if !self.initialization.added_start.is_empty() {
            writeln!(out, "initialization: start values used for {}", list(&self.initialization.added_start)).ok();
        }
        out
    }

    /// The `when`-equations, as the event iteration evaluates them.
    fn write_discrete(&self, out: &mut String) {
        let held: Vec<&str> = self.discrete.held.iter().map(|v| self.names[v.0 as usize].as_str()).collect();
        writeln!(out, "held between events ({}): {}", held.len(), held.join(", ")).ok();
        for w in &self.discrete.whens {
            for (k, b) in w.branches.iter().enumerate() {
                let conditions: Vec<String> = b.conditions.iter().map(|c| self.expr_text(*c)).collect();
                let keyword = if k == 0 { "when" } else { "elsewhen" };
                writeln!(out, "  {keyword} {}", conditions.join(", ")).ok();
                for (v, e) in &b.assign {
                    writeln!(out, "    {} := {}", self.names[v.0 as usize], self.expr_text(*e)).ok();
                }
                for a in &b.actions {
                    match a {
                        WhenAction::Reinit { var, value, .. } => {
                            writeln!(out, "    reinit({}, {})", self.names[var.0 as usize], self.expr_text(*value))
                        }
                        WhenAction::Assert { condition, message, .. } => {
                            writeln!(out, "    assert({}, {message:?})", self.expr_text(*condition))
                        }
                        WhenAction::Terminate { message, .. } => writeln!(out, "    terminate({message:?})"),
                    }
                    .ok();
                }
            }
        }
    }

    /// JSON for `vibc flatten --stage reduced --json`.
    pub fn to_json(&self) -> Json {
        serde_json::to_value(self.json_view()).unwrap_or_default()
    }

    /// The system as a typed view (what [`ReducedSystem::to_json`]
    /// serializes), keys in docs/language.md's order.
    pub fn json_view(&self) -> ReducedView<'_> {
        let names = |v: &[Sym]| v.iter().map(|s| self.sym_name(*s)).collect::<Vec<_>>();
        let unknowns = |v: &[Unknown]| v.iter().map(|u| self.unknown_name(*u)).collect::<Vec<_>>();
        ReducedView {
            model: &self.name,
            index: self.index,
            states: names(&self.states),
            algebraic: names(&self.algebraic),
            dummy_derivatives: names(&self.dummy_derivatives),
            equations: self
                .equations
                .iter()
                .map(|e| EquationView {
                    residual: self.expr_text(e.residual),
                    differentiated: e.differentiated,
                    solves: self.unknown_name(e.solves),
                })
                .collect(),
            blocks: self
                .blocks
                .iter()
                .map(|b| BlockView {
                    size: b.unknowns.len(),
                    equations: b.equations.clone().collect(),
                    unknowns: unknowns(&b.unknowns),
                    tearing: unknowns(&b.tearing),
                })
                .collect(),
            jacobian_nonzeros: self.jacobian.len(),
            observed: self
                .observed
                .iter()
                .map(|(x, e)| ObservedView { name: self.sym_name(*x), value: self.expr_text(*e) })
                .collect(),
            outputs: self
                .outputs
                .iter()
                .zip(&self.names)
                .map(|(o, n)| OutputView {
                    name: n,
                    how: match o {
                        Output::State(i) => OutputHow::State(self.sym_name(self.states[*i])),
                        Output::Algebraic(i) => OutputHow::Algebraic(self.sym_name(self.algebraic[*i])),
                        Output::Alias { sign, of } => {
                            OutputHow::AliasOf { alias_of: &self.names[of.0 as usize], sign: *sign }
                        }
                        Output::Known(e) => OutputHow::Known(self.expr_text(*e)),
                        Output::Observed(e) => OutputHow::Observed(self.expr_text(*e)),
                        Output::Parameter(v) => OutputHow::Parameter(*v),
                        Output::Held => OutputHow::Held,
                    },
                })
                .collect(),
            initialization: InitializationView {
                unknowns: self.initialization.unknowns.len(),
                equations: self.initialization.equations.len(),
                start_values_added: names(&self.initialization.added_start),
            },
        }
    }
}

impl ReducedSystem {
    /// Calls `f` on every expression id the system holds (its pool's nodes
    /// aside), to read or to change it. Every struct is taken apart field
    /// by field, so that a field added later does not compile until it is
    /// listed here: [`ReducedSystem::compact_pool`] renumbers by this.
    pub(crate) fn each_expr_mut(&mut self, f: &mut dyn FnMut(&mut ExprId)) {
        let ReducedSystem {
            name: _,
            pool: _,
            names: _,
            states: _,
            algebraic: _,
            dummy_derivatives: _,
            equations,
            blocks: _,
            index: _,
            jacobian: _,
            outputs,
            initialization,
            eliminated_equations: _,
            observed,
            observed_origins: _,
            discrete,
        } = self;
        for ReducedEquation { residual, origin: _, differentiated: _, solves: _ } in equations {
            f(residual);
        }
        for output in outputs {
            match output {
                Output::Known(e) | Output::Observed(e) => f(e),
                Output::State(_)
                | Output::Algebraic(_)
                | Output::Alias { sign: _, of: _ }
                | Output::Parameter(_)
                | Output::Held => {}
            }
        }
        let Initialization { unknowns: _, equations, added_start: _, stats: _ } = initialization;
        for (e, _) in equations {
            f(e);
        }
        for (_, e) in observed {
            f(e);
        }
        let Discrete { held: _, whens } = discrete;
        for ReducedWhen { branches, origin: _ } in whens {
            for ReducedBranch { conditions, at_initial: _, assign, actions } in branches {
                conditions.iter_mut().for_each(&mut *f);
                for (_, e) in assign {
                    f(e);
                }
                for action in actions {
                    match action {
                        WhenAction::Reinit { var: _, state: _, sign: _, value, span: _ } => f(value),
                        WhenAction::Assert { condition, message: _, warning: _, span: _ } => f(condition),
                        WhenAction::Terminate { message: _, span: _ } => {}
                    }
                }
            }
        }
    }

    /// Drops the pool's nodes that the system does not reach (the flat
    /// equations as interned, and every intermediate of the reduction)
    /// and renumbers the system's expressions. What each expression is
    /// does not change: the same text, the same values.
    pub fn compact_pool(&mut self) {
        let mut roots = Vec::new();
        self.each_expr_mut(&mut |e| roots.push(*e));
        let renumbering = self.pool.retain(roots);
        self.each_expr_mut(&mut |e| *e = renumbering.get(*e));
    }
}

impl ReducedSystem {
    /// Checks that this system and `model` belong together and that every
    /// index in it is in range, so that a system loaded from a file (or
    /// edited by hand) cannot make the runtime index out of bounds.
    pub fn check(&self, model: &FlatModel) -> Result<(), String> {
        let n_vars = model.variables.len();
        if self.names.len() != n_vars || self.outputs.len() != n_vars {
            return Err(format!("the reduced system has {} variables, the flat model {n_vars}", self.names.len()));
        }
        let pool_len = self.pool.len();
        let expr = |e: ExprId, what: &str| {
            if (e.0 as usize) < pool_len {
                Ok(())
            } else {
                Err(format!("{what}: expression {} out of range", e.0))
            }
        };
        let sym = |s: &Sym, what: &str| {
            if (s.var.0 as usize) < n_vars {
                Ok(())
            } else {
                Err(format!("{what}: variable {} out of range", s.var.0))
            }
        };
        for i in 0..pool_len {
            match self.pool.node(ExprId(i as u32)) {
                crate::symbolic::Node::Sym(s) => sym(s, "expression")?,
                crate::symbolic::Node::Start(v) => sym(&Sym::new(*v), "start value")?,
                crate::symbolic::Node::Pre(v) => sym(&Sym::new(*v), "pre value")?,
                _ => {}
            }
        }
        for s in self
            .states
            .iter()
            .chain(&self.algebraic)
            .chain(&self.dummy_derivatives)
            .chain(&self.initialization.unknowns)
        {
            sym(s, "unknown")?;
        }
        let (ns, na) = (self.states.len(), self.algebraic.len());
        let unknown = |u: Unknown| match u {
            Unknown::StateDerivative(k) if k < ns => Ok(()),
            Unknown::Algebraic(j) if j < na => Ok(()),
            _ => Err(format!("unknown {u:?} out of range")),
        };
        if self.equations.len() != ns + na {
            return Err(format!("{} equations for {} unknowns", self.equations.len(), ns + na));
        }
        for e in &self.equations {
            expr(e.residual, "equation")?;
            unknown(e.solves)?;
        }
        for b in &self.blocks {
            if b.equations.end > self.equations.len() || b.equations.start > b.equations.end {
                return Err("a block's equations are out of range".into());
            }
            b.unknowns.iter().chain(&b.tearing).try_for_each(|u| unknown(*u))?;
        }
        for (r, c) in &self.jacobian {
            if *r as usize >= ns + na || *c as usize >= ns + na {
                return Err("a Jacobian entry is out of range".into());
            }
        }
        for o in &self.outputs {
            match o {
                Output::State(k) if *k >= ns => return Err("an output state is out of range".into()),
                Output::Algebraic(j) if *j >= na => return Err("an output unknown is out of range".into()),
                Output::Alias { of, .. } if of.0 as usize >= n_vars => return Err("an alias is out of range".into()),
                Output::Known(e) | Output::Observed(e) => expr(*e, "output")?,
                _ => {}
            }
        }
        for (s, e) in &self.observed {
            sym(s, "observed")?;
            expr(*e, "observed")?;
        }
        for v in &self.discrete.held {
            sym(&Sym::new(*v), "held variable")?;
        }
        for b in self.discrete.whens.iter().flat_map(|w| &w.branches) {
            b.conditions.iter().try_for_each(|e| expr(*e, "when condition"))?;
            for (v, e) in &b.assign {
                sym(&Sym::new(*v), "when equation")?;
                expr(*e, "when equation")?;
            }
            for a in &b.actions {
                match a {
                    WhenAction::Reinit { state, value, .. } => {
                        if *state >= ns {
                            return Err("a reinit's state is out of range".into());
                        }
                        expr(*value, "reinit")?;
                    }
                    WhenAction::Assert { condition, .. } => expr(*condition, "assert")?,
                    WhenAction::Terminate { .. } => {}
                }
            }
        }
        for (e, _) in &self.initialization.equations {
            expr(*e, "initial equation")?;
        }
        model.check()
    }
}

/// `vibc flatten --stage reduced --json` ([`ReducedSystem::json_view`]).
#[derive(Serialize)]
pub struct ReducedView<'a> {
    pub model: &'a str,
    pub index: u32,
    pub states: Vec<String>,
    pub algebraic: Vec<String>,
    pub dummy_derivatives: Vec<String>,
    pub equations: Vec<EquationView>,
    pub blocks: Vec<BlockView>,
    pub jacobian_nonzeros: usize,
    pub observed: Vec<ObservedView>,
    pub outputs: Vec<OutputView<'a>>,
    pub initialization: InitializationView,
}

/// A residual of a [`ReducedView`].
#[derive(Serialize)]
pub struct EquationView {
    pub residual: String,
    pub differentiated: u8,
    pub solves: String,
}

/// A BLT block of a [`ReducedView`].
#[derive(Serialize)]
pub struct BlockView {
    pub size: usize,
    pub equations: Vec<usize>,
    pub unknowns: Vec<String>,
    pub tearing: Vec<String>,
}

/// An observed variable of a [`ReducedView`].
#[derive(Serialize)]
pub struct ObservedView {
    pub name: String,
    pub value: String,
}

/// How a flat name is computed: `{"name", <how>}`.
#[derive(Serialize)]
pub struct OutputView<'a> {
    pub name: &'a str,
    #[serde(flatten)]
    pub how: OutputHow<'a>,
}

/// The key (and value) that says how an output is computed.
#[derive(Serialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputHow<'a> {
    State(String),
    Algebraic(String),
    Known(String),
    Observed(String),
    Parameter(Option<f64>),
    /// Assigned by a `when`-equation, held between events.
    Held,
    /// `"alias_of"` and `"sign"`.
    #[serde(untagged)]
    AliasOf {
        alias_of: &'a str,
        sign: f64,
    },
}

/// The initialization system's size in a [`ReducedView`].
#[derive(Serialize)]
pub struct InitializationView {
    pub unknowns: usize,
    pub equations: usize,
    pub start_values_added: Vec<String>,
}
