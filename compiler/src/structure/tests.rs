//! Alias elimination and index reduction on models with known structure:
//! published fixtures (the Cartesian pendulum) and hand-derived cases.

use super::dae::{Alias, Dae};
use super::pantelides::{reduce, IndexReduced};
use crate::{compile_bytes, FlatModel, Options, Sym};

fn flat(src: &str) -> FlatModel {
    let c = compile_bytes("t.vib", src.as_bytes(), &Options::default());
    let errs: Vec<_> = c.diagnostics.iter().filter(|d| d.is_error()).map(|d| d.message.clone()).collect();
    assert!(errs.is_empty() && c.balanced, "{errs:?}");
    c.model.expect("model")
}

fn reduced(src: &str) -> (FlatModel, IndexReduced) {
    let m = flat(src);
    let r = reduce(Dae::from_flat(&m)).expect("index reduction");
    assert_structurally_index_one(&r);
    (m, r)
}

/// After Pantelides, the highest-order symbols are matched one-to-one, along
/// edges, to the equations that were not differentiated further: the system
/// is structurally solvable for them (index ≤ 1 in the highest derivatives).
fn assert_structurally_index_one(r: &IndexReduced) {
    let highest: Vec<usize> = (0..r.vars.len()).filter(|i| r.highest(*i)).collect();
    let top: Vec<usize> = (0..r.dae.equations.len()).filter(|e| r.eq_diff[*e].is_none()).collect();
    assert_eq!(highest.len(), top.len(), "as many highest-order symbols as top equations");
    let mut used = vec![false; r.dae.equations.len()];
    for &v in &highest {
        let e = r.assign[v].expect("every highest-order symbol is matched");
        assert!(r.eq_diff[e].is_none(), "matched to a top equation");
        assert!(r.incidence[e].contains(&v), "matched along an edge");
        assert!(!used[e], "one-to-one");
        used[e] = true;
    }
}

/// How often the flat equation whose text is `text` was differentiated.
fn times_differentiated(m: &FlatModel, r: &IndexReduced, text: &str) -> u8 {
    let flat_index =
        m.equations.iter().position(|e| m.equation_text(e) == text).unwrap_or_else(|| panic!("no equation {text}"));
    r.dae
        .equations
        .iter()
        .filter(|e| e.flat_index == flat_index)
        .map(|e| e.differentiated)
        .max()
        .expect("equation kept")
}

const BOLTED: &str = include_str!("../../../tests/reduced/bolted_masses.vib");

const PENDULUM: &str = r#"
model Pendulum "point mass on a massless rod, Cartesian coordinates"
  parameter Real L = 1;
  parameter Real m = 1;
  parameter Real g = 9.81;
  Real x(start = 0.6);
  Real y(start = -0.8);
  Real vx;
  Real vy;
  Real lambda;
equation
  der(x) = vx;
  der(y) = vy;
  m*der(vx) = -lambda*x;
  m*der(vy) = -lambda*y - m*g;
  x^2 + y^2 = L^2;
end Pendulum;
"#;

/// Pantelides (1988) and every tool since: the length constraint is
/// differentiated twice, the two kinematic equations once, the force
/// balances not at all; index 3.
#[test]
fn cartesian_pendulum_is_index_3() {
    let (m, r) = reduced(PENDULUM);
    assert_eq!(r.index, 3);
    assert_eq!(times_differentiated(&m, &r, "x^2 + y^2 = L^2"), 2);
    assert_eq!(times_differentiated(&m, &r, "der(x) = vx"), 1);
    assert_eq!(times_differentiated(&m, &r, "der(y) = vy"), 1);
    assert_eq!(times_differentiated(&m, &r, "m*der(vx) = -lambda*x"), 0);
    assert_eq!(times_differentiated(&m, &r, "m*der(vy) = -lambda*y - m*g"), 0);
    // 5 equations + 2 + 1 + 1 derivatives.
    assert_eq!(r.dae.equations.len(), 9);
    // The highest-order symbols are x'', y'', vx', vy' and lambda.
    assert_eq!((0..r.vars.len()).filter(|i| r.highest(*i)).count(), 5);
}

