//! Rigid motions of the plane, SE(2).
//!
//! Names follow the `a_from_b` convention: `world_from_robot` maps a point given in the
//! robot's frame to the world frame, and `world_from_robot * robot_from_sensor` is
//! `world_from_sensor`.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::ops::Mul;

/// Wraps an angle to the interval (-pi, pi].
pub fn normalize_angle(a: f64) -> f64 {
    if a > -PI && a <= PI {
        return a;
    }
    let mut r = a.rem_euclid(2.0 * PI);
    if r > PI {
        r -= 2.0 * PI;
    }
    r
}

/// A 2D point or vector in metres.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Point2 {
    /// x coordinate (m).
    pub x: f64,
    /// y coordinate (m).
    pub y: f64,
}

impl Point2 {
    /// A point from its coordinates.
    pub const fn new(x: f64, y: f64) -> Self {
        Self { x, y }
    }

    /// Euclidean length of the vector.
    pub fn norm(self) -> f64 {
        self.x.hypot(self.y)
    }

    /// Distance between two points.
    pub fn distance(self, other: Point2) -> f64 {
        (self.x - other.x).hypot(self.y - other.y)
    }
}

/// A rigid motion of the plane: rotation by `theta` followed by translation by (`x`, `y`).
///
/// `theta` is kept in (-pi, pi] by every constructor and operation.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose2 {
    /// Translation x (m).
    pub x: f64,
    /// Translation y (m).
    pub y: f64,
    /// Rotation (rad), in (-pi, pi].
    pub theta: f64,
}

impl Pose2 {
    /// The identity motion.
    pub const IDENTITY: Pose2 = Pose2 {
        x: 0.0,
        y: 0.0,
        theta: 0.0,
    };

    /// A pose from translation and heading; the heading is wrapped to (-pi, pi].
    pub fn new(x: f64, y: f64, theta: f64) -> Self {
        Self {
            x,
            y,
            theta: normalize_angle(theta),
        }
    }

    /// The translation part as a point.
    pub fn translation(self) -> Point2 {
        Point2::new(self.x, self.y)
    }

    /// Applies the motion to a point: `self * p`.
    #[inline]
    pub fn transform(self, p: Point2) -> Point2 {
        self.transformer()(p)
    }

    /// [`Self::transform`] as a function, the heading's sine and cosine taken once,
    /// for the many points of a scan where the compiler cannot hoist them itself (in a
    /// filter's closure, say). The same values as [`Self::transform`].
    #[inline]
    pub fn transformer(self) -> impl Fn(Point2) -> Point2 + Copy {
        let (s, c) = self.theta.sin_cos();
        move |p| Point2::new(c * p.x - s * p.y + self.x, s * p.x + c * p.y + self.y)
    }

    /// The inverse motion, so that `p.inverse() * p` is the identity.
    pub fn inverse(self) -> Pose2 {
        let (s, c) = self.theta.sin_cos();
        Pose2::new(
            -(c * self.x + s * self.y),
            s * self.x - c * self.y,
            -self.theta,
        )
    }

    /// Composition `self * other` (apply `other` first, then `self`).
    pub fn compose(self, other: Pose2) -> Pose2 {
        let t = self.transform(other.translation());
        Pose2::new(t.x, t.y, self.theta + other.theta)
    }

    /// The motion from `self` to `other` expressed in `self`'s frame: `self^-1 * other`.
    pub fn between(self, other: Pose2) -> Pose2 {
        self.inverse().compose(other)
    }

    /// Exponential map from the Lie algebra: tangent `(vx, vy, w)` to a pose.
    ///
    /// Moving along the tangent for unit time with constant body velocity traces an arc;
    /// this is that arc's end pose.
    pub fn exp(tangent: [f64; 3]) -> Pose2 {
        let [vx, vy, w] = tangent;
        let (a, b) = v_coefficients(w);
        // V = [[a, -b], [b, a]]
        Pose2::new(a * vx - b * vy, b * vx + a * vy, w)
    }

    /// Logarithm map: the tangent `(vx, vy, w)` with `Pose2::exp(p.log()) == p`.
    pub fn log(self) -> [f64; 3] {
        let w = self.theta;
        let (a, b) = v_coefficients(w);
        // V^-1 = 1/(a^2+b^2) [[a, b], [-b, a]]
        let d = a * a + b * b;
        [
            (a * self.x + b * self.y) / d,
            (-b * self.x + a * self.y) / d,
            w,
        ]
    }

    /// True when all three fields are finite.
    pub fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.theta.is_finite()
    }

    /// Quaternion (qx, qy, qz, qw) of the rotation about z, for TUM-style output.
    pub fn quaternion(self) -> [f64; 4] {
        let (s, c) = (0.5 * self.theta).sin_cos();
        [0.0, 0.0, s, c]
    }
}

