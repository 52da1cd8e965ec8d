//! Tests of the hybrid constructs' flattening and counting: `when`
//! equations, discrete variables, `pre`/`edge`/`change`/`sample`,
//! algorithm sections, the rules of §8.3.5 (E0315), the balance check's
//! counts (derived by hand in each test), and the structural stages'
//! refusal (E0310) of what they cannot simulate yet.

use crate::flatten::flat::{BinOp, EventOp, FExpr, FlatStatementKind, ScalarType, VarId, Variability};
use crate::{compile_bytes, Compilation, FlatModel, Options};

fn compile(src: &str) -> Compilation {
    compile_bytes("hybrid.vib", src.as_bytes(), &Options::default())
}

/// (code, message) of every error.
fn errors(src: &str) -> Vec<(&'static str, String)> {
    compile(src).diagnostics.iter().filter(|d| d.is_error()).map(|d| (d.code, d.message.clone())).collect()
}

/// Compiles a model that must be balanced.
fn balanced(src: &str) -> FlatModel {
    let c = compile(src);
    let errs: Vec<String> =
        c.diagnostics.iter().filter(|d| d.is_error()).map(|d| format!("{} {}", d.code, d.message)).collect();
    assert!(errs.is_empty(), "unexpected errors: {errs:#?}");
    assert!(c.balanced, "not balanced");
    c.model.expect("a model")
}

fn id(m: &FlatModel, name: &str) -> crate::VarId {
    crate::VarId(m.variables.iter().position(|v| v.name == name).unwrap_or_else(|| panic!("no {name}")) as u32)
}

/// A bouncing ball that counts its bounces. By hand: unknowns h, v
/// (continuous), vImpact (discrete Real), n (Integer), flying (Boolean) =
/// 5; equations der(h), der(v), `flying = h > 0`, and the when equation
/// for vImpact and n = 5; `reinit` counts for nothing.
const BOUNCE: &str = "
model Bounce
  parameter Real e = 0.8;
  Real h(start = 1, fixed = true);
  Real v(start = 0, fixed = true);
  discrete Real vImpact(start = 0);
  Integer n(start = 0);
  Boolean flying(start = true);
equation
  der(h) = v;
  der(v) = -9.81;
  flying = h > 0;
  when {h < 0, edge(flying)} then
    vImpact = pre(v);
    n = pre(n) + 1;
    reinit(v, -e*pre(v));
  end when;
end Bounce;
";

#[test]
fn a_when_equation_counts_one_equation_per_assigned_variable() {
    let m = balanced(BOUNCE);
    let s = m.summary();
    assert_eq!((s.unknowns, s.equations), (5, 5));
    assert_eq!(m.equations.len(), 3);
    assert_eq!(m.whens.len(), 1);
    assert_eq!(m.whens[0].assigned(), vec![id(&m, "vImpact"), id(&m, "n")]);
    let branch = &m.whens[0].branches[0];
    assert_eq!(branch.conditions.len(), 2, "the vector condition keeps both elements");
    assert_eq!(branch.conditions[1], FExpr::Event(EventOp::Edge, vec![FExpr::Var(id(&m, "flying"))]));
    assert!(
        matches!(branch.actions.as_slice(), [a] if matches!(a.kind, FlatStatementKind::Reinit { var, .. } if var == id(&m, "v")))
    );
    for name in ["vImpact", "n", "flying"] {
        assert_eq!(m.var(id(&m, name)).variability, Variability::Discrete, "{name}");
    }
    assert!(m.to_text().contains("when {h < 0, edge(flying)} then\n    vImpact = pre(v);"), "{}", m.to_text());
}

/// `pre(d)` is known at an event: the equation `y = pre(d) + 1` depends
/// on y only, while `for_each_var` still sees d.
#[test]
fn pre_is_not_an_occurrence_of_its_variable_as_an_unknown() {
    let m = balanced(
        "model M
           discrete Real d(start = 0);
           Real y;
         equation
           y = pre(d) + 1;
           when time > 1 then d = y; end when;
         end M;",
    );
    let eq = &m.equations[0];
    let mut unknowns = Vec::new();
    eq.rhs.for_each_unknown(&mut |v| unknowns.push(v));
    assert!(unknowns.is_empty(), "{unknowns:?}");
    let mut all = Vec::new();
    eq.rhs.for_each_var(&mut |v| all.push(v));
    assert_eq!(all, vec![id(&m, "d")]);
    assert_eq!(m.summary().equations, 2);
}

