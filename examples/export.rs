fn main() {
    let p = std::env::args().nth(1).unwrap();
    rovctl::bench::mpc::export_qp(std::path::Path::new(&p)).unwrap();
}
