//! The plant's physics in simulated time, checked against numbers worked out by hand from published data:
//! Blue Robotics' T200 tables (thrust and current at 12, 14 and 16 V) and the vehicle file's mass,
//! buoyancy and damping. Thrusters are driven the way the daemon drives them: passthrough outputs
//! (RCIN5..8) set by one RC override, which the plant (like ArduSub without a receiver) holds.

mod sim_support;

use rovctl::config::sim::SimConfig;
use rovctl::config::vehicle;
use rovctl::model::{self, Vehicle, VehicleParams};
use rovctl::sim::{load_model, Sim};
use sim_support::*;

/// 1 kgf in newtons (the T200 tables are in kgf).
const KGF_N: f64 = 9.80665;
/// Blue Robotics T200 at 16 V (t200_16V.csv): thrust at 1700 µs and 1300 µs (kgf).
const T200_16V_1700_KGF: f64 = 1.82;
const T200_16V_1300_KGF: f64 = -1.44;
/// At 1900 µs: thrust (kgf) and current (A) at 12 V and 14 V (t200_12V.csv, t200_14V.csv).
const T200_1900: [(f64, f64, f64); 2] = [(12.0, 3.71, 16.91), (14.0, 4.52, 20.36)];

/// Terminal speed where linear + quadratic damping balance a steady force: d_l w + d_q w|w| = F.
fn terminal_speed(d_lin: f64, d_quad: f64, force_n: f64) -> f64 {
    let f = force_n.abs();
    let w = if d_quad > 0.0 {
        (-d_lin + (d_lin * d_lin + 4.0 * d_quad * f).sqrt()) / (2.0 * d_quad)
    } else {
        f / d_lin
    };
    w * force_n.signum()
}

/// A plant at 10 m depth over a deep seabed, battery held at 16 V with no internal resistance (so the
/// thrusters see the 16 V table), verticals (outputs 5..8) on passthrough.
fn heave_sim() -> Sim {
    heave_sim_with(|_| {})
}

/// [`heave_sim`] with `edit` applied to its sim.toml as well.
fn heave_sim_with(edit: impl FnOnce(&mut SimConfig)) -> Sim {
    sim_with(|c| {
        edit(c);
        c.battery.internal_resistance_ohm = 0.0;
        c.start.depth_m = 10.0;
        c.environment.seabed_depth_m = 200.0;
        c.persona.params.insert("SIM_BATT_VOLT".into(), 16.0);
        c.persona.params.insert("FS_PILOT_INPUT".into(), 0.0);
        for n in 5..=8 {
            c.persona
                .params
                .insert(format!("SERVO{n}_FUNCTION"), (50 + n) as f64);
        }
    })
}

fn heave_at(pwm_us: u16, published_kgf: f64) {
    heave_with(heave_sim(), pwm_us, published_kgf * KGF_N);
}

/// Drives the verticals of `s` at `pwm_us` and checks the steady heave against `thrust_each_n`.
fn heave_with(mut s: Sim, pwm_us: u16, thrust_each_n: f64) {
    let p = vehicle::load(None).unwrap();
    s.handle(
        &GCS,
        &override_msg([1500, 1500, 1500, 1500, pwm_us, pwm_us, pwm_us, pwm_us]),
    );
    s.run_for(10.0);
    let z0 = s.plant().depth_m();
    s.run_for(5.0);
    let z1 = s.plant().depth_m();
    // config/thrusters.toml: positive vertical thrust pushes down (+z). Net down force: thrust + W − B.
    let force_n = 4.0 * thrust_each_n + (p.weight_n - p.buoyancy_n);
    let w_expected = terminal_speed(p.d_lin[2], p.d_quad[2], force_n);
    let w = s.plant().velocity_ned().z;
    assert!(
        (w - w_expected).abs() < 0.01 * w_expected.abs(),
        "PWM {pwm_us}: heave {w:.4} m/s, published thrust predicts {w_expected:.4} m/s"
    );
    let rate = (z1 - z0) / 5.0;
    assert!(
        (rate - w_expected).abs() < 0.01 * w_expected.abs(),
        "depth rate {rate:.4}"
    );
    let eta = s.plant().eta();
    assert!(
        eta[3].abs() < 1e-6 && eta[4].abs() < 1e-6,
        "no roll or pitch from symmetric thrust"
    );
    assert!(
        eta[0].abs() < 1e-6 && eta[1].abs() < 1e-6,
        "no drift sideways"
    );
}

