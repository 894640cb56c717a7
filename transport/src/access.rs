//! Zenoh's access control for a server: what each rig's certificate may do, as zenoh's own
//! ACL (`access_control` in its configuration) enforces it on every link, before a message
//! reaches the server's code.
//!
//! Rig X's certificate (common name `rig/X/<generation>`) may, towards the server:
//! - put on `vrgps/rig/X/headset/**` and `vrgps/rig/X/camera/**` (its streams);
//! - query `vrgps/rig/X/clock` (clock sync);
//! - subscribe to `vrgps/rig/X/server/**` (its acks, recording state and rejections, for a
//!   headset client on zenoh);
//!
//! and receive from the server only the replies to its clock queries, the puts on its own
//! `server/**` keys, and the server's declarations (that it subscribes to rigs' streams and
//! answers clock queries, which carry no data). Nothing else, in either direction: the
//! default is deny, and a certificate the list does not name (another lab's, a rotated
//! rig's older generation) may do nothing. Trusted servers (a hub, the lab's tools) may do
//! everything.

use serde_json::{Value, json};

/// A rig and the common name its current certificate carries.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RigIdentity {
    /// The rig id.
    pub rig: String,
    /// Its certificate's common name (`rig/<rig>/<generation>`).
    pub common_name: String,
}

/// The access control of a server's zenoh session.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AccessControl {
    rigs: Vec<RigIdentity>,
    trusted_servers: Vec<String>,
}

impl AccessControl {
    /// For these rigs and these trusted servers' common names.
    pub fn new(rigs: Vec<RigIdentity>, trusted_servers: Vec<String>) -> Self {
        AccessControl { rigs, trusted_servers }
    }

    /// Zenoh's `access_control` configuration.
    pub fn to_json(&self) -> Value {
        let mut rules = vec![rule(
            "server-declarations",
            &["declare_subscriber", "declare_queryable"],
            "egress",
            &["vrgps/rig/*/headset/*", "vrgps/rig/*/camera/*", "vrgps/rig/*/clock"],
        )];
        let mut subjects = Vec::new();
        let mut policies = Vec::new();
        for (k, identity) in self.rigs.iter().enumerate() {
            let rig = &identity.rig;
            let id = |what: &str| format!("rig{k}-{what}");
            let (headset, camera) =
                (format!("vrgps/rig/{rig}/headset/**"), format!("vrgps/rig/{rig}/camera/**"));
            let (clock, answers) =
                (format!("vrgps/rig/{rig}/clock"), format!("vrgps/rig/{rig}/server/**"));
            let own = [
                rule(&id("put"), &["put"], "ingress", &[&headset, &camera]),
                rule(&id("clock"), &["query"], "ingress", &[&clock]),
                rule(&id("clock-reply"), &["reply"], "egress", &[&clock]),
                rule(&id("answers"), &["declare_subscriber"], "ingress", &[&answers]),
                rule(&id("answers-out"), &["put"], "egress", &[&answers]),
            ];
            let mut names = vec![Value::from("server-declarations")];
            names.extend(own.iter().map(|r| r["id"].clone()));
            rules.extend(own);
            subjects
                .push(json!({ "id": id("subject"), "cert_common_names": [identity.common_name] }));
            policies
                .push(json!({ "id": id("policy"), "rules": names, "subjects": [id("subject")] }));
        }
        if !self.trusted_servers.is_empty() {
            let everything = [
                "put",
                "delete",
                "declare_subscriber",
                "query",
                "reply",
                "declare_queryable",
                "liveliness_token",
                "liveliness_query",
                "declare_liveliness_subscriber",
            ];
            let mut all = rule("trusted-all", &everything, "ingress", &["**"]);
            all["flows"] = json!(["ingress", "egress"]);
            rules.push(all);
            subjects.push(json!({ "id": "trusted", "cert_common_names": self.trusted_servers }));
            policies.push(json!({ "id": "trusted-policy", "rules": ["trusted-all"], "subjects": ["trusted"] }));
        }
        json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        })
    }
}

/// One allow rule of zenoh's ACL: these messages, in this flow, on these keys.
fn rule(id: &str, messages: &[&str], flow: &str, key_exprs: &[&str]) -> Value {
    json!({
        "id": id,
        "messages": messages,
        "flows": [flow],
        "permission": "allow",
        "key_exprs": key_exprs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_rig_gets_its_own_keys_and_nothing_is_the_default() {
        let access = AccessControl::new(
            vec![
                RigIdentity { rig: "rig-1".into(), common_name: "rig/rig-1/1".into() },
                RigIdentity { rig: "rig-2".into(), common_name: "rig/rig-2/3".into() },
            ],
            vec!["server/hub".into()],
        );
        let v = access.to_json();
        assert_eq!(v["default_permission"], "deny");
        let text = v.to_string();
        assert!(text.contains("vrgps/rig/rig-1/headset/**") && text.contains("rig/rig-2/3"));
        // Every policy names rules and subjects that exist.
        let ids = |k: &str| -> Vec<String> {
            v[k].as_array().expect(k).iter().map(|r| r["id"].as_str().expect("id").into()).collect()
        };
        let (rules, subjects) = (ids("rules"), ids("subjects"));
        for p in v["policies"].as_array().expect("policies") {
            for r in p["rules"].as_array().expect("rules") {
                assert!(rules.contains(&r.as_str().expect("rule").to_owned()), "{r}");
            }
            for s in p["subjects"].as_array().expect("subjects") {
                assert!(subjects.contains(&s.as_str().expect("subject").to_owned()), "{s}");
            }
        }
    }
}
