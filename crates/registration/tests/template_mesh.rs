//! CAD-mesh templates: STL and PLY meshes read, located in ray-cast scans with occlusion by
//! the stem and the flange, the final fit point-to-surface on parry's TriMesh.

mod mesh_scene;

use nalgebra::Point3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use registration::{
    demo_marker_mesh, locate_template, render_raycast, PointSource, TemplateMarker, TemplateOptions,
};

#[test]
fn cad_template_is_found_in_whole_scans_as_well_as_a_known_pose_fit() {
    let seeds: u64 = std::env::var("SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(8);
    let noise: f64 = std::env::var("NOISE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0.05);
    let hw: f64 = std::env::var("HW")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(50.0);
    let first: u64 = std::env::var("FIRST")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let w = whole_scans(&demo_marker_mesh(), first..first + seeds, noise, hw);
    eprintln!("rms {:.4} mm, reference {:.4} mm", w.rms, w.reference_rms);
    assert!(w.rms <= 1.5 * w.reference_rms, "{w:?}");
}

/// Two shapes the detector was not built on, on the same stem and flange: a frustum (every
/// side sloped) and an L-shaped prism (not convex, its sides parallel to one direction).
/// Every scene that gives a centre gives the right one (no centre 0.1 mm off), most scenes
/// give one, and their RMS error is within twice the known-pose reference fit's (measured:
/// 1.6× on the frustum, whose one view that only the faces' edges fix along one direction is
/// 0.040 mm off where the reference is 0.025 mm; 1.08× on the prism, where one scene's
/// reference itself is 0.054 mm off with a σ of 0.008 mm: the surface fit's σ is not always
/// honest on these shapes, which this test does not claim).
#[test]
fn other_cad_shapes_are_found_in_whole_scans() {
    for (name, mesh) in [
        ("frustum", mesh_scene::frustum()),
        ("l_prism", mesh_scene::l_prism()),
    ] {
        let w = whole_scans(&mesh, 40..48, 0.05, 50.0);
        eprintln!("{name}: {w:?}");
        assert!(w.found >= 6 && w.wrong == 0, "{name}: {w:?}");
        assert!(w.rms <= 2.0 * w.reference_rms, "{name}: {w:?}");
    }
}

#[derive(Debug)]
struct WholeScans {
    found: usize,
    /// centres more than 0.1 mm off
    wrong: usize,
    /// RMS error of the right centres, mm
    rms: f64,
    /// the same scans' known-pose reference fits (from the true pose, on the marker's own points)
    reference_rms: f64,
}

#[expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]
fn whole_scans(
    mesh: &registration::Mesh,
    seeds: std::ops::Range<u64>,
    noise: f64,
    hw: f64,
) -> WholeScans {
    let t = TemplateMarker::from_mesh(mesh, Point3::origin()).unwrap();
    let opts = TemplateOptions::for_template(&t);
    let (mut err2, mut ref2, mut n, mut wrong) = (0.0, 0.0, 0, 0);
    for seed in seeds {
        let (truth, scene) = mesh_scene::scene_of(mesh, seed, noise, hw);
        let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
        let labelled = render_raycast(&scene, &mut rng);
        let scan: Vec<Point3<f64>> = labelled.iter().map(|(p, _)| *p).collect();
        let start = std::time::Instant::now();
        let fit = match locate_template(&scan, &t, &opts) {
            Ok(fit) => fit,
            Err(e) => {
                eprintln!("seed {seed}: {e}");
                continue;
            }
        };
        let ms = start.elapsed().as_secs_f64() * 1e3;
        let clean: Vec<Point3<f64>> = labelled
            .iter()
            .filter(|(_, s)| *s == PointSource::Cap)
            .map(|(p, _)| *p)
            .collect();
        let mut known = opts.clone();
        known.initial = Some(truth);
        known.detect = false;
        let reference = locate_template(&clean, &t, &known).unwrap();
        let truth_c = truth * Point3::origin();
        let e = (fit.center - truth_c).norm();
        let r = (reference.center - truth_c).norm();
        eprintln!(
            "seed {seed}: {} points, {} on the marker, error {e:.4} mm, reference {r:.4} mm, {ms:.0} ms, σ {:?} seen-through {:?}",
            scan.len(),
            clean.len(),
            fit.covariance.map(|c| c.trace().sqrt()),
            fit.seen_through
        );
        if e > 0.1 {
            wrong += 1;
            continue;
        }
        err2 += e * e;
        ref2 += r * r;
        n += 1;
    }
    WholeScans {
        found: n,
        wrong,
        rms: (err2 / n as f64).sqrt(),
        reference_rms: (ref2 / n as f64).sqrt(),
    }
}

/// The same mesh read from binary STL, ASCII STL and PLY with faces (a quad split in two):
/// same vertices after welding, same area; units scaled; bad files refused with the reason.
#[test]
fn meshes_read_from_stl_and_ply() {
    use registration::{LengthUnit, Mesh, MeshError};
    let mesh = demo_marker_mesh();
    let mut stl = Vec::new();
    mesh.write_stl_binary(&mut stl).unwrap();
    let back = Mesh::from_bytes(&stl, LengthUnit::Millimetre).unwrap();
    assert_eq!(back.triangles.len(), mesh.triangles.len());
    assert_eq!(back.vertices.len(), mesh.vertices.len(), "welded");
    assert!((back.area() - mesh.area()).abs() < 1e-6 * mesh.area());
    let cm = Mesh::from_bytes(&stl, LengthUnit::Centimetre).unwrap();
    assert!((cm.area() - 100.0 * mesh.area()).abs() < 1e-4 * cm.area());

    // ASCII STL, with a header line that says "solid" as ASCII files do
    let mut ascii = String::from("solid demo\n");
    for t in &mesh.triangles {
        ascii.push_str(" facet normal 0 0 0\n  outer loop\n");
        for &i in t {
            let v = mesh.vertices[i as usize];
            ascii.push_str(&format!("   vertex {} {} {}\n", v.x, v.y, v.z));
        }
        ascii.push_str("  endloop\n endfacet\n");
    }
    ascii.push_str("endsolid demo\n");
    let a = Mesh::from_bytes(ascii.as_bytes(), LengthUnit::Millimetre).unwrap();
    assert_eq!(a.triangles.len(), mesh.triangles.len());
    assert!((a.area() - mesh.area()).abs() < 1e-9 * mesh.area());

    // PLY with a quad face: two triangles of a 2 × 3 rectangle
    let ply = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n2 0 0\n2 3 0\n0 3 0\n4 0 1 2 3\n";
    let q = Mesh::from_bytes(ply.as_bytes(), LengthUnit::Millimetre).unwrap();
    assert_eq!(q.triangles.len(), 2);
    assert!((q.area() - 6.0).abs() < 1e-12);

    // refusals
    let no_faces = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n";
    assert_eq!(
        Mesh::from_bytes(no_faces.as_bytes(), LengthUnit::Millimetre),
        Err(MeshError::NoFaces)
    );
    let bad_index = ply.replace("4 0 1 2 3", "3 0 1 7");
    assert!(matches!(
        Mesh::from_bytes(bad_index.as_bytes(), LengthUnit::Millimetre),
        Err(MeshError::BadIndex {
            face: 0,
            index: 7,
            vertices: 4
        })
    ));
    let huge = ply.replace("element face 1", "element face 999999999");
    assert!(matches!(
        Mesh::from_bytes(huge.as_bytes(), LengthUnit::Millimetre),
        Err(MeshError::Ply(m)) if m.contains("face")
    ));
    assert_eq!(
        Mesh::from_bytes(b"not a mesh", LengthUnit::Millimetre),
        Err(MeshError::UnknownFormat)
    );
    assert!(Mesh::from_bytes(&stl[..stl.len() - 7], LengthUnit::Millimetre).is_err());
}

/// A pose that matches one face of the marker to a larger flat object is refused, not
/// reported: the demo block's big face laid on a wall-sized plate, given as the prior.
#[test]
fn a_face_matched_to_a_larger_plane_is_refused() {
    use nalgebra::{Isometry3, Vector3};
    use registration::{RaycastScene, SceneShape, TemplateError};
    let t = TemplateMarker::from_mesh(&demo_marker_mesh(), Point3::origin()).unwrap();
    // the block's bottom face (z = −8) lies in the plate's plane, facing the scanner
    let plate_z = 400.0;
    let scene = RaycastScene {
        shapes: vec![SceneShape::plate(
            Point3::new(0.0, 0.0, plate_z + 1.0),
            -Vector3::z(),
            300.0,
        )],
        look_at: Point3::new(0.0, 0.0, plate_z),
        half_width: 60.0,
        pixels: 160,
        max_incidence_deg: 80.0,
        noise_sigma: 0.02,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let scan: Vec<Point3<f64>> = render_raycast(&scene, &mut rng)
        .into_iter()
        .map(|(p, _)| p)
        .collect();
    // the bottom face (outward normal −z) towards the scanner: template +z along scan +z
    let pose = Isometry3::translation(0.0, 0.0, plate_z + 8.0);
    let mut opts = TemplateOptions::for_template(&t);
    opts.initial = Some(pose);
    opts.detect = false;
    opts.region = Some(registration::SearchRegion::Ball {
        center: pose * Point3::origin(),
        radius: 30.0,
    });
    // the share of the crop on the surface refuses it ...
    let r = locate_template(&scan, &t, &opts);
    assert!(matches!(r, Err(TemplateError::NotFound { .. })), "{r:?}");
    // ... and so does the edge check alone: the plate goes on past the face's edges
    opts.min_fitness = 0.0;
    let r = locate_template(&scan, &t, &opts);
    assert!(
        matches!(r, Err(TemplateError::SurfaceContinues { .. })),
        "{r:?}"
    );
    // and the whole-scan detection finds no marker in it either
    let r = locate_template(&scan, &t, &TemplateOptions::for_template(&t));
    assert!(r.is_err(), "{r:?}");
}

/// A block seen on two faces only (its top and one side, both parallel to its x axis): the
/// points fix the pose across that direction, along it only the faces' ends do. With the ends
/// in the crop the fit finds them and its σ along x says how well (a few µm); with the ends
/// outside it (here the crop's ball, on a robot the stem or a gripper) the normal equations
/// say nothing along x, and the view is refused as not fixing the pose (before, a
/// Gauss–Newton step of rounding sent such fits metres off, and the scan was "not found" with
/// 97% of its points matched). The block turned to show a third face is fitted to the noise.
#[test]
fn a_view_of_faces_parallel_to_one_direction_is_refused_as_not_fixed() {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    use registration::{Mesh, RaycastScene, SceneShape, SearchRegion, TemplateError};
    use std::sync::Arc;
    let corners: Vec<Point3<f64>> = (0..8)
        .map(|i| {
            let s = |b: usize| if i & b == 0 { -1.0 } else { 1.0 };
            Point3::new(20.0 * s(1), 15.0 * s(2), 10.0 * s(4))
        })
        .collect();
    let (vertices, triangles) = parry3d_f64::transformation::convex_hull(&corners);
    let mesh = Mesh {
        vertices,
        triangles,
    };
    let t = TemplateMarker::from_mesh(&mesh, Point3::origin()).unwrap();
    let trimesh = Arc::new(mesh.trimesh().unwrap());
    let fit_at = |rot: UnitQuaternion<f64>, crop_radius: f64, seed: u64| {
        let truth = Isometry3::from_parts(Translation3::new(0.0, 0.0, 400.0), rot);
        let scene = RaycastScene {
            shapes: vec![SceneShape::mesh(truth, trimesh.clone())],
            look_at: Point3::new(0.0, 0.0, 400.0),
            half_width: 40.0,
            pixels: 160,
            max_incidence_deg: 80.0,
            noise_sigma: 0.02,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let scan: Vec<Point3<f64>> = render_raycast(&scene, &mut rng)
            .into_iter()
            .map(|(p, _)| p)
            .collect();
        let mut opts = TemplateOptions::for_template(&t);
        // started half a millimetre off along the block's x
        opts.initial = Some(truth * Translation3::new(0.5, 0.0, 0.0));
        opts.detect = false;
        opts.region = Some(SearchRegion::Ball {
            center: truth * Point3::origin(),
            radius: crop_radius,
        });
        (truth, scan.len(), locate_template(&scan, &t, &opts))
    };
    // template +z and +y both towards the scanner (at the origin, looking along +z); the ±x
    // faces edge-on, turned away under the perspective
    let two_faces =
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 1.25 * std::f64::consts::PI);
    // the faces' ends (x = ±20) outside a ball of 20 mm about the centre
    let (_, points, r) = fit_at(two_faces, 20.0, 5);
    assert!(points > 1000, "{points} points");
    match r {
        Err(TemplateError::NotFixed { sigma, spacing }) => {
            assert!(
                spacing > 0.0 && sigma > spacing,
                "σ {sigma} spacing {spacing}"
            );
        }
        other => panic!("expected NotFixed, got {other:?}"),
    }
    // the whole faces: the ends fix x, and the covariance says how well
    let whole = |rot, seed| {
        let (truth, _, r) = fit_at(rot, 40.0, seed);
        let fit = r.unwrap();
        let e = fit.center - truth * Point3::origin();
        let cov = fit.covariance.unwrap();
        (
            e,
            cov,
            (e.transpose() * cov.try_inverse().unwrap() * e)[(0, 0)],
        )
    };
    let (e, cov, m2) = whole(two_faces, 5);
    assert!(m2 < 16.0, "error {e:?} against covariance {cov:?}");
    assert!(
        cov[(0, 0)] > 10.0 * cov[(1, 1)],
        "x is the weak direction: {cov:?}"
    );
    // a third face in view (the block turned about the scan's y): fixed, fitted to the noise
    let three_faces = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.5) * two_faces;
    let (e, cov, m2) = whole(three_faces, 6);
    let sigma = cov.trace().sqrt();
    assert!(
        m2 < 16.0 && e.norm() < 0.01,
        "error {e:?} against covariance {cov:?}"
    );
    assert!(sigma < 0.01, "σ {sigma} mm");
}

/// An L-shaped prism (extruded 20 mm along z) on a stem, seen on its sides only: every face
/// in view is parallel to z, which only the ends of the faces fix, and the stem's points lie
/// just past the lower ends. The points' residuals do not fix z there (a fit whose Tukey cut
/// drops the row past an edge stopped 0.40 mm off with a σ of 0.01 mm in a simulated
/// session); the counts of points on the surface along the weakest direction place it and
/// give its σ. Started up to 0.4 mm off along z, the centre must come out within its own
/// covariance.
#[test]
fn a_prism_seen_on_its_sides_is_placed_by_the_ends_of_its_faces() {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    use registration::{RaycastScene, SceneShape, SearchRegion};
    use std::sync::Arc;
    let mesh = mesh_scene::l_prism();
    let t = TemplateMarker::from_mesh(&mesh, Point3::origin()).unwrap();
    let trimesh = Arc::new(mesh.trimesh().unwrap());
    // the prism's z across the view (the scanner at the origin, looking along +z), its sides
    // turned towards the scanner
    let rot = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.7)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2);
    let truth = Isometry3::from_parts(Translation3::new(0.0, 0.0, 400.0), rot);
    // the stem leaves the bottom face, right past the lower ends of the sides in view
    let [stem, flange] = mesh_scene::stem_and_flange(&truth, Point3::new(0.0, 0.0, -9.0));
    let scene = RaycastScene {
        shapes: vec![SceneShape::mesh(truth, trimesh), stem, flange],
        look_at: Point3::new(0.0, 0.0, 400.0),
        half_width: 50.0,
        pixels: 160,
        max_incidence_deg: 80.0,
        noise_sigma: 0.02,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let scan: Vec<Point3<f64>> = render_raycast(&scene, &mut rng)
        .into_iter()
        .map(|(p, _)| p)
        .collect();
    for dz in [-0.4, -0.2, 0.2, 0.4] {
        let mut opts = TemplateOptions::for_template(&t);
        opts.initial = Some(truth * Translation3::new(0.0, 0.0, dz));
        opts.detect = false;
        opts.region = Some(SearchRegion::Ball {
            center: truth * Point3::origin(),
            radius: 45.0,
        });
        let fit = locate_template(&scan, &t, &opts).unwrap();
        let e = fit.center - truth * Point3::origin();
        let cov = fit.covariance.unwrap();
        let m2 = (e.transpose() * cov.try_inverse().unwrap() * e)[(0, 0)];
        assert!(
            m2 < 16.0 && e.norm() < 0.1,
            "started {dz} mm along z: error {:.4} mm {e:?}, covariance {cov:?}",
            e.norm()
        );
    }
}

/// Writes the scenes of bench/template_open3d.py (the demo marker as `marker.stl`, each scan as
/// PLY, and `scenes.csv`: the true `scanner_from_template` as a row-major 4×4, our error and
/// time on it, and the known-pose reference error):
/// `TEMPLATE_SCENES_OUT=DIR cargo test --release -p registration --test template_mesh -- --ignored export_scenes`
#[test]
#[ignore = "writes the scenes of bench/template_open3d.py"]
fn export_scenes() {
    use registration::{write_ply_binary, PlyScalar};
    let Some(out) = std::env::var_os("TEMPLATE_SCENES_OUT") else {
        eprintln!("skipped: TEMPLATE_SCENES_OUT not set");
        return;
    };
    let out = std::path::PathBuf::from(out);
    std::fs::create_dir_all(&out).unwrap();
    let mesh = demo_marker_mesh();
    let mut stl = Vec::new();
    mesh.write_stl_binary(&mut stl).unwrap();
    std::fs::write(out.join("marker.stl"), stl).unwrap();
    let t = TemplateMarker::from_mesh(&mesh, Point3::origin()).unwrap();
    let opts = TemplateOptions::for_template(&t);
    let mut lines =
        vec!["scene,points,marker_points,pose,ref_err,our_status,our_err,our_ms".to_string()];
    // the benchmark's eight scenes and twelve held-out ones
    for seed in (500..508).chain(2000..2012) {
        let (truth, scene) = mesh_scene::scene_of(&demo_marker_mesh(), seed, 0.05, 50.0);
        let mut rng = ChaCha8Rng::seed_from_u64(seed - 500);
        let labelled = render_raycast(&scene, &mut rng);
        let scan: Vec<Point3<f64>> = labelled.iter().map(|(p, _)| *p).collect();
        let clean: Vec<Point3<f64>> = labelled
            .iter()
            .filter(|(_, s)| *s == PointSource::Cap)
            .map(|(p, _)| *p)
            .collect();
        let id = format!("t{seed}");
        let mut f = std::fs::File::create(out.join(format!("{id}.ply"))).unwrap();
        write_ply_binary(&mut f, &scan, None, PlyScalar::F64).unwrap();
        let mut known = opts.clone();
        known.initial = Some(truth);
        known.detect = false;
        let truth_c = truth * Point3::origin();
        let reference = locate_template(&clean, &t, &known).unwrap();
        let t0 = std::time::Instant::now();
        let res = locate_template(&scan, &t, &opts);
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let (status, err) = match res {
            Ok(fit) => ("ok", (fit.center - truth_c).norm()),
            Err(_) => ("none", f64::NAN),
        };
        let m = truth.to_homogeneous();
        let pose: Vec<String> = (0..16)
            .map(|k| format!("{:?}", m[(k / 4, k % 4)]))
            .collect();
        lines.push(format!(
            "{id},{},{},{},{:?},{status},{err:?},{ms:.2}",
            scan.len(),
            clean.len(),
            pose.join(" "),
            (reference.center - truth_c).norm(),
        ));
    }
    std::fs::write(out.join("scenes.csv"), lines.join("\n") + "\n").unwrap();
}
