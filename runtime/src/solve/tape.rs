//! The reduced system lowered to a register tape: every expression node the
//! residuals, the Jacobian and the outputs need, in one array, evaluated in
//! a single forward pass. Hash-consing made the pool topologically ordered
//! (children have smaller ids), so sorting the needed ids is the schedule,
//! and shared sub-expressions are computed once.

use crate::solve::lists::Lists;
use vib_compiler::symbolic::{each_child, Cmp};
use vib_compiler::{ExprId, ExprPool, Func, Node, Sym, VarId};

/// Where a symbol's value comes from.
#[derive(Copy, Clone, Debug, PartialEq)]
pub enum Source {
    /// `y[i]`
    Y(usize),
    /// `y'[i]`
    Yp(usize),
    /// A constant.
    Value(f64),
    /// The value of a flat variable given per run (a parameter's value or
    /// a start value), filled in by [`Tape::specialize`].
    Var(VarId),
}

/// One operation, in 16 bytes (a test checks): every operand a register
/// index, loads with their index, so that a tape costs about 30 bytes per
/// operation with its register and program entry (half what an op with a
/// `Source` and an argument `Vec` inline cost).
#[derive(Clone, Debug)]
enum Op {
    Const(f64),
    /// A top-level input's current value: not folded, so that
    /// [`Tape::set_input`] changes it in place between evaluations.
    Input(f64),
    /// `y[i]`
    Y(u32),
    /// `y'[i]`
    Yp(u32),
    /// A per-run value (`Source::Var`), filled in by [`Tape::specialize`].
    Var(VarId),
    /// `pre(v)`: the variable's start value, filled in by
    /// [`Tape::specialize`], or on a tape made by
    /// [`Tape::specialize_hybrid`] a value the event iteration sets
    /// ([`Tape::set_pre`]).
    Pre(VarId),
    Time,
    Add(u32, u32),
    /// `a − b`: the pool writes it `a + (−b)`; fused here.
    Sub(u32, u32),
    Mul(u32, u32),
    Div(u32, u32),
    Pow(u32, u32),
    Neg(u32),
    /// The value of another register (an `if` whose condition is decided).
    Copy(u32),
    /// A built-in function of one or two arguments (every one has).
    Call1(Func, u32),
    Call2(Func, u32, u32),
    /// ... of more, should the language give one more.
    CallN(Func, Box<Args>),
    /// A call of a Modelica function, run by the function interpreter.
    FnCall(Box<FnOp>),
    If(u32, u32, u32),
    Cmp(Cmp, u32, u32),
    And(u32, u32),
    Or(u32, u32),
    Not(u32),
}

/// The registers a [`Op::CallN`] reads.
#[derive(Clone, Debug)]
struct Args(Vec<u32>);

impl Op {
    /// The op that loads `src`.
    fn load(src: Source) -> Op {
        match src {
            Source::Y(k) => Op::Y(k as u32),
            Source::Yp(k) => Op::Yp(k as u32),
            Source::Value(v) => Op::Const(v),
            Source::Var(v) => Op::Var(v),
        }
    }

    /// The call of built-in `f` on `args`, whose registers `slot` gives.
    fn call(f: Func, args: &[ExprId], slot: impl Fn(&ExprId) -> u32) -> Op {
        match args {
            [a] => Op::Call1(f, slot(a)),
            [a, b] => Op::Call2(f, slot(a), slot(b)),
            _ => Op::CallN(f, Box::new(Args(args.iter().map(slot).collect()))),
        }
    }
}

/// A run-time function call on the tape.
#[derive(Clone, Debug)]
struct FnOp {
    site: vib_compiler::symbolic::CallSite,
    functions: std::sync::Arc<vib_compiler::function::FunctionTable>,
    args: Vec<u32>,
    /// The first failure of this call (an `assert`, a division by zero…):
    /// the call's value is then NaN, and the run's error says why.
    failure: std::sync::Arc<std::sync::Mutex<Option<vib_compiler::function::interp::Failure>>>,
}

impl FnOp {
    fn eval(&self, regs: &[f64]) -> f64 {
        let xs: Vec<f64> = self.args.iter().map(|a| regs[*a as usize]).collect();
        match vib_compiler::function::interp::call_site(&self.functions, &self.site, &xs) {
            Ok(v) => v,
            Err(f) => {
                if let Ok(mut slot) = self.failure.lock() {
                    slot.get_or_insert(f);
                }
                f64::NAN
            }
        }
    }
}