/// The second derivative of the constraint, built symbolically, is
/// 2(x'² + x x'' + y'² + y y'') = 0: check it numerically.
#[test]
fn differentiated_constraint_is_exact() {
    let (m, r) = reduced(PENDULUM);
    let flat_index = m.equations.iter().position(|e| m.equation_text(e) == "x^2 + y^2 = L^2").unwrap();
    let twice = r.dae.equations.iter().find(|e| e.flat_index == flat_index && e.differentiated == 2).unwrap();
    let id = |n: &str| m.variables.iter().position(|v| v.name == n).unwrap() as u32;
    let (x, y, l) = (id("x"), id("y"), id("L"));
    let value = |s: crate::Sym| match (s.var.0, s.order) {
        (v, 0) if v == x => 0.6,
        (v, 0) if v == y => -0.8,
        (v, 0) if v == l => 1.0,
        (v, 1) if v == x => 0.4,
        (v, 1) if v == y => 0.3,
        (v, 2) if v == x => -1.1,
        (v, 2) if v == y => 2.5,
        other => panic!("unexpected symbol {other:?}"),
    };
    let got = r.dae.pool.eval(twice.residual, &value, 0.0);
    let want = 2.0 * (0.4f64 * 0.4 + 0.6 * -1.1 + 0.3 * 0.3 + -0.8 * 2.5);
    assert!((got - want).abs() < 1e-12, "{got} vs {want}");
}

#[test]
fn an_ode_is_index_0_and_an_index_1_dae_is_index_1() {
    let (_, r) = reduced("model O Real x(start = 1); Real v; equation der(x) = v; der(v) = -x; end O;");
    assert_eq!(r.index, 0);
    assert!(r.dae.equations.iter().all(|e| e.differentiated == 0));
    let (_, r) = reduced("model A Real x(start = 1); Real y; equation der(x) = -y; y = 2*x + sin(time); end A;");
    assert_eq!(r.index, 1);
    assert!(r.dae.equations.iter().all(|e| e.differentiated == 0));
}

/// The seed's Example 1 as the library writes it is index 2: both the
/// spring-damper's `s_rel` and the mass's `s` appear differentiated, and
/// `s_rel = mass.s - L/2 - s0` ties them together, so that position
/// chain is differentiated once (dummy derivatives will then keep
/// `mass.s`, which prefers to be a state).
#[test]
fn example1_is_index_2_through_the_position_chain() {
    let (m, r) = reduced(include_str!("../../../examples/spring_mass_damper.vib"));
    assert_eq!(r.index, 2);
    let differentiated: Vec<String> = r
        .dae
        .equations
        .iter()
        .filter(|e| e.differentiated == 1)
        .map(|e| m.equation_text(&m.equations[e.flat_index]))
        .collect();
    assert_eq!(differentiated.len(), 2, "{differentiated:?}");
    assert!(
        differentiated.contains(&"springDamper.s_rel = springDamper.flange_b.s - springDamper.flange_a.s".to_string())
    );
    assert!(differentiated.contains(&"mass.flange_a.s = mass.s - mass.L/2".to_string()));
}

/// Fixed – Spring – Mass – Mass: the two masses share a position through
/// their flanges. Alias elimination merges the connection set of the
/// bolted flanges, but the constraint m2.s = m1.s + (L1 + L2)/2 remains
/// (the lengths are parameters), so Pantelides differentiates it twice.
#[test]
fn bolted_masses_are_index_3() {
    let (m, r) = reduced(BOLTED);
    assert_eq!(r.index, 3);
    let diffs: Vec<u8> = r.dae.equations.iter().map(|e| e.differentiated).collect();
    assert_eq!(*diffs.iter().max().unwrap(), 2);
    // The bolted flange positions became one variable.
    let id = |n: &str| m.variables.iter().position(|v| v.name == n).unwrap();
    let a = &r.dae.aliases;
    let both = [id("m1.flange_b.s"), id("m2.flange_a.s")];
    assert!(both.iter().any(|v| matches!(a[*v], Some(Alias::Var { sign, .. }) if sign == 1.0)));
}

/// Pantelides terminates and leaves an index-≤1 system on chains of every
/// length, and on the library's examples.
#[test]
fn chains_reduce_to_index_one() {
    let src = include_str!("../../../examples/mass_chain.vib");
    for n in [1, 2, 3, 10, 60] {
        let c = compile_bytes(
            "t.vib",
            src.as_bytes(),
            &Options { model: None, overrides: vec![format!("N={n}")], ..Default::default() },
        );
        let r = reduce(Dae::from_flat(&c.model.expect("model"))).expect("reduces");
        assert_structurally_index_one(&r);
        assert_eq!(r.index, 2, "N = {n}");
    }
}

