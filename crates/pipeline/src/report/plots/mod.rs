//! The report's figures as SVG strings, drawn with plotters' SVG backend.
//!
//! plotters is built without a font feature, so text size is estimated (no system fonts are read)
//! and the browser renders the text. Coordinates are integer pixels and every tick label goes
//! through a formatter here, so the same data always gives the same bytes.
use anyhow::{anyhow, Result};
use plotters::chart::MeshStyle;
use plotters::coord::ranged1d::Ranged;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

mod choice;
mod errors;
pub(crate) mod fleet;
mod rank;
pub use choice::cv_curve;
pub use errors::{histogram, iterations, pairs, PAIRS_EXTREMES};
pub use rank::{methods, singular_values};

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

/// The mesh every figure uses: no vertical grid lines, no light grid, the bold grid in
/// [`GRID_BOLD`], tick labels and axis descriptions in [`INK`].
trait HouseStyle {
    fn house_style(&mut self) -> &mut Self;
}

impl<X: Ranged, Y: Ranged, DB: DrawingBackend> HouseStyle for MeshStyle<'_, '_, X, Y, DB> {
    fn house_style(&mut self) -> &mut Self {
        self.disable_x_mesh()
            .light_line_style(TRANSPARENT)
            .bold_line_style(GRID_BOLD)
            .label_style((FONT, 15).into_font().color(&INK))
            .axis_desc_style((FONT, 17).into_font().color(&INK))
    }
}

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

/// The chart builder of a figure whose legend is drawn above it ([`with_legend`]): the house
/// margins and label areas.
fn chart_on<'a, 'b>(
    body: &'a DrawingArea<SVGBackend<'b>, Shift>,
) -> ChartBuilder<'a, 'b, SVGBackend<'b>> {
    let mut b = ChartBuilder::on(body);
    b.margin(14)
        .margin_top(6)
        .x_label_area_size(50)
        .y_label_area_size(70);
    b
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

#[cfg(test)]
mod tests {
    use super::errors::{bins, log_clamped};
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
