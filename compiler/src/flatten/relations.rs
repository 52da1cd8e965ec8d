//! Relations on `floor`/`integer`/`ceil` of an expression against an
//! integer-valued one, as relations on the expression itself:
//! `floor(x) > k` is `x >= k + 1` for an integer `k` (MSL's `Pulse` counts
//! its periods with `integer((time - startTime)/period) > pre(count)`).
//! The same truth value everywhere; but its root function, `x − (k + 1)`,
//! is continuous, where `floor(x) − k` jumps from 0 to 1: an integrator
//! locates a root of the first exactly, and may miss the second's, which
//! is zero before the jump.
//!
//! In: the flat model after flattening. Out: the same model with those
//! relations rewritten in its equations, initial equations, asserts and
//! `when`s (`FlatModel::expressions_mut`). Must not: rewrite a relation whose other side is not
//! integer-valued for certain (Integer variables, their `pre`, integer
//! constants, and sums, differences, products and negations of them), or
//! `==` and `<>`.

use super::flat::*;
use crate::builtins::Func;

/// Rewrites the model's relations on `floor`, `integer` and `ceil`.
pub(super) fn continuous_relations(model: &mut FlatModel) {
    let types: Vec<ScalarType> = model.variables.iter().map(|v| v.ty).collect();
    model.expressions_mut(&mut |e, _| {
        e.rewrite_up(&mut |x| {
            if let FExpr::Binary(op, a, b) = x {
                if let Some(r) = on_rounded(*op, a, b, &types) {
                    *x = r;
                }
            }
        })
    });
}

/// `round(x) op k` (or `k op round(x)`) as a relation on `x`, for
/// `round` = floor or ceil and an integer-valued `k`.
fn on_rounded(op: BinOp, a: &FExpr, b: &FExpr, types: &[ScalarType]) -> Option<FExpr> {
    let (op, rounded, k) = match (a, b) {
        (FExpr::Call(f @ (Func::Floor | Func::Ceil), x), k) if integer_valued(k, types) => (op, (*f, &x[0]), k),
        (k, FExpr::Call(f @ (Func::Floor | Func::Ceil), x)) if integer_valued(k, types) => {
            (mirror(op)?, (*f, &x[0]), k)
        }
        _ => return None,
    };
    let (f, x) = rounded;
    let shifted = |d: f64| FExpr::binary(BinOp::Add, k.clone(), FExpr::Const(d));
    let (op, rhs) = match (f, op) {
        // floor(x) > k ⟺ x ≥ k + 1; floor(x) ≥ k ⟺ x ≥ k;
        // floor(x) < k ⟺ x < k; floor(x) ≤ k ⟺ x < k + 1.
        (Func::Floor, BinOp::Gt) => (BinOp::Ge, shifted(1.0)),
        (Func::Floor, BinOp::Ge) => (BinOp::Ge, k.clone()),
        (Func::Floor, BinOp::Lt) => (BinOp::Lt, k.clone()),
        (Func::Floor, BinOp::Le) => (BinOp::Lt, shifted(1.0)),
        // ceil(x) > k ⟺ x > k; ceil(x) ≥ k ⟺ x > k − 1;
        // ceil(x) < k ⟺ x ≤ k − 1; ceil(x) ≤ k ⟺ x ≤ k.
        (Func::Ceil, BinOp::Gt) => (BinOp::Gt, k.clone()),
        (Func::Ceil, BinOp::Ge) => (BinOp::Gt, shifted(-1.0)),
        (Func::Ceil, BinOp::Lt) => (BinOp::Le, shifted(-1.0)),
        (Func::Ceil, BinOp::Le) => (BinOp::Le, k.clone()),
        _ => return None,
    };
    Some(FExpr::binary(op, x.clone(), rhs))
}

/// `k op y` as `y op' k`.
fn mirror(op: BinOp) -> Option<BinOp> {
    Some(match op {
        BinOp::Lt => BinOp::Gt,
        BinOp::Le => BinOp::Ge,
        BinOp::Gt => BinOp::Lt,
        BinOp::Ge => BinOp::Le,
        _ => return None,
    })
}

/// Is `e` an integer for certain?
fn integer_valued(e: &FExpr, types: &[ScalarType]) -> bool {
    match e {
        FExpr::Const(c) => c.is_finite() && c.fract() == 0.0,
        FExpr::Var(v) => types.get(v.0 as usize) == Some(&ScalarType::Integer),
        FExpr::Event(EventOp::Pre, args) => args.len() == 1 && integer_valued(&args[0], types),
        FExpr::Neg(x) => integer_valued(x, types),
        FExpr::Binary(BinOp::Add | BinOp::Sub | BinOp::Mul, a, b) => {
            integer_valued(a, types) && integer_valued(b, types)
        }
        FExpr::Call(Func::Floor | Func::Ceil, _) => true,
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every rewrite has the truth value of the original at integers,
    /// halves and values near them, for k = −2 … 2 (checked here by
    /// evaluating both sides).
    #[test]
    fn the_rewritten_relations_agree_with_the_originals() {
        let ops = [BinOp::Lt, BinOp::Le, BinOp::Gt, BinOp::Ge];
        let cmp = |op: BinOp, a: f64, b: f64| match op {
            BinOp::Lt => a < b,
            BinOp::Le => a <= b,
            BinOp::Gt => a > b,
            _ => a >= b,
        };
        let types = [ScalarType::Real];
        for f in [Func::Floor, Func::Ceil] {
            for op in ops {
                for k in -2..=2 {
                    let k = k as f64;
                    let rounded = FExpr::Call(f, vec![FExpr::Var(VarId(0))]);
                    for (a, b, flip) in [(rounded.clone(), FExpr::Const(k), false), (FExpr::Const(k), rounded, true)] {
                        let r = on_rounded(op, &a, &b, &types).expect("rewritten");
                        let FExpr::Binary(op2, x, rhs) = r else { panic!("a relation") };
                        assert!(matches!(*x, FExpr::Var(VarId(0))));
                        let rhs = match *rhs {
                            FExpr::Const(c) => c,
                            FExpr::Binary(BinOp::Add, _, d) => k + if let FExpr::Const(d) = *d { d } else { f64::NAN },
                            other => panic!("{other:?}"),
                        };
                        for x in [-3.0, -2.5, -2.0, -1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 1.999, 2.001] {
                            let r = if f == Func::Floor { f64::floor(x) } else { f64::ceil(x) };
                            let original = if flip { cmp(op, k, r) } else { cmp(op, r, k) };
                            assert_eq!(cmp(op2, x, rhs), original, "{f:?} {op:?} k = {k}, x = {x}, flipped {flip}");
                        }
                    }
                }
            }
        }
        // A side that is not an integer for certain stays as it is.
        let real = FExpr::Var(VarId(0));
        assert!(on_rounded(BinOp::Gt, &FExpr::Call(Func::Floor, vec![real.clone()]), &real, &types).is_none());
        assert!(
            on_rounded(BinOp::Eq, &FExpr::Call(Func::Floor, vec![real.clone()]), &FExpr::Const(1.0), &types).is_none()
        );
    }
}
