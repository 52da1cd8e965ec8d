//! The symbolic DAE and alias elimination.
//!
//! In: a balanced [`FlatModel`]. Out: a [`Dae`] — residual equations
//! `0 = lhs - rhs` as [`ExprId`]s in an [`ExprPool`], with every trivial
//! equation from connection sets (`a = b`, `a = -b`, `a + b = 0`,
//! `a = constant or parameter expression`) removed and its variable
//! eliminated, and the aliases ([`Dae::aliases`]) saying how each eliminated variable is
//! computed, so that every user-visible name stays available.
//!
//! This stage must not change the solution of the system: it only removes
//! equations of the form `a = ±b` and `a = known` by substitution.

use crate::flatten::flat::{FlatEquation, FlatModel, Origin, StateSelect, VarId};
use crate::symbolic::{ExprId, ExprPool, Node, Sym};
use rustc_hash::FxHashMap as HashMap;

/// How an eliminated variable is computed.
#[derive(Clone, Debug, PartialEq)]
pub enum Alias {
    /// `var = sign * rep` (sign is ±1).
    Var { sign: f64, rep: VarId },
    /// `var = expr`, an expression of parameters, constants and time.
    Known(ExprId),
}

/// One residual equation `0 = residual`.
#[derive(Clone, Debug)]
pub struct DaeEquation {
    pub residual: ExprId,
    /// Where it came from in the flat model.
    pub origin: Origin,
    /// Index of the flat equation.
    pub flat_index: usize,
    /// How often it has been differentiated (0: as written).
    pub differentiated: u8,
}

/// The DAE after alias elimination.
pub struct Dae {
    pub pool: ExprPool,
    pub equations: Vec<DaeEquation>,
    /// For each flat variable: its alias, if it was eliminated.
    pub aliases: Vec<Option<Alias>>,
    /// For each flat variable: is it an unknown of the DAE (time-varying
    /// and not given from outside)?
    pub unknown: Vec<bool>,
    /// For each flat variable: does it vary in time (unknowns and inputs)?
    pub varies: Vec<bool>,
    /// For each flat variable: is it assigned by a `when`-equation (known
    /// to the continuous system, changed at events)?
    pub held: Vec<bool>,
    /// Equations that alias elimination found trivially satisfied and
    /// dropped (their flat indices).
    pub dropped: Vec<usize>,
}

impl Dae {
    /// Builds the residuals and eliminates aliases.
    pub fn from_flat(model: &FlatModel) -> Dae {
        Dae::from_equations(model, &model.equations)
    }

