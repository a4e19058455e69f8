//! A simulated URG-04LX scan for the core's benchmarks and integration tests: 682 beams
//! of the 6 x 4 m box with a pillar of the core's own tests (`src/box_room.rs`), traced
//! analytically (no simulator crate needed).

use lislam_core::{LaserScan, Pose2, ScanGeometry, Stamp};

#[path = "../../src/box_room.rs"]
mod box_room;

/// A 682-beam scan of a 6 x 4 m box with a pillar, from `pose`.
pub fn urg_box_scan(pose: Pose2, k: i64) -> LaserScan {
    let geometry = ScanGeometry {
        angle_min: (44.0 - 384.0) * std::f64::consts::TAU / 1024.0,
        angle_increment: std::f64::consts::TAU / 1024.0,
        beams: 682,
        range_min: 0.02,
        range_max: 5.6,
        robot_from_sensor: Pose2::IDENTITY,
    };
    let ranges = (0..682)
        .map(|i| box_room::range(pose.x, pose.y, pose.theta + geometry.angle(i)) as f32)
        .collect();
    LaserScan {
        stamp: Stamp::from_micros(k * 100_000),
        geometry,
        ranges,
        odometry: None,
    }
}
