//! Hosts files: which agents of a fleet fly on which host, and where each host is reached.
//!
//! A hosts file sits beside the scenario (`coordinator run SCENARIO --hosts HOSTS`): the same
//! scenario flies on one machine or on several, and a hosts file is about machines, not about
//! the run. Agents that no `[[host]]` names fly on the coordinator's own host.
//!
//! ```toml
//! # Where the coordinator's Zenoh session listens (optional; the coordinator connects to
//! # every host's endpoint, so the hosts need not reach it).
//! listen = ["quic/10.77.0.1:7447"]
//! # The fleet's keys (`coordinator keys`), beside this file: every session is mutual TLS.
//! keys = "fleet-keys"
//!
//! [[host]]
//! name = "b"                        # `coordinator host --name b` runs there
//! endpoint = "quic/10.77.0.2:7447"   # and listens here (`--listen`)
//! agents = [4, 5]
//! cores = [0, 1]                    # optional: the host's cores for its agents
//! ```

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::check::{syntax_error, Checker, ScenarioError, Seg};

/// Whether `endpoint` has the shape of a Zenoh endpoint this project reaches hosts by:
/// `tcp/ADDRESS:PORT` (or `udp`, `tls`, `quic`).
pub fn is_endpoint(endpoint: &str) -> bool {
    const PROTOCOLS: [&str; 4] = ["tcp", "udp", "tls", "quic"];
    let Some((protocol, address)) = endpoint.split_once('/') else {
        return false;
    };
    let Some((host, port)) = address.rsplit_once(':') else {
        return false;
    };
    PROTOCOLS.contains(&protocol) && !host.is_empty() && port.parse::<u16>().is_ok_and(|p| p > 0)
}

/// Whether `name` can name a host: 1 to 32 of `[a-z0-9_-]` (it names Zenoh keys and, on one
/// machine, the host's iceoryx2 domain).
pub fn is_host_name(name: &str) -> bool {
    (1..=32).contains(&name.len())
        && name
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_' || b == b'-')
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHosts {
    #[serde(default)]
    listen: Vec<String>,
    keys: Option<PathBuf>,
    #[serde(default)]
    host: Vec<RawHost>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHost {
    name: String,
    endpoint: String,
    agents: Vec<i64>,
    #[serde(default)]
    cores: Vec<usize>,
}

/// One host other than the coordinator's.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Host {
    pub name: String,
    pub endpoint: String,
    /// Agent ids (from 1), ascending.
    pub agents: Vec<usize>,
    /// The host's cores for its agents, round robin by agent id (empty: not pinned).
    pub cores: Vec<usize>,
}

/// Where a fleet's agents fly.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HostsPlan {
    pub source: PathBuf,
    /// The coordinator's own Zenoh endpoints.
    pub listen: Vec<String>,
    /// The fleet's keys directory (relative paths are the hosts file's): every endpoint is
    /// then `quic/`. `None`: plain TCP, which the coordinator takes only when told it is
    /// insecure.
    pub keys: Option<PathBuf>,
    pub hosts: Vec<Host>,
}

