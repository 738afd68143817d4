//! Every port a process of a deployment opens, built in one place, and one function per
//! sample kind that receives a sample and checks it against what the step expects.
//!
//! | role | publishes | subscribes | listens on | notifies |
//! |---|---|---|---|---|
//! | world | `pdc/obs` | `pdc/actions` | `pdc/wake/world` | `pdc/wake/agents` |
//! | arbiter | `pdc/delivery` | `pdc/actions`, `pdc/obs` | `pdc/wake/arbiter` | `pdc/wake/agents` |
//! | agent i | `pdc/actions` | `pdc/obs`, `pdc/delivery` | `pdc/wake/agents` | `pdc/wake/world`, `pdc/wake/arbiter` |
//!
//! A sample that does not fit (another step, another shape, an environment of other
//! dimensions than the agent's, an agent id outside 0..N, a priority outside 3 bits, a
//! non-finite control) is a [`WireError`]: the process stops
//! with exit code 8 naming what was wrong. A failure of iceoryx2 itself to receive is
//! [`WireError::Receive`], exit code 6.

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ZeroCopySend;
use iceoryx2::sample::Sample;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use crate::config::Config;
pub use crate::error::WireError;
use crate::limits::PRIORITY_LEVELS;
use crate::messages::{
    ActionHeader, ActionRecord, DeliveryRecord, Dims, ObsHeader, ObsRecord, StepHeader,
};
use crate::peers::{PeerError, Role, Waiter, WAITING_DIR};
use crate::runtime::{ProcessError, RunDir};
use crate::services::{create_node, Ipc, ServiceError, Services, WakeService};

pub type ObsSample = Sample<Ipc, [ObsRecord], ObsHeader>;
pub type DeliverySample = Sample<Ipc, [DeliveryRecord], StepHeader>;
pub type ActionSample = Sample<Ipc, [ActionRecord], ActionHeader>;

/// What a received sample is checked against: the deployment's shape and length.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Expect {
    pub n_envs: usize,
    pub n_agents: usize,
    /// The run's last step: the agents' acknowledgements carry it.
    pub steps: u64,
}

impl Expect {
    pub fn of(config: &Config) -> Self {
        Self {
            n_envs: config.n_envs,
            n_agents: config.n_agents,
            steps: config.steps,
        }
    }
}

/// Checks the header and length of an observation or delivery sample of step `t`.
pub fn check_step_sample(
    kind: &'static str,
    header: &StepHeader,
    records: usize,
    t: u64,
    expect: &Expect,
) -> Result<(), WireError> {
    let (e, n) = (expect.n_envs, expect.n_agents);
    if header.n_envs as usize != e || header.n_agents as usize != n || records != e * n {
        return Err(WireError::Shape {
            kind,
            envs: header.n_envs,
            agents: header.n_agents,
            records,
            expected_envs: e,
            expected_agents: n,
            expected_records: e * n,
        });
    }
    if header.step != t {
        return Err(WireError::Step {
            kind,
            got: header.step,
            expected: t,
        });
    }
    Ok(())
}

/// Checks an action sample expected for step `t`: its header, its length, and each
/// record's priority and control. With `early_ack`, an agent's acknowledgement of the
/// final observation (step = the last step, `last` = 1) is accepted too, whatever `t`:
/// samples of different publishers are not ordered, so the arbiter can see an agent's
/// acknowledgement before another agent's last action.
pub fn check_action_sample(
    header: &ActionHeader,
    records: &[ActionRecord],
    t: u64,
    early_ack: bool,
    expect: &Expect,
) -> Result<(), WireError> {
    let kind = "action";
    if header.agent as usize >= expect.n_agents {
        return Err(WireError::Agent {
            agent: header.agent,
            n_agents: expect.n_agents,
        });
    }
    if records.len() != expect.n_envs {
        return Err(WireError::Shape {
            kind,
            envs: records.len() as u32,
            agents: 1,
            records: records.len(),
            expected_envs: expect.n_envs,
            expected_agents: 1,
            expected_records: expect.n_envs,
        });
    }
    let is_ack = early_ack && header.step == expect.steps;
    if header.step != t && !is_ack {
        return Err(WireError::Step {
            kind,
            got: header.step,
            expected: t,
        });
    }
    let expected_last = (header.step == expect.steps) as u32;
    if header.last != expected_last {
        return Err(WireError::Last {
            agent: header.agent,
            step: header.step,
            last: header.last,
            expected: expected_last,
            steps: expect.steps,
        });
    }
    if header.last != 0 {
        return Ok(()); // an acknowledgement carries no action
    }
    for (env, r) in records.iter().enumerate() {
        if r.priority >= PRIORITY_LEVELS {
            return Err(WireError::Priority {
                agent: header.agent,
                env,
                level: r.priority,
            });
        }
        // Every slot, used or not: an agent zeroes the ones past the environment's.
        if let Some(&value) = r.control.iter().find(|u| !u.is_finite()) {
            return Err(WireError::NonFinite {
                agent: header.agent,
                env,
                value,
            });
        }
    }
    Ok(())
}

