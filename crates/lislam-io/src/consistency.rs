//! Revisit consistency: how closely a trajectory lays the scans of one pass over a
//! place on those of another, judged from the log's own scans, with no reference.
//!
//! The corrected poses of the benchmark logs are themselves a SLAM system's estimate
//! (GMapping's), so an error against them may be theirs. Where the sensor passes a
//! place twice, a trajectory that is right lays both passes' points on the same walls;
//! one bent between the passes lays them apart, however well each pass fits itself.
//! Each point of a scan is paired with the nearest point of any scan at least
//! [`ConsistencyOptions::gap`] scans away in the log (another pass: the scans just
//! before and after were laid by the frontend against this one and agree with it by
//! construction). Point-to-point distances carry the beams' spacing too, so the figure
//! compares trajectories of one log, not one log with another.

use lislam_core::{Point2, Pose2};
use std::collections::HashMap;

/// Options of [`revisit_consistency`]. The defaults are the ones the README's figures
/// were measured with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConsistencyOptions {
    /// Scans at least this many apart in the log count as different passes. Default
    /// 50: on the benchmark logs, at a scan per metre or half metre, 25 to 50 m of path.
    pub gap: usize,
    /// A point with no point of another pass within this distance (m) is not counted:
    /// nothing else saw that place, or saw it from where the wall looks different.
    /// Default 0.3 m.
    pub radius: f64,
    /// Points farther than this from the sensor (m) are left out: a 1 deg scanner's
    /// beams are 35 cm apart at 20 m, so their nearest neighbour says more about the
    /// spacing than about the poses. Default 20 m.
    pub max_range: f64,
    /// Every `stride`-th point of a scan is paired (1: all). Default 3.
    pub stride: usize,
    /// The report's share of the paired points within this distance (m). Default 0.05.
    pub within: f64,
}

impl Default for ConsistencyOptions {
    fn default() -> Self {
        Self {
            gap: 50,
            radius: 0.3,
            max_range: 20.0,
            stride: 3,
            within: 0.05,
        }
    }
}

/// How consistently a trajectory lays the passes over each place.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Consistency {
    /// Points paired with a point of another pass within the radius.
    pub paired: usize,
    /// Median distance to that point (m).
    pub median: f64,
    /// Mean distance to it (m).
    pub mean: f64,
    /// Share of the paired points within [`ConsistencyOptions::within`].
    pub within_fraction: f64,
}

impl Consistency {
    /// A one-line report.
    pub fn report(&self, options: &ConsistencyOptions) -> String {
        format!(
            "Revisit consistency (points paired with a scan at least {} scans away, within {} m): \
             {} points, median {:.4} m, mean {:.4} m, {:.3} within {} m",
            options.gap,
            options.radius,
            self.paired,
            self.median,
            self.mean,
            self.within_fraction,
            options.within
        )
    }
}

