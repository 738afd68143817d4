//! Bounded, event-driven waiting that turns a dead or silent peer into a clear error.
//!
//! A process waits on its one wake-up listener for at most `liveness_poll` at a time.
//! After each wake (or timeout) it re-checks its condition; while there is no news it
//! surveys the deployment's nodes (`Node::list`) every `liveness_poll`, and fails with
//! [`PeerError::Gone`] naming every peer that died or left, or, after `peer_silence`
//! without news, with [`PeerError::Silent`] naming the peers it still waits for.

use std::time::{Duration, Instant};

use iceoryx2::node::{Node, NodeState, NodeView, NodeWaitFailure};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::prelude::CallbackProgression;

use crate::error::ServiceError;
use crate::error::{names, WireError};
pub use crate::error::{PeerError, PeerState};
pub use crate::role::Role;
pub use crate::services::clean_dead_nodes;
use crate::services::Ipc;

mod blame;
pub use blame::{blame, silent_roots, Announcement, Blame, Verdict, WAITING_DIR};

/// Surveys the deployment's nodes: the state of each role in `peers`, dead first.
pub fn survey(
    config: &iceoryx2::config::Config,
    peers: &[Role],
) -> Result<Vec<(Role, PeerState)>, ServiceError> {
    let mut states: Vec<(Role, PeerState)> =
        peers.iter().map(|&r| (r, PeerState::Absent)).collect();
    let names: Vec<String> = peers.iter().map(|r| r.node_name()).collect();
    Node::<Ipc>::list(config, |node| {
        let (details, state) = match &node {
            NodeState::Alive(v) => (v.details(), PeerState::Alive),
            NodeState::Dead(v) => (v.details(), PeerState::Dead),
            _ => return CallbackProgression::Continue,
        };
        if let Some(d) = details {
            if let Some(i) = names.iter().position(|n| n == d.name().as_str()) {
                // A live node of a name wins over a dead one left by an earlier crash.
                if states[i].1 != PeerState::Alive {
                    states[i].1 = state;
                }
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| ServiceError::iox("Node::list", e))?;
    states.sort_by_key(|&(r, s)| (s != PeerState::Dead, r));
    Ok(states)
}

/// One process's bounded waits on its wake-up listener.
pub struct Waiter {
    pub node: Node<Ipc>,
    pub listener: Listener<Ipc>,
    /// Every other process of the deployment.
    pub peers: Vec<Role>,
    pub liveness_poll: Duration,
    pub peer_silence: Duration,
    /// Where long waits are announced (`DIR/ROLE`: the step and the roles awaited), so
    /// that a process timing out on a peer that is itself waiting names the root.
    announce: Option<(std::path::PathBuf, Role)>,
}

/// A wait longer than this is announced in the waiting folder (a normal step takes
/// microseconds to milliseconds; announcing is a file write, off the hot path).
const ANNOUNCE_AFTER: Duration = Duration::from_secs(1);

impl Waiter {
    /// The waiter of process `me`: every other process of the deployment is a peer, the
    /// bounds come from `[timeouts]`.
    pub fn new(node: Node<Ipc>, listener: Listener<Ipc>, me: Role, config: &crate::Config) -> Self {
        Self {
            node,
            listener,
            peers: Role::all(config.n_agents)
                .into_iter()
                .filter(|&r| r != me)
                .collect(),
            liveness_poll: Duration::from_millis(config.timeouts.liveness_poll_ms),
            peer_silence: Duration::from_secs_f64(config.timeouts.peer_silence_s),
            announce: None,
        }
    }

    /// Announces this process's long waits in `dir` (the run folder's `waiting/`) as
    /// `me`, and reads the others' when it times out. Removes a stale announcement of a
    /// previous run in the same folder.
    pub fn announcing_in(mut self, dir: &std::path::Path, me: Role) -> Self {
        let _ = std::fs::create_dir_all(dir);
        let _ = std::fs::remove_file(dir.join(me.node_name()));
        self.announce = Some((dir.to_path_buf(), me));
        self
    }

    fn announce_wait(&self, step: u64, awaited: &[Role], verdict: Option<Verdict>) {
        if let Some((dir, me)) = &self.announce {
            let a = Announcement {
                step,
                awaited: awaited.to_vec(),
                verdict,
            };
            let _ = crate::files::atomic_write(&dir.join(me.node_name()), a.to_text().as_bytes());
        }
    }

    fn end_announcement(&self) {
        if let Some((dir, me)) = &self.announce {
            let _ = std::fs::remove_file(dir.join(me.node_name()));
        }
    }

    /// What `role` announced (None: it is not waiting, or announces nothing).
    fn announced(&self, role: Role) -> Option<Announcement> {
        let (dir, me) = self.announce.as_ref()?;
        let text = std::fs::read_to_string(dir.join(role.node_name())).ok()?;
        let known: Vec<Role> = self.peers.iter().copied().chain([*me]).collect();
        Announcement::parse(&text, &known)
    }

    fn me(&self) -> Option<Role> {
        self.announce.as_ref().map(|(_, me)| *me)
    }

    /// Waits for every port of the deployment (bounded by `timeouts.startup_s`).
    pub fn wait_for_deployment(
        &self,
        waiting: &str,
        config: &crate::Config,
        connected: impl Fn() -> bool,
    ) -> Result<(), PeerError> {
        self.wait_for_startup(
            waiting,
            Duration::from_secs_f64(config.timeouts.startup_s),
            connected,
        )
    }

    /// Waits until `ready()` returns `Ok(true)`. `silent()` names the peers still awaited
    /// (used when the silence timeout expires). With `allow_exited`, peers that left
    /// cleanly are not an error (the end of a run): the wait then returns `Ok(false)`.
    pub fn wait_until(
        &self,
        waiting: &str,
        step: u64,
        ready: impl FnMut() -> Result<bool, WireError>,
        silent: impl Fn() -> Vec<Role>,
        allow_exited: bool,
    ) -> Result<bool, PeerError> {
        self.wait_impl(waiting, step, ready, silent, allow_exited, false)
    }

    /// Like [`Waiter::wait_until`] for a condition that holds almost always at once and
    /// has no wake-up of its own (a sample published before the one that woke us):
    /// yields the core between checks instead of sleeping on the listener.
    pub fn yield_until(
        &self,
        waiting: &str,
        step: u64,
        ready: impl FnMut() -> Result<bool, WireError>,
        silent: impl Fn() -> Vec<Role>,
    ) -> Result<bool, PeerError> {
        self.wait_impl(waiting, step, ready, silent, false, true)
    }

    fn wait_impl(
        &self,
        waiting: &str,
        step: u64,
        mut ready: impl FnMut() -> Result<bool, WireError>,
        silent: impl Fn() -> Vec<Role>,
        allow_exited: bool,
        yield_only: bool,
    ) -> Result<bool, PeerError> {
        let ipc = |message: String| PeerError::Ipc {
            waiting: waiting.to_string(),
            message,
        };
        let malformed = |error: WireError| match error {
            WireError::Receive { .. } => ipc(error.to_string()),
            error => PeerError::Malformed {
                waiting: waiting.to_string(),
                step,
                error,
            },
        };
        if ready().map_err(malformed)? {
            return Ok(true);
        }
        let start = Instant::now();
        let mut last_survey = Instant::now();
        let mut announced = false;
        let result = loop {
            if yield_only {
                std::thread::yield_now();
            } else {
                match self.listener.timed_wait(|_| {}, self.liveness_poll) {
                    Ok(_) => {}
                    // A stop and continue of this process (Ctrl-Z and fg, a debugger, a
                    // paused container) ends the wait with EINTR even without a handler
                    // (signal(7)): wait again. A real SIGINT/SIGTERM is a termination
                    // request, which the node check below turns into Terminated.
                    Err(ListenerWaitError::InterruptSignal) => {}
                    Err(e) => return Err(ipc(format!("listener wait: {e:?}"))),
                }
            }
            match ready() {
                Ok(true) => break Ok(true),
                Ok(false) => {}
                Err(error) => break Err(malformed(error)),
            }
            if self.node_terminated(Duration::ZERO) {
                break Err(PeerError::Terminated {
                    waiting: waiting.to_string(),
                    step,
                });
            }
            if !announced && start.elapsed() >= ANNOUNCE_AFTER {
                self.announce_wait(step, &silent(), None);
                announced = true;
            }
            // This process's own deadline first: a peer that leaves in the same moment
            // must not turn its verdict into "gone".
            if start.elapsed() >= self.peer_silence {
                let (peers, via) = silent_roots(silent(), self.me(), &|r| self.announced(r));
                break Err(PeerError::Silent {
                    waiting: waiting.to_string(),
                    step,
                    silence_s: self.peer_silence.as_secs_f64(),
                    peers,
                    via,
                });
            }
            if last_survey.elapsed() >= self.liveness_poll {
                last_survey = Instant::now();
                if let Some(end) =
                    self.survey_ends_wait(waiting, step, start, &silent(), allow_exited)
                {
                    break end;
                }
            }
        };
        // A silence verdict goes into this process's announcement before it returns (and
        // so before its node is dropped): whoever finds it gone reads who was silent.
        if let Err(PeerError::Silent { peers, via, .. }) = &result {
            let verdict = Verdict {
                roots: peers.clone(),
                via: via.clone(),
            };
            self.announce_wait(step, &silent(), Some(verdict));
        }
        // A wait that ended well is news no more; a failed one stays announced, so that
        // the others still see what this process was waiting for.
        if announced && result.is_ok() {
            self.end_announcement();
        }
        result
    }

    /// One survey of the peers during a wait: how the wait ends, if a peer is gone — a
    /// clean exit while `allow_exited` and nobody awaited has left (`Ok(false)`), the
    /// root of a silence a gone peer's verdict names, or the gone peers themselves —
    /// and `None` while every peer is alive.
    fn survey_ends_wait(
        &self,
        waiting: &str,
        step: u64,
        start: Instant,
        awaited: &[Role],
        allow_exited: bool,
    ) -> Option<Result<bool, PeerError>> {
        let surveyed = match survey(self.node.config(), &self.peers) {
            Ok(s) => s,
            Err(e) => {
                return Some(Err(PeerError::Ipc {
                    waiting: waiting.to_string(),
                    message: e.to_string(),
                }))
            }
        };
        let alive = |r: Role| surveyed.contains(&(r, PeerState::Alive));
        let gone: Vec<(Role, PeerState)> = surveyed
            .iter()
            .copied()
            .filter(|&(r, s)| match s {
                PeerState::Alive => false,
                PeerState::Dead => true,
                // A peer that left cleanly matters only if we still wait for it.
                PeerState::Absent => !allow_exited || awaited.contains(&r),
            })
            .collect();
        if gone.is_empty() {
            return None;
        }
        if allow_exited && gone.iter().all(|&(_, s)| s == PeerState::Absent) {
            return Some(Ok(false));
        }
        Some(Err(
            match blame(&gone, self.me(), &alive, &|r| self.announced(r)) {
                Blame::Silent { roots, via } => PeerError::Silent {
                    waiting: waiting.to_string(),
                    step,
                    silence_s: start.elapsed().as_secs_f64(),
                    peers: roots,
                    via,
                },
                Blame::Gone(peers) => PeerError::Gone {
                    waiting: waiting.to_string(),
                    step,
                    peers,
                },
            },
        ))
    }

    /// Sleeps up to `sleep` on the node; true if SIGINT or SIGTERM asked this process to
    /// stop. A sleep cut short by a stop and continue (EINTR) is not a request.
    fn node_terminated(&self, sleep: Duration) -> bool {
        match self.node.wait(sleep) {
            Ok(()) => false,
            Err(NodeWaitFailure::TerminationRequest) => true,
            Err(NodeWaitFailure::Interrupt) => self.node.wait(Duration::ZERO).is_err(),
        }
    }

    /// Waits, up to `timeout`, until `connected()` holds (all ports of the deployment
    /// exist). Fails naming the processes whose nodes are missing or dead.
    pub fn wait_for_startup(
        &self,
        waiting: &str,
        timeout: Duration,
        connected: impl Fn() -> bool,
    ) -> Result<(), PeerError> {
        let start = Instant::now();
        // Peers seen alive during this wait: one of them gone before the deployment
        // formed failed at start-up, and is named at once (exit 3), not after `timeout`
        // as if it had never started.
        let mut seen_alive: Vec<Role> = Vec::new();
        loop {
            if connected() {
                return Ok(());
            }
            if self.node_terminated(Duration::from_millis(2)) {
                return Err(PeerError::Terminated {
                    waiting: waiting.to_string(),
                    step: 0,
                });
            }
            let states = survey(self.node.config(), &self.peers).map_err(|e| PeerError::Ipc {
                waiting: waiting.to_string(),
                message: e.to_string(),
            })?;
            let gone: Vec<_> = states
                .iter()
                .filter(|(r, s)| *s != PeerState::Alive && seen_alive.contains(r))
                .copied()
                .collect();
            if !gone.is_empty() {
                return Err(PeerError::Gone {
                    waiting: waiting.to_string(),
                    step: 0,
                    peers: gone,
                });
            }
            for &(r, s) in &states {
                if s == PeerState::Alive && !seen_alive.contains(&r) {
                    seen_alive.push(r);
                }
            }
            if start.elapsed() >= timeout {
                let missing: Vec<_> = states
                    .into_iter()
                    .filter(|&(_, s)| s != PeerState::Alive)
                    .collect();
                return Err(PeerError::Startup {
                    waiting: waiting.to_string(),
                    timeout_s: timeout.as_secs_f64(),
                    missing,
                });
            }
        }
    }
}

#[cfg(test)]
mod tests;
