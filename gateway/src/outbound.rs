//! The gateway's main thread: it opens the Zenoh session, waits for this host's
//! processes, announces them (liveliness tokens) and forwards what they publish to the
//! other hosts through the remote roles' stand-in subscribers, woken by the stand-in
//! listeners. It stops once every local process has ended.

use protocol::error::ExitKind;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};

use iceoryx2::node::{Node, NodeWaitFailure};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use protocol::messages::{
    ActionHeader, ActionRecord, DeliveryRecord, ObsHeader, ObsRecord, StepHeader,
};
use protocol::peers::{survey, PeerState, Role};
use protocol::ports::subscriber;
use protocol::runtime::RunDir;
use protocol::services::{create_node, Ipc, PortCounts, Services};
use zenoh::Wait;

use crate::inbound::{Inbound, InboundThread};
use crate::plan::{config_hash, zenoh_config, Key, Keys, Kind, Plan};
use crate::wire::encode;
use crate::{Failure, LinkStats, Shared, STATS_HEADER};

/// The stand-in ports that read: one subscriber per remote reader of each service.
#[derive(Default)]
struct Readers {
    obs: Vec<Subscriber<Ipc, [ObsRecord], ObsHeader>>,
    actions: Vec<Subscriber<Ipc, [ActionRecord], ActionHeader>>,
    delivery: Vec<Subscriber<Ipc, [DeliveryRecord], StepHeader>>,
}

/// The Zenoh publishers of the samples this host sends, one per kind (none for a kind
/// no remote process reads).
struct Publishers {
    obs: Option<zenoh::pubsub::Publisher<'static>>,
    actions: Option<zenoh::pubsub::Publisher<'static>>,
    delivery: Option<zenoh::pubsub::Publisher<'static>>,
}

/// Runs the gateway of host `host` for the deployment in `run_dir`.
pub fn run(run_dir: &Path, host: &str) -> Result<(), Failure> {
    let run = RunDir::open(run_dir).map_err(|e| Failure::new(e.kind(), e.to_string()))?;
    let run_dir: PathBuf = std::fs::canonicalize(run_dir).unwrap_or_else(|_| run_dir.to_path_buf());
    let config = run.config.clone();
    let plan =
        Plan::new(&config, host).map_err(|e| Failure::new(ExitKind::Config, e.to_string()))?;
    let keys = Keys::new(&config.gateway.name);
    let hash = config_hash(&config);
    let shared = Arc::new(Shared::default());

    let session = zenoh::open(zenoh_config(&config, &plan)?)
        .wait()
        .map_err(|e| Failure::zenoh("open", e))?;
    let (tx, rx) = mpsc::channel::<Inbound>();
    // Subscribers first, tokens later: a host that sees this one's token can send.
    let _subscriptions = subscribe(&session, &keys, &plan.host, &tx)?;
    drop(tx);
    let inbound = {
        let thread = InboundThread {
            run_dir: run_dir.clone(),
            config: config.clone(),
            plan: plan.clone(),
            hash: hash.clone(),
            shared: shared.clone(),
            rx,
        };
        std::thread::Builder::new()
            .name("inbound".into())
            .spawn(move || thread.run())
            .map_err(|e| {
                Failure::new(
                    ExitKind::Failed,
                    format!("cannot start the inbound thread: {e}"),
                )
            })?
    };

    let mut out = Outbound {
        session: &session,
        keys: &keys,
        plan: &plan,
        config: &config,
        shared: &shared,
        sent: LinkStats::default(),
        tokens: BTreeMap::new(),
    };
    let result = out.serve(&run, &hash);
    shared.stop();
    let received = inbound.join().unwrap_or_default();
    out.tokens.clear();
    let sent = out.sent;
    // Let what was put last (the ends of the local processes) leave before the link.
    std::thread::sleep(Duration::from_millis(100));
    drop(session);
    write_stats(&run_dir, &sent, &received);
    tracing::info!(
        "link totals: sent {} messages ({} payload bytes), received {} ({} bytes)",
        sent.total_messages(),
        sent.total_bytes(),
        received.total_messages(),
        received.total_bytes()
    );
    result?;
    match shared.failure() {
        Some(f) => Err(f),
        None => Ok(()),
    }
}

