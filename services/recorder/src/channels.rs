//! Which message type and QoS each recorded key carries, from the bus's catalogue.
//!
//! The catalogue is the one list of every stream of the system; per-site health streams are
//! listed there as the pattern `teleop/<site>/<service>/health`, matched here for any
//! service name. A key outside the catalogue has no known schema: the recorder counts it and
//! leaves it out (a channel nobody can decode would fail every reader's validation).

use std::collections::HashMap;

use teleop_bus::{Qos, Site, keys};

/// What the recorder knows about one key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StreamInfo {
    /// Fully qualified protobuf type, e.g. `teleop.v1.ArmState`.
    pub type_name: &'static str,
    pub qos: Qos,
    /// The site that publishes it (the second segment of the key).
    pub site: Site,
}

/// Key → stream info, built once from [`keys::catalogue`].
#[derive(Debug, Clone)]
pub struct ChannelTable {
    exact: HashMap<String, StreamInfo>,
    /// `(site, type, qos)` of `teleop/<site>/<service>/health` for any service.
    health: Vec<(Site, &'static str, Qos)>,
}

const PATTERN_SEGMENT: &str = "<service>";

impl Default for ChannelTable {
    fn default() -> Self {
        Self::from_catalogue()
    }
}

impl ChannelTable {
    #[must_use]
    pub fn from_catalogue() -> Self {
        let mut exact = HashMap::new();
        let mut health = Vec::new();
        for (key, type_name, qos) in keys::catalogue() {
            let Some(site) = keys::site_of(&key) else {
                continue;
            };
            if key.split('/').any(|segment| segment == PATTERN_SEGMENT) {
                health.push((site, type_name, qos));
            } else {
                exact.insert(key, StreamInfo { type_name, qos, site });
            }
        }
        Self { exact, health }
    }

    /// The stream a key belongs to, or `None` if the catalogue does not know it.
    #[must_use]
    pub fn lookup(&self, key: &str) -> Option<StreamInfo> {
        if let Some(info) = self.exact.get(key) {
            return Some(info.clone());
        }
        let mut parts = key.split('/');
        let (Some(root), Some(site), Some(service), Some(stream), None) =
            (parts.next(), parts.next(), parts.next(), parts.next(), parts.next())
        else {
            return None;
        };
        if root != keys::ROOT || stream != "health" || service.is_empty() {
            return None;
        }
        let site: Site = site.parse().ok()?;
        self.health.iter().find(|(s, _, _)| *s == site).map(|&(site, type_name, qos)| StreamInfo {
            type_name,
            qos,
            site,
        })
    }

    /// Every exact key of the catalogue (the health pattern excluded).
    pub fn exact_keys(&self) -> impl Iterator<Item = (&str, &StreamInfo)> {
        self.exact.iter().map(|(k, v)| (k.as_str(), v))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn catalogue_keys_and_health_pattern_resolve() {
        let table = ChannelTable::from_catalogue();
        let arm = table.lookup(&keys::ARM_STATE.key()).expect("arm state is catalogued");
        assert_eq!(arm.type_name, "teleop.v1.ArmState");
        assert_eq!(arm.qos, Qos::State);
        assert_eq!(arm.site, Site::Follower);
        let mesh = table.lookup(&keys::SHAPE_MESH.key()).expect("mesh");
        assert_eq!(mesh.qos, Qos::Bulk);
        let health = table.lookup("teleop/leader/haptics/health").expect("health of any service");
        assert_eq!(health.type_name, "teleop.v1.ServiceHealth");
        assert_eq!(health.site, Site::Leader);
        assert!(table.lookup("teleop/mars/haptics/health").is_none());
        assert!(table.lookup("teleop/leader/haptics/health/extra").is_none());
        assert!(table.lookup("teleop/leader/nobody/nothing").is_none());
        assert!(table.lookup("other/leader/x/health").is_none());
    }

    #[test]
    fn every_catalogued_type_is_in_the_descriptor_set() {
        use prost::Message as _;
        #[derive(Clone, PartialEq, prost::Message)]
        struct FileSet {
            #[prost(message, repeated, tag = "1")]
            file: Vec<File>,
        }
        #[derive(Clone, PartialEq, prost::Message)]
        struct File {
            #[prost(string, optional, tag = "2")]
            package: Option<String>,
            #[prost(message, repeated, tag = "4")]
            message_type: Vec<Descriptor>,
        }
        #[derive(Clone, PartialEq, prost::Message)]
        struct Descriptor {
            #[prost(string, optional, tag = "1")]
            name: Option<String>,
        }
        let set = FileSet::decode(teleop_msgs::FILE_DESCRIPTOR_SET).expect("descriptor set decodes");
        let names: Vec<String> = set
            .file
            .iter()
            .flat_map(|f| {
                let package = f.package.clone().unwrap_or_default();
                f.message_type.iter().map(move |m| format!("{package}.{}", m.name.clone().unwrap_or_default()))
            })
            .collect();
        for (key, type_name, _) in keys::catalogue() {
            assert!(names.iter().any(|n| n == type_name), "{key}: {type_name} missing from the descriptor set");
        }
    }
}
