//! Synthetic structured-light scans of a sphere marker: the visible cap (limited by the
//! incidence angle), its stem, a background plane patch and stray points, with noise along the
//! line of sight and occlusion by the sphere. Used by the tests here and by `pipeline simulate`.
//!
//! All lengths in mm, in the scanner frame.

use nalgebra::{Point3, Vector3};
use rand::seq::SliceRandom;
use rand::Rng;

/// Cylindrical stem holding the sphere.
#[derive(Clone, Debug)]
pub struct Stem {
    /// Unit direction from the sphere centre outwards along the stem axis.
    pub direction: Vector3<f64>,
    /// Length of the stem beyond the sphere surface.
    pub length: f64,
    /// Radius of the stem.
    pub radius: f64,
    /// Visible points to render (fewer if the stem is hidden).
    pub points: usize,
}

/// Square patch of a plane behind (or beside) the marker.
#[derive(Clone, Debug)]
pub struct Background {
    /// Centre of the patch.
    pub point: Point3<f64>,
    /// Unit normal of the patch.
    pub normal: Vector3<f64>,
    /// Half the side of the square patch.
    pub half_size: f64,
    /// Visible points to render (fewer if the patch is mostly hidden).
    pub points: usize,
}

/// A sphere marker as seen by a scanner at `scanner_origin`.
#[derive(Clone, Debug)]
pub struct MarkerScene {
    /// Centre of the marker sphere.
    pub center: Point3<f64>,
    /// Radius of the marker sphere.
    pub radius: f64,
    /// Where the scanner looks from (rays start here).
    pub scanner_origin: Point3<f64>,
    /// Points on the visible cap.
    pub cap_points: usize,
    /// Visible cap: a surface point is seen when the angle between its normal and the line of
    /// sight to the scanner is at most this (degrees, ≤ 90).
    pub max_incidence_deg: f64,
    /// Standard deviation of the noise along the line of sight (mm), for every surface.
    pub noise_sigma: f64,
    /// The stem holding the sphere, if any.
    pub stem: Option<Stem>,
    /// A plane patch behind the marker, if any.
    pub background: Option<Background>,
    /// Points uniform in the cube of half side `stray_half_size` around the centre.
    pub stray_points: usize,
    /// Half side of the cube the stray points are spread in.
    pub stray_half_size: f64,
}

/// What a rendered point belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PointSource {
    /// on the marker's visible cap
    Cap,
    /// on the stem
    Stem,
    /// on the background (or any other surface)
    Background,
    /// stray points in the air
    Stray,
}

/// Renders the scene: cap, stem, background and strays, shuffled. Points of the stem and the
/// background that lie behind the sphere as seen from the scanner are not visible.
pub fn render_marker_scene<R: Rng>(scene: &MarkerScene, rng: &mut R) -> Vec<Point3<f64>> {
    render_marker_scene_labelled(scene, rng)
        .into_iter()
        .map(|(p, _)| p)
        .collect()
}

/// [`render_marker_scene`] with the source of each point (same points, same order, same rng
/// consumption).
pub fn render_marker_scene_labelled<R: Rng>(
    scene: &MarkerScene,
    rng: &mut R,
) -> Vec<(Point3<f64>, PointSource)> {
    let mut out = Vec::with_capacity(
        scene.cap_points
            + scene.stem.as_ref().map_or(0, |s| s.points)
            + scene.background.as_ref().map_or(0, |b| b.points)
            + scene.stray_points,
    );
    cap_points(scene, rng, &mut out);
    if let Some(stem) = &scene.stem {
        stem_points(scene, stem, rng, &mut out);
    }
    if let Some(bg) = &scene.background {
        background_points(scene, bg, rng, &mut out);
    }
    stray_points(scene, rng, &mut out);
    out.shuffle(rng);
    out
}

/// Draws until `n` points are kept or 100 n + 1000 draws are spent: each draw `draw` returns a
/// point or rejects it (`None`); a kept point gets the scene's line-of-sight noise.
fn keep_drawing<R: Rng>(
    scene: &MarkerScene,
    n: usize,
    source: PointSource,
    rng: &mut R,
    out: &mut Vec<(Point3<f64>, PointSource)>,
    mut draw: impl FnMut(&mut R) -> Option<Point3<f64>>,
) {
    let mut made = 0;
    let mut attempts = 0usize;
    while made < n && attempts < 100 * n + 1000 {
        attempts += 1;
        if let Some(p) = draw(rng) {
            out.push((noisy(scene, p, rng), source));
            made += 1;
        }
    }
}

/// `p` moved along its line of sight by the scene's noise.
fn noisy<R: Rng>(scene: &MarkerScene, p: Point3<f64>, rng: &mut R) -> Point3<f64> {
    let sight = p - scene.scanner_origin;
    let d = sight.norm();
    if d == 0.0 || scene.noise_sigma == 0.0 {
        return p;
    }
    p + sight / d * (scene.noise_sigma * gaussian(rng))
}