/// The Zenoh subscriptions whose callbacks feed the inbound thread (`tx`): the other
/// hosts' samples, their processes' announced ends, and every host's and role's
/// liveliness token (with history: tokens declared before this host came).
fn subscribe(
    session: &zenoh::Session,
    keys: &Keys,
    me: &str,
    tx: &mpsc::Sender<Inbound>,
) -> Result<[zenoh::pubsub::Subscriber<()>; 3], Failure> {
    let data = {
        let (tx, keys, me) = (tx.clone(), keys.clone(), me.to_string());
        session
            .declare_subscriber(keys.all_data())
            .callback(move |sample| {
                if let Some(Key::Data(from, kind)) = keys.parse(sample.key_expr().as_str()) {
                    if from != me {
                        let _ = tx.send(Inbound::Data(
                            kind,
                            sample.payload().to_bytes().into_owned(),
                        ));
                    }
                }
            })
            .wait()
            .map_err(|e| Failure::zenoh("subscribe", e))?
    };
    let ended = {
        let (tx, keys, me) = (tx.clone(), keys.clone(), me.to_string());
        session
            .declare_subscriber(keys.all_ended())
            .callback(move |sample| {
                if let Some(Key::Ended(from, role, died)) = keys.parse(sample.key_expr().as_str()) {
                    if from != me {
                        let _ = tx.send(Inbound::Ended { role, died });
                    }
                }
            })
            .wait()
            .map_err(|e| Failure::zenoh("subscribe", e))?
    };
    let tokens = {
        let (tx, keys, me) = (tx.clone(), keys.clone(), me.to_string());
        session
            .liveliness()
            .declare_subscriber(keys.all_tokens())
            .history(true)
            .callback(move |sample| {
                let alive = sample.kind() == zenoh::sample::SampleKind::Put;
                match keys.parse(sample.key_expr().as_str()) {
                    Some(Key::Host(host, hash)) if host != me => {
                        let _ = tx.send(Inbound::Host { host, hash, alive });
                    }
                    Some(Key::Role(host, role)) if host != me => {
                        let _ = tx.send(Inbound::Role { role, alive });
                    }
                    _ => {}
                }
            })
            .wait()
            .map_err(|e| Failure::zenoh("liveliness subscribe", e))?
    };
    Ok([data, ended, tokens])
}

/// `gateway.csv` in the run folder: messages and payload bytes per service and
/// direction (best effort: the run's own outputs matter more).
fn write_stats(run_dir: &Path, sent: &LinkStats, received: &LinkStats) {
    let mut rows = Vec::new();
    for (direction, s) in [("sent", sent), ("received", received)] {
        for kind in Kind::ALL {
            rows.push((
                direction,
                kind.name(),
                s.messages[kind as usize],
                s.bytes[kind as usize],
            ));
        }
    }
    match protocol::tables::csv_bytes(&STATS_HEADER, rows) {
        Ok(bytes) => {
            if let Err(e) = protocol::runtime::atomic_write(&run_dir.join("gateway.csv"), &bytes) {
                tracing::warn!("gateway.csv: {e}");
            }
        }
        Err(e) => tracing::warn!("gateway.csv: {e}"),
    }
}

struct Outbound<'a> {
    session: &'a zenoh::Session,
    keys: &'a Keys,
    plan: &'a Plan,
    config: &'a protocol::Config,
    shared: &'a Shared,
    sent: LinkStats,
    /// The liveliness tokens of local roles that are alive.
    tokens: BTreeMap<Role, zenoh::liveliness::LivelinessToken>,
}

