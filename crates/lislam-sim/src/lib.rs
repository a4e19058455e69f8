//! A 2D laser simulator with ground truth: the worlds of Fujiki & Toda's experiments
//! (a furnished room, the room with a door into a corridor, three trees in wind) and any
//! ROS map_server map; Hokuyo URG-04LX and UTM-30LX sensor models; motion scripts with
//! hand-held jitter and optional wheel odometry; and the metrics that compare a mapping
//! run with the truth. Seeded: the same seed gives the same scans.

pub mod mapfile;
pub mod metrics;
pub mod motion;
pub mod rng;
pub mod scenario;
pub mod sensor;
pub mod world;

pub use metrics::{MapQuality, PoseErrors};
pub use scenario::{Scenario, SimScan, Simulator};
pub use sensor::SensorModel;
pub use world::World;
