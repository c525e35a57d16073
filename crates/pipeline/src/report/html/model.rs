//! The model sections: joint screws, parameter groups, the DH table, identifiability.

use anyhow::Result;
use std::fmt::Write as _;

use super::summary::accuracy_details;
use super::{deg, esc, factor, fixed, mm, opt, ordered_methods, sci, sig, vec3, Page};
use crate::report::input::{ErrorStats, Identification, Inputs};
use crate::report::plots;

pub(super) fn screws_section(p: &mut Page, inp: &Inputs) {
    let id = &inp.identification;
    p.push("<section id=\"screws\">\n<h2>Joint screws</h2>\n");
    if id.accuracy.as_ref().is_some_and(|a| !a.improved) {
        p.push(
            "<p class=\"caveat\"><b>Not applied.</b> The calibrated model is not the result \
             (the verdict at the top says why): the identified screws below are the nominal ones, \
             and the parameter corrections and combinations further down describe the best \
             candidate fit, which was not used.</p>\n",
        );
    }
    if id
        .model_family
        .as_ref()
        .is_some_and(|f| f.chosen == calib::Family::Offsets)
    {
        p.push(
            "<p class=\"caveat\"><b>Joint offsets chosen.</b> The joint offsets alone predicted \
             left-out scans better than the full geometry: the identified screws below are the \
             nominal ones carried by the offsets of the joints before them, and the parameter \
             corrections and combinations further down describe the full geometric fit, which \
             was not used.</p>\n",
        );
    }
    p.push(
        "<p>Each joint's screw ξ = (v, w) at the home configuration: w is the unit axis direction, \
         v = −w × q for a point q on the axis (mm); a prismatic joint's screw is (v, 0) with v its unit \
         direction of motion. The change is given as the axis tilt (angle between nominal and \
         identified axis direction) and the axis shift (distance of the nominal axis point from the \
         identified axis; 0 for a prismatic joint, whose position does not matter).</p>\n",
    );
    let cap = p.table_caption("Nominal and identified joint screws (cf. Table 1 of Shen et al. 2018), with each joint's parameter corrections (identified − nominal) and their σ.");
    let _ = write!(
        p.html,
        "{cap}<div class=\"scroll\"><table>\n<thead><tr><th>joint</th><th>model</th><th class=\"num\">w<sub>x</sub></th>\
         <th class=\"num\">w<sub>y</sub></th><th class=\"num\">w<sub>z</sub></th><th class=\"num\">v<sub>x</sub> mm</th>\
         <th class=\"num\">v<sub>y</sub> mm</th><th class=\"num\">v<sub>z</sub> mm</th><th class=\"num\">tilt °</th>\
         <th class=\"num\">shift mm</th><th>corrections ± σ</th></tr></thead>\n<tbody>\n"
    );
    screw_rows(p, id);
    if id.joint_changes.is_empty() {
        p.push("<tr><td colspan=\"11\" class=\"muted\">no joint changes recorded</td></tr>\n");
    }
    p.push("</tbody></table></div>\n");

    marker_point_note(p, id);
    dh_table(p, inp);
    p.push("</section>\n");
}

/// The rows of the screws table: per joint, nominal and identified screw, tilt, shift and the
/// joint's parameter corrections.
fn screw_rows(p: &mut Page, id: &Identification) {
    for (j, jc) in id.joint_changes.iter().enumerate() {
        let params: Vec<String> = id
            .parameter_list
            .iter()
            .filter(|q| q.joint == Some(j))
            .map(|q| {
                // the row names the joint already
                let name = q
                    .name
                    .strip_prefix(&format!("{} ", jc.name))
                    .unwrap_or(&q.name);
                format!(
                    "<span class=\"nw\">{} {} ± {}</span>",
                    esc(name),
                    sig(q.value),
                    opt(q.std, sig)
                )
            })
            .collect();
        let row = |model: &str, s: &crate::report::input::Screw| {
            format!(
                "<td>{model}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>\
                 <td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>",
                fixed(s.w[0], 4),
                fixed(s.w[1], 4),
                fixed(s.w[2], 4),
                mm(s.v[0]),
                mm(s.v[1]),
                mm(s.v[2]),
            )
        };
        let _ = write!(
            p.html,
            "<tr><th scope=\"row\" rowspan=\"2\">{name}</th>{nom}<td class=\"num\" rowspan=\"2\">{tilt}</td>\
             <td class=\"num\" rowspan=\"2\">{shift}</td><td rowspan=\"2\" class=\"code\">{params}</td></tr>\n\
             <tr class=\"ident\">{cal}</tr>\n",
            name = esc(&jc.name),
            nom = row("nominal", &jc.nominal),
            cal = row("identified", &jc.calibrated),
            tilt = deg(jc.tilt_deg),
            shift = mm(jc.shift_mm),
            params = if params.is_empty() { "—".to_owned() } else { params.join("<br>") },
        );
    }
}

