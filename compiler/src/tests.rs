//! Tests of the whole front end: semantics of modifiers, connections and
//! flattening, checked against hand-derived results, and robustness
//! properties (no input panics or hangs).

use crate::{compile_bytes, Compilation, FExpr, FlatModel, Options, OriginKind, VarId, Variability};
use std::collections::HashMap;

fn compile_with(src: &str, overrides: &[&str]) -> Compilation {
    let opts =
        Options { model: None, overrides: overrides.iter().map(|s| s.to_string()).collect(), ..Default::default() };
    compile_bytes("test.vib", src.as_bytes(), &opts)
}

/// Compiles and expects success.
fn flat_with(src: &str, overrides: &[&str]) -> FlatModel {
    let c = compile_with(src, overrides);
    let errors: Vec<String> =
        c.diagnostics.iter().filter(|d| d.is_error()).map(|d| format!("{} {}", d.code, d.message)).collect();
    assert!(errors.is_empty(), "unexpected errors: {errors:#?}");
    assert!(c.balanced, "model is not balanced");
    c.model.expect("model")
}

fn flat(src: &str) -> FlatModel {
    flat_with(src, &[])
}

/// Error codes of a model that must fail.
fn error_codes(src: &str) -> Vec<&'static str> {
    let c = compile_with(src, &[]);
    c.diagnostics.iter().filter(|d| d.is_error()).map(|d| d.code).collect()
}

fn var<'m>(m: &'m FlatModel, name: &str) -> &'m crate::FlatVar {
    m.variables.iter().find(|v| v.name == name).unwrap_or_else(|| panic!("no variable {name}"))
}

fn value(m: &FlatModel, name: &str) -> f64 {
    var(m, name).value.unwrap_or_else(|| panic!("{name} has no value"))
}

/// Numeric value of a flat expression for given variable values,
/// derivatives and time.
fn eval(e: &FExpr, x: &HashMap<VarId, f64>, dx: &HashMap<VarId, f64>, t: f64) -> f64 {
    match e {
        FExpr::Const(c) => *c,
        FExpr::Bool(b) => *b as i32 as f64,
        FExpr::Var(v) => *x.get(v).unwrap_or_else(|| panic!("no value for variable {v:?}")),
        FExpr::Time => t,
        // The integration's value.
        FExpr::Initial | FExpr::Terminal => 0.0,
        FExpr::Der(inner) => match &**inner {
            FExpr::Var(v) => *dx.get(v).unwrap_or_else(|| panic!("no derivative for {v:?}")),
            other => panic!("der of expression {other:?}"),
        },
        FExpr::Neg(a) => -eval(a, x, dx, t),
        FExpr::Not(a) => (eval(a, x, dx, t) == 0.0) as i32 as f64,
        FExpr::Binary(op, a, b) => {
            use crate::flatten::flat::BinOp::*;
            let (p, q) = (eval(a, x, dx, t), eval(b, x, dx, t));
            match op {
                Add => p + q,
                Sub => p - q,
                Mul => p * q,
                Div => p / q,
                Pow => p.powf(q),
                Lt => (p < q) as i32 as f64,
                Le => (p <= q) as i32 as f64,
                Gt => (p > q) as i32 as f64,
                Ge => (p >= q) as i32 as f64,
                Eq => (p == q) as i32 as f64,
                Ne => (p != q) as i32 as f64,
                And => (p != 0.0 && q != 0.0) as i32 as f64,
                Or => (p != 0.0 || q != 0.0) as i32 as f64,
            }
        }
        FExpr::Call(f, args) => f.apply(&args.iter().map(|a| eval(a, x, dx, t)).collect::<Vec<_>>()),
        FExpr::FnCall(call) => panic!("run-time call of {}", call.name),
        FExpr::If(c, a, b) => {
            if eval(c, x, dx, t) != 0.0 {
                eval(a, x, dx, t)
            } else {
                eval(b, x, dx, t)
            }
        }
        FExpr::Event(op, _) => panic!("no value for the event operator {op:?}"),
    }
}

/// Largest residual |lhs - rhs| of the flat equations at a hand-made point.
/// Parameters take their values from the model; every unknown must be
/// given in `values`.
fn max_residual(m: &FlatModel, values: &[(&str, f64)], ders: &[(&str, f64)], t: f64) -> f64 {
    let id = |n: &str| {
        VarId(m.variables.iter().position(|v| v.name == n).unwrap_or_else(|| panic!("no variable {n}")) as u32)
    };
    let mut x: HashMap<VarId, f64> = HashMap::new();
    for (i, v) in m.variables.iter().enumerate() {
        if let Some(val) = v.value {
            x.insert(VarId(i as u32), val);
        }
    }
    for (n, val) in values {
        x.insert(id(n), *val);
    }
    for (i, v) in m.variables.iter().enumerate() {
        assert!(x.contains_key(&VarId(i as u32)), "the test gives no value for `{}`", v.name);
    }
    let dx: HashMap<VarId, f64> = ders.iter().map(|(n, v)| (id(n), *v)).collect();
    m.equations.iter().map(|eq| (eval(&eq.lhs, &x, &dx, t) - eval(&eq.rhs, &x, &dx, t)).abs()).fold(0.0, f64::max)
}

const EXAMPLE1: &str = include_str!("../../examples/spring_mass_damper.vib");

