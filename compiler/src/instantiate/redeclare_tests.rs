//! Tests of `inner`/`outer` and `replaceable`/`redeclare`: small models
//! whose flat form (which variables exist, their values and equations) is
//! derived by hand.

use crate::{compile_bytes, Compilation, FlatModel, Options};

fn compile(src: &str, model: &str) -> Compilation {
    let opts = Options { model: Some(model.to_string()), ..Default::default() };
    compile_bytes("test.vib", src.as_bytes(), &opts)
}

fn flat(src: &str, model: &str) -> (FlatModel, Vec<&'static str>) {
    let c = compile(src, model);
    let errors: Vec<String> =
        c.diagnostics.iter().filter(|d| d.is_error()).map(|d| format!("{} {}", d.code, d.message)).collect();
    assert!(errors.is_empty(), "unexpected errors: {errors:#?}");
    assert!(c.balanced, "model is not balanced");
    let warnings = c.diagnostics.iter().filter(|d| !d.is_error()).map(|d| d.code).collect();
    (c.model.expect("model"), warnings)
}

fn codes(src: &str, model: &str) -> Vec<&'static str> {
    compile(src, model).diagnostics.iter().filter(|d| d.is_error()).map(|d| d.code).collect()
}

fn names(m: &FlatModel) -> Vec<&str> {
    m.variables.iter().map(|v| v.name.as_str()).collect()
}

fn value(m: &FlatModel, name: &str) -> f64 {
    let v = m.variables.iter().find(|v| v.name == name).unwrap_or_else(|| panic!("no {name} in {:?}", names(m)));
    v.value.unwrap_or_else(|| panic!("{name} has no value"))
}

const WORLD: &str = r#"
model World
  parameter Real g = 9.81;
end World;
model Body
  outer World world;
  Real v(start = 0, fixed = true);
equation
  der(v) = world.g;
end Body;
model Mid
  Body b;
end Mid;
model Top
  Mid mid;
  inner World world(g = 3);
end Top;
model NoInner
  Mid mid;
end NoInner;
partial model PWorld
  parameter Real g = 1;
end PWorld;
model PBody
  outer PWorld world;
end PBody;
model PTop
  PBody b;
end PTop;
model Shared
  inner World world(g = 2);
  Mid m1;
  Body b2;
end Shared;
"#;

#[test]
fn an_outer_component_is_the_inner_one_two_levels_up() {
    let (m, warnings) = flat(WORLD, "Top");
    assert!(warnings.is_empty(), "{warnings:?}");
    // The outer `mid.b.world` has no variables: only the inner `world`.
    assert_eq!(names(&m), ["mid.b.v", "world.g"]);
    assert_eq!(value(&m, "world.g"), 3.0);
    let text = m.to_text();
    assert!(text.contains("der(mid.b.v) = world.g"), "{text}");
}

#[test]
fn every_outer_component_shares_one_inner() {
    let (m, _) = flat(WORLD, "Shared");
    assert_eq!(names(&m).iter().filter(|n| n.ends_with(".g")).count(), 1, "{:?}", names(&m));
    let text = m.to_text();
    assert!(text.contains("der(m1.b.v) = world.g") && text.contains("der(b2.v) = world.g"), "{text}");
}

#[test]
fn a_missing_inner_gets_a_default_with_a_warning_unless_its_class_is_partial() {
    let (m, warnings) = flat(WORLD, "NoInner");
    assert_eq!(warnings, ["W0202"]);
    assert_eq!(value(&m, "world.g"), 9.81);
    assert_eq!(codes(WORLD, "PTop"), ["E0215"]);
}

const REDECLARE: &str = r#"
model Spring
  parameter Real k = 1;
  Real f;
  Real x;
equation
  f = k * x;
end Spring;
model StiffSpring
  extends Spring(k = 4);
end StiffSpring;
model Osc
  replaceable Spring s constrainedby Spring;
  Real v(start = 0, fixed = true);
  Real x(start = 1, fixed = true);
