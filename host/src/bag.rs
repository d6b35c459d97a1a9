//! ROS 2 bags in MCAP: the topics of a recording and their messages decoded from
//! ROS 2 CDR, for `teachonce import`.
//!
//! The container is read by the `mcap` crate (chunked, zstd or lz4 compressed, or
//! not), the messages by [`CdrReader`]: the 4-byte encapsulation header (CDR little
//! or big endian), then the fields aligned to their size from the end of it, as
//! ROS 2 (XCDR1) does. Every length in a message (strings, sequences) is checked
//! against the bytes that are there before anything is allocated: a corrupted or
//! hostile message is a one-line error, never an allocation of what it claims. The
//! message structs below mirror the ROS 2 message definitions field by field, in
//! order, since CDR has no field names.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs::File;
use std::io::BufReader;
use std::path::Path;

/// A ROS 2 message type that the importer decodes.
pub trait RosMessage: Sized {
    /// Its ROS 2 type name, as rosbag2 writes it in the MCAP schema record.
    const TYPE: &'static str;
    /// Reads its fields, in the order of the message definition.
    fn read(r: &mut CdrReader<'_>) -> Result<Self, String>;
}

/// A reader of one ROS 2 CDR (XCDR1) message: the 4-byte encapsulation header, then
/// every primitive aligned to its size from the end of it; strings and sequences
/// carry a `u32` length (a string's counts its terminating NUL).
#[derive(Debug)]
pub struct CdrReader<'a> {
    body: &'a [u8],
    pos: usize,
    little: bool,
}

impl<'a> CdrReader<'a> {
    /// After the encapsulation header of `bytes` (CDR big or little endian).
    pub fn new(bytes: &'a [u8]) -> Result<Self, String> {
        let (header, body) = bytes.split_at_checked(4).ok_or_else(|| {
            format!(
                "{} bytes, shorter than the 4-byte encapsulation header",
                bytes.len()
            )
        })?;
        let little = match header.get(1) {
            Some(0x00) => false,
            Some(0x01) => true,
            kind => {
                return Err(format!(
                    "encapsulation kind {:#04x} is not plain CDR (0x00 big or 0x01 little endian)",
                    kind.copied().unwrap_or(0)
                ))
            }
        };
        Ok(CdrReader {
            body,
            pos: 0,
            little,
        })
    }

    fn left(&self) -> usize {
        self.body.len().saturating_sub(self.pos)
    }