/// Cap: uniform by area over the part of the sphere seen within max_incidence.
fn cap_points<R: Rng>(scene: &MarkerScene, rng: &mut R, out: &mut Vec<(Point3<f64>, PointSource)>) {
    let o = scene.scanner_origin;
    let c = scene.center;
    let r = scene.radius;
    let to_scanner = o - c;
    let dist = to_scanner.norm();
    if scene.cap_points > 0 && dist > r && r > 0.0 {
        let axis = to_scanner / dist;
        let (u, v) = orthonormal_pair(&axis);
        let max_inc = scene.max_incidence_deg.clamp(0.0, 90.0).to_radians();
        let cos_max_inc = max_inc.cos();
        // at a finite distance the incidence grows faster than the polar angle, so sampling
        // polar angles up to max_inc and rejecting covers the visible cap
        let cos_lo = max_inc.cos();
        keep_drawing(scene, scene.cap_points, PointSource::Cap, rng, out, |rng| {
            let ct = cos_lo + (1.0 - cos_lo) * rng.random::<f64>();
            let st = (1.0 - ct * ct).max(0.0).sqrt();
            let phi = std::f64::consts::TAU * rng.random::<f64>();
            let n = axis * ct + (u * phi.cos() + v * phi.sin()) * st;
            let p = c + n * r;
            let sight = o - p;
            if n.dot(&sight) < cos_max_inc * sight.norm() {
                None
            } else {
                Some(p)
            }
        });
    }
}

/// Stem: cylinder from the sphere surface outwards, outer surface facing the scanner.
fn stem_points<R: Rng>(
    scene: &MarkerScene,
    stem: &Stem,
    rng: &mut R,
    out: &mut Vec<(Point3<f64>, PointSource)>,
) {
    let o = scene.scanner_origin;
    let c = scene.center;
    let r = scene.radius;
    let dn = stem.direction.norm();
    if stem.points > 0 && dn > 0.0 && stem.radius > 0.0 && stem.length > 0.0 {
        let a = stem.direction / dn;
        let (u, v) = orthonormal_pair(&a);
        let start = (r * r - stem.radius * stem.radius).max(0.0).sqrt();
        keep_drawing(scene, stem.points, PointSource::Stem, rng, out, |rng| {
            let t = start + stem.length * rng.random::<f64>();
            let phi = std::f64::consts::TAU * rng.random::<f64>();
            let radial = u * phi.cos() + v * phi.sin();
            let p = c + a * t + radial * stem.radius;
            if radial.dot(&(o - p)) <= 0.0 || hidden_by_sphere(&o, &p, &c, r) {
                None
            } else {
                Some(p)
            }
        });
    }
}

/// Background plane patch (two-sided), minus the sphere's shadow.
fn background_points<R: Rng>(
    scene: &MarkerScene,
    bg: &Background,
    rng: &mut R,
    out: &mut Vec<(Point3<f64>, PointSource)>,
) {
    let o = scene.scanner_origin;
    let c = scene.center;
    let r = scene.radius;
    let nn = bg.normal.norm();
    if bg.points > 0 && nn > 0.0 && bg.half_size > 0.0 {
        let (u, v) = orthonormal_pair(&(bg.normal / nn));
        keep_drawing(scene, bg.points, PointSource::Background, rng, out, |rng| {
            let a = bg.half_size * (2.0 * rng.random::<f64>() - 1.0);
            let b = bg.half_size * (2.0 * rng.random::<f64>() - 1.0);
            let p = bg.point + u * a + v * b;
            if hidden_by_sphere(&o, &p, &c, r) {
                None
            } else {
                Some(p)
            }
        });
    }
}

/// Strays: uniform in a cube around the centre (no noise model needed).
fn stray_points<R: Rng>(
    scene: &MarkerScene,
    rng: &mut R,
    out: &mut Vec<(Point3<f64>, PointSource)>,
) {
    let c = scene.center;
    for _ in 0..scene.stray_points {
        let h = scene.stray_half_size;
        let d = Vector3::new(
            h * (2.0 * rng.random::<f64>() - 1.0),
            h * (2.0 * rng.random::<f64>() - 1.0),
            h * (2.0 * rng.random::<f64>() - 1.0),
        );
        out.push((c + d, PointSource::Stray));
    }
}

/// True when the segment from the scanner `o` to `p` enters the ball (c, r) before reaching
/// `p`, or `p` is inside the ball.
pub fn hidden_by_sphere(o: &Point3<f64>, p: &Point3<f64>, c: &Point3<f64>, r: f64) -> bool {
    let d = p - o;
    let len2 = d.norm_squared();
    if len2 == 0.0 {
        return false;
    }
    let t = ((c - o).dot(&d) / len2).clamp(0.0, 1.0);
    let closest = o + d * t;
    // closest approach strictly inside the ball, and not only at p itself
    (closest - c).norm_squared() < r * r * (1.0 - 1e-12) && t < 1.0 || (p - c).norm() < r
}

/// Two unit vectors completing `a` (unit) to a right-handed orthonormal basis.
pub fn orthonormal_pair(a: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if a.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let u = a.cross(&helper).normalize();
    let v = a.cross(&u);
    (u, v)
}

/// Standard normal deviate (Box–Muller; no distribution crate needed in the library).
pub fn gaussian<R: Rng>(rng: &mut R) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