#[derive(Clone)]
pub struct Tape {
    ops: Vec<Op>,
    regs: Vec<f64>,
    /// The pool's id of each op, sorted (the register of an id is found by
    /// binary search); shared by the tapes specialized from a template.
    ids: std::sync::Arc<[ExprId]>,
    /// Relations that generate events: (op index, relation, lhs, rhs).
    relations: Vec<(usize, Cmp, u32, u32)>,
    /// For each op, its index in `relations` (`u32::MAX` if none).
    relation_of: Vec<u32>,
    /// Sub-programs: the sorted op indices one group of roots needs (the
    /// residuals, the Jacobian, the outputs), so that a residual
    /// evaluation does not compute the Jacobian.
    /// Each program is the op indices it evaluates, in order.
    programs: Lists<u32>,
    /// The program of every relation and what it reads (see
    /// [`Tape::run_relations`]).
    relation_program: Vec<u32>,
    /// Per op: a call that only the bodies of `when`s need, run only when
    /// a branch that needs it fires ([`Tape::defer_when_calls`],
    /// [`Tape::eval_when_value`]).
    deferred: Vec<bool>,
    /// The ops each `when` value needs, in order, found on first use.
    when_cones: rustc_hash::FxHashMap<u32, Vec<u32>>,
    /// The registers of each group's roots, to rebuild the programs.
    group_roots: std::sync::Arc<Lists<u32>>,
    /// The relations that are root functions (indices into `relations`).
    active: Vec<usize>,
    /// By root function: muted, its value a constant on the side its
    /// relation is held on, so that the integrator sees no crossing of it
    /// ([`Tape::mute_root`]).
    muted: Vec<bool>,
    /// The value each event relation holds between events.
    pub modes: Vec<bool>,
    /// Hold the event relations at `modes` (during integration), or
    /// evaluate them (at initialization and events).
    pub held: bool,
    /// The ops holding each live input's value (see [`Tape::specialize_live`]).
    inputs: Vec<(VarId, usize)>,
    /// The ops holding each `pre(v)` (see [`Tape::specialize_hybrid`]).
    pre_ops: Vec<(VarId, usize)>,
    /// The ops of `initial()`: 1 while the initial conditions are solved
    /// ([`Tape::set_initial`]), 0 otherwise.
    initial_ops: Vec<usize>,
    /// The ops of `terminal()` ([`Tape::set_terminal`]).
    terminal_ops: Vec<usize>,
    /// The first failure of a run-time function call (shared with the
    /// calls' ops; see [`Tape::function_failure`]).
    fn_failure: std::sync::Arc<std::sync::Mutex<Option<vib_compiler::function::interp::Failure>>>,
}

impl Tape {
    /// A tape whose `Source::Var` loads are still open: built once per
    /// compiled model, made runnable per run by [`Tape::specialize`].
    pub fn template(pool: &ExprPool, groups: &[&[ExprId]], source: &dyn Fn(Sym) -> Source) -> Tape {
        let roots: Vec<ExprId> = groups.iter().flat_map(|g| g.iter().copied()).collect();
        let roots = &roots[..];
        // Marks by pool id (a byte per node: cheaper than hashing the ids,
        // and read in order it is the sorted schedule).
        let mut needed = vec![false; pool.len()];
        let mut stack: Vec<ExprId> = roots.to_vec();
        while let Some(e) = stack.pop() {
            if std::mem::replace(&mut needed[e.0 as usize], true) {
                continue;
            }
            each_child(pool.node(e), |c| stack.push(c));
        }
        let ids: Vec<ExprId> = (0..pool.len() as u32).filter(|i| needed[*i as usize]).map(ExprId).collect();
        let s = |e: &ExprId| ids.binary_search(e).expect("a needed id") as u32;
        let functions = std::sync::Arc::new(pool.functions.clone());
        let failure = std::sync::Arc::new(std::sync::Mutex::new(None));
        let ops = ids
            .iter()
            .map(|id| match pool.node(*id) {
                Node::Const(b) => Op::Const(f64::from_bits(*b)),
                Node::Sym(sym) => Op::load(source(*sym)),
                Node::Time => Op::Time,
                // A value set in place (`Tape::set_initial`), never folded.
                Node::Initial | Node::Terminal => Op::Input(0.0),
                // Per run, as a parameter's value: `Source::Var` of an
                // unknown loads its start value.
                Node::Start(v) => Op::Var(*v),
                Node::Pre(v) => Op::Pre(*v),
                Node::Add(a, b) => Op::Add(s(a), s(b)),
                Node::Mul(a, b) => Op::Mul(s(a), s(b)),
                Node::Div(a, b) => Op::Div(s(a), s(b)),
                Node::Pow(a, b) => Op::Pow(s(a), s(b)),
                Node::Neg(a) => Op::Neg(s(a)),
                Node::Call(f, args) => Op::call(*f, args, s),
                Node::FnCall(site, args) => Op::FnCall(Box::new(FnOp {
                    site: pool.sites[*site as usize].clone(),
                    functions: functions.clone(),
                    args: args.iter().map(s).collect(),
                    failure: failure.clone(),
                })),
                Node::If(c, a, b) => Op::If(s(c), s(a), s(b)),
                Node::Cmp(op, a, b) => Op::Cmp(*op, s(a), s(b)),
                Node::And(a, b) => Op::And(s(a), s(b)),
                Node::Or(a, b) => Op::Or(s(a), s(b)),
                Node::Not(a) => Op::Not(s(a)),
            })
            .collect::<Vec<_>>();
        let mut ops = ops;
        let ops_of = |leaf: Node| -> Vec<usize> {
            ids.iter().enumerate().filter(|(_, id)| *pool.node(**id) == leaf).map(|(i, _)| i).collect()
        };
        let (initial_ops, terminal_ops) = (ops_of(Node::Initial), ops_of(Node::Terminal));
        let mut regs = vec![0.0; ops.len()];
        // Relations outside `noEvent(...)` switch at events (marked by
        // pool id, as `needed` was).
        let (mut seen, mut event) = (needed, vec![false; pool.len()]);
        seen.fill(false);
        let mut stack: Vec<ExprId> = roots.to_vec();
        while let Some(e) = stack.pop() {
            if std::mem::replace(&mut seen[e.0 as usize], true) {
                continue;
            }
            match pool.node(e) {
                Node::Call(Func::NoEvent, _) => {}
                n => {
                    event[e.0 as usize] = matches!(n, Node::Cmp(..));
                    each_child(n, |c| stack.push(c));
                }
            }
        }
        let mut relations: Vec<(usize, Cmp, u32, u32)> = Vec::new();
        for (i, id) in ids.iter().enumerate() {
            if let (true, Node::Cmp(op, a, b)) = (event[id.0 as usize], pool.node(*id)) {
                relations.push((i, *op, s(a), s(b)));
            }
        }
        let modes = vec![false; relations.len()];
        let mut relation_of = vec![u32::MAX; ops.len()];
        for (k, (i, ..)) in relations.iter().enumerate() {
            relation_of[*i] = k as u32;
        }
        fuse_subtractions(&mut ops);
        // `eval_op` relies on this: every op reads earlier registers only.
        assert!(ops.iter().enumerate().all(|(i, op)| all_args(op, |a| (a as usize) < i)), "tape out of order");
        fold_constants(&mut ops, &mut regs, &relation_of);
        for (i, op) in ops.iter().enumerate() {
            if let Op::Const(c) = op {
                regs[i] = *c;
            }
        }
        let group_roots: Lists<u32> = groups.iter().map(|g| g.iter().map(s)).collect();
        let active: Vec<usize> = (0..relations.len()).collect();
        Tape {
            ops,
            regs,
            ids: ids.into(),
            relations,
            relation_of,
            programs: Lists::default(),
            relation_program: Vec::new(),
            deferred: Vec::new(),
            when_cones: Default::default(),
            group_roots: std::sync::Arc::new(group_roots),
            active,
            muted: Vec::new(),
            modes,
            held: false,
            inputs: Vec::new(),
            pre_ops: Vec::new(),
            initial_ops,
            terminal_ops,
            fn_failure: failure,
        }
    }

