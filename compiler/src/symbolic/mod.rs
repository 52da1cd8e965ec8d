//! The symbolic core: hash-consed expressions in an arena, with sound
//! simplification, exact differentiation (partial, for Jacobians, and total
//! time differentiation, for index reduction), substitution and solving for
//! a variable that occurs linearly.
//!
//! In: expressions of the flat model ([`FExpr`]). Out: [`ExprId`]s in an
//! [`ExprPool`]; equal expressions share one id, so structural comparisons
//! are O(1) and repeated sub-expressions are stored once.
//!
//! Variables are [`Sym`]bols: a flat variable and how often it is
//! differentiated (`Sym { var, order: 2 }` is the second derivative), so
//! that differentiating `der(x)` gives a new derivative variable rather than
//! a nested `der`. This layer knows nothing about equations or the DAE.

use crate::builtins::Func;
use crate::flatten::flat::{BinOp as FlatOp, EventOp, FExpr, VarId};
use rustc_hash::FxHashMap as HashMap;
use serde::{Deserialize, Serialize};

/// Visited-set for walks over one expression: a [`Memo`] of nothing (a
/// short vector for the small expressions of acausal models, a hash map
/// past that).
struct Seen(Memo<()>);

impl Seen {
    fn new() -> Seen {
        Seen(Memo::new())
    }
    /// True the first time `e` is seen.
    fn insert(&mut self, e: ExprId) -> bool {
        if self.0.get(&e).is_some() {
            return false;
        }
        self.0.insert(e, ());
        true
    }
}

/// The results of one walk (a substitution, a derivative, an evaluation),
/// by node: a short list while it is short — most expressions are a few
/// nodes, and a hash map per call, grown by rehashing, was 5 % of a large
/// model's run — and a hash map past 32 entries.
struct Memo<V: Copy> {
    small: Vec<(ExprId, V)>,
    big: Option<HashMap<ExprId, V>>,
}

impl<V: Copy> Memo<V> {
    fn new() -> Memo<V> {
        Memo { small: Vec::new(), big: None }
    }
    fn get(&self, e: &ExprId) -> Option<&V> {
        match &self.big {
            Some(b) => b.get(e),
            None => self.small.iter().find(|(k, _)| k == e).map(|(_, v)| v),
        }
    }
    fn insert(&mut self, e: ExprId, v: V) {
        if let Some(b) = &mut self.big {
            b.insert(e, v);
            return;
        }
        self.small.push((e, v));
        if self.small.len() > 32 {
            self.big = Some(self.small.drain(..).collect());
        }
    }
}

#[cfg(test)]
mod tests;

/// The `order`-th time derivative of a flat variable.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Sym {
    pub var: VarId,
    pub order: u8,
}

impl Sym {
    pub fn new(var: VarId) -> Sym {
        Sym { var, order: 0 }
    }
    pub fn der(self) -> Sym {
        Sym { var: self.var, order: self.order + 1 }
    }
}

/// Index of an expression in its [`ExprPool`].
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct ExprId(pub u32);

#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Cmp {
    Lt,
    Le,
    Gt,
    Ge,
    Eq,
    Ne,
}

/// One node. Constants are stored by their bit pattern so nodes can be
/// hashed; `-0.0` is normalized to `0.0`.
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Node {
    Const(u64),
    Sym(Sym),
    Time,
    /// `initial()`: 1 while the initial conditions are solved, 0 during
    /// the integration (a leaf whose derivatives are zero).
    Initial,
    /// `terminal()`: 1 at the stop time once the integration reached it,
    /// 0 before (a leaf whose derivatives are zero).
    Terminal,
    /// The start value of a variable: a constant of each run, given with
    /// the run (initial conditions refer to it, so a start value can change
    /// without compiling again).
    Start(VarId),
    /// `pre(v)`: the value of variable `v` just before the current event
    /// (its left limit), held between events. A leaf: its derivatives
    /// are zero, and it is known wherever it occurs.
    Pre(VarId),
    Add(ExprId, ExprId),
    Mul(ExprId, ExprId),
    Div(ExprId, ExprId),
    Pow(ExprId, ExprId),
    Neg(ExprId),
    /// A built-in function's call. (Operands are boxed slices, not `Vec`s:
    /// a node is 24 bytes, not 32.)
    Call(Func, Box<[ExprId]>),
    /// A call of a Modelica function ([`CallSite`] `site` of the pool) on
    /// its arguments' scalars.
    FnCall(u32, Box<[ExprId]>),
    /// `if c then a else b`.
    If(ExprId, ExprId, ExprId),
    Cmp(Cmp, ExprId, ExprId),
    And(ExprId, ExprId),
    Or(ExprId, ExprId),
    Not(ExprId),
}

impl Node {
    /// A node without operands (a number, a symbol, `time`, `initial()`,
    /// `terminal()`, a start value, `pre(v)`): what every walk over the
    /// pool stops at. `children` lists the same set, exhaustively.
    pub fn is_leaf(&self) -> bool {
        matches!(
            self,
            Node::Const(_) | Node::Sym(_) | Node::Time | Node::Initial | Node::Terminal | Node::Start(_) | Node::Pre(_)
        )
    }
}

/// The arena. Every constructor simplifies, then interns.
#[derive(Clone, Default)]
pub struct ExprPool {
    nodes: Vec<Node>,
    /// The hash-consing index: each node's id, found by the node's hash
    /// and compared with the node in `nodes`, so a node is stored once
    /// (a map keyed by the nodes held each twice; its table was the
    /// compiler's largest allocation).
    index: hashbrown::HashTable<Entry>,
    /// The functions that `Node::FnCall`s call (and their derivatives,
    /// added as differentiation needs them).
    pub functions: crate::function::FunctionTable,
    /// What each `Node::FnCall` calls: the function, which scalar of its
    /// result, the sizes of its arguments.
    pub sites: Vec<CallSite>,
    /// Functions that differentiation could not differentiate (why), for
    /// the structural stage to report.
    pub underivable: Vec<String>,
    /// A time derivative is being taken (`time_derivative`): calls take
    /// the library's derivative functions.
    time_mode: bool,
    /// How many times a node was looked up in `index` (every constructor
    /// does, once): the hashing work, counted so that a test can see it
    /// grow linearly with the model.
    lookups: usize,
    /// How many nodes were inserted into `index` (every new node is, once;
    /// [`ExprPool::retain`] drops nodes but not this count).
    insertions: usize,
}

pub use crate::function::CallSite;

/// The serialized form of a pool.
#[derive(Serialize, Deserialize)]
struct PoolData {
    nodes: Vec<Node>,
    #[serde(default)]
    functions: crate::function::FunctionTable,
    #[serde(default)]
    sites: Vec<CallSite>,
}

/// Serialized as its node list; the hash-consing index is rebuilt on
/// loading, and a node list that is not topologically ordered (a child at
/// or after its parent) is refused, so a loaded pool is as safe to
/// evaluate as a built one.
impl Serialize for ExprPool {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        #[derive(Serialize)]
        struct View<'a> {
            nodes: &'a [Node],
            functions: &'a crate::function::FunctionTable,
            sites: &'a [CallSite],
        }
        View { nodes: &self.nodes, functions: &self.functions, sites: &self.sites }.serialize(s)
    }
}

