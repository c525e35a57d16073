//! The report's figures as SVG strings, drawn with plotters' SVG backend.
//!
//! plotters is built without a font feature, so text size is estimated (no system fonts are read)
//! and the browser renders the text. Coordinates are integer pixels and every tick label goes
//! through a formatter here, so the same data always gives the same bytes.
use anyhow::{anyhow, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::input::{Iteration, Pair};

pub const WIDTH: u32 = 760;
pub const HEIGHT: u32 = 360;

const FONT: &str = "sans-serif";
const INK: RGBColor = RGBColor(34, 34, 34);
const GRID_BOLD: RGBColor = RGBColor(224, 224, 224);
pub const C_MAX: RGBColor = RGBColor(192, 57, 43);
pub const C_MEAN: RGBColor = RGBColor(31, 95, 168);
pub const C_RMS: RGBColor = RGBColor(120, 120, 120);
pub const C_BEFORE: RGBColor = RGBColor(217, 130, 43);
pub const C_TRAIN: RGBColor = RGBColor(31, 95, 168);
pub const C_VALID: RGBColor = RGBColor(46, 139, 87);
const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 95, 168),
    RGBColor(217, 130, 43),
    RGBColor(46, 139, 87),
    RGBColor(192, 57, 43),
    RGBColor(125, 60, 152),
    RGBColor(120, 120, 120),
    RGBColor(23, 162, 184),
    RGBColor(140, 86, 75),
];

fn err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("drawing a figure: {e}")
}

/// Draws into a fresh SVG document of the report's figure size and returns it.
fn svg(draw: impl FnOnce(&DrawingArea<SVGBackend, Shift>) -> Result<()>) -> Result<String> {
    svg_sized(HEIGHT, draw)
}

fn svg_sized(
    height: u32,
    draw: impl FnOnce(&DrawingArea<SVGBackend, Shift>) -> Result<()>,
) -> Result<String> {
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, (WIDTH, height)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        draw(&root)?;
        root.present().map_err(err)?;
    }
    Ok(buf)
}

/// Tick labels for a linear axis: as many decimals as the tick spacing needs.
fn lin_fmt(span: f64) -> impl Fn(&f64) -> String {
    let decimals = if span <= 0.0 || !span.is_finite() {
        3
    } else {
        // plotters puts at most 10 ticks, at steps of 1, 2 or 5 × 10^k ≥ span / 10
        (-(span / 10.0).log10().floor()).clamp(0.0, 6.0) as usize
    };
    move |v: &f64| {
        let s = format!("{:.*}", decimals, v);
        // avoid "-0.00"
        if s.trim_start_matches('-')
            .chars()
            .all(|c| c == '0' || c == '.')
        {
            s.trim_start_matches('-').to_owned()
        } else {
            s
        }
    }
}

fn log_fmt(v: &f64) -> String {
    format!("{:.0e}", v)
}

fn int_fmt(v: &f64) -> String {
    if (v - v.round()).abs() < 1e-6 {
        format!("{}", v.round() as i64)
    } else {
        String::new()
    }
}

fn padded(lo: f64, hi: f64, frac: f64) -> (f64, f64) {
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    if hi - lo <= 0.0 {
        let d = if hi.abs() > 0.0 { hi.abs() * 0.1 } else { 1.0 };
        return (lo - d, hi + d);
    }
    let d = (hi - lo) * frac;
    (lo - d, hi + d)
}

fn note_style() -> TextStyle<'static> {
    (FONT, 17).into_font().color(&INK)
}

/// A legend entry's symbol.
#[derive(Clone, Copy)]
enum Mark {
    Line(RGBColor),
    Dot(RGBColor),
    Ring(RGBColor),
    Bar(RGBColor),
}

/// Legend layout: one row per 22 px, items wrapped at the figure width.
fn legend_layout(items: &[(String, Mark)]) -> (Vec<(i32, i32)>, u32) {
    let (mut x, mut row) = (84i32, 0i32);
    let mut at = Vec::with_capacity(items.len());
    for (label, _) in items {
        // plotters' naive text estimate: ~0.55 em per character at 15/1.24 px
        let w = 26 + (label.chars().count() as i32) * 7 + 22;
        if x > 84 && x + w > WIDTH as i32 - 10 {
            x = 84;
            row += 1;
        }
        at.push((x, 19 + 22 * row));
        x += w;
    }
    (at, 30 + 22 * row as u32)
}

