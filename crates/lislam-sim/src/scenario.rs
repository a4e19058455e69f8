//! The paper's three experiments as built-in scenarios, and the simulator that runs one.

use crate::motion::{Jitter, MotionScript, Odometer, OdometryNoise, Step, Trajectory};
use crate::rng::Rng;
use crate::sensor::SensorModel;
use crate::world::{Leaf, World};
use lislam_core::{LaserScan, Point2, Pose2, Stamp};
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// A world, a sensor and a motion.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// Short name.
    pub name: String,
    /// The world.
    pub world: World,
    /// The sensor.
    pub sensor: SensorModel,
    /// The motion.
    pub motion: MotionScript,
}

/// The paper's room: 6.0 x 3.5 m with many obstacles (desks, a shelf, a cabinet, table
/// and chair legs), centred on the origin.
pub fn room() -> World {
    let mut w = World::new("room");
    room_walls(&mut w, false);
    furnish(&mut w);
    w
}

fn room_walls(w: &mut World, door: bool) {
    w.wall(-3.0, -1.75, 3.0, -1.75);
    w.wall(3.0, 1.75, -3.0, 1.75);
    w.wall(-3.0, 1.75, -3.0, -1.75);
    if door {
        // A 0.9 m door in the right wall.
        w.wall(3.0, -1.75, 3.0, -0.45);
        w.wall(3.0, 0.45, 3.0, 1.75);
    } else {
        w.wall(3.0, -1.75, 3.0, 1.75);
    }
}

fn furnish(w: &mut World) {
    // Desks along the top wall, a shelf on the left, a cabinet bottom right.
    w.box_(-2.4, 1.05, -1.2, 1.65);
    w.box_(-0.6, 1.05, 0.6, 1.65);
    w.box_(-2.9, -1.2, -2.5, 0.2);
    w.box_(1.6, -1.65, 2.6, -1.2);
    // A table: four legs 4 cm square.
    for (x, y) in [(-1.0, -0.9), (-1.0, -0.3), (0.2, -0.9), (0.2, -0.3)] {
        w.box_(x - 0.02, y - 0.02, x + 0.02, y + 0.02);
    }
    // Chairs: round legs.
    for (cx, cy) in [(1.3, 0.6), (-1.8, 0.5)] {
        for (dx, dy) in [(-0.2, -0.2), (0.2, -0.2), (-0.2, 0.2), (0.2, 0.2)] {
            w.circle(cx + dx, cy + dy, 0.015);
        }
    }
    // A bin and a pillar.
    w.circle(2.5, 1.3, 0.15);
    w.box_(0.6, -0.5, 0.8, -0.3);
}

/// The room with a door in its right wall into a 1.8 m wide, 12 m long corridor.
pub fn room_and_corridor() -> World {
    let mut w = World::new("room-and-corridor");
    room_walls(&mut w, true);
    furnish(&mut w);
    // The corridor runs along y beyond the room's right wall (wall thickness 0.1 m).
    w.wall(3.1, -6.0, 3.1, -0.45);
    w.wall(3.1, 0.45, 3.1, 6.0);
    w.wall(3.0, -0.45, 3.1, -0.45);
    w.wall(3.0, 0.45, 3.1, 0.45);
    w.wall(4.9, -6.0, 4.9, 6.0);
    w.wall(3.1, -6.0, 4.9, -6.0);
    w.wall(3.1, 6.0, 4.9, 6.0);
    // Doors and a radiator along the corridor.
    w.box_(4.8, 2.0, 4.9, 3.0);
    w.box_(3.1, 3.5, 3.2, 4.2);
    w
}

