//! `rovctl model`: the vehicle model and the actuation chain from the command line.
//!
//! * `params`: the effective model matrices and the thruster matrix B.
//! * `xdot`: ẋ = f(x, τ) for JSON lines on stdin.
//! * `allocate`: wrench → eight forces and PWMs at a battery voltage.
//! * `pwm` / `force`: one thruster's force → PWM and PWM → force.
//!
//! Every flag is checked before anything runs; bad input (a flag, a config file, a stdin line) is an
//! error naming the field or line and the allowed range, exit code 2, and nothing on stdout. `xdot`
//! therefore reads and checks all of stdin before it prints its first line.

use nalgebra::{SMatrix, Vector6};
use rovctl::actuation::{Actuation, Strategy, T200Curves, N_THRUSTERS, PWM_MAX_US, PWM_MIN_US};
use rovctl::config;
use rovctl::model::{state, Environment, State, Vehicle};
use serde_json::{json, Value};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand)]
enum Command {
    /// The effective model matrices (M_RB, M_A, damping, W, B, r_G, r_B) and the thruster matrix B.
    Params(ParamsArgs),
    /// ẋ = f(x, τ): one JSON line {"eta":[6],"nu":[6],"tau":[6],"nu_c":[6]?} per input line on stdin →
    /// one line {"eta_dot":[6],"nu_dot":[6]}. All of stdin is read and checked before any output.
    Xdot(XdotArgs),
    /// A body wrench → eight thruster forces and PWMs (channel order) at a battery voltage.
    Allocate(AllocateArgs),
    /// One thruster: force (N) → PWM (µs) at a battery voltage.
    Pwm(PwmArgs),
    /// One thruster: PWM (µs) → force (N) at a battery voltage.
    Force(ForceArgs),
}

