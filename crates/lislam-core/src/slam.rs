//! The per-scan pipeline: preprocess, predict, register, update.

use crate::grid::{CellIndex, GridError, GridOptions, ProbabilityGrid};
use crate::matcher::{MatchPyramid, MatcherOptions, ScanMatcher};
use crate::pose::{Point2, Pose2};
use crate::scan::{LaserScan, PreprocessOptions, Preprocessor};
use crate::stamp::Stamp;
use crate::update::{MapUpdater, UpdaterOptions};
use serde::{Deserialize, Serialize};

/// Options of the motion prediction that seeds the matcher.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotionOptions {
    /// Predict from the log's odometry when scans carry it. Default true.
    pub use_odometry: bool,
    /// Without odometry, extrapolate the last motion (constant velocity), scaled by the
    /// ratio of the scan intervals (at most 2x), when scans are at most this far apart
    /// (s). Sparser scans (benchmark logs keep one per metre of travel, seconds apart)
    /// or unusable stamps predict no motion and leave it to the matcher's search:
    /// measured on the Radish logs, extrapolating over such gaps does worse. Default 1.
    pub max_gap: f64,
}

impl Default for MotionOptions {
    fn default() -> Self {
        Self {
            use_odometry: true,
            max_gap: 1.0,
        }
    }
}

/// All options of the pipeline, one struct per component.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct SlamOptions {
    /// The map grid.
    pub grid: GridOptions,
    /// Turning scans into points.
    pub preprocess: PreprocessOptions,
    /// Motion prediction.
    pub motion: MotionOptions,
    /// Scan-to-map matching.
    pub matcher: MatcherOptions,
    /// The map update.
    pub updater: UpdaterOptions,
}

/// Errors building the pipeline.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SlamError {
    /// The grid options are invalid.
    #[error(transparent)]
    Grid(#[from] GridError),
}

/// What happened to one scan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ScanStatus {
    /// The first scan: it starts the map.
    First,
    /// Matched and merged into the map.
    Inserted,
    /// The matcher could not match it: not merged; the pose is the prediction.
    Rejected,
    /// Too few valid readings to do anything with; the pose is the prediction.
    Empty,
}

/// The result of processing one scan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanOutcome {
    /// The scan's stamp.
    pub stamp: Stamp,
    /// Estimated `world_from_robot`.
    pub pose: Pose2,
    /// Match quality (see [`crate::matcher::MatchResult::quality`]); 1 for the first scan.
    pub quality: f32,
    /// Whether the matcher fell back to its correlative search.
    pub searched: bool,
    /// What was done with the scan.
    pub status: ScanStatus,
    /// Points used after preprocessing.
    pub points: usize,
}

/// Running totals of a mapping run.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct SlamStats {
    /// Scans processed.
    pub scans: usize,
    /// Scans merged into the map (the first included).
    pub inserted: usize,
    /// Scans the matcher rejected.
    pub rejected: usize,
    /// Scans with too few valid readings.
    pub empty: usize,
    /// Scans for which the correlative search ran.
    pub searched: usize,
}

#[derive(Debug, Clone, Copy)]
struct Motion {
    pose: Pose2,
    stamp: Stamp,
    odometry: Option<Pose2>,
}

/// The SLAM pipeline of Fujiki & Toda: each scan is matched against the map built so far
/// and then merged into it with the configured updater.
#[derive(Debug, Clone)]
pub struct Slam {
    options: SlamOptions,
    grid: ProbabilityGrid,
    pyramid: MatchPyramid,
    preprocessor: Preprocessor,
    matcher: ScanMatcher,
    updater: MapUpdater,
    last: Option<Motion>,
    /// Motion over the last interval and its length (s), for constant velocity.
    velocity: Option<(Pose2, f64)>,
    hits: Vec<Point2>,
    changed: Vec<CellIndex>,
    stats: SlamStats,
}

/// Fewer points than this and a scan is not used.
const MIN_POINTS: usize = 10;

impl Slam {
    /// A pipeline with an empty map.
    pub fn new(options: SlamOptions) -> Result<Self, SlamError> {
        let grid = ProbabilityGrid::new(&options.grid)?;
        let pyramid = MatchPyramid::new(grid.limits(), options.matcher.levels);
        let updater = MapUpdater::new(&options.updater);
        Ok(Self {
            options,
            pyramid,
            grid,
            preprocessor: Preprocessor::new(options.preprocess),
            matcher: ScanMatcher::new(options.matcher, updater.evidence_threshold()),
            updater,
            last: None,
            velocity: None,
            hits: Vec::new(),
            changed: Vec::new(),
            stats: SlamStats::default(),
        })
    }

    /// The options in use.
    pub fn options(&self) -> &SlamOptions {
        &self.options
    }

    /// The map built so far.
    pub fn map(&self) -> &ProbabilityGrid {
        &self.grid
    }

    /// Running totals.
    pub fn stats(&self) -> &SlamStats {
        &self.stats
    }

    /// Match quality of `scan` at a pose hypothesis `world_from_robot` against the
    /// current map, without changing anything (diagnostics).
    pub fn quality_at(&mut self, scan: &LaserScan, pose: Pose2) -> f32 {
        let points = self.preprocessor.process(scan);
        self.matcher
            .quality_at(&self.grid, &self.pyramid, points, pose)
    }

