//! Flattening, connections: `connect` statements resolved and checked, and
//! the connection-set equations built from them.
//!
//! In: the recorded connects (through the [`Flattener`] context). Out:
//! equations over union-find sets of potentials (all equal) and of
//! (flow, inside/outside) elements (inside flows +, outside −, sum zero);
//! an inside flow connected to nothing is set to zero. Grouping is by
//! sorting, so the output is deterministic and `O(n log n)`. Must not:
//! depend on iteration over a hash map, or on which element a union-find
//! makes its representative.

use super::flat::*;
use super::{Connect, Flattener};
use crate::diagnostic::{Diagnostic, Span};
use crate::instantiate::classes::Builtin;
use crate::instantiate::eval::{EvalError, Target};
use crate::instantiate::{InstId, InstKind};
use crate::syntax::ast::{self, ComponentRef};
use crate::value::Value;
use petgraph::unionfind::UnionFind;
use std::collections::HashMap;
use std::sync::Arc;

impl<'t, 'a, 'c> Flattener<'t, 'a, 'c> {
    /// The pairs a `connect(a, b)` joins: itself, or element by element
    /// when a side passes through an array of components (`force.y` with
    /// `force[3]`: `force[1].y`, …), the other side then an array of as
    /// many or expanded the same way. `None` (reported) when the sizes
    /// differ.
    fn connect_pairs(
        &mut self,
        a: &ComponentRef,
        b: &ComponentRef,
        scope: InstId,
        span: Span,
    ) -> Option<Vec<(ComponentRef, ComponentRef)>> {
        use crate::instantiate::eval::{array_members, indexed_ref};
        let (ea, eb) = (array_members(&self.tree.nodes, a, scope), array_members(&self.tree.nodes, b, scope));
        if ea.is_none() && eb.is_none() {
            return Some(vec![(a.clone(), b.clone())]);
        }
        let n = ea.as_ref().or(eb.as_ref()).map_or(0, |v| v.len());
        let side = |e: Option<Vec<ComponentRef>>, c: &ComponentRef| {
            e.unwrap_or_else(|| (1..=n).map(|i| indexed_ref(c, i)).collect())
        };
        let (la, lb) = (side(ea, a), side(eb, b));
        if la.len() != lb.len() {
            self.diags.push(
                Diagnostic::error("E0302", format!("cannot connect {} connectors to {}", la.len(), lb.len()))
                    .at(span, "the sides differ in size"),
            );
            return None;
        }
        Some(la.into_iter().zip(lb).collect())
    }

    /// Counts, for `cardinality(c)`, the `connect`s that name each
    /// connector, before the equations are flattened: `for` loops are
    /// unrolled and `if`-equations with parameter conditions decided; where
    /// a condition cannot be decided (it reads `cardinality` itself, or a
    /// variable), every branch is counted. Errors are reported here (the
    /// evaluator remembers a failed parameter, so the second pass would
    /// not say it again; repeats are dropped at the end).
    pub(super) fn count_connections(&mut self) {
        let mut counts: HashMap<InstId, i64> = HashMap::new();
        self.eval.counting_connections = true;
        for (i, node) in self.tree.nodes.iter().enumerate() {
            let InstKind::Model { equations, .. } = &node.kind else { continue };
            let mut env = Vec::new();
            for (eq, lexical) in equations {
                let outer = self.eval.lexical.replace(*lexical);
                self.count_in(eq, InstId(i as u32), &mut env, &mut counts);
                self.eval.lexical = outer;
            }
        }
        self.eval.counting_connections = false;
        self.eval.cardinality = Some(counts);
    }

