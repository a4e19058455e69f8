//! A simulated URG-04LX scan for the core's benchmarks and integration tests: 682 beams
//! of a 6 x 4 m box with a pillar, traced analytically (no simulator crate needed).

use lislam_core::{LaserScan, Pose2, ScanGeometry, Stamp};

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
        .map(|i| {
            let a = pose.theta + geometry.angle(i);
            let (dx, dy) = (a.cos(), a.sin());
            let mut t = f64::INFINITY;
            for (n, d) in [(dx, 3.013 - pose.x), (-dx, 2.987 + pose.x)] {
                if n > 1e-9 {
                    t = t.min(d / n);
                }
            }
            for (n, d) in [(dy, 2.007 - pose.y), (-dy, 1.991 + pose.y)] {
                if n > 1e-9 {
                    t = t.min(d / n);
                }
            }
            let (cx, cy) = (1.0 - pose.x, 0.5 - pose.y);
            let b = cx * dx + cy * dy;
            let disc = b * b - (cx * cx + cy * cy - 0.04);
            if disc > 0.0 && b - disc.sqrt() > 0.0 {
                t = t.min(b - disc.sqrt());
            }
            t as f32
        })
        .collect();
    LaserScan {
        stamp: Stamp::from_micros(k * 100_000),
        geometry,
        ranges,
        odometry: None,
    }
}
