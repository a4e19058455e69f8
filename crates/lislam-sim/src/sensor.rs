//! Laser range finder models, as presets with every parameter overridable.

use crate::rng::Rng;
use crate::world::World;
use lislam_core::{Pose2, ScanGeometry};
use serde::{Deserialize, Serialize};

/// A planar laser range finder.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorModel {
    /// Beams per scan.
    pub beams: usize,
    /// Angle of the first beam (rad).
    pub angle_min: f64,
    /// Angle between beams (rad).
    pub angle_increment: f64,
    /// Shortest reading (m).
    pub range_min: f64,
    /// Longest reading (m); beyond it there is no return.
    pub range_max: f64,
    /// Scans per second.
    pub rate_hz: f64,
    /// Range noise standard deviation up to 1 m (m).
    pub sigma_near: f64,
    /// Range noise standard deviation beyond 1 m, as a fraction of the range.
    pub sigma_relative: f64,
    /// Reading quantisation (m).
    pub quantization: f64,
    /// Probability of a weak echo (reported as an error code) for a head-on return at
    /// maximum range; it grows with range squared and with grazing incidence.
    pub weak_echo: f64,
    /// Probability that a beam at a depth edge reports a mixed pixel: a range between
    /// the near and far surfaces.
    pub mixed_pixel: f64,
}

impl Default for SensorModel {
    fn default() -> Self {
        Self::urg_04lx()
    }
}

/// Why a sensor model is impossible.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SensorError {
    /// A parameter is out of its range.
    #[error("impossible sensor parameter: {0}")]
    Invalid(String),
}

impl SensorModel {
    /// Hokuyo URG-04LX: steps 44..725 of 1024 per revolution (682 beams, 240 deg),
    /// 20-5600 mm, 10 Hz; datasheet accuracy +-30 mm to 1 m and +-3 % beyond, taken as
    /// three standard deviations; 1 mm resolution.
    pub fn urg_04lx() -> Self {
        let step = std::f64::consts::TAU / 1024.0;
        Self {
            beams: 682,
            angle_min: (44.0 - 384.0) * step,
            angle_increment: step,
            range_min: 0.02,
            range_max: 5.6,
            rate_hz: 10.0,
            sigma_near: 0.010,
            sigma_relative: 0.010,
            quantization: 0.001,
            weak_echo: 0.02,
            mixed_pixel: 0.5,
        }
    }

    /// Hokuyo UTM-30LX: 1081 beams over 270 deg, 0.1-30 m, 40 Hz, +-30 mm to 10 m and
    /// +-50 mm beyond (as three standard deviations, 1.7 mm/m beyond 1 m).
    pub fn utm_30lx() -> Self {
        let inc = 0.25f64.to_radians();
        Self {
            beams: 1081,
            angle_min: -135f64.to_radians(),
            angle_increment: inc,
            range_min: 0.1,
            range_max: 30.0,
            rate_hz: 40.0,
            sigma_near: 0.010,
            sigma_relative: 0.0017,
            quantization: 0.001,
            weak_echo: 0.01,
            mixed_pixel: 0.5,
        }
    }

