//! Flattening, overdetermined connectors (specification 9.4): the virtual
//! connection graph of `Connections.root`, `potentialRoot` and `branch`,
//! its roots and spanning tree, and the answers of `Connections.isRoot`
//! and `Connections.rooted` that if-equations depend on.
//!
//! In: the `Connections.*` statements met while flattening equations and
//! the recorded `connect`s (through the [`Flattener`] context); the
//! if-equations whose conditions ask the graph, deferred until it is
//! known. Out: a [`GraphAnswers`] in the evaluator, then the deferred
//! equations flattened; for a connection that closes a loop of the graph,
//! the `equalityConstraint` equations of the overdetermined type instead
//! of the equality of all its elements (whose leaf pairs
//! `connection_equations` then skips). Must not: equate the elements of
//! a connection left out of the spanning tree, or answer `isRoot` and
//! `rooted` before the graph is complete.

use super::flat::OriginKind;
use super::Flattener;
use crate::diagnostic::{Diagnostic, Span};
use crate::instantiate::eval::{asks_graph, GraphAnswers, Target};
use crate::instantiate::{InstId, InstKind};
use crate::syntax::ast::{ClassKind, Equation, Expr, ExprKind};
use std::collections::{HashMap, HashSet, VecDeque};

/// What the flattener has met of the graph so far.
#[derive(Default)]
pub(super) struct Graph {
    roots: Vec<(InstId, Span)>,
    /// `Connections.potentialRoot(a, priority)`: lower priorities first.
    potential: Vec<(InstId, i64, Span)>,
    branches: Vec<(InstId, InstId, Span)>,
}

/// An if-equation whose condition asks the graph, flattened once the
/// graph is known.
pub(super) struct Deferred<'a> {
    eq: &'a Equation,
    scope: InstId,
    lexical: crate::instantiate::classes::ClassId,
    origin: OriginKind,
    env: Vec<(&'a str, i64)>,
    initial: bool,
}

/// Does `e` call `Connections.isRoot` or `Connections.rooted`?
fn mentions_graph(e: &Expr) -> bool {
    match &e.kind {
        ExprKind::Call { func, args, named } => {
            asks_graph(&func.dotted())
                || args.iter().any(mentions_graph)
                || named.iter().any(|(_, x)| mentions_graph(x))
        }
        ExprKind::Unary { operand, .. } => mentions_graph(operand),
        ExprKind::Binary { lhs, rhs, .. } => mentions_graph(lhs) || mentions_graph(rhs),
        ExprKind::If { branches, otherwise } => {
            branches.iter().any(|(c, v)| mentions_graph(c) || mentions_graph(v)) || mentions_graph(otherwise)
        }
        ExprKind::Array(items) => items.iter().any(mentions_graph),
        _ => false,
    }
}

