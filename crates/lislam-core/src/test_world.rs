//! Worlds of wall segments for the core's tests: exact ray casting and 360-beam scans.

use crate::pose::{Point2, Pose2};
use crate::scan::{LaserScan, ScanGeometry};
use crate::stamp::Stamp;

/// A wall from one point to another.
pub type Wall = (Point2, Point2);

/// Walls of a 10 x 7 m floor with an inner corridor wall, two pillars and a slanted
/// post, so that no two places look alike.
pub fn floor() -> Vec<Wall> {
    let p = Point2::new;
    vec![
        (p(0.0, 0.0), p(10.0, 0.0)),
        (p(10.0, 0.0), p(10.0, 7.0)),
        (p(10.0, 7.0), p(0.0, 7.0)),
        (p(0.0, 7.0), p(0.0, 0.0)),
        (p(2.0, 3.0), p(7.5, 3.0)),
        (p(7.5, 3.0), p(7.5, 4.2)),
        (p(3.0, 5.5), p(3.6, 5.5)),
        (p(3.6, 5.5), p(3.6, 6.1)),
        (p(8.5, 1.0), p(9.0, 1.6)),
    ]
}

/// Distance from `origin` along heading `angle` to the nearest wall, if any.
pub fn ray(walls: &[Wall], origin: Point2, angle: f64) -> Option<f64> {
    let (dx, dy) = (angle.cos(), angle.sin());
    let mut best: Option<f64> = None;
    for (p, q) in walls {
        let (ex, ey) = (q.x - p.x, q.y - p.y);
        let den = dx * ey - dy * ex;
        if den.abs() < 1e-12 {
            continue;
        }
        let (wx, wy) = (p.x - origin.x, p.y - origin.y);
        let t = (wx * ey - wy * ex) / den;
        let u = (wx * dy - wy * dx) / den;
        if t > 0.0 && (0.0..=1.0).contains(&u) && best.is_none_or(|b| t < b) {
            best = Some(t);
        }
    }
    best
}

/// An exact 360-beam scan from `pose`; beams beyond `range_max` read infinity.
pub fn scan_360(walls: &[Wall], range_max: f64, pose: Pose2, stamp: Stamp) -> LaserScan {
    let geometry = ScanGeometry {
        angle_min: -std::f64::consts::PI,
        angle_increment: std::f64::consts::TAU / 360.0,
        beams: 360,
        range_min: 0.05,
        range_max,
        robot_from_sensor: Pose2::IDENTITY,
    };
    let ranges = (0..360)
        .map(
            |i| match ray(walls, pose.translation(), pose.theta + geometry.angle(i)) {
                Some(r) if r <= range_max => r as f32,
                _ => f32::INFINITY,
            },
        )
        .collect();
    LaserScan {
        stamp,
        geometry,
        ranges,
        odometry: None,
    }
}
