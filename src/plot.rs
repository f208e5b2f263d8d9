//! PNG charts (feature `plots`), shared by the bench's and the demo's figures: labelled curves on a
//! mesh with a legend, axes that span the data (or a map's equal scale, or a fixed y range).
//!
//! Text is rendered in pure Rust (plotters' `ab_glyph` backend) with the bundled DejaVu Sans, so no
//! system font libraries are needed; [`register_font`] must run once before the first chart.

use std::path::Path;
use std::sync::Once;

use anyhow::anyhow;
use plotters::coord::Shift;
use plotters::prelude::*;

static FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");
/// The family name the bundled font is registered under.
pub const FAMILY: &str = "sans-serif";
/// Caption size of a [`Panel`] unless set (px).
pub const CAPTION_PX: u32 = 22;

/// Reference and target curves.
pub const INK: RGBColor = RGBColor(0, 0, 0);
/// One colour per thruster, channel order (matplotlib's `tab10`, first eight).
pub const THRUSTER_COLOURS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

/// A PNG being drawn, or a part of one.
pub type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// Registers the bundled font (once per process; later calls return at once).
pub fn register_font() -> anyhow::Result<()> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        result = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).map_err(|_| {
            anyhow!("the bundled font assets/fonts/DejaVuSans.ttf is not a valid font")
        });
    });
    result
}

/// A white `size` (px) PNG to draw on, written to `path` by [`present`].
pub fn canvas(path: &Path, size: (u32, u32)) -> anyhow::Result<Area<'_>> {
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    Ok(root)
}

/// `area` below a `title` of `title_px` (px): the part left for the charts.
pub fn titled<'a>(area: &Area<'a>, title: &str, title_px: u32) -> anyhow::Result<Area<'a>> {
    area.titled(title, (FAMILY, title_px).into_font())
        .map_err(|e| anyhow!("{e}"))
}

/// Writes the PNG.
pub fn present(root: &Area<'_>, path: &Path) -> anyhow::Result<()> {
    root.present()
        .map_err(|e| anyhow!("{}: {e}", path.display()))
}

/// One curve of a panel.
pub struct Curve {
    /// Legend text; empty: not in the legend.
    pub label: String,
    pub colour: RGBColor,
    pub points: Vec<(f64, f64)>,
    /// Draw circles at the points instead of a line.
    pub markers: bool,
    /// Line width (px). Keep 1 for noisy data: plotters joins wide lines with mitres, and a sharp
    /// reversal between two noisy samples then draws a long spike.
    pub width: u32,
}

impl Curve {
    /// A 1 px line through `points`.
    pub fn line(label: impl Into<String>, colour: RGBColor, points: Vec<(f64, f64)>) -> Self {
        Self {
            label: label.into(),
            colour,
            points,
            markers: false,
            width: 1,
        }
    }
}

/// How a panel's axes are scaled.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Axes {
    /// Each axis spans its data.
    Auto,
    /// Both axes span the same length per pixel-equivalent: a map.
    Equal,
    /// The y axis spans this range; x spans its data.
    FixedY(f64, f64),
}

/// One chart's texts and scaling; [`Panel::draw`] puts curves on it.
#[derive(Debug, Clone, Copy)]
pub struct Panel<'a> {
    pub caption: &'a str,
    /// Caption size (px).
    pub caption_px: u32,
    pub x_desc: &'a str,
    pub y_desc: &'a str,
    pub axes: Axes,
}

impl<'a> Panel<'a> {
    /// Axes that span the data, a [`CAPTION_PX`] caption.
    pub fn new(caption: &'a str, x_desc: &'a str, y_desc: &'a str) -> Self {
        Self {
            caption,
            caption_px: CAPTION_PX,
            x_desc,
            y_desc,
            axes: Axes::Auto,
        }
    }

    pub fn axes(self, axes: Axes) -> Self {
        Self { axes, ..self }
    }

    pub fn caption_px(self, caption_px: u32) -> Self {
        Self { caption_px, ..self }
    }

