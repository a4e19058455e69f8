//! The algorithm core of lislam: a 2D laser SLAM after Fujiki & Toda (AICS 2016),
//! scan-to-map matching for the pose and a lateral-inhibition map update that keeps
//! walls thin over long runs.
//!
//! No I/O lives here: scans come in as [`scan::LaserScan`], maps go out as
//! [`grid::ProbabilityGrid`]. The per-scan path is [`slam::Slam::process`]:
//! preprocess, predict, register ([`matcher`]), update ([`update`]).

pub mod global;
pub mod graph;
pub mod grid;
pub mod loop_search;
pub mod matcher;
pub mod pose;
pub mod record;
pub mod scan;
pub mod slam;
pub mod stamp;
pub mod update;

#[cfg(test)]
mod box_room;
#[cfg(test)]
mod test_world;

pub use grid::{CellIndex, GridOptions, MapLimits, ProbabilityGrid, FREE_BELOW, UNKNOWN};
pub use matcher::{MatchResult, MatcherOptions, ScanMatcher};
pub use pose::{normalize_angle, Point2, Pose2};
pub use scan::{LaserScan, PreprocessOptions, Preprocessor, ScanGeometry};
pub use slam::{
    MotionOptions, RelocalizationOptions, ScanOutcome, ScanStatus, Slam, SlamOptions, SlamStats,
};
pub use stamp::Stamp;
pub use update::{UpdaterKind, UpdaterOptions};
