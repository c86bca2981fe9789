//! What each member of a fleet may do on the others' sessions: Zenoh's access control, bound to
//! the common names of the fleet's certificates (see [`crate::keys`]). Mutual TLS keeps out
//! every process without a certificate of the fleet's CA; these rules keep a member with one to
//! its own part.
//!
//! The coordinator's session is the fleet's router: hosts connect to it only, never to each
//! other. So:
//! - a host process lets in the coordinator only: no other member (another host's certificate)
//!   gets an answer to a control word, a sample into a service or a declaration through;
//! - the coordinator lets each host in under its own certificate name, to publish only the
//!   states and record rows of the agents it flies ([`coordinator_rules`]); a certificate of
//!   the fleet's CA under a name the hosts file does not give gets nothing.
//!
//! Zenoh's default is then `deny`: what no rule allows is dropped (and logged by Zenoh).

use serde_json::{json, Value};

use crate::keys::Member;
use crate::states;

/// Every kind of message Zenoh's access control knows.
const EVERY_MESSAGE: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
];

/// A rule letting `subjects` do everything, both ways, on every key.
fn allow_everything(rule_id: &str) -> Value {
    json!({
        "id": rule_id,
        "messages": EVERY_MESSAGE,
        "flows": ["egress", "ingress"],
        "permission": "allow",
        "key_exprs": ["**"],
    })
}

fn subject(id: &str, member: &Member) -> Value {
    json!({
        "id": id,
        "cert_common_names": [member.common_name()],
        "link_protocols": ["quic"],
    })
}

/// A host process's rules: the fleet's coordinator may do everything, nobody else anything.
pub fn host_rules() -> Value {
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": [allow_everything("coordinator-everything")],
        "subjects": [subject("coordinator", &Member::Coordinator)],
        "policies": [{"rules": ["coordinator-everything"], "subjects": ["coordinator"]}],
    })
}

/// A host as the coordinator's rules see it: its name and the agents it flies.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HostAgents {
    pub name: String,
    pub agents: Vec<usize>,
}

/// The Zenoh keys the link carries the samples of iceoryx2 service `service` on: the carrier's
/// `iox2/v1/channel/<service hash>/<type fingerprint>` (iceoryx2-integrations-zenoh-link-
/// carrier 0.10), the hash being iceoryx2's own of the name.
pub fn channel_key(service: &str) -> Result<String, AccessError> {
    use iceoryx2::service::messaging_pattern::MessagingPattern;
    use iceoryx2::service::service_hash::ServiceHash;
    use iceoryx2::service::Service;
    let name =
        iceoryx2::prelude::ServiceName::new(service).map_err(|_| AccessError::ServiceName {
            service: service.to_string(),
        })?;
    let hash = ServiceHash::new::<<runtime::transport::Ipc as Service>::ServiceNameHasher>(
        &name,
        MessagingPattern::PublishSubscribe,
    );
    Ok(format!("iox2/v1/channel/{}/*", hash.as_str()))
}

/// Why the rules could not be written.
#[derive(Debug, thiserror::Error)]
pub enum AccessError {
    #[error("`{service}` is not an iceoryx2 service name")]
    ServiceName { service: String },
}

/// The coordinator's rules for `fleet`: each of `hosts` is let in under its own certificate
/// name and may publish only its agents' states (frames on its own key) and record rows (into
/// what the link carries), hear the other hosts' state frames, answer and report as itself
/// (`quadfleet-host/<its name>/...`), take part in the link's discovery, and ask whether the fleet's coordinator is there; everything
/// may go out to it (the coordinator routes the other hosts' states to it). Any other member of
/// the fleet's CA gets nothing.
pub fn coordinator_rules(fleet: &str, hosts: &[HostAgents]) -> Result<Value, AccessError> {
    use ipc_types::names;
    let discovery = json!({
        "id": "link-discovery",
        "messages": ["declare_subscriber", "declare_queryable", "query", "reply",
                     "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"],
        "flows": ["ingress"],
        "permission": "allow",
        "key_exprs": ["iox2/v1/**"],
    });
    let coordinator_watch = json!({
        "id": "coordinator-watch",
        "messages": ["declare_liveliness_subscriber", "liveliness_query"],
        "flows": ["ingress"],
        "permission": "allow",
        "key_exprs": [format!("quadfleet-fleet/{fleet}/**")],
    });
    let to_hosts = json!({
        "id": "to-hosts",
        "messages": EVERY_MESSAGE,
        "flows": ["egress"],
        "permission": "allow",
        "key_exprs": ["**"],
    });
    let mut rules = vec![discovery, coordinator_watch, to_hosts];
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    let records = channel_key(&names::records(fleet))?;
    // Every host hears the state frames of the others (routed by the coordinator).
    rules.push(json!({
        "id": "state-frames",
        "messages": ["declare_subscriber"],
        "flows": ["ingress"],
        "permission": "allow",
        "key_exprs": [states::every_frame_key(fleet)],
    }));
    for host in hosts {
        let subject_id = format!("host-{}", host.name);
        // Its record rows into the link's channel, its agents' states in frames on its own key
        // (whose states are checked against the hosts file by the coordinator's bridge).
        let publishes = vec![
            records.clone(),
            states::frame_key(fleet, &states::Sender::Host(host.name.clone())),
        ];
        rules.push(json!({
            "id": format!("{subject_id}-publishes"),
            "messages": ["put"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": publishes,
        }));
        rules.push(json!({
            "id": format!("{subject_id}-control"),
            "messages": ["put", "declare_queryable", "reply", "liveliness_token",
                         "liveliness_query"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [format!("quadfleet-host/{}/**", host.name)],
        }));
        subjects.push(subject(&subject_id, &Member::Host(host.name.clone())));
        policies.push(json!({
            "rules": [format!("{subject_id}-publishes"), format!("{subject_id}-control"),
                      "link-discovery", "coordinator-watch", "state-frames", "to-hosts"],
            "subjects": [subject_id],
        }));
    }
    Ok(json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The rules as Zenoh reads them: a session opens with them (a rule Zenoh does not take
    /// fails the open).
    fn zenoh_takes(access: &Value) {
        let mut config = zenoh::Config::default();
        config
            .insert_json5("access_control", &access.to_string())
            .expect("Zenoh reads the rules");
    }

    #[test]
    fn the_rules_name_the_fleets_certificates_and_deny_the_rest() {
        let host = host_rules();
        assert_eq!(host["default_permission"], "deny");
        assert_eq!(
            host["subjects"][0]["cert_common_names"][0],
            "quadfleet-coordinator"
        );
        zenoh_takes(&host);
        let hosts = [
            HostAgents {
                name: "b".to_string(),
                agents: vec![4, 5],
            },
            HostAgents {
                name: "c".to_string(),
                agents: vec![3],
            },
        ];
        let coordinator = coordinator_rules("case2", &hosts).expect("rules");
        assert_eq!(
            coordinator["subjects"][1]["cert_common_names"][0],
            "quadfleet-host-c"
        );
        assert_eq!(coordinator["policies"][1]["subjects"][0], "host-c");
        // Host c publishes the records and its own state frames, not host b's.
        let c_publishes = coordinator["rules"]
            .as_array()
            .expect("rules")
            .iter()
            .find(|rule| rule["id"] == "host-c-publishes")
            .expect("host c's rule")["key_exprs"]
            .clone();
        let records = channel_key(&ipc_types::names::records("case2")).expect("key");
        assert_eq!(
            c_publishes,
            json!([records, "quadfleet-states/case2/host-c"])
        );
        zenoh_takes(&coordinator);
    }
}
