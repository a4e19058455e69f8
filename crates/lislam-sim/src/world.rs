//! Simulated worlds: solid walls and objects (segments, circles), leaves that sway in the
//! wind and let some beams through, or an occupancy raster read from a ROS map_server map.

use crate::rng::Rng;
use lislam_core::Point2;

/// A leaf: a short segment around `base` that sways along `sway_dir` with the wind.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leaf {
    /// Rest position of the leaf's centre.
    pub base: Point2,
    /// Half the leaf's length (m).
    pub half_length: f64,
    /// Orientation of the leaf (rad).
    pub angle: f64,
    /// Direction of the sway (rad).
    pub sway_dir: f64,
    /// Phase of the sway (rad).
    pub phase: f64,
    /// Angular frequency of the sway (rad/s).
    pub omega: f64,
}

/// Leaves `range` of [`World::leaves`] lie within `radius` of `center` (sway included):
/// a beam that misses the circle misses them all.
#[derive(Debug, Clone, PartialEq)]
pub struct LeafGroup {
    /// Centre of the bounding circle.
    pub center: Point2,
    /// Radius of the bounding circle (m).
    pub radius: f64,
    /// Indices into [`World::leaves`].
    pub range: std::ops::Range<usize>,
}

/// A static shape.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// A wall or a box side from `a` to `b`.
    Segment {
        /// One end.
        a: Point2,
        /// The other end.
        b: Point2,
    },
    /// A trunk, a table leg, a pillar.
    Circle {
        /// Centre.
        center: Point2,
        /// Radius (m).
        radius: f64,
    },
}

/// An occupancy raster world (from a map_server map): occupied cells are solid squares.
#[derive(Debug, Clone, PartialEq)]
pub struct RasterWorld {
    /// Cells per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Cell size (m).
    pub resolution: f64,
    /// World position of the lower-left corner of cell (0, 0) (row 0 is the bottom).
    pub origin: Point2,
    /// Row-major from the bottom row: true where occupied.
    pub occupied: Vec<bool>,
}

impl RasterWorld {
    fn cell(&self, p: Point2) -> Option<(usize, usize)> {
        let x = ((p.x - self.origin.x) / self.resolution).floor();
        let y = ((p.y - self.origin.y) / self.resolution).floor();
        if x < 0.0 || y < 0.0 || x >= self.width as f64 || y >= self.height as f64 {
            return None;
        }
        Some((x as usize, y as usize))
    }

    fn is_occupied(&self, x: i64, y: i64) -> bool {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            return false;
        }
        self.occupied
            .get(y as usize * self.width + x as usize)
            .copied()
            .unwrap_or(false)
    }

    /// First occupied cell along the ray, by grid traversal; returns the distance.
    fn cast(&self, o: Point2, dir: Point2, max_range: f64) -> Option<f64> {
        let res = self.resolution;
        let gx = (o.x - self.origin.x) / res;
        let gy = (o.y - self.origin.y) / res;
        let (mut cx, mut cy) = (gx.floor() as i64, gy.floor() as i64);
        let sx: i64 = if dir.x > 0.0 { 1 } else { -1 };
        let sy: i64 = if dir.y > 0.0 { 1 } else { -1 };
        let nx = if dir.x > 0.0 {
            cx as f64 + 1.0 - gx
        } else {
            gx - cx as f64
        };
        let ny = if dir.y > 0.0 {
            cy as f64 + 1.0 - gy
        } else {
            gy - cy as f64
        };
        let tdx = if dir.x != 0.0 {
            1.0 / dir.x.abs()
        } else {
            f64::INFINITY
        };
        let tdy = if dir.y != 0.0 {
            1.0 / dir.y.abs()
        } else {
            f64::INFINITY
        };
        // 0 * inf would be NaN for axis-parallel rays.
        let mut tx = if dir.x != 0.0 {
            nx * tdx
        } else {
            f64::INFINITY
        };
        let mut ty = if dir.y != 0.0 {
            ny * tdy
        } else {
            f64::INFINITY
        };
        let max_t = max_range / res;
        let mut t = 0.0;
        while t <= max_t {
            if self.is_occupied(cx, cy) {
                return Some(t * res);
            }
            if tx < ty {
                t = tx;
                tx += tdx;
                cx += sx;
            } else {
                t = ty;
                ty += tdy;
                cy += sy;
            }
        }
        None
    }
}