    /// The number of operations (the tape's length).
    pub fn len(&self) -> usize {
        self.ops.len()
    }

    /// A runnable tape: `values[v]` for every `Source::Var(v)` load,
    /// constants folded again, relations `time ⋚ c` already decided at
    /// `t0` folded too, and the programs built — for `groups` (register
    /// lists) when given, else for the template's groups.
    pub fn specialize(&self, values: &[f64], t0: f64, groups: Option<Vec<Vec<u32>>>) -> Tape {
        self.specialize_live(values, t0, groups, &[])
    }

    /// As [`Tape::specialize`], with the loads of `live` variables (a
    /// model's top-level inputs) kept as values [`Tape::set_input`] can
    /// change during the run, instead of constants folded in.
    pub fn specialize_live(&self, values: &[f64], t0: f64, groups: Option<Vec<Vec<u32>>>, live: &[VarId]) -> Tape {
        self.specialize_with(values, t0, groups, live, false)
    }

    /// As [`Tape::specialize_live`] for a simulation with events: `live`
    /// holds the inputs and the variables `when`-equations assign, and
    /// every `pre(v)` is a value [`Tape::set_pre`] changes (starting at
    /// `v`'s start value).
    pub fn specialize_hybrid(&self, values: &[f64], t0: f64, groups: Option<Vec<Vec<u32>>>, live: &[VarId]) -> Tape {
        self.specialize_with(values, t0, groups, live, true)
    }

    /// [`Tape::specialize`] of a template used once: made runnable in
    /// place, not copied.
    pub fn into_specialized(self, values: &[f64], t0: f64) -> Tape {
        Tape::specialized(self, values, t0, None, &[], false)
    }

    fn specialize_with(
        &self,
        values: &[f64],
        t0: f64,
        groups: Option<Vec<Vec<u32>>>,
        live: &[VarId],
        live_pre: bool,
    ) -> Tape {
        Tape::specialized(self.clone(), values, t0, groups, live, live_pre)
    }

    /// `t`, a template or a copy of one, made runnable.
    fn specialized(
        mut t: Tape,
        values: &[f64],
        t0: f64,
        groups: Option<Vec<Vec<u32>>>,
        live: &[VarId],
        live_pre: bool,
    ) -> Tape {
        // A run of its own records its own function failures.
        t.fn_failure = std::sync::Arc::new(std::sync::Mutex::new(None));
        for op in t.ops.iter_mut() {
            if let Op::FnCall(call) = op {
                call.failure = t.fn_failure.clone();
            }
        }
        for (i, op) in t.ops.iter_mut().enumerate() {
            if let Op::Var(v) = op {
                let x = values.get(v.0 as usize).copied().unwrap_or(f64::NAN);
                if live.contains(v) {
                    t.inputs.push((*v, i));
                    t.regs[i] = x;
                    *op = Op::Input(x);
                } else {
                    *op = Op::Const(x);
                }
            } else if let Op::Pre(v) = op {
                let x = values.get(v.0 as usize).copied().unwrap_or(f64::NAN);
                if live_pre {
                    t.pre_ops.push((*v, i));
                    t.regs[i] = x;
                    *op = Op::Input(x);
                } else {
                    *op = Op::Const(x);
                }
            }
        }
        if let Some(g) = groups {
            t.group_roots = std::sync::Arc::new(g.into_iter().collect());
        }
        fold_constants(&mut t.ops, &mut t.regs, &t.relation_of);
        t.decide_past_time_relations(t0);
        drop_identities(&mut t.ops);
        for (i, op) in t.ops.iter().enumerate() {
            if let Op::Const(c) = op {
                t.regs[i] = *c;
            }
        }
        (t.programs, t.relation_program) = build_programs(&t.ops, &t.relations, &t.active, &t.group_roots, &t.deferred);
        t
    }

