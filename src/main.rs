//! The `selfwire` binary: parse flags, call the library, print one error line,
//! pick the exit code (0 success, 1 a batch with failures, 2 bad input).

mod cli;

fn main() {
    // Rust ignores SIGPIPE, which turns a reader that went away (`| head`)
    // into a panic in println!; the default action ends the process quietly.
    #[cfg(unix)]
    // SAFETY: called first thing, before any thread exists; SIG_DFL is a
    // valid disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let code = match cli::run() {
        Ok(code) => code,
        Err(e) => {
            // Library errors are already one line naming the file and the
            // problem, and include their source; a cause whose text the
            // message already holds is not repeated.
            let mut msg = String::new();
            for c in e.chain() {
                let s = c.to_string();
                if !msg.contains(&s) {
                    if !msg.is_empty() {
                        msg.push_str(": ");
                    }
                    msg.push_str(&s);
                }
            }
            eprintln!("selfwire: error: {msg}");
            2
        }
    };
    std::process::exit(code);
}