/// What a beam hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Distance (m).
    pub range: f64,
    /// |cos| of the angle between the beam and the surface normal (1 = head-on).
    pub incidence: f64,
    /// Whether a leaf (moving foliage) was hit rather than a solid surface.
    pub leaf: bool,
}

/// A world to simulate.
#[derive(Debug, Clone, PartialEq)]
pub struct World {
    /// Name (for reports).
    pub name: String,
    /// Static shapes.
    pub shapes: Vec<Shape>,
    /// Foliage.
    pub leaves: Vec<Leaf>,
    /// Bounding circles of groups of leaves (optional; speeds up ray casting).
    pub leaf_groups: Vec<LeafGroup>,
    /// Wind speed (m/s): leaves sway by about 2 cm per m/s.
    pub wind: f64,
    /// Probability that a beam passes through a leaf it meets.
    pub leaf_transmission: f64,
    /// A raster world, if the world came from a map.
    pub raster: Option<RasterWorld>,
}

fn ray_segment(o: Point2, d: Point2, a: Point2, b: Point2) -> Option<(f64, f64)> {
    let e = Point2::new(b.x - a.x, b.y - a.y);
    let den = d.x * e.y - d.y * e.x;
    if den.abs() < 1e-12 {
        return None;
    }
    let w = Point2::new(a.x - o.x, a.y - o.y);
    let t = (w.x * e.y - w.y * e.x) / den;
    let u = (w.x * d.y - w.y * d.x) / den;
    if t > 1e-9 && (0.0..=1.0).contains(&u) {
        let len = e.norm().max(1e-12);
        // Normal of the segment is (-e.y, e.x)/len; incidence is |d . n|.
        let inc = ((-e.y * d.x + e.x * d.y) / len).abs();
        Some((t, inc))
    } else {
        None
    }
}

fn ray_circle(o: Point2, d: Point2, c: Point2, r: f64) -> Option<(f64, f64)> {
    let (cx, cy) = (c.x - o.x, c.y - o.y);
    let b = cx * d.x + cy * d.y;
    let disc = b * b - (cx * cx + cy * cy - r * r);
    if disc < 0.0 {
        return None;
    }
    let t = b - disc.sqrt();
    if t <= 1e-9 {
        return None;
    }
    let p = Point2::new(o.x + t * d.x - c.x, o.y + t * d.y - c.y);
    let inc = ((p.x * d.x + p.y * d.y) / r).abs();
    Some((t, inc))
}

