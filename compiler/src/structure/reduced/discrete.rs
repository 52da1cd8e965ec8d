//! The discrete part of the reduced system: the flat model's
//! `when`-equations over the reduced system's symbols.
//!
//! In: the flat model's `whens`, the pool of the reduced system, the
//! aliases alias elimination found, the states and the observed
//! definitions. Out: [`Discrete`] — the variables the `when`s assign (in
//! an order where each comes after those its value reads), and each
//! branch's conditions, assignments and actions as expressions of states,
//! derivatives, algebraic unknowns and known values, as the runtime's tape
//! evaluates them. `reinit` targets are resolved to states (E0315 if the
//! variable is not one). Must not: evaluate anything, or decide when a
//! `when` fires (the runtime's event iteration does).

use super::ir::{Discrete, ReducedBranch, ReducedWhen, WhenAction};
use crate::diagnostic::Diagnostic;
use crate::flatten::flat::{FExpr, FlatModel, FlatStatementKind, VarId};
use crate::structure::dae::{substitute_aliases, Alias};
use crate::symbolic::{ExprId, ExprPool, Node, Sym};
use rustc_hash::FxHashMap as HashMap;

/// What the conversion needs from the structural stages.
pub(super) struct Context<'a> {
    pub model: &'a FlatModel,
    pub aliases: &'a [Option<Alias>],
    /// Does a flat variable vary in time (for `der` in a condition)?
    pub varies: &'a [bool],
    pub states: &'a [Sym],
    /// The explicitly eliminated unknowns and their definitions.
    pub observed: &'a [(Sym, ExprId)],
    /// State derivatives given by states alone, and their expressions
    /// (read instead of the derivative, as the continuous equations do).
    pub derivatives: &'a [(Sym, ExprId)],
}

/// Builds the discrete part (empty without `when`-equations).
pub(super) fn discrete(cx: &Context, pool: &mut ExprPool) -> Result<Discrete, Diagnostic> {
    if cx.model.whens.is_empty() {
        return Ok(Discrete::default());
    }
    let observed: HashMap<Sym, ExprId> = cx.observed.iter().chain(cx.derivatives).copied().collect();
    let mut cache = HashMap::default();
    let dep = |s: Sym| cx.varies[s.var.0 as usize];
    let mut convert = |pool: &mut ExprPool, e: &FExpr| -> ExprId {
        let x = pool.from_flat(e, &dep);
        let x = substitute_aliases(pool, cx.aliases, x, &dep, &mut cache);
        pool.substitute_map(x, &observed)
    };
    let mut whens = Vec::with_capacity(cx.model.whens.len());
    for w in &cx.model.whens {
        let mut branches = Vec::with_capacity(w.branches.len());
        for b in &w.branches {
            let conditions: Vec<ExprId> = b.conditions.iter().map(|c| convert(pool, c)).collect();
            let at_initial = conditions.iter().map(|c| reads_initial(pool, *c)).collect();
            let mut assign = Vec::with_capacity(b.equations.len());
            for eq in &b.equations {
                let FExpr::Var(v) = eq.lhs else { continue };
                assign.push((v, convert(pool, &eq.rhs)));
            }
            let mut actions = Vec::new();
            for st in &b.actions {
                let span = st.span;
                actions.push(match &st.kind {
                    FlatStatementKind::Reinit { var, value } => {
                        let (state, sign) = reinit_target(cx, *var).ok_or_else(|| not_a_state(cx.model, *var, span))?;
                        WhenAction::Reinit { var: *var, state, sign, value: convert(pool, value), span }
                    }
                    FlatStatementKind::Assert { condition, message, warning } => WhenAction::Assert {
                        condition: convert(pool, condition),
                        message: message.clone(),
                        warning: *warning,
                        span,
                    },
                    FlatStatementKind::Terminate { message } => {
                        WhenAction::Terminate { message: message.clone(), span }
                    }
                    // Flattening puts nothing else among a `when`'s actions.
                    _ => continue,
                });
            }
            branches.push(ReducedBranch { conditions, at_initial, assign, actions });
        }
        whens.push(ReducedWhen { branches, origin: w.origin.clone() });
    }
    let held = evaluation_order(cx.model, pool, &whens)?;
    let rank: HashMap<VarId, usize> = held.iter().enumerate().map(|(i, v)| (*v, i)).collect();
    for b in whens.iter_mut().flat_map(|w| w.branches.iter_mut()) {
        b.assign.sort_by_key(|(v, _)| rank[v]);
    }
    Ok(Discrete { held, whens })
}