    /// Sets live input `v` (see [`Tape::specialize_live`]) to `x` for the
    /// following evaluations; false if `v` is not a live input here (it
    /// appears in no equation, say).
    /// `initial()` is true (while the initial conditions are solved) or
    /// false (the integration, and everything after).
    /// Why a function called at run time failed (its value was NaN), if
    /// one did: the message, where, and the calls with their arguments.
    pub fn function_failure(&self) -> Option<vib_compiler::function::interp::Failure> {
        self.fn_failure.lock().ok().and_then(|f| f.clone())
    }

    pub fn set_initial(&mut self, on: bool) {
        let x = if on { 1.0 } else { 0.0 };
        for &i in &self.initial_ops {
            self.ops[i] = Op::Input(x);
            self.regs[i] = x;
        }
    }

    /// `terminal()` is true (the integration reached the stop time) or
    /// false.
    pub fn set_terminal(&mut self, on: bool) {
        let x = if on { 1.0 } else { 0.0 };
        for &i in &self.terminal_ops {
            self.ops[i] = Op::Input(x);
            self.regs[i] = x;
        }
    }

    /// Does the model read `terminal()`?
    pub fn has_terminal(&self) -> bool {
        !self.terminal_ops.is_empty()
    }

    pub fn set_input(&mut self, v: VarId, x: f64) -> bool {
        let mut found = false;
        for &(w, i) in &self.inputs {
            if w == v {
                self.ops[i] = Op::Input(x);
                self.regs[i] = x;
                found = true;
            }
        }
        found
    }

    /// Sets `pre(v)` to `x` for the following evaluations (a tape made by
    /// [`Tape::specialize_hybrid`]).
    pub fn set_pre(&mut self, v: VarId, x: f64) {
        for &(w, i) in &self.pre_ops {
            if w == v {
                self.ops[i] = Op::Input(x);
                self.regs[i] = x;
            }
        }
    }

    /// The value each relation has at the last full evaluation with
    /// `held = false` ([`Tape::run`]), by relation.
    pub fn relation_values(&self) -> Vec<bool> {
        self.relations.iter().map(|(i, ..)| truth(self.regs[*i])).collect()
    }

    /// Where each relation is at the last evaluation: `Some(true)` exactly
    /// at its threshold (lhs = rhs), `Some(false)` an ordering (`<`, `≤`,
    /// `>`, `≥`) within rounding of it (0 < |lhs − rhs| ≤
    /// 10⁻¹²·max(1, |lhs|, |rhs|)), `None` clear of it (and `==`, `<>`,
    /// which compare exactly).
    pub fn relations_at_threshold(&self) -> Vec<Option<bool>> {
        self.relations
            .iter()
            .map(|(_, op, a, b)| {
                let (l, r) = (self.regs[*a as usize], self.regs[*b as usize]);
                if l == r {
                    return Some(true);
                }
                let ordering = !matches!(op, Cmp::Eq | Cmp::Ne);
                (ordering && (l - r).abs() <= 1e-12 * l.abs().max(r.abs()).max(1.0)).then_some(false)
            })
            .collect()
    }

    /// The two sides of relation `r` at the last evaluation.
    pub fn relation_sides(&self, r: usize) -> (f64, f64) {
        let (_, _, a, b) = self.relations[r];
        (self.regs[a as usize], self.regs[b as usize])
    }

    /// The expression of each relation (by relation).
    pub fn relation_exprs(&self) -> Vec<ExprId> {
        self.relations.iter().map(|(i, ..)| self.ids[*i]).collect()
    }

    /// The relation of root function `k`.
    pub fn relation_of_root(&self, k: usize) -> usize {
        self.active[k]
    }

    /// Holds relation `r` (by relation, not root function) at `value`.
    pub fn hold_relation(&mut self, r: usize, value: bool) {
        self.modes[r] = value;
    }

    /// The register lists of the template's groups (to choose from).
    pub fn group(&self, g: usize) -> &[u32] {
        self.group_roots.get(g)
    }

    /// The register that holds root `e` (for [`Tape::reg`]).
    pub fn slot(&self, e: ExprId) -> u32 {
        self.ids.binary_search(&e).expect("a root of the tape") as u32
    }

    /// The value in a register after a run.
    #[inline]
    pub fn reg(&self, slot: u32) -> f64 {
        self.regs[slot as usize]
    }

