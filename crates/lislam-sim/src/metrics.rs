//! Quality against the ground truth: pose error in the paper's form, and map quality
//! (wall thickness across true walls, precision/recall of occupied cells, spurious cells).

use crate::world::World;
use lislam_core::{normalize_angle, CellIndex, Point2, Pose2, ProbabilityGrid};

pub use lislam_io::metrics::MeanStd;

/// Pose error over a run, as the paper reports it (mean +- std of dx, dy, dtheta), plus
/// the RMS position error.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PoseErrors {
    /// x error (m).
    pub x: MeanStd,
    /// y error (m).
    pub y: MeanStd,
    /// Heading error (rad).
    pub theta: MeanStd,
    /// RMS position error (m).
    pub rmse: f64,
    /// Largest position error (m).
    pub max: f64,
    /// Poses compared.
    pub count: usize,
}

impl PoseErrors {
    /// Compares estimates in the map frame (whose origin is the first scan's pose) with
    /// the truth in the world frame, pose by pose: the estimate is carried into the world
    /// by the first true pose.
    pub fn compute(estimate: &[Pose2], truth: &[Pose2]) -> Self {
        let Some(first) = truth.first().copied() else {
            return Self::default();
        };
        let (mut dx, mut dy, mut dt, mut d2) = (Vec::new(), Vec::new(), Vec::new(), 0.0);
        let mut max: f64 = 0.0;
        for (e, t) in estimate.iter().zip(truth) {
            let w = first * *e;
            dx.push(w.x - t.x);
            dy.push(w.y - t.y);
            dt.push(normalize_angle(w.theta - t.theta));
            let d = w.translation().distance(t.translation());
            d2 += d * d;
            max = max.max(d);
        }
        let n = dx.len();
        Self {
            x: MeanStd::of(&dx),
            y: MeanStd::of(&dy),
            theta: MeanStd::of(&dt),
            rmse: if n > 0 { (d2 / n as f64).sqrt() } else { 0.0 },
            max,
            count: n,
        }
    }
}

/// Map quality against the true world.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MapQuality {
    /// Mean number of occupied cells crossed along the normal of a true wall, over the
    /// wall samples that have any (cells).
    pub wall_thickness: f64,
    /// Occupied cells within one cell of a true surface / all occupied cells.
    pub precision: f64,
    /// Observed true-surface samples with an occupied cell within one cell / observed
    /// samples.
    pub recall: f64,
    /// Occupied cells farther than three cells from any true surface (noise, ghosts,
    /// double walls).
    pub spurious: usize,
    /// Occupied cells in the map.
    pub occupied: usize,
}

