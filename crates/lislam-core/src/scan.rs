//! Laser scans, their geometry, and preprocessing into matchable points.

use crate::pose::{Point2, Pose2};
use crate::stamp::Stamp;
use serde::{Deserialize, Serialize};

/// The fixed geometry of a planar laser range finder.
///
/// Beam `i` points at `angle_min + i * angle_increment` in the sensor frame
/// (counter-clockwise positive, 0 straight ahead).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScanGeometry {
    /// Angle of the first beam (rad).
    pub angle_min: f64,
    /// Angle between consecutive beams (rad); negative for clockwise scanners.
    pub angle_increment: f64,
    /// Number of beams per scan.
    pub beams: usize,
    /// Shortest valid range (m); shorter readings are error codes or self-hits.
    pub range_min: f64,
    /// Longest valid range (m); readings at or beyond it mean "no return".
    pub range_max: f64,
    /// Where the sensor sits on the robot: `robot_from_sensor`.
    pub robot_from_sensor: Pose2,
}

/// The range that nine in ten of `points` (robot frame) lie within: a scan's typical
/// far range, which sets the angular step of a search (a cell there), robust to a few
/// stray long readings. `scratch` holds the ranges; `None` for no points.
pub(crate) fn far_range(points: &[Point2], scratch: &mut Vec<f64>) -> Option<f64> {
    scratch.clear();
    scratch.extend(points.iter().map(|p| p.norm()));
    let k = (scratch.len() * 9 / 10).min(scratch.len().checked_sub(1)?);
    Some(*scratch.select_nth_unstable_by(k, f64::total_cmp).1)
}

impl ScanGeometry {
    /// Direction of beam `i` in the sensor frame (rad).
    pub fn angle(&self, i: usize) -> f64 {
        self.angle_min + i as f64 * self.angle_increment
    }

    /// Angle of the last beam (rad).
    pub fn angle_max(&self) -> f64 {
        self.angle(self.beams.saturating_sub(1))
    }

    /// Whether a reading counts as a real return.
    ///
    /// NaN, infinities, negative values, readings below `range_min` (URG error codes are
    /// small integers in millimetres) and readings at or beyond `range_max` are not.
    #[inline]
    pub fn is_valid(&self, r: f32) -> bool {
        // Compare in the readings' own precision: 5.6f32 is below 5.6f64.
        r.is_finite() && r >= self.range_min as f32 && r < self.range_max as f32
    }
}

/// One sweep of the laser: ranges in metres, with the robot's odometry if the log has it.
#[derive(Debug, Clone, PartialEq)]
pub struct LaserScan {
    /// When the sweep was taken.
    pub stamp: Stamp,
    /// Beam geometry.
    pub geometry: ScanGeometry,
    /// One reading per beam (m); invalid readings are kept as they came (see
    /// [`ScanGeometry::is_valid`]) so nothing is lost before preprocessing.
    pub ranges: Vec<f32>,
    /// The robot's odometry pose `odom_from_robot` at `stamp`, if known.
    pub odometry: Option<Pose2>,
}

impl LaserScan {
    /// Number of valid readings.
    pub fn valid_count(&self) -> usize {
        self.ranges
            .iter()
            .filter(|r| self.geometry.is_valid(**r))
            .count()
    }
}

/// Options of [`Preprocessor`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PreprocessOptions {
    /// Readings nearer than this are dropped (m), on top of the sensor's own
    /// `range_min`: parts of the robot or the hand holding the sensor. Default 0.1.
    pub min_range: f64,
    /// Readings farther than this are dropped (m), on top of the sensor's own
    /// `range_max`. Far returns of a 1-degree scanner are sparse and noisy; 30 m as in
    /// Cartographer's 2D defaults. Default 30.
    pub max_range: f64,
    /// Keep a point only when it is at least this far (m) from the last kept point,
    /// except at range discontinuities, which are always kept. 0 keeps every point.
    /// Default 0.02 (half a 4 cm cell): the URG's 0.35-degree beams are millimetres
    /// apart near the sensor, where they add cost and no information.
    pub min_point_spacing: f64,
    /// A jump in range between neighbouring beams larger than this fraction of the
    /// range marks an edge whose points are always kept. Default 0.1.
    pub edge_jump_ratio: f64,
}

impl Default for PreprocessOptions {
    fn default() -> Self {
        Self {
            min_range: 0.1,
            max_range: 30.0,
            min_point_spacing: 0.02,
            edge_jump_ratio: 0.1,
        }
    }
}

/// Turns a [`LaserScan`] into points in the robot frame, reusing its buffer.
#[derive(Debug, Clone)]
pub struct Preprocessor {
    options: PreprocessOptions,
    points: Vec<Point2>,
}

impl Preprocessor {
    /// A preprocessor with the given options.
    pub fn new(options: PreprocessOptions) -> Self {
        Self {
            options,
            points: Vec::new(),
        }
    }

    /// The options in use.
    pub fn options(&self) -> &PreprocessOptions {
        &self.options
    }

