//! What one host's gateway mirrors, decided from the config alone (no IPC): which roles
//! are here and which are remote, which samples leave this host, the Zenoh keys and the
//! Zenoh session's config.
//!
//! Every remote role gets a stand-in on this host: the ports that role would open (the
//! table in `protocol::ports`), so that the local processes see a whole deployment, and
//! a node of its name (a `gateway stand-in` child process), so that their liveness
//! surveys find it, dead when it died.

use protocol::config::ConfigError;
use protocol::peers::Role;
use protocol::Config;

use crate::Failure;

/// A service whose samples cross hosts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Kind {
    Obs,
    Actions,
    Delivery,
}

impl Kind {
    pub const ALL: [Kind; 3] = [Kind::Obs, Kind::Actions, Kind::Delivery];

    pub fn name(self) -> &'static str {
        match self {
            Kind::Obs => "obs",
            Kind::Actions => "actions",
            Kind::Delivery => "delivery",
        }
    }

    pub fn from_name(name: &str) -> Option<Kind> {
        Kind::ALL.into_iter().find(|k| k.name() == name)
    }

    /// Whether `role` publishes on this service (an action sample: every agent).
    pub fn published_by(self, role: Role) -> bool {
        matches!(
            (self, role),
            (Kind::Obs, Role::World)
                | (Kind::Delivery, Role::Arbiter)
                | (Kind::Actions, Role::Agent(_))
        )
    }

    /// Whether `role` subscribes to this service.
    pub fn read_by(self, role: Role) -> bool {
        match self {
            Kind::Obs => matches!(role, Role::Arbiter | Role::Agent(_)),
            Kind::Actions => matches!(role, Role::World | Role::Arbiter),
            Kind::Delivery => matches!(role, Role::Agent(_)),
        }
    }
}

/// One host's share of a deployment across hosts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Plan {
    pub host: String,
    /// The other hosts of `[hosts]`.
    pub others: Vec<String>,
    /// The roles this host runs.
    pub local: Vec<Role>,
    /// The roles the other hosts run, with their host.
    pub remote: Vec<(Role, String)>,
}

impl Plan {
    /// The plan of host `host` (an error names the hosts there are).
    pub fn new(config: &Config, host: &str) -> Result<Self, ConfigError> {
        if config.hosts.is_empty() {
            return Err(ConfigError::Invalid("the config has no [hosts] section: a gateway links the hosts of a deployment across machines".into()));
        }
        let local = config.roles_on(host).ok_or_else(|| {
            ConfigError::Invalid(format!(
                "no host {host:?} in [hosts] (hosts: {})",
                config.hosts.keys().cloned().collect::<Vec<_>>().join(", ")
            ))
        })?;
        let others: Vec<String> = config
            .hosts
            .keys()
            .filter(|h| *h != host)
            .cloned()
            .collect();
        let remote = others
            .iter()
            .flat_map(|h| {
                config
                    .roles_on(h)
                    .unwrap_or_default()
                    .into_iter()
                    .map(move |r| (r, h.clone()))
            })
            .collect();
        Ok(Self {
            host: host.to_string(),
            others,
            local,
            remote,
        })
    }

    pub fn remote_roles(&self) -> Vec<Role> {
        self.remote.iter().map(|(r, _)| *r).collect()
    }

    pub fn host_of(&self, role: Role) -> Option<&str> {
        if self.local.contains(&role) {
            return Some(&self.host);
        }
        self.remote
            .iter()
            .find(|(r, _)| *r == role)
            .map(|(_, h)| h.as_str())
    }

    /// Whether samples of `kind` published here must leave: some remote role reads them
    /// and some local role publishes them.
    pub fn sends(&self, kind: Kind) -> bool {
        self.local.iter().any(|&r| kind.published_by(r))
            && self.remote.iter().any(|&(r, _)| kind.read_by(r))
    }

    /// Whether samples of `kind` arrive from other hosts: some remote role publishes them
    /// and some local role reads them.
    pub fn receives(&self, kind: Kind) -> bool {
        self.remote.iter().any(|&(r, _)| kind.published_by(r))
            && self.local.iter().any(|&r| kind.read_by(r))
    }
}

/// The Zenoh keys of a deployment named `name`: `pdc/NAME/...`.
#[derive(Debug, Clone)]
pub struct Keys {
    root: String,
}

