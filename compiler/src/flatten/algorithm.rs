//! Algorithm sections as equations (specification §11.1). A section is
//! executed symbolically: the value of each variable it assigns, after the
//! whole section, as an expression of the values before it. Each such
//! variable gets one equation, `v = its value`, with the section's origin
//! (the section counts one equation per assigned variable, as the balance
//! check counted it); its `when` statements become `when`-equations (a
//! variable a branch leaves alone keeps `pre(v)`), its `assert`s asserts;
//! an `initial algorithm` becomes initial equations — those on a variable
//! a `when` assigns a first branch `when initial()` of that `when`.
//!
//! A `while` loop runs as long as its condition is known when flattening
//! (constants, parameters — which become structural — and the values the
//! section computed from them: a counter), and `break` and `return` end
//! their loop or the section where every condition around them is so
//! known; the loop then unrolls like a `for`.
//!
//! In: the flat model with its algorithm sections. Out: the same model,
//! the sections it could lower replaced by equations (and the parameters
//! that decided a loop marked structural); a section with a construct it
//! cannot lower yet (a `while` loop whose condition varies at run time,
//! `break` or `return` under such a condition, a `when` inside an `if` or
//! a `for`, an `assert` inside an `if`, a variable assigned both inside and
//! outside a `when`) stays, with that reason, and the simulation refuses
//! it with E0310. Must not: change what a
//! section computes: a variable read before the section assigns it has
//! the value the specification gives it there — `pre(v)` for a discrete
//! variable (or one a `when` assigns), its start value otherwise.

use super::flat::*;
use crate::diagnostic::Span;
use std::cell::RefCell;
use std::collections::HashMap;

/// The most rounds a `while` loop may take when flattening.
const MAX_WHILE_ROUNDS: usize = 100_000;

/// Lowers every algorithm section of `model` that it can (see the module
/// documentation).
pub(super) fn lower_algorithms(model: &mut FlatModel) {
    for initial in [false, true] {
        let sections = std::mem::take(if initial { &mut model.initial_algorithms } else { &mut model.algorithms });
        let mut kept = Vec::new();
        for mut section in sections {
            match lower(model, &section, initial) {
                Ok(lowered) => {
                    for p in &lowered.structural {
                        model.variables[p.0 as usize].structural = true;
                    }
                    lowered.add_to(model, initial)
                }
                Err(reason) => {
                    section.unsupported = Some(reason);
                    kept.push(section);
                }
            }
        }
        *(if initial { &mut model.initial_algorithms } else { &mut model.algorithms }) = kept;
    }
    initial_values_of_held(model);
}

/// An initial equation `v = e` on a variable that a `when` assigns (MSL's
/// `Pulse` computes its period count so, in an `initial algorithm`) gives
/// `v` its value at the initialization: it becomes a first branch
/// `when initial() then v = e` of that `when` (the others of the branch
/// keep `pre`), where the event iteration of the start runs it.
fn initial_values_of_held(model: &mut FlatModel) {
    let held = model.when_assigned();
    let mut moved: Vec<(usize, VarId, FExpr, Origin)> = Vec::new();
    let whens = &model.whens;
    model.initial_equations.retain(|eq| {
        let FExpr::Var(v) = eq.lhs else { return true };
        if !held[v.0 as usize] {
            return true;
        }
        let Some(w) = whens.iter().position(|w| w.assigned().contains(&v)) else { return true };
        moved.push((w, v, eq.rhs.clone(), eq.origin.clone()));
        false
    });
    let mut targets: Vec<usize> = moved.iter().map(|m| m.0).collect();
    targets.sort_unstable();
    targets.dedup();
    for w in targets {
        let when = &mut model.whens[w];
        let equations = when
            .assigned()
            .into_iter()
            .map(|v| match moved.iter().find(|m| m.0 == w && m.1 == v) {
                Some((_, _, value, origin)) => {
                    FlatEquation { lhs: FExpr::Var(v), rhs: value.clone(), origin: origin.clone() }
                }
                None => FlatEquation {
                    lhs: FExpr::Var(v),
                    rhs: FExpr::Event(EventOp::Pre, vec![FExpr::Var(v)]),
                    origin: when.origin.clone(),
                },
            })
            .collect();
        when.branches.insert(0, WhenBranch { conditions: vec![FExpr::Initial], equations, actions: Vec::new() });
    }
}

