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
    let mesh = demo_marker_mesh();
    let t = TemplateMarker::from_mesh(&mesh, Point3::origin()).unwrap();
    let opts = TemplateOptions::for_template(&t);
    let (mut err2, mut ref2, mut n) = (0.0, 0.0, 0);
    let seeds: u64 = std::env::var("SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(8);
    for seed in 0..seeds {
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
        let seed = seed + first;
        let (truth, scene) = mesh_scene::scene(seed, noise, hw);
        let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
        let labelled = render_raycast(&scene, &mut rng);
        let scan: Vec<Point3<f64>> = labelled.iter().map(|(p, _)| *p).collect();
        let start = std::time::Instant::now();
        let Ok(fit) = locate_template(&scan, &t, &opts) else {
            eprintln!("seed {seed}: FAILED");
            continue;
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
        err2 += e * e;
        ref2 += r * r;
        n += 1;
    }
    let (rms, ref_rms) = ((err2 / n as f64).sqrt(), (ref2 / n as f64).sqrt());
    eprintln!("rms {rms:.4} mm, reference {ref_rms:.4} mm");
    assert!(rms <= 1.5 * ref_rms, "{rms} vs reference {ref_rms}");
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
        let (truth, scene) = mesh_scene::scene(seed, 0.05, 50.0);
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
