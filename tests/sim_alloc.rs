//! The plant's tick must not touch the heap once it is running: a physics step, the autopilot's outputs,
//! every stream and DVL report it emits, and an incoming RC_CHANNELS_OVERRIDE or PARAM_SET each 50 ms
//! (what the daemon sends). Only boot-time texts allocate, so the count starts after the first seconds.

mod alloc_support;
mod sim_support;

use sim_support::*;

#[test]
fn a_running_plant_does_not_allocate_per_step_or_per_message() {
    let mut s = sim_with(|c| {
        c.persona.params.insert("FS_PILOT_INPUT".into(), 0.0);
        for n in 1..=8 {
            c.persona
                .params
                .insert(format!("SERVO{n}_FUNCTION"), (93 + n) as f64);
        }
    });
    arm(&mut s, true);
    s.run_for(2.0); // boot texts, the deadman script's "running" text
    s.outbox().clear();
    let thrust = override_msg([1600, 1400, 1550, 1450, 1700, 1300, 1650, 1350]);
    let param = param_set_msg("SIM_CUR_SPD", 0.1);
    let (frames, allocations) = alloc_support::allocations_in(|| {
        let mut frames = 0;
        for k in 0..4000u32 {
            if k % 20 == 0 {
                s.handle(&DAEMON, &thrust);
                s.handle(&GCS, &param);
            }
            s.step();
            frames += s.outbox().frames().len();
            s.outbox().clear();
        }
        frames
    });
    // 10 s at 400 Hz: heartbeats, ATTITUDE, pressures, positions, DVL, PARAM_VALUE answers, ...
    assert!(
        frames > 500,
        "only {frames} frames: the plant is not talking"
    );
    assert_eq!(allocations, 0, "heap allocations in the plant's tick");
}