#[derive(clap::Args)]
struct ParamsArgs {
    /// Vehicle parameter file (default: the embedded bluerov2-heavy.toml).
    #[arg(long, value_name = "FILE")]
    vehicle: Option<PathBuf>,
    /// Thruster geometry file (default: the embedded thrusters.toml).
    #[arg(long, value_name = "FILE")]
    thrusters: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct XdotArgs {
    /// Vehicle parameter file (default: the embedded bluerov2-heavy.toml).
    #[arg(long, value_name = "FILE")]
    vehicle: Option<PathBuf>,
}

#[derive(clap::Args)]
struct AllocateArgs {
    /// Body wrench τ = [X, Y, Z, K, M, N] (N, N m), body axes x forward, y starboard, z down.
    #[arg(long, value_name = "FX,FY,FZ,MX,MY,MZ", allow_hyphen_values = true, value_parser = parse_wrench)]
    wrench: Vector6<f64>,
    /// Battery voltage (V); the T200 tables cover 10..20 V and the nearest one is used outside.
    #[arg(long, value_name = "V", allow_hyphen_values = true, value_parser = parse_voltage)]
    voltage: f64,
    /// Allocation strategy (default: the thrusters file's, normally `constrained`).
    #[arg(long, value_name = "S", value_parser = parse_strategy)]
    strategy: Option<Strategy>,
    /// Thruster geometry file (default: the embedded thrusters.toml).
    #[arg(long, value_name = "FILE")]
    thrusters: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct PwmArgs {
    /// Thrust (N): positive forward, negative reverse. Beyond the limits gives 1100 or 1900 µs.
    #[arg(long, value_name = "N", allow_hyphen_values = true, value_parser = parse_force)]
    force: f64,
    /// Battery voltage (V); the T200 tables cover 10..20 V and the nearest one is used outside.
    #[arg(long, value_name = "V", allow_hyphen_values = true, value_parser = parse_voltage)]
    voltage: f64,
    /// Thruster file whose T200 tables to use (default: the embedded thrusters.toml).
    #[arg(long, value_name = "FILE")]
    thrusters: Option<PathBuf>,
    /// Print {"pwm_us": …} instead of the bare number.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct ForceArgs {
    /// Pulse width (µs), 1100..1900.
    #[arg(long, value_name = "US", allow_hyphen_values = true, value_parser = parse_pwm)]
    pwm: f64,
    /// Battery voltage (V); the T200 tables cover 10..20 V and the nearest one is used outside.
    #[arg(long, value_name = "V", allow_hyphen_values = true, value_parser = parse_voltage)]
    voltage: f64,
    /// Thruster file whose T200 tables to use (default: the embedded thrusters.toml).
    #[arg(long, value_name = "FILE")]
    thrusters: Option<PathBuf>,
    /// Print {"force_n": …} instead of the bare number.
    #[arg(long)]
    json: bool,
}

/// Allowed battery voltages on the command line (V).
const VOLTAGE_RANGE_V: (f64, f64) = (0.0, 60.0);

pub fn run(args: Args) -> ExitCode {
    match args.command {
        Command::Params(a) => params(a),
        Command::Xdot(a) => xdot(a),
        Command::Allocate(a) => allocate(a),
        Command::Pwm(a) => pwm(a),
        Command::Force(a) => force(a),
    }
}

fn params(args: ParamsArgs) -> ExitCode {
    let vehicle = match config::vehicle::load_vehicle(args.vehicle.as_deref()) {
        Ok(v) => v,
        Err(e) => return super::bad_input(e),
    };
    let thrusters = match config::actuation::load(args.thrusters.as_deref()) {
        Ok(t) => t,
        Err(e) => return super::bad_input(e),
    };
    let p = &vehicle.params;
    let b = thrusters.thruster_matrix();
    let names: Vec<&str> = thrusters
        .geometry
        .thrusters
        .iter()
        .map(|t| t.name.as_str())
        .collect();
    if args.json {
        let out = json!({
            "m_rb": rows(&vehicle.m_rb),
            "m_a": rows(&vehicle.m_a),
            "d_lin": p.d_lin.as_slice(),
            "d_quad": p.d_quad.as_slice(),
            "weight_n": p.weight_n,
            "buoyancy_n": p.buoyancy_n,
            "r_g": p.r_g_m.as_slice(),
            "r_b": p.r_b_m.as_slice(),
            "thruster_matrix": rows(&b),
            "thruster_names": names,
        });
        println!("{out}");
    } else {
        println!("vehicle: {}", p.name);
        print_matrix("M_RB (kg, kg m, kg m²)", &vehicle.m_rb);
        print_matrix("M_A (kg, kg m, kg m²)", &vehicle.m_a);
        println!("D_L diagonal: {}", join(p.d_lin.as_slice()));
        println!("D_NL diagonal (× |ν_r|): {}", join(p.d_quad.as_slice()));
        println!("W = {:.4} N, B = {:.4} N", p.weight_n, p.buoyancy_n);
        println!(
            "r_G = [{}] m, r_B = [{}] m",
            join(p.r_g_m.as_slice()),
            join(p.r_b_m.as_slice())
        );
        print_matrix(
            &format!(
                "thruster matrix B, columns = channels 1..8 ({})",
                names.join(", ")
            ),
            &b,
        );
    }
    ExitCode::SUCCESS
}

fn xdot(args: XdotArgs) -> ExitCode {
    let vehicle = match config::vehicle::load_vehicle(args.vehicle.as_deref()) {
        Ok(v) => v,
        Err(e) => return super::bad_input(e),
    };
    let mut input = String::new();
    if let Err(e) = std::io::stdin().read_to_string(&mut input) {
        return super::bad_input(format!("stdin: cannot read: {e}"));
    }
    // Check every line and evaluate it before printing anything: no partial output.
    let mut outputs = Vec::new();
    for (i, line) in input.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match xdot_line(&vehicle, line) {
            Ok(out) => outputs.push(out),
            Err(e) => return super::bad_input(format!("stdin line {}: {e}", i + 1)),
        }
    }
    for out in outputs {
        println!("{out}");
    }
    ExitCode::SUCCESS
}

/// One input line → one output line.
fn xdot_line(vehicle: &Vehicle, line: &str) -> Result<String, String> {
    let value: Value = serde_json::from_str(line).map_err(|e| {
        format!(
            "not valid JSON ({e}); expected {{\"eta\":[6],\"nu\":[6],\"tau\":[6],\"nu_c\":[6]}} (nu_c optional)"
        )
    })?;
    let Value::Object(fields) = value else {
        return Err(
            "expected a JSON object {\"eta\":[6],\"nu\":[6],\"tau\":[6],\"nu_c\":[6]}".into(),
        );
    };
    if let Some(unknown) = fields
        .keys()
        .find(|k| !["eta", "nu", "tau", "nu_c"].contains(&k.as_str()))
    {
        return Err(format!(
            "unknown field \"{unknown}\"; allowed: eta, nu, tau, nu_c"
        ));
    }
    let eta = vector6(&fields, "eta", "[x, y, z (m), φ, θ, ψ (rad)]")?;
    let nu = vector6(&fields, "nu", "[u, v, w (m/s), p, q, r (rad/s)]")?;
    let tau = vector6(&fields, "tau", "[X, Y, Z (N), K, M, N (N m)]")?;
    let nu_c = match fields.get("nu_c") {
        None | Some(Value::Null) => Vector6::zeros(),
        Some(_) => vector6(
            &fields,
            "nu_c",
            "body-frame current [u, v, w (m/s), 0, 0, 0]",
        )?,
    };
    if nu_c.fixed_rows::<3>(3).iter().any(|w| *w != 0.0) {
        return Err(
            "nu_c[3..6]: must be 0 (a water current is irrotational: only its linear part [u, v, w] enters)"
                .into(),
        );
    }
    let env = Environment {
        nu_c,
        tau_ext: Vector6::zeros(),
    };
    let x: State = state(&nu, &eta);
    let x_dot = vehicle.xdot(&x, &tau, &env);
    if !x_dot.iter().all(|v| v.is_finite()) {
        return Err("ẋ is not finite for this state (values too large for f64)".into());
    }
    let nu_dot = &x_dot.as_slice()[0..6];
    let eta_dot = &x_dot.as_slice()[6..12];
    Ok(json!({ "eta_dot": eta_dot, "nu_dot": nu_dot }).to_string())
}

/// A required field of six finite numbers.
fn vector6(
    fields: &serde_json::Map<String, Value>,
    name: &str,
    meaning: &str,
) -> Result<Vector6<f64>, String> {
    let Some(value) = fields.get(name) else {
        return Err(format!("missing field \"{name}\": 6 numbers {meaning}"));
    };
    let Value::Array(items) = value else {
        return Err(format!("{name}: must be an array of 6 numbers {meaning}"));
    };
    if items.len() != 6 {
        return Err(format!("{name}: {} values, need 6 {meaning}", items.len()));
    }
    let mut v = Vector6::zeros();
    for (k, item) in items.iter().enumerate() {
        v[k] = item
            .as_f64()
            .filter(|x| x.is_finite())
            .ok_or_else(|| format!("{name}[{k}]: {item} is not a finite number"))?;
    }
    Ok(v)
}

fn allocate(args: AllocateArgs) -> ExitCode {
    let mut cfg = match config::actuation::load(args.thrusters.as_deref()) {
        Ok(c) => c,
        Err(e) => return super::bad_input(e),
    };
    if let Some(s) = args.strategy {
        cfg.strategy = s;
    }
    // The allocation and its PWMs as such: the thrust bias (a daemon stage that adds null-space
    // preload) would make the printed PWMs disagree with the printed forces.
    cfg.bias = rovctl::actuation::BiasSettings::OFF;
    let mut actuation: Actuation = match cfg.build() {
        Ok(a) => a,
        Err(e) => return super::bad_input(e),
    };
    let cmd = actuation.command(&args.wrench, args.voltage);
    let a = &cmd.allocation;
    if args.json {
        let out = json!({
            "forces_n": a.forces_n.as_slice(),
            "pwm_us": cmd.pwm_us,
            "achieved_wrench": a.achieved_wrench.as_slice(),
            "saturated": a.saturated,
        });
        println!("{out}");
    } else {
        let limits = actuation.limits(args.voltage);
        println!(
            "strategy {}, limits at {} V: {:.3} .. {:.3} N",
            actuation.allocator.strategy.name(),
            args.voltage,
            limits.max_reverse_n,
            limits.max_forward_n
        );
        println!(
            "{:>7}  {:<24} {:>10} {:>8}",
            "channel", "thruster", "force N", "PWM µs"
        );
        for k in 0..N_THRUSTERS {
            println!(
                "{:>7}  {:<24} {:>10.4} {:>8}",
                k + 1,
                cfg.geometry.thrusters[k].name,
                a.forces_n[k],
                cmd.pwm_us[k]
            );
        }
        println!("requested wrench: {}", join(args.wrench.as_slice()));
        println!("achieved wrench:  {}", join(a.achieved_wrench.as_slice()));
        println!("saturated: {}", a.saturated);
    }
    ExitCode::SUCCESS
}

fn pwm(args: PwmArgs) -> ExitCode {
    match load_curves(args.thrusters.as_deref()) {
        Ok(curves) => print_scalar(args.json, "pwm_us", curves.pwm_us(args.force, args.voltage)),
        Err(code) => code,
    }
}

fn force(args: ForceArgs) -> ExitCode {
    match load_curves(args.thrusters.as_deref()) {
        Ok(curves) => print_scalar(args.json, "force_n", curves.force_n(args.pwm, args.voltage)),
        Err(code) => code,
    }
}

/// The T200 curves of a thrusters file (default: the embedded one), or the bad-input exit.
fn load_curves(thrusters: Option<&Path>) -> Result<T200Curves, ExitCode> {
    config::actuation::load(thrusters)
        .map(|cfg| cfg.curves)
        .map_err(super::bad_input)
}

/// One number: bare, or as `{"key": value}` with `--json`.
fn print_scalar<T: std::fmt::Display + serde::Serialize>(
    json: bool,
    key: &str,
    value: T,
) -> ExitCode {
    if json {
        println!("{}", json!({ key: value }));
    } else {
        println!("{value}");
    }
    ExitCode::SUCCESS
}

fn parse_number(text: &str, allowed: &str) -> Result<f64, String> {
    let value: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("\"{text}\" is not a number; allowed: {allowed}"))?;
    if value.is_finite() {
        Ok(value)
    } else {
        Err(format!("{value} is not finite; allowed: {allowed}"))
    }
}

