//! Synthetic scans by ray casting against parry shapes: what a structured-light scanner at the
//! origin sees of a marker (a [`Ball`] or a CAD [`TriMesh`]), its stem, the flange and whatever
//! else stands in the cell. Every point is the first surface its pixel's ray meets, so
//! occlusion (by the stem, the flange, the marker itself) and the visible part of each surface
//! follow from the geometry instead of from hand-written visibility tests. Noise is along the
//! ray, where a triangulating scanner has it.
//!
//! All lengths in mm, in the scanner frame.

use std::sync::Arc;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use parry3d_f64::query::Ray;
use parry3d_f64::shape::{Ball, Cuboid, Cylinder, SharedShape, TriMesh};
use rand::Rng;
use rayon::prelude::*;

use crate::synthetic::{gaussian, orthonormal_pair, PointSource};

/// One rigid shape of a scene.
#[derive(Clone)]
pub struct SceneShape {
    /// Where the shape is, in the scanner frame.
    pub scanner_from_shape: Isometry3<f64>,
    /// The shape (parry).
    pub shape: SharedShape,
    /// What the points on it are (the marker's are [`PointSource::Cap`]).
    pub source: PointSource,
}

impl std::fmt::Debug for SceneShape {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SceneShape")
            .field("scanner_from_shape", &self.scanner_from_shape)
            .field("shape", &self.shape.shape_type())
            .field("source", &self.source)
            .finish()
    }
}

impl SceneShape {
    /// A sphere marker of `radius` centred at `center`.
    pub fn ball(center: Point3<f64>, radius: f64) -> Self {
        Self {
            scanner_from_shape: Isometry3::translation(center.x, center.y, center.z),
            shape: SharedShape::new(Ball::new(radius)),
            source: PointSource::Cap,
        }
    }

    /// A CAD marker at `scanner_from_template`.
    pub fn mesh(scanner_from_template: Isometry3<f64>, mesh: Arc<TriMesh>) -> Self {
        Self {
            scanner_from_shape: scanner_from_template,
            shape: SharedShape(mesh),
            source: PointSource::Cap,
        }
    }

    /// A CAD template's surface at `scanner_from_template` (`None` for a point template).
    pub fn template(
        scanner_from_template: Isometry3<f64>,
        template: &crate::template::TemplateMarker,
    ) -> Option<Self> {
        Some(Self::mesh(
            scanner_from_template,
            template.shared_surface()?,
        ))
    }

    /// A solid cylinder of `radius` from `a` to `b` (a stem, a flange disk, a link).
    pub fn cylinder(a: Point3<f64>, b: Point3<f64>, radius: f64, source: PointSource) -> Self {
        let axis = b - a;
        // parry's cylinder stands on its local y axis
        let rot = UnitQuaternion::rotation_between(&Vector3::y(), &axis).unwrap_or_else(|| {
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        });
        let mid = a + axis * 0.5;
        Self {
            scanner_from_shape: Isometry3::from_parts(Translation3::from(mid.coords), rot),
            shape: SharedShape::new(Cylinder::new(0.5 * axis.norm(), radius)),
            source,
        }
    }

    /// A square plate of side `2·half_size` and thickness 2 mm facing `normal`, centred at
    /// `center` (a wall or table behind the marker).
    pub fn plate(center: Point3<f64>, normal: Vector3<f64>, half_size: f64) -> Self {
        let rot = UnitQuaternion::rotation_between(&Vector3::z(), &normal).unwrap_or_else(|| {
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        });
        Self {
            scanner_from_shape: Isometry3::from_parts(Translation3::from(center.coords), rot),
            shape: SharedShape::new(Cuboid::new(Vector3::new(half_size, half_size, 1.0))),
            source: PointSource::Background,
        }
    }
}