equation
  s.x = x;
  der(x) = v;
  der(v) = -s.f;
end Osc;
model Top1
  Osc o(redeclare StiffSpring s);
end Top1;
model NotSpring
  parameter Real k = 1;
end NotSpring;
model Bad
  Osc o(redeclare NotSpring s);
end Bad;
model Elem
  extends Osc;
  redeclare StiffSpring s(k = 9);
end Elem;
model ViaExtends
  extends Osc(redeclare StiffSpring s(k = 16));
end ViaExtends;
model Fixed
  Spring s;
end Fixed;
model NotReplaceable
  Fixed f(redeclare StiffSpring s);
end NotReplaceable;
model Comp
  replaceable parameter Real x = 2;
end Comp;
model TopR
  Comp c(redeclare parameter Real x = 1);
end TopR;
model Gear
  parameter Real ratio = 1;
end Gear;
model Gear3
  extends Gear(ratio = 3);
end Gear3;
model Drive
  replaceable model G = Gear;
  G g;
  parameter Real r = g.ratio;
end Drive;
model ByModifier
  Drive d(redeclare model G = Gear3);
end ByModifier;
model Drive2
  extends Drive(redeclare model G = Gear(ratio = 5));
end Drive2;
model ByExtends
  Drive2 d;
end ByExtends;
model Drive3
  extends Drive;
  redeclare model extends G
    parameter Real extra = 2;
    Real z;
  equation
    z = extra * ratio;
  end G;
end Drive3;
model ClassExtends
  Drive3 d;
end ClassExtends;
model Outer2
  replaceable model H = Gear;
  Drive d(redeclare model G = H);
end Outer2;
model Passed
  Outer2 o(redeclare model H = Gear3);
end Passed;
package PMedium
  constant Real cp = 1;
end PMedium;
package Water
  constant Real cp = 4186;
end Water;
package Air
  constant Real R = 287;
end Air;
model Vessel
  replaceable package Medium = PMedium;
  parameter Real q = 2 * Medium.cp;
end Vessel;
model WithWater
  Vessel v(redeclare package Medium = Water);
end WithWater;
model WithAir
  Vessel v(redeclare package Medium = Air);
end WithAir;
"#;

#[test]
fn a_redeclared_component_type_is_instantiated_with_its_parameters() {
    let (m, _) = flat(REDECLARE, "Top1");
    assert_eq!(value(&m, "o.s.k"), 4.0);
    // Redeclared in the class body and through `extends`, with modifiers.
    let (m, _) = flat(REDECLARE, "Elem");
    assert_eq!(value(&m, "s.k"), 9.0);
    let (m, _) = flat(REDECLARE, "ViaExtends");
    assert_eq!(value(&m, "s.k"), 16.0);
    let (m, _) = flat(REDECLARE, "TopR");
    assert_eq!(value(&m, "c.x"), 1.0);
}

#[test]
fn a_redeclaration_must_fit_the_constraining_type_and_a_replaceable_element() {
    let c = codes(REDECLARE, "Bad");
    assert_eq!(c.first(), Some(&"E0216"), "{c:?}");
    assert_eq!(codes(REDECLARE, "NotReplaceable"), ["E0216"]);
}

#[test]
fn a_redeclared_class_is_used_wherever_the_replaceable_name_is() {
    let (m, _) = flat(REDECLARE, "ByModifier");
    assert_eq!(value(&m, "d.g.ratio"), 3.0);
    assert_eq!(value(&m, "d.r"), 3.0);
    let (m, _) = flat(REDECLARE, "ByExtends");
    assert_eq!(value(&m, "d.g.ratio"), 5.0);
    // Passed down: `H` of `o` is Gear3, and `G` of `o.d` is `H`.
    let (m, _) = flat(REDECLARE, "Passed");
    assert_eq!(value(&m, "o.d.g.ratio"), 3.0);
}

