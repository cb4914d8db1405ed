//! The bridge's configuration (`config/bridge/bridge.yaml`): the ROS 2 graph it joins, how it
//! reaches zenoh, the decimated rates of the outgoing topics and the gating of remote commands.

use serde::Deserialize;

/// The whole configuration file.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    /// Where the node sits in the ROS 2 graph.
    pub ros: RosConfig,
    /// How the zenoh session is opened.
    pub zenoh: ZenohConfig,
    /// The outgoing topics.
    pub topics: TopicsConfig,
    /// Remote commands (cmd_vel and the queryables).
    pub commands: CommandsConfig,
}

/// ROS 2 graph settings.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RosConfig {
    /// `ROS_DOMAIN_ID`, 0..=232 (ROS 2's range).
    pub domain_id: u32,
    /// Node namespace, e.g. `/robot1`; `/` is the root namespace.
    pub namespace: String,
    /// Node name.
    pub node_name: String,
    /// `frame_id` of the joint-state, diagnostics and contact-force headers (the base link).
    pub base_frame: String,
    /// `frame_id` of the IMU message (the IMU link).
    pub imu_frame: String,
}

/// zenoh session settings.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohConfig {
    /// `client` (everything through the router, the default) or `peer`.
    pub mode: String,
    /// Endpoints to connect to, e.g. `tcp/127.0.0.1:7447` (the router).
    pub connect: Vec<String>,
    /// Endpoints to listen on (peer mode).
    pub listen: Vec<String>,
}

/// One outgoing topic.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TopicConfig {
    /// Topic name relative to the namespace.
    pub name: String,
    /// Publication rate, Hz (decimated from the source's rate; 0 disables the topic).
    pub rate_hz: f64,
}

/// The outgoing topics.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TopicsConfig {
    /// `sensor_msgs/msg/JointState` from the HAL's state samples.
    pub joint_states: TopicConfig,
    /// `sensor_msgs/msg/Imu` from the HAL's state samples.
    pub imu: TopicConfig,
    /// `geometry_msgs/msg/WrenchStamped` per leg from the control telemetry; the topic is
    /// `<name>/leg1` … `<name>/leg4`.
    pub contact_force: TopicConfig,
    /// `diagnostic_msgs/msg/DiagnosticArray` from the daemon's and the HAL's status.
    pub diagnostics: TopicConfig,
}

/// Remote commands.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CommandsConfig {
    /// Off by default: no `cmd_vel` subscription, and every queryable answers with a refusal.
    pub enabled: bool,
    /// The Twist topic.
    pub cmd_vel_topic: String,
    /// Deadman: no Twist for this long (s) brings the drive command to 0.
    pub deadman_s: f64,
    /// At most this many requests per second into the daemon's control service (drive and
    /// queryables together).
    pub max_rate_hz: f64,
    /// Bound on |vx|, |vy| (m/s): larger Twist components are clamped to it.
    pub max_linear_mps: f64,
    /// Bound on |ωz| (rad/s): larger values are clamped to it.
    pub max_angular_rps: f64,
    /// Seconds to wait for the daemon's answer to a request.
    pub request_timeout_s: f64,
}

impl Default for RosConfig {
    fn default() -> Self {
        RosConfig {
            domain_id: 0,
            namespace: "/".into(),
            node_name: "chiron_bridge".into(),
            base_frame: "base_link".into(),
            imu_frame: "imu_link".into(),
        }
    }
}

impl Default for ZenohConfig {
    fn default() -> Self {
        ZenohConfig {
            mode: "client".into(),
            connect: vec!["tcp/127.0.0.1:7447".into()],
            listen: vec![],
        }
    }
}

impl Default for TopicsConfig {
    fn default() -> Self {
        TopicsConfig {
            joint_states: TopicConfig {
                name: "joint_states".into(),
                rate_hz: 50.0,
            },
            imu: TopicConfig {
                name: "imu".into(),
                rate_hz: 100.0,
            },
            contact_force: TopicConfig {
                name: "contact_force".into(),
                rate_hz: 20.0,
            },
            diagnostics: TopicConfig {
                name: "diagnostics".into(),
                rate_hz: 1.0,
            },
        }
    }
}

