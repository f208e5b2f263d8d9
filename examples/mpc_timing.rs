fn main() {
    let args: Vec<String> = std::env::args().collect();
    let cycles = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1000);
    let mut opts = rovctl::bench::mpc::TimingOptions {
        cycles,
        ..Default::default()
    };
    if let Some(p) = args.get(2) {
        opts.mpc_config = Some(p.into());
    }
    if let Some(h) = args.get(3) {
        opts.horizons = h.split(',').map(|s| s.parse().unwrap()).collect();
    }
    let r = rovctl::bench::mpc::timing(&opts).unwrap();
    println!(
        "{}",
        serde_json::to_string_pretty(&rovctl::bench::mpc::TimingReport { results: r }).unwrap()
    );
}
