//! fleet.html: one self-contained page (the report's CSS, inline SVG, no scripts): every
//! session and its status, then per robot its accuracy over time, each identifiable
//! combination over time with its σ, and what `compare` says between consecutive sessions.
use std::collections::BTreeMap;
use std::fmt::Write as _;

use anyhow::Result;

use super::changes::by_robot;
use super::{combination_series, ChangeRow, SessionRow};
use crate::identification::Identification;
use crate::report::html::{esc, mm, sig, CSS};
use crate::report::plots::fleet::{accuracy_over_time, combinations_over_time, Series};

fn opt_mm(x: Option<f64>) -> String {
    x.map_or_else(|| "—".into(), mm)
}

fn sessions_table(html: &mut String, rows: &[SessionRow]) {
    let _ = write!(
        html,
        "<h2 id=\"sessions\">Sessions</h2>\n<div class=\"scroll\"><table>\n<thead><tr><th>session</th><th>robot</th><th>date</th>\
         <th>status</th><th class=\"num\">nominal RMS (mm)</th><th class=\"num\">calibrated RMS (mm)</th><th>improved</th>\
         <th>model</th><th>note</th></tr></thead>\n<tbody>\n"
    );
    for r in rows {
        let flag = if r.status == super::Status::Ok {
            ""
        } else {
            " class=\"flag\""
        };
        let name = match &r.out {
            Some(o) => format!("<a href=\"{}/report.html\">{}</a>", esc(o), esc(&r.session)),
            None => esc(&r.session),
        };
        let _ = writeln!(
            html,
            "<tr{flag}><td class=\"code\">{name}</td><td>{}</td><td class=\"nw\">{}</td><td class=\"status\">{}</td>\
             <td class=\"num\">{}</td><td class=\"num\">{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            esc(r.robot_id.as_deref().unwrap_or("—")),
            esc(r.date.as_deref().unwrap_or("—")),
            r.status.as_str(),
            opt_mm(r.nominal_rms),
            opt_mm(r.calibrated_rms),
            r.improved.map_or("—", |b| if b { "yes" } else { "no" }),
            esc(r.family.as_deref().unwrap_or("")),
            esc(r.message.as_deref().unwrap_or("")),
        );
    }
    html.push_str("</tbody></table></div>\n");
}

fn changes_table(html: &mut String, changes: &[&ChangeRow]) {
    if changes.is_empty() {
        html.push_str(
            "<p class=\"muted\">One dated calibrated session: nothing to compare yet.</p>\n",
        );
        return;
    }
    html.push_str(
        "<div class=\"scroll\"><table>\n<thead><tr><th>from</th><th>to</th><th>verdict</th><th class=\"num\">p</th>\
         <th class=\"num\">σ</th><th>joints</th></tr></thead>\n<tbody>\n",
    );
    for c in changes {
        let verdict = match (c.status.as_str(), c.changed) {
            ("compared", Some(true)) => "changed",
            ("compared", _) => "no significant change",
            _ => "not compared",
        };
        let flag = if verdict == "no significant change" {
            ""
        } else {
            " class=\"flag\""
        };
        let text = c.text.as_deref().or(c.message.as_deref()).unwrap_or("");
        let _ = writeln!(
            html,
            "<tr{flag}><td class=\"nw\">{} <span class=\"muted\">{}</span></td><td class=\"nw\">{} <span class=\"muted\">{}</span></td>\
             <td class=\"status\">{verdict}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td>{}</td></tr>\n\
             <tr class=\"ident\"><td colspan=\"6\"><pre style=\"white-space:pre-wrap;margin:0;font-size:.8rem\">{}</pre></td></tr>",
            esc(&c.date_a),
            esc(&c.session_a),
            esc(&c.date_b),
            esc(&c.session_b),
            c.p_value.map_or_else(|| "—".into(), |p| format!("{p:.2e}")),
            c.sigma.map_or_else(|| "—".into(), |s| format!("{s:.1}")),
            esc(c.joints.as_deref().unwrap_or("")),
            esc(text),
        );
    }
    html.push_str("</tbody></table></div>\n");
}