/// Splits off a band at the top and draws the legend there, so it never hides data.
fn with_legend<'b>(
    root: &DrawingArea<SVGBackend<'b>, Shift>,
    items: &[(String, Mark)],
) -> Result<DrawingArea<SVGBackend<'b>, Shift>> {
    let (at, height) = legend_layout(items);
    let (band, body) = root.split_vertically(height);
    let style = (FONT, 15)
        .into_font()
        .color(&INK)
        .pos(Pos::new(HPos::Left, VPos::Center));
    for ((label, mark), &(x, y)) in items.iter().zip(&at) {
        match *mark {
            Mark::Line(c) => band.draw(&PathElement::new(
                vec![(x, y), (x + 20, y)],
                c.stroke_width(2),
            )),
            Mark::Dot(c) => band.draw(&Circle::new((x + 10, y), 4, c.filled())),
            Mark::Ring(c) => band.draw(&Circle::new((x + 10, y), 4, c.stroke_width(2))),
            Mark::Bar(c) => band.draw(&Rectangle::new(
                [(x + 3, y - 6), (x + 17, y + 6)],
                c.mix(0.75).filled(),
            )),
        }
        .map_err(err)?;
        band.draw(&Text::new(label.clone(), (x + 26, y), style.clone()))
            .map_err(err)?;
    }
    Ok(body)
}

/// Like the paper's Fig. 3: max, mean and RMS distance error over the iterations (iteration 0 =
/// nominal). Linear like the paper; logarithmic when the error falls by more than 30×, so that the
/// later iterations stay readable.
pub fn iterations(iters: &[Iteration]) -> Result<String> {
    type Series = (RGBColor, fn(&Iteration) -> Option<f64>);
    let series: [Series; 3] = [
        (C_MAX, |i| Some(i.max)),
        (C_MEAN, |i| Some(i.mean)),
        (C_RMS, |i| i.rms),
    ];
    let curves: Vec<(RGBColor, Vec<(f64, f64)>)> = series
        .iter()
        .map(|(c, get)| {
            (
                *c,
                iters
                    .iter()
                    .filter_map(|i| {
                        get(i)
                            .filter(|v| v.is_finite())
                            .map(|v| (i.iteration as f64, v))
                    })
                    .collect(),
            )
        })
        .collect();
    let y_hi = curves
        .iter()
        .flat_map(|(_, p)| p.iter().map(|q| q.1))
        .fold(0.0f64, f64::max);
    let y_lo = curves
        .iter()
        .flat_map(|(_, p)| p.iter().map(|q| q.1))
        .filter(|v| *v > 0.0)
        .fold(f64::INFINITY, f64::min);
    let log = y_hi > 0.0 && y_lo.is_finite() && y_hi / y_lo > 30.0;
    let n = iters.iter().map(|i| i.iteration).max().unwrap_or(0).max(1) as f64;
    svg(|root| {
        let mut items = vec![
            ("max".to_owned(), Mark::Line(C_MAX)),
            ("mean".to_owned(), Mark::Line(C_MEAN)),
        ];
        if iters.iter().any(|i| i.rms.is_some()) {
            items.push(("RMS".to_owned(), Mark::Line(C_RMS)));
        }
        let body = with_legend(root, &items)?;
        let builder = || {
            let mut b = ChartBuilder::on(&body);
            b.margin(14)
                .margin_top(6)
                .x_label_area_size(50)
                .y_label_area_size(70);
            b
        };
        macro_rules! draw {
            ($chart:expr, $yfmt:expr, $ydesc:expr) => {{
                let mut chart = $chart;
                chart
                    .configure_mesh()
                    .x_desc("iteration (0 = nominal model)")
                    .y_desc($ydesc)
                    .x_labels((n as usize + 1).min(11))
                    .x_label_formatter(&int_fmt)
                    .y_label_formatter($yfmt)
                    .disable_x_mesh()
                    .light_line_style(TRANSPARENT)
                    .bold_line_style(GRID_BOLD)
                    .label_style((FONT, 15).into_font().color(&INK))
                    .axis_desc_style((FONT, 17).into_font().color(&INK))
                    .draw()
                    .map_err(err)?;
                for (color, pts) in &curves {
                    chart
                        .draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))
                        .map_err(err)?;
                    chart
                        .draw_series(pts.iter().map(|&p| Circle::new(p, 4, color.filled())))
                        .map_err(err)?;
                }
            }};
        }
        if log {
            let chart = builder()
                .build_cartesian_2d(-0.25..n + 0.25, (y_lo / 2.0..y_hi * 2.0).log_scale())
                .map_err(err)?;
            draw!(chart, &log_fmt, "distance error (mm, log scale)");
        } else {
            let top = if y_hi > 0.0 { y_hi * 1.08 } else { 1.0 };
            let chart = builder()
                .build_cartesian_2d(-0.25..n + 0.25, 0.0..top)
                .map_err(err)?;
            let yf = lin_fmt(top);
            draw!(chart, &yf, "distance error (mm)");
        }
        if iters.is_empty() {
            body.draw_text("no iterations recorded", &note_style(), (300, 150))
                .map_err(err)?;
        }
        Ok(())
    })
}

