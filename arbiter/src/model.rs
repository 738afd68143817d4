//! The network model: a deterministic state machine over seeded randomness. One call of
//! [`NetworkModel::transmit`] is one many-to-all round of one instance; one call of
//! [`NetworkModel::deliver`] hands out what arrives at a step. No allocation after
//! construction.
//!
//! Per round (priority method):
//! 1. each agent's priority frame is lost with `p_loss_priority` (or its link's bursty
//!    rate, or always if the agent is silenced or partitioned); a lost frame ranks as 0;
//! 2. if no priority frame arrived at all, the `L` slots go round-robin; otherwise the
//!    `L` highest received levels win, ties broken by a rotating pointer;
//! 3. each winner's observation frame is lost with `p_loss_obs` (likewise); a lost
//!    frame reaches nobody; a partitioned agent neither reaches nor hears anyone;
//! 4. what arrived is queued for delivery `d` steps later; when a fault window shortens
//!    `d`, a sender's newer frame due at the same step as an older one replaces it
//!    (counted as superseded).
//!
//! The round-robin baseline skips 1–2: `L1` slots rotate over the agents.

use protocol::config::{Method, NetworkSettings};
use protocol::limits::{MAX_AGENTS, MAX_DELAY, PAYLOAD_DIM};
use protocol::messages::DeliveryRecord;
use protocol::radio::{self, ObservationFrame, OBSERVATION_FRAME_BYTES, PRIORITY_BITS};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// What one agent hands the radio in one round of one instance.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RoundInput {
    /// 3-bit priority level, `0..=7`.
    pub level: u8,
    /// Absolute x, y, vx, vy, broadcast if the agent gets a slot.
    pub payload: [f32; PAYLOAD_DIM],
}

/// What happened on air in one round of one instance.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RoundReport {
    /// Bit i: agent i got a slot.
    pub selected: u32,
    /// Slots went round-robin because no priority frame arrived (priority method only).
    pub fallback: bool,
    pub priority_sent: u32,
    pub priority_lost: u32,
    pub obs_sent: u32,
    pub obs_lost: u32,
    /// Frames of earlier rounds this round's frames replaced before they arrived: a
    /// fault window that shortens the delay can make two rounds of one sender due at the
    /// same step, and then only the newer arrives (a receiver keeps only the latest
    /// state of each sender anyway); the older counts here, not as delivered.
    pub obs_superseded: u32,
    /// Observation frames queued for their receivers, summed over receivers.
    pub receptions: u32,
    /// Bits on air: the priority aggregate (3 per agent) plus every encoded
    /// observation frame sent.
    pub bits: u64,
}

/// Per-instance state: the rotating pointer, the delivery pipeline, link states.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Instance {
    /// First agent in the rotation: tie-break order and round-robin start.
    pointer: usize,
    /// `pipeline[s % MAX_DELAY][sender]`: what is due at step `s`.
    pipeline: [[DeliveryRecord; MAX_AGENTS]; MAX_DELAY],
    /// Gilbert–Elliott state of each sender's link: true = bad (bursty loss).
    link_bad: [bool; MAX_AGENTS],
}

impl Instance {
    fn new() -> Self {
        Self {
            pointer: 0,
            pipeline: [[DeliveryRecord::default(); MAX_AGENTS]; MAX_DELAY],
            link_bad: [false; MAX_AGENTS],
        }
    }
}

/// A checkpoint's bytes that are not a network state of this configuration (what is
/// wrong with them).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UndecodableState(pub String);

/// The network of all E instances of a deployment.
#[derive(Debug, Clone)]
pub struct NetworkModel {
    n_agents: usize,
    method: Method,
    slots: usize,
    schedule: Vec<(u64, NetworkSettings)>,
    rng: ChaCha8Rng,
    instances: Vec<Instance>,
}

/// Which kind of frame a loss draw is for.
#[derive(Clone, Copy)]
enum FrameKind {
    Priority,
    Observation,
}

impl NetworkModel {
    /// A network for `n_envs` instances of `n_agents` agents. `schedule` is
    /// `(from_step, settings)` sorted by step, starting at 0 (see
    /// `protocol::Config::network_schedule`).
    pub fn new(
        n_agents: usize,
        n_envs: usize,
        method: Method,
        slots: usize,
        schedule: Vec<(u64, NetworkSettings)>,
        seed: u64,
    ) -> Self {
        assert!(
            (2..=MAX_AGENTS).contains(&n_agents),
            "n_agents {n_agents} out of range"
        );
        assert!(
            (1..n_agents).contains(&slots),
            "slots must be in 1..n_agents"
        );
        assert!(
            schedule.first().map(|s| s.0) == Some(0),
            "schedule must start at step 0"
        );
        assert!(schedule
            .iter()
            .all(|(_, s)| (1..=MAX_DELAY).contains(&s.delay)));
        Self {
            n_agents,
            method,
            slots,
            schedule,
            rng: ChaCha8Rng::seed_from_u64(seed),
            instances: vec![Instance::new(); n_envs],
        }
    }

