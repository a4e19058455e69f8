//! Map updaters: how a matched scan changes the map.

pub mod lateral_inhibition;
pub mod log_odds;
pub mod ray;

pub use lateral_inhibition::{LateralInhibition, LateralInhibitionOptions, Reading};
pub use log_odds::{LogOdds, LogOddsOptions};

use crate::grid::ProbabilityGrid;
use crate::pose::Point2;
use serde::{Deserialize, Serialize};

/// Which map update to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum UpdaterKind {
    /// Fujiki & Toda's lateral-inhibition update (the default).
    LateralInhibition,
    /// The hit/miss log-odds baseline.
    LogOdds,
}

/// Options of the map update.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UpdaterOptions {
    /// Which updater runs. Default `lateral-inhibition`.
    pub kind: UpdaterKind,
    /// Options of the lateral-inhibition updater.
    pub lateral_inhibition: LateralInhibitionOptions,
    /// Options of the log-odds updater.
    pub log_odds: LogOddsOptions,
}

impl Default for UpdaterOptions {
    fn default() -> Self {
        Self {
            kind: UpdaterKind::LateralInhibition,
            lateral_inhibition: LateralInhibitionOptions::default(),
            log_odds: LogOddsOptions::default(),
        }
    }
}

/// The configured map updater.
#[derive(Debug, Clone)]
pub enum MapUpdater {
    /// See [`LateralInhibition`].
    LateralInhibition(LateralInhibition),
    /// See [`LogOdds`].
    LogOdds(LogOdds),
}

impl MapUpdater {
    /// The updater `options` select.
    pub fn new(options: &UpdaterOptions) -> Self {
        match options.kind {
            UpdaterKind::LateralInhibition => {
                Self::LateralInhibition(LateralInhibition::new(options.lateral_inhibition))
            }
            UpdaterKind::LogOdds => Self::LogOdds(LogOdds::new(options.log_odds)),
        }
    }

    /// The probability above which a cell of this updater's map holds evidence of an
    /// obstacle. Lateral inhibition clamps everything around structure to 0, so any
    /// clear fraction of one hit's blob is evidence (a quarter of `hit_gain`); a log-odds
    /// map starts cells at 0.5, so evidence is halfway from there to one hit.
    pub fn evidence_threshold(&self) -> f32 {
        match self {
            Self::LateralInhibition(u) => 0.25 * u.options().hit_gain,
            Self::LogOdds(u) => 0.5 * (0.5 + u.options().hit_probability),
        }
    }

    /// Inserts a scan's hits (world coordinates) seen from `origin` (the sensor position).
    pub fn insert(&mut self, grid: &mut ProbabilityGrid, origin: Point2, hits: &[Point2]) {
        match self {
            Self::LateralInhibition(u) => u.insert(grid, origin, hits),
            Self::LogOdds(u) => u.insert(grid, origin, hits),
        }
    }

    /// [`Self::insert`] into each of `grids` in turn, with what does not depend on a
    /// grid's cells done once (see [`LateralInhibition::insert_into`]).
    pub fn insert_into<'g>(
        &mut self,
        grids: impl IntoIterator<Item = &'g mut ProbabilityGrid>,
        origin: Point2,
        hits: &[Point2],
    ) {
        match self {
            Self::LateralInhibition(u) => u.insert_into(grids, origin, hits),
            Self::LogOdds(u) => {
                for grid in grids {
                    u.insert(grid, origin, hits);
                }
            }
        }
    }
}
