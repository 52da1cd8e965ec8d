//! The reduced index-1 system: the output IR of the structural stages and
//! everything the runtime needs.
//!
//! In: a balanced [`FlatModel`]. Out: a [`ReducedSystem`] — states and
//! their derivatives, algebraic unknowns (dummy derivatives among them),
//! residual equations in BLT order with their blocks and tearing
//! variables, the Jacobian's sparsity, the initialization system, and how
//! every user-visible name is computed (including eliminated aliases).
//! Pipeline: alias elimination → Pantelides → dummy derivatives → BLT.

use super::dae::{Alias, Dae};
use super::dummy::select_states;
use super::pantelides::reduce;
use crate::diagnostic::{Diagnostic, Span};
use crate::flatten::flat::{FlatModel, Origin, VarId, Variability};
use crate::fmt::fmt_num;
use crate::graph::blt::{self, Block};
use crate::graph::matching::{maximum_matching, overdetermined, GrowingMatching, Incidence};
use crate::symbolic::{ExprId, ExprPool, Sym};
use rustc_hash::FxHashMap as HashMap;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value as Json};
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
    pub outputs: Vec<(String, Output)>,
    pub initialization: Initialization,
    /// Flat equations removed as aliases or found trivially satisfied.
    pub eliminated_equations: usize,
    /// Unknowns given explicitly by their equation and eliminated from the
    /// integrator's system, in evaluation order, with their expressions.
    pub observed: Vec<(Sym, ExprId)>,
    /// The equation each observed definition came from (same order).
    #[serde(default)]
    pub observed_origins: Vec<Origin>,
}