    /// [`Dae::from_flat`] of `model`'s variables with the equations `flat` (the
    /// model's, taken out of it by a caller that drops them early).
    pub fn from_equations(model: &FlatModel, flat: &[FlatEquation]) -> Dae {
        // Variables assigned by `when`-equations are known between events
        // (held at their last value, derivative zero): not unknowns here.
        let held = model.when_assigned();
        let unknown: Vec<bool> = model.variables.iter().zip(&held).map(|(v, h)| v.is_unknown() && !h).collect();
        let varies: Vec<bool> =
            model.variables.iter().zip(&held).map(|(v, h)| (v.is_unknown() || v.external_input) && !h).collect();
        let mut pool = ExprPool::new();
        pool.functions = model.functions.clone();
        let dep = |s: Sym| varies[s.var.0 as usize];
        let mut residuals = Vec::with_capacity(flat.len());
        for eq in flat {
            let l = pool.from_flat(&eq.lhs, &dep);
            let r = pool.from_flat(&eq.rhs, &dep);
            residuals.push(pool.sub(l, r));
        }
        let priority = |v: VarId| -> (StateSelect, bool, bool, usize, std::cmp::Reverse<u32>) {
            let fv = model.var(v);
            (
                fv.state_select,
                fv.fixed == Some(true),
                !fv.flow,
                usize::MAX - fv.name.matches('.').count(),
                std::cmp::Reverse(v.0),
            )
        };
        let differentiated = differentiated_vars(&pool, &residuals, model.variables.len());
        let rank = |v: VarId| {
            let (ss, fixed, not_flow, shallow, first) = priority(v);
            (ss, differentiated[v.0 as usize], fixed, not_flow, shallow, first)
        };
        let mut sets = SignedSets::new(model.variables.len());
        let mut known: HashMap<u32, ExprId> = HashMap::default();
        let mut kept = Vec::new();
        let mut dropped = Vec::new();
        for (i, &r) in residuals.iter().enumerate() {
            match alias_form(&mut pool, r, &unknown, &varies, &held) {
                Some(Form::Pair { a, b, k }) => {
                    let ((ra, sa), (rb, sb)) = (sets.find(a.0), sets.find(b.0));
                    // a = k*b, a = sa*ra, b = sb*rb  ⇒  ra = k*sa*sb*rb.
                    let rel = k * sa * sb;
                    if ra == rb {
                        // Already implied (or contradicting): keep it for the
                        // structural analysis to judge.
                        kept.push(i);
                        continue;
                    }
                    let (ka, kb) = (known.get(&ra).copied(), known.get(&rb).copied());
                    if ka.is_some() && kb.is_some() {
                        kept.push(i);
                        continue;
                    }
                    let keep_a = rank(VarId(ra)) >= rank(VarId(rb));
                    let (winner, loser) = if keep_a { (ra, rb) } else { (rb, ra) };
                    sets.join(loser, winner, rel);
                    // A known value moves to the new root: loser = rel*winner.
                    if let Some(kv) = known.remove(&loser) {
                        let c = pool.constant(rel);
                        let w = pool.mul(c, kv);
                        known.insert(winner, w);
                    }
                }
                Some(Form::Known { a, value }) => {
                    let (ra, sa) = sets.find(a.0);
                    if known.contains_key(&ra) {
                        kept.push(i);
                        continue;
                    }
                    // a = value and a = sa*ra  ⇒  ra = sa*value.
                    let c = pool.constant(sa);
                    let v = pool.mul(c, value);
                    known.insert(ra, v);
                }
                None => kept.push(i),
            }
        }
        // How each eliminated variable is computed.
        let mut aliases: Vec<Option<Alias>> = vec![None; model.variables.len()];
        for v in 0..model.variables.len() as u32 {
            if !unknown[v as usize] {
                continue;
            }
            let (root, sign) = sets.find(v);
            if let Some(&k) = known.get(&root) {
                let c = pool.constant(sign);
                let val = pool.mul(c, k);
                aliases[v as usize] = Some(Alias::Known(val));
            } else if root != v {
                aliases[v as usize] = Some(Alias::Var { sign, rep: VarId(root) });
            }
        }
        // Substitute into the remaining equations (derivatives included).
        let dep2 = |s: Sym| varies[s.var.0 as usize];
        let mut equations = Vec::with_capacity(kept.len());
        let mut cache: HashMap<Sym, ExprId> = HashMap::default();
        for i in kept {
            let r = substitute_aliases(&mut pool, &aliases, residuals[i], &dep2, &mut cache);
            if pool.as_const(r) == Some(0.0) {
                dropped.push(i);
                continue;
            }
            equations.push(DaeEquation {
                residual: r,
                origin: flat[i].origin.clone(),
                flat_index: i,
                differentiated: 0,
            });
        }
        Dae { pool, equations, aliases, unknown, varies, held, dropped }
    }

    /// The unknowns that remain in the equations (not eliminated).
    pub fn remaining_unknowns(&self) -> Vec<VarId> {
        (0..self.unknown.len() as u32)
            .filter(|v| self.unknown[*v as usize] && self.aliases[*v as usize].is_none())
            .map(VarId)
            .collect()
    }
}

/// `e` with every eliminated variable (and its derivatives) replaced by
/// what it is an alias of; `cache` keeps replacements across calls.
pub fn substitute_aliases(
    pool: &mut ExprPool,
    aliases: &[Option<Alias>],
    e: ExprId,
    dep: &dyn crate::symbolic::TimeDependence,
    cache: &mut HashMap<Sym, ExprId>,
) -> ExprId {
    let mut map: Vec<(Sym, ExprId)> = Vec::new();
    for s in pool.symbols(e) {
        if aliases[s.var.0 as usize].is_none() {
            continue;
        }
        let rep = match cache.get(&s) {
            Some(r) => *r,
            None => {
                let r = alias_expr(pool, aliases, s, dep);
                cache.insert(s, r);
                r
            }
        };
        map.push((s, rep));
    }
    pool.substitute_all(e, &map)
}

