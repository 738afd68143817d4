//! Checkpoints: one file per agent holding its networks, both Adam states, normaliser
//! statistics, random-stream state, counters and the rollout collected so far, plus an
//! opaque blob of the caller's own state, so a restored learner continues exactly as
//! the saved one would have. Written atomically (temp file, fsync, rename).
//!
//! Layout: `PDCKPT01` | u64 LE length of the postcard metadata | metadata | libtorch
//! tensor archive (`Tensor::save_multi_to_stream`).

use std::collections::HashMap;
use std::io::{Cursor, Write};
use std::path::Path;

use tch::Tensor;

use crate::buffer::Rollout;
use crate::carried::Progress;
use crate::ppo::{LearnError, Learner};

const MAGIC: &[u8; 8] = b"PDCKPT01";

#[derive(serde::Serialize, serde::Deserialize)]
struct Meta {
    progress: Progress,
    rollout: Rollout,
    input_dim: usize,
    action_dim: usize,
    n_envs: usize,
    extra: Vec<u8>,
}

fn err(path: &Path, message: impl ToString) -> LearnError {
    LearnError::Checkpoint {
        path: path.display().to_string(),
        message: message.to_string(),
    }
}

impl Learner {
    /// Writes a checkpoint to `path` atomically, with `extra` bytes of the caller's.
    pub fn save(&self, path: &Path, extra: &[u8]) -> Result<(), LearnError> {
        let meta = Meta {
            progress: self.progress.clone(),
            rollout: self.rollout.clone(),
            input_dim: self.shape.input_dim,
            action_dim: self.shape.action_dim(),
            n_envs: self.shape.n_envs,
            extra: extra.to_vec(),
        };
        let meta = postcard::to_allocvec(&meta).map_err(|e| err(path, e))?;
        let mut named: Vec<(String, Tensor)> = Vec::new();
        for (prefix, vs) in [
            ("actor_vs", &self.net.actor_vs),
            ("critic_vs", &self.net.critic_vs),
        ] {
            for (name, t) in vs.variables() {
                // A copy: each parameter is a view into its optimiser's flat buffer.
                named.push((format!("{prefix}/{name}"), t.detach().copy()));
            }
        }
        if self.net.recurrent() {
            for (name, v) in self.memory.parts() {
                named.push((format!("memory/{name}"), Tensor::from_slice(v)));
            }
        }
        if let Some(vn) = &self.value_norm {
            named.push(("value_norm/stats".to_string(), vn.stats.detach().copy()));
        }
        if !self.rollout.log_probs_dims.is_empty() {
            let dims = Tensor::from_slice(&self.rollout.log_probs_dims);
            named.push(("rollout/log_probs_dims".to_string(), dims));
        }
        named.extend(self.adam_actor.state("adam_actor"));
        named.extend(self.adam_critic.state("adam_critic"));
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let mut tensors = Vec::new();
        Tensor::save_multi_to_stream(&named, &mut tensors).map_err(|e| err(path, e))?;
        let mut bytes = Vec::with_capacity(16 + meta.len() + tensors.len());
        bytes
            .write_all(MAGIC)
            .and_then(|_| bytes.write_all(&(meta.len() as u64).to_le_bytes()))
            .map_err(|e| err(path, e))?;
        bytes.extend_from_slice(&meta);
        bytes.extend_from_slice(&tensors);
        // Under its final name a checkpoint is complete.
        Ok(protocol::runtime::atomic_write(path, &bytes)?)
    }

    /// Restores a checkpoint written by [`Learner::save`] into this learner (built with
    /// the same config and shape). Returns the caller's extra bytes.
    pub fn load(&mut self, path: &Path) -> Result<Vec<u8>, LearnError> {
        let (meta, tensors) = self.read_checkpoint(path)?;
        self.load_networks(path, &tensors)?;
        self.adam_actor
            .load_state("adam_actor", &tensors)
            .map_err(|m| err(path, m))?;
        self.adam_critic
            .load_state("adam_critic", &tensors)
            .map_err(|m| err(path, m))?;
        if let Some(vn) = &mut self.value_norm {
            let saved = tensors.get("value_norm/stats").ok_or_else(|| {
                err(
                    path,
                    "lacks value_norm/stats (made without learn.value_norm?)",
                )
            })?;
            tch::no_grad(|| vn.stats.copy_(saved));
        }
        self.adam_actor.step = meta.progress.adam_steps.0;
        self.adam_critic.step = meta.progress.adam_steps.1;
        if self.net.recurrent() {
            self.load_memory(path, &tensors)?;
        }
        let mut rollout = meta.rollout;
        if !self.rollout.log_probs_dims.is_empty() {
            let saved = tensors.get("rollout/log_probs_dims").ok_or_else(|| {
                err(
                    path,
                    "lacks rollout/log_probs_dims (made with another learn.priority_ratio?)",
                )
            })?;
            rollout.log_probs_dims = Vec::try_from(saved.to_device(tch::Device::Cpu))
                .map_err(|e| err(path, format!("rollout/log_probs_dims: {e}")))?;
        }
        self.progress = meta.progress;
        self.rollout = rollout;
        Ok(meta.extra)
    }