impl ReducedSystem {
    pub fn sym_name(&self, s: Sym) -> String {
        let mut n = self.names[s.var.0 as usize].clone();
        for _ in 0..s.order {
            n = format!("der({n})");
        }
        n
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

/// Runs the structural pipeline. Warnings (added start values) are pushed
/// to `diags` too.
pub fn reduce_model(model: &FlatModel, diags: &mut Vec<Diagnostic>) -> Result<ReducedSystem, Diagnostic> {
    let dae = Dae::from_flat(model);
    let eliminated = model.equations.len() - dae.equations.len();
    let mut ir = reduce(dae)?;
    let sel = select_states(model, &mut ir)?;

    // Unknowns: everything but the states; a state's derivative is its
    // own kind of unknown.
    let states: Vec<Sym> = sel.states.iter().map(|i| ir.vars[*i]).collect();
    let mut slot: Vec<Option<Unknown>> = vec![None; ir.vars.len()];
    let mut state_of: Vec<Option<usize>> = vec![None; ir.vars.len()];
    for (k, &i) in sel.states.iter().enumerate() {
        state_of[i] = Some(k);
        let d = ir.var_diff[i].expect("a state has a derivative");
        slot[d] = Some(Unknown::StateDerivative(k));
    }
    let mut algebraic = Vec::new();
    let mut dummy_derivatives = Vec::new();
    for i in 0..ir.vars.len() {
        if state_of[i].is_some() || slot[i].is_some() {
            continue;
        }
        slot[i] = Some(Unknown::Algebraic(algebraic.len()));
        algebraic.push(ir.vars[i]);
        if sel.dummy[i] {
            dummy_derivatives.push(ir.vars[i]);
        }
    }
    // A state whose derivative is itself a state (x and der(x) both kept)
    // would need an extra identity equation; the selection rules avoid it
    // when the model has a velocity variable, so report the rest plainly.
    if let Some(&i) = sel.states.iter().find(|i| ir.var_diff[**i].is_some_and(|d| state_of[d].is_some())) {
        let s = ir.vars[i];
        return Err(Diagnostic::error(
            "E0405",
            format!(
                "state selection kept both `{}` and its derivative as states, which is not supported yet",
                model.var(s.var).name
            ),
        )
        .hint(format!(
            "introduce a velocity variable `v = der({})` with `stateSelect = StateSelect.prefer`",
            model.var(s.var).name
        )));
    }
    let n_unknowns = states.len() + algebraic.len();
    let col = |u: Unknown| match u {
        Unknown::StateDerivative(k) => k,
        Unknown::Algebraic(j) => states.len() + j,
    };
    let n_eq = ir.dae.equations.len();
    if n_eq != n_unknowns {
        return Err(Diagnostic::error(
            "E0405",
            format!("after index reduction there are {n_eq} equations for {n_unknowns} unknowns"),
        )
        .hint("this is a structural problem of the model; `vibc check` names the culprits"));
    }
    // Match equations to unknowns (states known) and sort.
    let rows: Vec<Vec<usize>> = ir
        .incidence
        .iter()
        .map(|r| {
            let mut c: Vec<usize> =
                r.iter().filter(|v| state_of[**v].is_none()).map(|v| col(slot[*v].expect("slot"))).collect();
            c.sort_unstable();
            c.dedup();
            c
        })
        .collect();
    let inc =
        Incidence { n_vars: n_unknowns, eq_vars: rows.iter().map(|r| r.iter().map(|c| *c as u32).collect()).collect() };
    let m = maximum_matching(&inc);
    if m.size() < n_eq {
        let (eqs, _) = overdetermined(&inc, &m);
        let mut d = Diagnostic::error("E0405", "the index-reduced system is structurally singular");
        for e in eqs.iter().take(6) {
            d = d.also(ir.dae.equations[*e as usize].origin.span, "involved");
        }
        return Err(d.hint("check that no two components fix the same position"));
    }
    let eq_of: Vec<usize> = m.var_to_eq.iter().map(|e| e.expect("perfect matching") as usize).collect();
    let blocks = blt::sort(&rows, &eq_of);
    let unknown_of_col = |c: usize| {
        if c < states.len() {
            Unknown::StateDerivative(c)
        } else {
            Unknown::Algebraic(c - states.len())
        }
    };
    let mut equations = Vec::with_capacity(n_eq);
    let mut reduced_blocks = Vec::with_capacity(blocks.len());
    for Block { equations: beqs, unknowns, tearing, .. } in &blocks {
        let start = equations.len();
        for (k, &e) in beqs.iter().enumerate() {
            let eq = &ir.dae.equations[e];
            let solves =
                unknown_of_col(unknowns.get(k).copied().unwrap_or_else(|| m.eq_to_var[e].expect("matched") as usize));
            equations.push(ReducedEquation {
                residual: eq.residual,
                origin: eq.origin.clone(),
                differentiated: eq.differentiated,
                solves,
            });
        }
        reduced_blocks.push(ReducedBlock {
            equations: start..equations.len(),
            unknowns: unknowns.iter().map(|c| unknown_of_col(*c)).collect(),
            tearing: tearing.iter().map(|c| unknown_of_col(*c)).collect(),
        });
    }
    // The initialization solves for every unknown, eliminated or not.
    let initialization = initialization(model, &mut ir, &states, &algebraic, diags)?;
    let eliminated_unknowns =
        super::observed::eliminate(model, &mut ir.dae.pool, &mut equations, &mut reduced_blocks, &mut algebraic);
    let jacobian = jacobian_pattern(&ir.dae.pool, &equations, &states, &algebraic);

    let names: Vec<String> = model.variables.iter().map(|v| v.name.clone()).collect();
    let outputs = outputs(model, &ir.dae.aliases, &states, &algebraic, &eliminated_unknowns.observed);
    Ok(ReducedSystem {
        name: model.name.clone(),
        pool: std::mem::take(&mut ir.dae.pool),
        names,
        states,
        algebraic,
        dummy_derivatives,
        equations,
        blocks: reduced_blocks,
        index: ir.index,
        jacobian,
        outputs,
        initialization,
        eliminated_equations: eliminated,
        observed: eliminated_unknowns.observed,
        observed_origins: eliminated_unknowns.origins,
    })
}

/// Non-zeros of dF/dy + cj·dF/dy′, columns `[states…, algebraic…]`.
fn jacobian_pattern(
    pool: &ExprPool,
    equations: &[ReducedEquation],
    states: &[Sym],
    algebraic: &[Sym],
) -> Vec<(u32, u32)> {
    let mut column: HashMap<Sym, u32> = HashMap::default();
    for (k, s) in states.iter().enumerate() {
        column.insert(*s, k as u32);
        column.insert(s.der(), k as u32);
    }
    for (j, s) in algebraic.iter().enumerate() {
        column.insert(*s, (states.len() + j) as u32);
    }
    let mut jacobian = Vec::new();
    for (row, eq) in equations.iter().enumerate() {
        let mut cols: Vec<u32> = pool.symbols(eq.residual).iter().filter_map(|s| column.get(s).copied()).collect();
        cols.sort_unstable();
        cols.dedup();
        jacobian.extend(cols.into_iter().map(|c| (row as u32, c)));
    }
    jacobian
}

fn outputs(
    model: &FlatModel,
    aliases: &[Option<Alias>],
    states: &[Sym],
    algebraic: &[Sym],
    observed: &[(Sym, ExprId)],
) -> Vec<(String, Output)> {
    let mut where_is: HashMap<VarId, Output> = HashMap::default();
    for (s, e) in observed {
        if s.order == 0 {
            where_is.insert(s.var, Output::Observed(*e));
        }
    }
    for (k, s) in states.iter().enumerate() {
        if s.order == 0 {
            where_is.insert(s.var, Output::State(k));
        }
    }
    for (k, s) in algebraic.iter().enumerate() {
        if s.order == 0 {
            where_is.entry(s.var).or_insert(Output::Algebraic(k));
        }
    }
    model
        .variables
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let id = VarId(i as u32);
            let out = if matches!(v.variability, Variability::Parameter | Variability::Constant) || !v.is_unknown() {
                Output::Parameter(v.value)
            } else {
                match &aliases[i] {
                    Some(Alias::Var { sign, rep }) => Output::Alias { sign: *sign, of: *rep },
                    Some(Alias::Known(e)) => Output::Known(*e),
                    None => where_is.get(&id).cloned().unwrap_or(Output::Parameter(None)),
                }
            };
            (v.name.clone(), out)
        })
        .collect()
}

