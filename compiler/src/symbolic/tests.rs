//! The symbolic core against independent references: direct floating-point
//! evaluation of unsimplified trees, central finite differences, and
//! derivatives worked out by hand.

use super::*;
use proptest::prelude::*;

/// An unsimplified expression over three variables, evaluated directly.
#[derive(Clone, Debug)]
enum Raw {
    C(f64),
    X(usize),
    Add(Box<Raw>, Box<Raw>),
    Sub(Box<Raw>, Box<Raw>),
    Mul(Box<Raw>, Box<Raw>),
    Div(Box<Raw>, Box<Raw>),
    PowC(Box<Raw>, i32),
    Neg(Box<Raw>),
    F(Func, Box<Raw>),
}

fn eval_raw(r: &Raw, x: &[f64]) -> f64 {
    match r {
        Raw::C(c) => *c,
        Raw::X(i) => x[*i],
        Raw::Add(a, b) => eval_raw(a, x) + eval_raw(b, x),
        Raw::Sub(a, b) => eval_raw(a, x) - eval_raw(b, x),
        Raw::Mul(a, b) => eval_raw(a, x) * eval_raw(b, x),
        Raw::Div(a, b) => eval_raw(a, x) / eval_raw(b, x),
        Raw::PowC(a, n) => eval_raw(a, x).powf(*n as f64),
        Raw::Neg(a) => -eval_raw(a, x),
        Raw::F(f, a) => f.apply(&[eval_raw(a, x)]),
    }
}

/// Is every intermediate value of `r` at `x` finite? The simplifier is
/// exact for finite values only (`0*x → 0`), and a derivative through an
/// infinite intermediate (`atan(1/0)`) has no meaning.
fn all_finite(r: &Raw, x: &[f64]) -> bool {
    let here = eval_raw(r, x).is_finite();
    here && match r {
        Raw::C(_) | Raw::X(_) => true,
        Raw::Add(a, b) | Raw::Sub(a, b) | Raw::Mul(a, b) | Raw::Div(a, b) => all_finite(a, x) && all_finite(b, x),
        Raw::PowC(a, _) | Raw::Neg(a) | Raw::F(_, a) => all_finite(a, x),
    }
}

fn build(p: &mut ExprPool, r: &Raw) -> ExprId {
    match r {
        Raw::C(c) => p.constant(*c),
        Raw::X(i) => p.var(VarId(*i as u32)),
        Raw::Add(a, b) => {
            let (a, b) = (build(p, a), build(p, b));
            p.add(a, b)
        }
        Raw::Sub(a, b) => {
            let (a, b) = (build(p, a), build(p, b));
            p.sub(a, b)
        }
        Raw::Mul(a, b) => {
            let (a, b) = (build(p, a), build(p, b));
            p.mul(a, b)
        }
        Raw::Div(a, b) => {
            let (a, b) = (build(p, a), build(p, b));
            p.div(a, b)
        }
        Raw::PowC(a, n) => {
            let a = build(p, a);
            let n = p.constant(*n as f64);
            p.pow(a, n)
        }
        Raw::Neg(a) => {
            let a = build(p, a);
            p.neg(a)
        }
        Raw::F(f, a) => {
            let a = build(p, a);
            p.call(*f, vec![a])
        }
    }
}