/// Coefficients a = sin(w)/w, b = (1 - cos(w))/w of the SE(2) left Jacobian V, with
/// Taylor series near zero to stay accurate.
fn v_coefficients(w: f64) -> (f64, f64) {
    if w.abs() < 1e-6 {
        let w2 = w * w;
        (1.0 - w2 / 6.0, 0.5 * w - w * w2 / 24.0)
    } else {
        (w.sin() / w, (1.0 - w.cos()) / w)
    }
}

impl Mul for Pose2 {
    type Output = Pose2;
    fn mul(self, rhs: Pose2) -> Pose2 {
        self.compose(rhs)
    }
}

impl Mul<Point2> for Pose2 {
    type Output = Point2;
    fn mul(self, rhs: Point2) -> Point2 {
        self.transform(rhs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn close(a: Pose2, b: Pose2, tol: f64) -> bool {
        (a.x - b.x).abs() < tol
            && (a.y - b.y).abs() < tol
            && normalize_angle(a.theta - b.theta).abs() < tol
    }

    fn pose() -> impl Strategy<Value = Pose2> {
        (-100.0..100.0f64, -100.0..100.0f64, -10.0..10.0f64)
            .prop_map(|(x, y, t)| Pose2::new(x, y, t))
    }

    #[test]
    fn normalize_examples() {
        assert!((normalize_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((normalize_angle(-PI) - PI).abs() < 1e-12);
        assert!((normalize_angle(-3.0 * PI / 2.0) - PI / 2.0).abs() < 1e-12);
        assert_eq!(normalize_angle(0.5), 0.5);
    }

    #[test]
    fn compose_known_values() {
        let a = Pose2::new(1.0, 0.0, PI / 2.0);
        let b = Pose2::new(1.0, 0.0, 0.0);
        let c = a * b;
        assert!(close(c, Pose2::new(1.0, 1.0, PI / 2.0), 1e-12));
    }

    #[test]
    fn exp_of_pure_rotation_and_small_angles() {
        let p = Pose2::exp([0.0, 0.0, 0.3]);
        assert!(close(p, Pose2::new(0.0, 0.0, 0.3), 1e-12));
        let q = Pose2::exp([1.0, 0.0, 1e-9]);
        assert!(close(q, Pose2::new(1.0, 0.0, 0.0), 1e-8));
        // A quarter circle of radius 1: vx = pi/2, w = pi/2 ends at (1, 1).
        let r = Pose2::exp([PI / 2.0, 0.0, PI / 2.0]);
        assert!(close(r, Pose2::new(1.0, 1.0, PI / 2.0), 1e-12));
    }

    proptest! {
        #[test]
        fn inverse_times_self_is_identity(p in pose()) {
            prop_assert!(close(p.inverse() * p, Pose2::IDENTITY, 1e-9));
            prop_assert!(close(p * p.inverse(), Pose2::IDENTITY, 1e-9));
        }

        #[test]
        fn compose_is_associative(a in pose(), b in pose(), c in pose()) {
            prop_assert!(close((a * b) * c, a * (b * c), 1e-7));
        }

        #[test]
        fn transform_agrees_with_compose(a in pose(), b in pose(), x in -50.0..50.0f64, y in -50.0..50.0f64) {
            let p = Point2::new(x, y);
            let lhs = (a * b) * p;
            let rhs = a * (b * p);
            prop_assert!(lhs.distance(rhs) < 1e-8);
        }

        #[test]
        fn exp_log_round_trip(p in pose()) {
            let back = Pose2::exp(p.log());
            prop_assert!(close(back, p, 1e-7), "{:?} vs {:?}", back, p);
        }

        #[test]
        fn log_exp_round_trip(vx in -5.0..5.0f64, vy in -5.0..5.0f64, w in -3.1..3.1f64) {
            let t = Pose2::exp([vx, vy, w]).log();
            prop_assert!((t[0] - vx).abs() < 1e-8 && (t[1] - vy).abs() < 1e-8 && (t[2] - w).abs() < 1e-12);
        }

        #[test]
        fn between_recovers_other(a in pose(), b in pose()) {
            prop_assert!(close(a * a.between(b), b, 1e-8));
        }

        #[test]
        fn negative_angle_log_sign(t in -3.1..-0.01f64, x in -3.0..3.0f64) {
            // The log of a pose with a negative angle keeps the sign of the angle.
            let p = Pose2::new(x, 0.5, t);
            prop_assert!(p.log()[2] < 0.0);
        }
    }
}