/// The seed's Example 1, m·a = F0·cos(ωt) − k·x − c·v, with every flange
/// position and cut force derived by hand from the sign conventions.
/// Values (or derivatives) of named variables.
type Point = Vec<(&'static str, f64)>;

fn example1_point(s: f64, v: f64, t: f64, a_error: f64) -> (Point, Point) {
    let (m, k, c, f0, w) = (10.0, 1000.0, 100.0, 100.0, 8.16);
    let force = f0 * (w * t).cos();
    let f_sd = k * s + c * v; // spring-damper force, positive when stretched
    let a = (force - f_sd) / m + a_error;
    let values = vec![
        ("fixed.flange.s", 0.0),
        ("fixed.flange.f", f_sd),
        ("springDamper.flange_a.s", 0.0),
        ("springDamper.flange_a.f", -f_sd),
        ("springDamper.flange_b.s", s),
        ("springDamper.flange_b.f", f_sd),
        ("springDamper.s_rel", s),
        ("springDamper.v_rel", v),
        ("springDamper.f", f_sd),
        ("mass.flange_a.s", s),
        ("mass.flange_a.f", -f_sd),
        ("mass.flange_b.s", s),
        ("mass.flange_b.f", force),
        ("mass.s", s),
        ("mass.v", v),
        ("mass.a", a),
        ("force.f", force),
        ("force.flange.s", s),
        ("force.flange.f", -force),
        ("source.y", force),
    ];
    let ders = vec![("springDamper.s_rel", v), ("mass.s", v), ("mass.v", a)];
    (values, ders)
}

#[test]
fn example1_flattens_to_the_hand_derived_equations() {
    let m = flat(EXAMPLE1);
    assert_eq!(m.summary().unknowns, 20);
    assert_eq!(m.equations.len(), 20);
    for (s, v, t) in [(0.01, 0.01, 0.0), (-0.03, 0.4, 1.7), (0.12, -0.9, 7.3)] {
        let (values, ders) = example1_point(s, v, t, 0.0);
        let r = max_residual(&m, &values, &ders, t);
        assert!(r < 1e-9, "residual {r} at s={s}, v={v}, t={t}");
        // A wrong acceleration must violate an equation.
        let (values, ders) = example1_point(s, v, t, 0.5);
        assert!(max_residual(&m, &values, &ders, t) > 1.0, "a wrong acceleration went unnoticed");
    }
    assert_eq!(var(&m, "mass.s").start_value, Some(0.01));
    assert_eq!(var(&m, "mass.v").fixed, Some(true));
    assert_eq!(var(&m, "springDamper.c").unit.as_deref(), Some("N/m"));
    assert!((value(&m, "source.f") - 8.16 / (2.0 * std::f64::consts::PI)).abs() < 1e-15);
    assert_eq!(m.experiment.stop_time, Some(10.0));
}

#[test]
fn hierarchical_connectors_sum_inside_and_outside_flows() {
    let src = format!(
        "{EXAMPLE1}\n{}",
        r#"
model Isolator "a spring and a damper in parallel, built from components"
  import Translational.*;
  parameter Real k(unit = "N/m") = 1000;
  parameter Real d(unit = "N.s/m") = 100;
  Flange flange_a;
  Flange flange_b;
  Spring spring(c = k);
  Damper damper(d = d);
equation
  connect(flange_a, spring.flange_a);
  connect(flange_a, damper.flange_a);
  connect(spring.flange_b, flange_b);
  connect(damper.flange_b, flange_b);
end Isolator;

model Mounted
  import Translational.*;
  Fixed fixed;
  Isolator iso;
  Mass mass(m = 10, s(start = 0.01, fixed = true), v(start = 0.01, fixed = true));
  Force force;
  Blocks.SineSource source(amplitude = 100, f = 8.16/(2*pi), phase = pi/2);
equation
  connect(fixed.flange, iso.flange_a);
  connect(iso.flange_b, mass.flange_a);
  connect(mass.flange_b, force.flange);
  connect(source.y, force.f);
end Mounted;
"#
    );
    let m = flat(&src);
    let texts: Vec<String> = m.equations.iter().map(|e| m.equation_text(e)).collect();
    // Inside flows count positive, the outside connector negative.
    assert!(
        texts.contains(&"iso.spring.flange_a.f + iso.damper.flange_a.f - iso.flange_a.f = 0".to_string()),
        "{texts:#?}"
    );
    assert!(texts.contains(&"fixed.flange.f + iso.flange_a.f = 0".to_string()), "{texts:#?}");
    // The damper's `d = d` refers to the isolator's own parameter.
    assert_eq!(value(&m, "iso.damper.d"), 100.0);

    let (s, v, t) = (0.02, -0.3, 0.9);
    let (k, c) = (1000.0, 100.0);
    let (fs, fd) = (k * s, c * v);
    let (mut values, mut ders) = example1_point(s, v, t, 0.0);
    values.retain(|(n, _)| !n.starts_with("springDamper"));
    ders.retain(|(n, _)| !n.starts_with("springDamper"));
    values.extend([
        ("fixed.flange.f", fs + fd),
        ("iso.flange_a.s", 0.0),
        ("iso.flange_a.f", -(fs + fd)),
        ("iso.flange_b.s", s),
        ("iso.flange_b.f", fs + fd),
        ("iso.spring.flange_a.s", 0.0),
        ("iso.spring.flange_a.f", -fs),
        ("iso.spring.flange_b.s", s),
        ("iso.spring.flange_b.f", fs),
        ("iso.spring.s_rel", s),
        ("iso.spring.v_rel", v),
        ("iso.spring.f", fs),
        ("iso.damper.flange_a.s", 0.0),
        ("iso.damper.flange_a.f", -fd),
        ("iso.damper.flange_b.s", s),
        ("iso.damper.flange_b.f", fd),
        ("iso.damper.s_rel", s),
        ("iso.damper.v_rel", v),
        ("iso.damper.f", fd),
    ]);
    ders.extend([("iso.spring.s_rel", v), ("iso.damper.s_rel", v)]);
    let r = max_residual(&m, &values, &ders, t);
    assert!(r < 1e-9, "residual {r}");
}

#[test]
fn unconnected_flows_are_zero() {
    let m = flat("model Free Translational.Mass mass(m = 2); end Free;");
    let zero: Vec<String> = m
        .equations
        .iter()
        .filter(|e| matches!(e.origin.kind, OriginKind::UnconnectedFlow { .. }))
        .map(|e| m.equation_text(e))
        .collect();
    assert_eq!(zero, ["mass.flange_a.f = 0", "mass.flange_b.f = 0"]);
}

#[test]
fn modifiers_merge_outer_over_inner() {
    let m = flat(
        r#"
model A
  parameter Real k = 1;
  parameter Real j = 2*k;
  Real x(start = j);
equation
  der(x) = -k*x;
end A;
model B
  A a(k = 2);
  A other;
end B;
model C
  B b(a(k = 3));
  A viaExtends;
end C;
"#,
    );
    assert_eq!(value(&m, "b.a.k"), 3.0);
    assert_eq!(value(&m, "b.a.j"), 6.0);
    assert_eq!(var(&m, "b.a.x").start_value, Some(6.0));
    assert_eq!(value(&m, "b.other.k"), 1.0);
}

#[test]
fn extends_modifiers_and_inherited_equations() {
    let m = flat(
        r#"
partial model Base
  parameter Real k = 1;
  Real x(start = k, fixed = true);
equation
  der(x) = -k*x;
end Base;
model Derived
  extends Base(k = 5, x(start = 7));
end Derived;
"#,
    );
    assert_eq!(value(&m, "k"), 5.0);
    assert_eq!(var(&m, "x").start_value, Some(7.0));
    assert_eq!(var(&m, "x").fixed, Some(true));
    assert_eq!(m.equations.len(), 1);
}

#[test]
fn array_modifiers_split_or_apply_to_each() {
    let m = flat(
        r#"
model P
  parameter Real k = 0;
end P;
model Arrays
  parameter Integer n = 3;
  P split[n](k = {1, 2, 3});
  P each_[n](each k = 7);
  P broadcast[2](k = 4);
  parameter Real r[2] = {10, 20};
  parameter Real rsum = r[1] + r[2];
  Real y[n](each start = 1);
equation
  for i in 1:n loop
    der(y[i]) = -i*y[i];
  end for;
end Arrays;
"#,
    );
    for i in 1..=3 {
        assert_eq!(value(&m, &format!("split[{i}].k")), i as f64);
        assert_eq!(value(&m, &format!("each_[{i}].k")), 7.0);
        assert_eq!(var(&m, &format!("y[{i}]")).start_value, Some(1.0));
    }
    assert_eq!(value(&m, "broadcast[2].k"), 4.0);
    assert_eq!(value(&m, "rsum"), 30.0);
    assert_eq!(m.equations.len(), 3);
    assert_eq!(m.equation_text(&m.equations[2]), "der(y[3]) = -3*y[3]");
}

#[test]
fn parameters_may_be_declared_after_use() {
    let m = flat(
        r#"
model Late
  Real x[n];
  parameter Real b = 2*a;
  parameter Integer n = m + 1;
  parameter Real a = 3;
  parameter Integer m = 1;
equation
  x = {b, 7/2};
end Late;
"#,
    );
    assert_eq!(value(&m, "b"), 6.0);
    assert_eq!(m.summary().unknowns, 2);
    // Integer division gives a Real, as in Modelica.
    assert_eq!(m.equation_text(&m.equations[1]), "x[2] = 7/2");
}

#[test]
fn if_equations_and_for_loops_use_parameter_values() {
    let src = r#"
model Choice
  parameter Integer n = 3;
  parameter Boolean damped = true;
  Real x[n];
equation
  for i in 1:n loop
    if damped and i > 1 then
      x[i] = i;
    elseif i == 1 then
      x[i] = -1;
    else
      x[i] = 0;
    end if;
  end for;
end Choice;
"#;
    let m = flat(src);
    let rhs: Vec<String> = m.equations.iter().map(|e| m.expr_text(&e.rhs)).collect();
    assert_eq!(rhs, ["-1", "2", "3"]);
    let m = flat_with(src, &["damped=false", "n=2"]);
    let rhs: Vec<String> = m.equations.iter().map(|e| m.expr_text(&e.rhs)).collect();
    assert_eq!(rhs, ["-1", "0"]);
}

/// The chain of examples/mass_chain.vib, counted by hand: each mass has 7
/// unknowns (two flanges of s and f, s, v, a), each spring-damper 7 (two
/// flanges, s_rel, v_rel, f); the wall 2, the force 3 (f and its flange),
/// the step source 1.
#[test]
fn mass_chain_size_follows_the_hand_count() {
    let src = include_str!("../../examples/mass_chain.vib");
    for n in [1usize, 2, 7, 40] {
        let m = flat_with(src, &[&format!("N={n}")]);
        let s = m.summary();
        assert_eq!(s.unknowns, 14 * n + 6, "N = {n}");
        assert_eq!(s.equations, 14 * n + 6, "N = {n}");
        assert_eq!(s.differentiated, 3 * n, "N = {n}");
    }
}

#[test]
fn enumeration_parameters_are_listed_with_their_literals_and_read_nothing_structurally() {
    let src = "model E
  type Mode = enumeration(slow, fast);
  parameter Mode mode = if k > 1 then Mode.fast else Mode.slow \"which\";
  parameter StateSelect how = StateSelect.prefer;
  parameter Real k = 2;
  Real x(start = 1, fixed = true);
protected
  parameter Mode hidden = Mode.slow;
equation
  der(x) = -k*x;
end E;";
    let m = flat(src);
    let listed: Vec<(&str, &str, &str, Vec<&str>)> = m
        .enumerations
        .iter()
        .map(|e| (e.name.as_str(), e.ty.as_str(), e.value.as_str(), e.literals.iter().map(|l| l.as_str()).collect()))
        .collect();
    assert_eq!(
        listed,
        [
            ("mode", "E.Mode", "fast", vec!["slow", "fast"]),
            ("how", "StateSelect", "prefer", vec!["never", "avoid", "default", "prefer", "always"]),
        ]
    );
    assert_eq!(m.enumerations[0].doc.as_deref(), Some("which"));
    // Listing `mode` read `k`, but nothing of the model depends on `mode`:
    // `k` stays a run-time parameter.
    assert!(!var(&m, "k").structural);
    let m = flat_with(src, &["mode=E.Mode.slow"]);
    assert_eq!(m.enumerations[0].value, "slow");
}

#[test]
fn set_overrides_parameters_and_attributes() {
    let m = flat_with(EXAMPLE1, &["springDamper.c=2000", "mass.s.start=0.5", "source.amplitude=2*50+1"]);
    assert_eq!(value(&m, "springDamper.c"), 2000.0);
    assert_eq!(var(&m, "mass.s").start_value, Some(0.5));
    assert_eq!(value(&m, "source.amplitude"), 101.0);
    let codes = |o: &[&str]| -> Vec<&'static str> {
        compile_with(EXAMPLE1, o).diagnostics.iter().filter(|d| d.is_error()).map(|d| d.code).collect()
    };
    assert_eq!(codes(&["springDamper.cc=1"]), ["E0203"]);
    assert_eq!(codes(&["mass.s=1"]), ["E0309"]);
    assert_eq!(codes(&["nonsense"]), ["E0309"]);
    assert_eq!(codes(&["mass.m=1+"]), ["E0309"]);
}

