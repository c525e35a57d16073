//! A build-script helper: each of a crate's source files and a hash of its text (FNV-1a, 64 bits),
//! written where the crate's `SOURCE_HASHES` includes it. The pipeline's stage caches key on the
//! code they run with these, so a change of the code is never answered from an old cache entry,
//! and no crate reads another's files (`cargo package` builds each crate alone).
#![warn(missing_docs)]
use std::path::Path;

/// Writes `OUT_DIR/source_hashes.rs`: a `&[(&str, u64)]` of every `.rs` file under the
/// crate's `src/` (its path there, sorted) and the FNV-1a hash (64 bits) of its bytes; and tells
/// cargo to run the build script again when `src/` changes. Call it from the crate's `build.rs`.
pub fn write_table() {
    println!("cargo:rerun-if-changed=src");
    let src = Path::new(&std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets it")).join("src");
    let mut files = Vec::new();
    let mut dirs = vec![src.clone()];
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir).expect("src is readable") {
            let path = entry.expect("src is listable").path();
            if path.is_dir() {
                dirs.push(path);
            } else if path.extension().is_some_and(|e| e == "rs") {
                let bytes = std::fs::read(&path).expect("a source file is readable");
                let hash = bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
                    (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
                });
                let rel = path.strip_prefix(&src).expect("under src");
                files.push((rel.to_string_lossy().replace('\\', "/"), hash));
            }
        }
    }
    files.sort();
    let body: String = files
        .iter()
        .map(|(name, hash)| format!("    ({name:?}, {hash:#018x}),\n"))
        .collect();
    let out = Path::new(&std::env::var("OUT_DIR").expect("cargo sets it")).join("source_hashes.rs");
    std::fs::write(out, format!("&[\n{body}]\n")).expect("OUT_DIR is writable");
}