    /// The next `n` bytes, or an error naming `what`, where and how many are left.
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], String> {
        let end = self.pos.checked_add(n);
        match end.and_then(|end| self.body.get(self.pos..end)) {
            Some(bytes) => {
                self.pos += n;
                Ok(bytes)
            }
            None => Err(format!(
                "{what} at byte {} needs {n} bytes, the message has {} left",
                self.pos + 4,
                self.left()
            )),
        }
    }

    fn align(&mut self, size: usize) -> Result<(), String> {
        let pad = (size - self.pos % size) % size;
        self.take(pad, "padding").map(|_| ())
    }

    fn word<const N: usize>(&mut self, what: &str) -> Result<[u8; N], String> {
        self.align(N)?;
        let bytes = self.take(N, what)?;
        let mut word = [0u8; N];
        word.copy_from_slice(bytes);
        if !self.little {
            word.reverse();
        }
        Ok(word)
    }

    /// A `uint32`.
    pub fn u32(&mut self) -> Result<u32, String> {
        self.word::<4>("a uint32").map(u32::from_le_bytes)
    }

    /// An `int32`.
    pub fn i32(&mut self) -> Result<i32, String> {
        self.word::<4>("an int32").map(i32::from_le_bytes)
    }

    /// A `float64`.
    pub fn f64(&mut self) -> Result<f64, String> {
        self.word::<8>("a float64").map(f64::from_le_bytes)
    }

    /// A `string` (UTF-8, its terminating NUL dropped).
    pub fn string(&mut self) -> Result<String, String> {
        self.align(4)?;
        let at = self.pos + 4;
        let len = self.u32()? as usize;
        let left = self.left();
        let bytes = self.take(len, "a string").map_err(|_| {
            format!("a string at byte {at} claims {len} bytes, the message has {left} left")
        })?;
        let text = bytes.strip_suffix(&[0]).unwrap_or(bytes);
        String::from_utf8(text.to_vec()).map_err(|e| format!("a string that is not UTF-8 ({e})"))
    }

    /// A sequence of elements that take at least `least` bytes each: its count is
    /// checked against the bytes left before its vector is made.
    pub fn sequence<T>(
        &mut self,
        least: usize,
        mut element: impl FnMut(&mut Self) -> Result<T, String>,
    ) -> Result<Vec<T>, String> {
        let at = self.pos + 4;
        let n = self.u32()? as usize;
        if n.saturating_mul(least.max(1)) > self.left() {
            return Err(format!(
                "a sequence of {n} elements at byte {at} cannot fit in the {} bytes left",
                self.left()
            ));
        }
        let mut out = Vec::with_capacity(n);
        for _ in 0..n {
            out.push(element(self)?);
        }
        Ok(out)
    }
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    fn read(r: &mut CdrReader<'_>) -> Result<Self, String> {
        Ok(Time {
            sec: r.i32()?,
            nanosec: r.u32()?,
        })
    }

    /// Nanoseconds since the clock's epoch.
    pub fn nanos(self) -> i64 {
        i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec)
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq)]
pub struct Header {
    /// When the data were taken.
    pub stamp: Time,
    /// The frame the data are in.
    pub frame_id: String,
}

impl Header {
    fn read(r: &mut CdrReader<'_>) -> Result<Self, String> {
        Ok(Header {
            stamp: Time::read(r)?,
            frame_id: r.string()?,
        })
    }
}

/// `geometry_msgs/msg/Vector3` and `geometry_msgs/msg/Point` (the same fields).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Xyz {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

impl Xyz {
    fn read(r: &mut CdrReader<'_>) -> Result<Self, String> {
        Ok(Xyz {
            x: r.f64()?,
            y: r.f64()?,
            z: r.f64()?,
        })
    }
}

/// `geometry_msgs/msg/Quaternion`: scalar last, as in every ROS message.
#[derive(Debug, Clone, Copy, PartialEq)]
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

impl Quaternion {
    fn read(r: &mut CdrReader<'_>) -> Result<Self, String> {
        Ok(Quaternion {
            x: r.f64()?,
            y: r.f64()?,
            z: r.f64()?,
            w: r.f64()?,
        })
    }
}

/// `geometry_msgs/msg/Transform`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    /// Metres.
    pub translation: Xyz,
    /// Unit quaternion.
    pub rotation: Quaternion,
}

impl Transform {
    fn read(r: &mut CdrReader<'_>) -> Result<Self, String> {
        Ok(Transform {
            translation: Xyz::read(r)?,
            rotation: Quaternion::read(r)?,
        })
    }
}

/// `geometry_msgs/msg/TransformStamped`: the pose of `child_frame_id` in
/// `header.frame_id`.
#[derive(Debug, Clone, PartialEq)]
pub struct TransformStamped {
    /// The parent frame and the stamp.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// The child's pose in the parent.
    pub transform: Transform,
}

impl TransformStamped {
    /// Bytes a transform takes at least: the stamp, two string lengths, seven
    /// `float64`.
    const LEAST: usize = 8 + 4 + 4 + 7 * 8;

    fn read(r: &mut CdrReader<'_>) -> Result<Self, String> {
        Ok(TransformStamped {
            header: Header::read(r)?,
            child_frame_id: r.string()?,
            transform: Transform::read(r)?,
        })
    }
}

/// `tf2_msgs/msg/TFMessage`, the message of `/tf` and `/tf_static`.
#[derive(Debug, Clone, PartialEq)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}

impl RosMessage for TfMessage {
    const TYPE: &'static str = "tf2_msgs/msg/TFMessage";

