//! ROS 2 messages used by uwrecon.
//!
//! Every message is a plain serde struct whose fields are in the order of its `.msg` file, so
//! it serializes to the same CDR bytes as ros2-client / RustDDS put on the wire (they use the
//! same `cdr-encoding` crate). Each type implements [`RosMessage`]: its ROS name
//! (`sensor_msgs/msg/Image`), its DDS name (`sensor_msgs::msg::dds_::Image_`) and the full
//! message definition as rosbag2 writes it into MCAP schemas.
//!
//! `uint8[]` payloads use `serde_bytes`, which cdr-encoding ≥ 0.11 encodes as a CDR sequence
//! (u32 length, then the bytes) in one copy. (cdr-encoding 0.10 wrote no length prefix for
//! `serialize_bytes`; the `wire_compat` tests pin the behaviour we rely on.)

pub mod camera;
pub mod cdr;
mod definitions;
pub mod geometry;
pub mod image_conv;
pub mod types;

pub use camera::Intrinsics;
pub use cdr::{CdrError, ENCAPSULATION_CDR_LE, decode, encode};
pub use types::*;

/// A ROS 2 message type with its names and rosbag2 message definition.
pub trait RosMessage: serde::Serialize + serde::de::DeserializeOwned {
    /// Full ROS name, e.g. `sensor_msgs/msg/Image`.
    const ROS_NAME: &'static str;
    /// Text of this type's own `.msg` file (no dependencies).
    const MSG_TEXT: &'static str;

    /// Appends the direct dependencies of this type as (ROS name, own `.msg` text, their
    /// dependencies) in field order; used to build [`RosMessage::definition`].
    fn dependencies() -> Vec<definitions::Dependency>;

    /// Rough size in bytes of the serialized message, used to size the output buffer once.
    fn size_hint(&self) -> usize {
        256
    }

    /// DDS type name, e.g. `sensor_msgs::msg::dds_::Image_`.
    fn dds_name() -> String {
        definitions::dds_name(Self::ROS_NAME)
    }

    /// Full message definition as rosbag2 writes it: the type's own text, then each
    /// dependency (depth first, each once) after a line of 80 `=` and `MSG: pkg/Type`.
    fn definition() -> String {
        definitions::full_definition(Self::MSG_TEXT, &Self::dependencies())
    }
}

pub use definitions::{Dependency, dds_name, normalize_type_name};

/// Code generic over a message type, run by [`visit_known_type`] for the type a name stands for.
pub trait MessageTypeVisitor {
    /// What the visit returns.
    type Output;
    /// Called with `M` the message type.
    fn visit<M: RosMessage + Clone + std::fmt::Debug + Send + Sync + 'static>(self) -> Self::Output;
}

/// ROS names of the message types uwrecon can decode, in the order of [`visit_known_type`].
pub const KNOWN_TYPES: &[&str] = &[
    Image::ROS_NAME,
    CompressedImage::ROS_NAME,
    CameraInfo::ROS_NAME,
    Odometry::ROS_NAME,
    TFMessage::ROS_NAME,
    PoseStamped::ROS_NAME,
    Path::ROS_NAME,
    TransformStamped::ROS_NAME,
    Keyframe::ROS_NAME,
    TrainingStatus::ROS_NAME,
    Header::ROS_NAME,
    Clock::ROS_NAME,
    DiagnosticArray::ROS_NAME,
    PointCloud2::ROS_NAME,
];

/// Runs `visitor` with the type named `type_name` (a ROS name, `pkg/msg/Type`); `None` when the
/// type is not one of [`KNOWN_TYPES`].
pub fn visit_known_type<V: MessageTypeVisitor>(type_name: &str, visitor: V) -> Option<V::Output> {
    macro_rules! known {
        ($($t:ty),*) => {
            $(if type_name == <$t>::ROS_NAME { return Some(visitor.visit::<$t>()); })*
        };
    }
    known!(
        Image,
        CompressedImage,
        CameraInfo,
        Odometry,
        TFMessage,
        PoseStamped,
        Path,
        TransformStamped,
        Keyframe,
        TrainingStatus,
        Header,
        Clock,
        DiagnosticArray,
        PointCloud2
    );
    None
}

#[cfg(test)]
mod known_type_tests {
    use super::*;

    struct Name;
    impl MessageTypeVisitor for Name {
        type Output = &'static str;
        fn visit<M: RosMessage + Clone + std::fmt::Debug + Send + Sync + 'static>(self) -> &'static str {
            M::ROS_NAME
        }
    }

    #[test]
    fn every_known_type_is_visited_as_itself() {
        for name in KNOWN_TYPES {
            assert_eq!(visit_known_type(name, Name), Some(*name));
        }
        assert_eq!(visit_known_type("std_msgs/msg/String", Name), None);
    }
}
