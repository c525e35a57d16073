//! The page's first sections: the verdict, the key figures, and the accuracy behind them.

use anyhow::Result;
use std::fmt::Write as _;

use super::model::groups_table;
use super::{esc, factor, fixed, mm, opt, sig, Page};
use crate::report::input::{Identification, Inputs};
use crate::report::plots;
use crate::report::summary::{Level, SetSummary, Summary};

pub(super) fn stats_rows(p: &mut Page, name: &str, s: Option<&SetSummary>) {
    match s {
        Some(s) => {
            let _ = write!(
                p.html,
                "<tr><th scope=\"row\" rowspan=\"2\">{name}</th><td class=\"num\" rowspan=\"2\">{}</td><td>before</td>\
                 <td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\" rowspan=\"2\">{}</td></tr>\n\
                 <tr><td>after</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr>\n",
                s.pairs,
                mm(s.before.mean_mm),
                mm(s.before.rms_mm),
                mm(s.before.max_mm),
                opt(s.improvement_rms, |f| format!("{}×", factor(f))),
                mm(s.after.mean_mm),
                mm(s.after.rms_mm),
                mm(s.after.max_mm),
            );
        }
        None => {
            let _ = writeln!(p.html, "<tr><th scope=\"row\">{name}</th><td class=\"num\">0</td><td colspan=\"5\" class=\"muted\">no pairs</td></tr>");
        }
    }
}

/// How the model was chosen, the noise model and repeatability, in words.
pub(super) fn accuracy_details(p: &mut Page, inp: &Inputs) -> Result<()> {
    let id = &inp.identification;
    let Some(a) = &id.accuracy else {
        return Ok(());
    };
    p.push("<h3>Accuracy, model choice and noise</h3>\n");
    let tau = id.model_choice.as_ref().and_then(|m| m.tau_mm);
    let _ = writeln!(
        p.html,
        "<p>The final model is fitted on every usable scan. Its accuracy is measured by {}-fold \
         cross-validation grouped by scan{}: each fold's scans are left out of a fit and the pairs \
         among them ({} in all) are predicted by it. Nominal {} mm, calibrated {} mm, predicted by \
         the noise model {} mm. Tikhonov prior toward the nominal: {} (chosen by the same \
         cross-validation).</p>",
        a.folds,
        id.fold_groups.map_or_else(String::new, |g| format!(
            " and by joints.csv's <code>group</code> column (its {g} groups each left out whole)"
        )),
        a.pairs,
        mm(a.nominal_rms),
        mm(a.calibrated_rms),
        mm(a.predicted_rms),
        esc(&tau.map_or("none".to_owned(), |t| format!("τ = {} mm", sig(t))))
    );
    candidates_table(p, id, a.nominal_rms);
    cv_figure(p, id, a.nominal_rms)?;
    families_table(p, id);
    group_check_table(p, id);
    compliance_tables(p, id);
    observations_note(p, id);
    groups_table(p, inp);
    joint_offsets_note(p, id);
    noise_notes(p, id);
    Ok(())
}