impl<'de> Deserialize<'de> for ExprPool {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<ExprPool, D::Error> {
        let PoolData { nodes, functions, sites } = PoolData::deserialize(d)?;
        let mut index = hashbrown::HashTable::with_capacity(nodes.len());
        for (i, n) in nodes.iter().enumerate() {
            if children(n).iter().any(|c| c.0 as usize >= i) {
                return Err(serde::de::Error::custom(format!("expression {i} refers to a later expression")));
            }
            if let Node::FnCall(site, _) = n {
                let Some(site) = sites.get(*site as usize) else {
                    return Err(serde::de::Error::custom(format!("expression {i} calls an unknown function")));
                };
                if site.func.0 as usize >= functions.functions.len() {
                    return Err(serde::de::Error::custom(format!("expression {i} calls an unknown function")));
                }
            }
            let hash = hash_of(n);
            if index.find(hash.table(), |e: &Entry| e.is(&nodes, hash, n)).is_none() {
                index.insert_unique(hash.table(), Entry { id: ExprId(i as u32), hash }, Entry::table);
            }
        }
        let insertions = index.len();
        Ok(ExprPool {
            nodes,
            index,
            functions,
            sites,
            underivable: Vec::new(),
            time_mode: false,
            lookups: 0,
            insertions,
        })
    }
}

/// What [`ExprPool::eval_with_starts`] reads the leaves from.
struct Leaves<'a> {
    value: &'a dyn Fn(Sym) -> f64,
    start: &'a dyn Fn(VarId) -> f64,
    /// The value of `initial()`: true when start values are given (the
    /// initial conditions are evaluated).
    initial: bool,
}

/// How a variable is treated by time differentiation.
pub trait TimeDependence {
    /// Does this symbol vary with time? Parameters and constants do not.
    fn varies(&self, s: Sym) -> bool;
}

impl<F: Fn(Sym) -> bool> TimeDependence for F {
    fn varies(&self, s: Sym) -> bool {
        self(s)
    }
}

/// A node's hash in the pool's index (Fx: the nodes are small and hashed
/// often; no untrusted keys), folded to 32 bits to be kept in its entry.
fn hash_of(n: &Node) -> NodeHash {
    use std::hash::BuildHasher;
    let h = rustc_hash::FxBuildHasher.hash_one(n);
    NodeHash((h ^ (h >> 32)) as u32)
}

/// An entry of the pool's index: a node's id and its hash. With the hash
/// kept, the table grows without reading its nodes again (hashing every
/// node anew, in the table's random order, was 7 % of a large model's
/// reduction) and a probe passes over a different node without reading
/// it. 8 bytes an entry where the id alone was 4 (a parallel array of
/// hashes by id saved less time: 11 % of the 10,000-mass chain's
/// reduction against 17 %).
#[derive(Copy, Clone)]
struct Entry {
    id: ExprId,
    hash: NodeHash,
}

impl Entry {
    fn table(&self) -> u64 {
        self.hash.table()
    }

    /// Is this the entry of node `n` of hash `hash` (the hashes first:
    /// they are at hand, the node may not be)?
    fn is(&self, nodes: &[Node], hash: NodeHash, n: &Node) -> bool {
        self.hash == hash && nodes[self.id.0 as usize] == *n
    }
}

/// 32 bits of a node's hash.
#[derive(Copy, Clone, PartialEq, Eq)]
struct NodeHash(u32);

impl NodeHash {
    /// The hash the table places an entry by: spread over 64 bits (the
    /// table takes its bucket from the low bits and its tag from the top
    /// seven).
    fn table(self) -> u64 {
        u64::from(self.0).wrapping_mul(0x9E37_79B9_7F4A_7C15)
    }
}

fn bits(x: f64) -> u64 {
    if x == 0.0 {
        0.0f64.to_bits()
    } else {
        x.to_bits()
    }
}

impl ExprPool {
    pub fn new() -> ExprPool {
        ExprPool::default()
    }

    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    pub fn node(&self, e: ExprId) -> &Node {
        &self.nodes[e.0 as usize]
    }

    fn intern(&mut self, n: Node) -> ExprId {
        self.lookups += 1;
        let hash = hash_of(&n);
        let nodes = &self.nodes;
        if let Some(e) = self.index.find(hash.table(), |e| e.is(nodes, hash, &n)) {
            return e.id;
        }
        let id = ExprId(self.nodes.len() as u32);
        self.nodes.push(n);
        self.index.insert_unique(hash.table(), Entry { id, hash }, Entry::table);
        self.insertions += 1;
        id
    }

    /// How many nodes were looked up in the hash-consing index since the
    /// pool was made; each new node was also inserted
    /// ([`ExprPool::insertions`]).
    pub fn lookups(&self) -> usize {
        self.lookups
    }

    /// How many nodes were inserted into the hash-consing index since the
    /// pool was made (the nodes [`ExprPool::retain`] dropped among them).
    pub fn insertions(&self) -> usize {
        self.insertions
    }

    /// Drops every node that no expression of `roots` reaches, and
    /// renumbers the others, in their order (children still before their
    /// parents, and ids compare as before). Returns the renumbering, by
    /// which the caller must map every id it keeps; an id of a dropped
    /// node has no new number.
    ///
    /// Why: a reduction interns every flat equation and every
    /// intermediate of alias elimination, substitution and
    /// differentiation; of the 10,000-mass chain's 920,026 nodes the
    /// reduced system reaches 710,007. What is dropped would otherwise be kept
    /// (and walked by every pass over the whole pool) for as long as the
    /// system lives.
    pub fn retain(&mut self, roots: impl IntoIterator<Item = ExprId>) -> Renumbering {
        let n = self.nodes.len();
        // The index is made anew below: dropped first, so that the two are
        // never held at once.
        self.index = hashbrown::HashTable::new();
        let mut live = vec![false; n];
        for r in roots {
            live[r.0 as usize] = true;
        }
        // Children come before their parents: one pass down marks all.
        for i in (0..n).rev() {
            if live[i] {
                each_child(&self.nodes[i], |c| live[c.0 as usize] = true);
            }
        }
        let mut new_id = vec![u32::MAX; n];
        let mut kept = 0usize;
        for i in 0..n {
            if !live[i] {
                continue;
            }
            new_id[i] = kept as u32;
            let mut node = std::mem::replace(&mut self.nodes[i], Node::Time);
            renumber_children(&mut node, |c| ExprId(new_id[c.0 as usize]));
            self.nodes[kept] = node;
            kept += 1;
        }
        drop(live);
        // The vector keeps its allocation: shrunk, it would be copied
        // (both copies held at once), and the lowering that follows
        // interns more nodes into the room left.
        self.nodes.truncate(kept);
        // The nodes were distinct and the renumbering is one to one on the
        // kept ones: each is inserted once, no lookup needed.
        let mut index = hashbrown::HashTable::with_capacity(kept);
        for (i, node) in self.nodes.iter().enumerate() {
            let hash = hash_of(node);
            index.insert_unique(hash.table(), Entry { id: ExprId(i as u32), hash }, Entry::table);
        }
        self.index = index;
        Renumbering(new_id)
    }

    /// The value of a constant node.
    pub fn as_const(&self, e: ExprId) -> Option<f64> {
        match self.node(e) {
            Node::Const(b) => Some(f64::from_bits(*b)),
            _ => None,
        }
    }

    fn is(&self, e: ExprId, x: f64) -> bool {
        self.as_const(e) == Some(x)
    }

    // ------------------------------------------------------ constructors

    pub fn constant(&mut self, x: f64) -> ExprId {
        self.intern(Node::Const(bits(x)))
    }

    pub fn sym(&mut self, s: Sym) -> ExprId {
        self.intern(Node::Sym(s))
    }

