//! PNG plots of a demo run (feature `plots`): the track from above with the waypoints, depth and
//! heading against their targets over time, and the eight thruster PWMs as the plant reported them.
//!
//! Text is rendered in pure Rust (plotters' `ab_glyph` backend) with the bundled DejaVu Sans (the same
//! asset as the bench plots), so no system font libraries are needed. The panel helper here is generic
//! (labelled curves plus optional markers) so the bench and the demo can share one once both land.

use super::mission::Pose;
use super::record::Sample;
use crate::actuation::{PWM_MAX_US, PWM_MIN_US};
use anyhow::anyhow;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Once;

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

fn register_font() -> anyhow::Result<()> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        result = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).map_err(|_| {
            anyhow!("the bundled font assets/fonts/DejaVuSans.ttf is not a valid font")
        });
    });
    result
}

const BLACK_: RGBColor = RGBColor(0, 0, 0);
const TRACK: RGBColor = RGBColor(30, 90, 200);
const THRUSTER_COLOURS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

/// One curve of a panel.
pub struct Curve {
    pub label: String,
    pub colour: RGBColor,
    pub points: Vec<(f64, f64)>,
    /// Draw circles at the points instead of a line.
    pub markers: bool,
    /// Line width (px). Keep 1 for noisy data: plotters joins wide lines with mitres, and a sharp
    /// reversal between two noisy samples then draws a long spike.
    pub width: u32,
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

/// Writes `track.png`, `depth-yaw.png` and `thrusters.png` into `dir`; returns the files written.
/// `waypoints` starts with the start pose.
pub fn write_all(
    dir: &Path,
    samples: &[Sample],
    waypoints: &[Pose],
    title: &str,
) -> anyhow::Result<Vec<PathBuf>> {
    register_font()?;
    let t0 = samples.first().map_or(0.0, |s| s.t_s);
    let mut written = Vec::new();

    let track = dir.join("track.png");
    track_figure(&track, samples, waypoints, title)?;
    written.push(track);

    let depth_yaw = dir.join("depth-yaw.png");
    depth_yaw_figure(&depth_yaw, samples, t0, title)?;
    written.push(depth_yaw);

    let thrusters = dir.join("thrusters.png");
    thruster_figure(&thrusters, samples, t0, title)?;
    written.push(thrusters);
    Ok(written)
}

fn track_figure(
    path: &Path,
    samples: &[Sample],
    waypoints: &[Pose],
    title: &str,
) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1000, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    // East to the right, north up: the view from above.
    // The vehicle first, so the plan and the waypoints stay visible on top of its noisy track.
    let curves = vec![
        Curve {
            label: "vehicle (plant LOCAL_POSITION_NED)".into(),
            colour: TRACK,
            points: samples
                .iter()
                .map(|s| (s.pose.east_m, s.pose.north_m))
                .collect(),
            markers: false,
            width: 1,
        },
        Curve {
            label: "planned path".into(),
            colour: BLACK_,
            points: waypoints.iter().map(|w| (w.east_m, w.north_m)).collect(),
            markers: false,
            width: 2,
        },
        Curve {
            label: "waypoints".into(),
            colour: RGBColor(200, 40, 40),
            points: waypoints.iter().map(|w| (w.east_m, w.north_m)).collect(),
            markers: true,
            width: 2,
        },
    ];
    panel(
        &root,
        &format!("{title}: track from above"),
        "east (m)",
        "north (m)",
        &curves,
        Axes::Equal,
    )?;
    root.present()
        .map_err(|e| anyhow!("{}: {e}", path.display()))
}

/// Unwraps a heading sequence (deg) so a turn through ±180° stays continuous.
fn unwrap_deg(values: impl IntoIterator<Item = f64>) -> Vec<f64> {
    let mut out: Vec<f64> = Vec::new();
    for v in values {
        let next = match out.last() {
            Some(&prev) if prev.is_finite() && v.is_finite() => {
                prev + (v - prev + 180.0).rem_euclid(360.0) - 180.0
            }
            _ => v,
        };
        out.push(next);
    }
    out
}

