//! The rollout laid out for the update's minibatches: single steps, or whole sequences
//! of a recurrent learner replayed from their stored start states.

use protocol::config::SequenceLayout;
use tch::{Device, Kind, Tensor};

use crate::buffer::Rollout;
use crate::carried::Memory;
use crate::nets::{ActorCritic, Gaussian};

/// A rollout laid out for minibatches. Every per-sample quantity is in one tensor of
/// rows `[inputs | actions | log-prob | value | advantage | return | per-dimension
/// log-probs (where the rollout keeps them)]`, so that a
/// minibatch is one gather (the update is bound by per-call overhead, not arithmetic).
/// A feed-forward learner draws single steps; a recurrent one draws whole sequences of
/// `seq_len` steps of one instance, which it replays from their stored start states.
pub(crate) struct Batches {
    /// `[L, U, k]`: step l of unit u (L = 1 and U = T·E for single steps; else U = T/L·E
    /// sequences, sequence s·E + e holding steps s·L.. of instance e).
    rows: Tensor,
    /// `[L, U]`: 0 where an episode starts at that step (the state is reset there).
    keep: Tensor,
    /// `[U, H]`: each sequence's first step's states, actor and critic.
    h_actor: Tensor,
    h_critic: Tensor,
    /// `learn.sequence_layout = "interleaved"`: a minibatch's sequences are read as the
    /// paper's code reads them ([`SequenceLayout::Interleaved`]).
    interleaved: bool,
    input_dim: i64,
}

impl Batches {
    pub(crate) fn new(
        r: &Rollout,
        memory: &Memory,
        advantages: &[f32],
        returns: &[f32],
        state_dim: usize,
        seq_len: usize,
        dev: Device,
    ) -> Self {
        let (e, t) = (r.n_envs as i64, r.len as i64);
        let (n, d, a) = (t * e, r.input_dim as i64, r.action_dim as i64);
        let column = |v: &[f32]| Tensor::from_slice(&v[..n as usize]).view([n, 1]);
        let mut columns = vec![
            Tensor::from_slice(&r.inputs[..(n * d) as usize]).view([n, d]),
            Tensor::from_slice(&r.actions[..(n * a) as usize]).view([n, a]),
            column(&r.log_probs),
            column(&r.values),
            column(advantages),
            column(returns),
        ];
        if !r.log_probs_dims.is_empty() {
            columns.push(Tensor::from_slice(&r.log_probs_dims[..(n * a) as usize]).view([n, a]));
        }
        let rows = Tensor::cat(&columns, 1);
        let l = seq_len as i64;
        let s = t / l;
        // Row t·E + e → [S, L, E, k] → [L, S, E, k] → [L, S·E, k].
        let to_units = |x: Tensor, k: i64| -> Tensor {
            x.view([s, l, e, k])
                .permute([1, 0, 2, 3])
                .reshape([l, s * e, k])
        };
        let width = rows.size()[1];
        let rows = to_units(rows, width).to_device(dev);
        // An episode starts at step t of instance e when step t − 1 ended one.
        let keep: Vec<f32> = (0..n as usize)
            .map(|i| match i.checked_sub(e as usize) {
                Some(prev) if r.dones[prev] => 0.0,
                _ => 1.0,
            })
            .collect();
        let keep = to_units(Tensor::from_slice(&keep).view([n, 1]), 1)
            .squeeze_dim(-1)
            .to_device(dev);
        let h = state_dim as i64;
        let starts = |states: &[f32]| -> Tensor {
            if h == 0 {
                return Tensor::zeros([s * e, 0], (Kind::Float, dev));
            }
            to_units(
                Tensor::from_slice(&states[..(n * h) as usize]).view([n, h]),
                h,
            )
            .get(0)
            .to_device(dev)
        };
        Self {
            h_actor: starts(&memory.rollout_actor),
            h_critic: starts(&memory.rollout_critic),
            rows,
            keep,
            interleaved: false,
            input_dim: d,
        }
    }

    pub(crate) fn laid_out(self, layout: SequenceLayout) -> Self {
        Self {
            interleaved: layout == SequenceLayout::Interleaved && self.rows.size()[0] > 1,
            ..self
        }
    }

    /// How many units (steps or sequences) there are to draw.
    pub(crate) fn units(&self) -> usize {
        self.rows.size()[1] as usize
    }

    /// The rows, policy and values of the units `idx`, each step-major
    /// (`[L·|idx|, ..]`), from the networks as they are now.
    pub(crate) fn forward(&self, net: &ActorCritic, idx: &Tensor) -> (Tensor, Gaussian, Tensor) {
        let mut rows = self.rows.index_select(1, idx);
        let (l, u, k) = (rows.size()[0], rows.size()[1], rows.size()[2]);
        let d = self.input_dim;
        let mut keep = self.keep.index_select(1, idx);
        let mut h_actor = self.h_actor.index_select(0, idx);
        let mut h_critic = self.h_critic.index_select(0, idx);
        if self.interleaved {
            // The chunks end to end, read step-major; the state each replay starts
            // from is reset where its first sample starts an episode (the code's
            // `hxs * masks[0]`).
            rows = rows.permute([1, 0, 2]).reshape([l, u, k]);
            keep = keep.permute([1, 0]).reshape([l, u]);
            let first = keep.get(0).unsqueeze(-1);
            h_actor *= &first;
            h_critic *= first;
        }
        let inputs = rows.narrow(2, 0, d);
        let policy = net.policy_sequences(&inputs, &h_actor, &keep);
        let values = net.value_sequences(&inputs, &h_critic, &keep);
        (rows.view([l * u, k]), policy, values)
    }
}
