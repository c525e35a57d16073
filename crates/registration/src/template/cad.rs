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
    let spacing = point_spacing(crop);
    let reach = surface::Reach {
        max_distance: reach,
        max_iterations: opts.icp.max_iterations.min(20),
        slack: spacing,
        lever: template.extent().1,
    };
    let surface_fit = |start: &Isometry3<f64>| {
        surface::fit_to_surface(crop, mesh, start, &template.tool_point, reach)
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
    s = slide_to_the_edges(s, crop, mesh, spacing, &surface_fit)?;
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
    refuse_contradicted(scan, crop, spacing, template, opts, mesh, &mut fit)?;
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

/// Crop points counted at each trial move of [`slide_to_the_edges`].
const SLIDE_POINTS: usize = 1000;

/// Points past a face's edge by more than the noise band fall out of the Tukey weights, so a
/// fit can stop with an edge short of the last row of its face's points, up to a point
/// spacing off along the direction only the edges fix (the weakest: the extrusion of a prism
/// seen on its sides). Along that direction the crop's points on the surface are counted at
/// moves of a quarter, a half, three quarters and one spacing either way (on at most
/// `SLIDE_POINTS` of them); where more lie on it, the fit is restarted, and kept if it
/// explains more of the crop.
///
/// Where the points' residuals do not fix that direction to within a spacing, the counts
/// say whether the edges do: a row of points leaves the surface a spacing either way (at
/// least 3 points each way); otherwise the pose is not fixed by the view. Where the edges
/// fix it (the residuals not at all, or the count unchanged a quarter spacing either way:
/// the few points past an edge that the residuals see say less than their curvature
/// claims), the σ there is at least that of the span over which the count stays within a
/// point of its best (uniform over it; each end found to a sixteenth of a spacing).
fn slide_to_the_edges(
    mut s: surface::SurfaceFit,
    crop: &[Point3<f64>],
    mesh: &TriMesh,
    spacing: f64,
    surface_fit: &dyn Fn(&Isometry3<f64>) -> Option<surface::SurfaceFit>,
) -> Result<surface::SurfaceFit, TemplateError> {
    let sub = super::strided(crop, SLIDE_POINTS);
    let quarters = [-4.0, -3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0, 4.0];
    let count = |s: &surface::SurfaceFit, mm: f64| {
        surface::explained_at(&sub, mesh, &s.slid(mm), 3.0 * s.sigma)
    };
    let counts = |s: &surface::SurfaceFit| quarters.map(|k| count(s, 0.25 * k * spacing));
    let mut c = counts(&s);
    let best = (0..quarters.len())
        .max_by_key(|&i| (c[i], i == 4))
        .unwrap_or(4);
    if c[best] > c[4] {
        if let Some(t) = surface_fit(&s.slid(0.25 * quarters[best] * spacing)) {
            if t.explained > s.explained {
                s = t;
                c = counts(&s);
            }
        }
    }
    let top = c[4];
    let unfixed = s.weakest > spacing;
    if unfixed && (c[0] + 3 > top || c[8] + 3 > top) {
        return Err(TemplateError::NotFixed {
            sigma: s.weakest,
            spacing,
        });
    }
    if unfixed || (c[3] + 1 >= top && c[5] + 1 >= top) {
        // each end of the span where the count stays within a point of the best: the first
        // quarter past it, then halved twice
        let end = |side: f64, quarters_in: &[usize]| {
            let k = quarters_in
                .iter()
                .position(|&i| c[i] + 1 < top)
                .map_or(4, |n| n + 1);
            let (mut inside, mut outside) = ((k - 1) as f64, k as f64);
            for _ in 0..2 {
                let mid = 0.5 * (inside + outside);
                if count(&s, side * 0.25 * mid * spacing) + 1 >= top {
                    inside = mid;
                } else {
                    outside = mid;
                }
            }
            0.125 * (inside + outside) * spacing
        };
        let span = end(-1.0, &[3, 2, 1, 0]) + end(1.0, &[5, 6, 7, 8]);
        s.set_weakest_sigma(span / 12f64.sqrt(), !unfixed);
    }
    Ok(s)
}

/// The free-space and edge checks of a fitted CAD template (`fit.seen_through` is set).
fn refuse_contradicted(
    scan: &[Point3<f64>],
    crop: &[Point3<f64>],
    spacing: f64,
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
        spacing,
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
