//! Flattening: the instance tree in, a [`FlatModel`] out — scalar variables
//! named by instance path, and scalar equations over them, each with its
//! origin. `for` loops are unrolled, `if`-equations with parameter
//! conditions resolved, array equations split into scalars, and `connect`
//! statements turned into connection-set equations (potentials equal, flows
//! summing to zero, unconnected flows zero).
//!
//! This stage must not reorder, solve or eliminate equations: the
//! structural stages do that and need every equation's origin.
//!
//! Files: `flat.rs` is the output IR and `balance.rs` the balance check.
//! The rest is one context, [`Flattener`], defined here and spread over
//! impl blocks by concern (as rust-analyzer's `hir-ty/src/infer/` spreads
//! its inference context): `variables.rs` (flat variables and their
//! attributes), `equations.rs` (equations, `for`, `if`, bindings),
//! `hybrid.rs` (`when`-equations, algorithm sections, event operators),
//! `lower.rs` (expressions), `calls.rs` (calls of Modelica functions:
//! evaluated, inlined, or kept as calls), `connect.rs` (connections and their sets) and
//! `experiment.rs` (the experiment annotation). On the finished model,
//! `algorithm.rs` lowers the algorithm sections to equations and
//! `relations.rs` makes relations on `floor`/`integer` continuous ones.

mod algorithm;
pub mod balance;
mod calls;
mod connect;
mod equations;
mod experiment;
pub mod flat;
mod hybrid;
#[cfg(test)]
mod hybrid_tests;
mod lower;
pub mod overdetermined;
#[cfg(test)]
mod overdetermined_tests;
mod relations;
mod samples;
mod variables;

use crate::diagnostic::{Diagnostic, Span};
use crate::instantiate::classes::Classes;
use crate::instantiate::eval::{EvalError, Evaluator};
use crate::instantiate::modification::ModItem;
use crate::instantiate::{InstId, InstKind, InstanceTree};
use flat::*;
use std::collections::HashMap;
use std::sync::Arc;

/// A lowered expression: a scalar, an array of lowered expressions, or a
/// record of them.
#[derive(Clone, Debug)]
enum Lowered {
    Scalar(FExpr),
    Array(Vec<Lowered>),
    Record(Box<LRecord>),
}

/// A record value in equations: its fields, lowered.
#[derive(Clone, Debug)]
struct LRecord {
    /// The record class's full name.
    class: String,
    fields: Vec<(String, Lowered)>,
}

/// A field's name and its values in two records.
type FieldPair = (String, Lowered, Lowered);

impl LRecord {
    /// The fields of two records paired by name (records are compatible when
    /// they have the same fields, specification 6.4), in `a`'s order.
    fn pair_with(self, b: LRecord, span: Span) -> R<(String, Vec<FieldPair>)> {
        let a = self;
        let mut b_fields = b.fields;
        let names = |fs: &[(String, Lowered)]| fs.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>().join(", ");
        let mismatch = |a_names: String, b_names: String| -> EvalError {
            Diagnostic::error("E0306", format!("the records `{}` and `{}` have different fields", a.class, b.class))
                .at(span, "incompatible records")
                .note(format!("fields of `{}`: {a_names}; of `{}`: {b_names}", a.class, b.class))
                .into()
        };
        if a.fields.len() != b_fields.len() {
            return Err(mismatch(names(&a.fields), names(&b_fields)));
        }
        let mut out = Vec::with_capacity(a.fields.len());
        for (n, x) in &a.fields {
            let Some(k) = b_fields.iter().position(|(m, _)| m == n) else {
                return Err(mismatch(names(&a.fields), names(&b_fields)));
            };
            let y = b_fields.swap_remove(k).1;
            out.push((n.clone(), x.clone(), y));
        }
        Ok((a.class, out))
    }
}

impl LRecord {
    fn field(&self, name: &str) -> Option<&Lowered> {
        self.fields.iter().find(|(n, _)| n == name).map(|(_, l)| l)
    }
}

type R<T> = Result<T, EvalError>;

/// A `connect` after name resolution.
struct Connect {
    a: InstId,
    b: InstId,
    a_outside: bool,
    b_outside: bool,
    span: Span,
}

pub struct Flattener<'t, 'a, 'c> {
    tree: &'t InstanceTree<'a>,
    /// The scalars' attribute modifiers, by node, taken out of the tree
    /// ([`InstanceTree::take_attributes`]); `fill_attributes` reads and
    /// frees them.
    attributes: Vec<Vec<ModItem<'a>>>,
    classes: &'c Classes<'a>,
    eval: Evaluator,
    var_of: Vec<Option<VarId>>,
    model: FlatModel,
    connects: Vec<Connect>,
    /// For each variable: is it a leaf of a connector?
    in_connector: Vec<bool>,
    /// Shared copies of repeated strings (units, doc strings, class names).
    strings: HashMap<String, Arc<str>>,
    diags: Vec<Diagnostic>,
    /// Inside a branch of a `when`-equation: its `reinit`s and
    /// `terminate`s so far.
    when_actions: Option<Vec<FlatStatement>>,
    /// The virtual connection graph of overdetermined connectors.
    graph: overdetermined::Graph,
    /// If-equations that ask the graph, flattened once it is known.
    deferred: Vec<overdetermined::Deferred<'a>>,
    /// Leaf pairs of connections that close a loop of the graph: not
    /// equated (their `equalityConstraint` is an equation instead).
    broken: std::collections::HashSet<(InstId, InstId)>,
    /// The enumeration parameters to list (`FlatModel::enumerations`).
    enumerations: Vec<InstId>,
}

