//! The `offered_qos_profiles` channel metadata rosbag2 writes and reads.

/// QoS a topic was offered with, recorded so that `ros2 bag play` (and our bag_play) can
/// publish it the same way.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TopicQos {
    /// Sensor data: best effort, volatile, keep last 5 (camera and render topics).
    SensorData,
    /// Reliable, volatile, keep last 10 (odometry, keyframes, status).
    Reliable,
    /// Reliable, transient local, keep last 1 (`/tf_static`, latched topics).
    TransientLocal,
}

impl TopicQos {
    /// The profile as rosbag2 writes it in `offered_qos_profiles` (YAML list with one entry;
    /// enum values as integers like rosbag2 from Humble on: reliability 1 = reliable,
    /// 2 = best effort; durability 1 = transient local, 2 = volatile; history 1 = keep last).
    pub fn to_rosbag2_yaml(self) -> String {
        let (reliability, durability, depth) = match self {
            TopicQos::SensorData => (2, 2, 5),
            TopicQos::Reliable => (1, 2, 10),
            TopicQos::TransientLocal => (1, 1, 1),
        };
        let inf = "\n    sec: 9223372036\n    nsec: 854775807";
        format!(
            "- history: 1\n  depth: {depth}\n  reliability: {reliability}\n  durability: {durability}\n  deadline:{inf}\n  lifespan:{inf}\n  liveliness: 1\n  liveliness_lease_duration:{inf}\n  avoid_ros_namespace_conventions: false\n"
        )
    }

    /// Reads back the profile from `offered_qos_profiles` text written by rosbag2 (any
    /// distro: integer or string enum values). Unknown or missing text gives `None`.
    pub fn from_rosbag2_yaml(text: &str) -> Option<TopicQos> {
        let mut reliable = None;
        let mut transient = None;
        for line in text.lines() {
            let line = line.trim().trim_start_matches("- ");
            if let Some(v) = line.strip_prefix("reliability:") {
                reliable = Some(matches!(v.trim(), "1" | "reliable"));
            } else if let Some(v) = line.strip_prefix("durability:") {
                transient = Some(matches!(v.trim(), "1" | "transient_local"));
            }
        }
        match (reliable?, transient.unwrap_or(false)) {
            (_, true) => Some(TopicQos::TransientLocal),
            (true, false) => Some(TopicQos::Reliable),
            (false, false) => Some(TopicQos::SensorData),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaml_round_trip() {
        for q in [TopicQos::SensorData, TopicQos::Reliable, TopicQos::TransientLocal] {
            assert_eq!(TopicQos::from_rosbag2_yaml(&q.to_rosbag2_yaml()), Some(q));
        }
        let jazzy = "- history: keep_last\n  depth: 1\n  reliability: reliable\n  durability: transient_local\n";
        assert_eq!(TopicQos::from_rosbag2_yaml(jazzy), Some(TopicQos::TransientLocal));
        assert_eq!(TopicQos::from_rosbag2_yaml(""), None);
    }
}
