//! CAD-template marker location (target: ≤ 50 ms median on a 50k-point scan): the demo mesh
//! marker on a stem and flange in front of a wall, ray-cast (tests/mesh_scene.rs), detected in
//! the whole scan (point pair features), refined (ICP on samples, then point-to-surface on the
//! parry TriMesh) and checked (free space). Eight scenes, one located per iteration; the
//! template's model (samples, PPF table) is built once outside the timing, as a session does.
//!
//! The same for two other shapes on the same mount (`cad_template_other_shapes`).
//!
//! cargo bench -p registration --bench template
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

#[path = "../tests/mesh_scene.rs"]
mod mesh_scene;

use std::sync::LazyLock;

use nalgebra::Point3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use registration::{
    demo_marker_mesh, locate_template, render_raycast, TemplateMarker, TemplateOptions,
};

fn main() {
    divan::main();
}

struct Fixture {
    template: TemplateMarker,
    opts: TemplateOptions,
    scans: Vec<Vec<Point3<f64>>>,
}

/// Eight scenes of `marker` (seeds 500–507), its model built once.
fn fixture(marker: &registration::Mesh) -> Fixture {
    let template = TemplateMarker::from_mesh(marker, Point3::origin()).unwrap();
    let opts = TemplateOptions::for_template(&template);
    let scans: Vec<Vec<Point3<f64>>> = (0..8)
        .map(|seed| {
            let (_, scene) = mesh_scene::scene_of(marker, 500 + seed, 0.05, 50.0);
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            render_raycast(&scene, &mut rng)
                .into_iter()
                .map(|(p, _)| p)
                .collect()
        })
        .collect();
    // the model is built on first use: once, here
    let _ = locate_template(&scans[0], &template, &opts);
    Fixture {
        template,
        opts,
        scans,
    }
}

static FIXTURE: LazyLock<Fixture> = LazyLock::new(|| fixture(&demo_marker_mesh()));

/// The same stem, flange and wall with two other shapes: a frustum (every side sloped) and
/// an L-shaped prism (not convex, its sides all parallel to one direction).
static OTHERS: LazyLock<[(&str, Fixture); 2]> = LazyLock::new(|| {
    [
        ("frustum", fixture(&mesh_scene::frustum())),
        ("l_prism", fixture(&mesh_scene::l_prism())),
    ]
});

/// One scan located per iteration, cycling through the eight.
#[divan::bench(sample_count = 40, sample_size = 1)]
fn cad_template_50k(bencher: divan::Bencher) {
    let f = &*FIXTURE;
    let mut i = 0;
    bencher.bench_local(|| {
        i = (i + 1) % f.scans.len();
        locate_template(&f.scans[i], &f.template, &f.opts).unwrap()
    });
}

/// As `cad_template_50k` for the other shapes (a scan the view leaves unfixed is timed as
/// its refusal).
#[divan::bench(args = ["frustum", "l_prism"], sample_count = 40, sample_size = 1)]
fn cad_template_other_shapes(bencher: divan::Bencher, shape: &str) {
    let f = &OTHERS.iter().find(|(n, _)| *n == shape).unwrap().1;
    let mut i = 0;
    bencher.bench_local(|| {
        i = (i + 1) % f.scans.len();
        locate_template(&f.scans[i], &f.template, &f.opts).is_ok()
    });
}

/// Building the template model once per session: samples of the mesh, normals and the
/// point-pair-feature table.
#[divan::bench(sample_count = 5)]
fn cad_template_model(bencher: divan::Bencher) {
    let f = &*FIXTURE;
    bencher.bench(|| {
        let t = TemplateMarker::from_mesh(&demo_marker_mesh(), Point3::origin()).unwrap();
        locate_template(&f.scans[0], &t, &f.opts).unwrap()
    });
}