#[test]
fn model_selection() {
    let src = "model A Real x = 1; end A; model B Real y = 2; end B; package P model Q Real z = 3; end Q; end P;";
    let pick = |m: Option<&str>| {
        let opts = Options { model: m.map(String::from), overrides: Vec::new(), ..Default::default() };
        let c = compile_bytes("t.vib", src.as_bytes(), &opts);
        c.model.map(|m| m.name)
    };
    assert_eq!(pick(None).as_deref(), Some("B"));
    assert_eq!(pick(Some("A")).as_deref(), Some("A"));
    assert_eq!(pick(Some("P.Q")).as_deref(), Some("P.Q"));
    assert_eq!(pick(Some("C")), None);
}

#[test]
fn semantic_errors_have_stable_codes() {
    let cases: &[(&str, &[&str])] = &[
        ("model M Translational.Mas m; end M;", &["E0201"]),
        ("model M Real x; equation y = 1; end M;", &["E0202"]),
        ("model M Translational.Mass m(mm = 1); end M;", &["E0203"]),
        ("model M Real x; Real x; equation x = 1; end M;", &["E0204"]),
        ("model A extends A; end A;", &["E0205"]),
        (
            "model M Translational.Fixed f; Translational.Mass m(m = 1); equation connect(f.flange, m); end M;",
            &["E0302"],
        ),
        ("model M parameter Real a = b; parameter Real b = a; Real x = a; end M;", &["E0304"]),
        ("model M parameter Real a[2] = {1, 2}; Real x = a[3]; end M;", &["E0303"]),
        ("model M Real x; equation x = 1; x = 2; end M;", &["E0402"]),
        ("model M Real x; Real y; equation x = 1; end M;", &["E0401"]),
        ("model M Real x(start = time); equation x = 1; end M;", &["E0305"]),
        ("model M parameter Real p = 1; Real x; equation if x > p then x = 1; end if; end M;", &["E0306"]),
        ("model M parameter Real p = -1; Real x = 1; equation assert(p > 0, \"p > 0\"); end M;", &["E0308"]),
        ("model M Real x; equation x = \"a\"; end M;", &["E0306"]),
        ("model M Real x; equation x = foo(1); end M;", &["E0213"]),
        ("model M Real x; Real z = 1; parameter Real p = x; equation x = 1; end M;", &["E0314"]),
        ("model M Real x[2, 2]; equation x[1] = {1, 2}; end M;", &["E0401"]),
        ("model M Real x(start = 1); equation der(x) = if edge(x > 0) then 0 else -x; end M;", &["E0306"]),
        ("model M parameter Real a[2] = {1}; Real x = a[2]; end M;", &["E0303"]),
        ("model M Real x(start = \"a\"); equation x = 1; end M;", &["E0306"]),
        ("partial model M Real x = 1; end M;", &["E0209"]),
        ("model A final parameter Real k = 1; Real x = k; end A; model M A a(k = 2); end M;", &["E0212"]),
        ("model A final parameter Real k = 1; Real x = k; end A; model M extends A(k = 2); end M;", &["E0212"]),
        ("model M parameter String s = 1; Real x = 1; end M;", &["E0306"]),
        ("model M Real x(start = 0); equation der(x) = 1; reinit(x, 0); end M;", &["E0315"]),
    ];
    for (src, want) in cases {
        assert_eq!(error_codes(src), *want, "for {src}");
    }
}

#[test]
fn parameters_of_every_type() {
    let m = flat(
        r#"
model Types
  parameter input Real k = 1 "a parameter input is a parameter";
  parameter String label = "left";
  parameter Real dot = {1, 2}*{3, 4};
  parameter Real ew[2] = {1, 2} .* {3, 4};
  parameter Integer nx = size(x, 1);
  parameter String side = "left";
  parameter Boolean isLeft = side == "left" and StateSelect.prefer <> StateSelect.never;
  parameter Integer big = 2^40;
  Real x[3];
  Real n;
equation
  x = {k, dot, big};
  n = size(x, 1);
end Types;
"#,
    );
    assert_eq!(value(&m, "k"), 1.0);
    assert_eq!(value(&m, "dot"), 11.0);
    assert_eq!((value(&m, "ew[1]"), value(&m, "ew[2]")), (3.0, 8.0));
    assert_eq!(value(&m, "nx"), 3.0);
    assert_eq!(value(&m, "isLeft"), 1.0);
    assert_eq!(value(&m, "big"), 1099511627776.0);
    assert_eq!(m.expr_text(&m.equations[3].rhs), "3");
}

#[test]
fn top_level_inputs_are_known_from_outside() {
    let m = flat("model Driven input Real u; Real x(start = 0); equation der(x) = u - x; end Driven;");
    assert!(var(&m, "u").external_input);
    assert_eq!(m.summary().unknowns, 1);
    assert_eq!(var(&m, "x").variability, Variability::Continuous);
}

#[test]
fn deeply_nested_packages_do_not_overflow() {
    let depth = 3000;
    let mut src = String::new();
    for i in 0..depth {
        src.push_str(&format!("package P{i}\n"));
    }
    src.push_str("model M Real x = 1; end M;\n");
    for i in (0..depth).rev() {
        src.push_str(&format!("end P{i};\n"));
    }
    let model = (0..depth).map(|i| format!("P{i}")).collect::<Vec<_>>().join(".") + ".M";
    let opts = Options { model: Some(model), overrides: Vec::new(), ..Default::default() };
    let c = compile_bytes("deep.vib", src.as_bytes(), &opts);
    assert!(c.balanced, "{:?}", c.diagnostics);
}