/// Revisit consistency of the scans `scans` (each scan's valid points in the robot
/// frame, in log order) placed at `poses` (`world_from_robot`, one per scan; a scan
/// without a pose is `None` and neither paired nor paired with). `None` when no point
/// has a point of another pass within the radius (a log that never comes back).
pub fn revisit_consistency<S: AsRef<[Point2]>>(
    scans: &[S],
    poses: &[Option<Pose2>],
    options: &ConsistencyOptions,
) -> Option<Consistency> {
    let radius = if options.radius.is_finite() && options.radius > 0.0 {
        options.radius
    } else {
        ConsistencyOptions::default().radius
    };
    let key = |p: Point2| ((p.x / radius).floor() as i64, (p.y / radius).floor() as i64);
    // Every kept point of every placed scan in the world, hashed into cells of the
    // radius: the nearest within it lies in the 3 x 3 cells around a point.
    let mut cells: HashMap<(i64, i64), Vec<(Point2, usize)>> = HashMap::new();
    let mut world: Vec<Vec<Point2>> = vec![Vec::new(); scans.len()];
    for (i, (points, pose)) in scans.iter().zip(poses).enumerate() {
        let (Some(pose), Some(w)) = (pose, world.get_mut(i)) else {
            continue;
        };
        w.extend(
            points
                .as_ref()
                .iter()
                .filter(|p| p.norm() <= options.max_range)
                .map(|p| *pose * *p)
                .filter(|p| p.x.is_finite() && p.y.is_finite()),
        );
        for p in w.iter() {
            cells.entry(key(*p)).or_default().push((*p, i));
        }
    }
    let gap = options.gap.max(1);
    let mut distances = Vec::new();
    for (i, points) in world.iter().enumerate() {
        for p in points.iter().step_by(options.stride.max(1)) {
            let (cx, cy) = key(*p);
            let mut best = f64::INFINITY;
            for dx in -1..=1 {
                for dy in -1..=1 {
                    let k = (cx.saturating_add(dx), cy.saturating_add(dy));
                    for (q, j) in cells.get(&k).into_iter().flatten() {
                        if i.abs_diff(*j) >= gap {
                            best = best.min(q.distance(*p));
                        }
                    }
                }
            }
            if best <= radius {
                distances.push(best);
            }
        }
    }
    if distances.is_empty() {
        return None;
    }
    let paired = distances.len();
    let mean = distances.iter().sum::<f64>() / paired as f64;
    let within = distances.iter().filter(|d| **d <= options.within).count();
    let mid = paired / 2;
    distances.select_nth_unstable_by(mid, f64::total_cmp);
    let upper = distances.get(mid).copied().unwrap_or(f64::NAN);
    let median = if paired % 2 == 0 {
        let lower = distances
            .get(..mid)
            .and_then(|below| below.iter().copied().max_by(f64::total_cmp))
            .unwrap_or(upper);
        0.5 * (lower + upper)
    } else {
        upper
    };
    Some(Consistency {
        paired,
        median,
        mean,
        within_fraction: within as f64 / paired as f64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The points a 1 deg, 180-beam scanner at `pose` sees of a 10 x 6 m room centred
    /// on the origin, in the robot frame.
    fn room_scan(pose: Pose2) -> Vec<Point2> {
        let (hx, hy) = (5.0, 3.0);
        (0..181)
            .filter_map(|k| {
                let a = pose.theta + (f64::from(k) - 90.0).to_radians();
                let (s, c) = a.sin_cos();
                // The nearest wall of the box along the beam: on each axis the one at
                // +h or -h that the beam's direction d heads for.
                let to_wall = |h: f64, from: f64, d: f64| {
                    if d.abs() < 1e-9 {
                        f64::INFINITY
                    } else {
                        (h.copysign(d) - from) / d
                    }
                };
                let (tx, ty) = (to_wall(hx, pose.x, c), to_wall(hy, pose.y, s));
                let r = tx.min(ty);
                r.is_finite().then(|| {
                    let (ls, lc) = (f64::from(k) - 90.0).to_radians().sin_cos();
                    Point2::new(r * lc, r * ls)
                })
            })
            .collect()
    }

    /// Two passes along the room, `n` scans each: out along the x axis, back the same
    /// way turned round.
    fn two_passes(n: usize) -> Vec<Pose2> {
        let step = 6.0 / n as f64;
        let out = (0..n).map(|k| Pose2::new(-3.0 + step * k as f64, 0.2, 0.0));
        let back = (0..n).map(|k| Pose2::new(3.0 - step * k as f64, -0.2, std::f64::consts::PI));
        out.chain(back).collect()
    }

    #[test]
    fn a_second_pass_laid_off_by_ten_centimetres_is_seen() {
        let truth = two_passes(60);
        let scans: Vec<Vec<Point2>> = truth.iter().map(|p| room_scan(*p)).collect();
        let right: Vec<Option<Pose2>> = truth.iter().map(|p| Some(*p)).collect();
        // The second pass shifted 0.1 m across the room: each pass fits itself.
        let shift = Pose2::new(0.0, 0.1, 0.0);
        let bent: Vec<Option<Pose2>> = truth
            .iter()
            .enumerate()
            .map(|(i, p)| Some(if i >= 60 { shift * *p } else { *p }))
            .collect();
        let o = ConsistencyOptions::default();
        let a = revisit_consistency(&scans, &right, &o).unwrap();
        let b = revisit_consistency(&scans, &bent, &o).unwrap();
        // Measured: median 0.0025 m and 95.5 % within 0.05 m, against 0.100 m and
        // 34.4 % (the side walls, seen by both passes, 0.1 m apart; the end walls, each
        // seen by one pass only, still agree with themselves).
        assert!(a.median < 0.005, "{a:?}");
        assert!(b.median > 0.05, "{b:?}");
        assert!(
            a.within_fraction > 0.9 && b.within_fraction < 0.5,
            "{a:?} {b:?}"
        );
    }

    #[test]
    fn one_pass_has_nothing_to_compare() {
        let truth = two_passes(20);
        let scans: Vec<Vec<Point2>> = truth.iter().map(|p| room_scan(*p)).collect();
        let poses: Vec<Option<Pose2>> = truth.iter().map(|p| Some(*p)).collect();
        let o = ConsistencyOptions {
            gap: 41,
            ..ConsistencyOptions::default()
        };
        assert_eq!(revisit_consistency(&scans, &poses, &o), None);
        // Scans without a pose are neither paired nor paired with.
        let none = vec![None; scans.len()];
        let o = ConsistencyOptions::default();
        assert_eq!(revisit_consistency(&scans, &none, &o), None);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(16))]

        /// Moving the whole trajectory rigidly moves every pass alike: nothing changes
        /// but rounding.
        #[test]
        fn a_rigid_motion_of_the_whole_trajectory_changes_nothing(
            x in -50.0f64..50.0, y in -50.0f64..50.0, theta in -3.2f64..3.2
        ) {
            let truth = two_passes(30);
            let scans: Vec<Vec<Point2>> = truth.iter().map(|p| room_scan(*p)).collect();
            // A bend, so that the distances are not all near zero.
            let bend = Pose2::new(0.05, 0.03, 0.01);
            let poses: Vec<Pose2> = truth
                .iter()
                .enumerate()
                .map(|(i, p)| if i >= 30 { bend * *p } else { *p })
                .collect();
            let moved = Pose2::new(x, y, theta);
            let o = ConsistencyOptions::default();
            let a = revisit_consistency(&scans, &poses.iter().map(|p| Some(*p)).collect::<Vec<_>>(), &o).unwrap();
            let b = revisit_consistency(&scans, &poses.iter().map(|p| Some(moved * *p)).collect::<Vec<_>>(), &o).unwrap();
            prop_assert!((a.median - b.median).abs() < 1e-6, "{:?} {:?}", a, b);
            prop_assert!(a.paired.abs_diff(b.paired) <= a.paired / 100, "{:?} {:?}", a, b);
        }
    }
}
