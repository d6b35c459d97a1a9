//! ROS 2 bags in MCAP: the topics of a recording and their messages decoded from
//! ROS 2 CDR, for `teachonce import`.
//!
//! The container is read by the `mcap` crate (chunked, zstd or lz4 compressed, or
//! not), the messages by the `cdr` crate: its deserializer reads the 4-byte
//! encapsulation header (CDR little or big endian) and aligns the fields from the
//! end of it, as ROS 2 (XCDR1) does. The message structs below mirror the ROS 2
//! message definitions field by field, in order, since CDR has no field names.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use serde::de::DeserializeOwned;
use serde::Deserialize;

/// A ROS 2 message type that the importer decodes.
pub trait RosMessage: DeserializeOwned {
    /// Its ROS 2 type name, as rosbag2 writes it in the MCAP schema record.
    const TYPE: &'static str;
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the clock's epoch.
    pub fn nanos(self) -> i64 {
        i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec)
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Header {
    /// When the data were taken.
    pub stamp: Time,
    /// The frame the data are in.
    pub frame_id: String,
}

/// `geometry_msgs/msg/Vector3` and `geometry_msgs/msg/Point` (the same fields).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct Xyz {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`: scalar last, as in every ROS message.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w, the scalar.
    pub w: f64,
}