    pub fn var(&mut self, v: VarId) -> ExprId {
        self.sym(Sym::new(v))
    }

    pub fn time(&mut self) -> ExprId {
        self.intern(Node::Time)
    }

    pub fn initial(&mut self) -> ExprId {
        self.intern(Node::Initial)
    }

    pub fn terminal(&mut self) -> ExprId {
        self.intern(Node::Terminal)
    }

    /// The start value of `v` (see [`Node::Start`]).
    pub fn start_of(&mut self, v: VarId) -> ExprId {
        self.intern(Node::Start(v))
    }

    /// `pre(v)` (see [`Node::Pre`]).
    pub fn pre(&mut self, v: VarId) -> ExprId {
        self.intern(Node::Pre(v))
    }

    /// A folded constant, unless folding would produce a non-finite value
    /// (then the operation is kept, so that evaluation reports it).
    fn folded(&mut self, x: f64) -> Option<ExprId> {
        x.is_finite().then(|| self.constant(x))
    }

    pub fn add(&mut self, a: ExprId, b: ExprId) -> ExprId {
        if let (Some(x), Some(y)) = (self.as_const(a), self.as_const(b)) {
            if let Some(c) = self.folded(x + y) {
                return c;
            }
        }
        if self.is(a, 0.0) {
            return b;
        }
        if self.is(b, 0.0) {
            return a;
        }
        // Constants go right: (x + c1) + c2 → x + (c1 + c2).
        if self.as_const(a).is_some() && self.as_const(b).is_none() {
            return self.add(b, a);
        }
        if let (Node::Add(p, q), Some(y)) = (self.node(a).clone(), self.as_const(b)) {
            if let Some(x) = self.as_const(q) {
                if let Some(c) = self.folded(x + y) {
                    return self.add(p, c);
                }
            }
        }
        // x + (-y) stays an addition of a negation; x + (-x) → 0 (exact for
        // every finite x).
        if let Node::Neg(n) = self.node(b) {
            if *n == a {
                return self.constant(0.0);
            }
        }
        if let Node::Neg(n) = self.node(a) {
            if *n == b {
                return self.constant(0.0);
            }
        }
        self.intern(Node::Add(a, b))
    }

    pub fn sub(&mut self, a: ExprId, b: ExprId) -> ExprId {
        let nb = self.neg(b);
        self.add(a, nb)
    }

    pub fn neg(&mut self, a: ExprId) -> ExprId {
        if let Some(x) = self.as_const(a) {
            return self.constant(-x);
        }
        match self.node(a) {
            Node::Neg(x) => *x,
            _ => self.intern(Node::Neg(a)),
        }
    }

    pub fn mul(&mut self, a: ExprId, b: ExprId) -> ExprId {
        if let (Some(x), Some(y)) = (self.as_const(a), self.as_const(b)) {
            if let Some(c) = self.folded(x * y) {
                return c;
            }
        }
        // 0*x → 0: exact for every finite x (the DAE's values are finite).
        if self.is(a, 0.0) || self.is(b, 0.0) {
            return self.constant(0.0);
        }
        if self.is(a, 1.0) {
            return b;
        }
        if self.is(b, 1.0) {
            return a;
        }
        if self.is(a, -1.0) {
            return self.neg(b);
        }
        if self.is(b, -1.0) {
            return self.neg(a);
        }
        // Constants go left: x*c → c*x; c1*(c2*x) → (c1*c2)*x.
        if self.as_const(b).is_some() && self.as_const(a).is_none() {
            return self.mul(b, a);
        }
        if let (Some(x), Node::Mul(p, q)) = (self.as_const(a), self.node(b).clone()) {
            if let Some(y) = self.as_const(p) {
                if let Some(c) = self.folded(x * y) {
                    return self.mul(c, q);
                }
            }
        }
        // Signs move out: (-x)*y → -(x*y).
        if let Node::Neg(x) = self.node(a).clone() {
            let m = self.mul(x, b);
            return self.neg(m);
        }
        if let Node::Neg(y) = self.node(b).clone() {
            let m = self.mul(a, y);
            return self.neg(m);
        }
        self.intern(Node::Mul(a, b))
    }

    /// `a / b`. No `x/x → 1`: that is wrong where `x = 0`.
    pub fn div(&mut self, a: ExprId, b: ExprId) -> ExprId {
        if let (Some(x), Some(y)) = (self.as_const(a), self.as_const(b)) {
            if y != 0.0 {
                if let Some(c) = self.folded(x / y) {
                    return c;
                }
            }
        }
        if self.is(b, 1.0) {
            return a;
        }
        if self.is(b, -1.0) {
            return self.neg(a);
        }
        if let Node::Neg(x) = self.node(a).clone() {
            let d = self.div(x, b);
            return self.neg(d);
        }
        self.intern(Node::Div(a, b))
    }

    pub fn pow(&mut self, a: ExprId, b: ExprId) -> ExprId {
        if let (Some(x), Some(y)) = (self.as_const(a), self.as_const(b)) {
            if let Some(c) = self.folded(x.powf(y)) {
                return c;
            }
        }
        if self.is(b, 1.0) {
            return a;
        }
        // x^0 = 1 for every x, as IEEE pow defines it.
        if self.is(b, 0.0) {
            return self.constant(1.0);
        }
        self.intern(Node::Pow(a, b))
    }

    pub fn call(&mut self, f: Func, args: Vec<ExprId>) -> ExprId {
        let consts: Option<Vec<f64>> = args.iter().map(|a| self.as_const(*a)).collect();
        if let Some(c) = consts {
            if let Some(e) = self.folded(f.apply(&c)) {
                return e;
            }
        }
        self.intern(Node::Call(f, args.into()))
    }

    /// A call of a function of the pool (its call site interned once).
    pub fn fn_call(&mut self, site: CallSite, args: Vec<ExprId>) -> ExprId {
        let k = match self.sites.iter().position(|s| *s == site) {
            Some(k) => k,
            None => {
                self.sites.push(site);
                self.sites.len() - 1
            }
        };
        let consts: Option<Vec<f64>> = args.iter().map(|a| self.as_const(*a)).collect();
        if let Some(c) = consts {
            // Constant arguments: the value now (a failure stays a call,
            // so that the run reports it where it happens).
            if let Some(e) = self.eval_site(k as u32, &c).ok().and_then(|v| self.folded(v)) {
                return e;
            }
        }
        self.intern(Node::FnCall(k as u32, args.into()))
    }

    /// The value of a call site on its arguments' scalars; NaN when the
    /// function fails (with why, for the caller that reports it).
    pub fn eval_site(&self, site: u32, args: &[f64]) -> Result<f64, crate::function::interp::Failure> {
        crate::function::interp::call_site(&self.functions, &self.sites[site as usize], args)
    }

    pub fn if_(&mut self, c: ExprId, a: ExprId, b: ExprId) -> ExprId {
        if a == b {
            return a;
        }
        match self.as_const(c) {
            Some(x) if x != 0.0 => a,
            Some(_) => b,
            None => self.intern(Node::If(c, a, b)),
        }
    }

    pub fn cmp(&mut self, op: Cmp, a: ExprId, b: ExprId) -> ExprId {
        if let (Some(x), Some(y)) = (self.as_const(a), self.as_const(b)) {
            return self.constant(compare(op, x, y) as i32 as f64);
        }
        self.intern(Node::Cmp(op, a, b))
    }

