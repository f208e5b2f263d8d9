//! The MPC cycle allocates nothing of its own: a counting global allocator (this test binary only)
//! sees no more allocations inside `Mpc::step` than inside one bare clarabel `solve()` of a tiny
//! QP. (clarabel 0.11 re-creates a small map of its internal timers in every solve, ~400 bytes;
//! that is the whole per-cycle allocation.)

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SupportedConeT};
use nalgebra::Vector6;
use rovctl::actuation::{thruster_matrix, Vector8};
use rovctl::config;
use rovctl::control::mpc::Mpc;
use rovctl::control::RefPoint;
use rovctl::model::{Environment, Integrator, State, Vehicle};

struct Counting;
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations of one solve of min ½x² + x s.t. x ≥ −0.5 with a reused solver.
fn bare_clarabel_solve_allocations() -> usize {
    let p = CscMatrix::new(1, 1, vec![0, 1], vec![0], vec![1.0]);
    let a = CscMatrix::new(1, 1, vec![0, 1], vec![0], vec![-1.0]);
    let settings = DefaultSettings {
        verbose: false,
        presolve_enable: false,
        ..Default::default()
    };
    let cones = [SupportedConeT::NonnegativeConeT(1)];
    let mut solver = DefaultSolver::new(&p, &[1.0], &a, &[0.5], &cones, settings).expect("tiny QP");
    solver.solve();
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    solver.solve();
    ALLOCATIONS.load(Ordering::Relaxed) - before
}

#[test]
fn step_allocates_nothing_beyond_clarabels_own_solve() {
    let baseline = bare_clarabel_solve_allocations();
    assert!(
        baseline <= 1,
        "clarabel's solve itself allocates {baseline} times"
    );
    let vehicle = Vehicle::new(config::vehicle::load(None).expect("vehicle")).expect("vehicle");
    let act = config::actuation::load(None).expect("thrusters");
    let b = thruster_matrix(&act.geometry);
    let limits = act.curves.limits(16.0);
    let mut s = config::mpc::load(None).expect("mpc.toml");
    s.time_budget_s = 1.0;
    let n = s.horizon;
    let mut mpc = Mpc::new(&vehicle, &b, s).expect("mpc");
    let reference = vec![
        RefPoint {
            eta: Vector6::new(3.0, -1.0, 2.0, 0.0, 0.0, 1.0),
            nu: Vector6::zeros(),
        };
        n + 1
    ];
    let mut x = State::zeros();
    let mut u = Vector8::zeros();
    let mut counts = Vec::with_capacity(100);
    for _ in 0..100 {
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        let o = mpc.step(&x, &reference, &limits, &u);
        counts.push(ALLOCATIONS.load(Ordering::Relaxed) - before);
        u = o.output().and_then(|o| o.forces_n).expect("fresh solution");
        x = vehicle.step(&x, &(b * u), &Environment::default(), 0.05, Integrator::Rk4);
    }
    // the first cycle may still size clarabel's lazily built internals; every later one must not
    assert!(
        counts[1..].iter().all(|&c| c <= baseline),
        "allocations per cycle: {counts:?} (a bare clarabel solve: {baseline})"
    );
}