fn parse_voltage(text: &str) -> Result<f64, String> {
    let (lo, hi) = VOLTAGE_RANGE_V;
    let allowed = format!("a voltage in [{lo}, {hi}] V (tables: 10..20 V)");
    let v = parse_number(text, &allowed)?;
    if (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{v} is outside the allowed range: {allowed}"))
    }
}

fn parse_force(text: &str) -> Result<f64, String> {
    parse_number(text, "a finite force in newtons")
}

fn parse_pwm(text: &str) -> Result<f64, String> {
    let allowed = format!("a pulse width in [{PWM_MIN_US}, {PWM_MAX_US}] µs");
    let p = parse_number(text, &allowed)?;
    if (f64::from(PWM_MIN_US)..=f64::from(PWM_MAX_US)).contains(&p) {
        Ok(p)
    } else {
        Err(format!("{p} is outside the allowed range: {allowed}"))
    }
}

fn parse_wrench(text: &str) -> Result<Vector6<f64>, String> {
    let allowed = "six finite numbers FX,FY,FZ,MX,MY,MZ (N, N m)";
    let parts: Vec<&str> = text.split(',').collect();
    if parts.len() != 6 {
        return Err(format!("{} values given; allowed: {allowed}", parts.len()));
    }
    let mut tau = Vector6::zeros();
    for (k, part) in parts.iter().enumerate() {
        tau[k] = parse_number(part, allowed).map_err(|e| format!("component {}: {e}", k + 1))?;
    }
    Ok(tau)
}

fn parse_strategy(text: &str) -> Result<Strategy, String> {
    Strategy::parse(text).ok_or_else(|| {
        format!("\"{text}\" is not a strategy; allowed: constrained, pseudo_inverse")
    })
}

/// A matrix as a JSON array of rows.
fn rows<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> Vec<Vec<f64>> {
    (0..R)
        .map(|r| (0..C).map(|c| m[(r, c)]).collect())
        .collect()
}

fn join(values: &[f64]) -> String {
    values
        .iter()
        .map(|v| format!("{v:.4}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn print_matrix<const R: usize, const C: usize>(title: &str, m: &SMatrix<f64, R, C>) {
    println!("{title}:");
    for r in 0..R {
        let row: Vec<String> = (0..C)
            .map(|c| format!("{:>9.4}", m[(r, c)] + 0.0))
            .collect();
        println!("  {}", row.join(" "));
    }
}
