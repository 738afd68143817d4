//! The processes of a deployment by role: world, arbiter, agent i. A leaf module: the
//! config places roles on hosts and the peers survey them by it.

use std::fmt;

/// A process of a deployment, named as its iceoryx2 node is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Role {
    World,
    Arbiter,
    Agent(usize),
}

impl Role {
    /// The node name this role's process registers.
    pub fn node_name(self) -> String {
        self.to_string()
    }

    /// Every process of a deployment of N agents.
    pub fn all(n_agents: usize) -> Vec<Role> {
        let mut roles = vec![Role::World, Role::Arbiter];
        roles.extend((0..n_agents).map(Role::Agent));
        roles
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Role::World => write!(f, "world"),
            Role::Arbiter => write!(f, "arbiter"),
            Role::Agent(i) => write!(f, "agent-{i}"),
        }
    }
}