#[test]
fn connection_aliases_are_eliminated_with_signs() {
    let m = flat(include_str!("../../../examples/spring_mass_damper.vib"));
    let dae = Dae::from_flat(&m);
    let id = |n: &str| m.variables.iter().position(|v| v.name == n).unwrap();
    let name = |v: crate::VarId| m.var(v).name.clone();
    // The wall's position is the parameter s0 (known), and so is the
    // spring-damper's left flange.
    for v in ["fixed.flange.s", "springDamper.flange_a.s"] {
        assert!(matches!(dae.aliases[id(v)], Some(Alias::Known(_))), "{v}: {:?}", dae.aliases[id(v)]);
    }
    // Unconnected flows are zero.
    // Flow pairs: flange_b.f + mass.flange_a.f = 0 → opposite signs.
    let sign_between = |a: &str, b: &str| -> f64 {
        let resolve = |v: usize| match &dae.aliases[v] {
            Some(Alias::Var { sign, rep }) => (*sign, rep.0 as usize),
            None => (1.0, v),
            Some(Alias::Known(_)) => panic!("{} is known", name(crate::VarId(v as u32))),
        };
        let (sa, ra) = resolve(id(a));
        let (sb, rb) = resolve(id(b));
        assert_eq!(ra, rb, "{a} and {b} are not aliases");
        sa * sb
    };
    assert_eq!(sign_between("springDamper.flange_b.s", "mass.flange_a.s"), 1.0);
    assert_eq!(sign_between("springDamper.flange_b.f", "mass.flange_a.f"), -1.0);
    assert_eq!(sign_between("force.f", "source.y"), 1.0);
    // The position alias keeps the mass's own state-select=prefer variable.
    assert!(dae.aliases[id("mass.s")].is_none(), "mass.s must stay: {:?}", dae.aliases[id("mass.s")]);
    // Fewer equations, same balance: equations = remaining unknowns.
    assert!(dae.equations.len() < m.equations.len());
    assert_eq!(dae.equations.len(), dae.remaining_unknowns().len());
}

fn states_of(src: &str) -> (FlatModel, IndexReduced, super::dummy::StateSelection) {
    let (m, mut r) = reduced(src);
    let sel = super::dummy::select_states(&m, &mut r).expect("states");
    (m, r, sel)
}

fn state_names(m: &FlatModel, r: &IndexReduced, sel: &super::dummy::StateSelection) -> Vec<String> {
    sel.states
        .iter()
        .map(|i| {
            let s = r.vars[*i];
            let mut n = m.var(s.var).name.clone();
            for _ in 0..s.order {
                n = format!("der({n})");
            }
            n
        })
        .collect()
}

/// Released at 37° from the bottom (x = 0.6, y = -0.8): `y` cannot be a
/// state there for the whole swing (its constraint is singular at the
/// bottom), so `x` and its velocity are.
#[test]
fn cartesian_pendulum_keeps_x_as_state() {
    let (m, r, sel) = states_of(PENDULUM);
    let states = state_names(&m, &r, &sel);
    assert_eq!(states.len(), 2, "{states:?}");
    assert!(states.contains(&"x".to_string()), "{states:?}");
    assert!(states.contains(&"vx".to_string()) || states.contains(&"der(x)".to_string()), "{states:?}");
}

#[test]
fn example1_states_are_the_mass_position_and_velocity() {
    let (m, r, sel) = states_of(include_str!("../../../examples/spring_mass_damper.vib"));
    assert_eq!(state_names(&m, &r, &sel), ["mass.s", "mass.v"]);
}

#[test]
fn bolted_masses_have_two_states() {
    let (m, r, sel) = states_of(BOLTED);
    // The mass whose position the model fixes keeps its position and
    // velocity as states.
    assert_eq!(state_names(&m, &r, &sel), ["m1.s", "m1.v"]);
}

/// A pendulum written the way joint-based libraries write it: a revolute
/// joint (`phi`, `w`, preferred states), a rigid rod placing the body, and
/// the body's own Cartesian and rotational equations. The states must be
/// the joint's.
#[test]
fn joint_pendulum_states_are_the_joint_angle_and_speed() {
    let (m, r, sel) = states_of(
        r#"
model JointPendulum
  parameter Real L = 1;
  parameter Real mass = 1;
  parameter Real I = 0.1;
  parameter Real g = 9.81;
  Real phi(start = 0.6435, fixed = true, stateSelect = StateSelect.prefer) "joint angle";
  Real w(start = 0, fixed = true, stateSelect = StateSelect.prefer) "joint speed";
  Real a "joint acceleration";
  Real x, y, phib, vx, vy, wb, ax, ay, fx, fy, t;
equation
  w = der(phi);
  a = der(w);
  x = L*sin(phi);
  y = -L*cos(phi);
  phib = phi;
  vx = der(x);
  vy = der(y);
  wb = der(phib);
  ax = der(vx);
  ay = der(vy);
  mass*ax = fx;
  mass*ay = fy - mass*g;
  I*der(wb) = t;
  0 = t + x*fy - y*fx;
end JointPendulum;
"#,
    );
    assert_eq!(r.index, 3);
    assert_eq!(state_names(&m, &r, &sel), ["phi", "w"]);
}

