//! Maximum bipartite matching between equations and unknowns
//! (Hopcroft–Karp, O(E·√V)), and the Dulmage–Mendelsohn parts that explain
//! an imperfect matching: the under-determined unknowns and the
//! over-determined equations.
//!
//! Everything here is iterative: no recursion depth grows with model size.

use std::collections::VecDeque;

/// The incidence of a square-or-not system: for each equation, the
/// unknowns it contains (indices `0..n_vars`, no duplicates needed).
#[derive(Clone, Debug)]
pub struct Incidence {
    pub n_vars: usize,
    pub eq_vars: Vec<Vec<u32>>,
}

impl Incidence {
    /// For each unknown, the equations containing it.
    pub fn transpose(&self) -> Vec<Vec<u32>> {
        let mut out = vec![Vec::new(); self.n_vars];
        for (e, vars) in self.eq_vars.iter().enumerate() {
            for &v in vars {
                out[v as usize].push(e as u32);
            }
        }
        out
    }
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Matching {
    pub eq_to_var: Vec<Option<u32>>,
    pub var_to_eq: Vec<Option<u32>>,
}

impl Matching {
    pub fn size(&self) -> usize {
        self.eq_to_var.iter().filter(|m| m.is_some()).count()
    }
    pub fn unmatched_eqs(&self) -> Vec<u32> {
        (0..self.eq_to_var.len() as u32).filter(|e| self.eq_to_var[*e as usize].is_none()).collect()
    }
    pub fn unmatched_vars(&self) -> Vec<u32> {
        (0..self.var_to_eq.len() as u32).filter(|v| self.var_to_eq[*v as usize].is_none()).collect()
    }
}

const INF: u32 = u32::MAX;

/// A maximum matching (Hopcroft–Karp).
pub fn maximum_matching(inc: &Incidence) -> Matching {
    let n_eq = inc.eq_vars.len();
    let mut m = Matching { eq_to_var: vec![None; n_eq], var_to_eq: vec![None; inc.n_vars] };
    // Greedy start: most equations of acausal models match at once.
    for (e, vars) in inc.eq_vars.iter().enumerate() {
        if let Some(&v) = vars.iter().find(|v| m.var_to_eq[**v as usize].is_none()) {
            m.eq_to_var[e] = Some(v);
            m.var_to_eq[v as usize] = Some(e as u32);
        }
    }
    let mut dist = vec![INF; n_eq];
    let mut cursor = vec![0usize; n_eq];
    let mut queue = VecDeque::new();
    let mut stack: Vec<u32> = Vec::new();
    loop {
        // BFS layers from the free equations.
        queue.clear();
        #[allow(clippy::needless_range_loop)]
        for e in 0..n_eq {
            if m.eq_to_var[e].is_none() {
                dist[e] = 0;
                queue.push_back(e as u32);
            } else {
                dist[e] = INF;
            }
        }
        let mut found = false;
        while let Some(e) = queue.pop_front() {
            for &v in &inc.eq_vars[e as usize] {
                match m.var_to_eq[v as usize] {
                    None => found = true,
                    Some(e2) if dist[e2 as usize] == INF => {
                        dist[e2 as usize] = dist[e as usize] + 1;
                        queue.push_back(e2);
                    }
                    Some(_) => {}
                }
            }
        }
        if !found {
            return m;
        }
        // DFS along the layers, one augmenting path per free equation.
        cursor.iter_mut().for_each(|c| *c = 0);
        for e0 in 0..n_eq {
            if m.eq_to_var[e0].is_some() {
                continue;
            }
            stack.clear();
            stack.push(e0 as u32);
            while let Some(&e) = stack.last() {
                let eu = e as usize;
                if cursor[eu] >= inc.eq_vars[eu].len() {
                    dist[eu] = INF;
                    stack.pop();
                    continue;
                }
                let v = inc.eq_vars[eu][cursor[eu]];
                cursor[eu] += 1;
                match m.var_to_eq[v as usize] {
                    None => {
                        // Augment: every equation on the stack takes the
                        // unknown it last looked at.
                        for &ek in stack.iter() {
                            let vk = inc.eq_vars[ek as usize][cursor[ek as usize] - 1];
                            m.eq_to_var[ek as usize] = Some(vk);
                            m.var_to_eq[vk as usize] = Some(ek);
                        }
                        break;
                    }
                    Some(e2) if dist[e2 as usize] == dist[eu] + 1 => stack.push(e2),
                    Some(_) => {}
                }
            }
        }
    }
}

/// A maximum matching that grows one equation at a time.
///
/// Adding an equation to a graph whose matching is maximum enlarges the
/// maximum by one exactly when an augmenting path starts at the new
/// equation (Berge: any other augmenting path would have augmented the
/// old matching), so one search from it decides whether the equation is
/// independent of the others — no new matching of the whole graph.
///
/// A search that fails leaves a closed alternating tree: every unknown in
/// it is matched to an equation in it, and those equations contain no
/// unknown outside it. Adding equations never opens such a tree (a later
/// augmenting path cannot enter it and leave), so its unknowns are
/// marked dead and no later search walks them again. Each search visits
/// an unknown at most once; failed work is never repeated.
#[derive(Clone, Debug)]
pub struct GrowingMatching {
    eq_vars: Vec<Vec<u32>>,
    matching: Matching,
    size: usize,
    dead: Vec<bool>,
    /// `seen[v] == stamp`: visited by the current search.
    seen: Vec<u32>,
    stamp: u32,
    /// Unknowns visited by the augmenting-path searches so far (the work
    /// they did, for the tests that check it stays linear).
    pub visits: u64,
}

impl GrowingMatching {
    /// Starts from `matching`, which must be a maximum matching of `inc`.
    pub fn new(inc: Incidence, matching: Matching) -> GrowingMatching {
        let size = matching.size();
        let n = inc.n_vars;
        GrowingMatching {
            eq_vars: inc.eq_vars,
            matching,
            size,
            dead: vec![false; n],
            seen: vec![0; n],
            stamp: 0,
            visits: 0,
        }
    }

