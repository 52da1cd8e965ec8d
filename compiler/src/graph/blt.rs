//! Block-lower-triangular sorting and tearing.
//!
//! In: a square system (equations × unknowns) with a perfect matching.
//! Out: [`Block`]s in an order where every block uses only unknowns of
//! itself and of earlier blocks; strongly connected components (Tarjan's
//! algorithm, from petgraph) are the algebraic loops. A loop is torn
//! greedily (after Cellier): pick as tearing variable the unknown that
//! occurs in most still-unsolved equations, solve what becomes solvable one
//! equation at a time, repeat; the equations left over are the loop's
//! residuals, and the tearing variables its Newton unknowns.

use petgraph::algo::tarjan_scc;
use petgraph::graph::{DiGraph, NodeIndex};

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Block {
    /// Equations of the block, in solution order: first the ones solved
    /// for one unknown each (`solved`), then the residual equations.
    pub equations: Vec<usize>,
    /// The unknowns, matched to `equations` position by position for the
    /// solved part; the tearing variables are listed in `tearing`.
    pub unknowns: Vec<usize>,
    /// Tearing variables (empty for a block that needs no iteration).
    pub tearing: Vec<usize>,
    /// Residual equations paired with the tearing variables.
    pub residuals: Vec<usize>,
}

impl Block {
    pub fn size(&self) -> usize {
        self.equations.len()
    }
}

/// An unknown's index in an incidence row: a `usize`, or the `u32` of a
/// [`super::matching::Incidence`] (sorted as it is, not copied into
/// `usize` rows: on a large model the copy was a tenth of the reduction's
/// memory peak).
pub trait Column: Copy {
    fn index(self) -> usize;
}

impl Column for usize {
    fn index(self) -> usize {
        self
    }
}

impl Column for u32 {
    fn index(self) -> usize {
        self as usize
    }
}

/// Sorts a matched system. `incidence[e]` lists the unknowns of equation
/// `e`; `eq_of[v]` is the equation matched to unknown `v`.
pub fn sort<C: Column>(incidence: &[Vec<C>], eq_of: &[usize]) -> Vec<Block> {
    let n = incidence.len();
    let mut var_of = vec![usize::MAX; n];
    for (v, &e) in eq_of.iter().enumerate() {
        var_of[e] = v;
    }
    // Edge e → f: equation e uses the unknown that equation f solves.
    let mut g: DiGraph<(), ()> = DiGraph::with_capacity(n, incidence.iter().map(|r| r.len()).sum());
    let nodes: Vec<NodeIndex> = (0..n).map(|_| g.add_node(())).collect();
    for (e, row) in incidence.iter().enumerate() {
        for &v in row {
            let f = eq_of[v.index()];
            if f != e {
                g.add_edge(nodes[e], nodes[f], ());
            }
        }
    }
    // Tarjan gives the components in reverse topological order of the
    // edges, so an equation's dependencies come before it.
    let sccs = tarjan_scc(&g);
    sccs.into_iter()
        .map(|comp| {
            let mut eqs: Vec<usize> = comp.into_iter().map(|i| i.index()).collect();
            eqs.sort_unstable();
            if eqs.len() == 1 {
                let e = eqs[0];
                Block { equations: vec![e], unknowns: vec![var_of[e]], tearing: Vec::new(), residuals: Vec::new() }
            } else {
                tear(incidence, &eqs, &var_of)
            }
        })
        .collect()
}

