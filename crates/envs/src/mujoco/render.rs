//! A side view of a MuJoCo task without OpenGL: each geom's outline projected onto the x–z
//! plane (the camera looks along +y, centred on the torso), filled in grey by depth, over the
//! floor. Enough to see a gait or a fall in `isorl envs play`; not MuJoCo's renderer.

use super::engine::MujocoEnv;

/// One geom, in world coordinates.
struct Shape {
    /// Projected outline: a segment with a radius (capsule, sphere, cylinder, ellipsoid) or a
    /// convex polygon (box).
    outline: Outline,
    /// Distance from the camera plane (smaller is nearer), for painting far to near.
    depth: f64,
}

enum Outline {
    Segment {
        a: [f64; 2],
        b: [f64; 2],
        radius: f64,
    },
    Polygon(Vec<[f64; 2]>),
}

const SPHERE: i32 = 2;
const CAPSULE: i32 = 3;
const ELLIPSOID: i32 = 4;
const CYLINDER: i32 = 5;
const BOX: i32 = 6;

/// Width of the view in metres; the height follows the frame's aspect ratio, the floor a fifth
/// of the way up.
const VIEW_WIDTH: f64 = 3.0;

/// Size of the frames [`crate::Env::render`] draws of a MuJoCo task (4 : 3, Gymnasium's
/// default 480 × 480 camera would show the same scene squarer).
pub const FRAME_WIDTH: usize = 320;
/// See [`FRAME_WIDTH`].
pub const FRAME_HEIGHT: usize = 240;

/// A `height × width` grey frame (row-major, 0 black … 255 white) of `env`'s current state.
pub fn side_view(env: &MujocoEnv, width: usize, height: usize) -> Vec<u8> {
    let data = env.data();
    let model = data.model();
    let ngeom = model.ffi().ngeom as usize;
    // SAFETY: `geom_type` holds `ngeom` entries for the lifetime of the model.
    let types = unsafe { std::slice::from_raw_parts(model.ffi().geom_type, ngeom) };
    let sizes = model.geom_size();
    let (pos, mat) = (data.geom_xpos(), data.geom_xmat());
    let mut shapes: Vec<Shape> = (0..ngeom)
        .filter_map(|g| {
            let (p, r, s) = (pos[g], mat[g], sizes[g]);
            // Column k of the row-major rotation: the geom's local axis k in world coordinates.
            let axis = |k: usize| [r[k], r[3 + k], r[6 + k]];
            let xz = |v: [f64; 3]| [v[0], v[2]];
            let along = |k: usize, t: f64| {
                let a = axis(k);
                [p[0] + t * a[0], p[1] + t * a[1], p[2] + t * a[2]]
            };
            let outline = match types[g] as i32 {
                SPHERE => Outline::Segment {
                    a: xz(p),
                    b: xz(p),
                    radius: s[0],
                },
                ELLIPSOID => Outline::Segment {
                    a: xz(p),
                    b: xz(p),
                    radius: s[0].max(s[1]).max(s[2]),
                },
                CAPSULE | CYLINDER => Outline::Segment {
                    a: xz(along(2, -s[1])),
                    b: xz(along(2, s[1])),
                    radius: s[0],
                },
                BOX => {
                    let mut corners = Vec::with_capacity(8);
                    for i in 0..8 {
                        let sign = |bit: usize| if i >> bit & 1 == 1 { 1.0 } else { -1.0 };
                        let mut c = p;
                        for (k, half) in s.iter().enumerate() {
                            for (ci, ai) in c.iter_mut().zip(axis(k)) {
                                *ci += sign(k) * half * ai;
                            }
                        }
                        corners.push(xz(c));
                    }
                    Outline::Polygon(convex_hull(corners))
                }
                // Planes are the floor, drawn below; height fields are not drawn.
                _ => return None,
            };
            Some(Shape {
                outline,
                depth: p[1],
            })
        })
        .collect();
    shapes.sort_by(|a, b| b.depth.total_cmp(&a.depth));
    let depth_range = shapes
        .iter()
        .map(|s| s.depth)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), d| {
            (lo.min(d), hi.max(d))
        });

    let centre_x = data.xpos()[1][0];
    let scale = width as f64 / VIEW_WIDTH;
    let floor_row = height as f64 * 0.8;
    let to_world = |col: usize, row: usize| {
        [
            centre_x + (col as f64 + 0.5 - width as f64 / 2.0) / scale,
            (floor_row - row as f64 - 0.5) / scale,
        ]
    };
    let mut frame = vec![0u8; width * height];
    for row in 0..height {
        for col in 0..width {
            let [x, z] = to_world(col, row);
            // Sky, and a floor with a stripe every half metre so motion shows.
            frame[row * width + col] = if z >= 0.0 {
                235
            } else if (x * 2.0).rem_euclid(2.0) < 1.0 {
                120
            } else {
                150
            };
        }
    }
    // Far to near, each shape over the pixels of its bounding box only (a pixel takes the
    // shade of the nearest shape holding its centre).
    let (lo, hi) = depth_range;
    for s in &shapes {
        let near = if hi > lo {
            (hi - s.depth) / (hi - lo)
        } else {
            1.0
        };
        let shade = (40.0 + 100.0 * near) as u8;
        let ([x0, z0], [x1, z1]) = s.bounds();
        // Pixel centres inside the box, one pixel of margin either way; none off the frame.
        let col = |x: f64| (x - centre_x) * scale + width as f64 / 2.0 - 0.5;
        let row = |z: f64| floor_row - z * scale - 0.5;
        let span = |a: f64, b: f64, n: usize| {
            let first = (a.floor() - 1.0).max(0.0);
            let last = (b.ceil() + 1.0).min(n as f64 - 1.0);
            (first as usize, last as usize, first <= last)
        };
        let (c0, c1, cols) = span(col(x0), col(x1), width);
        let (r0, r1, rows) = span(row(z1), row(z0), height);
        if !(cols && rows) {
            continue;
        }
        for r in r0..=r1 {
            for c in c0..=c1 {
                if s.contains(to_world(c, r)) {
                    frame[r * width + c] = shade;
                }
            }
        }
    }
    frame
}

