//! PNG plots of a demo run (feature `plots`): the track from above with the waypoints, depth and
//! heading against their targets over time, and the eight thruster PWMs as the plant reported them.
//!
//! The charts themselves are [`crate::plot`]'s, shared with the bench.

use super::mission::Pose;
use super::record::Sample;
use crate::actuation::{PWM_MAX_US, PWM_MIN_US};
use crate::plot::{self, Axes, Curve, Panel, INK, THRUSTER_COLOURS};
use plotters::style::RGBColor;
use std::path::{Path, PathBuf};

/// Title size of the thruster figure (px).
const TITLE_PX: u32 = 24;
const TRACK: RGBColor = RGBColor(30, 90, 200);

/// Writes `track.png`, `depth-yaw.png` and `thrusters.png` into `dir`; returns the files written.
/// `waypoints` starts with the start pose.
pub fn write_all(
    dir: &Path,
    samples: &[Sample],
    waypoints: &[Pose],
    title: &str,
) -> anyhow::Result<Vec<PathBuf>> {
    plot::register_font()?;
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
    let root = plot::canvas(path, (1000, 1000))?;
    // East to the right, north up: the view from above.
    // The vehicle first, so the plan and the waypoints stay visible on top of its noisy track.
    let plan: Vec<(f64, f64)> = waypoints.iter().map(|w| (w.east_m, w.north_m)).collect();
    let curves = vec![
        Curve::line(
            "vehicle (plant LOCAL_POSITION_NED)",
            TRACK,
            samples
                .iter()
                .map(|s| (s.pose.east_m, s.pose.north_m))
                .collect(),
        ),
        Curve {
            width: 2,
            ..Curve::line("planned path", INK, plan.clone())
        },
        Curve {
            width: 2,
            markers: true,
            ..Curve::line("waypoints", RGBColor(200, 40, 40), plan)
        },
    ];
    Panel::new(
        &format!("{title}: track from above"),
        "east (m)",
        "north (m)",
    )
    .axes(Axes::Equal)
    .draw(&root, &curves)?;
    plot::present(&root, path)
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
    let root = plot::canvas(path, (1400, 1000))?;
    let panels = root.split_evenly((2, 1));
    let t = |s: &Sample| s.t_s - t0;
    let line = |label: &str, colour: RGBColor, points: Vec<(f64, f64)>, width: u32| Curve {
        width,
        ..Curve::line(label, colour, points)
    };
    let depth = vec![
        line(
            "target",
            INK,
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
    Panel::new(&format!("{title}: depth"), "t (s)", "depth (m, down)").draw(&panels[0], &depth)?;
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
            INK,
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
    Panel::new("heading (unwrapped)", "t (s)", "yaw (deg)").draw(&panels[1], &yaw_curves)?;
    plot::present(&root, path)
}

fn thruster_figure(path: &Path, samples: &[Sample], t0: f64, title: &str) -> anyhow::Result<()> {
    let root = plot::canvas(path, (1400, 1100))?;
    let root = plot::titled(
        &root,
        &format!("{title}: thruster PWM (plant SERVO_OUTPUT_RAW)"),
        TITLE_PX,
    )?;
    let panels = root.split_evenly((4, 2));
    for (i, area) in panels.iter().enumerate() {
        let curves = vec![Curve::line(
            "",
            THRUSTER_COLOURS[i],
            samples
                .iter()
                .filter(|s| s.pwm_us[i] != 0)
                .map(|s| (s.t_s - t0, f64::from(s.pwm_us[i])))
                .collect(),
        )];
        // One scale, the ESC's range, so the eight panels compare at a glance.
        let esc = (f64::from(PWM_MIN_US) - 20.0, f64::from(PWM_MAX_US) + 20.0);
        Panel::new(&format!("output {}", i + 1), "t (s)", "µs")
            .axes(Axes::FixedY(esc.0, esc.1))
            .draw(area, &curves)?;
    }
    plot::present(&root, path)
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