/// Receives the next sample of `subscriber`, if any, and checks it with `check`.
fn receive_checked<P: ZeroCopySend + std::fmt::Debug, H: ZeroCopySend + std::fmt::Debug>(
    kind: &'static str,
    subscriber: &Subscriber<Ipc, [P], H>,
    check: impl FnOnce(&H, &[P]) -> Result<(), WireError>,
) -> Result<Option<Sample<Ipc, [P], H>>, WireError> {
    let sample = subscriber.receive().map_err(|e| WireError::Receive {
        kind,
        message: format!("{e:?}"),
    })?;
    if let Some(s) = &sample {
        check(s.user_header(), s.payload())?;
    }
    Ok(sample)
}

/// Loans a slice of `len` records, writes the header and the records, sends it.
pub fn publish<P, H>(
    kind: &'static str,
    publisher: &Publisher<Ipc, [P], H>,
    len: usize,
    header: H,
    fill: impl FnOnce(&mut [P]) -> Result<(), ProcessError>,
) -> Result<(), ProcessError>
where
    P: ZeroCopySend + std::fmt::Debug + Default + Copy,
    H: ZeroCopySend + std::fmt::Debug + Default,
{
    let mut sample = publisher
        .loan_slice(len)
        .map_err(|e| ServiceError::iox(format!("loan {kind} sample"), e))?;
    *sample.user_header_mut() = header;
    fill(sample.payload_mut())?;
    sample
        .send()
        .map_err(|e| ServiceError::iox(format!("send {kind}"), e))?;
    Ok(())
}

/// A publisher of `service` whose samples hold up to `len` records.
pub fn publisher<P: ZeroCopySend + std::fmt::Debug, H: ZeroCopySend + std::fmt::Debug>(
    service: &PortFactory<Ipc, [P], H>,
    len: usize,
    what: &str,
) -> Result<Publisher<Ipc, [P], H>, ServiceError> {
    service
        .publisher_builder()
        .initial_max_slice_len(len)
        .create()
        .map_err(|e| ServiceError::iox(format!("{what} publisher"), e))
}

pub fn subscriber<P: ZeroCopySend + std::fmt::Debug, H: ZeroCopySend + std::fmt::Debug>(
    service: &PortFactory<Ipc, [P], H>,
    what: &str,
) -> Result<Subscriber<Ipc, [P], H>, ServiceError> {
    service
        .subscriber_builder()
        .create()
        .map_err(|e| ServiceError::iox(format!("{what} subscriber"), e))
}

pub fn notifier(service: &WakeService, whom: &str) -> Result<Notifier<Ipc>, ServiceError> {
    service
        .notifier_builder()
        .create()
        .map_err(|e| ServiceError::iox(format!("{whom} notifier"), e))
}

fn notify(notifier: &Notifier<Ipc>, whom: &str) -> Result<(), ProcessError> {
    notifier
        .notify()
        .map_err(|e| ServiceError::iox(format!("wake {whom}"), e))?;
    Ok(())
}

/// What every process has: its node and listener (inside its [`Waiter`]), the services,
/// and what its samples are checked against.
pub struct Link {
    pub role: Role,
    pub waiter: Waiter,
    pub services: Services,
    pub expect: Expect,
}

impl Link {
    /// Creates `role`'s node in the deployment of `run`, opens the services and the one
    /// wake-up listener the role waits on.
    fn open(run: &RunDir, role: Role) -> Result<Self, ProcessError> {
        let cfg = &run.config;
        let node = create_node(&run.iox_config()?, &role.node_name())?;
        let services = Services::open(&node, cfg)?;
        let wakes = match role {
            Role::World => &services.wake_world,
            Role::Arbiter => &services.wake_arbiter,
            Role::Agent(_) => &services.wake_agents,
        };
        let listener = wakes
            .listener_builder()
            .create()
            .map_err(|e| ServiceError::iox(format!("{role} listener"), e))?;
        let waiter =
            Waiter::new(node, listener, role, cfg).announcing_in(&run.path.join(WAITING_DIR), role);
        Ok(Self {
            role,
            waiter,
            services,
            expect: Expect::of(cfg),
        })
    }