    /// Is the register a constant of this tape (folded from numbers and the
    /// run's parameter values), the same at every point?
    pub fn is_constant(&self, slot: u32) -> bool {
        matches!(self.ops.get(slot as usize), Some(Op::Const(_)))
    }

    /// How many relations generate events.
    pub fn n_relations(&self) -> usize {
        self.active.len()
    }

    /// Relations `time ⋚ c` with a constant `c` at or before `t0` are
    /// decided for the whole run (time only grows; the sources' default
    /// `startTime = 0`): they become constants, leave the root functions
    /// (one that cannot cross only costs IDA work at every step), and an
    /// `if` on one keeps only its branch.
    fn decide_past_time_relations(&mut self, t0: f64) {
        let ops = &self.ops;
        let constant = |r: u32| match ops[r as usize] {
            Op::Const(c) => Some(c),
            _ => None,
        };
        let is_time = |r: u32| matches!(ops[r as usize], Op::Time);
        // The value of each decided relation for every t > t0.
        let mut decided = Vec::new();
        for (k, &(i, op, a, b)) in self.relations.iter().enumerate() {
            let (time_left, threshold) = match (is_time(a), is_time(b)) {
                (true, false) => (true, constant(b)),
                (false, true) => (false, constant(a)),
                _ => continue,
            };
            if !threshold.is_some_and(|c| c <= t0) {
                continue;
            }
            // time > c for every t > t0 ≥ c.
            let value = match (op, time_left) {
                (Cmp::Gt | Cmp::Ge, true) | (Cmp::Lt | Cmp::Le, false) | (Cmp::Ne, _) => true,
                (Cmp::Lt | Cmp::Le, true) | (Cmp::Gt | Cmp::Ge, false) | (Cmp::Eq, _) => false,
            };
            decided.push((k, i, value));
        }
        if decided.is_empty() {
            return;
        }
        for &(k, i, value) in &decided {
            self.ops[i] = Op::Const(value as i32 as f64);
            self.modes[k] = value;
        }
        self.active.retain(|k| !decided.iter().any(|d| d.0 == *k));
        fold_constants(&mut self.ops, &mut self.regs, &self.relation_of);
    }

    /// Root functions `lhs - rhs` of the event relations (after `run`);
    /// a muted one is ±1, on the side its relation is held on.
    pub fn root_values(&self, g: &mut [f64]) {
        for (k, (_, op, a, b)) in self.active.iter().map(|r| &self.relations[*r]).enumerate() {
            g[k] = if self.muted.get(k).copied().unwrap_or(false) {
                let positive = matches!(op, Cmp::Gt | Cmp::Ge) == self.held_value(k);
                if positive {
                    1.0
                } else {
                    -1.0
                }
            } else {
                self.regs[*a as usize] - self.regs[*b as usize]
            };
        }
    }

    /// Mutes root function `k` (see [`Tape::root_values`]): a relation
    /// whose crossings are rounding noise around its threshold (the speed
    /// of a stuck element).
    pub fn mute_root(&mut self, k: usize) {
        if self.muted.len() < self.active.len() {
            self.muted.resize(self.active.len(), false);
        }
        self.muted[k] = true;
    }

    /// Lets every muted root function go; the ones that were muted.
    pub fn unmute_roots(&mut self) -> Vec<usize> {
        let was: Vec<usize> = (0..self.muted.len()).filter(|k| self.muted[*k]).collect();
        self.muted.clear();
        was
    }

    /// Sets every held relation to its value now (after `run` with
    /// `held = false`).
    pub fn capture_modes(&mut self) {
        for (k, (i, _, _, _)) in self.relations.iter().enumerate() {
            self.modes[k] = truth(self.regs[*i]);
        }
    }

    /// Holds root function `k`'s relation at `value`.
    pub fn hold(&mut self, k: usize, value: bool) {
        let k = self.active[k];
        self.modes[k] = value;
    }

    /// The held value of root function `k`'s relation.
    pub fn held_value(&self, k: usize) -> bool {
        self.modes[self.active[k]]
    }

    /// After a root: the relation `k` crossed with `lhs - rhs` rising
    /// (`rising`) or falling; hold its value just past the crossing.
    pub fn cross(&mut self, k: usize, rising: bool) {
        let value = self.crossing_value(k, rising);
        let k = self.active[k];
        self.modes[k] = value;
    }

    /// The value root function `k`'s relation has just past a crossing
    /// with `lhs - rhs` rising (`rising`) or falling.
    pub fn crossing_value(&self, k: usize, rising: bool) -> bool {
        let op = self.relations[self.active[k]].1;
        // Just after the root, lhs - rhs has the sign of the crossing.
        let g: f64 = if rising { 1.0 } else { -1.0 };
        match op {
            Cmp::Lt | Cmp::Le => g < 0.0,
            Cmp::Gt | Cmp::Ge => g > 0.0,
            Cmp::Eq => false,
            Cmp::Ne => true,
        }
    }

    /// Evaluates every node at (t, y, y').
    pub fn run(&mut self, t: f64, y: &[f64], yp: &[f64]) {
        for i in 0..self.ops.len() {
            self.step(i, t, y, yp);
        }
    }