/// The same variable assigned by a when equation and by an ordinary
/// equation: 3 equations for 2 unknowns, and the redundant pair is named.
#[test]
fn a_variable_assigned_twice_is_over_determined_and_named() {
    let c = compile(
        "model M
           discrete Real d(start = 0);
           Real y = time;
         equation
           d = 2;
           when y > 1 then d = y; end when;
         end M;",
    );
    let d = c.diagnostics.iter().find(|d| d.code == "E0402").expect("E0402");
    assert!(d.message.contains("3 equations and 2 unknowns"), "{}", d.message);
    assert!(d.notes.iter().any(|n| n.contains("when y > 1 then d = y")), "{:?}", d.notes);
}

#[test]
fn branches_assigning_different_variables_are_an_error() {
    let errs = errors(
        "model M
           Real x(start = 0, fixed = true);
           discrete Real a, b;
         equation
           der(x) = 1;
           when x > 1 then
             a = 1;
             b = 2;
           elsewhen x > 2 then
             a = 3;
           end when;
         end M;",
    );
    assert_eq!(errs, vec![("E0315", "the branches of a `when` equation must assign the same variables".to_string())]);
}

#[test]
fn the_rules_of_when_equations_are_checked() {
    let cases: &[(&str, &str)] = &[
        ("model M discrete Real a; equation when time > 1 then 2 = a; end when; end M;", "the left side"),
        (
            "model M discrete Real a; equation when time > 1 then when time > 2 then a = 1; end when; end when; end M;",
            "cannot be nested",
        ),
        ("model M discrete Real a(start = 0); equation a = 1; initial equation when time > 1 then a = 1; end when; end M;", "initial equation"),
        ("model M Real x(start = 0); equation der(x) = 1; reinit(x, 0); end M;", "only be used inside a `when`"),
        ("model M discrete Real a; equation when time > 1 then reinit(a, 0); end when; end M;", "continuous Real"),
        ("model M Real x = time + reinit(x, 1); end M;", "is a statement"),
        (
            "model M Real x(start = 0); discrete Real a; equation der(x) = 1; if x > 1 then when x > 2 then a = 1; end when; else a = 2; end if; end M;",
            "inside an `if`-equation",
        ),
    ];
    for (src, want) in cases {
        let errs = errors(src);
        assert!(
            errs.iter().any(|(c, m)| *c == "E0315" && m.contains(want)),
            "expected E0315 `{want}` for {src}, got {errs:#?}"
        );
    }
}

/// An algorithm section assigning y (three times) and z counts 2
/// equations; with der(x) = … that balances the 3 unknowns x, y, z. It
/// is executed symbolically: y = 0 + 1x + 2x + 3x (the loop unrolled),
/// z = if x > 1 then y else −y, with y's value substituted.
#[test]
fn an_algorithm_counts_one_equation_per_distinct_assigned_variable() {
    let m = balanced(
        "model M
           parameter Integer n = 3;
           Real x(start = 0, fixed = true);
           Real y;
           Real z;
         algorithm
           y := 0;
           for i in 1:n loop
             y := y + i*x;
           end for;
           if x > 1 then
             z := y;
           else
             z := -y;
           end if;
         equation
           der(x) = 1 - 0.1*z;
         end M;",
    );
    assert!(m.algorithms.is_empty(), "lowered to equations");
    assert_eq!(m.summary().equations, 3);
    let text = m.to_text();
    assert!(text.contains("  y = 0 + 1*x + 2*x + 3*x;"), "{text}");
    assert!(text.contains("  z = if x > 1 then 0 + 1*x + 2*x + 3*x else -(0 + 1*x + 2*x + 3*x);"), "{text}");
}