/// `geometry_msgs/msg/Transform`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct Transform {
    /// Metres.
    pub translation: Xyz,
    /// Unit quaternion.
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/TransformStamped`: the pose of `child_frame_id` in
/// `header.frame_id`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct TransformStamped {
    /// The parent frame and the stamp.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// The child's pose in the parent.
    pub transform: Transform,
}

/// `tf2_msgs/msg/TFMessage`, the message of `/tf` and `/tf_static`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}

impl RosMessage for TfMessage {
    const TYPE: &'static str = "tf2_msgs/msg/TFMessage";
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct RosPose {
    /// Metres.
    pub position: Xyz,
    /// Unit quaternion.
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct PoseStamped {
    /// The frame the pose is in and the stamp.
    pub header: Header,
    /// The pose.
    pub pose: RosPose,
}

impl RosMessage for PoseStamped {
    const TYPE: &'static str = "geometry_msgs/msg/PoseStamped";
}

/// `sensor_msgs/msg/JointState`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct JointState {
    /// The stamp.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions (metres or radians), one per name.
    pub position: Vec<f64>,
    /// Velocities, possibly empty.
    pub velocity: Vec<f64>,
    /// Efforts, possibly empty.
    pub effort: Vec<f64>,
}

impl RosMessage for JointState {
    const TYPE: &'static str = "sensor_msgs/msg/JointState";
}

/// One topic of a bag: its type and its messages' payloads in file order.
#[derive(Debug, Clone, PartialEq)]
struct Topic {
    /// The schema name (the ROS 2 type), empty without a schema.
    type_name: String,
    /// The channel's message encoding (`cdr` for ROS 2).
    encoding: String,
    /// The payloads, in the order the file holds them.
    payloads: Vec<Vec<u8>>,
}

/// The messages of a bag, by topic.
#[derive(Debug, Clone, PartialEq)]
pub struct Bag {
    /// The file, for messages.
    name: String,
    topics: BTreeMap<String, Topic>,
}

/// A problem with a bag. Display is one line: the file, what is wrong, the fix.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    /// The file cannot be opened.
    #[error("{file}: cannot read: {cause}; fix: check the path and the permissions")]
    Unreadable {
        /// The file.
        file: String,
        /// The error of the open.
        cause: std::io::Error,
    },
    /// The file is not a readable MCAP file.
    #[error("{file}: not a readable MCAP file: {cause}; fix: pass a ROS 2 bag in MCAP (`ros2 bag record -s mcap`; `ros2 bag convert` turns a .db3 bag into one)")]
    NotMcap {
        /// The file.
        file: String,
        /// What the MCAP reader said.
        cause: String,
    },
    /// A topic that the import needs is not in the bag.
    #[error("{file}: no topic {topic} (needed for {needed}); topics present: {present}; fix: record {topic} or name another topic")]
    MissingTopic {
        /// The file.
        file: String,
        /// The topic.
        topic: String,
        /// Which option needs it.
        needed: String,
        /// The topics in the bag, with their types.
        present: String,
    },
    /// A topic has another type than the import reads there.
    #[error("{file}: topic {topic} has type {found}, not {expected}; fix: name a topic of type {expected}")]
    WrongType {
        /// The file.
        file: String,
        /// The topic.
        topic: String,
        /// Its type.
        found: String,
        /// The type read there.
        expected: &'static str,
    },
    /// A topic's messages are not ROS 2 CDR.
    #[error("{file}: topic {topic} has message encoding `{encoding}`, which is not supported (only ROS 2 `cdr`); fix: record the bag with ROS 2 (rosbag2 writes cdr)")]
    UnsupportedEncoding {
        /// The file.
        file: String,
        /// The topic.
        topic: String,
        /// Its encoding.
        encoding: String,
    },
    /// A message does not decode as its type.
    #[error("{file}: message {index} of topic {topic} is not a valid {expected} in CDR: {cause}; fix: check that the bag is not truncated or corrupted")]
    BadMessage {
        /// The file.
        file: String,
        /// The topic.
        topic: String,
        /// 0-based index of the message within the topic.
        index: usize,
        /// The type read.
        expected: &'static str,
        /// What the CDR decoder said.
        cause: String,
    },
}

/// Reads every message of the MCAP file `path`, by topic.
pub fn read_bag(path: &Path) -> Result<Bag, BagError> {
    let name = path.display().to_string();
    let file = File::open(path).map_err(|cause| BagError::Unreadable {
        file: name.clone(),
        cause,
    })?;
    let mut topics: BTreeMap<String, Topic> = BTreeMap::new();
    for message in mcap::io::MessageReader::new(BufReader::new(file)) {
        let message = message.map_err(|e| BagError::NotMcap {
            file: name.clone(),
            cause: e.to_string(),
        })?;
        let channel = &message.channel;
        let topic = topics
            .entry(channel.topic.clone())
            .or_insert_with(|| Topic {
                type_name: channel
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default(),
                encoding: channel.message_encoding.clone(),
                payloads: Vec::new(),
            });
        topic.payloads.push(message.data.into_owned());
    }
    Ok(Bag { name, topics })
}

impl Bag {
    /// The file's name, as given.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The topics with their types and message counts, for messages:
    /// `/tf (tf2_msgs/msg/TFMessage, 120 messages), ...`.
    pub fn topic_list(&self) -> String {
        if self.topics.is_empty() {
            return "none (the bag holds no messages)".to_string();
        }
        let mut s = String::new();
        for (name, topic) in &self.topics {
            if !s.is_empty() {
                s.push_str(", ");
            }
            let _ = write!(
                s,
                "{name} ({}, {} messages)",
                if topic.type_name.is_empty() {
                    "no schema"
                } else {
                    &topic.type_name
                },
                topic.payloads.len()
            );
        }
        s
    }

    /// Whether the bag has messages on `topic`.
    pub fn has(&self, topic: &str) -> bool {
        self.topics.contains_key(topic)
    }

    /// The messages of `topic` decoded as `T`, in file order; `needed` says
    /// which option needs the topic, for the message when it is missing.
    pub fn decode<T: RosMessage>(&self, topic: &str, needed: &str) -> Result<Vec<T>, BagError> {
        let Some(data) = self.topics.get(topic) else {
            return Err(BagError::MissingTopic {
                file: self.name.clone(),
                topic: topic.to_string(),
                needed: needed.to_string(),
                present: self.topic_list(),
            });
        };
        if data.encoding != "cdr" {
            return Err(BagError::UnsupportedEncoding {
                file: self.name.clone(),
                topic: topic.to_string(),
                encoding: data.encoding.clone(),
            });
        }
        if data.type_name != T::TYPE {
            return Err(BagError::WrongType {
                file: self.name.clone(),
                topic: topic.to_string(),
                found: if data.type_name.is_empty() {
                    "unknown (no schema)".to_string()
                } else {
                    data.type_name.clone()
                },
                expected: T::TYPE,
            });
        }
        data.payloads
            .iter()
            .enumerate()
            .map(|(index, bytes)| {
                cdr::deserialize::<T>(bytes).map_err(|e| BagError::BadMessage {
                    file: self.name.clone(),
                    topic: topic.to_string(),
                    index,
                    expected: T::TYPE,
                    cause: e.to_string(),
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_ros2_cdr_with_its_encapsulation_header() {
        // A TFMessage with one transform as rclcpp serialises it (little endian):
        // the 4-byte encapsulation header, then the fields aligned from its end:
        // count 0..4, sec 4..8, nanosec 8..12, frame_id 12..21 (length, "base\0"),
        // pad to 24, child 24..33, pad to 40 for the first f64.
        let mut b = vec![0x00, 0x01, 0x00, 0x00];
        b.extend(1u32.to_le_bytes());
        b.extend(7i32.to_le_bytes());
        b.extend(500u32.to_le_bytes());
        b.extend(5u32.to_le_bytes());
        b.extend(b"base\0");
        b.extend([0; 3]);
        b.extend(5u32.to_le_bytes());
        b.extend(b"tool\0");
        b.extend([0; 7]);
        for v in [0.5f64, -1.0, 2.25, 0.0, 0.0, 0.0, 1.0] {
            b.extend(v.to_le_bytes());
        }
        let m: TfMessage = cdr::deserialize(&b).unwrap();
        let t = &m.transforms[0];
        assert_eq!(t.header.stamp.nanos(), 7_000_000_500);
        assert_eq!(t.header.frame_id, "base");
        assert_eq!(t.child_frame_id, "tool");
        assert_eq!(t.transform.translation.z, 2.25);
        assert_eq!(t.transform.rotation.w, 1.0);
    }
}