fn depth_yaw_figure(path: &Path, samples: &[Sample], t0: f64, title: &str) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1400, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let panels = root.split_evenly((2, 1));
    let t = |s: &Sample| s.t_s - t0;
    let line = |label: &str, colour: RGBColor, points: Vec<(f64, f64)>, width: u32| Curve {
        label: label.into(),
        colour,
        points,
        markers: false,
        width,
    };
    let depth = vec![
        line(
            "target",
            BLACK_,
            samples
                .iter()
                .filter_map(|s| s.target.map(|p| (t(s), p.down_m)))
                .collect(),
            2,
        ),
        line(
            "vehicle",
            TRACK,
            samples.iter().map(|s| (t(s), s.pose.down_m)).collect(),
            1,
        ),
    ];
    panel(
        &panels[0],
        &format!("{title}: depth"),
        "t (s)",
        "depth (m, down)",
        &depth,
        Axes::Auto,
    )?;
    // Each heading unwrapped on its own, the vehicle's starting next to the first target: a full turn
    // the vehicle really made shows as 360°, not as a jump.
    let targets: Vec<(f64, f64)> = samples
        .iter()
        .filter_map(|s| s.target.map(|p| (t(s), p.yaw_rad.to_degrees())))
        .collect();
    let target_deg = unwrap_deg(targets.iter().map(|p| p.1));
    let first_target = target_deg.first().copied().unwrap_or(0.0);
    let mut vehicle_deg = unwrap_deg(samples.iter().map(|s| s.pose.yaw_rad.to_degrees()));
    if let Some(&v0) = vehicle_deg.first() {
        let shift = 360.0 * ((first_target - v0) / 360.0).round();
        vehicle_deg.iter_mut().for_each(|v| *v += shift);
    }
    let yaw_curves = vec![
        line(
            "target",
            BLACK_,
            targets
                .iter()
                .zip(&target_deg)
                .map(|(p, y)| (p.0, *y))
                .collect(),
            2,
        ),
        line(
            "vehicle",
            TRACK,
            samples
                .iter()
                .zip(&vehicle_deg)
                .map(|(s, y)| (t(s), *y))
                .collect(),
            1,
        ),
    ];
    panel(
        &panels[1],
        "heading (unwrapped)",
        "t (s)",
        "yaw (deg)",
        &yaw_curves,
        Axes::Auto,
    )?;
    root.present()
        .map_err(|e| anyhow!("{}: {e}", path.display()))
}

fn thruster_figure(path: &Path, samples: &[Sample], t0: f64, title: &str) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1400, 1100)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let root = root
        .titled(
            &format!("{title}: thruster PWM (plant SERVO_OUTPUT_RAW)"),
            (FAMILY, 24).into_font(),
        )
        .map_err(|e| anyhow!("{e}"))?;
    let panels = root.split_evenly((4, 2));
    for (i, area) in panels.iter().enumerate() {
        let curves = vec![Curve {
            label: String::new(),
            colour: THRUSTER_COLOURS[i],
            points: samples
                .iter()
                .filter(|s| s.pwm_us[i] != 0)
                .map(|s| (s.t_s - t0, f64::from(s.pwm_us[i])))
                .collect(),
            markers: false,
            width: 1,
        }];
        // One scale, the ESC's range, so the eight panels compare at a glance.
        let esc = (f64::from(PWM_MIN_US) - 20.0, f64::from(PWM_MAX_US) + 20.0);
        panel(
            area,
            &format!("output {}", i + 1),
            "t (s)",
            "µs",
            &curves,
            Axes::FixedY(esc.0, esc.1),
        )?;
    }
    root.present()
        .map_err(|e| anyhow!("{}: {e}", path.display()))
}

/// Finite data range of all curves, padded; `Equal` pads the smaller axis so both have the same span.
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

/// One chart: `curves` on a mesh with a legend.
pub fn panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    caption: &str,
    x_desc: &str,
    y_desc: &str,
    curves: &[Curve],
    axes: Axes,
) -> anyhow::Result<()> {
    let ((x0, x1), (y0, y1)) = ranges(curves, axes);
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FAMILY, 22).into_font())
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unwrap_keeps_a_turn_through_180_continuous() {
        let u = unwrap_deg([170.0, 179.0, -179.0, -90.0, 0.0, 10.0]);
        assert_eq!(u, vec![170.0, 179.0, 181.0, 270.0, 360.0, 370.0]);
    }
}