impl<'t, 'a, 'c> Flattener<'t, 'a, 'c> {
    /// Defers an if-equation whose conditions ask the graph while it is
    /// not yet known; true when deferred.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn defer_if_graph(
        &mut self,
        eq: &'a Equation,
        mut conditions: impl Iterator<Item = &'a Expr>,
        scope: InstId,
        lexical: crate::instantiate::classes::ClassId,
        origin: &OriginKind,
        env: &[(&'a str, i64)],
        initial: bool,
    ) -> bool {
        if self.eval.graph.is_some() || !conditions.any(mentions_graph) {
            return false;
        }
        self.deferred.push(Deferred { eq, scope, lexical, origin: origin.clone(), env: env.to_vec(), initial });
        true
    }

    /// `Connections.root(a)`, `potentialRoot(a, priority)` and
    /// `branch(a, b)` as equations: recorded for the graph. False when
    /// `call` is none of them.
    pub(super) fn connections_statement(&mut self, call: &'a Expr, scope: InstId, env: &[(&'a str, i64)]) -> bool {
        let ExprKind::Call { func, args, named } = &call.kind else { return false };
        let name = func.dotted();
        let want = match name.as_str() {
            "Connections.root" => 1..=1,
            "Connections.potentialRoot" => 1..=2,
            "Connections.branch" => 2..=2,
            _ => return false,
        };
        if self.eval.graph.is_some() {
            self.diags.push(
                Diagnostic::error(
                    "E0310",
                    format!("`{name}` inside an if-equation that asks the connection graph is not supported yet"),
                )
                .at(call.span, "here"),
            );
            return true;
        }
        let mut priority_arg = args.get(1);
        for (n, x) in named {
            if name == "Connections.potentialRoot" && n.name == "priority" && priority_arg.is_none() {
                priority_arg = Some(x);
            } else {
                self.diags.push(
                    Diagnostic::error("E0306", format!("`{name}` has no argument `{}`", n.name))
                        .at(n.span, "unknown argument"),
                );
                return true;
            }
        }
        let count =
            args.len() + usize::from(name == "Connections.potentialRoot" && priority_arg.is_some() && args.len() < 2);
        if !want.contains(&count) {
            self.diags.push(
                Diagnostic::error("E0306", format!("`{name}` takes {} argument(s)", want.end()))
                    .at(call.span, "wrong number of arguments"),
            );
            return true;
        }
        let mut nodes = Vec::with_capacity(2);
        for a in args.iter().take(if name == "Connections.potentialRoot" { 1 } else { 2 }) {
            match self.graph_node(a, scope, env) {
                Some(n) => nodes.push(n),
                None => return true,
            }
        }
        match name.as_str() {
            "Connections.root" => self.graph.roots.push((nodes[0], call.span)),
            "Connections.potentialRoot" => {
                let priority = match priority_arg {
                    None => 0,
                    Some(p) => match self.eval.eval(self.tree.ctx(self.classes), p, scope, env) {
                        Ok(crate::value::Value::Int(k)) => k,
                        Ok(_) | Err(_) => {
                            self.diags.push(
                                Diagnostic::error("E0306", "the priority of `Connections.potentialRoot` must be an Integer parameter expression")
                                    .at(p.span, "not an Integer parameter"),
                            );
                            return true;
                        }
                    },
                };
                self.graph.potential.push((nodes[0], priority, call.span));
            }
            _ => self.graph.branches.push((nodes[0], nodes[1], call.span)),
        }
        true
    }

    /// The instance an argument of a `Connections` operator names.
    fn graph_node(&mut self, a: &'a Expr, scope: InstId, env: &[(&'a str, i64)]) -> Option<InstId> {
        let ExprKind::Ref(cref) = &a.kind else {
            self.diags.push(
                Diagnostic::error("E0306", "the arguments of `Connections` operators are component references")
                    .at(a.span, "not a component reference"),
            );
            return None;
        };
        match self.eval.resolve(self.tree.ctx(self.classes), cref, scope, env) {
            Ok(Target::Node(id)) => Some(id),
            Ok(_) => {
                self.diags.push(
                    Diagnostic::error("E0306", "the arguments of `Connections` operators are components")
                        .at(a.span, "not a component"),
                );
                None
            }
            Err(e) => {
                self.report(e);
                None
            }
        }
    }

    /// Is `id` an instance of an overdetermined type (a record with an
    /// `equalityConstraint` function)?
    fn overdetermined(&self, id: InstId) -> bool {
        match self.tree.node(id).kind {
            InstKind::Model { class, .. } => {
                self.classes.def(class).kind == ClassKind::Record
                    && self.classes.member_class(class, "equalityConstraint").is_some()
            }
            _ => false,
        }
    }

    /// The pairs of overdetermined instances a connection of `a` and `b`
    /// joins: those at the same place in both connectors.
    fn overdetermined_pairs(&self, a: InstId, b: InstId, out: &mut Vec<(InstId, InstId)>) {
        if self.overdetermined(a) && self.overdetermined(b) {
            out.push((a, b));
            return;
        }
        let (na, nb) = (self.tree.node(a), self.tree.node(b));
        for &ca in &na.children {
            let name = &self.tree.node(ca).name;
            if let Some(&cb) = nb.children.iter().find(|&&cb| self.tree.node(cb).name == *name) {
                self.overdetermined_pairs(ca, cb, out);
            }
        }
    }

    /// Builds the graph's spanning tree and roots (specification 9.4.2),
    /// hands the answers to the evaluator, then flattens the deferred
    /// if-equations.
    pub(super) fn finish_graph(&mut self) {
        let graph = std::mem::take(&mut self.graph);
        let mut connections = Vec::new();
        for k in 0..self.connects.len() {
            let (a, b, span) = (self.connects[k].a, self.connects[k].b, self.connects[k].span);
            let mut pairs = Vec::new();
            self.overdetermined_pairs(a, b, &mut pairs);
            connections.extend(pairs.into_iter().map(|(x, y)| (x, y, span)));
        }
        if graph.roots.is_empty() && graph.potential.is_empty() && graph.branches.is_empty() && connections.is_empty() {
            self.eval.graph = Some(GraphAnswers::default());
            self.flatten_deferred();
            return;
        }
        // Nodes, numbered in the order met.
        let mut index: HashMap<InstId, usize> = HashMap::new();
        let mut nodes: Vec<InstId> = Vec::new();
        let mut node = |id: InstId, index: &mut HashMap<InstId, usize>| -> usize {
            *index.entry(id).or_insert_with(|| {
                nodes.push(id);
                nodes.len() - 1
            })
        };
        let roots: Vec<(usize, Span)> = graph.roots.iter().map(|&(r, s)| (node(r, &mut index), s)).collect();
        let mut potential: Vec<(usize, i64, Span)> =
            graph.potential.iter().map(|&(r, p, s)| (node(r, &mut index), p, s)).collect();
        let branches: Vec<(usize, usize, Span)> =
            graph.branches.iter().map(|&(a, b, s)| (node(a, &mut index), node(b, &mut index), s)).collect();
        let conns: Vec<(usize, usize, Span)> =
            connections.iter().map(|&(a, b, s)| (node(a, &mut index), node(b, &mut index), s)).collect();
        let n = nodes.len();
        // The spanning tree: every branch (required), then connections
        // while they join different parts.
        let mut uf = petgraph::unionfind::UnionFind::<u32>::new(n);
        let mut adjacent: Vec<Vec<usize>> = vec![Vec::new(); n];
        for &(a, b, span) in &branches {
            if uf.find(a as u32) == uf.find(b as u32) {
                self.diags.push(
                    Diagnostic::error("E0306", "the `Connections.branch` statements form a loop")
                        .at(span, "this branch closes it")
                        .hint("branches of the virtual connection graph must form a tree (specification 9.4)"),
                );
                continue;
            }
            uf.union(a as u32, b as u32);
            adjacent[a].push(b);
            adjacent[b].push(a);
        }
        for &(a, b, span) in &conns {
            if uf.find(a as u32) == uf.find(b as u32) {
                // Closes a loop: instead of equating every element, the
                // type's `equalityConstraint` residues are zero.
                self.break_connection(nodes[a], nodes[b], span);
                continue;
            }
            uf.union(a as u32, b as u32);
            adjacent[a].push(b);
            adjacent[b].push(a);
        }
        // One root per connected part: its definite root, else the
        // potential root of lowest priority (the first of equal ones).
        potential.sort_by_key(|&(_, p, _)| p);
        let mut chosen: HashMap<u32, (usize, Span)> = HashMap::new();
        for &(r, span) in &roots {
            let part = uf.find(r as u32);
            if let Some(&(other, other_span)) = chosen.get(&part) {
                self.diags.push(
                    Diagnostic::error(
                        "E0306",
                        format!(
                            "two definite roots in one connected part of the connection graph: `{}` and `{}`",
                            self.tree.path(nodes[other]),
                            self.tree.path(nodes[r])
                        ),
                    )
                    .at(span, "second root")
                    .also(other_span, "first root"),
                );
                continue;
            }
            chosen.insert(part, (r, span));
        }
        for &(r, _, span) in &potential {
            chosen.entry(uf.find(r as u32)).or_insert((r, span));
        }
        let mut answers = GraphAnswers::default();
        let mut queue = VecDeque::new();
        for &(r, _) in chosen.values() {
            answers.roots.insert(nodes[r]);
            answers.depth.insert(nodes[r], 0);
            queue.push_back(r);
        }
        while let Some(k) = queue.pop_front() {
            let d = answers.depth[&nodes[k]];
            for &m in &adjacent[k] {
                if let std::collections::hash_map::Entry::Vacant(e) = answers.depth.entry(nodes[m]) {
                    e.insert(d + 1);
                    queue.push_back(m);
                }
            }
        }
        for &(a, b, _) in &branches {
            for (x, y) in [(a, b), (b, a)] {
                answers.partner.entry(nodes[x]).and_modify(|p| *p = None).or_insert(Some(nodes[y]));
            }
        }
        // A part without a root has nothing to fix its orientation.
        let mut reported = HashSet::new();
        for (k, node) in nodes.iter().enumerate() {
            if !answers.depth.contains_key(node) && reported.insert(uf.find(k as u32)) {
                self.diags.push(
                    Diagnostic::error(
                        "E0306",
                        format!("no root in the connection graph part of `{}`", self.tree.path(*node)),
                    )
                    .at(self.tree.node(*node).span, "declared here")
                    .hint("some component must call `Connections.root` or `Connections.potentialRoot` on it (MultiBody: a `world` or a body)"),
                );
            }
        }
        self.eval.graph = Some(answers);
        self.flatten_deferred();
    }

    /// A connection of overdetermined records `a` and `b` left out of the
    /// spanning tree: their elements are not equated
    /// (`connection_equations` skips them); `0 = equalityConstraint(a,
    /// b)` is an equation per residue instead (specification 9.4.2).
    fn break_connection(&mut self, a: InstId, b: InstId, span: Span) {
        let (mut la, mut lb) = (Vec::new(), Vec::new());
        self.leaf_ids(a, &mut la);
        self.leaf_ids(b, &mut lb);
        self.broken.extend(la.into_iter().zip(lb));
        let InstKind::Model { class, .. } = self.tree.node(a).kind else { return };
        let Some(constraint) = self.classes.member_class(class, "equalityConstraint") else { return };
        let residues = (|| -> super::R<super::Lowered> {
            let id = self.eval.function(self.tree.ctx(self.classes), constraint)?;
            let args = vec![Some(self.node_expr(a, span)?), Some(self.node_expr(b, span)?)];
            super::calls::call_function(&self.eval.functions, id, args, span)
        })();
        match residues {
            Ok(r) => {
                let zero = super::lower::map1(r.clone(), &mut |_| super::flat::FExpr::Const(0.0));
                let members: std::sync::Arc<[String]> = vec![self.tree.path(a), self.tree.path(b)].into();
                let origin = super::flat::Origin { kind: OriginKind::Connection { members }, span };
                self.push_equations(zero, r, origin, span, false);
            }
            Err(e) => self.report(e),
        }
    }

    fn flatten_deferred(&mut self) {
        let deferred = std::mem::take(&mut self.deferred);
        for mut d in deferred {
            self.equation(d.eq, d.scope, d.lexical, &d.origin, &mut d.env, d.initial);
        }
    }
}
