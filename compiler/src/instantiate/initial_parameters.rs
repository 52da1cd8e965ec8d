//! Parameters computed by initial equations (`parameter Real c[n](each
//! fixed = false)` with `initial equation c = f(order);`, MSL's filters):
//! when the initial equation gives the parameter explicitly from other
//! parameters, that equation is the parameter's binding.
//!
//! In: the instance tree after elaboration (its initial equations and
//! parameter declarations). Out: bindings set on those parameters (their
//! `fixed = false` dropped: they are bound parameters now, computed when
//! compiled and again when a parameter they depend on is set at run
//! time) and the set of initial equations that became bindings, which
//! flattening skips. Must not: touch an initial equation whose left side
//! is not such a parameter, or whose `if` conditions are not parameter
//! expressions; those stay initial equations.

use super::eval::{Ctx, Target};
use super::modification::{Binding, Step};
use super::{InstId, InstKind, Instantiator};
use crate::syntax::ast::{Equation, EquationKind, Expr, ExprKind, Variability};
use crate::value::Value;
use std::collections::HashSet;

/// An initial equation of an instance, by identity.
pub type EquationAt = (InstId, *const Equation);

impl<'a> Instantiator<'a, '_, '_> {
    /// Turns the initial equations that give `fixed = false` parameters
    /// explicitly into their bindings; returns those equations.
    pub(super) fn bind_initial_parameters(&mut self) -> HashSet<EquationAt> {
        let mut found: Vec<(InstId, Binding<'a>)> = Vec::new();
        let mut consumed = HashSet::new();
        for i in 0..self.nodes.len() {
            let InstKind::Model { initial_equations, .. } = &self.nodes[i].kind else { continue };
            let eqs: Vec<&'a Equation> = initial_equations.iter().map(|(e, _)| *e).collect();
            for eq in eqs {
                self.explicit_parameters(eq, InstId(i as u32), &mut found, &mut consumed);
            }
        }
        for (leaf, b) in found {
            if let InstKind::Scalar { binding, attrs, .. } = &mut self.nodes[leaf.0 as usize].kind {
                *binding = Some(b);
                attrs.retain(|it| it.name.name != "fixed");
            }
        }
        consumed
    }

    fn explicit_parameters(
        &mut self,
        eq: &'a Equation,
        scope: InstId,
        found: &mut Vec<(InstId, Binding<'a>)>,
        consumed: &mut HashSet<EquationAt>,
    ) {
        match &eq.kind {
            EquationKind::If { branches, otherwise } => {
                for (cond, body) in branches {
                    let cx = Ctx { classes: self.classes, nodes: &self.nodes };
                    match self.eval.eval(cx, cond, scope, &[]) {
                        Ok(Value::Bool(true)) => {
                            for e in body {
                                self.explicit_parameters(e, scope, found, consumed);
                            }
                            return;
                        }
                        Ok(Value::Bool(false)) => {}
                        _ => return,
                    }
                }
                for e in otherwise {
                    self.explicit_parameters(e, scope, found, consumed);
                }
            }
            EquationKind::Simple { lhs, rhs } => {
                let targets: Vec<Option<&'a Expr>> = match &lhs.kind {
                    ExprKind::Ref(_) => vec![Some(lhs)],
                    ExprKind::Tuple(items) if matches!(rhs.kind, ExprKind::Call { .. }) => {
                        items.iter().map(|x| x.as_ref()).collect()
                    }
                    _ => return,
                };
                let tuple = matches!(lhs.kind, ExprKind::Tuple(_));
                let mut leaves = Vec::new();
                for (k, t) in targets.iter().enumerate() {
                    let Some(Expr { kind: ExprKind::Ref(cref), .. }) = t else {
                        if t.is_none() {
                            continue;
                        }
                        return;
                    };
                    let cx = Ctx { classes: self.classes, nodes: &self.nodes };
                    let Ok(Target::Node(n)) = self.eval.resolve(cx, cref, scope, &[]) else { return };
                    let select = if tuple { vec![Step::Output(k)] } else { Vec::new() };
                    if !self.computed_parameter(n, select, &mut leaves) {
                        return;
                    }
                }
                consumed.insert((scope, eq as *const Equation));
                found.extend(
                    leaves
                        .into_iter()
                        .map(|(leaf, select)| (leaf, Binding { expr: rhs, scope, select, is_final: false })),
                );
            }
            _ => {}
        }
    }

    /// The scalars of `n` with their selection from the equation's right
    /// side, if every one is a parameter declared `fixed = false` without
    /// a binding.
    fn computed_parameter(&mut self, n: InstId, select: Vec<Step>, out: &mut Vec<(InstId, Vec<Step>)>) -> bool {
        let node = &self.nodes[n.0 as usize];
        match &node.kind {
            InstKind::Array { .. } => {
                let kids = node.children.clone();
                kids.iter().enumerate().all(|(i, &c)| {
                    let mut s = select.clone();
                    s.push(Step::Index(i + 1));
                    self.computed_parameter(c, s, out)
                })
            }
            InstKind::Scalar { binding: None, attrs, .. } if node.prefixes.variability == Variability::Parameter => {
                let Some(fixed) = super::modification::item(attrs, "fixed").and_then(|it| it.m.binding.clone()) else {
                    return false;
                };
                let cx = Ctx { classes: self.classes, nodes: &self.nodes };
                let is_false = matches!(
                    self.eval.eval(cx, fixed.expr, fixed.scope, &[]).and_then(|v| super::eval::select(
                        v,
                        &fixed.select,
                        fixed.expr.span
                    )),
                    Ok(Value::Bool(false))
                );
                if is_false {
                    out.push((n, select));
                }
                is_false
            }
            _ => false,
        }
    }
}