fn full(src: &str) -> (FlatModel, super::reduced::ReducedSystem, Vec<crate::Diagnostic>) {
    let m = flat(src);
    let mut diags = Vec::new();
    let r = super::reduced::reduce_model(&m, &mut diags).unwrap_or_else(|d| panic!("{}", d.message));
    (m, r, diags)
}

const JOINT: &str = include_str!("../../../tests/reduced/joint_pendulum.vib");
const CARTESIAN: &str = include_str!("../../../tests/reduced/cartesian_pendulum.vib");

/// Every equation of a block uses only states, unknowns of its own block
/// and unknowns of earlier blocks; every unknown is solved exactly once.
#[test]
fn blt_order_is_valid_on_reduced_systems() {
    use super::reduced::Unknown;
    let chain = include_str!("../../../examples/mass_chain.vib")
        .replace("parameter Integer N = 10", "parameter Integer N = 30");
    for src in [
        include_str!("../../../examples/spring_mass_damper.vib"),
        CARTESIAN,
        JOINT,
        chain.as_str(),
        include_str!("../../../tests/reduced/algebraic_loop.vib"),
    ] {
        let (_, r, _) = full(src);
        let mut where_: std::collections::HashMap<crate::Sym, Unknown> = std::collections::HashMap::new();
        for (k, s) in r.states.iter().enumerate() {
            where_.insert(s.der(), Unknown::StateDerivative(k));
        }
        for (k, s) in r.algebraic.iter().enumerate() {
            where_.insert(*s, Unknown::Algebraic(k));
        }
        let mut solved: std::collections::HashSet<Unknown> = std::collections::HashSet::new();
        for b in &r.blocks {
            let mine: std::collections::HashSet<Unknown> = b.unknowns.iter().copied().collect();
            assert_eq!(mine.len(), b.unknowns.len());
            assert_eq!(b.unknowns.len(), b.equations.len());
            for e in b.equations.clone() {
                for s in r.pool.symbols(r.equations[e].residual) {
                    if let Some(u) = where_.get(&s) {
                        assert!(
                            solved.contains(u) || mine.contains(u),
                            "{}: uses {} before it is solved",
                            r.name,
                            r.unknown_name(*u)
                        );
                    }
                }
            }
            for u in mine {
                assert!(solved.insert(u), "solved twice");
            }
        }
        assert_eq!(solved.len(), r.states.len() + r.algebraic.len());
    }
}

#[test]
fn initialization_is_square_when_states_are_fixed() {
    let (_, r, diags) = full(CARTESIAN);
    assert!(diags.is_empty(), "{:?}", diags.iter().map(|d| &d.message).collect::<Vec<_>>());
    assert!(r.initialization.added_start.is_empty());
    assert_eq!(r.initialization.equations.len(), r.initialization.unknowns.len());
}

#[test]
fn free_states_get_their_start_values_with_a_warning() {
    let src =
        CARTESIAN.replace("start = 0.6, fixed = true", "start = 0.6").replace("start = 0, fixed = true", "start = 0");
    let (m, r, diags) = full(&src);
    let added: Vec<String> = r.initialization.added_start.iter().map(|s| m.var(s.var).name.clone()).collect();
    assert_eq!(added, ["x", "vx"]);
    assert_eq!(diags.len(), 1);
    assert_eq!(diags[0].code, "W0401");
    assert!(diags[0].message.contains("`x`") && diags[0].message.contains("`vx`"), "{}", diags[0].message);
    assert_eq!(r.initialization.equations.len(), r.initialization.unknowns.len());
}