/// The replacement of symbol `s` (an eliminated variable or a derivative
/// of one).
pub fn alias_expr(
    pool: &mut ExprPool,
    aliases: &[Option<Alias>],
    s: Sym,
    dep: &dyn crate::symbolic::TimeDependence,
) -> ExprId {
    match aliases[s.var.0 as usize].clone().expect("eliminated variable") {
        Alias::Var { sign, rep } => {
            let r = pool.sym(Sym { var: rep, order: s.order });
            let c = pool.constant(sign);
            pool.mul(c, r)
        }
        Alias::Known(e) => {
            let mut d = e;
            for _ in 0..s.order {
                d = pool.time_derivative(d, dep);
            }
            d
        }
    }
}

/// Variables that appear differentiated in some residual.
fn differentiated_vars(pool: &ExprPool, residuals: &[ExprId], n: usize) -> Vec<bool> {
    let mut out = vec![false; n];
    for &r in residuals {
        for s in pool.symbols(r) {
            if s.order > 0 {
                out[s.var.0 as usize] = true;
            }
        }
    }
    out
}

enum Form {
    /// `a = k*b`, k = ±1.
    Pair { a: VarId, b: VarId, k: f64 },
    /// `a = value`, value free of unknowns.
    Known { a: VarId, value: ExprId },
}

/// Recognizes `0 = ±a ± b` and `0 = ±a + known` over undifferentiated
/// unknowns, exactly: by the residual's derivatives, not by its shape.
fn alias_form(pool: &mut ExprPool, r: ExprId, unknown: &[bool], varies: &[bool], held: &[bool]) -> Option<Form> {
    let syms = pool.symbols(r);
    let unk: Vec<Sym> = syms.iter().copied().filter(|s| unknown[s.var.0 as usize]).collect();
    if unk.iter().any(|s| s.order > 0) || unk.is_empty() || unk.len() > 2 {
        return None;
    }
    // Cheap shape filter before differentiating: sums, negations, symbols.
    if !matches!(pool.node(r), Node::Add(..) | Node::Neg(_) | Node::Sym(_)) {
        return None;
    }
    let unit = |pool: &ExprPool, e: ExprId| pool.as_const(e).filter(|c| *c == 1.0 || *c == -1.0);
    let ca = pool.diff(r, unk[0]);
    let ca = unit(pool, ca)?;
    if unk.len() == 2 {
        let cb = pool.diff(r, unk[1]);
        let cb = unit(pool, cb)?;
        let zero = pool.constant(0.0);
        let r0 = pool.substitute_all(r, &[(unk[0], zero), (unk[1], zero)]);
        if pool.as_const(r0) != Some(0.0) {
            return None;
        }
        // ca*a + cb*b = 0  ⇒  a = -(cb/ca)*b.
        return Some(Form::Pair { a: unk[0].var, b: unk[1].var, k: -cb / ca });
    }
    let zero = pool.constant(0.0);
    let rest = pool.substitute(r, unk[0], zero);
    // Only constants and parameters: an explicit function of time or of an
    // input stays an equation (it may switch at events).
    // Nor of a value that changes at events (`pre(...)`, a variable a
    // `when`-equation assigns).
    if pool.contains_time(rest)
        || pool.contains_initial(rest)
        || pool.contains_pre(rest)
        || pool.symbols(rest).iter().any(|s| varies[s.var.0 as usize] || held[s.var.0 as usize])
    {
        return None;
    }
    // ca*a + rest = 0  ⇒  a = -rest/ca.
    let c = pool.constant(-1.0 / ca);
    let value = pool.mul(c, rest);
    Some(Form::Known { a: unk[0].var, value })
}

/// Union-find where each element is `sign * root`.
struct SignedSets {
    parent: Vec<u32>,
    sign: Vec<f64>,
}

impl SignedSets {
    fn new(n: usize) -> SignedSets {
        SignedSets { parent: (0..n as u32).collect(), sign: vec![1.0; n] }
    }
    /// (root, s) with x = s * root.
    fn find(&mut self, x: u32) -> (u32, f64) {
        let mut path = Vec::new();
        let mut cur = x;
        while self.parent[cur as usize] != cur {
            path.push(cur);
            cur = self.parent[cur as usize];
        }
        let root = cur;
        // Compress: each node on the path points at the root directly.
        let mut acc = 1.0;
        for &n in path.iter().rev() {
            acc *= self.sign[n as usize];
            self.sign[n as usize] = acc;
            self.parent[n as usize] = root;
        }
        (root, if x == root { 1.0 } else { self.sign[x as usize] })
    }
    /// Makes root `loser` = `rel` * root `winner`.
    fn join(&mut self, loser: u32, winner: u32, rel: f64) {
        self.parent[loser as usize] = winner;
        self.sign[loser as usize] = rel;
    }
}
