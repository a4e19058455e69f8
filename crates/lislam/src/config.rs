//! The run configuration: one TOML document assembled from every component's options,
//! read with `--config` and written next to every output as `config.toml`.

use anyhow::{Context, Result};
use lislam_core::global::LoopClosureOptions;
use lislam_core::SlamOptions;
use lislam_io::export::ExportOptions;
use lislam_io::ReaderOptions;
use lislam_sim::motion::OdometryNoise;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Everything a mapping run is configured by.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// Log reading.
    pub reader: ReaderOptions,
    /// The SLAM pipeline (with loop closure: its frontend).
    pub slam: SlamOptions,
    /// Submaps, loop closure and the pose graph.
    pub loop_closure: LoopClosureOptions,
    /// Map export.
    pub export: ExportOptions,
    /// When set, the frontend is given odometry integrated from the log's reference
    /// poses with seeded noise instead of the log's own odometry. For the corrected
    /// benchmark logs (Intel, ACES, Radish), whose odometry fields are their corrected
    /// poses: fed those, a run follows the reference it is then scored against. Default
    /// unset (the log's odometry).
    pub synthetic_odometry: Option<SyntheticOdometry>,
}

/// Odometry synthesised from reference poses: each step between two consecutive
/// reference poses is scaled by `1 + linear * N(0,1)` in translation and by
/// `1 + angular * N(0,1)` in rotation, and turned by `drift` per metre (a
/// wheel-radius mismatch), then integrated from the origin.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SyntheticOdometry {
    /// The noise. Defaults as the simulator's odometer: 2 % per step in translation
    /// and rotation, 0.01 rad of heading drift per metre (0.57 deg/m, so 57 deg over a
    /// 100 m loop: no SLAM run can lean on it).
    pub noise: OdometryNoise,
    /// Seed of the noise. Default 1.
    pub seed: u64,
}

impl Default for SyntheticOdometry {
    fn default() -> Self {
        Self {
            noise: OdometryNoise::default(),
            seed: 1,
        }
    }
}

impl SyntheticOdometry {
    /// The noise in words, for reports.
    pub fn describe(&self) -> String {
        format!("{}, seed {}", self.describe_noise(), self.seed)
    }

    /// The noise of [`Self::describe`] without the seed.
    pub fn describe_noise(&self) -> String {
        let n = &self.noise;
        format!(
            "{} % per step in translation, {} % in rotation, {:.2} deg/m of heading drift",
            n.linear * 100.0,
            n.angular * 100.0,
            n.drift.to_degrees(),
        )
    }
}

impl RunConfig {
    /// Reads a TOML configuration; missing fields take their defaults.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read configuration {}", path.display()))?;
        toml::from_str(&text).with_context(|| format!("invalid configuration {}", path.display()))
    }

    /// The configuration as TOML.
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).context("cannot serialise the configuration")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_through_toml() {
        let c = RunConfig::default();
        let text = c.to_toml().unwrap();
        let back: RunConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn partial_config_takes_defaults_and_unknown_keys_fail() {
        let c: RunConfig = toml::from_str("[slam.grid]\nresolution = 0.05\n").unwrap();
        assert_eq!(c.slam.grid.resolution, 0.05);
        assert_eq!(c.slam.matcher, Default::default());
        assert!(toml::from_str::<RunConfig>("[slam.grid]\nresolutoin = 0.05\n").is_err());
    }

    #[test]
    fn synthetic_odometry_round_trips_and_defaults_its_fields() {
        let c = RunConfig {
            synthetic_odometry: Some(SyntheticOdometry::default()),
            ..RunConfig::default()
        };
        let back: RunConfig = toml::from_str(&c.to_toml().unwrap()).unwrap();
        assert_eq!(back, c);
        let c: RunConfig = toml::from_str("[synthetic_odometry]\nseed = 7\n").unwrap();
        let s = c.synthetic_odometry.unwrap();
        assert_eq!((s.seed, s.noise), (7, OdometryNoise::default()));
    }
}