/// Fixing both coordinates of a pendulum position over-determines the
/// start: consistent values (on the circle) are accepted with a warning,
/// others are an error naming both.
#[test]
fn conflicting_fixed_starts_are_named() {
    let src = CARTESIAN.replace("start = -0.8)", "start = -0.8, fixed = true)");
    let (_, r, diags) = full(&src);
    assert_eq!(diags.iter().map(|d| d.code).collect::<Vec<_>>(), ["W0402"]);
    assert_eq!(r.initialization.equations.len(), r.initialization.unknowns.len());
    let src = CARTESIAN.replace("start = -0.8)", "start = -0.7, fixed = true)");
    let m = flat(&src);
    let err = super::reduced::reduce_model(&m, &mut Vec::new()).err().expect("over-determined");
    assert_eq!(err.code, "E0406");
    let note = err.notes.join(" ");
    assert!(note.contains("`x`") && note.contains("`y`"), "{note}");
}

/// The mass chain of the benchmark (`examples/mass_chain.vib`) with `n`
/// masses and no `fixed` starts, compiled with the stdlib.
fn free_chain(n: usize) -> (FlatModel, super::reduced::ReducedSystem, Vec<crate::Diagnostic>) {
    let src = include_str!("../../../examples/mass_chain.vib");
    let src = src.replace(
        "each s(start = 0, fixed = true), each v(start = 0, fixed = true)",
        "each s(start = 0), each v(start = 0)",
    );
    assert!(!src.contains("fixed = true"));
    let c = compile_bytes(
        "chain.vib",
        src.as_bytes(),
        &Options { overrides: vec![format!("N={n}")], ..Options::default() },
    );
    assert!(c.balanced, "{:?}", c.diagnostics.iter().map(|d| &d.message).collect::<Vec<_>>());
    let m = c.model.expect("model");
    let mut diags = Vec::new();
    let r = super::reduced::reduce_model(&m, &mut diags).unwrap_or_else(|d| panic!("{}", d.message));
    (m, r, diags)
}

/// Nothing fixes the chain's start: the system gives the 2N derivatives
/// from the 2N states, so every state, in order, gets `x = start`, and
/// the initialization is square. Deciding that costs a number of
/// augmenting-path visits linear in N (2.2× the masses' work for 2× the
/// masses; a new maximum matching per state grows as N²).
#[test]
fn free_states_of_a_long_chain_cost_linear_work() {
    let mut visits = Vec::new();
    for n in [1000, 2000] {
        let (m, r, _) = free_chain(n);
        let added: Vec<&str> = r.initialization.added_start.iter().map(|s| m.var(s.var).name.as_str()).collect();
        let expected: Vec<String> = (1..=n).flat_map(|i| [format!("m[{i}].s"), format!("m[{i}].v")]).collect();
        assert_eq!(added, expected);
        assert_eq!(r.initialization.equations.len(), r.initialization.unknowns.len());
        visits.push(r.initialization.stats.augmenting_path_visits);
    }
    assert!(visits[0] >= 2000, "at least one visit per free state: {visits:?}");
    assert!(visits[1] as f64 <= 2.2 * visits[0] as f64, "augmenting-path visits at N = 1,000 and 2,000: {visits:?}");
}

/// The initialization is solved over the integration's unknowns: the
/// chain's observed variables (the springs' stretches and forces, the
/// flanges' positions and forces) are substituted in it, and of them only
/// the masses' accelerations stay, whose equations divide by a parameter
/// (`m*a = f`: a mass of 0 at run time must be a singular start the
/// runtime names, E0502, not a value that is not finite). So its unknowns
/// are the 2N states, their 2N derivatives and the N accelerations, where
/// the whole system has more than 10N; it stays square, and its
/// conditions are the 2N fixed starts, each on a state.
#[test]
fn the_initialization_is_over_the_integration_unknowns() {
    let n = 50;
    let src = include_str!("../../../examples/mass_chain.vib");
    let c = compile_bytes(
        "chain.vib",
        src.as_bytes(),
        &Options { overrides: vec![format!("N={n}")], ..Options::default() },
    );
    let m = c.model.expect("model");
    let r = super::reduced::reduce_model(&m, &mut Vec::new()).unwrap_or_else(|d| panic!("{}", d.message));
    let init = &r.initialization;
    let states: std::collections::HashSet<Sym> = r.states.iter().copied().collect();
    let integrated: std::collections::HashSet<Sym> =
        r.states.iter().copied().chain(r.states.iter().map(|s| s.der())).chain(r.algebraic.iter().copied()).collect();
    let observed: std::collections::HashSet<Sym> = r.observed.iter().map(|(x, _)| *x).collect();
    assert!(
        m.variables.len() > 10 * n && observed.len() > 8 * n,
        "{} variables, {} observed",
        m.variables.len(),
        observed.len()
    );
    let mut kept_observed = Vec::new();
    for u in &init.unknowns {
        if observed.contains(u) {
            kept_observed.push(m.var(u.var).name.clone());
        } else {
            assert!(integrated.contains(u), "`{}` is neither integrated nor observed", m.var(u.var).name);
        }
    }
    let mut accelerations: Vec<String> = (1..=n).map(|i| format!("m[{i}].a")).collect();
    kept_observed.sort();
    accelerations.sort();
    assert_eq!(kept_observed, accelerations);
    assert_eq!(init.unknowns.len(), 2 * r.states.len() + r.algebraic.len() + n);
    assert_eq!(init.equations.len(), init.unknowns.len());
    // The conditions after the system's own equations and the kept
    // definitions: `x - start(x)`, one per state.
    let conditions = &init.equations[r.equations.len() + n..];
    assert_eq!(conditions.len(), 2 * n);
    for (e, _) in conditions {
        let symbols = r.pool.symbols(*e);
        assert!(symbols.len() == 1 && states.contains(&symbols[0]), "a condition on a state: {symbols:?}");
    }
}

