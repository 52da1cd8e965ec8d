//! Where a symbol of the reduced system sits among the integrator's
//! unknowns: a state, a state's derivative, an algebraic unknown, or none
//! of them (a parameter, a constant, an input, an observed variable).
//!
//! In: a [`ReducedSystem`] and symbols of its pool. Out: each symbol's
//! [`SymbolPosition`], by one look-up ([`ReducedSystem::position`]) or,
//! for many, from the table [`ReducedSystem::positions`] builds once. The
//! runtime places the residuals' symbols with it (the tape's loads, the
//! Jacobian's columns, the linearization's F_x, F_x′, F_z).
//!
//! Must not: change the system, or know how the runtime lays out anything
//! beyond `y = [states…, algebraic…]` and `y′`.

use super::reduced::ReducedSystem;
use crate::symbolic::Sym;

/// Where a symbol sits among the unknowns of `y = [states…, algebraic…]`
/// and `y′`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SymbolPosition {
    /// State `k`: `y[k]`.
    State(usize),
    /// The derivative of state `k`: `y′[k]`.
    Derivative(usize),
    /// Algebraic unknown `j` (a dummy derivative included): `y[ns + j]`.
    Algebraic(usize),
    /// Not an unknown of the integrator: its value is known at every
    /// point (a parameter, a constant, an input, `time`'s variables).
    Known,
}

impl SymbolPosition {
    /// The column in `y = [states…, algebraic…]` (a state's derivative
    /// shares its state's column, in `y′`), `None` for a known symbol.
    pub fn column(self, states: usize) -> Option<usize> {
        match self {
            SymbolPosition::State(k) | SymbolPosition::Derivative(k) => Some(k),
            SymbolPosition::Algebraic(j) => Some(states + j),
            SymbolPosition::Known => None,
        }
    }
}

/// Every unknown's position, for callers that place many symbols.
#[derive(Clone, Debug, Default)]
pub struct Positions {
    of: rustc_hash::FxHashMap<Sym, SymbolPosition>,
}

impl Positions {
    /// The position of `s` ([`SymbolPosition::Known`] if it is no unknown).
    pub fn get(&self, s: Sym) -> SymbolPosition {
        self.of.get(&s).copied().unwrap_or(SymbolPosition::Known)
    }
}

impl ReducedSystem {
    /// The position of `s` among the unknowns (a linear search: for many
    /// symbols use [`ReducedSystem::positions`]).
    pub fn position(&self, s: Sym) -> SymbolPosition {
        if let Some(k) = self.states.iter().position(|x| *x == s) {
            return SymbolPosition::State(k);
        }
        if let Some(k) = self.states.iter().position(|x| x.der() == s) {
            return SymbolPosition::Derivative(k);
        }
        match self.algebraic.iter().position(|x| *x == s) {
            Some(j) => SymbolPosition::Algebraic(j),
            None => SymbolPosition::Known,
        }
    }

    /// The positions of every unknown, as a table.
    pub fn positions(&self) -> Positions {
        let mut of = rustc_hash::FxHashMap::default();
        for (k, s) in self.states.iter().enumerate() {
            of.insert(*s, SymbolPosition::State(k));
            of.insert(s.der(), SymbolPosition::Derivative(k));
        }
        for (j, s) in self.algebraic.iter().enumerate() {
            of.insert(*s, SymbolPosition::Algebraic(j));
        }
        Positions { of }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A mass on a spring-damper: states s and v, der(s) and der(v) their
    /// derivatives, and every other symbol known; the table and the
    /// single look-up agree on all of them.
    #[test]
    fn states_derivatives_algebraics_and_the_rest() {
        let src = "model M\n  parameter Real k = 4;\n  Real s(start = 1, fixed = true);\n  Real v(start = 0, fixed = true);\n  Real f;\n  Real g;\nequation\n  der(s) = v;\n  der(v) = f;\n  f = -k*s - g*v;\n  g*g + g = 2 + s*s;\nend M;\n";
        let c = crate::compile_bytes("m.vib", src.as_bytes(), &crate::Options::default());
        let model = c.model.expect("compiles");
        let sys = super::super::reduced::reduce_model(&model, &mut Vec::new()).expect("reduces");
        let table = sys.positions();
        let ns = sys.states.len();
        assert_eq!(ns, 2);
        for (k, s) in sys.states.iter().enumerate() {
            assert_eq!(table.get(*s), SymbolPosition::State(k));
            assert_eq!(sys.position(s.der()), SymbolPosition::Derivative(k));
            assert_eq!(SymbolPosition::Derivative(k).column(ns), Some(k));
        }
        assert!(!sys.algebraic.is_empty(), "g is solved from a nonlinear equation");
        for (j, s) in sys.algebraic.iter().enumerate() {
            assert_eq!(table.get(*s), SymbolPosition::Algebraic(j));
            assert_eq!(SymbolPosition::Algebraic(j).column(ns), Some(ns + j));
        }
        let k =
            Sym::new(crate::flatten::flat::VarId(model.variables.iter().position(|v| v.name == "k").unwrap() as u32));
        assert_eq!(table.get(k), SymbolPosition::Known);
        assert_eq!(sys.position(k), SymbolPosition::Known);
        assert_eq!(SymbolPosition::Known.column(ns), None);
        // Every symbol of every residual: the two agree.
        for eq in &sys.equations {
            for s in sys.pool.symbols(eq.residual) {
                assert_eq!(table.get(s), sys.position(s), "{}", sys.sym_name(s));
            }
        }
    }
}
