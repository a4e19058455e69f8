//! BreezySLAM / CoreSLAM `.dat` logs: one scan per line of whitespace-separated numbers.
//!
//! Tokens: `[0]` timestamp (us), `[1]` a counter, `[2]` `[3]` cumulative left/right wheel
//! encoder ticks, `[4..24]` other robot fields, then one range per beam in millimetres
//! (0 = no return), then a trailing token. Wheel ticks become odometry with the
//! differential-drive model of [`WheelOdometry`] (the defaults are the Mines rover that
//! recorded BreezySLAM's logs).

use super::LogRecord;
use crate::error::Warnings;
use lislam_core::{LaserScan, Pose2, ScanGeometry, Stamp};
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// The robot model that turns wheel ticks into motion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WheelOdometry {
    /// Wheel radius (m). Default 0.077.
    pub wheel_radius: f64,
    /// Half the distance between the wheels (m). Default 0.165.
    pub half_axle: f64,
    /// Encoder ticks per wheel revolution. Default 2000.
    pub ticks_per_revolution: f64,
}

impl Default for WheelOdometry {
    fn default() -> Self {
        Self {
            wheel_radius: 0.077,
            half_axle: 0.165,
            ticks_per_revolution: 2000.0,
        }
    }
}

/// Options of the `.dat` reader.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DatOptions {
    /// Number of leading non-range tokens. Default 24.
    pub header_tokens: usize,
    /// Beams per scan; default 682 (a URG-04LX's steps 44..725).
    pub beams: usize,
    /// Angle of the first beam (deg). Default -119.53: step 44 of a URG-04LX whose
    /// front step is 384, at 360/1024 deg per step.
    pub angle_min_deg: f64,
    /// Angle between beams (deg). Default 360/1024.
    pub angle_increment_deg: f64,
    /// Readings below this are error codes (m). Default 0.02.
    pub range_min: f64,
    /// Readings at or beyond this are not returns (m). Default 5.6.
    pub range_max: f64,
    /// Sensor position ahead of the wheel axle (m). Default 0.145.
    pub sensor_offset_x: f64,
    /// The robot model for the wheel ticks.
    pub wheels: WheelOdometry,
}

impl Default for DatOptions {
    fn default() -> Self {
        let step = 360.0 / 1024.0;
        Self {
            header_tokens: 24,
            beams: 682,
            angle_min_deg: (44.0 - 384.0) * step,
            angle_increment_deg: step,
            range_min: 0.02,
            range_max: 5.6,
            sensor_offset_x: 0.145,
            wheels: WheelOdometry::default(),
        }
    }
}

/// Parses `.dat` lines, integrating wheel odometry.
#[derive(Debug, Clone)]
pub struct DatParser {
    options: DatOptions,
    geometry: ScanGeometry,
    ticks: Option<(f64, f64)>,
    odometry: Pose2,
}

impl DatParser {
    /// A parser with the given options.
    pub fn new(options: DatOptions) -> Self {
        let geometry = ScanGeometry {
            angle_min: options.angle_min_deg.to_radians(),
            angle_increment: options.angle_increment_deg.to_radians(),
            beams: options.beams,
            range_min: options.range_min,
            range_max: options.range_max,
            robot_from_sensor: Pose2::new(options.sensor_offset_x, 0.0, 0.0),
        };
        Self {
            options,
            geometry,
            ticks: None,
            odometry: Pose2::IDENTITY,
        }
    }

    /// Parses one line; `Ok(None)` for a blank line, `Err` for a malformed one.
    pub fn parse_line(
        &mut self,
        line: &str,
        lineno: usize,
        warnings: &mut Warnings,
    ) -> Result<Option<LogRecord>, String> {
        let toks: Vec<&str> = line.split_ascii_whitespace().collect();
        if toks.is_empty() {
            return Ok(None);
        }
        let o = &self.options;
        let need = o.header_tokens + o.beams;
        if toks.len() < need {
            return Err(format!(
                "truncated: {} tokens, expected {} header fields + {} ranges",
                toks.len(),
                o.header_tokens,
                o.beams
            ));
        }
        if toks.len() > need + 1 {
            return Err(format!(
                "{} tokens, expected {} ({} header fields + {} ranges + 1 trailing): \
                 a different beam count?",
                toks.len(),
                need + 1,
                o.header_tokens,
                o.beams
            ));
        }
        let us: i64 = toks[0].parse().map_err(|_| {
            format!(
                "timestamp: expected integer microseconds, found {:?}",
                toks[0]
            )
        })?;
        let tick = |i: usize| -> Result<f64, String> {
            let t = toks.get(i).copied().unwrap_or("");
            t.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("wheel ticks: expected a number, found {t:?}"))
        };
        let (left, right) = (tick(2)?, tick(3)?);
        let mut ranges = Vec::with_capacity(o.beams);
        let mut bad = 0;
        for (i, t) in toks.iter().skip(o.header_tokens).take(o.beams).enumerate() {
            let mm = parse_number(t)
                .ok_or_else(|| format!("range {i}: expected millimetres, found {t:?}"))?;
            if !mm.is_finite() || mm < 0.0 {
                bad += 1;
            }
            ranges.push((mm * 1e-3) as f32);
        }
        if bad > 0 {
            warnings.push(
                lineno,
                format!("{bad} NaN/inf/negative readings treated as invalid"),
            );
        }
        self.integrate(left, right);
        Ok(Some(LogRecord {
            scan: LaserScan {
                stamp: Stamp::from_micros(us),
                geometry: self.geometry,
                ranges,
                odometry: Some(self.odometry),
            },
            reference: None,
            line: lineno,
        }))
    }

    /// Differential drive: the mean wheel travel moves the robot along its heading at the
    /// middle of the turn.
    fn integrate(&mut self, left: f64, right: f64) {
        let Some((l0, r0)) = self.ticks.replace((left, right)) else {
            return;
        };
        let w = &self.options.wheels;
        let k = TAU / w.ticks_per_revolution * w.wheel_radius;
        let dl = (left - l0) * k;
        let dr = (right - r0) * k;
        let d = 0.5 * (dl + dr);
        let dth = (dr - dl) / (2.0 * w.half_axle);
        self.odometry =
            self.odometry * Pose2::new(d * (0.5 * dth).cos(), d * (0.5 * dth).sin(), dth);
    }
}