/// What a section becomes.
#[derive(Default)]
struct Lowered {
    equations: Vec<FlatEquation>,
    whens: Vec<FlatWhen>,
    asserts: Vec<FlatAssert>,
    /// The parameters a loop's condition read: its shape depends on them.
    structural: Vec<VarId>,
}

impl Lowered {
    fn add_to(self, model: &mut FlatModel, initial: bool) {
        if initial {
            model.initial_equations.extend(self.equations);
        } else {
            model.equations.extend(self.equations);
        }
        model.whens.extend(self.whens);
        model.asserts.extend(self.asserts);
    }
}

/// Why a section stays an algorithm: what, and where.
type Unsupported = (String, Span);

/// The symbolic state: the current value of each variable assigned so
/// far (the others are themselves).
type Env = HashMap<VarId, FExpr>;

fn lower(model: &FlatModel, section: &FlatAlgorithm, initial: bool) -> Result<Lowered, Unsupported> {
    let origin = section.origin.clone();
    let in_when = when_assigned(&section.statements);
    let mut env = Env::new();
    let mut out = Lowered::default();
    let mut assigned_outside: Vec<VarId> = Vec::new();
    let cx = Context { model, in_when: &in_when, assigned: &section.assigned, decided_by: RefCell::default() };
    for st in &section.statements {
        match &st.kind {
            FlatStatementKind::When { branches } => {
                if initial {
                    return Err(("a `when` statement in an `initial algorithm`".into(), st.span));
                }
                out.whens.push(cx.when(branches, &env, &origin, st.span)?);
            }
            FlatStatementKind::Assert { condition, message, warning } => out.asserts.push(FlatAssert {
                condition: cx.value(condition, &env),
                message: message.clone(),
                origin: Origin { kind: origin.kind.clone(), span: st.span },
                warning: *warning,
            }),
            _ => {
                if cx.execute(st, &mut env, &mut assigned_outside)? == Flow::Return {
                    break;
                }
            }
        }
    }
    out.structural = cx.decided_by.take();
    for v in &section.assigned {
        if in_when.contains(v) {
            if assigned_outside.contains(v) {
                return Err((
                    format!("`{}` assigned both inside and outside a `when`", model.var(*v).name),
                    section.origin.span,
                ));
            }
            continue;
        }
        let value = env.get(v).cloned().unwrap_or_else(|| cx.before(*v));
        out.equations.push(FlatEquation { lhs: FExpr::Var(*v), rhs: value, origin: origin.clone() });
    }
    Ok(out)
}

/// The variables the section's `when` statements assign.
fn when_assigned(statements: &[FlatStatement]) -> Vec<VarId> {
    let mut out = Vec::new();
    for st in statements {
        if let FlatStatementKind::When { branches } = &st.kind {
            for (_, body) in branches {
                assigned_in(body, &mut out);
            }
        }
    }
    out
}

fn assigned_in(statements: &[FlatStatement], out: &mut Vec<VarId>) {
    for st in statements {
        match &st.kind {
            FlatStatementKind::Assign { target, .. } if !out.contains(target) => out.push(*target),
            FlatStatementKind::If { branches, otherwise } => {
                for (_, body) in branches {
                    assigned_in(body, out);
                }
                assigned_in(otherwise, out);
            }
            FlatStatementKind::For { iterations } => iterations.iter().for_each(|b| assigned_in(b, out)),
            _ => {}
        }
    }
}