#[test]
fn heave_down_speed_matches_published_thrust() {
    heave_at(1700, T200_16V_1700_KGF);
}

#[test]
fn heave_up_speed_matches_published_thrust() {
    heave_at(1300, T200_16V_1300_KGF);
}

/// `[physics] thruster_model = "quadratic"`: SITL's published curve, 51.48 N · s|s| with s = 100/400
/// at 1600 µs = 3.2175 N per thruster; and `thrust_effectiveness` multiplies the T200 table.
#[test]
fn plant_thruster_model_and_effectiveness_set_the_heave_speed() {
    use rovctl::config::sim::{PlantThrusters, ThrusterModel};
    let quadratic = heave_sim_with(|c| {
        c.physics.thrusters_model = PlantThrusters {
            model: ThrusterModel::SITL,
            effectiveness: 1.0,
        }
    });
    heave_with(quadratic, 1600, 3.2175);
    let doubled = heave_sim_with(|c| c.physics.thrusters_model.effectiveness = 2.0);
    heave_with(doubled, 1700, 2.0 * T200_16V_1700_KGF * KGF_N);
    // Inside SITL's dead zone there is no thrust at all: the vehicle sinks at its neutral speed.
    let dead = heave_sim_with(|c| c.physics.thrusters_model.model = ThrusterModel::SITL);
    heave_with(dead, 1520, 0.0);
}

#[test]
fn neutral_pwm_slightly_heavy_vehicle_sinks_at_its_terminal_speed() {
    // Set A is 1 N heavy in fresh water (W − B = m g − ρ g ∇).
    let mut s = sim_with(|c| {
        c.start.depth_m = 5.0;
        c.environment.seabed_depth_m = 200.0;
    });
    let p = vehicle::load(None).unwrap();
    s.run_for(30.0);
    let w_expected = terminal_speed(p.d_lin[2], p.d_quad[2], p.weight_n - p.buoyancy_n);
    let w = s.plant().velocity_ned().z;
    assert!(w_expected > 0.02, "{w_expected}");
    assert!(
        (w - w_expected).abs() < 0.005 * w_expected,
        "{w} vs {w_expected}"
    );
}

/// A plant (noise off, `edit` applied to sim.toml) whose vehicle is `params` instead of its file's.
fn sim_with_vehicle(params: VehicleParams, edit: impl FnOnce(&mut SimConfig)) -> Sim {
    let mut cfg = config();
    edit(&mut cfg);
    let mut parts = load_model(&cfg, None).unwrap();
    parts.vehicle = Vehicle::new(params).unwrap();
    Sim::new(&cfg, parts, 3).unwrap()
}

/// Set A trimmed neutral: ∇ = m / ρ, so W = B (the CB stays straight above the CG).
fn neutral_set_a() -> VehicleParams {
    let mut params = vehicle::load(None).unwrap();
    params.buoyancy_n = params.weight_n;
    params
}

#[test]
fn neutral_and_trimmed_vehicle_stays_put() {
    // 1500 µs on every output.
    let mut s = sim_with_vehicle(neutral_set_a(), |c| c.start.depth_m = 5.0);
    let eta0 = s.plant().eta();
    s.run_for(60.0);
    let d = s.plant().eta() - eta0;
    assert!(d.norm() < 1e-6, "moved {d:?}");
    assert!(model::nu(s.plant().state()).norm() < 1e-9);
    assert_eq!(
        s.plant().thrust_n().norm(),
        0.0,
        "1500 µs is in the T200 dead band"
    );
}

#[test]
fn surface_stops_a_rising_vehicle() {
    let mut s = heave_sim();
    s.handle(
        &GCS,
        &override_msg([1500, 1500, 1500, 1500, 1300, 1300, 1300, 1300]),
    );
    s.run_for(40.0);
    assert_eq!(s.plant().depth_m(), 0.0);
    assert!(s.plant().velocity_ned().z.abs() < 1e-12);
}

#[test]
fn seabed_stops_a_diving_vehicle() {
    let mut s = sim_with(|c| {
        c.start.depth_m = 1.0;
        c.environment.seabed_depth_m = 3.0;
        c.persona.params.insert("FS_PILOT_INPUT".into(), 0.0);
        for n in 5..=8 {
            c.persona
                .params
                .insert(format!("SERVO{n}_FUNCTION"), (50 + n) as f64);
        }
    });
    s.handle(
        &GCS,
        &override_msg([1500, 1500, 1500, 1500, 1700, 1700, 1700, 1700]),
    );
    s.run_for(20.0);
    let hull_m = config().physics.hull_below_co_m;
    assert!((s.plant().depth_m() - (3.0 - hull_m)).abs() < 1e-12);
    assert!(s.plant().velocity_ned().z.abs() < 1e-12);
}

