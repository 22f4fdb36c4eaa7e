//! `RobotId`'s natural order is a total order consistent with `Eq`, whatever the ids: a
//! `BTreeMap<RobotId, _>` never merges two robots or loses one.

use std::cmp::Ordering;

use proptest::prelude::*;
use proto::RobotId;

/// Ids made of the characters that matter to the order: digits (with leading zeros),
/// letters, `-` and `_`.
fn robot_id() -> impl Strategy<Value = RobotId> {
    "[0-9a-cA_-]{1,12}".prop_map(|id| RobotId::new(id).expect("valid by construction"))
}

proptest! {
    #[test]
    fn natural_order_is_total_and_consistent_with_eq(
        a in robot_id(),
        b in robot_id(),
        c in robot_id(),
    ) {
        prop_assert_eq!(a.cmp(&b), b.cmp(&a).reverse());
        prop_assert_eq!(a.cmp(&b) == Ordering::Equal, a == b);
        if a <= b && b <= c {
            prop_assert!(a <= c, "{a} <= {b} <= {c} but not {a} <= {c}");
        }
    }

    #[test]
    fn numbered_ids_sort_by_number(numbers in proptest::collection::vec(0_u64..100_000, 1..40)) {
        let mut ids: Vec<RobotId> =
            numbers.iter().map(|n| RobotId::new(format!("r{n}")).expect("id")).collect();
        ids.sort();
        let mut expected = numbers.clone();
        expected.sort_unstable();
        let sorted: Vec<u64> =
            ids.iter().map(|id| id.as_str()[1..].parse().expect("number")).collect();
        prop_assert_eq!(sorted, expected);
    }
}