    fn count_in(
        &mut self,
        eq: &'a ast::Equation,
        scope: InstId,
        env: &mut Vec<(&'a str, i64)>,
        counts: &mut HashMap<InstId, i64>,
    ) {
        match &eq.kind {
            ast::EquationKind::Connect { a, b } => {
                if self.is_absent(a, scope) || self.is_absent(b, scope) {
                    return;
                }
                let Some(pairs) = self.connect_pairs(a, b, scope, eq.span) else { return };
                if pairs.len() > 1 {
                    let before = self.diags.len();
                    for (x, y) in &pairs {
                        for c in [x, y] {
                            if let Ok(Target::Node(n)) = self.eval.resolve(self.tree.ctx(self.classes), c, scope, env) {
                                let mut stack = vec![n];
                                while let Some(x) = stack.pop() {
                                    *counts.entry(x).or_insert(0) += 1;
                                    if matches!(self.tree.node(x).kind, InstKind::Array { .. }) {
                                        stack.extend(self.tree.node(x).children.iter().copied());
                                    }
                                }
                            }
                        }
                    }
                    // Errors are reported when the connects are recorded.
                    self.diags.truncate(before);
                    return;
                }
                for c in [a, b] {
                    let n = match self.eval.resolve(self.tree.ctx(self.classes), c, scope, env) {
                        Ok(Target::Node(n)) => n,
                        Ok(_) => continue,
                        Err(e) => {
                            self.report(e);
                            continue;
                        }
                    };
                    {
                        let mut stack = vec![n];
                        while let Some(x) = stack.pop() {
                            *counts.entry(x).or_insert(0) += 1;
                            if matches!(self.tree.node(x).kind, InstKind::Array { .. }) {
                                stack.extend(self.tree.node(x).children.iter().copied());
                            }
                        }
                    }
                }
            }
            ast::EquationKind::For { indices, body } => self.count_in_for(indices, body, scope, env, counts),
            ast::EquationKind::If { branches, otherwise } => {
                for (k, (cond, eqs)) in branches.iter().enumerate() {
                    match self.eval.eval(self.tree.ctx(self.classes), cond, scope, env) {
                        Ok(Value::Bool(true)) => {
                            for e in eqs {
                                self.count_in(e, scope, env, counts);
                            }
                            return;
                        }
                        Ok(Value::Bool(false)) => {}
                        Err(EvalError::Diag(d)) => {
                            self.report(EvalError::Diag(d));
                            return;
                        }
                        _ => {
                            for e in branches[k..].iter().flat_map(|(_, eqs)| eqs).chain(otherwise) {
                                self.count_in(e, scope, env, counts);
                            }
                            return;
                        }
                    }
                }
                for e in otherwise {
                    self.count_in(e, scope, env, counts);
                }
            }
            _ => {}
        }
    }

    fn count_in_for(
        &mut self,
        indices: &'a [(ast::Ident, Option<ast::Expr>)],
        body: &'a [ast::Equation],
        scope: InstId,
        env: &mut Vec<(&'a str, i64)>,
        counts: &mut HashMap<InstId, i64>,
    ) {
        let Some(((ident, Some(range)), rest)) = indices.split_first() else {
            if indices.is_empty() {
                for e in body {
                    self.count_in(e, scope, env, counts);
                }
            }
            return;
        };
        let values = match self.eval.eval(self.tree.ctx(self.classes), range, scope, env) {
            Ok(Value::Array(values)) => values,
            Err(EvalError::Diag(d)) => return self.report(EvalError::Diag(d)),
            _ => return,
        };
        for v in values {
            let Value::Int(i) = v else { return };
            env.push((ident.name.as_str(), i));
            self.count_in_for(rest, body, scope, env, counts);
            env.pop();
        }
    }

    /// Does `cref` name (something inside) a conditional component whose
    /// condition is false?
    fn is_absent(&self, cref: &ComponentRef, scope: InstId) -> bool {
        let mut node = scope;
        for part in &cref.parts {
            match crate::instantiate::child_by_name(&self.tree.nodes, node, &part.ident.name) {
                Some(c) => {
                    node = c;
                    // Inside an array, any element has the same members.
                    if !part.subscripts.is_empty() {
                        match self.tree.node(node).children.first() {
                            Some(first) if matches!(self.tree.node(node).kind, InstKind::Array { .. }) => node = *first,
                            _ => return false,
                        }
                    }
                }
                None => return self.tree.absent.contains(&(node, part.ident.name.clone())),
            }
        }
        false
    }

    pub(super) fn record_connect(
        &mut self,
        a: &ComponentRef,
        b: &ComponentRef,
        scope: InstId,
        env: &[(&'a str, i64)],
        span: Span,
    ) {
        if self.is_absent(a, scope) || self.is_absent(b, scope) {
            // A connection to a disabled conditional component is dropped.
            return;
        }
        let Some(pairs) = self.connect_pairs(a, b, scope, span) else { return };
        if pairs.len() > 1 {
            for (x, y) in &pairs {
                self.record_connect(x, y, scope, env, span);
            }
            return;
        }
        let ra = self.eval.resolve(self.tree.ctx(self.classes), a, scope, env);
        let rb = self.eval.resolve(self.tree.ctx(self.classes), b, scope, env);
        let (na, nb) = match (ra, rb) {
            (Ok(Target::Node(x)), Ok(Target::Node(y))) => (x, y),
            (ra, rb) => {
                for (r, c) in [(ra, a), (rb, b)] {
                    match r {
                        Err(e) => self.report(e),
                        Ok(Target::Node(_)) | Ok(Target::Unresolved) => {}
                        Ok(_) => self.diags.push(
                            Diagnostic::error("E0302", format!("`{}` is not a connector", cref_text(c)))
                                .at(c.span, "not a connector"),
                        ),
                    }
                }
                return;
            }
        };
        let outside = |cref: &ComponentRef, this: &Self| {
            crate::instantiate::child_by_name(&this.tree.nodes, scope, &cref.parts[0].ident.name)
                .is_some_and(|first| this.tree.node(first).connector)
        };
        let a_outside = outside(a, self);
        let b_outside = outside(b, self);
        for (n, c, other) in [(na, a, b), (nb, b, a)] {
            let node = self.tree.node(n);
            if matches!(node.kind, InstKind::Error) {
                return;
            }
            if !node.connector {
                let what = match &node.kind {
                    InstKind::Model { class, .. } => {
                        format!("a component of class `{}`", self.classes.full_name(*class))
                    }
                    InstKind::Scalar { ty, .. } => format!("a {} variable", ty.name()),
                    InstKind::Array { .. } => "an array of non-connectors".to_string(),
                    InstKind::Error | InstKind::Outer { .. } => String::new(),
                };
                let mut d = Diagnostic::error(
                    "E0302",
                    format!(
                        "cannot connect `{}` to `{}`: `{}` is not a connector but {what}",
                        cref_text(a),
                        cref_text(b),
                        self.tree.path(n)
                    ),
                )
                .at(c.span, "only connectors can be connected")
                .also(other.span, "the other side");
                let conns: Vec<String> = node
                    .children
                    .iter()
                    .filter(|ch| self.tree.node(**ch).connector)
                    .map(|ch| format!("`{}`", self.tree.path(*ch)))
                    .collect();
                if !conns.is_empty() {
                    d = d.hint(format!("connect one of its connectors: {}", conns.join(", ")));
                }
                self.diags.push(d);
                return;
            }
        }
        self.pair_connectors(na, nb, a_outside, b_outside, span);
    }

    /// Checks that two connectors have the same structure and records the
    /// connection (element-wise for arrays of connectors).
    fn pair_connectors(&mut self, na: InstId, nb: InstId, a_out: bool, b_out: bool, span: Span) {
        let (x, y) = (self.tree.node(na), self.tree.node(nb));
        let (x_path, y_path) = (self.tree.path(na), self.tree.path(nb));
        let shape_a = self.connector_shape(na);
        let shape_b = self.connector_shape(nb);
        if shape_a != shape_b {
            let describe = |s: &[(String, bool, Option<Builtin>)]| {
                s.iter()
                    .map(|(n, flow, ty)| match (n.is_empty(), ty) {
                        (true, Some(t)) => format!("a single {} signal", t.name()),
                        (true, None) => "nothing".to_string(),
                        (false, _) if *flow => format!("flow {n}"),
                        _ => n.clone(),
                    })
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            let ta = self.type_desc(na);
            let tb = self.type_desc(nb);
            let mut d = Diagnostic::error("E0301", format!("cannot connect `{x_path}` ({ta}) to `{y_path}` ({tb})"))
                .at(span, "incompatible connectors")
                .note(format!("`{x_path}` has: {}", describe(&shape_a)))
                .note(format!("`{y_path}` has: {}", describe(&shape_b)));
            if let (InstKind::Array { len: la, .. }, InstKind::Array { len: lb, .. }) = (&x.kind, &y.kind) {
                if la != lb {
                    d = Diagnostic::error(
                        "E0301",
                        format!("cannot connect arrays of different sizes: `{x_path}` has {la}, `{y_path}` has {lb}"),
                    )
                    .at(span, "size mismatch");
                }
            }
            if ta == tb {
                d = d.hint("the connectors have the same type but different array sizes or contents");
            } else {
                d = d
                    .hint("connect connectors of the same type, e.g. a translational flange to a translational flange");
            }
            self.diags.push(d);
            return;
        }
        self.connects.push(Connect { a: na, b: nb, a_outside: a_out, b_outside: b_out, span });
    }

    fn type_desc(&self, n: InstId) -> String {
        let node = self.tree.node(n);
        match &node.kind {
            InstKind::Model { class, .. } => self.classes.full_name(*class).to_string(),
            _ => node.decl.map(|d| d.type_name.dotted()).unwrap_or_else(|| "?".into()),
        }
    }

    /// Relative leaf names, flow prefixes and types of a connector.
    fn connector_shape(&self, n: InstId) -> Vec<(String, bool, Option<Builtin>)> {
        let mut out = Vec::new();
        self.leaves(n, String::new(), &mut |rel, id| {
            let node = self.tree.node(id);
            let ty = match &node.kind {
                InstKind::Scalar { ty, .. } => Some(*ty),
                _ => None,
            };
            out.push((rel, node.prefixes.flow, ty));
        });
        out
    }

    fn leaves(&self, n: InstId, rel: String, f: &mut dyn FnMut(String, InstId)) {
        let node = self.tree.node(n);
        match &node.kind {
            InstKind::Scalar { .. } | InstKind::Error => f(rel, n),
            InstKind::Outer { .. } => {}
            InstKind::Model { .. } | InstKind::Array { .. } => {
                for &c in &node.children {
                    let cn = &self.tree.node(c).name;
                    let r = match &node.kind {
                        // Array elements are named `x[i]`; keep only `[i]`.
                        InstKind::Array { .. } => {
                            let idx = cn.find('[').map_or(cn.as_str(), |i| &cn[i..]);
                            format!("{rel}{idx}")
                        }
                        _ if rel.is_empty() => cn.clone(),
                        _ => format!("{rel}.{cn}"),
                    };
                    self.leaves(c, r, f);
                }
            }
        }
    }

    /// The scalar leaves of a connector, in declaration order.
    pub(super) fn leaf_ids(&self, n: InstId, out: &mut Vec<InstId>) {
        let node = self.tree.node(n);
        match &node.kind {
            InstKind::Scalar { .. } | InstKind::Error => out.push(n),
            InstKind::Outer { .. } => {}
            InstKind::Model { .. } | InstKind::Array { .. } => {
                for &c in &node.children {
                    self.leaf_ids(c, out);
                }
            }
        }
    }

    /// Builds the connection-set equations from all recorded connects.
    pub(super) fn connection_equations(&mut self) {
        let nvars = self.model.variables.len();
        // Potentials: union-find over variables. Flows: over (variable,
        // inside/outside) pairs, element 2v is inside, 2v+1 outside.
        let mut pot = UnionFind::<u32>::new(nvars);
        let mut flow = UnionFind::<u32>::new(2 * nvars);
        let mut first_connect = vec![u32::MAX; 2 * nvars];
        let mut pot_first = vec![u32::MAX; nvars];
        // The connector through which each connected variable was reached.
        let mut owner: Vec<Option<InstId>> = vec![None; nvars];
        let connects = std::mem::take(&mut self.connects);
        let (mut la, mut lb) = (Vec::new(), Vec::new());
        for (k, c) in connects.iter().enumerate() {
            let k = k as u32;
            la.clear();
            lb.clear();
            self.leaf_ids(c.a, &mut la);
            self.leaf_ids(c.b, &mut lb);
            for (&ia, &ib) in la.iter().zip(&lb) {
                if self.broken.contains(&(ia, ib)) {
                    continue;
                }
                let (Some(va), Some(vb)) = (self.var_of[ia.0 as usize], self.var_of[ib.0 as usize]) else { continue };
                owner[va.0 as usize].get_or_insert(c.a);
                owner[vb.0 as usize].get_or_insert(c.b);
                if self.model.variables[va.0 as usize].flow {
                    let ea = 2 * va.0 as usize + c.a_outside as usize;
                    let eb = 2 * vb.0 as usize + c.b_outside as usize;
                    for e in [ea, eb] {
                        first_connect[e] = first_connect[e].min(k);
                    }
                    flow.union(ea as u32, eb as u32);
                } else {
                    for v in [va, vb] {
                        pot_first[v.0 as usize] = pot_first[v.0 as usize].min(k);
                    }
                    pot.union(va.0, vb.0);
                }
            }
        }
        let member_names = |this: &Self, vars: &mut dyn Iterator<Item = usize>| -> Arc<[String]> {
            let mut names: Vec<String> = Vec::new();
            for v in vars {
                let name = match owner[v] {
                    Some(n) => this.tree.path(n),
                    None => this.model.variables[v].name.rsplit_once('.').map_or(String::new(), |(c, _)| c.to_string()),
                };
                if names.last() != Some(&name) {
                    names.push(name);
                }
            }
            names.into()
        };
        let mut out: Vec<(u32, FlatEquation)> = Vec::new();

        // Potential sets: v0 = vk for each other member. Grouping by sorting
        // (set, variable) keeps this linear-logarithmic and deterministic.
        let (pot, flow) = (set_names(pot), set_names(flow));
        let mut members: Vec<(u32, u32)> =
            (0..nvars).filter(|v| pot_first[*v] != u32::MAX).map(|v| (pot[v], v as u32)).collect();
        members.sort_unstable();
        for group in members.chunk_by(|a, b| a.0 == b.0) {
            let k = group.iter().map(|(_, m)| pot_first[*m as usize]).min().unwrap_or(0);
            let names = member_names(self, &mut group.iter().map(|(_, m)| *m as usize));
            let origin = Origin { kind: OriginKind::Connection { members: names }, span: connects[k as usize].span };
            let first = VarId(group[0].1);
            for &(_, m) in &group[1..] {
                out.push((
                    k,
                    FlatEquation { lhs: FExpr::Var(first), rhs: FExpr::Var(VarId(m)), origin: origin.clone() },
                ));
            }
        }

        // Flow sets: inside flows count +, outside flows −. An inside flow
        // connected to nothing forms a set of its own and is set to zero.
        let mut elems: Vec<(u32, usize)> = Vec::new();
        for v in 0..nvars {
            if !(self.model.variables[v].flow && self.in_connector[v]) {
                continue;
            }
            for e in [2 * v, 2 * v + 1] {
                if e % 2 == 0 || first_connect[e] != u32::MAX {
                    elems.push((flow[e], e));
                }
            }
        }
        // Within a set: inside flows first, in declaration order.
        elems.sort_unstable_by_key(|(set, e)| (*set, e % 2, *e));
        let mut unconnected: Vec<FlatEquation> = Vec::new();
        for group in elems.chunk_by(|a, b| a.0 == b.0) {
            let k = group.iter().map(|(_, e)| first_connect[*e]).min().unwrap_or(u32::MAX);
            if k == u32::MAX {
                for &(_, e) in group {
                    let v = VarId((e / 2) as u32);
                    let span = self.model.variables[v.0 as usize].user_span;
                    unconnected.push(FlatEquation {
                        lhs: FExpr::Var(v),
                        rhs: FExpr::Const(0.0),
                        origin: Origin { kind: OriginKind::UnconnectedFlow { variable: v }, span },
                    });
                }
                continue;
            }
            let mut sum: Option<FExpr> = None;
            for &(_, e) in group {
                let term = FExpr::Var(VarId((e / 2) as u32));
                sum = Some(match (sum, e % 2 == 1) {
                    (None, false) => term,
                    (None, true) => FExpr::Neg(Box::new(term)),
                    (Some(s), false) => FExpr::binary(BinOp::Add, s, term),
                    (Some(s), true) => FExpr::binary(BinOp::Sub, s, term),
                });
            }
            let names = member_names(self, &mut group.iter().map(|(_, e)| e / 2));
            let origin = Origin { kind: OriginKind::Connection { members: names }, span: connects[k as usize].span };
            out.push((k, FlatEquation { lhs: sum.expect("non-empty set"), rhs: FExpr::Const(0.0), origin }));
        }
        // Deterministic order: by first connect, potentials before flows,
        // then by the equation's first variable (each key computed once:
        // `first_var` walks the equation; both sorts are stable).
        out.sort_by_cached_key(|(k, eq)| (*k, matches!(eq.rhs, FExpr::Const(_)), first_var(&eq.lhs)));
        // Exactly: grown by doubling, the equations' vector (the front end's
        // largest) was here twice its length, at the front end's memory
        // peak (the chain of 10,000 masses: 31 MB where 17 are used).
        self.model.equations.reserve_exact(out.len() + unconnected.len());
        self.model.equations.extend(out.into_iter().map(|(_, e)| e));
        unconnected.sort_by_cached_key(|e| first_var(&e.lhs));
        self.model.equations.extend(unconnected);
    }
}

/// A reference as written, with subscripts elided: `a.b[…].c`.
fn cref_text(c: &ComponentRef) -> String {
    let parts: Vec<String> = c
        .parts
        .iter()
        .map(|p| if p.subscripts.is_empty() { p.ident.name.clone() } else { format!("{}[…]", p.ident.name) })
        .collect();
    parts.join(".")
}

fn first_var(e: &FExpr) -> u32 {
    let mut first = u32::MAX;
    e.for_each_var(&mut |v| first = first.min(v.0));
    first
}

/// Each element's set, named by the set's smallest element: a key for
/// grouping that does not depend on which element the union-find made the
/// representative.
fn set_names(sets: UnionFind<u32>) -> Vec<u32> {
    let labels = sets.into_labeling();
    let mut smallest = vec![u32::MAX; labels.len()];
    for (e, &root) in labels.iter().enumerate() {
        let s = &mut smallest[root as usize];
        *s = (*s).min(e as u32);
    }
    labels.iter().map(|&root| smallest[root as usize]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A set's name is its smallest element, whichever element the
    /// union-find chose as representative and in whatever order the
    /// unions came.
    #[test]
    fn set_names_are_the_smallest_members() {
        let unions = [(5, 3), (3, 1), (4, 0), (1, 5)];
        for reversed in [false, true] {
            let mut sets = UnionFind::<u32>::new(7);
            let mut order = unions.to_vec();
            if reversed {
                order.reverse();
                order.iter_mut().for_each(|(a, b)| std::mem::swap(a, b));
            }
            for (a, b) in order {
                sets.union(a, b);
            }
            assert_eq!(set_names(sets), [0, 1, 2, 1, 0, 1, 6]);
        }
    }
}