#[test]
fn battery_sags_under_full_load_as_the_tables_predict() {
    let mut s = sim_with(|c| {
        c.persona.params.insert("FS_PILOT_INPUT".into(), 0.0);
        c.environment.seabed_depth_m = 200.0;
        c.start.depth_m = 50.0;
        for n in 1..=8 {
            c.persona
                .params
                .insert(format!("SERVO{n}_FUNCTION"), (50 + n) as f64);
        }
    });
    let cfg = config();
    let r = cfg.battery.internal_resistance_ohm;
    let hotel = cfg.battery.hotel_current_a;
    let v_oc = 4.0 * 4.20; // full 4S pack, sim.toml's table
    s.run_for(0.5);
    let idle_v = s.plant().battery().voltage_v();
    assert!((idle_v - (v_oc - r * hotel)).abs() < 1e-3, "idle {idle_v}");
    s.handle(&GCS, &override_msg([1900; 8]));
    s.run_for(2.0);
    // Hand solution of V = V_oc − R (I_hotel + 8 I(V)) with I(V) linear between the 12 V and 14 V rows.
    let [(v12, f12, i12), (v14, f14, i14)] = T200_1900;
    let di = (i14 - i12) / (v14 - v12);
    let v_expected = (v_oc - r * hotel - 8.0 * r * (i12 - di * v12)) / (1.0 + 8.0 * r * di);
    let i_expected = i12 + di * (v_expected - v12);
    let f_expected = (f12 + (f14 - f12) / (v14 - v12) * (v_expected - v12)) * KGF_N;
    let b = s.plant().battery();
    let v = b.voltage_v();
    assert!(v < v_oc - 3.0, "sagged to {v:.2} V");
    assert!(
        (v - v_expected).abs() < 0.15,
        "{v:.3} V vs {v_expected:.3} V"
    );
    let i = b.current_a();
    assert!(
        (i - (hotel + 8.0 * i_expected)).abs() < 2.0,
        "{i:.1} A vs {:.1} A",
        hotel + 8.0 * i_expected
    );
    assert!(
        (v - (b.open_circuit_v() - r * i)).abs() < 1e-3,
        "V = V_oc − R I holds"
    );
    for f in s.plant().thrust_n().iter() {
        assert!(
            (f - f_expected).abs() < 0.02 * f_expected,
            "thrust {f:.2} N vs {f_expected:.2} N"
        );
    }
    // The wire says so too (SYS_STATUS is built right after the step it reports on).
    drain(&mut s);
    let mv = loop {
        s.step();
        let st = drain(&mut s).into_iter().find_map(|(_, m)| match m {
            mavlink::dialects::ardupilotmega::MavMessage::SYS_STATUS(st) => {
                Some(st.voltage_battery)
            }
            _ => None,
        });
        if let Some(mv) = st {
            break mv;
        }
    };
    assert!((mv as f64 / 1000.0 - s.plant().battery().voltage_v()).abs() <= 0.0005);
    // Charge counting over one more minute: the current falls a little as V_oc falls with the charge
    // drawn, so integrate what the pack reports step by step; the state of charge follows C = 18 Ah.
    let (ah0, soc0) = (s.plant().battery().consumed_ah(), s.plant().battery().soc());
    let dt_h = s.dt_us() as f64 * 1e-6 / 3600.0;
    let mut ah_sum = 0.0;
    let t_end = s.now_us() + 60_000_000;
    while s.now_us() < t_end {
        s.step();
        ah_sum += s.plant().battery().current_a() * dt_h;
    }
    let ah = s.plant().battery().consumed_ah() - ah0;
    assert!(ah > 2.0, "{ah} Ah in a minute at ~150 A");
    assert!((ah - ah_sum).abs() < 1e-6 * ah, "{ah} vs {ah_sum} Ah");
    let dsoc = soc0 - s.plant().battery().soc();
    assert!((dsoc - ah / cfg.battery.capacity_ah).abs() < 1e-9);
    // Load off: the voltage comes back up to V_oc − R I_hotel (a little lower: charge was drawn).
    s.handle(&GCS, &override_msg([1500; 8]));
    s.run_for(1.0);
    let b = s.plant().battery();
    assert!((b.voltage_v() - (b.open_circuit_v() - r * hotel)).abs() < 1e-3);
    assert!(b.voltage_v() < idle_v);
}