impl HostsPlan {
    /// Read a hosts file for a fleet of `agent_count` agents.
    pub fn load(path: &Path, agent_count: usize) -> Result<HostsPlan, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml(path, &text, agent_count)
    }

    pub fn from_toml(
        path: &Path,
        text: &str,
        agent_count: usize,
    ) -> Result<HostsPlan, ScenarioError> {
        use Seg::{Index, Key};
        let raw: RawHosts = toml::from_str(text).map_err(|e| syntax_error(path, text, &e))?;
        let checker = Checker {
            path,
            text,
            trust_design: false,
        };
        let with_keys = raw.keys.is_some();
        for (index, endpoint) in raw.listen.iter().enumerate() {
            if !is_endpoint(endpoint) {
                return Err(checker.error(
                    &[Key("listen"), Index(index)],
                    format!("`{endpoint}` is not an endpoint: write PROTOCOL/ADDRESS:PORT, e.g. quic/10.77.0.1:7447"),
                ));
            }
            if let Some(problem) = protocol_problem(with_keys, endpoint) {
                return Err(checker.error(&[Key("listen"), Index(index)], problem));
            }
        }
        if raw.host.is_empty() {
            return Err(checker.error(
                &[Key("host")],
                "names no host: add a [[host]] with name, endpoint and agents",
            ));
        }
        let mut placed_on: Vec<Option<&str>> = vec![None; agent_count];
        let mut hosts = Vec::with_capacity(raw.host.len());
        for (index, host) in raw.host.iter().enumerate() {
            let at = |key: &'static str| [Key("host"), Index(index), Key(key)];
            if !is_host_name(&host.name) {
                return Err(checker.error(
                    &at("name"),
                    format!(
                        "`{}` cannot name a host: use 1 to 32 of a-z, 0-9, `_` or `-`",
                        host.name
                    ),
                ));
            }
            if raw.host[..index].iter().any(|h| h.name == host.name) {
                return Err(
                    checker.error(&at("name"), format!("host `{}` is named twice", host.name))
                );
            }
            if !is_endpoint(&host.endpoint) {
                return Err(checker.error(
                    &at("endpoint"),
                    format!(
                        "host `{}`: `{}` is not an endpoint: write PROTOCOL/ADDRESS:PORT, e.g. quic/10.77.0.2:7447",
                        host.name, host.endpoint
                    ),
                ));
            }
            if let Some(problem) = protocol_problem(with_keys, &host.endpoint) {
                return Err(
                    checker.error(&at("endpoint"), format!("host `{}`: {problem}", host.name))
                );
            }
            if host.agents.is_empty() {
                return Err(checker.error(
                    &at("agents"),
                    format!("host `{}` flies no agent", host.name),
                ));
            }
            let agents = host_agents(&checker, &at("agents"), host, agent_count, &mut placed_on)?;
            hosts.push(Host {
                name: host.name.clone(),
                endpoint: host.endpoint.clone(),
                agents,
                cores: host.cores.clone(),
            });
        }
        let beside = path.parent().unwrap_or(Path::new("."));
        Ok(HostsPlan {
            source: path.to_path_buf(),
            listen: raw.listen,
            keys: raw.keys.map(|keys| beside.join(keys)),
            hosts,
        })
    }

    /// The host agent `agent_id` flies on; `None` for the coordinator's own.
    pub fn host_of(&self, agent_id: usize) -> Option<&Host> {
        self.hosts.iter().find(|h| h.agents.contains(&agent_id))
    }

    /// The same hosts with a fleet of `agent_count` agents dealt out evenly in blocks of
    /// consecutive ids, the coordinator's own host first, then each host in the file's order
    /// (the first blocks one larger where the count does not divide); the file's own `agents`
    /// are set aside. A host left without an agent (fewer agents than hosts) is left out. How
    /// `bench fleet --spread-over-hosts` puts fleets of every size of a sweep over the hosts.
    pub fn spread(&self, agent_count: usize) -> HostsPlan {
        let shares = self.hosts.len() + 1;
        let block = |share: usize| {
            let size = agent_count / shares + usize::from(share < agent_count % shares);
            let first = share * (agent_count / shares) + share.min(agent_count % shares) + 1;
            (first..first + size).collect::<Vec<usize>>()
        };
        let hosts = self
            .hosts
            .iter()
            .enumerate()
            .map(|(index, host)| Host {
                agents: block(index + 1),
                ..host.clone()
            })
            .filter(|host| !host.agents.is_empty())
            .collect();
        HostsPlan {
            hosts,
            ..self.clone()
        }
    }
}

/// Why `endpoint` does not fit the file's security: with keys every session is mutual TLS (a
/// `quic/` endpoint); without, `quic/` has no certificate to use.
fn protocol_problem(with_keys: bool, endpoint: &str) -> Option<String> {
    match (with_keys, endpoint.starts_with("quic/")) {
        (true, false) => Some(format!(
            "`{endpoint}` is not a quic/ endpoint: with `keys` every session is mutual TLS"
        )),
        (false, true) => Some(format!(
            "`{endpoint}` is mutual TLS: name the fleet's keys directory with \
             `keys = \"DIR\"` (see `coordinator keys`)"
        )),
        _ => None,
    }
}