    /// Publishes a step sample (`header` + E·N records written by `fill`).
    fn publish_step<P, H>(
        &self,
        kind: &'static str,
        publisher: &Publisher<Ipc, [P], H>,
        header: H,
        fill: impl FnOnce(&mut [P]) -> Result<(), ProcessError>,
    ) -> Result<(), ProcessError>
    where
        P: ZeroCopySend + std::fmt::Debug + Default + Copy,
        H: ZeroCopySend + std::fmt::Debug + Default,
    {
        let len = self.expect.n_envs * self.expect.n_agents;
        publish(kind, publisher, len, header, fill)
    }

    /// The step header of step `t` in this deployment.
    fn step_header(&self, t: u64) -> StepHeader {
        StepHeader {
            step: t,
            n_envs: self.expect.n_envs as u32,
            n_agents: self.expect.n_agents as u32,
        }
    }

    /// Waits (bounded by `timeouts.startup_s`) until every port of the deployment exists:
    /// samples sent before a subscriber exists are gone.
    fn wait_for_deployment(&self, config: &Config) -> Result<(), PeerError> {
        self.waiter
            .wait_for_deployment(&format!("{} starting", self.role), config, || {
                self.services.all_ports_connected()
            })
    }
}

/// The world's ports.
pub struct WorldPorts {
    pub link: Link,
    /// The environment's dimensions, written into every observation sample.
    dims: Dims,
    observations: Publisher<Ipc, [ObsRecord], ObsHeader>,
    actions: Subscriber<Ipc, [ActionRecord], ActionHeader>,
    wake_agents: Notifier<Ipc>,
}

impl WorldPorts {
    /// Opens the world's ports (of an environment of `dims`) and waits for the rest of
    /// the deployment.
    pub fn open(run: &RunDir, dims: Dims) -> Result<Self, ProcessError> {
        let link = Link::open(run, Role::World)?;
        let (s, e, n) = (&link.services, link.expect.n_envs, link.expect.n_agents);
        let ports = Self {
            dims,
            observations: publisher(&s.obs, e * n, "observation")?,
            actions: subscriber(&s.actions, "action")?,
            wake_agents: notifier(&s.wake_agents, "agent")?,
            link,
        };
        ports.link.wait_for_deployment(&run.config)?;
        Ok(ports)
    }

    /// Publishes Obs(`t`) (E·N records written by `fill`) and wakes the agents.
    pub fn publish_observations(
        &self,
        t: u64,
        fill: impl FnOnce(&mut [ObsRecord]) -> Result<(), ProcessError>,
    ) -> Result<(), ProcessError> {
        let header = ObsHeader {
            step: self.link.step_header(t),
            obs_dim: self.dims.obs as u32,
            control_dim: self.dims.control as u32,
        };
        self.link
            .publish_step("observation", &self.observations, header, fill)?;
        notify(&self.wake_agents, "agents")
    }

    /// The next action sample, checked for step `t`.
    pub fn receive_action(&self, t: u64) -> Result<Option<ActionSample>, WireError> {
        receive_checked("action", &self.actions, |h, r| {
            check_action_sample(h, r, t, false, &self.link.expect)
        })
    }
}

/// The arbiter's ports.
pub struct ArbiterPorts {
    pub link: Link,
    delivery: Publisher<Ipc, [DeliveryRecord], StepHeader>,
    actions: Subscriber<Ipc, [ActionRecord], ActionHeader>,
    observations: Subscriber<Ipc, [ObsRecord], ObsHeader>,
    wake_agents: Notifier<Ipc>,
}

impl ArbiterPorts {
    /// Opens the arbiter's ports and waits for the rest of the deployment.
    pub fn open(run: &RunDir) -> Result<Self, ProcessError> {
        let link = Link::open(run, Role::Arbiter)?;
        let (s, e, n) = (&link.services, link.expect.n_envs, link.expect.n_agents);
        let ports = Self {
            delivery: publisher(&s.delivery, e * n, "delivery")?,
            actions: subscriber(&s.actions, "action")?,
            observations: subscriber(&s.obs, "observation")?,
            wake_agents: notifier(&s.wake_agents, "agent")?,
            link,
        };
        ports.link.wait_for_deployment(&run.config)?;
        Ok(ports)
    }

