//! The network round against a reference written independently of `arbiter::model`:
//! agents ordered by the level received (a lost priority frame ranks 0), ties broken
//! from the rotating pointer, the first L take the slots, the pointer moves by L; with
//! every priority frame lost the slots go round-robin from the pointer. Loss is 0 here,
//! so only the silenced and partitioned masks take frames away, and every round is
//! determined: selected set, receivers of each frame and bits on air are compared
//! round by round, together with what is delivered one step later.

use arbiter::{NetworkModel, RoundInput};
use proptest::prelude::*;
use protocol::config::{Method, NetworkSettings};
use protocol::messages::DeliveryRecord;

/// Bits of one encoded observation frame: sender (1 byte) + x, y, vx, vy (4 × f32).
const FRAME_BITS: u64 = 8 * (1 + 4 * 4);
const PRIORITY_BITS: u64 = 3;

/// The reference scheduler's state for one instance.
struct Reference {
    n: usize,
    slots: usize,
    pointer: usize,
}

/// What the reference expects of one round.
#[derive(Debug, PartialEq)]
struct Expected {
    selected: u32,
    fallback: bool,
    /// Per sender: the receivers of its observation frame (0: nothing sent or lost).
    receivers: Vec<u32>,
    bits: u64,
}

impl Reference {
    fn round(&mut self, levels: &[u8], silenced: u32, partitioned: u32) -> Expected {
        let n = self.n;
        let cut = silenced | partitioned;
        let arrived: Vec<Option<u8>> = (0..n)
            .map(|i| (cut & (1 << i) == 0).then_some(levels[i]))
            .collect();
        // Distance from the pointer: 0 for the agent at the pointer, n-1 for the one before.
        let from_pointer = |i: usize| (i + n - self.pointer) % n;
        let (winners, fallback): (Vec<usize>, bool) = if arrived.iter().all(Option::is_none) {
            (
                (0..self.slots).map(|k| (self.pointer + k) % n).collect(),
                true,
            )
        } else {
            let mut agents: Vec<usize> = (0..n).collect();
            agents.sort_by(|&a, &b| {
                let (la, lb) = (arrived[a].unwrap_or(0), arrived[b].unwrap_or(0));
                lb.cmp(&la).then(from_pointer(a).cmp(&from_pointer(b)))
            });
            (agents[..self.slots].to_vec(), false)
        };
        self.pointer = (self.pointer + self.slots) % n;
        let everyone = (1u32 << n) - 1;
        let mut receivers = vec![0u32; n];
        for &w in &winners {
            if cut & (1 << w) == 0 {
                receivers[w] = everyone & !partitioned & !(1 << w);
            }
        }
        Expected {
            selected: winners.iter().fold(0, |m, &w| m | 1 << w),
            fallback,
            receivers,
            bits: n as u64 * PRIORITY_BITS + self.slots as u64 * FRAME_BITS,
        }
    }
}

fn settings(silenced: u32, partitioned: u32) -> NetworkSettings {
    NetworkSettings {
        p_loss_priority: 0.0,
        p_loss_obs: 0.0,
        delay: 1,
        burst: None,
        silenced,
        partitioned,
    }
}

/// (N, L) with 1 <= L < N <= 16.
fn n_and_slots() -> impl Strategy<Value = (usize, usize)> {
    (2usize..=16).prop_flat_map(|n| (Just(n), 1..n))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn every_round_matches_the_reference(
        (n, slots) in n_and_slots(),
        levels in proptest::collection::vec(0u8..8, 16 * 50),
        silenced in any::<u32>(),
        partitioned in any::<u32>(),
        // Most cases keep some priority frames; some cut everyone (the fallback).
        cut_everyone in proptest::bool::weighted(0.15),
        seed in any::<u64>(),
    ) {
        let everyone = (1u32 << n) - 1;
        // Sparse masks: about one agent in four silenced, one in four partitioned.
        let (mut silenced, partitioned) = (
            silenced & (silenced >> 8) & everyone,
            partitioned & (partitioned >> 8) & everyone,
        );
        if cut_everyone {
            silenced |= everyone & !partitioned;
        }
        let mut model = NetworkModel::new(
            n,
            1,
            Method::Priority,
            slots,
            vec![(0, settings(silenced, partitioned))],
            seed,
        );
        let mut reference = Reference { n, slots, pointer: 0 };
        let mut out = vec![DeliveryRecord::default(); n];
        for (t, round) in levels.chunks(16).enumerate() {
            let t = t as u64;
            let inputs: Vec<RoundInput> = round[..n]
                .iter()
                .enumerate()
                .map(|(i, &level)| RoundInput { level, payload: [t as f32, i as f32, 0.5, -0.5] })
                .collect();
            let report = model.transmit(t, 0, &inputs);
            let expected = reference.round(&round[..n], silenced, partitioned);
            prop_assert_eq!(report.selected, expected.selected, "round {}: selected", t);
            prop_assert_eq!(report.fallback, expected.fallback, "round {}: fallback", t);
            prop_assert_eq!(report.bits, expected.bits, "round {}: bits", t);
            prop_assert_eq!(
                report.receptions,
                expected.receivers.iter().map(|r| r.count_ones()).sum::<u32>(),
                "round {}: receptions", t
            );
            model.deliver(t + 1, 0, &mut out);
            for (sender, rec) in out.iter().enumerate() {
                prop_assert_eq!(rec.receivers, expected.receivers[sender], "round {}: sender {}", t, sender);
                if rec.receivers != 0 {
                    prop_assert_eq!(rec.round as u64, t);
                    prop_assert_eq!(rec.payload, inputs[sender].payload);
                }
            }
        }
    }
}

/// The reference itself on a hand-worked case: N = 4, L = 2, levels 5 7 5 5.
#[test]
fn reference_breaks_ties_from_the_pointer() {
    let mut r = Reference {
        n: 4,
        slots: 2,
        pointer: 0,
    };
    // Pointer 0: agent 1 (level 7), then the first 5 from the pointer: agent 0.
    assert_eq!(r.round(&[5, 7, 5, 5], 0, 0).selected, 0b0011);
    // Pointer 2: agent 1, then agent 2.
    assert_eq!(r.round(&[5, 7, 5, 5], 0, 0).selected, 0b0110);
    // Pointer 0 again; agent 1 silenced ranks 0: agents 0 and 2.
    assert_eq!(r.round(&[5, 7, 5, 5], 0b0010, 0).selected, 0b0101);
    // Everyone cut: round-robin from pointer 2.
    let e = r.round(&[5, 7, 5, 5], 0b1111, 0);
    assert_eq!((e.selected, e.fallback), (0b1100, true));
}
