//! The fleet's robots by id: looked up by hash, iterated in the ids' natural order.
//!
//! Every pose and truth looks its robot up, 80,000 times a second at 1,000 robots. In a
//! `BTreeMap` a lookup is some 15 comparisons of ids in natural order (`r2` < `r10`, digit
//! runs by value), which a profile of the coordinator at 1,000 robots put at a tenth of its
//! CPU. Here a lookup hashes the id once and compares it once; the entries stay in natural
//! order (a new robot is inserted at its place, a rare event), so every walk over the fleet,
//! the plan's order among them, is the same as the `BTreeMap`'s was.

use indexmap::IndexMap;
use proto::RobotId;

type Hasher = foldhash::fast::RandomState;

/// Robots' values by id, in natural id order (see the module docs).
#[derive(Debug, Clone)]
pub(crate) struct RobotMap<V> {
    entries: IndexMap<RobotId, V, Hasher>,
}

impl<V> Default for RobotMap<V> {
    fn default() -> Self {
        Self { entries: IndexMap::with_hasher(Hasher::default()) }
    }
}

impl<V> RobotMap<V> {
    pub(crate) fn len(&self) -> usize {
        self.entries.len()
    }

    pub(crate) fn get(&self, robot_id: &RobotId) -> Option<&V> {
        self.entries.get(robot_id)
    }

    pub(crate) fn get_mut(&mut self, robot_id: &RobotId) -> Option<&mut V> {
        self.entries.get_mut(robot_id)
    }

    /// The value of `robot_id`, made by `make` and inserted at its place if it has none.
    pub(crate) fn get_or_insert_with(
        &mut self,
        robot_id: &RobotId,
        make: impl FnOnce() -> V,
    ) -> &mut V {
        let index = match self.entries.get_index_of(robot_id) {
            Some(index) => index,
            None => self.entries.insert_sorted(robot_id.clone(), make()).0,
        };
        &mut self.entries[index]
    }

    /// Removes `robot_id`'s value, keeping the others in order.
    pub(crate) fn remove(&mut self, robot_id: &RobotId) -> Option<V> {
        self.entries.shift_remove(robot_id)
    }

    /// Every id and value, in order, taken out of the map.
    pub(crate) fn into_entries(self) -> indexmap::map::IntoIter<RobotId, V> {
        self.entries.into_iter()
    }

    pub(crate) fn iter(&self) -> indexmap::map::Iter<'_, RobotId, V> {
        self.entries.iter()
    }

    pub(crate) fn iter_mut(&mut self) -> indexmap::map::IterMut<'_, RobotId, V> {
        self.entries.iter_mut()
    }

    pub(crate) fn keys(&self) -> indexmap::map::Keys<'_, RobotId, V> {
        self.entries.keys()
    }

    pub(crate) fn values(&self) -> indexmap::map::Values<'_, RobotId, V> {
        self.entries.values()
    }

    pub(crate) fn values_mut(&mut self) -> indexmap::map::ValuesMut<'_, RobotId, V> {
        self.entries.values_mut()
    }
}

impl<'a, V> IntoIterator for &'a RobotMap<V> {
    type Item = (&'a RobotId, &'a V);
    type IntoIter = indexmap::map::Iter<'a, RobotId, V>;

    fn into_iter(self) -> Self::IntoIter {
        self.iter()
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use proptest::prelude::*;

    use super::*;

    fn id(text: &str) -> RobotId {
        RobotId::new(text).expect("valid id")
    }

    #[test]
    fn walks_in_natural_order_whatever_the_insertion_order() {
        let mut map = RobotMap::default();
        for (n, name) in ["r10", "r2", "b1", "r1", "r02", "r100"].into_iter().enumerate() {
            map.get_or_insert_with(&id(name), || n);
        }
        let order: Vec<&str> = map.keys().map(RobotId::as_str).collect();
        assert_eq!(order, ["b1", "r1", "r02", "r2", "r10", "r100"]);
        assert_eq!(map.get(&id("r2")), Some(&1));
        assert_eq!(map.remove(&id("r2")), Some(1));
        let order: Vec<&str> = map.keys().map(RobotId::as_str).collect();
        assert_eq!(order, ["b1", "r1", "r02", "r10", "r100"]);
    }

    /// One step of the model test: an insert or a removal of robot `r{n}` or `a{n}-{n}`.
    #[derive(Debug, Clone)]
    enum Step {
        Upsert(u16, bool, u32),
        Remove(u16, bool),
    }

    fn step() -> impl Strategy<Value = Step> {
        prop_oneof![
            3 => (0u16..300, any::<bool>(), any::<u32>()).prop_map(|(n, a, v)| Step::Upsert(n, a, v)),
            1 => (0u16..300, any::<bool>()).prop_map(|(n, a)| Step::Remove(n, a)),
        ]
    }

    fn name(n: u16, other: bool) -> RobotId {
        if other { id(&format!("a{n}-{}", n % 7)) } else { id(&format!("r{n}")) }
    }

    proptest! {
        /// Against a `BTreeMap`: the same values, walked in the same order, after any steps.
        #[test]
        fn behaves_as_a_btree_map(steps in proptest::collection::vec(step(), 0..400)) {
            let mut map = RobotMap::default();
            let mut model = BTreeMap::new();
            for step in steps {
                match step {
                    Step::Upsert(n, other, value) => {
                        let key = name(n, other);
                        *map.get_or_insert_with(&key, || 0) = value;
                        model.insert(key, value);
                    }
                    Step::Remove(n, other) => {
                        let key = name(n, other);
                        prop_assert_eq!(map.remove(&key), model.remove(&key));
                    }
                }
            }
            prop_assert_eq!(map.len(), model.len());
            let walked: Vec<(&RobotId, &u32)> = map.iter().collect();
            let expected: Vec<(&RobotId, &u32)> = model.iter().collect();
            prop_assert_eq!(walked, expected);
            for (key, value) in &model {
                prop_assert_eq!(map.get(key), Some(value));
            }
        }
    }
}
