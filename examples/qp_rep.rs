use clarabel::solver::*;
use std::fs::File;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let path = std::path::PathBuf::from(args.get(1).cloned().unwrap_or("/tmp/qp20.json".into()));
    if args.len() <= 1 || !path.exists() {
        rovctl::bench::mpc::export_qp(&path).unwrap();
    }
    let mut f = File::open(&path).unwrap();
    let mut s: DefaultSolver<f64> = DefaultSolver::load_from_file(&mut f, None).unwrap();
    let mut t = vec![];
    for _ in 0..200 {
        let w = std::time::Instant::now();
        s.solve();
        t.push(w.elapsed().as_secs_f64() * 1e3);
    }
    t.sort_by(|a, b| a.total_cmp(b));
    println!(
        "min {:.3} p10 {:.3} med {:.3} its {} status {:?} nnz {:?} {:?}",
        t[0],
        t[20],
        t[100],
        s.solution.iterations,
        s.solution.status,
        s.info.linsolver.nnzA,
        s.info.linsolver.nnzL
    );
}
