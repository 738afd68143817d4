//! Property tests of the network model's invariants (the README's "Network model").

use arbiter::{NetworkModel, RoundInput};
use proptest::prelude::*;
use protocol::config::{Method, NetworkSettings};
use protocol::messages::DeliveryRecord;

fn settings(p: f64, delay: usize) -> NetworkSettings {
    NetworkSettings {
        p_loss_priority: p,
        p_loss_obs: p,
        delay,
        burst: None,
        silenced: 0,
        partitioned: 0,
    }
}

fn model(n: usize, slots: usize, method: Method, s: NetworkSettings, seed: u64) -> NetworkModel {
    NetworkModel::new(n, 1, method, slots, vec![(0, s)], seed)
}

fn inputs(levels: &[u8], tag: f32) -> Vec<RoundInput> {
    levels
        .iter()
        .enumerate()
        .map(|(i, &level)| RoundInput {
            level,
            payload: [tag, i as f32, 0.0, 0.0],
        })
        .collect()
}

/// (N, L) with 1 <= L < N <= 16.
fn n_and_slots() -> impl Strategy<Value = (usize, usize)> {
    (2usize..=16).prop_flat_map(|n| (Just(n), 1..n))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn never_more_than_l_senders(
        (n, slots) in n_and_slots(),
        p in 0.0f64..=1.0,
        seed in any::<u64>(),
        levels in proptest::collection::vec(0u8..8, 16 * 20),
        rr in any::<bool>(),
    ) {
        let method = if rr { Method::RoundRobin } else { Method::Priority };
        let mut m = model(n, slots, method, settings(p, 1), seed);
        for (t, round) in levels.chunks(16).enumerate() {
            let r = m.transmit(t as u64, 0, &inputs(&round[..n], 0.0));
            prop_assert!(r.selected.count_ones() as usize <= slots);
            prop_assert_eq!(r.selected.count_ones() as usize, slots, "every slot is used");
            prop_assert_eq!(r.obs_sent as usize, slots);
        }
    }

    #[test]
    fn delivery_is_exactly_d_steps_later(
        (n, slots) in n_and_slots(),
        delay in 1usize..=16,
        seed in any::<u64>(),
    ) {
        let mut m = model(n, slots, Method::Priority, settings(0.0, delay), seed);
        let mut out = vec![DeliveryRecord::default(); n];
        let levels: Vec<u8> = (0..n as u8).map(|i| i % 8).collect();
        let horizon = 3 * delay as u64 + 5;
        let mut sent_at = Vec::new();
        for t in 0..horizon {
            m.deliver(t, 0, &mut out);
            for (sender, rec) in out.iter().enumerate() {
                if rec.receivers != 0 {
                    // The payload's tag is the round it was sent in.
                    prop_assert_eq!(rec.payload[0] as u64 + delay as u64, t);
                    prop_assert_eq!(rec.round as u64 + delay as u64, t);
                    prop_assert_eq!(rec.payload[1] as usize, sender);
                }
            }
            let delivered = out.iter().filter(|r| r.receivers != 0).count();
            if t >= delay as u64 {
                prop_assert_eq!(delivered, slots, "at step {}", t);
            } else {
                prop_assert_eq!(delivered, 0);
            }
            let r = m.transmit(t, 0, &inputs(&levels, t as f32));
            sent_at.push(r.selected);
        }
    }

    #[test]
    fn all_priority_frames_lost_means_round_robin(
        (n, slots) in n_and_slots(),
        seed in any::<u64>(),
        levels in proptest::collection::vec(0u8..8, 16),
    ) {
        let mut s = settings(0.0, 1);
        s.p_loss_priority = 1.0;
        let mut m = model(n, slots, Method::Priority, s, seed);
        for t in 0..(2 * n as u64) {
            let r = m.transmit(t, 0, &inputs(&levels[..n], 0.0));
            prop_assert!(r.fallback);
            prop_assert_eq!(r.priority_lost as usize, n);
            let expected = (0..slots).fold(0u32, |acc, k| acc | 1 << ((t as usize * slots + k) % n));
            prop_assert_eq!(r.selected, expected);
        }
    }

    #[test]
    fn equal_priorities_give_everyone_a_slot_within_n_rounds(
        (n, slots) in n_and_slots(),
        level in 0u8..8,
        warmup in 0u64..20,
        seed in any::<u64>(),
    ) {
        let mut m = model(n, slots, Method::Priority, settings(0.0, 1), seed);
        let same = vec![level; n];
        for t in 0..warmup {
            m.transmit(t, 0, &inputs(&same, 0.0));
        }
        let mut served = 0u32;
        for t in warmup..warmup + n as u64 {
            served |= m.transmit(t, 0, &inputs(&same, 0.0)).selected;
        }
        prop_assert_eq!(served, (1u32 << n) - 1);
    }

    #[test]
    fn baseline_rotates_l1_slots(
        (n, slots) in n_and_slots(),
        seed in any::<u64>(),
    ) {
        let mut m = model(n, slots, Method::RoundRobin, settings(0.3, 1), seed);
        for t in 0..(3 * n as u64) {
            let r = m.transmit(t, 0, &inputs(&vec![7; n], 0.0));
            prop_assert_eq!(r.priority_sent, 0, "no priority exchange");
            let expected = (0..slots).fold(0u32, |acc, k| acc | 1 << ((t as usize * slots + k) % n));
            prop_assert_eq!(r.selected, expected);
        }
    }

    #[test]
    fn reset_clears_the_pipeline(
        (n, slots) in n_and_slots(),
        delay in 1usize..=16,
        seed in any::<u64>(),
    ) {
        let mut m = NetworkModel::new(n, 2, Method::Priority, slots, vec![(0, settings(0.0, delay))], seed);
        let levels = vec![3u8; n];
        for t in 0..delay as u64 {
            m.transmit(t, 0, &inputs(&levels, 0.0));
            m.transmit(t, 1, &inputs(&levels, 0.0));
        }
        prop_assert!(m.in_flight(0) > 0);
        m.reset(0);
        prop_assert_eq!(m.in_flight(0), 0);
        prop_assert!(m.in_flight(1) > 0, "other instances keep theirs");
        let mut out = vec![DeliveryRecord::default(); n];
        for t in delay as u64..2 * delay as u64 {
            m.deliver(t, 0, &mut out);
            prop_assert!(out.iter().all(|r| r.receivers == 0));
        }
    }
}