/// The trees `build.rs` parsed and embedded are the trees the parser makes
/// of the embedded text, with every span in the file they are loaded as:
/// the package's without its classes, and each of its classes apart.
#[test]
fn the_prebuilt_library_trees_are_the_parsed_ones() {
    use crate::syntax::ast::{ClassBody, Element};
    let file = crate::diagnostic::FileId(7);
    for (name, text, tree, classes) in crate::stdlib::FILES {
        let bytes = tree.unwrap_or_else(|| panic!("{name} has no prebuilt tree: it did not parse cleanly"));
        let decoded = crate::syntax::decode(bytes, file).unwrap_or_else(|| panic!("{name}: the tree does not decode"));
        let mut diags = Vec::new();
        let mut parsed = crate::syntax::parse(file, text, &mut diags);
        assert!(diags.is_empty(), "{name}: {diags:?}");
        let ClassBody::Long(body) = &mut parsed.classes[0].body else { panic!("{name}: not a package with a body") };
        let (own, rest): (Vec<_>, Vec<_>) =
            std::mem::take(&mut body.elements).into_iter().partition(|e| matches!(e, Element::Class(_)));
        body.elements = rest;
        assert!(
            own.len() >= 5 && own.len() == classes.len(),
            "{name}: {} classes, {} embedded",
            own.len(),
            classes.len()
        );
        for (parsed_class, (class_name, bytes)) in own.iter().zip(classes.iter()) {
            let Element::Class(parsed_class) = parsed_class else { unreachable!("partitioned") };
            let one =
                crate::syntax::decode(bytes, file).unwrap_or_else(|| panic!("{name}: {class_name} does not decode"));
            assert_eq!((one.classes.len(), &parsed_class.name.name), (1, &class_name.to_string()), "{name}");
            assert_eq!(format!("{:?}", one.classes[0]), format!("{parsed_class:?}"), "{name}: {class_name}");
        }
        assert_eq!(format!("{decoded:?}"), format!("{parsed:?}"), "{name}");
        assert!(format!("{decoded:?}").contains("file: FileId(7)"), "{name}: spans not in the loaded file");
        assert!(!format!("{decoded:?}").contains("file: FileId(0)"), "{name}: a span kept the build's file");
    }
    // Bytes that are not a tree are refused, not misread.
    assert!(crate::syntax::decode(&[0xff; 16], file).is_none());
}

/// A file id read inside `in_file` is the given file; outside, the one
/// written — also after a decode that panicked.
#[test]
fn file_ids_are_replaced_only_inside_in_file() {
    use crate::diagnostic::{in_file, FileId};
    let read = || serde_json::from_str::<FileId>("3").expect("a file id");
    assert_eq!(in_file(FileId(9), read), FileId(9));
    assert_eq!(in_file(FileId(9), || in_file(FileId(5), read)), FileId(5));
    assert_eq!(read(), FileId(3));
    let panicked = std::panic::catch_unwind(|| in_file(FileId(9), || panic!("a decode that fails")));
    assert!(panicked.is_err());
    assert_eq!(read(), FileId(3));
}

/// Every library class has a doc string and instantiates without a
/// front-end error; every Translational variable has a unit.
#[test]
fn library_classes_instantiate_with_docs_and_units() {
    let mut diags = Vec::new();
    let mut checked = 0;
    for (file, text, _, _) in crate::stdlib::FILES {
        let def = crate::syntax::parse(crate::diagnostic::FileId(0), text, &mut diags);
        assert!(diags.is_empty(), "{file}: {diags:?}");
        for pkg in &def.classes {
            assert!(pkg.doc.is_some(), "package {} has no doc string", pkg.name.name);
            let crate::syntax::ast::ClassBody::Long(body) = &pkg.body else { continue };
            for el in &body.elements {
                let crate::syntax::ast::Element::Class(c) = el else { continue };
                let name = format!("{}.{}", pkg.name.name, c.name.name);
                assert!(c.doc.is_some(), "{name} has no doc string");
                // Functions (the tables' helpers) are called, not instantiated:
                // the blocks that call them are checked.
                if c.partial
                    || matches!(c.body, crate::syntax::ast::ClassBody::Short(_))
                    || c.kind == crate::syntax::ast::ClassKind::Connector
                    || c.kind == crate::syntax::ast::ClassKind::Function
                {
                    continue;
                }
                // Parameters without a default (a spring's `c`) get one here.
                let defaults: Vec<(&str, &str)> = [
                    ("c", "1"),
                    ("d", "1"),
                    ("m", "1"),
                    ("k", "1"),
                    ("tau_coulomb", "1"),
                    ("f_coulomb", "1"),
                    ("smax", "1"),
                    ("smin", "-1"),
                ]
                .to_vec();
                let src = "model Dummy end Dummy;";
                let mut comp = compile_bytes(
                    "lib.vib",
                    src.as_bytes(),
                    &Options { model: Some(name.clone()), overrides: Vec::new(), ..Default::default() },
                );
                if comp.diagnostics.iter().any(|d| d.code == "E0305") {
                    let overrides: Vec<String> = defaults
                        .iter()
                        .filter(|(p, _)| {
                            comp.diagnostics.iter().any(|d| d.message.contains(&format!("parameter `{p}`")))
                        })
                        .map(|(p, v)| format!("{p}={v}"))
                        .collect();
                    comp = compile_bytes(
                        "lib.vib",
                        src.as_bytes(),
                        &Options { model: Some(name.clone()), overrides, ..Default::default() },
                    );
                }
                // A component alone may be unbalanced (E04xx); nothing else may fail.
                let errors: Vec<_> =
                    comp.diagnostics.iter().filter(|d| d.is_error() && !d.code.starts_with("E04")).collect();
                assert!(errors.is_empty(), "{name}: {errors:?}");
                if let Some(m) = comp.model {
                    if pkg.name.name == "Translational" {
                        // A Boolean or an Integer (a mode) has no unit.
                        for v in m.variables.iter().filter(|v| v.ty == crate::flatten::flat::ScalarType::Real) {
                            assert!(v.unit.is_some(), "{name}: `{}` has no unit", v.name);
                        }
                    }
                }
                checked += 1;
            }
        }
    }
    assert!(checked >= 9, "only {checked} classes checked");
}

#[test]
fn non_utf8_and_empty_input() {
    let c = compile_bytes("bin.vib", &[0x7f, b'E', b'L', b'F', 0, 0xff, 0xfe], &Options::default());
    assert_eq!(c.diagnostics.iter().map(|d| d.code).collect::<Vec<_>>(), ["E0002"]);
    let c = compile_bytes("empty.vib", b"   \n", &Options::default());
    assert_eq!(c.diagnostics.iter().map(|d| d.code).collect::<Vec<_>>(), ["E0003"]);
}

mod robustness {
    use super::*;
    use proptest::prelude::*;
    use std::sync::mpsc;
    use std::time::Duration;

    const SEEDS: &[&str] = &[
        EXAMPLE1,
        include_str!("../../examples/mass_chain.vib"),
        include_str!("../../stdlib/Translational.vib"),
        include_str!("../../stdlib/Blocks.vib"),
    ];

    /// Compiles on another thread and fails if that takes more than 20 s
    /// (a hang) or panics.
    fn compiles_in_time(bytes: Vec<u8>) -> Result<(), TestCaseError> {
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let c = compile_bytes("fuzz.vib", &bytes, &Options::default());
            let _ = tx.send(c.diagnostics.len());
        });
        match rx.recv_timeout(Duration::from_secs(20)) {
            Ok(_) => Ok(()),
            Err(mpsc::RecvTimeoutError::Timeout) => Err(TestCaseError::fail("the front end hung")),
            Err(mpsc::RecvTimeoutError::Disconnected) => Err(TestCaseError::fail("the front end panicked")),
        }
    }

    #[derive(Debug, Clone)]
    enum Edit {
        Insert(usize, Vec<u8>),
        Delete(usize, usize),
        Replace(usize, u8),
        Duplicate(usize, usize),
    }

    fn apply(seed: &str, edits: &[Edit]) -> Vec<u8> {
        let mut b = seed.as_bytes().to_vec();
        for e in edits {
            let n = b.len().max(1);
            match e {
                Edit::Insert(at, bytes) => {
                    let at = at % (b.len() + 1);
                    b.splice(at..at, bytes.iter().copied());
                }
                Edit::Delete(at, len) => {
                    let at = at % n;
                    let end = (at + len).min(b.len());
                    if at < end {
                        b.drain(at..end);
                    }
                }
                Edit::Replace(at, byte) => {
                    if !b.is_empty() {
                        let at = at % b.len();
                        b[at] = *byte;
                    }
                }
                Edit::Duplicate(at, len) => {
                    let at = at % n;
                    let end = (at + len).min(b.len());
                    let piece: Vec<u8> = b[at.min(end)..end].to_vec();
                    b.splice(at..at, piece);
                }
            }
        }
        b
    }

    /// Fragments that make mutations hit interesting syntax.
    fn fragment() -> impl Strategy<Value = Vec<u8>> {
        prop_oneof![
            proptest::collection::vec(any::<u8>(), 0..8),
            proptest::sample::select(vec![
                "(",
                ")",
                "{",
                "}",
                "[",
                "]",
                ";",
                "=",
                ".",
                ",",
                "\"",
                "/*",
                "*/",
                "//",
                "end ",
                "model ",
                "package ",
                "connect(",
                "der(",
                "for i in 1:N loop ",
                "end for;",
                "if ",
                "then ",
                "else ",
                "extends ",
                "import ",
                "each ",
                "final ",
                "parameter ",
                "flow ",
                "1e999",
                "-",
                "^",
                ":",
                "annotation(",
                "\n",
                "\u{00e9}",
                "\u{FEFF}",
            ])
            .prop_map(|s: &str| s.as_bytes().to_vec()),
        ]
    }

    fn edit() -> impl Strategy<Value = Edit> {
        prop_oneof![
            (any::<usize>(), fragment()).prop_map(|(a, f)| Edit::Insert(a, f)),
            (any::<usize>(), 0usize..40).prop_map(|(a, l)| Edit::Delete(a, l)),
            (any::<usize>(), any::<u8>()).prop_map(|(a, b)| Edit::Replace(a, b)),
            (any::<usize>(), 0usize..200).prop_map(|(a, l)| Edit::Duplicate(a, l)),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            compiles_in_time(bytes)?;
        }

        #[test]
        fn mutated_models_never_panic(seed in 0usize..SEEDS.len(), edits in proptest::collection::vec(edit(), 1..6)) {
            compiles_in_time(apply(SEEDS[seed], &edits))?;
        }
    }
}

