//! Trajectory accuracy: the relations metric of Kuemmerle et al. (2009, "On measuring
//! the accuracy of SLAM algorithms"), reported as Cartographer's
//! `compute_relations_metrics` does, and the relative/absolute error against a
//! reference trajectory.

use crate::error::ReadError;
use lislam_core::{normalize_angle, Pose2, Stamp};
use std::path::Path;

/// The non-blank, non-`#` lines of a text file as (1-based line number, fields).
fn data_lines(text: &str) -> impl Iterator<Item = (usize, Vec<&str>)> {
    text.lines().enumerate().filter_map(|(k, line)| {
        let line = line.trim();
        (!line.is_empty() && !line.starts_with('#'))
            .then(|| (k + 1, line.split_ascii_whitespace().collect()))
    })
}

/// A timed sequence of poses `world_from_robot`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trajectory {
    /// Stamp of each pose.
    pub stamps: Vec<Stamp>,
    /// The poses.
    pub poses: Vec<Pose2>,
}

impl Trajectory {
    /// Number of poses.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// True when there are no poses.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// True when every stamp is later than the one before.
    pub fn strictly_increasing(&self) -> bool {
        self.stamps.windows(2).all(|w| w[0] < w[1])
    }

    /// The pose whose stamp is nearest `t`, if within `tolerance` seconds. Needs
    /// increasing stamps.
    pub fn lookup(&self, t: Stamp, tolerance: f64) -> Option<(usize, Pose2)> {
        let i = self.stamps.partition_point(|s| *s < t);
        let mut best: Option<(usize, f64)> = None;
        for j in [i.wrapping_sub(1), i] {
            if let Some(s) = self.stamps.get(j) {
                let d = (s.seconds_since(t)).abs();
                if d <= tolerance && best.is_none_or(|(_, bd)| d < bd) {
                    best = Some((j, d));
                }
            }
        }
        best.and_then(|(j, _)| self.poses.get(j).map(|p| (j, *p)))
    }

    /// The pose for each of `stamps` (a log's scans, in log order): the one at its
    /// stamp (within `tolerance` s) when both have increasing stamps and any pairs,
    /// else the one at its place when both are as long (the Radish logs whose stamps
    /// are all 0), else none; with how they were paired.
    pub fn poses_at(&self, stamps: &[Stamp], tolerance: f64) -> (Vec<Option<Pose2>>, Association) {
        if self.strictly_increasing() && stamps.windows(2).all(|w| w[0] < w[1]) {
            let poses: Vec<_> = stamps
                .iter()
                .map(|t| self.lookup(*t, tolerance).map(|(_, p)| p))
                .collect();
            if poses.iter().flatten().next().is_some() {
                return (poses, Association::Stamp);
            }
        }
        if self.len() == stamps.len() {
            return (
                self.poses.iter().copied().map(Some).collect(),
                Association::Index,
            );
        }
        (vec![None; stamps.len()], Association::Stamp)
    }

    /// Parses a TUM trajectory (`stamp x y z qx qy qz qw`, `#` comments).
    pub fn parse_tum(text: &str, path: &Path) -> Result<Self, ReadError> {
        let mut t = Trajectory::default();
        for (lineno, toks) in data_lines(text) {
            let err = |message: String| ReadError::Format {
                path: path.to_path_buf(),
                line: lineno,
                message,
            };
            if toks.len() != 8 {
                return Err(err(format!(
                    "expected 8 fields (stamp x y z qx qy qz qw), found {}",
                    toks.len()
                )));
            }
            let stamp = Stamp::parse_seconds(toks[0]).map_err(|e| err(e.to_string()))?;
            let mut v = [0.0f64; 7];
            for (i, x) in v.iter_mut().enumerate() {
                *x = toks[i + 1]
                    .parse()
                    .ok()
                    .filter(|f: &f64| f.is_finite())
                    .ok_or_else(|| {
                        err(format!(
                            "field {}: not a finite number: {:?}",
                            i + 2,
                            toks[i + 1]
                        ))
                    })?;
            }
            let [x, y, _z, qx, qy, qz, qw] = v;
            let yaw = (2.0 * (qw * qz + qx * qy)).atan2(1.0 - 2.0 * (qy * qy + qz * qz));
            t.stamps.push(stamp);
            t.poses.push(Pose2::new(x, y, yaw));
        }
        if t.is_empty() {
            return Err(ReadError::NoScans {
                path: path.to_path_buf(),
                message: "no poses in the trajectory file".into(),
            });
        }
        Ok(t)
    }
}

