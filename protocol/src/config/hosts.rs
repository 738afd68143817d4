//! `[hosts.NAME]` and `[gateway]`: which processes run on which machine, and how the
//! machines' gateways reach each other over Zenoh.
//!
//! ```toml
//! [hosts.a]
//! roles = ["world", "arbiter"]
//! listen = "tcp/0.0.0.0:7447"
//! [hosts.b]
//! roles = ["agent:0..3"]        # agents 0, 1 and 2; also "agent:4", "agents"
//! connect = "tcp/10.0.0.1:7447"
//! ```
//!
//! Without `[hosts]` a deployment runs on one machine, as always. With it, every role runs
//! on exactly one host, and `launch/deploy.sh CONFIG --host NAME` starts that host's share
//! and its gateway.

use std::collections::BTreeMap;

use serde::{Deserialize, Deserializer, Serialize};

use super::ConfigError;
use crate::role::Role;

/// One machine of a deployment across hosts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostConfig {
    /// The processes this host runs: `"world"`, `"arbiter"`, `"agent:I"`, `"agent:A..B"`
    /// (agents A to B-1) or `"agents"` (all N).
    pub roles: Vec<String>,
    /// Zenoh endpoints this host's gateway listens on (`"tcp/ADDR:PORT"`): one string or
    /// a list.
    #[serde(default, deserialize_with = "one_or_many")]
    pub listen: Vec<String>,
    /// Zenoh endpoints of other hosts' gateways this one connects to.
    #[serde(default, deserialize_with = "one_or_many")]
    pub connect: Vec<String>,
}

/// `[gateway]`: settings every host's gateway shares.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GatewayConfig {
    /// The deployment's name: every Zenoh key of its gateways starts with `pdc/NAME/`, so
    /// two deployments can share one Zenoh network. Default `"pdc"`.
    #[serde(default = "default_name")]
    pub name: String,
}

fn default_name() -> String {
    "pdc".into()
}

impl Default for GatewayConfig {
    fn default() -> Self {
        Self {
            name: default_name(),
        }
    }
}

fn one_or_many<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<String>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum OneOrMany {
        One(String),
        Many(Vec<String>),
    }
    Ok(match OneOrMany::deserialize(d)? {
        OneOrMany::One(s) => vec![s],
        OneOrMany::Many(v) => v,
    })
}

/// The roles one entry of `roles` names, in a deployment of `n` agents.
pub(crate) fn parse_roles(spec: &str, n: usize) -> Result<Vec<Role>, String> {
    let agent = |text: &str| -> Result<usize, String> {
        let i: usize = text
            .trim()
            .parse()
            .map_err(|_| format!("{text:?} is not an agent number"))?;
        if i >= n {
            return Err(format!("agent {i} does not exist (n_agents = {n})"));
        }
        Ok(i)
    };
    match spec.trim() {
        "world" => Ok(vec![Role::World]),
        "arbiter" => Ok(vec![Role::Arbiter]),
        "agents" => Ok((0..n).map(Role::Agent).collect()),
        other => {
            let Some(rest) = other.strip_prefix("agent:") else {
                return Err(format!(
                    "unknown role {other:?} (roles: \"world\", \"arbiter\", \"agent:I\", \"agent:A..B\", \"agents\")"
                ));
            };
            match rest.split_once("..") {
                Some((a, b)) => {
                    let (a, b) = (agent(a)?, rest_end(b, n)?);
                    if a >= b {
                        return Err(format!("agent range {rest:?} is empty"));
                    }
                    Ok((a..b).map(Role::Agent).collect())
                }
                None => Ok(vec![Role::Agent(agent(rest)?)]),
            }
        }
    }
}

/// The exclusive end of an agent range: at most `n`.
fn rest_end(text: &str, n: usize) -> Result<usize, String> {
    let b: usize = text
        .trim()
        .parse()
        .map_err(|_| format!("{text:?} is not an agent number"))?;
    if b > n {
        return Err(format!(
            "agent range ends at {b}, past the last agent (n_agents = {n})"
        ));
    }
    Ok(b)
}

