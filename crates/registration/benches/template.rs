//! CAD-template marker location (target: ≤ 50 ms median on a 50k-point scan): the demo mesh
//! marker on a stem and flange in front of a wall, ray-cast (tests/mesh_scene.rs), detected in
//! the whole scan (point pair features), refined (ICP on samples, then point-to-surface on the
//! parry TriMesh) and checked (free space). Eight scenes, one located per iteration; the
//! template's model (samples, PPF table) is built once outside the timing, as a session does.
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

static FIXTURE: LazyLock<Fixture> = LazyLock::new(|| {
    let template = TemplateMarker::from_mesh(&demo_marker_mesh(), Point3::origin()).unwrap();
    let opts = TemplateOptions::for_template(&template);
    let scans: Vec<Vec<Point3<f64>>> = (0..8)
        .map(|seed| {
            let (_, scene) = mesh_scene::scene(500 + seed, 0.05, 50.0);
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            render_raycast(&scene, &mut rng)
                .into_iter()
                .map(|(p, _)| p)
                .collect()
        })
        .collect();
    // the model is built on first use: once, here
    locate_template(&scans[0], &template, &opts).unwrap();
    Fixture {
        template,
        opts,
        scans,
    }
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