impl Keys {
    pub fn new(name: &str) -> Self {
        Self {
            root: format!("pdc/{name}"),
        }
    }

    /// Samples of `kind` that `host` publishes.
    pub fn data(&self, host: &str, kind: Kind) -> String {
        format!("{}/data/{host}/{}", self.root, kind.name())
    }

    /// Every host's samples.
    pub fn all_data(&self) -> String {
        format!("{}/data/*/*", self.root)
    }

    /// Liveliness token of a host whose gateway is ready (its local processes' ports
    /// exist and it subscribes), for the config of hash `hash`.
    pub fn host_token(&self, host: &str, hash: &str) -> String {
        format!("{}/live/host/{host}/{hash}", self.root)
    }

    /// Liveliness token of `role`, alive on `host`.
    pub fn role_token(&self, host: &str, role: Role) -> String {
        format!("{}/live/role/{host}/{role}", self.root)
    }

    pub fn all_tokens(&self) -> String {
        format!("{}/live/**", self.root)
    }

    /// Put once when `role` on `host` ended (`died`: crashed, killed; else exited),
    /// before its token goes: a token that goes without it went with its host.
    pub fn ended(&self, host: &str, role: Role, died: bool) -> String {
        let how = if died { "died" } else { "exited" };
        format!("{}/ended/{host}/{role}/{how}", self.root)
    }

    pub fn all_ended(&self) -> String {
        format!("{}/ended/*/*/*", self.root)
    }

    /// What a key under this deployment names.
    pub fn parse(&self, key: &str) -> Option<Key> {
        let rest = key.strip_prefix(&self.root)?.strip_prefix('/')?;
        let parts: Vec<&str> = rest.split('/').collect();
        match parts.as_slice() {
            ["data", host, kind] => Some(Key::Data(host.to_string(), Kind::from_name(kind)?)),
            ["live", "host", host, hash] => Some(Key::Host(host.to_string(), hash.to_string())),
            ["live", "role", host, role] => Some(Key::Role(host.to_string(), parse_role(role)?)),
            ["ended", host, role, how] => Some(Key::Ended(
                host.to_string(),
                parse_role(role)?,
                match *how {
                    "died" => true,
                    "exited" => false,
                    _ => return None,
                },
            )),
            _ => None,
        }
    }
}

/// A parsed key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Key {
    Data(String, Kind),
    Host(String, String),
    Role(String, Role),
    /// A role ended on a host: died (true) or exited.
    Ended(String, Role, bool),
}

/// A role from its node name (`world`, `arbiter`, `agent-3`).
pub fn parse_role(name: &str) -> Option<Role> {
    match name {
        "world" => Some(Role::World),
        "arbiter" => Some(Role::Arbiter),
        _ => name.strip_prefix("agent-")?.parse().ok().map(Role::Agent),
    }
}

/// A stable hash of the config text (FNV-1a): two hosts started from different configs
/// (or overrides) refuse to link.
pub fn config_hash(config: &Config) -> String {
    format!(
        "{:016x}",
        protocol::services::fnv1a(config.to_toml().as_bytes())
    )
}

