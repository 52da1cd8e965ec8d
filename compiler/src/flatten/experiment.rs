//! Flattening, the experiment annotation of the simulated class.
//!
//! In: the instance tree's root class. Out: the flat model's
//! [`Experiment`] (`StartTime`, `StopTime`, `Interval`, `Tolerance`), with
//! E0308 for values that do not make sense. Must not: evaluate anything
//! but literal numbers.

use super::flat::*;
use crate::diagnostic::Diagnostic;
use crate::fmt::fmt_num;
use crate::instantiate::classes::Classes;
use crate::instantiate::InstanceTree;
use crate::syntax::ast::{self, Expr, ExprKind, UnOp};

/// The `experiment(...)` annotation of the simulated class.
pub(super) fn experiment(tree: &InstanceTree<'_>, classes: &Classes<'_>, diags: &mut Vec<Diagnostic>) -> Experiment {
    let mut exp = Experiment::default();
    let ast::ClassBody::Long(comp) = &classes.def(tree.root_class).body else { return exp };
    for ann in &comp.annotations {
        for arg in &ann.args {
            if arg.name.dotted() != "experiment" {
                continue;
            }
            let Some(m) = &arg.modification else { continue };
            for a in &m.args {
                let key = a.name.dotted();
                let Some(value) = a.modification.as_ref().and_then(|m| m.binding.as_ref()) else { continue };
                let number = constant_number(value);
                let slot = match key.as_str() {
                    "StartTime" => &mut exp.start_time,
                    "StopTime" => &mut exp.stop_time,
                    "Tolerance" => &mut exp.tolerance,
                    "Interval" => &mut exp.interval,
                    _ => {
                        diags.push(
                            Diagnostic::warning("W0201", format!("unknown experiment setting `{key}`; it is ignored"))
                                .at(a.name.span, "not StartTime, StopTime, Tolerance or Interval"),
                        );
                        continue;
                    }
                };
                match number {
                    Some(x) => *slot = Some(x),
                    None => diags.push(
                        Diagnostic::error("E0306", format!("`{key}` must be a number"))
                            .at(value.span, "not a literal number"),
                    ),
                }
            }
        }
    }
    if let (Some(a), Some(b)) = (exp.start_time, exp.stop_time) {
        if b < a {
            diags.push(
                Diagnostic::error("E0308", format!("StopTime = {} is before StartTime = {}", fmt_num(b), fmt_num(a)))
                    .at(classes.def(tree.root_class).name.span, "in this model's experiment annotation"),
            );
        }
    }
    exp
}

/// A literal number, possibly negated or a simple product like `1e-3*5`.
fn constant_number(e: &Expr) -> Option<f64> {
    match &e.kind {
        ExprKind::Number { value, .. } => Some(*value),
        ExprKind::Unary { op: UnOp::Neg, operand } => constant_number(operand).map(|x| -x),
        ExprKind::Binary { op, lhs, rhs } => {
            let (a, b) = (constant_number(lhs)?, constant_number(rhs)?);
            match op {
                ast::BinOp::Mul => Some(a * b),
                ast::BinOp::Div if b != 0.0 => Some(a / b),
                ast::BinOp::Add => Some(a + b),
                ast::BinOp::Sub => Some(a - b),
                _ => None,
            }
        }
        _ => None,
    }
}