/// What the calibration fitted (distances or positions), the other observations on the same
/// folds and which the data favour, and, for positions, each frame's transform.
fn observations_note(p: &mut Page, id: &Identification) {
    let Some(this) = id.observations else {
        return;
    };
    let other = match &id.alternative {
        Some(alt) => {
            let verdict = match alt.favoured {
                Some(o) if o == this => format!("the data favour {}, which this run fitted", o.name()),
                Some(o) => format!(
                    "the data favour {}: <span class=\"code\">[measurement] observations = \"{}\"</span> would do better",
                    o.name(),
                    o.name()
                ),
                None => "no clear difference (within two standard errors)".to_owned(),
            };
            format!(
                " Fitted as {} instead, at the same Tikhonov strength and on the same folds, the left-out pairs are {} mm RMS (this run {} mm): {verdict}.",
                alt.observations.name(),
                mm(alt.cv_rms),
                mm(alt.chosen_rms)
            )
        }
        None => format!(
            " The other observations ({}) could not be fitted on these folds.",
            this.other().name()
        ),
    };
    let what = match this {
        calib::calibrate::Observations::Distances => "distances between two centres of one frame",
        calib::calibrate::Observations::Positions => {
            "positions: each centre against the model's marker point through its frame's rigid transform, identified with the robot"
        }
    };
    let _ = writeln!(p.html, "<p>Observations fitted: {what}.{other}</p>");
    if id.frames.is_empty() {
        return;
    }
    let cap = p.table_caption(
        "Each frame's transform (positions): where the calibrated robot's base is in the frame's coordinates, and its σ.",
    );
    let _ = writeln!(
        p.html,
        "{cap}<div class=\"scroll\"><table><thead><tr><th>frame</th><th class=\"num\">scans</th><th class=\"num\">base x</th><th class=\"num\">y</th><th class=\"num\">z</th>\
         <th class=\"num\">σ x</th><th class=\"num\">σ y</th><th class=\"num\">σ z</th><th class=\"num\">σ rotation (°, largest)</th></tr></thead><tbody>"
    );
    for (name, f) in &id.frames {
        let _ = writeln!(
            p.html,
            "<tr><td class=\"code\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>\
             <td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr>",
            esc(name),
            f.scans,
            mm(f.matrix[0][3]),
            mm(f.matrix[1][3]),
            mm(f.matrix[2][3]),
            sig(f.sigma_translation_mm[0]),
            sig(f.sigma_translation_mm[1]),
            sig(f.sigma_translation_mm[2]),
            sig(f.sigma_rotation_deg.iter().fold(0.0f64, |a, &b| a.max(b))),
        );
    }
    p.push("</tbody></table></div>\n");
}

/// The cross-validated RMS of each model candidate, the nominal first.
fn candidates_table(p: &mut Page, id: &Identification, nominal_rms: f64) {
    if let Some(m) = &id.model_choice {
        if !m.candidates.is_empty() {
            let cap = p.table_caption("Cross-validated distance RMS of each candidate, mm.");
            let _ = writeln!(p.html, "{cap}<div class=\"scroll\"><table><thead><tr><th>τ (mm)</th><th class=\"num\">RMS</th></tr></thead><tbody>");
            let _ = writeln!(
                p.html,
                "<tr><td>nominal</td><td class=\"num\">{}</td></tr>",
                mm(nominal_rms)
            );
            for c in &m.candidates {
                let _ = writeln!(
                    p.html,
                    "<tr><td>{}</td><td class=\"num\">{}</td></tr>",
                    c.tau.map_or("∞ (none)".to_owned(), sig),
                    mm(c.cv_rms)
                );
            }
            p.push("</tbody></table></div>\n");
        }
    }
}

/// The CV curve: each Tikhonov candidate's cross-validated RMS, the chosen one ringed, and the
/// nominal and the other families as levels.
fn cv_figure(p: &mut Page, id: &Identification, nominal_rms: f64) -> Result<()> {
    let Some(m) = id
        .model_choice
        .as_ref()
        .filter(|m| !m.candidates.is_empty())
    else {
        return Ok(());
    };
    let candidates: Vec<(Option<f64>, f64)> =
        m.candidates.iter().map(|c| (c.tau, c.cv_rms)).collect();
    // (a file written before `model_family`: the geometry when it improved on the nominal)
    let geometry_chosen = id
        .model_family
        .as_ref()
        .is_none_or(|f| f.chosen == calib::Family::Geometry)
        && id.accuracy.as_ref().is_some_and(|a| a.improved);
    let chosen = m
        .candidates
        .iter()
        .position(|c| c.tau == m.tau_mm)
        .filter(|_| geometry_chosen);
    let mut levels: Vec<(&str, f64)> = vec![("nominal", nominal_rms)];
    if let Some(f) = &id.model_family {
        for s in &f.families {
            if let (Some(v), calib::Family::Offsets | calib::Family::GeometryCompliance) =
                (s.cv_rms, s.family)
            {
                levels.push((s.family.name(), v));
            }
        }
    }
    let svg = plots::cv_curve(&candidates, chosen, &levels)?;
    let chosen_words = id.model_family.as_ref().map_or(String::new(), |f| {
        format!(" The family chosen: {}.", esc(f.chosen.name()))
    });
    p.figure(
        "fig-cv",
        &svg,
        "Cross-validated error of each model",
        &format!(
            "Distance RMS on the same {} left-out pairs: the geometry at each strength of the \
             Tikhonov prior toward the nominal (the ring: the one chosen among them), and the \
             nominal and the other families as dashed levels.{chosen_words}",
            id.accuracy.as_ref().map_or(0, |a| a.pairs)
        ),
    );
    Ok(())
}

