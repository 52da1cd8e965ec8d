//! Functions: compile-time calls (values derived by hand here), their
//! errors, and how calls in equations are inlined or kept.

use crate::{compile_bytes, Compilation, FExpr, FlatModel, Options};

fn compile(src: &str) -> Compilation {
    compile_bytes("f.vib", src.as_bytes(), &Options::default())
}

fn flat(src: &str) -> FlatModel {
    let c = compile(src);
    let errors: Vec<String> =
        c.diagnostics.iter().filter(|d| d.is_error()).map(|d| format!("{} {}", d.code, d.message)).collect();
    assert!(errors.is_empty(), "unexpected errors: {errors:#?}");
    assert!(c.balanced, "not balanced");
    c.model.expect("model")
}

fn value(m: &FlatModel, name: &str) -> f64 {
    let v = m.variables.iter().find(|v| v.name == name).unwrap_or_else(|| panic!("no {name}"));
    v.value.unwrap_or_else(|| panic!("{name} has no value"))
}

/// The errors' codes and messages.
fn errors(src: &str) -> Vec<(&'static str, String)> {
    compile(src).diagnostics.into_iter().filter(|d| d.is_error()).map(|d| (d.code, d.message)).collect()
}

const LIBRARY: &str = "
package F
  function interp \"linear interpolation, with a search from iLast\"
    input Real x[:];
    input Real y[size(x, 1)];
    input Real xi;
    input Integer iLast = 1;
    output Real yi;
    output Integer iNew = 1;
  protected
    Integer i;
    Integer nx = size(x, 1);
  algorithm
    assert(nx > 1, \"at least two points\");
    i := min(max(iLast, 1), nx - 1);
    if xi >= x[i] then
      while i < nx and xi >= x[i] loop
        i := i + 1;
      end while;
      i := i - 1;
    else
      while i > 1 and xi < x[i] loop
        i := i - 1;
      end while;
    end if;
    yi := y[i] + (y[i + 1] - y[i])*(xi - x[i])/(x[i + 1] - x[i]);
    iNew := i;
  end interp;
  function fact
    input Integer n;
    output Integer f;
  algorithm
    f := if n <= 1 then 1 else n*fact(n - 1);
  end fact;
  function stats \"sum and largest element, leaving the loop at a negative one\"
    input Real v[:];
    output Real s = 0;
    output Real m;
  algorithm
    m := v[1];
    for k in 1:size(v, 1) loop
      if v[k] < 0 then
        break;
      end if;
      s := s + v[k];
      m := max(m, v[k]);
    end for;
  end stats;
  function second \"the second output of stats\"
    input Real v[:];
    output Real m;
  protected
    Real s;
  algorithm
    (s, m) := stats(v);
    if s > 100 then
      m := -1;
      return;
    end if;
    m := 2*m;
  end second;
  function squares
    input Integer n;
    output Real q[n];
  algorithm
    for i in 1:n loop
      q[i] := i^2;
    end for;
  end squares;
  function firstOf \"an index taken with end\"
    input Real v[:];
    output Real last = v[end];
  algorithm
  end firstOf;
end F;
";

#[test]
fn functions_run_at_compile_time_with_the_hand_computed_values() {
    let m = flat(&format!(
        "{LIBRARY}
        model M
          parameter Real a = F.interp({{0, 1, 2}}, {{0, 10, 40}}, 1.5);
          parameter Real b = F.interp({{0, 1, 2}}, {{0, 10, 40}}, -1, iLast = 2);
          parameter Real c = F.interp(xi = 0.25, y = {{1, 3}}, x = {{0, 1}});
          parameter Integer f = F.fact(6);
          parameter Real s = F.stats({{1, 5, 2, -1, 100}});
          parameter Real m2 = F.second({{1, 5, 2}});
          parameter Real big = F.second({{60, 70}});
          parameter Real q[3] = F.squares(3);
          parameter Real l = F.firstOf({{4, 5, 6}});
          Real x(start = 1, fixed = true);
        equation
          der(x) = -a*x;
        end M;"
    ));
    // Between (1, 10) and (2, 40): 10 + 30·0.5.
    assert_eq!(value(&m, "a"), 25.0);
    // Left of the table: the first segment extrapolated, 0 + 10·(−1).
    assert_eq!(value(&m, "b"), -10.0);
    assert_eq!(value(&m, "c"), 1.5);
    assert_eq!(value(&m, "f"), 720.0);
    // The loop stops at −1: 1 + 5 + 2.
    assert_eq!(value(&m, "s"), 8.0);
    assert_eq!(value(&m, "m2"), 10.0);
    assert_eq!(value(&m, "big"), -1.0);
    assert_eq!([value(&m, "q[1]"), value(&m, "q[2]"), value(&m, "q[3]")], [1.0, 4.0, 9.0]);
    assert_eq!(value(&m, "l"), 6.0);
}

#[test]
fn failing_calls_name_the_function_its_arguments_and_the_cause() {
    let src = format!(
        "{LIBRARY}
        function deep
          input Integer n;
          output Integer r;
        algorithm
          r := deep(n + 1);
        end deep;
        function forever
          input Integer n;
          output Integer r = 0;
        algorithm
          while n > 0 loop
            r := r + 1;
          end while;
        end forever;
        model M
          parameter Real a = F.interp({{1}}, {{2}}, 0);
          parameter Integer d = deep(1);
          parameter Integer e = forever(1);
          parameter Real z = F.interp({{0, 0}}, {{1, 2}}, 0.5);
          Real x(start = 1, fixed = true);
        equation
          der(x) = -x;
        end M;"
    );
    let errs = errors(&src);
    let find = |needle: &str| {
        errs.iter().find(|(_, m)| m.contains(needle)).unwrap_or_else(|| panic!("no error with {needle:?} in {errs:#?}"))
    };
    assert_eq!(find("at least two points").0, "E0316");
    assert_eq!(find("recursed deeper than").0, "E0316");
    assert_eq!(find("did not finish within").0, "E0316");
    // x[i + 1] − x[i] = 0: the division by zero inside the function.
    assert_eq!(find("division by zero").0, "E0316");
    // The call chain, innermost first, with the arguments.
    let c = compile(&src);
    let d = c.diagnostics.iter().find(|d| d.message.contains("at least two points")).expect("assert");
    assert!(d.notes.iter().any(|n| n.contains("F.interp(x = {1}, y = {2}, xi = 0, iLast = 1)")), "{:?}", d.notes);
}

#[test]
fn bad_calls_and_bad_bodies_are_errors_with_codes() {
    let cases = [
        ("parameter Real a = F.interp({0, 1}, {0, 1});", "E0306", "needs its argument `xi`"),
        ("parameter Real a = F.interp({0, 1}, {0, 1}, 0, 1, 2);", "E0306", "takes 4 argument(s)"),
        ("parameter Real a = F.interp({0, 1}, {0, 1}, xj = 0);", "E0306", "has no input `xj`"),
        ("parameter Real a = F.interp({0, 1}, {0, 1, 2}, 0);", "E0316", "size 3 in dimension 1, 2 declared"),
        ("parameter Real a = G.assignsInput(1);", "E0306", "is an input of `G.assignsInput`"),
        ("parameter Real a = G.unknownName(1);", "E0202", "unknown name `zz`"),
        ("parameter Real a = G.noOutput(1);", "E0306", "has no output"),
    ];
    for (decl, code, needle) in cases {
        let src = format!(
            "{LIBRARY}
            package G
              function assignsInput input Real u; output Real y; algorithm u := 2; y := u; end assignsInput;
              function unknownName input Real u; output Real y; algorithm y := zz; end unknownName;
              function noOutput input Real u; algorithm assert(u > 0, \"u\"); end noOutput;
            end G;
            model M
              {decl}
              Real x(start = 1, fixed = true);
            equation
              der(x) = -x;
            end M;"
        );
        let errs = errors(&src);
        assert!(
            errs.iter().any(|(c, m)| *c == code && m.contains(needle)),
            "{decl}: expected {code} {needle:?}, got {errs:#?}"
        );
    }
}

/// A function that is a sequence of assignments becomes part of the
/// equation; one with loops stays a call (run by the interpreter on the
/// runtime's tape, its derivative built from its body).
#[test]
fn straight_line_functions_are_inlined_and_others_are_counted() {
    let m = flat(
        "function rate
           input Real x;
           input Real k = 3;
           output Real y;
         protected
           Real kk;
         algorithm
           kk := k*k;
           y := -kk*x;
         end rate;
         function looped
           input Real x;
           output Real y = 0;
         algorithm
           for i in 1:2 loop
             y := y - x/2;
           end for;
         end looped;
         model M
           Real x(start = 1, fixed = true);
           Real z(start = 1, fixed = true);
         equation
           der(x) = rate(x, k = 2);
           der(z) = looped(z);
         end M;",
    );
    let rhs: Vec<&FExpr> = m.equations.iter().map(|e| &e.rhs).collect();
    let text: Vec<String> = rhs.iter().map(|e| m.expr_text(e)).collect();
    assert_eq!(text[0], "-2*2*x", "inlined body: {text:?}");
    assert!(matches!(rhs[1], FExpr::FnCall(call) if call.name == "looped" && call.args.len() == 1), "{text:?}");
    let sys = crate::reduce_model(&m, &mut Vec::new()).unwrap_or_else(|d| panic!("{}", d.message));
    // The Jacobian will call the derivative built from the body.
    let f = sys.pool.functions.functions.iter().find(|f| f.name == "looped").expect("looped");
    let d = sys.pool.functions.get(f.generated.expect("a derivative"));
    assert_eq!((d.name.as_str(), d.inputs.len(), d.outputs.len()), ("der(looped)", 2, 1));
}

/// The derivative built from a body, run by the interpreter, against the
/// derivative derived by hand: f(x) = Σᵢ₌₁³ sin(i·x)·x^i, so
/// f'(x) = Σ i·cos(i·x)·x^i + sin(i·x)·i·x^(i−1).
#[test]
fn derivatives_built_from_bodies_match_the_hand_derived_ones() {
    let m = flat(
        "function f
           input Real x;
           output Real y = 0;
         protected
           Real t;
         algorithm
           for i in 1:3 loop
             t := sin(i*x)*x^i;
             y := y + t;
           end for;
         end f;
         model M
           Real x(start = 0.3, fixed = true);
         equation
           der(x) = f(x);
         end M;",
    );
    let mut table = m.functions.clone();
    let id = crate::function::FnId(table.functions.iter().position(|f| f.name == "f").expect("f") as u32);
    let d = crate::function::derivative::derivative(&mut table, id, false).expect("differentiable");
    for x in [0.3, -1.2, 2.0] {
        let exact: f64 = (1..=3)
            .map(|i| {
                let i = i as f64;
                i * (i * x).cos() * x.powf(i) + (i * x).sin() * i * x.powf(i - 1.0)
            })
            .sum();
        let args = vec![Some(crate::value::Value::Real(x)), Some(crate::value::Value::Real(1.0))];
        let (out, _) = crate::function::interp::call(&table, d, args).expect("runs");
        let got = out[0].as_f64().expect("a number");
        assert!((got - exact).abs() < 1e-12 * exact.abs().max(1.0), "f'({x}) = {got}, expected {exact}");
    }
}

/// An `assert` at level warning inside a function called at compile time
/// is W0309, and the call goes on to its value.
#[test]
fn a_warning_assert_in_a_function_is_w0309_and_the_call_goes_on() {
    let c = compile(
        "function clip
           input Real x;
           output Real y;
         algorithm
           assert(x <= 1, \"x is clipped to 1\", AssertionLevel.warning);
           y := min(x, 1);
         end clip;
         model M
           parameter Real k = clip(3);
           Real x(start = 1, fixed = true);
         equation
           der(x) = -k*x;
         end M;",
    );
    assert!(!c.has_errors(), "{:?}", c.diagnostics);
    let w = c.diagnostics.iter().find(|d| d.code == "W0309").expect("W0309");
    assert!(w.message.contains("x is clipped to 1") && w.message.contains("clip"), "{}", w.message);
    assert_eq!(value(c.model.as_ref().expect("model"), "k"), 1.0);
}

/// Relations in a function generate no events (specification 8.5): an
/// inlined body keeps its `if` conditions literal, inside `noEvent`.
#[test]
fn inlined_conditions_generate_no_events() {
    let m = flat(
        "function ramp
           input Real x;
           output Real y;
         algorithm
           y := if x > 0 then x else 0;
         end ramp;
         model M
           Real x(start = -1, fixed = true);
           Real y;
         equation
           der(x) = 1;
           y = ramp(x);
         end M;",
    );
    let text: Vec<String> = m.equations.iter().map(|e| m.equation_text(e)).collect();
    assert!(text.iter().any(|t| t.contains("y = if noEvent(x > 0) then x else 0")), "{text:#?}");
}

const RECORDS: &str = "
record Rot2 \"a planar rotation: T = [cos, sin; -sin, cos], w its angular velocity\"
  Real T[2,2];
  Real w;
end Rot2;
record Spec \"a constructor with defaults\"
  Real k = 4;
  Real m = 1;
end Spec;
function planar
  input Real phi;
  input Real w = 0;
  output Rot2 R;
algorithm
  R := Rot2(T = [cos(phi), sin(phi); -sin(phi), cos(phi)], w = w);
end planar;
function compose \"the rotation R2 after R1\"
  input Rot2 R1;
  input Rot2 R2;
  output Rot2 R;
algorithm
  R := Rot2(T = R2.T*R1.T, w = R1.w + R2.w);
end compose;
function edited \"fields assigned one by one\"
  input Real a;
  output Rot2 R;
algorithm
  R.T := a*identity(2);
  R.w := 2*a;
  R.T[1, 2] := 7;
end edited;
function scaled \"a record input read field by field\"
  input Spec s;
  input Real f;
  output Spec out;
algorithm
  out := Spec(k = s.k*f, m = s.m);
end scaled;
";

/// Records at compile time: constructors with defaults, positional and
/// named arguments; functions that take, build and edit records; a
/// record binding split over the fields.
#[test]
fn records_are_built_passed_and_returned_at_compile_time() {
    let m = flat(&format!(
        "{RECORDS}
         model M
           parameter Rot2 R = compose(planar(0.3), planar(0.4, w = 2));
           parameter Rot2 E = edited(3);
           parameter Spec a = Spec(m = 2);
           parameter Spec b = Spec(9);
           parameter Spec c;
           parameter Spec d = scaled(b, 0.5);
           Real x(start = 0, fixed = true);
         equation
           der(x) = R.w;
         end M;"
    ));
    // rot(0.4)·rot(0.3) = rot(0.7).
    let (c, s) = (0.7_f64.cos(), 0.7_f64.sin());
    for (name, want) in [("R.T[1,1]", c), ("R.T[1,2]", s), ("R.T[2,1]", -s), ("R.T[2,2]", c), ("R.w", 2.0)] {
        assert!((value(&m, name) - want).abs() < 1e-15, "{name} = {}, expected {want}", value(&m, name));
    }
    for (name, want) in [("E.T[1,1]", 3.0), ("E.T[1,2]", 7.0), ("E.T[2,1]", 0.0), ("E.T[2,2]", 3.0), ("E.w", 6.0)] {
        assert_eq!(value(&m, name), want, "{name}");
    }
    for (name, want) in [("a.k", 4.0), ("a.m", 2.0), ("b.k", 9.0), ("b.m", 1.0), ("c.k", 4.0), ("c.m", 1.0)] {
        assert_eq!(value(&m, name), want, "{name}");
    }
    assert_eq!((value(&m, "d.k"), value(&m, "d.m")), (4.5, 1.0));
}

/// Records in equations: a record equation is one equation per field, a
/// record binding of a variable one binding equation per field, and the
/// record functions are inlined into them.
#[test]
fn record_equations_are_one_equation_per_field() {
    let m = flat(&format!(
        "{RECORDS}
         model M
           Real phi(start = 0, fixed = true);
           Rot2 Ra = planar(phi, der(phi));
           Rot2 Rb;
         equation
           der(phi) = 1;
           Rb = compose(Ra, Ra);
         end M;"
    ));
    assert_eq!(m.equations.len(), 11, "der(phi), 5 for Ra, 5 for Rb");
    let text: Vec<String> =
        m.equations.iter().map(|e| format!("{} = {}", m.expr_text(&e.lhs), m.expr_text(&e.rhs))).collect();
    assert!(text.contains(&"Rb.w = Ra.w + Ra.w".to_string()), "{text:#?}");
    assert!(text.contains(&"Ra.T[1,2] = sin(phi)".to_string()), "{text:#?}");
    assert!(!m.equations.iter().any(|e| matches!(e.rhs, FExpr::FnCall(_))), "inlined: {text:#?}");
}

#[test]
fn misused_records_are_errors_with_codes() {
    let cases = [
        ("model M Rot2 R; Real x; equation R = planar(x) + planar(x); x = 1; end M;", "E0306", "operator `+` is not defined for the record `Rot2`"),
        ("model M Rot2 R; equation R = planar(R.q); end M;", "E0202", "no element `q`"),
        ("function f input Rot2 R; output Real y; algorithm y := R.q; end f; model M parameter Real y = f(planar(1)); end M;", "E0202", "the record `Rot2` has no field `q`"),
        ("function f input Real x; output Real y; algorithm y := x.k; end f; model M parameter Real y = f(1); end M;", "E0306", "it is a Real, not a record"),
        ("model M Rot2 R; Spec s; equation R = s; end M;", "E0306", "the records `Rot2` and `Spec` have different fields"),
        ("model M Rot2 R; Real x; equation R = x; x = 1; end M;", "E0306", "differ in size"),
        (
            "function g input Rot2 R; output Real y; algorithm for i in 1:2 loop y := R.w; end for; end g;
             model M Real y; Real x(start = 0, fixed = true); equation der(x) = 1; y = g(x); end M;",
            "E0306",
            "input 1 of `g` is the record `Rot2`, but the argument is not a record",
        ),
    ];
    for (model, code, message) in cases {
        let errs = errors(&format!("{RECORDS}\n{model}"));
        assert!(errs.iter().any(|(c, m)| *c == code && m.contains(message)), "{model}: {errs:#?}");
    }
}

/// A function named through a component (MultiBody's
/// `world.gravityAcceleration`): the component's short class definition
/// binds inputs to the component's parameters.
#[test]
fn a_function_named_through_a_component_takes_its_bound_inputs() {
    let m = flat(
        "function standard
           input Real r[2];
           input Real g;
           input Real n[2];
           output Real a[2];
         algorithm
           a := g*n + 0*r;
         end standard;
         model World
           parameter Real g = 9.81;
           parameter Real n[2] = {0, -2};
           replaceable function gravity = standard(g = g, n = n/sqrt(n*n));
         end World;
         model M
           World world(g = 3);
           parameter Real p[2] = world.gravity({1, 2});
           Real x(start = 0, fixed = true);
           Real a[2];
         equation
           a = world.gravity({x, 0});
           der(x) = a[2];
         end M;",
    );
    assert_eq!((value(&m, "p[1]"), value(&m, "p[2]")), (0.0, -3.0));
    assert!(!m.equations.iter().any(|e| matches!(e.rhs, FExpr::FnCall(_))), "inlined");
    assert_eq!(m.equations.len(), 3);
}

/// Parameters declared `fixed = false` and given by initial equations
/// from other parameters (MSL's filters) are bound parameters: their
/// values are computed when compiling, and the initial equations are gone.
#[test]
fn parameters_computed_by_initial_equations_are_bound() {
    let m = flat(
        "function coeffs
           input Integer n;
           output Real a[n];
           output Real b;
         algorithm
           for i in 1:n loop
             a[i] := i;
           end for;
           b := 10*n;
         end coeffs;
         model M
           parameter Integer n = 3;
           parameter Real a[n](each fixed = false);
           parameter Real b(fixed = false);
           parameter Real c(fixed = false);
           Real x(start = 0, fixed = true);
         initial equation
           (a, b) = coeffs(n);
           c = 2*b;
         equation
           der(x) = a[3] + c;
         end M;",
    );
    let got: Vec<f64> = ["a[1]", "a[2]", "a[3]", "b", "c"].iter().map(|n| value(&m, n)).collect();
    assert_eq!(got, vec![1.0, 2.0, 3.0, 30.0, 60.0]);
    assert!(m.initial_equations.is_empty(), "they became bindings");
}

/// An external function that calls `ModelicaError` (MSL's
/// `Modelica.Utilities.Streams.error`) fails the call with its message.
#[test]
fn modelica_error_fails_the_call_with_its_message() {
    let errs = errors(
        "package U
           function error
             input String string;
             external \"C\" ModelicaError(string);
           end error;
         end U;
         function f
           input Real x;
           output Real y;
         algorithm
           if x > 1 then
             U.error(\"x = \" + String(x) + \" is too big\");
           end if;
           y := x;
         end f;
         model M
           parameter Real p = f(2);
           Real z = p;
         end M;",
    );
    assert!(errs.iter().any(|(c, m)| *c == "E0316" && m.contains("x = 2 is too big")), "{errs:#?}");
}

const EXTERNAL: &str = "
package T
  class Table
    extends ExternalObject;
    function constructor
      input Real data[:, 2];
      output Table t;
      external \"C\" t = tableNew(data);
    end constructor;
    function destructor
      input Table t;
      external \"C\" tableFree(t);
    end destructor;
  end Table;
  function lookup
    input Table t;
    input Real x;
    output Real y;
    external \"C\" y = tableLookup(t, x);
  end lookup;
  function xmax
    input Table t;
    output Real x;
    external \"C\" x = tableMax(t);
  end xmax;
end T;
";

/// External functions and objects (MSL's tables) compile to what the
/// runtime calls: the object is a `FlatObject` with its constructor's
/// arguments evaluated now, a parameter bound by external code has no
/// value yet but keeps its binding (a run-time call), the C interface of
/// each function is recorded, and a value needed at compile time (an
/// array size) is E0310.
#[test]
fn external_functions_and_objects_compile_to_calls_the_runtime_makes() {
    use crate::function::ExternalArg;
    use crate::value::Value;
    let m = flat(&format!(
        "{EXTERNAL}
         model M
           parameter T.Table tab = T.Table([0, 0; 1, 2]);
           parameter Real top = T.xmax(tab);
           Real y;
         equation
           y = T.lookup(tab, time)*top;
         end M;"
    ));
    let top = m.variables.iter().find(|v| v.name == "top").expect("top");
    assert_eq!(top.value, None, "known only when external code runs");
    assert!(matches!(top.binding.as_deref(), Some(FExpr::FnCall(c)) if c.name == "T.xmax"), "{:?}", top.binding);
    assert!(
        matches!(&m.equations[0].rhs, FExpr::Binary(_, a, _) if matches!(**a, FExpr::FnCall(_))),
        "{}",
        m.expr_text(&m.equations[0].rhs)
    );
    assert_eq!(m.objects.len(), 1);
    let o = &m.objects[0];
    assert_eq!(m.var(o.var).name, "tab");
    assert!(m.var(o.var).structural, "an object cannot be set at run time");
    let rows = |r: [f64; 2]| Value::Array(r.iter().map(|x| Value::Int(*x as i64)).collect());
    assert_eq!(o.args, vec![Some(Value::Array(vec![rows([0.0, 0.0]), rows([1.0, 2.0])]))]);
    let ctor = m.functions.get(o.constructor);
    let x = ctor.external.as_ref().expect("external");
    assert_eq!(x.c_name, "tableNew");
    assert!(matches!(x.args[..], [ExternalArg::Local(0)]) && x.returns == Some(1), "{x:?}");
    let dtor = m.functions.get(o.destructor.expect("a destructor"));
    assert_eq!(dtor.external.as_ref().map(|x| x.c_name.as_str()), Some("tableFree"));
    assert!(crate::reduce_model(&m, &mut Vec::new()).is_ok(), "a model with external code reduces");
    // A record C code cannot take yet: the model still checks (an opaque
    // call), and the function says why a run cannot call it.
    let m = flat(
        "model M
           record R Real a; Real b; end R;
           function f input R r; output Real y; external \"C\" y = f(r); end f;
           Real z = f(R(time, 1));
         end M;",
    );
    let f = m.functions.functions.iter().find(|f| f.name == "M.f").expect("f");
    let why = f.external.as_ref().and_then(|x| x.unsupported.as_deref()).unwrap_or("");
    assert!(why.contains("a record (`r`)"), "{why}");

    let errs = errors(&format!(
        "{EXTERNAL}
         model M
           parameter T.Table tab = T.Table([0, 0; 1, 2]);
           Real z[integer(T.xmax(tab))];
         end M;"
    ));
    assert!(errs.iter().any(|(c, m)| *c == "E0310" && m.contains("needs the value of the external function `T.Table.constructor`")), "{errs:#?}");
}

/// An output the body leaves without a value fails the call (it would
/// otherwise be a silent zero).
#[test]
fn an_output_never_assigned_fails_the_call() {
    let errs = errors(
        "function f
           input Real x;
           output Real y;
           output Real z;
         algorithm
           if x > 0 then
             y := x;
             z := 2*x;
           else
             y := -x;
           end if;
         end f;
         model M
           parameter Real a = f(1);
           parameter Real b = f(-1);
           Real w = a + b;
         end M;",
    );
    assert_eq!(errs.len(), 1, "{errs:#?}");
    assert!(errs[0].0 == "E0316" && errs[0].1.contains("the output `z` of `f` is never assigned"), "{errs:#?}");
}

/// A stand-in for the runtime's loaded C code: `cube(x) = x³`,
/// `spread(x[:], a) = a·x` (an array output), written by hand.
#[derive(Debug)]
struct FakeC;

impl crate::function::ExternalCalls for FakeC {
    fn call(
        &self,
        _: crate::function::FnId,
        f: &crate::function::Function,
        args: &mut [crate::value::Value],
        ret: Option<&mut crate::value::Value>,
    ) -> Result<(), String> {
        use crate::value::Value;
        let x = f.external.as_ref().ok_or("not external")?;
        match x.c_name.as_str() {
            "cube" => {
                let Value::Real(v) = args[0] else { return Err("a Real".into()) };
                *ret.ok_or("a return value")? = Value::Real(v * v * v);
            }
            "spread" => {
                let (Value::Array(xs), Value::Real(a)) = (args[0].clone(), &args[2]) else { return Err("args".into()) };
                let a = *a;
                args[3] = Value::Array(
                    xs.iter()
                        .map(|v| if let Value::Real(v) = v { Value::Real(a * v * v) } else { Value::Real(f64::NAN) })
                        .collect(),
                );
            }
            other => return Err(format!("no {other}")),
        }
        Ok(())
    }
}

#[test]
fn an_external_function_is_differentiated_by_central_differences_through_its_c_code() {
    use crate::function::{derivative::derivative, interp::call};
    use crate::value::Value;
    let m = flat(
        "model M
           function cube input Real x; output Real y; external \"C\" y = cube(x); end cube;
           function spread input Real x[:]; input Real a; output Real y[size(x, 1)];
             external \"C\" spread(x, size(x, 1), a, y); end spread;
           Real u = cube(time);
           Real w[2] = spread({time, 2*time}, 3);
         end M;",
    );
    let mut table = m.functions.clone();
    table.externals = Some(std::sync::Arc::new(FakeC));
    let id = |name: &str| {
        crate::function::FnId(table.functions.iter().position(|f| f.name.ends_with(name)).expect("function") as u32)
    };
    let (cube, spread) = (id(".cube"), id(".spread"));
    // The function itself, through the stand-in.
    let (out, _) = call(&table, cube, vec![Some(Value::Real(2.0))]).expect("called");
    assert_eq!(out, vec![Value::Real(8.0)]);
    // d(x³) = 3x²·dx: at x = 2 along dx = 0.5, 6; the difference's error
    // is x·h² with h ≈ 6e-6·3/0.5, far below 1e-8.
    let d = derivative(&mut table, cube, false).expect("a derivative");
    let (out, _) = call(&table, d, vec![Some(Value::Real(2.0)), Some(Value::Real(0.5))]).expect("called");
    let Value::Real(dy) = out[0] else { panic!("a Real: {out:?}") };
    assert!((dy - 6.0).abs() < 1e-8, "d(x³) at 2 along 0.5: {dy}");
    // An array output, and an input (`a`) whose direction is zero:
    // y = a·x² elementwise, dy = 2·a·x·dx.
    let d = derivative(&mut table, spread, false).expect("a derivative");
    let xs = Value::Array(vec![Value::Real(1.0), Value::Real(-2.0)]);
    let dxs = Value::Array(vec![Value::Real(1.0), Value::Real(0.25)]);
    let args = vec![Some(xs), Some(Value::Real(3.0)), Some(dxs), Some(Value::Real(0.0))];
    let (out, _) = call(&table, d, args).expect("called");
    let Value::Array(dy) = &out[0] else { panic!("an array: {out:?}") };
    let expected = [2.0 * 3.0 * 1.0 * 1.0, 2.0 * 3.0 * -2.0 * 0.25];
    for (got, want) in dy.iter().zip(expected) {
        let Value::Real(g) = got else { panic!("{got:?}") };
        assert!((g - want).abs() < 1e-8, "{g} against {want}");
    }
    // Without C code (compiling), a call is not known yet: no value.
    let mut bare = m.functions.clone();
    bare.externals = None;
    let failure = call(&bare, cube, vec![Some(Value::Real(2.0))]).expect_err("no C code");
    assert!(failure.external.is_some(), "{failure:?}");
}
