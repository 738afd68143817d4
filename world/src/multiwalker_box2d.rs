//! Multiwalker on PettingZoo's own Box2D (`physics = "box2d"`): the reference the rapier
//! port ([`crate::multiwalker`]) was built from, behind the same [`Environment`] trait,
//! so that the same agents learn on either physics and the two can be told apart.
//!
//! Each instance drives one Python process (`box2d_server.py`, embedded in the binary)
//! running `pettingzoo.sisl.multiwalker`'s `MultiWalkerEnv` on pybox2d, over its stdin
//! and stdout, one request and one reply per reset or step. The settings are the
//! paper's variant as the port has them: terminate on fall, shared reward, −10 / −100,
//! `forward_reward` from the config, no sensor noise, the 17 observation values of
//! [`crate::multiwalker`] (lidar and neighbour entries removed). The world's time limit
//! ends episodes, as for the port.
//!
//! Snapshots hold the episode's seed and its actions so far; restoring replays them in a
//! fresh episode (Box2D is deterministic for one binary), so checkpoints resume exactly.
//!
//! The interpreter is `PDC_BOX2D_PYTHON` (default `python3`); it needs PettingZoo 1.25
//! and Box2D 2.3.10, which `launch/setup-box2d.sh` installs into `.venv-box2d`.

use std::io::{BufReader, BufWriter, Read, Write};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};

use rand::RngCore;
use rand_chacha::ChaCha8Rng;

use crate::env::{Dims, EnvError, Environment, EpisodeFacts};
use crate::multiwalker::Multiwalker;

/// The server's source, run with `python -c`.
const SERVER: &str = include_str!("box2d_server.py");
/// The interpreter, unless `PDC_BOX2D_PYTHON` names another.
const DEFAULT_PYTHON: &str = "python3";

const OBS: usize = Multiwalker::DIMS.obs;
const CONTROL: usize = Multiwalker::DIMS.control;

/// The interpreter the servers run on.
pub fn python() -> String {
    std::env::var("PDC_BOX2D_PYTHON").unwrap_or_else(|_| DEFAULT_PYTHON.to_string())
}

/// One reply: the state after a reset or a step.
#[derive(Debug, Clone, Default, PartialEq)]
struct Reply {
    reward: f32,
    ended: bool,
    obs: Vec<f32>,
    payloads: Vec<[f32; 4]>,
    displacement: f32,
    fallen: u32,
    package_x: f32,
    hull_x: Vec<f32>,
}

/// What a snapshot holds: enough to replay the current episode.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
struct Episode {
    seed: u64,
    /// N × 4 controls per step taken since the reset.
    actions: Vec<f32>,
}

/// The Python process of one instance.
struct Server {
    python: String,
    child: Child,
    to: BufWriter<ChildStdin>,
    from: BufReader<ChildStdout>,
}

impl Server {
    fn start(python: &str, n: usize, forward_reward: f32) -> Result<Self, String> {
        let mut child = Command::new(python)
            .args(["-c", SERVER, &n.to_string(), &forward_reward.to_string()])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .map_err(|e| {
                format!("cannot start {python} (PDC_BOX2D_PYTHON): {e}; run launch/setup-box2d.sh and point PDC_BOX2D_PYTHON at its python")
            })?;
        let mut server = Self {
            python: python.to_string(),
            to: BufWriter::new(child.stdin.take().expect("piped")),
            from: BufReader::new(child.stdout.take().expect("piped")),
            child,
        };
        server.status()?;
        let obs = server.u32()?;
        if obs as usize != OBS {
            return Err(format!(
                "the Box2D server has {obs} observation values, this world {OBS}"
            ));
        }
        Ok(server)
    }

    /// Reads a reply's status byte: Ok, or the message of a server that failed.
    fn status(&mut self) -> Result<(), String> {
        let mut head = [0u8; 1];
        self.read(&mut head)?;
        if head[0] == 0 {
            return Ok(());
        }
        let len = self.u32()? as usize;
        let mut msg = vec![0u8; len];
        self.read(&mut msg)?;
        Err(format!(
            "Box2D server: {}",
            String::from_utf8_lossy(&msg).trim()
        ))
    }

    fn read(&mut self, buf: &mut [u8]) -> Result<(), String> {
        let Err(e) = self.from.read_exact(buf) else {
            return Ok(());
        };
        let exit = self.exit();
        Err(format!(
            "the Box2D server ({}) stopped answering: {e} ({exit}; its stderr is the world's)",
            self.python
        ))
    }

