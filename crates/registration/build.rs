//! `SOURCE_HASHES` (src/lib.rs): this crate's source files and their hashes (crates/source-hashes).
fn main() {
    source_hashes::write_table();
}
