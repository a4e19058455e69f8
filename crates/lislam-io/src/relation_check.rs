//! Benchmark relations checked against the scans they name.
//!
//! A relation of Kuemmerle et al. (2009) gives the pose of one scan in the frame of
//! another, made by hand-verified matching on the full log. Where a log holds both
//! scans, this module asks whether the relation's own pose lays the second scan on the
//! first, or whether a pose nearby lays clearly more of it there: a point-to-line ICP
//! started at the relation's pose, on every valid beam of the two raw scans. The check
//! sees only the relations and the scans, never a trajectory being scored, so every
//! trajectory of a log is judged on the same relations. It is written apart from the
//! SLAM's own matcher (no map, no lateral inhibition) so that it cannot share its
//! errors.

use crate::metrics::{Relation, RelationError, ScoredRelations, Trajectory};
use lislam_core::{LaserScan, Point2, Pose2, Stamp};
use std::collections::HashMap;

/// Options of [`check_relations`]. The defaults are the ones its figures were measured
/// with (see the README's benchmark section).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelationCheckOptions {
    /// A point of the second scan lies on the first when a point of the first is this
    /// close (m). Default 0.1 m: twice a SICK LMS's range noise and half a doorway's
    /// frame, so a wall counts and the next wall does not.
    pub inlier_distance: f64,
    /// The scans refuse a relation when the ICP from its pose lays more than this
    /// fraction (0..1) more of the second scan on the first. Default 0.1: of the 107
    /// relations the Intel subset scores, the nine refused so gain 0.17 to 0.60 and no
    /// other gains more than 0.09.
    pub refused_gain: f64,
    /// The ICP's matching radii, coarse to fine (m), each held for
    /// [`Self::iterations`] steps. Default 0.5, 0.3, 0.15, 0.1 m: 0.5 m reaches a
    /// point 5 m away rotated by 5 deg.
    pub radii: [f64; 4],
    /// ICP steps per radius. Default 10.
    pub iterations: usize,
}

impl Default for RelationCheckOptions {
    fn default() -> Self {
        Self {
            inlier_distance: 0.1,
            refused_gain: 0.1,
            radii: [0.5, 0.3, 0.15, 0.1],
            iterations: 10,
        }
    }
}

/// The points of a scan's valid beams, in the robot frame.
pub fn scan_points(scan: &LaserScan) -> Vec<Point2> {
    let g = &scan.geometry;
    scan.ranges
        .iter()
        .enumerate()
        .filter(|(_, r)| g.is_valid(**r))
        .map(|(i, r)| {
            let (s, c) = g.angle(i).sin_cos();
            let r = f64::from(*r);
            g.robot_from_sensor * Point2::new(r * c, r * s)
        })
        .collect()
}

/// A scan's points, hashed into square cells for nearest-point queries, each with the
/// normal of the surface it lies on where its neighbours show one.
#[derive(Debug, Clone)]
pub struct PointIndex {
    cell: f64,
    points: Vec<Point2>,
    normals: Vec<Option<Point2>>,
    cells: HashMap<(i64, i64), Vec<usize>>,
}

/// Neighbours within this distance (m) give a point its surface normal: three beams of
/// a 1 deg scanner at 5 m.
pub const NORMAL_RADIUS: f64 = 0.2;

impl PointIndex {
    /// Indexes `points` in cells of `cell` metres, the largest distance
    /// [`Self::nearest`] is asked for (at least [`NORMAL_RADIUS`]).
    pub fn new(points: Vec<Point2>, cell: f64) -> Self {
        let cell = if cell.is_finite() && cell > 0.0 {
            cell.max(NORMAL_RADIUS)
        } else {
            1.0
        };
        let mut cells: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
        for (i, p) in points.iter().enumerate() {
            if p.x.is_finite() && p.y.is_finite() {
                cells.entry(Self::key(cell, *p)).or_default().push(i);
            }
        }
        let mut index = Self {
            cell,
            normals: vec![None; points.len()],
            points,
            cells,
        };
        index.normals = index.points.iter().map(|p| index.normal_at(*p)).collect();
        index
    }