/// The marker point, nominal and identified, and its parameters.
fn marker_point_note(p: &mut Page, id: &Identification) {
    if let Some(tool) = &id.tool {
        let d = [
            tool.calibrated[0] - tool.nominal[0],
            tool.calibrated[1] - tool.nominal[1],
            tool.calibrated[2] - tool.nominal[2],
        ];
        let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let params: Vec<String> = id
            .parameter_list
            .iter()
            .filter(|q| q.joint.is_none())
            .map(|q| format!("{} = {} ± {}", esc(&q.name), sig(q.value), opt(q.std, sig)))
            .collect();
        let _ = writeln!(
            p.html,
            "<p>Marker point (tool, at home): nominal ({}) mm, identified ({}) mm, moved {} mm.{}</p>",
            vec3(&tool.nominal, mm),
            vec3(&tool.calibrated, mm),
            mm(norm),
            if params.is_empty() { String::new() } else { format!(" Parameters: <span class=\"code\">{}</span>.", params.join("; ")) },
        );
    }
}

/// With several frames or markers: the left-out distance error of each (frame, marker), so a
/// station, a fixture placement or a reflector that does worse than the others shows.
pub(super) fn groups_table(p: &mut Page, inp: &Inputs) {
    // (frame, marker, errors before, errors after, pairs)
    type Group = (String, String, Vec<f64>, Vec<f64>, usize);
    let mut groups: Vec<Group> = Vec::new();
    for x in &inp.pairs {
        let (f, m) = (
            x.frame.clone().unwrap_or_default(),
            x.marker.clone().unwrap_or_default(),
        );
        let k = match groups.iter().position(|g| g.0 == f && g.1 == m) {
            Some(k) => k,
            None => {
                groups.push((f, m, Vec::new(), Vec::new(), 0));
                groups.len() - 1
            }
        };
        let g = &mut groups[k];
        g.4 += 1;
        if let Some(cv) = x.cv_residual {
            g.2.push(x.residual_before);
            g.3.push(cv);
        }
    }
    if groups.len() < 2 {
        return;
    }
    let rms = |v: &[f64]| ErrorStats::of(v.iter().copied()).map_or(0.0, |s| s.rms);
    let cap = p.table_caption(
        "Distance error by frame (instrument station, fixture placement) and marker: pairs, and the cross-validated RMS of the nominal and the calibrated model on the left-out pairs of each, mm.",
    );
    let _ = writeln!(
        p.html,
        "{cap}<div class=\"scroll\"><table><thead><tr><th>frame</th><th>marker</th><th class=\"num\">pairs</th><th class=\"num\">left out</th><th class=\"num\">nominal</th><th class=\"num\">calibrated</th></tr></thead><tbody>"
    );
    for (f, m, before, cv, n) in &groups {
        let _ = writeln!(
            p.html,
            "<tr><td class=\"code\">{}</td><td class=\"code\">{}</td><td class=\"num\">{n}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr>",
            esc(f),
            esc(m),
            cv.len(),
            if cv.is_empty() { "—".to_owned() } else { mm(rms(before)) },
            if cv.is_empty() { "—".to_owned() } else { mm(rms(cv)) },
        );
    }
    p.push("</tbody></table></div>\n");
}