struct Context<'m> {
    model: &'m FlatModel,
    /// The variables the section's `when`s assign.
    in_when: &'m [VarId],
    /// Every variable the section assigns.
    assigned: &'m [VarId],
    /// The parameters whose values decided a loop or a `break`.
    decided_by: RefCell<Vec<VarId>>,
}

/// How a statement ends: on to the next, or out of its loop, or out of
/// the section.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Flow {
    Next,
    Break,
    Return,
}

impl Context<'_> {
    /// A variable's value before the section assigns it: `pre(v)` for a
    /// discrete one (or one a `when` assigns), else its start value.
    fn before(&self, v: VarId) -> FExpr {
        let var = self.model.var(v);
        if var.is_discrete() || self.in_when.contains(&v) {
            FExpr::Event(EventOp::Pre, vec![FExpr::Var(v)])
        } else {
            FExpr::Const(var.start_value.unwrap_or(0.0))
        }
    }

    /// `e` at this point of the section: the variables assigned so far
    /// their current values, those the section assigns later their values
    /// before it, the others themselves.
    fn value(&self, e: &FExpr, env: &Env) -> FExpr {
        substitute(e, env, &|v| self.assigned.contains(&v).then(|| self.before(v)))
    }

    /// Executes the statements of a block in order, up to a `break` or a
    /// `return` (its flow).
    fn block(&self, body: &[FlatStatement], env: &mut Env, assigned: &mut Vec<VarId>) -> Result<Flow, Unsupported> {
        for s in body {
            self.no_when_or_assert(s)?;
            let flow = self.execute(s, env, assigned)?;
            if flow != Flow::Next {
                return Ok(flow);
            }
        }
        Ok(Flow::Next)
    }

    /// The value of `e` if it is known when flattening: constants, and
    /// parameters (recorded when the value is known: they become
    /// structural).
    fn known(&self, e: &FExpr) -> Option<f64> {
        let before = self.decided_by.borrow().len();
        let value = self.fold(e);
        if value.is_none() {
            self.decided_by.borrow_mut().truncate(before);
        }
        value
    }

    fn fold(&self, e: &FExpr) -> Option<f64> {
        let b = |x: bool| if x { 1.0 } else { 0.0 };
        Some(match e {
            FExpr::Const(x) => *x,
            FExpr::Bool(x) => b(*x),
            FExpr::Var(v) => {
                let var = self.model.var(*v);
                match var.variability {
                    Variability::Constant => var.value?,
                    Variability::Parameter => {
                        let x = var.value?;
                        self.decided_by.borrow_mut().push(*v);
                        x
                    }
                    _ => return None,
                }
            }
            FExpr::Neg(x) => -self.fold(x)?,
            FExpr::Not(x) => b(self.fold(x)? == 0.0),
            FExpr::Binary(op, x, y) => {
                let (x, y) = (self.fold(x)?, self.fold(y)?);
                match op {
                    BinOp::Add => x + y,
                    BinOp::Sub => x - y,
                    BinOp::Mul => x * y,
                    BinOp::Div => x / y,
                    BinOp::Pow => x.powf(y),
                    BinOp::Lt => b(x < y),
                    BinOp::Le => b(x <= y),
                    BinOp::Gt => b(x > y),
                    BinOp::Ge => b(x >= y),
                    BinOp::Eq => b(x == y),
                    BinOp::Ne => b(x != y),
                    BinOp::And => b(x != 0.0 && y != 0.0),
                    BinOp::Or => b(x != 0.0 || y != 0.0),
                }
            }
            FExpr::If(c, x, y) => {
                if self.fold(c)? != 0.0 {
                    self.fold(x)?
                } else {
                    self.fold(y)?
                }
            }
            FExpr::Call(f, args) => f.apply(&args.iter().map(|a| self.fold(a)).collect::<Option<Vec<f64>>>()?),
            _ => return None,
        })
    }

    /// Executes an assignment, `if`, `for`, `while`, `break` or `return`
    /// symbolically.
    fn execute(&self, st: &FlatStatement, env: &mut Env, assigned: &mut Vec<VarId>) -> Result<Flow, Unsupported> {
        match &st.kind {
            FlatStatementKind::Assign { target, value } => {
                let value = self.value(value, env);
                env.insert(*target, value);
                if !assigned.contains(target) {
                    assigned.push(*target);
                }
                Ok(Flow::Next)
            }
            FlatStatementKind::If { branches, otherwise } => {
                let conditions: Vec<FExpr> = branches.iter().map(|(c, _)| self.value(c, env)).collect();
                // Conditions known now choose their branch: the first true
                // one, or `otherwise` when all are false.
                let mut chosen = Some(otherwise);
                for (c, (_, body)) in conditions.iter().zip(branches) {
                    match self.known(c) {
                        Some(0.0) => continue,
                        Some(_) => chosen = Some(body),
                        None => chosen = None,
                    }
                    break;
                }
                if let Some(body) = chosen {
                    return self.block(body, env, assigned);
                }
                let mut results = Vec::new();
                for body in branches.iter().map(|(_, b)| b).chain(std::iter::once(otherwise)) {
                    let mut branch = env.clone();
                    if self.block(body, &mut branch, assigned)? != Flow::Next {
                        return Err(("`break` or `return` under a condition that varies at run time".into(), st.span));
                    }
                    results.push(branch);
                }
                let mut changed: Vec<VarId> = Vec::new();
                for r in &results {
                    for v in r.keys() {
                        if r.get(v) != env.get(v) && !changed.contains(v) {
                            changed.push(*v);
                        }
                    }
                }
                changed.sort_by_key(|v| v.0);
                for v in changed {
                    let now =
                        |r: &Env| r.get(&v).cloned().or_else(|| env.get(&v).cloned()).unwrap_or_else(|| self.before(v));
                    let mut value = now(results.last().expect("the otherwise branch"));
                    for (c, r) in conditions.iter().zip(&results).rev() {
                        value = FExpr::If(Box::new(c.clone()), Box::new(now(r)), Box::new(value));
                    }
                    env.insert(v, value);
                }
                Ok(Flow::Next)
            }
            FlatStatementKind::For { iterations } => {
                for body in iterations {
                    match self.block(body, env, assigned)? {
                        Flow::Next => {}
                        Flow::Break => break,
                        Flow::Return => return Ok(Flow::Return),
                    }
                }
                Ok(Flow::Next)
            }
            FlatStatementKind::While { condition, body } => {
                for _ in 0..MAX_WHILE_ROUNDS {
                    match self.known(&self.value(condition, env)) {
                        Some(0.0) => return Ok(Flow::Next),
                        Some(_) => match self.block(body, env, assigned)? {
                            Flow::Next => {}
                            Flow::Break => return Ok(Flow::Next),
                            Flow::Return => return Ok(Flow::Return),
                        },
                        None => return Err(("a `while` loop whose condition varies at run time".into(), st.span)),
                    }
                }
                Err((format!("a `while` loop that runs more than {MAX_WHILE_ROUNDS} times"), st.span))
            }
            FlatStatementKind::Break => Ok(Flow::Break),
            FlatStatementKind::Return => Ok(Flow::Return),
            FlatStatementKind::Reinit { .. } => Err(("`reinit` outside a `when`".into(), st.span)),
            FlatStatementKind::Terminate { .. } => Err(("`terminate` outside a `when`".into(), st.span)),
            FlatStatementKind::When { .. } => Err(("a `when` inside an `if` or a `for`".into(), st.span)),
            FlatStatementKind::Assert { .. } => Err(("an `assert` inside an `if` or a `for`".into(), st.span)),
        }
    }

    fn no_when_or_assert(&self, st: &FlatStatement) -> Result<(), Unsupported> {
        match &st.kind {
            FlatStatementKind::When { .. } => Err(("a `when` inside an `if` or a `for`".into(), st.span)),
            FlatStatementKind::Assert { .. } => Err(("an `assert` inside an `if` or a `for`".into(), st.span)),
            _ => Ok(()),
        }
    }

    /// A `when` statement: each branch's body executed from the values at
    /// the statement, its variables starting from `pre(v)`.
    fn when(
        &self,
        branches: &[(Vec<FExpr>, Vec<FlatStatement>)],
        env: &Env,
        origin: &Origin,
        span: Span,
    ) -> Result<FlatWhen, Unsupported> {
        let mut assigned = Vec::new();
        for (_, body) in branches {
            assigned_in(body, &mut assigned);
        }
        let mut out = Vec::new();
        for (conditions, body) in branches {
            let mut local = env.clone();
            for v in &assigned {
                local.insert(*v, FExpr::Event(EventOp::Pre, vec![FExpr::Var(*v)]));
            }
            let mut actions = Vec::new();
            let mut dummy = Vec::new();
            for st in body {
                match &st.kind {
                    FlatStatementKind::Reinit { var, value } => actions.push(FlatStatement {
                        kind: FlatStatementKind::Reinit { var: *var, value: self.value(value, &local) },
                        span: st.span,
                    }),
                    FlatStatementKind::Assert { condition, message, warning } => actions.push(FlatStatement {
                        kind: FlatStatementKind::Assert {
                            condition: self.value(condition, &local),
                            message: message.clone(),
                            warning: *warning,
                        },
                        span: st.span,
                    }),
                    FlatStatementKind::Terminate { .. } => actions.push(st.clone()),
                    FlatStatementKind::When { .. } => return Err(("a `when` inside a `when`".into(), st.span)),
                    _ => {
                        if self.execute(st, &mut local, &mut dummy)? != Flow::Next {
                            return Err(("`break` or `return` in a `when`".into(), st.span));
                        }
                    }
                }
            }
            let equations = assigned
                .iter()
                .map(|v| FlatEquation {
                    lhs: FExpr::Var(*v),
                    rhs: local.get(v).cloned().unwrap_or_else(|| FExpr::Event(EventOp::Pre, vec![FExpr::Var(*v)])),
                    origin: Origin { kind: origin.kind.clone(), span },
                })
                .collect();
            out.push(WhenBranch {
                conditions: conditions.iter().map(|c| self.value(c, env)).collect(),
                equations,
                actions,
            });
        }
        Ok(FlatWhen { branches: out, origin: Origin { kind: origin.kind.clone(), span } })
    }
}

