//! Write a scenario's culture as culture.json, e.g. for `selfwire plan`:
//! `cargo run --release --example write_scenario -- stripes-80 none 1 c.json`.
fn main() {
    let a: Vec<String> = std::env::args().collect();
    if a.len() != 5 {
        eprintln!("usage: write_scenario NAME VARIANT SEED OUT.json");
        std::process::exit(2);
    }
    let seed: u64 = a[3].parse().unwrap_or(1);
    match selfwire::plan::knobs::scenario(&a[1], &a[2], seed) {
        Ok((c, _)) => {
            if let Err(e) = selfwire::io::write_json(std::path::Path::new(&a[4]), &c) {
                eprintln!("{e}");
                std::process::exit(2);
            }
        }
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(2);
        }
    }
}
