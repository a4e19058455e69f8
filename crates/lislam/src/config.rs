//! The run configuration: one TOML document assembled from every component's options,
//! read with `--config` and written next to every output as `config.toml`.

use anyhow::{Context, Result};
use lislam_core::global::LoopClosureOptions;
use lislam_core::SlamOptions;
use lislam_io::export::ExportOptions;
use lislam_io::ReaderOptions;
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
}
