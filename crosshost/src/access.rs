//! What each member of a fleet may do on the others' sessions: Zenoh's access control, bound to
//! the common names of the fleet's certificates (see [`crate::keys`]). Mutual TLS keeps out
//! every process without a certificate of the fleet's CA; these rules keep a member with one to
//! its own part.
//!
//! The coordinator's session is the fleet's router: hosts connect to it only, never to each
//! other. So:
//! - a host process lets in the coordinator only: no other member (another host's certificate)
//!   gets an answer to a control word, a sample into a service or a declaration through;
//! - the coordinator lets each host in under its own certificate name, with rules of its own
//!   (`coordinator_rules`); a certificate of the fleet's CA under a name the hosts file does
//!   not give gets nothing.
//!
//! Zenoh's default is then `deny`: what no rule allows is dropped (and logged by Zenoh).

use serde_json::{json, Value};

use crate::keys::Member;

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

/// The coordinator's rules: each of `hosts` (by name) is let in under its own certificate
/// name; any other member of the fleet's CA gets nothing.
pub fn coordinator_rules(hosts: &[String]) -> Value {
    let subjects: Vec<Value> = hosts
        .iter()
        .map(|name| subject(&format!("host-{name}"), &Member::Host(name.clone())))
        .collect();
    let ids: Vec<String> = hosts.iter().map(|name| format!("host-{name}")).collect();
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": [allow_everything("hosts-everything")],
        "subjects": subjects,
        "policies": [{"rules": ["hosts-everything"], "subjects": ids}],
    })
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
        let coordinator = coordinator_rules(&["b".to_string(), "c".to_string()]);
        assert_eq!(
            coordinator["subjects"][1]["cert_common_names"][0],
            "quadfleet-host-c"
        );
        assert_eq!(coordinator["policies"][0]["subjects"][1], "host-c");
        zenoh_takes(&coordinator);
    }
}
