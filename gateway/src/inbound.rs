//! The inbound thread: what arrives over Zenoh is published on this host by the remote
//! roles' stand-in ports, each sample followed by the wake-up its publisher would send;
//! liveliness news starts, removes or kills the stand-ins' nodes.
//!
//! iceoryx2 ports are not `Send`, so this thread opens its own node and ports; Zenoh's
//! callbacks hand it [`Inbound`] messages through a channel, in arrival order.

use protocol::error::ExitKind;
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::PathBuf;
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use protocol::messages::{
    ActionHeader, ActionRecord, DeliveryRecord, ObsHeader, ObsRecord, StepHeader,
};
use protocol::peers::Role;
use protocol::ports::{notifier, publish, publisher, Expect};
use protocol::services::{create_node, Ipc, Services};
use protocol::Config;

use crate::plan::{Kind, Plan};
use crate::stand_in::StandIn;
use crate::wire::{decode, Frame};
use crate::{Failure, LinkStats, Shared};

/// How long after a remote token went its end may still arrive (a data message, which
/// Zenoh need not order with the token's removal) before the role counts as lost.
const END_GRACE: Duration = Duration::from_millis(1000);

/// What Zenoh's callbacks hand the inbound thread.
#[derive(Debug)]
pub enum Inbound {
    /// A sample of `kind` from another host, as its bytes.
    Data(Kind, Vec<u8>),
    /// A host's gateway is ready (`alive`) or gone; with its config hash.
    Host {
        host: String,
        hash: String,
        alive: bool,
    },
    /// A remote role's liveliness token appeared or went.
    Role { role: Role, alive: bool },
    /// A remote role ended, `died` or exited (sent before its token goes).
    Ended { role: Role, died: bool },
}

type ObsPublisher = Publisher<Ipc, [ObsRecord], ObsHeader>;
type DeliveryPublisher = Publisher<Ipc, [DeliveryRecord], StepHeader>;
type ActionPublisher = Publisher<Ipc, [ActionRecord], ActionHeader>;

/// The stand-in ports this thread publishes through, each with the wake-up(s) its role
/// sends after a sample.
struct Publishers {
    /// A remote world's observations, waking the agents.
    obs: Option<(ObsPublisher, Notifier<Ipc>)>,
    /// A remote arbiter's deliveries, waking the agents.
    delivery: Option<(DeliveryPublisher, Notifier<Ipc>)>,
    /// Per remote agent: its actions, waking world and arbiter.
    actions: BTreeMap<u32, (ActionPublisher, Notifier<Ipc>, Notifier<Ipc>)>,
}

/// What the inbound thread knows of the link while it runs.
#[derive(Default)]
struct Link {
    /// The other hosts whose gateway announced itself.
    ready: BTreeSet<String>,
    /// The stand-ins' publishers, once every host is ready.
    publishers: Option<Publishers>,
    stand_ins: BTreeMap<Role, StandIn>,
    /// Remote roles whose end was announced, and whether they died.
    ended: BTreeMap<Role, bool>,
    /// Hosts whose token, or one of whose roles' tokens, went: decided at the deadline
    /// (an end announced meanwhile is honoured; a role without one is lost).
    suspect: BTreeMap<String, Instant>,
    /// Remote roles whose tokens went, in that order, not yet settled.
    gone: VecDeque<Role>,
    /// Samples that arrived before every host was ready.
    pending: VecDeque<(Kind, Vec<u8>)>,
}

pub struct InboundThread {
    pub run_dir: PathBuf,
    pub config: Config,
    pub plan: Plan,
    pub hash: String,
    pub shared: Arc<Shared>,
    pub rx: Receiver<Inbound>,
}

impl InboundThread {
    /// Runs until the gateway stops; returns what arrived.
    pub fn run(self) -> LinkStats {
        let mut stats = LinkStats::default();
        if let Err(f) = self.serve(&mut stats) {
            self.shared.fail(f);
        }
        stats
    }