    pub fn and(&mut self, a: ExprId, b: ExprId) -> ExprId {
        match (self.as_const(a), self.as_const(b)) {
            (Some(0.0), _) | (_, Some(0.0)) => self.constant(0.0),
            (Some(_), _) => b,
            (_, Some(_)) => a,
            _ => self.intern(Node::And(a, b)),
        }
    }

    pub fn or(&mut self, a: ExprId, b: ExprId) -> ExprId {
        match (self.as_const(a), self.as_const(b)) {
            (Some(x), _) if x != 0.0 => self.constant(1.0),
            (_, Some(y)) if y != 0.0 => self.constant(1.0),
            (Some(_), _) => b,
            (_, Some(_)) => a,
            _ => self.intern(Node::Or(a, b)),
        }
    }

    pub fn not(&mut self, a: ExprId) -> ExprId {
        match self.as_const(a) {
            Some(x) => self.constant((x == 0.0) as i32 as f64),
            None => self.intern(Node::Not(a)),
        }
    }

    // ------------------------------------------------------ from the flat model

    /// Converts a flat expression. `der(x)` becomes the symbol `x'`, and
    /// `der(e)` of a compound expression its total time derivative.
    pub fn from_flat(&mut self, e: &FExpr, dep: &dyn TimeDependence) -> ExprId {
        match e {
            FExpr::Const(x) => self.constant(*x),
            FExpr::Bool(b) => self.constant(*b as i32 as f64),
            FExpr::Var(v) => self.var(*v),
            FExpr::Time => self.time(),
            FExpr::Initial => self.initial(),
            FExpr::Terminal => self.terminal(),
            FExpr::FnCall(call) => {
                let args: Vec<ExprId> = call.args.iter().map(|x| self.from_flat(x, dep)).collect();
                let site = CallSite {
                    func: call.func,
                    output: call.output,
                    element: call.element.clone(),
                    inputs: call.inputs.clone(),
                };
                self.fn_call(site, args)
            }
            FExpr::Der(x) => {
                let inner = self.from_flat(x, dep);
                self.time_derivative(inner, dep)
            }
            FExpr::Neg(x) => {
                let a = self.from_flat(x, dep);
                self.neg(a)
            }
            FExpr::Not(x) => {
                let a = self.from_flat(x, dep);
                self.not(a)
            }
            FExpr::Binary(op, a, b) => {
                let a = self.from_flat(a, dep);
                let b = self.from_flat(b, dep);
                match op {
                    FlatOp::Add => self.add(a, b),
                    FlatOp::Sub => self.sub(a, b),
                    FlatOp::Mul => self.mul(a, b),
                    FlatOp::Div => self.div(a, b),
                    FlatOp::Pow => self.pow(a, b),
                    FlatOp::Lt => self.cmp(Cmp::Lt, a, b),
                    FlatOp::Le => self.cmp(Cmp::Le, a, b),
                    FlatOp::Gt => self.cmp(Cmp::Gt, a, b),
                    FlatOp::Ge => self.cmp(Cmp::Ge, a, b),
                    FlatOp::Eq => self.cmp(Cmp::Eq, a, b),
                    FlatOp::Ne => self.cmp(Cmp::Ne, a, b),
                    FlatOp::And => self.and(a, b),
                    FlatOp::Or => self.or(a, b),
                }
            }
            FExpr::Call(f, args) => {
                let a: Vec<ExprId> = args.iter().map(|x| self.from_flat(x, dep)).collect();
                self.call(*f, a)
            }
            FExpr::If(c, a, b) => {
                let c = self.from_flat(c, dep);
                let a = self.from_flat(a, dep);
                let b = self.from_flat(b, dep);
                self.if_(c, a, b)
            }
            // `pre(v)` is a leaf of its own; `edge` and `change` are
            // written with it.
            FExpr::Event(op @ (EventOp::Pre | EventOp::Edge | EventOp::Change), args) => {
                let Some(x) = args.first() else { return self.constant(0.0) };
                let now = self.from_flat(x, dep);
                let before = match x {
                    FExpr::Var(v) => self.pre(*v),
                    // Flattening gives these operators a variable; anything
                    // else has no left limit of its own to hold.
                    _ => now,
                };
                match op {
                    EventOp::Pre => before,
                    // `edge(b)`: `b and not pre(b)`.
                    EventOp::Edge => {
                        let not_before = self.not(before);
                        self.and(now, not_before)
                    }
                    // `change(v)`: `v <> pre(v)`.
                    _ => self.cmp(Cmp::Ne, now, before),
                }
            }
            // Flattening lowered every `sample` (`flatten/samples.rs`).
            FExpr::Event(EventOp::Sample, _) => self.constant(0.0),
        }
    }

    // ------------------------------------------------------ analysis

    /// The symbols an expression depends on, sorted, without duplicates.
    pub fn symbols(&self, e: ExprId) -> Vec<Sym> {
        let mut out = Vec::new();
        // Only operations are remembered (a shared one is walked once);
        // a symbol reached twice is dropped by the dedup, and the other
        // leaves are skipped: the list `Seen` searches stays short.
        let mut seen = Seen::new();
        let mut stack = Vec::with_capacity(16);
        stack.push(e);
        while let Some(x) = stack.pop() {
            match self.node(x) {
                Node::Sym(s) => out.push(*s),
                n if n.is_leaf() => {}
                n => {
                    if seen.insert(x) {
                        each_child(n, |c| stack.push(c));
                    }
                }
            }
        }
        out.sort_unstable();
        out.dedup();
        out
    }

    /// Does `e` contain symbol `s`?
    pub fn contains(&self, e: ExprId, s: Sym) -> bool {
        self.any_node(e, |n| matches!(n, Node::Sym(t) if *t == s))
    }

    /// Numeric value; `value` gives each symbol's value (start values,
    /// found only in initial conditions, are NaN: see [`ExprPool::eval_with_starts`]).
    /// `initial()` is false (the integration's value).
    pub fn eval(&self, e: ExprId, value: &dyn Fn(Sym) -> f64, time: f64) -> f64 {
        let mut memo: Memo<f64> = Memo::new();
        self.eval_memo(e, &Leaves { value, start: &|_| f64::NAN, initial: false }, time, &mut memo)
    }

    /// Numeric value of an initial condition; `value` gives each symbol's
    /// value and `start` each [`Node::Start`]'s; `initial()` is true.
    pub fn eval_with_starts(
        &self,
        e: ExprId,
        value: &dyn Fn(Sym) -> f64,
        start: &dyn Fn(VarId) -> f64,
        time: f64,
    ) -> f64 {
        let mut memo: Memo<f64> = Memo::new();
        self.eval_memo(e, &Leaves { value, start, initial: true }, time, &mut memo)
    }