    fn key(cell: f64, p: Point2) -> (i64, i64) {
        // Saturating casts: a point far outside any scan lands in an edge cell.
        ((p.x / cell).floor() as i64, (p.y / cell).floor() as i64)
    }

    /// The indexed points within `within` (at most the cell size) of `p`, with their
    /// indices and distances.
    fn near(&self, p: Point2, within: f64) -> impl Iterator<Item = (usize, f64)> + '_ {
        let (cx, cy) = Self::key(self.cell, p);
        (-1..=1)
            .flat_map(move |dx| {
                (-1..=1).map(move |dy| (cx.saturating_add(dx), cy.saturating_add(dy)))
            })
            .filter_map(|k| self.cells.get(&k))
            .flatten()
            .filter_map(move |&i| {
                let d = self.points.get(i)?.distance(p);
                (d <= within).then_some((i, d))
            })
    }

    /// The normal of the line the points within [`NORMAL_RADIUS`] of `p` lie on, if at
    /// least three do and they spread along a line (the smaller principal spread at
    /// most a fifth of the larger).
    fn normal_at(&self, p: Point2) -> Option<Point2> {
        let (mut n, mut mx, mut my) = (0.0, 0.0, 0.0);
        for (i, _) in self.near(p, NORMAL_RADIUS) {
            let q = self.points.get(i)?;
            n += 1.0;
            mx += q.x;
            my += q.y;
        }
        if n < 3.0 {
            return None;
        }
        let (mx, my) = (mx / n, my / n);
        let (mut xx, mut xy, mut yy) = (0.0, 0.0, 0.0);
        for (i, _) in self.near(p, NORMAL_RADIUS) {
            let q = self.points.get(i)?;
            let (dx, dy) = (q.x - mx, q.y - my);
            xx += dx * dx;
            xy += dx * dy;
            yy += dy * dy;
        }
        // Eigenvalues of the 2 x 2 scatter; the line runs along the larger one's axis.
        let half_gap = (0.25 * (xx - yy) * (xx - yy) + xy * xy).sqrt();
        let (major, minor) = (0.5 * (xx + yy) + half_gap, 0.5 * (xx + yy) - half_gap);
        if major.is_nan() || major <= 0.0 || minor > 0.2 * major {
            return None;
        }
        let along = 0.5 * (2.0 * xy).atan2(xx - yy);
        Some(Point2::new(-along.sin(), along.cos()))
    }

    /// The indexed point nearest `p` and its distance, if one is within `within` (at
    /// most the cell size: farther points may be missed).
    pub fn nearest(&self, p: Point2, within: f64) -> Option<(Point2, f64)> {
        self.nearest_index(p, within)
            .and_then(|(i, d)| self.points.get(i).map(|q| (*q, d)))
    }

    fn nearest_index(&self, p: Point2, within: f64) -> Option<(usize, f64)> {
        self.near(p, within)
            .fold(None, |best: Option<(usize, f64)>, (i, d)| match best {
                Some((_, bd)) if bd <= d => best,
                _ => Some((i, d)),
            })
    }

    /// The fraction of `points`, placed by `index_from_points`, that lie within
    /// `within` of an indexed point (0 for no points).
    pub fn inlier_fraction(&self, points: &[Point2], index_from_points: Pose2, within: f64) -> f64 {
        if points.is_empty() {
            return 0.0;
        }
        let n = points
            .iter()
            .filter(|p| {
                self.nearest_index(index_from_points * **p, within)
                    .is_some()
            })
            .count();
        n as f64 / points.len() as f64
    }

    /// Point-to-line ICP: the pose `index_from_points` near `start` that lays `points`
    /// on the indexed ones. Each point pairs with its nearest within the step's radius
    /// (the radii of `options`, coarse to fine) and counts by its distance along that
    /// point's normal, or by its whole offset where the point has none; a Gauss-Newton
    /// step solves the pairs, as long as three pair. Point-to-point pairing alone stops
    /// a fraction of a beam's spacing short: a lattice of wrong pairs that agree.
    pub fn icp(&self, points: &[Point2], start: Pose2, options: &RelationCheckOptions) -> Pose2 {
        let mut pose = start;
        for &radius in &options.radii {
            let radius = radius.min(self.cell);
            for _ in 0..options.iterations {
                let Some(step) = self.icp_step(points, pose, radius) else {
                    return pose;
                };
                pose = step * pose;
                if step.translation().norm() < 1e-9 && step.theta.abs() < 1e-10 {
                    break;
                }
            }
        }
        pose
    }

    /// One Gauss-Newton step of [`Self::icp`] at `pose`, as a motion to apply on the
    /// left; `None` with fewer than three pairs or a singular system.
    fn icp_step(&self, points: &[Point2], pose: Pose2, radius: f64) -> Option<Pose2> {
        // Normal equations of the residuals in (dx, dy, dtheta), the motion applied on
        // the left: q moves by (dx - dtheta q.y, dy + dtheta q.x).
        let mut h = [[0.0f64; 3]; 3];
        let mut g = [0.0f64; 3];
        let mut pairs = 0usize;
        let mut add = |j: [f64; 3], r: f64| {
            for a in 0..3 {
                g[a] += j[a] * r;
                for b in 0..3 {
                    h[a][b] += j[a] * j[b];
                }
            }
        };
        for p in points {
            let q = pose * *p;
            let Some((i, _)) = self.nearest_index(q, radius) else {
                continue;
            };
            let (Some(t), Some(normal)) = (self.points.get(i), self.normals.get(i)) else {
                continue;
            };
            pairs += 1;
            match normal {
                Some(n) => add(
                    [n.x, n.y, n.y * q.x - n.x * q.y],
                    n.x * (q.x - t.x) + n.y * (q.y - t.y),
                ),
                None => {
                    add([1.0, 0.0, -q.y], q.x - t.x);
                    add([0.0, 1.0, q.x], q.y - t.y);
                }
            }
        }
        if pairs < 3 {
            return None;
        }
        let d = solve3(h, [-g[0], -g[1], -g[2]])?;
        let step = Pose2::new(d[0], d[1], d[2]);
        step.is_finite().then_some(step)
    }
}

