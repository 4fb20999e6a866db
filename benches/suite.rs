//! The `leuko bench` suite under `cargo bench --bench suite [-- --full]` (default: the quick
//! subset): FMM against the direct sum, 1 thread against all, many-cell steps against the dense
//! operator, adhesion, the MCAP writer, and the speed-against-accuracy fronts. Prints each
//! figure with its in-run baseline; writes target/bench/bench.json and charts.

fn main() {
    let full = std::env::args().any(|a| a == "--full");
    let out = std::path::PathBuf::from("target/bench");
    match leuko::bench::run(!full, &out, &mut |line| println!("{line}")) {
        Ok(r) => {
            for c in &r.checks {
                println!("{c}");
            }
        }
        Err(e) => {
            eprintln!("bench failed: {e}");
            std::process::exit(1);
        }
    }
}