/// A token as a number: a run of up to 15 digits (the mines' ranges in millimetres)
/// read directly, which is exact (below 2^53) and the same value `str::parse::<f64>`
/// gives, in a tenth of the time; anything else (a sign, a point, an exponent, "nan")
/// by `str::parse`. Reading exp1 took 136 M instructions, mostly parsing, 1.3 % of
/// a run with loop closure (10.73 -> 10.69 G with this).
fn parse_number(t: &str) -> Option<f64> {
    let b = t.as_bytes();
    if (1..=15).contains(&b.len()) && b.iter().all(u8::is_ascii_digit) {
        let n = b.iter().fold(0u64, |n, d| n * 10 + u64::from(d - b'0'));
        return Some(n as f64);
    }
    t.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(us: i64, left: i64, right: i64, mm: u32) -> String {
        let mut t = vec![
            us.to_string(),
            "0".into(),
            left.to_string(),
            right.to_string(),
        ];
        t.extend((4..24).map(|_| "0".to_string()));
        t.extend((0..682).map(|i| {
            if i % 2 == 0 {
                mm.to_string()
            } else {
                "0".into()
            }
        }));
        t.push("0".into());
        t.join(" ")
    }

    proptest::proptest! {
        /// The digits' fast path gives what `str::parse` gives, and the rest goes to it.
        #[test]
        fn a_number_parses_as_str_parse_does(n in 0u64..1_000_000_000_000_000, zeros in 0usize..3) {
            let t = format!("{}{n}", "0".repeat(zeros));
            proptest::prop_assert_eq!(parse_number(&t), t.parse::<f64>().ok());
        }

        #[test]
        fn any_token_parses_as_str_parse_does(t in "[-+0-9.eE]{0,18}|nan|inf") {
            let ours = parse_number(&t).map(f64::to_bits);
            proptest::prop_assert_eq!(ours, t.parse::<f64>().ok().map(f64::to_bits));
        }
    }

    #[test]
    fn parses_ranges_and_stamp() {
        let mut p = DatParser::new(DatOptions::default());
        let mut w = Warnings::default();
        let r = p
            .parse_line(&line(212387282, 0, 0, 2229), 1, &mut w)
            .unwrap()
            .unwrap();
        assert_eq!(r.scan.stamp.to_string(), "212.387282");
        assert_eq!(r.scan.ranges.len(), 682);
        assert!((r.scan.ranges[0] - 2.229).abs() < 1e-6);
        assert_eq!(r.scan.valid_count(), 341);
        let g = r.scan.geometry;
        assert!((g.angle_min.to_degrees() + 119.53).abs() < 0.01);
        assert!((g.angle_max().to_degrees() - 119.88).abs() < 0.01);
    }

    #[test]
    fn wheel_ticks_become_odometry() {
        let mut p = DatParser::new(DatOptions::default());
        let mut w = Warnings::default();
        p.parse_line(&line(0, 1000, 1000, 1000), 1, &mut w).unwrap();
        // Both wheels one revolution: straight ahead by 2 pi r.
        let r = p
            .parse_line(&line(1, 3000, 3000, 1000), 2, &mut w)
            .unwrap()
            .unwrap();
        let o = r.scan.odometry.unwrap();
        assert!((o.x - TAU * 0.077).abs() < 1e-9 && o.y.abs() < 1e-12 && o.theta == 0.0);
        // Right wheel forward, left back, a quarter turn of the wheels: turn in place
        // left by r/half_axle * pi/2.
        let r = p
            .parse_line(&line(2, 2500, 3500, 1000), 3, &mut w)
            .unwrap()
            .unwrap();
        let o2 = r.scan.odometry.unwrap();
        assert!((o2.theta - 0.077 / 0.165 * std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        assert!((o2.x - o.x).abs() < 1e-9);
    }

    #[test]
    fn malformed_lines_are_errors() {
        let mut p = DatParser::new(DatOptions::default());
        let mut w = Warnings::default();
        let good = line(0, 0, 0, 1000);
        let truncated: String = good.split(' ').take(300).collect::<Vec<_>>().join(" ");
        assert!(p
            .parse_line(&truncated, 1, &mut w)
            .unwrap_err()
            .contains("truncated"));
        let longer = format!("{good} 5 6");
        assert!(p
            .parse_line(&longer, 1, &mut w)
            .unwrap_err()
            .contains("beam count"));
        let bad = good.replacen("1000", "x1", 1);
        assert!(p
            .parse_line(&bad, 1, &mut w)
            .unwrap_err()
            .contains("range 0"));
        let bad_stamp = good.replacen('0', "t", 1);
        assert!(p
            .parse_line(&bad_stamp, 1, &mut w)
            .unwrap_err()
            .contains("timestamp"));
        assert!(p.parse_line("   ", 1, &mut w).unwrap().is_none());
    }
}