/// One benchmark relation: the pose at `t2` in the frame of the pose at `t1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Relation {
    /// First stamp.
    pub t1: Stamp,
    /// Second stamp.
    pub t2: Stamp,
    /// `world_from_robot(t1)^-1 * world_from_robot(t2)`, as measured by the benchmark.
    pub delta: Pose2,
}

/// Parses a relations file: `t1 t2 x y z roll pitch yaw` per line.
pub fn parse_relations(text: &str, path: &Path) -> Result<Vec<Relation>, ReadError> {
    let mut out = Vec::new();
    for (lineno, toks) in data_lines(text) {
        let err = |message: String| ReadError::Format {
            path: path.to_path_buf(),
            line: lineno,
            message,
        };
        if toks.len() < 8 {
            return Err(err(format!(
                "expected 8 fields (t1 t2 x y z roll pitch yaw), found {}",
                toks.len()
            )));
        }
        let t1 = Stamp::parse_seconds(toks[0]).map_err(|e| err(e.to_string()))?;
        let t2 = Stamp::parse_seconds(toks[1]).map_err(|e| err(e.to_string()))?;
        let f = |i: usize| -> Result<f64, ReadError> {
            toks[i]
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    err(format!(
                        "field {}: not a finite number: {:?}",
                        i + 1,
                        toks[i]
                    ))
                })
        };
        out.push(Relation {
            t1,
            t2,
            delta: Pose2::new(f(2)?, f(3)?, f(7)?),
        });
    }
    if out.is_empty() {
        return Err(ReadError::NoScans {
            path: path.to_path_buf(),
            message: "no relations in the file".into(),
        });
    }
    Ok(out)
}

/// Mean and (population) standard deviation.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MeanStd {
    /// Mean.
    pub mean: f64,
    /// Standard deviation.
    pub std: f64,
}

impl MeanStd {
    /// Of a set of values (zero for none).
    pub fn of(values: &[f64]) -> Self {
        if values.is_empty() {
            return Self::default();
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
        Self {
            mean,
            std: var.sqrt(),
        }
    }
}

impl std::fmt::Display for MeanStd {
    /// `mean +- std` in scientific notation, as the paper's table prints them.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:+.1e} +- {:.1e}", self.mean, self.std)
    }
}

/// Errors of a set of relative motions.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RelativeErrors {
    /// Pairs evaluated.
    pub used: usize,
    /// Relations whose stamps had no pose within the tolerance.
    pub unmatched: usize,
    /// Relations whose two stamps resolved to the same pose of the trajectory. They are
    /// left out: such a relation spans less than the tolerance (the Intel relations hold
    /// 28 pairs 6 ms apart that move 0.3 m), so no trajectory of a log lacking one of its
    /// scans can score it, and counting it would put a floor under the metric (0.058 m
    /// on the Intel subset) that says nothing about the trajectory.
    pub same_pose: usize,
    /// Relations through a pose that stands for two different stamps of the relations
    /// file (and not on one pose): left out by default. The trajectory holds one scan
    /// where the relations name two, so such a relation may have been made from the
    /// scan the trajectory lacks. On the Intel subset 28 poses each stand for a pair of
    /// stamps 6 ms apart that the file puts 0.33 m apart; the 11 relations through
    /// them are the largest errors of every trajectory scored, the corrected poses'
    /// included (24 deg on one). Found from the stamps alone, before any pose is
    /// compared, so every trajectory of a log loses the same relations.
    pub shared_pose: usize,
    /// Absolute translational error (m).
    pub translation: MeanStd,
    /// Squared translational error (m^2).
    pub translation_sq: MeanStd,
    /// Absolute rotational error (deg).
    pub rotation_deg: MeanStd,
    /// Squared rotational error (deg^2).
    pub rotation_sq_deg: MeanStd,
}