    /// Checks that the parameters describe a possible sensor.
    pub fn validate(&self) -> Result<(), SensorError> {
        let bad = |m: &str| Err(SensorError::Invalid(m.to_string()));
        if self.beams == 0 || self.beams > 100_000 {
            return bad("beams must be 1..100000");
        }
        if !(self.angle_increment.is_finite() && self.angle_increment != 0.0) {
            return bad("angle_increment must be finite and non-zero");
        }
        if (self.beams as f64 * self.angle_increment).abs() > std::f64::consts::TAU + 1e-9 {
            return bad("the beams span more than a full turn");
        }
        if !(self.range_min >= 0.0 && self.range_max > self.range_min && self.range_max.is_finite())
        {
            return bad("need 0 <= range_min < range_max < infinity");
        }
        if !(self.rate_hz > 0.0 && self.rate_hz <= 1000.0) {
            return bad("rate_hz must be in (0, 1000]");
        }
        for (v, n) in [
            (self.sigma_near, "sigma_near"),
            (self.sigma_relative, "sigma_relative"),
            (self.quantization, "quantization"),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return bad(&format!("{n} must be a non-negative number"));
            }
        }
        for (v, n) in [
            (self.weak_echo, "weak_echo"),
            (self.mixed_pixel, "mixed_pixel"),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(&format!("{n} must be a probability"));
            }
        }
        Ok(())
    }

    /// The beam geometry the mapper sees.
    pub fn geometry(&self) -> ScanGeometry {
        ScanGeometry {
            angle_min: self.angle_min,
            angle_increment: self.angle_increment,
            beams: self.beams,
            range_min: self.range_min,
            range_max: self.range_max,
            robot_from_sensor: Pose2::IDENTITY,
        }
    }

    /// Noise standard deviation at range `r` (m).
    pub fn sigma(&self, r: f64) -> f64 {
        if r <= 1.0 {
            self.sigma_near
        } else {
            self.sigma_relative * r
        }
    }

    /// Noise-free ranges (and incidences) from `world_from_sensor` at time `t`; `None` is
    /// no return.
    pub fn trace(
        &self,
        world: &World,
        pose: Pose2,
        t: f64,
        rng: &mut Rng,
        out: &mut Vec<Option<(f64, f64)>>,
    ) {
        out.clear();
        let o = pose.translation();
        for i in 0..self.beams {
            let a = pose.theta + self.angle_min + i as f64 * self.angle_increment;
            out.push(
                world
                    .cast(o, a, t, self.range_max, rng)
                    .map(|h| (h.range, h.incidence)),
            );
        }
    }

    /// Turns traced ranges into readings: noise, quantisation, weak echoes and mixed
    /// pixels. Error codes and no return are written as 0 (below `range_min`), as a URG
    /// reports them.
    pub fn measure(&self, traced: &[Option<(f64, f64)>], rng: &mut Rng, out: &mut Vec<f32>) {
        out.clear();
        for (i, t) in traced.iter().enumerate() {
            let Some((r, inc)) = *t else {
                out.push(0.0);
                continue;
            };
            // Weak echoes: far and grazing returns drop out more often.
            let q = r / self.range_max;
            let p_weak = self.weak_echo * q * q * (1.0 + 4.0 * (1.0 - inc));
            if rng.chance(p_weak.min(1.0)) {
                out.push(0.0);
                continue;
            }
            let mut range = r;
            // Mixed pixels: the beam straddles a depth edge.
            let neighbour = |j: Option<usize>| j.and_then(|j| traced.get(j)).copied().flatten();
            for (rn, _) in [neighbour(i.checked_sub(1)), neighbour(Some(i + 1))]
                .into_iter()
                .flatten()
            {
                if rn - r > 0.2 && rng.chance(self.mixed_pixel * 0.5) {
                    range = r + rng.uniform() * (rn - r);
                }
            }
            range += self.sigma(range) * rng.gaussian();
            if self.quantization > 0.0 {
                range = (range / self.quantization).round() * self.quantization;
            }
            if range < self.range_min || range >= self.range_max {
                out.push(0.0);
            } else {
                out.push(range as f32);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lislam_core::Point2;

    #[test]
    fn presets_are_valid_and_match_datasheets() {
        let u = SensorModel::urg_04lx();
        u.validate().unwrap();
        assert_eq!(u.beams, 682);
        assert!(((u.beams - 1) as f64 * u.angle_increment).to_degrees() > 239.0);
        let t = SensorModel::utm_30lx();
        t.validate().unwrap();
        assert!((((t.beams - 1) as f64 * t.angle_increment).to_degrees() - 270.0).abs() < 1e-9);
    }

    #[test]
    fn impossible_parameters_are_rejected() {
        let mut s = SensorModel::urg_04lx();
        s.range_max = 0.01;
        assert!(s.validate().is_err());
        let mut s = SensorModel::urg_04lx();
        s.angle_increment = 0.1;
        assert!(s.validate().is_err());
        let mut s = SensorModel::urg_04lx();
        s.rate_hz = 0.0;
        assert!(s.validate().is_err());
        let mut s = SensorModel::urg_04lx();
        s.mixed_pixel = 1.5;
        assert!(s.validate().is_err());
    }

    #[test]
    fn noise_statistics_follow_the_model() {
        let s = SensorModel {
            weak_echo: 0.0,
            mixed_pixel: 0.0,
            ..SensorModel::urg_04lx()
        };
        let mut rng = Rng::new(11);
        for (r, sigma) in [(0.5, 0.010), (3.0, 0.030)] {
            let traced = vec![Some((r, 1.0)); 20_000];
            let mut out = Vec::new();
            s.measure(&traced, &mut rng, &mut out);
            let n = out.len() as f64;
            let mean = out.iter().map(|v| f64::from(*v)).sum::<f64>() / n;
            let var = out
                .iter()
                .map(|v| (f64::from(*v) - mean).powi(2))
                .sum::<f64>()
                / n;
            assert!((mean - r).abs() < 0.001, "{r}: mean {mean}");
            assert!(
                (var.sqrt() - sigma).abs() < 0.1 * sigma,
                "{r}: sd {}",
                var.sqrt()
            );
            // Quantised to millimetres.
            assert!(out
                .iter()
                .all(|v| ((f64::from(*v) * 1000.0).round() - f64::from(*v) * 1000.0).abs() < 1e-3));
        }
    }

    #[test]
    fn weak_echoes_and_mixed_pixels() {
        let s = SensorModel::urg_04lx();
        let mut rng = Rng::new(5);
        // Far grazing returns drop out more than near head-on ones.
        let far = vec![Some((5.5, 0.1)); 10_000];
        let near = vec![Some((1.0, 1.0)); 10_000];
        let mut out = Vec::new();
        s.measure(&far, &mut rng, &mut out);
        let far_drop = out.iter().filter(|v| **v == 0.0).count();
        s.measure(&near, &mut rng, &mut out);
        let near_drop = out.iter().filter(|v| **v == 0.0).count();
        assert!(far_drop > 5 * near_drop.max(1), "{far_drop} vs {near_drop}");
        // An edge from 1 m to 3 m: some readings fall between.
        let mut edge = vec![Some((1.0, 1.0)); 1];
        edge.push(Some((3.0, 1.0)));
        let mut between = 0;
        for _ in 0..1000 {
            s.measure(&edge, &mut rng, &mut out);
            if out[0] > 1.1 && out[0] < 2.9 {
                between += 1;
            }
        }
        assert!(between > 100 && between < 400, "{between}");
    }

    #[test]
    fn traces_a_room() {
        let mut w = World::new("w");
        w.box_(-3.0, -1.75, 3.0, 1.75);
        let s = SensorModel::urg_04lx();
        let mut rng = Rng::new(1);
        let mut t = Vec::new();
        s.trace(&w, Pose2::IDENTITY, 0.0, &mut rng, &mut t);
        let front = t[384 - 44].unwrap().0;
        assert!((front - 3.0).abs() < 1e-9);
        let _ = Point2::new(0.0, 0.0);
    }
}