/// Outdoors: three trees (solid trunks, swaying foliage that lets some beams through)
/// around the sensor's position, wind in m/s.
pub fn trees(wind: f64, seed: u64) -> World {
    let mut w = World::new("trees");
    let mut rng = Rng::with_stream(seed, 7);
    for (x, y, r) in [(2.2, 0.8, 0.18), (-1.5, 2.3, 0.22), (-1.2, -2.6, 0.15)] {
        w.circle(x, y, r);
        // Foliage: leaves in a ring around the trunk.
        let first = w.leaves.len();
        for _ in 0..120 {
            let a = rng.range(0.0, TAU);
            let d = rng.range(r + 0.15, r + 0.9);
            w.leaves.push(Leaf {
                base: Point2::new(x + d * a.cos(), y + d * a.sin()),
                half_length: 0.025,
                angle: rng.range(0.0, PI),
                sway_dir: rng.range(0.0, TAU),
                phase: rng.range(0.0, TAU),
                omega: rng.range(2.0, 6.0),
            });
        }
        w.leaf_groups.push(crate::world::LeafGroup {
            center: Point2::new(x, y),
            // Outer ring + half a leaf + the sway (2 cm per m/s of wind).
            radius: r + 0.9 + 0.025 + 0.02 * wind.abs() + 0.01,
            range: first..w.leaves.len(),
        });
    }
    // A low garden wall far off on one side.
    w.wall(-5.0, -4.5, 5.0, -4.5);
    w.wind = wind;
    w.leaf_transmission = 0.4;
    w
}

/// Experiment 1: the sensor fixed at the centre of the room for `minutes`.
pub fn experiment_fixed(minutes: f64) -> Scenario {
    Scenario {
        name: "1 fixed in room".into(),
        world: room(),
        sensor: SensorModel::urg_04lx(),
        motion: MotionScript {
            start: Pose2::new(0.3, 0.2, 0.0),
            steps: vec![Step::Hold {
                seconds: minutes * 60.0,
            }],
            jitter: None,
        },
    }
}

/// Experiment 2: carried by hand from a point in the room, turned about 180 deg,
/// through the door and along the corridor.
pub fn experiment_walk() -> Scenario {
    Scenario {
        name: "2 room to corridor".into(),
        world: room_and_corridor(),
        sensor: SensorModel::urg_04lx(),
        motion: MotionScript {
            start: Pose2::new(1.2, 0.0, PI),
            steps: vec![
                Step::Hold { seconds: 1.0 },
                Step::Turn {
                    angle: -PI,
                    rate: 0.8,
                },
                Step::Move {
                    x: 2.4,
                    y: 0.0,
                    speed: 0.5,
                },
                Step::Move {
                    x: 4.0,
                    y: 0.0,
                    speed: 0.4,
                },
                Step::Turn {
                    angle: FRAC_PI_2,
                    rate: 0.8,
                },
                Step::Move {
                    x: 4.0,
                    y: 4.8,
                    speed: 0.6,
                },
                Step::Hold { seconds: 1.0 },
            ],
            jitter: Some(Jitter::default()),
        },
    }
}

/// Experiment 3: among three trees in wind, the sensor turned 360 deg by hand over
/// 2 minutes at one point.
pub fn experiment_trees(wind: f64, seed: u64) -> Scenario {
    Scenario {
        name: "3 trees, 360 deg turn".into(),
        world: trees(wind, seed),
        sensor: SensorModel::urg_04lx(),
        motion: MotionScript {
            start: Pose2::new(0.0, 0.0, 0.0),
            steps: vec![Step::Turn {
                angle: TAU,
                rate: TAU / 120.0,
            }],
            jitter: Some(Jitter {
                linear: 0.003,
                angular: 0.003,
                correlation: 0.5,
            }),
        },
    }
}

/// One simulated scan with its truth.
#[derive(Debug, Clone)]
pub struct SimScan {
    /// The scan as the mapper sees it (odometry only if the simulator has some).
    pub scan: LaserScan,
    /// The true `world_from_sensor`.
    pub truth: Pose2,
}

/// Runs a scenario scan by scan.
#[derive(Debug, Clone)]
pub struct Simulator {
    scenario: Scenario,
    rng: Rng,
    trajectory: Trajectory,
    odometer: Option<Odometer>,
    k: u64,
    n: u64,
    traced: Vec<Option<(f64, f64)>>,
    /// The pose of the last trace, reused while the sensor and world are still.
    traced_at: Option<Pose2>,
}

