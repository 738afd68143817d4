//! The one place where iceoryx2 services are built. Every process calls
//! [`Services::open`] with the same config, so open/create settings always agree.
//!
//! | service | payload | publishers | subscribers |
//! |---|---|---|---|
//! | `pdc/obs` | [`ObsHeader`] + `[ObsRecord; E·N]` | world | N agents, arbiter |
//! | `pdc/actions` | [`ActionHeader`] + `[ActionRecord; E]` | N agents | world, arbiter |
//! | `pdc/delivery` | [`StepHeader`] + `[DeliveryRecord; E·N]` | arbiter | N agents |
//!
//! Wake-ups are one event service per receiving role (`pdc/wake/agents`,
//! `pdc/wake/world`, `pdc/wake/arbiter`), so each process waits on exactly one listener
//! and then drains all its subscribers. The world does not wake the arbiter: the
//! arbiter reads Obs(t) only after every agent's Action(t), which needed Obs(t) first.

use std::path::Path;

use iceoryx2::node::{Node, NodeCreationFailure};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::{EventCreateError, EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::{event, publish_subscribe};

use crate::config::Config;
pub use crate::error::ServiceError;
use crate::messages::{
    ActionHeader, ActionRecord, DeliveryRecord, ObsHeader, ObsRecord, StepHeader,
};
use crate::role::Role;

pub type Ipc = ipc::Service;
pub type ObsService = publish_subscribe::PortFactory<Ipc, [ObsRecord], ObsHeader>;
pub type ActionService = publish_subscribe::PortFactory<Ipc, [ActionRecord], ActionHeader>;
pub type DeliveryService = publish_subscribe::PortFactory<Ipc, [DeliveryRecord], StepHeader>;
pub type WakeService = event::PortFactory<Ipc>;

/// The iceoryx2 file-name prefix of the deployment writing into `run_dir`: a hash of its
/// canonical path, so two deployments (two run folders) never share a resource, and a
/// rerun into the same folder finds, and cleans, what a crashed run left there.
pub fn deployment_prefix(run_dir: &Path) -> String {
    let path = std::fs::canonicalize(run_dir).unwrap_or_else(|_| run_dir.to_path_buf());
    format!("pdc{:016x}_", fnv1a(path.to_string_lossy().as_bytes()))
}

/// FNV-1a of `bytes`: stable across Rust versions and machines, unlike `DefaultHasher`.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// iceoryx2 config of a deployment: the global defaults with its own prefix.
pub fn iox_config(prefix: &str) -> Result<iceoryx2::config::Config, ServiceError> {
    let mut config = iceoryx2::config::Config::default();
    config.global.prefix = FileName::new(prefix.as_bytes())
        .map_err(|e| ServiceError::iox(format!("prefix {prefix:?}"), e))?;
    // A process leaving must not remove a dead peer's node: every survivor surveys the
    // nodes to name who died, and the slower ones would find the peer gone without a
    // trace ("exited or never started"). `deployctl clean` removes dead nodes once the
    // deployment has stopped; a new node still cleans what a crashed run left.
    config.global.node.cleanup_dead_nodes_on_destruction = false;
    Ok(config)
}

/// Creates a named node of the deployment.
pub fn create_node(iox: &iceoryx2::config::Config, name: &str) -> Result<Node<Ipc>, ServiceError> {
    let node_name =
        NodeName::new(name).map_err(|e| ServiceError::iox(format!("node name {name:?}"), e))?;
    let node = open_retrying(&format!("create node {name}"), || {
        Ok(NodeBuilder::new()
            .name(&node_name)
            .config(iox)
            .create::<Ipc>())
    })?;
    restrict_global_mgmt(iox);
    let _ = ORPHAN_WATCH.set((iox.clone(), parent_pid()));
    Ok(node)
}

/// This process's iceoryx2 config and its parent at node creation, for
/// [`clean_up_if_orphaned`].
static ORPHAN_WATCH: std::sync::OnceLock<(iceoryx2::config::Config, u32)> =
    std::sync::OnceLock::new();

fn parent_pid() -> u32 {
    std::os::unix::process::parent_id()
}

/// Called as a process exits, after its node is gone. When its supervisor died before it
/// (its parent changed), nobody else will clean the deployment: the last process to
/// leave removes dead nodes' resources and iceoryx2's node-counter file (`…global_mgmt`,
/// which iceoryx2 keeps for the next node). Waits up to 0.5 s for peers that are leaving
/// at the same moment (they all got the kernel's SIGTERM together).
pub fn clean_up_if_orphaned() {
    let Some((iox, parent)) = ORPHAN_WATCH.get() else {
        return;
    };
    if parent_pid() == *parent {
        return; // the supervisor is there and cleans at the end
    }
    for _ in 0..10 {
        let mut alive = 0;
        let _ = Node::<Ipc>::list(iox, |node| {
            if matches!(node, iceoryx2::node::NodeState::Alive(_)) {
                alive += 1;
            }
            CallbackProgression::Continue
        });
        if alive == 0 {
            let _ = clean_dead_nodes(iox);
            let prefix = iox.global.prefix.to_string();
            if let Ok(entries) = std::fs::read_dir("/dev/shm") {
                for entry in entries.flatten() {
                    let name = entry.file_name();
                    let name = name.to_string_lossy();
                    if name.starts_with(&prefix) && name.ends_with(".global_mgmt") {
                        let _ = std::fs::remove_file(entry.path());
                    }
                }
            }
            return;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// iceoryx2 0.10 creates its node-counter segment (`PREFIX…global_mgmt` in /dev/shm)
/// world-writable, with no setting to change it (`enable_global_access(true)` in its
/// `GlobalManagementSegment`). The prefix is this deployment's own, so no other user
/// needs it: make it owner-only once it exists. Best effort: a file another user owns
/// (or that is gone) is left as it is.
fn restrict_global_mgmt(iox: &iceoryx2::config::Config) {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let prefix = iox.global.prefix.to_string();
    let Ok(entries) = std::fs::read_dir("/dev/shm") else {
        return;
    };
    // This process's own files are owned by the owner of /proc/self.
    let Ok(me) = std::fs::metadata("/proc/self").map(|m| m.uid()) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if !(name.starts_with(&prefix) && name.ends_with(".global_mgmt")) {
            continue;
        }
        if let Ok(meta) = entry.metadata() {
            if meta.uid() == me && meta.permissions().mode() & 0o077 != 0 {
                let _ =
                    std::fs::set_permissions(entry.path(), std::fs::Permissions::from_mode(0o600));
            }
        }
    }
}

/// Outside observers the services leave room for (nodes and subscribers of every
/// publish-subscribe service): monitors such as `launch/observe.py`, which poll and never
/// publish. A slow one cannot stall the deployment: a subscriber's full buffer drops its
/// oldest sample (iceoryx2's safe overflow), it does not block the publisher.
pub const OBSERVERS: usize = 4;

/// Nodes a host's gateway opens besides its stand-ins (which replace the remote roles'
/// nodes): one per thread, inbound and outbound.
pub const GATEWAY_NODES: usize = 2;

/// The deployment's iceoryx2 config in its run folder, for outside clients
/// (`iceoryx2.config.from_file` in Python, `Config::from_file` in Rust).
pub const IOX_CONFIG_FILE: &str = "iceoryx2.toml";

/// Writes the iceoryx2 config of the deployment in `run_dir` to `run_dir/iceoryx2.toml`
/// (atomically): exactly the config its processes use.
pub fn write_iox_config_file(
    run_dir: &Path,
) -> Result<std::path::PathBuf, crate::error::ProcessError> {
    let config = iox_config(&deployment_prefix(run_dir))?;
    let text = toml::to_string(&config).map_err(|e| {
        crate::error::ProcessError::Protocol(format!("iceoryx2 config as TOML: {e}"))
    })?;
    let path = run_dir.join(IOX_CONFIG_FILE);
    crate::files::atomic_write(&path, text.as_bytes())?;
    Ok(path)
}

/// All services of one deployment.
pub struct Services {
    pub obs: ObsService,
    pub actions: ActionService,
    pub delivery: DeliveryService,
    pub wake_agents: WakeService,
    pub wake_world: WakeService,
    pub wake_arbiter: WakeService,
    n_agents: usize,
}

/// Whether an open-or-create failed only because another process of the deployment was
/// creating (or removing) the same service at that moment: then trying again opens it.
trait CreationRace {
    fn is_creation_race(&self) -> bool;
}

// iceoryx2's open-or-create gives up after its `creation_timeout` (1 s) while another
// process still holds the service in creation, and then reports the *first* error it met,
// which is the open's `DoesNotExist` (iceoryx2 0.10, `service/builder/mod.rs`,
// `open_or_create`): on a loaded machine a creator at nice 19 can take that long.
impl CreationRace for PublishSubscribeOpenOrCreateError {
    fn is_creation_race(&self) -> bool {
        use PublishSubscribeCreateError as Create;
        use PublishSubscribeOpenError as Open;
        match self {
            Self::PublishSubscribeOpenError(e) => matches!(
                e,
                Open::DoesNotExist | Open::HangsInCreation | Open::IsMarkedForDestruction
            ),
            Self::PublishSubscribeCreateError(e) => matches!(
                e,
                Create::AlreadyExists
                    | Create::IsBeingCreatedByAnotherInstance
                    | Create::HangsInCreation
            ),
            Self::SystemInFlux => true,
        }
    }
}

impl CreationRace for EventOpenOrCreateError {
    fn is_creation_race(&self) -> bool {
        use EventCreateError as Create;
        use EventOpenError as Open;
        match self {
            Self::EventOpenError(e) => matches!(
                e,
                Open::DoesNotExist | Open::HangsInCreation | Open::IsMarkedForDestruction
            ),
            Self::EventCreateError(e) => {
                matches!(
                    e,
                    Create::AlreadyExists | Create::IsBeingCreatedByAnotherInstance
                )
            }
            Self::SystemInFlux => true,
        }
    }
}

// A node's id comes from the deployment's node counter (`…global_mgmt`), which the
// first node creates and the others open (iceoryx2 0.10, `unique_id_generator`): a node
// that meets the counter in creation for longer than the `creation_timeout` gets
// `UnableToGenerateUniqueNodeId`. A node's liveness token is a file it creates and then
// locks: one removed in between (only another process's cleanup does that) gives
// `SystemCorrupted`, and a second try makes a new one.
impl CreationRace for NodeCreationFailure {
    fn is_creation_race(&self) -> bool {
        matches!(
            self,
            Self::UnableToGenerateUniqueNodeId | Self::SystemCorrupted
        )
    }
}

/// How long [`open_retrying`] keeps trying through creation races before it gives up.
const OPEN_RETRY_FOR: std::time::Duration = std::time::Duration::from_secs(10);

/// Opens (or creates) a service or a node, trying again for up to [`OPEN_RETRY_FOR`] while
/// another process of the deployment is creating what it needs at the same moment
/// ([`CreationRace`]), which is not a failure; any other error fails at once.
fn open_retrying<T, E: CreationRace + std::fmt::Debug>(
    what: &str,
    mut open: impl FnMut() -> Result<Result<T, E>, ServiceError>,
) -> Result<T, ServiceError> {
    let deadline = std::time::Instant::now() + OPEN_RETRY_FOR;
    loop {
        match open()? {
            Ok(service) => return Ok(service),
            Err(err) => {
                if !err.is_creation_race() || std::time::Instant::now() > deadline {
                    return Err(ServiceError::iox(what, err));
                }
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
        }
    }
}

impl Services {
    /// Opens (or creates) every service, sized for the config's N agents and E instances.
    pub fn open(node: &Node<Ipc>, config: &Config) -> Result<Self, ServiceError> {
        let n = config.n_agents;
        let observers = OBSERVERS;
        // Room for every process of the deployment, a gateway's two nodes (a deployment
        // across hosts) and the observers.
        let max_nodes = n + 2 + GATEWAY_NODES + observers;
        let obs = open_retrying("service pdc/obs", || {
            Ok(node
                .service_builder(&name("pdc/obs")?)
                .publish_subscribe::<[ObsRecord]>()
                .user_header::<ObsHeader>()
                .max_publishers(1) // the world
                .max_subscribers(n + 1 + observers) // N agents, the arbiter, observers
                .subscriber_max_buffer_size(3) // agents hold at most Obs(t); the arbiter Obs(t) and Obs(t+1)
                .history_size(0)
                .max_nodes(max_nodes)
                .open_or_create())
        })?;
        let actions = open_retrying("service pdc/actions", || {
            Ok(node
                .service_builder(&name("pdc/actions")?)
                .publish_subscribe::<[ActionRecord]>()
                .user_header::<ActionHeader>()
                .max_publishers(n) // one per agent
                .max_subscribers(2 + observers) // world, arbiter, observers
                .subscriber_max_buffer_size(2 * n) // at most one step of N samples is unread
                .history_size(0)
                .max_nodes(max_nodes)
                .open_or_create())
        })?;
        let delivery = open_retrying("service pdc/delivery", || {
            Ok(node
                .service_builder(&name("pdc/delivery")?)
                .publish_subscribe::<[DeliveryRecord]>()
                .user_header::<StepHeader>()
                .max_publishers(1) // the arbiter
                .max_subscribers(n + observers) // N agents, observers
                .subscriber_max_buffer_size(2) // the arbiter publishes t+1 only after all acted on t
                .history_size(0)
                .max_nodes(max_nodes)
                .open_or_create())
        })?;
        let wake = |service: &str, notifiers: usize, listeners: usize| {
            open_retrying(&format!("service {service}"), || {
                Ok(node
                    .service_builder(&name(service)?)
                    .event()
                    .max_notifiers(notifiers)
                    .max_listeners(listeners)
                    .max_nodes(max_nodes)
                    .open_or_create())
            })
        };
        Ok(Self {
            obs,
            actions,
            delivery,
            wake_agents: wake("pdc/wake/agents", 2, n)?, // world + arbiter wake N agents
            wake_world: wake("pdc/wake/world", n, 1)?,   // N agents wake the world
            wake_arbiter: wake("pdc/wake/arbiter", n, 1)?, // N agents wake the arbiter
            n_agents: n,
        })
    }

    /// Whether every port of a full deployment is connected: each process waits for this
    /// before its first send, because samples sent before a subscriber exists are gone.
    pub fn all_ports_connected(&self) -> bool {
        self.port_counts()
            .covers(&PortCounts::of(&Role::all(self.n_agents)))
    }

    /// How many ports of each kind the services have now.
    pub fn port_counts(&self) -> PortCounts {
        let obs = self.obs.dynamic_config();
        let actions = self.actions.dynamic_config();
        let delivery = self.delivery.dynamic_config();
        PortCounts {
            obs_publishers: obs.number_of_publishers(),
            obs_subscribers: obs.number_of_subscribers(),
            action_publishers: actions.number_of_publishers(),
            action_subscribers: actions.number_of_subscribers(),
            delivery_publishers: delivery.number_of_publishers(),
            delivery_subscribers: delivery.number_of_subscribers(),
            agent_listeners: self.wake_agents.dynamic_config().number_of_listeners(),
            world_listeners: self.wake_world.dynamic_config().number_of_listeners(),
            arbiter_listeners: self.wake_arbiter.dynamic_config().number_of_listeners(),
        }
    }
}

/// Ports of each kind on a deployment's services: those some roles open (the table in
/// `ports`), or those that exist now ([`Services::port_counts`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PortCounts {
    pub obs_publishers: usize,
    pub obs_subscribers: usize,
    pub action_publishers: usize,
    pub action_subscribers: usize,
    pub delivery_publishers: usize,
    pub delivery_subscribers: usize,
    pub agent_listeners: usize,
    pub world_listeners: usize,
    pub arbiter_listeners: usize,
}

impl PortCounts {
    /// The ports `roles` open between them.
    pub fn of(roles: &[Role]) -> Self {
        let mut c = Self::default();
        for role in roles {
            match role {
                Role::World => {
                    c.obs_publishers += 1;
                    c.action_subscribers += 1;
                    c.world_listeners += 1;
                }
                Role::Arbiter => {
                    c.delivery_publishers += 1;
                    c.action_subscribers += 1;
                    c.obs_subscribers += 1;
                    c.arbiter_listeners += 1;
                }
                Role::Agent(_) => {
                    c.action_publishers += 1;
                    c.obs_subscribers += 1;
                    c.delivery_subscribers += 1;
                    c.agent_listeners += 1;
                }
            }
        }
        c
    }

    /// Whether there are at least as many ports of every kind as in `need`.
    pub fn covers(&self, need: &PortCounts) -> bool {
        self.obs_publishers >= need.obs_publishers
            && self.obs_subscribers >= need.obs_subscribers
            && self.action_publishers >= need.action_publishers
            && self.action_subscribers >= need.action_subscribers
            && self.delivery_publishers >= need.delivery_publishers
            && self.delivery_subscribers >= need.delivery_subscribers
            && self.agent_listeners >= need.agent_listeners
            && self.world_listeners >= need.world_listeners
            && self.arbiter_listeners >= need.arbiter_listeners
    }
}

fn name(s: &str) -> Result<ServiceName, ServiceError> {
    s.try_into()
        .map_err(|e| ServiceError::iox(format!("service name {s:?}"), e))
}

/// Removes the resources of dead nodes under this deployment's prefix. Returns how many
/// dead nodes were cleaned.
pub fn clean_dead_nodes(config: &iceoryx2::config::Config) -> Result<u64, ServiceError> {
    let mut cleaned = 0;
    let mut dead = Vec::new();
    Node::<Ipc>::list(config, |node| {
        if let NodeState::Dead(v) = node {
            dead.push(v);
        }
        CallbackProgression::Continue
    })
    .map_err(|e| ServiceError::iox("Node::list", e))?;
    for view in dead {
        if view.try_remove_stale_resources().is_ok() {
            cleaned += 1;
        }
    }
    Ok(cleaned)
}

#[cfg(test)]
pub(crate) mod tests;