    /// The mutable state (random stream, per-instance pointers, pipelines and link
    /// states), for checkpoints.
    pub fn snapshot(&self) -> Vec<u8> {
        postcard::to_allocvec(&(&self.rng, &self.instances)).expect("model state serialises")
    }

    /// Restores a state taken by [`NetworkModel::snapshot`] of the same configuration.
    pub fn restore(&mut self, bytes: &[u8]) -> Result<(), UndecodableState> {
        let (rng, instances): (ChaCha8Rng, Vec<Instance>) = postcard::from_bytes(bytes)
            .map_err(|e| UndecodableState(format!("network state: {e}")))?;
        if instances.len() != self.instances.len() {
            return Err(UndecodableState(format!(
                "network state has {} instances, this run {}",
                instances.len(),
                self.instances.len()
            )));
        }
        self.rng = rng;
        self.instances = instances;
        Ok(())
    }

    /// The settings in force at `step`.
    pub fn settings_at(&self, step: u64) -> &NetworkSettings {
        let i = self.schedule.partition_point(|(from, _)| *from <= step);
        &self.schedule[i - 1].1
    }

    /// Bits of one full-communication round: every agent broadcasts its frame.
    pub fn full_communication_bits(&self) -> u64 {
        (self.n_agents * OBSERVATION_FRAME_BYTES * 8) as u64
    }

    /// Runs round `step` of instance `env` with each agent's input (`inputs.len() == N`).
    pub fn transmit(&mut self, step: u64, env: usize, inputs: &[RoundInput]) -> RoundReport {
        assert_eq!(inputs.len(), self.n_agents);
        let n = self.n_agents;
        let settings = *self.settings_at(step);
        let mut report = RoundReport::default();
        self.step_links(env, &settings);

        let selected = match self.method {
            Method::RoundRobin => self.rotate(env, self.slots),
            Method::Priority => {
                report.priority_sent = n as u32;
                report.bits += (n * PRIORITY_BITS) as u64;
                let mut received = [0u8; MAX_AGENTS];
                let mut any = false;
                for (i, input) in inputs.iter().enumerate() {
                    if self.lost(env, i, FrameKind::Priority, &settings) {
                        report.priority_lost += 1;
                    } else {
                        received[i] = input.level;
                        any = true;
                    }
                }
                if any {
                    self.top_l(env, &received[..n])
                } else {
                    report.fallback = true;
                    self.rotate(env, self.slots)
                }
            }
        };
        report.selected = selected;

        let all = (1u32 << n) - 1;
        let hearing = all & !settings.partitioned;
        let due = ((step + settings.delay as u64) % MAX_DELAY as u64) as usize;
        let mut buf = [0u8; 32];
        for sender in (0..n).filter(|&s| selected & (1 << s) != 0) {
            let frame = ObservationFrame {
                sender: sender as u8,
                state: inputs[sender].payload,
            };
            let encoded =
                radio::encode(&frame, &mut buf).expect("an observation frame fits 32 bytes");
            report.bits += 8 * encoded.len() as u64;
            report.obs_sent += 1;
            if self.lost(env, sender, FrameKind::Observation, &settings) {
                report.obs_lost += 1;
                continue;
            }
            let receivers = hearing & !(1 << sender);
            report.receptions += receivers.count_ones();
            let queued = &mut self.instances[env].pipeline[due][sender];
            if queued.receivers != 0 {
                report.obs_superseded += 1;
            }
            *queued = DeliveryRecord {
                payload: inputs[sender].payload,
                receivers,
                round: step as u32,
            };
        }
        report
    }

    /// Writes what arrives at `step` in instance `env` into `out` (`out.len() == N`, one
    /// record per sender; `receivers == 0` where nothing came) and clears it.
    pub fn deliver(&mut self, step: u64, env: usize, out: &mut [DeliveryRecord]) {
        assert_eq!(out.len(), self.n_agents);
        let slot = &mut self.instances[env].pipeline[(step % MAX_DELAY as u64) as usize];
        out.copy_from_slice(&slot[..self.n_agents]);
        slot.fill(DeliveryRecord::default());
    }

    /// The episode of instance `env` ended: nothing in flight may reach the next one.
    pub fn reset(&mut self, env: usize) {
        for slot in self.instances[env].pipeline.iter_mut() {
            slot.fill(DeliveryRecord::default());
        }
    }