    fn eval_memo(&self, e: ExprId, leaves: &Leaves, t: f64, memo: &mut Memo<f64>) -> f64 {
        if let Some(v) = memo.get(&e) {
            return *v;
        }
        let ev = |x: ExprId, memo: &mut Memo<f64>| self.eval_memo(x, leaves, t, memo);
        let v = match self.node(e).clone() {
            Node::Const(b) => f64::from_bits(b),
            Node::Sym(s) => (leaves.value)(s),
            Node::Start(v) => (leaves.start)(v),
            // Before any event, the left limit is the start value (during
            // the initialization) or the value itself.
            Node::Pre(v) if leaves.initial => (leaves.start)(v),
            Node::Pre(v) => (leaves.value)(Sym::new(v)),
            Node::Time => t,
            Node::Initial => f64::from(u8::from(leaves.initial)),
            // Compile-time and initial-condition evaluations are before the end.
            Node::Terminal => 0.0,
            Node::Add(a, b) => ev(a, memo) + ev(b, memo),
            Node::Mul(a, b) => ev(a, memo) * ev(b, memo),
            Node::Div(a, b) => ev(a, memo) / ev(b, memo),
            Node::Pow(a, b) => ev(a, memo).powf(ev(b, memo)),
            Node::Neg(a) => -ev(a, memo),
            Node::Call(f, args) => {
                let xs: Vec<f64> = args.iter().map(|a| ev(*a, memo)).collect();
                f.apply(&xs)
            }
            Node::FnCall(site, args) => {
                let xs: Vec<f64> = args.iter().map(|a| ev(*a, memo)).collect();
                self.eval_site(site, &xs).unwrap_or(f64::NAN)
            }
            Node::If(c, a, b) => {
                if ev(c, memo) != 0.0 {
                    ev(a, memo)
                } else {
                    ev(b, memo)
                }
            }
            Node::Cmp(op, a, b) => compare(op, ev(a, memo), ev(b, memo)) as i32 as f64,
            Node::And(a, b) => ((ev(a, memo) != 0.0) && (ev(b, memo) != 0.0)) as i32 as f64,
            Node::Or(a, b) => ((ev(a, memo) != 0.0) || (ev(b, memo) != 0.0)) as i32 as f64,
            Node::Not(a) => (ev(a, memo) == 0.0) as i32 as f64,
        };
        memo.insert(e, v);
        v
    }

    // ------------------------------------------------------ differentiation

    /// ∂e/∂s, exact. Relations and discontinuous functions are treated as
    /// piecewise constant (derivative zero away from their jumps).
    pub fn diff(&mut self, e: ExprId, s: Sym) -> ExprId {
        let mut memo = Memo::new();
        let (zero, one) = (self.constant(0.0), self.constant(1.0));
        self.derive(
            e,
            &mut |_, _, node| match node {
                Node::Sym(t) if *t == s => Some(one),
                n if n.is_leaf() => Some(zero),
                _ => None,
            },
            &mut memo,
        )
    }

    /// `∂e/∂s` for each `s` of `syms`: the same expressions as
    /// [`ExprPool::diff`] gives one by one, found walking only the parts of
    /// `e` that contain `s` (a part without it has derivative zero, which
    /// `diff` finds by walking it). The Jacobian of a residual of `k`
    /// symbols is then about one walk of it, not `k`.
    pub fn partials(&mut self, e: ExprId, syms: &[Sym]) -> Vec<ExprId> {
        // One symbol: nothing to share. Past 64: more than the bits.
        if syms.len() < 2 || syms.len() > 64 {
            return syms.iter().map(|s| self.diff(e, *s)).collect();
        }
        // Per node of `e`: which of `syms` it contains, one bit each.
        let mut contains: rustc_hash::FxHashMap<ExprId, u64> = rustc_hash::FxHashMap::default();
        self.symbol_bits(e, syms, &mut contains);
        let (zero, one) = (self.constant(0.0), self.constant(1.0));
        (0..syms.len())
            .map(|j| {
                let (s, bit) = (syms[j], 1u64 << j);
                self.derive(
                    e,
                    &mut |_, id, node| match node {
                        _ if contains.get(&id).is_some_and(|b| b & bit == 0) => Some(zero),
                        Node::Sym(t) if *t == s => Some(one),
                        n if n.is_leaf() => Some(zero),
                        _ => None,
                    },
                    &mut Memo::new(),
                )
            })
            .collect()
    }

    /// The bits of `syms` that `e` contains, recorded for `e` and every
    /// node below it.
    fn symbol_bits(&self, e: ExprId, syms: &[Sym], contains: &mut rustc_hash::FxHashMap<ExprId, u64>) -> u64 {
        if let Some(b) = contains.get(&e) {
            return *b;
        }
        let mut bits = 0u64;
        match self.node(e) {
            Node::Sym(t) => {
                if let Some(j) = syms.iter().position(|s| s == t) {
                    bits = 1 << j;
                }
            }
            n => each_child(n, |c| bits |= self.symbol_bits(c, syms, contains)),
        }
        contains.insert(e, bits);
        bits
    }

    /// d e/dt by the chain rule: a time-varying symbol `x⁽ᵏ⁾` gives
    /// `x⁽ᵏ⁺¹⁾`, parameters give zero, `time` gives one.
    pub fn time_derivative(&mut self, e: ExprId, dep: &dyn TimeDependence) -> ExprId {
        let mut memo = Memo::new();
        self.time_mode = true;
        let (zero, one) = (self.constant(0.0), self.constant(1.0));
        let d = self.derive(
            e,
            &mut |pool, _, node| match node {
                Node::Sym(t) if dep.varies(*t) => Some(pool.sym(t.der())),
                Node::Time => Some(one),
                n if n.is_leaf() => Some(zero),
                _ => None,
            },
            &mut memo,
        );
        self.time_mode = false;
        d
    }

    /// Differentiation with the derivative of the leaves given by `leaf`
    /// (it returns `None` for inner nodes).
    fn derive(
        &mut self,
        e: ExprId,
        leaf: &mut dyn FnMut(&mut ExprPool, ExprId, &Node) -> Option<ExprId>,
        memo: &mut Memo<ExprId>,
    ) -> ExprId {
        if let Some(d) = memo.get(&e) {
            return *d;
        }
        let node = self.node(e).clone();
        if let Some(d) = leaf(self, e, &node) {
            memo.insert(e, d);
            return d;
        }
        let d = match node {
            Node::Const(_)
            | Node::Sym(_)
            | Node::Time
            | Node::Initial
            | Node::Terminal
            | Node::Start(_)
            | Node::Pre(_) => self.constant(0.0),
            Node::Cmp(..) | Node::And(..) | Node::Or(..) | Node::Not(_) => self.constant(0.0),
            Node::Add(a, b) => {
                let (da, db) = (self.derive(a, leaf, memo), self.derive(b, leaf, memo));
                self.add(da, db)
            }
            Node::Neg(a) => {
                let da = self.derive(a, leaf, memo);
                self.neg(da)
            }
            Node::Mul(a, b) => {
                let (da, db) = (self.derive(a, leaf, memo), self.derive(b, leaf, memo));
                let l = self.mul(da, b);
                let r = self.mul(a, db);
                self.add(l, r)
            }
            Node::Div(a, b) => {
                // (a/b)' = a'/b - a*b'/b²
                // Zero parts are skipped rather than built as `0/b`, which
                // must not be simplified (it is NaN where b = 0).
                let (da, db) = (self.derive(a, leaf, memo), self.derive(b, leaf, memo));
                let t1 = if self.is(da, 0.0) { self.constant(0.0) } else { self.div(da, b) };
                if self.is(db, 0.0) {
                    t1
                } else {
                    let two = self.constant(2.0);
                    let b2 = self.pow(b, two);
                    let num = self.mul(a, db);
                    let t2 = self.div(num, b2);
                    self.sub(t1, t2)
                }
            }
            Node::Pow(a, b) => {
                let (da, db) = (self.derive(a, leaf, memo), self.derive(b, leaf, memo));
                if self.is(db, 0.0) {
                    // (a^n)' = n*a^(n-1)*a'
                    let one = self.constant(1.0);
                    let nm1 = self.sub(b, one);
                    let p = self.pow(a, nm1);
                    let np = self.mul(b, p);
                    self.mul(np, da)
                } else {
                    // (a^b)' = a^b*(b'*log(a) + b*a'/a)
                    let ln = self.call(Func::Log, vec![a]);
                    let t1 = self.mul(db, ln);
                    let t2 = if self.is(da, 0.0) {
                        self.constant(0.0)
                    } else {
                        let q = self.div(da, a);
                        self.mul(b, q)
                    };
                    let s = self.add(t1, t2);
                    self.mul(e, s)
                }
            }
            Node::If(c, a, b) => {
                let (da, db) = (self.derive(a, leaf, memo), self.derive(b, leaf, memo));
                self.if_(c, da, db)
            }
            Node::Call(f, args) => self.derive_call(e, f, &args, leaf, memo),
            Node::FnCall(site, args) => self.derive_fn_call(site, &args, leaf, memo),
        };
        memo.insert(e, d);
        d
    }