/// The Zenoh config of host `plan.host`: peer mode, no multicast scouting (only the
/// configured endpoints), and a lease past `peer_silence_s`, so that a partition the
/// processes would survive does not end the link first.
pub(crate) fn zenoh_config(config: &Config, plan: &Plan) -> Result<zenoh::Config, Failure> {
    let host = &config.hosts[&plan.host];
    let list = |v: &[String]| {
        format!(
            "[{}]",
            v.iter()
                .map(|e| format!("{e:?}"))
                .collect::<Vec<_>>()
                .join(",")
        )
    };
    let lease_ms = ((config.timeouts.peer_silence_s + 5.0) * 1000.0) as u64;
    let mut z = zenoh::Config::default();
    for (key, value) in [
        ("mode", "\"peer\"".to_string()),
        ("listen/endpoints", list(&host.listen)),
        ("connect/endpoints", list(&host.connect)),
        ("scouting/multicast/enabled", "false".into()),
        ("transport/link/tx/lease", lease_ms.to_string()),
        // Retry quickly: the other host may start a moment later.
        (
            "connect/retry",
            "{period_init_ms: 100, period_max_ms: 500, period_increase_factor: 2}".into(),
        ),
    ] {
        z.insert_json5(key, &value)
            .map_err(|e| Failure::zenoh(&format!("config {key} = {value}"), e))?;
    }
    Ok(z)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(hosts: &str) -> Config {
        let text = format!(
            "env = \"coverage\"\nn_agents = 3\nsteps = 10\nmethod = \"priority\"\nslots = 1\n{hosts}"
        );
        Config::from_toml(&text, "test", &[]).unwrap()
    }

    const SPLIT: &str = "[hosts.a]\nroles = [\"world\", \"arbiter\"]\nlisten = \"tcp/127.0.0.1:7447\"\n[hosts.b]\nroles = [\"agent:0..3\"]\nconnect = \"tcp/127.0.0.1:7447\"\n";

    #[test]
    fn world_and_arbiter_here_agents_there() {
        let c = config(SPLIT);
        let a = Plan::new(&c, "a").unwrap();
        assert_eq!(a.local, vec![Role::World, Role::Arbiter]);
        assert_eq!(a.others, vec!["b".to_string()]);
        assert_eq!(
            a.remote_roles(),
            vec![Role::Agent(0), Role::Agent(1), Role::Agent(2)]
        );
        // Observations and deliveries leave a; actions arrive.
        assert!(a.sends(Kind::Obs) && a.sends(Kind::Delivery) && !a.sends(Kind::Actions));
        assert!(a.receives(Kind::Actions) && !a.receives(Kind::Obs) && !a.receives(Kind::Delivery));
        let b = Plan::new(&c, "b").unwrap();
        assert!(b.sends(Kind::Actions) && !b.sends(Kind::Obs));
        assert!(b.receives(Kind::Obs) && b.receives(Kind::Delivery));
        assert_eq!(b.host_of(Role::World), Some("a"));
        let err = Plan::new(&c, "c").unwrap_err().to_string();
        assert!(
            err.contains("no host \"c\" in [hosts] (hosts: a, b)"),
            "{err}"
        );
        let err = Plan::new(&config(""), "a").unwrap_err().to_string();
        assert!(err.contains("no [hosts] section"), "{err}");
    }

    #[test]
    fn a_host_with_an_agent_beside_the_world_sends_its_actions_to_the_arbiter() {
        let c = config("[hosts.a]\nroles = [\"world\", \"agent:0\"]\nlisten = \"tcp/127.0.0.1:7447\"\n[hosts.b]\nroles = [\"arbiter\", \"agent:1..3\"]\nconnect = \"tcp/127.0.0.1:7447\"\n");
        let a = Plan::new(&c, "a").unwrap();
        assert!(a.sends(Kind::Actions) && a.sends(Kind::Obs) && !a.sends(Kind::Delivery));
        assert!(a.receives(Kind::Actions) && a.receives(Kind::Delivery));
    }

    #[test]
    fn keys_name_what_they_carry() {
        let k = Keys::new("exp1");
        assert_eq!(k.data("a", Kind::Obs), "pdc/exp1/data/a/obs");
        assert_eq!(
            k.parse("pdc/exp1/data/b/actions"),
            Some(Key::Data("b".into(), Kind::Actions))
        );
        assert_eq!(
            k.parse(&k.role_token("b", Role::Agent(2))),
            Some(Key::Role("b".into(), Role::Agent(2)))
        );
        assert_eq!(
            k.parse(&k.host_token("a", "00ff")),
            Some(Key::Host("a".into(), "00ff".into()))
        );
        assert_eq!(
            k.parse(&k.ended("b", Role::Arbiter, true)),
            Some(Key::Ended("b".into(), Role::Arbiter, true))
        );
        assert_eq!(
            k.parse(&k.ended("b", Role::Agent(0), false)),
            Some(Key::Ended("b".into(), Role::Agent(0), false))
        );
        assert_eq!(k.parse("pdc/other/data/b/obs"), None);
        assert_eq!(k.parse("pdc/exp1/data/b/weather"), None);
        assert_eq!(parse_role("agent-x"), None);
    }

    #[test]
    fn the_config_hash_tells_configs_apart() {
        assert_eq!(config_hash(&config(SPLIT)), config_hash(&config(SPLIT)));
        let other = config(&format!("seed = 7\n{SPLIT}"));
        assert_ne!(config_hash(&config(SPLIT)), config_hash(&other));
    }
}