/// Like the paper's Fig. 4: the signed distance error of every pair before (nominal model, top
/// panel) and after calibration (bottom panel, its own scale: the errors shrink by orders of
/// magnitude); training pairs first, then validation pairs.
pub fn pairs(pairs: &[Pair]) -> Result<String> {
    let mut ordered: Vec<&Pair> = pairs.iter().filter(|p| !p.is_validation()).collect();
    let n_train = ordered.len();
    ordered.extend(pairs.iter().filter(|p| p.is_validation()));
    svg_sized(PAIRS_HEIGHT, |root| {
        let mut items = vec![("before (nominal model)".to_owned(), Mark::Ring(C_BEFORE))];
        if n_train > 0 {
            items.push(("after, training".to_owned(), Mark::Dot(C_TRAIN)));
        }
        if n_train < ordered.len() {
            items.push(("after, validation".to_owned(), Mark::Dot(C_VALID)));
        }
        let body = with_legend(root, &items)?;
        let (top, bottom) = body.split_vertically(body.dim_in_pixel().1 / 2 - 12);
        pair_panel(&top, &ordered, n_train, false)?;
        pair_panel(&bottom, &ordered, n_train, true)?;
        if ordered.is_empty() {
            body.draw_text("no distance pairs", &note_style(), (320, 150))
                .map_err(err)?;
        }
        Ok(())
    })
}

pub const PAIRS_HEIGHT: u32 = 540;

fn pair_panel(
    area: &DrawingArea<SVGBackend, Shift>,
    ordered: &[&Pair],
    n_train: usize,
    after: bool,
) -> Result<()> {
    let vals: Vec<f64> = ordered
        .iter()
        .map(|p| {
            if after {
                p.residual_after
            } else {
                p.residual_before
            }
        })
        .collect();
    let n = ordered.len().max(1) as f64;
    let (lo, hi) = vals
        .iter()
        .fold((0.0f64, 0.0f64), |(lo, hi), &r| (lo.min(r), hi.max(r)));
    let (lo, hi) = padded(lo, hi, 0.06);
    // room at the top of the upper panel for the set labels
    let hi = if after { hi } else { hi + (hi - lo) * 0.1 };
    let mut chart = ChartBuilder::on(area)
        .margin(14)
        .margin_top(6)
        .margin_bottom(if after { 14 } else { 2 })
        .x_label_area_size(if after { 50 } else { 26 })
        .y_label_area_size(70)
        .build_cartesian_2d(-0.5..n - 0.5, lo..hi)
        .map_err(err)?;
    let yf = lin_fmt(hi - lo);
    let mut mesh = chart.configure_mesh();
    mesh.y_desc(if after { "after (mm)" } else { "before (mm)" })
        .x_label_formatter(&int_fmt)
        .y_label_formatter(&yf)
        .y_labels(6)
        .disable_x_mesh()
        .light_line_style(TRANSPARENT)
        .bold_line_style(GRID_BOLD)
        .label_style((FONT, 15).into_font().color(&INK))
        .axis_desc_style((FONT, 17).into_font().color(&INK));
    if after {
        mesh.x_desc("pair number (training, then validation); measured − model distance");
    }
    mesh.draw().map_err(err)?;
    chart
        .draw_series(LineSeries::new(
            [(-0.5, 0.0), (n - 0.5, 0.0)],
            INK.stroke_width(1),
        ))
        .map_err(err)?;
    if n_train > 0 && n_train < ordered.len() {
        let x = n_train as f64 - 0.5;
        chart
            .draw_series(DashedLineSeries::new(
                [(x, lo), (x, hi)],
                6,
                4,
                INK.stroke_width(1),
            ))
            .map_err(err)?;
        if !after {
            let style = (FONT, 15).into_font().color(&INK);
            let right = style.pos(Pos::new(HPos::Right, VPos::Top));
            let left = style.pos(Pos::new(HPos::Left, VPos::Top));
            chart
                .draw_series([
                    EmptyElement::at((x, hi)) + Text::new("training", (-8, 2), right),
                    EmptyElement::at((x, hi)) + Text::new("validation", (8, 2), left),
                ])
                .map_err(err)?;
        }
    }
    let r = if ordered.len() > 400 { 2 } else { 3 };
    if after {
        for (color, range) in [(C_TRAIN, 0..n_train), (C_VALID, n_train..ordered.len())] {
            chart
                .draw_series(range.map(|i| Circle::new((i as f64, vals[i]), r, color.filled())))
                .map_err(err)?;
        }
    } else {
        chart
            .draw_series(
                vals.iter()
                    .enumerate()
                    .map(|(i, &y)| Circle::new((i as f64, y), r, C_BEFORE.stroke_width(1))),
            )
            .map_err(err)?;
    }
    Ok(())
}

