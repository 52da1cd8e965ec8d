//! The balance check: as many equations as unknowns, and a perfect
//! matching between them (with `der(x)` counted as `x`). When either fails,
//! the culprits are found with a maximum matching and its
//! Dulmage–Mendelsohn parts, not guessed.
//!
//! The equations counted (specification §8.3.5 and §11.1.2): the flat
//! equations (an occurrence inside `pre(...)` is a known value, not an
//! unknown); a `when`-equation, one equation for each variable it assigns,
//! in which only that variable occurs; an algorithm section, one equation
//! for each distinct variable it assigns, in which all of those occur.
//! `reinit`, `assert` and `terminate` count for nothing, nor do initial
//! equations and initial algorithms.

use super::flat::{Causality, FExpr, FlatModel, OriginKind, VarId};
use crate::diagnostic::{Diagnostic, Span};
use crate::graph::matching::{maximum_matching, overdetermined, underdetermined, Incidence};

/// How many names a balance error lists before "and N more".
const LIST_LIMIT: usize = 12;
/// How many source labels it draws.
const LABEL_LIMIT: usize = 6;

/// Checks the flat model; pushes errors for an unbalanced or structurally
/// singular system. Returns true when balanced.
pub fn check_balance(model: &FlatModel, model_span: Span, diags: &mut Vec<Diagnostic>) -> bool {
    let mut index_of = vec![u32::MAX; model.variables.len()];
    let mut unknowns: Vec<VarId> = Vec::new();
    for (i, v) in model.variables.iter().enumerate() {
        if v.is_unknown() {
            index_of[i] = unknowns.len() as u32;
            unknowns.push(VarId(i as u32));
        }
    }
    let mut eq_vars: Vec<Vec<u32>> = model
        .equations
        .iter()
        .map(|eq| {
            let mut vars = Vec::new();
            for side in [&eq.lhs, &eq.rhs] {
                side.for_each_unknown(&mut |v| {
                    let k = index_of[v.0 as usize];
                    if k != u32::MAX {
                        vars.push(k);
                    }
                });
            }
            vars.sort_unstable();
            vars.dedup();
            vars
        })
        .collect();
    let rows = rows(model);
    let known = |vars: &[VarId]| -> Vec<u32> {
        let mut ks: Vec<u32> = vars.iter().map(|v| index_of[v.0 as usize]).filter(|k| *k != u32::MAX).collect();
        ks.sort_unstable();
        ks.dedup();
        ks
    };
    for row in &rows[model.equations.len()..] {
        eq_vars.push(match *row {
            Row::When { var, .. } => known(&[var]),
            Row::Algorithm { alg, .. } => known(&model.algorithms[alg].assigned),
            Row::Equation(_) => Vec::new(),
        });
    }
    let inc = Incidence { n_vars: unknowns.len(), eq_vars };
    let m = maximum_matching(&inc);
    let n_eq = rows.len();
    let n_unk = unknowns.len();
    if m.size() == n_eq && n_eq == n_unk {
        return true;
    }
    let var_eqs = inc.transpose();
    let name = |k: u32| model.var(unknowns[k as usize]).name.clone();
    let counts = format!("{n_eq} equation{} and {n_unk} unknown{}", plural(n_eq), plural(n_unk));

    if m.size() < n_unk {
        let (vars, _) = underdetermined(&inc, &var_eqs, &m);
        let free = n_unk - m.size();
        let (code, message) = if n_eq < n_unk {
            ("E0401", format!("model `{}` is under-determined: {counts}", model.name))
        } else {
            (
                "E0403",
                format!(
                    "model `{}` is structurally singular: {counts}, but {free} unknown{} cannot be determined",
                    model.name,
                    plural(free)
                ),
            )
        };
        let mut d = Diagnostic::error(code, message).at(model_span, "in this model");
        // Point at undriven inputs first: they are the usual cause.
        let mut shown: Vec<u32> = vars
            .iter()
            .copied()
            .filter(|k| model.var(unknowns[*k as usize]).causality == Causality::Input)
            .take(free.min(LABEL_LIMIT))
            .collect();
        if shown.is_empty() {
            shown = m.unmatched_vars().into_iter().take(LABEL_LIMIT).collect();
        }
        for &k in &shown {
            let v = model.var(unknowns[k as usize]);
            let why = if v.causality == Causality::Input {
                "is an input that nothing drives"
            } else if var_eqs[k as usize].is_empty() {
                "appears in no equation"
            } else {
                "cannot be determined"
            };
            d = d.also(v.user_span, format!("`{}` {why}", v.name));
        }
        let listed: Vec<String> = vars.iter().map(|k| format!("`{}`", name(*k))).collect();
        d = d.note(format!(
            "{free} more equation{} needed; the unknown{} without one {} among: {}",
            plural(free),
            plural(free),
            if free == 1 { "is" } else { "are" },
            list(&listed)
        ));
        let inputs: Vec<&str> = vars
            .iter()
            .map(|k| model.var(unknowns[*k as usize]))
            .filter(|v| v.causality == Causality::Input)
            .map(|v| v.name.as_str())
            .collect();
        if let Some(first) = inputs.first() {
            d = d.hint(format!(
                "`{first}` is an input that nothing drives: connect a signal to it (e.g. `connect(source.y, {first})`) or give it a value in a modifier"
            ));
        } else {
            d = d.hint("add the missing equations, or connect the components these variables belong to");
        }
        diags.push(d);
    }
    if m.size() < n_eq {
        let (eqs, _) = overdetermined(&inc, &m);
        let extra = n_eq - m.size();
        let (code, message) = if n_eq > n_unk {
            ("E0402", format!("model `{}` is over-determined: {counts}", model.name))
        } else {
            (
                "E0403",
                format!(
                    "model `{}` is structurally singular: {extra} equation{} {} redundant",
                    model.name,
                    plural(extra),
                    if extra == 1 { "is" } else { "are" }
                ),
            )
        };
        let mut d = Diagnostic::error(code, message).at(model_span, "in this model");
        for &e in eqs.iter().take(LABEL_LIMIT) {
            let (span, text, _) = rows[e as usize].describe(model);
            d = d.also(span, format!("`{text}`"));
        }
        let listed: Vec<String> = eqs
            .iter()
            .map(|e| {
                let (_, text, kind) = rows[*e as usize].describe(model);
                let from = match kind {
                    OriginKind::Equation { component, .. } if !component.is_empty() => format!(" (in {component})"),
                    OriginKind::Connection { .. } => " (connection)".to_string(),
                    _ => String::new(),
                };
                format!("`{text}`{from}")
            })
            .collect();
        d = d.note(format!(
            "{extra} equation{} too many; the redundant one{} {} among: {}",
            plural(extra),
            plural(extra),
            if extra == 1 { "is" } else { "are" },
            list(&listed)
        ));
        d = d.hint("remove the redundant equations, or check that two components do not both fix the same variable");
        diags.push(d);
    }
    false
}