fn robot_section(
    html: &mut String,
    k: usize,
    robot: &str,
    sessions: &[(String, &SessionRow)],
    changes: &[&ChangeRow],
    idents: &BTreeMap<String, Identification>,
) -> Result<()> {
    let day = |d: &str| crate::civil::days_of(d).unwrap_or(0) as f64;
    let curve = |f: fn(&SessionRow) -> Option<f64>| -> Vec<(f64, f64)> {
        sessions
            .iter()
            .filter_map(|(d, r)| f(r).map(|v| (day(d), v)))
            .collect()
    };
    let accuracy = accuracy_over_time(
        &curve(|r| r.nominal_rms),
        &curve(|r| r.calibrated_rms),
        &curve(|r| r.predicted_rms),
    )?;
    let dated: Vec<(i64, &str, &Identification)> = sessions
        .iter()
        .filter_map(|(d, r)| {
            Some((
                crate::civil::days_of(d)?,
                r.session.as_str(),
                idents.get(&r.session)?,
            ))
        })
        .collect();
    let series = combination_series(&dated);
    let drawn: Vec<Series> = series
        .iter()
        .map(|s| {
            (
                s.label.clone(),
                s.points.iter().map(|p| (p.0 as f64, p.2, p.3)).collect(),
            )
        })
        .collect();
    let first = sessions.first().map_or("", |(_, r)| r.session.as_str());
    let _ = write!(
        html,
        "<h2 id=\"robot-{k}\">{robot}</h2>\n<p>{n} dated calibrated session{s}, {first_date} to {last_date}.</p>\n\
         <figure id=\"fig-accuracy-{k}\">{accuracy}<figcaption><b>Accuracy over time.</b> Each session's cross-validated \
         distance RMS on left-out pairs of scans, of the nominal and of the calibrated model, and what the noise model \
         predicts for the latter.</figcaption></figure>\n",
        robot = esc(robot),
        n = sessions.len(),
        s = if sessions.len() == 1 { "" } else { "s" },
        first_date = esc(sessions.first().map_or("", |x| x.0.as_str())),
        last_date = esc(sessions.last().map_or("", |x| x.0.as_str())),
    );
    if drawn.is_empty() {
        html.push_str("<p class=\"muted\">No session of this robot has an <code>estimate</code> in its identification.json: no combinations to follow.</p>\n");
    } else {
        let _ = writeln!(
            html,
            "<figure id=\"fig-combinations-{k}\">{}<figcaption><b>Each identifiable combination over time (± σ).</b> \
             The combinations the first session (<code>{}</code>) determines, in scaled coordinates (mm, as \
             <code>pipeline compare</code> reports them; in the labels t is a translation along, r a rotation about), with each \
             session's fit without Tikhonov's prior projected on them and the σ of its own covariance ({}). A session that \
             does not determine a combination has no point there.</figcaption></figure>",
            combinations_over_time(&drawn)?,
            esc(first),
            esc(&idents
                .get(first)
                .and_then(|i| i.estimate.as_ref())
                .map_or_else(String::new, |e| format!("{} on {} dof", e.covariance_source, sig(e.dof)))),
        );
    }
    html.push_str("<h3>Changes between consecutive sessions</h3>\n");
    changes_table(html, changes);
    Ok(())
}

/// The page, from the rows, the changes and the calibrated sessions' identification.json.
pub(super) fn render(
    rows: &[SessionRow],
    changes: &[ChangeRow],
    idents: &BTreeMap<String, Identification>,
) -> Result<String> {
    let robots = by_robot(rows);
    let calibrated = rows.iter().filter(|r| r.status.calibrated()).count();
    let mut html = String::with_capacity(64 * 1024);
    let _ = write!(
        html,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
         <meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; style-src 'unsafe-inline'; img-src data:\">\n\
         <title>Fleet calibration</title>\n<style>{CSS}</style>\n</head>\n<body>\n<main>\n\
         <header class=\"top\">\n<h1>Fleet calibration</h1>\n\
         <p class=\"sub\">{n} session{ns} · {r} robot{rs} on the time axis · {calibrated} calibrated · {bad} not</p>\n\
         <nav class=\"toc\">\n<a href=\"#sessions\">Sessions</a>\n",
        n = rows.len(),
        ns = if rows.len() == 1 { "" } else { "s" },
        r = robots.len(),
        rs = if robots.len() == 1 { "" } else { "s" },
        bad = rows.len() - calibrated,
    );
    for (k, robot) in robots.keys().enumerate() {
        let _ = writeln!(html, "<a href=\"#robot-{k}\">{}</a>", esc(robot));
    }
    html.push_str("</nav>\n</header>\n");
    sessions_table(&mut html, rows);
    for (k, (robot, sessions)) in robots.iter().enumerate() {
        let mine: Vec<&ChangeRow> = changes.iter().filter(|c| &c.robot_id == robot).collect();
        robot_section(&mut html, k, robot, sessions, &mine, idents)?;
    }
    let _ = write!(
        html,
        "<footer>Made by <code>pipeline fleet</code> {} from each session's identification.json; sessions.parquet, \
         changes.parquet and parameters/ (Hive layout) beside this page hold the same numbers.</footer>\n</main>\n</body>\n</html>\n",
        env!("CARGO_PKG_VERSION")
    );
    Ok(html)
}
