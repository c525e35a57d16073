//! Clutter of a whole robot cell for the marker tests and benchmarks (the `testing` feature):
//! plane patches, boxes and cylinders seen from the scanner.

use nalgebra::{Point3, Vector3};
use rand::Rng;

use crate::synthetic::{gaussian, hidden_by_sphere, orthonormal_pair};

/// Clutter of a whole cell around a marker: plane patches (table, walls, fixtures), boxes and
/// cylinders (robot links, cables) at random in a cube, seen from the scanner: only the faces
/// turned towards it, minus what the marker spheres hide, with line-of-sight noise. Points are
/// spread over the primitives by visible area, so every surface has about the same density.
#[derive(Clone, Debug)]
pub struct CellClutter {
    /// Where the scanner looks from.
    pub scanner_origin: Point3<f64>,
    /// Centre of the cube the primitives are placed in.
    pub center: Point3<f64>,
    /// Half side of that cube.
    pub half_size: f64,
    /// Points to render over all primitives.
    pub points: usize,
    /// Standard deviation of the noise along the line of sight (mm).
    pub noise_sigma: f64,
    /// Plane patches (table, walls, fixtures).
    pub planes: usize,
    /// Boxes (each seen by its faces towards the scanner).
    pub boxes: usize,
    /// Cylinders (links, cables).
    pub cylinders: usize,
    /// Spheres (centre, radius) that hide what is behind them, and whose inside is empty.
    pub occluders: Vec<(Point3<f64>, f64)>,
    /// No clutter surface comes within this distance of an occluder's surface (keeps the
    /// marker free of fused clutter; 0: none).
    pub clearance: f64,
}

#[derive(Clone, Debug)]
enum Primitive {
    /// centre, two half-axes (in-plane vectors): a thin patch, seen from both sides
    Rect(Point3<f64>, Vector3<f64>, Vector3<f64>),
    /// a face of a solid (a box): as `Rect`, seen only from the side of its normal a × b
    Face(Point3<f64>, Vector3<f64>, Vector3<f64>),
    /// base centre, axis (with length), radius
    Cylinder(Point3<f64>, Vector3<f64>, f64),
}

impl Primitive {
    fn area(&self) -> f64 {
        match self {
            Primitive::Rect(_, a, b) | Primitive::Face(_, a, b) => 4.0 * a.norm() * b.norm(),
            Primitive::Cylinder(_, ax, r) => std::f64::consts::TAU * r * ax.norm(),
        }
    }
    /// A surface point and its normal, uniform by area.
    fn sample<R: Rng>(&self, rng: &mut R) -> (Point3<f64>, Vector3<f64>) {
        match self {
            Primitive::Rect(c, a, b) | Primitive::Face(c, a, b) => {
                let p = c
                    + a * (2.0 * rng.random::<f64>() - 1.0)
                    + b * (2.0 * rng.random::<f64>() - 1.0);
                (p, a.cross(b).normalize())
            }
            Primitive::Cylinder(c, ax, r) => {
                let (u, v) = orthonormal_pair(&ax.normalize());
                let phi = std::f64::consts::TAU * rng.random::<f64>();
                let radial = u * phi.cos() + v * phi.sin();
                (c + ax * rng.random::<f64>() + radial * *r, radial)
            }
        }
    }
}

fn random_unit<R: Rng>(rng: &mut R) -> Vector3<f64> {
    loop {
        let v = Vector3::new(
            2.0 * rng.random::<f64>() - 1.0,
            2.0 * rng.random::<f64>() - 1.0,
            2.0 * rng.random::<f64>() - 1.0,
        );
        let n = v.norm();
        if n > 0.1 && n <= 1.0 {
            return v / n;
        }
    }
}

/// The cell's primitives, drawn at random in its cube: plane patches roughly facing the scanner,
/// boxes (six faces each) and cylinders.
fn primitives<R: Rng>(cell: &CellClutter, rng: &mut R) -> Vec<Primitive> {
    let h = cell.half_size;
    let o = cell.scanner_origin;
    let in_cube = |rng: &mut R| {
        cell.center
            + Vector3::new(
                h * (2.0 * rng.random::<f64>() - 1.0),
                h * (2.0 * rng.random::<f64>() - 1.0),
                h * (2.0 * rng.random::<f64>() - 1.0),
            )
    };
    let mut prims: Vec<Primitive> = Vec::new();
    for _ in 0..cell.planes {
        // large patches roughly facing the scanner (walls, table), any tilt up to ~70°
        let c = in_cube(rng);
        let sight = (o - c).normalize();
        let n = (sight + random_unit(rng) * 1.2).normalize();
        let (u, v) = orthonormal_pair(&n);
        let s = h * (0.4 + 0.6 * rng.random::<f64>());
        prims.push(Primitive::Rect(
            c,
            u * s,
            v * s * (0.5 + 0.5 * rng.random::<f64>()),
        ));
    }
    for _ in 0..cell.boxes {
        let c = in_cube(rng);
        let e = random_unit(rng);
        let (f, g) = orthonormal_pair(&e);
        let half = [e, f, g].map(|a| a * h * (0.05 + 0.2 * rng.random::<f64>()));
        for k in 0..3 {
            let (a, b) = (half[(k + 1) % 3], half[(k + 2) % 3]);
            prims.push(Primitive::Face(c + half[k], a, b));
            prims.push(Primitive::Face(c - half[k], b, a));
        }
    }
    for _ in 0..cell.cylinders {
        let c = in_cube(rng);
        let ax = random_unit(rng) * h * (0.3 + 0.7 * rng.random::<f64>());
        let r = h * (0.02 + 0.1 * rng.random::<f64>());
        prims.push(Primitive::Cylinder(c - ax * 0.5, ax, r));
    }
    prims
}

/// Renders [`CellClutter`] (not shuffled; points in the order the primitives were drawn).
pub fn render_cell_clutter<R: Rng>(cell: &CellClutter, rng: &mut R) -> Vec<Point3<f64>> {
    let o = cell.scanner_origin;
    let prims = primitives(cell, rng);
    let mut out = Vec::with_capacity(cell.points);
    if prims.is_empty() || cell.points == 0 {
        return out;
    }
    let areas: Vec<f64> = prims.iter().map(Primitive::area).collect();
    let total: f64 = areas.iter().sum();
    let mut cum = Vec::with_capacity(areas.len());
    let mut acc = 0.0;
    for a in &areas {
        acc += a / total;
        cum.push(acc);
    }
    let mut attempts = 0usize;
    while out.len() < cell.points && attempts < 50 * cell.points + 1000 {
        attempts += 1;
        let t: f64 = rng.random();
        let k = cum.partition_point(|&c| c < t).min(prims.len() - 1);
        let (p, n) = prims[k].sample(rng);
        let sight = o - p;
        // boxes and cylinders show the faces turned to the scanner (a box's far faces are
        // behind its near ones); plane patches both sides
        if !matches!(prims[k], Primitive::Rect(..)) && n.dot(&sight) <= 0.0 {
            continue;
        }
        if cell.occluders.iter().any(|(c, r)| {
            hidden_by_sphere(&o, &p, c, *r) || ((p - c).norm() - r).abs() < cell.clearance
        }) {
            continue;
        }
        let d = sight.norm();
        let q = if d > 0.0 && cell.noise_sigma > 0.0 {
            p - sight / d * (cell.noise_sigma * gaussian(rng))
        } else {
            p
        };
        out.push(q);
    }
    out
}