#[test]
fn no_pulse_means_no_thrust_and_no_current() {
    let mut s = sim_with(|c| {
        for n in 1..=8 {
            c.persona.params.insert(format!("SERVO{n}_FUNCTION"), 0.0);
        }
    });
    s.run_for(1.0);
    assert_eq!(first8(&s), [0; 8]);
    assert_eq!(s.plant().thrust_n().norm(), 0.0);
    let hotel = config().battery.hotel_current_a;
    assert!((s.plant().battery().current_a() - hotel).abs() < 1e-12);
}

#[test]
fn dvl_reports_body_frame_displacement_and_altitude() {
    let mut s = sim_with(|c| {
        c.start.depth_m = 5.0;
        c.environment.seabed_depth_m = 12.0;
    });
    // Surge 0.3 m/s at yaw 90°: the DVL sees it in the body frame (x), whatever the heading. Damping
    // slows it down during the second.
    let mut x = *s.plant().state();
    x[0] = 0.3;
    x[11] = std::f64::consts::FRAC_PI_2;
    s.plant_mut().set_state(x);
    let east0 = s.plant().eta()[1];
    drain(&mut s);
    s.run_for(1.0);
    let out = drain(&mut s);
    let deltas: Vec<_> = out
        .iter()
        .filter_map(|(_, m)| match m {
            mavlink::dialects::ardupilotmega::MavMessage::VISION_POSITION_DELTA(v) => {
                Some(v.clone())
            }
            _ => None,
        })
        .collect();
    assert_eq!(deltas.len(), 5, "5 Hz for 1 s");
    assert!(deltas
        .iter()
        .all(|v| v.time_delta_usec == 200_000 && v.confidence == 100.0));
    // Heading east, the body x displacement summed over the reports is the eastward travel.
    let body_x: f64 = deltas.iter().map(|v| v.position_delta[0] as f64).sum();
    let east = s.plant().eta()[1] - east0;
    assert!(east > 0.1, "{east}");
    assert!(
        (body_x - east).abs() < 0.01 * east,
        "DVL {body_x:.4} m vs truth {east:.4} m"
    );
    assert!(deltas.iter().all(|v| v.position_delta[1].abs() < 1e-4));
    let alt_cm = out.iter().rev().find_map(|(_, m)| match m {
        mavlink::dialects::ardupilotmega::MavMessage::DISTANCE_SENSOR(d) => {
            Some(d.current_distance)
        }
        _ => None,
    });
    // Seabed at 12 m, CO at ≈5 m, transducer 0.1 m below the CO (sim.toml).
    let expected_cm = ((12.0 - s.plant().depth_m() - 0.1) * 100.0).round() as u16;
    assert!(
        alt_cm.unwrap().abs_diff(expected_cm) <= 1,
        "{alt_cm:?} vs {expected_cm}"
    );
}

#[test]
fn each_pilot_axis_moves_the_vehicle_its_way_through_the_mixer_thrusters_and_physics() {
    // ArduSub's convention for the pilot channels (RCMAP defaults: 1 pitch, 2 roll, 3 throttle, 4 yaw,
    // 5 forward, 6 lateral): a stick above 1500 asks for nose up, starboard down, up, clockwise,
    // forward, starboard. Through the Vectored_6DOF factors, thrusters.toml's directions, the T200
    // tables and the Fossen model, each must start that motion in the body frame: q > 0, p > 0, w < 0
    // (z down), r > 0, u > 0, v > 0, and be the largest rate of its kind.
    let cases: [(usize, usize, f64); 6] = [
        (1, 4, 1.0),
        (2, 3, 1.0),
        (3, 2, -1.0),
        (4, 5, 1.0),
        (5, 0, 1.0),
        (6, 1, 1.0),
    ];
    for (channel, axis, sign) in cases {
        let mut s = sim_with_vehicle(neutral_set_a(), |c| {
            c.start.depth_m = 5.0;
            c.environment.seabed_depth_m = 200.0;
            c.persona.params.insert("SIM_BATT_VOLT".into(), 16.0);
        });
        assert_eq!(
            arm(&mut s, true),
            Some(mavlink::dialects::ardupilotmega::MavResult::MAV_RESULT_ACCEPTED)
        );
        let mut pwm = [1500u16; 8];
        pwm[channel - 1] = 1600;
        s.handle(&GCS, &override_msg(pwm));
        s.run_for(0.3);
        let nu = model::nu(s.plant().state());
        assert!(
            sign * nu[axis] > 0.0,
            "channel {channel}: ν[{axis}] = {} has the wrong sign ({nu})",
            nu[axis]
        );
        let kind = if axis < 3 { 0..3 } else { 3..6 };
        for other in kind.filter(|&k| k != axis) {
            assert!(
                nu[other].abs() < nu[axis].abs(),
                "channel {channel}: ν[{other}] = {} beats ν[{axis}] ({nu})",
                nu[other]
            );
        }
    }
}