/// W0401 on 2,000 free states: six names, how many more, and a note with
/// the names grouped by component array.
#[test]
fn many_free_states_are_summarized() {
    let (_, _, diags) = free_chain(1000);
    assert_eq!(diags.len(), 1);
    assert_eq!(diags[0].code, "W0401");
    assert_eq!(
        diags[0].message,
        "initial values of 2,000 states are not fixed; using their start values: `m[1].s`, `m[1].v`, `m[2].s`, `m[2].v`, `m[3].s`, `m[3].v` and 1,994 more"
    );
    assert_eq!(diags[0].notes, ["the states without fixed starts: `m[1..1000].s`, `m[1..1000].v`"]);
    let names = ["x", "osc[1].v", "osc[3].v", "osc[4].v", "osc[5].v", "e[2]", "e[3]", "a[1,2]"];
    assert_eq!(super::reduced::summarize_names(&names), "`x`, `osc[1, 3..5].v`, `e[2..3]`, `a[1,2]`");
    let many: Vec<String> = (0..20).map(|i| format!("v{i}")).collect();
    let many: Vec<&str> = many.iter().map(|s| s.as_str()).collect();
    assert!(
        super::reduced::summarize_names(&many).ends_with("`v11` and 8 more"),
        "{}",
        super::reduced::summarize_names(&many)
    );
}

mod random_networks {
    use super::*;
    use proptest::prelude::*;

