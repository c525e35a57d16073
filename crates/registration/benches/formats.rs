//! Scan-format read benchmarks, per million points: PLY (binary float, the fast path), E57,
//! LAS, LAZ, PCD binary and binary_compressed, through `read_scan_bytes` from bytes in memory.
//! The files are written by the reference writers (pye57, laspy, Open3D) with
//! `bench/scan_formats.py`, which also times those libraries' readers on them and prints the
//! ratios; a file that is absent is skipped with a message.
//!
//! cargo bench -p registration --bench formats
#![expect(
    clippy::unwrap_used,
    reason = "a test or benchmark: a failed unwrap is its message"
)]

use std::path::PathBuf;

use registration::{read_scan_bytes, LengthUnit, ScanFormat};

fn main() {
    divan::main();
}

fn dir() -> PathBuf {
    std::env::temp_dir()
        .join("registration-bench")
        .join("formats")
}

fn bench(b: divan::Bencher, name: &str, format: ScanFormat) {
    let path = dir().join(name);
    let Ok(bytes) = std::fs::read(&path) else {
        eprintln!(
            "skipped {name}: {} is absent (python3 bench/scan_formats.py writes it)",
            path.display()
        );
        return;
    };
    b.bench(|| {
        let scan = read_scan_bytes(format, &bytes, LengthUnit::Millimetre).unwrap();
        assert_eq!(scan.cloud.points.len(), 1_000_000);
        scan
    });
}

#[divan::bench(sample_count = 15)]
fn ply_1m(b: divan::Bencher) {
    bench(b, "points_1m.ply", ScanFormat::Ply);
}

#[divan::bench(sample_count = 15)]
fn e57_1m(b: divan::Bencher) {
    bench(b, "points_1m.e57", ScanFormat::E57);
}

#[divan::bench(sample_count = 15)]
fn las_1m(b: divan::Bencher) {
    bench(b, "points_1m.las", ScanFormat::Las);
}

#[divan::bench(sample_count = 15)]
fn laz_1m(b: divan::Bencher) {
    bench(b, "points_1m.laz", ScanFormat::Las);
}

#[divan::bench(sample_count = 15)]
fn pcd_binary_1m(b: divan::Bencher) {
    bench(b, "points_1m_binary.pcd", ScanFormat::Pcd);
}

#[divan::bench(sample_count = 15)]
fn pcd_compressed_1m(b: divan::Bencher) {
    bench(b, "points_1m_compressed.pcd", ScanFormat::Pcd);
}
