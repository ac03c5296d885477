//! A node's clock: the system clock, or with `use_sim_time` the time on `/clock`
//! (rosgraph_msgs/Clock, as `bag_play --clock` and `ros2 bag play --clock` publish it). As in
//! ROS 2, simulated time is zero until the first `/clock` message, and a clock that jumps back
//! (a bag started over) is reported, for the node to reset what depends on time.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use uw_msgs::{Clock, Time};

use crate::{Qos, RosNode, Subscription};

/// A jump back of the simulated clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockJump {
    /// The time before the jump, ns.
    pub from_ns: u64,
    /// The time after it, ns.
    pub to_ns: u64,
}

/// The time a node stamps with; cheap to clone and read from any thread.
#[derive(Debug, Clone)]
pub struct ClockHandle {
    /// `None`: the system clock; else the latest `/clock` time, ns.
    sim_ns: Option<Arc<AtomicU64>>,
}

impl ClockHandle {
    /// The system clock.
    pub fn system() -> Self {
        ClockHandle { sim_ns: None }
    }

    /// Now, by this clock.
    pub fn now(&self) -> Time {
        match &self.sim_ns {
            None => crate::wall_time(),
            Some(ns) => Time::from_nanos(ns.load(Ordering::SeqCst)),
        }
    }
}

/// The node's clock, with its `/clock` subscription when simulated.
pub struct NodeClock {
    handle: ClockHandle,
    sub: Option<Subscription<Clock>>,
}

impl NodeClock {
    /// With `use_sim_time`, subscribes to `/clock` (best effort, which matches any publisher);
    /// else the system clock.
    pub fn new(node: &mut RosNode, use_sim_time: bool) -> anyhow::Result<Self> {
        if !use_sim_time {
            return Ok(NodeClock { handle: ClockHandle::system(), sub: None });
        }
        let sub = node.subscribe::<Clock>("/clock", Qos::SensorData)?;
        Ok(NodeClock { handle: ClockHandle { sim_ns: Some(Arc::new(AtomicU64::new(0))) }, sub: Some(sub) })
    }

    /// A handle reading this clock.
    pub fn handle(&self) -> ClockHandle {
        self.handle.clone()
    }

    /// Now, by this clock.
    pub fn now(&self) -> Time {
        self.handle.now()
    }

    /// Takes the waiting `/clock` messages. Returns the jump when the clock went back by more
    /// than a millisecond (logged); undecodable messages are skipped.
    pub fn poll(&mut self, node: &str) -> Option<ClockJump> {
        let (Some(sub), Some(ns)) = (&self.sub, &self.handle.sim_ns) else { return None };
        let mut jump = None;
        crate::drain(sub, |m| match m {
            Ok(c) => {
                if let Some(j) = advance(ns, c.clock.as_nanos()) {
                    log::warn!(
                        "{node}: /clock jumped back from {:.3} s to {:.3} s: time-dependent state reset",
                        j.from_ns as f64 * 1e-9,
                        j.to_ns as f64 * 1e-9
                    );
                    jump = Some(j);
                }
            }
            Err(e) => log::warn!("{node}: undecodable /clock message: {e}"),
        });
        jump
    }
}

/// Sets the simulated time to `to_ns`; a step back of more than 1 ms is a jump.
fn advance(ns: &AtomicU64, to_ns: u64) -> Option<ClockJump> {
    let from_ns = ns.swap(to_ns, Ordering::SeqCst);
    (to_ns + 1_000_000 < from_ns).then_some(ClockJump { from_ns, to_ns })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simulated_time_follows_the_clock_and_reports_jumps_back() {
        let ns = Arc::new(AtomicU64::new(0));
        let handle = ClockHandle { sim_ns: Some(ns.clone()) };
        assert_eq!(handle.now(), Time::default(), "zero before the first /clock");
        assert_eq!(advance(&ns, 5_000_000_000), None);
        assert_eq!(handle.now(), Time { sec: 5, nanosec: 0 });
        assert_eq!(advance(&ns, 4_999_500_000), None, "reordered by half a millisecond: not a jump");
        assert_eq!(advance(&ns, 6_000_000_000), None);
        assert_eq!(advance(&ns, 1_000_000_000), Some(ClockJump { from_ns: 6_000_000_000, to_ns: 1_000_000_000 }));
        assert_eq!(handle.now(), Time { sec: 1, nanosec: 0 });
        let wall = ClockHandle::system().now();
        assert!(wall.sec > 1_700_000_000, "{wall:?}");
    }
}