#[test]
fn dvl_sees_the_velocity_of_its_transducer_not_of_the_co() {
    // No restoring moment (W = B, r_B = r_G = 0) and no roll damping: a roll rate p about the principal
    // x axis through the CO stays constant and the CO does not move (ω × Iω = 0, no linear momentum).
    // The transducer, h below the CO, moves at ω × r = (0, −p h, 0) in the body frame: over one 0.2 s
    // report, −p h · 0.2 s sideways and nothing else.
    let mut params = neutral_set_a();
    params.r_b_m = params.r_g_m;
    params.d_lin[3] = 0.0;
    params.d_quad[3] = 0.0;
    let mut s = sim_with_vehicle(params, |c| c.start.depth_m = 5.0);
    let p_rad_s = 0.5;
    let mut x = *s.plant().state();
    x[3] = p_rad_s;
    s.plant_mut().set_state(x);
    drain(&mut s);
    s.run_for(1.0);
    assert!(
        model::nu(s.plant().state()).fixed_rows::<3>(0).norm() < 1e-12,
        "the CO is still"
    );
    let h_m = config().dvl.mount_below_co_m;
    let deltas: Vec<_> = drain(&mut s)
        .into_iter()
        .filter_map(|(_, m)| match m {
            mavlink::dialects::ardupilotmega::MavMessage::VISION_POSITION_DELTA(v) => Some(v),
            _ => None,
        })
        .collect();
    assert_eq!(deltas.len(), 5, "5 Hz for 1 s");
    for v in &deltas {
        let dt_s = v.time_delta_usec as f64 * 1e-6;
        let [dx, dy, dz] = v.position_delta.map(f64::from);
        assert!((dy + p_rad_s * h_m * dt_s).abs() < 1e-7, "Δy {dy} m");
        assert!(dx.abs() < 1e-9 && dz.abs() < 1e-9, "Δx {dx}, Δz {dz}");
    }
}

#[test]
fn depth_sensor_reads_hydrostatic_pressure() {
    let mut s = sim_with(|c| {
        c.start.depth_m = 7.5;
        c.environment.seabed_depth_m = 200.0;
    });
    let (_, out) = command(
        &mut s,
        mavlink::dialects::ardupilotmega::MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [137.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    let p = out
        .iter()
        .find_map(|m| match m {
            mavlink::dialects::ardupilotmega::MavMessage::SCALED_PRESSURE2(p) => Some(p.press_abs),
            _ => None,
        })
        .unwrap();
    // p = 101325 Pa + 1000 kg/m³ · 9.80665 m/s² · 7.5 m = 174874.9 Pa = 1748.749 hPa.
    assert!((p as f64 - 1748.749).abs() < 0.01, "{p}");
}

#[test]
fn a_neutral_vehicle_drifts_with_the_current() {
    // Damping acts on the velocity relative to the water, so at rest in the water the vehicle moves over
    // ground at the current's velocity: here 0.2 m/s towards the east (SIM_CUR_SPD, SIM_CUR_DIR).
    let mut s = sim_with_vehicle(neutral_set_a(), |c| {
        c.start.depth_m = 5.0;
        c.persona.params.insert("SIM_CUR_SPD".into(), 0.2);
        c.persona.params.insert("SIM_CUR_DIR".into(), 90.0);
    });
    s.run_for(120.0);
    let v = s.plant().velocity_ned();
    assert!(
        (v.y - 0.2).abs() < 0.002 && v.x.abs() < 0.002 && v.z.abs() < 1e-6,
        "{v:?}"
    );
}