/// `e` with every variable of `env` replaced by its current value, and
/// one not in `env` by `unset(v)` where that gives a value (`pre`, `edge`
/// and `change` keep their variable: they are about it).
fn substitute(e: &FExpr, env: &Env, unset: &dyn Fn(VarId) -> Option<FExpr>) -> FExpr {
    let go = |x: &FExpr| substitute(x, env, unset);
    match e {
        FExpr::Var(v) => env.get(v).cloned().or_else(|| unset(*v)).unwrap_or(FExpr::Var(*v)),
        FExpr::Const(_) | FExpr::Bool(_) | FExpr::Time | FExpr::Initial | FExpr::Terminal => e.clone(),
        FExpr::Der(x) => FExpr::Der(Box::new(go(x))),
        FExpr::Neg(x) => FExpr::Neg(Box::new(go(x))),
        FExpr::Not(x) => FExpr::Not(Box::new(go(x))),
        FExpr::Binary(op, a, b) => FExpr::Binary(*op, Box::new(go(a)), Box::new(go(b))),
        FExpr::Call(f, args) => FExpr::Call(*f, args.iter().map(go).collect()),
        FExpr::If(c, a, b) => FExpr::If(Box::new(go(c)), Box::new(go(a)), Box::new(go(b))),
        FExpr::FnCall(call) => {
            let mut call = call.clone();
            call.args = call.args.iter().map(go).collect();
            FExpr::FnCall(call)
        }
        FExpr::Event(EventOp::Sample, args) => FExpr::Event(EventOp::Sample, args.iter().map(go).collect()),
        FExpr::Event(..) => e.clone(),
    }
}
