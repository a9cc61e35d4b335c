//! Runs the plan benchmark (`selfwire::plan::bench::bench_plan`) until
//! `selfwire bench plan` is hooked up: `cargo run --release --example bench_plan`.
fn main() {
    match selfwire::plan::bench::bench_plan(1) {
        Ok(b) => println!(
            "plan bench: {} units on {} threads in {:.1} s ({:.2} s/unit); budget 30 s / measured = {:.2}",
            b.units, b.threads, b.seconds, b.seconds_per_unit, b.budget_ratio
        ),
        Err(e) => {
            eprintln!("bench_plan: {e}");
            std::process::exit(2);
        }
    }
}