    /// Frames in flight for instance `env` (for tests and diagnostics).
    pub fn in_flight(&self, env: usize) -> usize {
        self.instances[env]
            .pipeline
            .iter()
            .flatten()
            .filter(|r| r.receivers != 0)
            .count()
    }

    /// `count` agents from the pointer on; the pointer moves past them.
    fn rotate(&mut self, env: usize, count: usize) -> u32 {
        let n = self.n_agents;
        let inst = &mut self.instances[env];
        let mut mask = 0;
        for k in 0..count {
            mask |= 1 << ((inst.pointer + k) % n);
        }
        inst.pointer = (inst.pointer + count) % n;
        mask
    }

    /// The `L` highest levels; equal levels ordered from the pointer on.
    fn top_l(&mut self, env: usize, levels: &[u8]) -> u32 {
        let n = self.n_agents;
        let inst = &mut self.instances[env];
        let mut order = [0usize; MAX_AGENTS];
        for (k, o) in order.iter_mut().take(n).enumerate() {
            *o = (inst.pointer + k) % n;
        }
        // Stable sort keeps the rotation order among equal levels.
        order[..n].sort_by_key(|&i| std::cmp::Reverse(levels[i]));
        inst.pointer = (inst.pointer + self.slots) % n;
        order[..self.slots].iter().fold(0, |m, &i| m | (1 << i))
    }

    /// Advances every sender's Gilbert–Elliott link one round.
    fn step_links(&mut self, env: usize, settings: &NetworkSettings) {
        let inst = &mut self.instances[env];
        match settings.burst {
            None => inst.link_bad = [false; MAX_AGENTS],
            Some(b) => {
                for bad in inst.link_bad.iter_mut().take(self.n_agents) {
                    let u: f64 = self.rng.random();
                    *bad = if *bad { u >= b.p_exit } else { u < b.p_enter };
                }
            }
        }
    }