/// The nested model families (nominal, offsets, geometry, geometry + joint compliance under
/// gravity) with their cross-validated RMS, what each was compared with, and the one chosen (an older
/// file without `model_family`: its `compliance.families`).
fn families_table(p: &mut Page, id: &Identification) {
    let rows: Vec<(String, Option<f64>, String, bool)> = match (&id.model_family, &id.compliance) {
        (Some(f), _) => f
            .families
            .iter()
            .map(|s| {
                (
                    s.family.name().to_owned(),
                    s.cv_rms,
                    match (s.compared_with, s.se_mm2) {
                        (Some(w), Some(se)) => {
                            format!("{} (σ of the difference {} mm²)", w.name(), sig(se))
                        }
                        _ => String::new(),
                    },
                    s.family == f.chosen,
                )
            })
            .collect(),
        (None, Some(c)) => c
            .families
            .iter()
            .map(|s| {
                (
                    s.family.clone(),
                    s.cv_rms,
                    String::new(),
                    s.family == c.family,
                )
            })
            .collect(),
        (None, None) => return,
    };
    let cap = p.table_caption(
        "Model families, cross-validated distance RMS on the same left-out pairs, mm (the chosen one marked).",
    );
    let _ = writeln!(p.html, "{cap}<div class=\"scroll\"><table><thead><tr><th>family</th><th class=\"num\">RMS</th><th>compared with</th><th>chosen</th></tr></thead><tbody>");
    for (family, rms, against, chosen) in &rows {
        let _ = writeln!(
            p.html,
            "<tr><td>{}</td><td class=\"num\">{}</td><td>{}</td><td>{}</td></tr>",
            esc(family),
            rms.map_or("not fitted in every fold".to_owned(), mm),
            esc(against),
            if *chosen { "✓" } else { "" }
        );
    }
    p.push("</tbody></table></div>\n");
    if let Some(f) = &id.model_family {
        let _ = writeln!(p.html, "<p>Rule: {}.</p>", esc(&f.rule));
    }
}

/// The groups that may disagree, left out whole (issue 44): each group's pairs under the nominal
/// and under the family fitted without it, and whether the gain holds.
fn group_check_table(p: &mut Page, id: &Identification) {
    let Some(g) = &id.group_check else {
        return;
    };
    let _ = writeln!(
        p.html,
        "<p>The session has {} {}: its {} was also cross-validated with {}. {}</p>",
        g.groups,
        esc(g.kind.name()),
        esc(g.family.name()),
        esc(&g.left_out_whole(mm)),
        if g.holds {
            "Its gain holds there."
        } else {
            "Its gain does not hold there, so the nominal is the result."
        }
    );
    if g.per_group.is_empty() {
        return;
    }
    let cap = p.table_caption(&format!(
        "Each group's left-out pairs with the group left out of the fit: distance RMS, mm ({} worse than the nominal marked).",
        g.family.name()
    ));
    let _ = writeln!(p.html, "{cap}<div class=\"scroll\"><table><thead><tr><th>frame</th><th>first scan</th><th class=\"num\">scans</th><th class=\"num\">pairs</th><th class=\"num\">nominal</th><th class=\"num\">{}</th><th>worse</th></tr></thead><tbody>", esc(g.family.name()));
    for r in &g.per_group {
        let _ = writeln!(
            p.html,
            "<tr><td>{}</td><td>{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td>{}</td></tr>",
            esc(&r.frame),
            esc(&r.first_scan),
            r.scans,
            r.pairs,
            mm(r.nominal_rms),
            mm(r.family_rms),
            if r.disagrees { "✗" } else { "" }
        );
    }
    p.push("</tbody></table></div>\n");
}