    /// `curves` (their finite points) on a mesh, with a legend of the labelled ones.
    pub fn draw(&self, area: &Area<'_>, curves: &[Curve]) -> anyhow::Result<()> {
        let ((x0, x1), (y0, y1)) = ranges(curves, self.axes);
        let mut chart = ChartBuilder::on(area)
            .caption(self.caption, (FAMILY, self.caption_px).into_font())
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc(self.x_desc)
            .y_desc(self.y_desc)
            .label_style((FAMILY, 14).into_font())
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        for c in curves {
            let colour = c.colour;
            let width = c.width;
            let finite = c
                .points
                .iter()
                .copied()
                .filter(|(x, y)| x.is_finite() && y.is_finite());
            let series = if c.markers {
                chart
                    .draw_series(finite.map(|p| Circle::new(p, 6, colour.stroke_width(width))))
                    .map_err(|e| anyhow!("{e}"))?
            } else {
                chart
                    .draw_series(LineSeries::new(finite, colour.stroke_width(width)))
                    .map_err(|e| anyhow!("{e}"))?
            };
            if !c.label.is_empty() {
                series.label(c.label.clone()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                });
            }
        }
        if curves.iter().all(|c| c.label.is_empty()) {
            return Ok(());
        }
        chart
            .configure_series_labels()
            .label_font((FAMILY, 14).into_font())
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        Ok(())
    }
}

/// Finite data range of all curves, padded by 5 % of the span; `Equal` pads the smaller axis so both
/// have the same span; `FixedY` replaces the y range. No finite point: x spans 0..1, y 0..1 (or the
/// fixed range).
fn ranges(curves: &[Curve], axes: Axes) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in curves.iter().flat_map(|c| c.points.iter()) {
        if x.is_finite() && y.is_finite() {
            x0 = x0.min(*x);
            x1 = x1.max(*x);
            y0 = y0.min(*y);
            y1 = y1.max(*y);
        }
    }
    if x0 > x1 {
        return match axes {
            Axes::FixedY(lo, hi) => ((0.0, 1.0), (lo, hi)),
            _ => ((0.0, 1.0), (0.0, 1.0)),
        };
    }
    let pad = |a: f64, b: f64| {
        let span = (b - a).max(1e-3);
        (a - 0.05 * span, b + 0.05 * span)
    };
    let (mut xr, mut yr) = (pad(x0, x1), pad(y0, y1));
    if let Axes::FixedY(lo, hi) = axes {
        yr = (lo, hi);
    }
    if axes == Axes::Equal {
        let half = 0.5 * (xr.1 - xr.0).max(yr.1 - yr.0);
        let (cx, cy) = (0.5 * (xr.0 + xr.1), 0.5 * (yr.0 + yr.1));
        xr = (cx - half, cx + half);
        yr = (cy - half, cy + half);
    }
    (xr, yr)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curve(points: Vec<(f64, f64)>) -> Curve {
        Curve::line("c", INK, points)
    }

    fn assert_close(got: ((f64, f64), (f64, f64)), want: ((f64, f64), (f64, f64))) {
        let d = [
            got.0 .0 - want.0 .0,
            got.0 .1 - want.0 .1,
            got.1 .0 - want.1 .0,
            got.1 .1 - want.1 .1,
        ];
        assert!(d.iter().all(|d| d.abs() < 1e-12), "{got:?} vs {want:?}");
    }

    #[test]
    fn ranges_pad_the_data_and_skip_non_finite_points() {
        let c = curve(vec![
            (0.0, 10.0),
            (2.0, 20.0),
            (f64::NAN, 1e9),
            (1.0, f64::INFINITY),
        ]);
        // Spans 2 and 10, padded by 5 % on each side.
        assert_close(ranges(&[c], Axes::Auto), ((-0.1, 2.1), (9.5, 20.5)));
    }

    #[test]
    fn equal_axes_share_the_larger_span_about_the_data_centre() {
        let c = curve(vec![(0.0, 10.0), (2.0, 20.0)]);
        let ((x0, x1), (y0, y1)) = ranges(&[c], Axes::Equal);
        assert!((x1 - x0 - 11.0).abs() < 1e-12 && (y1 - y0 - 11.0).abs() < 1e-12);
        assert!((x0 + x1 - 2.0).abs() < 1e-12 && (y0 + y1 - 30.0).abs() < 1e-12);
    }

    #[test]
    fn fixed_y_keeps_its_range_with_or_without_data() {
        let c = curve(vec![(0.0, 1500.0), (4.0, 1600.0)]);
        let fixed = Axes::FixedY(1080.0, 1920.0);
        assert_close(ranges(&[c], fixed), ((-0.2, 4.2), (1080.0, 1920.0)));
        assert_close(ranges(&[], fixed), ((0.0, 1.0), (1080.0, 1920.0)));
        assert_close(ranges(&[], Axes::Auto), ((0.0, 1.0), (0.0, 1.0)));
    }
}
