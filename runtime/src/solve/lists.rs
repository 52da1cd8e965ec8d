//! Many short lists in one array (compressed rows).
//!
//! In: lists pushed one after another. Out: list `k` as a slice. Must not:
//! allocate per list — the initialization of a 10,000-mass chain has
//! tens of thousands of BLT blocks (130,000 before it was restated over
//! the integration's unknowns), each with its equations, unknowns,
//! Jacobian entries and program; a `Vec` each cost more than their
//! contents.

/// List `k` is `items[starts[k]..starts[k + 1]]`.
#[derive(Clone, Debug)]
pub(crate) struct Lists<T> {
    starts: Vec<u32>,
    items: Vec<T>,
}

impl<T> Default for Lists<T> {
    fn default() -> Lists<T> {
        Lists { starts: vec![0], items: Vec::new() }
    }
}

impl<T: Copy> Lists<T> {
    /// Appends a list.
    pub(crate) fn push(&mut self, list: impl IntoIterator<Item = T>) {
        self.items.extend(list);
        let end = u32::try_from(self.items.len()).expect("fewer than 2³² list items");
        self.starts.push(end);
    }

    /// List `k`.
    pub(crate) fn get(&self, k: usize) -> &[T] {
        &self.items[self.starts[k] as usize..self.starts[k + 1] as usize]
    }

    /// How many lists.
    pub(crate) fn len(&self) -> usize {
        self.starts.len() - 1
    }

    /// The lists, in order.
    pub(crate) fn iter(&self) -> impl Iterator<Item = &[T]> {
        (0..self.len()).map(|k| self.get(k))
    }
}

/// Lists from anything that yields lists of items (no `Vec` per list).
impl<T: Copy, L: IntoIterator<Item = T>> FromIterator<L> for Lists<T> {
    fn from_iter<I: IntoIterator<Item = L>>(lists: I) -> Lists<T> {
        let mut all = Lists::default();
        for l in lists {
            all.push(l);
        }
        all
    }
}

#[cfg(test)]
mod tests {
    use super::Lists;

    #[test]
    fn lists_keep_their_items_and_order_empty_ones_included() {
        let given: Vec<Vec<u32>> = vec![vec![3, 1], vec![], vec![7], vec![2, 2, 2]];
        let lists: Lists<u32> = given.iter().map(|l| l.iter().copied()).collect();
        assert_eq!(lists.len(), 4);
        let back: Vec<Vec<u32>> = lists.iter().map(<[u32]>::to_vec).collect();
        assert_eq!(back, given);
        assert!(Lists::<u32>::default().iter().next().is_none());
    }
}