    /// Evaluates the relations and what they need, nothing else: for a
    /// look-ahead at a point that is not an event, where the bodies of
    /// `when`s must not run (their external code may count the events it
    /// has seen, as MSL's tables do in `getNextTimeEvent`).
    pub fn run_relations(&mut self, t: f64, y: &[f64], yp: &[f64]) {
        let modes = if self.held { Some(&self.modes[..]) } else { None };
        execute(&self.relation_program, &self.ops, &self.relation_of, &mut self.regs, modes, (t, y, yp));
    }

    /// Defers the function calls that only the bodies of `when`s read
    /// (`body`: their assigned values, `reinit` values and `assert`
    /// conditions) and nothing in `others` (every other root: residuals,
    /// Jacobian, outputs, conditions, tracked columns) nor any relation:
    /// they run when a branch that needs them fires, not at every
    /// evaluation. External code may keep state across calls: MSL's
    /// tables count the time events they were asked for
    /// (`getNextTimeEvent`), and calling one between events breaks the
    /// table's values.
    pub fn defer_when_calls(&mut self, body: &[u32], others: &[u32]) {
        let reach = |roots: &mut dyn Iterator<Item = u32>, ops: &[Op]| {
            let mut seen = vec![false; ops.len()];
            let mut stack: Vec<u32> = roots.collect();
            while let Some(i) = stack.pop() {
                if !std::mem::replace(&mut seen[i as usize], true) {
                    each_arg(&ops[i as usize], |a| stack.push(a));
                }
            }
            seen
        };
        if body.is_empty() {
            self.deferred.clear();
            return;
        }
        let relations = self.relations.iter().flat_map(|r| [r.0 as u32, r.2, r.3]);
        let needed = reach(&mut others.iter().copied().chain(relations), &self.ops);
        let in_bodies = reach(&mut body.iter().copied(), &self.ops);
        self.deferred =
            (0..self.ops.len()).map(|i| in_bodies[i] && !needed[i] && matches!(self.ops[i], Op::FnCall(_))).collect();
        self.when_cones.clear();
    }

    /// Evaluates a `when` value `reg` with the calls it needs (deferred
    /// ones included), at (t, y, y′).
    pub fn eval_when_value(&mut self, reg: u32, t: f64, y: &[f64], yp: &[f64]) -> f64 {
        if !self.deferred.iter().any(|d| *d) {
            return self.regs[reg as usize];
        }
        let cone = match self.when_cones.remove(&reg) {
            Some(c) => c,
            None => {
                let mut seen = vec![false; self.ops.len()];
                let mut stack = vec![reg];
                let mut cone = Vec::new();
                while let Some(i) = stack.pop() {
                    if !std::mem::replace(&mut seen[i as usize], true) {
                        cone.push(i);
                        each_arg(&self.ops[i as usize], |a| stack.push(a));
                    }
                }
                cone.sort_unstable();
                cone
            }
        };
        for &i in &cone {
            let rel = self.relation_of[i as usize];
            let held = if self.held && rel != u32::MAX { Some(self.modes[rel as usize]) } else { None };
            self.regs[i as usize] = eval_op(&self.ops[i as usize], &self.regs, t, y, yp, held);
        }
        self.when_cones.insert(reg, cone);
        self.regs[reg as usize]
    }

    /// Evaluates what the root functions need ([`Tape::root_values`]).
    pub fn run_roots(&mut self, t: f64, y: &[f64], yp: &[f64]) {
        self.run_program(self.programs.len() - 1, t, y, yp);
    }

    /// Evaluates the nodes of program `p` at (t, y, y').
    pub fn run_program(&mut self, p: usize, t: f64, y: &[f64], yp: &[f64]) {
        let modes = if self.held { Some(&self.modes[..]) } else { None };
        execute(self.programs.get(p), &self.ops, &self.relation_of, &mut self.regs, modes, (t, y, yp));
    }

    #[inline]
    fn step(&mut self, i: usize, t: f64, y: &[f64], yp: &[f64]) {
        if self.deferred.get(i).copied().unwrap_or(false) {
            return;
        }
        let rel = self.relation_of[i];
        let held = if self.held && rel != u32::MAX { Some(self.modes[rel as usize]) } else { None };
        self.regs[i] = eval_op(&self.ops[i], &self.regs, t, y, yp, held);
    }
}

/// `a + (−b)` becomes `a − b` (the negation stays only if something else
/// uses it; programs leave out what no root needs).
fn fuse_subtractions(ops: &mut [Op]) {
    for i in 0..ops.len() {
        if let Op::Add(a, b) = ops[i] {
            match (&ops[a as usize], &ops[b as usize]) {
                (_, Op::Neg(x)) => ops[i] = Op::Sub(a, *x),
                (Op::Neg(x), _) => ops[i] = Op::Sub(b, *x),
                _ => {}
            }
        }
    }
}