/// A scanner at the origin looking at `look_at` through a square grid of `pixels × pixels`
/// rays that spans `2·half_width` mm at the distance of `look_at`.
#[derive(Clone, Debug)]
pub struct RaycastScene {
    /// The shapes in the scene.
    pub shapes: Vec<SceneShape>,
    /// The point the scanner looks at (the centre of its image).
    pub look_at: Point3<f64>,
    /// Half the width of the image at `look_at`, mm.
    pub half_width: f64,
    /// Pixels along each side of the image (rays: the square of it).
    pub pixels: usize,
    /// A surface seen at more than this angle between its normal and the ray returns nothing
    /// (degrees; structured light loses the pattern at grazing angles).
    pub max_incidence_deg: f64,
    /// σ of the noise along the ray (mm).
    pub noise_sigma: f64,
}

/// Renders the scene: for each pixel the first hit, with noise along the ray, and the source of
/// each point. Deterministic for a given rng (the casts run in parallel; the noise is drawn in
/// pixel order).
pub fn render_raycast<R: Rng>(
    scene: &RaycastScene,
    rng: &mut R,
) -> Vec<(Point3<f64>, PointSource)> {
    let d = scene.look_at.coords.norm();
    if d == 0.0 || scene.pixels == 0 {
        return Vec::new();
    }
    let ahead = scene.look_at.coords / d;
    let (u, v) = orthonormal_pair(&ahead);
    let n = scene.pixels;
    let cos_max = scene.max_incidence_deg.clamp(0.0, 90.0).to_radians().cos();
    let step = 2.0 * scene.half_width / n as f64;
    let hits: Vec<Option<(f64, PointSource, Vector3<f64>)>> = (0..n * n)
        .into_par_iter()
        .map(|k| {
            let (i, j) = ((k % n) as f64, (k / n) as f64);
            let target = scene.look_at
                + u * (-scene.half_width + (i + 0.5) * step)
                + v * (-scene.half_width + (j + 0.5) * step);
            let dir = target.coords.normalize();
            let ray = Ray::new(Point3::origin(), dir);
            // the first surface on the ray: its distance, source, and whether it returns a
            // point (not when seen too obliquely: the ray stops there all the same)
            let mut first: Option<(f64, PointSource, bool)> = None;
            for s in &scene.shapes {
                if let Some(hit) =
                    s.shape
                        .cast_ray_and_get_normal(&s.scanner_from_shape, &ray, f64::MAX, true)
                {
                    if first.is_none_or(|f| hit.time_of_impact < f.0) {
                        let returns = hit.normal.dot(&dir).abs() >= cos_max;
                        first = Some((hit.time_of_impact, s.source, returns));
                    }
                }
            }
            first.filter(|f| f.2).map(|(t, source, _)| (t, source, dir))
        })
        .collect();
    hits.into_iter()
        .flatten()
        .map(|(t, source, dir)| {
            let noise = if scene.noise_sigma > 0.0 {
                scene.noise_sigma * gaussian(rng)
            } else {
                0.0
            };
            (Point3::from(dir * (t + noise)), source)
        })
        .collect()
}

/// An asymmetric CAD marker for tests and `pipeline simulate --marker-mesh demo`: the convex
/// hull of a slanted, chamfered block with an off-centre spike, about 40 × 30 × 24 mm. No two
/// of its views alike, so its pose is determined from any side. Tool point: the origin.
pub fn demo_marker_mesh() -> crate::mesh::Mesh {
    let pts = [
        [-20.0, -15.0, -8.0],
        [20.0, -15.0, -8.0],
        [20.0, 15.0, -8.0],
        [-20.0, 12.0, -8.0],
        [-20.0, -15.0, 6.0],
        [14.0, -15.0, 8.0],
        [20.0, 6.0, 8.0],
        [8.0, 15.0, 4.0],
        [-20.0, 12.0, 2.0],
        [-16.0, 15.0, -8.0],
        [-6.0, -4.0, 16.0],
        [20.0, -15.0, 0.0],
    ]
    .map(|p| Point3::new(p[0], p[1], p[2]));
    let (vertices, triangles) = parry3d_f64::transformation::convex_hull(&pts);
    crate::mesh::Mesh {
        vertices,
        triangles,
    }
}
