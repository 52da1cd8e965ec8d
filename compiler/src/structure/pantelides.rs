//! Pantelides' algorithm: structural index reduction.
//!
//! In: a [`Dae`] after alias elimination. Out: an [`IndexReduced`] system —
//! the DAE's equations plus the time derivatives of every structurally
//! singular subset (built symbolically), the derivative variables they
//! introduce, and a matching of every highest-order derivative to an
//! equation. The result is structurally index ≤ 1 in its highest
//! derivatives; choosing states (dummy derivatives) is the next stage.
//!
//! Must not: choose states, or solve anything numerically.

use super::dae::{Dae, DaeEquation};
use crate::diagnostic::Diagnostic;
use crate::flatten::flat::VarId;
use crate::graph::matching::{maximum_matching, Incidence};
use crate::symbolic::Sym;
use rustc_hash::FxHashMap as HashMap;

/// No equation of a mechanical model needs more differentiations than
/// this; more means the system is structurally singular.
pub const MAX_DIFFERENTIATIONS: u8 = 8;

pub struct IndexReduced {
    pub dae: Dae,
    /// Every symbol of the system: unknowns and their derivatives.
    pub vars: Vec<Sym>,
    /// `var_diff[i]`: the index in `vars` of the derivative of `vars[i]`.
    pub var_diff: Vec<Option<usize>>,
    /// `eq_diff[e]`: the index of the derivative of equation `e`.
    pub eq_diff: Vec<Option<usize>>,
    /// For each equation: the unknown symbols it contains (indices into
    /// `vars`).
    pub incidence: Vec<Vec<usize>>,
    /// For each highest-order symbol: the equation it is matched to.
    pub assign: Vec<Option<usize>>,
    /// The structural differential index of the system as written (0 for
    /// an ODE, 1 for index 1, 3 for a Cartesian pendulum).
    pub index: u32,
    /// For each flat variable: was it made a potential state although the
    /// model writes no `der` of it (see [`reduce_with_potential_states`])?
    pub potential: Vec<bool>,
}

impl IndexReduced {
    /// Is `vars[i]` a highest-order derivative (nothing differentiates it)?
    pub fn highest(&self, i: usize) -> bool {
        self.var_diff[i].is_none()
    }

    /// The DAE alone, the index reduction's own structures dropped.
    pub fn into_dae(self) -> Dae {
        self.dae
    }
}

struct State {
    vars: Vec<Sym>,
    index_of: HashMap<Sym, usize>,
    var_diff: Vec<Option<usize>>,
    eq_diff: Vec<Option<usize>>,
    incidence: Vec<Vec<usize>>,
    assign: Vec<Option<usize>>,
    vstamp: Vec<u32>,
    estamp: Vec<u32>,
    stamp: u32,
    /// What the last search coloured, so that no pass scans everything.
    colored_vars: Vec<usize>,
    colored_eqs: Vec<usize>,
}

impl State {
    /// The index of a symbol, registering it (and linking it to its
    /// antiderivative) if new.
    fn symbol(&mut self, s: Sym) -> usize {
        if let Some(&i) = self.index_of.get(&s) {
            return i;
        }
        if s.order > 0 {
            // Make sure the chain below exists, so var_diff links are complete.
            let below = self.symbol(Sym { var: s.var, order: s.order - 1 });
            let i = self.push(s);
            self.var_diff[below] = Some(i);
            return i;
        }
        self.push(s)
    }

    fn push(&mut self, s: Sym) -> usize {
        let i = self.vars.len();
        self.vars.push(s);
        self.index_of.insert(s, i);
        self.var_diff.push(None);
        self.assign.push(None);
        self.vstamp.push(0);
        i
    }

    /// Depth-first search for an augmenting path from equation `e` over
    /// highest-order symbols, colouring what it visits.
    fn augment(&mut self, e: usize) -> bool {
        self.estamp[e] = self.stamp;
        self.colored_eqs.push(e);
        for k in 0..self.incidence[e].len() {
            let j = self.incidence[e][k];
            if self.var_diff[j].is_none() && self.assign[j].is_none() {
                self.assign[j] = Some(e);
                return true;
            }
        }
        for k in 0..self.incidence[e].len() {
            let j = self.incidence[e][k];
            if self.var_diff[j].is_some() || self.vstamp[j] == self.stamp {
                continue;
            }
            self.vstamp[j] = self.stamp;
            self.colored_vars.push(j);
            let Some(next) = self.assign[j] else { continue };
            if self.estamp[next] != self.stamp && self.augment(next) {
                self.assign[j] = Some(e);
                return true;
            }
        }
        false
    }
}

/// Runs Pantelides' algorithm. Fails only for structurally singular
/// systems (which the balance check should have caught).
pub fn reduce(dae: Dae) -> Result<IndexReduced, Diagnostic> {
    reduce_with_potential_states(dae, &[])
}