impl RelativeErrors {
    fn from_errors(errors: &[Pose2], unmatched: usize) -> Self {
        let t: Vec<f64> = errors.iter().map(|e| e.x.hypot(e.y)).collect();
        let r: Vec<f64> = errors
            .iter()
            .map(|e| normalize_angle(e.theta).abs().to_degrees())
            .collect();
        let sq = |v: &[f64]| v.iter().map(|x| x * x).collect::<Vec<f64>>();
        Self {
            used: errors.len(),
            unmatched,
            same_pose: 0,
            shared_pose: 0,
            translation: MeanStd::of(&t),
            translation_sq: MeanStd::of(&sq(&t)),
            rotation_deg: MeanStd::of(&r),
            rotation_sq_deg: MeanStd::of(&sq(&r)),
        }
    }

    /// The report in Cartographer's wording.
    pub fn report(&self) -> String {
        format!(
            "Abs translational error {:.5} +/- {:.5} m\n\
             Sqr translational error {:.5} +/- {:.5} m^2\n\
             Abs rotational error {:.5} +/- {:.5} deg\n\
             Sqr rotational error {:.5} +/- {:.5} deg^2\n\
             Relations used: {} (without a pose within the tolerance: {}{}{})",
            self.translation.mean,
            self.translation.std,
            self.translation_sq.mean,
            self.translation_sq.std,
            self.rotation_deg.mean,
            self.rotation_deg.std,
            self.rotation_sq_deg.mean,
            self.rotation_sq_deg.std,
            self.used,
            self.unmatched,
            if self.same_pose > 0 {
                format!("; both stamps on one pose: {}", self.same_pose)
            } else {
                String::new()
            },
            if self.shared_pose > 0 {
                format!(
                    "; through a pose standing for two stamps: {}",
                    self.shared_pose
                )
            } else {
                String::new()
            }
        )
    }
}

/// What the relations metric does with the relations it cannot tie to two poses of
/// the trajectory one to one (see [`RelativeErrors::same_pose`] and
/// [`RelativeErrors::shared_pose`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SamePose {
    /// Count both kinds, score neither (the default).
    LeaveOut,
    /// Score the relations through a pose standing for two stamps; count, do not
    /// score, those on one pose. This was the default before shared poses were found
    /// (the 118 Intel relations of the earlier figures).
    ScoreShared,
    /// Score both; a relation on one pose is scored as a pose's relation to itself, so
    /// its error is the whole relation, the same for every trajectory. This is how the
    /// issue's figure for the Intel subset's corrected poses (0.10 m / 1.9 deg) was
    /// counted.
    Score,
}

/// The relations metric: for each relation with poses at both stamps (after adding
/// `time_offset` seconds to the trajectory's stamps), the error
/// `expected^-1 * (pose(t1)^-1 * pose(t2))`. A relation whose stamps both resolve to
/// the same pose is counted in [`RelativeErrors::same_pose`], one through a pose that
/// stands for two stamps in [`RelativeErrors::shared_pose`]; neither is scored.
pub fn relations_metric(
    trajectory: &Trajectory,
    relations: &[Relation],
    time_offset: f64,
    tolerance: f64,
) -> RelativeErrors {
    relations_metric_with(
        trajectory,
        relations,
        time_offset,
        tolerance,
        SamePose::LeaveOut,
    )
}

/// [`relations_metric`], with the relations on one pose left out or scored.
pub fn relations_metric_with(
    trajectory: &Trajectory,
    relations: &[Relation],
    time_offset: f64,
    tolerance: f64,
    on_one_pose: SamePose,
) -> RelativeErrors {
    relation_errors(trajectory, relations, time_offset, tolerance, on_one_pose).summary()
}