    /// d f(x) = f_der(x, dx): the call of the function's derivative
    /// (`function::derivative`) with the arguments and their derivatives
    /// (of the Real inputs).
    fn derive_fn_call(
        &mut self,
        site: u32,
        args: &[ExprId],
        leaf: &mut dyn FnMut(&mut ExprPool, ExprId, &Node) -> Option<ExprId>,
        memo: &mut Memo<ExprId>,
    ) -> ExprId {
        let dargs: Vec<ExprId> = args.iter().map(|a| self.derive(*a, leaf, memo)).collect();
        if dargs.iter().all(|d| self.is(*d, 0.0)) {
            return self.constant(0.0);
        }
        let s = self.sites[site as usize].clone();
        let Some(output) = crate::function::derivative::derivative_output(self.functions.get(s.func), s.output) else {
            return self.constant(0.0);
        };
        // Time derivatives (index reduction) take the library's derivative
        // function; partial ones (Jacobians) the exact one of the body,
        // since `noDerivative` inputs do depend on the unknowns; an
        // external function has no body to differentiate: its annotated
        // derivative where it has one (else central differences).
        let callee = self.functions.get(s.func);
        let annotated = self.time_mode || (callee.external.is_some() && callee.derivative.is_some());
        let dfunc = match crate::function::derivative::derivative(&mut self.functions, s.func, annotated) {
            Ok(d) => d,
            Err(why) => {
                self.underivable.push(why);
                return self.constant(f64::NAN);
            }
        };
        // The derivative's inputs: the originals, then a derivative for
        // each Real one (of the same size; its default's derivative when
        // the original is left to its default).
        let with = self.functions.get(s.func).derivative_inputs(annotated);
        let mut inputs = s.inputs.clone();
        let mut all_args = args.to_vec();
        let mut offset = 0;
        let mut d_args = Vec::new();
        for (k, shape) in s.inputs.iter().enumerate() {
            let n = shape.as_ref().map_or(0, |sh| sh.iter().product::<usize>());
            if with[k] {
                inputs.push(shape.clone());
                d_args.extend_from_slice(&dargs[offset..offset + n]);
            }
            offset += n;
        }
        all_args.extend(d_args);
        let dsite = CallSite { func: dfunc, output, element: s.element, inputs };
        self.fn_call(dsite, all_args)
    }

    fn derive_call(
        &mut self,
        e: ExprId,
        f: Func,
        args: &[ExprId],
        leaf: &mut dyn FnMut(&mut ExprPool, ExprId, &Node) -> Option<ExprId>,
        memo: &mut Memo<ExprId>,
    ) -> ExprId {
        let x = args[0];
        let dx = self.derive(x, leaf, memo);
        // A function of arguments that do not vary does not vary.
        let mut all_zero = self.is(dx, 0.0);
        for a in &args[1..] {
            let d = self.derive(*a, leaf, memo);
            all_zero &= self.is(d, 0.0);
        }
        if all_zero {
            return self.constant(0.0);
        }
        let one = self.constant(1.0);
        let two = self.constant(2.0);
        // Outer derivative f'(x), multiplied by x' below.
        let outer = match f {
            Func::Sin => self.call(Func::Cos, vec![x]),
            Func::Cos => {
                let s = self.call(Func::Sin, vec![x]);
                self.neg(s)
            }
            Func::Tan => {
                // 1 + tan²
                let t2 = self.pow(e, two);
                self.add(one, t2)
            }
            Func::Asin | Func::Acos => {
                let x2 = self.pow(x, two);
                let r = self.sub(one, x2);
                let s = self.call(Func::Sqrt, vec![r]);
                let inv = self.div(one, s);
                if f == Func::Acos {
                    self.neg(inv)
                } else {
                    inv
                }
            }
            Func::Atan => {
                let x2 = self.pow(x, two);
                let d = self.add(one, x2);
                self.div(one, d)
            }
            Func::Sinh => self.call(Func::Cosh, vec![x]),
            Func::Cosh => self.call(Func::Sinh, vec![x]),
            Func::Tanh => {
                let t2 = self.pow(e, two);
                self.sub(one, t2)
            }
            Func::Exp => e,
            Func::Log => self.div(one, x),
            Func::Log10 => {
                let ln10 = self.constant(std::f64::consts::LN_10);
                let d = self.mul(ln10, x);
                self.div(one, d)
            }
            Func::Sqrt => {
                let d = self.mul(two, e);
                self.div(one, d)
            }
            Func::Abs => self.call(Func::Sign, vec![x]),
            Func::Sign | Func::Floor | Func::Ceil => self.constant(0.0),
            Func::NoEvent => one,
            Func::Atan2 => {
                // atan2(y, x)' = (x*y' - y*x')/(x² + y²)
                let (y, xx) = (args[0], args[1]);
                let dxx = self.derive(xx, leaf, memo);
                let a = self.mul(xx, dx);
                let b = self.mul(y, dxx);
                let num = self.sub(a, b);
                let y2 = self.pow(y, two);
                let x2 = self.pow(xx, two);
                let den = self.add(x2, y2);
                return self.div(num, den);
            }
            Func::Min | Func::Max => {
                let (a, b) = (args[0], args[1]);
                let db = self.derive(b, leaf, memo);
                let op = if f == Func::Min { Cmp::Lt } else { Cmp::Gt };
                let c = self.cmp(op, a, b);
                return self.if_(c, dx, db);
            }
            Func::Mod => {
                // mod(a, b) = a - floor(a/b)*b, floor piecewise constant.
                let (a, b) = (args[0], args[1]);
                let db = self.derive(b, leaf, memo);
                let q = self.div(a, b);
                let fl = self.call(Func::Floor, vec![q]);
                let t = self.mul(fl, db);
                return self.sub(dx, t);
            }
        };
        if f == Func::NoEvent {
            return self.call(Func::NoEvent, vec![dx]);
        }
        self.mul(outer, dx)
    }

    // ------------------------------------------------------ substitution and solving

    /// `e` with symbol `s` replaced by `by`.
    pub fn substitute(&mut self, e: ExprId, s: Sym, by: ExprId) -> ExprId {
        let mut memo = Memo::new();
        self.subst(
            e,
            &mut |node| match node {
                Node::Sym(t) if *t == s => Some(by),
                _ => None,
            },
            &mut memo,
        )
    }

    /// `e` with several symbols replaced at once (replacements are not
    /// themselves substituted again).
    pub fn substitute_all(&mut self, e: ExprId, map: &[(Sym, ExprId)]) -> ExprId {
        if map.is_empty() {
            return e;
        }
        let mut memo = Memo::new();
        self.subst(
            e,
            &mut |node| match node {
                Node::Sym(t) => map.iter().find(|(s, _)| s == t).map(|(_, by)| *by),
                _ => None,
            },
            &mut memo,
        )
    }