impl Default for CommandsConfig {
    fn default() -> Self {
        CommandsConfig {
            enabled: false,
            cmd_vel_topic: "cmd_vel".into(),
            deadman_s: 0.5,
            max_rate_hz: 50.0,
            max_linear_mps: 0.5,
            max_angular_rps: 0.5,
            request_timeout_s: 2.0,
        }
    }
}

impl BridgeConfig {
    /// Parses and validates YAML text.
    pub fn from_yaml(text: &str) -> Result<Self, String> {
        let c: BridgeConfig = serde_yaml::from_str(text).map_err(|e| e.to_string())?;
        c.validate()?;
        Ok(c)
    }

    /// Reads and validates a file.
    pub fn load(path: &std::path::Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        Self::from_yaml(&text).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// Checks ranges and names.
    pub fn validate(&self) -> Result<(), String> {
        if self.ros.domain_id > 232 {
            return Err(format!(
                "ros.domain_id must be 0..=232, got {}",
                self.ros.domain_id
            ));
        }
        crate::ros::clean_name(&self.ros.namespace)
            .ok_or_else(|| format!("ros.namespace '{}' is not a ROS name", self.ros.namespace))?;
        match crate::ros::clean_name(&self.ros.node_name) {
            Some(n) if !n.is_empty() && !n.contains('/') => {}
            _ => {
                return Err(format!(
                    "ros.node_name '{}' is not a ROS node name",
                    self.ros.node_name
                ));
            }
        }
        for (what, t) in [
            ("joint_states", &self.topics.joint_states),
            ("imu", &self.topics.imu),
            ("contact_force", &self.topics.contact_force),
            ("diagnostics", &self.topics.diagnostics),
        ] {
            if !(t.rate_hz.is_finite() && (0.0..=1000.0).contains(&t.rate_hz)) {
                return Err(format!(
                    "topics.{what}.rate_hz must be in [0, 1000], got {}",
                    t.rate_hz
                ));
            }
            match crate::ros::clean_name(&t.name) {
                Some(n) if !n.is_empty() => {}
                _ => return Err(format!("topics.{what}.name '{}' is not a ROS name", t.name)),
            }
        }
        let c = &self.commands;
        match crate::ros::clean_name(&c.cmd_vel_topic) {
            Some(n) if !n.is_empty() => {}
            _ => {
                return Err(format!(
                    "commands.cmd_vel_topic '{}' is not a ROS name",
                    c.cmd_vel_topic
                ));
            }
        }
        for (what, v, lo, hi) in [
            ("deadman_s", c.deadman_s, 0.05, 5.0),
            ("max_rate_hz", c.max_rate_hz, 1.0, 200.0),
            ("max_linear_mps", c.max_linear_mps, 0.0, 2.0),
            ("max_angular_rps", c.max_angular_rps, 0.0, 2.0),
            ("request_timeout_s", c.request_timeout_s, 0.1, 30.0),
        ] {
            if !(v.is_finite() && v >= lo && v <= hi) {
                return Err(format!("commands.{what} must be in [{lo}, {hi}], got {v}"));
            }
        }
        if !matches!(self.zenoh.mode.as_str(), "client" | "peer") {
            return Err(format!(
                "zenoh.mode must be client or peer, got '{}'",
                self.zenoh.mode
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_config_loads() {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../config/bridge/bridge.yaml");
        let c = BridgeConfig::load(&p).unwrap();
        assert!(!c.commands.enabled, "remote commands are off by default");
        assert_eq!(c.commands.deadman_s, 0.5);
    }

    #[test]
    fn bad_values_are_refused_with_the_key() {
        for (yaml, key) in [
            ("ros: {domain_id: 300}", "domain_id"),
            ("ros: {namespace: 'a b'}", "namespace"),
            ("commands: {deadman_s: 0}", "deadman_s"),
            ("commands: {max_rate_hz: .nan}", "max_rate_hz"),
            ("topics: {imu: {name: imu, rate_hz: -1}}", "imu.rate_hz"),
            ("zenoh: {mode: router}", "zenoh.mode"),
            ("nonsense: 1", "unknown field"),
        ] {
            let e = BridgeConfig::from_yaml(yaml).unwrap_err();
            assert!(e.contains(key), "{yaml}: {e}");
        }
    }
}