/// Measured loss of 10^5 frames of each kind lies within 3 sigma of p_loss.
#[test]
fn measured_loss_is_within_three_sigma() {
    for (p, seed) in [(0.2, 1u64), (0.05, 2), (0.5, 3)] {
        let n = 5;
        let mut m = model(n, 2, Method::Priority, settings(p, 1), seed);
        let (mut prio_sent, mut prio_lost, mut obs_sent, mut obs_lost) = (0u64, 0u64, 0u64, 0u64);
        let mut t = 0;
        while obs_sent < 100_000 {
            let r = m.transmit(t, 0, &inputs(&[1, 2, 3, 4, 5], 0.0));
            prio_sent += r.priority_sent as u64;
            prio_lost += r.priority_lost as u64;
            obs_sent += r.obs_sent as u64;
            obs_lost += r.obs_lost as u64;
            t += 1;
        }
        for (sent, lost) in [(prio_sent, prio_lost), (obs_sent, obs_lost)] {
            let rate = lost as f64 / sent as f64;
            let sigma = (p * (1.0 - p) / sent as f64).sqrt();
            assert!(
                (rate - p).abs() < 3.0 * sigma,
                "p = {p}: measured {rate} over {sent} frames, sigma {sigma}"
            );
        }
    }
}

/// Same seed, same inputs: same rounds.
#[test]
fn model_is_deterministic() {
    let run = || {
        let mut m = model(4, 1, Method::Priority, settings(0.2, 2), 9);
        (0..500)
            .map(|t| m.transmit(t, 0, &inputs(&[1, 1, 5, 0], 0.0)))
            .collect::<Vec<_>>()
    };
    assert_eq!(run(), run());
}

/// A silenced agent's frames never arrive, but it still hears the others.
#[test]
fn silenced_agent_still_receives() {
    let mut s = settings(0.0, 1);
    s.silenced = 0b10;
    let mut m = model(3, 1, Method::Priority, s, 4);
    let mut out = vec![DeliveryRecord::default(); 3];
    let mut heard = false;
    for t in 0..30 {
        let r = m.transmit(t, 0, &inputs(&[1, 7, 1], 0.0));
        assert_eq!(
            r.selected & 0b10,
            0,
            "its priority frame is lost, so it ranks 0"
        );
        m.deliver(t + 1, 0, &mut out);
        assert_eq!(out[1].receivers, 0);
        heard |= out.iter().any(|d| d.reached(1));
    }
    assert!(heard);
}