/// Whether `name` is a non-empty run of ASCII letters, digits, '-' and '_' (safe in a
/// Zenoh key and a file name).
pub fn is_plain_name(name: &str) -> bool {
    !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

/// Checks `[hosts]` against a deployment of `n` agents: every role on exactly one host,
/// every host reachable (it listens or connects), endpoints over TCP.
pub fn validate(hosts: &BTreeMap<String, HostConfig>, n: usize) -> Result<(), ConfigError> {
    let bad = |m: String| Err(ConfigError::Invalid(m));
    if hosts.is_empty() {
        return Ok(());
    }
    if hosts.len() < 2 {
        return bad("[hosts] names one host: a deployment on one machine needs no [hosts] section (remove it), one across machines names at least two".into());
    }
    let mut placed: BTreeMap<Role, &str> = BTreeMap::new();
    for (name, host) in hosts {
        if !is_plain_name(name) {
            return bad(format!(
                "hosts.{name:?}: a host name is letters, digits, '-' and '_'"
            ));
        }
        if host.roles.is_empty() {
            return bad(format!(
                "hosts.{name}.roles is empty: a host runs at least one process"
            ));
        }
        for spec in &host.roles {
            for role in parse_roles(spec, n)
                .map_err(|m| ConfigError::Invalid(format!("hosts.{name}.roles: {m}")))?
            {
                if let Some(other) = placed.insert(role, name) {
                    return bad(format!("{role} is placed on two hosts: {other} and {name}"));
                }
            }
        }
        if host.listen.is_empty() && host.connect.is_empty() {
            return bad(format!(
                "hosts.{name}: neither listen nor connect: its gateway could reach no other host"
            ));
        }
        for endpoint in host.listen.iter().chain(&host.connect) {
            let Some(addr) = endpoint.strip_prefix("tcp/") else {
                return bad(format!(
                    "hosts.{name}: endpoint {endpoint:?}: the gateway speaks Zenoh over TCP (\"tcp/ADDR:PORT\")"
                ));
            };
            if !addr
                .rsplit_once(':')
                .is_some_and(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok())
            {
                return bad(format!(
                    "hosts.{name}: endpoint {endpoint:?} is not \"tcp/ADDR:PORT\""
                ));
            }
        }
    }
    if !hosts.values().any(|h| !h.listen.is_empty()) {
        return bad("[hosts]: no host listens, so no gateway can connect to another".into());
    }
    let missing: Vec<String> = Role::all(n)
        .into_iter()
        .filter(|r| !placed.contains_key(r))
        .map(|r| r.to_string())
        .collect();
    if !missing.is_empty() {
        return bad(format!(
            "[hosts] places no host for {}: every process runs on one host",
            missing.join(", ")
        ));
    }
    Ok(())
}

/// The roles host `name` runs, in `Role` order (None: no such host).
pub fn roles_of(hosts: &BTreeMap<String, HostConfig>, name: &str, n: usize) -> Option<Vec<Role>> {
    let host = hosts.get(name)?;
    let mut roles: Vec<Role> = host
        .roles
        .iter()
        .flat_map(|spec| parse_roles(spec, n).unwrap_or_default())
        .collect();
    roles.sort();
    Some(roles)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn host(roles: &[&str], listen: &[&str], connect: &[&str]) -> HostConfig {
        let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect();
        HostConfig {
            roles: s(roles),
            listen: s(listen),
            connect: s(connect),
        }
    }

    fn two(a: HostConfig, b: HostConfig) -> BTreeMap<String, HostConfig> {
        BTreeMap::from([("a".to_string(), a), ("b".to_string(), b)])
    }

    #[test]
    fn role_entries_name_processes() {
        assert_eq!(parse_roles("world", 3), Ok(vec![Role::World]));
        assert_eq!(
            parse_roles("agent:0..3", 3),
            Ok(vec![Role::Agent(0), Role::Agent(1), Role::Agent(2)])
        );
        assert_eq!(parse_roles("agent:2", 3), Ok(vec![Role::Agent(2)]));
        assert_eq!(
            parse_roles("agents", 2),
            Ok(vec![Role::Agent(0), Role::Agent(1)])
        );
        for (spec, words) in [
            ("agent:3", "agent 3 does not exist (n_agents = 3)"),
            ("agent:0..4", "past the last agent"),
            ("agent:2..2", "is empty"),
            ("agent:x", "not an agent number"),
            ("walker", "unknown role \"walker\""),
        ] {
            let err = parse_roles(spec, 3).unwrap_err();
            assert!(err.contains(words), "{spec}: {err}");
        }
    }

    #[test]
    fn every_role_on_exactly_one_reachable_host() {
        let a = host(&["world", "arbiter"], &["tcp/127.0.0.1:7447"], &[]);
        let b = host(&["agent:0..3"], &[], &["tcp/127.0.0.1:7447"]);
        assert!(validate(&two(a.clone(), b.clone()), 3).is_ok());
        assert_eq!(
            roles_of(&two(a.clone(), b.clone()), "b", 3),
            Some(vec![Role::Agent(0), Role::Agent(1), Role::Agent(2)])
        );
        let cases = [
            (
                two(
                    a.clone(),
                    host(&["agent:0..2"], &[], &["tcp/127.0.0.1:7447"]),
                ),
                "places no host for agent-2",
            ),
            (
                two(a.clone(), host(&["agent:0..3", "world"], &[], &["tcp/h:1"])),
                "world is placed on two hosts: a and b",
            ),
            (
                two(a.clone(), host(&["agents"], &[], &[])),
                "neither listen nor connect",
            ),
            (
                two(a.clone(), host(&["agents"], &[], &["udp/h:1"])),
                "over TCP",
            ),
            (
                two(a.clone(), host(&["agents"], &[], &["tcp/h"])),
                "is not \"tcp/ADDR:PORT\"",
            ),
            (
                two(
                    host(&["world", "arbiter"], &[], &["tcp/h:1"]),
                    host(&["agents"], &[], &["tcp/h:2"]),
                ),
                "no host listens",
            ),
            (
                BTreeMap::from([("a".to_string(), a.clone())]),
                "names one host",
            ),
        ];
        for (hosts, words) in cases {
            let err = validate(&hosts, 3).unwrap_err().to_string();
            assert!(err.contains(words), "{err} lacks {words:?}");
        }
    }
}
