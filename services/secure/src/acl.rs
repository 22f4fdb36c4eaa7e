//! Access control at the router, generated from one table.
//!
//! [`ROBOT_TOPICS`] says, for every per-robot key `fleet/v1/robots/{id}/{topic}`, who sends
//! on it ([`Direction`]); [`FLEET_COMMANDS`] lists the fleet-wide keys the coordinator sends
//! to every robot. [`grants`] turns the table into what each [`Role`] may do, and
//! [`access_control`] into zenoh's `access_control` section with `default_permission:
//! deny`. A new topic is one line in the table.
//!
//! What each role gets:
//! - robot `rX`: publish its own robot → fleet topics; subscribe to its own commands and to
//!   the fleet-wide ones; serve its own queryables; hold its own liveliness token. Nothing
//!   on another robot's keys.
//! - coordinator: read everything under `fleet/v1/**` (subscribe, query, watch liveliness),
//!   and publish every command topic of every robot and the fleet-wide commands.
//! - observer: read everything under `fleet/v1/**`; publish nothing.
//!
//! Zenoh checks each message twice at the router: `ingress` when it comes in from a
//! session, `egress` when it goes out to one. A publication from robot r0 to the
//! coordinator needs r0's ingress `put` and the coordinator's egress `put`; a subscription
//! needs the subscriber's ingress `declare_subscriber`. Rules must *include* the key
//! expression of a message (a subscription on `fleet/v1/robots/*/pose` needs a rule on it or
//! on a wider expression).

use std::collections::BTreeMap;

use proto::RobotId;
use serde_json::{Value, json};

/// Who sends on a key, and who receives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// The robot publishes on its own key; the coordinator and observers subscribe.
    RobotToFleet,
    /// The coordinator publishes on any robot's key; that robot subscribes to its own.
    CoordinatorToRobot,
    /// The robot serves a queryable on its own key; the coordinator and observers query it.
    RobotQueryable,
    /// The robot holds a liveliness token on its own key; the coordinator and observers
    /// watch it.
    RobotLiveliness,
}

/// Every per-robot topic (the last chunk of `fleet/v1/robots/{id}/{topic}`) and who sends on
/// it. Topics are named by their key chunk so that the table can list topics before
/// `proto::RobotTopic` has them (`ticks`, `set_pose`); a unit test checks that every
/// `RobotTopic` is here.
pub const ROBOT_TOPICS: &[(&str, Direction)] = &[
    ("pose", Direction::RobotToFleet),
    ("truth", Direction::RobotToFleet),
    ("status", Direction::RobotToFleet),
    ("contacts", Direction::RobotToFleet),
    ("ticks", Direction::RobotToFleet),
    ("cmd_vel", Direction::CoordinatorToRobot),
    ("estop", Direction::CoordinatorToRobot),
    ("set_pose", Direction::CoordinatorToRobot),
    ("config", Direction::RobotQueryable),
    ("alive", Direction::RobotLiveliness),
];

/// Fleet-wide keys the coordinator publishes and every robot subscribes to.
pub const FLEET_COMMANDS: &[&str] = &[proto::FLEET_ESTOP_KEY, proto::COORDINATOR_LEADER_KEY];

/// Everything the coordinator and observers may read: `fleet/v1/**`.
pub fn fleet_key_space() -> String {
    format!("{}/**", proto::KEY_PREFIX)
}

/// Who a session is, as the router's access control sees it: the common name of its client
/// certificate and its user name are both [`Role::name`].
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub enum Role {
    /// The coordinator: reads the fleet, drives robots.
    Coordinator,
    /// A read-only client: dashboards, loggers, tools.
    Observer,
    /// One robot service.
    Robot(RobotId),
}

impl Role {
    /// `coordinator`, `observer` or `robot-{id}`: the certificate's common name, the user
    /// name, and the file names of the role's key, certificate and config.
    pub fn name(&self) -> String {
        match self {
            Role::Coordinator => "coordinator".to_owned(),
            Role::Observer => "observer".to_owned(),
            Role::Robot(id) => format!("robot-{id}"),
        }
    }

