//! Stability margins measured in closed loop (`rovctl bench --margins`).
//!
//! A linear design predicts a gain margin (how much harder the plant may answer than the model before
//! the loop oscillates) and a delay margin (how much dead time it takes). The whole loop — estimator,
//! disturbance observer, allocation, the T200 inverse, saturations, the MPC's constraints — is not
//! linear, so the bench measures them: from a base plant (a grid point, `nominal` by default) it walks
//! the plant's thrust effectiveness up and down and adds a command delay, rung by rung along
//! `[margins]` of bench.toml, and runs station keeping at each rung. A rung holds while the run shows
//! no limit cycle, does not diverge and keeps its PWM variation within `max_pwm_variation_us_s` (past
//! its margin a loop may thrash without a clean period); the margin is the last rung held before the
//! first one that fails (walking outward, so a rung beyond a failure does not count).
//!
//! Effectiveness and delay rungs multiply / add to the base point's own figures.

use std::fmt::Write as _;

use super::scenario::ScenarioName;
use super::{BenchInputs, BenchOptions, ControllerName, PlantCase, Run};

/// What a ladder varies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Axis {
    /// Plant thrust per newton above the model's (× the base point's).
    GainUp,
    /// Plant thrust per newton below the model's.
    GainDown,
    /// Transport delay added to the base point's (s).
    Delay,
}

impl Axis {
    pub const ALL: [Axis; 3] = [Axis::GainUp, Axis::GainDown, Axis::Delay];

    fn label(self) -> &'static str {
        match self {
            Axis::GainUp => "gain up",
            Axis::GainDown => "gain down",
            Axis::Delay => "delay",
        }
    }
}

/// One rung's outcome.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Rung {
    pub value: f64,
    /// Whether the rung holds: no limit cycle, no divergence, PWM variation within the bound.
    pub holds: bool,
    pub limit_cycle: bool,
    pub diverged: bool,
    pub pwm_variation_us_s: f64,
    pub rms_pos_m: f64,
    pub rms_yaw_deg: f64,
    pub limit_cycle_signal: Option<String>,
}

/// One controller's margin along one axis.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Margin {
    pub controller: &'static str,
    pub base: String,
    pub axis: Axis,
    /// The last rung held before the first failure (`None`: the first rung already fails, i.e. the
    /// margin is below it); the whole ladder held when it is the last rung.
    pub held: Option<f64>,
    /// Whether every rung held.
    pub whole_ladder: bool,
    pub rungs: Vec<Rung>,
}

/// The rungs of one axis.
fn ladder(inputs: &BenchInputs, axis: Axis) -> &[f64] {
    let m = &inputs.bench.margins;
    match axis {
        Axis::GainUp => &m.gain_up,
        Axis::GainDown => &m.gain_down,
        Axis::Delay => &m.delay_s,
    }
}

/// The base plant moved to one rung.
fn at_rung(base: &PlantCase, axis: Axis, value: f64) -> PlantCase {
    let mut case = base.clone();
    match axis {
        Axis::GainUp | Axis::GainDown => case.settings.thrusters.effectiveness *= value,
        Axis::Delay => case.settings.command_delay_s += value,
    }
    let base_name = base.name.as_deref().unwrap_or("bench");
    case.name = Some(match axis {
        Axis::GainUp | Axis::GainDown => format!("{base_name} x{value}"),
        Axis::Delay => format!("{base_name} +{:.0} ms", value * 1e3),
    });
    case
}

/// Runs every rung of every axis for the controllers of `opts` on `base`, station keeping only.
pub fn measure(
    inputs: &BenchInputs,
    base: &PlantCase,
    opts: &BenchOptions,
) -> anyhow::Result<Vec<Margin>> {
    let mut cases = Vec::new();
    let mut index = Vec::new();
    for axis in Axis::ALL {
        for &v in ladder(inputs, axis) {
            cases.push(at_rung(base, axis, v));
            index.push((axis, v));
        }
    }
    let opts = BenchOptions {
        scenarios: vec![ScenarioName::StationKeeping],
        extra: Vec::new(),
        ..opts.clone()
    };
    let runs = super::run_cases(inputs, &cases, &opts)?;
    let base_name = base.name.as_deref().unwrap_or("bench");
    let max_pwm = inputs.bench.margins.max_pwm_variation_us_s;
    let mut margins = Vec::new();
    for &controller in &opts.controllers {
        for axis in Axis::ALL {
            let rungs = index
                .iter()
                .zip(&cases)
                .filter(|((a, _), _)| *a == axis)
                .filter_map(|(&(_, value), case)| {
                    let run = find(&runs, case, controller)?;
                    Some(Rung::from_metrics(value, &run.metrics, max_pwm))
                })
                .collect();
            margins.push(margin(controller, base_name, axis, rungs));
        }
    }
    Ok(margins)
}

