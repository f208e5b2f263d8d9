//! The battery: an open-circuit voltage that falls with the charge drawn and an internal resistance,
//!
//! ```text
//! V = V_oc(SoC) − R_int · I,      dSoC/dt = −I / (3600 · C_Ah)
//! ```
//!
//! with V_oc per cell interpolated linearly in `sim.toml`'s table and multiplied by the cell count. The
//! thrusters' current depends on the voltage (the T200 tables) and the voltage on the current, so the plant
//! solves the pair by fixed-point iteration each step (see `plant`); the map contracts because
//! R_int · dI/dV is well below 1 for any sane pack.

use crate::config::sim::BatteryConfig;

#[derive(Debug, Clone, PartialEq)]
pub struct Battery {
    cfg: BatteryConfig,
    soc: f64,
    consumed_ah: f64,
    energy_j: f64,
    current_a: f64,
    voltage_v: f64,
}

impl Battery {
    pub fn new(cfg: &BatteryConfig) -> Self {
        let mut b = Battery {
            cfg: cfg.clone(),
            soc: cfg.initial_soc,
            consumed_ah: 0.0,
            energy_j: 0.0,
            current_a: 0.0,
            voltage_v: 0.0,
        };
        b.voltage_v = b.open_circuit_v();
        b
    }

    /// V_oc at the present state of charge (V).
    pub fn open_circuit_v(&self) -> f64 {
        let cell = interpolate(&self.cfg.ocv_soc, &self.cfg.ocv_cell_v, self.soc);
        cell * self.cfg.cells as f64
    }

    /// Terminal voltage for a draw of `current_a` from an open-circuit `ocv_v`, never below zero.
    pub fn terminal_v(&self, ocv_v: f64, current_a: f64) -> f64 {
        (ocv_v - self.cfg.internal_resistance_ohm * current_a).max(0.0)
    }

    /// Draws `current_a` at `voltage_v` for `dt_s`: charge, energy and the reported values.
    pub fn draw(&mut self, current_a: f64, voltage_v: f64, dt_s: f64) {
        let ah = current_a * dt_s / 3600.0;
        self.consumed_ah += ah;
        self.energy_j += current_a * voltage_v * dt_s;
        self.soc = (self.soc - ah / self.cfg.capacity_ah).clamp(0.0, 1.0);
        self.current_a = current_a;
        self.voltage_v = voltage_v;
    }

    /// State of charge 0..1.
    pub fn soc(&self) -> f64 {
        self.soc
    }
    /// Terminal voltage at the last step (V).
    pub fn voltage_v(&self) -> f64 {
        self.voltage_v
    }
    /// Current drawn at the last step (A).
    pub fn current_a(&self) -> f64 {
        self.current_a
    }
    /// Charge drawn since start (Ah).
    pub fn consumed_ah(&self) -> f64 {
        self.consumed_ah
    }
    /// Energy drawn since start (J).
    pub fn energy_j(&self) -> f64 {
        self.energy_j
    }
    pub fn cells(&self) -> u32 {
        self.cfg.cells
    }
    pub fn internal_resistance_ohm(&self) -> f64 {
        self.cfg.internal_resistance_ohm
    }
    pub fn hotel_current_a(&self) -> f64 {
        self.cfg.hotel_current_a
    }
}

/// Piecewise-linear y(x) over ascending `xs`, clamped at both ends.
pub fn interpolate(xs: &[f64], ys: &[f64], x: f64) -> f64 {
    let n = xs.len().min(ys.len());
    if n == 0 {
        return 0.0;
    }
    if x <= xs[0] {
        return ys[0];
    }
    for i in 1..n {
        if x <= xs[i] {
            let f = (x - xs[i - 1]) / (xs[i] - xs[i - 1]);
            return ys[i - 1] + f * (ys[i] - ys[i - 1]);
        }
    }
    ys[n - 1]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::sim::SimConfig;

    fn battery() -> Battery {
        Battery::new(&SimConfig::builtin().unwrap().battery)
    }

    #[test]
    fn full_pack_reads_cells_times_full_cell_voltage() {
        let b = battery();
        // 4 cells × 4.20 V at SoC 1 (the table's last point).
        assert!((b.open_circuit_v() - 16.8).abs() < 1e-12);
    }

    #[test]
    fn charge_counting_matches_capacity() {
        let mut b = battery();
        // 18 A for 30 min from an 18 Ah pack: half the charge, 9 Ah.
        for _ in 0..1800 {
            b.draw(18.0, 15.0, 1.0);
        }
        assert!((b.soc() - 0.5).abs() < 1e-9);
        assert!((b.consumed_ah() - 9.0).abs() < 1e-9);
        // V_oc at SoC 0.5: 3.74 V per cell.
        assert!((b.open_circuit_v() - 4.0 * 3.74).abs() < 1e-9);
        // Energy: 18 A × 15 V × 1800 s.
        assert!((b.energy_j() - 18.0 * 15.0 * 1800.0).abs() < 1e-6);
    }

    #[test]
    fn terminal_voltage_sags_by_i_r() {
        let b = battery();
        let r = b.internal_resistance_ohm();
        assert!((b.terminal_v(16.8, 100.0) - (16.8 - 100.0 * r)).abs() < 1e-12);
    }

    #[test]
    fn interpolation_clamps_and_is_linear() {
        let xs = [0.0, 1.0, 3.0];
        let ys = [0.0, 10.0, 30.0];
        assert_eq!(interpolate(&xs, &ys, -1.0), 0.0);
        assert_eq!(interpolate(&xs, &ys, 2.0), 20.0);
        assert_eq!(interpolate(&xs, &ys, 5.0), 30.0);
    }
}