    /// Draws whether one frame of `sender` is lost.
    fn lost(
        &mut self,
        env: usize,
        sender: usize,
        kind: FrameKind,
        settings: &NetworkSettings,
    ) -> bool {
        let bit = 1u32 << sender;
        // The draw is made in every case, so that faults do not shift the random stream
        // of the other links.
        let u: f64 = self.rng.random();
        if settings.silenced & bit != 0 || settings.partitioned & bit != 0 {
            return true;
        }
        let p = match (self.instances[env].link_bad[sender], settings.burst) {
            (true, Some(b)) => b.loss_bad,
            _ => match kind {
                FrameKind::Priority => settings.p_loss_priority,
                FrameKind::Observation => settings.p_loss_obs,
            },
        };
        u < p
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::config::BurstConfig;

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

    fn inputs(levels: &[u8]) -> Vec<RoundInput> {
        levels
            .iter()
            .enumerate()
            .map(|(i, &level)| RoundInput {
                level,
                payload: [i as f32, 0.0, 0.0, 0.0],
            })
            .collect()
    }

    #[test]
    fn highest_priorities_win_without_loss() {
        let mut m = NetworkModel::new(4, 1, Method::Priority, 2, vec![(0, settings(0.0, 1))], 1);
        let r = m.transmit(0, 0, &inputs(&[1, 7, 3, 6]));
        assert_eq!(r.selected, 0b1010);
        assert_eq!((r.priority_sent, r.obs_sent, r.receptions), (4, 2, 6));
        assert_eq!(r.bits, 4 * 3 + 2 * 17 * 8);
        let mut out = vec![DeliveryRecord::default(); 4];
        m.deliver(0, 0, &mut out);
        assert!(
            out.iter().all(|r| r.receivers == 0),
            "nothing arrives in the same step"
        );
        m.deliver(1, 0, &mut out);
        assert_eq!(out[1].receivers, 0b1101);
        assert_eq!(out[3].receivers, 0b0111);
        assert_eq!(out[1].payload[0], 1.0);
        assert_eq!(out[0].receivers, 0);
    }

    #[test]
    fn partitioned_agent_neither_reaches_nor_hears() {
        let mut s = settings(0.0, 1);
        s.partitioned = 0b001;
        let mut m = NetworkModel::new(3, 1, Method::RoundRobin, 2, vec![(0, s)], 1);
        let mut out = vec![DeliveryRecord::default(); 3];
        for t in 0..30 {
            let r = m.transmit(t, 0, &inputs(&[0, 0, 0]));
            m.deliver(t + 1, 0, &mut out);
            assert!(out.iter().all(|d| !d.reached(0)), "agent 0 hears nothing");
            assert_eq!(out[0].receivers, 0, "agent 0 reaches nobody");
            if r.selected & 0b110 == 0b110 {
                assert_eq!(out[1].receivers, 0b100);
            }
        }
    }

    #[test]
    fn snapshot_restore_continues_identically() {
        let s = settings(0.3, 2);
        let mut a = NetworkModel::new(4, 2, Method::Priority, 1, vec![(0, s)], 8);
        for t in 0..50 {
            a.transmit(t, t as usize % 2, &inputs(&[1, 2, 2, 0]));
        }
        let mut b = NetworkModel::new(4, 2, Method::Priority, 1, vec![(0, s)], 0);
        b.restore(&a.snapshot()).unwrap();
        for t in 50..300 {
            assert_eq!(
                a.transmit(t, 1, &inputs(&[3, 3, 1, 0])),
                b.transmit(t, 1, &inputs(&[3, 3, 1, 0]))
            );
        }
    }

    #[test]
    fn snapshot_with_frames_in_flight_delivers_identically() {
        // Delay 3: at the snapshot three rounds are in flight; the restored model must
        // hand them out at the same steps, then go on identically.
        let s = settings(0.2, 3);
        let mut a = NetworkModel::new(4, 1, Method::Priority, 2, vec![(0, s)], 5);
        let mut out_a = vec![DeliveryRecord::default(); 4];
        for t in 0..40 {
            a.deliver(t, 0, &mut out_a);
            a.transmit(t, 0, &inputs(&[1, 5, 5, 2]));
        }
        assert!(a.in_flight(0) > 0);
        let mut b = NetworkModel::new(4, 1, Method::Priority, 2, vec![(0, s)], 0);
        b.restore(&a.snapshot()).unwrap();
        let mut out_b = vec![DeliveryRecord::default(); 4];
        for t in 40..200 {
            a.deliver(t, 0, &mut out_a);
            b.deliver(t, 0, &mut out_b);
            assert_eq!(out_a, out_b, "step {t}");
            let levels = [(t % 8) as u8, 3, 7 - (t % 8) as u8, 1];
            assert_eq!(
                a.transmit(t, 0, &inputs(&levels)),
                b.transmit(t, 0, &inputs(&levels))
            );
        }
    }

    #[test]
    fn a_shorter_delay_supersedes_the_older_frame_due_at_the_same_step() {
        // Round-robin, N = 2, L = 1: agent 1 sends in odd rounds. Delay 3 until step 5,
        // then 1: round 3 (due 6) and round 5 (due 6) are both agent 1's.
        let schedule = vec![(0, settings(0.0, 3)), (5, settings(0.0, 1))];
        let mut m = NetworkModel::new(2, 1, Method::RoundRobin, 1, schedule, 1);
        let mut out = vec![DeliveryRecord::default(); 2];
        let mut superseded = Vec::new();
        let mut arrived = Vec::new();
        for t in 0..12 {
            m.deliver(t, 0, &mut out);
            for (sender, rec) in out.iter().enumerate() {
                if rec.receivers != 0 {
                    arrived.push((t, sender, rec.round));
                }
            }
            let mut levels = inputs(&[0, 0]);
            levels[1].payload[0] = t as f32;
            let r = m.transmit(t, 0, &levels);
            superseded.push(r.obs_superseded);
        }
        // Round 4 (agent 0, due 7) meets round 6 (agent 0, due 7) likewise.
        assert_eq!(superseded, [0, 0, 0, 0, 0, 1, 1, 0, 0, 0, 0, 0]);
        // What arrives at 6 from agent 1 is round 5's frame; round 3's never arrives.
        assert!(arrived.contains(&(6, 1, 5)));
        assert!(!arrived
            .iter()
            .any(|&(_, _, round)| round == 3 || round == 4));
        // Every step from 3 on delivers exactly one frame.
        for t in 3..12 {
            assert_eq!(arrived.iter().filter(|a| a.0 == t).count(), 1, "step {t}");
        }
    }

    #[test]
    fn burst_raises_loss() {
        let mut s = settings(0.0, 1);
        s.burst = Some(BurstConfig {
            p_enter: 0.1,
            p_exit: 0.1,
            loss_bad: 1.0,
        });
        let mut m = NetworkModel::new(3, 1, Method::Priority, 1, vec![(0, s)], 3);
        let lost: u32 = (0..10_000)
            .map(|t| m.transmit(t, 0, &inputs(&[1, 2, 3])).priority_lost)
            .sum();
        let rate = lost as f64 / 30_000.0;
        // Stationary share of the bad state: p_enter / (p_enter + p_exit) = 0.5.
        assert!((rate - 0.5).abs() < 0.05, "{rate}");
    }
}