/// The calibrated robot as a modified DH table, for controllers (`pipeline export --mdh`).
pub(super) fn dh_table(p: &mut Page, inp: &Inputs) {
    let Some(t) = &inp.identification.modified_dh else {
        return;
    };
    let cap = p.table_caption(&format!(
        "The calibrated robot as modified DH parameters (Craig; Hayati's β for nearly parallel axes), θ = q + θ offset; mm, degrees. Its forward kinematics match the model within {} mm. `pipeline export --dh` or `--mdh` writes it with the base transform and the tool.",
        sig(t.max_error_mm)
    ));
    let _ = writeln!(
        p.html,
        "{cap}<div class=\"scroll\"><table><thead><tr><th>joint</th><th class=\"num\">θ offset</th><th class=\"num\">d</th><th class=\"num\">a</th><th class=\"num\">α</th><th class=\"num\">β</th></tr></thead><tbody>"
    );
    for l in &t.links {
        let _ = writeln!(
            p.html,
            "<tr><td class=\"code\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr>",
            // a prismatic joint's value adds to d, not θ
            if l.kind == "prismatic" { format!("{} (prismatic: q adds to d)", esc(&l.joint)) } else { esc(&l.joint) },
            fixed(l.theta_offset_deg, 4),
            mm(l.d),
            mm(l.a),
            fixed(l.alpha_deg, 4),
            fixed(l.beta_deg, 4)
        );
    }
    p.push("</tbody></table></div>\n");
    if !t.beta_pairs.is_empty() {
        let pairs: Vec<String> = t
            .beta_pairs
            .iter()
            .map(|(a, b)| format!("{}–{}", esc(a), esc(b)))
            .collect();
        let _ = writeln!(
            p.html,
            "<p>Nearly parallel axes {}: a controller without Hayati's β cannot express them.</p>",
            pairs.join(", ")
        );
    }
}

/// The identifiability section: the spectrum and rank cut, the null space, the accuracy details,
/// the methods compared, every parameter and the identifiable combinations.
pub(super) fn identifiability_section(p: &mut Page, inp: &Inputs) -> Result<()> {
    let id = &inp.identification;
    p.push("<section id=\"identifiability\">\n<h2>Identifiability</h2>\n");
    singular_values_figure(p, id)?;
    directions_and_observability(p, id);
    accuracy_details(p, inp)?;

    methods_part(p, inp)?;
    parameters_table(p, id);
    combinations_table(p, id);
    p.push("</section>\n");
    Ok(())
}

/// The singular values of the identification Jacobian and the rank cut.
fn singular_values_figure(p: &mut Page, id: &Identification) -> Result<()> {
    let svg = plots::singular_values(&id.singular_values, id.rank, id.threshold)?;
    let gap = match (id.smallest_kept, id.largest_dropped) {
        (Some(k), Some(d)) if d > 0.0 => format!(" The gap at the cut is {}×.", sig(k / d)),
        _ => String::new(),
    };
    p.figure(
        "fig-singular",
        &svg,
        "Singular values of the identification Jacobian",
        &format!(
            "Log scale; the dashed red line is the rank cut: {} of {} kept{}. Smallest kept {}, largest dropped {}.{gap} \
             Values below 10⁻¹⁶ of the largest are drawn at that floor.",
            id.rank,
            id.singular_values.len(),
            opt(id.threshold, |t| format!(" (threshold {})", sci(t))),
            opt(id.smallest_kept, sci),
            opt(id.largest_dropped, sci),
        ),
    );
    Ok(())
}

/// The session's unidentifiable directions in words, and the observability of its scans.
fn directions_and_observability(p: &mut Page, id: &Identification) {
    if id.null_directions.is_empty() {
        p.push("<p>No unidentifiable directions were reported for this session.</p>\n");
    } else {
        p.push("<h3>Unidentifiable directions of this session</h3>\n<ul class=\"dirs\">\n");
        for d in &id.null_directions {
            let _ = writeln!(p.html, "<li>{}</li>", esc(d));
        }
        p.push("</ul>\n");
    }
    if let Some(o) = &id.observability {
        p.push("<h3>Observability of the scans used</h3>\n");
        let _ = write!(
            p.html,
            "<div class=\"scroll\"><table><thead><tr><th>O1 (σ₁…σₖ)^(1/k)/√L</th><th>O3 σ_min</th><th>O4 σ_min²/σ_max</th><th>O5 1/Σ(1/σᵢ)</th><th>rank</th></tr></thead>\n\
             <tbody><tr><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr></tbody></table></div>\n",
            sci(o.o1),
            sci(o.o3),
            sci(o.o4),
            sci(o.o5),
            o.rank
        );
    }
}