/// Builds the initialization system and checks its balance.
fn initialization(
    model: &FlatModel,
    ir: &mut super::pantelides::IndexReduced,
    states: &[Sym],
    algebraic: &[Sym],
    diags: &mut Vec<Diagnostic>,
) -> Result<Initialization, Diagnostic> {
    let pool = &mut ir.dae.pool;
    let mut unknowns: Vec<Sym> = states.to_vec();
    unknowns.extend(states.iter().map(|s| s.der()));
    unknowns.extend(algebraic.iter().copied());
    unknowns.sort();
    unknowns.dedup();
    let index: HashMap<Sym, usize> = unknowns.iter().enumerate().map(|(i, s)| (*s, i)).collect();
    let mut equations: Vec<(ExprId, Origin)> =
        ir.dae.equations.iter().map(|e| (e.residual, e.origin.clone())).collect();
    let n_system = equations.len();
    // `fixed = true` start values, through aliases.
    let varies = ir.dae.varies.clone();
    let dep = |s: Sym| varies[s.var.0 as usize];
    for (i, v) in model.variables.iter().enumerate() {
        if v.fixed != Some(true) || !v.is_unknown() {
            continue;
        }
        // Whether the condition is decided already (a fixed start on a
        // variable that is a known constant), judged with the start
        // expression; the condition itself refers to the start value, which
        // each run gives (from the start expression, or overridden).
        let start = match &v.start {
            Some(e) => pool.from_flat(e, &dep),
            None => pool.constant(v.start_value.unwrap_or(0.0)),
        };
        let value = match &ir.dae.aliases[i] {
            None => pool.var(VarId(i as u32)),
            Some(_) => super::dae::alias_expr(pool, &ir.dae.aliases, Sym::new(VarId(i as u32)), &dep),
        };
        let decided = pool.sub(value, start);
        if pool.as_const(decided).is_some() {
            if pool.as_const(decided) != Some(0.0) {
                return Err(Diagnostic::error(
                    "E0406",
                    format!(
                        "`{}` is fixed to start = {} but is always {}",
                        v.name,
                        fmt_num(v.start_value.unwrap_or(0.0)),
                        fmt_num(pool.as_const(value).unwrap_or(f64::NAN))
                    ),
                )
                .at(v.user_span, "fixed here")
                .hint("remove `fixed = true`, or change the start value"));
            }
            continue;
        }
        let given = pool.start_of(VarId(i as u32));
        let residual = pool.sub(value, given);
        equations.push((
            residual,
            Origin { kind: crate::flatten::flat::OriginKind::Binding { variable: VarId(i as u32) }, span: v.user_span },
        ));
    }
    let mut cache = HashMap::default();
    for eq in &model.initial_equations {
        let l = pool.from_flat(&eq.lhs, &dep);
        let r = pool.from_flat(&eq.rhs, &dep);
        let res = pool.sub(l, r);
        let res = super::dae::substitute_aliases(pool, &ir.dae.aliases, res, &dep, &mut cache);
        equations.push((res, eq.origin.clone()));
    }
    let row = |pool: &ExprPool, e: ExprId| -> Vec<u32> {
        let mut r: Vec<u32> = pool.symbols(e).into_iter().filter_map(|s| index.get(&s).map(|i| *i as u32)).collect();
        r.sort_unstable();
        r.dedup();
        r
    };
    let mut rows: Vec<Vec<u32>> = equations.iter().map(|(e, _)| row(pool, *e)).collect();
    let mut m = maximum_matching(&Incidence { n_vars: unknowns.len(), eq_vars: rows.clone() });
    if m.size() < equations.len() {
        let inc = Incidence { n_vars: unknowns.len(), eq_vars: rows.clone() };
        let (eqs, _) = overdetermined(&inc, &m);
        // Redundant conditions that the start values satisfy (say, both
        // coordinates of a pendulum fixed on its circle) are dropped with a
        // warning; conflicting ones are an error.
        let start_of = |s: Sym| {
            let v = model.var(s.var);
            if s.order == 0 {
                v.value.or(v.start_value).unwrap_or(0.0)
            } else {
                0.0
            }
        };
        let given = |v: VarId| model.var(v).start_value.unwrap_or(0.0);
        let t0 = model.experiment.start_time.unwrap_or(0.0);
        let consistent = eqs.iter().all(|e| {
            let r = pool.eval_with_starts(equations[*e as usize].0, &start_of, &given, t0);
            r.is_finite() && r.abs() <= 1e-9
        });
        let redundant: Vec<usize> =
            m.unmatched_eqs().into_iter().map(|e| e as usize).filter(|e| *e >= n_system).collect();
        if consistent && redundant.len() == equations.len() - m.size() {
            let names: Vec<String> = redundant
                .iter()
                .filter_map(|e| match equations[*e].1.kind {
                    crate::flatten::flat::OriginKind::Binding { variable } => {
                        Some(format!("`{}`", model.var(variable).name))
                    }
                    _ => None,
                })
                .collect();
            let span = equations[redundant[0]].1.span;
            diags.push(
                Diagnostic::warning(
                    "W0402",
                    format!(
                        "redundant initial conditions ({}) agree with the others at the start values; they are ignored",
                        if names.is_empty() { "an initial equation".to_string() } else { names.join(", ") }
                    ),
                )
                .at(span, "implied by the other conditions")
                .hint("remove `fixed = true` here: the value follows from the rest of the model"),
            );
            let mut keep = vec![true; equations.len()];
            for e in &redundant {
                keep[*e] = false;
            }
            let mut k = 0;
            equations.retain(|_| {
                k += 1;
                keep[k - 1]
            });
            let mut k = 0;
            rows.retain(|_| {
                k += 1;
                keep[k - 1]
            });
            m = maximum_matching(&Incidence { n_vars: unknowns.len(), eq_vars: rows.clone() });
        }
    }
    if m.size() < equations.len() {
        let inc = Incidence { n_vars: unknowns.len(), eq_vars: rows };
        let (eqs, _) = overdetermined(&inc, &m);
        let conditions: Vec<&(ExprId, Origin)> = eqs.iter().map(|e| &equations[*e as usize]).collect();
        let mut d = Diagnostic::error("E0406", "the initial conditions over-determine the model");
        let mut named = Vec::new();
        for (k, (_, o)) in conditions.iter().enumerate() {
            if eqs[k] as usize >= n_system {
                d = d.also(o.span, "initial condition");
                if let crate::flatten::flat::OriginKind::Binding { variable } = o.kind {
                    named.push(format!("`{}`", model.var(variable).name));
                }
            }
        }
        if !named.is_empty() {
            d = d.note(format!(
                "conflicting `fixed = true` start values: {} (only some of them can be fixed)",
                named.join(", ")
            ));
        }
        return Err(d
            .hint("fix fewer variables, or make their start values agree: their values follow from the others")
            .at(model_span(model), "in this model"));
    }
    // Under-determined: fix free states at their start values, in state
    // order, each one that the others leave free. Whether `x = start` is
    // independent of the conditions so far is one augmenting-path search
    // from it in the current matching (see `GrowingMatching`).
    let mut added = Vec::new();
    let mut growing = GrowingMatching::new(Incidence { n_vars: unknowns.len(), eq_vars: rows }, m);
    for s in states {
        if growing.size() == unknowns.len() {
            break;
        }
        let Some(&k) = index.get(s) else { continue };
        if growing.try_add(vec![k as u32]) {
            let start = match s.order {
                0 => pool.start_of(s.var),
                _ => pool.constant(0.0),
            };
            let x = pool.sym(*s);
            let residual = pool.sub(x, start);
            equations.push((
                residual,
                Origin {
                    kind: crate::flatten::flat::OriginKind::Binding { variable: s.var },
                    span: model.var(s.var).user_span,
                },
            ));
            added.push(*s);
        }
    }
    if !added.is_empty() {
        diags.push(free_states_warning(model, &added));
    }
    let stats = InitializationStats { augmenting_path_visits: growing.visits };
    Ok(Initialization { unknowns, equations, added_start: added, stats })
}

