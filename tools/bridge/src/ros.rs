//! rmw_zenoh naming: data key expressions, liveliness tokens, QoS strings, the 33-byte
//! attachment and per-entity GIDs (the wire contract in /work/shared/notes/zenoh-ros2.md §1–§3,
//! rmw_zenoh Jazzy 0.2.4 … 0.2.9 / Humble 0.1.2 … 0.1.8 / Kilted 0.6.x).

use crate::msgs::RosType;

/// Where the bridge's ROS 2 node lives in the graph.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Graph {
    /// `ROS_DOMAIN_ID` (decimal in every key).
    pub domain_id: u32,
    /// The node's namespace without leading or trailing `/` (empty: the root namespace).
    pub namespace: String,
    /// The node name.
    pub node_name: String,
    /// The session's zenoh id, lowercase hex.
    pub zid: String,
    /// The node's id within the session (decimal in tokens).
    pub node_id: u32,
}

/// QoS of a reliable, volatile, keep-last publisher or subscription of `depth`, as rmw_zenoh
/// writes it into tokens (`rel:dur:hist,depth:dl_s,dl_ns:ls_s,ls_ns:liv,lease_s,lease_ns`,
/// empty fields = rmw_zenoh's defaults).
pub fn qos_reliable_volatile(depth: u32) -> String {
    format!("::,{depth}:,:,:,,")
}

/// What a liveliness endpoint token declares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EntityKind {
    /// A publisher (`MP`).
    Publisher,
    /// A subscription (`MS`).
    Subscription,
}

impl EntityKind {
    fn tag(self) -> &'static str {
        match self {
            EntityKind::Publisher => "MP",
            EntityKind::Subscription => "MS",
        }
    }
}

/// rmw_zenoh's name mangling for tokens: every `/` becomes `%`; an empty name is `%`.
pub fn mangle(name: &str) -> String {
    if name.is_empty() {
        "%".to_string()
    } else {
        name.replace('/', "%")
    }
}

/// Cleans a ROS name: no leading/trailing `/`, no empty inner chunks. `None` if it holds a
/// character zenoh key expressions or ROS names do not allow.
pub fn clean_name(name: &str) -> Option<String> {
    let parts: Vec<&str> = name.split('/').filter(|p| !p.is_empty()).collect();
    let ok = parts.iter().all(|p| {
        p.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
            && !p.starts_with(|c: char| c.is_ascii_digit())
    });
    ok.then(|| parts.join("/"))
}

impl Graph {
    /// The fully qualified ROS name of `topic` (relative to the node's namespace), with a
    /// leading `/`.
    pub fn fqn(&self, topic: &str) -> String {
        if self.namespace.is_empty() {
            format!("/{topic}")
        } else {
            format!("/{}/{topic}", self.namespace)
        }
    }

    /// The data key expression of `topic` of type `ty`:
    /// `<domain>/<fully qualified name without leading '/'>/<dds type>/<hash>`.
    pub fn data_key(&self, topic: &str, ty: &RosType) -> String {
        format!(
            "{}/{}/{}/{}",
            self.domain_id,
            &self.fqn(topic)[1..],
            ty.dds_name,
            ty.hash
        )
    }

    /// The node's `NN` liveliness token (enclave root).
    pub fn node_token(&self) -> String {
        format!(
            "@ros2_lv/{}/{}/{}/{}/NN/%/{}/{}",
            self.domain_id,
            self.zid,
            self.node_id,
            self.node_id,
            self.mangled_namespace(),
            self.node_name
        )
    }

    fn mangled_namespace(&self) -> String {
        if self.namespace.is_empty() {
            "%".to_string()
        } else {
            mangle(&format!("/{}", self.namespace))
        }
    }

    /// An endpoint token (`MP`/`MS`) of entity `entity_id` for `topic` of type `ty`.
    pub fn endpoint_token(
        &self,
        kind: EntityKind,
        entity_id: u32,
        topic: &str,
        ty: &RosType,
        qos: &str,
    ) -> String {
        format!(
            "@ros2_lv/{}/{}/{}/{}/{}/%/{}/{}/{}/{}/{}/{}",
            self.domain_id,
            self.zid,
            self.node_id,
            entity_id,
            kind.tag(),
            self.mangled_namespace(),
            self.node_name,
            mangle(&self.fqn(topic)),
            ty.dds_name,
            ty.hash,
            qos
        )
    }
}