    /// The points of the last [`Preprocessor::process`].
    pub fn points(&self) -> &[Point2] {
        &self.points
    }

    /// Valid beams as points in the robot frame (`robot_from_sensor` applied), thinned
    /// to `min_point_spacing` while keeping edge points. The returned slice lives until
    /// the next call.
    pub fn process(&mut self, scan: &LaserScan) -> &[Point2] {
        let g = &scan.geometry;
        let o = &self.options;
        let lo = g.range_min.max(o.min_range);
        let hi = g.range_max.min(o.max_range);
        self.points.clear();
        let spacing2 = o.min_point_spacing * o.min_point_spacing;
        let n = scan.ranges.len().min(g.beams);
        let mut last_kept: Option<Point2> = None;
        let mut prev_range: Option<f64> = None;
        for i in 0..n {
            let r32 = scan.ranges[i];
            if !g.is_valid(r32) {
                prev_range = None;
                continue;
            }
            let r = f64::from(r32);
            if r < lo || r > hi {
                prev_range = None;
                continue;
            }
            let next_range = scan
                .ranges
                .get(i + 1)
                .filter(|v| g.is_valid(**v))
                .map(|v| f64::from(*v));
            let is_edge = |other: Option<f64>| match other {
                Some(q) => (q - r).abs() > o.edge_jump_ratio * r,
                None => true,
            };
            let edge = is_edge(prev_range) || is_edge(next_range);
            prev_range = Some(r);
            let a = g.angle(i);
            let p = Point2::new(r * a.cos(), r * a.sin());
            let keep = match last_kept {
                None => true,
                Some(q) => {
                    edge || {
                        let dx = p.x - q.x;
                        let dy = p.y - q.y;
                        dx * dx + dy * dy >= spacing2
                    }
                }
            };
            if keep {
                last_kept = Some(p);
                self.points.push(g.robot_from_sensor.transform(p));
            }
        }
        &self.points
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geometry(beams: usize) -> ScanGeometry {
        ScanGeometry {
            angle_min: -std::f64::consts::FRAC_PI_2,
            angle_increment: std::f64::consts::PI / beams as f64,
            beams,
            range_min: 0.02,
            range_max: 5.6,
            robot_from_sensor: Pose2::IDENTITY,
        }
    }

    fn scan(ranges: Vec<f32>) -> LaserScan {
        LaserScan {
            stamp: Stamp(0),
            geometry: geometry(ranges.len()),
            ranges,
            odometry: None,
        }
    }

    #[test]
    fn invalid_readings_are_dropped() {
        let s = scan(vec![
            f32::NAN,
            f32::INFINITY,
            -1.0,
            0.007,
            5.6,
            7.0,
            f32::NEG_INFINITY,
            1.0,
        ]);
        assert_eq!(s.valid_count(), 1);
        let mut p = Preprocessor::new(PreprocessOptions::default());
        let pts = p.process(&s);
        assert_eq!(pts.len(), 1);
    }

    #[test]
    fn beam_directions_follow_geometry() {
        let mut ranges = vec![f32::NAN; 4];
        ranges[0] = 2.0; // -90 degrees: to the robot's right
        let s = scan(ranges);
        let mut p = Preprocessor::new(PreprocessOptions::default());
        let pts = p.process(&s);
        assert!((pts[0].x).abs() < 1e-9 && (pts[0].y + 2.0).abs() < 1e-6);
    }

    #[test]
    fn mounting_offset_is_applied() {
        let mut s = scan(vec![f32::NAN, f32::NAN, 1.0, f32::NAN]);
        s.geometry.robot_from_sensor = Pose2::new(0.145, 0.0, 0.0);
        let mut p = Preprocessor::new(PreprocessOptions::default());
        let pts = p.process(&s);
        assert!((pts[0].x - 1.145).abs() < 1e-6);
    }

    #[test]
    fn thinning_keeps_spacing_and_edges() {
        // A flat wall of dense beams with a step in the middle.
        let n = 400;
        let mut ranges = vec![1.0f32; n];
        for r in ranges.iter_mut().skip(200) {
            *r = 2.0;
        }
        let s = scan(ranges);
        let mut p = Preprocessor::new(PreprocessOptions {
            min_point_spacing: 0.05,
            ..Default::default()
        });
        let pts: Vec<Point2> = p.process(&s).to_vec();
        assert!(pts.len() < n / 2, "thinned to {}", pts.len());
        // Both sides of the step are kept.
        let has_near_edge = pts
            .iter()
            .any(|q| (q.norm() - 1.0).abs() < 1e-3 && q.y.abs() < 0.01);
        let has_far_edge = pts.iter().any(|q| (q.norm() - 2.0).abs() < 1e-3);
        assert!(has_near_edge && has_far_edge);
        // Thinned points are at least the spacing apart, except edge points.
        let mut close_pairs = 0;
        for w in pts.windows(2) {
            if w[0].distance(w[1]) < 0.05 {
                close_pairs += 1;
            }
        }
        assert!(close_pairs <= 2, "{close_pairs} close pairs");
    }
}