#[test]
fn class_extends_adds_elements_and_equations_to_the_inherited_class() {
    let (m, _) = flat(REDECLARE, "ClassExtends");
    assert_eq!(value(&m, "d.g.ratio"), 1.0);
    assert_eq!(value(&m, "d.g.extra"), 2.0);
    let text = m.to_text();
    assert!(text.contains("d.g.z = d.g.extra*d.g.ratio"), "{text}");
}

#[test]
fn names_in_a_replaceable_package_resolve_in_the_redeclared_one() {
    let (m, _) = flat(REDECLARE, "WithWater");
    assert_eq!(value(&m, "v.q"), 2.0 * 4186.0);
    let c = codes(REDECLARE, "WithAir");
    assert!(c.contains(&"E0216"), "{c:?}");
}

#[test]
fn the_same_declaration_inherited_twice_is_one_element() {
    let src = r#"
model A
  parameter Real a = 1;
end A;
model B
  extends A;
end B;
model C
  extends A;
  extends B;
end C;
"#;
    let (m, _) = flat(src, "C");
    assert_eq!(names(&m), ["a"]);
}

/// The cases that were E0310 before: each compiles now, to the values
/// derived by hand.
#[test]
fn inner_outer_and_redeclare_are_no_longer_unsupported() {
    let (m, w) = flat("model M inner Real x; equation x = 1; end M;", "M");
    assert!(w.is_empty(), "{w:?}");
    assert_eq!(names(&m), ["x"]);
    // The model's own outer component gets the default inner one.
    let (m, w) = flat("model M outer Real x; equation x = 1; end M;", "M");
    assert_eq!(w, ["W0202"]);
    assert_eq!(names(&m), ["x"]);
    let (m, _) = flat(
        "model A replaceable parameter Real x = 1; end A; model M A a(redeclare parameter Real x = 2); end M;",
        "M",
    );
    assert_eq!(value(&m, "a.x"), 2.0);
    let (m, _) = flat(
        "model A replaceable parameter Real x = 1; end A; model M extends A; redeclare parameter Real x = 2; end M;",
        "M",
    );
    assert_eq!(value(&m, "x"), 2.0);
    let src = "model B replaceable model I parameter Real x = 1; end I; I i; end B;
               model M extends B; redeclare model extends I parameter Real y = 2; end I; end M;";
    let (m, _) = flat(src, "M");
    assert_eq!((value(&m, "i.x"), value(&m, "i.y")), (1.0, 2.0));
}

/// An outer component's modifiers would be dropped (the inner one is the
/// component that exists): they are an error.
#[test]
fn an_outer_component_cannot_be_modified() {
    let src = format!(
        "{WORLD}
         model Tweaked
           inner World world;
           Body b(world(g = 1));
         end Tweaked;
         model Declared
           inner World world;
           outer World other(g = 5);
         end Declared;"
    );
    assert_eq!(codes(&src, "Tweaked"), ["E0306"]);
    assert!(codes(&src, "Declared").contains(&"E0306"));
}

/// A conditional component's condition may read an outer component
/// declared after it (MultiBody's `Rotor1D`: `frame_a if
/// world.driveTrainMechanics3D`, with `outer World world` below).
#[test]
fn a_condition_may_read_an_outer_component_declared_later() {
    let src = "
        model Flags
          parameter Boolean enabled = true;
        end Flags;
        model Part
          Real extra = 1 if flags.enabled;
          outer Flags flags;
        end Part;
        model On
          Part p;
          inner Flags flags;
        end On;
        model Off
          Part p;
          inner Flags flags(enabled = false);
        end Off;";
    let (on, _) = flat(src, "On");
    assert!(names(&on).contains(&"p.extra"), "{:?}", names(&on));
    let (off, _) = flat(src, "Off");
    assert!(!names(&off).contains(&"p.extra"), "{:?}", names(&off));
}