    /// A random network of masses joined by springs, dampers and rigid
    /// bolts, some of it fixed to a wall.
    /// Returns the model text and whether its rigid bolts close a loop
    /// (which over-constrains positions: s₁ ± L₁/2 = s₂ ± L₂/2 twice).
    fn network() -> impl Strategy<Value = (String, bool)> {
        (1usize..5, proptest::collection::vec((0u8..4, 0usize..11, 0usize..11, 0u8..3), 1..8)).prop_map(
            |(k, elements)| {
                // Rigid bodies: the masses and the wall (index k); bolts join them.
                let mut rigid: Vec<usize> = (0..=k).collect();
                fn find(p: &mut [usize], x: usize) -> usize {
                    let mut x = x;
                    while p[x] != x {
                        x = p[x];
                    }
                    x
                }
                let body = |i: usize| {
                    let i = i % (2 * k + 1);
                    if i == 2 * k {
                        k
                    } else {
                        i / 2
                    }
                };
                let mut rigid_loop = false;
                for (kind, a, b, _) in &elements {
                    if *kind == 3 {
                        let (ra, rb) = (find(&mut rigid, body(*a)), find(&mut rigid, body(*b)));
                        if ra == rb {
                            rigid_loop = true;
                        } else {
                            rigid[ra] = rb;
                        }
                    }
                }
                let flange = |i: usize| {
                    let i = i % (2 * k + 1);
                    if i == 2 * k {
                        "wall.flange".to_string()
                    } else {
                        format!("m{}.flange_{}", i / 2 + 1, if i.is_multiple_of(2) { "a" } else { "b" })
                    }
                };
                let mut decl = String::from("  Fixed wall;\n");
                let mut eqs = String::new();
                for i in 1..=k {
                    decl.push_str(&format!("  Mass m{i}(m = {i}, L = 0.{i});\n"));
                }
                for (j, (kind, a, b, _)) in elements.iter().enumerate() {
                    let (a, b) = (flange(*a), flange(*b));
                    let class = match kind {
                        0 => "Spring s{j}(c = 10)",
                        1 => "Damper s{j}(d = 2)",
                        2 => "SpringDamper s{j}(c = 10, d = 2)",
                        _ => "",
                    };
                    if class.is_empty() {
                        eqs.push_str(&format!("  connect({a}, {b});\n"));
                    } else {
                        decl.push_str(&format!("  {};\n", class.replace("{j}", &j.to_string())));
                        eqs.push_str(&format!("  connect({a}, s{j}.flange_a);\n  connect(s{j}.flange_b, {b});\n"));
                    }
                }
                (format!("model Net\n  import Translational.*;\n{decl}equation\n{eqs}end Net;\n"), rigid_loop)
            },
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 160, ..ProptestConfig::default() })]

        /// Every balanced network reduces: Pantelides terminates, states are
        /// chosen, and the sorted system is structurally index ≤ 1 with a
        /// square initialization problem.
        #[test]
        fn balanced_networks_reduce_to_index_one((src, rigid_loop) in network()) {
            let c = compile_bytes("net.vib", src.as_bytes(), &Options::default());
            prop_assume!(c.balanced);
            if rigid_loop {
                // Over-constrained positions: an error, never a panic.
                let m = c.model.expect("model");
                if let Err(d) = super::super::reduced::reduce_model(&m, &mut Vec::new()) {
                    prop_assert!(matches!(d.code, "E0404" | "E0405" | "E0406"), "{}", d.code);
                }
                return Ok(());
            }
            let m = c.model.expect("model");
            let r = reduce(Dae::from_flat(&m));
            prop_assert!(r.is_ok(), "Pantelides failed on\n{src}");
            let r = r.unwrap();
            assert_structurally_index_one(&r);
            let mut diags = Vec::new();
            match super::super::reduced::reduce_model(&m, &mut diags) {
                Ok(red) => {
                    prop_assert!(red.states.len() <= 2 * m.variables.iter().filter(|v| v.name.ends_with(".s") && !v.name.contains("flange")).count());
                    prop_assert_eq!(red.initialization.equations.len(), red.initialization.unknowns.len());
                }
                Err(d) => prop_assert!(false, "{}: {}\n{src}", d.code, d.message),
            }
        }
    }
}

/// Two bodies joined by a spring-damper, the left one (`sB`) rigidly
/// carrying a second body (`s2`), the right one (`sM`) a stop's mass whose
/// states are `always`; the spring's relative position and velocity are
/// `prefer`, the bodies' own states `default`. `reinit` appended when
/// `stop` is true.
fn spring_between_bodies(stop: bool) -> String {
    format!(
        r#"model SpringBetweenBodies
  Real sB(start = 0, fixed = true);
  Real vB(start = 0, fixed = true);
  Real aB;
  Real s2;
  Real v2;
  Real a2;
  Real sM(start = 0.1, fixed = true, stateSelect = StateSelect.always);
  Real vM(start = 0, fixed = true, stateSelect = StateSelect.always);
  Real srel(stateSelect = StateSelect.prefer);
  Real vrel(stateSelect = StateSelect.prefer);
  Real f;
equation
  vB = der(sB);
  aB = der(vB);
  s2 = sB + 0.05;
  v2 = der(s2);
  a2 = der(v2);
  aB = -10*sB + f - 0.1*a2 - v2;
  vM = der(sM);
  der(vM) = -f;
  srel = sM - s2;
  vrel = der(srel);
  f = 100*srel + 10*vrel;
{}end SpringBetweenBodies;
"#,
        if stop { "  when sM < 0 then\n    reinit(vM, 0);\n  end when;\n" } else { "" }
    )
}

/// A `prefer` velocity defined as `v = der(s)` competes with the bodies'
/// velocities when the model has a `reinit` (what a reinit leaves
/// unchanged is the other states: MSL's Translational HeatLosses keeps
/// the spring's relative velocity across its stop, as Dymola chooses), and
/// beats the `default` ones; without `reinit` the states are the bodies'
/// own, as the model writes their derivatives.
#[test]
fn a_preferred_relative_velocity_is_a_state_across_a_reinit() {
    let names = |r: &super::reduced::ReducedSystem| r.states.iter().map(|s| r.sym_name(*s)).collect::<Vec<_>>();
    let (_, with_stop, _) = full(&spring_between_bodies(true));
    assert_eq!(names(&with_stop), ["sM", "vM", "srel", "vrel"]);
    let (_, without, _) = full(&spring_between_bodies(false));
    assert_eq!(names(&without), ["sB", "vB", "sM", "vM"]);
}

