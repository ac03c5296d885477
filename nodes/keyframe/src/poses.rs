//! Camera poses at image stamps: a bounded buffer of odometry poses (odom → base_link),
//! interpolated by lerp + slerp between the two neighbours of a stamp, composed with the static
//! transform chain base_link → … → camera_optical_frame.
//!
//! Stamps outside the buffer, or between two poses further apart than `max_gap`, are refused,
//! never extrapolated. Odometry with NaN/Inf, a quaternion far from unit length, a stamp going
//! backwards or a duplicate stamp is rejected with a reason the caller counts.
//!
//! Each pose keeps the variances of its odometry's covariance (the diagonal; interpolated like
//! the pose). A covariance of zeros is no covariance; one with NaN or a negative variance is
//! dropped and counted ([`PoseBuffer::bad_covariances`]), the pose itself kept.

use std::collections::{HashMap, VecDeque};

use nalgebra::{Isometry3, Translation3};
use uw_msgs::geometry::{PoseError, PoseVariance, pose_to_isometry, transform_to_isometry};
use uw_msgs::{Odometry, TFMessage};

/// Why a pose could not be stored or produced.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseLookupError {
    /// The odometry message is unusable.
    #[error("unusable pose: {0}")]
    BadPose(#[from] PoseError),
    /// The stamp is not after the newest one in the buffer.
    #[error("odometry stamp {stamp} ns is not after the previous one ({last} ns)")]
    NotIncreasing {
        /// The new stamp.
        stamp: u64,
        /// The newest buffered stamp.
        last: u64,
    },
    /// No odometry yet.
    #[error("no odometry received yet")]
    Empty,
    /// The stamp is before the oldest or after the newest buffered pose.
    #[error("stamp {stamp} ns is outside the odometry buffer [{first}, {last}] ns")]
    OutOfRange {
        /// The stamp asked for.
        stamp: u64,
        /// Oldest buffered stamp.
        first: u64,
        /// Newest buffered stamp.
        last: u64,
    },
    /// The neighbours are further apart than the allowed gap.
    #[error("odometry gap of {gap} ns around stamp {stamp} ns exceeds {max_gap} ns")]
    Gap {
        /// The stamp asked for.
        stamp: u64,
        /// The gap found.
        gap: u64,
        /// The limit.
        max_gap: u64,
    },
    /// The static transform chain does not connect the frames.
    #[error("no static transform chain from {parent} to {child}")]
    NoTransform {
        /// Parent frame.
        parent: String,
        /// Child frame.
        child: String,
    },
}

/// A bounded, time-ordered buffer of base poses.
#[derive(Debug, Clone)]
pub struct PoseBuffer {
    poses: VecDeque<(u64, Isometry3<f64>)>,
    /// The variances of each pose in `poses` (same order), where its odometry gave them.
    variances: VecDeque<Option<PoseVariance>>,
    capacity: usize,
    max_gap_ns: u64,
    bad_covariances: u64,
}

impl PoseBuffer {
    /// A buffer of at most `capacity` poses (at least 2) that interpolates across gaps of at
    /// most `max_gap_ns`.
    pub fn new(capacity: usize, max_gap_ns: u64) -> Self {
        // grows as poses arrive: a large bound (a whole dive offline) costs nothing up front
        let reserve = capacity.clamp(2, 4096);
        PoseBuffer {
            poses: VecDeque::with_capacity(reserve),
            variances: VecDeque::with_capacity(reserve),
            capacity: capacity.max(2),
            max_gap_ns,
            bad_covariances: 0,
        }
    }

    /// Odometry messages whose covariance was unusable (NaN, infinite or a negative variance):
    /// their poses were kept without variances.
    pub fn bad_covariances(&self) -> u64 {
        self.bad_covariances
    }

    /// Poses held.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Stamps (ns) of the oldest and newest pose held.
    pub fn span(&self) -> Option<(u64, u64)> {
        Some((self.poses.front()?.0, self.poses.back()?.0))
    }