/// W0401 for the states given `x = start`. A few names are listed in
/// full; a long list is cut after the first few and summarized, in a note,
/// by component array (`m[1..1000].s`), so the warning stays readable for
/// a 1,000-mass chain.
fn free_states_warning(model: &FlatModel, added: &[Sym]) -> Diagnostic {
    const LISTED: usize = 6;
    let names: Vec<&str> = added.iter().map(|s| model.var(s.var).name.as_str()).collect();
    let quoted = |names: &[&str]| names.iter().map(|n| format!("`{n}`")).collect::<Vec<_>>().join(", ");
    let d = if names.len() <= LISTED + 2 {
        Diagnostic::warning(
            "W0401",
            format!("initial values of {} are not fixed; using their start values", quoted(&names)),
        )
    } else {
        let more = names.len() - LISTED;
        Diagnostic::warning(
            "W0401",
            format!(
                "initial values of {} states are not fixed; using their start values: {} and {} more",
                thousands(names.len()),
                quoted(&names[..LISTED]),
                thousands(more)
            ),
        )
        .note(format!("the states without fixed starts: {}", summarize_names(&names)))
    };
    d.at(model.var(added[0].var).user_span, "no `fixed = true` here")
        .hint("give these states `fixed = true` (or initial equations) to make the choice explicit")
}