/// Among equal `stateSelect`, the velocity that index reduction made a
/// candidate loses to the body's own: vibc's library marks both a mass's
/// `v` and a spring's `v_rel` `prefer`, and a stop on a neighbouring mass
/// then keeps the mass's speed (a finite spring transmits no impulse).
#[test]
fn a_tie_keeps_the_velocity_the_model_differentiates() {
    let src = r#"model Tie
  Real s(start = 0, fixed = true, stateSelect = StateSelect.prefer);
  Real v(start = 1, fixed = true, stateSelect = StateSelect.prefer);
  Real sM(start = 0.1, fixed = true, stateSelect = StateSelect.always);
  Real vM(start = 0, fixed = true, stateSelect = StateSelect.always);
  Real srel(stateSelect = StateSelect.prefer);
  Real vrel(stateSelect = StateSelect.prefer);
  Real f;
equation
  v = der(s);
  der(v) = f;
  vM = der(sM);
  der(vM) = -f;
  srel = sM - s;
  vrel = der(srel);
  f = 100*srel + 10*vrel;
  when sM < 0 then
    reinit(vM, 0);
  end when;
end Tie;
"#;
    let (_, r, _) = full(src);
    let names: Vec<String> = r.states.iter().map(|s| r.sym_name(*s)).collect();
    assert_eq!(names, ["s", "v", "sM", "vM"]);
}

/// A state derivative that an equation gives by states alone (`der(s) =
/// v`) is read as that expression everywhere else: a friction law of the
/// velocity reads `v`, not IDA's `der(s)` (which is the predictor's
/// derivative of the position during the Newton iteration; MSL's
/// Translational.Friction stalled on a table's kink through it).
#[test]
fn other_equations_read_the_velocity_not_the_derivative_of_the_position() {
    let src = r#"model Slide
  Real s(start = 0, fixed = true);
  Real v(start = 1, fixed = true);
  Real vf "the friction's own velocity, as MSL's elements define it";
equation
  v = der(s);
  vf = der(s);
  der(v) = -(2 + 0.5*vf*vf);
end Slide;
"#;
    let (_, r, _) = full(src);
    let texts: Vec<String> = r.equations.iter().map(|e| r.pool.text(e.residual, &|s| r.sym_name(s))).collect();
    assert_eq!(texts.len(), 2, "{texts:?}");
    assert!(texts[0].contains("der(s)"), "der(s)'s own equation stays: {texts:?}");
    assert!(texts[1].contains("v*v") && !texts[1].contains("der(s)"), "{texts:?}");
}

/// The reduced system's pool holds only what the system reaches (the
/// flat equations as interned and the reduction's intermediates are
/// dropped), every id the system holds is in range, and the golden
/// text is unchanged (`tests/cli.rs` snapshots it): on the fixtures, a
/// chain, and a hybrid model whose `when` conditions, assignments,
/// `reinit` and `assert` are roots of their own.
#[test]
fn the_reduced_pool_keeps_only_what_the_system_reaches() {
    let hybrid = "model H
  Real x(start = 1, fixed = true);
  Real v(start = 0, fixed = true);
  discrete Real hits(start = 0, fixed = true);
equation
  der(x) = v;
  der(v) = -9.81;
  when x < 0 then
    reinit(v, -0.8 * pre(v));
    hits = pre(hits) + 1;
    assert(hits < 100, \"too many bounces\");
  end when;
end H;";
    let chain = include_str!("../../../examples/mass_chain.vib");
    for src in [BOLTED, JOINT, CARTESIAN, chain, hybrid] {
        let m = flat(src);
        let mut sys = crate::reduce_model(&m, &mut Vec::new()).expect("reduces");
        sys.check(&m).expect("every id in range");
        let mut reached = vec![false; sys.pool.len()];
        sys.each_expr_mut(&mut |e| reached[e.0 as usize] = true);
        for i in (0..sys.pool.len()).rev() {
            assert!(reached[i], "node {i} of {} is unreachable in {}", sys.pool.len(), sys.name);
            crate::symbolic::each_child(sys.pool.node(crate::ExprId(i as u32)), |c| reached[c.0 as usize] = true);
        }
        assert!(sys.pool.insertions() > sys.pool.len(), "{}: the reduction made intermediates", sys.name);
    }
}
