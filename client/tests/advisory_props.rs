//! Property test of the advisory as a driver reads it: any 32 bytes a peer
//! can put on `{ns}/advisory`, at any time, give a decision, and the
//! decision agrees with the wire type's own rule (a gated sensor measures
//! again once the lease runs out; cameras are never gated).
//!
//! Cases: proptest's default (256) in `cargo xtask test`; the long run sets
//! `PROPTEST_CASES=100000` (see docs/trust.md).

use ecofusion_client::MeasureDecision;
use ecofusion_types::{ClockGatingAdvisory, Sensor};
use proptest::prelude::*;

proptest! {
    #[test]
    fn any_advisory_any_time(bytes in prop::collection::vec(any::<u8>(), 32), now in any::<u64>(), near in any::<bool>()) {
        let a: ClockGatingAdvisory = bytemuck::pod_read_unaligned(&bytes);
        // Half the cases near the lease's end, where the decision flips.
        let now = if near { a.expires_ns().wrapping_add(now % 3).wrapping_sub(1) } else { now };
        for s in Sensor::ALL {
            let d = MeasureDecision::from_advisory(s, Some(&a), now);
            prop_assert_eq!(d.measure(), a.should_measure(s, now));
            if !s.gateable() {
                prop_assert_eq!(d, MeasureDecision::NotGated);
            }
            prop_assert_eq!(MeasureDecision::from_advisory(s, None, now), MeasureDecision::NoAdvisory);
        }
    }
}