    fn serve(&self, stats: &mut LinkStats) -> Result<(), Failure> {
        let iox =
            protocol::services::iox_config(&protocol::services::deployment_prefix(&self.run_dir))
                .map_err(Failure::iox)?;
        let node = create_node(&iox, "gateway-in").map_err(Failure::iox)?;
        let services = Services::open(&node, &self.config).map_err(Failure::iox)?;
        let expect = Expect::of(&self.config);
        let poll = Duration::from_millis(self.config.timeouts.liveness_poll_ms.min(50));
        let mut link = Link::default();
        let started = Instant::now();
        let startup = Duration::from_secs_f64(self.config.timeouts.startup_s);
        let result = loop {
            if self.shared.stopping() {
                break Ok(());
            }
            if link.publishers.is_none() && started.elapsed() > startup * 2 {
                break Err(self.no_gateway_appeared(&link, startup * 2));
            }
            self.settle_due(&mut link);
            let message = match self.rx.recv_timeout(poll) {
                Ok(m) => m,
                Err(RecvTimeoutError::Timeout) => {
                    if let Some(role) = link
                        .stand_ins
                        .iter_mut()
                        .find_map(|(r, s)| s.ended().then_some(*r))
                    {
                        break Err(Failure::new(
                            ExitKind::Failed,
                            format!("the stand-in of {role} ended on its own"),
                        ));
                    }
                    continue;
                }
                Err(RecvTimeoutError::Disconnected) => break Ok(()),
            };
            if let Err(f) = self.handle(message, &mut link, &services, &expect, stats) {
                break Err(f);
            }
        };
        // Whatever is still standing in for a remote role leaves with the gateway: a
        // clean stop removes the nodes (a failure above kills them instead).
        let failed = result.is_err() || self.shared.failed();
        for (_, s) in link.stand_ins {
            if failed {
                s.die();
            } else {
                s.leave();
            }
        }
        result
    }

    /// Exit 5: the other hosts' gateways that never announced themselves.
    fn no_gateway_appeared(&self, link: &Link, waited: Duration) -> Failure {
        let missing: Vec<&str> = self
            .plan
            .others
            .iter()
            .filter(|h| !link.ready.contains(*h))
            .map(|h| h.as_str())
            .collect();
        Failure::new(ExitKind::Startup, format!(
            "no gateway of host(s) {} appeared within {:.1} s (is it started, with the same config, and can it reach this host?)",
            missing.join(", "),
            waited.as_secs_f64()
        ))
    }

    /// Settles the hosts whose grace ran out, then the gone roles whose end is known,
    /// in the order their tokens went.
    fn settle_due(&self, link: &mut Link) {
        let now = Instant::now();
        let due: Vec<String> = link
            .suspect
            .iter()
            .filter(|(_, &t)| t <= now)
            .map(|(h, _)| h.clone())
            .collect();
        for host in due {
            link.suspect.remove(&host);
            self.settle_host(&host, &link.ended, &mut link.stand_ins);
        }
        while let Some(&role) = link.gone.front() {
            if link.stand_ins.contains_key(&role) && !link.ended.contains_key(&role) {
                break;
            }
            link.gone.pop_front();
            self.settle(role, &link.ended, &mut link.stand_ins);
        }
    }

    /// One message of the Zenoh callbacks: a host or role token that came or went, an
    /// announced end, or a sample to publish here.
    fn handle(
        &self,
        message: Inbound,
        link: &mut Link,
        services: &Services,
        expect: &Expect,
        stats: &mut LinkStats,
    ) -> Result<(), Failure> {
        match message {
            Inbound::Host {
                host,
                hash,
                alive: true,
            } => self.host_ready(host, hash, link, services, expect, stats)?,
            Inbound::Host {
                host, alive: false, ..
            } => {
                link.suspect
                    .entry(host)
                    .or_insert_with(|| Instant::now() + END_GRACE);
            }
            Inbound::Ended { role, died } => {
                link.ended.insert(role, died);
            }
            Inbound::Role { role, alive } => {
                if alive || !link.stand_ins.contains_key(&role) {
                    return Ok(());
                }
                // Settled in the order the tokens went (a host announces a death
                // before the exits it caused), each once its end is known.
                link.gone.push_back(role);
                if !link.ended.contains_key(&role) {
                    // Its end may still be on the way; if not, it went with its host.
                    let host = self.plan.host_of(role).unwrap_or("?").to_string();
                    link.suspect
                        .entry(host)
                        .or_insert_with(|| Instant::now() + END_GRACE);
                }
            }
            Inbound::Data(kind, bytes) => match &link.publishers {
                Some(p) => self.deliver(kind, &bytes, expect, p, stats)?,
                None => link.pending.push_back((kind, bytes)),
            },
        }
        Ok(())
    }