    /// The role named `name` ([`Role::name`]), or `None` for a name that is no fleet role
    /// (`robot-` with an invalid id, another deployment's user).
    pub fn from_name(name: &str) -> Option<Role> {
        match name {
            "coordinator" => Some(Role::Coordinator),
            "observer" => Some(Role::Observer),
            _ => name.strip_prefix("robot-").and_then(|id| RobotId::new(id).ok()).map(Role::Robot),
        }
    }
}

/// Which way a message crosses the router, seen from the session it comes from or goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Flow {
    /// From the session into the router.
    Ingress,
    /// From the router out to the session.
    Egress,
}

impl Flow {
    fn as_str(self) -> &'static str {
        match self {
            Flow::Ingress => "ingress",
            Flow::Egress => "egress",
        }
    }
}

/// A zenoh message kind that access control filters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Message {
    /// A publication.
    Put,
    /// A subscription.
    DeclareSubscriber,
    /// A query (a `get`).
    Query,
    /// A query's reply (also the answers to a liveliness query).
    Reply,
    /// A queryable.
    DeclareQueryable,
    /// A liveliness token.
    LivelinessToken,
    /// A liveliness `get`.
    LivelinessQuery,
    /// A liveliness subscription.
    DeclareLivelinessSubscriber,
}

impl Message {
    fn as_str(self) -> &'static str {
        match self {
            Message::Put => "put",
            Message::DeclareSubscriber => "declare_subscriber",
            Message::Query => "query",
            Message::Reply => "reply",
            Message::DeclareQueryable => "declare_queryable",
            Message::LivelinessToken => "liveliness_token",
            Message::LivelinessQuery => "liveliness_query",
            Message::DeclareLivelinessSubscriber => "declare_liveliness_subscriber",
        }
    }
}

/// One permission: `message` may cross the router in `flow` on keys `key` includes.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct Grant {
    /// Into or out of the router.
    pub flow: Flow,
    /// The message kind.
    pub message: Message,
    /// A key expression.
    pub key: String,
}

fn grant(flow: Flow, message: Message, key: impl Into<String>) -> Grant {
    Grant { flow, message, key: key.into() }
}

/// `fleet/v1/robots/{chunk}/{topic}`, for a robot id or `*` (every robot).
fn robot_topic_key(robot: &str, topic: &str) -> String {
    format!("{}/robots/{robot}/{topic}", proto::KEY_PREFIX)
}

/// What `role` may do, from the table.
pub fn grants(role: &Role) -> Vec<Grant> {
    use Flow::{Egress, Ingress};
    let mut grants = Vec::new();
    match role {
        Role::Robot(id) => {
            for &(topic, direction) in ROBOT_TOPICS {
                let own = robot_topic_key(id.as_str(), topic);
                match direction {
                    Direction::RobotToFleet => grants.push(grant(Ingress, Message::Put, own)),
                    Direction::CoordinatorToRobot => {
                        grants.push(grant(Ingress, Message::DeclareSubscriber, own.clone()));
                        grants.push(grant(Egress, Message::Put, own));
                    }
                    Direction::RobotQueryable => {
                        grants.push(grant(Ingress, Message::DeclareQueryable, own.clone()));
                        grants.push(grant(Egress, Message::Query, own.clone()));
                        grants.push(grant(Ingress, Message::Reply, own));
                    }
                    Direction::RobotLiveliness => {
                        grants.push(grant(Ingress, Message::LivelinessToken, own));
                    }
                }
            }
            for &key in FLEET_COMMANDS {
                grants.push(grant(Ingress, Message::DeclareSubscriber, key));
                grants.push(grant(Egress, Message::Put, key));
            }
            // Learning who subscribes to what it publishes (a declaration carries no data):
            // a client sends a publication only when the router has told it of a subscriber.
            grants.push(grant(Egress, Message::DeclareSubscriber, fleet_key_space()));
        }
        Role::Coordinator | Role::Observer => {
            let all = fleet_key_space();
            for (flow, message) in [
                (Ingress, Message::DeclareSubscriber),
                (Egress, Message::Put),
                (Ingress, Message::Query),
                (Egress, Message::Reply),
                (Ingress, Message::DeclareLivelinessSubscriber),
                (Ingress, Message::LivelinessQuery),
                (Egress, Message::LivelinessToken),
            ] {
                grants.push(grant(flow, message, all.clone()));
            }
            if *role == Role::Coordinator {
                for &(topic, direction) in ROBOT_TOPICS {
                    if direction == Direction::CoordinatorToRobot {
                        grants.push(grant(Ingress, Message::Put, robot_topic_key("*", topic)));
                    }
                }
                for &key in FLEET_COMMANDS {
                    grants.push(grant(Ingress, Message::Put, key));
                }
                // Learning which robots subscribe to the commands it publishes (see above).
                grants.push(grant(Egress, Message::DeclareSubscriber, all));
            }
        }
    }
    grants
}