/// An equation of the balance check: a flat equation, a variable that a
/// `when`-equation assigns, or one that an algorithm section assigns.
#[derive(Copy, Clone)]
enum Row {
    Equation(usize),
    When { when: usize, var: VarId },
    Algorithm { alg: usize, var: VarId },
}

/// The rows in order: the flat equations first (row i is equation i).
fn rows(model: &FlatModel) -> Vec<Row> {
    let mut rows: Vec<Row> = (0..model.equations.len()).map(Row::Equation).collect();
    for (when, w) in model.whens.iter().enumerate() {
        rows.extend(w.assigned().into_iter().map(|var| Row::When { when, var }));
    }
    for (alg, a) in model.algorithms.iter().enumerate() {
        rows.extend(a.assigned.iter().map(|&var| Row::Algorithm { alg, var }));
    }
    rows
}

impl Row {
    /// Where it is written, its text, and its origin.
    fn describe<'m>(&self, model: &'m FlatModel) -> (crate::diagnostic::Span, String, &'m OriginKind) {
        match *self {
            Row::Equation(e) => {
                let eq = &model.equations[e];
                (eq.origin.span, model.equation_text(eq), &eq.origin.kind)
            }
            Row::When { when, var } => {
                let w = &model.whens[when];
                let first = w.branches.first();
                let cond = first.and_then(|b| b.conditions.first()).map_or(String::new(), |c| model.expr_text(c));
                let eq = first.and_then(|b| b.equations.iter().find(|e| e.lhs == FExpr::Var(var)));
                let text = match eq {
                    Some(eq) => format!("when {cond} then {}", model.equation_text(eq)),
                    None => format!("when {cond} then {} = …", model.var(var).name),
                };
                (eq.map_or(w.origin.span, |e| e.origin.span), text, &w.origin.kind)
            }
            Row::Algorithm { alg, var } => {
                let a = &model.algorithms[alg];
                (a.origin.span, format!("algorithm: {} := …", model.var(var).name), &a.origin.kind)
            }
        }
    }
}

fn plural(n: usize) -> &'static str {
    if n == 1 {
        ""
    } else {
        "s"
    }
}

fn list(items: &[String]) -> String {
    if items.len() <= LIST_LIMIT {
        items.join(", ")
    } else {
        format!("{}, and {} more", items[..LIST_LIMIT].join(", "), items.len() - LIST_LIMIT)
    }
}