/// The compliance family: gravity, masses, the folds of whole groups and each loaded joint's
/// compliance.
fn compliance_tables(p: &mut Page, id: &Identification) {
    let Some(c) = &id.compliance else {
        return;
    };
    let _ = writeln!(
        p.html,
        "<p>Rule: {}. Gravity along ({}, {}, {}) in the base frame on {} kg of {}; \
         standard error of the difference {} mm². {}.</p>",
        esc(&c.rule),
        fixed(c.gravity_direction[0], 3),
        fixed(c.gravity_direction[1], 3),
        fixed(c.gravity_direction[2], 3),
        fixed(c.mass_kg, 2),
        if c.made_up_masses {
            "made-up masses along the links (<code>[gravity] compliance = \"links\"</code>: the \
             torques have gravity's shape, not its size, so the compliances are per made-up \
             N·m and give no stiffness)"
        } else {
            "the robot's masses"
        },
        sig(c.se_mm2),
        esc(&c.note)
    );
    if let Some(sf) = &c.sweep_folds {
        let _ = writeln!(
            p.html,
            "<p>Folds that leave out whole groups (those above; {} groups, {} scans; {} folds, {} left-out pairs): nominal {} mm, geometry {} mm, geometry+compliance {} mm.</p>",
            sf.sweeps,
            sf.scans,
            sf.folds,
            sf.pairs,
            mm(sf.nominal_rms),
            mm(sf.geometry_rms),
            sf.family_rms.map_or("not fitted in every fold".to_owned(), mm)
        );
    }
    let used = if c.family == "geometry+compliance" {
        "used"
    } else {
        "fitted, not used"
    };
    let cap = p.table_caption(&format!(
        "Each loaded joint's compliance ({used}): the deflection per unit of gravity torque, its σ, the stiffness it means and the joint's RMS torque over the scans."
    ));
    let _ = writeln!(p.html, "{cap}<div class=\"scroll\"><table><thead><tr><th>joint</th><th class=\"num\">compliance</th><th class=\"num\">σ</th><th>unit</th><th class=\"num\">stiffness</th><th class=\"num\">torque RMS</th></tr></thead><tbody>");
    for j in &c.joints {
        let _ = writeln!(
            p.html,
            "<tr><td class=\"code\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td>{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr>",
            esc(&j.joint),
            sig(j.compliance),
            sig(j.std),
            esc(&j.unit),
            j.stiffness.map_or("—".to_owned(), sig),
            fixed(j.torque_rms, 2)
        );
    }
    p.push("</tbody></table></div>\n");
}

/// The joint offsets alone and how much of the calibration they capture.
fn joint_offsets_note(p: &mut Page, id: &Identification) {
    if let Some(o) = &id.joint_offsets {
        let list: Vec<String> = id
            .joint_changes
            .iter()
            .filter_map(|j| {
                o.offsets_deg
                    .get(&j.name)
                    .map(|v| format!("{} {}°", esc(&j.name), fixed(*v, 4)))
                    .or_else(|| {
                        o.offsets_mm
                            .get(&j.name)
                            .map(|v| format!("{} {} mm", esc(&j.name), fixed(*v, 4)))
                    })
            })
            .collect();
        let _ = writeln!(
            p.html,
            "<p>Joint offsets alone (for controllers that accept nothing else; with the marker \
             point as the tool): {}. Cross-validated on the same pairs {} mm, against {} mm for \
             the nominal and {} mm for the full model: {}% of the calibration's reduction of the \
             mean square error.</p>",
            list.join(", "),
            mm(o.cv_rms),
            mm(o.nominal_rms),
            mm(o.full_rms),
            fixed(100.0 * o.captured, 0)
        );
    }
}