    /// A checkpoint's metadata and tensors, after the checks that it is one of this
    /// project's, whole, and made for this learner's shape.
    fn read_checkpoint(&self, path: &Path) -> Result<(Meta, HashMap<String, Tensor>), LearnError> {
        let bytes = std::fs::read(path).map_err(|e| err(path, e))?;
        if bytes.len() < 16 || &bytes[..8] != MAGIC {
            return Err(err(path, "not a checkpoint of this project (bad magic)"));
        }
        let meta_len = u64::from_le_bytes(bytes[8..16].try_into().expect("8 bytes")) as usize;
        let meta_end = 16usize
            .checked_add(meta_len)
            .filter(|&end| end <= bytes.len())
            .ok_or_else(|| err(path, "truncated"))?;
        let meta: Meta = postcard::from_bytes(&bytes[16..meta_end]).map_err(|e| err(path, e))?;
        if (meta.input_dim, meta.action_dim, meta.n_envs)
            != (
                self.shape.input_dim,
                self.shape.action_dim(),
                self.shape.n_envs,
            )
        {
            return Err(err(
                path,
                format!(
                    "made for input {} / actions {} / {} instances, this run has {} / {} / {}",
                    meta.input_dim,
                    meta.action_dim,
                    meta.n_envs,
                    self.shape.input_dim,
                    self.shape.action_dim(),
                    self.shape.n_envs
                ),
            ));
        }
        let tensors: HashMap<String, Tensor> = Tensor::load_multi_from_stream_with_device(
            Cursor::new(&bytes[meta_end..]),
            self.device,
        )
        .map_err(|e| err(path, e))?
        .into_iter()
        .collect();
        Ok((meta, tensors))
    }

    /// Copies the saved actor and critic into this learner's, refusing another
    /// architecture (a variable either side lacks, or of another shape).
    fn load_networks(
        &mut self,
        path: &Path,
        tensors: &HashMap<String, Tensor>,
    ) -> Result<(), LearnError> {
        // A saved network variable this learner lacks means another architecture (the
        // loop below catches the opposite).
        let mine: Vec<String> = [
            ("actor_vs", &self.net.actor_vs),
            ("critic_vs", &self.net.critic_vs),
        ]
        .iter()
        .flat_map(|(prefix, vs)| {
            vs.variables()
                .into_keys()
                .map(move |n| format!("{prefix}/{n}"))
        })
        .collect();
        if let Some(extra) = tensors
            .keys()
            .filter(|k| k.starts_with("actor_vs/") || k.starts_with("critic_vs/"))
            .find(|k| !mine.contains(k))
        {
            return Err(err(
                path,
                format!("holds {extra}, which this learner lacks (another learn.recurrent, learn.input_layer_norm, learn.hidden_layer_norm, learn.log_std_head or learn.layers?)"),
            ));
        }
        tch::no_grad(|| -> Result<(), LearnError> {
            for (prefix, vs) in [
                ("actor_vs", &self.net.actor_vs),
                ("critic_vs", &self.net.critic_vs),
            ] {
                for (name, mut t) in vs.variables() {
                    let key = format!("{prefix}/{name}");
                    let saved = tensors
                        .get(&key)
                        .ok_or_else(|| err(path, format!("lacks {key}")))?;
                    if saved.size() != t.size() {
                        return Err(err(
                            path,
                            format!(
                                "{key} has shape {:?}, this learner's {:?} (another learn.hidden or learn.layers?)",
                                saved.size(),
                                t.size()
                            ),
                        ));
                    }
                    t.copy_(saved);
                }
            }
            Ok(())
        })
    }

    /// Restores a recurrent learner's GRU states (current and rollout).
    fn load_memory(
        &mut self,
        path: &Path,
        tensors: &HashMap<String, Tensor>,
    ) -> Result<(), LearnError> {
        let mut memory = self.memory.clone();
        for (name, v) in memory.parts_mut() {
            let key = format!("memory/{name}");
            let saved = tensors
                .get(&key)
                .ok_or_else(|| err(path, format!("lacks {key}")))?;
            let saved: Vec<f32> = Vec::try_from(saved.to_device(tch::Device::Cpu))
                .map_err(|e| err(path, format!("{key}: {e}")))?;
            if saved.len() != v.len() {
                return Err(err(
                    path,
                    format!(
                        "{key} holds {} values, this learner {}",
                        saved.len(),
                        v.len()
                    ),
                ));
            }
            *v = saved;
        }
        self.memory = memory;
        Ok(())
    }
}