impl Simulator {
    /// A simulator of `scenario` with `seed`; `odometry` adds noisy wheel odometry.
    pub fn new(scenario: Scenario, seed: u64, odometry: Option<OdometryNoise>) -> Self {
        let n = (scenario.motion.duration() * scenario.sensor.rate_hz).floor() as u64 + 1;
        Self {
            trajectory: Trajectory::new(scenario.motion.clone(), seed),
            rng: Rng::with_stream(seed, 1),
            odometer: odometry.map(|o| Odometer::new(o, seed)),
            scenario,
            k: 0,
            n,
            traced: Vec::new(),
            traced_at: None,
        }
    }

    /// Scans the run will produce.
    pub fn len(&self) -> u64 {
        self.n
    }

    /// True when the run produces no scan.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }
}

impl Iterator for Simulator {
    type Item = SimScan;

    fn next(&mut self) -> Option<SimScan> {
        if self.k >= self.n {
            return None;
        }
        let s = &self.scenario.sensor;
        let dt = 1.0 / s.rate_hz;
        let t = self.k as f64 * dt;
        let truth = self.trajectory.sample(t, dt);
        let still = self.traced_at == Some(truth) && self.scenario.world.leaves.is_empty();
        if !still {
            s.trace(
                &self.scenario.world,
                truth,
                t,
                &mut self.rng,
                &mut self.traced,
            );
            self.traced_at = Some(truth);
        }
        let mut ranges = Vec::with_capacity(s.beams);
        s.measure(&self.traced, &mut self.rng, &mut ranges);
        let odometry = self.odometer.as_mut().map(|o| o.update(truth));
        self.k += 1;
        Some(SimScan {
            scan: LaserScan {
                stamp: Stamp::from_micros((t * 1e6).round() as i64),
                geometry: s.geometry(),
                ranges,
                odometry,
            },
            truth,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_log() {
        let a: Vec<Vec<f32>> = Simulator::new(experiment_walk(), 5, None)
            .take(20)
            .map(|s| s.scan.ranges)
            .collect();
        let b: Vec<Vec<f32>> = Simulator::new(experiment_walk(), 5, None)
            .take(20)
            .map(|s| s.scan.ranges)
            .collect();
        let c: Vec<Vec<f32>> = Simulator::new(experiment_walk(), 6, None)
            .take(20)
            .map(|s| s.scan.ranges)
            .collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn scripted_paths_stay_in_free_space() {
        for sc in [
            experiment_fixed(0.1),
            experiment_walk(),
            experiment_trees(0.5, 1),
        ] {
            let d = sc.motion.duration();
            for k in 0..200 {
                let p = sc.motion.pose_at(d * f64::from(k) / 200.0);
                assert!(
                    sc.world.distance_to_surface(p.translation()) > 0.15,
                    "{}: {p:?}",
                    sc.name
                );
            }
        }
    }

    #[test]
    fn leaf_groups_only_speed_up_casting() {
        let w = trees(0.8, 3);
        let mut plain = w.clone();
        plain.leaf_groups.clear();
        for k in 0..2000 {
            let a = f64::from(k) * TAU / 2000.0;
            let t = f64::from(k) * 0.05;
            let mut r1 = Rng::new(k as u64);
            let mut r2 = Rng::new(k as u64);
            let h1 = w.cast(Point2::new(0.0, 0.0), a, t, 5.6, &mut r1);
            let h2 = plain.cast(Point2::new(0.0, 0.0), a, t, 5.6, &mut r2);
            assert_eq!(h1, h2, "beam {k}");
        }
    }

    #[test]
    fn fixed_sensor_scans_differ_only_by_noise() {
        let scans: Vec<SimScan> = Simulator::new(experiment_fixed(0.1), 1, None)
            .take(3)
            .collect();
        assert_eq!(scans.len(), 3);
        assert_ne!(scans[0].scan.ranges, scans[1].scan.ranges);
        let d: f32 = scans[0]
            .scan
            .ranges
            .iter()
            .zip(&scans[1].scan.ranges)
            .filter(|(a, b)| **a > 0.0 && **b > 0.0)
            .map(|(a, b)| (a - b).abs())
            .sum::<f32>()
            / 682.0;
        assert!(d < 0.05, "{d}");
    }
}