/// The noise model and the repeatability of the repeated poses.
fn noise_notes(p: &mut Page, id: &Identification) {
    if let Some(n) = &id.noise {
        let _ = writeln!(
            p.html,
            "<p>Noise model ({}; {} effective degrees of freedom): positioning {} mm per coordinate \
             (joint repeatability and unmodelled errors), centre measurement {} mm.</p>",
            esc(&n.source),
            fixed(n.dof, 0),
            mm(n.positioning_sigma),
            mm(n.measurement_sigma)
        );
        if let Some(r) = n.repeat_sigma {
            let _ = writeln!(
                p.html,
                "<p>The repeated poses alone give {} mm per coordinate of repeatability ({} degrees \
                 of freedom){}.</p>",
                sig(r),
                fixed(n.repeat_dof, 0),
                if r < 0.5 * n.positioning_sigma {
                    ": much less than the positioning noise of the residuals, which therefore holds errors the model does not describe"
                } else {
                    ""
                }
            );
        }
    }
    if let Some(r) = &id.repeatability {
        if let Some(rp) = r.rp_max {
            let _ = writeln!(
                p.html,
                "<p>Repeated poses: {} groups; ISO 9283 positional repeatability RP = l̄ + 3·S_l up to {} mm.</p>",
                r.groups.len(),
                mm(rp)
            );
            p.push("<ul class=\"dirs small\">\n");
            for g in &r.groups {
                let _ = writeln!(
                    p.html,
                    "<li>scans {}: RP {} mm</li>",
                    esc(&g.scans.join(", ")),
                    mm(g.rp)
                );
            }
            p.push("</ul>\n");
        }
    }
}

pub(super) fn kpi(p: &mut Page, key: &str, value: &str, detail: &str) {
    let _ = writeln!(
        p.html,
        "<div class=\"kpi\"><div class=\"k\">{key}</div><div class=\"v\">{value}</div><div class=\"d\">{detail}</div></div>"
    );
}

pub(super) fn summary_section(p: &mut Page, inp: &Inputs, s: &Summary) {
    let id = &inp.identification;
    p.push("<section id=\"summary\">\n");
    let level = match s.level {
        Level::Good => "good",
        Level::Fair => "fair",
        Level::Poor => "poor",
        Level::Unknown => "unknown",
    };
    let _ = writeln!(
        p.html,
        "<div class=\"verdict {level}\" role=\"status\">{}</div>",
        esc(&s.verdict)
    );

    key_figures(p, s);
    let cap = p.table_caption(
        "Distance error before (nominal model) and after calibration, mm. Mean is of |error|.",
    );
    let _ = write!(
        p.html,
        "{cap}<div class=\"scroll\"><table>\n<thead><tr><th>set</th><th class=\"num\">pairs</th><th>model</th>\
         <th class=\"num\">mean</th><th class=\"num\">RMS</th><th class=\"num\">max</th><th class=\"num\">improvement</th></tr></thead>\n<tbody>\n"
    );
    stats_rows(p, "training", s.training.as_ref());
    stats_rows(p, "validation", s.validation.as_ref());
    p.push("</tbody></table></div>\n");

    pairs_by_mode(p, inp);
    // positions fix where the base is in each frame (its transform, identified with the robot)
    let base = if id.frames.is_empty() {
        "not the base's absolute pose"
    } else {
        "and, with each frame's transform identified beside it (positions), where its base is in that frame"
    };
    let _ = writeln!(
        p.html,
        "<p class=\"caveat\"><b>What distances can and cannot tell.</b> The marker distances do not change when the \
         whole robot is moved rigidly, so they fix the kinematic model only up to a rigid motion of its base: the \
         calibrated model ({robot}) reproduces the distances between tool positions, {base}. \
         {r} of {n} parameter combinations are identifiable; the others are held at their nominal values.</p>",
        robot = esc(&id.robot),
        r = s.rank,
        n = s.parameters,
    );
    p.push("</section>\n");
}