    /// The pose prediction for the next scan (diagnostics).
    pub fn predicted(&self, scan: &LaserScan) -> Pose2 {
        let odometry = scan.odometry.filter(|_| self.options.motion.use_odometry);
        self.predict(scan.stamp, odometry)
    }

    /// Processes one scan: preprocess, predict, register, update.
    pub fn process(&mut self, scan: &LaserScan) -> ScanOutcome {
        self.stats.scans += 1;
        let odometry = scan.odometry.filter(|_| self.options.motion.use_odometry);
        let guess = self.predict(scan.stamp, odometry);
        let points = self.preprocessor.process(scan);
        let n = points.len();
        let mut outcome = ScanOutcome {
            stamp: scan.stamp,
            pose: guess,
            quality: 0.0,
            searched: false,
            status: ScanStatus::Empty,
            points: n,
        };
        if n < MIN_POINTS {
            self.stats.empty += 1;
        } else if self.last.is_none() {
            outcome.status = ScanStatus::First;
            outcome.quality = 1.0;
        } else {
            let interval = self.last.map(|l| scan.stamp.seconds_since(l.stamp));
            let m = self
                .matcher
                .match_scan(&self.grid, &self.pyramid, points, guess, interval);
            outcome.searched = m.searched;
            outcome.quality = m.quality;
            if m.searched {
                self.stats.searched += 1;
            }
            if m.accepted {
                outcome.pose = m.pose;
                outcome.status = ScanStatus::Inserted;
            } else {
                outcome.status = ScanStatus::Rejected;
                self.stats.rejected += 1;
            }
        }
        if matches!(outcome.status, ScanStatus::First | ScanStatus::Inserted) {
            self.stats.inserted += 1;
            let pose = outcome.pose;
            self.hits.clear();
            self.hits.extend(points.iter().map(|p| pose.transform(*p)));
            let origin = pose.transform(scan.geometry.robot_from_sensor.translation());
            self.updater.insert(&mut self.grid, origin, &self.hits);
            self.grid.take_changed(&mut self.changed);
            self.pyramid.refresh(&self.grid, &self.changed);
        }
        self.remember(outcome.pose, scan.stamp, odometry, outcome.status);
        outcome
    }

    fn predict(&self, stamp: Stamp, odometry: Option<Pose2>) -> Pose2 {
        let Some(last) = self.last else {
            return Pose2::IDENTITY;
        };
        if let (Some(now), Some(before)) = (odometry, last.odometry) {
            return last.pose * before.between(now);
        }
        match self.velocity {
            Some((delta, dt_prev)) => {
                let dt = stamp.seconds_since(last.stamp);
                let max_gap = self.options.motion.max_gap;
                let ratio = if dt > 0.0 && dt_prev > 0.0 && dt <= max_gap && dt_prev <= max_gap {
                    (dt / dt_prev).min(2.0)
                } else {
                    0.0
                };
                let t = delta.log();
                last.pose * Pose2::exp([t[0] * ratio, t[1] * ratio, t[2] * ratio])
            }
            None => last.pose,
        }
    }

    fn remember(&mut self, pose: Pose2, stamp: Stamp, odometry: Option<Pose2>, status: ScanStatus) {
        if let Some(last) = self.last {
            let dt = stamp.seconds_since(last.stamp);
            if status == ScanStatus::Inserted {
                self.velocity = Some((last.pose.between(pose), dt));
            }
        }
        self.last = Some(Motion {
            pose,
            stamp,
            odometry,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scan::ScanGeometry;

    fn box_scan(pose: Pose2, stamp: Stamp) -> LaserScan {
        // A 6 x 4 m box with a pillar, 360 beams. The walls are off the cell borders,
        // as real walls are (a wall exactly on a border is a two-cell plateau that
        // bilinear interpolation cannot resolve to better than half a cell).
        let geometry = ScanGeometry {
            angle_min: -std::f64::consts::PI,
            angle_increment: 2.0 * std::f64::consts::PI / 360.0,
            beams: 360,
            range_min: 0.05,
            range_max: 10.0,
            robot_from_sensor: Pose2::IDENTITY,
        };
        let ranges = (0..360)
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
                // Pillar: circle of radius 0.2 at (1, 0.5).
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
            stamp,
            geometry,
            ranges,
            odometry: None,
        }
    }

    #[test]
    fn tracks_a_moving_sensor_without_odometry() {
        let mut slam = Slam::new(SlamOptions::default()).unwrap();
        let mut worst: f64 = 0.0;
        for k in 0..60i32 {
            let t = f64::from(k) * 0.1;
            let truth = Pose2::new(0.02 * f64::from(k), 0.01 * f64::from(k), 0.3 * t.sin());
            let scan = box_scan(truth, Stamp::from_micros(i64::from(k) * 100_000));
            let out = slam.process(&scan);
            assert_ne!(out.status, ScanStatus::Rejected, "scan {k}: {out:?}");
            worst = worst.max(out.pose.translation().distance(truth.translation()));
        }
        assert!(worst < 0.03, "worst error {worst}");
        assert_eq!(slam.stats().inserted, 60);
    }

    #[test]
    fn empty_scans_are_reported_not_merged() {
        let mut slam = Slam::new(SlamOptions::default()).unwrap();
        let mut scan = box_scan(Pose2::IDENTITY, Stamp(0));
        scan.ranges.iter_mut().for_each(|r| *r = f32::NAN);
        let out = slam.process(&scan);
        assert_eq!(out.status, ScanStatus::Empty);
        assert!(slam.map().known_bounds().is_none());
    }
}