    /// Publishes Delivery(`t`) (E·N records written by `fill`) and wakes the agents.
    pub fn publish_delivery(
        &self,
        t: u64,
        fill: impl FnOnce(&mut [DeliveryRecord]) -> Result<(), ProcessError>,
    ) -> Result<(), ProcessError> {
        let header = self.link.step_header(t);
        self.link
            .publish_step("delivery", &self.delivery, header, fill)?;
        notify(&self.wake_agents, "agents")
    }

    /// The next action sample, checked for step `t` (or an early acknowledgement).
    pub fn receive_action(&self, t: u64) -> Result<Option<ActionSample>, WireError> {
        receive_checked("action", &self.actions, |h, r| {
            check_action_sample(h, r, t, true, &self.link.expect)
        })
    }

    /// The next observation sample, checked for step `t` (its episode ends are all the
    /// arbiter reads: the dimensions are the agents' concern).
    pub fn receive_observation(&self, t: u64) -> Result<Option<ObsSample>, WireError> {
        receive_checked("observation", &self.observations, |h, r| {
            check_step_sample("observation", &h.step, r.len(), t, &self.link.expect)
        })
    }
}

/// An agent's ports.
pub struct AgentPorts {
    pub link: Link,
    pub agent: usize,
    /// The dimensions this agent's policy was built for.
    dims: Dims,
    actions: Publisher<Ipc, [ActionRecord], ActionHeader>,
    observations: Subscriber<Ipc, [ObsRecord], ObsHeader>,
    delivery: Subscriber<Ipc, [DeliveryRecord], StepHeader>,
    wake_world: Notifier<Ipc>,
    wake_arbiter: Notifier<Ipc>,
}

impl AgentPorts {
    /// Opens agent `agent`'s ports (for an environment of `dims`) and waits for the
    /// rest of the deployment.
    pub fn open(run: &RunDir, agent: usize, dims: Dims) -> Result<Self, ProcessError> {
        let link = Link::open(run, Role::Agent(agent))?;
        let (s, e) = (&link.services, link.expect.n_envs);
        let ports = Self {
            agent,
            dims,
            actions: publisher(&s.actions, e, "action")?,
            observations: subscriber(&s.obs, "observation")?,
            delivery: subscriber(&s.delivery, "delivery")?,
            wake_world: notifier(&s.wake_world, "world")?,
            wake_arbiter: notifier(&s.wake_arbiter, "arbiter")?,
            link,
        };
        ports.link.wait_for_deployment(&run.config)?;
        Ok(ports)
    }

    /// Publishes this agent's Action(`t`) (E records written by `fill`; at the last step
    /// the acknowledgement, `last` = 1) and wakes world and arbiter.
    pub fn publish_action(
        &self,
        t: u64,
        fill: impl FnOnce(&mut [ActionRecord]) -> Result<(), ProcessError>,
    ) -> Result<(), ProcessError> {
        let x = self.link.expect;
        let header = ActionHeader {
            step: t,
            agent: self.agent as u32,
            last: (t == x.steps) as u32,
        };
        publish("action", &self.actions, x.n_envs, header, fill)?;
        notify(&self.wake_world, "world")?;
        notify(&self.wake_arbiter, "arbiter")
    }

    /// The next observation sample, checked for step `t` and for the dimensions this
    /// agent was built for.
    pub fn receive_observation(&self, t: u64) -> Result<Option<ObsSample>, WireError> {
        receive_checked("observation", &self.observations, |h, r| {
            check_obs_sample(h, r.len(), t, &self.link.expect, self.dims)
        })
    }

    /// The next delivery sample, checked for step `t`.
    pub fn receive_delivery(&self, t: u64) -> Result<Option<DeliverySample>, WireError> {
        receive_checked("delivery", &self.delivery, |h, r| {
            check_step_sample("delivery", h, r.len(), t, &self.link.expect)
        })
    }
}

/// Checks an observation sample of step `t` for an agent built for `dims`.
pub fn check_obs_sample(
    header: &ObsHeader,
    records: usize,
    t: u64,
    expect: &Expect,
    dims: Dims,
) -> Result<(), WireError> {
    check_step_sample("observation", &header.step, records, t, expect)?;
    if header.dims() != dims {
        return Err(WireError::Dims {
            got: header.dims(),
            expected: dims,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests;