    /// As [`ExprPool::substitute_all`] with a hash map, for many symbols.
    pub fn substitute_map(&mut self, e: ExprId, map: &HashMap<Sym, ExprId>) -> ExprId {
        if map.is_empty() {
            return e;
        }
        let mut memo = Memo::new();
        self.subst(
            e,
            &mut |node| match node {
                Node::Sym(t) => map.get(t).copied(),
                _ => None,
            },
            &mut memo,
        )
    }

    /// `e` with every subexpression that is a key of `by` replaced by its
    /// value (replacements are not themselves replaced again): the
    /// inverse of a substitution, where `by` maps a substituted value back
    /// to its symbol.
    pub fn replace_subexpressions(&mut self, e: ExprId, by: &HashMap<Node, ExprId>) -> ExprId {
        if by.is_empty() {
            return e;
        }
        let mut memo = Memo::new();
        self.subst(e, &mut |node| by.get(node).copied(), &mut memo)
    }

    /// Does `e` read `initial()` or `terminal()` (so that its value
    /// differs between the initialization, the integration and the end)?
    pub fn contains_initial(&self, e: ExprId) -> bool {
        self.any_node(e, |n| matches!(n, Node::Initial | Node::Terminal))
    }

    /// Does `e` read a value held between events (`pre(...)`)?
    pub fn contains_pre(&self, e: ExprId) -> bool {
        self.any_node(e, |n| matches!(n, Node::Pre(_)))
    }

    /// Does `e` branch or compare (`if`, relations), or read values held
    /// between events or `initial()` — anything whose value an event can
    /// switch?
    pub fn contains_condition(&self, e: ExprId) -> bool {
        self.any_node(e, |n| matches!(n, Node::If(..) | Node::Cmp(..) | Node::Pre(_) | Node::Initial | Node::Terminal))
    }

    /// Does `e` depend on `time` directly?
    pub fn contains_time(&self, e: ExprId) -> bool {
        self.any_node(e, |n| matches!(n, Node::Time))
    }

    /// Does `e` have a node for which `leaf` holds (each node visited once)?
    fn any_node(&self, e: ExprId, leaf: impl Fn(&Node) -> bool) -> bool {
        let mut seen = Seen::new();
        let mut stack = vec![e];
        while let Some(x) = stack.pop() {
            if !seen.insert(x) {
                continue;
            }
            let n = self.node(x);
            if leaf(n) {
                return true;
            }
            each_child(n, |c| stack.push(c));
        }
        false
    }

    /// `e` with every node that `replace` gives a replacement for
    /// replaced (the replacement is not walked), rebuilt bottom-up.
    fn subst(
        &mut self,
        e: ExprId,
        replace: &mut dyn FnMut(&Node) -> Option<ExprId>,
        memo: &mut Memo<ExprId>,
    ) -> ExprId {
        if let Some(r) = memo.get(&e) {
            return *r;
        }
        let node = self.node(e).clone();
        if let Some(r) = replace(&node) {
            memo.insert(e, r);
            return r;
        }
        let mut s = |x: ExprId, pool: &mut ExprPool| pool.subst(x, replace, memo);
        // A node none of whose children change — every leaf `replace` left
        // alone among them — is itself (hash-consing: its constructor would
        // find it again), without a lookup; the children are memoized for
        // the rebuild below when one does change.
        let mut changed = false;
        each_child(&node, |c| changed |= s(c, self) != c);
        if !changed {
            memo.insert(e, e);
            return e;
        }
        let r = match node {
            Node::Const(_)
            | Node::Sym(_)
            | Node::Time
            | Node::Initial
            | Node::Terminal
            | Node::Start(_)
            | Node::Pre(_) => e,
            Node::Add(a, b) => {
                let (a, b) = (s(a, self), s(b, self));
                self.add(a, b)
            }
            Node::Mul(a, b) => {
                let (a, b) = (s(a, self), s(b, self));
                self.mul(a, b)
            }
            Node::Div(a, b) => {
                let (a, b) = (s(a, self), s(b, self));
                self.div(a, b)
            }
            Node::Pow(a, b) => {
                let (a, b) = (s(a, self), s(b, self));
                self.pow(a, b)
            }
            Node::Neg(a) => {
                let a = s(a, self);
                self.neg(a)
            }
            Node::Call(f, args) => {
                let a: Vec<ExprId> = args.iter().map(|x| s(*x, self)).collect();
                self.call(f, a)
            }
            Node::FnCall(site, args) => {
                let a: Vec<ExprId> = args.iter().map(|x| s(*x, self)).collect();
                self.intern(Node::FnCall(site, a.into()))
            }
            Node::If(c, a, b) => {
                let (c, a, b) = (s(c, self), s(a, self), s(b, self));
                self.if_(c, a, b)
            }
            Node::Cmp(op, a, b) => {
                let (a, b) = (s(a, self), s(b, self));
                self.cmp(op, a, b)
            }
            Node::And(a, b) => {
                let (a, b) = (s(a, self), s(b, self));
                self.and(a, b)
            }
            Node::Or(a, b) => {
                let (a, b) = (s(a, self), s(b, self));
                self.or(a, b)
            }
            Node::Not(a) => {
                let a = s(a, self);
                self.not(a)
            }
        };
        memo.insert(e, r);
        r
    }

    /// Solves `residual = 0` for `s` when `s` occurs linearly: writes the
    /// residual as `a*s + b` with `a = ∂r/∂s` free of `s`, and returns
    /// `-b/a` with `b = r|s=0`, plus the coefficient `a` (the caller must
    /// know `a ≠ 0` where the solution is used). `None` if `s` does not
    /// occur, or occurs non-linearly or inside an `if` condition.
    pub fn solve_linear(&mut self, residual: ExprId, s: Sym) -> Option<(ExprId, ExprId)> {
        if !self.contains(residual, s) || self.in_condition(residual, s) {
            return None;
        }
        let a = self.diff(residual, s);
        if self.contains(a, s) || self.is(a, 0.0) {
            return None;
        }
        let zero = self.constant(0.0);
        let b = self.substitute(residual, s, zero);
        let nb = self.neg(b);
        Some((self.div(nb, a), a))
    }

    /// Does `s` occur in a relation, a condition or a discontinuous
    /// function (where the derivative test for linearity does not hold)?
    fn in_condition(&self, e: ExprId, s: Sym) -> bool {
        let mut seen = Seen::new();
        let mut stack = vec![e];
        while let Some(x) = stack.pop() {
            if !seen.insert(x) {
                continue;
            }
            match self.node(x) {
                Node::If(c, a, b) => {
                    if self.contains(*c, s) {
                        return true;
                    }
                    stack.push(*a);
                    stack.push(*b);
                }
                Node::Cmp(..) | Node::And(..) | Node::Or(..) | Node::Not(_) => {
                    if self.contains(x, s) {
                        return true;
                    }
                }
                Node::Call(
                    Func::Abs | Func::Sign | Func::Floor | Func::Ceil | Func::Mod | Func::Min | Func::Max,
                    args,
                ) => {
                    if args.iter().any(|a| self.contains(*a, s)) {
                        return true;
                    }
                }
                n => each_child(n, |c| stack.push(c)),
            }
        }
        false
    }