    pub fn size(&self) -> usize {
        self.size
    }

    /// Adds the equation containing `vars` if that enlarges the maximum
    /// matching (the matching is augmented along the path found), and
    /// returns whether it did; otherwise nothing changes.
    pub fn try_add(&mut self, vars: Vec<u32>) -> bool {
        let e = self.eq_vars.len() as u32;
        self.eq_vars.push(vars);
        self.matching.eq_to_var.push(None);
        if self.augment_from(e) {
            self.size += 1;
            true
        } else {
            self.eq_vars.pop();
            self.matching.eq_to_var.pop();
            false
        }
    }

    /// A depth-first search for an augmenting path from the free equation
    /// `e0`, iterative (`stack` holds each equation on the path and how many
    /// of its unknowns it has tried).
    fn augment_from(&mut self, e0: u32) -> bool {
        self.stamp = self.stamp.wrapping_add(1);
        if self.stamp == 0 {
            self.seen.iter_mut().for_each(|s| *s = 0);
            self.stamp = 1;
        }
        let mut stack: Vec<(u32, usize)> = vec![(e0, 0)];
        let mut visited: Vec<u32> = Vec::new();
        while let Some((e, tried)) = stack.last_mut() {
            let row = &self.eq_vars[*e as usize];
            let Some(&v) = row.get(*tried) else {
                stack.pop();
                continue;
            };
            *tried += 1;
            let vu = v as usize;
            if self.dead[vu] || self.seen[vu] == self.stamp {
                continue;
            }
            self.seen[vu] = self.stamp;
            self.visits += 1;
            visited.push(v);
            match self.matching.var_to_eq[vu] {
                Some(e2) => stack.push((e2, 0)),
                None => {
                    // Every equation on the path takes the unknown it tried last.
                    for &(ek, tried_k) in &stack {
                        let vk = self.eq_vars[ek as usize][tried_k - 1];
                        self.matching.eq_to_var[ek as usize] = Some(vk);
                        self.matching.var_to_eq[vk as usize] = Some(ek);
                    }
                    return true;
                }
            }
        }
        for v in visited {
            self.dead[v as usize] = true;
        }
        false
    }
}

/// Unknowns and equations reachable from unmatched unknowns by alternating
/// paths: the structurally under-determined part. Any of these unknowns
/// could be the one left without an equation.
pub fn underdetermined(inc: &Incidence, var_eqs: &[Vec<u32>], m: &Matching) -> (Vec<u32>, Vec<u32>) {
    let mut seen_var = vec![false; inc.n_vars];
    let mut seen_eq = vec![false; inc.eq_vars.len()];
    let mut queue: VecDeque<u32> = m.unmatched_vars().into_iter().collect();
    for &v in &queue {
        seen_var[v as usize] = true;
    }
    while let Some(v) = queue.pop_front() {
        for &e in &var_eqs[v as usize] {
            if seen_eq[e as usize] {
                continue;
            }
            seen_eq[e as usize] = true;
            if let Some(v2) = m.eq_to_var[e as usize] {
                if !seen_var[v2 as usize] {
                    seen_var[v2 as usize] = true;
                    queue.push_back(v2);
                }
            }
        }
    }
    let vars = (0..inc.n_vars as u32).filter(|v| seen_var[*v as usize]).collect();
    let eqs = (0..inc.eq_vars.len() as u32).filter(|e| seen_eq[*e as usize]).collect();
    (vars, eqs)
}

/// Equations and unknowns reachable from unmatched equations by alternating
/// paths: the structurally over-determined part. Any of these equations
/// could be the redundant one.
pub fn overdetermined(inc: &Incidence, m: &Matching) -> (Vec<u32>, Vec<u32>) {
    let mut seen_eq = vec![false; inc.eq_vars.len()];
    let mut seen_var = vec![false; inc.n_vars];
    let mut queue: VecDeque<u32> = m.unmatched_eqs().into_iter().collect();
    for &e in &queue {
        seen_eq[e as usize] = true;
    }
    while let Some(e) = queue.pop_front() {
        for &v in &inc.eq_vars[e as usize] {
            if seen_var[v as usize] {
                continue;
            }
            seen_var[v as usize] = true;
            if let Some(e2) = m.var_to_eq[v as usize] {
                if !seen_eq[e2 as usize] {
                    seen_eq[e2 as usize] = true;
                    queue.push_back(e2);
                }
            }
        }
    }
    let eqs = (0..inc.eq_vars.len() as u32).filter(|e| seen_eq[*e as usize]).collect();
    let vars = (0..inc.n_vars as u32).filter(|v| seen_var[*v as usize]).collect();
    (eqs, vars)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Size of a maximum matching by exhaustive search (small graphs only).
    fn brute_force(inc: &Incidence) -> usize {
        fn go(e: usize, inc: &Incidence, used: &mut Vec<bool>) -> usize {
            if e == inc.eq_vars.len() {
                return 0;
            }
            let mut best = go(e + 1, inc, used);
            for &v in &inc.eq_vars[e] {
                if !used[v as usize] {
                    used[v as usize] = true;
                    best = best.max(1 + go(e + 1, inc, used));
                    used[v as usize] = false;
                }
            }
            best
        }
        go(0, inc, &mut vec![false; inc.n_vars])
    }

    fn graph() -> impl Strategy<Value = Incidence> {
        (1usize..7, 1usize..7).prop_flat_map(|(ne, nv)| {
            proptest::collection::vec(proptest::collection::btree_set(0..nv as u32, 0..=nv), ne).prop_map(move |rows| {
                Incidence { n_vars: nv, eq_vars: rows.into_iter().map(|r| r.into_iter().collect()).collect() }
            })
        })
    }

    proptest! {
        #[test]
        fn matching_is_maximum_and_consistent(inc in graph()) {
            let m = maximum_matching(&inc);
            prop_assert_eq!(m.size(), brute_force(&inc));
            for (e, v) in m.eq_to_var.iter().enumerate() {
                if let Some(v) = v {
                    prop_assert!(inc.eq_vars[e].contains(v), "matched along a non-edge");
                    prop_assert_eq!(m.var_to_eq[*v as usize], Some(e as u32));
                }
            }
        }
    }

    proptest! {
        /// Equations added one at a time to a maximum matching are accepted
        /// exactly when they enlarge the maximum matching of everything
        /// accepted so far (checked by exhaustive search), and the matching
        /// stays consistent.
        #[test]
        fn growing_matching_accepts_exactly_the_independent_equations(inc in graph(), extra in proptest::collection::vec(proptest::collection::btree_set(0..6u32, 0..3), 0..6)) {
            let m = maximum_matching(&inc);
            let mut growing = GrowingMatching::new(inc.clone(), m);
            let mut accepted = inc.clone();
            for row in extra {
                let row: Vec<u32> = row.into_iter().filter(|v| (*v as usize) < inc.n_vars).collect();
                let mut with = accepted.clone();
                with.eq_vars.push(row.clone());
                let independent = brute_force(&with) > brute_force(&accepted);
                prop_assert_eq!(growing.try_add(row), independent);
                if independent {
                    accepted = with;
                }
                prop_assert_eq!(growing.size(), brute_force(&accepted));
            }
            let matched = &growing.matching;
            for (e, v) in matched.eq_to_var.iter().enumerate() {
                if let Some(v) = v {
                    prop_assert!(accepted.eq_vars[e].contains(v), "matched along a non-edge");
                    prop_assert_eq!(matched.var_to_eq[*v as usize], Some(e as u32));
                }
            }
        }
    }

    #[test]
    fn long_chain_needs_augmenting_paths() {
        // e_i contains v_{i+1} (listed first, so the greedy start takes it)
        // and v_i; the last equation contains only v_{n-1}. The one perfect
        // matching e_i–v_i needs an augmenting path through every equation.
        let n = 50_000u32;
        let mut eq_vars: Vec<Vec<u32>> = (0..n - 1).map(|i| vec![i + 1, i]).collect();
        eq_vars.push(vec![n - 1]);
        let inc = Incidence { n_vars: n as usize, eq_vars };
        let m = maximum_matching(&inc);
        assert_eq!(m.size(), n as usize);
        assert!((0..n).all(|i| m.eq_to_var[i as usize] == Some(i)));
    }

    #[test]
    fn dulmage_mendelsohn_parts() {
        // e0: x + y = 0, e1: x = 1 — y is determined, z appears nowhere.
        let inc = Incidence { n_vars: 3, eq_vars: vec![vec![0, 1], vec![0]] };
        let m = maximum_matching(&inc);
        let (vars, _) = underdetermined(&inc, &inc.transpose(), &m);
        assert_eq!(vars, vec![2]);
        // e0: x = 1, e1: x = 2, e2: y = x — one of e0, e1 is redundant.
        let inc = Incidence { n_vars: 2, eq_vars: vec![vec![0], vec![0], vec![1, 0]] };
        let m = maximum_matching(&inc);
        let (eqs, _) = overdetermined(&inc, &m);
        assert_eq!(eqs, vec![0, 1]);
    }
}