/// Two unknowns, one equation, and an algorithm assigning one of them:
/// balanced; without it, under-determined.
#[test]
fn an_algorithm_with_when_while_and_break_is_kept_and_counted() {
    let m = balanced(
        "model M
           Integer count(start = 0);
           Real acc(start = 0);
           Real x = time;
         algorithm
           when x > 0.5 then
             count := pre(count) + 1;
           end when;
           acc := 0;
           while acc < x loop
             acc := acc + 0.25;
             if acc > 10 then
               break;
             end if;
           end while;
           assert(acc >= 0, \"acc is never negative\");
         end M;",
    );
    assert_eq!(m.algorithms[0].assigned, vec![id(&m, "count"), id(&m, "acc")]);
    let kinds: Vec<&FlatStatementKind> = m.algorithms[0].statements.iter().map(|s| &s.kind).collect();
    assert!(
        matches!(
            kinds.as_slice(),
            [
                FlatStatementKind::When { .. },
                FlatStatementKind::Assign { .. },
                FlatStatementKind::While { .. },
                FlatStatementKind::Assert { .. }
            ]
        ),
        "{kinds:?}"
    );
    assert!(m.asserts.is_empty(), "the algorithm's assert stays in the algorithm");
    // The `while` keeps the section, with the reason the simulation gives.
    let (what, _) = m.algorithms[0].unsupported.as_ref().expect("a reason");
    assert_eq!(what, "a `while` loop whose condition varies at run time");
    assert!(m
        .first_hybrid()
        .is_some_and(|(w, _)| w == "a `while` loop whose condition varies at run time in an `algorithm` section is"));
}

/// A `while` loop whose condition is known when flattening runs there (a
/// counter up to a parameter, which becomes structural), and `break` and
/// `return` under known conditions end their loop and the section: by
/// hand, y = Σ_{i=1..n} i·x with n = 4 stopped by `break` at i = 3 (y =
/// 6x), then z = 2 and the `return` skips z := 3.
#[test]
fn a_while_loop_with_a_known_condition_unrolls_with_break_and_return() {
    let m = balanced(
        "model M
           parameter Integer n = 4;
           Real x = time;
           Real y;
           Real z;
           Integer i;
         algorithm
           y := 0;
           i := 0;
           while i < n loop
             i := i + 1;
             y := y + i*x;
             if i >= 3 then
               break;
             end if;
           end while;
           z := 2;
           if n > 1 then
             return;
           end if;
           z := 3;
         end M;",
    );
    assert!(m.algorithms.is_empty(), "lowered: {:?}", m.algorithms.first().map(|a| &a.unsupported));
    let value = |name: &str| {
        let v = id(&m, name);
        let eq = m.equations.iter().find(|e| e.lhs == FExpr::Var(v)).expect("an equation");
        m.expr_text(&eq.rhs)
    };
    assert_eq!(value("z"), "2");
    assert_eq!(value("i"), "0 + 1 + 1 + 1");
    assert_eq!(value("y"), "0 + (0 + 1)*x + (0 + 1 + 1)*x + (0 + 1 + 1 + 1)*x");
    assert!(m.var(id(&m, "n")).structural, "the loop's bound shapes the model");
}

#[test]
fn initial_algorithms_count_with_the_initial_equations() {
    let m = balanced(
        "model M
           Real x(start = 0);
           parameter Real x0 = 2;
         initial algorithm
           x := x0;
         equation
           der(x) = -x;
         end M;",
    );
    assert!(m.initial_algorithms.is_empty(), "lowered to an initial equation");
    let s = m.summary();
    assert_eq!((s.equations, s.initial_equations), (1, 1));
    assert!(m.to_text().contains("initial equation\n  // M (the model)\n  x = x0;"), "{}", m.to_text());
}

#[test]
fn assigning_a_parameter_or_break_outside_a_loop_is_an_error() {
    let errs = errors("model M parameter Real p = 1; Real x; algorithm p := 2; x := 1; end M;");
    assert!(errs.iter().any(|(c, m)| *c == "E0315" && m.contains("only a variable can be assigned")), "{errs:#?}");
    let errs = errors("model M Real x; algorithm x := 1; break; end M;");
    assert!(errs.iter().any(|(c, m)| *c == "E0315" && m.contains("`break` outside a loop")), "{errs:#?}");
}

#[test]
fn change_sample_and_pre_of_a_parameter_lower_to_their_flat_forms() {
    let m = balanced(
        "model M
           parameter Real p = 3;
           Integer k(start = 0);
           Boolean c;
           Real y;
         equation
           c = change(k);
           y = pre(p);
           when sample(0, 0.1) then k = pre(k) + 1; end when;
         end M;",
    );
    assert_eq!(m.equations[0].rhs, FExpr::Event(EventOp::Change, vec![FExpr::Var(id(&m, "k"))]));
    assert!(!matches!(m.equations[1].rhs, FExpr::Event(..)), "pre of a parameter is the parameter");
    // `sample` is a relation on its tick counter, a protected Integer held
    // by a `when` of its own, with an assert on the interval.
    let k = m.variables.iter().find(|v| v.name == "_sample1").expect("the counter");
    assert!(k.protected && k.ty == ScalarType::Integer && k.variability == Variability::Discrete);
    assert_eq!(m.expr_text(&m.whens[0].branches[0].conditions[0]), "not initial() and time >= 0 + 0.1*pre(_sample1)");
    let counter = &m.whens[1];
    let texts: Vec<(String, String)> =
        counter.branches.iter().map(|b| (m.expr_text(&b.conditions[0]), m.equation_text(&b.equations[0]))).collect();
    assert_eq!(
        texts,
        [
            ("initial()".to_string(), "_sample1 = max(0, ceil((time - 0)/0.1 - 1e-9))".to_string()),
            ("not initial() and time >= 0 + 0.1*pre(_sample1)".to_string(), "_sample1 = pre(_sample1) + 1".to_string()),
        ]
    );
    assert_eq!(m.expr_text(&m.asserts[0].condition), "0.1 > 0");
}

/// The structural stages keep a `when` as the discrete part: the
/// variables it assigns are held (known to the continuous system, not
/// unknowns), its conditions and values are expressions of the reduced
/// system, and `reinit` names a state; `pre(v)` is a leaf of its own.
/// A `sample`'s counter is held like any `when`-assigned variable.
#[test]
fn reducing_a_hybrid_model_keeps_its_when_as_the_discrete_part() {
    let c = compile(BOUNCE);
    let m = c.model.as_ref().expect("a model");
    let sys = crate::reduce_model(m, &mut Vec::new()).expect("reduces");
    let names = |vs: &[VarId]| vs.iter().map(|v| m.var(*v).name.clone()).collect::<Vec<_>>();
    let mut held = names(&sys.discrete.held);
    held.sort();
    assert_eq!(held, ["n", "vImpact"]);
    let states: Vec<String> = sys.states.iter().map(|s| sys.sym_name(*s)).collect();
    assert_eq!(states, ["h", "v"]);
    assert!(sys.algebraic.iter().all(|s| !held.contains(&sys.sym_name(*s))), "held variables are no unknowns");
    let b = &sys.discrete.whens[0].branches[0];
    let conditions: Vec<String> = b.conditions.iter().map(|c| sys.expr_text(*c)).collect();
    assert_eq!(conditions, ["h < 0", "h > 0 and not pre(flying)"], "edge(flying) is `flying and not pre(flying)`");
    let assigned: Vec<(String, String)> =
        b.assign.iter().map(|(v, e)| (m.var(*v).name.clone(), sys.expr_text(*e))).collect();
    assert!(assigned.contains(&("n".to_string(), "pre(n) + 1".to_string())), "{assigned:?}");
    assert!(assigned.contains(&("vImpact".to_string(), "pre(v)".to_string())), "{assigned:?}");
    let crate::structure::reduced::WhenAction::Reinit { state, sign, value, .. } = &b.actions[0] else {
        panic!("a reinit")
    };
    assert_eq!((sys.sym_name(sys.states[*state]).as_str(), *sign), ("v", 1.0));
    assert_eq!(sys.expr_text(*value), "-e*pre(v)");
    assert!(sys.check(m).is_ok(), "{:?}", sys.check(m));

    let sampled = compile("model M discrete Real y; Real x(start = 1, fixed = true); equation der(x) = -x; when sample(0, 0.1) then y = x; end when; end M;");
    let sm = sampled.model.as_ref().expect("a model");
    let sys = crate::reduce_model(sm, &mut Vec::new()).expect("reduces");
    let held: Vec<&str> = sys.discrete.held.iter().map(|v| sm.var(*v).name.as_str()).collect();
    assert_eq!(held, ["y", "_sample1"]);
}

/// MSL's sources and hard stops: `integer` of a variable is `floor` at
/// run time, and an assert message built from variables keeps its
/// literal parts.
#[test]
fn integer_of_a_variable_and_messages_built_from_variables_flatten() {
    let m = balanced(
        "model M
           Integer count;
           Real s = time;
         initial algorithm
           count := integer(s / 2);
         equation
           when integer(s / 2) > pre(count) then
             count = pre(count) + 1;
             assert(s >= 0, \"s = \" + String(s) + \" must not be negative\");
           end when;
         end M;",
    );
    // The initial algorithm gives the `when`-assigned count its value at the
    // initialization: a first branch `when initial()`.
    let first = &m.whens[0].branches[0];
    assert!(matches!(first.conditions.as_slice(), [FExpr::Initial]), "{:?}", first.conditions);
    assert!(matches!(&first.equations[0].rhs, FExpr::Call(crate::Func::Floor, _)), "{:?}", first.equations[0].rhs);
    // integer(s/2) > pre(count) is s/2 >= pre(count) + 1: a continuous
    // root function.
    let condition = &m.whens[0].branches[1].conditions[0];
    assert!(matches!(condition, FExpr::Binary(BinOp::Ge, ..)), "{condition:?}");
    let actions = &m.whens[0].branches[1].actions;
    assert!(
        matches!(&actions[0].kind, FlatStatementKind::Assert { message, .. } if message == "s = … must not be negative"),
        "{actions:?}"
    );
}