/// One op on the registers `r`; `held` is the held value of an event
/// relation during integration.
#[inline(always)]
fn eval_op(op: &Op, regs: &[f64], t: f64, y: &[f64], yp: &[f64], held: Option<bool>) -> f64 {
    // SAFETY: an op reads only registers of smaller index (the pool is
    // topologically ordered and `Tape::template` keeps that order),
    // all within `regs`; checked once when the tape is built.
    let r = |k: &u32| unsafe { *regs.get_unchecked(*k as usize) };
    match op {
        Op::Const(c) => *c,
        Op::Y(k) => y[*k as usize],
        Op::Yp(k) => yp[*k as usize],
        // Filled in by `specialize`; a template is never run.
        Op::Var(_) | Op::Pre(_) => f64::NAN,
        Op::Input(x) => *x,
        Op::Time => t,
        Op::Add(a, b) => r(a) + r(b),
        Op::Sub(a, b) => r(a) - r(b),
        Op::Mul(a, b) => r(a) * r(b),
        Op::Div(a, b) => r(a) / r(b),
        Op::Pow(a, b) => r(a).powf(r(b)),
        Op::Neg(a) => -r(a),
        Op::Copy(a) => r(a),
        Op::Call1(f, a) => f.apply(&[r(a)]),
        Op::Call2(f, a, b) => f.apply(&[r(a), r(b)]),
        Op::CallN(f, xs) => f.apply(&xs.0.iter().map(r).collect::<Vec<_>>()),
        Op::FnCall(call) => call.eval(regs),
        Op::If(c, a, b) => {
            if truth(r(c)) {
                r(a)
            } else {
                r(b)
            }
        }
        Op::Cmp(op, a, b) => match held {
            Some(mode) => mode as i32 as f64,
            None => {
                let (x, z) = (r(a), r(b));
                let res = match op {
                    Cmp::Lt => x < z,
                    Cmp::Le => x <= z,
                    Cmp::Gt => x > z,
                    Cmp::Ge => x >= z,
                    Cmp::Eq => x == z,
                    Cmp::Ne => x != z,
                };
                res as i32 as f64
            }
        },
        Op::And(a, b) => (truth(r(a)) && truth(r(b))) as i32 as f64,
        Op::Or(a, b) => (truth(r(a)) || truth(r(b))) as i32 as f64,
        Op::Not(a) => (!truth(r(a))) as i32 as f64,
    }
}

/// A Boolean's truth from its register: 1 is true, 0 false. A Boolean
/// that the integrator solves for (in a mixed system: MSL's one-way
/// clutch's `startForward`) carries the rounding of its Newton step
/// (1e-27 for false where friction torques shared by a minimum-norm step
/// move); the midpoint decides, so that the noise cannot flip it.
#[inline(always)]
pub(crate) fn truth(x: f64) -> bool {
    x > 0.5
}

/// Parameters are constants on the tape: every op whose inputs are all
/// constants is computed once here and becomes a constant, so that a run
/// evaluates only what depends on t, y and y′. Event relations stay (their
/// value is held between events).
fn fold_constants(ops: &mut [Op], regs: &mut [f64], relation_of: &[u32]) {
    let mut constant = vec![false; ops.len()];
    for i in 0..ops.len() {
        if let Op::If(c, a, b) = ops[i] {
            if constant[c as usize] {
                // A decided condition: the op copies its branch.
                ops[i] = Op::Copy(if truth(regs[c as usize]) { a } else { b });
            }
        }
        let foldable = match &ops[i] {
            Op::Const(_) => true,
            Op::Y(_) | Op::Yp(_) | Op::Var(_) | Op::Pre(_) | Op::Time | Op::Input(_) => false,
            Op::Cmp(..) if relation_of[i] != u32::MAX => false,
            op => all_args(op, |a| constant[a as usize]),
        };
        if foldable {
            regs[i] = eval_op(&ops[i], regs, 0.0, &[], &[], None);
            ops[i] = Op::Const(regs[i]);
            constant[i] = true;
        }
    }
}

/// The programs: for each group, the ops its roots need, in order; then
/// one for the root functions of the `active` relations.
/// The program of each group of roots, then of the active relations' root
/// functions (`Tape::run_roots`), and the program of every relation
/// (`Tape::run_relations`); deferred calls are in none of them.
fn build_programs(
    ops: &[Op],
    relations: &[(usize, Cmp, u32, u32)],
    active: &[usize],
    groups: &Lists<u32>,
    deferred: &[bool],
) -> (Lists<u32>, Vec<u32>) {
    let mut programs = Lists::default();
    // `seen[i] == g + 1`: op i is already in program g.
    let mut seen = vec![0u32; ops.len()];
    let root_operands: Vec<u32> = active.iter().flat_map(|k| [relations[*k].2, relations[*k].3]).collect();
    for (g, group) in groups.iter().chain(std::iter::once(&root_operands[..])).enumerate() {
        programs.push(program(ops, deferred, group.to_vec(), &mut seen, g as u32 + 1));
    }
    let every_relation = relations.iter().flat_map(|r| [r.0 as u32, r.2, r.3]).collect();
    let relation_program = program(ops, deferred, every_relation, &mut seen, programs.len() as u32 + 1);
    (programs, relation_program)
}