/// A crash inside the compiler (a bug) is not a crash of the caller: the
/// compilation it returns carries E9999, names the file and asks for a
/// report, and has no model.
#[test]
fn an_internal_error_is_a_diagnostic_not_a_crash() {
    let c = crate::internal_error("broken.vib");
    assert!(c.model.is_none() && !c.balanced);
    assert_eq!(c.diagnostics.len(), 1);
    let d = &c.diagnostics[0];
    assert_eq!(d.code, "E9999");
    assert!(d.is_error() && d.message.contains("`broken.vib`"), "{}", d.message);
    assert!(d.hint.as_deref().is_some_and(|h| h.contains("report")), "{:?}", d.hint);
}

fn flat_model(src: &str, model: &str) -> Compilation {
    let opts = Options { model: Some(model.to_string()), ..Default::default() };
    compile_bytes("test.vib", src.as_bytes(), &opts)
}

#[test]
fn package_constants_are_found_in_enclosing_packages_imports_and_by_full_name() {
    let src = r#"
package P
  constant Real g = 9.81;
  constant Integer n = 3;
  constant Real twice = 2 * g "uses a constant of its own package";
  package Q
    constant Real h = g + 1 "found in the enclosing package";
  end Q;
  model M
    import P.Q.h;
    parameter Real a = twice;
    parameter Real b = h;
    parameter Real c = P.Q.h * n;
    Real x[n];
  equation
    for i in 1:n loop
      x[i] = i * g;
    end for;
  end M;
end P;
"#;
    let c = flat_model(src, "P.M");
    let errors: Vec<String> = c.diagnostics.iter().filter(|d| d.is_error()).map(|d| d.message.clone()).collect();
    assert!(errors.is_empty(), "{errors:#?}");
    let m = c.model.expect("model");
    assert!((value(&m, "a") - 2.0 * 9.81).abs() < 1e-12);
    assert!((value(&m, "b") - 10.81).abs() < 1e-12);
    assert!((value(&m, "c") - 3.0 * 10.81).abs() < 1e-12);
    // `n` sized the array: a constant is structural.
    assert!(m.variables.iter().any(|v| v.name == "x[3]"));
}

#[test]
fn a_cyclic_or_non_constant_package_element_is_an_error() {
    let src = "package P\n  constant Real a = b;\n  constant Real b = a;\n  model M\n    parameter Real x = a;\n  end M;\nend P;\n";
    let c = flat_model(src, "P.M");
    assert!(c.diagnostics.iter().any(|d| d.code == "E0304" && d.message.contains("depends on itself")));
    let src = "package P\n  parameter Real k = 1;\n  model M\n    parameter Real x = P.k;\n  end M;\nend P;\n";
    let c = flat_model(src, "P.M");
    assert!(
        c.diagnostics.iter().any(|d| d.code == "E0202" && d.message.contains("not a constant")),
        "{:#?}",
        c.diagnostics
    );
}

#[test]
fn builtin_enumerations_are_types_of_structural_parameters() {
    let src = r#"
model M
  parameter StateSelect ss = StateSelect.prefer;
  parameter AssertionLevel level = AssertionLevel.warning;
  Real x(start = 1, fixed = true, stateSelect = ss);
  Real y = if ss == StateSelect.prefer then 1 else 2;
  Real z = if level <> AssertionLevel.warning then 1 else 2;
equation
  der(x) = -x;
end M;
"#;
    let m = flat(src);
    assert_eq!(var(&m, "x").state_select, crate::flatten::flat::StateSelect::Prefer);
    // The comparisons were decided at compile time: y = 1, z = 2.
    let text = m.to_text();
    assert!(text.contains("y = 1"), "{text}");
    assert!(text.contains("z = 2"), "{text}");
    // Enumeration parameters are not flat variables.
    assert!(!m.variables.iter().any(|v| v.name == "ss" || v.name == "level"));
    assert!(error_codes(
        "model M\n  parameter StateSelect s = StateSelect.sometimes;\n  Real x(stateSelect = s) = 1;\nend M;\n"
    )
    .contains(&"E0202"));
    assert!(error_codes("model M\n  parameter StateSelect s = 3;\n  Real x(stateSelect = s) = 1;\nend M;\n")
        .contains(&"E0306"));
    assert!(error_codes("model M\n  parameter StateSelect s = StateSelect.never;\n  Real x = s + 1;\nend M;\n")
        .contains(&"E0306"));
}

#[test]
fn operators_rewritten_by_the_front_end_follow_the_specification() {
    let src = r#"
model M
  parameter Integer d1 = div(7, 2);
  parameter Integer d2 = div(-7, 2) "truncates towards zero";
  parameter Integer r1 = rem(-7, 2) "has the sign of the dividend";
  parameter Real d3 = div(-7.5, 2);
  parameter Real r2 = rem(7.5, -2);
  parameter Real s = smooth(1, 2.5);
  parameter Real h = homotopy(simplified = 1, actual = 3);
  parameter Real l1 = semiLinear(2, 3, 5);
  parameter Real l2 = semiLinear(-2, 3, 5);
  parameter String text = "k = " + String(2.5) + ", n = " + String(3) + " in " + getInstanceName();
  Real x(start = 1, fixed = true);
  Real y = semiLinear(x, 2, 3) + smooth(0, x) + homotopy(actual = x, simplified = 0) + div(x, 2);
equation
  der(x) = -x;
  assert(s > 0, "s is " + String(s));
end M;
"#;
    let m = flat(src);
    assert_eq!(value(&m, "d1"), 3.0);
    assert_eq!(value(&m, "d2"), -3.0);
    assert_eq!(value(&m, "r1"), -1.0);
    assert_eq!(value(&m, "d3"), -3.0);
    assert_eq!(value(&m, "r2"), 7.5 - (-3.0) * (-2.0));
    assert_eq!(value(&m, "s"), 2.5);
    assert_eq!(value(&m, "h"), 3.0);
    assert_eq!(value(&m, "l1"), 6.0);
    assert_eq!(value(&m, "l2"), -10.0);
    let text = m.to_text();
    // The run-time forms: semiLinear as an if-expression, div by floor/ceil.
    assert!(
        text.contains("y = (if x >= 0 then 2*x else 3*x) + x + x + (if x/2 >= 0 then floor(x/2) else ceil(x/2));"),
        "{text}"
    );
    let c = compile_with("model M\n  parameter Real k = 1;\n  parameter Real x = div(k, 0);\nend M;\n", &[]);
    assert!(c.diagnostics.iter().any(|d| d.code == "E0306" && d.message.contains("by zero")));
    let c = compile_with("model M\n  Real x = homotopy(actual = 1, wrong = 2);\nend M;\n", &[]);
    assert!(c.diagnostics.iter().any(|d| d.code == "E0306" && d.message.contains("no argument `wrong`")));
}