/// One scored relation: its position in the relations file (from 0), the trajectory
/// poses standing for its two stamps, and `relation^-1 * estimate`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelationError {
    /// Index of the relation in the list given.
    pub relation: usize,
    /// Indices of the trajectory's poses at `t1` and `t2`.
    pub poses: (usize, usize),
    /// The error pose.
    pub error: Pose2,
}

/// Every relation scored, as [`relations_metric_with`] scores them, with the counts
/// of those left unscored.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ScoredRelations {
    /// The scored relations, in file order.
    pub errors: Vec<RelationError>,
    /// Relations without a pose within the tolerance at one of their stamps.
    pub unmatched: usize,
    /// Relations whose two stamps fall on one pose (scored only with
    /// [`SamePose::Score`]).
    pub same_pose: usize,
    /// Relations through a pose standing for two stamps (left out only with
    /// [`SamePose::LeaveOut`]).
    pub shared_pose: usize,
}

impl ScoredRelations {
    /// The relations metric of these errors, with the counts of those left unscored.
    pub fn summary(&self) -> RelativeErrors {
        let errors: Vec<Pose2> = self.errors.iter().map(|e| e.error).collect();
        RelativeErrors {
            same_pose: self.same_pose,
            shared_pose: self.shared_pose,
            ..RelativeErrors::from_errors(&errors, self.unmatched)
        }
    }

    /// These errors with only the relations (by index in the list scored) that `keep`
    /// takes, the counts of those left unscored kept as they are.
    pub fn retain(&self, keep: impl Fn(usize) -> bool) -> ScoredRelations {
        ScoredRelations {
            errors: self
                .errors
                .iter()
                .filter(|e| keep(e.relation))
                .copied()
                .collect(),
            ..*self
        }
    }
}

/// Scores each relation against the trajectory (see [`relations_metric_with`]).
pub fn relation_errors(
    trajectory: &Trajectory,
    relations: &[Relation],
    time_offset: f64,
    tolerance: f64,
    on_one_pose: SamePose,
) -> ScoredRelations {
    let offset = Stamp((time_offset * 1e9).round() as i64);
    let at = |t: Stamp| trajectory.lookup(Stamp(t.0 - offset.0), tolerance);
    let shared = shared_poses(trajectory.len(), relations, |t| at(t).map(|(i, _)| i));
    let is_shared = |i: usize| shared.get(i).copied().unwrap_or(false);
    let mut out = ScoredRelations::default();
    for (k, r) in relations.iter().enumerate() {
        let (error, poses) = match (at(r.t1), at(r.t2)) {
            (Some((i, _)), Some((j, _))) if i == j => {
                out.same_pose += 1;
                if on_one_pose != SamePose::Score {
                    continue;
                }
                (r.delta.inverse(), (i, j))
            }
            (Some((i, p1)), Some((j, p2))) => {
                if is_shared(i) || is_shared(j) {
                    out.shared_pose += 1;
                    if on_one_pose == SamePose::LeaveOut {
                        continue;
                    }
                }
                (r.delta.inverse() * p1.between(p2), (i, j))
            }
            _ => {
                out.unmatched += 1;
                continue;
            }
        };
        out.errors.push(RelationError {
            relation: k,
            poses,
            error,
        });
    }
    out
}

/// For each of `poses` poses, whether two different stamps of the relations resolve
/// to it (`pose_at` gives the pose standing for a stamp).
fn shared_poses(
    poses: usize,
    relations: &[Relation],
    pose_at: impl Fn(Stamp) -> Option<usize>,
) -> Vec<bool> {
    let mut first: Vec<Option<Stamp>> = vec![None; poses];
    let mut shared = vec![false; poses];
    for t in relations.iter().flat_map(|r| [r.t1, r.t2]) {
        let Some(i) = pose_at(t) else { continue };
        if let (Some(seen), Some(flag)) = (first.get_mut(i), shared.get_mut(i)) {
            match seen {
                None => *seen = Some(t),
                Some(s) if *s != t => *flag = true,
                Some(_) => {}
            }
        }
    }
    shared
}

/// How the poses of two trajectories were paired.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Association {
    /// By stamp, within a tolerance.
    Stamp,
    /// By position in the sequence (the stamps are not usable, both have the same length).
    Index,
}