/// Greedy tearing of one algebraic loop.
fn tear<C: Column>(incidence: &[Vec<C>], eqs: &[usize], var_of: &[usize]) -> Block {
    let in_block: rustc_hash::FxHashSet<usize> = eqs.iter().map(|e| var_of[*e]).collect();
    let mut known: rustc_hash::FxHashSet<usize> = rustc_hash::FxHashSet::default();
    let mut solved_eqs: Vec<usize> = Vec::new();
    let mut solved_vars: Vec<usize> = Vec::new();
    let mut tearing: Vec<usize> = Vec::new();
    let mut open: Vec<usize> = eqs.to_vec();
    loop {
        // Solve every equation left with exactly one unknown not yet known.
        let mut progress = true;
        while progress {
            progress = false;
            let mut i = 0;
            while i < open.len() {
                let e = open[i];
                let unknown: Vec<usize> = incidence[e]
                    .iter()
                    .map(|v| v.index())
                    .filter(|v| in_block.contains(v) && !known.contains(v))
                    .collect();
                if unknown.len() == 1 {
                    known.insert(unknown[0]);
                    solved_eqs.push(e);
                    solved_vars.push(unknown[0]);
                    open.swap_remove(i);
                    progress = true;
                } else {
                    i += 1;
                }
            }
        }
        // Every solved equation solved one unknown, every tear made one
        // known: when all are known, the open equations are as many as the
        // tearing variables, and they are the residuals.
        if known.len() == in_block.len() {
            break;
        }
        // Tear the unknown that occurs in most open equations.
        let mut count: rustc_hash::FxHashMap<usize, usize> = rustc_hash::FxHashMap::default();
        for e in &open {
            for v in incidence[*e].iter().map(|v| v.index()) {
                if in_block.contains(&v) && !known.contains(&v) {
                    *count.entry(v).or_default() += 1;
                }
            }
        }
        let Some((&v, _)) = count.iter().max_by_key(|(v, c)| (**c, std::cmp::Reverse(**v))) else { break };
        tearing.push(v);
        known.insert(v);
    }
    let mut equations = solved_eqs.clone();
    equations.extend(open.iter().copied());
    let mut unknowns = solved_vars;
    unknowns.extend(tearing.iter().copied());
    Block { equations, unknowns, tearing, residuals: open }
}

#[cfg(test)]
mod tests {
    use super::super::matching::{maximum_matching, Incidence};
    use super::*;
    use proptest::prelude::*;

    /// Random square systems with a perfect matching (the diagonal), plus
    /// random extra incidences.
    fn system() -> impl Strategy<Value = Vec<Vec<usize>>> {
        (1usize..12).prop_flat_map(|n| {
            proptest::collection::vec(proptest::collection::btree_set(0..n, 0..4), n).prop_map(move |extra| {
                extra
                    .into_iter()
                    .enumerate()
                    .map(|(e, mut s)| {
                        s.insert(e);
                        s.into_iter().collect()
                    })
                    .collect()
            })
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

        /// Blocks partition the equations, come in a valid order, and a
        /// torn block has as many residuals as tearing variables.
        #[test]
        fn blocks_are_topologically_ordered(inc in system()) {
            let n = inc.len();
            let m = maximum_matching(&Incidence { n_vars: n, eq_vars: inc.iter().map(|r| r.iter().map(|v| *v as u32).collect()).collect() });
            let eq_of: Vec<usize> = m.var_to_eq.iter().map(|e| e.expect("perfect") as usize).collect();
            let blocks = sort(&inc, &eq_of);
            let mut solved_before = vec![false; n];
            let mut seen = vec![false; n];
            for b in &blocks {
                prop_assert_eq!(b.tearing.len(), b.residuals.len());
                let mine: rustc_hash::FxHashSet<usize> = b.unknowns.iter().copied().collect();
                prop_assert_eq!(mine.len(), b.size());
                for &e in &b.equations {
                    prop_assert!(!seen[e]);
                    seen[e] = true;
                    for &v in &inc[e] {
                        prop_assert!(solved_before[v] || mine.contains(&v), "equation {} uses unknown {} of a later block", e, v);
                    }
                }
                for &v in &b.unknowns {
                    solved_before[v] = true;
                }
            }
            prop_assert!(seen.iter().all(|s| *s));
        }
    }

    #[test]
    fn a_chain_is_all_singletons_and_a_loop_is_torn_once() {
        // x0 = 1; x1 = x0; x2 = x1 (lower triangular).
        let inc: Vec<Vec<usize>> = vec![vec![0], vec![0, 1], vec![1, 2]];
        let blocks = sort(&inc, &[0, 1, 2]);
        assert_eq!(blocks.iter().map(|b| b.equations.clone()).collect::<Vec<_>>(), [vec![0], vec![1], vec![2]]);
        // A cycle of three: e0(x0, x2), e1(x1, x0), e2(x2, x1) — one tear.
        let inc: Vec<Vec<u32>> = vec![vec![0, 2], vec![1, 0], vec![2, 1]];
        let blocks = sort(&inc, &[0, 1, 2]);
        assert_eq!(blocks.len(), 1);
        assert_eq!(blocks[0].tearing.len(), 1);
        assert_eq!(blocks[0].residuals.len(), 1);
    }
}
