//! Scan ingest and registration: PLY I/O, kd-tree neighbourhoods, sphere and template marker
//! fitting, ICP. Pure: no file-system work beyond reading/writing PLY.

// ---- PLY, synthetic scenes, sphere marker ----
pub mod ply;
pub mod sphere;
mod sphere_vote;
pub mod synthetic;
pub use ply::{
    read_ply, read_ply_bytes, read_ply_bytes_with, write_ply_binary, LengthUnit, PlyError,
    PlyErrorKind, PlyRead, PlyScalar, PointCloud, ReadPath, UnknownLengthUnit,
};
pub use sphere::{
    fit_center_known_radius, fit_sphere_marker, SphereError, SphereFit, SphereOptions,
};
pub use synthetic::{
    render_cell_clutter, render_marker_scene, render_marker_scene_labelled, Background,
    CellClutter, MarkerScene, PointSource, Stem,
};

// ---- kd-tree, normals, ICP, template marker ----
pub mod icp;
pub mod kdtree;
pub mod normals;
pub mod template;
pub mod xyz;
pub use icp::{
    icp, icp_to_target, IcpError, IcpMethod, IcpOptions, IcpResult, IcpTarget, RobustKernel,
};
pub use kdtree::{KdTree, Neighbour};
pub use normals::{estimate_normals, estimate_normals_towards, orient_towards};
pub use template::{
    locate_template, SearchRegion, TemplateError, TemplateFit, TemplateMarker, TemplateOptions,
};
pub use xyz::{read_xyz, read_xyz_str, XyzError, XyzRead};