fn raw() -> impl Strategy<Value = Raw> {
    let leaf = prop_oneof![
        prop_oneof![Just(0.0), Just(1.0), Just(-1.0), Just(2.0), -3.0..3.0f64].prop_map(Raw::C),
        (0usize..3).prop_map(Raw::X),
    ];
    leaf.prop_recursive(5, 40, 2, |inner| {
        let f = proptest::sample::select(vec![Func::Sin, Func::Cos, Func::Exp, Func::Atan, Func::Tanh, Func::Sinh]);
        prop_oneof![
            (inner.clone(), inner.clone()).prop_map(|(a, b)| Raw::Add(Box::new(a), Box::new(b))),
            (inner.clone(), inner.clone()).prop_map(|(a, b)| Raw::Sub(Box::new(a), Box::new(b))),
            (inner.clone(), inner.clone()).prop_map(|(a, b)| Raw::Mul(Box::new(a), Box::new(b))),
            (inner.clone(), inner.clone()).prop_map(|(a, b)| Raw::Div(Box::new(a), Box::new(b))),
            (inner.clone(), 0i32..4).prop_map(|(a, n)| Raw::PowC(Box::new(a), n)),
            inner.clone().prop_map(|a| Raw::Neg(Box::new(a))),
            (f, inner).prop_map(|(f, a)| Raw::F(f, Box::new(a))),
        ]
    })
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

fn point() -> impl Strategy<Value = [f64; 3]> {
    [-2.0..2.0f64, -2.0..2.0f64, -2.0..2.0f64]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    /// Simplification never changes a value where the original is finite.
    #[test]
    fn simplification_preserves_values(r in raw(), x in point()) {
        let want = eval_raw(&r, &x);
        prop_assume!(all_finite(&r, &x) && want.abs() < 1e8);
        let mut p = ExprPool::new();
        let e = build(&mut p, &r);
        let got = p.eval(e, &|s| x[s.var.0 as usize], 0.0);
        prop_assert!(close(got, want, 1e-9), "{got} vs {want}");
    }

    /// Dropping the nodes that some expressions do not reach changes none
    /// of the kept ones: the same text and value, found again by the
    /// index (interning one anew gives its new id, no new node), and the
    /// pool holds nothing those expressions do not reach.
    #[test]
    fn retaining_some_expressions_keeps_them_whole(
        rs in proptest::collection::vec(raw(), 1..8),
        keep in proptest::collection::vec(any::<bool>(), 8),
        x in point(),
    ) {
        let mut p = ExprPool::new();
        let ids: Vec<ExprId> = rs.iter().map(|r| build(&mut p, r)).collect();
        let name = |s: Sym| format!("x{}", s.var.0);
        let value = |s: Sym| x[s.var.0 as usize];
        let kept: Vec<usize> = (0..ids.len()).filter(|i| keep[*i]).collect();
        let before: Vec<(String, u64)> =
            kept.iter().map(|&i| (p.text(ids[i], &name), p.eval(ids[i], &value, 0.0).to_bits())).collect();
        let inserted = p.insertions();
        let renumbering = p.retain(kept.iter().map(|&i| ids[i]));
        let new_ids: Vec<ExprId> = kept.iter().map(|&i| renumbering.get(ids[i])).collect();
        for (k, &e) in new_ids.iter().enumerate() {
            prop_assert_eq!(&p.text(e, &name), &before[k].0);
            prop_assert_eq!(p.eval(e, &value, 0.0).to_bits(), before[k].1);
        }
        let mut reached = vec![false; p.len()];
        for &e in &new_ids {
            reached[e.0 as usize] = true;
        }
        for i in (0..p.len()).rev() {
            prop_assert!(reached[i], "node {} of {} is reached by no kept expression", i, p.len());
            each_child(p.node(ExprId(i as u32)), |c| {
                assert!(c.0 < i as u32, "a child after its parent");
                reached[c.0 as usize] = true;
            });
        }
        let len = p.len();
        for i in 0..len {
            let node = p.node(ExprId(i as u32)).clone();
            prop_assert_eq!(p.intern(node), ExprId(i as u32), "a kept node is not found by the index");
        }
        prop_assert_eq!(p.len(), len, "a kept node interned again made a new one");
        prop_assert_eq!(p.insertions(), inserted, "nothing new was inserted");
        for (k, &i) in kept.iter().enumerate() {
            prop_assert_eq!(build(&mut p, &rs[i]), new_ids[k]);
        }
    }

    /// `partials` gives, for every symbol asked (those of the expression,
    /// in any order, and one it does not contain), the very expression
    /// `diff` gives: the same node of the pool.
    #[test]
    fn partials_are_the_derivatives_one_by_one(r in raw(), order in proptest::sample::subsequence(vec![0u32, 1, 2, 3], 0..=4)) {
        let mut p = ExprPool::new();
        let e = build(&mut p, &r);
        let syms: Vec<Sym> = order.iter().rev().map(|v| Sym::new(VarId(*v))).collect();
        let all = p.partials(e, &syms);
        let one_by_one: Vec<ExprId> = syms.iter().map(|s| p.diff(e, *s)).collect();
        prop_assert_eq!(all, one_by_one);
    }

    /// ∂e/∂x agrees with a central finite difference.
    #[test]
    fn derivatives_match_finite_differences(r in raw(), x in point(), k in 0usize..3) {
        let f = |xs: &[f64]| eval_raw(&r, xs);
        let f0 = f(&x);
        prop_assume!(all_finite(&r, &x) && f0.abs() < 1e4);
        let h = 1e-5;
        let (mut xp, mut xm) = (x, x);
        xp[k] += h;
        xm[k] -= h;
        let fd = (f(&xp) - f(&xm)) / (2.0 * h);
        // Stay away from poles and kinks, where a difference quotient says nothing.
        let h2 = 1e-3;
        let (mut xp2, mut xm2) = (x, x);
        xp2[k] += h2;
        xm2[k] -= h2;
        let fd2 = (f(&xp2) - f(&xm2)) / (2.0 * h2);
        prop_assume!(fd.is_finite() && fd.abs() < 1e4 && close(fd, fd2, 1e-2));
        let mut p = ExprPool::new();
        let e = build(&mut p, &r);
        let d = p.diff(e, Sym::new(VarId(k as u32)));
        let got = p.eval(d, &|s| x[s.var.0 as usize], 0.0);
        prop_assert!(close(got, fd, 1e-5), "d/dx{k}: {got} vs finite difference {fd}");
    }

    /// Solving a*x + b = 0 for x, with a and b free of x, gives -b/a.
    #[test]
    fn linear_solve_is_exact(a in raw(), b in raw(), x in point()) {
        let mut p = ExprPool::new();
        let x0 = Sym::new(VarId(0));
        // Keep x0 out of a and b by evaluating them over x1, x2 only.
        let sub = |r: &Raw, p: &mut ExprPool| {
            let e = build(p, r);
            let one = p.var(VarId(1));
            p.substitute(e, x0, one)
        };
        let (ea, eb) = (sub(&a, &mut p), sub(&b, &mut p));
        let xs = p.var(VarId(0));
        let ax = p.mul(ea, xs);
        let residual = p.add(ax, eb);
        let vals = |s: Sym| x[s.var.0 as usize];
        let av = p.eval(ea, &vals, 0.0);
        let bv = p.eval(eb, &vals, 0.0);
        prop_assume!(av.is_finite() && bv.is_finite() && av.abs() > 1e-3 && bv.abs() < 1e6);
        match p.solve_linear(residual, x0) {
            Some((sol, _)) => {
                let got = p.eval(sol, &vals, 0.0);
                prop_assert!(close(got, -bv / av, 1e-9), "{got} vs {}", -bv / av);
            }
            // Only when the coefficient simplified to a constant zero.
            None => prop_assert!(p.is(ea, 0.0)),
        }
    }
}

#[test]
fn equal_expressions_share_one_node() {
    let mut p = ExprPool::new();
    let build = |p: &mut ExprPool| {
        let x = p.var(VarId(0));
        let y = p.var(VarId(1));
        let s = p.call(Func::Sin, vec![y]);
        let m = p.mul(x, s);
        p.add(m, x)
    };
    let a = build(&mut p);
    let n = p.len();
    let b = build(&mut p);
    assert_eq!(a, b);
    assert_eq!(p.len(), n, "no new nodes for an expression already present");
}

/// A node is 24 bytes (a call's operands are a boxed slice, not a `Vec`
/// with its capacity) and an index entry 8 (its id and hash): the pool
/// holds about 90 nodes per mass of a chain.
#[test]
fn nodes_and_index_entries_stay_small() {
    assert_eq!(std::mem::size_of::<Node>(), 24);
    assert_eq!(std::mem::size_of::<Entry>(), 8);
}

/// The index keeps each node's hash and grows by it (without hashing its
/// nodes again): after the table has grown many times, every node is
/// still found, the same node, and different nodes stay different —
/// also a pool loaded from its serialized form, whose index is rebuilt.
#[test]
fn nodes_are_found_again_after_the_index_has_grown() {
    let mut p = ExprPool::new();
    let build = |p: &mut ExprPool, i: u32| {
        let x = p.var(VarId(i));
        let c = p.constant(f64::from(i) + 0.5);
        let m = p.mul(c, x);
        let s = p.call(Func::Sin, vec![m]);
        p.add(s, x)
    };
    let first: Vec<ExprId> = (0..40_000).map(|i| build(&mut p, i)).collect();
    let n = p.len();
    assert_eq!(n, 5 * 40_000, "five distinct nodes per expression");
    let again: Vec<ExprId> = (0..40_000).map(|i| build(&mut p, i)).collect();
    assert_eq!(first, again);
    assert_eq!(p.len(), n, "nothing interned twice");
    let mut loaded: ExprPool = serde_json::from_str(&serde_json::to_string(&p).unwrap()).unwrap();
    let from_loaded: Vec<ExprId> = (0..40_000).map(|i| build(&mut loaded, i)).collect();
    assert_eq!(first, from_loaded);
    assert_eq!(loaded.len(), n);
}
#[test]
fn sound_simplifications_only() {
    let mut p = ExprPool::new();
    let x = p.var(VarId(0));
    // x/x is not 1 where x = 0: it must stay a division.
    let q = p.div(x, x);
    assert!(matches!(p.node(q), Node::Div(..)));
    let zero = p.constant(0.0);
    let one = p.constant(1.0);
    let x0 = p.add(x, zero);
    assert_eq!(x0, x);
    let x1 = p.mul(one, x);
    assert_eq!(x1, x);
    let nn = p.neg(x);
    let back = p.neg(nn);
    assert_eq!(back, x);
    let diff = p.sub(x, x);
    assert_eq!(p.as_const(diff), Some(0.0));
    // Folding that would overflow is not done.
    let big = p.constant(1e308);
    let prod = p.mul(big, big);
    assert!(p.as_const(prod).is_none());
}

/// The Cartesian pendulum's constraint, differentiated twice by hand:
/// d/dt (x² + y² - L²) = 2x·x' + 2y·y',
/// d²/dt² = 2x'² + 2x·x'' + 2y'² + 2y·y''  (L is a parameter).
#[test]
fn time_derivatives_of_the_pendulum_constraint() {
    let mut p = ExprPool::new();
    let (xv, yv, lv) = (VarId(0), VarId(1), VarId(2));
    let dep = |s: Sym| s.var != lv;
    let two = p.constant(2.0);
    let x = p.var(xv);
    let y = p.var(yv);
    let l = p.var(lv);
    let x2 = p.pow(x, two);
    let y2 = p.pow(y, two);
    let l2 = p.pow(l, two);
    let s = p.add(x2, y2);
    let g = p.sub(s, l2);
    let g1 = p.time_derivative(g, &dep);
    let g2 = p.time_derivative(g1, &dep);
    let syms: Vec<Sym> = p.symbols(g2);
    assert!(syms.contains(&Sym { var: xv, order: 2 }) && syms.contains(&Sym { var: yv, order: 2 }));
    assert!(!syms.iter().any(|s| s.var == lv), "L is a parameter: {syms:?}");
    for (vals, t) in [([0.3, -0.8, 1.0, 0.5, 0.2, -1.0, 2.0], 0.0), ([1.5, 0.1, 2.0, -0.7, 0.9, 0.3, -0.4], 1.0)] {
        // vals: x, y, L, x', y', x'', y''
        let value = |s: Sym| match (s.var.0, s.order) {
            (0, 0) => vals[0],
            (1, 0) => vals[1],
            (2, 0) => vals[2],
            (0, 1) => vals[3],
            (1, 1) => vals[4],
            (0, 2) => vals[5],
            (1, 2) => vals[6],
            other => panic!("unexpected symbol {other:?}"),
        };
        let [x, y, _, dx, dy, ddx, ddy] = vals;
        let want1 = 2.0 * x * dx + 2.0 * y * dy;
        let want2 = 2.0 * dx * dx + 2.0 * x * ddx + 2.0 * dy * dy + 2.0 * y * ddy;
        assert!(close(p.eval(g1, &value, t), want1, 1e-14));
        assert!(close(p.eval(g2, &value, t), want2, 1e-14));
    }
}

#[test]
fn flat_der_becomes_derivative_symbols() {
    let mut p = ExprPool::new();
    let dep = |_: Sym| true;
    let (x, y) = (VarId(0), VarId(1));
    let ddx = FExpr::Der(Box::new(FExpr::Der(Box::new(FExpr::Var(x)))));
    let e = p.from_flat(&ddx, &dep);
    assert_eq!(p.node(e), &Node::Sym(Sym { var: x, order: 2 }));
    // der(x*y) = der(x)*y + x*der(y); der(time) = 1.
    let prod = FExpr::Der(Box::new(FExpr::binary(FlatOp::Mul, FExpr::Var(x), FExpr::Var(y))));
    let e = p.from_flat(&prod, &dep);
    let value = |s: Sym| match (s.var.0, s.order) {
        (0, 0) => 2.0,
        (1, 0) => 3.0,
        (0, 1) => 5.0,
        (1, 1) => 7.0,
        _ => f64::NAN,
    };
    assert_eq!(p.eval(e, &value, 0.0), 5.0 * 3.0 + 2.0 * 7.0);
    let t = p.from_flat(&FExpr::Der(Box::new(FExpr::Time)), &dep);
    assert_eq!(p.as_const(t), Some(1.0));
}

#[test]
fn nonlinear_occurrences_are_not_solved() {
    let mut p = ExprPool::new();
    let xs = Sym::new(VarId(0));
    let x = p.var(VarId(0));
    let y = p.var(VarId(1));
    let two = p.constant(2.0);
    let zero = p.constant(0.0);
    let cases = [
        p.pow(x, two),
        p.call(Func::Sin, vec![x]),
        p.mul(x, x),
        p.div(y, x),
        {
            let c = p.cmp(Cmp::Gt, x, zero);
            p.if_(c, x, y)
        },
        p.call(Func::Abs, vec![x]),
        y,
    ];
    for e in cases {
        assert!(p.solve_linear(e, xs).is_none(), "{}", p.text(e, &|s| format!("v{}", s.var.0)));
    }
    // x*y + sin(y) = 0 is linear in x: x = -sin(y)/y.
    let xy = p.mul(x, y);
    let sy = p.call(Func::Sin, vec![y]);
    let r = p.add(xy, sy);
    let (sol, coeff) = p.solve_linear(r, xs).expect("linear in x");
    assert_eq!(coeff, y);
    let v = |s: Sym| if s.var.0 == 1 { 0.7 } else { f64::NAN };
    assert!(close(p.eval(sol, &v, 0.0), -(0.7f64.sin()) / 0.7, 1e-15));
}

#[test]
fn text_round_trips_precedence() {
    let mut p = ExprPool::new();
    let x = p.var(VarId(0));
    let y = p.var(VarId(1));
    let s = p.add(x, y);
    let d = p.sub(x, y);
    let m = p.mul(s, d);
    let dx = p.sym(Sym { var: VarId(0), order: 1 });
    let e = p.div(m, dx);
    let name = |s: Sym| ["x", "y"][s.var.0 as usize].to_string();
    assert_eq!(p.text(e, &name), "(x + y)*(x - y)/der(x)");
}

/// Past 64 symbols (and for one) `partials` takes each derivative on its
/// own: still the derivatives, in the order asked.
#[test]
fn partials_of_many_symbols_are_the_derivatives() {
    let mut p = ExprPool::new();
    let mut e = p.constant(0.0);
    for i in 0..70u32 {
        let c = p.constant(f64::from(i) + 1.0);
        let x = p.var(VarId(i));
        let sq = p.mul(x, x);
        let term = p.mul(c, sq);
        e = p.add(e, term);
    }
    let syms: Vec<Sym> = (0..70).rev().map(|i| Sym::new(VarId(i))).collect();
    let all = p.partials(e, &syms);
    for (k, s) in syms.iter().enumerate() {
        // ∂/∂x_i of (i+1)·x_i² is 2(i+1)·x_i: at x = 1, 2(i+1).
        let at_one = p.eval(all[k], &|_| 1.0, 0.0);
        assert_eq!(at_one, 2.0 * (f64::from(s.var.0) + 1.0));
        assert_eq!(all[k], p.diff(e, *s));
    }
}