/// zenoh's `access_control` section for `roles`: enabled, `default_permission: deny`, one
/// subject per role (its certificate's common name *and* its user name must match), one
/// rule per role, flow and message kind.
pub fn access_control(roles: &[Role]) -> Value {
    let mut rules = Vec::new();
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    for role in roles {
        let name = role.name();
        let mut keys_by_kind: BTreeMap<(Flow, Message), Vec<String>> = BTreeMap::new();
        for Grant { flow, message, key } in grants(role) {
            keys_by_kind.entry((flow, message)).or_default().push(key);
        }
        let mut rule_ids = Vec::new();
        for ((flow, message), mut keys) in keys_by_kind {
            keys.sort();
            keys.dedup();
            let id = format!("{name}-{}-{}", flow.as_str(), message.as_str());
            rules.push(json!({
                "id": id,
                "permission": "allow",
                "flows": [flow.as_str()],
                "messages": [message.as_str()],
                "key_exprs": keys,
            }));
            rule_ids.push(id);
        }
        subjects.push(json!({ "id": name, "cert_common_names": [name], "usernames": [name] }));
        policies.push(json!({ "id": name, "rules": rule_ids, "subjects": [name] }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::{RobotTopic, robot_key, robot_wildcard};

    fn r(id: &str) -> RobotId {
        RobotId::new(id).expect("id")
    }

    fn allows(role: &Role, flow: Flow, message: Message, key: &str) -> bool {
        // The same inclusion zenoh checks, for the two shapes the table produces.
        grants(role).iter().any(|grant| {
            grant.flow == flow
                && grant.message == message
                && (grant.key == key
                    || grant.key.strip_suffix("**").is_some_and(|prefix| key.starts_with(prefix))
                    || (grant.key.contains("/*/") && {
                        let (head, tail) = grant.key.split_once("/*/").unwrap_or_default();
                        key.starts_with(head) && key.ends_with(&format!("/{tail}"))
                    }))
        })
    }

    #[test]
    fn every_proto_topic_is_in_the_table_with_protos_key() {
        for topic in RobotTopic::ALL {
            let found = ROBOT_TOPICS.iter().any(|(chunk, _)| *chunk == topic.suffix());
            assert!(found, "{topic} has no line in ROBOT_TOPICS");
            assert_eq!(robot_topic_key("r3", topic.suffix()), robot_key(&r("r3"), topic));
            assert_eq!(robot_topic_key("*", topic.suffix()), robot_wildcard(topic));
        }
        let mut chunks: Vec<&str> = ROBOT_TOPICS.iter().map(|(chunk, _)| *chunk).collect();
        chunks.sort_unstable();
        chunks.dedup();
        assert_eq!(chunks.len(), ROBOT_TOPICS.len(), "a topic listed twice");
    }

    #[test]
    fn a_robot_may_publish_only_its_own_telemetry() {
        use Flow::*;
        let r0 = Role::Robot(r("r0"));
        for topic in ["pose", "truth", "status", "contacts", "ticks"] {
            assert!(allows(&r0, Ingress, Message::Put, &robot_topic_key("r0", topic)), "{topic}");
            assert!(!allows(&r0, Ingress, Message::Put, &robot_topic_key("r1", topic)), "{topic}");
        }
        for topic in ["cmd_vel", "estop", "set_pose", "config", "alive"] {
            assert!(!allows(&r0, Ingress, Message::Put, &robot_topic_key("r0", topic)), "{topic}");
        }
        assert!(!allows(&r0, Ingress, Message::Put, proto::FLEET_ESTOP_KEY));
        for topic in ["cmd_vel", "estop", "set_pose"] {
            let own = robot_topic_key("r0", topic);
            assert!(allows(&r0, Ingress, Message::DeclareSubscriber, &own));
            assert!(allows(&r0, Egress, Message::Put, &own));
            assert!(!allows(&r0, Egress, Message::Put, &robot_topic_key("r1", topic)));
        }
        assert!(allows(&r0, Egress, Message::Put, proto::FLEET_ESTOP_KEY));
        let config = robot_topic_key("r0", "config");
        assert!(allows(&r0, Ingress, Message::DeclareQueryable, &config));
        assert!(allows(&r0, Ingress, Message::Reply, &config));
        assert!(!allows(&r0, Ingress, Message::DeclareQueryable, &robot_topic_key("r1", "config")));
        assert!(allows(&r0, Ingress, Message::LivelinessToken, &robot_topic_key("r0", "alive")));
        assert!(!allows(&r0, Ingress, Message::LivelinessToken, &robot_topic_key("r1", "alive")));
        assert!(!allows(&r0, Ingress, Message::Query, &robot_topic_key("r1", "config")));
    }

    #[test]
    fn the_coordinator_commands_and_the_observer_only_reads() {
        use Flow::*;
        for role in [Role::Coordinator, Role::Observer] {
            assert!(allows(&role, Ingress, Message::DeclareSubscriber, "fleet/v1/robots/*/pose"));
            assert!(allows(&role, Egress, Message::Put, "fleet/v1/robots/r7/pose"));
            assert!(allows(&role, Ingress, Message::Query, "fleet/v1/robots/*/config"));
            assert!(allows(&role, Ingress, Message::DeclareLivelinessSubscriber, "fleet/v1/**"));
            for topic in ["pose", "status", "alive", "config"] {
                assert!(!allows(&role, Ingress, Message::Put, &robot_topic_key("r7", topic)));
            }
        }
        for topic in ["cmd_vel", "estop", "set_pose"] {
            let key = robot_topic_key("r7", topic);
            assert!(allows(&Role::Coordinator, Ingress, Message::Put, &key), "{topic}");
            assert!(!allows(&Role::Observer, Ingress, Message::Put, &key), "{topic}");
        }
        assert!(allows(&Role::Coordinator, Ingress, Message::Put, proto::FLEET_ESTOP_KEY));
        assert!(!allows(&Role::Observer, Ingress, Message::Put, proto::FLEET_ESTOP_KEY));
        assert!(!allows(&Role::Observer, Ingress, Message::DeclareQueryable, "fleet/v1/**"));
        assert!(!allows(&Role::Observer, Ingress, Message::LivelinessToken, "fleet/v1/**"));
    }

    #[test]
    fn the_section_denies_by_default_with_one_subject_per_role() {
        let roles = [Role::Coordinator, Role::Observer, Role::Robot(r("r0"))];
        let section = access_control(&roles);
        assert_eq!(section["enabled"], true);
        assert_eq!(section["default_permission"], "deny");
        let subjects = section["subjects"].as_array().expect("subjects");
        assert_eq!(subjects.len(), 3);
        assert_eq!(
            subjects[2],
            json!({"id": "robot-r0", "cert_common_names": ["robot-r0"], "usernames": ["robot-r0"]})
        );
        let rules = section["rules"].as_array().expect("rules");
        let mut ids: Vec<&str> = rules.iter().filter_map(|rule| rule["id"].as_str()).collect();
        let all = ids.len();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), all, "rule ids are unique");
        let r0_put = rules
            .iter()
            .find(|rule| rule["id"] == "robot-r0-ingress-put")
            .expect("the robot's publish rule");
        assert_eq!(
            r0_put["key_exprs"],
            json!([
                "fleet/v1/robots/r0/contacts",
                "fleet/v1/robots/r0/pose",
                "fleet/v1/robots/r0/status",
                "fleet/v1/robots/r0/ticks",
                "fleet/v1/robots/r0/truth"
            ])
        );
    }
}