/// Solves the 3 x 3 system `h x = b` by Cramer's rule; `None` when `h` is (nearly)
/// singular, as along a featureless corridor.
fn solve3(h: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(h);
    let scale = h[0][0].abs() * h[1][1].abs() * h[2][2].abs();
    if !d.is_finite() || d.abs() <= 1e-12 * scale || scale == 0.0 {
        return None;
    }
    let mut x = [0.0; 3];
    for (k, xk) in x.iter_mut().enumerate() {
        let mut m = h;
        for (row, bk) in m.iter_mut().zip(b) {
            row[k] = bk;
        }
        *xk = det(m) / d;
    }
    Some(x)
}

/// One relation checked against its two scans.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelationFit {
    /// Index of the relation in the list given.
    pub relation: usize,
    /// Indices of the two scans in the list given.
    pub scans: (usize, usize),
    /// The fraction of the second scan that the relation's own pose lays on the first.
    pub own_inliers: f64,
    /// The pose the ICP from the relation's converged to (`first_from_second`).
    pub refit: Pose2,
    /// The fraction of the second scan that the refit lays on the first.
    pub refit_inliers: f64,
}

impl RelationFit {
    /// Whether the scans refuse the relation: the refit lays more than
    /// `options.refused_gain` more of the second scan on the first.
    pub fn refused(&self, options: &RelationCheckOptions) -> bool {
        self.refit_inliers - self.own_inliers > options.refused_gain
    }
}

/// Every relation with both stamps on two different scans, checked.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CheckedRelations {
    /// The relations checked, in file order.
    pub fits: Vec<RelationFit>,
    /// Relations without a scan within the tolerance at one of their stamps, or with
    /// both stamps on one scan.
    pub unchecked: usize,
    /// The options the check ran with.
    pub options: RelationCheckOptions,
}