#[test]
fn assert_levels_make_a_failed_parameter_check_a_warning() {
    let warn = "model M\n  parameter Real k = -1;\n  Real x = k;\nequation\n  assert(k > 0, \"k should be positive\", level = AssertionLevel.warning);\nend M;\n";
    let c = compile_with(warn, &[]);
    assert!(!c.has_errors(), "{:#?}", c.diagnostics);
    assert!(c.diagnostics.iter().any(|d| d.code == "W0308" && d.message.contains("k should be positive")));
    let err = warn.replace("AssertionLevel.warning", "AssertionLevel.error");
    assert!(error_codes(&err).contains(&"E0308"));
    let on_variables =
        "model M\n  Real x = time;\nequation\n  assert(x < 1, \"late\", AssertionLevel.warning);\nend M;\n";
    // On variables, the assert goes to the runtime as a warning-level one.
    let m = flat(on_variables);
    assert!(m.asserts.len() == 1 && m.asserts[0].warning && m.asserts[0].message == "late");
}

#[test]
fn conditional_components_exist_only_when_their_condition_holds() {
    let src = r#"
connector C
  Real s;
  flow Real f;
end C;
model Part
  parameter Boolean useSupport = false;
  C support(s = s_support, f = 0) if useSupport;
  Real s_support;
equation
  if not useSupport then
    s_support = 0;
  end if;
end Part;
model Wall
  C flange;
equation
  flange.s = 0.5;
end Wall;
model Top
  Part a;
  Part b(useSupport = true);
  Wall w1;
  Wall w2;
equation
  connect(a.support, w1.flange) "dropped: a.support is disabled";
  connect(b.support, w2.flange);
end Top;
"#;
    let m = flat(src);
    let names: Vec<&str> = m.variables.iter().map(|v| v.name.as_str()).collect();
    assert!(!names.iter().any(|n| n.starts_with("a.support")), "{names:?}");
    assert!(names.contains(&"b.support.s") && names.contains(&"b.support.f"), "{names:?}");
    // The dropped connection left w1.flange.f unconnected (so zero), and
    // useSupport became structural.
    assert!(var(&m, "b.useSupport").structural || !names.contains(&"b.useSupport"));
    let text = m.to_text();
    assert!(text.contains("b.support.s = w2.flange.s") || text.contains("w2.flange.s = b.support.s"), "{text}");
    let varying = "model M\n  Real x = time;\n  Real y = 1 if x > 1;\nend M;\n";
    assert!(error_codes(varying).contains(&"E0305"));
    let not_bool = "model M\n  Real y = 1 if 3;\nend M;\n";
    assert!(error_codes(not_bool).contains(&"E0306"));
}

#[test]
fn user_enumerations_are_types_literals_and_integers() {
    let src = r#"
package P
  type Init = enumeration(NoInit "no initialization", SteadyState, InitialState) "how to start";
  type Same = Init;
  model M
    parameter Init init = Init.SteadyState;
    parameter Same other = P.Init.InitialState;
    parameter Integer n = Integer(init);
    parameter Boolean later = other > init;
    Real x(start = 1, fixed = init == Init.InitialState);
    Real y = if init == Init.SteadyState then 1 else 2;
  equation
    der(x) = -x;
  end M;
end P;
"#;
    let c = flat_model(src, "P.M");
    let errors: Vec<String> = c.diagnostics.iter().filter(|d| d.is_error()).map(|d| d.message.clone()).collect();
    assert!(errors.is_empty(), "{errors:#?}");
    let m = c.model.expect("model");
    assert_eq!(value(&m, "n"), 2.0);
    assert_eq!(var(&m, "later").value, Some(1.0));
    assert_eq!(var(&m, "x").fixed, Some(false));
    assert!(m.to_text().contains("y = 1;"), "{}", m.to_text());
    let codes = |src: &str| {
        let c = flat_model(src, "P.M");
        c.diagnostics.iter().filter(|d| d.is_error()).map(|d| d.code).collect::<Vec<_>>()
    };
    let unknown = "package P\n  type E = enumeration(a, b);\n  model M\n    parameter E e = E.c;\n    Real x = if e == E.a then 1 else 0;\n  end M;\nend P;\n";
    assert!(codes(unknown).contains(&"E0202"));
    let mixed = "package P\n  type E = enumeration(a, b);\n  type F = enumeration(a, b);\n  model M\n    parameter Boolean s = E.a == F.a;\n    Real x = if s then 1 else 0;\n  end M;\nend P;\n";
    assert!(codes(mixed).contains(&"E0306"));
}

#[test]
fn function_classes_declared_builtin_are_the_built_ins_and_external_ones_are_calls_of_their_c_functions() {
    let src = r#"
package P
  package Math
    function mySin "declared as MSL declares Modelica.Math.sin"
      input Real u;
      output Real y;
    external "builtin" y = sin(u);
    end mySin;
    function twice
      input Real u;
      output Real y;
    algorithm
      y := 2 * u;
    end twice;
  end Math;
  model M
    parameter Real a = Math.mySin(0.5);
    Real x = Math.mySin(time);
  end M;
  model N
    Real x = Math.twice(time);
  end N;
end P;
"#;
    let c = flat_model(src, "P.M");
    assert!(!c.has_errors(), "{:#?}", c.diagnostics);
    let m = c.model.expect("model");
    assert!((value(&m, "a") - 0.5f64.sin()).abs() < 1e-15);
    assert!(m.to_text().contains("x = sin(time)"), "{}", m.to_text());
    // A function with an algorithm section is inlined into the equation.
    let c = flat_model(src, "P.N");
    assert!(!c.has_errors(), "{:#?}", c.diagnostics);
    assert!(c.model.expect("model").to_text().contains("x = 2*time"));
    // An external C function is a run-time call of its C function; the
    // default interface without an explicit call passes the inputs and
    // returns the single output.
    let c = flat_model(
        "function f input Real u; output Real y; external \"C\"; end f; model M Real x = f(time); end M;",
        "M",
    );
    assert!(!c.has_errors(), "{:#?}", c.diagnostics);
    let m = c.model.expect("model");
    let f = m.functions.functions.iter().find(|f| f.name == "f").expect("f");
    let x = f.external.as_ref().expect("external");
    assert_eq!(x.c_name, "f");
    assert!(matches!(x.args[..], [crate::function::ExternalArg::Local(0)]) && x.returns == Some(1), "{x:?}");
    assert!(crate::reduce_model(&m, &mut Vec::new()).is_ok());
}

/// The errors of a model that must fail, as (code, message, the source text
/// of the first label).
fn errors_at(src: &str) -> Vec<(&'static str, String, String)> {
    let c = compile_with(src, &[]);
    c.diagnostics
        .iter()
        .filter(|d| d.is_error())
        .map(|d| {
            (d.code, d.message.clone(), d.labels.first().map_or(String::new(), |l| c.sources.snippet(l.span).into()))
        })
        .collect()
}

/// Every construct that parses but is not supported yet is one E0310 that
/// names it, at the place it is written.
#[test]
fn unsupported_constructs_are_e0310_at_their_span() {
    let cases: &[(&str, &str, &str)] = &[
        ("model M stream Real h; equation h = 1; end M;", "`stream` variables are not supported yet", "h"),
        (
            "connector C Real p; flow Real f; stream Real h; end C; model M C c; equation c.p = 1; c.h = 1; end M;",
            "`stream` variables are not supported yet",
            "h",
        ),
        (
            "expandable connector Bus end Bus; model M Bus b; end M;",
            "`expandable connector`s are not supported yet",
            "Bus",
        ),
        (
            "operator record R Real re; end R; model M R r(re = 1); end M;",
            "`operator record`s are not supported yet",
            "R",
        ),
        (
            "function f input Real x; output Real y; algorithm y := x; end f; model M f g; end M;",
            "functions as component types are not supported yet",
            "f",
        ),
        ("type E = enumeration(a, b); model M E e; end M;", "`e`: enumeration variables are not supported yet", "e"),
        (
            "type E = enumeration(:); model M extends E; end M;",
            "enumeration(:) (an enumeration without literals) is not supported yet",
            "E",
        ),
        (
            "model B Real x = 1; end B; model M extends B(break x); end M;",
            "`break` in an `extends` modifier (selective model extension) is not supported yet",
            "break x",
        ),
        (
            "model A parameter Real k = 1; Real x = k; end A; model M A a(k = break); end M;",
            "`break` as a modifier value is not supported yet",
            "break",
        ),
        (
            "model M Real x = 1; external \"C\"; end M;",
            "`external` function bodies are not supported yet",
            "external \"C\";",
        ),
        (
            "model M Real x = pure(1); end M;",
            "`pure(...)` is a Modelica operator that vibc does not support yet",
            "pure",
        ),
        ("type DF = der(f, x); model M DF d; end M;", "`der(...)` function classes are not supported yet", "DF"),
    ];
    for (src, message, at) in cases {
        let errs = errors_at(src);
        assert_eq!(errs.len(), 1, "one error for {src}: {errs:#?}");
        let (code, msg, span) = &errs[0];
        assert_eq!((*code, msg.as_str(), span.as_str()), ("E0310", *message, *at), "for {src}");
    }
}

