use clarabel::solver::*;
use std::fs::File;
fn main() {
    let path = std::env::args().nth(1).unwrap();
    let load = |tol: f64, msf: f64| {
        let mut f = File::open(&path).unwrap();
        let mut s: DefaultSolver<f64> = DefaultSolver::load_from_file(&mut f, None).unwrap();
        let mut st = s.settings().clone();
        st.tol_gap_abs = tol;
        st.tol_gap_rel = tol;
        st.tol_feas = tol;
        st.time_limit = 10.0;
        st.max_step_fraction = msf;
        let mut f = File::open(&path).unwrap();
        s = DefaultSolver::load_from_file(&mut f, Some(st)).unwrap();
        s
    };
    let mut r = load(1e-10, 0.99);
    r.solve();
    let xr = r.solution.x.clone();
    println!(
        "ref its {} obj {}",
        r.solution.iterations, r.solution.obj_val
    );
    for tol in [1e-8, 1e-6, 1e-5, 1e-4, 1e-3] {
        for msf in [0.99, 0.995] {
            let mut s = load(tol, msf);
            let w = std::time::Instant::now();
            s.solve();
            let t = w.elapsed().as_secs_f64() * 1e3;
            let du0 = (0..8)
                .map(|i| (s.solution.x[i] - xr[i]).abs())
                .fold(0.0, f64::max);
            let dx = s
                .solution
                .x
                .iter()
                .zip(&xr)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            println!("tol {tol:e} msf {msf}: its {} {:?} t {t:.2} ms |du0| {du0:.2e} N |dz| {dx:.2e} obj rel {:.1e}", s.solution.iterations, s.solution.status, (s.solution.obj_val - r.solution.obj_val).abs()/r.solution.obj_val.abs());
        }
    }
}
