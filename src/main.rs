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
    // glibc serves blocks above its mmap threshold (128 KiB at first,
    // adapting upwards) with fresh mappings and returns freed heap tops to
    // the kernel: every image-sized plane of a segmentation (16 MB at 2048 x
    // 2048) was then a new mapping whose pages faulted and were zeroed on
    // first touch, several times per image. Keeping planes up to 32 MiB
    // (glibc's ceiling for this setting) on the heap and not trimming it
    // reuses their pages; peak memory is unchanged, memory freed late in a
    // run is returned at exit.
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; called before any
    // thread exists.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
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
