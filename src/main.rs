//! The `selfwire` binary: parse flags, call the library, print one error line,
//! pick the exit code (0 success, 1 a batch with failures, 2 bad input).

mod cli;

fn main() {
    let code = match cli::run() {
        Ok(code) => code,
        Err(e) => {
            // Library errors are already one line naming the file and the problem.
            let msg = e
                .chain()
                .map(|c| c.to_string())
                .collect::<Vec<_>>()
                .join(": ");
            eprintln!("selfwire: error: {msg}");
            2
        }
    };
    std::process::exit(code);
}