/// Values for a log axis: zeros and negatives (numerically zero singular values) are drawn at a
/// floor 16 decades below the largest value.
fn log_clamped(values: &[f64]) -> (Vec<f64>, f64, f64) {
    let top = values
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max);
    let top = if top > 0.0 { top } else { 1.0 };
    let floor = top * 1e-16;
    let v: Vec<f64> = values
        .iter()
        .map(|&s| if s.is_finite() && s > floor { s } else { floor })
        .collect();
    let lo = v.iter().copied().fold(top, f64::min);
    (v, lo / 3.0, top * 3.0)
}

/// Singular values of the identification Jacobian, log scale, with the rank cut marked.
pub fn singular_values(sv: &[f64], rank: usize, threshold: Option<f64>) -> Result<String> {
    svg(|root| {
        let rank = rank.min(sv.len());
        let (v, lo, hi) = log_clamped(sv);
        let threshold = threshold.filter(|t| *t > lo && *t < hi);
        let mut items = vec![(format!("kept ({rank})"), Mark::Dot(C_TRAIN))];
        if sv.len() > rank {
            items.push((format!("dropped ({})", sv.len() - rank), Mark::Ring(C_MAX)));
        }
        if threshold.is_some() {
            items.push(("rank threshold".to_owned(), Mark::Line(C_RMS)));
        }
        let body = with_legend(root, &items)?;
        let n = v.len().max(1) as f64;
        let mut chart = ChartBuilder::on(&body)
            .margin(14)
            .margin_top(6)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(0.5..n + 0.5, (lo..hi).log_scale())
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("index i (largest first)")
            .y_desc("singular value σᵢ")
            .x_labels((v.len() + 1).min(13))
            .x_label_formatter(&int_fmt)
            .y_label_formatter(&log_fmt)
            .disable_x_mesh()
            .light_line_style(TRANSPARENT)
            .bold_line_style(GRID_BOLD)
            .label_style((FONT, 15).into_font().color(&INK))
            .axis_desc_style((FONT, 17).into_font().color(&INK))
            .draw()
            .map_err(err)?;
        if let Some(t) = threshold {
            chart
                .draw_series(DashedLineSeries::new(
                    [(0.5, t), (n + 0.5, t)],
                    3,
                    3,
                    C_RMS.stroke_width(1),
                ))
                .map_err(err)?;
        }
        let pts: Vec<(f64, f64)> = v
            .iter()
            .enumerate()
            .map(|(i, &s)| (i as f64 + 1.0, s))
            .collect();
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), C_RMS.stroke_width(1)))
            .map_err(err)?;
        chart
            .draw_series(
                pts.iter()
                    .take(rank)
                    .map(|&p| Circle::new(p, 4, C_TRAIN.filled())),
            )
            .map_err(err)?;
        if pts.len() > rank {
            chart
                .draw_series(
                    pts.iter()
                        .skip(rank)
                        .map(|&p| Circle::new(p, 4, C_MAX.stroke_width(2))),
                )
                .map_err(err)?;
            let x = rank as f64 + 0.5;
            chart
                .draw_series(DashedLineSeries::new(
                    [(x, lo), (x, hi)],
                    6,
                    4,
                    C_MAX.stroke_width(1),
                ))
                .map_err(err)?;
            let style = (FONT, 15)
                .into_font()
                .color(&C_MAX)
                .pos(Pos::new(HPos::Right, VPos::Top));
            chart
                .draw_series([EmptyElement::at((x, hi))
                    + Text::new(format!("rank cut: {rank}"), (-8, 2), style)])
                .map_err(err)?;
        }
        if sv.is_empty() {
            body.draw_text("no singular values recorded", &note_style(), (280, 150))
                .map_err(err)?;
        }
        Ok(())
    })
}