impl Outbound<'_> {
    fn terminated(node: &Node<Ipc>) -> bool {
        matches!(
            node.wait(Duration::ZERO),
            Err(NodeWaitFailure::TerminationRequest)
        )
    }

    fn serve(&mut self, run: &RunDir, hash: &str) -> Result<(), Failure> {
        let iox = run
            .iox_config()
            .map_err(|e| Failure::new(ExitKind::Ipc, e.to_string()))?;
        let node = create_node(&iox, "gateway-out").map_err(Failure::iox)?;
        let services = Services::open(&node, self.config).map_err(Failure::iox)?;
        self.await_local_processes(&iox, &node, &services)?;
        let _host = self.announce(hash)?;
        self.await_other_hosts(&iox, &node)?;
        let (readers, listeners) = self.stand_in_readers(&services)?;
        let publishers = Publishers {
            obs: self.publisher(Kind::Obs)?,
            actions: self.publisher(Kind::Actions)?,
            delivery: self.publisher(Kind::Delivery)?,
        };
        self.forward_until_done(&iox, &readers, &listeners, &publishers)
    }

    /// Phase 1: waits until this host's processes are alive with all their ports (exit 5
    /// after `timeouts.startup_s`, naming the missing ones).
    fn await_local_processes(
        &self,
        iox: &iceoryx2::config::Config,
        node: &Node<Ipc>,
        services: &Services,
    ) -> Result<(), Failure> {
        let startup = Duration::from_secs_f64(self.config.timeouts.startup_s);
        let need = PortCounts::of(&self.plan.local);
        let started = Instant::now();
        loop {
            let states = survey(iox, &self.plan.local).map_err(Failure::iox)?;
            let missing: Vec<String> = states
                .iter()
                .filter(|(_, s)| *s != PeerState::Alive)
                .map(|(r, _)| r.to_string())
                .collect();
            if missing.is_empty() && services.port_counts().covers(&need) {
                return Ok(());
            }
            if Self::terminated(node) {
                return Err(Failure::new(
                    ExitKind::Terminated,
                    "terminated while waiting for this host's processes",
                ));
            }
            if let Some(f) = self.shared.failure() {
                return Err(f);
            }
            if started.elapsed() > startup {
                return Err(Failure::new(
                    ExitKind::Startup,
                    format!(
                        "this host's processes did not all appear within {:.1} s; missing: {}",
                        startup.as_secs_f64(),
                        if missing.is_empty() {
                            "some of their ports".to_string()
                        } else {
                            missing.join(", ")
                        }
                    ),
                ));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Phase 2: announces this host's processes, then the host itself (the token returned):
    /// the other hosts then start their stand-ins.
    fn announce(&mut self, hash: &str) -> Result<zenoh::liveliness::LivelinessToken, Failure> {
        for &role in &self.plan.local {
            self.declare(role)?;
        }
        let host = self
            .session
            .liveliness()
            .declare_token(self.keys.host_token(&self.plan.host, hash))
            .wait()
            .map_err(|e| Failure::zenoh("host token", e))?;
        tracing::info!(
            "host {} ready: {}",
            self.plan.host,
            self.plan
                .local
                .iter()
                .map(|r| r.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
        Ok(host)
    }

    /// Phase 3: waits until every other host is ready. A local process that ends meanwhile
    /// is most likely its own start-up wait running out because a host never came up
    /// (exit 5, naming the host), not a peer lost (exit 3).
    fn await_other_hosts(
        &self,
        iox: &iceoryx2::config::Config,
        node: &Node<Ipc>,
    ) -> Result<(), Failure> {
        while !self.shared.remote_ready() {
            if let Some(f) = self.shared.failure() {
                return Err(f);
            }
            if Self::terminated(node) {
                return Err(Failure::new(
                    ExitKind::Terminated,
                    "terminated while waiting for the other hosts",
                ));
            }
            if let Some(gone) = self.local_gone(iox)? {
                let missing = self.shared.not_ready(&self.plan.others);
                if missing.is_empty() {
                    return Err(Failure::new(
                        ExitKind::PeerGone,
                        format!("{gone} ended before the deployment formed"),
                    ));
                }
                return Err(Failure::new(
                    ExitKind::Startup,
                    format!(
                        "{gone} ended while host(s) {} had not come up (is each host started, with launch/deploy.sh CONFIG --host NAME, and can its gateway reach this one?)",
                        missing.join(", ")
                    ),
                ));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(())
    }

    /// The remote roles' stand-in subscribers (what they read here) and the listeners
    /// of the wake-ups addressed to them.
    fn stand_in_readers(&self, s: &Services) -> Result<(Readers, Vec<Listener<Ipc>>), Failure> {
        let mut readers = Readers::default();
        let mut listeners: Vec<Listener<Ipc>> = Vec::new();
        let iox_err = Failure::iox;
        let listener_err = |e| Failure::new(ExitKind::Ipc, format!("stand-in listener: {e:?}"));
        for role in self.plan.remote_roles() {
            match role {
                Role::World => {
                    readers
                        .actions
                        .push(subscriber(&s.actions, "stand-in action").map_err(iox_err)?);
                    listeners.push(
                        s.wake_world
                            .listener_builder()
                            .create()
                            .map_err(listener_err)?,
                    );
                }
                Role::Arbiter => {
                    readers
                        .actions
                        .push(subscriber(&s.actions, "stand-in action").map_err(iox_err)?);
                    readers
                        .obs
                        .push(subscriber(&s.obs, "stand-in observation").map_err(iox_err)?);
                    listeners.push(
                        s.wake_arbiter
                            .listener_builder()
                            .create()
                            .map_err(listener_err)?,
                    );
                }
                Role::Agent(_) => {
                    readers
                        .obs
                        .push(subscriber(&s.obs, "stand-in observation").map_err(iox_err)?);
                    readers
                        .delivery
                        .push(subscriber(&s.delivery, "stand-in delivery").map_err(iox_err)?);
                    listeners.push(
                        s.wake_agents
                            .listener_builder()
                            .create()
                            .map_err(listener_err)?,
                    );
                }
            }
        }
        Ok((readers, listeners))
    }

    /// The Zenoh publisher of one kind of sample, where this host sends it.
    fn publisher(&self, kind: Kind) -> Result<Option<zenoh::pubsub::Publisher<'static>>, Failure> {
        if !self.plan.sends(kind) {
            return Ok(None);
        }
        self.session
            .declare_publisher(self.keys.data(&self.plan.host, kind))
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .express(true)
            .wait()
            .map(Some)
            .map_err(|e| Failure::zenoh("publisher", e))
    }

    /// Phase 4: forwards what the local processes publish, woken by the stand-in listeners,
    /// until every local process has ended (or the run stops).
    fn forward_until_done(
        &mut self,
        iox: &iceoryx2::config::Config,
        readers: &Readers,
        listeners: &[Listener<Ipc>],
        out: &Publishers,
    ) -> Result<(), Failure> {
        let poll = Duration::from_millis(self.config.timeouts.liveness_poll_ms);
        let waitset = WaitSetBuilder::new()
            .create::<Ipc>()
            .map_err(|e| Failure::new(ExitKind::Ipc, format!("waitset: {e:?}")))?;
        let _guards = listeners
            .iter()
            .map(|l| waitset.attach_notification(l))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| Failure::new(ExitKind::Ipc, format!("waitset attach: {e:?}")))?;
        let mut buffer = Vec::new();
        let mut last_survey = Instant::now();
        loop {
            let woke = waitset.wait_and_process_once_with_timeout(
                |_| {
                    for l in listeners {
                        let _ = l.try_wait(|_| {});
                    }
                    CallbackProgression::Continue
                },
                poll,
            );
            match woke {
                Ok(WaitSetRunResult::TerminationRequest) => {
                    return Err(Failure::new(
                        ExitKind::Terminated,
                        "terminated (SIGINT/SIGTERM)",
                    ));
                }
                Ok(_) => {}
                Err(e) => return Err(Failure::new(ExitKind::Ipc, format!("waitset: {e:?}"))),
            }
            if last_survey.elapsed() < poll {
                self.forward(readers, out, &mut buffer)?;
                continue;
            }
            last_survey = Instant::now();
            // Survey first, forward next, retire last: whatever a process that has
            // ended published has left before its token goes.
            let states = survey(iox, &self.plan.local).map_err(Failure::iox)?;
            self.forward(readers, out, &mut buffer)?;
            if self.retire(&states)? || self.shared.stopping() {
                return Ok(());
            }
        }
    }

    fn declare(&mut self, role: Role) -> Result<(), Failure> {
        let token = self
            .session
            .liveliness()
            .declare_token(self.keys.role_token(&self.plan.host, role))
            .wait()
            .map_err(|e| Failure::zenoh("role token", e))?;
        self.tokens.insert(role, token);
        Ok(())
    }

    /// A local role that is no longer alive, if any.
    fn local_gone(&self, iox: &iceoryx2::config::Config) -> Result<Option<Role>, Failure> {
        let states = survey(iox, &self.plan.local).map_err(Failure::iox)?;
        Ok(states
            .iter()
            .find(|(_, s)| *s != PeerState::Alive)
            .map(|(r, _)| *r))
    }

    /// After a survey of the local roles: a dead one is announced as died, then its token
    /// goes; an exited one's token goes. Returns whether none is left.
    fn retire(&mut self, states: &[(Role, PeerState)]) -> Result<bool, Failure> {
        for &(role, state) in states {
            if state == PeerState::Alive || !self.tokens.contains_key(&role) {
                continue;
            }
            let died = state == PeerState::Dead;
            if died {
                tracing::warn!("{role} died here: telling the other hosts");
            } else {
                tracing::info!("{role} ended here");
            }
            self.session
                .put(
                    self.keys.ended(&self.plan.host, role, died),
                    Vec::<u8>::new(),
                )
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .wait()
                .map_err(|e| Failure::zenoh("put", e))?;
            self.tokens.remove(&role); // dropping the token undeclares it
        }
        Ok(self.tokens.is_empty())
    }

    /// Sends every sample a local role published since the last call to the other hosts.
    fn forward(
        &mut self,
        r: &Readers,
        out: &Publishers,
        buffer: &mut Vec<u8>,
    ) -> Result<(), Failure> {
        let recv = |e| Failure::new(ExitKind::Ipc, format!("receive: {e:?}"));
        let put = |p: &zenoh::pubsub::Publisher<'static>, bytes: &[u8]| {
            p.put(bytes.to_vec())
                .wait()
                .map_err(|e| Failure::zenoh("put", e))
        };
        for (i, s) in r.obs.iter().enumerate() {
            while let Some(sample) = s.receive().map_err(recv)? {
                if let (0, Some(p)) = (i, &out.obs) {
                    encode(sample.user_header(), sample.payload(), buffer);
                    put(p, buffer)?;
                    self.sent.count(Kind::Obs, buffer.len());
                }
            }
        }
        for (i, s) in r.delivery.iter().enumerate() {
            while let Some(sample) = s.receive().map_err(recv)? {
                if let (0, Some(p)) = (i, &out.delivery) {
                    encode(sample.user_header(), sample.payload(), buffer);
                    put(p, buffer)?;
                    self.sent.count(Kind::Delivery, buffer.len());
                }
            }
        }
        for (i, s) in r.actions.iter().enumerate() {
            while let Some(sample) = s.receive().map_err(recv)? {
                let local = self
                    .plan
                    .local
                    .contains(&Role::Agent(sample.user_header().agent as usize));
                if let (0, Some(p), true) = (i, &out.actions, local) {
                    encode(sample.user_header(), sample.payload(), buffer);
                    put(p, buffer)?;
                    self.sent.count(Kind::Actions, buffer.len());
                }
            }
        }
        Ok(())
    }
}
