//! Statistics of the loss models beyond the marginal rate: i.i.d. losses are independent
//! from round to round, the two frame kinds have their own rates, and the
//! Gilbert–Elliott link has the burst length and stationary loss it is configured with.
//!
//! One link is watched through the per-round counters: N = 2 with agent 1 silenced (its
//! priority frame always lost), so `priority_lost − 1` is agent 0's loss in that round.
//! Seeds are fixed, so each bound is checked against one deterministic sample; the
//! bounds are 3σ of that sample's estimator.

use arbiter::NetworkModel;
use arbiter::RoundInput;
use protocol::config::{BurstConfig, Method, NetworkSettings};

const ROUNDS: u64 = 200_000;

fn settings(p_priority: f64, p_obs: f64, burst: Option<BurstConfig>) -> NetworkSettings {
    NetworkSettings {
        p_loss_priority: p_priority,
        p_loss_obs: p_obs,
        delay: 1,
        burst,
        silenced: 0,
        partitioned: 0,
    }
}

/// Agent 0's priority-frame loss in each of `ROUNDS` rounds.
fn agent0_losses(mut s: NetworkSettings, seed: u64) -> Vec<bool> {
    s.silenced = 0b10;
    let mut m = NetworkModel::new(2, 1, Method::Priority, 1, vec![(0, s)], seed);
    let inputs = [RoundInput::default(); 2];
    (0..ROUNDS)
        .map(|t| {
            let r = m.transmit(t, 0, &inputs);
            assert!(r.priority_lost >= 1, "the silenced agent's frame is lost");
            r.priority_lost == 2
        })
        .collect()
}

fn within(measured: f64, expected: f64, sigma: f64, what: &str) {
    assert!(
        (measured - expected).abs() < 3.0 * sigma,
        "{what}: measured {measured:.5}, expected {expected:.5} (3 sigma = {:.5})",
        3.0 * sigma
    );
}

#[test]
fn iid_losses_of_one_link_are_independent_round_to_round() {
    for (p, seed) in [(0.2, 11u64), (0.5, 12)] {
        let lost = agent0_losses(settings(p, 0.0, None), seed);
        let pairs = lost.len() - 1;
        let both = lost.windows(2).filter(|w| w[0] && w[1]).count() as f64 / pairs as f64;
        // Variance of the mean of overlapping products X_t X_{t+1} of i.i.d. Bernoulli(p):
        // each has variance p²(1 − p²), neighbours covary by p³ − p⁴.
        let var = (p * p * (1.0 - p * p) + 2.0 * (p.powi(3) - p.powi(4))) / pairs as f64;
        within(
            both,
            p * p,
            var.sqrt(),
            &format!("two losses in a row at p = {p}"),
        );
        // A loss does not make the next one likelier or rarer.
        let after_loss = lost.windows(2).filter(|w| w[0]).count();
        let conditional =
            lost.windows(2).filter(|w| w[0] && w[1]).count() as f64 / after_loss as f64;
        within(
            conditional,
            p,
            (p * (1.0 - p) / after_loss as f64).sqrt(),
            &format!("loss after a loss at p = {p}"),
        );
    }
}

#[test]
fn priority_and_observation_frames_have_their_own_rates() {
    let (p_prio, p_obs) = (0.1, 0.4);
    let mut m = NetworkModel::new(
        4,
        1,
        Method::Priority,
        2,
        vec![(0, settings(p_prio, p_obs, None))],
        21,
    );
    let inputs = [RoundInput::default(); 4];
    let (mut ps, mut pl, mut os, mut ol) = (0u64, 0u64, 0u64, 0u64);
    for t in 0..ROUNDS / 4 {
        let r = m.transmit(t, 0, &inputs);
        ps += r.priority_sent as u64;
        pl += r.priority_lost as u64;
        os += r.obs_sent as u64;
        ol += r.obs_lost as u64;
    }
    let rate = |lost: u64, sent: u64| lost as f64 / sent as f64;
    let sigma = |p: f64, sent: u64| (p * (1.0 - p) / sent as f64).sqrt();
    within(rate(pl, ps), p_prio, sigma(p_prio, ps), "priority loss");
    within(rate(ol, os), p_obs, sigma(p_obs, os), "observation loss");
}

#[test]
fn gilbert_elliott_bursts_last_one_over_p_exit_and_lose_the_stationary_share() {
    // Good state loses nothing and the bad state everything, so every run of losses is
    // one stay in the bad state: geometric with mean 1 / p_exit.
    for (p_enter, p_exit, seed) in [(0.05, 0.25, 31u64), (0.02, 0.5, 32)] {
        let burst = BurstConfig {
            p_enter,
            p_exit,
            loss_bad: 1.0,
        };
        let lost = agent0_losses(settings(0.0, 0.0, Some(burst)), seed);
        let mut runs = Vec::new();
        let mut current = 0u64;
        for &l in &lost {
            if l {
                current += 1;
            } else if current > 0 {
                runs.push(current);
                current = 0;
            }
        }
        let mean = runs.iter().sum::<u64>() as f64 / runs.len() as f64;
        let geometric_sd = ((1.0 - p_exit) / (p_exit * p_exit)).sqrt();
        within(
            mean,
            1.0 / p_exit,
            geometric_sd / (runs.len() as f64).sqrt(),
            &format!("mean burst length at p_exit = {p_exit}"),
        );
        // Stationary share of rounds in the bad state: p_enter / (p_enter + p_exit). The
        // rounds are correlated; the bound uses the Markov chain's variance factor
        // (1 + λ) / (1 − λ) with λ = 1 − p_enter − p_exit.
        let pi = p_enter / (p_enter + p_exit);
        let lambda = 1.0 - p_enter - p_exit;
        let var = pi * (1.0 - pi) * (1.0 + lambda) / (1.0 - lambda) / lost.len() as f64;
        let share = lost.iter().filter(|&&l| l).count() as f64 / lost.len() as f64;
        within(
            share,
            pi,
            var.sqrt(),
            &format!("stationary loss at p_exit = {p_exit}"),
        );
    }
}

#[test]
fn bursty_bad_state_loses_at_loss_bad_and_good_state_at_p_loss() {
    // Stationary loss with both states lossy: pi * loss_bad + (1 - pi) * p_loss.
    let burst = BurstConfig {
        p_enter: 0.1,
        p_exit: 0.3,
        loss_bad: 0.8,
    };
    let p_good = 0.05;
    let lost = agent0_losses(settings(p_good, 0.0, Some(burst)), 41);
    let pi = 0.1 / 0.4;
    let expected = pi * 0.8 + (1.0 - pi) * p_good;
    let share = lost.iter().filter(|&&l| l).count() as f64 / lost.len() as f64;
    // Generous: the chain's correlation inflates the variance by (1 + λ) / (1 − λ) ≈ 4.
    let sigma = (expected * (1.0 - expected) * 4.0 / lost.len() as f64).sqrt();
    within(
        share,
        expected,
        sigma,
        "stationary loss of a lossy good state",
    );
}
