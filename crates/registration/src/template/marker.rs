//! The template marker model: its surface points (and, from a CAD mesh, its surface), the tool
//! point, and what is built from them once and shared by every scan of a session (normals and
//! the point-pair-feature table).

use std::sync::{Arc, OnceLock};

use nalgebra::{Point3, Vector3};
use parry3d_f64::shape::TriMesh;

use super::{centroid, ppf, TemplateOptions};
use crate::kdtree::KdTree;
use crate::mesh::{Mesh, MeshError};
use crate::normals::estimate_normals_with_tree;

/// A marker model: surface points in the template frame (mm), the tool point in that frame,
/// and, for a CAD template, the marker's true surface.
#[derive(Clone, Debug)]
pub struct TemplateMarker {
    pub(super) points: Vec<Point3<f64>>,
    /// The tool point (template frame, mm); the fit reports where it is in the scan.
    pub tool_point: Point3<f64>,
    /// The CAD surface ([`TemplateMarker::from_mesh`]): the final fit is point-to-surface
    /// against it; `points` are samples of it for the coarse stages.
    pub(super) surface: Option<Arc<TriMesh>>,
    /// Centroid of `points` and their largest distance from it (the points never change).
    extent: (Point3<f64>, f64),
    /// Normals of `points` and the point-pair-feature model, built on first use and shared by
    /// every scan located with this template.
    prepared: Arc<OnceLock<Prepared>>,
}

#[derive(Debug)]
struct Prepared {
    normals: Vec<Vector3<f64>>,
    /// The neighbour count the normals were estimated with (`None`: a mesh's own normals).
    normals_k: Option<usize>,
    /// With the neighbour count and sampling step it was built with.
    ppf: OnceLock<(usize, u64, ppf::PpfModel)>,
}

impl TemplateMarker {
    /// A template from surface points (e.g. a scan of the marker), normals estimated.
    pub fn from_points(points: Vec<Point3<f64>>, tool_point: Point3<f64>) -> Self {
        Self {
            extent: extent(&points),
            points,
            tool_point,
            surface: None,
            prepared: Default::default(),
        }
    }

    /// A template from a CAD mesh: the surface for the final fit, and samples of it every
    /// 2% of the mesh's radius (normals from the triangles, pointing out by the winding).
    pub fn from_mesh(mesh: &Mesh, tool_point: Point3<f64>) -> Result<Self, MeshError> {
        let trimesh = mesh.trimesh()?;
        let (_, r) = extent(&mesh.vertices);
        let (points, normals) = mesh.sample_surface(0.02 * r);
        let prepared = OnceLock::new();
        let _ = prepared.set(Prepared {
            normals,
            normals_k: None,
            ppf: OnceLock::new(),
        });
        Ok(Self {
            extent: extent(&points),
            points,
            tool_point,
            surface: Some(Arc::new(trimesh)),
            prepared: Arc::new(prepared),
        })
    }

    /// The template's surface points (template frame, mm).
    pub fn points(&self) -> &[Point3<f64>] {
        &self.points
    }

    /// The CAD surface, for a template made from a mesh.
    pub fn surface(&self) -> Option<&TriMesh> {
        self.surface.as_deref()
    }

    pub(crate) fn shared_surface(&self) -> Option<Arc<TriMesh>> {
        self.surface.clone()
    }

    /// Centroid and the largest distance of a template point from it.
    pub fn extent(&self) -> (Point3<f64>, f64) {
        self.extent
    }

    /// The template's normals: cached, unless they were estimated with another neighbour count.
    pub(super) fn normals(&self, k: usize) -> std::borrow::Cow<'_, [Vector3<f64>]> {
        let estimate = || {
            let tree = KdTree::new(&self.points);
            estimate_normals_with_tree(&self.points, &tree, k)
        };
        let p = self.prepared.get_or_init(|| Prepared {
            normals: estimate(),
            normals_k: Some(k),
            ppf: OnceLock::new(),
        });
        match p.normals_k {
            Some(kk) if kk != k => estimate().into(),
            _ => p.normals.as_slice().into(),
        }
    }

    /// The point-pair-feature model: cached for the first options it is asked with, built
    /// afresh (into `fresh`) for others.
    pub(super) fn ppf_model<'a>(
        &'a self,
        opts: &TemplateOptions,
        fresh: &'a mut Option<ppf::PpfModel>,
    ) -> &'a ppf::PpfModel {
        let normals = self.normals(opts.normal_neighbours);
        let build = || {
            let (_, r) = self.extent();
            ppf::PpfModel::new(
                &self.points,
                &normals,
                self.surface.is_some(),
                2.0 * r,
                opts.ppf_sampling,
            )
        };
        let key = (opts.normal_neighbours, opts.ppf_sampling.to_bits());
        let p = self.prepared.get().expect("normals() initialised it");
        let (k, s, model) = p.ppf.get_or_init(|| (key.0, key.1, build()));
        if (*k, *s) == key {
            model
        } else {
            fresh.insert(build())
        }
    }
}

fn extent(points: &[Point3<f64>]) -> (Point3<f64>, f64) {
    let c = centroid(points);
    let r = points.iter().map(|p| (p - c).norm()).fold(0.0, f64::max);
    (c, r)
}