impl MapQuality {
    /// Measures `grid` (cells at or above `threshold` are occupied) placed in the world
    /// by `world_from_map`. A true-surface sample counts as observed when the map has
    /// observed (non-unknown) cells on both sides of it within two cells, so walls the
    /// sensor never saw do not lower the recall.
    pub fn compute(
        grid: &ProbabilityGrid,
        world_from_map: Pose2,
        world: &World,
        threshold: f32,
    ) -> Self {
        let limits = *grid.limits();
        let res = limits.resolution();
        let mut occupied = 0usize;
        let mut near = 0usize;
        let mut spurious = 0usize;
        for (t, cells) in grid.tiles() {
            let o = lislam_core::grid::TiledGrid::<f32>::tile_origin(t);
            for i in 0..cells.len() {
                if cells.get(i) < threshold {
                    continue;
                }
                let size = lislam_core::grid::TILE_SIZE;
                let c = CellIndex::new(o.x + (i as i32 % size), o.y + (i as i32 / size));
                let p = world_from_map * limits.cell_center(c);
                occupied += 1;
                let d = world.distance_to_surface(p);
                if d <= res {
                    near += 1;
                } else if d > 3.0 * res {
                    spurious += 1;
                }
            }
        }
        let map_from_world = world_from_map.inverse();
        let mut observed = 0usize;
        let mut recalled = 0usize;
        let mut thickness_sum = 0.0;
        for (p, n) in world.surface_samples(res) {
            let at = |s: f64| {
                let q = Point2::new(p.x + s * n.x, p.y + s * n.y);
                grid.get(limits.cell_of(map_from_world * q))
            };
            // Observed on at least one side (the sensor's side) within two cells.
            let seen = [-2.0, -1.5, 1.5, 2.0].iter().any(|k| at(k * res) >= 0.0);
            if !seen {
                continue;
            }
            observed += 1;
            let mut cells: Vec<CellIndex> = Vec::new();
            let steps = 12;
            for k in -steps..=steps {
                let s = f64::from(k) * 3.0 * res / f64::from(steps);
                let q = Point2::new(p.x + s * n.x, p.y + s * n.y);
                let c = limits.cell_of(map_from_world * q);
                if grid.get(c) >= threshold && !cells.contains(&c) {
                    cells.push(c);
                }
            }
            let within_one = [-1.0, -0.5, 0.0, 0.5, 1.0]
                .iter()
                .any(|k| at(k * res) >= threshold);
            if within_one {
                recalled += 1;
            }
            if !cells.is_empty() {
                thickness_sum += cells.len() as f64;
            }
        }
        Self {
            wall_thickness: if recalled > 0 {
                thickness_sum / recalled as f64
            } else {
                0.0
            },
            precision: if occupied > 0 {
                near as f64 / occupied as f64
            } else {
                0.0
            },
            recall: if observed > 0 {
                recalled as f64 / observed as f64
            } else {
                0.0
            },
            spurious,
            occupied,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lislam_core::GridOptions;

    fn wall_world() -> World {
        let mut w = World::new("wall");
        w.wall(1.0, -1.0, 1.0, 1.0);
        w
    }

    /// A map with a wall of `thickness` cells at x = 1.0 (cells 25.. at 4 cm) and free
    /// space in front of it.
    fn wall_map(thickness: i32, noise: &[(i32, i32)]) -> ProbabilityGrid {
        let mut g = ProbabilityGrid::new(&GridOptions::default()).unwrap();
        for y in -25..25 {
            for x in 0..25 {
                g.set(CellIndex::new(x, y), 0.0);
            }
            for k in 0..thickness {
                g.set(CellIndex::new(25 + k, y), 1.0);
            }
        }
        for (x, y) in noise {
            g.set(CellIndex::new(*x, *y), 1.0);
        }
        g
    }

    #[test]
    fn thickness_of_hand_made_walls() {
        let w = wall_world();
        for t in [1, 2, 3] {
            let q = MapQuality::compute(&wall_map(t, &[]), Pose2::IDENTITY, &w, 0.5);
            assert!((q.wall_thickness - f64::from(t)).abs() < 0.15, "{t}: {q:?}");
            assert!(q.recall > 0.95, "{q:?}");
            assert_eq!(q.spurious, 0);
        }
        let q = MapQuality::compute(&wall_map(1, &[]), Pose2::IDENTITY, &w, 0.5);
        assert!(q.precision > 0.99, "{q:?}");
    }

    #[test]
    fn noise_counts_as_spurious_and_lowers_precision() {
        let w = wall_world();
        let q = MapQuality::compute(
            &wall_map(1, &[(5, 5), (10, -3), (12, 12)]),
            Pose2::IDENTITY,
            &w,
            0.5,
        );
        assert_eq!(q.spurious, 3);
        assert!((q.precision - 50.0 / 53.0).abs() < 1e-9, "{q:?}");
    }

    #[test]
    fn map_frame_is_carried_into_the_world() {
        // The same map seen from a sensor that started at (1, 0) facing +y: the wall is
        // then at world y = 1... build the world to match and expect the same numbers.
        let mut w = World::new("turned");
        w.wall(1.0, 1.0, -1.0, 1.0);
        let q = MapQuality::compute(
            &wall_map(1, &[]),
            Pose2::new(0.0, 0.0, std::f64::consts::FRAC_PI_2),
            &w,
            0.5,
        );
        assert!(q.precision > 0.99 && q.recall > 0.95, "{q:?}");
    }

    #[test]
    fn pose_errors_in_the_papers_form() {
        let truth = vec![Pose2::new(1.0, 2.0, 0.5); 4];
        let est = vec![
            Pose2::IDENTITY,
            Pose2::new(0.01, 0.0, 0.0),
            Pose2::new(-0.01, 0.0, 0.0),
            Pose2::new(0.0, 0.0, 0.002),
        ];
        let e = PoseErrors::compute(&est, &truth);
        assert_eq!(e.count, 4);
        assert!(e.theta.mean > 0.0 && e.theta.std > 0.0);
        assert!(e.max > 0.0099 && e.max < 0.0101);
    }
}