impl CheckedRelations {
    /// Whether the scans refuse the relation at `index` of the list checked (a
    /// relation not checked is not refused).
    pub fn refuses(&self, index: usize) -> bool {
        self.fit(index).is_some_and(|f| f.refused(&self.options))
    }

    /// The check of the relation at `index` of the list checked, if it was checked.
    pub fn fit(&self, index: usize) -> Option<&RelationFit> {
        self.fits
            .binary_search_by_key(&index, |f| f.relation)
            .ok()
            .and_then(|k| self.fits.get(k))
    }

    /// How many relations the scans refuse.
    pub fn refused(&self) -> usize {
        self.fits
            .iter()
            .filter(|f| f.refused(&self.options))
            .count()
    }

    /// The two scans' own answer, scored like a trajectory on the relations of
    /// `scored` that were checked: each relation's error is that of its refit (the ICP
    /// between its two raw scans, started at the relation's own pose) instead of the
    /// trajectory's. It is what the pair of scans says of the relation alone, with no
    /// map and no other scan, from a start that favours the relation, so that a
    /// trajectory's figure on the same relations can be read against it. `relations`
    /// is the list both were made from; `poses` in the result are those of `scored`.
    pub fn refit_errors(
        &self,
        relations: &[Relation],
        scored: &ScoredRelations,
    ) -> ScoredRelations {
        let errors = scored
            .errors
            .iter()
            .filter_map(|e| {
                let fit = self.fit(e.relation)?;
                let relation = relations.get(e.relation)?;
                Some(RelationError {
                    error: relation.delta.inverse() * fit.refit,
                    ..*e
                })
            })
            .collect();
        ScoredRelations { errors, ..*scored }
    }
}

