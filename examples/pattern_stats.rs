use nalgebra::Vector6;
use rand::{Rng, SeedableRng};
use rovctl::actuation::*;
use rovctl::model::*;
fn main() {
    let v = Vehicle::new(rovctl::config::vehicle::load(None).unwrap()).unwrap();
    let act = rovctl::config::actuation::load(None).unwrap();
    let b = thruster_matrix(&act.geometry);
    println!("B thr nnz {}", b.iter().filter(|v| v.abs() > 1e-12).count());
    let mut rng = rand::rngs::SmallRng::seed_from_u64(1);
    for m in [Integrator::Rk4, Integrator::Euler] {
        let mut amax = [0.0f64; 144];
        let mut bmax = [0.0f64; 96];
        for _ in 0..50 {
            let mut x = State::zeros();
            for i in 0..6 {
                x[i] = rng.random_range(-1.0..1.0);
            }
            x[9] = rng.random_range(-0.3..0.3);
            x[10] = rng.random_range(-0.3..0.3);
            x[11] = rng.random_range(-3.0..3.0);
            let tau = Vector6::from_fn(|_, _| rng.random_range(-50.0..50.0));
            let (a, bt) = v.discrete_jacobians(&x, &tau, &Environment::default(), 0.05, m);
            let bb = bt * b;
            for (i, val) in a.iter().enumerate() {
                amax[i] = amax[i].max(val.abs());
            }
            for (i, val) in bb.iter().enumerate() {
                bmax[i] = bmax[i].max(val.abs());
            }
        }
        let mut sa: Vec<f64> = amax.iter().copied().filter(|v| *v > 0.0).collect();
        sa.sort_by(|a, b| a.total_cmp(b));
        let mut sb: Vec<f64> = bmax.iter().copied().filter(|v| *v > 0.0).collect();
        sb.sort_by(|a, b| a.total_cmp(b));
        println!("{m:?}: A nnz {} smallest maxes {:?}", sa.len(), &sa[..8]);
        println!("{m:?}: B nnz {} smallest maxes {:?}", sb.len(), &sb[..8]);
        for th in [1e-8, 1e-6, 1e-4, 1e-3] {
            println!(
                "   > {th:e}: A {} B {}",
                sa.iter().filter(|v| **v > th).count(),
                sb.iter().filter(|v| **v > th).count()
            );
        }
    }
}