/// A stable 16-byte GID for an entity, from its liveliness token (rmw_zenoh uses XXH3-128 of
/// the token; any stable, per-entity-unique value works for subscribers, which only use it to
/// tell publishers apart). Two FNV-1a-64 passes with different offsets.
pub fn gid(token: &str) -> [u8; 16] {
    fn fnv(seed: u64, data: &[u8]) -> u64 {
        let mut h = seed;
        for b in data {
            h ^= *b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
        h
    }
    let a = fnv(0xcbf2_9ce4_8422_2325, token.as_bytes());
    let b = fnv(0x8422_2325_cbf2_9ce4, token.as_bytes());
    let mut g = [0u8; 16];
    g[..8].copy_from_slice(&a.to_le_bytes());
    g[8..].copy_from_slice(&b.to_le_bytes());
    g
}

/// The 33-byte attachment of rmw_zenoh ≥ jazzy 0.2.4: sequence number (i64 LE, from 1), source
/// timestamp (i64 LE, ns since the Unix epoch), `0x10`, the 16-byte GID — what
/// `zenoh_ext::z_serialize(&(seq, ts, gid))` produces.
pub fn attachment(seq: i64, unix_ns: i64, gid: &[u8; 16]) -> [u8; 33] {
    let mut a = [0u8; 33];
    a[..8].copy_from_slice(&seq.to_le_bytes());
    a[8..16].copy_from_slice(&unix_ns.to_le_bytes());
    a[16] = 0x10;
    a[17..].copy_from_slice(gid);
    a
}

/// Now on the system clock, ns since the Unix epoch.
pub fn unix_now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::JOINT_STATE;

    fn graph(ns: &str) -> Graph {
        Graph {
            domain_id: 0,
            namespace: clean_name(ns).unwrap(),
            node_name: "chiron_bridge".into(),
            zid: "a1b2".into(),
            node_id: 0,
        }
    }

    #[test]
    fn keys_follow_rmw_zenoh() {
        assert_eq!(
            graph("/").data_key("joint_states", &JOINT_STATE),
            "0/joint_states/sensor_msgs::msg::dds_::JointState_/RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
        );
        assert!(
            graph("/robot1")
                .data_key("contact_force/leg1", &JOINT_STATE)
                .starts_with("0/robot1/contact_force/leg1/sensor_msgs::")
        );
        assert_eq!(
            graph("/robot1").node_token(),
            "@ros2_lv/0/a1b2/0/0/NN/%/%robot1/chiron_bridge"
        );
        assert_eq!(
            graph("").node_token(),
            "@ros2_lv/0/a1b2/0/0/NN/%/%/chiron_bridge"
        );
        let t = graph("/robot1").endpoint_token(
            EntityKind::Publisher,
            3,
            "joint_states",
            &JOINT_STATE,
            &qos_reliable_volatile(10),
        );
        assert!(
            t.starts_with("@ros2_lv/0/a1b2/0/3/MP/%/%robot1/chiron_bridge/%robot1%joint_states/sensor_msgs::msg::dds_::JointState_/RIHS01_"),
            "{t}"
        );
        assert!(t.ends_with("/::,10:,:,:,,"), "{t}");
    }

    #[test]
    fn names_are_cleaned_or_refused() {
        assert_eq!(clean_name("/a//b/").as_deref(), Some("a/b"));
        assert_eq!(clean_name("/").as_deref(), Some(""));
        assert_eq!(clean_name("a*b"), None);
        assert_eq!(clean_name("1robot"), None);
    }

    #[test]
    fn attachment_is_33_bytes_in_z_serialize_order() {
        let g = gid("x");
        let a = attachment(1, 2, &g);
        assert_eq!(&a[..8], &1i64.to_le_bytes());
        assert_eq!(&a[8..16], &2i64.to_le_bytes());
        assert_eq!(a[16], 0x10);
        assert_eq!(&a[17..], &g);
        assert_ne!(gid("x"), gid("y"));
    }
}