fn point_segment_distance(p: Point2, a: Point2, b: Point2) -> f64 {
    let (ex, ey) = (b.x - a.x, b.y - a.y);
    let l2 = ex * ex + ey * ey;
    let t = if l2 > 0.0 {
        (((p.x - a.x) * ex + (p.y - a.y) * ey) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    p.distance(Point2::new(a.x + t * ex, a.y + t * ey))
}

impl World {
    /// An empty world.
    pub fn new(name: &str) -> Self {
        Self {
            name: name.to_string(),
            shapes: Vec::new(),
            leaves: Vec::new(),
            leaf_groups: Vec::new(),
            wind: 0.0,
            leaf_transmission: 0.0,
            raster: None,
        }
    }

    /// Adds a wall.
    pub fn wall(&mut self, ax: f64, ay: f64, bx: f64, by: f64) {
        self.shapes.push(Shape::Segment {
            a: Point2::new(ax, ay),
            b: Point2::new(bx, by),
        });
    }

    /// Adds an axis-aligned box (its four sides).
    pub fn box_(&mut self, x0: f64, y0: f64, x1: f64, y1: f64) {
        self.wall(x0, y0, x1, y0);
        self.wall(x1, y0, x1, y1);
        self.wall(x1, y1, x0, y1);
        self.wall(x0, y1, x0, y0);
    }

    /// Adds a circle.
    pub fn circle(&mut self, x: f64, y: f64, r: f64) {
        self.shapes.push(Shape::Circle {
            center: Point2::new(x, y),
            radius: r,
        });
    }

    fn leaf_segment(&self, l: &Leaf, t: f64) -> (Point2, Point2) {
        let sway = 0.02 * self.wind * (l.omega * t + l.phase).sin();
        let c = Point2::new(
            l.base.x + sway * l.sway_dir.cos(),
            l.base.y + sway * l.sway_dir.sin(),
        );
        let (s, co) = l.angle.sin_cos();
        (
            Point2::new(c.x - l.half_length * co, c.y - l.half_length * s),
            Point2::new(c.x + l.half_length * co, c.y + l.half_length * s),
        )
    }

    /// The first surface along the beam from `origin` in direction `angle`, at time `t`
    /// (for the wind), or `None` within `max_range`. Leaves let the beam through with
    /// probability `leaf_transmission`.
    pub fn cast(
        &self,
        origin: Point2,
        angle: f64,
        t: f64,
        max_range: f64,
        rng: &mut Rng,
    ) -> Option<Hit> {
        let d = Point2::new(angle.cos(), angle.sin());
        let mut best: Option<Hit> = None;
        let mut consider = |range: f64, incidence: f64, leaf: bool| {
            if range <= max_range && best.is_none_or(|b| range < b.range) {
                best = Some(Hit {
                    range,
                    incidence,
                    leaf,
                });
            }
        };
        for s in &self.shapes {
            let hit = match *s {
                Shape::Segment { a, b } => ray_segment(origin, d, a, b),
                Shape::Circle { center, radius } => ray_circle(origin, d, center, radius),
            };
            if let Some((t, inc)) = hit {
                consider(t, inc, false);
            }
        }
        if let Some(r) = &self.raster {
            if let Some(t) = r.cast(origin, d, max_range) {
                consider(t, 1.0, false);
            }
        }
        if !self.leaves.is_empty() {
            // Leaves in front of the solid hit, nearest first; each may let the beam by.
            let solid = best.map_or(max_range, |b| b.range);
            let mut leaf_hits: Vec<(f64, f64)> = Vec::new();
            let mut test = |l: &Leaf| {
                let (a, b) = self.leaf_segment(l, t);
                if let Some((tt, inc)) = ray_segment(origin, d, a, b) {
                    if tt < solid {
                        leaf_hits.push((tt, inc));
                    }
                }
            };
            if self.leaf_groups.is_empty() {
                self.leaves.iter().for_each(&mut test);
            } else {
                for g in &self.leaf_groups {
                    let (cx, cy) = (g.center.x - origin.x, g.center.y - origin.y);
                    let along = cx * d.x + cy * d.y;
                    let across = (cx * d.y - cy * d.x).abs();
                    let inside = cx * cx + cy * cy <= g.radius * g.radius;
                    if across <= g.radius && (along >= 0.0 || inside) {
                        self.leaves
                            .get(g.range.clone())
                            .unwrap_or(&[])
                            .iter()
                            .for_each(&mut test);
                    }
                }
            }
            leaf_hits.sort_by(|x, y| x.0.total_cmp(&y.0));
            for (tt, inc) in leaf_hits {
                if !rng.chance(self.leaf_transmission) {
                    return Some(Hit {
                        range: tt,
                        incidence: inc,
                        leaf: true,
                    });
                }
            }
        }
        best
    }

    /// Distance from `p` to the nearest static surface (leaves at rest count).
    pub fn distance_to_surface(&self, p: Point2) -> f64 {
        let mut d = f64::INFINITY;
        for s in &self.shapes {
            let e = match *s {
                Shape::Segment { a, b } => point_segment_distance(p, a, b),
                Shape::Circle { center, radius } => (p.distance(center) - radius).abs(),
            };
            d = d.min(e);
        }
        for l in &self.leaves {
            let (a, b) = self.leaf_segment(l, 0.0);
            d = d.min(point_segment_distance(p, a, b));
        }
        if let Some(r) = &self.raster {
            // Search the raster around p for the nearest occupied cell.
            if let Some((cx, cy)) = r.cell(p) {
                let reach = 10i64;
                for dy in -reach..=reach {
                    for dx in -reach..=reach {
                        let (x, y) = (cx as i64 + dx, cy as i64 + dy);
                        if r.is_occupied(x, y) {
                            let c = Point2::new(
                                r.origin.x + (x as f64 + 0.5) * r.resolution,
                                r.origin.y + (y as f64 + 0.5) * r.resolution,
                            );
                            d = d.min((p.distance(c) - 0.5 * r.resolution).max(0.0));
                        }
                    }
                }
            }
        }
        d
    }

    /// Points along the static surfaces every `spacing` metres, with the surface normal
    /// there (for measuring wall thickness across walls).
    pub fn surface_samples(&self, spacing: f64) -> Vec<(Point2, Point2)> {
        let mut out = Vec::new();
        for s in &self.shapes {
            match *s {
                Shape::Segment { a, b } => {
                    let len = a.distance(b);
                    let n = (len / spacing).floor().max(1.0) as usize;
                    let normal =
                        Point2::new(-(b.y - a.y) / len.max(1e-12), (b.x - a.x) / len.max(1e-12));
                    for i in 0..n {
                        let t = (i as f64 + 0.5) / n as f64;
                        out.push((
                            Point2::new(a.x + t * (b.x - a.x), a.y + t * (b.y - a.y)),
                            normal,
                        ));
                    }
                }
                Shape::Circle { center, radius } => {
                    let n = ((std::f64::consts::TAU * radius) / spacing).ceil().max(4.0) as usize;
                    for i in 0..n {
                        let a = std::f64::consts::TAU * i as f64 / n as f64;
                        let normal = Point2::new(a.cos(), a.sin());
                        out.push((
                            Point2::new(center.x + radius * normal.x, center.y + radius * normal.y),
                            normal,
                        ));
                    }
                }
            }
        }
        if let Some(r) = &self.raster {
            // Boundary cells of the raster, with the normal from the occupancy gradient.
            for y in 0..r.height as i64 {
                for x in 0..r.width as i64 {
                    if !r.is_occupied(x, y) {
                        continue;
                    }
                    let gx = f64::from(u8::from(r.is_occupied(x - 1, y)))
                        - f64::from(u8::from(r.is_occupied(x + 1, y)));
                    let gy = f64::from(u8::from(r.is_occupied(x, y - 1)))
                        - f64::from(u8::from(r.is_occupied(x, y + 1)));
                    let g = gx.hypot(gy);
                    if g > 0.0 {
                        let c = Point2::new(
                            r.origin.x + (x as f64 + 0.5) * r.resolution,
                            r.origin.y + (y as f64 + 0.5) * r.resolution,
                        );
                        out.push((c, Point2::new(gx / g, gy / g)));
                    }
                }
            }
        }
        out
    }

    /// Pose of the sensor is inside the world's free space: not within `clearance` of a
    /// surface. Used to reject motion scripts that walk through walls.
    pub fn is_free(&self, p: Point2, clearance: f64) -> bool {
        self.distance_to_surface(p) > clearance
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn box_room() -> World {
        let mut w = World::new("box");
        w.box_(-3.0, -1.75, 3.0, 1.75);
        w
    }

    #[test]
    fn exact_ranges_in_a_box_room() {
        let w = box_room();
        let mut rng = Rng::new(1);
        let o = Point2::new(0.0, 0.0);
        let r = |a: f64, rng: &mut Rng| w.cast(o, a, 0.0, 10.0, rng).map(|h| h.range);
        assert!((r(0.0, &mut rng).unwrap() - 3.0).abs() < 1e-12);
        assert!((r(std::f64::consts::FRAC_PI_2, &mut rng).unwrap() - 1.75).abs() < 1e-12);
        assert!((r(std::f64::consts::PI, &mut rng).unwrap() - 3.0).abs() < 1e-12);
        // Towards the corner at (3, 1.75).
        let a = 1.75f64.atan2(3.0);
        assert!((r(a, &mut rng).unwrap() - 3.0f64.hypot(1.75)).abs() < 1e-9);
        // At 30 degrees the right wall is hit at 3 / cos(30).
        let a = 30f64.to_radians();
        assert!((r(a, &mut rng).unwrap() - 3.0 / a.cos()).abs() < 1e-9);
        // Out of range.
        let short = w.cast(o, 0.0, 0.0, 2.0, &mut rng);
        assert!(short.is_none());
    }

    #[test]
    fn circles_and_incidence() {
        let mut w = World::new("c");
        w.circle(2.0, 0.0, 0.5);
        let mut rng = Rng::new(1);
        let h = w
            .cast(Point2::new(0.0, 0.0), 0.0, 0.0, 10.0, &mut rng)
            .unwrap();
        assert!((h.range - 1.5).abs() < 1e-12 && (h.incidence - 1.0).abs() < 1e-9);
        assert!((w.distance_to_surface(Point2::new(0.0, 0.0)) - 1.5).abs() < 1e-12);
    }

    #[test]
    fn raster_world_casts_like_geometry() {
        // A 2 m square room at 5 cm: walls on the border cells.
        let n = 40;
        let mut occ = vec![false; n * n];
        for i in 0..n {
            occ[i] = true;
            occ[(n - 1) * n + i] = true;
            occ[i * n] = true;
            occ[i * n + n - 1] = true;
        }
        let mut w = World::new("raster");
        w.raster = Some(RasterWorld {
            width: n,
            height: n,
            resolution: 0.05,
            origin: Point2::new(-1.0, -1.0),
            occupied: occ,
        });
        let mut rng = Rng::new(1);
        let h = w
            .cast(Point2::new(0.0, 0.0), 0.0, 0.0, 10.0, &mut rng)
            .unwrap();
        // The border cell spans 0.95..1.0.
        assert!((h.range - 0.95).abs() < 1e-9, "{h:?}");
        assert!(w.distance_to_surface(Point2::new(0.0, 0.0)) > 0.9);
        assert!(!w.surface_samples(0.05).is_empty());
    }

    #[test]
    fn leaves_block_some_beams_and_sway() {
        let mut w = World::new("leaves");
        w.wall(3.0, -5.0, 3.0, 5.0);
        // Leaves 5 cm long every 10 cm cover half of the line x = 1.5.
        for k in 0..=20 {
            w.leaves.push(Leaf {
                base: Point2::new(1.5, -1.0 + 0.1 * f64::from(k)),
                half_length: 0.025,
                angle: std::f64::consts::FRAC_PI_2,
                sway_dir: 0.0,
                phase: f64::from(k),
                omega: 3.0,
            });
        }
        w.wind = 1.0;
        w.leaf_transmission = 0.3;
        let mut rng = Rng::new(3);
        let mut leaf = 0;
        let n = 2000;
        for i in 0..n {
            let a = -0.3 + 0.6 * f64::from(i) / f64::from(n);
            if w.cast(Point2::new(0.0, 0.0), a, 0.1 * f64::from(i), 10.0, &mut rng)
                .unwrap()
                .leaf
            {
                leaf += 1;
            }
        }
        let frac = f64::from(leaf) / f64::from(n);
        // Half the beams meet a leaf, 70 % of those are stopped.
        assert!(frac > 0.28 && frac < 0.42, "{frac}");
    }
}