/// `host`'s agents (at `key`), sorted: each in the fleet, and on no other host of `placed_on`.
fn host_agents<'a>(
    checker: &Checker,
    key: &[Seg],
    host: &'a RawHost,
    agent_count: usize,
    placed_on: &mut [Option<&'a str>],
) -> Result<Vec<usize>, ScenarioError> {
    let mut agents = Vec::with_capacity(host.agents.len());
    for &agent in &host.agents {
        if agent < 1 || agent as u64 > agent_count as u64 {
            return Err(checker.error(
                key,
                format!(
                    "host `{}`: agent {agent} is not in the fleet (agents 1 to {agent_count})",
                    host.name
                ),
            ));
        }
        let agent = agent as usize;
        if let Some(other) = placed_on[agent - 1] {
            return Err(checker.error(
                key,
                format!(
                    "agent {agent} is placed on host `{other}` and on host `{}`",
                    host.name
                ),
            ));
        }
        placed_on[agent - 1] = Some(&host.name);
        agents.push(agent);
    }
    agents.sort_unstable();
    Ok(agents)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str) -> Result<HostsPlan, String> {
        HostsPlan::from_toml(Path::new("hosts.toml"), text, 5).map_err(|e| e.to_string())
    }

    #[test]
    fn spread_deals_every_agent_once_in_consecutive_blocks() {
        let plan = read(
            "[[host]]\nname = \"b\"\nendpoint = \"tcp/10.77.0.2:7447\"\nagents = [5]\n\
             [[host]]\nname = \"c\"\nendpoint = \"tcp/10.77.0.3:7447\"\nagents = [4]\n",
        )
        .expect("valid");
        let agents = |plan: &HostsPlan| -> Vec<Vec<usize>> {
            plan.hosts.iter().map(|h| h.agents.clone()).collect()
        };
        // 64 over the coordinator's host and two more: 22, 21, 21.
        let spread = plan.spread(64);
        assert_eq!(
            agents(&spread),
            [(23..=43).collect::<Vec<_>>(), (44..=64).collect()]
        );
        assert_eq!(spread.hosts[0].name, "b");
        assert_eq!(agents(&plan.spread(6)), [vec![3, 4], vec![5, 6]]);
        // Fewer agents than hosts: the last host flies none and is left out.
        let two = plan.spread(2);
        assert_eq!(agents(&two), [vec![2]]);
        assert_eq!(two.hosts[0].name, "b");
    }

    #[test]
    fn a_hosts_file_places_agents() {
        let plan = read(
            "listen = [\"tcp/10.77.0.1:7447\"]\n[[host]]\nname = \"b\"\nendpoint = \"tcp/10.77.0.2:7447\"\nagents = [5, 4]\n",
        )
        .expect("valid");
        assert_eq!(plan.hosts[0].agents, [4, 5]);
        assert_eq!(plan.host_of(4).map(|h| h.name.as_str()), Some("b"));
        assert_eq!(plan.host_of(1), None);
    }

    #[test]
    fn mistakes_are_named_with_their_line() {
        let twice = read(
            "[[host]]\nname = \"b\"\nendpoint = \"tcp/10.0.0.2:7447\"\nagents = [4]\n\n[[host]]\nname = \"c\"\nendpoint = \"tcp/10.0.0.3:7447\"\nagents = [4, 5]\n",
        )
        .expect_err("agent 4 twice");
        assert_eq!(
            twice,
            "hosts.toml:9: `host[1].agents`: agent 4 is placed on host `b` and on host `c`"
        );
        let outside =
            read("[[host]]\nname = \"b\"\nendpoint = \"tcp/10.0.0.2:7447\"\nagents = [6]\n")
                .expect_err("agent 6");
        assert!(
            outside.contains("hosts.toml:4") && outside.contains("agents 1 to 5"),
            "{outside}"
        );
        let endpoint = read("[[host]]\nname = \"b\"\nendpoint = \"10.0.0.2:7447\"\nagents = [4]\n")
            .expect_err("no protocol");
        assert!(
            endpoint.contains("hosts.toml:3") && endpoint.contains("PROTOCOL/ADDRESS:PORT"),
            "{endpoint}"
        );
        let name =
            read("[[host]]\nname = \"Host B\"\nendpoint = \"tcp/10.0.0.2:7447\"\nagents = [4]\n")
                .expect_err("bad name");
        assert!(name.contains("hosts.toml:2"), "{name}");
        let unknown = read(
            "[[host]]\nname = \"b\"\nendpoint = \"tcp/10.0.0.2:7447\"\nagents = [4]\nagent = 3\n",
        )
        .expect_err("unknown key");
        assert!(unknown.contains("agent"), "{unknown}");
        assert!(read("listen = []\n")
            .expect_err("no host")
            .contains("names no host"));
    }

    #[test]
    fn endpoints_are_checked_for_shape() {
        assert!(is_endpoint("tcp/10.0.0.2:7447"));
        assert!(is_endpoint("udp/[::1]:7447"));
        assert!(!is_endpoint("10.0.0.2:7447"));
        assert!(!is_endpoint("tcp/10.0.0.2"));
        assert!(!is_endpoint("tcp/:7447"));
        assert!(!is_endpoint("carrier-pigeon/10.0.0.2:7447"));
        assert!(!is_endpoint("tcp/10.0.0.2:99999"));
    }

    #[test]
    fn keys_make_every_endpoint_mutual_tls() {
        let plan = read(
            "keys = \"k\"\nlisten = [\"quic/10.77.0.1:7447\"]\n[[host]]\nname = \"b\"\nendpoint = \"quic/10.77.0.2:7447\"\nagents = [4]\n",
        )
        .expect("a secure hosts file");
        assert_eq!(plan.keys.as_deref(), Some(Path::new("k")));
        let plain = read(
            "keys = \"k\"\n[[host]]\nname = \"b\"\nendpoint = \"tcp/10.77.0.2:7447\"\nagents = [4]\n",
        )
        .expect_err("tcp with keys");
        assert!(
            plain.contains("hosts.toml:4") && plain.contains("not a quic/ endpoint"),
            "{plain}"
        );
        let keyless = read(
            "listen = [\"quic/10.77.0.1:7447\"]\n[[host]]\nname = \"b\"\nendpoint = \"tcp/10.77.0.2:7447\"\nagents = [4]\n",
        )
        .expect_err("tls without keys");
        assert!(
            keyless.contains("hosts.toml:1") && keyless.contains("keys = \"DIR\""),
            "{keyless}"
        );
    }
}