    fn read(r: &mut CdrReader<'_>) -> Result<Self, String> {
        Ok(TfMessage {
            transforms: r.sequence(TransformStamped::LEAST, TransformStamped::read)?,
        })
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RosPose {
    /// Metres.
    pub position: Xyz,
    /// Unit quaternion.
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseStamped {
    /// The frame the pose is in and the stamp.
    pub header: Header,
    /// The pose.
    pub pose: RosPose,
}

impl RosMessage for PoseStamped {
    const TYPE: &'static str = "geometry_msgs/msg/PoseStamped";

    fn read(r: &mut CdrReader<'_>) -> Result<Self, String> {
        Ok(PoseStamped {
            header: Header::read(r)?,
            pose: RosPose {
                position: Xyz::read(r)?,
                orientation: Quaternion::read(r)?,
            },
        })
    }
}

/// `sensor_msgs/msg/JointState`.
#[derive(Debug, Clone, PartialEq)]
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

    fn read(r: &mut CdrReader<'_>) -> Result<Self, String> {
        Ok(JointState {
            header: Header::read(r)?,
            name: r.sequence(4, CdrReader::string)?,
            position: r.sequence(8, CdrReader::f64)?,
            velocity: r.sequence(8, CdrReader::f64)?,
            effort: r.sequence(8, CdrReader::f64)?,
        })
    }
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

/// Longest MCAP record the importer reads, bytes (a chunk's compressed and its
/// uncompressed size alike): a corrupted length is refused before anything of that
/// size is allocated. rosbag2 writes chunks of about 1 MiB.
pub const MAX_RECORD_BYTES: usize = 64 << 20;

/// Reads every message of the MCAP file `path`, by topic. Corrupted or hostile
/// files are errors, never a panic or an allocation of what a length claims:
/// records longer than [`MAX_RECORD_BYTES`] are refused by the reader, and what the
/// `mcap` crate would still panic on is caught and reported as not readable.
pub fn read_bag(path: &Path) -> Result<Bag, BagError> {
    let name = path.display().to_string();
    let file = File::open(path).map_err(|cause| BagError::Unreadable {
        file: name.clone(),
        cause,
    })?;
    let not_mcap = |cause: String| BagError::NotMcap {
        file: name.clone(),
        cause,
    };
    let silent = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let read = std::panic::catch_unwind(|| read_messages(file));
    std::panic::set_hook(silent);
    let topics = match read {
        Ok(Ok(topics)) => topics,
        Ok(Err(cause)) => return Err(not_mcap(cause)),
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(ToString::to_string)
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            return Err(not_mcap(format!("corrupted ({what})")));
        }
    };
    Ok(Bag { name, topics })
}

/// The messages of `file`, by topic; the MCAP reader's error as text.
fn read_messages(file: File) -> Result<BTreeMap<String, Topic>, String> {
    let options =
        mcap::sans_io::LinearReaderOptions::default().with_record_length_limit(MAX_RECORD_BYTES);
    let mut topics: BTreeMap<String, Topic> = BTreeMap::new();
    for message in mcap::io::MessageReader::new_with_options(BufReader::new(file), options) {
        let message = message.map_err(|e| e.to_string())?;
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
    Ok(topics)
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
                decode_message::<T>(bytes).map_err(|cause| BagError::BadMessage {
                    file: self.name.clone(),
                    topic: topic.to_string(),
                    index,
                    expected: T::TYPE,
                    cause,
                })
            })
            .collect()
    }
}