/// The measurement methods compared: their singular values, and a table of their ranks and
/// null directions (those the session shares only referred to).
fn methods_part(p: &mut Page, inp: &Inputs) -> Result<()> {
    let id = &inp.identification;
    let methods = ordered_methods(inp);
    let svg = plots::methods(&methods)?;
    p.figure(
        "fig-methods",
        &svg,
        "Identifiability per measurement method",
        "Singular values of each method's Jacobian relative to its largest, on the nominal model: \
         filled points are kept by the rank cut, hollow ones dropped; the legend gives each method's rank. \
         For r joints, Shen et al. (2018) find rank 2r when one joint rotates, 3r−1 from the initial configuration \
         and at most 4r−2 in all.",
    );
    let cap = p.table_caption("Identifiability per measurement method.");
    let _ = write!(
        p.html,
        "{cap}<div class=\"scroll\"><table>\n<thead><tr><th>method</th><th class=\"num\">pairs</th><th class=\"num\">parameters</th>\
         <th class=\"num\">rank</th><th class=\"num\">smallest kept</th><th class=\"num\">largest dropped</th>\
         <th>unidentifiable directions</th></tr></thead>\n<tbody>\n"
    );
    for (name, m) in &methods {
        // the session's own null directions are listed above; name only the others here
        let shared = m
            .null_directions
            .iter()
            .filter(|d| id.null_directions.contains(d))
            .count();
        let own: Vec<String> = m
            .null_directions
            .iter()
            .filter(|d| !id.null_directions.contains(d))
            .map(|d| format!("<li>{}</li>", esc(d)))
            .collect();
        let dirs = match (shared, own.len()) {
            (0, 0) => "none".to_owned(),
            (k, 0) => format!("the {k} of this session (above)"),
            (0, _) => format!("<ul class=\"dirs small\">{}</ul>", own.concat()),
            (k, j) => format!(
                "the {k} of this session (above), and {j} more:<ul class=\"dirs small\">{}</ul>",
                own.concat()
            ),
        };
        let _ = writeln!(
            p.html,
            "<tr><th scope=\"row\">{}</th><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>\
             <td class=\"num\">{}</td><td class=\"num\">{}</td><td>{dirs}</td></tr>",
            esc(name),
            m.pairs,
            m.parameters,
            m.rank,
            opt(m.smallest_kept, sci),
            opt(m.largest_dropped, sci),
        );
    }
    if methods.is_empty() {
        p.push("<tr><td colspan=\"7\" class=\"muted\">no per-method analysis recorded</td></tr>\n");
    }
    p.push("</tbody></table></div>\n");

    Ok(())
}

/// Every parameter's correction, σ and identifiability.
fn parameters_table(p: &mut Page, id: &Identification) {
    let cap = p.table_caption("All parameters: correction identified − nominal and its σ (mm for translations and the marker point, rad for rotations).");
    let _ = write!(
        p.html,
        "{cap}<div class=\"scroll\"><table>\n<thead><tr><th>joint</th><th>parameter</th><th class=\"num\">correction</th>\
         <th class=\"num\">σ</th><th>identifiable</th></tr></thead>\n<tbody>\n"
    );
    for q in &id.parameter_list {
        let joint = match q.joint {
            Some(j) => id
                .joint_changes
                .get(j)
                .map_or_else(|| format!("{}", j + 1), |c| esc(&c.name)),
            None => "marker".to_owned(),
        };
        let ident = match q.identifiable {
            Some(true) => "yes",
            Some(false) => "no",
            None => "—",
        };
        let _ = writeln!(
            p.html,
            "<tr><td>{joint}</td><td class=\"code\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td>{ident}</td></tr>",
            esc(&q.name),
            sig(q.value),
            opt(q.std, sig),
        );
    }
    p.push("</tbody></table></div>\n");
}

/// The identifiable combinations of parameters, their values and σ.
fn combinations_table(p: &mut Page, id: &Identification) {
    if !id.combinations.is_empty() {
        let cap = p.table_caption(
            "Identifiable combinations (right singular vectors of the weighted Jacobian at the estimate, scaled coordinates: mm, rotations × L): value, σ from the noise model (distances that share a scan correlated), and the largest terms.",
        );
        let _ = write!(
            p.html,
            "{cap}<div class=\"scroll\"><table>\n<thead><tr><th class=\"num\">#</th><th class=\"num\">singular value</th><th class=\"num\">value (mm)</th>\
             <th class=\"num\">σ (mm)</th><th class=\"num\">|value|/σ</th><th>largest terms</th></tr></thead>\n<tbody>\n"
        );
        for (i, c) in id.combinations.iter().enumerate() {
            let terms: Vec<String> = c
                .terms
                .iter()
                .map(|(n, w)| format!("{} {}", sig(*w), esc(n)))
                .collect();
            let _ = writeln!(
                p.html,
                "<tr><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td>{}</td></tr>",
                i + 1,
                sci(c.singular_value),
                sig(c.value),
                sig(c.std),
                if c.std > 0.0 { factor(c.value.abs() / c.std) } else { "—".into() },
                terms.join("; ")
            );
        }
        p.push("</tbody></table></div>\n");
    }
}
