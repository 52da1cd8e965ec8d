//! The initialization system of the reduced system.
//!
//! In: the flat model, the index-reduced DAE (its equations taken: the
//! reduced system has its own copies) and the chosen states and algebraic
//! unknowns. Out: [`Initialization`] — every symbol unknown;
//! the system's equations plus `v = start` for `fixed` variables (through
//! aliases), the model's initial equations, and `x = start` for the states
//! nothing else fixes (W0401); redundant but consistent conditions dropped
//! (W0402), conflicting ones E0406. Which states are free is decided in
//! state order by one augmenting-path search each
//! ([`GrowingMatching`]). Once the explicit elimination has run,
//! [`over_the_integration`] restates the system over the unknowns the
//! integration keeps (the observed ones substituted), which is what the
//! runtime solves. Must not: evaluate the model, except the
//! redundant conditions' residuals at the start values.

use super::ir::{Initialization, InitializationStats, ReducedEquation};
use crate::diagnostic::{Diagnostic, Span};
use crate::flatten::flat::{FlatModel, Origin, VarId};
use crate::fmt::fmt_num;
use crate::graph::matching::{maximum_matching, overdetermined, GrowingMatching, Incidence};
use crate::structure::dae::Dae;
use crate::symbolic::{ExprId, ExprPool, Sym};
use rustc_hash::FxHashMap as HashMap;

/// Builds the initialization system and checks its balance; with it, how
/// many of its equations are the system's own (the first ones: the
/// conditions follow).
pub(super) fn initialization(
    model: &FlatModel,
    dae: &mut Dae,
    states: &[Sym],
    algebraic: &[Sym],
    diags: &mut Vec<Diagnostic>,
) -> Result<(Initialization, usize), Diagnostic> {
    // The system's equations are the first conditions: taken from the DAE
    // (the reduced system has its own copies) with room for the rest.
    let system = std::mem::take(&mut dae.equations);
    let n_fixed = model.variables.iter().filter(|v| v.fixed == Some(true) && v.is_unknown()).count();
    let mut equations: Vec<(ExprId, Origin)> =
        Vec::with_capacity(system.len() + n_fixed + model.initial_equations.len());
    equations.extend(system.into_iter().map(|e| (e.residual, e.origin)));
    let pool = &mut dae.pool;
    let unknowns = unknowns_of(states, algebraic, &[]);
    let index: HashMap<Sym, usize> = unknowns.iter().enumerate().map(|(i, s)| (*s, i)).collect();
    let n_system = equations.len();
    // `fixed = true` start values, through aliases.
    let varies = &dae.varies;
    let dep = |s: Sym| varies[s.var.0 as usize];
    for (i, v) in model.variables.iter().enumerate() {
        if v.fixed != Some(true) || !v.is_unknown() {
            continue;
        }
        // On a discrete variable (Integer, Boolean, `discrete`, or assigned
        // by a `when`), `fixed = true` fixes `pre(v) = start`, which is how
        // the runtime starts every `pre` value; the variable itself follows
        // from its equation (specification §8.6).
        let discrete = v.is_discrete() || dae.held[i];
        if discrete {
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
        let value = match &dae.aliases[i] {
            None => pool.var(VarId(i as u32)),
            Some(_) => crate::structure::dae::alias_expr(pool, &dae.aliases, Sym::new(VarId(i as u32)), &dep),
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
        let res = crate::structure::dae::substitute_aliases(pool, &dae.aliases, res, &dep, &mut cache);
        equations.push((res, eq.origin.clone()));
    }
    let row = |pool: &ExprPool, e: ExprId| -> Vec<u32> {
        let mut r: Vec<u32> = pool.symbols(e).into_iter().filter_map(|s| index.get(&s).map(|i| *i as u32)).collect();
        r.sort_unstable();
        r.dedup();
        r
    };
    let mut inc = Incidence { n_vars: unknowns.len(), eq_vars: equations.iter().map(|(e, _)| row(pool, *e)).collect() };
    let mut m = maximum_matching(&inc);
    if m.size() < equations.len() {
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
            inc.eq_vars.retain(|_| {
                k += 1;
                keep[k - 1]
            });
            m = maximum_matching(&inc);
        }
    }
    if m.size() < equations.len() {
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
    let mut growing = GrowingMatching::new(inc, m);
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
    Ok((Initialization { unknowns, equations, added_start: added, stats }, n_system))
}

/// The initialization system over the integration's unknowns: the
/// reduced system's `equations`, from which the explicit elimination took
/// the observed unknowns with the equations that define them, then the
/// conditions of `init` (its equations after the first `system`) with the
/// observed unknowns substituted. The same system with fewer unknowns (the
/// 10,000-mass chain: 50,000 instead of 130,000): each observed unknown
/// left with its own equation, which gives it explicitly, so the rest
/// determine the same solution, and the runtime computes the observed
/// values from it as it does during the integration. The observed unknowns
/// whose coefficient is a parameter expression stay, each with its own
/// equation (`Eliminated::parametric`): a coefficient that is zero at run
/// time must be a singular equation the start names (E0502), not a value
/// that is not finite. The balance, the redundant conditions and the free
/// states were decided on the whole system, as the user wrote it.
pub(super) fn over_the_integration(
    pool: &mut ExprPool,
    (init, system): (Initialization, usize),
    equations: &[ReducedEquation],
    eliminated: &super::observed::Eliminated,
    (states, algebraic): (&[Sym], &[Sym]),
) -> Initialization {
    if eliminated.observed.is_empty() {
        return init;
    }
    let by: HashMap<Sym, ExprId> = eliminated.observed.iter().copied().collect();
    let kept: Vec<Sym> = eliminated.parametric.iter().map(|(x, _)| *x).collect();
    let unknowns = unknowns_of(states, algebraic, &kept);
    // Where the value of a kept observed unknown was substituted, the
    // unknown itself again (`(f_a + f_b)/m - der(v)` is `a - der(v)`), so
    // that a zero coefficient is its own equation's singularity, not a
    // value that is not finite in the equations that read it. Valid
    // anywhere: the unknown's equation gives it that value.
    let mut back: HashMap<crate::symbolic::Node, ExprId> = HashMap::default();
    for (x, _) in &eliminated.parametric {
        let value = pool.node(by[x]).clone();
        if !value.is_leaf() {
            back.insert(value, pool.sym(*x));
        }
    }
    let mut conditions = init.equations;
    let conditions = conditions.split_off(system);
    let mut out = Vec::with_capacity(equations.len() + eliminated.parametric.len() + conditions.len());
    for e in equations {
        out.push((pool.replace_subexpressions(e.residual, &back), e.origin.clone()));
    }
    let origin_of: HashMap<Sym, &Origin> =
        eliminated.observed.iter().map(|(x, _)| *x).zip(&eliminated.origins).collect();
    for (x, e) in &eliminated.parametric {
        out.push((pool.replace_subexpressions(*e, &back), origin_of[x].clone()));
    }
    for (e, origin) in conditions {
        let e = super::observed::substitute(pool, e, &by);
        out.push((pool.replace_subexpressions(e, &back), origin));
    }
    Initialization { unknowns, equations: out, ..init }
}

/// The initialization's unknowns, sorted: the states, their derivatives,
/// the algebraic unknowns and `more`.
fn unknowns_of(states: &[Sym], algebraic: &[Sym], more: &[Sym]) -> Vec<Sym> {
    let mut unknowns: Vec<Sym> = states.to_vec();
    unknowns.extend(states.iter().map(|s| s.der()));
    unknowns.extend(algebraic.iter().chain(more).copied());
    unknowns.sort();
    unknowns.dedup();
    unknowns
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