/// A class used by several instances reports its unsupported parts once.
#[test]
fn an_unsupported_construct_is_reported_once_per_place() {
    let src = "model A stream Real h; equation h = 1; end A; model M A a1, a2, a3; end M;";
    let errs = errors_at(src);
    assert_eq!(errs.len(), 1, "{errs:#?}");
}

/// Unsupported constructs in classes that the model does not use are not
/// errors: instantiation looks only at what it meets.
#[test]
fn unsupported_constructs_in_unused_classes_are_not_errors() {
    let m = flat(
        "package P
           function f input Real x; output Real y; algorithm y := x; end f;
           model W Real x; equation when x > 1 then reinit(x, 0); end when; end W;
           type E = enumeration(a, b);
           expandable connector Bus end Bus;
           operator record R Real re; end R;
           model C inner Real x; stream Real h; Real y if false; equation x = [1]; end C;
         end P;
         model M Real x(start = 1, fixed = true); equation der(x) = -x; end M;",
    );
    assert_eq!(m.variables.len(), 1);
}

/// Constructs that parse and are supported as they are: a plain
/// `replaceable` (instantiated as declared), global names (looked up from
/// the top level), quoted identifiers, `encapsulated`, `pure` functions
/// that are never called, annotations everywhere.
#[test]
fn replaceable_global_and_quoted_names_instantiate() {
    let m = flat(
        "model A
           replaceable parameter Real k = 2 constrainedby Real annotation(Dialog(group = \"g\"));
           Real x(start = 1, fixed = true) annotation(Evaluate = true);
         equation
           der(x) = -k*x;
         end A;
         encapsulated model M
           .A a;
           Real 'y z' = .Modelica.Constants.pi \"doc\" + \" more\";
           annotation(experiment(StopTime = 1));
         end M;",
    );
    assert_eq!(value(&m, "a.k"), 2.0);
    assert!(m.variables.iter().any(|v| v.name == "'y z'"));
    // `.A` is the top-level `A`, not `P.A`.
    let c = compile_bytes(
        "t.vib",
        b"package P model A Real wrong = 1; end A; model M .A a; end M; end P; model A Real right = 2; end A;",
        &Options { model: Some("P.M".into()), overrides: Vec::new(), ..Default::default() },
    );
    let model = c.model.expect("compiles");
    assert!(
        model.variables.iter().any(|v| v.name == "a.right"),
        "{:?}",
        model.variables.iter().map(|v| &v.name).collect::<Vec<_>>()
    );
}

/// Several instances and array elements meeting the same unsupported
/// expression or equation give one error.
#[test]
fn unsupported_expressions_are_reported_once_per_place() {
    let src = "model A Real x(start = 0); equation der(x) = delay(x, 1); end A;
               model M A a[3]; parameter Real p = pure(1); end M;";
    let mut codes: Vec<String> = errors_at(src).into_iter().map(|(c, m, _)| format!("{c} {m}")).collect();
    codes.sort();
    assert_eq!(
        codes,
        [
            "E0310 `delay(...)` is a Modelica operator that vibc does not support yet",
            "E0310 `pure(...)` is a Modelica operator that vibc does not support yet"
        ]
    );
}

#[test]
fn evaluate_true_and_final_parameters_are_structural() {
    let src = r#"
model M
  parameter Real a = 1 annotation(Evaluate = true);
  final parameter Real b = 2;
  parameter Real c = 3;
  parameter Real d = 4 annotation(Evaluate = false);
  Real x = a + b + c + d;
end M;
model Top
  M m(final c = 5);
  M n;
end Top;
"#;
    let m = flat(src);
    for (name, structural) in
        [("m.a", true), ("m.b", true), ("m.c", true), ("m.d", false), ("n.c", false), ("n.a", true)]
    {
        assert_eq!(var(&m, name).structural, structural, "{name}");
    }
}

#[test]
fn an_encapsulated_class_sees_outside_only_through_imports() {
    let src = r#"
package P
  constant Real k = 2;
  model Part
    Real x = 1;
  end Part;
  encapsulated model Closed
    Part p "not visible: P is outside";
  end Closed;
  encapsulated model Open
    import P.Part;
    import P.k;
    Part p;
    Real y = k;
  end Open;
end P;
"#;
    let c = flat_model(src, "P.Closed");
    assert!(c.diagnostics.iter().any(|d| d.code == "E0201" && d.message.contains("`Part`")), "{:#?}", c.diagnostics);
    let c = flat_model(src, "P.Open");
    assert!(!c.has_errors(), "{:#?}", c.diagnostics);
}

#[test]
fn an_if_equation_with_a_varying_condition_becomes_conditional_equations() {
    let src = "model M\n  Real x(start = 0, fixed = true);\n  Real u;\n  Real v;\n  Real w;\nequation\n  der(x) = u;\n  if time < 0.5 then\n    u = 1;\n    v = 2;\n    w = 1;\n  elseif initial() then\n    u = 3;\n    v = 4;\n    w = 2;\n  else\n    u = -1;\n    v = x;\n    2 * w = x;\n  end if;\nend M;\n";
    let m = flat(src);
    let text = m.to_text();
    assert!(text.contains("u = if time < 0.5 then 1 else if initial() then 3 else -1;"), "{text}");
    assert!(text.contains("v = if time < 0.5 then 2 else if initial() then 4 else x;"), "{text}");
    // Different left sides: the residuals.
    assert!(text.contains("0 = if time < 0.5 then w - 1 else if initial() then w - 2 else 2*w - x;"), "{text}");
    let unequal = "model M\n  Real u;\n  Real v;\nequation\n  if time < 0.5 then\n    u = 1;\n    v = 2;\n  else\n    u = -1;\n  end if;\n  v = 0;\nend M;\n";
    assert!(error_codes(unequal).contains(&"E0306"));
}

#[test]
fn cardinality_counts_the_connections_of_a_connector() {
    let src = r#"
connector C
  Real s;
  flow Real f;
end C;
model Port
  C a;
  parameter Integer n = cardinality(a);
equation
  if cardinality(a) == 0 then
    a.s = 0 "an unconnected port holds still";
  end if;
end Port;
model Wall
  C w;
equation
  w.s = 1;
end Wall;
model Top
  Port free;
  Port once;
  Port twice;
  Wall walls[2];
equation
  connect(once.a, walls[1].w);
  for i in 1:2 loop
    connect(twice.a, walls[i].w);
  end for;
end Top;
"#;
    let c = compile_with(src, &[]);
    let errors: Vec<String> = c.diagnostics.iter().filter(|d| d.is_error()).map(|d| d.message.clone()).collect();
    assert!(errors.iter().all(|e| !e.contains("cardinality")), "{errors:#?}");
    let m = c.model.expect("model");
    assert_eq!(value(&m, "free.n"), 0.0);
    assert_eq!(value(&m, "once.n"), 1.0);
    assert_eq!(value(&m, "twice.n"), 2.0);
    // The if-equation is kept only for the unconnected port.
    let text = m.to_text();
    assert!(text.contains("free.a.s = 0;") && !text.contains("once.a.s = 0;"), "{text}");
    let not_connector = "model M\n  Real x = 1;\n  parameter Integer n = cardinality(x);\nend M;\n";
    assert!(error_codes(not_connector).contains(&"E0306"));
    let in_size =
        "connector C\n  Real s;\n  flow Real f;\nend C;\nmodel M\n  C c;\n  Real x[cardinality(c) + 1];\nend M;\n";
    assert!(error_codes(in_size).contains(&"E0310"));
}

#[test]
fn a_global_name_and_the_same_name_unqualified_are_looked_up_apart() {
    // In P.M, `.A` is the top-level A and `A` is P.A, in one class (the
    // lookup cache keys the two apart).
    let src =
        "package P model A Real wrong = 1; end A; model M extends .A; A b; end M; end P; model A Real right = 2; end A;";
    let c = flat_model(src, "P.M");
    let names: Vec<String> = c.model.expect("compiles").variables.iter().map(|v| v.name.clone()).collect();
    assert!(names.contains(&"right".to_string()) && names.contains(&"b.wrong".to_string()), "{names:?}");
}

/// Arrays of two dimensions: sizes from bindings, slices, `end`,
/// comprehensions, reductions and matrix products, each value derived by
/// hand.
#[test]
fn matrices_slices_sizes_from_bindings_and_reductions() {
    let m = flat(
        "model A
           parameter Real M[2, 2] = [2, 0; 1, 3];
           parameter Real tab[:, 2] = [0, 1; 1, 3; 2, 7];
           parameter Real c[:] = tab[:, 2];
           parameter Integer n = size(tab, 1);
           parameter Integer cols = size(tab, 2);
           parameter Real last = tab[end, end];
           parameter Real total = sum(tab[i, 2]*i for i in 1:n);
           parameter Real biggest = max(c);
           parameter Real MM[2, 2] = M*M;
           parameter Real Mv[2] = M*{1, 1};
           parameter Real vM[2] = {1, 1}*M;
           parameter Real col[2, 1] = [5; 6];
           Real x[2](each start = 1, each fixed = true);
           Real y[3];
           Real s;
         equation
           der(x) = -M*x;
           y = c*time;
           s = max(y) + sum(x[i] for i in 1:2);
         end A;",
    );
    let v = |n: &str| value(&m, n);
    assert_eq!([v("c[1]"), v("c[2]"), v("c[3]")], [1.0, 3.0, 7.0]);
    assert_eq!((v("n"), v("cols"), v("last")), (3.0, 2.0, 7.0));
    // 1·1 + 3·2 + 7·3.
    assert_eq!(v("total"), 28.0);
    assert_eq!(v("biggest"), 7.0);
    // [2 0; 1 3]² = [4 0; 5 9]; M·{1,1} = {2, 4}; {1,1}·M = {3, 3}.
    assert_eq!([v("MM[1,1]"), v("MM[1,2]"), v("MM[2,1]"), v("MM[2,2]")], [4.0, 0.0, 5.0, 9.0]);
    assert_eq!([v("Mv[1]"), v("Mv[2]"), v("vM[1]"), v("vM[2]")], [2.0, 4.0, 3.0, 3.0]);
    assert_eq!([v("col[1,1]"), v("col[2,1]")], [5.0, 6.0]);
    // The matrix product in the equations, row by row.
    let text: Vec<String> = m.equations.iter().map(|e| m.equation_text(e)).collect();
    assert!(text.iter().any(|t| t.contains("der(x[2]) = -(M[2,1]*x[1] + M[2,2]*x[2])")), "{text:#?}");
    assert!(text.iter().any(|t| t.contains("s = max(max(y[1], y[2]), y[3]) + x[1] + x[2]")), "{text:#?}");
}

#[test]
fn array_shape_errors_have_codes() {
    let cases = [
        ("parameter Real t[:, 3] = [1, 2; 3, 4];", "E0303"),
        ("parameter Real t[2, 2] = [1, 2; 3];", "E0306"),
        ("parameter Real t[2] = [1, 2; 3, 4]*{1, 2, 3};", "E0306"),
        ("parameter Real t[2] = {1, 2}; parameter Real u = t[3];", "E0303"),
        ("parameter Real t[2, 2] = [1, 2; 3, 4]; parameter Real u = size(t, 3);", "E0306"),
    ];
    for (decl, code) in cases {
        let src = format!("model E {decl} Real x(start = 1, fixed = true); equation der(x) = -x; end E;");
        let codes = error_codes(&src);
        assert!(codes.contains(&code), "{decl}: expected {code}, got {codes:?}");
    }
}

/// `y[n]` with `n = size(cols, 1)` and `cols[:]` declared after `y`: the
/// array the size depends on is created first.
#[test]
fn arrays_are_created_after_the_arrays_their_sizes_depend_on() {
    let m = flat(
        "model O
           parameter Integer n = size(cols, 1);
           Real y[n];
           parameter Integer cols[:] = {1, 2, 3};
         equation
           y = {1, 2, 3}*time;
         end O;",
    );
    assert_eq!(m.variables.iter().filter(|v| v.name.starts_with("y[")).count(), 3);
}

/// `connect(force.y, sink.u)` with `force` an array of components is the
/// connection of each element's `y` (specification 10.6.1); a conditional
/// component's condition may name a parameter of an enumeration type
/// declared after it.
#[test]
fn members_of_component_arrays_connect_element_by_element() {
    let src = r#"
connector RealOutput = output Real;
connector RealInput = input Real;
model Constant
  parameter Real k = 1;
  RealOutput y;
equation
  y = k;
end Constant;
type Where = enumeration(here, there);
model Sink
  RealInput u[3];
  Real total;
  Constant extra if where == Where.there;
  parameter Where where = Where.here;
equation
  total = u[1] + u[2] + u[3];
end Sink;
model M
  Constant force[3](k = {1, 2, 4});
  Sink sink;
equation
  connect(force.y, sink.u);
end M;
"#;
    let c = flat_model(src, "M");
    assert!(!c.has_errors(), "{:#?}", c.diagnostics);
    assert!(c.balanced);
    let m = c.model.expect("model");
    let text = m.to_text();
    for i in 1..=3 {
        assert!(
            text.contains(&format!("force[{i}].y = sink.u[{i}]"))
                || text.contains(&format!("sink.u[{i}] = force[{i}].y")),
            "{text}"
        );
    }
    assert!(!m.variables.iter().any(|v| v.name.starts_with("sink.extra")), "extra is absent: where = here");
}

/// An instance-tree node is 160 bytes (it was 224): a scalar's attribute
/// modifiers are a list, not a modification with a binding of its own,
/// and no node keeps its full path (`instantiate::path` derives it). The
/// 10,000-mass chain has 250,000 nodes. The path derived is the one a
/// flat variable is named by, through arrays of components and of arrays.
#[test]
fn instance_nodes_stay_small_and_derive_their_paths() {
    assert_eq!(std::mem::size_of::<crate::instantiate::Instance>(), 160);
    let m = flat(
        "model M
           model C
             Real x[2, 2];
           equation
             x = [1, 2; 3, 4];
           end C;
           C c[2];
           Real y;
         equation
           y = 0;
         end M;",
    );
    let names: Vec<&str> = m.variables.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "c[1].x[1,1]",
            "c[1].x[1,2]",
            "c[1].x[2,1]",
            "c[1].x[2,2]",
            "c[2].x[1,1]",
            "c[2].x[1,2]",
            "c[2].x[2,1]",
            "c[2].x[2,2]",
            "y"
        ]
    );
}

