//! `sample(start, interval)` as a tick counter and a relation on time.
//!
//! Each distinct `sample(s, i)` of the model gets a hidden, protected
//! Integer `_sampleN`, the index of its next tick, held by a `when`:
//!
//! ```text
//! when initial() then _sampleN = max(0, ceil((time - s)/i - 1e-9));
//! elsewhen not initial() and time >= s + i*pre(_sampleN) then _sampleN = pre(_sampleN) + 1;
//! end when;
//! ```
//!
//! and the `sample` call itself becomes that `elsewhen`'s condition. It is
//! true at the event where `time` reaches the next tick (an ordinary
//! relation, which the integrator's root finding locates), for the whole
//! of that event's first iteration, in every `when` that reads it (they all
//! see the same `pre` value); the counter's step makes it false again
//! before the next iteration, so it is false during the integration. The
//! initial value of the counter skips the ticks before the start; a tick
//! at the start itself fires at the first event after the initialization
//! (specification §8.6: a `when` is active during initialization only
//! through `initial()`), as in Dymola and OpenModelica. An `assert` checks
//! `interval > 0`.
//!
//! In: the flat model after flattening (the `sample` calls in its
//! equations, initial equations, asserts and `when`s). Out: the same model
//! without them, with one counter variable, one `when` and one assert per
//! distinct pair of arguments. Must not: touch algorithm sections the
//! lowering of algorithms kept (the structural stages refuse those), or
//! change anything in a model without `sample`.

use super::flat::*;
use crate::builtins::Func;
use std::sync::Arc;

/// Replaces the model's `sample` calls by their counters' relations.
pub(super) fn lower_samples(model: &mut FlatModel) {
    let mut counters = Counters { found: Vec::new(), first_var: model.variables.len() as u32 };
    model.expressions_mut(&mut |e, origin| {
        e.rewrite_up(&mut |x| {
            if let FExpr::Event(EventOp::Sample, args) = x {
                if let [start, interval] = &args[..] {
                    let k = counters.counter(start, interval, origin);
                    *x = fires(&counters.found[k]);
                }
            }
        })
    });
    for (n, c) in counters.found.into_iter().enumerate() {
        add_counter(model, c, n + 1);
    }
}

/// One distinct `sample(start, interval)`.
struct Counter {
    start: FExpr,
    interval: FExpr,
    /// Where it was first written.
    origin: Origin,
    /// Its variable's id, once the model has it.
    var: VarId,
}

struct Counters {
    found: Vec<Counter>,
    /// The id of the first counter's variable: the model's size.
    first_var: u32,
}

impl Counters {
    /// The index of the counter of `sample(start, interval)`, made on first use.
    fn counter(&mut self, start: &FExpr, interval: &FExpr, origin: &Origin) -> usize {
        if let Some(k) = self.found.iter().position(|c| c.start == *start && c.interval == *interval) {
            return k;
        }
        let var = VarId(self.first_var + self.found.len() as u32);
        self.found.push(Counter { start: start.clone(), interval: interval.clone(), origin: origin.clone(), var });
        self.found.len() - 1
    }
}

/// `not initial() and time >= start + interval*pre(counter)`.
fn fires(c: &Counter) -> FExpr {
    let next = FExpr::binary(
        BinOp::Add,
        c.start.clone(),
        FExpr::binary(BinOp::Mul, c.interval.clone(), FExpr::Event(EventOp::Pre, vec![FExpr::Var(c.var)])),
    );
    FExpr::binary(BinOp::And, FExpr::Not(Box::new(FExpr::Initial)), FExpr::binary(BinOp::Ge, FExpr::Time, next))
}

/// `_sampleN` (a name FMI's structured naming accepts), with more
/// underscores while the model has a variable of that name.
fn counter_name(model: &FlatModel, n: usize) -> String {
    let mut name = format!("_sample{n}");
    while model.variables.iter().any(|v| v.name == name) {
        name.push('_');
    }
    name
}

/// The counter's variable, its `when` and the assert on the interval.
fn add_counter(model: &mut FlatModel, c: Counter, n: usize) {
    debug_assert_eq!(c.var.0 as usize, model.variables.len());
    let span = c.origin.span;
    let mut var = FlatVar::new(counter_name(model, n), ScalarType::Integer, Variability::Discrete, span);
    var.protected = true;
    var.start = Some(Box::new(FExpr::Const(0.0)));
    var.start_value = Some(0.0);
    var.fixed = Some(true);
    var.doc = Some(Arc::from("the index of the next tick of a `sample(start, interval)`"));
    model.variables.push(var);
    let k = FExpr::Var(c.var);
    let pre_k = FExpr::Event(EventOp::Pre, vec![k.clone()]);
    // The ticks before the start (a tick at the start itself is not
    // before it, hence the margin below one part in 10⁹ of an interval).
    let elapsed =
        FExpr::binary(BinOp::Div, FExpr::binary(BinOp::Sub, FExpr::Time, c.start.clone()), c.interval.clone());
    let skipped = FExpr::Call(
        Func::Max,
        vec![FExpr::Const(0.0), FExpr::Call(Func::Ceil, vec![FExpr::binary(BinOp::Sub, elapsed, FExpr::Const(1e-9))])],
    );
    let equation = |rhs: FExpr| FlatEquation { lhs: k.clone(), rhs, origin: c.origin.clone() };
    let at_start = WhenBranch { conditions: vec![FExpr::Initial], equations: vec![equation(skipped)], actions: vec![] };
    let at_tick = WhenBranch {
        conditions: vec![fires(&c)],
        equations: vec![equation(FExpr::binary(BinOp::Add, pre_k, FExpr::Const(1.0)))],
        actions: vec![],
    };
    model.whens.push(FlatWhen { branches: vec![at_start, at_tick], origin: c.origin.clone() });
    model.asserts.push(FlatAssert {
        condition: FExpr::binary(BinOp::Gt, c.interval.clone(), FExpr::Const(0.0)),
        message: "the interval of `sample(start, interval)` must be positive".to_string(),
        origin: c.origin,
        warning: false,
    });
}