/// `1994` → `1,994`.
fn thousands(n: usize) -> String {
    let digits = n.to_string();
    let groups: Vec<&str> =
        digits.as_bytes().rchunks(3).rev().map(|g| std::str::from_utf8(g).unwrap_or_default()).collect();
    groups.join(",")
}

/// Names grouped by component array, in order of first appearance: the
/// names that differ only in their first subscript (`m[3].s`, `m[4].s`)
/// become one group with the subscripts as ranges (`m[1..1000].s`,
/// `osc[1, 3..5].v`); other names stand alone. At most 12 groups are
/// listed, then how many more.
pub(crate) fn summarize_names(names: &[&str]) -> String {
    const GROUPS: usize = 12;
    let mut groups: Vec<(String, String, Vec<u64>)> = Vec::new();
    let mut singles: Vec<&str> = Vec::new();
    let mut order: Vec<(bool, usize)> = Vec::new();
    for name in names {
        match first_subscript(name) {
            Some((head, index, tail)) => match groups.iter().position(|(h, t, _)| h == head && t == tail) {
                Some(g) => groups[g].2.push(index),
                None => {
                    order.push((true, groups.len()));
                    groups.push((head.to_string(), tail.to_string(), vec![index]));
                }
            },
            None => {
                order.push((false, singles.len()));
                singles.push(name);
            }
        }
    }
    let text: Vec<String> = order
        .iter()
        .map(|(is_group, k)| {
            if *is_group {
                let (head, tail, indices) = &groups[*k];
                format!("`{head}[{}]{tail}`", ranges(indices))
            } else {
                format!("`{}`", singles[*k])
            }
        })
        .collect();
    if text.len() <= GROUPS {
        text.join(", ")
    } else {
        format!("{} and {} more", text[..GROUPS].join(", "), thousands(text.len() - GROUPS))
    }
}

