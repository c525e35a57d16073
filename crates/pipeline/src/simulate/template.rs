//! `pipeline simulate --marker-mesh`: a CAD-template marker instead of a sphere. Each scan is
//! ray-cast (parry shapes, `registration::render_raycast`) against the marker mesh, its stem
//! and the flange disk behind it and a wall further back, so occlusion and the visible part of
//! every surface come from the geometry.

use std::path::Path;

use anyhow::{bail, Context, Result};
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use registration::{PointSource, RaycastScene, SceneShape, TemplateMarker};

/// The marker of a template session being simulated.
pub struct MeshMarker {
    pub template: TemplateMarker,
    /// The file written into the session (`marker.stl`, or the given file's name) and its bytes.
    pub file_name: String,
    pub bytes: Vec<u8>,
}

impl MeshMarker {
    /// `demo` (the asymmetric block of `registration::demo_marker_mesh`), or a mesh file in mm
    /// (binary/ASCII STL or PLY with faces) whose origin is the tool point.
    pub fn load(source: &str) -> Result<MeshMarker> {
        let (mesh, file_name, bytes) = if source == "demo" {
            let mesh = registration::demo_marker_mesh();
            let mut bytes = Vec::new();
            mesh.write_stl_binary(&mut bytes)?;
            (mesh, "marker.stl".to_string(), bytes)
        } else {
            let path = Path::new(source);
            let bytes = std::fs::read(path)
                .with_context(|| format!("--marker-mesh: {}: cannot read", path.display()))?;
            let mesh = registration::Mesh::from_bytes(&bytes, registration::LengthUnit::Millimetre)
                .with_context(|| format!("--marker-mesh: {}", path.display()))?;
            let name = path
                .file_name()
                .and_then(|n| n.to_str())
                .filter(|n| !matches!(*n, "session.toml" | "robot.toml" | "joints.csv"))
                .unwrap_or("marker.stl")
                .to_string();
            (mesh, name, bytes)
        };
        let template = TemplateMarker::from_mesh(&mesh, Point3::origin())
            .context("--marker-mesh: the mesh cannot be used")?;
        let (_, r) = template.extent();
        if !(1.0..=500.0).contains(&r) {
            bail!("--marker-mesh: the marker is {r:.1} mm in radius; 1–500 mm expected (a mesh in mm)");
        }
        Ok(MeshMarker {
            template,
            file_name,
            bytes,
        })
    }
}

/// `base_from_template` at home: the template origin (tool point) at `tool`, its −z (the side
/// the stem leaves from) along `stem_direction`.
pub fn home_pose(tool: &Vector3<f64>, stem_direction: &Vector3<f64>) -> Isometry3<f64> {
    let z = -stem_direction.normalize();
    let (x, y) = calib::model::perpendicular_basis(&z); // x × y = z
    let rot = Rotation3::from_basis_unchecked(&[x, y, z]);
    Isometry3::from_parts(
        Translation3::from(*tool),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// One scan of the marker at `scanner_from_template`: about `rays` rays over a square field
/// 2.5 marker diameters wide centred on it. Returns the points and how many are on the marker.
pub fn render(
    marker: &MeshMarker,
    scanner_from_template: &Isometry3<f64>,
    rays: usize,
    noise: f64,
    hidden: bool,
    rng: &mut impl Rng,
) -> (Vec<Point3<f64>>, usize) {
    let (_, r) = marker.template.extent();
    let at = |x: f64, y: f64, z: f64| scanner_from_template * Point3::new(x, y, z);
    // the stem leaves the back (−z) of the marker and holds it 1.5 r off the flange
    let back = -r;
    let mut shapes = vec![
        SceneShape::cylinder(
            at(0.0, 0.0, back * 0.3),
            at(0.0, 0.0, back * 1.7),
            0.15 * r,
            PointSource::Stem,
        ),
        SceneShape::cylinder(
            at(0.0, 0.0, back * 1.7),
            at(0.0, 0.0, back * 2.1),
            1.2 * r,
            PointSource::Stem,
        ),
    ];
    if !hidden {
        shapes.extend(SceneShape::template(
            *scanner_from_template,
            &marker.template,
        ));
    }
    let centre = scanner_from_template * Point3::origin();
    let sight = centre.coords.normalize();
    shapes.push(SceneShape::plate(centre + sight * 150.0, -sight, 400.0));
    let scene = RaycastScene {
        shapes,
        look_at: centre,
        half_width: 2.5 * r,
        pixels: (rays as f64).sqrt().ceil() as usize,
        max_incidence_deg: 80.0,
        noise_sigma: noise,
    };
    let labelled = registration::render_raycast(&scene, rng);
    let on_marker = labelled
        .iter()
        .filter(|(_, s)| *s == PointSource::Cap)
        .count();
    (labelled.into_iter().map(|(p, _)| p).collect(), on_marker)
}

/// A POE product as an isometry (`base_from_home` of the moved frame).
pub fn isometry_of(g: &calib::se3::Rigid) -> Isometry3<f64> {
    let rot = Rotation3::from_matrix(&g.rot);
    Isometry3::from_parts(
        Translation3::from(g.trans),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}