/// Flattens an instance tree. Errors are appended to `diags`.
pub fn flatten<'a>(
    tree: &mut InstanceTree<'a>,
    classes: &Classes<'a>,
    eval: Evaluator,
    diags: &mut Vec<Diagnostic>,
) -> FlatModel {
    let root_def = classes.def(tree.root_class);
    let attributes = tree.take_attributes();
    let tree = &*tree;
    let mut f = Flattener {
        tree,
        attributes,
        classes,
        eval,
        var_of: vec![None; tree.nodes.len()],
        model: FlatModel {
            name: classes.full_name(tree.root_class).to_string(),
            doc: root_def.doc.clone(),
            ..FlatModel::default()
        },
        connects: Vec::new(),
        in_connector: Vec::new(),
        strings: HashMap::new(),
        diags: Vec::new(),
        when_actions: None,
        graph: Default::default(),
        deferred: Vec::new(),
        broken: Default::default(),
        enumerations: Vec::new(),
    };
    let scalars = tree.nodes.iter().filter(|n| matches!(n.kind, InstKind::Scalar { .. })).count();
    f.model.variables.reserve_exact(scalars);
    f.in_connector.reserve_exact(scalars);
    f.declare_vars(tree.root, false, None);
    // Counting the connections resolves every `connect` once more: only
    // for a model whose sources can call `cardinality` at all.
    if classes.some_source_contains("cardinality") {
        f.count_connections();
    }
    f.fill_attributes();
    f.equations_of(tree.root);
    f.algorithms();
    f.finish_graph();
    f.connection_equations();
    f.model.experiment = experiment::experiment(tree, classes, &mut f.diags);
    f.mark_structural();
    f.list_enumerations();
    algorithm::lower_algorithms(&mut f.model);
    samples::lower_samples(&mut f.model);
    relations::continuous_relations(&mut f.model);
    diags.append(&mut f.diags);
    diags.append(&mut f.eval.warnings);
    f.model.functions = std::mem::take(&mut f.eval.functions);
    f.model
}

/// `annotation(Evaluate = true)` on a declaration.
fn evaluate_annotation(decl: &crate::syntax::ast::Component) -> bool {
    decl.annotation.as_ref().is_some_and(|a| {
        a.args.iter().any(|arg| {
            arg.name.dotted() == "Evaluate"
                && matches!(
                    arg.modification.as_ref().and_then(|m| m.binding.as_ref()).map(|e| &e.kind),
                    Some(crate::syntax::ast::ExprKind::Bool(true))
                )
        })
    })
}

impl<'t, 'a, 'c> Flattener<'t, 'a, 'c> {
    /// Marks the parameters that shaped the model, and those their
    /// bindings depend on, as structural.
    /// So are parameters declared `final` or given a `final` value, and
    /// those annotated `Evaluate = true` (Modelica's request to fix them
    /// when translating).
    fn mark_structural(&mut self) {
        let mut stack: Vec<VarId> = self.eval.structural.iter().filter_map(|id| self.var_of[id.0 as usize]).collect();
        for (i, node) in self.tree.nodes.iter().enumerate() {
            let InstKind::Scalar { binding, .. } = &node.kind else { continue };
            if !matches!(node.prefixes.variability, crate::syntax::ast::Variability::Parameter) {
                continue;
            }
            let fixed_by_author = node.decl.is_some_and(|d| d.is_final || evaluate_annotation(d))
                || binding.as_ref().is_some_and(|b| b.is_final);
            if let (true, Some(v)) = (fixed_by_author, self.var_of[i]) {
                stack.push(v);
            }
        }
        let mut seen = vec![false; self.model.variables.len()];
        while let Some(v) = stack.pop() {
            if std::mem::replace(&mut seen[v.0 as usize], true) {
                continue;
            }
            let var = &mut self.model.variables[v.0 as usize];
            var.structural = true;
            if let Some(b) = &var.binding {
                b.for_each_var(&mut |d| stack.push(d));
            }
        }
    }

    fn intern(&mut self, s: &str) -> Arc<str> {
        if let Some(a) = self.strings.get(s) {
            return a.clone();
        }
        let a: Arc<str> = Arc::from(s);
        self.strings.insert(s.to_string(), a.clone());
        a
    }

    /// Reports an evaluation error. `NotParameter` reaching here means an
    /// expression that must be known at compile time depends on a variable.
    fn report(&mut self, e: EvalError) {
        match e {
            EvalError::Diag(d) if d.code == "E0310" => self.report_unsupported(d),
            EvalError::Diag(d) => self.diags.push(d),
            EvalError::NotParameter { name, span } => self.diags.push(
                Diagnostic::error("E0305", format!("this must be known at compile time, but `{name}` is a variable"))
                    .at(span, "varies in time")
                    .hint("array sizes, ranges and the arguments of `fill`, `zeros`, `ones` and `integer` may only use parameters"),
            ),
            EvalError::Silent => {}
            EvalError::External { function, span } => {
                self.report_unsupported(EvalError::external_needed(&function, span))
            }
        }
    }

    /// Reports an unsupported construct (E0310) once per place, however
    /// many instances or array elements meet it.
    fn report_unsupported(&mut self, d: Diagnostic) {
        let at = |d: &Diagnostic| d.labels.first().map(|l| l.span);
        if !self.diags.iter().any(|p| p.code == d.code && p.message == d.message && at(p) == at(&d)) {
            self.diags.push(d);
        }
    }
}