impl std::fmt::Display for Association {
    /// How a report names it: "stamp" or "index".
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Association::Stamp => "stamp",
            Association::Index => "index",
        })
    }
}

/// Accuracy against a reference trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceReport {
    /// How poses were paired.
    pub association: Association,
    /// Poses paired.
    pub matched: usize,
    /// Relative pose error between consecutive paired poses (`delta` apart).
    pub rpe: RelativeErrors,
    /// Absolute trajectory error after the best rigid alignment: RMSE of position (m).
    pub ate_rmse: f64,
    /// Largest aligned position error (m).
    pub ate_max: f64,
}

impl ReferenceReport {
    /// A human-readable report.
    pub fn report(&self) -> String {
        format!(
            "Poses paired: {} (by {})\n\
             Relative pose error (consecutive pairs): {:.5} +/- {:.5} m, {:.5} +/- {:.5} deg\n\
             Absolute trajectory error after alignment: RMSE {:.5} m, max {:.5} m",
            self.matched,
            self.association,
            self.rpe.translation.mean,
            self.rpe.translation.std,
            self.rpe.rotation_deg.mean,
            self.rpe.rotation_deg.std,
            self.ate_rmse,
            self.ate_max
        )
    }
}

/// Errors evaluating against a reference.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricError {
    /// Too few poses could be paired.
    #[error("only {0} poses could be paired with the reference (stamps differ, and the lengths {1} and {2} differ too)")]
    TooFewPairs(usize, usize, usize),
}