/// Identifiability per measurement method: each method's singular values relative to its largest.
pub fn methods(methods: &[(&str, &super::input::Method)]) -> Result<String> {
    svg(|root| {
        let items: Vec<(String, Mark)> = methods
            .iter()
            .enumerate()
            .map(|(k, (name, m))| {
                (
                    format!("{name} ({})", m.rank),
                    Mark::Line(PALETTE[k % PALETTE.len()]),
                )
            })
            .collect();
        let body = with_legend(root, &items)?;
        let curves: Vec<Vec<f64>> = methods
            .iter()
            .map(|(_, m)| {
                let top = m.singular_values.iter().copied().fold(0.0f64, f64::max);
                let top = if top > 0.0 { top } else { 1.0 };
                m.singular_values
                    .iter()
                    .map(|s| (s / top).max(1e-16))
                    .collect()
            })
            .collect();
        let n = curves.iter().map(Vec::len).max().unwrap_or(0).max(1) as f64;
        let lo = curves.iter().flatten().copied().fold(1.0f64, f64::min) / 3.0;
        let mut chart = ChartBuilder::on(&body)
            .margin(14)
            .margin_top(6)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(0.5..n + 0.5, (lo..3.0).log_scale())
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("index i (largest first)")
            .y_desc("σᵢ / σ₁")
            .x_labels((n as usize + 1).min(13))
            .x_label_formatter(&int_fmt)
            .y_label_formatter(&log_fmt)
            .disable_x_mesh()
            .light_line_style(TRANSPARENT)
            .bold_line_style(GRID_BOLD)
            .label_style((FONT, 15).into_font().color(&INK))
            .axis_desc_style((FONT, 17).into_font().color(&INK))
            .draw()
            .map_err(err)?;
        for (k, ((_, m), curve)) in methods.iter().zip(&curves).enumerate() {
            let color = PALETTE[k % PALETTE.len()];
            let pts: Vec<(f64, f64)> = curve
                .iter()
                .enumerate()
                .map(|(i, &s)| (i as f64 + 1.0, s))
                .collect();
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))
                .map_err(err)?;
            // kept values filled, dropped ones hollow
            chart
                .draw_series(pts.iter().enumerate().map(|(i, &p)| {
                    let style = if i < m.rank {
                        color.filled()
                    } else {
                        WHITE.filled()
                    };
                    Circle::new(p, 3, style)
                }))
                .map_err(err)?;
            chart
                .draw_series(
                    pts.iter()
                        .skip(m.rank)
                        .map(|&p| Circle::new(p, 3, color.stroke_width(1))),
                )
                .map_err(err)?;
        }
        if methods.is_empty() {
            body.draw_text("no per-method analysis recorded", &note_style(), (260, 150))
                .map_err(err)?;
        }
        Ok(())
    })
}