/// Checks each relation against the scans at its stamps. `scans` are a log's scans
/// (stamp and points, in log order); a relation's stamp less `time_offset` seconds is
/// looked up among them within `tolerance` seconds, as the relations metric looks up
/// a trajectory's poses.
pub fn check_relations(
    relations: &[Relation],
    scans: &[(Stamp, Vec<Point2>)],
    time_offset: f64,
    tolerance: f64,
    options: &RelationCheckOptions,
) -> CheckedRelations {
    // Sorted by stamp for the lookup, each stamp keeping its scan's place in the log.
    let mut order: Vec<usize> = (0..scans.len()).collect();
    order.sort_by_key(|&i| scans.get(i).map(|s| s.0));
    let stamps = Trajectory {
        stamps: order
            .iter()
            .filter_map(|&i| scans.get(i))
            .map(|s| s.0)
            .collect(),
        poses: vec![Pose2::IDENTITY; order.len()],
    };
    let offset = Stamp((time_offset * 1e9).round() as i64);
    let at = |t: Stamp| {
        stamps
            .lookup(Stamp(t.0 - offset.0), tolerance)
            .and_then(|(k, _)| order.get(k).copied())
    };
    let cell = options
        .radii
        .iter()
        .copied()
        .fold(options.inlier_distance, f64::max);
    let mut indices: HashMap<usize, PointIndex> = HashMap::new();
    let mut out = CheckedRelations {
        options: *options,
        ..CheckedRelations::default()
    };
    for (k, r) in relations.iter().enumerate() {
        let (Some(i), Some(j)) = (at(r.t1), at(r.t2)) else {
            out.unchecked += 1;
            continue;
        };
        let (Some(first), Some(second)) = (scans.get(i), scans.get(j)) else {
            out.unchecked += 1;
            continue;
        };
        if i == j {
            out.unchecked += 1;
            continue;
        }
        let index = indices
            .entry(i)
            .or_insert_with(|| PointIndex::new(first.1.clone(), cell));
        let own_inliers = index.inlier_fraction(&second.1, r.delta, options.inlier_distance);
        let refit = index.icp(&second.1, r.delta, options);
        let refit_inliers = index.inlier_fraction(&second.1, refit, options.inlier_distance);
        out.fits.push(RelationFit {
            relation: k,
            scans: (i, j),
            own_inliers,
            refit,
            refit_inliers,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A room's scan: the walls of a 6 x 4 m room with a pillar, sampled every 2 cm,
    /// in the frame of a robot at `world_from_robot`.
    fn room(world_from_robot: Pose2) -> Vec<Point2> {
        let mut world = Vec::new();
        for k in 0..300 {
            let t = k as f64 * 0.02;
            world.push(Point2::new(t, 0.0));
            world.push(Point2::new(t, 4.0));
        }
        for k in 0..200 {
            let t = k as f64 * 0.02;
            world.push(Point2::new(0.0, t));
            world.push(Point2::new(6.0, t));
        }
        for k in 0..25 {
            let t = k as f64 * 0.02;
            world.push(Point2::new(4.0 + t, 1.5));
            world.push(Point2::new(4.0, 1.5 + t));
        }
        let robot_from_world = world_from_robot.inverse();
        world.into_iter().map(|p| robot_from_world * p).collect()
    }

    #[test]
    fn the_nearest_point_is_found_across_cells() {
        let index = PointIndex::new(vec![Point2::new(0.49, 0.0), Point2::new(0.8, 0.0)], 0.5);
        let (p, d) = index.nearest(Point2::new(0.51, 0.0), 0.5).unwrap();
        assert_eq!(p, Point2::new(0.49, 0.0));
        assert!((d - 0.02).abs() < 1e-12);
        assert!(index.nearest(Point2::new(2.0, 0.0), 0.5).is_none());
    }

    #[test]
    fn the_icp_finds_a_known_offset() {
        let a = Pose2::new(2.0, 1.0, 0.2);
        let b = Pose2::new(2.6, 1.3, 0.7);
        let truth = a.between(b);
        let index = PointIndex::new(room(a), 0.5);
        let second = room(b);
        // Started 4 deg and 5 cm off, as the worst relations of the Intel subset are.
        let start = truth * Pose2::new(0.05, -0.03, 0.07);
        let fit = index.icp(&second, start, &RelationCheckOptions::default());
        let e = truth.between(fit);
        assert!(
            e.translation().norm() < 1e-3 && e.theta.abs() < 1e-4,
            "{e:?}"
        );
        assert!(index.inlier_fraction(&second, fit, 0.1) > 0.99);
        let own = index.inlier_fraction(&second, start, 0.1);
        // Measured: 0.61 of the points within 0.1 m at the start.
        assert!(own < 0.7, "{own}");
    }

    /// Two scans of the room a second apart, with the poses they were taken at.
    fn two_scans() -> ([Pose2; 2], Vec<(Stamp, Vec<Point2>)>) {
        let poses = [Pose2::new(2.0, 1.0, 0.2), Pose2::new(2.6, 1.3, 0.7)];
        let scans = poses
            .iter()
            .enumerate()
            .map(|(k, p)| (Stamp::from_micros(k as i64 * 1_000_000), room(*p)))
            .collect();
        (poses, scans)
    }

    /// A relation from the first scan to the second of [`two_scans`].
    fn relation(delta: Pose2) -> Relation {
        Relation {
            t1: Stamp::from_micros(0),
            t2: Stamp::from_micros(1_000_000),
            delta,
        }
    }

    /// A relation whose second stamp has no scan of [`two_scans`].
    fn unscanned(delta: Pose2) -> Relation {
        Relation {
            t2: Stamp::from_micros(5_000_000),
            ..relation(delta)
        }
    }

    /// `relations` checked against `scans` as the stamps of [`two_scans`] need (no
    /// offset, 10 ms), with the default options.
    fn checked(relations: &[Relation], scans: &[(Stamp, Vec<Point2>)]) -> CheckedRelations {
        check_relations(
            relations,
            scans,
            0.0,
            0.01,
            &RelationCheckOptions::default(),
        )
    }

    #[test]
    fn a_relation_its_scans_refuse_is_told_from_one_they_take() {
        let (poses, scans) = two_scans();
        let truth = poses[0].between(poses[1]);
        let relations = [
            relation(truth),
            relation(truth * Pose2::new(0.0, 0.0, 0.07)),
            unscanned(truth),
        ];
        let c = checked(&relations, &scans);
        assert_eq!((c.fits.len(), c.unchecked, c.refused()), (2, 1, 1));
        assert!(!c.refuses(0) && c.refuses(1) && !c.refuses(2));
        let f = c.fit(1).unwrap();
        assert!(truth.between(f.refit).theta.abs() < 1e-4, "{f:?}");
        assert!(f.own_inliers < 0.6 && f.refit_inliers > 0.99, "{f:?}");
    }

    #[test]
    fn the_scans_own_answer_is_scored_on_the_relations_checked() {
        let (poses, scans) = two_scans();
        let truth = poses[0].between(poses[1]);
        // Half a degree off the truth: taken (the refit gains little). Four degrees
        // off: refused. A stamp without a scan: not checked.
        let relations = [
            relation(truth * Pose2::new(0.0, 0.0, 0.5f64.to_radians())),
            relation(truth * Pose2::new(0.0, 0.0, 4f64.to_radians())),
            unscanned(truth),
        ];
        let c = checked(&relations, &scans);
        assert!(!c.refuses(0) && c.refuses(1), "{c:?}");
        // The trajectory scored: exactly at the truth on all three.
        let trajectory = Trajectory {
            stamps: scans
                .iter()
                .map(|s| s.0)
                .chain([Stamp::from_micros(5_000_000)])
                .collect(),
            poses: vec![poses[0], poses[1], poses[1]],
        };
        let scored = crate::metrics::relation_errors(
            &trajectory,
            &relations,
            0.0,
            0.01,
            crate::metrics::SamePose::LeaveOut,
        );
        assert_eq!(scored.errors.len(), 3);
        // Both checked relations are scored, the refused one too; the one without a
        // scan is not.
        let refits = c.refit_errors(&relations, &scored);
        assert_eq!(refits.errors.len(), 2);
        assert_eq!(refits.unmatched, scored.unmatched);
        // Each refit sits at the truth: its error is the relation's own offset.
        for (e, deg) in refits.errors.iter().zip([0.5, 4.0]) {
            assert_eq!(e.poses, scored.errors[e.relation].poses);
            assert!(
                (e.error.theta.abs().to_degrees() - deg).abs() < 0.01
                    && e.error.translation().norm() < 1e-3,
                "{e:?}"
            );
        }
        // Those the scans do not refuse, as a report scores them.
        let kept = c.refit_errors(&relations, &scored.retain(|k| !c.refuses(k)));
        assert_eq!(
            kept.errors.iter().map(|e| e.relation).collect::<Vec<_>>(),
            [0]
        );
    }

    #[test]
    fn no_points_and_bad_points_do_not_panic() {
        let index = PointIndex::new(vec![Point2::new(f64::NAN, 0.0)], f64::NAN);
        assert_eq!(index.inlier_fraction(&[], Pose2::IDENTITY, 0.1), 0.0);
        assert!(index.nearest(Point2::new(1e300, -1e300), 0.1).is_none());
        let start = Pose2::new(1.0, 2.0, 0.3);
        let p = [Point2::new(1.0, 1.0)];
        assert_eq!(
            index.icp(&p, start, &RelationCheckOptions::default()),
            start
        );
    }

    proptest! {
        /// From anywhere within 5 deg and 10 cm of the truth, the ICP lays the room's
        /// second scan on the first, at the truth.
        #[test]
        fn the_icp_returns_to_the_truth(
            dx in -0.1f64..0.1, dy in -0.1f64..0.1, dt in -0.09f64..0.09,
        ) {
            let a = Pose2::new(2.0, 1.0, 0.2);
            let b = Pose2::new(2.6, 1.3, 0.7);
            let truth = a.between(b);
            let index = PointIndex::new(room(a), 0.5);
            let fit = index.icp(&room(b), truth * Pose2::new(dx, dy, dt), &RelationCheckOptions::default());
            let e = truth.inverse() * fit;
            prop_assert!(e.translation().norm() < 1e-4 && e.theta.abs() < 1e-5, "{e:?}");
        }
    }
}
