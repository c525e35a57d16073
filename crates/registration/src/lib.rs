//! Scan ingest and registration: PLY I/O, kd-tree neighbourhoods, sphere and template marker
//! fitting, ICP. Pure: no file-system work beyond reading/writing PLY.
//!
//! The public items are the ones listed below, each from its module (the modules themselves
//! are private, so every item has one path): scan files of every format through one seam
//! ([`ScanFormat`], [`read_scan_bytes`]: PLY, E57, LAS/LAZ, PCD, PTS, PTX, xyz) and PLY
//! writing; the sphere marker fit and its reference estimator; synthetic scenes for tests and
//! `pipeline simulate`; the kd-tree, normals, ICP and the template marker (from points or a CAD
//! mesh: STL or PLY with faces); ray-cast scenes of parry shapes for the simulator.
#![warn(missing_docs)]
// product code: a function over 80 lines (clippy.toml) is split by its steps, or says why
// it is one piece with #[expect(clippy::too_many_lines, reason = "…")] (tests may be long)
#![warn(clippy::too_many_lines)]

// ---- scan files (PLY, E57, LAS/LAZ, PCD, PTS, PTX, xyz) through one seam, synthetic scenes,
// sphere marker ----
mod formats;
mod ply;
mod scan;
mod sphere;
mod sphere_vote;
mod synthetic;
pub use formats::{in_foreign_decoder, FormatError};
pub use ply::{
    read_ply, read_ply_bytes, read_ply_bytes_with, write_ply_binary, LengthUnit, PlyError,
    PlyErrorKind, PlyRead, PlyScalar, PointCloud, ReadPath, UnknownLengthUnit,
};
pub use scan::{read_scan_bytes, Scan, ScanError, ScanFormat};
pub use sphere::{
    fit_center_known_radius, fit_sphere_marker, SphereError, SphereFit, SphereOptions,
};
pub use synthetic::{
    render_marker_scene, render_marker_scene_labelled, Background, MarkerScene, PointSource, Stem,
};
// a robot cell's clutter, for the tests and benchmarks of marker finding
#[cfg(any(test, feature = "testing"))]
mod cell_clutter;
#[cfg(any(test, feature = "testing"))]
pub use cell_clutter::{render_cell_clutter, CellClutter};

// ---- kd-tree, normals, ICP, template marker ----
mod icp;
mod kdtree;
mod mesh;
mod normals;
mod raycast;
mod template;
mod xyz;
pub use icp::{
    evaluate, icp, icp_to_target, IcpError, IcpMethod, IcpOptions, IcpResult, IcpTarget,
    RobustKernel,
};
pub use kdtree::{KdTree, Neighbour};
pub use mesh::{Mesh, MeshError};
pub use normals::{
    estimate_normals, estimate_normals_towards, orient_towards, smallest_eigenvector,
};
pub use raycast::{demo_marker_mesh, render_raycast, RaycastScene, SceneShape};
pub use template::{
    locate_template, orientations, SearchRegion, TemplateError, TemplateFit, TemplateMarker,
    TemplateOptions,
};
pub use xyz::{read_xyz, read_xyz_str, XyzError, XyzRead};

/// Each source file of this crate (its path under `src/`) and a hash of its text (FNV-1a, 64
/// bits), made by the build script: the pipeline's stage caches key on the code they run with it.
#[doc(hidden)]
pub const SOURCE_HASHES: &[(&str, u64)] = include!(concat!(env!("OUT_DIR"), "/source_hashes.rs"));