impl Shape {
    /// The outline's bounding box: (lowest x and z, highest x and z).
    fn bounds(&self) -> ([f64; 2], [f64; 2]) {
        match &self.outline {
            Outline::Segment { a, b, radius } => (
                [a[0].min(b[0]) - radius, a[1].min(b[1]) - radius],
                [a[0].max(b[0]) + radius, a[1].max(b[1]) + radius],
            ),
            Outline::Polygon(hull) => hull.iter().fold(
                ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]),
                |(lo, hi), p| {
                    (
                        [lo[0].min(p[0]), lo[1].min(p[1])],
                        [hi[0].max(p[0]), hi[1].max(p[1])],
                    )
                },
            ),
        }
    }

    fn contains(&self, q: [f64; 2]) -> bool {
        match &self.outline {
            Outline::Segment { a, b, radius } => segment_distance(q, *a, *b) <= *radius,
            Outline::Polygon(hull) => {
                hull.len() >= 3
                    && (0..hull.len()).all(|i| cross(hull[i], hull[(i + 1) % hull.len()], q) >= 0.0)
            }
        }
    }
}

fn segment_distance(q: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dz) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dz * dz;
    let t = if len2 > 0.0 {
        (((q[0] - a[0]) * dx + (q[1] - a[1]) * dz) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    ((q[0] - a[0] - t * dx).powi(2) + (q[1] - a[1] - t * dz).powi(2)).sqrt()
}

/// z-component of (b − a) × (q − a): positive when q is left of a → b.
fn cross(a: [f64; 2], b: [f64; 2], q: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0])
}

/// The convex hull, counter-clockwise (Andrew's monotone chain).
fn convex_hull(mut points: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    points.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(points.len() * 2);
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 {
            Box::new(points.iter())
        } else {
            Box::new(points.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hull_of_a_square_and_its_centre_is_the_square() {
        let hull = convex_hull(vec![
            [0.0, 0.0],
            [1.0, 0.0],
            [0.5, 0.5],
            [1.0, 1.0],
            [0.0, 1.0],
        ]);
        assert_eq!(hull.len(), 4);
        let square = Shape {
            outline: Outline::Polygon(hull),
            depth: 0.0,
        };
        assert!(square.contains([0.5, 0.5]));
        assert!(!square.contains([1.5, 0.5]));
        assert!((segment_distance([0.0, 1.0], [-1.0, 0.0], [1.0, 0.0]) - 1.0).abs() < 1e-12);
        assert!((segment_distance([3.0, 0.0], [-1.0, 0.0], [1.0, 0.0]) - 2.0).abs() < 1e-12);
    }
}