impl Rung {
    /// A rung's outcome from its run: it holds without a limit cycle, without divergence and with
    /// the PWM variation at most `max_pwm_us_s`.
    fn from_metrics(value: f64, m: &super::metrics::Metrics, max_pwm_us_s: f64) -> Self {
        Self {
            value,
            holds: !m.limit_cycle && !m.diverged && m.pwm_variation_us_s <= max_pwm_us_s,
            limit_cycle: m.limit_cycle,
            diverged: m.diverged,
            pwm_variation_us_s: m.pwm_variation_us_s,
            rms_pos_m: m.rms_pos_m,
            rms_yaw_deg: m.rms_yaw_deg,
            limit_cycle_signal: m.limit_cycle_signal.clone(),
        }
    }
}

fn find<'a>(runs: &'a [Run], case: &PlantCase, c: ControllerName) -> Option<&'a Run> {
    runs.iter()
        .find(|r| r.controller == c && r.grid_point.as_deref() == case.name.as_deref())
}

/// The margin: walking outward, the last rung held before the first failure.
pub fn margin(controller: ControllerName, base: &str, axis: Axis, rungs: Vec<Rung>) -> Margin {
    let first_fail = rungs.iter().position(|r| !r.holds);
    let held = match first_fail {
        Some(0) => None,
        Some(i) => Some(rungs[i - 1].value),
        None => rungs.last().map(|r| r.value),
    };
    Margin {
        controller: controller.as_str(),
        base: base.to_string(),
        axis,
        held,
        whole_ladder: first_fail.is_none(),
        rungs,
    }
}

/// The margins as a table: one line per controller and axis, the rungs with their PWM variation
/// (µs/s; `*` marks a limit cycle, `!` a divergence, `^` a variation above the bound).
pub fn table(margins: &[Margin]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<8} {:<12} {:<10} {:>10}  rungs: value pwm_var us/s (* limit cycle, ! diverged, ^ above the bound)",
        "ctrl", "base", "axis", "margin"
    );
    for m in margins {
        let unit = |v: f64| match m.axis {
            Axis::Delay => format!("{:.0} ms", v * 1e3),
            _ => format!("x{v}"),
        };
        let held = match (m.held, m.whole_ladder) {
            (Some(v), true) => format!(">= {}", unit(v)),
            (Some(v), false) => unit(v),
            (None, _) => format!(
                "< {}",
                m.rungs.first().map_or(String::new(), |r| unit(r.value))
            ),
        };
        let rungs: Vec<String> = m
            .rungs
            .iter()
            .map(|r| {
                let mark = if r.diverged {
                    "!"
                } else if r.limit_cycle {
                    "*"
                } else if !r.holds {
                    "^"
                } else {
                    ""
                };
                format!("{} {:.0}{mark}", unit(r.value), r.pwm_variation_us_s)
            })
            .collect();
        let _ = writeln!(
            s,
            "{:<8} {:<12} {:<10} {:>10}  {}",
            m.controller,
            m.base,
            m.axis.label(),
            held,
            rungs.join(" | ")
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rung(value: f64, ok: bool) -> Rung {
        Rung {
            value,
            holds: ok,
            limit_cycle: !ok,
            diverged: false,
            pwm_variation_us_s: 1.0,
            rms_pos_m: 0.0,
            rms_yaw_deg: 0.0,
            limit_cycle_signal: None,
        }
    }

    #[test]
    fn the_margin_is_the_last_rung_before_the_first_failure() {
        let m = |oks: &[bool]| {
            let rungs = oks
                .iter()
                .enumerate()
                .map(|(i, &ok)| rung(1.0 + i as f64, ok))
                .collect();
            margin(ControllerName::Pid, "nominal", Axis::GainUp, rungs)
        };
        // a rung held beyond a failure does not count
        let a = m(&[true, true, false, true]);
        assert_eq!((a.held, a.whole_ladder), (Some(2.0), false));
        let b = m(&[false, true]);
        assert_eq!((b.held, b.whole_ladder), (None, false));
        let c = m(&[true, true, true]);
        assert_eq!((c.held, c.whole_ladder), (Some(3.0), true));
    }
}