/// The key figures, one box each: accuracy, result, errors, improvement, rank, scans, pairs,
/// solver.
fn key_figures(p: &mut Page, s: &Summary) {
    p.push("<div class=\"kpis\">\n");
    accuracy_figures(p, s);
    error_figures(p, s);
    kpi(
        p,
        "identifiable",
        &format!("{} of {}", s.rank, s.parameters),
        &format!("rank of the Jacobian; {} joints, 4n+3 parameters", s.joints),
    );
    // (rows: a scan that measures several markers is a row per marker)
    let poses = match s.scans.poses {
        Some(n) if n != s.scans.used => format!("; {n} poses, several markers each"),
        _ => String::new(),
    };
    kpi(
        p,
        "scans used",
        &format!("{} of {}", s.scans.used, s.scans.total),
        &format!("{} flagged{poses}", s.scans.flagged),
    );
    kpi(
        p,
        "pairs",
        &format!(
            "{} + {}",
            s.training.as_ref().map_or(0, |t| t.pairs),
            s.validation.as_ref().map_or(0, |v| v.pairs)
        ),
        "training + validation",
    );
    let conv = match s.converged {
        Some(true) => "converged",
        Some(false) => "not converged",
        None => "—",
    };
    kpi(p, "solver", conv, &format!("{} iterations", s.iterations));
    p.push("</div>\n");
}

/// The cross-validated accuracy and whether the calibration was kept.
fn accuracy_figures(p: &mut Page, s: &Summary) {
    if let Some(a) = &s.accuracy {
        kpi(
            p,
            "cross-validated RMS",
            &format!("{} mm", mm(a.calibrated_rms)),
            &format!(
                "nominal {} mm; predicted {} mm; {} folds",
                mm(a.nominal_rms),
                mm(a.predicted_rms),
                a.folds
            ),
        );
        kpi(
            p,
            "result",
            if a.improved {
                "calibrated"
            } else {
                "nominal kept"
            },
            &format!(
                "{}× on left-out scans",
                factor(a.nominal_rms / a.calibrated_rms.max(1e-300))
            ),
        );
    }
}

/// The distance error after calibration and the improvement, on validation pairs if any.
fn error_figures(p: &mut Page, s: &Summary) {
    match (&s.validation, &s.training) {
        (Some(v), _) => kpi(
            p,
            "validation RMS",
            &format!("{} mm", mm(v.after.rms_mm)),
            &format!(
                "before {} mm; max {} mm",
                mm(v.before.rms_mm),
                mm(v.after.max_mm)
            ),
        ),
        (None, Some(t)) => kpi(
            p,
            "training RMS",
            &format!("{} mm", mm(t.after.rms_mm)),
            &format!("before {} mm; no validation pairs", mm(t.before.rms_mm)),
        ),
        (None, None) => kpi(p, "distance error", "—", "no pairs"),
    }
    let imp = s
        .validation
        .as_ref()
        .or(s.training.as_ref())
        .and_then(|x| x.improvement_rms);
    kpi(
        p,
        "improvement",
        &opt(imp, |f| format!("{}×", factor(f))),
        if s.validation.is_some() {
            "validation RMS, before / after"
        } else {
            "training RMS, before / after"
        },
    );
}

/// How many pairs each measurement mode gave, training + validation.
fn pairs_by_mode(p: &mut Page, inp: &Inputs) {
    // pairs per measurement mode and set
    let mut modes: std::collections::BTreeMap<&str, (usize, usize)> = Default::default();
    for pair in &inp.pairs {
        let e = modes
            .entry(pair.mode.as_deref().unwrap_or("—"))
            .or_default();
        if pair.is_validation() {
            e.1 += 1
        } else {
            e.0 += 1
        }
    }
    if !modes.is_empty() {
        let list: Vec<String> = modes
            .iter()
            .map(|(m, (t, v))| format!("{} {t} + {v}", esc(m)))
            .collect();
        let _ = writeln!(
            p.html,
            "<p class=\"muted\">Pairs by measurement mode (training + validation): {}.</p>",
            list.join("; ")
        );
    }
}