    /// Another host's gateway is ready (exit 2 if it runs another config). Once every
    /// host is, the stand-ins start and the samples that came early are published.
    fn host_ready(
        &self,
        host: String,
        hash: String,
        link: &mut Link,
        services: &Services,
        expect: &Expect,
        stats: &mut LinkStats,
    ) -> Result<(), Failure> {
        if hash != self.hash {
            return Err(Failure::new(ExitKind::Config, format!(
                "host {host} runs another config (hash {hash}, here {}): start every host from the same config and --set overrides",
                self.hash
            )));
        }
        if !self.plan.others.contains(&host) {
            return Ok(());
        }
        tracing::info!("host {host}'s gateway is ready");
        self.shared.host_ready(&host);
        link.ready.insert(host);
        if link.publishers.is_some() || !self.plan.others.iter().all(|h| link.ready.contains(h)) {
            return Ok(());
        }
        let publishers = self.open_publishers(services)?;
        for role in self.plan.remote_roles() {
            let s = StandIn::spawn(&self.run_dir, role).map_err(|e| {
                Failure::new(
                    ExitKind::Failed,
                    format!("cannot start the stand-in of {role}: {e}"),
                )
            })?;
            link.stand_ins.insert(role, s);
        }
        self.shared.set_remote_ready();
        tracing::info!(
            "every host is ready: stand-ins of {} running",
            self.plan
                .remote_roles()
                .iter()
                .map(|r| r.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
        while let Some((kind, bytes)) = link.pending.pop_front() {
            self.deliver(kind, &bytes, expect, &publishers, stats)?;
        }
        link.publishers = Some(publishers);
        Ok(())
    }

    /// A remote role whose end was announced: its stand-in leaves, or dies.
    fn settle(
        &self,
        role: Role,
        ended: &BTreeMap<Role, bool>,
        stand_ins: &mut BTreeMap<Role, StandIn>,
    ) {
        let (Some(&died), Some(s)) = (ended.get(&role), stand_ins.remove(&role)) else {
            return;
        };
        if died {
            tracing::warn!(
                "{role} died on host {}",
                self.plan.host_of(role).unwrap_or("?")
            );
            s.die();
        } else {
            tracing::info!("{role} left cleanly");
            s.leave();
        }
    }

    /// Host `host`'s token (or a role's) went `END_GRACE` ago: the roles whose end it
    /// announced are settled; any other still standing in is lost with the host (its
    /// gateway killed, or cut off past the lease): its stand-in is killed, so that the
    /// local processes see it dead, and the gateway will stop with exit 3 naming the host.
    fn settle_host(
        &self,
        host: &str,
        ended: &BTreeMap<Role, bool>,
        stand_ins: &mut BTreeMap<Role, StandIn>,
    ) {
        let roles: Vec<Role> = self
            .plan
            .remote
            .iter()
            .filter(|(r, h)| h == host && stand_ins.contains_key(r))
            .map(|(r, _)| *r)
            .collect();
        let mut lost = Vec::new();
        for role in roles {
            if ended.contains_key(&role) {
                self.settle(role, ended, stand_ins);
            } else if let Some(s) = stand_ins.remove(&role) {
                s.die();
                lost.push(role.to_string());
            }
        }
        if lost.is_empty() {
            return;
        }
        self.shared.fail(Failure::new(
            ExitKind::PeerGone,
            format!(
                "host {host}'s gateway is gone (killed, or cut off longer than the link's lease) while {} ran there: they count as dead here",
                lost.join(", ")
            ),
        ));
    }

    /// The stand-in ports that publish: a remote world's observations, a remote
    /// arbiter's deliveries, each remote agent's actions, where some local role reads.
    fn open_publishers(&self, s: &Services) -> Result<Publishers, Failure> {
        let (e, n) = (self.config.n_envs, self.config.n_agents);
        let reads = |kind: Kind| self.plan.local.iter().any(|&r| kind.read_by(r));
        let mut p = Publishers {
            obs: None,
            delivery: None,
            actions: BTreeMap::new(),
        };
        for role in self.plan.remote_roles() {
            match role {
                Role::World if reads(Kind::Obs) => {
                    p.obs = Some((
                        publisher(&s.obs, e * n, "stand-in observation").map_err(Failure::iox)?,
                        notifier(&s.wake_agents, "stand-in agent").map_err(Failure::iox)?,
                    ));
                }
                Role::Arbiter if reads(Kind::Delivery) => {
                    p.delivery = Some((
                        publisher(&s.delivery, e * n, "stand-in delivery").map_err(Failure::iox)?,
                        notifier(&s.wake_agents, "stand-in agent").map_err(Failure::iox)?,
                    ));
                }
                Role::Agent(i) if reads(Kind::Actions) => {
                    p.actions.insert(
                        i as u32,
                        (
                            publisher(&s.actions, e, "stand-in action").map_err(Failure::iox)?,
                            notifier(&s.wake_world, "stand-in world").map_err(Failure::iox)?,
                            notifier(&s.wake_arbiter, "stand-in arbiter").map_err(Failure::iox)?,
                        ),
                    );
                }
                _ => {}
            }
        }
        Ok(p)
    }

    /// Checks a frame and publishes it on this host, then wakes its readers.
    fn deliver(
        &self,
        kind: Kind,
        bytes: &[u8],
        expect: &Expect,
        p: &Publishers,
        stats: &mut LinkStats,
    ) -> Result<(), Failure> {
        let frame = decode(kind, bytes, expect).map_err(|e| {
            Failure::new(
                e.kind(),
                format!("a {} frame from another host: {e}", kind.name()),
            )
        })?;
        stats.count(kind, bytes.len());
        let wake = |n: &Notifier<Ipc>| {
            n.notify()
                .map(|_| ())
                .map_err(|e| Failure::new(ExitKind::Ipc, format!("wake-up: {e:?}")))
        };
        let sent = |r: Result<(), protocol::runtime::ProcessError>| {
            r.map_err(|e| Failure::new(ExitKind::Ipc, e.to_string()))
        };
        match frame {
            Frame::Obs(h, records) => {
                let Some((publisher, agents)) = &p.obs else {
                    return Ok(());
                };
                sent(publish("observation", publisher, records.len(), h, |out| {
                    out.copy_from_slice(&records);
                    Ok(())
                }))?;
                wake(agents)
            }
            Frame::Delivery(h, records) => {
                let Some((publisher, agents)) = &p.delivery else {
                    return Ok(());
                };
                sent(publish("delivery", publisher, records.len(), h, |out| {
                    out.copy_from_slice(&records);
                    Ok(())
                }))?;
                wake(agents)
            }
            Frame::Actions(h, records) => {
                let Some((publisher, world, arbiter)) = p.actions.get(&h.agent) else {
                    if self.plan.local.contains(&Role::Agent(h.agent as usize)) {
                        return Err(Failure::new(ExitKind::Protocol, format!(
                            "an action sample of agent {} arrived from another host, but agent {} runs here",
                            h.agent, h.agent
                        )));
                    }
                    return Ok(());
                };
                sent(publish("action", publisher, records.len(), h, |out| {
                    out.copy_from_slice(&records);
                    Ok(())
                }))?;
                wake(world)?;
                wake(arbiter)
            }
        }
    }
}
