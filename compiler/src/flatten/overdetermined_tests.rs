//! Overdetermined connectors (specification 9.4): the virtual connection
//! graph's roots and spanning tree as `Connections.isRoot` and
//! `Connections.rooted` report them, and its errors.

use crate::{compile_bytes, Compilation, Options};

fn compile(src: &str) -> Compilation {
    compile_bytes("g.vib", src.as_bytes(), &Options::default())
}

/// An orientation type with its `equalityConstraint` (what makes it
/// overdetermined), a frame connector, a root, joints that branch, and
/// bodies that are potential roots; each if-equation that asks the graph
/// sets a flag variable, so the flat model tells the answers.
const LIBRARY: &str = "
record Rot \"an angle and its rate, overdetermined as MultiBody's orientation is: one residue\"
  Real angle;
  Real w;
  function equalityConstraint
    input Rot R1;
    input Rot R2;
    output Real residue[1];
  algorithm
    residue := {R1.angle - R2.angle};
  end equalityConstraint;
end Rot;
connector Frame
  Rot R;
  flow Real t;
end Frame;
model Root
  Frame b;
equation
  Connections.root(b.R);
  b.R.angle = 0;
  b.R.w = 0;
end Root;
model Joint
  Frame a;
  Frame b;
  Real phi;
  Real rootward \"1 when frame a is nearer the root\";
equation
  Connections.branch(a.R, b.R);
  if Connections.rooted(a.R) then
    b.R.angle = a.R.angle + phi;
    b.R.w = a.R.w + der(phi);
    rootward = 1;
  else
    a.R.angle = b.R.angle - phi;
    a.R.w = b.R.w - der(phi);
    rootward = 0;
  end if;
  a.t + b.t = 0;
end Joint;
model Body
  Frame a;
  parameter Integer priority = 0;
  parameter Boolean free = false \"no torque equation: the connection gives it\";
  Real isRoot;
equation
  Connections.potentialRoot(a.R, priority);
  if Connections.isRoot(a.R) then
    a.R.angle = 0;
    a.R.w = 0;
    isRoot = 1;
  else
    isRoot = 0;
  end if;
  if not free then
    a.t = 0;
  end if;
end Body;
";

fn answers(model: &str) -> Vec<(String, String)> {
    let c = compile(&format!("{LIBRARY}\n{model}"));
    let errors: Vec<String> =
        c.diagnostics.iter().filter(|d| d.is_error()).map(|d| format!("{} {}", d.code, d.message)).collect();
    assert!(errors.is_empty(), "{errors:#?}");
    assert!(c.balanced, "balanced");
    let m = c.model.expect("model");
    let mut out: Vec<(String, String)> = m
        .equations
        .iter()
        .map(|e| (m.expr_text(&e.lhs), m.expr_text(&e.rhs)))
        .filter(|(l, _)| l.ends_with("rootward") || l.ends_with("isRoot"))
        .collect();
    out.sort();
    out
}

fn pairs(xs: &[(&str, &str)]) -> Vec<(String, String)> {
    xs.iter().map(|(a, b)| (a.to_string(), b.to_string())).collect()
}

/// A chain root → j1 → j2 → body: each joint's frame a is the rootward
/// one, whichever way the joints are connected; the body is no root.
#[test]
fn rooted_follows_the_spanning_tree_from_the_definite_root() {
    let got = answers(
        "model M
           Root world;
           Joint j1(phi = time);
           Joint j2(phi = 2*time);
           Body body;
         equation
           connect(world.b, j1.a);
           connect(j1.b, j2.b);
           connect(j2.a, body.a);
         end M;",
    );
    // j2 is connected by its frame b: its frame a is the far one.
    assert_eq!(got, pairs(&[("body.isRoot", "0"), ("j1.rootward", "1"), ("j2.rootward", "0")]));
}

/// Without a definite root the potential root of lowest priority is the
/// root, and the tree grows from it.
#[test]
fn the_potential_root_of_lowest_priority_is_chosen() {
    let got = answers(
        "model M
           Body first(priority = 2, free = true);
           Joint j(phi = time);
           Body second(priority = 1);
         equation
           connect(first.a, j.a);
           connect(j.b, second.a);
         end M;",
    );
    assert_eq!(got, pairs(&[("first.isRoot", "0"), ("j.rootward", "0"), ("second.isRoot", "1")]));
}

#[test]
fn graph_errors_have_codes() {
    let cases = [
        (
            "model M Root r1; Root r2; Joint j(phi = time); equation connect(r1.b, j.a); connect(j.b, r2.b); end M;",
            "E0306",
            "two definite roots in one connected part",
        ),
        (
            "model M Joint j(phi = time); Joint k(phi = time); equation connect(j.b, k.a); end M;",
            "E0306",
            "no root in the connection graph part of `j.a.R`",
        ),
    ];
    for (model, code, message) in cases {
        let c = compile(&format!("{LIBRARY}\n{model}"));
        assert!(
            c.diagnostics.iter().any(|d| d.code == code && d.message.contains(message)),
            "{model}: {:#?}",
            c.diagnostics.iter().map(|d| format!("{} {}", d.code, d.message)).collect::<Vec<_>>()
        );
    }
}

/// A loop root → j1 → j2 → root: the connection that closes it is left
/// out of the spanning tree; instead of equating both elements of the
/// records, its `equalityConstraint` gives the one residue (the angles
/// agree), so the model stays balanced with j2's angle determined by the
/// loop (φ₂ = −φ₁) and the rates not equated.
#[test]
fn a_connection_that_closes_a_loop_gives_its_equality_constraint() {
    let c = compile(&format!(
        "{LIBRARY}
         model M
           Root world;
           Joint j1(phi = time);
           Joint j2;
         equation
           connect(world.b, j1.a);
           connect(j1.b, j2.a);
           connect(j2.b, world.b);
           j2.a.t = 0;
         end M;"
    ));
    let errors: Vec<String> =
        c.diagnostics.iter().filter(|d| d.is_error()).map(|d| format!("{} {}", d.code, d.message)).collect();
    assert!(errors.is_empty(), "{errors:#?}");
    assert!(c.balanced, "balanced");
    let m = c.model.expect("model");
    let text: Vec<String> =
        m.equations.iter().map(|e| format!("{} = {}", m.expr_text(&e.lhs), m.expr_text(&e.rhs))).collect();
    assert!(text.contains(&"0 = j2.b.R.angle - world.b.R.angle".to_string()), "{text:#?}");
    let equated = |x: &str, y: &str| text.iter().any(|t| t.contains(x) && t.contains(y) && !t.contains(" - "));
    assert!(!equated("j2.b.R.w", "world.b.R.w"), "the rates are not equated: {text:#?}");
    let sys = crate::reduce_model(&m, &mut Vec::new()).unwrap_or_else(|d| panic!("{}", d.message));
    assert!(sys.states.is_empty(), "no states: φ₂ follows from the loop");
}