/// Bin edges and counts for a histogram symmetric about zero.
pub fn bins(residuals: &[f64]) -> (Vec<f64>, Vec<usize>) {
    let r = residuals.iter().map(|v| v.abs()).fold(0.0f64, f64::max);
    let r = if r > 0.0 { r * 1.0001 } else { 1.0 };
    let k = ((residuals.len() as f64).sqrt().ceil() as usize).clamp(6, 30);
    let k = k + k % 2; // even: zero is an edge
    let w = 2.0 * r / k as f64;
    let edges: Vec<f64> = (0..=k).map(|i| -r + w * i as f64).collect();
    let mut counts = vec![0usize; k];
    for &v in residuals {
        let i = (((v + r) / w).floor() as isize).clamp(0, k as isize - 1) as usize;
        counts[i] += 1;
    }
    (edges, counts)
}

/// Histogram of residuals (after calibration), with ±`noise` marked.
pub fn histogram(residuals: &[f64], noise: Option<f64>, what: &str) -> Result<String> {
    svg(|root| {
        let (edges, counts) = bins(residuals);
        let (x0, x1) = (edges[0], edges[edges.len() - 1]);
        let noise = noise.filter(|s| *s > 0.0 && *s < x1);
        let mut items = vec![(
            format!("{} {what} pairs", residuals.len()),
            Mark::Bar(C_VALID),
        )];
        if noise.is_some() {
            items.push(("± noise level".to_owned(), Mark::Line(INK)));
        }
        let body = with_legend(root, &items)?;
        let top = counts.iter().copied().max().unwrap_or(0).max(1) as f64 * 1.08;
        let mut chart = ChartBuilder::on(&body)
            .margin(14)
            .margin_top(6)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, 0.0..top)
            .map_err(err)?;
        let xf = lin_fmt(x1 - x0);
        chart
            .configure_mesh()
            .x_desc("measured − calibrated distance (mm)")
            .y_desc("pairs")
            .x_label_formatter(&xf)
            .y_label_formatter(&int_fmt)
            .disable_x_mesh()
            .light_line_style(TRANSPARENT)
            .bold_line_style(GRID_BOLD)
            .label_style((FONT, 15).into_font().color(&INK))
            .axis_desc_style((FONT, 17).into_font().color(&INK))
            .draw()
            .map_err(err)?;
        let bars = || counts.iter().enumerate().filter(|(_, &c)| c > 0);
        chart
            .draw_series(bars().map(|(i, &c)| {
                Rectangle::new(
                    [(edges[i], 0.0), (edges[i + 1], c as f64)],
                    C_VALID.mix(0.75).filled(),
                )
            }))
            .map_err(err)?;
        chart
            .draw_series(bars().map(|(i, &c)| {
                Rectangle::new(
                    [(edges[i], 0.0), (edges[i + 1], c as f64)],
                    WHITE.stroke_width(1),
                )
            }))
            .map_err(err)?;
        if let Some(s) = noise {
            for x in [-s, s] {
                chart
                    .draw_series(DashedLineSeries::new(
                        [(x, 0.0), (x, top)],
                        6,
                        4,
                        INK.stroke_width(1),
                    ))
                    .map_err(err)?;
            }
        }
        if residuals.is_empty() {
            body.draw_text("no pairs", &note_style(), (340, 150))
                .map_err(err)?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_cover_every_residual_and_are_symmetric() {
        let r = [-0.3, -0.1, 0.0, 0.05, 0.2, 0.3, 0.31];
        let (edges, counts) = bins(&r);
        assert_eq!(counts.iter().sum::<usize>(), r.len());
        assert_eq!(edges.len(), counts.len() + 1);
        assert!((edges[0] + edges[edges.len() - 1]).abs() < 1e-12);
        assert!(edges[0] <= -0.31 && edges[edges.len() - 1] >= 0.31);
    }

    #[test]
    fn log_clamp_keeps_zero_singular_values_drawable() {
        let (v, lo, hi) = log_clamped(&[10.0, 1.0, 0.0, -1e-20]);
        assert!(v.iter().all(|x| *x > 0.0));
        assert!(lo > 0.0 && lo < v[3] && hi > 10.0);
    }

    #[test]
    fn linear_labels_never_show_negative_zero() {
        let f = lin_fmt(1.0);
        assert_eq!(f(&-0.0001), "0.0");
        assert_eq!(f(&-0.2), "-0.2");
        assert_eq!(lin_fmt(0.025)(&0.005), "0.005");
    }
}
