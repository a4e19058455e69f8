//! Motion scripts: where the sensor is at each moment, and the odometry a robot would
//! report.

use crate::rng::Rng;
use lislam_core::{normalize_angle, Point2, Pose2};
use serde::{Deserialize, Serialize};

/// One step of a script.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Step {
    /// Stay still for `seconds`.
    Hold {
        /// Duration (s).
        seconds: f64,
    },
    /// Turn in place by `angle` (rad, counter-clockwise positive) at `rate` (rad/s).
    Turn {
        /// Angle to turn (rad).
        angle: f64,
        /// Turn rate (rad/s, positive).
        rate: f64,
    },
    /// Walk straight to (`x`, `y`) at `speed` (m/s), keeping the heading.
    Move {
        /// Target x (m).
        x: f64,
        /// Target y (m).
        y: f64,
        /// Speed (m/s, positive).
        speed: f64,
    },
}

/// Small random shakes of a hand-held sensor: a smoothed random walk in x, y, heading.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Jitter {
    /// Standard deviation of the positional shake (m). Default 0.005.
    pub linear: f64,
    /// Standard deviation of the heading shake (rad). Default 0.005.
    pub angular: f64,
    /// Correlation time of the shakes (s). Default 0.3.
    pub correlation: f64,
}

impl Default for Jitter {
    fn default() -> Self {
        Self {
            linear: 0.005,
            angular: 0.005,
            correlation: 0.3,
        }
    }
}

/// A motion script: a start pose, steps, optional jitter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MotionScript {
    /// Where the sensor starts (`world_from_sensor`).
    pub start: Pose2,
    /// What it does.
    pub steps: Vec<Step>,
    /// Hand-held shakes, if any.
    pub jitter: Option<Jitter>,
}

/// Why a script cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MotionError {
    /// A step has a non-positive or non-finite speed, rate or duration.
    #[error("step {0}: {1}")]
    BadStep(usize, String),
}

impl MotionScript {
    /// Total duration (s).
    pub fn duration(&self) -> f64 {
        let mut p = self.start.translation();
        let mut d = 0.0;
        for s in &self.steps {
            d += match *s {
                Step::Hold { seconds } => seconds,
                Step::Turn { angle, rate } => angle.abs() / rate,
                Step::Move { x, y, speed } => {
                    let q = Point2::new(x, y);
                    let t = p.distance(q) / speed;
                    p = q;
                    t
                }
            };
        }
        d
    }

    /// Checks every step.
    pub fn validate(&self) -> Result<(), MotionError> {
        for (i, s) in self.steps.iter().enumerate() {
            let ok = match *s {
                Step::Hold { seconds } => seconds.is_finite() && seconds >= 0.0,
                Step::Turn { angle, rate } => angle.is_finite() && rate.is_finite() && rate > 0.0,
                Step::Move { x, y, speed } => {
                    x.is_finite() && y.is_finite() && speed.is_finite() && speed > 0.0
                }
            };
            if !ok {
                return Err(MotionError::BadStep(
                    i + 1,
                    format!("{s:?}: durations must be >= 0 and speeds/rates > 0"),
                ));
            }
        }
        if !self.start.is_finite() {
            return Err(MotionError::BadStep(0, "start pose is not finite".into()));
        }
        Ok(())
    }

    /// The noise-free scripted pose at time `t` (s); after the end, the last pose.
    pub fn pose_at(&self, t: f64) -> Pose2 {
        let mut pose = self.start;
        let mut left = t.max(0.0);
        for s in &self.steps {
            match *s {
                Step::Hold { seconds } => {
                    if left <= seconds {
                        return pose;
                    }
                    left -= seconds;
                }
                Step::Turn { angle, rate } => {
                    let dur = angle.abs() / rate;
                    if left <= dur {
                        return Pose2::new(
                            pose.x,
                            pose.y,
                            pose.theta + angle.signum() * rate * left,
                        );
                    }
                    pose = Pose2::new(pose.x, pose.y, pose.theta + angle);
                    left -= dur;
                }
                Step::Move { x, y, speed } => {
                    let d = pose.translation().distance(Point2::new(x, y));
                    let dur = d / speed;
                    if left <= dur && dur > 0.0 {
                        let f = left / dur;
                        return Pose2::new(
                            pose.x + f * (x - pose.x),
                            pose.y + f * (y - pose.y),
                            pose.theta,
                        );
                    }
                    pose = Pose2::new(x, y, pose.theta);
                    left -= dur;
                }
            }
        }
        pose
    }
}

/// Samples a script at a fixed rate, adding jitter.
#[derive(Debug, Clone)]
pub struct Trajectory {
    script: MotionScript,
    rng: Rng,
    shake: [f64; 3],
}

impl Trajectory {
    /// A sampler of `script`, with its own random stream from `seed`.
    pub fn new(script: MotionScript, seed: u64) -> Self {
        Self {
            script,
            rng: Rng::with_stream(seed, 2),
            shake: [0.0; 3],
        }
    }