/// A flat variable is 152 bytes (it was 256): the attributes few
/// variables set (`displayUnit`, `min`, `max`, `nominal`) live out of line,
/// and only on the variables that set one; bindings and start expressions
/// are boxed. A chain of 10,000 masses has 190,000 variables.
#[test]
fn flat_variables_stay_small_and_keep_their_rare_attributes() {
    assert_eq!(std::mem::size_of::<crate::FlatVar>(), 152);
    let m = flat(
        "model M
           parameter Real k(min = 0, max = 10, displayUnit = \"kN/m\") = 2 \"stiffness\";
           Real x(nominal = 1e-3, start = 1, fixed = true);
           Real y;
         equation
           der(x) = -k*x;
           y = 2*x;
         end M;",
    );
    let k = var(&m, "k");
    assert_eq!((k.min(), k.max(), k.nominal()), (Some(0.0), Some(10.0), None));
    assert_eq!(k.display_unit().map(|u| &**u), Some("kN/m"));
    assert_eq!(k.doc.as_deref(), Some("stiffness"));
    let x = var(&m, "x");
    assert_eq!((x.min(), x.max(), x.nominal()), (None, None, Some(1e-3)));
    assert_eq!(x.start.as_deref(), Some(&FExpr::Const(1.0)));
    let y = var(&m, "y");
    assert!(y.rare.is_none(), "nothing allocated for a variable without them");
    assert!(m.to_text().contains("Real k(displayUnit = \"kN/m\", min = 0, max = 10"), "{}", m.to_text());
}