/// Compares `estimate` with `reference`: pairs poses by stamp (within `tolerance` s)
/// when both have increasing stamps and any pair, else by index when both have the
/// same length ([`Trajectory::poses_at`]).
/// RPE is over pairs `delta` paired poses apart.
pub fn reference_metric(
    estimate: &Trajectory,
    reference: &Trajectory,
    tolerance: f64,
    delta: usize,
) -> Result<ReferenceReport, MetricError> {
    // Paired as every comparison with a reference is, by [`Trajectory::poses_at`].
    let (at, association) = reference.poses_at(&estimate.stamps, tolerance);
    let pairs: Vec<(Pose2, Pose2)> = estimate
        .poses
        .iter()
        .zip(at)
        .filter_map(|(e, r)| Some((*e, r?)))
        .collect();
    if pairs.len() < 2 {
        return Err(MetricError::TooFewPairs(
            pairs.len(),
            estimate.len(),
            reference.len(),
        ));
    }
    let delta = delta.max(1);
    let errors: Vec<Pose2> = pairs
        .iter()
        .zip(pairs.iter().skip(delta))
        .map(|((e1, r1), (e2, r2))| r1.between(*r2).inverse() * e1.between(*e2))
        .collect();
    let rpe = RelativeErrors::from_errors(&errors, 0);
    let align = align_2d(&pairs);
    let d: Vec<f64> = pairs
        .iter()
        .map(|(e, r)| (align * *e).translation().distance(r.translation()))
        .collect();
    let ate_rmse = (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt();
    let ate_max = d.iter().copied().fold(0.0, f64::max);
    Ok(ReferenceReport {
        association,
        matched: pairs.len(),
        rpe,
        ate_rmse,
        ate_max,
    })
}

/// The rigid motion `T` minimising `sum |T * e_i - r_i|^2` over the paired positions
/// (Horn/Umeyama in 2D, no scale).
pub fn align_2d(pairs: &[(Pose2, Pose2)]) -> Pose2 {
    let n = pairs.len().max(1) as f64;
    let (mut ex, mut ey, mut rx, mut ry) = (0.0, 0.0, 0.0, 0.0);
    for (e, r) in pairs {
        ex += e.x;
        ey += e.y;
        rx += r.x;
        ry += r.y;
    }
    let (ex, ey, rx, ry) = (ex / n, ey / n, rx / n, ry / n);
    let (mut sxx, mut sxy) = (0.0, 0.0);
    for (e, r) in pairs {
        let (ax, ay) = (e.x - ex, e.y - ey);
        let (bx, by) = (r.x - rx, r.y - ry);
        sxx += ax * bx + ay * by;
        sxy += ax * by - ay * bx;
    }
    let th = sxy.atan2(sxx);
    let (s, c) = th.sin_cos();
    Pose2::new(rx - (c * ex - s * ey), ry - (s * ex + c * ey), th)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Scans take the trajectory's pose at their stamp, or at their place in the log
    /// when the stamps cannot pair them and the two are as long.
    #[test]
    fn poses_are_found_by_stamp_or_else_by_index() {
        let pose = |x: f64| Pose2::new(x, 0.0, 0.0);
        let t = traj(&[(100, pose(1.0)), (200, pose(2.0)), (300, pose(3.0))]);
        let at = |ms: &[i64]| -> Vec<Stamp> { ms.iter().map(|m| Stamp(m * 1_000_000)).collect() };
        let (p, by) = t.poses_at(&at(&[200, 250, 300]), 0.01);
        assert_eq!(by, Association::Stamp);
        assert_eq!(p, vec![Some(pose(2.0)), None, Some(pose(3.0))]);
        let (p, by) = t.poses_at(&at(&[0, 0, 0]), 0.01);
        assert_eq!(by, Association::Index);
        assert_eq!(p, vec![Some(pose(1.0)), Some(pose(2.0)), Some(pose(3.0))]);
        let (p, _) = t.poses_at(&at(&[0, 0]), 0.01);
        assert_eq!(p, vec![None, None]);
    }

    fn traj(poses: &[(i64, Pose2)]) -> Trajectory {
        Trajectory {
            stamps: poses.iter().map(|(t, _)| Stamp(*t * 1_000_000)).collect(),
            poses: poses.iter().map(|(_, p)| *p).collect(),
        }
    }

    #[test]
    fn perfect_trajectory_has_zero_relation_error() {
        let poses: Vec<(i64, Pose2)> = (0..20)
            .map(|k| {
                (
                    k * 100,
                    Pose2::new(f64::from(k as i32) * 0.3, 0.1, 0.05 * k as f64),
                )
            })
            .collect();
        let t = traj(&poses);
        let rels: Vec<Relation> = (0..19)
            .map(|k| Relation {
                t1: Stamp(poses[k].0 * 1_000_000 + 5_000_000_000),
                t2: Stamp(poses[k + 1].0 * 1_000_000 + 5_000_000_000),
                delta: poses[k].1.between(poses[k + 1].1),
            })
            .collect();
        let m = relations_metric(&t, &rels, 5.0, 0.01);
        assert_eq!(m.used, 19);
        assert!(m.translation.mean < 1e-9 && m.rotation_deg.mean < 1e-9);
        // Without the offset nothing matches.
        assert_eq!(relations_metric(&t, &rels, 0.0, 0.01).used, 0);
    }

    #[test]
    fn relation_error_measures_the_difference() {
        let t = traj(&[(0, Pose2::IDENTITY), (100, Pose2::new(1.1, 0.0, 0.0))]);
        let rels = [Relation {
            t1: Stamp(0),
            t2: Stamp(100_000_000),
            delta: Pose2::new(1.0, 0.0, 0.01),
        }];
        let m = relations_metric(&t, &rels, 0.0, 0.001);
        assert!((m.translation.mean - 0.1).abs() < 1e-3, "{m:?}");
        assert!((m.rotation_deg.mean - 0.01f64.to_degrees()).abs() < 1e-9);
    }

    #[test]
    fn alignment_removes_a_rigid_offset() {
        let truth: Vec<Pose2> = (0..30)
            .map(|k| {
                Pose2::new(
                    (k as f64 * 0.2).sin() * 3.0,
                    k as f64 * 0.1,
                    k as f64 * 0.02,
                )
            })
            .collect();
        let off = Pose2::new(4.0, -2.0, 0.7);
        let est: Vec<Pose2> = truth.iter().map(|p| off * *p).collect();
        let stamps: Vec<Stamp> = (0..30).map(Stamp).collect();
        let e = Trajectory {
            stamps: stamps.clone(),
            poses: est,
        };
        let r = Trajectory {
            stamps,
            poses: truth,
        };
        let rep = reference_metric(&e, &r, 1e-9, 1).unwrap();
        assert_eq!(rep.association, Association::Stamp);
        assert!(
            rep.ate_rmse < 1e-9 && rep.rpe.translation.mean < 1e-9,
            "{rep:?}"
        );
    }

    #[test]
    fn unusable_stamps_fall_back_to_index() {
        let p: Vec<Pose2> = (0..5).map(|k| Pose2::new(k as f64, 0.0, 0.0)).collect();
        let e = Trajectory {
            stamps: vec![Stamp(0); 5],
            poses: p.clone(),
        };
        let r = Trajectory {
            stamps: vec![Stamp(0); 5],
            poses: p,
        };
        let rep = reference_metric(&e, &r, 0.01, 1).unwrap();
        assert_eq!(rep.association, Association::Index);
        let short = Trajectory {
            stamps: vec![Stamp(0); 3],
            poses: vec![Pose2::IDENTITY; 3],
        };
        assert!(reference_metric(&e, &short, 0.01, 1).is_err());
    }

    #[test]
    fn relations_whose_stamps_meet_one_pose_are_not_scored() {
        // Poses at 0, 1 and 2 s along x; the second relation's stamps are 6 ms apart
        // and both fall on the pose at 1 s.
        let t = Trajectory {
            stamps: vec![Stamp(0), Stamp(1_000_000_000), Stamp(2_000_000_000)],
            poses: (0..3).map(|k| Pose2::new(f64::from(k), 0.0, 0.0)).collect(),
        };
        let rel = |t1: i64, t2: i64, dx: f64| Relation {
            t1: Stamp(t1),
            t2: Stamp(t2),
            delta: Pose2::new(dx, 0.0, 0.0),
        };
        let relations = [
            rel(0, 2_000_000_000, 2.0),
            rel(998_000_000, 1_004_000_000, 0.3),
            rel(0, 5_000_000_000, 5.0),
        ];
        let m = relations_metric(&t, &relations, 0.0, 0.01);
        assert_eq!((m.used, m.same_pose, m.unmatched), (1, 1, 1));
        assert!(m.translation.mean < 1e-12, "{m:?}");
        assert!(
            m.report().contains("both stamps on one pose: 1"),
            "{}",
            m.report()
        );
        // Scored, the relation on one pose adds its whole 0.3 m: mean (0 + 0.3) / 2.
        let scored = relations_metric_with(&t, &relations, 0.0, 0.01, SamePose::Score);
        assert_eq!((scored.used, scored.same_pose), (2, 1));
        assert!((scored.translation.mean - 0.15).abs() < 1e-12, "{scored:?}");
    }

    /// A pose that stands for two stamps of the file (the subset lacks one of their
    /// scans) takes every relation through it out of the score, whatever the
    /// trajectory; `ScoreShared` scores them, `Score` scores the one on one pose too.
    #[test]
    fn relations_through_a_pose_standing_for_two_stamps_are_not_scored() {
        let s = 1_000_000_000;
        let t = Trajectory {
            stamps: (0..4).map(|k| Stamp(k * s)).collect(),
            poses: (0..4).map(|k| Pose2::new(f64::from(k), 0.0, 0.0)).collect(),
        };
        let rel = |t1: i64, t2: i64, dx: f64| Relation {
            t1: Stamp(t1),
            t2: Stamp(t2),
            delta: Pose2::new(dx, 0.0, 0.0),
        };
        // Stamps 2 s - 3 ms and 2 s + 3 ms name two scans 0.3 m apart; the trajectory
        // has one pose for both. Through it: a relation from each stamp (errors 0.3
        // and 0); clear of it: 0 -> 1 s (error 0.1) and 1 s -> 3 s (error 0).
        let relations = [
            rel(0, s, 0.9),
            rel(2 * s - 3_000_000, 2 * s + 3_000_000, 0.3),
            rel(0, 2 * s - 3_000_000, 1.7),
            rel(s, 2 * s + 3_000_000, 1.0),
            rel(s, 3 * s, 2.0),
        ];
        let m = relations_metric(&t, &relations, 0.0, 0.01);
        assert_eq!((m.used, m.same_pose, m.shared_pose), (2, 1, 2), "{m:?}");
        assert!((m.translation.mean - 0.05).abs() < 1e-12, "{m:?}");
        assert!(
            m.report()
                .contains("both stamps on one pose: 1; through a pose standing for two stamps: 2"),
            "{}",
            m.report()
        );
        let shared = relations_metric_with(&t, &relations, 0.0, 0.01, SamePose::ScoreShared);
        assert_eq!((shared.used, shared.shared_pose), (4, 2));
        assert!((shared.translation.mean - 0.1).abs() < 1e-12, "{shared:?}");
        let all = relations_metric_with(&t, &relations, 0.0, 0.01, SamePose::Score);
        assert_eq!(all.used, 5);
        assert!((all.translation.mean - 0.14).abs() < 1e-12, "{all:?}");
        // The same stamp twice is one scan, not two: nothing is shared.
        let repeated = [rel(0, 2 * s, 2.0), rel(2 * s, 3 * s, 1.0)];
        let m = relations_metric(&t, &repeated, 0.0, 0.01);
        assert_eq!((m.used, m.shared_pose), (2, 0));
    }

    /// Each scored relation names its place in the file and the poses standing for
    /// its stamps; the summary is made of the same errors.
    #[test]
    fn each_relation_is_scored_with_its_poses() {
        let t = Trajectory {
            stamps: (0..3).map(|k| Stamp(k * 1_000_000_000)).collect(),
            poses: (0..3).map(|k| Pose2::new(f64::from(k), 0.0, 0.0)).collect(),
        };
        let rel = |t1: i64, t2: i64, dx: f64| Relation {
            t1: Stamp(t1 * 1_000_000_000),
            t2: Stamp(t2 * 1_000_000_000),
            delta: Pose2::new(dx, 0.0, 0.0),
        };
        let relations = [rel(0, 1, 1.0), rel(9, 10, 1.0), rel(0, 2, 2.5)];
        let s = relation_errors(&t, &relations, 0.0, 0.01, SamePose::LeaveOut);
        assert_eq!(s.unmatched, 1);
        let got: Vec<(usize, (usize, usize))> =
            s.errors.iter().map(|e| (e.relation, e.poses)).collect();
        assert_eq!(got, vec![(0, (0, 1)), (2, (0, 2))]);
        assert!((s.errors[1].error.translation().norm() - 0.5).abs() < 1e-12);
        let m = relations_metric(&t, &relations, 0.0, 0.01);
        assert!((m.translation.mean - 0.25).abs() < 1e-12, "{m:?}");
        assert_eq!(s.summary(), m);
        // Keeping only the first relation scores it alone, the counts unchanged.
        let kept = s.retain(|k| k == 0).summary();
        assert_eq!((kept.used, kept.unmatched), (1, 1));
        assert!(kept.translation.mean < 1e-12, "{kept:?}");
    }

    #[test]
    fn parses_tum_and_relations_with_line_errors() {
        let p = Path::new("x");
        let t = Trajectory::parse_tum(
            "# c\n1.5 1 2 0 0 0 0.7071067811865476 0.7071067811865476\n",
            p,
        )
        .unwrap();
        assert!((t.poses[0].theta - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        let e = Trajectory::parse_tum("1 2 3\n", p).unwrap_err();
        assert!(e.to_string().contains("x:1"), "{e}");
        let r = parse_relations(
            "976052905.167303 976052911.885496 -0.056990 -0.128430 0 0 0 -1.682210\n",
            p,
        )
        .unwrap();
        assert_eq!(r[0].t1, Stamp(976_052_905_167_303_000));
        assert!((r[0].delta.theta + 1.68221).abs() < 1e-9);
        assert!(parse_relations("1 2 3 4 5 6 7 nan\n", p).is_err());
    }
}
