//! PLY read benchmarks. Side by side with Open3D: `python3 bench/ply_read_open3d.py` reads the
//! same files (the 2M-point file is shared through `bench_2m_path()`).
//!
//! cargo bench -p registration --bench ply
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

use std::path::{Path, PathBuf};

use nalgebra::Point3;
use rand::{Rng, SeedableRng};
use registration::{
    read_ply, read_ply_bytes_with, write_ply_binary, LengthUnit, PlyScalar, ReadPath,
};

fn main() {
    ensure_2m_file();
    divan::main();
}

fn bunny(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/stanford-bunny")
        .join(name)
}

/// The shared 2M-point binary little-endian float xyz file (same path as the Python script).
fn bench_2m_path() -> PathBuf {
    std::env::temp_dir()
        .join("registration-bench")
        .join("points_2m_f32_le.ply")
}

fn ensure_2m_file() {
    let p = bench_2m_path();
    if p.exists() {
        return;
    }
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let pts: Vec<Point3<f64>> = (0..2_000_000)
        .map(|_| {
            Point3::new(
                rng.random_range(-500.0..500.0),
                rng.random_range(-500.0..500.0),
                rng.random_range(200.0..1500.0),
            )
        })
        .collect();
    let mut bytes = Vec::new();
    write_ply_binary(&mut bytes, &pts, None, PlyScalar::F32).unwrap();
    std::fs::write(&p, bytes).unwrap();
}

/// File to points, as `pipeline` does it (read_ply includes the file read).
#[divan::bench(sample_count = 20)]
fn binary_2m_read_ply(b: divan::Bencher) {
    let p = bench_2m_path();
    b.bench(|| {
        read_ply(&p, LengthUnit::Millimetre)
            .unwrap()
            .cloud
            .points
            .len()
    });
}

/// Same file through the ply-rs-bw PropertyAccess path only (bytes already in memory).
#[divan::bench(sample_count = 5)]
fn binary_2m_library_path_in_memory(b: divan::Bencher) {
    let bytes = std::fs::read(bench_2m_path()).unwrap();
    b.bench(|| {
        read_ply_bytes_with(&bytes, LengthUnit::Millimetre, ReadPath::Library)
            .unwrap()
            .cloud
            .points
            .len()
    });
}

/// Fast path only (bytes already in memory).
#[divan::bench(sample_count = 20)]
fn binary_2m_fast_path_in_memory(b: divan::Bencher) {
    let bytes = std::fs::read(bench_2m_path()).unwrap();
    b.bench(|| {
        read_ply_bytes_with(&bytes, LengthUnit::Millimetre, ReadPath::Auto)
            .unwrap()
            .cloud
            .points
            .len()
    });
}

/// Stanford bunny bun000.ply: ascii, CRLF, 40 256 vertices plus a range_grid element.
#[divan::bench(sample_count = 30)]
fn bunny_ascii_read_ply(b: divan::Bencher) {
    let p = bunny("bun000.ply");
    b.bench(|| read_ply(&p, LengthUnit::Metre).unwrap().cloud.points.len());
}

#[divan::bench(sample_count = 20)]
fn write_2m_binary_f32(b: divan::Bencher) {
    let pts = read_ply(&bench_2m_path(), LengthUnit::Millimetre)
        .unwrap()
        .cloud
        .points;
    b.bench(|| {
        let mut out = Vec::with_capacity(24_000_100);
        write_ply_binary(&mut out, &pts, None, PlyScalar::F32).unwrap();
        out.len()
    });
}