    /// How the server ended, waiting up to a second for a closed pipe's process to end.
    fn exit(&mut self) -> String {
        for _ in 0..20 {
            if let Ok(Some(status)) = self.child.try_wait() {
                return status.to_string();
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        "still running".into()
    }

    fn u32(&mut self) -> Result<u32, String> {
        let mut b = [0u8; 4];
        self.read(&mut b)?;
        Ok(u32::from_le_bytes(b))
    }

    fn f32s(&mut self, n: usize) -> Result<Vec<f32>, String> {
        let mut b = vec![0u8; 4 * n];
        self.read(&mut b)?;
        Ok(b.chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect())
    }

    /// Sends `request` and reads the state that follows.
    fn call(&mut self, request: &[u8], n: usize) -> Result<Reply, String> {
        if let Err(e) = self.to.write_all(request).and_then(|_| self.to.flush()) {
            // A server that died between two calls shows first as a closed pipe here:
            // the same report as one that dies while answering, with how it ended.
            let exit = self.exit();
            return Err(format!(
                "the Box2D server ({}) stopped answering: cannot write to it: {e} ({exit}; its stderr is the world's)",
                self.python
            ));
        }
        self.status()?;
        let mut head = [0u8; 5];
        self.read(&mut head)?;
        let reward = f32::from_le_bytes(head[..4].try_into().expect("4 bytes"));
        let obs = self.f32s(n * OBS)?;
        let payloads = self
            .f32s(n * 4)?
            .chunks_exact(4)
            .map(|c| c.try_into().expect("4 values"))
            .collect();
        // displacement (f32), fallen walkers (u32, read here by its bits), package x.
        let tail = self.f32s(3)?;
        Ok(Reply {
            reward,
            ended: head[4] != 0,
            obs,
            payloads,
            displacement: tail[0],
            fallen: tail[1].to_bits(),
            package_x: tail[2],
            hull_x: self.f32s(n)?,
        })
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        // Closing stdin ends the server's loop; kill covers one stuck in a step.
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A Multiwalker instance stepped by PettingZoo's Box2D in its own Python process.
pub struct Box2dMultiwalker {
    n: usize,
    server: Server,
    episode: Episode,
    last: Reply,
}

impl Box2dMultiwalker {
    /// Starts the instance's server on [`python`] and waits until it is ready (its
    /// first episode is drawn by the first [`Environment::reset`]).
    pub fn new(n_walkers: usize, forward_reward: f32) -> Result<Self, EnvError> {
        Self::with_python(&python(), n_walkers, forward_reward)
    }

    /// The same on the interpreter `python`.
    pub fn with_python(
        python: &str,
        n_walkers: usize,
        forward_reward: f32,
    ) -> Result<Self, EnvError> {
        Ok(Self {
            n: n_walkers,
            server: Server::start(python, n_walkers, forward_reward)
                .map_err(EnvError::Unavailable)?,
            episode: Episode::default(),
            last: Reply {
                obs: vec![0.0; n_walkers * OBS],
                payloads: vec![[0.0; 4]; n_walkers],
                hull_x: vec![0.0; n_walkers],
                ..Reply::default()
            },
        })
    }

    fn call(&mut self, request: &[u8]) -> Reply {
        // The trait's steps cannot fail; a dead server leaves nothing to step, so the
        // world stops with the reason (exit 7: a pipe it reads broke), not a panic.
        self.server.call(request, self.n).unwrap_or_else(|e| {
            tracing::error!("{e}");
            eprintln!("world: {e}");
            std::process::exit(7)
        })
    }

    fn replay(&mut self) -> Result<Reply, String> {
        let steps = self.episode.actions.len() / (self.n * CONTROL);
        let mut request = vec![3u8];
        request.extend(self.episode.seed.to_le_bytes());
        request.extend((steps as u32).to_le_bytes());
        for a in &self.episode.actions {
            request.extend(a.to_le_bytes());
        }
        self.server.call(&request, self.n)
    }
}

impl Environment for Box2dMultiwalker {
    fn n_agents(&self) -> usize {
        self.n
    }
    fn dims(&self) -> Dims {
        Multiwalker::DIMS
    }
    fn reset(&mut self, rng: &mut ChaCha8Rng) {
        let seed = rng.next_u64() >> 1; // numpy's seeds are non-negative Python ints
        self.episode = Episode {
            seed,
            actions: Vec::new(),
        };
        let mut request = vec![1u8];
        request.extend(seed.to_le_bytes());
        self.last = self.call(&request);
    }
    fn step(&mut self, controls: &[f32], _rng: &mut ChaCha8Rng) -> (f32, bool) {
        let mut request = Vec::with_capacity(1 + 4 * controls.len());
        request.push(2u8);
        for u in controls {
            request.extend(u.to_le_bytes());
        }
        self.episode.actions.extend_from_slice(controls);
        self.last = self.call(&request);
        (self.last.reward, self.last.ended)
    }
    fn observe(&self, agent: usize, out: &mut [f32]) {
        out[..OBS].copy_from_slice(&self.last.obs[agent * OBS..(agent + 1) * OBS]);
    }
    fn payload(&self, agent: usize) -> [f32; 4] {
        self.last.payloads[agent]
    }
    fn snapshot(&self) -> Vec<u8> {
        postcard::to_allocvec(&self.episode).expect("an episode serialises")
    }
    fn restore(&mut self, bytes: &[u8]) -> Result<(), EnvError> {
        self.episode = postcard::from_bytes(bytes)
            .map_err(|e| EnvError::Undecodable(format!("Box2D episode state: {e}")))?;
        self.last = self.replay().map_err(EnvError::Server)?;
        Ok(())
    }
    fn episode_facts(&self) -> EpisodeFacts {
        EpisodeFacts {
            displacement: self.last.displacement,
            fallen: self.last.fallen,
        }
    }
    fn trace_columns(&self) -> Vec<String> {
        let mut c = vec!["package_x".to_string()];
        c.extend((0..self.n).map(|w| format!("hull_x{w}")));
        c
    }
    fn trace(&self) -> Vec<f32> {
        let mut v = vec![self.last.package_x];
        v.extend(&self.last.hull_x);
        v
    }
}

/// The interpreter tests run the Box2D server on: `PDC_BOX2D_PYTHON`, or the venv
/// `launch/setup-box2d.sh` makes.
#[cfg(test)]
pub(crate) fn test_python() -> String {
    if let Ok(p) = std::env::var("PDC_BOX2D_PYTHON") {
        return p;
    }
    let venv =
        std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.venv-box2d/bin/python");
    assert!(
        venv.exists(),
        "{} missing: run launch/setup-box2d.sh (or set PDC_BOX2D_PYTHON)",
        venv.display()
    );
    venv.display().to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn instance() -> Box2dMultiwalker {
        Box2dMultiwalker::with_python(&test_python(), 3, 5.0).unwrap()
    }

    /// Controls that exercise every joint in both directions (a fixed pattern, step t).
    fn controls(t: usize) -> Vec<f32> {
        (0..12)
            .map(|j| ((t * 7 + j * 3) as f32 * 0.37).sin())
            .collect()
    }

    /// What one step left: reward, end, every observation value, payloads and facts.
    fn state(m: &Box2dMultiwalker) -> Vec<u32> {
        let mut v = vec![m.last.reward.to_bits(), m.last.ended as u32];
        v.extend(m.last.obs.iter().map(|x| x.to_bits()));
        v.extend(m.last.payloads.iter().flatten().map(|x| x.to_bits()));
        v.extend([m.last.displacement.to_bits(), m.last.fallen]);
        v
    }

    /// PettingZoo's own MultiWalkerEnv, unpatched (its lidar ray casts included), fed
    /// the same seed and controls, gives what the server replies: the patch and the
    /// slicing of its 31 values into the paper's 17 change nothing else.
    #[test]
    fn the_server_steps_pettingzoos_own_multiwalker() {
        let mut m = instance();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let seed = rng.clone().next_u64() >> 1;
        m.reset(&mut rng);
        let steps = 60;
        let mut ours = vec![m.last.obs.clone()];
        let mut rewards = vec![];
        for t in 0..steps {
            let (r, ended) = m.step(&controls(t), &mut rng);
            assert!(
                !ended,
                "step {t}: this pattern keeps them up for {steps} steps"
            );
            rewards.push(r);
            ours.push(m.last.obs.clone());
        }
        let actions: Vec<String> = (0..steps)
            // Each f32 exactly, as the f64 it widens to (its own shortest form would
            // parse to a different f64).
            .map(|t| {
                format!(
                    "{:?}",
                    controls(t).iter().map(|&u| u as f64).collect::<Vec<_>>()
                )
            })
            .collect();
        let script = format!(
            r#"
import numpy as np
from pettingzoo.sisl.multiwalker import multiwalker_base as mw
env = mw.MultiWalkerEnv(n_walkers=3, position_noise=0.0, angle_noise=0.0, forward_reward=5.0, max_cycles=10**9)
env._seed({seed}); env.reset()
def obs(): return [float(v) for i in range(3) for v in list(env.last_obs[i][:14]) + list(env.last_obs[i][28:31])]
print(obs())
for a in [{actions}]:
    for i in range(3): env.step(np.array(a[4*i:4*i+4], dtype=np.float64), i, i == 2)
    print(float(env.last_rewards[0]), obs())
"#,
            actions = actions.join(",")
        );
        let out = Command::new(test_python())
            .args(["-c", &script])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8(out.stdout).unwrap();
        let parse = |s: &str| -> Vec<f32> {
            s.trim_matches(|c| c == '[' || c == ']')
                .split(',')
                .map(|v| v.trim().parse::<f64>().unwrap() as f32)
                .collect()
        };
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), steps + 1);
        assert_eq!(parse(lines[0]), ours[0]);
        for t in 0..steps {
            let (r, o) = lines[t + 1].split_once(' ').unwrap();
            assert_eq!(
                r.parse::<f64>().unwrap() as f32,
                rewards[t],
                "reward of step {t}"
            );
            assert_eq!(parse(o), ours[t + 1], "observations after step {t}");
        }
        // The walkers moved: this compares a trajectory, not a standing start.
        assert!(ours[steps] != ours[0]);
    }

    #[test]
    fn a_restored_snapshot_replays_the_episode_and_continues_identically() {
        let (mut a, mut b) = (instance(), instance());
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        a.reset(&mut rng);
        for t in 0..30 {
            a.step(&controls(t), &mut rng);
        }
        b.restore(&a.snapshot()).unwrap();
        assert_eq!(state(&a), state(&b));
        for t in 30..50 {
            a.step(&controls(t), &mut rng);
            b.step(&controls(t), &mut rng);
            assert_eq!(state(&a), state(&b), "step {t}");
        }
        assert!(b
            .restore(b"\xff\xff\xff")
            .unwrap_err()
            .to_string()
            .contains("Box2D episode state"));
    }

    /// No torque: the legs fold, a hull or the package touches the ground, and the
    /// episode ends with PettingZoo's −100 for everyone.
    #[test]
    fn zero_torque_ends_the_episode_with_minus_100() {
        let mut m = instance();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        m.reset(&mut rng);
        let end = (0..300).find_map(|t| {
            let (r, ended) = m.step(&[0.0; 12], &mut rng);
            ended.then_some((t, r))
        });
        let (t, r) = end.expect("the walkers fall within 300 steps");
        assert!(r <= -95.0, "step {t}: reward {r}");
        assert!(m.episode_facts().displacement.abs() < 2.0);
        // The next episode starts afresh.
        m.reset(&mut rng);
        assert!(!m.last.ended);
        assert_eq!(m.episode.actions.len(), 0);
    }

    #[test]
    fn an_interpreter_that_cannot_start_or_lacks_pettingzoo_is_named() {
        let e = Box2dMultiwalker::with_python("/nonexistent/python", 3, 5.0)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("cannot start /nonexistent/python"), "{e}");
        assert!(e.contains("launch/setup-box2d.sh"), "{e}");
        // The venv's own interpreter without its site-packages (-S): no PettingZoo.
        let dir = std::env::temp_dir().join(format!("pdc-box2d-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bare = dir.join("python");
        std::fs::write(
            &bare,
            format!("#!/bin/sh\nexec {} -S \"$@\"\n", test_python()),
        )
        .unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&bare, std::fs::Permissions::from_mode(0o755)).unwrap();
        let e = Box2dMultiwalker::with_python(bare.to_str().unwrap(), 3, 5.0)
            .err()
            .unwrap()
            .to_string();
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(e.contains("cannot import PettingZoo's multiwalker"), "{e}");
        assert!(e.contains("launch/setup-box2d.sh"), "{e}");
    }
}