/// `m[12].s` → (`m`, 12, `.s`): the first subscript when it is a single
/// integer.
fn first_subscript(name: &str) -> Option<(&str, u64, &str)> {
    let open = name.find('[')?;
    let close = open + name[open..].find(']')?;
    let index = name[open + 1..close].parse().ok()?;
    Some((&name[..open], index, &name[close + 1..]))
}

/// Sorted, deduplicated indices as runs: `1..1000`, `1, 3..5`.
fn ranges(indices: &[u64]) -> String {
    let mut sorted = indices.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    let mut runs: Vec<String> = Vec::new();
    let mut k = 0;
    while k < sorted.len() {
        let mut end = k;
        while end + 1 < sorted.len() && sorted[end + 1] == sorted[end] + 1 {
            end += 1;
        }
        runs.push(if end == k { sorted[k].to_string() } else { format!("{}..{}", sorted[k], sorted[end]) });
        k = end + 1;
    }
    runs.join(", ")
}

fn model_span(model: &FlatModel) -> Span {
    model.variables.first().map(|v| v.user_span).unwrap_or(Span {
        file: crate::diagnostic::FileId(0),
        start: 0,
        end: 0,
    })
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
        if !self.initialization.added_start.is_empty() {
            writeln!(out, "initialization: start values used for {}", list(&self.initialization.added_start)).ok();
        }
        out
    }

    /// JSON for `vibc flatten --stage reduced --json`.
    pub fn to_json(&self) -> Json {
        let names = |v: &[Sym]| v.iter().map(|s| self.sym_name(*s)).collect::<Vec<_>>();
        let blocks: Vec<Json> = self
            .blocks
            .iter()
            .map(|b| {
                json!({
                    "size": b.unknowns.len(),
                    "equations": b.equations.clone().collect::<Vec<_>>(),
                    "unknowns": b.unknowns.iter().map(|u| self.unknown_name(*u)).collect::<Vec<_>>(),
                    "tearing": b.tearing.iter().map(|u| self.unknown_name(*u)).collect::<Vec<_>>(),
                })
            })
            .collect();
        let equations: Vec<Json> = self
            .equations
            .iter()
            .map(|e| {
                json!({
                    "residual": self.expr_text(e.residual),
                    "differentiated": e.differentiated,
                    "solves": self.unknown_name(e.solves),
                })
            })
            .collect();
        let outputs: Vec<Json> = self
            .outputs
            .iter()
            .map(|(n, o)| match o {
                Output::State(i) => json!({"name": n, "state": self.sym_name(self.states[*i])}),
                Output::Algebraic(i) => json!({"name": n, "algebraic": self.sym_name(self.algebraic[*i])}),
                Output::Alias { sign, of } => json!({"name": n, "alias_of": self.names[of.0 as usize], "sign": sign}),
                Output::Known(e) => json!({"name": n, "known": self.expr_text(*e)}),
                Output::Observed(e) => json!({"name": n, "observed": self.expr_text(*e)}),
                Output::Parameter(v) => json!({"name": n, "parameter": v}),
            })
            .collect();
        json!({
            "model": self.name,
            "index": self.index,
            "states": names(&self.states),
            "algebraic": names(&self.algebraic),
            "dummy_derivatives": names(&self.dummy_derivatives),
            "equations": equations,
            "blocks": blocks,
            "jacobian_nonzeros": self.jacobian.len(),
            "observed": self.observed.iter().map(|(x, e)| json!({"name": self.sym_name(*x), "value": self.expr_text(*e)})).collect::<Vec<_>>(),
            "outputs": outputs,
            "initialization": {
                "unknowns": self.initialization.unknowns.len(),
                "equations": self.initialization.equations.len(),
                "start_values_added": names(&self.initialization.added_start),
            },
        })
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
        for (_, o) in &self.outputs {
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
        for (e, _) in &self.initialization.equations {
            expr(*e, "initial equation")?;
        }
        model.check()
    }
}