    /// The poses held, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = &(u64, Isometry3<f64>)> {
        self.poses.iter()
    }

    /// Adds an odometry message (its header stamp and pose); the oldest pose goes when full.
    pub fn push_odometry(&mut self, odom: &Odometry) -> Result<(), PoseLookupError> {
        let pose = pose_to_isometry(&odom.pose.pose)?;
        let variance = self.variance_of(odom);
        self.push_with(odom.header.stamp.as_nanos(), pose, variance)
    }

    fn variance_of(&mut self, odom: &Odometry) -> Option<PoseVariance> {
        match PoseVariance::from_covariance(&odom.pose.covariance) {
            Ok(v) => v,
            Err(_) => {
                self.bad_covariances += 1;
                None
            }
        }
    }

    /// [`PoseBuffer::push_odometry`] for a live stream whose clock may restart (a bag played in
    /// a loop, a vehicle computer rebooted): a stamp more than `jump_back_ns` before the newest
    /// one empties the buffer and starts it again from this pose (as tf2 clears its buffer on a
    /// jump back in time), and `Ok(true)` says so. Smaller steps back are still rejected.
    pub fn push_odometry_live(&mut self, odom: &Odometry, jump_back_ns: u64) -> Result<bool, PoseLookupError> {
        let pose = pose_to_isometry(&odom.pose.pose)?;
        let stamp = odom.header.stamp.as_nanos();
        let jumped = self.poses.back().is_some_and(|&(last, _)| stamp.saturating_add(jump_back_ns) < last);
        if jumped {
            self.poses.clear();
            self.variances.clear();
        }
        let variance = self.variance_of(odom);
        self.push_with(stamp, pose, variance).map(|()| jumped)
    }

    /// Adds a pose at `stamp` (ns), without variances.
    pub fn push(&mut self, stamp: u64, pose: Isometry3<f64>) -> Result<(), PoseLookupError> {
        self.push_with(stamp, pose, None)
    }

    /// Adds a pose at `stamp` (ns) with the variances of its axes, where known.
    pub fn push_with(
        &mut self,
        stamp: u64,
        pose: Isometry3<f64>,
        variance: Option<PoseVariance>,
    ) -> Result<(), PoseLookupError> {
        if let Some(&(last, _)) = self.poses.back()
            && stamp <= last
        {
            return Err(PoseLookupError::NotIncreasing { stamp, last });
        }
        if self.poses.len() == self.capacity {
            self.poses.pop_front();
            self.variances.pop_front();
        }
        self.poses.push_back((stamp, pose));
        self.variances.push_back(variance);
        Ok(())
    }

    /// The variances at `stamp`, interpolated between its neighbours' (`None` where either
    /// neighbour has none, or where [`PoseBuffer::at`] has no pose).
    pub fn variance_at(&self, stamp: u64) -> Option<PoseVariance> {
        let (i, s) = self.neighbours(stamp).ok()?;
        match s {
            None => self.variances[i],
            Some(s) => Some(self.variances[i - 1]?.lerp(&self.variances[i]?, s)),
        }
    }

    /// The variances of the pose of a camera mounted at `mount` (base_link → camera) at `stamp`:
    /// the odometry's, moved by the mount's lever arm ([`PoseVariance::at_lever`]).
    pub fn camera_variance_at(&self, stamp: u64, mount: &Isometry3<f64>) -> Option<PoseVariance> {
        let base = self.at(stamp).ok()?;
        Some(self.variance_at(stamp)?.at_lever(&(base.rotation * mount.translation.vector)))
    }

    /// Where `stamp` falls: the index of the pose at or after it, and the fraction of the way
    /// from the one before (`None`: exactly at that pose).
    fn neighbours(&self, stamp: u64) -> Result<(usize, Option<f64>), PoseLookupError> {
        let (&(first, _), &(last, _)) = match (self.poses.front(), self.poses.back()) {
            (Some(f), Some(l)) => (f, l),
            _ => return Err(PoseLookupError::Empty),
        };
        if stamp < first || stamp > last {
            return Err(PoseLookupError::OutOfRange { stamp, first, last });
        }
        let i = self.poses.partition_point(|(t, _)| *t < stamp);
        let t1 = self.poses[i].0;
        if t1 == stamp {
            return Ok((i, None));
        }
        let t0 = self.poses[i - 1].0;
        let gap = t1 - t0;
        if gap > self.max_gap_ns {
            return Err(PoseLookupError::Gap { stamp, gap, max_gap: self.max_gap_ns });
        }
        Ok((i, Some((stamp - t0) as f64 / gap as f64)))
    }

    /// The pose at `stamp`, interpolated between its neighbours.
    pub fn at(&self, stamp: u64) -> Result<Isometry3<f64>, PoseLookupError> {
        let (i, s) = self.neighbours(stamp)?;
        let p1 = self.poses[i].1;
        let Some(s) = s else { return Ok(p1) };
        let p0 = self.poses[i - 1].1;
        let translation = p0.translation.vector.lerp(&p1.translation.vector, s);
        let rotation = p0.rotation.slerp(&p1.rotation, s);
        Ok(Isometry3::from_parts(Translation3::from(translation), rotation))
    }
}