/// One message's bytes decoded as `T`.
pub fn decode_message<T: RosMessage>(bytes: &[u8]) -> Result<T, String> {
    T::read(&mut CdrReader::new(bytes)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A TFMessage of `count` transforms (base -> tool) as rclcpp serialises it:
    /// the 4-byte encapsulation header, then the fields aligned from its end. For
    /// the first: count 0..4, sec 4..8, nanosec 8..12, frame_id 12..21 (length,
    /// "base\0"), pad to 24, child 24..33, pad to 40 for the first f64; the second's
    /// floats start at 128 (3 bytes of padding).
    fn tf_message(count: u32, little: bool) -> Vec<u8> {
        let word = |v: [u8; 4]| if little { v } else { [v[3], v[2], v[1], v[0]] };
        let mut b = vec![0x00, u8::from(little), 0x00, 0x00];
        b.extend(word(count.to_le_bytes()));
        for pad in [7, 3].into_iter().take(count as usize) {
            b.extend(word(7i32.to_le_bytes()));
            b.extend(word(500u32.to_le_bytes()));
            b.extend(word(5u32.to_le_bytes()));
            b.extend(b"base\0");
            b.extend([0; 3]);
            b.extend(word(5u32.to_le_bytes()));
            b.extend(b"tool\0");
            b.extend(vec![0; pad]);
            for v in [0.5f64, -1.0, 2.25, 0.0, 0.0, 0.0, 1.0] {
                b.extend(if little {
                    v.to_le_bytes()
                } else {
                    v.to_be_bytes()
                });
            }
        }
        b
    }

    #[test]
    fn decodes_ros2_cdr_with_its_encapsulation_header() {
        let m: TfMessage = decode_message(&tf_message(1, true)).unwrap();
        let t = &m.transforms[0];
        assert_eq!(t.header.stamp.nanos(), 7_000_000_500);
        assert_eq!(t.header.frame_id, "base");
        assert_eq!(t.child_frame_id, "tool");
        assert_eq!(t.transform.translation.z, 2.25);
        assert_eq!(t.transform.rotation.w, 1.0);
        assert_eq!(
            decode_message::<TfMessage>(&tf_message(1, false)).unwrap(),
            m
        );
    }

    /// A message that claims a 4 GiB string or a 2^32-element sequence is refused
    /// from its length alone (nothing of that size is allocated), as is one cut short.
    #[test]
    fn lengths_beyond_the_message_are_refused_before_allocating() {
        let mut bomb = vec![0x00, 0x01, 0x00, 0x00];
        bomb.extend(1u32.to_le_bytes());
        bomb.extend(7i32.to_le_bytes());
        bomb.extend(500u32.to_le_bytes());
        bomb.extend(0xFFFF_FFF0u32.to_le_bytes());
        bomb.resize(200, b'a');
        let e = decode_message::<TfMessage>(&bomb).unwrap_err();
        assert!(
            e.contains("a string at byte 16 claims 4294967280 bytes"),
            "{e}"
        );
        let mut many = vec![0x00, 0x01, 0x00, 0x00];
        many.extend(u32::MAX.to_le_bytes());
        let e = decode_message::<TfMessage>(&many).unwrap_err();
        assert!(e.contains("a sequence of 4294967295 elements"), "{e}");
        assert!(decode_message::<JointState>(&[0x00, 0x01, 0x00]).is_err());
        assert!(decode_message::<PoseStamped>(&[0x00, 0x07, 0x00, 0x00]).is_err());
    }

    /// Arbitrary bytes, and valid messages with bytes changed, never panic (a
    /// seeded generator, 30,000 cases over the three message types).
    #[test]
    fn arbitrary_bytes_never_panic() {
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let valid = tf_message(2, true);
        assert_eq!(
            decode_message::<TfMessage>(&valid)
                .unwrap()
                .transforms
                .len(),
            2
        );
        for case in 0..30_000 {
            let bytes: Vec<u8> = if case % 2 == 0 {
                let n = (next() % 300) as usize;
                (0..n).map(|_| next() as u8).collect()
            } else {
                let mut b = valid.clone();
                for _ in 0..1 + next() % 4 {
                    let at = (next() as usize) % b.len();
                    b[at] = next() as u8;
                }
                b.truncate((next() as usize) % (b.len() + 1));
                b
            };
            let _ = decode_message::<TfMessage>(&bytes);
            let _ = decode_message::<PoseStamped>(&bytes);
            let _ = decode_message::<JointState>(&bytes);
        }
    }
}