fn reads_initial(pool: &ExprPool, e: ExprId) -> bool {
    let mut stack = vec![e];
    while let Some(x) = stack.pop() {
        match pool.node(x) {
            Node::Initial => return true,
            n => crate::symbolic::each_child(n, |c| stack.push(c)),
        }
    }
    false
}

/// The state a `reinit` of `var` sets, and the sign with which `var` is it.
fn reinit_target(cx: &Context, var: VarId) -> Option<(usize, f64)> {
    let (rep, sign) = match &cx.aliases[var.0 as usize] {
        Some(Alias::Var { sign, rep }) => (*rep, *sign),
        Some(Alias::Known(_)) => return None,
        None => (var, 1.0),
    };
    cx.states.iter().position(|s| *s == Sym::new(rep)).map(|k| (k, sign))
}

fn not_a_state(model: &FlatModel, var: VarId, span: crate::diagnostic::Span) -> Diagnostic {
    let name = &model.var(var).name;
    Diagnostic::error("E0315", format!("`reinit({name}, …)`: `{name}` is not a state of the simulated system"))
        .at(span, "reinit of a variable that is not integrated")
        .note("state selection chose other variables as states, or the variable is computed from them")
        .hint(format!("give `{name}` `stateSelect = StateSelect.always`, or reinit the state it is computed from"))
}

/// The variables the `when`s assign, each after the assigned variables
/// its value reads (outside `pre`); a loop among them is E0315.
fn evaluation_order(model: &FlatModel, pool: &ExprPool, whens: &[ReducedWhen]) -> Result<Vec<VarId>, Diagnostic> {
    let mut vars: Vec<VarId> = Vec::new();
    let mut reads: HashMap<VarId, Vec<VarId>> = HashMap::default();
    for b in whens.iter().flat_map(|w| &w.branches) {
        for (v, e) in &b.assign {
            if !reads.contains_key(v) {
                vars.push(*v);
            }
            reads.entry(*v).or_default().extend(pool.symbols(*e).iter().map(|s| s.var));
        }
    }
    let is_held: rustc_hash::FxHashSet<VarId> = vars.iter().copied().collect();
    // Depth-first, in declaration order: deterministic.
    #[derive(Clone, Copy, PartialEq)]
    enum Mark {
        New,
        Open,
        Done,
    }
    let mut mark: HashMap<VarId, Mark> = vars.iter().map(|v| (*v, Mark::New)).collect();
    let mut order = Vec::with_capacity(vars.len());
    for &root in &vars {
        if mark[&root] != Mark::New {
            continue;
        }
        let mut stack: Vec<(VarId, usize)> = vec![(root, 0)];
        mark.insert(root, Mark::Open);
        while let Some((v, k)) = stack.pop() {
            let deps: Vec<VarId> = reads[&v].iter().copied().filter(|d| is_held.contains(d)).collect();
            if let Some(&d) = deps.get(k) {
                stack.push((v, k + 1));
                match mark[&d] {
                    Mark::New => {
                        mark.insert(d, Mark::Open);
                        stack.push((d, 0));
                    }
                    Mark::Open => {
                        let mut cycle: Vec<String> = stack.iter().map(|(x, _)| model.var(*x).name.clone()).collect();
                        cycle.dedup();
                        return Err(Diagnostic::error(
                            "E0315",
                            format!("the `when`-equations assigning {} read each other's values", cycle.join(", ")),
                        )
                        .hint("break the loop with `pre(...)`: a `when` reads the value before the event"));
                    }
                    Mark::Done => {}
                }
            } else {
                mark.insert(v, Mark::Done);
                order.push(v);
            }
        }
    }
    Ok(order)
}