/// Static transforms by child frame: child → (parent, parent→child).
#[derive(Debug, Clone, Default)]
pub struct StaticTransforms {
    edges: HashMap<String, (String, Isometry3<f64>)>,
}

impl StaticTransforms {
    /// Adds every transform of a `/tf_static` message; returns how many were rejected (bad
    /// values).
    pub fn add(&mut self, msg: &TFMessage) -> usize {
        let mut rejected = 0;
        for t in &msg.transforms {
            match transform_to_isometry(&t.transform) {
                Ok(iso) => {
                    let parent = t.header.frame_id.trim_start_matches('/').to_string();
                    self.edges.insert(t.child_frame_id.trim_start_matches('/').to_string(), (parent, iso));
                }
                Err(_) => rejected += 1,
            }
        }
        rejected
    }

    /// parent → child through the chain of static transforms (at most 64 links).
    pub fn lookup(&self, parent: &str, child: &str) -> Result<Isometry3<f64>, PoseLookupError> {
        let mut acc = Isometry3::identity();
        let mut frame = child.trim_start_matches('/').to_string();
        let target = parent.trim_start_matches('/');
        for _ in 0..64 {
            if frame == target {
                return Ok(acc);
            }
            let Some((p, iso)) = self.edges.get(&frame) else { break };
            acc = iso * acc;
            frame = p.clone();
        }
        Err(PoseLookupError::NoTransform { parent: parent.into(), child: child.into() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};
    use uw_msgs::geometry::isometry_to_transform;
    use uw_msgs::{Header, Quaternion, TransformStamped};

    fn pose(x: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::new(x, 0.0, 2.0), UnitQuaternion::from_euler_angles(0.0, 0.0, yaw))
    }

    #[test]
    fn interpolates_and_refuses_to_extrapolate() {
        let mut b = PoseBuffer::new(100, 100_000_000);
        b.push(1_000, pose(0.0, 0.0)).unwrap();
        b.push(21_000, pose(1.0, 0.4)).unwrap();
        let mid = b.at(11_000).unwrap();
        assert!((mid.translation.vector - Vector3::new(0.5, 0.0, 2.0)).norm() < 1e-12);
        assert!((mid.rotation.euler_angles().2 - 0.2).abs() < 1e-12);
        assert_eq!(b.at(1_000).unwrap(), pose(0.0, 0.0));
        assert!(matches!(b.at(999), Err(PoseLookupError::OutOfRange { .. })));
        assert!(matches!(b.at(21_001), Err(PoseLookupError::OutOfRange { .. })));
        assert!(matches!(b.push(21_000, pose(0.0, 0.0)), Err(PoseLookupError::NotIncreasing { .. })));
        assert!(matches!(b.push(5_000, pose(0.0, 0.0)), Err(PoseLookupError::NotIncreasing { .. })));
        let mut g = PoseBuffer::new(10, 5_000);
        g.push(0, pose(0.0, 0.0)).unwrap();
        g.push(10_000, pose(1.0, 0.0)).unwrap();
        assert!(matches!(g.at(5_000), Err(PoseLookupError::Gap { .. })));
        assert!(matches!(PoseBuffer::new(4, 1).at(0), Err(PoseLookupError::Empty)));
    }

    #[test]
    fn a_live_stream_that_jumps_back_in_time_starts_again() {
        let odom = |ns: u64, x: f64| {
            let mut o = Odometry::default();
            o.header.stamp = uw_msgs::Time::from_nanos(ns);
            o.pose.pose.position.x = x;
            o
        };
        let mut b = PoseBuffer::new(100, u64::MAX);
        let second = 1_000_000_000;
        for k in 0..5 {
            assert!(!b.push_odometry_live(&odom(10 * second + k * 100_000_000, k as f64), second).unwrap());
        }
        // a small step back is still rejected, the buffer kept
        assert!(matches!(
            b.push_odometry_live(&odom(10 * second + 100_000_000, 0.0), second),
            Err(PoseLookupError::NotIncreasing { .. })
        ));
        assert_eq!(b.len(), 5);
        // the bag starts over: the buffer restarts from the new pose
        assert!(b.push_odometry_live(&odom(second, 7.0), second).unwrap());
        assert_eq!(b.span(), Some((second, second)));
        assert_eq!(b.at(second).unwrap().translation.vector.x, 7.0);
        assert!(!b.push_odometry_live(&odom(second + 50_000_000, 8.0), second).unwrap());
        assert_eq!(b.len(), 2);
    }

    #[test]
    fn odometry_variances_are_interpolated_and_bad_covariances_counted() {
        let odom = |ns: u64, position_var: f64| {
            let mut o = Odometry::default();
            o.header.stamp = uw_msgs::Time::from_nanos(ns);
            o.pose.pose.position.x = ns as f64 * 1e-9;
            for axis in 0..3 {
                o.pose.covariance[axis * 7] = position_var;
                o.pose.covariance[(axis + 3) * 7] = 1e-4;
            }
            o
        };
        let mut b = PoseBuffer::new(10, u64::MAX);
        b.push_odometry(&odom(0, 0.01)).unwrap();
        b.push_odometry(&odom(1_000, 0.03)).unwrap();
        let mid = b.variance_at(250).unwrap();
        assert!((mid.diagonal[0] - 0.015).abs() < 1e-12 && (mid.diagonal[5] - 1e-4).abs() < 1e-15, "{mid:?}");
        assert_eq!(b.variance_at(1_000).unwrap().diagonal[1], 0.03);
        assert_eq!(b.variance_at(1_001), None, "no pose there, no variance");
        // zeros: no covariance; NaN: dropped and counted, the pose kept
        b.push_odometry(&odom(2_000, 0.0)).unwrap();
        let mut bad = odom(3_000, 0.01);
        bad.pose.covariance[4] = f64::NAN;
        b.push_odometry(&bad).unwrap();
        assert_eq!((b.len(), b.bad_covariances()), (4, 1));
        let half = b.variance_at(1_500).unwrap();
        assert_eq!(half.diagonal[..3], [0.0; 3], "position unknown at one end: unknown");
        let mut zeros = odom(4_000, 0.0);
        zeros.pose.covariance = [0.0; 36];
        b.push_odometry(&zeros).unwrap();
        assert_eq!(b.variance_at(4_000), None, "all zeros: no covariance");
        assert_eq!(b.variance_at(3_000), None);
        assert!((b.at(3_000).unwrap().translation.x - 3e-6).abs() < 1e-15);
        // capacity drops the oldest pose with its variances
        let mut small = PoseBuffer::new(2, u64::MAX);
        for k in 0..3 {
            small.push_odometry(&odom(k * 10, 0.01 * (k + 1) as f64)).unwrap();
        }
        assert_eq!(small.variance_at(10).unwrap().diagonal[0], 0.02);
        assert_eq!(small.variance_at(20).unwrap().diagonal[0], 0.03);
        // a camera 0.5 m ahead of base_link: the yaw's uncertainty (1e-4 rad²) moves it sideways
        let mount = Isometry3::translation(0.5, 0.0, 0.0);
        let camera = small.camera_variance_at(20, &mount).unwrap();
        assert!((camera.diagonal[1] - (0.03 + 1e-4 * 0.25)).abs() < 1e-15, "{camera:?}");
    }

    #[test]
    fn bounded_and_rejects_bad_odometry() {
        let mut b = PoseBuffer::new(3, u64::MAX);
        for k in 0..10 {
            b.push(k, pose(k as f64, 0.0)).unwrap();
        }
        assert_eq!(b.len(), 3);
        let mut odom = Odometry::default();
        odom.pose.pose.orientation = Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 0.0 };
        assert!(matches!(b.push_odometry(&odom), Err(PoseLookupError::BadPose(_))));
        odom.pose.pose.orientation = Quaternion::default();
        odom.pose.pose.position.x = f64::NAN;
        assert!(matches!(b.push_odometry(&odom), Err(PoseLookupError::BadPose(PoseError::NonFinite))));
    }

    #[test]
    fn static_chain_composes_links() {
        let link = |parent: &str, child: &str, iso: Isometry3<f64>| TransformStamped {
            header: Header { frame_id: parent.into(), ..Default::default() },
            child_frame_id: child.into(),
            transform: isometry_to_transform(&iso),
        };
        let a =
            Isometry3::from_parts(Translation3::new(0.4, 0.0, -0.2), UnitQuaternion::from_euler_angles(0.0, 0.9, 0.0));
        let b = Isometry3::from_parts(
            Translation3::new(0.0, 0.05, 0.0),
            UnitQuaternion::from_euler_angles(-1.57, 0.0, -1.57),
        );
        let mut tf = StaticTransforms::default();
        let msg = TFMessage {
            transforms: vec![link("base_link", "camera_link", a), link("camera_link", "camera_optical_frame", b)],
        };
        assert_eq!(tf.add(&msg), 0);
        let chain = tf.lookup("base_link", "camera_optical_frame").unwrap();
        assert!((chain.to_homogeneous() - (a * b).to_homogeneous()).norm() < 1e-9);
        assert!(tf.lookup("base_link", "dvl").is_err());
        assert_eq!(tf.lookup("base_link", "base_link").unwrap(), Isometry3::identity());
    }
}
