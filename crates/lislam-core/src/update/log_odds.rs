//! The classic occupancy-grid update (Hector SLAM / Cartographer style): every hit cell is
//! multiplied by the hit odds, every cell a beam crosses by the miss odds, clamped. This
//! is the baseline the paper compares against (its Fig. 4a): without inhibition, pose
//! noise accumulates into thick walls.

use super::ray::for_each_cell_on_segment;
use crate::grid::{CellIndex, ProbabilityGrid, TiledGrid};
use crate::pose::Point2;
use serde::{Deserialize, Serialize};

/// Options of [`LogOdds`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LogOddsOptions {
    /// Probability that a hit cell is occupied. Default 0.7 (log-odds +0.85).
    pub hit_probability: f32,
    /// Probability that a crossed cell is occupied. Default 0.4 (log-odds -0.41).
    pub miss_probability: f32,
    /// Lower clamp of a cell's probability. Default 0.12 (Cartographer's).
    pub min_probability: f32,
    /// Upper clamp of a cell's probability. Default 0.97 (Cartographer's).
    pub max_probability: f32,
}

impl Default for LogOddsOptions {
    fn default() -> Self {
        Self {
            hit_probability: 0.7,
            miss_probability: 0.4,
            min_probability: 0.12,
            max_probability: 0.97,
        }
    }
}

fn odds(p: f32) -> f32 {
    p / (1.0 - p)
}

/// Multiplies a cell's odds by `factor` (unknown cells start at 0.5), clamped.
fn apply_odds(grid: &mut ProbabilityGrid, c: CellIndex, factor: f32, o: &LogOddsOptions) {
    let p = grid.get(c);
    let p = if p < 0.0 { 0.5 } else { p.clamp(0.01, 0.99) };
    let odds = odds(p) * factor;
    let q = (odds / (1.0 + odds)).clamp(o.min_probability, o.max_probability);
    grid.set(c, q);
}

/// The log-odds updater with its per-scan bookkeeping.
#[derive(Debug, Clone)]
pub struct LogOdds {
    options: LogOddsOptions,
    hit_odds: f32,
    miss_odds: f32,
    /// The scan number in which each cell was last updated, so that a cell gets at most
    /// one update per scan however many beams touch it.
    updated_in: TiledGrid<u32>,
    scan: u32,
}

impl LogOdds {
    /// An updater with the given options.
    pub fn new(options: LogOddsOptions) -> Self {
        Self {
            options,
            hit_odds: odds(options.hit_probability.clamp(0.01, 0.99)),
            miss_odds: odds(options.miss_probability.clamp(0.01, 0.99)),
            updated_in: TiledGrid::new(0),
            scan: 0,
        }
    }

    /// The options in use.
    pub fn options(&self) -> &LogOddsOptions {
        &self.options
    }

    /// Inserts one scan: `origin` is the sensor position and `hits` the beam end points,
    /// in world coordinates.
    pub fn insert(&mut self, grid: &mut ProbabilityGrid, origin: Point2, hits: &[Point2]) {
        self.scan = self.scan.wrapping_add(1).max(1);
        let scan = self.scan;
        let limits = *grid.limits();
        for h in hits {
            let c = limits.cell_of(*h);
            let mark = self.updated_in.get_mut(c);
            if *mark != scan {
                *mark = scan;
                apply_odds(grid, c, self.hit_odds, &self.options);
            }
        }
        let miss = self.miss_odds;
        let options = self.options;
        for h in hits {
            let hit_cell = limits.cell_of(*h);
            for_each_cell_on_segment(&limits, origin, *h, 0.0, |c| {
                if c == hit_cell {
                    return;
                }
                let mark = self.updated_in.get_mut(c);
                if *mark != scan {
                    *mark = scan;
                    apply_odds(grid, c, miss, &options);
                }
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::GridOptions;

    #[test]
    fn hits_raise_and_misses_lower() {
        let mut g = ProbabilityGrid::new(&GridOptions::default()).unwrap();
        let mut u = LogOdds::new(LogOddsOptions::default());
        let hits = [Point2::new(1.0, 0.01)];
        u.insert(&mut g, Point2::new(0.0, 0.01), &hits);
        let hit = g.limits().cell_of(hits[0]);
        assert!((g.get(hit) - 0.7).abs() < 1e-5);
        assert!((g.get(CellIndex::new(10, 0)) - 0.4).abs() < 1e-5);
        for _ in 0..50 {
            u.insert(&mut g, Point2::new(0.0, 0.01), &hits);
        }
        assert!((g.get(hit) - 0.97).abs() < 1e-5);
        assert!((g.get(CellIndex::new(10, 0)) - 0.12).abs() < 1e-5);
    }

    #[test]
    fn one_update_per_cell_per_scan() {
        let mut g = ProbabilityGrid::new(&GridOptions::default()).unwrap();
        let mut u = LogOdds::new(LogOddsOptions::default());
        let hits = [Point2::new(1.0, 0.01), Point2::new(1.001, 0.011)];
        u.insert(&mut g, Point2::new(0.0, 0.01), &hits);
        assert!((g.get(g.limits().cell_of(hits[0])) - 0.7).abs() < 1e-5);
    }
}