    /// Modelica-like text; `name` names each symbol.
    pub fn text(&self, e: ExprId, name: &dyn Fn(Sym) -> String) -> String {
        let mut out = String::new();
        self.write(e, name, &mut out, 0);
        out
    }

    fn write(&self, e: ExprId, name: &dyn Fn(Sym) -> String, out: &mut String, min_prec: u8) {
        let prec = self.precedence(e);
        if prec < min_prec {
            out.push('(');
        }
        match self.node(e) {
            Node::Const(b) => out.push_str(&crate::fmt::fmt_num(f64::from_bits(*b))),
            Node::Sym(s) => {
                let mut n = name(Sym::new(s.var));
                for _ in 0..s.order {
                    n = format!("der({n})");
                }
                out.push_str(&n);
            }
            Node::Time => out.push_str("time"),
            Node::Initial => out.push_str("initial()"),
            Node::Terminal => out.push_str("terminal()"),
            Node::Start(v) => {
                out.push_str("start(");
                out.push_str(&name(Sym::new(*v)));
                out.push(')');
            }
            Node::Pre(v) => {
                out.push_str("pre(");
                out.push_str(&name(Sym::new(*v)));
                out.push(')');
            }
            Node::Add(a, b) => {
                self.write(*a, name, out, 5);
                if let Node::Neg(nb) = self.node(*b) {
                    out.push_str(" - ");
                    self.write(*nb, name, out, 6);
                } else {
                    out.push_str(" + ");
                    self.write(*b, name, out, 5);
                }
            }
            Node::Mul(a, b) => {
                self.write(*a, name, out, 6);
                out.push('*');
                self.write(*b, name, out, 7);
            }
            Node::Div(a, b) => {
                self.write(*a, name, out, 6);
                out.push('/');
                self.write(*b, name, out, 7);
            }
            Node::Pow(a, b) => {
                self.write(*a, name, out, 9);
                out.push('^');
                self.write(*b, name, out, 9);
            }
            Node::Neg(a) => {
                out.push('-');
                self.write(*a, name, out, 6);
            }
            Node::Call(f, args) => {
                out.push_str(f.name());
                out.push('(');
                for (i, a) in args.iter().enumerate() {
                    if i > 0 {
                        out.push_str(", ");
                    }
                    self.write(*a, name, out, 0);
                }
                out.push(')');
            }
            Node::FnCall(site, args) => {
                let site = &self.sites[*site as usize];
                out.push_str(&self.functions.get(site.func).name);
                out.push('(');
                for (i, a) in args.iter().enumerate() {
                    if i > 0 {
                        out.push_str(", ");
                    }
                    self.write(*a, name, out, 0);
                }
                out.push(')');
                if site.output > 0 {
                    out.push_str(&format!(".output{}", site.output + 1));
                }
                if !site.element.is_empty() {
                    let idx: Vec<String> = site.element.iter().map(|i| (i + 1).to_string()).collect();
                    out.push_str(&format!("[{}]", idx.join(",")));
                }
            }
            Node::If(c, a, b) => {
                out.push_str("if ");
                self.write(*c, name, out, 0);
                out.push_str(" then ");
                self.write(*a, name, out, 0);
                out.push_str(" else ");
                self.write(*b, name, out, 0);
            }
            Node::Cmp(op, a, b) => {
                self.write(*a, name, out, 5);
                out.push_str(match op {
                    Cmp::Lt => " < ",
                    Cmp::Le => " <= ",
                    Cmp::Gt => " > ",
                    Cmp::Ge => " >= ",
                    Cmp::Eq => " == ",
                    Cmp::Ne => " <> ",
                });
                self.write(*b, name, out, 5);
            }
            Node::And(a, b) => {
                self.write(*a, name, out, 2);
                out.push_str(" and ");
                self.write(*b, name, out, 3);
            }
            Node::Or(a, b) => {
                self.write(*a, name, out, 1);
                out.push_str(" or ");
                self.write(*b, name, out, 2);
            }
            Node::Not(a) => {
                out.push_str("not ");
                self.write(*a, name, out, 4);
            }
        }
        if prec < min_prec {
            out.push(')');
        }
    }

    fn precedence(&self, e: ExprId) -> u8 {
        match self.node(e) {
            Node::If(..) => 0,
            Node::Or(..) => 1,
            Node::And(..) => 2,
            Node::Not(_) => 3,
            Node::Cmp(..) => 4,
            Node::Add(..) | Node::Neg(_) => 5,
            Node::Mul(..) | Node::Div(..) => 6,
            Node::Pow(..) => 8,
            Node::Const(b) if f64::from_bits(*b) < 0.0 => 5,
            _ => 10,
        }
    }
}

fn compare(op: Cmp, x: f64, y: f64) -> bool {
    match op {
        Cmp::Lt => x < y,
        Cmp::Le => x <= y,
        Cmp::Gt => x > y,
        Cmp::Ge => x >= y,
        Cmp::Eq => x == y,
        Cmp::Ne => x != y,
    }
}

/// Calls `f` on each operand of a node, in order, without allocating (the
/// traversals of a large model's pool visit millions of nodes).
pub fn each_child(n: &Node, mut f: impl FnMut(ExprId)) {
    match n {
        Node::Const(_) | Node::Sym(_) | Node::Time | Node::Initial | Node::Terminal | Node::Start(_) | Node::Pre(_) => {
        }
        Node::Neg(a) | Node::Not(a) => f(*a),
        Node::Add(a, b)
        | Node::Mul(a, b)
        | Node::Div(a, b)
        | Node::Pow(a, b)
        | Node::Cmp(_, a, b)
        | Node::And(a, b)
        | Node::Or(a, b) => {
            f(*a);
            f(*b);
        }
        Node::If(c, a, b) => {
            f(*c);
            f(*a);
            f(*b);
        }
        Node::Call(_, args) | Node::FnCall(_, args) => args.iter().copied().for_each(f),
    }
}

/// Replaces each operand `c` of a node by `f(c)`, in order.
fn renumber_children(n: &mut Node, mut f: impl FnMut(ExprId) -> ExprId) {
    match n {
        Node::Const(_) | Node::Sym(_) | Node::Time | Node::Initial | Node::Terminal | Node::Start(_) | Node::Pre(_) => {
        }
        Node::Neg(a) | Node::Not(a) => *a = f(*a),
        Node::Add(a, b)
        | Node::Mul(a, b)
        | Node::Div(a, b)
        | Node::Pow(a, b)
        | Node::Cmp(_, a, b)
        | Node::And(a, b)
        | Node::Or(a, b) => {
            *a = f(*a);
            *b = f(*b);
        }
        Node::If(c, a, b) => {
            *c = f(*c);
            *a = f(*a);
            *b = f(*b);
        }
        Node::Call(_, args) | Node::FnCall(_, args) => args.iter_mut().for_each(|a| *a = f(*a)),
    }
}

/// How [`ExprPool::retain`] renumbered the pool's nodes.
pub struct Renumbering(Vec<u32>);

impl Renumbering {
    /// The new id of a node that was kept.
    ///
    /// Panics for a dropped node's id: a caller that maps an id it did not
    /// give as a root (or reach from one) has a bug that would otherwise
    /// read another expression.
    pub fn get(&self, e: ExprId) -> ExprId {
        let new = self.0[e.0 as usize];
        assert!(new != u32::MAX, "expression {} was dropped from the pool", e.0);
        ExprId(new)
    }
}

/// The operands of a node.
pub fn children(n: &Node) -> Vec<ExprId> {
    let mut out = Vec::new();
    each_child(n, |c| out.push(c));
    out
}