    /// The true pose at `t`, advancing the jitter by `dt`.
    pub fn sample(&mut self, t: f64, dt: f64) -> Pose2 {
        let base = self.script.pose_at(t);
        let Some(j) = self.script.jitter else {
            return base;
        };
        // Ornstein-Uhlenbeck process with stationary deviation j.linear / j.angular.
        let a = (-dt / j.correlation.max(1e-3)).exp();
        let b = (1.0 - a * a).sqrt();
        let sig = [j.linear, j.linear, j.angular];
        for (k, s) in self.shake.iter_mut().enumerate() {
            *s = a * *s + b * sig[k] * self.rng.gaussian();
        }
        Pose2::new(
            base.x + self.shake[0],
            base.y + self.shake[1],
            base.theta + self.shake[2],
        )
    }
}

/// Wheel odometry with noise and drift, integrated from the true motion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OdometryNoise {
    /// Relative error of each translation (fraction). Default 0.02.
    pub linear: f64,
    /// Relative error of each rotation (fraction). Default 0.02.
    pub angular: f64,
    /// Heading drift per metre travelled (rad/m). Default 0.01.
    pub drift: f64,
}

impl Default for OdometryNoise {
    fn default() -> Self {
        Self {
            linear: 0.02,
            angular: 0.02,
            drift: 0.01,
        }
    }
}

/// Integrates noisy odometry from consecutive true poses.
#[derive(Debug, Clone)]
pub struct Odometer {
    noise: OdometryNoise,
    rng: Rng,
    last_truth: Option<Pose2>,
    pose: Pose2,
}

impl Odometer {
    /// An odometer starting at the origin.
    pub fn new(noise: OdometryNoise, seed: u64) -> Self {
        Self {
            noise,
            rng: Rng::with_stream(seed, 3),
            last_truth: None,
            pose: Pose2::IDENTITY,
        }
    }

    /// The odometry pose after the robot moved to `truth`.
    pub fn update(&mut self, truth: Pose2) -> Pose2 {
        if let Some(prev) = self.last_truth {
            let d = prev.between(truth);
            let dist = d.x.hypot(d.y);
            let n = &self.noise;
            let s = 1.0 + n.linear * self.rng.gaussian();
            let r = 1.0 + n.angular * self.rng.gaussian();
            let noisy = Pose2::new(
                d.x * s,
                d.y * s,
                normalize_angle(d.theta * r + n.drift * dist),
            );
            self.pose = self.pose * noisy;
        }
        self.last_truth = Some(truth);
        self.pose
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn script_poses_follow_the_steps() {
        let s = MotionScript {
            start: Pose2::new(1.0, 0.0, std::f64::consts::PI),
            steps: vec![
                Step::Turn {
                    angle: std::f64::consts::PI,
                    rate: 1.0,
                },
                Step::Move {
                    x: 3.0,
                    y: 0.0,
                    speed: 0.5,
                },
                Step::Hold { seconds: 2.0 },
            ],
            jitter: None,
        };
        s.validate().unwrap();
        assert!((s.duration() - (std::f64::consts::PI + 4.0 + 2.0)).abs() < 1e-12);
        let p = s.pose_at(std::f64::consts::PI / 2.0);
        assert!((normalize_angle(p.theta - 1.5 * std::f64::consts::PI)).abs() < 1e-9);
        let p = s.pose_at(std::f64::consts::PI + 2.0);
        assert!((p.x - 2.0).abs() < 1e-9 && p.theta.abs() < 1e-9);
        let end = s.pose_at(1e9);
        assert!((end.x - 3.0).abs() < 1e-12);
    }

    #[test]
    fn bad_steps_are_rejected() {
        let s = MotionScript {
            start: Pose2::IDENTITY,
            steps: vec![Step::Move {
                x: 1.0,
                y: 0.0,
                speed: 0.0,
            }],
            jitter: None,
        };
        assert!(s.validate().is_err());
    }

    #[test]
    fn jitter_has_the_configured_spread_and_is_seeded() {
        let s = MotionScript {
            start: Pose2::IDENTITY,
            steps: vec![Step::Hold { seconds: 1e6 }],
            jitter: Some(Jitter::default()),
        };
        let mut a = Trajectory::new(s.clone(), 9);
        let mut b = Trajectory::new(s, 9);
        let xs: Vec<f64> = (0..20_000)
            .map(|k| a.sample(f64::from(k) * 0.1, 0.1).x)
            .collect();
        let ys: Vec<f64> = (0..20_000)
            .map(|k| b.sample(f64::from(k) * 0.1, 0.1).x)
            .collect();
        assert_eq!(xs, ys);
        let sd = (xs.iter().map(|x| x * x).sum::<f64>() / xs.len() as f64).sqrt();
        assert!((sd - 0.005).abs() < 0.001, "{sd}");
    }

    #[test]
    fn odometry_drifts_but_follows() {
        let mut o = Odometer::new(OdometryNoise::default(), 1);
        let mut last = Pose2::IDENTITY;
        for k in 0..=100 {
            last = o.update(Pose2::new(0.05 * f64::from(k), 0.0, 0.0));
        }
        assert!(
            (last.x - 5.0).abs() < 0.5 && last.theta.abs() > 0.01,
            "{last:?}"
        );
    }
}