/// Pantelides' algorithm with `potential` variables treated as
/// differentiated from the start: each gets a derivative symbol although
/// the model never writes `der` of it, so that index reduction
/// differentiates whatever is needed to compute it, and the dummy
/// derivatives can then choose it as a state. (A velocity `v = der(s)`
/// that the model marks `stateSelect = prefer` is such a variable: as
/// written, `v` is only an algebraic name for `der(s)`.) The number of
/// highest-order unknowns is unchanged: `der(v)` takes the place of `v`.
pub fn reduce_with_potential_states(mut dae: Dae, potential: &[VarId]) -> Result<IndexReduced, Diagnostic> {
    let unknown = |dae: &Dae, s: &Sym| dae.unknown[s.var.0 as usize] && dae.aliases[s.var.0 as usize].is_none();
    let mut st = State {
        vars: Vec::new(),
        index_of: HashMap::default(),
        var_diff: Vec::new(),
        eq_diff: vec![None; dae.equations.len()],
        incidence: Vec::with_capacity(dae.equations.len()),
        assign: Vec::new(),
        vstamp: Vec::new(),
        estamp: vec![0; dae.equations.len()],
        stamp: 0,
        colored_vars: Vec::new(),
        colored_eqs: Vec::new(),
    };
    let varies = dae.varies.clone();
    let varies = |s: Sym| varies[s.var.0 as usize];
    for v in dae.remaining_unknowns() {
        st.symbol(Sym::new(v));
    }
    for &v in potential {
        st.symbol(Sym::new(v).der());
    }
    for eq in &dae.equations {
        let syms: Vec<Sym> = dae.pool.symbols(eq.residual).into_iter().filter(|s| unknown(&dae, s)).collect();
        let inc: Vec<usize> = syms.into_iter().map(|s| st.symbol(s)).collect();
        st.incidence.push(inc);
    }

    // Start from a maximum matching of the highest-order symbols: for an
    // index-1 system it is perfect and Pantelides has nothing to do.
    let highest: Vec<usize> = (0..st.vars.len()).filter(|i| st.var_diff[*i].is_none()).collect();
    let mut col_of = vec![u32::MAX; st.vars.len()];
    for (c, &i) in highest.iter().enumerate() {
        col_of[i] = c as u32;
    }
    let inc = Incidence {
        n_vars: highest.len(),
        eq_vars: st
            .incidence
            .iter()
            .map(|row| row.iter().filter(|j| col_of[**j] != u32::MAX).map(|j| col_of[*j]).collect())
            .collect(),
    };
    let m = maximum_matching(&inc);
    for (e, v) in m.eq_to_var.iter().enumerate() {
        if let Some(c) = v {
            st.assign[highest[*c as usize]] = Some(e);
        }
    }
    let mut matched_eq = vec![false; dae.equations.len()];
    for a in st.assign.iter().flatten() {
        matched_eq[*a] = true;
    }

    let unmatched: Vec<usize> = (0..dae.equations.len()).filter(|k| !matched_eq[*k]).collect();
    for k in unmatched {
        let mut e = k;
        loop {
            st.stamp += 1;
            st.colored_vars.clear();
            st.colored_eqs.clear();
            if st.augment(e) {
                break;
            }
            if dae.equations[e].differentiated >= MAX_DIFFERENTIATIONS {
                let eq = &dae.equations[e];
                return Err(Diagnostic::error(
                    "E0404",
                    format!("index reduction did not terminate: an equation was differentiated {MAX_DIFFERENTIATIONS} times"),
                )
                .at(eq.origin.span, "this equation")
                .note(match &eq.origin.kind {
                    crate::flatten::flat::OriginKind::Equation { component, class } if !component.is_empty() => {
                        format!("an equation of `{component}` ({class})")
                    }
                    _ => "an equation of the model".to_string(),
                })
                .hint("the constraints are singular: look for a component connected to itself, or a rigid loop of connections"));
            }
            // Differentiate every coloured equation; every coloured symbol
            // gets its derivative.
            let colored_vars = std::mem::take(&mut st.colored_vars);
            for &j in &colored_vars {
                let s = st.vars[j];
                st.symbol(s.der());
            }
            let colored_eqs = std::mem::take(&mut st.colored_eqs);
            for &q in &colored_eqs {
                let r = dae.pool.time_derivative(dae.equations[q].residual, &varies);
                let new = dae.equations.len();
                dae.equations.push(DaeEquation {
                    residual: r,
                    origin: dae.equations[q].origin.clone(),
                    flat_index: dae.equations[q].flat_index,
                    differentiated: dae.equations[q].differentiated + 1,
                });
                st.eq_diff[q] = Some(new);
                st.eq_diff.push(None);
                st.estamp.push(0);
                let syms: Vec<Sym> = dae.pool.symbols(r).into_iter().filter(|s| unknown(&dae, s)).collect();
                let inc: Vec<usize> = syms.into_iter().map(|s| st.symbol(s)).collect();
                st.incidence.push(inc);
            }
            for &j in &colored_vars {
                let dj = st.var_diff[j].expect("derivative created");
                let eq = st.assign[j].expect("a coloured symbol is matched");
                st.assign[dj] = st.eq_diff[eq];
            }
            e = st.eq_diff[e].expect("the starting equation is coloured");
        }
    }

    let max_diff = dae.equations.iter().map(|e| e.differentiated as u32).max().unwrap_or(0);
    // An algebraic unknown (never differentiated) needs one more
    // differentiation to reach an ODE.
    let algebraic = (0..st.vars.len()).any(|i| st.vars[i].order == 0 && st.var_diff[i].is_none());
    let index = max_diff + algebraic as u32;
    let mut is_potential = vec![false; dae.unknown.len()];
    for v in potential {
        is_potential[v.0 as usize] = true;
    }
    // Grown by doubling as equations were differentiated (one
    // differentiated equation doubles them): shrunk to their length, since
    // they live through the rest of the reduction, where its memory peaks.
    dae.equations.shrink_to_fit();
    st.incidence.shrink_to_fit();
    st.eq_diff.shrink_to_fit();
    st.vars.shrink_to_fit();
    st.var_diff.shrink_to_fit();
    st.assign.shrink_to_fit();
    Ok(IndexReduced {
        potential: is_potential,
        dae,
        vars: st.vars,
        var_diff: st.var_diff,
        eq_diff: st.eq_diff,
        incidence: st.incidence,
        assign: st.assign,
        index,
    })
}
