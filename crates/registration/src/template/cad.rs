//! The last stage of a CAD template: the surface fit from where the sample-based ICP left
//! the pose, then the checks that refuse a pose the scan contradicts (a face matched to a
//! flange, a plate or a wall): the share of the crop on the surface, the free-space check
//! (the scanner must not have seen through the marker) and the edge check (the scanned
//! surface must not go on past the marker's edges).

use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use parry3d_f64::shape::TriMesh;

use super::{
    checks, point_spacing, surface, TemplateError, TemplateFit, TemplateMarker, TemplateOptions,
    CONFIDENT_FITNESS,
};
use crate::icp::IcpOptions;

/// A CAD-template fit is refused when the scanner saw through more than this fraction of the
/// marker surface that faces it (with a return at or behind it) ...
pub(super) const MAX_SEEN_THROUGH: f64 = 0.05;
/// ... or when more scan points than this fraction of those on its surface continue one of its
/// faces past the marker's edge (a face matched to a larger flat object).
pub(super) const MAX_CONTINUING: f64 = 0.05;

/// `fit`: the ICP result (`scan_from_template` and its statistics); `schedule`: the ICP stages
/// that ran (the surface fit takes correspondences out to the last of them).
pub(super) fn finish(
    scan: &[Point3<f64>],
    crop: &[Point3<f64>],
    template: &TemplateMarker,
    opts: &TemplateOptions,
    mesh: &TriMesh,
    schedule: &IcpOptions,
    mut fit: TemplateFit,
) -> Result<TemplateFit, TemplateError> {
    // correspondences out to the stage before the last ICP stage (the coarse stages may leave
    // a face a stage's distance off); the graduated Tukey weights settle the noise band
    let d = &schedule.max_distances;
    let reach = d
        .len()
        .checked_sub(2)
        .map_or_else(|| *d.last().unwrap_or(&1.0), |k| d[k]);
    let surface_fit = |start: &Isometry3<f64>| {
        surface::fit_to_surface(
            crop,
            mesh,
            start,
            &template.tool_point,
            reach,
            opts.icp.max_iterations.min(20),
        )
    };
    let Some(mut s) = surface_fit(&fit.scan_from_template) else {
        return Err(TemplateError::NotFound {
            best_fitness_pct: 100.0 * fit.fitness,
            needed_pct: 100.0 * opts.min_fitness,
            crop: crop.len(),
        });
    };
    if (s.explained as f64) < CONFIDENT_FITNESS * crop.len() as f64 {
        s = best_basin(s, 0.05 * template.extent().1, &surface_fit);
    }
    fit.scan_from_template = s.scan_from_template;
    fit.center = s.scan_from_template * template.tool_point;
    fit.rmse = s.rms;
    fit.inliers = s.inliers;
    fit.iterations += s.iterations;
    fit.covariance = Some(s.tool_covariance);
    // the share of the crop on the surface, within the noise band: a marker face matched
    // to a flange or a wall leaves the rest of that object unexplained
    fit.fitness = s.explained as f64 / crop.len().max(1) as f64;
    if fit.fitness < opts.min_fitness {
        return Err(TemplateError::NotFound {
            best_fitness_pct: 100.0 * fit.fitness,
            needed_pct: 100.0 * opts.min_fitness,
            crop: crop.len(),
        });
    }
    refuse_contradicted(scan, crop, template, opts, mesh, &mut fit)?;
    Ok(fit)
}

/// A fit that leaves much of its crop off the surface may sit in a neighbouring basin (the ICP
/// on samples can stop a face a millimetre along its edge, where the points still lie on the
/// face): restarts shifted by `step` along each template axis, the one that puts the most
/// points on the surface kept, in rounds while one improves (a basin or two away at most).
fn best_basin(
    mut s: surface::SurfaceFit,
    step: f64,
    surface_fit: &dyn Fn(&Isometry3<f64>) -> Option<surface::SurfaceFit>,
) -> surface::SurfaceFit {
    let shifts = [
        Vector3::x(),
        -Vector3::x(),
        Vector3::y(),
        -Vector3::y(),
        Vector3::z(),
        -Vector3::z(),
    ];
    for _ in 0..4 {
        let before = s.explained;
        for axis in shifts {
            let start = s.scan_from_template * Translation3::from(axis * step);
            if let Some(t) = surface_fit(&start) {
                if t.explained > s.explained {
                    s = t;
                }
            }
        }
        if s.explained == before {
            break;
        }
    }
    s
}

/// The free-space and edge checks of a fitted CAD template (`fit.seen_through` is set).
fn refuse_contradicted(
    scan: &[Point3<f64>],
    crop: &[Point3<f64>],
    template: &TemplateMarker,
    opts: &TemplateOptions,
    mesh: &TriMesh,
    fit: &mut TemplateFit,
) -> Result<(), TemplateError> {
    let (tc, r) = template.extent();
    let normals = template.normals(opts.normal_neighbours);
    let sight = checks::Sight {
        scan,
        scanner_origin: opts.scanner_origin,
        spacing: point_spacing(crop),
        sigma: fit.rmse,
    };
    let free = checks::free_space(
        &sight,
        &template.points,
        &normals,
        &fit.scan_from_template,
        &(fit.scan_from_template * tc),
        r,
    );
    let fraction = free.seen_through_fraction();
    let cont = checks::continuation(
        crop,
        mesh,
        &fit.scan_from_template,
        3.0 * fit.rmse.max(1e-3),
        0.3 * r,
    );
    fit.seen_through = Some(fraction);
    if fraction > MAX_SEEN_THROUGH {
        return Err(TemplateError::SeenThrough {
            pct: 100.0 * fraction,
            tested: free.supported + free.seen_through,
        });
    }
    let continuing = cont.continuing as f64 / cont.on_surface.max(1) as f64;
    if continuing > MAX_CONTINUING {
        return Err(TemplateError::SurfaceContinues {
            pct: 100.0 * continuing,
        });
    }
    Ok(())
}
