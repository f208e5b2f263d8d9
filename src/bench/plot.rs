//! PNG plots of the bench runs (feature `plots`): per scenario the plan view, depth, position and yaw
//! errors of every controller against the reference; per run the eight thruster forces.
//!
//! The charts themselves are [`crate::plot`]'s.

use std::path::{Path, PathBuf};

use anyhow::anyhow;
use nalgebra::Vector6;
use plotters::style::RGBColor;

use super::scenario::ScenarioName;
use super::{ControllerName, Run};
use crate::plot::{self, Axes, Curve, Panel, INK, THRUSTER_COLOURS};

/// Title and caption sizes of the bench's figures (px).
const TITLE_PX: u32 = 26;
const CAPTION_PX: u32 = 20;

fn colour(c: ControllerName) -> RGBColor {
    match c {
        ControllerName::PidDesignNote => RGBColor(200, 40, 40),
        ControllerName::Pid => RGBColor(30, 90, 200),
        ControllerName::Mpc => RGBColor(20, 150, 60),
        ControllerName::MpcNoObserver => RGBColor(230, 150, 0),
    }
}

/// A bench panel: axes that span the data.
fn panel<'a>(caption: &'a str, x_desc: &'a str, y_desc: &'a str) -> Panel<'a> {
    Panel::new(caption, x_desc, y_desc).caption_px(CAPTION_PX)
}

/// Writes `<scenario>.png` for every scenario and `<scenario>-<controller>-thrusters.png` for every run
/// into `dir`; returns the files written.
pub fn write_all(dir: &Path, runs: &[Run]) -> anyhow::Result<Vec<PathBuf>> {
    plot::register_font()?;
    std::fs::create_dir_all(dir).map_err(|e| anyhow!("cannot create {}: {e}", dir.display()))?;
    let mut written = Vec::new();
    let mut scenarios: Vec<ScenarioName> = Vec::new();
    for r in runs {
        if !scenarios.contains(&r.scenario) {
            scenarios.push(r.scenario);
        }
    }
    for s in scenarios {
        let these: Vec<&Run> = runs.iter().filter(|r| r.scenario == s).collect();
        let path = dir.join(format!("{}.png", s.as_str()));
        scenario_figure(&path, s, &these)?;
        written.push(path);
        for r in these {
            let path = dir.join(format!(
                "{}-{}-thrusters.png",
                s.as_str(),
                r.controller.as_str()
            ));
            thruster_figure(&path, r)?;
            written.push(path);
        }
    }
    Ok(written)
}

fn scenario_figure(path: &Path, s: ScenarioName, runs: &[&Run]) -> anyhow::Result<()> {
    let root = plot::canvas(path, (1400, 1000))?;
    let root = plot::titled(&root, &format!("rovctl bench: {}", s.as_str()), TITLE_PX)?;
    let panels = root.split_evenly((2, 2));
    let Some(first) = runs.first() else {
        return Ok(());
    };

    // Plan view: east on the horizontal axis, north up.
    let plan_of =
        |eta: &[Vector6<f64>]| -> Vec<(f64, f64)> { eta.iter().map(|e| (e[1], e[0])).collect() };
    let depth_of = |r: &Run, eta: &[Vector6<f64>]| -> Vec<(f64, f64)> {
        r.trace
            .t_s
            .iter()
            .zip(eta)
            .map(|(t, e)| (*t, e[2]))
            .collect()
    };
    let mut plan = vec![Curve::line("reference", INK, plan_of(&first.trace.eta_ref))];
    let mut depth = vec![Curve::line(
        "reference",
        INK,
        depth_of(first, &first.trace.eta_ref),
    )];
    let mut pos_err = Vec::new();
    let mut yaw_err = Vec::new();
    for r in runs {
        let tr = &r.trace;
        let label = r.controller.as_str();
        let c = colour(r.controller);
        plan.push(Curve::line(label, c, plan_of(&tr.eta)));
        depth.push(Curve::line(label, c, depth_of(r, &tr.eta)));
        pos_err.push(Curve::line(
            label,
            c,
            (0..tr.t_s.len())
                .map(|k| (tr.t_s[k], tr.position_error_m(k)))
                .collect(),
        ));
        yaw_err.push(Curve::line(
            label,
            c,
            (0..tr.t_s.len())
                .map(|k| (tr.t_s[k], tr.yaw_error_rad(k).to_degrees()))
                .collect(),
        ));
    }
    panel("plan view", "east y (m)", "north x (m)")
        .axes(Axes::Equal)
        .draw(&panels[0], &plan)?;
    panel("depth", "t (s)", "z (m, down)").draw(&panels[1], &depth)?;
    panel("position error ‖p − p_ref‖", "t (s)", "m").draw(&panels[2], &pos_err)?;
    panel("yaw error wrap(ψ − ψ_ref)", "t (s)", "deg").draw(&panels[3], &yaw_err)?;
    plot::present(&root, path)
}

fn thruster_figure(path: &Path, r: &Run) -> anyhow::Result<()> {
    let root = plot::canvas(path, (1400, 600))?;
    let tr = &r.trace;
    let curves: Vec<Curve> = (0..8)
        .map(|i| {
            Curve::line(
                format!("T{} (ch {})", i + 1, i + 1),
                THRUSTER_COLOURS[i],
                tr.t_s
                    .iter()
                    .zip(&tr.forces_n)
                    .map(|(t, f)| (*t, f[i]))
                    .collect(),
            )
        })
        .collect();
    let caption = format!(
        "commanded thruster forces: {} × {}",
        r.scenario.as_str(),
        r.controller.as_str()
    );
    panel(&caption, "t (s)", "N").draw(&root, &curves)?;
    plot::present(&root, path)
}