/// The ops `roots` need, in evaluation order, but constants, live inputs
/// and deferred calls; `seen[i] == stamp` marks the ops already taken.
fn program(ops: &[Op], deferred: &[bool], roots: Vec<u32>, seen: &mut [u32], stamp: u32) -> Vec<u32> {
    let mut stack = roots;
    let mut program = Vec::new();
    while let Some(i) = stack.pop() {
        if std::mem::replace(&mut seen[i as usize], stamp) == stamp || deferred.get(i as usize) == Some(&true) {
            continue;
        }
        // Constants and live inputs are in their registers already
        // (`Tape::set_input` writes an input's register).
        if !matches!(ops[i as usize], Op::Const(_) | Op::Input(_)) {
            program.push(i);
        }
        each_arg(&ops[i as usize], |a| stack.push(a));
    }
    // Children have smaller indices: sorted is evaluation order.
    program.sort_unstable();
    program
}

/// Runs a program (op indices, in order): each op into its register, an
/// event relation held at its mode when `modes` are given.
fn execute(
    program: &[u32],
    ops: &[Op],
    relation_of: &[u32],
    regs: &mut [f64],
    modes: Option<&[bool]>,
    (t, y, yp): (f64, &[f64], &[f64]),
) {
    for &i in program {
        let i = i as usize;
        let v = match (&ops[i], modes) {
            (Op::Cmp(..), Some(m)) if relation_of[i] != u32::MAX => m[relation_of[i] as usize] as i32 as f64,
            (op, _) => eval_op(op, regs, t, y, yp, None),
        };
        regs[i] = v;
    }
}

/// `x − 0`, `x + 0`, `0 + x`, `x·1`, `1·x`, `x/1` become copies of x (a
/// parameter that is zero or one in this run), and every use of a copy
/// reads its source instead, so the copies drop out of the programs.
fn drop_identities(ops: &mut [Op]) {
    let is = |ops: &[Op], r: u32, v: f64| matches!(ops[r as usize], Op::Const(c) if c == v);
    for i in 0..ops.len() {
        let copy = match ops[i] {
            Op::Sub(a, b) | Op::Add(a, b) if is(ops, b, 0.0) => Some(a),
            Op::Add(a, b) if is(ops, a, 0.0) => Some(b),
            Op::Mul(a, b) | Op::Div(a, b) if is(ops, b, 1.0) => Some(a),
            Op::Mul(a, b) if is(ops, a, 1.0) => Some(b),
            _ => None,
        };
        if let Some(a) = copy {
            ops[i] = Op::Copy(a);
        }
    }
    // Copy propagation, in order (sources come first).
    let mut source: Vec<u32> = (0..ops.len() as u32).collect();
    for i in 0..ops.len() {
        each_arg_mut(&mut ops[i], |a| *a = source[*a as usize]);
        if let Op::Copy(a) = ops[i] {
            source[i] = a;
        }
    }
}

/// Calls `f` on each register an op reads, mutably.
fn each_arg_mut(op: &mut Op, mut f: impl FnMut(&mut u32)) {
    match op {
        Op::Const(_) | Op::Y(_) | Op::Yp(_) | Op::Var(_) | Op::Pre(_) | Op::Time | Op::Input(_) => {}
        Op::Neg(a) | Op::Not(a) | Op::Copy(a) | Op::Call1(_, a) => f(a),
        Op::Add(a, b)
        | Op::Sub(a, b)
        | Op::Mul(a, b)
        | Op::Div(a, b)
        | Op::Pow(a, b)
        | Op::Cmp(_, a, b)
        | Op::Call2(_, a, b)
        | Op::And(a, b)
        | Op::Or(a, b) => {
            f(a);
            f(b);
        }
        Op::If(c, a, b) => {
            f(c);
            f(a);
            f(b);
        }
        Op::CallN(_, xs) => xs.0.iter_mut().for_each(f),
        Op::FnCall(call) => call.args.iter_mut().for_each(f),
    }
}

/// Calls `f` on each register an op reads (no allocation: this runs for
/// every op when a tape is built).
#[inline]
fn each_arg(op: &Op, mut f: impl FnMut(u32)) {
    match op {
        Op::Const(_) | Op::Y(_) | Op::Yp(_) | Op::Var(_) | Op::Pre(_) | Op::Time | Op::Input(_) => {}
        Op::Neg(a) | Op::Not(a) | Op::Copy(a) | Op::Call1(_, a) => f(*a),
        Op::Add(a, b)
        | Op::Sub(a, b)
        | Op::Mul(a, b)
        | Op::Div(a, b)
        | Op::Pow(a, b)
        | Op::Cmp(_, a, b)
        | Op::Call2(_, a, b)
        | Op::And(a, b)
        | Op::Or(a, b) => {
            f(*a);
            f(*b);
        }
        Op::If(c, a, b) => {
            f(*c);
            f(*a);
            f(*b);
        }
        Op::CallN(_, xs) => xs.0.iter().for_each(|x| f(*x)),
        Op::FnCall(call) => call.args.iter().for_each(|x| f(*x)),
    }
}

/// Are all registers an op reads `ok`?
fn all_args(op: &Op, ok: impl Fn(u32) -> bool) -> bool {
    let mut all = true;
    each_arg(op, |a| all &= ok(a));
    all
}

#[cfg(test)]
mod tests {
    /// The tape's memory is mostly ops: a larger op is felt on every model
    /// (at 10,000 masses the tapes of a run hold over a million).
    #[test]
    fn an_op_takes_sixteen_bytes() {
        assert_eq!(std::mem::size_of::<super::Op>(), 16);
    }
}
